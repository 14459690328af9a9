"""What every robustness rig shares: the period, start angles, tolerances, a settable clock, malformed inputs.

Frames and units: joint angles [rad], rates [rad/s], times [s], speeds [m/s].
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from qprate import load_arm
from qprate.arm import Arm
from qprate.errors import QprateError
from qprate.multiarm import Cell

DT = 2e-3
#: Start configurations [rad].
Q0 = {
    "puma560": np.array([0.3, -0.6, 0.9, 0.4, 0.8, 0.2]),
    "panda": np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]),
}
LIMIT_TOL = 1e-9
#: Round-off allowed on a capped tool-point speed [m/s].
SPEED_TOL = 1e-12
#: Intrinsics of the fuzz's tiny camera images (no marker is ever visible in them).
_K = np.array([[40.0, 0.0, 8.0], [0.0, 40.0, 8.0], [0.0, 0.0, 1.0]])


class _Clock:
    """A settable monotonic clock [s]."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


_NOT_NUMBERS: tuple[Any, ...] = ("not numbers", object(), {"gain": 1.0}, b"\x00\x01", ["0.1", "a"],
                                 "0.1", None, True, [1.0 + 2.0j], ["1.0"])


def _corrupt(rng: np.random.Generator, good: np.ndarray, kind: str, *, none: bool = True) -> Any:
    """A malformed version of ``good``: ``"nonfinite"`` (one entry NaN/+inf/-inf) or ``"shape"``.

    ``"shape"`` gives, with equal chances, a longer, a shorter or a three-fold stacked array, or a value
    that is not numbers (:data:`_NOT_NUMBERS`: strings, numeric strings, objects, dicts, bytes,
    None, a bool, complex numbers, or a sequence of the same length holding a string);
    ``none=False`` leaves out None (for arguments where None has a meaning).
    """
    if kind == "nonfinite":
        bad = np.array(good, dtype=float, copy=True)
        bad.flat[int(rng.integers(bad.size))] = rng.choice([np.nan, np.inf, -np.inf])
        return bad
    choice = int(rng.integers(4))
    if choice == 0:
        return np.zeros(good.size + 1 + int(rng.integers(3)))
    if choice == 1:
        return np.zeros(max(good.size - 1 - int(rng.integers(2)), 0))
    if choice == 2:
        return np.zeros((3, *good.shape))  # three stacked: no arm or cell of this harness takes it
    pool = [v for v in _NOT_NUMBERS if none or v is not None]
    k = int(rng.integers(len(pool) + 1))
    if k == len(pool):  # right length, one entry a string
        bad_list: list[Any] = np.asarray(good, dtype=float).ravel().tolist()
        bad_list[int(rng.integers(len(bad_list)))] = "x"
        return bad_list
    return pool[k]


def _outside(rng: np.random.Generator, arm: Arm, q: np.ndarray) -> np.ndarray:
    out = q.copy()
    j = int(rng.integers(arm.nv))
    excess = 10.0 ** rng.uniform(-6, -0.3)
    out[j] = arm.q_min[j] - excess if rng.random() < 0.5 else arm.q_max[j] + excess
    return out


class _Fuzzer:
    """Bookkeeping for one fuzz run: deliver an input, expect a named error and no state change.

    ``stats`` is the run's :class:`~.fuzzing.FuzzStats` (its counters are updated).
    """

    def __init__(self, stats: Any, snapshot: Callable[[], Any]) -> None:
        self.stats = stats
        self.snapshot = snapshot

    def expect_error(self, fieldname: str, call: Callable[..., Any], *args: Any) -> None:
        st = self.stats
        st.bad_inputs[fieldname] += 1
        before = self.snapshot()
        try:
            call(*args)
        except QprateError as exc:
            st.raised[type(exc).__name__] += 1
        except Exception as exc:
            st.unnamed_errors += 1
            st.unnamed.append(f"{fieldname}: {type(exc).__name__}: {exc}")
        else:
            st.unnamed_errors += 1
            st.unnamed.append(f"{fieldname}: no error for {args!r}"[:300])
        if not _same(before, self.snapshot()):
            st.state_changed += 1


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return a.shape == np.shape(b) and bool(np.array_equal(a, b, equal_nan=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def dual_cell() -> Cell:
    """The two Pandas of ``dual_panda`` as a cell (separate mode, tool-tip MRFs)."""
    arms = [load_arm("dual_panda", p) for p in ("left_", "right_")]
    for a, p in zip(arms, ("left_", "right_"), strict=True):
        a.set_mrf(f"{p}tool_tip")
    return Cell(arms)


def grasp_midway(cell: Cell, q: list[np.ndarray]) -> None:
    """Grasp (joint mode) with the MRF midway between the arms' MRF origins, axes of the first arm's MRF."""
    import pinocchio as pin

    cell.update(q)
    poses = cell.mrf_poses()
    mid = np.mean([p.translation for p in poses], axis=0)
    cell.grasp(pin.SE3(poses[0].rotation, mid))
