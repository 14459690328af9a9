"""Scenario files: a TOML description of one closed-loop run, validated field by field.

The format is documented in ``problems/README.md``. In short (units in brackets)::

    name = "reach_panda"        # optional, default: the file stem; letters, digits, _ - . (an output path)
    description = "..."         # optional
    duration = 4.0              # simulated time [s], at most 600 (and 10**6 control steps)
    seed = 7                    # optional, seeds the random start (default 0), 0 <= seed < 2**32

    [robot]
    model = "panda"             # a shipped model (qprate.models.SHIPPED) or an external one (EXTERNAL)
    arm = ""                    # optional arm prefix ("left_", ...), shipped models only
    file = "robot.urdf"         # or a URDF / MJCF file (relative to this file, or package://PKG/...) with
    base = "base_link"          # its Base and Wrist frames (docs/plant.md)
    wrist = "tool0"
    mrf = "tool_tip"            # optional MRF frame/site name without prefix (default "tool_tip", or the
                                # Wrist of a file), or { position = [0, 0, 0.1], rpy = [0, 0, 0] } [m, rad]
    start = [ ... ]             # nominal start joint angles [rad], one per arm joint
    start_spread = 0.3          # optional uniform perturbation of the start, +- [rad]
    velocity_limits = [ ... ]   # robot files only, default the file's [rad/s]

    [[scene]]                   # optional, repeatable: a file of models/scenes placed in World
    file = "wall"
    pos = [0.8, 0.0, 0.5]       # [m]
    rpy = [0.0, 0.0, 0.0]       # optional [rad]
    name = "wall"               # optional prefix of its element names

    [plant]                     # optional: encoder_resolution = 0.0 [rad], interpolate = true, and
    gains = { joint1 = [1500.0, 3000.0, 60.0] }   # optional per-joint (kp, ki, kd) overrides

    [controller]
    mode = "qp"                 # "qp" or "reference"
    rate = 500.0                # control rate [Hz], 1 to 10000; or dt = 0.002 [s] (give one; both must agree)
    gains = 3.0                 # K_P of the position source, scalar or 6 numbers [1/s]
    max_linear = 0.3            # optional bound on the commanded linear speed [m/s]
    max_angular = 1.0           # optional bound on the commanded angular speed [rad/s]
    rho = 0.0                   # optional QP joint-rate damping
    singular_threshold = 0.04   # optional

    [controller.target]         # CRF_T_DES, CRF = World
    position = [0.5, 0.1, 0.4]  # [m]
    rpy = [3.14159, 0.0, 0.0]   # [rad], World_R_DES = Rz(yaw) Ry(pitch) Rx(roll)

    [stop]                      # optional: end the run early once the target is held within
    position_tolerance = 0.001  # [m] and orientation_tolerance = 0.5 [deg] for hold = 0.1 [s]

    [sensors]                   # optional F/T model: ft_bias = [6 numbers], ft_noise = std [N, N m]

Every problem raises :class:`~qprate.errors.ScenarioError` whose ``field`` (and message)
names the offending field: a missing required field, a field of the wrong type or shape,
a value out of range (the ranges of ``problems/README.md``, "Ranges", constants in
:mod:`qprate.toml_loader`), an unknown field or model, a robot file that is missing or does
not parse, a frame it lacks. Robot files and external models run in :mod:`.urdf_plant`'s plant.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from .._checks import unknown_frame_message
from ..arm import Arm, load_model
from ..control import RateController
from ..errors import QprateError, ScenarioError
from ..models import EXTERNAL, SHIPPED, load_arm, model_path
from ..resolvers import QPResolver, ReferenceResolver
from ..sources import PositionSource
from ..toml_loader import DURATION_MAX, INT_RANGE, NAME_RULE, RATE_RANGE, SEED_RANGE, STEPS_MAX, check_name, valid_name
from .plant import Plant
from .runner import ClosedLoopRunner, RunState, converged
from .scene import SceneItem, scene_path
from .sensors import ForceTorqueSensor
from .urdf_plant import MRF_SITE, find_file, robot_plant

_MISSING = object()


# ---------------------------------------------------------------------- field readers
class _Table:
    """A TOML table with its dotted path, read field by field; unknown fields are errors."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, Mapping):
            raise ScenarioError(f"scenario field {path!r} must be a table; got {_kind(data)}", path)
        self.data = data
        self.path = path
        self.seen: set[str] = set()

    def _name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def raw(self, key: str, required: bool) -> Any:
        self.seen.add(key)
        if key not in self.data:
            if required:
                raise ScenarioError(f"scenario field {self._name(key)!r} is missing (required)", self._name(key))
            return _MISSING
        return self.data[key]

    def number(self, key: str, default: float | None = None, *, positive: bool = False,
               nonnegative: bool = False, maximum: float | None = None, minimum: float | None = None) -> float:
        value = self.raw(key, default is None)
        if value is _MISSING:
            assert default is not None
            return default
        name = self._name(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"scenario field {name!r} must be a number; got {_kind(value)}", name)
        try:
            x = float(value)
        except OverflowError:
            x = math.inf
        if not math.isfinite(x):
            raise ScenarioError(f"scenario field {name!r} must be finite; got {_short(value)}", name)
        if ((positive and x <= 0.0) or (nonnegative and x < 0.0) or (minimum is not None and x < minimum)
                or (maximum is not None and x > maximum)):
            allowed = [text for given, text in ((positive, "> 0"), (nonnegative, ">= 0")) if given]
            allowed += [f"{op} {bound:g}" for op, bound in ((">=", minimum), ("<=", maximum)) if bound is not None]
            raise ScenarioError(f"scenario field {name!r} must be {' and '.join(allowed)}; got {x:g}", name)
        return x

    def optional_number(self, key: str, *, positive: bool = False, maximum: float | None = None,
                        minimum: float | None = None) -> float | None:
        if key not in self.data:
            self.seen.add(key)
            return None
        return self.number(key, positive=positive, maximum=maximum, minimum=minimum)

    def integer(self, key: str, default: int, limits: tuple[int, int] = INT_RANGE) -> int:
        """An integer field within ``limits`` (inclusive; default :data:`~qprate.toml_loader.INT_RANGE`)."""
        value = self.raw(key, False)
        if value is _MISSING:
            return default
        name = self._name(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"scenario field {name!r} must be an integer; got {_kind(value)}", name)
        low, high = limits
        if not low <= value <= high:
            high_text = "2**32 - 1" if high == 2**32 - 1 else str(high)
            raise ScenarioError(f"scenario field {name!r} must be an integer in [{low}, {high_text}]; got "
                                f"{_short(value)}", name)
        return int(value)

    def string(self, key: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(key, default is None)
        if value is _MISSING:
            assert default is not None
            return default
        name = self._name(key)
        if not isinstance(value, str):
            raise ScenarioError(f"scenario field {name!r} must be a string; got {_kind(value)}", name)
        if choices is not None and value not in choices:
            raise ScenarioError(f"scenario field {name!r} must be one of {list(choices)}; got {value!r}", name)
        return value

    def boolean(self, key: str, default: bool) -> bool:
        value, name = self.raw(key, False), self._name(key)
        if value is not _MISSING and not isinstance(value, bool):
            raise ScenarioError(f"scenario field {name!r} must be true or false; got {_kind(value)}", name)
        return default if value is _MISSING else value

    def vector(self, key: str, n: int | None, default: Any = _MISSING, *, scalar_ok: bool = False) -> np.ndarray:
        value = self.raw(key, default is _MISSING)
        if value is _MISSING:
            return np.array(default, dtype=float)
        return _vector(value, n, self._name(key), scalar_ok=scalar_ok)

    def table(self, key: str, required: bool) -> _Table | None:
        value = self.raw(key, required)
        return None if value is _MISSING else _Table(value, self._name(key))

    def finish(self) -> None:
        extra = [k for k in self.data if k not in self.seen]
        if extra:
            name = self._name(extra[0])
            where = self.path or "the top level"
            raise ScenarioError(f"scenario field {name!r} is unknown; allowed in {where}: {sorted(self.seen)}", name)


def _kind(value: Any) -> str:
    return f"{type(value).__name__} {_short(value)}"


def _short(value: Any) -> str:
    """``repr(value)``, cut to 40 characters (a 400-digit integer is not echoed whole)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**30:
        return f"an integer of {len(str(abs(value)))} digits"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _vector(value: Any, n: int | None, name: str, *, scalar_ok: bool = False) -> np.ndarray:
    if scalar_ok and isinstance(value, (int, float)) and not isinstance(value, bool):
        if n is None:
            raise ScenarioError(f"scenario field {name!r} must be a list of numbers", name)
        value = [value] * n
    if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        what = "a number or a list" if scalar_ok else "a list"
        raise ScenarioError(f"scenario field {name!r} must be {what} of numbers; got {_kind(value)}", name)
    if n is not None and len(value) != n:
        raise ScenarioError(f"scenario field {name!r} must have {n} numbers; got {len(value)}", name)
    try:
        arr = np.array(value, dtype=float)
    except OverflowError:  # an integer beyond the float range
        arr = np.full(len(value), np.inf)
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"scenario field {name!r} must be finite", name)
    return arr


def check_steps(duration: float, rate: float, field: str = "duration") -> None:
    """Raise naming ``field`` when ``duration`` [s] at ``rate`` [Hz] is more than ``STEPS_MAX`` control steps."""
    if duration * rate > STEPS_MAX:
        raise ScenarioError(f"scenario field {field!r} ({duration:g} s at {rate:g} Hz) gives "
                            f"{duration * rate:.4g} control steps; at most {STEPS_MAX} are allowed", field)


# ---------------------------------------------------------------------- the scenario
@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the module docstring for the fields and units)."""

    name: str
    description: str
    duration: float
    seed: int
    model: str
    arm: str
    mrf: str
    start: np.ndarray
    start_spread: float
    scene: tuple[SceneItem, ...]
    mode: str
    rate: float
    gains: np.ndarray
    max_linear: float | None
    max_angular: float | None
    rho: float
    singular_threshold: float
    target_position: np.ndarray
    target_rpy: np.ndarray
    encoder_resolution: float = 0.0
    interpolate: bool = True
    servo_gains: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    stop_position: float | None = None
    stop_orientation_deg: float | None = None
    stop_hold: float = 0.1
    ft_bias: np.ndarray = field(default_factory=lambda: np.zeros(6))
    ft_noise: np.ndarray = field(default_factory=lambda: np.zeros(6))
    source_file: str = ""
    file: str = ""
    base: str = ""
    wrist: str = ""
    mrf_offset: pin.SE3 | None = None  # Wrist_T_MRF when robot.mrf is a table
    velocity_limits: np.ndarray | None = None

    @property
    def target(self) -> pin.SE3:
        """``CRF_T_DES`` (CRF = World)."""
        return pin.SE3(pin.rpy.rpyToMatrix(*self.target_rpy), self.target_position.copy())

    @property
    def robot_name(self) -> str:
        """The robot for reports: the model name, else the robot file's name."""
        return self.model or Path(self.file).name

    @property
    def wrist_T_mrf(self) -> pin.SE3 | str:
        """The MRF as :meth:`qprate.Arm.set_mrf` takes it: ``Wrist_T_MRF`` [SE3, m] or a frame name."""
        return f"{self.arm}{self.mrf}" if self.mrf_offset is None else self.mrf_offset.copy()

    def meta(self) -> dict[str, Any]:
        """JSON-serialisable description for the run log."""
        return {
            "scenario": self.name, "description": self.description, "source_file": self.source_file,
            "model": self.model, "arm_prefix": self.arm, "mrf": self.mrf, "mode": self.mode,
            "robot_file": self.file, "base": self.base, "wrist": self.wrist,
            "wrist_T_mrf": None if self.mrf_offset is None else self.mrf_offset.homogeneous.tolist(),
            "rate": self.rate, "duration": self.duration, "seed": self.seed,
            "gains": self.gains.tolist(), "target_position": self.target_position.tolist(),
            "target_rpy": self.target_rpy.tolist(),
            "scene": [{"file": str(s.file), "name": s.label, "pos": list(s.pos), "rpy": list(s.rpy)}
                      for s in self.scene],
        }


def load_scenario(path: str | Path, *, mode: str | None = None) -> Scenario:
    """Read and validate a scenario file.

    Args:
        path: the scenario file.
        mode: None for the file's ``controller.mode``, or ``"qp"`` / ``"reference"`` to
            override it (:func:`with_mode`).

    Raises:
        ScenarioError: unreadable file or TOML, or any invalid field (named in the error).
    """
    from ..toml_loader import read_toml  # the one TOML loader (a leaf module)

    p = Path(path)
    data = read_toml(p, ScenarioError, "scenario file")
    scenario = parse_scenario(data, default_name=p.stem, base_dir=p.parent)
    return dataclasses.replace(scenario if mode is None else with_mode(scenario, mode), source_file=str(p))


def with_mode(scenario: Scenario, mode: str) -> Scenario:
    """``scenario`` resolved in ``mode`` (``"qp"`` or ``"reference"``, else :class:`ScenarioError`), not its own."""
    if mode not in ("qp", "reference"):
        raise ScenarioError(f"controller.mode override must be 'qp' or 'reference'; got {mode!r}", "controller.mode")
    return dataclasses.replace(scenario, mode=mode)


def parse_scenario(data: Mapping[str, Any], default_name: str = "scenario",
                   base_dir: str | Path | None = None) -> Scenario:
    """Validate a scenario given as a parsed TOML mapping (see :func:`load_scenario`).

    Args:
        data: the parsed TOML document.
        default_name: scenario name when the document has none.
        base_dir: folder that relative scene-file paths are resolved against (the
            scenario file's folder) before ``models/scenes``.
    """
    top = _Table(data, "")
    if "name" not in data and not valid_name(default_name):
        raise ScenarioError(f"scenario field 'name' is missing and the file name {default_name!r} cannot stand in "
                            f"for it; give name = \"...\": {NAME_RULE}", "name")
    name = check_name(top.string("name", default_name), "name")
    description = top.string("description", "")
    duration = top.number("duration", positive=True, maximum=DURATION_MAX)
    seed = top.integer("seed", 0, SEED_RANGE)

    robot = _parse_robot(top.table("robot", True), base_dir)

    items: list[SceneItem] = []
    raw_scene = top.raw("scene", False)
    if raw_scene is not _MISSING:
        if not isinstance(raw_scene, list):
            raise ScenarioError(f"scenario field 'scene' must be an array of tables ([[scene]]); got "
                                f"{_kind(raw_scene)}", "scene")
        for i, entry in enumerate(raw_scene):
            t = _Table(entry, f"scene[{i}]")
            file = t.string("file")
            pos = t.vector("pos", 3)
            rpy = t.vector("rpy", 3, [0.0, 0.0, 0.0])
            label = t.string("name", Path(file).stem)
            t.finish()
            local = Path(base_dir) / file if base_dir is not None else None
            try:
                resolved = local if local is not None and local.is_file() else scene_path(file)
            except QprateError as exc:
                raise ScenarioError(f"scenario field 'scene[{i}].file': {exc}", f"scene[{i}].file") from exc
            items.append(SceneItem(resolved, tuple(pos.tolist()), tuple(rpy.tolist()), label))  # type: ignore[arg-type]

    plant_t = top.table("plant", False)
    encoder_resolution, interpolate, servo_gains = 0.0, True, {}
    if plant_t is not None:
        encoder_resolution = plant_t.number("encoder_resolution", 0.0, nonnegative=True)
        interpolate = plant_t.boolean("interpolate", True)
        gains_t = plant_t.table("gains", False)
        if gains_t is not None:
            for joint in list(gains_t.data):
                vals = gains_t.vector(joint, 3)
                if np.any(vals < 0):
                    raise ScenarioError(f"scenario field 'plant.gains.{joint}' must be >= 0", f"plant.gains.{joint}")
                servo_gains[joint] = (float(vals[0]), float(vals[1]), float(vals[2]))
        plant_t.finish()

    ctrl = top.table("controller", True)
    assert ctrl is not None
    mode = ctrl.string("mode", choices=("qp", "reference"))
    rate_given = ctrl.optional_number("rate", minimum=RATE_RANGE[0], maximum=RATE_RANGE[1])
    dt_given = ctrl.optional_number("dt", minimum=1.0 / RATE_RANGE[1], maximum=1.0 / RATE_RANGE[0])
    if rate_given is not None and dt_given is not None and abs(rate_given * dt_given - 1.0) > 1e-9:
        raise ScenarioError(f"scenario fields 'controller.rate' ({rate_given:g} Hz) and 'controller.dt' "
                            f"({dt_given:g} s) disagree; give one of them", "controller.dt")
    rate = rate_given if rate_given is not None else (1.0 / dt_given if dt_given is not None else 500.0)
    check_steps(duration, rate)
    gains = ctrl.vector("gains", 6, scalar_ok=True)
    if np.any(gains < 0):
        raise ScenarioError("scenario field 'controller.gains' must be >= 0 on every axis", "controller.gains")
    max_linear = ctrl.optional_number("max_linear", positive=True)
    max_angular = ctrl.optional_number("max_angular", positive=True)
    rho = ctrl.number("rho", 0.0, nonnegative=True)
    singular_threshold = ctrl.number("singular_threshold", 0.04, positive=True)
    target_t = ctrl.table("target", True)
    assert target_t is not None
    target_position = target_t.vector("position", 3)
    target_rpy = target_t.vector("rpy", 3)
    target_t.finish()
    ctrl.finish()

    stop = top.table("stop", False)
    stop_pos, stop_ori, hold = None, None, 0.1
    if stop is not None:
        stop_pos = stop.number("position_tolerance", positive=True)
        stop_ori = stop.number("orientation_tolerance", positive=True)
        hold = stop.number("hold", 0.1, nonnegative=True, maximum=DURATION_MAX)
        stop.finish()

    sensors = top.table("sensors", False)
    ft_bias, ft_noise = np.zeros(6), np.zeros(6)
    if sensors is not None:
        ft_bias = sensors.vector("ft_bias", 6, np.zeros(6))
        ft_noise = sensors.vector("ft_noise", 6, np.zeros(6), scalar_ok=True)
        if np.any(ft_noise < 0):
            raise ScenarioError("scenario field 'sensors.ft_noise' must be >= 0", "sensors.ft_noise")
        sensors.finish()
    top.finish()

    return Scenario(
        name=name, description=description, duration=duration, seed=seed, **robot, scene=tuple(items), mode=mode,
        rate=rate, gains=gains,
        max_linear=max_linear, max_angular=max_angular, rho=rho, singular_threshold=singular_threshold,
        target_position=target_position, target_rpy=target_rpy, encoder_resolution=encoder_resolution,
        interpolate=interpolate, servo_gains=servo_gains, stop_position=stop_pos, stop_orientation_deg=stop_ori,
        stop_hold=hold, ft_bias=ft_bias, ft_noise=ft_noise,
    )


def _parse_robot(robot: _Table | None, base_dir: str | Path | None) -> dict[str, Any]:
    """The ``[robot]`` table's fields, as :class:`Scenario` keywords, checked against the robot's model."""
    assert robot is not None  # a required table
    if "file" in robot.data and "model" in robot.data:
        raise ScenarioError("scenario fields 'robot.model' and 'robot.file' exclude each other; give one", "robot.file")
    model = "" if "file" in robot.data else robot.string("model")
    keys: dict[str, Any] = {"model": model, "file": "", "base": "", "wrist": "", "arm": "", "mrf_offset": None,
                            "velocity_limits": None}
    if "file" in robot.data:
        arm = _file_arm(robot, base_dir, keys)
    elif model in SHIPPED:
        keys["arm"] = robot.string("arm", SHIPPED[model][0])
        if keys["arm"] not in SHIPPED[model]:
            raise ScenarioError(f"scenario field 'robot.arm' must be one of {list(SHIPPED[model])} for model "
                                f"{model!r}; got {keys['arm']!r}", "robot.arm")
        arm = load_arm(model, keys["arm"])
    elif model in EXTERNAL:
        try:
            arm, keys["file"] = load_arm(model), str(model_path(model))
        except QprateError as exc:
            raise ScenarioError(f"scenario field 'robot.model': {exc}", "robot.model") from exc
        keys.update(base=EXTERNAL[model].base_frame, wrist=EXTERNAL[model].wrist_frame)
    else:
        raise ScenarioError(f"scenario field 'robot.model' names unknown model {model!r}; shipped models: "
                            f"{', '.join(SHIPPED)}; external models: {', '.join(EXTERNAL)}; or give robot.file",
                            "robot.model")
    raw = robot.raw("mrf", False)
    if isinstance(raw, Mapping):
        mrf_t = _Table(raw, "robot.mrf")
        position = mrf_t.vector("position", 3)
        keys["mrf_offset"] = pin.SE3(pin.rpy.rpyToMatrix(mrf_t.vector("rpy", 3, np.zeros(3))), position)
        mrf_t.finish()
        keys["mrf"] = ""  # the MRF is the offset
    else:
        keys["mrf"] = robot.string("mrf", "tool_tip" if model in SHIPPED else arm.wrist_frame)
        try:  # a file's MRF frame is checked here, a shipped model's against the plant's sites by build()
            if keys["file"]:
                arm.mrf_pose(keys["mrf"])
        except QprateError as exc:
            raise ScenarioError(f"scenario field 'robot.mrf' ({keys['file']}): {exc}", "robot.mrf") from exc
    keys.update(start=robot.vector("start", arm.nv), start_spread=robot.number("start_spread", 0.0, nonnegative=True))
    if keys["file"]:  # an MJCF file has no velocity limits of its own
        keys["velocity_limits"] = v_max = robot.vector("velocity_limits", arm.nv, arm.v_max)
        if not np.all((v_max > 0.0) & np.isfinite(v_max)):
            raise ScenarioError(f"scenario field 'robot.velocity_limits' must be {arm.nv} finite numbers > 0 [rad/s] "
                                f"(robot file {keys['file']!r} has {arm.v_max.tolist()})", "robot.velocity_limits")
    robot.finish()
    return keys


def _file_arm(robot: _Table, base_dir: str | Path | None, keys: dict[str, Any]) -> Arm:
    """The Arm of ``robot.file`` from ``robot.base`` to ``robot.wrist``; errors name the field and the file."""
    folder = Path(base_dir) if base_dir is not None else Path.cwd()
    found = find_file(given := robot.string("file"), folder)
    if found is None or found.suffix.lower() not in (".urdf", ".xml", ".mjcf"):
        raise ScenarioError(f"scenario field 'robot.file' names {given!r}, which is no .urdf, .xml or .mjcf file (a "
                            f"path relative to the scenario's folder {str(folder)!r}, an absolute path or "
                            "package://PKG/...)", "robot.file")
    try:
        model = load_model(found)
        for role in ("base", "wrist"):
            keys[role] = robot.string(role)
            if not model.existFrame(keys[role]):
                raise ScenarioError(f"scenario field 'robot.{role}': {unknown_frame_message(model, role, keys[role])}"
                                    f" (robot file {str(found)!r})", f"robot.{role}")
        arm = Arm(model, keys["base"], keys["wrist"], name=found.stem)
    except ScenarioError:
        raise
    except QprateError as exc:
        label = "robot.file" if keys["wrist"] == "" else "robot.wrist"
        raise ScenarioError(f"scenario field {label!r} (robot file {str(found)!r}): {exc}", label) from exc
    keys["file"] = str(found)
    return arm

# ---------------------------------------------------------------------- building the run
@dataclass
class ScenarioSetup:
    """Everything a scenario run needs, built and reset to the start configuration."""

    scenario: Scenario
    plant: Plant
    controller: RateController
    source: PositionSource
    sensor: ForceTorqueSensor
    runner: ClosedLoopRunner
    q0: np.ndarray
    until: Callable[[RunState], bool] | None

    @property
    def steps(self) -> int:
        """Number of control steps of the full duration."""
        return max(1, round(self.scenario.duration / self.plant.control_period))


def seeded_start(s: Scenario, arm: Arm) -> np.ndarray:
    """The start configuration [rad]: ``robot.start`` spread by ``start_spread`` (``seed``), inside the limits."""
    rng = np.random.default_rng(s.seed)
    q0 = s.start + rng.uniform(-s.start_spread, s.start_spread, arm.nv)
    return np.clip(q0, np.minimum(s.start, arm.q_min + 1e-3), np.maximum(s.start, arm.q_max - 1e-3))


def shipped_plant(s: Scenario) -> Plant:
    """The MuJoCo plant of a scenario's shipped model and scene (errors of the plant passed on)."""
    return Plant.from_shipped(s.model, s.scene, control_rate=s.rate, encoder_resolution=s.encoder_resolution,
                              interpolate=s.interpolate, gains=s.servo_gains or None)


def scenario_arm(s: Scenario) -> Arm:
    """The Arm of ``s`` (a shipped or external model, a file's Base to Wrist), MRF set; else ScenarioError."""
    try:
        arm = load_arm(s.model, s.arm) if not s.file else Arm.from_file(
            s.file, s.base, s.wrist, name=s.model or Path(s.file).stem, velocity_limits=s.velocity_limits)
    except QprateError as exc:
        label = "robot.file" if s.file and not s.model else "robot.model"
        raise ScenarioError(f"scenario field {label!r}: {exc}", label) from exc
    try:
        arm.set_mrf(s.wrist_T_mrf)
    except QprateError as exc:
        raise ScenarioError(f"scenario field 'robot.mrf': {exc}", "robot.mrf") from exc
    return arm


def scenario_plant(s: Scenario, arm: Arm) -> Plant:
    """The plant of ``s``: the shipped model's, else the robot file's for ``arm`` (:mod:`qprate.sim.urdf_plant`).

    A robot file's plant servos ``arm``'s joints (:func:`scenario_arm`) and has the site ``mrf`` at
    its MRF. Raises :class:`ScenarioError` naming the field whose value the plant rejects.
    """
    try:
        if not s.file:
            return shipped_plant(s)
        return robot_plant(s.file, arm, s.scene, wrist_T_mrf=arm.wrist_T_mrf, control_rate=s.rate,
                           encoder_resolution=s.encoder_resolution, interpolate=s.interpolate,
                           gains=s.servo_gains or None)
    except QprateError as exc:
        text = str(exc)
        label = ("controller.rate" if "control_rate" in text else "plant.gains" if "gains" in text
                 else "scene" if "scene" in text or not s.file else "robot.file" if not s.model else "robot.model")
        raise ScenarioError(f"scenario field {label!r}: {text}", label) from exc


def build(scenario: Scenario) -> ScenarioSetup:
    """Build plant, arm, controller, source, sensor and runner of ``scenario``, reset at its start.

    Raises:
        ScenarioError: a field whose value the plant or library rejects (named in the error).
    """
    s = scenario
    prefix = s.arm
    arm = scenario_arm(s)
    outside = (s.start < arm.q_min) | (s.start > arm.q_max)
    if np.any(outside):
        i = int(np.flatnonzero(outside)[0])
        raise ScenarioError(
            f"scenario field 'robot.start' puts joint {arm.joint_names[i]!r} at {s.start[i]:.6g} rad, outside "
            f"[{arm.q_min[i]:.6g}, {arm.q_max[i]:.6g}]", "robot.start")
    q0 = seeded_start(s, arm)
    plant = scenario_plant(s, arm)
    mrf_site = MRF_SITE if s.file else None if s.mrf_offset is not None else f"{prefix}{s.mrf}"
    if mrf_site is not None and not plant.has_site(mrf_site):
        raise ScenarioError(f"scenario field 'robot.mrf': the plant has no site {mrf_site!r}", "robot.mrf")
    resolver = (QPResolver(rho=s.rho, singular_threshold=s.singular_threshold) if s.mode == "qp"
                else ReferenceResolver(s.singular_threshold))
    controller = RateController(arm, resolver, plant.control_period, arm.configuration(q0, "robot.start"))
    source = PositionSource(s.target, s.gains, max_linear=s.max_linear, max_angular=s.max_angular)
    sensor = ForceTorqueSensor(plant, prefix, bias=s.ft_bias, noise_std=s.ft_noise, seed=s.seed)
    label = f"{prefix}ft"
    runner = ClosedLoopRunner(plant, controller, [source], sensors={label: sensor}, mrf_site=mrf_site, meta=s.meta())
    runner.start(q0)
    until = None
    if s.stop_position is not None and s.stop_orientation_deg is not None:
        hold = max(1, round(s.stop_hold / plant.control_period))
        until = converged(source, s.stop_position, math.radians(s.stop_orientation_deg), hold)
    return ScenarioSetup(s, plant, controller, source, sensor, runner, q0, until)
