"""The per-step rate QP, specified once (``docs/qp.md``): the oracle of the compiled step.

Everything a control step solves is written here in plain NumPy: the conditioning of the task
Jacobian and its exact null-space projector, the QP of one arm, the closed-chain rows of a
coupled cell, the reference mode's rates (the paper's Eq. 2 / Eq. 7) and the scaling of rates
into a box. The compiled implementation (:mod:`qprate.qp.compiled`, C in ``qprate/_native``)
computes the same quantities; the tests hold it to these functions, and the named backends
(ProxQP, OSQP, ``qpsolvers:NAME``, ``casadi:NAME``) solve the problems built here.

Per arm, with task Jacobian ``J`` ``(6, nv)`` and wrist twist ``X`` ``(6,)`` in the task axes
(Eq. 1 applied, :meth:`qprate.Arm.task`), per-axis weights ``W``, joint-rate metric ``M = L L^T``
(identity unless a :class:`~qprate.objectives.JointRateEnergy` is given), ``B = J L^-T`` with
SVD ``U S V^T`` and ``V_k`` its right singular vectors kept by the rank rule
(``s > max(6, nv) eps s_max``)::

    P_B = V_k^T V_k,    N = I - L^-T P_B L^T     (exact null-space projector, never I - J^+ J)
    lambda^2 = threshold^2 - sigma_min^2  inside the singular neighbourhood, else 0

    minimize  1/2 |J qdot - X|_W^2 + 1/2 lambda^2 |(I - N) qdot|_M^2
            + 1/2 mu |N (qdot - z)|_M^2 + 1/2 rho |qdot|^2
    subject to lb <= qdot <= ub                  (qprate.limits.JointBounds.box)

In qpsolvers' convention (identity metric): ``P = J^T W J + (lambda^2 - mu) P_B + (mu + rho) I``,
``q = -J^T W X - mu (z - P_B z)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..solvers import QPProblem
from .result import Path

_EPS = float(np.finfo(float).eps)


@dataclass(frozen=True)
class TaskAnalysis:
    """Conditioning of a task Jacobian and its null-space projector.

    Attributes:
        sigma_min: smallest singular value of ``J L^-T`` (0 for fewer joints than task rows).
        singular: ``sigma_min < threshold``.
        damping: ``lambda^2`` [same units as ``sigma^2``] (0 outside the singular neighbourhood).
        kept: singular values kept by the rank rule.
        pinv: ``(nv, 6)`` exact weighted pseudoinverse ``J_M^+ = L^-T B^+`` over the kept values.
        nullspace: ``(nv, nv)`` projector ``N = I - L^-T V_k^T V_k L^T``.
        metric: ``(nv, nv)`` metric ``M``, or None for the identity.
        linv_t: ``L^-T``, or None for the identity.
        svd: ``(U, s, V^T)`` of ``J L^-T`` (reduced).
    """

    sigma_min: float
    singular: bool
    damping: float
    kept: int
    pinv: np.ndarray
    nullspace: np.ndarray
    metric: np.ndarray | None
    linv_t: np.ndarray | None
    svd: tuple[np.ndarray, np.ndarray, np.ndarray]


def analyse(jac: np.ndarray, threshold: float, metric: np.ndarray | None = None) -> TaskAnalysis:
    """Conditioning of ``jac`` (``(6, nv)``) with the exact SVD null-space projector.

    Args:
        jac: task Jacobian in the task axes [m/s or rad/s per joint rate].
        threshold: singular-neighbourhood threshold on ``sigma_min``, > 0.
        metric: ``(nv, nv)`` symmetric positive definite joint-rate metric, or None.
    """
    linv_t = None if metric is None else np.linalg.inv(np.linalg.cholesky(metric)).T
    b = jac if linv_t is None else jac @ linv_t
    u, s, vt = np.linalg.svd(b, full_matrices=False)
    m, n = jac.shape
    sigma_min = float(s[-1]) if m <= n else 0.0
    keep = s > max(m, n) * _EPS * max(float(s[0]), 1e-300)
    vk = vt[keep]
    pinv_b = vk.T @ (u[:, keep] / s[keep]).T
    pinv = pinv_b if linv_t is None else linv_t @ pinv_b
    proj_b = vk.T @ vk
    if linv_t is None:
        nullspace = np.eye(n) - proj_b
    else:
        nullspace = np.eye(n) - linv_t @ proj_b @ np.linalg.inv(linv_t)
    singular = sigma_min < threshold
    damping = threshold * threshold - sigma_min * sigma_min if singular else 0.0
    return TaskAnalysis(sigma_min, singular, damping, int(np.count_nonzero(keep)), pinv, nullspace, metric,
                        linv_t, (u, s, vt))


def rate_qp(jac: np.ndarray, target: np.ndarray, lb: np.ndarray, ub: np.ndarray, z: np.ndarray | None, *,
            weights: np.ndarray, rho: float, mu: float, threshold: float,
            metric: np.ndarray | None = None) -> tuple[QPProblem, TaskAnalysis]:
    """One arm's rate QP in ``P q lb ub`` form, and the analysis it was built from.

    Args:
        jac: ``(6, nv)`` task Jacobian in the task axes.
        target: ``(6,)`` wrist twist ``X`` in the task axes [m/s, rad/s].
        lb: ``(nv,)`` lower joint-rate bounds [rad/s or m/s].
        ub: ``(nv,)`` upper joint-rate bounds [rad/s or m/s].
        z: ``(nv,)`` Eq. 7 objective direction ``sum c grad H``, or None.
        weights: ``(6,)`` per-axis task weights ``W`` >= 0.
        rho: joint-rate damping >= 0.
        mu: null-space weight > 0.
        threshold: singular-neighbourhood threshold, as :func:`analyse`.
        metric: joint-rate metric, or None for the identity.
    """
    info = analyse(jac, threshold, metric)
    nv = jac.shape[1]
    wj = weights[:, None] * jac
    hess = jac.T @ wj
    grad = -(wj.T @ target)
    null = info.nullspace
    rng = np.eye(nv) - null
    mn = null if metric is None else metric @ null
    mr = rng if metric is None else metric @ rng
    if info.damping:
        hess = hess + info.damping * (rng.T @ mr)
    hess = hess + mu * (null.T @ mn)
    if z is not None and np.any(z):
        grad = grad - mu * (null.T @ (mn @ z))
    if rho:
        hess = hess + rho * np.eye(nv)
    hess = 0.5 * (hess + hess.T)
    return QPProblem(hess, grad, lb=np.array(lb, dtype=float), ub=np.array(ub, dtype=float)), info


def reference_rates(jac: np.ndarray, target: np.ndarray, z: np.ndarray | None, threshold: float,
                    metric: np.ndarray | None = None) -> tuple[np.ndarray, Path, TaskAnalysis]:
    """The paper's rates before velocity scaling: Eq. 2 (LU), Eq. 7 (pseudoinverse) or damped SVD.

    Square and proven outside the singular neighbourhood: Gaussian elimination; redundant: the
    exact pseudoinverse; inside the neighbourhood: ``sum s_i / (s_i^2 + lambda^2) (u_i . X) v_i``;
    then the null-space term ``N z``.
    """
    info = analyse(jac, threshold, metric)
    n, m = jac.shape[1], jac.shape[0]
    if info.singular:
        path = Path.SVD
        u, s, vt = info.svd
        qdot = vt.T @ ((s / (s * s + info.damping)) * (u.T @ target))
        if info.linv_t is not None:
            qdot = info.linv_t @ qdot
    elif n == m and metric is None:
        path = Path.LU
        qdot = np.linalg.solve(jac, target)
    else:
        path = Path.PINV
        qdot = info.pinv @ target
    if z is not None and np.any(z):
        qdot = qdot + info.nullspace @ z
    return qdot, path, info


def task_error(jac: np.ndarray, qdot: np.ndarray, target: np.ndarray) -> float:
    """``|J qdot - X|`` [mixed m/s, rad/s], without overflow for an enormous command (``math.hypot``)."""
    with np.errstate(over="ignore", invalid="ignore"):
        residual = jac @ qdot - target
    return float(math.hypot(*residual.tolist()))


def active_bounds(qdot: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(at_lower, at_upper)``: joints whose rate is at a bound of the box, to ``1e-9`` relative (as the kernel)."""
    tol = 1e-9 * np.maximum(1.0, np.abs(lb))
    return qdot <= lb + tol, qdot >= ub - np.maximum(tol, 1e-9 * np.abs(ub))


def velocity_scaled(qdot: np.ndarray, v_max: np.ndarray) -> tuple[np.ndarray, float]:
    """The reference mode's uniform scaling into the velocity limits: ``(s qdot, s)``, ``s <= 1``.

    A non-finite ``qdot`` (a finite but enormous command) gives zero rate and ``s = 0``.
    """
    if not np.all(np.isfinite(qdot)):
        return np.zeros_like(qdot), 0.0
    ratio = float(np.max(np.abs(qdot) / v_max)) if qdot.size else 0.0
    if not np.isfinite(ratio):
        return np.zeros_like(qdot), 0.0
    s = 1.0 if ratio <= 1.0 else 1.0 / ratio
    return qdot * s, s


def scale_into_box(qdot: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, float]:
    """Largest ``s`` in [0, 1] with ``lb <= s qdot <= ub`` (direction kept), else clip.

    Returns ``(rates, s)``; ``s`` is NaN when the box excludes zero (a joint recovering from
    outside its limits), where the rates are clipped instead, and 0 for non-finite rates.
    """
    if not np.all(np.isfinite(qdot)):
        return np.clip(np.zeros_like(qdot), lb, ub), 0.0
    if np.all(lb <= 0.0) and np.all(ub >= 0.0):
        with np.errstate(divide="ignore", invalid="ignore"):
            lim = np.where(qdot > 0, ub / qdot, np.where(qdot < 0, lb / qdot, np.inf))
        s = float(min(1.0, np.min(lim))) if qdot.size else 1.0
        return np.clip(s * qdot, lb, ub), s
    return np.clip(qdot, lb, ub), float("nan")


def mrf_shift(r_world: np.ndarray) -> np.ndarray:
    """``(6, 6)`` map of a wrist twist to the MRF twist (World axes), ``v_M = v_W - r x w_W``.

    Args:
        r_world: ``(3,)`` wrist origin -> MRF origin in World axes [m].
    """
    shift = np.eye(6)
    rx = np.array([[0.0, -r_world[2], r_world[1]], [r_world[2], 0.0, -r_world[0]], [-r_world[1], r_world[0], 0.0]])
    shift[:3, 3:] = -rx
    return shift


def closed_chain_rows(mrf_jacobians: Sequence[np.ndarray]) -> np.ndarray:
    """The coupled cell's equalities ``J_MRF,i qdot_i - J_MRF,0 qdot_0 = 0`` as ``(6 (n - 1), sum nv_i)``.

    Args:
        mrf_jacobians: per arm, the ``(6, nv_i)`` Jacobian of its MRF origin in World axes.
    """
    sizes = [j.shape[1] for j in mrf_jacobians]
    off = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    n = len(mrf_jacobians)
    a = np.zeros((6 * (n - 1), int(off[-1])))
    for i in range(1, n):
        a[6 * (i - 1):6 * i, off[0]:off[1]] = -mrf_jacobians[0]
        a[6 * (i - 1):6 * i, off[i]:off[i + 1]] = mrf_jacobians[i]
    return a


def stacked_qp(blocks: Sequence[QPProblem], equalities: np.ndarray | None = None) -> QPProblem:
    """Per-arm QPs stacked block-diagonally, with optional equality rows ``A x = 0``."""
    sizes = [b.P.shape[0] for b in blocks]
    n = int(sum(sizes))
    hess = np.zeros((n, n))
    o = 0
    for b, m in zip(blocks, sizes, strict=True):
        hess[o:o + m, o:o + m] = b.P
        o += m
    grad = np.concatenate([b.q for b in blocks])
    lb = np.concatenate([b.lb for b in blocks])  # type: ignore[misc]
    ub = np.concatenate([b.ub for b in blocks])  # type: ignore[misc]
    if equalities is None or equalities.shape[0] == 0:
        return QPProblem(hess, grad, lb=lb, ub=ub)
    return QPProblem(hess, grad, A=equalities, b=np.zeros(equalities.shape[0]), lb=lb, ub=ub)
