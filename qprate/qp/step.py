"""What one control step exposes between its phases: :class:`RatePlan`, :class:`StepResult`, :class:`StepBatch`.

Both are views of a step engine's buffers (:mod:`qprate.qp.engine`): a plan is refreshed in
place by every ``solve``, and a result snapshots what it reports at ``commit``, so a control
loop allocates only the result's few small copies. ``docs/architecture.md`` describes the
three phases (update, solve, commit).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, overload

import numpy as np

from ..limits import BoundsReport
from ..solvers import Solution, SolverStatus
from .result import Path, RateSolution

if TYPE_CHECKING:
    from .engine import StepEngine

#: the backend name a compiled step's :class:`~qprate.solvers.Solution` reports
COMPILED_BACKEND = "compiled"
#: kernel path codes -> :class:`Path` (the I_PATH column of the info array)
PATHS = (Path.QP, Path.LU, Path.PINV, Path.SVD, Path.ZERO)
# columns of the per-block info array (as the compiled kernel writes it)
SIGMA, DAMPING, TASK_ERROR, KEPT, DEFERRED, STATUS, PATH, SCALING = range(8)
N_INFO = 8


class RatePlan:
    """One arm's solved rates before they are committed (refreshed in place by ``solve``).

    Attributes:
        qdot: ``(nv,)`` writable view of the solved rates [rad/s or m/s]; a rate filter may
            change it in place, keeping ``lb <= qdot <= ub``.
        lb, ub: ``(nv,)`` read-only views of the step's joint-rate box.
    """

    __slots__ = ("_block", "_engine", "lb", "qdot", "ub")

    def __init__(self, engine: StepEngine, block: int) -> None:
        self._engine = engine
        self._block = block
        sl = engine.slices[block]
        self.qdot = engine.plan_qdot[sl]
        self.lb = engine.lb_view[sl]
        self.ub = engine.ub_view[sl]

    @property
    def path(self) -> Path:
        """The computation that produced the rates."""
        return self._engine.path(self._block)

    @property
    def sigma_min(self) -> float:
        """Smallest singular value of the task Jacobian (exact, computed on request)."""
        return self._engine.sigma_min(self._block)

    @property
    def singular(self) -> bool:
        """Whether ``sigma_min`` was below the singular threshold."""
        return self._engine.singular(self._block)

    @property
    def damping(self) -> float:
        """``lambda^2`` of the step (0 outside the singular neighbourhood)."""
        return float(self._engine.info[self._block, DAMPING])

    @property
    def task_error(self) -> float:
        """``|J qdot - X|`` of the solved rates [mixed m/s, rad/s]."""
        return float(self._engine.info[self._block, TASK_ERROR])

    @property
    def active_bounds(self) -> list[int]:
        """Joints whose solved rate is at a bound of the box."""
        e, sl = self._engine, self._engine.slices[self._block]
        return np.flatnonzero(e.flags[0, sl] | e.flags[1, sl]).tolist()

    def solution(self) -> RateSolution:
        """The solved step as a :class:`RateSolution` (new arrays)."""
        return self._engine.solution(self._block)


class StepResult:
    """Outcome of one committed control step of one arm.

    Attributes:
        q_cmd: ``(nq,)`` commanded configuration after the step [rad or m] (a copy).
        qdot: ``(nv,)`` committed joint rates [rad/s or m/s] (a copy).
    """

    __slots__ = ("_snap", "_solution", "q_cmd", "qdot")

    def __init__(self, q_cmd: np.ndarray, qdot: np.ndarray, snap: tuple | None = None,
                 solution: RateSolution | None = None) -> None:
        self.q_cmd = q_cmd
        self.qdot = qdot
        self._snap = snap
        self._solution = solution

    @property
    def solution(self) -> RateSolution:
        """The resolver's report of the step (path, active bounds, conditioning, ...)."""
        if self._solution is None:
            self._solution = solution_from_snapshot(self.qdot, self._snap)
        return self._solution

    def __repr__(self) -> str:
        return f"StepResult(q_cmd={self.q_cmd!r}, qdot={self.qdot!r}, path={self.solution.path.value!r})"


def solution_from_snapshot(qdot: np.ndarray, snap: tuple | None) -> RateSolution:
    """A :class:`RateSolution` from a step engine's snapshot (see :meth:`StepEngine.snapshot`).

    The snapshot holds the engine's report buffer as bytes (info rows, task Jacobians, flags),
    its layout and the block; when the step proved ``sigma_min`` above the threshold without an
    SVD, the exact value is computed here from the task Jacobian in it.
    """
    if snap is None:
        raise ValueError("no snapshot")
    state, (nb, n, info_bytes, jt_bytes), b, start, stop, deferred, threshold, base, scale, solve_time = snap
    info = np.frombuffer(state, dtype=float, count=N_INFO * nb).reshape(nb, N_INFO)[b]
    flags = np.frombuffer(state, dtype=bool, offset=info_bytes + jt_bytes).reshape(4, n)[:, start:stop]
    if deferred:
        jac = np.frombuffer(state, dtype=float, count=6 * n, offset=info_bytes)[6 * start:6 * stop].reshape(6, -1)
        sv = np.linalg.svd(jac, compute_uv=False)
        sigma_min = float(sv[-1]) if jac.shape[0] <= jac.shape[1] else 0.0
    else:
        sigma_min = float(info[SIGMA])
    if base is not None:  # a step the general path served: its own report, with the committed rates
        if scale is None and np.array_equal(base.qdot, qdot):
            return base
        return RateSolution(qdot=qdot.copy(), path=base.path, sigma_min=base.sigma_min, singular=base.singular,
                            damping=base.damping, scaling=base.scaling * (1.0 if scale is None else scale),
                            task_error=base.task_error, active_lower=flags[0].copy(), active_upper=flags[1].copy(),
                            solve_time=base.solve_time, qp=base.qp, failure=base.failure, bounds=base.bounds)
    path = PATHS[int(info[PATH])]
    qp = Solution(SolverStatus.SOLVED, qdot.copy(), backend=COMPILED_BACKEND) if path is Path.QP else None
    return RateSolution(
        qdot=qdot.copy(), path=path, sigma_min=sigma_min, singular=bool(sigma_min < threshold),
        damping=float(info[DAMPING]), scaling=float(info[SCALING]) * (1.0 if scale is None else scale),
        task_error=float(info[TASK_ERROR]), active_lower=flags[0].copy(), active_upper=flags[1].copy(),
        solve_time=solve_time, qp=qp, bounds=BoundsReport(flags[2].copy(), flags[3].copy()),
    )


class StepBatch(Sequence):
    """The committed step of every block of one engine call: one :class:`StepResult` per arm, built on access.

    A cell step commits every arm in one kernel call; the batch holds what every arm's result
    needs (the configurations and rates as views of one copy each, and one snapshot of the
    engine's report buffer), so the control loop allocates no per-arm result it does not read.

    Attributes:
        q_cmd: per arm, ``(nq_i,)`` commanded configuration after the step [rad or m].
        qdot: per arm, ``(nv_i,)`` committed joint rates [rad/s or m/s].
    """

    __slots__ = ("_results", "_snaps", "q_cmd", "qdot")

    def __init__(self, q_cmd: tuple[np.ndarray, ...], qdot: tuple[np.ndarray, ...], snaps: tuple[tuple, ...],
                 results: tuple[StepResult, ...] | None = None) -> None:
        self.q_cmd = q_cmd
        self.qdot = qdot
        self._snaps = snaps
        self._results = results

    @classmethod
    def of(cls, results: Sequence[StepResult]) -> StepBatch:
        """The batch of results already built (e.g. one engine per arm)."""
        return cls(tuple([r.q_cmd for r in results]), tuple([r.qdot for r in results]), (), tuple(results))

    def __len__(self) -> int:
        return len(self.qdot)

    @overload
    def __getitem__(self, b: int) -> StepResult: ...
    @overload
    def __getitem__(self, b: slice) -> list[StepResult]: ...
    def __getitem__(self, b: int | slice) -> StepResult | list[StepResult]:
        if isinstance(b, slice):
            return [self[i] for i in range(len(self))[b]]
        if self._results is not None:
            return self._results[b]
        return StepResult(self.q_cmd[b], self.qdot[b], self._snaps[b])
