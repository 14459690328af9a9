"""Where the main job's control cycle spends its time: a per-part breakdown of ``BeamCellLoop.step``.

One more run of the shipped beam insertion (``qprate demo``'s task, headless) with a timer around
each public phase the loop calls, so that the parts add up to the cycle that
``cycle_benchmark`` in ``run.py`` times (``BeamLog.cycle_time``):

* ``kinematics``: the safety layer's ``update`` (both arms' Pinocchio kinematics at the readings and
  the per-update quantities derived from them: the wrist Jacobian in World axes, ``World_R_MRF``,
  the MRF lever and origin);
* ``sources``: the shared command ``shared(t, cell)`` (the position source with the scripted
  joystick, the vision source's twist, or zero in the force phase);
* ``F/T and FMA``: the loop's compiled measurement step ``CellMeasurement.run`` (both
  sensors' readings, both force sources' reading, contact wrench and FMA correction, the load
  balancing, the FMA split and the MRF -> CRF rotation, the sum with the shared twist, and the log
  row's measurement fields, the sources' counters and status);
* ``QP solve``: the cell controller's ``solve`` (both arms' compiled kernel);
* ``commit``: the cell controller's ``commit`` (integration, divergence, re-estimation, twist mismatch);
* ``safety filters``: the safety layer's ``step_updated`` less ``solve`` and ``commit`` (ramp,
  holds, singularity filter, speed cap, the step's record);
* ``log row``: ``record_result`` (the row's controller-side fields: rates, divergence, errors, in
  one compiled call);
* ``rest of the loop``: the cycle less all of the above (encoder read, the twist check, the plant
  command, the loop's own bookkeeping).

Beside the cycle, the task's own per-step work outside it (the online stiffness estimate and the
task's log row) is timed too, since the demo's real-time factor pays for it. Means per step, in
µs (means add up, medians do not); each timer adds well under a microsecond.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import numpy as np

PARTS = ("kinematics", "sources", "F/T and FMA", "QP solve", "commit", "safety filters", "log row")


def _timed(fn: Callable[..., Any], acc: dict[str, float], part: str) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[part] += time.perf_counter() - t0
    return call


def cycle_breakdown(mode: str = "qp") -> dict[str, object]:
    """The per-part means of one run of the shipped insertion in ``mode`` (module doc).

    Returns:
        ``{"parts": {part: mean µs per step}, "cycle_mean", "cycle_median" [µs], "outside":
        {"stiffness estimate", "task log row"}: mean µs per step, "steps", "success"}``.
    """
    import qprate.multiarm.plant_loop as plant_loop
    from qprate.tasks.cell import BeamInsertion
    from qprate.tasks.cell_script import load_beam_task

    acc: dict[str, float] = defaultdict(float)
    run = BeamInsertion(load_beam_task(None), resolver=mode, video=False)
    loop = run.loop
    start, loop_step, task_step = loop.start, loop.step, run.step
    record = plant_loop.record_result

    def instrumented_start() -> None:
        start()
        safety, ctl = loop.safety, loop.controller
        safety.update = _timed(safety.update, acc, "kinematics")
        step_updated = safety.step_updated
        safety.step_updated = _timed(step_updated, acc, "safety step")
        ctl.solve = _timed(ctl.solve, acc, "QP solve")
        ctl.commit = _timed(ctl.commit, acc, "commit")
        loop.measurement.run = _timed(loop.measurement.run, acc, "F/T and FMA")
        run.stiffness.update = _timed(run.stiffness.update, acc, "stiffness estimate")

    def instrumented_loop_step(shared: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return loop_step(_timed(shared, acc, "sources"))
        finally:
            acc["loop step"] += time.perf_counter() - t0

    def instrumented_task_step(*args: Any, **kwargs: Any) -> None:
        t0 = time.perf_counter()
        try:
            task_step(*args, **kwargs)
        finally:
            acc["task step"] += time.perf_counter() - t0

    loop.start = instrumented_start
    loop.step = instrumented_loop_step
    run.step = instrumented_task_step
    plant_loop.record_result = _timed(record, acc, "log row")
    try:
        report = run.run()
    finally:
        plant_loop.record_result = record
        run.close()
    log = loop.log
    n = int(log.count)
    cycle = np.asarray(log.view("cycle_time"))
    physics = np.asarray(log.view("physics_time"))
    per = {k: v / n * 1e6 for k, v in acc.items()}
    parts = {p: per.get(p, 0.0) for p in PARTS if p != "safety filters"}
    parts["safety filters"] = per.get("safety step", 0.0) - parts["QP solve"] - parts["commit"]
    cycle_mean = float(cycle.mean() * 1e6)
    parts["rest of the loop"] = cycle_mean - sum(parts.values())
    outside = {"stiffness estimate": per.get("stiffness estimate", 0.0),
               "task log row": per.get("task step", 0.0) - per.get("loop step", 0.0)
               - per.get("stiffness estimate", 0.0)}
    return {"parts": parts, "cycle_mean": cycle_mean, "cycle_median": float(np.median(cycle) * 1e6),
            "physics_mean": float(physics.mean() * 1e6), "outside": outside, "steps": n,
            "success": bool(report.success)}


def breakdown_section(bd: dict[str, Any] | None) -> list[str]:
    """The report's table of :func:`cycle_breakdown` (empty without a recorded breakdown)."""
    if not bd:
        return []
    parts: dict[str, float] = bd["parts"]
    total = bd["cycle_mean"]
    L = ["### Where the cycle's time goes (QP mode)\n",
         "One more run with a timer around each phase the loop calls (`studies/speed/cycle_parts.py`); "
         f"means per step over {bd['steps']} steps, so that the parts add up to the cycle's mean "
         f"({total:.1f} µs; median {bd['cycle_median']:.1f} µs in this run).\n",
         "| part | mean [µs] | share of the cycle |", "|---|---:|---:|"]
    for name, v in sorted(parts.items(), key=lambda kv: -kv[1]):
        L.append(f"| {name} | {v:.1f} | {v / total:.0%} |")
    out: dict[str, float] = bd["outside"]
    L.append("")
    L.append("Outside the cycle, per step, in the demo's wall time: the physics "
             f"{bd['physics_mean']:.1f} µs, the online stiffness estimate {out['stiffness estimate']:.1f} µs, "
             f"the task's log row {out['task log row']:.1f} µs (and the wrist cameras' rendering every 25 steps).\n")
    return L
