"""Point 5: a stale joystick or a stopped heartbeat, then resume (:func:`watchdog`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from qprate import RateController, load_arm
from qprate.resolvers import QPResolver
from qprate.safety import SafeController
from qprate.sources import JoystickSource, SummingJunction

from .common import DT, Q0, _Clock


@dataclass(frozen=True)
class WatchdogRun:
    """Stale joystick or stopped heartbeat, then resume (point 5).

    Attributes:
        kind: ``"joystick"`` or ``"heartbeat"``.
        timeout: the watchdog timeout [s].
        dt: control period [s].
        last_input: time of the last joystick sample / heartbeat before the dropout [s].
        first_zero: time of the first step with exactly zero rate [s].
        zero_after: ``first_zero - last_input`` [s] (must be <= timeout + dt).
        stayed_zero: every step of the dropout after ``first_zero`` had zero rate.
        resume_max_jump: largest ``|qdot_k - qdot_(k-1)|_inf`` in the 0.5 s after resuming [rad/s].
        steady_max_jump: the same before the dropout (the unperturbed motion) [rad/s].
    """

    kind: str
    timeout: float
    dt: float
    last_input: float
    first_zero: float
    zero_after: float
    stayed_zero: bool
    resume_max_jump: float
    steady_max_jump: float


def watchdog(kind: str, *, timeout: float = 0.1, dropout: tuple[float, float] = (0.6, 1.2),
             duration: float = 2.0, resume_time: float = 0.2) -> WatchdogRun:
    """Panda teleoperated by a joystick; samples (``kind="joystick"``) or heartbeats stop during ``dropout`` [s]."""
    clock = _Clock()
    arm = load_arm("panda")
    arm.set_mrf("tool_tip")
    safe = SafeController(RateController(arm, QPResolver(), DT, Q0["panda"]), clock=clock,
                          heartbeat_timeout=timeout if kind == "heartbeat" else None, resume_time=resume_time)
    stick = JoystickSource(np.array([0.1, 0.1, 0.1, 0.5, 0.5, 0.5]), coords="world", clock=clock,
                           timeout=timeout if kind == "joystick" else 10.0)
    junction = SummingJunction([stick], coords="world", clock=clock)
    n = round(duration / DT)
    rates = np.zeros((n, arm.nv))
    times = np.zeros(n)
    last_input = -math.inf
    for k in range(n):
        t = k * DT
        clock.t = t
        inside = dropout[0] <= t < dropout[1]
        sample = np.array([0.6, -0.3, 0.2, 0.3, 0.0, -0.4]) * math.sin(1.3 * t + 0.3)
        if kind == "joystick":
            if not inside:
                stick.push(sample, t)
                last_input = t if t < dropout[0] else last_input
            safe.heartbeat(t)
        else:
            stick.push(sample, t)
            if not inside:
                safe.heartbeat(t)
                last_input = t if t < dropout[0] else last_input
        arm.update(safe.q_cmd)
        rec = junction.step(arm, t)
        st = safe.step(rec.total, rec.coords, t=t)  # type: ignore[arg-type]
        rates[k] = st.qdot
        times[k] = t
    in_drop = (times >= dropout[0]) & (times < dropout[1])
    zero = np.all(rates == 0.0, axis=1)
    idx = np.flatnonzero(in_drop & zero)
    first = float(times[idx[0]]) if idx.size else math.inf
    after = (times >= first) & in_drop
    jumps = np.max(np.abs(np.diff(rates, axis=0)), axis=1)
    resume = (times[1:] >= dropout[1]) & (times[1:] < dropout[1] + 0.5)
    steady = (times[1:] > 0.1) & (times[1:] < dropout[0])
    return WatchdogRun(kind, timeout, DT, last_input, first, first - last_input, bool(np.all(zero[after])),
                       float(np.max(jumps[resume])), float(np.max(jumps[steady])))
