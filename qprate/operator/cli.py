"""``qprate operator``: the browser operator station for shared control (docs/operator.md).

Serves a web page (viser) that runs a task in the MuJoCo plant in real time and lets a human
operator drive its MRF beside the autonomous sources: sticks with a dead-man button, keys, a
gamepad, a 3-D gizmo; source switches, gains, resolver mode, halt and restart; live plots and
status; force reflection. Open the printed address in a browser; stop with Ctrl-C.

The page binds to 127.0.0.1 (this machine only) unless ``--host`` says otherwise. The task is
a single-arm scenario (``--scenario``, default ``reach_panda``), a single-arm task script
(``--task``, e.g. ``shared_control_panda``) or a cell task script (``--task beam_insertion``:
the dual-arm beam cell, :class:`~qprate.operator.cell_rig.CellRig`).

Exit codes: 0 after Ctrl-C or ``--duration``; 2 invalid input (a file, an option), or viser
not installed (``pip install "qprate[operator]"``).
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

from ..errors import UsageError
from .rigs import DEFAULT_DEADBAND, DEFAULT_TIMEOUT

#: Range of ``--watchdog`` [s].
WATCHDOG_RANGE = (0.05, 2.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``qprate operator``."""
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--scenario", default=None,
                       help="a shipped scenario name or a scenario file (default: reach_panda)")
    which.add_argument("--task", default=None,
                       help="a shipped task script name or file: single-arm (e.g. shared_control_panda) or the "
                            "dual-arm beam cell (beam_insertion)")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind; 127.0.0.1 serves this machine only")
    parser.add_argument("--port", type=int, default=8080, help="TCP port of the page, 1..65535")
    parser.add_argument("--watchdog", type=float, default=DEFAULT_TIMEOUT,
                        help=f"operator watchdog timeout [s], {WATCHDOG_RANGE[0]:g}..{WATCHDOG_RANGE[1]:g}")
    parser.add_argument("--duration", type=float, default=None,
                        help="stop after this many seconds of wall time (default: run until Ctrl-C)")


def _check(args: argparse.Namespace) -> None:
    """Every option, before anything is built (:class:`~qprate.errors.UsageError` naming it)."""
    prog = "qprate operator"
    if isinstance(args.port, bool) or not isinstance(args.port, int) or not 1 <= args.port <= 65535:
        raise UsageError(f"--port must be an integer in [1, 65535]; got {args.port!r}", "--port", prog)
    if not isinstance(args.host, str) or not args.host.strip():
        raise UsageError("--host must be a non-empty address", "--host", prog)
    lo, hi = WATCHDOG_RANGE
    if not (math.isfinite(args.watchdog) and lo <= args.watchdog <= hi):
        raise UsageError(f"--watchdog must lie in [{lo:g}, {hi:g}] s; got {args.watchdog:g}", "--watchdog", prog)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be a finite number of seconds > 0; got {args.duration:g}",
                         "--duration", prog)


def rig_factory(scenario: str | None, task: str | None, *, watchdog: float = DEFAULT_TIMEOUT,
                deadband: float = DEFAULT_DEADBAND) -> Any:
    """A factory of the rig a ``--scenario`` / ``--task`` names: an arm, or the beam cell for a cell task script.

    Raises:
        ScenarioError / TaskScriptError: the file cannot be read (the rig itself checks the rest when built).
    """
    if task is not None:
        from ..errors import TaskScriptError
        from ..resources import task_file
        from ..toml_loader import is_cell_task, read_toml

        path = task_file(task)
        if is_cell_task(read_toml(path, TaskScriptError, "task script")):
            from .cell_rig import CellRig

            def cell() -> Any:
                return CellRig(path, timeout=watchdog, deadband=deadband)
            return cell
        kind, source = "task", str(path)
    else:
        kind, source = "scenario", scenario if scenario is not None else "reach_panda"
    from .rigs import ArmRig

    def arm() -> Any:
        return ArmRig(kind, source, timeout=watchdog, deadband=deadband)
    return arm


def main(args: argparse.Namespace) -> int:
    """Serve the page until Ctrl-C or ``--duration``; returns the exit status."""
    _check(args)
    from .page import OperatorPage
    from .session import OperatorSession

    factory = rig_factory(args.scenario, args.task, watchdog=args.watchdog)
    session = OperatorSession(factory)
    try:
        page = OperatorPage(session, host=args.host, port=args.port, title=f"qprate operator: {session.rig.name}")
    except BaseException:
        session.close()
        raise
    page.start()
    print(f"qprate operator: {session.rig.name} at {page.url} (Ctrl-C to stop)", flush=True)
    try:
        end = math.inf if args.duration is None else time.monotonic() + args.duration
        while time.monotonic() < end:
            time.sleep(min(0.2, max(0.0, end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        page.stop()
    print(f"qprate operator: stopped after {session.steps} control steps ({session.overruns} skipped)", flush=True)
    return 0
