"""One manipulator: a Pinocchio model of the chain from Base to Wrist, and the paper's frames.

Frames (see ``docs/equations.md``, "Frames"):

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

Configurations ``q`` are Pinocchio configurations ``(nq,)``; rates, Jacobian columns and
limits are ``(nv,)``. A continuous joint stores ``(cos, sin)`` of its angle and has no
position limit; :meth:`Arm.joint_coordinates` gives the ``(nv,)`` angles and lengths the
limits refer to (``q`` itself when ``nq == nv``), :meth:`Arm.configuration` the inverse.
"""

from __future__ import annotations

from operator import attrgetter
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin

from ._arm_kinematics import _K, IDENTITY3, TwistTask, UpdatedKinematics, crf_rotation, read_only
from ._checks import (
    as_bound_vector,
    as_se3,
    as_vector,
    check_chain_joint,
    is_ancestor_frame,
    normalise_unit_pairs,
    unknown_frame_message,
)
from .errors import FrameError, InputShapeError, JointLimitError, KinematicsNotUpdatedError, ModelLoadError

__all__ = ["Arm", "Coords", "TwistTask", "as_se3", "load_model"]

Coords = Literal["world", "base", "wrist", "crf", "mrf"]
_COORDS: tuple[str, ...] = ("world", "base", "wrist", "crf", "mrf")
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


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


class Arm(UpdatedKinematics):
    """A serial manipulator from ``base_frame`` to ``wrist_frame`` of a Pinocchio model.

    Joints of the model that are not on the path from the base frame to the wrist
    frame (other arms of a cell, grippers) are locked at ``locked_configuration`` by
    :func:`pinocchio.buildReducedModel`, so every array of this class has the arm's own
    sizes and joint order: configurations ``(nq,)``, rates and limits ``(nv,)``.

    Supported joints on the chain: 1-dof joints with one coordinate (revolute, prismatic;
    ``nq = nv = 1``) and continuous joints (unbounded revolute, Pinocchio
    ``JointModelRUBX/Y/Z`` and ``JointModelRevoluteUnboundedUnaligned``; ``nq = 2``,
    ``nv = 1``, the configuration holds ``(cos, sin)`` of the angle). A continuous joint has
    no position limit (``q_min = -inf``, ``q_max = +inf``), only a velocity limit.

    Args:
        model: full Pinocchio model (not modified).
        base_frame: name of the Base frame.
        wrist_frame: name of the Wrist frame; must lie after ``base_frame`` on the tree.
        name: label for logs and reports.
        velocity_limits: ``(nv,)`` symmetric joint-rate bounds [rad/s or m/s]; default
            from the model; must be > 0. ``inf`` (no limit, e.g. from an MJCF model) is accepted
            for kinematics only: every controller refuses it when it is built (the joint-rate
            box and the velocity scaling, ``docs/qp.md``, "Box", need finite bounds).
        position_limits: ``(lower, upper)`` pair of ``(nv,)`` arrays of joint-coordinate
            limits [rad or m], ``-inf`` / ``+inf`` for none; default from the model. A
            continuous joint takes only ``-inf`` / ``+inf``.
        locked_configuration: full-model configuration (``(model.nq,)``) used for locked
            joints (default ``pinocchio.neutral``).

    Kinematics: an update (:meth:`update`, :meth:`update_trusted`) computes the joints' placements
    and Jacobians (``pinocchio.computeJointJacobians``) and the frame placements of the Wrist, of a
    frame-attached CRF and of a Base moved by a joint (a Base on the universe is placed once, at
    construction); any other frame is placed from the joint placements when it is read
    (:meth:`frame_pose`, :meth:`jacobian` with ``frame``). So ``data.oMf`` holds those frames of
    the last update, and the frame of any other name only once it was asked for. After Pinocchio's call,
    :meth:`update_trusted` computes the Wrist's placement and the per-update quantities
    (:attr:`world_jacobian`, :attr:`world_R_mrf`, :attr:`mrf_lever`, :attr:`world_p_mrf`) in one compiled call.

    Attributes:
        nq: configuration size (``nv`` plus one per continuous joint).
        nv: tangent size: the number of joints.
        q_min, q_max: ``(nv,)`` read-only joint-coordinate limits [rad or m].
        v_max: ``(nv,)`` read-only symmetric joint-rate limits [rad/s or m/s].
        continuous: ``(nv,)`` read-only bool mask of the continuous joints.

    Raises:
        FrameError: unknown frame names or a wrist that is not below the base.
        ModelLoadError: unsupported joints on the chain, or fewer than 2 of them.
        JointLimitError: lower limit above upper, a finite position limit for a continuous
            joint, or non-positive velocity limits.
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
        if not isinstance(model, pin.Model):
            raise ModelLoadError(f"model must be a pinocchio.Model (see qprate.load_model); got {type(model).__name__}")
        for role, frame in (("base_frame", base_frame), ("wrist_frame", wrist_frame)):
            if not isinstance(frame, str) or not model.existFrame(frame):
                raise FrameError(unknown_frame_message(model, role, frame))
        fb, fw = model.getFrameId(base_frame), model.getFrameId(wrist_frame)
        jb, jw = model.frames[fb].parentJoint, model.frames[fw].parentJoint
        base_chain = set(model.supports[jb])
        chain = [j for j in model.supports[jw] if j not in base_chain]
        if not chain or not is_ancestor_frame(model, fb, fw):
            raise FrameError(
                f"wrist_frame {wrist_frame!r} is not moved by any joint after base_frame {base_frame!r}; "
                "the wrist must lie below the base on the kinematic tree"
            )
        for j in chain:
            check_chain_joint(model, j)
        if len(chain) < 2:  # a (6, 1) Jacobian reaches the kernel as a vector: not supported
            raise ModelLoadError(f"the chain from {base_frame!r} to {wrist_frame!r} has {len(chain)} joint; an arm "
                                 "needs at least 2 joints")
        if locked_configuration is None:
            locked_configuration = pin.neutral(model)
        locked_configuration = as_vector(locked_configuration, model.nq, "locked_configuration")
        to_lock = [j for j in range(1, model.njoints) if j not in chain]
        self.model: pin.Model = (
            pin.buildReducedModel(model, to_lock, locked_configuration) if to_lock else model.copy()
        )
        self.data: pin.Data = self.model.createData()
        self.name = name
        self.nq: int = self.model.nq
        self.nv: int = self.model.nv
        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])
        self._setup_coordinates()
        self._base_id = self.model.getFrameId(base_frame)
        self._wrist_id = self.model.getFrameId(wrist_frame)
        self.base_frame = base_frame
        self.wrist_frame = wrist_frame

        if position_limits is None:
            lower, upper = np.full(self.nv, -np.inf), np.full(self.nv, np.inf)
            lower[self._lin_v] = self.model.lowerPositionLimit[self._lin_q]
            upper[self._lin_v] = self.model.upperPositionLimit[self._lin_q]
        else:
            if not isinstance(position_limits, (tuple, list)) or len(position_limits) != 2:
                raise InputShapeError(f"position_limits must be a (lower, upper) pair of (nv,) arrays; got "
                                      f"{position_limits!r:.80}")
            lower = as_bound_vector(position_limits[0], self.nv, "position_limits[0]")
            upper = as_bound_vector(position_limits[1], self.nv, "position_limits[1]")
            limited = self._continuous & (np.isfinite(lower) | np.isfinite(upper))
            if np.any(limited):
                bad = [self.joint_names[i] for i in np.flatnonzero(limited)]
                raise JointLimitError(
                    f"continuous joints {bad} cannot have finite position limits; give -inf and +inf "
                    "for them (they have a velocity limit only)"
                )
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
            raise JointLimitError(f"velocity limits must be > 0 for every joint (inf: none, kinematics only, "
                                  f"controllers need finite ones, docs/qp.md, 'Box'); got {vel.tolist()}")
        self.q_min: np.ndarray = lower
        self.q_max: np.ndarray = upper
        self.v_max: np.ndarray = vel
        for arr in (self.q_min, self.q_max, self.v_max):
            arr.flags.writeable = False

        self._wrist_T_mrf = pin.SE3.Identity()
        self._wrist_R_mrf = read_only(np.array(self._wrist_T_mrf.rotation))
        self._mrf_offset = np.zeros(3)
        self._mrf_offset_view = self._mrf_offset.view()
        self._mrf_offset_view.flags.writeable = False
        self._crf_fixed: pin.SE3 | None = pin.SE3.Identity()
        self._crf_frame_id: int | None = None
        self._definition_version = 0
        self._q: np.ndarray | None = None
        self._world_T_crf = pin.SE3.Identity()
        self._crf_R_world: np.ndarray = IDENTITY3
        self._init_derived()

    def _setup_coordinates(self) -> None:
        """Index arrays mapping configuration entries to joint coordinates (once, at construction)."""
        model = self.model
        joints = range(1, model.njoints)
        cont = [j for j in joints if model.nqs[j] == 2]
        lin = [j for j in joints if model.nqs[j] == 1]
        self._lin_q = np.array([model.idx_qs[j] for j in lin], dtype=np.intp)
        self._lin_v = np.array([model.idx_vs[j] for j in lin], dtype=np.intp)
        self._cos_q = np.array([model.idx_qs[j] for j in cont], dtype=np.intp)
        self._sin_q = self._cos_q + 1
        self._cos_list: tuple[int, ...] = tuple(int(c) for c in self._cos_q)
        self._cont_v = np.array([model.idx_vs[j] for j in cont], dtype=np.intp)
        self._cont_names = tuple(model.names[j] for j in cont)
        self._continuous = np.zeros(self.nv, dtype=bool)
        self._continuous[self._cont_v] = True
        self._continuous.flags.writeable = False
        self._plain = self.nq == self.nv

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
            raise FrameError(unknown_frame_message(self.model, "frame", name))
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
        new = self.mrf_pose(mrf)
        self._wrist_T_mrf = new
        self._wrist_R_mrf = read_only(np.array(new.rotation))
        np.copyto(self._mrf_offset, new.translation)
        self._definition_version += 1
        self._mrf_redefined()

    def mrf_pose(self, mrf: pin.SE3 | str) -> pin.SE3:
        """``Wrist_T_MRF`` [SE3, m] of an MRF given as :meth:`set_mrf` takes it, validated; nothing changes."""
        if isinstance(mrf, str):
            if not self.is_rigid_with_wrist(mrf):
                raise FrameError(
                    f"MRF frame {mrf!r} is not rigid with the last link (parent joint differs from "
                    f"{self.wrist_frame!r}'s); the MRF must move with the wrist"
                )
            wrist = self.model.frames[self._wrist_id].placement
            return wrist.actInv(self.model.frames[self.frame_id(mrf)].placement)
        return as_se3(mrf, "MRF pose Wrist_T_MRF")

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
            self._world_T_crf = self._crf_fixed  # a fixed CRF needs no refresh by update_trusted
            self._crf_R_world = crf_rotation(self._crf_fixed)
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

    # a property whose getter is compiled (no Python frame per read: the controllers read it every step)
    definition_version = property(attrgetter("_definition_version"), doc="""\
A counter that every :meth:`set_mrf` and :meth:`set_crf` increments (an int).

Controllers cache what derives from the MRF and CRF definitions and refresh it when this changes.
""")

    # ------------------------------------------------------------------ configurations
    @property
    def continuous(self) -> np.ndarray:
        """``(nv,)`` read-only bool mask of the continuous (unbounded revolute) joints."""
        return self._continuous

    def joint_coordinates(self, q: np.ndarray) -> np.ndarray:
        """``(nv,)`` joint coordinates (angles [rad], lengths [m]) of a validated ``(nq,)`` configuration.

        What :attr:`q_min`, :attr:`q_max` and :class:`~qprate.limits.JointBounds` refer to.
        With ``nq == nv`` this is ``q`` itself (same object, no copy, no validation: free in
        the control loop); otherwise a new array, ``atan2(sin, cos)`` in ``(-pi, pi]`` for
        continuous joints. Raises :class:`InputShapeError` for a ``q`` not of shape ``(nq,)``.
        """
        if self._plain:
            return q
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.nq,):
            raise InputShapeError(f"q must have shape ({self.nq},) (a configuration); got shape {q.shape}")
        theta = np.empty(self.nv)
        theta[self._lin_v] = q[self._lin_q]
        theta[self._cont_v] = np.arctan2(q[self._sin_q], q[self._cos_q])
        return theta

    def configuration(self, theta: np.ndarray, name: str = "theta") -> np.ndarray:
        """A new ``(nq,)`` configuration of finite ``(nv,)`` joint coordinates ``theta`` [rad or m].

        The inverse of :meth:`joint_coordinates`; any angle for a continuous joint. Raises
        :class:`InputShapeError` / :class:`NonFiniteInputError` (naming ``name``) for a bad ``theta``.
        """
        theta = as_vector(theta, self.nv, name)
        return theta if self._plain else self._to_configuration(theta)

    def _to_configuration(self, theta: np.ndarray) -> np.ndarray:
        q = np.empty(self.nq)
        q[self._lin_q] = theta[self._lin_v]
        angles = theta[self._cont_v]
        q[self._cos_q] = np.cos(angles)
        q[self._sin_q] = np.sin(angles)
        return q

    def neutral(self) -> np.ndarray:
        """``(nq,)`` Pinocchio's neutral configuration (all joint coordinates 0; may lie outside the limits)."""
        return pin.neutral(self.model)

    def check_configuration(self, q: np.ndarray, name: str = "q") -> np.ndarray:
        """Validate a configuration and return it as a new float array.

        Args:
            q: ``(nq,)`` configuration, finite; for a continuous joint ``(cos, sin)`` with
                ``| |(cos, sin)| - 1 | <= 1e-6``.
            name: the argument's name in error messages.

        Returns:
            ``q`` as a new float64 array, every continuous joint's pair normalised to unit length
            (pairs already of unit norm up to rounding are returned unchanged).

        Raises:
            InputShapeError: not real numbers or not of shape ``(nq,)``.
            NonFiniteInputError: NaN or inf.
            InvalidParameterError: a continuous joint's ``(cos, sin)`` is not a unit vector.
        """
        q = as_vector(q, self.nq, name)
        if self._plain:
            return q
        return normalise_unit_pairs(q, self._cos_list, self._cont_names, name)

    def check_within_limits(self, q: np.ndarray, tol: float = 0.0, name: str = "q") -> np.ndarray:
        """Validate ``q`` and require ``q_min - tol <= theta <= q_max + tol`` for its joint coordinates.

        ``theta = joint_coordinates(q)``; continuous joints have no position limit and are
        always inside. Returns the validated configuration (see :meth:`check_configuration`).

        Raises:
            JointLimitError: a joint outside its limits (the first one is named); or as
                :meth:`check_configuration`.
        """
        q = self.check_configuration(q, name)
        theta = self.joint_coordinates(q)
        out = (theta < self.q_min - tol) | (theta > self.q_max + tol)
        if np.any(out):
            i = int(np.flatnonzero(out)[0])
            raise JointLimitError(
                f"{name} is outside the joint limits at joint {self.joint_names[i]!r}: "
                f"{theta[i]:.6g} not in [{self.q_min[i]:.6g}, {self.q_max[i]:.6g}] (all {int(out.sum())} joints "
                "outside are listed by qprate.Arm.limit_violation)"
            )
        return q

    def limit_violation(self, q: np.ndarray) -> np.ndarray:
        """``(nv,)`` distance of each joint coordinate outside its position limits (0 inside) [rad or m]."""
        theta = self.joint_coordinates(self.check_configuration(q))
        return np.maximum(0.0, np.maximum(self.q_min - theta, theta - self.q_max))

    # ------------------------------------------------------------------ kinematics
    def update(self, q: np.ndarray) -> None:
        """Compute forward kinematics and joint Jacobians at ``q`` (shape ``(nq,)``, see :meth:`check_configuration`).

        Every pose and Jacobian query refers to the last updated configuration.
        """
        q = self.check_configuration(q)
        pin.computeJointJacobians(self.model, self.data, q)
        self._place_frames()
        self._q = q
        self._refresh_crf()
        self._updated()

    def update_trusted(self, q: np.ndarray) -> None:
        """:meth:`update` without validating ``q``, for a controller's own commanded configuration.

        Args:
            q: ``(nq,)`` float64 configuration, finite, unit ``(cos, sin)`` pairs, already
                validated by the caller (copied; the caller may overwrite it afterwards).
        """
        model, data = self.model, self.data
        mine = self._q
        if mine is None or mine is q or mine.shape != q.shape:
            pin.computeJointJacobians(model, data, q)
            self._place_frames()
            self._q = q.copy()
        elif _K is not None and type(q) is np.ndarray:  # the kinematics, mine[:] = q and the derived values: one call
            pin.computeJointJacobians(model, data, q)  # Pinocchio's kinematics, then the derived values in one call
            try:
                derived = _K.arm_update(*self._wrist_place, q, mine, self._joint_jacobians, self._wrist_M_mrf)
            except TypeError:  # not a native float64 (nq,) array: Pinocchio and NumPy convert it
                pin.updateFramePlacement(model, data, self._wrist_id)
                mine[:] = q
            else:
                if self._base_moves:
                    pin.updateFramePlacement(model, data, self._base_id)
                if self._crf_frame_id is not None:
                    self._refresh_crf()
                self._updates += 1
                self._jac_world, self._world_R_mrf, self._mrf_lever, self._p_mrf = self._values = derived
                self._lever = self._wrist_key = None
                return
            if self._base_moves:
                pin.updateFramePlacement(model, data, self._base_id)
        else:
            pin.computeJointJacobians(model, data, q)
            self._place_frames()
            mine[:] = q
        if self._crf_frame_id is not None:
            self._refresh_crf()
        self._updates += 1  # UpdatedKinematics._updated, inline on this hot path
        self._jac_world = self._world_R_mrf = self._mrf_lever = self._lever = self._p_mrf = self._wrist_key = None
        self._values = None

    def _refresh_crf(self) -> None:
        if self._crf_frame_id is not None:
            self._world_T_crf = pin.updateFramePlacement(self.model, self.data, self._crf_frame_id).copy()
            self._crf_R_world = crf_rotation(self._world_T_crf)
        else:  # CRF_R_World was set with the fixed pose
            assert self._crf_fixed is not None  # invariant: exactly one of the two is set
            self._world_T_crf = self._crf_fixed

    def require_updated(self) -> None:
        """Raise :class:`KinematicsNotUpdatedError` unless :meth:`update` has been called."""
        if self._q is None:
            raise KinematicsNotUpdatedError("call Arm.update(q) before querying poses or Jacobians")

    @property
    def q(self) -> np.ndarray:
        """``(nq,)`` configuration of the last :meth:`update` (a copy)."""
        self.require_updated()
        assert self._q is not None
        return self._q.copy()

    def frame_pose(self, name: str) -> pin.SE3:
        """``World_T_frame`` at the last updated configuration (placed on request, see the class doc)."""
        self.require_updated()
        return pin.updateFramePlacement(self.model, self.data, self.frame_id(name)).copy()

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
        """``k_R_World`` ``(3, 3)``: rotation from World axes to those of ``coords`` (never changed afterwards)."""
        if self._q is None:
            self.require_updated()
        if coords == "crf":
            return self._crf_R_world
        if coords == "mrf":
            return self.world_R_mrf.T
        if coords == "world":
            return IDENTITY3
        if coords == "base":
            return self.data.oMf[self._base_id].rotation.T.copy()
        if coords == "wrist":
            return self._world_R_wrist.T.copy()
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

    def integrate(self, q: np.ndarray, qdot: np.ndarray, dt: float) -> np.ndarray:
        """``(nq,)`` configuration after ``dt`` [s] at ``(nv,)`` rates ``qdot``: ``pinocchio.integrate``."""
        return pin.integrate(self.model, q, qdot * dt)

    def difference(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """``(nv,)`` tangent vector ``v`` with ``integrate(q0, v, 1) = q1``: ``pinocchio.difference``.

        For a continuous joint the shortest angle from ``q0`` to ``q1``, in ``[-pi, pi]`` [rad].
        """
        return pin.difference(self.model, q0, q1)

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """``(nq,)`` configuration with joint coordinates uniform inside the limits shrunk by ``margin``.

        Joints without a finite limit (continuous joints) draw their angle from
        ``[-pi + margin, pi - margin]`` [rad].
        """
        lo = np.where(np.isfinite(self.q_min), self.q_min, -np.pi) + margin
        hi = np.where(np.isfinite(self.q_max), self.q_max, np.pi) - margin
        theta = rng.uniform(lo, hi)
        return theta if self._plain else self._to_configuration(theta)

    def __repr__(self) -> str:
        sizes = f"nv={self.nv}" if self._plain else f"nq={self.nq}, nv={self.nv}"
        return f"Arm(name={self.name!r}, {sizes}, base={self.base_frame!r}, wrist={self.wrist_frame!r})"
