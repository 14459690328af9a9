"""Small fixed-size vector operations for the per-step hot paths, without NumPy's per-call overhead.

Each function works on 3-vectors given as float64 arrays or sequences of three floats and
computes the same products as :func:`numpy.cross` / :func:`numpy.linalg.norm`, component by
component in plain floats (the order of the operations of ``a_y b_z - a_z b_y`` etc.). They
are for arrays the library built itself; public entry points validate their inputs first.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

try:
    from ._native._kernel import rotate_halves as _rotate_halves
except ImportError:  # the compiled kernel is not built: NumPy's product below
    _rotate_halves = None


def rotate_halves(x: np.ndarray, rot: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out = (R v, R w)`` for a twist or wrench ``x = (v, w)`` (6,) and a rotation ``R`` (3, 3); returns ``out``.

    The compiled product (``rotate_halves`` of ``qprate/_native/motion.c``) when ``x``, ``rot`` and ``out``
    are native float64 arrays, else NumPy's ``x.reshape(2, 3) @ R^T``; the two agree to rounding.
    """
    if _rotate_halves is not None:
        try:
            _rotate_halves(x, rot, out)
            return out
        except TypeError:
            pass
    np.dot(np.asarray(x, dtype=float).reshape(2, 3), rot.T, out=out.reshape(2, 3))
    return out


def cross3(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray, out: np.ndarray,
           scale: float = 1.0) -> np.ndarray:
    """``out[:] = scale * (a x b)`` for 3-vectors (``out`` a float64 array of 3 entries); returns ``out``."""
    ax, ay, az = float(a[0]), float(a[1]), float(a[2])
    bx, by, bz = float(b[0]), float(b[1]), float(b[2])
    out[0] = scale * (ay * bz - az * by)
    out[1] = scale * (az * bx - ax * bz)
    out[2] = scale * (ax * by - ay * bx)
    return out


def norm3(a: Sequence[float] | np.ndarray) -> float:
    """Euclidean norm of a 3-vector."""
    x, y, z = float(a[0]), float(a[1]), float(a[2])
    return math.sqrt(x * x + y * y + z * z)


def shift_twist(twist: np.ndarray, r: Sequence[float] | np.ndarray) -> np.ndarray:
    """``v += w x r`` in place on a ``(6,)`` twist ``(v, w)``: the twist of a point at ``r`` from its origin.

    Eq. 1 inverted (``docs/equations.md``): the wrist twist ``(v_W, w_W)`` with ``r`` from the
    wrist origin to the MRF origin (same axes) becomes the MRF twist ``(v_W + w_W x r, w_W)``.
    Returns ``twist``.
    """
    wx, wy, wz = float(twist[3]), float(twist[4]), float(twist[5])
    rx, ry, rz = float(r[0]), float(r[1]), float(r[2])
    twist[0] += wy * rz - wz * ry
    twist[1] += wz * rx - wx * rz
    twist[2] += wx * ry - wy * rx
    return twist


def max_abs_difference(a: np.ndarray, b: np.ndarray) -> float:
    """``max |a - b|`` over the entries of two equal-shape float arrays (NaN or inf as NumPy gives them)."""
    d = (a - b).tolist()
    if not math.isfinite(math.fsum(d)):
        return float(np.max(np.abs(a - b)))
    return max(map(abs, d))


def largest_difference(rows: list[tuple[float, ...]]) -> float:
    """``max_i max_k |rows[i][k] - rows[0][k]|`` over rows of floats (0 for fewer than two; NaN if any is NaN)."""
    first = rows[0]
    worst = 0.0
    for row in rows[1:]:
        for x, y in zip(row, first, strict=True):
            d = abs(x - y)
            if not d <= worst:  # larger, or NaN
                if math.isnan(d):
                    return d
                worst = d
    return worst
