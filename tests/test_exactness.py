"""Exactness of the per-step QP at and near singularities (``docs/qp.md``).

Every QP path (the default compiled step, each named backend that is installed, the compiled
coupled cell) is held within 1e-6 of an exact solve of the documented QP, built here from the
arm's Jacobian with :func:`qprate.qp.spec.rate_qp` (exact projector ``N = I - V_k^T V_k``):
the UR5 of example-robot-data with its wrist-2 angle at 0, 1e-12, 1e-10 and 1e-8 rad, runs
pinned at a position limit at that singularity, and Panda and Baxter arms with objectives and
non-unit weights. The textbook projector ``I - pinv(J) J`` is shown to miss the criterion. Both
sides of the statement of when the QP equals the reference mode are checked. The measured
figures are printed (``pytest -s``).
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate import Arm, Path, QPResolver, RateController
from qprate.limits import JointBounds
from qprate.multiarm import Cell, CoupledCellController
from qprate.objectives import JointLimitDistance, Manipulability, combined_gradient
from qprate.qp import spec
from qprate.resolvers import ReferenceResolver
from qprate.solvers import QPProblem, available_backends
from tests.oracle import erd_file, exact_solve

TOL = 1e-6  # every QP path against the exact solution of the documented QP
EQUAL_TOL = 1e-9  # QP against the reference mode where docs/qp.md says they are equal
THRESHOLD = 0.04
MU = 1e-2
NAMED = ("proxqp_dense", "proxqp_sparse", "osqp", "qpsolvers:quadprog", "qpsolvers:daqp", "casadi:qpoases")
BACKENDS = tuple(b for b in NAMED if b in available_backends())
#: the UR5 configuration of docs/qp.md, wrist-2 angle (index 4) set per case
UR5_Q = np.array([0.3, -1.2, 1.5, -0.4, 0.0, 0.7])
WRIST2 = (0.0, 1e-12, 1e-10, 1e-8)


# ---------------------------------------------------------------------------- models
def ur5(shift: float = 0.0, base: str = "base_link") -> Arm:
    """The example-robot-data UR5 (base moved by ``shift`` along World y)."""
    model = qprate.load_model(erd_file("ur_description/urdf/ur5_robot.urdf"))
    if shift:
        model.jointPlacements[1] = pin.SE3(np.eye(3), np.array([0.0, shift, 0.0])) * model.jointPlacements[1]
    return Arm(model, base, "wrist_3_link", name=f"ur5{'' if not shift else '_b'}")


@functools.cache
def baxter_model() -> pin.Model:
    return qprate.load_model(erd_file("baxter_description/urdf/baxter.urdf"))


def baxter() -> Arm:
    """Baxter's right arm (7 joints) from its mount to its wrist."""
    return Arm(baxter_model(), "right_arm_mount", "right_wrist", name="baxter_right")


# ---------------------------------------------------------------------------- the exact oracle
def documented_qp(arm: Arm, xdot: np.ndarray, coords: str, q: np.ndarray, dt: float, *, weights: np.ndarray,
                  rho: float, objectives: tuple = (), a_max: np.ndarray | None = None,
                  qdot_prev: np.ndarray | None = None) -> tuple[QPProblem, spec.TaskAnalysis]:
    """The QP of docs/qp.md from the arm's Jacobian (arm updated at ``q``), with the exact projector."""
    jac = arm.jacobian(coords)
    target = arm.mrf_twist_to_wrist(xdot, coords, coords)
    lb, ub, _ = JointBounds(arm.q_min, arm.q_max, arm.v_max, a_max).box(q, dt, qdot_prev)
    z = combined_gradient(objectives, arm) if objectives else None
    return spec.rate_qp(jac, target, lb, ub, z, weights=weights, rho=rho, mu=MU, threshold=THRESHOLD)


def textbook_qp(arm: Arm, xdot: np.ndarray, coords: str, q: np.ndarray, dt: float, z: np.ndarray) -> QPProblem:
    """The same QP (unit weights, rho = 0) with the textbook projector ``N = I - pinv(J) J``."""
    jac = arm.jacobian(coords)
    target = arm.mrf_twist_to_wrist(xdot, coords, coords)
    lb, ub, _ = JointBounds(arm.q_min, arm.q_max, arm.v_max).box(q, dt)
    info = spec.analyse(jac, THRESHOLD)
    n = jac.shape[1]
    null = np.eye(n) - np.linalg.pinv(jac) @ jac
    rng = np.eye(n) - null
    hess = jac.T @ jac + info.damping * rng.T @ rng + MU * null.T @ null
    grad = -jac.T @ target - MU * null.T @ null @ z
    return QPProblem(0.5 * (hess + hess.T), grad, lb=lb, ub=ub)


def active(problem: QPProblem, x: np.ndarray) -> bool:
    assert problem.lb is not None and problem.ub is not None
    tol = 1e-9 * np.maximum(1.0, np.abs(problem.lb))
    return bool(np.any(x <= problem.lb + tol) or np.any(x >= problem.ub - tol))


def err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(np.asarray(a) - b)))


PATHS = ("compiled", *BACKENDS)


def resolver_for(path: str, **kw: object) -> QPResolver:
    return QPResolver(**kw) if path == "compiled" else QPResolver(backend=path, **kw)  # type: ignore[arg-type]


def ur5_cell(q: np.ndarray) -> Cell:
    """Two UR5s 0.6 m apart, both at ``q``, holding a payload midway between the wrists."""
    a, b = ur5(), ur5(0.6, base="world")
    cell = Cell([a, b])
    cell.update([q, q])
    cell.grasp(pin.SE3(np.eye(3), 0.5 * (a.world_T_wrist.translation + b.world_T_wrist.translation)))
    return cell


def cell_qp(cell: Cell, xdot: np.ndarray, qs: list[np.ndarray], dt: float) -> QPProblem:
    """The coupled cell's documented QP: per-arm blocks and the closed-chain rows (arms updated)."""
    blocks = [documented_qp(arm, xdot, "world", q, dt, weights=np.ones(6), rho=0.0)[0]
              for arm, q in zip(cell.arms, qs, strict=True)]
    jm = [spec.mrf_shift(a.world_T_wrist.rotation @ a.wrist_T_mrf.translation) @ a.jacobian("world")
          for a in cell.arms]
    return spec.stacked_qp(blocks, spec.closed_chain_rows(jm))


# ---------------------------------------------------------------------------- UR5 at the wrist singularity
UR5_TWISTS = (np.array([0.05, -0.02, 0.03, 0.2, -0.1, 0.3]), np.array([0.0, 0.0, 0.0, 0.0, 0.5, 0.0]),
              np.array([-0.3, 0.2, -0.1, 1.0, 0.8, -0.6]), np.array([0.5, -0.3, 0.4, 3.0, 2.5, -2.0]))


@pytest.mark.parametrize("wrist2", WRIST2)
def test_ur5_wrist_singularity_every_path_is_exact(wrist2: float) -> None:
    arm, ref = ur5(), ur5()
    q = ur5_q(wrist2)
    ref.update(q)
    info = spec.analyse(ref.jacobian("world"), THRESHOLD)
    assert info.singular and info.sigma_min < 1e-7
    worst = dict.fromkeys(PATHS, 0.0)
    n_active = 0
    for dt in (0.01, 1e-3):
        for x in UR5_TWISTS:
            for coords in ("world", "wrist"):
                problem, _ = documented_qp(ref, x, coords, q, dt, weights=np.ones(6), rho=0.0)
                want = exact_solve(problem)
                n_active += active(problem, want)
                for path in PATHS:
                    ctl = RateController(arm, resolver_for(path), dt, q)
                    r = ctl.step(x, coords)
                    assert r.solution.path is Path.QP, (path, r.solution.failure)
                    assert path != "compiled" or ctl.engine.last_code == 0  # served by the kernel
                    worst[path] = max(worst[path], err(r.qdot, want))
    figures = ", ".join(f"{k} {v:.1e}" for k, v in worst.items())
    print(f"UR5 wrist-2 = {wrist2:g} rad (sigma_min {info.sigma_min:.1e}): max |qdot - exact| per path: {figures}; "
          f"{n_active} of 16 cases with a bound active")
    assert max(worst.values()) <= TOL, worst
    assert n_active > 0


def ur5_q(wrist2: float) -> np.ndarray:
    """The configuration of docs/qp.md with the wrist-2 angle ``wrist2`` [rad]."""
    q = UR5_Q.copy()
    q[4] = wrist2
    return q


@pytest.mark.parametrize("wrist2", WRIST2)
def test_ur5_wrist_singularity_coupled_cell_is_exact(wrist2: float) -> None:
    q = ur5_q(wrist2)
    cell = ur5_cell(q)
    ctl = CoupledCellController(cell, 0.01, [q, q])
    worst_x = worst_eq = 0.0
    for k in range(12):
        x = UR5_TWISTS[k % 3] * (0.2 if k < 6 else 1.0)
        qs = ctl.q_cmd
        ctl.update()
        plan = ctl.solve(x, "world")
        assert plan.method == "coupled"
        problem = cell_qp(cell, x, qs, 0.01)
        want = exact_solve(problem)
        got = np.concatenate(plan.qdot)
        worst_x = max(worst_x, err(got, want))
        assert problem.A is not None
        worst_eq = max(worst_eq, float(np.max(np.abs(problem.A @ got))))
        ctl.commit()
    print(f"UR5 coupled cell, wrist-2 = {wrist2:g} rad: max |qdot - exact| {worst_x:.1e}, "
          f"max closed-chain residual {worst_eq:.1e}")
    assert worst_x <= TOL
    assert worst_eq <= TOL


def test_ur5_pinned_at_position_limit_at_singularity() -> None:
    """Wrist 3 at its -2 pi limit, wrist singular, commanded further: every path stays exact, step by step."""
    probe = ur5()
    q0 = ur5_q(0.0)
    q0[5] = probe.q_min[5]
    probe.update(q0)
    push = probe.jacobian("world") @ np.array([0.0, 0.0, 0.0, 0.0, 0.0, -0.8])  # joint 6 further down
    dt = 0.01
    worst = dict.fromkeys((*PATHS, "coupled cell"), 0.0)
    pinned = dict.fromkeys(worst, 0)
    for path in PATHS:
        arm, ref = ur5(), ur5()
        ctl = RateController(arm, resolver_for(path), dt, q0)
        for _ in range(25):
            q = ctl.q_cmd
            r = ctl.step(push, "world")
            ref.update(q)
            problem, info = documented_qp(ref, push, "world", q, dt, weights=np.ones(6), rho=0.0)
            assert info.singular
            want = exact_solve(problem)
            worst[path] = max(worst[path], err(r.qdot, want))
            pinned[path] += bool(want[5] <= problem.lb[5] + 1e-12)
            assert np.all(r.q_cmd >= arm.q_min) and np.all(r.q_cmd <= arm.q_max)
            assert r.q_cmd[5] == arm.q_min[5]
        assert ctl.q_cmd[5] == arm.q_min[5]
    cell = ur5_cell(q0)
    ctl_c = CoupledCellController(cell, dt, [q0, q0])
    for _ in range(25):
        qs = ctl_c.q_cmd
        ctl_c.update()
        plan = ctl_c.solve(push, "world")
        problem = cell_qp(cell, push, qs, dt)
        want = exact_solve(problem)
        got = np.concatenate(plan.qdot)
        worst["coupled cell"] = max(worst["coupled cell"], err(got, want))
        assert problem.lb is not None
        pinned["coupled cell"] += bool(want[5] <= problem.lb[5] + 1e-12 and want[11] <= problem.lb[11] + 1e-12)
        res = ctl_c.commit()
        assert res.q_cmd[0][5] == cell.arms[0].q_min[5] and res.q_cmd[1][5] == cell.arms[1].q_min[5]
    figures = ", ".join(f"{k} {v:.1e} ({pinned[k]} steps with the wrist-3 bound active)" for k, v in worst.items())
    print(f"UR5 pinned at the wrist-3 limit, wrist singular: max |qdot - exact| per path: {figures}")
    assert max(worst.values()) <= TOL, worst
    assert min(pinned.values()) >= 5


def test_textbook_projector_would_fail_the_criterion() -> None:
    """At wrist-2 = 1e-12 rad, ``I - pinv(J) J`` moves the QP's solution by more than the 1e-6 criterion."""
    arm = ur5()
    q = ur5_q(1e-12)
    arm.update(q)
    jac = arm.jacobian("world")
    info = spec.analyse(jac, THRESHOLD)
    textbook_n = np.eye(6) - np.linalg.pinv(jac) @ jac
    exact_n = info.nullspace
    z = combined_gradient((JointLimitDistance(1.0), Manipulability(1.0)), arm) + 0.5
    worst_textbook = 0.0
    lb, ub, _ = JointBounds(arm.q_min, arm.q_max, arm.v_max).box(q, 0.01)
    for x in UR5_TWISTS:
        target = arm.mrf_twist_to_wrist(x, "world", "world")
        exact = exact_solve(spec.rate_qp(jac, target, lb, ub, z, weights=np.ones(6), rho=0.0, mu=MU,
                                         threshold=THRESHOLD)[0])
        with_textbook = exact_solve(textbook_qp(arm, x, "world", q, 0.01, z))
        worst_textbook = max(worst_textbook, err(with_textbook, exact))
    print(f"wrist-2 = 1e-12 rad: largest entry of I - pinv(J) J {np.max(np.abs(textbook_n)):.1e}, "
          f"of I - V_k^T V_k {np.max(np.abs(exact_n)):.1e}; solution moved by the textbook projector "
          f"{worst_textbook:.1e} (criterion {TOL:g})")
    assert np.max(np.abs(exact_n)) < 1e-14
    assert np.max(np.abs(textbook_n)) > 1e-6
    assert worst_textbook > TOL


# ---------------------------------------------------------------------------- Panda and Baxter
def redundant_cases(arm: Arm, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(q, MRF twist in World axes, dt): regular, singular neighbourhood, pinned at a limit."""
    out = []
    while len(out) < 9:
        q = arm.random_configuration(rng, margin=0.05)
        kind = len(out) % 3
        if kind == 1:  # towards a stretched elbow: inside the singular neighbourhood
            q[3] = arm.q_max[3] - rng.uniform(0.0, 0.03) if arm.name == "panda" else arm.q_min[3] + rng.uniform(0, 0.03)
            q[1] = rng.uniform(-0.05, 0.05) if arm.name == "panda" else q[1]
        if kind == 2:
            i = int(rng.integers(arm.nv))
            q[i] = arm.q_min[i]
        arm.update(q)
        smin = spec.analyse(arm.jacobian("world"), THRESHOLD).sigma_min
        if (kind == 1) != (smin < THRESHOLD):
            continue
        x = rng.normal(size=6) * (0.05 if kind == 0 else 0.5)
        out.append((q, x, 0.01 if kind == 0 else 2e-3))
    return out


@pytest.mark.parametrize("which", ["panda", "baxter"])
def test_redundant_arms_with_objectives_and_weights_every_path_is_exact(which: str) -> None:
    make = (lambda: qprate.load_arm("panda")) if which == "panda" else baxter
    arm, ref = make(), make()
    if which == "panda":
        arm.name = ref.name = "panda"
    kw = {"task_weights": np.array([1.0, 1.0, 2.0, 0.5, 0.5, 0.3]), "rho": 1e-3,
          "objectives": (JointLimitDistance(0.5), Manipulability(0.5))}
    rng = np.random.default_rng(17 if which == "panda" else 23)
    worst = dict.fromkeys(PATHS, 0.0)
    n_singular = n_active = 0
    for q, x, dt in redundant_cases(ref, rng):
        ref.update(q)
        problem, info = documented_qp(ref, x, "world", q, dt, weights=kw["task_weights"], rho=kw["rho"],
                                      objectives=kw["objectives"])
        want = exact_solve(problem)
        n_singular += info.singular
        n_active += active(problem, want)
        for path in PATHS:
            r = RateController(arm, resolver_for(path, **kw), dt, q).step(x, "world")
            assert r.solution.path is Path.QP, (path, r.solution.failure)
            worst[path] = max(worst[path], err(r.qdot, want))
    figures = ", ".join(f"{k} {v:.1e}" for k, v in worst.items())
    print(f"{which} with objectives and weights ({n_singular} of 9 singular, {n_active} with a bound active): "
          f"max |qdot - exact| per path: {figures}")
    assert max(worst.values()) <= TOL, worst
    assert n_singular >= 3 and n_active >= 3


# ---------------------------------------------------------------------------- QP versus the reference mode
def qp_and_reference(arm: Arm, q: np.ndarray, x: np.ndarray, objectives: tuple, **kw: object
                     ) -> tuple[np.ndarray, np.ndarray, bool, QPProblem]:
    """Compiled QP rates and compiled reference rates for the same step; whether a bound was active."""
    a = arm
    r_qp = RateController(a, QPResolver(objectives=objectives, **kw), 0.01, q).step(x, "world")  # type: ignore[arg-type]
    ctl_ref = RateController(a, ReferenceResolver(objectives=objectives), 0.01, q)
    r_ref = ctl_ref.step(x, "world")
    a.update(q)
    problem, _ = documented_qp(a, x, "world", q, 0.01, weights=np.asarray(kw.get("task_weights", np.ones(6))),
                               rho=float(kw.get("rho", 0.0)), objectives=objectives)  # type: ignore[arg-type]
    assert r_ref.solution.scaling == 1.0  # before its velocity scaling
    return r_qp.qdot, r_ref.qdot, active(problem, r_qp.qdot), problem


def ur5_at(wrist2: float) -> tuple[Arm, np.ndarray]:
    return ur5(), ur5_q(wrist2)


def panda_at(singular: bool) -> tuple[Arm, np.ndarray]:
    arm = qprate.load_arm("panda")
    q = np.array([0.2, 0.03, -0.1, -0.08, 0.3, 0.02, 0.4]) if singular else np.array([0.2, -0.3, 0.1, -2.0, 0.2, 1.8,
                                                                                        0.5])
    return arm, q


def sigma(arm: Arm, q: np.ndarray) -> float:
    arm.update(q)
    return spec.analyse(arm.jacobian("world"), THRESHOLD).sigma_min


WEIGHTS = np.array([1.0, 3.0, 0.5, 2.0, 0.4, 1.5])
SMALL_TWISTS = (np.array([0.01, -0.005, 0.008, 0.02, -0.01, 0.015]), np.array([-0.004, 0.01, 0.0, 0.0, 0.03, -0.02]))


@pytest.mark.parametrize("where", ["ur5_regular", "ur5_singular", "panda_regular", "panda_singular"])
def test_qp_equals_reference_mode_unit_weights_no_rho_no_bound(where: str) -> None:
    arm, q = ur5_at(0.5 if where == "ur5_regular" else 1e-3) if where.startswith("ur5") else \
        panda_at(where.endswith("singular"))
    singular = where.endswith("singular")
    assert (sigma(arm, q) < THRESHOLD) == singular
    objectives = () if where.startswith("ur5") else (JointLimitDistance(0.3), Manipulability(0.3))
    worst = 0.0
    for x in SMALL_TWISTS:
        a, b, bound, _ = qp_and_reference(arm, q, x, objectives)
        assert not bound
        worst = max(worst, err(a, b))
    print(f"{where}: unit weights, rho = 0, no bound active: max |qdot_QP - qdot_reference| {worst:.1e}")
    assert worst <= EQUAL_TOL


@pytest.mark.parametrize("which", ["ur5", "panda"])
def test_qp_equals_reference_mode_outside_neighbourhood_with_weights(which: str) -> None:
    arm, q = ur5_at(0.5) if which == "ur5" else panda_at(False)
    assert sigma(arm, q) >= THRESHOLD
    objectives = () if which == "ur5" else (JointLimitDistance(0.3),)
    worst = 0.0
    for x in SMALL_TWISTS:
        a, b, bound, _ = qp_and_reference(arm, q, x, objectives, task_weights=WEIGHTS)
        assert not bound
        worst = max(worst, err(a, b))
    print(f"{which}: weights {WEIGHTS.tolist()} outside the neighbourhood: max |qdot_QP - qdot_reference| {worst:.1e}")
    assert worst <= EQUAL_TOL


@pytest.mark.parametrize("case", ["weights_inside", "rho", "bound_active"])
@pytest.mark.parametrize("which", ["ur5", "panda"])
def test_qp_differs_from_reference_mode(which: str, case: str) -> None:
    if case == "weights_inside":
        arm, q = ur5_at(1e-3) if which == "ur5" else panda_at(True)
        assert sigma(arm, q) < THRESHOLD
        kw: dict = {"task_weights": WEIGHTS}
    elif case == "rho":
        arm, q = ur5_at(0.5) if which == "ur5" else panda_at(False)
        kw = {"rho": 1e-2}
    else:
        arm, q = ur5_at(0.5) if which == "ur5" else panda_at(False)
        q = q.copy()
        q[1] = arm.q_min[1] + 1e-5
        kw = {}
    objectives = () if which == "ur5" else (JointLimitDistance(0.3),)
    least = np.inf
    for x in SMALL_TWISTS:
        if case == "bound_active":
            arm.update(q)
            x = arm.jacobian("world") @ np.where(np.arange(arm.nv) == 1, -0.3, 0.0)  # joint 2 down, past its limit
        a, b, bound, problem = qp_and_reference(arm, q, x, objectives, **kw)
        assert bound == (case == "bound_active")
        want = exact_solve(problem)
        assert err(a, want) <= TOL
        least = min(least, err(a, b))
    print(f"{which}, {case}: min |qdot_QP - qdot_reference| {least:.1e} (must exceed {TOL:g})")
    assert least > TOL
