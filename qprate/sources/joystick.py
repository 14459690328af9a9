"""Teleoperation joysticks (paper section 2.2): rate mode and pose mode, with a watchdog.

A joystick sample ``s`` (6,) is a stick deflection in device units (typically within
[-1, 1]) on the axes ``(x, y, z, rx, ry, rz)`` of the frame :attr:`JoystickSource.input_coords`
(any of the arm's coordinate frames). Each sample first passes a per-axis deadband ``d``
(>= 0): ``u_i = sign(s_i) max(|s_i| - d_i, 0)``, zero inside the band and continuous
outside it (the band is subtracted, so the command starts from zero at its edge).

* **Rate mode** (the paper's ``Xdot_HC = K_HC * u``): the contribution is the deadbanded
  deflection times the vector gain ``K_HC`` [m/s, rad/s per device unit], in
  ``input_coords``.
* **Pose mode**: the stick commands a desired pose ``CRF_T_DES``, turned into a rate like
  the position controller (:mod:`qprate.sources.position`): with the log-map error
  ``e = (p_DES - p_MRF, CRF_R_MRF log3(CRF_R_MRF^T CRF_R_DES))`` in CRF coordinates,
  the contribution is ``K_HC * e`` [1/s], in CRF coordinates. The deflection moves the
  desired pose either *incrementally* (``pose_scale`` [m/s, rad/s per unit]: the target
  moves at ``pose_scale * u`` along / about the axes of ``input_coords``) or *absolutely*
  (``pose_scale`` [m, rad per unit]: the target is an anchor pose offset by
  ``pose_scale * u``, with the offset axes frozen when the anchor is taken).

**Watchdog.** A sample older than ``timeout`` (default 0.1 s) on the monotonic clock makes
the source contribute zero (status ``"stale"``) from the first step whose time exceeds
the sample time by more than ``timeout``, i.e. within ``timeout`` plus one control cycle
of the last sample. It stays zero until a fresh sample arrives. Resuming (also after
being disabled) starts from zero: the slew limiter (``max_rate_change``, optional,
[m/s^2, rad/s^2]) restarts from a zero rate, and in pose mode the desired pose is
re-anchored at the current MRF pose, so the first pose error after resuming is zero.

Samples reach the source by :meth:`JoystickSource.push`, or from an input provider polled
every step (:class:`TraceInput`, :class:`~qprate.sources.devices.gamepad.Gamepad`,
:class:`~qprate.sources.devices.spacemouse.SpaceMouse`).
"""

from __future__ import annotations

import bisect
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Literal, Protocol, runtime_checkable

import numpy as np
import pinocchio as pin

from .._checks import as_vector, finite_values, nonnegative_vector, positive_scalar
from ..arm import Arm
from ..errors import InputShapeError, InvalidParameterError, NonFiniteInputError, TraceFormatError
from .base import (
    STATUS_DISABLED,
    STATUS_NO_INPUT,
    STATUS_NON_FINITE,
    STATUS_OK,
    STATUS_STALE,
    Clock,
    RateSource,
    check_coords,
    check_time,
    rotation_between,
)
from .position import PositionSource

try:  # the compiled per-step helpers (qprate/_native/motion.c); the NumPy code of the base class without them
    from .._native import _kernel as _K
except ImportError:  # pragma: no cover - only without a compiled build
    _K = None

JoystickMode = Literal["rate", "pose"]
PoseMode = Literal["incremental", "absolute"]
Interpolation = Literal["linear", "hold"]


@runtime_checkable
class InputProvider(Protocol):
    """Something a :class:`JoystickSource` polls for samples every step."""

    def poll(self, t: float) -> tuple[np.ndarray, float] | None:
        """The newest sample and its time stamp [s] at time ``t`` [s], or None if there is none."""
        ...


def apply_deadband(sample: np.ndarray, deadband: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Per-axis deadband: ``sign(s) * max(|s| - d, 0)``.

    Args:
        sample: (6,) deflection [device units].
        deadband: (6,) half-widths ``d >= 0`` [device units].
        out: optional (6,) output buffer.

    Returns:
        ``out`` (or a new array): zero inside the band, continuous outside it.
    """
    if out is None:
        out = np.empty_like(sample, dtype=float)
    np.abs(sample, out=out)
    out -= deadband
    np.maximum(out, 0.0, out=out)
    out *= np.sign(sample)
    return out


class TraceInput:
    """A scripted or recorded joystick trace: sample times and (6,) deflections.

    Between the first and last time the trace is live: :meth:`poll` returns the value at
    the query time (linear interpolation, or zero-order hold of the latest sample) stamped
    with that time. Before the first time it returns None (no input yet). After the last
    time it returns the last sample stamped with the last time, so a joystick's watchdog
    declares it stale ``timeout`` after the trace ends.

    Args:
        times: (n,) strictly increasing sample times [s], n >= 1.
        samples: (n, 6) deflections [device units], finite.
        interpolation: ``"linear"`` or ``"hold"``.

    Raises:
        TraceFormatError: wrong shapes, non-finite values, times not strictly increasing,
            unknown interpolation.
    """

    def __init__(self, times: np.ndarray, samples: np.ndarray, *, interpolation: Interpolation = "linear") -> None:
        try:
            tt = np.array(times, dtype=float)
            ss = np.array(samples, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TraceFormatError("trace times and samples must be numeric arrays") from exc
        if tt.ndim != 1 or tt.size < 1:
            raise TraceFormatError(f"trace times must have shape (n,), n >= 1; got shape {tt.shape}")
        if ss.shape != (tt.size, 6):
            raise TraceFormatError(f"trace samples must have shape ({tt.size}, 6); got shape {ss.shape}")
        if not (np.all(np.isfinite(tt)) and np.all(np.isfinite(ss))):
            raise TraceFormatError("trace times and samples must be finite (no NaN or inf)")
        if np.any(np.diff(tt) <= 0.0):
            raise TraceFormatError("trace times must be strictly increasing")
        if interpolation not in ("linear", "hold"):
            raise TraceFormatError(f"interpolation {interpolation!r} unknown; allowed: 'linear', 'hold'")
        tt.flags.writeable = False
        ss.flags.writeable = False
        self.times = tt
        self.samples = ss
        self._time_list = tt.tolist()  # the same times as Python floats, for bisect
        self.interpolation: Interpolation = interpolation
        self._buf = np.zeros(6)

    @property
    def start(self) -> float:
        """Time of the first sample [s]."""
        return float(self.times[0])

    @property
    def end(self) -> float:
        """Time of the last sample [s]."""
        return float(self.times[-1])

    def value(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        """(6,) deflection at ``t`` [s], clamped to the first / last sample outside the trace."""
        out = self._buf if out is None else out
        tt, ss = self.times, self.samples
        i = bisect.bisect_right(self._time_list, t) - 1  # np.searchsorted(tt, t, side="right") - 1
        if i < 0:
            out[:] = ss[0]
        elif i >= tt.size - 1 or self.interpolation == "hold":
            out[:] = ss[i]
        else:
            w = (t - tt[i]) / (tt[i + 1] - tt[i])
            np.multiply(ss[i], 1.0 - w, out=out)
            out += w * ss[i + 1]
        return out

    def values(self, ts: np.ndarray) -> np.ndarray:
        """(m, 6) deflections at the times ``ts`` (m,) [s] (vectorised :meth:`value`)."""
        ts = np.asarray(ts, dtype=float)
        if self.interpolation == "linear":
            return np.stack([np.interp(ts, self.times, self.samples[:, k]) for k in range(6)], axis=1)
        idx = np.clip(np.searchsorted(self.times, ts, side="right") - 1, 0, self.times.size - 1)
        return self.samples[idx].copy()

    def stamp(self, t: float) -> float | None:
        """The stamp :meth:`poll` gives its sample at ``t`` [s] (``t``, or the last time); None before the start."""
        times = self._time_list
        if t < times[0]:
            return None
        return float(t) if t <= times[-1] else times[-1]

    def poll(self, t: float) -> tuple[np.ndarray, float] | None:
        """The sample at ``t`` and its stamp (see the class doc), or None before the trace starts."""
        times = self._time_list
        if t < times[0]:
            return None
        if t <= times[-1]:
            return self.value(t), float(t)
        return self.samples[-1], float(self.times[-1])

    # ------------------------------------------------------------------ files
    @classmethod
    def load(cls, path: str | Path, *, interpolation: Interpolation = "linear") -> TraceInput:
        """Read a trace from ``.npz`` (arrays ``time`` (n,) and ``samples`` (n, 6)) or ``.csv``.

        A CSV file has 7 comma-separated columns ``time, x, y, z, rx, ry, rz`` [s, device
        units], one row per sample, with an optional header line.

        Raises:
            TraceFormatError: missing file, other extension, missing arrays, bad shapes.
        """
        p = Path(path)
        if not p.is_file():
            raise TraceFormatError(f"trace file {str(p)!r} does not exist")
        suffix = p.suffix.lower()
        if suffix == ".npz":
            try:
                with np.load(p) as data:
                    if "time" not in data or "samples" not in data:
                        raise TraceFormatError(
                            f"trace file {str(p)!r} must hold arrays 'time' and 'samples'; has {sorted(data.files)}"
                        )
                    return cls(data["time"], data["samples"], interpolation=interpolation)
            except (OSError, ValueError) as exc:
                if isinstance(exc, TraceFormatError):
                    raise
                raise TraceFormatError(f"trace file {str(p)!r} is not a readable .npz archive: {exc}") from exc
        if suffix == ".csv":
            try:
                lines = p.read_text().splitlines()
            except (OSError, UnicodeDecodeError) as exc:
                raise TraceFormatError(f"trace file {str(p)!r} could not be read: {exc}") from exc
            rows = [ln for ln in lines if ln.strip()]
            if rows and not _numeric_row(rows[0]):
                rows = rows[1:]
            try:
                table = np.array([[float(x) for x in r.split(",")] for r in rows], dtype=float)
            except ValueError as exc:
                raise TraceFormatError(f"trace file {str(p)!r} has a non-numeric row: {exc}") from exc
            if table.ndim != 2 or table.shape[1] != 7:
                raise TraceFormatError(
                    f"trace file {str(p)!r} must have 7 columns (time, x, y, z, rx, ry, rz); got shape {table.shape}"
                )
            return cls(table[:, 0], table[:, 1:], interpolation=interpolation)
        raise TraceFormatError(f"trace file {str(p)!r} has extension {suffix!r}; allowed: .npz, .csv")

    def save(self, path: str | Path) -> None:
        """Write the trace as ``.npz`` or ``.csv`` (chosen by the extension)."""
        p = Path(path)
        suffix = p.suffix.lower()
        if suffix == ".npz":
            np.savez(p, time=self.times, samples=self.samples)
        elif suffix == ".csv":
            table = np.column_stack([self.times, self.samples])
            np.savetxt(p, table, delimiter=",", header="time,x,y,z,rx,ry,rz", comments="", fmt="%.17g")
        else:
            raise TraceFormatError(f"trace file {str(p)!r} has extension {suffix!r}; allowed: .npz, .csv")


def _numeric_row(row: str) -> bool:
    try:
        [float(x) for x in row.split(",")]
    except ValueError:
        return False
    return True


class JoystickSource(RateSource):
    """A 6-dof joystick (or hand controller) as an input source.

    Args:
        gains: ``K_HC``, scalar or (6,) >= 0: [m/s, rad/s per device unit] in rate mode,
            [1/s] on the pose error in pose mode.
        name: the source's name.
        coords: ``input_coords``, the axes the stick's deflections are expressed in.
        mode: ``"rate"`` or ``"pose"``.
        pose_mode: ``"incremental"`` or ``"absolute"`` (pose mode only).
        pose_scale: scalar or (6,) >= 0: target speed per unit deflection [m/s, rad/s]
            (incremental) or target offset per unit deflection [m, rad] (absolute).
        deadband: scalar or (6,) >= 0 half-width of the per-axis deadband [device units].
        timeout: watchdog age limit [s], > 0.
        max_rate_change: None, or scalar / (6,) > 0 bound on the change of the
            contribution per second [m/s^2, rad/s^2] (slew limiter).
        provider: optional input provider polled for a sample at every step.
        enabled: initial switch state.
        clock: monotonic clock [s] (default ``time.monotonic``).

    Raises:
        InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed
            parameter (the message names it).
        FrameError: unknown ``coords``.
    """

    gain_field = "K_HC"

    def __init__(
        self,
        gains: float | np.ndarray = 1.0,
        *,
        name: str = "joystick",
        coords: str = "crf",
        mode: JoystickMode = "rate",
        pose_mode: PoseMode = "incremental",
        pose_scale: float | np.ndarray = 1.0,
        deadband: float | np.ndarray = 0.0,
        timeout: float = 0.1,
        max_rate_change: float | np.ndarray | None = None,
        provider: InputProvider | None = None,
        enabled: bool = True,
        clock: Clock = time.monotonic,
    ) -> None:
        if mode not in ("rate", "pose"):
            raise InvalidParameterError(f"mode {mode!r} unknown; allowed: 'rate', 'pose'")
        if pose_mode not in ("incremental", "absolute"):
            raise InvalidParameterError(f"pose_mode {pose_mode!r} unknown; allowed: 'incremental', 'absolute'")
        input_coords = check_coords(coords)
        deadband_v = nonnegative_vector(deadband, 6, "deadband")
        scale_v = nonnegative_vector(pose_scale, 6, "pose_scale")
        timeout_v = positive_scalar(timeout, "timeout")
        slew = None
        if max_rate_change is not None:
            slew = nonnegative_vector(max_rate_change, 6, "max_rate_change")
            if np.any(slew <= 0.0):
                raise InvalidParameterError(f"max_rate_change must be > 0 on every axis; got {slew.tolist()}")
        if provider is not None and not callable(getattr(provider, "poll", None)):
            raise InvalidParameterError(f"provider {provider!r} has no method poll(t)")
        super().__init__(name, gains, coords=input_coords if mode == "rate" else "crf",
                         enabled=enabled, clock=clock)
        self.mode: JoystickMode = mode
        self.pose_mode: PoseMode = pose_mode
        self.input_coords = input_coords
        deadband_v.flags.writeable = False
        self._deadband = deadband_v
        self._deadband_zero = not np.any(deadband_v)
        self.pose_scale = scale_v
        self.timeout = timeout_v
        self.max_rate_change = slew
        self.provider = provider
        self.dropped = 0
        self._sample = np.zeros(6)
        self._polled = np.zeros(6)
        self._t_sample = -np.inf
        self._has_sample = False
        self._live = False
        self._prev_rate = np.zeros(6)
        self._t_prev: float | None = None
        self._t_cmd: float | None = None
        self._u = np.zeros(6)
        self._step = np.zeros(6)
        self._tracker = PositionSource(pin.SE3.Identity(), 1.0, name=f"{self.name}.pose")
        self._des: pin.SE3 | None = None
        self._anchor: pin.SE3 | None = None
        self._anchor_R = np.eye(3)

    # ------------------------------------------------------------------ input

    @property
    def deadband(self) -> np.ndarray:
        """``(6,)`` per-axis deadband half-widths ``d >= 0`` [device units] (read-only)."""
        return self._deadband

    @deadband.setter
    def deadband(self, value: float | np.ndarray) -> None:
        """Set the deadband: a scalar or ``(6,)`` >= 0 (:class:`InvalidParameterError` otherwise, nothing changed)."""
        d = nonnegative_vector(value, 6, "deadband")
        d.flags.writeable = False
        self._deadband, self._deadband_zero = d, not np.any(d)
    def push(self, sample: np.ndarray, t: float | None = None) -> bool:
        """Deliver a stick sample.

        Args:
            sample: (6,) deflection in ``input_coords`` [device units], finite.
            t: its time on the source's monotonic clock [s] (default: ``clock()``).

        Returns:
            True if accepted; False if it is older than the newest sample (dropped).

        Raises:
            InputShapeError / NonFiniteInputError: malformed sample (state unchanged).
        """
        if type(sample) is np.ndarray and sample.shape == (6,) and sample.dtype == np.float64 and finite_values(sample):
            u = sample  # native and finite: copied below
        else:
            u = as_vector(sample, 6, f"joystick sample of source {self.name!r}")
        t = self.now(t)
        if self._has_sample and t < self._t_sample:
            return False
        self._sample[:] = u
        self._t_sample = t
        self._has_sample = True
        return True

    @property
    def sample(self) -> np.ndarray | None:
        """The newest sample (a copy), or None before the first one."""
        return self._sample.copy() if self._has_sample else None

    @property
    def sample_time(self) -> float | None:
        """Time of the newest sample [s], or None."""
        return self._t_sample if self._has_sample else None

    def is_stale(self, t: float | None = None) -> bool:
        """Whether the newest sample is older than ``timeout`` at ``t`` (True with no sample)."""
        t = self.now(t)
        return not self._has_sample or t - self._t_sample > self.timeout

    @property
    def desired_pose(self) -> pin.SE3 | None:
        """Pose mode: the current ``CRF_T_DES`` (a copy), None until the first fresh sample."""
        return None if self._des is None else self._des.copy()

    def _poll(self, t: float) -> None:
        provider = self.provider
        if provider is None:
            return
        if type(provider) is TraceInput:  # poll and push in one: the same sample, stamp and refusals
            stamp = provider.stamp(t)
            if stamp is None:
                return
            buf = provider.value(t, out=self._polled)  # poll's sample (value(t) clamps to the last one after the end)
            if provider.interpolation == "linear" and not finite_values(buf):  # held samples are the trace's, finite
                self.dropped += 1
                return
            if self._has_sample and stamp < self._t_sample:
                return  # push's refusal of an older sample
            self._sample[:] = buf
            self._t_sample = stamp
            self._has_sample = True
            return
        reading = provider.poll(t)
        if reading is None:
            return
        value, stamp = reading
        try:
            self.push(value, check_time(stamp, "input stamp"))
        except (InputShapeError, NonFiniteInputError, InvalidParameterError):
            self.dropped += 1

    # ------------------------------------------------------------------ evaluation
    def contribution_into(self, arm: Arm, t: float | None, coords: str, out: np.ndarray) -> str:
        """:meth:`RateSource.contribution_into <qprate.sources.base.RateSource.contribution_into>`.

        In rate mode the gain, the finiteness check and the slew limiter are one compiled call
        (``rate_shape``, the same floats as :meth:`_evaluate`); pose mode, and a subclass (which may
        override the hooks of :class:`RateSource`), take the base class's evaluation.
        """
        if self.mode != "rate" or _K is None or type(self) is not JoystickSource:
            return super().contribution_into(arm, t, coords, out)
        t = self.now(t)
        if not self._enabled:
            status = STATUS_DISABLED
        else:
            self._poll(t)
            if not self._has_sample:
                status = STATUS_NO_INPUT
            elif t - self._t_sample > self.timeout:
                status = STATUS_STALE
            else:
                status = self._rate_into(t)
        if status != STATUS_OK:
            self._on_invalid(t)
            out[:] = 0.0
            return status
        rate = self._prev_rate  # the step's contribution (the slew limiter's state)
        if coords == self._coords:
            out[:] = rate
        else:
            np.dot(rate.reshape(2, 3), rotation_between(arm, self._coords, coords).T, out=out.reshape(2, 3))
        return status

    def _rate_into(self, t: float) -> str:
        """Rate mode, a fresh sample at ``t``: ``K_HC * u`` slew-limited into ``_prev_rate``; the status."""
        if not self._live:
            self._live = True
            self._prev_rate[:] = 0.0
        u = self._sample if self._deadband_zero else apply_deadband(self._sample, self._deadband, out=self._u)
        self._t_cmd = t
        slew = self.max_rate_change
        dt = 0.0 if slew is None or self._t_prev is None else max(t - self._t_prev, 0.0)
        if _K.rate_shape(u, self._gains, slew, dt, self._prev_rate):
            return STATUS_NON_FINITE
        self._t_prev = t
        return STATUS_OK

    def _command(self, arm: Arm, t: float, out: np.ndarray) -> str:
        self._poll(t)
        if not self._has_sample:
            return STATUS_NO_INPUT
        if t - self._t_sample > self.timeout:
            return STATUS_STALE
        resumed = not self._live
        if resumed:
            self._live = True
            self._prev_rate[:] = 0.0
        db = self._deadband
        if self._deadband_zero:  # sign(s) max(|s| - 0, 0) is s itself
            u = self._u
            u[:] = self._sample
        else:
            u = apply_deadband(self._sample, db, out=self._u)
        if self.mode == "rate":
            out[:] = u
        else:
            self._pose_command(arm, t, u, resumed, out)
        self._t_cmd = t
        return STATUS_OK

    def _pose_command(self, arm: Arm, t: float, u: np.ndarray, resumed: bool, out: np.ndarray) -> None:
        step = self._step
        np.multiply(self.pose_scale, u, out=step)
        if resumed or self._des is None:
            current = arm.crf_T_mrf()
            if self.pose_mode == "incremental":
                self._des = current
            else:
                # Anchor such that the present deflection maps onto the present pose.
                self._anchor_R = rotation_between(arm, self.input_coords, "crf")
                offset = self._offset(step)
                self._anchor = _anchor_for(current, offset)
                self._des = current
        elif self.pose_mode == "incremental":
            assert self._t_cmd is not None
            dt = min(max(t - self._t_cmd, 0.0), self.timeout)
            rot = rotation_between(arm, self.input_coords, "crf")
            des = self._des
            self._des = pin.SE3(pin.exp3(rot @ (step[3:] * dt)) @ des.rotation,
                                des.translation + rot @ (step[:3] * dt))
        else:
            assert self._anchor is not None
            offset = self._offset(step)
            self._des = pin.SE3(offset.rotation @ self._anchor.rotation,
                                self._anchor.translation + offset.translation)
        self._tracker.set_target(self._des)
        out[:] = self._tracker.error(arm)

    def _offset(self, step: np.ndarray) -> pin.SE3:
        """Absolute mode: the offset (rotation about CRF axes, translation in CRF axes) of a deflection."""
        rot = self._anchor_R
        return pin.SE3(pin.exp3(rot @ step[3:]), rot @ step[:3])

    def _shape(self, rate: np.ndarray, t: float) -> None:
        if self.max_rate_change is not None:
            dt = 0.0 if self._t_prev is None else max(t - self._t_prev, 0.0)
            lim = self.max_rate_change * dt
            step = self._step
            np.subtract(rate, self._prev_rate, out=step)  # clipped into [-lim, lim] (lim >= 0) below
            np.maximum(step, np.negative(lim), out=step)
            np.minimum(step, lim, out=step)
            np.add(self._prev_rate, step, out=rate)
        self._prev_rate[:] = rate
        self._t_prev = t

    def _on_invalid(self, t: float) -> None:
        self._live = False
        self._prev_rate[:] = 0.0
        self._t_prev = t

    def reset(self) -> None:
        """Forget every sample and the pose-mode target (the next fresh sample resumes from zero)."""
        self._has_sample = False
        self._t_sample = -np.inf
        self._live = False
        self._prev_rate[:] = 0.0
        self._t_prev = None
        self._t_cmd = None
        self._des = None
        self._anchor = None


def _anchor_for(current: pin.SE3, offset: pin.SE3) -> pin.SE3:
    """The anchor ``A`` with ``(offset.R A.R, A.p + offset.p) == current``."""
    return pin.SE3(offset.rotation.T @ current.rotation, current.translation - offset.translation)


def trace_from_segments(segments: Sequence[tuple[float, np.ndarray]], dt: float,
                        *, interpolation: Interpolation = "hold") -> TraceInput:
    """A scripted trace from ``(duration [s], (6,) deflection)`` segments sampled every ``dt`` [s].

    Each segment holds its deflection for its duration; the samples are at ``0, dt, 2 dt, ...``.
    """
    dt = positive_scalar(dt, "dt")
    if not segments:
        raise TraceFormatError("a scripted trace needs at least one (duration, deflection) segment")
    times: list[np.ndarray] = []
    values: list[np.ndarray] = []
    t0 = 0.0
    for k, (duration, value) in enumerate(segments):
        duration = positive_scalar(duration, f"segments[{k}] duration")
        v = as_vector(value, 6, f"segments[{k}] deflection")
        n = max(1, round(duration / dt))
        times.append(t0 + dt * np.arange(n))
        values.append(np.tile(v, (n, 1)))
        t0 += n * dt
    return TraceInput(np.concatenate(times), np.concatenate(values), interpolation=interpolation)
