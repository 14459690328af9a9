"""The summing junction (docs/equations.md, "Summing junction"; paper section 2.6).

::

    Xdot_MRF = sum over enabled sources s of  k_R_(coords of s) * (K_s * u_s)

Every source contributes a twist of the MRF origin relative to the CRF, in the axes of
some frame of the arm; the junction rotates each into its common coordinates ``k``
(default ``"crf"``) with the arm's rotations and adds them. The twist is always that of
the MRF origin, so only the axes change (Eq. 1 semantics, no lever arm).

Per-source switches are set by name (:meth:`SummingJunction.enable`,
:meth:`~SummingJunction.disable`); per-axis selection is done with zeros in each source's
gains, so hybrid position/force control is zeros placed in ``K_P`` and ``K_F``, and the
paper's naturally-transitioning rate-to-force control is a joystick and a force source
both enabled on all axes.

Each :meth:`SummingJunction.step` returns a :class:`JunctionRecord` (each source's
contribution in the common coordinates, the sum, validity and statuses, as arrays), and a
:class:`JunctionLog` stores them in preallocated arrays for a runner.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..arm import Arm
from ..errors import InvalidParameterError, UnknownSourceError
from .base import (
    STATUS_NON_FINITE,
    Clock,
    CrfRateSource,
    RateSource,
    as_source,
    change_coords,
    check_coords,
    check_name,
    check_time,
    rotation_between,
)

#: Width of the status strings stored in a :class:`JunctionLog`.
STATUS_WIDTH = 16


@dataclass(frozen=True)
class JunctionRecord:
    """The junction's output for one step.

    Attributes:
        time: the step's time [s].
        coords: common axes of ``rates`` and ``total``.
        names: the sources' names, in summing order (``S`` of them).
        rates: (S, 6) each source's contribution in ``coords`` [m/s, rad/s] (zero rows for
            disabled or invalid sources).
        total: (6,) their sum, the commanded MRF twist in ``coords`` [m/s, rad/s].
        valid: (S,) whether each source contributed.
        enabled: (S,) each source's switch.
        status: each source's status string.
    """

    time: float
    coords: str
    names: tuple[str, ...]
    rates: np.ndarray
    total: np.ndarray
    valid: np.ndarray
    enabled: np.ndarray
    status: tuple[str, ...]

    def rate_of(self, name: str) -> np.ndarray:
        """(6,) contribution of source ``name`` in :attr:`coords`."""
        try:
            return self.rates[self.names.index(name)]
        except ValueError:
            raise UnknownSourceError(_unknown(name, self.names)) from None


class SummingJunction:
    """Adds the contributions of named input sources in one set of coordinates.

    Args:
        sources: the sources, in summing order (names must be distinct). A
            :class:`~qprate.sources.base.RateSource` is used as is; an object with ``name``
            and ``rate(arm)`` (CRF coordinates, e.g. a
            :class:`~qprate.sources.position.PositionSource`) is wrapped.
        coords: common coordinates of the sum, one of :data:`~qprate.sources.base.COORDS`.
        name: the junction's name when it is itself handed to a runner as one source.
        clock: clock used when :meth:`step` is called without a time [s].

    Raises:
        InvalidParameterError: duplicate names, an object that is no source, or a clock that
            is not callable.
        FrameError: unknown ``coords``.
    """

    def __init__(
        self,
        sources: Iterable[RateSource | CrfRateSource] = (),
        *,
        coords: str = "crf",
        name: str = "junction",
        clock: Clock = time.monotonic,
    ) -> None:
        self.coords = check_coords(coords)
        self.name = check_name(name, "junction name")
        if not callable(clock):
            raise InvalidParameterError(f"clock must be a callable returning the time [s] (e.g. time.monotonic); "
                                        f"got {type(clock).__name__}")
        self.clock = clock
        wrapped = [as_source(s) for s in sources]
        names = [s.name for s in wrapped]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InvalidParameterError(f"source names must be distinct; repeated: {dup}")
        self._sources: dict[str, RateSource] = {s.name: s for s in wrapped}
        self._resize()
        self.last: JunctionRecord | None = None

    def _resize(self) -> None:
        n = len(self._sources)
        self._rates = np.zeros((n, 6))
        self._valid = np.zeros(n, dtype=bool)
        self._enabled = np.zeros(n, dtype=bool)

    # ------------------------------------------------------------------ membership
    @property
    def names(self) -> tuple[str, ...]:
        """The sources' names, in summing order."""
        return tuple(self._sources)

    def __len__(self) -> int:
        return len(self._sources)

    def __iter__(self) -> Iterator[RateSource]:
        return iter(self._sources.values())

    def __contains__(self, name: object) -> bool:
        return name in self._sources

    def __getitem__(self, name: str) -> RateSource:
        return self.source(name)

    def source(self, name: str) -> RateSource:
        """The source called ``name``; raises :class:`UnknownSourceError` when there is none."""
        try:
            return self._sources[name]
        except (KeyError, TypeError):
            raise UnknownSourceError(_unknown(name, self.names)) from None

    def add(self, source: RateSource | CrfRateSource) -> RateSource:
        """Append a source (its name must be new); returns it (wrapped if needed)."""
        src = as_source(source)
        if src.name in self._sources:
            raise InvalidParameterError(f"a source named {src.name!r} is already in the junction")
        self._sources[src.name] = src
        self._resize()
        return src

    def remove(self, name: str) -> RateSource:
        """Remove and return the source called ``name``."""
        src = self.source(name)
        del self._sources[name]
        self._resize()
        return src

    # ------------------------------------------------------------------ switches
    def enable(self, name: str) -> None:
        """Switch source ``name`` on."""
        self.source(name).enable()

    def disable(self, name: str) -> None:
        """Switch source ``name`` off (it then contributes zero)."""
        self.source(name).disable()

    def set_enabled(self, name: str, on: bool) -> None:
        """Set the switch of source ``name``."""
        self.source(name).enabled = bool(on)

    def is_enabled(self, name: str) -> bool:
        """The switch of source ``name``."""
        return self.source(name).enabled

    def only(self, *names: str) -> None:
        """Enable exactly the named sources and disable every other (names checked first)."""
        for n in names:
            self.source(n)
        for n, s in self._sources.items():
            s.enabled = n in names

    # ------------------------------------------------------------------ evaluation
    def step(self, arm: Arm, t: float | None = None) -> JunctionRecord:
        """Evaluate every source at the arm's last update and time ``t``; sum in :attr:`coords`.

        Args:
            arm: the arm after :meth:`~qprate.Arm.update` at the measured joints.
            t: the step's time on the sources' monotonic clock [s] (default: the
                junction's clock), handed to every source so all see the same time.

        Returns:
            The step's :class:`JunctionRecord` (also kept as :attr:`last`).
        """
        t = check_time(self.clock() if t is None else t)
        rates, valid, enabled = self._rates, self._valid, self._enabled
        status: list[str] = []
        actions: dict[str, np.ndarray] = {}
        for i, src in enumerate(self._sources.values()):
            out = src.contribution(arm, t)
            enabled[i] = src.enabled
            ok = out.valid
            if out.coords == self.coords or not ok:
                rates[i] = out.rate
            else:
                act = actions.get(out.coords)
                if act is None:
                    rot = pin.SE3(rotation_between(arm, out.coords, self.coords), np.zeros(3))
                    act = actions[out.coords] = rot.toActionMatrix()
                rates[i] = act @ out.rate
            if ok and not np.all(np.isfinite(rates[i])):
                ok, out_status = False, STATUS_NON_FINITE
            else:
                out_status = out.status
            if not ok:
                rates[i] = 0.0
            valid[i] = ok
            status.append(out_status)
        total = rates.sum(axis=0)
        rec = JunctionRecord(t, self.coords, self.names, _frozen(rates), _frozen(total),
                             _frozen(valid), _frozen(enabled), tuple(status))
        self.last = rec
        return rec

    def rate(self, arm: Arm) -> np.ndarray:
        """(6,) sum in CRF coordinates at the clock's time (lets a runner use the junction as one source)."""
        rec = self.step(arm)
        return change_coords(arm, rec.total, rec.coords, "crf")

    def log(self, steps: int) -> JunctionLog:
        """A :class:`JunctionLog` for ``steps`` records of this junction's sources."""
        return JunctionLog(self.names, steps, self.coords)

    def __repr__(self) -> str:
        on = [n for n, s in self._sources.items() if s.enabled]
        return f"SummingJunction(coords={self.coords!r}, sources={list(self.names)}, enabled={on})"


class JunctionLog:
    """Preallocated per-step arrays of a junction's records, for a runner to store.

    Attributes (``N`` rows, ``S`` sources; rows past :attr:`count` are zero):
        time: (N,) [s].
        rates: (N, S, 6) contributions in :attr:`coords` [m/s, rad/s].
        total: (N, 6) sums [m/s, rad/s].
        valid: (N, S) bool.
        enabled: (N, S) bool.
        status: (N, S) status strings.

    Args:
        names: the sources' names, in the junction's order.
        steps: number of rows to allocate (> 0).
        coords: common coordinates of the records.
    """

    def __init__(self, names: Iterable[str], steps: int, coords: str = "crf") -> None:
        self.names = tuple(names)
        if not isinstance(steps, (int, np.integer)) or steps <= 0:
            raise InvalidParameterError(f"steps must be a positive integer; got {steps!r}")
        self.coords = check_coords(coords)
        s = len(self.names)
        self.time = np.zeros(steps)
        self.rates = np.zeros((steps, s, 6))
        self.total = np.zeros((steps, 6))
        self.valid = np.zeros((steps, s), dtype=bool)
        self.enabled = np.zeros((steps, s), dtype=bool)
        self.status = np.full((steps, s), "", dtype=f"<U{STATUS_WIDTH}")
        self.count = 0

    def append(self, rec: JunctionRecord) -> None:
        """Store ``rec`` in the next row.

        Raises:
            InvalidParameterError: the log is full, or ``rec`` is of other sources or coords.
        """
        k = self.count
        if k >= self.time.shape[0]:
            raise InvalidParameterError(f"junction log is full ({k} rows allocated)")
        if rec.names != self.names or rec.coords != self.coords:
            raise InvalidParameterError(
                f"record of sources {rec.names} in {rec.coords!r} does not fit a log of {self.names} in {self.coords!r}"
            )
        self.time[k] = rec.time
        self.rates[k] = rec.rates
        self.total[k] = rec.total
        self.valid[k] = rec.valid
        self.enabled[k] = rec.enabled
        self.status[k] = rec.status
        self.count = k + 1

    def arrays(self) -> dict[str, np.ndarray]:
        """The filled rows, as views keyed ``time``, ``rates``, ``total``, ``valid``, ``enabled``, ``status``."""
        n = self.count
        return {"time": self.time[:n], "rates": self.rates[:n], "total": self.total[:n],
                "valid": self.valid[:n], "enabled": self.enabled[:n], "status": self.status[:n]}

    def source(self, name: str) -> np.ndarray:
        """(count, 6) view of the contributions of source ``name``."""
        try:
            i = self.names.index(name)
        except ValueError:
            raise UnknownSourceError(_unknown(name, self.names)) from None
        return self.rates[: self.count, i]


def _frozen(arr: np.ndarray) -> np.ndarray:
    out = arr.copy()
    out.flags.writeable = False
    return out


def _unknown(name: object, names: tuple[str, ...]) -> str:
    return f"no source named {name!r} in the junction; sources: {', '.join(names) or '(none)'}"
