"""The safety layer as rate filters: the filters themselves, and supervisors over any controller.

Frames: World axes; rates [rad/s], twists [m/s, rad/s], times [s].
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import qprate
from qprate import QPResolver, RateController
from qprate.control import RateFilter
from qprate.errors import InvalidParameterError, UnstableGainError
from qprate.safety import (
    FiniteGuard,
    ForceGainCheck,
    HaltLatch,
    ResumeRamp,
    SafeController,
    SafetyState,
    SingularityFilter,
    SingularityMonitor,
    SpeedCap,
    SpeedCapFilter,
    Watchdog,
    ZeroCommandHold,
    wrist_to_mrf_twist,
)
from studies.robust import harness as H

Q0 = H.Q0["panda"]
X = np.array([0.08, -0.05, 0.04, 0.0, 0.3, -0.2])


def _panda() -> qprate.Arm:
    arm = qprate.load_arm("panda")
    arm.set_mrf("tool_tip")
    return arm


class _Plan:
    """A one-arm plan: rates and their box."""

    def __init__(self, qdot: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> None:
        self.qdot, self.lb, self.ub = np.array(qdot, dtype=float), lb, ub


class _Delegating:
    """A one-arm controller that is no RateController: it forwards the public phases to one."""

    def __init__(self, inner: RateController) -> None:
        self._inner = inner
        self.arm, self.dt = inner.arm, inner.dt

    q_cmd = property(lambda self: self._inner.q_cmd)
    qdot = property(lambda self: self._inner.qdot)

    def reset(self, q0: np.ndarray, qdot0: np.ndarray | None = None) -> None:
        self._inner.reset(q0, qdot0)

    def update(self, q_measured: np.ndarray | None = None) -> None:
        self._inner.update(q_measured)

    def solve(self, xdot_mrf: np.ndarray, coords: str = "crf") -> Any:
        return self._inner.solve(xdot_mrf, coords)

    def commit(self, qdot: np.ndarray | None = None) -> Any:
        return self._inner.commit(qdot)

    def step(self, xdot_mrf: np.ndarray, coords: str = "crf", q_measured: np.ndarray | None = None) -> Any:
        return self._inner.step(xdot_mrf, coords, q_measured)


class _Halve:
    """An extra filter: halves the rates, and counts its calls."""

    def __init__(self) -> None:
        self.twists = self.rates = 0

    def filter_twist(self, controller: Any, xdot_mrf: np.ndarray, coords: str) -> np.ndarray:
        self.twists += 1
        return xdot_mrf

    def filter_rates(self, controller: Any, plan: Any) -> None:
        self.rates += 1
        plan.qdot *= 0.5


def test_every_safety_function_is_a_rate_filter() -> None:
    filters = [Watchdog(0.1), HaltLatch(), ResumeRamp(0.2, H.DT), ZeroCommandHold(), FiniteGuard(),
               SingularityFilter(SingularityMonitor()), SpeedCapFilter(SpeedCap()),
               ForceGainCheck([0.0, 0.0, 5e-4, 0.0, 0.0, 0.0], 1e5, H.DT)]
    for f in filters:
        assert isinstance(f, RateFilter), type(f).__name__


def test_holds_clip_zero_into_the_box() -> None:
    """Zero rate inside the limits; the fastest recovery when the box excludes zero (a joint outside)."""
    lb, ub = np.array([-1.0, 0.3, -2.0]), np.array([1.0, 2.0, -0.5])
    hold = ZeroCommandHold()
    for twist, want in ((np.zeros(6), np.array([0.0, 0.3, -0.5])), (X, np.array([0.4, 0.5, -1.0]))):
        plan = _Plan([0.4, 0.5, -1.0], lb, ub)
        hold.filter_twist(_Delegating(RateController(_panda(), QPResolver(), H.DT, Q0)), twist, "world")
        hold.filter_rates(None, plan)
        assert np.array_equal(plan.qdot, want)
    guard = FiniteGuard()
    plan = _Plan([np.nan, 0.5, -1.0], lb, ub)
    guard.filter_rates(None, plan)
    assert guard.replaced == (True,) and np.array_equal(plan.qdot, [0.0, 0.3, -0.5])


def test_wrist_to_mrf_twist_inverts_eq1() -> None:
    arm = _panda()
    arm.update(Q0)
    rng = np.random.default_rng(4)
    for coords in ("world", "base", "crf", "mrf", "wrist"):
        x = rng.normal(size=6)
        wrist = arm.mrf_twist_to_wrist(x, coords, coords)
        np.testing.assert_allclose(wrist_to_mrf_twist(arm, wrist, coords), x, atol=1e-12)


def test_supervisor_takes_any_controller_and_leaves_it_untouched() -> None:
    """A controller that only has the public phases gives the same supervised steps; wrapping changes nothing."""
    plain = RateController(_panda(), QPResolver(), H.DT, Q0)
    before = dict(vars(plain))
    a = SafeController(plain)
    assert vars(plain).keys() == before.keys() and all(vars(plain)[k] is v for k, v in before.items())
    b = SafeController(_Delegating(RateController(_panda(), QPResolver(), H.DT, Q0)))
    for k in range(40):
        sa, sb = a.step(X, "world", t=k * H.DT), b.step(X, "world", t=k * H.DT)
        assert np.array_equal(sa.qdot, sb.qdot) and np.array_equal(sa.q_cmd, sb.q_cmd)
        assert sa.state is sb.state and sa.speed_scale == sb.speed_scale
    with pytest.raises(InvalidParameterError, match="Controller"):
        SafeController(H.dual_cell())  # type: ignore[arg-type]


def test_extra_filters_act_last_and_malformed_ones_are_named() -> None:
    halve = _Halve()
    ref = SafeController(RateController(_panda(), QPResolver(), H.DT, Q0), speed_cap=None)
    safe = SafeController(RateController(_panda(), QPResolver(), H.DT, Q0), speed_cap=None, filters=[halve])
    st_ref, st = ref.step(X, "world", t=0.0), safe.step(X, "world", t=0.0)
    assert halve.twists == halve.rates == 1
    np.testing.assert_allclose(st.qdot, 0.5 * st_ref.qdot, rtol=0, atol=1e-15)
    ctrl = RateController(_panda(), QPResolver(), H.DT, Q0)
    for bad, match in (([object()], r"filters\[0\]"), ("halve", "sequence"), (3, "sequence")):
        with pytest.raises(InvalidParameterError, match=match):
            SafeController(ctrl, filters=bad)  # type: ignore[arg-type]


def test_force_gain_check_refuses_an_unstable_gain_at_construction() -> None:
    with pytest.raises(UnstableGainError, match="K_F"):
        ForceGainCheck([0.0, 0.0, 0.05, 0.0, 0.0, 0.0], 1e5, H.DT)
    check = ForceGainCheck.for_source(qprate.sources.ForceSource([0.0, 0.0, 5e-4, 0.0, 0.0, 0.0]), 1e5, H.DT)
    assert check.result.stable and check.filter_twist(None, X, "world") is X
    safe = SafeController(RateController(_panda(), QPResolver(), H.DT, Q0), filters=[check])
    assert safe.step(X, "world", t=0.0).state is SafetyState.NORMAL


def test_a_stop_overrides_acceleration_limits() -> None:
    """The resolver's acceleration limits would only let the rates ramp down: the stop holds at once."""
    arm = _panda()
    safe = SafeController(RateController(arm, QPResolver(acceleration_limits=np.full(arm.nv, 5.0)), H.DT, Q0),
                          heartbeat_timeout=0.05, speed_cap=None, singularity=None)
    safe.heartbeat(0.0)
    for k in range(100):
        safe.heartbeat(k * H.DT)
        st = safe.step(2.0 * X, "world", t=k * H.DT)
    assert np.max(np.abs(st.qdot)) > 5.0 * H.DT, "moving faster than one step of deceleration"
    q = safe.q_cmd
    st = safe.step(2.0 * X, "world", t=1.0)
    assert st.state is SafetyState.WATCHDOG_STOP and not np.any(st.qdot) and np.array_equal(st.q_cmd, q)
    assert not np.any(safe.qdot), "the controller's committed rate is zero too"
