"""Reference mode: the paper's resolved-rate inverse (Eq. 2 and Eq. 7), compiled by default.

* Square Jacobian proven outside the singular neighbourhood: Eq. 2 by Gaussian elimination.
* Redundant, outside the neighbourhood: Eq. 7, ``qdot = J^+ X + N z`` with ``z = sum c grad H``
  and the exact projector ``N = I - V_k^T V_k``.
* Inside the singular neighbourhood (``sigma_min < singular_threshold``): the SVD pseudoinverse
  with damped singular values ``s / (s^2 + lambda^2)``, ``lambda^2 = threshold^2 - sigma_min^2``,
  which keeps joint rates bounded (continuous with the exact inverse at the threshold), plus
  the null-space term.
* Finally the rates are scaled uniformly, preserving their direction, so that no joint exceeds
  its velocity limit; the factor is reported. Position limits are not enforced in this mode
  (the paper's method has none); the QP mode enforces them. A non-finite result (a finite but
  enormous command) gives zero rate.

The same rates are specified in :func:`qprate.qp.spec.reference_rates` (the tests' oracle) and
computed by the compiled kernel unless a joint-rate energy metric is given. See
``docs/equations.md`` and ``docs/qp.md``.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Sequence
from typing import Any

import numpy as np

from .._checks import MAX_THRESHOLD, ranged_scalar
from ..arm import Arm, TwistTask
from ..objectives import ConfigurationObjective, JointRateEnergy, combined_gradient
from ..objectives.base import checked_objectives
from ..qp import spec
from ..qp.compiled import OneShot
from ..qp.result import Path, RateSolution
from ..qp.spec import TaskAnalysis


class ReferenceResolver:
    """Eq. 2 / Eq. 7 with the damped SVD near singularities, then velocity scaling.

    Args:
        singular_threshold: switch to the damped SVD when the smallest singular value of the
            task Jacobian falls below this (mixed units of m and rad), in ``(0, 10]``.
        objectives: a sequence of Eq. 7 objectives ``H(q)`` with their gains ``c`` (each in
            ``[0, 1e6]``); ``()`` for none.
        energy: joint-rate energy metric for the weighted pseudoinverse (default identity;
            with a metric the rates are computed in Python).

    Raises:
        InvalidParameterError (:class:`~qprate.errors.SettingRangeError` out of range) /
            NonFiniteInputError: malformed settings (ranges as :class:`~qprate.resolvers.QPResolver`).
    """

    mode = "reference"
    acceleration_limits = None
    verify_tol = 1e-7

    def __init__(self, singular_threshold: float = 0.04,
                 objectives: Sequence[ConfigurationObjective] = (),
                 energy: JointRateEnergy | None = None) -> None:
        from .qp import checked_energy

        self.singular_threshold = ranged_scalar(singular_threshold, "singular_threshold", 0.0, MAX_THRESHOLD,
                                                lo_open=True)
        self.objectives = checked_objectives(objectives)
        self.energy = checked_energy(energy)
        self.compiled = energy is None
        self._once: weakref.WeakKeyDictionary[Arm, OneShot] = weakref.WeakKeyDictionary()

    def fallback_backend(self, not_positive_definite: bool = False) -> None:
        """The reference mode has no QP to reject; nothing falls back."""
        return None

    def unbounded_rates(self, arm: Arm, task: TwistTask) -> tuple[np.ndarray, Path, TaskAnalysis]:
        """Eq. 2 / Eq. 7 rates before velocity scaling, the path taken, and the analysis."""
        metric = None if self.energy is None else self.energy.metric(arm)
        z = combined_gradient(self.objectives, arm) if self.objectives else None
        return spec.reference_rates(task.jacobian, task.target, z, self.singular_threshold, metric)

    def resolve(self, arm: Arm, task: TwistTask, q: np.ndarray | None = None, dt: float | None = None,
                qdot_prev: np.ndarray | None = None) -> RateSolution:
        """Joint rates for ``task`` at the arm's updated configuration.

        ``q``, ``dt`` and ``qdot_prev`` are accepted for interface parity with the QP resolver
        and are not used (the reference mode ignores position limits).
        """
        if self.compiled:
            once = self._once.get(arm)
            if once is None:
                once = self._once[arm] = OneShot(arm, self)
            sol = once.solve(task, None, None, None)
            if sol is not None:
                return sol
        return self.resolve_general(arm, task)

    def resolve_general(self, arm: Arm, task: TwistTask, q: np.ndarray | None = None, dt: float | None = None,
                        qdot_prev: np.ndarray | None = None, *, backend: Any = None) -> RateSolution:
        """The rates of :func:`qprate.qp.spec.reference_rates`, computed in Python."""
        t0 = time.perf_counter()
        with np.errstate(over="ignore", invalid="ignore"):  # an enormous command: zero rate below
            qdot, path, info = self.unbounded_rates(arm, task)
        qdot, scaling = spec.velocity_scaled(qdot, np.asarray(arm.v_max, dtype=float))
        if scaling == 0.0:
            path = Path.ZERO
        at_limit = np.abs(qdot) >= arm.v_max * (1.0 - 1e-12)
        return RateSolution(
            qdot=qdot, path=path, sigma_min=info.sigma_min, singular=info.singular, damping=info.damping,
            scaling=scaling, task_error=spec.task_error(task.jacobian, qdot, task.target),
            active_lower=at_limit & (qdot < 0), active_upper=at_limit & (qdot > 0),
            solve_time=time.perf_counter() - t0,
        )

    def engine(self, arms: Sequence[Arm], dt: float, q0: Sequence[np.ndarray], *, coupled: bool = False) -> Any:
        """The step engine of a controller over ``arms`` (compiled unless an energy metric is set)."""
        from ..qp.compiled import CompiledEngine
        from ..qp.engine import StepEngine

        if self.compiled:
            return CompiledEngine(arms, self, dt, q0)
        return StepEngine(arms, self, dt, q0)

    def __repr__(self) -> str:
        return f"ReferenceResolver(singular_threshold={self.singular_threshold})"
