"""The safety supervisor: a :class:`~qprate.RateController` (or a cell controller) behind a safety layer.

Per step, :meth:`SafeController.step` does, in this order:

1. **Validation** of every argument (twist, coordinates, encoder readings, time) before any
   state changes; bad input raises a named :class:`~qprate.errors.QprateError` subclass.
2. **Halt latch** (:meth:`SafeController.halt`): the first step after a halt sets the
   commanded angles to the measured ones (clipped into the position limits) with zero rate;
   every later step holds them with zero rate, until :meth:`SafeController.reset_halt`.
3. **Heartbeat watchdog** (``heartbeat_timeout``): when the newest
   :meth:`SafeController.heartbeat` is older than the timeout at the step's time ``t`` on the
   monotonic clock, the step's rate is exactly zero (commanded angles held). A stop is
   therefore in effect from the first step whose time exceeds the last heartbeat by more
   than the timeout, i.e. within ``timeout`` plus one control cycle.
4. **Resume ramp**: after a stop, a released halt, or (``soft_start``) a step with a zero
   commanded twist, the commanded twist is multiplied by a factor that rises linearly from
   0 to 1 over ``resume_time`` [s], so motion resumes without a jump.
5. The wrapped controller's resolver is replaced by a :class:`SafetyResolver`, which
   applies the **singularity filter** (:mod:`qprate.safety.singularity`) to the task before
   the original resolver solves it, replaces a non-finite answer by zero rate, and applies
   the **Cartesian speed cap** (:mod:`qprate.safety.speed`) to the result. A zero commanded
   twist gives exactly zero rate (``zero_command_holds``).

Priorities: a stop (halt, watchdog) gives zero rate even where acceleration limits would
ask for a ramp (a safety stop overrides smoothness); the speed cap overrides acceleration
limits; position and velocity limits are never overridden: every answer is clipped into
the step's position/velocity box, which contains zero whenever the commanded angles are
inside the limits.

The step's :class:`SafetyState` is the most severe condition: ``HALTED`` > ``WATCHDOG_STOP``
> ``SINGULAR_HALT`` > ``DECELERATE`` > ``NORMAL``; :attr:`SafeStep.degraded` says that the
resolver used a fallback (:class:`~qprate.resolvers.Path` ``FALLBACK_REFERENCE`` or ``ZERO``)
because its QP answer was rejected.

:class:`SafeCellController` applies the same layer to a multi-arm cell: heartbeat, halt and
resume ramp for all arms together, the singularity filter and the speed cap on every arm
(joint mode: on the one shared MRF twist and with one common factor, so the grasp is kept);
see its docstring.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._checks import as_vector, positive_scalar
from ..arm import _COORDS, Arm, Coords, TwistTask
from ..controller import RateController, Resolver
from ..errors import FrameError, InvalidParameterError
from ..limits import JointBounds
from ..resolvers import Path, RateSolution
from ..sources.base import Clock, check_time
from .singularity import SingularityLevel, SingularityMonitor, SingularityStatus
from .speed import SpeedCap


def _safety_settings(singularity: object, speed_cap: object, heartbeat_timeout: float | None,
                     resume_time: float, clock: object) -> tuple:
    """Validate the settings both supervisors share; defaults for ``_DEFAULT``.

    Returns:
        ``(singularity monitor or None, speed cap or None, heartbeat timeout [s] or None, resume time [s])``.

    Raises:
        InvalidParameterError: a setting of the wrong type or range, naming it.
    """
    if singularity == _DEFAULT:
        singularity = SingularityMonitor()
    if speed_cap == _DEFAULT:
        speed_cap = SpeedCap()
    if singularity is not None and not isinstance(singularity, SingularityMonitor):
        raise InvalidParameterError(f"singularity must be a SingularityMonitor or None; got {singularity!r}")
    if speed_cap is not None and not isinstance(speed_cap, SpeedCap):
        raise InvalidParameterError(f"speed_cap must be a SpeedCap or None; got {speed_cap!r}")
    timeout = None if heartbeat_timeout is None else positive_scalar(heartbeat_timeout, "heartbeat_timeout")
    resume = positive_scalar(resume_time, "resume_time", allow_zero=True)
    if not callable(clock):
        raise InvalidParameterError(f"clock must be a callable returning seconds; got {clock!r}")
    return singularity, speed_cap, timeout, resume


class SafetyState(enum.IntEnum):
    """What the safety layer did this step, from none to the most severe."""

    NORMAL = 0  #: no intervention (the speed cap may still have scaled the rate)
    DECELERATE = 1  #: inside the singularity decelerate band
    SINGULAR_HALT = 2  #: inside the singularity halt band: motion that reduces the measure is blocked
    WATCHDOG_STOP = 3  #: operator heartbeat stale: zero rate
    HALTED = 4  #: halt latch set: holding the measured angles at zero rate


_FALLBACK_PATHS = (Path.FALLBACK_REFERENCE, Path.ZERO)


@dataclass(frozen=True)
class SafeStep:
    """Outcome of one supervised step.

    Attributes:
        q_cmd: ``(nv,)`` commanded joint angles after the step [rad].
        qdot: ``(nv,)`` commanded joint rates [rad/s].
        solution: the resolver's report (after the safety layer).
        state: the step's :class:`SafetyState`.
        singularity: the singularity status (None when the monitor is off or the step stopped).
        speed_scale: factor the speed cap applied (1 when none).
        tool_speed: largest tool-point speed of ``qdot`` [m/s] (NaN when the cap is off).
        ramp: resume-ramp factor applied to the commanded twist, in [0, 1].
        degraded: the resolver fell back (its QP answer was rejected).
        time: the step's time on the monotonic clock [s].
    """

    q_cmd: np.ndarray
    qdot: np.ndarray
    solution: RateSolution
    state: SafetyState
    singularity: SingularityStatus | None
    speed_scale: float
    tool_speed: float
    ramp: float
    degraded: bool
    time: float


class SafetyResolver:
    """A resolver wrapped with the singularity filter, the non-finite guard and the speed cap.

    Args:
        inner: the resolver that solves the (filtered) task.
        singularity: the singularity monitor, or None for none.
        speed_cap: the Cartesian speed cap, or None for none.
        zero_command_holds: a zero commanded twist gives exactly zero rate (clipped into the
            position/velocity box, so a joint outside its limits still recovers).
    """

    def __init__(self, inner: Resolver, singularity: SingularityMonitor | None = None,
                 speed_cap: SpeedCap | None = None, *, zero_command_holds: bool = True) -> None:
        if not callable(getattr(inner, "resolve", None)):
            raise InvalidParameterError(f"inner resolver {inner!r} has no method resolve")
        self.inner = inner
        self.singularity = singularity
        self.speed_cap = speed_cap
        self.zero_command_holds = bool(zero_command_holds)
        #: Set by the supervisor: the next resolve returns exactly zero rate.
        self.stop = False
        self.last_singularity: SingularityStatus | None = None
        self.last_speed_scale = 1.0
        self.last_tool_speed = float("nan")
        self._bounds: dict[int, JointBounds] = {}
        self._target = np.zeros(6)

    def position_bounds(self, arm: Arm) -> JointBounds:
        """Position and velocity limits of ``arm`` (no acceleration bounds), built once per arm."""
        b = self._bounds.get(id(arm))
        if b is None:
            b = self._bounds[id(arm)] = JointBounds.from_arm(arm)
        return b

    def resolve(self, arm: Arm, task: TwistTask, q: np.ndarray, dt: float,
                qdot_prev: np.ndarray | None = None) -> RateSolution:
        """Resolve ``task`` through the safety layer (see the module docstring)."""
        t0 = time.perf_counter()
        lb, ub, report = self.position_bounds(arm).box(q, dt)
        self.last_singularity = None
        self.last_speed_scale = 1.0
        self.last_tool_speed = float("nan")
        if self.stop:
            return self._fixed(np.zeros(arm.nv), task, report, t0, "stopped by the safety supervisor")
        if self.zero_command_holds and not np.any(task.target):
            return self._fixed(np.clip(np.zeros(arm.nv), lb, ub), task, report, t0, "")
        solved_task = task
        if self.singularity is not None:
            target, status = self.singularity.filter(arm, task.jacobian, task.target, out=self._target)
            self.last_singularity = status
            if status.reducing:
                solved_task = TwistTask(task.jacobian, target.copy(), task.coords)
        sol = self.inner.resolve(arm, solved_task, q, dt, qdot_prev)
        qdot = np.array(sol.qdot, dtype=float)
        failure = sol.failure
        path = sol.path
        if qdot.shape != (arm.nv,) or not np.all(np.isfinite(qdot)):
            qdot = np.clip(np.zeros(arm.nv), lb, ub)
            path, failure = Path.ZERO, (failure + "; " if failure else "") + "non-finite rates replaced by zero"
        status = self.last_singularity
        if status is not None and status.level is SingularityLevel.HALT and np.any(qdot):
            rate = self.singularity.rate_of_health(arm, arm.q, qdot)  # type: ignore[union-attr]
            if rate < -self.singularity.halt_tol:  # type: ignore[union-attr]
                qdot = np.clip(np.zeros(arm.nv), lb, ub)
        if self.speed_cap is not None:
            s, speeds = self.speed_cap.scale(arm, qdot, q, dt)
            if s < 1.0:
                qdot *= s
            self.last_speed_scale = s
            self.last_tool_speed = float(np.max(speeds)) * s  # instantaneous, after the cap
        np.clip(qdot, lb, ub, out=qdot)
        scaling = sol.scaling * self.last_speed_scale
        return dataclasses.replace(
            sol, qdot=qdot, path=path, failure=failure, scaling=scaling,
            task_error=float(np.linalg.norm(task.jacobian @ qdot - task.target)),
            solve_time=time.perf_counter() - t0)

    def _fixed(self, qdot: np.ndarray, task: TwistTask, report: Any, t0: float, failure: str) -> RateSolution:
        sv = np.linalg.svd(task.jacobian, compute_uv=False)
        smin = float(sv[-1]) if task.jacobian.shape[0] <= task.jacobian.shape[1] else 0.0
        zero = np.zeros(qdot.shape, dtype=bool)
        return RateSolution(qdot=qdot, path=Path.ZERO, sigma_min=smin, singular=False, scaling=0.0,
                            task_error=float(np.linalg.norm(task.jacobian @ qdot - task.target)),
                            active_lower=zero, active_upper=zero.copy(), solve_time=time.perf_counter() - t0,
                            failure=failure, bounds=report)


_DEFAULT: Any = "default"


class SafeController:
    """Safety supervisor of one arm's :class:`~qprate.RateController` (see the module docstring).

    Args:
        controller: the controller; its resolver is wrapped in a :class:`SafetyResolver`.
        singularity: a :class:`SingularityMonitor`, ``"default"`` (default thresholds) or None.
        speed_cap: a :class:`SpeedCap`, ``"default"`` (250 mm/s on tool tip and flange) or None.
        heartbeat_timeout: operator heartbeat age limit [s], > 0, or None for no heartbeat.
        resume_time: duration of the resume ramp [s], >= 0 (0: resume at once).
        zero_command_holds: see :class:`SafetyResolver`.
        soft_start: a command that becomes non-zero after a step with a zero command (a
            stale source, a released stick) also starts the resume ramp.
        clock: monotonic clock [s] used when a time argument is omitted.

    Raises:
        InvalidParameterError / NonFiniteInputError: a malformed parameter (named).
    """

    def __init__(self, controller: RateController, *, singularity: SingularityMonitor | None = _DEFAULT,
                 speed_cap: SpeedCap | None = _DEFAULT, heartbeat_timeout: float | None = None,
                 resume_time: float = 0.2, zero_command_holds: bool = True, soft_start: bool = True,
                 clock: Clock = time.monotonic) -> None:
        if not isinstance(controller, RateController):
            raise InvalidParameterError(f"controller must be a qprate.RateController; got {type(controller).__name__}")
        singularity, speed_cap, timeout, resume = _safety_settings(singularity, speed_cap, heartbeat_timeout,
                                                                   resume_time, clock)
        if speed_cap is not None:
            speed_cap.points_for(controller.arm)  # an unknown explicit frame fails here, not mid-run
        inner = controller.resolver
        if isinstance(inner, SafetyResolver):
            inner = inner.inner
        self.resolver = SafetyResolver(inner, singularity, speed_cap, zero_command_holds=zero_command_holds)
        controller.resolver = self.resolver
        self.controller = controller
        self.arm = controller.arm
        self.dt = controller.dt
        self.heartbeat_timeout = timeout
        self.resume_time = resume
        self.clock = clock
        self._t_heartbeat = -math.inf
        self._t_last = -math.inf
        self._ramp = 1.0
        self._halted = False
        self._hold_set = False
        self._was_holding = False
        self.soft_start = bool(soft_start)

    # ------------------------------------------------------------------ commands
    def heartbeat(self, t: float | None = None) -> None:
        """Operator heartbeat at time ``t`` on the monotonic clock [s] (default ``clock()``)."""
        t = check_time(self.clock() if t is None else t)
        self._t_heartbeat = max(self._t_heartbeat, t)

    def halt(self, q_measured: np.ndarray | None = None) -> None:
        """Set the halt latch; with ``q_measured`` [rad], hold those angles at once (else at the next step)."""
        q = None if q_measured is None else self.arm.check_configuration(q_measured, "q_measured")
        self._halted = True
        self._hold_set = False
        if q is not None:
            self._hold(q)

    def reset_halt(self) -> None:
        """Release the halt latch; motion resumes through the resume ramp."""
        self._halted = False
        self._hold_set = False
        self._ramp = 0.0 if self.resume_time > 0 else 1.0

    @property
    def halted(self) -> bool:
        """Whether the halt latch is set."""
        return self._halted

    @property
    def q_cmd(self) -> np.ndarray:
        """Commanded joint angles [rad] (a copy)."""
        return self.controller.q_cmd

    @property
    def qdot(self) -> np.ndarray:
        """Last commanded joint rates [rad/s] (a copy)."""
        return self.controller.qdot

    def reset(self, q0: np.ndarray) -> None:
        """Restart the controller from ``q0`` (inside the limits) at rest; the halt latch is kept."""
        self.controller.reset(q0)
        self._ramp = 1.0
        self._hold_set = False

    def snapshot(self) -> tuple[Any, ...]:
        """Copies of every piece of state a step may change (for comparisons in tests)."""
        return (self.controller.q_cmd, self.controller.qdot, self._ramp, self._halted, self._hold_set,
                self._was_holding, self._t_heartbeat, self._t_last)

    def _hold(self, q: np.ndarray) -> None:
        self.controller.reset(np.clip(q, self.arm.q_min, self.arm.q_max))
        self._hold_set = True

    # ------------------------------------------------------------------ stepping
    def heartbeat_stale(self, t: float) -> bool:
        """Whether the heartbeat is older than the timeout at ``t`` [s] (False without a heartbeat timeout)."""
        return self.heartbeat_timeout is not None and t - self._t_heartbeat > self.heartbeat_timeout

    def step(self, xdot_mrf: np.ndarray, coords: Coords = "crf", q_measured: np.ndarray | None = None,
             t: float | None = None) -> SafeStep:
        """One supervised control step.

        Args:
            xdot_mrf: ``(6,)`` commanded MRF twist relative to Base in ``coords`` [m/s, rad/s].
            coords: axes of ``xdot_mrf``.
            q_measured: ``(nv,)`` encoder readings [rad], or None for the commanded angles.
            t: the step's time on the monotonic clock [s] (default ``clock()``); must not
                decrease from step to step.

        Raises:
            InputShapeError / NonFiniteInputError / FrameError / InvalidParameterError: before
                any state changes.
        """
        x = as_vector(xdot_mrf, 6, "xdot_mrf")
        if coords not in _COORDS:
            raise FrameError(f"coordinates {coords!r} unknown; allowed: {', '.join(_COORDS)}")
        q_meas = None if q_measured is None else self.arm.check_configuration(q_measured, "q_measured")
        t = check_time(self.clock() if t is None else t)
        if t < self._t_last:
            raise InvalidParameterError(f"t = {t} s is earlier than the previous step's {self._t_last} s; "
                                        "the clock must be monotonic")
        self._t_last = t
        if self._halted:
            if not self._hold_set:
                self._hold(self.controller.q_cmd if q_meas is None else q_meas)
            q_cmd = self.controller.q_cmd
            sol = self._zero_solution(q_cmd, "halted")
            return SafeStep(q_cmd, sol.qdot, sol, SafetyState.HALTED, None, 1.0, 0.0, 0.0, False, t)
        stop = self.heartbeat_stale(t)
        moving = bool(np.any(x))
        if stop or (self._was_holding and moving and self.soft_start):
            self._ramp = 0.0
        if not stop and self._ramp < 1.0:
            self._ramp = min(1.0, self._ramp + self.dt / self.resume_time) if self.resume_time > 0 else 1.0
        self._was_holding = stop or not moving
        self.resolver.stop = stop
        try:
            res = self.controller.step(self._ramp * x if self._ramp < 1.0 else x, coords, q_meas)
        finally:
            self.resolver.stop = False
        sol = res.solution
        sing = self.resolver.last_singularity
        if stop:
            state = SafetyState.WATCHDOG_STOP
        elif sing is not None and sing.level is SingularityLevel.HALT:
            state = SafetyState.SINGULAR_HALT
        elif sing is not None and sing.level is SingularityLevel.DECELERATE:
            state = SafetyState.DECELERATE
        else:
            state = SafetyState.NORMAL
        degraded = (not stop) and sol.path in _FALLBACK_PATHS and bool(sol.failure)
        return SafeStep(res.q_cmd, res.qdot, sol, state, sing, self.resolver.last_speed_scale,
                        self.resolver.last_tool_speed, self._ramp, degraded, t)

    def _zero_solution(self, q: np.ndarray, failure: str) -> RateSolution:
        self.arm.update(q)
        jac = self.arm.jacobian("world")
        sv = np.linalg.svd(jac, compute_uv=False)
        n = self.arm.nv
        return RateSolution(qdot=np.zeros(n), path=Path.ZERO, sigma_min=float(sv[-1]) if n >= 6 else 0.0,
                            singular=False, scaling=0.0, active_lower=np.zeros(n, dtype=bool),
                            active_upper=np.zeros(n, dtype=bool), failure=failure)


@dataclass(frozen=True)
class SafeCellStep:
    """Outcome of one supervised cell step.

    Attributes:
        result: the cell controller's :class:`~qprate.multiarm.CellStepResult` after the safety
            layer (rates scaled, angles integrated from them), or None when the cell holds
            (halt latch, heartbeat stop).
        state: the most severe :class:`SafetyState` over the arms.
        states: per arm, its :class:`SafetyState` (``HALTED`` and ``WATCHDOG_STOP`` hold every arm).
        singularity: per arm, its :class:`SingularityStatus` (None when the monitor is off or
            the cell holds).
        speed_scales: per arm, the factor its joint rates were multiplied by (speed cap and
            singularity halt); in joint mode one common factor for every arm.
        needed_scales: per arm, the factor its own tool points needed (1 when within the cap).
        limiting_arm: joint mode: index of the arm whose tool points set the common factor
            (None when no arm needed scaling); separate mode: None.
        tool_speed: per arm, the largest instantaneous tool-point speed of its rates after
            the cap [m/s] (NaN when the cap is off or the cell holds).
        twist_mismatch_before: joint mode: the controller's closed-chain residual
            ``max_i |J_MRF,i qdot_i - J_MRF,1 qdot_1|_inf`` of the rates before the safety
            layer scaled them [m/s, rad/s] (``result.twist_mismatch`` is after); NaN in
            separate mode or when holding.
        ramp: resume-ramp factor applied to the commanded twist(s), in [0, 1].
        time: the step's time on the monotonic clock [s].
        command_scale: joint mode, distributed cells: the factor the shared MRF twist was
            multiplied by before it was resolved a second time (1 when it was not; see
            :class:`SafeCellController`, step 5); the rates were then scaled by ``speed_scales``.
    """

    result: Any
    state: SafetyState
    states: tuple[SafetyState, ...]
    singularity: tuple[SingularityStatus | None, ...]
    speed_scales: tuple[float, ...]
    needed_scales: tuple[float, ...]
    limiting_arm: int | None
    tool_speed: tuple[float, ...]
    twist_mismatch_before: float
    ramp: float
    time: float
    command_scale: float = 1.0


#: Closed-chain residual [m/s, rad/s] below which the arms' MRF twists count as equal.
_CONSISTENT = 1e-9


class _ReplayResolver:
    """An arm resolver of a distributed cell that returns the rates the cell supervisor prepared.

    :class:`SafeCellController` resolves every arm first (with ``inner``), applies the speed
    cap and the singularity halt to all of them (one factor in joint mode), then lets the
    cell controller integrate: each arm's :meth:`resolve` returns the prepared solution when
    it is asked for the angles it was prepared at. Without a prepared solution (the cell
    controller stepped directly) it resolves through ``fallback``, a per-arm
    :class:`SafetyResolver`.
    """

    def __init__(self, inner: Resolver, fallback: SafetyResolver) -> None:
        self.inner = inner
        self.fallback = fallback
        self._prepared: tuple[np.ndarray, RateSolution] | None = None

    def prepare(self, q: np.ndarray, solution: RateSolution) -> None:
        """Return ``solution`` from the next :meth:`resolve` at angles ``q`` [rad]."""
        self._prepared = (q.copy(), solution)

    def clear(self) -> None:
        """Forget a prepared solution."""
        self._prepared = None

    def resolve(self, arm: Arm, task: TwistTask, q: np.ndarray, dt: float,
                qdot_prev: np.ndarray | None = None) -> RateSolution:
        """The prepared solution at its angles, else the fallback's (see the class docstring)."""
        prepared, self._prepared = self._prepared, None
        if prepared is not None and np.array_equal(prepared[0], q):
            return prepared[1]
        return self.fallback.resolve(arm, task, q, dt, qdot_prev)


class SafeCellController:
    """The safety layer around a multi-arm cell controller.

    Wraps a :class:`~qprate.multiarm.DistributedCellController` or
    :class:`~qprate.multiarm.StackedCellController`. Per step, in this order:

    1. **Validation** of every argument before any state changes (named errors).
    2. **Halt latch** and **heartbeat watchdog**: every arm's commanded angles are held (a halt
       first sets them to the measured ones, clipped into the limits) at zero rate.
    3. **Resume ramp**, shared by all arms (the closed chain is kept).
    4. **Singularity filter** (:class:`SingularityMonitor`) on each arm's task, applied to the
       commanded twist *before* the cell controller resolves it. Separate mode: each arm's
       twist is filtered for that arm. Joint mode: the one shared MRF twist is filtered for
       every arm in turn (arm ``i``'s correction ``-(1 - k) c u`` of its wrist twist, mapped
       back through Eq. 1 to the MRF twist, is applied to the shared command), so every arm
       still receives the same MRF twist.
    5. The cell controller resolves the twist(s); then, per arm, non-finite rates become zero,
       a zero commanded twist gives exactly zero rate, a rate that still lowers the health of
       an arm in the singularity HALT band to first order is blocked (factor 0), and the
       **Cartesian speed cap** (:class:`SpeedCap`, default 250 mm/s on every arm's tool tip and
       flange) gives the factor ``s_i`` that arm's tool points need (instantaneous and chord
       speed). Separate mode: arm ``i``'s rates are multiplied by ``s_i``. Joint mode: every
       arm's rates are multiplied by one common factor ``s = min_i s_i`` (reduced further
       until every arm's chord speed is within the cap), which keeps the arms' MRF twists
       ``J_MRF,i qdot_i`` in the ratio they had: equal rates stay equal and the grasp is
       kept; :attr:`SafeCellStep.limiting_arm` names the arm that set ``s``. A distributed
       cell whose arms could not all follow the full command (a bound active on one arm, so
       their MRF twists differ by more than 1e-9) resolves the shared command scaled by ``s``
       once more and, capped as above, keeps that answer when its arms' MRF twists differ
       less than those of the scaled first answer (:attr:`SafeCellStep.command_scale`).
    6. The commanded angles are integrated from the scaled rates.

    Distributed cells are stepped through their public API: the arms' resolvers are wrapped
    (:class:`_ReplayResolver`) and every arm is resolved before any is integrated. Stacked
    cells solve all arms in one QP inside their ``step``; their scaled rates are then
    written back as the step's rates and the angles re-integrated from the step's start
    (``StackedCellController`` has no public hook for that; see :meth:`_commit_stacked`).

    Args:
        controller: the cell controller.
        singularity: a :class:`SingularityMonitor`, ``"default"`` or None (as :class:`SafeController`).
        speed_cap: a :class:`SpeedCap`, ``"default"`` or None. Its default points are found on
            each arm under the arm's prefix (``left_tool_tip`` for the default ``tool_tip``).
        heartbeat_timeout: as :class:`SafeController`.
        resume_time: as :class:`SafeController`.
        zero_command_holds: a zero commanded twist gives exactly zero rate on that arm (joint
            mode: on every arm).
        clock: as :class:`SafeController`.

    Raises:
        InvalidParameterError / FrameError: a malformed parameter (named), a controller that is
            neither cell controller while a singularity monitor or speed cap is asked for, or an
            explicit tool-point frame an arm does not have.
    """

    def __init__(self, controller: Any, *, singularity: SingularityMonitor | None = _DEFAULT,
                 speed_cap: SpeedCap | None = _DEFAULT, heartbeat_timeout: float | None = None,
                 resume_time: float = 0.2, zero_command_holds: bool = True,
                 clock: Clock = time.monotonic) -> None:
        from ..multiarm import DistributedCellController, StackedCellController

        if not callable(getattr(controller, "step", None)) or not hasattr(controller, "cell"):
            raise InvalidParameterError(f"controller must be a cell controller; got {type(controller).__name__}")
        singularity, speed_cap, timeout, resume = _safety_settings(singularity, speed_cap, heartbeat_timeout,
                                                                   resume_time, clock)
        self._kind = ("distributed" if isinstance(controller, DistributedCellController)
                      else "stacked" if isinstance(controller, StackedCellController) else "other")
        if self._kind == "other" and (singularity is not None or speed_cap is not None):
            raise InvalidParameterError(
                f"controller {type(controller).__name__}: the singularity filter and the speed cap support "
                "DistributedCellController and StackedCellController; pass singularity=None and speed_cap=None")
        cell = controller.cell
        if speed_cap is not None:
            for arm in cell.arms:
                speed_cap.points_for(arm)  # an unknown explicit frame fails here, not mid-run
        self.controller = controller
        self.cell = cell
        self.dt = positive_scalar(controller.dt, "controller.dt")
        self.singularity = singularity
        self.speed_cap = speed_cap
        self.zero_command_holds = bool(zero_command_holds)
        self.heartbeat_timeout = timeout
        self.resume_time = resume
        self.clock = clock
        self._bounds = [JointBounds.from_arm(a) for a in cell.arms]
        self._replay: list[_ReplayResolver] = []
        if self._kind == "distributed":
            for c in controller.controllers:
                inner = c.resolver
                while isinstance(inner, (_ReplayResolver, SafetyResolver)):
                    inner = inner.inner
                rep = _ReplayResolver(inner, SafetyResolver(inner, singularity, speed_cap,
                                                            zero_command_holds=zero_command_holds))
                c.resolver = rep
                self._replay.append(rep)
        self._t_heartbeat = -math.inf
        self._t_last = -math.inf
        self._ramp = 1.0
        self._halted = False
        self._hold_set = False
        self._stopped = False

    # ------------------------------------------------------------------ commands
    def heartbeat(self, t: float | None = None) -> None:
        """Operator heartbeat at ``t`` [s] on the monotonic clock (default ``clock()``)."""
        t = check_time(self.clock() if t is None else t)
        self._t_heartbeat = max(self._t_heartbeat, t)

    def halt(self) -> None:
        """Set the halt latch (the next step holds the measured angles)."""
        self._halted, self._hold_set = True, False

    def reset_halt(self) -> None:
        """Release the halt latch (resume through the ramp)."""
        self._halted, self._hold_set = False, False
        self._ramp = 0.0 if self.resume_time > 0 else 1.0

    @property
    def halted(self) -> bool:
        """Whether the halt latch is set."""
        return self._halted

    def snapshot(self) -> tuple[Any, ...]:
        """Copies of the state a step may change."""
        return (self.controller.q_cmd, self._rates(), self._ramp, self._halted, self._hold_set, self._stopped,
                self._t_heartbeat, self._t_last)

    def _rates(self) -> list[np.ndarray]:
        if self._kind == "distributed":
            return [c.qdot for c in self.controller.controllers]
        return [np.array(q) for q in getattr(self.controller, "_qdot", [])]

    def _hold(self, qs: Sequence[np.ndarray]) -> None:
        self.controller.reset([np.clip(q, a.q_min, a.q_max) for a, q in zip(self.cell.arms, qs, strict=True)])

    # ------------------------------------------------------------------ stepping
    def _holding(self, state: SafetyState, t: float) -> SafeCellStep:
        n = self.cell.n
        return SafeCellStep(None, state, (state,) * n, (None,) * n, (0.0,) * n, (1.0,) * n, None,
                            (float("nan"),) * n, float("nan"), 0.0, t)

    def step(self, xdot_mrf: np.ndarray, coords: Coords = "crf", q_measured: Sequence[np.ndarray] | None = None,
             t: float | None = None) -> SafeCellStep:
        """One supervised cell step (see the class docstring).

        Args:
            xdot_mrf: joint mode: ``(6,)`` twist of the shared MRF relative to the CRF in
                ``coords`` [m/s, rad/s]; separate mode: ``(n, 6)``, one per arm.
            coords: axes of the twist(s).
            q_measured: per arm, ``(nv_i,)`` encoder readings [rad], or None for the commanded angles.
            t: the step's time on the monotonic clock [s] (default ``clock()``); must not decrease.

        Raises:
            InputShapeError / NonFiniteInputError / FrameError / CellSizeError / InvalidParameterError:
                before any state changes.
        """
        from ..multiarm.distributed import check_coords, check_twists

        x = check_twists(self.cell, xdot_mrf)
        coords = check_coords(coords)  # type: ignore[assignment]
        qm = None if q_measured is None else self._check_measured(q_measured)
        t = check_time(self.clock() if t is None else t)
        if t < self._t_last:
            raise InvalidParameterError(f"t = {t} s is earlier than the previous step's {self._t_last} s; "
                                        "the clock must be monotonic")
        self._t_last = t
        if self._halted:
            if not self._hold_set:
                self._hold(self.controller.q_cmd if qm is None else qm)
                self._hold_set = True
            return self._holding(SafetyState.HALTED, t)
        if self.heartbeat_timeout is not None and t - self._t_heartbeat > self.heartbeat_timeout:
            if not self._stopped:
                self._hold(self.controller.q_cmd)
                self._stopped = True
            self._ramp = 0.0
            return self._holding(SafetyState.WATCHDOG_STOP, t)
        self._stopped = False
        if self._ramp < 1.0:
            self._ramp = min(1.0, self._ramp + self.dt / self.resume_time) if self.resume_time > 0 else 1.0
        joint = self.cell.mode == "joint"
        x = np.array(x, dtype=float) * self._ramp  # (n, 6); joint mode: equal rows
        if self._kind == "other":
            res = self.controller.step(x[0] if joint else x, coords, qm)
            n = self.cell.n
            return SafeCellStep(res, SafetyState.NORMAL, (SafetyState.NORMAL,) * n, (None,) * n, (1.0,) * n,
                                (1.0,) * n, None, (float("nan"),) * n, float(getattr(res, "twist_mismatch", "nan")),
                                self._ramp, t)
        q_prev = self.controller.q_cmd
        q_eval = q_prev if qm is None else qm
        statuses: list[SingularityStatus | None] = [None] * self.cell.n
        if self.singularity is not None:
            x = self._filter(x, coords, q_eval, statuses, joint)
        if self._kind == "distributed":
            return self._step_distributed(x, coords, qm, q_prev, q_eval, statuses, joint, t)
        return self._step_stacked(x, coords, qm, q_prev, q_eval, statuses, joint, t)

    def _check_measured(self, q_measured: Any) -> list[np.ndarray]:
        from ..errors import CellSizeError

        if isinstance(q_measured, (str, bytes)) or not hasattr(q_measured, "__len__") \
                or not hasattr(q_measured, "__iter__"):
            raise CellSizeError(f"q_measured must hold one configuration per arm ({self.cell.n}); "
                                f"got {type(q_measured).__name__}")
        return self.cell.check_configurations(q_measured, "q_measured")

    # ------------------------------------------------------------------ the filters
    def _filter(self, x: np.ndarray, coords: str, q_eval: Sequence[np.ndarray],
                statuses: list[SingularityStatus | None], joint: bool) -> np.ndarray:
        """Singularity filter of every arm's task, as a correction of the commanded MRF twist(s)."""
        import pinocchio as pin

        monitor = self.singularity
        assert monitor is not None
        for i, arm in enumerate(self.cell.arms):
            arm.update(q_eval[i])
            row = x[0] if joint else x[i]
            task = arm.task(row, coords)  # type: ignore[arg-type]
            filtered, status = monitor.filter(arm, task.jacobian, task.target)
            statuses[i] = status
            if not status.reducing:
                continue
            # Eq. 1 in coords axes: target = (v + r x w, w), r from the wrist origin to the MRF origin.
            r = arm.rotation_to(coords) @ (arm.world_T_wrist.rotation @ arm.wrist_T_mrf.translation)  # type: ignore[arg-type]
            delta = pin.SE3(np.eye(3), r).actInv(pin.Motion(filtered - task.target)).vector
            if joint:
                x += delta  # every row: the shared twist stays shared
            else:
                x[i] += delta
        return x

    def _limits(self, qdots: Sequence[np.ndarray], x: np.ndarray, q_prev: Sequence[np.ndarray],
                statuses: Sequence[SingularityStatus | None], joint: bool
                ) -> tuple[list[np.ndarray], list[float], list[float], int | None, list[float], list[bool]]:
        """Zero/non-finite guard, singularity halt and speed cap of every arm's rates (arms updated).

        Returns:
            The scaled rates, the applied factors, the needed factors, the limiting arm, the
            tool speeds after the cap [m/s] and, per arm, whether its rates were replaced
            (non-finite or zero command).
        """
        cap, monitor, dt = self.speed_cap, self.singularity, self.dt
        n = self.cell.n
        rates, needed, top, blocked, replaced = [], [1.0] * n, [float("nan")] * n, [False] * n, [False] * n
        boxes = []
        for i, arm in enumerate(self.cell.arms):
            lb, ub, _ = self._bounds[i].box(q_prev[i], dt)
            boxes.append((lb, ub))
            qd = np.array(qdots[i], dtype=float)
            if qd.shape != (arm.nv,) or not np.all(np.isfinite(qd)) or (self.zero_command_holds and not np.any(x[i])):
                qd = np.clip(np.zeros(arm.nv), lb, ub)
                replaced[i] = True
            st = statuses[i]
            if (monitor is not None and st is not None and st.level is SingularityLevel.HALT and np.any(qd)
                    and monitor.rate_of_health(arm, arm.q, qd) < -monitor.halt_tol):
                blocked[i] = True
            if cap is not None and np.any(qd):
                s_i, speeds = cap.scale(arm, qd, q_prev[i], dt)
                needed[i] = s_i
                top[i] = float(np.max(speeds))
            elif cap is not None:
                top[i] = 0.0
            rates.append(qd)
        limiting: int | None = None
        if joint:
            s = 0.0 if any(blocked) else min(needed)
            if s < 1.0 and not any(blocked):
                limiting = int(np.argmin(needed))
                if cap is not None:
                    s = self._common_chord(rates, q_prev, s)
            applied = [s] * n
        else:
            applied = [0.0 if b else s_i for b, s_i in zip(blocked, needed, strict=True)]
        out = []
        for i, (qd, (lb, ub)) in enumerate(zip(rates, boxes, strict=True)):
            scaled = qd * applied[i] if applied[i] < 1.0 else qd
            np.clip(scaled, lb, ub, out=scaled)
            out.append(scaled)
            if cap is not None:
                top[i] = top[i] * applied[i] if np.isfinite(top[i]) else top[i]
        return out, applied, needed, limiting, top, replaced

    def _common_chord(self, rates: Sequence[np.ndarray], q_prev: Sequence[np.ndarray], s: float) -> float:
        """Reduce the common factor until every arm's chord speed at ``s`` is within the cap."""
        cap = self.speed_cap
        assert cap is not None
        for _ in range(3):
            worst = max(cap.chord_speed(arm, q_prev[i], s * rates[i], self.dt) for i, arm in enumerate(self.cell.arms))
            if worst <= cap.v_max:
                break
            s *= cap.v_max / worst * (1.0 - 1e-12)
        return s

    def _states(self, statuses: Sequence[SingularityStatus | None]) -> tuple[tuple[SafetyState, ...], SafetyState]:
        per = []
        for st in statuses:
            if st is not None and st.level is SingularityLevel.HALT:
                per.append(SafetyState.SINGULAR_HALT)
            elif st is not None and st.level is SingularityLevel.DECELERATE:
                per.append(SafetyState.DECELERATE)
            else:
                per.append(SafetyState.NORMAL)
        return tuple(per), max(per)

    def _report(self, res: Any, statuses: Sequence[SingularityStatus | None], applied: Sequence[float],
                needed: Sequence[float], limiting: int | None, top: Sequence[float], before: float,
                t: float, command_scale: float = 1.0) -> SafeCellStep:
        states, worst = self._states(statuses)
        return SafeCellStep(res, worst, states, tuple(statuses), tuple(applied), tuple(needed), limiting,
                            tuple(top), before, self._ramp, t, command_scale)

    @staticmethod
    def _adjusted(sol: RateSolution, task: TwistTask, qd: np.ndarray, factor: float, replaced: bool,
                  t0: float) -> RateSolution:
        scaling = 0.0 if replaced and not np.any(qd) else sol.scaling * factor
        err = float(np.linalg.norm(task.jacobian @ qd - task.target))
        return dataclasses.replace(sol, qdot=qd, scaling=scaling, task_error=err,
                                   solve_time=sol.solve_time + (time.perf_counter() - t0))

    def _resolve_all(self, x: np.ndarray, coords: str, q_prev: Sequence[np.ndarray],
                     q_eval: Sequence[np.ndarray]) -> tuple[list[RateSolution], list[TwistTask]]:
        """Every arm's own resolver on its twist ``x[i]`` (distributed cells), nothing integrated."""
        sols, tasks = [], []
        for i, (c, rep) in enumerate(zip(self.controller.controllers, self._replay, strict=True)):
            arm = c.arm
            arm.update(q_eval[i])
            task = arm.task(x[i], coords)  # type: ignore[arg-type]
            sols.append(rep.inner.resolve(arm, task, q_prev[i], self.dt, c.qdot))
            tasks.append(task)
        return sols, tasks

    def _mismatch(self, qdots: Sequence[np.ndarray]) -> float:
        from ..multiarm.distributed import twist_mismatch

        if not all(q.shape == (a.nv,) and np.all(np.isfinite(q)) for q, a in zip(qdots, self.cell.arms, strict=True)):
            return float("inf")
        return twist_mismatch(self.cell, qdots, [np.empty((6, a.nv)) for a in self.cell.arms])

    def _step_distributed(self, x: np.ndarray, coords: str, qm: list[np.ndarray] | None,
                          q_prev: list[np.ndarray], q_eval: Sequence[np.ndarray],
                          statuses: list[SingularityStatus | None], joint: bool, t: float) -> SafeCellStep:
        t0 = time.perf_counter()
        sols, tasks = self._resolve_all(x, coords, q_prev, q_eval)
        qdots = [np.asarray(s.qdot, dtype=float) for s in sols]
        before = self._mismatch(qdots) if joint else float("nan")
        rates, applied, needed, limiting, top, replaced = self._limits(qdots, x, q_prev, statuses, joint)
        command_scale = 1.0
        if joint and 0.0 < applied[0] < 1.0 and before > _CONSISTENT:
            # An arm's resolver could not follow the full command (a bound was active), so the
            # arms' MRF twists differ; scaling those rates by s keeps s times the difference.
            # Scale the shared command by s instead and resolve again (the slower command
            # usually fits); keep that answer only if, capped in turn, it leaves a smaller
            # difference than the scaled rates would.
            x2 = x * applied[0]
            sols2, tasks2 = self._resolve_all(x2, coords, q_prev, q_eval)
            qdots2 = [np.asarray(s.qdot, dtype=float) for s in sols2]
            second = self._limits(qdots2, x2, q_prev, statuses, joint)
            if self._mismatch(second[0]) < self._mismatch(rates):
                command_scale = applied[0]
                x, sols, tasks = x2, sols2, tasks2
                rates, applied, _needed2, _lim2, top, replaced = second
        for i, rep in enumerate(self._replay):
            rep.prepare(q_prev[i], self._adjusted(sols[i], tasks[i], rates[i], applied[i], replaced[i], t0))
        try:
            res = self.controller.step(x[0] if joint else x, coords, qm)
        finally:
            for rep in self._replay:
                rep.clear()
        return self._report(res, statuses, applied, needed, limiting, top, before, t, command_scale)

    def _step_stacked(self, x: np.ndarray, coords: str, qm: list[np.ndarray] | None,
                      q_prev: list[np.ndarray], q_eval: Sequence[np.ndarray],
                      statuses: list[SingularityStatus | None], joint: bool, t: float) -> SafeCellStep:
        res = self.controller.step(x[0] if joint else x, coords, qm)
        t0 = time.perf_counter()
        before = float(res.twist_mismatch)
        rates, applied, needed, limiting, top, replaced = self._limits(res.qdot, x, q_prev, statuses, joint)
        if any(not np.array_equal(r, q) for r, q in zip(rates, res.qdot, strict=True)):
            tasks = [arm.task(x[i], coords) for i, arm in enumerate(self.cell.arms)]  # type: ignore[arg-type]
            res = self._commit_stacked(res, rates, applied, replaced, q_prev, tasks, t0)
        return self._report(res, statuses, applied, needed, limiting, top, before, t)

    def _commit_stacked(self, res: Any, rates: Sequence[np.ndarray], applied: Sequence[float],
                        replaced: Sequence[bool], q_prev: Sequence[np.ndarray], tasks: Sequence[TwistTask],
                        t0: float) -> Any:
        """Make the scaled rates the stacked controller's step: its rates and angles from the step's start.

        ``StackedCellController`` keeps them in ``_qdot`` and ``_q_cmd`` (per arm); it has no
        public hook to filter the rates before it integrates them, so they are replaced here.
        """
        from ..multiarm.distributed import twist_mismatch

        ctrl, cell = self.controller, self.cell
        q_cmd = []
        for i, arm in enumerate(cell.arms):
            q_new = arm.integrate(q_prev[i], rates[i], self.dt)
            ctrl._q_cmd[i] = q_new
            ctrl._qdot[i] = rates[i].copy()
            q_cmd.append(q_new.copy())
        sols = tuple(self._adjusted(s, task, r, f, rep, t0)
                     for s, task, r, f, rep in zip(res.solutions, tasks, rates, applied, replaced, strict=True))
        mismatch = (twist_mismatch(cell, rates, [np.empty((6, a.nv)) for a in cell.arms])
                    if cell.mode == "joint" else float("nan"))
        return dataclasses.replace(res, q_cmd=tuple(q_cmd), qdot=tuple(r.copy() for r in rates), solutions=sols,
                                   twist_mismatch=mismatch)
