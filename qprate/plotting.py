"""PNG figures of a closed-loop run log (:mod:`qprate.sim.log`).

The figures only read the log (its arrays and its ``pose_error`` / ``fk_mismatch``
methods), so this module imports nothing of :mod:`qprate.sim` at run time: the simulation
may import it, it never imports the simulation.

Figures are drawn on matplotlib's Agg canvas directly (no pyplot, no global backend
change), so they work headless and inside other applications. matplotlib is imported when
the first figure is drawn, not with this module (``docs/architecture.md``, "Import rules"):

* ``joints.png``: measured and commanded joint angles [rad] against their limits;
* ``pose_error.png``: distance [mm] and rotation angle [deg] from the MRF to the target,
  and the Pinocchio-vs-MuJoCo MRF pose mismatch [m, rad];
* ``wrench.png``: F/T readings (force [N], moment [N m]) of every logged sensor, in S;
* ``solve_time.png``: resolver wall time per step [ms] and the path taken.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .sim.log import RunLog

_AXES = ("x", "y", "z")


def _new(rows: int, cols: int = 1, height: float = 2.2, width: float = 9.0) -> tuple[Figure, np.ndarray]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, max(2.5, height * rows)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True, squeeze=False)).ravel()
    return fig, axes


def joints_figure(log: RunLog) -> Figure:
    """Measured (solid) and commanded (dashed) joint angles with their limits (red)."""
    t, q, qc = log["time"], log["q"], log["q_cmd"]
    names, lo, hi = log["joint_names"], log["q_min"], log["q_max"]
    nv = q.shape[1]
    cols = 2 if nv > 3 else 1
    rows = int(np.ceil(nv / cols))
    fig, axes = _new(rows, cols, height=1.8)
    for i, ax in enumerate(axes):
        if i >= nv:
            ax.set_visible(False)
            continue
        ax.plot(t, q[:, i], lw=1.2, label="measured")
        ax.plot(t, qc[:, i], lw=1.0, ls="--", label="commanded")
        for bound in (lo[i], hi[i]):
            if np.isfinite(bound):
                ax.axhline(bound, color="tab:red", lw=0.8)
        ax.set_ylabel(f"{names[i]} [rad]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    for ax in axes[-cols:]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Joint angles and limits")
    return fig


def pose_error_figure(log: RunLog) -> Figure:
    """MRF-to-target error and the FK mismatch between Pinocchio and MuJoCo."""
    t = log["time"]
    fig, axes = _new(3)
    err = log.pose_error()
    if log.has_target:
        axes[0].semilogy(t, np.maximum(err[:, 0] * 1e3, 1e-6))
        axes[1].semilogy(t, np.maximum(np.rad2deg(err[:, 1]), 1e-6))
    else:
        for ax in axes[:2]:
            ax.text(0.5, 0.5, "no position target logged", ha="center", va="center", transform=ax.transAxes)
    axes[0].set_ylabel("position error [mm]")
    axes[1].set_ylabel("orientation error [deg]")
    fk = log.fk_mismatch()
    axes[2].semilogy(t, np.maximum(fk[:, 0], 1e-18), label="position [m]")
    axes[2].semilogy(t, np.maximum(fk[:, 1], 1e-18), label="rotation [rad]")
    axes[2].set_ylabel("Pinocchio vs MuJoCo")
    axes[2].legend(loc="best", fontsize="small")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
    fig.suptitle("MRF pose error")
    return fig


def wrench_figure(log: RunLog) -> Figure:
    """F/T readings of every sensor: the environment's wrench on the tool, in S."""
    t = log["time"]
    names = list(log.wrenches) or ["(none)"]
    fig, axes = _new(2 * len(names))
    for k, name in enumerate(names):
        ax_f, ax_m = axes[2 * k], axes[2 * k + 1]
        w = log.wrenches.get(name)
        if w is None:
            ax_f.text(0.5, 0.5, "no F/T sensor logged", ha="center", va="center", transform=ax_f.transAxes)
        else:
            for i, axis in enumerate(_AXES):
                ax_f.plot(t, w[:, i], lw=1.0, label=f"f{axis}")
                ax_m.plot(t, w[:, 3 + i], lw=1.0, label=f"m{axis}")
            ax_f.legend(loc="best", fontsize="small", ncol=3)
            ax_m.legend(loc="best", fontsize="small", ncol=3)
        ax_f.set_ylabel(f"{name} force [N]")
        ax_m.set_ylabel(f"{name} moment [N m]")
        ax_f.grid(alpha=0.3)
        ax_m.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Sensed wrench (environment on tool, S coordinates, tool weight included)")
    return fig


def solve_time_figure(log: RunLog) -> Figure:
    """Resolver wall time per step and which path produced the rates."""
    t = log["time"]
    fig, axes = _new(2)
    axes[0].plot(t, log["solve_time"] * 1e3, lw=0.8)
    axes[0].set_ylabel("solve time [ms]")
    paths = log["path"]
    labels = sorted(set(paths.tolist()))
    codes = np.array([labels.index(p) for p in paths.tolist()], dtype=float)
    axes[1].plot(t, codes, drawstyle="steps-post", lw=1.0)
    axes[1].set_yticks(range(len(labels)), labels)
    axes[1].set_ylabel("path")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    st = log["solve_time"] * 1e3
    fig.suptitle(f"Resolver: median {np.median(st):.3f} ms, max {np.max(st):.3f} ms")
    return fig


FIGURES: dict[str, Callable[[RunLog], Figure]] = {
    "joints": joints_figure,
    "pose_error": pose_error_figure,
    "wrench": wrench_figure,
    "solve_time": solve_time_figure,
}


def save_figures(log: RunLog, out_dir: str | Path, dpi: int = 110) -> list[Path]:
    """Write every figure of :data:`FIGURES` as ``<name>.png`` into ``out_dir``; return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, make in FIGURES.items():
        fig = make(log)
        path = out / f"{name}.png"
        fig.savefig(path, dpi=dpi)
        paths.append(path)
    return paths
