"""Cell task scripts: the dual-arm beam cell's phases, read by the one TOML loader and checked.

A cell task script (``problems/tasks/beam_insertion.toml``, ``problems/tasks/regrasp_beam.toml``;
format in ``problems/README.md``, "Beam insertion task") gives the beam's nominal start pose
``[start]``, the FMA gains ``[fma]``, the wrist-camera and video settings and an ordered list of
``[[phase]]`` tables, each of a phase kind the cell task type runs
(:mod:`qprate.tasks.cell_phases`, through :class:`~qprate.tasks.phases.PhaseMachine`):

* ``position`` (``motion = "joint"``): the shared MRF (at the top-face centre of the beam) along
  a minimum-jerk path to ``World_T_MRF`` = ``goal_position`` [m], ``goal_rpy_deg`` [deg], with
  pose feedback ``K_P = gains`` [1/s] and optionally a scripted operator joystick;
* ``position`` with ``motion = "separate"``: every arm's grasp frame to its own goal
  (:class:`ArmGoal`, relative to its grasp pose or in World);
* ``vision``: the named arm's beam end (or wrist camera) servoed to a stored reference image of
  a marker; with ``arm = "both"`` both beam ends at once, each seen by its own arm's camera;
* ``force``: a commanded insertion force [N] along ``direction`` (MRF axes) until the sensed
  insertion force passes ``threshold`` [N];
* ``release`` / ``grasp``: hand the beam's weight to its supports and open the welds / check the
  grasp, close the welds and take the weight back.

The file is read by :func:`qprate.toml_loader.read_toml` and its fields by the shared field
reader of :mod:`qprate.sim.scenario`; every problem raises :class:`~qprate.errors.TaskScriptError`
naming the field (dotted, e.g. ``"phase[2].gains"``) and what is allowed. The loader follows the
grasp state through the phases (grasped at the start), so a script that moves the beam jointly
(or runs a vision or force phase) while released, moves an arm separately while grasped,
releases twice or grasps twice fails at load time naming the field.

Frames: World = CRF; the beam frame B and the MRF points of :mod:`qprate.multiarm.beam_insertion`.
Units: [m], [rad] (``*_deg`` fields in the file: [deg]), [s], [N].
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..errors import TaskScriptError
from ..multiarm.beam_insertion import ARM_NAMES, default_task_path
from ..sim.scenario import _MISSING, _Table, _vector
from ..toml_loader import (
    DURATION_MAX,
    RATE_RANGE,
    SAMPLE_DT_RANGE,
    SEED_RANGE,
    STEPS_MAX,
    as_task_error,
    field_error,
    read_toml,
)
from .fma_fields import fma_gains_field, fma_table, force_differential_fields, force_gains_field
from .vision_fields import BOTH_ARMS, VisionEnd, vision_fields

_PIXELS = (1, 8192)  # image width and height [px]
LIMIT_MARGIN_MAX = 10.0  # [limits] margin_deg [deg]

#: Phase kinds of a cell task script (``kind`` field).
CELL_KINDS: tuple[str, ...] = ("position", "vision", "force", "release", "grasp")
#: Motions of a position phase (``motion`` field).
MOTIONS: tuple[str, ...] = ("joint", "separate")


# ---------------------------------------------------------------------------- the validated task
@dataclass(frozen=True)
class JoystickScript:
    """A scripted operator stick (rate mode, CRF = World axes) during a phase.

    Attributes:
        gains: ``(6,)`` ``K_HC`` [m/s, rad/s per unit deflection].
        segments: ``(duration [s], (6,) deflection)`` pairs from the phase start.
        dt: sample spacing of the trace [s].
        max_rate_change: slew limit [m/s^2, rad/s^2].
    """

    gains: tuple[float, ...]
    segments: tuple[tuple[float, tuple[float, ...]], ...]
    dt: float = 0.01
    max_rate_change: float = 1.0


@dataclass(frozen=True)
class ArmGoal:
    """One arm's goal in a separate-motion phase.

    Attributes:
        position: ``(3,)`` goal position [m]: in the arm's grasp-frame axes from its grasp
            pose (``frame = "grasp"``) or in World (``frame = "world"``).
        rpy: ``(3,)`` goal orientation ``Rz(yaw) Ry(pitch) Rx(roll)`` [rad], relative to the
            grasp pose's orientation (``"grasp"``) or World's (``"world"``).
        frame: ``"grasp"`` or ``"world"``.
        joystick: the arm's scripted operator stick during the phase, or None.
    """

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame: str = "grasp"
    joystick: JoystickScript | None = None

    def pose(self, world_T_grasp: pin.SE3) -> pin.SE3:
        """The goal ``World_T_MRF,i`` of the arm's grasp frame [SE3, m].

        Args:
            world_T_grasp: the arm's grasp pose (where its grasp frame let go of the beam) [SE3, m].
        """
        local = pin.SE3(pin.rpy.rpyToMatrix(*self.rpy), np.array(self.position))
        return world_T_grasp * local if self.frame == "grasp" else local


@dataclass(frozen=True)
class PhaseSpec:
    """One phase of a beam cell task (see the module doc and ``problems/README.md``).

    Attributes:
        name: label.
        kind: ``"position"``, ``"vision"``, ``"force"``, ``"release"`` or ``"grasp"``.
        timeout: the phase fails when not done after this long [s] (release: the welds must
            open within ``timeout - settle`` of the phase start, and ``settle`` follows; grasp:
            its fixed duration ``load + settle``).
        hold: the end condition must hold this long [s].
        position_tolerance / angle_tolerance: end condition of position and vision phases [m, rad].
        goal: position phase: ``World_T_MRF`` of the MRF at ``"mid"`` [SE3, m].
        duration: position phase: duration of the minimum-jerk path [s].
        gains: ``K_P`` (position) or ``K_V`` (vision), (6,) [1/s]; ``K_F`` (force) (6,) [m/(N s), 1/(N m s)].
        max_linear / max_angular: vision: bounds of the lens twist [m/s, rad/s]; force: caps of the
            speed of the common FMA correction (``max_speed``, ``max_angular_speed``; inf: none) [m/s, rad/s].
        margin: force: instead of ``gains``, the fraction of the contact loop's monotone bound at
            which the phase's gains are chosen from the servos' stiffness (``docs/stability.md``).
        differential: force: ``(6,)`` factor of the arms' differential FMA correction per MRF axis, in
            [0, 1] (:class:`~qprate.multiarm.fma_split.FmaSplit`), or None for the task's ``[fma] differential``
            (``"model"``: from the closed-chain loop model for this phase's gains, :mod:`qprate.tasks.cell_gains`).
        contact_margin: force: with ``differential = "contact"``, the fraction of the in-contact
            differential loop's stable bound ``beta`` is chosen at (``differential_margin``;
            :func:`~qprate.tasks.cell_gains.contact_differential`); None otherwise.
        joystick: position phase: the operator's scripted stick, or None.
        arm: vision phase: index of the arm whose camera and beam end are used.
        marker_id: vision phase: the ArUco id its detector looks for.
        beam_marker_id: vision phase: the ArUco id of the beam's own marker near the arm's end,
            seen with the node's marker: the beam end is then servoed to its stored pose
            relative to the node's marker (:mod:`qprate.tasks.cell_vision`); None: the wrist
            camera is servoed to the stored view.
        reference: vision phase: path of the stored reference image.
        ends: vision phase with ``arm = "both"``: per beam end (A, B) its :class:`VisionEnd`;
            the phase servoes both ends at once (:mod:`qprate.tasks.cell_vision`), and ``arm``,
            ``marker_id``, ``beam_marker_id``, ``reference`` repeat end A's. Empty: one arm's phase.
        force: force phase: commanded insertion force [N] along ``direction``.
        threshold: force phase: insertion force that ends the phase [N].
        direction: force phase: (3,) unit insertion direction in MRF axes.
        depth_tolerance: force phase: largest height of a beam end above its seat for "inserted" [m].
        motion: position phase: ``"joint"`` (the shared MRF to ``goal``) or ``"separate"``
            (every arm to its own goal in ``goals``).
        goals: separate position phase: per arm (order of ``ARM_NAMES``) its
            :class:`ArmGoal`, or None to hold the pose it has at the phase start.
        fma: position, release and grasp phases: whether FMA runs during the phase.
        fma_gains: position, release and grasp phases: ``(6,)`` FMA gains ``K_F`` of both arms
            during the phase [m/(N s), 1/(N m s)], or None for the task's (``[fma] gains``).
        unload: release: duration of the unloading ramp of the load scale, 1 to 0 [s].
        load: grasp: duration of the loading ramp, 0 to 1 [s].
        settle: release / grasp: time held after the welds open / after the ramp [s].
        force_tolerance: release: largest gravity-compensated F/T force of each arm at the
            end, i.e. its reading minus the tool's weight [N].
        drift_tolerance: release: largest motion of the (plant) beam from the weld opening
            to the end [m].
        max_distance / max_angle: grasp: the grasp check's tolerances [m, rad].
    """

    name: str
    kind: str
    timeout: float
    hold: float = 0.1
    position_tolerance: float = 1e-3
    angle_tolerance: float = np.deg2rad(0.5)
    goal: pin.SE3 | None = None
    duration: float = 2.0
    gains: tuple[float, ...] = (2.0,) * 6
    max_linear: float = 0.05
    max_angular: float = 0.3
    joystick: JoystickScript | None = None
    arm: int = 0
    marker_id: int = 1
    beam_marker_id: int | None = None
    reference: Path | None = None
    ends: tuple[VisionEnd, ...] = ()
    force: float = 0.0
    threshold: float = 0.0
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    depth_tolerance: float = 2e-3
    motion: str = "joint"
    goals: tuple[ArmGoal | None, ...] = ()
    fma: bool = True
    fma_gains: tuple[float, ...] | None = None
    unload: float = 0.5
    load: float = 0.5
    settle: float = 0.2
    force_tolerance: float = 2.0
    drift_tolerance: float = 1e-3
    max_distance: float = 2e-3
    max_angle: float = np.deg2rad(1.0)
    differential: tuple[float, ...] | None = None
    margin: float | None = None
    contact_margin: float | None = None


@dataclass(frozen=True)
class BeamTask:
    """A beam-insertion task script (``problems/README.md``, "Beam insertion task").

    Attributes:
        name: label.
        resolver: ``"qp"`` or ``"reference"``.
        control_rate: [Hz].
        start: nominal start ``World_T_B`` of the beam [SE3, m].
        perturbation: bounds ``(position [m], angle [rad])`` of the seeded start offset.
        seed: seed of the start offset.
        fma_gains: ``(6,)`` FMA gains ``K_F`` of both arms [m/(N s), 1/(N m s)] (``[fma] gains``), or
            ``()`` when they come from ``fma_margin``.
        camera_size: wrist-camera images ``(width, height)`` [px].
        camera_every: control steps per wrist-camera image.
        video_size: scene-camera frames ``(width, height)`` [px].
        video_fps: frames per simulated second [1/s].
        phases: the sequence.
        fma_differential: ``(6,)`` factor ``beta`` of the arms' differential FMA correction per MRF axis
            in every joint-mode phase, in [0, 1] (``[fma] differential``;
            :class:`~qprate.multiarm.fma_split.FmaSplit`; a force phase names its own), or None: per phase
            from the closed-chain loop model at :attr:`differential_margin` (``[fma] differential = "model"``).
        fma_margin: instead of ``fma_gains``, the fraction of the contact loop's monotone bound at
            which every phase's FMA gains are chosen from the servos' stiffness at its start
            (``[fma] margin``; ``docs/stability.md``, "The free phases' gains"), or None.
        fma_differential_margin: the fraction of the closed-chain loop's monotone bound ``beta`` is
            chosen at (``[fma] differential_margin``; None: ``fma_margin``).
        joint_limit_margin: how far inside every joint's position limits the controllers keep the
            commanded angles [rad] (``[limits] margin_deg``; :func:`qprate.load_arm`'s
            ``limit_margin``); the run's records measure against the model's own limits. 0: none.

    Raises:
        TaskScriptError: ``fma_gains`` and ``fma_margin`` both given or both missing, or a model
            ``fma_differential`` without a margin (field ``"fma.*"``).
    """

    name: str
    resolver: str
    control_rate: float
    start: pin.SE3
    perturbation: tuple[float, float]
    seed: int
    fma_gains: tuple[float, ...]
    camera_size: tuple[int, int]
    camera_every: int
    video_size: tuple[int, int]
    video_fps: float
    phases: tuple[PhaseSpec, ...]
    fma_differential: tuple[float, ...] | None = (1.0,) * 6
    fma_margin: float | None = None
    fma_differential_margin: float | None = None
    joint_limit_margin: float = 0.0

    def __post_init__(self) -> None:
        if bool(self.fma_gains) == (self.fma_margin is not None):
            raise field_error("fma.margin" if self.fma_margin is not None else "fma.gains",
                              "give either [fma] gains (K_F, 6 numbers) or [fma] margin (the fraction of the contact "
                              "loop's monotone bound, in (0, 1]; docs/stability.md), not both"
                              if self.fma_margin is not None else "or [fma] margin is required")
        if self.fma_differential is None and self.differential_margin is None:
            raise field_error("fma.differential", "= 'model' needs a margin: give [fma] margin or "
                                                  "[fma] differential_margin (in (0, 1])")

    @property
    def differential_margin(self) -> float | None:
        """The closed-chain loop's margin for a model ``beta``: ``fma_differential_margin``, else ``fma_margin``."""
        return self.fma_margin if self.fma_differential_margin is None else self.fma_differential_margin

    def with_phase(self, name: str, **changes: Any) -> BeamTask:
        """A copy with phase ``name``'s fields replaced (e.g. an unreachable threshold)."""
        names = [p.name for p in self.phases]
        if name not in names:
            raise TaskScriptError(f"no phase named {name!r}; phases: {names}", "phase")
        phases = tuple(dataclasses.replace(p, **changes) if p.name == name else p for p in self.phases)
        return dataclasses.replace(self, phases=phases)


    @property
    def duration(self) -> float:
        """Upper bound of the simulated time: the sum of the phase timeouts [s]."""
        return float(sum(p.timeout for p in self.phases))


def cell_kind(spec: PhaseSpec) -> str:
    """The phase-machine kind of a phase: its ``kind``, or ``"separate"`` for a separate-motion position phase."""
    return "separate" if spec.kind == "position" and spec.motion == "separate" else spec.kind


# ---------------------------------------------------------------------------- the loader
def load_beam_task(path: str | Path | None = None) -> BeamTask:
    """Read and check a beam cell task script (TOML; format in ``problems/README.md``).

    Args:
        path: the file (default :func:`~qprate.multiarm.beam_insertion.default_task_path`).
            Reference image paths are relative to the file's folder.

    Raises:
        TaskScriptError: unreadable file or TOML, or a missing, mistyped, out-of-range or unknown
            field (its ``field`` attribute names it, dotted, e.g. ``"phase[2].gains"``).
    """
    path = default_task_path() if path is None else Path(path)
    data = read_toml(path, TaskScriptError, "task script")
    with as_task_error():
        return parse_beam_task(data, default_name=path.stem, base_dir=path.parent)


def parse_beam_task(data: Mapping[str, Any], default_name: str = "task",
                    base_dir: str | Path | None = None) -> BeamTask:
    """Check a beam cell task script given as a parsed TOML mapping (see :func:`load_beam_task`).

    Args:
        data: the parsed document.
        default_name: the task's name when the document has none.
        base_dir: folder that reference image paths are relative to (default: the working folder).

    Raises:
        TaskScriptError: any invalid field, named in the error.
    """
    folder = Path.cwd() if base_dir is None else Path(base_dir)
    with as_task_error():
        top = _Table(data, "")
        name = top.string("name", default_name)
        top.string("description", "")
        resolver = top.string("resolver", "qp", ("qp", "reference"))
        rate = top.number("control_rate", 500.0, minimum=RATE_RANGE[0], maximum=RATE_RANGE[1])
        seed = top.integer("seed", 0, SEED_RANGE)
        start = top.table("start", True)
        assert start is not None
        start_pose = _pose(start, "beam_position", "beam_rpy_deg")
        perturbation = (start.number("perturbation_position", 0.0, nonnegative=True),
                        float(np.deg2rad(start.number("perturbation_angle_deg", 0.0, nonnegative=True))))
        start.finish()
        fma = top.table("fma", False) or _Table({}, "fma")
        fma_gains, fma_margin, fma_differential, fma_differential_margin = fma_table(fma)
        fma.finish()
        cam = top.table("camera", False) or _Table({}, "camera")
        cam_size = (cam.integer("width", 640, _PIXELS), cam.integer("height", 480, _PIXELS))
        cam_every = cam.integer("every", 50, (1, STEPS_MAX))
        cam.finish()
        vid = top.table("video", False) or _Table({}, "video")
        vid_size = (vid.integer("width", 320, _PIXELS), vid.integer("height", 240, _PIXELS))
        vid_fps = vid.number("fps", 10.0, positive=True, maximum=1000.0)
        vid.finish()
        limits = top.table("limits", False) or _Table({}, "limits")
        limit_margin = float(np.deg2rad(limits.number("margin_deg", 0.0, nonnegative=True, maximum=LIMIT_MARGIN_MAX)))
        limits.finish()
        raw_phases = top.raw("phase", True)
        if not isinstance(raw_phases, list) or not raw_phases:
            raise field_error("phase", "must be a non-empty array of tables ([[phase]]); a task needs at least "
                                       "one phase")
        phases = [_phase(p, f"phase[{k}]", folder) for k, p in enumerate(raw_phases)]
        names = [p.name for p in phases]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise field_error("phase", f"has phase names that repeat ({dup[0]!r}); names must be distinct")
        _check_grasp_sequence(phases)
        total = sum(p.timeout for p in phases)
        if total > DURATION_MAX or total * rate > STEPS_MAX:
            raise field_error("phase", f"timeouts add up to {total:g} s ({total * rate:.4g} control steps at "
                                       f"{rate:g} Hz); at most {DURATION_MAX:g} s and {STEPS_MAX} steps are allowed")
        top.finish()
    return BeamTask(name, resolver, rate, start_pose, perturbation, seed, fma_gains, cam_size, cam_every,
                    vid_size, vid_fps, tuple(phases), fma_differential, fma_margin, fma_differential_margin,
                    limit_margin)


def _tuple(values: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def _pose(t: _Table, pos_key: str, rpy_key: str) -> pin.SE3:
    pos = t.vector(pos_key, 3)
    rpy = np.deg2rad(t.vector(rpy_key, 3))
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(pos))


def _joystick(value: Any, where: str) -> JoystickScript:
    t = _Table(value, where)
    gains = _tuple(t.vector("gains", 6, scalar_ok=True))
    raw = t.raw("segments", True)
    if not isinstance(raw, list) or not raw:
        raise field_error(f"{where}.segments", "must be a non-empty list of [duration [s], [6 deflections]]")
    segments = []
    for k, seg in enumerate(raw):
        name = f"{where}.segments[{k}]"
        if not (isinstance(seg, list) and len(seg) == 2 and isinstance(seg[0], (int, float))
                and not isinstance(seg[0], bool)):
            raise field_error(name, f"must be [duration [s], [6 deflections]]; got {seg!r}")
        defl = _tuple(_vector(seg[1], 6, name))
        if not 0 < seg[0] <= DURATION_MAX:
            raise field_error(name, f"has duration {seg[0]}; it must be > 0 and <= {DURATION_MAX:g} [s]")
        segments.append((float(seg[0]), defl))
    dt = t.number("dt", 0.01, minimum=SAMPLE_DT_RANGE[0], maximum=SAMPLE_DT_RANGE[1])
    total = sum(d for d, _ in segments)
    if total > DURATION_MAX or total / dt > STEPS_MAX:
        raise field_error(f"{where}.segments", f"last {total:g} s at dt = {dt:g} s; at most {DURATION_MAX:g} s and "
                                               f"{STEPS_MAX} samples are allowed")
    script = JoystickScript(gains, tuple(segments), dt, t.number("max_rate_change", 1.0, positive=True))
    t.finish()
    return script


def _check_grasp_sequence(phases: Sequence[PhaseSpec]) -> None:
    """Follow the grasp state (grasped at the start) through the phases; raise on an impossible step."""
    grasped, since = True, "the start"
    for k, p in enumerate(phases):
        where = f"phase[{k}]"
        state = "grasped" if grasped else f"released (by phase {since!r})"
        if p.kind == "release" and not grasped:
            raise field_error(where + ".kind", f"= 'release': phase {p.name!r} releases the beam, but it is "
                                               f"already {state}")
        if p.kind == "grasp" and grasped:
            raise field_error(where + ".kind", f"= 'grasp': phase {p.name!r} grasps the beam, but it is already "
                                               f"grasped (since {since}); release it first")
        if p.kind in ("vision", "force") and not grasped:
            raise field_error(where + ".kind", f"= {p.kind!r}: a {p.kind} phase moves the grasped beam, but the "
                                               f"beam is {state}; add a grasp phase before {p.name!r}")
        if p.kind == "position" and p.motion == "joint" and not grasped:
            raise field_error(where + ".motion", f"= 'joint': phase {p.name!r} moves the beam jointly, but it "
                                                 f"is {state}; add a grasp phase or use motion = 'separate'")
        if p.kind == "position" and p.motion == "separate" and grasped:
            raise field_error(where + ".motion", f"= 'separate': phase {p.name!r} moves the arms separately, "
                                                 f"but they hold the beam (grasped since {since}); add a release "
                                                 "phase first")
        if p.kind in ("release", "grasp"):
            grasped, since = p.kind == "grasp", p.name


def _arm_goals(value: Any, where: str) -> tuple[ArmGoal | None, ...]:
    if not isinstance(value, Mapping):
        raise field_error(where, f"must be a table of arms ({', '.join(ARM_NAMES)})")
    for arm in value:
        if arm not in ARM_NAMES:
            raise field_error(f"{where}.{arm}", f"names unknown arm {arm!r}; arms are {', '.join(ARM_NAMES)}")
    if not value:
        raise field_error(where, f"needs a goal for at least one arm ({', '.join(ARM_NAMES)})")
    goals: list[ArmGoal | None] = []
    for arm in ARM_NAMES:
        if arm not in value:
            goals.append(None)
            continue
        name = f"{where}.{arm}"
        if not isinstance(value[arm], Mapping):
            raise field_error(name, "must be a table (position, rpy_deg, frame, joystick)")
        g = _Table(value[arm], name)
        frame = g.string("frame", "grasp", ("grasp", "world"))
        default: Any = (0.0, 0.0, 0.0) if frame == "grasp" else _MISSING
        position = _tuple(g.vector("position", 3, default))
        rpy = _tuple(np.deg2rad(g.vector("rpy_deg", 3, default)))
        raw = g.raw("joystick", False)
        joy = None if raw is _MISSING else _joystick(raw, name + ".joystick")
        g.finish()
        goals.append(ArmGoal(position, rpy, frame, joy))  # type: ignore[arg-type]
    return tuple(goals)


def _optional(value: float | None) -> float:
    return math.inf if value is None else float(value)


def _position_phase(t: _Table, where: str, common: dict[str, Any]) -> PhaseSpec:
    motion = t.string("motion", "joint", MOTIONS)
    path = {"duration": t.number("duration", positive=True, maximum=DURATION_MAX),
            "gains": _tuple(t.vector("gains", 6, scalar_ok=True)),
            "position_tolerance": t.number("position_tolerance", positive=True),
            "angle_tolerance": float(np.deg2rad(t.number("angle_tolerance_deg", positive=True))),
            "fma": t.boolean("fma", True), "fma_gains": fma_gains_field(t)}
    if motion == "joint":
        if "goals" in t.data:
            raise field_error(where + ".goals", "gives per-arm goals, which are for motion = 'separate'; a joint "
                                                "phase moves the shared MRF to goal_position / goal_rpy_deg")
        raw = t.raw("joystick", False)
        return PhaseSpec(**common, **path, goal=_pose(t, "goal_position", "goal_rpy_deg"),
                         joystick=None if raw is _MISSING else _joystick(raw, f"{where}.joystick"))
    for key, hint in (("goal_position", "goals.<arm>.position"), ("goal_rpy_deg", "goals.<arm>.rpy_deg"),
                      ("joystick", "goals.<arm>.joystick")):
        if key in t.data:
            raise field_error(f"{where}.{key}", f"is not allowed: a separate phase has one goal per arm; use {hint}")
    return PhaseSpec(**common, **path, motion="separate", goals=_arm_goals(t.raw("goals", True), where + ".goals"))


def _action_phase(t: _Table, where: str, name: str, kind: str) -> PhaseSpec:
    for key in ("timeout", "hold") if kind == "grasp" else ("hold",):
        if key in t.data:
            lasts = "load + settle" if kind == "grasp" else "until the welds open, then settle"
            raise field_error(f"{where}.{key}", f"is not allowed: a {kind} phase has no {key}; it lasts {lasts} "
                                                "seconds")
    fma = t.boolean("fma", True)
    fma_gains = fma_gains_field(t)
    gains = _tuple(t.vector("gains", 6, [2.0] * 6, scalar_ok=True))
    ramp_key = "unload" if kind == "release" else "load"
    ramp = t.number(ramp_key, 0.5, nonnegative=True, maximum=DURATION_MAX)
    if ramp > 0.0 and not fma:
        raise field_error(f"{where}.{ramp_key}", f"must be 0 with fma = false: the load transfer needs FMA; set "
                                                 f"{ramp_key} = 0")
    if kind == "release":
        settle = t.number("settle", 0.2, positive=True, maximum=DURATION_MAX)
        timeout = t.number("timeout", max(2.0 * ramp, 0.1), positive=True, maximum=DURATION_MAX)
        if timeout < ramp:
            raise field_error(where + ".timeout", f"({timeout} s) must be >= unload ({ramp} s)")
        return PhaseSpec(name, kind, timeout=timeout + settle, gains=gains, fma=fma, fma_gains=fma_gains,
                         unload=ramp, settle=settle,
                         force_tolerance=t.number("force_tolerance", 2.0, positive=True),
                         drift_tolerance=t.number("drift_tolerance", 1e-3, positive=True))
    settle = t.number("settle", 0.1, nonnegative=True, maximum=DURATION_MAX)
    return PhaseSpec(name, kind, timeout=max(ramp + settle, 1e-9), gains=gains, fma=fma, fma_gains=fma_gains,
                     load=ramp, settle=settle, max_distance=t.number("max_distance", 2e-3, positive=True),
                     max_angle=float(np.deg2rad(t.number("max_angle_deg", 1.0, positive=True))))


def _phase(value: Any, where: str, folder: Path) -> PhaseSpec:
    t = _Table(value, where)
    name = t.string("name")
    kind = t.string("kind", choices=CELL_KINDS)
    if kind in ("release", "grasp"):
        spec = _action_phase(t, where, name, kind)
        t.finish()
        return spec
    common: dict[str, Any] = {"name": name, "kind": kind,
                              "timeout": t.number("timeout", positive=True, maximum=DURATION_MAX),
                              "hold": t.number("hold", 0.1, nonnegative=True, maximum=DURATION_MAX)}
    if kind == "position":
        spec = _position_phase(t, where, common)
    elif kind == "vision":
        spec = PhaseSpec(**common, **vision_fields(t, where, folder))
    else:  # force
        direction = t.vector("direction", 3, (0.0, 0.0, -1.0))
        norm = float(np.linalg.norm(direction))
        if norm < 1e-9:
            raise field_error(where + ".direction", "must be a non-zero vector (3 numbers, MRF axes)")
        spec = PhaseSpec(**common, force=t.number("force", positive=True),
                         threshold=t.number("threshold", positive=True),
                         direction=_tuple(direction / norm),  # type: ignore[arg-type]
                         gains=force_gains_field(t, where),
                         margin=t.optional_number("margin", positive=True, maximum=1.0),
                         depth_tolerance=t.number("depth_tolerance", positive=True),
                         max_linear=_optional(t.optional_number("max_speed", positive=True)),
                         max_angular=_optional(t.optional_number("max_angular_speed", positive=True)),
                         **force_differential_fields(t, where))
    t.finish()
    return spec


__all__ = [
    "BOTH_ARMS",
    "CELL_KINDS",
    "MOTIONS",
    "ArmGoal",
    "BeamTask",
    "JoystickScript",
    "PhaseSpec",
    "VisionEnd",
    "cell_kind",
    "load_beam_task",
    "parse_beam_task",
]
