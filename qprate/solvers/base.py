"""The interface every QP backend implements."""

from __future__ import annotations

import abc
import dataclasses

import numpy as np

from .problem import QPProblem
from .solution import Solution, SolverStatus


class QPBackend(abc.ABC):
    """A QP solver that takes a :class:`QPProblem` and returns a :class:`Solution`.

    Backends may keep solver objects between calls (set up once per problem size,
    then updated and warm-started); :meth:`reset` drops that state.
    """

    #: Registry name of the backend.
    name: str = ""

    @abc.abstractmethod
    def solve(self, problem: QPProblem, initial_guess: np.ndarray | None = None) -> Solution:
        """Solve ``problem``; never raises for numerical failure, reports it in the status."""

    @property
    def iteration_cap(self) -> int | None:
        """Most iterations one :meth:`solve` can take, as the backend counts them (None: the solver's own cap)."""
        return None

    def reset(self) -> None:  # noqa: B027 - optional hook, stateless backends keep nothing
        """Forget any warm-start state."""

    @staticmethod
    def _trivially_infeasible(problem: QPProblem) -> Solution | None:
        """A failure solution when the box is empty (lb > ub), which some solvers miss."""
        if problem.lb is not None and problem.ub is not None and np.any(problem.lb > problem.ub):
            return Solution.failure(
                problem.n, SolverStatus.PRIMAL_INFEASIBLE, "", "box bounds with lb > ub"
            )
        return None


#: A QP whose largest cost entry ``max(|P|, |q|)`` exceeds this is solved with its cost divided by it.
COST_SCALE_LIMIT = 1e6


def checked_solve(backend: QPBackend, problem: QPProblem, verify_tol: float) -> tuple[Solution, bool, str]:
    """Solve ``problem`` only if its data are in range, normalised, and verify the answer.

    Returns:
        The backend's solution (a failure naming the reason for a QP out of range), whether it
        was accepted by :func:`~qprate.solvers.verify`, and why not.
    """
    from .._checks import qp_out_of_range
    from .verify import verify

    out_of_range = qp_out_of_range(problem.P, problem.q, problem.A, problem.lb, problem.ub)
    if out_of_range:  # no backend sees a QP that is not finite
        return Solution.failure(problem.n, SolverStatus.ERROR, str(getattr(backend, "name", "")), out_of_range), \
            False, out_of_range
    sol = solve_normalised(backend, problem)
    verdict = verify(problem, sol, verify_tol)
    return sol, verdict.ok, verdict.reason


def solve_normalised(backend: QPBackend, problem: QPProblem, limit: float = COST_SCALE_LIMIT) -> Solution:
    """``backend.solve(problem)``, with the cost ``(P, q)`` divided by ``s = max(|P|, |q|)`` when ``s > limit``.

    Dividing the cost by ``s > 0`` keeps the minimiser; it keeps a solver's absolute
    tolerances meaningful for an enormous (but finite) command, where the multipliers are of
    the size of ``q`` and could never meet an absolute dual tolerance (ProxQP then iterates to
    its cap). The returned multipliers are scaled back to ``problem``; problems with
    ``s <= limit`` (every ordinary control step) are solved as they are.
    """
    s = max(float(np.max(np.abs(problem.P))) if problem.P.size else 0.0,
            float(np.max(np.abs(problem.q))) if problem.q.size else 0.0)
    if not s > limit or not np.isfinite(s):
        return backend.solve(problem)
    sol = backend.solve(dataclasses.replace(problem, P=problem.P / s, q=problem.q / s))
    for attr in ("y", "z", "z_box"):
        value = getattr(sol, attr, None)
        if value is not None:
            setattr(sol, attr, value * s)
    return sol
