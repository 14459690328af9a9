"""One browser's control panel: the documented controls, wired to the session through validation.

Each connected browser (a *station*) gets its own panel (viser's per-client GUI) and its own
gizmo, so that a watching station's widgets never move the holder's. Every callback hands the
browser's value to an :class:`~qprate.operator.session.OperatorSession` method, which checks
the hand-over token and validates the value (:mod:`qprate.operator.controls`) before anything
changes; a refused value raises a :class:`~qprate.errors.QprateError` whose message the panel
shows (a notification and the panel's "last message" line) and the widget is set back to the
session's value. The panel's widgets follow the session's state at every :meth:`StationPanel.refresh`
(a watcher's widgets follow the holder's settings, and after a restart every station's follow the
restarted task's). Controls (``docs/operator.md``):

* Control: take control (or ask the holder), release, grant / refuse a waiting request;
* Safety: HALT (every station), reset halt, restart task, resolver mode;
* Sources: one switch per source of the summing junction;
* Rate mode: six stick sliders that act while the dead-man button is held (it streams at
  20 Hz); keys and a gamepad through the device relay (:mod:`qprate.operator.relay`);
* Pose mode: the 3-D gizmo at the MRF (shown to the holder only);
* Gains: ``K_HC`` per axis, the gizmo's pose gain;
* Status and plots: each source's status, the watchdog, singularity level, halt, resolver
  mode, the force-reflection bar; task error, force, ``sigma_min`` and active bounds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import QprateError
from .controls import POSE_GAIN_MAX, RATE_GAIN_MAX
from .relay import DEADMAN_TEXT, RELAY_LABEL, RELAY_PERIOD, relay_html
from .rigs import REFLECTION_FULL_SCALE
from .session import SERIES, OperatorSession, Snapshot

AXES = ("x", "y", "z", "rx", "ry", "rz")


def _quat(pose: np.ndarray) -> tuple[float, float, float, float]:
    import pinocchio as pin

    q = pin.Quaternion(pose[:3, :3])
    return (float(q.w), float(q.x), float(q.y), float(q.z))


class StationPanel:
    """The control panel and gizmo of one browser (module doc).

    Args:
        client: the viser client handle.
        session: the operator session.
    """

    def __init__(self, client: Any, session: OperatorSession) -> None:
        self.client = client
        self.session = session
        self.station = int(client.client_id)
        self.dragging = False
        self.message = ""
        gui = client.gui
        snap = session.snapshot()
        self._version = snap.version
        rig = session.rig
        with client.atomic():
            self.md_control = gui.add_markdown("")
            self.btn_take = gui.add_button("Take control", color="green")
            self.btn_release = gui.add_button("Release control")
            self.btn_grant = gui.add_button("Grant control", color="teal", visible=False)
            self.btn_deny = gui.add_button("Refuse request", visible=False)
            self.md_message = gui.add_markdown("last message: none")
            with gui.add_folder("Safety"):
                self.btn_halt = gui.add_button("HALT", color="red")
                self.btn_reset = gui.add_button("Reset halt")
                self.btn_restart = gui.add_button("Restart task")
                self.dd_mode = gui.add_dropdown("resolver mode", ("qp", "reference"), initial_value=snap.report.mode)
            with gui.add_folder("Sources"):
                self.cb_sources = {n: gui.add_checkbox(f"source {n}", snap.report.enabled[n]) for n in rig.switchable}
            with gui.add_folder("Rate mode (sticks)"):
                self.sl_stick = [gui.add_slider(f"stick {a}", -1.0, 1.0, 0.05, 0.0) for a in AXES]
                self.btn_deadman = gui.add_button(DEADMAN_TEXT, color="orange")
                gui.add_markdown("Keys: w/s x, a/d y, q/e z, u/o rx, i/k ry, j/l rz. A gamepad moves x, y, z, rz. "
                                 "Pose mode: drag the gizmo at the MRF.")
                self.txt_relay = gui.add_text(RELAY_LABEL, "")
                self.html_relay = gui.add_html(relay_html())
            with gui.add_folder("Gains"):
                k = rig.joystick.gains
                self.sl_gain = [gui.add_slider(f"K_HC {a}", 0.0, RATE_GAIN_MAX[0 if i < 3 else 1], 0.005,
                                               float(k[i])) for i, a in enumerate(AXES)]
                self.sl_pose_gain = gui.add_slider("gizmo gain", 0.0, POSE_GAIN_MAX, 0.1, float(rig.gizmo.gains[0]))
            with gui.add_folder("Status"):
                self.md_status = gui.add_markdown("")
                self.bar_reflection = gui.add_progress_bar(0.0, color="orange")
                self.md_reflection = gui.add_markdown("")
            with gui.add_folder("Plots"):
                self.plots = self._plots(gui)
            mrf = snap.frames[0].world_T_mrf
            self.gizmo = client.scene.add_transform_controls("/operator/gizmo", scale=0.18, position=mrf[:3, 3],
                                                             wxyz=_quat(mrf), visible=False, depth_test=False)
        self._wire()

    # ------------------------------------------------------------------ widgets
    def _plots(self, gui: Any) -> list[Any]:
        empty = np.zeros(1)
        specs = (("task error", (0, 1), ("|e_p| [mm]", "|e_o| [deg]"), ("#e6553a", "#3a8ee6")),
                 ("sensed force", (2,), ("|F| [N]",), ("#e6a23a",)),
                 ("sigma_min / active bounds", (3, 4), ("sigma_min", "active bounds"), ("#33b864", "#b45ee6")))
        plots = []
        for title, _cols, labels, colors in specs:
            series = ({"label": "t [s]"}, *({"label": lab, "stroke": c, "width": 2} for lab, c in
                                             zip(labels, colors, strict=True)))
            plots.append(gui.add_uplot((empty, *(empty for _ in labels)), series, title=title, aspect=2.0))
        self._plot_cols = [cols for _t, cols, _l, _c in specs]
        return plots

    def _guard(self, action: Callable[[], Any], undo: Callable[[], None] | None = None) -> bool:
        """Run ``action``; show a refusal's message (and undo the widget) when it raises a QprateError."""
        try:
            action()
        except QprateError as exc:
            self.show(f"refused: {exc}", error=True)
            if undo is not None:
                undo()
            return False
        return True

    def show(self, text: str, *, error: bool = False) -> None:
        """Show ``text`` on this station's panel (and as a notification when it is an error)."""
        self.message = text
        self.md_message.content = f"last message: {text}"
        if error:
            self.client.add_notification("Refused", text, color="red", auto_close_seconds=6.0)

    def _wire(self) -> None:
        s, st = self.session, self.station

        def button(handle: Any, action: Callable[[], Any], done: str | None = None) -> None:
            @handle.on_click
            async def _(event: Any) -> None:
                if self._guard(action) and done is not None:
                    self.show(done)

        button(self.btn_take, self._take)
        button(self.btn_release, lambda: s.release(st), "control released")
        button(self.btn_grant, lambda: s.grant(st), "control handed over")
        button(self.btn_deny, lambda: s.deny(st), "request refused")
        button(self.btn_halt, lambda: s.halt(st), "HALT set")
        button(self.btn_reset, lambda: s.reset_halt(st), "halt reset")
        button(self.btn_restart, lambda: s.restart(st), "task restarted")

        @self.dd_mode.on_update
        async def _(event: Any) -> None:
            if event.client is not None:
                self._guard(lambda: s.set_mode(st, self.dd_mode.value),
                            lambda: self._set(self.dd_mode, s.rig.mode))

        for name, cb in self.cb_sources.items():
            def switch(event: Any, name: str = name, cb: Any = cb) -> None:
                if event.client is not None:
                    self._guard(lambda: s.set_enabled(st, name, cb.value),
                                lambda: self._set(cb, s.rig.is_enabled(name)))
            cb.on_update(_async(switch))

        for i, sl in enumerate(self.sl_stick):
            def stick(event: Any, i: int = i, sl: Any = sl) -> None:
                if event.client is not None:
                    self._guard(lambda: s.set_deflection(st, i, sl.value),
                                lambda: self._set(sl, float(s.deflection[i])))
            sl.on_update(_async(stick))

        for i, sl in enumerate(self.sl_gain):
            def gain(event: Any, i: int = i, sl: Any = sl) -> None:
                if event.client is not None:
                    self._guard(lambda: s.set_gain(st, "joystick", i, sl.value),
                                lambda: self._set(sl, float(s.rig.joystick.gains[i])))
            sl.on_update(_async(gain))

        @self.sl_pose_gain.on_update
        async def _(event: Any) -> None:
            if event.client is not None:
                self._guard(lambda: s.set_gains(st, "gizmo", self.sl_pose_gain.value),
                            lambda: self._set(self.sl_pose_gain, float(s.rig.gizmo.gains[0])))

        @self.btn_deadman.on_hold(callback_hz=round(1.0 / RELAY_PERIOD))
        async def _(event: Any) -> None:
            self._guard(lambda: s.deadman(st))

        @self.txt_relay.on_update
        async def _(event: Any) -> None:
            if event.client is not None and self.txt_relay.value:
                self._guard(lambda: s.relay(st, self.txt_relay.value))

        @self.gizmo.on_update
        async def _(event: Any) -> None:
            g = self.gizmo
            self.dragging = event.phase != "end"
            self._guard(lambda: s.gizmo(st, event.phase, g.position, g.wxyz))

    def _take(self) -> None:
        change = self.session.request_control(self.station)
        self.show("control taken" if change is not None else "request sent: waiting for the holder to grant it")

    @staticmethod
    def _set(handle: Any, value: Any) -> None:
        handle.value = value

    # ------------------------------------------------------------------ refresh
    def refresh(self, snap: Snapshot, *, plots: bool) -> None:
        """Follow the session's state: hand-over, widget values, status, plots, gizmo."""
        st, rep = self.station, snap.report
        # Who holds control now, not when the snapshot was taken: a snapshot from before a hand-over
        # must not set the new holder's widgets back while it starts using them.
        holder, pending = self.session.arbiter.holder, self.session.arbiter.pending
        holds = holder == st
        with self.client.atomic():
            who = "nobody" if holder is None else f"station {holder}"
            role = "**You hold control.**" if holds else f"**Watching** ({who} holds control)."
            wait = "" if pending is None else f" Station {pending} asks for control."
            self.md_control.content = f"Station {st}. {role}{wait}"
            self.btn_grant.visible = self.btn_deny.visible = holds and pending is not None
            self.btn_take.visible = not holds
            self.btn_release.visible = holds
            rig = self.session.rig
            if not holds or snap.version != self._version:  # a watcher's widgets follow the holder's settings,
                self._version = snap.version  # and after a restart the holder's follow the new task's
                self._set(self.dd_mode, rep.mode)
                for name, cb in self.cb_sources.items():
                    self._set(cb, rep.enabled[name])
                for i, sl in enumerate(self.sl_stick):
                    self._set(sl, float(snap.deflection[i]))
                for i, sl in enumerate(self.sl_gain):
                    self._set(sl, float(rig.joystick.gains[i]))
                self._set(self.sl_pose_gain, float(rig.gizmo.gains[0]))
            self.md_status.content = _status_text(snap, rig)
            f = float(np.linalg.norm(rep.reflection[:3]))
            self.bar_reflection.value = min(100.0, 100.0 * f / REFLECTION_FULL_SCALE)
            self.md_reflection.content = (f"force reflection: {f:.2f} N at the grip, torque saturation "
                                          f"{rep.reflection_saturation:.2f}")
            self.gizmo.visible = holds
            if not self.dragging:
                mrf = snap.frames[0].world_T_mrf
                self.gizmo.position = mrf[:3, 3]
                self.gizmo.wxyz = _quat(mrf)
            if plots and snap.history.shape[1] >= 2:
                h = np.nan_to_num(snap.history)
                for plot, cols in zip(self.plots, self._plot_cols, strict=True):
                    plot.data = (h[0], *(h[1 + c] for c in cols))


def _async(fn: Callable[[Any], None]) -> Callable[[Any], Any]:
    """An ``async`` wrapper (viser awaits it on its event loop, in message order)."""
    async def run(event: Any) -> None:
        fn(event)
    return run


def _status_text(snap: Snapshot, rig: Any) -> str:
    """The status lines: task, sources, each arm, watchdog, singularity, halt, resolver mode, real time."""
    rep = snap.report
    table = ["| source | on | status |", "|---|---|---|"]
    table += [f"| {n} | {'on' if rep.enabled.get(n) else 'off'} | {st} |" for n, st in rep.statuses.items()]
    table += ["", "| arm | safety | singularity | sigma_min | speed scale | tool force [N] | bounds |",
              "|---|---|---|---|---|---|---|"]
    table += [f"| {a.name} | {a.safety} | {a.singularity} | {a.sigma_min:.4f} | {a.speed_scale:.2f} | {a.force:.2f} "
              f"| {a.active_bounds} |" for a in rep.arms]
    if rep.task:
        table = [f"task: {rep.task}", "", *table]
    js = rig.joystick
    age = math.inf if js.sample_time is None else rep.time - js.sample_time
    dog = "no input" if js.sample_time is None else ("STOP (stale)" if age > js.timeout else "live")
    ep, eo = rep.pose_error
    lines = [f"watchdog: {dog} (timeout {js.timeout * 1e3:.0f} ms, last sample {min(age, 999.0):.2f} s ago)",
             f"singularity: {rep.singularity}; safety: {rep.safety}; halt: {'HALTED' if rep.halted else 'off'}",
             f"resolver mode: {rep.mode}; sigma_min {rep.sigma_min:.4f}; active bounds {rep.active_bounds}",
             f"task error: {ep * 1e3:.2f} mm, {math.degrees(eo):.2f} deg; force {rep.force:.2f} N",
             f"operator rate: [{', '.join(f'{v:+.3f}' for v in rep.operator_rate)}]",
             f"plant time {rep.plant_time:.2f} s; steps {snap.steps}; skipped {snap.overruns}"]
    return "\n".join(table) + "\n\n" + "\n\n".join(lines)


__all__ = ["AXES", "SERIES", "StationPanel"]
