"""The compiled rate-QP step gives the straightforward path's solutions.

:class:`~qprate.fast.CompiledRateController` (kinematics in Pinocchio, then one call into the
C kernel: task axes, Eq. 1, box, conditioning, assembly, DAQP, verification, integration) is
compared step by step against :class:`~qprate.resolvers.FastQPResolver` /
:class:`~qprate.QPResolver` on the same configuration and twist, and against an exact
active-set solve (quadprog) of :meth:`QPResolver.build`'s problem: bounds active and
inactive, inside and outside the singular neighbourhood (both the kernel's Cholesky path and
its SVD path), exact singularities, every coordinate choice, MRF offsets, objectives,
task weights and acceleration limits. Fallbacks, bad input and the limits after integration
are checked too. No timing is asserted here (see ``studies/speed``).
"""

from __future__ import annotations

import functools
import tracemalloc
import zlib

import numpy as np
import pinocchio as pin
import pytest
import qpsolvers
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import qprate
from qprate import Arm, Path, QPResolver, RateController
from qprate.errors import FrameError, InputShapeError, InvalidParameterError, JointLimitError, NonFiniteInputError
from qprate.fast import CompiledCellController, CompiledRateController, FastRateController, StackedFastController
from qprate.objectives import JointLimitDistance, JointRateEnergy, Manipulability
from qprate.resolvers import FastQPResolver
from qprate.solvers import QPProblem

ARMS = ("puma560", "panda", "dual_panda:left")
DT = 0.01
EXACT_TOL = 1e-8  # relative to max(1, |x|_inf)


@functools.cache
def get_arm(name: str) -> Arm:
    model, _, prefix = name.partition(":")
    return qprate.load_arm(model, f"{prefix}_" if prefix else "")


def fresh_arm(name: str) -> Arm:
    model, _, prefix = name.partition(":")
    return qprate.load_arm(model, f"{prefix}_" if prefix else "")


def exact(problem: QPProblem) -> np.ndarray:
    x = qpsolvers.solve_qp(problem.P, problem.q, lb=problem.lb, ub=problem.ub, solver="quadprog")
    assert x is not None
    return x


CONFIGS = {
    "plain": {},
    "objectives_accel": {"objectives": (Manipulability(0.5), JointLimitDistance(2.0)), "acceleration_limits": "a"},
    "weights_rho": {"task_weights": np.array([1.0, 2.0, 0.5, 0.3, 0.3, 1.5]), "rho": 1e-3,
                    "nullspace_weight": 0.1, "objectives": (JointLimitDistance(1.0),)},
}


def settings_for(arm: Arm, config: str) -> dict:
    kw = dict(CONFIGS[config])
    if kw.get("acceleration_limits") == "a":
        kw["acceleration_limits"] = np.full(arm.nv, 50.0)
    return kw


def random_step(arm: Arm, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Configuration (sometimes at a limit, sometimes near a singularity), twist, previous rates."""
    q = arm.random_configuration(rng, margin=0.02)
    if rng.random() < 0.3:  # a joint within one step's reach of a limit
        i = rng.integers(arm.nv)
        q[i] = arm.q_max[i] - rng.uniform(0.0, 0.02) if rng.random() < 0.5 else arm.q_min[i] + rng.uniform(0.0, 0.02)
    if rng.random() < 0.25:  # close to a wrist or elbow singularity
        j = 4 if arm.nv == 6 else 3
        if arm.nv == 6:
            q[j] = rng.uniform(-0.03, 0.03)
        else:
            q[5] = rng.uniform(-0.0175, 0.03) if arm.q_min[5] <= 0.0 else arm.q_min[5] + rng.uniform(0, 0.03)
    xdot = rng.normal(size=6) * rng.choice([0.02, 0.3, 3.0])
    qdot_prev = rng.uniform(-1.0, 1.0, arm.nv) * arm.v_max * rng.choice([0.0, 0.02, 1.0])
    return q, xdot, qdot_prev


@pytest.mark.parametrize("config", list(CONFIGS))
@pytest.mark.parametrize("name", ARMS)
def test_random_steps_match_fast_path_and_exact(name: str, config: str) -> None:
    arm, ref_arm = fresh_arm(name), fresh_arm(name)
    kw = settings_for(arm, config)
    slow, fast = QPResolver(**kw), FastQPResolver(**kw)
    ctl = CompiledRateController(arm, DT, arm.random_configuration(np.random.default_rng(0), margin=0.3),
                                 FastQPResolver(**kw))
    rng = np.random.default_rng(zlib.crc32(f"{name}/{config}".encode()))  # same seed in every process
    steps = 400
    count = {"active": 0, "free": 0, "chol": 0, "svd": 0, "singular": 0}
    for _ in range(steps):
        q, xdot, prev = random_step(arm, rng)
        ref_arm.update(q)
        task = ref_arm.task(xdot)
        problem, report, sigma_min, damping = slow.build(ref_arm, task, q, DT, prev)
        x_exact = exact(problem)
        ref = fast.resolve(ref_arm, task, q, DT, prev)
        ctl.reset(q, prev)
        res = ctl.step(xdot)
        assert res.path is Path.QP and ref.path is Path.QP, ref.failure
        span = max(1.0, float(np.max(np.abs(x_exact))))
        assert np.max(np.abs(res.qdot - x_exact)) <= EXACT_TOL * span
        assert np.max(np.abs(res.qdot - ref.qdot)) <= EXACT_TOL * span
        np.testing.assert_allclose(res.q_cmd, q + res.qdot * DT, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(res.active_lower, ref.active_lower)
        np.testing.assert_array_equal(res.active_upper, ref.active_upper)
        sol = res.solution()
        np.testing.assert_array_equal(sol.bounds.recovering, report.recovering)
        np.testing.assert_array_equal(sol.bounds.acceleration_dropped, report.acceleration_dropped)
        # the step's QP, as stored for replay, is the straightforward path's QP
        stored = ctl.last_problem()
        scale = max(1.0, float(np.max(np.abs(problem.P)))) * max(1.0, float(np.linalg.cond(task.jacobian)))
        np.testing.assert_allclose(stored.P, problem.P, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(stored.q, problem.q, rtol=0, atol=1e-11 * max(1.0, float(np.max(np.abs(problem.q)))))
        np.testing.assert_array_equal(stored.lb, problem.lb)
        np.testing.assert_array_equal(stored.ub, problem.ub)
        assert res.sigma_min == pytest.approx(sigma_min, rel=1e-9, abs=1e-13)
        assert res.damping == pytest.approx(damping, rel=1e-8, abs=1e-13)
        assert res.singular == ref.singular
        assert res.task_error == pytest.approx(ref.task_error, rel=1e-6, abs=1e-9)
        active = bool(res.active_lower.any() or res.active_upper.any())
        count["active" if active else "free"] += 1
        count["chol" if res.conditioning == "cholesky" else "svd"] += 1
        count["singular"] += res.singular
    # coverage, so that no branch passes vacuously
    assert min(count["active"], count["free"]) >= steps // 10, count
    assert min(count["chol"], count["svd"]) >= steps // 20, count
    assert count["singular"] >= steps // 20, count


@pytest.mark.parametrize("name", ARMS[:2])
def test_exact_singularity_matches_rank_rule(name: str) -> None:
    """Rank-deficient Jacobians (a wrist exactly singular): the kernel drops the same directions."""
    arm, ref_arm = fresh_arm(name), fresh_arm(name)
    rng = np.random.default_rng(5)
    fast = FastQPResolver()
    ctl = CompiledRateController(arm, DT, arm.random_configuration(rng, margin=0.3))
    n_deficient = 0
    for _ in range(60):
        q = arm.random_configuration(rng, margin=0.3)
        if arm.nv == 6:
            q[4] = 0.0  # PUMA wrist: axes 4 and 6 aligned
        else:
            q[1], q[3], q[5] = 0.0, -0.0698, 0.0  # Panda stretched with aligned axes (close to rank 5)
            q[3] = max(q[3], arm.q_min[3] + 1e-6)
        ref_arm.update(q)
        xdot = rng.normal(size=6) * 0.3
        ref = fast.resolve(ref_arm, ref_arm.task(xdot), q, DT)
        ctl.reset(q)
        res = ctl.step(xdot)
        n_deficient += res.kept_rank < 6
        np.testing.assert_allclose(res.qdot, ref.qdot, rtol=0, atol=1e-9)
        assert res.sigma_min == pytest.approx(ref.sigma_min, abs=1e-12)
    if arm.nv == 6:
        assert n_deficient > 0


COORDS = ("world", "base", "wrist", "crf", "mrf")


@pytest.mark.parametrize("coords", COORDS)
@pytest.mark.parametrize("name", ARMS[:2])
def test_trajectories_match_fast_controller(name: str, coords: str) -> None:
    """Closed loop, every task axis choice, an MRF offset from the wrist and a moving CRF."""
    a, b = fresh_arm(name), fresh_arm(name)
    mrf = pin.SE3(pin.rpy.rpyToMatrix(0.1, -0.2, 0.3), np.array([0.02, -0.01, 0.12]))
    for arm in (a, b):
        arm.set_mrf(mrf)
        arm.set_crf("link2" if coords == "crf" else "base")
    kw = {"acceleration_limits": np.full(a.nv, 20.0), "objectives": (Manipulability(0.2),)}
    q0 = a.random_configuration(np.random.default_rng(7), margin=0.3)
    ref = FastRateController(a, FastQPResolver(**kw), DT, q0)
    ctl = CompiledRateController(b, DT, q0, FastQPResolver(**kw))
    n_active = 0
    rng = np.random.default_rng(8)
    for k in range(400):
        xdot = np.sin(0.01 * k + np.arange(6)) * 0.8
        q_meas = None if k % 3 else ctl.q_cmd + rng.normal(scale=1e-4, size=a.nv)
        r1 = ref.step(xdot, coords, q_meas)
        r2 = ctl.step(xdot, coords, q_meas)
        assert r2.path is r1.solution.path
        np.testing.assert_array_equal(r2.active_upper, r1.solution.active_upper)
        np.testing.assert_allclose(r2.q_cmd, r1.q_cmd, rtol=0, atol=1e-9)
        np.testing.assert_allclose(r2.qdot, r1.qdot, rtol=0, atol=1e-9)
        n_active += bool(r1.solution.active_bounds)
    assert n_active > 10
    # the arm was left updated at the step's kinematic configuration, as by Arm.update
    np.testing.assert_allclose(b.crf_T_mrf().homogeneous, a.crf_T_mrf().homogeneous, atol=1e-12)


@pytest.mark.parametrize("kinematics", ["per_arm", "cell_model"])
def test_cell_equals_stacked_qp(kinematics: str) -> None:
    """Dual arm: the cell kernel (one block per arm) gives the stacked block-diagonal QP's solution."""
    arms = [get_arm("dual_panda:left"), get_arm("dual_panda:right")]
    arms2 = [fresh_arm("dual_panda:left"), fresh_arm("dual_panda:right")]
    rng = np.random.default_rng(3)
    q0 = [a.random_configuration(rng, margin=0.3) for a in arms]
    kw = {"acceleration_limits": np.full(7, 20.0)}
    cell_model = pin.buildModelFromUrdf(str(qprate.model_path("dual_panda"))) if kinematics == "cell_model" else None
    stacked = StackedFastController(arms, FastQPResolver(**kw), DT, q0)
    cell = CompiledCellController(arms2, DT, q0, FastQPResolver(**kw), cell_model=cell_model)
    n_active = 0
    for k in range(300):
        xd = [np.cos(0.02 * k + np.arange(6)) * 0.6, np.sin(0.03 * k + np.arange(6)) * 0.6]
        q_stacked, sols = stacked.step(xd)
        results = cell.step(xd)
        for i, r in enumerate(results):
            assert r.path is sols[i].path
            np.testing.assert_array_equal(r.active_upper, sols[i].active_upper)
            np.testing.assert_allclose(r.qdot, sols[i].qdot, rtol=0, atol=1e-9)
            n_active += bool(r.active_upper.any() or r.active_lower.any())
        np.testing.assert_allclose(cell.q_cmd, q_stacked, rtol=0, atol=1e-9)
    assert n_active > 10
    with pytest.raises(InputShapeError, match="one twist per arm"):
        cell.step([np.zeros(6)])
    before = cell.q_cmd
    with pytest.raises(NonFiniteInputError):
        cell.step([np.zeros(6), np.full(6, np.nan)])
    np.testing.assert_array_equal(cell.q_cmd, before)


@pytest.mark.parametrize("coords", COORDS)
def test_cell_model_kinematics_match_per_arm_kinematics(coords: str) -> None:
    """One computeJointJacobians on the cell model = each arm's own model, in every axis choice."""
    names = ("dual_panda:left", "dual_panda:right")
    a1, a2 = [fresh_arm(n) for n in names], [fresh_arm(n) for n in names]
    mrf = pin.SE3(pin.rpy.rpyToMatrix(0.1, -0.2, 0.3), np.array([0.02, -0.01, 0.12]))
    for arms in (a1, a2):
        for a, prefix in zip(arms, ("left_", "right_"), strict=True):
            a.set_mrf(mrf)
            a.set_crf(f"{prefix}link2" if coords == "crf" else f"{prefix}base")
    rng = np.random.default_rng(11)
    q0 = [a.random_configuration(rng, margin=0.3) for a in a1]
    kw = {"objectives": (Manipulability(0.2),)}
    per_arm = CompiledCellController(a1, DT, q0, FastQPResolver(**kw))
    cell = CompiledCellController(a2, DT, q0, FastQPResolver(**kw),
                                  cell_model=pin.buildModelFromUrdf(str(qprate.model_path("dual_panda"))))
    for k in range(200):
        xd = [np.cos(0.02 * k + np.arange(6)) * 0.6, np.sin(0.03 * k + np.arange(6)) * 0.6]
        r1, r2 = per_arm.step(xd, coords), cell.step(xd, coords)
        for x, y in zip(r1, r2, strict=True):
            assert x.path is y.path
            np.testing.assert_allclose(y.qdot, x.qdot, rtol=0, atol=1e-10)
    # a redefinition of the MRF is picked up at the next step
    for arms in (a1, a2):
        arms[0].set_mrf(pin.SE3(np.eye(3), np.array([0.0, 0.05, 0.2])))
    xd = [np.full(6, 0.1), np.full(6, -0.1)]
    np.testing.assert_allclose(cell.step(xd, coords)[0].qdot, per_arm.step(xd, coords)[0].qdot, rtol=0, atol=1e-10)


def test_cell_model_must_match_the_arms() -> None:
    arms = [fresh_arm("dual_panda:left"), fresh_arm("dual_panda:right")]
    q0 = [a.random_configuration(np.random.default_rng(0), margin=0.3) for a in arms]
    with pytest.raises(InvalidParameterError, match="no joint"):
        CompiledCellController(arms, DT, q0, cell_model=pin.buildModelFromUrdf(str(qprate.model_path("panda"))))
    other = pin.buildModelFromUrdf(str(qprate.model_path("dual_panda")))
    other.jointPlacements[1] = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.01])) * other.jointPlacements[1]
    with pytest.raises(InvalidParameterError, match="differs"):
        CompiledCellController(arms, DT, q0, cell_model=other)


def _active_steps(arm: Arm, rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    probe = QPResolver()
    while len(out) < n:
        q = arm.random_configuration(rng, margin=0.05)
        xdot = rng.normal(size=6) * 3.0
        arm.update(q)
        problem = probe.build(arm, arm.task(xdot), q, DT)[0]
        x = np.linalg.solve(problem.P, -problem.q)
        if np.any(x < problem.lb) or np.any(x > problem.ub):
            out.append((q, xdot))
    return out


@pytest.mark.parametrize("name", ARMS[:2])
def test_rejected_answers_take_the_straightforward_path(name: str) -> None:
    """An iteration cap of zero rejects every constrained answer: same fallback as FastQPResolver."""
    arm, ref_arm = fresh_arm(name), fresh_arm(name)
    rng = np.random.default_rng(13)
    fast = FastQPResolver(max_iter=0)
    ctl = CompiledRateController(arm, DT, arm.random_configuration(rng, margin=0.3), FastQPResolver(max_iter=0))
    for q, xdot in _active_steps(ref_arm, rng, 30):
        ref_arm.update(q)
        ref = fast.resolve(ref_arm, ref_arm.task(xdot), q, DT)
        ctl.reset(q)
        res = ctl.step(xdot)
        assert res.path is ref.path is Path.FALLBACK_REFERENCE
        assert res.fallback is not None and res.fallback.failure.startswith("status max_iter")
        np.testing.assert_allclose(res.qdot, ref.qdot, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.q_cmd, q + ref.qdot * DT, rtol=0, atol=1e-15)
    # after the trouble, a free step is the kernel's again
    ctl.reset(arm.random_configuration(rng, margin=0.3))
    assert ctl.step(np.full(6, 1e-3)).path is Path.QP


def test_hessian_not_positive_definite_takes_the_straightforward_path() -> None:
    """A Hessian that is not positive definite never reaches DAQP.

    Zero rotation weights and no damping: H is singular (the minimiser is not unique) outside
    the singular neighbourhood; the kernel leaves those steps to QPResolver and its backend.
    """
    arm, ref_arm = fresh_arm("panda"), fresh_arm("panda")
    kw = {"task_weights": np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]), "nullspace_weight": 1e-2}
    rng = np.random.default_rng(2)
    general = QPResolver(**kw)
    ctl = CompiledRateController(arm, DT, arm.random_configuration(rng, margin=0.3), FastQPResolver(**kw))
    n_singular_h = 0
    for _ in range(40):
        q = arm.random_configuration(rng, margin=0.1)
        xdot = rng.normal(size=6) * 0.1
        ref_arm.update(q)
        task = ref_arm.task(xdot)
        problem = general.build(ref_arm, task, q, DT)[0]
        ref = general.resolve(ref_arm, task, q, DT)
        ctl.reset(q)
        res = ctl.step(xdot)
        eig = np.linalg.eigvalsh(problem.P)
        if eig[0] < 1e-9 * eig[-1]:
            n_singular_h += 1
            assert res.fallback is not None, "a singular Hessian must not reach DAQP"
            assert res.path is ref.path is Path.QP
            # the minimiser is not unique (each ProxQP answer depends on its warm start): compare
            # the cost, and feasibility
            costs = [float(0.5 * x @ problem.P @ x + problem.q @ x) for x in (res.qdot, ref.qdot)]
            assert costs[0] == pytest.approx(costs[1], abs=1e-8)
            assert np.all(res.qdot >= problem.lb - 1e-9) and np.all(res.qdot <= problem.ub + 1e-9)
        else:  # inside the singular neighbourhood the damping makes H positive definite
            assert res.fallback is None and res.path is Path.QP
            np.testing.assert_allclose(res.qdot, exact(problem), rtol=0, atol=1e-8)
    assert n_singular_h >= 20


def test_bad_input_raises_named_errors_and_changes_nothing() -> None:
    arm = fresh_arm("panda")
    q0 = arm.random_configuration(np.random.default_rng(1), margin=0.3)
    ctl = CompiledRateController(arm, DT, q0)
    ctl.step(np.full(6, 0.05))
    state = (ctl.q_cmd, ctl.qdot, arm.q)
    cases = [
        (np.zeros(5), InputShapeError, "xdot_mrf"),
        (np.zeros((6, 1)), InputShapeError, "xdot_mrf"),
        ("abcdef", InputShapeError, "xdot_mrf"),
        (None, InputShapeError, "xdot_mrf"),
        (np.array([0, 0, np.nan, 0, 0, 0]), NonFiniteInputError, "xdot_mrf"),
        (np.array([0, 0, 0, np.inf, 0, 0]), NonFiniteInputError, "xdot_mrf"),
    ]
    for bad, err, field in cases:
        with pytest.raises(err, match=field):
            ctl.step(bad)
        assert all(np.array_equal(a, b) for a, b in zip((ctl.q_cmd, ctl.qdot, arm.q), state, strict=True))
    for bad_q, err in ((np.full(7, np.nan), NonFiniteInputError), (np.zeros(6), InputShapeError)):
        with pytest.raises(err, match="q_measured"):
            ctl.step(np.zeros(6), q_measured=bad_q)
        assert all(np.array_equal(a, b) for a, b in zip((ctl.q_cmd, ctl.qdot, arm.q), state, strict=True))
    with pytest.raises(FrameError, match="allowed"):
        ctl.step(np.zeros(6), coords="tool")  # type: ignore[arg-type]
    assert all(np.array_equal(a, b) for a, b in zip((ctl.q_cmd, ctl.qdot, arm.q), state, strict=True))
    # a list, an int array and a non-contiguous view are accepted and give the same step
    ref = CompiledRateController(fresh_arm("panda"), DT, ctl.q_cmd)
    ctl.reset(state[0], state[1])
    ref.reset(state[0], state[1])
    twist = np.arange(12, dtype=float)[::2] * 0.01
    np.testing.assert_array_equal(ctl.step(list(twist)).qdot, ref.step(twist.copy()).qdot)
    # construction
    with pytest.raises(InvalidParameterError, match="dt"):
        CompiledRateController(arm, 0.0, q0)
    with pytest.raises(JointLimitError, match="q0"):
        CompiledRateController(arm, DT, arm.q_max + 0.1)
    with pytest.raises(InvalidParameterError, match="identity metric"):
        CompiledRateController(arm, DT, q0, FastQPResolver(energy=JointRateEnergy(np.ones(7))))
    with pytest.raises(InvalidParameterError, match="FastQPResolver"):
        CompiledRateController(arm, DT, q0, QPResolver())  # type: ignore[arg-type]
    with pytest.raises(NonFiniteInputError, match="qdot0"):
        ctl.reset(q0, np.full(7, np.nan))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), dt=st.floats(1e-4, 0.05), scale=st.sampled_from([0.05, 0.5, 5.0]),
       name=st.sampled_from(ARMS[:2]))
def test_limits_hold_after_integration(seed: int, dt: float, scale: float, name: str) -> None:
    arm = get_arm(name)
    rng = np.random.default_rng(seed)
    ctl = CompiledRateController(arm, dt, arm.random_configuration(rng),
                                 FastQPResolver(acceleration_limits=np.full(arm.nv, 30.0)))
    for _ in range(40):
        res = ctl.step(rng.normal(size=6) * scale)
        assert np.all(res.q_cmd >= arm.q_min - 1e-9) and np.all(res.q_cmd <= arm.q_max + 1e-9)
        assert np.all(np.abs(res.qdot) <= arm.v_max * (1 + 1e-12))
        assert np.all(np.isfinite(res.qdot))


def test_steady_state_allocates_nothing_new() -> None:
    arm = fresh_arm("panda")
    kw = {"objectives": (Manipulability(0.2),), "acceleration_limits": np.full(7, 20.0)}
    ctl = CompiledRateController(arm, DT, arm.random_configuration(np.random.default_rng(0), margin=0.3),
                                 FastQPResolver(**kw))

    def run(n: int, k0: int) -> None:
        for k in range(k0, k0 + n):
            ctl.step(np.sin(0.01 * k + np.arange(6)) * 0.8)

    run(300, 0)
    ids = (id(ctl.result), id(ctl._kernel), id(ctl.H), id(ctl.lb), id(ctl.result.qdot))
    tracemalloc.start()
    run(300, 300)
    first = tracemalloc.get_traced_memory()[0]
    run(2000, 600)
    second = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    assert (id(ctl.result), id(ctl._kernel), id(ctl.H), id(ctl.lb), id(ctl.result.qdot)) == ids
    assert second - first < 4_000, (first, second)  # bytes over 2000 steps


def test_general_controller_agrees_over_a_trajectory() -> None:
    """Against RateController + QPResolver (ProxQP, polished): the library's reference QP path."""
    arm, ref_arm = fresh_arm("panda"), fresh_arm("panda")
    q0 = arm.random_configuration(np.random.default_rng(4), margin=0.3)
    slow = RateController(ref_arm, QPResolver(), DT, q0)
    ctl = CompiledRateController(arm, DT, q0)
    for k in range(300):
        xdot = np.cos(0.02 * k + np.arange(6)) * 0.7
        a, b = slow.step(xdot), ctl.step(xdot)
        assert b.path is a.solution.path
        np.testing.assert_allclose(b.q_cmd, a.q_cmd, rtol=0, atol=1e-8)
