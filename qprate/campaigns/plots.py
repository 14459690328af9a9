"""The figures of a campaign's report (matplotlib, Agg backend, PNG), drawn from the results rows.

* :func:`success_figure` (``success.png``): the success rate per resolver mode and per value
  of every swept axis, with Wilson 95 % intervals (:func:`~qprate.campaigns.stats.wilson_interval`);
* :func:`forces_figure` (``forces.png``): histograms of the peak internal and peak contact
  forces per mode [N];
* :func:`stability_figure` (``stability_map.png``): force gain against contact stiffness,
  each cell settled or oscillating (:mod:`qprate.campaigns.oscillation`), with the analytic
  bounds of :func:`~qprate.safety.check_force_gain` (``K_F = L_stab / (k dt)`` and
  ``L_mono / (k dt)``).

See ``docs/campaigns.md`` ("Report").
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .stats import wilson_interval

Row = dict[str, Any]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rates(rows: Sequence[Row], key: str, values: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per value of column ``key``: success rate, Wilson low and high."""
    rate, lo, hi = [], [], []
    for v in values:
        sel = [r for r in rows if r.get(key) == v]
        k = sum(1 for r in sel if r.get("success"))
        a, b = wilson_interval(k, len(sel))
        rate.append(k / len(sel) if sel else np.nan)
        lo.append(a)
        hi.append(b)
    return np.array(rate), np.array(lo), np.array(hi)


def success_figure(rows: Sequence[Row], axes: dict[str, list[Any]], path: Path) -> Path:
    """``success.png``: one panel per mode comparison and per swept axis (module doc)."""
    plt = _pyplot()
    swept = [a for a, vals in axes.items() if len(vals) > 1 and a not in ("resolver", "seed")]
    modes = axes.get("resolver", [])
    fig, panels = plt.subplots(1, 1 + len(swept), figsize=(4.2 * (1 + len(swept)), 3.6), squeeze=False)
    ax = panels[0, 0]
    rate, lo, hi = _rates(rows, "resolver", modes)
    x = np.arange(len(modes))
    ax.bar(x, rate, color="#4c72b0", alpha=0.8)
    ax.errorbar(x, rate, yerr=[rate - lo, hi - rate], fmt="none", ecolor="k", capsize=5)
    ax.set_xticks(x, [str(m) for m in modes])
    ax.set_ylim(0.0, 1.05)
    ax.set_ylabel("success rate (Wilson 95 %)")
    ax.set_title("per resolver mode")
    for k, name in enumerate(swept, start=1):
        ax = panels[0, k]
        values = axes[name]
        for j, mode in enumerate(modes):
            sel = [r for r in rows if r.get("resolver") == mode]
            rate, lo, hi = _rates(sel, name, values)
            xs = np.arange(len(values)) + (j - (len(modes) - 1) / 2) * 0.12
            ax.errorbar(xs, rate, yerr=[rate - lo, hi - rate], fmt="o-", capsize=4, label=str(mode))
        ax.set_xticks(np.arange(len(values)), [f"{v:g}" if isinstance(v, float) else str(v) for v in values],
                      rotation=45 if len(values) > 5 else 0)
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(name)
        ax.set_title(f"per {name}")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def forces_figure(rows: Sequence[Row], modes: Sequence[Any], path: Path) -> Path:
    """``forces.png``: histograms of ``peak_internal`` and ``peak_contact`` per mode [N]."""
    plt = _pyplot()
    fig, panels = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key, label in ((panels[0], "peak_internal", "peak internal force |(f1 - f2)/2| [N]"),
                           (panels[1], "peak_contact", "peak contact force beam / nodes [N]")):
        data = [np.array([r[key] for r in rows if r.get("resolver") == m and r.get(key) is not None]) for m in modes]
        allv = np.concatenate([d for d in data if d.size] or [np.zeros(1)])
        bins = np.linspace(0.0, max(float(allv.max()), 1e-9) * 1.02, 26)
        for j, (m, d) in enumerate(zip(modes, data, strict=True)):
            if d.size:  # outlines, so that equal distributions of two modes both show
                ax.hist(d, bins=bins, histtype="step", linewidth=2.0, linestyle=("-", "--", ":", "-.")[j % 4],
                        label=f"{m} (n = {d.size})")
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        if any(d.size for d in data):
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def stability_figure(cells: Sequence[dict[str, Any]], bounds: dict[str, float], gain_name: str, path: Path) -> Path:
    """``stability_map.png``: per (stiffness, gain) cell settled / oscillating, and the analytic bounds.

    Args:
        cells: per cell ``k`` [N/m], ``gain`` [m/(N s)], ``runs``, ``oscillating`` (count).
        bounds: ``dt`` [s], ``l_stab``, ``l_mono`` (loop gains of :func:`~qprate.safety.check_force_gain`).
        gain_name: the gain axis's name (the y label).
        path: the file.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    ks = np.array([c["k"] for c in cells])
    gs = np.array([c["gain"] for c in cells])
    osc = np.array([c["oscillating"] > 0.5 * c["runs"] for c in cells], dtype=bool)
    ax.scatter(ks[~osc], gs[~osc], marker="o", s=60, facecolors="none", edgecolors="tab:green", label="settled")
    ax.scatter(ks[osc], gs[osc], marker="x", s=60, color="tab:red", label="oscillating")
    kk = np.geomspace(ks.min() / 1.5, ks.max() * 1.5, 100)
    dt = bounds["dt"]
    ax.plot(kk, bounds["l_stab"] / (kk * dt), "k-", label=f"check_force_gain: K_F k dt = {bounds['l_stab']:.3f}")
    ax.plot(kk, bounds["l_mono"] / (kk * dt), "k--", label=f"no ringing: K_F k dt = {bounds['l_mono']:.3f}")
    if "servo_stiffness" in bounds:  # the loop model: servos in series with the spring, common gain K_F / 2
        ks_ = bounds["servo_stiffness"]
        keff = kk * ks_ / (kk + ks_)
        ax.plot(kk, 2.0 * bounds["l_stab"] / (keff * dt), "b-",
                label=f"loop model, servos in series (K_s = {ks_:.3g} N/m): stable bound")
        ax.plot(kk, 2.0 * bounds["l_mono"] / (keff * dt), "b--", label="loop model: no ringing")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(gs.min() / 1.5, gs.max() * 1.5)
    ax.set_xlabel("contact stiffness k [N/m]")
    ax.set_ylabel(f"{gain_name} K_F [m/(N s)]")
    ax.set_title("force loop: measured vs. analytic bound")
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["forces_figure", "stability_figure", "success_figure"]
