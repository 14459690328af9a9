"""The fast resolvers and controllers give the straightforward path's solutions.

:class:`~qprate.resolvers.FastQPResolver` is compared step by step against
:class:`~qprate.QPResolver` (same QP, same path, same active sets) and against an exact
active-set solve (quadprog through qpsolvers) of :meth:`QPResolver.build`'s problem, over
thousands of random steps per model: bounds active and inactive, inside and outside the
singular neighbourhood, with Eq. 7 objectives and acceleration limits. Forced failures must
fall back exactly as ``QPResolver`` does, and the per-step solver workspace must be reused.
No timing is asserted here (see ``studies/speed``).
"""

from __future__ import annotations

import functools
import tracemalloc
import zlib

import numpy as np
import pytest
import qpsolvers

import qprate
from qprate import Arm, Path, QPResolver, RateController, ReferenceResolver
from qprate.arm import TwistTask
from qprate.fast import FastKinematics, FastRateController, StackedFastController
from qprate.objectives import JointLimitDistance, JointRateEnergy, Manipulability
from qprate.resolvers import FastQPResolver, FastReferenceResolver
from qprate.solvers import QPBackend, QPProblem, Solution, SolverStatus

ARMS = ("puma560", "panda", "dual_panda:left", "dual_panda:right")
DT = 0.01
EXACT_TOL = 1e-8  # fast path versus an exact active-set solve (relative to max(1, |x|))
QP_TOL = 1e-6  # fast path versus QPResolver (ProxQP polished on its active set)


@functools.cache
def get_arm(name: str) -> Arm:
    model, _, prefix = name.partition(":")
    return qprate.load_arm(model, f"{prefix}_" if prefix else "")


def exact(problem: QPProblem) -> np.ndarray:
    x = qpsolvers.solve_qp(problem.P, problem.q, lb=problem.lb, ub=problem.ub, solver="quadprog")
    assert x is not None
    return x


def random_step(arm: Arm, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Configuration (sometimes at a limit), twist (small or large) and previous rates."""
    q = arm.random_configuration(rng, margin=0.02)
    if rng.random() < 0.3:  # put a joint within one step's reach of a limit
        i = rng.integers(arm.nv)
        q[i] = arm.q_max[i] - rng.uniform(0.0, 0.02) if rng.random() < 0.5 else arm.q_min[i] + rng.uniform(0.0, 0.02)
    scale = rng.choice([0.02, 0.3, 3.0])
    xdot = rng.normal(size=6) * scale
    qdot_prev = rng.uniform(-1.0, 1.0, arm.nv) * arm.v_max * rng.choice([0.0, 0.02, 1.0])
    return q, xdot, qdot_prev


CONFIGS = {
    "plain": {},
    "objectives_accel": {
        "objectives": (Manipulability(0.5), JointLimitDistance(2.0)),
        "acceleration_limits": "a",
    },
    "weights_rho": {"task_weights": np.array([1.0, 2.0, 0.5, 0.3, 0.3, 1.5]), "rho": 1e-3,
                    "nullspace_weight": 0.1, "objectives": (JointLimitDistance(1.0),)},
}


def make_pair(arm: Arm, config: str) -> tuple[QPResolver, FastQPResolver]:
    kw = dict(CONFIGS[config])
    if kw.get("acceleration_limits") == "a":
        kw["acceleration_limits"] = np.full(arm.nv, 50.0)
    return QPResolver(**kw), FastQPResolver(**kw)


@pytest.mark.parametrize("config", list(CONFIGS))
@pytest.mark.parametrize("name", ARMS)
def test_random_steps_match_qpresolver_and_exact(name: str, config: str) -> None:
    arm = get_arm(name)
    slow, fast = make_pair(arm, config)
    kin = FastKinematics(arm)
    rng = np.random.default_rng(zlib.crc32(f"{name}/{config}".encode()))  # same seed in every process
    steps = 350
    n_active = n_free = n_singular = n_regular = 0
    for _ in range(steps):
        q, xdot, qdot_prev = random_step(arm, rng)
        arm.update(q)
        task = arm.task(xdot)
        problem, report, sigma_min, damping = slow.build(arm, task, q, DT, qdot_prev)
        x_exact = exact(problem)
        ref = slow.resolve(arm, task, q, DT, qdot_prev)
        kin.update(q)
        ftask = kin.task(xdot)
        np.testing.assert_allclose(ftask.jacobian, task.jacobian, rtol=0, atol=1e-14)
        np.testing.assert_allclose(ftask.target, task.target, rtol=0, atol=1e-14)
        sol = fast.resolve(arm, ftask, q, DT, qdot_prev)
        ws = fast.workspace(arm)
        # QPResolver forms N = I - J^+ J (rounding ~ eps cond(J)); the fast path V_k^T V_k
        scale = max(1.0, float(np.max(np.abs(problem.P)))) * max(1.0, float(np.linalg.cond(task.jacobian)))
        np.testing.assert_allclose(ws.H, problem.P, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(ws.g, problem.q, rtol=0, atol=1e-12 * max(1.0, float(np.max(np.abs(problem.q)))))
        np.testing.assert_array_equal(ws.lb, problem.lb)
        np.testing.assert_array_equal(ws.ub, problem.ub)
        assert sol.path is Path.QP and ref.path is Path.QP, (sol.failure, ref.failure)
        span = max(1.0, float(np.max(np.abs(x_exact))))
        assert np.max(np.abs(sol.qdot - x_exact)) <= EXACT_TOL * span
        assert np.max(np.abs(sol.qdot - ref.qdot)) <= QP_TOL * span
        # same active sets, except where ProxQP's answer (accurate to QP_TOL) lies within QP_TOL
        # of a bound, so that its 1e-9 flag may go either way
        clear = (np.abs(ref.qdot - problem.lb) > QP_TOL * span) & (np.abs(ref.qdot - problem.ub) > QP_TOL * span)
        assert (clear | (sol.active_lower == ref.active_lower)).all(), (sol.active_lower, ref.active_lower)
        assert (clear | (sol.active_upper == ref.active_upper)).all(), (sol.active_upper, ref.active_upper)
        np.testing.assert_array_equal(sol.bounds.recovering, report.recovering)
        np.testing.assert_array_equal(sol.bounds.acceleration_dropped, report.acceleration_dropped)
        assert sol.sigma_min == pytest.approx(sigma_min, rel=1e-10, abs=1e-14)
        assert sol.damping == pytest.approx(damping, rel=1e-9, abs=1e-14)
        assert sol.singular == ref.singular
        assert sol.task_error == pytest.approx(ref.task_error, rel=1e-6, abs=1e-9)
        active = bool(sol.active_lower.any() or sol.active_upper.any())
        n_active += active
        n_free += not active
        n_singular += sol.singular
        n_regular += not sol.singular
    # coverage, so that no branch passes vacuously
    assert min(n_active, n_free) >= steps // 10, (n_active, n_free)
    assert min(n_singular, n_regular) >= steps // 20, (n_singular, n_regular)


@pytest.mark.parametrize("name", ARMS[:3])
def test_controller_trajectories_match(name: str) -> None:
    """Closed-loop: the fast controller follows RateController + QPResolver step for step."""
    arm = get_arm(name)
    rng = np.random.default_rng(7)
    kw = {"objectives": (Manipulability(0.2),), "acceleration_limits": np.full(arm.nv, 20.0)}
    q0 = arm.random_configuration(rng, margin=0.3)
    slow = RateController(arm, QPResolver(**kw), DT, q0)
    fast = FastRateController(arm, FastQPResolver(**kw), DT, q0)
    n_active = 0
    for k in range(600):
        xdot = np.sin(0.01 * k + np.arange(6)) * 0.8
        a, b = slow.step(xdot), fast.step(xdot)
        assert b.solution.path is a.solution.path
        np.testing.assert_array_equal(b.solution.active_lower, a.solution.active_lower)
        np.testing.assert_array_equal(b.solution.active_upper, a.solution.active_upper)
        np.testing.assert_allclose(b.q_cmd, a.q_cmd, rtol=0, atol=1e-8)
        n_active += bool(a.solution.active_bounds)
    assert n_active > 20


def test_stacked_dual_panda_equals_per_arm() -> None:
    arms = [get_arm("dual_panda:left"), get_arm("dual_panda:right")]
    rng = np.random.default_rng(3)
    q0 = [a.random_configuration(rng, margin=0.3) for a in arms]
    kw = {"acceleration_limits": np.full(7, 20.0)}
    stacked = StackedFastController(arms, FastQPResolver(**kw), DT, q0)
    singles = [RateController(a, QPResolver(**kw), DT, q) for a, q in zip(arms, q0, strict=True)]
    for k in range(300):
        xd = [np.cos(0.02 * k + np.arange(6)) * 0.6, np.sin(0.03 * k + np.arange(6)) * 0.6]
        q_stacked, sols = stacked.step(xd)
        for i, (ctl, x) in enumerate(zip(singles, xd, strict=True)):
            r = ctl.step(x)
            assert sols[i].path is r.solution.path
            np.testing.assert_array_equal(sols[i].active_upper, r.solution.active_upper)
            np.testing.assert_allclose(q_stacked[stacked.slices[i]], r.q_cmd, rtol=0, atol=1e-8)


def test_reference_fast_equals_reference() -> None:
    rng = np.random.default_rng(11)
    for name in ARMS[:3]:
        arm = get_arm(name)
        objs = (Manipulability(0.3), JointLimitDistance(1.0))
        for slow, fast in ((ReferenceResolver(), FastReferenceResolver()),
                           (ReferenceResolver(objectives=objs), FastReferenceResolver(objectives=objs))):
            paths = set()
            for _ in range(400):
                q, xdot, _ = random_step(arm, rng)
                arm.update(q)
                task = arm.task(xdot)
                a, b = slow.resolve(arm, task), fast.resolve(arm, task)
                assert a.path is b.path
                paths.add(a.path)
                np.testing.assert_allclose(b.qdot, a.qdot, rtol=0, atol=1e-9 * max(1.0, float(np.max(np.abs(a.qdot)))))
                assert b.scaling == pytest.approx(a.scaling, rel=1e-12)
                np.testing.assert_array_equal(b.active_upper, a.active_upper)
                np.testing.assert_array_equal(b.active_lower, a.active_lower)
            assert Path.SVD in paths and (Path.LU in paths or Path.PINV in paths)


def test_energy_metric_uses_general_assembly() -> None:
    arm = get_arm("panda")
    kw = {"energy": JointRateEnergy("inertia"), "objectives": (JointLimitDistance(1.0),)}
    slow, fast = QPResolver(**kw), FastQPResolver(**kw)
    rng = np.random.default_rng(5)
    for _ in range(100):
        q, xdot, prev = random_step(arm, rng)
        arm.update(q)
        task = arm.task(xdot)
        problem = slow.build(arm, task, q, DT, prev)[0]
        sol = fast.resolve(arm, task, q, DT, prev)
        assert sol.path is Path.QP
        assert np.max(np.abs(sol.qdot - exact(problem))) <= EXACT_TOL * max(1.0, float(np.max(np.abs(sol.qdot))))


class _FailingBackend(QPBackend):
    name = "failing"

    def __init__(self, status: SolverStatus, x: np.ndarray | None = None) -> None:
        self.status, self.x = status, x

    def solve(self, problem: QPProblem, initial_guess: np.ndarray | None = None) -> Solution:
        if self.x is not None:
            return Solution(self.status, self.x.copy(), backend=self.name)
        return Solution.failure(problem.n, self.status, self.name, "forced")


class _WrongSolver:
    """Stands in for the box solver: claims SOLVED with a point outside the box."""

    def __init__(self, x: np.ndarray) -> None:
        self.x, self.grad, self.iterations = x, np.zeros_like(x), 1

    def solve(self, H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> int:
        np.copyto(self.grad, H @ self.x + g)
        return 0


def _active_steps(arm: Arm, rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    out = []
    probe = QPResolver()
    while len(out) < n:
        q, _, prev = random_step(arm, rng)
        xdot = rng.normal(size=6) * 3.0
        arm.update(q)
        problem = probe.build(arm, arm.task(xdot), q, DT, prev)[0]
        x = np.linalg.solve(problem.P, -problem.q)
        if np.any(x < problem.lb) or np.any(x > problem.ub):
            out.append((q, xdot, prev))
    return out


@pytest.mark.parametrize("name", ARMS[:3])
def test_forced_failures_fall_back_the_same_way(name: str) -> None:
    arm = get_arm(name)
    rng = np.random.default_rng(13)
    slow = QPResolver(_FailingBackend(SolverStatus.MAX_ITER))
    fast = FastQPResolver(max_iter=0)  # the active set may not iterate: bounds active -> failure
    for q, xdot, prev in _active_steps(arm, rng, 40):
        arm.update(q)
        task = arm.task(xdot)
        a, b = slow.resolve(arm, task, q, DT, prev), fast.resolve(arm, task, q, DT, prev)
        assert a.path is b.path is Path.FALLBACK_REFERENCE
        assert b.failure.startswith("status max_iter")
        np.testing.assert_allclose(b.qdot, a.qdot, rtol=0, atol=1e-12)
        assert b.scaling == pytest.approx(a.scaling, rel=1e-12, nan_ok=True)
    # non-finite task: the reference fallback is not finite either -> zero rate in the box
    q = arm.random_configuration(rng, margin=0.3)
    arm.update(q)
    task = arm.task(np.zeros(6))
    bad = TwistTask(task.jacobian, np.full(6, np.nan), task.coords)
    a = QPResolver(_FailingBackend(SolverStatus.ERROR)).resolve(arm, bad, q, DT)
    b = FastQPResolver().resolve(arm, bad, q, DT)
    assert a.path is b.path is Path.ZERO
    np.testing.assert_array_equal(a.qdot, b.qdot)
    # a solver answer outside the box is rejected by verification, as in QPResolver
    outside = arm.v_max * 3.0
    slow = QPResolver(_FailingBackend(SolverStatus.SOLVED, outside))
    fast = FastQPResolver()
    task = arm.task(rng.normal(size=6) * 0.1)
    fast.workspace(arm).solver = _WrongSolver(outside.copy())  # type: ignore[assignment]
    a, b = slow.resolve(arm, task, q, DT), fast.resolve(arm, task, q, DT)
    assert a.path is b.path is Path.FALLBACK_REFERENCE
    assert a.failure.split(" by ")[0] == b.failure.split(" by ")[0] == "constraints violated"
    np.testing.assert_allclose(b.qdot, a.qdot, rtol=0, atol=1e-12)


def test_not_positive_definite_hessian_goes_to_general_backend() -> None:
    arm = get_arm("panda")
    kw = {"task_weights": np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]), "nullspace_weight": 1e-2}
    fast = FastQPResolver(**kw)
    rng = np.random.default_rng(2)
    for _ in range(20):
        q, xdot, prev = random_step(arm, rng)
        arm.update(q)
        task = arm.task(xdot * 0.1)
        sol = fast.resolve(arm, task, q, DT, prev)
        assert sol.path in (Path.QP, Path.FALLBACK_REFERENCE)
        assert np.all(sol.qdot >= fast.workspace(arm).lb - 1e-9) and np.all(sol.qdot <= fast.workspace(arm).ub + 1e-9)


def test_no_new_solver_objects_and_no_growth() -> None:
    arm = get_arm("panda")
    fast = FastQPResolver(objectives=(Manipulability(0.2),), acceleration_limits=np.full(7, 20.0))
    ctl = FastRateController(arm, fast, DT, arm.random_configuration(np.random.default_rng(0), margin=0.3))

    def run(n: int, k0: int) -> None:
        for k in range(k0, k0 + n):
            ctl.step(np.sin(0.01 * k + np.arange(6)) * 0.8)

    run(300, 0)
    ws = fast.workspace(arm)
    ids = (id(ws), id(ws.solver), id(ws.H), id(ws.g), id(ws.lb), id(ws.ub), id(ctl.kinematics.jacobian))
    tracemalloc.start()
    run(300, 300)
    first = tracemalloc.get_traced_memory()[0]
    run(800, 600)
    second = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    ws2 = fast.workspace(arm)
    assert (id(ws2), id(ws2.solver), id(ws2.H), id(ws2.g), id(ws2.lb), id(ws2.ub),
            id(ctl.kinematics.jacobian)) == ids
    assert second - first < 20_000, (first, second)  # bytes over 800 steps
