"""Every registered QP backend on the shipped problem sets, infeasibility, and the problem-set format.

Reference solutions are the ones stored in the sets (quadprog, cross-checked with daqp
when the sets were generated); one test re-derives them on a sample.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import osqp
import pytest
import qpsolvers
import scipy.sparse as sp

from qprate import QprateError, SolverUnavailableError
from qprate.errors import ProblemSetFormatError
from qprate.resources import qpsets_dir
from qprate.solvers import (
    OSQPNative,
    ProblemSetWriter,
    QPBackend,
    QPProblem,
    SolverStatus,
    available_backends,
    iter_problem_set,
    load_problem_set,
    make_backend,
    verify,
)
from qprate.solvers.casadi_conic import EXCLUDED_PLUGINS, WORKING_PLUGINS
from qprate.solvers.osqp_native import constraint_rows

ROOT = Path(__file__).resolve().parents[1]
SETS_DIR = qpsets_dir()
SETS = ("teleop_panda", "singular_puma", "dual_panda_chain")
BACKENDS = available_backends()
ACCURACY = 1e-6
SAMPLE = 20


@pytest.fixture(scope="module")
def shipped() -> dict[str, list[QPProblem]]:
    return {s: load_problem_set(SETS_DIR / f"{s}.npz") for s in SETS}


def sample(problems: list[QPProblem], k: int = SAMPLE) -> list[QPProblem]:
    """``k`` problems spread over the set, in order, plus a run of consecutive steps."""
    idx = sorted(set(np.linspace(0, len(problems) - 1, k // 2).astype(int)) | set(range(100, 100 + k // 2)))
    return [problems[i] for i in idx]


# ---------------------------------------------------------------------------
# Registry.
# ---------------------------------------------------------------------------


def test_registry_lists_working_backends() -> None:
    expected_native = {"proxqp_dense", "proxqp_sparse", "osqp"}
    assert expected_native <= set(BACKENDS)
    assert {f"casadi:{p}" for p in ("qpoases", "osqp", "daqp")} <= set(BACKENDS)
    assert {f"qpsolvers:{s}" for s in qpsolvers.available_solvers} <= set(BACKENDS)
    assert not any(b.split(":", 1)[1] in EXCLUDED_PLUGINS for b in BACKENDS if b.startswith("casadi:"))
    assert set(WORKING_PLUGINS).isdisjoint(EXCLUDED_PLUGINS)
    assert available_backends() is BACKENDS  # cached
    for name in BACKENDS:
        backend = make_backend(name)
        assert isinstance(backend, QPBackend)
        assert backend.name == name


@pytest.mark.parametrize("name", ["nope", "qpsolvers:nope", "casadi:nope", "casadi:hpipm", "osqp:extra"])
def test_make_backend_unavailable(name: str) -> None:
    with pytest.raises(SolverUnavailableError) as info:
        make_backend(name)
    msg = str(info.value)
    assert name.split(":")[-1] in msg
    assert "available here" in msg or "pip install" in msg
    assert isinstance(info.value, ImportError) and isinstance(info.value, QprateError)
    if name == "casadi:hpipm":
        assert "segfault" in msg


# ---------------------------------------------------------------------------
# Accuracy on the shipped sets.
# ---------------------------------------------------------------------------


def test_stored_reference_is_exact(shipped: dict[str, list[QPProblem]]) -> None:
    for problems in shipped.values():
        for p in problems[::60]:
            x = qpsolvers.solve_qp(**p.as_dict(), solver="daqp", primal_tol=1e-12)
            assert x is not None
            assert np.max(np.abs(x - p.metadata["x_ref"])) <= 1e-9


@pytest.mark.parametrize("set_name", SETS)
@pytest.mark.parametrize("name", BACKENDS)
def test_backend_matches_reference_on_shipped_set(name: str, set_name: str,
                                                  shipped: dict[str, list[QPProblem]]) -> None:
    problems = sample(shipped[set_name])
    backend = make_backend(name)
    for mode in ("warm", "cold"):
        backend.reset()
        for p in problems if mode == "warm" else problems[:5]:
            if mode == "cold":
                backend.reset()
            sol = backend.solve(p)
            assert sol.status is SolverStatus.SOLVED, (mode, p.metadata["step"], sol.message)
            verdict = verify(p, sol)
            assert verdict.ok, (mode, p.metadata["step"], verdict.reason)
            err = float(np.max(np.abs(sol.x - p.metadata["x_ref"])))
            assert err <= ACCURACY, (mode, p.metadata["step"], err)
            assert sol.backend == name
            assert sol.solve_time > 0.0


def test_osqp_default_tolerance_is_not_enough(shipped: dict[str, list[QPProblem]]) -> None:
    """Plain OSQP at its defaults is far off; the backend's settings and checks fix it."""
    errs = []
    for p in shipped["teleop_panda"][:60]:
        c_mat, lo, hi = constraint_rows(p, box_rows=True)
        solver = osqp.OSQP()
        solver.setup(P=sp.csc_matrix(np.triu(p.P)), q=p.q, A=sp.csc_matrix(c_mat), l=lo, u=hi, verbose=False)
        res = solver.solve()
        errs.append(np.max(np.abs(res.x - p.metadata["x_ref"])))
    assert np.mean(np.array(errs) > 1e-3) > 0.5
    backend = OSQPNative()
    assert all(np.max(np.abs(backend.solve(p).x - p.metadata["x_ref"])) <= ACCURACY
               for p in shipped["teleop_panda"][:60])


# ---------------------------------------------------------------------------
# Infeasible problems are never accepted.
# ---------------------------------------------------------------------------


def infeasible(kind: str) -> QPProblem:
    n = 4
    P, q = np.eye(n) + 0.1 * np.ones((n, n)), np.array([1.0, -0.5, 0.2, 0.0])
    lb, ub = -5.0 * np.ones(n), 5.0 * np.ones(n)
    if kind == "box":
        lb[2], ub[2] = 1.0, 0.5
        return QPProblem(P, q, lb=lb, ub=ub)
    if kind == "inequalities":  # x0 <= -1 and x0 >= 1, inside a feasible box
        G = np.zeros((2, n))
        G[0, 0], G[1, 0] = 1.0, -1.0
        return QPProblem(P, q, G=G, h=np.array([-1.0, -1.0]), lb=lb, ub=ub)
    A = np.zeros((2, n))  # x0 + x1 = 1 and x0 + x1 = 2
    A[:, :2] = 1.0
    return QPProblem(P, q, A=A, b=np.array([1.0, 2.0]), lb=lb, ub=ub)


@pytest.mark.parametrize("kind", ["box", "inequalities", "equalities"])
@pytest.mark.parametrize("name", BACKENDS)
def test_infeasible_never_accepted(name: str, kind: str) -> None:
    backend = make_backend(name)
    feasible = QPProblem(np.eye(4), np.array([-2.0, 2.0, -0.1, 0.0]), lb=-np.ones(4), ub=np.ones(4))
    backend.solve(feasible)  # so warm-starting backends hold state
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = backend.solve(infeasible(kind))
    assert not (sol.status.ok and verify(infeasible(kind), sol).ok), (sol.status, sol.x)
    after = backend.solve(feasible)  # the backend recovers
    assert after.status.ok and np.allclose(after.x, [1.0, -1.0, 0.1, 0.0], atol=1e-7)


# ---------------------------------------------------------------------------
# The problem-set format.
# ---------------------------------------------------------------------------


def _problems(rng: np.random.Generator) -> list[tuple[QPProblem, dict]]:
    out = []
    for i, kind in enumerate(["box", "box+ineq", "box+eq", "all", "none"]):
        n = 3 + i
        m = rng.normal(size=(n, n))
        P, q = m @ m.T + np.eye(n), rng.normal(size=n)
        G = h = A = b = lb = ub = None
        if kind in ("box", "box+ineq", "box+eq", "all"):
            lb, ub = -rng.uniform(0.1, 1, n), rng.uniform(0.1, 1, n)
            ub[0] = np.inf
        if kind in ("box+ineq", "all"):
            G, h = rng.normal(size=(2, n)), rng.uniform(1, 2, 2)
        if kind in ("box+eq", "all"):
            A, b = rng.normal(size=(1, n)), np.zeros(1)
        meta = {"scenario": f"s{i}", "step": i, "robot": "r", "dof": n, "active_bounds": i % 2,
                "sigma_min": 0.5 * i, "note": [1, "two"], "x_ref": rng.normal(size=n)}
        if i == 2:
            del meta["x_ref"]
        out.append((QPProblem(P, q, G, h, A, b, lb, ub), meta))
    return out


def test_problem_set_round_trip(tmp_path: Path, rng: np.random.Generator) -> None:
    items = _problems(rng)
    writer = ProblemSetWriter(tmp_path / "set", {"seed": 3})
    for p, meta in items:
        writer.append(p, meta)
    assert len(writer) == len(items)
    path = writer.save()
    assert path.suffix == ".npz"
    loaded = load_problem_set(path)
    assert len(loaded) == len(items)
    for (p, meta), got in zip(items, loaded, strict=True):
        for key, value in p.as_dict().items():
            other = getattr(got, key)
            if value is None:
                assert other is None, key
            else:
                assert other.dtype == np.float64 and np.array_equal(value, other), key
        assert set(got.metadata) == set(meta)
        for key, value in meta.items():
            if isinstance(value, np.ndarray):
                assert np.array_equal(got.metadata[key], value)
            else:
                assert got.metadata[key] == value
    # a folder of sets is read in file-name order
    second = ProblemSetWriter(tmp_path / "z_more.npz")
    second.append(*items[0])
    second.save()
    assert len(list(iter_problem_set(tmp_path))) == len(items) + 1


def test_writer_requires_metadata(tmp_path: Path) -> None:
    writer = ProblemSetWriter(tmp_path / "x.npz")
    p = QPProblem(np.eye(2), np.zeros(2))
    with pytest.raises(ProblemSetFormatError, match="scenario"):
        writer.append(p, {"step": 0, "robot": "r", "dof": 2, "active_bounds": 0})
    with pytest.raises(ProblemSetFormatError, match="step"):
        writer.append(p, {"scenario": "s", "step": "zero", "robot": "r", "dof": 2, "active_bounds": 0})
    with pytest.raises(ProblemSetFormatError, match="JSON"):
        writer.append(p, {"scenario": "s", "step": 0, "robot": "r", "dof": 2, "active_bounds": 0, "f": object()})


def _valid_arrays(tmp_path: Path, rng: np.random.Generator) -> dict[str, np.ndarray]:
    writer = ProblemSetWriter(tmp_path / "ok.npz")
    for p, meta in _problems(rng)[:2]:
        writer.append(p, meta)
    with np.load(writer.save()) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.parametrize("case", ["not_npz", "missing", "empty_folder", "no_header", "wrong_format",
                                  "truncated_values", "count_mismatch", "bad_shape"])
def test_malformed_problem_set_raises(case: str, tmp_path: Path, rng: np.random.Generator) -> None:
    arrays = _valid_arrays(tmp_path, rng)
    target = tmp_path / "bad.npz"
    if case == "not_npz":
        target.write_text("not an archive")
    elif case == "missing":
        target = tmp_path / "absent.npz"
    elif case == "empty_folder":
        target = tmp_path / "empty"
        target.mkdir()
    else:
        if case == "no_header":
            del arrays["format"]
        elif case == "wrong_format":
            arrays["format"] = np.array("something.else")
        elif case == "truncated_values":
            arrays["P"] = arrays["P"][:-1]
        elif case == "count_mismatch":
            arrays["count"] = np.array(3)
        elif case == "bad_shape":
            arrays["q.shape"] = arrays["q.shape"] + 1
        np.savez(target, **arrays)
    with pytest.raises(ProblemSetFormatError) as info:
        load_problem_set(target)
    assert isinstance(info.value, QprateError) and isinstance(info.value, ValueError)


def test_shipped_sets_are_as_documented(shipped: dict[str, list[QPProblem]]) -> None:
    total = sum((SETS_DIR / f"{s}.npz").stat().st_size for s in SETS)
    assert total < 5e6
    for name, problems in shipped.items():
        assert len(problems) >= 200
        for p in problems:
            assert p.metadata["scenario"] == name
            assert p.P.dtype == np.float64
    active = [p.metadata["active_bounds"] > 0 for p in shipped["teleop_panda"]]
    assert np.mean(active) > 0.5
    assert all(p.metadata["dof"] == 7 for p in shipped["teleop_panda"])
    assert min(p.metadata["sigma_min"] for p in shipped["singular_puma"]) < 1e-3
    chain = shipped["dual_panda_chain"]
    assert all(p.n == 14 and p.n_eq == 6 and p.metadata["robot"] == "dual_panda" for p in chain)
    assert all(np.max(np.abs(p.A @ p.metadata["x_ref"])) < 1e-9 for p in chain)


# ---------------------------------------------------------------------------
# The study's report generator and the qpbenchmark adapter.
# ---------------------------------------------------------------------------


def test_report_generator_quick(tmp_path: Path) -> None:
    out = tmp_path / "report"
    proc = subprocess.run([sys.executable, str(ROOT / "studies" / "solvers" / "run.py"), "--quick", "--out", str(out)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = (out / "REPORT.md").read_text()
    for backend in BACKENDS:
        assert f"`{backend}`" in report
    for heading in ("## Environment", "## Settings", "shifted geometric mean", "## Success rate", "## Accuracy",
                    "## Known issues"):
        assert heading in report
    assert (out / "runtime_distribution.png").stat().st_size > 0
    assert (out / "accuracy_vs_time.png").stat().st_size > 0


def test_qpbenchmark_adapter() -> None:
    from qprate.solvers.qpbenchmark_adapter import QprateTestSet  # qpbenchmark is in the test extra

    test_set = QprateTestSet(SETS_DIR / "singular_puma.npz")
    problems = list(test_set)
    assert len(problems) == 300 and problems[0].name == "singular_puma_00000"
    assert np.array_equal(problems[5].P, load_problem_set(SETS_DIR / "singular_puma.npz")[5].P)
    assert "singular_puma" in test_set.title
