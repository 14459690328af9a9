"""The operator session's own records: every operator sample it received, and every control step it ran.

Both are fixed-size rings of numeric columns (the newest ``capacity`` rows are kept), filled
under the session's lock and read as tables of copies (:class:`InputTable`,
:class:`StepTable`; the session's ``input_table()`` and ``step_table()`` take them under its
lock; ``docs/operator.md``, "Records"):

* :class:`InputLog`, one row per operator sample offered to the session: its arrival time on
  the session clock [s], what carried it (:data:`INPUT_KINDS`), its ``(6,)`` deflection
  [device units] and whether it was used (a relay frame older than the newest is not);
* :class:`StepLog`, one row per control step: its scheduled time ``t_k`` on the session
  clock [s], how late it ran (the clock at its end minus ``t_k`` [s]), the operator's
  ``(6,)`` contribution (joystick + gizmo, CRF axes [m/s, rad/s]), the factor the safety
  layer scaled the step's command by (its resume ramp times its speed-cap factor; 0 for a
  held step) and the ``(3,)`` MRF origin in World as the controller saw it at the step's
  encoders [m].

From these the page's behaviour can be checked after the fact: the time the operator's input
was live (:func:`live_time`), the travel it commanded (:meth:`StepTable.travel`) and the
motion the MRF made.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: What carried an operator sample (the :attr:`InputLog.kind` codes are indices into this).
INPUT_KINDS: tuple[str, ...] = ("deadman", "stick", "relay", "gizmo")


class _Ring:
    """Columns of a fixed number of rows; row ``count - 1`` is the newest."""

    def __init__(self, capacity: int, columns: dict[str, tuple[tuple[int, ...], type]]) -> None:
        self.capacity = max(2, int(capacity))
        self._cols = {n: np.zeros((self.capacity, *shape), dtype=dt) for n, (shape, dt) in columns.items()}
        self.count = 0

    def _row(self) -> int:
        row = self.count % self.capacity
        self.count += 1
        return row

    def _columns(self, since: float | None = None) -> dict[str, np.ndarray]:
        """Every column of the kept rows, oldest first, from the first row whose time is ``>= since`` (copies)."""
        n = min(self.count, self.capacity)
        idx = np.arange(self.count - n, self.count) % self.capacity
        if since is not None:
            idx = idx[int(np.searchsorted(self._cols["time"][idx], since, side="left")):]
        return {name: col[idx] for name, col in self._cols.items()}

    def __len__(self) -> int:
        return min(self.count, self.capacity)


@dataclass(frozen=True)
class InputTable:
    """The operator samples of an :class:`InputLog`, oldest first (copies; module doc).

    Attributes:
        time: ``(n,)`` arrival on the session clock [s].
        kind: ``(n,)`` index into :data:`INPUT_KINDS`.
        sample: ``(n, 6)`` deflection [device units].
        used: ``(n,)`` whether the session used it.
    """

    time: np.ndarray
    kind: np.ndarray
    sample: np.ndarray
    used: np.ndarray

    def samples(self, kinds: Sequence[str] = INPUT_KINDS, t0: float = -np.inf,
                t1: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """``(times (m,) [s], samples (m, 6))`` of the used samples of ``kinds`` that arrived in ``[t0, t1]``."""
        codes = [INPUT_KINDS.index(x) for x in kinds]
        keep = self.used & np.isin(self.kind, codes) & (self.time >= t0) & (self.time <= t1)
        return self.time[keep], self.sample[keep]


@dataclass(frozen=True)
class StepTable:
    """The control steps of a :class:`StepLog`, oldest first (copies; module doc).

    Attributes:
        time: ``(n,)`` scheduled step time ``t_k`` on the session clock [s].
        lag: ``(n,)`` the clock at the step's end minus ``t_k`` [s].
        rate: ``(n, 6)`` the operator's contribution, CRF axes [m/s, rad/s].
        scale: ``(n,)`` the safety layer's factor on the step's command (module doc).
        mrf: ``(n, 3)`` the MRF origin in World at the step's encoders [m].
    """

    time: np.ndarray
    lag: np.ndarray
    rate: np.ndarray
    scale: np.ndarray
    mrf: np.ndarray

    def window(self, t0: float = -np.inf, t1: float = np.inf) -> np.ndarray:
        """Boolean mask of the steps whose time lies in ``[t0, t1]``."""
        return (self.time >= t0) & (self.time <= t1)

    def travel(self, dt: float, t0: float = -np.inf, t1: float = np.inf, *, scaled: bool = False) -> np.ndarray:
        """``(6,)`` the operator's commanded travel over the steps in ``[t0, t1]`` [m, rad].

        ``sum_k rate_k dt``, or with ``scaled`` ``sum_k scale_k rate_k dt``: what the safety
        layer passed on of it.
        """
        m = self.window(t0, t1)
        rate = self.rate[m] * self.scale[m, None] if scaled else self.rate[m]
        return rate.sum(axis=0) * float(dt)


class InputLog(_Ring):
    """One row per operator sample offered to the session (module doc).

    Args:
        capacity: rows kept.
    """

    def __init__(self, capacity: int) -> None:
        super().__init__(capacity, {"time": ((), float), "kind": ((), np.int8), "sample": ((6,), float),
                                    "used": ((), bool)})

    def add(self, t: float, kind: str, sample: np.ndarray, used: bool) -> None:
        """Record one sample that arrived at ``t`` [s]; ``kind`` one of :data:`INPUT_KINDS`."""
        r = self._row()
        self._cols["time"][r] = t
        self._cols["kind"][r] = INPUT_KINDS.index(kind)
        self._cols["sample"][r] = sample
        self._cols["used"][r] = used

    def table(self, since: float | None = None) -> InputTable:
        """The kept rows (copies), or those that arrived at ``since`` [s] or later."""
        return InputTable(**self._columns(since))


class StepLog(_Ring):
    """One row per control step the session ran (module doc).

    Args:
        capacity: rows kept.
    """

    def __init__(self, capacity: int) -> None:
        super().__init__(capacity, {"time": ((), float), "lag": ((), float), "rate": ((6,), float),
                                    "scale": ((), float), "mrf": ((3,), float)})

    def add(self, t: float, lag: float, rate: np.ndarray, scale: float, mrf: np.ndarray) -> None:
        """Record the step at scheduled time ``t`` [s]."""
        r = self._row()
        self._cols["time"][r] = t
        self._cols["lag"][r] = lag
        self._cols["rate"][r] = rate
        self._cols["scale"][r] = scale
        self._cols["mrf"][r] = mrf

    def table(self, since: float | None = None) -> StepTable:
        """The kept rows (copies), or the steps at ``since`` [s] or later."""
        return StepTable(**self._columns(since))


def live_time(times: np.ndarray, samples: np.ndarray, timeout: float, t_end: float = np.inf,
              deadband: float = 0.0) -> float:
    """Seconds during which the newest of a stick's samples was deflected and fresh [s].

    Each sample ``i`` (arrival ``times[i]``, deflection ``samples[i]``) stands until the next
    one arrives, but at most ``timeout`` (the source's watchdog), and not beyond ``t_end``;
    the union of those stretches of the samples deflected beyond ``deadband`` on some axis
    is the live time.
    """
    t = np.asarray(times, dtype=float)
    if t.size == 0:
        return 0.0
    nxt = np.append(t[1:], np.inf)
    stop = np.minimum(np.minimum(nxt, t + timeout), t_end)
    nonzero = np.any(np.abs(np.asarray(samples)) > deadband, axis=1)
    return float(np.sum(np.clip(stop - t, 0.0, None)[nonzero]))


__all__ = ["INPUT_KINDS", "InputLog", "InputTable", "StepLog", "StepTable", "live_time"]
