"""The per-step record of the beam cell's closed loop (:class:`BeamLog`)."""

from __future__ import annotations

import numpy as np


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
        self.count = 0

    def view(self, name: str) -> np.ndarray:
        """The filled rows of field ``name``."""
        return getattr(self, name)[: self.count]
