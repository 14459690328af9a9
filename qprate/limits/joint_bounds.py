"""Box bounds on the joint rates of one control step (``docs/qp.md``, "Box").

Everything here works on joint coordinates ``q`` of shape ``(nv,)`` (angles [rad],
lengths [m]): callers pass ``arm.joint_coordinates(q_config)``, not the ``(nq,)``
configuration of an arm with continuous joints. For commanded joint coordinates ``q``
integrated over ``dt`` by ``q+ = q + qdot dt`` (what ``pinocchio.integrate`` does to each
joint coordinate), the rates that keep ``q+`` inside the position limits, obey the
velocity limits and, optionally, the acceleration limits relative to the previous rate,
form the box

    max(-v_max, (q_min - q)/dt, qdot_prev - a_max dt)
        <= qdot <=
    min(v_max, (q_max - q)/dt, qdot_prev + a_max dt).

When these sets do not intersect the bounds are relaxed in a fixed priority, so the box
is never empty: velocity limits are never relaxed; a joint without position limits
(``q_min = -inf``, ``q_max = +inf``: continuous joints) gets the velocity (and
acceleration) bounds only; a position bound that the velocity limit cannot reach in one
step (a start outside the limits) is replaced by the fastest recovery the velocity limit
allows; acceleration bounds that conflict with either are dropped for that joint. What
was relaxed is reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._checks import as_bound_vector, as_vector, positive_scalar
from ..errors import InvalidParameterError, JointLimitError


@dataclass(frozen=True)
class BoundsReport:
    """What :meth:`JointBounds.box` had to relax for one step.

    Attributes:
        recovering: ``(nv,)`` bool, joints outside their position limits (moving back in).
        acceleration_dropped: ``(nv,)`` bool, joints whose acceleration bound was dropped.
    """

    recovering: np.ndarray
    acceleration_dropped: np.ndarray


class JointBounds:
    """Position, velocity and (optional) acceleration limits of ``nv`` joints.

    Args:
        q_min, q_max: ``(nv,)`` joint-coordinate position limits [rad or m]; +-inf for none.
        v_max: ``(nv,)`` symmetric velocity limits [rad/s or m/s], finite and > 0.
        a_max: ``(nv,)`` acceleration limits [rad/s^2], > 0, or None for none (resolvers check
            them with :func:`qprate._checks.acceleration_limits`, in ``(0, 1e6]``).

    Raises:
        JointLimitError: lower above upper, or non-positive velocity or acceleration limits.
    """

    def __init__(
        self,
        q_min: np.ndarray,
        q_max: np.ndarray,
        v_max: np.ndarray,
        a_max: np.ndarray | None = None,
    ) -> None:
        n = int(np.size(q_min))
        q_min = as_bound_vector(q_min, n, "q_min")
        q_max = as_bound_vector(q_max, n, "q_max")
        v_max = as_bound_vector(v_max, n, "v_max")
        if np.any(q_min > q_max):
            raise JointLimitError(f"q_min must be <= q_max on every joint; got {q_min} > {q_max}")
        if np.any(~(v_max > 0)) or np.any(~np.isfinite(v_max)):
            raise JointLimitError(f"v_max must be finite and > 0 on every joint [rad/s or m/s] (an arm without "
                                  f"velocity limits, e.g. from an MJCF model, needs Arm(velocity_limits=...) before "
                                  f"a controller can use it); got {v_max.tolist()}")
        if a_max is not None:
            a_max = as_vector(a_max, n, "a_max")
            if np.any(a_max <= 0):
                raise JointLimitError(f"a_max must be > 0 on every joint; got {a_max.tolist()}")
        self.n = n
        self.q_min, self.q_max, self.v_max, self.a_max = q_min, q_max, v_max, a_max
        self._lb = np.empty(n)
        self._ub = np.empty(n)

    @classmethod
    def from_arm(cls, arm: object, a_max: np.ndarray | None = None) -> JointBounds:
        """Bounds from an :class:`~qprate.arm.Arm`'s limits."""
        return cls(arm.q_min, arm.q_max, arm.v_max, a_max)  # type: ignore[attr-defined]

    def box(
        self, q: np.ndarray, dt: float, qdot_prev: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, BoundsReport]:
        """Rate bounds ``(lb, ub)`` for one step from joint coordinates ``q`` over ``dt`` [s].

        Args:
            q: ``(nv,)`` joint coordinates (``arm.joint_coordinates(q_config)``) [rad or m].
            dt: control period [s], > 0.
            qdot_prev: ``(nv,)`` previous rates [rad/s or m/s], for the acceleration bounds.

        Returns:
            New arrays ``lb <= ub`` of shape ``(nv,)`` and a :class:`BoundsReport`.

        Raises:
            InvalidParameterError: ``dt <= 0``.
            InputShapeError / NonFiniteInputError: malformed ``q`` or ``qdot_prev``.
        """
        dt = positive_scalar(dt, "dt")
        q = as_vector(q, self.n, "q")
        lb = np.maximum(-self.v_max, (self.q_min - q) / dt)
        ub = np.minimum(self.v_max, (self.q_max - q) / dt)
        # Outside a limit, the position bound lies beyond the velocity limit: recover at v_max.
        below = lb > self.v_max
        above = ub < -self.v_max
        lb = np.where(below, self.v_max, lb)
        ub = np.where(above, -self.v_max, ub)
        recovering = below | above | (q < self.q_min) | (q > self.q_max)
        dropped = np.zeros(self.n, dtype=bool)
        if self.a_max is not None and qdot_prev is not None:
            qdot_prev = as_vector(qdot_prev, self.n, "qdot_prev")
            alb = qdot_prev - self.a_max * dt
            aub = qdot_prev + self.a_max * dt
            nlb, nub = np.maximum(lb, alb), np.minimum(ub, aub)
            dropped = (nlb > nub) | recovering
            lb = np.where(dropped, lb, nlb)
            ub = np.where(dropped, ub, nub)
        if np.any(lb > ub):  # cannot happen with the rules above; guard the invariant loudly
            raise InvalidParameterError("internal error: empty joint-rate box after relaxation")
        return lb, ub, BoundsReport(recovering, dropped)
