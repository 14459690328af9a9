"""Numerical tests of :class:`qprate.Arm`: Jacobians, Eq. 1, Eq. 3, model loading, errors.

Every reference value is computed independently of the class under test, from
``pinocchio.framesForwardKinematics`` on the arm's (reduced) model: Jacobians are
central finite differences of the frame pose, the linear half from the origin's
position, the angular half the World-frame angular velocity
``log3(R(q + h e) R(q - h e)^T) / (2 h)``; both halves are then rotated into the
coordinates under test with rotations taken from the same forward kinematics.

Units: [m], [rad], [m/s], [rad/s].
"""

from __future__ import annotations

import importlib.metadata
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import qprate
from qprate import (
    Arm,
    FrameError,
    InputShapeError,
    JointLimitError,
    KinematicsNotUpdatedError,
    ModelLoadError,
    NonFiniteInputError,
)

H = 1e-6  # finite-difference step [rad]
FD_TOL = 1e-7  # FD vs analytic Jacobian / twist [m/s or rad/s per rad/s]
POSE_TOL = 1e-12  # composition of forward kinematics
MJCF_TOL = 1e-9  # URDF vs MJCF of the same robot
N_JAC = 100  # configurations per model for the Wrist Jacobian
COORDS: tuple[str, ...] = ("world", "base", "wrist", "crf", "mrf")
TIP_FRAMES: tuple[str, ...] = ("flange", "ft_sensor", "tool_tip", "camera")


def _se3(rpy: tuple[float, float, float], xyz: tuple[float, float, float]) -> pin.SE3:
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz, dtype=float))


#: Non-trivial fixed CRF pose World_T_CRF and MRF offset Wrist_T_MRF.
CRF_POSE = _se3((0.3, -0.7, 1.1), (0.4, -0.2, 0.3))
MRF_OFFSET = _se3((-0.5, 0.2, 0.9), (0.05, -0.03, 0.12))


def _frame(arm: Arm, name: str) -> str:
    """Name of frame ``name`` of a shipped arm (adds the cell prefix, e.g. ``left_``)."""
    return arm.base_frame.removesuffix("base") + name


class Fk:
    """Forward kinematics of an arm's model with its own ``pinocchio.Data``."""

    def __init__(self, arm: Arm) -> None:
        self.model = arm.model
        self.data = arm.model.createData()

    def pose(self, q: np.ndarray, frame: str) -> pin.SE3:
        """``World_T_frame(q)``."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.model.getFrameId(frame)].copy()

    def poses(self, q: np.ndarray, frames: list[str]) -> list[pin.SE3]:
        """``World_T_frame(q)`` for several frames."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return [self.data.oMf[self.model.getFrameId(f)].copy() for f in frames]


def fd_twist(pose: Callable[[np.ndarray], pin.SE3], q: np.ndarray, qdot: np.ndarray, h: float = H) -> np.ndarray:
    """World-axes twist ``(v, w)`` of a frame origin moving along ``qdot``, by central differences."""
    tp, tm = pose(q + h * qdot), pose(q - h * qdot)
    v = (tp.translation - tm.translation) / (2.0 * h)
    w = pin.log3(tp.rotation @ tm.rotation.T) / (2.0 * h)
    return np.concatenate([v, w])


def fd_jacobian(pose: Callable[[np.ndarray], pin.SE3], q: np.ndarray) -> np.ndarray:
    """``(6, nv)`` World-axes Jacobian of a frame origin, by central differences."""
    eye = np.eye(q.size)
    return np.column_stack([fd_twist(pose, q, eye[i]) for i in range(q.size)])


def rotate(rot: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Rotate both halves of a twist ``(6,)`` or of a Jacobian ``(6, n)``."""
    return np.concatenate([rot @ x[:3], rot @ x[3:]])


def coords_rotations(
    fk: Fk, arm: Arm, q: np.ndarray, world_T_crf: pin.SE3, wrist_T_mrf: pin.SE3
) -> dict[str, np.ndarray]:
    """``k_R_World`` for every coordinate choice, from forward kinematics."""
    base, wrist = fk.poses(q, [arm.base_frame, arm.wrist_frame])
    return {
        "world": np.eye(3),
        "base": base.rotation.T,
        "wrist": wrist.rotation.T,
        "crf": world_T_crf.rotation.T,
        "mrf": (wrist.rotation @ wrist_T_mrf.rotation).T,
    }


def pose_error(a: pin.SE3, b: pin.SE3) -> float:
    """Largest entry of the difference of two homogeneous matrices."""
    return float(np.abs(a.homogeneous - b.homogeneous).max())


def jacobian_fd_errors(
    arm: Arm,
    q_samples: list[np.ndarray],
    frame: str | None = None,
    crf: pin.SE3 | str = CRF_POSE,
    mrf: pin.SE3 = MRF_OFFSET,
) -> dict[str, float]:
    """Largest |arm.jacobian(coords, frame) - FD| over samples, per coordinate choice."""
    arm.set_crf(crf)
    arm.set_mrf(mrf)
    fk = Fk(arm)
    target = arm.wrist_frame if frame is None else frame
    worst = dict.fromkeys(COORDS, 0.0)
    for q in q_samples:
        arm.update(q)
        j_fd = fd_jacobian(lambda x: fk.pose(x, target), q)
        assert np.abs(j_fd).max() > 0.1  # a moving frame: the comparison is not vacuous
        world_T_crf = fk.pose(q, crf) if isinstance(crf, str) else crf
        rots = coords_rotations(fk, arm, q, world_T_crf, mrf)
        for c in COORDS:
            jac = arm.jacobian(c) if frame is None else arm.jacobian(c, frame=frame)
            assert jac.shape == (6, arm.nv)
            worst[c] = max(worst[c], float(np.abs(jac - rotate(rots[c], j_fd)).max()))
    return worst


def samples(arm: Arm, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """``n`` configurations uniform inside the limits (1 mrad margin)."""
    return [arm.random_configuration(rng, margin=1e-3) for _ in range(n)]


def erd_file(relative: str) -> Path:
    """A file shipped by the example-robot-data package, by the end of its path."""
    dist = importlib.metadata.distribution("example-robot-data")
    for f in dist.files or ():
        if str(f).replace("\\", "/").endswith(relative):
            return Path(str(dist.locate_file(f)))
    raise FileNotFoundError(f"example-robot-data has no file ending in {relative!r}")


# ---------------------------------------------------------------------- Jacobians


def test_wrist_jacobian_matches_finite_differences(
    arm: Arm, rng: np.random.Generator, record_property: Callable[[str, object], None]
) -> None:
    worst = jacobian_fd_errors(arm, samples(arm, rng, N_JAC))
    record_property("max_fd_error", max(worst.values()))
    assert max(worst.values()) < FD_TOL, worst


@pytest.mark.parametrize("tip", TIP_FRAMES)
def test_frame_jacobian_matches_finite_differences(
    arm: Arm, rng: np.random.Generator, tip: str, record_property: Callable[[str, object], None]
) -> None:
    worst = jacobian_fd_errors(arm, samples(arm, rng, 25), frame=_frame(arm, tip))
    record_property("max_fd_error", max(worst.values()))
    assert max(worst.values()) < FD_TOL, worst


@pytest.mark.parametrize("crf_frame", ["link2", "link5"])
def test_jacobian_in_moving_crf_coords(
    arm: Arm, rng: np.random.Generator, crf_frame: str, record_property: Callable[[str, object], None]
) -> None:
    worst = jacobian_fd_errors(arm, samples(arm, rng, 25), crf=_frame(arm, crf_frame))
    record_property("max_fd_error", max(worst.values()))
    assert max(worst.values()) < FD_TOL, worst


def test_jacobian_returns_new_array(arm: Arm, rng: np.random.Generator) -> None:
    arm.update(arm.random_configuration(rng))
    for c in COORDS:
        jac = arm.jacobian(c)
        ref = jac.copy()
        jac[:] = 0.0
        np.testing.assert_array_equal(arm.jacobian(c), ref)


# ---------------------------------------------------------------------- Eq. 1


@pytest.mark.parametrize("crf_kind", ["fixed", "moving"])
def test_eq1_mrf_twist_to_wrist(
    arm: Arm, rng: np.random.Generator, crf_kind: str, record_property: Callable[[str, object], None]
) -> None:
    crf: pin.SE3 | str = CRF_POSE if crf_kind == "fixed" else _frame(arm, "link3")
    arm.set_crf(crf)
    arm.set_mrf(MRF_OFFSET)
    fk = Fk(arm)
    worst_jac = worst_fd = worst_task = 0.0
    lever_seen = 0.0
    for q in samples(arm, rng, 30):
        qdot = rng.uniform(-1.0, 1.0, arm.nv)
        arm.update(q)
        mrf_world = fd_twist(lambda x: fk.pose(x, arm.wrist_frame) * MRF_OFFSET, q, qdot)
        wrist_world = fd_twist(lambda x: fk.pose(x, arm.wrist_frame), q, qdot)
        lever_seen = max(lever_seen, float(np.abs(mrf_world[:3] - wrist_world[:3]).max()))
        world_T_crf = fk.pose(q, crf) if isinstance(crf, str) else crf
        rots = coords_rotations(fk, arm, q, world_T_crf, MRF_OFFSET)
        for c_in in COORDS:
            x_in = rotate(rots[c_in], mrf_world)
            for c_out in COORDS:
                out = arm.mrf_twist_to_wrist(x_in, coords_in=c_in, coords_out=c_out)
                assert out.shape == (6,)
                worst_jac = max(worst_jac, float(np.abs(out - arm.jacobian(c_out) @ qdot).max()))
                worst_fd = max(worst_fd, float(np.abs(out - rotate(rots[c_out], wrist_world)).max()))
            task = arm.task(x_in, c_in)
            assert task.coords == c_in
            np.testing.assert_array_equal(task.jacobian, arm.jacobian(c_in))
            np.testing.assert_array_equal(task.target, arm.mrf_twist_to_wrist(x_in, c_in, c_in))
            worst_task = max(worst_task, float(np.abs(task.jacobian @ qdot - task.target).max()))
    record_property("max_fd_error", max(worst_jac, worst_fd, worst_task))
    assert lever_seen > 1e-2  # the MRF offset makes v_M differ from v_W
    assert worst_jac < FD_TOL
    assert worst_fd < FD_TOL
    assert worst_task < FD_TOL


def test_eq1_identity_mrf_is_a_rotation(arm: Arm, rng: np.random.Generator) -> None:
    arm.set_crf(CRF_POSE)
    arm.update(arm.random_configuration(rng))
    x = rng.normal(size=6)
    for c_in in COORDS:
        for c_out in COORDS:
            rot = arm.rotation_to(c_out) @ arm.rotation_to(c_in).T
            np.testing.assert_allclose(arm.mrf_twist_to_wrist(x, c_in, c_out), rotate(rot, x), atol=1e-14)


# ---------------------------------------------------------------------- Eq. 3


@pytest.mark.parametrize("crf_kind", ["fixed", "link2", "link4", "camera"])
def test_eq3_crf_T_mrf_matches_forward_kinematics(
    arm: Arm, rng: np.random.Generator, crf_kind: str, record_property: Callable[[str, object], None]
) -> None:
    crf: pin.SE3 | str = CRF_POSE if crf_kind == "fixed" else _frame(arm, crf_kind)
    arm.set_crf(crf)
    arm.set_mrf(MRF_OFFSET)
    fk = Fk(arm)
    names = [f.name for f in arm.model.frames]
    worst = 0.0
    for q in samples(arm, rng, 50):
        arm.update(q)
        world_T_base, world_T_wrist = fk.poses(q, [arm.base_frame, arm.wrist_frame])
        world_T_crf = fk.pose(q, crf) if isinstance(crf, str) else crf
        base_T_wrist = world_T_base.inverse() * world_T_wrist
        expected = world_T_crf.inverse() * world_T_base * base_T_wrist * MRF_OFFSET
        errors = [
            pose_error(arm.crf_T_mrf(), expected),
            pose_error(arm.world_T_mrf, world_T_wrist * MRF_OFFSET),
            pose_error(arm.world_T_crf, world_T_crf),
            pose_error(arm.world_T_base, world_T_base),
            pose_error(arm.world_T_wrist, world_T_wrist),
        ]
        all_poses = fk.poses(q, names)
        errors += [pose_error(arm.frame_pose(n), p) for n, p in zip(names, all_poses, strict=True)]
        worst = max(worst, *errors)
    record_property("max_pose_error", worst)
    assert worst < POSE_TOL


def test_moving_crf_follows_every_update(arm: Arm, rng: np.random.Generator) -> None:
    link2 = _frame(arm, "link2")
    fk = Fk(arm)
    arm.set_crf(link2)  # before any update
    for q in samples(arm, rng, 5):
        arm.update(q)
        assert pose_error(arm.world_T_crf, fk.pose(q, link2)) < POSE_TOL
    # a change of CRF after an update is effective at once
    arm.set_crf(CRF_POSE)
    assert pose_error(arm.world_T_crf, CRF_POSE) < POSE_TOL
    link4 = _frame(arm, "link4")
    arm.set_crf(link4)
    assert pose_error(arm.world_T_crf, fk.pose(arm.q, link4)) < POSE_TOL


def test_crf_rigid_with_wrist_gives_constant_crf_T_mrf(arm: Arm, rng: np.random.Generator) -> None:
    arm.set_crf(_frame(arm, "camera"))
    arm.set_mrf(MRF_OFFSET)
    qs = samples(arm, rng, 10)
    arm.update(qs[0])
    first = arm.crf_T_mrf()
    for q in qs[1:]:
        arm.update(q)
        assert pose_error(arm.crf_T_mrf(), first) < POSE_TOL


@pytest.mark.parametrize("tip", ["wrist", *TIP_FRAMES])
def test_set_mrf_frame_gives_that_frame(arm: Arm, rng: np.random.Generator, tip: str) -> None:
    name = _frame(arm, tip)
    arm.set_mrf(name)
    fk = Fk(arm)
    for q in samples(arm, rng, 10):
        arm.update(q)
        world_T_tip, world_T_wrist = fk.poses(q, [name, arm.wrist_frame])
        assert pose_error(arm.world_T_mrf, world_T_tip) < POSE_TOL
        assert pose_error(arm.crf_T_mrf(), world_T_tip) < POSE_TOL  # identity CRF
        assert pose_error(arm.wrist_T_mrf, world_T_wrist.inverse() * world_T_tip) < POSE_TOL


def test_set_mrf_tool_tip_is_not_trivial(arm: Arm) -> None:
    arm.set_mrf(_frame(arm, "tool_tip"))
    assert np.linalg.norm(arm.wrist_T_mrf.translation) > 1e-2


@pytest.mark.parametrize("other", ["base", "link1", "link3", "universe", "other_arm_tool_tip"])
def test_set_mrf_rejects_frame_not_rigid_with_wrist(arm: Arm, rng: np.random.Generator, other: str) -> None:
    if other == "universe":
        name = "universe"
    elif other == "other_arm_tool_tip":
        if arm.base_frame.startswith("left_"):
            name = "right_tool_tip"
        elif arm.base_frame.startswith("right_"):
            name = "left_tool_tip"
        else:
            name = "link2"
    else:
        name = _frame(arm, other)
    arm.set_mrf(MRF_OFFSET)
    arm.update(arm.random_configuration(rng))
    before = arm.world_T_mrf
    with pytest.raises(FrameError, match=re.escape(repr(name))):
        arm.set_mrf(name)
    assert pose_error(arm.wrist_T_mrf, MRF_OFFSET) == 0.0
    assert pose_error(arm.world_T_mrf, before) == 0.0


# ---------------------------------------------------------------------- third-party and MJCF models


def test_ur5_from_example_robot_data(rng: np.random.Generator, record_property: Callable[[str, object], None]) -> None:
    arm = Arm.from_file(erd_file("ur_description/urdf/ur5_robot.urdf"), "base_link", "wrist_3_link", name="ur5")
    assert arm.nv == 6
    assert arm.joint_names == (
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    )
    qs = samples(arm, rng, 10)
    worst = max(jacobian_fd_errors(arm, qs).values())
    worst = max(worst, *jacobian_fd_errors(arm, qs, frame="tool0").values())
    record_property("max_fd_error", worst)
    assert worst < FD_TOL


def test_panda_from_example_robot_data(
    rng: np.random.Generator, record_property: Callable[[str, object], None]
) -> None:
    path = erd_file("panda_description/urdf/panda.urdf")
    full = qprate.load_model(path)
    assert full.nv == 9  # 7 arm joints and 2 finger joints
    arm = Arm(full, "panda_link0", "panda_link7", name="erd_panda")
    assert full.nv == 9  # the input model is not modified
    assert arm.nv == 7
    assert arm.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    np.testing.assert_array_equal(arm.v_max, [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
    assert arm.is_rigid_with_wrist("panda_hand_tcp")  # through the locked fingers' parent
    qs = samples(arm, rng, 10)
    worst = max(jacobian_fd_errors(arm, qs).values())
    worst = max(worst, *jacobian_fd_errors(arm, qs, frame="panda_hand_tcp").values())
    record_property("max_fd_error", worst)
    assert worst < FD_TOL


def test_mjcf_gives_same_poses_as_urdf(
    arm: Arm, arm_spec: str, rng: np.random.Generator, record_property: Callable[[str, object], None]
) -> None:
    name, _, prefix = arm_spec.partition(":")
    mj = qprate.load_arm(name, prefix, kind="mjcf")
    assert mj.nv == arm.nv
    assert mj.joint_names == arm.joint_names
    np.testing.assert_allclose(mj.q_min, arm.q_min, atol=1e-12)
    np.testing.assert_allclose(mj.q_max, arm.q_max, atol=1e-12)
    worst = 0.0
    for q in samples(arm, rng, 50):
        arm.update(q)
        mj.update(q)
        worst = max(worst, pose_error(mj.world_T_wrist, arm.world_T_wrist))
        worst = max(worst, pose_error(mj.world_T_base, arm.world_T_base))
        for tip in TIP_FRAMES:
            worst = max(worst, pose_error(mj.frame_pose(_frame(arm, tip)), arm.frame_pose(_frame(arm, tip))))
    record_property("max_pose_error", worst)
    assert worst < MJCF_TOL


# ---------------------------------------------------------------------- two-arm cell


def test_dual_panda_cell(rng: np.random.Generator, record_property: Callable[[str, object], None]) -> None:
    left, right = qprate.load_arm("dual_panda", "left_"), qprate.load_arm("dual_panda", "right_")
    assert left.nv == 7
    assert right.nv == 7
    assert all(n.startswith("left_") for n in left.joint_names)
    assert all(n.startswith("right_") for n in right.joint_names)
    worst = 0.0
    for q in samples(left, rng, 20):
        left.update(q)
        right.update(q)
        bl, br = left.world_T_base, right.world_T_base
        assert abs(bl.translation[1] - 0.45) < 1e-12
        assert abs(br.translation[1] + 0.45) < 1e-12
        np.testing.assert_allclose(bl.translation[[0, 2]], br.translation[[0, 2]], atol=1e-12)
        np.testing.assert_allclose(bl.rotation, br.rotation, atol=1e-12)
        # identical arms at the same joint angles: wrists differ by the base offset only
        assert pose_error(left.world_T_wrist, bl * br.inverse() * right.world_T_wrist) < POSE_TOL
        np.testing.assert_allclose(left.jacobian("base"), right.jacobian("base"), atol=1e-12)
    qs = samples(left, rng, 10)
    worst = max(*jacobian_fd_errors(left, qs).values(), *jacobian_fd_errors(right, qs).values())
    record_property("max_fd_error", worst)
    assert worst < FD_TOL


# ---------------------------------------------------------------------- errors: loading and construction


@pytest.fixture
def panda_model() -> pin.Model:
    return qprate.load_model(qprate.model_path("panda"))


@pytest.fixture
def dual_model() -> pin.Model:
    return qprate.load_model(qprate.model_path("dual_panda"))


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.urdf"
    with pytest.raises(ModelLoadError, match=re.escape(str(path))):
        qprate.load_model(path)
    with pytest.raises(ModelLoadError, match="does not exist"):
        Arm.from_file(path, "base", "wrist")


@pytest.mark.parametrize("suffix", [".urdf", ".xml", ".mjcf"])
@pytest.mark.parametrize("content", ["garbage %%% <not xml", "", '<?xml version="1.0"?><nothing/>'])
def test_unparsable_file(tmp_path: Path, suffix: str, content: str) -> None:
    path = tmp_path / f"broken{suffix}"
    path.write_text(content)
    with pytest.raises(ModelLoadError, match=re.escape(str(path))) as info:
        qprate.load_model(path)
    assert "could not be parsed" in str(info.value)


@pytest.mark.parametrize("suffix", [".sdf", ".txt", ""])
def test_wrong_extension(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"robot{suffix}"
    path.write_text(qprate.model_path("panda").read_text())
    with pytest.raises(ModelLoadError, match=re.escape(repr(suffix))) as info:
        qprate.load_model(path)
    assert ".urdf" in str(info.value)


def test_unknown_shipped_model() -> None:
    with pytest.raises(ModelLoadError, match="'kuka'"):
        qprate.load_arm("kuka")
    with pytest.raises(ModelLoadError, match="'middle_'"):
        qprate.load_arm("dual_panda", "middle_")


@pytest.mark.parametrize("role", ["base_frame", "wrist_frame"])
def test_unknown_base_or_wrist_frame(panda_model: pin.Model, role: str) -> None:
    frames = {"base_frame": "base", "wrist_frame": "wrist", role: "no_such_frame"}
    with pytest.raises(FrameError, match=f"{role} 'no_such_frame'"):
        Arm(panda_model, frames["base_frame"], frames["wrist_frame"])


@pytest.mark.parametrize(
    ("model_name", "base", "wrist"),
    [
        ("panda", "wrist", "base"),
        ("panda", "link5", "link3"),
        ("panda", "wrist", "wrist"),
        ("panda", "link7", "tool_tip"),
        ("dual_panda", "left_base", "right_wrist"),
        ("dual_panda", "left_link3", "right_wrist"),
        ("dual_panda", "right_link2", "left_tool_tip"),
    ],
)
def test_wrist_not_below_base(model_name: str, base: str, wrist: str) -> None:
    model = qprate.load_model(qprate.model_path(model_name))
    with pytest.raises(FrameError, match=re.escape(repr(wrist))):
        Arm(model, base, wrist)


def test_construction_does_not_modify_model(dual_model: pin.Model) -> None:
    nq, nframes = dual_model.nq, len(dual_model.frames)
    lower = dual_model.lowerPositionLimit.copy()
    Arm(dual_model, "left_base", "left_wrist")
    assert dual_model.nq == nq
    assert len(dual_model.frames) == nframes
    np.testing.assert_array_equal(dual_model.lowerPositionLimit, lower)


def test_lower_limit_above_upper(panda_model: pin.Model) -> None:
    arm = Arm(panda_model, "base", "wrist")
    lo, hi = np.array(arm.q_min), np.array(arm.q_max)
    lo[2], hi[2] = hi[2], lo[2]
    with pytest.raises(JointLimitError, match="joint3"):
        Arm(panda_model, "base", "wrist", position_limits=(lo, hi))
    with pytest.raises(JointLimitError, match="lower"):
        Arm(panda_model, "base", "wrist", position_limits=(1.0, -1.0))
    with pytest.raises(InputShapeError, match=re.escape("position_limits[0]")):
        Arm(panda_model, "base", "wrist", position_limits=(np.zeros(3), np.ones(7)))


@pytest.mark.parametrize(
    "vel",
    [0.0, -1.0, np.array([1, 1, 1, 1, 0.0, 1, 1]), np.array([1, 1, -2.0, 1, 1, 1, 1]), -np.inf],
    ids=["zero", "negative", "one_zero", "one_negative", "minus_inf"],
)
def test_non_positive_velocity_limits(panda_model: pin.Model, vel: object) -> None:
    with pytest.raises(JointLimitError, match="velocity limits must be > 0"):
        Arm(panda_model, "base", "wrist", velocity_limits=vel)  # type: ignore[arg-type]


def test_velocity_limits_nan_and_shape(panda_model: pin.Model) -> None:
    with pytest.raises(NonFiniteInputError, match="velocity_limits"):
        Arm(panda_model, "base", "wrist", velocity_limits=np.full(7, np.nan))
    with pytest.raises(InputShapeError, match="velocity_limits"):
        Arm(panda_model, "base", "wrist", velocity_limits=np.ones(6))


# ---------------------------------------------------------------------- errors: inputs and state


@pytest.mark.parametrize(
    "make",
    [
        lambda n: np.zeros(n + 1),
        lambda n: np.zeros(n - 1),
        lambda n: np.zeros((n, 1)),
        lambda n: np.zeros((1, n)),
        lambda n: [],
        lambda n: 0.0,
        lambda n: ["a"] * n,
        lambda n: {"q": 1},
    ],
    ids=["long", "short", "column", "row", "empty", "scalar", "strings", "dict"],
)
def test_q_wrong_shape(arm: Arm, make: Callable[[int], object]) -> None:
    bad = make(arm.nv)
    for call in (arm.update, arm.check_configuration, arm.check_within_limits, arm.limit_violation):
        with pytest.raises(InputShapeError, match=r"^q must"):
            call(bad)  # type: ignore[arg-type]
    with pytest.raises(KinematicsNotUpdatedError):
        arm.q  # noqa: B018  # the failed update stored nothing


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_q_not_finite(arm: Arm, value: float) -> None:
    q = np.zeros(arm.nv)
    q[2] = value
    for call in (arm.update, arm.check_configuration, arm.check_within_limits):
        with pytest.raises(NonFiniteInputError, match=r"q must be finite; entries \[2\]"):
            call(q)


QUERIES: dict[str, Callable[[Arm], object]] = {
    "q": lambda a: a.q,
    "world_T_base": lambda a: a.world_T_base,
    "world_T_wrist": lambda a: a.world_T_wrist,
    "world_T_crf": lambda a: a.world_T_crf,
    "world_T_mrf": lambda a: a.world_T_mrf,
    "crf_T_mrf": lambda a: a.crf_T_mrf(),
    "frame_pose": lambda a: a.frame_pose(a.wrist_frame),
    "rotation_to": lambda a: a.rotation_to("base"),
    "jacobian": lambda a: a.jacobian("world"),
    "jacobian_frame": lambda a: a.jacobian("crf", frame=a.wrist_frame),
    "mrf_twist_to_wrist": lambda a: a.mrf_twist_to_wrist(np.zeros(6)),
    "task": lambda a: a.task(np.zeros(6)),
}


@pytest.mark.parametrize("query", list(QUERIES))
def test_query_before_update(arm: Arm, query: str) -> None:
    arm.set_crf(_frame(arm, "link2"))  # a moving CRF cannot be evaluated either
    with pytest.raises(KinematicsNotUpdatedError, match=re.escape("Arm.update(q)")):
        QUERIES[query](arm)


COORD_CALLS: dict[str, Callable[[Arm, str], object]] = {
    "rotation_to": lambda a, c: a.rotation_to(c),  # type: ignore[arg-type]
    "jacobian": lambda a, c: a.jacobian(c),  # type: ignore[arg-type]
    "jacobian_frame": lambda a, c: a.jacobian(c, frame=a.wrist_frame),  # type: ignore[arg-type]
    "twist_in": lambda a, c: a.mrf_twist_to_wrist(np.ones(6), coords_in=c),  # type: ignore[arg-type]
    "twist_out": lambda a, c: a.mrf_twist_to_wrist(np.ones(6), coords_out=c),  # type: ignore[arg-type]
    "task": lambda a, c: a.task(np.ones(6), c),  # type: ignore[arg-type]
}


@pytest.mark.parametrize("call", list(COORD_CALLS))
@pytest.mark.parametrize("coords", ["tool", "World", ""])
def test_unknown_coords(arm: Arm, rng: np.random.Generator, call: str, coords: str) -> None:
    arm.update(arm.random_configuration(rng))
    with pytest.raises(FrameError, match=re.escape(f"coordinates {coords!r} unknown")):
        COORD_CALLS[call](arm, coords)


def test_unknown_frame_queries(arm: Arm, rng: np.random.Generator) -> None:
    arm.update(arm.random_configuration(rng))
    for call in (
        lambda: arm.frame_pose("nowhere"),
        lambda: arm.jacobian("world", frame="nowhere"),
        lambda: arm.frame_id("nowhere"),
        lambda: arm.set_crf("nowhere"),
        lambda: arm.set_mrf("nowhere"),
    ):
        with pytest.raises(FrameError, match="'nowhere' is not a frame"):
            call()


def test_check_within_limits(arm: Arm) -> None:
    mid = 0.5 * (arm.q_min + arm.q_max)
    np.testing.assert_array_equal(arm.check_within_limits(mid), mid)
    np.testing.assert_array_equal(arm.check_within_limits(arm.q_max), arm.q_max)
    above = mid.copy()
    above[3] = arm.q_max[3] + 0.01
    with pytest.raises(JointLimitError, match=re.escape(repr(arm.joint_names[3]))):
        arm.check_within_limits(above)
    np.testing.assert_array_equal(arm.check_within_limits(above, tol=0.02), above)
    below = mid.copy()
    below[0] = arm.q_min[0] - 1e-9
    with pytest.raises(JointLimitError, match=re.escape(repr(arm.joint_names[0]))):
        arm.check_within_limits(below, name="q_start")
    with pytest.raises(JointLimitError, match="q_start is outside the joint limits"):
        arm.check_within_limits(below, name="q_start")
    expected = np.zeros(arm.nv)
    expected[3] = 0.01
    np.testing.assert_allclose(arm.limit_violation(above), expected, atol=1e-15)


def _h(rot: np.ndarray, xyz: tuple[float, float, float] = (0.1, 0.2, 0.3)) -> np.ndarray:
    hom = np.eye(4)
    hom[:3, :3] = rot
    hom[:3, 3] = xyz
    return hom


_shear = np.eye(3)
_shear[0, 1] = 1e-3
_bottom = np.eye(4)
_bottom[3] = [0.0, 0.0, 1.0, 1.0]
_nan = np.eye(4)
_nan[1, 3] = np.nan

BAD_POSES: dict[str, tuple[object, type[Exception], str]] = {
    "scaled_se3": (pin.SE3(np.diag([2.0, 1.0, 1.0]), np.zeros(3)), InputShapeError, "proper rotation"),
    "scaled_matrix": (_h(1.001 * np.eye(3)), InputShapeError, "proper rotation"),
    "shear": (_h(_shear), InputShapeError, "proper rotation"),
    "reflection": (_h(np.diag([1.0, 1.0, -1.0])), InputShapeError, "proper rotation"),
    "shape_3x3": (np.eye(3), InputShapeError, r"shape \(4, 4\)"),
    "shape_1x4x4": (np.eye(4)[None], InputShapeError, r"shape \(4, 4\)"),
    "flat_16": (np.eye(4).ravel(), InputShapeError, r"shape \(4, 4\)"),
    "bottom_row": (_bottom, InputShapeError, "homogeneous"),
    "nan": (_nan, NonFiniteInputError, "finite"),
    "none": (None, InputShapeError, "pinocchio.SE3"),
    "number": (3.0, InputShapeError, "pinocchio.SE3"),
    "strings": ([["a"] * 4] * 4, InputShapeError, "numeric"),
}


@pytest.fixture
def panda() -> Arm:
    return qprate.load_arm("panda")


@pytest.mark.parametrize("bad", list(BAD_POSES))
def test_malformed_mrf_pose_keeps_previous(panda: Arm, rng: np.random.Generator, bad: str) -> None:
    pose, error, message = BAD_POSES[bad]
    arm = panda
    arm.set_mrf(MRF_OFFSET)
    arm.update(arm.random_configuration(rng))
    before = arm.world_T_mrf
    with pytest.raises(error, match=message) as info:
        arm.set_mrf(pose)  # type: ignore[arg-type]
    assert "Wrist_T_MRF" in str(info.value)
    assert pose_error(arm.wrist_T_mrf, MRF_OFFSET) == 0.0
    assert pose_error(arm.world_T_mrf, before) == 0.0


@pytest.mark.parametrize("previous", ["fixed", "moving"])
@pytest.mark.parametrize("bad", list(BAD_POSES))
def test_malformed_crf_pose_keeps_previous(panda: Arm, rng: np.random.Generator, bad: str, previous: str) -> None:
    pose, error, message = BAD_POSES[bad]
    arm = panda
    crf: pin.SE3 | str = CRF_POSE if previous == "fixed" else _frame(arm, "link2")
    arm.set_crf(crf)
    arm.update(arm.random_configuration(rng))
    before = arm.crf_T_mrf()
    with pytest.raises(error, match=message) as info:
        arm.set_crf(pose)  # type: ignore[arg-type]
    assert "World_T_CRF" in str(info.value)
    assert pose_error(arm.crf_T_mrf(), before) == 0.0
    # the previous CRF (fixed or frame-attached) is still the one evaluated
    q = arm.random_configuration(rng)
    arm.update(q)
    expected = CRF_POSE if previous == "fixed" else Fk(arm).pose(q, _frame(arm, "link2"))
    assert pose_error(arm.world_T_crf, expected) < POSE_TOL


def test_failed_frame_crf_keeps_previous(arm: Arm, rng: np.random.Generator) -> None:
    link2 = _frame(arm, "link2")
    arm.set_crf(link2)
    with pytest.raises(FrameError, match="'nowhere'"):
        arm.set_crf("nowhere")
    q = arm.random_configuration(rng)
    arm.update(q)
    assert pose_error(arm.world_T_crf, Fk(arm).pose(q, link2)) < POSE_TOL


@pytest.mark.parametrize("bad", ["nan", "inf", "shape"])
def test_failed_update_keeps_previous_state(arm: Arm, rng: np.random.Generator, bad: str) -> None:
    arm.set_crf(_frame(arm, "link2"))
    q1 = arm.random_configuration(rng)
    arm.update(q1)
    jac, wrist, crf = arm.jacobian("crf"), arm.world_T_wrist, arm.world_T_crf
    q_bad = arm.random_configuration(rng) if bad != "shape" else np.zeros(arm.nv + 1)
    if bad == "nan":
        q_bad[-1] = np.nan
    elif bad == "inf":
        q_bad[0] = np.inf
    with pytest.raises((NonFiniteInputError, InputShapeError)):
        arm.update(q_bad)
    np.testing.assert_array_equal(arm.q, q1)
    np.testing.assert_array_equal(arm.jacobian("crf"), jac)
    assert pose_error(arm.world_T_wrist, wrist) == 0.0
    assert pose_error(arm.world_T_crf, crf) == 0.0


def test_update_copies_q(arm: Arm, rng: np.random.Generator) -> None:
    q = arm.random_configuration(rng)
    ref = q.copy()
    arm.update(q)
    q[:] = 0.0
    np.testing.assert_array_equal(arm.q, ref)
    out = arm.q
    out[:] = 1.0
    np.testing.assert_array_equal(arm.q, ref)


def test_plain_arm_configuration_api(arm: Arm, rng: np.random.Generator) -> None:
    """Without continuous joints the configuration is the joint coordinates: nq == nv, no conversion."""
    assert arm.nq == arm.nv
    assert arm.continuous.shape == (arm.nv,)
    assert not np.any(arm.continuous)
    with pytest.raises(ValueError, match="read-only"):
        arm.continuous[0] = True
    assert "nq=" not in repr(arm)
    np.testing.assert_array_equal(arm.neutral(), np.zeros(arm.nv))
    for q in samples(arm, rng, 10):
        assert arm.joint_coordinates(q) is q  # the same object: free in the control loop
        theta = arm.configuration(q)
        assert theta is not q
        np.testing.assert_array_equal(theta, q)
        np.testing.assert_array_equal(arm.check_configuration(q), q)
        qdot = rng.uniform(-1.0, 1.0, arm.nv)
        q1 = arm.integrate(q, qdot, 0.01)
        np.testing.assert_allclose(q1, q + 0.01 * qdot, rtol=0, atol=1e-15)
        np.testing.assert_allclose(arm.difference(q, q1), 0.01 * qdot, rtol=0, atol=1e-15)
    with pytest.raises(InputShapeError, match="theta"):
        arm.configuration(np.zeros(arm.nv + 1))
    with pytest.raises(NonFiniteInputError, match="theta"):
        arm.configuration(np.full(arm.nv, np.nan))


def test_plain_arm_limits_unchanged(arm: Arm) -> None:
    """The limits of a revolute-only arm are the model's own, one per configuration entry."""
    np.testing.assert_array_equal(arm.q_min, arm.model.lowerPositionLimit)
    np.testing.assert_array_equal(arm.q_max, arm.model.upperPositionLimit)


def test_kinova_from_example_robot_data(
    rng: np.random.Generator, record_property: Callable[[str, object], None]
) -> None:
    """The Kinova URDF built by hand from its file matches the registered one (continuous joints 1, 4, 6)."""
    arm = Arm.from_file(erd_file("kinova_description/robots/kinova.urdf"), "j2s6s200_link_base", "j2s6s200_link_6")
    ref = qprate.load_arm("kinova")
    assert (arm.nq, arm.nv) == (9, 6)
    np.testing.assert_array_equal(arm.continuous, [True, False, False, True, False, True])
    np.testing.assert_array_equal(arm.q_min, ref.q_min)
    worst = 0.0
    for _ in range(10):
        q = arm.random_configuration(rng)
        arm.update(q)
        ref.update(q)
        assert pose_error(arm.world_T_wrist, ref.world_T_wrist) == 0.0
        h = 1e-6
        fk = Fk(arm)
        cols = []
        for e in np.eye(arm.nv):
            tp = fk.pose(arm.integrate(q, e, h), arm.wrist_frame)
            tm = fk.pose(arm.integrate(q, e, -h), arm.wrist_frame)
            v = (tp.translation - tm.translation) / (2 * h)
            cols.append(np.r_[v, pin.log3(tp.rotation @ tm.rotation.T) / (2 * h)])
        worst = max(worst, float(np.abs(arm.jacobian("world") - np.column_stack(cols)).max()))
    record_property("max_fd_error", worst)
    assert worst < FD_TOL


def test_twist_input_checked(arm: Arm, rng: np.random.Generator) -> None:
    arm.update(arm.random_configuration(rng))
    with pytest.raises(InputShapeError, match="xdot_mrf"):
        arm.mrf_twist_to_wrist(np.zeros(5))
    with pytest.raises(NonFiniteInputError, match="xdot_mrf"):
        arm.mrf_twist_to_wrist(np.array([0, 0, np.nan, 0, 0, 0]))


# ---------------------------------------------------------------------- properties

_unit = st.floats(0.0, 1.0, allow_nan=False)
_quat = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=4, max_size=4).filter(
    lambda v: float(np.linalg.norm(v)) > 0.1
)


def _config(arm: Arm, u: list[float]) -> np.ndarray:
    """Configuration at fractions ``u`` of the joint ranges (1 mrad margin)."""
    lo, hi = arm.q_min + 1e-3, arm.q_max - 1e-3
    return lo + np.asarray(u[: arm.nv]) * (hi - lo)


@settings(max_examples=60, deadline=None)
@given(
    u=st.lists(_unit, min_size=7, max_size=7),
    twist=st.lists(st.floats(-2.0, 2.0, allow_nan=False), min_size=6, max_size=6),
    quat=_quat,
    lever=st.lists(st.floats(-0.3, 0.3, allow_nan=False), min_size=3, max_size=3),
    c_in=st.sampled_from(COORDS),
    c_out=st.sampled_from(COORDS),
)
def test_eq1_property(
    arm_spec: str,
    arm_loader: Callable[[str], Arm],
    u: list[float],
    twist: list[float],
    quat: list[float],
    lever: list[float],
    c_in: str,
    c_out: str,
) -> None:
    arm = arm_loader(arm_spec)
    offset = pin.SE3(pin.Quaternion(*quat).normalized().matrix(), np.array(lever))
    arm.set_crf(CRF_POSE)
    arm.set_mrf(offset)
    q = _config(arm, u)
    arm.update(q)
    x = np.array(twist)
    rots = coords_rotations(Fk(arm), arm, q, CRF_POSE, offset)
    # Eq. 1 by hand: w_W = w_M, v_W = v_M - w_M x r, in World, then into c_out
    x_world = rotate(rots[c_in].T, x)
    r_world = Fk(arm).pose(q, arm.wrist_frame).rotation @ offset.translation
    wrist_world = np.concatenate([x_world[:3] - np.cross(x_world[3:], r_world), x_world[3:]])
    out = arm.mrf_twist_to_wrist(x, c_in, c_out)  # type: ignore[arg-type]
    np.testing.assert_allclose(out, rotate(rots[c_out], wrist_world), rtol=0, atol=1e-12)
    # a change of output axes is a rotation of the result
    same = arm.mrf_twist_to_wrist(x, c_in, c_in)  # type: ignore[arg-type]
    np.testing.assert_allclose(out, rotate(rots[c_out] @ rots[c_in].T, same), rtol=0, atol=1e-12)
    # with the MRF at the wrist, Eq. 1 and its reverse are inverse rotations
    arm.set_mrf(pin.SE3.Identity())
    there = arm.mrf_twist_to_wrist(x, c_in, c_out)  # type: ignore[arg-type]
    back = arm.mrf_twist_to_wrist(there, c_out, c_in)  # type: ignore[arg-type]
    np.testing.assert_allclose(back, x, rtol=0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(u=st.lists(_unit, min_size=7, max_size=7), coords=st.sampled_from(COORDS))
def test_jacobian_fd_property(arm_spec: str, arm_loader: Callable[[str], Arm], u: list[float], coords: str) -> None:
    arm = arm_loader(arm_spec)
    arm.set_crf(CRF_POSE)
    arm.set_mrf(MRF_OFFSET)
    q = _config(arm, u)
    arm.update(q)
    fk = Fk(arm)
    j_fd = fd_jacobian(lambda x: fk.pose(x, arm.wrist_frame), q)
    rot = coords_rotations(fk, arm, q, CRF_POSE, MRF_OFFSET)[coords]
    err = float(np.abs(arm.jacobian(coords) - rotate(rot, j_fd)).max())  # type: ignore[arg-type]
    assert err < FD_TOL


# ---------------------------------------------------------------------------- frames placed on request
def _full_update(arm: Arm, q: np.ndarray) -> pin.Data:
    """Every frame placed: the kinematics of the arm's model as a full update computes them."""
    data = arm.model.createData()
    pin.computeJointJacobians(arm.model, data, q)
    pin.updateFramePlacements(arm.model, data)
    return data


@pytest.mark.parametrize("spec", [("dual_panda", "left_"), ("dual_panda", "right_"), ("panda", ""), ("puma560", "")])
@pytest.mark.parametrize("trusted", [False, True])
def test_every_frame_read_equals_a_full_update(spec: tuple[str, str], trusted: bool) -> None:
    """The wrist, base, CRF frame and any frame asked for equal a full ``updateFramePlacements``, bit for bit."""
    arm = qprate.load_arm(spec[0], spec[1]) if spec[1] else qprate.load_arm(spec[0])
    rng = np.random.default_rng(7)
    frames = [f.name for f in arm.model.frames]
    wrist_R, wrist_p = arm.data.oMf[arm.wrist_id].rotation, arm.data.oMf[arm.wrist_id].translation  # live views
    for k in range(12):
        q = arm.random_configuration(rng)
        if k == 4:
            arm.set_crf(frames[len(frames) // 2])  # a CRF on a frame of the model, re-placed by every update
        if k == 8:
            arm.set_crf(pin.SE3(pin.exp3(rng.standard_normal(3)), rng.standard_normal(3)))
        (arm.update_trusted if trusted else arm.update)(q)
        ref = _full_update(arm, q)
        assert np.array_equal(wrist_R, ref.oMf[arm.wrist_id].rotation)
        assert np.array_equal(wrist_p, ref.oMf[arm.wrist_id].translation)
        assert np.array_equal(arm.world_T_wrist.homogeneous, ref.oMf[arm.wrist_id].homogeneous)
        base = ref.oMf[arm.model.getFrameId(arm.base_frame)]
        assert np.array_equal(arm.world_T_base.homogeneous, base.homogeneous)
        assert np.array_equal(arm.rotation_to("base"), base.rotation.T)
        crf = ref.oMf[arm.frame_id(arm.crf_frame)] if arm.crf_frame is not None else arm.crf_fixed_pose
        assert np.array_equal(arm.world_T_crf.homogeneous, crf.homogeneous)
        assert np.array_equal(arm.crf_T_mrf().homogeneous,
                              crf.actInv(base * base.actInv(ref.oMf[arm.wrist_id]) * arm.wrist_T_mrf).homogeneous)
        for name in frames[k::4]:
            assert np.array_equal(arm.frame_pose(name).homogeneous, ref.oMf[arm.frame_id(name)].homogeneous), name
            assert np.array_equal(arm.jacobian("world", name),
                                  pin.getFrameJacobian(arm.model, ref, arm.frame_id(name), pin.LOCAL_WORLD_ALIGNED))
        assert np.array_equal(arm.world_jacobian, pin.getFrameJacobian(arm.model, ref, arm.wrist_id,
                                                                       pin.LOCAL_WORLD_ALIGNED))
        assert np.array_equal(arm.data.J, ref.J)


def test_update_trusted_takes_other_arrays_as_before() -> None:
    """A float32 or strided configuration is converted (NumPy's copy), as without the compiled placement."""
    arm = qprate.load_arm("panda")
    rng = np.random.default_rng(3)
    arm.update_trusted(arm.neutral())
    for q in (arm.random_configuration(rng).astype(np.float32), np.repeat(arm.random_configuration(rng), 2)[::2]):
        arm.update_trusted(q)
        ref = _full_update(arm, np.asarray(q, dtype=float))
        assert arm.q_view.dtype == np.float64 and np.array_equal(arm.q_view, np.asarray(q, dtype=float))
        assert np.array_equal(arm.world_T_wrist.homogeneous, ref.oMf[arm.wrist_id].homogeneous)
