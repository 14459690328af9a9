"""The cell's FMA split into a common and a differential part (qprate.multiarm.fma_split), and the re-grasp."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from qprate.campaigns.oscillation import spectral_peak
from qprate.errors import InputShapeError, InvalidParameterError
from qprate.multiarm.fma_split import FmaSplit
from qprate.resources import task_file
from qprate.tasks.cell import BeamInsertion
from qprate.tasks.cell_script import load_beam_task

finite = st.floats(-10.0, 10.0, allow_nan=False)


@pytest.mark.parametrize("bad", [
    dict(differential=np.full(6, 1.5)), dict(differential=-np.ones(6)), dict(differential=np.ones(5)),
    dict(differential=np.ones(6), max_linear=0.0), dict(differential=np.ones(6), max_angular=-1.0),
    dict(differential=np.ones(6), max_linear=math.nan), dict(differential=np.ones(6), max_linear=True),
])
def test_bad_split_is_named(bad: dict) -> None:
    with pytest.raises((InvalidParameterError, InputShapeError)) as info:
        FmaSplit(**bad)
    assert "differential" in str(info.value) or "max_" in str(info.value)


@settings(max_examples=60, deadline=None)
@given(arrays(float, (2, 6), elements=finite), arrays(float, 6, elements=st.floats(0.0, 1.0)),
       st.floats(1e-3, 5.0), st.floats(1e-3, 5.0))
def test_combine_is_common_plus_scaled_differential(c: np.ndarray, beta: np.ndarray, vmax: float, wmax: float) -> None:
    split = FmaSplit(beta, vmax, wmax)
    out = split.combine(c, np.empty((2, 6)))
    common = c.mean(axis=0)
    s = min(1.0, vmax / max(np.linalg.norm(common[:3]), 1e-300), wmax / max(np.linalg.norm(common[3:]), 1e-300))
    np.testing.assert_allclose(out.mean(axis=0), s * common, atol=1e-12)  # the differential parts cancel
    np.testing.assert_allclose(out[0] - out[1], beta * (c[0] - c[1]), atol=1e-12)
    assert np.linalg.norm(out.mean(axis=0)[:3]) <= vmax * (1 + 1e-12)
    assert np.linalg.norm(out.mean(axis=0)[3:]) <= wmax * (1 + 1e-12)


def test_limits_of_the_split() -> None:
    c = np.array([[1.0, 2, 3, 4, 5, 6], [-3.0, 0, 1, 2, 2, 2]])
    np.testing.assert_array_equal(FmaSplit.per_arm().combine(c.copy(), np.empty((2, 6))), c)
    mean = FmaSplit(np.zeros(6)).combine(c.copy(), np.empty((2, 6)))
    np.testing.assert_array_equal(mean[0], mean[1])
    np.testing.assert_allclose(mean[0], c.mean(axis=0), atol=0)
    capped = FmaSplit(np.zeros(6), max_linear=0.5).combine(c.copy(), np.empty((2, 6)))
    common = c.mean(axis=0)
    np.testing.assert_allclose(capped[0], common * 0.5 / np.linalg.norm(common[:3]))  # direction kept
    assert FmaSplit.per_arm().is_per_arm and not FmaSplit(np.ones(6), max_linear=1.0).is_per_arm


def test_peak_of_a_sinusoid_reads_its_amplitude() -> None:
    dt, n = 0.004, 500
    t = np.arange(n) * dt
    f0 = 50 / (n * dt)  # on a line of the spectrum: 100 Hz / 1 = line 50
    sig = 3.0 + 2.0 * t + 0.3 * np.sin(2 * np.pi * f0 * t)
    pk = spectral_peak(sig, dt, 5.0)
    assert pk.frequency == pytest.approx(f0) and pk.amplitude == pytest.approx(0.3, rel=1e-3)
    assert spectral_peak(3.0 + 2.0 * t, dt).amplitude < 1e-9  # a ramp leaves nothing
    slow = spectral_peak(0.3 * np.sin(2 * np.pi * 2.0 * t), dt, 5.0)
    assert slow.amplitude < 0.02  # a 2 Hz line lies below the band
    with pytest.raises(InputShapeError):
        spectral_peak(np.array([1.0, np.nan] * 8), dt)


def _regrasp_peak(differential: tuple[float, ...] | None) -> tuple[bool, float, float, object]:
    """Run the shipped re-grasp with ``fma_differential`` (None: the model's); the largest line above 5 Hz."""
    task = load_beam_task(task_file("regrasp_beam"))
    task = dataclasses.replace(task, fma_differential=differential)
    run = BeamInsertion(task, video=False)
    report = run.run()
    joint = run.loop.log.view("joint") & run.loop.log.view("welded")
    internal = run.log.view("internal")
    idx = np.flatnonzero(joint)
    segments = [s for s in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if s.size >= 64]
    assert len(segments) == 2  # set down and let go; re-grasp and lift
    # every line from 5 Hz up to Nyquist (1 / (2 dt)) of the internal force, per welded segment
    peak = max(spectral_peak(internal[s], run.dt, 5.0).amplitude for s in segments)
    return report.success, peak, float(internal[idx].max()), report


def test_regrasp_with_the_model_gains_does_not_ring() -> None:
    """The shipped re-grasp task (gains and beta from the loop model at margin 0.5) against plain per-arm FMA."""
    task = load_beam_task(task_file("regrasp_beam"))
    insertion = load_beam_task(task_file("beam_insertion"))
    assert (task.fma_margin, task.fma_differential) == (insertion.fma_margin, insertion.fma_differential) \
        == (0.5, None)  # the insertion task's model, no hand-cut gains
    ok, peak, top, report = _regrasp_peak(None)
    print(f"model differential: peak above 5 Hz {peak:.3f} N, internal max {top:.2f} N")
    for p in report.phases:
        for f in p.fma:
            print(f"  {p.name}: {f.describe()}")
    assert ok and peak < 0.1
    # Every phase ran on the model's gains: joint phases with the model's beta (some axis below 1),
    # separate phases (released) with per-arm gains; the release and the grasp switch between them.
    modes = {p.name: [f.mode for f in p.fma] for p in report.phases}
    assert modes == {"set_down": ["joint"], "let_go": ["joint", "separate"], "back_off": ["separate"],
                     "come_back": ["separate"], "regrasp": ["joint"], "lift": ["joint"]}
    for p in report.phases:
        for f in p.fma:
            assert f.source == ("model/-" if f.mode == "separate" else "model/model")
            assert np.all(np.isfinite(f.gains)) and np.all(f.gains > 0)
            if f.mode == "joint":
                np.testing.assert_array_equal(f.gains[0], f.gains[1])
                assert np.all(f.differential <= 1.0) and np.min(f.differential) < 0.5
            else:
                assert np.all(np.isnan(f.differential)) and not np.array_equal(f.gains[0], f.gains[1])
    _, peak1, top1, _ = _regrasp_peak((1.0,) * 6)
    print(f"differential 1 (per-arm FMA): peak above 5 Hz {peak1:.3f} N, internal max {top1:.2f} N")
    assert peak1 > 0.1 and peak1 > 3.0 * peak  # plain per-arm FMA at the same gains fails the criterion


def test_loop_takes_a_split_or_none() -> None:
    run = BeamInsertion(load_beam_task(task_file("beam_insertion")), video=False)
    loop = run.loop
    with pytest.raises(InvalidParameterError, match="FmaSplit or None"):
        loop.set_fma_split("mean")  # type: ignore[arg-type]
    loop.set_fma_split(FmaSplit.per_arm())
    assert loop.fma_split is None  # plain per-arm FMA takes the loop's own path
    split = FmaSplit(np.full(6, 0.25), max_linear=0.01)
    loop.set_fma_split(split)
    assert loop.fma_split is split


def test_contact_losses_count_falls_after_the_first_touch() -> None:
    from qprate.tasks.cell_report import contact_losses

    assert contact_losses(np.array([0.0, 0.0, 0.5, 0.05, 0.0])) == 0  # never touched (0.5 N < 1 N)
    assert contact_losses(np.array([0.0, 2.0, 3.0, 0.05, 0.0, 2.0, 5.0])) == 1
    assert contact_losses(np.array([0.0, 2.0, 0.5, 2.0, 0.5, 2.0])) == 0  # dips inside the hysteresis band
    assert contact_losses(np.tile([2.0, 0.0], 5)) == 5
