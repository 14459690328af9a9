"""The roles of the control layer, one protocol each (see ``docs/architecture.md``).

A control step has three public phases, so that a rate filter (the safety layer) can act
between them through public methods only:

1. ``update(q_measured)``: kinematics at the encoder readings (or at the commanded angles
   when ``None``). Nothing else changes.
2. ``solve(xdot_mrf, coords)``: the joint rates for a commanded MRF twist at the
   kinematics of the last ``update``, with the step's joint-rate box. The commanded angles
   do not change; ``solve`` may be called again (a filter re-resolving a scaled command).
3. ``commit(qdot)``: integrate rates (the solved ones when ``qdot`` is None; given rates are
   clipped into the solved box) into the commanded angles and return the step's result.

``step(xdot_mrf, coords, q_measured)`` is the three in a row. A :class:`Controller` drives
one arm; a :class:`CellController` drives every arm of a cell (per-arm lists everywhere).
A :class:`RateFilter` sees the command before ``solve`` and the rates before ``commit``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Controller(Protocol):
    """One arm's rate controller (implemented by :class:`~qprate.RateController`).

    Attributes:
        arm: the controlled :class:`~qprate.Arm`.
        dt: control period [s].
    """

    arm: Any
    dt: float

    @property
    def q_cmd(self) -> np.ndarray:
        """``(nq,)`` commanded joint configuration [rad or m] (a copy)."""
        ...

    @property
    def qdot(self) -> np.ndarray:
        """``(nv,)`` last committed joint rates [rad/s or m/s] (a copy)."""
        ...

    def reset(self, q0: np.ndarray, qdot0: np.ndarray | None = None) -> None:
        """Restart from ``q0`` (inside the limits) with rate ``qdot0`` (default zero)."""
        ...

    def update(self, q_measured: np.ndarray | None = None) -> None:
        """Kinematics at ``q_measured`` (``(nq,)``), or at the commanded angles when None."""
        ...

    def solve(self, xdot_mrf: np.ndarray, coords: str = "crf") -> Any:
        """Rates for the ``(6,)`` MRF twist [m/s, rad/s] in ``coords`` axes; returns a ``RatePlan``."""
        ...

    def commit(self, qdot: np.ndarray | None = None) -> Any:
        """Integrate the solved (or given, clipped into the solved box) rates; returns a ``StepResult``."""
        ...

    def step(self, xdot_mrf: np.ndarray, coords: str = "crf", q_measured: np.ndarray | None = None) -> Any:
        """``update``, ``solve`` and ``commit`` in a row; returns a ``StepResult``."""
        ...


@runtime_checkable
class CellController(Protocol):
    """A multi-arm cell's controller (distributed and coupled implementations).

    Same phases as :class:`Controller`, with one entry per arm: ``q_measured`` is a sequence
    of ``(nq_i,)`` arrays; ``solve`` takes one ``(6,)`` twist of the shared MRF (joint mode;
    ``(n, 6)``, one per arm, is accepted too) or an ``(n, 6)`` array (separate mode) and
    returns a ``CellPlan``; ``commit`` takes None or one ``(nv_i,)`` rate array per arm and
    returns a ``CellStepResult``.

    Attributes:
        cell: the :class:`~qprate.multiarm.Cell`.
        dt: control period [s].
        method: ``"distributed"`` or ``"coupled"``.
    """

    cell: Any
    dt: float
    method: str

    @property
    def q_cmd(self) -> list[np.ndarray]:
        """Per arm, the commanded configuration (copies)."""
        ...

    @property
    def qdot(self) -> list[np.ndarray]:
        """Per arm, the last committed rates (copies)."""
        ...

    def reset(self, q0: Sequence[np.ndarray]) -> None:
        """Restart every arm from ``q0`` with zero rate."""
        ...

    def update(self, q_measured: Sequence[np.ndarray] | None = None) -> None:
        """Kinematics of every arm at its readings (or its commanded angles)."""
        ...

    def solve(self, xdot_mrf: np.ndarray, coords: str = "crf") -> Any:
        """Rates of every arm for the command; returns a ``CellPlan``."""
        ...

    def commit(self, qdot: Sequence[np.ndarray] | None = None) -> Any:
        """Integrate every arm's solved (or given) rates; returns a ``CellStepResult``."""
        ...

    def step(self, xdot_mrf: np.ndarray, coords: str = "crf",
             q_measured: Sequence[np.ndarray] | None = None) -> Any:
        """``update``, ``solve`` and ``commit`` in a row."""
        ...


@runtime_checkable
class RateFilter(Protocol):
    """Something that acts between the phases of a controller (the safety layer).

    ``filter_twist`` may change the command before ``solve`` (returns the twist to solve);
    ``filter_rates`` may change the solved rates in place before ``commit``, and must leave
    them inside the plan's box ``lb <= qdot <= ub``.
    """

    def filter_twist(self, controller: Any, xdot_mrf: np.ndarray, coords: str) -> np.ndarray:
        """The command to solve (``(6,)``, or ``(n, 6)`` for a cell in separate mode)."""
        ...

    def filter_rates(self, controller: Any, plan: Any) -> None:
        """Change ``plan``'s rates in place (scaling, zeroing) within its box."""
        ...


@runtime_checkable
class Resolver(Protocol):
    """A resolver: settings plus the step engine a controller drives (``docs/architecture.md``).

    Attributes:
        mode: ``"qp"`` or ``"reference"``.
    """

    mode: str

    def resolve(self, arm: Any, task: Any, q: np.ndarray, dt: float, qdot_prev: np.ndarray | None = None) -> Any:
        """Joint rates for one task at the arm's updated kinematics (a ``RateSolution``)."""
        ...

    def engine(self, arms: Sequence[Any], dt: float, q0: Sequence[np.ndarray], *, coupled: bool = False) -> Any:
        """The step engine of a controller over ``arms``."""
        ...
