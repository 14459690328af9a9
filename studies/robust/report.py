"""Regenerate ``studies/robust/REPORT.md``: the reliability measurements of points 1-9.

Runs :mod:`studies.robust.harness` at report sizes (fuzz, out-of-limit recovery, solver
trouble, singularity sweeps and approaches on single arms and on a dual-arm cell, watchdog,
direction preservation, speed cap on single arms and cells, force control in MuJoCo),
counts the configuration-validation cases of ``tests/test_robust.py``, and reads what the
separate long commands stored:

* the 10^5-step fuzz and the 10^5-command speed caps, ``studies/robust/long/*.json``,
  written by ``studies/robust/long_runs.py``;
* the 10^6-step soak, ``soak_output.txt``, written by ``studies/robust/soak.py``;
* the RSS probe of the soak's pieces, ``rss_probe_output.txt``, written by
  ``studies/robust/rss_probe.py``.

Usage::

    python studies/robust/report.py [--quick]
    python studies/robust/report.py --stored-only   # refresh only what the long commands stored
    python studies/robust/report.py --soak-only     # refresh section 9 only
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # this checkout's qprate, not another install

from qprate import QprateError
from qprate.safety import check_force_gain
from studies.robust import harness as H

sys.path.insert(0, str(Path(__file__).resolve().parent))
import long_runs  # studies/robust/long_runs.py: where the long runs are stored

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent


def _config_cases() -> tuple[int, list[str]]:
    """Build every malformed configuration of ``tests/test_robust.py``; return the count and the failures."""
    spec = importlib.util.spec_from_file_location("test_robust", ROOT / "tests" / "test_robust.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    failures = []
    for name, (build, field) in mod.CONFIG_CASES.items():
        try:
            build()
        except Exception as exc:  # the report counts, the tests assert
            if not (isinstance(exc, QprateError) and re.search(field, str(exc))):
                failures.append(name)
        else:
            failures.append(name)
    return len(mod.CONFIG_CASES), failures


SOAK_HEADING = "## 9. Soak"
LONG_FUZZ_HEADING = "### 10^5 steps per model"
LONG_SPEED_HEADING = "### 10^5 commands per arm and per cell"


def _num(pattern: str, text: str) -> float:
    m = re.search(pattern, text)
    return float(m.group(1)) if m else float("nan")


def _soak_section() -> list[str]:
    lines = [SOAK_HEADING, ""]
    soak_file = HERE / "soak_output.txt"
    if not soak_file.is_file():
        return [*lines, "No soak output found: run `nice -n 19 python studies/robust/soak.py`.", ""]
    text = soak_file.read_text().rstrip()
    steps = _num(r"summary: steps=(\d+)", text)
    asked = _num(r"of (\d+) requested", text)
    p99 = _num(r"p99 step time ([\d.]+) ms over the whole run", text)
    first = _num(r"RSS first interval ([\d.]+) MB", text)
    last = _num(r"last ([\d.]+) MB \(growth", text)
    per = _num(r"([+-][\d.]+) MB per 10\^5 steps\); anonymous", text)
    anon_first = _num(r"anonymous \(heap\) part ([\d.]+) ->", text)
    anon_last = _num(r"anonymous \(heap\) part [\d.]+ -> ([\d.]+) MB", text)
    anon_per = _num(r"-> [\d.]+ MB \(([+-][\d.]+) MB per 10\^5 steps", text)
    trimmed = _num(r"after malloc_trim\(0\) RSS ([\d.]+) MB", text)
    anon_trimmed = _num(r"after malloc_trim\(0\) RSS [\d.]+ MB, anonymous ([\d.]+) MB", text)
    exc = _num(r"unhandled exceptions=(\d+)", text)
    viol = _num(r"limit/rate violations=(\d+)", text)
    done = "ran to completion" if steps == asked else f"stopped after {steps:.0f} of {asked:.0f} steps"
    lines += ["`nice -n 19 python studies/robust/soak.py` (kinematic Panda, `SafeController` with heartbeat, halt, "
              "singularity filter and speed cap; joystick with dropouts, force with 1 % NaN, vision with losses, all "
              "switched at random; heartbeat lost about every 10 s for about 0.5 s, halts commanded and released at "
              "random). Step times include the junction and the safety layer; the machine was shared with other "
              "jobs (the run itself at the lowest priority), so the tail of the step times reflects its load.", ""]
    lines += [f"The run {done}: {exc:.0f} unhandled exceptions, {viol:.0f} limit or rate violations, p99 step "
              f"time {p99:.3f} ms. RSS {first:.2f} MB at the first progress line and {last:.2f} MB at the last "
              f"({per:+.3f} MB per 10^5 steps in between); its anonymous part (the heap) {anon_first:.2f} -> "
              f"{anon_last:.2f} MB ({anon_per:+.3f} MB per 10^5 steps), the rest being file-backed pages of the "
              f"mapped libraries. After `malloc_trim(0)` at the end: RSS {trimmed:.2f} MB, anonymous "
              f"{anon_trimmed:.2f} MB.", ""]
    lines += ["Output, verbatim:", "", "```", text, "```", ""]
    lines += _rss_probe_section(_num(r"growth after the first interval [+-][\d.]+ MB over (\d+) steps", text))
    return lines


def _rss_probe_section(soak_span: float = float("nan")) -> list[str]:
    probe = HERE / "rss_probe_output.txt"
    lines = ["### Where the earlier RSS growth came from", ""]
    if not probe.is_file():
        return [*lines, "No probe output: run `nice -n 19 python studies/robust/rss_probe.py --arena-max 2`.", ""]
    lines += ["`nice -n 19 python studies/robust/rss_probe.py --arena-max 2` runs each piece of the soak loop alone, "
              "in a fresh process (default glibc, and with `MALLOC_ARENA_MAX=2`), trims the heap after a warm-up, "
              "and samples RSS every tenth of the run, split into its anonymous part (the heap) and its "
              "file-backed part (mapped code and data of Python and the libraries); `heap kept` is the anonymous "
              "growth still there after glibc's `malloc_trim(0)` at the end (what the allocator kept but had "
              "freed is given back). `rig` is the soak's control step (inputs, kinematics, junction, "
              "supervised QP step) without any timing bookkeeping; `rig_old_timing` adds the soak's former "
              "step-time bookkeeping (a lazily mapped `np.zeros` buffer of every step time written step by step, "
              "`np.percentile` of its growing slice every 50,000 steps); `rig_new_timing` the current one "
              "(`StepTimes`: buffers written at construction, percentiles by in-place partition of a preallocated "
              "copy). Output, verbatim:", "", "```", probe.read_text().rstrip(), "```", ""]
    rows = _probe_rows(probe.read_text())
    default = {name: v for (name, alloc), v in rows.items() if alloc == "default"}
    if default:
        growing = [f"`{n}` ({v['anon']:+.3f} MB, {v['kept']:+.3f} MB kept after the trim)"
                   for n, v in default.items() if v["anon"] > 0.1]
        flat = [f"`{n}` {v['anon']:+.3f}" for n, v in default.items() if v["anon"] <= 0.1]
        lines += ["Heap (anonymous) growth per 10^5 steps with the default allocator: more than 0.1 MB in "
                  + (", ".join(growing) if growing else "no piece") + "; within 0.1 MB in "
                  + (", ".join(flat) if flat else "no piece") + ". For comparison, a float32 buffer written one "
                  "entry per step and mapped lazily grows by 4 bytes per step, 0.381 MB per 10^5 steps. (Linux's RSS "
                  "counters are updated in per-thread or per-CPU batches of pages, so differences of a few hundred "
                  "kB between two readings are not resolved.)", ""]
        old = default.get("old_timing")
        if old is not None:
            lines += [f"The former bookkeeping alone (`old_timing`) keeps {old['kept']:+.3f} MB of heap per 10^5 "
                      "steps after the trim, the lazily mapped buffer's share; the rest of its growth, "
                      f"{old['anon'] - old['kept']:+.3f} MB, is memory freed by the percentile copies that glibc "
                      "kept and gives back on the trim. The file-backed part grows when code runs for the first "
                      "time (here the percentile's), once. The probe's runs start 10^4 steps after the set-up, so "
                      "what is allocated once when a code path is first met (the first halt, watchdog stop or "
                      "singular configuration of the random operator) counts in `rig`; the soak above measures "
                      f"the heap over the {soak_span:,.0f} steps after its first progress line.", ""]
    return lines


def _probe_rows(text: str) -> dict[tuple[str, str], dict[str, float]]:
    """The probe's table rows: ``(piece, allocator) -> {rss, anon, file, kept}`` growth per 10^5 steps [MB]."""
    out = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) != 9 or parts[0] == "piece":
            continue
        try:
            rss, anon, file, kept = (float(x) for x in parts[5:9])
        except ValueError:
            continue
        out[(parts[0], parts[1])] = {"rss": rss, "anon": anon, "file": file, "kept": kept}
    return out


def _long_fuzz_section() -> list[str]:
    runs = long_runs.load()
    lines = [LONG_FUZZ_HEADING, ""]
    have = [(m, runs[("fuzz", m)]) for m in long_runs.RUNS["fuzz"] if ("fuzz", m) in runs]
    if not have:
        return [*lines, "Not run yet: `nice -n 19 python studies/robust/long_runs.py fuzz` (stores "
                "`studies/robust/long/fuzz_<model>.json`).", ""]
    lines += ["Stored by `python studies/robust/long_runs.py fuzz <model>` (seed 12, the seed of the slow test "
              "`pytest -m slow tests/test_robust.py -k fuzz_long`, which asserts on this very run); the command, "
              "date and wall time of each row are in its JSON file.", ""]
    lines += ["| model | command | date | steps run | bad inputs | of which gains not numbers | named errors raised | "
              "unnamed errors | state changed | NaN wrench dropped | worst limit excess [rad] | worst rate excess "
              "[rad/s] | worst speed-cap excess [m/s] | NaN outputs | slowest step [ms] | wall [s] | ok |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for m, r in have:
        st = r["stats"]
        bad = st["bad_inputs"]
        raised = ", ".join(f"{k} {v}" for k, v in sorted(st["raised"].items()))
        lines.append(
            f"| {m} | {_command(r, 'fuzz', m)} | {r['date'][:10]} | {st['good_steps']}/{st['steps']} | "
            f"{sum(bad.values())} | {bad.get('gains_not_numbers', 0)} | {raised} | {st['unnamed_errors']} | "
            f"{st['state_changed']} | {st['dropped_wrenches']} | {float(st['limit_excess']):.1e} | "
            f"{max(float(st['rate_excess']), 0.0):.1e} | {max(float(st['speed_excess']), 0.0):.1e} | "
            f"{st['nonfinite_outputs']} | {st['max_step_time'] * 1e3:.1f} | {r['seconds']:.0f} | "
            f"{'yes' if r['ok'] else 'NO'} |")
    lines += ["", "The new input kinds of the same runs (see the table of this report above for what they are):", ""]
    lines += _kinds_table([(m, r["stats"]) for m, r in have])
    missing = [m for m in long_runs.RUNS["fuzz"] if ("fuzz", m) not in runs]
    if missing:
        lines += ["", f"Not run yet: {', '.join(missing)}."]
    return [*lines, ""]


def _command(r: dict, kind: str, target: str) -> str:
    """The command of a stored run; a run stored under a target's earlier name shows today's command and its date."""
    if r["target"] == target:
        return f"`{r['command']}`"
    return f"`python studies/robust/long_runs.py {kind} {target}` (not rerun since {r['date'][:10]})"


def _kinds_table(rows: list[tuple[str, dict]]) -> list[str]:
    """Other representations, extreme magnitudes and extreme settings of fuzz runs (stats as dicts)."""
    out = ["| model | steps compared with a native twin, per entry point | of which in other representations | "
           "inputs per representation | mismatches | extreme-magnitude steps | refused by a named error | "
           "limits broken (no tolerance) | NaN outputs | out-of-range settings refused | library warnings |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for m, st in rows:
        if "checked_steps" not in st:
            out.append(f"| {m} | not in this run (stored before the new input kinds) | - | - | - | - | - | - | - | - "
                       "| - |")
            continue
        checked = ", ".join(f"{k} {v}" for k, v in sorted(st["checked_steps"].items()))
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(st["repr_inputs"].items()))
        extreme = ", ".join(f"{k} {v}" for k, v in sorted(st["extreme_steps"].items()))
        ext_raised = ", ".join(f"{k} {v}" for k, v in sorted(st["extreme_raised"].items())) or "0"
        warn = "; ".join(f"{k} ({v})" for k, v in sorted(st.get("warnings", {}).items())) or "none"
        out.append(f"| {m} | {checked} | {st['repr_steps']} | {kinds} | {st['mismatches']} | {extreme} | "
                   f"{ext_raised} | {st['limit_breaks']} | {st['nonfinite_outputs']} | "
                   f"{st['bad_inputs'].get('settings', 0)} | {warn} |")
    return out


def _long_speed_section() -> list[str]:
    runs = long_runs.load()
    lines = [LONG_SPEED_HEADING, ""]
    singles = [runs[("speed", m)] for m in long_runs.RUNS["speed"] if ("speed", m) in runs]
    cells = [{**runs[("cell_speed", m)], "current": m} for m in long_runs.RUNS["cell_speed"]
             if ("cell_speed", m) in runs]
    if not singles and not cells:
        return [*lines, "Not run yet: `nice -n 19 python studies/robust/long_runs.py speed` and "
                "`... long_runs.py cell_speed`.", ""]
    tops = [float(r["stats"]["max_speed"]) for r in singles] + [
        float(v) for r in cells for v in (*r["stats"]["max_speed"], *r["stats"]["max_chord_speed"])]
    tops += [float(r["stats"]["max_chord_speed"]) for r in singles]
    excess = max(tops) - 0.25
    lines += ["Stored by `python studies/robust/long_runs.py speed <arm>` (seed 9) and `... cell_speed "
              "<method>-<mode>` (seed 15), the seeds of the slow tests `test_speed_cap_long` and "
              "`test_cell_speed_cap_long`. Speeds are recomputed from Pinocchio frame Jacobians (instantaneous) and "
              "from the forward kinematics of the integrated angles (chord), independently of the cap's own "
              "arithmetic, and printed to 17 digits: the largest of them "
              + (f"exceeds 0.25 m/s by {excess:.1e} m/s (rounding of the recomputation; the tests allow 1e-12)."
                 if excess > 0 else f"is {excess + 0.25:.17g} m/s."), ""]
    if singles:
        lines += ["| arm | command | commands | capped | max instantaneous speed [m/s] | max chord speed [m/s] | "
                  "wall [s] | ok |", "|---|---|---|---|---|---|---|---|"]
        for r in singles:
            st = r["stats"]
            lines.append(f"| {r['target']} | {_command(r, 'speed', r['target'])} | {st['commands']} | {st['capped']} | "
                         f"{st['max_speed']:.17g} | {st['max_chord_speed']:.17g} | {r['seconds']:.0f} | "
                         f"{'yes' if r['ok'] else 'NO'} |")
        lines.append("")
    if cells:
        lines += _cell_speed_table(cells)
    return lines


def _cell_speed_table(rows: list[dict]) -> list[str]:
    """Rows of :class:`~studies.robust.harness.CellSpeedStats` (as stored dicts, with or without a command)."""
    out = ["| cell controller, mode | command | commands | capped | max instantaneous speed left / right [m/s] | "
           "max chord speed left / right [m/s] | common factor set by left / right | commands with unequal factors | "
           "resolved again at the common factor | MRF twists equal (<= 1e-9) after the cap | largest residual "
           "after the cap [m/s, rad/s] | ok |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        st = r["stats"]
        joint = st["mode"] == "joint"
        sp = " / ".join(f"{v:.17g}" for v in st["max_speed"])
        ch = " / ".join(f"{v:.17g}" for v in st["max_chord_speed"])
        lim = " / ".join(str(v) for v in st["limited_by"]) if joint else "-"
        eq = f"{st['consistent_after']}/{st['commands']}" if joint else "-"
        mm = f"{float(st['max_mismatch']):.1e}" if joint else "-"
        resc = str(st["rescaled"]) if joint and st["method"] == "distributed" else "-"
        cmd = _command(r, "cell_speed", r.get("current", r.get("target", ""))) if "command" in r else "this report"
        method = r["current"].split("-")[0] if "current" in r else st["method"]
        out.append(f"| {method}, {st['mode']} | {cmd} | {st['commands']} | {st['capped']} | {sp} | {ch} | "
                   f"{lim} | {st['unequal_scales'] if joint else '-'} | {resc} | {eq} | {mm} | "
                   f"{'yes' if r.get('ok', True) else 'NO'} |")
    return [*out, ""]


def _replace(text: list[str], heading: str, block: list[str]) -> list[str]:
    """Replace the section under ``heading`` (up to the next heading of its level or above) by ``block``."""
    level = len(heading) - len(heading.lstrip("#"))
    if heading not in text:
        raise SystemExit(f"REPORT.md has no section {heading!r}: regenerate it in full first")
    start = text.index(heading)
    end = next((i for i in range(start + 1, len(text))
                if text[i].startswith("#") and len(text[i]) - len(text[i].lstrip("#")) <= level), len(text))
    return [*text[:start], *block, *text[end:]]


def _refresh(which: str) -> int:
    report = HERE / "REPORT.md"
    text = report.read_text().splitlines()
    text = _replace(text, SOAK_HEADING, _soak_section())
    if which == "stored":
        text = _replace(text, LONG_FUZZ_HEADING, _long_fuzz_section())
        text = _replace(text, LONG_SPEED_HEADING, _long_speed_section())
    report.write_text("\n".join(text).rstrip("\n") + "\n")
    print(f"refreshed {'section 9' if which == 'soak' else 'the stored sections'} of {report}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run of the report)")
    parser.add_argument("--soak-only", action="store_true",
                        help="only replace section 9 of the existing REPORT.md with the current soak output")
    parser.add_argument("--stored-only", action="store_true",
                        help="only replace what the long commands stored (10^5 runs, soak, RSS probe)")
    args = parser.parse_args(argv)
    if args.soak_only or args.stored_only:
        return _refresh("soak" if args.soak_only else "stored")
    n_fuzz = 2000 if args.quick else 10_000
    n_speed = 1000 if args.quick else 10_000
    n_dir = 500 if args.quick else 3000
    out: list[str] = []
    t_all = time.perf_counter()
    timings: dict[str, float] = {}

    class _Timed:
        def __init__(self, key: str) -> None:
            self.key = key

        def __enter__(self) -> None:
            self.t = time.perf_counter()

        def __exit__(self, *exc: object) -> None:
            timings[self.key] = time.perf_counter() - self.t
            print(f"  {self.key}: {timings[self.key]:.1f} s", flush=True)

    def timed(key: str) -> _Timed:
        return _Timed(key)


    w = out.append
    w("# Reliability of qprate: bad input, infeasible steps, singularities, watchdog, halt, fuzz and soak")
    w("")
    w(f"Regenerated by `python studies/robust/report.py{' --quick' if args.quick else ''}` on "
      f"{time.strftime('%Y-%m-%d')} ({platform.python_version()}, {platform.machine()}). The measurements are "
      "in `studies/robust/harness/`; the tests that assert on them are `tests/test_robust.py`, "
      "`tests/test_robust_cell.py` and `tests/test_robust_plant.py`. Control period 2 ms throughout; QP mode = "
      "`QPResolver` (ProxQP dense).")
    w("")

    # ---------------------------------------------------------------- 1. fuzz
    print("1. fuzz", flush=True)
    w("## 1. Input fuzz")
    w("")
    w("Single arms: `SafeController` (default singularity filter and 250 mm/s speed cap) fed by a junction of "
      "joystick, force and vision sources. Dual arm: `SafeCellController` (the same filter and cap on each arm) "
      "over the distributed or the coupled cell controller, in separate mode for the first half of the steps and "
      "grasped (joint mode) for the second. Per field and step: 5 % NaN/inf, 5 % wrong shape or not numbers at "
      "all (strings, numeric strings such as `'0.1'`, objects, dicts, bytes, None, bools, complex numbers, a list "
      "holding a string); gain changes are also negative (5 %) or not numbers (5 %, column `gains not numbers`); "
      "5 % of steps also try a restart outside the limits. NaN/inf wrench samples are flagged and dropped by the "
      "force source by design (counted, no error). Every bad input must raise a named QprateError with the "
      "controller's and the sources' state unchanged.")
    w("")
    w(f"### {n_fuzz} steps per model (this report)")
    w("")
    w("| model | steps run | bad inputs | of which gains not numbers | named errors raised | unnamed errors | "
      "state changed | NaN wrench dropped | worst limit excess [rad] | worst rate excess [rad/s] | worst speed-cap "
      "excess [m/s] | NaN outputs | slowest step [ms] |")
    w("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    kinds_rows: list[tuple[str, dict]] = []
    for model in ("puma560", "panda", "dual_distributed", "dual_coupled"):
        with timed(f"fuzz {model}"):
            st = H.fuzz(model, n_fuzz, seed=21)
        kinds_rows.append((model, {f.name: getattr(st, f.name) for f in dataclasses.fields(st)}))
        raised = ", ".join(f"{k} {v}" for k, v in sorted(st.raised.items()))
        w(f"| {model} | {st.good_steps}/{st.steps} | {sum(st.bad_inputs.values())} | "
          f"{st.bad_inputs['gains_not_numbers']} | {raised} | {st.unnamed_errors} "
          f"| {st.state_changed} | {st.dropped_wrenches} | {st.limit_excess:.1e} | {max(st.rate_excess, 0.0):.1e} "
          f"| {max(st.speed_excess, 0.0):.1e} | {st.nonfinite_outputs} | {st.max_step_time * 1e3:.1f} |")
    w("")
    w("New input kinds, on every entry point: each of the single-arm controllers (QP mode and reference mode, "
      "stepped directly, by `step` or by the `update`/`solve`/`commit` phases), the safety layer "
      "(`SafeController`, `SafeCellController`) and the cell controller, bare and behind the safety layer, runs "
      "with a twin built alike. On 25 % of steps the twin is given the same valid twist and encoder readings in "
      "another representation (big-endian `>f8`, float32, int32/int64, Python lists or tuples, Fortran-ordered, "
      "strided and reversed views, read-only, or big-endian strided read-only at once; float32 and integers are "
      "compared with the float64 array of the values they hold): results must agree with the twin's, to 16 units in "
      "the last place of each array's largest entry (NumPy's vectorised reductions group terms by the operands' "
      "alignment, so equal inputs at different addresses can differ in the last bits; a cell twin whose angles "
      "differ at that level is set back to the native twin's angles, so each step compares two "
      "representations from the same state), "
      "given native float64 arrays, compared on every step. On 3 % of steps the twist is of extreme magnitude "
      "(one or all components up to 1e308, all tiny down to 1e-308 and subnormal, or mixed): outputs must be "
      "finite or the step refused by a named QprateError with the state unchanged, and the angles within "
      "`[q_min, q_max]` and the rates within `v_max` in floating point with no tolerance (the reference mode, "
      "the paper's method, has rate limits only). On 1 % of steps a resolver or objective is constructed with one "
      "setting out of its range (`rho`, `task_weights`, `nullspace_weight`, `singular_threshold` in QP and "
      "reference mode, `verify_tol`, acceleration limits of the QP and scaled resolvers, objective gains; "
      "values 1e300, 1e308, +-inf, NaN, negative, zero where the range is open, just past the bound): it must "
      "raise a named error whose message names the setting. Warnings numpy raises inside the library on the way "
      "to a finite result are counted, not failures.")
    w("")
    out.extend(_kinds_table(kinds_rows))
    w("")
    w("Values that are not numbers are refused at the root (`qprate/_checks.float_array`, used by every shared "
      "validator, the force source's wrench and the plant's vectors): a bare `np.array(x, dtype=float)` or "
      "`float(x)` reads `'0.1'`, `True`, `None` (as NaN) and, dropping the imaginary part, complex numbers.")
    w("")
    out.extend(_long_fuzz_section())  # last in its section: --stored-only replaces it up to the next heading

    # ---------------------------------------------------------------- 2. recovery
    print("2. recovery", flush=True)
    w("## 2. Out-of-limit starts")
    w("")
    w("Commanded angles started `delta` past one limit, a random command, QP mode with velocity limits "
      "(and, second block, acceleration limits 20 rad/s^2). `bound` = ceil(delta / (v_max dt)) + 1. Every run: "
      "never infeasible (verified QP answer each step), violation shrinking every step, other joints inside.")
    w("")
    w("| model, joint | side | a_max | steps to inside for delta = 1e-4, 1e-3, 1e-2, 0.1, 0.5 rad | bounds | "
      "all monotone and feasible |")
    w("|---|---|---|---|---|---|")
    with timed("recovery"):
        for model, joint in (("puma560", 2), ("panda", 1), ("panda", 3)):
            for side in ("lower", "upper"):
                for acc in (None, 20.0):
                    nv = 6 if model == "puma560" else 7
                    runs = [H.recovery(model, d, joint, side, seed=k,
                                       acceleration_limits=None if acc is None else np.full(nv, acc))
                            for k, d in enumerate((1e-4, 1e-3, 1e-2, 0.1, 0.5))]
                    ok = all(r.monotone and r.feasible and r.others_inside and r.steps <= r.bound for r in runs)
                    w(f"| {model}, {joint + 1} | {side} | {acc or '-'} | {', '.join(str(r.steps) for r in runs)} | "
                      f"{', '.join(str(r.bound) for r in runs)} | {'yes' if ok else 'NO'} |")
    w("")
    w("`RateController` still refuses a start outside the limits by design (`JointLimitError`); recovery is "
      "exercised through the resolver and `JointBounds` with commanded angles outside (no API change).")
    w("")

    # ---------------------------------------------------------------- 3. solver trouble
    print("3. solver trouble", flush=True)
    w("## 3. Solver trouble")
    w("")
    w("Panda tracking a smooth command for 700 steps with acceleration limits 20 rad/s^2; the backend misbehaves "
      "on steps 200-299 (`FlakyBackend`): forced ERROR status, SOLVED with a feasible non-optimal point "
      "(`garbage`), SOLVED outside the box, SOLVED with NaN, a real `ProxQPDense(max_iter=1)`, and an infeasible "
      "constraint set (two contradictory rows, solved by DAQP). Every backend answer's `verify` verdict is logged.")
    w("")
    w("| mode | unverified answers used | window steps on fallback | fallbacks reported `degraded` | "
      "max abs(dqdot)/dt [rad/s^2] | max abs(qdot - unperturbed) over the last 100 steps [rad/s] | paths |")
    w("|---|---|---|---|---|---|---|")
    with timed("solver trouble"):
        for mode in ("error", "garbage", "violating", "nan", "max_iter", "infeasible"):
            r = H.solver_trouble(mode)
            w(f"| {mode} | {r.unverified_used} | {r.fallback_steps}/{r.window} | {r.degraded_reported} | "
              f"{r.max_accel:.6g} (a_max {r.a_max:g}) | {r.resume_error:.1e} | {r.path_counts} |")
    w("")

    # ---------------------------------------------------------------- 4. singularities
    print("4. singularities", flush=True)
    w("## 4. Singularities")
    w("")
    w("Rule (`qprate/safety/singularity.py`): levels NORMAL (sigma_min >= 0.06), DECELERATE (0.02 <= sigma_min "
      "< 0.06), HALT (< 0.02), thresholds configurable, on sigma_min or on the condition number. Only the "
      "component c = u.X of the commanded wrist twist along the weakest left singular vector u is touched, and "
      "only when it reduces sigma_min (sign of (grad sigma_min . v) c, central difference along v): it is "
      "scaled by k = max(0.1, (sigma - 0.02)/(0.06 - 0.02)) in DECELERATE and removed in HALT; every other "
      "component, and a weakest component leading away, passes unchanged. In HALT a resolved rate that still "
      "lowers sigma_min to first order is set to zero.")
    w("")
    w("Static sweeps (+-0.4 rad through the singular angle, 401 points, twist 0.3 u_min):")
    w("")
    w("| case | sigma_min at the centre | max abs(qdot)/v_max | levels met | ordered towards the centre |")
    w("|---|---|---|---|---|")
    cases = ("puma_wrist", "puma_elbow", "puma_shoulder", "panda_elbow", "panda_shoulder")
    with timed("singularity sweeps"):
        for c in cases:
            s = H.singularity_sweep(c)
            names = "/".join(("normal", "decelerate", "halt")[i] for i in s.levels_seen)
            w(f"| {c} | {s.sigma_at_centre:.2e} | {s.max_rate_ratio:.3f} | {names} | "
              f"{'yes' if s.levels_in_order and s.sigma_consistent else 'NO'} |")
    w("")
    w("Closed-loop (kinematic) approaches: the command moves the swept joint towards the singular angle at "
      "1 rad/s (X = J e_j) for 1000 steps, then away for 333 steps. Jitter = sign changes of a joint rate per "
      "second (worst joint, rates above 1e-6 rad/s).")
    w("")
    w("| case | level sequence | sigma_min floor (halt 0.02) | max abs(qdot)/v_max | jitter [1/s] | away commands "
      "unchanged | sigma_min gained going away |")
    w("|---|---|---|---|---|---|---|")
    with timed("singularity approaches"):
        for c in cases:
            a = H.singularity_approach(c)
            seq = " -> ".join(("normal", "decelerate", "halt")[i] for i in a.sequence)
            w(f"| {c} | {seq} | {a.sigma_floor:.4f} | {a.max_rate_ratio:.3f} | {a.sign_changes_per_s:.2f} | "
              f"{'yes' if a.away_passed else 'NO'} | {a.away_sigma_gain:+.3f} |")
    w("")
    w("The 7-dof Panda keeps full rank with its wrist centre on the axis of joint 1 (sigma_min 0.055 there): "
      "the shoulder case is a decelerate band the arm passes through, not a singularity.")
    w("")
    w("Cells (`SafeCellController`): the left Panda of `dual_panda` is driven into its stretched elbow "
      "(`panda_elbow`, 1.5 rad/s on joint 4, 600 steps, then away for 200) while the right one starts at the "
      "start configuration. Separate mode: the right arm gets 0.02 m/s along x. Joint mode (grasped, MRF midway): "
      "both arms get the one MRF twist; the filter removes the left arm's reducing component from that shared "
      "twist (mapped back through Eq. 1), so both arms are still handed the same MRF twist. Levels per arm, "
      "each arm's `SafetyState` its own:")
    w("")
    w("| cell controller, mode | left arm: level sequence | left sigma_min floor (halt 0.02) | right arm: level "
      "sequence | right sigma_min floor | max abs(qdot)/v_max | away commands unchanged | states per arm match | "
      "largest closed-chain residual [m/s, rad/s] |")
    w("|---|---|---|---|---|---|---|---|---|")
    with timed("cell singularity approaches"):
        for method in ("distributed", "coupled"):
            for mode in ("separate", "joint"):
                a = H.cell_singularity_approach(method, mode, steps=600, rate=1.5)
                seqs = [" -> ".join(("normal", "decelerate", "halt")[i] for i in sq) for sq in a.sequences]
                mm = f"{a.max_mismatch:.1e}" if mode == "joint" else "-"
                w(f"| {method}, {mode} | {seqs[0]} | {a.sigma_floor[0]:.4f} | {seqs[1]} | {a.sigma_floor[1]:.3f} | "
                  f"{a.max_rate_ratio:.3f} | {'yes' if a.away_passed else 'NO'} | "
                  f"{'yes' if a.states_match else 'NO'} | {mm} |")
    w("")
    w("In joint mode the coupled QP keeps the arms' MRF twists equal to rounding; the distributed arms differ near "
      "the singularity because the left arm's resolver damps its least squares there (the singular neighbourhood), "
      "so it does not follow the shared twist exactly: the distributed method has nothing that couples the arms.")
    w("")

    # ---------------------------------------------------------------- 5. watchdog
    print("5. watchdog", flush=True)
    w("## 5. Watchdog and halt")
    w("")
    w("| input that stops | timeout [ms] | zero rate after the last input [ms] | stays zero | max step change on "
      "resume [rad/s] | same, steady motion [rad/s] |")
    w("|---|---|---|---|---|---|")
    with timed("watchdog"):
        for kind in ("joystick", "heartbeat"):
            r = H.watchdog(kind)
            w(f"| {kind} (injected clock) | {r.timeout * 1e3:.0f} | {r.zero_after * 1e3:.3f} (limit "
              f"{(r.timeout + r.dt) * 1e3:.0f}) | {'yes' if r.stayed_zero else 'NO'} | {r.resume_max_jump:.2e} | "
              f"{r.steady_max_jump:.2e} |")
    w("")
    w("With the real `time.monotonic` (test `test_heartbeat_watchdog_on_the_real_monotonic_clock`), the first "
      "zero-rate step is the first whose time exceeds the last heartbeat by more than the timeout. Halt "
      "(`test_halt_latches_at_the_measured_angles_until_reset`): the first step after `halt()` has "
      "q_cmd equal to the measured angles bit for bit and zero rate; the latch survives `reset(q0)` and is "
      "released only by `reset_halt()`, after which the resume ramp (0.1 s in the test) bounds the step change.")
    w("")

    # ---------------------------------------------------------------- 6. direction and speed
    print("6. direction and speed", flush=True)
    w("## 6. Direction and speed")
    w("")
    w(f"`ScaledResolver` on {n_dir} random (configuration, command, previous rate) samples per arm with "
      "acceleration limits 30 rad/s^2; s is compared with an independent LP in (qdot, s) (HiGHS) on the first "
      "300 samples.")
    w("")
    w("| arm | samples | s = 1 | worst abs(J qdot - s X)/abs(X) | worst abs(s - s_LP) | worst box excess [rad/s] |")
    w("|---|---|---|---|---|---|")
    with timed("direction"):
        for m in ("puma560", "panda"):
            d = H.direction(m, n_dir, seed=31, lp_check=300)
            w(f"| {m} | {d.samples} | {d.feasible} | {d.worst_parallel_error:.1e} | {d.worst_s_gap:.1e} | "
              f"{d.box_excess:.1e} |")
    w("")
    w(f"Speed cap 0.25 m/s on the tool tip and flange, {n_speed} random commands per arm (up to about 2 m/s, "
      "6 rad/s):")
    w("")
    w("| arm | commands | capped | max instantaneous speed [m/s] | max chord speed over the step [m/s] |")
    w("|---|---|---|---|---|")
    with timed("speed"):
        for m in ("puma560", "panda"):
            s = H.speed(m, n_speed, seed=32)
            w(f"| {m} | {s.commands} | {s.capped} | {s.max_speed:.17g} | {s.max_chord_speed:.17g} |")
    w("")
    n_cell = n_speed // 5
    w(f"Cells, {n_cell} random commands per cell controller and mode (`SafeCellController`, singularity filter off, "
      "cap 0.25 m/s on each arm's tool tip and flange; MRF or per-arm twists of random direction, 0.02-2 m/s and "
      "0.05-6 rad/s log-uniform; new configurations every 20 commands, joint mode grasped midway). Separate mode: "
      "each arm scaled by its own factor. Joint mode: one common factor, the smallest over the arms; the table "
      "counts which arm set it. A distributed cell whose arms could not all follow the full command (a joint bound "
      "active on one arm: their MRF twists then differ) resolves the shared command scaled by the common factor "
      "once more. Rotations about the line through the tool tip and the flange move neither point, so they are "
      "not capped; such commands can still hit a joint-rate bound, which is where the distributed arms disagree.")
    w("")
    with timed("cell speed"):
        rows = []
        for method in ("distributed", "coupled"):
            for mode in ("separate", "joint"):
                c = H.speed_cell(method, mode, n_cell, seed=33)
                rows.append({"stats": dataclasses.asdict(c),
                             "ok": max(*c.max_speed, *c.max_chord_speed) <= c.v_max + H.SPEED_TOL})
        out.extend(_cell_speed_table(rows))
    out.extend(_long_speed_section())  # last in its section: --stored-only replaces it up to the next heading

    # ---------------------------------------------------------------- 7. force
    print("7. force", flush=True)
    w("## 7. Force control in MuJoCo")
    w("")
    w("The Panda presses with 10 N on a plate on a vertical spring of stiffness k (stiff tool/plate contact, so "
      "the spring sets the contact stiffness), force gain on the MRF z axis only, F/T noise 0.2 N, 10 % of "
      "the samples NaN. Stability check (`check_force_gain`, first-order model e(n+1) = e(n) - L e(n-d), "
      "L = K_F k dt, default d = 3 periods of delay): unstable for L >= 2 sin(pi/(2(2d+1))) = 0.445, rings for "
      "L > d^d/(d+1)^(d+1) = 0.105. The first three rows use the largest K_F <= 0.01 m/(N s) with L <= 0.1.")
    w("")
    w("Peak, overshoot, final mean, std and spectrum are of the plant-side normal contact force (MuJoCo); "
      "'regulated' is what the loop controls, the tool's force along the MRF z axis from the compensated F/T "
      "readings (target 9.95 N: the MRF z axis is tilted 5.7 deg from the vertical), mean over the last second.")
    w("")
    w("| k [N/m] | K_F [m/(N s)] | L | check | NaN samples (flagged) | peak [N] | overshoot | final mean [N] | "
      "final std [N] | spectral peak [N] at [Hz] | regulated [N] |")
    w("|---|---|---|---|---|---|---|---|---|---|---|")
    with timed("force"):
        for k, g, dur in ((1e3, 0.01, 2.0), (1e4, 0.005, 2.0), (1e5, 0.0005, 10.0), (1e4, 0.02, 1.5),
                          (1e4, 0.03, 1.5), (1e5, 0.005, 1.5), (1e5, 0.05, 1.5)):
            res = check_force_gain([0, 0, g, 0, 0, 0], k, 2e-3, action="none")
            verdict = "stable" + (", no ringing" if res.monotone else ", rings") if res.stable else "REJECTED"
            r = H.force_contact(k, g, duration=dur, seed=4)
            w(f"| {k:.0e} | {g:g} | {r.loop_gain:.3g} | {verdict} | {r.nan_samples} ({r.flagged}) | {r.peak:.2f} | "
              f"{r.overshoot * 100:.1f} % | {r.final_mean:.2f} | {r.final_std:.3f} | {r.spectral_peak:.3f} at "
              f"{r.spectral_freq:.0f} | {r.regulated_mean:.2f} |")
    w("")
    w("Runs last 2 s (1.5 s for the larger gains), 10 s at 1e5 N/m with L = 0.1: against the stiff contact the "
      "servos' integral action (integral time 2 s) adds a slow, decaying mode; the regulated force was 8.69 N "
      "at 2 s, 11.65 N at 4 s, 10.75 N at 6 s and 9.89 N at 10 s (target 9.95 N).")
    w("")
    w("At 1e4 N/m the plant's boundary lies between L = 0.4 (settles, with overshoot; the check warns) and "
      "L = 0.6 (oscillates; the check rejects). At 1e5 N/m the arm's servo compliance is in series with the "
      "contact, so the check is conservative there (L = 1 is rejected yet settles); L = 10 oscillates.")
    w("")

    # ---------------------------------------------------------------- 8. validation
    print("8. validation", flush=True)
    with timed("validation"):
        total, failures = _config_cases()
    w("## 8. Configuration validation")
    w("")
    w(f"{total} malformed constructions across Arm, JointBounds, QPResolver, ReferenceResolver, ScaledResolver, "
      "RateController, the joystick, force, vision and position sources, SummingJunction, Plant, LoadBalancer, "
      "Cell, SafeController, SingularityMonitor, SpeedCap and check_force_gain (negative or wrong-length gains, "
      "masses, limits, dt <= 0, out-of-range values, and values that are not numbers: strings, numeric strings, "
      "None, objects, bools): "
      f"{total - len(failures)} raise a named QprateError whose message names the field"
      + (f"; not: {failures}." if failures else "."))
    w("")

    # ---------------------------------------------------------------- 9. soak
    out.extend(_soak_section())

    # ---------------------------------------------------------------- 10. peers
    w("## What is guaranteed, beside what peers document")
    w("")
    w("Only what each project's own documentation or source states is listed; a blank means the documentation "
      "we read does not say.")
    w("")
    w("| property | qprate (this layer, measured above) | Pink | mink | MoveIt Servo | Drake differential IK |")
    w("|---|---|---|---|---|---|")
    rows = [
        ("joint position and velocity limits", "hard box bounds every step (QP mode); recovery from outside "
         "within ceil(delta/(v_max dt)) + 1 steps", "configuration and velocity limits by default "
         "(`solve_ik(limits=None)`)", "configuration limit by default; velocity limits available",
         "halts joints near a position or velocity bound (`joint_limit_margin`, status JOINT_BOUND)",
         "position, velocity and acceleration limits as constraints"),
        ("start outside the limits", "`RateController` refuses (JointLimitError); the QP box recovers at "
         "v_max", "`safety_break=True` (default) raises", "`safety_break=True` raises, else warns and "
         "continues", "", "documents that the solver may then find no solution (kNoSolutionFound)"),
        ("solver failure", "answers verified (status, finiteness, box, KKT); fallback reference-in-box, then "
         "zero; path and `degraded` reported", "raises NoSolutionFound", "raises NoSolutionFound", "",
         "status kNoSolutionFound"),
        ("direction of the commanded twist", "`ScaledResolver`: exactly parallel (measured 1e-13), largest "
         "feasible s reported", "weighted least squares (tasks can be violated)", "weighted least squares "
         "(tasks are soft)", "", "J v = alpha V with 0 <= alpha <= 1; kStuck when alpha < 0.01 (default)"),
        ("singularities", "NORMAL/DECELERATE/HALT on sigma_min or condition number; only motion that lowers "
         "sigma_min is blocked; per arm of a cell", "", "",
         "decelerate/halt on the condition number (`lower_singularity_threshold`, "
         "`hard_stop_singularity_threshold`), separate multiplier when leaving", ""),
        ("command timeout / heartbeat", "exact zero rate within timeout + one cycle, ramped resume",
         "", "", "`incoming_command_timeout`: stops servoing without new commands", ""),
        ("halt latch", "holds the measured angles until `reset_halt()`", "", "", "", ""),
        ("Cartesian speed cap", "tool points (default tip and flange), 0.25 m/s, instantaneous and chord; on "
         "every arm of a cell, one common factor in joint mode",
         "", "", "", "end-effector translational velocity and angular speed limits (pose input)"),
        ("force-loop stability check", "`check_force_gain`: raises UnstableGainError for K_F k dt >= L_stab",
         "", "", "", ""),
    ]
    for r in rows:
        w("| " + " | ".join(r) + " |")
    w("")
    w("Sources: Pink `solve_ik` documentation (stephane-caron.github.io/pink, inverse-kinematics page) and "
      "source (`raise NoSolutionFound`); mink `solve_ik` documentation (kevinzakka.github.io/mink, "
      "inverse_kinematics and tasks_and_limits pages); MoveIt Servo parameters and status codes "
      "(moveit.picknik.ai ServoParameters, docs.ros.org moveit_servo StatusCode and "
      "velocityScalingFactorForSingularity, moveit2 PR #620 for the leaving multiplier); Drake "
      "`DoDifferentialInverseKinematics` (multibody/inverse_kinematics/differential_inverse_kinematics.h).")
    w("")
    w(f"Report runtime: {time.perf_counter() - t_all:.0f} s (" +
      ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()) + ").")
    (HERE / "REPORT.md").write_text("\n".join(out) + "\n")
    print(f"wrote {HERE / 'REPORT.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
