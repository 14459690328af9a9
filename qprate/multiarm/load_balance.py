"""Load distribution among the arms holding one payload (docs/equations.md, "Load distribution").

Frames and conventions:

* ``P``: the payload frame, in which the payload's net wrench is balanced; use the cell's
  shared MRF so that the results are directly the arms' ``F_DES``.
* ``G_i`` (grasp ``i``): a frame rigid with the payload at arm ``i``'s grasp, given as
  ``P_T_Grasp_i``.
* ``F_i = (f_i, m_i)`` [N, N m]: **the wrench the tool of arm i applies to the payload**,
  in grasp-``i`` axes about the grasp-``i`` origin. This is the sense of the force
  controller's ``F_DES`` (:class:`qprate.sources.ForceSource`: the wrench the tool is to
  exert on the environment, here the payload).
* Grasp map ``G_i`` (6x6): ``P_T_Grasp_i.toDualActionMatrix()``, so ``G_i F_i`` is the same
  wrench in P axes about the P origin (``SE3.act`` on a ``pin.Force``).
* ``F_p`` [N, N m]: the net wrench the arms must apply to the payload, in P axes about the
  P origin: minus its weight (mass ``m``, centre of mass ``c`` in P, gravity ``g``) plus an
  optional task wrench (:func:`payload_wrench`).

The distribution solves, as a :class:`~qprate.solvers.QPProblem` through a
:class:`~qprate.solvers.QPBackend`::

    minimize   sum_i F_i^T W_i F_i
    subject to sum_i G_i F_i = F_p,     lb_i <= F_i <= ub_i (optional)

with ``W_i`` (6x6) symmetric positive definite, in grasp-``i`` coordinates. Without bounds
the solution is the weighted pseudoinverse ``F = W^-1 G^T (G W^-1 G^T)^-1 F_p``
(:meth:`LoadBalancer.closed_form`). The internal (squeeze) component is the part of the
stacked ``F`` in the null space of ``G = [G_1 ... G_n]``: ``(I - G^+ G) F`` with the plain
Moore-Penrose pseudoinverse, i.e. wrenches that cancel on the payload.

For arm ``i``'s force controller, with the cell in joint mode and ``P`` the shared MRF,
``F_DES,i = G_i F_i`` (:attr:`WrenchDistribution.payload_wrenches`); for another MRF use
:meth:`WrenchDistribution.desired_wrench` with ``MRF_T_P``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .._checks import as_array, as_bound_vector, as_vector, float_array, positive_scalar
from ..errors import (
    CellSizeError,
    InfeasibleWrenchError,
    InputShapeError,
    NotPositiveDefiniteError,
)
from ..solvers import QPBackend, QPProblem, Solution, make_backend, verify
from ..solvers.polish import polish_active_set
from .cell import as_se3

#: Payload wrenches above this [N, N m] are distributed scaled to unit size (:meth:`LoadBalancer.solve`).
WRENCH_SCALE = 1e3

#: Standard gravity in World [m/s^2].
GRAVITY = np.array([0.0, 0.0, -9.81])
GRAVITY.flags.writeable = False


def grasp_map(payload_T_grasp: pin.SE3) -> np.ndarray:
    """``(6, 6)`` map of a wrench in grasp axes about the grasp origin to P axes about the P origin."""
    return as_se3(payload_T_grasp, "payload_T_grasp").toDualActionMatrix()


def payload_wrench(mass: float, com: np.ndarray = (0.0, 0.0, 0.0),  # type: ignore[assignment]
                   world_R_payload: np.ndarray | None = None, gravity: np.ndarray = GRAVITY,
                   task: np.ndarray | None = None) -> np.ndarray:
    """``F_p``: the (6,) wrench the arms together must apply to the payload, P axes about P [N, N m].

    ``F_p = -(f_g, c x f_g) + F_task`` with ``f_g = m P_R_World g``, computed as
    ``-pin.SE3(I, c).act(pin.Force(f_g, 0))`` (the weight acts at the centre of mass).

    Args:
        mass: payload mass [kg], >= 0.
        com: (3,) centre of mass in P [m].
        world_R_payload: (3, 3) orientation of P in World (default identity).
        gravity: (3,) gravity in World [m/s^2].
        task: (6,) extra wrench the arms must apply to the payload (e.g. what the payload is
            to exert on the environment, or ``m a`` for an acceleration), P axes about P.
    """
    m = positive_scalar(mass, "mass", allow_zero=True)
    c = as_vector(com, 3, "com")
    rot = np.eye(3) if world_R_payload is None else as_array(world_R_payload, (3, 3), "world_R_payload")
    g = as_vector(gravity, 3, "gravity")
    f_g = m * (rot.T @ g)
    out = -pin.SE3(np.eye(3), c).act(pin.Force(f_g, np.zeros(3))).vector
    if task is not None:
        out = out + as_vector(task, 6, "task wrench")
    return out


def weight_wrench(mass: float, com: np.ndarray, world_R_payload: np.ndarray, out: np.ndarray) -> np.ndarray:
    """:func:`payload_wrench` without ``task`` for validated arguments, written into ``out``.

    ``out = -(f_g, c x f_g)`` with ``f_g = m P_R_World g`` (P axes about the P origin) [N, N m].

    Args:
        mass: payload mass [kg], >= 0.
        com: ``(3,)`` centre of mass in P [m], finite.
        world_R_payload: ``(3, 3)`` rotation of P in World.
        out: ``(6,)`` float64 array written in place (returned).
    """
    gx, gy, gz = np.dot(GRAVITY, world_R_payload).tolist()  # P_R_World g
    fx, fy, fz = gx * mass, gy * mass, gz * mass
    cx, cy, cz = com.tolist()
    out[:] = (-fx, -fy, -fz, -(cy * fz - cz * fy), -(cz * fx - cx * fz), -(cx * fy - cy * fx))
    return out


@dataclass(frozen=True)
class WrenchDistribution:
    """The arms' shares of a payload wrench.

    Attributes:
        wrenches: ``(n, 6)``: ``F_i``, the wrench tool i applies to the payload, grasp-i axes
            about the grasp-i origin [N, N m].
        payload_wrenches: ``(n, 6)``: ``G_i F_i``, the same in P axes about the P origin
            (``F_DES`` of arm i when P is the shared MRF).
        internal: ``(n, 6)``: the internal (squeeze) component of ``wrenches``, in grasp axes.
        equality_residual: ``|sum G_i F_i - F_p|_inf`` [N, N m].
        method: ``"qp"`` or ``"closed_form"``.
        solution: the backend's answer (QP), else None.
    """

    wrenches: np.ndarray
    payload_wrenches: np.ndarray
    internal: np.ndarray
    equality_residual: float
    method: str
    solution: Solution | None = None

    def desired_wrench(self, i: int, mrf_T_payload: pin.SE3) -> np.ndarray:
        """(6,) ``F_DES`` of arm ``i`` in the axes of an MRF about its origin: ``MRF_T_P.act(G_i F_i)``."""
        return as_se3(mrf_T_payload, "mrf_T_payload").act(pin.Force(self.payload_wrenches[i])).vector

    @property
    def internal_norm(self) -> float:
        """Euclidean norm of the stacked internal component (mixed N and N m)."""
        return float(np.linalg.norm(self.internal))


class LoadBalancer:
    """The weighted wrench distribution of docs/equations.md, "Load distribution", solved as a QP (or in closed form).

    Args:
        payload_T_grasps: per arm, ``P_T_Grasp_i`` [SE3, m]; n >= 2.
        weights: per arm, ``W_i`` (6, 6) symmetric positive definite, or a scalar / (6,)
            diagonal; default identity.
        lower: per arm ``(6,)`` lower wrench bounds in grasp axes [N, N m] (``-inf`` for
            none), or None.
        upper: per arm ``(6,)`` upper bounds, or None.
        backend: a :class:`~qprate.solvers.QPBackend` or registry name (default
            ``"proxqp_dense"``).
        tol: accepted equality / bound violation of a backend answer [N, N m].

    Raises:
        CellSizeError: fewer than 2 grasps, or per-arm sequences of another length.
        InputShapeError / NonFiniteInputError: malformed poses, weights or bounds.
        NotPositiveDefiniteError: a weight that is not symmetric positive definite.
        InfeasibleWrenchError: a lower bound above its upper bound.
    """

    def __init__(self, payload_T_grasps: Sequence[pin.SE3], weights: Sequence[object] | None = None, *,
                 lower: Sequence[np.ndarray] | None = None, upper: Sequence[np.ndarray] | None = None,
                 backend: QPBackend | str = "proxqp_dense", tol: float = 1e-9) -> None:
        poses = list(payload_T_grasps)
        if len(poses) < 2:
            raise CellSizeError(f"load balancing needs at least 2 grasps; got {len(poses)}")
        n = len(poses)
        maps = np.array([grasp_map(p) for p in poses])
        w = self._checked_weights(weights, n)
        lb, ub = self._checked_bounds(lower, upper, n)
        self.tol = positive_scalar(tol, "tol")
        self.backend = make_backend(backend) if isinstance(backend, str) else backend
        self.n = n
        self.grasp_maps: np.ndarray = maps  #: ``(n, 6, 6)``
        self._G = np.concatenate(list(maps), axis=1)  # (6, 6n)
        self._W = w
        self._lb, self._ub = lb, ub
        self._null = np.eye(6 * n) - np.linalg.pinv(self._G) @ self._G

    # ------------------------------------------------------------------ configuration
    @property
    def weights(self) -> np.ndarray:
        """``(n, 6, 6)`` weights (a copy)."""
        return self._W.copy()

    def set_weights(self, weights: Sequence[object]) -> None:
        """Replace every ``W_i`` (validated first; see the class arguments)."""
        self._W = self._checked_weights(weights, self.n)

    def set_bounds(self, lower: Sequence[np.ndarray] | None, upper: Sequence[np.ndarray] | None) -> None:
        """Replace the per-arm wrench bounds (validated first)."""
        self._lb, self._ub = self._checked_bounds(lower, upper, self.n)

    @staticmethod
    def _checked_weights(weights: Sequence[object] | None, n: int) -> np.ndarray:
        if weights is None:
            return np.tile(np.eye(6), (n, 1, 1))
        ws = list(weights)
        if len(ws) != n:
            raise CellSizeError(f"need one weight per grasp ({n}); got {len(ws)}")
        out = np.empty((n, 6, 6))
        for k, wk in enumerate(ws):
            try:
                arr = float_array(wk)
            except (TypeError, ValueError) as exc:
                raise InputShapeError(f"weights[{k}] must be a number, (6,) or (6, 6) numbers; got {wk!r:.60}") from exc
            if arr.ndim == 0:
                arr = float(arr) * np.eye(6)
            elif arr.shape == (6,):
                arr = np.diag(arr)
            arr = as_array(arr, (6, 6), f"weights[{k}]")
            if np.max(np.abs(arr - arr.T)) > 1e-12 * max(1.0, float(np.max(np.abs(arr)))):
                raise NotPositiveDefiniteError(f"weights[{k}] must be symmetric")
            eig = np.linalg.eigvalsh(arr)
            if not eig[0] > 1e-12 * max(1.0, float(eig[-1])):
                raise NotPositiveDefiniteError(
                    f"weights[{k}] must be positive definite; smallest eigenvalue {eig[0]:.3g}"
                )
            out[k] = arr
        return out

    @staticmethod
    def _checked_bounds(lower: Sequence[np.ndarray] | None, upper: Sequence[np.ndarray] | None,
                        n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        def read(seq: Sequence[np.ndarray] | None, name: str, fill: float) -> np.ndarray | None:
            if seq is None:
                return None
            arr = list(seq)
            if len(arr) != n:
                raise CellSizeError(f"{name} must have one (6,) bound per grasp ({n}); got {len(arr)}")
            out = np.array([_bound(a, f"{name}[{k}]") for k, a in enumerate(arr)])
            return out.ravel()

        lb, ub = read(lower, "lower", -np.inf), read(upper, "upper", np.inf)
        if lb is not None and ub is not None and np.any(lb > ub):
            k = int(np.flatnonzero(lb > ub)[0])
            raise InfeasibleWrenchError(f"wrench bound of grasp {k // 6} axis {k % 6}: lower {lb[k]} > upper {ub[k]}")
        return lb, ub

    # ------------------------------------------------------------------ solving
    def _payload(self, f_p: np.ndarray) -> np.ndarray:
        return as_vector(f_p, 6, "payload wrench F_p")

    def closed_form(self, f_p: np.ndarray) -> np.ndarray:
        """``(n, 6)`` unbounded optimum ``F = W^-1 G^T (G W^-1 G^T)^-1 F_p`` (grasp axes) [N, N m]."""
        f = self._payload(f_p)
        winv_gt = np.concatenate([np.linalg.solve(self._W[i], self.grasp_maps[i].T) for i in range(self.n)])
        lam = np.linalg.solve(self._G @ winv_gt, f)
        return (winv_gt @ lam).reshape(self.n, 6)

    def problem(self, f_p: np.ndarray) -> QPProblem:
        """The QP in qprate's convention: ``P = 2 blockdiag(W_i)``, ``A = G``, ``b = F_p``, box bounds."""
        f = self._payload(f_p)
        nv = 6 * self.n
        P = np.zeros((nv, nv))
        for i in range(self.n):
            P[6 * i:6 * i + 6, 6 * i:6 * i + 6] = 2.0 * self._W[i]
        lb, ub = self._lb, self._ub
        if (lb is None) != (ub is None):
            lb = np.full(nv, -np.inf) if lb is None else lb
            ub = np.full(nv, np.inf) if ub is None else ub
        return QPProblem(P, np.zeros(nv), A=self._G.copy(), b=f.copy(), lb=lb, ub=ub,
                         metadata={"kind": "wrench distribution", "arms": self.n})

    def solve(self, f_p: np.ndarray) -> WrenchDistribution:
        """Distribute ``F_p`` (6,) [N, N m] among the arms (QP through the backend).

        A payload wrench with ``|F_p|_inf`` above ``WRENCH_SCALE`` (1e3) [N, N m] is solved
        scaled to ``|F_p|_inf = 1`` (with the bounds) and scaled back: the problem is
        homogeneous, and ``tol`` then holds relative to ``|F_p|_inf``.

        Raises:
            InputShapeError / NonFiniteInputError: ``F_p`` not 6 finite numbers.
            InfeasibleWrenchError: the bounds admit no distribution (backend infeasible or
                its answer violates the equality / bounds beyond ``tol``).
        """
        problem = self.problem(f_p)
        # The problem is homogeneous in (F_p, bounds, F): a large F_p is solved scaled to |F_p|_inf = 1
        # and scaled back, so that the backend's absolute tolerances stay meaningful.
        scale = float(np.max(np.abs(problem.b)))  # type: ignore[arg-type]
        if scale > WRENCH_SCALE:
            problem = QPProblem(problem.P, problem.q, A=problem.A, b=problem.b / scale,  # type: ignore[operator]
                                lb=None if problem.lb is None else problem.lb / scale,
                                ub=None if problem.ub is None else problem.ub / scale, metadata=problem.metadata)
        sol = self.backend.solve(problem)
        verdict = verify(problem, sol, self.tol)
        if not verdict.ok:
            self.backend.reset()
            raise InfeasibleWrenchError(
                f"no wrench distribution supplies F_p within the per-arm bounds ({verdict.reason})"
            )
        x = sol.x if problem.lb is None else np.clip(sol.x, problem.lb, problem.ub)
        x = polish_active_set(problem, x)
        if scale > WRENCH_SCALE:
            x = x * scale
        return self._result(x, self._payload(f_p), "qp", sol)

    def solve_closed_form(self, f_p: np.ndarray) -> WrenchDistribution:
        """Distribute ``F_p`` with :meth:`closed_form` (bounds ignored)."""
        f = self._payload(f_p)
        return self._result(self.closed_form(f).ravel(), f, "closed_form", None)

    def _result(self, x: np.ndarray, f_p: np.ndarray, method: str, sol: Solution | None) -> WrenchDistribution:
        wr = x.reshape(self.n, 6).copy()
        pw = np.einsum("nij,nj->ni", self.grasp_maps, wr)
        residual = float(np.max(np.abs(pw.sum(axis=0) - f_p)))
        internal = (self._null @ x).reshape(self.n, 6)
        return WrenchDistribution(wr, pw, internal, residual, method, sol)


def _bound(value: object, name: str) -> np.ndarray:
    """One arm's ``(6,)`` wrench bound [N, N m] (+-inf for none, no NaN), or the named error."""
    try:
        ok = np.ndim(value) == 1  # type: ignore[arg-type]
    except ValueError:  # ragged
        ok = False
    if not ok:
        raise InputShapeError(f"{name} must be a (6,) wrench bound [N, N m] (+-inf for none); got {value!r:.60}")
    return as_bound_vector(value, 6, name)
