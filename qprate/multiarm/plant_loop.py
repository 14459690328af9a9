"""Closed loop of a two-arm cell holding a welded beam in the MuJoCo plant (paper sections 3, 4).

Per control step at plant time ``t`` [s] (:meth:`BeamCellLoop.step`):

1. read both arms' encoders ``q_enc,i`` [rad]; the controller's joint angles are
   ``q_i = q_enc,i + delta_i`` (``delta_i`` the injected joint-zero calibration error, zero
   by default), and both arms' kinematics are updated at them (the controller's ``update``, step 5);
2. read both F/T sensors ``F_S,i`` (S axes, about the S origin, the environment's wrench on
   the tool) and hand each to its arm's :class:`~qprate.sources.ForceSource`;
3. load balancing: ``F_p`` (the wrench the arms must apply to the beam, MRF axes about the
   MRF origin: minus the beam's weight at its centre of mass, :func:`payload_wrench` with
   the MRF orientation seen through the first arm) is distributed by the :class:`LoadBalancer`, and
   arm ``i``'s ``F_DES,i = G_i F_i`` (MRF axes, about the MRF origin) is set on its force
   source. The distribution is linear in ``F_p`` (no bounds), so its ``(n, 6, 6)`` map is
   computed once per MRF definition and applied per step;
4. the commanded twists: every arm gets the **same** shared MRF twist ``Xdot_MRF`` (CRF =
   World axes; from a :class:`SharedMotion` or any callable) **plus its own FMA correction**
   ``Xdot_F,i = K_F * (F_DES,i - F_MRF,i)`` (in its arm's MRF axes, rotated into CRF axes with
   that arm's own ``World_R_MRF,i``). As in the paper, FMA runs on each arm individually, so
   each arm yields to what it alone senses (this absorbs its model's calibration error) and
   the arms are no longer commanded identically (``twist_mismatch``). With a
   :class:`~qprate.multiarm.fma_split.FmaSplit` (:meth:`BeamCellLoop.set_fma_split`) the
   corrections are first split into their common part (capped in speed if asked) and their
   differential part scaled by its factor (``docs/stability.md``);
5. the cell controller (any :class:`~qprate.control.protocols.CellController`, by default a
   :class:`DistributedCellController`) resolves the twists at the measured ``q_i`` and
   integrates its commanded angles; the plant gets ``q_cmd,i - delta_i``. The kinematics of
   step 1 are the controller's ``update`` (or the safety layer's, when it offers ``update``
   and ``step_updated``), so they are computed once per step; then ``solve`` and ``commit``
   (or the safety layer's ``step_updated``);
   with ``auto_reestimate`` the cell re-estimates the MRF (:meth:`Cell.reestimate`) whenever
   the divergence exceeds its tolerances, and the grasp maps of the load balancer follow;
6. the plant advances one control period; the row is logged.

**Controllers.** The loop drives any cell controller, built at :meth:`BeamCellLoop.start`
from the cell, the period and the measured angles: ``method="distributed"`` (default, the
paper's method, one resolver per arm, ``resolver`` as for
:class:`DistributedCellController`), ``method="coupled"`` (one QP over all arms,
:class:`~qprate.multiarm.CoupledCellController`, ``resolver`` ``"qp"`` or a
:class:`~qprate.resolvers.QPResolver`), or a ``controller_factory(cell, dt, q0)``. How the
per-arm FMA corrections reach it in joint mode is ``fma_combine``: ``"per_arm"`` hands the
controller one twist per arm, ``(2, 6)``, the shared twist plus that arm's own correction
(default for the distributed controller); ``"mean"`` hands it one ``(6,)`` twist, the shared
twist plus the mean of the corrections (default for any other controller: the coupled QP's
closed-chain equalities make the arms' MRF twists equal, i.e. they would remove exactly the
per-arm corrections that absorb the calibration error, so their common part is all of FMA
it can pass on; see ``docs/architecture.md``).

Logged per step: :class:`BeamLog` (preallocated; :mod:`qprate.multiarm.beam_log`).

**Compiled per-step code.** Steps 2-4 and the log row's measurement fields run in one compiled
call (:class:`~qprate.multiarm.cell_step.CellMeasurement`, ``qprate/_native/cell_fma.c``), the
encoders are read and the plant commanded in place (:meth:`Plant.joint_io`), the row's
controller-side fields are one more call (:func:`~qprate.multiarm.beam_log.record_result`):
the numbers are those of the sources' own methods (``tests/test_cell_native.py`` runs the
Python step beside it, in every configuration, to rounding).

**Squeeze (internal) force.** See :mod:`qprate.multiarm.beam_log`.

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
from time import perf_counter
from typing import Any

import numpy as np
import pinocchio as pin

from .._checks import positive_scalar
from ..arm import Arm
from ..control.protocols import CellController
from ..errors import CellModeError, CellSizeError, InvalidParameterError, NonFiniteInputError
from ..models import load_arm
from ..sources.force import ForceSource
from .beam_log import BeamLog, held_result, record_result
from .beam_scene import BEAM_GRASPS, PREFIXES, BeamScene
from .calibration import (
    CalibrationError,
    beam_weights,
    miscalibrated_arm,
    vertical_shares,
    weights_for_vertical_share,
)
from .cell import Cell, se3_mean
from .cell_step import BAD_DESIRED, BAD_TWIST, CellMeasurement
from .coupled import check_coupled_resolver
from .distributed import DistributedCellController, check_twists
from .fma_split import FmaSplit
from .load_balance import LoadBalancer
from .motion import ScriptedTwist, SeparateMotion, SharedCommand, SharedMotion, hold, minimum_jerk
from .result import CellStepResult

__all__ = ["DEFAULT_FMA_GAINS", "FMA_COMBINE", "GRASP_FRAMES", "METHODS", "BeamCellLoop", "BeamLog",
           "CalibrationError", "ControllerFactory", "ScriptedTwist", "SeparateMotion", "SharedCommand",
           "SharedMotion", "beam_weights", "hold", "minimum_jerk", "miscalibrated_arm", "vertical_shares",
           "weights_for_vertical_share"]

#: Default FMA gains ``K_F``: forces [m/(N s)], moments [1/(N m s)].
DEFAULT_FMA_GAINS = np.array([0.002, 0.002, 0.002, 0.01, 0.01, 0.01])

#: Each arm's grasp frame (its MRF in separate mode), in the order of ``PREFIXES``.
GRASP_FRAMES = tuple(f"{p}tool_tip" for p in PREFIXES)

#: ``factory(cell, dt, q0)``: the cell controller of a loop, built at :meth:`BeamCellLoop.start`
#: from the cell, the control period [s] and per arm the ``(nq_i,)`` start angles [rad].
ControllerFactory = Callable[[Cell, float, list[np.ndarray]], Any]

#: The cell controllers :class:`BeamCellLoop` builds by name.
METHODS = ("distributed", "coupled")
#: How the per-arm FMA corrections reach the controller in joint mode (module doc).
FMA_COMBINE = ("per_arm", "mean")


# ---------------------------------------------------------------------------- loop
class BeamCellLoop:
    """dual_panda + welded beam in MuJoCo, controlled by a cell controller with FMA.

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
        resolver: ``method="distributed"``: ``"qp"``, ``"reference"`` or one resolver per arm
            (see :class:`DistributedCellController`); ``method="coupled"``: ``"qp"`` or a
            :class:`~qprate.resolvers.QPResolver` (the settings of every arm's cost and box).
            Not used with a ``controller_factory``.
        auto_reestimate: re-estimate the MRF when the divergence exceeds the tolerances
            (handed to the controllers built by name).
        position_tolerance / angle_tolerance: the cell's divergence tolerances [m, rad].
        steps: rows of the log.
        method: the cell controller built at :meth:`start`, ``"distributed"`` or ``"coupled"``
            (:data:`METHODS`); ignored when ``controller_factory`` is given.
        controller_factory: ``factory(cell, dt, q0)`` returning any
            :class:`~qprate.control.protocols.CellController` of this loop's cell (then
            ``method``, ``resolver`` and ``auto_reestimate`` are the factory's business).
        fma_combine: ``"per_arm"``, ``"mean"`` (:data:`FMA_COMBINE`; module doc) or None: per
            arm for a distributed controller, the mean for any other.
        supervisor: None, or ``supervisor(controller)`` returning the safety layer around the
            cell controller built at :meth:`start` (e.g. :class:`qprate.safety.SafeCellController`):
            every step then goes through its ``step(command, coords, q_measured, t=t)``, whose
            record's ``result`` is the step's :class:`CellStepResult` (None while it holds the
            arms); the record is :attr:`last_safety`.

    Raises:
        CellSizeError: not two arms.
        InvalidParameterError: an unknown ``method`` or ``fma_combine``, a ``controller_factory``
            that is not callable, or a ``resolver`` the coupled controller cannot use (nothing
            is built).
    """

    def __init__(self, scene: BeamScene, q0: Sequence[np.ndarray], *, arms: Sequence[Arm] | None = None,
                 calibration: CalibrationError | None = None, fma: bool = True,
                 k_f: np.ndarray = DEFAULT_FMA_GAINS, weights: Sequence[np.ndarray] | None = None,
                 resolver: Any = "qp", auto_reestimate: bool = True, position_tolerance: float = 1e-3,
                 angle_tolerance: float = 1e-2, steps: int = 10_000, method: str = "distributed",
                 controller_factory: ControllerFactory | None = None, fma_combine: str | None = None,
                 supervisor: Callable[[Any], Any] | None = None) -> None:
        if controller_factory is None:
            if method not in METHODS:
                raise InvalidParameterError(f"method {method!r} unknown; allowed: {', '.join(map(repr, METHODS))}")
            check_coupled_resolver(method, resolver)
        elif not callable(controller_factory):
            raise InvalidParameterError("controller_factory must be a callable factory(cell, dt, q0) returning a "
                                        f"cell controller; got {controller_factory!r}")
        if supervisor is not None and not callable(supervisor):
            raise InvalidParameterError(f"supervisor must be a callable supervisor(controller); got {supervisor!r}")
        if fma_combine is not None and fma_combine not in FMA_COMBINE:
            raise InvalidParameterError(f"fma_combine {fma_combine!r} unknown; allowed: "
                                        f"{', '.join(map(repr, FMA_COMBINE))} or None")
        self.scene = scene
        self.plant = scene.plant
        self.arms = tuple(arms) if arms is not None else tuple(load_arm("dual_panda", p) for p in PREFIXES)
        if len(self.arms) != 2:
            raise CellSizeError("the beam cell has two arms")
        self.method = method
        self.controller_factory = controller_factory
        self.fma_combine = fma_combine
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
        #: How the arms' FMA corrections combine in joint mode with per-arm FMA (:class:`FmaSplit`;
        #: None: plain per-arm FMA). Set with :meth:`set_fma_split`.
        self.fma_split: FmaSplit | None = None
        #: Fraction of the beam's weight in ``F_p`` (joint mode) [-], in [0, 1]; see the module doc.
        self.load_scale = 1.0
        self._grasp_poses: list[pin.SE3] = []
        self.weights = weights
        self.resolver = resolver
        self.auto_reestimate = bool(auto_reestimate)
        self.dt = self.plant.control_period
        self.log = BeamLog(steps)
        self._idx = [self.plant.joint_index(a) for a in self.arms]
        self._idx_all = np.concatenate(self._idx)
        self._arm_slices = (slice(0, len(self._idx[0])), slice(len(self._idx[0]), len(self._idx_all)))
        self._delta_all = self._delta.reshape(-1)  # a view: the offsets as the calibration holds them
        self._all_servos = bool(np.array_equal(self._idx_all, np.arange(self.plant.n)))
        self._rows = np.zeros((2, 6))  # a per-step (2, 6) buffer
        self._q_all = np.zeros(len(self._idx_all))  # the controller's angles of the step (all servos)
        self._qs = [self._q_all[sl] for sl in self._arm_slices]
        # the step's encoder read into _q_all and its command, bound once (Plant.joint_io)
        self._read, self._command = self.plant.joint_io(self._q_all, self._delta_all) if self._all_servos \
            else (None, None)
        #: Steps 2-4 of a step in one compiled call (built by :meth:`start`).
        self.measurement: CellMeasurement | None = None
        #: ``(6,)`` extra wrench the arms are to apply to the beam on top of carrying it (MRF
        #: axes, about the MRF origin) [N, N m], e.g. an insertion force; added to ``F_p``
        #: before the load distribution. Zero by default.
        self.task_wrench = np.zeros(6)
        self.balancer: LoadBalancer | None = None
        self._share_map = np.zeros((2, 6, 6))
        self.mrf_com = np.zeros(3)
        #: The cell controller (built by :meth:`start`; any ``CellController``).
        self.controller: Any = None
        #: The safety layer around :attr:`controller` (built by :meth:`start`), or None.
        self.safety: Any = None
        self._supervisor = supervisor
        self.last_safety: Any = None
        self._phased = False  # whether the safety layer offers update / step_updated (module doc, 5.)
        self._per_arm = True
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
        ``MRF_T_Grasp_i`` are the tool tips seen from the MRF. The cell controller is then built
        at the controller's angles (class doc).

        Raises:
            InvalidParameterError: a ``controller_factory`` that returned no controller of this cell.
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
        self.measurement = CellMeasurement(self.scene, self.arms, self.forces, self.log, self._share_map)
        self.controller = self._build_controller(qs)
        self.safety = None if self._supervisor is None else self._supervisor(self.controller)
        self._phased = self.safety is not None and callable(getattr(self.safety, "update", None)) \
            and callable(getattr(self.safety, "step_updated", None))
        self.log.count = 0

    def _rebalance(self) -> None:
        """The balancer for the current MRF definition and its linear map ``F_p -> F_DES,i``."""
        self.balancer = LoadBalancer(self._payload_T_grasps, self.weights)
        cols = np.array([self.balancer.solve_closed_form(e).payload_wrenches for e in np.eye(6)])  # (6, n, 6)
        self._share_map[:] = cols.transpose(1, 2, 0)

    def _build_controller(self, qs: list[np.ndarray]) -> Any:
        """The cell controller at the controller angles ``qs`` [rad] (class doc), and how FMA reaches it.

        Raises:
            InvalidParameterError: the factory's object lacks a phase of the cell-controller
                protocol, or is the controller of another cell (raised by :meth:`start`).
        """
        if self.controller_factory is not None:
            ctl = self.controller_factory(self.cell, self.dt, qs)
        elif self.method == "coupled":
            from .coupled import CoupledCellController

            resolver = None if self.resolver == "qp" else self.resolver
            ctl = CoupledCellController(self.cell, self.dt, qs, resolver=resolver, auto_reestimate=self.auto_reestimate)
        else:
            ctl = DistributedCellController(self.cell, self.resolver, self.dt, qs,
                                            auto_reestimate=self.auto_reestimate)
        if not isinstance(ctl, CellController):
            raise InvalidParameterError(
                f"controller_factory returned {type(ctl).__name__}, which is no cell controller: it needs cell, dt, "
                "method, q_cmd, qdot, reset, update, solve, commit and step (qprate.control.protocols.CellController)")
        if ctl.cell is not self.cell:
            raise InvalidParameterError("controller_factory must build the controller of the cell it is given")
        combine = self.fma_combine or ("per_arm" if ctl.method == "distributed" else "mean")
        self._per_arm = combine == "per_arm"
        return ctl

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

    def set_fma_split(self, split: FmaSplit | None) -> None:
        """Combine the per-arm FMA corrections by ``split`` from the next step (None: plain per-arm FMA).

        Only in joint mode with ``fma_combine="per_arm"`` (the distributed controller's default).

        Raises:
            InvalidParameterError: not an :class:`FmaSplit` or None (nothing changed).
        """
        if split is not None and not isinstance(split, FmaSplit):
            raise InvalidParameterError(f"split must be a qprate.multiarm.FmaSplit or None; got {split!r}")
        self.fma_split = None if split is None or split.is_per_arm else split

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

        With ``fma_combine="per_arm"`` in joint mode the controller is handed ``(2, 6)``, one
        twist of the shared MRF per arm (CRF axes); its ``solve`` must take that. The wall time
        of the control cycle (everything but the physics) and of the physics are logged
        (``cycle_time``, ``physics_time`` of :class:`BeamLog`).

        Args:
            shared: ``command(t, cell)``: joint mode, the shared MRF twist ``(6,)``;
                separate mode, one twist per arm ``(2, 6)`` (CRF axes) [m/s, rad/s].

        Raises:
            InputShapeError / NonFiniteInputError: a command of the wrong shape for the mode
                (before any arm is commanded).
        """
        assert self.controller is not None, "call start() first"
        wall = perf_counter()
        plant, cell, log, arms = self.plant, self.cell, self.log, self.arms
        t = plant.data.time  # Plant.time
        all_servos = self._all_servos
        if all_servos:  # the arms' joints are the plant's servo joints, in plant order
            qs = self._qs  # views of the step's buffer, written in place
            self._read()  # type: ignore[misc]
        else:
            q_all = plant.read_joints().take(self._idx_all)
            q_all += self._delta_all
            qs = [q_all[sl] for sl in self._arm_slices]  # views of one new array
        safety = self.safety
        phased = safety is None or self._phased
        if phased:  # phase 1 once: the sources below and the solve use the same kinematics
            (self.controller if safety is None else safety).update(qs)
        else:
            for arm, q in zip(arms, qs, strict=True):
                arm.update_trusted(q)  # encoder readings: finite floats; the supervisor checks them again
        joint = cell.mode == "joint"
        x = shared(t, cell)
        if not joint:
            x = check_twists(cell, x)  # (2, 6): one per arm
        k = log.count
        run = self.measurement.run  # type: ignore[union-attr]
        try:
            command, code = run(k, t, x, joint, self._per_arm, self.fma, self.fma_split, self.mrf_com,
                                self.load_scale, self.task_wrench)
        except TypeError:  # joint mode: not a float64 (6,) array, converted (or refused) as by check_twists
            if not joint:
                raise
            x = check_twists(cell, x, self._rows)[0]
            command, code = run(k, t, x, joint, self._per_arm, self.fma, self.fma_split, self.mrf_com,
                                self.load_scale, self.task_wrench)
        if code == BAD_TWIST:  # a non-finite command: the named error, before anything was written
            check_twists(cell, x, self._rows)
            raise NonFiniteInputError("the shared command xdot_mrf must be finite")
        if code & BAD_DESIRED:  # F_DES not finite (e.g. the task wrench): set_desired raises the named error
            self.measurement.set_desired(self.mrf_com, self.load_scale, self.task_wrench)  # type: ignore[union-attr]
        if safety is not None:
            self.last_safety = safety.step_updated(command, "crf", t=t) if phased else \
                safety.step(command, "crf", qs, t=t)
            res = self.last_safety.result
            if res is None:  # the safety layer holds every arm at its commanded angles
                res = held_result(self.controller.q_cmd)
        else:
            self.controller.solve(command, "crf")
            res = self.controller.commit()
        if res.reestimated:
            self._payload_T_grasps = self._grasps_after_reestimate()
            self._rebalance()
        if all_servos:  # one command
            parts = res.q_cmd if type(res.q_cmd) is tuple else tuple(res.q_cmd)
            try:
                ok = self._command(parts)  # type: ignore[misc]
            except (TypeError, ValueError):
                ok = False
            if not ok:  # the named error (nothing was written)
                plant.command_joined(parts, self._delta_all)
        else:
            for i, arm in enumerate(arms):
                plant.command(res.q_cmd[i] - self._delta[i], arm)
        record_result(log, k, res, shared)  # the row's controller-side fields (one compiled call)
        log.cycle_time[k] = perf_counter() - wall
        wall = perf_counter()
        plant.step()
        log.physics_time[k] = perf_counter() - wall
        self.last = res
        return res

    def _grasps_after_reestimate(self) -> list[pin.SE3]:
        mrf = self.cell.world_T_mrf()
        return [mrf.actInv(a.frame_pose(f"{p}tool_tip")) for a, p in zip(self.arms, PREFIXES, strict=True)]

    def run(self, shared: SharedCommand, steps: int) -> BeamLog:
        """:meth:`step` ``steps`` times with the same shared command; returns the log."""
        for _ in range(int(steps)):
            self.step(shared)
        return self.log
