"""One arm's rate controller: commanded MRF twist -> joint rates -> commanded configuration.

The commanded configuration is integrated from the previous commanded one
(``pinocchio.integrate``), as the paper does, and is what a joint servo tracks. Kinematics are
evaluated at the measured configuration when it is given (encoder feedback), otherwise at the
commanded one. Every step runs the resolver's step engine: the compiled kernel by default
(:mod:`qprate.qp.compiled`), the general path for a named backend. The step has three public
phases, ``update``, ``solve`` and ``commit`` (:mod:`qprate.control.protocols`), so that a rate
filter such as the safety layer acts between them; ``step`` runs all three in one call. See
``docs/architecture.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._checks import as_vector, positive_scalar
from ..arm import _COORDS, Arm, Coords
from ..errors import FrameError, InvalidParameterError, PhaseError
from ..qp.compiled import CompiledEngine, kernel_available, kernel_module
from ..qp.step import RatePlan, StepResult

_K = kernel_module() if kernel_available() else None


def checked_twist(xdot: Any, name: str = "xdot_mrf") -> np.ndarray:
    """``xdot`` as a finite native ``(6,)`` float64 array, or the named error of a malformed one."""
    if _K is not None and _K.first_bad_twist(xdot) < 0:
        return xdot
    return np.ascontiguousarray(as_vector(xdot, 6, name))


def checked_coords(coords: Any) -> Coords:
    """``coords`` if it names a frame of :meth:`qprate.Arm.rotation_to`, else :class:`FrameError`."""
    if coords not in _COORDS:
        raise FrameError(f"coordinates {coords!r} unknown; allowed: {', '.join(_COORDS)}")
    return coords


def checked_configuration(arm: Arm, q: Any, name: str = "q_measured") -> np.ndarray:
    """A finite native ``(nq,)`` configuration of ``arm`` (validated and normalised by the arm)."""
    nq = int(getattr(arm, "nq", arm.nv))
    if _K is not None and nq == arm.nv and _K.finite_vector(q, nq):
        return q
    return np.ascontiguousarray(arm.check_configuration(q, name))


class RateController:
    """Resolved-rate control of one arm at a fixed period.

    Args:
        arm: the arm (its MRF and CRF define the commanded twist; read every step).
        resolver: :class:`~qprate.resolvers.QPResolver` or
            :class:`~qprate.resolvers.ReferenceResolver` (or any resolver with an ``engine``).
        dt: control period [s], > 0.
        q0: ``(nq,)`` start configuration, inside the joint limits [rad or m].

    Raises:
        InvalidParameterError: ``dt <= 0`` or a resolver without a step engine.
        JointLimitError: ``q0`` outside the joint limits.
    """

    def __init__(self, arm: Arm, resolver: Any, dt: float, q0: np.ndarray) -> None:
        self.dt = positive_scalar(dt, "dt")
        q0 = arm.check_within_limits(q0, name="q0")
        if not callable(getattr(resolver, "engine", None)):
            raise InvalidParameterError(f"resolver must be a qprate resolver (QPResolver, ReferenceResolver, ...); "
                                        f"got {type(resolver).__name__}")
        self.arm = arm
        self.resolver = resolver
        self._engine = resolver.engine((arm,), self.dt, (q0,))
        self._fused = isinstance(self._engine, CompiledEngine)
        self.plan: RatePlan = self._engine.plans[0]

    @property
    def engine(self) -> Any:
        """The step engine (compiled or general) this controller drives."""
        return self._engine

    @property
    def q_cmd(self) -> np.ndarray:
        """``(nq,)`` commanded configuration [rad or m] (a copy)."""
        return self._engine.q[0].copy()

    @property
    def qdot(self) -> np.ndarray:
        """``(nv,)`` last committed joint rates [rad/s or m/s] (a copy)."""
        return self._engine.qdot.copy()

    def reset(self, q0: np.ndarray, qdot0: np.ndarray | None = None) -> None:
        """Restart from ``q0`` (inside the limits) with rate ``qdot0`` (default zero).

        Raises:
            JointLimitError / InputShapeError / NonFiniteInputError: malformed input (nothing changed).
        """
        q0 = self.arm.check_within_limits(q0, name="q0")
        qd = None if qdot0 is None else (as_vector(qdot0, self.arm.nv, "qdot0"),)
        self._engine.reset((q0,), qd)

    def update(self, q_measured: np.ndarray | None = None) -> None:
        """Kinematics at ``q_measured`` (``(nq,)`` encoder readings), or at the commanded configuration.

        Raises:
            InputShapeError / NonFiniteInputError: malformed readings (nothing changed).
        """
        qm = None if q_measured is None else (checked_configuration(self.arm, q_measured),)
        self._engine.update(qm)

    def solve(self, xdot_mrf: np.ndarray, coords: Coords = "crf") -> RatePlan:
        """Rates for a ``(6,)`` MRF twist [m/s, rad/s] in ``coords`` at the last ``update``.

        Returns:
            :attr:`plan`, refreshed (its ``qdot`` may be changed in place before :meth:`commit`).

        Raises:
            InputShapeError / NonFiniteInputError / FrameError: before any state changes.
        """
        x = checked_twist(xdot_mrf)
        self._engine.solve((x,), checked_coords(coords))
        return self.plan

    def commit(self, qdot: np.ndarray | None = None) -> StepResult:
        """Integrate the solved rates, or ``qdot`` (``(nv,)``, clipped into the solved box).

        Raises:
            PhaseError: no solve since the last commit.
            InputShapeError / NonFiniteInputError: malformed ``qdot`` (nothing changed).
        """
        if not self._engine.solved:
            raise PhaseError("commit needs a solve first: call update(), solve(xdot_mrf) and then commit()")
        qd = None if qdot is None else (as_vector(qdot, self.arm.nv, "qdot"),)
        return self._engine.commit(qd)[0]

    def step(self, xdot_mrf: np.ndarray, coords: Coords = "crf",
             q_measured: np.ndarray | None = None) -> StepResult:
        """One control step: ``update``, ``solve`` and ``commit``.

        Args:
            xdot_mrf: ``(6,)`` MRF twist relative to Base in ``coords`` [m/s, rad/s].
            coords: axes of ``xdot_mrf`` and of the task.
            q_measured: ``(nq,)`` encoder readings, or None to use the commanded configuration.

        Raises:
            InputShapeError / NonFiniteInputError / FrameError: before any state changes.
        """
        x = checked_twist(xdot_mrf)
        if coords not in _COORDS:
            checked_coords(coords)
        e = self._engine
        if q_measured is None:
            self.arm.update_trusted(e.q[0])
        else:
            self.arm.update_trusted(checked_configuration(self.arm, q_measured))
        if self._fused:
            return e.step_one(x, coords)
        e.solve((x,), coords)
        e.integrate()
        return e.snapshot(0)
