"""The plant of a user's robot file: a URDF through MuJoCo's own URDF import, or an MJCF, made servo-ready.

What is kept from the file and what is added is stated in ``docs/plant.md``. In short, for a
URDF file (:func:`urdf_spec`):

1. the file is read as XML and one link is added, ``tool``, fixed to the arm's last moving
   link at the Wrist frame; every other joint hanging from that link is re-hung from
   ``tool`` at the same pose, so that everything outboard of the Wrist (a hand, a flange
   frame) is the tool of the F/T sensor;
2. MuJoCo's URDF import reads the result (:meth:`mujoco.MjSpec.from_string`): links become
   bodies (static ones are not fused), revolute and prismatic joints hinges and slides with
   the file's ranges, continuous joints unlimited hinges, effort limits
   ``actuatorfrcrange``, damping and friction as given, inertials as given, the collision
   geometry (MuJoCo discards the visual one);
3. with :class:`mujoco.MjSpec`: the joints off the arm's chain are removed (their bodies
   are welded at the joint's zero, where Pinocchio locks them), mesh paths are resolved
   (:func:`find_file`) and meshes MuJoCo cannot read are replaced by primitives with one
   :class:`MeshFallbackWarning`, every geom collides with the scene but not with the arm,
   and each arm joint gets an armature and one torque motor whose control range is the
   file's effort limit; the ``tool`` body carries the sites ``wrist`` and ``ft_sensor`` at
   the Wrist (and ``mrf`` at the MRF when given) and the force and torque sensors
   ``ft_force`` / ``ft_torque``; timestep :data:`TIMESTEP`, implicit-fast integration.

An MJCF file (:func:`mjcf_spec`) is loaded as it is; only what the plant needs and the file
lacks is added: a torque motor on each arm joint that has no actuator (control range from
the joint's ``actuatorfrcrange``), the ``tool`` body with its sites and sensors at the
Wrist frame when the file has no ``tool`` body, and the ``mrf`` site when an MRF is given.

The plant's joints are found by the :class:`~qprate.Arm`'s joint names, so the Arm built
from the same file (Pinocchio) and the plant agree on the joint order by construction
(:meth:`~qprate.sim.plant.Plant.joint_index`).
"""

from __future__ import annotations

import functools
import importlib.metadata
import os
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import pinocchio as pin

from ..errors import PlantError
from .plant import Plant
from .scene import SceneItem, attach_items, compose_spec

if TYPE_CHECKING:
    from ..arm import Arm

#: Name of the body added at the Wrist; the F/T sensor measures the wrench on its subtree.
TOOL = "tool"
#: Name of the fixed URDF joint that carries :data:`TOOL`.
TOOL_JOINT = "tool_fixed_joint"
#: Sites added on :data:`TOOL` at the Wrist (the runner's ``wrist`` site and the F/T sensor frame S).
WRIST_SITES = ("wrist", "ft_sensor")
#: Site added on :data:`TOOL` at the MRF when one is given.
MRF_SITE = "mrf"
#: Physics timestep of a URDF plant [s] (that of the shipped models).
TIMESTEP = 0.0005
#: Armature of an arm joint of a URDF plant per unit of its effort limit [kg m^2 / (N m) = s^2]:
#: the motor's reflected inertia, which the servo gains of :meth:`~qprate.sim.plant.PIDGains.from_effort`
#: (``kd`` = effort [N m s/rad]) need for a stable loop at the physics rate (``kd h / armature`` = 0.5).
ARMATURE_PER_EFFORT = 1e-3
#: Collision bits of every robot geom: collide with scene geoms (``contype=3 conaffinity=3``), not with the arm.
CONTYPE, CONAFFINITY = 2, 1
#: Fallback capsule radius: 10 % of its length, clipped to this range [m].
CAPSULE_RADIUS = (0.02, 0.05)
#: Half size of the fallback box of a link without child offsets [m].
BOX_HALF_SIZE = 0.025
_MIN_OFFSET = 1e-3  # [m]: shorter child offsets get no capsule


class MeshFallbackWarning(UserWarning):
    """Mesh files of a robot file that MuJoCo cannot use were replaced by collision primitives."""


# ---------------------------------------------------------------------- files
def find_file(filename: str, folder: str | Path) -> Path | None:
    """The file a URDF (or scenario) names, or None when it cannot be found.

    Args:
        filename: ``package://PKG/rest``, ``file://path``, an absolute path, or a path
            relative to ``folder``.
        folder: the folder of the naming file.

    Returns:
        The existing file. A ``package://`` name is looked up under every root of ``PKG``
        (:func:`package_roots`), the first hit wins.
    """
    base = Path(folder)
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://"):].partition("/")
        for root in package_roots(package, base):
            candidate = root / rest
            if candidate.is_file():
                return candidate
        return None
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    candidate = Path(filename)
    if not candidate.is_absolute():
        candidate = base / candidate
    return candidate if candidate.is_file() else None


def package_roots(package: str, folder: str | Path) -> Iterator[Path]:
    """Folders that may be the ROS package ``package``, in search order.

    1. ``folder`` and its parents: one named ``package``, or one holding a folder ``package``;
    2. each entry of ``ROS_PACKAGE_PATH``: named ``package``, or holding ``package``;
    3. the folders named ``package`` among the files of the installed Python distribution of
       that name (e.g. ``example-robot-data``).
    """
    start = Path(folder).resolve()
    entries = [Path(e) for e in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if e]
    for d in (start, *start.parents, *entries):
        if d.name == package:
            yield d
        if (d / package).is_dir():
            yield d / package
    yield from _distribution_roots(package)


@functools.cache
def _distribution_roots(package: str) -> tuple[Path, ...]:
    """Every folder named ``package`` among the files of the installed distribution ``package``."""
    try:
        dist = importlib.metadata.distribution(package)
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return ()
    roots: dict[str, Path] = {}
    for f in dist.files or ():
        parts = Path(str(f)).parts
        if package in parts[:-1]:
            inside = Path(*parts[: parts.index(package) + 1])
            if str(inside) not in roots:
                roots[str(inside)] = Path(str(dist.locate_file(inside)))
    return tuple(root for root in roots.values() if root.is_dir())


def _mesh_problem(path: Path) -> str | None:
    """Why MuJoCo cannot read mesh file ``path`` (MuJoCo's first line), or None when it can."""
    probe = mujoco.MjSpec()
    probe.add_mesh(name="probe", file=str(path))
    try:
        probe.compile()
    except Exception as exc:  # MuJoCo raises ValueError with its own message
        return str(exc).splitlines()[0].removeprefix("Error: ")
    return None


# ---------------------------------------------------------------------- URDF
def _floats(text: str | None, n: int, what: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in (text or " ".join(["0"] * n)).split()])
    except ValueError as exc:
        raise PlantError(f"{what} must be {n} numbers; got {text!r}") from exc
    if values.shape != (n,):
        raise PlantError(f"{what} must be {n} numbers; got {text!r}")
    return values


def _set_origin(joint: ET.Element, pose: pin.SE3) -> None:
    origin = joint.find("origin")
    if origin is None:
        origin = ET.SubElement(joint, "origin")
    origin.set("xyz", " ".join(repr(float(v)) for v in pose.translation))
    origin.set("rpy", " ".join(repr(float(v)) for v in pin.rpy.matrixToRpy(pose.rotation)))


def _origin(joint: ET.Element, what: str) -> pin.SE3:
    origin = joint.find("origin")
    xyz = _floats(None if origin is None else origin.get("xyz"), 3, f"{what} origin xyz")
    rpy = _floats(None if origin is None else origin.get("rpy"), 3, f"{what} origin rpy")
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz)


def _with_tool_link(root: ET.Element, arm: Arm, path: Path) -> str:
    """The URDF text with the :data:`TOOL` link at the Wrist and the wrist link's other joints re-hung from it."""
    joints = {j.get("name"): j for j in root.findall("joint")}
    links = {link.get("name") for link in root.findall("link")}
    last = arm.joint_names[-1]
    if last not in joints or joints[last].find("child") is None:
        raise PlantError(f"robot file {str(path)!r} has no joint {last!r} with a child link (the arm's last joint)")
    for reserved, names in ((TOOL, links), (TOOL_JOINT, joints)):
        if reserved in names:
            raise PlantError(f"robot file {str(path)!r} already has an element named {reserved!r}, a name the plant "
                             "adds at the Wrist; rename it in the file")
    wrist_link = joints[last].find("child").get("link")  # type: ignore[union-attr]
    model = arm.model
    body = model.getFrameId(wrist_link) if model.existFrame(wrist_link) else None
    if body is None or model.frames[body].parentJoint != model.frames[arm.wrist_id].parentJoint or not (
            model.frames[body].placement.isIdentity(1e-12)):
        raise PlantError(f"the Arm's model of {str(path)!r} does not place link {wrist_link!r} at joint {last!r}; "
                         "build the Arm from the same URDF file")
    wrist = model.frames[arm.wrist_id].placement  # Wrist in the last link's frame
    for name, joint in joints.items():
        parent = joint.find("parent")
        if parent is not None and parent.get("link") == wrist_link and name != last:
            parent.set("link", TOOL)
            _set_origin(joint, wrist.actInv(_origin(joint, f"joint {name!r}")))
    ET.SubElement(root, "link", {"name": TOOL})
    tool_joint = ET.SubElement(root, "joint", {"name": TOOL_JOINT, "type": "fixed"})
    ET.SubElement(tool_joint, "parent", {"link": wrist_link})
    ET.SubElement(tool_joint, "child", {"link": TOOL})
    _set_origin(tool_joint, wrist)
    return ET.tostring(root, encoding="unicode")


def _replace_meshes(spec: mujoco.MjSpec, path: Path) -> None:
    """Resolve every mesh file; replace the meshes MuJoCo cannot use by primitives, with one warning."""
    bad: dict[str, str] = {}  # mesh name -> why it cannot be used
    for mesh in spec.meshes:
        found = find_file(mesh.file, path.parent)
        problem = "file not found" if found is None else _mesh_problem(found)
        if problem is not None and found is not None and "no decoder" in problem:
            problem = f"MuJoCo has no decoder for {found.suffix or 'extension-less'} files"
        if problem is None:
            mesh.file = str(found)
        else:
            bad[mesh.name] = problem
    if not bad:
        return
    by_reason: dict[str, list[str]] = {}
    for mesh in spec.meshes:
        if mesh.name in bad:
            by_reason.setdefault(bad[mesh.name], []).append(mesh.file)
    links: list[str] = []
    for geom in list(spec.geoms):
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH and geom.meshname in bad:
            if geom.parent.name not in links:
                links.append(geom.parent.name)
            spec.delete(geom)
    for name in bad:
        spec.delete(spec.mesh(name))
    for link in links:
        _add_primitives(spec.body(link))
    reasons = "; ".join(f"{reason}: {', '.join(files)}" for reason, files in by_reason.items())
    warnings.warn(
        f"robot file {str(path)!r}: MuJoCo cannot use {len(bad)} mesh file(s) ({reasons}); links "
        f"{', '.join(links)} get collision primitives instead (a capsule along each child joint offset, a box "
        "where there is none), see docs/plant.md, 'Mesh fallback'",
        MeshFallbackWarning,
        stacklevel=3,
    )


def _add_primitives(body: mujoco.MjsBody) -> None:
    """Capsules from the body's origin to each child body's origin, or one box at the origin."""
    offsets = [np.array(child.pos, dtype=float) for child in body.bodies]
    offsets = [p for p in offsets if np.linalg.norm(p) > _MIN_OFFSET]
    for p in offsets:
        radius = float(np.clip(0.1 * np.linalg.norm(p), *CAPSULE_RADIUS))
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0.0, 0.0, 0.0, *p], size=[radius, 0.0, 0.0])
    if not offsets:
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[BOX_HALF_SIZE] * 3)


def urdf_spec(path: str | Path, arm: Arm, *, wrist_T_mrf: pin.SE3 | None = None,
              armature: float | None = None) -> mujoco.MjSpec:
    """The servo-ready spec of a URDF file (see the module doc and ``docs/plant.md``), not compiled.

    Args:
        path: the URDF file.
        arm: the Arm built from the same file (its joints are the plant's servo joints, its
            Wrist frame the place of the ``tool`` body).
        wrist_T_mrf: ``Wrist_T_MRF`` [SE3, m] for the ``mrf`` site, or None for no such site.
        armature: armature of every arm joint [kg m^2]; None for :data:`ARMATURE_PER_EFFORT`
            times the joint's effort limit.

    Raises:
        PlantError: a missing or malformed file, a file MuJoCo's import rejects, an arm
            joint the file lacks or one without a positive effort limit, a reserved name
            (:data:`TOOL`, :data:`TOOL_JOINT`) taken, or a negative armature.

    Warns:
        MeshFallbackWarning: mesh files that MuJoCo cannot use (missing, or a format without
            a decoder such as ``.dae``) were replaced by primitives; the files are named.
    """
    p = Path(path)
    if not p.is_file():
        raise PlantError(f"robot file {str(p)!r} does not exist")
    if armature is not None and not (np.isfinite(armature) and armature >= 0.0):
        raise PlantError(f"armature must be finite and >= 0 [kg m^2]; got {armature!r}")
    try:
        root = ET.parse(p).getroot()
    except ET.ParseError as exc:
        raise PlantError(f"robot file {str(p)!r} is not valid XML: {exc}") from exc
    if root.tag != "robot":
        raise PlantError(f"robot file {str(p)!r} is not a URDF: its root element is <{root.tag}>, not <robot>")
    try:
        spec = mujoco.MjSpec.from_string(_with_tool_link(root, arm, p))
    except ValueError as exc:
        raise PlantError(f"MuJoCo's URDF import rejects {str(p)!r}: {exc}") from exc
    spec.compiler.fusestatic = False  # keep the tool body (and every link) as a body of its own
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    removed = {joint.name for joint in spec.joints if joint.name not in arm.joint_names}
    for eq in list(spec.equalities):  # mimic joints: MuJoCo's joint equalities
        if eq.type == mujoco.mjtEq.mjEQ_JOINT and {eq.name1, eq.name2} & removed:
            spec.delete(eq)
    for joint in list(spec.joints):
        if joint.name in removed:
            spec.delete(joint)  # weld the body at the joint's zero, as the Arm locks it at neutral
    missing = [name for name in arm.joint_names if spec.joint(name) is None]
    if missing:
        raise PlantError(f"robot file {str(p)!r} has no movable joints {missing} of arm {arm.name!r}")
    _replace_meshes(spec, p)
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = CONTYPE, CONAFFINITY
    for name in arm.joint_names:
        joint = spec.joint(name)
        effort = float(joint.actfrcrange[1])
        if joint.actfrclimited == mujoco.mjtLimited.mjLIMITED_FALSE or not effort > 0.0:
            raise PlantError(f"joint {name!r} of {str(p)!r} has no positive effort limit (<limit effort=...>); "
                             "the plant's motor needs one")
        joint.armature = ARMATURE_PER_EFFORT * effort if armature is None else float(armature)
        _add_motor(spec, name, effort)
    _add_tool_sites(spec.body(TOOL), wrist_T_mrf)
    _add_sensors(spec)
    return spec


# ---------------------------------------------------------------------- shared additions
def _add_motor(spec: mujoco.MjSpec, joint: str, effort: float) -> None:
    act = spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    act.set_to_motor()
    act.gear[0] = 1.0
    act.ctrlrange = [-effort, effort]
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE


def _quat(rotation: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation, dtype=float).ravel())
    return quat


def _add_site(body: mujoco.MjsBody, name: str, pose: pin.SE3) -> None:
    body.add_site(name=name, pos=np.array(pose.translation), quat=_quat(pose.rotation), size=[0.005, 0.005, 0.005])


def _add_tool_sites(tool: mujoco.MjsBody, wrist_T_mrf: pin.SE3 | None, existing: Sequence[str] = ()) -> None:
    for name in WRIST_SITES:
        if name not in existing:
            _add_site(tool, name, pin.SE3.Identity())
    if wrist_T_mrf is not None:
        _add_site(tool, MRF_SITE, wrist_T_mrf)


def _add_sensors(spec: mujoco.MjSpec) -> None:
    for kind, sensor_type in (("force", mujoco.mjtSensor.mjSENS_FORCE), ("torque", mujoco.mjtSensor.mjSENS_TORQUE)):
        spec.add_sensor(name=f"ft_{kind}", type=sensor_type, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_sensor")


# ---------------------------------------------------------------------- MJCF
def mjcf_spec(path: str | Path, arm: Arm, scene: Sequence[SceneItem] = (), *,
              wrist_T_mrf: pin.SE3 | None = None) -> mujoco.MjSpec:
    """The spec of an MJCF file composed with ``scene``, with the motors, tool body, sites and sensors it lacks.

    Args:
        path: the MJCF file.
        arm: the Arm built from the same file (joints matched by name).
        scene: scene items (:func:`~qprate.sim.scene.compose_spec`).
        wrist_T_mrf: ``Wrist_T_MRF`` [SE3, m] for an ``mrf`` site, or None.

    Raises:
        PlantError: an unreadable file, an arm joint the file lacks, an arm joint driven by
            an actuator that is no motor (the servos command torques), an arm joint without
            actuator nor ``actuatorfrcrange``, a Wrist frame that is neither a body nor a
            site of the file, or an ``ft_sensor`` site off a ``tool`` body.
    """
    spec = compose_spec(path, scene)
    first = _compile(spec, path)
    for name in arm.joint_names:
        jid = mujoco.mj_name2id(first, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:
            raise PlantError(f"MJCF file {str(path)!r} has no joint {name!r} of arm {arm.name!r}")
        drives = [a for a in range(first.nu) if int(first.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT)
                  and int(first.actuator_trnid[a, 0]) == jid]
        for a in drives:
            kind = (int(first.actuator_gaintype[a]), int(first.actuator_biastype[a]), int(first.actuator_dyntype[a]))
            if kind != (int(mujoco.mjtGain.mjGAIN_FIXED), int(mujoco.mjtBias.mjBIAS_NONE),
                        int(mujoco.mjtDyn.mjDYN_NONE)):
                raise PlantError(f"joint {name!r} of {str(path)!r} is driven by actuator {first.actuator(a).name!r}, "
                                 "which is no <motor>; the plant's PID servos command joint torques")
        if drives:
            continue
        if not first.jnt_actfrclimited[jid]:
            raise PlantError(f"joint {name!r} of {str(path)!r} has no actuator and no actuatorfrcrange; give it a "
                             "<motor> or an actuatorfrcrange (the effort limit of the motor the plant adds)")
        _add_motor(spec, name, float(first.jnt_actfrcrange[jid, 1]))
    body, body_T_wrist = _wrist_in_body(spec, first, arm.wrist_frame, path)
    if spec.body(TOOL) is None:
        if spec.site("ft_sensor") is not None:
            raise PlantError(f"MJCF file {str(path)!r} has a site 'ft_sensor' but no body {TOOL!r} holding it")
        tool = body.add_body(name=TOOL, pos=np.array(body_T_wrist.translation), quat=_quat(body_T_wrist.rotation))
        _add_tool_sites(tool, None, [s for s in WRIST_SITES if spec.site(s) is not None])
        _add_sensors(spec)
    if wrist_T_mrf is not None:
        _add_site(body, MRF_SITE, body_T_wrist * wrist_T_mrf)
    return spec


def _wrist_in_body(spec: mujoco.MjSpec, model: mujoco.MjModel, wrist: str,
                   path: str | Path) -> tuple[mujoco.MjsBody, pin.SE3]:
    """The body holding the Wrist frame (a body or a site of the file) and the Wrist's pose in it."""
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, wrist) >= 0:
        return spec.body(wrist), pin.SE3.Identity()
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, wrist)
    if sid < 0:
        raise PlantError(f"Wrist frame {wrist!r} is neither a body nor a site of MJCF file {str(path)!r}")
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, model.site_quat[sid])
    body = spec.body(model.body(int(model.site_bodyid[sid])).name)
    return body, pin.SE3(rotation.reshape(3, 3), model.site_pos[sid].copy())


def _compile(spec: mujoco.MjSpec, path: str | Path) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as exc:
        raise PlantError(f"the MuJoCo model of {str(path)!r} does not compile: {exc}") from exc


# ---------------------------------------------------------------------- plants
def robot_plant(path: str | Path, arm: Arm, scene: Sequence[SceneItem] = (), *,
                wrist_T_mrf: pin.SE3 | None = None, armature: float | None = None, **kwargs: object) -> Plant:
    """The :class:`~qprate.sim.plant.Plant` of a URDF (``.urdf``) or MJCF (``.xml``, ``.mjcf``) robot file.

    Args:
        path: the robot file.
        arm: the Arm built from the same file.
        scene: scene items placed in World.
        wrist_T_mrf: ``Wrist_T_MRF`` for an ``mrf`` site [SE3, m], or None.
        armature: URDF only, see :func:`urdf_spec`.
        **kwargs: :class:`~qprate.sim.plant.Plant` arguments (``control_rate``, ``gains``, ...);
            default gains from the effort rule (:meth:`~qprate.sim.plant.PIDGains.from_effort`).

    Raises:
        PlantError: another extension, or as :func:`urdf_spec`, :func:`mjcf_spec` and the plant.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".urdf":
        spec = urdf_spec(p, arm, wrist_T_mrf=wrist_T_mrf, armature=armature)
        attach_items(spec, scene)
    elif suffix in (".xml", ".mjcf"):
        if armature is not None:
            raise PlantError("armature applies to URDF files only; an MJCF file keeps its own")
        spec = mjcf_spec(p, arm, scene, wrist_T_mrf=wrist_T_mrf)
    else:
        raise PlantError(f"robot file {str(p)!r} has extension {suffix!r}; allowed: .urdf, .xml, .mjcf")
    return Plant(_compile(spec, p), **kwargs)  # type: ignore[arg-type]
