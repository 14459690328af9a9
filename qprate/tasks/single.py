"""Single-arm task scripts run against the MuJoCo plant through the phase machine.

:func:`build_task` builds the plant, arm, :class:`~qprate.RateController`, input sources,
summing junction and closed-loop runner of a validated :class:`~qprate.tasks.script.TaskScript`
(read by the one TOML loader, :mod:`qprate.toml_loader`) and resets them at the start
configuration; :func:`run_task` runs its phases through :class:`~qprate.tasks.phases.PhaseMachine`
(phase kind ``"sources"``). Per phase the named sources are switched on (the others off), gains,
MRF / CRF and targets set, and the closed loop stepped until an end condition holds or the
phase's timeout passes. Frames: World = CRF unless a phase sets it; the MRF a frame rigid with
the wrist; S the F/T sensor frame. Units: [m], [rad], [N], [N m], [s]. See
``docs/architecture.md`` (the control loop) and ``docs/equations.md`` (the source laws).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .. import RateController
from ..errors import QprateError
from ..resolvers import QPResolver, ReferenceResolver
from ..sim.camera import Camera
from ..sim.log import RunLog
from ..sim.plant import Plant
from ..sim.runner import ClosedLoopRunner, RunState
from ..sim.scenario import scenario_arm, scenario_plant, seeded_start
from ..sim.sensors import ForceTorqueSensor
from ..sources import ForceSource, JoystickSource, PositionSource, SummingJunction
from ..sources.base import RateSource
from ..toml_loader import as_task_error as _as_task_error
from ..toml_loader import field_error as _error
from .phases import Hold, PhaseMachine
from .script import GainSchedule, Phase, SourceConfig, TaskScript

_TIME_EPS = 1e-9


@dataclass
class PhaseOutcome:
    """What one phase did.

    Attributes:
        name: the phase's name.
        start: plant time at its start [s].
        duration: simulated time it ran [s].
        ended_by: label of the end condition that held (``"phase[i].end[j]:kind"``) or
            ``"timeout"``.
        position_error: final ``|p_DES - p_MRF|`` [m] (NaN without a target).
        orientation_error: final rotation angle to the target [rad] (NaN without a target).
        peak_force: largest norm of the tool's force on the environment over the phase,
            weight compensated [N] (NaN without an F/T sensor).
        wrench_mrf: (N, 6) the tool's wrench on the environment per step, MRF axes about
            the MRF origin, weight compensated [N, N m] (NaN without an F/T sensor).
        log: the phase's run log (:mod:`qprate.sim.log`).
    """

    name: str
    start: float
    duration: float
    ended_by: str
    position_error: float
    orientation_error: float
    peak_force: float
    wrench_mrf: np.ndarray
    log: RunLog

    def summary(self) -> str:
        """One line: duration, how it ended, final pose error, peak force."""
        pos = "n/a" if math.isnan(self.position_error) else f"{self.position_error * 1e3:.3f} mm"
        ang = "n/a" if math.isnan(self.orientation_error) else f"{math.degrees(self.orientation_error):.3f} deg"
        force = "n/a" if math.isnan(self.peak_force) else f"{self.peak_force:.2f} N"
        return (f"phase {self.name!r}: {self.duration:.3f} s, ended by {self.ended_by}; "
                f"final pose error {pos}, {ang}; peak force {force}")


@dataclass
class TaskSetup:
    """Everything a task run needs, built and reset at the start configuration."""

    script: TaskScript
    plant: Plant
    controller: RateController
    junction: SummingJunction
    runner: ClosedLoopRunner
    sensor: ForceTorqueSensor | None
    sensor_name: str | None
    meter: ForceSource | None
    q0: np.ndarray

    @property
    def steps(self) -> int:
        """Upper bound of the control steps (all phases to their timeouts)."""
        return sum(max(1, round(p.timeout / self.plant.control_period)) for p in self.script.phases)


def build_task(script: TaskScript) -> TaskSetup:
    """Build plant, arm, controller, sources, junction and runner of ``script``, reset at its start.

    Raises:
        TaskScriptError: a field whose value the plant or library rejects (named).
    """
    s = script.scenario
    prefix = s.arm
    with _as_task_error():
        arm = scenario_arm(s)  # a shipped or external model, or a robot file; its MRF set
    outside = (s.start < arm.q_min) | (s.start > arm.q_max)
    if np.any(outside):
        j = int(np.flatnonzero(outside)[0])
        raise _error("robot.start", f"puts joint {arm.joint_names[j]!r} at {s.start[j]:.6g} rad, outside its limits")
    q0 = seeded_start(s, arm)
    with _as_task_error():
        plant = scenario_plant(s, arm)  # the shipped model's plant, or the robot file's (docs/plant.md)
    resolver = (QPResolver(rho=s.rho, singular_threshold=s.singular_threshold) if s.mode == "qp"
                else ReferenceResolver(s.singular_threshold))
    controller = RateController(arm, resolver, plant.control_period, arm.configuration(q0, "robot.start"))
    sensor = sensor_name = None
    if arm.has_frame(f"{prefix}ft_sensor") and f"{prefix}ft_sensor" in _site_names(plant):
        sensor = ForceTorqueSensor(plant, prefix, bias=s.ft_bias, noise_std=s.ft_noise, seed=s.seed)
        sensor_name = f"{prefix}ft"
    built: list[RateSource] = []
    cameras: dict[str, tuple[Camera, int]] = {}
    meter = None
    for cfg in script.sources.values():
        src = _build_source(cfg, plant, sensor)
        built.append(src)
        if cfg.name == "vision":
            cameras[src.name] = _vision_camera(src, cfg, plant, prefix)
        if isinstance(src, ForceSource):
            meter = _build_source(cfg, plant, sensor)  # type: ignore[assignment]
            meter.name = "force.meter"
    if meter is None and sensor is not None:
        meter = ForceSource.from_tool_load(sensor.tool, 0.0, sensor=f"{prefix}ft_sensor", timeout=None,
                                           name="force.meter")
    junction = SummingJunction(built)
    sensors = {sensor_name: sensor} if sensor is not None and sensor_name is not None else {}
    runner = ClosedLoopRunner(plant, controller, junction, sensors=sensors, mrf_site=None,
                              force_sensor=sensor_name if "force" in script.sources else None, cameras=cameras,
                              meta={**s.meta(), "task_script": script.name, "source_file": script.source_file})
    runner.start(q0)
    return TaskSetup(script, plant, controller, junction, runner, sensor, sensor_name, meter, q0)


def _vision_camera(src: RateSource, cfg: SourceConfig, plant: Plant, prefix: str) -> tuple[Camera, int]:
    """The arm's camera for a vision source, and its reference view from the stored image."""
    import cv2

    cam_cfg = cfg.settings["camera"]
    try:
        camera = Camera(plant, prefix, width=cam_cfg["width"], height=cam_cfg["height"])
    except QprateError as exc:
        raise _error("sources.vision", f"cannot render the arm's camera: {exc}") from exc
    bgr = cv2.imread(str(cam_cfg["reference_image"]), cv2.IMREAD_COLOR)
    if bgr is None:
        raise _error("sources.vision.reference_image", "is not a readable image file")
    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    if rgb.shape[:2] != (camera.intrinsics.height, camera.intrinsics.width):
        raise _error("sources.vision.reference_image",
                     f"is {rgb.shape[1]}x{rgb.shape[0]} px; the camera renders {cam_cfg['width']}x{cam_cfg['height']}")
    try:
        src.set_reference(rgb, camera.intrinsics)  # type: ignore[attr-defined]
    except QprateError as exc:
        raise _error("sources.vision.reference_image", f"shows no usable target: {exc}") from exc
    return camera, cam_cfg["every"]


def _site_names(plant: Plant) -> set[str]:
    return {plant.model.site(i).name for i in range(plant.model.nsite)}


def _build_source(cfg: SourceConfig, plant: Plant, sensor: ForceTorqueSensor | None) -> RateSource:
    st = cfg.settings
    if cfg.name == "position":
        return PositionSource(pin.SE3.Identity(), cfg.gains, max_linear=st["max_linear"],
                              max_angular=st["max_angular"], orientation=st["orientation"], enabled=False)
    if cfg.name == "joystick":
        return JoystickSource(cfg.gains, coords=st["coords"], mode=st["mode"], pose_mode=st["pose_mode"],
                              pose_scale=st["pose_scale"], deadband=st["deadband"], timeout=st["timeout"],
                              max_rate_change=st.get("max_rate_change"), enabled=False)
    if cfg.name == "force":
        if st["tool"] is None:
            if sensor is None:
                raise _error("sources.force.tool", "cannot be taken from the plant: it has no F/T sensor")
            mass, com = sensor.tool.mass, sensor.tool.com
        else:
            mass, com = st["tool"]
        return ForceSource(cfg.gains, sensor=st["sensor"], tool_mass=mass, tool_com=com, timeout=st["timeout"],
                           enabled=False)
    module = importlib.import_module("qprate.sources.vision")
    factory = getattr(module, "VisionSource", None)
    if factory is None:
        raise _error("sources.vision", "qprate.sources.vision has no VisionSource class")
    try:
        src = factory(gains=cfg.gains, **{k: v for k, v in st.items() if k != "camera"})
    except (TypeError, QprateError) as exc:
        raise _error("sources.vision", f"cannot build a VisionSource from these settings: {exc}") from exc
    src.enabled = False
    return src


def run_task(setup: TaskSetup, *, progress: Callable[[int], None] | None = None,
             on_phase: Callable[[PhaseOutcome], None] | None = None) -> list[PhaseOutcome]:
    """Execute every phase of the task against the plant, in order.

    Args:
        setup: from :func:`build_task` (at its start configuration).
        progress: called with 1 after each control step.
        on_phase: called with each phase's outcome as it ends.

    Returns:
        One :class:`PhaseOutcome` per phase.
    """
    machine: PhaseMachine[Phase, PhaseOutcome] = PhaseMachine(
        {"sources": lambda k, phase: _run_phase(setup, phase, progress)})
    return machine.run(setup.script.phases, on_phase=on_phase).results


def _run_phase(setup: TaskSetup, phase: Phase, progress: Callable[[int], None] | None) -> PhaseOutcome:
    """Phase kind ``"sources"``: switch, set gains, frames and targets, step until an end condition holds."""
    script, runner, junction, arm, plant = setup.script, setup.runner, setup.junction, setup.runner.arm, setup.plant
    period = plant.control_period
    arm.update(arm.configuration(plant.read_joints(arm), "encoder readings"))
    if phase.mrf is not None:
        arm.set_mrf(phase.mrf)
    if phase.crf is not None:
        arm.set_crf(phase.crf)
    arm.update(arm.configuration(plant.read_joints(arm), "encoder readings"))
    t0 = plant.time
    junction.only(*phase.sources)
    if "position" in junction and phase.target is not None:
        pos = junction["position"]
        assert isinstance(pos, PositionSource)
        pos.set_target(arm.crf_T_mrf() if phase.target == "current" else phase.target)
    if "force" in junction and phase.force_desired is not None:
        force = junction["force"]
        assert isinstance(force, ForceSource)
        force.set_desired(phase.force_desired)
        if setup.meter is not None:
            setup.meter.set_desired(phase.force_desired)
    if "joystick" in junction:
        js = junction["joystick"]
        assert isinstance(js, JoystickSource)
        js.reset()
        js.provider = phase.joystick.shifted(t0) if phase.joystick is not None else None
    schedules: list[tuple[RateSource, GainSchedule, np.ndarray]] = []
    for src in junction:
        sched = phase.gains.get(src.name)
        if sched is None:
            src.set_gains(script.sources[src.name].gains)
        else:
            buf = np.zeros(6)
            src.set_gains(sched.at(0.0, buf))
            if not sched.constant:
                schedules.append((src, sched, buf))

    def pre_step(k: int, t: float) -> None:
        for src, sched, buf in schedules:
            src.set_gains(sched.at(t - t0, buf))

    n = max(1, round(phase.timeout / period))
    wrench = np.full((n, 6), np.nan)
    ended = ["timeout"]
    until = _phase_until(phase, setup, t0, wrench, ended)
    log = runner.run(phase.timeout, until, progress=progress, pre_step=pre_step if schedules else None)
    wrench = wrench[: log.steps]
    err = log.pose_error()[-1] if "position" in junction and log.has_target else np.full(2, np.nan)
    peak = float(np.nanmax(np.linalg.norm(wrench[:, :3], axis=1))) if np.isfinite(wrench).any() else math.nan
    return PhaseOutcome(phase.name, t0, log.steps * period, ended[0], float(err[0]), float(err[1]), peak,
                        wrench, log)


def _phase_until(phase: Phase, setup: TaskSetup, t0: float, wrench: np.ndarray,
                 ended: list[str]) -> Callable[[RunState], bool]:
    """The stop condition of a phase: records the wrench per step and which condition held."""
    period = setup.plant.control_period
    meter, label = setup.meter, setup.sensor_name
    pos = setup.junction["position"] if "position" in setup.junction else None
    holds = {c.label: Hold(round(c.hold / period) + 1) for c in phase.end if c.kind == "pose"}
    s_wrench = np.zeros(6)

    def until(state: RunState) -> bool:
        k = state.step
        arm = state.arm
        if meter is not None and label is not None:
            meter.set_wrench(state.wrenches[label], state.time)
            wrench[k] = meter.applied_wrench(arm)
            np.negative(meter.compensated(arm), out=s_wrench)
        for c in phase.end:
            if c.kind == "time":
                hit = state.time + period - t0 >= c.after - _TIME_EPS
            elif c.kind == "pose":
                assert isinstance(pos, PositionSource)
                des = pos.target
                cur = arm.crf_T_mrf()
                inside = (np.linalg.norm(des.translation - cur.translation) <= c.position_tolerance
                          and np.linalg.norm(pin.log3(cur.rotation.T @ des.rotation)) <= c.orientation_tolerance)
                hit = holds[c.label].update(bool(inside))
            else:
                value = wrench[k, c.axis] if c.frame == "mrf" else s_wrench[c.axis]
                hit = bool(value > c.above)
            if hit:
                ended[0] = c.label
                return True
        return False

    return until


__all__ = ["PhaseOutcome", "TaskSetup", "build_task", "run_task"]
