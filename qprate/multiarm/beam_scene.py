"""Two pandas and a free beam in MuJoCo, welded to both tools at grasp time (a closed chain).

The plant is ``models/dual_panda.xml`` composed (:func:`qprate.sim.scene.compose_spec`) with
``models/scenes/beam.xml`` placed as item ``"beam"`` (body ``beam/beam``) and any other scene
items, plus two weld equality constraints added with ``MjSpec`` (the model files are never
modified):

* ``left_grasp``: body ``left_tool`` to ``beam/beam``, anchor at site ``beam/grasp_a``;
* ``right_grasp``: body ``right_tool`` to ``beam/beam``, anchor at site ``beam/grasp_b``.

Both are compiled **inactive**. :meth:`BeamScene.grasp` writes the current relative pose of
beam and tool into each weld (MuJoCo's weld data: ``eq_data[0:3]`` the anchor in the beam
frame, ``eq_data[3:6]`` the same point in the tool frame, ``eq_data[6:10]`` the quaternion
``w, x, y, z`` of ``tool_R_beam``) and activates it, so the constraint starts with zero
violation and nothing jumps; :meth:`BeamScene.release` deactivates both. A grasp may be
checked first (``max_distance``, ``max_angle``): a real gripper closes on the beam only when
its tool is at the grasp point, so each tool tip (site ``{p}tool_tip``) must then be within
``max_distance`` of its grasp site and within ``max_angle`` of the nominal grasp orientation
:data:`BEAM_R_TIP` (:meth:`BeamScene.grasp_errors`, plant side), else :class:`GraspError`
names the arm and how far it is, and nothing is welded.
While welded, everything the beam needs is transmitted through the tools, so each arm's
F/T sensor (site ``{p}ft_sensor``, between ``{p}link7`` and ``{p}tool``) measures the tool's
weight plus its share of the beam load plus any internal (squeeze) wrench: MuJoCo's
``force`` / ``torque`` sensors use the body interaction wrench ``cfrc_int``, which includes
equality-constraint forces.

Weld impedance (MuJoCo soft constraints): ``solref = (0.002, 1.0)`` is a critically damped
reference with a 2 ms time constant, the stiffest the 0.5 ms physics step integrates
stably (MuJoCo needs ``timeconst >= 2 h``); ``solimp = (0.99, 0.995, 0.001, 0.5, 2)`` gives
an impedance of 0.99 at zero violation rising to 0.995 at 1 mm, i.e. a regularisation of
about 1 % of the constraint's effective mass: stiff enough that, holding the beam, each
weld deflects by under 1 micrometre and about 0.05 mrad (:meth:`BeamScene.weld_violation`
reports it), while the regularisation keeps the solver well conditioned (no chattering of
the sensed wrench, no drift). Contacts between the beam and
the tools (and the last links) are excluded: the weld alone connects them.

Frames of the beam (``beam.xml``, in the body frame ``beam/beam``): origin at the centre of
mass, +x along the beam towards ``end_a`` (the left arm's end), +z normal to the top face;
grasp sites ``grasp_a`` / ``grasp_b`` on the top face at x = +-0.40 m with the beam's axes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from .._checks import positive_scalar
from ..arm import Arm
from ..errors import CellError, InvalidParameterError, PlantError
from ..models import model_path
from ..sim.plant import PIDGains, Plant
from ..sim.scene import SceneItem, compose_spec
from ..sim.sensors import ForceTorqueSensor

#: Beam mass [kg] (``beam.xml``).
BEAM_MASS = 2.0
#: Beam dimensions (length along x, width along y, height along z) [m].
BEAM_SIZE = (0.9, 0.05, 0.05)
#: Positions of the grasp sites in the beam frame [m]: ``grasp_a`` (left arm), ``grasp_b`` (right).
BEAM_GRASPS = np.array([[0.4, 0.0, 0.025], [-0.4, 0.0, 0.025]])
BEAM_GRASPS.flags.writeable = False
#: Arm prefixes of dual_panda, in the order of :data:`BEAM_GRASPS`.
PREFIXES = ("left_", "right_")
#: Arm labels in reports and task scripts, in the same order.
ARM_LABELS = ("left", "right")
#: ``B_R_tip``: the nominal orientation of both tool tips on the beam (tool axis +z of the tip
#: down onto the top face, tip +x along the beam's -y): ``Rz(90 deg)^T diag(1, -1, -1)``, i.e.
#: ``diag(1, -1, -1)`` in World for a beam along World +y.
BEAM_R_TIP = pin.rpy.rpyToMatrix(0.0, 0.0, np.pi / 2).T @ np.diag([1.0, -1.0, -1.0])
BEAM_R_TIP.flags.writeable = False
#: Weld impedance (see the module doc).
WELD_SOLREF = (0.002, 1.0)
WELD_SOLIMP = (0.99, 0.995, 0.001, 0.5, 2.0)

_GRASP_SITES = ("grasp_a", "grasp_b")


@dataclass(frozen=True)
class WeldViolation:
    """How far the welds are from their grasp-time relative poses.

    Attributes:
        position: ``(2,)`` per weld, distance of the anchor points [m].
        angle: ``(2,)`` per weld, rotation angle of the relative-pose error [rad].
    """

    position: np.ndarray
    angle: np.ndarray


class GraspError(CellError):
    """A grasp was asked while an arm's tool is not at its grasp point on the beam (nothing welded).

    Attributes:
        arm: label of the first arm out of tolerance (``"left"``, ``"right"``).
        distance: its tool tip's distance to its grasp site [m].
        angle: its tool tip's rotation angle from the nominal grasp orientation [rad].
        max_distance: the allowed distance [m].
        max_angle: the allowed angle [rad].
        errors: ``(2, 2)`` every arm's ``(distance [m], angle [rad])``.
    """

    def __init__(self, message: str, *, arm: str, distance: float, angle: float, max_distance: float,
                 max_angle: float, errors: np.ndarray) -> None:
        super().__init__(message)
        self.arm = arm
        self.distance = distance
        self.angle = angle
        self.max_distance = max_distance
        self.max_angle = max_angle
        self.errors = errors


def tool_ik(arm: Arm, frame: str, target: pin.SE3, q0: np.ndarray, *, iterations: int = 200,
            tol: float = 1e-10, damping: float = 1e-6) -> np.ndarray:
    """Joint angles putting ``frame`` of ``arm`` at ``World_T_frame = target`` (damped Gauss-Newton).

    Args:
        arm: the arm (its model; the arm is left updated at the answer).
        frame: a frame of the arm rigid with the wrist (e.g. ``"left_tool_tip"``).
        target: the desired pose in World [SE3, m].
        q0: ``(nv,)`` start guess [rad].
        iterations: maximum Gauss-Newton steps.
        tol: stop when the ``log6`` error norm is below it.
        damping: Levenberg damping of the normal equations.

    Returns:
        ``(nv,)`` joint angles [rad], clipped into the arm's position limits.

    Raises:
        PlantError: no solution within the limits (error above 1e-6 after ``iterations``).
    """
    q = np.array(q0, dtype=float)
    err = np.inf
    for _ in range(iterations):
        arm.update(q)
        cur = arm.frame_pose(frame)
        e = pin.log6(cur.actInv(target)).vector  # in the frame's local axes
        err = float(np.linalg.norm(e))
        if err < tol:
            break
        jac = local_frame_jacobian(arm, frame)
        step = np.linalg.solve(jac.T @ jac + damping * np.eye(arm.nv), jac.T @ e)
        q = np.clip(q + step, arm.q_min, arm.q_max)
    arm.update(q)
    if err > 1e-6:
        raise PlantError(f"tool_ik: no configuration of {arm.name!r} reaches the target (error {err:.3g})")
    return q


def local_frame_jacobian(arm: Arm, frame: str) -> np.ndarray:
    """``(6, nv)`` Jacobian of ``frame`` in its own (local) axes at the arm's last update."""
    fid = arm.frame_id(frame)
    return pin.getFrameJacobian(arm.model, arm.data, fid, pin.ReferenceFrame.LOCAL)


class BeamScene:
    """dual_panda + a free beam + two inactive welds, as a :class:`~qprate.sim.plant.Plant`.

    Args:
        beam_pose: ``World_T_beam`` where the beam is compiled [SE3, m] (it is placed again
            by :meth:`place_beam_at_tools` before a grasp).
        extra: other scene items to compose (tables, nodes, ...).
        solref: weld ``solref`` (time constant [s], damping ratio).
        solimp: weld ``solimp`` (dmin, dmax, width [m], midpoint, power).
        control_rate: control-loop rate [Hz].
        gains: servo gains (see :class:`~qprate.sim.plant.Plant`); default dual_panda's.
        sensor_noise: standard deviation of the F/T noise [N, N m] (0 for none).
        seed: seed of the F/T noise.

    Raises:
        PlantError: scene composition or compilation failed.
    """

    def __init__(self, beam_pose: pin.SE3 | None = None, *, extra: Sequence[SceneItem] = (),
                 solref: tuple[float, float] = WELD_SOLREF,
                 solimp: tuple[float, float, float, float, float] = WELD_SOLIMP,
                 control_rate: float = 500.0, gains: PIDGains | None = None,
                 sensor_noise: float = 0.0, seed: int | None = 0) -> None:
        pose = pin.SE3(np.eye(3), np.array([0.45, 0.0, 0.3])) if beam_pose is None else beam_pose
        item = SceneItem("beam", pos=tuple(pose.translation), rpy=tuple(pin.rpy.matrixToRpy(pose.rotation)))
        spec = compose_spec(model_path("dual_panda", "mjcf"), [item, *extra])
        for prefix, anchor in zip(PREFIXES, BEAM_GRASPS, strict=True):
            eq = spec.add_equality()
            eq.name = f"{prefix}grasp"
            eq.type = mujoco.mjtEq.mjEQ_WELD
            eq.objtype = mujoco.mjtObj.mjOBJ_BODY
            eq.name1 = f"{prefix}tool"
            eq.name2 = "beam/beam"
            eq.active = False
            eq.solref = np.array(solref, dtype=float)
            eq.solimp = np.array(solimp, dtype=float)
            data = np.zeros(len(eq.data))
            data[0:3] = anchor  # anchor in body2 (the beam), at the grasp site
            data[10] = 1.0  # torquescale
            eq.data = data
            for link in ("tool", "link7", "link6"):
                ex = spec.add_exclude()
                ex.bodyname1 = f"{prefix}{link}"
                ex.bodyname2 = "beam/beam"
        try:
            model = spec.compile()
        except Exception as exc:  # MuJoCo raises ValueError on compile errors
            raise PlantError(f"the beam scene does not compile: {exc}") from exc
        self.plant = Plant(model, control_rate=control_rate, gains=gains, model_name="dual_panda")
        m = model
        self.beam_body = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "beam/beam"))
        jnt = int(m.body_jntadr[self.beam_body])
        self._beam_qadr = int(m.jnt_qposadr[jnt])
        self._beam_dadr = int(m.jnt_dofadr[jnt])
        self.welds = tuple(int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, f"{p}grasp")) for p in PREFIXES)
        self.tool_bodies = tuple(self.plant.arm(p).tool_body for p in PREFIXES)
        self.sensors = tuple(ForceTorqueSensor(self.plant, p, noise_std=sensor_noise,
                                               seed=None if seed is None else seed + k)
                             for k, p in enumerate(PREFIXES))
        self._tip_sites = tuple(self.plant.site_id(f"{p}tool_tip") for p in PREFIXES)
        self._grasp_sites = tuple(self.plant.site_id(f"beam/{s}") for s in _GRASP_SITES)
        self._mid_site = self.plant.site_id("beam/mid")

    # ------------------------------------------------------------------ state
    @property
    def grasped(self) -> bool:
        """Whether both welds are active."""
        active = self.plant.data.eq_active
        for w in self.welds:
            if not active[w]:
                return False
        return True

    def beam_pose(self) -> pin.SE3:
        """Plant-side ``World_T_beam`` (the beam's body frame, origin at its centre) [SE3, m]."""
        d = self.plant.data
        return pin.SE3(d.xmat[self.beam_body].reshape(3, 3).copy(), d.xpos[self.beam_body].copy())

    def tool_tip_poses(self) -> tuple[pin.SE3, pin.SE3]:
        """Plant-side ``World_T_{p}tool_tip`` of both arms [SE3, m]."""
        d = self.plant.data
        return tuple(pin.SE3(d.site_xmat[s].reshape(3, 3).copy(), d.site_xpos[s].copy())
                     for s in self._tip_sites)  # type: ignore[return-value]

    def tool_tip_positions(self) -> np.ndarray:
        """Plant-side ``(2, 3)`` positions of both arms' ``{p}tool_tip`` sites in World [m]."""
        return self.plant.data.site_xpos[list(self._tip_sites)].copy()

    def grasp_positions(self) -> np.ndarray:
        """Plant-side ``(2, 3)`` positions of the grasp sites in World [m]."""
        return self.plant.data.site_xpos[list(self._grasp_sites)].copy()

    def place_beam(self, world_T_beam: pin.SE3) -> None:
        """Put the (free, not welded) beam at ``world_T_beam`` at rest and recompute the kinematics."""
        d = self.plant.data
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(world_T_beam.rotation).ravel())
        d.qpos[self._beam_qadr:self._beam_qadr + 3] = world_T_beam.translation
        d.qpos[self._beam_qadr + 3:self._beam_qadr + 7] = quat
        d.qvel[self._beam_dadr:self._beam_dadr + 6] = 0.0
        mujoco.mj_forward(self.plant.model, d)

    def beam_pose_at_tools(self) -> pin.SE3:
        """The beam pose whose grasp sites sit at the two tool tips (plant side) [SE3, m].

        The beam's x axis points from the right tip to the left tip; its z axis is World +z
        made orthogonal to it; the origin is 0.025 m below the tips' midpoint along that z.
        """
        left, right = (p.translation for p in self.tool_tip_poses())
        x = left - right
        x /= np.linalg.norm(x)
        z = np.array([0.0, 0.0, 1.0]) - x[2] * x
        z /= np.linalg.norm(z)
        rot = np.column_stack([x, np.cross(z, x), z])
        centre = 0.5 * (left + right) - BEAM_GRASPS[0, 2] * z
        return pin.SE3(rot, centre)

    def place_beam_at_tools(self) -> pin.SE3:
        """:meth:`place_beam` at :meth:`beam_pose_at_tools`; returns that pose."""
        pose = self.beam_pose_at_tools()
        self.place_beam(pose)
        return pose

    def grasp_errors(self) -> np.ndarray:
        """``(2, 2)`` per arm, how far its tool tip is from its grasp point (plant side).

        Row ``i`` is ``(distance [m], angle [rad])``: the distance of site ``{p}tool_tip`` to
        the grasp site (``beam/grasp_a`` for the left arm, ``beam/grasp_b`` for the right) and
        the rotation angle of ``B_R_tip`` from the nominal :data:`BEAM_R_TIP`.
        """
        beam = self.beam_pose()
        out = np.empty((2, 2))
        for i, (tip, site) in enumerate(zip(self.tool_tip_poses(), self.grasp_positions(), strict=True)):
            out[i, 0] = float(np.linalg.norm(tip.translation - site))
            err = BEAM_R_TIP.T @ beam.rotation.T @ tip.rotation
            out[i, 1] = float(np.linalg.norm(pin.log3(err)))
        return out

    def check_grasp(self, max_distance: float, max_angle: float) -> np.ndarray:
        """Raise :class:`GraspError` unless every tool is within the tolerances of its grasp point.

        Args:
            max_distance: largest distance of a tool tip to its grasp site [m], > 0.
            max_angle: largest angle from the nominal grasp orientation [rad], > 0.

        Returns:
            :meth:`grasp_errors` (every arm within the tolerances).

        Raises:
            InvalidParameterError: a tolerance that is not finite and > 0.
            GraspError: an arm out of tolerance (the message names every such arm).
        """
        max_distance = positive_scalar(max_distance, "max_distance")
        max_angle = positive_scalar(max_angle, "max_angle")
        mujoco.mj_forward(self.plant.model, self.plant.data)
        errors = self.grasp_errors()
        bad = [i for i in range(2) if errors[i, 0] > max_distance or errors[i, 1] > max_angle]
        if bad:
            parts = [f"the {ARM_LABELS[i]} arm's tool tip is {errors[i, 0] * 1e3:.2f} mm / "
                     f"{np.rad2deg(errors[i, 1]):.2f} deg from its grasp point beam/{_GRASP_SITES[i]}"
                     for i in bad]
            i = bad[0]
            raise GraspError(
                f"cannot grasp: {'; '.join(parts)} (allowed {max_distance * 1e3:.2f} mm / "
                f"{np.rad2deg(max_angle):.2f} deg); nothing welded",
                arm=ARM_LABELS[i], distance=float(errors[i, 0]), angle=float(errors[i, 1]),
                max_distance=max_distance, max_angle=max_angle, errors=errors)
        return errors

    # ------------------------------------------------------------------ grasp / release
    def grasp(self, max_distance: float | None = None, max_angle: float | None = None) -> None:
        """Weld the beam to both tools at their current relative poses (no jump) and activate.

        Args:
            max_distance: if given (with ``max_angle``), :meth:`check_grasp` first [m].
            max_angle: the angle tolerance of the check [rad].

        Raises:
            GraspError / InvalidParameterError: the check failed (nothing welded).
        """
        if (max_distance is None) != (max_angle is None):
            raise InvalidParameterError("give both max_distance and max_angle, or neither")
        if max_distance is not None:
            self.check_grasp(max_distance, max_angle)  # type: ignore[arg-type]
        m, d = self.plant.model, self.plant.data
        mujoco.mj_forward(m, d)
        b = self.beam_body
        for eq, tool in zip(self.welds, self.tool_bodies, strict=True):
            tool_T_world = pin.SE3(d.xmat[tool].reshape(3, 3).copy(), d.xpos[tool].copy()).inverse()
            rel = tool_T_world * pin.SE3(d.xmat[b].reshape(3, 3).copy(), d.xpos[b].copy())
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rel.rotation).ravel())
            m.eq_data[eq, 3:6] = rel.act(m.eq_data[eq, 0:3])  # the anchor in the tool frame
            m.eq_data[eq, 6:10] = quat
            d.eq_active[eq] = 1
        mujoco.mj_forward(m, d)

    def release(self) -> None:
        """Deactivate both welds (the beam is free again)."""
        self.plant.data.eq_active[list(self.welds)] = 0
        mujoco.mj_forward(self.plant.model, self.plant.data)

    def weld_violation(self) -> WeldViolation:
        """Per weld, how far the beam is from its grasp-time pose relative to the tool."""
        m, d = self.plant.model, self.plant.data
        b = self.beam_body
        world_T_beam = pin.SE3(d.xmat[b].reshape(3, 3).copy(), d.xpos[b].copy())
        pos, ang = np.empty(2), np.empty(2)
        for k, (eq, tool) in enumerate(zip(self.welds, self.tool_bodies, strict=True)):
            world_T_tool = pin.SE3(d.xmat[tool].reshape(3, 3).copy(), d.xpos[tool].copy())
            q = m.eq_data[eq, 6:10]
            tool_R_beam = pin.Quaternion(q[0], q[1], q[2], q[3]).matrix()
            on_tool = world_T_tool.act(m.eq_data[eq, 3:6])
            on_beam = world_T_beam.act(m.eq_data[eq, 0:3])
            pos[k] = float(np.linalg.norm(on_tool - on_beam))
            err = world_T_beam.rotation.T @ world_T_tool.rotation @ tool_R_beam
            ang[k] = float(np.linalg.norm(pin.log3(err)))
        return WeldViolation(pos, ang)
