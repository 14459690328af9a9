"""Who holds control of the operator station: one browser drives, the others watch.

Every connected browser is a *station* (an integer id). At most one station holds control;
only its operator inputs and settings are accepted (:meth:`ControlArbiter.require`), every
other station watches. Control changes hands explicitly (``docs/operator.md``, "Hand-over"):

* a station asks with :meth:`ControlArbiter.request`: when nobody holds control it gets it at
  once, otherwise the request waits for the holder, who grants (:meth:`~ControlArbiter.grant`)
  or refuses it (:meth:`~ControlArbiter.deny`); one request waits at a time;
* the holder gives control up with :meth:`~ControlArbiter.release`: to the waiting station if
  there is one, else nobody holds it;
* a holder that disconnects loses control (:meth:`~ControlArbiter.disconnect`), and a waiting
  request of a disconnected station is dropped.

The arbiter holds no clock and no I/O: the page turns its answers into GUI changes and the
session stops the operator's input whenever the holder changes.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import InvalidParameterError


@dataclass(frozen=True)
class HandOver:
    """A change of the holder: ``previous`` (or None) gave control to ``holder`` (or None)."""

    previous: int | None
    holder: int | None


class ControlArbiter:
    """The control token of the operator station (module doc).

    Attributes:
        holder: the station that holds control, or None.
        pending: the station whose request waits for the holder, or None.
    """

    def __init__(self) -> None:
        self.holder: int | None = None
        self.pending: int | None = None
        self._stations: set[int] = set()

    @property
    def stations(self) -> tuple[int, ...]:
        """The connected stations, in increasing id order."""
        return tuple(sorted(self._stations))

    def _known(self, station: int) -> int:
        if isinstance(station, bool) or not isinstance(station, int) or station not in self._stations:
            raise InvalidParameterError(f"station {station!r} is not connected; connected: {list(self.stations)}")
        return station

    def connect(self, station: int) -> None:
        """Register a new station (it watches until it is given control).

        Raises:
            InvalidParameterError: not an integer id, or one already connected.
        """
        if isinstance(station, bool) or not isinstance(station, int):
            raise InvalidParameterError(f"a station id must be an integer; got {station!r}")
        if station in self._stations:
            raise InvalidParameterError(f"station {station} is already connected")
        self._stations.add(station)

    def disconnect(self, station: int) -> HandOver | None:
        """Forget a station; a holder loses control (returned), a waiting request is dropped.

        Unknown stations are ignored (a disconnect may race a failed connect).
        """
        if station not in self._stations:
            return None
        self._stations.discard(station)
        if self.pending == station:
            self.pending = None
        if self.holder == station:
            self.holder = None
            return HandOver(station, None)
        return None

    def holds(self, station: int) -> bool:
        """Whether ``station`` holds control."""
        return self.holder is not None and self.holder == station

    def require(self, station: int, action: str) -> None:
        """Raise unless ``station`` holds control (checked before any operator input or setting is applied).

        Raises:
            InvalidParameterError: the station watches; the message names the action and how to get control.
        """
        if not self.holds(station):
            who = "nobody" if self.holder is None else f"station {self.holder}"
            raise InvalidParameterError(
                f"{action} refused: this station ({station}) does not hold control ({who} does); "
                "press 'Take control' and wait for the holder to grant it")

    def request(self, station: int) -> HandOver | None:
        """Ask for control: granted at once when free (returned), else waits for the holder.

        Raises:
            InvalidParameterError: an unknown station, one that already holds control, or another
                request already waiting (nothing changed).
        """
        self._known(station)
        if self.holds(station):
            raise InvalidParameterError(f"station {station} already holds control")
        if self.holder is None:
            self.holder, self.pending = station, None
            return HandOver(None, station)
        if self.pending is not None and self.pending != station:
            raise InvalidParameterError(
                f"station {self.pending} is already waiting for control; try again after the holder answers")
        self.pending = station
        return None

    def grant(self, holder: int) -> HandOver:
        """The holder hands control to the waiting station.

        Raises:
            InvalidParameterError: ``holder`` does not hold control, or no request waits.
        """
        self.require(holder, "granting control")
        if self.pending is None:
            raise InvalidParameterError("no station is waiting for control")
        new, self.pending = self.pending, None
        self.holder = new
        return HandOver(holder, new)

    def deny(self, holder: int) -> int:
        """The holder refuses the waiting request; returns the refused station.

        Raises:
            InvalidParameterError: ``holder`` does not hold control, or no request waits.
        """
        self.require(holder, "refusing a request")
        if self.pending is None:
            raise InvalidParameterError("no station is waiting for control")
        refused, self.pending = self.pending, None
        return refused

    def release(self, holder: int) -> HandOver:
        """The holder gives control up: to the waiting station if one waits, else to nobody.

        Raises:
            InvalidParameterError: ``holder`` does not hold control.
        """
        self.require(holder, "releasing control")
        self.holder, self.pending = self.pending, None
        return HandOver(holder, self.holder)
