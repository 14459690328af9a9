"""The robot models of :func:`load_arm`: those shipped with qprate and those of example-robot-data.

Shipped models (:data:`SHIPPED`) are URDF and MJCF files of the package data folder
``qprate/data/models`` (written by the repository's ``models/generate.py``; found by
:func:`qprate.resources.models_dir`, which honours ``QPRATE_MODELS``), with frames
``{prefix}base`` and ``{prefix}wrist`` per arm. External models (:data:`EXTERNAL`) are URDF
files of an installed package (example-robot-data), loaded from their own Base and Wrist
frames; they have no MJCF, so the simulated plant does not offer them.
"""

from __future__ import annotations

import functools
import importlib.metadata
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .arm import Arm
from .errors import JointLimitError, ModelLoadError
from .resources import MODELS_ENV, models_dir

__all__ = ["EXTERNAL", "SHIPPED", "ExternalModel", "load_arm", "model_path", "models_dir"]

#: Shipped models: file stem -> arm prefixes ("" for single-arm files).
SHIPPED: dict[str, tuple[str, ...]] = {
    "puma560": ("",),
    "panda": ("",),
    "dual_panda": ("left_", "right_"),
    "quad_panda": ("a_", "b_", "c_", "d_"),
}


@dataclass(frozen=True)
class ExternalModel:
    """A single-arm URDF model shipped by an installed Python distribution.

    Attributes:
        distribution: name of the distribution holding the file (``"example-robot-data"``).
        path: end of the file's path inside the distribution.
        base_frame: the arm's Base frame (before its first joint).
        wrist_frame: the arm's Wrist frame (rigid with the last link, at its joint).
    """

    distribution: str
    path: str
    base_frame: str
    wrist_frame: str


#: External models: name -> where the URDF is and which frames are Base and Wrist.
EXTERNAL: dict[str, ExternalModel] = {
    # Kinova Jaco j2s6s200: six joints, joints 1, 4 and 6 continuous (nq = 9, nv = 6).
    # Base is the arm's own base link (the mounting block's ``base`` is rotated by pi/2 about z);
    # Wrist is the last link, at joint 6; the tool frame is ``j2s6s200_end_effector``.
    "kinova": ExternalModel(
        "example-robot-data", "kinova_description/robots/kinova.urdf", "j2s6s200_link_base", "j2s6s200_link_6"
    ),
    # Universal Robots UR5: six revolute joints, limits +-2 pi; Wrist is tool0 (the flange).
    "ur5": ExternalModel("example-robot-data", "ur_description/urdf/ur5_robot.urdf", "base_link", "tool0"),
}


def _known() -> str:
    return f"shipped models: {', '.join(SHIPPED)}; external models: {', '.join(EXTERNAL)}"


@functools.cache
def _external_path(distribution: str, path: str) -> Path:
    """The file of ``distribution`` whose path ends in ``path``."""
    try:
        dist = importlib.metadata.distribution(distribution)
    except importlib.metadata.PackageNotFoundError as exc:
        raise ModelLoadError(
            f"model file {path!r} comes with the {distribution!r} package, which is not installed; "
            f"install it with 'pip install {distribution}'"
        ) from exc
    for f in dist.files or ():
        if str(f).replace("\\", "/").endswith(path):
            return Path(str(dist.locate_file(f)))
    raise ModelLoadError(f"the installed {distribution!r} package has no file ending in {path!r}")


def model_path(name: str, kind: str = "urdf") -> Path:
    """Path of model ``name`` (see :data:`SHIPPED`, :data:`EXTERNAL`) as ``kind`` ``"urdf"`` or ``"mjcf"``.

    Raises:
        ModelLoadError: unknown model or kind, an external model asked as MJCF, an
            external model whose package is not installed, or a ``QPRATE_MODELS`` folder
            without the file.
    """
    if kind not in ("urdf", "mjcf"):
        raise ModelLoadError(f"model kind {kind!r} unknown; allowed: 'urdf', 'mjcf'")
    if name in EXTERNAL:
        if kind != "urdf":
            raise ModelLoadError(f"external model {name!r} exists as URDF only; use kind='urdf'")
        ext = EXTERNAL[name]
        return _external_path(ext.distribution, ext.path)
    if name not in SHIPPED:
        raise ModelLoadError(f"unknown model {name!r}; {_known()}")
    path = models_dir() / f"{name}.{'urdf' if kind == 'urdf' else 'xml'}"
    env = os.environ.get(MODELS_ENV)
    if env and not path.is_file():
        raise ModelLoadError(
            f"environment variable {MODELS_ENV} names folder {env!r}, which has no model file {path.name!r}; "
            "set it to a folder holding the model files (the layout of qprate/data/models) or unset it"
        )
    return path


def load_arm(name: str, arm: str = "", kind: str = "urdf", limit_margin: float = 0.0) -> Arm:
    """An :class:`~qprate.Arm` of a known model, from its Base to its Wrist frame.

    Shipped models go from frame ``{arm}base`` to ``{arm}wrist``; external models from
    the frames of their :data:`EXTERNAL` entry.

    Args:
        name: model name, e.g. ``"panda"``, ``"dual_panda"`` or ``"kinova"``.
        arm: prefix of the arm in a cell (``"left_"``), empty for single-arm models.
        kind: which file Pinocchio reads: ``"urdf"`` or ``"mjcf"`` (shipped models only).
        limit_margin: keep the arm's controllers this far inside every finite position limit of
            the model [rad or m], >= 0 (:meth:`~qprate.Arm.joint_coordinates` units): the arm's
            ``q_min``, ``q_max`` (and so every resolver's box, ``docs/qp.md``) are the model's
            limits narrowed by it, e.g. so that a servo's overshoot past a commanded bound stays
            inside the joint's true range. 0: the model's limits.

    Raises:
        ModelLoadError: unknown model, arm prefix or kind, or a missing file or package.
        JointLimitError: a margin that is negative, not finite, or as wide as half a joint's range.
    """
    margin = float(limit_margin) if isinstance(limit_margin, (int, float)) and not isinstance(limit_margin, bool) \
        else float("nan")
    if not (np.isfinite(margin) and margin >= 0.0):
        raise JointLimitError(f"limit_margin must be a finite number >= 0 [rad or m]; got {limit_margin!r}")
    loaded = _load_arm(name, arm, kind)
    if margin == 0.0:
        return loaded
    lo, hi = loaded.q_min, loaded.q_max
    lower, upper = np.where(np.isfinite(lo), lo + margin, lo), np.where(np.isfinite(hi), hi - margin, hi)
    if np.any(lower >= upper):
        bad = [loaded.joint_names[i] for i in np.flatnonzero(lower >= upper)]
        raise JointLimitError(f"limit_margin {margin} leaves no range for joints {bad} of {name!r}; it must be "
                              "less than half of every joint's range")
    return Arm(loaded.model, loaded.base_frame, loaded.wrist_frame, name=loaded.name,
               position_limits=(lower, upper))


def _load_arm(name: str, arm: str, kind: str) -> Arm:
    """:func:`load_arm` with the model's own limits."""
    if name in EXTERNAL:
        if arm:
            raise ModelLoadError(f"model {name!r} has one arm (prefix ''); got {arm!r}")
        ext = EXTERNAL[name]
        return Arm.from_file(model_path(name, kind), ext.base_frame, ext.wrist_frame, name=name)
    if name not in SHIPPED:
        raise ModelLoadError(f"unknown model {name!r}; {_known()}")
    if arm not in SHIPPED[name]:
        raise ModelLoadError(f"model {name!r} has arms {SHIPPED[name]!r}; got {arm!r}")
    label = f"{name}:{arm.rstrip('_')}" if arm else name
    return Arm.from_file(model_path(name, kind), f"{arm}base", f"{arm}wrist", name=label)
