"""The beam insertion variant whose approach drives a joint onto its limit: the resolver modes differ.

The shipped task script ``qprate/data/tasks/beam_insertion_near_limits.toml`` starts the beam
low and close to the robots and has the operator pull it back and down at the start of the
approach, folding both arms' joint 4 onto its lower limit (-176 deg). In QP mode the task
succeeds and no commanded joint angle ever passes its limit (the joint is held on its bound, 1 deg
inside the limit, the task's ``[limits] margin_deg``), nor does the plant's;
in reference mode the resolver commands joint 4 past the limit during the approach
(:meth:`~qprate.tasks.cell_report.InsertionReport.joint_limit`). Both runs go through
:func:`qprate.demo.run_beam_both_modes` (about 10 s of wall time each, without video), the
function behind ``qprate demo --both-modes``.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from qprate import demo
from qprate.cli import main as cli_main
from qprate.errors import TaskScriptError
from qprate.resources import task_file
from qprate.tasks import InsertionReport
from qprate.tasks.cell_script import load_beam_task, parse_beam_task
from qprate.toml_loader import read_toml

TASK = "beam_insertion_near_limits"


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, InsertionReport]]:
    out = tmp_path_factory.mktemp("near_limits")
    reports = demo.run_beam_both_modes(out, task=task_file(TASK), video=False, echo=False)
    for mode, report in reports.items():
        print(f"\n{mode}:\n{report.summary()}")
    return out, reports


def _commanded_margins(report: InsertionReport) -> np.ndarray:
    """``(N, 14)`` signed limit margins of the logged commanded angles [rad]."""
    assert report.log is not None
    q = report.log.view("q_cmd")
    return np.minimum(q - report.q_min, report.q_max - q)


def test_qp_mode_succeeds_with_every_commanded_angle_within_its_limits(runs) -> None:
    _, reports = runs
    qp = reports["qp"]
    assert qp.success, qp.reason
    assert [p.name for p in qp.phases] == ["approach", "vision_ends", "insert"]
    margins = _commanded_margins(qp)
    assert margins.min() >= 0.0
    lim = qp.joint_limit("commanded")
    assert not lim.exceeded and lim.excursion == 0.0
    assert lim.margin == margins.min()
    # The joint does reach its bound, the model's limit narrowed by the task's [limits] margin_deg
    # (1 deg): the QP holds it there (to 0.01 deg), and the plant's joint, which overshoots its
    # reference when the command stops at the bound, stays inside the model's limit.
    task = load_beam_task(task_file(TASK))
    assert task.joint_limit_margin == pytest.approx(np.deg2rad(1.0), abs=1e-15)
    assert lim.joint in ("left_joint4", "right_joint4") and lim.side == "lower"
    assert abs(lim.margin - task.joint_limit_margin) < np.deg2rad(0.01) and lim.phase == "approach"
    assert lim.limit == pytest.approx(np.deg2rad(-176.00117551), abs=1e-9)  # the model's own limit
    plant = qp.joint_limit("plant")
    assert not plant.exceeded and 0.0 < plant.margin < task.joint_limit_margin


def test_reference_mode_commands_joint_4_past_its_lower_limit_in_the_approach(runs) -> None:
    _, reports = runs
    ref = reports["reference"]
    lim = ref.joint_limit("commanded")
    margins = _commanded_margins(ref)
    assert lim.exceeded and lim.margin == margins.min() < -np.deg2rad(2.0)
    assert lim.excursion == -lim.margin
    assert lim.joint in ("left_joint4", "right_joint4") and lim.side == "lower" and lim.phase == "approach"
    # Both arms' joint 4 go past it; no other joint does.
    past = np.flatnonzero(margins.min(axis=0) < 0.0)
    assert [ref.joint_names[j] for j in past] == ["left_joint4", "right_joint4"]
    # Every step past the limit is in the approach (phase 0).
    assert ref.log is not None
    assert np.all(ref.log.view("phase")[margins.min(axis=1) < 0.0] == 0)


def test_side_by_side_summary_and_files(runs) -> None:
    out, reports = runs
    text = (out / demo.BEAM_COMPARISON).read_text()
    assert text.strip() == demo.compare_modes(reports)
    lim = reports["reference"].joint_limit("commanded")
    assert f"drove {lim.joint} {np.rad2deg(lim.excursion):.2f} deg past its lower limit in phase approach" in text
    assert "qp: succeeded; kept every commanded joint angle within its limits" in text
    for mode in demo.BOTH_MODES:
        for name in demo.beam_outputs(video=False):
            assert (out / mode / name).is_file(), (mode, name)
        assert "joint limits (commanded):" in (out / mode / demo.BEAM_SUMMARY).read_text()


def test_both_modes_does_not_go_with_resolver(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli_main(["demo", "--task", TASK, "--both-modes", "--resolver", "qp", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("qprate demo: error: --both-modes") and "--resolver" in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("limits", "words"), [
    ({"margin_deg": -0.5}, ">= 0"),
    ({"margin_deg": 20.0}, "10"),
    ({"margin_deg": "one"}, "number"),
    ({"margin": 1.0}, "unknown"),
])
def test_bad_limit_margins_name_the_field(limits: dict[str, object], words: str) -> None:
    data = copy.deepcopy(read_toml(task_file(TASK), TaskScriptError, "task script"))
    data["limits"] = limits
    with pytest.raises(TaskScriptError) as info:
        parse_beam_task(data, base_dir=task_file(TASK).parent)
    print(info.value)
    assert info.value.field.startswith("limits.") and words in str(info.value)


def test_limit_margin_defaults_to_none() -> None:
    data = copy.deepcopy(read_toml(task_file(TASK), TaskScriptError, "task script"))
    del data["limits"]
    assert parse_beam_task(data, base_dir=task_file(TASK).parent).joint_limit_margin == 0.0
    assert load_beam_task(task_file("beam_insertion")).joint_limit_margin == 0.0
