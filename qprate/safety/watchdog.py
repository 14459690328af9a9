"""Stops and resumes: the operator heartbeat watchdog, the halt latch and the resume ramp.

All three are rate filters (:mod:`qprate.safety.filters`, ``docs/architecture.md``):

* :class:`Watchdog`: when the newest :meth:`Watchdog.heartbeat` is older than the timeout at
  the step's time ``t`` on the monotonic clock [s], the step is a stop: its command is the
  zero twist and its rates the point of the box nearest zero (exactly zero inside the
  limits). A stop is therefore in effect from the first step whose time exceeds the last
  heartbeat by more than the timeout, i.e. within ``timeout`` plus one control cycle.
* :class:`HaltLatch`: once set, every step holds the commanded angles at zero rate until it
  is released; the first held step sets the commanded angles to the measured ones (clipped
  into the position limits) through the controller's public ``reset``.
* :class:`ResumeRamp`: after a stop, a released halt or a resumed command, the commanded
  twist is multiplied by a factor that rises linearly from 0 to 1 over ``resume_time`` [s].

The supervisors (:class:`~qprate.safety.SafeController`, :class:`~qprate.safety.SafeCellController`)
own one of each and decide per step which acts.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from .._checks import positive_scalar
from ..sources.base import Clock, check_time
from .filters import arms_of, hold_rates, plans_of


def clip_configuration(arm: Any, q: np.ndarray) -> np.ndarray:
    """``q`` (``(nq,)``) with its joint coordinates clipped into the arm's position limits [rad or m]."""
    nq = getattr(arm, "nq", arm.nv)
    if nq == arm.nv:
        return np.clip(q, arm.q_min, arm.q_max)
    return arm.configuration(np.clip(arm.joint_coordinates(q), arm.q_min, arm.q_max))


class Watchdog:
    """Operator heartbeat watchdog (module doc).

    Args:
        timeout: heartbeat age limit [s], > 0, or None for no heartbeat (never stops).
        clock: monotonic clock [s] used when a time is omitted.

    Attributes:
        stopped: whether the last :meth:`check` found the heartbeat stale.
    """

    def __init__(self, timeout: float | None = None, clock: Clock = time.monotonic) -> None:
        self.timeout = None if timeout is None else positive_scalar(timeout, "heartbeat_timeout")
        self.clock = clock
        self.last_heartbeat = -math.inf
        self.stopped = False

    def heartbeat(self, t: float | None = None) -> None:
        """Operator heartbeat at time ``t`` on the monotonic clock [s] (default ``clock()``).

        Raises:
            InvalidParameterError / NonFiniteInputError: ``t`` not a finite time (nothing changed).
        """
        t = check_time(self.clock() if t is None else t)
        self.last_heartbeat = max(self.last_heartbeat, t)

    def stale(self, t: float) -> bool:
        """Whether the heartbeat is older than the timeout at ``t`` [s] (False without a timeout)."""
        return self.timeout is not None and t - self.last_heartbeat > self.timeout

    def check(self, t: float) -> bool:
        """Decide the step at ``t`` [s]: sets and returns :attr:`stopped`."""
        self.stopped = self.stale(t)
        return self.stopped

    def filter_twist(self, controller: Any, xdot_mrf: np.ndarray, coords: str) -> np.ndarray:
        """The zero twist while stopped, else the command unchanged."""
        return np.zeros_like(np.asarray(xdot_mrf, dtype=float)) if self.stopped else xdot_mrf

    def filter_rates(self, controller: Any, plan: Any) -> None:
        """While stopped, every arm's rates are the point of its box nearest zero."""
        if self.stopped:
            for p in plans_of(plan):
                hold_rates(p)


class HaltLatch:
    """The halt latch (module doc): set by :meth:`halt`, released by :meth:`release`.

    Attributes:
        halted: whether the latch is set.
        hold_set: whether the commanded angles have been set to the held ones since the halt.
    """

    def __init__(self) -> None:
        self.halted = False
        self.hold_set = False

    def halt(self) -> None:
        """Set the latch; the next :meth:`hold` sets the held angles."""
        self.halted, self.hold_set = True, False

    def release(self) -> None:
        """Release the latch."""
        self.halted, self.hold_set = False, False

    def hold(self, controller: Any, q: np.ndarray | Sequence[np.ndarray]) -> None:
        """Restart ``controller`` at rest from ``q`` clipped into the limits (its public ``reset``).

        Args:
            controller: a one-arm controller or a cell controller.
            q: one ``(nq,)`` configuration (one arm) or one per arm (a cell) [rad].
        """
        arms, _joint = arms_of(controller)
        if getattr(controller, "cell", None) is None:
            controller.reset(clip_configuration(arms[0], np.asarray(q, dtype=float)))
        else:
            controller.reset([clip_configuration(a, np.asarray(qi, dtype=float))
                              for a, qi in zip(arms, q, strict=True)])
        self.hold_set = True

    def filter_twist(self, controller: Any, xdot_mrf: np.ndarray, coords: str) -> np.ndarray:
        """The zero twist while halted, else the command unchanged."""
        return np.zeros_like(np.asarray(xdot_mrf, dtype=float)) if self.halted else xdot_mrf

    def filter_rates(self, controller: Any, plan: Any) -> None:
        """While halted, every arm's rates are the point of its box nearest zero."""
        if self.halted:
            for p in plans_of(plan):
                hold_rates(p)


class ResumeRamp:
    """The resume ramp (module doc).

    Args:
        resume_time: duration of the ramp [s], >= 0 (0: resume at once).
        dt: control period [s], > 0: the factor rises by ``dt / resume_time`` per step.

    Attributes:
        factor: the factor of the current step, in [0, 1].
    """

    def __init__(self, resume_time: float, dt: float) -> None:
        self.resume_time = positive_scalar(resume_time, "resume_time", allow_zero=True)
        self.dt = positive_scalar(dt, "dt")
        self.factor = 1.0

    def restart(self) -> None:
        """Start the ramp from 0 (at once to 1 when ``resume_time`` is 0)."""
        self.factor = 0.0 if self.resume_time > 0 else 1.0

    def finish(self) -> None:
        """End the ramp (factor 1)."""
        self.factor = 1.0

    def stop(self) -> None:
        """Factor 0 (a stopped step): the ramp rises from there when motion resumes."""
        self.factor = 0.0

    def advance(self) -> float:
        """Rise by one control period; returns the new factor."""
        if self.factor < 1.0:
            self.factor = min(1.0, self.factor + self.dt / self.resume_time) if self.resume_time > 0 else 1.0
        return self.factor

    def filter_twist(self, controller: Any, xdot_mrf: np.ndarray, coords: str) -> np.ndarray:
        """The command times :attr:`factor`."""
        return self.factor * np.asarray(xdot_mrf, dtype=float) if self.factor < 1.0 else xdot_mrf

    def filter_rates(self, controller: Any, plan: Any) -> None:
        """Nothing: the ramp acts on the command."""
