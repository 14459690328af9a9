"""The closed loop: encoders -> Pinocchio kinematics -> summing junction -> resolver -> servo references.

Per control step ``k`` at plant time ``t_k`` [s]:

1. read the encoders ``q`` of the arm (:meth:`~qprate.sim.plant.Plant.read_joints`) and the
   F/T sensors; the reading of the arm's own sensor is handed to every
   :class:`~qprate.sources.force.ForceSource` of the junction (``set_wrench(w, t_k)``);
2. update the arm's Pinocchio kinematics at ``q``, call the optional per-step hook (task
   phases schedule gains there) and step the
   :class:`~qprate.sources.junction.SummingJunction` at ``t_k``: every enabled source
   contributes its MRF twist, the junction sums them in its common coordinates (each
   source applies its own gains and switch);
3. :meth:`qprate.RateController.step` resolves the sum (QP or reference mode) and
   integrates the commanded joint angles;
4. log the row (each source's contribution and status, the sum, see :mod:`qprate.sim.log`),
   stop if ``until`` says so;
5. hand the commanded angles to the servos and advance the plant one control period.

Every source sees the plant time, so joystick watchdogs, scripted traces and F/T
time-outs run on simulated time and a run is deterministic.

Joint coordinates: the plant's encoders and servo references are joint angles ``(nv,)``
[rad]; the controller's configurations are Pinocchio's ``(nq,)``. For an arm with
continuous joints (``nq > nv``: ``(cos, sin)`` per continuous joint, an unlimited hinge in
the plant) the runner converts both ways (:meth:`qprate.Arm.configuration`,
:meth:`qprate.Arm.joint_coordinates`) and unwraps each commanded continuous angle to
within pi of the previous servo reference, so the hinge never sees a 2 pi jump; the log
holds joint angles. For every other arm ``nq == nv`` and nothing is converted. The MuJoCo pose of the
MRF-equivalent site is logged beside the Pinocchio MRF pose, so a run checks the
controller's kinematics against the plant's at every step.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._checks import positive_scalar
from ..arm import Arm
from ..control import RateController
from ..errors import PlantError
from ..sources import ForceSource, PositionSource, Source
from ..sources.base import RateSource, rotation_between
from ..sources.junction import JunctionRecord, SummingJunction
from .camera import Camera
from .log import STR_DTYPE, RunLog
from .plant import Plant, PlantArm
from .sensors import ForceTorqueSensor

#: What a runner accepts as its input: a junction, one source, or sources in summing order.
SourceSpec = SummingJunction | RateSource | Source | Sequence[RateSource | Source]


@dataclass
class RunState:
    """What a stop condition sees after each logged step.

    Attributes:
        step: index ``k`` of the step just logged.
        time: its measurement time [s].
        q: ``(nv,)`` encoder readings [rad].
        q_cmd: ``(nv,)`` commanded joint angles after the step [rad].
        xdot: ``(6,)`` commanded MRF twist, CRF coordinates [m/s, rad/s].
        arm: the arm, updated at ``q``.
        wrenches: sensor name -> ``(6,)`` F/T reading [N, N m].
        log: the log so far (rows ``0..step`` are filled).
        record: the junction's record of the step (contributions in its coordinates).
    """

    step: int
    time: float
    q: np.ndarray
    q_cmd: np.ndarray
    xdot: np.ndarray
    arm: Arm
    wrenches: dict[str, np.ndarray] = field(default_factory=dict)
    log: RunLog | None = None
    record: JunctionRecord | None = None


def as_junction(sources: SourceSpec) -> SummingJunction:
    """The summing junction of a runner's ``sources`` argument.

    Args:
        sources: a :class:`~qprate.sources.junction.SummingJunction` (used as is), one
            source (``RateSource`` or an object with ``name`` and ``rate(arm)``), or a
            sequence of them in summing order (a junction is built, CRF coordinates).

    Raises:
        PlantError: an entry that is no source, or repeated source names.
    """
    if isinstance(sources, SummingJunction):
        return sources
    if isinstance(sources, RateSource) or (not isinstance(sources, Sequence) and hasattr(sources, "rate")):
        sources = [sources]  # type: ignore[list-item]
    if not isinstance(sources, Sequence):
        raise PlantError(f"sources must be a SummingJunction, a source or a sequence of sources; got {sources!r}")
    for i, src in enumerate(sources):
        if not isinstance(getattr(src, "name", None), str) or not callable(getattr(src, "rate", None)):
            raise PlantError(f"source {i} must have a str 'name' and a method 'rate(arm) -> (6,)'")
    names = [s.name for s in sources]
    if len(set(names)) != len(names):
        raise PlantError(f"source names must be distinct; got {names}")
    return SummingJunction(sources)


class ClosedLoopRunner:
    """Runs a :class:`qprate.RateController` against a :class:`~qprate.sim.plant.Plant`.

    Args:
        plant: the plant; reset it to the controller's start configuration first
            (:meth:`start` does both).
        controller: its ``dt`` must equal the plant's control period.
        sources: a :class:`~qprate.sources.junction.SummingJunction` (its switches and
            gains may change between and during runs), one source, or the sources in
            summing order (names distinct; a CRF junction is built), see
            :func:`as_junction`.
        sensors: F/T sensors to log, by name (e.g. ``{"ft": ForceTorqueSensor(plant)}``);
            none by default.
        mrf_site: MuJoCo site that coincides with the MRF (e.g. ``"tool_tip"``); None to
            log the plant-side MRF as the ``{prefix}wrist`` site composed with the arm's
            ``Wrist_T_MRF`` (the choice when the MRF changes during a task).
        force_sensor: name in ``sensors`` of the arm's own sensor, whose reading feeds the
            junction's force sources; None for the sensor of the arm's prefix, which is
            created (and logged as ``{prefix}ft``) if ``sensors`` holds none and the
            junction has a force source.
        meta: extra JSON-serialisable description stored in the log.
        cameras: vision-source name -> ``(camera, every)``: while that source is enabled, the
            camera renders every ``every`` control steps and the image goes to the source's
            ``set_image(image, t, intrinsics)`` before the junction is stepped.

    Raises:
        PlantError: period mismatch, arm joints the plant does not servo, unknown site,
            malformed or duplicate sources, unknown ``force_sensor``.
    """

    def __init__(
        self,
        plant: Plant,
        controller: RateController,
        sources: SourceSpec,
        *,
        sensors: Mapping[str, ForceTorqueSensor] | None = None,
        mrf_site: str | None = None,
        force_sensor: str | None = None,
        meta: Mapping[str, Any] | None = None,
        cameras: Mapping[str, tuple[Camera, int]] | None = None,
    ) -> None:
        if abs(controller.dt - plant.control_period) > 1e-9 * plant.control_period:
            raise PlantError(
                f"controller dt = {controller.dt:g} s differs from the plant's control period "
                f"{plant.control_period:g} s; build both from the same rate"
            )
        self.plant = plant
        self.controller = controller
        self.arm = controller.arm
        self.index = plant.joint_index(self.arm)
        self.plant_arm = self._plant_arm()
        self.junction = as_junction(sources)
        for label, sensor in (sensors or {}).items():
            if not isinstance(label, str) or not isinstance(sensor, ForceTorqueSensor):
                raise PlantError(f"sensors must map names to ForceTorqueSensor objects; got {label!r}: "
                                 f"{type(sensor).__name__}")
        self.sensors = dict(sensors or {})
        if force_sensor is not None and force_sensor not in self.sensors:
            raise PlantError(f"force_sensor {force_sensor!r} is not among the sensors {list(self.sensors)}")
        self.force_sensor = force_sensor
        self.mrf_site = mrf_site
        self._site_id = plant.site_id(mrf_site) if mrf_site is not None else plant.site_id(
            self.plant_arm.site("wrist"))
        self.meta = dict(meta or {})
        self.cameras: list[tuple[RateSource, Camera, int]] = []
        for name, (camera, every) in (cameras or {}).items():
            if name not in self.junction or not callable(getattr(self.junction[name], "set_image", None)):
                raise PlantError(f"cameras names {name!r}, which is no image-fed source of the junction")
            if not isinstance(every, int) or every < 1:
                raise PlantError(f"camera of {name!r} must render every whole number >= 1 of steps; got {every!r}")
            self.cameras.append((self.junction[name], camera, every))

    @property
    def sources(self) -> tuple[RateSource, ...]:
        """The junction's sources, in summing order."""
        return tuple(self.junction)

    def _plant_arm(self) -> PlantArm:
        wanted = set(self.arm.joint_names)
        for pa in self.plant.arms.values():
            if set(pa.joints) == wanted:
                return pa
        raise PlantError(f"no arm of the plant has exactly the joints of {self.arm.name!r}: {self.arm.joint_names}")

    def start(self, q0: np.ndarray) -> None:
        """Reset the plant and the controller to ``q0``, at rest.

        Args:
            q0: joint angles ``(nv,)`` [rad] (arm joint order), or a configuration ``(nq,)``
                of an arm with continuous joints.

        Raises:
            PlantError: another shape, or angles outside the plant's joint ranges.
        """
        arm = self.arm
        if arm.nq == arm.nv:
            theta, config = q0, q0
        else:
            q = np.asarray(q0, dtype=float)
            if q.shape not in ((arm.nv,), (arm.nq,)):
                raise PlantError(f"q0 must be ({arm.nv},) joint angles or an ({arm.nq},) configuration; "
                                 f"got shape {q.shape}")
            config = arm.configuration(q, "q0") if q.shape == (arm.nv,) else arm.check_configuration(q, "q0")
            theta = arm.joint_coordinates(config) if q.shape == (arm.nq,) else q
        self.plant.reset(theta, arm)
        self.controller.reset(config)

    def _servo_angles(self, q_cmd: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Joint angles ``(nv,)`` of a commanded configuration, continuous ones within pi of ``reference``."""
        theta = self.arm.joint_coordinates(q_cmd)
        cont = self.arm.continuous
        step = theta[cont] - reference[cont]
        theta[cont] = reference[cont] + (step + np.pi) % (2.0 * np.pi) - np.pi
        return theta

    def _target(self) -> np.ndarray | None:
        found = [s for s in self.junction if isinstance(s, PositionSource)]
        for s in sorted(found, key=lambda s: not s.enabled):
            return s.target.homogeneous
        return None

    def _feed_sensor(self) -> str | None:
        """Name of the sensor whose reading feeds the force sources (created if needed), or None."""
        if not any(isinstance(s, ForceSource) for s in self.junction):
            return None
        if self.force_sensor is not None:
            return self.force_sensor
        prefix = self.plant_arm.prefix
        for label, sensor in self.sensors.items():
            if sensor.prefix == prefix:
                self.force_sensor = label
                return label
        label = f"{prefix}ft"
        self.sensors[label] = ForceTorqueSensor(self.plant, prefix)
        self.force_sensor = label
        return label

    def _site_pose(self, out: np.ndarray) -> None:
        d = self.plant.data
        out[:3, :3] = d.site_xmat[self._site_id].reshape(3, 3)
        out[:3, 3] = d.site_xpos[self._site_id]
        out[3] = (0.0, 0.0, 0.0, 1.0)
        if self.mrf_site is None:
            out[:] = out @ self.arm.wrist_T_mrf.homogeneous

    def run(
        self,
        duration: float,
        until: Callable[[RunState], bool] | None = None,
        *,
        progress: Callable[[int], None] | None = None,
        on_step: Callable[[], None] | None = None,
        pre_step: Callable[[int, float], None] | None = None,
    ) -> RunLog:
        """Run for ``duration`` [s] of simulated time, or until ``until(state)`` is true.

        Args:
            duration: simulated time [s], > 0; ``round(duration / period)`` steps at most.
            until: stop condition, checked after each logged step.
            progress: called with the number of steps just done (1) after each step.
            on_step: called after each plant step (e.g. a viewer's ``sync``).
            pre_step: called as ``pre_step(k, t_k)`` after the arm's update and the F/T
                hand-over, before the junction is stepped (e.g. gain scheduling).

        Returns:
            The log of the steps run (see :mod:`qprate.sim.log`).
        """
        duration = positive_scalar(duration, "duration")
        plant, ctrl, arm, junction = self.plant, self.controller, self.arm, self.junction
        steps = max(1, round(duration / plant.control_period))
        feed = self._feed_sensor()
        forces = [s for s in junction if isinstance(s, ForceSource)]
        names = junction.names
        log = RunLog.allocate(
            steps, arm.joint_names, arm.q_min, arm.q_max, arm.v_max,
            names, tuple(self.sensors), self._target(),
            {"control_rate": plant.control_rate, "timestep": plant.timestep, "arm": arm.name,
             "mrf_site": self.mrf_site, "model": plant.model_name, "junction_coords": junction.coords,
             **self.meta},
        )
        a = log.arrays
        t_arr, q_arr, qc_arr, qd_arr = a["time"], a["q"], a["q_cmd"], a["qdot_cmd"]
        mrf_arr, site_arr, crf_arr, xd_arr = a["world_T_mrf"], a["world_T_mrf_site"], a["world_T_crf"], a["xdot_cmd"]
        src_arr = np.full((steps, len(names), 6), np.nan)  # (N, S, 6), CRF coords
        status_arr = np.zeros((steps, len(names)), dtype=STR_DTYPE)
        wr_items = [(log.wrenches[name], sensor) for name, sensor in self.sensors.items()]
        feed_arr = log.wrenches[feed] if feed is not None else None
        coords = junction.coords
        xdot = np.zeros(6)
        done = steps
        plain = arm.nq == arm.nv
        reference = plant.reference[self.index]  # servo reference of the arm's joints [rad]
        t_start = _time.perf_counter()
        for k in range(steps):
            q_enc = plant.read_joints(arm)  # (nv,) joint angles
            q = q_enc if plain else arm.configuration(q_enc)
            arm.update(q)
            t = plant.time
            for arr, sensor in wr_items:
                arr[k] = sensor.read()
            if feed_arr is not None:
                for fs in forces:
                    fs.set_wrench(feed_arr[k], t)
            for src, camera, every in self.cameras:
                if src.enabled and k % every == 0:
                    src.set_image(camera.render(), t, camera.intrinsics)  # type: ignore[attr-defined]
            if pre_step is not None:
                pre_step(k, t)
            rec = junction.step(arm, t)
            if coords == "crf":
                src_arr[k] = rec.rates
                xdot[:] = rec.total
            else:
                rot = rotation_between(arm, coords, "crf")
                np.matmul(rec.rates.reshape(-1, 3), rot.T, out=src_arr[k].reshape(-1, 3))
                np.matmul(rec.total.reshape(2, 3), rot.T, out=xdot.reshape(2, 3))
            status_arr[k] = rec.status
            t_arr[k] = t
            q_arr[k] = q_enc
            mrf_arr[k] = arm.world_T_mrf.homogeneous
            crf_arr[k] = arm.world_T_crf.homogeneous
            self._site_pose(site_arr[k])
            res = ctrl.step(xdot, "crf", q_measured=q)
            sol = res.solution
            if plain:
                qc_arr[k] = res.q_cmd
            else:
                reference = qc_arr[k] = self._servo_angles(res.q_cmd, reference)
            qd_arr[k] = res.qdot
            xd_arr[k] = xdot
            a["path"][k] = sol.path.value
            a["status"][k] = sol.qp.status.value if sol.qp is not None else "none"
            a["solve_time"][k] = sol.solve_time
            a["sigma_min"][k] = sol.sigma_min
            a["scaling"][k] = sol.scaling
            a["task_error"][k] = sol.task_error
            if progress is not None:
                progress(1)
            if until is not None:
                for i, name in enumerate(names):
                    log.sources[name][k] = src_arr[k, i]
                state = RunState(k, t_arr[k], q_arr[k], qc_arr[k], xd_arr[k], arm,
                                 {name: log.wrenches[name][k] for name in self.sensors}, log, rec)
                if until(state):
                    done = k + 1
                    break
            plant.command(qc_arr[k], arm)
            plant.step()
            if on_step is not None:
                on_step()
        for i, name in enumerate(names):
            log.sources[name][:] = src_arr[:, i]
            log.statuses[name][:] = status_arr[:, i]
        log.truncate(done)
        log.meta["wall_time"] = _time.perf_counter() - t_start
        return log


def converged(source: PositionSource, position_tol: float, angle_tol: float,
              hold: int = 1) -> Callable[[RunState], bool]:
    """A stop condition: the source's pose error is within tolerance for ``hold`` consecutive steps.

    Args:
        source: the position source whose error is checked (at the state's measured joints).
        position_tol: bound on ``|e_p|`` [m].
        angle_tol: bound on ``|e_o|`` [rad].
        hold: consecutive steps required, >= 1.
    """
    count = 0

    def check(state: RunState) -> bool:
        nonlocal count
        e = source.error(state.arm)
        inside = np.linalg.norm(e[:3]) <= position_tol and np.linalg.norm(e[3:]) <= angle_tol
        count = count + 1 if inside else 0
        return count >= hold

    return check
