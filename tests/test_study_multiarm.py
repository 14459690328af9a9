"""The multi-arm study runs end to end (``--quick``) and really measures the modes."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "studies" / "multiarm" / "run.py"
PNGS = ("divergence.png", "tracking.png", "margins.png", "squeeze.png")
TABLES = ("MRF tracking and grasp consistency", "Joint-limit margins", "Solve time per step and fallbacks")


def _load_study():
    spec = importlib.util.spec_from_file_location("study_multiarm", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file executes
    spec.loader.exec_module(module)
    return module


def _rows(section: str) -> dict[tuple[str, str], list[str]]:
    """``(scenario, mode) -> cells`` of the Markdown table in a report section."""
    out = {}
    for line in section.splitlines():
        if line.startswith("| ") and "---" not in line:
            cells = [c.strip() for c in line.split("|")[1:-1]]
            out[(cells[0], cells[1])] = cells
    return out


def test_quick_study_writes_report_and_plots(tmp_path: Path) -> None:
    study = _load_study()
    report = study.main(["--quick", "--out", str(tmp_path)])
    assert report == tmp_path / "REPORT.md"
    text = report.read_text()
    for png in PNGS:
        path = tmp_path / png
        assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    assert "## Findings" in text and "## Environment" in text and "## Method" in text
    sections = {sec.split("\n", 1)[0]: sec for sec in text.split("\n## ")}
    for title in TABLES:
        rows = _rows(sections[title])
        for scenario in study.SCENARIOS:
            for mode in study.MODES[scenario]:
                assert (scenario, mode) in rows, (title, scenario, mode)
    squeeze = _rows(sections["Internal (squeeze) force in the plant"])
    assert {m for s, m in squeeze if s == "beam_plant"} == set(study.MODES["beam_plant"])

    # The study measures: with the right arm held at a joint limit the distributed QP lets the chain
    # diverge by more than 10 mm, the coupled QP keeps it below 1 mm and its equalities at rounding level.
    results = json.loads((tmp_path / "metrics.json").read_text())["results"]
    limit = results["dual_limit"]
    assert limit["distributed_qp"]["divergence_pos_final_mm"] > 10.0
    assert limit["coupled"]["divergence_pos_max_mm"] < 1.0
    assert limit["coupled"]["mismatch_max"] < 1e-9
    assert limit["coupled"]["active_steps"] > 0
    assert limit["distributed_reference"]["margin_min_rad"][1] < 0.0  # ignores the position limit
    row = _rows(sections["MRF tracking and grasp consistency"])[("dual_limit", "distributed_qp")]
    assert float(row[8]) == float(f"{limit['distributed_qp']['divergence_pos_final_mm']:.3g}")
