"""Marker measurement for the vision controller: one ArUco marker's pose ``L_T_T`` from an RGB image.

Frames (docs/equations.md, "Vision"):

* ``L``, the lens frame, in the OpenCV convention (``+z`` along the optical axis out of the
  lens, ``+x`` to the right of the image, ``+y`` down the image).
* ``T``, the target frame, the marker frame of ``cv2.aruco``: origin at the centre of the
  square marker, ``+x`` to the right of the marker image as printed, ``+y`` to its top,
  ``+z`` out of the printed face (towards a camera that sees it). The marker's corners
  (outer corners of its black square, side ``marker_length``) are, in T,
  ``(-s/2, +s/2, 0)``, ``(+s/2, +s/2, 0)``, ``(+s/2, -s/2, 0)``, ``(-s/2, -s/2, 0)`` with
  ``s = marker_length`` (top-left, top-right, bottom-right, bottom-left: the order in which
  ``cv2.aruco`` reports them and :data:`cv2.SOLVEPNP_IPPE_SQUARE` expects them).

:class:`MarkerDetector` finds the marker (``cv2.aruco.ArucoDetector``, sub-pixel corner
refinement) and solves ``cv2.solvePnP(..., flags=SOLVEPNP_IPPE_SQUARE)`` for ``L_T_T``
(:meth:`MarkerDetector.estimate`: :meth:`~MarkerDetector.detect`, then
:meth:`~MarkerDetector.solve`); :meth:`MarkerDetector.detect_all` finds every marker of the
dictionary in one pass, for several markers seen in one image (each solved by its own
detector, with its own side length). :func:`check_image`, :func:`camera_matrix` and
:func:`checked_intrinsics` validate the inputs. Lens distortion is not modelled.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np
import pinocchio as pin

from .._checks import as_array, positive_scalar
from ..errors import InputShapeError, InvalidParameterError, NonFiniteInputError

#: Default marker: ``cv2.aruco.DICT_4X4_50`` id 0, 0.08 m (``models/scenes/fiducial.xml``).
DEFAULT_DICTIONARY = cv2.aruco.DICT_4X4_50
DEFAULT_MARKER_ID = 0
DEFAULT_MARKER_LENGTH = 0.08


class Intrinsics(Protocol):
    """Pinhole intrinsics (e.g. :class:`qprate.sim.CameraIntrinsics`): focal lengths and principal point [px]."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


@dataclass(frozen=True)
class MarkerPose:
    """One detection of the marker in an image.

    Attributes:
        lens_T_target: ``L_T_T``, the marker frame in the lens frame [m].
        corners: ``(4, 2)`` refined pixel corners ``(u, v)`` [px], top-left, top-right,
            bottom-right, bottom-left of the marker.
        reprojection_error: RMS distance between the corners and the projection of the
            model corners at ``lens_T_target`` [px].
    """

    lens_T_target: pin.SE3
    corners: np.ndarray
    reprojection_error: float


class MarkerDetector:
    """Finds one ArUco marker in RGB images and estimates its pose ``L_T_T`` by PnP.

    Args:
        marker_length: side of the marker's black square [m], > 0.
        dictionary: a ``cv2.aruco`` predefined dictionary id (e.g. ``cv2.aruco.DICT_4X4_50``).
        marker_id: id of the marker to look for, >= 0.
        parameters: ``cv2.aruco.DetectorParameters``; default: the defaults with sub-pixel
            corner refinement (``CORNER_REFINE_SUBPIX``).

    Raises:
        InvalidParameterError / NonFiniteInputError: a malformed length or id, or an
            unknown dictionary.
    """

    def __init__(
        self,
        marker_length: float = DEFAULT_MARKER_LENGTH,
        *,
        dictionary: int = DEFAULT_DICTIONARY,
        marker_id: int = DEFAULT_MARKER_ID,
        parameters: Any | None = None,
    ) -> None:
        self.marker_length = positive_scalar(marker_length, "marker_length")
        if isinstance(marker_id, bool) or not isinstance(marker_id, (int, np.integer)) or marker_id < 0:
            raise InvalidParameterError(f"marker_id must be an integer >= 0; got {marker_id!r}")
        try:
            self._dictionary = cv2.aruco.getPredefinedDictionary(int(dictionary))
        except (cv2.error, TypeError, ValueError) as exc:
            raise InvalidParameterError(
                f"dictionary must be a cv2.aruco predefined dictionary id (e.g. cv2.aruco.DICT_4X4_50); "
                f"got {dictionary!r}"
            ) from exc
        n_markers = int(self._dictionary.bytesList.shape[0])
        if marker_id >= n_markers:
            raise InvalidParameterError(f"marker_id {marker_id} is not in the dictionary (ids 0..{n_markers - 1})")
        self.marker_id = int(marker_id)
        if parameters is None:
            parameters = cv2.aruco.DetectorParameters()
            parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(self._dictionary, parameters)
        h = 0.5 * self.marker_length
        #: ``(4, 3)`` marker corners in T [m], in the order of :attr:`MarkerPose.corners`.
        self.object_points = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        self.object_points.flags.writeable = False

    def detect(self, image: np.ndarray) -> np.ndarray | None:
        """``(4, 2)`` pixel corners [px] of the marker in ``image``, or None when not found.

        Args:
            image: ``(H, W, 3)`` uint8 RGB image.

        Raises:
            InputShapeError / NonFiniteInputError: as :func:`check_image`.
        """
        return self.detect_all(image).get(self.marker_id)

    def detect_all(self, image: np.ndarray) -> dict[int, np.ndarray]:
        """Every marker of the dictionary in ``image``: id -> ``(4, 2)`` pixel corners [px].

        One detection pass (``cv2.aruco.ArucoDetector.detectMarkers``) for several markers of
        the same dictionary (e.g. a target and a marker on the payload, each then solved by
        its own detector's :meth:`solve`). When an id appears several times, the copy that
        looks largest (perimeter in pixels) is kept.

        Args:
            image: ``(H, W, 3)`` uint8 RGB image.

        Raises:
            InputShapeError / NonFiniteInputError: as :func:`check_image`.
        """
        gray = cv2.cvtColor(np.ascontiguousarray(check_image(image)), cv2.COLOR_RGB2GRAY)
        corners, ids, _ = self._detector.detectMarkers(gray)
        found: dict[int, np.ndarray] = {}
        if ids is None:
            return found
        for c, i in zip(corners, ids.ravel(), strict=True):
            quad = np.asarray(c, dtype=float).reshape(4, 2)
            best = found.get(int(i))
            if best is None or _perimeter(quad) > _perimeter(best):
                found[int(i)] = quad
        return found

    def same_dictionary(self, other: MarkerDetector) -> bool:
        """Whether ``other`` looks for markers of this detector's dictionary (one :meth:`detect_all` serves both)."""
        return np.array_equal(self._dictionary.bytesList, other._dictionary.bytesList)

    def estimate(self, image: np.ndarray, intrinsics: Intrinsics | np.ndarray) -> MarkerPose | None:
        """Detect the marker and solve PnP (``SOLVEPNP_IPPE_SQUARE``) for ``L_T_T``.

        Args:
            image: ``(H, W, 3)`` uint8 RGB image.
            intrinsics: the camera's pinhole intrinsics (an object with ``fx, fy, cx, cy``
                and ``width, height`` [px], such as :class:`qprate.sim.CameraIntrinsics`) or
                a ``(3, 3)`` camera matrix; no lens distortion.

        Returns:
            The detection, or None when the marker is not found, PnP fails, or the pose is
            not finite or puts the marker behind the lens.

        Raises:
            InputShapeError / NonFiniteInputError: a malformed image or intrinsics, or an
                image whose size differs from the intrinsics' ``width`` x ``height``.
        """
        k = checked_intrinsics(image, intrinsics)
        return self.solve(self.detect(image), k)

    def solve(self, corners: np.ndarray | None, camera: np.ndarray) -> MarkerPose | None:
        """PnP (``SOLVEPNP_IPPE_SQUARE``) of this detector's marker from its ``(4, 2)`` pixel corners [px].

        Args:
            corners: the marker's corners in the order of :attr:`object_points` (as
                :meth:`detect` returns them), or None (then None is returned).
            camera: ``(3, 3)`` camera matrix ``K`` [px] (e.g. from :func:`checked_intrinsics`).

        Returns:
            The detection, or None when ``corners`` is None, PnP fails, or the pose is not
            finite or puts the marker behind the lens.
        """
        if corners is None:
            return None
        corners = np.array(corners, dtype=float).reshape(4, 2)
        try:
            ok, rvec, tvec = cv2.solvePnP(self.object_points, corners, camera, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        except cv2.error:
            return None
        if not ok:
            return None
        rvec, tvec = np.asarray(rvec, dtype=float).ravel(), np.asarray(tvec, dtype=float).ravel()
        if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))) or tvec[2] <= 0.0:
            return None
        rot = cv2.Rodrigues(rvec)[0]
        projected, _ = cv2.projectPoints(self.object_points, rvec, tvec, camera, None)
        rms = float(np.sqrt(np.mean(np.sum((projected.reshape(4, 2) - corners) ** 2, axis=1))))
        corners.flags.writeable = False
        return MarkerPose(pin.SE3(rot, tvec), corners, rms)


def _perimeter(corners: np.ndarray) -> float:
    """Perimeter [px] of a ``(4, 2)`` pixel quadrilateral."""
    return float(np.linalg.norm(np.roll(corners, 1, axis=0) - corners, axis=1).sum())


def checked_intrinsics(image: np.ndarray, intrinsics: Intrinsics | np.ndarray) -> np.ndarray:
    """The ``(3, 3)`` camera matrix [px] of ``intrinsics``, checked against the size of ``image``.

    Raises:
        InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed image or
            intrinsics (:func:`check_image`, :func:`camera_matrix`), or an image whose size
            differs from the intrinsics' ``width`` x ``height``.
    """
    k = camera_matrix(intrinsics)
    image = check_image(image)
    size = intrinsics_size(intrinsics)
    if size is not None and image.shape[:2] != (size[1], size[0]):
        raise InputShapeError(
            f"image is {image.shape[1]} x {image.shape[0]} px but the intrinsics are for "
            f"{size[0]} x {size[1]} px (width x height)"
        )
    return k


def check_image(image: object, name: str = "image") -> np.ndarray:
    """Return ``image`` if it is an ``(H, W, 3)`` uint8 RGB array (H, W >= 1).

    Raises:
        NonFiniteInputError: a float array containing NaN or inf.
        InputShapeError: not an array, another shape, or another dtype.
    """
    if not isinstance(image, np.ndarray):
        raise InputShapeError(f"{name} must be a numpy array of shape (H, W, 3) and dtype uint8; "
                              f"got {type(image).__name__}")
    if image.dtype.kind in "fc" and not np.all(np.isfinite(image)):
        raise NonFiniteInputError(f"{name} contains NaN or inf; an RGB image must be (H, W, 3) uint8")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise InputShapeError(f"{name} must have shape (H, W, 3) (RGB); got shape {image.shape}")
    if image.dtype != np.uint8:
        raise InputShapeError(f"{name} must have dtype uint8 (0..255 per channel); got {image.dtype}")
    return image


def camera_matrix(intrinsics: Intrinsics | np.ndarray) -> np.ndarray:
    """``(3, 3)`` camera matrix ``K`` [px] of intrinsics or of a matrix (validated).

    Raises:
        InputShapeError / NonFiniteInputError / InvalidParameterError: not intrinsics, not a
            finite upper-triangular ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` with ``fx, fy > 0``.
    """
    if isinstance(intrinsics, np.ndarray):
        k = as_array(intrinsics, (3, 3), "camera matrix")
    else:
        try:
            fx, fy, cx, cy = (float(getattr(intrinsics, a)) for a in ("fx", "fy", "cx", "cy"))
        except (AttributeError, TypeError, ValueError) as exc:
            raise InvalidParameterError(
                f"intrinsics must have fx, fy, cx, cy (e.g. qprate.sim.CameraIntrinsics) or be a (3, 3) matrix; "
                f"got {type(intrinsics).__name__}"
            ) from exc
        k = as_array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], (3, 3), "camera matrix")
    if k[0, 0] <= 0.0 or k[1, 1] <= 0.0 or np.any(k[[1, 2, 2], [0, 0, 1]] != 0.0) or k[2, 2] != 1.0:
        raise InvalidParameterError(
            f"camera matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0; got {k.tolist()}"
        )
    return k


def intrinsics_size(intrinsics: Intrinsics | np.ndarray) -> tuple[int, int] | None:
    """``(width, height)`` [px] of intrinsics that state them, else None (a bare matrix)."""
    if isinstance(intrinsics, np.ndarray):
        return None
    w, h = getattr(intrinsics, "width", None), getattr(intrinsics, "height", None)
    return None if w is None or h is None else (int(w), int(h))
