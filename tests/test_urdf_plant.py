"""A user's robot file in the MuJoCo plant: URDF through MuJoCo's URDF import, MJCF as it is.

Frames: World (the file's root); Wrist (the Arm's wrist frame) = the plant's site ``wrist``;
MRF = the site ``mrf``. Units: [m], [rad], [N m], [s]. The robots: the UR5, the Panda and the
Kinova Jaco URDFs of example-robot-data (the Kinova with continuous joints: Pinocchio holds
``(cos, sin)`` per continuous joint, the plant one hinge angle), a tiny URDF and MJCF written
here.
"""

from __future__ import annotations

import math
import struct
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate.errors import PlantError, ScenarioError
from qprate.models import model_path
from qprate.sim import ForceTorqueSensor
from qprate.sim import scenario as scenario_module
from qprate.sim import urdf_plant as urdf_module
from qprate.sim.scenario import build, load_scenario, parse_scenario, with_mode
from qprate.sim.urdf_plant import MeshFallbackWarning, find_file, robot_plant

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "qprate" / "data" / "scenarios"
ERD = "package://example-robot-data/robots/"
#: name -> (URDF, base, wrist, nominal joint angles [rad]).
ROBOTS = {
    "ur5": (ERD + "ur_description/urdf/ur5_robot.urdf", "base_link", "tool0", [0.0, -1.2, 1.5, -1.5, -1.57, 0.0]),
    "panda": (ERD + "panda_description/urdf/panda.urdf", "panda_link0", "panda_link8",
              [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]),
    "kinova": (ERD + "kinova_description/robots/kinova.urdf", "j2s6s200_link_base", "j2s6s200_link_6",
               [0.4, 2.6, 1.6, -0.6, 2.2, 2.9]),
}
FK_TOL = 1e-9  # [m] and [rad]


def _file(name: str) -> Path:
    found = find_file(ROBOTS[name][0], ROOT)
    assert found is not None, ROBOTS[name][0]
    return found


def _arm_and_plant(name: str, **kwargs: object) -> tuple[qprate.Arm, qprate.sim.Plant]:
    _, base, wrist, _ = ROBOTS[name]
    arm = qprate.Arm.from_file(_file(name), base, wrist, name=name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshFallbackWarning)  # the Kinova's .dae meshes (tested below)
        plant = robot_plant(_file(name), arm, wrist_T_mrf=pin.SE3(pin.rpy.rpyToMatrix(0.1, -0.2, 0.3),
                                                                   np.array([0.01, 0.02, 0.15])), **kwargs)
    arm.set_mrf(pin.SE3(pin.rpy.rpyToMatrix(0.1, -0.2, 0.3), np.array([0.01, 0.02, 0.15])))
    return arm, plant


def _pose_gap(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(np.linalg.norm(pin.log3(a[:3, :3].T @ b[:3, :3])))


# ---------------------------------------------------------------------- kinematics
@pytest.mark.parametrize("name", list(ROBOTS))
def test_mujoco_forward_kinematics_equal_pinocchio(name: str) -> None:
    arm, plant = _arm_and_plant(name)
    assert plant.arm("").joints == arm.joint_names  # one joint order, by construction
    np.testing.assert_array_equal(plant.joint_index(arm), np.arange(arm.nv))
    rng = np.random.default_rng(7)
    worst = 0.0
    for k in range(40):
        q = arm.random_configuration(rng)
        theta = arm.joint_coordinates(q)
        if k % 2:  # a continuous joint's hinge angle may be any angle: the same pose 2 pi further on
            theta = theta + 2.0 * np.pi * rng.integers(-2, 3, arm.nv) * arm.continuous
        plant.set_configuration(theta, arm)
        arm.update(q)
        for site, pose in (("wrist", arm.world_T_wrist), ("mrf", arm.world_T_mrf)):
            gap = _pose_gap(plant.site_pose(site), pose.homogeneous)
            worst = max(worst, *gap)
    assert worst < FK_TOL
    assert (arm.nq, arm.nv) == ((9, 6) if name == "kinova" else (arm.nv, arm.nv))


# ---------------------------------------------------------------------- servos
@pytest.mark.parametrize("name", list(ROBOTS))
def test_servos_hold_a_configuration_under_gravity(name: str) -> None:
    arm, plant = _arm_and_plant(name)
    q0 = np.array(ROBOTS[name][3])
    plant.reset(q0, arm)
    dof = plant.model.jnt_dofadr[[plant.model.joint(j).id for j in arm.joint_names]]
    for _ in range(250):  # 0.5 s held at the start (bumpless: the integrators carry gravity)
        plant.command(q0, arm)
        plant.step()
    assert np.abs(plant.read_joints(arm) - q0).max() < 1e-9
    np.testing.assert_allclose(plant.torques, plant.data.qfrc_bias[dof], rtol=0, atol=1e-6)
    q1 = q0 + 0.1 * np.resize([1.0, -1.0], arm.nv)  # a new pose, with a new gravity load to find
    for _ in range(2000):  # 4 s
        plant.command(q1, arm)
        plant.step()
    gravity = plant.data.qfrc_bias[dof]
    assert np.abs(gravity).max() > 2.0  # [N m]: the servos carry a real load
    assert np.abs(plant.read_joints(arm) - q1).max() < 1e-3
    np.testing.assert_allclose(plant.torques, gravity, rtol=0, atol=0.05 * np.abs(gravity).max())


def _urdf_joints(path: Path) -> dict[str, ET.Element]:
    return {j.get("name"): j for j in ET.parse(path).getroot().findall("joint")}


@pytest.mark.parametrize("name", list(ROBOTS))
def test_limits_and_effort_limits_are_the_files(name: str) -> None:
    arm, plant = _arm_and_plant(name)
    m = plant.model
    joints = _urdf_joints(_file(name))
    for i, jname in enumerate(arm.joint_names):
        element, jid = joints[jname], m.joint(jname).id
        limit = element.find("limit")
        assert limit is not None
        effort = float(limit.get("effort"))
        aid = m.actuator(jname).id
        assert (m.actuator_trnid[aid, 0], m.actuator_gear[aid, 0]) == (jid, 1.0)
        np.testing.assert_array_equal(m.actuator_ctrlrange[aid], [-effort, effort])
        np.testing.assert_array_equal(m.jnt_actfrcrange[jid], [-effort, effort])
        assert plant.effort[i] == effort
        assert m.dof_armature[m.jnt_dofadr[jid]] == pytest.approx(1e-3 * effort, rel=1e-15)
        if element.get("type") == "continuous":
            assert not m.jnt_limited[jid] and arm.continuous[i]
            assert (plant.q_min[i], plant.q_max[i]) == (-np.inf, np.inf)
        else:
            lower, upper = float(limit.get("lower")), float(limit.get("upper"))
            assert m.jnt_limited[jid]
            np.testing.assert_array_equal(m.jnt_range[jid], [lower, upper])
            assert (plant.q_min[i], plant.q_max[i]) == (lower, upper) == (arm.q_min[i], arm.q_max[i])
    assert m.nu == arm.nv and m.njnt == arm.nv  # every other joint (fingers) welded
    np.testing.assert_array_equal(plant.gains.kp, plant.effort / 0.05)


def test_panda_hand_is_the_sensors_tool() -> None:
    """Everything outboard of the Wrist (hand 0.73 kg, fingers 2 x 0.015 kg) hangs below the F/T site."""
    arm, plant = _arm_and_plant("panda")
    sensor = ForceTorqueSensor(plant)
    assert sensor.tool.mass == pytest.approx(0.76, abs=1e-12)
    q0 = np.array(ROBOTS["panda"][3])
    plant.reset(q0, arm)
    for _ in range(100):  # at rest (held by the servos) after the first physics steps
        plant.command(q0, arm)
        plant.step()
    reading = sensor.read()
    expected = sensor.tool.weight_wrench(sensor.world_R_sensor().T)
    np.testing.assert_allclose(reading, expected, rtol=0, atol=1e-6 * 0.76 * 9.81)
    assert np.linalg.norm(expected[:3]) == pytest.approx(0.76 * 9.81, rel=1e-12)


# ---------------------------------------------------------------------- mesh paths and the fallback
def _binary_stl(path: Path) -> None:
    """A closed tetrahedron (0.05 m edges) as a binary STL."""
    v = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.05]])
    faces = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    data = bytearray(b"\0" * 80) + struct.pack("<I", len(faces))
    for f in faces:
        data += struct.pack("<12fH", 0.0, 0.0, 0.0, *v[list(f)].ravel(), 0)
    path.write_bytes(bytes(data))


def _link(name: str, mesh: str | None) -> str:
    geometry = "" if mesh is None else f'<collision><geometry><mesh filename="{mesh}"/></geometry></collision>'
    inertial = ('<inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>'
                '</inertial>')
    return f'<link name="{name}">{geometry}{inertial}</link>'


def _joint(name: str, kind: str, parent: str, child: str, xyz: str, limit: str = "") -> str:
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="0.3 0 0"/><axis xyz="0 1 0"/>{limit}</joint>')


def tiny_urdf(tmp_path: Path) -> Path:
    """Three links: a readable STL by package://, a .dae by relative path, a missing STL."""
    pkg = tmp_path / "tiny_pkg"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "urdf").mkdir()
    _binary_stl(pkg / "meshes" / "good.stl")
    (pkg / "meshes" / "arm.dae").write_text("<COLLADA/>")
    limit = '<limit lower="-2.5" upper="2.0" effort="30" velocity="2"/>'
    body = "".join([
        _link("root", None), _link("link1", "package://tiny_pkg/meshes/good.stl"),
        _link("link2", "../meshes/arm.dae"), _link("link3", "missing.stl"), '<link name="flange"/>',
        _joint("j1", "revolute", "root", "link1", "0 0 0.1", limit.replace("-2.5", "-2.6")),
        _joint("j2", "revolute", "link1", "link2", "0 0 0.3", limit),
        _joint("j3", "continuous", "link2", "link3", "0.25 0 0", '<limit effort="8" velocity="3"/>'),
        _joint("flange_joint", "fixed", "link3", "flange", "0 0 0.1"),
    ])
    path = pkg / "urdf" / "tiny.urdf"
    path.write_text(f'<?xml version="1.0"?><robot name="tiny">{body}</robot>')
    return path


def test_unusable_meshes_warn_once_and_get_primitives(tmp_path: Path) -> None:
    path = tiny_urdf(tmp_path)
    arm = qprate.Arm.from_file(path, "root", "flange")
    with pytest.warns(MeshFallbackWarning) as record:
        plant = robot_plant(path, arm)
    assert len(record) == 1
    text = str(record[0].message)
    assert "MuJoCo has no decoder for .dae files: ../meshes/arm.dae" in text
    assert "file not found: missing.stl" in text and "good.stl" not in text
    assert "links link2, link3 get collision primitives" in text and str(path) in text
    m = plant.model
    geoms = {m.body(int(m.geom_bodyid[g])).name: int(m.geom_type[g]) for g in range(m.ngeom)}
    assert geoms == {"link1": mujoco.mjtGeom.mjGEOM_MESH, "link2": mujoco.mjtGeom.mjGEOM_CAPSULE,
                     "link3": mujoco.mjtGeom.mjGEOM_CAPSULE}
    g2 = next(g for g in range(m.ngeom) if m.body(int(m.geom_bodyid[g])).name == "link2")
    assert m.geom_size[g2, 1] == pytest.approx(0.125, abs=1e-12)  # half the 0.25 m offset to joint j3
    assert m.geom_size[g2, 0] == pytest.approx(0.025, abs=1e-12)  # 10 % of the length
    assert np.all(m.geom_contype == 2) and np.all(m.geom_conaffinity == 1)
    assert not m.jnt_limited[m.joint("j3").id] and m.jnt_range[m.joint("j1").id, 0] == -2.6
    q = np.array([0.4, -0.7, 3.5])  # the continuous joint past pi
    plant.reset(q, arm)
    for _ in range(250):
        plant.command(q, arm)
        plant.step()
    assert np.abs(plant.read_joints(arm) - q).max() < 1e-9
    arm.update(arm.configuration(q))
    assert max(_pose_gap(plant.site_pose("wrist"), arm.world_T_wrist.homogeneous)) < FK_TOL


def test_a_box_stands_in_for_a_link_without_offsets(tmp_path: Path) -> None:
    path = tiny_urdf(tmp_path)
    arm = qprate.Arm.from_file(path, "root", "link3")  # the Wrist at link3's origin: no child offset
    with pytest.warns(MeshFallbackWarning):
        m = robot_plant(path, arm).model
    g3 = next(g for g in range(m.ngeom) if m.body(int(m.geom_bodyid[g])).name == "link3")
    assert m.geom_type[g3] == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_array_equal(m.geom_size[g3], [0.025, 0.025, 0.025])


def test_package_paths_are_found_in_parents_and_ros_package_path(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    path = tiny_urdf(tmp_path)
    assert find_file("package://tiny_pkg/meshes/good.stl", path.parent) == tmp_path / "tiny_pkg/meshes/good.stl"
    assert find_file("../meshes/arm.dae", path.parent) == path.parent / "../meshes/arm.dae"
    assert find_file("package://other_pkg/m.stl", path.parent) is None
    other = tmp_path / "ws" / "other_pkg"
    other.mkdir(parents=True)
    (other / "m.stl").write_bytes(b"")
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "ws"))
    assert find_file("package://other_pkg/m.stl", path.parent) == other / "m.stl"
    assert find_file(f"file://{other / 'm.stl'}", ROOT) == other / "m.stl"
    assert find_file(ROBOTS["ur5"][0], ROOT) == model_path("kinova").parents[2] / "ur_description/urdf/ur5_robot.urdf"


# ---------------------------------------------------------------------- MJCF by path
MJCF = """<mujoco><compiler angle="radian"/><option timestep="0.001"/><worldbody><body name="base">
<body name="l1" pos="0 0 0.1"><joint name="j1" axis="0 0 1" range="-2 2" actuatorfrcrange="-20 20"/>
<geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03" mass="1"/>
<body name="l2" pos="0 0 0.3"><joint name="j2" axis="0 1 0" range="-2 2" actuatorfrcrange="-15 15"/>
<geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="1"/><site name="flange" pos="0.3 0 0" euler="0 1.2 0.4"/>
</body></body></body></worldbody>{actuators}</mujoco>"""


def test_an_mjcf_file_gets_the_motors_tool_and_sensors_it_lacks(tmp_path: Path) -> None:
    path = tmp_path / "two.xml"
    path.write_text(MJCF.format(actuators=""))
    arm = qprate.Arm.from_file(path, "base", "flange")
    plant = robot_plant(path, arm)
    np.testing.assert_array_equal(plant.effort, [20.0, 15.0])
    assert plant.arm("").joints == arm.joint_names and plant.timestep == 0.001
    q = np.array([0.3, -0.5])
    plant.set_configuration(q, arm)
    arm.update(q)
    assert max(_pose_gap(plant.site_pose("wrist"), arm.world_T_wrist.homogeneous)) < FK_TOL
    assert max(_pose_gap(plant.site_pose("ft_sensor"), arm.world_T_wrist.homogeneous)) < FK_TOL
    assert ForceTorqueSensor(plant).tool.mass == 0.0
    path.write_text(MJCF.format(actuators='<actuator><position joint="j1" kp="10"/></actuator>'))
    with pytest.raises(PlantError, match=r"j1.*no <motor>"):
        robot_plant(path, arm)


def test_the_shipped_panda_mjcf_by_path_keeps_its_own_servo_set_up() -> None:
    arm = qprate.load_arm("panda", kind="mjcf")
    plant = robot_plant(model_path("panda", "mjcf"), arm, wrist_T_mrf=arm.mrf_pose("tool_tip"))
    shipped = qprate.sim.Plant.from_shipped("panda")
    assert plant.arm("").joints == shipped.arm("").joints == arm.joint_names
    np.testing.assert_array_equal(plant.effort, shipped.effort)
    assert ForceTorqueSensor(plant).tool.mass == ForceTorqueSensor(shipped).tool.mass
    q = np.array(ROBOTS["panda"][3])
    plant.set_configuration(q, arm)
    assert max(_pose_gap(plant.site_pose("mrf"), plant.site_pose("tool_tip"))) < FK_TOL


def test_a_scenario_runs_an_mjcf_file_by_path() -> None:
    arm = qprate.load_arm("panda", kind="mjcf")
    arm.set_mrf("tool_tip")
    start = np.array(ROBOTS["panda"][3])
    arm.update(start + 0.15)
    target = arm.world_T_mrf
    data = {
        "duration": 3.0,
        "robot": {"file": str(model_path("panda", "mjcf")), "base": "base", "wrist": "wrist", "mrf": "tool_tip",
                  "start": start.tolist()},
        "controller": {"mode": "qp", "gains": 3.0, "max_linear": 0.3, "max_angular": 1.0,
                       "target": {"position": target.translation.tolist(),
                                  "rpy": pin.rpy.matrixToRpy(target.rotation).tolist()}},
        "stop": {"position_tolerance": 2e-4, "orientation_tolerance": 0.02},
    }
    with pytest.raises(ScenarioError, match=r"velocity_limits.*panda\.xml") as info:  # MJCF: no velocity limits
        parse_scenario(data)
    assert info.value.field == "robot.velocity_limits"
    data["robot"]["velocity_limits"] = [2.175] * 4 + [2.61] * 3  # the Panda's [rad/s]
    s = parse_scenario(data)
    setup = build(s)
    log = setup.runner.run(s.duration, setup.until)
    assert log.steps < setup.steps and log.pose_error()[0, 0] > 0.1
    assert log.pose_error()[-1, 0] <= 2e-4 and log.fk_mismatch().max() < FK_TOL


def test_an_external_model_gives_its_urdf_plant() -> None:
    """An entry of qprate.models.EXTERNAL (the UR5 of example-robot-data) is run as its URDF file."""
    data = {"duration": 1.0, "robot": {"model": "ur5", "start": ROBOTS["ur5"][3]},
            "controller": {"mode": "qp", "gains": 1.0, "target": {"position": [0.4, 0.1, 0.3], "rpy": [0.0] * 3}}}
    s = parse_scenario(data)
    assert (s.model, Path(s.file), s.base, s.wrist, s.mrf) == ("ur5", _file("ur5"), "base_link", "tool0", "tool0")
    setup = build(s)
    assert setup.plant.arm("").joints == setup.controller.arm.joint_names
    with pytest.raises(ScenarioError, match=r"robot\.base.*unknown"):
        parse_scenario({**data, "robot": {**data["robot"], "base": "base_link"}})


# ---------------------------------------------------------------------- scenario fields
def _scenario(file: str, **robot: object) -> dict:
    return {
        "duration": 1.0,
        "robot": {"file": file, "base": "root", "wrist": "flange", "start": [0.0, 0.0, 0.0], **robot},
        "controller": {"mode": "qp", "gains": 1.0, "target": {"position": [0.3, 0.0, 0.4], "rpy": [0.0, 0.0, 0.0]}},
    }


@pytest.mark.parametrize(
    ("robot", "field", "named"),
    [
        ({"file": "urdf/none.urdf"}, "robot.file", "urdf/none.urdf"),
        ({"file": "meshes/good.stl"}, "robot.file", "good.stl"),
        ({"base": "plinth"}, "robot.base", "plinth"),
        ({"wrist": "hand"}, "robot.wrist", "hand"),
        ({"base": "link3", "wrist": "link1"}, "robot.wrist", "tiny.urdf"),
        ({"mrf": "link2"}, "robot.mrf", "link2"),
        ({"mrf": {"position": [0.0, 0.1]}}, "robot.mrf.position", "3 numbers"),
        ({"mrf": {"position": [0.0, 0.0, 0.1], "yaw": 1.0}}, "robot.mrf.yaw", "unknown"),
        ({"model": "panda"}, "robot.file", "exclude"),
        ({"arm": "left_"}, "robot.arm", "unknown"),
        ({"start": [0.0, 0.0]}, "robot.start", "3 numbers"),
    ],
)
def test_bad_robot_fields_are_named_before_anything_is_built(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                             robot: dict, field: str, named: str) -> None:
    tiny_urdf(tmp_path)

    def never(*_: object, **__: object) -> None:
        raise AssertionError("a plant was built")

    monkeypatch.setattr(scenario_module, "robot_plant", never)
    monkeypatch.setattr(urdf_module, "urdf_spec", never)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(_scenario(**{"file": "urdf/tiny.urdf", **robot}), base_dir=tmp_path / "tiny_pkg")
    assert info.value.field == field
    assert isinstance(info.value, qprate.QprateError)
    assert field in str(info.value) and named in str(info.value)
    if field in ("robot.base", "robot.wrist"):
        assert "tiny.urdf" in str(info.value)  # the robot file is named too


def test_a_robot_file_scenario_parses_and_overrides_its_mode(tmp_path: Path) -> None:
    tiny_urdf(tmp_path)
    data = _scenario("urdf/tiny.urdf", mrf={"position": [0.0, 0.0, 0.05], "rpy": [0.0, 0.0, 0.5]})
    s = parse_scenario(data, base_dir=tmp_path / "tiny_pkg")
    assert (s.model, s.base, s.wrist, s.mrf, s.mode) == ("", "root", "flange", "", "qp")
    assert Path(s.file) == tmp_path / "tiny_pkg" / "urdf" / "tiny.urdf"
    assert s.mrf_offset.isApprox(pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, 0.5), np.array([0.0, 0.0, 0.05])), 1e-15)
    assert with_mode(s, "reference").mode == "reference" and s.robot_name == "tiny.urdf"
    with pytest.raises(ScenarioError, match="override") as info:
        with_mode(s, "fast")
    assert info.value.field == "controller.mode"
    default = parse_scenario(_scenario("urdf/tiny.urdf"), base_dir=tmp_path / "tiny_pkg")
    assert default.mrf == "flange" and default.mrf_offset is None


# ---------------------------------------------------------------------- the shipped example scenarios
@pytest.mark.parametrize("mode", ["qp", "reference"])
@pytest.mark.parametrize("name", ["reach_ur5", "reach_panda_urdf", "reach_kinova"])
def test_example_scenarios_reach_their_targets_in_both_modes(name: str, mode: str) -> None:
    s = load_scenario(SCENARIOS / f"{name}.toml", mode=mode)
    assert s.mode == mode and s.file
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        setup = build(s)
    assert [w.category for w in caught] == ([MeshFallbackWarning] if name == "reach_kinova" else [])
    log = setup.runner.run(s.duration, setup.until)
    assert log.steps < setup.steps  # stopped early: the target held within the tolerances
    position, angle = log.pose_error()[-1]
    print(f"{name} {mode}: {log.steps} steps, position error {position * 1e3:.3f} mm, "
          f"orientation error {math.degrees(angle):.4f} deg")
    assert position <= s.stop_position
    assert angle <= math.radians(s.stop_orientation_deg)
    assert log.pose_error()[0, 0] > 0.15  # [m]: a real reach
    assert log.fk_mismatch().max() < FK_TOL  # Pinocchio's MRF = the plant's mrf site, every step
    if name == "reach_kinova":  # joint 6 turned on through pi: the hinge angle, unwrapped
        assert s.start[5] < np.pi < log["q"][-1, 5]
        assert np.abs(np.diff(log["q_cmd"][:, 5])).max() < 0.01


KINOVA_TASK = """
name = "kinova_task"
seed = 2

[robot]
model = "kinova"
mrf = "j2s6s200_end_effector"
start = [0.4, 2.6, 1.6, -0.6, 2.2, 2.9]

[controller]
mode = "{mode}"
rate = 500.0

[sources.position]
gains = 3.0
orientation = "log"
max_linear = 0.3
max_angular = 1.0

[[phase]]
name = "reach"
sources = ["position"]
timeout = 4.0
target.position = {{ position = [0.0341, 0.198, 1.06], rpy = [-0.5884, -0.9939, 1.6773] }}
end = [{{ kind = "pose", position_tolerance = 0.0005, orientation_tolerance = 0.25, hold = 0.1 }}]
"""


@pytest.mark.parametrize("mode", ["qp", "reference"])
def test_task_script_drives_an_external_urdf_robot(tmp_path: Path, mode: str) -> None:
    """A task script naming the Kinova (continuous joints, URDF plant) reaches its target in both modes."""
    from qprate.tasks import build_task, load_task_script, run_task

    path = tmp_path / "kinova_task.toml"
    path.write_text(KINOVA_TASK.format(mode=mode))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshFallbackWarning)
        setup = build_task(load_task_script(path))
    (outcome,) = run_task(setup)
    assert outcome.ended_by.endswith(":pose")
    assert outcome.position_error < 5e-4 and outcome.orientation_error < math.radians(0.25)
