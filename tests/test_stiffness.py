"""The online stiffness estimate (qprate.sources.stiffness, docs/stability.md).

* Exact on noise-free data (per MRF axis, along given directions, and for the closed chain
  of two arms from the internal wrench and the relative motion).
* With seeded noise: within 4 reported standard deviations, and the reported variance is
  calibrated (the spread of the normalised error over 40 seeds is 1 within 25 %).
* Tracks a step change of the stiffness with forgetting; keeps the old one without.
* Gated: no change at all without excitation or out of contact; an old anchor is replaced.
* Every bad input raises its named error before any state changes.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qprate.errors import InputShapeError, InvalidParameterError, NonFiniteInputError
from qprate.sources.stiffness import ClosedChainStiffnessEstimator, StiffnessEstimator

K = np.array([1e4, 2e4, 5e3, 50.0, 80.0, 20.0])  # [N/m] x3, [N m/rad] x3
F0 = -np.array([20.0, 20.0, 20.0, 5.0, 5.0, 5.0])  # preload: in contact on every axis
MOTION = np.array([5e-5, 5e-5, 5e-5, 5e-4, 5e-4, 5e-4])  # per-reading motion scale [m, rad]


def _run(est: StiffnessEstimator, k: np.ndarray, steps: int, rng: np.random.Generator, noise: float = 0.0,
         x: np.ndarray | None = None) -> np.ndarray:
    """Feed ``steps`` readings of a spring ``F = F0 - k x`` under a random walk of the MRF; return x."""
    x = np.zeros(6) if x is None else x
    for _ in range(steps):
        dx = rng.normal(0.0, 1.0, 6) * MOTION
        x = x + dx
        est.update(F0 - k * x + rng.normal(0.0, noise, 6), dx)
    return x


def test_exact_on_noise_free_data() -> None:
    est = StiffnessEstimator(min_motion=[1e-5] * 3 + [1e-4] * 3)
    assert np.array_equal(est.stiffness, np.zeros(6)) and np.all(est.count == 0) and np.all(np.isinf(est.variance))
    _run(est, K, 300, np.random.default_rng(0))
    assert np.all(est.count > 50)
    assert np.allclose(est.stiffness, K, rtol=1e-12, atol=0.0)
    assert np.all(est.variance < 1e-12 * K**2)


def test_exact_along_directions() -> None:
    """An isotropic spring k I along two oblique directions (one linear, one angular)."""
    u = np.array([[0.6, 0.0, 0.8, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.6, -0.8]])
    est = StiffnessEstimator(u, min_motion=[1e-5, 1e-4])
    rng = np.random.default_rng(1)
    k = np.array([3e4, 3e4, 3e4, 40.0, 40.0, 40.0])
    _run(est, k, 200, rng)
    assert est.size == 2 and np.allclose(est.stiffness, [3e4, 40.0], rtol=1e-12, atol=0.0)


def test_closed_chain_from_internal_wrench_and_relative_motion() -> None:
    """Tool i's payload wrench ``C_i = -(share of the load) -/+ k_cc (x_1 - x_2)``; common motion does not enter."""
    k_cc = np.array([6e3, 6e3, 9e3, 300.0, 300.0, 100.0])
    est = ClosedChainStiffnessEstimator(min_motion=[1e-6] * 3 + [1e-5] * 3)
    rng = np.random.default_rng(2)
    x1, x2 = np.zeros(6), np.zeros(6)
    load = np.array([0.0, 0.0, -30.0, 1.0, 0.0, 0.0])
    for _ in range(300):
        common = rng.normal(0.0, 1.0, 6) * 20 * MOTION  # large common motion
        d1, d2 = common + rng.normal(0.0, 1.0, 6) * 0.1 * MOTION, common + rng.normal(0.0, 1.0, 6) * 0.1 * MOTION
        x1, x2 = x1 + d1, x2 + d2
        internal = k_cc * (x1 - x2)
        est.update(0.6 * load - internal, 0.4 * load + internal, d1, d2)
    assert np.all(est.count > 50)
    assert np.allclose(est.stiffness, k_cc, rtol=1e-10, atol=0.0)
    assert np.all(est.variance < 1e-12 * k_cc**2) and np.allclose(est.upper(2.0), k_cc, rtol=1e-6)
    est.reset()
    assert np.all(est.count == 0) and np.array_equal(est.stiffness, np.zeros(6))


def test_noise_within_the_reported_variance() -> None:
    """F/T noise 0.05 N (N m) on every reading, forgetting 0.99: translational k within 4 %."""
    est = StiffnessEstimator(forgetting=0.99, min_motion=[1e-5] * 3 + [1e-4] * 3)
    _run(est, K, 2000, np.random.default_rng(4), noise=0.05)
    std = np.sqrt(est.variance)
    assert np.all(np.abs(est.stiffness - K) <= 4.0 * std)
    assert np.all(np.abs(est.stiffness[:3] - K[:3]) < 0.04 * K[:3])
    assert np.all(std[:3] < 0.03 * K[:3])
    up = est.upper(2.0)
    assert np.allclose(up, est.stiffness + 2.0 * std, rtol=1e-15)
    out = np.empty(6)
    assert est.upper(0.0, out) is out and np.array_equal(out, est.stiffness)


def test_reported_variance_is_calibrated() -> None:
    z = []
    k = np.full(6, 1e4)
    for seed in range(40):
        est = StiffnessEstimator(forgetting=0.99, min_motion=1e-5, min_force=0.5)
        _run(est, k, 400, np.random.default_rng(100 + seed), noise=0.05)
        z.append((est.stiffness - k) / np.sqrt(est.variance))
    spread = np.std(np.array(z))
    assert 0.75 < spread < 1.25
    assert abs(np.mean(z)) < 0.15


def test_tracks_a_step_change_with_forgetting() -> None:
    rng = np.random.default_rng(5)
    fading = StiffnessEstimator(forgetting=0.98, min_motion=[1e-5] * 3 + [1e-4] * 3)
    fixed = StiffnessEstimator(forgetting=1.0, min_motion=[1e-5] * 3 + [1e-4] * 3)
    x = np.zeros(6)
    for est in (fading, fixed):
        x = _run(est, K, 500, np.random.default_rng(6))
    k2 = 3.0 * K  # from here the spring is stiffer, about the pose and force at the change
    x_step, f_step = x.copy(), F0 - K * x
    for _ in range(1000):
        dx = rng.normal(0.0, 1.0, 6) * MOTION
        x = x + dx
        for est in (fading, fixed):
            est.update(f_step - k2 * (x - x_step), dx)
    assert np.allclose(fading.stiffness, k2, rtol=0.01)
    assert np.all(fixed.stiffness < 0.9 * k2)


def _state(est: StiffnessEstimator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return est.stiffness.copy(), est.variance.copy(), est.count.copy()


def _same(a: tuple, b: tuple) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_no_update_without_excitation_or_contact() -> None:
    est = StiffnessEstimator(min_motion=[1e-5] * 3 + [1e-4] * 3, min_force=0.5, max_interval=1000)
    rng = np.random.default_rng(7)
    x = _run(est, K, 100, rng, noise=0.05)
    before = _state(est)
    for _ in range(300):  # still, or creeping below the threshold in total, while the force is noisy
        assert est.update(F0 - K * x + rng.normal(0.0, 0.5, 6), np.full(6, 1e-8)) == 0
    assert _same(before, _state(est))
    for _ in range(300):  # out of contact: large motion, |F| below min_force
        assert est.update(rng.uniform(-0.4, 0.4, 6), rng.normal(0.0, 1.0, 6) * 10 * MOTION) == 0
    assert _same(before, _state(est))


def test_old_anchor_is_replaced() -> None:
    """A force bump while still: with ``max_interval`` it leaves the estimate exact, without it does not."""
    results = []
    for max_interval in (25, 1000):
        est = StiffnessEstimator(min_motion=1e-5, max_interval=max_interval)
        x = _run(est, K, 100, np.random.default_rng(8))
        bump = np.zeros(6)
        for j in range(40):
            if j == 3:
                bump = np.full(6, 3.0)  # a disturbance, not the spring
            est.update(F0 - K * x + bump, np.zeros(6))
        dx = 2.0 * MOTION
        x = x + dx
        est.update(F0 - K * x + bump, dx)
        results.append(est.stiffness.copy())
    assert np.allclose(results[0], K, rtol=1e-12)
    assert not np.allclose(results[1], K, rtol=1e-3)


def test_slow_motion_accumulates_into_increments() -> None:
    """0.3 min_motion per reading: every increment spans 4 readings, all exact."""
    est = StiffnessEstimator(min_motion=1e-5, max_interval=25)
    x = np.zeros(6)
    dx = np.full(6, 0.3e-5)
    for _ in range(400):
        x = x + dx
        est.update(F0 - K * x, dx)
    assert np.array_equal(est.count, np.full(6, 99))  # the first reading anchors, then one increment per 4
    assert np.allclose(est.stiffness, K, rtol=1e-12)


def test_reset_and_prior() -> None:
    prior = np.array([1e4, 1e4, 1e4, 10.0, 10.0, 10.0])
    est = StiffnessEstimator(prior=prior)
    assert np.array_equal(est.stiffness, prior) and not est.stiffness.flags.writeable
    _run(est, K, 50, np.random.default_rng(9))
    assert not np.array_equal(est.stiffness, prior)
    est.reset()
    assert np.array_equal(est.stiffness, prior) and np.all(est.count == 0) and np.all(np.isinf(est.variance))
    assert np.array_equal(est.upper(3.0), prior)


def test_estimate_is_clamped_at_zero() -> None:
    est = StiffnessEstimator(min_motion=1e-5)
    _run(est, -K, 100, np.random.default_rng(10))  # a "negative spring": force grows with the motion
    assert np.array_equal(est.stiffness, np.zeros(6)) and np.all(est.count > 10)


@settings(max_examples=30, deadline=None)
@given(k=st.floats(1.0, 1e6), scale=st.floats(1e-6, 1e-3), seed=st.integers(0, 2**31 - 1),
       lam=st.floats(0.9, 1.0))
def test_exact_for_random_springs(k: float, scale: float, seed: int, lam: float) -> None:
    est = StiffnessEstimator(forgetting=lam, min_motion=0.1 * scale, min_force=0.0)
    rng = np.random.default_rng(seed)
    x = np.zeros(6)
    for _ in range(60):
        dx = rng.normal(0.0, scale, 6)
        x = x + dx
        est.update(1.0 - k * x, dx)
    assert np.all(est.count > 0)
    assert np.allclose(est.stiffness, k, rtol=1e-8, atol=0.0)


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize(("kwargs", "error"), [
    ({"directions": np.zeros((0, 6))}, InputShapeError),
    ({"directions": np.ones((2, 3))}, InputShapeError),
    ({"directions": np.ones(6)}, InputShapeError),
    ({"directions": np.zeros((1, 6))}, InvalidParameterError),
    ({"directions": [[np.nan] * 6]}, NonFiniteInputError),
    ({"directions": "x"}, InputShapeError),
    ({"forgetting": 0.0}, InvalidParameterError),
    ({"forgetting": 1.01}, InvalidParameterError),
    ({"forgetting": np.nan}, NonFiniteInputError),
    ({"min_motion": 0.0}, InvalidParameterError),
    ({"min_motion": [1e-5] * 5}, InputShapeError),
    ({"min_motion": -1e-5}, InvalidParameterError),
    ({"min_force": -1.0}, InvalidParameterError),
    ({"min_force": np.inf}, NonFiniteInputError),
    ({"max_interval": 0}, InvalidParameterError),
    ({"max_interval": 2.5}, InvalidParameterError),
    ({"max_interval": True}, InvalidParameterError),
    ({"prior": -1.0}, InvalidParameterError),
    ({"prior": "stiff"}, InvalidParameterError),
])
def test_bad_parameters(kwargs: dict, error: type) -> None:
    with pytest.raises(error):
        StiffnessEstimator(**kwargs)


def test_bad_readings_change_nothing() -> None:
    est = StiffnessEstimator(min_motion=1e-5)
    rng = np.random.default_rng(11)
    x = _run(est, K, 50, rng)
    twin = copy.deepcopy(est)
    good = np.ones(6)
    bad = [
        ((np.ones(5), good), InputShapeError),
        ((good, np.ones(7)), InputShapeError),
        ((np.array([1.0, 2, 3, 4, 5, np.nan]), good), NonFiniteInputError),
        ((good, np.array([0.0, 0, 0, 0, 0, np.inf])), NonFiniteInputError),
        (([1, 2, 3, 4, 5, np.nan], good), NonFiniteInputError),
        (("wrench", good), InputShapeError),
        ((good, None), InputShapeError),
    ]
    for args, error in bad:
        with pytest.raises(error):
            est.update(*args)
    with pytest.raises(InvalidParameterError):
        est.upper(-1.0)
    with pytest.raises(InputShapeError):
        est.upper(1.0, np.empty(5))
    chain = ClosedChainStiffnessEstimator()
    for i in range(4):
        args = [good, good, good, good]
        args[i] = np.array([np.nan] * 6)
        with pytest.raises(NonFiniteInputError, match=f"{['wrench_1', 'wrench_2', 'motion_1', 'motion_2'][i]}"):
            chain.update(*args)
    assert np.all(chain.estimator.count == 0)
    # the estimator that saw the bad readings continues exactly as its untouched twin
    for e in (est, twin):
        _run(e, K, 30, np.random.default_rng(12), noise=0.1, x=x.copy())
    assert _same(_state(est), _state(twin))
