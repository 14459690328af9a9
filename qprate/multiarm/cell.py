"""A cell of n >= 2 arms holding one payload: one shared MRF, one CRF (paper section 3).

Frames (``docs/equations.md``, "Frames"): every arm ``i`` has its own ``Base_i`` and ``Wrist_i``; the
cell has one ``World``, one ``CRF`` (a fixed pose ``World_T_CRF``) and, in joint mode, one
``MRF`` rigid with the grasped payload. Each arm reaches the MRF through its own
``Wrist_i_T_MRF`` (set by :meth:`Cell.grasp` from the arm's forward kinematics and the MRF
pose in World) and stores it as its own MRF (:meth:`qprate.Arm.set_mrf`), so every arm turns
the one commanded MRF twist into its own wrist twist by Eq. 1 without knowing the others.

Calibration error makes the MRF *seen through* arm ``i``,
``World_T_MRF,i = World_T_Wrist_i(q_i) Wrist_i_T_MRF``, differ between arms. The
:class:`Divergence` is the largest pairwise difference (position [m], angle [rad]);
:meth:`Cell.reestimate` redefines the MRF as the mean pose over the arms (the Karcher mean
on SE3 with ``pin.log6`` / ``pin.exp6``) and every ``Wrist_i_T_MRF`` from it once the
divergence exceeds the tolerance, and logs a :class:`ReestimateRecord`.

Modes: ``"joint"`` (after :meth:`Cell.grasp`: one shared MRF and CRF) and ``"separate"``
(after :meth:`Cell.release`, and at construction: every arm has its own MRF and CRF and is
controlled as a single arm).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin

from .._checks import positive_scalar
from ..arm import Arm, as_se3
from ..errors import CellModeError, CellSizeError, DuplicateArmError, InputShapeError

try:  # the compiled per-step helpers (qprate/_native/motion.c); the NumPy code below without them
    from .._native import _kernel as _K
except ImportError:  # pragma: no cover - only without a compiled build
    _K = None

Mode = Literal["joint", "separate"]
_TWO_SQRT2 = 2.0 * math.sqrt(2.0)
logger = logging.getLogger("qprate.multiarm")


@dataclass(frozen=True)
class Divergence:
    """Largest pairwise disagreement of the MRF seen through the arms' forward kinematics.

    Attributes:
        position: ``max_ij |p_i - p_j|`` of the MRF origins in World [m].
        angle: ``max_ij angle(R_i^T R_j)`` of the MRF orientations [rad].
    """

    position: float
    angle: float

    def exceeds(self, position_tol: float, angle_tol: float) -> bool:
        """Whether either part is above its tolerance ([m], [rad])."""
        return self.position > position_tol or self.angle > angle_tol


@dataclass(frozen=True)
class ReestimateRecord:
    """One redefinition of the shared MRF.

    Attributes:
        t: time of the event [s] (the caller's clock).
        before: divergence that triggered it.
        after: divergence right after the redefinition (0 up to rounding).
        world_T_mrf_before: the MRF seen through the first arm before [SE3, m].
        world_T_mrf_after: the new MRF in World (mean over the arms) [SE3, m].
    """

    t: float
    before: Divergence
    after: Divergence
    world_T_mrf_before: pin.SE3
    world_T_mrf_after: pin.SE3


def mrf_jacobian(arm: Arm, out: np.ndarray | None = None) -> np.ndarray:
    """``(6, nv)`` Jacobian of the arm's MRF origin relative to Base, in World axes.

    The wrist Jacobian (World axes) shifted by Eq. 1 inverted: ``v_M = v_W + w x r`` with
    ``r`` from the wrist origin to the MRF origin in World, i.e. the action matrix of
    ``pin.SE3(I, -r)`` applied to ``J_Wrist``. Needs :meth:`qprate.Arm.update`.

    Args:
        arm: an updated arm.
        out: optional ``(6, nv)`` array written in place.
    """
    r = arm.world_T_wrist.rotation @ arm.wrist_T_mrf.translation
    jac = arm.jacobian("world")
    if out is None:
        out = np.empty_like(jac)
    # Rows of the action matrix of SE3(I, -r): v_M = J_v - [r]_x J_w, w_M = J_w.
    jv, jw = jac[:3], jac[3:]
    rx, ry, rz = float(r[0]), float(r[1]), float(r[2])
    np.subtract(jv[0], ry * jw[2] - rz * jw[1], out=out[0])
    np.subtract(jv[1], rz * jw[0] - rx * jw[2], out=out[1])
    np.subtract(jv[2], rx * jw[1] - ry * jw[0], out=out[2])
    out[3:] = jw
    return out


def se3_mean(poses: Sequence[pin.SE3], iterations: int = 8, tol: float = 1e-14) -> pin.SE3:
    """Karcher mean of poses on SE3: ``M <- M exp6(mean_i log6(M^-1 P_i))`` until stationary."""
    if len(poses) == 2:
        # Two poses: the midpoint of the geodesic, M = P_0 exp6(log6(P_0^-1 P_1) / 2), is the
        # stationary point of the iteration below (its first iterate).
        half = pin.log6(poses[0].actInv(poses[1])).vector
        half *= 0.5
        return poses[0] * pin.exp6(half)
    mean = poses[0].copy()
    for _ in range(iterations):
        step = np.mean([pin.log6(mean.actInv(p)).vector for p in poses], axis=0)
        mean = mean * pin.exp6(step)
        if np.linalg.norm(step) < tol:
            break
    return mean


def pair_divergence(dp: np.ndarray, dr: np.ndarray) -> Divergence:
    """:class:`Divergence` of two poses from ``dp = p_0 - p_1`` ``(3,)`` [m] and ``dr = R_0 - R_1`` ``(3, 3)``."""
    x, y, z = dp.tolist()
    d = dr.ravel()
    fro = math.sqrt(float(np.dot(d, d))) / _TWO_SQRT2
    return Divergence(math.sqrt(x * x + y * y + z * z), 2.0 * math.asin(min(fro, 1.0)))


def pose_divergence(poses: Sequence[pin.SE3]) -> Divergence:
    """:class:`Divergence` of a set of poses (vectorised over all pairs).

    Angles use ``2 asin(|R_i - R_j|_F / (2 sqrt 2))``, exact and well-conditioned near 0.
    """
    if len(poses) == 2:
        return pair_divergence(poses[0].translation - poses[1].translation, poses[0].rotation - poses[1].rotation)
    pos = np.array([p.translation for p in poses])
    rot = np.array([p.rotation for p in poses])
    dp = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    dr = np.linalg.norm(rot[:, None] - rot[None, :], axis=(-2, -1)) / (2.0 * np.sqrt(2.0))
    ang = 2.0 * np.arcsin(np.clip(dr, 0.0, 1.0))
    return Divergence(float(dp.max()), float(ang.max()))


class Cell:
    """n >= 2 arms, each on its own base, with one shared MRF on a payload and one CRF.

    Args:
        arms: the arms (distinct objects with distinct base frames).
        world_T_crf: the shared CRF in World (default World itself).
        position_tolerance: divergence of the MRF positions that triggers
            :meth:`reestimate` [m], > 0.
        angle_tolerance: divergence of the MRF orientations that triggers it [rad], > 0.
        name: label for logs.

    Raises:
        CellSizeError: fewer than two arms.
        DuplicateArmError: the same arm twice, or two arms with the same base frame name.
        InvalidParameterError / InputShapeError: bad tolerances or CRF pose.
    """

    def __init__(
        self,
        arms: Sequence[Arm],
        *,
        world_T_crf: pin.SE3 | None = None,
        position_tolerance: float = 1e-3,
        angle_tolerance: float = 1e-2,
        name: str = "cell",
    ) -> None:
        arms = tuple(arms)
        if len(arms) < 2:
            raise CellSizeError(f"a cell needs at least 2 arms; got {len(arms)}")
        for k, a in enumerate(arms):
            if not isinstance(a, Arm):
                raise InputShapeError(f"arms[{k}] must be a qprate.Arm; got {type(a).__name__}")
        ids = [id(a) for a in arms]
        if len(set(ids)) != len(ids):
            raise DuplicateArmError("the same Arm object appears twice in the cell; give each arm its own")
        bases = [a.base_frame for a in arms]
        dup = sorted({b for b in bases if bases.count(b) > 1})
        if dup:
            raise DuplicateArmError(
                f"arms of a cell must start from distinct base frames; {dup} is used by more than one arm"
            )
        crf = pin.SE3.Identity() if world_T_crf is None else as_se3(world_T_crf, "world_T_crf")
        self.position_tolerance = positive_scalar(position_tolerance, "position_tolerance")
        self.angle_tolerance = positive_scalar(angle_tolerance, "angle_tolerance")
        self.arms: tuple[Arm, ...] = arms
        self.n = len(arms)
        self.name = name
        self._world_T_crf = crf
        self._mode: Mode = "separate"
        self._own_mrf: list[pin.SE3] = [a.wrist_T_mrf for a in arms]
        self.events: list[ReestimateRecord] = []

    # ------------------------------------------------------------------ state
    @property
    def mode(self) -> Mode:
        """``"joint"`` (shared MRF, after :meth:`grasp`) or ``"separate"``."""
        return self._mode

    @property
    def world_T_crf(self) -> pin.SE3:
        """The shared CRF in World (a copy)."""
        return self._world_T_crf.copy()

    def wrist_T_mrf(self, i: int) -> pin.SE3:
        """Arm ``i``'s ``Wrist_i_T_MRF`` (its current MRF) [SE3, m]."""
        return self.arms[self._index(i)].wrist_T_mrf

    def update(self, q: Sequence[np.ndarray]) -> None:
        """Forward kinematics of every arm at ``q[i]`` (configurations ``(nq_i,)`` each, :meth:`qprate.Arm.update`).

        Raises:
            CellSizeError / InputShapeError / NonFiniteInputError: before any arm is updated.
        """
        qs = self.check_configurations(q, "q")
        for arm, qi in zip(self.arms, qs, strict=True):
            arm.update(qi)

    def check_configurations(self, q: Sequence[np.ndarray], name: str = "q") -> list[np.ndarray]:
        """Validate one ``(nq_i,)`` configuration per arm (:meth:`qprate.Arm.check_configuration`).

        Returns:
            The validated configurations as new float arrays (continuous joints' ``(cos, sin)``
            normalised).

        Raises:
            CellSizeError: not one configuration per arm.
            InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed configuration.
        """
        if (isinstance(q, np.ndarray) and q.ndim == 1) or not hasattr(q, "__iter__") or isinstance(q, (str, bytes)):
            raise CellSizeError(f"{name} must hold one configuration per arm ({self.n}); got {q!r:.60}")
        q = list(q)
        if len(q) != self.n:
            raise CellSizeError(f"{name} must hold one configuration per arm ({self.n}); got {len(q)}")
        return [a.check_configuration(qi, f"{name}[{k}]") for k, (a, qi) in enumerate(zip(self.arms, q,
                                                                                          strict=True))]

    # ------------------------------------------------------------------ grasp / release
    def grasp(self, world_T_mrf: pin.SE3, q: Sequence[np.ndarray] | None = None) -> None:
        """Enter joint mode: one MRF at ``world_T_mrf`` on the payload, one CRF.

        For every arm, ``Wrist_i_T_MRF = inv(World_T_Wrist_i(q_i)) World_T_MRF`` from its
        current forward kinematics, set as the arm's MRF; the arm's CRF becomes the cell's.
        The arms' MRFs before the grasp are kept and restored by :meth:`release`.

        Args:
            world_T_mrf: the payload MRF pose in World [SE3, m].
            q: one configuration per arm to update at first, or None to use the arms' last
                :meth:`~qprate.Arm.update`.

        Raises:
            InputShapeError / CellSizeError / KinematicsNotUpdatedError: before any change.
        """
        pose = as_se3(world_T_mrf, "world_T_mrf")
        qs = None if q is None else self.check_configurations(q, "q")
        if qs is not None:
            for arm, qi in zip(self.arms, qs, strict=True):
                arm.update(qi)
        wrists = [a.world_T_wrist for a in self.arms]  # raises KinematicsNotUpdatedError first
        if self._mode == "separate":
            self._own_mrf = [a.wrist_T_mrf for a in self.arms]
        for arm, w in zip(self.arms, wrists, strict=True):
            arm.set_mrf(w.actInv(pose))
            arm.set_crf(self._world_T_crf)
        self._mode = "joint"

    def release(self, mrfs: Sequence[pin.SE3 | str] | None = None,
                crfs: Sequence[pin.SE3 | str] | None = None) -> None:
        """Enter separate mode: every arm gets its own MRF and CRF again.

        Args:
            mrfs: per-arm ``Wrist_i_T_MRF`` (or frame names); default the MRFs the arms had
                before :meth:`grasp`.
            crfs: per-arm CRFs (``World_T_CRF`` or frame names); default the cell's CRF.

        Raises:
            CellSizeError: a sequence of the wrong length; FrameError / InputShapeError /
                NonFiniteInputError: an unknown frame or a malformed pose. Every entry is
                checked before any arm changes, so on error nothing changed.
        """
        for seq, what in ((mrfs, "mrfs"), (crfs, "crfs")):
            if seq is not None and (isinstance(seq, (str, bytes, pin.SE3)) or not hasattr(seq, "__len__")
                                    or len(seq) != self.n):
                raise CellSizeError(f"{what} must be a sequence of one entry per arm ({self.n}); got {seq!r:.80}")
        new_mrfs = list(self._own_mrf) if mrfs is None else [
            arm.mrf_pose(m) if isinstance(m, str) else as_se3(m, f"mrfs[{k}]")
            for k, (arm, m) in enumerate(zip(self.arms, mrfs, strict=True))
        ]
        new_crfs = None if crfs is None else [
            (arm.frame_id(c), c)[1] if isinstance(c, str) else as_se3(c, f"crfs[{k}]")
            for k, (arm, c) in enumerate(zip(self.arms, crfs, strict=True))
        ]
        for arm, m in zip(self.arms, new_mrfs, strict=True):
            arm.set_mrf(m)
        if new_crfs is not None:
            for arm, c in zip(self.arms, new_crfs, strict=True):
                arm.set_crf(c)
        self._mode = "separate"

    # ------------------------------------------------------------------ consistency
    def mrf_seen_by(self, i: int) -> pin.SE3:
        """``World_T_MRF`` through arm ``i``'s forward kinematics [SE3, m]."""
        return self.arms[self._index(i)].world_T_mrf

    def mrf_poses(self) -> list[pin.SE3]:
        """``World_T_MRF`` seen through every arm."""
        return [a.world_T_mrf for a in self.arms]

    def world_T_mrf(self) -> pin.SE3:
        """The cell's MRF estimate: the mean pose over the arms (Karcher mean on SE3)."""
        return se3_mean(self.mrf_poses())

    def world_T_mrf_into(self, rotation: np.ndarray, position: np.ndarray) -> None:
        """:meth:`world_T_mrf` written into ``World_R_MRF`` ``rotation`` (3, 3) and ``position`` (3,) [m].

        The same values to the last bit; for two arms computed in place from their kinematics of the
        last update (the compiled ``mrf_mean2``, no SE3 objects), the control cycle's hot path.

        Args:
            rotation: writable C-contiguous float64 ``(3, 3)`` array.
            position: writable C-contiguous float64 ``(3,)`` array.

        Raises:
            KinematicsNotUpdatedError: an arm was never updated.
        """
        if self.n == 2 and _K is not None and type(self).world_T_mrf is Cell.world_T_mrf:  # not overridden
            a, b = self.arms
            _K.mrf_mean2(a.world_R_wrist, a.world_p_wrist, a.wrist_R_mrf, a.mrf_offset,
                         b.world_R_wrist, b.world_p_wrist, b.wrist_R_mrf, b.mrf_offset, rotation, position)
            return
        mean = self.world_T_mrf()
        rotation[:] = mean.rotation
        position[:] = mean.translation

    def divergence(self) -> Divergence:
        """Largest pairwise disagreement of :meth:`mrf_seen_by` over the arms.

        Raises:
            CellModeError: in separate mode (there is no shared MRF).
        """
        self._require_joint("divergence")
        if self.n == 2 and _K is not None:  # compiled: the same floats from the arms' data in place
            a, b = self.arms
            pos, ang = _K.divergence2(a.world_R_wrist, a.world_p_wrist, a.wrist_M_mrf,
                                      b.world_R_wrist, b.world_p_wrist, b.wrist_M_mrf)
            return Divergence(pos, ang)
        if self.n == 2:  # from the arms' MRF poses of this update, in floats (no SE3 products)
            a, b = self.arms
            (ax, ay, az), (bx, by, bz) = a.world_p_mrf.tolist(), b.world_p_mrf.tolist()
            (r0, r1, r2), (s0, s1, s2) = a.world_R_mrf.tolist(), b.world_R_mrf.tolist()
            fro = 0.0
            for u, v in ((r0, s0), (r1, s1), (r2, s2)):
                dx, dy, dz = u[0] - v[0], u[1] - v[1], u[2] - v[2]
                fro += dx * dx + dy * dy + dz * dz
            dx, dy, dz = ax - bx, ay - by, az - bz
            return Divergence(math.sqrt(dx * dx + dy * dy + dz * dz),
                              2.0 * math.asin(min(math.sqrt(fro) / _TWO_SQRT2, 1.0)))
        return pose_divergence(self.mrf_poses())

    def reestimate(self, t: float | None = None, *, force: bool = False) -> ReestimateRecord | None:
        """Redefine the shared MRF when the divergence exceeds the tolerances.

        The new MRF is the mean pose over the arms (:func:`se3_mean`); every
        ``Wrist_i_T_MRF`` is recomputed from it, so the MRF seen through every arm agrees
        again. The event is appended to :attr:`events` and logged at INFO level on the
        ``qprate.multiarm`` logger.

        Args:
            t: time stamp of the record [s] (default ``time.monotonic()``).
            force: redefine even below the tolerances.

        Returns:
            The record, or None when nothing was done.

        Raises:
            CellModeError: in separate mode.
        """
        self._require_joint("reestimate")
        poses = self.mrf_poses()
        before = pose_divergence(poses)
        if not force and not before.exceeds(self.position_tolerance, self.angle_tolerance):
            return None
        mean = se3_mean(poses)
        for arm in self.arms:
            arm.set_mrf(arm.world_T_wrist.actInv(mean))
        after = pose_divergence(self.mrf_poses())
        rec = ReestimateRecord(time.monotonic() if t is None else float(t), before, after, poses[0], mean)
        self.events.append(rec)
        logger.info(
            "%s: MRF re-estimated at t=%.6g s: divergence %.3g m / %.3g rad -> %.3g m / %.3g rad",
            self.name, rec.t, before.position, before.angle, after.position, after.angle,
        )
        return rec

    def mrf_jacobians(self) -> list[np.ndarray]:
        """Every arm's ``(6, nv_i)`` MRF-origin Jacobian in World axes (:func:`mrf_jacobian`)."""
        return [mrf_jacobian(a) for a in self.arms]

    # ------------------------------------------------------------------ helpers
    def _index(self, i: int) -> int:
        if not isinstance(i, (int, np.integer)) or not -self.n <= int(i) < self.n:
            raise CellSizeError(f"arm index {i!r} out of range for a cell of {self.n} arms")
        return int(i) % self.n

    def _require_joint(self, what: str) -> None:
        if self._mode != "joint":
            raise CellModeError(f"{what} needs joint mode (a shared MRF); call Cell.grasp first")

    def __repr__(self) -> str:
        return f"Cell(name={self.name!r}, n={self.n}, mode={self._mode!r})"
