"""The long robustness runs (10^5 steps or commands each), stored for ``studies/robust/report.py``.

Each run writes ``studies/robust/long/<kind>_<target>.json``: the command that produced it,
the date, the Python version, the wall time and every figure of the run. The report reads
those files; the runs use the seeds of the ``slow`` tests of ``tests/test_robust.py`` and
``tests/test_robust_cell.py``, so those tests assert on exactly these runs.

Runs:

* ``fuzz <model>``: :func:`studies.robust.harness.fuzz`, 10^5 steps, seed 12, for
  ``puma560``, ``panda``, ``dual_distributed``, ``dual_coupled``.
* ``speed <model>``: :func:`studies.robust.harness.speed`, 10^5 commands, seed 9, for
  ``puma560``, ``panda``.
* ``cell_speed <method>-<mode>``: :func:`studies.robust.harness.speed_cell`, 10^5 commands,
  seed 15, for ``distributed`` / ``coupled`` and ``separate`` / ``joint``.

Records stored before the stacked cell controller was renamed coupled are read under
their old names (``dual_stacked``, ``stacked-<mode>``) until the runs are repeated.

Usage::

    python studies/robust/long_runs.py fuzz puma560
    python studies/robust/long_runs.py cell_speed coupled-joint
    python studies/robust/long_runs.py all            # every run, one after the other
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # this checkout's qprate, not another install

from studies.robust import harness as H

HERE = Path(__file__).resolve().parent
OUT = HERE / "long"
N = 100_000
RUNS: dict[str, tuple[str, ...]] = {
    "fuzz": ("puma560", "panda", "dual_distributed", "dual_coupled"),
    "speed": ("puma560", "panda"),
    "cell_speed": ("distributed-separate", "distributed-joint", "coupled-separate", "coupled-joint"),
}
SEEDS = {"fuzz": 12, "speed": 9, "cell_speed": 15}  #: the seeds of the slow tests
#: Names of the coupled runs stored before the stacked cell controller was renamed coupled.
LEGACY_TARGETS = {"dual_coupled": "dual_stacked", "coupled-separate": "stacked-separate",
                  "coupled-joint": "stacked-joint"}


def _plain(value: Any) -> Any:
    """JSON-ready copy: Counters and tuples to dicts and lists, non-finite floats to strings."""
    if isinstance(value, Counter):
        return dict(sorted(value.items()))
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def path_of(kind: str, target: str) -> Path:
    """Where the run ``kind target`` is stored."""
    return OUT / f"{kind}_{target}.json"


def run(kind: str, target: str, n: int = N) -> dict[str, Any]:
    """Run one long measurement and store it; returns the stored record."""
    if target not in RUNS.get(kind, ()):
        raise SystemExit(f"unknown run {kind} {target}; known: " +
                         "; ".join(f"{k} {'|'.join(v)}" for k, v in RUNS.items()))
    seed = SEEDS[kind]
    t0 = time.perf_counter()
    if kind == "fuzz":
        stats: Any = H.fuzz(target, n, seed=seed)
        extra = {"ok": stats.ok}
    elif kind == "speed":
        stats = H.speed(target, n, seed=seed)
        extra = {"ok": max(stats.max_speed, stats.max_chord_speed) <= stats.v_max + H.SPEED_TOL}
    else:
        method, mode = target.split("-")
        stats = H.speed_cell(method, mode, n, seed=seed)
        extra = {"ok": max(*stats.max_speed, *stats.max_chord_speed) <= stats.v_max + H.SPEED_TOL}
    seconds = time.perf_counter() - t0
    record = {
        "command": f"python studies/robust/long_runs.py {kind} {target}" + ("" if n == N else f" --n {n}"),
        "kind": kind, "target": target, "n": n, "seed": seed,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"), "python": platform.python_version(),
        "seconds": round(seconds, 1), **extra,
        # not dataclasses.asdict: it rebuilds a Counter from (key, value) pairs, counting the pairs
        "stats": _plain({f.name: getattr(stats, f.name) for f in dataclasses.fields(stats)}),
    }
    OUT.mkdir(exist_ok=True)
    path_of(kind, target).write_text(json.dumps(record, indent=1) + "\n")
    return record


def load() -> dict[tuple[str, str], dict[str, Any]]:
    """Every stored run, by ``(kind, target)``."""
    out = {}
    for kind, targets in RUNS.items():
        for target in targets:
            p = path_of(kind, target)
            if not p.is_file() and target in LEGACY_TARGETS:
                p = path_of(kind, LEGACY_TARGETS[target])
            if p.is_file():
                out[(kind, target)] = json.loads(p.read_text())
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("kind", choices=(*RUNS, "all"))
    parser.add_argument("target", nargs="?", help="model, or <method>-<mode> for cell_speed (not with 'all')")
    parser.add_argument("--n", type=int, default=N, help="steps or commands (default 10^5)")
    args = parser.parse_args(argv)
    todo = ([(k, t) for k, ts in RUNS.items() for t in ts] if args.kind == "all"
            else [(args.kind, t) for t in ([args.target] if args.target else RUNS[args.kind])])
    ok = True
    for kind, target in todo:
        print(f"{kind} {target}: {args.n} ...", flush=True)
        rec = run(kind, target, args.n)
        ok &= bool(rec["ok"])
        print(f"{kind} {target}: {'ok' if rec['ok'] else 'FAILED'} in {rec['seconds']} s -> "
              f"{path_of(kind, target).relative_to(HERE.parent.parent)}", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
