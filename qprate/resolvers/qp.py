"""QP mode: the per-step rate QP of ``docs/qp.md``, solved by the compiled step by default.

:class:`QPResolver` holds the settings of the specification (:mod:`qprate.qp.spec`): task
weights, ``rho``, the null-space weight ``mu``, the singular threshold, the Eq. 7 objectives, an
optional joint-rate energy metric, acceleration limits and the verification tolerance. With the
default ``backend="compiled"`` every step runs in the compiled kernel
(:mod:`qprate.qp.compiled`); a named backend (``"proxqp_dense"``, ``"osqp"``,
``"qpsolvers:NAME"``, ``"casadi:NAME"``, ...) solves the same problem, built in Python, for
studies and replay. A joint-rate energy metric is solved on the general path (the compiled step
has the identity metric only).

Every answer is verified against the box and the KKT conditions before use; a rejected answer
is solved again by the fallback backend (compiled mode), then replaced by the reference rates
scaled into the box, then by zero rate (projected into the box);
:attr:`~qprate.qp.result.RateSolution.path` says which.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .._checks import nonnegative_vector, positive_scalar
from ..arm import Arm, TwistTask
from ..errors import JointLimitError
from ..limits import BoundsReport, JointBounds
from ..objectives import ConfigurationObjective, JointRateEnergy, combined_gradient
from ..qp import spec
from ..qp.compiled import OneShot
from ..qp.result import Path, RateSolution
from ..solvers import QPBackend, QPProblem, make_backend, verify

COMPILED = "compiled"


class QPResolver:
    """Rate QP with joint position, velocity and optional acceleration bounds.

    Args:
        backend: ``"compiled"`` (default: the compiled step, DAQP inside), a registry name
            (``"proxqp_dense"``, ``"osqp"``, ``"qpsolvers:NAME"``, ``"casadi:NAME"``, ...) or a
            :class:`~qprate.solvers.QPBackend`.
        task_weights: ``(6,)`` per-axis weights ``W`` in the task's coordinates, >= 0.
        rho: joint-rate damping (>= 0); 0 reproduces the reference mode exactly where
            ``docs/qp.md`` says.
        nullspace_weight: ``mu`` > 0, weight of the null-space objective term.
        singular_threshold: ``sigma_min`` below which the singular-neighbourhood damping acts, > 0.
        objectives: Eq. 7 objectives with their gains.
        energy: joint-rate energy metric (default identity). The compiled step has the identity
            metric only: with a metric the problem is built in Python and solved by ``fallback``
            (or by the named ``backend``).
        acceleration_limits: ``(nv,)`` [rad/s^2] or None.
        verify_tol: accepted bound violation of an answer before it is rejected [rad/s].
        recorder: called as ``recorder(problem, solution)`` after every step with the step's
            :class:`~qprate.solvers.QPProblem` and :class:`RateSolution`; None records nothing.
        fallback: the backend that solves a step the compiled kernel rejects (a name or a
            :class:`~qprate.solvers.QPBackend`; default ``"proxqp_dense"``).

    Raises:
        InvalidParameterError / JointLimitError / SolverUnavailableError: malformed settings.
    """

    mode = "qp"

    def __init__(
        self,
        backend: QPBackend | str = COMPILED,
        *,
        task_weights: np.ndarray | None = None,
        rho: float = 0.0,
        nullspace_weight: float = 1e-2,
        singular_threshold: float = 0.04,
        objectives: Sequence[ConfigurationObjective] = (),
        energy: JointRateEnergy | None = None,
        acceleration_limits: np.ndarray | None = None,
        verify_tol: float = 1e-7,
        recorder: Callable[[QPProblem, RateSolution], None] | None = None,
        fallback: QPBackend | str = "proxqp_dense",
    ) -> None:
        self.task_weights = nonnegative_vector(np.ones(6) if task_weights is None else task_weights, 6,
                                               "task_weights")
        self.rho = positive_scalar(rho, "rho", allow_zero=True)
        self.nullspace_weight = positive_scalar(nullspace_weight, "nullspace_weight")
        self.singular_threshold = positive_scalar(singular_threshold, "singular_threshold")
        self.objectives = tuple(objectives)
        self.energy = energy
        self.acceleration_limits = _acceleration_limits(acceleration_limits)
        self.verify_tol = positive_scalar(verify_tol, "verify_tol")
        self.recorder = recorder
        if isinstance(backend, str) and backend == COMPILED and energy is not None:
            backend = fallback  # the compiled step has the identity metric only (see the class docstring)
        if isinstance(backend, str) and backend == COMPILED:
            self.backend: QPBackend | None = None
            self._fallback_spec: QPBackend | str = fallback
        else:
            self.backend = make_backend(backend) if isinstance(backend, str) else backend
            self._fallback_spec = self.backend
        self.compiled = self.backend is None
        self._general: QPBackend | None = None if self.compiled else self.backend
        self._bounds: weakref.WeakKeyDictionary[Arm, JointBounds] = weakref.WeakKeyDictionary()
        self._once: weakref.WeakKeyDictionary[Arm, OneShot] = weakref.WeakKeyDictionary()

    @property
    def backend_name(self) -> str:
        """``"compiled"`` or the named backend's name."""
        return COMPILED if self.backend is None else str(getattr(self.backend, "name", type(self.backend).__name__))

    @property
    def general_backend(self) -> QPBackend:
        """The backend of the general path: the named one, or the compiled mode's fallback."""
        if self._general is None:
            fb = self._fallback_spec
            self._general = make_backend(fb) if isinstance(fb, str) else fb
        return self._general

    def fallback_backend(self, not_positive_definite: bool = False) -> QPBackend:
        """The backend that solves a step the compiled kernel rejected."""
        return self.general_backend

    # ------------------------------------------------------------------ the specification
    def bounds_for(self, arm: Arm) -> JointBounds:
        """The joint bounds used for ``arm`` (built once per arm)."""
        bounds = self._bounds.get(arm)
        if bounds is None:
            bounds = self._bounds[arm] = JointBounds.from_arm(arm, self.acceleration_limits)
        return bounds

    def build(self, arm: Arm, task: TwistTask, q: np.ndarray, dt: float,
              qdot_prev: np.ndarray | None = None) -> tuple[QPProblem, BoundsReport, float, float]:
        """The step's QP (:func:`qprate.qp.spec.rate_qp`), its bounds report, ``sigma_min`` and ``lambda^2``.

        Args:
            arm: updated at the configuration the Jacobian is taken at.
            task: from :meth:`~qprate.Arm.task`.
            q: ``(nv,)`` joint coordinates the rates are integrated from [rad or m].
            dt: control period [s], > 0.
            qdot_prev: previous commanded rates, for acceleration bounds.
        """
        lb, ub, report = self.bounds_for(arm).box(q, dt, qdot_prev)
        metric = None if self.energy is None else self.energy.metric(arm)
        z = combined_gradient(self.objectives, arm) if self.objectives else None
        problem, info = spec.rate_qp(task.jacobian, task.target, lb, ub, z, weights=self.task_weights, rho=self.rho,
                                     mu=self.nullspace_weight, threshold=self.singular_threshold, metric=metric)
        problem.metadata.update({"robot": arm.name, "dof": arm.nv, "dt": dt})
        return problem, report, info.sigma_min, info.damping

    def reference_unbounded(self, arm: Arm, task: TwistTask) -> np.ndarray:
        """The reference mode's rates (same threshold, objectives and metric) before any scaling."""
        metric = None if self.energy is None else self.energy.metric(arm)
        z = combined_gradient(self.objectives, arm) if self.objectives else None
        return spec.reference_rates(task.jacobian, task.target, z, self.singular_threshold, metric)[0]

    # ------------------------------------------------------------------ solving
    def resolve(self, arm: Arm, task: TwistTask, q: np.ndarray, dt: float,
                qdot_prev: np.ndarray | None = None) -> RateSolution:
        """Joint rates for ``task`` (arm updated), by the compiled step or the named backend."""
        if self.compiled:
            once = self._once.get(arm)
            if once is None:
                once = self._once[arm] = OneShot(arm, self)
            sol = once.solve(task, q, dt, qdot_prev)
            if sol is not None:
                if self.recorder is not None:
                    self.recorder(once.problem(), sol)
                return sol
            return self.resolve_general(arm, task, q, dt, qdot_prev, backend=self.general_backend)
        return self.resolve_general(arm, task, q, dt, qdot_prev)

    def resolve_general(self, arm: Arm, task: TwistTask, q: np.ndarray, dt: float,
                        qdot_prev: np.ndarray | None = None, *, backend: QPBackend | None = None) -> RateSolution:
        """The specification built in Python and solved by ``backend`` (default: the general backend)."""
        t0 = time.perf_counter()
        problem, report, sigma_min, damping = self.build(arm, task, q, dt, qdot_prev)
        lb, ub = problem.lb, problem.ub
        assert lb is not None and ub is not None  # built with a box above
        solver = self.general_backend if backend is None else backend
        solution = solver.solve(problem)
        verdict = verify(problem, solution, self.verify_tol)
        scaling = 1.0
        if verdict.ok:
            qdot, path, failure = np.clip(solution.x, lb, ub), Path.QP, ""
        else:
            failure = verdict.reason
            with np.errstate(over="ignore", invalid="ignore"):  # an enormous command: zero rate below
                fallback = self.reference_unbounded(arm, task)
            qdot, scaling = spec.scale_into_box(fallback, lb, ub)
            path = Path.FALLBACK_REFERENCE
            if scaling == 0.0:
                path = Path.ZERO
        tol = 1e-9 * np.maximum(1.0, np.abs(lb))
        result = RateSolution(
            qdot=qdot, path=path, sigma_min=sigma_min, singular=sigma_min < self.singular_threshold,
            damping=damping, scaling=scaling, task_error=float(np.linalg.norm(task.jacobian @ qdot - task.target)),
            active_lower=qdot <= lb + tol, active_upper=qdot >= ub - np.maximum(tol, 1e-9 * np.abs(ub)),
            solve_time=time.perf_counter() - t0, qp=solution, failure=failure, bounds=report,
        )
        if self.recorder is not None:
            self.recorder(problem, result)
        return result

    def engine(self, arms: Sequence[Arm], dt: float, q0: Sequence[np.ndarray], *, coupled: bool = False) -> Any:
        """The step engine of a controller over ``arms`` (compiled unless a named backend is set)."""
        from ..qp.compiled import CompiledEngine
        from ..qp.engine import StepEngine

        if self.compiled:
            return CompiledEngine(arms, self, dt, q0, coupled=coupled)
        return StepEngine(arms, self, dt, q0)

    def __repr__(self) -> str:
        return (f"QPResolver(backend={self.backend_name!r}, rho={self.rho}, nullspace_weight={self.nullspace_weight}, "
                f"singular_threshold={self.singular_threshold})")


def _acceleration_limits(acceleration_limits: Any) -> np.ndarray | None:
    if acceleration_limits is None:
        return None
    acc = np.asarray(acceleration_limits, dtype=float) if np.ndim(acceleration_limits) else None
    if acc is None or acc.ndim != 1 or not np.all(np.isfinite(acc)) or np.any(acc <= 0):
        raise JointLimitError(
            f"acceleration_limits must be a 1-D array of finite values > 0 [rad/s^2]; got {acceleration_limits!r}"
        )
    return acc
