"""The discrete-time force-loop model (qprate.safety.loop_model, docs/stability.md).

* The numerical bounds equal the closed forms: pure delay (``L_stab(d)``, ``L_mono(d)`` of
  :mod:`qprate.safety.stability`) and a first-order lag without delay (derived below), and
  the stable bound equals the gain margin of the open loop's frequency response.
* A simulation of the loop in continuous time (the servo's lag integrated by RK4 over each
  period, the reference ramped or held, delays as queues), independent of the model's
  transfer function, settles monotonically just below the monotone bound, overshoots just
  above it, and decays / diverges just below / above the stable bound.
* The loop gains' factors: a simulation of n arms on grasp springs holding one payload
  against a contact, under the common and differential laws, has its stability boundary
  where ``L_c = K_c k dt`` and ``L_d = n / (n - 1) K_d k_cc dt`` reach the bound.
* Gains from a margin round-trip; the schedule caps; the servo fit recovers a lag; every
  bad input raises its named error.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from qprate.errors import CellSizeError, InputShapeError, InvalidParameterError, NonFiniteInputError, SettingRangeError
from qprate.safety.loop_model import (
    MAX_DELAY,
    ForceLoopModel,
    GainSchedule,
    ServoStepFit,
    cap_gain,
    differential_for_stiffness,
    fit_servo_step,
    gain_for_stiffness,
    loop_factor,
)
from qprate.safety.stability import monotone_bound, stability_bound

DT = 0.004


# ---------------------------------------------------------------------- closed forms
@pytest.mark.parametrize("d", range(9))
def test_pure_delay_bounds_equal_the_closed_forms(d: int) -> None:
    for n_s in sorted({0, d // 2, d}):
        model = ForceLoopModel(DT, servo_delay=n_s, measurement_delay=d - n_s)
        assert abs(model.stable_gain_bound() - stability_bound(d)) < 1e-9
        assert abs(model.monotone_gain_bound() - monotone_bound(d)) < 1e-9
        coeffs = np.zeros(d + 2)
        coeffs[0], coeffs[1], coeffs[-1] = 1.0, -1.0, 0.3
        if d == 0:
            coeffs = np.array([1.0, -0.7])
        assert np.array_equal(model.characteristic_polynomial(0.3), coeffs)  # z^(d+1) - z^d + L, exactly
        # at the stable bound the dominant pair sits at angle pi / (2 d + 1): f = 1 / (2 (2 d + 1) dt)
        assert model.oscillation_frequency(model.stable_gain_bound()) == pytest.approx(1 / (2 * (2 * d + 1) * DT),
                                                                                     rel=1e-6)


def test_default_model_is_the_check_force_gain_model() -> None:
    model = ForceLoopModel(DT)
    assert model.delay == 3 and model.tau == 0.0
    assert abs(model.stable_gain_bound() - stability_bound(3)) < 1e-9
    assert abs(model.monotone_gain_bound() - monotone_bound(3)) < 1e-9
    assert model.gain_bound("stable") == model.stable_gain_bound()
    assert model.gain_bound() == model.monotone_gain_bound()


@pytest.mark.parametrize("tau", [0.1 * DT, 0.5 * DT, DT, 3 * DT, 20 * DT])
def test_lag_without_delay_zoh_closed_forms(tau: float) -> None:
    """Without delay, held reference: z^2 + (L (1 - a) - 1 - a) z + a.

    Jury: |a| < 1 always; ``1 - c1 + c0 > 0`` iff ``L < 2 (1 + a) / (1 - a)``. Real positive
    roots while ``1 + a - L (1 - a) >= 2 sqrt(a)``, i.e. ``L <= (1 - sqrt a) / (1 + sqrt a)``.
    """
    model = ForceLoopModel(DT, tau=tau, servo_delay=0, measurement_delay=0, hold="zoh")
    a = math.exp(-DT / tau)
    assert model.pole == a
    assert model.stable_gain_bound() == pytest.approx(2 * (1 + a) / (1 - a), rel=1e-9, abs=1e-9)
    assert model.monotone_gain_bound() == pytest.approx((1 - math.sqrt(a)) / (1 + math.sqrt(a)), rel=1e-9,
                                                        abs=1e-9)


@pytest.mark.parametrize("tau", [0.1 * DT, 0.5 * DT, DT, 3 * DT, 20 * DT])
def test_lag_without_delay_ramp_closed_forms(tau: float) -> None:
    """Without delay, ramped reference: z^2 + (L b1 - 1 - a) z + (a + L b0).

    Jury: ``c0 < 1`` iff ``L < (1 - a) / b0``; ``1 - c1 + c0 > 0`` iff ``L < 2 (1 + a) / (b1 - b0)``
    (when ``b1 > b0``). Real roots while the discriminant ``(1 + a - L b1)^2 - 4 (a + L b0) >= 0``,
    the smaller root in L of ``b1^2 L^2 - (2 (1 + a) b1 + 4 b0) L + (1 - a)^2``.
    """
    model = ForceLoopModel(DT, tau=tau, servo_delay=0, measurement_delay=0, hold="ramp")
    a = math.exp(-DT / tau)
    b1 = 1 - tau / DT * (1 - a)
    b0 = tau / DT * (1 - a) - a
    stab = (1 - a) / b0
    if b1 > b0:
        stab = min(stab, 2 * (1 + a) / (b1 - b0))
    p = 2 * (1 + a) * b1 + 4 * b0
    mono = (p - math.sqrt(p * p - 4 * b1**2 * (1 - a) ** 2)) / (2 * b1**2)
    assert model.stable_gain_bound() == pytest.approx(stab, rel=1e-9)
    assert model.monotone_gain_bound() == pytest.approx(mono, rel=1e-9)


def _gain_margin(model: ForceLoopModel) -> float:
    """``1 / |P(e^jw)|`` at the first phase crossover of ``P = z^-d S(z) / (z - 1)`` (Nyquist)."""
    a, d, tau = model.pole, model.delay, model.tau
    if tau == 0.0:
        b1, b0 = 1.0, 0.0
    elif model.hold == "zoh":
        b1, b0 = 1 - a, 0.0
    else:
        b1, b0 = 1 - tau / DT * (1 - a), tau / DT * (1 - a) - a

    def phase(w: float) -> float:  # arg of z^-d (b1 z + b0) / ((z - a)(z - 1)), continuous on (0, pi)
        z = complex(math.cos(w), math.sin(w))
        return -w * (d + 0.5) - math.pi / 2 + math.atan2((b1 * z + b0).imag, (b1 * z + b0).real) \
            - math.atan2((z - a).imag, (z - a).real) + math.pi

    w = brentq(phase, 1e-9, math.pi - 1e-12, xtol=1e-15)
    z = complex(math.cos(w), math.sin(w))
    return abs((z - a) * (z - 1) * z**d / (b1 * z + b0))


@pytest.mark.parametrize("hold", ["ramp", "zoh"])
@pytest.mark.parametrize(("tau", "n_s", "n_m"), [(0.004, 1, 0), (0.01, 0, 1), (0.006, 2, 1), (0.02, 1, 2)])
def test_stable_bound_is_the_gain_margin(hold: str, tau: float, n_s: int, n_m: int) -> None:
    model = ForceLoopModel(DT, tau=tau, servo_delay=n_s, measurement_delay=n_m, hold=hold)
    assert model.stable_gain_bound() == pytest.approx(_gain_margin(model), rel=1e-9)


@settings(max_examples=25, deadline=None)
@given(lag=st.floats(0.0, 20.0), n_s=st.integers(0, 4), n_m=st.integers(0, 4), hold=st.sampled_from(["ramp", "zoh"]))
def test_bounds_bracket_the_roots(lag: float, n_s: int, n_m: int, hold: str) -> None:
    model = ForceLoopModel(DT, tau=lag * DT, servo_delay=n_s, measurement_delay=n_m, hold=hold)
    stab, mono = model.stable_gain_bound(), model.monotone_gain_bound()
    assert 0.0 < mono < stab
    assert model.is_stable(0.999 * stab) and not model.is_stable(1.001 * stab)
    assert model.is_monotone(0.999 * mono) and not model.is_monotone(1.001 * mono)
    assert model.is_stable(mono) and model.is_monotone(mono * 0.5)


# ---------------------------------------------------------------------- the loop simulated in continuous time
def _simulate(model: ForceLoopModel, big_l: float, steps: int, substeps: int = 40) -> np.ndarray:
    """Force error ``e_n = 1 - F(t_n)`` after a unit step of the desired force, loop at rest (k = 1)."""
    dt, tau, n_s, n_m = model.dt, model.tau, model.servo_delay, model.measurement_delay
    gain = big_l / dt
    cmds: list[float] = []

    def cmd(j: int) -> float:
        return cmds[j] if j >= 0 else 0.0

    force, x, h = [0.0], 0.0, dt / substeps
    for n in range(steps):
        measured = force[n - n_m] if n >= n_m else 0.0
        cmds.append(cmd(n - 1) + dt * gain * (1.0 - measured))  # integrate the commanded rate
        end = cmd(n - n_s)  # the servo's reference over [t_n, t_(n+1)], delayed n_s periods
        start = end if model.hold == "zoh" else cmd(n - 1 - n_s)
        if tau == 0.0:
            x = end
        else:
            def f(s: float, xs: float, start: float = start, end: float = end) -> float:
                return (start + (end - start) * s / dt - xs) / tau

            for j in range(substeps):
                s = j * h
                k1 = f(s, x)
                k2 = f(s + h / 2, x + h / 2 * k1)
                k3 = f(s + h / 2, x + h / 2 * k2)
                k4 = f(s + h, x + h * k3)
                x += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        force.append(x)
    return 1.0 - np.array(force)


SIM_MODELS = [
    {},
    {"tau": 0.01, "servo_delay": 0, "measurement_delay": 1},
    {"tau": 0.006, "servo_delay": 1, "measurement_delay": 1, "hold": "zoh"},
    {"tau": 0.004, "servo_delay": 0, "measurement_delay": 0},
]


@pytest.mark.parametrize("kwargs", SIM_MODELS)
def test_simulated_loop_overshoots_exactly_above_the_monotone_bound(kwargs: dict) -> None:
    model = ForceLoopModel(DT, **kwargs)
    mono = model.monotone_gain_bound()
    below = _simulate(model, 0.98 * mono, 500)
    assert below.min() >= -1e-13 and np.max(np.diff(below)) <= 1e-13  # settles, never past the target
    assert below[-1] < 0.05
    above = _simulate(model, 1.02 * mono, 500)
    assert above.min() < -1e-12 and np.max(np.diff(above)) > 1e-12  # past the target, then back


@pytest.mark.parametrize("kwargs", SIM_MODELS)
def test_simulated_loop_diverges_exactly_above_the_stable_bound(kwargs: dict) -> None:
    model = ForceLoopModel(DT, **kwargs)
    stab = model.stable_gain_bound()
    below = np.abs(_simulate(model, 0.98 * stab, 1200))
    assert below[-200:].max() < 0.1 * below[:200].max()
    above = np.abs(_simulate(model, 1.02 * stab, 1200))
    assert above[-200:].max() > 10.0 * above[:200].max()


# ---------------------------------------------------------------------- the factors of the two loops
def _cell(n: int, k_s: float, k_c: float, law: Callable[[np.ndarray], np.ndarray], d: int, steps: int,
          start: np.ndarray) -> np.ndarray:
    """``(steps, n)`` commanded positions of n arms on grasp springs k_s holding one payload against a contact k_c.

    Arm i's commanded position x_i (no lag); the payload at p with ``sum_i k_s (x_i - p) = k_c p``;
    tool i's force on the payload ``F_i = k_s (x_i - p)``, read d periods late; ``E_i = -F_i``
    (FMA); ``x += dt law(E)``.
    """
    x = start.copy()
    hist = [np.zeros(n)] * d
    out = np.empty((steps, n))
    for j in range(steps):
        p = k_s * x.sum() / (n * k_s + k_c)
        hist.append(k_s * (x - p))
        x = x + DT * law(-hist.pop(0))
        out[j] = x
    return out


def _two_loops(gain_c: float, gain_d: float) -> Callable[[np.ndarray], np.ndarray]:
    """``x_i = K_c sum_j E_j + K_d (E_i - sum_j E_j / n)`` (equal shares)."""
    return lambda e: gain_c * e.sum() + gain_d * (e - e.mean())


def _peaks(x: np.ndarray) -> tuple[float, float]:
    """Peak |common| and |differential| motion over the last 100 steps."""
    common = np.abs(x.mean(axis=1))
    diff = np.max(np.abs(x - x.mean(axis=1, keepdims=True)), axis=1)
    return float(common[-100:].max()), float(diff[-100:].max())


@pytest.mark.parametrize("n", [2, 3])
def test_loop_factors_from_a_simulated_cell(n: int) -> None:
    k_s, k_c, d = 8e3, 2e4, 3
    model = ForceLoopModel(DT)
    stab = model.stable_gain_bound()
    # the closed-chain stiffness: force on arm 1 per displacement of its grasp against the others (payload free)
    k_cc = k_s * (1 - 1 / n)
    k_eff = n * k_s * k_c / (n * k_s + k_c)  # the contact in series with the n grasps in parallel
    common = np.ones(n) * 1e-3
    differential = np.zeros(n)
    differential[0], differential[1] = 1e-3, -1e-3
    for factor, decays in ((0.98, True), (1.02, False)):
        k_d = factor * gain_for_stiffness(k_cc, model, 1.0, loop="closed_chain", bound="stable", arms=n)
        k_c_gain = factor * gain_for_stiffness(k_eff, model, 1.0, loop="contact", bound="stable")
        assert model.loop_gain(k_d, k_cc, loop="closed_chain", arms=n) == pytest.approx(factor * stab, rel=1e-12)
        _, diff_peak = _peaks(_cell(n, k_s, k_c, _two_loops(0.0, k_d), d, 1500, differential))
        com_peak, _ = _peaks(_cell(n, k_s, k_c, _two_loops(k_c_gain, 0.0), d, 1500, common))
        assert bool(diff_peak < 1e-4) is decays and bool(diff_peak > 1e-2) is not decays
        assert bool(com_peak < 1e-4) is decays and bool(com_peak > 1e-2) is not decays
        # the two loops do not couple: the differential gain alone leaves a common start where it is
        com_only, diff_zero = _peaks(_cell(n, k_s, k_c, _two_loops(0.0, k_d), d, 200, common))
        assert diff_zero < 1e-15 and com_only == pytest.approx(1e-3, rel=1e-12)


def test_per_arm_fma_is_both_loops_at_once() -> None:
    """Per-arm FMA ``x_i = K_F E_i`` on n arms is the two loops with ``K_c = K_F / n`` and ``K_d = K_F``."""
    k_s, k_c, d = 8e3, 2e4, 3
    k_f = 0.004
    for n, start in ((2, np.array([1.3e-3, -0.4e-3])), (3, np.array([1.3e-3, -0.4e-3, 0.2e-3]))):
        per_arm = _cell(n, k_s, k_c, lambda e: k_f * e, d, 300, start)
        two_loops = _cell(n, k_s, k_c, _two_loops(k_f / n, k_f), d, 300, start)
        assert np.allclose(per_arm, two_loops, rtol=0.0, atol=1e-15)
    model = ForceLoopModel(DT)
    assert loop_factor("closed_chain", 2) == 2.0 and loop_factor("closed_chain", 4) == pytest.approx(4 / 3)
    assert loop_factor("contact", 5) == 1.0
    assert model.loop_gain(k_f, k_s / 2, loop="closed_chain")[()] == pytest.approx(2 * k_f * k_s / 2 * DT, rel=1e-15)


# ---------------------------------------------------------------------- gains from a margin
@pytest.mark.parametrize("bound", ["monotone", "stable"])
@pytest.mark.parametrize(("loop", "arms"), [("contact", 2), ("closed_chain", 2), ("closed_chain", 3)])
def test_gain_for_stiffness_round_trip(bound: str, loop: str, arms: int) -> None:
    model = ForceLoopModel(DT, tau=0.008, servo_delay=1, measurement_delay=1)
    k = np.array([1e3, 3e4, 1e5, 0.0, 20.0, 5.0])
    gains = gain_for_stiffness(k, model, 0.5, loop=loop, bound=bound, arms=arms)
    assert isinstance(gains, np.ndarray) and gains.shape == (6,) and gains[3] == np.inf
    big_l = model.loop_gain(np.where(k > 0, gains, 0.0), k, loop=loop, arms=arms)
    target = 0.5 * model.gain_bound(bound)
    assert np.allclose(big_l[k > 0], target, rtol=1e-12, atol=0.0) and big_l[3] == 0.0
    scalar = gain_for_stiffness(1e4, model, 0.25, loop=loop, bound=bound, arms=arms)
    assert isinstance(scalar, float)
    assert scalar == pytest.approx(0.25 * model.gain_bound(bound) / (loop_factor(loop, arms) * 1e4 * DT), rel=1e-15)


@pytest.mark.parametrize("arms", [2, 3])
def test_differential_factor_puts_the_closed_chain_at_the_margin(arms: int) -> None:
    """``beta = min(1, m L_mono / (n/(n-1) K_F k_cc dt))``; where it is below 1 the loop is at ``m L_mono`` exactly."""
    model = ForceLoopModel(0.004)
    k_f = np.array([3e-3, 5e-4, 1.5e-3, 5e-3, 0.0, 2.8e-3])
    k_cc = np.array([2.5e4, 5e3, 7.4e3, 0.0, 3e3, 1.1e3])
    beta = differential_for_stiffness(k_f, k_cc, model, 0.5, arms=arms)
    factor = arms / (arms - 1.0)
    with np.errstate(divide="ignore"):
        closed = np.minimum(1.0, 0.5 * model.monotone_gain_bound() / (factor * k_f * k_cc * 0.004))
    closed[k_f == 0.0] = 1.0
    np.testing.assert_allclose(beta, closed, rtol=1e-12, atol=0)
    assert beta[3] == 1.0 and beta[4] == 1.0 and 0.0 < beta[0] < beta[2] < 1.0 and beta[1] == 1.0
    below = beta < 1.0
    loop_gain = model.loop_gain(beta * k_f, k_cc, loop="closed_chain", arms=arms)
    np.testing.assert_allclose(loop_gain[below], 0.5 * model.monotone_gain_bound(), rtol=1e-12)
    assert np.all(loop_gain[~below] <= 0.5 * model.monotone_gain_bound())
    stable = differential_for_stiffness(k_f, k_cc, model, 1.0, bound="stable", arms=arms)
    assert np.all(stable >= beta)
    with pytest.raises(InvalidParameterError, match="margin"):
        differential_for_stiffness(k_f, k_cc, model, 1.5)
    with pytest.raises(InvalidParameterError, match="K_F"):
        differential_for_stiffness(-k_f, k_cc, model, 0.5)
    with pytest.raises(NonFiniteInputError):
        differential_for_stiffness(k_f, np.full(6, np.nan), model, 0.5)


def test_cap_gain_and_the_schedule_agree() -> None:
    model = ForceLoopModel(DT)
    nominal = np.array([0.01, 0.01, 0.002, 0.1, 0.1, 0.1])
    schedule = GainSchedule(model, nominal, margin=0.5, loop="closed_chain", bound="stable")
    rng = np.random.default_rng(3)
    for _ in range(20):
        k = rng.uniform(0.0, 3e4, 6)
        k[rng.integers(0, 6)] = 0.0
        capped = schedule.gains(k)
        assert np.array_equal(capped, cap_gain(nominal, k, model, 0.5, loop="closed_chain", bound="stable"))
        assert np.all(capped <= nominal)
        assert np.all(model.loop_gain(capped, k, loop="closed_chain") <= 0.5 * model.stable_gain_bound() * (1 + 1e-15))
        capped_where = capped < nominal
        big_l = model.loop_gain(capped, k, loop="closed_chain")
        assert np.allclose(big_l[capped_where], 0.5 * model.stable_gain_bound(), rtol=1e-12)
    assert schedule.limit == pytest.approx(0.5 * model.stable_gain_bound() / (2 * DT), rel=1e-15)
    out = schedule.gains(np.zeros(6))
    assert np.array_equal(out, nominal) and not out.flags.writeable
    twin = copy.deepcopy(schedule)
    k = np.full(6, 2e4)
    assert np.array_equal(twin.gains(k), cap_gain(nominal, k, model, 0.5, loop="closed_chain", bound="stable"))
    assert np.array_equal(schedule.gains(np.zeros(6)), nominal)


# ---------------------------------------------------------------------- servo calibration
def _step(t: np.ndarray, tau: float, theta: float, y0: float = 0.2, amp: float = 0.02) -> np.ndarray:
    return y0 + amp * -np.expm1(-np.maximum(t - theta, 0.0) / tau)


def test_servo_fit_recovers_a_lag_and_dead_time() -> None:
    t = np.arange(0.0, 0.3, 0.0005)
    fit = fit_servo_step(t, _step(t, 0.012, 0.0062))
    assert fit.tau == pytest.approx(0.012, rel=1e-6) and fit.dead_time == pytest.approx(0.0062, rel=1e-6)
    assert fit.offset == pytest.approx(0.2, rel=1e-9) and fit.amplitude == pytest.approx(0.02, rel=1e-6)
    assert fit.rms < 1e-9
    noisy = _step(t, 0.012, 0.0062) + np.random.default_rng(7).normal(0.0, 2e-4, t.size)  # 1 % of the step
    fit = fit_servo_step(t, noisy)
    assert abs(fit.tau - 0.012) < 0.03 * 0.012 and abs(fit.dead_time - 0.0062) < 0.3e-3
    assert fit.rms == pytest.approx(2e-4, rel=0.1)
    model = fit.model(DT, measurement_delay=1)
    assert model.servo_delay == 2 and model.tau == fit.tau and model.measurement_delay == 1
    assert ServoStepFit(0.01, 0.0, 0.0, 1.0, 0.0).model(DT).servo_delay == 0


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize(("kwargs", "error"), [
    ({"dt": 0.0}, InvalidParameterError),
    ({"dt": -1e-3}, InvalidParameterError),
    ({"dt": float("nan")}, NonFiniteInputError),
    ({"dt": "0.004"}, InvalidParameterError),
    ({"dt": DT, "tau": -0.001}, InvalidParameterError),
    ({"dt": DT, "tau": float("inf")}, NonFiniteInputError),
    ({"dt": DT, "tau": 1001 * DT}, SettingRangeError),
    ({"dt": DT, "servo_delay": -1}, InvalidParameterError),
    ({"dt": DT, "servo_delay": 1.0}, InvalidParameterError),
    ({"dt": DT, "measurement_delay": True}, InvalidParameterError),
    ({"dt": DT, "servo_delay": MAX_DELAY, "measurement_delay": 1}, SettingRangeError),
    ({"dt": DT, "hold": "foh"}, InvalidParameterError),
])
def test_bad_model_parameters(kwargs: dict, error: type) -> None:
    with pytest.raises(error):
        ForceLoopModel(**kwargs)


def test_bad_arguments() -> None:
    model = ForceLoopModel(DT)
    bad = [
        (lambda: model.characteristic_polynomial(-0.1), InvalidParameterError),
        (lambda: model.roots(float("nan")), NonFiniteInputError),
        (lambda: model.gain_bound("safe"), InvalidParameterError),
        (lambda: model.loop_gain(-0.01, 1e4), InvalidParameterError),
        (lambda: model.loop_gain(0.01, [1e4, float("nan")]), NonFiniteInputError),
        (lambda: model.loop_gain(0.01, [[1e4]]), InputShapeError),
        (lambda: model.loop_gain(0.01, "stiff"), InvalidParameterError),
        (lambda: loop_factor("squeeze"), InvalidParameterError),
        (lambda: loop_factor("closed_chain", 1), CellSizeError),
        (lambda: loop_factor("closed_chain", 2.0), CellSizeError),
        (lambda: gain_for_stiffness(1e4, model, 0.0), InvalidParameterError),
        (lambda: gain_for_stiffness(1e4, model, 1.5), InvalidParameterError),
        (lambda: gain_for_stiffness(-1.0, model), InvalidParameterError),
        (lambda: gain_for_stiffness(1e4, "model"), InvalidParameterError),  # type: ignore[arg-type]
        (lambda: gain_for_stiffness(1e4, model, bound="ringing"), InvalidParameterError),
        (lambda: cap_gain(-0.01, 1e4, model), InvalidParameterError),
        (lambda: GainSchedule(model, [0.01] * 5), InputShapeError),
        (lambda: GainSchedule(model, 0.01, size=0), InvalidParameterError),
        (lambda: GainSchedule(model, 0.01).gains(np.full(5, 1e4)), InputShapeError),
        (lambda: GainSchedule(model, 0.01).gains(np.array([1e4] * 5 + [np.nan])), NonFiniteInputError),
        (lambda: GainSchedule(model, 0.01).gains(np.array([1e4] * 5 + [-1.0])), InvalidParameterError),
        (lambda: fit_servo_step(np.arange(5.0), np.arange(5.0)), InputShapeError),
        (lambda: fit_servo_step(np.arange(10.0), np.arange(9.0)), InputShapeError),
        (lambda: fit_servo_step(np.zeros(10), np.arange(10.0)), InvalidParameterError),
        (lambda: fit_servo_step(np.arange(10.0), np.ones(10)), InvalidParameterError),
        (lambda: fit_servo_step(np.arange(10.0), [0.0] * 9 + [np.inf]), NonFiniteInputError),
        (lambda: fit_servo_step(np.arange(10.0), "y"), InputShapeError),
        (lambda: ServoStepFit(0.01, 0.0, 0.0, 1.0, 0.0).model(0.0), InvalidParameterError),
    ]
    for call, error in bad:
        with pytest.raises(error):
            call()
