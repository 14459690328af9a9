"""The interface every input source of the summing junction implements.

A source turns its input (a joystick deflection, a pose error, a sensed wrench, ...) into
a *raw command* ``u`` (6,) and contributes the Cartesian rate::

    Xdot_s = K_s * u        (per axis, K_s >= 0 a (6,) gain vector)

of the MRF origin relative to the CRF, ``(v, w)`` [m/s, rad/s], linear part first. Each
contribution is expressed in the axes of one of the arm's coordinate frames
(:data:`COORDS`: ``"world"``, ``"base"``, ``"wrist"``, ``"crf"``, ``"mrf"``); the summing
junction rotates every contribution into its common coordinates before adding them
(:func:`change_coords`). Because the twist is always that of the MRF origin, a change of
coordinates only rotates both halves: no lever-arm term appears (docs/equations.md, Eq. 1).

Every source has its own on/off switch (:attr:`RateSource.enabled`). A disabled or
invalid source contributes exactly zero, with a status saying why
(:class:`SourceOutput`). Measurements reach a source only through its own methods
(``push`` for a joystick, ``set_wrench`` for the force controller), each stamped with the
time ``t`` [s] of a monotonic clock; every time argument defaults to the source's clock
(``time.monotonic`` unless another is given), so tests and simulations pass ``t``
explicitly and stay deterministic.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .._arm_kinematics import IDENTITY3
from .._checks import finite_values, float_array, nonnegative_vector
from ..arm import _COORDS, Arm
from ..errors import FrameError, InvalidParameterError, NonFiniteInputError

#: Coordinate frames a contribution may be expressed in (those of :meth:`qprate.Arm.rotation_to`).
COORDS: tuple[str, ...] = _COORDS

#: Statuses a source reports (others may be added by a source; each is documented there).
STATUS_OK = "ok"
STATUS_DISABLED = "disabled"
STATUS_STALE = "stale"
STATUS_NO_INPUT = "no_input"
STATUS_NO_TARGET = "no_target"
STATUS_BAD_SAMPLE = "bad_sample"
STATUS_NON_FINITE = "non_finite"

Clock = Callable[[], float]

try:  # the compiled per-step helpers (qprate/_native/motion.c); NumPy without them
    from .._native import _kernel as _K
except ImportError:  # pragma: no cover - only without a compiled build
    _K = None

_ZERO6 = np.zeros(6)
_ZERO6.flags.writeable = False


def check_coords(coords: str, name: str = "coords") -> str:
    """Return ``coords`` if it names one of :data:`COORDS`; raise :class:`FrameError` otherwise."""
    if not isinstance(coords, str) or coords not in COORDS:
        raise FrameError(f"{name} {coords!r} unknown; allowed: {', '.join(COORDS)}")
    return coords


def check_name(name: object, what: str = "source name") -> str:
    """Return ``name`` if it is a non-empty string; raise :class:`InvalidParameterError` otherwise."""
    if not isinstance(name, str) or not name:
        raise InvalidParameterError(f"{what} must be a non-empty string; got {name!r}")
    return name


def check_time(t: object, name: str = "t") -> float:
    """Return ``t`` [s] as a finite float; raise a named error otherwise.

    Raises:
        InvalidParameterError: not one real number (a string, None, a bool, an array of
            several values...; see :func:`qprate._checks.float_array`).
        NonFiniteInputError: NaN or inf.
    """
    if type(t) is float and t - t == 0.0:  # a finite Python float (inf - inf and NaN - NaN are NaN)
        return t
    try:
        arr = float_array(t)
        if arr.size != 1:
            raise ValueError(f"{arr.size} values")
        x = float(arr.reshape(()))
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{name} must be a time in seconds (a real number); got {t!r}") from exc
    if not math.isfinite(x):
        raise NonFiniteInputError(f"{name} must be finite; got {x}")
    return x


def rotation_between(arm: Arm, coords_in: str, coords_out: str) -> np.ndarray:
    """``out_R_in`` (3, 3): rotation from the axes of ``coords_in`` to those of ``coords_out``.

    Taken from the arm's last :meth:`~qprate.Arm.update` as
    ``out_R_World @ in_R_World^T`` (read-only when one of them is the identity).
    """
    if coords_in == coords_out:
        return np.eye(3)
    out_R = arm.rotation_to(coords_out)  # type: ignore[arg-type]
    if out_R is IDENTITY3:  # World axes (or a CRF with World's axes)
        return arm.rotation_to(coords_in).T  # type: ignore[arg-type]
    return np.dot(out_R, arm.rotation_to(coords_in).T)  # type: ignore[arg-type]


def change_coords(arm: Arm, vec: np.ndarray, coords_in: str, coords_out: str) -> np.ndarray:
    """Re-express a (6,) twist of the MRF origin (or a wrench about it) in other axes.

    Both halves are rotated by ``out_R_in`` (:func:`rotation_between`), i.e. the action of
    ``pin.SE3(out_R_in, 0)`` on a ``pin.Motion``: the point the twist refers to (the MRF
    origin) does not change, so there is no lever-arm term. The same rotation applies to a
    wrench about a fixed point (``pin.Force``), so this serves both.

    Args:
        arm: an arm after :meth:`~qprate.Arm.update`.
        vec: (6,) ``(v, w)`` [m/s, rad/s] or ``(f, m)`` [N, N m] in ``coords_in``.
        coords_in: axes of ``vec``.
        coords_out: axes of the result.

    Returns:
        A new (6,) array in ``coords_out``.
    """
    if coords_in == coords_out:
        return np.array(vec, dtype=float)
    rot = rotation_between(arm, coords_in, coords_out)
    v = np.asarray(vec, dtype=float).reshape(2, 3)
    return np.dot(v, rot.T).reshape(6)  # row k: out_R_in applied to half k


@dataclass(frozen=True)
class SourceOutput:
    """One source's contribution for one control step.

    Attributes:
        rate: (6,) read-only ``K_s * u``, the MRF twist ``(v, w)`` relative to the CRF
            [m/s, rad/s]; exactly zero when ``valid`` is False.
        coords: axes ``rate`` is expressed in, one of :data:`COORDS`.
        valid: whether the source had a usable input this step.
        status: why (``"ok"``, ``"disabled"``, ``"stale"``, ``"no_input"``,
            ``"no_target"``, ``"bad_sample"``, ``"non_finite"``, ...).
    """

    rate: np.ndarray
    coords: str
    valid: bool
    status: str

    @staticmethod
    def zero(coords: str, status: str) -> SourceOutput:
        """An invalid (zero) contribution with ``status``."""
        return SourceOutput(_ZERO6, coords, False, status)


class RateSource(ABC):
    """Base class of the summing junction's input sources.

    Subclasses implement :meth:`_command`, which writes the raw command ``u`` (6,) into
    the buffer it is handed and returns a status; :meth:`contribution` applies the
    switch, the gains and the finiteness check.

    Args:
        name: the source's name in the junction and in logs (non-empty).
        gains: ``K_s``, a scalar or (6,) per axis ``(vx, vy, vz, wx, wy, wz)``, finite and
            >= 0; units are the subclass's (rate per unit of raw command).
        coords: axes of the contribution, one of :data:`COORDS`.
        enabled: initial state of the on/off switch.
        clock: monotonic clock [s] used whenever a time argument is omitted.

    Raises:
        InputShapeError / NonFiniteInputError / InvalidParameterError: malformed gains
            (the message names the field) or name.
        FrameError: unknown ``coords``.
    """

    #: Name of the gain field in error messages (``K_HC``, ``K_F``, ...).
    gain_field: str = "gains"

    def __init__(
        self,
        name: str,
        gains: float | np.ndarray = 1.0,
        *,
        coords: str = "crf",
        enabled: bool = True,
        clock: Clock = time.monotonic,
    ) -> None:
        self.name = check_name(name)
        self._gains = self._checked_gains(gains)
        self._coords = check_coords(coords)
        self._enabled = bool(enabled)
        if not callable(clock):
            raise InvalidParameterError(f"clock must be a callable returning seconds; got {clock!r}")
        self.clock: Clock = clock
        self._raw = np.zeros(6)

    # ------------------------------------------------------------------ configuration
    def _checked_gains(self, gains: float | np.ndarray) -> np.ndarray:
        out = nonnegative_vector(gains, 6, f"{self.gain_field} (gains of source {self.name!r})")
        out.flags.writeable = False
        return out

    @property
    def gains(self) -> np.ndarray:
        """(6,) read-only per-axis gain vector ``K_s``."""
        return self._gains

    @gains.setter
    def gains(self, value: float | np.ndarray) -> None:
        self.set_gains(value)

    def set_gains(self, gains: float | np.ndarray) -> None:
        """Replace the gains (validated first; unchanged on error). Zeros disable axes."""
        self._gains = self._checked_gains(gains)

    @property
    def coords(self) -> str:
        """Axes of the contribution."""
        return self._coords

    @property
    def enabled(self) -> bool:
        """The source's on/off switch."""
        return self._enabled

    @enabled.setter
    def enabled(self, value: bool) -> None:
        self._enabled = bool(value)

    def enable(self) -> None:
        """Switch the source on."""
        self._enabled = True

    def disable(self) -> None:
        """Switch the source off: it contributes zero with status ``"disabled"``."""
        self._enabled = False

    def now(self, t: float | None) -> float:
        """``t`` validated, or the clock's time when ``t`` is None [s]."""
        return check_time(self.clock() if t is None else t)

    # ------------------------------------------------------------------ evaluation
    @abstractmethod
    def _command(self, arm: Arm, t: float, out: np.ndarray) -> str:
        """Write the raw command ``u`` (6,) into ``out``; return the status (``"ok"`` if valid)."""

    def _shape(self, rate: np.ndarray, t: float) -> None:  # noqa: B027 - optional hook
        """Post-process the gained rate in place (e.g. slew limiting); default: nothing."""

    def _on_invalid(self, t: float) -> None:  # noqa: B027 - optional hook
        """Called when the source contributes zero (disabled or invalid); default: nothing."""

    def contribution(self, arm: Arm, t: float | None = None) -> SourceOutput:
        """This step's contribution ``K_s * u``.

        Args:
            arm: the arm after :meth:`~qprate.Arm.update` at the measured joints.
            t: time of the step on the source's monotonic clock [s] (default: ``clock()``).

        Returns:
            A :class:`SourceOutput` in :attr:`coords`; zero when disabled or invalid.
        """
        rate, status = self._evaluate(arm, self.now(t))
        if rate is None:
            return SourceOutput.zero(self._coords, status)
        rate.flags.writeable = False
        return SourceOutput(rate, self._coords, True, STATUS_OK)

    def contribution_into(self, arm: Arm, t: float | None, coords: str, out: np.ndarray) -> str:
        """:meth:`contribution` re-expressed in ``coords`` (:func:`change_coords`), written into ``out``.

        Args:
            arm: as :meth:`contribution`.
            t: as :meth:`contribution`.
            coords: the axes of the result, one of :data:`COORDS`.
            out: ``(6,)`` float64 array, C-contiguous: the contribution in ``coords`` (zero when invalid).

        Returns:
            The status (``"ok"`` when valid).
        """
        rate, status = self._evaluate(arm, self.now(t))
        if rate is None:
            out[:] = 0.0
        elif coords == self._coords:
            out[:] = rate
        else:
            rot = rotation_between(arm, self._coords, coords)
            try:  # the same product compiled (the same floats): out = (R v, R w)
                _K.rotate_halves(rate, rot, out)
            except (AttributeError, TypeError):  # no kernel, or out not a native (6,) float64 array: NumPy's
                np.dot(rate.reshape(2, 3), rot.T, out=out.reshape(2, 3))
        return status

    def _evaluate(self, arm: Arm, t: float) -> tuple[np.ndarray | None, str]:
        """``(K_s * u, "ok")`` at the validated time ``t``, or ``(None, status)`` when the source contributes zero."""
        if not self._enabled:
            self._on_invalid(t)
            return None, STATUS_DISABLED
        raw = self._raw
        raw[:] = 0.0
        status = self._command(arm, t, raw)
        if status != STATUS_OK:
            self._on_invalid(t)
            return None, status
        rate = self._gains * raw
        if not finite_values(rate):
            self._on_invalid(t)
            return None, STATUS_NON_FINITE
        self._shape(rate, t)
        return rate, STATUS_OK

    def rate(self, arm: Arm) -> np.ndarray:
        """(6,) contribution in CRF coordinates at the clock's time (the runner's ``Source`` protocol)."""
        out = self.contribution(arm)
        return change_coords(arm, out.rate, out.coords, "crf")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, coords={self._coords!r}, enabled={self._enabled})"


@runtime_checkable
class CrfRateSource(Protocol):
    """A source of the older protocol: ``rate(arm) -> (6,)`` in CRF coordinates, gains applied."""

    name: str

    def rate(self, arm: Arm) -> np.ndarray:
        """(6,) MRF twist contribution in CRF coordinates [m/s, rad/s]."""
        ...


class WrappedSource(RateSource):
    """Adapts a :class:`CrfRateSource` (e.g. :class:`~qprate.sources.position.PositionSource`).

    The wrapped object applies its own gains; the wrapper's gains (default ones) multiply
    its output per axis, and the wrapper adds the switch. The contribution is in CRF
    coordinates.

    Args:
        source: object with ``name`` and ``rate(arm)``.
        gains: extra per-axis factor (6,), >= 0 (dimensionless).
        name: name in the junction (default: the wrapped source's).
        enabled: initial switch state.
    """

    def __init__(
        self,
        source: CrfRateSource,
        gains: float | np.ndarray = 1.0,
        *,
        name: str | None = None,
        enabled: bool = True,
        clock: Clock = time.monotonic,
    ) -> None:
        if not callable(getattr(source, "rate", None)):
            raise InvalidParameterError(f"{source!r} has no method rate(arm); cannot be a source")
        super().__init__(name if name is not None else source.name, gains, coords="crf",
                         enabled=enabled, clock=clock)
        self.source = source

    def _command(self, arm: Arm, t: float, out: np.ndarray) -> str:
        out[:] = self.source.rate(arm)
        return STATUS_OK


def as_source(source: RateSource | CrfRateSource) -> RateSource:
    """``source`` itself if it is a :class:`RateSource`, else wrapped in :class:`WrappedSource`."""
    if isinstance(source, RateSource):
        return source
    if isinstance(source, CrfRateSource):
        return WrappedSource(source)
    raise InvalidParameterError(
        f"{source!r} is not an input source: expected a RateSource or an object with name and rate(arm)"
    )
