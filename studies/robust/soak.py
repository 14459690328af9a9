"""Soak run: 10^6 control steps of random teleoperation with every source switching on and off.

Kinematic (no MuJoCo): :func:`studies.robust.harness.soak` drives a Panda through a
:class:`~qprate.safety.SafeController` (heartbeat watchdog, halt latch, singularity filter,
speed cap) fed by a summing junction of a joystick (with sample dropouts), a force source
(random wrenches, 1 % NaN samples) and a vision source (poses, with losses), all switched
on and off at random. Prints one progress line per interval (steps, wall time, RSS,
tracemalloc size, p99 and max step time, violations, unhandled exceptions) and a summary:
RSS growth from the first interval's line to the last (per 10^5 steps), of the whole
resident set and of its anonymous part (the heap; the rest is mapped code and data of the
libraries), and both after glibc's ``malloc_trim(0)`` at the end.

Usage::

    python studies/robust/soak.py [--steps 1000000] [--minutes 15] [--resolver qp|general] [--trace]
        [--out studies/robust/soak_output.txt]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # this checkout's qprate, not another install

from qprate.resolvers import QPResolver
from studies.robust.harness import rss_mb, rss_parts_mb, soak


def _rss_after_trim() -> tuple[float, float]:
    """RSS and its anonymous part [MB] after glibc's ``malloc_trim(0)`` (the allocator returns what it kept)."""
    import ctypes

    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        return float("nan"), float("nan")
    return rss_mb(), rss_parts_mb()[0]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--minutes", type=float, default=float("inf"), help="wall-time budget (stops early)")
    parser.add_argument("--interval", type=int, default=50_000)
    parser.add_argument("--resolver", choices=("qp", "general"), default="qp",
                        help="qp: QPResolver() (the compiled step); general: QPResolver('proxqp_dense')")
    parser.add_argument("--model", choices=("panda", "puma560"), default="panda")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--trace", action="store_true", help="trace allocations with tracemalloc (slower)")
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("soak_output.txt"))
    args = parser.parse_args(argv)
    resolver = QPResolver() if args.resolver == "qp" else QPResolver("proxqp_dense")
    lines: list[str] = []

    def emit(line: str) -> None:
        print(line, flush=True)
        lines.append(line)

    emit(f"soak: model={args.model} resolver={type(resolver).__name__} steps={args.steps} "
         f"budget={args.minutes} min seed={args.seed} trace={args.trace} started {time.strftime('%Y-%m-%d %H:%M:%S')}")
    emit(f"{'steps':>9} {'wall s':>8} {'RSS MB':>8} {'anon MB':>8} {'file MB':>8} {'traced MB':>9} {'p99 ms':>7} "
         f"{'max ms':>7} {'violations':>10} {'errors':>6} {'switches':>8}")
    last = None
    rss: list[float] = []
    anon: list[float] = []
    steps_at: list[int] = []
    for p in soak(args.steps, args.seed, model=args.model, interval=args.interval, resolver=resolver,
                  max_seconds=60.0 * args.minutes, trace=args.trace):
        emit(f"{p.steps:9d} {p.seconds:8.1f} {p.rss_mb:8.2f} {p.anon_mb:8.2f} {p.file_mb:8.2f} {p.traced_mb:9.2f} "
             f"{p.p99_ms:7.3f} {p.max_ms:7.2f} {p.violations:10d} {p.errors:6d} {p.switches:8d}")
        rss.append(p.rss_mb)
        anon.append(p.anon_mb)
        steps_at.append(p.steps)
        last = p
    assert last is not None
    growth = rss[-1] - rss[0] if len(rss) > 1 else float("nan")
    span = last.steps - steps_at[0] if len(rss) > 1 else 0
    per = growth / span * 1e5 if span else float("nan")
    anon_per = (anon[-1] - anon[0]) / span * 1e5 if span else float("nan")
    trimmed, anon_trimmed = _rss_after_trim()
    emit(f"summary: steps={last.steps} of {args.steps} requested; p99 step time {last.p99_all_ms:.3f} ms over the "
         f"whole run; halts {last.halts}; watchdog-stopped steps {last.watchdog_stops}; source switches "
         f"{last.switches}")
    emit(f"summary: unhandled exceptions={last.errors}; "
         f"limit/rate violations={last.violations}; RSS first interval {rss[0]:.2f} MB, last {rss[-1]:.2f} MB "
         f"(growth after the first interval {growth:+.2f} MB over {span} steps, {per:+.3f} MB per 10^5 steps); "
         f"anonymous (heap) part {anon[0]:.2f} -> {anon[-1]:.2f} MB ({anon_per:+.3f} MB per 10^5 steps); "
         f"after malloc_trim(0) RSS {trimmed:.2f} MB, anonymous {anon_trimmed:.2f} MB; wall {last.seconds:.1f} s "
         f"({last.seconds / max(last.steps, 1) * 1e3:.3f} ms/step mean)")
    args.out.write_text("\n".join(lines) + "\n")
    ok = last.errors == 0 and last.violations == 0 and np.isfinite(last.p99_ms)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
