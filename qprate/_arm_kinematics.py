"""An :class:`~qprate.arm.Arm`'s kinematics at its last update: what it derives once per update, and Eq. 1.

After every :meth:`~qprate.arm.Arm.update` the quantities below are computed on first use and
kept until the next update, or until the MRF is redefined: the wrist Jacobian in World axes,
``World_R_MRF``, the MRF lever arm of Eq. 1 and the MRF origin (``docs/equations.md``, "Frames"
and Eq. 1). ``update_trusted`` (the control loop's) computes them all at once, in the compiled
call that also places the Wrist (``arm_update`` of ``qprate/_native/arm_step.c``, after Pinocchio's
``computeJointJacobians``: NumPy's operations in their order, the same floats to rounding). Each is a read-only
array that is never changed afterwards (the next update makes new ones), so a caller may keep it for the step's records.
Eq. 1 itself maps a commanded MRF twist to the wrist twist of the resolver's task
(:meth:`UpdatedKinematics.mrf_twist_to_wrist`, :meth:`UpdatedKinematics.task`).
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import attrgetter
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from ._checks import as_vector

if TYPE_CHECKING:
    from .arm import Coords

try:  # the compiled per-step helpers (qprate/_native/motion.c); Pinocchio's own calls without them
    from ._native import _kernel as _K
except ImportError:  # pragma: no cover - only without a compiled build
    _K = None

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def read_only(a: np.ndarray) -> np.ndarray:
    """``a`` with its write flag cleared (returned)."""
    a.setflags(write=False)
    return a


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


#: The read-only ``(3, 3)`` identity that :meth:`~qprate.arm.Arm.rotation_to` returns for World axes (and
#: for a CRF whose axes are World's), so that callers may skip a product with it.
IDENTITY3 = read_only(np.eye(3))


def crf_rotation(world_T_crf: pin.SE3) -> np.ndarray:
    """``CRF_R_World`` as a read-only array (:data:`IDENTITY3` itself for World-aligned axes)."""
    rot = world_T_crf.rotation
    return IDENTITY3 if np.array_equal(rot, IDENTITY3) else read_only(np.array(rot.T))


class UpdatedKinematics:
    """The per-update quantities of an arm (mixed into :class:`~qprate.arm.Arm`; see the module doc)."""

    model: pin.Model
    data: pin.Data
    _wrist_id: int
    _base_id: int
    _q: np.ndarray | None
    _wrist_R_mrf: np.ndarray
    _mrf_offset: np.ndarray

    def _init_derived(self) -> None:
        """Live views of the wrist pose in ``data`` (refreshed in place by every update), no derived values yet.

        Frame placements: an update computes those of the Wrist (:meth:`_place_frames`; a frame-attached CRF
        and a Base moved by a joint too); a Base on the universe never moves and is placed once here; every
        other frame is placed when it is asked for (``frame_pose``), from the joints of the last update.
        """
        model, data = self.model, self.data
        self._base_moves = model.frames[self._base_id].parentJoint != 0
        pin.updateFramePlacement(model, data, self._base_id)
        self._bind_views()
        self._updates = 0
        self._q_view: np.ndarray | None = None
        self._jac_world: np.ndarray | None = None
        self._wrist_key: bytes | None = None  # the rates of the kept wrist_twist_values answer
        self._wrist_twist: tuple[float, ...] = ()
        self._mrf_redefined()

    def _bind_views(self) -> None:
        """The live views into ``data`` the updates write and read (again after a copy or an unpickling)."""
        model, data = self.model, self.data
        # the Wrist's placement in place: its joint's placement (live views), its fixed placement on that joint
        frame = model.frames[self._wrist_id]
        joint, placed = data.oMi[frame.parentJoint], data.oMf[self._wrist_id]
        self._wrist_place = (joint.rotation, joint.translation, read_only(np.array(frame.placement.rotation)),
                             read_only(np.array(frame.placement.translation)), placed.rotation, placed.translation)
        self._joint_jacobians = data.J  # a live view: computeJointJacobians writes the joints' spatial Jacobian here
        wrist = self.data.oMf[self._wrist_id]
        self._world_R_wrist = wrist.rotation
        self._world_p_wrist = wrist.translation
        self._R_wrist_view = read_only(self._world_R_wrist.view())
        self._p_wrist_view = read_only(self._world_p_wrist.view())

    def __setstate__(self, state: dict) -> None:
        """A copy or an unpickled arm: its views are bound to its own (copied) ``data``."""
        self.__dict__.update(state)
        self._bind_views()
        self._mrf_offset_view = read_only(self._mrf_offset.view())  # a view of this arm's own offset again

    def _place_frames(self) -> None:
        """The frame placements every update computes: the Wrist, a moving Base (the CRF: ``_refresh_crf``).

        ``data.oMf`` of any other frame is brought up to date when it is read (``frame_pose``), so that an
        update does not place every frame of the model (the frames of a cell's other arms included).
        """
        pin.updateFramePlacement(self.model, self.data, self._wrist_id)
        if self._base_moves:
            pin.updateFramePlacement(self.model, self.data, self._base_id)

    def _updated(self) -> None:
        """Every update: forget what was derived from the previous kinematics (inline in ``update_trusted``)."""
        self._updates += 1
        self._jac_world = self._world_R_mrf = self._mrf_lever = self._lever = self._p_mrf = self._wrist_key = None
        self._values = None

    def _mrf_redefined(self) -> None:
        """Called by every MRF definition: forget what depends on ``Wrist_T_MRF``."""
        self._wrist_M_mrf = read_only(np.column_stack([self._wrist_R_mrf, self._mrf_offset]))
        self._world_R_mrf: np.ndarray | None = None
        self._mrf_lever: np.ndarray | None = None
        self._lever: tuple[float, float, float] | None = None
        self._p_mrf: np.ndarray | None = None
        self._values: tuple[np.ndarray, ...] | None = None

    def require_updated(self) -> None:  # pragma: no cover - Arm's own
        raise NotImplementedError

    def rotation_to(self, coords: Coords) -> np.ndarray:  # pragma: no cover - Arm's own
        raise NotImplementedError

    def jacobian(self, coords: Coords = "world", frame: str | None = None) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    wrist_R_mrf = property(attrgetter("_wrist_R_mrf"), doc="``(3, 3)`` read-only ``Wrist_R_MRF`` of the current "
                           "MRF definition (a new array at every redefinition).")
    wrist_M_mrf = property(attrgetter("_wrist_M_mrf"), doc="``(3, 4)`` read-only ``[Wrist_R_MRF | Wrist_p_MRF]`` "
                           "[-, m] of the current MRF definition: a new array at every redefinition "
                           "(:meth:`~qprate.arm.Arm.set_mrf`), never changed in place.")

    # getters compiled (operator.attrgetter: no Python frame per read), for the per-step readers
    update_count = property(attrgetter("_updates"), doc="How many times the arm has been updated (an int): the key "
                            "of per-update caches.")

    @property
    def q_view(self) -> np.ndarray:
        """``(nq,)`` configuration of the last update as a read-only view (changed by the next update)."""
        if self._q is None:
            self.require_updated()
        view = self._q_view
        if view is None or view.base is not self._q:
            assert self._q is not None
            view = self._q_view = read_only(self._q.view())
        return view

    @property
    def world_jacobian(self) -> np.ndarray:
        """``(6, nv)`` read-only Jacobian of the Wrist origin relative to Base, World axes, at the last update.

        The value of :meth:`~qprate.arm.Arm.jacobian` ``("world")``, computed once per update.
        """
        jac = self._jac_world
        if jac is None:
            if self._q is None:
                self.require_updated()
            jac = self._jac_world = read_only(pin.getFrameJacobian(self.model, self.data, self._wrist_id, _LWA))
        return jac

    @property
    def update_values(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(world_jacobian, world_R_mrf, mrf_lever, world_p_mrf)`` of the last update, in one tuple.

        The same read-only arrays as the four properties (:attr:`world_jacobian`, :attr:`world_R_mrf`,
        :attr:`mrf_lever`, :attr:`world_p_mrf`): the per-step readers' one attribute access.
        """
        got = self._values
        if got is None:
            got = self._values = (self.world_jacobian, self.world_R_mrf, self.mrf_lever, self.world_p_mrf)
        return got

    @property
    def world_R_wrist(self) -> np.ndarray:
        """``(3, 3)`` ``World_R_Wrist`` at the last update: a read-only view, refreshed in place by every update."""
        if self._q is None:
            self.require_updated()
        return self._R_wrist_view

    @property
    def world_p_wrist(self) -> np.ndarray:
        """``(3,)`` Wrist origin in World [m] at the last update: a read-only view, refreshed by every update."""
        if self._q is None:
            self.require_updated()
        return self._p_wrist_view

    @property
    def world_R_mrf(self) -> np.ndarray:
        """``(3, 3)`` read-only ``World_R_MRF = World_R_Wrist Wrist_R_MRF`` at the last update."""
        rot = self._world_R_mrf
        if rot is None:
            rot = self._mrf_frame()[0]
        return rot

    @property
    def mrf_lever(self) -> np.ndarray:
        """``(3,)`` read-only ``r = World_R_Wrist Wrist_p_MRF``: wrist origin to MRF origin, World axes [m].

        The lever arm of Eq. 1 (``docs/equations.md``) at the last update.
        """
        r = self._mrf_lever
        if r is None:
            r = self._mrf_frame()[1]
        return r

    def _mrf_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """``World_R_MRF`` and the lever arm from one product ``World_R_Wrist [Wrist_R_MRF | Wrist_p_MRF]``."""
        if self._q is None:
            self.require_updated()
        both = read_only(np.dot(self._world_R_wrist, self._wrist_M_mrf))  # (3, 4); its views are read-only too
        self._world_R_mrf, self._mrf_lever = both[:, :3], both[:, 3]
        return self._world_R_mrf, self._mrf_lever

    @property
    def world_p_mrf(self) -> np.ndarray:
        """``(3,)`` read-only MRF origin in World [m] at the last update (wrist origin plus :attr:`mrf_lever`)."""
        p = self._p_mrf
        if p is None:
            p = self._p_mrf = read_only(np.add(self._world_p_wrist, self.mrf_lever))
        return p

    def mrf_twist(self, qdot: np.ndarray) -> np.ndarray:
        """``(6,)`` ``J_MRF qdot``: the twist of the MRF origin relative to Base, World axes [m/s, rad/s].

        The wrist twist of the ``(nv,)`` float64 rates ``qdot`` (:attr:`world_jacobian`) shifted to the
        MRF origin by Eq. 1 inverted, ``v_M = v_W + w x r`` (:attr:`mrf_lever`), at the last update; a new array.
        """
        return np.array(self.mrf_twist_values(qdot))

    def wrist_twist_values(self, qdot: np.ndarray) -> tuple[float, ...]:
        """``J_W qdot`` as six floats: the wrist twist of ``(nv,)`` float64 rates, World axes [m/s, rad/s].

        The last answer is kept for the same rates (a step asks for the twist of its rates several
        times: the safety layer's checks before and after its filters, the speed cap) until the
        next update.
        """
        key = qdot.tobytes()
        if key == self._wrist_key:
            return self._wrist_twist
        out = tuple(np.dot(self.world_jacobian, qdot).tolist())
        self._wrist_key, self._wrist_twist = key, out
        return out

    def mrf_twist_values(self, qdot: np.ndarray) -> tuple[float, ...]:
        """:meth:`mrf_twist` as six floats ``(v_x, v_y, v_z, w_x, w_y, w_z)``."""
        vx, vy, vz, wx, wy, wz = self.wrist_twist_values(qdot)
        lever = self._lever
        if lever is None:
            lever = self._lever = tuple(self.mrf_lever.tolist())
        rx, ry, rz = lever
        return vx + (wy * rz - wz * ry), vy + (wz * rx - wx * rz), vz + (wx * ry - wy * rx), wx, wy, wz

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
        # SE3(R, p).act((v, w)) = (R v + p x R w, R w); with p = r in out axes this is Eq. 1.
        shift = pin.SE3(out_R_in, self.rotation_to(coords_out) @ self.mrf_lever)
        return shift.act(pin.Motion(x)).vector

    def task(self, xdot_mrf: np.ndarray, coords: Coords = "crf") -> TwistTask:
        """Build the resolver's task from a commanded MRF twist expressed in ``coords``."""
        target = self.mrf_twist_to_wrist(xdot_mrf, coords_in=coords, coords_out=coords)
        return TwistTask(self.jacobian(coords), target, coords)
