"""Direction-preserving resolver: the largest uniform scaling of the command that is exactly feasible.

For a task ``J qdot = X`` (``J`` the ``(6, nv)`` task Jacobian, ``X`` the ``(6,)`` commanded
wrist twist in the task's coordinates [m/s, rad/s]) and the joint-rate box
``lb <= qdot <= ub`` of :class:`~qprate.limits.JointBounds` (position, velocity and optional
acceleration bounds over one period), :class:`ScaledResolver` solves, lexicographically,

    1. s* = max s   subject to   J qdot = s X,   lb <= qdot <= ub,   0 <= s <= 1
    2. qdot* = argmin |qdot|^2   subject to   J qdot = s* X,   lb <= qdot <= ub

so the resolved twist ``J qdot*`` is exactly parallel to the command (``s* X``) and as large
as the box allows; ``s*`` is reported as :attr:`~qprate.resolvers.RateSolution.scaling`.

With ``J = U S V^T`` of rank ``r``, ``qdot = s p + N z`` where ``p = J^+ X`` and the columns of
``N`` span the null space of ``J`` (``nv - r`` of them). Stage 1 is a linear programme in
``(s, z)``: solved in closed form when ``nv = r`` (square arm: an interval of ``s``), by
exact vertex enumeration of the 2-D polygon when ``nv - r = 1`` (a 7-dof arm), and by
:func:`scipy.optimize.linprog` otherwise. Stage 2 is the projection of ``0`` onto an
interval (``nv - r = 1``) or a small QP.

Conventions and limits:

* A command with a component outside the range of ``J`` (``|(I - U_r U_r^T) X| > range_tol |X|``,
  the arm at an exact singularity) can only be met with ``s = 0``.
* Near (not at) a singularity ``p`` is large and ``s*`` small: the arm slows down along the
  commanded direction rather than deviate from it (no damping in this resolver).
* Eq. 7 null-space objectives are not used (stage 2 picks the least-norm rates).
* When even ``s = 0`` is infeasible (commanded angles outside the position limits, where
  the box excludes zero rate and the null space cannot supply the recovery), the step is
  resolved by the ``recovery`` resolver (a :class:`~qprate.resolvers.QPResolver`), and
  :attr:`~qprate.resolvers.RateSolution.failure` says so; its ``scaling`` is NaN.
"""

from __future__ import annotations

import time
import weakref

import numpy as np
from scipy.optimize import linprog

from .._checks import acceleration_limits as checked_acceleration
from .._checks import check_acceleration_length, ranged_scalar
from ..arm import Arm, TwistTask
from ..errors import InvalidParameterError
from ..limits import BoundsReport, JointBounds
from ..qp import spec
from ..qp.result import Path, RateSolution
from .qp import QPResolver

_EPS = float(np.finfo(float).eps)


class ScaledResolver:
    """Largest ``s`` in [0, 1] with ``J qdot = s X`` inside the joint-rate box (see the module doc).

    A general-path resolver: controllers run it through :class:`~qprate.qp.engine.StepEngine`.

    Args:
        acceleration_limits: ``(nv,)`` [rad/s^2] or None (validated as :class:`QPResolver`'s,
            each in ``(0, 1e6]``).
        range_tol: relative tolerance on the part of ``X`` outside the range of ``J``, in ``(0, 1]``.
        recovery: resolver used when no ``s >= 0`` is feasible (default: a new
            :class:`QPResolver` with the same acceleration limits).

    Raises:
        InvalidParameterError / InputShapeError / NonFiniteInputError: malformed settings.
    """

    def __init__(self, *, acceleration_limits: np.ndarray | None = None, range_tol: float = 1e-9,
                 recovery: QPResolver | None = None) -> None:
        acceleration_limits = checked_acceleration(acceleration_limits)
        self.acceleration_limits = acceleration_limits
        self.range_tol = ranged_scalar(range_tol, "range_tol", 0.0, 1.0, lo_open=True)
        if recovery is not None and not isinstance(recovery, QPResolver):
            raise InvalidParameterError(f"recovery must be a QPResolver or None; got {type(recovery).__name__}")
        self.recovery = QPResolver(acceleration_limits=acceleration_limits) if recovery is None else recovery
        self._bounds: weakref.WeakKeyDictionary[Arm, JointBounds] = weakref.WeakKeyDictionary()

    def bounds_for(self, arm: Arm) -> JointBounds:
        """The joint bounds used for ``arm`` (built once per arm)."""
        bounds = self._bounds.get(arm)
        if bounds is None:
            bounds = self._bounds[arm] = JointBounds.from_arm(arm, self.acceleration_limits)
        return bounds

    def max_scaling(self, jac: np.ndarray, target: np.ndarray, lb: np.ndarray,
                    ub: np.ndarray) -> tuple[float, np.ndarray | None, float]:
        """Stages 1 and 2 for one box.

        Args:
            jac: ``(6, nv)`` task Jacobian.
            target: ``(6,)`` commanded twist in the Jacobian's coordinates [m/s, rad/s].
            lb: ``(nv,)`` lower joint-rate bounds [rad/s].
            ub: ``(nv,)`` upper joint-rate bounds [rad/s].

        Returns:
            ``(s*, qdot*, sigma_min)``; ``qdot*`` is None when no ``s >= 0`` is feasible.
        """
        u, sv, vt = np.linalg.svd(jac, full_matrices=True)
        m, n = jac.shape
        sigma_min = float(sv[-1]) if m <= n else 0.0
        r = int(np.count_nonzero(sv > max(m, n) * _EPS * max(float(sv[0]), 1e-300)))
        ur = u[:, :r]
        coeff = ur.T @ target
        xnorm = float(np.linalg.norm(target))
        s_cap = 1.0
        if xnorm == 0.0 or float(np.linalg.norm(target - ur @ coeff)) > self.range_tol * xnorm:
            s_cap = 0.0  # zero command, or a component the arm cannot produce: only s = 0
        p = vt[:r].T @ (coeff / sv[:r])
        null = vt[r:].T  # (n, n - r)
        k = n - r
        if k == 0:
            return (*_square(p, lb, ub, s_cap), sigma_min)
        if k == 1:
            return (*_one_null(p, null[:, 0], lb, ub, s_cap), sigma_min)
        return (*_general(p, null, lb, ub, s_cap), sigma_min)

    mode = "qp"

    def engine(self, arms: object, dt: float, q0: object, *, coupled: bool = False) -> object:
        """The general step engine of a controller over ``arms``."""
        from ..qp.engine import StepEngine

        for arm in arms:  # type: ignore[attr-defined]
            check_acceleration_length(self.acceleration_limits, arm.nv, arm.name)
        return StepEngine(arms, self, dt, q0)  # type: ignore[arg-type]

    def resolve(self, arm: Arm, task: TwistTask, q: np.ndarray, dt: float,
                qdot_prev: np.ndarray | None = None) -> RateSolution:
        """Joint rates for ``task``; see the module docstring."""
        t0 = time.perf_counter()
        lb, ub, report = self.bounds_for(arm).box(q, dt, qdot_prev)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # an enormous command: recovery below
            s, qdot, sigma_min = self.max_scaling(task.jacobian, task.target, lb, ub)
        if qdot is not None and not (np.all(np.isfinite(qdot)) and np.isfinite(s)):
            qdot = None  # a finite but enormous command overflowed: the recovery QP (checked finite) decides
        if qdot is None:
            sol = self.recovery.resolve(arm, task, q, dt, qdot_prev)
            sol.failure = "no direction-preserving rate is feasible (zero rate outside the box); " + (
                sol.failure or "used the recovery QP")
            sol.scaling = float("nan")
            sol.solve_time = time.perf_counter() - t0
            return sol
        path = Path.LU if task.jacobian.shape[1] == task.jacobian.shape[0] else Path.PINV
        return _solution(qdot, path, sigma_min, s, task, lb, ub, report, t0)


def _solution(qdot: np.ndarray, path: Path, sigma_min: float, s: float, task: TwistTask, lb: np.ndarray,
              ub: np.ndarray, report: BoundsReport, t0: float) -> RateSolution:
    tol = 1e-9 * np.maximum(1.0, np.abs(lb))
    return RateSolution(
        qdot=qdot,
        path=path,
        sigma_min=sigma_min,
        singular=False,
        damping=0.0,
        scaling=s,
        task_error=spec.task_error(task.jacobian, qdot, task.target),
        active_lower=qdot <= lb + tol,
        active_upper=qdot >= ub - np.maximum(tol, 1e-9 * np.abs(ub)),
        solve_time=time.perf_counter() - t0,
        bounds=report,
    )


def _square(p: np.ndarray, lb: np.ndarray, ub: np.ndarray, s_cap: float) -> tuple[float, np.ndarray | None]:
    """``qdot = s p``: the interval of feasible ``s`` is closed form."""
    lo, hi = 0.0, s_cap
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(p > 0, lb / p, np.where(p < 0, ub / p, -np.inf))
        b = np.where(p > 0, ub / p, np.where(p < 0, lb / p, np.inf))
    zero_rows = p == 0
    if np.any(zero_rows & ((lb > 0) | (ub < 0))):
        return 0.0, None
    lo = max(lo, float(np.max(a)))
    hi = min(hi, float(np.min(b)))
    if lo > hi + 1e-12:
        return 0.0, None
    s = max(hi, lo)
    return s, np.clip(s * p, lb, ub)


def _one_null(p: np.ndarray, nvec: np.ndarray, lb: np.ndarray, ub: np.ndarray,
              s_cap: float) -> tuple[float, np.ndarray | None]:
    """``qdot = s p + z n``: maximise ``s`` over a polygon by exact vertex enumeration."""
    # Rows a s + b z <= c: box upper, box lower, s <= s_cap, -s <= 0.
    a = np.concatenate([p, -p, [1.0, -1.0]])
    b = np.concatenate([nvec, -nvec, [0.0, 0.0]])
    c = np.concatenate([ub, -lb, [s_cap, 0.0]])
    i, j = np.triu_indices(a.size, 1)
    det = a[i] * b[j] - a[j] * b[i]
    ok = np.abs(det) > 1e-14
    i, j, det = i[ok], j[ok], det[ok]
    sv = (c[i] * b[j] - c[j] * b[i]) / det
    zv = (a[i] * c[j] - a[j] * c[i]) / det
    scale = np.maximum(1.0, np.abs(c))
    viol = a[:, None] * sv[None, :] + b[:, None] * zv[None, :] - c[:, None]
    feas = np.all(viol <= 1e-10 * scale[:, None], axis=0)
    if not np.any(feas):
        return 0.0, None
    s = float(min(max(np.max(sv[feas]), 0.0), s_cap))
    # Stage 2: least-norm rate, i.e. z closest to 0 in the interval of feasible z at s.
    zlo, zhi = _z_interval(s * p, nvec, lb, ub)
    if zlo > zhi:  # s at a vertex within round-off: take the vertex's z
        z = float(zv[feas][int(np.argmax(sv[feas]))])
    else:
        z = min(max(0.0, zlo), zhi)
    return s, np.clip(s * p + z * nvec, lb, ub)


def _z_interval(base: np.ndarray, nvec: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[float, float]:
    big = np.abs(nvec) > 1e-14
    with np.errstate(divide="ignore", invalid="ignore"):
        z1 = (lb - base) / nvec
        z2 = (ub - base) / nvec
    lo = np.where(big, np.minimum(z1, z2), -np.inf)
    hi = np.where(big, np.maximum(z1, z2), np.inf)
    return float(np.max(lo)), float(np.min(hi))


def _general(p: np.ndarray, null: np.ndarray, lb: np.ndarray, ub: np.ndarray,
             s_cap: float) -> tuple[float, np.ndarray | None]:
    """Null space of dimension >= 2: an LP for ``s``, then a least-squares projection for ``z``."""
    k = null.shape[1]
    a_ub = np.block([[p[:, None], null], [-p[:, None], -null]])
    b_ub = np.concatenate([ub, -lb])
    cost = np.zeros(k + 1)
    cost[0] = -1.0
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=[(0.0, s_cap)] + [(None, None)] * k, method="highs")
    if res.status != 0:
        return 0.0, None
    s = float(res.x[0])
    z0 = res.x[1:]
    # Stage 2 by an LP-free route: minimise |z| over {z: lb - s p <= N z <= ub - s p} with a QP.
    from qpsolvers import solve_qp  # local import: only this rare path needs it

    g = np.vstack([null, -null])
    h = np.concatenate([ub - s * p, -(lb - s * p)]) + 1e-12
    z = solve_qp(np.eye(k), np.zeros(k), g, h, solver="daqp")
    if z is None or not np.all(np.isfinite(z)):
        z = z0
    return s, np.clip(s * p + null @ z, lb, ub)
