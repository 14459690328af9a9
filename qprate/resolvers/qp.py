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

from .._checks import (
    MAX_THRESHOLD,
    MAX_VERIFY_TOL,
    MAX_WEIGHT,
    check_acceleration_length,
    ranged_scalar,
    ranged_vector,
)
from .._checks import acceleration_limits as checked_acceleration
from ..arm import Arm, TwistTask
from ..errors import InvalidParameterError
from ..limits import BoundsReport, JointBounds
from ..objectives import ConfigurationObjective, JointRateEnergy, combined_gradient
from ..objectives.base import checked_objectives
from ..qp import spec
from ..qp.compiled import OneShot
from ..qp.result import Path, RateSolution
from ..solvers import QPBackend, QPProblem, make_backend
from ..solvers.base import checked_solve

COMPILED = "compiled"


class QPResolver:
    """Rate QP with joint position, velocity and optional acceleration bounds.

    Args:
        backend: ``"compiled"`` (default: the compiled step, DAQP inside), a registry name
            (``"proxqp_dense"``, ``"osqp"``, ``"qpsolvers:NAME"``, ``"casadi:NAME"``, ...) or a
            :class:`~qprate.solvers.QPBackend` (an object with ``solve(problem)``); not None.
        task_weights: ``(6,)`` per-axis weights ``W`` in the task's coordinates (or one scalar),
            each in ``[0, 1e6]``.
        rho: joint-rate damping in ``[0, 1e6]``; 0 reproduces the reference mode exactly where
            ``docs/qp.md`` says.
        nullspace_weight: ``mu`` in ``(0, 1e6]``, weight of the null-space objective term.
        singular_threshold: ``sigma_min`` below which the singular-neighbourhood damping acts,
            in ``(0, 10]`` [mixed m and rad units].
        objectives: a sequence of Eq. 7 objectives with their gains (each gain in ``[0, 1e6]``);
            ``()`` for none.
        energy: joint-rate energy metric (default identity). The compiled step has the identity
            metric only: with a metric the problem is built in Python and solved by ``fallback``
            (or by the named ``backend``).
        acceleration_limits: ``(nv,)`` [rad/s^2 or m/s^2], each in ``(0, 1e6]``, or None; the
            length must match every arm the resolver controls (checked when a controller is built).
        verify_tol: accepted bound violation of an answer before it is rejected, in
            ``(0, 1e-3]`` [rad/s].

    The ranges (``qprate._checks.MAX_WEIGHT``, ``MAX_THRESHOLD``, ``MAX_VERIFY_TOL``,
    ``MAX_ACCELERATION``) keep every assembled QP finite for any finite command; on top of them
    every QP built in Python is checked finite (entries at most ``qprate._checks.QP_MAGNITUDE``)
    before a backend sees it, and a QP that is not falls back as an answer that failed
    verification (``docs/qp.md``, "Fallbacks") with the reason in ``failure``.
        recorder: called as ``recorder(problem, solution)`` after every step with the step's
            :class:`~qprate.solvers.QPProblem` and :class:`RateSolution`; None records nothing.
        fallback: the backend that solves a step the compiled kernel rejects (a name or a
            :class:`~qprate.solvers.QPBackend`; default ``"proxqp_dense"``).

    Raises:
        InvalidParameterError (:class:`~qprate.errors.SettingRangeError` out of range) /
            InputShapeError / NonFiniteInputError / SolverUnavailableError: malformed settings.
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
        self.task_weights = ranged_vector(np.ones(6) if task_weights is None else task_weights, 6, "task_weights",
                                          0.0, MAX_WEIGHT)
        self.rho = ranged_scalar(rho, "rho", 0.0, MAX_WEIGHT)
        self.nullspace_weight = ranged_scalar(nullspace_weight, "nullspace_weight", 0.0, MAX_WEIGHT, lo_open=True)
        self.singular_threshold = ranged_scalar(singular_threshold, "singular_threshold", 0.0, MAX_THRESHOLD,
                                                lo_open=True)
        self.objectives = checked_objectives(objectives)
        self.energy = checked_energy(energy)
        self.acceleration_limits = checked_acceleration(acceleration_limits)
        self.verify_tol = ranged_scalar(verify_tol, "verify_tol", 0.0, MAX_VERIFY_TOL, lo_open=True, unit="rad/s")
        if recorder is not None and not callable(recorder):
            raise InvalidParameterError(f"recorder must be callable or None; got {type(recorder).__name__}")
        self.recorder = recorder
        check_backend(backend, "backend")
        check_backend(fallback, "fallback")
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
        with np.errstate(over="ignore", invalid="ignore"):  # an enormous command: checked before any solver
            problem, info = spec.rate_qp(task.jacobian, task.target, lb, ub, z, weights=self.task_weights,
                                         rho=self.rho, mu=self.nullspace_weight, threshold=self.singular_threshold,
                                         metric=metric)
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
        solution, ok, reason = checked_solve(solver, problem, self.verify_tol)
        scaling = 1.0
        if ok:
            qdot, path, failure = np.clip(solution.x, lb, ub), Path.QP, ""
        else:
            failure = reason
            with np.errstate(over="ignore", invalid="ignore"):  # an enormous command: zero rate below
                fallback = self.reference_unbounded(arm, task)
            qdot, scaling = spec.scale_into_box(fallback, lb, ub)
            path = Path.FALLBACK_REFERENCE
            if scaling == 0.0:
                path = Path.ZERO
        at_lower, at_upper = spec.active_bounds(qdot, lb, ub)
        result = RateSolution(
            qdot=qdot, path=path, sigma_min=sigma_min, singular=sigma_min < self.singular_threshold,
            damping=damping, scaling=scaling, task_error=spec.task_error(task.jacobian, qdot, task.target),
            active_lower=at_lower, active_upper=at_upper,
            solve_time=time.perf_counter() - t0, qp=solution, failure=failure, bounds=report,
        )
        if self.recorder is not None:
            self.recorder(problem, result)
        return result

    def engine(self, arms: Sequence[Arm], dt: float, q0: Sequence[np.ndarray], *, coupled: bool = False) -> Any:
        """The step engine of a controller over ``arms`` (compiled unless a named backend is set)."""
        from ..qp.compiled import CompiledEngine
        from ..qp.engine import StepEngine

        for arm in arms:
            check_acceleration_length(self.acceleration_limits, arm.nv, arm.name)
        if self.compiled:
            return CompiledEngine(arms, self, dt, q0, coupled=coupled)
        return StepEngine(arms, self, dt, q0)

    def __repr__(self) -> str:
        return (f"QPResolver(backend={self.backend_name!r}, rho={self.rho}, nullspace_weight={self.nullspace_weight}, "
                f"singular_threshold={self.singular_threshold})")


def check_backend(backend: Any, name: str) -> None:
    """Raise :class:`~qprate.errors.InvalidParameterError` unless ``backend`` is a name or has ``solve``."""
    if isinstance(backend, str) or callable(getattr(backend, "solve", None)):
        return
    raise InvalidParameterError(f"{name} must be 'compiled', a backend name ('proxqp_dense', 'osqp', "
                                f"'qpsolvers:NAME', ...) or a QPBackend; got {type(backend).__name__}")


def checked_energy(energy: Any) -> JointRateEnergy | None:
    """``energy`` if it is None or a :class:`~qprate.objectives.JointRateEnergy`."""
    if energy is None or isinstance(energy, JointRateEnergy):
        return energy
    raise InvalidParameterError(f"energy must be a JointRateEnergy or None; got {type(energy).__name__}")
