"""The steady-state step of the cell supervisor in two compiled calls.

:class:`~qprate.safety.SafeCellController` takes this path when no filter acts
(``docs/architecture.md``, "Safety"): no halt latch, no watchdog stop, the resume ramp at 1, no
extra filters, every arm's commanded twist nonzero, every arm proven outside the singularity
decelerate band and every tool point within the speed cap. The step is then

1. ``safety_command`` (compiled): per arm, whether its twist is zero and whether the
   singularity monitor's Cholesky proof (:meth:`~qprate.safety.SingularityMonitor.proves_normal`)
   holds for its wrist Jacobian; anything but "nonzero and proven" for every arm takes the
   supervisor's filters instead;
2. the cell controller's ``solve`` of the command as it is (the singularity filter, the zero
   hold and the ramp would pass it unchanged);
3. ``safety_rates`` (compiled): the closed-chain residual of the solved rates (joint mode) and the
   speed cap's proof that no tool point exceeds it (:mod:`qprate.safety.speed`: point speeds from the
   wrist twist ``J qdot`` and the points' levers, the chord bound). Non-finite rates, a point above
   the cap (whose factor the chord evaluation then decides: the bound of a capped step exceeds
   ``v_max (1 - 1e-9)`` by its reach term) or a chord the bound does not prove are left to the
   Python filters: nothing is changed and the supervisor runs its filters on the plan;
4. the controller's ``commit`` and the step's record (every factor 1, every arm NORMAL), whose
   per-arm parts (singularity statuses, tool speeds, the solutions with their task errors) are built
   on first access (:meth:`~qprate.safety.SafeCellStep.deferred`,
   :meth:`~qprate.safety.state.SafeSolutions.deferred`; for the library's controllers both in one
   compiled call, ``safety_record``).

The record and the rates are those of the filters (the oracle tests in ``tests/`` compare them on
random inputs); only the sums of ``J qdot`` may round differently from numpy's. This path does not
call the filter objects, so their per-call attributes (``speed_filter.last``,
``singularity_filter.statuses`` ...) describe their own last calls, not this step.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..multiarm.result import CellStepResult
from ..qp.compiled import kernel_available, kernel_module
from .singularity import SingularityMonitor
from .speed import SpeedCap
from .state import SafeCellStep, SafeSolutions

_K = kernel_module() if kernel_available() else None
_NAN = float("nan")

#: Most arms the compiled calls take.
MAX_ARMS = 32


class SteadyCellStep:
    """The compiled steady-state step of a cell's supervisor (module doc).

    Args:
        arms: the cell's arms.
        monitor: the supervisor's singularity monitor.
        cap: the supervisor's speed cap (its points resolved on every arm).
        fresh_results: the controller's ``commit`` returns a new :class:`~qprate.multiarm.CellStepResult` that
            nobody else holds (the library's controllers): the record takes it with the safety layer's solutions
            instead of a copy.
    """

    def __init__(self, arms: tuple[Any, ...], monitor: SingularityMonitor, cap: SpeedCap,
                 fresh_results: bool = False) -> None:
        self.arms = tuple(arms)
        self.fresh_results = bool(fresh_results)
        n = len(self.arms)
        self.t2, self.relative = monitor.proof_threshold()
        self.measure = monitor.measure
        self.cap = cap
        self.levers = tuple(cap.wrist_levers(a) for a in self.arms)
        reach = [cap.reach(a) for a in self.arms]
        self.reaches = np.array([_NAN if r is None else r for r in reach])
        self._out = np.empty(n + 1)

    @staticmethod
    def usable(arms: tuple[Any, ...], cap: SpeedCap) -> bool:
        """Whether the compiled calls serve these arms: the kernel is built and every point is rigid with its wrist."""
        return _K is not None and 0 < len(arms) <= MAX_ARMS and all(cap.wrist_levers(a) is not None for a in arms)

    def step(self, ctl: Any, x: np.ndarray, coords: str, joint: bool, t: float) -> Any:
        """Steps 1.-4. of the module doc on the updated cell: the record, the solved plan, or None.

        Args:
            ctl: the cell controller, updated.
            x: the validated command, ``(6,)`` or ``(n, 6)`` [m/s, rad/s] (kept by the record).
            coords: its axes.
            joint: whether the cell is in joint mode.
            t: the step's time [s].

        Returns:
            The step's :class:`~qprate.safety.SafeCellStep`; or the controller's plan, solved for ``x`` and
            unchanged, when its rates need the Python filters; or None (nothing done) when the command does.
        """
        jacs = _K.safety_command(x, self.arms, self.t2, self.relative)
        if type(jacs) is not tuple:
            return None
        plan = ctl.solve(x, coords)
        out = self._out
        starts = ctl.q_cmd_views if self.fresh_results else ctl.q_cmd  # the library's controllers: no copies
        kept = _K.safety_rates(plan.plans, self.arms, jacs, self.levers, self.reaches, starts, coords,
                               float(ctl.dt), self.cap.v_max, joint, out)
        if kept is None:
            return plan
        res = ctl.commit()
        if self.fresh_results and type(res) is CellStepResult:  # the record in one call, res.solutions set
            return _K.safety_record(SafeCellStep, SafeSolutions, res, t, out, kept, x, coords, jacs, self.measure,
                                    joint)
        vals = out.tolist()
        solutions = SafeSolutions.deferred(res.solutions, res.qdot, vals, kept, x, coords, jacs)
        if type(res) is CellStepResult:
            if self.fresh_results:  # the library's controllers return a new result per commit
                res.solutions = solutions
            else:
                res = CellStepResult(res.q_cmd, res.qdot, solutions, res.method, res.divergence, res.twist_mismatch,
                                     res.failure, res.reestimated)
        else:
            res = dataclasses.replace(res, solutions=solutions)
        return SafeCellStep.deferred(res, t, vals, jacs, self.measure, joint)
