"""The compiled per-step helpers of qprate/_native/motion.c against their Python oracles.

Each oracle is the NumPy / Pinocchio code the compiled function replaced (the shared motion's
twist, the two-arm MRF mean, the cell's divergence, the rate-mode joystick's shaping), so the
closed loop's log does not change; plus bad-argument tests. The compiled code repeats the
oracles' operations in their order and agrees with them to the last bit on the machines measured,
but NumPy's products are OpenBLAS's, whose accumulation order depends on the CPU's kernel (and
Pinocchio's on its build): results of floating-point products are compared to 1e-12 (:func:`close`),
copies, elementwise operations and the compiled code against itself exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate._native import _kernel as K
from qprate.multiarm import Cell
from qprate.multiarm.cell import se3_mean
from qprate.multiarm.motion import SharedMotion, minimum_jerk
from qprate.sources.base import RateSource
from qprate.sources.joystick import JoystickSource, TraceInput

_TWO_SQRT2 = 2.0 * math.sqrt(2.0)
#: products of NumPy (OpenBLAS) or Pinocchio against the compiled ones: to this, relative to the larger of 1 and the
#: reference's largest entry
TOL = 1e-12


def close(got: object, ref: object) -> bool:
    """Whether ``got`` equals ``ref`` to :data:`TOL` (NaN equal to NaN, the same shape)."""
    g, r = np.asarray(got, dtype=float), np.asarray(ref, dtype=float)
    if g.shape != r.shape or not np.array_equal(np.isnan(g), np.isnan(r)):
        return False
    fin = ~np.isnan(r)
    scale = max(1.0, float(np.max(np.abs(r[fin & np.isfinite(r)]), initial=0.0)))
    inf = ~np.isfinite(r) & fin
    return bool(np.array_equal(g[inf], r[inf]) and np.all(np.abs(g[fin & ~inf] - r[fin & ~inf]) <= TOL * scale))


SCALES = (1e-9, 1e-4, 0.01, 1.0, 3.0, 3.14159)


# ---------------------------------------------------------------------------- oracles
def oracle_twist_at(m: SharedMotion, t: float, rotation: np.ndarray, position: np.ndarray) -> tuple[np.ndarray, ...]:
    """``SharedMotion.twist_at`` as NumPy and Pinocchio compute it: ``(twist, error)``."""
    s, ds = minimum_jerk((t - m.t0) / m.duration)
    des_rot = pin.exp3(s * m._w) @ m._rot0
    des_pos = m._pos0 + s * m._dp
    rate = ds / m.duration
    ff = np.concatenate([np.multiply(rate, m._dp), np.multiply(rate, m._w)])
    e = np.zeros(6)
    np.subtract(des_pos, position, out=e[:3])
    np.dot(rotation, pin.log3(np.dot(rotation.T, des_rot)), out=e[3:])
    out = np.multiply(m.gains, e)
    out += ff
    return out, e


def oracle_divergence(a: qprate.Arm, b: qprate.Arm) -> tuple[float, float]:
    """``Cell.divergence`` of two arms, in floats from their MRF poses (the Python of the two-arm case)."""
    both = [np.dot(x.world_R_wrist, x.wrist_M_mrf) for x in (a, b)]
    (ax, ay, az), (bx, by, bz) = [(x.world_p_wrist + m[:, 3]).tolist() for x, m in zip((a, b), both, strict=True)]
    (r0, r1, r2), (s0, s1, s2) = both[0][:, :3].tolist(), both[1][:, :3].tolist()
    fro = 0.0
    for u, v in ((r0, s0), (r1, s1), (r2, s2)):
        dx, dy, dz = u[0] - v[0], u[1] - v[1], u[2] - v[2]
        fro += dx * dx + dy * dy + dz * dz
    dx, dy, dz = ax - bx, ay - by, az - bz
    return math.sqrt(dx * dx + dy * dy + dz * dz), 2.0 * math.asin(min(math.sqrt(fro) / _TWO_SQRT2, 1.0))


def rand_se3(rng: np.random.Generator, scale: float = math.pi) -> pin.SE3:
    return pin.SE3(pin.exp3(rng.standard_normal(3) * scale / 2.0), rng.standard_normal(3))


def dual_arms() -> tuple[qprate.Arm, qprate.Arm]:
    return qprate.load_arm("dual_panda", "left_"), qprate.load_arm("dual_panda", "right_")


# ---------------------------------------------------------------------------- mrf_mean2
def test_mrf_mean2_equals_se3_mean_of_the_two_mrf_poses() -> None:
    rng = np.random.default_rng(11)
    rot, pos = np.zeros((3, 3)), np.zeros(3)
    for k in range(3000):
        w0, m0, m1 = rand_se3(rng), rand_se3(rng, 1.0), rand_se3(rng, 1.0)
        w1 = pin.SE3(w0.rotation @ pin.exp3(rng.standard_normal(3) * SCALES[k % len(SCALES)]), rng.standard_normal(3))
        ref = se3_mean([w0 * m0, w1 * m1])
        K.mrf_mean2(w0.rotation, w0.translation, m0.rotation, m0.translation,
                    w1.rotation, w1.translation, m1.rotation, m1.translation, rot, pos)
        assert close(rot, ref.rotation) and close(pos, ref.translation)


def test_cell_world_T_mrf_into_equals_world_T_mrf_two_and_three_arms() -> None:
    rng = np.random.default_rng(3)
    arms = dual_arms()
    cell = Cell(arms)
    rot, pos = np.zeros((3, 3)), np.zeros(3)
    for _ in range(50):
        cell.update([a.random_configuration(rng) for a in arms])
        for a in arms:
            a.set_mrf(rand_se3(rng, 1.0))
        ref = cell.world_T_mrf()
        cell.world_T_mrf_into(rot, pos)
        assert close(rot, ref.rotation) and close(pos, ref.translation)
    quad = [qprate.load_arm("quad_panda", p) for p in ("a_", "b_", "c_")]
    cell3 = Cell(quad)
    cell3.update([a.random_configuration(rng) for a in quad])
    ref = cell3.world_T_mrf()
    cell3.world_T_mrf_into(rot, pos)
    assert close(rot, ref.rotation) and close(pos, ref.translation)


# ---------------------------------------------------------------------------- path_twist
def test_path_twist_equals_the_numpy_law_on_and_off_the_path() -> None:
    rng = np.random.default_rng(5)
    for k in range(3000):
        start, goal = rand_se3(rng), rand_se3(rng)
        if k % 7 == 0:
            goal = start  # hold(): zero rotation vector
        m = SharedMotion(start, goal, 0.3, 1.5, rng.uniform(0.0, 3.0, 6))
        t = float(rng.uniform(0.0, 2.2))  # before, on and after the path
        cur = rand_se3(rng) if k % 2 else pin.SE3(goal.rotation @ pin.exp3(rng.standard_normal(3) *
                                                                             SCALES[k % len(SCALES)]),
                                                  goal.translation)
        ref, err = oracle_twist_at(m, t, cur.rotation, cur.translation)
        got = m.twist_at(t, cur.rotation, cur.translation)
        assert close(got, ref) and close(m.error, err)
        c_rot = np.ascontiguousarray(cur.rotation)  # the layout SharedMotion.__call__ hands it
        assert np.array_equal(m.twist_at(t, c_rot, cur.translation.copy()), got)  # the same compiled code


def test_shared_motion_call_equals_twist_of_the_cell_estimate() -> None:
    rng = np.random.default_rng(8)
    arms = dual_arms()
    cell = Cell(arms)
    cell.update([a.random_configuration(rng) for a in arms])
    cell.grasp(rand_se3(rng))
    m = SharedMotion(cell.world_T_mrf(), rand_se3(rng), 0.0, 1.0, 2.0)
    for t in np.linspace(-0.1, 1.2, 40).tolist():
        cell.update([a.random_configuration(rng) for a in arms])
        est = cell.world_T_mrf()
        ref, err = oracle_twist_at(m, t, est.rotation, est.translation)
        assert close(m(t, cell), ref) and close(m.error, err)


def test_twist_at_of_other_dtypes_takes_the_numpy_path() -> None:
    m = SharedMotion(pin.SE3.Identity(), pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.0])), 0.0, 1.0)
    ref, _ = oracle_twist_at(m, 0.5, np.eye(3), np.zeros(3))
    assert close(m.twist_at(0.5, np.eye(3, dtype=np.float32), np.zeros(3)), ref)


# ---------------------------------------------------------------------------- divergence2
def test_divergence2_equals_the_float_code_of_cell_divergence() -> None:
    rng = np.random.default_rng(21)
    arms = dual_arms()
    cell = Cell(arms)
    cell.update([a.random_configuration(rng) for a in arms])
    cell.grasp(rand_se3(rng))
    for k in range(300):
        cell.update([a.random_configuration(rng) for a in arms])
        if k % 3 == 0:
            arms[k % 2].set_mrf(rand_se3(rng, 2.0 * math.pi))  # large angles: the asin clamp
        div = cell.divergence()
        assert close((div.position, div.angle), oracle_divergence(*arms))


# ---------------------------------------------------------------------------- rate_shape
def _pair(**kw: object) -> tuple[JoystickSource, JoystickSource]:
    return JoystickSource(**kw), JoystickSource(**kw)  # type: ignore[arg-type]


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # the oracle's overflowing product
@pytest.mark.parametrize("kw", [
    {"gains": np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0]), "max_rate_change": 0.5},
    {"gains": np.array([0.3, 0.2, 0.1, 0.5, 0.4, 0.6]), "max_rate_change": np.array([1, 2, 3, 4, 5, 6.0]),
     "deadband": 0.2},
    {"gains": 0.7},
    {"gains": 2.0, "coords": "world", "deadband": np.array([0, 0.1, 0.2, 0, 0.5, 0])},
])
def test_rate_mode_joystick_equals_the_base_class_evaluation(kw: dict) -> None:
    rng = np.random.default_rng(4)
    fast, ref = _pair(**kw, timeout=0.05)
    arm = qprate.load_arm("panda")
    arm.update(arm.random_configuration(rng))
    arm.set_crf(rand_se3(rng))  # CRF axes differ from World: the "world" contribution is rotated
    out_fast, out_ref = np.zeros(6), np.zeros(6)
    t = 0.0
    seen = set()
    for k in range(600):
        t += float(rng.choice([0.004, 0.004, 0.0, 0.02, 0.08]))
        if k % 5 != 4:
            sample = rng.uniform(-1.2, 1.2, 6) * (k % 11 != 0)
            if k % 97 == 0:
                sample[2] = 1.7e308  # gains 2 * u overflows: non-finite, zero contribution
            for js in (fast, ref):
                js.push(sample, t)
        if k == 300:
            for js in (fast, ref):
                js.disable()
        if k == 320:
            for js in (fast, ref):
                js.enable()
        coords = ("crf", "world", "mrf")[k % 3]
        s1 = fast.contribution_into(arm, t, coords, out_fast)
        s2 = RateSource.contribution_into(ref, arm, t, coords, out_ref)
        assert s1 == s2
        seen.add(s1)
        assert np.array_equal(out_fast, out_ref)
        assert np.array_equal(fast._prev_rate, ref._prev_rate) and fast._t_prev == ref._t_prev
        assert fast._live == ref._live and fast._t_cmd == ref._t_cmd
    assert {"ok", "stale", "disabled"} <= seen
    assert ("non_finite" in seen) == (np.max(kw["gains"]) > 1.0)


def test_rate_mode_joystick_with_trace_provider_matches() -> None:
    trace = TraceInput(np.arange(50) * 0.01, np.random.default_rng(1).uniform(-1, 1, (50, 6)), interpolation="hold")
    fast, ref = _pair(gains=0.2, provider=trace, max_rate_change=2.0, timeout=0.03)
    arm = qprate.load_arm("panda")
    arm.update(arm.neutral())
    a, b = np.zeros(6), np.zeros(6)
    for t in (np.arange(200) * 0.004 - 0.05).tolist():
        assert fast.contribution_into(arm, t, "crf", a) == RateSource.contribution_into(ref, arm, t, "crf", b)
        assert np.array_equal(a, b)


# ---------------------------------------------------------------------------- bad arguments
def test_bad_arguments_raise_from_c() -> None:
    z3, z33, z6 = np.zeros(3), np.eye(3), np.zeros(6)
    with pytest.raises(TypeError, match="10 arguments"):
        K.mrf_mean2(z33, z3)
    with pytest.raises(TypeError, match=r"world_R_wrist\[0\]"):
        K.mrf_mean2(np.eye(4), z3, z33, z3, z33, z3, z33, z3, np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(TypeError, match=r"mrf_offset\[1\]"):
        K.mrf_mean2(z33, z3, z33, z3, z33, z3, z33, np.zeros(3, dtype=np.float32), np.zeros((3, 3)), np.zeros(3))
    ro = np.zeros((3, 3))
    ro.flags.writeable = False
    with pytest.raises(TypeError, match="rotation_out"):
        K.mrf_mean2(z33, z3, z33, z3, z33, z3, z33, z3, ro, np.zeros(3))
    with pytest.raises(TypeError, match="position_out"):
        K.mrf_mean2(z33, z3, z33, z3, z33, z3, z33, z3, np.zeros((3, 3)), np.zeros(4))
    args = [0.5, 0.0, 1.0, z33, z3, z3, z3, np.ones(6), z33, z3, np.zeros(6), np.zeros(6)]
    K.path_twist(*args)
    with pytest.raises(TypeError, match="12 arguments"):
        K.path_twist(*args[:-1])
    with pytest.raises(TypeError, match="t must be a real number"):
        K.path_twist("x", *args[1:])
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="duration"):
            K.path_twist(args[0], args[1], bad, *args[3:])
    with pytest.raises(TypeError, match="gains"):
        K.path_twist(*args[:7], np.ones(5), *args[8:])
    with pytest.raises(TypeError, match="error"):
        K.path_twist(*args[:11], np.zeros(6)[::2].copy())
    with pytest.raises(TypeError, match="out"):
        K.path_twist(*args[:10], np.zeros(12)[::2], args[11])
    m34 = np.zeros((3, 4))
    with pytest.raises(TypeError, match="6 arguments"):
        K.divergence2(z33, z3, m34)
    with pytest.raises(TypeError, match=r"wrist_M_mrf\[1\]"):
        K.divergence2(z33, z3, m34, z33, z3, z33)
    with pytest.raises(TypeError, match="5 arguments"):
        K.rate_shape(z6, z6)
    with pytest.raises(TypeError, match="max_rate_change"):
        K.rate_shape(z6, z6, z3, 0.1, np.zeros(6))
    with pytest.raises(TypeError, match="previous_rate"):
        K.rate_shape(z6, z6, None, 0.1, (0.0,) * 6)
    with pytest.raises(TypeError, match="dt"):
        K.rate_shape(z6, z6, None, None, np.zeros(6))
    prev = np.full(6, 7.0)
    assert K.rate_shape(np.full(6, np.inf), np.ones(6), None, 0.0, prev) == 1
    assert np.array_equal(prev, np.full(6, 7.0))  # nothing written


@pytest.mark.parametrize("interpolation", ["hold", "linear"])
def test_trace_polling_equals_poll_and_push(interpolation: str) -> None:
    """The joystick's trace polling (no push checks) keeps push's samples, stamps, refusals and drops."""
    rng = np.random.default_rng(2)
    samples = rng.uniform(-1, 1, (40, 6))
    samples[20:22, 3] = np.finfo(float).max  # the largest samples: interpolated, still finite (not dropped)
    trace = TraceInput(np.arange(40) * 0.01 + 0.02, samples, interpolation=interpolation)  # type: ignore[arg-type]
    fast = JoystickSource(0.1, provider=trace, timeout=0.05)
    ref = JoystickSource(0.1, timeout=0.05)
    times = np.concatenate([np.arange(150) * 0.004, [0.3, 0.25, 0.31], np.arange(20) * 0.01 + 0.4]).tolist()
    for t in times:  # includes times going backwards: older stamps are refused
        fast._poll(t)
        reading = trace.poll(t)
        if reading is not None:
            try:
                ref.push(reading[0], reading[1])
            except qprate.NonFiniteInputError:
                ref.dropped += 1
        assert fast.sample_time == ref.sample_time and fast.dropped == ref.dropped
        assert (fast.sample is None) == (ref.sample is None)
        if ref.sample is not None:
            assert np.array_equal(fast.sample, ref.sample)
    assert fast.dropped == 0


# ---------------------------------------------------------------------------- step_metrics2
def test_step_metrics2_equals_divergence_and_largest_difference() -> None:
    """finish_step's one compiled call: Cell.divergence and the twist mismatch of the step's rates."""
    from qprate._fastmath import largest_difference

    rng = np.random.default_rng(31)
    arms = dual_arms()
    cell = Cell(arms)
    cell.update([a.random_configuration(rng) for a in arms])
    cell.grasp(rand_se3(rng))
    for k in range(300):
        cell.update([a.random_configuration(rng) for a in arms])
        if k % 3 == 0:
            arms[k % 2].set_mrf(rand_se3(rng, 2.0 * math.pi))
        qd = [rng.standard_normal(7) for _ in arms]
        if k % 50 == 7:
            qd[1][3] = np.nan  # a NaN rate: NaN mismatch, as largest_difference gives it
        if k % 50 == 9:
            qd[0][2] = np.inf
        a, b = arms
        got = K.step_metrics2(a.world_R_wrist, a.world_p_wrist, a.wrist_M_mrf, a.wrist_twist_values(qd[0]),
                              a.mrf_lever, b.world_R_wrist, b.world_p_wrist, b.wrist_M_mrf,
                              b.wrist_twist_values(qd[1]), b.mrf_lever)
        ref_mismatch = largest_difference([x.mrf_twist_values(q) for x, q in zip(arms, qd, strict=True)])
        assert close(got[:2], oracle_divergence(a, b))
        assert close(got[2], ref_mismatch)


def test_step_metrics2_bad_arguments() -> None:
    a, b = dual_arms()
    a.update(a.neutral())
    b.update(b.neutral())
    tw = a.wrist_twist_values(np.zeros(7))
    good = [a.world_R_wrist, a.world_p_wrist, a.wrist_M_mrf, tw, a.mrf_lever,
            b.world_R_wrist, b.world_p_wrist, b.wrist_M_mrf, tw, b.mrf_lever]
    assert K.step_metrics2(*good)[2] == 0.0
    with pytest.raises(TypeError, match="10 arguments"):
        K.step_metrics2(*good[:9])
    with pytest.raises(TypeError, match=r"wrist_twist\[0\]"):
        K.step_metrics2(*good[:3], list(tw), *good[4:])
    with pytest.raises(TypeError, match=r"wrist_twist\[1\]"):
        K.step_metrics2(*good[:8], (*tw[:5], 1), good[9])
    with pytest.raises(TypeError, match=r"mrf_lever\[1\]"):
        K.step_metrics2(*good[:9], np.zeros(4))


# ---------------------------------------------------------------------------- batch_copies
def test_batch_copies_equals_numpy_copies_and_views() -> None:
    rng = np.random.default_rng(9)
    q, qd = rng.standard_normal(14), rng.standard_normal(14)
    state = rng.integers(0, 255, 300).astype(np.uint8)
    for n0 in (0, 7, 14):
        (q0, q1), (d0, d1), raw = K.batch_copies(q, qd, state, n0)
        assert raw == state.tobytes()
        assert np.array_equal(q0, q[:n0]) and np.array_equal(q1, q[n0:])
        assert np.array_equal(d0, qd[:n0]) and np.array_equal(d1, qd[n0:])
        for v in (q0, q1, d0, d1):
            assert v.dtype == np.float64 and v.flags.c_contiguous and v.flags.writeable
        assert q0.base is q1.base and d0.base is d1.base and q0.base is not d0.base
        assert not np.shares_memory(q0.base, q) and not np.shares_memory(d0.base, qd)
        before = q.copy()
        q1[...] = 0.0  # a copy: the engine's buffer is unchanged
        assert np.array_equal(q, before)


def test_compiled_engine_batch_equals_the_general_batch() -> None:
    from qprate.qp.engine import StepEngine

    rng = np.random.default_rng(12)
    arms = dual_arms()
    cell = Cell(arms)
    q0 = [np.array([-0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8]), np.array([0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8])]
    cell.update(q0)
    cell.grasp(cell.world_T_mrf())
    ctl = qprate.multiarm.DistributedCellController(cell, "qp", 0.004, q0)
    for _ in range(5):
        ctl.update(q0)
        ctl.solve(rng.standard_normal((2, 6)) * 0.02, "crf")
        eng = ctl._engines[0]
        res = ctl.commit()
        ref = StepEngine.batch(eng)
        got = eng.batch()
        for a, b in zip((*got.q_cmd, *got.qdot), (*ref.q_cmd, *ref.qdot), strict=True):
            assert np.array_equal(a, b)
        assert got._snaps == ref._snaps
        assert [np.array_equal(x, y) for x, y in zip(res.q_cmd, got.q_cmd, strict=True)] == [True, True]


def test_batch_copies_bad_arguments() -> None:
    q = np.zeros(14)
    with pytest.raises(TypeError, match="4 arguments"):
        K.batch_copies(q, q, q)
    with pytest.raises(TypeError, match="q must be"):
        K.batch_copies(q[::2], q, q, 3)
    with pytest.raises(TypeError, match="qdot must be"):
        K.batch_copies(q, np.zeros(13), q, 3)
    with pytest.raises(TypeError, match="state"):
        K.batch_copies(q, q, [1, 2], 3)
    with pytest.raises(ValueError, match="n0"):
        K.batch_copies(q, q, q, 15)


# ---------------------------------------------------------------------------- rotate_halves
def test_rotate_halves_equals_numpy_for_the_rotations_of_the_sources() -> None:
    rng = np.random.default_rng(17)
    arm = qprate.load_arm("dual_panda", "left_")
    out, ref = np.zeros(6), np.zeros(6)
    from qprate.sources.base import rotation_between

    for k in range(400):
        arm.update(arm.random_configuration(rng))
        arm.set_mrf(rand_se3(rng, 1.0))
        if k % 2:
            arm.set_crf(rand_se3(rng))
        else:
            arm.set_crf(pin.SE3(np.eye(3), rng.standard_normal(3)))  # World axes: IDENTITY3 in the product
        x = rng.standard_normal(6) * 10.0 ** rng.integers(-6, 4)
        for a, b in (("mrf", "crf"), ("crf", "mrf"), ("world", "wrist"), ("base", "mrf")):
            rot = rotation_between(arm, a, b)
            np.dot(x.reshape(2, 3), rot.T, out=ref.reshape(2, 3))
            K.rotate_halves(x, rot, out)
            assert close(out, ref)
    y = x.copy()
    K.rotate_halves(y, rot, y)  # in place
    assert np.array_equal(y, out)  # the same compiled code


def test_force_source_contribution_into_other_axes_equals_numpy() -> None:
    """Through the base class: the compiled rotation; an ``out`` it does not take goes to NumPy (which refuses it)."""
    from qprate.sources import ForceSource

    rng = np.random.default_rng(18)
    arm = qprate.load_arm("panda")
    arm.update(arm.random_configuration(rng))
    arm.set_mrf(rand_se3(rng, 1.0))
    fs = ForceSource(np.array([0.002, 0.002, 0.002, 0.01, 0.01, 0.01]), name="fma")
    for _ in range(20):
        fs.set_wrench(rng.standard_normal(6) * 5.0, 0.0)
        rate = fs.contribution(arm, 0.0).rate
        ref = np.zeros(6)
        np.dot(rate.reshape(2, 3), _rot(arm).T, out=ref.reshape(2, 3))  # the base class's NumPy product
        out = np.zeros(6)
        assert fs.contribution_into(arm, 0.0, "crf", out) == "ok"
        assert close(out, ref)
        with pytest.raises(ValueError, match="C-Array"):  # not C-contiguous: refused by NumPy, as before
            fs.contribution_into(arm, 0.0, "crf", np.zeros(12)[::2])


def _rot(arm: qprate.Arm) -> np.ndarray:
    from qprate.sources.base import rotation_between

    return rotation_between(arm, "mrf", "crf")


def test_rotate_halves_bad_arguments() -> None:
    with pytest.raises(TypeError, match="3 arguments"):
        K.rotate_halves(np.zeros(6), np.eye(3))
    with pytest.raises(TypeError, match="rotation"):
        K.rotate_halves(np.zeros(6), np.eye(4), np.zeros(6))
    with pytest.raises(TypeError, match="out"):
        K.rotate_halves(np.zeros(6), np.eye(3), np.zeros(6, dtype=np.float32))
    with pytest.raises(TypeError, match="x must"):
        K.rotate_halves(np.zeros(5), np.eye(3), np.zeros(6))


# ---------------------------------------------------------------------------- signed zeros
def _axis_rotations() -> list[np.ndarray]:
    """Rotations with exact zeros (identity, quarter and half turns about the axes), some with -0.0 entries."""
    out = [np.eye(3), -np.eye(3) @ np.diag([1.0, -1.0, -1.0])]
    for axis in np.eye(3):
        for angle in (0.5 * np.pi, np.pi, -0.5 * np.pi):
            r = pin.exp3(axis * angle)
            out.append(np.round(r))  # exact 0 and +-1 entries
    return out


def test_signed_zeros_as_numpy_and_pinocchio_give_them() -> None:
    """Exact zeros (axis-aligned frames, zero twists): the values are the Python code's.

    The sign of every zero is the Python code's too on the machines measured (OpenBLAS's kernels there sum
    from +0); it is not asserted, since it depends on the CPU's kernel.
    """
    rots = _axis_rotations()
    rng = np.random.default_rng(23)
    for ra in rots:
        for rb in rots[:4]:
            x = np.array([0.0, -0.0, 1.0, -0.0, 0.0, -2.0])
            out, ref = np.zeros(6), np.zeros(6)
            np.dot(x.reshape(2, 3), (ra @ rb).T, out=ref.reshape(2, 3))
            K.rotate_halves(x, ra @ rb, out)
            assert close(out, ref)
            start, goal = pin.SE3(ra, np.zeros(3)), pin.SE3(rb, np.array([0.0, -0.0, 0.1]))
            m = SharedMotion(start, goal, 0.0, 1.0, np.array([1.0, 0.0, 2.0, 0.0, 1.0, 3.0]))
            for t in (-1.0, 0.0, 0.25, 1.0, 2.0):
                cur = rb if t > 0.5 else ra
                ref_t, err = oracle_twist_at(m, t, cur, np.array([-0.0, 0.0, 0.0]))
                got = m.twist_at(t, cur.copy(), np.array([-0.0, 0.0, 0.0]))
                assert close(got, ref_t) and close(m.error, err)
            w0 = pin.SE3(ra, np.zeros(3))
            w1 = pin.SE3(rb, -np.zeros(3))
            mm = pin.SE3(np.eye(3), rng.standard_normal(3) * 0.0)
            mean = se3_mean([w0 * mm, w1 * mm])
            rot, pos = np.zeros((3, 3)), np.zeros(3)
            K.mrf_mean2(w0.rotation, w0.translation, mm.rotation, mm.translation, w1.rotation, w1.translation,
                        mm.rotation, mm.translation, rot, pos)
            if not np.isclose(abs(pin.log3(ra.T @ rb)).max(), np.pi):  # the geodesic midpoint is unique
                assert close(rot, mean.rotation) and close(pos, mean.translation)


def test_joystick_subclass_hooks_are_kept() -> None:
    """A subclass overriding a RateSource hook keeps it (the compiled rate path is the class's own)."""

    class Doubled(JoystickSource):
        def _shape(self, rate: np.ndarray, t: float) -> None:
            rate *= 2.0

    arm = qprate.load_arm("panda")
    arm.update(arm.neutral())
    js = Doubled(0.5)
    js.push(np.ones(6), 0.0)
    out = np.zeros(6)
    assert js.contribution_into(arm, 0.0, "crf", out) == "ok"
    assert np.array_equal(out, np.ones(6))


def test_overridden_path_and_estimate_are_kept() -> None:
    """Subclasses overriding SharedMotion._path or Cell.world_T_mrf keep their own (the compiled path is bypassed)."""
    shift = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.01]))

    class Shifted(Cell):
        def world_T_mrf(self) -> pin.SE3:
            return super().world_T_mrf() * shift

    class Still(SharedMotion):
        def _path(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            return super()._path(self.t0)

    rng = np.random.default_rng(2)
    arms = dual_arms()
    cell = Shifted(arms)
    cell.update([a.random_configuration(rng) for a in arms])
    rot, pos = np.zeros((3, 3)), np.zeros(3)
    cell.world_T_mrf_into(rot, pos)
    assert np.array_equal(pos, (se3_mean(cell.mrf_poses()) * shift).translation)
    m = Still(pin.SE3.Identity(), pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.0])), 0.0, 1.0)
    ref = SharedMotion(pin.SE3.Identity(), pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.0])), 0.0, 1.0)
    assert np.array_equal(m.twist_at(0.5, np.eye(3), np.zeros(3)), ref.twist_at(0.0, np.eye(3), np.zeros(3)))
