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

from .._checks import positive_scalar
from ..sources.base import Clock
from .checks import safety_settings
from .filters import FiniteGuard, ZeroCommandHold, check_filters
from .singularity import SingularityMonitor
from .singularity_filter import SingularityFilter
from .speed import SpeedCap
from .speed_filter import SpeedCapFilter
from .watchdog import HaltLatch, ResumeRamp, Watchdog


class SafetyLayer:
    """The rate filters of a supervisor, in the order they act, and the latch commands."""

    def _configure(self, controller: Any, arms: Sequence[Any], singularity: Any, speed_cap: Any,
                   heartbeat_timeout: float | None, resume_time: float, zero_command_holds: bool, clock: Clock,
                   filters: Sequence[Any]) -> None:
        """Validate the settings shared by both supervisors (before any state is set), then build the filters.

        Raises:
            InvalidParameterError / FrameError: a malformed setting, or a speed-cap point an arm lacks.
        """
        monitor, cap, timeout, resume = safety_settings(singularity, speed_cap, heartbeat_timeout, resume_time, clock)
        extra = check_filters(filters)
        dt = positive_scalar(controller.dt, "controller.dt")
        if cap is not None:
            for arm in arms:
                cap.points_for(arm)  # an unknown explicit frame fails here, not mid-run
        self.controller = controller
        self.dt = dt
        self._build_filters(monitor, cap, timeout, resume, clock, dt, zero_command_holds, extra)

    def _build_filters(self, monitor: SingularityMonitor | None, cap: SpeedCap | None, timeout: float | None,
                       resume: float, clock: Clock, dt: float, zero_command_holds: bool,
                       extra: Sequence[Any]) -> None:
        """Keep the validated settings and build the filters."""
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
