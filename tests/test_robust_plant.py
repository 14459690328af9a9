"""Force control robustness in MuJoCo: FMA against contact stiffnesses from 1e3 to 1e5 N/m.

The Panda presses its tool tip with 10 N on a plate carried by a vertical spring of
stiffness k (:func:`studies.robust.harness.force_contact`), through a noisy F/T sensor
(0.2 N / N m Gaussian noise) of which 10 % of the samples are NaN. Gains are chosen by
the a-priori check (:func:`qprate.safety.check_force_gain`, default delay 3 periods): the
loop gain ``K_F k dt`` is at most 0.1, below the no-overshoot bound 0.105. Gains the check
rejects are shown to oscillate in the plant. Against 1e5 N/m the arm's PID servos (integral
time 2 s) in series with the stiff contact add a slow, decaying mode (period about 8 s): the
default run checks 3 s of it, the slow test 10 s.
"""

from __future__ import annotations

import pytest

from qprate.errors import UnstableGainError
from qprate.safety import check_force_gain
from studies.robust import harness as H

DT = 2e-3
F_DES = 10.0


def _gain(k: float) -> float:
    """The largest K_F <= 0.01 m/(N s) with loop gain <= 0.1 (no overshoot in the first-order model)."""
    return min(0.1 / (k * DT), 0.01)


def _stable_run(stiffness: float, duration: float) -> H.ForceRun:
    gain = _gain(stiffness)
    check = check_force_gain([0.0, 0.0, gain, 0.0, 0.0, 0.0], stiffness, DT)  # no error, no warning
    assert check.stable and check.monotone
    run = H.force_contact(stiffness, gain, f_des=F_DES, duration=duration, seed=4)
    print(f"\n[force] k = {stiffness:.0e} N/m, K_F = {gain:g}, L = {run.loop_gain:.3f}, {duration:g} s: peak "
          f"{run.peak:.2f} N (overshoot {run.overshoot * 100:.1f} %), final {run.final_mean:.2f} +- "
          f"{run.final_std:.3f} N (regulated {run.regulated_mean:.2f} N, target {run.regulated_target:.2f} N), "
          f"spectral peak {run.spectral_peak:.3f} N at {run.spectral_freq:.0f} Hz, NaN samples {run.nan_samples} "
          f"(flagged {run.flagged})")
    assert run.nonfinite_commands == 0
    assert run.nan_samples > 0 and run.flagged == run.nan_samples, "every NaN sample flagged and dropped"
    assert run.overshoot < 0.25, "overshoot bounded"
    assert run.spectral_peak < 0.05 * F_DES and run.final_std < 0.05 * F_DES, "no sustained oscillation"
    return run


@pytest.mark.parametrize("stiffness", [1e3, 1e4])
def test_force_loop_is_stable_across_contact_stiffness(stiffness: float) -> None:
    run = _stable_run(stiffness, 2.0)
    assert abs(run.regulated_mean - run.regulated_target) < 0.05 * F_DES, "the regulated force reaches F_DES"
    assert abs(run.final_mean - F_DES) < 0.1 * F_DES, "and the plant-side contact force is near it"


def test_force_loop_is_stable_on_a_stiff_contact() -> None:
    """1e5 N/m, 3 s: no oscillation, bounded overshoot; still converging (the slow servo mode, see the slow test)."""
    run = _stable_run(1e5, 3.0)
    assert abs(run.regulated_mean - run.regulated_target) < 0.25 * F_DES


@pytest.mark.slow
def test_force_loop_converges_on_a_stiff_contact() -> None:
    """1e5 N/m, 10 s: the slow mode of the servos' integral action has decayed."""
    run = _stable_run(1e5, 10.0)
    assert abs(run.regulated_mean - run.regulated_target) < 0.05 * F_DES
    assert abs(run.final_mean - F_DES) < 0.1 * F_DES


@pytest.mark.parametrize("stiffness, gain", [(1e4, 0.03), (1e5, 0.05)])
def test_gain_rejected_by_the_check_oscillates_in_the_plant(stiffness: float, gain: float) -> None:
    """Loop gains 0.6 and 10, both above the bound 0.445: rejected before running, and they do oscillate."""
    with pytest.raises(UnstableGainError, match="too high"):
        check_force_gain([0.0, 0.0, gain, 0.0, 0.0, 0.0], stiffness, DT)
    run = H.force_contact(stiffness, gain, f_des=F_DES, duration=1.5, seed=4)
    print(f"\n[force] rejected gain L = {run.loop_gain:.2f}: spectral peak {run.spectral_peak:.2f} N at "
          f"{run.spectral_freq:.0f} Hz, std {run.final_std:.2f} N, peak {run.peak:.1f} N")
    assert run.final_std > 0.05 * F_DES and run.spectral_peak > 0.05 * F_DES, "the rejected gain oscillates"
