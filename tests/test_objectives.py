"""Numerical tests of the secondary objectives: analytic gradients vs finite differences.

Gradients are compared with fourth-order central differences of ``value``
(``h = 3e-5`` rad), with a relative tolerance on the gradient's largest entry. The
fourth-order stencil is needed for the manipulability: ``det(J J^T)`` loses about
``cond(J J^T) * eps`` in round-off, which a second-order difference with a step small
enough for its truncation error divides by ``h``. Closed-form checks use
forward kinematics from ``pinocchio`` on the arm's model, independently of the
objective under test. Units: [m], [rad], [rad/s].
"""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate import Arm, InputShapeError, InvalidParameterError, KinematicsNotUpdatedError, NonFiniteInputError
from qprate.objectives import (
    ArmPoint,
    JointLimitDistance,
    JointRateEnergy,
    Manipulability,
    ObstacleDistance,
    Sphere,
    combined_gradient,
)
from qprate.objectives.manipulability import spatial_jacobian_derivatives

H = 3e-5  # finite-difference step of the gradients [rad]
H_JAC = 1e-6  # finite-difference step of the Jacobian derivatives [rad]
GRAD_RTOL = 1e-6  # relative to the largest entry of the FD gradient
GRAD_ATOL = 1e-10  # floor, for gradients that vanish
N_GRAD = 50  # configurations per model
COORDS: tuple[str, ...] = ("world", "base", "wrist", "crf", "mrf")

Record = Callable[[str, object], None]


def _frame(arm: Arm, name: str) -> str:
    """Name of frame ``name`` of a shipped arm (adds the cell prefix, e.g. ``left_``)."""
    return arm.base_frame.removesuffix("base") + name


def samples(arm: Arm, rng: np.random.Generator, n: int = N_GRAD) -> list[np.ndarray]:
    """``n`` configurations uniform inside the limits (10 mrad margin)."""
    return [arm.random_configuration(rng, margin=1e-2) for _ in range(n)]


def fd_gradient(fun: Callable[[np.ndarray], float], x: np.ndarray, h: float = H) -> np.ndarray:
    """Fourth-order central-difference gradient of a scalar function."""
    eye = np.eye(x.size)
    return np.array(
        [
            (fun(x - 2 * h * e) - 8.0 * fun(x - h * e) + 8.0 * fun(x + h * e) - fun(x + 2 * h * e)) / (12.0 * h)
            for e in eye
        ]
    )


def value_at(arm: Arm, objective: qprate.objectives.ConfigurationObjective) -> Callable[[np.ndarray], float]:
    """``q -> H(q)`` (updates the arm)."""

    def fun(q: np.ndarray) -> float:
        arm.update(q)
        return objective.value(arm)

    return fun


def gradient_error(arm: Arm, objective: qprate.objectives.ConfigurationObjective, q: np.ndarray) -> float:
    """``|grad - FD|_inf / max(|FD|_inf, atol/rtol)`` at ``q``; the arm is left updated at ``q``."""
    g_fd = fd_gradient(value_at(arm, objective), q)
    arm.update(q)
    g = objective.gradient(arm)
    assert g.shape == (arm.nv,)
    scale = max(float(np.abs(g_fd).max()), GRAD_ATOL / GRAD_RTOL)
    return float(np.abs(g - g_fd).max()) / scale


def spatial_jacobian(arm: Arm) -> np.ndarray:
    """The Wrist's WORLD (spatial) Jacobian at the arm's updated configuration."""
    return pin.getFrameJacobian(arm.model, arm.data, arm.frame_id(arm.wrist_frame), pin.ReferenceFrame.WORLD)


# ---------------------------------------------------------------------- manipulability


def test_manipulability_gradient(arm: Arm, rng: np.random.Generator, record_property: Record) -> None:
    obj = Manipulability()
    worst, smallest = 0.0, np.inf
    for q in samples(arm, rng):
        worst = max(worst, gradient_error(arm, obj, q))
        smallest = min(smallest, obj.value(arm))
    record_property("max_rel_grad_error", worst)
    assert smallest > 1e-5  # away from singularities, where H is smooth
    assert worst < GRAD_RTOL


def test_manipulability_value_and_invariance(arm: Arm, rng: np.random.Generator) -> None:
    arm.set_crf(pin.SE3(pin.rpy.rpyToMatrix(0.4, -1.0, 2.0), np.array([0.3, 0.1, -0.2])))
    arm.set_mrf(pin.SE3(pin.rpy.rpyToMatrix(1.0, 0.5, -0.3), np.array([0.02, 0.1, 0.2])))
    obj = Manipulability()
    for q in samples(arm, rng, 20):
        arm.update(q)
        h = obj.value(arm)
        jac = arm.jacobian("world")
        # nv >= 6: the product of the singular values of J
        np.testing.assert_allclose(h, np.prod(np.linalg.svd(jac, compute_uv=False)), rtol=1e-10)
        for c in COORDS:
            for frame in (None, *(_frame(arm, f) for f in ("flange", "tool_tip", "camera"))):
                j = arm.jacobian(c) if frame is None else arm.jacobian(c, frame=frame)  # type: ignore[arg-type]
                np.testing.assert_allclose(np.sqrt(np.linalg.det(j @ j.T)), h, rtol=1e-10)


def test_manipulability_zero_at_singularity() -> None:
    arm = qprate.load_arm("puma560")
    q = np.zeros(arm.nv)
    q[4] = 0.0  # wrist singularity: joint 4 and joint 6 axes aligned
    arm.update(q)
    sv = np.linalg.svd(arm.jacobian("world"), compute_uv=False)
    assert sv.min() < 1e-12
    obj = Manipulability()
    assert obj.value(arm) < 1e-10
    np.testing.assert_array_equal(obj.gradient(arm), np.zeros(arm.nv))


def test_spatial_jacobian_derivatives(arm: Arm, rng: np.random.Generator, record_property: Record) -> None:
    worst = 0.0
    for q in samples(arm, rng, 20):
        arm.update(q)
        jac = spatial_jacobian(arm)
        djac = spatial_jacobian_derivatives(jac)
        assert djac.shape == (arm.nv, 6, arm.nv)
        eye = np.eye(arm.nv)
        for i in range(arm.nv):
            arm.update(q + H_JAC * eye[i])
            jp = spatial_jacobian(arm)
            arm.update(q - H_JAC * eye[i])
            jm = spatial_jacobian(arm)
            worst = max(worst, float(np.abs(djac[i] - (jp - jm) / (2.0 * H_JAC)).max()))
        # every pair against the motion cross product [J_i, J_j] (i < j), zero otherwise
        for i in range(arm.nv):
            for j in range(arm.nv):
                expected = pin.Motion(jac[:, i]).cross(pin.Motion(jac[:, j])).vector if i < j else np.zeros(6)
                np.testing.assert_allclose(djac[i, :, j], expected, rtol=0, atol=1e-14)
    record_property("max_fd_error", worst)
    assert worst < 1e-7


def test_spatial_jacobian_derivatives_one_pair() -> None:
    a = np.array([0.1, -0.4, 0.3, 0.6, 0.0, -0.8])
    b = np.array([-0.2, 0.5, 0.7, 0.0, 1.0, 0.0])
    djac = spatial_jacobian_derivatives(np.column_stack([a, b]))
    np.testing.assert_allclose(djac[0, :, 1], pin.Motion(a).cross(pin.Motion(b)).vector, atol=1e-15)
    # by hand: (w_a x v_b + v_a x w_b, w_a x w_b)
    by_hand = np.concatenate([np.cross(a[3:], b[:3]) + np.cross(a[:3], b[3:]), np.cross(a[3:], b[3:])])
    np.testing.assert_allclose(djac[0, :, 1], by_hand, atol=1e-15)
    np.testing.assert_array_equal(djac[1], np.zeros((6, 2)))
    np.testing.assert_array_equal(djac[:, :, 0], np.zeros((2, 6)))


# ---------------------------------------------------------------------- joint-limit distance


def test_joint_limit_distance_gradient(arm: Arm, rng: np.random.Generator, record_property: Record) -> None:
    obj = JointLimitDistance()
    worst = max(gradient_error(arm, obj, q) for q in samples(arm, rng))
    record_property("max_rel_grad_error", worst)
    assert worst < GRAD_RTOL


def test_joint_limit_distance_closed_form(arm: Arm, rng: np.random.Generator) -> None:
    obj = JointLimitDistance()
    mid = 0.5 * (arm.q_min + arm.q_max)
    arm.update(mid)
    assert obj.value(arm) == 0.0
    np.testing.assert_allclose(obj.gradient(arm), np.zeros(arm.nv), atol=1e-15)
    arm.update(arm.q_max)  # every joint at half a span from the middle
    np.testing.assert_allclose(obj.value(arm), -0.125, rtol=1e-14)
    for q in samples(arm, rng, 10):
        arm.update(q)
        r = (q - mid) / (arm.q_max - arm.q_min)
        np.testing.assert_allclose(obj.value(arm), -0.5 * np.sum(r * r) / arm.nv, rtol=1e-13)
        g = obj.gradient(arm)
        assert np.all(g * (q - mid) <= 0.0)  # points back towards the middle


def test_joint_limit_distance_ignores_unlimited_joints(panda_model: pin.Model, rng: np.random.Generator) -> None:
    ref = Arm(panda_model, "base", "wrist")
    lo, hi = np.array(ref.q_min), np.array(ref.q_max)
    lo[1], hi[5] = -np.inf, np.inf
    arm = Arm(panda_model, "base", "wrist", position_limits=(lo, hi))
    obj = JointLimitDistance()
    q = ref.random_configuration(rng)
    arm.update(q)
    g = obj.gradient(arm)
    assert g[1] == 0.0
    assert g[5] == 0.0
    assert np.all(g[[0, 2, 3, 4, 6]] != 0.0)
    g_fd = fd_gradient(value_at(arm, obj), q)
    np.testing.assert_allclose(g, g_fd, rtol=0, atol=1e-9)


# ---------------------------------------------------------------------- obstacle distance


def _points(arm: Arm) -> list[ArmPoint]:
    return [
        ArmPoint(_frame(arm, "link3"), (0.02, -0.05, 0.03)),
        ArmPoint(_frame(arm, "link5")),
        ArmPoint(_frame(arm, "wrist"), (0.0, 0.04, 0.06)),
        ArmPoint(_frame(arm, "tool_tip")),
    ]


def _spheres_near(arm: Arm, rng: np.random.Generator, influence: float) -> list[Sphere]:
    """Two spheres whose surfaces are 1-9 cm from a point on the arm (inside the 15 cm zone).

    Drawn again until no point-sphere pair lies within 1 mm of the edge of the
    influence zone, where H is only once differentiable.
    """
    points = _points(arm)
    positions = np.array([arm.frame_pose(p.frame).act(np.array(p.offset)) for p in points])
    while True:
        spheres = []
        for k in (0, 3):
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            radius = float(rng.uniform(0.03, 0.1))
            gap = float(rng.uniform(0.01, 0.09))
            spheres.append(Sphere(tuple(positions[k] + (radius + gap) * direction), radius))  # type: ignore[arg-type]
        centres = np.array([s.center for s in spheres])
        radii = np.array([s.radius for s in spheres])
        clearance = np.linalg.norm(positions[:, None] - centres[None], axis=2) - radii[None]
        if np.all(np.abs(clearance - influence) > 1e-3):
            return spheres


def _obstacle_value_by_hand(arm: Arm, points: list[ArmPoint], spheres: list[Sphere], influence: float) -> float:
    fk_data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, fk_data, arm.q)
    total = 0.0
    for p in points:
        pos = fk_data.oMf[arm.model.getFrameId(p.frame)].act(np.array(p.offset))
        for s in spheres:
            d = np.linalg.norm(pos - np.array(s.center)) - s.radius
            total += max(0.0, influence - d) ** 2
    return -0.5 * total


def test_obstacle_distance_gradient(arm: Arm, rng: np.random.Generator, record_property: Record) -> None:
    worst = 0.0
    for q in samples(arm, rng):
        arm.update(q)
        points = _points(arm)
        spheres = _spheres_near(arm, rng, 0.15)
        obj = ObstacleDistance(points, spheres, influence=0.15, gain=0.5)
        value = obj.value(arm)
        assert value < -1e-4  # the influence zone is active
        np.testing.assert_allclose(value, _obstacle_value_by_hand(arm, points, spheres, 0.15), rtol=1e-12)
        worst = max(worst, gradient_error(arm, obj, q))
        assert np.abs(obj.gradient(arm)).max() > 1e-4
    record_property("max_rel_grad_error", worst)
    assert worst < GRAD_RTOL


def test_obstacle_distance_inside_sphere(arm: Arm, rng: np.random.Generator) -> None:
    q = arm.random_configuration(rng, margin=1e-2)
    arm.update(q)
    point = ArmPoint(_frame(arm, "tool_tip"))
    centre = arm.frame_pose(point.frame).translation + np.array([0.03, 0.0, 0.0])
    obj = ObstacleDistance([point], [Sphere(tuple(centre), 0.1)], influence=0.05)  # type: ignore[arg-type]
    np.testing.assert_allclose(obj.clearances(arm), [[0.03 - 0.1]], atol=1e-14)
    np.testing.assert_allclose(obj.value(arm), -0.5 * (0.05 + 0.07) ** 2, rtol=1e-12)
    assert gradient_error(arm, obj, q) < GRAD_RTOL


def test_obstacle_distance_zero_beyond_influence(arm: Arm, rng: np.random.Generator) -> None:
    far = [Sphere((10.0, 0.0, 0.0), 0.5), Sphere((0.0, -8.0, 3.0), 1.0)]
    obj = ObstacleDistance(_points(arm), far, influence=0.3)
    for q in samples(arm, rng, 10):
        arm.update(q)
        assert np.all(obj.clearances(arm) > 0.3)
        assert obj.value(arm) == 0.0
        np.testing.assert_array_equal(obj.gradient(arm), np.zeros(arm.nv))


def test_obstacle_distance_bad_parameters(arm: Arm) -> None:
    pts, sph = _points(arm), [Sphere((0.5, 0.0, 0.5), 0.1)]
    with pytest.raises(InvalidParameterError, match="gain"):
        ObstacleDistance(pts, sph, gain=-1.0)
    with pytest.raises(InvalidParameterError, match=re.escape("Sphere.radius")):
        ObstacleDistance(pts, [Sphere((0.5, 0.0, 0.5), -0.1)])
    with pytest.raises(NonFiniteInputError, match=re.escape("Sphere.radius")):
        ObstacleDistance(pts, [Sphere((0.5, 0.0, 0.5), float("nan"))])
    with pytest.raises(InvalidParameterError, match="at least one point"):
        ObstacleDistance([], sph)
    with pytest.raises(InvalidParameterError, match="one sphere"):
        ObstacleDistance(pts, [])
    with pytest.raises(InputShapeError, match=re.escape("ArmPoint.offset")):
        ObstacleDistance([ArmPoint(_frame(arm, "wrist"), (0.1, 0.2))], sph)  # type: ignore[arg-type]
    with pytest.raises(InputShapeError, match=re.escape("Sphere.center")):
        ObstacleDistance(pts, [Sphere((0.5, 0.0), 0.1)])  # type: ignore[arg-type]
    with pytest.raises(NonFiniteInputError, match=re.escape("Sphere.center")):
        ObstacleDistance(pts, [Sphere((0.5, np.inf, 0.0), 0.1)])
    for influence in (0.0, -0.2):
        with pytest.raises(InvalidParameterError, match="influence"):
            ObstacleDistance(pts, sph, influence=influence)


# ---------------------------------------------------------------------- joint-rate energy


@pytest.mark.parametrize("kind", ["diagonal", "inertia"])
def test_joint_rate_energy_gradient(arm: Arm, rng: np.random.Generator, kind: str, record_property: Record) -> None:
    weights = rng.uniform(0.5, 3.0, arm.nv) if kind == "diagonal" else "inertia"
    energy = JointRateEnergy(weights)  # type: ignore[arg-type]
    worst = 0.0
    for q in samples(arm, rng):
        arm.update(q)
        qdot = rng.uniform(-2.0, 2.0, arm.nv)
        g_fd = fd_gradient(lambda v: energy.value(arm, v), qdot)
        g = energy.gradient(arm, qdot)
        worst = max(worst, float(np.abs(g - g_fd).max()) / float(np.abs(g_fd).max()))
    record_property("max_rel_grad_error", worst)
    assert worst < GRAD_RTOL


def test_joint_rate_energy_closed_form(arm: Arm, rng: np.random.Generator) -> None:
    w = rng.uniform(0.5, 3.0, arm.nv)
    diag, inertia = JointRateEnergy(w), JointRateEnergy("inertia")
    ref = arm.model.createData()
    for q in samples(arm, rng, 10):
        arm.update(q)
        qdot = rng.uniform(-2.0, 2.0, arm.nv)
        np.testing.assert_array_equal(diag.metric(arm), np.diag(w))
        np.testing.assert_allclose(diag.value(arm, qdot), 0.5 * np.sum(w * qdot * qdot), rtol=1e-14)
        np.testing.assert_allclose(diag.gradient(arm, qdot), w * qdot, rtol=1e-14)
        jac_before = arm.jacobian("wrist")
        m = inertia.metric(arm)
        np.testing.assert_array_equal(m, m.T)
        assert np.linalg.eigvalsh(m).min() > 0.0
        mass = pin.crba(arm.model, ref, q)
        np.testing.assert_allclose(m, np.triu(mass) + np.triu(mass, 1).T, rtol=1e-12, atol=1e-14)
        # with the inertia, E is the kinetic energy
        kinetic = pin.computeKineticEnergy(arm.model, ref, q, qdot)
        np.testing.assert_allclose(inertia.value(arm, qdot), kinetic, rtol=1e-12)
        # evaluating the metric leaves the arm's kinematics alone
        np.testing.assert_array_equal(arm.jacobian("wrist"), jac_before)
        np.testing.assert_array_equal(arm.q, q)


@pytest.mark.parametrize(
    ("weights", "error", "message"),
    [
        (lambda n: -np.ones(n), InvalidParameterError, "> 0"),
        (lambda n: np.r_[np.ones(n - 1), 0.0], InvalidParameterError, "> 0"),
        (lambda n: np.ones(n + 1), InputShapeError, "shape"),
        (lambda n: np.full(n, np.nan), NonFiniteInputError, "finite"),
        (lambda n: "mass", InvalidParameterError, "'mass'"),
    ],
    ids=["negative", "one_zero", "wrong_length", "nan", "unknown_string"],
)
def test_joint_rate_energy_bad_weights(
    arm: Arm, rng: np.random.Generator, weights: Callable[[int], object], error: type[Exception], message: str
) -> None:
    arm.update(arm.random_configuration(rng))
    if error is not InputShapeError:  # malformed weights are rejected at construction
        with pytest.raises(error, match=message) as info:
            JointRateEnergy(weights(arm.nv))  # type: ignore[arg-type]
        assert "JointRateEnergy.weights" in str(info.value)
        return
    energy = JointRateEnergy(weights(arm.nv))  # type: ignore[arg-type]  # length is known only at use
    for call in (
        lambda: energy.metric(arm),
        lambda: energy.value(arm, np.ones(arm.nv)),
        lambda: energy.gradient(arm, np.ones(arm.nv)),
    ):
        with pytest.raises(error, match=message) as info:
            call()
        assert "JointRateEnergy.weights" in str(info.value)


# ---------------------------------------------------------------------- shared


@pytest.mark.parametrize("make", [Manipulability, JointLimitDistance])
def test_bad_gain(make: Callable[..., qprate.objectives.ConfigurationObjective]) -> None:
    with pytest.raises(InvalidParameterError, match=rf"{make.__name__}\.gain must be >= 0"):
        make(gain=-0.1)
    with pytest.raises(NonFiniteInputError, match=rf"{make.__name__}\.gain"):
        make(gain=float("inf"))
    with pytest.raises(InvalidParameterError, match="real number"):
        make(gain="big")
    assert make(gain=0.0).gain == 0.0


def test_objectives_need_update(arm: Arm) -> None:
    obstacle = ObstacleDistance(_points(arm), [Sphere((0.5, 0.0, 0.5), 0.1)])
    for obj in (Manipulability(), JointLimitDistance(), obstacle):
        with pytest.raises(KinematicsNotUpdatedError):
            obj.value(arm)
        with pytest.raises(KinematicsNotUpdatedError):
            obj.gradient(arm)
    with pytest.raises(KinematicsNotUpdatedError):
        JointRateEnergy("inertia").metric(arm)


def test_combined_gradient(arm: Arm, rng: np.random.Generator) -> None:
    arm.update(arm.random_configuration(rng, margin=1e-2))
    a, b, off = Manipulability(gain=2.0), JointLimitDistance(gain=0.3), JointLimitDistance(gain=0.0)
    expected = 2.0 * a.gradient(arm) + 0.3 * b.gradient(arm)
    np.testing.assert_allclose(combined_gradient([a, b, off], arm), expected, rtol=1e-14, atol=1e-16)
    np.testing.assert_array_equal(combined_gradient([], arm), np.zeros(arm.nv))


@pytest.fixture
def panda_model() -> pin.Model:
    return qprate.load_model(qprate.model_path("panda"))


# ---------------------------------------------------------------------- an arm with continuous joints
#
# The Kinova j2s6s200 (example-robot-data): joints 1, 4 and 6 continuous, so nq = 9 and nv = 6.
# Gradients are derivatives along the joint rates: finite differences step along
# ``arm.integrate(q, e_i, h)``, not ``q + h e_i`` (which would leave the unit circle).

KINOVA_POINTS = (
    ArmPoint("j2s6s200_link_3", (0.02, -0.05, 0.03)),
    ArmPoint("j2s6s200_link_5"),
    ArmPoint("j2s6s200_link_6", (0.0, 0.04, 0.06)),
    ArmPoint("j2s6s200_end_effector"),
)


@pytest.fixture
def kinova() -> Arm:
    return qprate.load_arm("kinova")


def fd_gradient_along(arm: Arm, objective: qprate.objectives.ConfigurationObjective, q: np.ndarray,
                      h: float = H) -> np.ndarray:
    """Fourth-order central differences of ``H(integrate(q, e_i, t))`` in ``t`` at 0 (updates the arm)."""
    value = value_at(arm, objective)
    out = np.empty(arm.nv)
    for i, e in enumerate(np.eye(arm.nv)):
        f = [value(arm.integrate(q, e, k * h)) for k in (-2, -1, 1, 2)]
        out[i] = (f[0] - 8.0 * f[1] + 8.0 * f[2] - f[3]) / (12.0 * h)
    return out


def gradient_error_along(arm: Arm, objective: qprate.objectives.ConfigurationObjective, q: np.ndarray) -> float:
    """:func:`gradient_error` with differences along ``arm.integrate``; the arm is left updated at ``q``."""
    g_fd = fd_gradient_along(arm, objective, q)
    arm.update(q)
    g = objective.gradient(arm)
    assert g.shape == (arm.nv,)
    scale = max(float(np.abs(g_fd).max()), GRAD_ATOL / GRAD_RTOL)
    return float(np.abs(g - g_fd).max()) / scale


def test_continuous_arm_manipulability_gradient(kinova: Arm, rng: np.random.Generator, record_property: Record) -> None:
    obj = Manipulability()
    worst, used = 0.0, 0
    for q in samples(kinova, rng):
        kinova.update(q)
        if obj.value(kinova) < 1e-4:  # near a singularity H is not smooth enough for the stencil
            continue
        worst = max(worst, gradient_error_along(kinova, obj, q))
        used += 1
    record_property("max_rel_grad_error", worst)
    assert used >= 30
    assert worst < GRAD_RTOL


def test_continuous_arm_spatial_jacobian_derivatives(kinova: Arm, rng: np.random.Generator) -> None:
    worst = 0.0
    for q in samples(kinova, rng, 10):
        kinova.update(q)
        djac = spatial_jacobian_derivatives(spatial_jacobian(kinova))
        for i, e in enumerate(np.eye(kinova.nv)):
            kinova.update(kinova.integrate(q, e, H_JAC))
            jp = spatial_jacobian(kinova)
            kinova.update(kinova.integrate(q, e, -H_JAC))
            jm = spatial_jacobian(kinova)
            worst = max(worst, float(np.abs(djac[i] - (jp - jm) / (2.0 * H_JAC)).max()))
    assert worst < 1e-7


def test_continuous_arm_joint_limit_distance(kinova: Arm, rng: np.random.Generator, record_property: Record) -> None:
    obj = JointLimitDistance()
    cont = kinova.continuous
    lo, hi = np.where(cont, 0.0, kinova.q_min), np.where(cont, 1.0, kinova.q_max)
    mid, span = 0.5 * (lo + hi), hi - lo
    worst = 0.0
    for q in samples(kinova, rng):
        kinova.update(q)
        theta = kinova.joint_coordinates(q)
        r = np.where(cont, 0.0, (theta - mid) / span)
        np.testing.assert_allclose(obj.value(kinova), -0.5 * np.sum(r * r) / kinova.nv, rtol=1e-13)
        g = obj.gradient(kinova)
        np.testing.assert_array_equal(g[cont], np.zeros(3))  # no limits: no pull
        assert np.all(g[~cont] != 0.0)
        worst = max(worst, gradient_error_along(kinova, obj, q))
    record_property("max_rel_grad_error", worst)
    assert worst < GRAD_RTOL
    # any angle of the continuous joints gives the same value
    theta = kinova.joint_coordinates(kinova.random_configuration(rng))
    kinova.update(kinova.configuration(theta))
    ref = obj.value(kinova)
    for angle in (-3.0, 0.0, 2.0, 9.0):
        t = theta.copy()
        t[cont] = angle
        kinova.update(kinova.configuration(t))
        assert obj.value(kinova) == ref


def test_continuous_arm_obstacle_gradient(kinova: Arm, rng: np.random.Generator, record_property: Record) -> None:
    worst = 0.0
    for q in samples(kinova, rng, 30):
        kinova.update(q)
        positions = np.array([kinova.frame_pose(p.frame).act(np.array(p.offset)) for p in KINOVA_POINTS])
        while True:
            spheres = []
            for k in (1, 3):
                direction = rng.normal(size=3)
                direction /= np.linalg.norm(direction)
                radius, gap = float(rng.uniform(0.03, 0.1)), float(rng.uniform(0.01, 0.09))
                spheres.append(Sphere(tuple(positions[k] + (radius + gap) * direction), radius))  # type: ignore[arg-type]
            centres = np.array([s.center for s in spheres])
            radii = np.array([s.radius for s in spheres])
            clearance = np.linalg.norm(positions[:, None] - centres[None], axis=2) - radii
            if np.all(np.abs(clearance - 0.15) > 1e-3):
                break
        obj = ObstacleDistance(KINOVA_POINTS, spheres, influence=0.15)
        assert obj.value(kinova) < -1e-4
        by_hand = _obstacle_value_by_hand(kinova, list(KINOVA_POINTS), spheres, 0.15)
        np.testing.assert_allclose(obj.value(kinova), by_hand, rtol=1e-12)
        worst = max(worst, gradient_error_along(kinova, obj, q))
    record_property("max_rel_grad_error", worst)
    assert worst < GRAD_RTOL


def test_continuous_arm_joint_rate_energy(kinova: Arm, rng: np.random.Generator) -> None:
    inertia = JointRateEnergy("inertia")
    ref = kinova.model.createData()
    for q in samples(kinova, rng, 10):
        kinova.update(q)
        m = inertia.metric(kinova)
        assert m.shape == (kinova.nv, kinova.nv)
        np.testing.assert_array_equal(m, m.T)
        assert np.linalg.eigvalsh(m).min() > 0.0
        qdot = rng.uniform(-0.6, 0.6, kinova.nv)
        kinetic = pin.computeKineticEnergy(kinova.model, ref, q, qdot)
        np.testing.assert_allclose(inertia.value(kinova, qdot), kinetic, rtol=1e-12)
        np.testing.assert_allclose(inertia.gradient(kinova, qdot), m @ qdot, rtol=1e-14)
        np.testing.assert_array_equal(kinova.q, q)
    w = rng.uniform(0.5, 2.0, kinova.nv)
    np.testing.assert_array_equal(JointRateEnergy(w).metric(kinova), np.diag(w))
    with pytest.raises(InputShapeError, match=re.escape("JointRateEnergy.weights")):
        JointRateEnergy(np.ones(kinova.nq)).metric(kinova)


def test_continuous_arm_combined_gradient(kinova: Arm, rng: np.random.Generator) -> None:
    kinova.update(kinova.random_configuration(rng, margin=1e-2))
    a, b = Manipulability(gain=2.0), JointLimitDistance(gain=0.3)
    z = combined_gradient([a, b], kinova)
    assert z.shape == (kinova.nv,)
    np.testing.assert_allclose(z, 2.0 * a.gradient(kinova) + 0.3 * b.gradient(kinova), rtol=1e-14, atol=1e-16)
