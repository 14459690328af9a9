"""The operator page's inputs and their validation: every value from a browser is checked here first.

A browser can send only the documented controls (``docs/operator.md``); each arrives as a
plain value (a number, a list, a string) and is validated with the library's own checks
before anything changes. A bad value raises a named :class:`~qprate.errors.QprateError`
(:class:`~qprate.errors.SettingRangeError` for a number outside its range,
:class:`~qprate.errors.InvalidParameterError` for a malformed one,
:class:`~qprate.errors.UnknownSourceError` for an unknown source), whose message the page
shows to that browser.

Ranges (units of :class:`~qprate.sources.joystick.JoystickSource`):

* a stick deflection: 6 numbers in ``[-1, 1]`` [device units], axes ``(x, y, z, rx, ry, rz)``
  of the CRF;
* the rate gain ``K_HC``: linear axes in ``[0, RATE_GAIN_MAX[0]]`` [m/s per unit], angular in
  ``[0, RATE_GAIN_MAX[1]]`` [rad/s per unit];
* the pose gain of the gizmo (pose mode): ``[0, POSE_GAIN_MAX]`` [1/s] on every axis;
* a gizmo pose: a position within ``WORKSPACE_RADIUS`` of the World origin [m] and a unit
  quaternion ``(w, x, y, z)`` (normalised; a norm outside ``[0.5, 2]`` is rejected);
* the resolver mode: ``"qp"`` or ``"reference"``.

The device relay (keyboard and gamepad, ``docs/operator.md``) sends one text line per frame::

    q1;<seq>;<flags>;<x>,<y>,<z>,<rx>,<ry>,<rz>

``seq`` a non-negative integer that increases frame by frame, ``flags`` ``-`` or letters of
``pkg`` (``p`` a pointer is held on the 3-D view, ``k`` keys are held, ``g`` a gamepad is
deflected) and the deflection of the keys and gamepad (each in ``[-1, 1]``); see
:mod:`qprate.operator.relay`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from .._checks import _describe, as_vector, ranged_vector
from ..errors import InvalidParameterError, SettingRangeError, UnknownSourceError

#: Largest rate gain ``K_HC`` the page accepts: linear [m/s per unit], angular [rad/s per unit].
RATE_GAIN_MAX = (0.25, 1.0)
#: Largest pose gain of the gizmo source [1/s].
POSE_GAIN_MAX = 5.0
#: Largest distance of a gizmo pose from the World origin [m].
WORKSPACE_RADIUS = 3.0
#: Resolver modes the page may select.
MODES: tuple[str, ...] = ("qp", "reference")
#: Longest device-relay line accepted [characters].
RELAY_MAX_LENGTH = 200
#: Flags a relay line may carry (module doc).
RELAY_FLAGS = "pkg"

_RELAY = re.compile(r"q1;(\d{1,12});(-|[pkg]{1,3});([^;]{1,160})")


def check_deflection(value: Any, name: str = "stick deflection") -> np.ndarray:
    """``(6,)`` deflection, every entry in ``[-1, 1]`` [device units].

    Raises:
        InvalidParameterError / InputShapeError / NonFiniteInputError / SettingRangeError.
    """
    return ranged_vector(value, 6, name, -1.0, 1.0, unit="device units")


def check_rate_gains(value: Any) -> np.ndarray:
    """``(6,)`` rate gains ``K_HC`` within :data:`RATE_GAIN_MAX` (a scalar is broadcast).

    Raises:
        InvalidParameterError / InputShapeError / NonFiniteInputError / SettingRangeError.
    """
    k = ranged_vector(value, 6, "K_HC", 0.0, math.inf)
    ranged_vector(k[:3], 3, "K_HC linear (x, y, z)", 0.0, RATE_GAIN_MAX[0], unit="m/s per unit")
    ranged_vector(k[3:], 3, "K_HC angular (rx, ry, rz)", 0.0, RATE_GAIN_MAX[1], unit="rad/s per unit")
    return k


def check_pose_gains(value: Any) -> np.ndarray:
    """``(6,)`` gains of the gizmo's pose error, each in ``[0, POSE_GAIN_MAX]`` [1/s].

    Raises:
        InvalidParameterError / InputShapeError / NonFiniteInputError / SettingRangeError.
    """
    return ranged_vector(value, 6, "gizmo pose gain", 0.0, POSE_GAIN_MAX, unit="1/s")


def check_axis(value: Any) -> int:
    """An axis index 0..5 (``x, y, z, rx, ry, rz``).

    Raises:
        InvalidParameterError: anything else.
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= int(value) <= 5:
        raise InvalidParameterError(f"axis must be an integer 0..5 (x, y, z, rx, ry, rz); got {_describe(value)}")
    return int(value)


def check_mode(value: Any) -> str:
    """A resolver mode of :data:`MODES`.

    Raises:
        InvalidParameterError: any other value.
    """
    if not isinstance(value, str) or value not in MODES:
        raise InvalidParameterError(f"resolver mode must be one of {list(MODES)}; got {_describe(value)}")
    return value


def check_switch(value: Any, name: str) -> bool:
    """A boolean switch (a checkbox's value).

    Raises:
        InvalidParameterError: not a bool.
    """
    if not isinstance(value, (bool, np.bool_)):
        raise InvalidParameterError(f"{name} must be true or false; got {_describe(value)}")
    return bool(value)


def check_source(name: Any, names: Sequence[str]) -> str:
    """One of the switchable sources ``names``.

    Raises:
        UnknownSourceError: any other name (the allowed ones are listed).
    """
    if not isinstance(name, str) or name not in names:
        raise UnknownSourceError(f"no switchable source named {_describe(name)}; sources: {', '.join(names)}")
    return name


def check_pose(position: Any, wxyz: Any) -> pin.SE3:
    """A gizmo pose ``World_T_G`` from a position [m] and a quaternion ``(w, x, y, z)``.

    Raises:
        InputShapeError / NonFiniteInputError / InvalidParameterError: malformed values.
        SettingRangeError: a position beyond :data:`WORKSPACE_RADIUS`, or a quaternion far from unit norm.
    """
    p = as_vector(position, 3, "gizmo position")
    q = as_vector(wxyz, 4, "gizmo orientation (w, x, y, z)")
    if float(np.linalg.norm(p)) > WORKSPACE_RADIUS:
        raise SettingRangeError(f"gizmo position must lie within {WORKSPACE_RADIUS:g} m of the World origin; "
                                f"got {np.linalg.norm(p):.3g} m")
    n = float(np.linalg.norm(q))
    if not 0.5 <= n <= 2.0:
        raise SettingRangeError(f"gizmo orientation must be a unit quaternion (norm in [0.5, 2]); got norm {n:.3g}")
    w, x, y, z = (q / n).tolist()
    return pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), p)


def pose_deflection(start: pin.SE3, current: pin.SE3) -> np.ndarray:
    """The pose-mode sample of a gizmo moved from ``start`` to ``current`` (both ``World_T_G``).

    ``(p - p0, log3(R R0^T))``: the translation and the rotation vector about World (= CRF)
    axes of the move [m, rad], which an absolute pose-mode
    :class:`~qprate.sources.joystick.JoystickSource` with unit ``pose_scale`` and CRF input
    axes turns back into the desired pose ``current`` (docs/operator.md, "Pose mode").
    """
    out = np.empty(6)
    out[:3] = current.translation - start.translation
    out[3:] = pin.log3(current.rotation @ start.rotation.T)
    return out


@dataclass(frozen=True)
class RelayFrame:
    """One line of the device relay (module doc).

    Attributes:
        seq: the frame's sequence number.
        pointer: a pointer is held on the 3-D view (a gizmo drag in progress).
        keys: keys are held.
        gamepad: a gamepad is deflected.
        sample: ``(6,)`` key and gamepad deflection [device units].
    """

    seq: int
    pointer: bool
    keys: bool
    gamepad: bool
    sample: np.ndarray

    @property
    def active(self) -> bool:
        """Whether keys or a gamepad deflect the stick."""
        return self.keys or self.gamepad


def parse_relay(text: Any) -> RelayFrame:
    """Validate one device-relay line (module doc).

    Raises:
        InvalidParameterError: not a string of that form (or too long).
        SettingRangeError / NonFiniteInputError: a deflection outside ``[-1, 1]`` or not finite.
    """
    if not isinstance(text, str) or len(text) > RELAY_MAX_LENGTH:
        raise InvalidParameterError(f"device relay line must be a string of at most {RELAY_MAX_LENGTH} characters; "
                                    f"got {_describe(text)}")
    match = _RELAY.fullmatch(text)
    if match is None:
        raise InvalidParameterError(f"device relay line {text[:60]!r} is not of the form "
                                    "'q1;<seq>;<flags>;<x>,<y>,<z>,<rx>,<ry>,<rz>'")
    seq, flags, values = match.groups()
    parts = values.split(",")
    if len(parts) != 6:
        raise InvalidParameterError(f"device relay line must carry 6 deflections; got {len(parts)}")
    try:
        nums = [float(v) for v in parts]
    except ValueError as exc:
        raise InvalidParameterError(f"device relay deflections must be numbers; got {values[:60]!r}") from exc
    if not all(math.isfinite(v) for v in nums):
        from ..errors import NonFiniteInputError

        raise NonFiniteInputError("device relay deflections must be finite")
    sample = check_deflection(nums, "device relay deflection")
    return RelayFrame(int(seq), "p" in flags, "k" in flags, "g" in flags, sample)
