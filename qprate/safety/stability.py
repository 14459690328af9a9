"""A-priori stability check of the force loop (FMA / force control) against a contact stiffness.

First-order model. Along one force axis, a contact of stiffness ``k`` [N/m] turns the MRF
position into force, ``F = k (x - x_0)``; the force source commands ``xdot = K_F (F_DES - F)``
[m/s]; the controller integrates over the period ``dt`` [s] and the measurement reaches
the controller ``d`` periods after the command.
With ``e_n = F_n - F_DES`` this is

    e_(n+1) = e_n - L e_(n-d),        L = K_F k dt     (the discrete loop gain, dimensionless)

whose characteristic polynomial ``z^(d+1) - z^d + L`` has all roots inside the unit circle
iff ``0 <= L < L_stab(d) = 2 sin(pi / (2 (2 d + 1)))`` (2 for ``d = 0``, 1 for ``d = 1``), and
real non-negative dominant roots (no overshoot, no ringing) iff
``L <= L_mono(d) = d^d / (d + 1)^(d + 1)`` (1 for ``d = 0``, 1/4 for ``d = 1``).

Default delay ``d = 3`` periods: the servo ramps to a command over the next period, the
arm's response lags the servo reference by about one more, and the sensor reading of that
state is used at the following step. Calibrated on the shipped Panda plant against a
1e4 N/m contact (``studies/robust/REPORT.md``, point 7): ``L = 0.6`` oscillates, ``L = 0.4``
settles with overshoot, ``L = 0.1`` settles without; ``L_stab(3) = 0.445`` and
``L_mono(3) = 0.105`` separate them. For stiffer contacts the arm's own servo compliance is
in series with the contact (the effective stiffness is below ``k``), so the check is
conservative there. :func:`check_force_gain` raises
:class:`~qprate.errors.UnstableGainError` when ``L >= margin * L_stab`` on any axis and warns
(:class:`~qprate.errors.StabilityWarning`) when ``L > L_mono`` (stable, but it rings).

:class:`ForceGainCheck` is the same check as a rate filter of the safety layer: it checks
at construction (so an unstable gain is refused before anything runs) and then passes
every command and rate unchanged (``docs/architecture.md``).

The general model (a servo lag and separate servo and sensor delays, the payload's common
loop and the arms' closed-chain loop, gains from a margin, a gain schedule on an estimated
stiffness) is :mod:`qprate.safety.loop_model` (``docs/stability.md``); with its defaults its
numerical bounds are the closed forms above.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._checks import nonnegative_vector, positive_scalar
from ..errors import InvalidParameterError, StabilityWarning, UnstableGainError


def stability_bound(delay: int = 3) -> float:
    """``L_stab(d) = 2 sin(pi / (2 (2 d + 1)))``: the largest stable loop gain for ``d`` periods of delay."""
    d = _delay(delay)
    return 2.0 * math.sin(math.pi / (2.0 * (2 * d + 1)))


def monotone_bound(delay: int = 3) -> float:
    """``L_mono(d) = d^d / (d + 1)^(d + 1)``: the largest loop gain without overshoot."""
    d = _delay(delay)
    return 1.0 if d == 0 else d**d / (d + 1) ** (d + 1)


def loop_gain(gain: float | np.ndarray, stiffness: float | np.ndarray, dt: float) -> np.ndarray:
    """``L = K_F k dt`` per axis.

    Args:
        gain: force gain(s) ``K_F`` [m/(N s)] (or [1/(N m s)] with a rotational stiffness).
        stiffness: contact stiffness(es) ``k`` [N/m] (or [N m/rad]), broadcast against ``gain``.
        dt: control period [s], > 0.
    """
    dt = positive_scalar(dt, "dt")
    g = np.asarray(gain, dtype=float)
    k = np.asarray(stiffness, dtype=float)
    if not np.all(np.isfinite(g)) or np.any(g < 0):
        raise InvalidParameterError(f"force gain K_F must be finite and >= 0; got {g.tolist()}")
    if not np.all(np.isfinite(k)) or np.any(k < 0):
        raise InvalidParameterError(f"contact stiffness must be finite and >= 0 [N/m]; got {k.tolist()}")
    return g * k * dt


@dataclass(frozen=True)
class ForceLoopCheck:
    """Result of :func:`check_force_gain`.

    Attributes:
        loop_gain: ``(6,)`` ``L`` per axis (0 on axes without stiffness).
        stable_bound: ``L_stab(d)``.
        monotone_bound: ``L_mono(d)``.
        stable: every axis below ``margin * L_stab``.
        monotone: every axis at or below ``L_mono``.
        max_stable_gain: ``(6,)`` the largest ``K_F`` per axis with ``L < margin * L_stab``
            (inf on axes without stiffness).
    """

    loop_gain: np.ndarray
    stable_bound: float
    monotone_bound: float
    stable: bool
    monotone: bool
    max_stable_gain: np.ndarray


def check_force_gain(gains: float | np.ndarray, stiffness: float | np.ndarray, dt: float, *, delay: int = 3,
                     margin: float = 1.0, action: str = "raise") -> ForceLoopCheck:
    """Check a force source's gains against the contact stiffness before running.

    Args:
        gains: ``K_F``, scalar or ``(6,)`` [m/(N s)] x3, [1/(N m s)] x3 (as
            :class:`~qprate.sources.ForceSource`).
        stiffness: scalar or ``(6,)`` contact stiffness per axis [N/m] x3, [N m/rad] x3, >= 0
            (0 where there is no contact along an axis).
        dt: control period [s], > 0.
        delay: measurement delay ``d`` in periods, integer >= 0 (default 3, see the module doc).
        margin: fraction of ``L_stab`` allowed, in (0, 1].
        action: ``"raise"`` (raise on instability, warn on ringing), ``"warn"`` (warn on both)
            or ``"none"`` (only return the result).

    Raises:
        UnstableGainError: ``action="raise"`` and ``L >= margin L_stab`` on some axis (the
            message names the axes, the loop gain and the largest stable gain).
        InvalidParameterError: malformed arguments.
    """
    if action not in ("raise", "warn", "none"):
        raise InvalidParameterError(f"action {action!r} unknown; allowed: 'raise', 'warn', 'none'")
    margin = positive_scalar(margin, "margin")
    if margin > 1.0:
        raise InvalidParameterError(f"margin must be in (0, 1]; got {margin}")
    g = nonnegative_vector(gains, 6, "K_F (force gains)")
    k = nonnegative_vector(stiffness, 6, "contact stiffness")
    big_l = loop_gain(g, k, dt)
    l_stab, l_mono = stability_bound(delay), monotone_bound(delay)
    limit = margin * l_stab
    with np.errstate(divide="ignore"):
        kmax = np.where(k > 0, limit / (np.where(k > 0, k, 1.0) * dt), np.inf)
    stable = bool(np.all(big_l < limit))
    monotone = bool(np.all(big_l <= l_mono))
    result = ForceLoopCheck(big_l, l_stab, l_mono, stable, monotone, kmax)
    if not stable and action != "none":
        axes = np.flatnonzero(big_l >= limit).tolist()
        msg = (f"force gain K_F too high for the contact stiffness and period dt = {dt:g} s on axes {axes}: "
               f"loop gain K_F k dt = {big_l[axes].round(4).tolist()} >= {limit:.4g} (stability bound "
               f"{l_stab:.4g} for a delay of {delay} period(s), margin {margin:g}); largest stable K_F on those "
               f"axes: {kmax[axes].tolist()}")
        if action == "raise":
            raise UnstableGainError(msg, loop_gain=float(np.max(big_l)), bound=limit)
        warnings.warn(msg, StabilityWarning, stacklevel=2)
    elif not monotone and action != "none":
        axes = np.flatnonzero(big_l > l_mono).tolist()
        warnings.warn(f"force loop on axes {axes} is stable but rings: loop gain {big_l[axes].round(4).tolist()} > "
                      f"{l_mono:.4g} (no-overshoot bound for a delay of {delay} period(s))",
                      StabilityWarning, stacklevel=2)
    return result


def _delay(delay: int) -> int:
    if isinstance(delay, bool) or not isinstance(delay, (int, np.integer)) or delay < 0:
        raise InvalidParameterError(f"delay must be an integer number of periods >= 0; got {delay!r}")
    return int(delay)


class ForceGainCheck:
    """:func:`check_force_gain` as a rate filter: validated at construction, then transparent.

    Args:
        gains: ``K_F``, scalar or ``(6,)`` [m/(N s)] x3, [1/(N m s)] x3.
        stiffness: scalar or ``(6,)`` contact stiffness per axis [N/m] x3, [N m/rad] x3, >= 0.
        dt: control period [s], > 0.
        delay: measurement delay in periods (as :func:`check_force_gain`).
        margin: fraction of ``L_stab`` allowed, in (0, 1].
        action: ``"raise"``, ``"warn"`` or ``"none"`` (as :func:`check_force_gain`).

    Attributes:
        result: the :class:`ForceLoopCheck`.

    Raises:
        UnstableGainError: ``action="raise"`` and an unstable gain on some axis.
        InvalidParameterError: malformed arguments.
    """

    def __init__(self, gains: float | np.ndarray, stiffness: float | np.ndarray, dt: float, *, delay: int = 3,
                 margin: float = 1.0, action: str = "raise") -> None:
        self.result = check_force_gain(gains, stiffness, dt, delay=delay, margin=margin, action=action)

    @classmethod
    def for_source(cls, source: Any, stiffness: float | np.ndarray, dt: float, **kwargs: Any) -> ForceGainCheck:
        """The check of a force source's gains (its ``gains``, ``(6,)``) against ``stiffness`` [N/m, N m/rad]."""
        return cls(source.gains, stiffness, dt, **kwargs)

    def filter_twist(self, controller: Any, xdot_mrf: np.ndarray, coords: str) -> np.ndarray:
        """The command unchanged."""
        return xdot_mrf

    def filter_rates(self, controller: Any, plan: Any) -> None:
        """Nothing: the check acted at construction."""
