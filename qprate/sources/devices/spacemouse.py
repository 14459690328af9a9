"""A 3Dconnexion SpaceMouse read through ``pyspacemouse`` (raw HID), as a joystick input provider.

``pyspacemouse`` is an optional dependency, the extra ``spacemouse``
(``pip install "qprate[spacemouse]"``), imported when a :class:`SpaceMouse` is opened; it needs the
``hidapi`` system library (Debian: ``apt-get install libhidapi-dev``) and read access to
the device's ``/dev/hidraw*`` node.

The device reports translations ``x, y, z`` and rotations ``roll, pitch, yaw``, each in
[-1, 1]; by default they map in that order onto ``(x, y, z, rx, ry, rz)`` with unit signs.
Pass ``axes`` (indices into ``(x, y, z, roll, pitch, yaw)``) and ``signs`` to remap them.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Sequence
from types import ModuleType

import numpy as np

from ...errors import DeviceUnavailableError, InvalidParameterError
from ..base import Clock
from ._mapping import AxisMap

PACKAGE = "pyspacemouse"
#: The extra of qprate that installs :data:`PACKAGE`.
EXTRA = "spacemouse"
INSTALL_HINT = f'pip install "qprate[{EXTRA}]"'

_FIELDS = ("x", "y", "z", "roll", "pitch", "yaw")


def import_pyspacemouse() -> ModuleType:
    """Import ``pyspacemouse``; raise :class:`DeviceUnavailableError` ("missing_package") on failure."""
    try:
        return importlib.import_module(PACKAGE)
    except ImportError as exc:
        if isinstance(exc, ModuleNotFoundError) and exc.name == PACKAGE:
            what = "which is not installed"
        else:  # installed, but an import inside it failed
            what = f"which is installed but cannot be imported ({type(exc).__name__}: {exc})"
        raise DeviceUnavailableError(
            f"SpaceMouse input needs the Python package '{PACKAGE}' (the extra '{EXTRA}'), {what}; install it "
            f"with '{INSTALL_HINT}' (or 'pip install {PACKAGE}'; it also needs the hidapi system library, e.g. "
            "'apt-get install libhidapi-dev')",
            device="spacemouse", reason="missing_package", hint=INSTALL_HINT,
        ) from exc
    except (OSError, AttributeError) as exc:  # easyhid raises these when libhidapi is absent
        raise DeviceUnavailableError(
            f"the Python package 'pyspacemouse' is installed but its hidapi system library could not be "
            f"loaded ({exc}); install it, e.g. 'apt-get install libhidapi-dev'",
            device="spacemouse", reason="missing_package", hint="apt-get install libhidapi-dev",
        ) from exc


class SpaceMouse:
    """A 6-dof SpaceMouse as an input provider.

    Args:
        device: name of the device model to open (one of ``pyspacemouse``'s supported
            devices), or None for the first one found.
        axes: six indices into ``(x, y, z, roll, pitch, yaw)`` (or None) for
            ``(x, y, z, rx, ry, rz)``.
        signs: six factors applied after the selection.
        clock: clock [s] used by :meth:`poll` when no time is given.

    Raises:
        DeviceUnavailableError: ``pyspacemouse`` (or hidapi) missing
            (``reason="missing_package"``), or no device found or openable
            (``reason="no_device"``).
    """

    def __init__(
        self,
        device: str | None = None,
        *,
        axes: Sequence[int | None] = (0, 1, 2, 3, 4, 5),
        signs: Sequence[float] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0),
        clock: Clock = time.monotonic,
    ) -> None:
        self.map = AxisMap(axes, signs)
        if self.map.needed > 6:
            raise InvalidParameterError(f"SpaceMouse axes index (x, y, z, roll, pitch, yaw): 0..5; got {self.map.axes}")
        psm = import_pyspacemouse()
        self._psm = psm
        try:
            dev = psm.open() if device is None else psm.open(device=device)
        except Exception as exc:  # the package raises assorted errors when nothing can be opened
            raise DeviceUnavailableError(
                f"no SpaceMouse could be opened: pyspacemouse is installed but opening failed ({exc}); "
                "connect one and check read access to /dev/hidraw*",
                device="spacemouse", reason="no_device",
            ) from exc
        if not dev:
            raise DeviceUnavailableError(
                "no SpaceMouse found: pyspacemouse is installed but no supported device is connected "
                "(or /dev/hidraw* is not readable)",
                device="spacemouse", reason="no_device",
            )
        self._dev = dev
        self.clock = clock
        self._raw = np.zeros(6)
        self._out = np.zeros(6)

    def read(self) -> np.ndarray:
        """(6,) mapped deflection now [device units, within [-1, 1]] (a new array)."""
        reader = getattr(self._dev, "read", None)
        state = reader() if callable(reader) else self._psm.read()
        raw = self._raw
        for i, f in enumerate(_FIELDS):
            raw[i] = float(getattr(state, f))
        return self.map.apply(raw, self._out).copy()

    def poll(self, t: float | None = None) -> tuple[np.ndarray, float] | None:
        """The current deflection stamped ``t`` (default ``clock()``), or None if reading failed."""
        stamp = self.clock() if t is None else float(t)
        try:
            return self.read(), stamp
        except (OSError, AttributeError, TypeError, ValueError):
            return None

    def close(self) -> None:
        """Release the device."""
        closer = getattr(self._dev, "close", None)
        if callable(closer):
            closer()

    def __enter__(self) -> SpaceMouse:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
