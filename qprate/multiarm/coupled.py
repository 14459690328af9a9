"""The coupled cell: every arm in ONE rate QP, with the closed-chain consistency as equalities.

Variables ``x = (qdot_1, ..., qdot_n)`` (``sum nv_i``). Per arm ``i`` the cost and box are those
of the specification (:func:`qprate.qp.spec.rate_qp`) for its own Eq. 1 task, stacked
block-diagonally. In joint mode the MRF twist seen through every arm must be the same (the chain
closes through the rigid payload)::

    J_MRF,i qdot_i - J_MRF,1 qdot_1 = 0        i = 2..n   (6 rows each, World axes)

with ``J_MRF,i`` the Jacobian of arm ``i``'s MRF origin (the wrist Jacobian shifted by Eq. 1,
:func:`~qprate.multiarm.cell.mrf_jacobian`). When no bound is active each arm's own optimum
already satisfies the equalities, so the coupled solution equals the distributed one; when one
arm is held by a bound, the equalities make the others give up the same part of the twist, so the
chain stays consistent instead of being strained.

By default the compiled step solves this QP (DAQP takes the equality rows) and verifies it (box,
equality residual, KKT with the equality multipliers). A named backend
(``resolver=QPResolver(backend="proxqp_dense")``) solves the same problem built in Python, then
polishes it on its active set. A rejected answer falls back to the distributed reference rates
scaled by **one common factor** into every arm's box (one factor keeps the MRF twists equal); the
step result says so (``method="fallback_distributed"`` and ``failure``). In separate mode there
are no equalities and the arms' QPs are independent. See ``docs/qp.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import InvalidParameterError
from ..resolvers import QPResolver
from ..solvers import QPProblem
from .cell import Cell
from .distributed import CellControllerBase


class CoupledCellController(CellControllerBase):
    """Rate control of every arm of a cell by one coupled QP per step.

    Args:
        cell: the cell.
        dt: control period [s], > 0.
        q0: per arm, ``(nq_i,)`` start configuration inside its limits.
        resolver: the QP settings every arm uses (task weights, ``rho``, null-space weight,
            objectives, acceleration limits, backend); default ``QPResolver()`` (compiled).
        auto_reestimate: as for :class:`~qprate.multiarm.DistributedCellController`.

    Raises:
        CellSizeError / InvalidParameterError / JointLimitError / SolverUnavailableError:
            before anything is built.
    """

    method = "coupled"
    _coupled = True

    def __init__(self, cell: Cell, dt: float = 2e-3, q0: Sequence[np.ndarray] | None = None, *,
                 resolver: QPResolver | None = None, auto_reestimate: bool = False) -> None:
        super().__init__(cell, QPResolver() if resolver is None else resolver, dt, q0, auto_reestimate)

    @property
    def last_problem(self) -> QPProblem | None:
        """The last step's stacked QP (with the closed-chain rows in joint mode), copies; None before a step."""
        eng: Any = self._engines[0]
        if hasattr(eng, "last_problem") and eng.base[0] is None:
            return eng.last_problem()
        return getattr(eng, "general_problem", None)


def check_coupled_resolver(method: str, resolver: Any) -> None:
    """Raise before anything is built when the named controller cannot use ``resolver``."""
    if method != "coupled" or resolver == "qp":
        return
    if isinstance(resolver, str) or not callable(getattr(resolver, "build", None)):
        raise InvalidParameterError(
            f"method 'coupled' builds one QP from every arm's cost and box: resolver must be 'qp' or a "
            f"QPResolver; got {resolver!r}")
