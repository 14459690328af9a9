"""Pose helpers of the vision controller: a validated rigid transform and the log-map pose error."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .._checks import as_array
from ..errors import InputShapeError, InvalidParameterError


def pose_error(crf_T_mrf: pin.SE3, crf_T_des: pin.SE3) -> np.ndarray:
    """(6,) log-map pose error in CRF axes, as :class:`~qprate.sources.position.PositionSource`.

    ``e_p = p_DES - p_MRF`` [m], ``e_o = CRF_R_MRF log3(inv(CRF_R_MRF) CRF_R_DES)`` [rad].
    """
    rot = crf_T_mrf.rotation
    out = np.empty(6)
    out[:3] = crf_T_des.translation - crf_T_mrf.translation
    out[3:] = rot @ pin.log3(rot.T @ crf_T_des.rotation)
    return out


def checked_pose(pose: object, name: str) -> pin.SE3:
    """``pose`` (a ``pinocchio.SE3`` or a ``(4, 4)`` homogeneous matrix [m]) as a re-orthonormalised SE3.

    Raises:
        InputShapeError / NonFiniteInputError: not a finite ``(4, 4)`` matrix, a last row other
            than ``(0, 0, 0, 1)``, or not a proper rotation (``R^T R = I``, ``det R = +1``).
    """
    hom = pose.homogeneous if isinstance(pose, pin.SE3) else pose
    hom = as_array(hom, (4, 4), name)
    rot = hom[:3, :3]
    if np.max(np.abs(hom[3] - (0.0, 0.0, 0.0, 1.0))) > 1e-9:
        raise InputShapeError(f"{name} must have last row (0, 0, 0, 1)")
    if np.linalg.norm(rot.T @ rot - np.eye(3)) > 1e-6 or np.linalg.det(rot) < 0:
        raise InputShapeError(f"{name} must have a proper rotation (R^T R = I, det R = +1)")
    u, _, vt = np.linalg.svd(rot)  # re-orthonormalise (site matrices are float rounded)
    return pin.SE3(u @ vt, hom[:3, 3].copy())


def lens_spec(lens: str | pin.SE3) -> str | pin.SE3:
    """A lens given as a non-empty frame name or as ``Wrist_T_L`` (validated)."""
    if isinstance(lens, str):
        if not lens:
            raise InvalidParameterError("lens must be a non-empty frame name or a pinocchio.SE3 (Wrist_T_L)")
        return lens
    if isinstance(lens, pin.SE3):
        return checked_pose(lens, "lens pose Wrist_T_L")
    raise InputShapeError(f"lens must be a frame name or a pinocchio.SE3 (Wrist_T_L); got {lens!r}")
