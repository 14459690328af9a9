"""The singularity filter as a rate filter: the monitor's rule on the command, its halt check on the rates.

Before ``solve`` (:meth:`SingularityFilter.filter_twist`), per arm: an arm the monitor proves
NORMAL from its wrist Jacobian (:meth:`~qprate.safety.SingularityMonitor.proves_normal`, one
Cholesky factorisation, no SVD) passes unchanged; otherwise the wrist task of the
commanded MRF twist is built (:meth:`qprate.Arm.task`, Eq. 1 of ``docs/equations.md``), the
:class:`~qprate.safety.SingularityMonitor` filters its target (the reducing weakest component
scaled, see :mod:`qprate.safety.singularity`), and the change of the wrist twist is mapped
back to a change of the MRF twist by the inverse of Eq. 1,

    v_M = v_W + w x r,     w_M = w_W,

with ``r`` from the wrist origin to the MRF origin in the command's axes. The filtered MRF
twist therefore resolves to exactly the filtered wrist twist. Joint mode (one shared MRF
twist for every arm of a cell): every arm's correction is applied to the one shared twist in
turn, so every arm still receives the same MRF twist. Separate mode and one arm: each arm's
own twist.

After ``solve`` (:meth:`SingularityFilter.filter_rates`): an arm in the HALT band whose
solved rates still lower its health to first order (beyond ``halt_tol``, through coupled
components) is held at the point of its box nearest zero; in joint mode every arm is then
held (one factor for all keeps the grasp).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .filters import arms_of, hold_rates, is_zero, plans_of
from .singularity import SingularityLevel, SingularityMonitor, SingularityStatus


def wrist_to_mrf_twist(arm: Any, wrist_twist: np.ndarray, coords: str) -> np.ndarray:
    """The inverse of Eq. 1: the ``(6,)`` MRF twist whose wrist twist is ``wrist_twist``, both in ``coords`` axes.

    Args:
        arm: the arm, updated (its wrist pose and ``Wrist_T_MRF`` give ``r``).
        wrist_twist: ``(6,)`` twist of the Wrist origin relative to Base [m/s, rad/s].
        coords: the axes of both twists.
    """
    r = arm.rotation_to(coords) @ arm.mrf_lever
    out = np.array(wrist_twist, dtype=float)
    out[:3] += np.cross(out[3:], r)
    return out


class SingularityFilter:
    """The singularity supervision of every arm of a controller (module doc).

    Args:
        monitor: the :class:`SingularityMonitor` (thresholds, measure, crawl factor).

    Attributes:
        statuses: per arm, the status of the last :meth:`filter_twist` (None for an arm
            commanded a zero twist: nothing to filter).
        blocked: per arm, whether the last :meth:`filter_rates` held it in the HALT band.
    """

    def __init__(self, monitor: SingularityMonitor) -> None:
        self.monitor = monitor
        self.statuses: tuple[SingularityStatus | None, ...] = ()
        self.blocked: tuple[bool, ...] = ()
        self._out = np.zeros(6)

    def clear(self, n: int) -> None:
        """Forget the last statuses (``n`` arms, none filtered)."""
        self.statuses = (None,) * n
        self.blocked = (False,) * n

    def filter_twist(self, controller: Any, xdot_mrf: np.ndarray, coords: str) -> np.ndarray:
        """The filtered command (a new array); the arms' kinematics must be updated.

        Args:
            controller: a one-arm or a cell controller after its ``update``.
            xdot_mrf: ``(6,)`` (one arm, or the shared twist of a cell in joint mode) or
                ``(n, 6)`` MRF twists in ``coords`` axes [m/s, rad/s].
            coords: their axes.
        """
        arms, _joint = arms_of(controller)
        x = np.array(xdot_mrf, dtype=float)
        shared = x.ndim == 1
        statuses: list[SingularityStatus | None] = []
        for i, arm in enumerate(arms):
            row = x if shared else x[i]
            if is_zero(row):
                statuses.append(None)
                continue
            jac = arm.world_jacobian  # this update's (never changed); its singular values are those of the task's
            if self.monitor.proves_normal(jac):  # outside the bands: nothing to filter, no task, no SVD
                statuses.append(SingularityStatus.deferred(jac, self.monitor.measure))
                continue
            task = arm.task(row, coords)
            filtered, status = self.monitor.filter(arm, task.jacobian, task.target, out=self._out)
            statuses.append(status)
            if status.reducing:
                row += wrist_to_mrf_twist(arm, filtered - task.target, coords)  # in place: x or its row i
        self.statuses = tuple(statuses)
        return x

    def filter_rates(self, controller: Any, plan: Any) -> None:
        """Hold an arm in the HALT band whose rates still lower its health (joint mode: every arm)."""
        arms, joint = arms_of(controller)
        plans = plans_of(plan)
        statuses = self.statuses if len(self.statuses) == len(plans) else (None,) * len(plans)
        mon = self.monitor
        blocked = [
            st is not None and st.level is SingularityLevel.HALT and not is_zero(p.qdot)
            and mon.rate_of_health(arm, arm.q, p.qdot) < -mon.halt_tol
            for arm, p, st in zip(arms, plans, statuses, strict=True)
        ]
        if joint and any(blocked):
            blocked = [True] * len(plans)
        for p, b in zip(plans, blocked, strict=True):
            if b:
                hold_rates(p)
        self.blocked = tuple(blocked)
