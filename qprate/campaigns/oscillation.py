"""Whether a sampled force signal oscillates: the test behind the campaigns' stability map.

The test (``docs/campaigns.md``, "Stability map") looks at a window of ``n`` samples
``f_0 .. f_(n-1)`` of a force [N] taken every ``dt`` [s] (the campaigns use the last
:data:`WINDOW` seconds of the force phase of the plant-side contact force between beam and
nodes):

1. ``r_i = f_i - (a + b t_i)``: the residual about the least-squares straight line through the
   window, so a constant force, a slow drift or a ramp leave nothing;
2. ``rms = sqrt(mean(r_i^2))`` and the band ``h = max(rel |mean(f)|, floor)``
   (:data:`REL_TOLERANCE` of the mean force, at least :data:`FLOOR` newtons);
3. ``crossings``: the number of times ``r`` passes from above ``+h`` to below ``-h`` or back
   (a hysteresis of ``+-h``, so that noise inside the band counts nothing);
4. the signal **oscillates** when ``rms > h`` **and** ``crossings >= MIN_CROSSINGS`` (at least
   two full swings across the band); a window with a non-finite sample oscillates (the
   loop diverged).

A sinusoid of amplitude ``A`` has ``rms = A / sqrt(2)`` and two crossings per period, so it is
found when ``A > sqrt(2) h`` and at least two periods fit in the window (above 4 Hz in a 0.5 s
window; the force loops of the beam cell oscillate at 15-125 Hz). A single step inside the
window leaves a residual that crosses the band three times at most, so it is no oscillation;
nor is a decayed transient. The frequency estimate is ``crossings / (2 n dt)`` [Hz].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._checks import positive_scalar
from ..errors import InputShapeError

#: Length of the analysed window at the end of the force phase [s].
WINDOW = 0.5
#: The band is this fraction of the window's mean force ...
REL_TOLERANCE = 0.05
#: ... and at least this many newtons [N].
FLOOR = 0.2
#: Crossings of the band needed for an oscillation (two full swings).
MIN_CROSSINGS = 4
#: Fewest samples a window may have.
MIN_SAMPLES = 8


@dataclass(frozen=True)
class Oscillation:
    """The outcome of :func:`detect_oscillation` on one window (module doc).

    Attributes:
        oscillating: the verdict.
        mean: mean of the window [N].
        rms: RMS of the residual about the fitted line [N].
        band: ``h`` [N].
        crossings: band crossings of the residual.
        frequency: ``crossings / (2 T)`` with ``T = n dt`` the window's length [Hz].
        samples: ``n``.
    """

    oscillating: bool
    mean: float
    rms: float
    band: float
    crossings: int
    frequency: float
    samples: int


def band_crossings(residual: np.ndarray, band: float) -> int:
    """Passes of ``residual`` from above ``+band`` to below ``-band`` or back (hysteresis ``+-band``)."""
    state = 0
    count = 0
    for r in residual:
        if r > band:
            if state < 0:
                count += 1
            state = 1
        elif r < -band:
            if state > 0:
                count += 1
            state = -1
    return count


def detect_oscillation(signal: np.ndarray, dt: float, *, rel: float = REL_TOLERANCE, floor: float = FLOOR,
                       min_crossings: int = MIN_CROSSINGS) -> Oscillation:
    """The oscillation test of the module doc on one window.

    Args:
        signal: ``(n,)`` force samples [N], ``n >= MIN_SAMPLES``.
        dt: sample period [s], > 0.
        rel: the band's fraction of the mean, >= 0.
        floor: the band's least value [N], > 0.
        min_crossings: crossings needed, >= 1.

    Raises:
        InputShapeError: not a 1-D array of at least :data:`MIN_SAMPLES` numbers.
        InvalidParameterError: a bad ``dt``, ``rel``, ``floor`` or ``min_crossings``.
    """
    dt = positive_scalar(dt, "dt")
    floor = positive_scalar(floor, "floor")
    rel = positive_scalar(rel, "rel", allow_zero=True)
    min_crossings = int(positive_scalar(min_crossings, "min_crossings"))
    try:
        f = np.asarray(signal, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputShapeError(f"signal must be a 1-D array of numbers; got {type(signal).__name__}") from exc
    if f.ndim != 1 or f.size < MIN_SAMPLES:
        raise InputShapeError(f"signal must be a 1-D array of at least {MIN_SAMPLES} samples; got shape {f.shape}")
    n = f.size
    if not np.all(np.isfinite(f)):
        return Oscillation(True, math.nan, math.inf, math.nan, 0, math.nan, n)
    t = np.arange(n) * dt
    slope, intercept = np.polyfit(t, f, 1)
    residual = f - (intercept + slope * t)
    mean = float(f.mean())
    rms = float(np.sqrt(np.mean(residual**2)))
    band = max(rel * abs(mean), floor)
    crossings = band_crossings(residual, band)
    return Oscillation(bool(rms > band and crossings >= min_crossings), mean, rms, band, crossings,
                       crossings / (2.0 * n * dt), n)


@dataclass(frozen=True)
class SpectralPeak:
    """The largest line of a signal's amplitude spectrum in a band (:func:`spectral_peak`).

    Attributes:
        amplitude: the line's amplitude [signal units, e.g. N]: a sinusoid ``A sin(2 pi f t)`` whose
            frequency falls on a line reads ``A``.
        frequency: its frequency [Hz] (NaN when the band holds no line).
    """

    amplitude: float
    frequency: float


def spectral_peak(signal: np.ndarray, dt: float, f_min: float = 5.0) -> SpectralPeak:
    """The largest amplitude between ``f_min`` and the Nyquist rate ``1 / (2 dt)`` of a detrended signal.

    The least-squares line through the samples is removed (a constant, a drift or a ramp leave
    nothing), a Hann window is applied, and the one-sided amplitude spectrum is normalised by the
    window's sum (``2 |X_k| / sum(w)``) so that a sinusoid on a line of the spectrum reads its
    amplitude (off a line, up to 15 % less: the Hann window's scalloping loss).

    Args:
        signal: ``(n,)`` samples, ``n >= MIN_SAMPLES``, finite.
        dt: sample period [s], > 0.
        f_min: lower edge of the band [Hz], >= 0.

    Raises:
        InputShapeError: not a 1-D array of at least :data:`MIN_SAMPLES` finite numbers.
        InvalidParameterError: a bad ``dt`` or ``f_min``.
    """
    dt = positive_scalar(dt, "dt")
    f_min = positive_scalar(f_min, "f_min", allow_zero=True)
    try:
        f = np.asarray(signal, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputShapeError(f"signal must be a 1-D array of numbers; got {type(signal).__name__}") from exc
    if f.ndim != 1 or f.size < MIN_SAMPLES or not np.all(np.isfinite(f)):
        raise InputShapeError(f"signal must be a 1-D array of at least {MIN_SAMPLES} finite samples; got shape "
                              f"{f.shape}")
    t = np.arange(f.size) * dt
    slope, intercept = np.polyfit(t, f, 1)
    w = np.hanning(f.size)
    amp = 2.0 * np.abs(np.fft.rfft((f - (intercept + slope * t)) * w)) / w.sum()
    freq = np.fft.rfftfreq(f.size, dt)
    band = freq >= f_min
    if not np.any(band):
        return SpectralPeak(0.0, math.nan)
    k = int(np.argmax(np.where(band, amp, -1.0)))
    return SpectralPeak(float(amp[k]), float(freq[k]))


__all__ = [
    "FLOOR",
    "MIN_CROSSINGS",
    "MIN_SAMPLES",
    "REL_TOLERANCE",
    "WINDOW",
    "Oscillation",
    "SpectralPeak",
    "band_crossings",
    "detect_oscillation",
    "spectral_peak",
]
