"""What both safety supervisors share: their rate filters, built once, and the latch commands.

:class:`~qprate.safety.supervisor.SafeController` (one arm) and
:class:`~qprate.safety.cell_supervisor.SafeCellController` (a cell) put the same filters between
the phases of the controller they wrap (``docs/architecture.md``, "Safety"); this base builds
them from the validated settings and offers the commands that act on them alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from ..sources.base import Clock
from .filters import FiniteGuard, ZeroCommandHold
from .singularity import SingularityMonitor
from .singularity_filter import SingularityFilter
from .speed import SpeedCap
from .speed_filter import SpeedCapFilter
from .watchdog import HaltLatch, ResumeRamp, Watchdog


class SafetyLayer:
    """The rate filters of a supervisor, in the order they act, and the latch commands."""

    def _build_filters(self, monitor: SingularityMonitor | None, cap: SpeedCap | None, timeout: float | None,
                       resume: float, clock: Clock, dt: float, zero_command_holds: bool,
                       extra: Sequence[Any]) -> None:
        """Keep the validated settings and build the filters (settings checked by the caller)."""
        self.singularity = monitor
        self.speed_cap = cap
        self.heartbeat_timeout = timeout
        self.resume_time = resume
        self.clock = clock
        self.zero_command_holds = bool(zero_command_holds)
        self.watchdog = Watchdog(timeout, clock)
        self.latch = HaltLatch()
        self.ramp = ResumeRamp(resume, dt)
        self.guard = FiniteGuard()
        self.zero_hold = ZeroCommandHold(self.zero_command_holds)
        self.singularity_filter = None if monitor is None else SingularityFilter(monitor)
        self.speed_filter = None if cap is None else SpeedCapFilter(cap)
        self.filters = extra
        self._t_last = -math.inf

    def heartbeat(self, t: float | None = None) -> None:
        """Operator heartbeat at ``t`` [s] on the monotonic clock (default ``clock()``)."""
        self.watchdog.heartbeat(t)

    def reset_halt(self) -> None:
        """Release the halt latch; motion resumes through the resume ramp."""
        self.latch.release()
        self.ramp.restart()

    @property
    def halted(self) -> bool:
        """Whether the halt latch is set."""
        return self.latch.halted
