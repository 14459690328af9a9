"""Tests of the input sources: summing junction, joystick, devices, force control, force reflection.

Reference values are computed independently of the code under test: rotations from
:meth:`qprate.Arm.rotation_to` applied half by half with numpy, wrench transforms through
World with ``pin.SE3`` / ``pin.Force`` or written out component by component (Eq. 5),
hand-controller Jacobians straight from ``pinocchio.computeFrameJacobian`` at the grip.

Units: [m], [rad], [s], [N], [N m]; rates [m/s], [rad/s].
"""

from __future__ import annotations

import sys
import types
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import qprate
from qprate.errors import (
    DeviceUnavailableError,
    FrameError,
    InputShapeError,
    InvalidParameterError,
    NonFiniteInputError,
    QprateError,
    TraceFormatError,
    UnknownSourceError,
)
from qprate.sources.base import COORDS, RateSource, SourceOutput, WrappedSource, change_coords
from qprate.sources.force import ForceSource
from qprate.sources.joystick import JoystickSource, TraceInput, apply_deadband, trace_from_segments
from qprate.sources.junction import JunctionLog, SummingJunction
from qprate.sources.position import PositionSource
from qprate.sources.reflection import HAND_CONTROLLER_HOME, ForceReflection, load_hand_controller

DT = 0.002  # control period [s]
EXACT = 1e-12  # rigid transforms and sums
G = np.array([0.0, 0.0, -9.81])
PUMA_NOMINAL = np.array([0.0, -0.6, 0.8, 0.0, 0.6, 0.0])


def _se3(rpy: tuple[float, float, float], xyz: tuple[float, float, float]) -> pin.SE3:
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz, dtype=float))


CRF_POSE = _se3((0.3, -0.7, 1.1), (0.4, -0.2, 0.3))
MRF_OFFSET = _se3((-0.5, 0.2, 0.9), (0.05, -0.03, 0.12))


class ConstSource(RateSource):
    """A source with a settable raw command, for junction tests."""

    def __init__(self, name: str, raw: np.ndarray, gains: float | np.ndarray = 1.0, coords: str = "crf") -> None:
        super().__init__(name, gains, coords=coords)
        self.value = np.asarray(raw, dtype=float)

    def _command(self, arm: qprate.Arm, t: float, out: np.ndarray) -> str:
        out[:] = self.value
        return "ok"


@pytest.fixture
def puma() -> qprate.Arm:
    """Puma with a non-trivial CRF and MRF, updated at a nominal configuration."""
    arm = qprate.load_arm("puma560")
    arm.set_crf(CRF_POSE)
    arm.set_mrf(MRF_OFFSET)
    arm.update(PUMA_NOMINAL)
    return arm


def _halves(rot: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Rotate both 3-halves of a 6-vector by ``rot`` (the independent reference)."""
    return np.concatenate([rot @ vec[:3], rot @ vec[3:]])


def _rot(arm: qprate.Arm, c_in: str, c_out: str) -> np.ndarray:
    return arm.rotation_to(c_out) @ arm.rotation_to(c_in).T  # type: ignore[arg-type]


# ====================================================================== summing junction
def test_junction_sums_enabled_sources(puma: qprate.Arm, rng: np.random.Generator) -> None:
    raws = rng.normal(size=(3, 6))
    gains = rng.uniform(0.0, 2.0, size=(3, 6))
    srcs = [ConstSource(f"s{i}", raws[i], gains[i]) for i in range(3)]
    junction = SummingJunction(srcs)
    rec = junction.step(puma, 0.0)
    assert rec.names == ("s0", "s1", "s2") and rec.coords == "crf"
    np.testing.assert_allclose(rec.rates, gains * raws, atol=EXACT)
    np.testing.assert_allclose(rec.total, (gains * raws).sum(axis=0), atol=EXACT)
    assert rec.valid.all() and rec.enabled.all() and rec.status == ("ok",) * 3
    np.testing.assert_allclose(rec.rate_of("s1"), gains[1] * raws[1], atol=EXACT)
    # The junction is itself a CRF source for the runner.
    np.testing.assert_allclose(junction.rate(puma), rec.total, atol=EXACT)


def test_disabled_sources_contribute_zero(puma: qprate.Arm) -> None:
    a = ConstSource("a", np.ones(6), 2.0)
    b = ConstSource("b", np.full(6, 3.0), 1.0)
    junction = SummingJunction([a, b])
    junction.disable("b")
    rec = junction.step(puma, 0.0)
    np.testing.assert_array_equal(rec.rate_of("b"), np.zeros(6))
    assert rec.status == ("ok", "disabled") and rec.valid.tolist() == [True, False]
    assert rec.enabled.tolist() == [True, False]
    np.testing.assert_allclose(rec.total, np.full(6, 2.0))
    out = b.contribution(puma, 0.0)
    assert isinstance(out, SourceOutput) and not out.valid and out.status == "disabled"
    np.testing.assert_array_equal(out.rate, np.zeros(6))
    junction.enable("b")
    np.testing.assert_allclose(junction.step(puma, 0.0).total, np.full(6, 5.0))
    junction.only("b")
    assert not junction.is_enabled("a") and junction.is_enabled("b")
    junction.set_enabled("a", True)
    assert a.enabled


def test_per_axis_gains_select_axes_hybrid_position_force(puma: qprate.Arm) -> None:
    # Hybrid control: position on x, y and all rotations; force only on z (MRF z == CRF z here).
    arm = qprate.load_arm("puma560")
    arm.update(PUMA_NOMINAL)
    arm.set_crf(arm.world_T_mrf)  # CRF axes == MRF axes at this configuration
    target = arm.crf_T_mrf()
    target.translation += np.array([0.01, -0.02, 0.03])
    k_p = np.array([1.0, 1.0, 0.0, 1.0, 1.0, 1.0])
    k_f = np.array([0.0, 0.0, 0.002, 0.0, 0.0, 0.0])
    pos = PositionSource(target, k_p)
    force = ForceSource(k_f, timeout=None)
    force.set_wrench(np.array([3.0, -4.0, 5.0, 0.1, 0.2, 0.3]), 0.0)  # env on tool, S = wrist = MRF
    rec = SummingJunction([pos, force]).step(arm, 0.0)
    np.testing.assert_allclose(rec.total, [0.01, -0.02, 0.002 * 5.0, 0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(force.contribution(arm, 0.0).rate[[0, 1, 3, 4, 5]], 0.0)  # in MRF axes
    assert rec.rate_of("position")[2] == 0.0


@pytest.mark.parametrize("common", ["crf", "mrf", "world", "base", "wrist"])
def test_junction_converts_between_coords(arm_spec: str, arm_loader: Callable[[str], qprate.Arm],
                                          common: str, rng: np.random.Generator) -> None:
    arm = arm_loader(arm_spec)
    arm.set_crf(CRF_POSE)
    arm.set_mrf(MRF_OFFSET)
    for _ in range(5):
        arm.update(arm.random_configuration(rng))
        raws = rng.normal(size=(len(COORDS), 6))
        srcs = [ConstSource(f"in_{c}", raws[i], coords=c) for i, c in enumerate(COORDS)]
        rec = SummingJunction(srcs, coords=common).step(arm, 0.0)
        expected = np.array([_halves(_rot(arm, c, common), raws[i]) for i, c in enumerate(COORDS)])
        np.testing.assert_allclose(rec.rates, expected, atol=EXACT)
        np.testing.assert_allclose(rec.total, expected.sum(axis=0), atol=EXACT)
        # Eq. 1 semantics: the twist is the MRF origin's, so the wrist twist the sum asks for
        # equals the sum of the wrist twists each contribution asks for, in any coordinates.
        wrist = sum(arm.mrf_twist_to_wrist(raws[i], coords_in=c, coords_out="world") for i, c in enumerate(COORDS))
        np.testing.assert_allclose(arm.mrf_twist_to_wrist(rec.total, coords_in=common, coords_out="world"),
                                   wrist, atol=1e-11)


def test_change_coords_matches_rotation_and_roundtrips(puma: qprate.Arm, rng: np.random.Generator) -> None:
    v = rng.normal(size=6)
    for a in COORDS:
        for b in COORDS:
            out = change_coords(puma, v, a, b)
            np.testing.assert_allclose(out, _halves(_rot(puma, a, b), v), atol=EXACT)
            np.testing.assert_allclose(change_coords(puma, out, b, a), v, atol=EXACT)


def test_unknown_source_name_raises(puma: qprate.Arm) -> None:
    junction = SummingJunction([ConstSource("a", np.zeros(6))])
    for call in (junction.enable, junction.disable, junction.source, junction.is_enabled, junction.remove):
        with pytest.raises(UnknownSourceError, match=r"'nope'.*sources: a"):
            call("nope")
    with pytest.raises(UnknownSourceError):
        junction.set_enabled("nope", True)
    with pytest.raises(UnknownSourceError):
        junction.only("a", "nope")
    assert junction.is_enabled("a"), "only() checks every name before switching"
    with pytest.raises(UnknownSourceError):
        junction.step(puma, 0.0).rate_of("nope")
    with pytest.raises(KeyError):  # also a KeyError for generic handlers
        junction["nope"]
    assert issubclass(UnknownSourceError, QprateError)


def test_junction_membership_and_wrapping(puma: qprate.Arm) -> None:
    pos = PositionSource(puma.crf_T_mrf(), 2.0)

    class CrfOnly:  # an object with only rate(arm) in CRF coordinates
        name = "crf_only"

        def rate(self, arm: qprate.Arm) -> np.ndarray:
            return np.arange(6.0)

    junction = SummingJunction([pos, CrfOnly()])
    assert junction["position"] is pos  # a RateSource is held as is
    assert isinstance(junction["crf_only"], WrappedSource)  # anything else is wrapped
    np.testing.assert_allclose(junction.step(puma, 0.0).total, pos.rate(puma) + np.arange(6.0), atol=EXACT)
    with pytest.raises(InvalidParameterError, match="distinct"):
        SummingJunction([ConstSource("a", np.zeros(6)), ConstSource("a", np.zeros(6))])
    with pytest.raises(InvalidParameterError, match="already"):
        junction.add(ConstSource("position", np.zeros(6)))
    with pytest.raises(InvalidParameterError):
        junction.add(object())  # type: ignore[arg-type]
    junction.add(ConstSource("b", np.ones(6)))
    assert junction.names == ("position", "crf_only", "b") and len(junction) == 3 and "b" in junction
    junction.remove("b")
    assert junction.names == ("position", "crf_only")


def test_junction_log_records_arrays(puma: qprate.Arm) -> None:
    a = ConstSource("a", np.arange(6.0), 0.5, coords="mrf")
    b = ConstSource("b", np.ones(6))
    junction = SummingJunction([a, b])
    log = junction.log(10)
    for k in range(4):
        if k == 2:
            junction.disable("a")
        log.append(junction.step(puma, k * DT))
    arr = log.arrays()
    assert arr["rates"].shape == (4, 2, 6) and arr["total"].shape == (4, 6) and arr["time"].shape == (4,)
    np.testing.assert_allclose(arr["time"], DT * np.arange(4))
    np.testing.assert_allclose(arr["total"], arr["rates"].sum(axis=1), atol=EXACT)
    np.testing.assert_allclose(log.source("a")[0], _halves(_rot(puma, "mrf", "crf"), 0.5 * np.arange(6.0)),
                               atol=EXACT)
    assert arr["status"][:, 0].tolist() == ["ok", "ok", "disabled", "disabled"]
    assert arr["valid"][:, 0].tolist() == [True, True, False, False]
    with pytest.raises(InvalidParameterError):
        JunctionLog(("x",), 1).append(junction.step(puma, 0.0))
    full = JunctionLog(junction.names, 1)
    full.append(junction.step(puma, 0.0))
    with pytest.raises(InvalidParameterError, match="full"):
        full.append(junction.step(puma, 0.0))


def test_non_finite_contribution_is_flagged_not_summed(puma: qprate.Arm) -> None:
    bad = ConstSource("bad", np.array([np.nan, 0, 0, 0, 0, 0]))
    good = ConstSource("good", np.ones(6))
    rec = SummingJunction([bad, good]).step(puma, 0.0)
    assert rec.status == ("non_finite", "ok") and not rec.valid[0]
    np.testing.assert_array_equal(rec.total, np.ones(6))


# ====================================================================== joystick
def test_deadband_zero_inside_continuous_outside() -> None:
    d = np.array([0.1, 0.1, 0.2, 0.0, 0.05, 0.3])
    s = np.array([0.05, -0.1, 0.5, -0.01, -0.5, 0.3])
    np.testing.assert_allclose(apply_deadband(s, d), [0.0, 0.0, 0.3, -0.01, -0.45, 0.0], atol=EXACT)


@settings(max_examples=60, deadline=None)
@given(s=st.floats(-2.0, 2.0), d=st.floats(0.0, 1.0), h=st.floats(1e-9, 1e-3))
def test_deadband_is_continuous_and_monotone(s: float, d: float, h: float) -> None:
    f = lambda x: apply_deadband(np.full(6, x), np.full(6, d))[0]  # noqa: E731
    assert abs(f(s + h) - f(s)) <= h + 1e-15  # 1-Lipschitz, hence continuous at the band's edge
    assert f(s + h) >= f(s)
    assert (f(s) == 0.0) == (abs(s) <= d)


def test_joystick_rate_mode_gain_and_deadband(puma: qprate.Arm) -> None:
    k_hc = np.array([0.1, 0.2, 0.3, 0.5, 0.6, 0.7])
    js = JoystickSource(k_hc, deadband=0.1, coords="crf")
    js.push(np.array([0.05, -0.6, 1.0, 0.0, 0.1, -0.3]), 0.0)
    out = js.contribution(puma, 0.0)
    assert out.valid and out.status == "ok" and out.coords == "crf"
    np.testing.assert_allclose(out.rate, k_hc * np.array([0.0, -0.5, 0.9, 0.0, 0.0, -0.2]), atol=EXACT)
    assert not out.rate.flags.writeable


def test_joystick_coords_are_converted_by_the_junction(puma: qprate.Arm) -> None:
    js = JoystickSource(0.1, coords="mrf")
    js.push(np.array([1.0, 0.0, 0.0, 0.0, 0.0, 1.0]), 0.0)
    out = js.contribution(puma, 0.0)
    assert out.coords == "mrf"
    rec = SummingJunction([js], coords="crf").step(puma, 0.0)
    expected = _halves(_rot(puma, "mrf", "crf"), np.array([0.1, 0, 0, 0, 0, 0.1]))
    np.testing.assert_allclose(rec.total, expected, atol=EXACT)
    # Pushing "forward" in MRF coordinates moves the MRF along its own x axis.
    world_v = puma.rotation_to("crf").T @ rec.total[:3]
    np.testing.assert_allclose(world_v, 0.1 * puma.world_T_mrf.rotation[:, 0], atol=EXACT)


@pytest.mark.parametrize("timeout", [0.1, 0.05])
def test_watchdog_zero_within_timeout_plus_one_cycle(puma: qprate.Arm, timeout: float) -> None:
    js = JoystickSource(1.0, timeout=timeout)
    js.push(np.full(6, 0.5), 0.0)
    times = DT * np.arange(200)
    outs = [js.contribution(puma, t) for t in times]
    stale = np.array([not o.valid for o in outs])
    first = int(np.argmax(stale))
    assert stale[first:].all(), "once stale it stays stale until fresh input arrives"
    assert timeout < times[first] <= timeout + DT + 1e-12
    assert all(o.status == "stale" for o in outs[first:])
    assert all(np.all(o.rate == 0.0) for o in outs[first:])
    assert js.is_stale(times[first]) and not js.is_stale(times[first - 1])


def test_no_input_status_before_first_sample(puma: qprate.Arm) -> None:
    out = JoystickSource(1.0).contribution(puma, 0.0)
    assert not out.valid and out.status == "no_input"


def test_resume_after_stale_has_no_jump_rate_limited(puma: qprate.Arm) -> None:
    limit = 2.0  # [m/s^2, rad/s^2]
    js = JoystickSource(0.5, timeout=0.1, max_rate_change=limit)
    u = np.full(6, 1.0)
    rates = []
    t = 0.0
    for k in range(400):
        t = k * DT
        if k < 100 or k >= 250:  # input stops at 0.2 s, resumes at 0.5 s
            js.push(u, t)
        rates.append(js.contribution(puma, t).rate.copy())
    rates = np.array(rates)
    steps = np.abs(np.diff(rates, axis=0)).max(axis=1)
    resume = 250
    assert np.all(rates[resume - 5 : resume] == 0.0), "stale before the resume"
    assert steps[resume - 1] <= limit * DT + 1e-12, "the first rate after resuming starts from zero"
    # Ramps up at the limit and reaches the commanded 0.5 after 0.5 / limit s.
    ramp = round(0.5 / limit / DT)
    np.testing.assert_allclose(rates[resume + ramp + 2], np.full(6, 0.5), atol=1e-12)
    # Rising edges are slew-limited everywhere; the watchdog cuts to zero at once.
    rising = np.diff(np.abs(rates), axis=0).max(axis=1)
    assert rising.max() <= limit * DT + 1e-12
    assert rates[160].max() == 0.0


def test_pose_mode_resume_reanchors_without_jump(puma: qprate.Arm) -> None:
    for pose_mode in ("incremental", "absolute"):
        js = JoystickSource(2.0, mode="pose", pose_mode=pose_mode, pose_scale=0.05, timeout=0.1)
        u = np.array([0.5, 0.0, -0.3, 0.0, 0.4, 0.0])
        js.push(u, 0.0)
        out = js.contribution(puma, 0.0)
        np.testing.assert_allclose(out.rate, 0.0, atol=1e-12)  # anchored at the current pose
        assert js.contribution(puma, 0.3).status == "stale"
        puma.update(PUMA_NOMINAL + 0.05)  # the arm moved while the stick was silent
        js.push(np.array([-0.2, 0.6, 0.0, 0.3, 0.0, 0.0]), 0.31)
        out = js.contribution(puma, 0.31)
        assert out.valid
        np.testing.assert_allclose(out.rate, 0.0, atol=1e-12)  # no jump: re-anchored at the new pose
        np.testing.assert_allclose(js.desired_pose.homogeneous, puma.crf_T_mrf().homogeneous, atol=1e-12)
        puma.update(PUMA_NOMINAL)


def test_pose_mode_incremental_moves_target_and_tracks_like_position(puma: qprate.Arm) -> None:
    k = np.array([2.0, 2.0, 2.0, 1.5, 1.5, 1.5])
    scale = np.array([0.05, 0.05, 0.05, 0.2, 0.2, 0.2])  # [m/s, rad/s per unit]
    js = JoystickSource(k, mode="pose", pose_scale=scale, coords="mrf", timeout=0.1)
    u = np.array([1.0, 0.0, -0.5, 0.0, 0.0, 0.5])
    start = puma.crf_T_mrf()
    n = 50
    for i in range(n + 1):
        js.push(u, i * DT)
        out = js.contribution(puma, i * DT)
    des = js.desired_pose
    crf_R_mrf = _rot(puma, "mrf", "crf")
    np.testing.assert_allclose(des.translation, start.translation + crf_R_mrf @ (scale[:3] * u[:3]) * n * DT,
                               atol=1e-12)
    np.testing.assert_allclose(des.rotation, pin.exp3(crf_R_mrf @ (scale[3:] * u[3:]) * n * DT) @ start.rotation,
                               atol=1e-12)
    np.testing.assert_allclose(out.rate, PositionSource(des, k).rate(puma), atol=1e-12)
    assert out.coords == "crf"


def test_pose_mode_absolute_offsets_from_anchor(puma: qprate.Arm) -> None:
    scale = np.array([0.1, 0.1, 0.1, 0.3, 0.3, 0.3])  # [m, rad per unit]
    js = JoystickSource(1.0, mode="pose", pose_mode="absolute", pose_scale=scale, coords="crf")
    start = puma.crf_T_mrf()
    js.push(np.zeros(6), 0.0)
    js.contribution(puma, 0.0)
    u = np.array([0.5, -1.0, 0.0, 0.0, 0.5, 0.0])
    js.push(u, DT)
    out = js.contribution(puma, DT)
    des = js.desired_pose
    np.testing.assert_allclose(des.translation, start.translation + scale[:3] * u[:3], atol=1e-12)
    np.testing.assert_allclose(des.rotation, pin.exp3(scale[3:] * u[3:]) @ start.rotation, atol=1e-12)
    e_rot = start.rotation @ pin.log3(start.rotation.T @ des.rotation)
    np.testing.assert_allclose(out.rate, np.concatenate([scale[:3] * u[:3], e_rot]), atol=1e-12)
    js.push(np.zeros(6), 2 * DT)  # back to centre: back to the anchor
    np.testing.assert_allclose(js.contribution(puma, 2 * DT).rate, 0.0, atol=1e-12)


def test_shared_control_joystick_adds_to_position(puma: qprate.Arm) -> None:
    target = puma.crf_T_mrf()
    target.translation += np.array([0.02, 0.0, 0.0])
    pos = PositionSource(target, 1.0)
    js = JoystickSource(0.1, coords="crf")
    junction = SummingJunction([pos, js])
    js.push(np.array([0.0, 1.0, 0, 0, 0, 0]), 0.0)
    rec = junction.step(puma, 0.0)
    np.testing.assert_allclose(rec.total, pos.rate(puma) + np.array([0, 0.1, 0, 0, 0, 0]), atol=EXACT)
    js.push(np.zeros(6), DT)  # stick released: only the autonomous command remains
    np.testing.assert_allclose(junction.step(puma, DT).total, pos.rate(puma), atol=EXACT)


def test_trace_input_replay_interpolation_and_hold(puma: qprate.Arm) -> None:
    times = np.array([0.0, 0.1, 0.3])
    samples = np.array([np.zeros(6), np.ones(6), -np.ones(6)])
    lin = TraceInput(times, samples)
    hold = TraceInput(times, samples, interpolation="hold")
    np.testing.assert_allclose(lin.value(0.05), np.full(6, 0.5))
    np.testing.assert_allclose(lin.value(0.2), np.zeros(6), atol=EXACT)
    np.testing.assert_allclose(hold.value(0.05), np.zeros(6))
    np.testing.assert_allclose(hold.value(0.2), np.ones(6))
    ts = np.linspace(-0.1, 0.5, 37)
    np.testing.assert_allclose(lin.values(ts), np.array([lin.value(t).copy() for t in ts]), atol=EXACT)
    np.testing.assert_allclose(hold.values(ts), np.array([hold.value(t).copy() for t in ts]), atol=EXACT)
    assert lin.poll(-0.01) is None
    # Replay through a joystick: the contribution follows the trace, then goes stale after its end.
    js = JoystickSource(2.0, provider=lin, timeout=0.1)
    grid = DT * np.arange(300)
    outs = [js.contribution(puma, t) for t in grid]
    for t, o in zip(grid, outs, strict=True):
        if t <= 0.3:
            assert o.valid
            np.testing.assert_allclose(o.rate, 2.0 * lin.value(t), atol=1e-12)
        elif t > 0.4 + 1e-12:
            assert o.status == "stale" and np.all(o.rate == 0.0)


def test_trace_files_roundtrip_and_errors(tmp_path: Path) -> None:
    trace = trace_from_segments([(0.01, np.ones(6)), (0.02, np.arange(6.0))], DT)
    assert trace.times.size == 15 and trace.interpolation == "hold"
    for name in ("t.npz", "t.csv"):
        trace.save(tmp_path / name)
        back = TraceInput.load(tmp_path / name, interpolation="hold")
        np.testing.assert_array_equal(back.times, trace.times)
        np.testing.assert_array_equal(back.samples, trace.samples)
    (tmp_path / "noheader.csv").write_text("0,1,2,3,4,5,6\n0.1,1,1,1,1,1,1\n")
    assert TraceInput.load(tmp_path / "noheader.csv").samples.shape == (2, 6)
    (tmp_path / "bad.csv").write_text("time,x\n0,1\n")
    np.savez(tmp_path / "bad.npz", t=np.zeros(2))
    (tmp_path / "t.txt").write_text("")
    for bad in ("missing.csv", "bad.csv", "bad.npz", "t.txt"):
        with pytest.raises(TraceFormatError):
            TraceInput.load(tmp_path / bad)
    for times, samples in (([0.0, 0.0], np.zeros((2, 6))), ([0.0, 1.0], np.zeros((2, 5))),
                           ([0.0, np.nan], np.zeros((2, 6))), ([], np.zeros((0, 6)))):
        with pytest.raises(TraceFormatError):
            TraceInput(times, samples)


def test_joystick_bad_inputs_raise_before_state_changes(puma: qprate.Arm) -> None:
    js = JoystickSource(np.full(6, 0.1))
    assert js.push(np.ones(6), 1.0)
    for bad, err in ((np.full(6, np.nan), NonFiniteInputError), (np.ones(5), InputShapeError),
                     ("x", InputShapeError)):
        with pytest.raises(err):
            js.push(bad, 2.0)
        np.testing.assert_array_equal(js.sample, np.ones(6))
        assert js.sample_time == 1.0
    assert not js.push(np.zeros(6), 0.5), "an out-of-order sample is dropped"
    np.testing.assert_array_equal(js.sample, np.ones(6))
    for bad, err, field in ((np.ones(5), InputShapeError, "K_HC"), (-1.0, InvalidParameterError, "K_HC"),
                            (np.full(6, np.inf), NonFiniteInputError, "K_HC")):
        with pytest.raises(err, match=field):
            js.set_gains(bad)
        with pytest.raises(err, match=field):
            JoystickSource(bad)
        np.testing.assert_array_equal(js.gains, np.full(6, 0.1))
    with pytest.raises(FrameError, match="tool"):
        JoystickSource(1.0, coords="tool")
    with pytest.raises(FrameError):
        SummingJunction(coords="lens")
    with pytest.raises(FrameError):
        ConstSource("c", np.zeros(6), coords="sensor")
    for kwargs in ({"deadband": -0.1}, {"timeout": 0.0}, {"max_rate_change": 0.0}, {"mode": "velocity"},
                   {"pose_mode": "relative"}, {"pose_scale": [1.0, 2.0]}, {"name": ""}, {"provider": object()}):
        with pytest.raises(QprateError):
            JoystickSource(1.0, **kwargs)  # type: ignore[arg-type]
    with pytest.raises(NonFiniteInputError):
        js.contribution(puma, float("nan"))
    assert js.contribution(puma, 1.0).valid, "the rejected calls left the source usable"


def test_source_clock_is_used_without_explicit_time(puma: qprate.Arm) -> None:
    now = [10.0]
    js = JoystickSource(1.0, clock=lambda: now[0], timeout=0.1)
    js.push(np.ones(6))
    assert js.sample_time == 10.0 and js.contribution(puma).valid
    now[0] = 10.2
    assert js.contribution(puma).status == "stale"
    np.testing.assert_array_equal(js.rate(puma), np.zeros(6))


# ====================================================================== device adapters
def test_gamepad_missing_package_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    from qprate.sources.devices import Gamepad

    monkeypatch.setitem(sys.modules, "pygame", None)  # makes "import pygame" raise ImportError
    with pytest.raises(DeviceUnavailableError, match="pip install pygame") as info:
        Gamepad()
    assert info.value.reason == "missing_package" and info.value.hint == 'pip install "qprate[gamepad]"'
    assert info.value.device == "gamepad" and isinstance(info.value, QprateError)


def test_gamepad_no_device_with_real_pygame(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")
    monkeypatch.setenv("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame  # in the test extra

    from qprate.sources.devices import Gamepad

    pygame.display.init()
    pygame.joystick.init()
    assert pygame.joystick.get_count() == 0, "a joystick is connected; the no-device path cannot be exercised"
    with pytest.raises(DeviceUnavailableError, match="no joystick or gamepad is connected") as info:
        Gamepad()
    assert info.value.reason == "no_device"


def _fake_pygame(count: int, axes: list[float]) -> types.ModuleType:
    mod = types.ModuleType("pygame")

    class Error(RuntimeError):
        pass

    class Joystick:
        def __init__(self, index: int) -> None:
            self.index = index

        def init(self) -> None: ...
        def quit(self) -> None: ...
        def get_name(self) -> str:
            return "fake pad"

        def get_numaxes(self) -> int:
            return len(axes)

        def get_axis(self, i: int) -> float:
            return axes[i]

    mod.error = Error  # type: ignore[attr-defined]
    mod.display = types.SimpleNamespace(get_init=lambda: True, init=lambda: None)  # type: ignore[attr-defined]
    mod.joystick = types.SimpleNamespace(init=lambda: None, get_count=lambda: count,  # type: ignore[attr-defined]
                                         Joystick=Joystick)
    mod.event = types.SimpleNamespace(pump=lambda: None)  # type: ignore[attr-defined]
    return mod


def test_gamepad_adapter_maps_axes_with_fake_backend(monkeypatch: pytest.MonkeyPatch, puma: qprate.Arm) -> None:
    from qprate.sources.devices import Gamepad

    monkeypatch.setitem(sys.modules, "pygame", _fake_pygame(0, []))
    with pytest.raises(DeviceUnavailableError) as info:
        Gamepad()
    assert info.value.reason == "no_device"
    monkeypatch.setitem(sys.modules, "pygame", _fake_pygame(1, [0.1, -0.2, 0.3, 0.4, -0.5, 0.6]))
    with Gamepad(axes=(0, 1, 4, None, None, 3), signs=(1, -1, -1, 1, 1, -1)) as pad:
        sample, stamp = pad.poll(1.5)
        np.testing.assert_allclose(sample, [0.1, 0.2, 0.5, 0.0, 0.0, -0.4])
        assert stamp == 1.5
        js = JoystickSource(1.0, provider=pad)
        assert js.contribution(puma, 2.0).valid
    with pytest.raises(InvalidParameterError, match="needs 8 axes"):
        Gamepad(axes=(0, 1, 2, 3, 4, 7))
    with pytest.raises(DeviceUnavailableError):
        Gamepad(index=3)


def test_spacemouse_missing_package_and_no_device(monkeypatch: pytest.MonkeyPatch) -> None:
    from qprate.sources.devices import SpaceMouse

    monkeypatch.setitem(sys.modules, "pyspacemouse", None)
    with pytest.raises(DeviceUnavailableError, match="pip install pyspacemouse") as info:
        SpaceMouse()
    assert info.value.reason == "missing_package" and info.value.hint == 'pip install "qprate[spacemouse]"'

    fake = types.ModuleType("pyspacemouse")
    fake.open = lambda **_: None  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "pyspacemouse", fake)
    with pytest.raises(DeviceUnavailableError, match="no SpaceMouse found") as info:
        SpaceMouse()
    assert info.value.reason == "no_device"

    def failing_open(**_: object) -> None:
        raise OSError("permission denied on /dev/hidraw0")

    fake.open = failing_open  # type: ignore[attr-defined]
    with pytest.raises(DeviceUnavailableError, match="permission denied") as info:
        SpaceMouse()
    assert info.value.reason == "no_device"


def test_spacemouse_adapter_reads_state_with_fake_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    from qprate.sources.devices import SpaceMouse

    state = types.SimpleNamespace(t=0.0, x=0.1, y=0.2, z=0.3, roll=0.4, pitch=0.5, yaw=0.6, buttons=[0, 0])
    dev = types.SimpleNamespace(read=lambda: state, close=lambda: None)
    fake = types.ModuleType("pyspacemouse")
    fake.open = lambda **_: dev  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "pyspacemouse", fake)
    with SpaceMouse(signs=(1, 1, 1, -1, -1, -1)) as sm:
        sample, stamp = sm.poll(0.25)
    np.testing.assert_allclose(sample, [0.1, 0.2, 0.3, -0.4, -0.5, -0.6])
    assert stamp == 0.25


# ====================================================================== force control
def _weight_reading(arm: qprate.Arm, sensor: str, mass: float, com: np.ndarray) -> np.ndarray:
    """The tool's weight as the sensor reads it, via pin: a World-axes force at the CoM moved to S."""
    world_T_s = arm.frame_pose(sensor)
    world_T_com = pin.SE3(np.eye(3), world_T_s.act(com))  # frame at the CoM, World axes
    s_T_com = world_T_s.actInv(world_T_com)
    return s_T_com.act(pin.Force(mass * G, np.zeros(3))).vector


def test_gravity_compensation_three_orientations_leaves_zero(puma: qprate.Arm) -> None:
    mass, com = 1.3, np.array([0.01, -0.02, 0.05])
    force = ForceSource(np.full(6, 0.01), sensor="ft_sensor", tool_mass=mass, tool_com=com, timeout=None)
    tilts = []
    for q3, q5 in ((0.8, 0.0), (0.8, -1.7), (-0.5, -1.7)):  # tool axis about 10, 85 and 160 deg from down
        q = PUMA_NOMINAL.copy()
        q[2], q[4] = q3, q5
        puma.update(q)
        reading = _weight_reading(puma, "ft_sensor", mass, com)
        assert np.linalg.norm(reading[:3]) == pytest.approx(mass * 9.81)
        tilts.append(np.rad2deg(np.arccos(np.clip(-puma.frame_pose("ft_sensor").rotation[2, 2], -1, 1))))
        np.testing.assert_allclose(force.gravity_wrench(puma), reading, atol=EXACT)
        force.set_wrench(reading, 0.0)
        np.testing.assert_allclose(force.contact_wrench(puma), 0.0, atol=EXACT)
        out = force.contribution(puma, 0.0)
        assert out.valid and out.coords == "mrf"
        np.testing.assert_allclose(out.rate, 0.0, atol=EXACT)
    assert min(tilts) < 20.0 and max(tilts) > 150.0 and any(60.0 < t < 120.0 for t in tilts), tilts


def test_eq5_matches_hand_built_wrench_transform_on_random_poses(rng: np.random.Generator) -> None:
    arm = qprate.load_arm("puma560")
    for _ in range(30):
        arm.set_mrf(pin.SE3.Random())
        wrist_T_s = pin.SE3.Random()
        arm.update(arm.random_configuration(rng))
        force = ForceSource(1.0, sensor=wrist_T_s)
        w_s = rng.normal(size=6) * np.array([20, 20, 20, 2, 2, 2])
        got = force.contact_wrench(arm, w_s)
        # (a) Eq. 5 written out: f_M = M_R_S f_S, m_M = M_R_S m_S + r x f_M.
        mrf_T_s = arm.wrist_T_mrf.inverse() * wrist_T_s
        rot, r = mrf_T_s.rotation, mrf_T_s.translation
        f_m = rot @ w_s[:3]
        np.testing.assert_allclose(got, np.concatenate([f_m, rot @ w_s[3:] + np.cross(r, f_m)]), atol=EXACT * 100)
        # (b) through World with pin: S -> World -> MRF.
        world_T_s = arm.world_T_wrist * wrist_T_s
        via_world = arm.world_T_mrf.actInv(world_T_s.act(pin.Force(w_s)))
        np.testing.assert_allclose(got, via_world.vector, atol=EXACT * 100)
        np.testing.assert_allclose(force.applied_wrench(arm, w_s), -got, atol=EXACT)


def test_fma_yields_to_a_push(puma: qprate.Arm, rng: np.random.Generator) -> None:
    """The environment pushes the tool along +x of S: the MRF moves along that push."""
    k_f = np.array([0.002, 0.002, 0.002, 0.05, 0.05, 0.05])
    wrist_T_s = _se3((0.4, -0.3, 1.2), (0.0, 0.0, 0.0))
    puma.set_mrf(wrist_T_s)
    force = ForceSource(k_f, sensor=wrist_T_s)  # S coincides with the MRF
    push = 7.0
    force.set_wrench(np.array([push, 0.0, 0.0, 0.0, 0.0, 0.0]), 0.0)
    out = force.contribution(puma, 0.0)
    np.testing.assert_allclose(out.rate, [0.002 * push, 0, 0, 0, 0, 0], atol=EXACT)
    rec = SummingJunction([force], coords="world").step(puma, 0.0)
    world_push_dir = (puma.world_T_wrist * wrist_T_s).rotation[:, 0]
    np.testing.assert_allclose(rec.total[:3], 0.002 * push * world_push_dir, atol=EXACT)
    # General S offset: the linear rate still has a positive component along the push.
    for _ in range(10):
        wrist_T_s = pin.SE3.Random()
        force = ForceSource(k_f, sensor=wrist_T_s)
        f_s = rng.normal(size=3)
        force.set_wrench(np.concatenate([f_s, np.zeros(3)]), 0.0)
        v_world = change_coords(puma, force.contribution(puma, 0.0).rate, "mrf", "world")[:3]
        push_world = (puma.world_T_wrist * wrist_T_s).rotation @ f_s
        assert v_world @ push_world > 0.0
        np.testing.assert_allclose(v_world, 0.002 * push_world, atol=EXACT)


def _virtual_contact_loop(k_f: np.ndarray, desired_world: np.ndarray, surface: Callable[[np.ndarray], np.ndarray],
                          steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Puma with S = MRF = tool tip against a stiff virtual surface (kinematic plant, reference resolver).

    ``surface(p_world)`` gives the environment's force on the tool in World at MRF position
    ``p``. Returns the MRF positions and the contact forces (World) per step.
    """
    arm = qprate.load_arm("puma560")
    arm.set_mrf("tool_tip")
    force = ForceSource(k_f, sensor="tool_tip", timeout=None)
    junction = SummingJunction([force], coords="crf")
    ctrl = qprate.RateController(arm, qprate.ReferenceResolver(), DT, PUMA_NOMINAL)
    positions, forces = np.zeros((steps, 3)), np.zeros((steps, 3))
    q = PUMA_NOMINAL.copy()
    for k in range(steps):
        arm.update(q)
        world_T_s = arm.frame_pose("tool_tip")
        f_world = surface(world_T_s.translation)
        force.set_wrench(np.concatenate([world_T_s.rotation.T @ f_world, np.zeros(3)]), k * DT)
        force.set_desired(np.concatenate([arm.rotation_to("mrf") @ desired_world, np.zeros(3)]))
        total = junction.step(arm, k * DT).total
        q = ctrl.step(total, "crf", q_measured=q).q_cmd
        positions[k], forces[k] = world_T_s.translation, f_world
    return positions, forces


def test_fma_closed_loop_backs_out_of_a_wall() -> None:
    arm = qprate.load_arm("puma560")
    arm.set_mrf("tool_tip")
    arm.update(PUMA_NOMINAL)
    x0 = arm.world_T_mrf.translation[0]
    wall, stiff = x0 - 0.01, 2000.0  # wall occupies x > wall; the tool starts 1 cm inside it

    def surface(p: np.ndarray) -> np.ndarray:
        return np.array([-stiff * max(p[0] - wall, 0.0), 0.0, 0.0])  # pushes the tool out, along -x

    k_f = np.array([0.002, 0.002, 0.002, 0.0, 0.0, 0.0])
    pos, f = _virtual_contact_loop(k_f, np.zeros(3), surface, 600)
    depth = pos[:, 0] - wall
    assert np.all(np.diff(depth) < 1e-12), "penetration decreases at every step: the arm yields"
    assert depth[-1] < 0.01 * np.exp(-2.0) and depth[-1] > -1e-6, "backs out to the surface, no overshoot"
    assert np.abs(f[-1]).max() < 0.05 * stiff * 0.01


def test_commanded_wrench_presses_on_a_floor() -> None:
    arm = qprate.load_arm("puma560")
    arm.set_mrf("tool_tip")
    arm.update(PUMA_NOMINAL)
    floor, stiff = arm.world_T_mrf.translation[2] - 0.003, 5000.0  # 3 mm below the tool

    def surface(p: np.ndarray) -> np.ndarray:
        return np.array([0.0, 0.0, stiff * max(floor - p[2], 0.0)])  # pushes the tool up

    k_f = np.full(3, 0.002).tolist() + [0.0] * 3
    pos, f = _virtual_contact_loop(np.array(k_f), np.array([0.0, 0.0, -5.0]), surface, 600)
    assert pos[5, 2] < pos[0, 2], "free space: F_DES along -z moves the tool down"
    np.testing.assert_allclose(f[-1], [0.0, 0.0, 5.0], atol=0.05)  # the floor pushes back with 5 N


def test_commanded_wrench_error_sign(puma: qprate.Arm) -> None:
    k_f = np.full(6, 0.01)
    force = ForceSource(k_f, sensor=MRF_OFFSET, desired=np.array([0.0, 0.0, -5.0, 0.0, 0.0, 0.0]))
    force.set_wrench(np.zeros(6), 0.0)
    np.testing.assert_allclose(force.contribution(puma, 0.0).rate, [0, 0, -0.05, 0, 0, 0], atol=EXACT)
    force.set_wrench(np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0]), 0.0)  # environment pushes back: E = 0
    np.testing.assert_allclose(force.contribution(puma, 0.0).rate, 0.0, atol=EXACT)
    np.testing.assert_allclose(force.error(puma), 0.0, atol=EXACT)
    force.set_desired(np.array([1.0, 0.0, -5.0, 0.0, 0.2, 0.0]))  # per step
    np.testing.assert_allclose(force.contribution(puma, 0.0).rate, [0.01, 0, 0, 0, 0.002, 0], atol=EXACT)
    with pytest.raises(NonFiniteInputError):
        force.set_desired(np.array([np.nan, 0, 0, 0, 0, 0]))
    np.testing.assert_allclose(force.desired, [1.0, 0.0, -5.0, 0.0, 0.2, 0.0])


def test_nan_samples_are_flagged_and_dropped(puma: qprate.Arm) -> None:
    force = ForceSource(0.01, sensor=MRF_OFFSET, timeout=0.1)  # S = MRF
    assert force.contribution(puma, 0.0).status == "no_input"
    assert force.set_wrench(np.array([1.0, 0, 0, 0, 0, 0]), 0.0)
    assert force.contribution(puma, 0.0).valid
    assert not force.set_wrench(np.array([np.nan, 0, 0, 0, 0, 0]), DT)
    out = force.contribution(puma, DT)
    assert not out.valid and out.status == "bad_sample" and np.all(out.rate == 0.0)
    assert force.bad_samples == 1
    np.testing.assert_array_equal(force.reading, [1.0, 0, 0, 0, 0, 0])  # the bad one never replaced it
    assert not force.set_wrench(np.array([0, 0, np.inf, 0, 0, 0]), 2 * DT)
    assert force.bad_samples == 2
    assert force.set_wrench(np.array([2.0, 0, 0, 0, 0, 0]), 3 * DT)
    np.testing.assert_allclose(force.contribution(puma, 3 * DT).rate, [0.02, 0, 0, 0, 0, 0], atol=EXACT)
    assert force.contribution(puma, 3 * DT + 0.11).status == "stale"
    with pytest.raises(InputShapeError):
        force.set_wrench(np.zeros(5), 4 * DT)
    np.testing.assert_array_equal(force.reading, [2.0, 0, 0, 0, 0, 0])


def test_force_source_bad_parameters() -> None:
    for kwargs, err, field in (({"gains": np.ones(7)}, InputShapeError, "K_F"),
                               ({"gains": -0.1}, InvalidParameterError, "K_F"),
                               ({"gains": np.full(6, np.nan)}, NonFiniteInputError, "K_F"),
                               ({"tool_mass": -1.0}, InvalidParameterError, "tool_mass"),
                               ({"tool_com": np.zeros(2)}, InputShapeError, "tool_com"),
                               ({"desired": np.zeros(3)}, InputShapeError, "F_DES"),
                               ({"timeout": -1.0}, InvalidParameterError, "timeout"),
                               ({"sensor": np.eye(4)}, InputShapeError, "sensor")):
        with pytest.raises(err, match=field):
            ForceSource(**kwargs)  # type: ignore[arg-type]
    force = ForceSource(0.1)
    with pytest.raises(InvalidParameterError):
        force.set_tool(-2.0, np.zeros(3))
    assert force.tool_mass == 0.0
    arm = qprate.load_arm("puma560")
    arm.update(PUMA_NOMINAL)
    with pytest.raises(FrameError):
        ForceSource(0.1, sensor="link3").contact_wrench(arm, np.zeros(6))
    load = types.SimpleNamespace(mass=0.5, com=np.array([0.0, 0.0, 0.05]))
    assert ForceSource.from_tool_load(load, 0.1).tool_mass == 0.5


def test_force_source_matches_mujoco_sensor_convention() -> None:
    """Against the MuJoCo plant: at rest the compensated reading vanishes; in contact FMA yields.

    The joystick drives the tool into a wall (rate into the wall plus FMA on all axes:
    naturally-transitioning rate-to-force), then the stick is released and FMA alone must
    back the tool off until the contact force is gone.
    """
    from qprate.sim import ForceTorqueSensor, Plant, SceneItem

    arm = qprate.load_arm("panda")
    arm.set_mrf("tool_tip")
    q0 = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 3.3, 0.785])  # tool roughly horizontal, along +x
    arm.update(q0)
    tip = arm.world_T_mrf.translation
    plant = Plant.from_shipped("panda", [SceneItem("wall", (tip[0] + 0.005, 0.0, tip[2]))])  # face normal -x
    sensor = ForceTorqueSensor(plant)
    plant.reset(q0, arm)
    plant.command(q0, arm)
    plant.step()  # the sensor's data are those of the last physics step: take one after the reset
    force = ForceSource.from_tool_load(sensor.tool, np.array([0.001] * 3 + [0.02] * 3), sensor="ft_sensor",
                                       name="fma", timeout=None)
    js = JoystickSource(np.array([0.02, 0, 0, 0, 0, 0]), coords="world", timeout=0.1)
    junction = SummingJunction([js, force], coords="crf")  # CRF = World
    ctrl = qprate.RateController(arm, qprate.ReferenceResolver(), plant.control_period, q0)
    n, release = 1400, 600
    f_x, fma_x, contact = np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool)
    for k in range(n):
        t = plant.time
        q = plant.read_joints(arm)
        arm.update(q)
        force.set_wrench(sensor.read(), t)
        if k < release:
            js.push(np.array([1.0, 0, 0, 0, 0, 0]), t)  # +x: into the wall
        if k == 0:
            np.testing.assert_allclose(force.contact_wrench(arm), 0.0, atol=0.01)
        rec = junction.step(arm, t)
        f_x[k] = change_coords(arm, force.contact_wrench(arm), "mrf", "world")[0]
        fma_x[k] = rec.rate_of("fma")[0]
        contact[k] = plant.data.ncon > 0
        plant.command(ctrl.step(rec.total, "crf", q_measured=q).q_cmd, arm)
        plant.step()
    # Before the first contact the compensated reading holds only the tool's inertial wrench.
    first = int(np.argmax(contact))
    assert first > 0 and np.abs(f_x[:first]).max() < 1.0
    pressing = contact & (np.abs(f_x) > 1.0)
    assert pressing[:release].sum() > 100, "the stick drove the tool into contact"
    assert np.all(f_x[pressing] < 0.0), "the wall pushes the tool out of the wall (-x), as documented"
    assert np.all(fma_x[pressing] < 0.0), "FMA moves the tool out of the wall, yielding to the push"
    peak = -f_x[:release].min()
    assert np.abs(f_x[-100:]).max() < 0.02 * peak, "released: FMA backs off until the contact force is gone"


# ====================================================================== force reflection
def _grip_jacobian(hc: qprate.Arm, q: np.ndarray, ref: pin.ReferenceFrame) -> np.ndarray:
    model = hc.model
    data = model.createData()
    return pin.computeFrameJacobian(model, data, q, model.getFrameId("hc_grip"), ref)


def test_reflection_torques_equal_grip_jacobian_transpose(rng: np.random.Generator) -> None:
    k_fr = np.array([0.5, 0.5, 0.5, 0.2, 0.2, 0.2])
    refl = ForceReflection(gains=k_fr, max_torque=None)
    refl_base = ForceReflection(gains=k_fr, device_coords="base", max_torque=None)
    hc = refl.hand_controller
    assert hc.nv == 6 and hc.base_frame == "hc_base" and hc.wrist_frame == "hc_link6"
    for _ in range(20):
        q = hc.random_configuration(rng)
        w = rng.normal(size=6) * np.array([5, 5, 5, 0.5, 0.5, 0.5])
        tau = refl.torques(q, w)
        np.testing.assert_allclose(tau, _grip_jacobian(hc, q, pin.LOCAL).T @ (k_fr * w), atol=1e-9)
        # Wrench components in the device base axes (hc_base is the model's root: World axes).
        tau_b = refl_base.torques(q, w)
        np.testing.assert_allclose(tau_b, _grip_jacobian(hc, q, pin.LOCAL_WORLD_ALIGNED).T @ (k_fr * w), atol=1e-9)


def test_reflection_pushes_the_hand_away_from_the_contact(rng: np.random.Generator) -> None:
    """At rest, gravity-compensated, the grip accelerates along the reflected contact force."""
    refl = ForceReflection(gains=0.3, device_coords="base", max_torque=None)
    hc = refl.hand_controller
    model, data = hc.model, hc.model.createData()
    for i in range(30):
        q = HAND_CONTROLLER_HOME if i == 0 else hc.random_configuration(rng, margin=0.1)
        f = np.array([1.0, 0.0, 0.0]) if i == 0 else rng.normal(size=3)  # env pushes tool along f
        tau = refl.torques(q, np.concatenate([f, np.zeros(3)]))
        qdd = np.linalg.solve(pin.crba(model, data, q), tau)
        a = _grip_jacobian(hc, q, pin.LOCAL_WORLD_ALIGNED) @ qdd  # grip acceleration at rest, base axes
        assert a[:3] @ f > 0.0, "the grip's linear acceleration has a positive component along f"
        assert (0.3 * np.concatenate([f, np.zeros(3)])) @ a == pytest.approx(tau @ qdd, rel=1e-9)


def test_reflection_saturates_keeping_direction_and_rejects_bad_input() -> None:
    refl = ForceReflection(gains=1.0)
    big = np.array([200.0, -100.0, 50.0, 5.0, 0.0, 1.0])
    free = ForceReflection(gains=1.0, max_torque=None).torques(HAND_CONTROLLER_HOME, big)
    tau = refl.torques(HAND_CONTROLLER_HOME, big)
    assert refl.saturation < 1.0
    assert np.all(np.abs(tau) <= refl.max_torque + 1e-12)
    np.testing.assert_allclose(tau, refl.saturation * free, atol=1e-12)
    with pytest.raises(InputShapeError):
        refl.torques(np.zeros(5), np.zeros(6))
    with pytest.raises(NonFiniteInputError):
        refl.torques(HAND_CONTROLLER_HOME, np.full(6, np.nan))
    with pytest.raises(InvalidParameterError, match="K_FR"):
        ForceReflection(gains=-1.0)
    with pytest.raises(FrameError):
        ForceReflection(device_coords="mrf")  # type: ignore[arg-type]
    with pytest.raises(FrameError):
        ForceReflection(grip_frame="nope")
    with pytest.raises(InvalidParameterError):
        ForceReflection(max_torque=np.zeros(6))


def test_hand_controller_model_is_plausible() -> None:
    hc = load_hand_controller()
    assert hc.joint_names == tuple(f"hc_joint{i}" for i in range(1, 7))
    assert np.all(hc.q_min < 0.0) and np.all(hc.q_max > 0.0) and np.all(np.isfinite(hc.q_min))
    assert np.all(hc.model.effortLimit > 0.0) and np.all(hc.model.effortLimit <= 2.0)
    hc.update(HAND_CONTROLLER_HOME)
    reach = np.linalg.norm(hc.world_T_mrf.translation)
    assert 0.1 < reach < 0.5, "desktop size"
    assert np.linalg.svd(hc.jacobian("wrist"), compute_uv=False)[-1] > 0.05, "home is well conditioned"
    assert sum(i.mass for i in hc.model.inertias[1:]) < 1.0
