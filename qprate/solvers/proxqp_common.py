"""What the dense and sparse ProxQP backends share: settings, status map, and the accept/re-solve flow.

proxsuite 0.8 needs two safeguards before its answers can be compared with an exact
active-set solver:

* at its default ``eps_abs`` (1e-5) it reports SOLVED far from the optimum, so both
  backends run at ``eps_abs = 1e-10`` with the duality-gap check on;
* warm-started, it can return the previous answer after 0 iterations, marked SOLVED, when
  only the bounds changed. Every warm-started answer is checked for KKT optimality
  (:func:`~qprate.solvers.optimality.stationarity_violation`) against the current problem
  and, if it fails, solved again from a cold start.

Box-constrained answers are then polished on their active set
(:func:`~qprate.solvers.optimality.polish_box`), and any answer still failing the KKT check
is downgraded to INACCURATE (:func:`~qprate.solvers.optimality.kkt_check`), so neither
backend reports SOLVED with a wrong answer. The warm-start option is set before ``init``:
setting it afterwards crashes proxsuite 0.8.
"""

from __future__ import annotations

import abc
import time
from typing import Any

import numpy as np
from proxsuite import proxqp

from .._checks import iteration_cap
from .base import QPBackend
from .optimality import kkt_check, polish_box, stationarity_violation
from .problem import QPProblem
from .solution import Solution, SolverStatus

INF = 1e20  # proxsuite's representation of an absent bound
STATUS = {
    proxqp.QPSolverOutput.PROXQP_SOLVED: SolverStatus.SOLVED,
    proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: SolverStatus.MAX_ITER,
    proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: SolverStatus.PRIMAL_INFEASIBLE,
    proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: SolverStatus.DUAL_INFEASIBLE,
    proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: SolverStatus.INACCURATE,
    proxqp.QPSolverOutput.PROXQP_NOT_RUN: SolverStatus.ERROR,
}


class ProxQPBackend(QPBackend):
    """Common part of :class:`~qprate.solvers.ProxQPDense` and :class:`~qprate.solvers.ProxQPSparse`.

    Args:
        eps_abs: absolute primal/dual residual and duality-gap tolerance (default 1e-10).
        max_iter: cap on ProxQP's outer (proximal) iterations per solve, in ``[1, 10^6]``.
        max_iter_in: cap on its inner iterations per outer iteration, in ``[1, 10^6]``.
        warm_start: warm-start each solve from the previous result.
        polish: polish box-constrained answers on their active set.

    ProxQP counts every inner iteration in ``info.iter`` (reported as
    :attr:`~qprate.solvers.Solution.iterations`); one solve takes at most
    :attr:`iteration_cap` ``= max_iter (max_iter_in + 1)`` of them and a step at most two solves
    (a warm-started answer that is not optimal is solved again cold). The defaults (300 and
    200) are ten times what the slowest recorded control step needed (513 outer and 1525 inner
    iterations in all); ProxQP's own defaults (10^4 and 1500) allow 1.5e7 iterations, tens of
    seconds per step.

    Raises:
        InvalidParameterError: a cap that is not an integer in ``[1, 10^6]``.
    """

    def __init__(self, eps_abs: float = 1e-10, max_iter: int = 300, warm_start: bool = True,
                 polish: bool = True, max_iter_in: int = 200) -> None:
        self.eps_abs = eps_abs
        self.max_iter = iteration_cap(max_iter, "max_iter")
        self.max_iter_in = iteration_cap(max_iter_in, "max_iter_in")
        self.warm_start = warm_start
        self.polish = polish
        self._qp: Any = None
        self._dims: tuple[int, int, int] | None = None

    @property
    def iteration_cap(self) -> int:
        """Most iterations (as ProxQP counts them, inner ones) one solve can take."""
        return self.max_iter * (self.max_iter_in + 1)

    def reset(self) -> None:
        """Drop the solver object; the next solve sets a new one up."""
        self._qp, self._dims = None, None

    def _configure(self, qp: Any, warm: bool) -> Any:
        """Apply the accurate settings to a new proxsuite solver object (before ``init``)."""
        qp.settings.eps_abs = self.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.max_iter = self.max_iter
        qp.settings.max_iter_in = self.max_iter_in
        qp.settings.check_duality_gap = True
        qp.settings.eps_duality_gap_abs = self.eps_abs
        qp.settings.eps_duality_gap_rel = 0.0
        qp.settings.verbose = False
        if warm:
            qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        return qp

    @abc.abstractmethod
    def _solve_once(self, problem: QPProblem, initial_guess: np.ndarray | None, cold: bool) -> Solution:
        """One proxsuite solve (setting the solver up when the size changed)."""

    def solve(self, problem: QPProblem, initial_guess: np.ndarray | None = None) -> Solution:
        """Solve ``problem`` (see :class:`QPBackend` and the module docstring)."""
        bad = self._trivially_infeasible(problem)
        if bad is not None:
            bad.backend = self.name
            return bad
        t0 = time.perf_counter()
        warm = self.warm_start and self._qp is not None
        sol = self._solve_once(problem, initial_guess, False)
        if warm and sol.status.ok:
            tol = 1e-9 * max(1.0, float(np.max(np.abs(problem.q))))
            if stationarity_violation(problem, sol) > tol:  # stale or loose warm-started answer
                self.reset()
                retry = self._solve_once(problem, initial_guess, True)
                self.reset()  # the next problem sets up a warm-starting solver again
                retry.iterations += sol.iterations
                retry.message = "warm-started answer was not optimal; solved again cold"
                sol = retry
        if self.polish and sol.status.ok:
            polished = polish_box(problem, sol.x)
            if polished is not None:
                sol.x = polished
        kkt_check(problem, sol)
        if not sol.status.ok:
            self.reset()  # do not warm-start from a failed iterate
        sol.solve_time = time.perf_counter() - t0
        return sol

    def _solution(self, problem: QPProblem, n_rows: int) -> Solution:
        """The normalised :class:`Solution` of the last proxsuite solve (``n_rows`` inequality rows)."""
        n = problem.n
        res = self._qp.results
        status = STATUS.get(res.info.status, SolverStatus.ERROR)
        x = np.array(res.x)
        z_all = np.array(res.z)
        m = problem.n_in
        sol = Solution(
            status=status,
            x=x if status.ok and np.all(np.isfinite(x)) else np.full(n, np.nan),
            y=np.array(res.y) if problem.n_eq else None,
            z=z_all[:m] if m else None,
            z_box=z_all[m:m + n] if z_all.shape[0] >= m + n else None,
            primal_residual=float(res.info.pri_res),
            dual_residual=float(res.info.dua_res),
            duality_gap=float(res.info.duality_gap),
            iterations=int(res.info.iter),
            backend=self.name,
        )
        if not status.ok:
            sol.message = f"proxsuite status {res.info.status}"
        return sol
