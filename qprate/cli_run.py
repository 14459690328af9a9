"""``qprate run SCENARIO``: run a scenario file against the MuJoCo plant.

Runs headless with a progress bar, then writes the run log (``log.npz``, format in
:mod:`qprate.sim.log`) and the figures of :mod:`qprate.plotting` (PNG) to the output
folder (``--out``, default ``out/<scenario name>``) and prints a summary. ``--view`` shows
the run in MuJoCo's passive viewer, paced to real time; it needs a display.

Exit codes: 0 success; 2 invalid scenario, or ``--view`` without a display.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .errors import QprateError, ScenarioError, ViewerUnavailableError
from .sim._gl import has_display
from .sim.log import RunLog, save
from .sim.runner import RunState
from .sim.scenario import ScenarioSetup, build, load_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``qprate run``."""
    parser.add_argument("scenario", type=Path, help="scenario file (TOML), e.g. problems/scenarios/reach_panda.toml")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: out/<scenario name>)")
    parser.add_argument("--view", action="store_true", help="show the run in the MuJoCo viewer (needs a display)")
    parser.add_argument("--duration", type=float, default=None, help="override the scenario's duration [s]")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--record-qps", action="store_true",
                        help="record every step's QP into <out>/qps.npz (QP mode; format: qprate.solvers.problemset)")


def _recorder(args: argparse.Namespace, controller: object, name: str, out: Path) -> object | None:
    """Attach a :class:`~qprate.solvers.problemset.StepRecorder` when ``--record-qps`` is given."""
    if not args.record_qps:
        return None
    from .resolvers import QPResolver
    from .solvers.problemset import ProblemSetWriter, StepRecorder

    resolver = getattr(controller, "resolver", None)
    if not isinstance(resolver, QPResolver):
        raise ScenarioError("--record-qps needs the QP resolver mode (controller.mode = \"qp\")", "controller.mode")
    recorder = StepRecorder(ProblemSetWriter(out / "qps.npz", {"source": "qprate run"}), name)
    resolver.recorder = recorder
    return recorder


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
    """``qprate run``; returns the exit code (a file with ``[[phase]]`` tables runs as a task script)."""
    from .tasks.script import is_task_script, read_toml

    try:
        if is_task_script(read_toml(args.scenario)):
            return _main_task(args)
    except ScenarioError:
        pass  # reported by the scenario loader below
    try:
        if args.view:
            _check_viewer()
        scenario = load_scenario(args.scenario)
        if args.duration is not None:
            if not np.isfinite(args.duration) or args.duration <= 0:
                raise ScenarioError(f"--duration must be > 0 [s]; got {args.duration}", "duration")
            scenario = dataclasses.replace(scenario, duration=float(args.duration))
        setup = build(scenario)
        out = args.out if args.out is not None else Path("out") / scenario.name
        recorder = _recorder(args, setup.controller, scenario.name, out)
    except (ScenarioError, ViewerUnavailableError) as exc:
        print(f"qprate run: error: {exc}", file=sys.stderr)
        return 2
    bar = tqdm(total=setup.steps, unit="step", desc=scenario.name, disable=args.no_progress, file=sys.stderr)
    try:
        if args.view:
            log = _run_with_viewer(setup, bar)
        else:
            log = setup.runner.run(scenario.duration, setup.until, progress=bar.update)
    except QprateError as exc:
        bar.close()
        print(f"qprate run: error during the run: {exc}", file=sys.stderr)
        return 1
    if bar.n < setup.steps:  # stopped early: the stop condition held
        bar.total = bar.n
        bar.refresh()
    bar.close()
    from .plotting import save_figures

    log_path = save(log, out / "log.npz")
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

    try:
        if args.view or args.duration is not None:
            raise ScenarioError("--view and --duration do not apply to task scripts (phases have timeouts)")
        script = load_task_script(args.scenario)
        setup = build_task(script)
        out = args.out if args.out is not None else Path("out") / script.name
        recorder = _recorder(args, setup.controller, script.name, out)
    except ScenarioError as exc:
        print(f"qprate run: error: {exc}", file=sys.stderr)
        return 2
    bar = tqdm(total=setup.steps, unit="step", desc=script.name, disable=args.no_progress, file=sys.stderr)
    try:
        outcomes = run_task(setup, progress=bar.update)
    except QprateError as exc:
        bar.close()
        print(f"qprate run: error during the run: {exc}", file=sys.stderr)
        return 1
    bar.close()
    print(f"task {script.name}: {len(outcomes)} phases ({script.scenario.model}, {script.scenario.mode} mode)")
    for i, o in enumerate(outcomes):
        path = save(o.log, out / f"phase{i}_{o.name}.npz")
        print(f"  {o.summary()}")
        print(f"    wrote {path}")
    _save_recording(recorder)
    return 0
