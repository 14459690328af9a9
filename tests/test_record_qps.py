"""``qprate run --record-qps``: every step's QP is stored, reloads, and replays to the logged rates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import qpsolvers

from qprate.cli import main
from qprate.resources import scenario_file
from qprate.sim import load
from qprate.solvers.problemset import load_problem_set


def test_record_qps_replays_to_the_logged_rates(tmp_path: Path) -> None:
    out = tmp_path / "run"
    code = main(["run", str(scenario_file("reach_panda")), "--out", str(out), "--duration", "0.4",
                 "--record-qps", "--no-progress"])
    assert code == 0
    log = load(out / "log.npz")
    problems = load_problem_set(out / "qps.npz")
    assert len(problems) == log.steps == 200
    worst = 0.0
    for k, problem in enumerate(problems):
        assert problem.metadata["scenario"] == "reach_panda" and problem.metadata["step"] == k
        assert problem.metadata["robot"] == "panda" and problem.metadata["dof"] == 7
        x = qpsolvers.solve_qp(problem.P, problem.q, lb=problem.lb, ub=problem.ub, solver="quadprog")
        worst = max(worst, float(np.max(np.abs(x - log["qdot_cmd"][k]))))
    print(f"replayed {len(problems)} recorded QPs: max |x - logged qdot| = {worst:.2e} rad/s")
    assert worst < 1e-6


def test_record_qps_needs_qp_mode(tmp_path: Path) -> None:
    code = main(["run", str(scenario_file("reach_puma")), "--out", str(tmp_path), "--record-qps",
                 "--no-progress"])
    assert code == 2
    assert not (tmp_path / "qps.npz").exists()
