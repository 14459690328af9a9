"""Discrete-time model of the force loops: stability bounds, gains from a margin, servo calibration.

The model of ``docs/stability.md``. Along one axis, the controller at period ``dt`` [s] reads
a force, commands a rate ``u_n = -K F_n`` (FMA, error about the desired force) and integrates
it into the servo reference ``r_n = r_(n-1) + dt u_n``. Over the next period the servo
reference moves from ``r_(n-1)`` to ``r_n`` (a ramp, as the plant's servos do by default, or
held at ``r_n``: ``hold="zoh"``); the servo's output ``x`` follows it as a first-order lag of
time constant ``tau`` [s] (``tau = 0``: it reaches ``r_n`` at the end of the period), then a
pure delay of ``servo_delay`` periods; a linear spring of stiffness ``k`` turns it into force,
and the controller reads that force ``measurement_delay`` periods later. With
``a = exp(-dt / tau)`` and ``d = servo_delay + measurement_delay`` the loop is
``1 + L z^-d S(z) / (z - 1) = 0`` with the discrete loop gain ``L = factor K k dt`` and the
servo's unit-gain transfer function

    ramp:  S(z) = (b1 z + b0) / (z - a),   b1 = 1 - (tau / dt)(1 - a),  b0 = (tau / dt)(1 - a) - a
    zoh:   S(z) = (1 - a) z / (z - a)

(``S = 1`` for ``tau = 0``), i.e. the characteristic polynomial ``z^d (z - 1)(z - a) + L N(z)``
with ``N`` the numerator of ``S`` (roots at ``z = 0`` removed). Without a lag it is
``z^(d+1) - z^d + L``, the polynomial of :mod:`.stability`, whose closed-form bounds
:meth:`ForceLoopModel.stable_gain_bound` and :meth:`ForceLoopModel.monotone_gain_bound`
reproduce numerically.

Two loops (``loop``): ``"contact"``, the payload's common loop against a contact of stiffness
``k`` [N/m, N m/rad], ``factor = 1``; ``"closed_chain"``, the differential loop of ``n``
arms with equal shares holding a rigid payload, ``factor = n / (n - 1)`` (2 for two arms),
``k`` the closed-chain stiffness: the force on one arm per displacement of its grasp frame
against the others (for two arms, per relative displacement of the two grasp frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from .._checks import as_vector, float_array, positive_scalar
from ..errors import CellSizeError, InputShapeError, InvalidParameterError, NonFiniteInputError, SettingRangeError

#: How the servo reference moves over a control period: linearly from the previous command
#: (the plant's default, ``docs/plant.md``) or held at the new one.
HOLDS = ("ramp", "zoh")
#: The loops: the payload's common loop against a contact, the arms' differential loop.
LOOPS = ("contact", "closed_chain")
#: The bounds a gain may be chosen against.
BOUNDS = ("monotone", "stable")
#: Largest total delay ``servo_delay + measurement_delay`` accepted [periods].
MAX_DELAY = 100
#: Largest servo time constant accepted, in control periods (``tau <= MAX_LAG_PERIODS dt``).
MAX_LAG_PERIODS = 1000.0
#: Bisection stops when the bracket is this small relative to its upper end.
BISECTION_RTOL = 1e-13
#: A root whose imaginary part is at most this is taken as real (roots of modulus near 1).
REAL_TOL = 1e-7
_FIRST_GAIN = 1e-6  # the bracket search starts here (stable and monotone for every model accepted)
_LARGEST_GAIN = 1e15
_SCAN = 64  # points of the scan for the first failing gain before bisection


@dataclass(frozen=True)
class ForceLoopModel:
    """One force loop in discrete time (module doc, ``docs/stability.md``).

    The defaults (no lag, ``2 + 1`` periods of delay) are the model of
    :func:`~qprate.safety.stability.check_force_gain` (delay 3).

    Attributes:
        dt: control period [s], > 0.
        tau: servo time constant [s], in ``[0, MAX_LAG_PERIODS dt]`` (0: no lag).
        servo_delay: pure delay of the servo ``n_s`` [periods], integer >= 0.
        measurement_delay: age ``n_m`` of the force reading when used [periods], integer >= 0.
        hold: ``"ramp"`` or ``"zoh"``, how the servo reference moves over a period.

    Raises:
        InvalidParameterError / NonFiniteInputError / SettingRangeError: a parameter out of range.
    """

    dt: float
    tau: float = 0.0
    servo_delay: int = 2
    measurement_delay: int = 1
    hold: str = "ramp"

    def __post_init__(self) -> None:
        dt = positive_scalar(self.dt, "dt")
        tau = positive_scalar(self.tau, "tau (servo time constant)", allow_zero=True)
        if tau > MAX_LAG_PERIODS * dt:
            raise SettingRangeError(f"tau must lie in [0, {MAX_LAG_PERIODS:g} dt] = [0, {MAX_LAG_PERIODS * dt:g}] s; "
                                    f"got {tau:g} s")
        n_s = _periods(self.servo_delay, "servo_delay")
        n_m = _periods(self.measurement_delay, "measurement_delay")
        if n_s + n_m > MAX_DELAY:
            raise SettingRangeError(f"servo_delay + measurement_delay must be at most {MAX_DELAY} periods; "
                                    f"got {n_s} + {n_m}")
        if self.hold not in HOLDS:
            raise InvalidParameterError(f"hold {self.hold!r} unknown; allowed: 'ramp', 'zoh'")
        for name, value in (("dt", dt), ("tau", tau), ("servo_delay", n_s), ("measurement_delay", n_m)):
            object.__setattr__(self, name, value)  # normalised types (a frozen dataclass's own fields)

    # ------------------------------------------------------------------ the polynomial
    @property
    def delay(self) -> int:
        """Total delay ``d = servo_delay + measurement_delay`` [periods]."""
        return self.servo_delay + self.measurement_delay

    @property
    def pole(self) -> float:
        """``a = exp(-dt / tau)``, the servo's discrete pole (0 without a lag)."""
        return 0.0 if self.tau == 0.0 else math.exp(-self.dt / self.tau)

    @cached_property
    def _parts(self) -> tuple[np.ndarray, np.ndarray]:
        """``(z^d (z - 1)(z - a), N(z))``, coefficients highest power first, ``N`` padded to the same length."""
        d, a = self.delay, self.pole
        if self.tau == 0.0:
            b1, b0 = 1.0, 0.0
        else:
            one_minus_a = -math.expm1(-self.dt / self.tau)
            if self.hold == "zoh":
                b1, b0 = one_minus_a, 0.0
            else:
                ratio = self.tau / self.dt
                b1, b0 = 1.0 - ratio * one_minus_a, ratio * one_minus_a - a
        base = np.zeros(d + 3)
        base[0], base[1], base[2] = 1.0, -(1.0 + a), a  # (z - 1)(z - a) z^d
        num = np.zeros(d + 3)
        if self.hold == "zoh" and self.tau != 0.0:
            num[-2] = b1  # (1 - a) z
        else:
            num[-2], num[-1] = b1, b0
        return base, num

    def characteristic_polynomial(self, loop_gain: float) -> np.ndarray:
        """Coefficients (highest power first, as ``numpy.roots``) of ``z^d (z - 1)(z - a) + L N(z)``.

        Trailing zero coefficients (roots at ``z = 0``, which never decide stability) are
        removed: without a lag this is ``z^(d+1) - z^d + L`` exactly.

        Args:
            loop_gain: ``L`` (dimensionless), finite and >= 0.
        """
        big_l = positive_scalar(loop_gain, "loop gain L", allow_zero=True)
        base, num = self._parts
        coeffs = base + big_l * num
        last = len(coeffs)
        while last > 1 and coeffs[last - 1] == 0.0:
            last -= 1
        return coeffs[:last]

    def roots(self, loop_gain: float) -> np.ndarray:
        """The closed loop's poles in ``z`` for the loop gain ``L`` (complex ``(deg,)``)."""
        return np.roots(self.characteristic_polynomial(loop_gain)).astype(complex)

    def spectral_radius(self, loop_gain: float) -> float:
        """Largest ``|z|`` of the poles: the loop is stable iff it is below 1."""
        return float(np.max(np.abs(self.roots(loop_gain))))

    def is_stable(self, loop_gain: float) -> bool:
        """Every pole strictly inside the unit circle."""
        return self.spectral_radius(loop_gain) < 1.0

    def is_monotone(self, loop_gain: float) -> bool:
        """The dominant pole (largest ``|z|``) is real (``|Im z| <= REAL_TOL``) and >= 0: no ringing."""
        r = self.roots(loop_gain)
        z = r[int(np.argmax(np.abs(r)))]
        return abs(z.imag) <= REAL_TOL and z.real >= 0.0

    def oscillation_frequency(self, loop_gain: float) -> float:
        """Frequency of the dominant pole, ``|arg z| / (2 pi dt)`` [Hz] (0 for a real positive pole)."""
        r = self.roots(loop_gain)
        z = r[int(np.argmax(np.abs(r)))]
        return abs(math.atan2(z.imag, z.real)) / (2.0 * math.pi * self.dt)

    # ------------------------------------------------------------------ the bounds
    def stable_gain_bound(self) -> float:
        """The largest ``L`` such that every gain in ``(0, L]`` gives a spectral radius < 1.

        Numerical: a doubling search from ``1e-6`` brackets the first unstable gain, a scan of
        the bracket makes sure no unstable gain is skipped, then bisection on the spectral
        radius from ``numpy.roots`` until the bracket is below ``BISECTION_RTOL`` relative; the
        stable end is returned. Equals ``2 sin(pi / (2 (2 d + 1)))`` without a lag.
        """
        return self._stable

    def monotone_gain_bound(self) -> float:
        """The largest ``L`` such that every gain in ``(0, L]`` has a real, non-negative dominant pole.

        Numerical: a scan of ``(0, stable_gain_bound]`` in 64 steps finds the first gain that
        rings, then bisection (as :meth:`stable_gain_bound`, roots with ``|Im z| <= REAL_TOL``
        taken as real). Equals ``d^d / (d + 1)^(d + 1)`` without a lag (1 for ``d = 0``).
        """
        return self._monotone

    def gain_bound(self, bound: str = "monotone") -> float:
        """:meth:`monotone_gain_bound` (``bound="monotone"``) or :meth:`stable_gain_bound` (``"stable"``)."""
        return self._monotone if _choice(bound, BOUNDS, "bound") == "monotone" else self._stable

    @cached_property
    def _stable(self) -> float:
        lo = hi = _FIRST_GAIN
        while self.is_stable(hi):
            lo, hi = hi, 2.0 * hi
            if hi > _LARGEST_GAIN:  # pragma: no cover - every accepted model has a finite bound
                raise InvalidParameterError(f"no unstable loop gain below {_LARGEST_GAIN:g} for {self!r}")
        lo, hi = _first_failure(self.is_stable, lo, hi)
        return _bisect(self.is_stable, lo, hi)

    @cached_property
    def _monotone(self) -> float:
        lo, hi = _first_failure(self.is_monotone, _FIRST_GAIN, self._stable)
        return _bisect(self.is_monotone, lo, hi)

    # ------------------------------------------------------------------ gains
    def loop_gain(self, gain: float | np.ndarray, stiffness: float | np.ndarray, *, loop: str = "contact",
                  arms: int = 2) -> np.ndarray:
        """``L = factor K k dt`` per axis (:func:`loop_factor`).

        Args:
            gain: the loop's gain ``K`` (``K_c`` or ``K_d``) [m/(N s)] or [1/(N m s)], >= 0.
            stiffness: ``k`` [N/m] or [N m/rad], >= 0, broadcast against ``gain``.
            loop: ``"contact"`` or ``"closed_chain"``.
            arms: number of arms sharing the payload equally (closed chain), >= 2.
        """
        factor = loop_factor(loop, arms)
        g = _nonnegative(gain, "gain K")
        k = _nonnegative(stiffness, "stiffness k")
        return factor * g * k * self.dt


def loop_factor(loop: str = "contact", arms: int = 2) -> float:
    """The factor of ``L = factor K k dt``: 1 for ``"contact"``, ``n / (n - 1)`` for ``"closed_chain"``.

    Raises:
        InvalidParameterError: an unknown loop. CellSizeError: fewer than two arms.
    """
    loop = _choice(loop, LOOPS, "loop")
    if isinstance(arms, bool) or not isinstance(arms, (int, np.integer)) or arms < 2:
        raise CellSizeError(f"arms must be an integer >= 2 (the arms sharing the payload); got {arms!r}")
    return 1.0 if loop == "contact" else arms / (arms - 1.0)


def gain_for_stiffness(stiffness: float | np.ndarray, model: ForceLoopModel, margin: float = 0.5,
                       loop: str = "contact", bound: str = "monotone", arms: int = 2) -> float | np.ndarray:
    """The gain that puts the loop at ``margin`` times a bound: ``K = margin L_bound / (factor k dt)``.

    Args:
        stiffness: ``k`` per axis [N/m] x3, [N m/rad] x3 (or any scalar / 1-D array), >= 0.
        model: the loop's :class:`ForceLoopModel`.
        margin: fraction of the bound, in ``(0, 1]`` (0.5: half the bound, a gain margin of 2).
        loop: ``"contact"`` (the payload's common gain ``K_c``) or ``"closed_chain"`` (``K_d``).
        bound: ``"monotone"`` (no ringing) or ``"stable"``.
        arms: number of arms sharing the payload equally (closed chain), >= 2.

    Returns:
        ``K`` [m/(N s)] or [1/(N m s)], a float for a scalar ``stiffness``, else an array of its
        shape; ``inf`` where ``k = 0`` (no stiffness, no bound).

    Raises:
        InvalidParameterError / NonFiniteInputError / CellSizeError: malformed arguments.
    """
    limit = _limit(model, margin, loop, bound, arms)
    k = _nonnegative(stiffness, "stiffness k")
    with np.errstate(divide="ignore"):
        out = np.where(k > 0.0, limit / np.where(k > 0.0, k, 1.0), np.inf)
    return float(out) if out.ndim == 0 else out


def differential_for_stiffness(gains: float | np.ndarray, stiffness: float | np.ndarray, model: ForceLoopModel,
                               margin: float = 0.5, bound: str = "monotone", arms: int = 2) -> np.ndarray:
    """The factor ``beta`` of the differential FMA correction that puts the closed-chain loop at a margin.

    Per-arm FMA of gain ``K_F`` scaled by ``beta`` in its differential part has the differential
    gain ``K_d = beta K_F`` (``docs/stability.md``, "The two loops of a cell"), so its loop gain is
    ``L_d = n / (n - 1) beta K_F k_cc dt``; the largest ``beta`` in ``[0, 1]`` with
    ``L_d <= margin L_bound`` is

        beta = min(1, margin L_bound / (n / (n - 1) K_F k_cc dt))

    per axis: 1 where ``K_F = 0`` or ``k_cc = 0`` (no loop, no bound).

    Args:
        gains: ``K_F`` per axis [m/(N s)] x3, [1/(N m s)] x3 (scalar or 1-D), >= 0.
        stiffness: the closed-chain stiffness ``k_cc`` [N/m] x3, [N m/rad] x3, >= 0, broadcast
            against ``gains``.
        model: the loop's :class:`ForceLoopModel`.
        margin: fraction of the bound, in ``(0, 1]``.
        bound: ``"monotone"`` or ``"stable"``.
        arms: the number of arms ``n`` sharing the payload equally, >= 2.

    Returns:
        ``beta`` per axis in ``[0, 1]``, an array of the broadcast shape.

    Raises:
        InvalidParameterError / NonFiniteInputError / InputShapeError / CellSizeError: malformed arguments.
    """
    k_d = np.asarray(gain_for_stiffness(stiffness, model, margin, loop="closed_chain", bound=bound, arms=arms))
    k_f = _nonnegative(gains, "gain K_F")
    k_d, k_f = np.broadcast_arrays(k_d, k_f)
    with np.errstate(divide="ignore", invalid="ignore"):
        beta = np.where(k_f > 0.0, k_d / np.where(k_f > 0.0, k_f, 1.0), 1.0)
    return np.minimum(1.0, beta)


def cap_gain(nominal: float | np.ndarray, stiffness: float | np.ndarray, model: ForceLoopModel,
             margin: float = 0.5, loop: str = "contact", bound: str = "monotone", arms: int = 2) -> np.ndarray:
    """``min(nominal, gain_for_stiffness(stiffness, ...))`` per axis: ``L <= margin L_bound``.

    Args and Raises: as :func:`gain_for_stiffness`; ``nominal`` (>= 0) broadcast against ``stiffness``.
    """
    nom = _nonnegative(nominal, "nominal gain")
    return np.minimum(nom, gain_for_stiffness(stiffness, model, margin, loop=loop, bound=bound, arms=arms))


class GainSchedule:
    """:func:`cap_gain` for a control loop: the bound is computed once, each call allocates nothing.

    Args:
        model: the loop's :class:`ForceLoopModel`.
        nominal: the gains to use where the stiffness allows, scalar or ``(n,)`` >= 0 [m/(N s), 1/(N m s)].
        margin: fraction of the bound, in ``(0, 1]``.
        loop: ``"contact"`` or ``"closed_chain"``.
        bound: ``"monotone"`` or ``"stable"``.
        arms: number of arms sharing the payload equally (closed chain), >= 2.
        size: ``n``, the number of axes (default 6).

    Attributes:
        limit: the largest product ``K k`` allowed, ``margin L_bound / (factor dt)`` [1/s].
        nominal: ``(n,)`` read-only nominal gains.

    Raises:
        InvalidParameterError / InputShapeError / NonFiniteInputError / CellSizeError: malformed arguments.
    """

    def __init__(self, model: ForceLoopModel, nominal: float | np.ndarray, *, margin: float = 0.5,
                 loop: str = "contact", bound: str = "monotone", arms: int = 2, size: int = 6) -> None:
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise InvalidParameterError(f"size must be an integer >= 1 (the number of axes); got {size!r}")
        self.limit = _limit(model, margin, loop, bound, arms)
        nom = _nonnegative(nominal, "nominal gain")
        if nom.ndim == 1 and nom.shape != (size,):
            raise InputShapeError(f"nominal gain must be a scalar or have shape ({size},); got shape {nom.shape}")
        nom = np.broadcast_to(nom, (size,)).copy()
        nom.flags.writeable = False
        self.nominal = nom
        self._out = np.zeros(size)
        self._tmp = np.zeros(size)
        self._mask = np.zeros(size, dtype=bool)
        self._make_view()

    def _make_view(self) -> None:
        self._view = self._out.view()
        self._view.flags.writeable = False

    def __getstate__(self) -> dict[str, Any]:
        """The state without the view (a copy or a pickle makes its own, of its own array)."""
        state = self.__dict__.copy()
        del state["_view"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._make_view()

    def gains(self, stiffness: np.ndarray) -> np.ndarray:
        """The capped gains for ``stiffness`` ``(n,)`` >= 0 [N/m, N m/rad]: a read-only view, rewritten each call.

        Raises:
            InputShapeError / NonFiniteInputError / InvalidParameterError: not ``(n,)`` finite values >= 0.
        """
        k = stiffness
        if not (type(k) is np.ndarray and k.dtype == np.float64 and k.shape == self._out.shape):
            k = as_vector(k, self._out.size, "stiffness k")
        if not math.isfinite(k.sum()):
            raise NonFiniteInputError("stiffness k must be finite")
        if k.min() < 0.0:
            raise InvalidParameterError(f"stiffness k must be >= 0 on every axis; got {k.tolist()}")
        np.copyto(self._out, self.nominal)
        np.greater(k, 0.0, out=self._mask)
        np.divide(self.limit, k, out=self._tmp, where=self._mask)
        np.minimum(self._out, self._tmp, out=self._out, where=self._mask)
        return self._view


# ---------------------------------------------------------------------- calibration of the servo
@dataclass(frozen=True)
class ServoStepFit:
    """A first-order lag with dead time fitted to a step response (:func:`fit_servo_step`).

    Attributes:
        tau: time constant [s].
        dead_time: dead time [s].
        offset: the response before the step (units of the data, [m] or [rad]).
        amplitude: its final change (same units).
        rms: root mean square of the residual (same units).
    """

    tau: float
    dead_time: float
    offset: float
    amplitude: float
    rms: float

    def model(self, dt: float, *, measurement_delay: int = 1, hold: str = "ramp") -> ForceLoopModel:
        """The :class:`ForceLoopModel` with this lag and the dead time rounded to whole periods of ``dt`` [s]."""
        dt = positive_scalar(dt, "dt")
        return ForceLoopModel(dt, tau=self.tau, servo_delay=round(self.dead_time / dt),
                              measurement_delay=measurement_delay, hold=hold)


def fit_servo_step(t: np.ndarray, y: np.ndarray) -> ServoStepFit:
    """Least-squares fit of ``y = y0 + A (1 - exp(-(t - theta) / tau))`` (``y0`` before ``theta``).

    Args:
        t: ``(n,)`` strictly increasing sample times [s] from the step of the reference (at
            ``t = 0``, held, not ramped; ``docs/stability.md``), ``n >= 8``.
        y: ``(n,)`` the servo's output (a joint angle [rad] or a Cartesian coordinate [m]).

    Returns:
        The fit (``scipy.optimize.least_squares``, ``tau >= 0``, ``theta >= 0``).

    Raises:
        InputShapeError / NonFiniteInputError / InvalidParameterError: malformed data, or no step in it.
    """
    from scipy.optimize import least_squares

    ts, ys = _series(t, "t"), _series(y, "y")
    if ts.shape != ys.shape or ts.size < 8:
        raise InputShapeError(f"t and y must be 1-D of the same length >= 8; got shapes {ts.shape}, {ys.shape}")
    if np.any(np.diff(ts) <= 0.0):
        raise InvalidParameterError("t must be strictly increasing")
    y0, amp = float(ys[0]), float(np.mean(ys[-max(2, ys.size // 10):]) - ys[0])
    if amp == 0.0 or not np.any(np.abs(ys - y0) > 0.5 * abs(amp)):
        raise InvalidParameterError("y holds no step response (its end does not differ from its start)")
    frac = (ys - y0) / amp
    theta0 = float(ts[np.argmax(frac > 0.05)])
    tau0 = max(float(ts[np.argmax(frac > 1.0 - math.exp(-1.0))]) - theta0, float(np.min(np.diff(ts))))
    theta0 = max(theta0 - 0.05 * tau0, 0.0)

    def residual(p: np.ndarray) -> np.ndarray:
        rel = np.maximum(ts - p[3], 0.0)
        return p[0] + p[1] * -np.expm1(-rel / max(p[2], 1e-300)) - ys

    scale = max(float(np.ptp(ys)), 1e-300)
    span = float(ts[-1] - ts[0])
    fit = least_squares(residual, [y0, amp, tau0, theta0], bounds=([-np.inf, -np.inf, 0.0, 0.0], np.inf),
                        x_scale=[scale, scale, tau0, max(tau0, span / ts.size)], xtol=1e-14, ftol=1e-14,
                        gtol=1e-14, max_nfev=2000)
    y0f, ampf, tauf, thetaf = (float(v) for v in fit.x)
    return ServoStepFit(tauf, thetaf, y0f, ampf, float(np.sqrt(np.mean(fit.fun**2))))


# ---------------------------------------------------------------------- helpers
def _first_failure(ok: Any, lo: float, hi: float) -> tuple[float, float]:
    """``(a, b)``: ``ok(a)`` holds, ``ok(b)`` fails, and no scan point of ``(lo, hi]`` before ``b`` fails."""
    prev = lo
    for big_l in np.linspace(lo, hi, _SCAN + 1)[1:]:
        if not ok(float(big_l)):
            return prev, float(big_l)
        prev = float(big_l)
    return prev, hi  # pragma: no cover - the end of every bracket fails


def _bisect(ok: Any, lo: float, hi: float) -> float:
    while hi - lo > BISECTION_RTOL * hi:
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _limit(model: ForceLoopModel, margin: float, loop: str, bound: str, arms: int) -> float:
    if not isinstance(model, ForceLoopModel):
        raise InvalidParameterError(f"model must be a ForceLoopModel; got {type(model).__name__}")
    m = positive_scalar(margin, "margin")
    if m > 1.0:
        raise InvalidParameterError(f"margin must be in (0, 1]; got {m}")
    factor = loop_factor(loop, arms)
    return m * model.gain_bound(bound) / (factor * model.dt)


def _choice(value: str, allowed: tuple[str, ...], name: str) -> str:
    if not isinstance(value, str) or value not in allowed:
        raise InvalidParameterError(f"{name} {value!r} unknown; allowed: {', '.join(map(repr, allowed))}")
    return value


def _periods(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise InvalidParameterError(f"{name} must be an integer number of periods >= 0; got {value!r}")
    return int(value)


def _nonnegative(value: Any, name: str) -> np.ndarray:
    try:
        arr = float_array(value)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be a number or numbers >= 0; got {value!r}") from exc
    if arr.ndim > 1:
        raise InputShapeError(f"{name} must be a scalar or 1-D; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteInputError(f"{name} must be finite; got {arr.tolist()}")
    if np.any(arr < 0.0):
        raise InvalidParameterError(f"{name} must be >= 0; got {arr.tolist()}")
    return arr


def _series(value: Any, name: str) -> np.ndarray:
    try:
        arr = float_array(value)
    except (TypeError, ValueError) as exc:
        raise InputShapeError(f"{name} must be a 1-D sequence of numbers") from exc
    if arr.ndim != 1:
        raise InputShapeError(f"{name} must be 1-D; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteInputError(f"{name} must be finite")
    return arr
