"""The beam cell's compiled per-step code (``qprate/_native/cell_fma.c``) against its Python oracle.

The oracle is the loop's step as it was written in Python before it was compiled
(:class:`PythonBeamCellLoop`, :func:`record_step_oracle`): both sensors' ``read``, both force
sources' ``set_wrench`` / ``set_desired`` / ``contact_wrench`` / ``contribution_into``, the load
balancing, :meth:`FmaSplit.combine`, the MRF -> CRF rotation, the summing, the plant command and
the log row. The compiled step sums every small product in the order of OpenBLAS's AVX2 kernels
for the loop's array layouts, but OpenBLAS picks its kernel by CPU (AVX-512 sums otherwise), so
the closed loops are compared to :data:`LOOP_REL` of each field (every configuration of the loop,
40 steps) and random inputs of each compiled function to 1e-12 relative; bad arguments raise.
"""

from __future__ import annotations

import copy
import functools
import math
import pickle
from time import perf_counter
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate._arm_kinematics import IDENTITY3
from qprate._native import _kernel
from qprate.errors import InvalidParameterError, NonFiniteInputError, PlantError
from qprate.multiarm.beam_log import BeamLog, held_result, record_result
from qprate.multiarm.beam_scene import BEAM_MASS, PREFIXES, BeamScene, tool_ik
from qprate.multiarm.cell import Divergence
from qprate.multiarm.distributed import check_twists
from qprate.multiarm.fma_split import FmaSplit
from qprate.multiarm.load_balance import GRAVITY as _GRAVITY
from qprate.multiarm.load_balance import weight_wrench
from qprate.multiarm.motion import SeparateMotion, SharedMotion, hold
from qprate.multiarm.plant_loop import BeamCellLoop, CalibrationError
from qprate.multiarm.result import CellStepResult
from qprate.safety import SafeCellController
from qprate.sources.base import rotation_between
from qprate.sources.force import BATCH_SIZE, CONSTS_SIZE, ForceSource

_G = tuple(_GRAVITY.tolist())
BEAM_CENTRE = np.array([0.45, 0.0, 0.30])
FIELDS = ("time", "wrench_S", "f_mrf", "f_des", "force_world", "squeeze", "internal", "divergence", "mrf_error",
          "beam_pos", "twist_mismatch", "reestimated", "qdot", "joint", "welded", "load_scale", "arm_error")


# ---------------------------------------------------------------------------- the oracle
class PythonBeamCellLoop(BeamCellLoop):
    """:class:`BeamCellLoop` with the step in plain Python (numpy and the sources' own methods)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._corrections = np.zeros((2, 6))
        self._f_p = np.zeros(6)
        self._fdes = np.zeros((2, 6))
        self._twists = np.zeros((2, 6))

    def step(self, shared: Any) -> Any:
        assert self.controller is not None, "call start() first"
        wall = perf_counter()
        plant, cell, log, arms = self.plant, self.cell, self.log, self.arms
        t = plant.time
        q_all = plant.read_joints().take(self._idx_all)
        q_all += self._delta_all
        qs = [q_all[sl] for sl in self._arm_slices]  # views of one new array
        safety = self.safety
        phased = safety is None or self._phased
        if phased:  # phase 1 once: the sources below and the solve use the same kinematics
            (self.controller if safety is None else safety).update(qs)
        else:
            for arm, q in zip(arms, qs, strict=True):
                arm.update_trusted(q)  # encoder readings: finite floats; the supervisor checks them again
        joint = cell.mode == "joint"
        xs = check_twists(cell, shared(t, cell), self._rows)  # (2, 6): the shared twist repeated, or one per arm
        k = log.count
        wrench = log.wrench_S[k]
        forces = self.forces
        for i, s in enumerate(self.scene.sensors):
            s.read(out=wrench[i])
            forces[i].set_wrench(wrench[i], t)
        fdes = self._fdes
        if joint:
            # Load balancing: F_p in MRF axes for the current orientation, F_DES,i = map_i F_p.
            f_p = weight_wrench(BEAM_MASS, self.mrf_com, arms[0].world_R_mrf, out=self._f_p)
            f_p *= self.load_scale
            f_p += self.task_wrench
            np.matmul(self._share_map, f_p, out=fdes)
        else:
            fdes[:] = 0.0  # nothing to carry: FMA only yields to contact
        corr = self._corrections
        f_mrf = log.f_mrf[k]
        split = self.fma_split if joint and self._per_arm and self.fma else None
        coords = "crf" if split is None else "mrf"
        for i, (arm, fs) in enumerate(zip(arms, forces, strict=True)):
            fs.set_desired(fdes[i])
            np.negative(fs.contact_wrench(arm), out=f_mrf[i])  # F_MRF,i = -contact (applied_wrench)
            if self.fma:
                fs.contribution_into(arm, t, coords, corr[i])
            else:
                corr[i] = 0.0
        if split is not None:  # common and differential parts (qprate.multiarm.fma_split), back to CRF axes
            split.combine(corr, corr)
            for i, arm in enumerate(arms):
                np.dot(corr[i].reshape(2, 3), rotation_between(arm, "mrf", "crf").T, out=corr[i].reshape(2, 3))
        if joint and not self._per_arm:
            command = xs[0] + corr.mean(axis=0)  # the common part of the corrections (module doc)
        else:
            command = np.add(xs, corr, out=self._twists)
        if safety is not None:
            self.last_safety = safety.step_updated(command, "crf", t=t) if phased else \
                safety.step(command, "crf", qs, t=t)
            res = self.last_safety.result
            if res is None:  # the safety layer holds every arm at its commanded angles
                res = held_result(self.controller.q_cmd)
        else:
            self.controller.solve(command, "crf")
            res = self.controller.commit()
        if res.reestimated:
            self._payload_T_grasps = self._grasps_after_reestimate()
            self._rebalance()
        if self._all_servos:  # the arms' joints are the plant's servo joints, in plant order: one command
            q_ref = np.concatenate(res.q_cmd)
            q_ref -= self._delta_all
            plant.command(q_ref)
        else:
            for i, arm in enumerate(arms):
                plant.command(res.q_cmd[i] - self._delta[i], arm)
        record_step_oracle(log, self.scene, k, t, res, shared, fdes, self.load_scale, joint)
        log.cycle_time[k] = perf_counter() - wall
        wall = perf_counter()
        plant.step()
        log.physics_time[k] = perf_counter() - wall
        self.last = res
        return res



def record_step_oracle(log: BeamLog, scene: Any, k: int, t: float, res: CellStepResult, shared: Any,
                f_des: np.ndarray, load_scale: float, joint: bool) -> None:
    """Fill row ``k`` of ``log`` after a step (its ``wrench_S`` and ``f_mrf`` are already set).

    Args:
        log: the loop's log.
        scene: the plant scene (plant-side beam pose and sensor orientations).
        k: the row.
        t: plant time of the measurement [s].
        res: the step's result.
        shared: the step's command (a :class:`SharedMotion` or :class:`SeparateMotion` logs its errors).
        f_des: ``(2, 6)`` the arms' ``F_DES,i`` (MRF axes, MRF origin) [N, N m].
        load_scale: fraction of the beam's weight carried [-].
        joint: whether the cell was in joint mode.
    """
    log.time[k] = t
    log.f_des[k] = f_des
    d = scene.plant.data
    (s1, s2) = scene.sensors
    xmat = d.site_xmat
    # Force part of the compensated reading (ToolLoad.compensate) in World axes on the beam:
    # -World_R_S (f_S - m S_R_World g) = m g - World_R_S f_S (one arm's force_world row each).
    fw1 = _applied_force(xmat[s1.site_id].tolist(), log.wrench_S[k, 0, :3].tolist(), s1.tool.mass)
    fw2 = _applied_force(xmat[s2.site_id].tolist(), log.wrench_S[k, 1, :3].tolist(), s2.tool.mass)
    log.force_world[k] = (fw1, fw2)
    b = d.xmat[scene.beam_body].tolist()  # World_R_beam, row-major: beam axes are its columns
    f1x, f1y, f1z = (fw1[0] * b[0] + fw1[1] * b[3] + fw1[2] * b[6], fw1[0] * b[1] + fw1[1] * b[4] + fw1[2] * b[7],
                     fw1[0] * b[2] + fw1[1] * b[5] + fw1[2] * b[8])
    f2x, f2y, f2z = (fw2[0] * b[0] + fw2[1] * b[3] + fw2[2] * b[6], fw2[0] * b[1] + fw2[1] * b[4] + fw2[2] * b[7],
                     fw2[0] * b[2] + fw2[1] * b[5] + fw2[2] * b[8])
    log.internal[k] = (0.5 * (f1x - f2x), 0.5 * (f1y - f2y), 0.5 * (f1z - f2z))
    log.squeeze[k] = 0.5 * (f2x - f1x)
    div = res.divergence
    row = log.divergence[k]
    if div is None:
        row[0] = row[1] = np.nan
    else:
        row[0], row[1] = div.position, div.angle
    if isinstance(shared, SharedMotion):
        log.mrf_error[k] = shared.error
    elif isinstance(shared, SeparateMotion):
        log.arm_error[k] = shared.errors
    log.qdot[k] = res.qdot
    log.joint[k] = joint
    log.welded[k] = scene.grasped
    log.load_scale[k] = load_scale
    log.beam_pos[k] = d.xpos[scene.beam_body]
    log.twist_mismatch[k] = res.twist_mismatch
    log.reestimated[k] = res.reestimated
    log.count = k + 1


def _applied_force(r: list[float], f: list[float], mass: float) -> tuple[float, float, float]:
    """``m g - World_R_S f`` for ``World_R_S`` row-major ``r`` (9 floats) and the sensed force ``f`` [N]."""
    gx, gy, gz = _G
    return (mass * gx - (r[0] * f[0] + r[1] * f[1] + r[2] * f[2]),
            mass * gy - (r[3] * f[0] + r[4] * f[1] + r[5] * f[2]),
            mass * gz - (r[6] * f[0] + r[7] * f[1] + r[8] * f[2]))


# ---------------------------------------------------------------------------- closed loops
STEPS = 40


@functools.cache
def grasp_configurations() -> tuple[np.ndarray, np.ndarray]:
    """Joint angles putting each tool tip on its grasp site, tool axis down (plant = nominal model)."""
    guesses = (np.array([-0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8]), np.array([0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8]))
    out = []
    for prefix, y, guess in zip(PREFIXES, (0.4, -0.4), guesses, strict=True):
        arm = qprate.load_arm("dual_panda", prefix)
        tip = pin.SE3(np.diag([1.0, -1.0, -1.0]), BEAM_CENTRE + np.array([0.0, y, 0.025]))
        out.append(tool_ik(arm, f"{prefix}tool_tip", tip, guess))
    return out[0], out[1]


def make(cls: type, scene_kwargs: dict | None = None, **kwargs: Any) -> BeamCellLoop:
    scene = BeamScene(pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, np.pi / 2), BEAM_CENTRE), **(scene_kwargs or {}))
    loop = cls(scene, grasp_configurations(), steps=STEPS + 5, **kwargs)
    loop.start()
    return loop


def wobble(t: float, cell: Any) -> np.ndarray:
    """A joint-mode twist that is not a SharedMotion [m/s, rad/s]."""
    return np.array([0.02 * math.sin(9 * t), 0.01, -0.01 * math.cos(7 * t), 0.03, -0.02 * math.sin(5 * t), 0.01])


def configure(loop: BeamCellLoop, case: str) -> Any:
    """Set ``loop`` up for ``case``; returns the command of its steps."""
    if case == "split":
        loop.set_fma_split(FmaSplit(np.array([0.5, 0.2, 1.0, 0.0, 0.7, 0.3])))
    elif case == "split_capped":
        loop.set_fma_split(FmaSplit(np.full(6, 0.4), max_linear=2e-4, max_angular=5e-4))
    elif case == "fma_off":
        loop.set_fma(False)
    elif case == "task":
        loop.task_wrench[:] = (0.5, -1.0, -3.0, 0.05, 0.1, -0.02)
        loop.set_load_scale(0.6)
        loop.forces[1].disable()
    elif case == "bias":
        for sensor, b in zip(loop.scene.sensors, ([0.5, -0.2, 1.0, 0.01, 0.0, -0.02], [0.0, 0.3, -0.6, 0.0, 0.02, 0.0]),
                             strict=True):
            sensor.bias = b  # a list: validated and kept as a read-only array
    elif case == "gains":
        loop.forces[0].set_gains(np.array([0.004, 0.001, 0.003, 0.02, 0.0, 0.01]))
    if case == "separate":
        loop.release()
        return None  # built per step (after the release: the grasp frames)
    return wobble if case in ("wobble", "mean", "coupled", "split_capped") else hold(loop.cell.world_T_mrf())


CASES = {
    "hold": ({}, {}),
    "wobble": ({}, {}),
    "split": ({}, {}),
    "split_capped": ({}, {}),
    "fma_off": ({}, {}),
    "task": ({}, {}),
    "gains": ({}, {}),
    "bias": ({}, {}),
    "mean": ({}, {"fma_combine": "mean"}),
    "coupled": ({}, {"method": "coupled"}),
    "supervisor": ({}, {"supervisor": SafeCellController}),
    "calibration": ({}, {"calibration": CalibrationError(joint_offsets=np.linspace(-2e-3, 2e-3, 14).reshape(2, 7))}),
    "noisy": ({"sensor_noise": 0.3, "seed": 5}, {}),
    "separate": ({}, {}),
}


def run_pair(case: str, bad_rows: tuple[int, ...] = ()) -> tuple[BeamCellLoop, BeamCellLoop]:
    scene_kwargs, kwargs = CASES[case]
    loops = [make(cls, scene_kwargs, **kwargs) for cls in (BeamCellLoop, PythonBeamCellLoop)]
    commands = [configure(loop, case) for loop in loops]
    for k in range(STEPS):
        for loop, cmd in zip(loops, commands, strict=True):
            if k in bad_rows:  # a non-finite F/T reading of arm k % 2 (dropped, status bad_sample)
                s = loop.scene.sensors[k % 2]
                loop.plant.data.sensordata[s.addresses[0] + k % 3] = np.nan
            if cmd is None:
                tips = [a.world_T_mrf for a in loop.arms]
                cmd = SeparateMotion(tips, [t * pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.01])) for t in tips],
                                     loop.plant.time, 0.2)
                commands[loops.index(loop)] = cmd
            loop.step(cmd)
    return loops[0], loops[1]


#: Relative tolerance of the closed-loop comparison: the compiled step sums some small products in
#: another order than numpy's BLAS kernel for this CPU (a few ulps per step), and the loop carries
#: such differences on; over ``STEPS`` steps they stay many orders of magnitude below this, while a
#: wrong formula (a gain, a sign, a frame) moves the logged fields by far more.
LOOP_REL = 1e-9


def assert_close(a: np.ndarray, b: np.ndarray, name: str) -> None:
    """``a`` equals ``b`` to :data:`LOOP_REL` of the field's own magnitude (NaN where NaN)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, name
    assert np.array_equal(np.isnan(a), np.isnan(b)), name
    scale = float(np.nanmax(np.abs(b), initial=0.0))
    np.testing.assert_allclose(a, b, rtol=LOOP_REL, atol=LOOP_REL * scale + 1e-300, equal_nan=True, err_msg=name)


def assert_same(fast: BeamCellLoop, plain: BeamCellLoop) -> None:
    assert fast.log.count == plain.log.count == STEPS
    for name in FIELDS:
        a, b = fast.log.view(name), plain.log.view(name)
        if a.dtype == bool:
            assert np.array_equal(a, b), name
        else:
            assert_close(a, b, name)
    assert_close(fast.plant.reference, plain.plant.reference, "plant.reference")
    t = fast.plant.time
    for i in range(2):
        f, p = fast.forces[i], plain.forces[i]
        arm_f, arm_p = fast.arms[i], plain.arms[i]
        assert (f.bad_samples, f.enabled) == (p.bad_samples, p.enabled)
        assert_close(f.reading, p.reading, "reading")
        assert_close(f.desired, p.desired, "desired")
        assert_close(f.contact_wrench(arm_f), p.contact_wrench(arm_p), "contact_wrench")
        assert_close(f.error(arm_f), p.error(arm_p), "error")
        out_f, out_p = f.contribution(arm_f, t), p.contribution(arm_p, t)
        assert (out_f.status, out_f.valid) == (out_p.status, out_p.valid)
        assert_close(out_f.rate, out_p.rate, "rate")


@pytest.mark.parametrize("case", list(CASES))
def test_closed_loop_matches_python(case: str) -> None:
    """Every configuration of the loop: the compiled step's log and sources equal the Python step's (to LOOP_REL)."""
    fast, plain = run_pair(case)
    assert_same(fast, plain)
    log = fast.log
    force = np.linalg.norm(log.view("wrench_S")[:, :, :3], axis=-1)
    assert np.any(log.view("qdot")) and np.all(force > 1.0)  # a loop that moves and senses
    assert np.any(log.view("f_des")) == (case != "separate")


def test_bad_samples_match_python() -> None:
    """Non-finite readings are dropped (bad_sample, zero FMA) exactly as by ForceSource.set_wrench."""
    fast, plain = run_pair("split", bad_rows=(3, 4, 10, 11, 12))
    assert_same(fast, plain)
    assert fast.forces[0].bad_samples == 3 and fast.forces[1].bad_samples == 2
    assert np.isnan(fast.log.wrench_S[3, 1]).any() and np.isnan(fast.log.wrench_S[4, 0]).any()


def test_bad_sample_status_and_zero_correction() -> None:
    """A bad reading at the last step: that source reports bad_sample and contributes zero."""
    fast, plain = run_pair("hold", bad_rows=(STEPS - 1,))
    assert_same(fast, plain)
    arm, fs = fast.arms[(STEPS - 1) % 2], fast.forces[(STEPS - 1) % 2]
    out = fs.contribution(arm, fast.plant.time)
    assert out.status == "bad_sample" and not out.valid and not np.any(out.rate)


def test_encoder_resolution_matches_python() -> None:
    """Quantised encoders: the compiled read rounds as numpy.round (ties to even)."""
    loops = [make(cls) for cls in (BeamCellLoop, PythonBeamCellLoop)]
    for loop in loops:
        loop.plant.encoder_resolution = 1e-4
    cmds = [hold(loop.cell.world_T_mrf()) for loop in loops]
    for _ in range(STEPS):
        for loop, cmd in zip(loops, cmds, strict=True):
            loop.step(cmd)
    assert_same(*loops)


def test_bad_commands_raise_before_anything_is_written() -> None:
    loop = make(BeamCellLoop)
    cmd = hold(loop.cell.world_T_mrf())
    loop.step(cmd)
    readings = [fs.reading for fs in loop.forces]
    ref = loop.plant.reference
    with pytest.raises(NonFiniteInputError):
        loop.step(lambda t, cell: np.array([0.0, np.nan, 0.0, 0.0, 0.0, 0.0]))
    with pytest.raises(qprate.errors.InputShapeError):
        loop.step(lambda t, cell: np.zeros(5))
    assert loop.log.count == 1 and np.array_equal(loop.plant.reference, ref)
    assert all(np.array_equal(r, fs.reading) for r, fs in zip(readings, loop.forces, strict=True))
    assert all(fs.bad_samples == 0 for fs in loop.forces)
    loop.step(lambda t, cell: [0.0, 0.001, 0.0, 0.0, 0.0, 0.0])  # a list is converted, as by check_twists
    assert loop.log.count == 2
    loop.task_wrench = np.array([0.0, 0.0, np.inf, 0.0, 0.0, 0.0])
    with pytest.raises(NonFiniteInputError), np.errstate(invalid="ignore"):  # the check sums inf - inf
        loop.step(cmd)
    assert loop.log.count == 2


# ---------------------------------------------------------------------------- the compiled functions
def oracle_fma_step(scene: tuple, bufs: list[np.ndarray], t: float, x: np.ndarray, srcs: list, biases: list,
                    rw: list, rm: list, rc: list, share: np.ndarray, com: np.ndarray, mass: float, scale: float,
                    tw: np.ndarray, split: FmaSplit | None, joint: bool, per_arm: bool, fma: bool) -> dict:
    """The step of ``cell_fma_step`` in plain numpy (the loop's former Python code, inputs as arrays)."""
    sd, site_xmat, xmat, xpos, ints, tool_mass, eq_active, identity = scene
    out: dict[str, Any] = {"accepted": [], "w": np.zeros((2, 6)), "f_mrf": np.zeros((2, 6))}
    corr = np.zeros((2, 6))
    for i in range(2):
        fa, ta = ints[2 * i], ints[2 * i + 1]
        w = biases[i] - np.concatenate([sd[fa:fa + 3], sd[ta:ta + 3]])
        out["w"][i] = w
        ok = bool(np.all(np.isfinite(w)))
        out["accepted"].append(ok)
        if ok:
            bufs[3 * i][:] = w
        X, XG, g, gains, enabled = srcs[i]
        contact = X @ bufs[3 * i] - XG @ (g @ rw[i])
        bufs[3 * i + 1][:] = contact
        out["f_mrf"][i] = -contact
    if joint:
        f_p = weight_wrench(mass, com, rm[0], out=np.zeros(6)) * scale + tw
        fdes = share @ f_p
    else:
        fdes = np.zeros((2, 6))
    out["f_des"] = fdes
    for i in range(2):
        bufs[3 * i + 2][:] = fdes[i]
        X, XG, g, gains, enabled = srcs[i]
        if fma and enabled and out["accepted"][i]:
            rate = gains * (fdes[i] + bufs[3 * i + 1])
            if np.all(np.isfinite(rate)):
                corr[i] = rate
    rots = [rm[i] if rc[i] is None or rc[i] is identity else rc[i] @ rm[i] for i in range(2)]
    if split is not None and joint and per_arm and fma:
        corr = split.combine(corr, np.zeros((2, 6)))
    corr = np.array([(c.reshape(2, 3) @ r.T).reshape(6) for c, r in zip(corr, rots, strict=True)])
    xs = np.broadcast_to(x, (2, 6)) if joint else x
    out["command"] = xs[0] + corr.mean(axis=0) if joint and not per_arm else xs + corr
    fw = [tool_mass[i] * np.array(_G) - site_xmat[ints[4 + i]].reshape(3, 3) @ out["w"][i, :3] for i in range(2)]
    b = xmat[ints[6]].reshape(3, 3)
    f1, f2 = b.T @ fw[0], b.T @ fw[1]
    out.update(force_world=np.array(fw), internal=0.5 * (f1 - f2), squeeze=0.5 * (f2[0] - f1[0]),
               beam_pos=xpos[ints[6]].copy(), welded=bool(eq_active[ints[7]] and eq_active[ints[8]]))
    return out


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return pin.exp3(rng.normal(size=3))


def random_inputs(rng: np.random.Generator, joint: bool, per_arm: bool, fma: bool, with_split: bool,
                  with_crf: bool, bad: int) -> dict:
    sd = rng.normal(size=20)
    if bad >= 0:
        sd[[2, 11][bad]] = np.nan  # sensor 0's force z or sensor 1's torque y
    ints = np.array([0, 3, 8, 9 + 1, 1, 3, 2, 0, 1], dtype=np.int64)  # a non-contiguous torque for sensor 1
    scene = (sd, np.array([random_rotation(rng).ravel() for _ in range(4)]),
             np.array([random_rotation(rng).ravel() for _ in range(3)]), rng.normal(size=(3, 3)), ints,
             np.array([0.7, 0.4]), np.array([True, bool(rng.integers(2))]), IDENTITY3)
    srcs = []
    for _ in range(2):
        X = rng.normal(size=(6, 6))
        srcs.append((X, X @ rng.normal(size=(6, 3)), rng.normal(size=3), rng.uniform(0, 0.01, 6),
                     bool(rng.integers(4))))
    return {
        "scene": scene, "srcs": srcs, "t": float(rng.uniform(0, 5)),
        "x": rng.normal(size=6) if joint else rng.normal(size=(2, 6)),
        "biases": [rng.normal(size=6) for _ in range(2)],
        "rw": [np.asfortranarray(random_rotation(rng)) for _ in range(2)],
        "rm": [np.pad(random_rotation(rng), ((0, 1), (0, 1)))[:3, :3] for _ in range(2)],
        "rc": [random_rotation(rng) if with_crf else None, IDENTITY3],
        "share": rng.normal(size=(2, 6, 6)), "com": rng.normal(size=3), "mass": 2.0, "scale": float(rng.uniform()),
        "tw": rng.normal(size=6),
        "split": FmaSplit(rng.uniform(size=6), max_linear=1e-3, max_angular=2e-3) if with_split else None,
        "joint": joint, "per_arm": per_arm, "fma": fma,
    }


def new_bufs(start: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """Two sources' (18,) batch buffers (ForceSource.batch_buffers) as six (6,) views: reading, contact, desired."""
    blocks = [np.zeros(BATCH_SIZE), np.zeros(BATCH_SIZE)]
    views = [b[6 * j:6 * j + 6] for b in blocks for j in range(3)]
    for v, s in zip(views, start or [], strict=False):
        v[:] = s
    return views


def packed(src: tuple) -> np.ndarray:
    """A source's constants as ForceSource.batch_inputs packs them."""
    X, XG, g, gains, enabled = src
    return np.concatenate([np.ravel(X), np.ravel(XG), g, gains, [1.0 if enabled else 0.0, 4.0, 5.0]])


def call_compiled(inp: dict, log: BeamLog, k: int, bufs: list[np.ndarray], command: np.ndarray,
                  noise: tuple[np.ndarray, np.ndarray] = (np.zeros(6), np.zeros(6)), given: int = 0) -> int:
    blocks = tuple(bufs) if len(bufs) == 2 else (bufs[0].base, bufs[3].base)
    return _kernel.cell_fma_step(inp["scene"], log.blocks, blocks, k, inp["t"], inp["x"],
                                 packed(inp["srcs"][0]), packed(inp["srcs"][1]), *inp["biases"], *noise, *inp["rw"],
                                 *inp["rm"],
                                 *inp["rc"], inp["share"], inp["com"], inp["mass"], inp["scale"], inp["tw"],
                                 inp["split"], inp["joint"], inp["per_arm"], inp["fma"], given, 3, 3, command)


@pytest.mark.parametrize("seed", range(40))
def test_fma_step_matches_numpy_on_random_inputs(seed: int) -> None:
    rng = np.random.default_rng(seed)
    joint, per_arm, fma, with_split, with_crf = (bool(b) for b in rng.integers(2, size=5))
    bad = int(rng.integers(-2, 2))
    inp = random_inputs(rng, joint, per_arm, fma, with_split, with_crf, bad)
    log, k = BeamLog(4), int(rng.integers(4))
    start = [rng.normal(size=6) for _ in range(6)]
    bufs = new_bufs(start)
    command = np.full((2, 6), 7.0)
    code = call_compiled(inp, log, k, bufs, command)
    ref_bufs = new_bufs(start)
    ref = oracle_fma_step(inp["scene"], ref_bufs, inp["t"], inp["x"], inp["srcs"], inp["biases"], inp["rw"],
                          inp["rm"], inp["rc"], inp["share"], inp["com"], inp["mass"], inp["scale"], inp["tw"],
                          inp["split"], joint, per_arm, fma)
    assert code == int(ref["accepted"][0]) | int(ref["accepted"][1]) << 1
    tol = {"rtol": 1e-12, "atol": 1e-12}
    for got, want in zip(bufs, ref_bufs, strict=True):
        np.testing.assert_allclose(got, want, **tol)
    for i, ok in enumerate(ref["accepted"]):  # set_wrench's counters and the contact wrench's key
        state = bufs[3 * i].base[18:]
        want = [float(ok), inp["t"] if ok else 0.0, float(ok), float(not ok), float(not ok), float(ok), 3.0, 4.0, 5.0]
        assert state.tolist() == want
    np.testing.assert_array_equal(log.wrench_S[k], ref["w"])
    np.testing.assert_allclose(log.f_mrf[k], ref["f_mrf"], **tol)
    np.testing.assert_allclose(log.f_des[k], ref["f_des"], **tol)
    if joint and not per_arm:
        np.testing.assert_allclose(command[0], ref["command"], **tol)
        assert np.all(command[1] == 7.0)
    else:
        np.testing.assert_allclose(command, ref["command"], **tol)
    for name in ("force_world", "internal", "beam_pos"):
        np.testing.assert_allclose(getattr(log, name)[k], ref[name], **tol)
    np.testing.assert_allclose(log.squeeze[k], ref["squeeze"], **tol)
    assert log.time[k] == inp["t"] and log.load_scale[k] == inp["scale"]
    assert log.joint[k] == joint and log.welded[k] == ref["welded"]
    others = [r for r in range(4) if r != k]
    assert not np.any(log.wrench_S[others]) and not np.any(log.time[others])


def test_fma_step_codes_and_given_readings() -> None:
    rng = np.random.default_rng(7)
    inp = random_inputs(rng, True, True, True, False, False, -1)
    log, bufs, command = BeamLog(2), new_bufs(), np.zeros((2, 6))
    # a noisy sensor whose reading is not given: nothing written, code -2
    assert call_compiled(inp, log, 0, bufs, command, noise=(np.zeros(6), np.full(6, 0.1))) == -2
    assert not np.any(log.wrench_S) and not any(np.any(b) for b in bufs)
    # given: the reading in wrench_S[k, 1] is used as it is
    log.wrench_S[0, 1] = np.arange(6.0)
    code = call_compiled(inp, log, 0, bufs, command, noise=(np.zeros(6), np.full(6, 0.1)), given=32)
    assert code == 3 and np.array_equal(bufs[3], np.arange(6.0))
    # a non-finite twist: -1, nothing written
    log2, bufs2 = BeamLog(2), new_bufs()
    inp["x"] = np.array([0.0, 0.0, np.inf, 0.0, 0.0, 0.0])
    assert call_compiled(inp, log2, 0, bufs2, command) == -1
    assert not np.any(log2.wrench_S) and not any(np.any(b) for b in bufs2)
    # a task wrench that is no float64 (6,) array: converted as numpy would add it (a scalar is broadcast)
    inp["x"] = np.zeros(6)
    for tw, want in (([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], np.arange(1.0, 7.0)), (2.5, np.full(6, 2.5)),
                     (np.arange(6, dtype=np.float32), np.arange(6.0))):
        log3, bufs3 = BeamLog(1), new_bufs()
        call_compiled(dict(inp, tw=tw), log3, 0, bufs3, command)
        ref = oracle_fma_step(inp["scene"], new_bufs(), inp["t"], inp["x"], inp["srcs"],
                              inp["biases"], inp["rw"], inp["rm"], inp["rc"], inp["share"], inp["com"], inp["mass"],
                              inp["scale"], want, None, True, True, True)
        np.testing.assert_allclose(log3.f_des[0], ref["f_des"], rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="task_wrench"):
        call_compiled(dict(inp, tw=np.zeros(5)), BeamLog(1), 0, bufs3, command)
    # a non-finite desired wrench: bit 2, readings and contacts written, F_DES not
    inp["x"] = np.zeros(6)
    inp["tw"] = np.array([np.nan, 0.0, 0.0, 0.0, 0.0, 0.0])
    code = call_compiled(inp, log2, 1, bufs2, command)
    assert code == 3 | 4 and np.any(bufs2[0]) and np.any(bufs2[1]) and not np.any(bufs2[2])
    assert not np.any(log2.f_des)


def test_fma_step_bad_arguments() -> None:
    rng = np.random.default_rng(3)
    inp = random_inputs(rng, True, True, True, True, False, -1)
    log, bufs, command = BeamLog(2), new_bufs(), np.zeros((2, 6))
    with pytest.raises(TypeError):
        _kernel.cell_fma_step(1, 2, 3)
    with pytest.raises(ValueError, match="outside the log"):
        call_compiled(inp, log, 2, bufs, command)
    with pytest.raises(TypeError, match="command"):
        call_compiled(inp, log, 0, bufs, np.zeros((2, 6), dtype=np.float32))
    with pytest.raises(ValueError, match="command"):
        call_compiled(inp, log, 0, bufs, np.zeros((3, 6)))
    with pytest.raises(TypeError, match="writable"):
        ro = np.zeros((2, 6))
        ro.flags.writeable = False
        call_compiled(inp, log, 0, bufs, ro)
    with pytest.raises(ValueError, match="buffer"):
        call_compiled(inp, log, 0, [np.zeros(5), bufs[3].base], command)  # a (5,) buffer where an (18,) one goes
    bad = dict(inp, x=np.zeros((2, 6)))
    with pytest.raises(TypeError, match="joint mode"):
        call_compiled(bad, log, 0, bufs, command)
    with pytest.raises(TypeError, match="src0"):
        _kernel.cell_fma_step(inp["scene"], log.blocks, (bufs[0].base, bufs[3].base), 0, 0.0, np.zeros(6),
                              np.zeros(65), packed(inp["srcs"][1]), *inp["biases"], np.zeros(6), np.zeros(6),
                              *inp["rw"], *inp["rm"], *inp["rc"], inp["share"], inp["com"], 2.0, 1.0, inp["tw"], None,
                              True, True, True, 0, 3, 3, command)
    sd, sx, xm, xp, ints, tm, eq, ident = inp["scene"]
    bad = dict(inp, scene=(sd, sx, xm, xp, np.array([0, 3, 8, 99, 1, 3, 2, 0, 1]), tm, eq, ident))
    with pytest.raises(ValueError, match="sensordata"):
        call_compiled(bad, log, 0, bufs, command)
    bad = dict(inp, scene=(sd, sx, xm, xp, ints.astype(np.int32), tm, eq, ident))
    with pytest.raises(TypeError, match="iparams"):
        call_compiled(bad, log, 0, bufs, command)
    assert not np.any(log.wrench_S) and not any(np.any(b) for b in bufs)


@pytest.mark.parametrize("resolution", [0.0, 1e-3, 0.25])
def test_encoders_match_numpy(resolution: float) -> None:
    rng = np.random.default_rng(11)
    qpos = rng.normal(size=30)
    qpos[:4] = [0.125, 0.375, -0.125, 2.5 * 0.25]  # ties of the 0.25 grid: to even, as numpy.round
    qadr = rng.permutation(30)[:14].astype(np.int64)
    qadr[:4] = [0, 1, 2, 3]
    offset = rng.normal(size=14) * 1e-3
    out = np.zeros(14)
    _kernel.cell_encoders(qpos, qadr, resolution, offset, out)
    q = qpos.take(qadr)
    if resolution > 0:
        q /= resolution
        np.round(q, out=q)
        q *= resolution
    assert np.array_equal(out, q + offset)
    _kernel.cell_encoders(qpos, qadr, resolution, None, out)
    assert np.array_equal(out, q)
    with pytest.raises(TypeError):
        _kernel.cell_encoders(qpos, qadr.astype(np.int32), resolution, None, out)
    with pytest.raises(ValueError, match="outside qpos"):
        _kernel.cell_encoders(qpos[:5], qadr, resolution, None, out)
    with pytest.raises(ValueError):
        _kernel.cell_encoders(qpos, qadr, resolution, None, np.zeros(13))
    with pytest.raises(TypeError):
        _kernel.cell_encoders(qpos, qadr, "x", None, out)


def test_command_matches_numpy() -> None:
    rng = np.random.default_rng(12)
    parts = (rng.normal(size=7), rng.normal(size=14)[::2])
    offset = rng.normal(size=14)
    out = np.zeros(14)
    assert _kernel.cell_command(offset, out, parts) is True
    assert np.array_equal(out, np.concatenate(parts) - offset)
    keep = out.copy()
    assert _kernel.cell_command(offset, out, (parts[0], np.full(7, np.nan))) is False
    assert np.array_equal(out, keep)
    with pytest.raises(TypeError):
        _kernel.cell_command(offset, out, [parts[0], parts[1]])
    with pytest.raises(TypeError):
        _kernel.cell_command(offset[:3], out, parts)
    with pytest.raises(ValueError):
        _kernel.cell_command(None, np.zeros(15), parts)


def test_beam_log_fields_are_views_of_one_block() -> None:
    log = BeamLog(3)
    log.f_mrf[1, 1, 2] = 5.0
    log.reestimated[2] = True
    assert log.rows[1, 13 + 6 + 2] == 5.0 and log.flags[2, 2]
    twin = pickle.loads(pickle.dumps(log))
    twin.time[0] = 9.0
    assert twin.rows[0, 0] == 9.0 and log.time[0] == 0.0 and twin.f_mrf[1, 1, 2] == 5.0 and twin.reestimated[2]
    assert twin.blocks[0] is twin.rows


def test_log_result_matches_python() -> None:
    rng = np.random.default_rng(13)
    log = BeamLog(3)
    qdot = (rng.normal(size=7), rng.normal(size=7))
    res = CellStepResult(q_cmd=qdot, qdot=qdot, solutions=(), method="distributed", divergence=Divergence(0.5, 0.25),
                         twist_mismatch=1e-3, reestimated=True)
    err = rng.normal(size=6)
    _kernel.cell_log_result(log.blocks, 1, res, err, None)
    assert np.array_equal(log.qdot[1], np.array(qdot)) and np.array_equal(log.mrf_error[1], err)
    assert tuple(log.divergence[1]) == (0.5, 0.25) and log.twist_mismatch[1] == 1e-3 and log.reestimated[1]
    assert not np.any(log.arm_error) and not np.any(log.qdot[[0, 2]])
    errs = rng.normal(size=(2, 6))
    held = held_result(qdot)  # no divergence, NaN mismatch, not re-estimated
    _kernel.cell_log_result(log.blocks, 2, held, None, errs)
    assert np.array_equal(log.arm_error[2], errs) and np.isnan(log.divergence[2]).all()
    assert np.isnan(log.twist_mismatch[2]) and not log.reestimated[2] and not np.any(log.qdot[2])
    record_result(log, 0, res, hold(pin.SE3.Identity()))  # the Python entry: a SharedMotion's error, the count
    assert log.count == 1 and np.array_equal(log.qdot[0], log.qdot[1]) and not np.any(log.mrf_error[0])
    with pytest.raises(ValueError, match="outside the log"):
        _kernel.cell_log_result(log.blocks, 3, res, None, None)
    bad = CellStepResult(q_cmd=qdot, qdot=(qdot[0], np.zeros(6)), solutions=(), method="distributed",
                         divergence=None, twist_mismatch=0.0)
    with pytest.raises(TypeError):
        _kernel.cell_log_result(log.blocks, 0, bad, None, None)
    with pytest.raises(AttributeError):
        _kernel.cell_log_result(log.blocks, 0, object(), None, None)
    with pytest.raises(TypeError):
        _kernel.cell_log_result(log.blocks, 0, res, np.zeros(5), None)


def test_sensor_parameters_follow_bias_and_noise() -> None:
    loop = make(BeamCellLoop)
    sensor = loop.scene.sensors[1]
    params = sensor.parameters
    assert params.shape == (12,) and not params.flags.writeable and not np.any(params)
    sensor.bias = np.arange(1.0, 7.0)
    sensor.noise_std = 0.25
    assert sensor.parameters is params
    assert np.array_equal(params, np.r_[np.arange(1.0, 7.0), np.full(6, 0.25)])
    with pytest.raises(PlantError):
        sensor.noise_std = -1.0
    assert np.array_equal(params[6:], np.full(6, 0.25))  # a refused value leaves it as it was
    with pytest.raises(ValueError):
        params[0] = 9.0
    twin = copy.deepcopy(sensor)  # its own array and view of it
    twin.bias = np.zeros(6)
    assert not np.any(twin.parameters[:6]) and np.array_equal(params[:6], np.arange(1.0, 7.0))


def test_plant_wrappers_raise_plant_errors() -> None:
    loop = make(BeamCellLoop)
    sensor = loop.scene.sensors[0]
    sensor.bias = [1, 2, 3, 4, 5, 6]
    assert sensor.bias.dtype == np.float64 and not sensor.bias.flags.writeable
    for bad in ([1.0] * 5, [np.nan] * 6, "x"):
        with pytest.raises(PlantError):
            sensor.bias = bad
    with pytest.raises(PlantError):
        sensor.noise_std = -1.0
    sensor.noise_std = 0.0
    assert not sensor.noisy and np.array_equal(sensor.bias, np.arange(1.0, 7.0))
    plant = loop.plant
    out = np.zeros(plant.n)
    assert plant.read_joints_into(out) is out and np.array_equal(out, plant.read_joints())
    with pytest.raises(PlantError):
        plant.read_joints_into(np.zeros(plant.n - 1))
    ref = plant.reference
    with pytest.raises(PlantError, match="finite"):
        plant.command_joined((np.zeros(7), np.full(7, np.nan)))
    with pytest.raises(PlantError):
        plant.command_joined((np.zeros(7), np.zeros(6)))
    assert np.array_equal(plant.reference, ref)
    plant.command_joined((np.ones(7), np.full(7, 2.0)), np.full(14, 0.5))
    assert np.array_equal(plant.reference, np.r_[np.full(7, 0.5), np.full(7, 1.5)])


def test_force_source_batch_methods() -> None:
    """batch_inputs packs the source's constants; the state array is the one every method keeps its state in."""
    loop = make(BeamCellLoop)
    arms = loop.arms
    fa = ForceSource.from_tool_load(loop.scene.sensors[0].tool, 0.01, sensor=f"{PREFIXES[0]}ft_sensor")
    c = fa.batch_inputs(arms[0])
    X, XG, g = c[:36].reshape(6, 6), c[36:54].reshape(6, 3), c[54:57]
    assert c.shape == (CONSTS_SIZE,) and fa.batch_buffers().shape == (BATCH_SIZE,)
    assert np.array_equal(c[57:63], fa.gains) and np.array_equal(g, fa.gravity) and c[63] == 1.0
    assert np.array_equal(X, fa._wrench_maps(arms[0])[0]) and np.array_equal(XG, fa._wrench_maps(arms[0])[2])
    assert tuple(c[64:66]) == (arms[0].definition_version, 0)
    fa.set_gains(0.5)
    fa.disable()
    c = fa.batch_inputs(arms[0])  # refreshed: new gains, switched off
    assert np.all(c[57:63] == 0.5) and c[63] == 0.0
    fa.gravity = np.array([0.0, 0.0, -9.8])
    fa.enable()
    assert fa.batch_inputs(arms[0])[56] == -9.8
    fa.set_tool(0.5, np.array([0.0, 0.0, 0.1]))  # a new tool: new maps X G
    c = fa.batch_inputs(arms[0])
    assert np.array_equal(c[36:54].reshape(6, 3), fa._wrench_maps(arms[0])[2]) and c[65] == fa._tool_version
    fw = ForceSource(0.01)  # sensor at the wrist: the maps of each arm it is asked for
    for arm in (arms[1], arms[0]):
        assert np.array_equal(fw.batch_inputs(arm)[:36].reshape(6, 6), fw._wrench_maps(arm)[0])
    fa.batch_inputs(arms[0])
    block = fa.batch_buffers()
    w = np.array([1.0, -2.0, 30.0, 0.1, 0.2, -0.3])
    assert fa.set_wrench(w, 1.0) and np.array_equal(block[:6], w) and fa.reading is not None
    fa.set_desired(np.arange(6.0))
    assert fa.batch_buffers() is block and np.array_equal(block[12:18], np.arange(6.0))
    assert np.array_equal(fa.contact_wrench(arms[0]), block[6:12])
    assert not fa.set_wrench(np.full(6, np.nan), 1.1) and fa.bad_samples == 1
    assert fa.contribution(arms[0], 1.1).status == "bad_sample"
    fa.bad_samples = 0
    assert fa.bad_samples == 0
    with pytest.raises(InvalidParameterError):
        fa.bad_samples = -1
    twin = copy.deepcopy(fa)  # a copy keeps its state in its own array, views included
    twin.set_desired(np.ones(6))
    assert np.array_equal(twin.batch_buffers()[12:18], np.ones(6)) and np.array_equal(fa.desired, np.arange(6.0))
    assert np.array_equal(twin.reading, fa.reading)


def test_fma_split_constants() -> None:
    s = FmaSplit(np.full(6, 0.5), max_linear=0.01)
    beta, lin, ang, capped = s.constants
    assert beta is s.differential and lin == 0.01 and math.isinf(ang) and capped
    assert not FmaSplit(np.full(6, 0.5)).constants[3]
