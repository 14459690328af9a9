"""The vision controller (paper section 2.4; docs/equations.md, "Vision"): servo the lens to a stored view.

Frames:

* ``L``, the lens frame, in the OpenCV convention (``+z`` along the optical axis out of the
  lens, ``+x`` to the right of the image, ``+y`` down the image), rigid with the last link:
  a frame of the arm's model (``"camera"`` on the shipped arms) or a pose ``Wrist_T_L``.
* ``T``, the target frame, the marker frame of ``cv2.aruco``: origin at the centre of the
  square marker, ``+x`` to the right of the marker image as printed, ``+y`` to its top,
  ``+z`` out of the printed face (towards a camera that sees it). The marker's corners
  (outer corners of its black square, side ``marker_length``) are, in T,
  ``(-s/2, +s/2, 0)``, ``(+s/2, +s/2, 0)``, ``(+s/2, -s/2, 0)``, ``(-s/2, -s/2, 0)`` with
  ``s = marker_length`` (top-left, top-right, bottom-right, bottom-left: the order in which
  ``cv2.aruco`` reports them and :data:`cv2.SOLVEPNP_IPPE_SQUARE` expects them).
* ``V``, the lens pose the stored (reference) image was taken from.

Measurement: :class:`~qprate.sources.marker.MarkerDetector` finds the marker in an RGB
image (``cv2.aruco.ArucoDetector``, sub-pixel corner refinement) and solves
``cv2.solvePnP(..., flags=SOLVEPNP_IPPE_SQUARE)`` for ``L_T_T``; in simulation,
:class:`~qprate.sources.ground_truth.GroundTruthTargetPose` gives the true ``L_T_T``
instead. The reference image gives
``V_T_T`` the same way (:meth:`VisionSource.set_reference`), hence ``T_T_V = inv(V_T_T)``.
(To servo a payload instead of the lens, a marker on the payload measured relative to the
target in the same image: :class:`~qprate.sources.relative_vision.RelativeVisionSource`.)

Error (exactly :class:`~qprate.sources.position.PositionSource`'s log-map error with Lens
as MRF, V as DES and Target as CRF): with ``T_T_L = inv(L_T_T)``::

    e_p = T_p_V - T_p_L                                         [m]
    e_o = T_R_L log3(L_R_V),   L_R_V = inv(T_R_L) T_R_V          [rad]

both in T axes. ``Xdot_V = K_V * e`` (per axis of T; gains in 1/s) is the twist of the lens
origin relative to the target. The target is assumed fixed relative to the CRF, so this is
also the lens twist relative to the CRF. Then (Eq. 1, lens to MRF, one ``pin.SE3.act`` on
a ``pin.Motion``) it becomes the twist of the MRF origin in MRF axes::

    MRF_Xdot = (MRF_T_L * SE3(L_R_T, 0)).act(Xdot_V)
             : w_M = MRF_R_T w_V,   v_M = MRF_R_T v_V + MRF_p_L x w_M

with ``MRF_T_L = inv(Wrist_T_MRF) Wrist_T_L`` from the arm model (the camera
calibration) and ``L_R_T`` from the measurement: the contribution is in ``"mrf"``
coordinates and depends on the arm's kinematics only through the rigid ``MRF_T_L``.
Optional norm bounds (``max_linear``, ``max_angular``) act on ``Xdot_V`` before the
transform (the lens's speed is bounded).

Timing: the contribution is computed at every control step from the last measurement
(:meth:`VisionSource.set_image` or :meth:`VisionSource.set_pose`), so when images arrive
at a lower rate than the control loop the commanded MRF twist (in MRF axes) is held
between images. A measurement older than ``timeout`` makes the source contribute zero.

Statuses of the contribution: ``"ok"``; ``"no_reference"`` before a reference is set;
``"no_input"`` before the first measurement; ``"no_target"`` when the last image showed no
usable marker (not detected, PnP failed or gave a non-finite pose or a target behind the
lens), until the next image that shows it; ``"stale"`` when the last measurement is older
than ``timeout``; ``"disabled"`` and ``"non_finite"`` as for every source. A malformed
image (wrong shape or dtype, NaN) raises a named error instead and changes nothing.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from .._checks import as_array
from ..arm import Arm
from ..errors import FrameError, InvalidParameterError, TargetNotFoundError
from .base import STATUS_OK, Clock
from .ground_truth import GroundTruthTargetPose
from .marker import (
    DEFAULT_DICTIONARY,
    DEFAULT_MARKER_ID,
    DEFAULT_MARKER_LENGTH,
    Intrinsics,
    MarkerDetector,
    MarkerPose,
    camera_matrix,
    check_image,
)
from .marker_servo import STATUS_NO_REFERENCE, MarkerServoSource, bound_twist
from .poses import checked_pose, lens_spec, pose_error

__all__ = [
    "DEFAULT_DICTIONARY",
    "DEFAULT_MARKER_ID",
    "DEFAULT_MARKER_LENGTH",
    "STATUS_NO_REFERENCE",
    "GroundTruthTargetPose",
    "Intrinsics",
    "MarkerDetector",
    "MarkerPose",
    "TargetNotFoundError",
    "VisionSource",
    "bound_twist",
    "camera_matrix",
    "check_image",
    "pose_error",
]

class VisionSource(MarkerServoSource):
    """``Xdot_V = K_V * e`` towards the lens pose of a stored image, transformed to the MRF (Eq. 1).

    See the module documentation for the frames, the error and the statuses. The
    contribution is in ``"mrf"`` coordinates.

    Args:
        gains: ``K_V``, scalar or (6,) per axis of the target frame T
            ``(vx, vy, vz, wx, wy, wz)`` [1/s], >= 0.
        lens: the lens frame L: the name of a frame of the arm rigid with the wrist
            (default ``"camera"``) or ``Wrist_T_L`` as a ``pinocchio.SE3``.
        detector: marker detector; default :class:`MarkerDetector` with its defaults
            (``DICT_4X4_50`` id 0, 0.08 m).
        intrinsics: default intrinsics for :meth:`set_image` and :meth:`set_reference`.
        max_linear: bound on the norm of the lens's commanded linear velocity [m/s] (None: none).
        max_angular: bound on the norm of its commanded angular velocity [rad/s] (None: none).
        timeout: age limit of a measurement [s], > 0, or None for none.
        name: the source's name.
        enabled: initial switch state.
        clock: monotonic clock [s].

    Raises:
        InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed parameter
            (including a lens pose that is not a proper rigid transform).
        FrameError: (at the first step) a lens frame that is unknown or not rigid with the wrist.
    """

    gain_field = "K_V"

    def __init__(
        self,
        gains: float | np.ndarray = 1.0,
        *,
        lens: str | pin.SE3 = "camera",
        detector: MarkerDetector | None = None,
        intrinsics: Intrinsics | np.ndarray | None = None,
        max_linear: float | None = None,
        max_angular: float | None = None,
        timeout: float | None = 0.2,
        name: str = "vision",
        enabled: bool = True,
        clock: Clock = time.monotonic,
    ) -> None:
        lens_checked = lens_spec(lens)
        if detector is not None and not isinstance(detector, MarkerDetector):
            raise InvalidParameterError(f"detector must be a MarkerDetector; got {type(detector).__name__}")
        super().__init__(name, gains, intrinsics=intrinsics, max_linear=max_linear, max_angular=max_angular,
                         timeout=timeout, enabled=enabled, clock=clock)
        self._lens = lens_checked
        self.detector = detector if detector is not None else MarkerDetector()
        self._target_T_view: pin.SE3 | None = None
        self._last_detection: MarkerPose | None = None
        self._lens_cache: tuple[pin.Model, pin.SE3] | None = None
        self._transform = pin.SE3.Identity()  # MRF_T_L SE3(L_R_T, 0) of the current step
        self._step_key: tuple | None = None
        self._step_error = np.zeros(6)
        self._action = np.eye(6)  # the action matrix of _transform

    # ------------------------------------------------------------------ reference
    def set_reference(self, image: np.ndarray, intrinsics: Intrinsics | np.ndarray | None = None) -> pin.SE3:
        """Store the desired view: detect the marker in ``image``, taken at the desired lens pose V.

        Args:
            image: ``(H, W, 3)`` uint8 RGB image.
            intrinsics: its camera's intrinsics (default: the source's).

        Returns:
            ``V_T_T`` (a copy), the marker frame in the desired lens pose [m].

        Raises:
            TargetNotFoundError: the image shows no usable marker (reference unchanged).
            InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed image
                or missing intrinsics (reference unchanged).
        """
        found = self.detector.estimate(image, self._intrinsics(intrinsics))
        if found is None:
            raise TargetNotFoundError(
                f"the reference image of source {self.name!r} shows no usable marker id {self.detector.marker_id}; "
                "take it where the whole marker is in view"
            )
        self._target_T_view = found.lens_T_target.inverse()
        self._stored_reference()
        return found.lens_T_target.copy()

    def set_reference_pose(self, view_T_target: pin.SE3 | np.ndarray) -> None:
        """Store the desired view as a pose ``V_T_T`` [m] (e.g. a ground-truth pose)."""
        self._target_T_view = checked_pose(view_T_target, "reference pose V_T_T").inverse()
        self._stored_reference()

    @property
    def reference(self) -> pin.SE3 | None:
        """``V_T_T``, the marker frame in the desired lens pose (a copy), or None."""
        return None if self._target_T_view is None else self._target_T_view.inverse()

    @property
    def desired(self) -> pin.SE3 | None:
        """``T_T_V``, the desired lens pose in the target frame (a copy), or None."""
        return None if self._target_T_view is None else self._target_T_view.copy()

    # ------------------------------------------------------------------ measurement
    def set_image(
        self, image: np.ndarray, t: float | None = None, intrinsics: Intrinsics | np.ndarray | None = None
    ) -> bool:
        """Deliver a camera image: detect the marker and store ``L_T_T``.

        Args:
            image: ``(H, W, 3)`` uint8 RGB image.
            t: its time on the source's clock [s] (default ``clock()``).
            intrinsics: its camera's intrinsics (default: the source's).

        Returns:
            True if the marker was found; False if not (the image is dropped, counted in
            :attr:`lost_images`, and the source contributes zero with status
            ``"no_target"`` until an image shows the marker again).

        Raises:
            InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed image
                or time, or missing intrinsics (state unchanged).
        """
        k = self._intrinsics(intrinsics)
        t = self.now(t)
        found = self.detector.estimate(image, k)
        self._last_detection = found
        if found is None:
            return self._image_lost()
        return self._deliver(found.lens_T_target, "measured pose L_T_T", t)

    def set_pose(self, lens_T_target: pin.SE3 | np.ndarray | None, t: float | None = None) -> bool:
        """Deliver a measured pose ``L_T_T`` [m] directly (e.g. :class:`GroundTruthTargetPose`).

        Args:
            lens_T_target: the marker frame in the lens frame, or None for "target lost".
            t: its time on the source's clock [s] (default ``clock()``).

        Returns:
            True if a pose was stored, False for None.

        Raises:
            InputShapeError / NonFiniteInputError: a malformed pose or time (state unchanged).
        """
        return self._deliver(lens_T_target, "measured pose L_T_T", t)

    @property
    def last_detection(self) -> MarkerPose | None:
        """The detection of the last image given to :meth:`set_image` (None if it showed no marker)."""
        return self._last_detection

    # ------------------------------------------------------------------ error and transform
    def error(self, lens_T_target: pin.SE3 | None = None) -> np.ndarray:
        """(6,) error ``e = (e_p [m], e_o [rad])`` in T axes, of the lens towards V.

        Args:
            lens_T_target: ``L_T_T`` (default: the last measurement).

        Raises:
            InvalidParameterError: no reference, or no measurement and none given.
        """
        if self._target_T_view is None:
            raise InvalidParameterError(f"source {self.name!r} has no reference; call set_reference first")
        if lens_T_target is None:
            if self._measurement is None:
                raise InvalidParameterError(f"source {self.name!r} has no measurement; call set_image first")
            lens_T_target = self._measurement
        else:
            lens_T_target = checked_pose(lens_T_target, "lens_T_target")
        return pose_error(lens_T_target.inverse(), self._target_T_view)

    def wrist_T_lens(self, arm: Arm) -> pin.SE3:
        """``Wrist_T_L`` for ``arm`` (a copy); a frame name needs the arm updated."""
        return self._wrist_T_lens(arm).copy()

    def _wrist_T_lens(self, arm: Arm) -> pin.SE3:
        spec = self._lens
        if isinstance(spec, pin.SE3):
            return spec
        cached = self._lens_cache
        if cached is not None and cached[0] is arm.model:
            return cached[1]
        if not arm.is_rigid_with_wrist(spec):
            raise FrameError(f"lens frame {spec!r} is not rigid with the wrist of {arm.name!r}")
        pose = arm.world_T_wrist.actInv(arm.frame_pose(spec))
        self._lens_cache = (arm.model, pose)
        return pose

    def mrf_T_lens(self, arm: Arm) -> pin.SE3:
        """``MRF_T_L = inv(Wrist_T_MRF) Wrist_T_L`` at the arm's current MRF."""
        return arm.wrist_T_mrf.actInv(self._wrist_T_lens(arm))

    def lens_twist_to_mrf(self, arm: Arm, xdot_lens_T: np.ndarray, lens_T_target: pin.SE3 | None = None) -> np.ndarray:
        """Eq. 1 from Lens to MRF: the MRF twist that moves the lens origin by ``xdot_lens_T``.

        Args:
            arm: the arm after :meth:`~qprate.Arm.update`.
            xdot_lens_T: (6,) twist of the lens origin in T axes [m/s, rad/s].
            lens_T_target: ``L_T_T`` giving the axes (default: the last measurement).

        Returns:
            (6,) twist of the MRF origin in MRF axes [m/s, rad/s].
        """
        x = as_array(xdot_lens_T, (6,), "xdot_lens_T")
        pose = self._measurement if lens_T_target is None else checked_pose(lens_T_target, "lens_T_target")
        if pose is None:
            raise InvalidParameterError(f"source {self.name!r} has no measurement; call set_image first")
        return (self.mrf_T_lens(arm) * pin.SE3(pose.rotation, np.zeros(3))).act(pin.Motion(x)).vector

    # ------------------------------------------------------------------ evaluation
    def _command(self, arm: Arm, t: float, out: np.ndarray) -> str:
        status = self._measurement_status(self._target_T_view is not None, t)
        if status is not None:
            return status
        key = (self._poses, arm, arm.definition_version)
        if key != self._step_key:  # the error and the transform change with a new pose or MRF only
            lens_T_target = self._measurement
            assert lens_T_target is not None and self._target_T_view is not None
            self._step_error[:] = pose_error(lens_T_target.inverse(), self._target_T_view)
            self._transform = self.mrf_T_lens(arm) * pin.SE3(lens_T_target.rotation, np.zeros(3))
            self._action = self._transform.toActionMatrix()
            self._step_key = key
        out[:] = self._step_error
        return STATUS_OK

    def _shape(self, rate: np.ndarray, t: float) -> None:
        """Saturate ``K_V * e`` (lens twist, T axes), then apply Eq. 1 to the MRF in MRF axes."""
        self._bound(rate)
        rate[:] = np.dot(self._action, rate)  # self._transform.act(pin.Motion(rate)).vector
