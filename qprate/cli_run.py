"""``qprate run SCENARIO``: run a scenario against the MuJoCo plant.

SCENARIO is the name of a shipped scenario (``qprate run --list`` prints them, e.g.
``reach_panda``) or the path of a scenario file or single-arm task script (TOML; format in
``problems/README.md``). Runs headless with a progress bar, then writes the run log
(``log.npz``, format in :mod:`qprate.sim.log`) and the figures of :mod:`qprate.plotting`
(PNG) to the output folder (``--out``, default ``out/<scenario name>``) and prints a summary.
A task script writes one log per phase. ``--view`` shows the run in MuJoCo's passive viewer,
paced to real time; it needs a display.

Everything the run needs is checked before it starts: the file (fields within the ranges of
``problems/README.md``; a message names the file and the field), ``--mode``, ``--duration``
(> 0, at most 600 s and 10**6 control steps), ``--view``, and the output folder: it must be
writable (or creatable), and none of the files the run writes may exist already unless
``--force`` is given. Every file is written inside the output folder.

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
from typing import TYPE_CHECKING, Any

from .cli import add_output_arguments, claim_output, naming_file
from .errors import QprateError, ScenarioError, UsageError, ViewerUnavailableError
from .toml_loader import DURATION_MAX, STEPS_MAX

if TYPE_CHECKING:
    from tqdm import tqdm

    from .sim.log import RunLog
    from .sim.scenario import ScenarioSetup

#: Resolver modes ``--mode`` may name (a scenario's ``controller.mode``).
MODES = ("qp", "reference")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``qprate run``."""
    parser.add_argument("scenario", nargs="?", default=None,
                        help="a shipped scenario's name (see --list), or the path of a scenario file or task "
                             "script (TOML)")
    parser.add_argument("--list", action="store_true", help="print the shipped scenarios and exit")
    add_output_arguments(parser, None, "output folder (default: out/<scenario name>)")
    parser.add_argument("--mode", choices=MODES, default=None,
                        help="resolver mode, replacing the file's controller.mode (default: the file's)")
    parser.add_argument("--duration", type=float, default=None,
                        help=f"simulated time [s], > 0 and <= {DURATION_MAX:g}, replacing the scenario's "
                             "(default: the file's; not for task scripts)")
    parser.add_argument("--view", action="store_true", help="show the run in the MuJoCo viewer (needs a display)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--record-qps", action="store_true",
                        help="record every step's QP into <out>/qps.npz (QP mode; format: qprate.solvers.problemset)")


def _check_record(args: argparse.Namespace, mode: str) -> None:
    """``--record-qps`` needs the QP resolver mode (checked before anything is built)."""
    if args.record_qps and mode != "qp":
        raise ScenarioError(f"--record-qps needs the QP resolver mode (controller.mode = \"qp\", or --mode qp); "
                            f"the run has mode {mode!r}", "controller.mode")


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


def _outputs(args: argparse.Namespace, name: str, files: list[str]) -> list[Path]:
    """Claim ``files`` in ``--out`` or ``out/<name>`` (:func:`claim_output`)."""
    names = [*files, "qps.npz"] if args.record_qps else files
    if args.out is not None:
        return claim_output(args.out, names, force=args.force)
    return claim_output(Path("out") / name, names, force=args.force, option="the output folder (default out/<name>)")


def _duration(value: float, rate: float) -> float:
    """The ``--duration`` option: finite, > 0, at most ``DURATION_MAX`` and ``STEPS_MAX`` control steps."""
    if not math.isfinite(value) or not 0.0 < value <= DURATION_MAX:
        raise UsageError(f"--duration must be > 0 and <= {DURATION_MAX:g} [s]; got {value}", "--duration")
    if value * rate > STEPS_MAX:
        raise UsageError(f"--duration {value:g} s at the scenario's {rate:g} Hz is more than {STEPS_MAX} control "
                         f"steps; at most {STEPS_MAX / rate:g} s", "--duration")
    return float(value)


def _progress(args: argparse.Namespace, total: int, name: str) -> tqdm:
    from tqdm import tqdm

    return tqdm(total=total, unit="step", desc=name, disable=args.no_progress, file=sys.stderr)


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
    from .sim._gl import has_display

    if not has_display():
        raise ViewerUnavailableError(
            "--view needs a display (DISPLAY or WAYLAND_DISPLAY is not set); run without --view to simulate "
            "headless, or start an X server (e.g. Xvfb) and set DISPLAY"
        )


def list_scenarios() -> int:
    """``qprate run --list``: print each shipped scenario's name and description."""
    from .resources import shipped_scenarios
    from .toml_loader import read_toml

    shipped = shipped_scenarios()
    width = max((len(n) for n in shipped), default=0)
    for name, path in shipped.items():
        try:
            description = str(read_toml(path).get("description", ""))
        except ScenarioError:
            description = "(unreadable)"
        print(f"{name:<{width}}  {description}")
    return 0


def main(args: argparse.Namespace) -> int:
    """``qprate run``; returns the exit code (a file with ``[[phase]]`` tables runs as a task script).

    Raises:
        QprateError: bad input (reported by :func:`qprate.cli.main`, exit status 2), all found
            before the run: the scenario, the options, the output folder.
    """
    if args.list:
        return list_scenarios()
    if args.scenario is None:
        raise UsageError("give a scenario: the name of a shipped one (qprate run --list) or the path of a TOML file",
                         "scenario")
    from .resources import scenario_file
    from .sim.log import check_output_folder
    from .tasks.script import is_task_script, read_toml

    if args.out is not None:
        check_output_folder(args.out)
    path = scenario_file(args.scenario)
    with naming_file(path):
        if is_task_script(read_toml(path, ScenarioError, "scenario file")):
            return _main_task(args, path)
        return _main_scenario(args, path)


def _main_scenario(args: argparse.Namespace, path: Path) -> int:
    """Run a scenario file (errors of the file are named by the caller's :func:`naming_file`)."""
    import numpy as np

    from .plotting import FIGURES, save_figures
    from .sim.log import save
    from .sim.scenario import build, load_scenario

    if args.view:
        _check_viewer()
    scenario = load_scenario(path, mode=args.mode)
    if args.duration is not None:
        scenario = dataclasses.replace(scenario, duration=_duration(args.duration, scenario.rate))
    _check_record(args, scenario.mode)
    claimed = _outputs(args, scenario.name, ["log.npz", *(f"{n}.png" for n in FIGURES)])
    log_file, out = claimed[0], claimed[0].parent
    qps_file = claimed[-1] if args.record_qps else None
    setup = build(scenario)
    recorder = _recorder(args, setup.controller, scenario.name, qps_file) if qps_file is not None else None
    bar = _progress(args, setup.steps, scenario.name)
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
          f"{log.meta['wall_time']:.2f} s ({scenario.robot_name}, {scenario.mode} mode)")
    print(f"  final error to target: {err[0] * 1e3:.3f} mm, {np.rad2deg(err[1]):.3f} deg")
    print(f"  max Pinocchio vs MuJoCo MRF mismatch: {fk[0]:.2e} m, {fk[1]:.2e} rad")
    print(f"  median solve time {np.median(log['solve_time']) * 1e3:.3f} ms; paths {sorted(set(log['path'].tolist()))}")
    print(f"  wrote {log_path}")
    for figure in figures:
        print(f"  wrote {figure}")
    _save_recording(recorder)
    return 0


def _run_with_viewer(setup: ScenarioSetup, bar: tqdm) -> RunLog:
    """Run with MuJoCo's passive viewer, paced to real time; closing the viewer ends the run."""
    import mujoco.viewer

    from .sim.runner import RunState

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


def _main_task(args: argparse.Namespace, path: Path) -> int:
    """Run a task script phase by phase; print each phase's outcome and write one log per phase."""
    from .sim.log import save
    from .sim.scenario import with_mode
    from .tasks import build_task, load_task_script, run_task

    if args.view or args.duration is not None:
        raise UsageError("--view and --duration do not apply to task scripts (phases have timeouts)",
                         "--view" if args.view else "--duration")
    script: Any = load_task_script(path)
    if args.mode is not None:
        script = dataclasses.replace(script, scenario=with_mode(script.scenario, args.mode))
    _check_record(args, script.scenario.mode)
    names = [f"phase{i}_{p.name}.npz" for i, p in enumerate(script.phases)]
    claimed = _outputs(args, script.name, names)
    files, qps_file = claimed[: len(names)], (claimed[-1] if args.record_qps else None)
    setup = build_task(script)
    recorder = _recorder(args, setup.controller, script.name, qps_file) if qps_file is not None else None
    bar = _progress(args, setup.steps, script.name)
    try:
        outcomes = run_task(setup, progress=bar.update)
    except QprateError as exc:
        return _failed(args, exc, bar)
    bar.close()
    print(f"task {script.name}: {len(outcomes)} phases ({script.scenario.robot_name}, {script.scenario.mode} mode)")
    for o, file in zip(outcomes, files, strict=False):  # a run may stop before the last phase
        saved = save(o.log, file)
        print(f"  {o.summary()}")
        print(f"    wrote {saved}")
    _save_recording(recorder)
    return 0
