"""The phase kinds of the beam cell task: joint and separate motion, vision, force, release, grasp.

Each kind is a handler ``(run, k, spec, rep)`` that steps the cell's closed loop
(:meth:`BeamInsertion.step <qprate.tasks.cell.BeamInsertion.step>`, one control period of the
:class:`~qprate.multiarm.plant_loop.BeamCellLoop` per call) until its end condition holds for
``hold`` seconds (:class:`~qprate.tasks.phases.Hold`) or its timeout passes, and fills in the
phase's :class:`~qprate.tasks.cell_report.PhaseReport` (success and a reason naming the
quantity and its value). :data:`CELL_PHASE_KINDS` maps the phase-machine kind
(:func:`~qprate.tasks.cell_script.cell_kind`) to its handler.

* ``position`` -- a :class:`~qprate.multiarm.plant_loop.SharedMotion` (minimum-jerk path plus
  pose feedback, gains ``K_P`` [1/s]) takes the MRF at ``"mid"`` to ``World_T_MRF`` = the goal.
  An optional scripted :class:`~qprate.sources.JoystickSource` (rate mode, CRF axes) adds the
  operator's motion; the goal is not changed, so once the stick is released the position
  controller still reaches it (shared control). Done when the MRF is within the tolerances
  of the goal for ``hold`` after the path has ended.
* ``separate`` -- every arm's grasp frame to its own goal (its own path, pose feedback and
  stick, :class:`~qprate.multiarm.plant_loop.SeparateMotion`), resolved by its own resolver.
* ``vision`` -- a beam end servoed to its stored pose relative to its node's marker (both
  markers in one wrist-camera image), or the wrist camera to a stored view
  (:mod:`qprate.tasks.cell_vision`).
* ``force`` -- the MRF back at ``"mid"``, no shared motion: the arms' force sources get
  ``F_DES,i`` from the load balancer for ``F_p = (carry the beam) + force * direction``
  (``direction`` in MRF axes), so the damping-only force controller drives the beam in and
  FMA aligns it. The arms' corrections combine as a common part, capped at ``max_speed``
  [m/s] and ``max_angular_speed`` [rad/s] (a guarded move: the beam meets the sockets at a
  bounded speed), and a differential part scaled by ``differential``
  (:class:`~qprate.multiarm.fma_split.FmaSplit`, ``docs/stability.md``). Done when the
  insertion force ``P`` [N] (below) exceeds ``threshold`` for ``hold``; success also needs
  both ends inserted to depth (plant truth, ``depth_tolerance``).
* ``release`` -- the shared MRF held while the loop's load scale ramps 1 -> 0 (minimum jerk,
  ``unload`` [s]), so FMA hands the beam's weight to its supports; once both F/T readings are
  within ``force_tolerance`` [N] of the tool's weight the welds open, the cell switches to
  separate mode (each arm's MRF its grasp frame ``{p}tool_tip``) and every arm holds its grasp
  pose for ``settle`` [s]; "beam not supported" when the beam moved more than ``drift_tolerance``.
* ``grasp`` -- every tool tip checked against its grasp point (``max_distance`` [m],
  ``max_angle`` [rad]), the welds closed, the shared MRF re-defined from the measured forward
  kinematics, and the load scale ramped 0 -> 1 over ``load`` [s], then ``settle``.

Insertion-direction force (controller side, from the two F/T sensors): with ``f_i`` the force
tool i applies to the beam (``F_MRF,i``, MRF axes) and ``m g`` the beam's weight in MRF axes,
the beam presses on the nodes with ``sum_i f_i + m g`` (quasi-static); its component along
``direction`` is ``P``. The source laws are in ``docs/equations.md``, the per-step QP in
``docs/qp.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from ..multiarm.beam_insertion import ARM_NAMES
from ..multiarm.beam_scene import GraspError
from ..multiarm.fma_split import FmaSplit
from ..multiarm.plant_loop import SeparateMotion, SharedMotion, hold, minimum_jerk
from ..safety.loop_model import GainSchedule
from ..sources.joystick import JoystickSource, trace_from_segments
from .cell_gains import contact_differential, differential, loop_model, margin_gains
from .cell_report import FmaSetting, PhaseReport
from .cell_script import JoystickScript, PhaseSpec
from .cell_vision import vision_phase
from .phases import Hold

if TYPE_CHECKING:
    from .cell import BeamInsertion

#: A cell phase kind's handler: ``(run, index of the phase, its spec, its report to fill in)``.
CellPhaseHandler = Callable[["BeamInsertion", int, PhaseSpec, PhaseReport], None]


def position_phase(run: BeamInsertion, k: int, spec: PhaseSpec, rep: PhaseReport) -> None:
    """The shared MRF (at ``"mid"``) to ``spec.goal`` along a minimum-jerk path, plus the operator's stick."""
    run.move_mrf("mid")
    cell = run.loop.cell
    t0 = run.plant.time
    assert spec.goal is not None
    motion = SharedMotion(cell.world_T_mrf(), spec.goal, t0, spec.duration, np.array(spec.gains))
    joy = None if spec.joystick is None else joystick_source(spec.joystick, t0, "operator")
    arm0 = run.arms[0]
    joy_rate = np.zeros(6)
    shared_buf = run.shared_buffer

    def shared(t: float, c: Any) -> np.ndarray:
        x = motion(t, c)
        if joy is None:
            np.copyto(shared_buf, x)
        else:
            joy.contribution_into(arm0, t, "crf", joy_rate)  # zero when the stick gives nothing
            np.add(x, joy_rate, out=shared_buf)
        return shared_buf

    held = Hold(run.hold_steps(spec))
    for _ in range(round(spec.timeout / run.dt)):
        run.step(shared, k, spec, joystick=joy_rate)
        e = motion.error
        pe, ae = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
        rep.control_error = (pe, ae)
        path_done = run.plant.time >= t0 + spec.duration
        ok = path_done and pe < spec.position_tolerance and ae < spec.angle_tolerance
        if held.update(ok):
            rep.success = True
            lift = run.log.view("joystick")[-round((run.plant.time - t0) / run.dt):, 2]
            rep.reason = (f"MRF at the goal within {spec.position_tolerance * 1e3:.1f} mm / "
                          f"{np.rad2deg(spec.angle_tolerance):.2f} deg"
                          + (f" (operator lift up to {lift.max():.3f} m/s)" if joy is not None else ""))
            return
    rep.reason = (f"timeout after {spec.timeout:.2f} s: MRF still {rep.control_error[0] * 1e3:.2f} mm / "
                  f"{np.rad2deg(rep.control_error[1]):.2f} deg from the goal (tolerance "
                  f"{spec.position_tolerance * 1e3:.1f} mm / {np.rad2deg(spec.angle_tolerance):.2f} deg)")


def separate_phase(run: BeamInsertion, k: int, spec: PhaseSpec, rep: PhaseReport) -> None:
    """Every arm to its own goal (its own path, pose feedback and stick), no shared MRF."""
    loop = run.loop
    cell = loop.cell
    t0 = run.plant.time
    starts = [a.world_T_mrf for a in run.arms]
    grasps = loop.grasp_poses
    goals = [s if g is None else g.pose(w) for s, g, w in zip(starts, spec.goals, grasps, strict=True)]
    joys = [None if g is None or g.joystick is None else
            joystick_source(g.joystick, t0, f"operator_{ARM_NAMES[i]}") for i, g in enumerate(spec.goals)]
    motion = SeparateMotion(starts, goals, t0, spec.duration, np.array(spec.gains), joys)
    errors = np.full((2, 2), np.nan)
    held = Hold(run.hold_steps(spec))
    for _ in range(round(spec.timeout / run.dt)):
        run.step(motion, k, spec, joystick=motion.joystick_rates[0])
        errors[:] = motion.goal_errors(cell)  # at this step's measured joints
        run.log.arm_error[run.log.count - 1] = errors
        rep.arm_errors = errors.copy()
        rep.control_error = (float(errors[:, 0].max()), float(errors[:, 1].max()))
        path_done = run.plant.time >= t0 + spec.duration
        ok = path_done and bool(np.all(errors[:, 0] < spec.position_tolerance)
                                and np.all(errors[:, 1] < spec.angle_tolerance))
        if held.update(ok):
            rep.success = True
            rep.reason = ("every arm at its own goal: " + ", ".join(
                f"{ARM_NAMES[i]} {errors[i, 0] * 1e3:.2f} mm / {np.rad2deg(errors[i, 1]):.2f} deg"
                for i in range(2)) + f" (tolerance {spec.position_tolerance * 1e3:.1f} mm / "
                f"{np.rad2deg(spec.angle_tolerance):.2f} deg)")
            return
    worst = [i for i in range(2) if errors[i, 0] >= spec.position_tolerance
             or errors[i, 1] >= spec.angle_tolerance]
    rep.reason = (f"timeout after {spec.timeout:.2f} s: " + ", ".join(
        f"{ARM_NAMES[i]} arm still {errors[i, 0] * 1e3:.2f} mm / {np.rad2deg(errors[i, 1]):.2f} deg from its "
        "goal" for i in worst) + f" (tolerance {spec.position_tolerance * 1e3:.1f} mm / "
        f"{np.rad2deg(spec.angle_tolerance):.2f} deg)")


def ramp_load(run: BeamInsertion, k: int, spec: PhaseSpec, motion: Callable[[float, Any], np.ndarray], duration: float,
               start: float, end: float) -> None:
    """Ramp the loop's load scale from ``start`` to ``end`` (minimum jerk) over ``duration`` [s]."""
    n = round(duration / run.dt)
    for j in range(n):
        s, _ = minimum_jerk((j + 1) / n)
        run.loop.set_load_scale(start + (end - start) * s)
        run.step(motion, k, spec)
    run.loop.set_load_scale(end)


def release_phase(run: BeamInsertion, k: int, spec: PhaseSpec, rep: PhaseReport) -> None:
    """Unload onto the supports with the MRF held, open the welds, hold every arm at its grasp pose.

    With ``unload > 0`` the welds open only once both arms' F/T readings are within
    ``force_tolerance`` of the tool's weight (by ``timeout`` from the phase start, else the
    phase fails with the welds closed): a gripper does not let go of a beam it still
    carries. With ``unload = 0`` (FMA off) they open at once.
    """
    loop = run.loop
    k0 = run.log.count
    before = run.log.load[k0 - 1].copy() if k0 else np.full(2, np.nan)  # F/T at the phase start
    motion = hold(loop.cell.world_T_mrf(), np.array(spec.gains))
    ramp_load(run, k, spec, motion, spec.unload, 1.0, 0.0)
    wait = round((spec.timeout - spec.settle - spec.unload) / run.dt) if spec.unload > 0.0 else 0
    loads = run.log.load[run.log.count - 1].copy() if run.log.count > k0 else before
    for _ in range(wait):
        if np.all(loads < spec.force_tolerance):
            break
        run.step(motion, k, spec)
        loads = run.log.load[run.log.count - 1].copy()
    if spec.unload > 0.0:
        carried = (f"unloaded over {spec.unload:.2f} s (arms carried {before[0]:.2f} N / {before[1]:.2f} N, "
                   f"{loads[0]:.2f} N / {loads[1]:.2f} N at the end")
    else:
        carried = "opened at once (no unloading"
        if np.all(np.isfinite(loads)):
            carried += f"; arms carried {loads[0]:.2f} N / {loads[1]:.2f} N"
    if spec.unload > 0.0 and np.any(loads >= spec.force_tolerance):
        rep.arm_loads = loads
        rep.reason = (f"still loaded: {carried} of {spec.timeout - spec.settle:.2f} s, tolerance "
                      f"{spec.force_tolerance:.2f} N); welds kept closed")
        return
    opened = run.scene.beam_pose()
    poses = loop.release()
    run.apply_fma(spec, rep)  # separate mode: each arm's own gains
    motion = SeparateMotion(poses, poses, run.plant.time, 1.0, np.array(spec.gains))
    for _ in range(max(1, round(spec.settle / run.dt))):
        run.step(motion, k, spec)
    loads = run.log.load[run.log.count - 1].copy()
    beam = run.scene.beam_pose()
    drift = float(np.linalg.norm(beam.translation - opened.translation))
    rep.arm_loads = loads
    text = (f"{carried}), welds open at t = {run.plant.time - spec.settle:.3f} s; F/T minus tool weight "
            f"{loads[0]:.2f} N (left) / {loads[1]:.2f} N (right) after {spec.settle:.2f} s (tolerance "
            f"{spec.force_tolerance:.2f} N); beam moved {drift * 1e3:.2f} mm (tolerance "
            f"{spec.drift_tolerance * 1e3:.2f} mm)")
    if drift >= spec.drift_tolerance:
        rep.reason = "beam not supported: " + text
    elif np.any(loads >= spec.force_tolerance):
        rep.reason = "still loaded after opening: " + text
    else:
        rep.success = True
        rep.reason = "released: " + text


def grasp_phase(run: BeamInsertion, k: int, spec: PhaseSpec, rep: PhaseReport) -> None:
    """Check the tools at the grasp points, weld, re-define the MRF, take the load back."""
    loop = run.loop
    try:
        mrf = loop.grasp(spec.max_distance, spec.max_angle)
    except GraspError as exc:
        rep.arm_errors = exc.errors.copy()
        rep.control_error = (float(exc.errors[:, 0].max()), float(exc.errors[:, 1].max()))
        rep.reason = str(exc)
        return
    run.apply_fma(spec, rep)  # joint mode again: the shared MRF's gains and factor
    errors = run.scene.grasp_errors()
    rep.arm_errors = errors
    rep.control_error = (float(errors[:, 0].max()), float(errors[:, 1].max()))
    motion = hold(mrf, np.array(spec.gains))
    ramp_load(run, k, spec, motion, spec.load, 0.0, 1.0)
    for _ in range(round(spec.settle / run.dt)):
        run.step(motion, k, spec)
    if run.log.count:
        rep.arm_loads = run.log.load[run.log.count - 1].copy()
    div = loop.cell.divergence()
    rep.success = True
    rep.reason = ("grasped: " + ", ".join(
        f"{ARM_NAMES[i]} tool {errors[i, 0] * 1e3:.2f} mm / {np.rad2deg(errors[i, 1]):.2f} deg from its grasp point"
        for i in range(2)) + f" (allowed {spec.max_distance * 1e3:.2f} mm / {np.rad2deg(spec.max_angle):.2f} deg); "
        f"MRF re-defined from the measured joints, divergence {div.position * 1e3:.3f} mm / {div.angle:.2e} rad; "
        f"arms carry {rep.arm_loads[0]:.2f} N / {rep.arm_loads[1]:.2f} N")


def force_phase(run: BeamInsertion, k: int, spec: PhaseSpec, rep: PhaseReport) -> None:
    """The MRF at ``"mid"``; the commanded insertion force drives the beam in until ``P > threshold``."""
    run.move_mrf("mid")
    loop = run.loop
    saved = [fs.gains.copy() for fs in loop.forces]
    saved_split = loop.fma_split
    gains = np.array(spec.gains) if spec.margin is None else margin_gains(run, spec.margin)
    rep.force_gains = gains.copy()
    if spec.contact_margin is not None:  # the in-contact loop model (docs/stability.md, "In contact")
        beta, how = contact_differential(run, gains, spec.contact_margin), "contact"
    elif spec.differential is None:
        beta, how = differential(run, gains)  # the task's factor, or the model's for these gains
    else:
        beta, how = np.array(spec.differential), "script"
    run.apply_fma(spec, rep, FmaSetting(run.log.count, "joint", np.tile(gains, (len(run.arms), 1)), beta,
                                        f"{'script' if spec.margin is None else 'model'}/{how}"))
    loop.set_fma_split(FmaSplit(beta, spec.max_linear, spec.max_angular))
    loop.task_wrench[:3] = spec.force * np.asarray(spec.direction)
    loop.task_wrench[3:] = 0.0
    zero = run.zero_twist
    k0 = run.log.count
    held = Hold(run.hold_steps(spec))
    reached = False
    # With a margin, the online contact stiffness caps the gains too (GainSchedule, docs/stability.md):
    # a contact stiffer than the servos' model would lower them; the model's gains are the ceiling.
    n = len(run.arms)
    schedule = None if spec.margin is None else \
        GainSchedule(loop_model(run.dt), gains / n, margin=spec.margin, loop="contact")
    applied = gains.copy()
    try:
        for _ in range(round(spec.timeout / run.dt)):
            run.step(lambda t, c: zero, k, spec)
            if schedule is not None:
                capped = schedule.gains(run.stiffness.contact_stiffness) * n
                if not np.array_equal(capped, applied):
                    applied[:] = capped
                    np.minimum(rep.force_gains, capped, out=rep.force_gains)
                    for fs in loop.forces:
                        fs.set_gains(capped)
            p = run.log.insertion[run.log.count - 1]
            if held.update(bool(p > spec.threshold)):
                reached = True
                break
    finally:
        loop.task_wrench[:] = 0.0
        loop.set_fma_split(saved_split)
        for fs, g in zip(loop.forces, saved, strict=True):
            fs.set_gains(g)
    h = run.log.end_height[run.log.count - 1]
    rep.control_error = (float(np.max(h)), np.nan)
    depth = f"ends {h[0] * 1e3:.2f} mm and {h[1] * 1e3:.2f} mm above their seats"
    if not reached:
        pk = float(run.log.insertion[k0:run.log.count].max())
        rep.reason = (f"force threshold never reached: insertion force peaked at {pk:.2f} N < threshold "
                      f"{spec.threshold:.2f} N in {spec.timeout:.2f} s ({depth})")
        return
    if np.max(h) > spec.depth_tolerance:
        rep.reason = (f"seated force {spec.threshold:.1f} N reached but not inserted to depth: {depth} "
                      f"(tolerance {spec.depth_tolerance * 1e3:.1f} mm): jammed")
        return
    rep.success = True
    rep.reason = f"seated: insertion force > {spec.threshold:.1f} N, {depth}"


def joystick_source(js: JoystickScript, t0: float, name: str) -> JoystickSource:
    """The scripted stick ``js`` as a rate-mode joystick in CRF axes, its trace starting at ``t0`` [s]."""
    trace = trace_from_segments([(d, np.array(v)) for d, v in js.segments], js.dt)
    trace = type(trace)(trace.times + t0, trace.samples, interpolation="hold")
    return JoystickSource(np.array(js.gains), coords="crf", provider=trace, timeout=max(0.1, 2 * js.dt),
                          max_rate_change=js.max_rate_change, name=name)


#: Phase-machine kind -> handler (:func:`~qprate.tasks.cell_script.cell_kind` gives a phase's kind).
CELL_PHASE_KINDS: dict[str, CellPhaseHandler] = {
    "position": position_phase,
    "separate": separate_phase,
    "vision": vision_phase,
    "force": force_phase,
    "release": release_phase,
    "grasp": grasp_phase,
}

__all__ = [
    "CELL_PHASE_KINDS",
    "CellPhaseHandler",
    "force_phase",
    "grasp_phase",
    "joystick_source",
    "margin_gains",
    "position_phase",
    "ramp_load",
    "release_phase",
    "separate_phase",
]
