"""Hardening: defects found by hostile use, each reproduced as a regression test, and a property test.

The property test drives every public step function (one arm on every resolver path, the cells,
the safety layer) with finite inputs of any magnitude and checks: finite in gives finite out or a
named :class:`~qprate.QprateError`; the state is unchanged after an error; joint limits hold
exactly after integration; no step takes more solver iterations than its cap (``docs/qp.md``,
"Verification" and "Fallbacks").
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import qprate
from qprate import QprateError, QPResolver, RateController, ReferenceResolver
from qprate.errors import (
    CellSizeError,
    FrameError,
    InputShapeError,
    InvalidParameterError,
    JointLimitError,
    ModelLoadError,
    SettingRangeError,
)
from qprate.multiarm import Cell, CoupledCellController, DistributedCellController, LoadBalancer
from qprate.objectives import JointLimitDistance, Manipulability
from qprate.resolvers import Path, ScaledResolver
from qprate.safety import SafeController
from qprate.solvers import ProxQPDense
from qprate.sources import SummingJunction

Q0 = np.array([0, -0.3, 0, -2.2, 0, 2, 0.785])
HUGE = (np.array([1e308, 0, 0, 0, 0, 1e308]), np.full(6, 1e300), np.full(6, 1e140), np.full(6, -1e100),
        np.full(6, 1e8), np.full(6, 5e-324))

SINGLE: dict[str, Callable[[], Any]] = {
    "compiled": QPResolver,
    "proxqp_dense": lambda: QPResolver("proxqp_dense"),
    "osqp": lambda: QPResolver("osqp"),
    "reference": ReferenceResolver,
    "scaled": ScaledResolver,
    "objectives": lambda: QPResolver(objectives=(Manipulability(0.2), JointLimitDistance(0.3)),
                                     acceleration_limits=np.full(7, 30.0)),
}


def panda() -> qprate.Arm:
    return qprate.load_arm("panda")


def dual() -> Cell:
    return Cell([qprate.load_arm("dual_panda", "left_"), qprate.load_arm("dual_panda", "right_")])


CELLS: dict[str, Callable[[Cell, float, list], Any]] = {
    "distributed": lambda c, dt, q0: DistributedCellController(c, "qp", dt, q0),
    "distributed_reference": lambda c, dt, q0: DistributedCellController(c, "reference", dt, q0),
    "coupled": lambda c, dt, q0: CoupledCellController(c, dt, q0),
    "coupled_proxqp": lambda c, dt, q0: CoupledCellController(c, dt, q0, resolver=QPResolver("proxqp_dense")),
}


def within_limits(arm: qprate.Arm, q: np.ndarray) -> bool:
    """``q_min <= q <= q_max`` in floating point, no tolerance."""
    return bool(np.all(arm.q_min <= q) and np.all(q <= arm.q_max))


def assert_within_caps(engine: Any) -> None:
    """Every solver of the last step stayed within its iteration cap (iterations, not time)."""
    kernel = getattr(engine, "kernel", None)
    if kernel is not None:  # DAQP: one solve per block, and one coupled solve, each at most 10 n + 20
        assert kernel.iterations <= (10 * engine.n + 20) * (len(engine.arms) + 1)
    backend = getattr(engine.resolver, "general_backend", None)
    for sol in engine.base:
        if sol is None or sol.qp is None or backend is None:
            continue
        cap = backend.iteration_cap
        if cap is not None:  # ProxQP may solve twice (a stale warm start is solved again cold)
            assert sol.qp.iterations <= 2 * cap, (sol.qp.iterations, cap)


# ====================================================================== 3. limits hold exactly
@pytest.mark.parametrize("name", sorted(SINGLE))
def test_joint_at_its_limit_stays_inside_exactly(name: str) -> None:
    arm = panda()
    q0 = Q0.copy()
    q0[1] = arm.q_min[1]
    ctl = RateController(arm, SINGLE[name](), 1.1, q0)
    arm.update(q0)
    x = arm.jacobian("world")[:, 1] * 100
    for _ in range(6):
        r = ctl.step(x, "world")
        if name != "reference":  # the reference mode has no position limits (the paper's method)
            assert within_limits(arm, r.q_cmd), (r.q_cmd - arm.q_min, arm.q_max - r.q_cmd)
        assert_within_caps(ctl.engine)


@pytest.mark.parametrize("name", ["distributed", "coupled", "coupled_proxqp"])
def test_cell_joints_at_their_limits_stay_inside_exactly(name: str) -> None:
    cell = dual()
    q0 = []
    for i, arm in enumerate(cell.arms):
        q = Q0.copy()
        q[1 + 2 * i] = arm.q_min[1 + 2 * i]
        q0.append(q)
    ctl = CELLS[name](cell, 1.1, q0)
    for arm, q in zip(cell.arms, q0, strict=True):
        arm.update(q)
    x = np.array([a.jacobian("world")[:, 1 + 2 * i] * 100 for i, a in enumerate(cell.arms)])
    for _ in range(6):
        r = ctl.step(x, "world")
        for arm, q in zip(cell.arms, r.q_cmd, strict=True):
            assert within_limits(arm, q)


# ====================================================================== 2. no NaN from finite input
@pytest.mark.parametrize("name", sorted(SINGLE))
def test_enormous_finite_twists_give_finite_rates_fast(name: str) -> None:
    ctl = RateController(panda(), SINGLE[name](), 0.002, Q0)
    for x in HUGE:
        r = ctl.step(x, "world")
        assert np.all(np.isfinite(r.qdot)) and np.all(np.isfinite(r.q_cmd)) and np.all(np.isfinite(ctl.qdot))
        assert within_limits(ctl.arm, r.q_cmd) or name == "reference"
        assert_within_caps(ctl.engine)


@pytest.mark.parametrize("name", sorted(CELLS))
def test_enormous_finite_twists_in_a_cell(name: str) -> None:
    cell = dual()
    ctl = CELLS[name](cell, 0.002, [Q0, Q0])
    for x in HUGE:
        r = ctl.step(np.array([x, x]), "world")
        assert all(np.all(np.isfinite(q)) for q in r.q_cmd) and all(np.all(np.isfinite(q)) for q in r.qdot)
        assert_within_caps(ctl._engines[0])


# ====================================================================== 5. settings ranges, finite QPs
@pytest.mark.parametrize("kwargs", [
    {"rho": 1e308}, {"rho": 1e6 * (1 + 1e-15)}, {"task_weights": 1e300}, {"nullspace_weight": 1e300},
    {"singular_threshold": 1e160}, {"singular_threshold": 10.5}, {"verify_tol": 1.0},
    {"acceleration_limits": np.full(7, 1e300)},
])
def test_settings_out_of_range_are_refused(kwargs: dict) -> None:
    with pytest.raises(SettingRangeError, match=next(iter(kwargs))):
        QPResolver(**kwargs)


def test_settings_at_their_range_limits_are_accepted_and_fast() -> None:
    res = QPResolver(rho=1e6, task_weights=1e6, nullspace_weight=1e6, singular_threshold=10.0, verify_tol=1e-3,
                     objectives=(Manipulability(1e6),), acceleration_limits=np.full(7, 1e6))
    ctl = RateController(panda(), res, 0.01, Q0)
    for x in HUGE:
        r = ctl.step(x, "world")
        assert np.all(np.isfinite(r.qdot))
        assert_within_caps(ctl.engine)
    assert ReferenceResolver(singular_threshold=10.0).singular_threshold == 10.0
    with pytest.raises(SettingRangeError, match="singular_threshold"):
        ReferenceResolver(singular_threshold=1e160)
    with pytest.raises(SettingRangeError, match="gain"):
        Manipulability(1e300)
    obj = Manipulability(1.0)
    with pytest.raises(SettingRangeError, match="gain"):
        obj.gain = 1e300
    assert obj.gain == 1.0


class _Guard(ProxQPDense):
    """ProxQP that records every problem it is handed."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[bool] = []

    def solve(self, problem: Any, initial_guess: Any = None) -> Any:
        arrays = [problem.P, problem.q, problem.lb, problem.ub] + ([problem.A] if problem.A is not None else [])
        self.seen.append(all(np.all(np.isfinite(a)) for a in arrays))
        return super().solve(problem, initial_guess)


def test_no_backend_sees_a_non_finite_qp() -> None:
    guard = _Guard()
    ctl = RateController(panda(), QPResolver(guard), 0.002, Q0)
    for x in HUGE:
        r = ctl.step(x, "world")
        assert np.all(np.isfinite(r.qdot))
    r = ctl.step(HUGE[0], "world")
    assert r.solution.path is Path.ZERO and "assembled QP" in r.solution.failure
    coupled_guard = _Guard()
    cell = dual()
    cell.update([Q0, Q0])
    cell.grasp(cell.arms[0].world_T_wrist)
    cctl = CoupledCellController(cell, 0.002, [Q0, Q0], resolver=QPResolver(coupled_guard))
    for x in HUGE:
        cctl.step(x, "world")
    assert guard.seen and all(guard.seen) and coupled_guard.seen and all(coupled_guard.seen)


def test_backend_iteration_caps_are_explicit_and_checked() -> None:
    dense = ProxQPDense()
    assert dense.iteration_cap == dense.max_iter * (dense.max_iter_in + 1) <= 10**5
    assert qprate.solvers.make_backend("osqp").iteration_cap == 200_000
    for bad, err in ((10**12, SettingRangeError), (float("nan"), InvalidParameterError), (0, SettingRangeError),
                     (True, InvalidParameterError), ("10", InvalidParameterError)):
        with pytest.raises(err, match="max_iter"):
            ProxQPDense(max_iter=bad)
        with pytest.raises(err, match="max_iter"):
            qprate.solvers.OSQPNative({"max_iter": bad})


# ====================================================================== 4. validate first, or nothing changes
def _definitions(cell: Cell) -> list:
    return [(a.definition_version, a.wrist_T_mrf.homogeneous.tobytes(), a.crf_frame) for a in cell.arms]


@pytest.mark.parametrize("kwargs", [
    {"mrfs": ["left_tool_tip", "nope"]}, {"crfs": [pin.SE3.Identity(), "nope"]}, {"mrfs": 5},
    {"mrfs": [None, None]}, {"crfs": [pin.SE3.Identity()]}, {"mrfs": [pin.SE3.Identity(), "left_tool_tip"]},
])
def test_release_validates_everything_first(kwargs: dict) -> None:
    cell = dual()
    cell.update([Q0, Q0])
    cell.grasp(cell.arms[0].world_T_wrist)
    before = _definitions(cell)
    with pytest.raises(QprateError):
        cell.release(**kwargs)
    assert _definitions(cell) == before and cell.mode == "joint"
    with pytest.raises(QprateError):
        cell.grasp("not a pose", [Q0, Q0])
    with pytest.raises(CellSizeError):
        cell.grasp(pin.SE3.Identity(), 7)
    assert _definitions(cell) == before and cell.mode == "joint"
    cell.release(mrfs=["left_tool_tip", "right_tool_tip"])
    assert cell.mode == "separate"


def test_arm_and_controller_setters_change_nothing_on_error() -> None:
    arm = panda()
    v = arm.definition_version
    for bad in ("nope", "link3", None, np.eye(3)):
        with pytest.raises(QprateError):
            arm.set_mrf(bad)  # type: ignore[arg-type]
        with pytest.raises(QprateError):
            arm.set_crf("nope" if isinstance(bad, str) else bad)  # type: ignore[arg-type]
    assert arm.definition_version == v
    ctl = RateController(arm, QPResolver(), 0.01, Q0)
    ctl.step(np.full(6, 0.05))
    q, qd = ctl.q_cmd, ctl.qdot
    for args in ((Q0 + 10,), (Q0, np.full(7, np.nan)), (Q0[:6],), (Q0, ["1"] * 7)):
        with pytest.raises(QprateError):
            ctl.reset(*args)
    np.testing.assert_array_equal(ctl.q_cmd, q)
    np.testing.assert_array_equal(ctl.qdot, qd)
    g = [pin.SE3(np.eye(3), np.array([0, 0.3, 0])), pin.SE3(np.eye(3), np.array([0, -0.3, 0]))]
    lb = LoadBalancer(g, lower=[np.full(6, -50.0)] * 2, upper=[np.full(6, 50.0)] * 2)
    ref = lb.solve(np.ones(6)).wrenches
    for lower in ([np.zeros(6), np.zeros(5)], [np.zeros(6), [0, [1, 2]]], [np.zeros(6)], [["a"] * 6] * 2):
        with pytest.raises(QprateError):
            lb.set_bounds(lower, None)  # type: ignore[arg-type]
    with pytest.raises(QprateError):
        lb.set_weights([np.eye(6), "x"])
    np.testing.assert_array_equal(lb.solve(np.ones(6)).wrenches, ref)


# ====================================================================== 9. named errors at construction
@pytest.mark.parametrize("case", [
    "arm_none", "base_none", "position_limits_one", "one_joint", "resolver_none", "backend_none", "objectives_none",
    "objective_not", "energy_not", "accel_length", "accel_length_scaled", "accel_string", "clock_none",
    "ragged_bounds", "cell_step_none", "recorder_not", "velocity_inf_reference", "velocity_inf_qp",
])
def test_malformed_construction_raises_a_named_error(case: str) -> None:
    arm = panda()
    model = arm.model
    cases: dict[str, tuple[Callable[[], Any], type[Exception]]] = {
        "arm_none": (lambda: qprate.Arm(None, "base", "wrist"), ModelLoadError),  # type: ignore[arg-type]
        "base_none": (lambda: qprate.Arm(model, None, "wrist"), FrameError),  # type: ignore[arg-type]
        "position_limits_one": (lambda: qprate.Arm(model, "base", "wrist", position_limits=(arm.q_min,)),
                                InputShapeError),  # type: ignore[arg-type]
        "one_joint": (lambda: qprate.Arm(model, "link6", "link7"), ModelLoadError),
        "resolver_none": (lambda: RateController(arm, None, 0.01, Q0), InvalidParameterError),
        "backend_none": (lambda: QPResolver(None), InvalidParameterError),  # type: ignore[arg-type]
        "objectives_none": (lambda: QPResolver(objectives=None), InvalidParameterError),  # type: ignore[arg-type]
        "objective_not": (lambda: ReferenceResolver(objectives=[1.0]), InvalidParameterError),  # type: ignore[list-item]
        "energy_not": (lambda: QPResolver(energy="inertia"), InvalidParameterError),  # type: ignore[arg-type]
        "accel_length": (lambda: RateController(arm, QPResolver(acceleration_limits=[1.0] * 6), 0.01, Q0),
                         InputShapeError),
        "accel_length_scaled": (lambda: RateController(arm, ScaledResolver(acceleration_limits=[1.0] * 6), 0.01, Q0),
                                InputShapeError),
        "accel_string": (lambda: QPResolver(acceleration_limits=["1"] * 7), InvalidParameterError),
        "clock_none": (lambda: SummingJunction(clock=None), InvalidParameterError),  # type: ignore[arg-type]
        "ragged_bounds": (lambda: LoadBalancer([pin.SE3.Identity(), pin.SE3(np.eye(3), np.ones(3))],
                                               lower=[np.zeros(6), [0, [1, 2]]]), InputShapeError),
        "cell_step_none": (lambda: DistributedCellController(dual(), "qp", 0.01, [Q0, Q0]).step(None), InputShapeError),
        "recorder_not": (lambda: QPResolver(recorder=3), InvalidParameterError),  # type: ignore[arg-type]
        # inf velocity limits (no limit, e.g. from an MJCF model) are for kinematics only: every controller refuses
        "velocity_inf_reference": (lambda: RateController(qprate.Arm(model, "base", "wrist", velocity_limits=np.inf),
                                                          ReferenceResolver(), 0.01, Q0), JointLimitError),
        "velocity_inf_qp": (lambda: RateController(qprate.Arm(model, "base", "wrist", velocity_limits=np.inf),
                                                   QPResolver(), 0.01, Q0), JointLimitError),
    }
    fn, err = cases[case]
    with pytest.raises(err):
        fn()


def test_scaled_resolver_settings_share_the_validators() -> None:
    for kwargs in ({"acceleration_limits": ["1"] * 7}, {"acceleration_limits": 5.0}, {"range_tol": 2.0},
                   {"recovery": ReferenceResolver()}):
        with pytest.raises((InvalidParameterError, InputShapeError)):
            ScaledResolver(**kwargs)  # type: ignore[arg-type]


# ====================================================================== 10. one validator per input
BAD_TWISTS = (["0.1"] * 6, [True] * 6, None, [1j] * 6, np.zeros(5), np.full(6, np.nan), [[0.1] * 6], "abcdef",
              np.zeros(6, dtype=bool), np.array(["1"] * 6), [0.1] * 5 + [None])
GOOD_TWISTS = (np.full(6, 0.05, dtype=">f8"), np.full(6, 0.05, dtype=np.float32), [0.05] * 6, tuple([0] * 6),
               np.repeat(np.full(6, 0.05), 2)[::2], np.arange(6, dtype=np.int16))


def _outcome(fn: Callable[[], Any]) -> str:
    try:
        fn()
    except QprateError as exc:
        return type(exc).__name__
    return "ok"


def test_every_path_accepts_and_refuses_the_same_twists() -> None:
    arm = panda()
    arm.update(Q0)
    paths: dict[str, Callable[[Any], Any]] = {"task": lambda x: arm.task(x, "world")}
    for name, make in SINGLE.items():
        ctl = RateController(panda(), make(), 0.01, Q0)
        paths[name] = lambda x, c=ctl: c.step(x, "world")
        paths[name + ".solve"] = lambda x, c=ctl: (c.update(), c.solve(x, "world"))
    safe = SafeController(RateController(panda(), QPResolver(), 0.01, Q0), soft_start=False)
    paths["safety"] = lambda x: safe.step(x, "world", t=0.0)
    joint = dual()
    joint.update([Q0, Q0])
    joint.grasp(joint.arms[0].world_T_wrist)
    for name in ("distributed", "coupled"):
        cctl = CELLS[name](joint, 0.01, [Q0, Q0])
        paths["cell." + name] = lambda x, c=cctl: c.step(x, "world")
    for x in BAD_TWISTS + GOOD_TWISTS:
        outcomes = {name: _outcome(lambda f=f, x=x: f(x)) for name, f in paths.items()}
        assert len(set(outcomes.values())) == 1, (x, outcomes)
        assert (outcomes["task"] == "ok") == any(x is g for g in GOOD_TWISTS), (x, outcomes)


# ====================================================================== 11. load balancing at any scale
def test_enormous_payload_wrench_is_distributed() -> None:
    g = [pin.SE3(np.eye(3), np.array([0, 0.3, 0])), pin.SE3(np.eye(3), np.array([0, -0.3, 0]))]
    for f in (np.full(6, 1e300), np.full(6, -1e200), np.array([1e5, 0, 0, 0, 0, 0])):
        d = LoadBalancer(g).solve(f)
        assert np.all(np.isfinite(d.wrenches))
        assert d.equality_residual <= 1e-9 * np.max(np.abs(f))
        np.testing.assert_allclose(d.wrenches, LoadBalancer(g).solve_closed_form(f).wrenches, rtol=1e-9,
                                   atol=1e-12 * float(np.max(np.abs(f))))
    bounded = LoadBalancer(g, lower=[np.full(6, -1e301)] * 2, upper=[np.full(6, 1e301)] * 2)
    assert np.all(np.isfinite(bounded.solve(np.full(6, 1e300)).wrenches))


# ====================================================================== 1. byte order, strides, dtypes
@pytest.mark.parametrize("name", ["distributed", "coupled", "coupled_proxqp"])
def test_cell_inputs_of_any_layout_give_exactly_the_native_result(name: str) -> None:
    ca, cb = dual(), dual()
    native, other = CELLS[name](ca, 0.01, [Q0, Q0]), CELLS[name](cb, 0.01, [Q0, Q0])
    rng = np.random.default_rng(11)
    for k in range(12):
        x = rng.normal(size=(2, 6)) * 0.2
        qm = [q + rng.normal(size=7) * 1e-4 for q in native.q_cmd]
        xv = [x.astype(">f8"), np.asfortranarray(x), np.repeat(x, 2, axis=1)[:, ::2], x.tolist()][k % 4]
        qv = [[q.astype(">f8") for q in qm], [np.repeat(q, 3)[1::3] for q in qm], [list(q) for q in qm]][k % 3]
        a, b = native.step(x, "world", qm), other.step(xv, "world", qv)
        for qa, qb in zip(a.q_cmd, b.q_cmd, strict=True):
            np.testing.assert_array_equal(qb, qa)


@pytest.mark.parametrize("name", ["proxqp_dense", "scaled", "reference"])
def test_general_path_measured_configuration_of_any_layout(name: str) -> None:
    native, other = RateController(panda(), SINGLE[name](), 0.01, Q0), RateController(panda(), SINGLE[name](), 0.01, Q0)
    rng = np.random.default_rng(12)
    for k in range(9):
        x = rng.normal(size=6) * 0.2
        qm = native.q_cmd + rng.normal(size=7) * 1e-4
        qv = [qm.astype(">f8"), np.repeat(qm, 2)[::2], list(qm)][k % 3]
        np.testing.assert_array_equal(other.step(x.astype(">f8"), "world", qv).q_cmd, native.step(x, "world", qm).q_cmd)


# ====================================================================== property test over every public step
_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
_twist = st.one_of(st.lists(_finite, min_size=6, max_size=6),
                   st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6),
                   st.sampled_from([x.tolist() for x in HUGE]),
                   st.sampled_from([list(x) if isinstance(x, np.ndarray) and x.ndim == 1 and x.size == 6 else x
                                    for x in BAD_TWISTS]))
STEPS = sorted(SINGLE) + sorted("cell." + c for c in CELLS) + ["safety"]
_controllers: dict[str, Any] = {}


def _controller(name: str) -> Any:
    """One controller per step function, kept across examples (its state evolves; errors must not change it)."""
    if name not in _controllers:
        if name.startswith("cell."):
            _controllers[name] = CELLS[name[5:]](dual(), 0.05, [Q0, Q0])
        elif name == "safety":
            _controllers[name] = SafeController(RateController(panda(), QPResolver(), 0.05, Q0), soft_start=False)
        else:
            _controllers[name] = RateController(panda(), SINGLE[name](), 0.05, Q0)
    return _controllers[name]


def _state(ctl: Any) -> list[bytes]:
    if isinstance(ctl, SafeController):
        return [repr(ctl.snapshot()).encode()]
    qs = ctl.q_cmd if isinstance(ctl.q_cmd, list) else [ctl.q_cmd]
    qd = ctl.qdot if isinstance(ctl.qdot, list) else [ctl.qdot]
    return [np.asarray(a).tobytes() for a in qs + qd]


@settings(max_examples=400, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
@given(name=st.sampled_from(STEPS), twist=_twist, noise=st.one_of(st.none(), st.floats(-1e-3, 1e-3), _finite),
       coords=st.sampled_from(["world", "crf", "mrf", "wrist", "base", "nope"]), phases=st.booleans())
def test_every_public_step_is_finite_named_unchanged_limited_and_capped(
        name: str, twist: Any, noise: float | None, coords: str, phases: bool) -> None:
    ctl = _controller(name)
    cell = name.startswith("cell.")
    arms = ctl.cell.arms if cell else [ctl.controller.arm if name == "safety" else ctl.arm]
    x = [twist, twist] if cell and isinstance(twist, list) and len(twist) == 6 else twist
    q_cmd = ctl.q_cmd if cell else [ctl.q_cmd]
    qm = None if noise is None else [q + noise for q in q_cmd]
    before = _state(ctl)
    try:
        if name == "safety":
            r = ctl.step(x, coords, None if qm is None else qm[0], t=0.0)
            q_out = [ctl.q_cmd]
        elif phases and not cell:
            ctl.update(None if qm is None else qm[0])
            ctl.solve(x, coords)
            r = ctl.commit()
            q_out = [r.q_cmd]
        else:
            r = ctl.step(x, coords, qm if cell else (None if qm is None else qm[0]))
            q_out = list(r.q_cmd) if cell else [r.q_cmd]
    except QprateError:
        assert _state(ctl) == before, "a step that raised changed the controller's state"
        return
    for arm, q in zip(arms, q_out, strict=True):
        assert np.all(np.isfinite(q))
        if "reference" not in name:
            assert within_limits(arm, q), name
    assert all(np.all(np.isfinite(np.asarray(q))) for q in (ctl.qdot if cell else [ctl.qdot]))
    engines = ctl._engines if cell else [(ctl.controller if name == "safety" else ctl).engine]
    for eng in engines:
        assert_within_caps(eng)
