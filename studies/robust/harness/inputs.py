"""The fuzz's valid-but-unusual inputs: other representations, extreme magnitudes, extreme settings.

* :func:`represent`: a valid value in another representation (big-endian ``>f8``, float32,
  integers, Python lists, Fortran-ordered, strided, read-only, or all of big-endian, strided and
  read-only at once) together with the native float64 array it stands for exactly. A step given
  the representation must give results bit-identical to the step given the native array.
* :func:`extreme_twist`: a finite twist of extreme magnitude (components up to 1e308, or as
  tiny as 1e-300 and subnormal). A step given it must give finite outputs within the limits,
  or raise a named :class:`~qprate.errors.QprateError`.
* :func:`bad_setting`: an out-of-range resolver or objective setting (1e300, inf, NaN,
  negative, zero where the range is open, just past the documented bound). Construction must
  raise a named error whose message names the setting.

Units: twists [m/s, rad/s], joint angles [rad].
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from qprate.errors import QprateError
from qprate.objectives import JointLimitDistance, Manipulability
from qprate.resolvers import QPResolver, ReferenceResolver, ScaledResolver

#: Representation kinds of :func:`represent`.
KINDS = ("big_endian", "float32", "int", "list", "fortran", "strided", "readonly", "mixed")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a


def _strided(rng: np.random.Generator, a: np.ndarray) -> np.ndarray:
    """A non-contiguous view holding ``a``: every s-th entry of a larger buffer, reversed half of the time."""
    s = int(rng.integers(2, 4))
    if rng.random() < 0.5:
        buf = np.zeros((*a.shape[:-1], a.shape[-1] * s), dtype=a.dtype)
        buf[..., ::s] = a
        return buf[..., ::s]
    buf = np.zeros((*a.shape[:-1], a.shape[-1] * s), dtype=a.dtype)
    view = buf[..., ::-s]
    view[...] = a
    return view


def _fortran(a: np.ndarray) -> np.ndarray:
    """``a`` in Fortran order; a vector is one row of a Fortran-ordered pair (so not contiguous)."""
    if a.ndim >= 2:
        return np.asfortranarray(a)
    return np.asfortranarray(np.stack([a, np.zeros_like(a)]))[0]


def represent(rng: np.random.Generator, native: np.ndarray, kind: str) -> tuple[np.ndarray, Any]:
    """``(exact, value)``: ``value`` is ``exact`` (a native float64 array) in representation ``kind``.

    ``float32`` and ``int`` round ``native`` first (to float32, to whole numbers), so that
    ``exact`` is the value the representation holds exactly; the others keep ``native``.
    """
    native = np.ascontiguousarray(native, dtype=np.float64)
    if kind == "float32":
        v32 = native.astype(np.float32)
        return v32.astype(np.float64), v32
    if kind == "int":
        vi = np.rint(native).astype(np.int64 if rng.random() < 0.5 else np.int32)
        return vi.astype(np.float64), vi
    if kind == "big_endian":
        return native, native.astype(">f8")
    if kind == "list":
        return native, native.tolist()
    if kind == "fortran":
        return native, _fortran(native)
    if kind == "strided":
        return native, _strided(rng, native)
    if kind == "readonly":
        return native, _readonly(native)
    if kind == "mixed":  # big-endian, strided and read-only at once
        v = _strided(rng, native.astype(">f8"))
        v.flags.writeable = False
        return native, v
    raise ValueError(f"unknown representation {kind!r}")


def pick_kind(rng: np.random.Generator, *, rounding: bool = True) -> str:
    """A representation kind; ``rounding=False`` leaves out those that round (for joint angles)."""
    pool = KINDS if rounding else tuple(k for k in KINDS if k not in ("float32", "int"))
    return pool[int(rng.integers(len(pool)))]


def extreme_twist(rng: np.random.Generator, shape: tuple[int, ...] = (6,)) -> np.ndarray:
    """A finite twist of extreme magnitude: huge (1e100 to 1e308), tiny (1e-308 to 1e-300, subnormal) or mixed."""
    c = int(rng.integers(4))
    sign = rng.choice([-1.0, 1.0], shape)
    if c == 0:  # one huge component
        x = np.zeros(shape)
        x.flat[int(rng.integers(x.size))] = 10.0 ** rng.uniform(100, 308)
        return x * sign
    if c == 1:  # every component huge, up to 1e308
        return sign * 10.0 ** rng.uniform(200, 308, shape)
    if c == 2:  # every component tiny (some subnormal)
        x = sign * 10.0 ** rng.uniform(-308, -300, shape)
        if rng.random() < 0.2:
            x.flat[int(rng.integers(x.size))] = 5e-324
        return x
    huge = rng.random(shape) < 0.5  # huge and tiny mixed
    return sign * np.where(huge, 10.0 ** rng.uniform(250, 308, shape), 10.0 ** rng.uniform(-308, -300, shape))


#: Out-of-range scalars: enormous, infinite, NaN, negative.
_BAD_SCALARS = (1e300, 1e308, math.inf, -math.inf, math.nan, -1.0, -1e-300)


def bad_setting(rng: np.random.Generator, nv: int) -> tuple[str, Callable[[], Any]]:
    """``(setting, construct)``: a construction with one setting out of its range, which must raise.

    Settings: ``rho`` (in [0, 1e6]), ``task_weights`` ([0, 1e6] each), ``nullspace_weight``
    ((0, 1e6]), ``singular_threshold`` ((0, 10], QP and reference mode), ``verify_tol``
    ((0, 1e-3]), ``acceleration_limits`` (QP and scaled resolvers), objective gains
    (:class:`~qprate.objectives.Manipulability`, :class:`~qprate.objectives.JointLimitDistance`).
    """
    v = float(_BAD_SCALARS[int(rng.integers(len(_BAD_SCALARS)))])
    c = int(rng.integers(9))
    if c == 0:
        val = v if rng.random() < 0.5 else 1e6 * (1 + 1e-15)
        return "rho", lambda: QPResolver(rho=val)
    if c == 1:
        w = np.ones(6)
        w[int(rng.integers(6))] = v
        tw: Any = w if rng.random() < 0.5 else v
        return "task_weights", lambda: QPResolver(task_weights=tw)
    if c == 2:
        val = v if rng.random() < 0.8 else 0.0
        return "nullspace_weight", lambda: QPResolver(nullspace_weight=val)
    if c == 3:
        val = v if rng.random() < 0.7 else float(rng.choice([0.0, 10.5]))
        return "singular_threshold", lambda: QPResolver(singular_threshold=val)
    if c == 4:
        val = v if rng.random() < 0.7 else float(rng.choice([0.0, 10.5]))
        return "singular_threshold", lambda: ReferenceResolver(singular_threshold=val)
    if c == 5:
        val = v if rng.random() < 0.7 else float(rng.choice([0.0, 1.0]))
        return "verify_tol", lambda: QPResolver(verify_tol=val)
    if c in (6, 7):
        a = np.full(nv, 20.0)
        if rng.random() < 0.5:
            a[:] = v
        else:
            a[int(rng.integers(nv))] = v
        if c == 6:
            return "acceleration_limits", lambda: QPResolver(acceleration_limits=a)
        return "acceleration_limits", lambda: ScaledResolver(acceleration_limits=a)
    obj = Manipulability if rng.random() < 0.5 else JointLimitDistance
    return "gain", lambda: QPResolver(objectives=(obj(v),))


def expect_refused(stats: Any, rng: np.random.Generator, nv: int) -> None:
    """Deliver one out-of-range setting (:func:`bad_setting`) and book the outcome in ``stats``."""
    name, construct = bad_setting(rng, nv)
    stats.bad_inputs["settings"] += 1
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                construct()
            finally:
                for w in caught:
                    stats.warnings[f"settings: {w.category.__name__}: {w.message}"] += 1
    except QprateError as exc:
        stats.raised[type(exc).__name__] += 1
        if name not in str(exc):
            stats.unnamed_errors += 1
            stats.unnamed.append(f"settings: the message does not name {name}: {exc}"[:300])
    except Exception as exc:
        stats.unnamed_errors += 1
        stats.unnamed.append(f"settings {name}: {type(exc).__name__}: {exc}"[:300])
    else:
        stats.unnamed_errors += 1
        stats.unnamed.append(f"settings: {name} out of range accepted")


def same_to_rounding(a: Any, b: Any, ulps: float = 16.0) -> bool:
    """Whether two results agree to ``ulps`` units in the last place of each array's largest entry.

    ``a`` and ``b`` are arrays, floats or sequences of them, compared array by array.

    Bit identity is too strict for results that go through NumPy's vectorised reductions: those
    group their terms by the operands' memory alignment, so two equal inputs held at different
    addresses can differ in the last bits (seen: 8e-17 rad/s on rates of 0.22 rad/s in a
    safety-layer step). Everything
    the compiled kernel reads is still converted to one native representation first.
    """
    if bits(a) == bits(b):
        return True
    xs, ys = _arrays(a), _arrays(b)
    if len(xs) != len(ys):
        return False
    for fa, fb in zip(xs, ys, strict=True):
        if fa.shape != fb.shape:
            return False
        finite = np.isfinite(fa) & np.isfinite(fb)
        if not np.array_equal(fa[~finite], fb[~finite], equal_nan=True):
            return False
        if not finite.any():
            continue
        scale = max(float(np.max(np.abs(fa[finite]))), float(np.max(np.abs(fb[finite]))))
        with np.errstate(over="ignore", invalid="ignore"):
            if not np.all(np.abs(fa[finite] - fb[finite]) <= ulps * np.finfo(float).eps * scale):
                return False
    return True


def _arrays(v: Any) -> list[np.ndarray]:
    if isinstance(v, (list, tuple)):
        return [x for e in v for x in _arrays(e)]
    return [np.ascontiguousarray(v, dtype=np.float64).ravel()]


def bits(*values: Any) -> bytes:
    """The bytes of ``values`` as native float64 (arrays, sequences of arrays, floats): bit-exact comparisons."""
    out = []
    for v in values:
        if isinstance(v, (list, tuple)):
            out.append(bits(*v))
        else:
            out.append(np.ascontiguousarray(v, dtype=np.float64).tobytes())
    return b"|".join(out)
