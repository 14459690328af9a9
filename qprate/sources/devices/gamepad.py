"""A gamepad or joystick read through ``pygame`` (SDL), as a joystick input provider.

``pygame`` is an optional dependency, the extra ``gamepad`` (``pip install "qprate[gamepad]"``);
it is imported when a :class:`Gamepad` is opened, not with this module. Joystick state is refreshed
by SDL's event pump, which needs SDL's video subsystem; when no display is available the
adapter falls back to SDL's ``dummy`` video driver (no window is ever opened). Tests run
with ``SDL_VIDEODRIVER=dummy``.

Default axis mapping (SDL's usual layout of a two-stick gamepad): left stick right/up ->
``x``/``y``, right stick up -> ``z``, right stick right -> yaw ``rz`` (negated, so pushing
right turns clockwise seen from above); ``rx`` and ``ry`` unused. SDL reports stick "up"
as negative, hence the signs. Pass ``axes`` and ``signs`` for other devices.
"""

from __future__ import annotations

import importlib
import os
import time
from collections.abc import Sequence
from types import ModuleType

import numpy as np

from ...errors import DeviceUnavailableError, InvalidParameterError
from ..base import Clock
from ._mapping import AxisMap

PACKAGE = "pygame"
#: The extra of qprate that installs :data:`PACKAGE`.
EXTRA = "gamepad"
INSTALL_HINT = f'pip install "qprate[{EXTRA}]"'

DEFAULT_AXES: tuple[int | None, ...] = (0, 1, 4, None, None, 3)
DEFAULT_SIGNS: tuple[float, ...] = (1.0, -1.0, -1.0, 1.0, 1.0, -1.0)


def import_pygame() -> ModuleType:
    """Import ``pygame`` quietly; raise :class:`DeviceUnavailableError` ("missing_package") if absent."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        return importlib.import_module(PACKAGE)
    except ImportError as exc:
        if isinstance(exc, ModuleNotFoundError) and exc.name == PACKAGE:
            what = "which is not installed"
        else:  # installed, but an import inside it failed
            what = f"which is installed but cannot be imported ({type(exc).__name__}: {exc})"
        raise DeviceUnavailableError(
            f"gamepad input needs the Python package '{PACKAGE}' (the extra '{EXTRA}'), {what}; install it with "
            f"'{INSTALL_HINT}' (or 'pip install {PACKAGE}')",
            device="gamepad", reason="missing_package", hint=INSTALL_HINT,
        ) from exc


class Gamepad:
    """The ``index``-th SDL joystick as a 6-axis input provider.

    Args:
        index: SDL device index (0 for the first connected device).
        axes: six raw-axis indices (or None) for ``(x, y, z, rx, ry, rz)``.
        signs: six factors applied after the selection.
        clock: clock [s] used by :meth:`poll` when no time is given.

    Raises:
        DeviceUnavailableError: ``pygame`` missing (``reason="missing_package"``, with the
            install hint) or no such device (``reason="no_device"``).
        InvalidParameterError: a mapping that needs more axes than the device has.
    """

    def __init__(
        self,
        index: int = 0,
        *,
        axes: Sequence[int | None] = DEFAULT_AXES,
        signs: Sequence[float] = DEFAULT_SIGNS,
        clock: Clock = time.monotonic,
    ) -> None:
        self.map = AxisMap(axes, signs)
        pg = import_pygame()
        self._pg = pg
        _init_video(pg)
        pg.joystick.init()
        count = int(pg.joystick.get_count())
        if not isinstance(index, (int, np.integer)) or not 0 <= index < count:
            found = "no joystick or gamepad is connected" if count == 0 else f"only {count} device(s) are connected"
            raise DeviceUnavailableError(
                f"gamepad {index!r} is not available: pygame is installed but {found} "
                "(connect a gamepad, or check the permissions of /dev/input/event*)",
                device="gamepad", reason="no_device",
            )
        js = pg.joystick.Joystick(int(index))
        if hasattr(js, "init"):
            js.init()
        self._js = js
        self.name = str(js.get_name())
        self.num_axes = int(js.get_numaxes())
        if self.map.needed > self.num_axes:
            raise InvalidParameterError(
                f"axis mapping {self.map.axes} needs {self.map.needed} axes; gamepad {self.name!r} has {self.num_axes}"
            )
        self.clock = clock
        self._raw = np.zeros(self.num_axes)
        self._out = np.zeros(6)

    def read(self) -> np.ndarray:
        """(6,) mapped deflection now [device units, within [-1, 1]] (a new array)."""
        self._pg.event.pump()
        raw = self._raw
        for i in range(self.num_axes):
            raw[i] = self._js.get_axis(i)
        return self.map.apply(raw, self._out).copy()

    def poll(self, t: float | None = None) -> tuple[np.ndarray, float] | None:
        """The current deflection stamped ``t`` (default ``clock()``), or None if reading failed."""
        stamp = self.clock() if t is None else float(t)
        try:
            return self.read(), stamp
        except self._pg.error:
            return None

    def close(self) -> None:
        """Release the device."""
        if hasattr(self._js, "quit"):
            self._js.quit()

    def __enter__(self) -> Gamepad:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _init_video(pg: ModuleType) -> None:
    if pg.display.get_init():
        return
    try:
        pg.display.init()
    except pg.error:
        if os.environ.get("SDL_VIDEODRIVER"):
            raise
        os.environ["SDL_VIDEODRIVER"] = "dummy"  # headless: SDL's event pump still works
        pg.display.init()
