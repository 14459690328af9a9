"""What the marker-servo sources share: measured poses, their age and statuses, twist bounds, intrinsics.

:class:`~qprate.sources.vision.VisionSource` (the lens to a stored view of a target) and
:class:`~qprate.sources.relative_vision.RelativeVisionSource` (a payload to its stored pose at a
target) both servo towards a stored pose from poses measured in camera images
(``docs/equations.md``, "Vision"). :class:`MarkerServoSource` keeps the measurement and the
rules common to both:

* a measurement is a rigid pose [SE3, m] with its time [s] on the source's clock; an image that
  shows no usable marker (or ``set_pose(None)``) marks the target lost until the next good one;
* statuses, in this order: ``"no_reference"`` before a reference is stored, ``"no_target"``
  while the target is lost, ``"no_input"`` before the first measurement, ``"stale"`` when the
  last measurement is older than ``timeout``; otherwise the subclass computes its error;
* optional norm bounds on the commanded twist's linear [m/s] and angular [rad/s] halves;
* the default camera intrinsics of :meth:`set_image`-style calls.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from .._checks import positive_scalar
from .._fastmath import norm3
from ..errors import InvalidParameterError
from .base import STATUS_NO_INPUT, STATUS_NO_TARGET, STATUS_STALE, Clock, RateSource
from .marker import Intrinsics, camera_matrix
from .poses import checked_pose

#: Status before a reference is stored.
STATUS_NO_REFERENCE = "no_reference"


class MarkerServoSource(RateSource):
    """A source servoing towards a stored pose from measured marker poses (module doc).

    Args:
        name: the source's name.
        gains: ``K_V``, scalar or (6,) [1/s], >= 0.
        intrinsics: default intrinsics of the images (None: to be given per call).
        max_linear: bound on the norm of the commanded linear velocity [m/s] (None: none).
        max_angular: bound on the norm of the commanded angular velocity [rad/s] (None: none).
        timeout: age limit of a measurement [s], > 0, or None for none.
        enabled: initial switch state.
        clock: monotonic clock [s].

    Raises:
        InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed parameter.
    """

    gain_field = "K_V"

    def __init__(self, name: str, gains: float | np.ndarray, *, intrinsics: Intrinsics | np.ndarray | None,
                 max_linear: float | None, max_angular: float | None, timeout: float | None, enabled: bool,
                 clock: Clock = time.monotonic) -> None:
        if intrinsics is not None:
            camera_matrix(intrinsics)
        lin = None if max_linear is None else positive_scalar(max_linear, "max_linear")
        ang = None if max_angular is None else positive_scalar(max_angular, "max_angular")
        tmo = None if timeout is None else positive_scalar(timeout, "timeout")
        super().__init__(name, gains, coords="mrf", enabled=enabled, clock=clock)
        self.intrinsics = intrinsics
        self.max_linear = lin
        self.max_angular = ang
        self.timeout = tmo
        #: Images that showed no usable target (counted by ``set_image``).
        self.lost_images = 0
        self._measurement: pin.SE3 | None = None
        self._t_measure = -np.inf
        self._lost = False
        self._poses = 0  # counts stored references and measurements (a key of the subclasses' per-step caches)

    # ------------------------------------------------------------------ measurement
    def _deliver(self, pose: pin.SE3 | np.ndarray | None, label: str, t: float | None) -> bool:
        """Store a measured pose (validated as ``label``), or mark the target lost for None; True if stored."""
        checked = None if pose is None else checked_pose(pose, label)
        t = self.now(t)
        if checked is None:
            self._lost = True
            return False
        self._measurement = checked
        self._poses += 1
        self._t_measure = t
        self._lost = False
        self._pose_changed()
        return True

    def _image_lost(self) -> bool:
        """An image that showed no usable target: counted, the target marked lost; returns False."""
        self.lost_images += 1
        self._lost = True
        return False

    def _stored_reference(self) -> None:
        """A new reference: the subclasses' per-step values are to be computed again."""
        self._poses += 1
        self._pose_changed()

    def _pose_changed(self) -> None:
        """Hook called when a reference or a measurement is stored; default: nothing.

        A subclass may compute its per-pose values here, with the image's processing, instead of in
        the first control step after it.
        """
        return

    @property
    def measurement(self) -> pin.SE3 | None:
        """The last good measured pose (a copy), or None."""
        return None if self._measurement is None else self._measurement.copy()

    @property
    def target_lost(self) -> bool:
        """Whether the last image (or pose) delivered showed no usable target."""
        return self._lost

    def _measurement_status(self, has_reference: bool, t: float) -> str | None:
        """The status of the module doc when the source must contribute zero at ``t`` [s], else None."""
        if not has_reference:
            return STATUS_NO_REFERENCE
        if self._lost:
            return STATUS_NO_TARGET
        if self._measurement is None:
            return STATUS_NO_INPUT
        if self.timeout is not None and t - self._t_measure > self.timeout:
            return STATUS_STALE
        return None

    # ------------------------------------------------------------------ helpers
    def _bound(self, rate: np.ndarray) -> None:
        """:func:`bound_twist` with the source's bounds."""
        bound_twist(rate, self.max_linear, self.max_angular)

    def _intrinsics(self, intrinsics: Intrinsics | np.ndarray | None) -> Intrinsics | np.ndarray:
        k = self.intrinsics if intrinsics is None else intrinsics
        if k is None:
            raise InvalidParameterError(
                f"source {self.name!r} has no camera intrinsics; pass intrinsics= here or to the constructor"
            )
        return k


def bound_twist(rate: np.ndarray, max_linear: float | None, max_angular: float | None) -> None:
    """Scale the linear and the angular part of the ``(6,)`` twist ``rate`` in place to norms within the bounds.

    Args:
        rate: ``(v, w)`` [m/s, rad/s].
        max_linear: bound on ``|v|`` [m/s], or None for none.
        max_angular: bound on ``|w|`` [rad/s], or None for none.
    """
    for part, bound in ((slice(0, 3), max_linear), (slice(3, 6), max_angular)):
        if bound is not None:
            norm = norm3(rate[part])
            if norm > bound:
                rate[part] *= bound / norm


__all__ = ["STATUS_NO_REFERENCE", "MarkerServoSource", "bound_twist"]
