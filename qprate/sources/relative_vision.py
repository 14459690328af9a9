"""The relative vision controller (docs/equations.md, "Vision"): a payload servoed to its stored pose at a target.

Where :class:`~qprate.sources.vision.VisionSource` servoes the *lens* to a stored view of a
target, this source servoes the *payload*: one image shows two markers, the target ``T``
(fixed relative to the CRF, e.g. a receptacle node's marker) and a marker ``M`` on the
payload the MRF is rigid with (e.g. a beam near its end), and the error is the pose of the
MRF relative to ``T`` measured through ``M`` in that one image, against the same pose in the
stored (reference) image. It depends neither on where the camera is nor on how the payload
sits in the hand (a grasp calibration error): only on the two markers and on ``M_T_MRF``,
where the MRF sits on the payload relative to its marker (the payload's geometry).

Frames:

* ``L``, the lens frame (OpenCV convention), seen only through the image;
* ``T``, the target marker frame, and ``M``, the payload marker frame, both in the
  ``cv2.aruco`` convention of :mod:`qprate.sources.marker` (origin at the centre of the
  printed square, ``+z`` out of its face);
* ``MRF``, rigid with ``M``: ``M_T_MRF`` (the constructor's ``marker_T_mrf``);
* ``D``, the MRF's pose in the reference image.

Measurement: one :meth:`~qprate.sources.marker.MarkerDetector.detect_all` pass finds both
markers; each is solved by PnP with its own side length (``L_T_T``, ``L_T_M``), and
``T_T_M = inv(L_T_T) L_T_M``. The reference image gives ``T_T_M*`` the same way
(:meth:`RelativeVisionSource.set_reference`), so ``T_T_D = T_T_M* M_T_MRF``; in simulation
the relative pose may be given directly (:meth:`RelativeVisionSource.set_pose`).

Error (the position controller's log-map error with MRF as MRF, D as DES and T as CRF),
with ``T_T_MRF = T_T_M M_T_MRF``::

    e_p = T_p_D - T_p_MRF                                       [m]
    e_o = T_R_MRF log3(MRF_R_D),   MRF_R_D = inv(T_R_MRF) T_R_D  [rad]

both in T axes. ``Xdot = K_V * e`` (per axis of T; gains in 1/s) is the twist of the MRF
origin relative to the target, hence (the target fixed relative to the CRF) relative to the
CRF; optional norm bounds (``max_linear``, ``max_angular``) act on it, and it is rotated to
MRF axes with the measured ``MRF_R_T = inv(T_R_MRF)``::

    v_M = MRF_R_T v,   w_M = MRF_R_T w

The contribution is in ``"mrf"`` coordinates and uses nothing of the arm's kinematics: no
lens calibration, no grasp. Timing and statuses are those of
:class:`~qprate.sources.vision.VisionSource` (``"no_reference"``, ``"no_input"``,
``"no_target"`` while the last image lacks either marker, ``"stale"``); a malformed image
raises a named error and changes nothing.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from .._fastmath import rotate_halves
from ..arm import Arm
from ..errors import InvalidParameterError, TargetNotFoundError
from .base import STATUS_OK, Clock
from .marker import Intrinsics, MarkerDetector, MarkerPose, checked_intrinsics
from .marker_servo import MarkerServoSource
from .poses import checked_pose, pose_error

__all__ = ["RelativeVisionSource"]


class RelativeVisionSource(MarkerServoSource):
    """``Xdot = K_V * e`` of the MRF towards its stored pose relative to a target marker, in MRF axes.

    See the module documentation for the frames, the error and the statuses.

    Args:
        gains: ``K_V``, scalar or (6,) per axis of the target frame T
            ``(vx, vy, vz, wx, wy, wz)`` [1/s], >= 0.
        target: detector of the target marker T (its id and side length).
        marker: detector of the payload marker M; same dictionary as ``target``, another id.
        marker_T_mrf: ``M_T_MRF``, the MRF in the payload marker's frame [SE3, m]
            (default: the identity, the MRF at the marker).
        intrinsics: default intrinsics for :meth:`set_image` and :meth:`set_reference`.
        max_linear: bound on the norm of the MRF's commanded linear velocity [m/s] (None: none).
        max_angular: bound on the norm of its commanded angular velocity [rad/s] (None: none).
        timeout: age limit of a measurement [s], > 0, or None for none.
        name: the source's name.
        enabled: initial switch state.
        clock: monotonic clock [s].

    Raises:
        InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed parameter,
            detectors that are not :class:`MarkerDetector`, of different dictionaries or for
            the same id, or a ``marker_T_mrf`` that is not a proper rigid transform.
    """

    gain_field = "K_V"

    def __init__(
        self,
        gains: float | np.ndarray = 1.0,
        *,
        target: MarkerDetector,
        marker: MarkerDetector,
        marker_T_mrf: pin.SE3 | np.ndarray | None = None,
        intrinsics: Intrinsics | np.ndarray | None = None,
        max_linear: float | None = None,
        max_angular: float | None = None,
        timeout: float | None = 0.2,
        name: str = "relative_vision",
        enabled: bool = True,
        clock: Clock = time.monotonic,
    ) -> None:
        for label, det in (("target", target), ("marker", marker)):
            if not isinstance(det, MarkerDetector):
                raise InvalidParameterError(f"{label} must be a MarkerDetector; got {type(det).__name__}")
        if not target.same_dictionary(marker):
            raise InvalidParameterError("target and marker must be markers of the same cv2.aruco dictionary "
                                        "(one detection pass finds both)")
        if target.marker_id == marker.marker_id:
            raise InvalidParameterError(f"target and marker must have different ids; both are {target.marker_id}")
        pose = pin.SE3.Identity() if marker_T_mrf is None else checked_pose(marker_T_mrf, "marker_T_mrf")
        super().__init__(name, gains, intrinsics=intrinsics, max_linear=max_linear, max_angular=max_angular,
                         timeout=timeout, enabled=enabled, clock=clock)
        self.target = target
        self.marker = marker
        self._marker_T_mrf = pose
        self._desired: pin.SE3 | None = None  # T_T_D
        self._last: tuple[MarkerPose | None, MarkerPose | None] = (None, None)
        self._step_key = -1
        self._step_error = np.zeros(6)
        self._mrf_R_target = np.eye(3)
        self._rotated = np.zeros(6)  # scratch of _shape

    @property
    def marker_T_mrf(self) -> pin.SE3:
        """``M_T_MRF`` [SE3, m] (a copy)."""
        return self._marker_T_mrf.copy()

    # ------------------------------------------------------------------ images
    def measure(self, image: np.ndarray, intrinsics: Intrinsics | np.ndarray | None = None
                ) -> tuple[MarkerPose | None, MarkerPose | None]:
        """Both markers' detections in one image: ``(target, marker)``, each None when not found.

        Raises:
            InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed image
                or missing intrinsics.
        """
        k = checked_intrinsics(image, self._intrinsics(intrinsics))
        found = self.target.detect_all(image)
        return (self.target.solve(found.get(self.target.marker_id), k),
                self.marker.solve(found.get(self.marker.marker_id), k))

    # ------------------------------------------------------------------ reference
    def set_reference(self, image: np.ndarray, intrinsics: Intrinsics | np.ndarray | None = None) -> pin.SE3:
        """Store the desired relative pose from ``image``, taken with the payload where it should be.

        Returns:
            ``T_T_M*`` (a copy), the payload marker in the target frame [m].

        Raises:
            TargetNotFoundError: the image lacks either marker (reference unchanged).
            InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed image
                or missing intrinsics (reference unchanged).
        """
        tgt, mk = self.measure(image, intrinsics)
        if tgt is None or mk is None:
            missing = [str(d.marker_id) for d, p in ((self.target, tgt), (self.marker, mk)) if p is None]
            raise TargetNotFoundError(
                f"the reference image of source {self.name!r} shows no usable marker id {' nor '.join(missing)}; "
                f"take it where markers {self.target.marker_id} and {self.marker.marker_id} are both in view"
            )
        rel = tgt.lens_T_target.actInv(mk.lens_T_target)
        self.set_reference_pose(rel)
        return rel.copy()

    def set_reference_pose(self, target_T_marker: pin.SE3 | np.ndarray) -> None:
        """Store the desired relative pose as ``T_T_M*`` [m] (e.g. a ground-truth pose)."""
        self._desired = checked_pose(target_T_marker, "reference pose T_T_M") * self._marker_T_mrf
        self._stored_reference()

    @property
    def desired(self) -> pin.SE3 | None:
        """``T_T_D``, the MRF's desired pose in the target frame (a copy), or None."""
        return None if self._desired is None else self._desired.copy()

    # ------------------------------------------------------------------ measurement
    def set_image(self, image: np.ndarray, t: float | None = None,
                  intrinsics: Intrinsics | np.ndarray | None = None) -> bool:
        """Deliver a camera image: detect both markers and store ``T_T_M``.

        Returns:
            True if both markers were found; False if not (the image is dropped, counted in
            :attr:`lost_images`, and the source contributes zero with status ``"no_target"``
            until an image shows both again).

        Raises:
            InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed image
                or time, or missing intrinsics (state unchanged).
        """
        t = self.now(t)
        tgt, mk = self.measure(image, intrinsics)
        self._last = (tgt, mk)
        if tgt is None or mk is None:
            return self._image_lost()
        return self._deliver(tgt.lens_T_target.actInv(mk.lens_T_target), "measured pose T_T_M", t)

    def set_pose(self, target_T_marker: pin.SE3 | np.ndarray | None, t: float | None = None) -> bool:
        """Deliver a measured relative pose ``T_T_M`` [m] directly, or None for "target lost".

        Raises:
            InputShapeError / NonFiniteInputError: a malformed pose or time (state unchanged).
        """
        return self._deliver(target_T_marker, "measured pose T_T_M", t)

    @property
    def last_detections(self) -> tuple[MarkerPose | None, MarkerPose | None]:
        """``(target, marker)`` detections of the last image given to :meth:`set_image`."""
        return self._last

    # ------------------------------------------------------------------ error
    def target_T_mrf(self, target_T_marker: pin.SE3 | np.ndarray | None = None) -> pin.SE3:
        """``T_T_MRF = T_T_M M_T_MRF`` of ``target_T_marker`` (default: the last measurement) [SE3, m].

        Raises:
            InvalidParameterError: no measurement and none given.
        """
        if target_T_marker is None:
            if self._measurement is None:
                raise InvalidParameterError(f"source {self.name!r} has no measurement; call set_image first")
            return self._measurement * self._marker_T_mrf
        return checked_pose(target_T_marker, "target_T_marker") * self._marker_T_mrf

    def error(self, target_T_marker: pin.SE3 | np.ndarray | None = None) -> np.ndarray:
        """(6,) error ``e = (e_p [m], e_o [rad])`` in T axes, of the MRF towards D.

        Args:
            target_T_marker: ``T_T_M`` (default: the last measurement).

        Raises:
            InvalidParameterError: no reference, or no measurement and none given.
        """
        if self._desired is None:
            raise InvalidParameterError(f"source {self.name!r} has no reference; call set_reference first")
        return pose_error(self.target_T_mrf(target_T_marker), self._desired)

    # ------------------------------------------------------------------ evaluation
    def _command(self, arm: Arm, t: float, out: np.ndarray) -> str:
        status = self._measurement_status(self._desired is not None, t)
        if status is not None:
            return status
        if self._poses != self._step_key:  # the error and the rotation change with a new pose only
            self._pose_changed()
        out[:] = self._step_error
        return STATUS_OK

    def _pose_changed(self) -> None:
        """The error ``e`` (T axes) and ``MRF_R_T`` of the stored measurement and reference, once per pose.

        Computed when the pose arrives, with the image's processing, not in the control step that first uses it.
        """
        if self._measurement is None or self._desired is None:
            return
        pose = self._measurement * self._marker_T_mrf
        self._step_error[:] = pose_error(pose, self._desired)
        self._mrf_R_target = pose.rotation.T.copy()
        self._step_key = self._poses

    def _shape(self, rate: np.ndarray, t: float) -> None:
        """Saturate ``K_V * e`` (MRF twist, T axes), then rotate it to MRF axes."""
        self._bound(rate)
        np.copyto(rate, rotate_halves(rate, self._mrf_R_target, self._rotated))
