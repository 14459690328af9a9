"""The rate-QP step as one compiled call: :class:`CompiledRateController`, :class:`CompiledCellController`.

Same QP, verification and fallbacks as :class:`~qprate.resolvers.FastQPResolver` (and so as
:class:`~qprate.resolvers.QPResolver`), but the per-step work after Pinocchio's kinematics
(task axes, Eq. 1, joint-rate box, conditioning, Hessian, DAQP solve, verification,
integration) is one call into ``qprate._native._kernel`` (C, built at install time; DAQP's C
sources are compiled in). Python does only Pinocchio's kinematics calls and the frame
rotation. A cell of arms is one kernel with one block per arm: its stacked QP is
block-diagonal with a box, so the kernel solves it block by block in the same call.

A step whose answer the kernel rejects, or whose Hessian is not positive definite, is
redone on the straightforward path (:meth:`FastQPResolver.resolve`, or
:meth:`QPResolver.resolve` with the configured backend for a Hessian that is not positive
definite), so results never depend on the kernel alone. Each step returns the same
:class:`CompiledStep` objects, refreshed in place: a real-time loop allocates nothing for its
results.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from .._checks import as_vector, positive_scalar
from ..arm import _COORDS, Arm, Coords
from ..errors import FrameError, InputShapeError, InvalidParameterError, QprateError
from ..limits import BoundsReport
from ..objectives import combined_gradient
from ..resolvers.fast_qp import BACKEND_NAME, FastQPResolver
from ..resolvers.result import Path, RateSolution
from ..solvers import QPProblem, Solution, SolverStatus

try:
    from .._native import _kernel
except ImportError as exc:  # pragma: no cover - only without a compiled build
    _kernel = None
    _IMPORT_ERROR: ImportError | None = exc
else:
    _IMPORT_ERROR = None

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# columns of the kernel's per-block info array
_SIGMA, _DAMPING, _TASK_ERROR, _KEPT, _DEFERRED, _STATUS = range(6)
_NOT_PD_BLOCK = 1.0


class KernelUnavailableError(QprateError, ImportError):
    """The compiled kernel is not built (reinstall with ``pip install -e .`` and a C compiler)."""


def kernel_available() -> bool:
    """Whether ``qprate._native._kernel`` was built and imports."""
    return _kernel is not None


def _checked_twist(xdot_mrf: object) -> np.ndarray:
    """``xdot_mrf`` as a finite ``(6,)`` float64 array, or the named error of a malformed one."""
    return np.ascontiguousarray(as_vector(xdot_mrf, 6, "xdot_mrf"))


def _rotation_source(arm: Arm, data: pin.Data, model: pin.Model, coords: str) -> tuple:
    """How to get ``k_R_World`` of ``coords`` each step from ``data`` (updated frame placements).

    Returns ``(0, R)`` with ``R`` None (World axes), a live view into ``data`` or a constant,
    or ``(1, World_R_Wrist live view, Wrist_R_MRF)`` for the MRF axes (a product per step).
    Valid until the arm's MRF or CRF is redefined (:attr:`Arm.definition_version`).
    """
    if coords == "world":
        return (0, None)
    wrist = data.oMf[model.getFrameId(arm.wrist_frame)]
    if coords == "wrist":
        return (0, wrist.rotation.T)
    if coords == "base":
        return (0, data.oMf[model.getFrameId(arm.base_frame)].rotation.T)
    if coords == "crf":
        frame = arm.crf_frame
        if frame is None:
            fixed = arm.crf_fixed_pose
            assert fixed is not None  # invariant of Arm: fixed or frame-attached
            rot = fixed.rotation.T.copy()
            rot.flags.writeable = False
            return (0, rot)
        return (0, data.oMf[model.getFrameId(frame)].rotation.T)
    return (1, wrist.rotation, arm.wrist_T_mrf.rotation.copy())


class CompiledStep:
    """Outcome of one arm's last compiled step, refreshed in place by every step.

    ``q_cmd``, ``qdot``, ``active_lower`` and ``active_upper`` are read-only views of the
    controller's buffers: copy them to keep a step's values past the next step.

    Attributes:
        q_cmd: ``(nv,)`` commanded joint angles after the step [rad].
        qdot: ``(nv,)`` commanded joint rates of the step [rad/s].
        active_lower: ``(nv,)`` joints at their lower rate bound.
        active_upper: ``(nv,)`` joints at their upper rate bound.
        path: :attr:`Path.QP` for a verified kernel answer, else the straightforward path's.
        fallback: the straightforward path's :class:`RateSolution` when it served the step.
    """

    __slots__ = ("_block", "_info", "_owner", "_sl", "active_lower", "active_upper", "fallback", "path",
                 "q_cmd", "qdot")

    def __init__(self, owner: _CompiledArms, block: int) -> None:
        self._owner = owner
        self._block = block
        sl = self._sl = owner.slices[block]
        self._info = owner._info[block]
        self.q_cmd = owner._q_view[sl]
        self.qdot = owner._qdot_view[sl]
        self.active_lower = owner._flags_view[0, sl]
        self.active_upper = owner._flags_view[1, sl]
        self.path = Path.QP
        self.fallback: RateSolution | None = None

    @property
    def sigma_min(self) -> float:
        """Smallest singular value of the task Jacobian.

        Outside the singular neighbourhood the kernel proves ``sigma_min >= threshold``
        without an SVD; the exact value is then computed here, on first request.
        """
        if self.fallback is not None:
            return self.fallback.sigma_min
        if self._info[_DEFERRED]:
            return float(self._owner._kernel.exact_sigma_min(self._block))
        return float(self._info[_SIGMA])

    @property
    def singular(self) -> bool:
        """Whether ``sigma_min`` was below the resolver's threshold."""
        if self.fallback is not None:
            return self.fallback.singular
        if self._info[_DEFERRED]:
            return False
        return bool(self._info[_SIGMA] < self._owner.resolver.singular_threshold)

    @property
    def damping(self) -> float:
        """``lambda^2`` of the step (0 outside the singular neighbourhood)."""
        return self.fallback.damping if self.fallback is not None else float(self._info[_DAMPING])

    @property
    def task_error(self) -> float:
        """``|J qdot - X|`` [mixed m/s, rad/s]."""
        return self.fallback.task_error if self.fallback is not None else float(self._info[_TASK_ERROR])

    @property
    def kept_rank(self) -> int:
        """Singular values kept by the rank rule (6 for a full-rank Jacobian of a redundant arm)."""
        return int(self._info[_KEPT])

    @property
    def conditioning(self) -> str:
        """How the kernel conditioned the step: ``"cholesky"`` or ``"svd"``.

        ``"cholesky"``: sigma_min proven above the threshold without an SVD; ``"svd"``: inside
        the singular neighbourhood, or an arm of fewer than 6 joints.
        """
        return "cholesky" if self._info[_DEFERRED] else "svd"

    @property
    def iterations(self) -> int:
        """DAQP iterations of the step (of the whole cell's QP for a cell)."""
        return int(self._owner._kernel.iterations)

    def solution(self) -> RateSolution:
        """The step as a :class:`RateSolution` (new arrays; allocates)."""
        if self.fallback is not None:
            return self.fallback
        o, sl = self._owner, self._sl
        grad = o.H[sl, sl] @ self.qdot + o.g[sl]
        qp = Solution(SolverStatus.SOLVED, self.qdot.copy(), z_box=-grad, iterations=self.iterations,
                      backend=BACKEND_NAME)
        return RateSolution(
            qdot=self.qdot.copy(), path=Path.QP, sigma_min=self.sigma_min, singular=self.singular,
            damping=self.damping, scaling=1.0, task_error=self.task_error,
            active_lower=self.active_lower.copy(), active_upper=self.active_upper.copy(), qp=qp,
            bounds=BoundsReport(o._flags[2, sl].copy(), o._flags[3, sl].copy()),
        )


class _CompiledArms:
    """State shared by the compiled controllers: one kernel, one block per arm."""

    def __init__(self, arms: Sequence[Arm], dt: float, q0: Sequence[np.ndarray],
                 resolver: FastQPResolver | None) -> None:
        if _kernel is None:
            raise KernelUnavailableError(f"qprate's compiled kernel is not built: {_IMPORT_ERROR}")
        arms, q0 = tuple(arms), tuple(q0)
        if not arms:
            raise InputShapeError("at least one arm is needed")
        if len(arms) != len(q0):
            raise InputShapeError(f"one start configuration per arm: {len(arms)} arms, {len(q0)} configurations")
        self.dt = positive_scalar(dt, "dt")
        q0 = tuple(a.check_within_limits(q, name="q0") for a, q in zip(arms, q0, strict=True))
        resolver = FastQPResolver() if resolver is None else resolver
        if not isinstance(resolver, FastQPResolver):
            raise InvalidParameterError(f"resolver must be a FastQPResolver; got {type(resolver).__name__}")
        if resolver.energy is not None:
            raise InvalidParameterError("the compiled controllers support the identity metric only "
                                        "(energy=None); use FastRateController for a metric")
        self.arms = arms
        self.resolver = resolver
        sizes = tuple(a.nv for a in arms)
        n = self.n = int(sum(sizes))
        edges = np.cumsum([0, *sizes])
        self.slices = tuple(slice(int(a), int(b)) for a, b in itertools.pairwise(edges))
        self._q = np.concatenate(q0)
        self._qdot = np.zeros(n)
        self.lb = np.zeros(n)
        self.ub = np.zeros(n)
        self.H = np.zeros((n, n))
        self.g = np.zeros(n)
        self._flags = np.zeros((4, n), dtype=bool)
        self._info = np.zeros((len(arms), 6))
        a_max = resolver.acceleration_limits
        max_iter = resolver.max_iter if resolver.max_iter is not None else 10 * n + 20

        def cat(attr: str) -> np.ndarray:
            return np.concatenate([np.asarray(getattr(a, attr), dtype=float) for a in arms])

        self._kernel_args = (
            sizes, cat("q_min"), cat("q_max"), cat("v_max"),
            None if a_max is None else np.tile(np.asarray(a_max, dtype=float), len(arms)),
            np.asarray(resolver.task_weights, dtype=float), float(resolver.nullspace_weight),
            float(resolver.rho), float(resolver.singular_threshold), float(resolver.verify_tol), int(max_iter),
            self._qdot, self.lb, self.ub, self.H, self.g, self._flags, self._info,
        )
        self._kernel = self._make_kernel(None)
        self._accel = a_max is not None
        # live views into each arm's Pinocchio data and MRF definition
        self._wrist_rot = tuple(a.data.oMf[a.wrist_id].rotation for a in arms)
        self._mrf_t = tuple(a.mrf_offset for a in arms)
        self._q_arm = tuple(self._q[s] for s in self.slices)
        self._q_view = self._q.view()
        self._q_view.flags.writeable = False
        self._qdot_view = self._qdot.view()
        self._qdot_view.flags.writeable = False
        self._flags_view = self._flags.view()
        self._flags_view.flags.writeable = False
        self._results = tuple(CompiledStep(self, b) for b in range(len(arms)))

    def _make_kernel(self, columns: tuple | None) -> object:
        """A kernel over this controller's buffers; ``columns`` maps joints to Jacobian columns."""
        return _kernel.RateKernel(*self._kernel_args, columns)

    def last_problem(self) -> QPProblem:
        """The last step's QP (the cell's block-diagonal stacked QP) in ``P q lb ub`` form (copies)."""
        return QPProblem(P=self.H.copy(), q=self.g.copy(), lb=self.lb.copy(), ub=self.ub.copy())

    def _fallback(self, xdots: Sequence[np.ndarray], coords: Coords) -> None:
        """Serve the step on the straightforward path, arm by arm (arms already updated)."""
        qdot_prev = self._qdot if self._accel else None
        for b, (arm, sl, x) in enumerate(zip(self.arms, self.slices, xdots, strict=True)):
            task = arm.task(x, coords)
            not_pd = self._info[b, _STATUS] == _NOT_PD_BLOCK
            res = self.resolver.general if not_pd else self.resolver
            sol = res.resolve(arm, task, self._q_arm[b], self.dt, None if qdot_prev is None else qdot_prev[sl])
            self._qdot[sl] = sol.qdot
            self._q[sl] += sol.qdot * self.dt
            self._flags[0, sl] = sol.active_lower
            self._flags[1, sl] = sol.active_upper
            if sol.bounds is not None:
                self._flags[2, sl] = sol.bounds.recovering
                self._flags[3, sl] = sol.bounds.acceleration_dropped
            r = self._results[b]
            r.path, r.fallback = sol.path, sol


class CompiledRateController(_CompiledArms):
    """One arm's rate controller whose QP step is one compiled call.

    Same step as :class:`~qprate.RateController` with a :class:`FastQPResolver`:
    kinematics at the measured (or commanded) angles, task from the commanded MRF twist,
    the verified box QP, ``q+ = q + qdot dt``.

    Args:
        arm: the arm (its MRF and CRF may be redefined at any time; read every step).
        dt: control period [s], > 0.
        q0: ``(nv,)`` start configuration inside the joint limits [rad].
        resolver: the QP settings (task weights, ``rho``, ``mu``, singular threshold,
            objectives, acceleration limits, verification tolerance); default
            ``FastQPResolver()``. A joint-rate energy metric is not supported here.

    Raises:
        KernelUnavailableError: the compiled kernel is not built.
        InvalidParameterError: ``dt <= 0`` or a resolver with an energy metric.
        JointLimitError: ``q0`` outside the limits.
    """

    def __init__(self, arm: Arm, dt: float, q0: np.ndarray, resolver: FastQPResolver | None = None) -> None:
        super().__init__((arm,), dt, (q0,), resolver)
        self.arm = arm
        self.nv = arm.nv
        self.result = self._results[0]
        self._model, self._data, self._wrist = arm.model, arm.data, arm.wrist_id
        self._rw1 = self._wrist_rot
        self._t1 = self._mrf_t
        self._rot_key: tuple[str, int] | None = None
        self._rot_src: tuple = (0, None)

    @property
    def q_cmd(self) -> np.ndarray:
        """``(nv,)`` commanded joint angles [rad] (a copy)."""
        return self._q.copy()

    @property
    def qdot(self) -> np.ndarray:
        """``(nv,)`` last commanded joint rates [rad/s] (a copy)."""
        return self._qdot.copy()

    def reset(self, q0: np.ndarray, qdot0: np.ndarray | None = None) -> None:
        """Restart from ``q0`` (inside the limits) with rate ``qdot0`` (default zero).

        Args:
            q0: ``(nv,)`` configuration [rad].
            qdot0: ``(nv,)`` previous commanded rates [rad/s] (they matter only with
                acceleration limits), or None for rest.

        Raises:
            JointLimitError / InputShapeError / NonFiniteInputError: malformed input (nothing changed).
        """
        q0 = self.arm.check_within_limits(q0, name="q0")
        qd = np.zeros(self.nv) if qdot0 is None else as_vector(qdot0, self.nv, "qdot0")
        np.copyto(self._q, q0)
        np.copyto(self._qdot, qd)

    def step(self, xdot_mrf: np.ndarray, coords: Coords = "crf",
             q_measured: np.ndarray | None = None) -> CompiledStep:
        """One control step (see the class docstring).

        Args:
            xdot_mrf: ``(6,)`` commanded MRF twist relative to Base in ``coords`` [m/s, rad/s].
            coords: axes of ``xdot_mrf`` and of the task.
            q_measured: ``(nv,)`` encoder readings [rad] for the kinematics, or None to use the
                commanded angles.

        Returns:
            :attr:`result`, refreshed.

        Raises:
            InputShapeError / NonFiniteInputError / FrameError: malformed input (nothing changed).
        """
        arm = self.arm
        # every input is checked before the first state change (the arm's kinematics)
        if _kernel.first_bad_twist(xdot_mrf) >= 0:
            xdot_mrf = _checked_twist(xdot_mrf)
        q = self._q
        if q_measured is None:
            q_kin = q
        else:
            q_kin = q_measured
            if not _kernel.finite_vector(q_kin, self.nv):
                q_kin = arm.check_configuration(q_measured, "q_measured")
        if coords not in _COORDS:
            raise FrameError(f"coordinates {coords!r} unknown; allowed: {', '.join(_COORDS)}")
        arm.update_trusted(q_kin)
        key = (coords, arm.definition_version)
        if key != self._rot_key:
            self._rot_src, self._rot_key = _rotation_source(arm, self._data, self._model, coords), key
        src = self._rot_src
        rot = src[1] if src[0] == 0 else (src[1] @ src[2]).T
        jw = pin.getFrameJacobian(self._model, self._data, self._wrist, _LWA)
        z = (combined_gradient(self.resolver.objectives, arm),) if self.resolver.objectives else None
        code = self._kernel.step((jw,), (rot,), self._rw1, self._t1, (xdot_mrf,), z, q, self.dt,
                                 self._qdot if self._accel else None, q)
        res = self.result
        if code == 0:
            res.path = Path.QP
            res.fallback = None
        else:
            self._fallback((xdot_mrf,), coords)
        return res


class CompiledCellController(_CompiledArms):
    """Several arms of a cell stepped as one compiled QP (one block per arm).

    The cell's stacked QP (as :class:`~qprate.fast.StackedFastController` builds it) is
    block-diagonal with one block per arm and a box; the kernel assembles every block,
    solves each block with its own DAQP workspace (the stacked optimum, since the blocks are
    independent) and verifies it block by block, all in one call.

    Kinematics: with ``cell_model`` (the Pinocchio model all the arms were reduced from, e.g.
    the cell's URDF), one ``computeJointJacobians`` on the whole cell serves every arm (the
    kernel picks each arm's columns); the arms' own models are then *not* updated by
    :meth:`step` (call :meth:`Arm.update` before querying them). Without it, each arm is
    updated through its own model.

    Args:
        arms: the arms of the cell (each its own reduced model).
        dt: control period [s], > 0.
        q0: one ``(nv_i,)`` start configuration per arm [rad].
        resolver: the QP settings every arm uses (default ``FastQPResolver()``).
        cell_model: the cell's full model, holding every arm's joints and frames under the
            same names; its other joints stay at their neutral values.

    Raises:
        InvalidParameterError: ``cell_model`` lacks an arm's joints or frames, or its
            kinematics differ from an arm's own model (e.g. other locked values).
    """

    def __init__(self, arms: Sequence[Arm], dt: float, q0: Sequence[np.ndarray],
                 resolver: FastQPResolver | None = None, cell_model: pin.Model | None = None) -> None:
        super().__init__(arms, dt, q0, resolver)
        self.results = self._results
        self._rot_key: tuple | None = None
        self._rot_src: tuple = ()
        self._rot_fixed: tuple | None = None
        self.cell_model = cell_model
        if cell_model is None:
            self._kin = tuple((a, a.model, a.data, a.wrist_id) for a in self.arms)
            return
        self._cm, self._cd = cell_model, cell_model.createData()
        idx_q, columns = [], []
        for a in self.arms:
            ids = []
            for name in a.joint_names:
                if not cell_model.existJointName(name):
                    raise InvalidParameterError(f"cell_model has no joint {name!r} of arm {a.name!r}")
                j = cell_model.getJointId(name)
                if cell_model.nqs[j] != 1 or cell_model.nvs[j] != 1:
                    raise InvalidParameterError(f"cell_model joint {name!r} is not a 1-dof joint")
                idx_q.append(cell_model.idx_qs[j])
                ids.append(cell_model.idx_vs[j])
            for frame in (a.base_frame, a.wrist_frame):
                if not cell_model.existFrame(frame):
                    raise InvalidParameterError(f"cell_model has no frame {frame!r} of arm {a.name!r}")
            columns.append((cell_model.nv, *ids))
        self._idx_q = np.array(idx_q, dtype=np.intp)
        self._q_full = pin.neutral(cell_model)
        self._wfid = tuple(cell_model.getFrameId(a.wrist_frame) for a in self.arms)
        self._kernel = self._make_kernel(tuple(columns))
        self._wrist_rot = tuple(self._cd.oMf[f].rotation for f in self._wfid)
        # the cell model must reproduce every arm's own kinematics
        self._q_full[self._idx_q] = self._q
        pin.computeJointJacobians(cell_model, self._cd, self._q_full)
        pin.updateFramePlacements(cell_model, self._cd)
        for a, qa, f in zip(self.arms, self._q_arm, self._wfid, strict=True):
            a.update(qa)
            err = float(np.max(np.abs((a.world_T_wrist.inverse() * self._cd.oMf[f]).homogeneous - np.eye(4))))
            if not err <= 1e-9:
                raise InvalidParameterError(
                    f"cell_model's wrist pose of arm {a.name!r} differs from the arm's own model by {err:.3g} "
                    "(allowed 1e-9): the arm was reduced from another model or with other locked joint values"
                )

    @property
    def q_cmd(self) -> np.ndarray:
        """``(n,)`` stacked commanded joint angles [rad] (a copy)."""
        return self._q.copy()

    def _rotations(self, coords: str) -> tuple:
        """Each arm's ``k_R_World`` for this step (views and constants cached per definition)."""
        key = (coords, [a.definition_version for a in self.arms])
        if key != self._rot_key:
            if self.cell_model is None:
                srcs = tuple(_rotation_source(a, a.data, a.model, coords) for a in self.arms)
            else:
                srcs = tuple(_rotation_source(a, self._cd, self._cm, coords) for a in self.arms)
            self._rot_src, self._rot_key = srcs, key
            self._rot_fixed = tuple(s[1] for s in srcs) if all(s[0] == 0 for s in srcs) else None
        if self._rot_fixed is not None:
            return self._rot_fixed
        return tuple(s[1] if s[0] == 0 else (s[1] @ s[2]).T for s in self._rot_src)

    def step(self, xdot_mrf: Sequence[np.ndarray], coords: Coords = "crf") -> tuple[CompiledStep, ...]:
        """One step of every arm; ``xdot_mrf`` holds one ``(6,)`` twist per arm [m/s, rad/s].

        Every twist is checked before any state changes, so a malformed one changes nothing.

        Returns:
            :attr:`results`, one :class:`CompiledStep` per arm, refreshed.

        Raises:
            InputShapeError / NonFiniteInputError / FrameError: a malformed twist, the wrong number
                of twists, or unknown coordinates.
        """
        if len(xdot_mrf) != len(self.arms):
            raise InputShapeError(f"one twist per arm: {len(self.arms)} arms, {len(xdot_mrf)} twists")
        xs = tuple(xdot_mrf)
        if _kernel.first_bad_twist(xs) >= 0:
            xs = tuple(_checked_twist(x) for x in xs)
        if coords not in _COORDS:
            raise FrameError(f"coordinates {coords!r} unknown; allowed: {', '.join(_COORDS)}")
        q = self._q
        if self.cell_model is None:
            jws = []
            for (arm, model, data, wid), qa in zip(self._kin, self._q_arm, strict=True):
                arm.update_trusted(qa)
                jws.append(pin.getFrameJacobian(model, data, wid, _LWA))
            jws = tuple(jws)
        else:
            cm, cd = self._cm, self._cd
            self._q_full[self._idx_q] = q
            pin.computeJointJacobians(cm, cd, self._q_full)
            pin.updateFramePlacements(cm, cd)
            jws = tuple(pin.getFrameJacobian(cm, cd, f, _LWA) for f in self._wfid)
        rots = self._rotations(coords)
        objectives = self.resolver.objectives
        if objectives:
            if self.cell_model is not None:
                for a, qa in zip(self.arms, self._q_arm, strict=True):
                    a.update_trusted(qa)  # the objectives read the arms' own kinematics
            z = tuple(combined_gradient(objectives, a) for a in self.arms)
        else:
            z = None
        code = self._kernel.step(jws, rots, self._wrist_rot, self._mrf_t, xs, z, q, self.dt,
                                 self._qdot if self._accel else None, q)
        if code == 0:
            for r in self._results:
                r.path = Path.QP
                r.fallback = None
        else:
            if self.cell_model is not None:
                for a, qa in zip(self.arms, self._q_arm, strict=True):
                    a.update_trusted(qa)  # the straightforward path works on the arms' models
            self._fallback(xs, coords)
        return self._results
