"""Benchmark every working QP backend on the shipped problem sets and write REPORT.md.

Usage::

    python studies/solvers/run.py            # full run, writes studies/solvers/REPORT.md + PNGs
    python studies/solvers/run.py --quick --out /tmp/solvers   # a few problems per set

For each backend of :func:`qprate.solvers.available_backends` and each set of
``qprate/data/qpsets/``, every problem is solved twice: *cold* (the backend's state reset
before each problem) and *warm* (the set's problems solved in order by one backend
object, as the controller does). Runtime is the wall time of the ``backend.solve`` call.
An answer is a success when the backend reports SOLVED, :func:`qprate.solvers.verify`
accepts it (feasible to 1e-7, KKT stationarity to 1e-6) and it lies within 1e-6 (max
norm) of the set's stored reference solution (quadprog, cross-checked with daqp).
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import osqp
from proxsuite import proxqp

from qprate.environment import cpu_model, package_lines
from qprate.solvers import QPBackend, QPProblem, Solution, available_backends, load_problem_set, make_backend, verify
from qprate.solvers.casadi_conic import EXCLUDED_PLUGINS, CasadiConic
from qprate.solvers.optimality import stationarity_violation
from qprate.solvers.osqp_native import OSQPNative, constraint_rows
from qprate.solvers.proxqp_dense import ProxQPDense
from qprate.solvers.proxqp_sparse import ProxQPSparse
from qprate.solvers.proxqp_sparse import _fixed_csc as fixed_csc
from qprate.solvers.qpsolvers_backend import QpsolversBackend

ROOT = Path(__file__).resolve().parents[2]
SETS = ("teleop_panda", "singular_puma", "dual_panda_chain")
ACCURACY = 1e-6  # max-norm distance to the reference that counts as correct
SHIFT = 10e-6  # shift of the shifted geometric mean [s]
TIME_LIMIT = 10e-3  # runtime charged to a failed solve [s] (the sets' control period)
MODES = ("cold", "warm")


@dataclass
class Run:
    """Per-problem results of one backend on one set in one mode."""

    times: list[float] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)
    primal: list[float] = field(default_factory=list)
    dual: list[float] = field(default_factory=list)
    gap: list[float] = field(default_factory=list)
    failures: dict[str, int] = field(default_factory=dict)


def duality_gap(problem: QPProblem, sol: Solution) -> float:
    """``|x'Px + q'x + h'z + b'y + ub'max(zb,0) + lb'min(zb,0)|`` with ``zb`` implied by stationarity."""
    x = sol.x
    grad = problem.P @ x + problem.q
    val = float(x @ problem.P @ x + problem.q @ x)
    if problem.G is not None and problem.h is not None and sol.z is not None:
        grad = grad + problem.G.T @ sol.z
        val += float(problem.h @ sol.z)
    if problem.A is not None and problem.b is not None and sol.y is not None:
        grad = grad + problem.A.T @ sol.y
        val += float(problem.b @ sol.y)
    zb = -grad
    if problem.ub is not None:
        pos = np.maximum(zb, 0.0)
        val += float(np.sum(np.where(pos > 0, problem.ub, 0.0) * pos))
    if problem.lb is not None:
        neg = np.minimum(zb, 0.0)
        val += float(np.sum(np.where(neg < 0, problem.lb, 0.0) * neg))
    return abs(val)


def run_backend(backend: QPBackend, problems: list[QPProblem], mode: str) -> Run:
    """Solve ``problems`` in order, resetting the backend before each one when ``cold``."""
    out = Run()
    backend.reset()
    for problem in problems:
        if mode == "cold":
            backend.reset()
        t0 = time.perf_counter()
        sol = backend.solve(problem)
        elapsed = time.perf_counter() - t0
        verdict = verify(problem, sol)
        ok = verdict.ok
        err = float(np.max(np.abs(sol.x - problem.metadata["x_ref"]))) if ok else float("inf")
        if ok:
            ineq, eq = problem.residuals(sol.x)
            out.primal.append(max(ineq, eq))
            out.dual.append(stationarity_violation(problem, sol))
            out.gap.append(duality_gap(problem, sol))
        good = ok and err <= ACCURACY
        if not good:
            reason = (sol.message or verdict.reason or f"{err:.1e} from the reference")[:90]
            key = f"{sol.status.value}: {reason}"
            out.failures[key] = out.failures.get(key, 0) + 1
        out.times.append(elapsed)
        out.success.append(good)
        out.errors.append(err)
    return out


def shgeom(values: np.ndarray, shift: float = SHIFT) -> float:
    """Shifted geometric mean ``exp(mean(log(v + s))) - s``."""
    return float(np.exp(np.mean(np.log(values + shift))) - shift)


def charged_times(run: Run) -> np.ndarray:
    """Runtimes with failed solves charged :data:`TIME_LIMIT`."""
    t = np.array(run.times)
    return np.where(np.array(run.success), t, np.maximum(t, TIME_LIMIT))


def settings_of(backend: QPBackend) -> str:
    """The settings a backend is run with, as text."""
    if isinstance(backend, ProxQPDense | ProxQPSparse):
        return (f"eps_abs={backend.eps_abs:g}, eps_rel=0, duality-gap check at eps_abs, max_iter={backend.max_iter}, "
                f"warm start from previous result, stale-warm-start re-solve, box polishing={backend.polish}")
    if isinstance(backend, OSQPNative):
        return ", ".join(f"{k}={v}" for k, v in backend.settings.items()) + "; box as identity rows"
    if isinstance(backend, CasadiConic):
        return f"options={backend.options}, box_rows={backend.box_rows}, warm start via x0/lam_x0/lam_a0"
    if isinstance(backend, QpsolversBackend):
        return f"{backend.settings or 'solver defaults'} (through qpsolvers.solve_problem, stateless)"
    return "defaults"


def environment() -> list[str]:
    """Lines describing the machine and every solver version."""
    lines = [f"- CPU: {cpu_model()} ({_ncpu()} logical cores); OS: {platform.platform()}",
             f"- Python {platform.python_version()}"]
    lines += package_lines(("numpy", "scipy", "proxsuite", "osqp", "casadi", "qpsolvers", "daqp", "quadprog"))
    lines.append("- casadi plugins (qpOASES, OSQP, DAQP) are the versions bundled with the casadi wheel")
    return lines


def _ncpu() -> int:
    import os

    return os.cpu_count() or 0


def fmt(x: float) -> str:
    """Short scientific notation."""
    return "-" if not np.isfinite(x) else f"{x:.1e}"


def write_report(out: Path, results: dict[str, dict[str, dict[str, Run]]], backends: dict[str, QPBackend],
                 sizes: dict[str, tuple[int, int, str]], traps: list[str], quick: bool, seconds: float) -> Path:
    """Write REPORT.md into ``out`` and return its path."""
    names = list(results)
    lines = ["# QP backends on qprate's per-step problem sets", "",
             "Generated by `python studies/solvers/run.py" + (" --quick" if quick else "") +
             "`; do not edit by hand.", ""]
    lines += ["## Environment", "", *environment(), f"- benchmark wall time: {seconds:.0f} s", ""]
    lines += ["## Problem sets", "", "| set | problems | variables | size on disk | steps with active bounds |",
              "|---|---|---|---|---|"]
    for s, (count, nvar, extra) in sizes.items():
        lines.append(f"| `{s}` | {count} | {nvar} | {extra} |")
    lines += ["", "## Method", "",
              "Each problem is solved *cold* (backend state reset before it) and *warm* (the whole set in order "
              "through one backend object, as in a control loop). Runtime is the wall time of `backend.solve`, "
              "conversions included. A solve succeeds when the backend reports SOLVED, `qprate.solvers.verify` "
              "accepts it (feasibility 1e-7, KKT stationarity 1e-6 relative to max(1, |q|)) and it is within "
              f"{ACCURACY:g} (max norm) of the stored reference (quadprog, agreeing with daqp at "
              "primal_tol 1e-12 to 1e-9). Residuals are measured here, solver-independently: primal = worst "
              "constraint violation, dual = worst KKT stationarity/sign violation (box multipliers implied by "
              "the gradient), gap = duality gap from the returned multipliers.",
              "",
              f"Shifted geometric means of runtime use a shift of {SHIFT * 1e6:.0f} µs; failed solves are charged "
              f"{TIME_LIMIT * 1e3:.0f} ms (the control period), as qpbenchmark charges its time limit. Values "
              "are relative to the best backend of the column (1.0 = best); the best's absolute value is in the "
              "last row. Cold solves of OSQP and ProxQP include their setup; casadi's `conic` function is built "
              "once per problem size and kept, so its cold solves only drop the warm start.", ""]
    lines += ["## Settings", "", "| backend | settings |", "|---|---|"]
    for name in names:
        lines.append(f"| `{name}` | {settings_of(backends[name])} |")
    cols = [(s, m) for s in SETS if s in next(iter(results.values())) for m in MODES]
    header = "| backend | " + " | ".join(f"{s} {m}" for s, m in cols) + " |"
    sep = "|---" * (len(cols) + 1) + "|"
    lines += ["", "## Runtime: shifted geometric mean relative to the best", "", header, sep]
    sgm = {(n, s, m): shgeom(charged_times(results[n][s][m])) for n in names for s, m in cols}
    best = {(s, m): min(sgm[(n, s, m)] for n in names) for s, m in cols}
    for n in sorted(names, key=lambda n: np.mean([sgm[(n, s, m)] / best[(s, m)] for s, m in cols])):
        lines.append(f"| `{n}` | " + " | ".join(f"{sgm[(n, s, m)] / best[(s, m)]:.1f}" for s, m in cols) + " |")
    lines.append("| best [µs] | " + " | ".join(f"{best[c] * 1e6:.0f}" for c in cols) + " |")
    lines += ["", "## Success rate (SOLVED, verified, within 1e-6 of the reference)", "", header, sep]
    for n in names:
        lines.append(f"| `{n}` | " + " | ".join(f"{100 * np.mean(results[n][s][m].success):.1f} %"
                                               for s, m in cols) + " |")
    lines += ["", "## Accuracy (warm-started runs, over verified answers)", "",
              "| backend | set | max distance to reference | median distance | max primal residual | "
              "max dual residual | max duality gap | median time [µs] |", "|---|---|---|---|---|---|---|---|"]
    for n in names:
        for s in SETS:
            if s not in results[n]:
                continue
            r = results[n][s]["warm"]
            errs = np.array(r.errors)
            fin = errs[np.isfinite(errs)]
            lines.append(f"| `{n}` | {s} | {fmt(float(fin.max()) if fin.size else np.nan)} | "
                         f"{fmt(float(np.median(fin)) if fin.size else np.nan)} | "
                         f"{fmt(max(r.primal, default=np.nan))} | {fmt(max(r.dual, default=np.nan))} | "
                         f"{fmt(max(r.gap, default=np.nan))} | {np.median(r.times) * 1e6:.0f} |")
    lines += ["", "## Known issues", ""]
    issues = []
    for n in names:
        for s in SETS:
            for m in MODES:
                r = results[n].get(s, {}).get(m)
                if r is None:
                    continue
                for reason, count in r.failures.items():
                    issues.append(f"- `{n}` on {s} ({m}): {count} x {reason}")
    lines += issues or ["- Every registered backend succeeded on every problem."]
    lines += ["", "Traps measured in this run (not registered configurations):", "", *traps, "",
              "casadi `conic` plugins present in this casadi build but not registered:", ""]
    lines += [f"- `{p}`: {why}" for p, why in EXCLUDED_PLUGINS.items()]
    lines += ["", "## Plots", "", "- `runtime_distribution.png`: per-problem runtime, warm-started, per set",
              "- `accuracy_vs_time.png`: shifted geometric mean runtime against worst distance to the reference", ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines))
    return path


def plots(out: Path, results: dict[str, dict[str, dict[str, Run]]]) -> None:
    """Write the runtime-distribution and accuracy-vs-time PNGs into ``out``."""
    names = list(results)
    sets = [s for s in SETS if s in results[names[0]]]
    fig, axes = plt.subplots(1, len(sets), figsize=(5 * len(sets), 0.35 * len(names) + 2), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, s in zip(axes, sets, strict=True):
        data = [np.array(results[n][s]["warm"].times) * 1e6 for n in names]
        ax.boxplot(data, orientation="horizontal", whis=(1, 99), showfliers=True, flierprops={"markersize": 2})
        ax.set_xscale("log")
        ax.set_title(f"{s} (warm)")
        ax.set_xlabel("runtime [µs]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_yticks(range(1, len(names) + 1), names)
    fig.tight_layout()
    fig.savefig(out / "runtime_distribution.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 5.5))
    markers = {"teleop_panda": "o", "singular_puma": "s", "dual_panda_chain": "^"}
    colors = plt.get_cmap("tab20")(np.linspace(0, 1, max(len(names), 2)))
    for i, n in enumerate(names):
        for s in sets:
            r = results[n][s]["warm"]
            errs = np.array(r.errors)
            fin = errs[np.isfinite(errs)]
            worst = max(float(fin.max()) if fin.size else 1.0, 1e-16)
            ax.scatter(shgeom(charged_times(r)) * 1e6, worst, color=colors[i], marker=markers.get(s, "o"),
                       label=n if s == sets[0] else None)
    ax.axhline(ACCURACY, color="k", ls="--", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("shifted geometric mean runtime, warm [µs]")
    ax.set_ylabel("worst distance to reference (verified answers)")
    ax.set_title("accuracy vs time (o teleop_panda, s singular_puma, ^ dual_panda_chain)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "accuracy_vs_time.png", dpi=110)
    plt.close(fig)


def raw_osqp_errors(problems: list[QPProblem], warm: bool) -> np.ndarray:
    """Distance to the reference of plain OSQP at its own defaults (no qprate safeguards)."""
    solver, errs = None, []
    for p in problems:
        c_mat, lo, hi = constraint_rows(p, box_rows=True)
        p_mat, a_mat = fixed_csc(p.P, upper=True), fixed_csc(c_mat)  # same pattern every step
        if solver is None or not warm:
            solver = osqp.OSQP()
            solver.setup(P=p_mat, q=p.q, A=a_mat, l=lo, u=hi, verbose=False)
        else:
            solver.update(q=p.q, l=lo, u=hi, Px=p_mat.data, Ax=a_mat.data)
        res = solver.solve()
        ok = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        errs.append(float(np.max(np.abs(res.x - p.metadata["x_ref"]))) if ok else np.inf)
    return np.array(errs)


def raw_proxqp_errors(problems: list[QPProblem]) -> np.ndarray:
    """Distance to the reference of plain ProxQP dense at its defaults, warm-started."""
    qp, errs = None, []
    for p in problems:
        if qp is None:
            qp = proxqp.dense.QP(p.n, p.n_eq, 0, True)
            qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            qp.init(p.P, p.q, p.A, p.b, None, None, None, p.lb, p.ub)
        else:
            qp.update(H=p.P, g=p.q, A=p.A, b=p.b, l_box=p.lb, u_box=p.ub)
        qp.solve()
        ok = qp.results.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
        errs.append(float(np.max(np.abs(qp.results.x - p.metadata["x_ref"]))) if ok else np.inf)
    return np.array(errs)


def measure_traps(problems: dict[str, list[QPProblem]]) -> list[str]:
    """How far plain OSQP and ProxQP at their own default tolerances are from the reference."""
    configs = {
        "OSQP 1.x at its defaults (eps_abs = eps_rel = 1e-3, no polishing), set up per problem":
            lambda ps: raw_osqp_errors(ps, warm=False),
        "OSQP 1.x at its defaults, updated and warm-started": lambda ps: raw_osqp_errors(ps, warm=True),
        "ProxQP dense at its defaults (eps_abs = 1e-5), warm-started": raw_proxqp_errors,
    }
    lines = []
    for label, measure in configs.items():
        parts = []
        for s, probs in problems.items():
            e = measure(probs)
            parts.append(f"{s}: {100 * np.mean(e > 1e-3):.0f} % of steps > 1e-3 off, "
                         f"{100 * np.mean(e > 1e-6):.0f} % > 1e-6 off (worst {fmt(float(np.max(e)))})")
        lines.append(f"- {label}: " + "; ".join(parts))
    return lines


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description="Benchmark the QP backends on the shipped problem sets.")
    parser.add_argument("--quick", action="store_true", help="a few problems per set (for tests)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default: studies/solvers; with --quick a new temporary folder)")
    parser.add_argument("--sets", type=Path, default=ROOT / "qprate" / "data" / "qpsets", help="problem-set folder")
    parser.add_argument("--backends", nargs="*", default=None, help="registry names (default: all working)")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    if args.out is None:  # a quick run never overwrites the committed report
        args.out = Path(tempfile.mkdtemp(prefix="qprate_solvers_")) if args.quick else Path(__file__).resolve().parent
    args.out.mkdir(parents=True, exist_ok=True)
    problems, sizes = {}, {}
    for s in SETS:
        path = args.sets / f"{s}.npz"
        probs = load_problem_set(path)
        active = np.mean([p.metadata["active_bounds"] > 0 for p in probs])
        sizes[s] = (len(probs), probs[0].n, f"{path.stat().st_size / 1e3:.0f} kB | {100 * active:.0f} %")
        problems[s] = probs[:6] if args.quick else probs
    names = list(args.backends or available_backends())
    results: dict[str, dict[str, dict[str, Run]]] = {}
    backends: dict[str, QPBackend] = {}
    for name in names:
        backends[name] = make_backend(name)
        results[name] = {}
        for s, probs in problems.items():
            results[name][s] = {m: run_backend(make_backend(name), probs, m) for m in MODES}
        ok = np.mean([np.mean(results[name][s][m].success) for s in problems for m in MODES])
        print(f"{name:20s} success {100 * ok:.1f} %", file=sys.stderr, flush=True)
    traps = measure_traps(problems)
    plots(args.out, results)
    report = write_report(args.out, results, backends, sizes, traps, args.quick, time.perf_counter() - t0)
    print(report)
    return report


if __name__ == "__main__":
    main()
