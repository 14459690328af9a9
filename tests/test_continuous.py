"""Arms with continuous joints (nq != nv) and with prismatic joints.

The Kinova j2s6s200 of example-robot-data (``qprate.load_arm("kinova")``) has six joints,
of which joints 1, 4 and 6 are continuous: its configuration holds ``(cos, sin)`` for each
of them (``nq = 9``, ``nv = 6``). A small URDF written here chains every supported joint
kind (revolute, prismatic along a tilted axis, continuous about y, revolute about a tilted
axis, prismatic along z, continuous about a tilted axis). Kinematics are checked against
finite differences along ``Arm.integrate`` directions, limits against the model files, and
both control modes must reach a pose target. Units: [m], [rad], [s].
"""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import qprate
from qprate import (
    Arm,
    InputShapeError,
    InvalidParameterError,
    JointBounds,
    JointLimitError,
    ModelLoadError,
    NonFiniteInputError,
)
from qprate.multiarm.cell import Cell, mrf_jacobian
from qprate.sources.position import PositionSource

H = 1e-6  # finite-difference step along a rate direction [rad or m]
FD_TOL = 1e-7  # FD vs analytic Jacobian [m/s or rad/s per unit rate]
COORDS: tuple[str, ...] = ("world", "base", "wrist", "crf", "mrf")
CRF_POSE = pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.7, 1.1), np.array([0.4, -0.2, 0.3]))
MRF_OFFSET = pin.SE3(pin.rpy.rpyToMatrix(-0.5, 0.2, 0.9), np.array([0.05, -0.03, 0.12]))

KINOVA_JOINTS = tuple(f"j2s6s200_joint_{i}" for i in range(1, 7))
KINOVA_CONTINUOUS = (True, False, False, True, False, True)
#: URDF limits of the Kinova's revolute joints 2, 3, 5 [rad] and every joint's velocity limit [rad/s].
KINOVA_LIMITS = {
    1: (0.820304748437, 5.46288055874),
    2: (0.331612557879, 5.9515727493),
    4: (0.523598775598, 5.75958653158),
}
KINOVA_VMAX = (0.628318530718, 0.628318530718, 0.628318530718, 0.837758040957, 0.837758040957, 0.837758040957)


# ---------------------------------------------------------------------- models


def _link(name: str) -> str:
    return (
        f'<link name="{name}"><inertial><origin xyz="0.01 0.02 0.05"/><mass value="1.0"/>'
        '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>'
    )


def _joint(name: str, kind: str, parent: str, child: str, xyz: str, rpy: str, axis: str,
           limit: tuple[float, float, float] | None = None) -> str:
    if limit is None:
        lim = ""
    elif kind == "continuous":
        lim = f'<limit effort="10" velocity="{limit[2]}"/>'
    else:
        lim = f'<limit lower="{limit[0]}" upper="{limit[1]}" effort="10" velocity="{limit[2]}"/>'
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>{lim}</joint>'
    )


#: Joint name -> (URDF type, Pinocchio joint model, lower [rad or m], upper, velocity limit).
MIXED_JOINTS = {
    "j1": ("revolute", "JointModelRZ", -2.5, 2.5, 1.5),
    "j2": ("prismatic", "JointModelPrismaticUnaligned", -0.1, 0.25, 0.3),
    "j3": ("continuous", "JointModelRUBY", -np.inf, np.inf, 2.0),
    "j4": ("revolute", "JointModelRevoluteUnaligned", -1.8, 2.0, 2.5),
    "j5": ("prismatic", "JointModelPZ", 0.0, 0.3, 0.2),
    "j6": ("continuous", "JointModelRevoluteUnboundedUnaligned", -np.inf, np.inf, 3.0),
}
_MIXED_GEOMETRY = {  # parent, child, origin xyz, origin rpy, axis
    "j1": ("base", "l1", "0 0 0.2", "0 0 0", "0 0 1"),
    "j2": ("l1", "l2", "0.05 0 0.1", "0.3 0 0", "0 0.6 0.8"),
    "j3": ("l2", "l3", "0 0.1 0.3", "0 0.4 0", "0 1 0"),
    "j4": ("l3", "l4", "0.2 0 0", "0 0 0.2", "0.48 0.6 0.64"),
    "j5": ("l4", "l5", "0 0 0.15", "0 0 0", "0 0 1"),
    "j6": ("l5", "wrist", "0.1 0 0.05", "0.2 0 0", "0 0.6 0.8"),
}
MIXED_URDF = (
    '<?xml version="1.0"?><robot name="mixed">'
    + "".join(_link(n) for n in ("world_link", "base", "l1", "l2", "l3", "l4", "l5", "wrist", "tool"))
    + _joint("mount", "fixed", "world_link", "base", "0.1 -0.2 0.3", "0 0 0.5", "1 0 0")
    + "".join(_joint(name, spec[0], *_MIXED_GEOMETRY[name], spec[2:]) for name, spec in MIXED_JOINTS.items())
    + _joint("tool_joint", "fixed", "wrist", "tool", "0 0 0.1", "0 0 0", "1 0 0")
    + "</robot>"
)


def mixed_model() -> pin.Model:
    """The six-joint revolute / prismatic / continuous chain of :data:`MIXED_URDF`."""
    return pin.buildModelFromXML(MIXED_URDF)


def mixed_arm() -> Arm:
    return Arm(mixed_model(), "base", "wrist", name="mixed")


@pytest.fixture
def kinova() -> Arm:
    return qprate.load_arm("kinova")


@pytest.fixture
def mixed() -> Arm:
    return mixed_arm()


@pytest.fixture(params=["kinova", "mixed"])
def any_arm(request: pytest.FixtureRequest) -> Arm:
    return qprate.load_arm("kinova") if request.param == "kinova" else mixed_arm()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240611)


# ---------------------------------------------------------------------- helpers


def wrap(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped into ``(-pi, pi]``."""
    return -np.remainder(-np.asarray(angle) + np.pi, 2.0 * np.pi) + np.pi


def coordinates_by_hand(arm: Arm, q: np.ndarray) -> np.ndarray:
    """Joint coordinates from the Pinocchio model's joint layout, independently of the arm's index arrays."""
    out = []
    for j in range(1, arm.model.njoints):
        i = arm.model.idx_qs[j]
        out.append(np.arctan2(q[i + 1], q[i]) if arm.model.nqs[j] == 2 else q[i])
    return np.array(out)


def pose_at(arm: Arm, q: np.ndarray, frame: str) -> pin.SE3:
    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, q)
    return data.oMf[arm.model.getFrameId(frame)].copy()


def fd_jacobian(arm: Arm, q: np.ndarray, frame: str) -> np.ndarray:
    """``(6, nv)`` World-axes Jacobian of a frame origin, central differences along ``arm.integrate``."""
    cols = []
    for e in np.eye(arm.nv):
        tp, tm = pose_at(arm, arm.integrate(q, e, H), frame), pose_at(arm, arm.integrate(q, e, -H), frame)
        v = (tp.translation - tm.translation) / (2.0 * H)
        w = pin.log3(tp.rotation @ tm.rotation.T) / (2.0 * H)
        cols.append(np.concatenate([v, w]))
    return np.column_stack(cols)


def rotations(arm: Arm, q: np.ndarray) -> dict[str, np.ndarray]:
    """``k_R_World`` for every coordinate choice, from forward kinematics (fixed CRF, MRF offset)."""
    base, wrist = pose_at(arm, q, arm.base_frame), pose_at(arm, q, arm.wrist_frame)
    return {
        "world": np.eye(3),
        "base": base.rotation.T,
        "wrist": wrist.rotation.T,
        "crf": CRF_POSE.rotation.T,
        "mrf": (wrist.rotation @ MRF_OFFSET.rotation).T,
    }


def rotate(rot: np.ndarray, jac: np.ndarray) -> np.ndarray:
    return np.concatenate([rot @ jac[:3], rot @ jac[3:]])


def jacobian_error(arm: Arm, q: np.ndarray, frame: str | None = None) -> float:
    """Largest |arm.jacobian(coords, frame) - FD| over the coordinate choices at ``q``."""
    arm.set_crf(CRF_POSE)
    arm.set_mrf(MRF_OFFSET)
    arm.update(q)
    target = arm.wrist_frame if frame is None else frame
    j_fd = fd_jacobian(arm, q, target)
    rots = rotations(arm, q)
    return max(
        float(np.abs(arm.jacobian(c, frame) - rotate(rots[c], j_fd)).max())  # type: ignore[arg-type]
        for c in COORDS
    )


def unit_pairs(arm: Arm, q: np.ndarray) -> np.ndarray:
    """``|(cos, sin)|`` of every continuous joint of a configuration."""
    return np.array([
        np.hypot(q[arm.model.idx_qs[j]], q[arm.model.idx_qs[j] + 1])
        for j in range(1, arm.model.njoints) if arm.model.nqs[j] == 2
    ])


_fraction = st.floats(0.0, 1.0, allow_nan=False)
_angle = st.floats(-10.0, 10.0, allow_nan=False)


def theta_from(arm: Arm, u: list[float], angles: list[float]) -> np.ndarray:
    """Joint coordinates at fractions ``u`` of the finite ranges (1 mrad margin); ``angles`` on continuous joints."""
    lo = np.where(arm.continuous, 0.0, arm.q_min + 1e-3)
    hi = np.where(arm.continuous, 0.0, arm.q_max - 1e-3)
    theta = lo + np.asarray(u[: arm.nv]) * (hi - lo)
    return np.where(arm.continuous, np.asarray(angles[: arm.nv]), theta)


# ---------------------------------------------------------------------- loading, sizes, limits


def test_kinova_loads(kinova: Arm) -> None:
    assert kinova.nq == kinova.nv + 3
    assert (kinova.nq, kinova.nv) == (9, 6)
    assert kinova.joint_names == KINOVA_JOINTS
    assert kinova.base_frame == "j2s6s200_link_base"
    assert kinova.wrist_frame == "j2s6s200_link_6"
    np.testing.assert_array_equal(kinova.continuous, KINOVA_CONTINUOUS)
    assert kinova.continuous.dtype == bool
    for i in range(6):
        if KINOVA_CONTINUOUS[i]:
            assert kinova.q_min[i] == -np.inf
            assert kinova.q_max[i] == np.inf
        else:
            np.testing.assert_allclose((kinova.q_min[i], kinova.q_max[i]), KINOVA_LIMITS[i], rtol=0, atol=1e-12)
    np.testing.assert_allclose(kinova.v_max, KINOVA_VMAX, rtol=0, atol=1e-12)
    for arr in (kinova.q_min, kinova.q_max, kinova.v_max, kinova.continuous):
        assert arr.shape == (6,)
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 0.0
    assert "nq=9" in repr(kinova)


def test_kinova_frames(kinova: Arm, rng: np.random.Generator) -> None:
    """Base lies before joint 1 and does not move; the Wrist sits at joint 6, rigid with the last link."""
    model = kinova.model
    wrist = model.frames[kinova.wrist_id]
    assert model.names[wrist.parentJoint] == "j2s6s200_joint_6"
    assert pose_error(wrist.placement, pin.SE3.Identity()) < 1e-12
    assert model.frames[kinova.frame_id(kinova.base_frame)].parentJoint == 0
    assert kinova.is_rigid_with_wrist("j2s6s200_end_effector")
    first = None
    for _ in range(5):
        kinova.update(kinova.random_configuration(rng))
        pose = kinova.world_T_base
        first = pose if first is None else first
        assert pose_error(pose, first) == 0.0
        # the Wrist origin is joint 6's origin
        np.testing.assert_allclose(kinova.world_T_wrist.translation, kinova.data.oMi[6].translation, atol=1e-15)


def pose_error(a: pin.SE3, b: pin.SE3) -> float:
    return float(np.abs(a.homogeneous - b.homogeneous).max())


def test_mixed_chain_loads(mixed: Arm) -> None:
    assert (mixed.nq, mixed.nv) == (8, 6)
    assert mixed.joint_names == tuple(MIXED_JOINTS)
    for j, (name, spec) in enumerate(MIXED_JOINTS.items(), start=1):
        assert mixed.model.names[j] == name
        assert mixed.model.joints[j].shortname() == spec[1]
    np.testing.assert_array_equal(mixed.continuous, [s[0] == "continuous" for s in MIXED_JOINTS.values()])
    np.testing.assert_array_equal(mixed.q_min, [s[2] for s in MIXED_JOINTS.values()])
    np.testing.assert_array_equal(mixed.q_max, [s[3] for s in MIXED_JOINTS.values()])
    np.testing.assert_array_equal(mixed.v_max, [s[4] for s in MIXED_JOINTS.values()])


def test_unsupported_joint_is_named() -> None:
    model = pin.Model()
    j1 = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "elbow")
    j2 = model.addJoint(j1, pin.JointModelSpherical(), pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.3])), "ball")
    model.appendBodyToJoint(j2, pin.Inertia.Random(), pin.SE3.Identity())
    base = model.addFrame(pin.Frame("base", 0, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    f1 = model.addJointFrame(j1, base)
    f2 = model.addJointFrame(j2, f1)
    model.addFrame(pin.Frame("wrist", j2, f2, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    with pytest.raises(ModelLoadError, match="'ball'") as info:
        Arm(model, "base", "wrist")
    message = str(info.value)
    assert "JointModelSpherical" in message
    assert "continuous" in message
    assert "prismatic" in message


def test_position_limits_for_continuous_joints(kinova: Arm) -> None:
    model = kinova.model
    lo, hi = np.array(kinova.q_min), np.array(kinova.q_max)
    lo[1] += 0.1
    arm = Arm(model, kinova.base_frame, kinova.wrist_frame, position_limits=(lo, hi))
    assert arm.q_min[1] == kinova.q_min[1] + 0.1
    bad = lo.copy()
    bad[3] = -np.pi
    with pytest.raises(JointLimitError, match="j2s6s200_joint_4") as info:
        Arm(model, kinova.base_frame, kinova.wrist_frame, position_limits=(bad, hi))
    assert "continuous" in str(info.value)
    with pytest.raises(JointLimitError, match="j2s6s200_joint_1"):
        Arm(model, kinova.base_frame, kinova.wrist_frame, position_limits=(-1.0, 1.0))
    with pytest.raises(InputShapeError, match=re.escape("position_limits[0]")):
        Arm(model, kinova.base_frame, kinova.wrist_frame, position_limits=(np.zeros(kinova.nq), np.ones(kinova.nq)))


# ---------------------------------------------------------------------- configurations


@settings(max_examples=60, deadline=None)
@given(u=st.lists(_fraction, min_size=6, max_size=6), angles=st.lists(_angle, min_size=6, max_size=6))
def test_configuration_round_trip(u: list[float], angles: list[float]) -> None:
    for arm in (qprate.load_arm("kinova"), mixed_arm()):
        theta = theta_from(arm, u, angles)
        q = arm.configuration(theta)
        assert q.shape == (arm.nq,)
        np.testing.assert_allclose(unit_pairs(arm, q), 1.0, rtol=0, atol=1e-15)
        back = arm.joint_coordinates(q)
        assert back.shape == (arm.nv,)
        np.testing.assert_array_equal(back, coordinates_by_hand(arm, q))
        expected = np.where(arm.continuous, wrap(theta), theta)
        err = np.abs(wrap(back - expected))
        assert err.max() < 1e-14
        assert np.all(back[arm.continuous] <= np.pi)
        assert np.all(back[arm.continuous] > -np.pi)
        np.testing.assert_array_equal(back[~arm.continuous], theta[~arm.continuous])  # exact, no trigonometry
        # the Pinocchio configuration puts (cos, sin) where the model expects it
        np.testing.assert_allclose(arm.configuration(back), q, rtol=0, atol=1e-15)


def test_configuration_input_checked(kinova: Arm) -> None:
    with pytest.raises(InputShapeError, match="theta"):
        kinova.configuration(np.zeros(kinova.nq))
    with pytest.raises(NonFiniteInputError, match="theta"):
        kinova.configuration(np.array([0.0, 1.0, 1.0, np.inf, 1.0, 0.0]))
    with pytest.raises(InputShapeError, match="joint_angles"):
        kinova.configuration(np.zeros(5), name="joint_angles")
    with pytest.raises(InputShapeError, match=r"\(9,\)"):
        kinova.joint_coordinates(np.zeros(kinova.nv))


def test_neutral_and_random_configuration(any_arm: Arm, rng: np.random.Generator) -> None:
    arm = any_arm
    neutral = arm.neutral()
    np.testing.assert_array_equal(neutral, pin.neutral(arm.model))
    np.testing.assert_array_equal(arm.joint_coordinates(neutral), np.zeros(arm.nv))
    for _ in range(200):
        q = arm.random_configuration(rng, margin=0.05)
        assert q.shape == (arm.nq,)
        np.testing.assert_allclose(unit_pairs(arm, q), 1.0, rtol=0, atol=1e-15)
        theta = arm.joint_coordinates(q)
        fin = ~arm.continuous
        assert np.all(theta[fin] >= arm.q_min[fin] + 0.05)
        assert np.all(theta[fin] <= arm.q_max[fin] - 0.05)
        assert np.all(np.abs(theta[arm.continuous]) <= np.pi - 0.05 + 1e-12)
        np.testing.assert_array_equal(arm.check_within_limits(q), q)


def test_check_configuration(kinova: Arm, rng: np.random.Generator) -> None:
    q = kinova.random_configuration(rng)
    checked = kinova.check_configuration(q)
    assert checked is not q
    np.testing.assert_allclose(checked, q, rtol=0, atol=1e-15)
    # within the 1e-6 tolerance: accepted and normalised
    near = q.copy()
    near[[0, 1]] *= 1.0 + 5e-7
    out = kinova.check_configuration(near)
    np.testing.assert_allclose(unit_pairs(kinova, out), 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(out, q, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(near[2:], out[2:])  # other entries untouched
    # beyond it: a named error for the joint, before any state changes
    kinova.update(q)
    for scale, k, joint in ((1.0 + 2e-6, 4, "j2s6s200_joint_4"), (0.5, 7, "j2s6s200_joint_6"), (0.0, 0, "_joint_1")):
        bad = q.copy()
        bad[[k, k + 1]] *= scale
        for call in (kinova.check_configuration, kinova.check_within_limits, kinova.update, kinova.limit_violation):
            with pytest.raises(InvalidParameterError, match=joint) as info:
                call(bad)
            assert "(cos, sin)" in str(info.value)
        np.testing.assert_array_equal(kinova.q, q)
    with pytest.raises(InvalidParameterError, match=re.escape("q_measured[4:6]")):
        kinova.check_configuration(np.r_[q[:4], 1.0, 1.0, q[6:]], "q_measured")
    # shape and finiteness as for any arm; the size is nq, not nv
    for bad_shape in (np.zeros(kinova.nv), np.zeros(kinova.nq + 1), np.zeros((kinova.nq, 1)), [], "q"):
        with pytest.raises(InputShapeError, match=re.escape(f"({kinova.nq},)")):
            kinova.check_configuration(bad_shape)  # type: ignore[arg-type]
        with pytest.raises(InputShapeError):
            kinova.update(bad_shape)  # type: ignore[arg-type]
    nan = q.copy()
    nan[5] = np.nan
    with pytest.raises(NonFiniteInputError, match="q"):
        kinova.check_configuration(nan)


def test_check_within_limits_ignores_continuous_joints(kinova: Arm) -> None:
    theta = np.array([0.0, 2.0, 2.0, 0.0, 2.0, 0.0])
    for angle in (-np.pi, -3.0, -1.0, 0.0, 2.5, np.pi, 7.0, 100.0):
        t = theta.copy()
        t[kinova.continuous] = angle
        q = kinova.configuration(t)
        np.testing.assert_allclose(kinova.check_within_limits(q), q, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(kinova.limit_violation(q), np.zeros(6))
    for i in (1, 2, 4):
        for side, lim in ((-1.0, kinova.q_min[i]), (1.0, kinova.q_max[i])):
            t = theta.copy()
            t[i] = lim + side * 1e-3
            q = kinova.configuration(t)
            with pytest.raises(JointLimitError, match=KINOVA_JOINTS[i]):
                kinova.check_within_limits(q)
            kinova.check_within_limits(q, tol=2e-3)
            expected = np.zeros(6)
            expected[i] = 1e-3
            np.testing.assert_allclose(kinova.limit_violation(q), expected, rtol=1e-9, atol=1e-15)


def test_prismatic_limits(mixed: Arm) -> None:
    """Prismatic joints are limited in length [m]: j2 in [-0.1, 0.25], j5 in [0, 0.3]."""
    theta = np.array([0.1, 0.2, 1.0, 0.3, 0.1, -2.0])
    q = mixed.configuration(theta)
    mixed.check_within_limits(q)
    for i, value, excess in ((1, 0.26, 0.01), (1, -0.13, 0.03), (4, -0.02, 0.02), (4, 0.35, 0.05)):
        t = theta.copy()
        t[i] = value
        bad = mixed.configuration(t)
        with pytest.raises(JointLimitError, match=f"'j{i + 1}'"):
            mixed.check_within_limits(bad)
        violation = mixed.limit_violation(bad)
        assert np.count_nonzero(violation) == 1
        np.testing.assert_allclose(violation[i], excess, rtol=1e-12)


# ---------------------------------------------------------------------- integrate and difference


@settings(max_examples=60, deadline=None)
@given(
    u=st.lists(_fraction, min_size=6, max_size=6),
    angles=st.lists(_angle, min_size=6, max_size=6),
    v=st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=6, max_size=6),
    dt=st.floats(1e-3, 1.0),
)
def test_integrate_difference_round_trip(u: list[float], angles: list[float], v: list[float], dt: float) -> None:
    for arm in (qprate.load_arm("kinova"), mixed_arm()):
        theta = theta_from(arm, u, angles)
        q0 = arm.configuration(theta)
        rate = np.array(v[: arm.nv])
        q1 = arm.integrate(q0, rate, dt)
        assert q1.shape == (arm.nq,)
        np.testing.assert_allclose(unit_pairs(arm, q1), 1.0, rtol=0, atol=1e-14)
        # each joint coordinate moves by rate * dt (continuous joints modulo 2 pi)
        moved = arm.joint_coordinates(q1) - np.where(arm.continuous, wrap(theta), theta)
        assert np.abs(wrap(moved - rate * dt)).max() < 1e-12
        np.testing.assert_allclose(arm.joint_coordinates(q1)[~arm.continuous], (theta + rate * dt)[~arm.continuous],
                                   rtol=0, atol=1e-14)
        # difference inverts integrate (continuous steps below pi: the shortest way round)
        step = rate * dt
        diff = arm.difference(q0, q1)
        assert diff.shape == (arm.nv,)
        if np.all(np.abs(step[arm.continuous]) < np.pi - 1e-6):
            np.testing.assert_allclose(diff, step, rtol=0, atol=1e-12)
        np.testing.assert_allclose(arm.integrate(q0, diff, 1.0), q1, rtol=0, atol=1e-12)
        np.testing.assert_allclose(arm.difference(q0, q0), np.zeros(arm.nv), atol=1e-15)
        assert np.all(np.abs(diff[arm.continuous]) <= np.pi + 1e-12)


def test_plain_arm_has_trivial_coordinates(rng: np.random.Generator) -> None:
    arm = qprate.load_arm("panda")
    assert arm.nq == arm.nv
    assert not np.any(arm.continuous)
    q = arm.random_configuration(rng)
    assert arm.joint_coordinates(q) is q
    theta = arm.configuration(q)
    assert theta is not q
    np.testing.assert_array_equal(theta, q)
    np.testing.assert_allclose(arm.difference(q, arm.integrate(q, np.ones(arm.nv), 0.01)), np.full(arm.nv, 0.01),
                               rtol=0, atol=1e-15)


# ---------------------------------------------------------------------- Jacobians


def test_kinova_wrist_jacobian_by_finite_differences(kinova: Arm, rng: np.random.Generator) -> None:
    worst = 0.0
    for _ in range(30):
        q = kinova.random_configuration(rng, margin=1e-3)
        worst = max(worst, jacobian_error(kinova, q), jacobian_error(kinova, q, "j2s6s200_end_effector"))
    assert worst < FD_TOL


@settings(max_examples=40, deadline=None)
@given(u=st.lists(_fraction, min_size=6, max_size=6), angles=st.lists(_angle, min_size=6, max_size=6))
def test_jacobian_fd_property(u: list[float], angles: list[float]) -> None:
    for arm, tool in ((qprate.load_arm("kinova"), "j2s6s200_end_effector"), (mixed_arm(), "tool")):
        q = arm.configuration(theta_from(arm, u, angles))
        assert jacobian_error(arm, q) < FD_TOL
        assert jacobian_error(arm, q, tool) < FD_TOL


def test_prismatic_columns(mixed: Arm, rng: np.random.Generator) -> None:
    """A prismatic column is ``(axis, 0)``: a pure translation along the joint axis in World."""
    axes = {1: np.array([0.0, 0.6, 0.8]), 4: np.array([0.0, 0.0, 1.0])}
    for _ in range(20):
        q = mixed.random_configuration(rng)
        mixed.update(q)
        jac = mixed.jacobian("world")
        for i, axis in axes.items():
            joint = mixed.data.oMi[i + 1]
            np.testing.assert_allclose(jac[:3, i], joint.rotation @ axis, rtol=0, atol=1e-14)
            np.testing.assert_array_equal(jac[3:, i], np.zeros(3))
        # a move of the prismatic joints shifts the wrist by the axis times the length
        t = mixed.joint_coordinates(q)
        t2 = t.copy()
        t2[4] += 0.01
        before = pose_at(mixed, q, "wrist")
        after = pose_at(mixed, mixed.configuration(t2), "wrist")
        np.testing.assert_allclose(after.translation - before.translation, 0.01 * jac[:3, 4], atol=1e-14)
        np.testing.assert_allclose(after.rotation, before.rotation, atol=1e-14)
    assert jacobian_error(mixed, mixed.random_configuration(rng)) < FD_TOL


# ---------------------------------------------------------------------- joint bounds


@settings(max_examples=80, deadline=None)
@given(
    u=st.lists(_fraction, min_size=6, max_size=6),
    angles=st.lists(_angle, min_size=6, max_size=6),
    dt=st.floats(1e-4, 0.5),
    prev=st.lists(st.floats(-0.5, 0.5, allow_nan=False), min_size=6, max_size=6),
)
def test_joint_bounds_on_continuous_joints(u: list[float], angles: list[float], dt: float, prev: list[float]) -> None:
    for arm in (qprate.load_arm("kinova"), mixed_arm()):
        q = arm.configuration(theta_from(arm, u, angles))
        theta = arm.joint_coordinates(q)
        cont = arm.continuous
        bounds = JointBounds.from_arm(arm)
        lb, ub, report = bounds.box(theta, dt)
        assert np.all(np.isfinite(lb))
        assert np.all(np.isfinite(ub))
        assert np.all(lb <= ub)
        np.testing.assert_array_equal(lb[cont], -arm.v_max[cont])
        np.testing.assert_array_equal(ub[cont], arm.v_max[cont])
        fin = ~cont
        np.testing.assert_allclose(lb[fin], np.maximum(-arm.v_max, (arm.q_min - theta) / dt)[fin], rtol=1e-15)
        np.testing.assert_allclose(ub[fin], np.minimum(arm.v_max, (arm.q_max - theta) / dt)[fin], rtol=1e-15)
        assert not np.any(report.recovering)
        # every rate in the box keeps the finite joints inside their limits
        for x in (lb, ub):
            after = arm.joint_coordinates(arm.integrate(q, x, dt))
            assert np.all(after[fin] >= arm.q_min[fin] - 1e-12)
            assert np.all(after[fin] <= arm.q_max[fin] + 1e-12)
        # with acceleration limits: continuous joints get velocity and acceleration bounds only
        a_max = np.full(arm.nv, 2.0)
        qdot_prev = np.array(prev[: arm.nv])
        lb, ub, report = JointBounds.from_arm(arm, a_max).box(theta, dt, qdot_prev)
        assert np.all(lb <= ub)
        np.testing.assert_allclose(lb[cont], np.maximum(-arm.v_max, qdot_prev - a_max * dt)[cont], rtol=1e-15)
        np.testing.assert_allclose(ub[cont], np.minimum(arm.v_max, qdot_prev + a_max * dt)[cont], rtol=1e-15)
        assert not np.any(report.acceleration_dropped[cont])


def test_joint_bounds_reject_configurations(kinova: Arm, rng: np.random.Generator) -> None:
    """The box takes joint coordinates (nv,), not a configuration (nq,)."""
    with pytest.raises(InputShapeError, match=r"\(6,\)"):
        JointBounds.from_arm(kinova).box(kinova.random_configuration(rng), 0.01)


def test_joint_bounds_infinite_limits_directly() -> None:
    bounds = JointBounds(np.array([-np.inf, -1.0]), np.array([np.inf, 1.0]), np.array([0.5, 0.5]))
    for angle in (-1e6, -np.pi, 0.0, 3.0, 1e6):
        lb, ub, report = bounds.box(np.array([angle, 0.99]), 0.1)
        np.testing.assert_array_equal(lb, [-0.5, -0.5])
        np.testing.assert_allclose(ub, [0.5, 0.1], rtol=1e-12)
        assert not np.any(report.recovering)


# ---------------------------------------------------------------------- a cell with a continuous-joint arm


def test_cell_configurations_have_nq_entries(kinova: Arm, rng: np.random.Generator) -> None:
    puma = qprate.load_arm("puma560")
    cell = Cell([kinova, puma])
    qk, qp = kinova.random_configuration(rng), puma.random_configuration(rng)
    checked = cell.check_configurations([qk, qp])
    assert [c.shape for c in checked] == [(9,), (6,)]
    cell.update([qk, qp])
    np.testing.assert_array_equal(kinova.q, checked[0])
    with pytest.raises(InputShapeError, match=re.escape("q[0]")):
        cell.update([kinova.joint_coordinates(qk), qp])
    bad = qk.copy()
    bad[:2] = 0.3
    with pytest.raises(InvalidParameterError, match=re.escape("q[0]")):
        cell.update([bad, qp])
    np.testing.assert_array_equal(kinova.q, checked[0])
    cell.grasp(pin.SE3(np.eye(3), 0.5 * (kinova.world_T_wrist.translation + puma.world_T_wrist.translation)))
    assert cell.divergence().position < 1e-12
    assert mrf_jacobian(kinova).shape == (6, 6)


# ---------------------------------------------------------------------- reaching a pose target

DT = 0.01  # control period [s]
N_STEPS = 1000
#: Start and goal joint coordinates of the Kinova [rad]: 0.42 m and 1.25 rad apart; the goal's
#: continuous joint 6 lies across +-pi from the start.
THETA_START = np.array([0.4, 2.6, 1.6, -0.6, 2.2, 2.9])
THETA_GOAL = np.array([0.7, 2.4, 1.9, -0.2, 1.9, -2.9])


def _resolver(kind: str) -> object:
    if kind == "qp":
        return qprate.QPResolver()
    if kind == "qp_proxqp_dense":
        return qprate.QPResolver(backend="proxqp_dense")
    return qprate.ReferenceResolver()


def _pose_errors(arm: Arm, q: np.ndarray, target: pin.SE3) -> tuple[float, float]:
    arm.update(q)
    pose = arm.world_T_mrf
    return (float(np.linalg.norm(target.translation - pose.translation)),
            float(np.linalg.norm(pin.log3(pose.rotation.T @ target.rotation))))


def _target(arm: Arm) -> tuple[np.ndarray, pin.SE3]:
    arm.set_mrf("j2s6s200_end_effector")
    q0 = arm.configuration(THETA_START)
    arm.check_within_limits(q0)
    arm.check_within_limits(arm.configuration(THETA_GOAL))
    arm.update(arm.configuration(THETA_GOAL))
    target = arm.world_T_mrf
    position, angle = _pose_errors(arm, q0, target)
    assert position > 0.1
    assert angle > 1.0
    return q0, target


@pytest.mark.parametrize("kind", ["qp", "qp_proxqp_dense", "reference"])
def test_kinova_reaches_pose_target(kinova: Arm, kind: str) -> None:
    q0, target = _target(kinova)
    source = PositionSource(target, gains=2.0, max_linear=0.2, max_angular=0.5)
    controller = qprate.RateController(kinova, _resolver(kind), DT, q0)  # type: ignore[arg-type]
    for _ in range(N_STEPS):
        kinova.update(controller.q_cmd)
        result = controller.step(source.rate(kinova), "crf")
        q = result.q_cmd
        assert q.shape == (kinova.nq,)
        assert result.qdot.shape == (kinova.nv,)
        assert np.all(np.abs(result.qdot) <= kinova.v_max * (1.0 + 1e-9))
        assert kinova.limit_violation(q).max() <= 1e-9
    q = controller.q_cmd
    np.testing.assert_allclose(unit_pairs(kinova, q), 1.0, rtol=0, atol=1e-9)
    kinova.check_within_limits(q, tol=1e-9)
    position, angle = _pose_errors(kinova, q, target)
    assert position < 1e-4
    assert angle < 1e-3


@pytest.mark.parametrize("kind", ["qp_proxqp_dense", "reference"])
def test_kinova_reaches_pose_target_resolver_loop(kinova: Arm, kind: str) -> None:
    """The loop a controller runs, spelled out: bounds on joint coordinates, ``Arm.integrate`` for the step."""
    q, target = _target(kinova)
    resolver = _resolver(kind)
    source = PositionSource(target, gains=2.0, max_linear=0.2, max_angular=0.5)
    qdot = np.zeros(kinova.nv)
    for _ in range(N_STEPS):
        kinova.update(q)
        task = kinova.task(source.rate(kinova), "crf")
        qdot = resolver.resolve(kinova, task, kinova.joint_coordinates(q), DT, qdot).qdot  # type: ignore[attr-defined]
        q = kinova.integrate(q, qdot, DT)
        assert kinova.limit_violation(q).max() <= 1e-9
    position, angle = _pose_errors(kinova, q, target)
    assert position < 1e-4
    assert angle < 1e-3
