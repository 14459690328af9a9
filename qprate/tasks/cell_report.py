"""What a beam cell task did: per-phase reports, the run's report and its per-step signals.

:class:`PhaseReport` is the result the cell phase kinds (:mod:`qprate.tasks.cell_phases`)
return to the phase machine (:mod:`qprate.tasks.phases`); :class:`InsertionReport` collects
them with the overall verdict; :class:`InsertionLog` holds the per-step signals (plant side
and controller side) the figures of ``qprate demo`` are drawn from. Frames: World = CRF, the
beam frame B and the MRF points of :mod:`qprate.multiarm.beam_insertion`. Units: [m], [rad],
[N], [s] (the summary prints mm, deg, N).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin


@dataclass(frozen=True)
class FmaSetting:
    """The FMA gains and differential factor a phase set, from a step on (:attr:`PhaseReport.fma`).

    Attributes:
        step: index of the insertion-log row from which they apply (the phase start, a grasp, a
            release or a move of the MRF).
        mode: ``"joint"`` (one shared MRF) or ``"separate"`` (each arm its own MRF).
        gains: ``(2, 6)`` per arm (left, right) ``K_F`` in its MRF axes [m/(N s) x3, 1/(N m s) x3].
        differential: ``(6,)`` the factor ``beta`` of the differential correction per MRF axis
            (joint mode; nan in separate mode).
        source: ``"model"`` (from the task's margin, ``docs/stability.md``) or ``"script"`` (the numbers
            of the task script), for the gains and the factor: e.g. ``"model/model"``; a force phase's
            factor from the in-contact loop model is ``"contact"`` (``"model/contact"``).
    """

    step: int
    mode: str
    gains: np.ndarray
    differential: np.ndarray
    source: str = "script/script"

    def describe(self) -> str:
        """One line: the gains (both arms' when they differ) and the factor, 3 significant digits."""
        g = self.gains
        arms = (f"K_F {_vec(g[0])}" if np.array_equal(g[0], g[1])
                else f"K_F left {_vec(g[0])} right {_vec(g[1])}")
        beta = "" if self.mode == "separate" else f", beta {_vec(self.differential)}"
        return f"FMA ({self.mode}, {self.source}): {arms}{beta}"


def _vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in np.asarray(v).tolist()) + "]"


@dataclass
class PhaseReport:
    """What one phase did.

    Attributes:
        name / kind: of the phase.
        success: whether its end condition was met (force phases: and both ends at depth).
        reason: why it ended (a sentence naming the quantity and its value).
        t_start: plant time at its start [s].
        duration: simulated time it took [s].
        wall_time: wall-clock time it took [s].
        control_error: final error of the quantity the phase controls: position phase, the
            MRF to its goal; vision, the image error of the lens to the stored view, or of the
            beam end to its stored pose at the node (a both-ends phase: the worse end's
            correctable error and the rotation still to make; ``nan`` before any detection);
            force, the larger end height above its seat
            (``(position [m], angle [rad])``).
        beam_error: final plant-side beam pose error to the phase's target pose (joint position,
            vision: the pre-insertion pose; force: the assembled pose; separate position,
            release, grasp: the beam's pose at the phase start, i.e. how far it moved)
            ``(position [m], angle [rad])``.
        peak_contact: largest total contact force between beam and nodes (plant) [N].
        peak_internal: largest internal force ``|(f_1 - f_2) / 2|`` on the beam (plant) [N].
        peak_insertion: largest insertion-direction force (controller side, filtered) [N].
        min_margin: smallest joint-limit margin over both arms [rad].
        images: wrist-camera images processed (vision phases).
        detections: of which showed the marker.
        arm_errors: ``(2, 2)`` per arm ``(position [m], angle [rad])``: separate position
            phases, the final error of its grasp frame to its goal; grasp phases, the grasp
            check's distance and angle of its tool tip to its grasp point (plant); nan otherwise.
        arm_loads: ``(2,)`` release and grasp phases: each arm's gravity-compensated F/T force
            at the phase end (its reading minus the tool's weight, controller side) [N]; nan
            otherwise.
        contact_losses: force phases: per node (A, B), how many times the beam's contact force on
            that node fell from above :data:`CONTACT_ON` to below :data:`CONTACT_OFF` after the
            first touch (contact chatter; plant side), else ``(0, 0)``.
        force_gains: force phases: the ``(6,)`` FMA gains ``K_F`` it ran with (its ``gains``, or
            those chosen from its ``margin``: the smallest the online stiffness cap let through)
            [m/(N s) x3, 1/(N m s) x3]; nan otherwise.
        fma: every FMA setting of the phase in order (:class:`FmaSetting`: at its start, after a
            grasp or a release, after a move of the MRF); empty with FMA off.
    """

    name: str
    kind: str
    success: bool = False
    reason: str = ""
    t_start: float = 0.0
    duration: float = 0.0
    wall_time: float = 0.0
    control_error: tuple[float, float] = (np.nan, np.nan)
    beam_error: tuple[float, float] = (np.nan, np.nan)
    peak_contact: float = 0.0
    peak_internal: float = 0.0
    peak_insertion: float = 0.0
    min_margin: float = np.inf
    images: int = 0
    detections: int = 0
    arm_errors: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    arm_loads: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    contact_losses: tuple[int, int] = (0, 0)
    force_gains: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    fma: list[FmaSetting] = field(default_factory=list)

    def record_fma(self, setting: FmaSetting) -> None:
        """Append ``setting``; it replaces the last one when that one applied to no step."""
        if self.fma and self.fma[-1].step == setting.step:
            self.fma[-1] = setting
        else:
            self.fma.append(setting)


#: A node counts as touched above this contact force [N] ...
CONTACT_ON = 1.0
#: ... and as left again below this one [N] (a hysteresis, so that noise near zero counts nothing).
CONTACT_OFF = 0.1


def contact_losses(force: np.ndarray, on: float = CONTACT_ON, off: float = CONTACT_OFF) -> int:
    """Contact-loss episodes in ``(n,)`` contact-force samples [N]: falls from above ``on`` to below ``off``.

    Counting starts at the first sample above ``on`` (the first touch); a force that rises above
    ``on`` again after a loss starts the next episode.
    """
    count, touching = 0, False
    for f in np.asarray(force, dtype=float).tolist():
        if not touching and f > on:
            touching = True
        elif touching and f < off:
            touching = False
            count += 1
    return count


@dataclass
class InsertionReport:
    """The outcome of a run: per-phase reports, overall success and the logged signals.

    Attributes:
        task: the task's name.
        resolver: ``"qp"`` or ``"reference"``.
        seed: seed of the start perturbation.
        start: the perturbed start ``World_T_B`` [SE3, m].
        phases: the phases that ran, in order (the last one failed if ``success`` is False).
        not_run: names of the phases that did not run.
        success: every phase succeeded and both ends are inserted to depth.
        reason: one sentence: ``"success: ..."`` or which phase failed and why.
        end_heights: final heights of the beam ends' bottoms above their seats (plant) ``(2,)`` [m].
        wall_time: wall-clock time of the run [s]: every phase with its camera rendering and
            marker detection, without the start-up (model loading, scene compilation and the
            renderers, done when the run is built).
        simulated_time: plant time the run covered [s].
        log: the per-step signals (:class:`InsertionLog`).
        joint_names: both arms' joint names, left arm first (the columns of the log's ``q`` and
            ``q_cmd``).
        q_min / q_max: ``(14,)`` their position limits, controller side [rad].
    """

    task: str
    resolver: str
    seed: int
    start: pin.SE3
    phases: list[PhaseReport] = field(default_factory=list)
    not_run: list[str] = field(default_factory=list)
    success: bool = False
    reason: str = ""
    end_heights: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    wall_time: float = 0.0
    simulated_time: float = 0.0
    log: InsertionLog | None = None
    joint_names: tuple[str, ...] = ()
    q_min: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q_max: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second of the run (:attr:`simulated_time` / :attr:`wall_time`) [-]."""
        return self.simulated_time / self.wall_time if self.wall_time > 0.0 else float("nan")

    @property
    def failed_phase(self) -> PhaseReport | None:
        """The phase that failed, or None."""
        return next((p for p in self.phases if not p.success), None)

    def summary(self) -> str:
        """A per-phase table (mm, deg, N, deg) and the overall verdict."""
        head = (f"{'phase':<16} {'kind':<8} {'t [s]':>6} {'ctrl err':>16} {'beam err':>16} {'contact':>8} "
                f"{'internal':>8} {'insert':>7} {'margin':>7}  result")
        lines = [f"beam insertion '{self.task}' ({self.resolver}, seed {self.seed}): ", head, "-" * len(head)]
        for p in self.phases:
            ctrl = f"{_num(p.control_error[0] * 1e3, '6.2f')} mm {_num(np.rad2deg(p.control_error[1]), '5.2f')}d"
            beam = f"{p.beam_error[0] * 1e3:6.2f} mm {np.rad2deg(p.beam_error[1]):5.2f}d"
            margin = _num(np.rad2deg(p.min_margin), "6.1f")
            lines.append(f"{p.name:<16} {p.kind:<8} {p.duration:6.2f} {ctrl:>16} {beam:>16} {p.peak_contact:7.2f}N "
                         f"{p.peak_internal:7.2f}N {_num(p.peak_insertion, '6.2f')}N {margin}d  "
                         f"{'ok' if p.success else 'FAILED'}: {p.reason}")
            lines += [f"{'':<16} {f.describe()}" for f in p.fma]
        for name in self.not_run:
            lines.append(f"{name:<16} (not run)")
        lines.append(self.reason)
        if self.joint_names and self.log is not None and self.log.count:
            lines += [self.joint_limit(source).describe() for source in LIMIT_SOURCES]
        return "\n".join(lines)

    def joint_limit(self, source: str = "commanded") -> JointLimitExcursion:
        """The joint that came nearest to (or went furthest past) a position limit during the run.

        Args:
            source: ``"commanded"``, the resolver's commanded angles (controller side, the log's
                ``q_cmd``), or ``"plant"``, the plant's joint angles (the log's ``q``).

        Raises:
            InvalidParameterError: an unknown ``source``, or a report without a log or joint limits.
        """
        from ..errors import InvalidParameterError

        if source not in LIMIT_SOURCES:
            raise InvalidParameterError(f"source must be one of {LIMIT_SOURCES}; got {source!r}")
        if self.log is None or self.log.count == 0 or not self.joint_names:
            raise InvalidParameterError("the report has no logged steps or no joint limits")
        return joint_limit_excursion(self.log, source, self.joint_names, self.q_min, self.q_max,
                                     [p.name for p in self.phases])


#: Where :meth:`InsertionReport.joint_limit` reads the joint angles.
LIMIT_SOURCES = ("commanded", "plant")


@dataclass(frozen=True)
class JointLimitExcursion:
    """The smallest joint-limit margin of a run and where it occurred (:meth:`InsertionReport.joint_limit`).

    Attributes:
        source: ``"commanded"`` or ``"plant"`` (:data:`LIMIT_SOURCES`).
        joint: the joint's name (e.g. ``"left_joint4"``).
        side: ``"lower"`` or ``"upper"``: the limit it came nearest to.
        limit: that limit [rad].
        margin: the smallest signed margin over the run, ``q - q_min`` or ``q_max - q``; negative
            when the joint went past its limit [rad].
        time: plant time of the smallest margin [s].
        phase: name of the phase it occurred in.
    """

    source: str
    joint: str
    side: str
    limit: float
    margin: float
    time: float
    phase: str

    @property
    def excursion(self) -> float:
        """How far the joint went past its limit, ``max(0, -margin)`` [rad] (0 within the limits)."""
        return max(0.0, -self.margin)

    @property
    def exceeded(self) -> bool:
        """Whether the joint went past its limit (:attr:`margin` < 0)."""
        return self.margin < 0.0

    def describe(self) -> str:
        """One line in degrees, e.g. ``"joint limits (commanded): left_joint4 3.62 deg past its lower limit ..."``."""
        where = (f"its {self.side} limit {np.rad2deg(self.limit):.2f} deg at t = {self.time:.2f} s "
                 f"(phase {self.phase})")
        if self.exceeded:
            return f"joint limits ({self.source}): {self.joint} {np.rad2deg(self.excursion):.2f} deg past {where}"
        return (f"joint limits ({self.source}): within limits; smallest margin {np.rad2deg(self.margin):.2f} deg, "
                f"{self.joint} to {where}")


def joint_limit_excursion(log: InsertionLog, source: str, joint_names: tuple[str, ...], q_min: np.ndarray,
                          q_max: np.ndarray, phase_names: list[str]) -> JointLimitExcursion:
    """The smallest signed limit margin of the logged angles (``source``: ``"commanded"`` or ``"plant"``).

    Args:
        log: the run's log; its ``q_cmd`` or ``q`` rows ``(N, n)`` [rad].
        source: which angles (:data:`LIMIT_SOURCES`).
        joint_names: ``(n,)`` names of the columns.
        q_min: ``(n,)`` lower position limits [rad].
        q_max: ``(n,)`` upper position limits [rad].
        phase_names: names of the phases, indexed by the log's ``phase``.
    """
    q = log.view("q_cmd" if source == "commanded" else "q")
    below, above = q - q_min, q_max - q
    margins = np.minimum(below, above)
    k, j = np.unravel_index(int(np.argmin(margins)), margins.shape)
    lower = bool(below[k, j] <= above[k, j])
    phase = int(log.phase[k])
    return JointLimitExcursion(source, joint_names[j], "lower" if lower else "upper",
                               float(q_min[j] if lower else q_max[j]), float(margins[k, j]), float(log.time[k]),
                               phase_names[phase] if phase < len(phase_names) else str(phase))


def _num(value: float, fmt: str) -> str:
    """``value`` formatted, or a dash of the same width when it is nan."""
    text = format(value, fmt)
    return text if np.isfinite(value) else "-".rjust(len(text))


class InsertionLog:
    """Preallocated per-step signals of a run (rows ``0..count-1``).

    Attributes (N rows):
        time: (N,) plant time [s].
        phase: (N,) index of the phase.
        beam_pos_err: (N, 3) plant beam centre minus the assembled one, World axes [m].
        beam_ang_err: (N,) rotation angle of the beam to the assembled orientation [rad].
        end_height: (N, 2) heights of the ends' bottom edges above their seats [m].
        contact: (N,) total contact force between beam and nodes (plant) [N].
        contact_nodes: (N, 2) norm of the contact force between beam and node A, node B (plant) [N].
        k_contact / k_closed_chain: (N, 6) the online contact and closed-chain stiffness per MRF axis
            (:class:`~qprate.multiarm.cell_stiffness.CellStiffness`, controller side) [N/m x3, N m/rad x3].
        insertion: (N,) insertion-direction force (controller side, filtered) [N].
        internal: (N,) ``|(f_1 - f_2) / 2|`` (plant) [N].
        margin: (N,) smallest joint-limit margin of both arms [rad].
        vision_err: (N, 2) image error ``(|e_p| [m], |e_o| [rad])`` (nan outside vision phases).
        joystick: (N, 3) linear part of the joystick contribution, World axes [m/s] (separate
            phases: the left arm's).
        arm_error: (N, 2, 2) separate phases: each arm's ``(|e_p| [m], |e_o| [rad])`` to its goal
            (nan otherwise).
        load: (N, 2) each arm's gravity-compensated F/T force (reading minus tool weight) [N].
        welded: (N,) both welds active (plant).
        joint: (N,) the cell in joint mode (one shared MRF).
        tool_tips: (N, 2, 3) both arms' tool tips (sites ``{p}tool_tip``) in World, plant side [m].
        q: (N, 14) both arms' joint angles (plant), left arm first [rad].
        q_cmd: (N, 14) both arms' commanded joint angles (the resolver's, controller side) [rad].
    """

    def __init__(self, steps: int) -> None:
        n = int(steps)
        self.time = np.zeros(n)
        self.phase = np.zeros(n, dtype=int)
        self.beam_pos_err = np.zeros((n, 3))
        self.beam_ang_err = np.zeros(n)
        self.end_height = np.zeros((n, 2))
        self.contact = np.zeros(n)
        self.contact_nodes = np.zeros((n, 2))
        self.k_contact = np.zeros((n, 6))
        self.k_closed_chain = np.zeros((n, 6))
        self.insertion = np.zeros(n)
        self.internal = np.zeros(n)
        self.margin = np.zeros(n)
        self.vision_err = np.full((n, 2), np.nan)
        self.joystick = np.zeros((n, 3))
        self.arm_error = np.full((n, 2, 2), np.nan)
        self.load = np.zeros((n, 2))
        self.welded = np.zeros(n, dtype=bool)
        self.joint = np.zeros(n, dtype=bool)
        self.tool_tips = np.zeros((n, 2, 3))
        self.q = np.zeros((n, 14))
        self.q_cmd = np.zeros((n, 14))
        self.count = 0

    def view(self, name: str) -> np.ndarray:
        """The filled rows of field ``name``."""
        return getattr(self, name)[: self.count]


__all__ = [
    "CONTACT_OFF",
    "CONTACT_ON",
    "LIMIT_SOURCES",
    "FmaSetting",
    "InsertionLog",
    "InsertionReport",
    "JointLimitExcursion",
    "PhaseReport",
    "contact_losses",
    "joint_limit_excursion",
]
