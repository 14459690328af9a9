"""Active-set polishing of a QP answer with box bounds and equalities.

Backends stop at their tolerance; on the active set they identify, one KKT solve gives the
exact optimum. The polished point is used only when it is provably at least as good.
"""

from __future__ import annotations

import numpy as np

from .problem import QPProblem


def polish_active_set(problem: QPProblem, x: np.ndarray, active_tol: float = 1e-7) -> np.ndarray:
    """Exact KKT solution on the active set guessed from ``x``, kept only if it is better.

    Fixed at their bound: variables within ``active_tol``. The free ones and the equality
    multipliers solve ``[P_ff A_f^T; A_f 0] (x_f, y) = (-(q_f + P_fa x_a), b - A_a x_a)``
    (least squares, as rank may drop). Accepted when inside the box, with multipliers of
    the right sign at the fixed variables, and residuals no larger than those of ``x``.
    """
    lb = np.full(problem.n, -np.inf) if problem.lb is None else problem.lb
    ub = np.full(problem.n, np.inf) if problem.ub is None else problem.ub
    at_lb = x <= lb + active_tol
    at_ub = (x >= ub - active_tol) & ~at_lb
    free = ~(at_lb | at_ub)
    out = np.where(at_lb, lb, np.where(at_ub, ub, x))
    A = np.zeros((0, problem.n)) if problem.A is None else problem.A
    b = np.zeros(0) if problem.b is None else problem.b
    nf, m = int(free.sum()), A.shape[0]
    if nf == 0:
        return x
    kkt = np.zeros((nf + m, nf + m))
    kkt[:nf, :nf] = problem.P[np.ix_(free, free)]
    kkt[:nf, nf:] = A[:, free].T
    kkt[nf:, :nf] = A[:, free]
    rhs = np.concatenate([-(problem.q[free] + problem.P[np.ix_(free, ~free)] @ out[~free]),
                          b - A[:, ~free] @ out[~free]])
    sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    out[free] = sol[:nf]
    span = np.maximum(1.0, np.abs(out))
    if np.any(out < lb - 1e-12 * span) or np.any(out > ub + 1e-12 * span):
        return x
    grad = problem.P @ out + problem.q + A.T @ sol[nf:]
    tol = 1e-9 * max(1.0, float(np.max(np.abs(problem.q))))
    if np.any(grad[at_lb] < -tol) or np.any(grad[at_ub] > tol) or np.any(np.abs(grad[free]) > tol):
        return x
    out = np.clip(out, lb, ub)
    old, new = problem.residuals(x), problem.residuals(out)
    return out if new[0] <= max(old[0], 1e-12) and new[1] <= max(old[1], 1e-12) else x
