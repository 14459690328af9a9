"""The compiled step: :class:`CompiledEngine`, the default implementation of every control step.

Python does Pinocchio's kinematics (``computeJointJacobians``, ``updateFramePlacements``; the
kernel reads the joints' spatial Jacobian and the wrist pose in place), the frame rotation and
the objectives' gradients; everything else of the
specification in :mod:`qprate.qp.spec` (task axes, Eq. 1, box, conditioning, assembly, the DAQP
solve, verification, integration; or the reference mode's Eq. 2 / Eq. 7 rates) is one call into
``qprate._native._kernel`` (C, built at install time; DAQP's sources compiled in). A cell of
arms is one kernel with one block per arm; a coupled cell in joint mode is one QP with the
closed-chain equalities. A step the kernel rejects is solved again on the general path
(:class:`~qprate.qp.engine.StepEngine`) with the resolver's fallback backend, so results never
depend on the kernel alone. See ``docs/qp.md``.
"""

from __future__ import annotations

import operator
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..arm import Arm, Coords
from ..errors import QprateError
from ..objectives import combined_gradient
from .engine import StepEngine
from .step import SIGMA, StepBatch, StepResult

try:
    from .._native import _kernel
except ImportError as exc:  # pragma: no cover - only without a compiled build
    _kernel = None
    _IMPORT_ERROR: ImportError | None = exc
else:
    _IMPORT_ERROR = None

_perf = time.perf_counter
_VERSION = operator.attrgetter("definition_version")


class KernelUnavailableError(QprateError, ImportError):
    """The compiled kernel is not built (reinstall qprate with a C compiler present)."""


def kernel_available() -> bool:
    """Whether ``qprate._native._kernel`` was built and imports."""
    return _kernel is not None


def kernel_module() -> Any:
    """The compiled module ``qprate._native._kernel``.

    Raises:
        KernelUnavailableError: it is not built.
    """
    if _kernel is None:
        raise KernelUnavailableError(f"qprate's compiled kernel is not built: {_IMPORT_ERROR}")
    return _kernel


def rotation_source(arm: Arm, coords: str) -> tuple:
    """How to get ``k_R_World`` of ``coords`` each step from the arm's updated frame placements.

    Returns ``(0, R)`` with ``R`` None (World axes), a live view into the arm's data or a
    constant, or ``(1, World_R_Wrist live view, Wrist_R_MRF)`` for the MRF axes (a product per
    step). Valid until the arm's MRF or CRF is redefined (:attr:`Arm.definition_version`).
    """
    data, model = arm.data, arm.model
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


class CompiledEngine(StepEngine):
    """The step engine whose solve (and, fused, integration) is one compiled call.

    Args:
        arms, resolver, dt, q0: as :class:`~qprate.qp.engine.StepEngine`; the resolver's
            settings (mode, weights, ``rho``, ``mu``, threshold, acceleration limits,
            verification tolerance) are fixed into the kernel here.
        coupled: allow the coupled cell's closed-chain equalities (joint mode).

    Raises:
        KernelUnavailableError: the kernel is not built.
    """

    def __init__(self, arms: Sequence[Arm], resolver: Any, dt: float, q0: Sequence[np.ndarray], *,
                 coupled: bool = False) -> None:
        kernel = kernel_module()
        super().__init__(arms, resolver, dt, q0)
        self.H = np.zeros((self.n, self.n))
        self.g = np.zeros(self.n)

        qp = self.mode == "qp"
        a_max = resolver.acceleration_limits if qp else None
        weights = np.asarray(resolver.task_weights, dtype=float) if qp else np.ones(6)
        max_iter = 10 * self.n + 20
        self.kernel = kernel.RateKernel(
            tuple(a.nv for a in self.arms), self.q_min, self.q_max, self.v_max,
            None if a_max is None else np.tile(np.asarray(a_max, dtype=float), len(self.arms)),
            weights, float(resolver.nullspace_weight) if qp else 1.0, float(resolver.rho) if qp else 0.0,
            float(resolver.singular_threshold), float(resolver.verify_tol) if qp else 1e-7, int(max_iter),
            self.plan_qdot, self.lb, self.ub, self.H, self.g, self.flags, self.info, None,
            kernel.MODE_QP if qp else kernel.MODE_REFERENCE, bool(coupled), task_jacobians=self.jt,
            committed=self.qdot)
        self._accel = a_max is not None
        self._wrist_rot = tuple(a.data.oMf[a.wrist_id].rotation for a in self.arms)
        self._mrf_t = tuple(a.mrf_offset for a in self.arms)
        # live views into each arm's Pinocchio data: the joints' spatial Jacobian (World) and the wrist
        # origin; the kernel shifts the former to the wrist (no Jacobian copy per step)
        self._jac_world = tuple(a.data.J for a in self.arms)
        self._wrist_pos = tuple(a.data.oMf[a.wrist_id].translation for a in self.arms)
        self._rot_coords: str | None = None
        self._rot_versions: tuple = ()
        self._rot_src: tuple = ()
        self._rot_fixed: tuple | None = None
        self._objectives = tuple(resolver.objectives)
        self.last_code = 0

    def _rotations(self, coords: str) -> tuple:
        """Each arm's ``k_R_World`` for this step (views and constants cached per definition)."""
        if coords == self._rot_coords and tuple(map(_VERSION, self.arms)) == self._rot_versions:
            fixed = self._rot_fixed
            if fixed is not None:
                return fixed
            return tuple(s[1] if s[0] == 0 else (s[1] @ s[2]).T for s in self._rot_src)
        srcs = tuple(rotation_source(a, coords) for a in self.arms)
        self._rot_src = srcs
        self._rot_coords = coords
        self._rot_versions = tuple(map(_VERSION, self.arms))
        self._rot_fixed = tuple(s[1] for s in srcs) if all(s[0] == 0 for s in srcs) else None
        if self._rot_fixed is not None:
            return self._rot_fixed
        return tuple(s[1] if s[0] == 0 else (s[1] @ s[2]).T for s in self._rot_src)

    def solve(self, xdots: Sequence[np.ndarray], coords: Coords, coupled: bool = False,
              q_out: np.ndarray | None = None) -> None:
        """The kernel's solve; ``q_out`` (the stacked configuration) fuses the integration."""
        t0 = _perf()
        z = tuple(combined_gradient(self._objectives, a) for a in self.arms) if self._objectives else None
        q = self.qstack if self.same_q else self.coordinates_into_stack()
        # an (n_arms, 6) array goes to the kernel as it is (it reads row b for arm b), anything else as a tuple
        xs = xdots if type(xdots) is np.ndarray and xdots.ndim == 2 else tuple(xdots)
        rots = self._rot_fixed  # the constant rotations of the last step's axes, while the definitions hold
        if rots is None or coords != self._rot_coords or tuple(map(_VERSION, self.arms)) != self._rot_versions:
            rots = self._rotations(coords)
        code = self.kernel.step(self._jac_world, rots, self._wrist_rot, self._mrf_t, xs,
                                z, q, self.dt, self.qdot if self._accel else None, q_out, coupled, self._wrist_pos)
        self.last_code = code
        self.solve_time = _perf() - t0
        if code == 0:
            self.coupled = bool(coupled) and self.kernel.n_eq > 0
            base = self.base
            if base[0] is not None or base[-1] is not None or len(base) > 2:  # every block served by the kernel
                for b in range(len(base)):
                    base[b] = None
            self.solved = True
            if getattr(self.resolver, "recorder", None) is not None:
                self._record()
            return
        if code < 0:  # inputs are validated by the controllers; this is an internal error
            raise QprateError(f"compiled step refused its inputs (code {code}, argument {self.kernel.bad_arg}, "
                              f"arm {self.kernel.bad_block})")
        self.solve_general(xdots, coords, coupled, backend=self.resolver.fallback_backend(code == 2))
        if q_out is not None:
            self.integrate()

    def integrate(self) -> None:
        """:meth:`StepEngine.integrate <qprate.qp.engine.StepEngine.integrate>` in the kernel (``nq == nv`` arms).

        The kernel's integration of a fused step, applied to the rates in the plan buffer (as solved,
        or as the rate filters left them).
        """
        if self.same_q and self.kernel.integrate(self.qstack, self.dt) == 0:
            self.solved = False
            return
        super().integrate()

    def commit_batch(self, qdots: Sequence[np.ndarray] | None = None) -> StepBatch:
        """:meth:`StepEngine.commit_batch <qprate.qp.engine.StepEngine.commit_batch>`, compiled.

        The solved rates of ``nq == nv`` arms are integrated by the kernel in one call (the control
        loop's commit); given rates take the general path.
        """
        if qdots is None and self.same_q and self.kernel.integrate(self.qstack, self.dt) == 0:
            self.solved = False
            return self.batch()
        return super().commit_batch(qdots)

    def commit_pair(self, values: tuple, types: tuple, method: str, failure: str, tolerances: tuple) -> tuple | None:
        """:meth:`commit_batch` of a two-arm joint-mode cell and its step's result, in one compiled call.

        Args:
            values: per arm, :attr:`qprate.Arm.update_values` of this step's update.
            types: the result classes ``(StepBatch, StepSolutions, CellStepResult, Divergence)``.
            method: the result's method.
            failure: the result's failure (empty for none).
            tolerances: the cell's ``(position_tolerance [m], angle_tolerance [rad])``.

        Returns:
            ``(result, exceeds)``: the :class:`~qprate.multiarm.CellStepResult` (divergence of the MRF poses
            of this update, twist mismatch of the committed rates) and whether its divergence exceeds the
            tolerances; None (nothing done) when the kernel does not integrate (the caller's general path).
        """
        base, sl = self.base, self.slices
        got = _kernel.cell_commit2(self.kernel, self.qstack, self.dt, self.qdot, self._state, sl[0].stop,
                                   self._layout, self.threshold, self.solve_time, base[0], base[1],
                                   self.kernel.deferred_bits, values[0], values[1], *types, method, failure,
                                   *tolerances)
        if got is not None:
            self.solved = False
        return got

    def step(self, xdots: Sequence[np.ndarray], coords: Coords, coupled: bool = False) -> bool:
        """Solve and integrate in one call (nq == nv arms); returns whether the kernel integrated."""
        if not self.same_q:
            self.solve(xdots, coords, coupled)
            self.integrate()
            return False
        self.solve(xdots, coords, coupled, q_out=self.qstack)
        self.solved = False  # the kernel wrote the committed rates and configurations
        return True

    def step_one(self, x: np.ndarray, coords: Coords) -> StepResult:
        """:meth:`step` for a one-arm engine (kinematics updated), returning the :class:`StepResult`.

        The same computation as ``solve`` + ``integrate`` + ``snapshot``, with the per-step Python
        trimmed to the calls themselves (the control loop's hot path).
        """
        if not self.same_q:
            self.solve((x,), coords)
            self.integrate()
            return self.snapshot(0)
        z = (combined_gradient(self._objectives, self.arms[0]),) if self._objectives else None
        rots = self._rotations(coords)
        q = self.qstack
        t0 = _perf()
        code = self.kernel.step(self._jac_world, rots, self._wrist_rot, self._mrf_t, (x,), z, q, self.dt,
                                self.qdot if self._accel else None, q, False, self._wrist_pos)
        self.solve_time = _perf() - t0
        self.last_code = code
        if code != 0:
            self._fallback_step((x,), coords, code)
            return self.snapshot(0)
        if self.base[0] is not None:
            self.base[0] = None
        if self._recording:
            self._record()
        snap = (self._state.tobytes(), self._layout, 0, 0, self.n, self.kernel.deferred_bits & 1, self.threshold,
                None, None, self.solve_time)
        return StepResult(q.copy(), self.qdot.copy(), snap)

    def step_all(self, xdots: Sequence[np.ndarray], coords: Coords, coupled: bool) -> StepBatch:
        """:meth:`step` for every block (kinematics updated), returning one :class:`StepResult` per arm."""
        if not self.same_q:
            self.solve(xdots, coords, coupled)
            self.integrate()
            state = self._state.tobytes()
            return StepBatch.of([self.snapshot(b, None, state) for b in range(len(self.arms))])
        z = tuple(combined_gradient(self._objectives, a) for a in self.arms) if self._objectives else None
        q = self.qstack
        t0 = _perf()
        code = self.kernel.step(self._jac_world, self._rotations(coords), self._wrist_rot, self._mrf_t, xdots,
                                z, q, self.dt, self.qdot if self._accel else None, q, coupled, self._wrist_pos)
        self.solve_time = _perf() - t0
        self.last_code = code
        base = self.base
        if code == 0:
            self.coupled = coupled and self.kernel.n_eq > 0
            if base[0] is not None or base[-1] is not None or len(base) > 2:
                for b in range(len(base)):
                    base[b] = None
            if self._recording:
                self._record()
        else:
            if code < 0:
                raise QprateError(f"compiled step refused its inputs (code {code}, argument {self.kernel.bad_arg}, "
                                  f"arm {self.kernel.bad_block})")
            self.solve_general(xdots, coords, coupled, backend=self.resolver.fallback_backend(code == 2))
            self.integrate()
        self.solved = False
        return self.batch()

    def batch(self, scales: Sequence[float | None] | None = None) -> StepBatch:
        """:meth:`StepEngine.batch <qprate.qp.engine.StepEngine.batch>` for ``nq == nv`` arms (two arms unrolled)."""
        if not self.same_q:
            return super().batch(scales)
        base, st = self.base, self.solve_time
        bits, thr, layout, sl = self.kernel.deferred_bits, self.threshold, self._layout, self.slices
        if len(sl) == 2:  # the kernel's copies: q and qdot once each (the results hold views), the report bytes
            qs, qds, state = _kernel.batch_copies(self.qstack, self.qdot, self._state, sl[0].stop)
            s0, s1 = sl
            sc0, sc1 = (None, None) if scales is None else scales
            return StepBatch(qs, qds,
                             ((state, layout, 0, s0.start, s0.stop, base[0] is None and bool(bits & 1), thr, base[0],
                               sc0, st),
                              (state, layout, 1, s1.start, s1.stop, base[1] is None and bool(bits & 2), thr, base[1],
                               sc1, st)))
        state = self._state.tobytes()
        q_all, qd_all = self.qstack.copy(), self.qdot.copy()  # one copy each; the results hold views of them
        return StepBatch(tuple([q_all[s] for s in sl]), tuple([qd_all[s] for s in sl]),
                         tuple([(state, layout, b, s.start, s.stop, base[b] is None and bool(bits >> b & 1), thr,
                                 base[b], None if scales is None else scales[b], st) for b, s in enumerate(sl)]))

    @property
    def _recording(self) -> bool:
        return getattr(self.resolver, "recorder", None) is not None

    def _fallback_step(self, xdots: Sequence[np.ndarray], coords: Coords, code: int) -> None:
        """A step the kernel did not serve: the general path, then integration."""
        if code < 0:
            raise QprateError(f"compiled step refused its inputs (code {code}, argument {self.kernel.bad_arg}, "
                              f"arm {self.kernel.bad_block})")
        self.solve_general(xdots, coords, False, backend=self.resolver.fallback_backend(code == 2))
        self.integrate()

    def _record(self) -> None:
        from ..solvers import QPProblem

        for b, sl in enumerate(self.slices):
            problem = QPProblem(P=self.H[sl, sl].copy(), q=self.g[sl].copy(), lb=self.lb[sl].copy(),
                                ub=self.ub[sl].copy(), metadata={"robot": self.arms[b].name, "dof": self.arms[b].nv,
                                                                      "dt": self.dt})
            self.resolver.recorder(problem, self.solution(b))

    def last_problem(self) -> Any:
        """The last kernel step's stacked QP (with the closed-chain rows of a coupled step), copies."""
        from ..solvers import QPProblem

        if self.coupled:
            a = self.kernel.equalities()
            return QPProblem(P=self.H.copy(), q=self.g.copy(), A=a, b=np.zeros(a.shape[0]), lb=self.lb.copy(),
                             ub=self.ub.copy())
        return QPProblem(P=self.H.copy(), q=self.g.copy(), lb=self.lb.copy(), ub=self.ub.copy())

    def deferred(self, b: int) -> bool:
        """Whether the kernel proved block ``b``'s ``sigma_min`` above the threshold without computing it."""
        return self.base[b] is None and bool(self.kernel.deferred_bits >> b & 1)

    def sigma_min(self, b: int) -> float:
        """Block ``b``'s exact ``sigma_min`` (one SVD on request when it was only bounded)."""
        if self.deferred(b):
            return float(self.kernel.exact_sigma_min(b))
        return float(self.info[b, SIGMA])


class OneShot:
    """A one-arm kernel that solves a given :class:`~qprate.arm.TwistTask` (``resolve`` calls).

    The task's Jacobian and wrist twist are used as they are (no Eq. 1, no rotation).

    Args:
        arm: the arm (its limits fill the kernel).
        resolver: the resolver whose settings the kernel takes.
    """

    def __init__(self, arm: Arm, resolver: Any) -> None:
        self.arm = arm
        self.resolver = resolver
        self.engine = CompiledEngine((arm,), resolver, 1.0, (arm.neutral() if hasattr(arm, "neutral")
                                                              else np.zeros(arm.nv),))
        self._none = (None,)

    def solve(self, task: Any, q: np.ndarray | None, dt: float | None,
              qdot_prev: np.ndarray | None) -> Any:
        """The task's rates as a :class:`~qprate.qp.result.RateSolution`, or None when the kernel rejected it."""
        e = self.engine
        jac = np.ascontiguousarray(task.jacobian, dtype=float)
        target = np.ascontiguousarray(task.target, dtype=float)
        qc = np.zeros(self.arm.nv) if q is None else np.ascontiguousarray(q, dtype=float)
        step = 1.0 if dt is None else float(dt)
        if qdot_prev is not None and e._accel:
            e.qdot[:] = qdot_prev
        z = (combined_gradient(e._objectives, self.arm),) if e._objectives else None
        t0 = _perf()
        code = e.kernel.step((jac,), self._none, self._none, self._none, (target,), z, qc, step,
                             e.qdot if (e._accel and qdot_prev is not None) else None, None, False, None)
        e.solve_time = _perf() - t0
        if code < 0:
            raise QprateError(f"compiled step refused its inputs (code {code}, argument {e.kernel.bad_arg})")
        if code != 0:
            return None
        e.base[0] = None
        return e.solution(0)

    def problem(self) -> Any:
        """The last solved QP (copies)."""
        return self.engine.last_problem()
