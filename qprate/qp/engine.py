"""The step engine: buffers and the three phases of a control step for one arm or a cell.

:class:`StepEngine` is the general path: it builds each arm's task (Eq. 1), solves the
specification of :mod:`qprate.qp.spec` with the resolver's named backend (or the reference
mode's rates), and integrates. :class:`~qprate.qp.compiled.CompiledEngine` runs the same
phases through the compiled kernel and uses this path only for a step the kernel rejects.
Controllers (:mod:`qprate.control`, :mod:`qprate.multiarm`) validate their inputs and drive an
engine; see ``docs/architecture.md``.

Buffers are stacked over the arms (``n = sum nv_i``) and preallocated: ``plan_qdot`` holds the
solved rates (filters may change them), ``qdot`` the committed ones, ``lb``/``ub`` the box,
``flags`` ``(4, n)`` the active-lower, active-upper, recovering and acceleration-dropped flags,
``info`` ``(n_arms, 8)`` each arm's conditioning and path (:mod:`qprate.qp.step`).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..arm import Arm, Coords
from ..limits import JointBounds
from ..solvers.base import checked_solve
from ..solvers.polish import polish_active_set
from . import spec
from .result import Path, RateSolution
from .step import DAMPING, N_INFO, PATH, PATHS, SCALING, SIGMA, TASK_ERROR, RatePlan, StepBatch, StepResult

_PATH_CODE = {p: i for i, p in enumerate(PATHS)}


def nq_of(arm: Arm) -> int:
    """Configuration size of ``arm`` (``nv`` for arms without continuous joints)."""
    return int(getattr(arm, "nq", arm.nv))


def coordinates(arm: Arm, q: np.ndarray) -> np.ndarray:
    """``(nv,)`` joint coordinates of a configuration (``q`` itself when ``nq == nv``)."""
    fn = getattr(arm, "joint_coordinates", None)
    return q if fn is None or nq_of(arm) == arm.nv else fn(q)


class StepEngine:
    """The general step for ``arms`` with one resolver's settings.

    Args:
        arms: the arms (one block each).
        resolver: a :class:`~qprate.resolvers.QPResolver` or :class:`~qprate.resolvers.ReferenceResolver`.
        dt: control period [s], > 0 (validated by the caller).
        q0: per arm, the ``(nq_i,)`` start configuration (validated by the caller).
    """

    def __init__(self, arms: Sequence[Arm], resolver: Any, dt: float, q0: Sequence[np.ndarray]) -> None:
        self.arms = tuple(arms)
        self.resolver = resolver
        self.mode: str = getattr(resolver, "mode", "qp")
        self.threshold = float(getattr(resolver, "singular_threshold", 0.04))
        self.dt = float(dt)
        sizes = [a.nv for a in self.arms]
        edges = np.cumsum([0, *sizes])
        self.slices = tuple(slice(int(a), int(b)) for a, b in itertools.pairwise(edges))
        n = self.n = int(edges[-1])
        self.same_q = all(nq_of(a) == a.nv for a in self.arms)
        self.qstack = np.zeros(n)  # configurations (nq == nv) or joint coordinates, stacked
        self.q: list[np.ndarray] = [self.qstack[sl] for sl in self.slices] if self.same_q else \
            [np.array(q, dtype=float) for q in q0]
        self.qdot = np.zeros(n)
        self.plan_qdot = np.zeros(n)
        self.lb = np.zeros(n)
        self.ub = np.zeros(n)
        self.lb_view = self.lb.view()
        self.ub_view = self.ub.view()
        self.lb_view.flags.writeable = False
        self.ub_view.flags.writeable = False
        # info (n_arms, N_INFO) float64, the task Jacobians (6 n,) float64 and flags (4, n) bool share one
        # buffer, so that a step's report is one copy (:meth:`snapshot`)
        nb = len(self.arms)
        self._layout = (nb, n, 8 * N_INFO * nb, 8 * 6 * n)
        self._state = np.zeros(8 * N_INFO * nb + 8 * 6 * n + 4 * n, dtype=np.uint8)
        self.info = self._state[:8 * N_INFO * nb].view(float).reshape(nb, N_INFO)
        self.jt = self._state[8 * N_INFO * nb:8 * N_INFO * nb + 48 * n].view(float)
        self.flags = self._state[8 * N_INFO * nb + 48 * n:].view(bool).reshape(4, n)
        self.base: list[RateSolution | None] = [None] * len(self.arms)
        self.q_min = np.concatenate([np.asarray(a.q_min, dtype=float) for a in self.arms])
        self.q_max = np.concatenate([np.asarray(a.q_max, dtype=float) for a in self.arms])
        self.v_max = np.concatenate([np.asarray(a.v_max, dtype=float) for a in self.arms])
        acc = getattr(resolver, "acceleration_limits", None)
        self.bounds = tuple(JointBounds.from_arm(a, acc) for a in self.arms)
        self.plans = tuple(RatePlan(self, b) for b in range(len(self.arms)))
        self.solved = False
        self.coupled = False
        self.general_problem: Any = None  #: the last coupled QP the general path built
        self.solve_time = 0.0  #: wall time of the last solve [s]
        self.reset(q0)

    # ------------------------------------------------------------------ state
    def reset(self, q0: Sequence[np.ndarray], qdot0: Sequence[np.ndarray] | None = None) -> None:
        """Set every arm's configuration and committed rates (inputs validated by the caller)."""
        for b, q in enumerate(q0):
            np.copyto(self.q[b], q)
        if qdot0 is None:
            self.qdot[:] = 0.0
        else:
            for sl, qd in zip(self.slices, qdot0, strict=True):
                self.qdot[sl] = qd
        self.solved = False

    def coordinates_into_stack(self) -> np.ndarray:
        """The stacked ``(n,)`` joint coordinates of the commanded configurations."""
        if not self.same_q:
            for arm, sl, q in zip(self.arms, self.slices, self.q, strict=True):
                self.qstack[sl] = coordinates(arm, q)
        return self.qstack

    def update(self, q_measured: Sequence[np.ndarray] | None) -> None:
        """Kinematics of every arm at its readings (validated), or at its commanded angles."""
        for b, arm in enumerate(self.arms):
            arm.update_trusted(self.q[b] if q_measured is None else q_measured[b])

    # ------------------------------------------------------------------ solve (general path)
    def solve(self, xdots: Sequence[np.ndarray], coords: Coords, coupled: bool = False) -> None:
        """Rates of every arm for its ``(6,)`` MRF twist in ``coords`` (arms already updated)."""
        self.solve_general(xdots, coords, coupled)

    def solve_general(self, xdots: Sequence[np.ndarray], coords: Coords, coupled: bool,
                      backend: Any = None) -> None:
        """The specification solved in Python: per arm, or as one coupled QP in joint mode."""
        qc = self.coordinates_into_stack()
        qprev = self.qdot if getattr(self.resolver, "acceleration_limits", None) is not None else None
        tasks = [arm.task(x, coords) for arm, x in zip(self.arms, xdots, strict=True)]
        self.coupled = bool(coupled and len(self.arms) > 1 and self.mode == "qp")
        if self.coupled:
            self._solve_coupled(tasks, qc, qprev, backend)
        else:
            for b, (arm, sl, task) in enumerate(zip(self.arms, self.slices, tasks, strict=True)):
                qp_prev = None if qprev is None else qprev[sl].copy()
                if backend is None:
                    sol = self.resolver.resolve(arm, task, qc[sl].copy(), self.dt, qp_prev)
                else:
                    sol = self.resolver.resolve_general(arm, task, qc[sl].copy(), self.dt, qp_prev, backend=backend)
                self.fill(b, sol)
        self.solved = True

    def fill(self, b: int, sol: RateSolution) -> None:
        """Write a general-path :class:`RateSolution` into block ``b``'s buffers."""
        sl, arm = self.slices[b], self.arms[b]
        self.plan_qdot[sl] = sol.qdot
        if self.mode == "qp":
            lb, ub, _ = self.bounds[b].box(self.qstack[sl], self.dt, self.qdot[sl])
        else:
            lb, ub = -np.asarray(arm.v_max, dtype=float), np.asarray(arm.v_max, dtype=float)
        self.lb[sl], self.ub[sl] = lb, ub
        self.flags[0, sl] = sol.active_lower
        self.flags[1, sl] = sol.active_upper
        self.flags[2, sl] = False if sol.bounds is None else sol.bounds.recovering
        self.flags[3, sl] = False if sol.bounds is None else sol.bounds.acceleration_dropped
        row = self.info[b]
        row[:] = 0.0
        row[SIGMA], row[DAMPING], row[TASK_ERROR] = sol.sigma_min, sol.damping, sol.task_error
        row[PATH], row[SCALING] = _PATH_CODE.get(sol.path, 0), sol.scaling
        self.base[b] = sol

    def _solve_coupled(self, tasks: list, qc: np.ndarray, qprev: np.ndarray | None, backend: Any) -> None:
        """One stacked QP with the closed-chain equalities (``docs/qp.md``), verified, polished."""
        res = self.resolver
        blocks, infos = [], []
        for arm, sl, task in zip(self.arms, self.slices, tasks, strict=True):
            prob, report, smin, damp = res.build(arm, task, qc[sl].copy(), self.dt,
                                                 None if qprev is None else qprev[sl].copy())
            blocks.append(prob)
            infos.append((report, smin, damp))
        jm = [spec.mrf_shift(arm.world_T_wrist.rotation @ arm.wrist_T_mrf.translation) @ arm.jacobian("world")
              for arm in self.arms]
        problem = spec.stacked_qp(blocks, spec.closed_chain_rows(jm))
        self.general_problem = problem
        solver = backend if backend is not None else res.general_backend
        sol, ok, reason = checked_solve(solver, problem, res.verify_tol)
        lb, ub = problem.lb, problem.ub
        assert lb is not None and ub is not None
        failure, path, scaling = "", Path.QP, 1.0
        if ok:
            x = polish_active_set(problem, np.clip(sol.x, lb, ub))
        else:
            failure, path = reason, Path.FALLBACK_REFERENCE
            with np.errstate(over="ignore", invalid="ignore"):  # an enormous command: zero rate below
                x = np.concatenate([res.reference_unbounded(arm, t)
                                    for arm, t in zip(self.arms, tasks, strict=True)])
            x, scaling = spec.scale_into_box(x, lb, ub)
        for b, (sl, task) in enumerate(zip(self.slices, tasks, strict=True)):
            qd = x[sl].copy()
            report, smin, damp = infos[b]
            at_lower, at_upper = spec.active_bounds(qd, lb[sl], ub[sl])
            self.fill(b, RateSolution(
                qdot=qd, path=path, sigma_min=smin, singular=smin < self.threshold, damping=damp,
                scaling=scaling, task_error=spec.task_error(task.jacobian, qd, task.target),
                active_lower=at_lower, active_upper=at_upper,
                solve_time=sol.solve_time, qp=sol, failure=failure, bounds=report))

    # ------------------------------------------------------------------ commit
    def commit(self, qdots: Sequence[np.ndarray] | None = None) -> list[StepResult]:
        """Integrate the solved rates (or ``qdots``, clipped into the box) into the commanded angles."""
        scales = self._commit_rates(qdots)
        self.integrate()
        state = self._state.tobytes()
        return [self.snapshot(b, scales[b], state) for b in range(len(self.arms))]

    def commit_batch(self, qdots: Sequence[np.ndarray] | None = None) -> StepBatch:
        """:meth:`commit`, every block's result in one :class:`~qprate.qp.step.StepBatch` (built on access)."""
        scales = self._commit_rates(qdots)
        self.integrate()
        return self.batch(scales)

    def _commit_rates(self, qdots: Sequence[np.ndarray] | None) -> list[float | None]:
        """Write ``qdots`` (clipped into the box) over the solved rates; per block, 1.0 where that changed them."""
        scales: list[float | None] = [None] * len(self.arms)
        if qdots is not None:
            for b, (sl, qd) in enumerate(zip(self.slices, qdots, strict=True)):
                new = np.clip(qd, self.lb[sl], self.ub[sl])
                if not np.array_equal(new, self.plan_qdot[sl]):
                    scales[b] = 1.0
                self.plan_qdot[sl] = new
        return scales

    def batch(self, scales: Sequence[float | None] | None = None) -> StepBatch:
        """Every block's committed step: one copy of the configurations, the rates and the report buffer."""
        state, sl = self._state.tobytes(), self.slices
        qd_all = self.qdot.copy()
        if self.same_q:
            q_all = self.qstack.copy()
            qs = tuple([q_all[s] for s in sl])
        else:
            qs = tuple([q.copy() for q in self.q])
        snaps = tuple([(state, self._layout, b, s.start, s.stop, self.deferred(b), self.threshold, self.base[b],
                        None if scales is None else scales[b], self.solve_time) for b, s in enumerate(sl)])
        return StepBatch(qs, tuple([qd_all[s] for s in sl]), snaps)

    def integrate(self) -> None:
        """``q+ = q (+) qdot dt`` for every arm; joints that started inside stay inside exactly (QP mode)."""
        np.copyto(self.qdot, self.plan_qdot)
        qp_mode = self.mode == "qp"
        for b, (arm, sl, q) in enumerate(zip(self.arms, self.slices, self.q, strict=True)):
            qd = self.qdot[sl]
            if self.same_q:
                new = q + qd * self.dt
                if qp_mode:
                    inside = ~self.flags[2, sl]
                    new = np.where(inside, np.minimum(np.maximum(new, self.q_min[sl]), self.q_max[sl]), new)
                np.copyto(q, new)
            else:
                new = arm.integrate(q, qd, self.dt)
                if qp_mode:
                    new = _clamp_coordinates(arm, new, ~self.flags[2, sl])
                self.q[b] = new
        self.solved = False

    def snapshot(self, b: int, scale: float | None = None, state: bytes | None = None) -> StepResult:
        """Block ``b``'s committed step as a :class:`StepResult` (copies; the report is rebuilt on request).

        Args:
            b: the block (arm).
            scale: set when the committed rates differ from the solved ones.
            state: the engine's report buffer as bytes, shared by the blocks of one commit.
        """
        sl = self.slices[b]
        snap = (self._state.tobytes() if state is None else state, self._layout, b, sl.start, sl.stop,
                self.deferred(b), self.threshold, self.base[b], scale, self.solve_time)
        if len(self.slices) == 1:
            return StepResult(self.q[0].copy(), self.qdot.copy(), snap)
        return StepResult(self.q[b].copy(), self.qdot[sl].copy(), snap)

    # ------------------------------------------------------------------ reports
    def deferred(self, b: int) -> bool:
        """Whether block ``b``'s ``sigma_min`` was only bounded (the kernel's Cholesky proof), not computed."""
        return False

    def path(self, b: int) -> Path:
        """Block ``b``'s path of the last solve."""
        base = self.base[b]
        return base.path if base is not None else PATHS[int(self.info[b, PATH])]

    def sigma_min(self, b: int) -> float:
        """Block ``b``'s exact ``sigma_min`` of the last solve."""
        return float(self.info[b, SIGMA])

    def singular(self, b: int) -> bool:
        """Whether block ``b`` was inside the singular neighbourhood."""
        return bool(self.sigma_min(b) < self.threshold)

    def solution(self, b: int) -> RateSolution:
        """Block ``b``'s last solve as a :class:`RateSolution` (new arrays)."""
        sl = self.slices[b]
        snap = (self._state.tobytes(), self._layout, b, sl.start, sl.stop, self.deferred(b), self.threshold,
                self.base[b], None, self.solve_time)
        return StepResult(self.q[b], self.plan_qdot[sl].copy(), snap).solution


def _clamp_coordinates(arm: Arm, q: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Clamp the bounded 1-dof joints of configuration ``q`` into the limits where ``inside``."""
    model = arm.model
    out = q.copy()
    for j in range(1, model.njoints):
        if model.nqs[j] != 1:
            continue
        iq, iv = model.idx_qs[j], model.idx_vs[j]
        if inside[iv]:
            out[iq] = min(max(out[iq], arm.q_min[iv]), arm.q_max[iv])
    return out
