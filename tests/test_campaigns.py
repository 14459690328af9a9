"""Monte Carlo campaigns on Dask: spec, run function, driver, results store, report (qprate.campaigns).

Closed forms (Wilson intervals, the oscillation test on synthetic signals, the node springs'
static deflection) are checked exactly or to rounding; the driver runs real closed-loop
campaigns on a local cluster and on a Dask scheduler and workers started here as
subprocesses on 127.0.0.1 (stopped by the test), and fake run functions that raise, kill
their worker process or are interrupted on the driver, to show that every run is recorded
exactly once.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cloudpickle
import numpy as np
import pinocchio as pin
import pytest
from scipy.stats import binomtest

from qprate.campaigns import cli
from qprate.campaigns.contact import DAMPING_RATIO, SOCKET_TIMECONST, compliant_scene
from qprate.campaigns.driver import local_cluster, run_campaign
from qprate.campaigns.oscillation import band_crossings, detect_oscillation
from qprate.campaigns.report import write_report
from qprate.campaigns.run import calibration_errors, execute
from qprate.campaigns.spec import RunParams, load_spec
from qprate.campaigns.stats import Z95, wilson_interval
from qprate.campaigns.store import ResultStore
from qprate.errors import InputShapeError, InvalidParameterError, OutputPathError, ScenarioError, UsageError

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGNS = ROOT / "problems" / "campaigns"
FORCE_TASK = CAMPAIGNS / "beam_force.toml"

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the fake run functions below go to the workers


# ---------------------------------------------------------------------------- Wilson intervals
def test_wilson_interval_closed_form_and_known_values() -> None:
    z2 = Z95**2
    assert wilson_interval(0, 10) == (0.0, pytest.approx(z2 / (10 + z2), abs=1e-15))
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(10 / (10 + z2), abs=1e-15)
    lo, hi = wilson_interval(5, 10)  # symmetric about 1/2: 0.5 -+ z/(1 + z^2/n) sqrt(1/(4n) + z^2/(4n^2))
    half = Z95 / (1 + z2 / 10) * np.sqrt(0.25 / 10 + z2 / 400)
    assert (lo, hi) == (pytest.approx(0.5 - half, abs=1e-15), pytest.approx(0.5 + half, abs=1e-15))
    assert (round(lo, 4), round(hi, 4)) == (0.2366, 0.7634)
    for k, n in ((0, 1), (1, 3), (7, 50), (49, 50), (81, 263), (0, 100), (100, 100)):
        ref = binomtest(k, n).proportion_ci(0.95, method="wilson")
        assert wilson_interval(k, n) == (pytest.approx(ref.low, abs=1e-12), pytest.approx(ref.high, abs=1e-12))
    ref = binomtest(3, 20).proportion_ci(0.9, method="wilson")
    assert wilson_interval(3, 20, 0.9) == (pytest.approx(ref.low, abs=1e-12), pytest.approx(ref.high, abs=1e-12))
    assert wilson_interval(0, 0) == (0.0, 1.0)
    for bad in ((3, 2), (-1, 2), (1.0, 2), (True, 2)):
        with pytest.raises(InvalidParameterError):
            wilson_interval(*bad)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- the oscillation test
DT = 0.004
T = np.arange(125) * DT  # the 0.5 s window at 250 Hz


def test_oscillation_test_on_synthetic_signals() -> None:
    rng = np.random.default_rng(3)
    settled = detect_oscillation(20.0 + 0.05 * rng.standard_normal(T.size), DT)
    assert not settled.oscillating and settled.band == 0.05 * abs(settled.mean) and settled.rms < 0.06
    sine = detect_oscillation(20.0 + 2.0 * np.sin(2 * np.pi * 18.0 * T + 0.3), DT)
    assert sine.oscillating and sine.rms == pytest.approx(np.sqrt(2.0), rel=0.02)
    assert sine.crossings in (17, 18) and sine.frequency == pytest.approx(18.0, abs=1.0)
    nyquist = detect_oscillation(20.0 + 1.5 * (-1.0) ** np.arange(T.size), DT)
    assert nyquist.oscillating and nyquist.crossings == T.size - 1 and nyquist.rms == pytest.approx(1.5, rel=1e-3)
    small = detect_oscillation(20.0 + 1.3 * np.sin(2 * np.pi * 18.0 * T), DT)  # rms 0.92 < band 1.0
    assert not small.oscillating and small.crossings > 4
    assert detect_oscillation(np.linspace(10.0, 30.0, T.size), DT).rms < 1e-12  # a ramp leaves nothing
    step = detect_oscillation(np.where(T < 0.25, 10.0, 30.0), DT)  # residual +, -, +, - across the band
    assert not step.oscillating and step.crossings == 3 and step.rms > step.band
    decayed = 20.0 + 8.0 * np.exp(-(T + 0.3) / 0.02) * np.sin(2 * np.pi * 20.0 * T)  # a transient that died
    assert not detect_oscillation(decayed, DT).oscillating
    growing = 20.0 + 0.2 * np.exp(T / 0.1) * np.sin(2 * np.pi * 15.0 * T)
    assert detect_oscillation(growing, DT).oscillating
    slow = detect_oscillation(20.0 + 5.0 * np.sin(2 * np.pi * 1.5 * T), DT)  # under two periods in the window
    assert not slow.oscillating and slow.crossings < 4
    low = detect_oscillation(0.3 * np.sin(2 * np.pi * 18.0 * T), DT)  # band = floor 0.2 N around a zero mean
    assert low.band == 0.2 and low.oscillating
    assert detect_oscillation(np.r_[np.full(20, 20.0), np.nan, np.full(20, 20.0)], DT).oscillating
    assert band_crossings(np.array([2.0, 0.5, -2.0, -0.1, 2.0, 0.0]), 1.0) == 2
    with pytest.raises(InputShapeError):
        detect_oscillation(np.ones(5), DT)
    with pytest.raises(InputShapeError):
        detect_oscillation(np.ones((10, 2)), DT)
    with pytest.raises(InvalidParameterError):
        detect_oscillation(np.ones(20), 0.0)


# ---------------------------------------------------------------------------- the spec
def write_spec(folder: Path, text: str, name: str = "c.toml") -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


BASE = f'name = "c"\ntask = "{FORCE_TASK.as_posix()}"\n'


@pytest.mark.parametrize(("body", "field"), [
    ("colour = 1\n", "colour"),
    ("[axes]\nspeed = [1]\n", "axes.speed"),
    ("[axes]\nresolver = ['qp', 'svd']\n", "axes.resolver"),
    ("[axes]\nstart_position = -0.01\n", "axes.start_position"),
    ("[axes]\nseed = { range = [5, 2] }\n", "axes.seed.range"),
    ("[axes]\nseed = [1, 1]\n", "axes.seed"),
    ("[axes]\nseed = 1.5\n", "axes.seed"),
    ("[axes]\ngrasp_position = { uniform = [0, 0.01], count = 3 }\n", "axes.grasp_position.seed"),
    ("[axes]\ncontact_stiffness = { logspace = [0, 1e4], count = 3 }\n", "axes.contact_stiffness.logspace"),
    ("[axes]\ncontact_stiffness = { linspace = [1e3, 1e4], count = 3, extra = 1 }\n",
     "axes.contact_stiffness.extra"),
    ("[[gain]]\nname = 'g'\nphase = 'nowhere'\nvalues = [1.0]\n", "gain[0].phase"),
    ("[[gain]]\nname = 'g'\nphase = 'insert'\ncomponents = [6]\nvalues = [1.0]\n", "gain[0].components"),
    ("[[gain]]\nname = 'seed'\nphase = 'insert'\nvalues = [1.0]\n", "gain[0].name"),
    ("[[gain]]\nname = 'g'\nphase = 'insert'\nvalues = [-1.0]\n", "gain[0].values"),
    ("[report]\nstability_gain = 'none'\n", "report.stability_gain"),
    ("[run]\nretries = 11\n", "run.retries"),
    ("[axes]\nseed = { range = [0, 400] }\nstart_position = { linspace = [0, 0.01], count = 300 }\n", "axes"),
])
def test_spec_errors_name_the_file_and_the_field(tmp_path: Path, body: str, field: str) -> None:
    path = write_spec(tmp_path, BASE + body)
    with pytest.raises(ScenarioError) as info:
        load_spec(path)
    assert info.value.field == field
    assert str(path) in str(info.value) and repr(field) in str(info.value)


def test_spec_errors_for_the_task(tmp_path: Path) -> None:
    for task, needle in (('"no_such_task"', "no shipped task script"), ('"missing.toml"', "no such file")):
        path = write_spec(tmp_path, f'name = "c"\ntask = {task}\n')
        with pytest.raises(ScenarioError, match=needle) as info:
            load_spec(path)
        assert info.value.field == "task" and str(path) in str(info.value)
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_spec(write_spec(tmp_path, "name = \n"))


def test_spec_runs_are_the_product_with_stable_ids(tmp_path: Path) -> None:
    spec = load_spec(CAMPAIGNS / "beam_smoke.toml")
    runs = spec.runs()
    assert spec.run_count == len(runs) == 4
    assert [(r.resolver, r.seed) for r in runs] == [("qp", 0), ("qp", 1), ("reference", 0), ("reference", 1)]
    assert len({r.run_id for r in runs}) == 4
    assert [r.run_id for r in load_spec(CAMPAIGNS / "beam_smoke.toml").runs()] == [r.run_id for r in runs]
    sample = load_spec(write_spec(tmp_path, BASE + "[axes]\ngrasp_position = { uniform = [0, 0.01], count = 3, "
                                  "seed = 5 }\nseed = { sample = 4, seed = 2 }\n"
                                  "[[gain]]\nname = 'kz'\nphase = 'insert'\ncomponents = [2]\n"
                                  "values = { logspace = [1e-3, 1e-1], count = 3 }\n"))
    assert sample.axes["grasp_position"] == tuple(np.random.default_rng(5).uniform(0.0, 0.01, 3))
    assert sample.axes["seed"] == tuple(int(s) for s in np.random.default_rng(2).choice(2**32, 4, replace=False))
    assert sample.gains[0].values == pytest.approx((1e-3, 1e-2, 1e-1), rel=1e-12)
    assert sample.axes["resolver"] == ("qp",) and sample.axes["contact_stiffness"] == (None,)  # the task's defaults
    assert sample.run_count == 36 and sample.stability_gain == "kz"
    a, b = sample.runs()[:2]
    assert a.run_id != b.run_id and a.run_id == RunParams(**{**a.__dict__}).run_id
    moved = RunParams(**{**a.__dict__, "task": "/elsewhere/beam_force.toml"})
    assert moved.run_id == a.run_id  # the id names the task by name and content, not by path


def test_calibration_errors_have_the_sizes_of_the_axes() -> None:
    p = load_spec(CAMPAIGNS / "beam_smoke.toml").runs()[1]
    err, bias = calibration_errors(p)
    assert np.linalg.norm(err.translation) == pytest.approx(p.grasp_position, rel=1e-12)
    assert np.linalg.norm(pin.log3(err.rotation)) == pytest.approx(np.deg2rad(p.grasp_angle_deg), rel=1e-9)
    assert bias.shape == (2, 6)
    assert np.linalg.norm(bias[:, :3], axis=1) == pytest.approx([p.sensor_bias_force] * 2, rel=1e-12)
    assert np.linalg.norm(bias[:, 3:], axis=1) == pytest.approx([p.sensor_bias_torque] * 2, rel=1e-12)
    again, _ = calibration_errors(p)
    assert np.array_equal(again.homogeneous, err.homogeneous)


# ---------------------------------------------------------------------------- the results store
def test_store_writes_atomic_parts_and_reads_each_run_once(tmp_path: Path) -> None:
    store = ResultStore(tmp_path / "results.parquet", {"run_id": "string", "seed": "int64", "x": "float64"})
    assert store.recorded_ids() == set() and store.read().num_rows == 0
    store.write([{"run_id": "a", "seed": 1, "x": 0.5}, {"run_id": "b", "seed": 2, "x": float("inf"), "junk": 1}])
    store.write([{"run_id": "a", "seed": 9, "x": 9.0}, {"run_id": "c"}])
    (store.folder / ".part-crashed.parquet.tmp").write_bytes(b"PAR1 half a file")
    assert store.recorded_ids() == {"a", "b", "c"} and store.row_count() == 4
    table = store.read()
    assert table.column("run_id").to_pylist() == ["a", "b", "c"]
    assert table.column("seed").to_pylist() == [1, 2, None] and table.column("x").to_pylist() == [0.5, None, None]
    assert store.clean() == 1 and not list(store.folder.glob(".*.tmp"))
    assert store.write([]) is None and len(store.parts()) == 2


# ---------------------------------------------------------------------------- hooks of the beam cell task
def test_compliant_nodes_are_springs_of_the_given_stiffness() -> None:
    import mujoco

    k, force = 2.0e4, 10.0
    scene = compliant_scene(k, 250.0)
    m, d = scene.plant.model, scene.plant.data
    for node, joint in (("node_a", "spring_a"), ("node_b", "spring_b")):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"beam_nodes/{joint}")
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"beam_nodes/{node}")
        assert m.jnt_stiffness[j] == k and m.body_gravcomp[b] == 1.0
        assert m.dof_damping[m.jnt_dofadr[j]] == pytest.approx(2 * DAMPING_RATIO * np.sqrt(k * m.body_subtreemass[b]))
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and m.geom_contype[g]]
        assert geoms and all(m.geom_solref[g, 0] == SOCKET_TIMECONST for g in geoms)
    # Static deflection: 10 N down on node A moves it by F / k; node B (no load) stays (gravity compensated).
    scene.place_beam(pin.SE3(np.eye(3), np.array([0.0, 0.0, 3.0])))  # the free beam out of the way
    ja = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "beam_nodes/spring_a")]
    jb = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "beam_nodes/spring_b")]
    d.xfrc_applied[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "beam_nodes/node_a"), 2] = -force
    for _ in range(4000):  # 2 s at 0.5 ms; the node's mode decays in about 0.08 s
        mujoco.mj_step(m, d)
    assert d.qpos[ja] == pytest.approx(-force / k, rel=1e-6)
    assert abs(d.qpos[jb]) < 1e-9
    with pytest.raises(InvalidParameterError, match="contact_stiffness"):
        compliant_scene(1e9, 250.0)


def test_beam_task_hooks_grasp_error_sensor_bias_and_scene() -> None:
    from qprate.tasks.cell import BeamInsertion
    from qprate.tasks.cell_script import load_beam_task

    task = load_beam_task(FORCE_TASK).with_phase("insert", timeout=0.02)
    err = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, np.deg2rad(0.5)), np.array([0.003, 0.0, 0.0]))
    bias = np.arange(12.0).reshape(2, 6) / 10.0
    runs = {}
    for name, kwargs in (("nominal", {}), ("off", {"grasp_error": err, "sensor_bias": bias})):
        run = BeamInsertion(task, **kwargs)
        runs[name] = (run, run.run())
    run, _ = runs["off"]
    assert [s.bias.tolist() for s in run.scene.sensors] == bias.tolist()
    assert np.allclose(runs["nominal"][0].scene.sensors[0].bias, 0.0)
    # The plant's beam is held at start * error; the controller's MRF is where it was (nominal grasp).
    shift = run.log.beam_pos_err[0] - runs["nominal"][0].log.beam_pos_err[0]
    expected = run.start_pose.rotation @ err.translation
    assert np.linalg.norm(shift - expected) < 2e-4, (shift, expected)
    with pytest.raises(InvalidParameterError, match="sensor_bias"):
        BeamInsertion(task, sensor_bias=np.zeros(6))
    with pytest.raises(InvalidParameterError, match="control_rate"):
        BeamInsertion(task, scene=compliant_scene(1e4, 500.0))


# ---------------------------------------------------------------------------- fake runs on a shared local cluster
class FakeRun:
    """A fast run function: records each call as a file; may raise, or kill its worker process once."""

    def __init__(self, calls: Path, *, crash_seed: int | None = None, raise_seed: int | None = None) -> None:
        self.calls, self.crash_seed, self.raise_seed = calls, crash_seed, raise_seed

    def __call__(self, p: RunParams) -> dict[str, Any]:
        self.calls.mkdir(parents=True, exist_ok=True)
        n = len(list(self.calls.glob(f"{p.run_id}-*")))
        (self.calls / f"{p.run_id}-{n}").write_text(str(os.getpid()))
        time.sleep(0.2)
        if p.seed == self.crash_seed and n == 0:
            os._exit(3)  # the worker process dies mid-run
        if p.seed == self.raise_seed:
            raise RuntimeError("injected failure")
        return {"status": "ok", "success": True, "reason": "fake", "peak_contact": float(p.seed)}


def calls_per_run(calls: Path) -> dict[str, int]:
    out: dict[str, int] = {}
    for f in calls.glob("*-*"):
        rid = f.name.rsplit("-", 1)[0]
        out[rid] = out.get(rid, 0) + 1
    return out


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    """Two single-threaded worker processes on 127.0.0.1, with the campaigns' local scheduler settings."""
    c = local_cluster(2)
    try:
        yield c
    finally:
        c.close()


FAKE_SPEC = BASE + "[axes]\nseed = { range = [0, 6] }\n[run]\nbatch = 10\nretries = 2\n"


def test_raising_run_is_recorded_and_the_campaign_goes_on(tmp_path: Path, cluster: Any) -> None:
    spec = load_spec(write_spec(tmp_path, FAKE_SPEC))
    res = run_campaign(spec, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False, report=False,
                       run_fn=FakeRun(tmp_path / "calls", raise_seed=1))
    assert (res.runs, res.finished, res.ok, res.failed, res.errors, res.retried) == (6, 6, 5, 0, 1, 0)
    rows = {r["seed"]: r for r in ResultStore(res.results).read().to_pylist()}
    assert sorted(rows) == list(range(6))
    assert rows[1]["status"] == "error" and rows[1]["error"] == "RuntimeError: injected failure"
    assert rows[1]["failure_class"] == "error: RuntimeError" and "injected failure" in rows[1]["traceback"]
    assert all(rows[s]["status"] == "ok" and rows[s]["peak_contact"] == s for s in (0, 2, 3, 4, 5))
    assert all(rows[s]["worker"] and rows[s]["version_qprate"] for s in range(6))


def test_killed_worker_run_is_retried_and_recorded_once(tmp_path: Path, cluster: Any) -> None:
    spec = load_spec(write_spec(tmp_path, FAKE_SPEC))
    calls = tmp_path / "calls"
    res = run_campaign(spec, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False, report=False,
                       run_fn=FakeRun(calls, crash_seed=2))
    assert (res.finished, res.ok, res.errors, res.retried) == (6, 6, 0, 1)
    store = ResultStore(res.results)
    assert store.row_count() == 6 and store.recorded_ids() == {p.run_id for p in spec.runs()}
    crashed = next(p.run_id for p in spec.runs() if p.seed == 2)
    counts = calls_per_run(calls)
    assert counts.pop(crashed) == 2 and set(counts.values()) == {1}
    pids = {(calls / f"{crashed}-{n}").read_text() for n in (0, 1)}
    assert len(pids) == 2  # retried in another worker process
    meta = json.loads((tmp_path / "out" / "campaign.json").read_text())
    assert meta["sessions"][-1]["retried"] == 1 and meta["runs"] == 6


def test_interrupted_campaign_restarts_and_skips_the_recorded_runs(tmp_path: Path, cluster: Any) -> None:
    spec = load_spec(write_spec(tmp_path, FAKE_SPEC))
    calls, out = tmp_path / "calls", tmp_path / "out"
    seen: list[str] = []

    def stop_after_three(row: dict[str, Any]) -> None:
        seen.append(row["run_id"])
        if len(seen) == 3:
            raise KeyboardInterrupt  # Ctrl-C on the driver: the 3 rows (batch of 10 not full) must still be written

    with pytest.raises(KeyboardInterrupt):
        run_campaign(spec, out, scheduler=cluster.scheduler_address, progress=False, report=False,
                     run_fn=FakeRun(calls), on_row=stop_after_three)
    store = ResultStore(out / "results.parquet")
    assert store.recorded_ids() == set(seen) and store.row_count() == 3
    assert json.loads((out / "campaign.json").read_text())["sessions"][-1]["interrupted"] is True
    (store.folder / ".part-crashed.parquet.tmp").write_bytes(b"half")  # as a crash while writing would leave
    res = run_campaign(spec, out, scheduler=cluster.scheduler_address, progress=False, report=True,
                       run_fn=FakeRun(calls))
    assert (res.skipped, res.finished, res.ok) == (3, 3, 3)
    assert store.row_count() == 6 and store.recorded_ids() == {p.run_id for p in spec.runs()}
    counts = calls_per_run(calls)
    assert all(counts[r] == 1 for r in seen)  # the recorded runs were not run again
    again = run_campaign(spec, out, scheduler=cluster.scheduler_address, progress=False, report=False,
                         run_fn=FakeRun(calls))
    assert (again.skipped, again.finished, again.workers) == (6, 0, 0)
    assert res.report is not None and "6 recorded: 6 succeeded" in res.report.read_text()


# ---------------------------------------------------------------------------- real campaigns
def test_smoke_campaign_runs_four_closed_loop_runs_and_writes_its_report(tmp_path: Path) -> None:
    out = tmp_path / "smoke"
    res = run_campaign(CAMPAIGNS / "beam_smoke.toml", out, workers=2, progress=False)
    assert (res.runs, res.finished, res.errors, res.retried, res.workers) == (4, 4, 0, 0, 2)
    rows = ResultStore(res.results).read().to_pylist()
    spec = load_spec(CAMPAIGNS / "beam_smoke.toml")
    assert [r["run_id"] for r in rows] != [] and {r["run_id"] for r in rows} == {p.run_id for p in spec.runs()}
    for r in rows:
        print(f"\n{r['resolver']:>9} seed {r['seed']}: {r['status']}, contact {r['peak_contact']:.1f} N, internal "
              f"{r['peak_internal']:.1f} N, margin {np.rad2deg(r['min_margin']):.1f} deg, {r['wall_time']:.1f} s: "
              f"{r['reason']}")
        assert r["status"] in ("ok", "failed") and r["success"] == (r["status"] == "ok")
        assert (r["start_position"], r["start_angle_deg"], r["grasp_position"]) == (0.03, 5.0, 0.002)
        assert r["duration_approach"] > 0.0 and r["peak_internal"] > 0.0 and r["min_margin"] > 0.0
        assert r["simulated_time"] == pytest.approx(sum(r[f"duration_{n}"] or 0.0 for n, _ in spec.phases), abs=1e-6)
        assert r["version_mujoco"] and r["worker"].split(":")[1] != str(os.getpid())
        if r["status"] == "ok":
            assert r["peak_contact"] > 0.0 and r["failed_phase"] is None
        else:
            assert r["failed_phase"] and r["failure"] and r["failure_class"]
    text = (out / "REPORT.md").read_text()
    for needle in ("## Success rate", "| `qp` | 2 |", "| `reference` | 2 |", "## Forces and margins",
                   "## Failure reasons", "## Phase durations", "## Environment", "4 recorded"):
        assert needle in text
    assert all((out / f).stat().st_size > 1000 for f in ("success.png", "forces.png"))
    (out / "REPORT.md").unlink()
    args = argparse.Namespace(spec=None, out=None, workers=None, scheduler=None, report_only=out, no_progress=True)
    assert cli.main(args) == 0 and (out / "REPORT.md").read_text() == text


def test_cli_refuses_bad_options(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    for argv, option in ((["--out", "x"], "spec"), ([str(CAMPAIGNS / "beam_smoke.toml")], "--out"),
                         (["s.toml", "--out", "x", "--workers", "0"], "--workers"),
                         (["s.toml", "--out", "x", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers"),
                         (["s.toml", "--out", "x", "--scheduler", "127.0.0.1:1"], "--scheduler"),
                         (["--report-only", str(tmp_path), "--out", "x"], "--report-only")):
        with pytest.raises(UsageError) as info:
            cli.main(parser.parse_args(argv))
        assert info.value.option == option and info.value.prog == "qprate campaign"
    with pytest.raises(OutputPathError, match="no campaign output folder"):
        write_report(tmp_path)
    with pytest.raises(InvalidParameterError, match="exclude"):
        run_campaign(CAMPAIGNS / "beam_smoke.toml", tmp_path / "o", workers=2, scheduler="tcp://127.0.0.1:1")


def _start(cmd: list[str], log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(cmd, stdout=log.open("wb"), stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)  # the process group of this command (its nannies and workers)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


@pytest.fixture
def external_scheduler(tmp_path: Path) -> Iterator[str]:
    """``dask scheduler`` and one ``dask worker`` (1 process, 1 thread) on 127.0.0.1, started and stopped here."""
    file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]  # the `dask` command of this interpreter's installation
    local = ["--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0", "--no-dashboard"]  # every server on 127.0.0.1
    procs = [_start([*dask, "scheduler", "--port", "0", *local, "--scheduler-file", str(file)],
                    tmp_path / "scheduler.log")]
    try:
        deadline = time.monotonic() + 60
        while not file.is_file() and time.monotonic() < deadline and procs[0].poll() is None:
            time.sleep(0.2)
        assert file.is_file(), (tmp_path / "scheduler.log").read_text()
        address = json.loads(file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(_start([*dask, "worker", address, "--nworkers", "1", "--nthreads", "1", *local],
                            tmp_path / "worker.log"))
        yield address
    finally:
        for p in reversed(procs):
            _stop(p)


def test_campaign_runs_on_an_external_scheduler(tmp_path: Path, external_scheduler: str) -> None:
    from distributed import Client

    with Client(external_scheduler, timeout="30s") as client:
        client.wait_for_workers(1, timeout=60)
    spec = load_spec(write_spec(tmp_path, BASE + "[axes]\ncontact_stiffness = 1e4\n[[gain]]\nname = 'kz'\n"
                                "phase = 'insert'\ncomponents = [2]\nvalues = [0.002, 0.004]\n"))
    res = run_campaign(spec, tmp_path / "out", scheduler=external_scheduler, progress=False)
    assert (res.runs, res.finished, res.errors, res.workers, res.scheduler) == (2, 2, 0, 1, external_scheduler)
    rows = ResultStore(res.results).read().to_pylist()
    for r in rows:
        print(f"\nkz {r['kz']}: {r['reason']}; loop gain {r['loop_gain']:.3f}, contact {r['force_mean']:.2f} N "
              f"(rms {r['force_rms']:.3f} N) on {r['worker']}")
        assert r["contact_stiffness"] == 1e4 and r["loop_gain"] == pytest.approx(r["kz"] * 1e4 * 0.004, rel=1e-12)
        assert r["bound_stable"] is True and r["oscillating"] is False and r["worker"].split(":")[1] != str(os.getpid())
    assert sorted(r["kz"] for r in rows) == [0.002, 0.004]


def test_execute_turns_an_exception_into_an_error_row() -> None:
    p = load_spec(CAMPAIGNS / "beam_smoke.toml").runs()[0]

    def broken(_: RunParams) -> dict[str, Any]:
        raise ScenarioError("bad field", "x")

    row = execute(broken, p)
    assert row["status"] == "error" and row["error"] == "ScenarioError: bad field" and row["run_id"] == p.run_id
    assert row["resolver"] == "qp" and row["wall_time"] >= 0.0 and row["version_python"]


@pytest.mark.parametrize(("statement", "heavy"), [
    ("import qprate, qprate.campaigns, qprate.campaigns.cli",
     ("dask", "distributed", "pyarrow", "matplotlib", "mujoco")),
    ("import qprate.campaigns.spec, qprate.campaigns.run, qprate.campaigns.driver, qprate.campaigns.report",
     ("dask", "distributed", "pyarrow", "matplotlib")),
])
def test_imports_stay_light(statement: str, heavy: tuple[str, ...]) -> None:
    code = f"import sys; {statement}; print(' '.join(m for m in {heavy!r} if m in sys.modules))"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=False)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == []


def test_another_spec_in_the_same_out_is_refused_unless_forced(tmp_path: Path, cluster: Any) -> None:
    """A folder holding one spec's results is not mixed with another's: refused, or replaced with force."""
    from qprate.errors import OutputPathError

    out = tmp_path / "out"
    first = load_spec(write_spec(tmp_path, FAKE_SPEC))
    run_campaign(first, out, scheduler=cluster.scheduler_address, progress=False, report=False,
                 run_fn=FakeRun(tmp_path / "calls"))
    other_dir = tmp_path / "other"
    other_dir.mkdir()
    other = load_spec(write_spec(other_dir, FAKE_SPEC.replace("range = [0, 6]", "range = [10, 12]")))
    with pytest.raises(OutputPathError, match=r"another campaign.*--force"):
        run_campaign(other, out, scheduler=cluster.scheduler_address, progress=False, report=False,
                     run_fn=FakeRun(tmp_path / "calls2"))
    assert ResultStore(out / "results.parquet").row_count() == 6  # nothing of the first campaign lost
    res = run_campaign(other, out, scheduler=cluster.scheduler_address, progress=False, report=False,
                       run_fn=FakeRun(tmp_path / "calls2"), force=True)
    assert (res.skipped, res.finished) == (0, 2)
    assert sorted(r["seed"] for r in ResultStore(out / "results.parquet").read().to_pylist()) == [10, 11]


def test_a_gain_axis_needs_a_phase_with_gains(tmp_path: Path) -> None:
    """The shipped insertion's force phase chooses its gains from a margin: there are none to sweep."""
    path = write_spec(tmp_path, 'name = "c"\ntask = "beam_insertion"\n'
                                "[[gain]]\nname = 'g'\nphase = 'insert'\nvalues = [0.001]\n")
    with pytest.raises(ScenarioError, match="chooses its gains from a margin") as info:
        load_spec(path)
    assert info.value.field == "gain[0].phase"
    fma = write_spec(tmp_path, 'name = "c"\ntask = "beam_insertion"\n'
                               "[[gain]]\nname = 'g'\nphase = 'fma'\nvalues = [0.001]\n", "fma.toml")
    with pytest.raises(ScenarioError, match=r"\[fma\] margin") as info:  # [fma] margin: no FMA gains either
        load_spec(fma)
    assert info.value.field == "gain[0].phase"
    ok = write_spec(tmp_path, BASE + "[[gain]]\nname = 'g'\nphase = 'fma'\nvalues = [0.001]\n", "ok.toml")
    assert load_spec(ok).gains[0].phase == "fma"
