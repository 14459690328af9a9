"""Generate the URDF (Pinocchio) and MJCF (MuJoCo) robot models of qprate.

Every robot is described once, by the tables in this file (modified DH
kinematics, joint limits, actuation, inertial parameters and simple collision
geometry). From that single source the script writes, for each robot, a URDF
for Pinocchio and an MJCF for MuJoCo, so the two files carry bit-identical
numbers (every float is written with ``repr``).

Conventions:
    * Modified (Craig) DH: the transform from link ``i-1`` to link ``i`` is
      ``RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(q_i) TransZ(d_i)``; each moving
      link frame is the frame of its joint, which turns about its own z axis.
    * Lengths are in [m], angles in [rad], masses in [kg], inertias in
      [kg m^2] about the centre of mass and expressed in the link frame,
      velocities in [rad/s], efforts in [N m].
    * URDF ``rpy`` is roll-pitch-yaw about the fixed axes X, Y, Z, i.e.
      ``R = Rz(yaw) Ry(pitch) Rx(roll)``. MuJoCo's ``eulerseq="XYZ"``
      (upper case: fixed axes) is the same convention, so the same three
      numbers are written to both files.

Named frames of each arm (``p`` is the arm prefix, empty for single arms):
    ``{p}base``, ``{p}link1`` ... ``{p}linkN``, ``{p}wrist``, ``{p}flange``,
    ``{p}ft_sensor``, ``{p}tool_tip`` and ``{p}camera``. In the URDF they are
    links (the named frames that are not moving links hang from fixed joints);
    in the MJCF the base and the moving links are bodies and the other frames
    are sites. In a cell the URDF root link is ``world`` and the MJCF bases
    hang from one massless body ``cell`` at World.

Usage:
    ``python models/generate.py [--out DIR]`` (default: the package data
    folder ``qprate/data/models`` of this checkout, where qprate loads the
    shipped models from).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

#: Where the shipped model files live: the package data of this checkout.
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "qprate" / "data" / "models"

Vec3 = tuple[float, float, float]
Inertia6 = tuple[float, float, float, float, float, float]
"""Inertia tensor entries ``(ixx, iyy, izz, ixy, ixz, iyz)`` [kg m^2]."""

# ---------------------------------------------------------------------------
# Tool, force/torque sensor and camera (identical on every arm).
# ---------------------------------------------------------------------------

SENSOR_THICKNESS = 0.03
"""Distance from the flange to the sensor frame S along the flange z [m]."""

TOOL_TIP_LENGTH = 0.12
"""Distance from the sensor frame S to the tool tip along S z [m]."""

CAMERA_OFFSET_X = 0.07
"""Lens offset from the last joint axis along the last link x [m]."""

CAMERA_FOVY = 60.0
"""Vertical field of view of the MuJoCo camera [deg]."""

TOOL_MASS = 0.5
"""Mass of the tool outboard of the sensor [kg]."""

TOOL_COM: Vec3 = (0.0, 0.0, 0.05)
"""Centre of mass of the tool in the sensor frame S [m]."""

TOOL_RADIUS = 0.02
"""Radius of the tool body [m]."""

TOOL_TIP_RADIUS = 0.005
"""Radius of the tool tip [m]."""

TOOL_TIP_SOLIMP = (0.0, 0.95, 0.001, 0.5, 2.0)
"""MuJoCo ``solimp`` of the tool-tip geom: ``(dmin, dmax, width [m], midpoint, power)``.

A compliant probe tip: the constraint impedance rises from 0 at first touch to 0.95 at
1 mm of penetration (about 0.5 mm at 10 N), so the contact force builds continuously from
zero. With MuJoCo's default (0.9 at first touch) a tip sliding on a surface at 0.1 m/s does
not stay in contact: the friction rows of the soft contact, which damp the sliding velocity,
push the surfaces apart through the friction cone, and the tip hops at about 70 Hz between
no contact and twice the pressing force (reproduced by a point mass on three slide joints,
with any friction coefficient >= 0.01, pyramidal or elliptic cones).
"""

TOOL_TIP_PRIORITY = 1
"""MuJoCo ``priority`` of the tool-tip geom: above the default 0 of every scene geom, so the
tip's ``solimp``, ``solref`` and ``friction`` govern its contacts (equal priorities would
average ``solimp`` with the other geom's and bring the hopping back)."""

ARM_CONTYPE = 2
"""MuJoCo ``contype`` of every arm geom."""

ARM_CONAFFINITY = 1
"""MuJoCo ``conaffinity`` of every arm geom (arms never collide with arms)."""

MJCF_COMPILER = (
    '<compiler angle="radian" eulerseq="XYZ" autolimits="true" inertiafromgeom="false"/>'
)
"""MJCF compiler settings; ``XYZ`` (fixed axes) makes ``euler`` equal URDF ``rpy``."""

CELL_BODY = "cell"
"""Name of the MJCF root body (at World, no mass) holding the bases of a cell."""

TIMESTEP = 0.0005
"""MuJoCo integration step [s]."""

GRAVITY: Vec3 = (0.0, 0.0, -9.81)
"""Gravity in World [m/s^2]."""


def cylinder_inertia(mass: float, radius: float, length: float, axis: int) -> Inertia6:
    """Inertia of a uniform solid cylinder about its centre of mass.

    Args:
        mass: Mass [kg].
        radius: Radius [m].
        length: Length [m].
        axis: Index (0, 1, 2 for x, y, z) of the link-frame axis the cylinder
            is aligned with.

    Returns:
        ``(ixx, iyy, izz, ixy, ixz, iyz)`` [kg m^2] in the link frame.
    """
    transverse = mass * (3.0 * radius**2 + length**2) / 12.0
    axial = mass * radius**2 / 2.0
    diag = [transverse, transverse, transverse]
    diag[axis] = axial
    return (diag[0], diag[1], diag[2], 0.0, 0.0, 0.0)


def box_inertia(mass: float, size: Vec3) -> Inertia6:
    """Inertia of a uniform solid box about its centre of mass.

    Args:
        mass: Mass [kg].
        size: Full edge lengths along the link-frame x, y, z axes [m].

    Returns:
        ``(ixx, iyy, izz, ixy, ixz, iyz)`` [kg m^2] in the link frame.
    """
    sx, sy, sz = size
    return (
        mass * (sy**2 + sz**2) / 12.0,
        mass * (sx**2 + sz**2) / 12.0,
        mass * (sx**2 + sy**2) / 12.0,
        0.0,
        0.0,
        0.0,
    )


# ---------------------------------------------------------------------------
# Data model.
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Inertial:
    """Rigid-body inertia of a link.

    Attributes:
        mass: Mass [kg].
        com: Centre of mass in the link frame [m].
        inertia: ``(ixx, iyy, izz, ixy, ixz, iyz)`` about the centre of mass,
            in the link-frame axes [kg m^2].
    """

    mass: float
    com: Vec3
    inertia: Inertia6


@dataclass(frozen=True)
class Capsule:
    """Capsule (MJCF) / cylinder (URDF) between two points of a link frame.

    Attributes:
        start: First end point in the link frame [m].
        end: Second end point in the link frame [m].
        radius: Radius [m].
    """

    start: Vec3
    end: Vec3
    radius: float


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in a link frame.

    Attributes:
        center: Centre in the link frame [m].
        half: Half edge lengths along the link-frame axes [m].
    """

    center: Vec3
    half: Vec3


Geom = Capsule | Box


@dataclass(frozen=True)
class JointSpec:
    """One revolute joint with its modified DH parameters and its child link.

    Attributes:
        a: Modified DH ``a_{i-1}``, along the previous link x [m].
        d: Modified DH ``d_i``, along this joint's z [m].
        alpha: Modified DH ``alpha_{i-1}``, about the previous link x [rad].
        lower: Lower position limit [rad].
        upper: Upper position limit [rad].
        velocity: Velocity limit [rad/s].
        effort: Torque limit [N m].
        damping: Viscous joint damping [N m s/rad].
        armature: Reflected rotor inertia (MJCF only) [kg m^2].
        inertial: Inertia of the child link, in the child link frame.
        radius: Radius of the child link's geometry [m].
        housing: z range ``(z0, z1)`` in the child link frame of the capsule
            that encloses the joint drive [m].
    """

    a: float
    d: float
    alpha: float
    lower: float
    upper: float
    velocity: float
    effort: float
    damping: float
    armature: float
    inertial: Inertial
    radius: float
    housing: tuple[float, float]


@dataclass(frozen=True)
class ArmSpec:
    """A serial arm with a fixed base and a spherical or offset wrist.

    Attributes:
        name: Model name.
        joints: The revolute joints, base to tip.
        flange: Distance from the last joint frame to the flange along its z
            [m].
        base_inertial: Inertia of the base link, in the base frame.
        base_box: Pedestal geometry of the base, in the base frame.
        rgba: Colour of the links.
    """

    name: str
    joints: tuple[JointSpec, ...]
    flange: float
    base_inertial: Inertial
    base_box: Box
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class Mount:
    """Placement of one arm base in World.

    Attributes:
        prefix: Prefix of every name of this arm (e.g. ``"left_"``).
        xyz: Base position in World [m].
        rpy: Base orientation in World, URDF roll-pitch-yaw [rad].
    """

    prefix: str
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RobotSpec:
    """A model file pair: one or more copies of an arm.

    Attributes:
        name: File stem and model name.
        arm: The arm that is instantiated at every mount.
        mounts: Where the arms are; a single mount with an empty prefix and
            ``cell=False`` gives a single-arm model whose URDF root is
            ``base``.
        cell: True for a multi-arm cell whose URDF root link is ``world``.
    """

    name: str
    arm: ArmSpec
    mounts: tuple[Mount, ...]
    cell: bool


# ---------------------------------------------------------------------------
# Robot tables.
# ---------------------------------------------------------------------------

HALF_PI = math.pi / 2.0


def _deg(value: float) -> float:
    """Convert [deg] to [rad]."""
    return math.radians(value)


# PUMA 560, modified DH after Craig with the Armstrong, Khatib and Burdick
# (1986) lengths; masses, centres of mass and principal inertias after the
# same paper, expressed in Craig's link frames. Link 1 was not weighed there:
# its mass is an estimate and its transverse inertias are chosen so that the
# tensor is physically valid; link 3's Izz is lowered from 0.086 to 0.075 so
# that the published values satisfy the triangle inequality.
PUMA560 = ArmSpec(
    name="puma560",
    joints=(
        JointSpec(
            a=0.0, d=0.0, alpha=0.0,
            lower=_deg(-160.0), upper=_deg(160.0), velocity=2.5, effort=97.6,
            damping=0.5, armature=0.1,
            inertial=Inertial(13.0, (0.0, 0.0, -0.08), (0.25, 0.25, 0.35, 0.0, 0.0, 0.0)),
            radius=0.09, housing=(-0.2, 0.0),
        ),
        JointSpec(
            a=0.0, d=0.0, alpha=-HALF_PI,
            lower=_deg(-225.0), upper=_deg(45.0), velocity=2.5, effort=186.4,
            damping=0.5, armature=0.1,
            inertial=Inertial(17.4, (0.068, 0.006, -0.016), (0.13, 0.524, 0.539, 0.0, 0.0, 0.0)),
            radius=0.08, housing=(-0.1, 0.15005),
        ),
        JointSpec(
            a=0.4318, d=0.15005, alpha=0.0,
            lower=_deg(-45.0), upper=_deg(225.0), velocity=2.5, effort=89.4,
            damping=0.5, armature=0.1,
            inertial=Inertial(4.8, (0.0, 0.07, 0.014), (0.066, 0.0125, 0.075, 0.0, 0.0, 0.0)),
            radius=0.06, housing=(-0.07, 0.07),
        ),
        JointSpec(
            a=0.0203, d=0.4318, alpha=-HALF_PI,
            lower=_deg(-110.0), upper=_deg(170.0), velocity=4.0, effort=24.2,
            damping=0.5, armature=0.02,
            inertial=Inertial(0.82, (0.0, 0.0, -0.019), (1.8e-3, 1.8e-3, 1.3e-3, 0.0, 0.0, 0.0)),
            radius=0.045, housing=(-0.12, -0.03),
        ),
        JointSpec(
            a=0.0, d=0.0, alpha=HALF_PI,
            lower=_deg(-100.0), upper=_deg(100.0), velocity=4.0, effort=20.1,
            damping=0.5, armature=0.02,
            inertial=Inertial(0.34, (0.0, 0.0, 0.0), (0.3e-3, 0.3e-3, 0.4e-3, 0.0, 0.0, 0.0)),
            radius=0.04, housing=(-0.04, 0.04),
        ),
        JointSpec(
            a=0.0, d=0.0, alpha=-HALF_PI,
            lower=_deg(-266.0), upper=_deg(266.0), velocity=4.0, effort=21.3,
            damping=0.5, armature=0.02,
            inertial=Inertial(0.09, (0.0, 0.0, 0.032), (0.15e-3, 0.15e-3, 0.04e-3, 0.0, 0.0, 0.0)),
            radius=0.035, housing=(0.0, 0.02),
        ),
    ),
    flange=0.0563,
    base_inertial=Inertial(
        25.0, (0.0, 0.0, -0.4604), box_inertia(25.0, (0.2, 0.2, 0.4))
    ),
    base_box=Box(center=(0.0, 0.0, -0.4604), half=(0.1, 0.1, 0.2)),
    rgba=(0.75, 0.75, 0.78, 1.0),
)


def _panda_joint(
    a: float,
    d: float,
    alpha: float,
    limits: tuple[float, float],
    big: bool,
    mass: float,
    com: Vec3,
    cylinder: tuple[float, float, int],
    housing: tuple[float, float],
) -> JointSpec:
    """Build one Panda joint.

    Args:
        a: Modified DH ``a_{i-1}`` [m].
        d: Modified DH ``d_i`` [m].
        alpha: Modified DH ``alpha_{i-1}`` [rad].
        limits: ``(lower, upper)`` position limits [rad].
        big: True for joints 1-4 (87 N m, 2.175 rad/s), False for joints 5-7
            (12 N m, 2.61 rad/s).
        mass: Link mass [kg].
        com: Link centre of mass in the link frame [m].
        cylinder: ``(radius, length, axis)`` of the uniform cylinder whose
            inertia stands for the link's [m, m, -].
        housing: z range of the drive capsule in the link frame [m].

    Returns:
        The joint specification.
    """
    radius, length, axis = cylinder
    return JointSpec(
        a=a, d=d, alpha=alpha, lower=limits[0], upper=limits[1],
        velocity=2.175 if big else 2.61, effort=87.0 if big else 12.0,
        damping=0.5, armature=0.1 if big else 0.02,
        inertial=Inertial(mass, com, cylinder_inertia(mass, radius, length, axis)),
        radius=0.06 if big else 0.05, housing=housing,
    )


# Franka Emika Panda, Franka's published modified DH table and limits. Link
# masses and centres of mass are the identified values of Gaz et al. (2019);
# inertias are those of uniform cylinders sized to the links (always valid).
PANDA = ArmSpec(
    name="panda",
    joints=(
        _panda_joint(0.0, 0.333, 0.0, (-2.8973, 2.8973), True,
                     4.970684, (0.003875, 0.002081, -0.04762), (0.06, 0.25, 2), (-0.19, 0.0)),
        _panda_joint(0.0, 0.0, -HALF_PI, (-1.7628, 1.7628), True,
                     0.646926, (-0.003141, -0.02872, 0.003495), (0.06, 0.15, 1), (-0.06, 0.06)),
        _panda_joint(0.0, 0.316, HALF_PI, (-2.8973, 2.8973), True,
                     3.228604, (0.027518, 0.039252, -0.066502), (0.06, 0.25, 2), (-0.12, 0.0)),
        _panda_joint(0.0825, 0.0, HALF_PI, (-3.0718, -0.0698), True,
                     3.587895, (-0.05317, 0.104419, 0.027454), (0.06, 0.25, 1), (-0.06, 0.06)),
        _panda_joint(-0.0825, 0.384, -HALF_PI, (-2.8973, 2.8973), False,
                     1.225946, (-0.011953, 0.041065, -0.038437), (0.05, 0.3, 2), (-0.12, 0.0)),
        _panda_joint(0.0, 0.0, HALF_PI, (-0.0175, 3.7525), False,
                     1.666555, (0.060149, -0.014117, -0.010517), (0.05, 0.15, 2), (-0.05, 0.05)),
        _panda_joint(0.088, 0.0, HALF_PI, (-2.8973, 2.8973), False,
                     0.735522, (0.010517, -0.004252, 0.061597), (0.05, 0.1, 2), (-0.03, 0.03)),
    ),
    flange=0.107,
    base_inertial=Inertial(
        0.629769, (-0.041018, -0.00014, 0.049974), box_inertia(0.629769, (0.2, 0.16, 0.14))
    ),
    base_box=Box(center=(-0.03, 0.0, 0.07), half=(0.1, 0.08, 0.07)),
    rgba=(0.95, 0.95, 0.95, 1.0),
)

TOOL_INERTIAL = Inertial(
    TOOL_MASS, TOOL_COM, cylinder_inertia(TOOL_MASS, TOOL_RADIUS, 2.0 * TOOL_COM[2], 2)
)
"""Inertia of the tool outboard of the sensor, in the sensor frame S."""


def cell(name: str, arm: ArmSpec, mounts: Sequence[Mount]) -> RobotSpec:
    """Describe a cell of several copies of one arm on separate fixed bases.

    Args:
        name: File stem and model name.
        arm: The arm instantiated at every mount.
        mounts: Prefix and World placement of every arm base.

    Returns:
        The robot specification.
    """
    return RobotSpec(name=name, arm=arm, mounts=tuple(mounts), cell=True)


ROBOTS: dict[str, RobotSpec] = {
    spec.name: spec
    for spec in (
        RobotSpec("puma560", PUMA560, (Mount(""),), cell=False),
        RobotSpec("panda", PANDA, (Mount(""),), cell=False),
        cell(
            "dual_panda",
            PANDA,
            (Mount("left_", (0.0, 0.45, 0.0)), Mount("right_", (0.0, -0.45, 0.0))),
        ),
        cell(
            "quad_panda",
            PANDA,
            (
                Mount("a_", (0.0, 0.45, 0.0)),
                Mount("b_", (0.0, -0.45, 0.0)),
                Mount("c_", (1.6, 0.45, 0.0), (0.0, 0.0, math.pi)),
                Mount("d_", (1.6, -0.45, 0.0), (0.0, 0.0, math.pi)),
            ),
        ),
    )
}
"""All generated models, by file stem."""

FRAME_KINDS = ("wrist", "flange", "ft_sensor", "tool_tip", "camera")
"""Named frames of every arm besides its base and moving links."""


# ---------------------------------------------------------------------------
# Derived geometry.
# ---------------------------------------------------------------------------


def _sin_cos(angle: float) -> tuple[float, float]:
    """Sine and cosine, exact for multiples of pi/2.

    Args:
        angle: Angle [rad].

    Returns:
        ``(sin(angle), cos(angle))``.
    """
    quarter = round(angle / HALF_PI)
    if abs(angle - quarter * HALF_PI) < 1e-12:
        return ((0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0))[quarter % 4]
    return math.sin(angle), math.cos(angle)


def dh_origin(joint: JointSpec) -> tuple[Vec3, Vec3]:
    """Pose of a joint frame in its parent link frame at zero joint angle.

    Args:
        joint: The joint.

    Returns:
        ``(xyz, rpy)``: position [m] and URDF roll-pitch-yaw [rad] of
        ``RotX(alpha) TransX(a) TransZ(d)``.
    """
    s, c = _sin_cos(joint.alpha)
    xyz = (joint.a + 0.0, -s * joint.d + 0.0, c * joint.d + 0.0)
    return xyz, (joint.alpha, 0.0, 0.0)


def named_frame_offsets(arm: ArmSpec) -> dict[str, Vec3]:
    """Position of the named tip frames in the last link frame.

    All of them have the orientation of the last link frame.

    Args:
        arm: The arm.

    Returns:
        Map from frame kind (see ``FRAME_KINDS``) to its position in the last
        link frame [m].
    """
    sensor = arm.flange + SENSOR_THICKNESS
    return {
        "wrist": (0.0, 0.0, 0.0),
        "flange": (0.0, 0.0, arm.flange),
        "ft_sensor": (0.0, 0.0, sensor),
        "tool_tip": (0.0, 0.0, sensor + TOOL_TIP_LENGTH),
        "camera": (CAMERA_OFFSET_X, 0.0, arm.flange),
    }


def _norm(v: Vec3) -> float:
    """Euclidean norm of a 3-vector."""
    return math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)


def link_geoms(arm: ArmSpec, index: int) -> list[Geom]:
    """Collision/visual geometry of moving link ``index`` (0-based).

    A capsule encloses the joint drive along the link z axis; one or two
    thinner capsules follow the DH offsets (first along ``d`` of the next
    joint, then along ``a``) to the next joint frame, or to the flange for
    the last link.

    Args:
        arm: The arm.
        index: 0-based index of the moving link.

    Returns:
        Geometry in the link frame.
    """
    joint = arm.joints[index]
    geoms: list[Geom] = [
        Capsule((0.0, 0.0, joint.housing[0]), (0.0, 0.0, joint.housing[1]), joint.radius)
    ]
    if index + 1 < len(arm.joints):
        nxt = arm.joints[index + 1]
        s, c = _sin_cos(nxt.alpha)
        corner = (0.0, -s * nxt.d + 0.0, c * nxt.d + 0.0)
        end = dh_origin(nxt)[0]
        points = [(0.0, 0.0, 0.0), corner, end]
    else:
        points = [(0.0, 0.0, 0.0), (0.0, 0.0, arm.flange)]
    for start, stop in itertools.pairwise(points):
        delta = (stop[0] - start[0], stop[1] - start[1], stop[2] - start[2])
        if _norm(delta) > 1e-9:
            geoms.append(Capsule(start, stop, 0.8 * joint.radius))
    return geoms


def sensor_geom(arm: ArmSpec) -> Box:
    """Force/torque sensor body between flange and S, in the last link frame."""
    half = 0.5 * SENSOR_THICKNESS
    return Box((0.0, 0.0, arm.flange + half), (0.035, 0.035, half))


CAMERA_BOX = Box((0.0, 0.0, -0.01), (0.015, 0.02, 0.01))
"""Camera housing in the lens frame L (behind the lens)."""

TOOL_GEOMS: tuple[Geom, ...] = (
    Capsule((0.0, 0.0, TOOL_RADIUS), (0.0, 0.0, 2.0 * TOOL_COM[2] - TOOL_RADIUS), TOOL_RADIUS),
    Capsule(
        (0.0, 0.0, 2.0 * TOOL_COM[2]),
        (0.0, 0.0, TOOL_TIP_LENGTH - TOOL_TIP_RADIUS),
        TOOL_TIP_RADIUS,
    ),
)
"""Tool geometry in the sensor frame S: the body (S to ``2 TOOL_COM z``, the cylinder of
:data:`TOOL_INERTIAL`, caps included) and the tip, whose end sphere ends at the tool tip;
only the tip reaches the tool tip. The last geom is the tip (:data:`TOOL_TIP_SOLIMP`)."""


# ---------------------------------------------------------------------------
# Text output.
# ---------------------------------------------------------------------------


def fmt(value: float) -> str:
    """Format a float at full precision (``repr``), without negative zero."""
    return repr(float(value) + 0.0)


def fmts(values: Sequence[float]) -> str:
    """Format floats separated by spaces."""
    return " ".join(fmt(v) for v in values)


def _add(u: Vec3, v: Vec3) -> Vec3:
    """Sum of two 3-vectors."""
    return (u[0] + v[0], u[1] + v[1], u[2] + v[2])


def _capsule_pose(capsule: Capsule) -> tuple[Vec3, Vec3, float]:
    """URDF cylinder pose of a capsule segment.

    Args:
        capsule: The segment.

    Returns:
        ``(xyz, rpy, length)``: centre [m], roll-pitch-yaw turning z onto the
        segment [rad], length [m].
    """
    delta = (
        capsule.end[0] - capsule.start[0],
        capsule.end[1] - capsule.start[1],
        capsule.end[2] - capsule.start[2],
    )
    length = _norm(delta)
    ux, uy, uz = (delta[0] / length, delta[1] / length, delta[2] / length)
    # Ry(pitch) Rx(roll) z = (cos(roll) sin(pitch), -sin(roll), cos(roll) cos(pitch)).
    roll = math.atan2(-uy, math.hypot(ux, uz))
    pitch = math.atan2(ux, uz)
    center = (
        0.5 * (capsule.start[0] + capsule.end[0]),
        0.5 * (capsule.start[1] + capsule.end[1]),
        0.5 * (capsule.start[2] + capsule.end[2]),
    )
    return center, (roll, pitch, 0.0), length


class _Writer:
    """Indented line accumulator."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.depth = 0

    def line(self, text: str) -> None:
        """Append one line at the current depth."""
        self.lines.append("  " * self.depth + text)

    def open(self, text: str) -> None:
        """Append an opening tag and indent."""
        self.line(text)
        self.depth += 1

    def close(self, text: str) -> None:
        """Dedent and append a closing tag."""
        self.depth -= 1
        self.line(text)

    def text(self) -> str:
        """The document."""
        return "\n".join(self.lines) + "\n"


# ----------------------------------- URDF ----------------------------------


def _urdf_inertial(w: _Writer, inertial: Inertial) -> None:
    ixx, iyy, izz, ixy, ixz, iyz = inertial.inertia
    w.open("<inertial>")
    w.line(f'<origin xyz="{fmts(inertial.com)}" rpy="0.0 0.0 0.0"/>')
    w.line(f'<mass value="{fmt(inertial.mass)}"/>')
    w.line(
        f'<inertia ixx="{fmt(ixx)}" ixy="{fmt(ixy)}" ixz="{fmt(ixz)}" '
        f'iyy="{fmt(iyy)}" iyz="{fmt(iyz)}" izz="{fmt(izz)}"/>'
    )
    w.close("</inertial>")


def _urdf_geoms(w: _Writer, geoms: Sequence[Geom], material: str) -> None:
    for tag in ("visual", "collision"):
        for geom in geoms:
            w.open(f"<{tag}>")
            if isinstance(geom, Capsule):
                xyz, rpy, length = _capsule_pose(geom)
                w.line(f'<origin xyz="{fmts(xyz)}" rpy="{fmts(rpy)}"/>')
                shape = f'<cylinder radius="{fmt(geom.radius)}" length="{fmt(length)}"/>'
            else:
                w.line(f'<origin xyz="{fmts(geom.center)}" rpy="0.0 0.0 0.0"/>')
                shape = f'<box size="{fmts([2.0 * h for h in geom.half])}"/>'
            w.open("<geometry>")
            w.line(shape)
            w.close("</geometry>")
            if tag == "visual":
                w.line(f'<material name="{material}"/>')
            w.close(f"</{tag}>")


def _urdf_fixed(w: _Writer, name: str, parent: str, child: str, xyz: Vec3, rpy: Vec3) -> None:
    w.open(f'<joint name="{name}" type="fixed">')
    w.line(f'<parent link="{parent}"/>')
    w.line(f'<child link="{child}"/>')
    w.line(f'<origin xyz="{fmts(xyz)}" rpy="{fmts(rpy)}"/>')
    w.close("</joint>")


def _urdf_arm(w: _Writer, arm: ArmSpec, prefix: str) -> None:
    """Write the links and joints of one arm, from ``{prefix}base`` on."""
    material = f"{arm.name}_link"
    zero: Vec3 = (0.0, 0.0, 0.0)
    w.open(f'<link name="{prefix}base">')
    _urdf_inertial(w, arm.base_inertial)
    _urdf_geoms(w, [arm.base_box], material)
    w.close("</link>")
    parent = f"{prefix}base"
    for i, joint in enumerate(arm.joints, start=1):
        link = f"{prefix}link{i}"
        xyz, rpy = dh_origin(joint)
        w.open(f'<joint name="{prefix}joint{i}" type="revolute">')
        w.line(f'<parent link="{parent}"/>')
        w.line(f'<child link="{link}"/>')
        w.line(f'<origin xyz="{fmts(xyz)}" rpy="{fmts(rpy)}"/>')
        w.line('<axis xyz="0.0 0.0 1.0"/>')
        w.line(
            f'<limit lower="{fmt(joint.lower)}" upper="{fmt(joint.upper)}" '
            f'velocity="{fmt(joint.velocity)}" effort="{fmt(joint.effort)}"/>'
        )
        w.line(f'<dynamics damping="{fmt(joint.damping)}" friction="0.0"/>')
        w.close("</joint>")
        w.open(f'<link name="{link}">')
        _urdf_inertial(w, joint.inertial)
        _urdf_geoms(w, link_geoms(arm, i - 1), material)
        w.close("</link>")
        parent = link
    last = parent
    offsets = named_frame_offsets(arm)
    _urdf_fixed(w, f"{prefix}wrist_joint", last, f"{prefix}wrist", offsets["wrist"], zero)
    w.line(f'<link name="{prefix}wrist"/>')
    _urdf_fixed(w, f"{prefix}flange_joint", last, f"{prefix}flange", offsets["flange"], zero)
    w.open(f'<link name="{prefix}flange">')
    sensor = sensor_geom(arm)
    _urdf_geoms(
        w,
        [Box((0.0, 0.0, sensor.center[2] - arm.flange), sensor.half)],
        material,
    )
    w.close("</link>")
    _urdf_fixed(
        w,
        f"{prefix}ft_sensor_joint",
        f"{prefix}flange",
        f"{prefix}ft_sensor",
        (0.0, 0.0, SENSOR_THICKNESS),
        zero,
    )
    w.open(f'<link name="{prefix}ft_sensor">')
    _urdf_inertial(w, TOOL_INERTIAL)
    _urdf_geoms(w, TOOL_GEOMS, material)
    w.close("</link>")
    _urdf_fixed(
        w,
        f"{prefix}tool_tip_joint",
        f"{prefix}ft_sensor",
        f"{prefix}tool_tip",
        (0.0, 0.0, TOOL_TIP_LENGTH),
        zero,
    )
    w.line(f'<link name="{prefix}tool_tip"/>')
    _urdf_fixed(w, f"{prefix}camera_joint", last, f"{prefix}camera", offsets["camera"], zero)
    w.open(f'<link name="{prefix}camera">')
    _urdf_geoms(w, [CAMERA_BOX], material)
    w.close("</link>")


def urdf_text(spec: RobotSpec) -> str:
    """URDF document of a robot.

    Args:
        spec: The robot.

    Returns:
        The URDF text.
    """
    w = _Writer()
    w.line('<?xml version="1.0"?>')
    w.line("<!-- Generated by models/generate.py from its tables; do not edit. -->")
    w.open(f'<robot name="{spec.name}">')
    rgba = fmts(spec.arm.rgba)
    w.open(f'<material name="{spec.arm.name}_link">')
    w.line(f'<color rgba="{rgba}"/>')
    w.close("</material>")
    if spec.cell:
        w.line('<link name="world"/>')
        for mount in spec.mounts:
            _urdf_fixed(
                w, f"{mount.prefix}base_joint", "world", f"{mount.prefix}base", mount.xyz, mount.rpy
            )
            _urdf_arm(w, spec.arm, mount.prefix)
    else:
        (mount,) = spec.mounts
        _urdf_arm(w, spec.arm, mount.prefix)
    w.close("</robot>")
    return w.text()


# ----------------------------------- MJCF ----------------------------------


def _mjcf_inertial(w: _Writer, inertial: Inertial) -> None:
    w.line(
        f'<inertial pos="{fmts(inertial.com)}" mass="{fmt(inertial.mass)}" '
        f'fullinertia="{fmts(inertial.inertia)}"/>'
    )


def _mjcf_geoms(
    w: _Writer,
    geoms: Sequence[Geom],
    name: str,
    rgba: str,
    offset: Vec3,
    extra: dict[int, str] | None = None,
) -> None:
    """Write geoms ``{name}_geom{k}``; ``extra`` maps an index ``k`` to more attributes."""
    for k, geom in enumerate(geoms):
        contact = f'contype="{ARM_CONTYPE}" conaffinity="{ARM_CONAFFINITY}"'
        if extra and k in extra:
            contact += f" {extra[k]}"
        if isinstance(geom, Capsule):
            fromto = fmts(_add(geom.start, offset) + _add(geom.end, offset))
            shape = f'type="capsule" fromto="{fromto}" size="{fmt(geom.radius)}"'
        else:
            shape = (
                f'type="box" pos="{fmts(_add(geom.center, offset))}" size="{fmts(geom.half)}"'
            )
        w.line(f'<geom name="{name}_geom{k}" {shape} {contact} rgba="{rgba}"/>')


def _mjcf_site(w: _Writer, name: str, pos: Vec3) -> None:
    w.line(f'<site name="{name}" pos="{fmts(pos)}" euler="0.0 0.0 0.0" size="0.005"/>')


def _mjcf_arm(w: _Writer, arm: ArmSpec, mount: Mount) -> None:
    """Write the body tree of one arm, from ``{prefix}base`` on."""
    p = mount.prefix
    rgba = fmts(arm.rgba)
    w.open(f'<body name="{p}base" pos="{fmts(mount.xyz)}" euler="{fmts(mount.rpy)}">')
    _mjcf_inertial(w, arm.base_inertial)
    _mjcf_geoms(w, [arm.base_box], f"{p}base", rgba, (0.0, 0.0, 0.0))
    for i, joint in enumerate(arm.joints, start=1):
        xyz, rpy = dh_origin(joint)
        w.open(f'<body name="{p}link{i}" pos="{fmts(xyz)}" euler="{fmts(rpy)}">')
        _mjcf_inertial(w, joint.inertial)
        w.line(
            f'<joint name="{p}joint{i}" type="hinge" pos="0.0 0.0 0.0" axis="0.0 0.0 1.0" '
            f'range="{fmt(joint.lower)} {fmt(joint.upper)}" damping="{fmt(joint.damping)}" '
            f'armature="{fmt(joint.armature)}" '
            f'actuatorfrcrange="{fmt(-joint.effort)} {fmt(joint.effort)}"/>'
        )
        _mjcf_geoms(w, link_geoms(arm, i - 1), f"{p}link{i}", rgba, (0.0, 0.0, 0.0))
    offsets = named_frame_offsets(arm)
    for kind in ("wrist", "flange", "camera"):
        _mjcf_site(w, f"{p}{kind}", offsets[kind])
    w.line(
        f'<camera name="{p}camera" pos="{fmts(offsets["camera"])}" '
        f'euler="{fmts((math.pi, 0.0, 0.0))}" fovy="{fmt(CAMERA_FOVY)}"/>'
    )
    _mjcf_geoms(w, [sensor_geom(arm)], f"{p}ft_sensor", rgba, (0.0, 0.0, 0.0))
    _mjcf_geoms(w, [CAMERA_BOX], f"{p}camera", rgba, offsets["camera"])
    w.open(f'<body name="{p}tool" pos="{fmts(offsets["ft_sensor"])}" euler="0.0 0.0 0.0">')
    _mjcf_inertial(w, TOOL_INERTIAL)
    _mjcf_site(w, f"{p}ft_sensor", (0.0, 0.0, 0.0))
    _mjcf_site(w, f"{p}tool_tip", (0.0, 0.0, TOOL_TIP_LENGTH))
    tip = f'solimp="{fmts(TOOL_TIP_SOLIMP)}" priority="{TOOL_TIP_PRIORITY}"'
    _mjcf_geoms(w, TOOL_GEOMS, f"{p}tool", rgba, (0.0, 0.0, 0.0), {len(TOOL_GEOMS) - 1: tip})
    w.close("</body>")
    for _ in arm.joints:
        w.close("</body>")
    w.close("</body>")


def mjcf_text(spec: RobotSpec) -> str:
    """MJCF document of a robot.

    Args:
        spec: The robot.

    Returns:
        The MJCF text.
    """
    w = _Writer()
    w.line("<!-- Generated by models/generate.py from its tables; do not edit. -->")
    w.open(f'<mujoco model="{spec.name}">')
    w.line(MJCF_COMPILER)
    w.line(
        f'<option timestep="{fmt(TIMESTEP)}" integrator="implicitfast" '
        f'gravity="{fmts(GRAVITY)}"/>'
    )
    w.open("<worldbody>")
    if spec.cell:
        # One jointless, massless root body holds every base: Pinocchio's MJCF
        # parser (4.1) reads only the first body under <worldbody> and drops
        # that body's placement. It is the MJCF counterpart of the URDF link
        # "world" (a MuJoCo body cannot take that name).
        w.open(f'<body name="{CELL_BODY}" pos="0.0 0.0 0.0" euler="0.0 0.0 0.0">')
        w.line('<inertial pos="0.0 0.0 0.0" mass="0.0" diaginertia="0.0 0.0 0.0"/>')
    for mount in spec.mounts:
        _mjcf_arm(w, spec.arm, mount)
    if spec.cell:
        w.close("</body>")
    w.close("</worldbody>")
    w.open("<actuator>")
    for mount in spec.mounts:
        for i, joint in enumerate(spec.arm.joints, start=1):
            name = f"{mount.prefix}joint{i}"
            w.line(
                f'<motor name="{name}" joint="{name}" '
                f'ctrlrange="{fmt(-joint.effort)} {fmt(joint.effort)}" gear="1"/>'
            )
    w.close("</actuator>")
    w.open("<sensor>")
    for mount in spec.mounts:
        p = mount.prefix
        w.line(f'<force name="{p}ft_force" site="{p}ft_sensor"/>')
        w.line(f'<torque name="{p}ft_torque" site="{p}ft_sensor"/>')
    w.close("</sensor>")
    w.close("</mujoco>")
    return w.text()


# ---------------------------------------------------------------------------
# Entry point.
# ---------------------------------------------------------------------------


def generated_files() -> dict[str, str]:
    """Every generated file.

    Returns:
        Map from file name to its text.
    """
    files: dict[str, str] = {}
    for name, spec in ROBOTS.items():
        files[f"{name}.urdf"] = urdf_text(spec)
        files[f"{name}.xml"] = mjcf_text(spec)
    return files


def main(argv: Sequence[str] | None = None) -> int:
    """Write all model files.

    Args:
        argv: Command-line arguments without the program name (default:
            ``sys.argv[1:]``).

    Returns:
        Process exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        help="output folder (default: qprate/data/models of this checkout)",
    )
    args = parser.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    for name, text in generated_files().items():
        (out / name).write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
