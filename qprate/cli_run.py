"""``qprate run SCENARIO``: run a scenario file against the MuJoCo plant.

Runs headless with a progress bar, then writes the run log (``log.npz``, format in
:mod:`qprate.sim.log`) and the figures of :mod:`qprate.plotting` (PNG) to the output
folder (``--out``, default ``out/<scenario name>``) and prints a summary. ``--view`` shows
the run in MuJoCo's passive viewer, paced to real time; it needs a display.

Everything the run needs is checked before it starts: the output folder (a writable folder,
or one that can be created), the file (:mod:`qprate.sim.scenario`, :mod:`qprate.tasks.script`:
fields within the ranges of ``problems/README.md``), ``--duration`` (> 0, at most 600 s and
10**6 control steps) and ``--view``. Every file is written inside the output folder.

Exit codes: 0 success; 1 an error during the run; 2 invalid input (the scenario, an option,
the output folder), or ``--view`` without a display (reported by :mod:`qprate.cli`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
import traceback
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .errors import QprateError, ScenarioError, UsageError, ViewerUnavailableError
from .sim._gl import has_display
from .sim.log import RunLog, check_output_folder, output_file, save
from .sim.runner import RunState
from .sim.scenario import ScenarioSetup, build, load_scenario
from .toml_loader import DURATION_MAX, STEPS_MAX


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``qprate run``."""
    parser.add_argument("scenario", type=Path, help="scenario file (TOML), e.g. problems/scenarios/reach_panda.toml")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: out/<scenario name>)")
    parser.add_argument("--view", action="store_true", help="show the run in the MuJoCo viewer (needs a display)")
    parser.add_argument("--duration", type=float, default=None, help="override the scenario's duration [s]")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--record-qps", action="store_true",
                        help="record every step's QP into <out>/qps.npz (QP mode; format: qprate.solvers.problemset)")


def _check_record(args: argparse.Namespace, mode: str) -> None:
    """``--record-qps`` needs the QP resolver mode (checked before anything is built)."""
    if args.record_qps and mode != "qp":
        raise ScenarioError(f"--record-qps needs the QP resolver mode (controller.mode = \"qp\"); the file has "
                            f"mode {mode!r}", "controller.mode")


def _recorder(args: argparse.Namespace, controller: object, name: str, path: Path) -> object | None:
    """Attach a :class:`~qprate.solvers.problemset.StepRecorder` writing ``path`` when ``--record-qps`` is given."""
    if not args.record_qps:
        return None
    from .resolvers import QPResolver
    from .solvers.problemset import ProblemSetWriter, StepRecorder

    resolver = getattr(controller, "resolver", None)
    if not isinstance(resolver, QPResolver):
        raise ScenarioError("--record-qps needs the QP resolver mode (controller.mode = \"qp\")", "controller.mode")
    recorder = StepRecorder(ProblemSetWriter(path, {"source": "qprate run"}), name)
    resolver.recorder = recorder
    return recorder


def _output_folder(args: argparse.Namespace, name: str) -> Path:
    """``--out``, or ``out/<name>``; checked writable before any work (:func:`~qprate.sim.log.check_output_folder`)."""
    if args.out is not None:
        return Path(args.out)
    return check_output_folder(Path("out") / name, "the output folder (default out/<name>)")


def _duration(value: float, rate: float) -> float:
    """The ``--duration`` option: finite, > 0, at most ``DURATION_MAX`` and ``STEPS_MAX`` control steps."""
    if not math.isfinite(value) or not 0.0 < value <= DURATION_MAX:
        raise UsageError(f"--duration must be > 0 and <= {DURATION_MAX:g} [s]; got {value}", "--duration")
    if value * rate > STEPS_MAX:
        raise UsageError(f"--duration {value:g} s at the scenario's {rate:g} Hz is more than {STEPS_MAX} control "
                         f"steps; at most {STEPS_MAX / rate:g} s", "--duration")
    return float(value)


def _failed(args: argparse.Namespace, exc: QprateError, bar: tqdm) -> int:
    """Report an error raised during the run (not bad input): one line, exit status 1."""
    bar.close()
    if getattr(args, "debug", False):
        traceback.print_exc()
    print(f"qprate run: error during the run: {' '.join(str(exc).split())}", file=sys.stderr)
    return 1


def _save_recording(recorder: object | None) -> None:
    if recorder is not None:
        path = recorder.writer.save()  # type: ignore[attr-defined]
        print(f"  wrote {path} ({recorder.step} QPs)")  # type: ignore[attr-defined]


def _check_viewer() -> None:
    if not has_display():
        raise ViewerUnavailableError(
            "--view needs a display (DISPLAY or WAYLAND_DISPLAY is not set); run without --view to simulate "
            "headless, or start an X server (e.g. Xvfb) and set DISPLAY"
        )


def main(args: argparse.Namespace) -> int:
    """``qprate run``; returns the exit code (a file with ``[[phase]]`` tables runs as a task script).

    Raises:
        QprateError: bad input (reported by :func:`qprate.cli.main`, exit status 2), all found
            before the run: the output folder, the file, ``--duration``, ``--view``.
    """
    from .plotting import FIGURES, save_figures
    from .tasks.script import is_task_script, read_toml

    if args.out is not None:
        check_output_folder(args.out)
    if is_task_script(read_toml(args.scenario, ScenarioError, "scenario file")):
        return _main_task(args)
    if args.view:
        _check_viewer()
    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = dataclasses.replace(scenario, duration=_duration(args.duration, scenario.rate))
    _check_record(args, scenario.mode)
    out = _output_folder(args, scenario.name)
    log_file = output_file(out, "log.npz")
    for name in FIGURES:
        output_file(out, f"{name}.png")
    qps_file = output_file(out, "qps.npz") if args.record_qps else None
    setup = build(scenario)
    recorder = _recorder(args, setup.controller, scenario.name, qps_file) if qps_file is not None else None
    bar = tqdm(total=setup.steps, unit="step", desc=scenario.name, disable=args.no_progress, file=sys.stderr)
    try:
        if args.view:
            log = _run_with_viewer(setup, bar)
        else:
            log = setup.runner.run(scenario.duration, setup.until, progress=bar.update)
    except QprateError as exc:
        return _failed(args, exc, bar)
    if bar.n < setup.steps:  # stopped early: the stop condition held
        bar.total = bar.n
        bar.refresh()
    bar.close()
    log_path = save(log, log_file)
    figures = save_figures(log, out)
    err = log.pose_error()[-1]
    fk = log.fk_mismatch().max(axis=0)
    print(f"scenario {scenario.name}: {log.steps} steps, {log['time'][-1]:.3f} s simulated in "
          f"{log.meta['wall_time']:.2f} s ({scenario.model}, {scenario.mode} mode)")
    print(f"  final error to target: {err[0] * 1e3:.3f} mm, {np.rad2deg(err[1]):.3f} deg")
    print(f"  max Pinocchio vs MuJoCo MRF mismatch: {fk[0]:.2e} m, {fk[1]:.2e} rad")
    print(f"  median solve time {np.median(log['solve_time']) * 1e3:.3f} ms; paths {sorted(set(log['path'].tolist()))}")
    print(f"  wrote {log_path}")
    for path in figures:
        print(f"  wrote {path}")
    _save_recording(recorder)
    return 0


def _run_with_viewer(setup: ScenarioSetup, bar: tqdm) -> RunLog:
    """Run with MuJoCo's passive viewer, paced to real time; closing the viewer ends the run."""
    import mujoco.viewer

    plant = setup.plant
    with mujoco.viewer.launch_passive(plant.model, plant.data) as viewer:
        wall0 = time.perf_counter()

        def sync() -> None:
            viewer.sync()
            lag = plant.time - (time.perf_counter() - wall0)
            if lag > 0:
                time.sleep(lag)

        def until(state: RunState) -> bool:
            return (not viewer.is_running()) or (setup.until is not None and setup.until(state))

        return setup.runner.run(setup.scenario.duration, until, progress=bar.update, on_step=sync)


def _main_task(args: argparse.Namespace) -> int:
    """Run a task script phase by phase; print each phase's outcome and write one log per phase."""
    from .tasks import build_task, load_task_script, run_task

    if args.view or args.duration is not None:
        raise UsageError("--view and --duration do not apply to task scripts (phases have timeouts)",
                         "--view" if args.view else "--duration")
    script = load_task_script(args.scenario)
    _check_record(args, script.scenario.mode)
    out = _output_folder(args, script.name)
    files = [output_file(out, f"phase{i}_{p.name}.npz") for i, p in enumerate(script.phases)]
    qps_file = output_file(out, "qps.npz") if args.record_qps else None
    setup = build_task(script)
    recorder = _recorder(args, setup.controller, script.name, qps_file) if qps_file is not None else None
    bar = tqdm(total=setup.steps, unit="step", desc=script.name, disable=args.no_progress, file=sys.stderr)
    try:
        outcomes = run_task(setup, progress=bar.update)
    except QprateError as exc:
        return _failed(args, exc, bar)
    bar.close()
    print(f"task {script.name}: {len(outcomes)} phases ({script.scenario.model}, {script.scenario.mode} mode)")
    for o, file in zip(outcomes, files, strict=False):  # a run may stop before the last phase
        path = save(o.log, file)
        print(f"  {o.summary()}")
        print(f"    wrote {path}")
    _save_recording(recorder)
    return 0
