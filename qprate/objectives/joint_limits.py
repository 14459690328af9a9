"""Distance from the joint limits (Liegeois): keeps joints near the middle of their range."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .base import ConfigurationObjective

if TYPE_CHECKING:
    from ..arm import Arm


class JointLimitDistance(ConfigurationObjective):
    """``H(q) = -1/(2n) sum_i ((theta_i - m_i) / (q_max_i - q_min_i))^2``, maximal at mid-range.

    ``theta = arm.joint_coordinates(q)`` are the joint coordinates (angles [rad], lengths
    [m]), ``m = (q_min + q_max) / 2`` and ``n = nv``. Joints without finite limits
    (continuous joints among them) do not contribute. Dimensionless.
    """

    name = "joint_limit_distance"

    @staticmethod
    def _terms(arm: Arm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        finite = np.isfinite(arm.q_min) & np.isfinite(arm.q_max) & (arm.q_max > arm.q_min)
        lo, hi = np.where(finite, arm.q_min, 0.0), np.where(finite, arm.q_max, 1.0)  # no inf - inf
        span = hi - lo
        mid = np.where(finite, 0.5 * (hi + lo), 0.0)
        return finite, span, mid

    def value(self, arm: Arm) -> float:
        """``H(q)`` (<= 0)."""
        finite, span, mid = self._terms(arm)
        r = np.where(finite, (arm.joint_coordinates(arm.q) - mid) / span, 0.0)
        return float(-0.5 * np.sum(r * r) / arm.nv)

    def gradient(self, arm: Arm) -> np.ndarray:
        """``(nv,)`` ``-(theta - m) / (n span^2)`` on joints with finite limits, 0 on the others.

        A joint with finite limits has one coordinate moving at its rate, so this is the
        derivative along :meth:`~qprate.Arm.integrate` directions.
        """
        finite, span, mid = self._terms(arm)
        return np.where(finite, -(arm.joint_coordinates(arm.q) - mid) / (arm.nv * span * span), 0.0)
