"""Joint-rate energy ``E = 1/2 qdot^T M qdot``: the metric of the minimum-energy inverse."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np
import pinocchio as pin

from .._checks import MAX_WEIGHT, as_vector, ranged_vector
from ..errors import InvalidParameterError

if TYPE_CHECKING:
    from ..arm import Arm


class JointRateEnergy:
    """``E(qdot) = 1/2 qdot^T M qdot`` with ``M`` diagonal weights or the joint-space inertia.

    In the reference mode ``M`` replaces the identity in the pseudoinverse (the weighted,
    minimum-energy inverse ``M^-1 J^T (J M^-1 J^T)^-1``) and in the null-space projector; in
    the QP mode it is the metric of the secondary cost. With ``M`` the inertia (``crba``),
    ``E`` is the kinetic energy [J].

    Args:
        weights: ``(nv,)`` diagonal of ``M``, each in ``[1e-6, 1e6]`` (the range keeps the
            metric's Cholesky factor and the QP finite, ``docs/qp.md``), or ``"inertia"``.
    """

    name = "joint_rate_energy"

    def __init__(self, weights: np.ndarray | Literal["inertia"] = "inertia") -> None:
        if isinstance(weights, str):
            if weights != "inertia":
                raise InvalidParameterError(
                    f"JointRateEnergy.weights must be 'inertia' or a vector of positive weights; got {weights!r}"
                )
        else:
            w = as_vector(weights, int(np.size(weights)), "JointRateEnergy.weights")
            if w.ndim != 1 or w.size == 0 or np.any(w <= 0):
                raise InvalidParameterError(f"JointRateEnergy.weights must all be > 0; got {w.tolist()}")
            weights = ranged_vector(w, None, "JointRateEnergy.weights", 1.0 / MAX_WEIGHT, MAX_WEIGHT)
        self.weights = weights

    def metric(self, arm: Arm) -> np.ndarray:
        """``(nv, nv)`` symmetric positive definite ``M`` at the arm's updated configuration."""
        if isinstance(self.weights, str):
            if self.weights != "inertia":
                raise InvalidParameterError(
                    f"JointRateEnergy.weights must be 'inertia' or a vector; got {self.weights!r}"
                )
            mass = pin.crba(arm.model, arm.data, arm.q)
            return np.triu(mass) + np.triu(mass, 1).T
        w = as_vector(self.weights, arm.nv, "JointRateEnergy.weights")
        if np.any(w <= 0):
            raise InvalidParameterError(f"JointRateEnergy.weights must be > 0; got {w.tolist()}")
        return np.diag(w)

    def value(self, arm: Arm, qdot: np.ndarray) -> float:
        """``E`` at joint rates ``qdot``."""
        m = self.metric(arm)
        return float(0.5 * qdot @ m @ qdot)

    def gradient(self, arm: Arm, qdot: np.ndarray) -> np.ndarray:
        """``dE/dqdot = M qdot``."""
        return self.metric(arm) @ qdot
