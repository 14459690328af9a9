"""Closed loop of a two-arm cell holding a welded beam in the MuJoCo plant (paper sections 3, 4).

Per control step at plant time ``t`` [s] (:meth:`BeamCellLoop.step`):

1. read both arms' encoders ``q_enc,i`` [rad]; the controller's joint angles are
   ``q_i = q_enc,i + delta_i`` (``delta_i`` the injected joint-zero calibration error, zero
   by default), and both arms' kinematics are updated at them (:meth:`Cell.update`);
2. read both F/T sensors ``F_S,i`` (S axes, about the S origin, the environment's wrench on
   the tool) and hand each to its arm's :class:`~qprate.sources.ForceSource`;
3. load balancing: ``F_p`` (the wrench the arms must apply to the beam, MRF axes about the
   MRF origin: minus the beam's weight at its centre of mass, :func:`payload_wrench` with
   the MRF orientation seen through the first arm) is distributed by the :class:`LoadBalancer`, and
   arm ``i``'s ``F_DES,i = G_i F_i`` (MRF axes, about the MRF origin) is set on its force
   source. The distribution is linear in ``F_p`` (no bounds), so its ``(n, 6, 6)`` map is
   computed once per MRF definition and applied per step;
4. the commanded twists: every arm gets the **same** shared MRF twist ``Xdot_MRF`` (CRF =
   World axes; from a :class:`SharedMotion`, i.e. a pose controller on the cell's MRF
   estimate with a feed-forward path, or any callable) **plus its own FMA correction**
   ``Xdot_F,i = K_F * (F_DES,i - F_MRF,i)``. Each force source's output is in the MRF axes
   of its arm; with the shared MRF these are the same axes up to calibration error, and
   the correction is rotated into CRF axes with that arm's own ``World_R_MRF,i`` before it
   is added. The corrections are *not* combined into one twist: as in the paper, FMA runs
   on each arm individually, so that each arm yields to the wrench it alone senses (this
   is what absorbs the calibration error of that arm's model), and the arms are therefore
   no longer commanded identically. Their difference is logged as ``twist_mismatch``
   (:class:`~qprate.multiarm.CellStepResult`);
5. each arm's :class:`~qprate.RateController` (those of a
   :class:`DistributedCellController`) resolves its twist at the measured ``q_i`` and
   integrates its commanded angles; the plant gets ``q_cmd,i - delta_i``; with
   ``auto_reestimate`` the cell re-estimates the MRF (:meth:`Cell.reestimate`) whenever the
   divergence exceeds its tolerances, and the grasp maps of the load balancer follow;
6. the plant advances one control period; the row is logged.

A :class:`~qprate.multiarm.StackedCellController` is not used here: its closed-chain
equalities force the arms' MRF twists to be equal, i.e. they would remove exactly the
per-arm FMA corrections that absorb the calibration error.

Logged per step (:class:`BeamLog`, preallocated): raw wrenches, the wrenches the tools apply
to the beam as the controller sees them (``F_MRF,i``) and as commanded (``F_DES,i``), the
plant-side forces on the beam in World axes, the squeeze force, the divergence, the MRF
pose error, the beam's plant pose and re-estimation flags.

**Squeeze (internal) force.** With ``f_i`` the force tool ``i`` applies to the beam (the
negative of the gravity-compensated sensed force), expressed in the beam's axes with the
plant's sensor and beam orientations, and ``u`` the unit vector from grasp 1 (left, beam
+x) to grasp 2 (right, beam -x), i.e. ``u = -x_beam``::

    squeeze = (f_1 . u - f_2 . u) / 2 = (f_2,x - f_1,x) / 2        [N]

the equal-and-opposite part of the two grasp forces along the line joining the grasps:
positive when the arms compress the beam, negative when they stretch it. A weight share
adds nothing to it while the beam is level (gravity has no component along the beam).

**Separate motion, release and re-grasp.** :meth:`BeamCellLoop.release` opens both welds in
the plant and switches the cell to separate mode (:meth:`Cell.release`): every arm's MRF is
then its own grasp frame (``{p}tool_tip``, :data:`GRASP_FRAMES`) and its CRF is World, and
the command of a step is an ``(2, 6)`` array, one MRF twist per arm (CRF axes), e.g. from a
:class:`SeparateMotion` (one pose controller per arm, with an optional joystick per arm).
Each arm's twist goes to its own resolver alone (step 4 without the shared twist; FMA, if on,
with ``F_DES,i = 0``: the arm yields to any contact, its tool weight compensated), so the
arms move independently. The grasp frames' poses at the release (controller side, from the
measured joints) are kept as :attr:`BeamCellLoop.grasp_poses`: where the beam's grasp points
are while it rests on its supports. :meth:`BeamCellLoop.grasp` re-attaches: the plant checks
that every tool tip is at its grasp point (:meth:`BeamScene.check_grasp`, else
:class:`~qprate.multiarm.beam_scene.GraspError` naming the arm and the distance, nothing
changed), welds at the current relative poses, and the shared MRF is re-defined from the
measured forward kinematics (the mean over the arms of ``World_T_Grasp_i(q_i) Grasp_i_T_MRF``
with the grasp geometry of the previous grasp), so the MRF seen through both arms agrees and
the first joint-mode command starts from the measured state (no jump in the commanded rates).

**Load transfer.** ``F_p`` carries :attr:`BeamCellLoop.load_scale` times the beam's weight
(1 after :meth:`BeamCellLoop.start`, 0 after a grasp). Ramping it smoothly from 1 to 0 before
a release lets FMA hand the beam's weight to its supports (the arms then release a beam they
no longer carry), and from 0 to 1 after a grasp lets the arms take it back; either way the
servos and the F/T readings change gradually instead of in one step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .._checks import as_array, positive_scalar
from ..arm import Arm
from ..errors import CellModeError, CellSizeError, InputShapeError, InvalidParameterError
from ..models import load_arm, model_path
from ..sources.base import change_coords
from ..sources.force import ForceSource
from ..sources.joystick import JoystickSource
from .beam_scene import BEAM_GRASPS, BEAM_MASS, PREFIXES, BeamScene
from .cell import Cell, Divergence, se3_mean
from .distributed import DistributedCellController, check_twists, finish_step
from .load_balance import LoadBalancer, payload_wrench
from .result import CellStepResult

#: Default FMA gains ``K_F``: forces [m/(N s)], moments [1/(N m s)].
DEFAULT_FMA_GAINS = np.array([0.002, 0.002, 0.002, 0.01, 0.01, 0.01])

#: Each arm's grasp frame (its MRF in separate mode), in the order of ``PREFIXES``.
GRASP_FRAMES = tuple(f"{p}tool_tip" for p in PREFIXES)

#: ``command(t, cell)``: the MRF twist(s) of a step, CRF axes [m/s, rad/s]: ``(6,)`` shared
#: in joint mode, ``(2, 6)`` one per arm in separate mode.
SharedCommand = Callable[[float, Cell], np.ndarray]


# ---------------------------------------------------------------------------- calibration
@dataclass(frozen=True)
class CalibrationError:
    """Differences between the controller's model of the cell and the plant.

    Attributes:
        base_offsets: ``(2, 3)`` per arm, where the controller believes the base is minus
            where it is, in World axes [m] (applied to the Pinocchio model copy).
        joint_offsets: ``(2, 7)`` per arm, joint-zero errors [rad]: the controller's angle
            is the encoder reading plus this.
    """

    base_offsets: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    joint_offsets: np.ndarray = field(default_factory=lambda: np.zeros((2, 7)))


def miscalibrated_arm(prefix: str, base_offset: Sequence[float] = (0.0, 0.0, 0.0), *,
                      name: str | None = None) -> Arm:
    """A dual_panda arm whose base is displaced by ``base_offset`` (World axes) [m].

    The full URDF model is loaded, then the placement of the arm's first joint and of its
    ``{prefix}base`` frame (both children of the fixed World) are translated by the offset,
    so the whole arm model is shifted rigidly, as a base calibration error would.
    """
    model = pin.buildModelFromUrdf(str(model_path("dual_panda", "urdf")))
    d = np.asarray(base_offset, dtype=float)
    jid = model.getJointId(f"{prefix}joint1")
    if model.parents[jid] != 0:
        raise CellSizeError(f"joint {prefix}joint1 must hang from the fixed World")
    model.jointPlacements[jid] = pin.SE3(np.eye(3), d) * model.jointPlacements[jid]
    fid = model.getFrameId(f"{prefix}base")
    frame = model.frames[fid]
    frame.placement = pin.SE3(np.eye(3), d) * frame.placement
    model.frames[fid] = frame
    label = name if name is not None else f"dual_panda:{prefix.rstrip('_')}"
    return Arm(model, f"{prefix}base", f"{prefix}wrist", name=label)


# ---------------------------------------------------------------------------- load shares
def beam_weights(shares: Sequence[float], length: float = 0.4) -> list[np.ndarray]:
    """``W_i = diag(1, 1, 1, 1/l^2, 1/l^2, 1/l^2) / s_i`` for relative shares ``s_i`` > 0.

    Forces [1/N^2] and moments [1/(N m)^2] are weighted alike over the length scale
    ``l`` [m] (the grasp lever arm), and arm ``i``'s weight falls with its share.
    """
    scale = np.array([1.0, 1.0, 1.0, 1.0 / length**2, 1.0 / length**2, 1.0 / length**2])
    return [np.diag(scale / positive_scalar(s, "share")) for s in shares]


def vertical_shares(balancer: LoadBalancer, f_p: np.ndarray, world_R_payload: np.ndarray) -> np.ndarray:
    """``(n,)`` fraction of the total vertical force each arm supplies (unbounded optimum)."""
    dist = balancer.solve_closed_form(f_p)
    fz = (world_R_payload @ dist.payload_wrenches[:, :3].T)[2]
    return fz / fz.sum()


def weights_for_vertical_share(payload_T_grasps: Sequence[pin.SE3], share: float, mass: float,
                               com: np.ndarray, length: float = 0.4) -> tuple[list[np.ndarray], float]:
    """Weights :func:`beam_weights` ``(s, 1 - s)`` whose optimum gives arm 1 exactly ``share`` of the weight.

    With grasps that can transmit moments, any split of the vertical load between two
    grasps is statically admissible (the difference is carried by grasp moments), but the
    weighted optimum's split is not ``s : 1 - s`` itself, because the moments it needs are
    also weighted. The relative weight ``s`` is found by bisection (the split is monotonic
    in ``s``) for the level payload (``World_R_P = I``).

    Returns:
        The two weights and ``s``.
    """
    f_p = payload_wrench(mass, com)
    lo, hi = 1e-3, 1.0 - 1e-3
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        got = vertical_shares(LoadBalancer(payload_T_grasps, beam_weights((mid, 1.0 - mid), length)), f_p,
                              np.eye(3))[0]
        lo, hi = (mid, hi) if got < share else (lo, mid)
    s = 0.5 * (lo + hi)
    return beam_weights((s, 1.0 - s), length), s


# ---------------------------------------------------------------------------- shared command
def minimum_jerk(tau: float) -> tuple[float, float]:
    """Minimum-jerk profile ``s(tau)`` and ``ds/dtau`` on ``tau`` in [0, 1] (clipped)."""
    x = min(max(tau, 0.0), 1.0)
    return 10 * x**3 - 15 * x**4 + 6 * x**5, 30 * x**2 - 60 * x**3 + 30 * x**4


class SharedMotion:
    """The shared MRF twist: a minimum-jerk path from a start pose to a goal, plus pose feedback.

    ``Xdot_MRF = Xdot_path(t) + K_P * e``, with ``e = (p_des - p, R log3(R^T R_des))`` the
    pose error of the cell's MRF estimate (:meth:`Cell.world_T_mrf`, the mean over the arms)
    to the path pose, in CRF = World axes (the ``"log"`` mode of
    :class:`~qprate.sources.PositionSource`).

    Args:
        start: ``World_T_MRF`` at ``t0`` [SE3, m].
        goal: ``World_T_MRF`` at ``t0 + duration`` [SE3, m].
        t0: start time of the motion [s].
        duration: [s], > 0.
        gains: ``K_P`` (6,) [1/s].

    The path interpolates position linearly and orientation along the World-axes
    rotation ``R_goal R_start^T`` (geodesic), both with the minimum-jerk profile.
    """

    def __init__(self, start: pin.SE3, goal: pin.SE3, t0: float, duration: float,
                 gains: float | np.ndarray = 2.0) -> None:
        self.start, self.goal = start.copy(), goal.copy()
        self.t0 = float(t0)
        self.duration = positive_scalar(duration, "duration")
        self.gains = np.broadcast_to(np.asarray(gains, dtype=float), (6,)).copy()
        self._dp = goal.translation - start.translation
        self._w = pin.log3(goal.rotation @ start.rotation.T)
        self.error = np.zeros(6)
        self._out = np.zeros(6)

    def pose(self, t: float) -> tuple[pin.SE3, np.ndarray]:
        """Path pose ``World_T_DES(t)`` and its twist (World axes, of the MRF origin) [m, m/s, rad/s]."""
        s, ds = minimum_jerk((t - self.t0) / self.duration)
        rot = pin.exp3(s * self._w) @ self.start.rotation
        pose = pin.SE3(rot, self.start.translation + s * self._dp)
        rate = ds / self.duration
        return pose, np.concatenate([rate * self._dp, rate * self._w])

    def twist(self, t: float, current: pin.SE3) -> np.ndarray:
        """The twist at ``t`` for an MRF at ``current`` (``World_T_MRF``) [m/s, rad/s].

        Also sets :attr:`error`, ``(6,)``: the pose error to the path pose (World axes) [m, rad].
        The returned array is reused by the next call.
        """
        des, ff = self.pose(t)
        e = self.error
        e[:3] = des.translation - current.translation
        e[3:] = current.rotation @ pin.log3(current.rotation.T @ des.rotation)
        np.multiply(self.gains, e, out=self._out)
        self._out += ff
        return self._out

    def __call__(self, t: float, cell: Cell) -> np.ndarray:
        """The shared twist at ``t`` for the cell's current MRF estimate [m/s, rad/s]."""
        return self.twist(t, cell.world_T_mrf())


def hold(pose: pin.SE3, gains: float | np.ndarray = 2.0) -> SharedMotion:
    """A :class:`SharedMotion` that keeps the MRF at ``pose``."""
    return SharedMotion(pose, pose, 0.0, 1.0, gains)


class SeparateMotion:
    """Separate-mode command: one pose controller (and optional joystick) per arm, on its own MRF.

    Arm ``i``'s twist is ``Xdot_i = Xdot_path,i(t) + K_P e_i (+ K_HC u_i)``: the law of
    :class:`SharedMotion` from ``starts[i]`` to ``goals[i]`` applied to the arm's own MRF
    ``World_T_MRF,i`` (its grasp frame after a release), plus, when ``joysticks[i]`` is
    given, that joystick's contribution rotated into CRF axes. Nothing couples the arms.

    Args:
        starts: per arm, ``World_T_MRF,i`` at ``t0`` [SE3, m].
        goals: per arm, the goal ``World_T_MRF,i`` at ``t0 + duration`` [SE3, m].
        t0: start time [s].
        duration: path duration [s], > 0 (the same for every arm).
        gains: ``K_P`` (6,) [1/s], or one (6,) per arm as ``(n, 6)``.
        joysticks: per arm, a :class:`~qprate.sources.JoystickSource` or None (default none).

    Raises:
        CellSizeError: per-arm sequences of different lengths.
        InputShapeError / InvalidParameterError: bad gains or duration.
    """

    def __init__(self, starts: Sequence[pin.SE3], goals: Sequence[pin.SE3], t0: float, duration: float,
                 gains: float | np.ndarray = 2.0,
                 joysticks: Sequence[JoystickSource | None] | None = None) -> None:
        starts, goals = list(starts), list(goals)
        n = len(starts)
        joys = [None] * n if joysticks is None else list(joysticks)
        if len(goals) != n or len(joys) != n or n == 0:
            raise CellSizeError(f"starts, goals and joysticks need one entry per arm; got {n}, {len(goals)}, "
                                f"{len(joys)}")
        g = np.asarray(gains, dtype=float)
        g = as_array(np.broadcast_to(g, (n, 6)) if g.ndim < 2 else g, (n, 6), "gains")
        if np.any(g < 0.0):
            raise InvalidParameterError("gains K_P must be >= 0")
        for k, js in enumerate(joys):
            if js is not None and not isinstance(js, JoystickSource):
                raise InputShapeError(f"joysticks[{k}] must be a JoystickSource or None")
        self.n = n
        self.motions = [SharedMotion(a, b, t0, duration, gi) for a, b, gi in zip(starts, goals, g, strict=True)]
        self.joysticks = joys
        #: ``(n, 6)`` per arm, the pose error of its MRF to its path pose (World axes) [m, rad].
        self.errors = np.zeros((n, 6))
        #: ``(n, 6)`` per arm, the joystick contribution of the last call (CRF axes) [m/s, rad/s].
        self.joystick_rates = np.zeros((n, 6))
        self._out = np.zeros((n, 6))

    @property
    def goals(self) -> list[pin.SE3]:
        """Per arm, the goal ``World_T_MRF,i`` [SE3, m] (copies)."""
        return [m.goal.copy() for m in self.motions]

    def goal_errors(self, cell: Cell) -> np.ndarray:
        """``(n, 2)`` per arm, distance [m] and rotation angle [rad] of its MRF to its goal (last update)."""
        out = np.empty((self.n, 2))
        for i, (arm, m) in enumerate(zip(cell.arms, self.motions, strict=True)):
            cur = arm.world_T_mrf
            out[i, 0] = float(np.linalg.norm(m.goal.translation - cur.translation))
            out[i, 1] = float(np.linalg.norm(pin.log3(cur.rotation.T @ m.goal.rotation)))
        return out

    def __call__(self, t: float, cell: Cell) -> np.ndarray:
        """``(n, 6)`` the arms' twists at ``t`` [m/s, rad/s], CRF axes (reused by the next call).

        Raises:
            CellModeError: the cell is in joint mode (its arms share one MRF).
        """
        if cell.mode != "separate":
            raise CellModeError("SeparateMotion needs separate mode (one MRF per arm); release first")
        for i, (arm, m, js) in enumerate(zip(cell.arms, self.motions, self.joysticks, strict=True)):
            self._out[i] = m.twist(t, arm.world_T_mrf)
            self.errors[i] = m.error
            if js is not None:
                out = js.contribution(arm, t)
                self.joystick_rates[i] = change_coords(arm, out.rate, out.coords, "crf") if out.valid else 0.0
                self._out[i] += self.joystick_rates[i]
        return self._out


class ScriptedTwist:
    """An open-loop shared MRF twist: per axis ``A_j (2 pi / P_j) sin(2 pi t / P_j)`` (World axes).

    Integrated alone, axis ``j`` moves by ``A_j (1 - cos(2 pi t / P_j))`` (linear axes [m],
    angular axes [rad], rotations about World axes through the MRF origin), i.e. it starts
    at rest from the grasp pose and returns to it every period.

    Args:
        amplitudes: ``(6,)`` ``A`` [m, rad].
        periods: ``(6,)`` ``P`` [s], > 0.
        t0: time the motion starts [s] (zero twist before).
    """

    def __init__(self, amplitudes: np.ndarray, periods: np.ndarray, t0: float = 0.0) -> None:
        self.amplitudes = np.asarray(amplitudes, dtype=float).reshape(6)
        self.periods = np.asarray(periods, dtype=float).reshape(6)
        if np.any(~(self.periods > 0.0)):
            raise CellSizeError("periods must be > 0")
        self.t0 = float(t0)
        self._w = 2.0 * np.pi / self.periods
        self._out = np.zeros(6)

    def __call__(self, t: float, cell: Cell) -> np.ndarray:
        """The twist at ``t`` [m/s, rad/s] (the cell is not used: open loop)."""
        tau = max(t - self.t0, 0.0)
        np.multiply(self._w, tau, out=self._out)
        np.sin(self._out, out=self._out)
        self._out *= self.amplitudes * self._w
        return self._out


# ---------------------------------------------------------------------------- log
class BeamLog:
    """Preallocated per-step records of a :class:`BeamCellLoop` (rows ``0..count-1`` filled).

    Attributes (N rows, 2 arms):
        time: (N,) plant time of the measurement [s].
        wrench_S: (N, 2, 6) raw F/T readings (S axes, about S; environment on tool) [N, N m].
        f_mrf: (N, 2, 6) ``F_MRF,i``: wrench tool i applies to the beam, MRF axes about the MRF
            origin, gravity-compensated, controller side [N, N m].
        f_des: (N, 2, 6) ``F_DES,i`` commanded, same frame [N, N m].
        force_world: (N, 2, 3) force tool i applies to the beam, World axes, plant side [N].
        squeeze: (N,) squeeze force (module doc) [N].
        internal: (N, 3) ``(f_1 - f_2) / 2`` in beam axes, plant side [N].
        divergence: (N, 2) position [m] and angle [rad] of :meth:`Cell.divergence`.
        mrf_error: (N, 6) shared-command pose error (CRF axes) [m, rad] (zeros for a
            callable that is no :class:`SharedMotion`).
        beam_pos: (N, 3) plant beam centre in World [m].
        twist_mismatch: (N,) difference of the arms' commanded MRF twists [m/s, rad/s]
            (NaN in separate mode).
        reestimated: (N,) whether the MRF was re-estimated after the step.
        qdot: (N, 2, 7) commanded joint rates of the step [rad/s].
        joint: (N,) whether the cell was in joint mode (shared MRF) during the step.
        welded: (N,) whether both welds were active during the step (plant).
        load_scale: (N,) :attr:`BeamCellLoop.load_scale` of the step.
        arm_error: (N, 2, 6) separate mode: each arm's pose error to its own path pose
            (World axes) [m, rad] (zeros for a command that is no :class:`SeparateMotion`).
    """

    def __init__(self, steps: int) -> None:
        n = int(steps)
        self.time = np.zeros(n)
        self.wrench_S = np.zeros((n, 2, 6))
        self.f_mrf = np.zeros((n, 2, 6))
        self.f_des = np.zeros((n, 2, 6))
        self.force_world = np.zeros((n, 2, 3))
        self.squeeze = np.zeros(n)
        self.internal = np.zeros((n, 3))
        self.divergence = np.zeros((n, 2))
        self.mrf_error = np.zeros((n, 6))
        self.beam_pos = np.zeros((n, 3))
        self.twist_mismatch = np.zeros(n)
        self.reestimated = np.zeros(n, dtype=bool)
        self.qdot = np.zeros((n, 2, 7))
        self.joint = np.zeros(n, dtype=bool)
        self.welded = np.zeros(n, dtype=bool)
        self.load_scale = np.zeros(n)
        self.arm_error = np.zeros((n, 2, 6))
        self.count = 0

    def view(self, name: str) -> np.ndarray:
        """The filled rows of field ``name``."""
        return getattr(self, name)[: self.count]


# ---------------------------------------------------------------------------- loop
class BeamCellLoop:
    """dual_panda + welded beam in MuJoCo, controlled by the cell's distributed controller with FMA.

    Joint mode after :meth:`start` and :meth:`grasp` (one shared MRF on the beam), separate
    mode after :meth:`release` (one MRF per arm, its grasp frame); see the module doc.

    Args:
        scene: the plant (:class:`BeamScene`).
        q0: per arm, ``(7,)`` **true** start joint angles (plant) [rad], tools at the grasps.
        arms: the controller's two arms (left, right); default the nominal dual_panda arms
            (use :func:`miscalibrated_arm` for base errors).
        calibration: joint-zero errors (``joint_offsets``) applied between encoders and
            controller (its ``base_offsets`` are documentation of ``arms``).
        fma: run FMA on both arms (force sources enabled).
        k_f: FMA gains ``K_F`` (6,) [m/(N s), 1/(N m s)].
        weights: per arm ``W_i`` of the load balancer (default equal shares).
        resolver: ``"qp"`` or ``"reference"`` (per arm, see :class:`DistributedCellController`).
        auto_reestimate: re-estimate the MRF when the divergence exceeds the tolerances.
        position_tolerance / angle_tolerance: the cell's divergence tolerances [m, rad].
        steps: rows of the log.
    """

    def __init__(self, scene: BeamScene, q0: Sequence[np.ndarray], *, arms: Sequence[Arm] | None = None,
                 calibration: CalibrationError | None = None, fma: bool = True,
                 k_f: np.ndarray = DEFAULT_FMA_GAINS, weights: Sequence[np.ndarray] | None = None,
                 resolver: str = "qp", auto_reestimate: bool = True, position_tolerance: float = 1e-3,
                 angle_tolerance: float = 1e-2, steps: int = 10_000) -> None:
        self.scene = scene
        self.plant = scene.plant
        self.arms = tuple(arms) if arms is not None else tuple(load_arm("dual_panda", p) for p in PREFIXES)
        if len(self.arms) != 2:
            raise CellSizeError("the beam cell has two arms")
        self.calibration = calibration if calibration is not None else CalibrationError()
        self._delta = np.asarray(self.calibration.joint_offsets, dtype=float)
        self.q0 = [np.asarray(q, dtype=float).copy() for q in q0]
        self.cell = Cell(self.arms, position_tolerance=position_tolerance, angle_tolerance=angle_tolerance,
                         name="beam cell")
        self.forces = tuple(
            ForceSource.from_tool_load(s.tool, k_f, sensor=f"{p}ft_sensor", name=f"fma_{p.rstrip('_')}",
                                       timeout=None, enabled=fma)
            for s, p in zip(scene.sensors, PREFIXES, strict=True)
        )
        self.fma = bool(fma)
        #: Fraction of the beam's weight in ``F_p`` (joint mode) [-], in [0, 1]; see the module doc.
        self.load_scale = 1.0
        self._grasp_poses: list[pin.SE3] = []
        self.weights = weights
        self.resolver = resolver
        self.auto_reestimate = bool(auto_reestimate)
        self.dt = self.plant.control_period
        self.log = BeamLog(steps)
        self._idx = [self.plant.joint_index(a) for a in self.arms]
        self._jac = [np.empty((6, a.nv)) for a in self.arms]
        self._twists = np.zeros((2, 6))
        self._f_p = np.zeros(6)
        self._fdes = np.zeros((2, 6))
        #: ``(6,)`` extra wrench the arms are to apply to the beam on top of carrying it (MRF
        #: axes, about the MRF origin) [N, N m], e.g. an insertion force; added to ``F_p``
        #: before the load distribution. Zero by default.
        self.task_wrench = np.zeros(6)
        self.balancer: LoadBalancer | None = None
        self._share_map = np.zeros((2, 6, 6))
        self.mrf_com = np.zeros(3)
        self.controller: DistributedCellController | None = None
        self.last: CellStepResult | None = None

    # ------------------------------------------------------------------ set-up
    def controller_angles(self, i: int) -> np.ndarray:
        """Arm ``i``'s joint angles as the controller sees them: encoders + joint-zero error [rad]."""
        return self.plant.read_joints(self.arms[i]) + self._delta[i]

    def start(self) -> None:
        """Reset the plant at ``q0``, put the beam at the tools, weld it, and grasp in the cell.

        The shared MRF is defined from the controller's own forward kinematics: origin at the
        midpoint of the two ``{p}tool_tip`` frames, x from the right tip to the left one, z
        World-up made orthogonal to x. The beam's centre of mass is then 0.025 m below the MRF
        along its z (:data:`~qprate.multiarm.beam_scene.BEAM_GRASPS`), and the grasp frames
        ``MRF_T_Grasp_i`` are the tool tips seen from the MRF.
        """
        plant = self.plant
        full = plant.home()
        for idx, q in zip(self._idx, self.q0, strict=True):
            full[idx] = q
        plant.reset(full)
        self.scene.place_beam_at_tools()
        self.scene.grasp()
        plant.command(plant.read_joints())
        qs = [self.controller_angles(i) for i in range(2)]
        self.cell.update(qs)
        tips = [a.frame_pose(f"{p}tool_tip") for a, p in zip(self.arms, PREFIXES, strict=True)]
        x = tips[0].translation - tips[1].translation
        x /= np.linalg.norm(x)
        z = np.array([0.0, 0.0, 1.0]) - x[2] * x
        z /= np.linalg.norm(z)
        mrf = pin.SE3(np.column_stack([x, np.cross(z, x), z]), 0.5 * (tips[0].translation + tips[1].translation))
        self.cell.grasp(mrf)
        self.mrf_com = np.array([0.0, 0.0, -BEAM_GRASPS[0, 2]])
        self._payload_T_grasps = [mrf.actInv(t) for t in tips]
        self._rebalance()
        self.load_scale = 1.0
        self._grasp_poses = []
        self.controller = DistributedCellController(self.cell, self.resolver, self.dt, qs,
                                                    auto_reestimate=self.auto_reestimate)
        self.log.count = 0

    def _rebalance(self) -> None:
        """The balancer for the current MRF definition and its linear map ``F_p -> F_DES,i``."""
        self.balancer = LoadBalancer(self._payload_T_grasps, self.weights)
        cols = np.array([self.balancer.solve_closed_form(e).payload_wrenches for e in np.eye(6)])  # (6, n, 6)
        self._share_map[:] = cols.transpose(1, 2, 0)

    def set_weights(self, weights: Sequence[np.ndarray] | None) -> None:
        """Replace the load balancer's ``W_i`` (None: identity) and recompute the shares."""
        self.weights = weights
        if self.controller is not None:
            self._rebalance()

    @property
    def payload_T_grasps(self) -> list[pin.SE3]:
        """``MRF_T_Grasp_i`` of the current grasp (controller side) [SE3, m]."""
        return [p.copy() for p in self._payload_T_grasps]

    def move_mrf(self, mrf_T_new: pin.SE3) -> pin.SE3:
        """Redefine the shared MRF at ``MRF_T_new`` relative to the current one (same payload).

        The paper moves the one MRF between points of the payload (e.g. the ends of a beam)
        as the task needs. The new ``World_T_MRF`` is the cell's current estimate times
        ``mrf_T_new``; every arm's ``Wrist_i_T_MRF`` is set from it (:meth:`Cell.grasp`), the
        beam's centre of mass and the grasp frames are re-expressed in the new MRF, and the
        load balancer follows. :attr:`task_wrench` is left as it is (it is read in the new
        MRF's axes from then on).

        Args:
            mrf_T_new: the new MRF in the current MRF's frame [SE3, m].

        Returns:
            The new ``World_T_MRF`` [SE3, m].

        Raises:
            CellModeError: in separate mode (there is no shared MRF to move).
        """
        assert self.controller is not None, "call start() first"
        if self.cell.mode != "joint":
            raise CellModeError("move_mrf needs joint mode (a shared MRF on the grasped beam)")
        new = self.cell.world_T_mrf() * mrf_T_new
        self.cell.grasp(new)
        self.mrf_com = mrf_T_new.actInv(self.mrf_com)
        self._payload_T_grasps = [mrf_T_new.actInv(g) for g in self._payload_T_grasps]
        self._rebalance()
        return new

    # ------------------------------------------------------------------ modes
    @property
    def mode(self) -> str:
        """``"joint"`` (beam welded, one shared MRF) or ``"separate"`` (released, one MRF per arm)."""
        return self.cell.mode

    @property
    def grasp_poses(self) -> list[pin.SE3]:
        """Per arm, ``World_T_Grasp_i`` at the last :meth:`release` (controller side) [SE3, m] (copies).

        Where the arm's grasp frame was on the beam when it let go; empty before any release.
        """
        return [g.copy() for g in self._grasp_poses]

    def set_fma(self, on: bool) -> None:
        """Switch FMA (both arms' force sources) on or off from the next step."""
        self.fma = bool(on)
        for fs in self.forces:
            fs.enabled = self.fma

    def set_load_scale(self, scale: float) -> None:
        """Set :attr:`load_scale`, the fraction of the beam's weight the arms carry (joint mode) [-].

        Raises:
            InvalidParameterError: not a finite number in [0, 1] (nothing changed).
        """
        s = positive_scalar(scale, "load_scale", allow_zero=True)
        if s > 1.0:
            raise InvalidParameterError(f"load_scale must be in [0, 1]; got {s}")
        self.load_scale = s

    def release(self) -> list[pin.SE3]:
        """Let go of the beam: open both welds, and switch the cell to separate mode.

        Every arm's MRF becomes its grasp frame (:data:`GRASP_FRAMES`), its CRF stays World;
        the grasp frames' poses from the measured joints are kept (:attr:`grasp_poses`). The
        beam must rest on something (its supports) by then, and should have been unloaded
        (:attr:`load_scale` ramped to 0) so that nothing jumps. FMA stays as it is
        (:meth:`set_fma`); in separate mode its ``F_DES`` is zero.

        Returns:
            :attr:`grasp_poses`.

        Raises:
            CellModeError: not in joint mode, or :meth:`start` not called (nothing changed).
        """
        if self.controller is None or self.cell.mode != "joint":
            raise CellModeError("release needs the beam grasped (joint mode after start() or grasp())")
        self.cell.update([self.controller_angles(i) for i in range(2)])
        self.scene.release()
        self.cell.release(mrfs=GRASP_FRAMES)
        self._grasp_poses = [a.world_T_mrf for a in self.arms]
        self.load_scale = 0.0
        return self.grasp_poses

    def grasp(self, max_distance: float, max_angle: float) -> pin.SE3:
        """Re-attach the beam: check, weld, re-define the shared MRF from the measured state.

        1. The plant checks that every tool tip is within ``max_distance`` of its grasp site
           and ``max_angle`` of the nominal grasp orientation
           (:meth:`~qprate.multiarm.beam_scene.BeamScene.check_grasp`);
        2. both welds are activated at the current relative poses (no jump);
        3. the shared MRF: each arm's estimate ``World_T_Grasp_i(q_i) inv(MRF_T_Grasp_i)`` from
           its measured joints and the grasp geometry of the previous grasp (so the MRF is
           the same point of the beam as before), averaged over the arms (:func:`se3_mean`);
           every ``Wrist_i_T_MRF`` is set from it (:meth:`Cell.grasp`), the grasp frames
           ``MRF_T_Grasp_i`` are re-measured and the load balancer follows;
        4. :attr:`load_scale` is 0: the arms carry nothing yet (ramp it up to 1).

        Args:
            max_distance: the grasp check's distance tolerance [m], > 0.
            max_angle: its angle tolerance [rad], > 0.

        Returns:
            The new ``World_T_MRF`` [SE3, m].

        Raises:
            CellModeError: not in separate mode (nothing changed).
            GraspError: an arm's tool is out of tolerance; names the arm and the distance
                (nothing changed, nothing welded).
            InvalidParameterError: a tolerance that is not > 0.
        """
        if self.controller is None or self.cell.mode != "separate":
            raise CellModeError("grasp needs the beam released (separate mode after release())")
        self.scene.grasp(max_distance, max_angle)  # raises before welding anything
        qs = [self.controller_angles(i) for i in range(2)]
        self.cell.update(qs)
        tips = [a.world_T_mrf for a in self.arms]  # the grasp frames (separate mode)
        mrf = se3_mean([t * g.inverse() for t, g in zip(tips, self._payload_T_grasps, strict=True)])
        self.cell.grasp(mrf)
        self._payload_T_grasps = [mrf.actInv(t) for t in tips]
        self._rebalance()
        self.load_scale = 0.0
        return mrf.copy()

    def inject_mrf_error(self, i: int, error: pin.SE3) -> None:
        """Corrupt arm ``i``'s ``Wrist_i_T_MRF`` by ``error`` (right-multiplied, MRF axes) [SE3, m]."""
        arm = self.arms[i]
        arm.set_mrf(arm.wrist_T_mrf * error)

    # ------------------------------------------------------------------ stepping
    def step(self, shared: SharedCommand) -> CellStepResult:
        """One control period (module doc); appends a row to :attr:`log`.

        Args:
            shared: ``command(t, cell)``: joint mode, the shared MRF twist ``(6,)``;
                separate mode, one twist per arm ``(2, 6)`` (CRF axes) [m/s, rad/s].

        Raises:
            InputShapeError / NonFiniteInputError: a command of the wrong shape for the mode
                (before any arm is commanded).
        """
        assert self.controller is not None, "call start() first"
        plant, cell, log = self.plant, self.cell, self.log
        t = plant.time
        qs = [plant.read_joints(a) + d for a, d in zip(self.arms, self._delta, strict=True)]
        cell.update(qs)
        xs = check_twists(cell, shared(t, cell))  # (2, 6): the shared twist repeated, or one per arm
        k = log.count
        wrench = log.wrench_S[k]
        for i, (s, fs) in enumerate(zip(self.scene.sensors, self.forces, strict=True)):
            wrench[i] = s.read()
            fs.set_wrench(wrench[i], t)
        if cell.mode == "joint":
            # Load balancing: F_p in MRF axes for the current orientation, F_DES,i = map_i F_p.
            world_R_mrf = cell.arms[0].world_T_mrf.rotation
            self._f_p[:] = payload_wrench(BEAM_MASS, self.mrf_com, world_R_mrf)
            self._f_p *= self.load_scale
            self._f_p += self.task_wrench
            np.einsum("nij,j->ni", self._share_map, self._f_p, out=self._fdes)
        else:
            self._fdes[:] = 0.0  # nothing to carry: FMA only yields to contact
        for i, (arm, fs) in enumerate(zip(self.arms, self.forces, strict=True)):
            fs.set_desired(self._fdes[i])
            log.f_mrf[k, i] = fs.applied_wrench(arm)
            self._twists[i] = xs[i]
            if self.fma:
                out = fs.contribution(arm, t)
                self._twists[i] += change_coords(arm, out.rate, out.coords, "crf")
        ctl = self.controller
        results = [c.step(self._twists[i], "crf", qs[i]) for i, c in enumerate(ctl.controllers)]
        res = finish_step(cell, self._jac, results, tuple(r.qdot for r in results), "distributed", "",
                          self.auto_reestimate, t + self.dt)
        if res.reestimated:
            self._payload_T_grasps = self._grasps_after_reestimate()
            self._rebalance()
        for i, arm in enumerate(self.arms):
            plant.command(res.q_cmd[i] - self._delta[i], arm)
        self._record(k, t, res, shared)
        plant.step()
        self.last = res
        return res

    def _grasps_after_reestimate(self) -> list[pin.SE3]:
        mrf = self.cell.world_T_mrf()
        return [mrf.actInv(a.frame_pose(f"{p}tool_tip")) for a, p in zip(self.arms, PREFIXES, strict=True)]

    def _record(self, k: int, t: float, res: CellStepResult, shared: SharedCommand) -> None:
        log, sc = self.log, self.scene
        log.time[k] = t
        log.f_des[k] = self._fdes
        d = self.plant.data
        beam_R = d.xmat[sc.beam_body].reshape(3, 3)
        for i, s in enumerate(sc.sensors):
            world_R_s = d.site_xmat[s.site_id].reshape(3, 3)
            comp = s.tool.compensate(log.wrench_S[k, i], world_R_s.T)
            log.force_world[k, i] = -(world_R_s @ comp[:3])
        fb = log.force_world[k] @ beam_R  # (2, 3) beam axes
        log.internal[k] = 0.5 * (fb[0] - fb[1])
        log.squeeze[k] = 0.5 * (fb[1, 0] - fb[0, 0])
        div = res.divergence if res.divergence is not None else Divergence(np.nan, np.nan)
        log.divergence[k] = (div.position, div.angle)
        if isinstance(shared, SharedMotion):
            log.mrf_error[k] = shared.error
        elif isinstance(shared, SeparateMotion):
            log.arm_error[k] = shared.errors
        for i, qd in enumerate(res.qdot):
            log.qdot[k, i] = qd
        log.joint[k] = self.cell.mode == "joint"
        log.welded[k] = sc.grasped
        log.load_scale[k] = self.load_scale
        log.beam_pos[k] = d.xpos[sc.beam_body]
        log.twist_mismatch[k] = res.twist_mismatch
        log.reestimated[k] = res.reestimated
        log.count = k + 1

    def run(self, shared: SharedCommand, steps: int) -> BeamLog:
        """:meth:`step` ``steps`` times with the same shared command; returns the log."""
        for _ in range(int(steps)):
            self.step(shared)
        return self.log
