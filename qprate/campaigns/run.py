"""The run function of a campaign: one closed-loop beam cell run from its parameters, as one results row.

:func:`run_beam` is what every Dask worker executes (through :func:`execute`) for one
:class:`~qprate.campaigns.spec.RunParams`:

1. the task script is loaded (:func:`~qprate.tasks.cell_script.load_beam_task`; its file
   must still have the hash the run was planned with) and the gain axes are applied
   (``task.with_phase(phase, gains=...)``, or the task's ``fma_gains``);
2. the calibration errors are drawn from ``numpy.random.default_rng([seed, 1])`` (a stream
   of its own, so the start offset, drawn from ``default_rng(seed)``, is the one of
   ``qprate demo --perturb --seed N``): the grasp error ``B_T_B'`` is a translation of
   length ``grasp_position`` along a uniformly random direction and a rotation of
   ``grasp_angle_deg`` about a uniformly random axis; each arm's F/T bias a force of norm
   ``sensor_bias_force`` and a moment of norm ``sensor_bias_torque`` along random directions
   (S axes);
3. the sockets are put on springs of ``contact_stiffness`` (:mod:`qprate.campaigns.contact`)
   when that axis is given;
4. :class:`~qprate.tasks.cell.BeamInsertion` runs headless (no video), and the row is filled
   from its :class:`~qprate.tasks.cell_report.InsertionReport` (verdict, failing phase and
   reason, the peak contact and internal forces, the smallest joint-limit margin and each
   phase's duration), its per-step logs (peak squeeze from the loop's
   :class:`~qprate.multiarm.beam_log.BeamLog`; the oscillation test of
   :mod:`qprate.campaigns.oscillation` on the contact force of the last force phase's last
   :data:`~qprate.campaigns.oscillation.WINDOW` seconds, and there the RMS of the common part
   ``(f_1 + f_2) / 2`` and of the differential part ``(f_1 - f_2) / 2`` of the arms' sensed
   forces along the insertion direction, each about its least-squares line) and, for
   a ``contact_stiffness`` run, :func:`~qprate.safety.check_force_gain` of that phase's gains.

:func:`execute` wraps any run function: a run that raises becomes a row with status
``"error"`` and the exception (it never stops the campaign); every row gets the run's
parameters, its id, the wall time, the worker and the software versions. The columns are
those of :mod:`qprate.campaigns.columns`; frames and units those of ``docs/architecture.md``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import os
import platform
import socket
import time
import traceback
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError
from .columns import duration_column
from .oscillation import MIN_SAMPLES, WINDOW, detect_oscillation
from .spec import RunParams

#: A run function: parameters in, a results row out (the columns of :mod:`qprate.campaigns.columns`).
RunFunction = Callable[[RunParams], dict[str, Any]]

#: The second key of the calibration generator ``default_rng([seed, CALIBRATION_STREAM])``.
CALIBRATION_STREAM = 1


def _unit(rng: np.random.Generator) -> np.ndarray:
    """A direction uniformly distributed on the unit sphere."""
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def calibration_errors(p: RunParams) -> tuple[Any, np.ndarray]:
    """The run's grasp error ``B_T_B'`` [SE3, m] and ``(2, 6)`` F/T biases [N, N m] (module doc, 2.)."""
    import pinocchio as pin

    rng = np.random.default_rng([p.seed, CALIBRATION_STREAM])
    offset = p.grasp_position * _unit(rng)
    rotation = pin.exp3(np.deg2rad(p.grasp_angle_deg) * _unit(rng))
    bias = np.array([np.concatenate([p.sensor_bias_force * _unit(rng), p.sensor_bias_torque * _unit(rng)])
                     for _ in range(2)])
    return pin.SE3(rotation, offset), bias


def task_with_gains(task: Any, p: RunParams) -> Any:
    """``task`` (a :class:`~qprate.tasks.cell_script.BeamTask`) with the run's gain axes applied."""
    for _, phase, comps, value in p.gains:
        if phase == "fma":
            gains = list(task.fma_gains)
        else:
            gains = list(next(s for s in task.phases if s.name == phase).gains)
        for c in comps:
            gains[c] = value
        task = dataclasses.replace(task, fma_gains=tuple(gains)) if phase == "fma" else \
            task.with_phase(phase, gains=tuple(gains))
    return task


def load_task(p: RunParams) -> Any:
    """The run's task script, checked against the hash it was planned with.

    Raises:
        ScenarioError: the file changed since (its SHA-256 differs), or it does not load.
    """
    from ..resources import task_file
    from ..tasks.cell_script import load_beam_task

    path = Path(p.task) if Path(p.task).is_absolute() else task_file(p.task)
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    if sha != p.task_sha:
        raise ScenarioError(f"task script {str(path)!r} changed since the campaign was planned (SHA-256 {sha[:12]} "
                            f"!= {p.task_sha[:12]}); run the campaign again to plan it anew", "task")
    return load_beam_task(path)


def run_beam(p: RunParams) -> dict[str, Any]:
    """One closed-loop run of the beam cell (module doc); returns its results row (without the parameters)."""
    from ..tasks.cell import BeamInsertion

    wall = time.perf_counter()
    task = task_with_gains(load_task(p), p)
    grasp_error, bias = calibration_errors(p)
    scene = None
    if p.contact_stiffness is not None:
        from .contact import compliant_scene

        scene = compliant_scene(p.contact_stiffness, task.control_rate)
    run = BeamInsertion(task, resolver=p.resolver, seed=p.seed,
                        perturbation=(p.start_position, float(np.deg2rad(p.start_angle_deg))), video=False,
                        scene=scene, grasp_error=grasp_error, sensor_bias=bias)
    build = time.perf_counter() - wall
    report = run.run()
    row = report_row(report, task)
    row["build_time"] = build
    squeeze = run.loop.log.view("squeeze")
    row["peak_squeeze"] = float(np.abs(squeeze).max()) if squeeze.size else None
    row.update(force_figures(run, task, p))
    return row


def report_row(report: Any, task: Any) -> dict[str, Any]:
    """The verdict, failing phase, peaks and durations of an :class:`~qprate.tasks.cell_report.InsertionReport`."""
    failed = report.failed_phase
    phases = report.phases
    row: dict[str, Any] = {
        "status": "ok" if report.success else "failed",
        "success": bool(report.success),
        "failed_phase": None if failed is None else failed.name,
        "failed_kind": None if failed is None else failed.kind,
        "failure": None if failed is None else failed.reason,
        "failure_class": None if failed is None else failure_class(failed.kind, failed.reason),
        "reason": report.reason,
        "peak_contact": max((p.peak_contact for p in phases), default=None),
        "peak_internal": max((p.peak_internal for p in phases), default=None),
        "peak_insertion": max((p.peak_insertion for p in phases if p.kind == "force"), default=None),
        "min_margin": min((p.min_margin for p in phases if np.isfinite(p.min_margin)), default=None),
        "insert_peak_contact": max((p.peak_contact for p in phases if p.kind == "force"), default=None),
        "insert_peak_internal": max((p.peak_internal for p in phases if p.kind == "force"), default=None),
        "contact_losses_a": max((p.contact_losses[0] for p in phases if p.kind == "force"), default=None),
        "contact_losses_b": max((p.contact_losses[1] for p in phases if p.kind == "force"), default=None),
        "end_height_a": float(report.end_heights[0]),
        "end_height_b": float(report.end_heights[1]),
        "simulated_time": report.simulated_time,
        "run_time": report.wall_time,
    }
    done = {p.name: p.duration for p in phases}
    for spec in task.phases:
        row[duration_column(spec.name)] = done.get(spec.name)
    return row


#: Reason prefixes of the phase kinds (:mod:`qprate.tasks.cell_phases`) -> their class.
_CLASSES = (
    ("timeout", "timeout"),
    ("force threshold never reached", "force threshold never reached"),
    ("target never found", "target never found"),
    ("target lost", "target lost"),
    ("not converged", "not converged"),
    ("still loaded", "still loaded"),
    ("beam not supported", "beam not supported"),
)


def failure_class(kind: str, reason: str) -> str:
    """A phase's failure reason without its figures: ``"jammed"``, ``"timeout"``, ... (the counted reasons)."""
    if "jammed" in reason:
        return "jammed (threshold reached, not at depth)"
    for prefix, label in _CLASSES:
        if reason.startswith(prefix):
            return label
    if kind == "grasp":
        return "grasp check failed"
    return reason.split(":")[0][:60]


def force_figures(run: Any, task: Any, p: RunParams) -> dict[str, Any]:
    """Oscillation test on the contact force of the last force phase's last :data:`WINDOW` s, and its loop gain."""
    out: dict[str, Any] = {}
    forces = [k for k, s in enumerate(task.phases) if s.kind == "force"]
    log = run.log
    if not forces or log.count == 0:
        return out
    k = forces[-1]
    rows = np.flatnonzero(log.view("phase") == k)
    n = round(WINDOW / run.dt)
    spec = task.phases[k]
    if rows.size >= MIN_SAMPLES:
        window = rows[-n:]
        osc = detect_oscillation(log.contact[window], run.dt)
        out.update(force_mean=osc.mean, force_rms=osc.rms, force_band=osc.band, force_crossings=osc.crossings,
                   force_frequency=osc.frequency, oscillating=osc.oscillating)
        # The arms' sensed forces along the insertion direction: their common and differential parts.
        f = run.loop.log.f_mrf[window, :, :3] @ np.asarray(spec.direction)  # (n, 2) [N]
        out.update(force_common_rms=_detrended_rms(f.mean(axis=1)),
                   force_differential_rms=_detrended_rms(0.5 * (f[:, 0] - f[:, 1])))
    if p.contact_stiffness is not None:
        from ..safety import check_force_gain

        stiffness = p.contact_stiffness * np.concatenate([np.abs(spec.direction), np.zeros(3)])
        res = check_force_gain(np.array(spec.gains), stiffness, run.dt, action="none")
        out.update(loop_gain=float(res.loop_gain.max()), bound_stable=res.stable, bound_monotone=res.monotone)
        out.update(model_figures(run, spec, p.contact_stiffness))
    return out


def model_figures(run: Any, spec: Any, k: float) -> dict[str, Any]:
    """The contact loop of :mod:`qprate.safety.loop_model` with the servos in series with the spring ``k`` [N/m].

    Along the force phase's direction ``u``: the servos' stiffness ``K_s = u^T K_par u``
    (:func:`~qprate.multiarm.cell_stiffness.servo_stiffness` at the run's last joints), the
    stiffness the loop sees ``k_eff = k K_s / (k + K_s)``, the common loop's gain
    ``L = (K_F,u / n) k_eff dt`` (the mean of the arms' corrections) and its verdicts against the
    default :class:`~qprate.safety.ForceLoopModel` (``docs/stability.md``).
    """
    from ..multiarm.cell_stiffness import servo_stiffness
    from ..safety.loop_model import ForceLoopModel

    u = np.asarray(spec.direction, dtype=float)
    kp = [run.plant.gains.kp[run.plant.joint_index(a)] for a in run.arms]
    k_par, _ = servo_stiffness(run.arms, kp)
    k_s = float(u @ k_par[:3, :3] @ u)
    k_eff = k * k_s / (k + k_s)
    gain = float(np.abs(u) @ np.asarray(spec.gains)[:3])
    model = ForceLoopModel(run.dt)
    big_l = gain / len(run.arms) * k_eff * run.dt
    return {"servo_stiffness": k_s, "model_loop_gain": big_l, "model_stable": bool(big_l < model.stable_gain_bound()),
            "model_monotone": bool(big_l <= model.monotone_gain_bound())}


def _detrended_rms(x: np.ndarray) -> float:
    """RMS of ``x`` about its least-squares line (as the oscillation test's residual)."""
    t = np.arange(x.size, dtype=float)
    slope, intercept = np.polyfit(t, x, 1)
    return float(np.sqrt(np.mean((x - intercept - slope * t) ** 2)))


def versions() -> dict[str, str | None]:
    """``version_<package>`` of the running process (None for a package that is not installed)."""
    out: dict[str, str | None] = {"version_python": platform.python_version()}
    for pkg in ("qprate", "numpy", "mujoco", "pinocchio", "dask", "distributed"):
        name = "pin" if pkg == "pinocchio" else pkg
        try:
            out[f"version_{pkg}"] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[f"version_{pkg}"] = None
    return out


def _error_fields(exc: BaseException, text: str) -> dict[str, Any]:
    name = type(exc).__name__
    return {"status": "error", "success": False, "error": f"{name}: {exc}"[:2000], "failure_class": f"error: {name}",
            "reason": f"ERROR: {name}: {exc}"[:2000], "traceback": text[-4000:]}


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def execute(fn: RunFunction, p: RunParams) -> dict[str, Any]:
    """Run ``fn(p)`` on a worker and complete its row (module doc); a raised exception becomes an error row."""
    wall = time.perf_counter()
    try:
        row = dict(fn(p))
    except Exception as exc:
        row = _error_fields(exc, traceback.format_exc())
    row.update(p.columns())
    row["run_id"] = p.run_id
    row["wall_time"] = time.perf_counter() - wall
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["finished_at"] = _now()
    row.update(versions())
    return row


def error_row(p: RunParams, exc: BaseException, attempts: int) -> dict[str, Any]:
    """The row of a run that never returned (e.g. its worker died ``attempts`` times), made on the driver."""
    row = _error_fields(exc, "".join(traceback.format_exception(exc)))
    row["reason"] = f"ERROR after {attempts} attempt(s): {type(exc).__name__}: {exc}"[:2000]
    row.update(p.columns())
    row["run_id"] = p.run_id
    row["finished_at"] = _now()
    return row


__all__ = ["CALIBRATION_STREAM", "RunFunction", "calibration_errors", "error_row", "execute", "failure_class",
           "force_figures", "load_task", "report_row", "run_beam", "task_with_gains", "versions"]
