"""The cell's servo stiffness (closed form against finite differences), online stiffness and margin gains."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from qprate.errors import InputShapeError, TaskScriptError
from qprate.models import load_arm
from qprate.multiarm.cell_stiffness import CLOSED_CHAIN_FACTOR, CellStiffness, closed_chain_model, servo_stiffness
from qprate.resources import task_file
from qprate.safety import ForceLoopModel
from qprate.tasks.cell import BeamInsertion
from qprate.tasks.cell_gains import model_differential, separate_margin_gains
from qprate.tasks.cell_phases import margin_gains
from qprate.tasks.cell_script import load_beam_task


def _mrf_pose(arm, q: np.ndarray) -> pin.SE3:
    arm.update(q)
    return arm.world_T_mrf


def test_servo_compliance_is_the_first_order_deflection_under_a_wrench() -> None:
    """``C = J Kp^-1 J^T``: a wrench F at the MRF deflects the servos by Kp^-1 J^T F; the MRF moves by C F."""
    arm = load_arm("panda")
    arm.set_mrf(pin.SE3(pin.rpy.rpyToMatrix(0.2, -0.1, 0.3), np.array([0.05, -0.02, 0.1])))
    rng = np.random.default_rng(3)
    q = 0.5 * (arm.q_min + arm.q_max) + 0.3 * rng.uniform(-1, 1, arm.nv)
    kp = np.array([1500.0, 1500, 1500, 1500, 300, 300, 200])
    arm.update(q)
    k_par, _ = servo_stiffness([arm], [kp])
    compliance = np.linalg.inv(k_par)
    base = _mrf_pose(arm, q)
    for axis in range(6):
        wrench = np.zeros(6)
        wrench[axis] = 1.0
        arm.update(q)
        jac = arm.jacobian("mrf")
        r = arm.mrf_lever @ arm.world_R_mrf
        jac[:3] += np.cross(jac[3:].T, r).T
        eps = 1e-5
        dq = eps * (jac.T @ wrench) / kp
        moved = _mrf_pose(arm, q + dq)
        d = pin.log6(base.actInv(moved)).vector / eps  # MRF axes, at the MRF origin
        np.testing.assert_allclose(d, compliance @ wrench, rtol=2e-4, atol=1e-9)


def test_two_arms_in_parallel_and_in_series() -> None:
    run = BeamInsertion(load_beam_task(task_file("beam_insertion")), video=False)
    run.loop.start()
    kp = [run.plant.gains.kp[run.plant.joint_index(a)] for a in run.arms]
    k_par, k_ser = servo_stiffness(run.arms, kp)
    c = [np.linalg.inv(servo_stiffness([a], [k])[0]) for a, k in zip(run.arms, kp, strict=True)]
    np.testing.assert_allclose(k_par, np.linalg.inv(c[0]) + np.linalg.inv(c[1]), rtol=1e-10)
    np.testing.assert_allclose(k_ser, np.linalg.inv(c[0] + c[1]), rtol=1e-10)
    assert np.all(np.diag(k_ser) < np.diag(k_par))
    with pytest.raises(InputShapeError, match="servo gains"):
        servo_stiffness(run.arms, [kp[0], -kp[1]])
    gains = margin_gains(run, 0.5)
    model = ForceLoopModel(run.dt)
    l_mono = model.monotone_gain_bound()
    loop = gains / 2 * np.diag(k_par) * run.dt  # the common loop's gain per axis
    np.testing.assert_allclose(loop, 0.5 * l_mono, rtol=1e-12)
    # Separate mode: each arm alone is a contact loop with K_c = K_F against its own servos.
    alone = separate_margin_gains(run, 0.3)
    for g, a, k in zip(alone, run.arms, kp, strict=True):
        np.testing.assert_allclose(g * np.diag(servo_stiffness([a], [k])[0]) * run.dt, 0.3 * l_mono, rtol=1e-12)
    # The closed chain: k_cc = 11.2 diag(K_ser); beta puts 2 beta K_F k_cc dt at the margin, capped at 1.
    k_cc = closed_chain_model(k_ser)
    np.testing.assert_array_equal(k_cc, CLOSED_CHAIN_FACTOR * np.diag(k_ser))
    assert CLOSED_CHAIN_FACTOR == 11.2
    for margin in (0.5, 0.2):
        beta = model_differential(run, gains, margin)
        closed = np.minimum(1.0, margin * l_mono / (2.0 * gains * CLOSED_CHAIN_FACTOR * np.diag(k_ser) * run.dt))
        np.testing.assert_allclose(beta, closed, rtol=1e-12, atol=0)
        assert np.any(beta < 1.0) and np.all(beta > 0.0)
        d_loop = 2.0 * beta * gains * k_cc * run.dt
        np.testing.assert_allclose(d_loop[beta < 1.0], margin * l_mono, rtol=1e-12)
    with pytest.raises(InputShapeError, match="k_ser"):
        closed_chain_model(np.eye(5))


class _Arm:
    """A stand-in arm whose "joint rates" are its MRF twist in MRF axes; it reports that twist in World axes."""

    def __init__(self, rot: np.ndarray) -> None:
        self.world_R_mrf = rot

    def mrf_twist_values(self, qdot: np.ndarray) -> tuple[float, ...]:
        q = np.asarray(qdot, dtype=float)
        return tuple(np.concatenate([self.world_R_mrf @ q[:3], self.world_R_mrf @ q[3:]]).tolist())


def test_online_contact_and_closed_chain_stiffness_from_springs() -> None:
    """A payload on a contact spring k and held through grasp springs: both estimates are exact."""
    dt, k, k_cc = 0.004, np.array([2e4, 1e4, 3e4, 50.0, 80.0, 20.0]), np.array([5e3, 4e3, 6e3, 30.0, 40.0, 10.0])
    est = CellStiffness(dt)
    rot = pin.rpy.rpyToMatrix(0.3, -0.7, 1.1)  # the shared MRF's axes in World
    arms = [_Arm(rot), _Arm(rot)]
    x = np.zeros((2, 6))
    rng = np.random.default_rng(0)
    for _ in range(400):
        qd = rng.uniform(-1.0, 1.0, (2, 6)) * np.array([0.05, 0.05, 0.05, 0.3, 0.3, 0.3])
        x += qd * dt
        common, rel = x.mean(axis=0), x[0] - x[1]
        total = -k * common - np.array([0, 0, 20.0, 0, 0, 0]) - 5.0  # loaded on every axis
        internal = -k_cc * rel
        wrenches = np.array([total / 2 + internal, total / 2 - internal])
        est.update(arms, wrenches, list(qd))
    np.testing.assert_allclose(est.contact_stiffness, k, rtol=1e-6)
    np.testing.assert_allclose(est.closed_chain_stiffness, k_cc, rtol=1e-6)
    est.reset()
    assert not est.contact_stiffness.any() and not est.closed_chain_stiffness.any()
    with pytest.raises(InputShapeError):
        est.update(arms, np.zeros((2, 5)), list(np.zeros((2, 6))))


def _in_force_phase(text: str, old: str, new: str) -> str:
    """``text`` with the force phase's ``old`` (its last occurrence, after ``[fma]``'s) replaced by ``new``."""
    head, sep, tail = text.rpartition(old)
    assert sep, old
    return head + new + tail


def test_force_phase_takes_gains_or_a_margin(tmp_path) -> None:
    text = task_file("beam_insertion").read_text()
    for name in ("beam_node_a_ref.png", "beam_node_b_ref.png"):
        (tmp_path / name).write_bytes((task_file("beam_insertion").parent / name).read_bytes())
    path = tmp_path / "t.toml"
    path.write_text(_in_force_phase(text, "\nmargin = 0.5\n", "\nmargin = 0.5\ngains = 0.001\n"))
    with pytest.raises(TaskScriptError, match="not both") as info:
        load_beam_task(path)
    assert info.value.field == "phase[2].margin"
    path.write_text(_in_force_phase(text, "\nmargin = 0.5\n", "\n"))
    with pytest.raises(TaskScriptError, match="unless the phase names a margin") as info:
        load_beam_task(path)
    assert info.value.field == "phase[2].gains"
    path.write_text(_in_force_phase(text, "\nmargin = 0.5\n", "\nmargin = 1.5\n"))
    with pytest.raises(TaskScriptError, match="margin") as info:
        load_beam_task(path)
    assert info.value.field == "phase[2].margin"
    task = load_beam_task(task_file("beam_insertion"))
    assert task.phases[-1].margin == 0.5 and task.fma_margin == 0.5


class _StiffContact:
    """A stand-in online estimate: a contact 100 times stiffer than the servos' model."""

    def __init__(self, k: np.ndarray) -> None:
        self.contact_stiffness = k
        self.closed_chain_stiffness = np.zeros(6)

    def update(self, *args: object) -> None:
        pass

    def reset(self) -> None:
        pass


def test_online_stiffness_caps_the_margin_gains(tmp_path) -> None:
    """A force phase with a margin lowers its gains when the online contact estimate exceeds the model."""
    import dataclasses
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "problems" / "campaigns" / "beam_force.toml"
    task = load_beam_task(path)
    phase = dataclasses.replace(task.phases[-1], gains=(), margin=0.5, timeout=0.2)
    task = dataclasses.replace(task, phases=(phase,))
    nominal = BeamInsertion(task, video=False)
    report = nominal.run()
    kp = [nominal.plant.gains.kp[nominal.plant.joint_index(a)] for a in nominal.arms]
    k_par, _ = servo_stiffness(nominal.arms, kp)
    stiff = BeamInsertion(task, video=False)
    stiff.stiffness = _StiffContact(100.0 * np.diag(k_par))  # type: ignore[assignment]
    capped = stiff.run()
    g0, g1 = report.phases[0].force_gains, capped.phases[0].force_gains
    assert np.all(np.isfinite(g0)) and np.all(g1 < g0)
    np.testing.assert_allclose(g1 / g0, 0.01, rtol=0.05)  # the loop gain kept at the margin: K k constant
