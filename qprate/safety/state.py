"""What the safety layer reports per step: the :class:`SafetyState` and the step records.

:class:`SafeStep` is one supervised step of one arm (:class:`~qprate.safety.SafeController`),
:class:`SafeCellStep` one supervised step of a multi-arm cell
(:class:`~qprate.safety.SafeCellController`). Joint angles [rad], rates [rad/s], speeds
[m/s], times [s] on the supervisor's monotonic clock; see ``docs/architecture.md``.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._fastmath import cross3
from ..resolvers import Path, RateSolution
from .singularity import SingularityLevel, SingularityStatus


class SafetyState(enum.IntEnum):
    """What the safety layer did this step, from none to the most severe."""

    NORMAL = 0  #: no intervention (the speed cap may still have scaled the rate)
    DECELERATE = 1  #: inside the singularity decelerate band
    SINGULAR_HALT = 2  #: inside the singularity halt band: motion that reduces the measure is blocked
    WATCHDOG_STOP = 3  #: operator heartbeat stale: zero rate
    HALTED = 4  #: halt latch set: holding the measured angles at zero rate


#: Resolver paths that mean its QP answer was rejected (a step that took one is degraded).
FALLBACK_PATHS = (Path.FALLBACK_REFERENCE, Path.ZERO)

#: Closed-chain residual [m/s, rad/s] below which the arms' MRF twists count as equal.
CONSISTENT = 1e-9


def singularity_state(status: SingularityStatus | None) -> SafetyState:
    """The :class:`SafetyState` of one arm's singularity status (NORMAL without one)."""
    if status is not None and status.level is SingularityLevel.HALT:
        return SafetyState.SINGULAR_HALT
    if status is not None and status.level is SingularityLevel.DECELERATE:
        return SafetyState.DECELERATE
    return SafetyState.NORMAL


@dataclass(frozen=True)
class SafeStep:
    """Outcome of one supervised step.

    Attributes:
        q_cmd: ``(nq,)`` commanded joint configuration after the step [rad].
        qdot: ``(nv,)`` commanded joint rates [rad/s].
        solution: the resolver's report (after the safety layer: path ``ZERO`` and scaling 0
            for a held step, the scaling times the speed cap's factor otherwise).
        state: the step's :class:`SafetyState`.
        singularity: the singularity status (None when the monitor is off, the command was
            zero or the step stopped).
        speed_scale: factor the speed cap applied (1 when none).
        tool_speed: largest tool-point speed of ``qdot`` [m/s] (NaN when the cap is off).
        ramp: resume-ramp factor applied to the commanded twist, in [0, 1].
        degraded: the resolver fell back (its QP answer was rejected).
        time: the step's time on the monotonic clock [s].
    """

    q_cmd: np.ndarray
    qdot: np.ndarray
    solution: RateSolution
    state: SafetyState
    singularity: SingularityStatus | None
    speed_scale: float
    tool_speed: float
    ramp: float
    degraded: bool
    time: float


@dataclass(frozen=True)
class SafeCellStep:
    """Outcome of one supervised cell step.

    Attributes:
        result: the cell controller's :class:`~qprate.multiarm.CellStepResult` after the safety
            layer (rates scaled, angles integrated from them), or None when the cell holds
            (halt latch, heartbeat stop).
        state: the most severe :class:`SafetyState` over the arms.
        states: per arm, its :class:`SafetyState` (``HALTED`` and ``WATCHDOG_STOP`` hold every arm).
        singularity: per arm, its :class:`SingularityStatus` (None when the monitor is off,
            the arm's command was zero or the cell holds).
        speed_scales: per arm, the factor its joint rates were multiplied by (speed cap and
            singularity halt); in joint mode one common factor for every arm.
        needed_scales: per arm, the factor its own tool points needed (1 when within the cap).
        limiting_arm: joint mode: index of the arm whose tool points set the common factor
            (None when no arm needed scaling); separate mode: None.
        tool_speed: per arm, the largest instantaneous tool-point speed of its rates after
            the cap [m/s] (NaN when the cap is off or the cell holds).
        twist_mismatch_before: joint mode: the closed-chain residual
            ``max_i |J_MRF,i qdot_i - J_MRF,1 qdot_1|_inf`` of the controller's rates before the
            safety layer scaled them [m/s, rad/s] (``result.twist_mismatch`` is after); NaN in
            separate mode or when holding.
        ramp: resume-ramp factor applied to the commanded twist(s), in [0, 1].
        time: the step's time on the monotonic clock [s].
        command_scale: joint mode: the factor the shared MRF twist was multiplied by before it
            was solved a second time (1 when it was not; see
            :class:`~qprate.safety.SafeCellController`); the rates were then scaled by
            ``speed_scales``.
    """

    result: Any
    state: SafetyState
    states: tuple[SafetyState, ...]
    singularity: tuple[SingularityStatus | None, ...]
    speed_scales: tuple[float, ...]
    needed_scales: tuple[float, ...]
    limiting_arm: int | None
    tool_speed: tuple[float, ...]
    twist_mismatch_before: float
    ramp: float
    time: float
    command_scale: float = 1.0

    @classmethod
    def deferred(cls, result: Any, time: float, values: list[float], jacobians: Sequence[np.ndarray], measure: str,
                 joint: bool) -> SafeCellStep:
        """A step in which every arm was NORMAL and within the speed cap, its fields but two built on access.

        Args:
            result: as the attribute.
            time: as the attribute.
            values: ``n + 1`` floats (kept): per arm the top tool-point speed (``tool_speed``), then the
                residual before the filters (no arm's rates were scaled: every factor is 1).
            jacobians: per arm, the ``(6, nv)`` wrist Jacobian the singularity monitor proved NORMAL (kept):
                each arm's status is :meth:`SingularityStatus.deferred` of it.
            measure: the monitor's measure.
            joint: whether the cell was in joint mode (else ``twist_mismatch_before`` is NaN).
        """
        step = _NEW(cls)
        _SET(step, "__dict__", {"result": result, "time": time, "_deferred": (values, jacobians, measure, joint)})
        return step

    def __getattr__(self, name: str) -> Any:
        # only the fields a deferred step (see deferred) builds on first access reach here
        d = self.__dict__
        src = d.get("_deferred")
        if src is None or name not in _DEFERRED_FIELDS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        values, jacs, measure, joint = src
        n = len(jacs)
        d.update(state=SafetyState.NORMAL, states=(SafetyState.NORMAL,) * n,
                 singularity=tuple([SingularityStatus.deferred(j, measure) for j in jacs]),
                 speed_scales=(1.0,) * n, needed_scales=(1.0,) * n, limiting_arm=None, tool_speed=tuple(values[:n]),
                 twist_mismatch_before=values[n] if joint else float("nan"), ramp=1.0, command_scale=1.0)
        d.pop("_deferred", None)
        return d[name]


_DEFERRED_FIELDS = frozenset(("state", "states", "singularity", "speed_scales", "needed_scales", "limiting_arm",
                              "tool_speed", "twist_mismatch_before", "ramp", "command_scale"))
_NEW = object.__new__
_SET = object.__setattr__


class ArmTask:
    """One arm's task at a step's kinematics, kept for the task error of the rates after the safety layer.

    The wrist task of :meth:`qprate.Arm.task` for the MRF twist ``row`` in ``coords`` axes,
    ``J = blockdiag(k_R_W, k_R_W) J_World`` and (Eq. 1, ``docs/equations.md``) the target
    ``X = (v_M + p x w_M, w_M)`` with ``p = k_R_W r`` from the wrist origin to the MRF origin,
    held as the copies it is built from and evaluated on request.

    Args:
        arm: the updated arm (read only for what ``jac``, ``r`` and ``rot`` do not give).
        row: ``(6,)`` commanded MRF twist in ``coords`` axes [m/s, rad/s] (copied).
        coords: its axes.
        jac: the arm's ``(6, nv)`` wrist Jacobian in World axes at this update (kept, not copied;
            default :attr:`qprate.Arm.world_jacobian`).
        r: ``(3,)`` wrist origin to MRF origin in World axes [m] (kept; default :attr:`qprate.Arm.mrf_lever`).
        copy: copy ``row`` (False: the caller hands over a float64 array it no longer changes).
        rot: ``k_R_World`` of ``coords`` at this update (kept; default :meth:`qprate.Arm.rotation_to`).
    """

    __slots__ = ("_jac", "_r", "_rot", "_row")

    def __init__(self, arm: Any, row: np.ndarray, coords: str, jac: np.ndarray | None = None,
                 r: np.ndarray | None = None, *, copy: bool = True, rot: np.ndarray | None = None) -> None:
        # jac, r and the rotation are arrays the arm never changes afterwards (its per-update values)
        self._jac = arm.world_jacobian if jac is None else jac
        self._rot = arm.rotation_to(coords) if rot is None else rot
        self._r = arm.mrf_lever if r is None else r
        self._row = np.array(row, dtype=float) if copy else row

    def error(self, qdot: np.ndarray) -> float:
        """``|J qdot - X|`` [mixed m/s, rad/s] for ``(nv,)`` rates [rad/s]."""
        tw = self._jac @ qdot
        rot, row = self._rot, self._row
        res = np.empty(6)
        res[:3] = rot @ tw[:3] - row[:3]
        res[3:] = rot @ tw[3:] - row[3:]
        res[:3] -= cross3(rot @ self._r, row[3:], np.empty(3))
        return float(np.sqrt(res @ res))


class ArmTasks(Sequence):
    """Per arm, the :class:`ArmTask` of a step, each built on first access from the step's kept arrays.

    Args:
        command: the step's command, ``(6,)`` (one twist for every arm) or ``(n, 6)`` [m/s, rad/s]
            (kept: a float64 array nobody changes afterwards).
        coords: its axes.
        jacobians, levers, rotations: per arm, :attr:`qprate.Arm.world_jacobian`,
            :attr:`qprate.Arm.mrf_lever` and ``rotation_to(coords)`` of this update (kept).
    """

    __slots__ = ("_src",)

    def __init__(self, command: np.ndarray, coords: str, jacobians: Sequence[np.ndarray],
                 levers: Sequence[np.ndarray], rotations: Sequence[np.ndarray]) -> None:
        self._src = (command, coords, jacobians, levers, rotations)

    def __len__(self) -> int:
        return len(self._src[2])

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return tuple(self[k] for k in range(len(self))[i])
        i = range(len(self))[i]
        x, coords, jacs, levers, rots = self._src
        row = x if x.ndim == 1 else x[i]
        return ArmTask(None, row, coords, jacs[i], levers[i], copy=False, rot=rots[i])


class SafeSolutions(Sequence):
    """Per arm, the resolver's :class:`RateSolution` after the safety layer, built on first access.

    Arm ``i``'s report is the controller's (``solutions[i]``) with the committed rates, the
    scaling times the safety layer's factor (0 for a held arm at rest) and the task error of
    those rates (:class:`ArmTask`).
    """

    __slots__ = ("_built", "_rows", "_src")

    def __init__(self, solutions: Sequence[RateSolution], qdot: Sequence[np.ndarray], factors: Sequence[float],
                 replaced: Sequence[bool], tasks: Sequence[ArmTask]) -> None:
        self._rows = tuple(zip(qdot, factors, replaced, tasks, strict=True))
        self._src = None
        self._built: list[Any] = [solutions] * len(self._rows)

    @classmethod
    def deferred(cls, solutions: Sequence[RateSolution], qdot: Sequence[np.ndarray], values: list[float],
                 kept: tuple[np.ndarray, ...], command: np.ndarray, coords: str,
                 jacobians: Sequence[np.ndarray]) -> SafeSolutions:
        """The solutions of a step :meth:`SafeCellStep.deferred` records, everything kept and read on access.

        Args:
            solutions: the controller's solutions.
            qdot: per arm, the committed rates.
            values: the step's values (:meth:`SafeCellStep.deferred`): every factor is 1, no arm was held.
            kept: per arm :attr:`qprate.Arm.mrf_lever`, then per arm ``rotation_to(coords)``, of this update.
            command: the command, ``(6,)`` or ``(n, 6)`` (kept), in ``coords`` axes.
            coords: its axes.
            jacobians: per arm :attr:`qprate.Arm.world_jacobian` of this update.
        """
        out = _NEW(cls)
        out._rows = None
        out._src = (qdot, values, kept, command, coords, jacobians)
        out._built = [solutions] * len(jacobians)
        return out

    def __len__(self) -> int:
        return len(self._built)

    def _get(self, i: int) -> RateSolution:
        sol = self._built[i]
        if isinstance(sol, RateSolution):
            return sol
        rows = self._rows
        if rows is None:
            qdot, _values, kept, command, coords, jacs = self._src
            n = len(jacs)
            tasks = ArmTasks(command, coords, jacs, kept[:n], kept[n:])
            rows = self._rows = tuple(zip(qdot, (1.0,) * n, (False,) * n, tasks, strict=True))
        base = sol[i]
        qd, f, rep, task = rows[i]
        scaling = 0.0 if rep and not np.any(qd) else base.scaling * f
        out = dataclasses.replace(base, qdot=qd, scaling=scaling, task_error=task.error(qd))
        self._built[i] = out
        return out

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return tuple(self._get(k) for k in range(len(self._built))[i])
        return self._get(range(len(self._built))[i])

    def __repr__(self) -> str:
        return f"SafeSolutions({list(self)!r})"
