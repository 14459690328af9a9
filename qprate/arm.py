"""One manipulator: a Pinocchio model of the chain from Base to Wrist, and the paper's frames.

Frames (see DESIGN.md section 1):

* ``World``: inertial frame of the model file.
* ``Base``: the named base frame, before the first moving joint of the arm.
* ``Wrist``: the named wrist frame, rigid with the last moving link, at its joint.
* ``MRF``: Moving Reference Frame, the controlled frame. Rigid with the last link;
  stored as ``Wrist_T_MRF`` and redefinable at any time (:meth:`Arm.set_mrf`).
* ``CRF``: Control Reference Frame; the MRF is controlled relative to it. Either a fixed
  pose ``World_T_CRF`` or a frame of the model, evaluated at every :meth:`Arm.update`.

Twists are 6-vectors ``(v, w)`` [m/s, rad/s], linear part first, as Pinocchio's
``Motion``; poses are ``pinocchio.SE3``. A Jacobian "in coordinates k" maps joint rates
to the twist of the Wrist origin relative to Base, with both halves expressed in the
axes of frame k (the paper's ``k_J``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin

from ._checks import as_array, as_bound_vector, as_vector
from .errors import (
    FrameError,
    InputShapeError,
    JointLimitError,
    KinematicsNotUpdatedError,
    ModelLoadError,
)

Coords = Literal["world", "base", "wrist", "crf", "mrf"]
_COORDS: tuple[str, ...] = ("world", "base", "wrist", "crf", "mrf")
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class TwistTask:
    """A wrist-twist tracking task ``J qdot ~= target`` for the resolvers.

    Attributes:
        jacobian: ``(6, nv)`` Jacobian of the Wrist origin relative to Base, in ``coords``.
        target: ``(6,)`` commanded wrist twist in ``coords`` [m/s, rad/s] (from Eq. 1).
        coords: name of the frame whose axes both halves are expressed in.
    """

    jacobian: np.ndarray
    target: np.ndarray
    coords: str


def load_model(path: str | Path) -> pin.Model:
    """Load a kinematic model from a URDF (``.urdf``) or MJCF (``.xml``, ``.mjcf``) file.

    Raises:
        ModelLoadError: the file does not exist, has another extension, or does not parse.
    """
    p = Path(path)
    if not p.is_file():
        raise ModelLoadError(f"model file {str(p)!r} does not exist (expected a .urdf, .xml or .mjcf file)")
    suffix = p.suffix.lower()
    try:
        if suffix == ".urdf":
            return pin.buildModelFromUrdf(str(p))
        if suffix in (".xml", ".mjcf"):
            return pin.buildModelFromMJCF(str(p))
    except Exception as exc:  # Pinocchio raises plain RuntimeError/ValueError on parse errors
        raise ModelLoadError(f"model file {str(p)!r} could not be parsed: {exc}") from exc
    raise ModelLoadError(f"model file {str(p)!r} has extension {suffix!r}; allowed: .urdf, .xml, .mjcf")


class Arm:
    """A serial manipulator from ``base_frame`` to ``wrist_frame`` of a Pinocchio model.

    Joints of the model that are not on the path from the base frame to the wrist
    frame (other arms of a cell, grippers) are locked at ``locked_configuration`` by
    :func:`pinocchio.buildReducedModel`, so every array of this class has the arm's own
    size ``nv`` and joint order. Only 1-dof joints with ``nq == nv`` (revolute, prismatic)
    are supported on the chain.

    Args:
        model: full Pinocchio model (not modified).
        base_frame: name of the Base frame.
        wrist_frame: name of the Wrist frame; must lie after ``base_frame`` on the tree.
        name: label for logs and reports.
        velocity_limits: ``(nv,)`` symmetric joint-rate bounds [rad/s or m/s]; default
            from the model; must be > 0.
        position_limits: ``(lower, upper)`` pair of ``(nv,)`` arrays [rad or m]; default
            from the model.
        locked_configuration: full-model configuration used for locked joints
            (default ``pinocchio.neutral``).

    Raises:
        FrameError: unknown frame names or a wrist that is not below the base.
        ModelLoadError: unsupported joints on the chain.
        JointLimitError: lower limit above upper, or non-positive velocity limits.
    """

    def __init__(
        self,
        model: pin.Model,
        base_frame: str,
        wrist_frame: str,
        *,
        name: str = "arm",
        velocity_limits: np.ndarray | None = None,
        position_limits: tuple[np.ndarray, np.ndarray] | None = None,
        locked_configuration: np.ndarray | None = None,
    ) -> None:
        for role, frame in (("base_frame", base_frame), ("wrist_frame", wrist_frame)):
            if not model.existFrame(frame):
                raise FrameError(_unknown_frame_message(model, role, frame))
        fb, fw = model.getFrameId(base_frame), model.getFrameId(wrist_frame)
        jb, jw = model.frames[fb].parentJoint, model.frames[fw].parentJoint
        base_chain = set(model.supports[jb])
        chain = [j for j in model.supports[jw] if j not in base_chain]
        if not chain or not _is_ancestor_frame(model, fb, fw):
            raise FrameError(
                f"wrist_frame {wrist_frame!r} is not moved by any joint after base_frame {base_frame!r}; "
                "the wrist must lie below the base on the kinematic tree"
            )
        for j in chain:
            if model.nqs[j] != 1 or model.nvs[j] != 1:
                raise ModelLoadError(
                    f"joint {model.names[j]!r} has nq={model.nqs[j]}, nv={model.nvs[j]}; "
                    "only 1-dof joints (revolute, prismatic) are supported on the arm chain"
                )
        if locked_configuration is None:
            locked_configuration = pin.neutral(model)
        locked_configuration = as_vector(locked_configuration, model.nq, "locked_configuration")
        to_lock = [j for j in range(1, model.njoints) if j not in chain]
        self.model: pin.Model = (
            pin.buildReducedModel(model, to_lock, locked_configuration) if to_lock else model.copy()
        )
        self.data: pin.Data = self.model.createData()
        self.name = name
        self.nv: int = self.model.nv
        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])
        self._base_id = self.model.getFrameId(base_frame)
        self._wrist_id = self.model.getFrameId(wrist_frame)
        self.base_frame = base_frame
        self.wrist_frame = wrist_frame

        if position_limits is None:
            lower, upper = self.model.lowerPositionLimit.copy(), self.model.upperPositionLimit.copy()
        else:
            lower = as_bound_vector(position_limits[0], self.nv, "position_limits[0]")
            upper = as_bound_vector(position_limits[1], self.nv, "position_limits[1]")
        if np.any(lower > upper):
            bad = np.flatnonzero(lower > upper).tolist()
            raise JointLimitError(
                f"lower position limit above upper for joints {[self.joint_names[i] for i in bad]}; "
                "each lower limit must be <= its upper limit"
            )
        if velocity_limits is None:
            vel = getattr(self.model, "upperVelocityLimit", self.model.velocityLimit).copy()
        else:
            vel = as_bound_vector(velocity_limits, self.nv, "velocity_limits")
        if np.any(~(vel > 0.0)):
            raise JointLimitError(
                f"velocity limits must be > 0 for every joint (inf for none); got {vel.tolist()}"
            )
        self.q_min: np.ndarray = lower
        self.q_max: np.ndarray = upper
        self.v_max: np.ndarray = vel
        for arr in (self.q_min, self.q_max, self.v_max):
            arr.flags.writeable = False

        self._wrist_T_mrf = pin.SE3.Identity()
        self._mrf_offset = np.zeros(3)
        self._mrf_offset_view = self._mrf_offset.view()
        self._mrf_offset_view.flags.writeable = False
        self._crf_fixed: pin.SE3 | None = pin.SE3.Identity()
        self._crf_frame_id: int | None = None
        self._definition_version = 0
        self._q: np.ndarray | None = None
        self._world_T_crf = pin.SE3.Identity()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_file(cls, path: str | Path, base_frame: str, wrist_frame: str, **kwargs: object) -> Arm:
        """Build an arm from a URDF or MJCF file (see :func:`load_model` and :class:`Arm`)."""
        return cls(load_model(path), base_frame, wrist_frame, **kwargs)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ frames
    def has_frame(self, name: str) -> bool:
        """Whether the arm's model has a frame called ``name``."""
        return bool(self.model.existFrame(name))

    def frame_id(self, name: str) -> int:
        """Pinocchio id of frame ``name``; raises :class:`FrameError` when unknown."""
        if not self.model.existFrame(name):
            raise FrameError(_unknown_frame_message(self.model, "frame", name))
        return int(self.model.getFrameId(name))

    def is_rigid_with_wrist(self, name: str) -> bool:
        """Whether frame ``name`` moves rigidly with the Wrist (same parent joint)."""
        fid = self.frame_id(name)
        return self.model.frames[fid].parentJoint == self.model.frames[self._wrist_id].parentJoint

    @property
    def wrist_id(self) -> int:
        """Pinocchio frame id of the Wrist."""
        return self._wrist_id

    @property
    def wrist_T_mrf(self) -> pin.SE3:
        """Pose of the MRF in the Wrist frame (a copy)."""
        return self._wrist_T_mrf.copy()

    def set_mrf(self, mrf: pin.SE3 | str) -> None:
        """Redefine the MRF, as ``Wrist_T_MRF`` or as the name of a frame rigid with the wrist.

        Raises:
            FrameError: unknown frame, or a frame not rigid with the last link.
            InputShapeError / NonFiniteInputError: a malformed pose.
        """
        if isinstance(mrf, str):
            if not self.is_rigid_with_wrist(mrf):
                raise FrameError(
                    f"MRF frame {mrf!r} is not rigid with the last link (parent joint differs from "
                    f"{self.wrist_frame!r}'s); the MRF must move with the wrist"
                )
            fid = self.frame_id(mrf)
            wrist = self.model.frames[self._wrist_id].placement
            new = wrist.actInv(self.model.frames[fid].placement)
        else:
            new = as_se3(mrf, "MRF pose Wrist_T_MRF")
        self._wrist_T_mrf = new
        np.copyto(self._mrf_offset, new.translation)
        self._definition_version += 1

    @property
    def mrf_offset(self) -> np.ndarray:
        """``(3,)`` Wrist-to-MRF origin in Wrist axes [m]: a read-only view kept current by :meth:`set_mrf`."""
        return self._mrf_offset_view

    def set_crf(self, crf: pin.SE3 | str) -> None:
        """Redefine the CRF: a fixed pose ``World_T_CRF``, or a model frame (moving CRF).

        A frame-attached CRF is re-evaluated by every :meth:`update`.
        """
        if isinstance(crf, str):
            fid = self.frame_id(crf)
            self._crf_frame_id, self._crf_fixed = fid, None
        else:
            self._crf_fixed, self._crf_frame_id = as_se3(crf, "CRF pose World_T_CRF"), None
        self._definition_version += 1
        if self._q is not None:
            self._refresh_crf()

    @property
    def crf_frame(self) -> str | None:
        """Name of the model frame the CRF is attached to, or None for a fixed CRF."""
        return None if self._crf_frame_id is None else self.model.frames[self._crf_frame_id].name

    @property
    def crf_fixed_pose(self) -> pin.SE3 | None:
        """``World_T_CRF`` of a fixed CRF (a copy), or None for a frame-attached CRF."""
        return None if self._crf_fixed is None else self._crf_fixed.copy()

    @property
    def definition_version(self) -> int:
        """A counter that every :meth:`set_mrf` and :meth:`set_crf` increments.

        Controllers cache what derives from the MRF and CRF definitions and refresh it when
        this changes.
        """
        return self._definition_version

    # ------------------------------------------------------------------ kinematics
    def check_configuration(self, q: np.ndarray, name: str = "q") -> np.ndarray:
        """Validate ``q`` (shape, finiteness) and return it as a float array."""
        return as_vector(q, self.nv, name)

    def check_within_limits(self, q: np.ndarray, tol: float = 0.0, name: str = "q") -> np.ndarray:
        """Validate ``q`` and require ``q_min - tol <= q <= q_max + tol``; raises JointLimitError."""
        q = self.check_configuration(q, name)
        out = (q < self.q_min - tol) | (q > self.q_max + tol)
        if np.any(out):
            i = int(np.flatnonzero(out)[0])
            raise JointLimitError(
                f"{name} is outside the joint limits at joint {self.joint_names[i]!r}: "
                f"{q[i]:.6g} not in [{self.q_min[i]:.6g}, {self.q_max[i]:.6g}] (all {int(out.sum())} joints "
                "outside are listed by qprate.Arm.limit_violation)"
            )
        return q

    def limit_violation(self, q: np.ndarray) -> np.ndarray:
        """Per-joint distance outside the position limits (0 inside) [rad or m]."""
        q = self.check_configuration(q)
        return np.maximum(0.0, np.maximum(self.q_min - q, q - self.q_max))

    def update(self, q: np.ndarray) -> None:
        """Compute forward kinematics and joint Jacobians at ``q`` (shape ``(nv,)``).

        Every pose and Jacobian query refers to the last updated configuration.
        """
        q = self.check_configuration(q)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        self._q = q
        self._refresh_crf()

    def update_trusted(self, q: np.ndarray) -> None:
        """:meth:`update` without validating ``q``, for a controller's own commanded angles.

        Args:
            q: ``(nv,)`` float64 array, finite, already validated by the caller [rad]
                (copied; the caller may overwrite it afterwards).
        """
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        if self._q is None or self._q is q:
            self._q = q.copy()
        else:
            np.copyto(self._q, q)
        self._refresh_crf()

    def _refresh_crf(self) -> None:
        if self._crf_frame_id is not None:
            self._world_T_crf = self.data.oMf[self._crf_frame_id].copy()
        else:
            assert self._crf_fixed is not None  # invariant: exactly one of the two is set
            self._world_T_crf = self._crf_fixed

    def require_updated(self) -> None:
        """Raise :class:`KinematicsNotUpdatedError` unless :meth:`update` has been called."""
        if self._q is None:
            raise KinematicsNotUpdatedError("call Arm.update(q) before querying poses or Jacobians")

    @property
    def q(self) -> np.ndarray:
        """Configuration of the last :meth:`update` (a copy)."""
        self.require_updated()
        assert self._q is not None
        return self._q.copy()

    def frame_pose(self, name: str) -> pin.SE3:
        """``World_T_frame`` at the last updated configuration."""
        self.require_updated()
        return self.data.oMf[self.frame_id(name)].copy()

    @property
    def world_T_base(self) -> pin.SE3:
        """Pose of Base in World."""
        self.require_updated()
        return self.data.oMf[self._base_id].copy()

    @property
    def world_T_wrist(self) -> pin.SE3:
        """Pose of the Wrist in World."""
        self.require_updated()
        return self.data.oMf[self._wrist_id].copy()

    @property
    def world_T_crf(self) -> pin.SE3:
        """Pose of the CRF in World."""
        self.require_updated()
        return self._world_T_crf.copy()

    @property
    def world_T_mrf(self) -> pin.SE3:
        """Pose of the MRF in World."""
        self.require_updated()
        return self.data.oMf[self._wrist_id] * self._wrist_T_mrf

    def crf_T_mrf(self) -> pin.SE3:
        """Eq. 3: ``CRF_T_MRF = inv(World_T_CRF) World_T_Base Base_T_Wrist(q) Wrist_T_MRF``."""
        self.require_updated()
        world_T_base = self.data.oMf[self._base_id]
        base_T_wrist = world_T_base.actInv(self.data.oMf[self._wrist_id])
        return self._world_T_crf.actInv(world_T_base * base_T_wrist * self._wrist_T_mrf)

    def rotation_to(self, coords: Coords) -> np.ndarray:
        """``k_R_World``: rotation from World axes to the axes of frame ``coords``."""
        self.require_updated()
        if coords == "world":
            return np.eye(3)
        if coords == "base":
            return self.data.oMf[self._base_id].rotation.T
        if coords == "wrist":
            return self.data.oMf[self._wrist_id].rotation.T
        if coords == "crf":
            return self._world_T_crf.rotation.T
        if coords == "mrf":
            return (self.data.oMf[self._wrist_id].rotation @ self._wrist_T_mrf.rotation).T
        raise FrameError(f"coordinates {coords!r} unknown; allowed: {', '.join(_COORDS)}")

    def jacobian(self, coords: Coords = "world", frame: str | None = None) -> np.ndarray:
        """``k_J``: ``(6, nv)`` Jacobian of a frame origin's twist relative to Base.

        Args:
            coords: frame whose axes express both halves of the twist.
            frame: the frame whose origin moves (default: the Wrist).

        Returns:
            A new ``(6, nv)`` array mapping joint rates to ``(v, w)`` [m/s, rad/s].
        """
        self.require_updated()
        fid = self._wrist_id if frame is None else self.frame_id(frame)
        j_world = pin.getFrameJacobian(self.model, self.data, fid, _LWA)
        if coords == "world":
            return j_world
        rot = pin.SE3(self.rotation_to(coords), np.zeros(3))
        return rot.toActionMatrix() @ j_world

    def mrf_twist_to_wrist(
        self, xdot_mrf: np.ndarray, coords_in: Coords = "crf", coords_out: Coords = "world"
    ) -> np.ndarray:
        """Eq. 1: the wrist twist that produces a commanded MRF twist.

        Args:
            xdot_mrf: ``(6,)`` twist of the MRF origin relative to Base, in ``coords_in``
                [m/s, rad/s].
            coords_in: axes of ``xdot_mrf``.
            coords_out: axes of the returned wrist twist.

        Returns:
            ``(6,)`` twist of the Wrist origin: ``w_W = w_M``, ``v_W = v_M - w_M x r`` with
            ``r`` from the wrist origin to the MRF origin, rotated into ``coords_out``.
        """
        self.require_updated()
        x = as_vector(xdot_mrf, 6, "xdot_mrf")
        out_R_in = self.rotation_to(coords_out) @ self.rotation_to(coords_in).T
        world_r = self.data.oMf[self._wrist_id].rotation @ self._wrist_T_mrf.translation
        # SE3(R, p).act((v, w)) = (R v + p x R w, R w); with p = r in out axes this is Eq. 1.
        shift = pin.SE3(out_R_in, self.rotation_to(coords_out) @ world_r)
        return shift.act(pin.Motion(x)).vector

    def task(self, xdot_mrf: np.ndarray, coords: Coords = "crf") -> TwistTask:
        """Build the resolver's task from a commanded MRF twist expressed in ``coords``."""
        target = self.mrf_twist_to_wrist(xdot_mrf, coords_in=coords, coords_out=coords)
        return TwistTask(self.jacobian(coords), target, coords)

    def integrate(self, q: np.ndarray, qdot: np.ndarray, dt: float) -> np.ndarray:
        """Commanded joint angles after ``dt`` [s] at rates ``qdot``: ``pinocchio.integrate``."""
        return pin.integrate(self.model, q, qdot * dt)

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """A configuration uniform inside the limits shrunk by ``margin`` [rad] on each side."""
        lo = np.where(np.isfinite(self.q_min), self.q_min, -np.pi) + margin
        hi = np.where(np.isfinite(self.q_max), self.q_max, np.pi) - margin
        return rng.uniform(lo, hi)

    def __repr__(self) -> str:
        return f"Arm(name={self.name!r}, nv={self.nv}, base={self.base_frame!r}, wrist={self.wrist_frame!r})"


def _is_ancestor_frame(model: pin.Model, ancestor: int, frame: int) -> bool:
    """Whether ``ancestor`` lies on the path from ``frame`` up to the universe."""
    while frame != 0:
        frame = model.frames[frame].parentFrame
        if frame == ancestor:
            return True
    return ancestor == 0


def as_se3(pose: object, name: str) -> pin.SE3:
    """Validate a pose given as ``pinocchio.SE3`` or ``(4, 4)`` homogeneous matrix [m].

    Raises:
        InputShapeError / NonFiniteInputError: malformed, non-finite, or not a proper rigid
            transform (``R^T R = I``, ``det R = +1``, bottom row ``(0, 0, 0, 1)``).
    """
    if isinstance(pose, pin.SE3):
        hom = pose.homogeneous
    elif isinstance(pose, (list, tuple, np.ndarray)):
        hom = as_array(pose, (4, 4), name)
    else:
        raise InputShapeError(f"{name} must be a pinocchio.SE3 or a (4, 4) homogeneous matrix")
    hom = as_array(hom, (4, 4), name)
    if np.max(np.abs(hom[3] - (0.0, 0.0, 0.0, 1.0))) > 1e-12:
        raise InputShapeError(f"{name} must be homogeneous, with bottom row (0, 0, 0, 1); got {hom[3].tolist()}")
    rot = hom[:3, :3]
    if np.linalg.norm(rot.T @ rot - np.eye(3)) > 1e-9 or np.linalg.det(rot) < 0:
        raise InputShapeError(f"{name} must have a proper rotation (R^T R = I, det R = +1)")
    return pin.SE3(rot.copy(), hom[:3, 3].copy())


def _unknown_frame_message(model: pin.Model, role: str, name: str) -> str:
    names = [f.name for f in model.frames]
    shown = ", ".join(names[:40]) + (" ..." if len(names) > 40 else "")
    return f"{role} {name!r} is not a frame of the model; known frames: {shown}"
