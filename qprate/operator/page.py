"""The operator page: a viser server showing the plant, with one control panel per browser.

:class:`OperatorPage` starts a ``viser.ViserServer`` on ``host:port`` (127.0.0.1 unless told
otherwise), draws the plant (:class:`~qprate.operator.scene.PlantScene`, shared by every
browser) and gives every connecting browser its own
:class:`~qprate.operator.panel.StationPanel`. A publisher thread takes a
:meth:`~qprate.operator.session.OperatorSession.snapshot` ``frame_rate`` times a second,
moves the scene, and refreshes each panel ``plot_rate`` times a second (its plots at half
that rate), which keeps a software-rendered browser's main thread free for the operator's
input. A browser that disconnects is forgotten by the session at once (its operator input,
if it held control, stops; ``docs/operator.md``, "Safety").

viser is imported here only (``import qprate`` and :mod:`qprate.operator` do not import it).
"""

from __future__ import annotations

import threading
from typing import Any

from .._checks import positive_scalar
from ..errors import InvalidParameterError
from .panel import StationPanel
from .scene import PlantScene
from .session import OperatorSession


class OperatorPage:
    """The operator station's web page (module doc).

    Args:
        session: the operator session (its real-time thread is started by :meth:`start`).
        host: address to bind (``"127.0.0.1"``: this machine only).
        port: TCP port, 1..65535 (0 is not allowed: viser picks no free port itself).
        title: the page's title.
        frame_rate: scene and status refresh rate [Hz], in (0, 60].
        plot_rate: panel refresh rate [Hz], in (0, frame_rate] (plots at half of it).
        environment: a viser HDRI preset for image-based lighting, or None (default): the default
            lights only, which a software-rendered browser draws at once
            (:class:`~qprate.operator.scene.PlantScene`).

    Raises:
        InvalidParameterError: a bad port or rate.
        DeviceUnavailableError: viser is not installed (the hint names the extra).
    """

    def __init__(self, session: OperatorSession, host: str = "127.0.0.1", port: int = 8080, *,
                 title: str = "qprate operator", frame_rate: float = 30.0, plot_rate: float = 5.0,
                 environment: str | None = None) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise InvalidParameterError(f"port must be an integer in [1, 65535]; got {port!r}")
        if not isinstance(host, str) or not host:
            raise InvalidParameterError(f"host must be a non-empty address string; got {host!r}")
        self.frame_rate = positive_scalar(frame_rate, "frame_rate")
        self.plot_rate = positive_scalar(plot_rate, "plot_rate")
        if self.frame_rate > 60.0 or self.plot_rate > self.frame_rate:
            raise InvalidParameterError(f"frame_rate must be in (0, 60] Hz and plot_rate in (0, frame_rate]; got "
                                        f"{frame_rate:g} and {plot_rate:g}")
        viser = _import_viser()
        self.session = session
        self.host, self.port = host, port
        self.server = viser.ViserServer(host=host, port=port, label=title, verbose=False)
        self.server.gui.configure_theme(dark_mode=True, control_width="large", show_share_button=False,
                                        show_logo=False)
        self.server.scene.set_up_direction("+z")
        self.panels: dict[int, StationPanel] = {}
        self._panels_lock = threading.Lock()
        self._build_scene(environment)
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames = 0

    def _build_scene(self, environment: str | None) -> None:
        snap = self.session.snapshot()
        rig = self.session.rig
        self.scene = PlantScene(self.server.scene, rig.plant.model, len(snap.frames), environment)

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{self.host}:{self.port}"

    # ------------------------------------------------------------------ browsers
    def _connect(self, client: Any) -> None:
        station = int(client.client_id)
        self.session.connect(station)
        position, look_at = self.session.rig.view
        client.camera.position = position
        client.camera.look_at = look_at
        panel = StationPanel(client, self.session)
        with self._panels_lock:
            self.panels[station] = panel

    def _disconnect(self, client: Any) -> None:
        station = int(client.client_id)
        with self._panels_lock:
            self.panels.pop(station, None)
        self.session.disconnect(station)

    # ------------------------------------------------------------------ publishing
    def start(self) -> None:
        """Start the session's real-time thread and the publisher."""
        self.session.start()
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._publish, name="qprate-operator-page", daemon=True)
            self._thread.start()

    def _publish(self) -> None:
        period = 1.0 / self.frame_rate
        every = max(1, round(self.frame_rate / self.plot_rate))
        while not self._stop.wait(period):
            k = self.frames
            self.publish(panels=k % every == 0, plots=k % (2 * every) == 0)

    def publish(self, *, panels: bool = True, plots: bool = True) -> None:
        """Draw one frame: move the scene, and refresh every panel (status, and plots with ``plots``)."""
        snap = self.session.snapshot()
        self.scene.update(snap.body_pos, snap.body_quat, snap.frames)
        self.frames += 1
        if not panels:
            return
        with self._panels_lock:
            stations = list(self.panels.values())
        for panel in stations:
            try:
                panel.refresh(snap, plots=plots)
            except Exception:  # a browser that went away mid-refresh; it is forgotten on disconnect
                continue

    def stop(self) -> None:
        """Stop the publisher, close the session (its thread and rig) and stop the server."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.session.close()
        self.server.stop()


def _import_viser() -> Any:
    """The viser module, or :class:`~qprate.errors.DeviceUnavailableError` with the install hint."""
    try:
        import viser
    except ImportError as exc:
        from ..errors import DeviceUnavailableError

        raise DeviceUnavailableError("the operator page needs the viser package, which is not installed",
                                     device="browser", reason="missing_package",
                                     hint='pip install "qprate[operator]"') from exc
    return viser
