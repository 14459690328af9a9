"""Strict tests of the control cycle's internals against exact oracles.

* The arm's per-update kinematics (``qprate/_arm_kinematics.py``): every kept value equals a fresh
  Pinocchio computation on a new ``pin.Data`` and follows every update, MRF and CRF redefinition.
* The kernel's integration of committed rates (``RateKernel.integrate``) against the specification's
  NumPy integration (``StepEngine.integrate``), bit for bit.
* The kernel's Cholesky proof ``sigma_above`` and the singularity monitor's ``proves_normal`` against
  the smallest singular value of ``np.linalg.svd``.
* ``RateSource.contribution_into`` against ``change_coords`` of ``contribution`` (to 1e-12: NumPy's products).
* The force source's validated properties and the joystick's read-only deadband.
* A separate-mode cell step against one-arm controllers.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import qprate
from qprate.errors import InputShapeError, InvalidParameterError, NonFiniteInputError, QprateError
from qprate.multiarm import Cell, DistributedCellController
from qprate.qp.compiled import CompiledEngine, kernel_module
from qprate.qp.engine import StepEngine
from qprate.qp.step import StepBatch
from qprate.safety.singularity import SingularityLevel, SingularityMonitor
from qprate.sources import ForceSource, JoystickSource, PositionSource
from qprate.sources.base import COORDS, change_coords

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
TOL = 1e-12
DT = 2e-3
K = kernel_module()
FAST = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                suppress_health_check=list(HealthCheck))


def random_se3(rng: np.random.Generator, scale: float = 0.2) -> pin.SE3:
    """A random rigid transform: rotation from a random axis-angle, translation in ``[-scale, scale]^3`` [m]."""
    return pin.SE3(pin.exp3(rng.uniform(-np.pi, np.pi, 3) / np.sqrt(3.0)), rng.uniform(-scale, scale, 3))


def mid_chain_frame(arm: qprate.Arm) -> str:
    """A body frame moving with joint 3 of the arm (a moving CRF)."""
    return next(f.name for f in arm.model.frames if f.parentJoint == 3 and f.type == pin.FrameType.BODY)


# ============================================================================ 1. per-update kinematics
class Fresh:
    """The arm's kinematics at ``q`` on a new ``pin.Data`` (nothing shared with the arm)."""

    def __init__(self, arm: qprate.Arm, q: np.ndarray) -> None:
        self.data = arm.model.createData()
        pin.computeJointJacobians(arm.model, self.data, q)
        pin.updateFramePlacements(arm.model, self.data)
        self.jac = pin.getFrameJacobian(arm.model, self.data, arm.wrist_id, LWA)
        self.wrist = self.data.oMf[arm.wrist_id].copy()
        self.mrf = self.wrist * arm.wrist_T_mrf
        self.lever = self.wrist.rotation @ arm.wrist_T_mrf.translation
        self.base_R = self.data.oMf[arm.model.getFrameId(arm.base_frame)].rotation.copy()

    def crf_R_world(self, arm: qprate.Arm) -> np.ndarray:
        frame = arm.crf_frame
        if frame is None:
            fixed = arm.crf_fixed_pose
            assert fixed is not None
            return fixed.rotation.T
        return self.data.oMf[arm.model.getFrameId(frame)].rotation.T

    def mrf_twist(self, qdot: np.ndarray) -> np.ndarray:
        """``v_M = v_W + w x r``: the MRF-origin twist from the wrist Jacobian, World axes."""
        tw = self.jac @ qdot
        return np.concatenate([tw[:3] + np.cross(tw[3:], self.lever), tw[3:]])


def assert_kinematics(arm: qprate.Arm, q: np.ndarray, qdot: np.ndarray) -> None:
    """Every per-update value of ``arm`` (updated at ``q``) equals the fresh computation, twice (kept values)."""
    f = Fresh(arm, q)
    for _ in range(2):  # the second read returns the kept values
        np.testing.assert_allclose(arm.world_jacobian, f.jac, rtol=0, atol=TOL)
        np.testing.assert_allclose(arm.jacobian("world"), f.jac, rtol=0, atol=TOL)
        np.testing.assert_allclose(arm.world_R_wrist, f.wrist.rotation, rtol=0, atol=TOL)
        np.testing.assert_allclose(arm.world_p_wrist, f.wrist.translation, rtol=0, atol=TOL)
        np.testing.assert_allclose(arm.world_R_mrf, f.mrf.rotation, rtol=0, atol=TOL)
        np.testing.assert_allclose(arm.world_R_mrf, arm.world_T_mrf.rotation, rtol=0, atol=TOL)
        np.testing.assert_allclose(arm.mrf_lever, f.lever, rtol=0, atol=TOL)
        np.testing.assert_allclose(arm.world_p_mrf, f.mrf.translation, rtol=0, atol=TOL)
        np.testing.assert_allclose(arm.world_p_mrf, arm.world_T_mrf.translation, rtol=0, atol=TOL)
        np.testing.assert_allclose(arm.mrf_offset, arm.wrist_T_mrf.translation, rtol=0, atol=0)
        np.testing.assert_array_equal(arm.q_view, q)
        np.testing.assert_allclose(np.array(arm.wrist_twist_values(qdot)), f.jac @ qdot, rtol=0, atol=TOL)
        np.testing.assert_allclose(np.array(arm.mrf_twist_values(qdot)), f.mrf_twist(qdot), rtol=0, atol=TOL)
        np.testing.assert_allclose(arm.mrf_twist(qdot), f.mrf_twist(qdot), rtol=0, atol=TOL)
        expected = {"world": np.eye(3), "base": f.base_R.T, "wrist": f.wrist.rotation.T,
                    "mrf": f.mrf.rotation.T, "crf": f.crf_R_world(arm)}
        for coords, rot in expected.items():
            np.testing.assert_allclose(arm.rotation_to(coords), rot, rtol=0, atol=TOL, err_msg=coords)


@pytest.mark.parametrize("spec", ["panda", "puma560"])
def test_per_update_values_equal_fresh_pinocchio_at_random_configurations(spec: str) -> None:
    arm = qprate.load_arm(spec)
    rng = np.random.default_rng(1)
    arm.set_mrf(random_se3(rng))
    arm.set_crf(random_se3(rng, 1.0))
    for k in range(25):
        q = arm.random_configuration(rng)
        qdot = rng.uniform(-1.0, 1.0, arm.nv)
        (arm.update if k % 2 else arm.update_trusted)(q)
        assert_kinematics(arm, q, qdot)


def test_stale_values_are_never_returned_across_redefinitions_and_updates() -> None:
    """Reads between every change: a value kept past its invalidation would fail the comparison."""
    arm = qprate.load_arm("panda")
    rng = np.random.default_rng(2)
    q1, q2, q3, q4 = (arm.random_configuration(rng, 0.1) for _ in range(4))
    qdot = rng.uniform(-1.0, 1.0, arm.nv)  # the same object (same bytes) at every read: the wrist twist's key
    arm.update(q1)
    assert_kinematics(arm, q1, qdot)
    arm.set_mrf(random_se3(rng))  # no update: World_R_MRF, the lever, p_MRF, the twist lever must follow
    assert_kinematics(arm, q1, qdot)
    arm.set_mrf("tool_tip")
    assert_kinematics(arm, q1, qdot)
    arm.update(q2)  # a new q, the same rates: the kept wrist twist is of q1
    assert_kinematics(arm, q2, qdot)
    buf = q3.copy()
    arm.update_trusted(buf)
    buf[:] = q4  # the arm copied the configuration
    assert_kinematics(arm, q3, qdot)
    arm.set_crf(random_se3(rng, 1.0))  # fixed CRF after an update
    assert_kinematics(arm, q3, qdot)
    arm.set_crf(pin.SE3(np.eye(3), np.array([0.1, 0.2, 0.3])))  # World-aligned fixed CRF
    assert arm.rotation_to("crf") is qprate._arm_kinematics.IDENTITY3
    assert_kinematics(arm, q3, qdot)
    arm.set_crf(mid_chain_frame(arm))  # frame-attached CRF, evaluated at once and by every update
    assert_kinematics(arm, q3, qdot)
    arm.update_trusted(q4)
    assert_kinematics(arm, q4, qdot)
    arm.update(q1)
    assert_kinematics(arm, q1, qdot)
    arm.update_trusted(arm.q_view)  # its own configuration, aliased
    assert_kinematics(arm, q1, qdot)
    arm.set_mrf(random_se3(rng))
    arm.update_trusted(q2)
    assert_kinematics(arm, q2, qdot)


def test_kept_arrays_of_a_previous_update_are_not_changed_by_the_next() -> None:
    """Each kept value is a new array per update (callers may keep it for the step's records)."""
    arm = qprate.load_arm("panda")
    rng = np.random.default_rng(3)
    q1, q2 = arm.random_configuration(rng, 0.1), arm.random_configuration(rng, 0.1)
    arm.set_mrf(random_se3(rng))
    arm.update(q1)
    kept = (arm.world_jacobian, arm.world_R_mrf, arm.mrf_lever, arm.world_p_mrf, arm.rotation_to("mrf"))
    copies = [k.copy() for k in kept]
    arm.update_trusted(q2)
    arm.set_mrf(random_se3(rng))
    assert_kinematics(arm, q2, np.ones(arm.nv))
    for k, c in zip(kept, copies, strict=True):
        np.testing.assert_array_equal(k, c)


def test_per_update_arrays_are_read_only() -> None:
    arm = qprate.load_arm("panda")
    rng = np.random.default_rng(4)
    arm.set_mrf(random_se3(rng))
    arm.set_crf(random_se3(rng, 1.0))
    arm.update(arm.random_configuration(rng))
    arrays = {"world_jacobian": arm.world_jacobian, "world_R_mrf": arm.world_R_mrf, "mrf_lever": arm.mrf_lever,
              "world_p_mrf": arm.world_p_mrf, "world_R_wrist": arm.world_R_wrist,
              "world_p_wrist": arm.world_p_wrist, "q_view": arm.q_view, "mrf_offset": arm.mrf_offset,
              "rotation_to(crf)": arm.rotation_to("crf"), "rotation_to(mrf)": arm.rotation_to("mrf"),
              "rotation_to(world)": arm.rotation_to("world")}
    for name, a in arrays.items():
        before = a.copy()
        with pytest.raises(ValueError, match="read-only"):
            a.flat[0] = 1.0
        np.testing.assert_array_equal(a, before, err_msg=name)


# ============================================================================ 2. the kernel's integration
def spec_integrate(q: np.ndarray, qd: np.ndarray, dt: float, q_min: np.ndarray, q_max: np.ndarray,
                   recovering: np.ndarray, qp: bool) -> np.ndarray:
    """``StepEngine.integrate`` for ``nq == nv``: ``q + qdot dt``, clamped (QP mode) where not recovering."""
    new = q + qd * dt
    if qp:
        new = np.where(~recovering, np.minimum(np.maximum(new, q_min), q_max), new)
    return new


def _engine(mode: str) -> CompiledEngine:
    arm = qprate.load_arm("panda")
    resolver = qprate.QPResolver() if mode == "qp" else qprate.ReferenceResolver()
    ctl = qprate.RateController(arm, resolver, DT, np.zeros(7) + np.array([0, 0, 0, -1.5, 0, 1.5, 0]))
    eng = ctl.engine
    assert isinstance(eng, CompiledEngine) and eng.same_q
    return eng


ENGINES = {m: _engine(m) for m in ("qp", "reference")}


def _edge_values(draw: Callable, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Per joint: exactly at a limit, just beyond it, inside or far beyond."""
    out = np.empty(lo.size)
    for i in range(lo.size):
        kind = draw(st.sampled_from(["lo", "hi", "in", "below", "above", "next_lo", "next_hi"]))
        u = draw(st.floats(0.0, 1.0))
        out[i] = {"lo": lo[i], "hi": hi[i], "in": lo[i] + u * (hi[i] - lo[i]), "below": lo[i] - 0.5 * u,
                  "above": hi[i] + 0.5 * u, "next_lo": np.nextafter(lo[i], -np.inf),
                  "next_hi": np.nextafter(hi[i], np.inf)}[kind]
    return out


@FAST
@given(data=st.data(), mode=st.sampled_from(["qp", "reference"]))
def test_kernel_integration_equals_the_specification_bit_for_bit(data: st.DataObject, mode: str) -> None:
    eng = ENGINES[mode]
    n = eng.n
    q0 = _edge_values(data.draw, eng.q_min, eng.q_max)
    qd = np.array(data.draw(st.lists(st.sampled_from([0.0, -0.0, 1e-300]) | st.floats(-5.0, 5.0),
                                     min_size=n, max_size=n)))
    rec = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    dt = data.draw(st.sampled_from([DT, 1e-3, 0.1, 1.0]))
    qp = mode == "qp"
    eng.plan_qdot[:] = qd
    eng.flags[2] = rec
    # the specification's own code on the engine's buffers (at the engine's period)
    eng.qstack[:] = q0
    StepEngine.integrate(eng)
    assert eng.qstack.tobytes() == spec_integrate(q0, qd, eng.dt, eng.q_min, eng.q_max, rec, qp).tobytes()
    spec = eng.qstack.copy()
    # CompiledEngine.integrate: the kernel's, from the plan buffer
    eng.qdot[:] = np.nan
    eng.qstack[:] = q0
    eng.solved = True
    eng.integrate()
    assert eng.qstack.tobytes() == spec.tobytes() and not eng.solved, (q0, qd, rec)
    assert eng.qdot.tobytes() == qd.tobytes()  # the committed rates
    # the kernel at any period
    eng.qdot[:] = np.nan
    eng.qstack[:] = q0
    assert eng.kernel.integrate(eng.qstack, dt) == 0
    expected = spec_integrate(q0, qd, dt, eng.q_min, eng.q_max, rec, qp)
    assert eng.qstack.tobytes() == expected.tobytes(), (q0, qd, rec, dt)
    assert eng.qdot.tobytes() == qd.tobytes()


def _zero_limit_engine() -> CompiledEngine:
    """A QP engine of a panda whose limits include ``0.0`` and ``-0.0`` (signed zeros at the clamp)."""
    lo = np.array([0.0, -1.0, -0.0, -3.0, -0.0, -0.0175, -2.8])
    hi = np.array([1.0, -0.0, 0.5, -0.0698, 0.0, 3.7, 0.0])
    arm = qprate.Arm.from_file(qprate.model_path("panda"), "base", "wrist", position_limits=(lo, hi))
    eng = qprate.QPResolver().engine((arm,), DT, (0.5 * (lo + hi),))
    assert isinstance(eng, CompiledEngine) and eng.same_q
    return eng


ZERO_LIMITS = _zero_limit_engine()
SIGNED = st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1e-3, -1e-3])


@FAST
@given(q0=st.lists(SIGNED, min_size=7, max_size=7), qd=st.lists(SIGNED, min_size=7, max_size=7),
       rec=st.lists(st.booleans(), min_size=7, max_size=7))
def test_kernel_integration_keeps_the_specifications_signed_zeros(q0: list[float], qd: list[float],
                                                                  rec: list[bool]) -> None:
    """``np.maximum`` / ``np.minimum`` and the kernel's comparisons pick the same zero at a zero limit."""
    eng = ZERO_LIMITS
    q, v, r = np.array(q0), np.array(qd), np.array(rec)
    eng.plan_qdot[:] = v
    eng.flags[2] = r
    eng.qstack[:] = q
    assert eng.kernel.integrate(eng.qstack, 1.0) == 0
    assert eng.qstack.tobytes() == spec_integrate(q, v, 1.0, eng.q_min, eng.q_max, r, True).tobytes()


def test_kernel_integration_refuses_a_malformed_buffer_and_writes_nothing() -> None:
    eng = ENGINES["qp"]
    q = np.linspace(-0.1, 0.1, eng.n)
    for bad in (q[:-1].copy(), q.astype(np.float32), np.repeat(q, 2)[::2], q.copy().reshape(1, -1)):
        before = bad.copy()
        assert eng.kernel.integrate(bad, DT) == -1
        np.testing.assert_array_equal(bad, before)
    ro = q.copy()
    ro.flags.writeable = False
    assert eng.kernel.integrate(ro, DT) == -1
    for dt in (0.0, -1.0, np.inf, np.nan):
        buf = q.copy()
        assert eng.kernel.integrate(buf, dt) == -1
        np.testing.assert_array_equal(buf, q)


def test_a_recovering_joint_is_integrated_unclamped_in_a_real_step() -> None:
    """A commanded joint beyond its limit is recovering: the commit does not clamp it, the others are.

    The engine's reset takes any configuration (the controller's checks the limits).
    """
    arm = qprate.load_arm("panda")
    ctl = qprate.RateController(arm, qprate.QPResolver(), DT, np.array([0, 0, 0, -1.5, 0, 1.5, 0.0]))
    eng = ctl.engine
    qm = np.array([0, 0, 0, -1.5, 0, 1.5, 0.0])
    qm[3] = arm.q_max[3] + 0.05  # beyond the upper limit of joint 4
    eng.reset((qm,))
    ctl.update()
    ctl.solve(np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0]))
    assert bool(eng.flags[2, 3]) and eng.flags[2].sum() == 1
    q0, qd, rec = eng.qstack.copy(), eng.plan_qdot.copy(), eng.flags[2].copy()
    res = ctl.commit()
    expected = spec_integrate(q0, qd, DT, eng.q_min, eng.q_max, rec, True)
    assert res.q_cmd.tobytes() == expected.tobytes()


# ============================================================================ 3. sigma_above and proves_normal
def jacobian_with(rng: np.random.Generator, sv: np.ndarray, m: int) -> np.ndarray:
    """``(6, m)`` ``U diag(sv) V^T`` with random orthogonal ``U``, ``V``."""
    u = np.linalg.qr(rng.standard_normal((6, 6)))[0]
    v = np.linalg.qr(rng.standard_normal((m, m)))[0]
    return u @ np.diag(sv) @ v[:, :6].T


def svd_min(jac: np.ndarray) -> float:
    return float(np.linalg.svd(jac, compute_uv=False)[-1])


#: relative distances of sigma_min from a threshold: within 1e-9 (but at least 1e-10), or anywhere in +-50 %
REL = st.sampled_from([1.0, -1.0]).flatmap(lambda s: (st.floats(1e-10, 1e-9) | st.floats(1e-10, 0.5)).map(
    lambda d: s * d))


@FAST
@given(seed=st.integers(0, 2**32 - 1), rel=REL, m=st.sampled_from([6, 7, 9]))
def test_sigma_above_agrees_with_the_svd(seed: int, rel: float, m: int) -> None:
    """Contract (kernel docstring): 1 proves ``sigma_min(J) > sqrt(t2)``; 0 proves nothing.

    For well-conditioned Jacobians (``sigma_max / sigma_min <= 10``) whose ``sigma_min`` is at least
    1e-10 relative from the threshold, the answer is also exact: 1 exactly when ``sigma_min > sqrt(t2)``.
    """
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.01, 0.5)
    smin = t * (1.0 + rel)
    sv = np.concatenate([rng.uniform(smin, 10.0 * smin, 5), [smin]])
    jac = jacobian_with(rng, sv, m)
    exact = svd_min(jac)
    got = K.sigma_above(jac, t * t, False)
    assert got in (0, 1)
    if got == 1:
        assert exact > t
    assert got == (1 if exact > t else 0), (exact / t - 1.0)


@FAST
@given(seed=st.integers(0, 2**32 - 1), rel=REL)
def test_sigma_above_relative_agrees_with_the_trace_bound(seed: int, rel: float) -> None:
    """``relative``: 1 exactly when ``sigma_min^2 > t2 trace(J J^T)``.

    That proves ``sigma_min / sigma_max > sqrt(t2)`` (``trace(J J^T) >= sigma_max^2``).
    """
    rng = np.random.default_rng(seed)
    t2 = rng.uniform(1e-3, 2e-2)
    others = rng.uniform(0.5, 1.0, 5)
    f = t2 * (1.0 + rel)
    smin = np.sqrt(f * np.sum(others**2) / (1.0 - f))  # smin^2 = f (sum others^2 + smin^2)
    jac = jacobian_with(rng, np.concatenate([others, [smin]]), 7)
    sv = np.linalg.svd(jac, compute_uv=False)
    exact = sv[-1] ** 2 > t2 * np.sum(sv**2)
    got = K.sigma_above(jac, t2, True)
    if got == 1:
        assert sv[-1] / sv[0] > np.sqrt(t2)
    assert got == int(exact)


def test_sigma_above_edge_cases() -> None:
    rng = np.random.default_rng(5)
    jac = jacobian_with(rng, np.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.5]), 7)
    assert K.sigma_above(jac, 0.24, False) == 1 and K.sigma_above(jac, 0.26, False) == 0
    assert K.sigma_above(np.asfortranarray(jac), 0.24, False) == 1  # any strides
    assert K.sigma_above(jac[:, :5].copy(), 0.0, False) == 0  # fewer than 6 columns: nothing proven
    assert K.sigma_above(jac.astype(np.float32), 0.24, False) == -1
    assert K.sigma_above(jac[:5], 0.24, False) == -1
    assert K.sigma_above(np.zeros(7), 0.24, False) == -1
    singular = jac.copy()
    singular[5] = singular[4]
    assert K.sigma_above(singular, 1e-30, False) == 0


@FAST
@given(seed=st.integers(0, 2**32 - 1), rel=REL | st.floats(-2e-6, 2e-6).filter(lambda r: abs(r) >= 1e-10))
def test_proves_normal_is_sound_and_exact_beyond_its_margin(seed: int, rel: float) -> None:
    """The contract of ``proves_normal``'s docstring, measure ``"sigma_min"``.

    With ``t = h_dec (1 + 1e-6)`` the factorisation exists exactly when ``sigma_min(J) > t``; a proof
    always means ``sigma_min(J) > h_dec`` (NORMAL). Jacobians within 2e-6 relative of ``t`` cover the margin.
    """
    rng = np.random.default_rng(seed)
    mon = SingularityMonitor(decelerate=0.06, halt=0.02)
    t = 0.06 * (1.0 + 1e-6)
    smin = t * (1.0 + rel)
    jac = jacobian_with(rng, np.concatenate([rng.uniform(smin, 10 * smin, 5), [smin]]), 7)
    exact = svd_min(jac)
    proven = mon.proves_normal(jac)
    if proven:
        assert exact > 0.06 and mon.level_of(exact) is SingularityLevel.NORMAL
    assert proven == (exact > t)


@FAST
@given(seed=st.integers(0, 2**32 - 1), rel=REL)
def test_proves_normal_condition_measure_is_sound(seed: int, rel: float) -> None:
    """Measure ``"condition"``: a proof means ``sigma_max / sigma_min < kappa_dec``.

    It is exact for the trace bound (``t^2 = trace(J J^T) / kappa_dec^2`` with the 1e-6 margin) and
    conservative for the condition number itself.
    """
    rng = np.random.default_rng(seed)
    mon = SingularityMonitor(decelerate=20.0, halt=50.0, measure="condition")
    t2 = (1.0 / 20.0 * (1.0 + 1e-6)) ** 2
    others = rng.uniform(0.5, 1.0, 5)
    f = t2 * (1.0 + rel)
    jac = jacobian_with(rng, np.concatenate([others, [np.sqrt(f * np.sum(others**2) / (1.0 - f))]]), 7)
    sv = np.linalg.svd(jac, compute_uv=False)
    proven = mon.proves_normal(jac)
    if proven:
        assert sv[0] / sv[-1] < 20.0
    assert proven == (sv[-1] ** 2 > t2 * np.sum(sv**2))


# ============================================================================ 4. contribution_into
def _arm_for_sources(crf: str) -> qprate.Arm:
    arm = qprate.load_arm("panda")
    rng = np.random.default_rng(6)
    arm.set_mrf(random_se3(rng))
    if crf == "rotated":
        arm.set_crf(random_se3(rng, 1.0))
    elif crf == "aligned":
        arm.set_crf(pin.SE3(np.eye(3), np.array([0.3, -0.1, 0.2])))
    else:
        arm.set_crf(mid_chain_frame(arm))
    arm.update(arm.random_configuration(rng, 0.2))
    return arm


def _make_sources(kind: str, coords: str) -> Callable[[], object]:
    """A factory of identical sources (each pair is fed the same inputs)."""
    target = pin.SE3(pin.exp3(np.array([0.2, -0.1, 0.3])), np.array([0.4, 0.1, 0.5]))
    gains = np.array([1.0, 2.0, 0.5, 1.5, 0.7, 0.2])
    if kind == "position":
        return lambda: PositionSource(target, gains, max_linear=0.3, max_angular=0.5)
    if kind == "joystick":
        return lambda: JoystickSource(gains, coords=coords, deadband=0.05, max_rate_change=5.0, timeout=0.5)
    if kind == "joystick_pose":
        return lambda: JoystickSource(gains, coords=coords, mode="pose", timeout=0.5)
    return lambda: ForceSource(gains * 1e-3, sensor="ft_sensor", tool_mass=0.7, tool_com=(0.01, 0.0, 0.05),
                               desired=np.array([0.0, 0.0, -5.0, 0.0, 0.1, 0.0]), timeout=0.5)


def _feed(src: object, t: float, rng: np.random.Generator) -> None:
    if isinstance(src, JoystickSource):
        src.push(rng.uniform(-1.0, 1.0, 6), t)
    elif isinstance(src, ForceSource):
        src.set_wrench(rng.uniform(-10.0, 10.0, 6), t)


@pytest.mark.parametrize("crf", ["rotated", "aligned", "attached"])
@pytest.mark.parametrize("kind", ["position", "joystick", "joystick_pose", "force"])
def test_contribution_into_equals_change_coords_of_contribution(kind: str, crf: str) -> None:
    arm = _arm_for_sources(crf)
    for src_coords in (COORDS if kind.startswith("joystick") else ("crf",)):
        make = _make_sources(kind, src_coords)
        for coords in COORDS:
            a, b = make(), make()
            ra, rb = np.random.default_rng(7), np.random.default_rng(7)
            out = np.full(6, np.nan)
            for k in range(6):
                t = 0.01 * k
                _feed(a, t, ra)
                _feed(b, t, rb)
                ref = a.contribution(arm, t)
                status = b.contribution_into(arm, t, coords, out)
                assert status == ref.status == "ok" and ref.valid
                expected = change_coords(arm, ref.rate, ref.coords, coords)
                # the compiled rotation against NumPy's (OpenBLAS: its accumulation depends on the CPU's kernel)
                np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(expected).max()),
                                           err_msg=f"{kind} {src_coords}->{coords}")
                assert k == 0 or np.any(out != 0.0)  # the joystick's slew limiter starts from zero


@pytest.mark.parametrize("kind", ["position", "joystick", "force"])
def test_contribution_into_writes_zeros_with_the_status_when_invalid(kind: str) -> None:
    arm = _arm_for_sources("rotated")
    make = _make_sources(kind, "wrist")
    cases: list[tuple[Callable[[object], None], str]] = [(lambda s: s.disable(), "disabled")]
    if kind == "joystick":
        cases += [(lambda s: None, "no_input"), (lambda s: s.push(np.ones(6), -1.0), "stale"),
                  (lambda s: (s.set_gains(1e300), s.push(np.full(6, 1e300), 0.0)), "non_finite")]  # overflow
    if kind == "force":
        cases += [(lambda s: None, "no_input"), (lambda s: s.set_wrench(np.ones(6), -1.0), "stale"),
                  (lambda s: s.set_wrench(np.full(6, np.nan), 0.0), "bad_sample")]
    for prepare, status in cases:
        for coords in COORDS:
            a, b = make(), make()
            prepare(a)
            prepare(b)
            out = np.full(6, np.nan)
            with np.errstate(over="ignore"):
                ref = a.contribution(arm, 0.0)
                assert b.contribution_into(arm, 0.0, coords, out) == ref.status == status
            assert not ref.valid and out.tobytes() == np.zeros(6).tobytes()


# ============================================================================ 5. validated source properties
def _force_state(src: ForceSource, arm: qprate.Arm) -> tuple:
    return (src.tool_mass, src.tool_com.tobytes(), src.gravity.tobytes(), src.contribution(arm, 0.0).rate.tobytes())


@pytest.mark.parametrize(
    ("field", "value", "error"),
    [("tool_mass", -1.0, InvalidParameterError), ("tool_mass", np.nan, NonFiniteInputError),
     ("tool_mass", "heavy", InvalidParameterError), ("tool_mass", [1.0, 2.0], InvalidParameterError),
     ("tool_com", (0.0, 1.0), InputShapeError), ("tool_com", (0.0, np.inf, 0.0), NonFiniteInputError),
     ("tool_com", "x", InputShapeError), ("gravity", np.zeros(4), InputShapeError),
     ("gravity", (0.0, 0.0, np.nan), NonFiniteInputError), ("gravity", None, InputShapeError)],
)
def test_force_source_setters_reject_bad_values_and_change_nothing(field: str, value: object,
                                                                   error: type[QprateError]) -> None:
    arm = _arm_for_sources("rotated")
    src = ForceSource(1e-3, tool_mass=0.5, tool_com=(0.0, 0.01, 0.04), timeout=None)
    src.set_wrench(np.array([1.0, -2.0, 3.0, 0.1, 0.2, -0.3]), 0.0)
    before = _force_state(src, arm)
    with pytest.raises(error, match=field):
        setattr(src, field, value)
    assert _force_state(src, arm) == before


def test_force_source_setters_take_effect_in_the_contact_wrench() -> None:
    """Closed form with the sensor at the wrist and an identity MRF: ``F = -(m R^T g, c x m R^T g)``."""
    arm = qprate.load_arm("panda")
    arm.update(np.array([0.3, 0.2, -0.1, -1.8, 0.2, 1.6, 0.4]))
    src = ForceSource(1.0, timeout=None)
    src.set_wrench(np.zeros(6), 0.0)
    np.testing.assert_array_equal(src.contact_wrench(arm), np.zeros(6))
    rot = arm.world_T_wrist.rotation
    for mass, com, grav in ((2.0, (0.0, 0.0, 0.1), (0.0, 0.0, -9.81)), (0.5, (0.02, -0.01, 0.0), (1.0, 0.0, -9.0))):
        src.tool_mass = mass
        src.tool_com = np.array(com)
        src.gravity = np.array(grav)
        f = mass * rot.T @ np.array(grav)
        expected = -np.concatenate([f, np.cross(com, f)])
        np.testing.assert_allclose(src.contact_wrench(arm), expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(src.contribution(arm, 0.0).rate, expected, rtol=0, atol=1e-12)


def test_force_source_and_joystick_arrays_are_read_only_copies() -> None:
    com, grav = np.array([0.0, 0.01, 0.04]), np.array([0.0, 0.0, -9.81])
    src = ForceSource(1.0, tool_com=com, gravity=grav)
    com[:] = 5.0
    grav[:] = 5.0
    np.testing.assert_array_equal(src.tool_com, [0.0, 0.01, 0.04])
    np.testing.assert_array_equal(src.gravity, [0.0, 0.0, -9.81])
    js = JoystickSource(1.0, deadband=0.1)
    for a in (src.tool_com, src.gravity, js.deadband):
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 1.0
    np.testing.assert_array_equal(js.deadband, np.full(6, 0.1))


def test_joystick_deadband_assignment_is_validated_and_takes_effect() -> None:
    """The deadband is set only through its validating setter (a read-only copy); a new value acts at once."""
    arm = qprate.load_arm("panda")
    arm.update(np.array([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0]))
    js = JoystickSource(1.0, timeout=1.0)
    mine = np.zeros(6)
    js.deadband = mine
    js.push(np.full(6, 0.3), 0.0)
    np.testing.assert_array_equal(js.contribution(arm, 0.0).rate, np.full(6, 0.3))
    mine[:] = 0.5  # the caller's array is not the source's: nothing changes
    np.testing.assert_array_equal(js.contribution(arm, 0.005).rate, np.full(6, 0.3))
    with pytest.raises(ValueError, match="read-only"):
        js.deadband[:] = 0.5
    js.deadband = 0.5  # |0.3| is inside the new deadband: the contribution is zero
    np.testing.assert_array_equal(js.contribution(arm, 0.01).rate, np.zeros(6))
    for bad in (-1.0, [0.1] * 5, float("nan"), "0.1"):
        with pytest.raises(QprateError, match="deadband"):
            js.deadband = bad
    np.testing.assert_array_equal(js.deadband, np.full(6, 0.5))  # nothing changed by the refused values


# ============================================================================ 6. the cell's step batch
Q_LEFT = np.array([-0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8])
Q_RIGHT = np.array([0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8])


def assert_same_solution(a: qprate.resolvers.RateSolution, b: qprate.resolvers.RateSolution) -> None:
    """Every field but the wall time, exactly."""
    assert a.qdot.tobytes() == b.qdot.tobytes()
    assert (a.path, a.sigma_min, a.singular, a.damping, a.scaling, a.task_error, a.failure) == \
        (b.path, b.sigma_min, b.singular, b.damping, b.scaling, b.task_error, b.failure)
    np.testing.assert_array_equal(a.active_lower, b.active_lower)
    np.testing.assert_array_equal(a.active_upper, b.active_upper)
    assert (a.qp is None) == (b.qp is None)
    if a.qp is not None:
        assert a.qp.x.tobytes() == b.qp.x.tobytes() and a.qp.status == b.qp.status
    assert (a.bounds is None) == (b.bounds is None)
    if a.bounds is not None and b.bounds is not None:
        np.testing.assert_array_equal(a.bounds.recovering, b.bounds.recovering)
        np.testing.assert_array_equal(a.bounds.acceleration_dropped, b.bounds.acceleration_dropped)


#: a stretched elbow (joint 4 at its upper limit): sigma_min ~ 0.05, singular for a threshold of 0.1
Q_STRETCHED = np.array([0.0, 0.2, 0.0, -0.0698, 0.0, 0.0, 0.0])
RESOLVERS: dict[str, Callable[[], object]] = {
    "qp": qprate.QPResolver, "reference": qprate.ReferenceResolver,
    "qp_singular": lambda: qprate.QPResolver(singular_threshold=0.1),
    "reference_singular": lambda: qprate.ReferenceResolver(singular_threshold=0.1)}


@pytest.mark.parametrize("resolver", list(RESOLVERS))
def test_separate_cell_solutions_equal_one_arm_controllers(resolver: str) -> None:
    """Bit for bit: the cell's one kernel call with a block per arm and one arm's kernel give the same step."""
    singular = resolver.endswith("singular")
    q0 = [Q_STRETCHED, Q_RIGHT] if singular else [Q_LEFT, Q_RIGHT]
    cell = Cell([qprate.load_arm("dual_panda", "left_"), qprate.load_arm("dual_panda", "right_")])
    assert cell.mode == "separate"
    ctl = DistributedCellController(cell, RESOLVERS[resolver](), DT, q0)
    singles = [qprate.RateController(qprate.load_arm("dual_panda", p), RESOLVERS[resolver](), DT, q)
               for p, q in zip(("left_", "right_"), q0, strict=True)]
    rng = np.random.default_rng(8)
    seen_bounds = seen_singular = False
    for k in range(30):
        scale = 3.0 if k % 5 == 4 else 0.05  # every fifth step saturates the joint-rate box
        twists = rng.uniform(-scale, scale, (2, 6))
        r = ctl.step(twists)
        assert len(r.solutions) == 2 and r.divergence is None
        for i, s in enumerate(singles):
            one = s.step(twists[i])
            assert r.q_cmd[i].tobytes() == one.q_cmd.tobytes()
            assert r.qdot[i].tobytes() == one.qdot.tobytes()
            assert_same_solution(r.solutions[i], one.solution)
            seen_bounds |= bool(one.solution.active_bounds)
            seen_singular |= one.solution.singular
        both = r.solutions[0:2]
        assert len(both) == 2
        assert_same_solution(both[1], r.solutions[1])
    assert seen_bounds and seen_singular == singular


def test_step_batch_results_equal_one_arm_engines() -> None:
    """``CompiledEngine.step_all``'s :class:`StepBatch`: views of one copy, each result as a one-arm engine's."""
    arms = [qprate.load_arm("dual_panda", "left_"), qprate.load_arm("dual_panda", "right_")]
    q0 = (Q_STRETCHED, Q_RIGHT)
    make = RESOLVERS["qp_singular"]
    eng = make().engine(arms, DT, q0)
    ones = [make().engine((qprate.load_arm("dual_panda", p),), DT, (q,)) for p, q in zip(("left_", "right_"), q0,
                                                                                          strict=True)]
    assert isinstance(eng, CompiledEngine) and all(isinstance(e, CompiledEngine) for e in ones)
    rng = np.random.default_rng(9)
    for _ in range(5):
        twists = tuple(rng.uniform(-0.5, 0.5, (2, 6)))
        for arm, q in zip(arms, eng.q, strict=True):
            arm.update_trusted(q)
        batch = eng.step_all(twists, "crf", False)
        assert isinstance(batch, StepBatch) and len(batch) == 2 and len(batch[0:2]) == 2
        for i, one in enumerate(ones):
            one.arms[0].update_trusted(one.q[0])
            res = one.step_one(twists[i], "crf")
            assert batch[i].q_cmd.tobytes() == batch.q_cmd[i].tobytes() == res.q_cmd.tobytes()
            assert batch[i].qdot.tobytes() == batch.qdot[i].tobytes() == res.qdot.tobytes()
            assert_same_solution(batch[i].solution, res.solution)
            assert_same_solution(batch[0:2][i].solution, res.solution)
    kept = [(batch[i].q_cmd.copy(), batch[i].qdot.copy(), batch[i].solution.qdot.copy()) for i in range(2)]
    for arm, q in zip(arms, eng.q, strict=True):
        arm.update_trusted(q)
    eng.step_all(tuple(rng.uniform(-0.5, 0.5, (2, 6))), "crf", False)  # the next step does not change this batch
    for i, (q, qd, sol) in enumerate(kept):
        assert batch[i].q_cmd.tobytes() == q.tobytes() and batch.qdot[i].tobytes() == qd.tobytes()
        assert batch[i].solution.qdot.tobytes() == sol.tobytes()
        assert not np.array_equal(eng.q[i], q)
