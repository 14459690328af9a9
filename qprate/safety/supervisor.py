"""The safety supervisor of one arm: any one-arm controller behind the safety layer's rate filters.

:class:`SafeController` wraps any :class:`~qprate.control.protocols.Controller` (e.g. a
:class:`~qprate.RateController`) and acts only through its public phases ``update``,
``solve``, ``commit`` and ``reset`` (``docs/architecture.md``); the controller's resolver is
left as it is. Per step, :meth:`SafeController.step` does, in this order:

1. **Validation** of every argument (twist, coordinates, encoder readings, time) before any
   state changes; bad input raises a named :class:`~qprate.errors.QprateError` subclass.
2. **Halt latch** (:meth:`SafeController.halt`, :class:`~qprate.safety.watchdog.HaltLatch`):
   the first step after a halt sets the commanded angles to the measured ones (clipped into
   the position limits) with zero rate through the controller's ``reset``; every later step
   holds them with zero rate, until :meth:`SafeController.reset_halt`. Nothing is solved.
3. **Heartbeat watchdog** (``heartbeat_timeout``, :class:`~qprate.safety.watchdog.Watchdog`):
   when the newest :meth:`SafeController.heartbeat` is older than the timeout at the step's
   time ``t``, the step is a stop: the zero twist is solved and the rate is the point of the
   step's box nearest zero, exactly zero whenever the commanded angles are inside the limits
   (a joint outside them still recovers). Should acceleration limits of the resolver keep
   zero out of the box, the commanded angles are held at rest through ``reset`` instead (a
   safety stop overrides smoothness).
4. **Resume ramp**: after a stop, a released halt, or (``soft_start``) a step with a zero
   commanded twist, the commanded twist is multiplied by a factor that rises linearly from
   0 to 1 over ``resume_time`` [s], so motion resumes without a jump.
5. **Singularity filter** (:class:`~qprate.safety.singularity_filter.SingularityFilter`) on
   the command before ``solve``; then, on the solved rates: non-finite rates become the
   zero hold, a zero commanded twist gives exactly zero rate (``zero_command_holds``), rates
   that still lower the health in the HALT band are held, and the **Cartesian speed cap**
   (:class:`~qprate.safety.speed_filter.SpeedCapFilter`) scales them; any extra ``filters``
   act last. ``commit`` integrates the result.

Priorities: a stop (halt, watchdog) gives zero rate even where acceleration limits would ask
for a ramp; the speed cap and the holds act inside the step's joint-rate box (position and
velocity limits, and acceleration limits when the resolver has them), which contains zero
whenever the commanded angles are inside the limits and acceleration limits allow it.

The step's :class:`~qprate.safety.SafetyState` is the most severe condition: ``HALTED`` >
``WATCHDOG_STOP`` > ``SINGULAR_HALT`` > ``DECELERATE`` > ``NORMAL``;
:attr:`~qprate.safety.SafeStep.degraded` says that the resolver used a fallback
(:class:`~qprate.resolvers.Path` ``FALLBACK_REFERENCE`` or ``ZERO``) because its QP answer
was rejected.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from .._checks import as_vector
from ..arm import _COORDS
from ..errors import FrameError
from ..resolvers import Path, RateSolution
from ..sources.base import Clock, check_time
from .checks import DEFAULT, check_controller, step_time
from .layer import SafetyLayer
from .singularity import SingularityMonitor
from .speed import SpeedCap
from .state import FALLBACK_PATHS, SafeStep, SafetyState, singularity_state

_STOPPED = "stopped by the safety supervisor"
_NONFINITE = "non-finite rates replaced by zero"


class SafeController(SafetyLayer):
    """Safety supervisor of one arm's controller (see the module docstring).

    Args:
        controller: any one-arm controller (:class:`~qprate.control.protocols.Controller`).
        singularity: a :class:`SingularityMonitor`, ``"default"`` (default thresholds) or None.
        speed_cap: a :class:`SpeedCap`, ``"default"`` (250 mm/s on tool tip and flange) or None.
        heartbeat_timeout: operator heartbeat age limit [s], > 0, or None for no heartbeat.
        resume_time: duration of the resume ramp [s], >= 0 (0: resume at once).
        zero_command_holds: a zero commanded twist gives exactly zero rate (clipped into the
            box, so a joint outside its limits still recovers).
        soft_start: a command that becomes non-zero after a step with a zero command (a
            stale source, a released stick) also starts the resume ramp.
        clock: monotonic clock [s] used when a time argument is omitted.
        filters: extra rate filters (:class:`~qprate.control.protocols.RateFilter`, e.g. a
            :class:`~qprate.safety.ForceGainCheck`), applied after the built-in ones.

    Raises:
        InvalidParameterError / NonFiniteInputError / FrameError: a malformed parameter
            (named), an object that is no one-arm controller, or a speed-cap point the arm
            does not have.
    """

    def __init__(self, controller: Any, *, singularity: SingularityMonitor | None = DEFAULT,
                 speed_cap: SpeedCap | None = DEFAULT, heartbeat_timeout: float | None = None,
                 resume_time: float = 0.2, zero_command_holds: bool = True, soft_start: bool = True,
                 clock: Clock = time.monotonic, filters: Sequence[Any] = ()) -> None:
        check_controller(controller)
        #: The rate filters, in the order they act (see the module docstring).
        self._configure(controller, (controller.arm,), singularity, speed_cap, heartbeat_timeout, resume_time,
                        zero_command_holds, clock, filters)
        self.arm = controller.arm
        self.soft_start = bool(soft_start)
        self._was_holding = False

    # ------------------------------------------------------------------ commands
    def halt(self, q_measured: np.ndarray | None = None) -> None:
        """Set the halt latch; with ``q_measured`` (``(nq,)`` [rad]), hold those angles at once (else at the next step).

        Raises:
            InputShapeError / NonFiniteInputError: malformed ``q_measured`` (nothing changed).
        """
        q = None if q_measured is None else self.arm.check_configuration(q_measured, "q_measured")
        self.latch.halt()
        if q is not None:
            self.latch.hold(self.controller, q)

    @property
    def q_cmd(self) -> np.ndarray:
        """Commanded joint configuration [rad] (a copy)."""
        return self.controller.q_cmd

    @property
    def qdot(self) -> np.ndarray:
        """Last commanded joint rates [rad/s] (a copy)."""
        return self.controller.qdot

    def reset(self, q0: np.ndarray) -> None:
        """Restart the controller from ``q0`` (inside the limits) at rest; the halt latch is kept.

        Raises:
            JointLimitError / InputShapeError / NonFiniteInputError: from the controller's
                ``reset``, before anything changes.
        """
        self.controller.reset(q0)
        self.ramp.finish()
        self.latch.hold_set = False

    def snapshot(self) -> tuple[Any, ...]:
        """Copies of every piece of state a step may change (for comparisons in tests)."""
        return (self.controller.q_cmd, self.controller.qdot, self.ramp.factor, self.latch.halted,
                self.latch.hold_set, self._was_holding, self.watchdog.last_heartbeat, self._t_last)

    def heartbeat_stale(self, t: float) -> bool:
        """Whether the heartbeat is older than the timeout at ``t`` [s] (False without a heartbeat timeout)."""
        return self.watchdog.stale(check_time(t))

    # ------------------------------------------------------------------ stepping
    def step(self, xdot_mrf: np.ndarray, coords: str = "crf", q_measured: np.ndarray | None = None,
             t: float | None = None) -> SafeStep:
        """One supervised control step.

        Args:
            xdot_mrf: ``(6,)`` commanded MRF twist relative to Base in ``coords`` [m/s, rad/s].
            coords: axes of ``xdot_mrf``.
            q_measured: ``(nq,)`` encoder readings [rad], or None for the commanded angles.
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
        t = step_time(t, self.clock, self._t_last)
        self._t_last = t
        ctl = self.controller
        if self.latch.halted:
            if not self.latch.hold_set:
                self.latch.hold(ctl, ctl.q_cmd if q_meas is None else q_meas)
            return self._held(SafetyState.HALTED, "halted", t, None)
        stop = self.watchdog.check(t)
        moving = bool(np.any(x))
        if stop or (self._was_holding and moving and self.soft_start):
            self.ramp.stop()
        if not stop:
            self.ramp.advance()
        self._was_holding = stop or not moving
        ctl.update(q_meas)
        command = self.ramp.filter_twist(ctl, x, coords)
        asked = np.array(command, dtype=float)  # the ramped command (the task error refers to it)
        command = self.zero_hold.filter_twist(ctl, self.watchdog.filter_twist(ctl, command, coords), coords)
        sf = self.singularity_filter
        if sf is not None:
            if stop:
                sf.clear(1)
            else:
                command = sf.filter_twist(ctl, command, coords)
        for f in self.filters:
            command = f.filter_twist(ctl, command, coords)
        plan = ctl.solve(command, coords)
        self.guard.filter_rates(ctl, plan)
        self.watchdog.filter_rates(ctl, plan)
        self.zero_hold.filter_rates(ctl, plan)
        held = stop or self.zero_hold.held[0]
        if stop and np.any(plan.qdot) and not np.any(self.arm.limit_violation(ctl.q_cmd)):
            ctl.reset(ctl.q_cmd)  # acceleration limits keep zero out of the box: the stop overrides them
            return self._held(SafetyState.WATCHDOG_STOP, _STOPPED, t, None)
        speed_scale, tool_speed = 1.0, float("nan")
        if not held:
            if sf is not None:
                sf.filter_rates(ctl, plan)
            if self.speed_filter is not None:
                self.speed_filter.filter_rates(ctl, plan)
                speed_scale, tool_speed = self.speed_filter.last.applied[0], self.speed_filter.last.top[0]
        for f in self.filters:
            f.filter_rates(ctl, plan)
        res = ctl.commit()
        sol = self._solution(res.solution, res.qdot, asked, coords, stop, held, speed_scale)
        status = None if sf is None or stop else sf.statuses[0]
        state = SafetyState.WATCHDOG_STOP if stop else singularity_state(status)
        degraded = (not stop) and sol.path in FALLBACK_PATHS and bool(sol.failure)
        return SafeStep(res.q_cmd, res.qdot, sol, state, status, speed_scale, tool_speed, self.ramp.factor,
                        degraded, t)

    def _solution(self, sol: RateSolution, qdot: np.ndarray, asked: np.ndarray, coords: str, stop: bool,
                  held: bool, speed_scale: float) -> RateSolution:
        """The controller's report after the safety layer (module doc): path, scaling, failure, task error."""
        task = self.arm.task(asked, coords)  # type: ignore[arg-type]
        err = float(np.linalg.norm(task.jacobian @ qdot - task.target))
        if self.guard.replaced[0]:
            failure = (sol.failure + "; " if sol.failure else "") + _NONFINITE
            return dataclasses.replace(sol, qdot=qdot, path=Path.ZERO, failure=failure, task_error=err,
                                       scaling=sol.scaling * speed_scale)
        if held:
            zero = np.zeros(qdot.shape, dtype=bool)
            return dataclasses.replace(sol, qdot=qdot, path=Path.ZERO, scaling=0.0, task_error=err,
                                       failure=_STOPPED if stop else "", active_lower=zero, active_upper=zero.copy())
        return dataclasses.replace(sol, qdot=qdot, scaling=sol.scaling * speed_scale, task_error=err)

    def _held(self, state: SafetyState, failure: str, t: float, status: Any) -> SafeStep:
        """A step that holds the commanded angles at rest (halt latch, or a stop that overrides acceleration limits)."""
        q = self.controller.q_cmd
        self.arm.update(q)
        jac = self.arm.jacobian("world")
        sv = np.linalg.svd(jac, compute_uv=False)
        n = self.arm.nv
        sol = RateSolution(qdot=np.zeros(n), path=Path.ZERO, sigma_min=float(sv[-1]) if n >= 6 else 0.0,
                           singular=False, scaling=0.0, active_lower=np.zeros(n, dtype=bool),
                           active_upper=np.zeros(n, dtype=bool), failure=failure)
        factor = self.ramp.factor if state is SafetyState.WATCHDOG_STOP else 0.0
        return SafeStep(q, sol.qdot, sol, state, status, 1.0, float("nan"), factor, False, t)
