"""What the operator station drives: one arm in the MuJoCo plant, with the operator's two stick sources.

A *rig* is the plant, the controller behind the safety layer and the summing junction of
one task, plus the operator's sources (``docs/operator.md``):

* ``"joystick"``: a rate-mode :class:`~qprate.sources.joystick.JoystickSource` (CRF axes,
  ``Xdot = K_HC u``), fed by the page's dead-man sticks, keys and gamepad;
* ``"gizmo"``: an absolute pose-mode :class:`~qprate.sources.joystick.JoystickSource`
  (World input axes, unit ``pose_scale``): the 3-D gizmo's move from where the drag began
  becomes a desired pose, tracked with the gain ``K_HC`` [1/s].

Both add to the autonomous sources in the summing junction (the paper's shared control): a
released stick contributes zero and the autonomous target is still reached. Each source's
watchdog (``timeout``) zeroes a stick whose samples stop.

:class:`ArmRig` is one arm from a scenario file (:mod:`qprate.sim.scenario`: the position
controller to its target) or a single-arm task script (:mod:`qprate.tasks.script`: its
declared sources, the first phase's switches and the first target a phase sets; the
script's own joystick trace is replaced by the operator). Per control step at time ``t`` on
the session's clock [s]: encoders, F/T reading to the force sources, junction, the
:class:`~qprate.safety.SafeController` (halt latch, singularity filter, 250 mm/s speed cap),
servo references, one plant step. Frames: World = CRF unless the task sets it; units SI.

The dual-arm beam cell is the other rig, :class:`~qprate.operator.cell_rig.CellRig`; both
offer what :class:`~qprate.operator.session.OperatorSession` and the page use: ``step(t)``,
``report()``, ``frames()``, ``operator_rate``, ``safety_scale``, ``mrf_position()``, ``commanded()``, the operator's
``joystick`` and ``gizmo``, ``arm`` (whose MRF the gizmo anchors on), the settings
(``set_enabled``, ``is_enabled``, ``set_gains``, ``set_mode``, ``halt``, ``reset_halt``,
``halted``) and ``close()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..control import RateController
from ..errors import InvalidParameterError, TaskScriptError
from ..resolvers import QPResolver, ReferenceResolver
from ..safety import SafeController, SafeStep, SafetyState
from ..sources import ForceReflection, ForceSource, JoystickSource, PositionSource, SummingJunction
from ..sources.reflection import HAND_CONTROLLER_HOME
from .controls import check_mode, check_pose_gains, check_rate_gains

#: Names of the operator's sources in every rig's junction.
OPERATOR_SOURCES = ("joystick", "gizmo")
#: Default rate gain ``K_HC`` of the operator's stick [m/s, rad/s per unit].
DEFAULT_RATE_GAINS = np.array([0.1, 0.1, 0.1, 0.5, 0.5, 0.5])
#: Default gain of the gizmo's pose error [1/s].
DEFAULT_POSE_GAINS = np.full(6, 2.0)
#: Default watchdog of the operator's sources [s] (the page streams at 20 Hz).
DEFAULT_TIMEOUT = 0.25
#: Default dead band of the operator's stick [device units].
DEFAULT_DEADBAND = 0.05
#: Reflected force at which the page's force bar is full [N].
REFLECTION_FULL_SCALE = 30.0
#: Where a browser's camera starts, ``(position, look_at)`` in World [m].
ARM_VIEW = ((1.85, -0.95, 1.1), (0.65, 0.25, 0.35))


def operator_sources(timeout: float = DEFAULT_TIMEOUT, deadband: float = DEFAULT_DEADBAND,
                     rate_gains: np.ndarray | None = None) -> tuple[JoystickSource, JoystickSource]:
    """The operator's rate stick and pose gizmo (module doc), enabled, with watchdog ``timeout`` [s].

    Raises:
        InvalidParameterError / SettingRangeError: a bad timeout, dead band or gain.
    """
    k = check_rate_gains(DEFAULT_RATE_GAINS if rate_gains is None else rate_gains)
    stick = JoystickSource(k, name="joystick", coords="crf", mode="rate", deadband=deadband, timeout=timeout,
                           max_rate_change=2.0)
    gizmo = JoystickSource(DEFAULT_POSE_GAINS, name="gizmo", coords="world", mode="pose", pose_mode="absolute",
                           pose_scale=1.0, timeout=timeout)
    return stick, gizmo


def set_operator_gains(stick: JoystickSource, gizmo: JoystickSource, name: str, gains: np.ndarray) -> np.ndarray:
    """Replace the gains of the operator's ``"joystick"`` or ``"gizmo"`` (validated against the page's ranges).

    Returns:
        The gains set, ``(6,)``.

    Raises:
        InvalidParameterError / SettingRangeError: not an operator source, or a gain out of range.
    """
    if name == "joystick":
        k = check_rate_gains(gains)
        stick.set_gains(k)
    elif name == "gizmo":
        k = check_pose_gains(gains)
        gizmo.set_gains(k)
    else:
        raise InvalidParameterError(f"the page sets the gains of {list(OPERATOR_SOURCES)} only; got {name!r}")
    return k


@dataclass(frozen=True)
class ArmStatus:
    """One arm's line of the status (a cell has one per arm).

    Attributes:
        name: the arm's label.
        safety: its :class:`~qprate.safety.SafetyState` name of the last step.
        singularity: ``"NORMAL"``, ``"DECELERATE"``, ``"HALT"`` or ``"n/a"``.
        sigma_min: smallest singular value of its task Jacobian (NaN before a solved step).
        speed_scale: the factor the safety layer scaled its rates by (1: none).
        force: norm of the force on its tool from the environment, gravity-compensated [N].
        active_bounds: its joints at a rate bound.
    """

    name: str
    safety: str
    singularity: str
    sigma_min: float
    speed_scale: float
    force: float
    active_bounds: int


@dataclass(frozen=True)
class ArmFrames:
    """Where the page draws one arm's frames and wrench (World, [m]; a copy per call).

    Attributes:
        world_T_mrf / world_T_crf: ``(4, 4)`` poses of the MRF and the CRF.
        world_T_target: ``(4, 4)`` the autonomous target in World, or None.
        sensor_position: ``(3,)`` origin of the F/T sensor S, or None without a sensor.
        force_world: ``(3,)`` the environment's force on the tool, World axes [N] (zeros without a sensor).
        reflected_world: ``(3,)`` the force reflected to the operator's grip (``K_FR`` times the
            contact force), World axes [N]; the grip stands for the MRF.
    """

    world_T_mrf: np.ndarray
    world_T_crf: np.ndarray
    world_T_target: np.ndarray | None
    sensor_position: np.ndarray | None
    force_world: np.ndarray
    reflected_world: np.ndarray


@dataclass(frozen=True)
class RigReport:
    """The state of a rig after its last step (what the page shows; module doc).

    Attributes:
        time: the step's time on the session clock [s].
        plant_time: MuJoCo time [s].
        pose_error: ``(|e_p| [m], |e_o| [rad])`` to the autonomous target (NaN without one).
        force: norm of the sensed contact force [N] (largest over the arms).
        sigma_min: smallest singular value of the task Jacobian (smallest over the arms).
        active_bounds: joints at a rate bound (over the arms).
        statuses: source name -> status (``"ok"``, ``"disabled"``, ``"stale"``, ``"no_input"``, ...).
        enabled: source name -> switch.
        safety: the safety layer's :class:`~qprate.safety.SafetyState` name.
        singularity: ``"NORMAL"``, ``"DECELERATE"``, ``"HALT"`` or ``"n/a"``.
        halted: the halt latch.
        mode: the resolver mode (``"qp"`` or ``"reference"``).
        operator_rate: ``(6,)`` the operator's contribution (joystick + gizmo), CRF axes [m/s, rad/s].
        reflection: ``(6,)`` reflected grip wrench ``K_FR F`` [N, N m] (grip = MRF axes).
        reflection_torques: Eq. 6 hand-controller torques [N m].
        reflection_saturation: the torque saturation factor (1 when not saturated).
        arms: per arm, its :class:`ArmStatus`.
        task: what the task is doing (a cell: the running phase, or how the phases ended).
    """

    time: float
    plant_time: float
    pose_error: tuple[float, float]
    force: float
    sigma_min: float
    active_bounds: int
    statuses: dict[str, str]
    enabled: dict[str, bool]
    safety: str
    singularity: str
    halted: bool
    mode: str
    operator_rate: np.ndarray
    reflection: np.ndarray
    reflection_torques: np.ndarray
    reflection_saturation: float
    arms: tuple[ArmStatus, ...] = ()
    task: str = ""


def _resolver(mode: str, rho: float, threshold: float) -> Any:
    return QPResolver(rho=rho, singular_threshold=threshold) if mode == "qp" else ReferenceResolver(threshold)


def _homogeneous(pose: pin.SE3) -> np.ndarray:
    return np.array(pose.homogeneous, dtype=float)


class ArmRig:
    """One arm of a scenario or single-arm task script, driven in real time (module doc).

    Args:
        kind: ``"scenario"`` or ``"task"``.
        source: a shipped name or the path of a TOML file.
        timeout: watchdog of the operator's sources [s].
        deadband: dead band of the operator's stick [device units].

    Raises:
        ScenarioError / TaskScriptError: the file (named field).
        InvalidParameterError: an unknown ``kind``, a task script for a cell, or bad settings.
    """

    def __init__(self, kind: str, source: str | Path, *, timeout: float = DEFAULT_TIMEOUT,
                 deadband: float = DEFAULT_DEADBAND) -> None:
        self.kind = kind
        self.joystick, self.gizmo = operator_sources(timeout, deadband)
        if kind == "scenario":
            self._from_scenario(source)
        elif kind == "task":
            self._from_task(source)
        else:
            raise InvalidParameterError(f"rig kind {kind!r} unknown; allowed: 'scenario', 'task'")
        self.arm = self.controller.arm
        self.dt = self.plant.control_period
        self.name = self.scenario.name
        self.reflection = ForceReflection(gains=1.0)
        self.safe = SafeController(self.controller)
        self.mode = self.scenario.mode
        self.last: SafeStep | None = None
        self.t = 0.0
        self._wrench = np.zeros(6)
        self._op_rate = np.zeros(6)
        self.arm.update(self.plant.read_joints(self.arm))
        self._mrf_pos = np.array(self.arm.world_T_mrf.translation, dtype=float)
        self.statuses: dict[str, str] = {n: "no_input" for n in self.junction.names}
        self.view = ARM_VIEW

    # ------------------------------------------------------------------ building
    def _from_scenario(self, source: str | Path) -> None:
        from ..resources import scenario_file
        from ..sim.scenario import build, load_scenario

        setup = build(load_scenario(scenario_file(source)))
        self.scenario = setup.scenario
        self.plant, self.controller, self.sensor, self.q0 = setup.plant, setup.controller, setup.sensor, setup.q0
        self.position: PositionSource | None = setup.source
        self.junction = SummingJunction([setup.source, self.joystick, self.gizmo])
        self.meter = ForceSource.from_tool_load(self.sensor.tool, 0.0, sensor=f"{self.scenario.arm}ft_sensor",
                                                timeout=None, name="force.meter")

    def _from_task(self, source: str | Path) -> None:
        from ..resources import task_file
        from ..tasks.script import load_task_script
        from ..tasks.single import build_task

        script = load_task_script(task_file(source))
        setup = build_task(script)
        self.scenario = script.scenario
        self.plant, self.controller, self.sensor, self.q0 = setup.plant, setup.controller, setup.sensor, setup.q0
        autonomous = [s for s in setup.junction if s.name != "joystick"]
        if "joystick" in script.sources:
            try:
                self.joystick.set_gains(check_rate_gains(script.sources["joystick"].gains))
            except InvalidParameterError as exc:
                raise TaskScriptError(f"task script field 'sources.joystick.gains' is outside the operator page's "
                                      f"range: {exc}", "sources.joystick.gains") from exc
        self.junction = SummingJunction([*autonomous, self.joystick, self.gizmo])
        first = script.phases[0]
        for s in autonomous:
            s.enabled = s.name in first.sources
            s.set_gains(script.sources[s.name].gains)
        arm = self.controller.arm
        arm.update(self.plant.read_joints(arm))
        if first.mrf is not None:
            arm.set_mrf(first.mrf)
        if first.crf is not None:
            arm.set_crf(first.crf)
        arm.update(self.plant.read_joints(arm))
        self.position = self.junction["position"] if "position" in self.junction else None  # type: ignore[assignment]
        target = next((p.target for p in script.phases if p.target is not None), None)
        if self.position is not None:
            self.position.set_target(arm.crf_T_mrf() if target is None or target == "current" else target)
        force = self.junction["force"] if "force" in self.junction else None
        force_desired = next((p.force_desired for p in script.phases if p.force_desired is not None), None)
        if isinstance(force, ForceSource) and force_desired is not None:
            force.set_desired(force_desired)
        if self.sensor is None or setup.meter is None:
            raise TaskScriptError("the operator station needs an arm with an F/T sensor (force reflection)", "robot")
        self.meter = setup.meter

    # ------------------------------------------------------------------ settings
    @property
    def switchable(self) -> tuple[str, ...]:
        """The junction's sources, in summing order (the page switches them)."""
        return self.junction.names

    def set_enabled(self, name: str, on: bool) -> None:
        """Switch a source of the junction (raises :class:`~qprate.errors.UnknownSourceError`)."""
        self.junction.set_enabled(name, on)

    def is_enabled(self, name: str) -> bool:
        """Whether source ``name`` of the junction is switched on."""
        return bool(self.junction[name].enabled)

    def set_gains(self, name: str, gains: np.ndarray) -> np.ndarray:
        """Replace an operator source's gains (:func:`set_operator_gains`); returns them."""
        return set_operator_gains(self.joystick, self.gizmo, name, gains)

    @property
    def halted(self) -> bool:
        """Whether the safety layer's halt latch is set."""
        return self.safe.halted

    def close(self) -> None:
        """Nothing to release (a rig's common interface)."""

    def set_mode(self, mode: str) -> None:
        """Switch the resolver (``"qp"`` or ``"reference"``) at the commanded angles; the halt latch carries over."""
        mode = check_mode(mode)
        if mode == self.mode:
            return
        halted = self.safe.halted
        s = self.scenario
        ctl = RateController(self.arm, _resolver(mode, s.rho, s.singular_threshold), self.dt, self.safe.q_cmd)
        safe = SafeController(ctl)
        if halted:
            safe.halt(self.plant.read_joints(self.arm))
        self.controller, self.safe, self.mode = ctl, safe, mode

    def halt(self) -> None:
        """Set the halt latch, holding the measured angles at once."""
        self.safe.halt(self.plant.read_joints(self.arm))

    def reset_halt(self) -> None:
        """Release the halt latch (motion resumes through the safety layer's ramp)."""
        self.safe.reset_halt()

    # ------------------------------------------------------------------ stepping
    def step(self, t: float) -> SafeStep:
        """One control period at time ``t`` on the session clock [s] (module doc)."""
        plant, arm = self.plant, self.arm
        q = plant.read_joints(arm)
        arm.update(q)
        self._mrf_pos[:] = arm.world_T_mrf.translation
        self.sensor.read(out=self._wrench)
        self.meter.set_wrench(self._wrench, t)
        for src in self.junction:
            if isinstance(src, ForceSource):
                src.set_wrench(self._wrench, t)
        rec = self.junction.step(arm, t)
        res = self.safe.step(rec.total, rec.coords, q_measured=q, t=t)
        np.add(rec.rate_of("joystick"), rec.rate_of("gizmo"), out=self._op_rate)
        if rec.coords != "crf":
            from ..sources.base import change_coords

            self._op_rate[:] = change_coords(arm, self._op_rate, rec.coords, "crf")
        self.statuses = dict(zip(rec.names, rec.status, strict=True))
        plant.command(res.q_cmd, arm)
        plant.step()
        self.last, self.t = res, t
        return res

    # ------------------------------------------------------------------ reports
    @property
    def operator_rate(self) -> np.ndarray:
        """``(6,)`` the operator's contribution of the last step, CRF axes [m/s, rad/s] (a copy)."""
        return self._op_rate.copy()

    def mrf_position(self) -> np.ndarray:
        """``(3,)`` the MRF origin in World at the last step's encoders [m] (a copy)."""
        return self._mrf_pos.copy()

    def commanded(self) -> list[np.ndarray]:
        """Per arm, the ``(nq,)`` commanded joint angles after the last step [rad] (copies)."""
        return [np.array(self.safe.q_cmd, dtype=float)]

    @property
    def safety_scale(self) -> float:
        """The safety layer's factor on the last step's command: resume ramp times speed cap (0 when held)."""
        res = self.last
        if res is None or res.state in (SafetyState.HALTED, SafetyState.WATCHDOG_STOP):
            return 0.0
        return float(res.ramp * res.speed_scale)

    def report(self) -> RigReport:
        """The state after the last step (the kinematics at the current encoders)."""
        arm = self.arm
        arm.update(self.plant.read_joints(arm))
        err = (math.nan, math.nan)
        if self.position is not None:
            e = self.position.error(arm)
            err = (float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:])))
        contact = self.meter.contact_wrench(arm)
        grip = self.reflection.gains * contact
        tau = self.reflection.torques(HAND_CONTROLLER_HOME, contact)
        res = self.last
        sol = None if res is None else res.solution
        active = 0 if sol is None or sol.active_lower.size == 0 else int(np.sum(sol.active_lower | sol.active_upper))
        sing = "n/a" if res is None or res.singularity is None else res.singularity.level.name
        sigma = math.nan if sol is None else float(sol.sigma_min)
        safety = "NORMAL" if res is None else res.state.name
        arm_line = ArmStatus(self.scenario.arm.rstrip("_") or "arm", safety, sing, sigma,
                             1.0 if res is None else float(res.speed_scale), float(np.linalg.norm(contact[:3])), active)
        return RigReport(
            time=self.t, plant_time=self.plant.time, pose_error=err, force=float(np.linalg.norm(contact[:3])),
            sigma_min=sigma, active_bounds=active,
            statuses=dict(self.statuses), enabled={s.name: s.enabled for s in self.junction},
            safety=safety, singularity=sing, halted=self.safe.halted,
            mode=self.mode, operator_rate=self._op_rate.copy(), reflection=grip, reflection_torques=tau,
            reflection_saturation=self.reflection.saturation, arms=(arm_line,))

    def frames(self) -> list[ArmFrames]:
        """The arm's frames and wrench in World (see :class:`ArmFrames`)."""
        arm = self.arm
        arm.update(self.plant.read_joints(arm))
        mrf, crf = arm.world_T_mrf, arm.world_T_crf
        target = None if self.position is None else _homogeneous(crf * self.position.target)
        contact = self.meter.contact_wrench(arm)
        rot = mrf.rotation
        sensor = self.plant.data.site_xpos[self.sensor.site_id].copy()
        return [ArmFrames(_homogeneous(mrf), _homogeneous(crf), target, sensor, rot @ contact[:3],
                          rot @ (self.reflection.gains[:3] * contact[:3]))]
