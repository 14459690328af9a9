"""The dual-arm beam cell on the operator page: a cell task script run in real time, the operator's twist added.

:class:`CellRig` runs a cell task script (``--task beam_insertion``; :mod:`qprate.tasks.cell`)
exactly as ``qprate demo`` does -- the :class:`~qprate.tasks.cell.BeamInsertion` phases through
the phase machine, the :class:`~qprate.multiarm.plant_loop.BeamCellLoop` (one shared MRF on
the beam, per-arm FMA, load balancing) behind the cell's safety layer
(:class:`~qprate.safety.SafeCellController`) -- but one control step per call of
:meth:`CellRig.step`, at the session's scheduled times (``docs/operator.md``, "The beam cell").

**The operator's twist.** Every phase hands the loop its shared command ``shared(t, cell)``
(position: the minimum-jerk path with pose feedback; vision: the wrist camera's servo;
force: zero twist, the insertion force does the work; ``qprate/tasks/cell_phases.py``). The
script's own joystick (the approach phase's scripted lift) is removed, and the operator's two
sources -- the rate stick ``"joystick"`` and the pose gizmo ``"gizmo"`` of
:func:`~qprate.operator.rigs.operator_sources`, evaluated on the left arm, whose MRF is the
shared MRF -- are added to the shared command, as the scripted stick is added in
:func:`~qprate.tasks.cell_phases.position_phase`. In separate mode (after a release) the
twist is added to every arm's own MRF twist. The phase's goal is not changed, so once the
operator lets go the phase still reaches it (shared control). The switch ``"task"`` turns the
phases' own command off (the phases keep running and may time out).

**After the phases.** When the last phase has ended (or one failed, which ends a cell task),
the cell holds the MRF pose it has then (:func:`~qprate.multiarm.plant_loop.hold`, gain
:data:`HOLD_GAIN`; separate mode: every arm its own pose), and the operator's twist still adds;
the status shows how the phases ended. The loop's per-step log is then reused from its first
row whenever it is full.

**Threads.** The phases are plain loops that call the task's ``step`` once per control
period, so they run on a task thread of their own that takes turns with the caller: a call of
:meth:`CellRig.step` lets the task thread run one control step and the phase logic after it,
up to its next ``step``, and waits for it; the two never run at the same time, and the task
thread builds, renders and closes its cameras itself.

**Resolver mode.** The cell controller's resolvers are fixed when the loop starts, so
:meth:`CellRig.set_mode` to the other mode starts the task again from its beginning in that
mode (the task script's ``resolver`` is the first mode).

Frames: World = CRF; the MRF on the beam (``qprate/multiarm/beam_insertion.py``); units SI.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..errors import UnknownSourceError
from ..multiarm.beam_insertion import ARM_NAMES, ASSEMBLED, MRF_POINTS
from ..multiarm.beam_scene import BEAM_MASS
from ..multiarm.load_balance import weight_wrench
from ..multiarm.plant_loop import SeparateMotion, hold
from ..sources import ForceReflection
from ..sources.base import change_coords
from ..sources.reflection import HAND_CONTROLLER_HOME
from ..tasks.cell import BeamInsertion
from ..tasks.cell_script import BeamTask, PhaseSpec, load_beam_task
from .controls import check_mode, check_switch
from .rigs import (
    DEFAULT_DEADBAND,
    DEFAULT_TIMEOUT,
    ArmFrames,
    ArmStatus,
    RigReport,
    operator_sources,
    set_operator_gains,
)

#: Pose gain of the hold after the phases [1/s].
HOLD_GAIN = 2.0
#: Where a browser's camera starts for the cell, ``(position, look_at)`` in World [m].
CELL_VIEW = ((2.3, -1.1, 1.3), (0.8, 0.4, 0.3))
#: The cell's switchable sources: the phases' own command and the operator's two.
CELL_SOURCES = ("task", "joystick", "gizmo")


class _Stop(BaseException):
    """Ends the task thread from inside its ``step`` (passes any ``except Exception`` of a phase)."""


class _Turns:
    """Two threads taking turns: the caller's :meth:`run_turn` lets the task thread run until its next :meth:`wait`."""

    def __init__(self) -> None:
        self._go = threading.Semaphore(0)
        self._done = threading.Semaphore(0)
        self.closing = False

    def wait(self) -> None:
        """Task thread: hand the turn back, wait for the next one (raises :class:`_Stop` when closing)."""
        self._done.release()
        self._go.acquire()
        if self.closing:
            raise _Stop

    def finished(self) -> None:
        """Task thread: it ends; hand the turn back for good."""
        self._done.release()

    def run_turn(self) -> None:
        """Caller: let the task thread run one turn, and wait for it."""
        self._go.release()
        self._done.acquire()

    def first(self) -> None:
        """Caller: wait for the task thread's first hand-back (it has started, or ended)."""
        self._done.acquire()


class _OperatedTask(BeamInsertion):
    """A :class:`BeamInsertion` whose every control step waits for its turn and runs the operated command.

    Args:
        task: the task script.
        turn: ``turn(k_phase, spec, vision_err)`` waits for the step's turn and returns the
            wrapper that adds the operator's twist to a shared command.
        rate: ``(6,)`` the operator's twist of the step, World axes (logged as the task's joystick).
        kwargs: as :class:`BeamInsertion`.
    """

    def __init__(self, task: BeamTask, turn: Callable[..., Callable[[Any], Any]], rate: np.ndarray,
                 **kwargs: Any) -> None:
        self._turn = turn
        self._rate = rate
        super().__init__(task, **kwargs)

    def step(self, shared: Callable[[float, Any], np.ndarray], k_phase: int, spec: PhaseSpec,
             vision_err: tuple[float, float] | None = None, joystick: np.ndarray | None = None) -> None:
        """One control period at the rig's turn, with the operator's twist added to ``shared`` (module doc)."""
        operated = self._turn(k_phase, spec, vision_err)
        super().step(operated(shared), k_phase, spec, vision_err, joystick=self._rate)


def operator_task(task: BeamTask) -> BeamTask:
    """``task`` without its scripted joysticks (the operator's stick replaces them)."""
    for spec in task.phases:
        if spec.joystick is not None:
            task = task.with_phase(spec.name, joystick=None)
        if any(g is not None and g.joystick is not None for g in spec.goals):
            goals = tuple(None if g is None else dataclasses.replace(g, joystick=None) for g in spec.goals)
            task = task.with_phase(spec.name, goals=goals)
    return task


class CellRig:
    """The dual-arm beam cell of a cell task script, driven in real time (module doc).

    Args:
        source: a shipped cell task script's name (``"beam_insertion"``) or the path of one.
        timeout: watchdog of the operator's sources [s].
        deadband: dead band of the operator's stick [device units].

    Raises:
        TaskScriptError: the file (named field), e.g. a missing reference image.
        PlantError: a start pose out of reach.
    """

    kind = "cell"

    def __init__(self, source: str | Path, *, timeout: float = DEFAULT_TIMEOUT,
                 deadband: float = DEFAULT_DEADBAND) -> None:
        from ..resources import task_file

        task = operator_task(load_beam_task(task_file(source)))
        self.name = task.name
        self.view = CELL_VIEW
        self.joystick, self.gizmo = operator_sources(timeout, deadband)
        self.reflection = ForceReflection(gains=1.0)
        self.task_on = True
        self._launch(task)

    def _launch(self, task: BeamTask) -> None:
        """Start ``task`` from its beginning on a new task thread (the operator's sources are kept)."""
        self.task_script = task
        self.mode = task.resolver
        self.t = 0.0
        self._rate = np.zeros(6)  # the operator's twist of the step, World = CRF axes [m/s, rad/s]
        self._cmd1 = np.zeros(6)
        self._cmd2 = np.zeros((2, 6))
        self._statuses = {"task": "starting", "joystick": "no_input", "gizmo": "no_input"}
        self._phase: tuple[int, PhaseSpec] | None = None
        self._vision_err: tuple[float, float] | None = None
        self._target: pin.SE3 | None = None
        self._ended: str | None = None  # how the phases ended (None while they run)
        self._error: BaseException | None = None
        self._held = False
        self._turns = _Turns()
        self._thread = threading.Thread(target=self._main, args=(task,), name="qprate-operator-cell", daemon=True)
        self._thread.start()
        self._turns.first()
        if self._error is not None:
            self._thread.join(timeout=5.0)
            raise self._error
        run = self.run
        self.plant = run.plant
        self.arms = run.arms
        self.arm = run.arms[0]
        self.dt = float(run.dt)
        self.loop = run.loop

    # ------------------------------------------------------------------ the task thread
    def _main(self, task: BeamTask) -> None:
        try:
            try:
                self.run = _OperatedTask(task, self._turn, self._rate, safety=True)
            except Exception as exc:  # the caller re-raises it
                self._error = exc
                return
            try:
                report = self.run.run()
                self._ended = report.reason
            except _Stop:
                raise
            except Exception as exc:  # a phase raised: the cell holds where it is
                self._ended = f"task stopped by an error: {exc}"
            self._hold()
        except _Stop:
            pass
        except Exception as exc:  # the hold itself failed: the rig stops stepping
            self._error = exc
        finally:
            self._turns.finished()

    def _turn(self, k_phase: int, spec: PhaseSpec, vision_err: tuple[float, float] | None) -> Callable[[Any], Any]:
        """Task thread, at every phase step: note the phase, wait for the turn, return the operated command."""
        self._phase = (k_phase, spec)
        self._vision_err = vision_err
        if spec.kind == "position" and spec.motion == "joint":
            self._target = spec.goal
        elif spec.kind == "force":
            self._target = ASSEMBLED * MRF_POINTS["mid"]
        else:
            self._target = None
        n = len(self.task_script.phases)
        self._statuses["task"] = f"phase {k_phase + 1}/{n} {spec.name} ({spec.kind})"
        self._turns.wait()
        return self._operated

    def _hold(self) -> None:
        """Task thread, after the phases: hold the MRF pose (module doc), the operator's twist added."""
        loop = self.run.loop
        self._phase = None
        self._vision_err = None
        self._held = True
        if loop.mode == "joint":
            pose = loop.cell.world_T_mrf()
            motion: Any = hold(pose, HOLD_GAIN)
            self._target = pose
        else:
            poses = [a.world_T_mrf for a in self.run.arms]
            motion = SeparateMotion(poses, poses, self.run.plant.time, 1.0, HOLD_GAIN)
            self._target = None
        self._statuses["task"] = "holding (phases ended)"
        log = loop.log
        operated = self._operated(motion)
        while True:
            self._turns.wait()
            if log.count >= log.time.shape[0]:
                log.count = 0  # the log's rows are reused from the first (module doc)
            loop.step(operated)

    def _operated(self, shared: Callable[[float, Any], np.ndarray]) -> Callable[[float, Any], np.ndarray]:
        """``shared`` plus the operator's twist (module doc), evaluated at the session's step time."""

        def command(t: float, cell: Any) -> np.ndarray:
            base = np.asarray(shared(t, cell))
            self._operator_twist()
            if base.ndim == 1:
                out = self._cmd1
                np.add(base if self.task_on else 0.0, self._rate, out=out)
            else:
                out = self._cmd2
                np.add(base if self.task_on else 0.0, self._rate[None, :], out=out)
            return out

        return command

    def _operator_twist(self) -> None:
        """The operator's two sources on the left arm at the session's time, into ``_rate`` (CRF axes)."""
        arm, t = self.arm, self.t
        self._rate[:] = 0.0
        for src in (self.joystick, self.gizmo):
            out = src.contribution(arm, t)
            self._statuses[src.name] = out.status
            if out.valid:
                self._rate += change_coords(arm, out.rate, out.coords, "crf")

    # ------------------------------------------------------------------ stepping
    def step(self, t: float) -> None:
        """One control period at time ``t`` on the session clock [s] (no-op once the task thread has ended)."""
        if not self._thread.is_alive():
            return
        self.t = float(t)
        self._turns.run_turn()

    def close(self) -> None:
        """End the task thread (it closes its cameras) and wait for it."""
        if self._thread.is_alive():
            self._turns.closing = True
            self._turns.run_turn()
            self._thread.join(timeout=5.0)

    # ------------------------------------------------------------------ settings
    @property
    def switchable(self) -> tuple[str, ...]:
        """The switchable sources (:data:`CELL_SOURCES`)."""
        return CELL_SOURCES

    def _source(self, name: str) -> Any:
        if name not in CELL_SOURCES:
            raise UnknownSourceError(f"no switchable source named {name!r}; sources: {', '.join(CELL_SOURCES)}")
        return None if name == "task" else (self.joystick if name == "joystick" else self.gizmo)

    def set_enabled(self, name: str, on: bool) -> None:
        """Switch ``"task"`` (the phases' own command), ``"joystick"`` or ``"gizmo"``."""
        src = self._source(name)
        on = check_switch(on, "source switch")
        if src is None:
            self.task_on = on
        else:
            src.enabled = on

    def is_enabled(self, name: str) -> bool:
        """Whether source ``name`` is switched on."""
        src = self._source(name)
        return self.task_on if src is None else bool(src.enabled)

    def set_gains(self, name: str, gains: np.ndarray) -> np.ndarray:
        """Replace an operator source's gains (:func:`~qprate.operator.rigs.set_operator_gains`); returns them."""
        return set_operator_gains(self.joystick, self.gizmo, name, gains)

    def set_mode(self, mode: str) -> None:
        """Switch the resolver mode: the task starts again from its beginning in ``mode`` (module doc).

        The operator's sources, their gains and the source switches are kept; the plant, the
        arms and the loop are new (the session re-reads the scene).

        Raises:
            InvalidParameterError: not a mode (nothing changed).
        """
        mode = check_mode(mode)
        if mode == self.mode:
            return
        self.close()
        self._launch(dataclasses.replace(self.task_script, resolver=mode))

    def halt(self) -> None:
        """Set the cell's halt latch: the next step holds both arms at their measured angles."""
        self.loop.safety.halt()

    def reset_halt(self) -> None:
        """Release the halt latch (both arms resume through the safety layer's ramp)."""
        self.loop.safety.reset_halt()

    @property
    def halted(self) -> bool:
        """Whether the cell's halt latch is set."""
        return bool(self.loop.safety.halted)

    # ------------------------------------------------------------------ reports
    @property
    def operator_rate(self) -> np.ndarray:
        """``(6,)`` the operator's twist of the last step, CRF = World axes [m/s, rad/s] (a copy)."""
        return self._rate.copy()

    def commanded(self) -> list[np.ndarray]:
        """Per arm (left, right), the ``(7,)`` commanded joint angles after the last step [rad] (copies)."""
        return [np.array(q, dtype=float) for q in self.loop.controller.q_cmd]

    @property
    def safety_scale(self) -> float:
        """The cell safety layer's factor on the last step's command: resume ramp times the common speed factor.

        0 when it held the arms; in separate mode the first arm's factor.
        """
        safe = self.loop.last_safety
        if safe is None or safe.result is None:
            return 0.0
        return float(safe.ramp * safe.speed_scales[0])

    def mrf_position(self) -> np.ndarray:
        """``(3,)`` the shared MRF origin in World, the mean over the arms' kinematics of the last step [m]."""
        return 0.5 * (self.arms[0].world_T_mrf.translation + self.arms[1].world_T_mrf.translation)

    def _row(self) -> int | None:
        n = self.loop.log.count
        return None if n == 0 else n - 1

    def _env_on_beam(self, row: int | None) -> np.ndarray:
        """``(6,)`` the environment's wrench on the beam, MRF axes about the MRF origin [N, N m] (zero when released).

        ``F_p - sum_i F_MRF,i``: what the arms must apply to carry the beam minus what they
        apply (``qprate/multiarm/plant_loop.py``, step 3).
        """
        loop = self.loop
        if row is None or loop.mode != "joint":
            return np.zeros(6)
        carry = weight_wrench(BEAM_MASS, loop.mrf_com, self.arms[0].world_T_mrf.rotation, np.zeros(6))
        return carry - loop.log.f_mrf[row].sum(axis=0)

    def _task_text(self) -> str:
        if self._error is not None:
            return f"stopped by an error: {self._error}"
        if self._ended is not None:
            return f"phases ended: {self._ended}; holding the MRF"
        if self._phase is None:
            return "starting"
        k, spec = self._phase
        return f"phase {k + 1}/{len(self.task_script.phases)} '{spec.name}' ({spec.kind}) running"

    def report(self) -> RigReport:
        """The state after the last step (the arms' kinematics of that step)."""
        loop, row = self.loop, self._row()
        safe = loop.last_safety
        res = None if safe is None else safe.result
        sols = () if res is None else res.solutions
        mrf = self.arms[0].world_T_mrf
        err = (math.nan, math.nan)
        if self._target is not None:
            dp = self._target.translation - mrf.translation
            err = (float(np.linalg.norm(dp)), float(np.linalg.norm(pin.log3(mrf.rotation.T @ self._target.rotation))))
        elif self._vision_err is not None:
            err = (float(self._vision_err[0]), float(self._vision_err[1]))
        lines = []
        for i, name in enumerate(ARM_NAMES):
            sol = sols[i] if len(sols) > i else None
            active = 0 if sol is None or sol.active_lower.size == 0 else int(
                np.sum(sol.active_lower | sol.active_upper))
            st = None if safe is None else safe.singularity[i]
            force = 0.0 if row is None else float(np.linalg.norm(loop.log.f_mrf[row, i, :3]))
            lines.append(ArmStatus(name, "NORMAL" if safe is None else safe.states[i].name,
                                   "n/a" if st is None else st.level.name,
                                   math.nan if sol is None else float(sol.sigma_min),
                                   1.0 if safe is None else float(safe.speed_scales[i]), force, active))
        env = self._env_on_beam(row)
        grip = self.reflection.gains * env
        tau = self.reflection.torques(HAND_CONTROLLER_HOME, env)
        levels = [a.singularity for a in lines if a.singularity != "n/a"]
        order = ("NORMAL", "DECELERATE", "HALT")
        statuses = dict(self._statuses)
        statuses["task"] = "off" if not self.task_on else statuses["task"]
        sigmas = [a.sigma_min for a in lines if not math.isnan(a.sigma_min)]
        return RigReport(
            time=self.t, plant_time=self.plant.time, pose_error=err, force=float(np.linalg.norm(env[:3])),
            sigma_min=min(sigmas) if sigmas else math.nan, active_bounds=sum(a.active_bounds for a in lines),
            statuses=statuses, enabled={n: self.is_enabled(n) for n in CELL_SOURCES},
            safety="NORMAL" if safe is None else safe.state.name,
            singularity=max(levels, key=order.index) if levels else "n/a", halted=self.halted, mode=self.mode,
            operator_rate=self._rate.copy(), reflection=grip, reflection_torques=tau,
            reflection_saturation=self.reflection.saturation, arms=tuple(lines), task=self._task_text())

    def frames(self) -> list[ArmFrames]:
        """Per arm: its view of the shared MRF, the CRF (World), the target (first arm), its F/T force (World)."""
        row = self._row()
        data = self.plant.data
        env = self._env_on_beam(row)
        out = []
        for i, (arm, sensor) in enumerate(zip(self.arms, self.run.scene.sensors, strict=True)):
            mrf = arm.world_T_mrf
            rot = mrf.rotation
            contact = np.zeros(3) if row is None else -self.loop.log.f_mrf[row, i, :3]
            target = None if i > 0 or self._target is None else np.array(self._target.homogeneous)
            reflected = rot @ (self.reflection.gains[:3] * env[:3]) if i == 0 else np.zeros(3)
            out.append(ArmFrames(np.array(mrf.homogeneous), np.array(arm.world_T_crf.homogeneous), target,
                                 data.site_xpos[sensor.site_id].copy(), rot @ contact, reflected))
        return out


__all__ = ["CELL_SOURCES", "CELL_VIEW", "HOLD_GAIN", "CellRig", "operator_task"]
