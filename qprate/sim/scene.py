"""Scenes: MJCF files of contact objects, composed with an arm model by ``mujoco.MjSpec``.

Scene objects live in their own MJCF files under ``qprate/data/models/scenes/`` (``table``, ``wall``,
``peg_in_hole``, ``nodes``, ``target``; see ``README.md`` there for each file's frame
and dimensions). A :class:`SceneItem` places one file in World at a pose; :func:`compose`
loads the arm's MJCF with :meth:`mujoco.MjSpec.from_file` and attaches each item under a
frame at that pose (:meth:`mujoco.MjSpec.attach`), prefixing every name of the item with
``"<item name>/"`` (so ``wall.xml`` placed as ``"wall"`` has the body ``"wall/wall"``), and
compiles the result. The arm model files are never modified.

Rules for a scene file: everything sits inside named bodies (``MjSpec.attach`` drops
elements placed directly in the world body, so such files are rejected), rotations are
given as quaternions or axis/zaxis (not Euler angles, whose unit depends on the compiler
setting of the host model), and collision geoms use ``contype="3" conaffinity="3"`` so they
collide with the arms (arm geoms are ``contype=2 conaffinity=1``) and with each other.

Orientation of an item: ``rpy = (roll, pitch, yaw)`` [rad], ``World_R_item = Rz(yaw) Ry(pitch)
Rx(roll)`` (the URDF convention).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from .._checks import float_array
from ..errors import PlantError
from ..resources import models_dir


@dataclass(frozen=True)
class SceneItem:
    """One scene file placed in World.

    Attributes:
        file: a file name of :func:`scenes_dir` (with or without ``.xml``) or a path.
        pos: ``(3,)`` position of the item's frame in World [m].
        rpy: ``(3,)`` roll, pitch, yaw of the item's frame in World [rad].
        name: prefix of the item's element names (``"<name>/"``); default the file stem.
    """

    file: str | Path
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: str | None = None

    @property
    def label(self) -> str:
        """The name prefix used for the item (without the slash)."""
        return self.name if self.name is not None else Path(str(self.file)).stem


def scenes_dir() -> Path:
    """The folder of the shipped scene files (``scenes`` of :func:`qprate.resources.models_dir`)."""
    return models_dir() / "scenes"


def scene_path(file: str | Path) -> Path:
    """Resolve a scene file: an existing path, else a name in :func:`scenes_dir`.

    Raises:
        PlantError: no such file (the shipped scene names are listed).
    """
    p = Path(file)
    if p.is_file():
        return p
    name = p.name if p.suffix == ".xml" else f"{p.name}.xml"
    candidate = scenes_dir() / name
    if candidate.is_file():
        return candidate
    shipped = sorted(f.stem for f in scenes_dir().glob("*.xml")) if scenes_dir().is_dir() else []
    raise PlantError(f"scene file {str(file)!r} not found (not a path, not in the shipped scenes folder "
                     f"{str(scenes_dir())!r}); shipped: {shipped}")


def rpy_to_quat(rpy: Sequence[float]) -> np.ndarray:
    """Quaternion ``(w, x, y, z)`` of ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    mat = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.ravel())
    return quat


def _vector3(value: object, name: str) -> np.ndarray:
    try:
        arr = float_array(value)
    except (TypeError, ValueError) as exc:
        raise PlantError(f"{name} must be 3 numbers") from exc
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise PlantError(f"{name} must be 3 finite numbers; got {value!r}")
    return arr


def compose_spec(model_file: str | Path, items: Sequence[SceneItem] = ()) -> mujoco.MjSpec:
    """The arm model's spec with every scene item attached (not compiled).

    Raises:
        PlantError: a missing or unparsable file, a scene file with elements outside
            bodies, a malformed pose, or two items with the same name.
    """
    path = Path(model_file)
    if not path.is_file():
        raise PlantError(f"model file {str(path)!r} does not exist")
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # MuJoCo raises ValueError on parse errors
        raise PlantError(f"model file {str(path)!r} could not be parsed: {exc}") from exc
    attach_items(spec, items)
    return spec


def attach_items(spec: mujoco.MjSpec, items: Sequence[SceneItem]) -> None:
    """Attach every scene item to ``spec``'s world body, each under a frame at its pose, names prefixed.

    Raises:
        PlantError: an unknown or unparsable scene file, one with elements outside bodies, a
            malformed pose, or two items with the same name.
    """
    labels: set[str] = set()
    for k, item in enumerate(items):
        if not isinstance(item, SceneItem):
            raise PlantError(f"scene item {k} must be a SceneItem; got {type(item).__name__}")
        if item.label in labels:
            raise PlantError(f"two scene items are named {item.label!r}; give each a distinct name")
        labels.add(item.label)
        file = scene_path(item.file)
        try:
            child = mujoco.MjSpec.from_file(str(file))
        except Exception as exc:
            raise PlantError(f"scene file {str(file)!r} could not be parsed: {exc}") from exc
        world = child.worldbody
        loose = [*world.geoms, *world.sites, *world.cameras, *world.lights]
        if loose:
            raise PlantError(
                f"scene file {str(file)!r} has {len(loose)} element(s) directly in the world body; "
                "put every geom, site, camera and light inside a named body"
            )
        pos = _vector3(item.pos, f"scene item {item.label!r} pos")
        quat = rpy_to_quat(_vector3(item.rpy, f"scene item {item.label!r} rpy"))
        frame = spec.worldbody.add_frame(pos=pos, quat=quat)
        try:
            spec.attach(child, frame=frame, prefix=f"{item.label}/")
        except Exception as exc:
            raise PlantError(f"scene item {item.label!r} could not be attached: {exc}") from exc


def compose(model_file: str | Path, items: Sequence[SceneItem] = ()) -> mujoco.MjModel:
    """Compile the arm model composed with the scene items (see :func:`compose_spec`)."""
    spec = compose_spec(model_file, items)
    try:
        return spec.compile()
    except Exception as exc:
        raise PlantError(f"the composed model of {str(model_file)!r} does not compile: {exc}") from exc
