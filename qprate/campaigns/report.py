"""``DIR/REPORT.md`` and its figures, written from a campaign's results by the command (never by hand).

:func:`write_report` reads ``DIR/campaign.json`` (:mod:`qprate.campaigns.meta`) and the
results dataset (:mod:`qprate.campaigns.store`), keeps the planned runs' rows, and writes:

* the runs: task, axes, sessions (wall time, scheduler, workers), counts of successes,
  failures, errors and retries;
* the success rate per resolver mode and per value of every swept axis (overall and per
  mode), each with its Wilson 95 % interval (:func:`~qprate.campaigns.stats.wilson_interval`);
* the peak internal and contact forces and the smallest joint-limit margin per mode
  (median, 90th percentile, maximum) and their distributions (``forces.png``);
* the failure reasons counted (phase and reason class, per mode), the errors, and the
  phases' durations;
* with a ``contact_stiffness`` axis and a gain axis on a force phase, the stability map:
  each (stiffness, gain) cell settled or oscillating (:mod:`qprate.campaigns.oscillation`)
  against :func:`~qprate.safety.check_force_gain` (table and ``stability_map.png``);
* the environment: machine, Python and the packages, and the versions the workers reported.

``qprate campaign --report-only DIR`` calls it again. See ``docs/campaigns.md``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..environment import environment_lines
from ..sim.log import output_file
from .columns import VERSION_COLUMNS, duration_column
from .meta import read_meta
from .stats import wilson_interval
from .store import RESULTS_NAME, ResultStore

REPORT_NAME = "REPORT.md"
#: Packages listed in the report's environment section.
PACKAGES = ("qprate", "numpy", "pin", "mujoco", "dask", "distributed", "pyarrow", "matplotlib", "tqdm")

Row = dict[str, Any]


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _rate_line(label: str, rows: Sequence[Row]) -> str:
    n = len(rows)
    k = sum(1 for r in rows if r.get("success"))
    lo, hi = wilson_interval(k, n)
    rate = f"{100.0 * k / n:.1f} %" if n else "-"
    return f"| {label} | {n} | {k} | {rate} | [{100 * lo:.1f}, {100 * hi:.1f}] % |"


def _stats(values: Sequence[float], sep: str = " / ") -> str:
    """Median, 90th percentile and maximum of the non-null ``values``."""
    v = np.array([x for x in values if x is not None], dtype=float)
    if not v.size:
        return sep.join(["-"] * 3)
    return sep.join(f"{x:.2f}" for x in (np.median(v), np.percentile(v, 90), v.max()))


def load_rows(out: Path, meta: dict[str, Any]) -> list[Row]:
    """The recorded rows of the planned runs (``meta["run_ids"]``), in planned order."""
    table = ResultStore(out / RESULTS_NAME).read()
    by_id = {r["run_id"]: r for r in table.to_pylist()} if table.num_rows else {}
    return [by_id[i] for i in meta.get("run_ids", []) if i in by_id]


def write_report(out: str | Path) -> Path:
    """Write ``out/REPORT.md`` and its figures (module doc); returns the report's path.

    Raises:
        OutputPathError: ``out`` is no campaign output folder, or a file cannot be written.
    """
    out = Path(out)
    meta = read_meta(out)
    rows = load_rows(out, meta)
    axes: dict[str, list[Any]] = dict(meta.get("axes", {}))
    for g in meta.get("gains", []):
        axes[g["name"]] = list(g["values"])
    modes = axes.get("resolver", [])
    lines: list[str] = []
    w = lines.append
    w(f"# Campaign `{meta['name']}`")
    w("")
    if meta.get("description"):
        w(meta["description"][0].upper() + meta["description"][1:] + ".")
        w("")
    spec, where = meta.get("spec") or "SPEC.toml", meta.get("out") or out.name
    w(f"Written by `qprate campaign {spec} --out {where}` from `{where}/{RESULTS_NAME}` (regenerate with "
      f"`qprate campaign --report-only {where}`); do not edit by hand. Format and definitions: "
      "`docs/campaigns.md`.")
    w("")
    lines += _runs_section(meta, rows, axes)
    if rows:
        lines += _success_section(rows, axes, modes)
        lines += _forces_section(rows, modes)
        lines += _insertion_section(rows, modes)
        lines += _failures_section(rows, modes)
        lines += _durations_section(rows, meta)
        lines += _stability_section(out, rows, meta)
        from .plots import forces_figure, success_figure

        success_figure(rows, axes, output_file(out, "success.png"))
        forces_figure(rows, modes, output_file(out, "forces.png"))
    lines += _environment_section(rows)
    path = output_file(out, REPORT_NAME)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _runs_section(meta: dict[str, Any], rows: Sequence[Row], axes: dict[str, list[Any]]) -> list[str]:
    counts = Counter(r.get("status") for r in rows)
    sessions = meta.get("sessions", [])
    out = ["## Runs", "",
           f"Task `{meta['task']}` (SHA-256 `{meta['task_sha'][:12]}`), control rate {meta['control_rate']:g} Hz; "
           f"{meta['runs']} runs planned (the product of the axes), {len(rows)} recorded: {counts.get('ok', 0)} "
           f"succeeded, {counts.get('failed', 0)} failed a phase, {counts.get('error', 0)} raised an error.", "",
           "| axis | values |", "|---|---|"]
    for name, values in axes.items():
        shown = ", ".join(_fmt(v) for v in values[:12]) + (f", ... ({len(values)} values)" if len(values) > 12 else "")
        out.append(f"| `{name}` | {shown} |")
    for g in meta.get("gains", []):
        out.append(f"| (gain axis `{g['name']}`) | phase `{g['phase']}`, components {g['components']} |")
    out += ["", "| session | started (UTC) | scheduler | workers | skipped | recorded | retried | wall time [s] | "
                "load average at the end (1, 5, 15 min) |", "|---|---|---|---|---|---|---|---|---|"]
    for k, s in enumerate(sessions, start=1):
        note = " (interrupted)" if s.get("interrupted") else ""
        load = ", ".join(f"{x:.1f}" for x in s.get("load_average") or []) or "-"
        out.append(f"| {k} | {s.get('started')} | {s.get('scheduler')} | {s.get('workers')} | {s.get('skipped')} | "
                   f"{s.get('recorded')} | {s.get('retried')} | {s.get('wall_time')}{note} | {load} |")
    out += ["", "The machine may be shared: wall times grow with its other load (the load average counts runnable "
                "processes; above the number of cores, runs wait for a core)."]
    walls = [r["wall_time"] for r in rows if r.get("wall_time") is not None]
    if walls:
        out += ["", f"Per run (on its worker, start-up included): median {np.median(walls):.1f} s, max "
                    f"{max(walls):.1f} s; {sum(walls):.0f} s in all."]
    return [*out, ""]


def _success_section(rows: Sequence[Row], axes: dict[str, list[Any]], modes: Sequence[Any]) -> list[str]:
    head = ["| {} | runs | successes | rate | Wilson 95 % |", "|---|---|---|---|---|"]
    out = ["## Success rate", "", "Per resolver mode:", "", head[0].format("mode"), head[1]]
    out += [_rate_line(f"`{m}`", [r for r in rows if r.get("resolver") == m]) for m in modes]
    out.append(_rate_line("all", rows))
    for name, values in axes.items():
        if len(values) < 2 or name in ("resolver", "seed"):
            continue
        out += ["", f"Per `{name}`:", "", head[0].format(name if len(modes) < 2 else f"{name}, mode"), head[1]]
        for v in values:
            sel = [r for r in rows if r.get(name) == v]
            out.append(_rate_line(_fmt(v), sel))
            if len(modes) > 1:
                out += [_rate_line(f"{_fmt(v)}, `{m}`", [r for r in sel if r.get("resolver") == m]) for m in modes]
    return [*out, "", "![success rate](success.png)", ""]


def _forces_section(rows: Sequence[Row], modes: Sequence[Any]) -> list[str]:
    out = ["## Forces and margins", "",
           "Peaks over the whole run (plant side): contact = total contact force between beam and nodes, internal "
           "= `|(f_1 - f_2) / 2|` of the forces the tools apply to the beam, squeeze = its component along the "
           "beam; margin = smallest joint-limit margin over both arms. Runs that raised have none.", "",
           "| mode | runs | contact median / p90 / max [N] | internal [N] | squeeze [N] | min margin median / p10 / "
           "min [deg] |", "|---|---|---|---|---|---|"]
    for m in [*modes, None]:
        sel = [r for r in rows if m is None or r.get("resolver") == m]
        margins = np.rad2deg([r["min_margin"] for r in sel if r.get("min_margin") is not None])
        mtext = (f"{np.median(margins):.1f} / {np.percentile(margins, 10):.1f} / {margins.min():.1f}"
                 if margins.size else "-")
        peaks = " | ".join(_stats([r.get(c) for r in sel]) for c in ("peak_contact", "peak_internal", "peak_squeeze"))
        out.append(f"| {'all' if m is None else f'`{m}`'} | {len(sel)} | {peaks} | {mtext} |")
    return [*out, "", "![peak forces](forces.png)", ""]


def _insertion_section(rows: Sequence[Row], modes: Sequence[Any]) -> list[str]:
    """Peaks and contact chatter of the force phases, per mode (runs whose force phase ran)."""
    ran = [r for r in rows if r.get("insert_peak_contact") is not None]
    if not ran:
        return []
    out = ["## Insertion", "",
           "During the force phases only (plant side): peak contact force between beam and nodes, peak internal "
           "force `|(f_1 - f_2) / 2|`, and per node the contact-loss episodes after the first touch (the contact "
           "force falling from above 1 N to below 0.1 N; `docs/campaigns.md`). Worst node per run.", "",
           "| mode | runs | success | contact median / p90 / max [N] | internal median / p90 / max [N] | "
           "contact losses median / p90 / max | runs with more than 3 losses |", "|---|---|---|---|---|---|---|"]
    for m in [*modes, None]:
        sel = [r for r in ran if m is None or r.get("resolver") == m]
        losses = [max(r.get("contact_losses_a") or 0, r.get("contact_losses_b") or 0) for r in sel]
        ok = sum(bool(r.get("success")) for r in sel)
        out.append(f"| {'all' if m is None else f'`{m}`'} | {len(sel)} | {ok} / {len(sel)} | "
                   f"{_stats([r.get('insert_peak_contact') for r in sel])} | "
                   f"{_stats([r.get('insert_peak_internal') for r in sel])} | {_stats(losses)} | "
                   f"{sum(n > 3 for n in losses)} |")
    return [*out, ""]


def _failures_section(rows: Sequence[Row], modes: Sequence[Any]) -> list[str]:
    failed = [r for r in rows if r.get("status") != "ok"]
    out = ["## Failure reasons", ""]
    if not failed:
        return [*out, "No run failed.", ""]
    counts = Counter((r.get("failed_phase") or "-", r.get("failure_class") or "-", r.get("resolver")) for r in failed)
    keys = sorted({(p, c) for p, c, _ in counts}, key=lambda pc: -sum(counts[(*pc, m)] for m in modes))
    out += ["| phase | reason | " + " | ".join(f"`{m}`" for m in modes) + " | all |",
            "|---|---|" + "---|" * (len(modes) + 1)]
    for p, c in keys:
        per = [counts[(p, c, m)] for m in modes]
        out.append(f"| {p} | {c} | " + " | ".join(map(str, per)) + f" | {sum(per)} |")
    errors = [r for r in failed if r.get("status") == "error"]
    if errors:
        out += ["", "Errors (first 10):", ""]
        out += [f"- run `{r['run_id']}` ({r.get('resolver')}, seed {r.get('seed')}): {r.get('reason')}"
                for r in errors[:10]]
    examples = [r for r in failed if r.get("status") == "failed"][:5]
    if examples:
        out += ["", "Examples:", ""]
        out += [f"- run `{r['run_id']}` ({r.get('resolver')}, seed {r.get('seed')}): {r.get('reason')}"
                for r in examples]
    return [*out, ""]


def _durations_section(rows: Sequence[Row], meta: dict[str, Any]) -> list[str]:
    out = ["## Phase durations", "", "Simulated time per phase [s], over the runs in which it ran.", "",
           "| phase | kind | runs | median | p90 | max |", "|---|---|---|---|---|---|"]
    for name, kind in meta.get("phases", []):
        v = [r.get(duration_column(name)) for r in rows if r.get(duration_column(name)) is not None]
        out.append(f"| {name} | {kind} | {len(v)} | {_stats(v, ' | ')} |")
    return [*out, ""]


def _stability_section(out_dir: Path, rows: Sequence[Row], meta: dict[str, Any]) -> list[str]:
    from ..safety.stability import monotone_bound, stability_bound
    from .oscillation import FLOOR, MIN_CROSSINGS, REL_TOLERANCE, WINDOW

    gain = meta.get("stability_gain")
    stiff = meta.get("axes", {}).get("contact_stiffness", [None])
    if gain is None or len(stiff) < 2 or stiff[0] is None:
        return []
    sel = [r for r in rows if r.get("contact_stiffness") is not None and r.get(gain) is not None]
    cells: dict[tuple[float, float], list[Row]] = {}
    for r in sel:
        cells.setdefault((r["contact_stiffness"], r[gain]), []).append(r)
    dt = 1.0 / float(meta["control_rate"])
    bounds = {"dt": dt, "l_stab": stability_bound(3), "l_mono": monotone_bound(3)}
    servo = [r["servo_stiffness"] for r in sel if r.get("servo_stiffness") is not None]
    if servo:  # the loop model with the arms' servos in series with the spring (run.model_figures)
        bounds["servo_stiffness"] = float(np.median(servo))
    out = ["## Stability map", "",
           f"Each cell runs the task with the sockets on springs of stiffness k (`contact_stiffness`) and the gain "
           f"axis `{gain}` as the force phase's K_F along its direction. Measured: the plant-side contact force "
           f"over the last {WINDOW:g} s of the force phase, minus its least-squares line, *oscillates* when its "
           f"RMS exceeds the band h = max({REL_TOLERANCE:g} |mean|, {FLOOR:g} N) and it crosses +-h at least "
           f"{MIN_CROSSINGS} times. Analytic: `check_force_gain` (loop gain L = K_F k dt, dt = {dt:g} s, delay 3 "
           f"periods) is stable for L < {bounds['l_stab']:.4f} and rings for L > {bounds['l_mono']:.4f}.", "",
           "Also listed: the RMS (about its line, same window) of the arms' sensed forces along the insertion "
           "direction, their common part (f_1 + f_2) / 2 (the two arms pressing together into the springs: the loop "
           "`check_force_gain` models) and their differential part (f_1 - f_2) / 2 (the arms pushing against each "
           "other through the beam).", "",
           "Loop model (`docs/stability.md`): the same bound on the common loop's gain "
           "L = (K_F / 2) k_eff dt, with the arms' position servos (stiffness K_s along the insertion direction, "
           "from their proportional gains through the arms' Jacobians) in series with the spring: "
           "k_eff = k K_s / (k + K_s)"
           + (f", K_s = {bounds['servo_stiffness']:.4g} N/m (median over the runs)." if servo else "."), "",
           "| k [N/m] | K_F [m/(N s)] | L | check_force_gain | loop model | measured | contact RMS [N] | crossings | "
           "frequency [Hz] | common RMS [N] | differential RMS [N] | success |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    agree = {"both stable": 0, "both unstable": 0, "check stable, measured oscillating": 0,
             "check unstable, measured settled": 0}
    drawn = []
    model_agree = {True: 0, False: 0}
    for (k, g), rs in sorted(cells.items()):
        n_osc = sum(1 for r in rs if r.get("oscillating"))
        stable = all(r.get("bound_stable") for r in rs)
        verdict = "stable" + ("" if all(r.get("bound_monotone") for r in rs) else ", rings") if stable else "unstable"
        measured = "oscillating" if 2 * n_osc > len(rs) else "settled"
        if len(rs) > 1:
            measured += f" ({n_osc}/{len(rs)} oscillate)"
        key = ("both stable" if stable else "check unstable, measured settled") if 2 * n_osc <= len(rs) else \
            ("check stable, measured oscillating" if stable else "both unstable")
        agree[key] += 1
        r0 = rs[0]
        if r0.get("model_stable") is None:
            model = "-"
        else:
            model = ("stable" + ("" if r0.get("model_monotone") else ", rings")) if r0.get("model_stable") \
                else "unstable"
            model_agree[(model != "unstable") == (2 * n_osc <= len(rs))] += 1
        out.append(f"| {k:.3g} | {g:.3g} | {k * g * dt:.3g} | {verdict} | {model} | {measured} | "
                   f"{_fmt(r0.get('force_rms'))} | "
                   f"{_fmt(r0.get('force_crossings'))} | {_fmt(r0.get('force_frequency'))} | "
                   f"{_fmt(r0.get('force_common_rms'))} | {_fmt(r0.get('force_differential_rms'))} | "
                   f"{sum(1 for r in rs if r.get('success'))}/{len(rs)} |")
        drawn.append({"k": k, "gain": g, "runs": len(rs), "oscillating": n_osc})
    out += ["", "Cells: " + ", ".join(f"{v} {name}" for name, v in agree.items()) + "."
            + (f" The loop model agrees with the measurement in {model_agree[True]} of "
               f"{model_agree[True] + model_agree[False]} cells." if model_agree[True] + model_agree[False] else ""),
            "",
            "Per stiffness, the measured boundary and the check's:", "",
            "| k [N/m] | largest settled K_F below the first oscillating one | smallest oscillating K_F | "
            "check_force_gain's largest stable K_F = 0.445 / (k dt) |", "|---|---|---|---|"]
    for k in sorted({c["k"] for c in drawn}):
        row = sorted((c["gain"], c["oscillating"] > 0.5 * c["runs"]) for c in drawn if c["k"] == k)
        first = next((g for g, osc in row if osc), None)
        settled = [g for g, osc in row if not osc and (first is None or g < first)]
        out.append(f"| {k:.3g} | {_fmt(settled[-1]) if settled else '-'} | {_fmt(first)} | "
                   f"{bounds['l_stab'] / (k * dt):.3g} |")
    out.append("")
    if drawn:
        from .plots import stability_figure

        stability_figure(drawn, bounds, gain, output_file(out_dir, "stability_map.png"))
        out += ["![stability map](stability_map.png)", ""]
    return out


def _environment_section(rows: Sequence[Row]) -> list[str]:
    out = ["## Environment", "", "Of the machine that wrote this report:", ""]
    out += environment_lines(PACKAGES, load_average=False)
    seen = Counter(tuple((c, r.get(c)) for c in VERSION_COLUMNS) for r in rows if r.get("version_qprate"))
    if seen:
        out += ["", "Reported by the workers (runs per set of versions):", ""]
        for combo, n in seen.most_common():
            out.append(f"- {n} runs: " + ", ".join(f"{c.removeprefix('version_')} {v}" for c, v in combo))
    return [*out, ""]


__all__ = ["REPORT_NAME", "load_rows", "write_report"]
