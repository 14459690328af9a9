"""The beam cell task run: the dual-arm beam insertion (paper section 4) through the phase machine.

:class:`BeamInsertion` builds the beam cell (:mod:`qprate.multiarm.beam_insertion`: a
:class:`~qprate.multiarm.beam_scene.BeamScene` with the receptacle nodes, both arms grasping
the beam at a seeded perturbed start), the controller loop
(:class:`~qprate.multiarm.plant_loop.BeamCellLoop`: one shared MRF twist, per-arm FMA,
load-balanced ``F_DES``) and the per-step log, and runs the phases of a
:class:`~qprate.tasks.cell_script.BeamTask` (read by :func:`~qprate.tasks.cell_script.load_beam_task`
through the one TOML loader) through :class:`~qprate.tasks.phases.PhaseMachine`, each by the
handler of its kind (:mod:`qprate.tasks.cell_phases`); the first failed phase ends the run.
FMA (``F_DES`` = the load share) runs on both arms in every phase (a position, release or
grasp phase may switch it off with ``fma = false``); its gains and differential factor are the
script's numbers or, with ``[fma] margin``, chosen from the loop model at every phase start, grasp,
release and move of the MRF (:meth:`BeamInsertion.apply_fma`, :mod:`qprate.tasks.cell_gains`).

Frames: World = CRF; the beam frame B; the MRF rigid with the beam at one of
:data:`~qprate.multiarm.beam_insertion.MRF_POINTS` (joint mode) or each arm's grasp frame
(separate mode). Units: [m], [rad], [N], [s]. The control loop is described in
``docs/architecture.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pinocchio as pin

from ..errors import InvalidParameterError
from ..models import load_arm
from ..multiarm.beam_insertion import (
    ASSEMBLED,
    BEAM_END_POINTS,
    BEAM_T_TIPS,
    MRF_POINTS,
    NODE_LABELS,
    NODES_ITEM,
    PRE_INSERT,
    build_scene,
    grasp_configurations,
    occlude_marker,
    perturbed_start,
)
from ..multiarm.beam_scene import BEAM_MASS, PREFIXES, BeamScene
from ..multiarm.cell import se3_mean
from ..multiarm.cell_stiffness import CellStiffness
from ..multiarm.fma_split import FmaSplit
from ..multiarm.load_balance import weight_wrench
from ..multiarm.plant_loop import DEFAULT_FMA_GAINS, BeamCellLoop
from ..safety import SafeCellController
from ..sim._gl import ensure_offscreen_backend
from ..sim.camera import Camera
from .cell_gains import phase_setting
from .cell_phases import CELL_PHASE_KINDS, CellPhaseHandler
from .cell_report import FmaSetting, InsertionLog, InsertionReport, PhaseReport, contact_losses
from .cell_script import BeamTask, PhaseSpec, cell_kind, load_beam_task
from .phases import PhaseMachine


class _SceneVideo:
    """Frames of the scene camera ``beam_nodes/scene`` (offscreen), lit and with a sky.

    The video renderer alone brightens the headlight (:data:`VIDEO_HEADLIGHT`) and paints the
    background (pixels at the far clipping plane in its depth image) with a vertical sky
    gradient (:data:`VIDEO_SKY`); the model, and so the wrist cameras the vision phases see
    through, are left as they are.
    """

    def __init__(self, scene: BeamScene, width: int, height: int) -> None:
        m = scene.plant.model
        self.cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, f"{NODES_ITEM}/scene")
        m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), width)
        m.vis.global_.offheight = max(int(m.vis.global_.offheight), height)
        ensure_offscreen_backend()
        self.renderer = mujoco.Renderer(m, height, width)
        self.data = scene.plant.data
        self.frames: list[np.ndarray] = []
        self._far = 0.999 * float(m.vis.map.zfar * m.stat.extent)  # depth of the background [m]
        top, horizon = (np.array(c, dtype=float) for c in VIDEO_SKY)
        w = np.linspace(0.0, 1.0, height)[:, None]
        self._sky = np.broadcast_to(((1.0 - w) * top + w * horizon)[:, None, :], (height, width, 3)).astype(np.uint8)

    def grab(self) -> None:
        r = self.renderer
        r.update_scene(self.data, camera=self.cam)
        for light in r.scene.lights[: r.scene.nlight]:
            if light.headlight:
                light.ambient[:], light.diffuse[:] = VIDEO_HEADLIGHT
        rgb = r.render()
        r.enable_depth_rendering()
        depth = r.render()
        r.disable_depth_rendering()
        far = depth >= self._far
        frame = np.array(rgb, copy=True)
        frame[far] = self._sky[far]
        self.frames.append(frame)

    def close(self) -> None:
        self.renderer.close()


#: The video's headlight ``(ambient, diffuse)`` RGB in [0, 1] (MuJoCo's default is 0.1, 0.4).
VIDEO_HEADLIGHT = ((0.2, 0.2, 0.2), (0.3, 0.3, 0.3))
#: The video's sky ``(top, horizon)`` RGB in [0, 255], a vertical gradient behind the scene.
VIDEO_SKY = ((120, 165, 220), (215, 230, 245))


class BeamInsertion:
    """A beam cell task on the beam cell over a :class:`BeamCellLoop`, run through the phase machine (module doc).

    Attributes (besides the arguments): ``scene`` (the :class:`BeamScene`), ``plant``, ``arms``
    (both arms' kinematics), ``loop`` (the :class:`BeamCellLoop`), ``log`` (the
    :class:`~qprate.tasks.cell_report.InsertionLog`), ``dt`` (control period [s]),
    ``start_pose`` (the perturbed start ``World_T_B`` [SE3, m]); ``shared_buffer`` and
    ``zero_twist`` are ``(6,)`` work arrays of the phase kinds, ``references`` their
    reference-image cache.

    Args:
        task: the task script (:func:`~qprate.tasks.cell_script.load_beam_task`).
        resolver: override of ``task.resolver`` (``"qp"`` or ``"reference"``).
        seed: override of ``task.seed``.
        perturbation: override of ``task.perturbation`` ``(position [m], angle [rad])``.
        occlude: nodes (``"a"``, ``"b"``) whose marker plate is hidden from the cameras.
        video: record scene-camera frames (:attr:`frames`).
        safety: run the cell controller behind the safety layer
            (:class:`~qprate.safety.SafeCellController` with its defaults: singularity filter
            and 250 mm/s speed cap on both arms' tool tips and flanges, no heartbeat watchdog,
            zero-command hold); the step's record is ``loop.last_safety``.
        scene: a prebuilt beam cell with the receptacle nodes (element names of
            :func:`~qprate.multiarm.beam_insertion.build_scene`, e.g. sockets on springs), at
            the task's control rate; default ``build_scene(task.control_rate)``.
        grasp_error: ``B_T_B'``, a grasp calibration error [SE3, m]: the plant's beam is held
            at ``start_pose * grasp_error`` while the controller's model (its MRF on the beam)
            assumes the nominal grasp ``start_pose``; default none.
        sensor_bias: ``(2, 6)`` per arm (left, right) a constant offset of its F/T readings
            (S axes, about S) [N, N m] (:attr:`~qprate.sim.sensors.ForceTorqueSensor.bias`);
            default: the scene's sensors as they are (no bias).

    Raises:
        TaskScriptError: a missing reference image, or one that shows no marker.
        PlantError: a start pose out of reach.
        InvalidParameterError: a ``scene`` at another control rate than the task's, or a
            ``sensor_bias`` that is not ``(2, 6)`` finite numbers (before anything is built).
    """

    def __init__(self, task: BeamTask, *, resolver: str | None = None, seed: int | None = None,
                 perturbation: tuple[float, float] | None = None, occlude: Sequence[str] = (),
                 video: bool = False, safety: bool = True, scene: BeamScene | None = None,
                 grasp_error: pin.SE3 | None = None, sensor_bias: np.ndarray | None = None) -> None:
        bias = None if sensor_bias is None else _sensor_bias(sensor_bias)
        if scene is not None and abs(scene.plant.control_period * task.control_rate - 1.0) > 1e-9:
            raise InvalidParameterError(f"scene runs at {1.0 / scene.plant.control_period:g} Hz but the task at "
                                        f"control_rate = {task.control_rate:g} Hz; build the scene at the task's rate")
        self.task = task
        self.resolver = task.resolver if resolver is None else resolver
        self.seed = task.seed if seed is None else int(seed)
        pert = task.perturbation if perturbation is None else perturbation
        self.grasp_error = pin.SE3.Identity() if grasp_error is None else grasp_error.copy()
        self.scene = build_scene(task.control_rate) if scene is None else scene
        if bias is not None:
            for sensor, b in zip(self.scene.sensors, bias, strict=True):
                sensor.bias = b.copy()
        for node in occlude:
            occlude_marker(self.scene, node)
        self.plant = self.scene.plant
        self.start_pose = perturbed_start(task.start, np.random.default_rng(self.seed), *pert)
        # the controllers keep [limits] margin_deg inside the joints' limits; the records use the model's own
        self.arms = tuple(load_arm("dual_panda", p, limit_margin=task.joint_limit_margin) for p in PREFIXES)
        q0 = grasp_configurations(self.start_pose, self.arms)
        steps = sum(round(p.timeout * task.control_rate) + 1 for p in task.phases)
        k_f = np.array(task.fma_gains) if task.fma_gains else DEFAULT_FMA_GAINS  # a margin: set per phase
        self.loop = BeamCellLoop(self.scene, q0, arms=self.arms, resolver=self.resolver, steps=steps,
                                 k_f=k_f, supervisor=SafeCellController if safety else None)
        self.log = InsertionLog(steps)
        #: The cell's contact and closed-chain stiffness, estimated online in joint mode (logged).
        self.stiffness = CellStiffness(self.plant.control_period)
        self._payload_wrench = np.zeros((2, 6))
        self._carry = np.zeros(6)
        self._joint_before = True
        self.dt = self.plant.control_period
        self._video = _SceneVideo(self.scene, *task.video_size) if video else None
        self._video_every = max(1, round(1.0 / (task.video_fps * self.dt)))
        self._cameras: dict[int, Camera] = {}
        for phase in task.phases:  # the wrist cameras' renderers are part of the start-up
            if phase.kind == "vision":
                for i in {phase.arm, *(end.arm for end in phase.ends)}:  # a both-ends phase: both cameras
                    self.camera(i)
        self.references: dict[tuple[int, Path], np.ndarray] = {}
        # Plant indices for the per-step records.
        m = self.plant.model
        beam_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "beam/beam_geom")
        self._beam_geom = int(beam_geom)
        nodes = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{NODES_ITEM}/node_{n}") for n in NODE_LABELS]
        self._node_bodies = np.array(nodes)
        self._seats = np.array([self.plant.data.site_xpos[self.plant.site_id(f"{NODES_ITEM}/seat_{n}")]
                                for n in NODE_LABELS])
        self._qadr = [np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
                                for j in a.joint_names]) for a in self.arms]
        self._qadr_all = np.concatenate(self._qadr)
        margin = task.joint_limit_margin
        self._qmin = [np.where(np.isfinite(a.q_min), a.q_min - margin, a.q_min) for a in self.arms]  # the model's
        self._qmax = [np.where(np.isfinite(a.q_max), a.q_max + margin, a.q_max) for a in self.arms]
        self._qmin_all, self._qmax_all = np.concatenate(self._qmin), np.concatenate(self._qmax)
        self._cforce = np.zeros(6)
        self.zero_twist = np.zeros(6)
        self.shared_buffer = np.zeros(6)
        self._ins_buf = np.zeros(10)
        self._ins_k = 0
        self._mrf_point = "mid"
        self._beam_at_start = pin.SE3.Identity()
        self._weight = np.array([0.0, 0.0, -BEAM_MASS * 9.81])
        self._end_points = BEAM_END_POINTS
        self._running: tuple[PhaseSpec, PhaseReport] | None = None  # the phase and its report, while it runs

    # ------------------------------------------------------------------ set-up
    @property
    def frames(self) -> list[np.ndarray]:
        """Scene-camera frames recorded so far (``(H, W, 3)`` uint8)."""
        return [] if self._video is None else self._video.frames

    def _start(self) -> None:
        """Grasp at the perturbed start with the nominal tool-to-beam pose; MRF at ``"mid"`` on the beam axes."""
        loop, scene = self.loop, self.scene
        loop.start()
        scene.release()
        scene.place_beam(self.start_pose * self.grasp_error)  # the plant's beam; the controller assumes start_pose
        scene.grasp()
        # The MRF the start() defined (tips' midpoint, z World-up made orthogonal to x) is
        # replaced by the beam-aligned one seen through the controller's kinematics.
        est = [a.frame_pose(f"{p}tool_tip") * t.inverse() * MRF_POINTS["mid"]
               for a, p, t in zip(self.arms, PREFIXES, BEAM_T_TIPS, strict=True)]
        target = se3_mean(est)
        loop.move_mrf(loop.cell.world_T_mrf().actInv(target))
        self._mrf_point = "mid"

    def move_mrf(self, point: str) -> None:
        """Move the shared MRF to point ``point`` of :data:`~qprate.multiarm.beam_insertion.MRF_POINTS`.

        The running phase's FMA setting follows (:meth:`apply_fma`): the servos' stiffness is
        per axis of the MRF about its origin.
        """
        if point != self._mrf_point:
            self.loop.move_mrf(MRF_POINTS[self._mrf_point].actInv(MRF_POINTS[point]))
            self._mrf_point = point
            self.stiffness.reset()  # the estimates are per MRF axis about its origin
            if self._running is not None:
                self.apply_fma(*self._running)

    def apply_fma(self, spec: PhaseSpec, rep: PhaseReport, setting: FmaSetting | None = None) -> FmaSetting:
        """Set both arms' FMA gains and (joint mode) the split of their corrections; record it in ``rep``.

        Args:
            spec: the running phase.
            rep: its report (:meth:`~qprate.tasks.cell_report.PhaseReport.record_fma`).
            setting: what to set; default that of :func:`~qprate.tasks.cell_gains.phase_setting`
                for ``spec`` in the cell's current mode (from the model when the task names a
                margin, ``docs/stability.md``, "The free phases' gains").

        Returns:
            The setting applied.
        """
        if setting is None:
            setting = phase_setting(self, spec)
        for fs, g in zip(self.loop.forces, setting.gains, strict=True):
            fs.set_gains(g)
        if setting.mode == "joint":
            self.loop.set_fma_split(FmaSplit(setting.differential))
        if spec.fma:
            rep.record_fma(setting)
        return setting

    def camera(self, i: int) -> Camera:
        """Arm ``i``'s wrist camera (created on first use, ``task.camera_size`` pixels)."""
        if i not in self._cameras:
            w, h = self.task.camera_size
            self._cameras[i] = Camera(self.plant, PREFIXES[i], width=w, height=h)
        return self._cameras[i]

    def close(self) -> None:
        """Release the renderers."""
        for cam in self._cameras.values():
            cam.close()
        self._cameras.clear()
        if self._video is not None:
            self._video.close()

    # ------------------------------------------------------------------ per step
    def _record(self, k_phase: int, spec: PhaseSpec, vision_err: tuple[float, float] | None,
                joystick: np.ndarray | None) -> None:
        lg, d, bl = self.log, self.plant.data, self.loop.log
        k = lg.count
        row = bl.count - 1
        lg.time[k] = bl.time[row]
        lg.phase[k] = k_phase
        beam = self.scene.beam_pose()
        lg.beam_pos_err[k] = beam.translation - ASSEMBLED.translation
        lg.beam_ang_err[k] = np.linalg.norm(pin.log3(ASSEMBLED.rotation.T @ beam.rotation))
        ends = beam.translation + self._end_points @ beam.rotation.T  # (2, 3) bottom edges of the end faces
        lg.end_height[k] = ends[:, 2] - self._seats[:, 2]
        lg.contact[k] = self._contact_force(lg.contact_nodes[k])
        # Insertion force: the beam presses on the nodes with sum f_i + m g (MRF axes).
        f1, f2 = bl.f_mrf[row, :, :3].tolist()
        gx, gy, gz = np.dot(self._weight, self.arms[0].world_R_mrf).tolist()  # the weight in MRF axes
        ux, uy, uz = spec.direction
        buf = self._ins_buf
        buf[self._ins_k % buf.size] = (f1[0] + f2[0] + gx) * ux + (f1[1] + f2[1] + gy) * uy + (f1[2] + f2[2] + gz) * uz
        self._ins_k += 1
        n_avg = min(self._ins_k, buf.size)
        lg.insertion[k] = math.fsum(buf[:n_avg].tolist()) / n_avg
        lg.internal[k] = math.hypot(*bl.internal[row].tolist())
        lg.k_contact[k] = self.stiffness.contact_stiffness
        lg.k_closed_chain[k] = self.stiffness.closed_chain_stiffness
        q = d.qpos[self._qadr_all]
        lg.margin[k] = min(np.subtract(q, self._qmin_all).min(), np.subtract(self._qmax_all, q).min())
        if vision_err is not None:
            lg.vision_err[k] = vision_err
        if joystick is not None:
            lg.joystick[k] = joystick[:3]
        lg.load[k] = (math.hypot(*f1), math.hypot(*f2))
        lg.welded[k] = bl.welded[row]
        lg.joint[k] = bl.joint[row]
        lg.tool_tips[k] = self.scene.tool_tip_positions()
        lg.q[k] = q
        for i, q_cmd in enumerate(self.loop.last.q_cmd):
            lg.q_cmd[k, 7 * i: 7 * i + 7] = q_cmd
        lg.count = k + 1

    def _contact_force(self, per_node: np.ndarray) -> float:
        """Norm of the total contact force between the beam and the node bodies [N]; per node into ``per_node`` (2,)."""
        m, d = self.plant.model, self.plant.data
        n = d.ncon
        per_node[:] = 0.0
        if n == 0:
            return 0.0
        geoms = d.contact.geom[:n]
        bodies = m.geom_bodyid[geoms]
        with_beam = (geoms == self._beam_geom).any(axis=1) & np.isin(bodies, self._node_bodies).any(axis=1)
        forces = np.zeros((2, 3))
        for c in np.flatnonzero(with_beam):
            mujoco.mj_contactForce(m, d, int(c), self._cforce)
            node = 0 if bodies[c, 0] == self._node_bodies[0] or bodies[c, 1] == self._node_bodies[0] else 1
            forces[node] += d.contact.frame[c].reshape(3, 3).T @ self._cforce[:3]
        per_node[:] = np.linalg.norm(forces, axis=1)
        return float(np.linalg.norm(forces.sum(axis=0)))

    def step(self, shared: Callable[[float, Any], np.ndarray], k_phase: int, spec: PhaseSpec,
             vision_err: tuple[float, float] | None = None, joystick: np.ndarray | None = None) -> None:
        """One control period of the loop with the shared twist ``shared(t, cell)``, then record the step.

        Args:
            shared: the shared MRF twist ``(6,)`` in CRF (World) axes [m/s, rad/s] as a function
                of the plant time [s] and the cell (separate mode: a
                :class:`~qprate.multiarm.plant_loop.SeparateMotion`).
            k_phase: index of the running phase.
            spec: the running phase.
            vision_err: image error ``(|e_p| [m], |e_o| [rad])`` to log, or None.
            joystick: the operator's ``(6,)`` rate to log (World axes), or None.
        """
        self.loop.step(shared)
        bl = self.loop.log
        joint = bool(bl.joint[bl.count - 1])
        if joint != self._joint_before:
            self.stiffness.reset()  # a grasp or a release: a new closed chain, or none
            self._joint_before = joint
        if joint:
            np.negative(bl.f_mrf[bl.count - 1], out=self._payload_wrench)
            carry = weight_wrench(BEAM_MASS, self.loop.mrf_com, self.arms[0].world_R_mrf, self._carry)
            carry *= self.loop.load_scale
            self.stiffness.update(self.arms, self._payload_wrench, self.loop.last.qdot, carry)
        self._record(k_phase, spec, vision_err, joystick)
        if self._video is not None and (self.log.count - 1) % self._video_every == 0:
            self._video.grab()

    # ------------------------------------------------------------------ phases
    def run(self) -> InsertionReport:
        """Run every phase in order until one fails; returns the report (never raises on a failed phase).

        The phases run through :class:`~qprate.tasks.phases.PhaseMachine`, each by the handler
        of its kind (:data:`~qprate.tasks.cell_phases.CELL_PHASE_KINDS`).
        """
        wall = time.perf_counter()
        t0 = self.plant.time
        report = InsertionReport(self.task.name, self.resolver, self.seed, self.start_pose.copy(), log=self.log,
                                 joint_names=tuple(n for a in self.arms for n in a.joint_names),
                                 q_min=np.concatenate(self._qmin), q_max=np.concatenate(self._qmax))
        kinds = {kind: self._phase_handler(fn) for kind, fn in CELL_PHASE_KINDS.items()}
        machine: PhaseMachine[PhaseSpec, PhaseReport] = PhaseMachine(kinds, kind_of=cell_kind,
                                                                     failed=lambda r: not r.success)
        try:
            self._start()
            done = machine.run(self.task.phases)
            report.phases = done.results
            if done.failed is not None:
                spec = self.task.phases[done.failed]
                report.not_run = done.not_run
                report.reason = f"FAILED in phase '{spec.name}' ({spec.kind}): {done.results[-1].reason}"
            else:
                report.success = True
        finally:
            self.close()
        if self.log.count:
            report.end_heights = self.log.end_height[self.log.count - 1].copy()
        if report.success:
            h = report.end_heights
            if any(p.kind == "force" for p in self.task.phases):
                report.reason = (f"success: both ends inserted (heights above the seats {h[0] * 1e3:.2f} mm, "
                                 f"{h[1] * 1e3:.2f} mm) in {self.plant.time:.2f} s simulated")
            else:
                report.reason = f"success: every phase done in {self.plant.time:.2f} s simulated (no force phase)"
        report.wall_time = time.perf_counter() - wall
        report.simulated_time = self.plant.time - t0
        return report

    def _phase_handler(self, kind: CellPhaseHandler) -> Callable[[int, PhaseSpec], PhaseReport]:
        """The phase machine's handler of a kind: set FMA, run the kind, summarise the phase."""

        def handle(k: int, spec: PhaseSpec) -> PhaseReport:
            self._ins_k = 0
            rep = PhaseReport(spec.name, spec.kind, t_start=self.plant.time)
            k0, w0 = self.log.count, time.perf_counter()
            self._beam_at_start = self.scene.beam_pose()
            self.loop.set_fma(spec.fma)
            self._running = (spec, rep)
            try:
                self.apply_fma(spec, rep)
                kind(self, k, spec, rep)
            finally:
                self._running = None
            self._summarise(rep, k0, w0)
            return rep

        return handle

    def _summarise(self, rep: PhaseReport, k0: int, w0: float) -> None:
        lg = self.log
        sl = slice(k0, lg.count)
        rep.duration = self.plant.time - rep.t_start
        rep.wall_time = time.perf_counter() - w0
        if lg.count > k0:
            rep.peak_contact = float(lg.contact[sl].max())
            rep.peak_internal = float(lg.internal[sl].max())
            rep.peak_insertion = float(lg.insertion[sl].max()) if rep.kind == "force" else np.nan
            rep.min_margin = float(lg.margin[sl].min())
            if rep.kind == "force":
                rep.contact_losses = (contact_losses(lg.contact_nodes[sl, 0]), contact_losses(lg.contact_nodes[sl, 1]))
        spec = next(p for p in self.task.phases if p.name == rep.name)
        if rep.kind in ("release", "grasp") or spec.motion == "separate":
            target = self._beam_at_start
        else:
            target = ASSEMBLED if rep.kind == "force" else PRE_INSERT
        beam = self.scene.beam_pose()
        rep.beam_error = (float(np.linalg.norm(beam.translation - target.translation)),
                          float(np.linalg.norm(pin.log3(target.rotation.T @ beam.rotation))))

    def hold_steps(self, spec: PhaseSpec) -> int:
        """Control steps the end condition of ``spec`` must hold (``hold`` [s], at least one)."""
        return max(1, round(spec.hold / self.dt))


def _sensor_bias(value: np.ndarray) -> np.ndarray:
    """``(2, 6)`` F/T biases [N, N m], checked."""
    try:
        bias = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"sensor_bias must be (2, 6) numbers [N, N m]; got {value!r}") from exc
    if bias.shape != (2, 6) or not np.all(np.isfinite(bias)):
        raise InvalidParameterError(f"sensor_bias must be (2, 6) finite numbers (per arm f, m in S axes) [N, N m]; "
                                    f"got shape {bias.shape}")
    return bias


def run_beam_task(task: BeamTask | str | Path | None = None, **kwargs: Any) -> InsertionReport:
    """Load (if needed) and run a beam cell task; keyword arguments go to :class:`BeamInsertion`."""
    if not isinstance(task, BeamTask):
        task = load_beam_task(task)
    return BeamInsertion(task, **kwargs).run()


__all__ = ["BeamInsertion", "run_beam_task"]
