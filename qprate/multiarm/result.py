"""What a cell controller returns for one control step (both controllers)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, overload

import numpy as np

from ..resolvers import RateSolution
from .cell import Divergence


class StepSolutions(Sequence):
    """Per arm, the :class:`RateSolution` of a step, each built on first access from its step result."""

    __slots__ = ("_results",)

    def __init__(self, results: Sequence[Any]) -> None:
        self._results = results  # a StepBatch or a sequence of StepResult; read on access only

    def __len__(self) -> int:
        return len(self._results)

    @overload
    def __getitem__(self, i: int) -> RateSolution: ...
    @overload
    def __getitem__(self, i: slice) -> tuple[RateSolution, ...]: ...
    def __getitem__(self, i: int | slice) -> RateSolution | tuple[RateSolution, ...]:
        if isinstance(i, slice):
            return tuple(self._results[j].solution for j in range(len(self._results))[i])
        return self._results[i].solution

    def __repr__(self) -> str:
        return f"StepSolutions({list(self)!r})"


@dataclass(slots=True)
class CellStepResult:
    """Outcome of one control step of every arm of a cell.

    Attributes:
        q_cmd: per arm, ``(nv_i,)`` commanded joint angles after the step [rad].
        qdot: per arm, ``(nv_i,)`` commanded joint rates of the step [rad/s].
        solutions: per arm, the resolver's report (coupled mode: from the one QP), built on first access.
        method: ``"distributed"``, ``"coupled"``, or ``"fallback_distributed"`` (the
            stacked answer was rejected and the distributed rates, scaled by one common
            factor into every arm's box, were used instead).
        divergence: MRF divergence at the configurations the step's kinematics were
            evaluated at (None in separate mode).
        twist_mismatch: ``max_i |J_MRF,i qdot_i - J_MRF,1 qdot_1|_inf``, the closed-chain
            equality residual of the commanded rates, MRF twists in World axes
            [m/s, rad/s] (NaN in separate mode).
        failure: why the stacked QP answer was rejected (empty otherwise).
        reestimated: whether the MRF was re-estimated after this step.
    """

    q_cmd: tuple[np.ndarray, ...]
    qdot: tuple[np.ndarray, ...]
    solutions: Sequence[RateSolution]
    method: str
    divergence: Divergence | None
    twist_mismatch: float
    failure: str = ""
    reestimated: bool = False
