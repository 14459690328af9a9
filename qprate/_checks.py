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

try:  # the compiled kernel's finiteness checks (one C call instead of a numpy reduction)
    from ._native._kernel import finite_matrix as _finite_matrix
    from ._native._kernel import finite_vector as _finite_vector
except ImportError:  # pragma: no cover - only without a compiled build
    _finite_matrix = _finite_vector = None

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
    if type(value) is np.ndarray and value.dtype == np.float64:  # the common case, checked first
        return value.copy()
    if value is None or isinstance(value, (str, bytes, bool, np.bool_, complex, np.complexfloating)):
        raise TypeError(f"not a real number: {type(value).__name__} {value!r:.60}")
    if isinstance(value, numbers.Real) and not isinstance(value, np.generic):
        return np.array(float(value))
    raw = np.asarray(value)  # ragged sequences raise ValueError here
    if raw.dtype.kind not in _NUMERIC_KINDS:
        raise TypeError(f"not real numbers: array of dtype {raw.dtype} from {type(value).__name__} {value!r:.60}")
    return np.array(raw, dtype=np.float64)


def finite_values(arr: np.ndarray) -> bool:
    """Whether every entry of a 1-D or 2-D float64 array is finite (one C call when the kernel is built)."""
    if _finite_vector is not None:
        if arr.ndim == 1 and _finite_vector(arr, arr.shape[0]):
            return True
        if arr.ndim == 2 and _finite_matrix(arr, arr.shape[0], arr.shape[1]):
            return True
    return bool(np.isfinite(arr).all())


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
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == shape:
        if _finite_vector is not None:  # native, aligned and finite: a copy, nothing else to check
            if len(shape) == 1 and _finite_vector(value, shape[0]):
                return value.copy()
            if len(shape) == 2 and _finite_matrix(value, shape[0], shape[1]):
                return value.copy()
        arr = value.copy()
        if math.isfinite(arr.sum()):  # a finite sum has no NaN or inf term
            return arr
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
    x = _real_scalar(value, name)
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


# ---------------------------------------------------------------------- documented ranges of settings

#: Largest task weight, ``rho``, null-space weight and objective gain accepted (dimensionless / [rad/s]).
MAX_WEIGHT = 1e6
#: Largest singular-neighbourhood threshold accepted [mixed m and rad units].
MAX_THRESHOLD = 10.0
#: Largest verification tolerance accepted [rad/s].
MAX_VERIFY_TOL = 1e-3
#: Largest acceleration limit accepted [rad/s^2 or m/s^2].
MAX_ACCELERATION = 1e6
#: Largest iteration cap a QP backend accepts (per solve).
MAX_ITERATIONS = 10**6
#: Largest magnitude of an entry of an assembled QP handed to a solver (its squares stay finite).
QP_MAGNITUDE = 1e150


def ranged_scalar(value: Any, name: str, lo: float, hi: float, *, lo_open: bool = False, unit: str = "") -> float:
    """Return ``value`` as a finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``).

    Raises:
        InvalidParameterError: not one real number (see :func:`float_array`).
        NonFiniteInputError: NaN or inf.
        SettingRangeError: outside the range (the message gives the range).
    """
    from .errors import SettingRangeError

    x = positive_scalar(value, name, allow_zero=True) if lo >= 0.0 else _real_scalar(value, name)
    if x > hi or x < lo or (lo_open and x == lo):
        span = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise SettingRangeError(f"{name} must lie in {span}{' ' + unit if unit else ''}; got {x:g}")
    return x


def _real_scalar(value: Any, name: str) -> float:
    if type(value) is float and value - value == 0.0:  # a finite Python float
        return value
    try:
        arr = float_array(value)
        if arr.size != 1:
            raise ValueError(f"{arr.size} values")
        x = float(arr.reshape(()))
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be a real number; got {_describe(value)}") from exc
    if not math.isfinite(x):
        raise NonFiniteInputError(f"{name} must be finite; got {x}")
    return x


def ranged_vector(value: Any, n: int | None, name: str, lo: float, hi: float, *, lo_open: bool = False,
                  unit: str = "") -> np.ndarray:
    """Return a finite vector with every entry in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``).

    Args:
        value: a scalar (broadcast to ``n`` entries) or ``n`` values; with ``n`` None any 1-D
            sequence of at least one value (its length is checked where it is used).
        n: the length, or None.
        name: the argument's name in error messages.
        lo: the smallest value allowed.
        hi: the largest value allowed.
        lo_open: exclude ``lo`` itself.
        unit: the unit named in error messages.

    Raises:
        InvalidParameterError: not real numbers (see :func:`float_array`).
        InputShapeError: neither a scalar nor ``n`` values (or not 1-D).
        NonFiniteInputError: NaN or inf.
        SettingRangeError: an entry outside the range.
    """
    from .errors import SettingRangeError

    try:
        arr = float_array(value)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be a number or {n or 'a vector of'} numbers; "
                                    f"got {_describe(value)}") from exc
    if arr.ndim == 0 and n is not None:
        arr = np.full(n, float(arr))
    if n is None and (arr.ndim != 1 or arr.size == 0):
        raise InputShapeError(f"{name} must be a 1-D sequence of one value per joint; got shape {arr.shape}")
    arr = as_vector(arr, arr.size if n is None else n, name)
    bad = (arr > hi) | (arr < lo) | ((arr == lo) if lo_open else False)
    if np.any(bad):
        span = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        i = int(np.flatnonzero(bad)[0])
        raise SettingRangeError(f"{name} must lie in {span}{' ' + unit if unit else ''} on every entry; "
                                f"entry {i} is {arr[i]:g}")
    return arr


def acceleration_limits(value: Any, name: str = "acceleration_limits") -> np.ndarray | None:
    """None, or ``(nv,)`` joint acceleration limits, each in ``(0, MAX_ACCELERATION]`` [rad/s^2 or m/s^2].

    The one validator of acceleration limits (every resolver uses it); the length is checked
    against the arm when a controller is built (:func:`check_acceleration_length`).

    Raises:
        InvalidParameterError / InputShapeError / NonFiniteInputError / SettingRangeError:
            see :func:`ranged_vector` (a scalar is refused: give one value per joint).
    """
    if value is None:
        return None
    if np.ndim(value) == 0 and not isinstance(value, (str, bytes)):
        raise InputShapeError(f"{name} must be a 1-D sequence of one value per joint [rad/s^2]; got "
                              f"{_describe(value)}")
    return ranged_vector(value, None, name, 0.0, MAX_ACCELERATION, lo_open=True, unit="rad/s^2")


def check_acceleration_length(a_max: np.ndarray | None, nv: int, arm_name: str) -> None:
    """Raise :class:`~qprate.errors.InputShapeError` unless ``a_max`` is None or has ``nv`` entries."""
    if a_max is not None and a_max.shape != (nv,):
        raise InputShapeError(f"acceleration_limits has {a_max.size} entries but arm {arm_name!r} has {nv} joints; "
                              "give one acceleration limit per joint")


def iteration_cap(value: Any, name: str, hi: int = MAX_ITERATIONS) -> int:
    """Return ``value`` as an int in ``[1, hi]`` (an iteration cap); bools, floats and strings are refused.

    Raises:
        InvalidParameterError: not an integer.
        SettingRangeError: outside ``[1, hi]``.
    """
    from .errors import SettingRangeError

    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise InvalidParameterError(f"{name} must be an integer in [1, {hi}]; got {_describe(value)}")
    if not 1 <= int(value) <= hi:
        raise SettingRangeError(f"{name} must lie in [1, {hi}]; got {int(value)}")
    return int(value)


def qp_out_of_range(*arrays: np.ndarray | None) -> str:
    """Why an assembled QP may not be handed to a solver, or ``""`` when it may.

    Every entry of the given arrays (``P, q, lb, ub`` and, for a coupled cell, ``A, b``) must be
    finite with magnitude at most :data:`QP_MAGNITUDE`; None entries are skipped.
    """
    for k, arr in enumerate(arrays):
        if arr is None:
            continue
        a = np.asarray(arr, dtype=float)
        if a.size and not np.all(np.isfinite(a)):
            return f"assembled QP is not finite (array {k} holds NaN or inf); zero rate or scaled reference used"
        if a.size and float(np.max(np.abs(a))) > QP_MAGNITUDE:
            return (f"assembled QP out of range (an entry of array {k} exceeds {QP_MAGNITUDE:g}); "
                    "zero rate or scaled reference used")
    return ""
