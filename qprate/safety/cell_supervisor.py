"""The safety supervisor of a multi-arm cell: any cell controller behind the safety layer's rate filters.

:class:`SafeCellController` wraps any :class:`~qprate.control.protocols.CellController`
(distributed or coupled) and acts only through its public phases ``update``, ``solve``
(called a second time when a scaled command is re-solved), ``commit`` and ``reset``; the
controller's resolvers are left as they are (``docs/architecture.md``). Per step, in this
order:

1. **Validation** of every argument before any state changes (named errors).
2. **Halt latch** and **heartbeat watchdog**: every arm's commanded angles are held (a halt
   first sets them to the measured ones, clipped into the limits; a stop to the commanded
   ones) at zero rate through the controller's ``reset``; nothing is solved while holding.
3. **Resume ramp**, shared by all arms (the closed chain is kept).
4. **Singularity filter** (:class:`~qprate.safety.singularity_filter.SingularityFilter`) on
   each arm's task, applied to the commanded twist *before* the cell controller solves it.
   Separate mode: each arm's twist is filtered for that arm. Joint mode: the one shared MRF
   twist is filtered for every arm in turn (arm ``i``'s correction ``-(1 - k) c u`` of its
   wrist twist, mapped back through Eq. 1 to the MRF twist, is applied to the shared
   command), so every arm still receives the same MRF twist; a joint-mode command of one
   twist of the shared MRF per arm (``(n, 6)``, the shared twist plus each arm's own FMA
   correction) is filtered row by row, each for its arm, as in separate mode.
5. The cell controller solves the twist(s); then, per arm, non-finite rates become the zero
   hold, a zero commanded twist gives exactly zero rate, a rate that still lowers the health
   of an arm in the singularity HALT band to first order is held (joint mode: every arm),
   and the **Cartesian speed cap** (:class:`~qprate.safety.speed_filter.SpeedCapFilter`,
   default 250 mm/s on every arm's tool tip and flange) scales the rates: separate mode by
   each arm's own factor ``s_i``, joint mode by one common factor ``s = min_i s_i`` for every
   arm, which keeps the arms' MRF twists ``J_MRF,i qdot_i`` in the ratio they had (equal
   rates stay equal, the grasp is kept); :attr:`~qprate.safety.SafeCellStep.limiting_arm`
   names the arm that set ``s``. When the arms could not all follow the full shared command
   (a bound active on one arm of a distributed cell, so their MRF twists differ by more than
   1e-9), the shared command scaled by ``s`` is solved once more and, filtered as above,
   kept when its arms' MRF twists differ less than those of the scaled first answer
   (:attr:`~qprate.safety.SafeCellStep.command_scale`). Extra ``filters`` act last.
6. ``commit`` integrates the commanded angles from the resulting rates.

**Phases.** :meth:`SafeCellController.step` runs the controller's ``update`` itself;
:meth:`SafeCellController.update` followed by :meth:`SafeCellController.step_updated` is the
same step with phase 1 taken first, so that a control loop computes each arm's kinematics once
and its input sources (e.g. FMA, which needs the MRF poses) use them before the command is
formed (``docs/architecture.md``, the three-phase step).

**Cost.** Within a step the kinematics do not change: each arm's wrist Jacobian, MRF lever arm
and ``World_R_MRF`` are computed once per update by the arm (:attr:`qprate.Arm.world_jacobian`,
:attr:`qprate.Arm.mrf_lever`), and so is the wrist twist of a rate vector
(:meth:`qprate.Arm.wrist_twist_values`), which the closed-chain residuals before and after the
filters (the wrist twist shifted by Eq. 1, no MRF Jacobian) and the speed cap's tool-point speeds
share. The library's cell controllers take the validated readings without checking them again.
The singularity filter takes an SVD only inside the decelerate band
(:meth:`~qprate.safety.SingularityMonitor.proves_normal`, the compiled kernel's Cholesky test), the
speed cap evaluates the chord only when its bound does not prove it within the cap
(:meth:`~qprate.safety.SpeedCap.chord_bound`), and the step's per-arm reports are built on first
access (:class:`~qprate.safety.state.SafeSolutions`). When no filter acts (no latch, heartbeat stop,
ramp or extra filter; every arm's twist nonzero and proven NORMAL; no tool point at the cap) the
step is two compiled calls around ``solve`` and a record built on access
(:mod:`qprate.safety.steady_step`); any other case runs the filters.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from .._checks import as_array, as_vector, finite_values
from .._fastmath import largest_difference
from ..arm import _COORDS
from ..errors import CellSizeError, FrameError, PhaseError
from ..multiarm.distributed import CellControllerBase
from ..multiarm.result import CellStepResult
from ..qp.compiled import kernel_available, kernel_module
from ..sources.base import Clock
from .checks import DEFAULT, cell_configurations, check_cell_controller, step_time
from .filters import twist_rows
from .layer import SafetyLayer
from .singularity import SingularityMonitor, SingularityStatus
from .speed import SpeedCap
from .speed_filter import SpeedReport
from .state import CONSISTENT, ArmTask, SafeCellStep, SafeSolutions, SafetyState, singularity_state
from .steady_step import SteadyCellStep
from .watchdog import clip_configuration

_K = kernel_module() if kernel_available() else None


class SafeCellController(SafetyLayer):
    """The safety layer around a multi-arm cell controller (see the module docstring).

    Args:
        controller: any cell controller (:class:`~qprate.control.protocols.CellController`).
        singularity: a :class:`SingularityMonitor`, ``"default"`` or None (as
            :class:`~qprate.safety.SafeController`).
        speed_cap: a :class:`SpeedCap`, ``"default"`` or None. Its default points are found on
            each arm under the arm's prefix (``left_tool_tip`` for the default ``tool_tip``).
        heartbeat_timeout: as :class:`~qprate.safety.SafeController`.
        resume_time: as :class:`~qprate.safety.SafeController`.
        zero_command_holds: a zero commanded twist gives exactly zero rate on that arm (joint
            mode: on every arm).
        clock: as :class:`~qprate.safety.SafeController`.
        filters: extra rate filters, applied after the built-in ones.

    Raises:
        InvalidParameterError / FrameError: a malformed parameter (named), an object that is
            no cell controller, or an explicit tool-point frame an arm does not have.
    """

    def __init__(self, controller: Any, *, singularity: SingularityMonitor | None = DEFAULT,
                 speed_cap: SpeedCap | None = DEFAULT, heartbeat_timeout: float | None = None,
                 resume_time: float = 0.2, zero_command_holds: bool = True,
                 clock: Clock = time.monotonic, filters: Sequence[Any] = ()) -> None:
        check_cell_controller(controller)
        self._configure(controller, controller.cell.arms, singularity, speed_cap, heartbeat_timeout, resume_time,
                        zero_command_holds, clock, filters)
        self.cell = controller.cell
        # the library's cell controllers take validated readings without checking them again
        self._update_trusted = controller.update_trusted if isinstance(controller, CellControllerBase) else None
        self._stopped = False
        self._updated = False
        self._q_updated: list[np.ndarray] | None = None
        # the readings' sizes when every arm's may be checked and copied in one compiled call
        arms = tuple(self.cell.arms)
        self._nq = tuple(a.nq for a in arms) if _K is not None and all(a.nq == a.nv for a in arms) else None
        monitor, cap = self.singularity, self.speed_cap
        # the compiled steady-state step (qprate.safety.steady_step), when both filters are on and the kernel is built
        self._fast = SteadyCellStep(arms, monitor, cap, isinstance(controller, CellControllerBase)) \
            if monitor is not None and cap is not None and SteadyCellStep.usable(arms, cap) else None

    # ------------------------------------------------------------------ commands
    def halt(self) -> None:
        """Set the halt latch (the next step holds the measured angles)."""
        self.latch.halt()

    def snapshot(self) -> tuple[Any, ...]:
        """Copies of the state a step may change."""
        return (self.controller.q_cmd, self.controller.qdot, self.ramp.factor, self.latch.halted,
                self.latch.hold_set, self._stopped, self.watchdog.last_heartbeat, self._t_last)

    # ------------------------------------------------------------------ stepping
    def step(self, xdot_mrf: np.ndarray, coords: str = "crf", q_measured: Sequence[np.ndarray] | None = None,
             t: float | None = None) -> SafeCellStep:
        """One supervised cell step (see the module docstring).

        Args:
            xdot_mrf: joint mode: ``(6,)`` twist of the shared MRF relative to the CRF in
                ``coords`` [m/s, rad/s], or ``(n, 6)``, one twist of the shared MRF per arm
                (the shared twist plus that arm's own FMA correction, as the distributed
                controller takes it; each row is then filtered for its arm); separate mode:
                ``(n, 6)``, one per arm.
            coords: axes of the twist(s).
            q_measured: per arm, ``(nq_i,)`` encoder readings [rad], or None for the commanded angles.
            t: the step's time on the monotonic clock [s] (default ``clock()``); must not decrease.

        Raises:
            InputShapeError / NonFiniteInputError / FrameError / CellSizeError / InvalidParameterError:
                before any state changes.
        """
        x = self._check_command(xdot_mrf, coords)
        qm = None if q_measured is None else self._check_measured(q_measured)
        t = step_time(t, self.clock, self._t_last)
        self._updated = False
        return self._step(x, coords, qm, t, True)

    def update(self, q_measured: Sequence[np.ndarray] | None = None) -> None:
        """Phase 1 of a step: every arm's kinematics at its readings, through the controller's ``update``.

        With :meth:`step_updated` afterwards this is :meth:`step` with the kinematics computed
        once, so that the input sources of the step (e.g. FMA, which needs each arm's MRF pose)
        can use them in between (``docs/architecture.md``, the three-phase step).

        Args:
            q_measured: per arm, ``(nq_i,)`` encoder readings [rad], or None for the commanded angles
                (kept for the halt latch of the next :meth:`step_updated`).

        Raises:
            CellSizeError / InputShapeError / NonFiniteInputError: before any state changes.
        """
        nq = self._nq
        qm = _K.safety_copies(q_measured, nq) if nq is not None and type(q_measured) is list else None  # copies
        if qm is None:
            qm = None if q_measured is None else self._check_measured(q_measured)  # copies
        if qm is not None and self._update_trusted is not None:
            self._update_trusted(qm)
        else:
            self.controller.update(qm)
        self._q_updated = qm
        self._updated = True

    def step_updated(self, xdot_mrf: np.ndarray, coords: str = "crf", t: float | None = None) -> SafeCellStep:
        """:meth:`step` at the kinematics of the last :meth:`update` (its readings hold a halted cell).

        Args:
            xdot_mrf: as :meth:`step`.
            coords: as :meth:`step`.
            t: as :meth:`step`.

        Raises:
            PhaseError: no :meth:`update` since the last step.
            InputShapeError / NonFiniteInputError / FrameError / InvalidParameterError: before any
                state changes.
        """
        if not self._updated:
            raise PhaseError("step_updated needs update(q_measured) first: call update() and then step_updated()")
        x = _K.safety_copy(xdot_mrf, self.cell.n, 6) if _K is not None and coords in _COORDS else None
        if x is None:
            x = self._check_command(xdot_mrf, coords)
        if not (type(t) is float and t - t == 0.0 and t >= self._t_last):  # else a finite, monotonic float
            t = step_time(t, self.clock, self._t_last)
        self._updated = False
        fast = self._fast
        if fast is not None and self.ramp.factor >= 1.0 and not self.latch.halted and self.watchdog.timeout is None \
                and not self.filters:  # the steady state without a heartbeat (module doc, 2.-3. act not)
            self._t_last = t
            self._stopped = False
            joint = self.cell.mode == "joint"
            done = fast.step(self.controller, x, coords, joint, t)
            if type(done) is SafeCellStep:
                return done
            if done is not None:
                return self._after_solve(done, self._filter_twist(x, coords), coords, joint, t)
        return self._step(x, coords, self._q_updated, t, False)

    def _update_controller(self, qm: list[np.ndarray] | None) -> None:
        """The controller's ``update`` at validated readings (the library's own controllers do not check them again)."""
        if qm is not None and self._update_trusted is not None:
            self._update_trusted(qm)
        else:
            self.controller.update(qm)

    def _check_command(self, xdot_mrf: Any, coords: str) -> np.ndarray:
        """The validated command of a step (module doc, 1.)."""
        cell = self.cell
        joint = cell.mode == "joint"
        if type(xdot_mrf) is np.ndarray and xdot_mrf.dtype == np.float64 and xdot_mrf.shape == (cell.n, 6) \
                and finite_values(xdot_mrf) and coords in _COORDS:
            return xdot_mrf.copy()  # one twist per arm, native and finite (the common case, either mode)
        if joint and np.ndim(xdot_mrf) == 2:  # one twist of the shared MRF per arm (e.g. with its FMA)
            x = as_array(xdot_mrf, (cell.n, 6), f"xdot_mrf (joint mode: one shared MRF twist, or one per arm, "
                                                f"({cell.n}, 6))")
        elif joint:
            x = as_vector(xdot_mrf, 6, "xdot_mrf (joint mode: one shared MRF twist)")
        else:
            x = as_array(xdot_mrf, (cell.n, 6), f"xdot_mrf (separate mode: one twist per arm, ({cell.n}, 6))")
        if coords not in _COORDS:
            raise FrameError(f"coordinates {coords!r} unknown; allowed: {', '.join(_COORDS)}")
        return x

    def _step(self, x: np.ndarray, coords: str, qm: list[np.ndarray] | None, t: float, update: bool) -> SafeCellStep:
        """The step after validation (module doc, 2.-6.); ``update``: run the controller's ``update`` first."""
        cell, ctl = self.cell, self.controller
        joint = cell.mode == "joint"
        self._t_last = t
        if self.latch.halted:
            if not self.latch.hold_set:
                self.latch.hold(ctl, ctl.q_cmd if qm is None else qm)
            return self._holding(SafetyState.HALTED, t)
        if self.watchdog.check(t):
            if not self._stopped:
                ctl.reset([clip_configuration(a, q) for a, q in zip(cell.arms, ctl.q_cmd, strict=True)])
                self._stopped = True
            self.ramp.stop()
            return self._holding(SafetyState.WATCHDOG_STOP, t)
        self._stopped = False
        self.ramp.advance()
        if update:
            self._update_controller(qm)
        fast = self._fast
        if fast is not None and self.ramp.factor >= 1.0 and not self.filters:
            done = fast.step(ctl, x, coords, joint, t)
            if type(done) is SafeCellStep:
                return done
            if done is not None:  # solved, for the Python rate filters: their notes of the (unchanged) command first
                return self._after_solve(done, self._filter_twist(x, coords), coords, joint, t)
        command = self._filter_twist(x, coords)
        return self._after_solve(ctl.solve(command, coords), command, coords, joint, t)

    def _filter_twist(self, x: np.ndarray, coords: str) -> np.ndarray:
        """The twist filters on the validated command (module doc, 3.-4.): ramp, zero hold, singularity, extra."""
        ctl = self.controller
        command = self.zero_hold.filter_twist(ctl, self.ramp.filter_twist(ctl, x, coords), coords)
        sf = self.singularity_filter
        if sf is not None:
            command = sf.filter_twist(ctl, command, coords)
        for f in self.filters:
            command = f.filter_twist(ctl, command, coords)
        return command

    def _after_solve(self, plan: Any, command: np.ndarray, coords: str, joint: bool, t: float) -> SafeCellStep:
        """The step after ``solve`` (module doc, 5.-6.): the rate filters, the second solve, ``commit``, the record."""
        cell, ctl, sf = self.cell, self.controller, self.singularity_filter
        before = self._mismatch(plan.qdot) if joint else float("nan")
        report, replaced, blocked = self._filter_rates(plan)
        command_scale = 1.0
        s = report.applied[0]
        if joint and 0.0 < s < 1.0 and before > CONSISTENT:
            # An arm could not follow the full command (a bound was active), so the arms' MRF
            # twists differ; scaling those rates by s keeps s times the difference. Solve the
            # shared command scaled by s instead (the slower command usually fits) and keep that
            # answer only if, filtered in turn, it leaves a smaller difference.
            first = [np.array(q, dtype=float) for q in plan.qdot]
            command2 = command * s
            plan = ctl.solve(command2, coords)
            report2, replaced2, blocked2 = self._filter_rates(plan)
            if self._mismatch(plan.qdot) < self._mismatch(first):
                command_scale, command = s, command2
                report = SpeedReport(report.needed, report2.applied, report.limiting, report2.top)
                replaced, blocked = replaced2, blocked2
                res = ctl.commit()
            else:
                res = ctl.commit(first)
        else:
            res = ctl.commit()
        statuses = sf.statuses if sf is not None else (None,) * cell.n
        return self._report(res, command, coords, statuses, report, replaced, blocked, before, t, command_scale)

    def _check_measured(self, q_measured: Any) -> list[np.ndarray]:
        if type(q_measured) is not list and (isinstance(q_measured, (str, bytes)) or not hasattr(q_measured, "__len__")
                                             or not hasattr(q_measured, "__iter__")):
            raise CellSizeError(f"q_measured must hold one configuration per arm ({self.cell.n}); "
                                f"got {type(q_measured).__name__}")
        return cell_configurations(self.cell, q_measured)

    def _filter_rates(self, plan: Any) -> tuple[SpeedReport, tuple[bool, ...], tuple[bool, ...]]:
        """The rate filters on a cell plan; ``(speed report, per arm replaced by a hold, per arm blocked)``."""
        ctl, n = self.controller, self.cell.n
        self.guard.filter_rates(ctl, plan)
        self.zero_hold.filter_rates(ctl, plan)
        blocked = (False,) * n
        if self.singularity_filter is not None:
            self.singularity_filter.filter_rates(ctl, plan)
            blocked = self.singularity_filter.blocked
        if self.speed_filter is not None:
            self.speed_filter.filter_rates(ctl, plan)
            report = self.speed_filter.last
        else:
            report = SpeedReport((1.0,) * n, (1.0,) * n, None, (float("nan"),) * n)
        for f in self.filters:
            f.filter_rates(ctl, plan)
        replaced = tuple([g or z for g, z in zip(self.guard.replaced, self.zero_hold.held, strict=True)])
        return report, replaced, blocked

    def _mismatch(self, qdots: Sequence[np.ndarray]) -> float:
        """``max_i |J_MRF,i qdot_i - J_MRF,1 qdot_1|_inf`` at the arms' last update [m/s, rad/s] (inf if non-finite).

        ``J_MRF,i qdot_i`` is arm ``i``'s wrist twist (World axes) shifted to the MRF origin by
        Eq. 1 (:meth:`qprate.Arm.mrf_twist`; the wrist Jacobians and offsets are the arms' of this update).
        """
        for q in qdots:
            if not finite_values(q):
                return float("inf")
        return largest_difference([a.mrf_twist_values(q) for a, q in zip(self.cell.arms, qdots, strict=True)])

    def _holding(self, state: SafetyState, t: float) -> SafeCellStep:
        n = self.cell.n
        return SafeCellStep(None, state, (state,) * n, (None,) * n, (0.0,) * n, (1.0,) * n, None,
                            (float("nan"),) * n, float("nan"), 0.0, t)

    def _report(self, res: Any, command: np.ndarray, coords: str, statuses: Sequence[SingularityStatus | None],
                report: SpeedReport, replaced: Sequence[bool], blocked: Sequence[bool], before: float, t: float,
                command_scale: float) -> SafeCellStep:
        """The step's record: each arm's solution after the safety layer (scaling, task error), states, factors."""
        applied = tuple([0.0 if b else s for b, s in zip(blocked, report.applied, strict=True)]) if any(blocked) \
            else report.applied
        rows = twist_rows(np.array(command, dtype=float), self.cell.n)  # one copy, rows kept by the tasks
        # the arms' wrist Jacobians and MRF offsets of this update (after a re-estimation: the new offsets)
        tasks = [ArmTask(arm, row, coords, arm.world_jacobian, arm.mrf_lever, copy=False)
                 for arm, row in zip(self.cell.arms, rows, strict=True)]
        solutions = SafeSolutions(res.solutions, res.qdot, applied, replaced, tasks)
        if type(res) is CellStepResult:
            res = CellStepResult(res.q_cmd, res.qdot, solutions, res.method, res.divergence, res.twist_mismatch,
                                 res.failure, res.reestimated)
        else:
            res = dataclasses.replace(res, solutions=solutions)
        states = tuple([singularity_state(st) for st in statuses])
        top = report.top if self.speed_filter is not None else (float("nan"),) * self.cell.n
        return SafeCellStep(res, max(states), states, tuple(statuses), applied, report.needed, report.limiting,
                            tuple(top), before, self.ramp.factor, t, command_scale)
