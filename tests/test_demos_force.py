"""MuJoCo demonstrations: position control, force-moment accommodation (FMA) and peg-in-hole insertion.

Every demonstration closes the loop through the MuJoCo plant (:class:`qprate.sim.loop.StepLoop`:
encoders and F/T readings in, servo references out) and runs in both resolver modes
(:class:`~qprate.resolvers.QPResolver` and :class:`~qprate.resolvers.ReferenceResolver`).
Run with ``pytest -s`` to see the figures each one prints.

Frames: World (inertial; the CRF is World); MRF = the tool tip (``tool_tip``), or the peg
tip in the peg-in-hole demo; S = the F/T sensor frame (origin of the body ``tool``).
Forces are the gravity-compensated contact wrench the environment exerts on the tool
(:meth:`~qprate.sources.force.ForceSource.contact_wrench`, Eq. 5), expressed in World axes
about the MRF origin. Units: [m], [rad] (printed in mm and deg), [N], [N m], [s].
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate.models import model_path
from qprate.resolvers import QPResolver, ReferenceResolver
from qprate.sim import ForceTorqueSensor, Plant, SceneItem
from qprate.sim.loop import StepLoop
from qprate.sim.scene import compose_spec
from qprate.sources.base import change_coords
from qprate.sources.force import ForceSource
from qprate.sources.joystick import JoystickSource, trace_from_segments
from qprate.sources.junction import SummingJunction
from qprate.sources.position import PositionSource

MODES = ("qp", "reference")
NOMINAL = {
    "puma560": np.array([0.0, -0.6, 0.8, 0.0, 0.6, 0.0]),
    "panda": np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]),
}


def _resolver(mode: str) -> QPResolver | ReferenceResolver:
    return QPResolver() if mode == "qp" else ReferenceResolver()


def _site(plant: Plant, name: str) -> pin.SE3:
    """Plant-side ``World_T_site`` of MuJoCo site ``name`` (ground truth, not the controller's kinematics)."""
    return pin.SE3(plant.site_pose(name))


def _contact_world(arm: qprate.Arm, force: ForceSource) -> np.ndarray:
    """(6,) compensated contact wrench of the last reading: World axes, about the MRF origin [N, N m]."""
    return change_coords(arm, force.contact_wrench(arm), "mrf", "world")


def _rotation_angle(a: pin.SE3, b: pin.SE3) -> float:
    """Angle of the rotation ``a_R_b`` between the orientations of two poses [rad]."""
    return float(np.linalg.norm(pin.log3(a.rotation.T @ b.rotation)))


# ====================================================================== a. position
POS_TOL = 1e-3  # [m]
ANGLE_TOL = np.deg2rad(0.5)  # [rad]
#: Start-to-target offsets per arm: translation direction (World) and rotation axis (World).
OFFSETS = {
    "panda": (np.array([0.0, 0.12, 0.16]), np.array([1.0, 1.0, 0.0])),
    "puma560": (np.array([0.12, 0.0, 0.16]), np.array([0.0, 1.0, 1.0])),
}


@pytest.mark.parametrize("orientation", ["log", "euler321"])
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("model", ["panda", "puma560"])
def test_position_source_reaches_offset_target(model: str, mode: str, orientation: str) -> None:
    """From a 0.20 m and 30 deg offset the MuJoCo tool tip reaches the target within 1 mm and 0.5 deg.

    The target is the start pose of the MRF (tool tip) moved 0.20 m along ``OFFSETS`` and
    turned 30 deg about its axis (World). ``PositionSource`` alone (K_P = 5 1/s, linear and
    angular parts saturated at 0.3 m/s and 1 rad/s), in the log-map and the 3-2-1 Euler
    (Eq. 4) orientation modes. The errors are those of the MuJoCo site ``tool_tip`` (plant
    side); criteria: inside the tolerances for good within 2 s, and over the last 0.5 s of
    the 2.5 s run.
    """
    arm = qprate.load_arm(model)
    arm.set_mrf("tool_tip")
    q0 = NOMINAL[model]
    arm.update(q0)
    start = arm.crf_T_mrf()
    direction, axis = OFFSETS[model]
    target = pin.SE3(pin.exp3(np.deg2rad(30.0) * axis / np.linalg.norm(axis)) @ start.rotation,
                     start.translation + 0.20 * direction / np.linalg.norm(direction))
    plant = Plant.from_shipped(model)
    source = PositionSource(target, 5.0, max_linear=0.3, max_angular=1.0, orientation=orientation)  # type: ignore[arg-type]
    ctrl = qprate.RateController(arm, _resolver(mode), plant.control_period, q0)
    loop = StepLoop(plant, ctrl, SummingJunction([source]))
    loop.start(q0)
    tip0 = _site(plant, "tool_tip")
    assert abs(np.linalg.norm(target.translation - tip0.translation) - 0.20) < 1e-4
    assert abs(np.rad2deg(_rotation_angle(tip0, target)) - 30.0) < 0.01

    n = round(2.5 / plant.control_period)
    e_pos, e_ang, times = np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(n):
        times[k] = loop.step().time
        tip = _site(plant, "tool_tip")
        e_pos[k] = np.linalg.norm(target.translation - tip.translation)
        e_ang[k] = _rotation_angle(tip, target)
    outside = np.flatnonzero((e_pos > POS_TOL) | (e_ang > ANGLE_TOL))
    if outside.size == 0:
        t_reach = times[0]
    else:
        t_reach = times[outside[-1] + 1] if outside[-1] + 1 < n else np.inf  # inside for good from t_reach
    arm.update(plant.read_joints(arm))
    ctrl_err = source.error(arm)
    print(f"\n[position] {model} {mode} {orientation}: within 1 mm / 0.5 deg for good from t = {t_reach:.3f} s; "
          f"final MuJoCo error {e_pos[-1] * 1e3:.3f} mm, {np.rad2deg(e_ang[-1]):.4f} deg; controller-side "
          f"{np.linalg.norm(ctrl_err[:3]) * 1e3:.3f} mm, {np.rad2deg(np.linalg.norm(ctrl_err[3:])):.4f} deg")
    last = times >= times[-1] - 0.5
    assert np.all(e_pos[last] < POS_TOL), f"position error {e_pos[last].max() * 1e3:.3f} mm in the last 0.5 s"
    assert np.all(e_ang[last] < ANGLE_TOL), f"orientation error {np.rad2deg(e_ang[last].max()):.3f} deg"
    assert t_reach < 2.0


# ====================================================================== b1. FMA yields to a pusher
PUSH_GAP = 0.005  # [m] pad face to tool surface at the start
PUSH_DEPTH = 0.010  # [m] pusher reference beyond the tool's start surface
PUSH_START, PUSH_RAMP = 0.2, 0.1  # [s] start and duration of the pusher's reference ramp
PUSHER_GAINS = (3000.0, 0.0, 60.0)  # pusher servo (kp [N/m], ki [N/(m s)], kd [N s/m]): a spring-damper
K_FMA = np.array([0.004, 0.004, 0.004, 0.05, 0.05, 0.05])  # [m/(N s)] x3, [1/(N m s)] x3


@pytest.mark.parametrize("mode", MODES)
def test_fma_yields_to_a_pusher_and_relaxes_the_contact(mode: str) -> None:
    """The Panda holds its pose under FMA on all axes; a pusher steps into the tool and holds still.

    Set-up (``qprate/data/models/scenes/pusher.xml``): a 0.5 kg pad on a slide along World +y, servoed by
    the plant like a joint with a PD law (3000 N/m, 60 N s/m, no integral: a spring-damper
    pushing towards its reference). The pad face starts 5 mm from the side of the tool
    capsule, 0.03 m above the tool tip; from t = 0.2 s its reference ramps in 0.1 s to 10 mm
    beyond the tool's start surface, then holds still. The arm runs FMA alone
    (``F_DES = 0``, ``K_F`` = 0.004 m/(N s), 0.05 1/(N m s); tool weight compensated from the
    plant's ToolLoad). Criteria: before the push the tool tip drifts < 0.1 mm; the tool tip
    yields along the push (> 5 mm) with lateral motion < 10 % of that; the sensed contact
    force and moment fall below 5 % of their peaks within 1 s of the pusher coming to rest
    (t = 0.3 s) and stay there.
    """
    q0 = NOMINAL["panda"]
    arm = qprate.load_arm("panda")
    arm.set_mrf("tool_tip")
    arm.update(q0)
    contact_point = arm.frame_pose("ft_sensor").act(np.array([0.0, 0.0, 0.09]))  # on the tool capsule axis
    push = np.array([0.0, 1.0, 0.0])  # World push direction (the pad's local +x, yaw +90 deg)
    face = contact_point - (0.02 + PUSH_GAP) * push  # capsule radius 0.02 m
    plant = Plant.from_shipped("panda", [SceneItem("pusher", tuple(face), (0.0, 0.0, np.pi / 2))],
                               gains={"pusher/slide": PUSHER_GAINS})
    sensor = ForceTorqueSensor(plant)
    force = ForceSource.from_tool_load(sensor.tool, K_FMA, sensor="ft_sensor", name="fma", timeout=None)
    ctrl = qprate.RateController(arm, _resolver(mode), plant.control_period, q0)
    loop = StepLoop(plant, ctrl, SummingJunction([force]), sensor=sensor)
    loop.start(q0)
    tip0 = _site(plant, "tool_tip")

    n = round(2.0 / plant.control_period)
    times, disp = np.zeros(n), np.zeros((n, 3))
    wrench, plant_force = np.zeros((n, 6)), np.zeros(n)
    buf = np.zeros(6)
    for k in range(n):
        s = min(max((plant.time - PUSH_START) / PUSH_RAMP, 0.0), 1.0)
        loop.set_reference("pusher/slide", s * (PUSH_GAP + PUSH_DEPTH))
        times[k] = loop.step().time
        wrench[k] = _contact_world(arm, force)
        disp[k] = _site(plant, "tool_tip").translation - tip0.translation
        d = plant.data
        for i in range(d.ncon):  # plant-side check: MuJoCo's normal contact forces
            mujoco.mj_contactForce(plant.model, d, i, buf)
            plant_force[k] += buf[0]
    f_norm, m_norm = np.linalg.norm(wrench[:, :3], axis=1), np.linalg.norm(wrench[:, 3:], axis=1)
    f_peak, m_peak = f_norm.max(), m_norm.max()
    t_peak = times[int(np.argmax(f_norm))]
    above = np.flatnonzero((f_norm > 0.05 * f_peak) | (m_norm > 0.05 * m_peak))
    t_rest = PUSH_START + PUSH_RAMP
    t_below = times[above[-1] + 1]  # from here on both stay below 5 % of their peaks
    along = float(disp[-1] @ push)
    lateral = float(np.linalg.norm(disp[-1] - along * push))
    pre = times < PUSH_START
    turn = np.rad2deg(_rotation_angle(_site(plant, "tool_tip"), tip0))
    print(f"\n[fma pusher] {mode}: pre-push drift {np.abs(disp[pre]).max() * 1e3:.4f} mm; peak contact force "
          f"{f_peak:.2f} N (MuJoCo contact normal {plant_force.max():.2f} N) and moment {m_peak:.3f} N m at "
          f"t = {t_peak:.3f} s; below 5 % of both peaks from t = {t_below:.3f} s ({t_below - t_rest:.3f} s after "
          f"the pusher came to rest, {t_below - t_peak:.3f} s after the peak); final |f| {f_norm[-1]:.4f} N; "
          f"tip yield along the push {along * 1e3:.2f} mm, lateral {lateral * 1e3:.3f} mm, rotation {turn:.3f} deg")
    assert np.abs(disp[pre]).max() < 1e-4, "FMA alone holds the pose out of contact"
    assert f_peak > 5.0 and abs(plant_force.max() - f_peak) < 0.2 * f_peak, "the pusher really pushed"
    assert np.all(wrench[times < t_peak][:, 1] >= -0.05), "the environment pushes the tool along +y"
    assert along > 0.005, "the arm yields along the push"
    assert lateral < 0.1 * along, "little motion across the push"
    assert t_below - t_rest < 1.0, "the contact wrench decays below 5 % of its peak within 1 s"
    assert plant_force[-1] < 0.05 * plant_force.max()


# ====================================================================== b2. peg in hole
PEG_HALF = 0.010  # [m] half-side of the square peg (the hole's half-side is 0.0105 m)
PEG_LEN = 0.08  # [m]
PEG_TOP = 0.11  # [m] peg's top face along the tool axis, from S (it overlaps the tool's capsule)
PEG_MASS = 0.1  # [kg]
HOLE_TOP = 0.06  # [m] top face of qprate/data/models/scenes/peg_hole_tight.xml above its origin
CHAMFER = 0.006  # [m] depth of the entry chamfer
PEG_OFFSET = np.array([0.003, 0.002])  # [m] start offset of the peg tip from the hole axis (hole x, y)
PEG_TILT = np.deg2rad(3.0)  # [rad] start tilt about the hole's y axis (a face-parallel axis)
PEG_CLEARANCE = 0.005  # [m] start height of the peg tip above the top face
INSERT_SPEED = 0.01  # [m/s] joystick rate along World -z at full deflection
K_PEG = np.array([0.003, 0.003, 0.003, 0.1, 0.1, 0.1])  # [m/(N s)] x3, [1/(N m s)] x3
PEG_RUN = 7.0  # [s]


def _peg_run(mode: str, fma: bool) -> dict[str, np.ndarray]:
    """One insertion from the misaligned start; returns per-step time, depth, tip offset, tilt and wrench.

    The peg (a 0.020 m square box, 0.08 m long, 0.1 kg, friction 0.3) is a body welded to the
    Panda's tool body (added with MjSpec); the MRF is its tip. The hole (``peg_hole_tight``)
    is placed under the tool with its sides parallel to the peg's faces. The start pose (tip
    0.005 m above the top face, offset and tilted) is reached by a kinematic pre-run; the
    stick then commands the constant MRF rate ``INSERT_SPEED`` along World -z, summed with
    FMA on all axes when ``fma``.
    """
    arm = qprate.load_arm("panda")
    arm.update(NOMINAL["panda"])
    wrist_T_s = arm.world_T_wrist.actInv(arm.frame_pose("ft_sensor"))
    arm.set_mrf(wrist_T_s * pin.SE3(np.eye(3), np.array([0.0, 0.0, PEG_TOP + PEG_LEN])))
    rot = arm.world_T_mrf.rotation
    axis = np.cross(rot[:, 2], [0.0, 0.0, -1.0])
    aligned = pin.exp3(axis / np.linalg.norm(axis) * np.arcsin(np.linalg.norm(axis))) @ rot  # peg axis down
    yaw = float(np.arctan2(aligned[1, 0], aligned[0, 0]))
    hole_R = pin.exp3(np.array([0.0, 0.0, yaw]))  # World_R_hole: hole sides along the peg's faces
    centre = arm.world_T_mrf.translation
    tip_start = centre + hole_R @ np.array([*PEG_OFFSET, 0.0])
    start = pin.SE3(pin.exp3(PEG_TILT * hole_R[:, 1]) @ aligned, tip_start)
    surface = (centre[0], centre[1], tip_start[2] - PEG_CLEARANCE - HOLE_TOP)
    ik = qprate.RateController(arm, ReferenceResolver(), 0.002, NOMINAL["panda"])
    reach = PositionSource(start, 20.0)
    q0 = NOMINAL["panda"].copy()
    for _ in range(400):  # kinematic only: the start configuration
        arm.update(q0)
        q0 = ik.step(reach.rate(arm), "crf", q_measured=q0).q_cmd
    arm.update(q0)
    assert np.linalg.norm(reach.error(arm)) < 1e-6

    spec = compose_spec(model_path("panda", "mjcf"),
                        [SceneItem("peg_hole_tight", surface, (0.0, 0.0, yaw), name="hole")])
    izz, ixx = PEG_MASS * (2 * PEG_HALF) ** 2 / 6.0, PEG_MASS * ((2 * PEG_HALF) ** 2 + PEG_LEN**2) / 12.0
    peg = spec.body("tool").add_body(name="peg", pos=[0.0, 0.0, PEG_TOP + PEG_LEN / 2], mass=PEG_MASS,
                                     inertia=[ixx, ixx, izz])
    peg.add_geom(name="peg", type=mujoco.mjtGeom.mjGEOM_BOX, size=[PEG_HALF, PEG_HALF, PEG_LEN / 2],
                 contype=2, conaffinity=1, friction=[0.3, 0.005, 0.0001], solref=[0.005, 1.0],
                 rgba=[0.85, 0.7, 0.2, 1.0])
    peg.add_site(name="peg_tip", pos=[0.0, 0.0, PEG_LEN / 2])
    plant = Plant(spec.compile(), model_name="panda")
    sensor = ForceTorqueSensor(plant)
    assert abs(sensor.tool.mass - 0.6) < 1e-9, "the ToolLoad includes the peg"
    force = ForceSource.from_tool_load(sensor.tool, K_PEG, sensor="ft_sensor", name="fma", timeout=None,
                                       enabled=fma)
    stick = JoystickSource(np.array([0.0, 0.0, INSERT_SPEED, 0.0, 0.0, 0.0]), coords="world",
                           provider=trace_from_segments([(PEG_RUN, np.array([0.0, 0.0, -1.0, 0, 0, 0]))],
                                                        plant.control_period))
    ctrl = qprate.RateController(arm, _resolver(mode), plant.control_period, q0)
    loop = StepLoop(plant, ctrl, SummingJunction([stick, force]), sensor=sensor)
    loop.start(q0)
    hole = _site(plant, "hole/hole")
    n = round(PEG_RUN / plant.control_period)
    out = {"time": np.zeros(n), "depth": np.zeros(n), "offset": np.zeros((n, 2)), "tilt": np.zeros(n),
           "wrench": np.zeros((n, 6))}
    for k in range(n):
        out["time"][k] = loop.step().time
        tip = hole.actInv(_site(plant, "peg_tip"))  # peg tip in the hole frame (+z out of the hole)
        out["depth"][k] = -tip.translation[2]
        out["offset"][k] = tip.translation[:2]
        out["tilt"][k] = np.arccos(np.clip(-tip.rotation[2, 2], -1.0, 1.0))
        out["wrench"][k] = _contact_world(arm, force)
    return out


@pytest.mark.parametrize("mode", MODES)
def test_fma_aligns_and_inserts_a_misaligned_peg(mode: str) -> None:
    """Rate plus FMA on all axes inserts a misaligned peg; rate alone needs far larger lateral force.

    Hole: 0.021 m square, 0.05 m deep, 0.5 mm clearance per side, 45 deg x 6 mm entry
    chamfer, friction 0.3 (``qprate/data/models/scenes/peg_hole_tight.xml``). Start: peg tip 5 mm above
    the top face, 3.6 mm off the hole axis, tilted 3 deg about a face-parallel axis. Stick:
    0.01 m/s along World -z for 7 s. Criteria with FMA (K_F = 0.003 m/(N s), 0.1 1/(N m s)):
    depth below the top face >= 0.030 m, tilt reduced by >= 0.5 deg, peg tip within the
    clearance of the hole axis, axial push on the chamfer < 20 N. Without FMA, from the same
    start: the peg sticks on the chamfer more than 1 s longer, until the servos push more
    than 5 times harder on it, and its peak lateral contact force is more than 3 times that
    with FMA.
    """
    runs = {fma: _peg_run(mode, fma) for fma in (True, False)}
    summary = {}
    for fma, run in runs.items():
        lateral = np.linalg.norm(run["wrench"][:, :2], axis=1)
        past = np.flatnonzero(run["depth"] > CHAMFER + 0.001)  # past the chamfer, in the straight bore
        t_past = run["time"][past[0]] if past.size else np.inf
        axial = run["wrench"][:, 2]  # the hole pushes the peg up (+z) as hard as the peg pushes down [N]
        push_on_chamfer = axial[run["time"] < t_past].max()
        summary[fma] = (t_past, lateral.max(), push_on_chamfer)
        print(f"\n[peg] {mode} {'rate + FMA' if fma else 'rate only '}: depth {run['depth'][-1] * 1e3:.1f} mm; "
              f"past the chamfer at t = {t_past:.3f} s after pushing on it with up to {push_on_chamfer:.1f} N; "
              f"tilt {np.rad2deg(run['tilt'][0]):.2f} -> {np.rad2deg(run['tilt'][-1]):.2f} deg; tip offset "
              f"{np.round(run['offset'][0] * 1e3, 2).tolist()} -> {np.round(run['offset'][-1] * 1e3, 2).tolist()} mm; "
              f"peak lateral force {lateral.max():.1f} N, peak axial {np.abs(axial).max():.1f} N, peak moment "
              f"{np.linalg.norm(run['wrench'][:, 3:], axis=1).max():.2f} N m", end="")
    print()
    fma_run = runs[True]
    assert fma_run["depth"][-1] >= 0.030, "rate + FMA inserts at least 3 cm into the 5 cm hole"
    assert fma_run["tilt"][-1] <= fma_run["tilt"][0] - np.deg2rad(0.5), "FMA aligned the peg with the hole"
    assert np.all(np.abs(fma_run["offset"][-1]) < 0.0105 - PEG_HALF + 2e-4), "peg inside the hole's clearance"
    assert summary[True][2] < 20.0, "with FMA the push on the chamfer stays near v / K_F"
    assert summary[False][0] > summary[True][0] + 1.0, "rate alone sticks on the chamfer for over 1 s longer"
    assert summary[False][2] > 5.0 * summary[True][2], "... until the stiff servos push several times harder"
    assert summary[False][1] > 3.0 * summary[True][1], "rate alone needs far more lateral force"
