"""Consistency tests of the generated URDF (Pinocchio) and MJCF (MuJoCo) models.

Frames: World is the Pinocchio universe and the MuJoCo world body. Units: [m],
[rad], [kg], [kg m^2], [rad/s], [N m].
"""

from __future__ import annotations

import functools
import importlib.util
import math
import sys
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from qprate.errors import JointLimitError
from qprate.limits import JointBounds
from qprate.models import load_arm
from qprate.resources import models_dir

#: The shipped model files (package data) and the generator that writes them (repository).
MODELS_DIR = models_dir()
GENERATOR = Path(__file__).resolve().parents[1] / "models" / "generate.py"
N_SAMPLES = 1000
POS_TOL = 1e-9
ROT_TOL = 1e-9


def _load_generator() -> ModuleType:
    """Import ``models/generate.py`` as a module."""
    spec = importlib.util.spec_from_file_location("qprate_models_generate", GENERATOR)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


GEN = _load_generator()
MODEL_NAMES = sorted(GEN.ROBOTS)
SITE_KINDS = ("wrist", "flange", "ft_sensor", "tool_tip", "camera")


@dataclass
class Loaded:
    """Both models of one robot.

    Attributes:
        spec: Generator specification.
        pin_model: Pinocchio model built from the URDF.
        mj_model: MuJoCo model compiled from the MJCF.
    """

    spec: object
    pin_model: pin.Model
    mj_model: mujoco.MjModel


@functools.cache
def load(name: str) -> Loaded:
    """Load (once) the URDF and MJCF of a model."""
    return Loaded(
        spec=GEN.ROBOTS[name],
        pin_model=pin.buildModelFromUrdf(str(MODELS_DIR / f"{name}.urdf")),
        mj_model=mujoco.MjModel.from_xml_path(str(MODELS_DIR / f"{name}.xml")),
    )


def joint_names(spec: object) -> list[str]:
    """Names of all revolute joints of a model."""
    return [f"{m.prefix}joint{i}" for m in spec.mounts for i in range(1, len(spec.arm.joints) + 1)]


def joint_table(spec: object) -> dict[str, object]:
    """Generator joint specification by joint name."""
    return {
        f"{m.prefix}joint{i}": joint
        for m in spec.mounts
        for i, joint in enumerate(spec.arm.joints, start=1)
    }


def named_frames(spec: object) -> list[tuple[str, str]]:
    """Every named frame as ``(name, MuJoCo object kind)`` (``body``/``site``)."""
    frames: list[tuple[str, str]] = []
    for mount in spec.mounts:
        p = mount.prefix
        frames.append((f"{p}base", "body"))
        frames += [(f"{p}link{i}", "body") for i in range(1, len(spec.arm.joints) + 1)]
        frames += [(f"{p}{kind}", "site") for kind in SITE_KINDS]
    return frames


def mj_id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    """MuJoCo object id, asserting the object exists."""
    index = mujoco.mj_name2id(model, kind, name)
    assert index >= 0, f"MuJoCo object {name!r} ({kind}) missing"
    return index


def random_configurations(spec: object, seed: int) -> dict[str, np.ndarray]:
    """Uniform samples inside the generator's joint limits, by joint name."""
    rng = np.random.default_rng(seed)
    return {
        name: rng.uniform(joint.lower, joint.upper, N_SAMPLES)
        for name, joint in joint_table(spec).items()
    }


def pin_q(model: pin.Model, samples: dict[str, np.ndarray]) -> np.ndarray:
    """Pinocchio configurations ``(N_SAMPLES, nq)`` mapped by joint name."""
    q = np.zeros((N_SAMPLES, model.nq))
    assert model.njoints - 1 == len(samples)
    for name, values in samples.items():
        assert model.existJointName(name), name
        joint = model.joints[model.getJointId(name)]
        assert joint.nq == 1
        q[:, joint.idx_q] = values
    return q


def mj_q(model: mujoco.MjModel, samples: dict[str, np.ndarray]) -> np.ndarray:
    """MuJoCo configurations ``(N_SAMPLES, nq)`` mapped by joint name."""
    q = np.zeros((N_SAMPLES, model.nq))
    assert model.njnt == len(samples)
    for name, values in samples.items():
        q[:, model.jnt_qposadr[mj_id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = values
    return q


def pin_poses(model: pin.Model, q: np.ndarray, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """World positions ``(N, F, 3)`` and rotations ``(N, F, 3, 3)`` of frames."""
    data = model.createData()
    ids = []
    for name in names:
        assert model.existFrame(name), f"Pinocchio frame {name!r} missing"
        ids.append(model.getFrameId(name))
    pos = np.empty((len(q), len(ids), 3))
    rot = np.empty((len(q), len(ids), 3, 3))
    for n, qn in enumerate(q):
        pin.framesForwardKinematics(model, data, qn)
        for f, fid in enumerate(ids):
            pose = data.oMf[fid]
            pos[n, f] = pose.translation
            rot[n, f] = pose.rotation
    return pos, rot


def mj_poses(
    model: mujoco.MjModel, q: np.ndarray, frames: list[tuple[str, str]]
) -> tuple[np.ndarray, np.ndarray]:
    """World positions ``(N, F, 3)`` and rotations ``(N, F, 3, 3)`` of bodies/sites."""
    data = mujoco.MjData(model)
    bodies = [(f, mj_id(model, mujoco.mjtObj.mjOBJ_BODY, n)) for f, (n, k) in enumerate(frames) if k == "body"]
    sites = [(f, mj_id(model, mujoco.mjtObj.mjOBJ_SITE, n)) for f, (n, k) in enumerate(frames) if k == "site"]
    b_cols, b_ids = (list(x) for x in zip(*bodies, strict=True))
    s_cols, s_ids = (list(x) for x in zip(*sites, strict=True))
    pos = np.empty((len(q), len(frames), 3))
    rot = np.empty((len(q), len(frames), 9))
    for n, qn in enumerate(q):
        data.qpos[:] = qn
        mujoco.mj_kinematics(model, data)
        pos[n, b_cols] = data.xpos[b_ids]
        rot[n, b_cols] = data.xmat[b_ids]
        pos[n, s_cols] = data.site_xpos[s_ids]
        rot[n, s_cols] = data.site_xmat[s_ids]
    return pos, rot.reshape(len(q), len(frames), 3, 3)


def rotation_errors(r_a: np.ndarray, r_b: np.ndarray) -> np.ndarray:
    """Angles of ``R_a^T R_b`` [rad] via ``pin.log3``, for stacks ``(..., 3, 3)``."""
    rel = np.einsum("...ji,...jk->...ik", r_a, r_b).reshape(-1, 3, 3)
    angles = np.array([np.linalg.norm(pin.log3(r)) for r in rel])
    return angles.reshape(r_a.shape[:-2])


def frame_discrepancy(name: str, seed: int = 0) -> tuple[float, float]:
    """Max World position [m] and orientation [rad] gap, Pinocchio vs MuJoCo."""
    robot = load(name)
    frames = named_frames(robot.spec)
    samples = random_configurations(robot.spec, seed)
    p_pos, p_rot = pin_poses(robot.pin_model, pin_q(robot.pin_model, samples), [n for n, _ in frames])
    m_pos, m_rot = mj_poses(robot.mj_model, mj_q(robot.mj_model, samples), frames)
    pos_err = np.linalg.norm(p_pos - m_pos, axis=-1)
    rot_err = rotation_errors(p_rot, m_rot)
    return float(pos_err.max()), float(rot_err.max())


def rot_x(angle: float) -> np.ndarray:
    """Rotation about x [rad]."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(angle: float) -> np.ndarray:
    """Rotation about z [rad]."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def homogeneous(rot: np.ndarray, pos: tuple[float, float, float]) -> np.ndarray:
    """4x4 transform."""
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = pos
    return t


# ---------------------------------------------------------------------------
# Kinematics.
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_named_frames_agree(name: str) -> None:
    """Every named frame has the same World pose in Pinocchio and MuJoCo."""
    pos_err, rot_err = frame_discrepancy(name)
    assert pos_err < POS_TOL, f"{name}: position gap {pos_err:.3e} m"
    assert rot_err < ROT_TOL, f"{name}: orientation gap {rot_err:.3e} rad"


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_camera_is_lens_rotated_about_x(name: str) -> None:
    """The MuJoCo camera is the OpenCV lens site turned by pi about its x."""
    robot = load(name)
    model = robot.mj_model
    data = mujoco.MjData(model)
    samples = random_configurations(robot.spec, seed=1)
    qs = mj_q(model, samples)[:100]
    flip = rot_x(math.pi)
    for mount in robot.spec.mounts:
        cam = mj_id(model, mujoco.mjtObj.mjOBJ_CAMERA, f"{mount.prefix}camera")
        site = mj_id(model, mujoco.mjtObj.mjOBJ_SITE, f"{mount.prefix}camera")
        assert model.cam_bodyid[cam] == model.site_bodyid[site]
        assert model.cam_bodyid[cam] == mj_id(
            model, mujoco.mjtObj.mjOBJ_BODY, f"{mount.prefix}link{len(robot.spec.arm.joints)}"
        )
        assert model.cam_fovy[cam] == pytest.approx(GEN.CAMERA_FOVY, abs=1e-12)
        for q in qs:
            data.qpos[:] = q
            mujoco.mj_fwdPosition(model, data)  # cameras are placed by mj_camlight
            r_site = data.site_xmat[site].reshape(3, 3)
            r_cam = data.cam_xmat[cam].reshape(3, 3)
            assert np.linalg.norm(data.cam_xpos[cam] - data.site_xpos[site]) < POS_TOL
            assert np.linalg.norm(pin.log3((r_site @ flip).T @ r_cam)) < ROT_TOL


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_tip_frames_geometry(name: str) -> None:
    """Offsets of wrist, flange, sensor, tool tip and lens on the last link."""
    robot = load(name)
    model, data = robot.pin_model, robot.pin_model.createData()
    n_joints = len(robot.spec.arm.joints)
    flange = robot.spec.arm.flange
    expected = {
        "wrist": (0.0, 0.0, 0.0),
        "flange": (0.0, 0.0, flange),
        "ft_sensor": (0.0, 0.0, flange + 0.03),
        "tool_tip": (0.0, 0.0, flange + 0.03 + 0.12),
        "camera": (0.07, 0.0, flange),
    }
    samples = random_configurations(robot.spec, seed=7)
    pin.framesForwardKinematics(model, data, pin_q(model, samples)[0])
    for mount in robot.spec.mounts:
        last = data.oMf[model.getFrameId(f"{mount.prefix}link{n_joints}")]
        for kind, xyz in expected.items():
            rel = last.actInv(data.oMf[model.getFrameId(f"{mount.prefix}{kind}")])
            assert np.allclose(rel.translation, xyz, rtol=0.0, atol=1e-12), kind
            assert np.allclose(rel.rotation, np.eye(3), rtol=0.0, atol=1e-12), kind


# Published modified DH tables (a_{i-1}, d_i, alpha_{i-1}) and flange offsets,
# written out again here to check the generator's conversion independently.
DH_TABLES = {
    "puma560": (
        [
            (0.0, 0.0, 0.0),
            (0.0, 0.0, -math.pi / 2),
            (0.4318, 0.15005, 0.0),
            (0.0203, 0.4318, -math.pi / 2),
            (0.0, 0.0, math.pi / 2),
            (0.0, 0.0, -math.pi / 2),
        ],
        0.0563,
    ),
    "panda": (
        [
            (0.0, 0.333, 0.0),
            (0.0, 0.0, -math.pi / 2),
            (0.0, 0.316, math.pi / 2),
            (0.0825, 0.0, math.pi / 2),
            (-0.0825, 0.384, -math.pi / 2),
            (0.0, 0.0, math.pi / 2),
            (0.088, 0.0, math.pi / 2),
        ],
        0.107,
    ),
}

BASE_PLACEMENTS = {
    "puma560": {"": ((0.0, 0.0, 0.0), 0.0)},
    "panda": {"": ((0.0, 0.0, 0.0), 0.0)},
    "dual_panda": {"left_": ((0.0, 0.45, 0.0), 0.0), "right_": ((0.0, -0.45, 0.0), 0.0)},
    "quad_panda": {
        "a_": ((0.0, 0.45, 0.0), 0.0),
        "b_": ((0.0, -0.45, 0.0), 0.0),
        "c_": ((1.6, 0.45, 0.0), math.pi),
        "d_": ((1.6, -0.45, 0.0), math.pi),
    },
}


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_against_published_dh(name: str) -> None:
    """Pinocchio link and flange poses equal the product of the published DH."""
    robot = load(name)
    model, data = robot.pin_model, robot.pin_model.createData()
    table, flange = DH_TABLES[robot.spec.arm.name]
    placements = BASE_PLACEMENTS[name]
    assert sorted(placements) == sorted(m.prefix for m in robot.spec.mounts)
    samples = random_configurations(robot.spec, seed=2)
    for q in pin_q(model, samples)[:50]:
        pin.framesForwardKinematics(model, data, q)
        for prefix, (xyz, yaw) in placements.items():
            t = homogeneous(rot_z(yaw), xyz)
            base = data.oMf[model.getFrameId(f"{prefix}base")]
            assert np.allclose(base.homogeneous, t, rtol=0.0, atol=1e-12)
            for i, (a, d, alpha) in enumerate(table, start=1):
                qi = q[model.joints[model.getJointId(f"{prefix}joint{i}")].idx_q]
                t = t @ homogeneous(rot_x(alpha), (a, 0.0, 0.0))
                t = t @ homogeneous(rot_z(qi), (0.0, 0.0, 0.0)) @ homogeneous(np.eye(3), (0.0, 0.0, d))
                link = data.oMf[model.getFrameId(f"{prefix}link{i}")]
                assert np.allclose(link.homogeneous, t, rtol=0.0, atol=1e-12), (prefix, i)
            t = t @ homogeneous(np.eye(3), (0.0, 0.0, flange))
            flange_pose = data.oMf[model.getFrameId(f"{prefix}flange")]
            assert np.allclose(flange_pose.homogeneous, t, rtol=0.0, atol=1e-12)


def test_panda_zero_pose_flange() -> None:
    """Panda flange at q = 0 is at the well-known (0.088, 0, 0.926) [m]."""
    model = load("panda").pin_model
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.zeros(model.nq))
    flange = data.oMf[model.getFrameId("flange")]
    assert np.allclose(flange.translation, [0.088, 0.0, 0.926], rtol=0.0, atol=1e-12)
    assert np.allclose(flange.rotation, np.diag([1.0, -1.0, -1.0]), rtol=0.0, atol=1e-12)


def test_euler_convention_matches_urdf_rpy() -> None:
    """MuJoCo ``euler`` under the generator's compiler equals URDF ``rpy``."""
    rpy = (0.3, -0.7, 1.1)
    xml = (
        f"<mujoco>{GEN.MJCF_COMPILER}<worldbody><body euler='{GEN.fmts(rpy)}'>"
        "<inertial pos='0 0 0' mass='1' diaginertia='1 1 1'/></body></worldbody></mujoco>"
    )
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    r_mj = data.xmat[1].reshape(3, 3)
    r_urdf = pin.rpy.rpyToMatrix(*rpy)
    assert np.linalg.norm(pin.log3(r_urdf.T @ r_mj)) < 1e-12
    for name in MODEL_NAMES:
        assert GEN.MJCF_COMPILER in (MODELS_DIR / f"{name}.xml").read_text(encoding="utf-8")


# ---------------------------------------------------------------------------
# Limits, actuation, options.
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_joint_tables(name: str) -> None:
    """Limits, velocities, efforts, damping and armature in both files."""
    robot = load(name)
    pm, mm = robot.pin_model, robot.mj_model
    table = joint_table(robot.spec)
    assert pm.nq == pm.nv == mm.nq == mm.nv == mm.nu == len(table)
    for jname, joint in table.items():
        idx = pm.joints[pm.getJointId(jname)].idx_q
        assert pm.lowerPositionLimit[idx] == joint.lower
        assert pm.upperPositionLimit[idx] == joint.upper
        assert pm.velocityLimit[idx] == joint.velocity
        assert pm.effortLimit[idx] == joint.effort
        assert pm.damping[idx] == joint.damping
        jid = mj_id(mm, mujoco.mjtObj.mjOBJ_JOINT, jname)
        assert mm.jnt_type[jid] == mujoco.mjtJoint.mjJNT_HINGE
        assert mm.jnt_limited[jid] == 1
        assert tuple(mm.jnt_range[jid]) == (joint.lower, joint.upper)
        assert np.array_equal(mm.jnt_axis[jid], [0.0, 0.0, 1.0])
        assert np.array_equal(mm.jnt_pos[jid], [0.0, 0.0, 0.0])
        assert mm.jnt_actfrclimited[jid] == 1
        assert tuple(mm.jnt_actfrcrange[jid]) == (-joint.effort, joint.effort)
        dof = mm.jnt_dofadr[jid]
        assert mm.dof_damping[dof] == joint.damping
        assert mm.dof_armature[dof] == joint.armature
        assert 0.01 <= joint.armature <= 0.1
        act = mj_id(mm, mujoco.mjtObj.mjOBJ_ACTUATOR, jname)
        assert mm.actuator_trntype[act] == mujoco.mjtTrn.mjTRN_JOINT
        assert mm.actuator_trnid[act, 0] == jid
        assert mm.actuator_gear[act, 0] == 1.0
        assert mm.actuator_ctrllimited[act] == 1
        assert tuple(mm.actuator_ctrlrange[act]) == (-joint.effort, joint.effort)


EXPECTED_LIMITS = {
    "puma560": (
        [(-160, 160), (-225, 45), (-45, 225), (-110, 170), (-100, 100), (-266, 266)],
        [2.5, 2.5, 2.5, 4.0, 4.0, 4.0],
        [97.6, 186.4, 89.4, 24.2, 20.1, 21.3],
    ),
    "panda": (
        [
            (-2.8973, 2.8973),
            (-1.7628, 1.7628),
            (-2.8973, 2.8973),
            (-3.0718, -0.0698),
            (-2.8973, 2.8973),
            (-0.0175, 3.7525),
            (-2.8973, 2.8973),
        ],
        [2.175] * 4 + [2.61] * 3,
        [87.0] * 4 + [12.0] * 3,
    ),
}


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_published_limits(name: str) -> None:
    """The generator tables hold the published limits."""
    arm = GEN.ROBOTS[name].arm
    limits, velocities, efforts = EXPECTED_LIMITS[arm.name]
    scale = math.pi / 180.0 if arm.name == "puma560" else 1.0
    for joint, (lo, hi), vel, eff in zip(arm.joints, limits, velocities, efforts, strict=True):
        assert joint.lower == pytest.approx(lo * scale, abs=1e-15)
        assert joint.upper == pytest.approx(hi * scale, abs=1e-15)
        assert joint.velocity == vel
        assert joint.effort == eff


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_mujoco_options_and_contacts(name: str) -> None:
    """Step, integrator, gravity, primitive geoms and contact filtering."""
    mm = load(name).mj_model
    assert mm.opt.timestep == 0.0005
    assert mm.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert np.array_equal(mm.opt.gravity, [0.0, 0.0, -9.81])
    assert mm.ngeom > 0 and mm.nmesh == 0
    allowed = {int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_BOX)}
    assert set(mm.geom_type.tolist()) <= allowed
    assert np.all(mm.geom_contype == 2) and np.all(mm.geom_conaffinity == 1)

    def collides(t1: int, a1: int, t2: int, a2: int) -> bool:
        return bool((t1 & a2) or (t2 & a1))

    assert not collides(2, 1, 2, 1)
    assert collides(2, 1, 3, 3)
    data = mujoco.MjData(mm)
    samples = random_configurations(load(name).spec, seed=3)
    for q in mj_q(mm, samples)[:50]:
        data.qpos[:] = q
        mujoco.mj_forward(mm, data)
        assert data.ncon == 0


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_urdf_structure(name: str) -> None:
    """URDF: limits on every revolute joint, inertials on moving links, no meshes."""
    root = ET.parse(MODELS_DIR / f"{name}.urdf").getroot()
    assert root.find(".//mesh") is None
    revolute = [j for j in root.iter("joint") if j.get("type") == "revolute"]
    assert len(revolute) == len(joint_names(GEN.ROBOTS[name]))
    links = {link.get("name"): link for link in root.iter("link")}
    for joint in revolute:
        limit = joint.find("limit")
        assert limit is not None
        assert all(limit.get(k) is not None for k in ("lower", "upper", "velocity", "effort"))
        child = joint.find("child").get("link")
        assert links[child].find("inertial") is not None
    for link in links.values():
        for geometry in link.iter("geometry"):
            assert {g.tag for g in geometry} <= {"cylinder", "box"}
    assert set(links) >= {n for n, _ in named_frames(GEN.ROBOTS[name])}
    for mount in GEN.ROBOTS[name].mounts:
        assert links[f"{mount.prefix}ft_sensor"].find("inertial") is not None
        assert links[f"{mount.prefix}tool_tip"].find("inertial") is None


# ---------------------------------------------------------------------------
# Inertia.
# ---------------------------------------------------------------------------


def assert_physical(inertia: np.ndarray, what: str) -> None:
    """Positive definite and triangle inequality."""
    eig = np.linalg.eigvalsh(inertia)
    assert eig.min() > 0.0, f"{what}: not positive definite {eig}"
    a, b, c = np.sort(eig)
    assert a + b >= c * (1.0 - 1e-12), f"{what}: triangle inequality {eig}"


def mj_body_inertia(mm: mujoco.MjModel, data: mujoco.MjData, body: int) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, World COM and World inertia about the COM of a MuJoCo body."""
    rot = data.ximat[body].reshape(3, 3)
    return (
        float(mm.body_mass[body]),
        data.xipos[body].copy(),
        rot @ np.diag(mm.body_inertia[body]) @ rot.T,
    )


def lump(parts: list[tuple[float, np.ndarray, np.ndarray]]) -> tuple[float, np.ndarray, np.ndarray]:
    """Combine ``(mass, com, inertia about com)`` in a common frame."""
    mass = sum(m for m, _, _ in parts)
    com = sum(m * c for m, c, _ in parts) / mass
    inertia = np.zeros((3, 3))
    for m, c, i in parts:
        r = c - com
        inertia += i + m * (r @ r * np.eye(3) - np.outer(r, r))
    return mass, com, inertia


def jointless_subtree(mm: mujoco.MjModel, body: int) -> list[int]:
    """``body`` and its descendants reached without crossing a joint."""
    out = [body]
    for child in range(mm.nbody):
        if mm.body_parentid[child] in out and child not in out and mm.body_jntnum[child] == 0:
            out.append(child)
    return out


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_inertias_physical(name: str) -> None:
    """Every table entry and every MuJoCo/Pinocchio body is physically valid."""
    robot = load(name)
    arm = robot.spec.arm
    for k, inertial in enumerate([arm.base_inertial, GEN.TOOL_INERTIAL] + [j.inertial for j in arm.joints]):
        ixx, iyy, izz, ixy, ixz, iyz = inertial.inertia
        assert inertial.mass > 0.0
        assert_physical(np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]), f"table {k}")
    mm = robot.mj_model
    for body in range(1, mm.nbody):
        if robot.spec.cell and body == mj_id(mm, mujoco.mjtObj.mjOBJ_BODY, GEN.CELL_BODY):
            assert mm.body_parentid[body] == 0 and mm.body_jntnum[body] == 0
            assert mm.body_mass[body] == 0.0 and np.all(mm.body_inertia[body] == 0.0)
            assert np.all(mm.body_pos[body] == 0.0) and np.array_equal(mm.body_quat[body], [1.0, 0.0, 0.0, 0.0])
            continue
        assert mm.body_mass[body] > 0.0
        assert_physical(np.diag(mm.body_inertia[body]), mujoco.mj_id2name(mm, mujoco.mjtObj.mjOBJ_BODY, body))
    pm = robot.pin_model
    for jid in range(pm.njoints):
        assert_physical(pm.inertias[jid].inertia, pm.names[jid])


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_masses_and_inertias_agree(name: str) -> None:
    """Pinocchio joint inertias equal MuJoCo bodies lumped the same way."""
    robot = load(name)
    pm, mm = robot.pin_model, robot.mj_model
    pdata = pm.createData()
    mdata = mujoco.MjData(mm)
    samples = random_configurations(robot.spec, seed=4)
    qp, qm = pin_q(pm, samples)[0], mj_q(mm, samples)[0]
    pin.forwardKinematics(pm, pdata, qp)
    mdata.qpos[:] = qm
    mujoco.mj_kinematics(mm, mdata)
    moving_bodies = set()
    for jname in joint_names(robot.spec):
        jid = pm.getJointId(jname)
        body = mm.jnt_bodyid[mj_id(mm, mujoco.mjtObj.mjOBJ_JOINT, jname)]
        subtree = jointless_subtree(mm, body)
        moving_bodies.update(subtree)
        mass, com, inertia = lump([mj_body_inertia(mm, mdata, b) for b in subtree])
        pose = pdata.oMi[jid]
        ref = pm.inertias[jid]
        assert mass == pytest.approx(ref.mass, rel=1e-14), jname
        assert np.allclose(com, pose.act(ref.lever), rtol=0.0, atol=1e-12), jname
        ref_inertia = pose.rotation @ ref.inertia @ pose.rotation.T
        assert np.allclose(inertia, ref_inertia, rtol=1e-12, atol=1e-15), jname
    static = [b for b in range(1, mm.nbody) if b not in moving_bodies]
    assert all(mm.body_weldid[b] == 0 for b in static)
    mass, com, inertia = lump([mj_body_inertia(mm, mdata, b) for b in static])
    ref = pm.inertias[0]
    assert mass == pytest.approx(ref.mass, rel=1e-14)
    assert np.allclose(com, ref.lever, rtol=0.0, atol=1e-12)
    assert np.allclose(inertia, ref.inertia, rtol=1e-12, atol=1e-15)
    moving = pin.computeTotalMass(pm)
    n_arms = len(robot.spec.mounts)
    assert sum(mm.body_mass[b] for b in moving_bodies) == pytest.approx(moving, rel=1e-14)
    plausible = {"puma560": (30.0, 45.0), "panda": (15.0, 20.0)}[robot.spec.arm.name]
    assert plausible[0] < moving / n_arms < plausible[1]


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_tool_body_and_ft_sensor(name: str) -> None:
    """The tool is a jointless body at S; at rest the sensor carries its weight."""
    robot = load(name)
    mm = robot.mj_model
    data = mujoco.MjData(mm)
    n_joints = len(robot.spec.arm.joints)
    samples = random_configurations(robot.spec, seed=5)
    data.qpos[:] = mj_q(mm, samples)[0]
    mujoco.mj_forward(mm, data)
    data.qacc[:] = 0.0
    mujoco.mj_inverse(mm, data)
    weight = 0.5 * 9.81
    for mount in robot.spec.mounts:
        p = mount.prefix
        tool = mj_id(mm, mujoco.mjtObj.mjOBJ_BODY, f"{p}tool")
        assert mm.body_jntnum[tool] == 0
        assert mm.body_parentid[tool] == mj_id(mm, mujoco.mjtObj.mjOBJ_BODY, f"{p}link{n_joints}")
        assert mm.body_mass[tool] == 0.5
        assert np.allclose(mm.body_ipos[tool], [0.0, 0.0, 0.05], rtol=0.0, atol=1e-15)
        site = mj_id(mm, mujoco.mjtObj.mjOBJ_SITE, f"{p}ft_sensor")
        assert mm.site_bodyid[site] == tool
        assert np.array_equal(mm.site_pos[site], [0.0, 0.0, 0.0])
        tip = mj_id(mm, mujoco.mjtObj.mjOBJ_SITE, f"{p}tool_tip")
        assert mm.site_bodyid[tip] == tool
        force = mj_id(mm, mujoco.mjtObj.mjOBJ_SENSOR, f"{p}ft_force")
        torque = mj_id(mm, mujoco.mjtObj.mjOBJ_SENSOR, f"{p}ft_torque")
        assert mm.sensor_type[force] == mujoco.mjtSensor.mjSENS_FORCE
        assert mm.sensor_type[torque] == mujoco.mjtSensor.mjSENS_TORQUE
        assert mm.sensor_objid[force] == site and mm.sensor_objid[torque] == site
        rot = data.site_xmat[site].reshape(3, 3)
        f_world = rot @ data.sensordata[mm.sensor_adr[force] : mm.sensor_adr[force] + 3]
        t_world = rot @ data.sensordata[mm.sensor_adr[torque] : mm.sensor_adr[torque] + 3]
        assert np.allclose(f_world, [0.0, 0.0, weight], rtol=0.0, atol=1e-9)
        lever = rot @ np.array([0.0, 0.0, 0.05])
        assert np.allclose(t_world, np.cross(lever, [0.0, 0.0, weight]), rtol=0.0, atol=1e-9)


# ---------------------------------------------------------------------------
# Pinocchio's own MJCF parser.
# ---------------------------------------------------------------------------


def _pin_pose_map(model: pin.Model, names: list[str], q_of: Callable[[str], float]) -> dict[str, pin.SE3]:
    """World poses of the named frames a Pinocchio model holds."""
    q = np.zeros(model.nq)
    for jid in range(1, model.njoints):
        q[model.joints[jid].idx_q] = q_of(model.names[jid])
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return {n: data.oMf[model.getFrameId(n)].copy() for n in names if model.existFrame(n)}


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_pinocchio_mjcf_parser(name: str) -> None:
    """Pinocchio's MJCF parser gives the same named frames as its URDF parser."""
    robot = load(name)
    urdf_model = robot.pin_model
    mjcf_model = pin.buildModelFromMJCF(str(MODELS_DIR / f"{name}.xml"))
    assert mjcf_model.nq == urdf_model.nq
    assert sorted(mjcf_model.names[1:]) == sorted(joint_names(robot.spec))
    frames = [n for n, _ in named_frames(robot.spec)]
    table = joint_table(robot.spec)
    for jname, joint in table.items():
        idx = mjcf_model.joints[mjcf_model.getJointId(jname)].idx_q
        assert mjcf_model.lowerPositionLimit[idx] == joint.lower
        assert mjcf_model.upperPositionLimit[idx] == joint.upper
        assert mjcf_model.armature[idx] == joint.armature
        assert mjcf_model.damping[idx] == joint.damping
        assert mjcf_model.effortLimit[idx] == joint.effort
    assert pin.computeTotalMass(mjcf_model) == pytest.approx(pin.computeTotalMass(urdf_model), rel=1e-14)
    rng = np.random.default_rng(6)
    for _ in range(200):
        values = {n: rng.uniform(j.lower, j.upper) for n, j in table.items()}
        ref = _pin_pose_map(urdf_model, frames, values.__getitem__)
        got = _pin_pose_map(mjcf_model, frames, values.__getitem__)
        assert sorted(got) == sorted(ref) == sorted(frames)
        for n in frames:
            assert np.linalg.norm(ref[n].translation - got[n].translation) < POS_TOL, n
            assert np.linalg.norm(pin.log3(ref[n].rotation.T @ got[n].rotation)) < ROT_TOL, n


# ---------------------------------------------------------------------------
# The example-robot-data Kinova arm of qprate.load_arm.
# ---------------------------------------------------------------------------

KINOVA_BASE, KINOVA_WRIST = "j2s6s200_link_base", "j2s6s200_link_6"


def _urdf_origin(elem: ET.Element | None) -> np.ndarray:
    """4x4 transform of a URDF ``<origin>`` (xyz, then fixed-axis roll-pitch-yaw)."""
    if elem is None:
        return np.eye(4)
    xyz = [float(v) for v in elem.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in elem.get("rpy", "0 0 0").split()]
    return homogeneous(pin.rpy.rpyToMatrix(*rpy), tuple(xyz))  # type: ignore[arg-type]


def _urdf_chain_pose(path: Path, tip: str, angles: dict[str, float]) -> np.ndarray:
    """``World_T_tip`` composed by hand from the URDF's joint origins and axes (revolute joints only)."""
    root = ET.parse(path).getroot()
    by_child = {j.find("child").get("link"): j for j in root.findall("joint")}  # type: ignore[union-attr]
    chain = []
    link = tip
    while link in by_child:
        chain.append(by_child[link])
        link = by_child[link].find("parent").get("link")  # type: ignore[union-attr]
    pose = np.eye(4)
    for joint in reversed(chain):
        pose = pose @ _urdf_origin(joint.find("origin"))
        if joint.get("type") in ("revolute", "continuous"):
            axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])  # type: ignore[union-attr]
            pose = pose @ homogeneous(pin.exp3(axis * angles[joint.get("name")]), (0.0, 0.0, 0.0))
    return pose


def test_kinova_registered() -> None:
    import qprate
    from qprate.errors import ModelLoadError
    from qprate.models import EXTERNAL, SHIPPED

    assert "kinova" in EXTERNAL
    assert "kinova" not in SHIPPED  # no MJCF: the simulated plant does not offer it
    path = qprate.model_path("kinova")
    assert path.is_file()
    assert path.name == "kinova.urdf"
    arm = qprate.load_arm("kinova")
    assert (arm.name, arm.base_frame, arm.wrist_frame) == ("kinova", KINOVA_BASE, KINOVA_WRIST)
    assert (arm.nq, arm.nv) == (9, 6)
    with pytest.raises(ModelLoadError, match="URDF only"):
        qprate.load_arm("kinova", kind="mjcf")
    with pytest.raises(ModelLoadError, match="URDF only"):
        qprate.model_path("kinova", "mjcf")
    with pytest.raises(ModelLoadError, match="'left_'"):
        qprate.load_arm("kinova", "left_")
    with pytest.raises(ModelLoadError, match="kinova") as info:
        qprate.load_arm("kuka")
    assert "panda" in str(info.value)


def test_kinova_matches_urdf_by_hand() -> None:
    """Base, Wrist and tool poses against the URDF's origins composed by hand, over random angles."""
    import qprate

    arm = qprate.load_arm("kinova")
    path = qprate.model_path("kinova")
    rng = np.random.default_rng(11)
    names = [arm.model.names[j] for j in range(1, arm.model.njoints)]
    for _ in range(100):
        theta = rng.uniform(-2.0 * math.pi, 2.0 * math.pi, arm.nv)
        arm.update(arm.configuration(theta))
        angles = dict(zip(names, theta, strict=True))
        for frame in (KINOVA_BASE, KINOVA_WRIST, "j2s6s200_end_effector"):
            expected = _urdf_chain_pose(path, frame, angles)
            np.testing.assert_allclose(arm.frame_pose(frame).homogeneous, expected, rtol=0, atol=1e-12)
    # Base is the arm's own base link: the mounting block's frame turned by pi/2 about z
    np.testing.assert_allclose(arm.world_T_base.rotation, rot_z(math.pi / 2.0), atol=1e-11)
    np.testing.assert_allclose(arm.world_T_base.translation, np.zeros(3), atol=1e-15)


# ---------------------------------------------------------------------------- controller limit margin
def test_limit_margin_narrows_every_finite_limit_and_nothing_else() -> None:
    """``load_arm(..., limit_margin=m)``: ``q_min + m``, ``q_max - m`` where finite; same model, rates, frames."""
    base = load_arm("dual_panda", "left_")
    m = np.deg2rad(1.0)
    arm = load_arm("dual_panda", "left_", limit_margin=m)
    np.testing.assert_array_equal(arm.q_min, base.q_min + m)
    np.testing.assert_array_equal(arm.q_max, base.q_max - m)
    np.testing.assert_array_equal(arm.v_max, base.v_max)
    assert arm.name == base.name and arm.joint_names == base.joint_names and arm.wrist_frame == base.wrist_frame
    q = 0.5 * (base.q_min + base.q_max)
    base.update(q)
    arm.update(q)
    np.testing.assert_array_equal(arm.jacobian("world"), base.jacobian("world"))
    # the resolvers' box follows: a joint 0.5 deg inside the model's limit is outside the narrowed one
    near = q.copy()
    near[3] = base.q_min[3] + np.deg2rad(0.5)
    lb, _, report = JointBounds.from_arm(arm).box(near, 0.004)
    assert report.recovering[3] and lb[3] > 0.0
    assert load_arm("dual_panda", "left_", limit_margin=0.0).q_min.tolist() == base.q_min.tolist()


def test_limit_margin_keeps_continuous_joints_unbounded() -> None:
    """The Kinova arm's continuous joints have no position limit: the margin leaves them at +-inf."""
    base = load_arm("kinova")
    arm = load_arm("kinova", limit_margin=0.01)
    free = ~np.isfinite(base.q_min)
    assert free.any() and (~free).any()
    assert np.all(np.isinf(arm.q_min[free])) and np.all(np.isinf(arm.q_max[free]))
    np.testing.assert_array_equal(arm.q_min[~free], base.q_min[~free] + 0.01)


@pytest.mark.parametrize("bad", [-1e-3, float("nan"), float("inf"), "0.1", True, 4.0])
def test_bad_limit_margins_are_named(bad: object) -> None:
    with pytest.raises(JointLimitError, match="limit_margin"):
        load_arm("dual_panda", "left_", limit_margin=bad)  # type: ignore[arg-type]
