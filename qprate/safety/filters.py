"""What every rate filter of the safety layer shares, and the two holds that need no setting.

A rate filter (:class:`~qprate.control.protocols.RateFilter`) acts between the public phases
of a controller: ``filter_twist(controller, xdot_mrf, coords)`` returns the command to
``solve`` and ``filter_rates(controller, plan)`` changes the solved rates in place, inside the
plan's joint-rate box ``lb <= qdot <= ub`` (see ``docs/architecture.md``). The same filter
serves one arm (a :class:`~qprate.control.protocols.Controller`, a ``RatePlan``, a ``(6,)``
twist) and a cell (a :class:`~qprate.control.protocols.CellController`, a ``CellPlan``, one
``(6,)`` twist of the shared MRF in joint mode or ``(n, 6)`` in separate mode): the helpers
here give the arms, the per-arm plans and the per-arm twists of either.

* :class:`ZeroCommandHold`: a zero commanded twist gives exactly zero rate (clipped into the
  box, so a joint outside its limits still recovers).
* :class:`FiniteGuard`: non-finite solved rates are replaced by that hold.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import InvalidParameterError
from ..qp.compiled import kernel_available, kernel_module

_K = kernel_module() if kernel_available() else None


def finite_rates(qdot: np.ndarray) -> bool:
    """Whether every entry of a ``(nv,)`` float64 rate array is finite (the compiled check when built)."""
    if _K is not None and _K.finite_vector(qdot, qdot.shape[0]):
        return True
    return bool(np.all(np.isfinite(qdot)))


def is_zero(x: np.ndarray) -> bool:
    """Whether every entry of an array is zero (a twist or a rate; NaN counts as nonzero)."""
    if x.ndim == 1:
        return not any(x.tolist())
    return np.count_nonzero(x) == 0


def arms_of(controller: Any) -> tuple[Sequence[Any], bool]:
    """``(arms, joint)``: the arms a controller drives and whether they share one MRF twist.

    A cell controller's arms are those of its ``cell`` (``joint`` when the cell is in joint
    mode); a one-arm controller has its ``arm`` (never joint).
    """
    cell = getattr(controller, "cell", None)
    if cell is not None:
        return cell.arms, cell.mode == "joint"
    return (controller.arm,), False


def plans_of(plan: Any) -> Sequence[Any]:
    """The per-arm rate plans of a plan: a cell plan's ``plans``, or the one-arm plan itself."""
    plans = getattr(plan, "plans", None)
    return (plan,) if plans is None else plans


def twist_rows(xdot_mrf: np.ndarray, n: int) -> np.ndarray:
    """``(n, 6)`` per-arm twists of a command: one ``(6,)`` twist repeated, or the ``(n, 6)`` rows."""
    x = np.asarray(xdot_mrf, dtype=float)
    return np.broadcast_to(x, (n, 6)) if x.ndim == 1 else x


def hold_rates(plan: Any) -> None:
    """Set one arm's solved rates to the point of its box nearest zero (exactly zero inside the limits)."""
    plan.qdot[...] = np.clip(0.0, plan.lb, plan.ub)


def check_filters(filters: Sequence[Any]) -> tuple[Any, ...]:
    """Validate extra rate filters: each needs callable ``filter_twist`` and ``filter_rates``.

    Raises:
        InvalidParameterError: a filter without them (named by its position), or not a sequence.
    """
    if isinstance(filters, (str, bytes)) or not hasattr(filters, "__iter__"):
        raise InvalidParameterError(f"filters must be a sequence of rate filters; got {filters!r}")
    out = tuple(filters)
    for k, f in enumerate(out):
        if not (callable(getattr(f, "filter_twist", None)) and callable(getattr(f, "filter_rates", None))):
            raise InvalidParameterError(
                f"filters[{k}] ({type(f).__name__}) is no rate filter: it needs methods filter_twist(controller, "
                "xdot_mrf, coords) and filter_rates(controller, plan) (qprate.control.protocols.RateFilter)")
    return out


class ZeroCommandHold:
    """A zero commanded twist gives exactly zero rate on that arm (joint mode: on every arm).

    ``filter_twist`` notes which arms are commanded a zero twist (all six components zero);
    ``filter_rates`` sets their rates to the point of the box nearest zero, which is zero
    whenever the commanded angles are inside the limits and the fastest recovery otherwise.

    Args:
        enabled: whether the hold acts (off: a zero twist is resolved like any other).

    Attributes:
        held: per arm, whether the last ``filter_rates`` held it.
    """

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = bool(enabled)
        self._zero: tuple[bool, ...] = ()
        self.held: tuple[bool, ...] = ()

    def filter_twist(self, controller: Any, xdot_mrf: np.ndarray, coords: str) -> np.ndarray:
        """The command unchanged; notes the arms whose twist is zero."""
        arms, _joint = arms_of(controller)
        n = len(arms)
        if not self.enabled:
            self._zero = (False,) * n
        elif np.ndim(xdot_mrf) == 1:  # one twist for every arm
            self._zero = (is_zero(np.asarray(xdot_mrf, dtype=float)),) * n
        else:
            self._zero = tuple([is_zero(r) for r in twist_rows(xdot_mrf, n)])
        return xdot_mrf

    def filter_rates(self, controller: Any, plan: Any) -> None:
        """Hold the arms noted by the last :meth:`filter_twist`."""
        plans = plans_of(plan)
        zero = self._zero if len(self._zero) == len(plans) else (False,) * len(plans)
        for p, z in zip(plans, zero, strict=True):
            if z:
                hold_rates(p)
        self.held = zero


class FiniteGuard:
    """Solved rates with a NaN or an inf are replaced by the hold of :func:`hold_rates`.

    Attributes:
        replaced: per arm, whether the last ``filter_rates`` replaced its rates.
    """

    def __init__(self) -> None:
        self.replaced: tuple[bool, ...] = ()

    def filter_twist(self, controller: Any, xdot_mrf: np.ndarray, coords: str) -> np.ndarray:
        """The command unchanged."""
        return xdot_mrf

    def filter_rates(self, controller: Any, plan: Any) -> None:
        """Replace every arm's non-finite rates."""
        bad = tuple([not finite_rates(p.qdot) for p in plans_of(plan)])
        if any(bad):
            for p, b in zip(plans_of(plan), bad, strict=True):
                if b:
                    hold_rates(p)
        self.replaced = bad
