"""Point 9: the soak (10^6 steps of random teleoperation) and the resident-set measurements.

:class:`SoakRig` is one step of the soak (shared with ``studies/robust/rss_probe.py``);
:func:`soak` runs it and reports progress; :class:`StepTimes` records step times without
allocating per step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from qprate import RateController, load_arm
from qprate.resolvers import QPResolver
from qprate.safety import SafeController, SafetyState
from qprate.sources import ForceSource, JoystickSource, SummingJunction, VisionSource

from .common import DT, LIMIT_TOL, Q0, _Clock


@dataclass
class SoakProgress:
    """One progress line of :func:`soak`.

    Attributes:
        steps: steps done.
        seconds: wall time so far [s].
        rss_mb: resident set size [MB] (NaN where unavailable).
        traced_mb: current tracemalloc size [MB] (NaN when not tracing).
        p99_ms: 99th percentile of the step time over the last interval [ms].
        max_ms: slowest step of the last interval [ms].
        violations: limit or rate violations so far.
        errors: unhandled exceptions so far (the run stops at the first).
        switches: source switch events so far.
        p99_all_ms: 99th percentile of the step time over the whole run so far [ms].
        halts: halts commanded so far.
        watchdog_stops: steps stopped by the heartbeat watchdog so far.
        anon_mb: anonymous part of the resident set (the heap) [MB] (:func:`rss_parts_mb`).
        file_mb: file-backed part of the resident set (mapped code and data) [MB].
    """

    steps: int
    seconds: float
    rss_mb: float
    traced_mb: float
    p99_ms: float
    max_ms: float
    violations: int
    errors: int
    switches: int
    p99_all_ms: float = float("nan")
    halts: int = 0
    watchdog_stops: int = 0
    anon_mb: float = float("nan")
    file_mb: float = float("nan")


def rss_mb() -> float:
    """Resident set size of this process [MB] (Linux ``/proc``; NaN elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        import os

        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return float("nan")


def rss_parts_mb() -> tuple[float, float]:
    """``(anonymous, file-backed)`` parts of the resident set [MB] (``RssAnon``, ``RssFile`` of ``/proc/self/status``).

    The heap (Python objects, numpy buffers, the extensions' allocations) is anonymous memory;
    file-backed pages are the mapped code and data of Python and the shared libraries, which
    grow as new code paths are first run and which the kernel may reclaim and fault in again.
    A leak shows in the anonymous part. NaN where unavailable.
    """
    anon = file = float("nan")
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("RssAnon:"):
                    anon = int(line.split()[1]) / 1024.0
                elif line.startswith("RssFile:"):
                    file = int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return anon, file


class SoakRig:
    """The soak's controller, sources and random operator, one step at a time (shared with the RSS probe).

    A kinematic Panda (or PUMA) under a :class:`SafeController` (heartbeat timeout 0.1 s, default
    singularity filter and speed cap) fed by a junction of a joystick (with dropouts, so its
    watchdog fires), a force source (random wrenches, 1 % NaN) and a vision source (poses
    delivered directly, with losses), switched on and off at random; the operator heartbeat
    stops now and then and halts are commanded and released. The measured angles are the
    commanded ones plus encoder noise.

    Args:
        seed: random seed.
        model: ``"panda"`` or ``"puma560"``.
        resolver: the arm's resolver (default a :class:`QPResolver`).
    """

    def __init__(self, seed: int = 0, model: str = "panda", resolver: Any = None) -> None:
        import pinocchio as pin

        self._pin = pin
        self.rng = np.random.default_rng(seed)
        self.clock = _Clock()
        clock = self.clock
        self.arm = arm = load_arm(model)
        arm.set_mrf("tool_tip")
        self.ctrl = RateController(arm, QPResolver() if resolver is None else resolver, DT, Q0[model])
        self.safe = SafeController(self.ctrl, clock=clock, heartbeat_timeout=0.1)
        self.stick = JoystickSource(np.array([0.2, 0.2, 0.2, 0.8, 0.8, 0.8]), coords="world", timeout=0.05,
                                    max_rate_change=5.0, clock=clock)
        self.force = ForceSource(np.array([0.002, 0.002, 0.002, 0.02, 0.02, 0.02]), sensor="ft_sensor",
                                 clock=clock)
        self.vision = VisionSource(0.5, lens="ft_sensor", clock=clock)
        self.vision.set_reference_pose(pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.3])))
        self.junction = SummingJunction([self.stick, self.force, self.vision], coords="world", clock=clock)
        self.names = self.junction.names
        self.switches = self.halts = self.stops = 0
        self._stick_hold = np.zeros(6)
        self._beat = True
        self.q_meas = np.empty(arm.nv)

    def inputs(self) -> float:
        """Advance the clock one period and deliver one step's random operator and sensor inputs; the time [s]."""
        rng, pin = self.rng, self._pin
        self.clock.t += DT
        t = self.clock.t
        if rng.random() < 2e-3:
            name = self.names[int(rng.integers(len(self.names)))]
            self.junction.set_enabled(name, not self.junction.is_enabled(name))
            self.switches += 1
        if rng.random() < 0.02:
            self._stick_hold = rng.uniform(-1, 1, 6) * (rng.random() < 0.8)
        if rng.random() < 0.98:  # 2 % of samples lost: the watchdog fires on runs of losses
            self.stick.push(self._stick_hold, t)
        w = rng.normal(0.0, 2.0, 6)
        if rng.random() < 0.01:
            w[int(rng.integers(6))] = np.nan
        self.force.set_wrench(w, t)
        if rng.random() < 0.05:
            pose = pin.SE3(pin.exp3(rng.normal(0, 0.05, 3)), np.array([0.0, 0.0, 0.3]) + rng.normal(0, 0.02, 3))
            self.vision.set_pose(None if rng.random() < 0.2 else pose, t)
        if rng.random() < (2e-4 if self._beat else 4e-3):  # heartbeat lost about every 10 s, for about 0.5 s
            self._beat = not self._beat
        if self._beat:
            self.safe.heartbeat(t)
        if rng.random() < 5e-5:
            self.safe.halt()
            self.halts += 1
        elif self.safe.halted and rng.random() < 0.01:
            self.safe.reset_halt()
        np.add(self.ctrl.q_cmd, rng.normal(0.0, 1e-5, self.arm.nv), out=self.q_meas)
        return t

    def control(self, t: float) -> Any:
        """One control step at time ``t`` [s] (kinematics, junction, supervised step); the :class:`SafeStep`."""
        self.arm.update(self.q_meas)
        rec = self.junction.step(self.arm, t)
        res = self.safe.step(rec.total, rec.coords, self.q_meas, t)  # type: ignore[arg-type]
        self.stops += res.state is SafetyState.WATCHDOG_STOP
        return res

    def violated(self, res: Any) -> bool:
        """Whether a step's output broke a position limit or a velocity bound, or is non-finite."""
        arm = self.arm
        return bool(np.max(arm.limit_violation(res.q_cmd)) > LIMIT_TOL
                    or np.any(np.abs(res.qdot) > arm.v_max + LIMIT_TOL) or not np.all(np.isfinite(res.qdot)))


class StepTimes:
    """Step times in one preallocated, prefaulted buffer, with percentiles computed without temporaries.

    ``np.zeros`` of a large array maps zero pages lazily, so writing it step by step grows the
    resident set by 4 bytes per step; and ``np.percentile`` of a growing slice allocates a
    copy of it each time, which glibc serves from the heap once its dynamic mmap threshold
    has risen. Both show as RSS growth of the measuring loop itself. Here both buffers are
    touched at construction and percentiles partition a preallocated scratch copy in place.

    Args:
        capacity: number of step times the buffer holds.
    """

    def __init__(self, capacity: int) -> None:
        self.values = np.full(max(int(capacity), 1), 0.0, dtype=np.float32)  # written now: resident from the start
        self._scratch = np.full(self.values.shape, 0.0, dtype=np.float32)
        self.count = 0

    def add(self, seconds: float) -> None:
        """Record one step time [s]."""
        self.values[self.count] = seconds
        self.count += 1

    def percentile(self, p: float, start: int = 0) -> float:
        """The ``p``-th percentile [s] of the times recorded from index ``start`` on (linear interpolation)."""
        k = self.count - start
        if k <= 0:
            return float("nan")
        s = self._scratch[:k]
        s[:] = self.values[start:self.count]
        pos = p / 100.0 * (k - 1)
        lo, hi = math.floor(pos), math.ceil(pos)
        s.partition([lo, hi] if hi != lo else lo)
        return float(s[lo]) + (pos - lo) * (float(s[hi]) - float(s[lo]))

    def max(self, start: int = 0) -> float:
        """The slowest step [s] recorded from index ``start`` on."""
        return float(self.values[start:self.count].max()) if self.count > start else float("nan")


def soak(steps: int, seed: int = 0, *, model: str = "panda", interval: int = 50_000, resolver: Any = None,
         max_seconds: float = math.inf, trace: bool = False) -> Iterator[SoakProgress]:
    """Random teleoperation for ``steps`` steps with every source switching on and off (:class:`SoakRig`).

    Yields a :class:`SoakProgress` every ``interval`` steps and at the end. Step times
    (kinematics, junction and the supervised step) go to a :class:`StepTimes`, so the
    measuring itself allocates nothing per step.

    Args:
        steps: number of control steps.
        seed: random seed.
        model: ``"panda"`` or ``"puma560"``.
        interval: steps between progress reports.
        resolver: the arm's resolver (default a :class:`QPResolver`).
        max_seconds: stop early after this much wall time [s].
        trace: also trace Python allocations with :mod:`tracemalloc` (slower).
    """
    import tracemalloc

    rig = SoakRig(seed, model, resolver)
    times = StepTimes(steps)
    violations = errors = 0
    if trace:
        tracemalloc.start()
    t_start = time.perf_counter()
    k = 0
    window_start = 0
    while k < steps:
        t = rig.inputs()
        t0 = time.perf_counter()
        try:
            res = rig.control(t)
        except Exception:  # the soak reports any unhandled exception and stops
            errors += 1
            import traceback

            traceback.print_exc()
            break
        times.add(time.perf_counter() - t0)
        violations += rig.violated(res)
        k += 1
        elapsed = time.perf_counter() - t_start
        if k % interval == 0 or k == steps or elapsed > max_seconds:
            yield SoakProgress(k, elapsed, rss_mb(), _traced(trace), times.percentile(99, window_start) * 1e3,
                               times.max(window_start) * 1e3, violations, errors, rig.switches,
                               times.percentile(99) * 1e3, rig.halts, rig.stops, *rss_parts_mb())
            window_start = k
            if elapsed > max_seconds:
                break
    if errors:
        elapsed = time.perf_counter() - t_start
        yield SoakProgress(k, elapsed, rss_mb(), _traced(trace), float("nan"),
                           float("nan"), violations, errors, rig.switches, float("nan"), rig.halts, rig.stops,
                           *rss_parts_mb())
    if trace:
        tracemalloc.stop()


def _traced(trace: bool) -> float:
    import tracemalloc

    return tracemalloc.get_traced_memory()[0] / 2**20 if trace else float("nan")
