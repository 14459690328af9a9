"""``qprate campaign SPEC.toml --out DIR``: a Monte Carlo campaign of closed-loop runs on Dask.

Runs every combination of the spec's axes (format in ``docs/campaigns.md``) on a local
``dask.distributed`` cluster (one single-threaded worker process per core, or ``--workers
N``, bound to 127.0.0.1) or, with ``--scheduler tcp://HOST:PORT``, on the workers of any
running Dask scheduler; shows a progress bar (finished runs; succeeded, failed, raised,
retried), writes one row per run to ``DIR/results.parquet`` as the runs finish, and at the
end ``DIR/REPORT.md`` with its plots. Started again with the same ``--out``, it skips the
runs already recorded and runs the rest. ``qprate campaign --report-only DIR`` writes the
report of ``DIR`` again without running anything.

Exit codes: 0 the campaign ran to its end (whatever its runs' outcomes: see the report); 2
invalid input (the spec, an option, the output folder; reported by :mod:`qprate.cli`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import UsageError

PROG = "qprate campaign"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``qprate campaign``."""
    parser.add_argument("spec", nargs="?", type=Path, default=None,
                        help="campaign spec (TOML), e.g. problems/campaigns/beam_smoke.toml")
    parser.add_argument("--out", type=Path, default=None, help="output folder (results, report, plots)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local worker processes (default: one per core); not with --scheduler")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="address of a running Dask scheduler, e.g. tcp://127.0.0.1:8786")
    parser.add_argument("--report-only", type=Path, default=None, metavar="DIR",
                        help="write DIR/REPORT.md and the plots again from DIR's results; run nothing")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--force", action="store_true",
                        help="replace the results of another spec in --out (the same spec resumes without it)")


def main(args: argparse.Namespace) -> int:
    """Run ``qprate campaign`` (module doc); returns the exit status.

    Raises:
        UsageError: a missing or conflicting option, or ``--workers`` below 1.
        ScenarioError: an invalid spec (named with the file and field).
        OutputPathError: an output folder that cannot be written, or ``--report-only`` on a
            folder that holds no campaign.
    """
    if args.report_only is not None:
        given = [o for o, v in (("SPEC", args.spec), ("--out", args.out), ("--workers", args.workers),
                                ("--scheduler", args.scheduler)) if v is not None]
        if given:
            raise UsageError(f"--report-only DIR runs nothing; it takes no {', '.join(given)}", "--report-only", PROG)
        from .report import write_report

        path = write_report(args.report_only)
        print(f"report: {path}")
        return 0
    if args.spec is None:
        raise UsageError("give a campaign spec (SPEC.toml) or --report-only DIR", "spec", PROG)
    if args.out is None:
        raise UsageError("--out DIR is required: the folder of the results and the report", "--out", PROG)
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise UsageError(f"--workers must be an integer in [1, 1024]; got {args.workers}", "--workers", PROG)
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("--workers and --scheduler exclude each other: an external scheduler has its own workers "
                         "(start them with 'dask worker')", "--workers", PROG)
    if args.scheduler is not None and "://" not in args.scheduler:
        raise UsageError(f"--scheduler must be an address like tcp://127.0.0.1:8786; got {args.scheduler!r}",
                         "--scheduler", PROG)
    from .driver import run_campaign
    from .spec import load_spec

    spec = load_spec(args.spec)
    print(f"campaign {spec.name}: {spec.run_count} runs of task {spec.task_name!r} -> {args.out}", flush=True)
    res = run_campaign(spec, args.out, workers=args.workers, scheduler=args.scheduler,
                       progress=not args.no_progress, force=args.force)
    print(f"{res.finished} runs recorded ({res.ok} succeeded, {res.failed} failed, {res.errors} raised), "
          f"{res.skipped} already recorded, {res.retried} retried after a worker died; {res.wall_time:.1f} s on "
          f"{res.scheduler} ({res.workers} workers)")
    print(f"results: {res.results}")
    if res.report is not None:
        print(f"report: {res.report}")
    return 0


__all__ = ["add_arguments", "main"]
