"""The plant's joint servos: their gains and their law for one physics sub-step (``docs/plant.md``).

:meth:`qprate.sim.plant.Plant.step` runs this law once per MuJoCo sub-step through the compiled
``_kernel.plant_servo`` (``qprate/_native/plant_io.c``); :func:`servo_substep` is its numpy twin
(the same operations in the same order, used without a compiled build). Per servo joint ``i`` in
plant order, at the end ``t_j = j h`` of sub-step ``j`` of the control period::

    q     = qpos[qadr[i]], rounded to multiples of the encoder resolution when it is > 0   [rad]
    e     = (t_j slope + start) - q             the ramped reference minus the reading     [rad]
    v     = (q - q_prev) / h;  q_prev = q        backward-difference encoder velocity       [rad/s]
    raw   = (kp e + ki integral) + kd (slope - v)                                           [N m]
    tau   = max(min(raw, effort), -effort)
    integral += e h, unless raw != tau and e raw > 0 (anti-windup)                          [rad s]
    ctrl[act[i]] = tau / gear

The state tuple (all arrays float64 unless said, ``n`` servo joints, ``nu`` actuators):
``(qpos (nq,), qadr int64 (n,), resolution [rad], start (n,) [rad], slope (n,) [rad/s],
q_prev (n,) out, integral (n,) out, gains (3, n) rows kp ki kd, effort (n,) [N m], h [s],
tau (n,) out [N m], inv_gear (n,), act int64 (n,), ctrl (nu,) out)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DEFAULT_GAINS", "PIDGains", "servo_substep"]

#: Default servo gains of the shipped arms, per joint (suffix after the arm prefix):
#: ``(kp [N m/rad], ki [N m/(rad s)], kd [N m s/rad])``, tuned on the shipped MJCF models:
#: a 0.02 rad reference step (held, no ramp) overshoots by at most about 10 % and settles
#: to 1 mrad within 0.3 s on every joint; the integral time is kp/ki = 2 s.
DEFAULT_GAINS: dict[str, dict[str, tuple[float, float, float]]] = {
    "panda": {
        "joint1": (1500.0, 750.0, 75.0),
        "joint2": (1500.0, 750.0, 75.0),
        "joint3": (1500.0, 750.0, 75.0),
        "joint4": (1500.0, 750.0, 75.0),
        "joint5": (300.0, 150.0, 8.0),
        "joint6": (300.0, 150.0, 8.0),
        "joint7": (200.0, 100.0, 5.0),
    },
    "puma560": {
        "joint1": (2500.0, 1250.0, 125.0),
        "joint2": (4000.0, 2000.0, 200.0),
        "joint3": (2000.0, 1000.0, 100.0),
        "joint4": (300.0, 150.0, 5.0),
        "joint5": (300.0, 150.0, 5.0),
        "joint6": (200.0, 100.0, 3.0),
    },
}
DEFAULT_GAINS["dual_panda"] = DEFAULT_GAINS["panda"]
DEFAULT_GAINS["quad_panda"] = DEFAULT_GAINS["panda"]


@dataclass(frozen=True)
class PIDGains:
    """Per-joint PID gains of the servos, in the plant's servo-joint order.

    Attributes:
        kp: ``(n,)`` proportional gains [N m/rad] (N/m for prismatic joints).
        ki: ``(n,)`` integral gains [N m/(rad s)].
        kd: ``(n,)`` derivative gains [N m s/rad].
    """

    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray

    @classmethod
    def from_effort(cls, effort: np.ndarray) -> PIDGains:
        """Generic gains for an unknown arm: full effort at 0.05 rad of error, ``ki = kp/2``, ``kd = kp/20``."""
        kp = np.asarray(effort, dtype=float) / 0.05
        return cls(kp, 0.5 * kp, 0.05 * kp)


def servo_substep(state: tuple, t_j: float) -> None:
    """One sub-step of the servo law (module doc), in numpy; writes ``q_prev``, ``integral``, ``tau``, ``ctrl``.

    Args:
        state: the servo's arrays and constants (module doc).
        t_j: the sub-step's end time within the control period [s].
    """
    qpos, qadr, res, start, slope, q_prev, integral, gains, effort, h, tau, inv_gear, act, ctrl = state
    q = qpos.take(qadr)
    if res > 0.0:
        q /= res
        np.round(q, out=q)
        q *= res
    e = (t_j * slope + start) - q
    v = (q - q_prev) * (1.0 / h)
    np.copyto(q_prev, q)
    raw = (gains[0] * e + gains[1] * integral) + gains[2] * (slope - v)
    t = np.maximum(np.minimum(raw, effort), -effort)
    de = e * h
    de[(raw != t) & (e * raw > 0.0)] = 0.0
    integral += de
    np.copyto(tau, t)
    ctrl[act] = t * inv_gear
