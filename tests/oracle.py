"""The tests' oracle: an exact solve of a strictly convex box (and equality) QP, and its KKT check.

Shared by the tests of the compiled step (``tests/test_compiled.py``) and of exactness
(``tests/test_exactness.py``), and a locator for example-robot-data's model files.
"""

from __future__ import annotations

import importlib.metadata
from pathlib import Path as FilePath

import numpy as np
import qpsolvers

from qprate.solvers import QPProblem


def erd_file(relative: str) -> FilePath:
    """A file shipped by the example-robot-data package, by the end of its path."""
    dist = importlib.metadata.distribution("example-robot-data")
    for f in dist.files or ():
        if str(f).replace("\\", "/").endswith(relative):
            return FilePath(str(dist.locate_file(f)))
    raise FileNotFoundError(relative)


def kkt_violation(problem: QPProblem, x: np.ndarray, y: np.ndarray | None = None) -> float:
    """Largest violation of the box, the equalities and the KKT sign conditions at ``x``.

    ``y`` are the equality multipliers (least squares from the free joints when None).
    """
    lb, ub = problem.lb, problem.ub
    assert lb is not None and ub is not None
    r = problem.P @ x + problem.q
    if problem.A is not None and problem.A.shape[0]:
        free = (x > lb + 1e-9 * np.maximum(1, np.abs(lb))) & (x < ub - 1e-9 * np.maximum(1, np.abs(ub)))
        if y is None:
            y = np.linalg.lstsq(problem.A[:, free].T, -r[free], rcond=None)[0]
        r = r + problem.A.T @ y
    at_lb = x <= lb + 1e-12 * np.maximum(1, np.abs(lb))
    at_ub = x >= ub - 1e-12 * np.maximum(1, np.abs(ub))
    stat = np.where(at_lb & at_ub, 0.0, np.where(at_lb, np.maximum(-r, 0), np.where(at_ub, np.maximum(r, 0),
                                                                                    np.abs(r))))
    box = np.maximum(np.maximum(lb - x, x - ub), 0.0)
    eq = np.abs(problem.A @ x - problem.b) if problem.A is not None and problem.A.shape[0] else np.zeros(1)
    return float(max(np.max(stat), np.max(box), np.max(eq)))


def exact_solve(problem: QPProblem) -> np.ndarray:
    """The exact minimiser of a strictly convex box (and equality) QP.

    quadprog's active set, then the KKT system of that active set solved directly and checked
    (feasible, multipliers of the right sign); the checked point is returned.
    """
    lb, ub = problem.lb, problem.ub
    assert lb is not None and ub is not None
    A = problem.A if problem.A is not None and problem.A.shape[0] else None
    x0 = qpsolvers.solve_qp(problem.P, problem.q, A=A, b=None if A is None else np.zeros(A.shape[0]), lb=lb, ub=ub,
                            solver="quadprog")
    assert x0 is not None, "quadprog found no solution"
    n = problem.n
    scale = max(1.0, float(np.max(np.abs(problem.q))))
    best, best_v = x0, kkt_violation(problem, x0)
    for act_tol in (1e-12, 1e-10, 1e-8):
        lo = x0 <= lb + act_tol * np.maximum(1, np.abs(lb))
        hi = (x0 >= ub - act_tol * np.maximum(1, np.abs(ub))) & ~lo
        fixed = lo | hi
        free = ~fixed
        x = np.where(lo, lb, np.where(hi, ub, 0.0))
        m = 0 if A is None else A.shape[0]
        nf = int(free.sum())
        kkt = np.zeros((nf + m, nf + m))
        kkt[:nf, :nf] = problem.P[np.ix_(free, free)]
        rhs = np.zeros(nf + m)
        rhs[:nf] = -problem.q[free] - problem.P[np.ix_(free, fixed)] @ x[fixed]
        if A is not None:
            kkt[:nf, nf:] = A[:, free].T
            kkt[nf:, :nf] = A[:, free]
            rhs[nf:] = -A[:, fixed] @ x[fixed]
        sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0] if A is not None else np.linalg.solve(kkt, rhs)
        x[free] = sol[:nf]
        v = kkt_violation(problem, x, None if A is None else sol[nf:])
        if v < best_v:
            best, best_v = x, v
    assert best.shape == (n,)
    assert best_v <= 1e-9 * scale, f"oracle not optimal: KKT violation {best_v:.2e}"
    return best
