"""OSQP through its native (1.x) Python API: set up once per sparsity pattern, then updated.

OSQP has no separate box: the bounds ``lb <= x <= ub`` are extra identity rows of its
constraint matrix, after the inequality rows ``G`` (``-inf <= G x <= h``) and the
equality rows ``A`` (``b <= A x <= b``). The matrices are stored with a fixed pattern
(every entry of the upper triangle of ``P`` and of ``G``/``A``, zeros included), so
every problem of the same size reuses the solver object: only the values are updated
(``update(q=, l=, u=, Px=, Ax=)``) and the solve is warm-started from the previous one.

Settings are chosen for accuracy: at OSQP's defaults (``eps_abs = eps_rel = 1e-3``, no
polishing) its answers on the shipped problem sets are more than 1e-3 away from the
exact solution on most steps. With ``eps_abs = 1e-10``, ``eps_rel = 0`` and polishing
they agree to about 1e-9. An answer whose KKT conditions still fail is reported as
INACCURATE, never SOLVED.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from .._checks import iteration_cap
from .base import QPBackend
from .optimality import kkt_check, polish_box
from .problem import QPProblem
from .solution import Solution, SolverStatus

#: Default settings (OSQP 1.x names).
DEFAULT_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-10,
    "eps_rel": 0.0,
    "polishing": True,
    "polish_refine_iter": 10,
    "max_iter": 200_000,
    "warm_starting": True,
    "verbose": False,
}

_S = osqp.SolverStatus
_STATUS = {
    _S.OSQP_SOLVED: SolverStatus.SOLVED,
    _S.OSQP_SOLVED_INACCURATE: SolverStatus.INACCURATE,
    _S.OSQP_PRIMAL_INFEASIBLE: SolverStatus.PRIMAL_INFEASIBLE,
    _S.OSQP_PRIMAL_INFEASIBLE_INACCURATE: SolverStatus.PRIMAL_INFEASIBLE,
    _S.OSQP_DUAL_INFEASIBLE: SolverStatus.DUAL_INFEASIBLE,
    _S.OSQP_DUAL_INFEASIBLE_INACCURATE: SolverStatus.DUAL_INFEASIBLE,
    _S.OSQP_MAX_ITER_REACHED: SolverStatus.MAX_ITER,
    _S.OSQP_TIME_LIMIT_REACHED: SolverStatus.MAX_ITER,
}


@contextlib.contextmanager
def quiet_stdout(enabled: bool = True) -> Iterator[None]:
    """Silence the C-level standard output (OSQP prints "Polishing not needed" even when not verbose)."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def constraint_rows(problem: QPProblem, box_rows: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The general constraints as ``l <= C x <= u``: rows ``[G; A]`` then, if asked, ``I``.

    Returns:
        ``C`` of shape ``(n_in + n_eq [+ n], n)``, and ``l``, ``u`` (``+-inf`` where unbounded).
    """
    n = problem.n
    rows, lo, hi = [], [], []
    if problem.G is not None and problem.h is not None:
        rows.append(problem.G)
        lo.append(np.full(problem.n_in, -np.inf))
        hi.append(problem.h)
    if problem.A is not None and problem.b is not None:
        rows.append(problem.A)
        lo.append(problem.b)
        hi.append(problem.b)
    if box_rows:
        rows.append(np.eye(n))
        lo.append(np.full(n, -np.inf) if problem.lb is None else problem.lb)
        hi.append(np.full(n, np.inf) if problem.ub is None else problem.ub)
    if not rows:
        return np.zeros((0, n)), np.zeros(0), np.zeros(0)
    return np.vstack(rows), np.concatenate(lo), np.concatenate(hi)


def split_multipliers(problem: QPProblem, y_rows: np.ndarray, box_rows: bool) -> dict[str, np.ndarray | None]:
    """Cut multipliers of :func:`constraint_rows` into ``z`` (G), ``y`` (A) and ``z_box``."""
    m, p = problem.n_in, problem.n_eq
    return {
        "z": y_rows[:m] if m else None,
        "y": y_rows[m:m + p] if p else None,
        "z_box": y_rows[m + p:m + p + problem.n] if box_rows else None,
    }


def _dense_pattern(rows: int, cols: int, upper: bool) -> sp.csc_matrix:
    """A csc matrix of ones over every entry (or the upper triangle), explicit zeros kept later."""
    mask = np.triu(np.ones((rows, cols))) if upper else np.ones((rows, cols))
    return sp.csc_matrix(mask)


class OSQPNative(QPBackend):
    """OSQP (native API), set up once per problem size and warm-started.

    Args:
        settings: OSQP settings merged over :data:`DEFAULT_SETTINGS`.
        warm_start: keep the solver between calls (update + warm start) rather than
            setting it up again for every problem.
    """

    name = "osqp"

    def __init__(self, settings: dict[str, Any] | None = None, warm_start: bool = True) -> None:
        self.settings = {**DEFAULT_SETTINGS, **(settings or {})}
        self.settings["max_iter"] = iteration_cap(self.settings["max_iter"], "settings['max_iter']")
        self.warm_start = warm_start
        self._solver: osqp.OSQP | None = None
        self._key: tuple[int, int, int] | None = None
        self._p_idx: tuple[np.ndarray, np.ndarray] | None = None
        self._a_idx: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def iteration_cap(self) -> int:
        """Most ADMM iterations one solve can take (the ``max_iter`` setting, default 200 000)."""
        return int(self.settings["max_iter"])

    def reset(self) -> None:
        """Drop the solver object; the next solve sets a new one up."""
        self._solver, self._key = None, None

    def _values(self, problem: QPProblem, c_mat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        assert self._p_idx is not None and self._a_idx is not None
        return problem.P[self._p_idx], c_mat[self._a_idx]

    def solve(self, problem: QPProblem, initial_guess: np.ndarray | None = None) -> Solution:
        """Solve ``problem`` (see :class:`QPBackend`)."""
        n = problem.n
        bad = self._trivially_infeasible(problem)
        if bad is not None:
            bad.backend = self.name
            return bad
        t0 = time.perf_counter()
        c_mat, lo, hi = constraint_rows(problem, box_rows=True)
        inf = 1e30
        lo, hi = np.maximum(lo, -inf), np.minimum(hi, inf)
        key = (n, problem.n_in, problem.n_eq)
        try:
            if self._solver is None or self._key != key or not self.warm_start:
                p_pat = _dense_pattern(n, n, upper=True)
                a_pat = _dense_pattern(c_mat.shape[0], n, upper=False)
                # csc data order: column-major over the stored entries
                self._p_idx = (p_pat.indices.copy(), np.repeat(np.arange(n), np.diff(p_pat.indptr)))
                self._a_idx = (a_pat.indices.copy(), np.repeat(np.arange(n), np.diff(a_pat.indptr)))
                px, ax = self._values(problem, c_mat)
                p_mat = sp.csc_matrix((px, p_pat.indices, p_pat.indptr), shape=(n, n))
                a_mat = sp.csc_matrix((ax, a_pat.indices, a_pat.indptr), shape=c_mat.shape)
                solver = osqp.OSQP()
                solver.setup(P=p_mat, q=problem.q, A=a_mat, l=lo, u=hi, **self.settings)
                self._solver, self._key = solver, key
            else:
                px, ax = self._values(problem, c_mat)
                self._solver.update(q=problem.q, l=lo, u=hi, Px=px, Ax=ax)
            if initial_guess is not None:
                self._solver.warm_start(x=np.asarray(initial_guess, dtype=float))
            with quiet_stdout(bool(self.settings.get("polishing"))):
                res = self._solver.solve()
        except Exception as exc:  # OSQP raises ValueError on bad data (e.g. non-convex P)
            self.reset()
            return Solution.failure(n, SolverStatus.ERROR, self.name, f"{type(exc).__name__}: {exc}",
                                    time.perf_counter() - t0)
        status = _STATUS.get(res.info.status_val, SolverStatus.ERROR)
        x = np.asarray(res.x, dtype=float)
        sol = Solution(status=status, x=x if status.ok else np.full(n, np.nan),
                       **split_multipliers(problem, np.asarray(res.y, dtype=float), True),
                       primal_residual=float(res.info.prim_res), dual_residual=float(res.info.dua_res)
                       if hasattr(res.info, "dua_res") else float(res.info.dual_res),
                       duality_gap=float(res.info.duality_gap), iterations=int(res.info.iter),
                       backend=self.name)
        if status.ok:
            polished = polish_box(problem, sol.x)
            if polished is not None:
                sol.x = polished
        kkt_check(problem, sol)
        if not sol.status.ok:
            sol.message = sol.message or f"OSQP status {res.info.status}"
            self.reset()  # do not warm-start from a failed iterate
        sol.solve_time = time.perf_counter() - t0
        return sol
