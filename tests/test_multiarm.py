"""Multi-arm cells: shared MRF, distributed and coupled control, re-estimation, load balancing.

Kinematic closed-loop checks (no plant): commanded joint angles are taken as measured, so
every divergence of the MRF seen through the arms comes from the controllers themselves.
"""

from __future__ import annotations

import logging

import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate.errors import (
    CellModeError,
    CellSizeError,
    DuplicateArmError,
    InfeasibleWrenchError,
    InputShapeError,
    NotPositiveDefiniteError,
    QprateError,
)
from qprate.multiarm import (
    Cell,
    CoupledCellController,
    DistributedCellController,
    LoadBalancer,
    grasp_map,
    payload_wrench,
)

DT = 2e-3
#: Left/right start configurations of dual_panda: wrists 0.32 m apart at the same height.
Q_LEFT = np.array([-0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8])
Q_RIGHT = np.array([0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8])
POS_TOL, ANG_TOL = 1e-3, 1e-2


def dual_cell(position_limits_right: tuple[np.ndarray, np.ndarray] | None = None) -> Cell:
    """A grasped dual_panda cell, MRF midway between the wrists with World axes."""
    left = qprate.load_arm("dual_panda", "left_")
    right = qprate.Arm.from_file(qprate.model_path("dual_panda"), "right_base", "right_wrist",
                                 name="right", position_limits=position_limits_right)
    cell = Cell([left, right], position_tolerance=POS_TOL, angle_tolerance=ANG_TOL)
    cell.update([Q_LEFT, Q_RIGHT])
    mid = 0.5 * (left.world_T_wrist.translation + right.world_T_wrist.translation)
    cell.grasp(pin.SE3(np.eye(3), mid))
    return cell


def quad_cell() -> tuple[Cell, list[np.ndarray]]:
    """A grasped quad_panda cell: four wrists around a payload centred at x = 0.8 m."""
    arms = [qprate.load_arm("quad_panda", p) for p in ("a_", "b_", "c_", "d_")]
    q0 = [Q_LEFT, Q_RIGHT, Q_RIGHT, Q_LEFT]  # c, d face the other way (base yaw pi)
    cell = Cell(arms)
    cell.update(q0)
    centre = np.mean([a.world_T_wrist.translation for a in arms], axis=0)
    cell.grasp(pin.SE3(np.eye(3), centre))
    return cell, q0


def smooth_twist(n_steps: int, seed: int, lin: float = 0.04, ang: float = 0.15) -> np.ndarray:
    """``(n_steps, 6)`` smooth random MRF twist: sums of 4 sinusoids of 0.05..0.3 Hz per axis."""
    rng = np.random.default_rng(seed)
    k = 4
    freq = rng.uniform(0.05, 0.3, (k, 6))
    phase = rng.uniform(0.0, 2.0 * np.pi, (k, 6))
    amp = np.array([lin, lin, lin, ang, ang, ang]) / k
    t = np.arange(n_steps) * DT
    return (amp * np.sin(2.0 * np.pi * freq[:, None, :] * t[None, :, None] + phase[:, None, :])).sum(axis=0)


def run(ctl: DistributedCellController | CoupledCellController, twist: np.ndarray) -> dict[str, np.ndarray]:
    """Step through ``twist``; per-step divergence, equality residual and methods."""
    n = twist.shape[0]
    pos, ang, mis = np.empty(n), np.empty(n), np.empty(n)
    methods: set[str] = set()
    qdot = []
    for k in range(n):
        r = ctl.step(twist[k])
        assert r.divergence is not None
        pos[k], ang[k], mis[k] = r.divergence.position, r.divergence.angle, r.twist_mismatch
        methods.add(r.method)
        qdot.append(np.concatenate(r.qdot))
    return {"pos": pos, "ang": ang, "mismatch": mis, "methods": np.array(sorted(methods)), "qdot": np.array(qdot)}


# ---------------------------------------------------------------------------- cell
def test_grasp_gives_zero_divergence_and_mrf_seen_by_each_arm() -> None:
    cell = dual_cell()
    div = cell.divergence()
    print(f"divergence after grasp: {div.position:.2e} m, {div.angle:.2e} rad")
    assert cell.mode == "joint"
    assert div.position < 1e-12 and div.angle < 1e-12
    for i in range(2):
        seen = cell.mrf_seen_by(i)
        assert np.allclose(seen.homogeneous, cell.mrf_seen_by(0).homogeneous, atol=1e-12)
        expected = cell.arms[i].world_T_wrist.actInv(seen)
        assert np.allclose(cell.wrist_T_mrf(i).homogeneous, expected.homogeneous, atol=1e-12)


def test_release_restores_separate_mrfs_and_separate_stepping_matches_single_arms() -> None:
    cell = dual_cell()
    cell.release()
    assert cell.mode == "separate"
    for arm in cell.arms:
        assert np.allclose(arm.wrist_T_mrf.homogeneous, np.eye(4))
    with pytest.raises(CellModeError):
        cell.divergence()
    ctl = DistributedCellController(cell, "qp", DT, [Q_LEFT, Q_RIGHT])
    singles = [qprate.RateController(qprate.load_arm("dual_panda", p), qprate.QPResolver(), DT, q)
               for p, q in (("left_", Q_LEFT), ("right_", Q_RIGHT))]
    twists = np.array([[0.02, 0.0, 0.01, 0.0, 0.1, 0.0], [-0.01, 0.02, 0.0, 0.1, 0.0, -0.1]])
    with pytest.raises(InputShapeError):
        ctl.step(twists[0])  # separate mode needs one twist per arm
    for _ in range(50):
        r = ctl.step(twists)
        for i, s in enumerate(singles):
            assert np.allclose(r.q_cmd[i], s.step(twists[i]).q_cmd, atol=1e-10)
    assert r.divergence is None and np.isnan(r.twist_mismatch)


# ---------------------------------------------------------------------------- distributed, long run
@pytest.mark.parametrize(
    ("resolver", "n"),
    [("qp", 2_500), ("reference", 2_500),
     pytest.param("qp", 10_000, marks=pytest.mark.slow), pytest.param("reference", 10_000, marks=pytest.mark.slow)],
)
def test_distributed_joint_motion_keeps_grasp_consistent(resolver: str, n: int) -> None:
    """10,000 steps in the slow run; 2,500 in the default run."""
    cell = dual_cell()
    ctl = DistributedCellController(cell, resolver, DT, [Q_LEFT, Q_RIGHT])
    twist = smooth_twist(n, seed=1)
    start = cell.mrf_seen_by(0).translation
    out = run(ctl, twist)
    t = np.arange(n) * DT
    slope = np.polyfit(t, out["pos"], 1)[0]
    slope_ang = np.polyfit(t, out["ang"], 1)[0]
    cell.update(ctl.q_cmd)
    moved = np.linalg.norm(cell.mrf_seen_by(0).translation - start)
    print(f"[{resolver}] {n} steps: max divergence {out['pos'].max() * 1e3:.4f} mm, {out['ang'].max():.2e} rad; "
          f"trend {slope * 1e3:.2e} mm/s ({slope * t[-1] * 1e3:.4f} mm over {t[-1]:.0f} s), "
          f"{slope_ang:.2e} rad/s; max twist mismatch {out['mismatch'].max():.1e}; MRF moved {moved:.3f} m")
    assert list(out["methods"]) == ["distributed"]
    assert out["pos"].max() < POS_TOL and out["ang"].max() < ANG_TOL
    # No growing trend beyond the first-order integration drift: well below the tolerances.
    assert abs(slope) * t[-1] < 0.2 * POS_TOL
    assert abs(slope_ang) * t[-1] < 0.2 * ANG_TOL
    assert out["mismatch"].max() < 1e-9  # unbounded: every arm tracks the MRF twist exactly


# ---------------------------------------------------------------------------- coupled
def test_coupled_equality_holds_and_matches_distributed_when_no_bound_active() -> None:
    cell_d, cell_s = dual_cell(), dual_cell()
    dist = DistributedCellController(cell_d, "qp", DT, [Q_LEFT, Q_RIGHT])
    stk = CoupledCellController(cell_s, DT, [Q_LEFT, Q_RIGHT])
    twist = smooth_twist(1000, seed=2)
    worst_eq, worst_dq, worst_q = 0.0, 0.0, 0.0
    for k in range(twist.shape[0]):
        rd, rs = dist.step(twist[k]), stk.step(twist[k])
        assert rs.method == "coupled", rs.failure
        problem = stk.last_problem
        assert problem is not None and problem.n_eq == 6
        x = np.concatenate(rs.qdot)
        worst_eq = max(worst_eq, float(np.max(np.abs(problem.A @ x - problem.b))), rs.twist_mismatch)
        assert not any(s.active_bounds for s in rs.solutions)
        worst_dq = max(worst_dq, float(np.max(np.abs(x - np.concatenate(rd.qdot)))))
        worst_q = max(worst_q, float(np.max(np.abs(np.concatenate(rs.q_cmd) - np.concatenate(rd.q_cmd)))))
    print(f"coupled: max equality residual {worst_eq:.1e}; max |qdot_coupled - qdot_distributed| {worst_dq:.1e} "
          f"rad/s; max |q| difference {worst_q:.1e} rad over 1000 steps")
    assert worst_eq < 1e-9
    assert worst_dq < 1e-8 and worst_q < 1e-8


def test_joint_limit_coupled_keeps_chain_consistent_distributed_diverges() -> None:
    # The right arm's shoulder (2) and elbow (4) may move only 0.01 rad from the start.
    arm = qprate.load_arm("dual_panda", "right_")
    lo, hi = arm.q_min.copy(), arm.q_max.copy()
    lo[[1, 3]], hi[[1, 3]] = Q_RIGHT[[1, 3]] - 0.01, Q_RIGHT[[1, 3]] + 0.01
    twist = np.array([0.05, 0.0, -0.03, 0.0, 0.0, 0.0])  # reach out and down
    n = 1000
    out = {}
    for mode in ("distributed", "coupled"):
        cell = dual_cell((lo, hi))
        ctl = (DistributedCellController(cell, "qp", DT, [Q_LEFT, Q_RIGHT]) if mode == "distributed"
               else CoupledCellController(cell, DT, [Q_LEFT, Q_RIGHT]))
        res = run(ctl, np.tile(twist, (n, 1)))
        active = any(s.active_bounds for s in ctl.step(twist).solutions)
        out[mode] = res
        print(f"[{mode}] joint-limit run: final divergence {res['pos'][-1] * 1e3:.3f} mm / {res['ang'][-1]:.2e} rad; "
              f"max twist mismatch {res['mismatch'].max():.1e}; bound active at the end: {active}")
        assert active
    assert out["distributed"]["pos"][-1] > 10 * POS_TOL  # the chain is strained by > 1 cm
    assert list(out["coupled"]["methods"]) == ["coupled"]
    assert out["coupled"]["mismatch"].max() < 1e-9
    assert out["coupled"]["pos"].max() < 1e-5 and out["coupled"]["ang"].max() < 1e-5


def test_coupled_falls_back_to_common_scaled_distributed_when_answer_rejected() -> None:
    class Broken(qprate.solvers.QPBackend):
        name = "broken"

        def solve(self, problem, initial_guess=None):  # type: ignore[no-untyped-def]
            return qprate.solvers.Solution.failure(problem.n, qprate.solvers.SolverStatus.MAX_ITER, "broken", "test")

    cell = dual_cell()
    ctl = CoupledCellController(cell, DT, [Q_LEFT, Q_RIGHT], resolver=qprate.QPResolver(backend=Broken()))
    r = ctl.step(np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.3]))
    print(f"fallback: method {r.method!r}, failure {r.failure!r}, scaling {r.solutions[0].scaling}")
    assert r.method == "fallback_distributed" and "max_iter" in r.failure
    assert r.solutions[0].path is qprate.Path.FALLBACK_REFERENCE
    assert r.twist_mismatch < 1e-9  # one common factor keeps the MRF twists equal


# ---------------------------------------------------------------------------- re-estimation
def test_reestimate_triggers_on_injected_error_and_logs(caplog: pytest.LogCaptureFixture) -> None:
    cell = dual_cell()
    assert cell.reestimate(t=0.0) is None  # below tolerance: nothing
    right = cell.arms[1]
    right.set_mrf(right.wrist_T_mrf * pin.SE3(np.eye(3), np.array([0.005, 0.0, 0.0])))  # 5 mm error
    before = cell.divergence()
    seen = [cell.mrf_seen_by(i).translation for i in range(2)]
    assert before.position > POS_TOL
    with caplog.at_level(logging.INFO, logger="qprate.multiarm"):
        rec = cell.reestimate(t=1.25)
    assert rec is not None and cell.events == [rec]
    after = cell.divergence()
    shift = np.linalg.norm(rec.world_T_mrf_after.translation - rec.world_T_mrf_before.translation)
    print(f"re-estimate at t={rec.t}: {rec.before.position * 1e3:.3f} mm -> {after.position:.1e} m; "
          f"new MRF moved {shift * 1e3:.3f} mm")
    assert rec.t == 1.25 and rec.before.position == pytest.approx(0.005, rel=1e-9)
    assert after.position < POS_TOL and after.position < 1e-12 and after.angle < 1e-12
    assert np.allclose(rec.world_T_mrf_after.translation, 0.5 * (seen[0] + seen[1]), atol=1e-12)  # the mean
    assert any("re-estimated" in m for m in caplog.messages)

    # Within a controller: the first step re-estimates, the chain then stays consistent.
    cell2 = dual_cell()
    right2 = cell2.arms[1]
    right2.set_mrf(right2.wrist_T_mrf * pin.SE3(np.eye(3), np.array([0.0, 0.005, 0.0])))
    ctl = DistributedCellController(cell2, "qp", DT, [Q_LEFT, Q_RIGHT], auto_reestimate=True)
    twist = smooth_twist(200, seed=3)
    flags = [ctl.step(x).reestimated for x in twist]
    cell2.update(ctl.q_cmd)
    assert flags[0] and not any(flags[1:]) and len(cell2.events) == 1
    assert cell2.divergence().position < POS_TOL


# ---------------------------------------------------------------------------- four arms
@pytest.mark.parametrize("kind", ["distributed", "coupled"])
def test_quad_panda_cell_both_controllers(kind: str) -> None:
    cell, q0 = quad_cell()
    ctl = (DistributedCellController(cell, "qp", DT, q0) if kind == "distributed"
           else CoupledCellController(cell, DT, q0))
    res = run(ctl, smooth_twist(300, seed=4))
    print(f"[quad {kind}] max divergence {res['pos'].max():.2e} m / {res['ang'].max():.2e} rad, "
          f"max mismatch {res['mismatch'].max():.1e}")
    assert res["pos"].max() < 1e-4 and res["ang"].max() < 1e-4
    assert res["mismatch"].max() < 1e-9
    if kind == "coupled":
        assert ctl.last_problem is not None and ctl.last_problem.n_eq == 18 and ctl.last_problem.n == 28


# ---------------------------------------------------------------------------- load balancing
def beam_grasps(half: float = 0.3) -> list[pin.SE3]:
    """Grasps at y = +-half on a beam whose payload frame is at its midpoint (= com)."""
    return [pin.SE3(np.eye(3), np.array([0.0, half, 0.0])), pin.SE3(np.eye(3), np.array([0.0, -half, 0.0]))]


def test_grasp_map_is_pinocchio_dual_action() -> None:
    g = beam_grasps()[0]
    f = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    assert np.allclose(grasp_map(g) @ f, g.act(pin.Force(f)).vector, atol=1e-15)
    # weight: arms must push up m g, with the moment of the weight about P cancelled
    fp = payload_wrench(2.0, np.array([0.1, 0.0, 0.0]))
    assert np.allclose(fp, [0, 0, 2 * 9.81, 0, -0.1 * 2 * 9.81, 0])


def test_load_balance_matches_closed_form_and_balances() -> None:
    rng = np.random.default_rng(5)
    grasps = [pin.SE3.Random() for _ in range(3)]
    weights = []
    for _ in range(3):
        m = rng.normal(size=(6, 6))
        weights.append(m @ m.T + 0.5 * np.eye(6))
    lb = LoadBalancer(grasps, weights)
    fp = payload_wrench(3.0, np.array([0.05, -0.02, 0.1]), task=np.array([1.0, -2.0, 0.5, 0.1, 0.0, -0.2]))
    qp, cf = lb.solve(fp), lb.closed_form(fp)
    err = float(np.max(np.abs(qp.wrenches - cf)))
    print(f"load balance: |QP - closed form| {err:.1e}, |sum G F - F_p| {qp.equality_residual:.1e}, "
          f"internal norm {qp.internal_norm:.3f}")
    assert err < 1e-9
    assert qp.equality_residual < 1e-9
    assert np.abs(qp.payload_wrenches.sum(axis=0) - fp).max() < 1e-9
    # the internal component cancels on the payload
    assert np.abs(np.einsum("nij,nj->i", lb.grasp_maps, qp.internal)).max() < 1e-9


def test_load_balance_bounds_respected_and_equality_holds() -> None:
    mass = 5.0
    fp = payload_wrench(mass)
    w = 9.81 * mass
    cap = 0.4 * w  # arm 0 may lift at most 40 % of the weight
    inf = np.inf
    lower = [np.full(6, -inf), np.full(6, -inf)]
    upper = [np.array([inf, inf, cap, inf, inf, inf]), np.full(6, inf)]
    lbal = LoadBalancer(beam_grasps(), [np.eye(6) * 3.0 / 7.0, np.eye(6)], lower=lower, upper=upper)
    d = lbal.solve(fp)
    print(f"bounded: lift shares {d.wrenches[0, 2] / w:.4f} / {d.wrenches[1, 2] / w:.4f}, "
          f"|sum G F - F_p| {d.equality_residual:.1e}")
    assert d.wrenches[0, 2] <= cap + 1e-9 and d.wrenches[0, 2] == pytest.approx(cap, abs=1e-9)
    assert d.equality_residual < 1e-9


def test_load_balance_70_30_by_weights() -> None:
    """Vertical split from ``W_1 = 3/7 W_2``.

    KKT of ``min sum F_i^T W_i F_i  s.t.  sum G_i F_i = F_p``: ``2 W_i F_i = G_i^T Lambda``. For
    grasps on the gravity line through the com (``r_i = (0, 0, +-h)``, so ``r_i x f`` has no
    part from a vertical ``f``) the moment multiplier is 0 and ``F_i = W_i^-1 (lambda_f, 0)/2``:
    ``f_1 / f_2 = w_2 / w_1 = 7/3``, i.e. 70 % / 30 % of ``m g`` whatever the common ``W``.

    For grasps at ``y = +-a`` with ``W_i = w_i diag(1, 1, 1, k, k, k)`` the grasp moments must
    balance the lever arm of the unequal forces: with ``beta = w_2 / w_1`` the same KKT gives
    ``v = -a u (beta - 1) / ((beta + 1) c)``, ``c = 1/k + a^2``, ``u (beta + 1) + a v (beta - 1) = m g``
    and ``f_1 = beta (u + a v)``: 70/30 only as ``k -> 0``, 50/50 as ``k -> inf``.
    """
    mass = 4.0
    w = 9.81 * mass
    fp = payload_wrench(mass)
    common = np.diag([1.0, 2.0, 1.0, 10.0, 10.0, 5.0])
    vertical = [pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.2])), pin.SE3(np.eye(3), np.array([0.0, 0.0, -0.2]))]
    d = LoadBalancer(vertical, [3.0 / 7.0 * common, common]).solve(fp)
    share = d.wrenches[:, 2] / w
    print(f"70/30: vertical shares {share[0]:.12f} / {share[1]:.12f}")
    assert share == pytest.approx([0.7, 0.3], abs=1e-9)
    assert np.abs(d.wrenches[:, [0, 1, 3, 4, 5]]).max() < 1e-9

    a, beta = 0.3, 7.0 / 3.0
    for k in (1e-3, 1.0, 1e3):
        c = 1.0 / k + a * a
        u = w / ((beta + 1.0) - a * a * (beta - 1.0) ** 2 / ((beta + 1.0) * c))
        v = -a * u * (beta - 1.0) / ((beta + 1.0) * c)
        f1 = beta * (u + a * v)
        wk = np.diag([1.0, 1.0, 1.0, k, k, k])
        dk = LoadBalancer(beam_grasps(a), [3.0 / 7.0 * wk, wk]).solve(fp)
        print(f"beam grasp k={k:g}: share {dk.wrenches[0, 2] / w:.6f} (formula {f1 / w:.6f})")
        assert dk.wrenches[0, 2] == pytest.approx(f1, abs=1e-9)


def test_load_balance_gives_force_source_desired_wrench() -> None:
    d = LoadBalancer(beam_grasps()).solve(payload_wrench(2.0))
    fs = qprate.sources.force.ForceSource(1e-3)
    fs.set_desired(d.payload_wrenches[0])  # P = the shared MRF: F_DES of arm 0
    assert np.allclose(fs.desired, d.payload_wrenches[0])
    other = pin.SE3(pin.rpy.rpyToMatrix(0.1, 0.2, 0.3), np.array([0.1, 0.0, 0.0]))
    assert np.allclose(d.desired_wrench(0, other), other.act(pin.Force(d.payload_wrenches[0])).vector)


# ---------------------------------------------------------------------------- bad input
def test_bad_input_raises_named_errors_before_state_changes() -> None:
    left = qprate.load_arm("dual_panda", "left_")
    with pytest.raises(CellSizeError):
        Cell([left])
    with pytest.raises(DuplicateArmError):
        Cell([left, left])
    with pytest.raises(DuplicateArmError):
        Cell([left, qprate.load_arm("dual_panda", "left_")])

    cell = dual_cell()
    before = [a.wrist_T_mrf for a in cell.arms]
    with pytest.raises(InputShapeError):
        cell.grasp(np.eye(3))  # type: ignore[arg-type]
    with pytest.raises(CellSizeError):
        cell.grasp(pin.SE3.Identity(), q=[Q_LEFT])
    assert all(np.allclose(a.wrist_T_mrf.homogeneous, b.homogeneous) for a, b in zip(cell.arms, before, strict=True))
    for ctl in (DistributedCellController(cell, "qp", DT, [Q_LEFT, Q_RIGHT]),
                CoupledCellController(cell, DT, [Q_LEFT, Q_RIGHT])):
        q_before = ctl.q_cmd
        with pytest.raises(InputShapeError):
            ctl.step(np.zeros(5))
        with pytest.raises(QprateError):
            ctl.step(np.full(6, np.nan))
        with pytest.raises(CellSizeError):
            ctl.step(np.zeros(6), q_measured=[Q_LEFT])
        assert all(np.array_equal(a, b) for a, b in zip(ctl.q_cmd, q_before, strict=True))
    with pytest.raises(CellSizeError):
        DistributedCellController(cell, "qp", DT, [Q_LEFT])
    with pytest.raises(qprate.JointLimitError):
        CoupledCellController(cell, DT, [Q_LEFT, np.full(7, 10.0)])

    grasps = beam_grasps()
    with pytest.raises(CellSizeError):
        LoadBalancer(grasps[:1])
    bal = LoadBalancer(grasps)
    with pytest.raises(InputShapeError):
        bal.solve(np.zeros(5))
    with pytest.raises(NotPositiveDefiniteError):
        LoadBalancer(grasps, [np.eye(6), np.diag([1.0, 1.0, 1.0, 1.0, 1.0, -1.0])])
    with pytest.raises(NotPositiveDefiniteError):
        bal.set_weights([np.eye(6), np.triu(np.ones((6, 6)))])
    assert np.array_equal(bal.weights, np.tile(np.eye(6), (2, 1, 1)))
    with pytest.raises(InfeasibleWrenchError):
        LoadBalancer(grasps, lower=[np.zeros(6), np.zeros(6)], upper=[np.full(6, -1.0), np.ones(6)])
    # each arm may lift at most 10 N: a 5 kg payload cannot be held
    up = [np.array([np.inf, np.inf, 10.0, np.inf, np.inf, np.inf])] * 2
    low = [np.full(6, -np.inf)] * 2
    with pytest.raises(InfeasibleWrenchError):
        LoadBalancer(grasps, lower=low, upper=up).solve(payload_wrench(5.0))
