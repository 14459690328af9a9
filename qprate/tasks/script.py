"""Task scripts: the paper's software switches (section 2.6) set phase by phase from a file.

A task script is a scenario file (:mod:`qprate.sim.scenario`: ``[robot]``, ``[[scene]]``,
``[plant]``, ``[sensors]``, ``[controller]`` without gains or target) plus declared input
sources ``[sources.<name>]`` and an ordered list of ``[[phase]]`` tables. The format is
documented in ``problems/README.md`` ("Task scripts"); in short::

    [sources.position]            # K_P [1/s], orientation mode, speed bounds
    gains = 2.0
    [sources.joystick]            # K_HC [m/s, rad/s per unit], input axes, watchdog
    gains = [0.3, 0.3, 0.3, 0.0, 0.0, 0.0]
    [sources.force]               # K_F [m/(N s), 1/(N m s)], sensor frame S
    gains = 0.0

    [[phase]]
    name = "steer"
    sources = ["position", "joystick"]      # switched on; every other source is off
    timeout = 6.0                           # [s]
    gains = { position = 2.0, joystick = [[0.0, 0.0], [0.5, [0.3, 0.3, 0.3, 0, 0, 0]]] }
    target.position = { position = [0.5, 0.2, 0.3], rpy = [3.14159, 0.0, 0.0] }
    target.joystick = { segments = [[2.5, [0, 0, 1, 0, 0, 0]]] }
    end = [{ kind = "time", after = 2.5 }]

Per phase (times relative to the phase start):

* the named sources are switched on, the others off (:meth:`SummingJunction.only`);
* gains: a scalar, 6 numbers, or a schedule ``[[t, gain], ...]`` (t >= 0 strictly
  increasing [s], gains interpolated linearly per axis and held outside the breakpoints);
  a source without phase gains uses the gains of its ``[sources.<name>]`` table;
* MRF (``Wrist_T_MRF``: a frame name without the arm prefix, or a pose) and CRF
  (``World_T_CRF``: a frame name or a pose), target pose ``CRF_T_DES`` and ``F_DES``
  (MRF axes, about the MRF origin [N, N m]) carry over to later phases until changed;
* the phase ends at the first end condition that holds (elapsed time; pose error within
  tolerances for a hold time; a component of the tool's wrench on the environment, in
  MRF or S coordinates, above a threshold) or at its ``timeout``.

Every problem found at load time raises :class:`~qprate.errors.TaskScriptError` whose
``field`` names the offending field. This module reads and validates a single-arm task
script (the file through :func:`qprate.toml_loader.read_toml`, the one TOML loader);
:mod:`qprate.tasks.single` builds and runs it through the phase machine
(:mod:`qprate.tasks.phases`, phase kind ``"sources"``). Frames and the summing junction of
the sources are described in ``docs/architecture.md``, the source laws in
``docs/equations.md``.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..errors import QprateError, TaskScriptError
from ..sim.scenario import _MISSING, Scenario, _Table, parse_scenario, scenario_arm
from ..sources import TraceInput
from ..sources.base import COORDS
from ..sources.joystick import trace_from_segments
from ..sources.position import ORIENTATIONS
from ..toml_loader import DURATION_MAX, SAMPLE_DT_RANGE, STEPS_MAX, check_name, is_task_script, read_toml
from ..toml_loader import as_task_error as _as_task_error
from ..toml_loader import field_error as _error

#: Source names a task script may use; ``vision`` only where ``qprate.sources.vision`` imports.
SOURCE_KINDS: tuple[str, ...] = ("position", "joystick", "force", "vision")
#: Components of a wrench an end condition may test, in order ``(f, m)``.
AXES: tuple[str, ...] = ("x", "y", "z", "mx", "my", "mz")
#: Frames a force end condition may be evaluated in.
FORCE_FRAMES: tuple[str, ...] = ("mrf", "s")
END_KINDS: tuple[str, ...] = ("time", "pose", "force")

_SCENARIO_CONTROLLER_ONLY = ("gains", "target", "max_linear", "max_angular")


# ---------------------------------------------------------------------- validated pieces
@dataclass(frozen=True)
class GainSchedule:
    """A per-axis gain over a phase: breakpoints interpolated linearly, held outside them.

    Attributes:
        times: (m,) strictly increasing times from the phase start [s], m >= 1.
        values: (m, 6) gains at those times (units of the source's gains), >= 0.
    """

    times: np.ndarray
    values: np.ndarray

    @property
    def constant(self) -> bool:
        """Whether the gain does not change over the phase."""
        return self.times.size == 1 or bool(np.all(self.values == self.values[0]))

    def at(self, t: float, out: np.ndarray) -> np.ndarray:
        """Write the (6,) gain at ``t`` [s] from the phase start into ``out``; return it."""
        tt, vv = self.times, self.values
        i = int(np.searchsorted(tt, t, side="right")) - 1
        if i < 0:
            out[:] = vv[0]
        elif i >= tt.size - 1:
            out[:] = vv[-1]
        else:
            w = (t - tt[i]) / (tt[i + 1] - tt[i])
            np.multiply(vv[i], 1.0 - w, out=out)
            out += w * vv[i + 1]
        return out


@dataclass(frozen=True)
class JoystickTrace:
    """A phase's joystick input: sample times from the phase start [s] and (n, 6) deflections."""

    times: np.ndarray
    samples: np.ndarray
    interpolation: str

    def shifted(self, t0: float) -> TraceInput:
        """The trace as an input provider on the plant clock, starting at ``t0`` [s]."""
        return TraceInput(self.times + t0, self.samples, interpolation=self.interpolation)  # type: ignore[arg-type]


@dataclass(frozen=True)
class EndCondition:
    """One way a phase ends.

    Attributes:
        kind: ``"time"``, ``"pose"`` or ``"force"``.
        label: ``"phase[i].end[j]"`` plus the kind, for reports.
        after: time: elapsed phase time [s], counting the control period of the step just logged.
        position_tolerance: pose: bound on ``|p_DES - p_MRF|`` [m].
        orientation_tolerance: pose: bound on the rotation angle to the target [rad].
        hold: pose: time both bounds must hold without interruption [s].
        axis: force: index into ``(fx, fy, fz, mx, my, mz)``.
        frame: force: ``"mrf"`` (MRF axes about the MRF origin) or ``"s"`` (S axes about
            the S origin).
        above: force: threshold on the component of the tool's wrench on the environment
            (weight compensated) [N or N m].
    """

    kind: str
    label: str
    after: float = math.inf
    position_tolerance: float = math.inf
    orientation_tolerance: float = math.inf
    hold: float = 0.0
    axis: int = 2
    frame: str = "mrf"
    above: float = math.inf


@dataclass(frozen=True)
class Phase:
    """One validated phase (see the module docstring; ``None`` fields carry over)."""

    name: str
    sources: tuple[str, ...]
    timeout: float
    gains: dict[str, GainSchedule]
    mrf: str | pin.SE3 | None
    crf: str | pin.SE3 | None
    target: pin.SE3 | str | None
    force_desired: np.ndarray | None
    joystick: JoystickTrace | None
    end: tuple[EndCondition, ...]
    kind: str = "sources"


@dataclass(frozen=True)
class SourceConfig:
    """A declared source: its kind (= name) and validated constructor settings."""

    name: str
    gains: np.ndarray
    settings: dict[str, Any]


@dataclass(frozen=True)
class TaskScript:
    """A validated task script.

    Attributes:
        name: script name (default: the file stem).
        description: free text.
        scenario: robot, scene, plant, sensor and controller settings (its gains, target
            and duration are unused placeholders).
        sources: declared sources by name, in summing order.
        phases: the phases, in order.
        source_file: path of the file, if loaded from one.
    """

    name: str
    description: str
    scenario: Scenario
    sources: dict[str, SourceConfig]
    phases: tuple[Phase, ...]
    source_file: str = ""

    @property
    def duration(self) -> float:
        """Upper bound of the simulated time: the sum of the phase timeouts [s]."""
        return float(sum(p.timeout for p in self.phases))


def load_task_script(path: str | Path) -> TaskScript:
    """Read and validate a task script file.

    Raises:
        TaskScriptError: unreadable file or TOML, or any invalid field (named in the error).
    """
    p = Path(path)
    data = read_toml(p, TaskScriptError)
    script = parse_task_script(data, default_name=p.stem, base_dir=p.parent)
    return dataclasses.replace(script, source_file=str(p))


def parse_task_script(data: Mapping[str, Any], default_name: str = "task",
                      base_dir: str | Path | None = None) -> TaskScript:
    """Validate a task script given as a parsed TOML mapping (see :func:`load_task_script`).

    Args:
        data: the parsed document.
        default_name: script name when the document has none.
        base_dir: folder that relative scene and trace files are resolved against.

    Raises:
        TaskScriptError: any invalid field, named in the error.
    """
    if not isinstance(data, Mapping):
        raise TaskScriptError("a task script must be a TOML table", "")
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    rest = {k: v for k, v in data.items() if k not in ("sources", "phase")}
    ctrl = rest.get("controller")
    if isinstance(ctrl, Mapping):
        for key in _SCENARIO_CONTROLLER_ONLY:
            if key in ctrl:
                where = "sources.position" if key != "target" else "phase[].target.position"
                raise _error(f"controller.{key}", f"is not used by task scripts; give it in [{where}]")
        rest["controller"] = {**ctrl, "gains": 0.0, "target": {"position": [0.0, 0.0, 0.0], "rpy": [0.0, 0.0, 0.0]}}
    if "duration" in rest:
        raise _error("duration", "is not used by task scripts; each phase has its own timeout")
    rest["duration"] = 1.0
    with _as_task_error():
        scenario = parse_scenario(rest, default_name=default_name, base_dir=base_dir)
    with _as_task_error():
        arm = scenario_arm(scenario)
    prefix = scenario.arm
    has_ft = arm.has_frame(f"{prefix}ft_sensor")

    raw_phases = data.get("phase")
    if not isinstance(raw_phases, list) or not raw_phases:
        raise _error("phase", "must be a non-empty array of tables ([[phase]])")

    sources: dict[str, SourceConfig] = {}
    raw_sources = data.get("sources", {})
    if not isinstance(raw_sources, Mapping):
        raise _error("sources", "must be a table of [sources.<name>] tables")
    used: dict[str, int] = {}
    for i, ph in enumerate(raw_phases):
        on = ph.get("sources") if isinstance(ph, Mapping) else None
        for n in on if isinstance(on, list) else []:
            if isinstance(n, str):
                used.setdefault(n, i)
    for name in [*raw_sources, *(n for n in used if n not in raw_sources)]:
        where = f"sources.{name}" if name in raw_sources else f"phase[{used[name]}].sources"
        _check_kind(name, where)
        table = raw_sources.get(name, {})
        sources[name] = _parse_source(name, table, f"sources.{name}", arm, prefix, base)
    if "force" in sources and not has_ft:
        raise _error("sources.force", f"needs an F/T sensor, but arm {arm.name!r} has no frame "
                                      f"{prefix + 'ft_sensor'!r}")

    phases: list[Phase] = []
    state = {"target": False}
    for i, entry in enumerate(raw_phases):
        phases.append(_parse_phase(entry, i, sources, state, has_ft, arm, prefix, base))
    total = sum(p.timeout for p in phases)
    if total > DURATION_MAX:
        raise _error("phase", f"timeouts add up to {total:g} s; all phases together may last at most "
                              f"{DURATION_MAX:g} s")
    if total * scenario.rate > STEPS_MAX:
        raise _error("phase", f"timeouts ({total:g} s at {scenario.rate:g} Hz) give {total * scenario.rate:.4g} "
                              f"control steps; at most {STEPS_MAX} are allowed")
    name = scenario.name
    return TaskScript(name, scenario.description, scenario, sources, tuple(phases))


def _check_kind(name: str, where: str) -> None:
    if name not in SOURCE_KINDS:
        raise _error(where, f"names unknown source {name!r}; known sources: {', '.join(SOURCE_KINDS)}")
    if name == "vision":
        try:
            importlib.import_module("qprate.sources.vision")
        except ImportError as exc:
            raise _error(where, f"names source 'vision', but qprate.sources.vision cannot be imported ({exc})") from exc


def _gain_vector(value: Any, name: str) -> np.ndarray:
    if isinstance(value, bool) or not isinstance(value, (int, float, list)):
        raise _error(name, f"must be a number or a list of 6 numbers; got {type(value).__name__} {value!r}")
    if isinstance(value, list) and any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise _error(name, f"must be a number or a list of 6 numbers; got {value!r}")
    if isinstance(value, list) and len(value) != 6:
        raise _error(name, f"must have 6 numbers (vx, vy, vz, wx, wy, wz); got {len(value)}")
    try:
        arr = np.full(6, float(value)) if not isinstance(value, list) else np.array(value, dtype=float)
    except OverflowError:  # an integer beyond the float range
        arr = np.full(6, np.inf)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise _error(name, f"must be finite and >= 0 on every axis; got {arr.tolist()}")
    return arr


def _gain_schedule(value: Any, name: str) -> GainSchedule:
    """A constant gain (number or 6 numbers) or a schedule ``[[t, gain], ...]``."""
    if isinstance(value, list) and value and all(isinstance(v, list) for v in value):
        times, gains = [], []
        for j, bp in enumerate(value):
            if len(bp) != 2 or isinstance(bp[0], bool) or not isinstance(bp[0], (int, float)):
                raise _error(f"{name}[{j}]", f"must be a breakpoint [time, gain]; got {bp!r}")
            times.append(float(bp[0]) if abs(bp[0]) <= DURATION_MAX else math.inf)
            gains.append(_gain_vector(bp[1], f"{name}[{j}]"))
        tt = np.array(times)
        if not np.all(np.isfinite(tt)) or tt[0] < 0.0 or np.any(np.diff(tt) <= 0.0):
            raise _error(name, f"breakpoint times must be >= 0, <= {DURATION_MAX:g} and strictly increasing [s]; "
                               f"got {times}")
        return GainSchedule(tt, np.array(gains))
    return GainSchedule(np.zeros(1), _gain_vector(value, name)[None, :])


def _pose(value: Any, name: str) -> pin.SE3:
    t = _Table(value, name)
    with _as_task_error():
        pos = t.vector("position", 3)
        rpy = t.vector("rpy", 3, [0.0, 0.0, 0.0])
        t.finish()
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), pos)


def _frame_or_pose(value: Any, name: str, arm: Any, prefix: str, role: str) -> str | pin.SE3:
    if isinstance(value, str):
        full = f"{prefix}{value}" if role == "mrf" or arm.has_frame(f"{prefix}{value}") else value
        if not arm.has_frame(full):
            raise _error(name, f"names unknown frame {value!r} of arm {arm.name!r}")
        if role == "mrf" and not arm.is_rigid_with_wrist(full):
            raise _error(name, f"names frame {value!r}, which is not rigid with the wrist")
        return full
    return _pose(value, name)


def _parse_source(name: str, table: Any, path: str, arm: Any, prefix: str, base: Path) -> SourceConfig:
    t = _Table(table, path)
    settings: dict[str, Any] = {}
    with _as_task_error():
        raw_gains = t.raw("gains", False)
        gains = np.full(6, 1.0 if name != "force" else 0.0) if raw_gains is _MISSING else _gain_vector(
            raw_gains, f"{path}.gains")
        if name == "position":
            settings["orientation"] = t.string("orientation", "log", ORIENTATIONS)
            settings["max_linear"] = t.optional_number("max_linear", positive=True)
            settings["max_angular"] = t.optional_number("max_angular", positive=True)
        elif name == "joystick":
            settings["coords"] = t.string("coords", "crf", COORDS)
            settings["mode"] = t.string("mode", "rate", ("rate", "pose"))
            settings["pose_mode"] = t.string("pose_mode", "incremental", ("incremental", "absolute"))
            settings["pose_scale"] = t.vector("pose_scale", 6, np.ones(6), scalar_ok=True)
            settings["deadband"] = t.vector("deadband", 6, np.zeros(6), scalar_ok=True)
            settings["timeout"] = t.number("timeout", 0.1, positive=True)
            if "max_rate_change" in t.data:
                settings["max_rate_change"] = t.vector("max_rate_change", 6, scalar_ok=True)
            else:
                t.seen.add("max_rate_change")
            for key in ("pose_scale", "deadband", "max_rate_change"):
                if key in settings and np.any(settings[key] < 0):
                    raise _error(f"{path}.{key}", "must be >= 0")
        elif name == "force":
            sensor = t.string("sensor", "ft_sensor")
            if not arm.has_frame(f"{prefix}{sensor}"):
                raise _error(f"{path}.sensor", f"names unknown frame {sensor!r} of arm {arm.name!r}")
            settings["sensor"] = f"{prefix}{sensor}"
            settings["timeout"] = t.number("timeout", 0.1, positive=True)
            tool = t.raw("tool", False)
            if tool is _MISSING or tool == "sensor":
                settings["tool"] = None
            else:
                tt = _Table(tool, f"{path}.tool")
                settings["tool"] = (tt.number("mass", nonnegative=True), tt.vector("com", 3))
                tt.finish()
        else:  # vision: camera settings here, everything else is handed to VisionSource
            settings["camera"] = {
                "width": t.integer("width", 640, (1, 8192)),
                "height": t.integer("height", 480, (1, 8192)),
                "every": t.integer("every", 10, (1, STEPS_MAX)),
            }
            ref = t.raw("reference_image", True)
            if not isinstance(ref, str):
                raise _error(f"{path}.reference_image", "must be the path of a PNG image (relative to the script)")
            ref_path = (base / ref).resolve()
            if not ref_path.is_file():
                raise _error(f"{path}.reference_image", f"file {ref!r} does not exist")
            settings["camera"]["reference_image"] = ref_path
            settings.update({k: v for k, v in t.data.items() if k not in t.seen and k != "gains"})
            t.seen.update(t.data)
        t.finish()
    return SourceConfig(name, gains, settings)


def _parse_phase(entry: Any, i: int, sources: dict[str, SourceConfig], state: dict[str, bool],
                 has_ft: bool, arm: Any, prefix: str, base: Path) -> Phase:
    path = f"phase[{i}]"
    t = _Table(entry, path)
    with _as_task_error():
        name = check_name(t.string("name", f"phase{i}"), f"{path}.name")
        timeout = t.number("timeout", positive=True, maximum=DURATION_MAX)
        raw_on = t.raw("sources", True)
    if not isinstance(raw_on, list) or any(not isinstance(n, str) for n in raw_on):
        raise _error(f"{path}.sources", f"must be a list of source names; got {raw_on!r}")
    for n in raw_on:
        _check_kind(n, f"{path}.sources")
    if len(set(raw_on)) != len(raw_on):
        raise _error(f"{path}.sources", f"names a source twice: {raw_on}")

    gains: dict[str, GainSchedule] = {}
    raw_gains = t.raw("gains", False)
    if raw_gains is not _MISSING:
        if not isinstance(raw_gains, Mapping):
            raise _error(f"{path}.gains", "must be a table source name -> gain")
        for src, value in raw_gains.items():
            if src not in sources:
                _check_kind(src, f"{path}.gains.{src}")
                raise _error(f"{path}.gains.{src}", f"sets gains of source {src!r}, which the script never uses")
            gains[src] = _gain_schedule(value, f"{path}.gains.{src}")

    mrf = crf = None
    raw = t.raw("mrf", False)
    if raw is not _MISSING:
        mrf = _frame_or_pose(raw, f"{path}.mrf", arm, prefix, "mrf")
    raw = t.raw("crf", False)
    if raw is not _MISSING:
        crf = _frame_or_pose(raw, f"{path}.crf", arm, prefix, "crf")

    target: pin.SE3 | str | None = None
    force_desired = None
    joystick = None
    raw_target = t.raw("target", False)
    if raw_target is not _MISSING:
        tt = _Table(raw_target, f"{path}.target")
        raw = tt.raw("position", False)
        if raw is not _MISSING:
            if raw == "current":
                target = "current"
            else:
                target = _pose(raw, f"{path}.target.position")
        with _as_task_error():
            if "force" in tt.data:
                force_desired = tt.vector("force", 6)
            else:
                tt.seen.add("force")
        raw = tt.raw("joystick", False)
        if raw is not _MISSING:
            joystick = _joystick_trace(raw, f"{path}.target.joystick", base)
        with _as_task_error():
            tt.finish()
        for key, given in (("position", target is not None), ("force", force_desired is not None),
                           ("joystick", joystick is not None)):
            if given and key not in sources:
                raise _error(f"{path}.target.{key}", f"is given, but the script has no {key} source")
    if target is not None:
        state["target"] = True
    if "position" in raw_on and not state["target"]:
        raise _error(f"{path}.target.position", "is missing: the position source is on and no earlier "
                                                "phase set a target")

    ends: list[EndCondition] = []
    raw_end = t.raw("end", False)
    if raw_end is not _MISSING:
        if not isinstance(raw_end, list):
            raise _error(f"{path}.end", "must be an array of tables ([[phase.end]])")
        for j, cond in enumerate(raw_end):
            ends.append(_parse_end(cond, f"{path}.end[{j}]", sources, state["target"], has_ft, arm, prefix))
    with _as_task_error():
        t.finish()
    return Phase(name, tuple(raw_on), timeout, gains, mrf, crf, target, force_desired, joystick, tuple(ends))


def _joystick_trace(value: Any, name: str, base: Path) -> JoystickTrace:
    t = _Table(value, name)
    with _as_task_error():
        interpolation = t.string("interpolation", "hold", ("linear", "hold"))
        file = t.raw("file", False)
        segments = t.raw("segments", False)
        dt = t.number("dt", 0.01, minimum=SAMPLE_DT_RANGE[0], maximum=SAMPLE_DT_RANGE[1])
        t.finish()
    if (file is _MISSING) == (segments is _MISSING):
        raise _error(name, "must give exactly one of 'file' (a trace file) and 'segments' (inline)")
    try:
        if file is not _MISSING:
            if not isinstance(file, str):
                raise _error(f"{name}.file", f"must be a path string; got {file!r}")
            p = Path(file)
            trace = TraceInput.load(p if p.is_absolute() else base / p, interpolation=interpolation)  # type: ignore[arg-type]
        else:
            if not isinstance(segments, list) or not segments:
                raise _error(f"{name}.segments", "must be a non-empty list of [duration, deflection] pairs")
            segs = []
            for j, seg in enumerate(segments):
                if not isinstance(seg, list) or len(seg) != 2:
                    raise _error(f"{name}.segments[{j}]", f"must be [duration [s], 6 deflections]; got {seg!r}")
                segs.append((seg[0], seg[1]))
            _check_segment_times([d for d, _ in segs], dt, f"{name}.segments")
            trace = trace_from_segments(segs, dt, interpolation=interpolation)  # type: ignore[arg-type]
    except TaskScriptError:
        raise
    except QprateError as exc:
        field_name = f"{name}.file" if file is not _MISSING else f"{name}.segments"
        raise _error(field_name, f"is not a usable trace: {exc}") from exc
    return JoystickTrace(trace.times - trace.times[0], trace.samples, interpolation)


def _check_segment_times(durations: list[Any], dt: float, name: str) -> None:
    """Segment durations: numbers > 0 [s], together at most ``DURATION_MAX`` and ``STEPS_MAX`` samples of ``dt``."""
    for j, d in enumerate(durations):
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 < d <= DURATION_MAX:
            raise _error(f"{name}[{j}]", f"must start with a duration > 0 and <= {DURATION_MAX:g} [s]; got {d!r}")
    total = float(sum(durations))
    if total > DURATION_MAX or total / dt > STEPS_MAX:
        raise _error(name, f"last {total:g} s at dt = {dt:g} s; at most {DURATION_MAX:g} s and "
                           f"{STEPS_MAX} samples are allowed")


def _parse_end(value: Any, name: str, sources: dict[str, SourceConfig], has_target: bool, has_ft: bool,
               arm: Any, prefix: str) -> EndCondition:
    t = _Table(value, name)
    with _as_task_error():
        kind = t.string("kind", choices=END_KINDS)
        label = f"{name}:{kind}"
        if kind == "time":
            cond = EndCondition(kind, label, after=t.number("after", positive=True))
        elif kind == "pose":
            pos_tol = t.number("position_tolerance", positive=True)
            ori_tol = math.radians(t.number("orientation_tolerance", positive=True))
            hold = t.number("hold", 0.0, nonnegative=True)
            cond = EndCondition(kind, label, position_tolerance=pos_tol, orientation_tolerance=ori_tol, hold=hold)
        else:
            axis = t.string("axis", choices=AXES)
            frame = t.string("frame", "mrf", FORCE_FRAMES)
            above = t.number("above")
            cond = EndCondition(kind, label, axis=AXES.index(axis), frame=frame, above=above)
        t.finish()
    if kind == "pose" and not has_target:
        raise _error(name, "is a pose condition, but no position target is set in this or an earlier phase")
    if kind == "force":
        if not has_ft:
            raise _error(name, f"is a force condition, but arm {arm.name!r} has no F/T sensor "
                               f"(frame {prefix + 'ft_sensor'!r})")
        if "force" not in sources:
            raise _error(name, "is a force condition, but the script has no force source ([sources.force] "
                               "defines the sensor frame and tool compensation it is evaluated with)")
    return cond


__all__ = [
    "AXES",
    "END_KINDS",
    "FORCE_FRAMES",
    "SOURCE_KINDS",
    "EndCondition",
    "GainSchedule",
    "JoystickTrace",
    "Phase",
    "SourceConfig",
    "TaskScript",
    "is_task_script",
    "load_task_script",
    "parse_task_script",
    "read_toml",
]
