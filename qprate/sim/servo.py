"""The plant's joint servo law for one physics sub-step, in numpy (``docs/plant.md``).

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

import numpy as np

__all__ = ["servo_substep"]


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
