"""What a resolver returns for one control step."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from ..limits import BoundsReport
from ..solvers import Solution


class Path(enum.Enum):
    """Which computation produced the joint rates."""

    LU = "lu"  #: Eq. 2 by Gaussian elimination (square, well-conditioned Jacobian)
    PINV = "pinv"  #: Eq. 7 with the exact pseudoinverse (redundant, well-conditioned)
    SVD = "svd"  #: damped SVD pseudoinverse inside the singular neighbourhood
    QP = "qp"  #: verified QP solution
    FALLBACK_REFERENCE = "fallback_reference"  #: QP failed; reference rates scaled into the box
    ZERO = "zero"  #: nothing usable; zero rate (projected into the box)


@dataclass
class RateSolution:
    """Joint rates for one step and how they were obtained.

    Attributes:
        qdot: ``(nv,)`` commanded joint rates [rad/s].
        path: the computation that produced ``qdot``.
        sigma_min: smallest singular value of the (metric-weighted) task Jacobian.
        singular: whether ``sigma_min`` was below the resolver's threshold.
        damping: damping ``lambda^2`` applied inside the singular neighbourhood.
        scaling: factor (<= 1) applied to keep the rates within the velocity limits
            (reference mode) or inside the box (fallback); 1 when none.
        task_error: ``|J qdot - target|`` [mixed m/s, rad/s].
        active_lower: ``(nv,)`` bool, joints at their lower rate bound.
        active_upper: ``(nv,)`` bool, joints at their upper rate bound.
        solve_time: wall time of the resolve call [s].
        qp: backend solution (QP mode), else None.
        failure: why the QP solution was rejected, empty when it was not.
        bounds: what the bound computation relaxed (QP mode), else None.
    """

    qdot: np.ndarray
    path: Path
    sigma_min: float
    singular: bool
    damping: float = 0.0
    scaling: float = 1.0
    task_error: float = 0.0
    active_lower: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    active_upper: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    solve_time: float = 0.0
    qp: Solution | None = None
    failure: str = ""
    bounds: BoundsReport | None = None

    @property
    def active_bounds(self) -> list[int]:
        """Indices of joints at a rate bound."""
        return np.flatnonzero(self.active_lower | self.active_upper).tolist()
