"""Yoshikawa's manipulability ``H = sqrt(det(J J^T))``: singularity avoidance."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from .base import ConfigurationObjective

if TYPE_CHECKING:
    from ..arm import Arm


def spatial_jacobian_derivatives(jac: np.ndarray) -> np.ndarray:
    """``(nv, 6, nv)`` derivatives ``dJ/dq_i`` of a serial chain's spatial (WORLD) Jacobian.

    Column ``j`` of the spatial Jacobian is joint j's screw in World; for a serial chain of
    1-dof joints (revolute, prismatic or continuous) ``d J_j / d q_i = [J_i, J_j]`` (the
    motion cross product, ``Motion.cross``) for ``i < j`` and 0 otherwise, with ``d/dq_i``
    the derivative along joint ``i``'s rate (:meth:`qprate.Arm.integrate` direction ``e_i``).
    """
    n = jac.shape[1]
    v, w = jac[:3].T, jac[3:].T  # (n, 3)
    lin = np.cross(w[:, None, :], v[None, :, :]) + np.cross(v[:, None, :], w[None, :, :])
    ang = np.cross(w[:, None, :], w[None, :, :])
    out = np.concatenate([lin, ang], axis=2).transpose(0, 2, 1)  # (i, 6, j)
    out *= np.triu(np.ones((n, n)), k=1)[:, None, :]
    return out


class Manipulability(ConfigurationObjective):
    """Manipulability of the Wrist Jacobian; invariant to reference point and axes.

    ``dH/dq_i = H trace((J J^T)^-1 dJ/dq_i J^T)``, with ``dJ/dq_i`` from
    :func:`spatial_jacobian_derivatives`. Units: [m^3 rad^3]-like, mixed.
    """

    name = "manipulability"

    def _spatial(self, arm: Arm) -> np.ndarray:
        arm.require_updated()
        return pin.getFrameJacobian(arm.model, arm.data, arm.wrist_id, pin.ReferenceFrame.WORLD)

    def value(self, arm: Arm) -> float:
        """``sqrt(det(J J^T))``."""
        jac = self._spatial(arm)
        return float(np.sqrt(max(np.linalg.det(jac @ jac.T), 0.0)))

    def gradient(self, arm: Arm) -> np.ndarray:
        """Analytic gradient; zero at an exact singularity (H = 0 is a minimum)."""
        jac = self._spatial(arm)
        gram = jac @ jac.T
        h = np.sqrt(max(np.linalg.det(gram), 0.0))
        if h < 1e-12:
            return np.zeros(arm.nv)
        weighted = np.linalg.solve(gram, jac)  # (J J^T)^-1 J, (6, n)
        djac = spatial_jacobian_derivatives(jac)
        return h * np.einsum("kl,ikl->i", weighted, djac)
