"""Input validation shared by the whole library.

Each helper converts its argument to a float ``numpy`` array and raises a named
:class:`~qprate.errors.QprateError` subclass when it is malformed, so that
callers can validate every input before they touch any state.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

from .errors import InputShapeError, InvalidParameterError, NonFiniteInputError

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
