"""The operator session: steps a rig in real time, takes the operator's input, publishes the state.

:class:`OperatorSession` owns one rig (:mod:`qprate.operator.rigs`), the control token
(:class:`~qprate.operator.handover.ControlArbiter`) and a history of the plotted quantities.
It has no browser in it: the page (:mod:`qprate.operator.page`) calls its methods, and tests
call them with a fake clock.

**Time.** Every control step runs at a *scheduled* time ``t_k = t_0 + k dt`` on the session's
monotonic clock [s] (``time.monotonic`` by default); :meth:`OperatorSession.advance` runs the
steps that are due at the clock's present time, and the real-time thread
(:meth:`~OperatorSession.start`) calls it until stopped. A thread that falls more than
``max_lag`` behind skips the missed steps (counted in :attr:`~OperatorSession.overruns`)
instead of catching up in a burst. Operator samples are stamped with the clock at arrival, so
the sources' watchdogs compare like with like: a stick whose samples stop contributes zero
from the first step more than ``timeout`` after its last sample (the watchdog of
:mod:`qprate.sources.joystick`).

**Operator input** (only from the station that holds control, ``docs/operator.md``): the
on-screen sticks (:meth:`~OperatorSession.set_deflection`) act only while the dead-man button
streams (:meth:`~OperatorSession.deadman`); the device relay
(:meth:`~OperatorSession.relay`) carries keys and gamepad; the gizmo
(:meth:`~OperatorSession.gizmo`) drives the pose-mode source. When the holder changes, or the
holder disconnects, the operator's sources are reset at once (zero, status ``"no_input"``).

**Settings**: gains, source switches, resolver mode, reset halt and restart are the holder's;
:meth:`~OperatorSession.halt` is open to every station (an emergency stop).

**Rigs.** The session drives any rig of :mod:`qprate.operator.rigs` (one arm,
:class:`~qprate.operator.rigs.ArmRig`) or :mod:`qprate.operator.cell_rig` (the dual-arm beam
cell, :class:`~qprate.operator.cell_rig.CellRig`) through the same methods.

**Records** (:mod:`qprate.operator.records`): every operator sample offered
(:attr:`~OperatorSession.inputs`) and every control step run (:attr:`~OperatorSession.records`),
kept across restarts, so that what the operator's input did can be checked afterwards.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from .._checks import positive_scalar
from ..errors import InvalidParameterError
from ..sources.base import Clock
from .controls import check_axis, check_deflection, check_pose, check_source, check_switch, parse_relay, pose_deflection
from .handover import ControlArbiter, HandOver
from .records import InputLog, InputTable, StepLog, StepTable
from .rigs import OPERATOR_SOURCES, ArmFrames, RigReport

#: Plotted series, in the order of :attr:`Snapshot.history` rows after the time row.
SERIES = ("position error [mm]", "orientation error [deg]", "force [N]", "sigma_min", "active bounds")


@dataclass(frozen=True)
class Snapshot:
    """What the page draws, taken under the session's lock (copies).

    Attributes:
        report: the rig's :class:`~qprate.operator.rigs.RigReport`.
        frames: per arm, its :class:`~qprate.operator.rigs.ArmFrames`.
        body_pos: ``(nbody, 3)`` MuJoCo body positions in World [m].
        body_quat: ``(nbody, 4)`` body orientations ``(w, x, y, z)``.
        holder: the station holding control, or None.
        pending: the station waiting for control, or None.
        history: ``(1 + len(SERIES), n)`` time [s] (relative to the newest sample) and the series.
        overruns: steps skipped because the real-time thread fell behind.
        steps: control steps run since the (re)start.
        deflection: ``(6,)`` the on-screen sticks [device units].
        version: counts restarts (the page re-reads the scene when it changes).
    """

    report: RigReport
    frames: list[ArmFrames]
    body_pos: np.ndarray
    body_quat: np.ndarray
    holder: int | None
    pending: int | None
    history: np.ndarray
    overruns: int
    steps: int
    deflection: np.ndarray
    version: int


class _History:
    """Ring buffer of the plotted series, one sample every ``every`` steps."""

    def __init__(self, length: int) -> None:
        self.data = np.full((1 + len(SERIES), length), np.nan)
        self.count = 0

    def add(self, rep: RigReport) -> None:
        col = self.count % self.data.shape[1]
        ep, eo = rep.pose_error
        self.data[:, col] = (rep.time, ep * 1e3, np.degrees(eo), rep.force, rep.sigma_min, rep.active_bounds)
        self.count += 1

    def ordered(self) -> np.ndarray:
        n = min(self.count, self.data.shape[1])
        start = self.count - n
        idx = (np.arange(start, start + n)) % self.data.shape[1]
        out = self.data[:, idx].copy()
        if n:
            out[0] -= out[0, -1]
        return out


class OperatorSession:
    """The operator station's simulation core (module doc).

    Args:
        factory: builds the rig (called again by :meth:`restart`).
        clock: monotonic clock [s].
        history: seconds of plotted history kept [s], > 0.
        sample_period: period of the plotted samples [s], > 0.
        max_lag: largest backlog the real-time loop catches up [s], > 0.
        record: seconds of operator samples and control steps kept in :attr:`inputs` and
            :attr:`records` [s], > 0.

    Raises:
        InvalidParameterError: a non-callable factory or clock, or a bad period.
    """

    def __init__(self, factory: Callable[[], Any], *, clock: Clock = time.monotonic, history: float = 10.0,
                 sample_period: float = 0.02, max_lag: float = 0.1, record: float = 60.0) -> None:
        if not callable(factory) or not callable(clock):
            raise InvalidParameterError("factory and clock must be callables")
        self._factory = factory
        self.clock = clock
        self.max_lag = positive_scalar(max_lag, "max_lag")
        self._history_len = max(2, round(positive_scalar(history, "history") / positive_scalar(
            sample_period, "sample_period")))
        self._sample_period = sample_period
        self.arbiter = ControlArbiter()
        self.lock = threading.RLock()
        self.version = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.rig = factory()
        record = positive_scalar(record, "record")
        #: Every operator sample offered to the session (:class:`~qprate.operator.records.InputLog`).
        self.inputs = InputLog(round(record * 50.0))
        #: Every control step run (:class:`~qprate.operator.records.StepLog`).
        self.records = StepLog(round(record / self.rig.dt))
        self._reset_state()

    def _reset_state(self) -> None:
        self.deflection = np.zeros(6)
        self.overruns = 0
        self.steps = 0
        self._t_next: float | None = None
        self._seq: dict[int, int] = {}
        self._relay_active = False
        self._moving = False
        self._last_sample: float | None = None
        #: ``(t_stop, t_sample)``: the step time of the last operator stop and of the stick's last sample [s].
        self.last_stop: tuple[float, float] | None = None
        self._gizmo_anchor: pin.SE3 | None = None
        self._gizmo_pose: pin.SE3 | None = None
        self._every = max(1, round(self._sample_period / self.rig.dt))
        self._history = _History(self._history_len)

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return float(self.rig.dt)

    # ------------------------------------------------------------------ stepping
    def step(self, t: float | None = None) -> None:
        """One control period at time ``t`` (default: the clock's time) [s]."""
        with self.lock:
            self._step(self.clock() if t is None else float(t))

    def _step(self, t: float) -> None:
        rig = self.rig
        rig.step(t)
        self.steps += 1
        js = rig.joystick
        if js.sample_time is not None:
            self._last_sample = js.sample_time
        rate = rig.operator_rate
        self.records.add(t, self.clock() - t, rate, rig.safety_scale, rig.mrf_position())
        moving = bool(np.any(rate))
        if self._moving and not moving and self._last_sample is not None:
            self.last_stop = (t, self._last_sample)
        self._moving = moving
        if self.steps % self._every == 0:
            self._history.add(self.rig.report())

    def advance(self, max_steps: int = 100) -> int:
        """Run the steps due at the clock's present time (at most ``max_steps``); returns how many ran."""
        now = self.clock()
        n = 0
        with self.lock:
            if self._t_next is None:
                self._t_next = now
            while self._t_next <= now and n < max_steps:
                self._step(self._t_next)
                self._t_next += self.rig.dt
                n += 1
            if now - self._t_next > self.max_lag:
                skipped = int((now - self._t_next) / self.rig.dt)
                self.overruns += skipped
                self._t_next += skipped * self.rig.dt
        return n

    def start(self) -> None:
        """Step in real time on a daemon thread until :meth:`stop` (no-op when running)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="qprate-operator-session", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.advance()
            t_next = self._t_next
            wait = 0.0 if t_next is None else t_next - self.clock()
            self._stop.wait(min(max(wait, 0.0), 0.01))

    def stop(self) -> None:
        """Stop the real-time thread and wait for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def close(self) -> None:
        """Stop the real-time thread and release the rig (its threads and renderers); the session is done."""
        self.stop()
        with self.lock:
            self.rig.close()

    # ------------------------------------------------------------------ hand-over
    def _handover(self, change: HandOver | None) -> HandOver | None:
        if change is not None and change.previous != change.holder:
            self.stop_operator()
        return change

    def connect(self, station: int) -> None:
        """Register a browser (it watches until it is given control)."""
        with self.lock:
            self.arbiter.connect(station)

    def disconnect(self, station: int) -> None:
        """Forget a browser; a holder's operator input stops at once."""
        with self.lock:
            self._handover(self.arbiter.disconnect(station))
            self._seq.pop(station, None)

    def request_control(self, station: int) -> HandOver | None:
        """Ask for control (granted at once when free; see :class:`~qprate.operator.handover.ControlArbiter`)."""
        with self.lock:
            return self._handover(self.arbiter.request(station))

    def grant(self, station: int) -> HandOver:
        """The holder ``station`` hands control to the waiting station."""
        with self.lock:
            change = self.arbiter.grant(station)
            self._handover(change)
            return change

    def deny(self, station: int) -> int:
        """The holder ``station`` refuses the waiting request; returns the refused station."""
        with self.lock:
            return self.arbiter.deny(station)

    def release(self, station: int) -> HandOver:
        """The holder ``station`` gives control up (to a waiting station, if any)."""
        with self.lock:
            change = self.arbiter.release(station)
            self._handover(change)
            return change

    # ------------------------------------------------------------------ operator input
    def stop_operator(self) -> None:
        """Zero the operator's sources at once (status ``"no_input"`` until the next sample)."""
        with self.lock:
            self.rig.joystick.reset()
            self.rig.gizmo.reset()
            self._gizmo_anchor = None
            self._gizmo_pose = None

    def set_deflection(self, station: int, axis: Any, value: Any) -> np.ndarray:
        """Set one axis of the on-screen sticks [device units, in ``[-1, 1]``]; they act while the dead-man streams."""
        with self.lock:
            self.arbiter.require(station, "moving a stick")
            i = check_axis(axis)
            new = self.deflection.copy()
            new[i] = value
            self.deflection = check_deflection(new)
            return self.deflection.copy()

    def deadman(self, station: int) -> None:
        """One sample of the dead-man stream: the on-screen sticks go to the rate source, stamped now."""
        with self.lock:
            self.arbiter.require(station, "the dead-man button")
            now = self.clock()
            self.rig.joystick.push(self.deflection, now)
            self.inputs.add(now, "deadman", self.deflection, True)

    def push_rate(self, station: int, sample: Any) -> None:
        """A rate-mode stick sample ``(6,)`` in ``[-1, 1]`` from ``station``, stamped now."""
        with self.lock:
            self.arbiter.require(station, "a stick sample")
            u, now = check_deflection(sample), self.clock()
            self.rig.joystick.push(u, now)
            self.inputs.add(now, "stick", u, True)

    def relay(self, station: int, text: Any) -> bool:
        """One device-relay line (:func:`~qprate.operator.controls.parse_relay`); returns whether it was used.

        Keys or a gamepad push their deflection; a frame that carries neither after one that did
        pushes zero (the stick stops at once); a held pointer during a gizmo drag re-sends the
        gizmo's sample (its watchdog heartbeat). Frames older than the newest are dropped.
        """
        frame = parse_relay(text)
        with self.lock:
            self.arbiter.require(station, "device input")
            now = self.clock()
            if frame.seq <= self._seq.get(station, -1):
                self.inputs.add(now, "relay", frame.sample, False)
                return False
            self._seq[station] = frame.seq
            if frame.active:
                self.rig.joystick.push(frame.sample, now)
                self.inputs.add(now, "relay", frame.sample, True)
            elif self._relay_active:
                self.rig.joystick.push(np.zeros(6), now)
                self.inputs.add(now, "relay", np.zeros(6), True)
            self._relay_active = frame.active
            if frame.pointer and self._gizmo_pose is not None:
                self._gizmo_push(now)
            return True

    def gizmo(self, station: int, phase: str, position: Any, wxyz: Any) -> np.ndarray | None:
        """The gizmo's pose ``World_T_G`` during a drag (``phase`` ``"start"``, ``"update"`` or ``"end"``).

        The gizmo source is anchored first: at a drag's start (and after its watchdog zeroed it
        mid-drag) the session pushes a zero sample, and the source takes the MRF pose of the
        next step as its anchor ``A`` (its desired pose). From then on every pose is pushed as
        the move from ``A`` (:func:`~qprate.operator.controls.pose_deflection`), so the
        desired pose is the gizmo's pose itself. ``"end"`` stops the gizmo source.

        Returns:
            The pushed ``(6,)`` sample, or None at the end of a drag.
        """
        pose = check_pose(position, wxyz)
        if phase not in ("start", "update", "end"):
            raise InvalidParameterError(f"gizmo phase must be 'start', 'update' or 'end'; got {phase!r}")
        with self.lock:
            self.arbiter.require(station, "the gizmo")
            if phase == "end":
                self.rig.gizmo.reset()
                self._gizmo_anchor = self._gizmo_pose = None
                return None
            if phase == "start":
                self._gizmo_anchor = None
                self._gizmo_pose = None
            self._gizmo_pose = pose
            return self._gizmo_push(self.clock(), restart=phase == "start")

    def _gizmo_push(self, now: float, *, restart: bool = False) -> np.ndarray:
        """Push the gizmo's sample at ``now``: zero while (re-)anchoring, else the move from the anchor."""
        src = self.rig.gizmo
        if restart or (self._gizmo_anchor is not None and src.is_stale(now)):
            src.reset()
            self._gizmo_anchor = None
        if self._gizmo_anchor is None and src.desired_pose is not None and not src.is_stale(now):
            self._gizmo_anchor = self.rig.arm.world_T_crf * src.desired_pose
        sample = np.zeros(6)
        if self._gizmo_anchor is not None and self._gizmo_pose is not None:
            sample = pose_deflection(self._gizmo_anchor, self._gizmo_pose)
        src.push(sample, now)
        self.inputs.add(now, "gizmo", sample, True)
        return sample

    # ------------------------------------------------------------------ settings
    def set_gains(self, station: int, name: Any, gains: Any) -> np.ndarray:
        """Replace an operator source's gains (validated; :meth:`ArmRig.set_gains`)."""
        with self.lock:
            self.arbiter.require(station, "changing a gain")
            return self.rig.set_gains(check_source(name, OPERATOR_SOURCES), gains)

    def set_gain(self, station: int, name: Any, axis: Any, value: Any) -> np.ndarray:
        """Replace one axis of an operator source's gains."""
        with self.lock:
            self.arbiter.require(station, "changing a gain")
            src = check_source(name, OPERATOR_SOURCES)
            k = (self.rig.joystick if src == "joystick" else self.rig.gizmo).gains.copy()
            k[check_axis(axis)] = value
            return self.rig.set_gains(src, k)

    def set_enabled(self, station: int, name: Any, on: Any) -> None:
        """Switch a source of the junction on or off."""
        with self.lock:
            self.arbiter.require(station, "switching a source")
            self.rig.set_enabled(check_source(name, self.rig.switchable), check_switch(on, "source switch"))

    def set_mode(self, station: int, mode: Any) -> None:
        """Switch the resolver mode (``"qp"`` or ``"reference"``).

        A rig that cannot switch a running controller (the beam cell) starts its task again in the
        new mode; its plant is then new, and the page re-reads the scene (:attr:`version`).
        """
        with self.lock:
            self.arbiter.require(station, "changing the resolver mode")
            plant = self.rig.plant
            self.rig.set_mode(mode)
            if self.rig.plant is not plant:
                self.version += 1
                self._reset_state()

    def halt(self, station: int | None = None) -> None:
        """Set the halt latch (any station, or None for the server itself)."""
        with self.lock:
            self.rig.halt()
            self.stop_operator()

    def reset_halt(self, station: int) -> None:
        """Release the halt latch (the holder only)."""
        with self.lock:
            self.arbiter.require(station, "resetting the halt")
            self.rig.reset_halt()

    def restart(self, station: int) -> None:
        """Rebuild the task at its start (the holder only); the control token is kept."""
        with self.lock:
            self.arbiter.require(station, "restarting the task")
            rig = self._factory()
            self.rig.close()
            self.rig = rig
            self.version += 1
            self._reset_state()

    # ------------------------------------------------------------------ state
    def input_table(self, since: float | None = None) -> InputTable:
        """The operator samples kept (:class:`~qprate.operator.records.InputTable`, copies), or those from ``since``."""
        with self.lock:
            return self.inputs.table(since)

    def step_table(self, since: float | None = None) -> StepTable:
        """The control steps kept (:class:`~qprate.operator.records.StepTable`, copies), or those from ``since``."""
        with self.lock:
            return self.records.table(since)

    def snapshot(self) -> Snapshot:
        """The state for the page (module doc of :class:`Snapshot`)."""
        with self.lock:
            rig = self.rig
            data = rig.plant.data
            return Snapshot(rig.report(), rig.frames(), data.xpos.copy(), data.xquat.copy(), self.arbiter.holder,
                            self.arbiter.pending, self._history.ordered(), self.overruns, self.steps,
                            self.deflection.copy(), self.version)
