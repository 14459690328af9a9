"""Cell controllers: the paper's distributed method, and the base both cell controllers share.

In joint mode the same commanded twist ``Xdot_MRF`` (of the shared MRF relative to the CRF, in
``coords`` axes) goes to every arm; arm ``i`` turns it into its own wrist twist by Eq. 1 with its
own ``Wrist_i_T_MRF`` and solves it (``docs/equations.md``, multiple arms). In the distributed
method nothing couples the arms when one cannot follow (a bound active): the closed chain is then
kept only by FMA and MRF re-estimation (:meth:`~qprate.multiarm.Cell.reestimate`);
:class:`~qprate.multiarm.CoupledCellController` couples them in one QP instead. In separate mode
every arm takes its own twist (one row of an ``(n, 6)`` array) relative to its own MRF and CRF.

Both cell controllers implement the :class:`~qprate.control.CellController` protocol (update,
solve, commit; ``step`` for all three) over one step engine for all arms (one compiled kernel
with one block per arm), or one engine per arm when a sequence of resolvers is given.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

from .._checks import as_array, as_vector, finite_values, positive_scalar
from .._fastmath import largest_difference
from ..arm import _COORDS, Arm, Coords
from ..control import checked_configuration, checked_coords, checked_twist
from ..control.protocols import Resolver
from ..errors import CellSizeError, InputShapeError, InvalidParameterError, PhaseError
from ..qp.compiled import CompiledEngine, kernel_available, kernel_module
from ..qp.step import RatePlan, StepBatch, StepResult
from ..resolvers import Path, QPResolver, ReferenceResolver
from .cell import Cell, Divergence, mrf_jacobian
from .result import CellStepResult, StepSolutions

_K = kernel_module() if kernel_available() else None
_NAN = float("nan")
#: the classes of a step's result, built by the compiled commit (CompiledEngine.commit_pair)
_RESULT_TYPES = (StepBatch, StepSolutions, CellStepResult, Divergence)

ResolverSpec = Literal["qp", "reference"] | Resolver | Sequence[Resolver]


def _read_only_view(a: np.ndarray) -> np.ndarray:
    view = a.view()
    view.flags.writeable = False
    return view


def make_resolvers(spec: Any, n: int) -> list[Any]:
    """``[resolver]`` for one shared resolver (``"qp"``, ``"reference"`` or an object), or ``n`` of them.

    Raises:
        CellSizeError: a sequence of the wrong length.
        InputShapeError: an unknown name.
    """
    if isinstance(spec, str):
        if spec == "qp":
            return [QPResolver()]
        if spec == "reference":
            return [ReferenceResolver()]
        raise InputShapeError(f"resolver must be 'qp', 'reference', a resolver or one resolver per arm; got {spec!r}")
    if callable(getattr(spec, "engine", None)):
        return [spec]
    if not isinstance(spec, Sequence) or not all(callable(getattr(r, "engine", None)) for r in spec):
        raise InvalidParameterError(f"resolver must be 'qp', 'reference', a resolver or one resolver per arm; "
                                    f"got {spec!r:.80}")
    out = list(spec)
    if len(out) != n:
        raise CellSizeError(f"need one resolver per arm ({n}); got {len(out)}")
    return out


def check_twists(cell: Cell, xdot: Any, out: np.ndarray | None = None) -> np.ndarray:
    """``(n, 6)`` per-arm twists: the one ``(6,)`` twist repeated (joint mode), or ``(n, 6)`` (separate).

    Args:
        cell: the cell (its mode decides the shape).
        xdot: the command [m/s, rad/s].
        out: optional ``(n, 6)`` float64 buffer for a joint-mode twist (written and returned).

    Raises:
        InputShapeError / NonFiniteInputError: wrong shape for the cell's mode.
    """
    if cell.mode == "joint":
        if out is not None:
            if not (type(xdot) is np.ndarray and xdot.shape == (6,) and xdot.dtype == np.float64
                    and finite_values(xdot)):
                xdot = as_vector(xdot, 6, "xdot_mrf (joint mode: one shared MRF twist)")
            out[:] = xdot
            return out
        x = as_vector(xdot, 6, "xdot_mrf (joint mode: one shared MRF twist)")
        return np.broadcast_to(x, (cell.n, 6))
    return as_array(xdot, (cell.n, 6), f"xdot_mrf (separate mode: one twist per arm, ({cell.n}, 6))")


def check_coords(coords: str) -> str:
    """Return ``coords`` if it names a frame of :meth:`qprate.Arm.rotation_to`."""
    return checked_coords(coords)


def twist_mismatch(cell: Cell, qdot: Sequence[np.ndarray], buffers: Sequence[np.ndarray]) -> float:
    """``max_i |J_MRF,i qdot_i - J_MRF,1 qdot_1|_inf`` at the arms' last update [m/s, rad/s]."""
    tw = np.array([mrf_jacobian(a, b) @ qd for a, b, qd in zip(cell.arms, buffers, qdot, strict=True)])
    return float(np.max(np.abs(tw[1:] - tw[0])))


class CellPlan:
    """Every arm's solved rates before they are committed (refreshed by ``solve``).

    Attributes:
        plans: one :class:`~qprate.qp.step.RatePlan` per arm.
        qdot: per arm, the writable ``(nv_i,)`` solved rates (the plans' ``qdot``).
        method: the controller's method, or ``"fallback_distributed"`` when a coupled step's
            answer was rejected and the scaled reference rates serve it.
    """

    __slots__ = ("method", "plans", "qdot")

    def __init__(self, plans: Sequence[RatePlan], method: str) -> None:
        self.plans = tuple(plans)
        self.qdot = tuple(p.qdot for p in self.plans)
        self.method = method

    @property
    def failure(self) -> str:
        """Why a QP answer was rejected this step (empty otherwise)."""
        for p in self.plans:
            f = p.solution().failure if p.path is not Path.QP else ""
            if f:
                return f
        return ""


class CellControllerBase:
    """The phases of a cell controller over its step engines (see the module docstring)."""

    method = "distributed"
    _coupled = False

    def __init__(self, cell: Cell, resolver: Any, dt: float, q0: Sequence[np.ndarray] | None,
                 auto_reestimate: bool) -> None:
        if q0 is None:
            raise CellSizeError("q0 must give one start configuration per arm")
        qs = cell.check_configurations(q0, "q0")
        for arm, qi in zip(cell.arms, qs, strict=True):
            arm.check_within_limits(qi, name="q0")
        self.dt = positive_scalar(dt, "dt")
        self.cell = cell
        self.auto_reestimate = bool(auto_reestimate)
        resolvers = make_resolvers(resolver, cell.n)
        if len(resolvers) == 1:
            self._engines = [resolvers[0].engine(cell.arms, self.dt, qs, coupled=self._coupled)]
            self._blocks = [(0, b) for b in range(cell.n)]
        else:
            self._engines = [r.engine((a,), self.dt, (q,)) for r, a, q in zip(resolvers, cell.arms, qs, strict=True)]
            self._blocks = [(i, 0) for i in range(cell.n)]
        self.resolvers = tuple(resolvers[0] for _ in cell.arms) if len(resolvers) == 1 else tuple(resolvers)
        self.plan = CellPlan([self._engines[e].plans[b] for e, b in self._blocks], self.method)
        self._fused = len(self._engines) == 1 and isinstance(self._engines[0], CompiledEngine)
        # the compiled commit and result of a two-arm cell of the library's own classes (commit_pair)
        self._pair = (self._fused and type(self._engines[0]) is CompiledEngine and self._engines[0].same_q
                      and cell.n == 2 and type(cell) is Cell and all(type(a) is Arm for a in cell.arms))
        self._t = 0.0
        self._q_views: tuple[np.ndarray, ...] | None = None

    @property
    def resolver(self) -> Any:
        """The resolver of the first arm (all arms share it unless a sequence was given)."""
        return self.resolvers[0]

    @property
    def q_cmd(self) -> list[np.ndarray]:
        """Per arm, the commanded configuration (copies)."""
        return [self._engines[e].q[b].copy() for e, b in self._blocks]

    @property
    def q_cmd_views(self) -> tuple[np.ndarray, ...]:
        """Per arm, the commanded configuration ``(nq_i,)`` [rad or m] as read-only views, no copies.

        The values of :attr:`q_cmd`; the views change in place with every commit and reset (copy what must
        be kept). For the per-step readers (the safety layer) that only read the configuration of this step.
        """
        views = self._q_views
        if views is None:
            views = tuple(_read_only_view(self._engines[e].q[b]) for e, b in self._blocks)
            if all(self._engines[e].same_q for e, _ in self._blocks):  # the engines' arrays are never replaced
                self._q_views = views
        return views

    @property
    def qdot(self) -> list[np.ndarray]:
        """Per arm, the last committed rates (copies)."""
        return [self._engines[e].qdot[self._engines[e].slices[b]].copy() for e, b in self._blocks]

    def reset(self, q0: Sequence[np.ndarray]) -> None:
        """Restart every arm from ``q0`` (inside the limits) with zero rate."""
        qs = self.cell.check_configurations(q0, "q0")
        for arm, qi in zip(self.cell.arms, qs, strict=True):
            arm.check_within_limits(qi, name="q0")
        if len(self._engines) == 1:
            self._engines[0].reset(qs)
        else:
            for eng, qi in zip(self._engines, qs, strict=True):
                eng.reset((qi,))
        self._t = 0.0

    def update(self, q_measured: Sequence[np.ndarray] | None = None) -> None:
        """Kinematics of every arm at its readings (``(nq_i,)`` each), or at its commanded configuration."""
        if q_measured is None:
            for eng in self._engines:
                eng.update(None)
            return
        if len(q_measured) != self.cell.n:
            raise CellSizeError(f"q_measured must give one configuration per arm ({self.cell.n}); got "
                                f"{len(q_measured)}")
        qm = [checked_configuration(a, q) for a, q in zip(self.cell.arms, q_measured, strict=True)]
        if len(self._engines) == 1:
            self._engines[0].update(qm)
        else:
            for eng, q in zip(self._engines, qm, strict=True):
                eng.update((q,))

    def update_trusted(self, q_measured: Sequence[np.ndarray]) -> None:
        """:meth:`update` for one ``(nq_i,)`` configuration per arm the caller has validated (native float64)."""
        if self._fused:  # one engine over every arm: each arm's kinematics at its reading
            for arm, q in zip(self.cell.arms, q_measured, strict=True):
                arm.update_trusted(q)
            return
        if len(self._engines) == 1:
            self._engines[0].update(q_measured)
        else:
            for eng, q in zip(self._engines, q_measured, strict=True):
                eng.update((q,))

    def _twists(self, xdot_mrf: Any) -> Sequence[np.ndarray]:
        n = self.cell.n
        if _K is not None and _K.finite_matrix(xdot_mrf, n, 6):  # a valid (n, 6) array: as it is (its rows)
            return xdot_mrf
        if self.cell.mode == "joint" and np.ndim(xdot_mrf) == 2:  # one twist of the shared MRF per arm
            xs = as_array(xdot_mrf, (self.cell.n, 6), f"xdot_mrf (joint mode: one shared twist, or one per arm, "
                                                      f"({self.cell.n}, 6))")
            return tuple(np.ascontiguousarray(r) for r in xs)
        if self.cell.mode == "joint":
            x = checked_twist(xdot_mrf, "xdot_mrf (joint mode: one shared MRF twist)")
            return (x,) * self.cell.n
        xs = check_twists(self.cell, xdot_mrf)
        return tuple(np.ascontiguousarray(r) for r in xs)

    def solve(self, xdot_mrf: Any, coords: Coords = "crf") -> CellPlan:
        """Every arm's rates for the command.

        Joint mode: one ``(6,)`` twist of the shared MRF, or ``(n, 6)`` (one per arm, e.g. with each
        arm's own FMA correction added); separate mode: ``(n, 6)``, each relative to its own MRF.

        Raises:
            InputShapeError / NonFiniteInputError / FrameError: before any state changes.
        """
        cell = self.cell
        # a valid (n, 6) array (the control loop's command) goes to the kernel as it is (its rows)
        xs = xdot_mrf if _K is not None and _K.finite_matrix(xdot_mrf, cell.n, 6) else self._twists(xdot_mrf)
        if coords not in _COORDS:
            checked_coords(coords)  # raises FrameError
        coupled = self._coupled and cell.mode == "joint"
        if len(self._engines) == 1:
            self._engines[0].solve(xs, coords, coupled)
        else:
            for eng, x in zip(self._engines, xs, strict=True):
                eng.solve((x,), coords)
        self.plan.method = self._method_of_step() if self._coupled else self.method
        return self.plan

    def _method_of_step(self) -> str:
        if not self._coupled or all(b is None for e in self._engines for b in e.base):
            return self.method  # every arm's step was the kernel's own
        if any(p.path is Path.FALLBACK_REFERENCE for p in self.plan.plans):
            return "fallback_distributed"
        return self.method

    def commit(self, qdot: Sequence[np.ndarray] | None = None) -> CellStepResult:
        """Integrate every arm's solved rates, or ``qdot`` (one ``(nv_i,)`` per arm, clipped into its box).

        Raises:
            PhaseError: no solve since the last commit.
            CellSizeError / InputShapeError / NonFiniteInputError: malformed ``qdot`` (nothing changed).
        """
        if qdot is None and self._fused:  # the control loop's case: one compiled engine, its solved rates
            eng = self._engines[0]
            if not eng.solved:
                raise PhaseError("commit needs a solve first: call update(), solve(xdot_mrf) and then commit()")
            self._t += self.dt
            method = self.plan.method
            failure = self.plan.failure if method != self.method else ""
            cell = self.cell
            if self._pair and cell.mode == "joint":  # commit, divergence, mismatch and result: one compiled call
                a, b = cell.arms
                got = eng.commit_pair((a.update_values, b.update_values), _RESULT_TYPES, method, failure,
                                      (cell.position_tolerance, cell.angle_tolerance))
                if got is not None:
                    res, exceeds = got
                    if exceeds and self.auto_reestimate:  # as finish_step
                        res.reestimated = cell.reestimate(self._t) is not None
                    return res
            return finish_step(cell, eng.commit_batch(None), method, failure, self.auto_reestimate, self._t)
        if not all(e.solved for e in self._engines):
            raise PhaseError("commit needs a solve first: call update(), solve(xdot_mrf) and then commit()")
        if qdot is not None:
            if len(qdot) != self.cell.n:
                raise CellSizeError(f"qdot must give one rate vector per arm ({self.cell.n}); got {len(qdot)}")
            qdot = [as_vector(q, a.nv, f"qdot[{i}]") for i, (a, q) in enumerate(zip(self.cell.arms, qdot, strict=True))]
        if len(self._engines) == 1:
            return self._finish(self._engines[0].commit_batch(qdot))
        results: list[StepResult] = []
        for i, eng in enumerate(self._engines):
            results += eng.commit(None if qdot is None else (qdot[i],))
        return self._finish(StepBatch.of(results))

    def step(self, xdot_mrf: Any, coords: Coords = "crf",
             q_measured: Sequence[np.ndarray] | None = None) -> CellStepResult:
        """``update``, ``solve`` and ``commit`` in a row (all inputs checked before any state changes)."""
        xs = self._twists(xdot_mrf)
        if coords not in _COORDS:
            checked_coords(coords)
        if q_measured is not None and len(q_measured) != self.cell.n:
            raise CellSizeError(f"q_measured must give one configuration per arm ({self.cell.n}); got "
                                f"{len(q_measured)}")
        qm = None if q_measured is None else [checked_configuration(a, q)
                                              for a, q in zip(self.cell.arms, q_measured, strict=True)]
        if len(self._engines) == 1:
            eng = self._engines[0]
            coupled = self._coupled and self.cell.mode == "joint"
            if self._fused:
                for arm, q in zip(self.cell.arms, eng.q if qm is None else qm, strict=True):
                    arm.update_trusted(q)
                results = eng.step_all(xs, coords, coupled)
                self.plan.method = self.method if eng.last_code == 0 else self._method_of_step()
                return self._finish(results)
            eng.update(qm)
            eng.solve(xs, coords, coupled)
            eng.integrate()
            self.plan.method = self._method_of_step()
            return self._finish(StepBatch.of([eng.snapshot(b) for b in range(self.cell.n)]))
        else:
            results = []
            for i, (eng, x) in enumerate(zip(self._engines, xs, strict=True)):
                eng.update(None if qm is None else (qm[i],))
                eng.solve((x,), coords)
                eng.integrate()
                results.append(eng.snapshot(0))
        return self._finish(StepBatch.of(results))

    def _finish(self, results: StepBatch) -> CellStepResult:
        self._t += self.dt
        method = self.plan.method
        failure = self.plan.failure if method != self.method else ""
        return finish_step(self.cell, results, method, failure, self.auto_reestimate, self._t)


class DistributedCellController(CellControllerBase):
    """The paper's method: every arm solves the same MRF twist through its own Eq. 1, independently.

    Args:
        cell: the cell (its mode decides how twists are read, see :meth:`solve`).
        resolver: ``"qp"`` (a :class:`~qprate.resolvers.QPResolver`, compiled), ``"reference"``
            (a :class:`~qprate.resolvers.ReferenceResolver`, compiled), one resolver for every
            arm, or a sequence of one resolver per arm.
        dt: control period [s], > 0.
        q0: per arm, ``(nq_i,)`` start configuration inside its limits.
        auto_reestimate: after every joint-mode step, call :meth:`Cell.reestimate` (which acts
            only above the cell's tolerances).

    Raises:
        CellSizeError / InvalidParameterError / JointLimitError: before anything is built.
    """

    method = "distributed"

    def __init__(self, cell: Cell, resolver: ResolverSpec = "qp", dt: float = 2e-3,
                 q0: Sequence[np.ndarray] | None = None, *, auto_reestimate: bool = False) -> None:
        super().__init__(cell, resolver, dt, q0, auto_reestimate)


def finish_step(cell: Cell, results: StepBatch, method: str, failure: str, auto_reestimate: bool,
                t: float) -> CellStepResult:
    """Divergence, equality residual and optional re-estimation after a step (both controllers).

    The residual ``max_i |J_MRF,i qdot_i - J_MRF,1 qdot_1|_inf`` takes each arm's wrist twist
    shifted by Eq. 1 (:meth:`qprate.Arm.mrf_twist_values`, no MRF Jacobian).
    """
    if cell.mode == "joint":
        arms, qdots = cell.arms, results.qdot
        if len(arms) == 2 and _K is not None and type(cell) is Cell and type(arms[0]) is Arm \
                and type(arms[1]) is Arm:  # Cell.divergence and the mismatch below in one compiled call
            a, b = arms
            pos, ang, mismatch = _K.step_metrics2(
                a.world_R_wrist, a.world_p_wrist, a.wrist_M_mrf, a.wrist_twist_values(qdots[0]), a.mrf_lever,
                b.world_R_wrist, b.world_p_wrist, b.wrist_M_mrf, b.wrist_twist_values(qdots[1]), b.mrf_lever)
            div = Divergence(pos, ang)
        else:
            div = cell.divergence()
            mismatch = largest_difference([a.mrf_twist_values(qd) for a, qd in zip(arms, qdots, strict=True)])
        # reestimate acts only above the tolerances, judged on the same poses as div: skip it below them
        exceeds = div.position > cell.position_tolerance or div.angle > cell.angle_tolerance
        rec = cell.reestimate(t) if auto_reestimate and exceeds else None
    else:
        div, mismatch, rec = None, _NAN, None
    return CellStepResult(results.q_cmd, results.qdot, StepSolutions(results), method, div, mismatch, failure,
                          rec is not None)
