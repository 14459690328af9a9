"""Reliability: bad input, out-of-limit starts, solver trouble, singularities, watchdog, halt, speed, validation.

The measurements live in :mod:`studies.robust.harness` (the rigs of ``studies/robust``);
these tests assert on them. The default run uses short versions; the ``slow`` tests run
the long ones (10^5 fuzz steps per model, 10^5 speed-cap commands, every closed-loop
singularity approach).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate import Arm, QprateError, QPResolver, RateController, ReferenceResolver
from qprate.errors import InvalidParameterError, StabilityWarning, UnstableGainError
from qprate.limits import JointBounds
from qprate.multiarm import Cell, LoadBalancer
from qprate.resolvers import Path, ScaledResolver
from qprate.safety import (
    SafeController,
    SafetyState,
    SingularityLevel,
    SingularityMonitor,
    SpeedCap,
    ToolPoint,
    check_force_gain,
    monotone_bound,
    stability_bound,
)
from qprate.sim import Plant
from qprate.sources import ForceSource, JoystickSource, PositionSource, SummingJunction, VisionSource
from studies.robust import harness as H

FUZZ_MODELS = ("puma560", "panda", "dual_distributed", "dual_coupled")
SPEED_TOL = 1e-12  # [m/s] round-off on the capped speed


# ====================================================================== 1. input fuzz
def _assert_fuzz(stats: H.FuzzStats) -> None:
    assert stats.unnamed_errors == 0, stats.unnamed[:5]
    assert stats.state_changed == 0
    assert stats.limit_excess <= H.LIMIT_TOL
    assert stats.rate_excess <= H.LIMIT_TOL
    assert stats.nonfinite_outputs == 0
    assert stats.max_step_time < 1.0, "no step may hang"
    bad = sum(stats.bad_inputs.values())
    assert bad >= 0.15 * stats.steps, "the fuzz delivers malformed inputs at the advertised rates"
    assert stats.good_steps >= 0.6 * stats.steps
    assert stats.bad_inputs["q0_outside"] > 0 and stats.raised["JointLimitError"] >= stats.bad_inputs["q0_outside"]
    assert stats.speed_excess <= H.SPEED_TOL, "no tool point above the speed cap"
    if not stats.model.startswith("dual"):
        assert stats.bad_inputs["gains_not_numbers"] > 0, "gains are also given strings, objects, None"
    # the new input kinds: other representations, extreme magnitudes, extreme settings
    assert stats.mismatches == 0, stats.failures[:5]
    assert stats.limit_breaks == 0, stats.failures[:5]
    points = {"safety", "qp", "reference"} if not stats.model.startswith("dual") else {"cell", "safe_cell"}
    assert set(stats.checked_steps) == points and min(stats.checked_steps.values()) >= 0.6 * stats.steps
    assert set(stats.repr_inputs) == set(H.inputs.KINDS), "every representation is delivered"
    assert stats.repr_steps > 0 and all(stats.extreme_steps[p] > 0 for p in points)
    assert stats.bad_inputs["settings"] > 0


@pytest.mark.parametrize("model", FUZZ_MODELS)
def test_fuzz_short(model: str) -> None:
    """2,000 steps per model: every bad input raises a named error before any state change."""
    stats = H.fuzz(model, 2000, seed=11)
    print(f"\n[fuzz] {model}: {stats.steps} steps, bad inputs {dict(stats.bad_inputs)}, raised {dict(stats.raised)}, "
          f"worst limit excess {stats.limit_excess:.2e} rad, slowest step {stats.max_step_time * 1e3:.1f} ms")
    _assert_fuzz(stats)
    if not model.startswith("dual"):
        assert stats.dropped_wrenches > 0  # NaN wrench samples are flagged and dropped, not raised


def test_fuzz_representations_hold_exactly_the_native_values() -> None:
    """Every representation of the fuzz reads back as its native float64 array; layouts are what they claim."""
    rng = np.random.default_rng(5)
    for kind in H.inputs.KINDS:
        for shape in ((6,), (2, 6)):
            exact, value = H.inputs.represent(rng, rng.normal(size=shape), kind)
            assert exact.dtype == np.float64 and np.array_equal(np.asarray(value, dtype=float), exact)
            if kind in ("strided", "mixed") or (kind == "fortran" and len(shape) == 1):
                assert not value.flags.c_contiguous
            if kind in ("readonly", "mixed"):
                assert not value.flags.writeable
            if kind in ("big_endian", "mixed"):
                assert value.dtype.byteorder == ">"
    for _ in range(200):
        x = H.inputs.extreme_twist(rng)
        assert np.all(np.isfinite(x)) and np.max(np.abs(x)) <= 1e308


def test_fuzz_out_of_range_settings_are_all_refused_by_name() -> None:
    stats = H.FuzzStats("settings")
    rng = np.random.default_rng(6)
    for _ in range(300):
        H.inputs.expect_refused(stats, rng, 7)
    assert stats.unnamed_errors == 0, stats.unnamed[:5]
    assert stats.raised["SettingRangeError"] > 0 and sum(stats.raised.values()) == 300


@pytest.mark.slow
@pytest.mark.parametrize("model", FUZZ_MODELS)
def test_fuzz_long(model: str) -> None:
    """10^5 steps per model."""
    _assert_fuzz(H.fuzz(model, 100_000, seed=12))


# ====================================================================== 2. out-of-limit starts
@pytest.mark.parametrize("model, joint", [("puma560", 2), ("panda", 1), ("panda", 3)])
@pytest.mark.parametrize("side", ["lower", "upper"])
@pytest.mark.parametrize("accel", [False, True])
def test_recovery_from_outside_limits(model: str, joint: int, side: str, accel: bool) -> None:
    """From 1e-4 to 0.5 rad past a limit: never infeasible, monotone, inside within ceil(d/(v dt)) + 1 steps."""
    nv = 6 if model == "puma560" else 7
    acc = np.full(nv, 20.0) if accel else None
    for k, delta in enumerate((1e-4, 1e-3, 1e-2, 0.1, 0.5)):
        run = H.recovery(model, delta, joint, side, seed=k, acceleration_limits=acc)
        assert run.feasible and run.monotone and run.others_inside, run
        assert run.steps <= run.bound, run


def test_recovery_through_the_scaled_resolver() -> None:
    """The direction-preserving resolver hands out-of-limit starts to its recovery QP, with the same guarantee."""
    for delta in (1e-4, 0.05, 0.5):
        run = H.recovery("panda", delta, 1, "upper", resolver=ScaledResolver())
        assert run.monotone and run.others_inside and run.steps <= run.bound, run


# ====================================================================== 3. solver trouble
@pytest.mark.parametrize("mode", ["error", "garbage", "violating", "nan", "max_iter", "infeasible"])
def test_solver_trouble_falls_back_and_resumes(mode: str) -> None:
    run = H.solver_trouble(mode, steps=450, start=150, stop=250)
    print(f"\n[solver trouble] {mode}: paths {run.path_counts}, fallbacks {run.fallback_steps}/{run.window}, "
          f"max |dqdot|/dt {run.max_accel:.3f} rad/s^2 (a_max {run.a_max}), resume error {run.resume_error:.2e}")
    assert run.unverified_used == 0, "no step uses an unverified answer"
    assert run.fallback_steps == run.window, "every step of the window falls back"
    assert run.degraded_reported == run.fallback_steps, "the supervisor reports the fallback"
    assert run.max_accel <= run.a_max * (1.0 + 1e-9), "no jump: the fallback and the resume keep a_max"
    assert run.resume_error < 1e-6, "after the trouble the run rejoins the unperturbed one"
    assert run.path_counts.get("qp", 0) == 450 - run.window


# ====================================================================== 4. singularities
SWEEP_CASES = ("puma_wrist", "puma_elbow", "puma_shoulder", "panda_elbow", "panda_shoulder")


@pytest.mark.parametrize("case", SWEEP_CASES)
def test_singularity_sweep_status(case: str) -> None:
    """Sweep through: rates within limits, status consistent with sigma_min, ordered towards the centre."""
    res = H.singularity_sweep(case)
    assert res.max_rate_ratio <= 1.0 + 1e-9
    assert res.sigma_consistent and res.levels_in_order
    if case == "panda_shoulder":  # the 7-dof arm keeps full rank with the wrist centre on axis 1
        assert res.sigma_at_centre > 0.05 and res.levels_seen == (int(SingularityLevel.DECELERATE),)
    else:
        assert res.sigma_at_centre < 1e-3
        assert int(SingularityLevel.HALT) in res.levels_seen


def _assert_approach(res: H.ApproachResult) -> None:
    if res.case == "panda_shoulder":  # passes through the full-rank shoulder configuration
        assert res.sigma_floor > 0.05 and SingularityLevel.HALT not in res.sequence
    else:
        assert res.sequence == (0, 1, 2), res
        assert res.monotone
        assert res.sigma_floor >= 0.95 * res.halt_threshold, res  # at most one crawl step past the threshold
    assert res.max_rate_ratio <= 1.0 + 1e-9
    assert res.away_passed, "a command leading away from the singularity passes unchanged"
    assert res.away_sigma_gain > 0.01 or res.case == "panda_shoulder"
    assert res.sign_changes_per_s <= 2.0, res


@pytest.mark.parametrize("case", ["puma_wrist", "panda_elbow"])
def test_singularity_approach(case: str) -> None:
    res = H.singularity_approach(case, steps=700, rate=1.5)
    print(f"\n[singularity] {case}: {res}")
    _assert_approach(res)


@pytest.mark.slow
@pytest.mark.parametrize("case", SWEEP_CASES)
def test_singularity_approach_all(case: str) -> None:
    _assert_approach(H.singularity_approach(case))


def test_singularity_monitor_condition_measure_and_thresholds() -> None:
    arm, q, _j, _c = H.singular_case("puma_wrist")
    mon = SingularityMonitor(30.0, 300.0, measure="condition")
    levels = []
    for q5 in np.linspace(0.6, 0.0, 61):
        qq = q.copy()
        qq[4] = q5
        arm.update(qq)
        _, st = mon.filter(arm, arm.jacobian("world"), np.zeros(6))
        assert st.level is mon.level_of(st.health)
        assert math.isclose(st.health, 1.0 / st.condition) if np.isfinite(st.condition) else st.health == 0.0
        levels.append(int(st.level))
    assert levels[0] == 0 and levels[-1] == 2 and np.all(np.diff(levels) >= 0)
    with pytest.raises(InvalidParameterError, match="halt"):
        SingularityMonitor(300.0, 30.0, measure="condition")
    with pytest.raises(InvalidParameterError, match="measure"):
        SingularityMonitor(measure="manipulability")


def test_halt_band_blocks_only_reducing_commands() -> None:
    """At a configuration in the halt band: the reducing weakest component is removed, the opposite one passes."""
    arm, q, _j, _c = H.singular_case("puma_wrist")
    q = q.copy()
    q[4] = 0.05
    arm.update(q)
    mon = SingularityMonitor()
    jac = arm.jacobian("world")
    u, _s, vt = np.linalg.svd(jac)
    slope = mon.rate_of_health(arm, q, vt[5])
    into = -np.sign(slope) * 0.1 * u[:, 5] + np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    away = np.sign(slope) * 0.1 * u[:, 5] + np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    f_into, st_into = mon.filter(arm, jac, into)
    f_away, st_away = mon.filter(arm, jac, away)
    assert st_into.level is SingularityLevel.HALT and st_into.reducing
    assert abs(float(u[:, 5] @ f_into)) < 1e-12, "the component along the weakest direction is removed"
    assert np.allclose(f_into - u[:, 5] * (u[:, 5] @ f_into), into - u[:, 5] * (u[:, 5] @ into)), "the rest passes"
    assert not st_away.reducing and np.array_equal(f_away, away)


# ====================================================================== 5. watchdog and halt
@pytest.mark.parametrize("kind", ["joystick", "heartbeat"])
def test_watchdog_zero_rate_within_timeout_plus_one_cycle(kind: str) -> None:
    run = H.watchdog(kind)
    print(f"\n[watchdog] {kind}: zero rate {run.zero_after * 1e3:.3f} ms after the last input "
          f"(timeout {run.timeout * 1e3:.0f} ms + cycle {run.dt * 1e3:.0f} ms); resume jump "
          f"{run.resume_max_jump:.2e} rad/s (steady {run.steady_max_jump:.2e})")
    assert run.timeout < run.zero_after <= run.timeout + run.dt + 1e-12
    assert run.stayed_zero
    assert run.resume_max_jump <= 5.0 * run.steady_max_jump + 1e-3, "no jump on resume"


def test_heartbeat_watchdog_on_the_real_monotonic_clock() -> None:
    arm = qprate.load_arm("panda")
    arm.set_mrf("tool_tip")
    timeout = 0.05
    safe = SafeController(RateController(arm, QPResolver(), H.DT, H.Q0["panda"]), heartbeat_timeout=timeout)
    x = np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.2])
    t_start = time.monotonic()
    t_beat = t_start
    safe.heartbeat(t_beat)
    t_silence, t_end = t_start + 2 * timeout, t_start + 5 * timeout  # beat every cycle, then stop
    rows = []
    while time.monotonic() < t_end:
        now = time.monotonic()
        if now < t_silence:
            t_beat = now
            safe.heartbeat(t_beat)
        st = safe.step(x)  # the step's time is read from time.monotonic
        rows.append((st.time, bool(np.any(st.qdot))))
        time.sleep(H.DT)
    times = np.array([r[0] for r in rows])
    moving = np.array([r[1] for r in rows])
    first_zero = int(np.flatnonzero(~moving)[0])
    assert moving[:first_zero].all() and not moving[first_zero:].any()
    cycle = times[first_zero] - times[first_zero - 1]
    assert times[first_zero - 1] - t_beat <= timeout < times[first_zero] - t_beat <= timeout + cycle


def test_halt_latches_at_the_measured_angles_until_reset() -> None:
    arm = qprate.load_arm("panda")
    arm.set_mrf("tool_tip")
    safe = SafeController(RateController(arm, QPResolver(), H.DT, H.Q0["panda"]), resume_time=0.1)
    x = np.array([0.1, -0.05, 0.05, 0.0, 0.3, 0.0])
    rng = np.random.default_rng(3)
    for k in range(50):
        safe.step(x, "world", safe.q_cmd, t=k * H.DT)
    measured = safe.q_cmd + rng.normal(0.0, 1e-3, arm.nv)  # servo lag
    safe.halt()
    st = safe.step(x, "world", measured, t=50 * H.DT)
    assert st.state is SafetyState.HALTED
    assert np.array_equal(st.q_cmd, measured) and not np.any(st.qdot), "stopped within one cycle, at the measured state"
    for k in range(51, 150):
        st = safe.step(x, "world", measured + rng.normal(0.0, 1e-4, arm.nv), t=k * H.DT)
        assert st.state is SafetyState.HALTED and np.array_equal(st.q_cmd, measured) and not np.any(st.qdot)
    safe.reset(H.Q0["panda"])  # a restart does not release the latch
    assert safe.halted
    assert safe.step(x, "world", t=150 * H.DT).state is SafetyState.HALTED
    safe.reset_halt()
    prev = np.zeros(arm.nv)
    jumps = []
    for k in range(151, 260):
        st = safe.step(x, "world", t=k * H.DT)
        jumps.append(float(np.max(np.abs(st.qdot - prev))))
        prev = st.qdot
    assert st.state is not SafetyState.HALTED and np.any(st.qdot)
    steady = float(np.max(np.abs(st.qdot)))
    assert max(jumps) <= steady * (H.DT / 0.1) * 1.5 + 1e-9, "resume through the ramp, no jump"


def test_clock_must_be_monotonic_and_times_finite() -> None:
    arm = qprate.load_arm("panda")
    safe = SafeController(RateController(arm, QPResolver(), H.DT, H.Q0["panda"]))
    safe.step(np.zeros(6), t=1.0)
    before = safe.snapshot()
    with pytest.raises(InvalidParameterError, match="monotonic"):
        safe.step(np.zeros(6), t=0.5)
    with pytest.raises(QprateError, match="t must be finite"):
        safe.step(np.zeros(6), t=float("nan"))
    with pytest.raises(QprateError):
        safe.heartbeat(float("inf"))
    assert H._same(before, safe.snapshot())


# ====================================================================== 6. direction and speed
@pytest.mark.parametrize("model", ["puma560", "panda"])
def test_scaled_resolver_keeps_the_direction(model: str) -> None:
    stats = H.direction(model, 600, seed=5, lp_check=150)
    print(f"\n[direction] {model}: {stats}")
    assert stats.worst_parallel_error <= 1e-6
    assert stats.worst_s_gap <= 1e-7, "s is the largest feasible scaling (independent LP)"
    assert stats.box_excess <= 1e-12
    assert 0 < stats.feasible < stats.samples


def test_scaled_resolver_zero_scaling_at_an_exact_singularity() -> None:
    arm, q, _j, _c = H.singular_case("puma_wrist")
    arm.update(q)
    u = np.linalg.svd(arm.jacobian("world"))[0][:, 5]
    sol = ScaledResolver().resolve(arm, arm.task(0.1 * u, "world"), q, H.DT)
    assert sol.scaling == 0.0 and not np.any(sol.qdot)


def test_qp_resolver_is_parallel_when_feasible() -> None:
    """Where the scaled resolver finds s = 1 and no bound is active, the QP resolves the command exactly."""
    arm = qprate.load_arm("panda")
    rng = np.random.default_rng(2)
    qp, scaled, checked = QPResolver(), ScaledResolver(), 0
    for _ in range(200):
        q = arm.random_configuration(rng, margin=0.3)
        arm.update(q)
        task = arm.task(rng.normal(0.0, 0.05, 6), "world")
        s = scaled.resolve(arm, task, q, H.DT)
        sol = qp.resolve(arm, task, q, H.DT)
        if s.scaling == 1.0 and not sol.active_bounds and not sol.singular:
            checked += 1
            err = np.linalg.norm(task.jacobian @ sol.qdot - task.target) / np.linalg.norm(task.target)
            assert err <= 1e-6
    assert checked > 50


def _assert_speed(stats: H.SpeedStats) -> None:
    assert stats.max_speed <= stats.v_max + SPEED_TOL
    assert stats.max_chord_speed <= stats.v_max + SPEED_TOL
    assert stats.capped > 0.5 * stats.commands


@pytest.mark.parametrize("model", ["puma560", "panda"])
def test_speed_cap_short(model: str) -> None:
    stats = H.speed(model, 2000, seed=8)
    print(f"\n[speed] {model}: {stats}")
    _assert_speed(stats)


@pytest.mark.slow
@pytest.mark.parametrize("model", ["puma560", "panda"])
def test_speed_cap_long(model: str) -> None:
    _assert_speed(H.speed(model, 100_000, seed=9))


def test_speed_cap_points_and_offsets() -> None:
    arm = qprate.load_arm("panda")
    cap = SpeedCap(0.1, [ToolPoint("flange", np.array([0.0, 0.0, 0.3]))])
    q = H.Q0["panda"]
    arm.update(q)
    qdot = np.full(arm.nv, 0.5)
    s, _speeds = cap.scale(arm, qdot, q, H.DT)
    assert s < 1.0 and float(np.max(cap.speeds(arm, s * qdot))) <= 0.1 + SPEED_TOL
    assert cap.chord_speed(arm, q, s * qdot, H.DT) <= 0.1 + SPEED_TOL
    with pytest.raises(qprate.FrameError, match="nowhere"):
        SafeController(RateController(arm, QPResolver(), H.DT, q), speed_cap=SpeedCap(points=[ToolPoint("nowhere")]))
    with pytest.raises(QprateError, match="offset"):
        ToolPoint("flange", np.array([0.0, np.nan, 0.0]))


# ====================================================================== 7. (a-priori part) the stability check
def test_force_stability_bounds_match_the_model() -> None:
    """L_stab and L_mono against the roots of z^(d+1) - z^d + L."""
    for d in range(4):
        big = stability_bound(d)
        for factor, inside in ((0.999, True), (1.001, False)):
            coeffs = np.zeros(d + 2)
            coeffs[0], coeffs[1], coeffs[-1] = 1.0, -1.0, big * factor
            if d == 0:
                coeffs = np.array([1.0, -1.0 + big * factor])
            assert bool(np.max(np.abs(np.roots(coeffs))) < 1.0) is inside
        mono = monotone_bound(d)
        coeffs = np.zeros(d + 2)
        coeffs[0], coeffs[1], coeffs[-1] = 1.0, -1.0, mono * 0.999
        if d == 0:
            coeffs = np.array([1.0, -1.0 + mono * 0.999])
        roots = np.roots(coeffs)
        dominant = roots[np.argmax(np.abs(roots))]
        assert abs(dominant.imag) < 1e-6 and dominant.real > 0


def test_force_stability_check_raises_warns_and_passes() -> None:
    dt = 2e-3
    bound = stability_bound(3)
    with pytest.raises(UnstableGainError, match="K_F") as info:
        check_force_gain([0.0, 0.0, 0.05, 0.0, 0.0, 0.0], 1e5, dt)
    assert info.value.loop_gain == pytest.approx(10.0) and info.value.bound == pytest.approx(bound)
    with pytest.warns(StabilityWarning, match="rings"):
        check_force_gain([0.0, 0.0, 0.002, 0.0, 0.0, 0.0], 1e5, dt)  # L = 0.4: stable, rings
    res = check_force_gain([0.0, 0.0, 0.0005, 0.0, 0.0, 0.0], [0, 0, 1e5, 0, 0, 0], dt)  # L = 0.1
    assert res.stable and res.monotone and res.max_stable_gain[2] == pytest.approx(bound / (1e5 * dt))
    assert check_force_gain(0.002, 1e5, dt, delay=1, action="none").stable  # L = 0.4 < 1 with one period


# ====================================================================== 8. configuration validation
_Q0 = H.Q0["panda"]
_I = pin.SE3.Identity()


def _panda() -> Arm:
    return qprate.load_arm("panda")


CONFIG_CASES = {
    "Arm velocity_limits < 0": (lambda: Arm.from_file(qprate.model_path("panda"), "base", "wrist",
                                                      velocity_limits=-np.ones(7)), "velocity.limits"),
    "Arm velocity_limits length": (lambda: Arm.from_file(qprate.model_path("panda"), "base", "wrist",
                                                         velocity_limits=np.ones(5)), "velocity_limits"),
    "Arm position_limits length": (lambda: Arm.from_file(qprate.model_path("panda"), "base", "wrist",
                                                         position_limits=(np.zeros(3), np.ones(3))), "position_limits"),
    "Arm position_limits inverted": (lambda: Arm.from_file(qprate.model_path("panda"), "base", "wrist",
                                                           position_limits=(np.ones(7), np.zeros(7))), "lower"),
    "JointBounds v_max < 0": (lambda: JointBounds(-np.ones(3), np.ones(3), -np.ones(3)), "v_max"),
    "JointBounds v_max length": (lambda: JointBounds(-np.ones(3), np.ones(3), np.ones(2)), "v_max"),
    "JointBounds a_max < 0": (lambda: JointBounds(-np.ones(3), np.ones(3), np.ones(3), -np.ones(3)), "a_max"),
    "JointBounds a_max length": (lambda: JointBounds(-np.ones(3), np.ones(3), np.ones(3), np.ones(4)), "a_max"),
    "JointBounds q_min NaN": (lambda: JointBounds(np.array([np.nan, 0, 0]), np.ones(3), np.ones(3)), "q_min"),
    "QPResolver rho < 0": (lambda: QPResolver(rho=-1.0), "rho"),
    "QPResolver task_weights length": (lambda: QPResolver(task_weights=np.ones(5)), "task_weights"),
    "QPResolver task_weights < 0": (lambda: QPResolver(task_weights=-np.ones(6)), "task_weights"),
    "QPResolver nullspace_weight 0": (lambda: QPResolver(nullspace_weight=0.0), "nullspace_weight"),
    "QPResolver singular_threshold < 0": (lambda: QPResolver(singular_threshold=-0.1), "singular_threshold"),
    "QPResolver acceleration_limits < 0": (lambda: QPResolver(acceleration_limits=-np.ones(7)), "acceleration_limits"),
    "QPResolver verify_tol 0": (lambda: QPResolver(verify_tol=0.0), "verify_tol"),
    "QPResolver unknown backend": (lambda: QPResolver("nope"), "nope"),
    "ReferenceResolver singular_threshold 0": (lambda: ReferenceResolver(0.0), "singular_threshold"),
    "ScaledResolver acceleration_limits < 0": (lambda: ScaledResolver(acceleration_limits=-np.ones(7)),
                                               "acceleration_limits"),
    "ScaledResolver range_tol 0": (lambda: ScaledResolver(range_tol=0.0), "range_tol"),
    "RateController dt 0": (lambda: RateController(_panda(), QPResolver(), 0.0, _Q0), "dt"),
    "RateController dt < 0": (lambda: RateController(_panda(), QPResolver(), -1e-3, _Q0), "dt"),
    "RateController q0 length": (lambda: RateController(_panda(), QPResolver(), 2e-3, _Q0[:5]), "q0"),
    "RateController q0 outside": (lambda: RateController(_panda(), QPResolver(), 2e-3, _Q0 + 10), "q0"),
    "JoystickSource gains < 0": (lambda: JoystickSource(-1.0), "K_HC"),
    "JoystickSource gains length": (lambda: JoystickSource(np.ones(5)), "K_HC"),
    "JoystickSource timeout 0": (lambda: JoystickSource(timeout=0.0), "timeout"),
    "JoystickSource deadband < 0": (lambda: JoystickSource(deadband=-0.1), "deadband"),
    "JoystickSource max_rate_change 0": (lambda: JoystickSource(max_rate_change=0.0), "max_rate_change"),
    "JoystickSource pose_scale < 0": (lambda: JoystickSource(pose_scale=-1.0), "pose_scale"),
    "ForceSource gains < 0": (lambda: ForceSource(-0.01), "K_F"),
    "ForceSource gains length": (lambda: ForceSource(np.ones(4)), "K_F"),
    "ForceSource tool_mass < 0": (lambda: ForceSource(0.01, tool_mass=-1.0), "tool_mass"),
    "ForceSource tool_com length": (lambda: ForceSource(0.01, tool_com=np.zeros(2)), "tool_com"),
    "ForceSource timeout < 0": (lambda: ForceSource(0.01, timeout=-1.0), "timeout"),
    "VisionSource gains < 0": (lambda: VisionSource(-1.0), "K_V"),
    "VisionSource max_linear 0": (lambda: VisionSource(1.0, max_linear=0.0), "max_linear"),
    "VisionSource timeout 0": (lambda: VisionSource(1.0, timeout=0.0), "timeout"),
    "PositionSource gains < 0": (lambda: PositionSource(_I, -1.0), "K_P"),
    "PositionSource gains length": (lambda: PositionSource(_I, np.ones(3)), "K_P"),
    "SummingJunction duplicate names": (lambda: SummingJunction([JoystickSource(), JoystickSource()]), "distinct"),
    "Plant control_rate 0": (lambda: Plant.from_shipped("panda", control_rate=0.0), "control_rate"),
    "Plant control_rate not a multiple": (lambda: Plant.from_shipped("panda", control_rate=333.0), "control_rate"),
    "Plant encoder_resolution < 0": (lambda: Plant.from_shipped("panda", encoder_resolution=-1e-3),
                                     "encoder_resolution"),
    "Plant gains < 0": (lambda: Plant.from_shipped("panda", gains={"joint1": (-1.0, 0.0, 0.0)}), "gains"),
    "Plant gains length": (lambda: Plant.from_shipped("panda", gains={"joint1": (1.0, 0.0)}), "gains"),
    "LoadBalancer weights < 0": (lambda: LoadBalancer([_I, _I], [-1.0, -1.0]), "weights"),
    "LoadBalancer weights length": (lambda: LoadBalancer([_I, _I], [np.ones(6)]), "weight"),
    "LoadBalancer tol 0": (lambda: LoadBalancer([_I, _I], tol=0.0), "tol"),
    "LoadBalancer bounds inverted": (lambda: LoadBalancer([_I, _I], lower=[np.ones(6)] * 2,
                                                          upper=[np.zeros(6)] * 2), "lower"),
    "Cell position_tolerance 0": (lambda: Cell([qprate.load_arm("dual_panda", "left_"),
                                                qprate.load_arm("dual_panda", "right_")], position_tolerance=0.0),
                                  "position_tolerance"),
    "SafeController heartbeat_timeout 0": (lambda: SafeController(RateController(_panda(), QPResolver(), 2e-3, _Q0),
                                                                  heartbeat_timeout=0.0), "heartbeat_timeout"),
    "SafeController resume_time < 0": (lambda: SafeController(RateController(_panda(), QPResolver(), 2e-3, _Q0),
                                                              resume_time=-1.0), "resume_time"),
    "SingularityMonitor halt above decelerate": (lambda: SingularityMonitor(0.02, 0.06), "halt"),
    "SingularityMonitor min_scale > 1": (lambda: SingularityMonitor(min_scale=2.0), "min_scale"),
    "SpeedCap v_max 0": (lambda: SpeedCap(0.0), "v_max"),
    "SpeedCap v_max < 0": (lambda: SpeedCap(-0.25), "v_max"),
    "check_force_gain dt 0": (lambda: check_force_gain(0.01, 1e4, 0.0), "dt"),
    "check_force_gain gains < 0": (lambda: check_force_gain(-0.01, 1e4, 2e-3), "K_F"),
    "check_force_gain delay < 0": (lambda: check_force_gain(0.01, 1e4, 2e-3, delay=-1), "delay"),
    # Values that are not numbers at all, several of which a bare float() or np.array(dtype=float) accepts.
    "JoystickSource gains string": (lambda: JoystickSource().set_gains("x"), "K_HC"),
    "JoystickSource gains numeric string": (lambda: JoystickSource("0.2"), "K_HC"),
    "ForceSource gains None": (lambda: ForceSource(0.01).set_gains(None), "K_F"),
    "VisionSource gains object": (lambda: VisionSource(object()), "K_V"),
    "PositionSource gains bool": (lambda: PositionSource(_I, True), "K_P"),
    "QPResolver task_weights strings": (lambda: QPResolver(task_weights=["1"] * 6), "task_weights"),
    "RateController dt string": (lambda: RateController(_panda(), QPResolver(), "0.002", _Q0), "dt"),
    "JointBounds v_max string": (lambda: JointBounds(-np.ones(3), np.ones(3), "1"), "v_max"),
    "SpeedCap v_max None": (lambda: SpeedCap(None), "v_max"),  # type: ignore[arg-type]
    "SafeController resume_time string": (lambda: SafeController(RateController(_panda(), QPResolver(), 2e-3, _Q0),
                                                                 resume_time="0.1"), "resume_time"),
}


@pytest.mark.parametrize("case", list(CONFIG_CASES))
def test_configuration_validation_names_the_field(case: str) -> None:
    build, field = CONFIG_CASES[case]
    with pytest.raises(QprateError, match=field):
        build()


NOT_NUMBERS = ("x", "0.5", b"1", None, object(), {"k": 1.0}, True, 1.0 + 2.0j, ["0.1"] * 6,
               [0.1, "a", 0.1, 0.1, 0.1, 0.1], [1.0 + 0.0j] * 6, [[0.1, 0.1], [0.1]])
# ids stable across processes (an object's repr holds its address, which pytest-xdist workers disagree on)
NOT_NUMBER_IDS = [type(v).__name__ if type(v) is object else repr(v)[:24] for v in NOT_NUMBERS]


@pytest.mark.parametrize("value", NOT_NUMBERS, ids=NOT_NUMBER_IDS)
def test_non_numeric_gains_raise_a_named_error_naming_the_field(value: object) -> None:
    """Strings, numeric strings, bytes, None, objects, dicts, bools, complex numbers and ragged lists as gains."""
    for src, field in ((JoystickSource(0.1), "K_HC"), (ForceSource(0.01), "K_F"), (VisionSource(0.5), "K_V"),
                       (PositionSource(_I, 1.0), "K_P")):
        before = src.gains.copy()
        with pytest.raises(QprateError, match=field):
            src.set_gains(value)
        assert np.array_equal(src.gains, before), "nothing changed"


@pytest.mark.parametrize("value", NOT_NUMBERS, ids=NOT_NUMBER_IDS)
def test_non_numeric_inputs_raise_named_errors_before_any_state_change(value: object) -> None:
    """The same values as samples, wrenches, encoder readings, twists and times of a supervised step."""
    arm = _panda()
    safe = SafeController(RateController(arm, QPResolver(), H.DT, _Q0))
    stick = JoystickSource(0.1)
    force = ForceSource(0.01)
    before = (safe.snapshot(), stick.sample, force.reading, force.bad_samples)
    with pytest.raises(QprateError, match="joystick sample"):
        stick.push(value, 0.0)
    with pytest.raises(QprateError, match="wrench_S"):
        force.set_wrench(value, 0.0)
    with pytest.raises(QprateError, match="xdot_mrf"):
        safe.step(value, "world", t=0.0)
    if value is not None:  # None means "the commanded angles" for q_measured, and "clock()" for t
        with pytest.raises(QprateError, match="q_measured"):
            safe.step(np.zeros(6), "world", value, t=0.0)
        with pytest.raises(QprateError, match="t must be"):
            safe.step(np.zeros(6), "world", t=value)
    assert H._same(before, (safe.snapshot(), stick.sample, force.reading, force.bad_samples))


def test_real_number_types_are_still_accepted() -> None:
    """ints, numpy scalars, 0-d arrays and Fractions are numbers: accepted as before."""
    from fractions import Fraction

    src = JoystickSource()
    for value, expect in ((1, 1.0), (np.float32(0.5), 0.5), (np.array(0.25), 0.25), (Fraction(1, 4), 0.25),
                          (np.arange(6), np.arange(6.0)), ([1, 2.0, 3, 4, 5, 6], np.arange(1.0, 7.0))):
        src.set_gains(value)
        assert np.array_equal(src.gains, np.broadcast_to(expect, (6,)))
    assert RateController(_panda(), QPResolver(), np.float32(0.002), _Q0).dt == pytest.approx(0.002)


def test_safe_controller_rejects_non_controllers() -> None:
    with pytest.raises(InvalidParameterError, match="RateController"):
        SafeController(object())  # type: ignore[arg-type]
    with pytest.raises(InvalidParameterError, match="SingularityMonitor"):
        SafeController(RateController(_panda(), QPResolver(), 2e-3, _Q0), singularity=0.05)  # type: ignore[arg-type]


def test_path_enum_unchanged() -> None:
    """The safety layer reports stops with the existing Path.ZERO (no new path values)."""
    arm = _panda()
    safe = SafeController(RateController(arm, QPResolver(), H.DT, _Q0), heartbeat_timeout=0.01)
    st = safe.step(np.array([0.1, 0, 0, 0, 0, 0]), t=1.0)
    assert st.state is SafetyState.WATCHDOG_STOP and st.solution.path is Path.ZERO and not np.any(st.qdot)
