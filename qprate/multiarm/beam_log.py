"""The per-step record of the beam cell's closed loop (:class:`BeamLog`, :func:`record_result`).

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
from typing import Any

import numpy as np

from .._native._kernel import cell_log_result
from .motion import SeparateMotion, SharedMotion
from .result import CellStepResult

#: Each float field of :class:`BeamLog`: its first column in :attr:`BeamLog.rows` and its shape per row.
#: The measurement fields come first (written by the loop's compiled step before the controller
#: runs, ``qprate/_native/cell_fma.c``), then the controller-side ones (:func:`record_result`).
COLUMNS: dict[str, tuple[int, tuple[int, ...]]] = {
    "time": (0, ()), "wrench_S": (1, (2, 6)), "f_mrf": (13, (2, 6)), "f_des": (25, (2, 6)),
    "force_world": (37, (2, 3)), "internal": (43, (3,)), "squeeze": (46, ()), "beam_pos": (47, (3,)),
    "load_scale": (50, ()),
    "qdot": (51, (2, 7)), "divergence": (65, (2,)), "twist_mismatch": (67, ()), "mrf_error": (68, (6,)),
    "arm_error": (74, (2, 6)),
}
#: Columns of :attr:`BeamLog.rows`.
ROW_WIDTH = 86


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

    The float fields are views of the columns of one ``(N, ROW_WIDTH)`` block :attr:`rows`
    (:data:`COLUMNS`), the bool ones of the ``(N, 3)`` block :attr:`flags`, so that a step's row
    is one contiguous piece of memory (the compiled step writes it in place).
    """

    time: np.ndarray
    wrench_S: np.ndarray
    f_mrf: np.ndarray
    f_des: np.ndarray
    force_world: np.ndarray
    internal: np.ndarray
    squeeze: np.ndarray
    beam_pos: np.ndarray
    load_scale: np.ndarray
    qdot: np.ndarray
    divergence: np.ndarray
    twist_mismatch: np.ndarray
    mrf_error: np.ndarray
    arm_error: np.ndarray

    def __init__(self, steps: int) -> None:
        n = int(steps)
        #: ``(N, ROW_WIDTH)`` float64: every float field's row in one contiguous block (the fields
        #: are views of it, columns :data:`COLUMNS`), so that a step writes one block of memory.
        self.rows = np.zeros((n, ROW_WIDTH))
        #: ``(N, 3)`` bool: ``joint``, ``welded``, ``reestimated`` (the fields are its columns).
        self.flags = np.zeros((n, 3), dtype=bool)
        self._make_views()
        self.cycle_time = np.zeros(n)
        self.physics_time = np.zeros(n)
        self.count = 0

    def _make_views(self) -> None:
        """The fields as views of :attr:`rows` and :attr:`flags`."""
        n = self.rows.shape[0]
        for name, (start, shape) in COLUMNS.items():
            width = int(np.prod(shape))
            setattr(self, name, self.rows[:, start:start + width].reshape(n, *shape) if shape else self.rows[:, start])
        self.joint, self.welded, self.reestimated = self.flags[:, 0], self.flags[:, 1], self.flags[:, 2]
        #: ``(rows, flags)``: what the compiled step and :func:`record_result` write row ``k`` of.
        self.blocks = (self.rows, self.flags)

    def __getstate__(self) -> dict[str, Any]:
        """The state without the views (a copy or a pickle makes its own, of its own blocks)."""
        keep = ("rows", "flags", "cycle_time", "physics_time", "count")
        return {k: v for k, v in self.__dict__.items() if k in keep}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._make_views()

    def view(self, name: str) -> np.ndarray:
        """The filled rows of field ``name``."""
        return getattr(self, name)[: self.count]


def held_result(q_cmd: Sequence[np.ndarray]) -> CellStepResult:
    """The record of a step in which the safety layer held every arm at ``q_cmd`` [rad] (zero rate)."""
    q = tuple(np.array(qi, dtype=float) for qi in q_cmd)
    return CellStepResult(q_cmd=q, qdot=tuple(np.zeros_like(qi) for qi in q), solutions=(), method="held",
                          divergence=None, twist_mismatch=float("nan"))


def record_result(log: BeamLog, k: int, res: CellStepResult, shared: Any) -> None:
    """Fill the controller-side fields of row ``k`` of ``log`` after a step, and count the row.

    The row's measurement fields (``time``, ``wrench_S``, ``f_mrf``, ``f_des``, ``force_world``,
    ``internal``, ``squeeze``, ``beam_pos``, ``load_scale``, ``joint``, ``welded``; module doc) are
    written by the loop's compiled step (:data:`COLUMNS`) before the controller
    runs; this writes ``divergence`` (NaN without one), ``qdot``, ``twist_mismatch``,
    ``reestimated``, and ``mrf_error`` (a :class:`SharedMotion` command) or ``arm_error`` (a
    :class:`SeparateMotion` command), in one compiled call (``qprate/_native/cell_log.c``).

    Args:
        log: the loop's log.
        k: the row.
        res: the step's result (two arms of 7 joints).
        shared: the step's command.
    """
    error = shared.error if isinstance(shared, SharedMotion) else None
    errors = shared.errors if error is None and isinstance(shared, SeparateMotion) else None
    cell_log_result(log.blocks, k, res, error, errors)
    log.count = k + 1
