"""The Cartesian speed cap as a rate filter: scale the solved rates so no tool point exceeds ``v_max``.

Per arm ``i``, the :class:`~qprate.safety.SpeedCap` gives the factor ``s_i`` its tool points
need (instantaneous speed ``|J_P qdot|`` at the updated kinematics, and the chord speed of
the step from the commanded angles over the period, see :mod:`qprate.safety.speed`). One arm
and separate mode: arm ``i``'s rates are multiplied by ``s_i``. Joint mode (a cell whose
arms share one MRF): every arm's rates are multiplied by one common factor ``s = min_i s_i``,
reduced further until every arm's chord speed is within the cap; this keeps the arms' MRF
twists ``J_MRF,i qdot_i`` in the ratio they had, so equal twists stay equal and the grasp is
kept. The scaled rates are clipped into the plan's box (which contains them whenever it
contains zero). See ``docs/architecture.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .filters import arms_of, is_zero, plans_of
from .speed import SpeedCap


@dataclass(frozen=True)
class SpeedReport:
    """What :meth:`SpeedCapFilter.filter_rates` did.

    Attributes:
        needed: per arm, the factor its own tool points needed (1 when within the cap).
        applied: per arm, the factor its rates were multiplied by.
        limiting: joint mode: the arm whose points set the common factor (None when no arm
            needed scaling, and always in separate mode).
        top: per arm, the largest instantaneous tool-point speed after the cap [m/s].
    """

    needed: tuple[float, ...]
    applied: tuple[float, ...]
    limiting: int | None
    top: tuple[float, ...]


class SpeedCapFilter:
    """The speed cap on every arm of a controller (module doc).

    Args:
        cap: the :class:`SpeedCap` (limit and tool points).

    Attributes:
        last: the :class:`SpeedReport` of the last :meth:`filter_rates`.
    """

    def __init__(self, cap: SpeedCap) -> None:
        self.cap = cap
        self.last = SpeedReport((), (), None, ())

    def filter_twist(self, controller: Any, xdot_mrf: np.ndarray, coords: str) -> np.ndarray:
        """The command unchanged (the cap acts on the rates)."""
        return xdot_mrf

    def filter_rates(self, controller: Any, plan: Any) -> None:
        """Scale every arm's solved rates in place (module doc); the arms' kinematics must be updated."""
        arms, joint = arms_of(controller)
        plans = plans_of(plan)
        q_from = controller.q_cmd
        starts = q_from if getattr(controller, "cell", None) is not None else [q_from]
        cap, dt, n = self.cap, float(controller.dt), len(plans)
        needed, top = [1.0] * n, [0.0] * n
        for i, (arm, p) in enumerate(zip(arms, plans, strict=True)):
            needed[i], speeds = cap.scale_list(arm, p.qdot, starts[i], dt)  # zero rates: (1, zero speeds)
            top[i] = max(speeds)
        limiting: int | None = None
        if joint:
            s = min(needed)
            if s < 1.0:
                limiting = int(np.argmin(needed))
                s = self._common_chord(arms, [p.qdot for p in plans], starts, s, dt, top)
            applied = [s] * n
        else:
            applied = list(needed)
        for i, p in enumerate(plans):
            if applied[i] < 1.0:
                p.qdot *= applied[i]
                np.clip(p.qdot, p.lb, p.ub, out=p.qdot)
                top[i] *= applied[i]
        self.last = SpeedReport(tuple(needed), tuple(applied), limiting, tuple(top))

    def _common_chord(self, arms: list[Any], rates: list[np.ndarray], starts: list[np.ndarray], s: float,
                      dt: float, top: list[float]) -> float:
        """Reduce the common factor ``s`` until every arm's chord speed at ``s`` is within the cap.

        An arm whose chord is proven within the cap (:meth:`~qprate.safety.SpeedCap.chord_bound`,
        ``top`` its instantaneous speed at factor 1) is not evaluated: the largest chord is then
        either above the cap and another arm's, or every chord is within it.
        """
        cap = self.cap
        limit = cap.v_max * (1.0 - 1e-9)
        for _ in range(3):
            worst = 0.0
            for i, arm in enumerate(arms):
                if is_zero(rates[i]) or cap.chord_bound(arm, starts[i], s * rates[i], dt, s * top[i]) <= limit:
                    continue
                worst = max(worst, cap.chord_speed(arm, starts[i], s * rates[i], dt))
            if worst <= cap.v_max:
                break
            s *= cap.v_max / worst * (1.0 - 1e-12)
        return s
