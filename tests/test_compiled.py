"""The compiled step (:class:`~qprate.qp.compiled.CompiledEngine`) against its Python oracle.

The oracle is :mod:`qprate.qp.spec` (``docs/qp.md``): :meth:`QPResolver.build` gives the QP of
a step and an exact active-set solve of it (quadprog, then the KKT system of its active set
solved with ``numpy.linalg.solve`` and checked) gives the rates. The compiled kernel must
assemble the same QP (1e-10 relative) and return its exact solution (1e-8 relative to
``max(1, |x|_inf)``), with bounds active and inactive, inside and outside the singular
neighbourhood, in every task axis choice, with MRF offsets, objectives, non-unit task weights,
``rho`` and acceleration limits. The reference mode, the coupled and the distributed cell, the
general path taken for rejected answers and Hessians that are not positive definite, bad
inputs, and the joint limits after integration are checked too.
"""

from __future__ import annotations

import functools
import zlib

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import qprate
from qprate import Arm, Path, QPResolver, RateController
from qprate.errors import FrameError, InputShapeError, InvalidParameterError, JointLimitError, NonFiniteInputError
from qprate.multiarm import Cell, CoupledCellController, DistributedCellController
from qprate.objectives import JointLimitDistance, Manipulability, combined_gradient
from qprate.qp import spec
from qprate.qp.compiled import CompiledEngine, kernel_module
from qprate.resolvers import ReferenceResolver
from qprate.solvers import QPProblem
from tests.oracle import erd_file, exact_solve, kkt_violation

ARMS = ("panda", "puma560", "dual_panda:left_", "ur5")
COORDS = ("world", "base", "wrist", "crf", "mrf")
#: a frame after the first joint of each arm, for a CRF that moves
CRF_FRAME = {"panda": "link2", "puma560": "link2", "dual_panda:left_": "left_link2", "ur5": "upper_arm_link"}
PROBLEM_TOL = 1e-10  # assembled QP, relative
EXACT_TOL = 1e-8  # rates, relative to max(1, |x|_inf)
REFERENCE_TOL = 1e-10
THRESHOLD = 0.04


# ---------------------------------------------------------------------------- arms and oracle
def new_arm(name: str) -> Arm:
    """A fresh arm: a shipped model (``"model"`` or ``"model:prefix"``) or the example-robot-data UR5."""
    if name == "ur5":
        return Arm.from_file(erd_file("ur_description/urdf/ur5_robot.urdf"), "base_link", "wrist_3_link", name="ur5")
    model, _, prefix = name.partition(":")
    return qprate.load_arm(model, prefix)


@functools.cache
def arm_pair(name: str) -> tuple[Arm, Arm]:
    """Two arms of ``name``: one for the controller, one for the oracle (per process)."""
    return new_arm(name), new_arm(name)


def seeded(*parts: object) -> np.random.Generator:
    """A generator whose seed depends on ``parts`` only (stable across processes)."""
    return np.random.default_rng(zlib.crc32("/".join(map(str, parts)).encode()))


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    """``|a - b|_inf / max(1, |b|_inf)``."""
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def assert_same_problem(got: QPProblem, want: QPProblem) -> float:
    """The compiled step's QP equals the spec's (1e-10 relative); returns the largest relative difference."""
    errs = [rel_err(got.P, want.P), rel_err(got.q, want.q), rel_err(got.lb, want.lb), rel_err(got.ub, want.ub)]
    assert max(errs) <= PROBLEM_TOL, errs
    return max(errs)


def has_active_bound(problem: QPProblem, x: np.ndarray) -> bool:
    assert problem.lb is not None and problem.ub is not None
    tol = 1e-9 * np.maximum(1.0, np.abs(problem.lb))
    return bool(np.any(x <= problem.lb + tol) or np.any(x >= problem.ub - tol))


def sigma_min_of(arm: Arm, q: np.ndarray) -> float:
    arm.update(q)
    return float(np.linalg.svd(arm.jacobian("world"), compute_uv=False)[-1])


def singular_configuration(arm: Arm, rng: np.random.Generator, inside: bool,
                           at_limit: tuple[bool, float] | None = None) -> tuple[np.ndarray, int]:
    """A configuration with ``sigma_min`` below (``inside``) or above the threshold.

    ``at_limit = (lower, gap)`` puts a random joint ``gap`` inside its lower or upper limit;
    returns the configuration and that joint (-1 for none).
    Exactly rank-deficient Jacobians are left to :func:`test_exactly_rank_deficient_jacobians`.
    """
    for _ in range(1000):
        q = arm.random_configuration(rng, margin=0.05)
        if inside:
            if arm.nv == 6:  # joint 5 near 0 aligns the axes of joints 4 and 6
                q[4] = rng.uniform(-0.03, 0.03)
            else:  # Panda: elbow near straight, joint 6 near 0
                q[3] = arm.q_max[3] - rng.uniform(0.0, 0.05)
                q[5] = rng.uniform(max(arm.q_min[5], -0.015), 0.03)
        i = -1
        if at_limit is not None:
            lower, gap = at_limit
            i = int(rng.integers(arm.nv))
            q[i] = arm.q_min[i] + gap if lower else arm.q_max[i] - gap
        s = sigma_min_of(arm, q)
        if (inside and 1e-6 < s < THRESHOLD) or (not inside and s > 1.2 * THRESHOLD):
            return q, i
    raise AssertionError("no configuration found")


SETTINGS = ("plain", "weights", "objectives", "accel", "all")


def resolver_kwargs(arm: Arm, setting: str) -> dict:
    """The QPResolver settings of a named case."""
    weights = np.array([1.0, 2.0, 0.5, 0.3, 0.3, 1.5])
    objectives = (Manipulability(0.3), JointLimitDistance(0.5))
    accel = np.full(arm.nv, 40.0)
    return {
        "plain": {},
        "weights": {"task_weights": weights, "rho": 1e-3, "nullspace_weight": 0.1},
        "objectives": {"objectives": objectives},
        "accel": {"acceleration_limits": accel},
        "all": {"task_weights": weights, "rho": 2e-3, "objectives": objectives, "acceleration_limits": accel,
                "nullspace_weight": 0.05},
    }[setting]


def define_frames(arms: tuple[Arm, ...], name: str, coords: str, rng: np.random.Generator, offset: bool) -> None:
    """The same MRF (an offset from the wrist or the wrist itself) and CRF on every arm."""
    mrf = pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-1, 1, 3)), rng.uniform(-0.15, 0.15, 3)) if offset \
        else pin.SE3.Identity()
    crf: pin.SE3 | str = CRF_FRAME[name] if (coords == "crf" and rng.random() < 0.5) else \
        pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-1, 1, 3)), rng.uniform(-0.5, 0.5, 3))
    for a in arms:
        a.set_mrf(mrf)
        a.set_crf(crf)


# ---------------------------------------------------------------------------- QP mode, one arm
SCENARIOS = ("free", "active", "singular", "singular_active")


def mrf_command(arm: Arm, wrist_world: np.ndarray, coords: str) -> np.ndarray:
    """The MRF twist in ``coords`` axes whose Eq. 1 wrist twist is ``wrist_world`` (World axes; arm updated)."""
    r = arm.world_T_wrist.rotation @ arm.wrist_T_mrf.translation
    v, w = wrist_world[:3], wrist_world[3:]
    rot = arm.rotation_to(coords)
    return np.concatenate([rot @ (v + np.cross(w, r)), rot @ w])


def scenario_step(arm: Arm, scenario: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """Configuration, wrist twist (World axes) and dt of a step of the scenario (``arm`` left updated there)."""
    singular = scenario.startswith("singular")
    if scenario in ("free", "singular"):
        q = singular_configuration(arm, rng, inside=singular)[0]
        x = rng.normal(size=6) * rng.choice([1e-4, 1e-3, 5e-3])
        return q, x, 0.01
    lower = bool(rng.random() < 0.5)
    q, i = singular_configuration(arm, rng, singular, (lower, float(rng.choice([0.0, rng.uniform(0.0, 1e-4)]))))
    d = rng.uniform(-1.0, 1.0, arm.nv) * arm.v_max * 3.0
    d[i] = (-1.0 if lower else 1.0) * 3.0 * arm.v_max[i]
    return q, arm.jacobian("world") @ d, float(rng.choice([1e-3, 2e-3]))


@settings(max_examples=120, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 2**31 - 1), name=st.sampled_from(ARMS), coords=st.sampled_from(COORDS),
       setting=st.sampled_from(SETTINGS), scenario=st.sampled_from(SCENARIOS), offset=st.booleans())
def test_compiled_step_is_the_exact_solution_of_the_spec_qp(seed: int, name: str, coords: str, setting: str,
                                                             scenario: str, offset: bool) -> None:
    arm, ref = arm_pair(name)
    rng = np.random.default_rng(seed)
    define_frames((arm, ref), name, coords, rng, offset)
    kw = resolver_kwargs(arm, setting)
    oracle = QPResolver(**kw)
    q, x_world, dt = scenario_step(ref, scenario, rng)
    # the command in the task axes
    xdot = mrf_command(ref, x_world, coords)
    prev = rng.uniform(-1.0, 1.0, arm.nv) * arm.v_max * rng.choice([0.0, 0.01]) if "acceleration_limits" in kw \
        else np.zeros(arm.nv)
    ctl = RateController(arm, QPResolver(**kw), dt, q)
    ctl.reset(q, prev)
    r = ctl.step(xdot, coords)
    engine = ctl.engine
    assert isinstance(engine, CompiledEngine) and engine.last_code == 0, (engine.last_code, engine.kernel.fail_kind)
    assert r.solution.path is Path.QP
    ref.update(q)
    task = ref.task(xdot, coords)
    problem, report, sigma_min, damping = oracle.build(ref, task, q, dt, prev if "acceleration_limits" in kw else None)
    assert_same_problem(engine.last_problem(), problem)
    x = exact_solve(problem)
    assert rel_err(r.qdot, x) <= EXACT_TOL
    # the scenario holds
    assert (sigma_min < THRESHOLD) == scenario.startswith("singular")
    if scenario.endswith("active"):
        assert has_active_bound(problem, x)
    # the report and the integration
    sol = r.solution
    assert abs(sol.sigma_min - sigma_min) <= 1e-10 * max(1.0, sigma_min)
    assert abs(sol.damping - damping) <= 1e-10
    assert sol.singular == (sigma_min < THRESHOLD)
    np.testing.assert_array_equal(sol.bounds.recovering, report.recovering)
    np.testing.assert_array_equal(sol.bounds.acceleration_dropped, report.acceleration_dropped)
    np.testing.assert_array_equal(r.q_cmd, np.clip(q + r.qdot * dt, arm.q_min, arm.q_max))
    assert np.all(r.qdot >= problem.lb) and np.all(r.qdot <= problem.ub)


@pytest.mark.parametrize("mode", ["qp", "reference"])
@pytest.mark.parametrize("name", ["ur5", "puma560"])
def test_exactly_rank_deficient_jacobians(name: str, mode: str) -> None:
    """Joint 5 exactly 0 (axes of joints 4 and 6 aligned, a singular value at rounding level).

    The kernel serves these steps (its Jacobi SVD converges) and gives the exact rates.
    """
    arm, ref = arm_pair(name)
    define_frames((arm, ref), name, "world", seeded("rank", name), False)
    rng = seeded("rank deficient", name, mode)
    worst = 0.0
    codes = []
    for _ in range(10):
        q = arm.random_configuration(rng, margin=0.05)
        q[4] = 0.0
        x = rng.normal(size=6) * 0.05
        res = QPResolver() if mode == "qp" else ReferenceResolver()
        ctl = RateController(arm, res, 0.01, q)
        r = ctl.step(x, "world")
        codes.append(ctl.engine.last_code)
        ref.update(q)
        task = ref.task(x, "world")
        assert np.linalg.svd(task.jacobian, compute_uv=False)[-1] < 1e-14
        if mode == "qp":
            want = exact_solve(QPResolver().build(ref, task, q, 0.01)[0])
        else:
            want = spec.velocity_scaled(spec.reference_rates(task.jacobian, task.target, None, THRESHOLD)[0],
                                        np.asarray(ref.v_max))[0]
        worst = max(worst, rel_err(r.qdot, want))
    print(f"[{name}, {mode}] joint 5 = 0: kernel codes {sorted(set(codes))}, max rate error {worst:.1e}")
    assert worst <= (EXACT_TOL if mode == "qp" else REFERENCE_TOL)
    assert codes == [0] * len(codes), "the kernel rejected exactly rank-deficient steps (codes: 3 = SVD failed)"


@pytest.mark.parametrize("name", ARMS)
def test_compiled_trajectory_matches_spec_every_step(name: str) -> None:
    """Closed loop through limits and singular regions: every step is the exact solution; figures printed."""
    arm, ref = arm_pair(name)
    rng = seeded("trajectory", name)
    define_frames((arm, ref), name, "crf", rng, True)
    arm.set_crf(CRF_FRAME[name])
    ref.set_crf(CRF_FRAME[name])
    kw = resolver_kwargs(arm, "all")
    oracle = QPResolver(**kw)
    dt = 0.01
    q0 = arm.random_configuration(rng, margin=0.3)
    ctl = RateController(arm, QPResolver(**kw), dt, q0)
    worst_p = worst_x = 0.0
    n_active = n_singular = 0
    for k in range(150):
        xdot = np.sin(0.05 * k + np.arange(6)) * 0.6
        q, prev = ctl.q_cmd, ctl.qdot
        r = ctl.step(xdot, "crf")
        ref.update(q)
        problem, _, smin, _ = oracle.build(ref, ref.task(xdot, "crf"), q, dt, prev)
        assert ctl.engine.last_code == 0
        worst_p = max(worst_p, assert_same_problem(ctl.engine.last_problem(), problem))
        x = exact_solve(problem)
        worst_x = max(worst_x, rel_err(r.qdot, x))
        n_active += has_active_bound(problem, x)
        n_singular += smin < THRESHOLD
    print(f"[{name}] trajectory: max QP difference {worst_p:.1e}, max rate error {worst_x:.1e}, "
          f"{n_active} steps with a bound active, {n_singular} singular")
    assert worst_x <= EXACT_TOL
    assert n_active >= 10


# ---------------------------------------------------------------------------- reference mode
@settings(max_examples=80, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 2**31 - 1), name=st.sampled_from(ARMS), coords=st.sampled_from(COORDS),
       singular=st.booleans(), objectives=st.booleans(), big=st.booleans())
def test_reference_mode_is_spec_reference_rates(seed: int, name: str, coords: str, singular: bool, objectives: bool,
                                               big: bool) -> None:
    arm, ref = arm_pair(name)
    rng = np.random.default_rng(seed)
    define_frames((arm, ref), name, coords, rng, bool(rng.random() < 0.5))
    objs = (Manipulability(0.3), JointLimitDistance(0.5)) if objectives else ()
    q = singular_configuration(ref, rng, inside=singular)[0]
    xdot = rng.normal(size=6) * (3.0 if big else 0.05)
    ctl = RateController(arm, ReferenceResolver(objectives=objs), 0.01, q)
    r = ctl.step(xdot, coords)
    ref.update(q)
    task = ref.task(xdot, coords)
    z = combined_gradient(objs, ref) if objs else None
    raw, path, _ = spec.reference_rates(task.jacobian, task.target, z, THRESHOLD)
    want, scale = spec.velocity_scaled(raw, np.asarray(ref.v_max))
    assert rel_err(r.qdot, want) <= REFERENCE_TOL
    assert r.solution.path is path
    assert path is (Path.SVD if singular else (Path.LU if arm.nv == 6 else Path.PINV))
    assert r.solution.scaling == pytest.approx(scale, rel=1e-10)
    np.testing.assert_array_equal(r.q_cmd, q + r.qdot * 0.01)


def test_reference_mode_paths_at_exact_singularity() -> None:
    """UR5 and PUMA with the wrist exactly singular (rank loss kept out by the rank rule), and all three paths."""
    seen = set()
    worst = 0.0
    for name in ("ur5", "puma560", "panda"):
        arm, ref = arm_pair(name)
        define_frames((arm, ref), name, "world", seeded("refexact", name), False)
        rng = seeded("reference paths", name)
        for k in range(30):
            q = singular_configuration(ref, rng, inside=k % 2 == 0)[0]
            if k % 4 == 0 and arm.nv == 6:
                q[4] = 0.0
            xdot = rng.normal(size=6) * 0.1
            r = RateController(arm, ReferenceResolver(), 0.01, q).step(xdot, "world")
            ref.update(q)
            raw, path, _ = spec.reference_rates(ref.jacobian("world"), ref.task(xdot, "world").target, None, THRESHOLD)
            want = spec.velocity_scaled(raw, np.asarray(ref.v_max))[0]
            worst = max(worst, rel_err(r.qdot, want))
            assert r.solution.path is path
            seen.add(path)
    print(f"reference mode: max relative error {worst:.1e} over LU / PINV / SVD")
    assert worst <= REFERENCE_TOL
    assert seen == {Path.LU, Path.PINV, Path.SVD}


# ---------------------------------------------------------------------------- cells
Q_LEFT = np.array([-0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8])
Q_RIGHT = np.array([0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8])


def dual_cell(limits_right: tuple[np.ndarray, np.ndarray] | None = None) -> Cell:
    """A grasped dual_panda cell, MRF midway between the wrists with World axes."""
    left = qprate.load_arm("dual_panda", "left_")
    right = qprate.Arm.from_file(qprate.model_path("dual_panda"), "right_base", "right_wrist", name="right",
                                 position_limits=limits_right)
    cell = Cell([left, right])
    cell.update([Q_LEFT, Q_RIGHT])
    mid = 0.5 * (left.world_T_wrist.translation + right.world_T_wrist.translation)
    cell.grasp(pin.SE3(np.eye(3), mid))
    return cell


def narrow_right_limits() -> tuple[np.ndarray, np.ndarray]:
    arm = qprate.load_arm("dual_panda", "right_")
    lo, hi = arm.q_min.copy(), arm.q_max.copy()
    lo[[1, 3]], hi[[1, 3]] = Q_RIGHT[[1, 3]] - 0.002, Q_RIGHT[[1, 3]] + 0.002
    return lo, hi


@pytest.mark.parametrize("bounded", [False, True])
def test_coupled_cell_is_exact_solution_of_its_stacked_qp(bounded: bool) -> None:
    cell = dual_cell(narrow_right_limits() if bounded else None)
    kw = {"objectives": (Manipulability(0.2),), "task_weights": np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])}
    ctl = CoupledCellController(cell, 0.01, [Q_LEFT, Q_RIGHT], resolver=QPResolver(**kw))
    oracle = QPResolver(**kw)
    rng = seeded("coupled", bounded)
    worst_x = worst_p = worst_eq = 0.0
    n_active = 0
    for _ in range(40):
        xdot = np.array([0.05, 0.0, -0.03, 0.0, 0.0, 0.0]) if bounded else rng.normal(size=6) * 0.02
        q = ctl.q_cmd
        ctl.update()
        plan = ctl.solve(xdot, "world")
        assert plan.method == "coupled"
        problem = ctl.last_problem
        assert problem is not None and problem.A is not None and problem.A.shape == (6, 14)
        # the stacked QP is the spec's: per-arm blocks, closed-chain rows
        blocks = [oracle.build(a, a.task(xdot, "world"), qi, 0.01)[0] for a, qi in zip(cell.arms, q, strict=True)]
        jm = [spec.mrf_shift(a.world_T_wrist.rotation @ a.wrist_T_mrf.translation) @ a.jacobian("world")
              for a in cell.arms]
        want = spec.stacked_qp(blocks, spec.closed_chain_rows(jm))
        worst_p = max(worst_p, assert_same_problem(problem, want), rel_err(problem.A, want.A))
        x = exact_solve(want)
        got = np.concatenate(plan.qdot)
        worst_x = max(worst_x, rel_err(got, x))
        worst_eq = max(worst_eq, float(np.max(np.abs(want.A @ got))))
        n_active += has_active_bound(want, x)
        res = ctl.commit()
        np.testing.assert_array_equal(np.concatenate(res.q_cmd),
                                      np.clip(np.concatenate(q) + got * 0.01,
                                              np.concatenate([a.q_min for a in cell.arms]),
                                              np.concatenate([a.q_max for a in cell.arms])))
    print(f"coupled cell (bounded={bounded}): max QP difference {worst_p:.1e}, max rate error {worst_x:.1e}, "
          f"max equality residual {worst_eq:.1e}, {n_active} steps with a bound active")
    assert worst_x <= EXACT_TOL
    assert worst_eq <= 1e-9
    assert (n_active >= 30) if bounded else (n_active == 0)


def test_distributed_cell_equals_two_single_arm_controllers() -> None:
    cell = dual_cell()
    kw = {"objectives": (Manipulability(0.2),), "acceleration_limits": np.full(7, 30.0), "rho": 1e-3}
    dist = DistributedCellController(cell, QPResolver(**kw), 0.01, [Q_LEFT, Q_RIGHT])
    singles = []
    for i, q0 in enumerate((Q_LEFT, Q_RIGHT)):
        a = new_arm("dual_panda:left_") if i == 0 else Arm.from_file(qprate.model_path("dual_panda"), "right_base",
                                                                     "right_wrist", name="right")
        a.set_mrf(cell.arms[i].wrist_T_mrf)
        crf = cell.arms[i].crf_frame
        a.set_crf(crf if crf is not None else cell.arms[i].crf_fixed_pose)
        singles.append(RateController(a, QPResolver(**kw), 0.01, q0))
    worst = 0.0
    n_active = 0
    for k in range(200):
        xdot = np.sin(0.03 * k + np.arange(6)) * np.array([0.2, 0.2, 0.2, 0.8, 0.8, 0.8])
        coords = COORDS[k % 5]
        rd = dist.step(xdot, coords)
        for i, s in enumerate(singles):
            rs = s.step(xdot, coords)
            worst = max(worst, float(np.max(np.abs(rs.qdot - rd.qdot[i]))),
                        float(np.max(np.abs(rs.q_cmd - rd.q_cmd[i]))))
            n_active += bool(rs.solution.active_bounds)
    print(f"distributed cell vs single-arm controllers: max difference {worst:.1e} over 200 steps, "
          f"{n_active} arm-steps with a bound active")
    assert worst <= 1e-12
    assert n_active >= 10


# ---------------------------------------------------------------------------- the general path
def rebuild_kernel(engine: CompiledEngine, max_iter: int) -> None:
    """Give ``engine`` a kernel with the same settings and an iteration cap of ``max_iter``."""
    r, k = engine.resolver, kernel_module()
    a_max = r.acceleration_limits
    engine.kernel = k.RateKernel(
        tuple(a.nv for a in engine.arms), engine.q_min, engine.q_max, engine.v_max,
        None if a_max is None else np.tile(np.asarray(a_max, dtype=float), len(engine.arms)),
        np.asarray(r.task_weights, dtype=float), float(r.nullspace_weight), float(r.rho), float(r.singular_threshold),
        float(r.verify_tol), int(max_iter), engine.plan_qdot, engine.lb, engine.ub, engine.H, engine.g, engine.flags,
        engine.info, None, k.MODE_QP, False, task_jacobians=engine.jt, committed=engine.qdot)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_rejected_kernel_answers_take_the_general_path_and_are_exact(name: str) -> None:
    """A kernel with an iteration cap of 0 rejects every answer DAQP must give: the general path serves it.

    Steps whose unconstrained minimiser lies inside the box are solved without DAQP, so only
    steps with an active bound are used here.
    """
    arm, ref = arm_pair(name)
    define_frames((arm, ref), name, "world", seeded("reject", name), False)
    rng = seeded("rejected", name)
    kw = resolver_kwargs(arm, "all")
    oracle = QPResolver(**kw)
    worst = 0.0
    for k in range(16):
        q, x_world, dt = scenario_step(ref, ("active", "singular_active")[k % 2], rng)
        ctl = RateController(arm, QPResolver(**kw), dt, q)
        rebuild_kernel(ctl.engine, 0)
        r = ctl.step(x_world, "world")
        assert ctl.engine.last_code == kernel_module().REJECTED
        assert ctl.engine.kernel.fail_kind == kernel_module().FAIL_STATUS
        assert r.solution.path is Path.QP and r.solution.qp is not None and r.solution.qp.backend != "compiled"
        ref.update(q)
        problem = oracle.build(ref, ref.task(x_world, "world"), q, dt, np.zeros(arm.nv))[0]
        worst = max(worst, rel_err(r.qdot, exact_solve(problem)))
        np.testing.assert_array_equal(r.q_cmd, np.clip(q + r.qdot * dt, arm.q_min, arm.q_max))
    print(f"[{name}] rejected kernel answers, general path: max rate error {worst:.1e}")
    assert worst <= EXACT_TOL


@pytest.mark.parametrize("case", ["zero_weights", "zero_rotation_weights", "tiny_mu"])
def test_hessian_not_positive_definite_takes_the_general_path(case: str) -> None:
    """Zero task weights with rho = 0, or a negligible null-space weight: never given to DAQP; still optimal.

    Where the minimiser is not unique (a singular Hessian) the answer is checked for optimality
    (KKT conditions and the optimal cost), elsewhere against the exact minimiser.
    """
    kw = {"zero_weights": {"task_weights": np.zeros(6), "objectives": (JointLimitDistance(0.5),)},
          "zero_rotation_weights": {"task_weights": np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])},
          "tiny_mu": {"nullspace_weight": 1e-14}}[case]
    arm, ref = arm_pair("panda")
    define_frames((arm, ref), "panda", "world", seeded("npd", case), False)
    rng = seeded("not pd", case)
    oracle = QPResolver(**kw)
    worst_kkt = worst_cost = worst_task = 0.0
    n_npd = n_active = 0
    for k in range(20):
        q, x_world, dt = scenario_step(ref, ("free", "active")[k % 2], rng)
        ctl = RateController(arm, QPResolver(**kw), dt, q)
        r = ctl.step(x_world, "world")
        ref.update(q)
        problem, _, smin, _ = oracle.build(ref, ref.task(x_world, "world"), q, dt)
        code = ctl.engine.last_code
        assert code in (0, kernel_module().NOT_PD, kernel_module().REJECTED)
        assert r.solution.path is Path.QP
        if code == 0 and case != "tiny_mu":  # inside the singular neighbourhood the damping makes H positive definite
            assert smin < THRESHOLD
            assert rel_err(r.qdot, exact_solve(problem)) <= EXACT_TOL
            continue
        n_npd += code != 0
        scale = max(1.0, float(np.max(np.abs(problem.q))))
        worst_kkt = max(worst_kkt, kkt_violation(problem, r.qdot) / scale)
        # optimal cost: the exact minimiser of a slightly regularised problem bounds it from above
        reg = QPProblem(problem.P + 1e-11 * np.eye(arm.nv), problem.q, lb=problem.lb, ub=problem.ub)
        xr = exact_solve(reg)
        c_got, c_opt = (float(0.5 * x @ problem.P @ x + problem.q @ x) for x in (r.qdot, xr))
        worst_cost = max(worst_cost, (c_got - c_opt) / max(1.0, abs(c_opt)))
        # the task part is unique for positive task weights (no bound active)
        if case != "zero_weights" and not has_active_bound(problem, xr) and smin >= THRESHOLD:
            w = np.asarray(kw.get("task_weights", np.ones(6)))
            jac = ref.jacobian("world")
            worst_task = max(worst_task, rel_err(w * (jac @ r.qdot), w * (jac @ xr)))
        n_active += has_active_bound(problem, xr)
        assert np.all(r.qdot >= problem.lb) and np.all(r.qdot <= problem.ub)
    print(f"[{case}] not positive definite: {n_npd} steps on the general path ({n_active} with a bound active), "
          f"max KKT violation {worst_kkt:.1e}, max cost excess {worst_cost:.1e}, max task difference {worst_task:.1e}")
    assert n_npd >= 5
    assert worst_kkt <= 1e-8
    assert worst_cost <= 1e-8
    assert worst_task <= EXACT_TOL


# ---------------------------------------------------------------------------- bad input
def _state(ctl: RateController) -> tuple[np.ndarray, ...]:
    e = ctl.engine
    return (ctl.q_cmd, ctl.qdot, ctl.arm.q.copy(), e.plan_qdot.copy(), e.lb.copy(), e.ub.copy(), e.H.copy(),
            e.g.copy(), e.info.copy(), e.flags.copy())


def _unchanged(ctl: RateController, before: tuple[np.ndarray, ...]) -> bool:
    return all(np.array_equal(a, b, equal_nan=True) for a, b in zip(_state(ctl), before, strict=True))


BAD_TWISTS = [
    (np.zeros(5), InputShapeError),
    (np.zeros((6, 1)), InputShapeError),
    (np.zeros((1, 6)), InputShapeError),
    ("abcdef", InputShapeError),
    ("0.1", InputShapeError),
    (None, InputShapeError),
    (True, InputShapeError),
    (np.ones(6, dtype=bool), InputShapeError),
    (np.ones(6, dtype=complex), InputShapeError),
    ([0.1, 0.0, 0.0, 0.0, 0.0, 1j], InputShapeError),
    ([0.1, 0.0, 0.0, None, 0.0, 0.0], InputShapeError),
    (np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0]), NonFiniteInputError),
    (np.array([0.0, 0.0, 0.0, np.inf, 0.0, 0.0]), NonFiniteInputError),
    (np.array([0.0, -np.inf, 0.0, 0.0, 0.0, 0.0], dtype=">f8"), NonFiniteInputError),
    (np.full(12, np.nan)[::2], NonFiniteInputError),
]


@pytest.mark.parametrize("resolver", ["qp", "reference"])
def test_bad_input_raises_named_errors_and_changes_nothing(resolver: str) -> None:
    arm = new_arm("panda")
    q0 = arm.random_configuration(seeded("bad", resolver), margin=0.3)
    res = QPResolver(acceleration_limits=np.full(7, 30.0)) if resolver == "qp" else ReferenceResolver()
    ctl = RateController(arm, res, 0.01, q0)
    ctl.step(np.full(6, 0.05))
    ctl.update()
    ctl.solve(np.full(6, 0.04))
    before = _state(ctl)
    for bad, err in BAD_TWISTS:
        for call in (lambda b: ctl.step(b), lambda b: ctl.solve(b), lambda b: ctl.step(b, "world", ctl.q_cmd)):
            with pytest.raises(err, match="xdot_mrf"):
                call(bad)
            assert _unchanged(ctl, before), repr(bad)
    bad_q = [(np.full(7, np.nan), NonFiniteInputError), (np.zeros(6), InputShapeError), ("q", InputShapeError),
             ([0.1] * 6 + ["a"], InputShapeError), (np.ones(7, dtype=complex), InputShapeError),
             (np.ones(7, bool), InputShapeError),
             (np.full(7, np.inf, dtype=">f8"), NonFiniteInputError)]
    for bad, err in bad_q:
        with pytest.raises(err, match="q_measured"):
            ctl.step(np.zeros(6), q_measured=bad)
        assert _unchanged(ctl, before)
        with pytest.raises(err, match="q_measured"):
            ctl.update(bad)
        assert _unchanged(ctl, before)
    for coords in ("tool", None, 3, "WORLD"):
        with pytest.raises(FrameError, match="allowed"):
            ctl.step(np.zeros(6), coords=coords)  # type: ignore[arg-type]
        assert _unchanged(ctl, before)
    for bad, err in ((np.zeros(6), InputShapeError), (np.full(7, np.nan), NonFiniteInputError),
                     ("x", InputShapeError), (np.ones(7, complex), InputShapeError)):
        with pytest.raises(err, match="qdot"):
            ctl.commit(bad)
        assert _unchanged(ctl, before)
    with pytest.raises(JointLimitError, match="q0"):
        ctl.reset(arm.q_max + 0.1)
    with pytest.raises(NonFiniteInputError, match="qdot0"):
        ctl.reset(q0, np.full(7, np.nan))
    assert _unchanged(ctl, before)
    for dt, err in ((0.0, InvalidParameterError), (-0.01, InvalidParameterError), (np.nan, NonFiniteInputError),
                    ("0.01", InvalidParameterError), (True, InvalidParameterError), (None, InvalidParameterError),
                    (1j, InvalidParameterError)):
        with pytest.raises(err, match="dt"):
            RateController(arm, res, dt, q0)
    with pytest.raises(JointLimitError, match="q0"):
        RateController(arm, res, 0.01, arm.q_min - 1e-9)
    with pytest.raises(InvalidParameterError, match="resolver"):
        RateController(arm, "qp", 0.01, q0)


@pytest.mark.parametrize("resolver", ["qp", "reference"])
def test_byte_order_and_strides_give_exactly_the_native_result(resolver: str) -> None:
    arm_a, arm_b = new_arm("panda"), new_arm("panda")
    q0 = arm_a.random_configuration(seeded("layout", resolver), margin=0.3)
    make = (lambda: QPResolver(objectives=(Manipulability(0.2),))) if resolver == "qp" else ReferenceResolver
    native = RateController(arm_a, make(), 0.01, q0)
    other = RateController(arm_b, make(), 0.01, q0)
    rng = seeded("layout steps", resolver)
    for k in range(30):
        x = rng.normal(size=6) * 0.3
        qm = native.q_cmd + rng.normal(size=7) * 1e-4
        variants = [x.astype(">f8"), np.repeat(x, 2)[::2], np.repeat(x, 3).astype(">f8")[1::3], list(x), tuple(x)]
        qvars = [qm.astype(">f8"), np.repeat(qm, 3)[::3], list(qm)]
        xv, qv = variants[k % len(variants)], qvars[k % len(qvars)]
        a = native.step(x, "crf", qm)
        b = other.step(xv, "crf", qv)
        np.testing.assert_array_equal(b.qdot, a.qdot)
        np.testing.assert_array_equal(b.q_cmd, a.q_cmd)
        # the phases too
        native.update(qm)
        other.update(qv)
        pa, pb = native.solve(x), other.solve(xv)
        np.testing.assert_array_equal(pb.qdot, pa.qdot)
        native.commit(np.asarray(pa.qdot))
        other.commit(np.repeat(np.asarray(pa.qdot), 2)[::2].astype(">f8"))
        np.testing.assert_array_equal(other.q_cmd, native.q_cmd)


# ---------------------------------------------------------------------------- limits after integration
@settings(max_examples=36, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 2**31 - 1), dt=st.one_of(st.sampled_from([1e-3, 1.1]), st.floats(1e-3, 1.1)),
       backend=st.sampled_from(["compiled", "proxqp_dense", "osqp"]), name=st.sampled_from(ARMS),
       scale=st.sampled_from([0.05, 0.5, 5.0]))
def test_limits_hold_exactly_after_integration(seed: int, dt: float, backend: str, name: str, scale: float) -> None:
    arm = arm_pair(name)[0]
    rng = np.random.default_rng(seed)
    q0 = arm.random_configuration(rng)
    i = int(rng.integers(arm.nv))
    q0[i] = arm.q_min[i] if rng.random() < 0.5 else arm.q_max[i]
    accel = np.full(arm.nv, 30.0) if rng.random() < 0.3 else None
    ctl = RateController(arm, QPResolver(backend, acceleration_limits=accel), dt, q0)
    for _ in range(12):
        r = ctl.step(rng.normal(size=6) * scale, "world")
        assert np.all(arm.q_min <= r.q_cmd) and np.all(r.q_cmd <= arm.q_max), (r.q_cmd - arm.q_min, arm.q_max - r.q_cmd)
        assert np.all(np.abs(r.qdot) <= arm.v_max)
        assert np.all(np.isfinite(r.qdot))
