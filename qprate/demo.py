"""Demo: the main job, a dual-arm beam insertion (paper section 4), and the single-arm comparison.

``qprate demo`` (default): two Pandas insert a grasped beam into two receptacle nodes at once
in MuJoCo, headless, with the shipped cell task script ``beam_insertion`` (package data)
(read by :func:`qprate.tasks.load_beam_task`, run by :class:`qprate.tasks.BeamInsertion`
through the task system's phase machine on the beam cell of
:mod:`qprate.multiarm.beam_insertion`): the position controller brings the beam near its
assembly pose while a scripted operator joystick lifts it on the way, the MRF alternates
between the beam ends while each arm's vision controller servos its wrist camera to the
stored view of its node's ArUco target, then the force controller drives the beam in until
the insertion force passes its threshold; FMA runs on both arms throughout. It prints a
per-phase summary (duration, final errors, peak contact and internal forces, smallest
joint-limit margin, success) and writes to ``--out`` (default ``out/demo``):

* ``summary.txt``: the printed table;
* ``beam_pose.png``: beam pose error to the assembled pose and end heights above the seats;
* ``beam_vision.png``: image errors of the vision phases and the operator's joystick rate;
* ``beam_forces.png``: contact force, insertion force with its commanded value and threshold,
  internal force;
* ``beam_margins.png``: smallest joint-limit margin of the two arms, plant and commanded, with
  the limit (margin 0);

every figure shades the phases, one colour each, numbered in the bands and named in the legend below;
* ``beam_insertion.gif``: the scene camera's video of the run (Pillow);
* ``beam_log.npz``: the per-step signals (:class:`~qprate.tasks.cell_report.InsertionLog`).

The summary ends with the joint that came nearest to its position limit (or went furthest
past it), in the commanded angles and in the plant's: its name, the limit [deg], the smallest
margin or the excursion past the limit [deg] and the phase
(:meth:`~qprate.tasks.cell_report.InsertionReport.joint_limit`).

``--task`` names a shipped task script (e.g. ``beam_insertion``) or a file. The exit code is
0 when the insertion succeeds, 1 when a phase fails (the summary says which and why), 2 on a
bad option, task script or ``--out`` (one line naming the file and field, checked before any
work; ranges in ``problems/README.md``, "Ranges"). A file of an earlier run in ``--out`` is
replaced only with ``--force``. The GIF is rendered at the task's ``[video]`` size raised to at
least :data:`VIDEO_MIN_SIZE` (640 x 480).

``--both-modes`` (any task; not with ``--resolver``) runs the task twice, in QP mode and in
reference mode, writing each run's files into ``--out``/``qp`` and ``--out``/``reference``,
and prints (and writes to ``--out``/``comparison.txt``) a side-by-side summary: success, the
phases done, and per mode the joint nearest to or furthest past its limit with the limit, the
worst excursion past it [deg] (commanded and plant), the smallest margin [deg] and the phase.
The exit code is then 0 when the QP run succeeds with its commanded angles within the joint
limits, 1 otherwise. The shipped variant made for it is ``beam_insertion_near_limits``
(``qprate demo --task beam_insertion_near_limits --both-modes``): the beam starts low and close
to the robots and the operator pulls it further back and down at the start of the approach,
driving both arms' joint 4 onto its lower limit (-176 deg, elbow folded). The QP mode holds the
joint on its bound and keeps tracking with the other joints; the reference mode commands it
past the limit (the plant's joint-range constraint stops the real joint near it).

``qprate demo --single-arm``: one arm in both resolver modes, side by side, kinematically and
in MuJoCo.

Part 1: the 7-dof Panda's MRF (its tool tip) is commanded a constant twist in the CRF
(World) for a few seconds at 500 Hz, long enough to drive a joint onto its limit. Each
mode integrates its own commanded joint angles; every ``--every`` steps the demo prints
the joint rates, the task error, the path taken and which bounds were active.

Part 2 (skipped with ``--no-plant``): the shipped scenario ``reach_panda``
closes the loop through the MuJoCo plant (PID joint servos, encoder feedback) in both
modes; the log and figures of each run are written to ``--out``/``reference`` and
``--out``/``qp``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .cli import add_output_arguments, claim_output, naming_file

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .tasks.cell_report import InsertionReport
    from .tasks.cell_script import BeamTask

_Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])

#: Files the beam insertion writes into ``--out`` (module doc); the video only without ``--no-video``.
BEAM_SUMMARY = "summary.txt"
BEAM_LOG = "beam_log.npz"
BEAM_FIGURES = ("beam_pose.png", "beam_vision.png", "beam_forces.png", "beam_margins.png")
BEAM_VIDEO = "beam_insertion.gif"
#: Smallest size of the demo's GIF ``(width, height)`` [px]; a smaller ``[video]`` size of the task is raised to it.
VIDEO_MIN_SIZE = (640, 480)
#: Side-by-side summary of ``--both-modes`` (in ``--out``), and the order of the modes (sub-folders of ``--out``).
BEAM_COMPARISON = "comparison.txt"
BOTH_MODES = ("qp", "reference")
#: Sub-folders of ``--out`` the single-arm closed loop writes, one per resolver mode.
PLANT_MODES = ("reference", "qp")


def beam_outputs(video: bool = True) -> list[str]:
    """Names of the files :func:`run_beam` writes into its output folder."""
    return [BEAM_SUMMARY, BEAM_LOG, *BEAM_FIGURES, *([BEAM_VIDEO] if video else [])]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``qprate demo``."""
    parser.add_argument("--single-arm", action="store_true",
                        help="run the single-arm comparison of both resolver modes instead of the beam insertion")
    add_output_arguments(parser, Path("out/demo"), "output folder")
    beam = parser.add_argument_group("beam insertion (default)")
    beam.add_argument("--task", default=None,
                      help="a shipped task script's name or the path of a cell task script (TOML) "
                           "(default: the shipped beam_insertion)")
    beam.add_argument("--resolver", choices=["qp", "reference"], default=None,
                      help="resolver mode (default: the task's, qp)")
    beam.add_argument("--both-modes", action="store_true",
                      help="run the task in QP and in reference mode (into --out/qp and --out/reference) and print "
                           "a side-by-side summary with each mode's joint-limit excursion (not with --resolver); "
                           "e.g. --task beam_insertion_near_limits --both-modes")
    beam.add_argument("--seed", type=int, default=None,
                      help="seed of the start perturbation, an integer in [0, 2**32 - 1] (default: the task's)")
    beam.add_argument("--perturb", action="store_true",
                      help="perturb the start by +-3 cm / +-5 deg (seeded) instead of the task's perturbation")
    beam.add_argument("--no-video", action="store_true", help="skip the video")
    single = parser.add_argument_group("single arm (--single-arm)")
    single.add_argument("--model", default="panda", choices=["panda", "puma560"], help="shipped arm")
    single.add_argument("--duration", type=float, default=3.0, help="simulated time [s], > 0 and <= 600")
    single.add_argument("--rate", type=float, default=500.0, help="control rate [Hz], in [1, 10000]")
    single.add_argument("--every", type=int, default=150, help="print every N steps, N >= 1")
    single.add_argument("--twist", type=float, nargs=6, default=[0.10, 0.0, 0.0, 0.0, 0.0, -0.9],
                        metavar=("VX", "VY", "VZ", "WX", "WY", "WZ"),
                        help="commanded MRF twist in CRF=World [m/s, rad/s]")
    single.add_argument("--no-plant", action="store_true", help="skip the closed loop through MuJoCo")


def run(model: str = "panda", duration: float = 3.0, rate: float = 500.0, every: int = 150,
        twist: np.ndarray | None = None, echo: bool = True) -> dict[str, dict[str, float]]:
    """Run both modes; return per-mode summary figures (and print the table when ``echo``)."""
    from . import RateController, load_arm
    from .resolvers import QPResolver, ReferenceResolver

    xdot = np.array([0.10, 0.0, 0.0, 0.0, 0.0, -0.9] if twist is None else twist, dtype=float)
    dt = 1.0 / rate
    steps = round(duration * rate)
    summary: dict[str, dict[str, float]] = {}
    for label, resolver in (("reference", ReferenceResolver()), ("qp", QPResolver())):
        arm = load_arm(model)
        arm.set_mrf("tool_tip")
        q0 = _Q0 if arm.nv == 7 else np.array([0.0, -0.6, 0.8, 0.0, 0.6, 0.0])
        ctrl = RateController(arm, resolver, dt, q0)
        if echo:
            print(f"\n== {model}, {label} mode: MRF = tool tip, commanded twist {xdot.tolist()} in World ==")
            print(f"{'t[s]':>6} {'path':>6} {'|e|':>9} {'sigma':>6}  active      joint rates [rad/s]")
        worst_violation, worst_error, paths = 0.0, 0.0, set()
        for k in range(steps):
            res = ctrl.step(xdot, "world")
            sol = res.solution
            paths.add(sol.path.value)
            worst_error = max(worst_error, sol.task_error)
            worst_violation = max(worst_violation, float(np.max(arm.limit_violation(res.q_cmd))))
            if echo and (k % every == 0 or k == steps - 1):
                active = ",".join(f"{i + 1}{'-' if sol.active_lower[i] else '+'}" for i in sol.active_bounds) or "-"
                rates = " ".join(f"{v:+.3f}" for v in res.qdot)
                print(f"{(k + 1) * dt:6.3f} {sol.path.value:>6} {sol.task_error:9.2e} {sol.sigma_min:6.3f}  "
                      f"{active:<11} {rates}")
        summary[label] = {"max_task_error": worst_error, "max_limit_violation": worst_violation}
        if echo:
            print(f"   paths used: {sorted(paths)}; worst task error {worst_error:.3g}; "
                  f"deepest position-limit violation {worst_violation:.3g} rad")
    return summary


def run_plant(out: Path) -> None:
    """Close the loop through MuJoCo on the shipped reach scenario, in both modes."""
    from .plotting import save_figures
    from .resources import scenario_file
    from .sim import build, load_scenario, save

    scenario = load_scenario(scenario_file("reach_panda"))
    print(f"\n== closed loop in MuJoCo, scenario {scenario.name}: position controller to a Cartesian target ==")
    for mode in ("reference", "qp"):
        setup = build(dataclasses.replace(scenario, mode=mode))
        log = setup.runner.run(scenario.duration, setup.until)
        err = log.pose_error()[-1]
        fk = log.fk_mismatch().max(axis=0)
        folder = out / mode
        save(log, folder / "log.npz")
        save_figures(log, folder)
        print(f"{mode:>9}: {log['time'][-1]:.2f} s simulated, final error {err[0] * 1e3:.3f} mm "
              f"{np.rad2deg(err[1]):.3f} deg, Pinocchio vs MuJoCo {fk[0]:.1e} m, "
              f"median solve {np.median(log['solve_time']) * 1e6:.1f} µs -> {folder}/")


def check_arguments(args: argparse.Namespace) -> None:
    """Check the options of ``qprate demo`` before any work (ranges in ``problems/README.md``, "Ranges").

    Raises:
        UsageError: an option out of range, naming it and its range.
        OutputPathError: ``--out`` is a file, not writable, or cannot be created, or (without
            ``--force``) holds a file the demo would write.
    """
    from .errors import UsageError
    from .sim.log import check_output_folder
    from .toml_loader import DURATION_MAX, RATE_RANGE, SEED_RANGE, STEPS_MAX

    check_output_folder(args.out)
    if args.seed is not None and not SEED_RANGE[0] <= args.seed <= SEED_RANGE[1]:
        raise UsageError(f"--seed must be an integer in [0, 2**32 - 1]; got {args.seed}", "--seed")
    both = getattr(args, "both_modes", False)
    if both and (args.single_arm or args.resolver is not None):
        other = "--single-arm" if args.single_arm else "--resolver"
        raise UsageError(f"--both-modes runs the beam insertion in both resolver modes; it does not go with {other}",
                         "--both-modes")
    if both:
        claim_output(args.out, [BEAM_COMPARISON], force=args.force)
        for mode in BOTH_MODES:
            claim_output(args.out / mode, beam_outputs(not args.no_video), force=args.force)
        return
    if not args.single_arm:
        claim_output(args.out, beam_outputs(not args.no_video), force=args.force)
        return
    if not (np.isfinite(args.duration) and 0.0 < args.duration <= DURATION_MAX):
        raise UsageError(f"--duration must be > 0 and <= {DURATION_MAX:g} [s]; got {args.duration}", "--duration")
    if not (np.isfinite(args.rate) and RATE_RANGE[0] <= args.rate <= RATE_RANGE[1]):
        raise UsageError(f"--rate must be in [{RATE_RANGE[0]:g}, {RATE_RANGE[1]:g}] [Hz]; got {args.rate}", "--rate")
    if args.duration * args.rate > STEPS_MAX:
        raise UsageError(f"--duration {args.duration:g} s at --rate {args.rate:g} Hz gives more than {STEPS_MAX} "
                         "control steps", "--duration")
    if not 1 <= args.every <= STEPS_MAX:
        raise UsageError(f"--every must be a whole number of steps in [1, {STEPS_MAX}]; got {args.every}", "--every")
    if not np.all(np.isfinite(args.twist)):
        raise UsageError(f"--twist must be 6 finite numbers [m/s, rad/s]; got {list(args.twist)}", "--twist")
    if not args.no_plant:
        from .plotting import FIGURES

        for mode in PLANT_MODES:
            claim_output(args.out / mode, ["log.npz", *(f"{n}.png" for n in FIGURES)], force=args.force)


def main(args: argparse.Namespace) -> int:
    """``qprate demo``: the beam insertion, or with ``--single-arm`` the single-arm comparison."""
    check_arguments(args)
    if args.single_arm:
        return main_single_arm(args)
    from .multiarm.beam_insertion import default_task_path
    from .resources import task_file
    from .tasks.cell_script import load_beam_task

    path = task_file(args.task) if args.task is not None else default_task_path()
    with naming_file(path):
        spec = load_beam_task(path)
    perturbation = (0.03, np.deg2rad(5.0)) if args.perturb else None
    if getattr(args, "both_modes", False):
        reports = run_beam_both_modes(args.out, task=spec, seed=args.seed, perturbation=perturbation,
                                      video=not args.no_video, source=path)
        qp = reports["qp"]
        return 0 if qp.success and not qp.joint_limit("commanded").exceeded else 1
    report = run_beam(args.out, task=spec, resolver=args.resolver, seed=args.seed,
                      perturbation=perturbation, video=not args.no_video, source=path)
    return 0 if report.success else 1


def main_single_arm(args: argparse.Namespace) -> int:
    """``qprate demo --single-arm``: both resolver modes on one arm, then the closed loop in MuJoCo."""
    run(args.model, args.duration, args.rate, args.every, np.array(args.twist))
    print("\nThe reference mode follows the twist exactly until it drives joints past their limits; "
          "the QP mode stops each joint at its limit and keeps tracking with the remaining joints.")
    if not args.no_plant:
        run_plant(args.out)
    return 0


# ---------------------------------------------------------------------------- beam insertion
def run_beam(out: Path, *, task: BeamTask | str | Path | None = None, resolver: str | None = None,
             seed: int | None = None, perturbation: tuple[float, float] | None = None, video: bool = True,
             echo: bool = True, source: str | Path | None = None) -> InsertionReport:
    """Run the beam insertion headless and write its summary, figures, log and video to ``out``.

    Args:
        out: output folder (created); files named by :func:`beam_outputs`.
        task: the loaded task script, or its file (default the shipped one).
        source: the task's file, to name it in an error of the task raised while building
            the cell (default ``task`` when it is a file).
        resolver: ``"qp"`` / ``"reference"`` (default the task's).
        seed: seed of the start perturbation (default the task's).
        perturbation: ``(position [m], angle [rad])`` bounds (default the task's).
        video: record and write the scene-camera GIF.
        echo: print progress and the summary.

    Returns:
        The run's report.
    """
    from .tasks.cell import BeamInsertion
    from .tasks.cell_script import BeamTask, load_beam_task

    spec = task if isinstance(task, BeamTask) else load_beam_task(task)
    if source is None and not isinstance(task, BeamTask):
        source = task
    if video:
        size = (max(spec.video_size[0], VIDEO_MIN_SIZE[0]), max(spec.video_size[1], VIDEO_MIN_SIZE[1]))
        spec = dataclasses.replace(spec, video_size=size)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if echo:
        print(f"== {spec.name} ({resolver or spec.resolver} mode), {len(spec.phases)} phases: "
              + ", ".join(p.name for p in spec.phases) + " ==", flush=True)
    with naming_file(source or f"task script {spec.name!r}"):
        runner = BeamInsertion(spec, resolver=resolver, seed=seed, perturbation=perturbation, video=video)
    report = runner.run()
    text = (report.summary() + f"\nsimulated {report.simulated_time:.2f} s in {report.wall_time:.2f} s of wall time "
            f"after start-up: {report.real_time_factor:.2f}x real time")
    (out / BEAM_SUMMARY).write_text(text + "\n")
    log = report.log
    assert log is not None
    np.savez_compressed(out / BEAM_LOG, **{k: log.view(k) for k in (
        "time", "phase", "beam_pos_err", "beam_ang_err", "end_height", "contact", "insertion", "internal",
        "margin", "vision_err", "joystick")})
    written = save_beam_figures(report, out, spec)
    if video and runner.frames:
        written.append(save_gif(runner.frames, out / BEAM_VIDEO, spec.video_fps))
    if echo:
        print(text)
        print("wrote " + ", ".join(str(p) for p in [out / BEAM_SUMMARY, out / BEAM_LOG, *written]))
    return report


def run_beam_both_modes(out: Path, *, task: BeamTask | str | Path | None = None, seed: int | None = None,
                        perturbation: tuple[float, float] | None = None, video: bool = True, echo: bool = True,
                        source: str | Path | None = None) -> dict[str, InsertionReport]:
    """Run a beam task in both resolver modes (:func:`run_beam` into ``out``/``qp``, ``out``/``reference``).

    Writes the side-by-side summary (:func:`compare_modes`) to ``out``/:data:`BEAM_COMPARISON`
    and prints it when ``echo``; the other arguments are those of :func:`run_beam`.

    Returns:
        The reports by mode (``"qp"``, ``"reference"``).
    """
    from .tasks.cell_script import BeamTask, load_beam_task

    spec = task if isinstance(task, BeamTask) else load_beam_task(task)
    if source is None and not isinstance(task, BeamTask):
        source = task
    reports = {mode: run_beam(Path(out) / mode, task=spec, resolver=mode, seed=seed, perturbation=perturbation,
                              video=video, echo=echo, source=source) for mode in BOTH_MODES}
    text = compare_modes(reports)
    (Path(out) / BEAM_COMPARISON).write_text(text + "\n")
    if echo:
        print("\n" + text)
        print(f"wrote {Path(out) / BEAM_COMPARISON}")
    return reports


def compare_modes(reports: dict[str, InsertionReport]) -> str:
    """A side-by-side table of runs of one task in several modes (columns in the order of ``reports``).

    Rows: success, phases done, simulated time, and per angle source (commanded, plant) the
    joint with the smallest limit margin, its limit [deg], the worst excursion past it [deg],
    the smallest margin [deg] and its phase; then one verdict line per mode.
    """
    modes = list(reports)
    first = next(iter(reports.values()))
    rows: list[tuple[str, list[str]]] = [
        ("success", ["yes" if r.success else "NO" for r in reports.values()]),
        ("phases done", [f"{sum(p.success for p in r.phases)}/{len(r.phases) + len(r.not_run)}"
                         for r in reports.values()]),
        ("simulated time [s]", [f"{r.simulated_time:.2f}" for r in reports.values()]),
    ]
    for source in ("commanded", "plant"):
        lims = [r.joint_limit(source) for r in reports.values()]
        rows += [
            (f"{source}: joint nearest its limit", [x.joint for x in lims]),
            (f"{source}: its limit [deg]", [f"{x.side} {np.rad2deg(x.limit):.2f}" for x in lims]),
            (f"{source}: worst past the limit [deg]", [f"{np.rad2deg(x.excursion):.2f}" for x in lims]),
            (f"{source}: smallest margin [deg]", [f"{np.rad2deg(x.margin):.2f}" for x in lims]),
            (f"{source}: in phase (t [s])", [f"{x.phase} ({x.time:.2f})" for x in lims]),
        ]
    width = max(len(name) for name, _ in rows)
    col = max(16, *(len(v) for _, vals in rows for v in vals)) + 2
    lines = [f"== {first.task}: " + " vs ".join(modes) + " ==",
             " " * width + "".join(m.rjust(col) for m in modes)]
    lines += [name.ljust(width) + "".join(v.rjust(col) for v in vals) for name, vals in rows]
    for mode, r in reports.items():
        cmd = r.joint_limit("commanded")
        if cmd.exceeded:
            limit = (f"drove {cmd.joint} {np.rad2deg(cmd.excursion):.2f} deg past its {cmd.side} limit "
                     f"in phase {cmd.phase} (commanded)")
        else:
            limit = (f"kept every commanded joint angle within its limits (smallest margin "
                     f"{np.rad2deg(cmd.margin):.2f} deg, {cmd.joint})")
        outcome = "succeeded" if r.success else f"failed ({r.reason})"
        lines.append(f"{mode}: {outcome}; {limit}")
    return "\n".join(lines)


def save_gif(frames: list[np.ndarray], path: Path, fps: float) -> Path:
    """Write ``(H, W, 3)`` uint8 frames as a looping GIF (Pillow) at ``fps`` frames per second."""
    from PIL import Image

    images = [Image.fromarray(f).quantize(colors=128, method=Image.Quantize.MEDIANCUT) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000.0 / fps), loop=0,
                   optimize=True)
    return path


#: Colours of the phase bands, cycled (light, so the curves stay readable over them).
PHASE_COLOURS = ("#dbe9f6", "#fde3c8", "#d9f0d3", "#e8ddf0", "#fbe0e6", "#e0e0e0", "#fff2b3")


def _phase_spans(report: InsertionReport, t: np.ndarray, phase: np.ndarray) -> list[tuple[str, float, float, str]]:
    """``(label, t0 [s], t1 [s], colour)`` of each phase that logged steps (a failed one is labelled so)."""
    spans = []
    for k, p in enumerate(report.phases):
        sel = np.flatnonzero(phase == k)
        if sel.size:
            label = f"{k + 1} {p.name}" + ("" if p.success else " (FAILED)")
            spans.append((label, float(t[sel[0]]), float(t[sel[-1]]), PHASE_COLOURS[k % len(PHASE_COLOURS)]))
    return spans


def _phase_axes(ax: object, spans: list[tuple[str, float, float, str]]) -> None:
    """Shade the phases on ``ax`` (one colour per phase; the figure's legend names them) and number them."""
    for label, t0, t1, colour in spans:
        ax.axvspan(t0, t1, color=colour, zorder=0, lw=0)  # type: ignore[attr-defined]
        ax.text(0.5 * (t0 + t1), 0.97, label.split(" ", 1)[0], transform=ax.get_xaxis_transform(),  # type: ignore[attr-defined]
                ha="center", va="top", fontsize=7, color="0.35", zorder=1)


def save_beam_figures(report: InsertionReport, out: Path, task: object = None) -> list[Path]:
    """The PNG figures of a run (module doc); returns their paths.

    Every panel shades the phases (one colour each, named in the legend below the panels);
    threshold and limit lines are dashed and labelled in the panel's legend.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    log = report.log
    assert log is not None
    t, ph = log.view("time"), log.view("phase")
    spans = _phase_spans(report, t, ph)
    force_specs = [p for p in getattr(task, "phases", ()) if p.kind == "force"]
    threshold = force_specs[0].threshold if force_specs else None
    commanded = force_specs[0].force if force_specs else None

    def new(rows: int, title: str) -> tuple[Figure, list]:
        fig = Figure(figsize=(10.0, 2.4 * rows + 1.0), layout="constrained")
        FigureCanvasAgg(fig)
        axes = [fig.add_subplot(rows, 1, 1)]
        axes += [fig.add_subplot(rows, 1, r + 1, sharex=axes[0]) for r in range(1, rows)]
        for ax in axes:
            _phase_axes(ax, spans)
            ax.grid(alpha=0.3)
            ax.margins(x=0.0)
        for ax in axes[:-1]:
            ax.tick_params(labelbottom=False)
        axes[-1].set_xlabel("time [s]")
        fig.suptitle(f"{title} - {report.task} ({report.resolver} mode)", fontsize=11)
        fig.legend(handles=[Patch(color=c, label=lab) for lab, _, _, c in spans], loc="outside lower center",
                   ncol=min(len(spans), 6) or 1, fontsize=8, frameon=False)
        return fig, axes

    paths = []
    fig, ax = new(3, "Beam pose")
    err = log.view("beam_pos_err") * 1e3
    for j, lab in enumerate("xyz"):
        ax[0].plot(t, err[:, j], label=lab)
    ax[0].set_ylabel("beam centre -\nassembled [mm]")
    ax[0].legend(loc="upper right", fontsize=8, ncol=3)
    ax[1].plot(t, np.rad2deg(log.view("beam_ang_err")), color="C3")
    ax[1].set_ylabel("beam angle to\nassembled [deg]")
    h = log.view("end_height") * 1e3
    ax[2].plot(t, h[:, 0], label="end A")
    ax[2].plot(t, h[:, 1], label="end B")
    ax[2].axhline(SOCKET_DEPTH_MM, color="0.4", lw=0.9, ls="--", label=f"socket entry ({SOCKET_DEPTH_MM:g} mm)")
    ax[2].set_ylabel("end above\nits seat [mm]")
    ax[2].legend(loc="upper right", fontsize=8, ncol=3)
    paths.append(_save(fig, out / BEAM_FIGURES[0]))

    fig, ax = new(2, "Vision")
    ve = log.view("vision_err")
    ax[0].semilogy(t, ve[:, 0] * 1e3, label="|e_p| [mm]")
    ax[0].semilogy(t, np.rad2deg(ve[:, 1]), label="|e_o| [deg]")
    ax[0].set_ylabel("image error to\nstored view")
    ax[0].legend(loc="upper right", fontsize=8, ncol=2)
    joy = log.view("joystick") * 1e3
    for j, lab in enumerate("xyz"):
        ax[1].plot(t, joy[:, j], label=f"v{lab}")
    ax[1].set_ylabel("operator joystick\nrate [mm/s]")
    ax[1].legend(loc="upper right", fontsize=8, ncol=3)
    paths.append(_save(fig, out / BEAM_FIGURES[1]))

    fig, ax = new(3, "Forces")
    ax[0].plot(t, log.view("contact"), color="C3", label="contact (plant)")
    ax[0].set_ylabel("contact force\nbeam-nodes [N]")
    ax[0].legend(loc="upper left", fontsize=8)
    ins = np.where(np.isin(ph, [k for k, p in enumerate(report.phases) if p.kind == "force"]),
                   log.view("insertion"), np.nan)
    ax[1].plot(t, ins, color="C0", label="sensed (F/T, filtered)")
    if commanded is not None:
        ax[1].axhline(commanded, color="C2", ls=":", lw=1.0, label=f"commanded ({commanded:g} N)")
    if threshold is not None:
        ax[1].axhline(threshold, color="C3", ls="--", lw=1.0, label=f"threshold ({threshold:g} N)")
    ax[1].set_ylabel("insertion\nforce [N]")
    top = max([v for v in (commanded, threshold) if v is not None] + [float(np.nanmax(ins, initial=0.0))])
    ax[1].set_ylim(top=1.4 * top if top > 0.0 else None)  # room for the legend above the lines
    ax[1].legend(loc="upper left", fontsize=8, ncol=3)
    ax[2].plot(t, log.view("internal"), color="C4", label="|(f_1 - f_2) / 2| (plant)")
    ax[2].set_ylabel("internal\nforce [N]")
    ax[2].legend(loc="upper left", fontsize=8)
    paths.append(_save(fig, out / BEAM_FIGURES[2]))

    fig, ax = new(1, "Joint limits")
    ax[0].plot(t, np.rad2deg(log.view("margin")), color="C5", label="plant")
    if report.joint_names:
        q_cmd = log.view("q_cmd")
        cmd_margin = np.minimum(q_cmd - report.q_min, report.q_max - q_cmd).min(axis=1)
        worst = report.joint_limit("commanded")
        ax[0].plot(t, np.rad2deg(cmd_margin), color="C0", lw=1.0, ls="-.",
                   label=f"commanded (worst: {worst.joint}, {np.rad2deg(worst.margin):.2f} deg in {worst.phase})")
    ax[0].axhline(0.0, color="C3", ls="--", lw=1.0, label="joint limit (margin 0)")
    ax[0].set_ylabel("smallest joint-limit\nmargin [deg]")
    ax[0].legend(loc="lower right", fontsize=8)
    paths.append(_save(fig, out / BEAM_FIGURES[3]))
    return paths


#: Socket entry height above the seats [mm] (for the figures).
SOCKET_DEPTH_MM = 30.0


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    return path
