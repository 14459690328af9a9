"""Binomial confidence intervals for the success rates of a campaign (``docs/campaigns.md``).

:func:`wilson_interval` is the Wilson score interval in closed form: for ``k`` successes in
``n`` runs, ``p = k / n`` and ``z`` the standard normal quantile of the confidence level
(``z = 1.959963984540054`` for 95 %),

    centre = (p + z^2 / (2 n)) / (1 + z^2 / n)
    half   = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / (4 n^2))

and the interval is ``[centre - half, centre + half]``, which always lies in ``[0, 1]`` (it is
``[0, z^2 / (n + z^2)]`` for ``k = 0``). Unlike the normal approximation it keeps its coverage
for rates near 0 or 1 and for small ``n``, which is where a validation campaign lives.
"""

from __future__ import annotations

import math
from statistics import NormalDist

from ..errors import InvalidParameterError

#: The two-sided 95 % standard normal quantile.
Z95 = 1.959963984540054


def z_value(confidence: float) -> float:
    """The two-sided standard normal quantile ``z`` of ``confidence`` in (0, 1) (1.96 for 0.95)."""
    if not isinstance(confidence, (int, float)) or isinstance(confidence, bool) or not 0.0 < confidence < 1.0:
        raise InvalidParameterError(f"confidence must be a number in (0, 1); got {confidence!r}")
    return NormalDist().inv_cdf(0.5 + 0.5 * float(confidence))


def wilson_interval(successes: int, runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval ``(low, high)`` of a success rate (module doc).

    Args:
        successes: ``k``, an integer in ``[0, runs]``.
        runs: ``n``, an integer >= 0; for ``n = 0`` the interval is ``(0, 1)`` (nothing known).
        confidence: the confidence level in (0, 1).

    Raises:
        InvalidParameterError: ``k`` or ``n`` not integers with ``0 <= k <= n``, or a bad level.
    """
    for name, value in (("successes", successes), ("runs", runs)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise InvalidParameterError(f"{name} must be an integer >= 0; got {value!r}")
    if successes > runs:
        raise InvalidParameterError(f"successes ({successes}) must not exceed runs ({runs})")
    z = Z95 if confidence == 0.95 else z_value(confidence)
    if runs == 0:
        return 0.0, 1.0
    n = float(runs)
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2.0 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n))
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # the exact ends: 0 for k = 0, 1 for k = n
    high = 1.0 if successes == runs else min(1.0, centre + half)
    return low, high


__all__ = ["Z95", "wilson_interval", "z_value"]
