"""Input validation shared by the whole library.

Each helper converts its argument to a float ``numpy`` array and raises a named
:class:`~qprate.errors.QprateError` subclass when it is malformed, so that
callers can validate every input before they touch any state.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from .errors import InputShapeError, InvalidParameterError, ModelLoadError, NonFiniteInputError

#: numpy dtype kinds read as numbers: signed and unsigned integers, floats.
_NUMERIC_KINDS = frozenset("iuf")


def float_array(value: Any) -> np.ndarray:
    """Return ``value`` as a new float64 array if it holds real numbers only.

    ``np.array(value, dtype=float)`` alone also reads strings of digits (``"0.5"``), ``None``
    (as NaN), booleans and, with a warning, complex numbers (dropping the imaginary part);
    none of these is a number here. Accepted: Python ``int`` and ``float``, numpy integer and
    float scalars and arrays, other :class:`numbers.Real` scalars (``fractions.Fraction``), and
    (nested) sequences of them.

    Raises:
        TypeError: ``value`` is (or holds) a string, bytes, None, a bool, a complex number or
            another object that is not a real number.
        ValueError: a ragged sequence.
    """
    if value is None or isinstance(value, (str, bytes, bool, np.bool_, complex, np.complexfloating)):
        raise TypeError(f"not a real number: {type(value).__name__} {value!r:.60}")
    if isinstance(value, numbers.Real) and not isinstance(value, np.generic):
        return np.array(float(value))
    raw = np.asarray(value)  # ragged sequences raise ValueError here
    if raw.dtype.kind not in _NUMERIC_KINDS:
        raise TypeError(f"not real numbers: array of dtype {raw.dtype} from {type(value).__name__} {value!r:.60}")
    return np.array(raw, dtype=np.float64)


def _describe(value: Any) -> str:
    """A short description of a malformed value for error messages."""
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 60 else text[:57] + '...'}"


def as_array(value: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Return ``value`` as a new float64 array of exactly ``shape``, finite everywhere.

    Raises:
        InputShapeError: not real numbers (see :func:`float_array`), or of another shape.
        NonFiniteInputError: contains NaN or inf.
    """
    try:
        arr = float_array(value)
    except (TypeError, ValueError) as exc:
        raise InputShapeError(f"{name} must be numeric of shape {shape}; got {_describe(value)}") from exc
    if arr.shape != shape:
        raise InputShapeError(f"{name} must have shape {shape}; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr.ravel()))
        raise NonFiniteInputError(
            f"{name} must be finite; entries {bad.tolist()[:8]} are NaN or inf (flattened indices)"
        )
    return arr


def as_vector(value: Any, n: int, name: str) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``n``."""
    return as_array(value, (n,), name)


def as_bound_vector(value: Any, n: int, name: str) -> np.ndarray:
    """Return a length-``n`` vector that may contain +-inf but no NaN (used for limits).

    Raises:
        InputShapeError: not real numbers (see :func:`float_array`), or of another shape.
        NonFiniteInputError: contains NaN.
    """
    try:
        arr = float_array(value)
    except (TypeError, ValueError) as exc:
        raise InputShapeError(f"{name} must be numeric of shape ({n},) or a scalar; got {_describe(value)}") from exc
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InputShapeError(f"{name} must have shape ({n},) or be a scalar; got shape {arr.shape}")
    if np.any(np.isnan(arr)):
        raise NonFiniteInputError(f"{name} must not contain NaN (inf is allowed for 'no limit')")
    return arr


def positive_scalar(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float > 0 (or >= 0 with ``allow_zero``).

    Raises:
        InvalidParameterError: not one real number (see :func:`float_array`), or out of range.
        NonFiniteInputError: NaN or inf.
    """
    try:
        arr = float_array(value)
        if arr.size != 1:
            raise ValueError(f"{arr.size} values")
        x = float(arr.reshape(()))
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be a real number; got {_describe(value)}") from exc
    if not np.isfinite(x):
        raise NonFiniteInputError(f"{name} must be finite; got {x}")
    if x < 0.0 or (x == 0.0 and not allow_zero):
        allowed = ">= 0" if allow_zero else "> 0"
        raise InvalidParameterError(f"{name} must be {allowed}; got {x}")
    return x


def nonnegative_vector(value: Any, n: int, name: str) -> np.ndarray:
    """Return a finite length-``n`` vector with every entry >= 0 (a scalar is broadcast).

    Raises:
        InvalidParameterError: not real numbers (see :func:`float_array`), or an entry < 0.
        InputShapeError: neither a scalar nor ``n`` values.
        NonFiniteInputError: NaN or inf.
    """
    try:
        arr = float_array(value)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be a number or {n} numbers >= 0; got {_describe(value)}") from exc
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    arr = as_vector(arr, n, name)
    if np.any(arr < 0.0):
        raise InvalidParameterError(f"{name} must be >= 0 on every axis; got {arr.tolist()}")
    return arr


# ---------------------------------------------------------------------- models, configurations, poses

#: Pinocchio joint models of continuous (unbounded revolute) joints: nq = 2 ``(cos, sin)``, nv = 1.
CONTINUOUS_JOINTS: frozenset[str] = frozenset(
    {"JointModelRUBX", "JointModelRUBY", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned"}
)
#: Largest ``| |(cos, sin)| - 1 |`` accepted in a configuration of a continuous joint.
UNIT_TOLERANCE = 1e-6
#: Pairs closer to unit length than this differ by rounding only and are kept as given.
_ROUNDING = 4.0 * float(np.finfo(np.float64).eps)


def check_chain_joint(model: pin.Model, j: int) -> None:
    """Raise :class:`~qprate.errors.ModelLoadError` unless joint ``j`` may lie on an arm's chain.

    Allowed: 1-dof joints with one coordinate (revolute, prismatic; ``nq = nv = 1``) and
    continuous joints (:data:`CONTINUOUS_JOINTS`; ``nq = 2``, ``nv = 1``).
    """
    kind = model.joints[j].shortname()
    nq, nv = model.nqs[j], model.nvs[j]
    if (nq == 1 and nv == 1) or (nq == 2 and nv == 1 and kind in CONTINUOUS_JOINTS):
        return
    raise ModelLoadError(
        f"joint {model.names[j]!r} ({kind}) has nq={nq}, nv={nv}; supported on the arm chain: 1-dof joints "
        "(revolute, prismatic; nq = nv = 1) and continuous joints (unbounded revolute, "
        f"{', '.join(sorted(CONTINUOUS_JOINTS))}; nq = 2, nv = 1)"
    )


def normalise_unit_pairs(q: np.ndarray, cos_index: Sequence[int], joints: Sequence[str], name: str) -> np.ndarray:
    """Check and normalise, in place, the ``(cos, sin)`` pairs ``q[c], q[c + 1]`` of continuous joints.

    Every pair must have norm 1 within :data:`UNIT_TOLERANCE`; pairs off by more than
    rounding are divided by their norm, the others are kept bit for bit. All pairs are
    checked before any is changed.

    Args:
        q: the configuration (a float64 array owned by the caller), returned.
        cos_index: index of each pair's cosine in ``q``.
        joints: the joints' names, for the error message.
        name: the configuration's name, for the error message.

    Raises:
        InvalidParameterError: a pair is not a unit vector.
    """
    for c, joint in zip(cos_index, joints, strict=True):
        radius = math.hypot(q[c], q[c + 1])
        if abs(radius - 1.0) > UNIT_TOLERANCE:
            raise InvalidParameterError(
                f"{name}[{c}:{c + 2}] = ({q[c]:.9g}, {q[c + 1]:.9g}) of continuous joint {joint!r} has norm "
                f"{radius:.9g}; a continuous joint's configuration is (cos, sin) of its angle, of norm 1 within "
                f"{UNIT_TOLERANCE:g} (Arm.configuration builds one from angles)"
            )
    for c in cos_index:
        radius = math.hypot(q[c], q[c + 1])
        if abs(radius - 1.0) > _ROUNDING:
            q[c] /= radius
            q[c + 1] /= radius
    return q


def as_se3(pose: object, name: str) -> pin.SE3:
    """Validate a pose given as ``pinocchio.SE3`` or ``(4, 4)`` homogeneous matrix [m].

    Raises:
        InputShapeError / NonFiniteInputError: malformed, non-finite, or not a proper rigid
            transform (``R^T R = I``, ``det R = +1``, bottom row ``(0, 0, 0, 1)``).
    """
    if isinstance(pose, pin.SE3):
        hom = pose.homogeneous
    elif isinstance(pose, (list, tuple, np.ndarray)):
        hom = as_array(pose, (4, 4), name)
    else:
        raise InputShapeError(f"{name} must be a pinocchio.SE3 or a (4, 4) homogeneous matrix")
    hom = as_array(hom, (4, 4), name)
    if np.max(np.abs(hom[3] - (0.0, 0.0, 0.0, 1.0))) > 1e-12:
        raise InputShapeError(f"{name} must be homogeneous, with bottom row (0, 0, 0, 1); got {hom[3].tolist()}")
    rot = hom[:3, :3]
    if np.linalg.norm(rot.T @ rot - np.eye(3)) > 1e-9 or np.linalg.det(rot) < 0:
        raise InputShapeError(f"{name} must have a proper rotation (R^T R = I, det R = +1)")
    return pin.SE3(rot.copy(), hom[:3, 3].copy())


def is_ancestor_frame(model: pin.Model, ancestor: int, frame: int) -> bool:
    """Whether frame ``ancestor`` lies on the path from ``frame`` up to the universe."""
    while frame != 0:
        frame = model.frames[frame].parentFrame
        if frame == ancestor:
            return True
    return ancestor == 0


def unknown_frame_message(model: pin.Model, role: str, name: str) -> str:
    """The error message for a frame name ``model`` does not have (lists the known frames)."""
    names = [f.name for f in model.frames]
    shown = ", ".join(names[:40]) + (" ..." if len(names) > 40 else "")
    return f"{role} {name!r} is not a frame of the model; known frames: {shown}"
