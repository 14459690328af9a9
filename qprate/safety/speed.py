"""Cartesian speed cap on tool points (ISO 10218-1 reduced speed: 250 mm/s by default).

A tool point ``P`` is a frame of the arm (rigid with any link) and an offset ``o`` in that
frame's axes [m]. Its linear velocity relative to Base, in World axes, is

    v_P = J_P qdot,     J_P = J_v - [R o]_x J_w              ((3, nv), [m/s per rad/s])

with ``(J_v; J_w)`` the frame's Jacobian in World axes (:meth:`qprate.Arm.jacobian`) and
``R`` the frame's orientation in World. The cap scales the joint rates uniformly,

    qdot' = s qdot,     s = min(1, v_max / max_P |J_P qdot|),

which keeps the direction of every point's motion (and of the resolved twist) and, since
the joint-rate box of a step contains zero whenever the commanded angles are inside the
position limits, keeps ``qdot'`` inside the position and velocity bounds. The cap is on the
instantaneous speed at the configuration the kinematics were updated at; the chord speed
``|p(q + qdot' dt) - p(q)| / dt`` differs from it by second-order terms in ``dt``; given the
angles the rates are integrated from and the period, :meth:`SpeedCap.scale` reduces ``s``
until the chord speed is also within ``v_max`` (the supervisor does this).

The chord speed is evaluated (two forward-kinematics passes) only when a bound cannot prove
it within ``v_max``. On a chain of revolute joints every second derivative of a point's
position is bounded by the reach ``R`` (an upper bound of the distance from any joint origin
of the chain to the point, in every configuration: the sum of the joint placements' lengths
after the first joint, the frame's placement and the offset), so with ``q_u`` the
configuration the kinematics were updated at,

    chord <= max_P |J_P(q_u) qdot| + R |qdot|_1 (|q - q_u|_1 + |qdot|_1 dt / 2)

(:meth:`SpeedCap.chord_bound`, with ``|x|_1 <= sqrt(nv) |x|_2``). Other chains always evaluate the chord.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .._checks import as_vector, positive_scalar
from .._fastmath import norm3
from ..arm import Arm
from ..errors import FrameError, InvalidParameterError

#: ISO 10218-1 reduced speed [m/s].
ISO_REDUCED_SPEED = 0.25


@dataclass(frozen=True)
class ToolPoint:
    """A point rigid with a frame of the arm.

    Attributes:
        frame: name of a frame of the arm's model.
        offset: ``(3,)`` position of the point in the frame's axes [m].
    """

    frame: str
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        if not isinstance(self.frame, str) or not self.frame:
            raise InvalidParameterError(f"ToolPoint.frame must be a frame name; got {self.frame!r}")
        object.__setattr__(self, "offset", as_vector(self.offset, 3, f"offset of tool point {self.frame!r}"))


#: Default points: the tool tip and the flange (used when the arm has them).
DEFAULT_POINTS: tuple[ToolPoint, ...] = (ToolPoint("tool_tip"), ToolPoint("flange"))


class SpeedCap:
    """Uniform scaling of the joint rates so that no tool point exceeds ``v_max``.

    Args:
        v_max: speed limit [m/s], > 0 (default 0.25, ISO 10218-1 reduced speed).
        points: the tool points; default :data:`DEFAULT_POINTS` (those the arm has; the
            Wrist origin when it has neither).

    Raises:
        InvalidParameterError / NonFiniteInputError: ``v_max <= 0`` or malformed points.
    """

    def __init__(self, v_max: float = ISO_REDUCED_SPEED, points: Sequence[ToolPoint] | None = None) -> None:
        self.v_max = positive_scalar(v_max, "v_max")
        self._explicit = points is not None
        pts = tuple(DEFAULT_POINTS if points is None else points)
        for k, p in enumerate(pts):
            if not isinstance(p, ToolPoint):
                raise InvalidParameterError(f"points[{k}] must be a ToolPoint; got {type(p).__name__}")
        if not pts:
            raise InvalidParameterError("points must name at least one tool point")
        self.points = pts
        self._resolved: dict[int, tuple[tuple[int, np.ndarray], ...]] = {}
        self._reach: dict[int, float | None] = {}
        # per model: (reach, the points' wrist-axes levers or None); per arm: (arm, update, World levers)
        self._model_info: dict[int, tuple[float | None, np.ndarray | None]] = {}
        self._world_levers: dict[int, tuple[Arm, int, list[list[float]]]] = {}
        self._jac = np.empty(0)
        self._data: dict[int, tuple[pin.Data, pin.Data]] = {}

    def points_for(self, arm: Arm) -> tuple[tuple[int, np.ndarray], ...]:
        """``(frame id, offset)`` of every point on ``arm`` (resolved once per model).

        A default point whose frame the arm lacks is looked up under the arm's prefix: the
        one frame named ``<prefix>_<frame>`` that moves rigidly with the arm's wrist
        (``left_tool_tip`` on the left arm of ``dual_panda``, whose model also holds the right
        arm's frames).

        Raises:
            FrameError: an explicitly given frame the arm does not have.
        """
        key = id(arm.model)
        got = self._resolved.get(key)
        if got is None:
            out = []
            for p in self.points:
                if arm.has_frame(p.frame):
                    out.append((arm.frame_id(p.frame), p.offset))
                elif self._explicit:
                    raise FrameError(f"tool point frame {p.frame!r} is not a frame of arm {arm.name!r}")
                else:
                    prefixed = _prefixed_frame(arm, p.frame)
                    if prefixed is not None:
                        out.append((arm.frame_id(prefixed), p.offset))
            if not out:
                out.append((arm.wrist_id, np.zeros(3)))
            got = self._resolved[key] = tuple(out)
            self._reach[key] = _reach(arm.model, got)
            self._model_info[key] = (self._reach[key], _wrist_levers(arm, got))
        return got

    def reach(self, arm: Arm) -> float | None:
        """The reach ``R`` of the module doc over the arm's points [m], or None unless their chains are revolute."""
        self.points_for(arm)
        return self._reach[id(arm.model)]

    def wrist_levers(self, arm: Arm) -> np.ndarray | None:
        """``(k, 3)`` each point's position from the wrist origin in Wrist axes [m] (read-only), or None.

        None unless every point is rigid with the wrist (then :meth:`speed_list` takes the point Jacobians).
        """
        self.points_for(arm)
        return self._model_info[id(arm.model)][1]

    def chord_bound(self, arm: Arm, q: np.ndarray, qdot: np.ndarray, dt: float, top: float) -> float:
        """Upper bound of :meth:`chord_speed` from the instantaneous speed ``top`` of ``qdot`` (module doc) [m/s].

        Args:
            arm: the arm, updated (its configuration is ``q_u``).
            q: ``(nq,)`` angles the rates are integrated from [rad].
            qdot: ``(nv,)`` joint rates [rad/s].
            dt: period [s].
            top: ``max_P |J_P qdot|`` at the arm's last update [m/s].

        Returns:
            The bound, or inf when the chain is not one of revolute joints.
        """
        self.points_for(arm)
        return _chord_bound(self._reach[id(arm.model)], arm, q, qdot, dt, top)

    def point_jacobians(self, arm: Arm) -> np.ndarray:
        """``(k, 3, nv)`` linear-velocity Jacobians of the points, World axes, at the arm's last update."""
        pts = self.points_for(arm)
        if self._jac.shape != (len(pts), 3, arm.nv):
            self._jac = np.empty((len(pts), 3, arm.nv))
        data = arm.data
        out = self._jac
        for i, (fid, off) in enumerate(pts):
            j = pin.getFrameJacobian(arm.model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            out[i] = j[:3]
            if np.count_nonzero(off):
                r = data.oMf[fid].rotation @ off
                jw = j[3:]
                # v_P = v_O + w x r = J_v qdot - [r]_x J_w qdot
                out[i, 0] -= r[1] * jw[2] - r[2] * jw[1]
                out[i, 1] -= r[2] * jw[0] - r[0] * jw[2]
                out[i, 2] -= r[0] * jw[1] - r[1] * jw[0]
        return out

    def speeds(self, arm: Arm, qdot: np.ndarray) -> np.ndarray:
        """``(k,)`` point speeds ``|J_P qdot|`` [m/s] at the arm's last update."""
        return np.array(self.speed_list(arm, qdot))

    def speed_list(self, arm: Arm, qdot: np.ndarray) -> list[float]:
        """:meth:`speeds` as a list.

        Points rigid with the wrist take the wrist twist ``(v, w) = J_W qdot`` shifted by their lever
        arms ``r_P`` (World axes, once per update): ``v_P = v + w x r_P``.
        """
        info = self._model_info.get(id(arm.model))
        if info is None:
            self.points_for(arm)
            info = self._model_info[id(arm.model)]
        return self._speed_list(arm, qdot, info[1])

    def _speed_list(self, arm: Arm, qdot: np.ndarray, levers: np.ndarray | None) -> list[float]:
        if levers is None:
            v = np.dot(self.point_jacobians(arm), qdot)  # (k, 3)
            return [norm3(row) for row in v.tolist()]
        got = self._world_levers.get(id(arm))
        if got is None or got[0] is not arm or got[1] != arm.update_count:
            got = self._world_levers[id(arm)] = (arm, arm.update_count, np.dot(levers, arm.world_R_wrist.T).tolist())
        vx, vy, vz, wx, wy, wz = arm.wrist_twist_values(qdot)
        out = []
        for rx, ry, rz in got[2]:
            ux, uy, uz = vx + (wy * rz - wz * ry), vy + (wz * rx - wx * rz), vz + (wx * ry - wy * rx)
            out.append(math.sqrt(ux * ux + uy * uy + uz * uz))
        return out

    def scale(self, arm: Arm, qdot: np.ndarray, q: np.ndarray | None = None,
              dt: float | None = None) -> tuple[float, np.ndarray]:
        """``(s, speeds before scaling)`` with ``s = min(1, v_max / max speed)``.

        With ``q`` (the ``(nv,)`` angles the rates are integrated from [rad]) and ``dt`` [s],
        ``s`` is further reduced until the chord speeds ``|p(q + s qdot dt) - p(q)| / dt`` of
        every point are also within ``v_max`` (the chord and the instantaneous speed differ
        by second-order terms; at most three corrections, each by the ratio of the excess).
        """
        s, sp = self.scale_list(arm, qdot, q, dt)
        return s, np.array(sp)

    def scale_list(self, arm: Arm, qdot: np.ndarray, q: np.ndarray | None = None,
                   dt: float | None = None) -> tuple[float, list[float]]:
        """:meth:`scale` with the speeds as a list."""
        info = self._model_info.get(id(arm.model))
        if info is None:
            self.points_for(arm)
            info = self._model_info[id(arm.model)]
        sp = self._speed_list(arm, qdot, info[1])
        top = max(sp)
        s = 1.0 if top <= self.v_max else self.v_max / top
        if q is None or dt is None or top == 0.0:
            return s, sp
        if _chord_bound(info[0], arm, q, s * qdot if s < 1.0 else qdot, dt, s * top) <= self.v_max * (1.0 - 1e-9):
            return s, sp  # the chord is within the cap: the loop below would not change s
        for _ in range(3):
            chord = self.chord_speed(arm, q, s * qdot, dt)
            if chord <= self.v_max:
                break
            s *= self.v_max / chord * (1.0 - 1e-12)
        return s, sp

    def chord_speed(self, arm: Arm, q: np.ndarray, qdot: np.ndarray, dt: float) -> float:
        """Largest ``|p(q + qdot dt) - p(q)| / dt`` over the points [m/s] (scratch kinematics)."""
        data = self._data.get(id(arm.model))
        if data is None:
            data = self._data[id(arm.model)] = (arm.model.createData(), arm.model.createData())
        d0, d1 = data
        pts = self.points_for(arm)
        pin.framesForwardKinematics(arm.model, d0, q)
        pin.framesForwardKinematics(arm.model, d1, pin.integrate(arm.model, q, qdot * dt))
        top = 0.0
        for fid, off in pts:
            delta = d1.oMf[fid].act(off) - d0.oMf[fid].act(off)
            top = max(top, float(np.sqrt(delta @ delta)) / dt)
        return top


def _chord_bound(reach: float | None, arm: Arm, q: np.ndarray, qdot: np.ndarray, dt: float, top: float) -> float:
    """:meth:`SpeedCap.chord_bound` for a chain of reach ``reach`` [m] (None: not all revolute, inf)."""
    if reach is None:
        return float("inf")
    # |x|_1 <= sqrt(nv) |x|_2 (sums of squares, no reduction over absolute values)
    rate2 = off2 = 0.0
    for x, a, b in zip(qdot.tolist(), q.tolist(), arm.q_view.tolist(), strict=True):
        rate2 += x * x
        off2 += (a - b) * (a - b)
    n = qdot.shape[0]
    rate = math.sqrt(n * rate2)
    return top + reach * rate * (math.sqrt(n * off2) + 0.5 * rate * dt)


def _reach(model: pin.Model, points: Sequence[tuple[int, np.ndarray]]) -> float | None:
    """The reach ``R`` of the module doc over ``points`` [m], or None unless every joint of their chains is revolute."""
    if model.nq != model.nv:
        return None
    reach = 0.0
    for fid, off in points:
        frame = model.frames[fid]
        total = float(np.linalg.norm(frame.placement.translation)) + float(np.linalg.norm(off))
        j = frame.parentJoint
        while j > 0:
            name = model.joints[j].shortname()
            if name not in ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned"):
                return None
            if model.parents[j] > 0:
                total += float(np.linalg.norm(model.jointPlacements[j].translation))
            j = model.parents[j]
        reach = max(reach, total)
    return reach


def _wrist_levers(arm: Arm, points: Sequence[tuple[int, np.ndarray]]) -> np.ndarray | None:
    """``(k, 3)`` each point's position from the wrist origin in Wrist axes [m]; None unless all are rigid with it."""
    model = arm.model
    wrist = model.frames[arm.wrist_id]
    if any(model.frames[fid].parentJoint != wrist.parentJoint for fid, _ in points):
        return None
    levers = np.array([wrist.placement.actInv(model.frames[fid].placement).act(off) for fid, off in points])
    levers.setflags(write=False)
    return levers


def _prefixed_frame(arm: Arm, frame: str) -> str | None:
    """The one frame ``<prefix>_<frame>`` of ``arm`` rigid with its wrist, or None."""
    suffix = "_" + frame
    found = [f.name for f in arm.model.frames if f.name.endswith(suffix) and arm.is_rigid_with_wrist(f.name)]
    return found[0] if len(found) == 1 else None
