"""The dual-arm beam insertion of the paper's example (section 4) in MuJoCo, end to end.

The task script ``qprate/data/tasks/beam_insertion.toml`` runs: (a) position controller with
a scripted operator lift, (b) vision on end A, (c) vision on end B, (d) vision on end A
again, (e) force insertion until the insertion force passes its threshold; FMA on both
arms throughout. The task is a cell task of :mod:`qprate.tasks` (read by
:func:`~qprate.tasks.load_beam_task`, run by :class:`~qprate.tasks.BeamInsertion` through the
phase machine) on the beam cell of :mod:`qprate.multiarm.beam_insertion`.

Perturbation: the beam's start pose (and the grasp with it) is moved by a translation
uniform in +-3 cm per World axis and roll, pitch, yaw uniform in +-5 deg about the beam
centre (:func:`~qprate.multiarm.beam_insertion.perturbed_start`, seeded). The default run
covers QP seeds 1, 2 and reference seed 1 (each about 15-30 s of wall time); the full set
(10 QP seeds, 3 reference seeds) is marked ``slow`` (``python -m pytest -m slow``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import qprate.multiarm
from qprate import tasks
from qprate.cli import main as cli_main
from qprate.errors import TaskScriptError
from qprate.multiarm import beam_insertion as bi
from qprate.sim import CameraIntrinsics
from qprate.sources.vision import MarkerDetector

PERTURBATION = (0.03, np.deg2rad(5.0))
DEFAULT_QP_SEEDS = (1, 2)
DEFAULT_REFERENCE_SEEDS = (1,)


def _seeds(n: int, default: tuple[int, ...]) -> list[object]:
    return [s if s in default else pytest.param(s, marks=pytest.mark.slow) for s in range(n)]


@pytest.fixture(scope="module")
def task() -> tasks.BeamTask:
    return tasks.load_beam_task()


def _check_success(report: tasks.InsertionReport, task: tasks.BeamTask) -> None:
    print("\n" + report.summary() + f"\nwall {report.wall_time:.1f} s")
    assert report.success, report.reason
    assert [p.name for p in report.phases] == [p.name for p in task.phases]
    assert all(p.success for p in report.phases)
    force = next(p for p in task.phases if p.kind == "force")
    assert np.all(report.end_heights < force.depth_tolerance) and np.all(report.end_heights > -1e-3)
    assert report.phases[-1].peak_insertion > force.threshold
    assert all(p.min_margin > 0.0 for p in report.phases)
    off = report.start.translation - task.start.translation
    assert np.all(np.abs(off) <= PERTURBATION[0] + 1e-12)
    # The vision phases saw their targets in every image.
    for p in report.phases:
        if p.kind == "vision":
            assert p.detections == p.images > 0


@pytest.mark.parametrize("seed", _seeds(10, DEFAULT_QP_SEEDS))
def test_insertion_succeeds_from_perturbed_starts_qp(task: tasks.BeamTask, seed: int) -> None:
    report = tasks.BeamInsertion(task, resolver="qp", seed=seed, perturbation=PERTURBATION).run()
    _check_success(report, task)


@pytest.mark.parametrize("seed", _seeds(3, DEFAULT_REFERENCE_SEEDS))
def test_insertion_succeeds_from_perturbed_starts_reference(task: tasks.BeamTask, seed: int) -> None:
    report = tasks.BeamInsertion(task, resolver="reference", seed=seed, perturbation=PERTURBATION).run()
    _check_success(report, task)


# ---------------------------------------------------------------------------- failures
def test_occluded_marker_fails_the_vision_phase_with_a_clear_reason(task: tasks.BeamTask) -> None:
    short = task.with_phase("vision_ends", timeout=1.0)
    report = tasks.BeamInsertion(short, seed=0, occlude=("a",)).run()
    print("\n" + report.summary())
    failed = report.failed_phase
    assert not report.success and failed is not None
    # Both cameras' images are counted: the right camera (node B) sees its markers, the left never.
    assert failed.name == "vision_ends" and 0 < failed.detections <= failed.images // 2
    assert "target never found" in failed.reason and "left_camera" in failed.reason and "marker id 1" in failed.reason
    assert "vision_ends" in report.reason and "target never found" in report.reason
    assert report.not_run == ["insert"]
    assert failed.duration == pytest.approx(1.0, abs=0.01)


def test_unreachable_force_threshold_fails_the_force_phase_within_its_timeout(task: tasks.BeamTask) -> None:
    quick = task.with_phase("insert", threshold=1000.0, timeout=1.0)
    quick = tasks.BeamTask(**{**quick.__dict__, "phases": tuple(p for p in quick.phases if p.kind != "vision")})
    report = tasks.BeamInsertion(quick, seed=0).run()
    print("\n" + report.summary())
    failed = report.failed_phase
    assert not report.success and failed is not None and failed.name == "insert"
    assert "force threshold never reached" in failed.reason and "1000.00 N" in failed.reason
    assert "insert" in report.reason
    assert failed.duration == pytest.approx(1.0, abs=0.01)


def test_task_script_errors_name_the_field(tmp_path: Path) -> None:
    text = bi.default_task_path().read_text()
    for label in bi.NODE_LABELS:  # the references are found relative to the task file
        name = f"beam_node_{label}_ref.png"
        (tmp_path / name).write_bytes((bi.tasks_dir() / name).read_bytes())
    cases = {
        "phase[1].gains": text.replace("gains = 5.0\nmax_linear = 0.08", "gains = [1.0, 2.0]\nmax_linear = 0.08", 1),
        "phase[2].kind": text.replace('kind = "force"', 'kind = "push"'),
        "phase[0].bogus": text.replace('kind = "position"', 'kind = "position"\nbogus = 1'),
        "start.beam_position": text.replace("beam_position = [0.40, 0.0, 0.37]", "beam_position = [0.4]"),
        "phase[1].arm": text.replace('arm = "both"', 'arm = "middle"'),
        "phase[1].reference[0]": text.replace('"beam_node_a_ref.png", ', '"missing.png", ', 1),
        "fma.differential": text.replace('differential = "model"', "differential = 1.5", 1),
        "phase[2].max_speed": text.replace("max_speed = 0.01", "max_speed = -0.01", 1),
        "phase[2].differential": text.replace('differential = "contact"\ndifferential_margin = 0.5',
                                              "differential = [0.5, -0.1, 0, 0, 0, 0]", 1),
    }
    for fld, body in cases.items():
        path = tmp_path / "bad.toml"
        path.write_text(body)
        with pytest.raises(TaskScriptError) as info:
            tasks.load_beam_task(path)
        print(f"{fld}: {info.value}")
        assert info.value.field == fld and fld in str(info.value)
    path.write_text(text.replace("[camera]", "[camera", 1))  # not TOML: the file and the line are named
    with pytest.raises(TaskScriptError) as info:
        tasks.load_beam_task(path)
    line = text.splitlines().index("[camera]") + 1
    assert info.value.field == "" and str(path) in str(info.value) and f"line {line}" in str(info.value)


def test_beam_task_names_stay_reachable_from_the_cell_package() -> None:
    """The task's names of the cell package are those of the task system (one implementation)."""
    pairs = {"BeamInsertion": "BeamInsertion", "BeamTask": "BeamTask", "ArmGoal": "ArmGoal",
             "InsertionReport": "InsertionReport", "PhaseReport": "PhaseReport", "load_task": "load_beam_task",
             "run_task": "run_beam_task"}
    for old, new in pairs.items():
        assert getattr(bi, old) is getattr(tasks, new), old
        assert getattr(qprate.multiarm, old) is getattr(tasks, new), old
    # Every phase kind of the cell task type has a handler of the one phase machine.
    assert set(tasks.CELL_PHASE_KINDS) == {"position", "separate", "vision", "force", "release", "grasp"}


# ---------------------------------------------------------------------------- assets
def test_stored_reference_images_match_a_fresh_render(task: tasks.BeamTask) -> None:
    """The stored views are what the generator renders (PnP poses agree; backends may differ in pixels)."""
    fresh = bi.render_references(*task.camera_size)
    intr = CameraIntrinsics.from_fovy(60.0, *task.camera_size)
    for label, mid, image in zip(bi.NODE_LABELS, bi.MARKER_IDS, fresh, strict=True):
        stored = bi.load_image(bi.tasks_dir() / f"beam_node_{label}_ref.png")
        det = MarkerDetector(bi.MARKER_LENGTH, marker_id=mid)
        a, b = det.estimate(stored, intr), det.estimate(image, intr)
        assert a is not None and b is not None
        err = a.lens_T_target.actInv(b.lens_T_target)
        angle = np.rad2deg(np.linalg.norm(pin.log3(err.rotation)))
        print(f"node {label}: marker at {np.linalg.norm(a.lens_T_target.translation):.3f} m; stored vs fresh "
              f"{np.linalg.norm(err.translation) * 1e3:.3f} mm {angle:.3f} deg")
        assert np.linalg.norm(err.translation) < 5e-4
        assert np.linalg.norm(pin.log3(err.rotation)) < np.deg2rad(0.2)


# ---------------------------------------------------------------------------- the main-job command
def test_qprate_demo_writes_summary_figures_and_video(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    rc = cli_main(["demo", "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    for name in ("approach", "vision_ends", "insert", "success"):
        assert name in printed
    summary = (out / "summary.txt").read_text()
    assert "success: both ends inserted" in summary
    for fig in ("beam_pose.png", "beam_vision.png", "beam_forces.png", "beam_margins.png"):
        assert (out / fig).stat().st_size > 10_000
    gif = out / "beam_insertion.gif"
    assert gif.read_bytes()[:6] == b"GIF89a" and gif.stat().st_size > 50_000
    assert (out / "beam_log.npz").is_file()
