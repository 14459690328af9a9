"""The per-step record of the beam cell's closed loop (:class:`BeamLog`, :func:`record_step`).

Frames are those of :mod:`qprate.multiarm.plant_loop`; units [s], [m], [rad], [N], [N m]
(``docs/architecture.md``, "Several arms").

**Squeeze (internal) force.** With ``f_i`` the force tool ``i`` applies to the beam (the
negative of the gravity-compensated sensed force), expressed in the beam's axes with the
plant's sensor and beam orientations, and ``u`` the unit vector from grasp 1 (left, beam
+x) to grasp 2 (right, beam -x), i.e. ``u = -x_beam``::

    squeeze = (f_1 . u - f_2 . u) / 2 = (f_2,x - f_1,x) / 2        [N]

the equal-and-opposite part of the two grasp forces along the line joining the grasps:
positive when the arms compress the beam, negative when they stretch it. A weight share
adds nothing to it while the beam is level (gravity has no component along the beam).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .load_balance import GRAVITY as _GRAVITY
from .motion import SeparateMotion, SharedMotion
from .result import CellStepResult

if TYPE_CHECKING:
    from .beam_scene import BeamScene

_G = tuple(_GRAVITY.tolist())




class BeamLog:
    """Preallocated per-step records of a :class:`BeamCellLoop` (rows ``0..count-1`` filled).

    Attributes (N rows, 2 arms):
        time: (N,) plant time of the measurement [s].
        wrench_S: (N, 2, 6) raw F/T readings (S axes, about S; environment on tool) [N, N m].
        f_mrf: (N, 2, 6) ``F_MRF,i``: wrench tool i applies to the beam, MRF axes about the MRF
            origin, gravity-compensated, controller side [N, N m].
        f_des: (N, 2, 6) ``F_DES,i`` commanded, same frame [N, N m].
        force_world: (N, 2, 3) force tool i applies to the beam, World axes, plant side [N].
        squeeze: (N,) squeeze force (module doc) [N].
        internal: (N, 3) ``(f_1 - f_2) / 2`` in beam axes, plant side [N].
        divergence: (N, 2) position [m] and angle [rad] of :meth:`Cell.divergence`.
        mrf_error: (N, 6) shared-command pose error (CRF axes) [m, rad] (zeros for a
            callable that is no :class:`SharedMotion`).
        beam_pos: (N, 3) plant beam centre in World [m].
        twist_mismatch: (N,) difference of the arms' commanded MRF twists [m/s, rad/s]
            (NaN in separate mode).
        reestimated: (N,) whether the MRF was re-estimated after the step.
        qdot: (N, 2, 7) commanded joint rates of the step [rad/s].
        joint: (N,) whether the cell was in joint mode (shared MRF) during the step.
        welded: (N,) whether both welds were active during the step (plant).
        load_scale: (N,) :attr:`BeamCellLoop.load_scale` of the step.
        arm_error: (N, 2, 6) separate mode: each arm's pose error to its own path pose
            (World axes) [m, rad] (zeros for a command that is no :class:`SeparateMotion`).
        cycle_time: (N,) wall time of the step's control cycle [s]: encoders, sensors,
            sources, load balancing, safety layer, cell controller, MRF bookkeeping, commands
            and this record, i.e. everything of :meth:`BeamCellLoop.step` but the physics.
        physics_time: (N,) wall time of the step's physics (:meth:`Plant.step`) [s].
    """

    def __init__(self, steps: int) -> None:
        n = int(steps)
        self.time = np.zeros(n)
        self.wrench_S = np.zeros((n, 2, 6))
        self.f_mrf = np.zeros((n, 2, 6))
        self.f_des = np.zeros((n, 2, 6))
        self.force_world = np.zeros((n, 2, 3))
        self.squeeze = np.zeros(n)
        self.internal = np.zeros((n, 3))
        self.divergence = np.zeros((n, 2))
        self.mrf_error = np.zeros((n, 6))
        self.beam_pos = np.zeros((n, 3))
        self.twist_mismatch = np.zeros(n)
        self.reestimated = np.zeros(n, dtype=bool)
        self.qdot = np.zeros((n, 2, 7))
        self.joint = np.zeros(n, dtype=bool)
        self.welded = np.zeros(n, dtype=bool)
        self.load_scale = np.zeros(n)
        self.arm_error = np.zeros((n, 2, 6))
        self.cycle_time = np.zeros(n)
        self.physics_time = np.zeros(n)
        self.count = 0

    def view(self, name: str) -> np.ndarray:
        """The filled rows of field ``name``."""
        return getattr(self, name)[: self.count]


def held_result(q_cmd: Sequence[np.ndarray]) -> CellStepResult:
    """The record of a step in which the safety layer held every arm at ``q_cmd`` [rad] (zero rate)."""
    q = tuple(np.array(qi, dtype=float) for qi in q_cmd)
    return CellStepResult(q_cmd=q, qdot=tuple(np.zeros_like(qi) for qi in q), solutions=(), method="held",
                          divergence=None, twist_mismatch=float("nan"))


def record_step(log: BeamLog, scene: BeamScene, k: int, t: float, res: CellStepResult, shared: Any,
                f_des: np.ndarray, load_scale: float, joint: bool) -> None:
    """Fill row ``k`` of ``log`` after a step (its ``wrench_S`` and ``f_mrf`` are already set).

    Args:
        log: the loop's log.
        scene: the plant scene (plant-side beam pose and sensor orientations).
        k: the row.
        t: plant time of the measurement [s].
        res: the step's result.
        shared: the step's command (a :class:`SharedMotion` or :class:`SeparateMotion` logs its errors).
        f_des: ``(2, 6)`` the arms' ``F_DES,i`` (MRF axes, MRF origin) [N, N m].
        load_scale: fraction of the beam's weight carried [-].
        joint: whether the cell was in joint mode.
    """
    log.time[k] = t
    log.f_des[k] = f_des
    d = scene.plant.data
    (s1, s2) = scene.sensors
    xmat = d.site_xmat
    # Force part of the compensated reading (ToolLoad.compensate) in World axes on the beam:
    # -World_R_S (f_S - m S_R_World g) = m g - World_R_S f_S (one arm's force_world row each).
    fw1 = _applied_force(xmat[s1.site_id].tolist(), log.wrench_S[k, 0, :3].tolist(), s1.tool.mass)
    fw2 = _applied_force(xmat[s2.site_id].tolist(), log.wrench_S[k, 1, :3].tolist(), s2.tool.mass)
    log.force_world[k] = (fw1, fw2)
    b = d.xmat[scene.beam_body].tolist()  # World_R_beam, row-major: beam axes are its columns
    f1x, f1y, f1z = (fw1[0] * b[0] + fw1[1] * b[3] + fw1[2] * b[6], fw1[0] * b[1] + fw1[1] * b[4] + fw1[2] * b[7],
                     fw1[0] * b[2] + fw1[1] * b[5] + fw1[2] * b[8])
    f2x, f2y, f2z = (fw2[0] * b[0] + fw2[1] * b[3] + fw2[2] * b[6], fw2[0] * b[1] + fw2[1] * b[4] + fw2[2] * b[7],
                     fw2[0] * b[2] + fw2[1] * b[5] + fw2[2] * b[8])
    log.internal[k] = (0.5 * (f1x - f2x), 0.5 * (f1y - f2y), 0.5 * (f1z - f2z))
    log.squeeze[k] = 0.5 * (f2x - f1x)
    div = res.divergence
    row = log.divergence[k]
    if div is None:
        row[0] = row[1] = np.nan
    else:
        row[0], row[1] = div.position, div.angle
    if isinstance(shared, SharedMotion):
        log.mrf_error[k] = shared.error
    elif isinstance(shared, SeparateMotion):
        log.arm_error[k] = shared.errors
    log.qdot[k] = res.qdot
    log.joint[k] = joint
    log.welded[k] = scene.grasped
    log.load_scale[k] = load_scale
    log.beam_pos[k] = d.xpos[scene.beam_body]
    log.twist_mismatch[k] = res.twist_mismatch
    log.reestimated[k] = res.reestimated
    log.count = k + 1


def _applied_force(r: list[float], f: list[float], mass: float) -> tuple[float, float, float]:
    """``m g - World_R_S f`` for ``World_R_S`` row-major ``r`` (9 floats) and the sensed force ``f`` [N]."""
    gx, gy, gz = _G
    return (mass * gx - (r[0] * f[0] + r[1] * f[1] + r[2] * f[2]),
            mass * gy - (r[3] * f[0] + r[4] * f[1] + r[5] * f[2]),
            mass * gz - (r[6] * f[0] + r[7] * f[1] + r[8] * f[2]))
