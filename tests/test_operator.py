"""The browser operator station (qprate.operator): its core without a browser, then the page in headless Chromium.

The core tests run the session on a fake clock (hand-over, validation, watchdog, shared
control). The browser tests serve the page on 127.0.0.1 at a free port and drive it with
Playwright through the system Chromium (``/usr/bin/chromium``, installed by
``.ci/system-deps.sh``; nothing is downloaded), software WebGL (SwiftShader).
"""

from __future__ import annotations

import argparse
import io
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest

from qprate.errors import InvalidParameterError, NonFiniteInputError, SettingRangeError, UnknownSourceError, UsageError
from qprate.operator import ControlArbiter, parse_relay, pose_deflection
from qprate.operator.controls import check_pose, check_rate_gains
from qprate.operator.rigs import ArmRig
from qprate.operator.session import OperatorSession

CHROMIUM = "/usr/bin/chromium"
GL_FLAGS = ["--use-angle=swiftshader", "--use-gl=angle", "--enable-unsafe-swiftshader", "--no-sandbox",
            "--ignore-gpu-blocklist"]


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def fake_session(kind: str = "scenario", name: str = "reach_panda") -> tuple[OperatorSession, FakeClock]:
    clock = FakeClock()
    session = OperatorSession(lambda: ArmRig(kind, name), clock=clock)
    return session, clock


def run(session: OperatorSession, clock: FakeClock, steps: int, each=None) -> None:
    for _ in range(steps):
        if each is not None:
            each()
        session.step()
        clock.t += session.dt


def mrf_position(session: OperatorSession) -> np.ndarray:
    return session.snapshot().frames[0].world_T_mrf[:3, 3].copy()


# ---------------------------------------------------------------------------- core: hand-over
def test_handover_explicit_request_grant_release_and_disconnect() -> None:
    arb = ControlArbiter()
    arb.connect(1)
    arb.connect(2)
    assert arb.request(1).holder == 1  # free: granted at once
    assert arb.request(2) is None and arb.holder == 1 and arb.pending == 2  # waits for the holder
    with pytest.raises(InvalidParameterError, match="does not hold control"):
        arb.grant(2)
    with pytest.raises(InvalidParameterError, match="does not hold control"):
        arb.require(2, "changing a gain")
    assert arb.deny(1) == 2 and arb.pending is None and arb.holder == 1
    arb.request(2)
    change = arb.grant(1)
    assert (change.previous, change.holder, arb.pending) == (1, 2, None)
    assert arb.release(2).holder is None and arb.holder is None
    arb.request(1)
    arb.request(2)
    assert arb.release(1).holder == 2  # a release hands control to the waiting station
    assert arb.disconnect(2).holder is None and arb.holder is None
    with pytest.raises(InvalidParameterError, match="not connected"):
        arb.request(2)
    with pytest.raises(InvalidParameterError, match="already connected"):
        arb.connect(1)


# ---------------------------------------------------------------------------- core: validation
def test_page_values_are_validated_with_named_errors() -> None:
    frame = parse_relay("q1;7;kg;0.5,-1,0,0,0,1")
    assert (frame.seq, frame.keys, frame.gamepad, frame.pointer) == (7, True, True, False)
    np.testing.assert_array_equal(frame.sample, [0.5, -1.0, 0.0, 0.0, 0.0, 1.0])
    for bad in ("q1;1;k;0,0,0", "q2;1;k;0,0,0,0,0,0", "q1;1;x;0,0,0,0,0,0", "q1;-1;k;0,0,0,0,0,0",
                "q1;1;k;a,0,0,0,0,0", 42, "q1;1;k;" + "0," * 100 + "0"):
        with pytest.raises(InvalidParameterError):
            parse_relay(bad)
    with pytest.raises(SettingRangeError, match=r"\[-1, 1\]"):
        parse_relay("q1;1;k;1.5,0,0,0,0,0")
    with pytest.raises(NonFiniteInputError):
        parse_relay("q1;1;k;nan,0,0,0,0,0")
    np.testing.assert_array_equal(check_rate_gains([0.25, 0, 0, 1.0, 0, 0]), [0.25, 0, 0, 1.0, 0, 0])
    with pytest.raises(SettingRangeError, match="K_HC linear"):
        check_rate_gains([0.3, 0, 0, 0, 0, 0])
    with pytest.raises(SettingRangeError, match="K_HC angular"):
        check_rate_gains([0, 0, 0, 0, 0, 1.5])
    with pytest.raises(SettingRangeError, match="within 3 m"):
        check_pose([4.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(SettingRangeError, match="unit quaternion"):
        check_pose([0.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0])
    # Pose-mode sample of a gizmo move: translation and World-axes rotation vector, in closed form.
    a = check_pose([0.1, 0.2, 0.3], [1.0, 0.0, 0.0, 0.0])
    half = 0.25  # a 0.5 rad turn about World z
    b = check_pose([0.15, 0.2, 0.25], [np.cos(half), 0.0, 0.0, np.sin(half)])
    np.testing.assert_allclose(pose_deflection(a, b), [0.05, 0.0, -0.05, 0.0, 0.0, 0.5], atol=1e-15)


def test_watcher_input_refused_and_session_values_checked() -> None:
    session, _clock = fake_session()
    session.connect(1)
    session.connect(2)
    session.request_control(1)
    before = session.rig.joystick.gains.copy()
    with pytest.raises(InvalidParameterError, match="does not hold control"):
        session.set_gain(2, "joystick", 0, 0.2)
    with pytest.raises(InvalidParameterError, match="does not hold control"):
        session.push_rate(2, [1, 0, 0, 0, 0, 0])
    with pytest.raises(SettingRangeError):
        session.set_gain(1, "joystick", 0, 0.9)
    with pytest.raises(UnknownSourceError, match="sources: position, joystick, gizmo"):
        session.set_enabled(1, "vision", True)
    with pytest.raises(InvalidParameterError, match="resolver mode"):
        session.set_mode(1, "fast")
    np.testing.assert_array_equal(session.rig.joystick.gains, before)
    assert session.rig.joystick.sample is None
    session.set_mode(1, "reference")
    assert type(session.rig.controller.resolver).__name__ == "ReferenceResolver"
    session.halt(2)  # an emergency stop from any station
    assert session.rig.safe.halted
    with pytest.raises(InvalidParameterError):
        session.reset_halt(2)
    session.reset_halt(1)
    assert not session.rig.safe.halted


# ---------------------------------------------------------------------------- core: watchdog, shared control
def test_watchdog_zeroes_a_silent_stick_on_the_session_clock() -> None:
    session, clock = fake_session()
    session.connect(1)
    session.request_control(1)
    js = session.rig.joystick
    session.push_rate(1, [1.0, 0, 0, 0, 0, 0])
    t_sample = clock.t
    run(session, clock, 60)  # 0.12 s < timeout 0.25 s: the slew limiter has reached the full rate
    rep = session.rig.report()
    assert rep.statuses["joystick"] == "ok"
    assert rep.operator_rate[0] == js.gains[0] * (1.0 - js.deadband[0])  # K_HC (|u| - d), exactly
    while clock.t - t_sample <= js.timeout:
        run(session, clock, 1)
    assert session.rig.report().statuses["joystick"] == "ok"  # the last step at t - t_sample <= timeout
    run(session, clock, 1)  # the first step past the timeout
    rep = session.rig.report()
    assert rep.statuses["joystick"] == "stale"
    np.testing.assert_array_equal(rep.operator_rate, np.zeros(6))
    # Disconnecting the holder zeroes the stick at once (no input at all).
    session.push_rate(1, [0, 1.0, 0, 0, 0, 0])
    run(session, clock, 5)
    assert session.rig.report().statuses["joystick"] == "ok"
    session.disconnect(1)
    run(session, clock, 1)
    assert session.rig.report().statuses["joystick"] == "no_input"
    assert session.arbiter.holder is None


def test_shared_control_operator_adds_then_autonomous_target_reached() -> None:
    session, clock = fake_session("task", "shared_control_panda")
    session.connect(1)
    session.request_control(1)
    target = session.snapshot().frames[0].world_T_target[:3, 3]
    z0 = mrf_position(session)[2]
    session.set_deflection(1, 2, 1.0)  # +z of the CRF (= World)
    run(session, clock, 400, each=lambda: session.deadman(1))  # 0.8 s of dead-man stream
    lifted = mrf_position(session)
    assert lifted[2] > z0 + 0.05  # the operator's deflection added to the position controller's rate
    run(session, clock, 3000)  # released: the stick goes stale, the autonomous target is reached
    rep = session.rig.report()
    assert rep.statuses["joystick"] == "stale"
    assert rep.pose_error[0] < 1e-3
    np.testing.assert_allclose(mrf_position(session), target, atol=1e-3)


def test_gizmo_pose_mode_drives_the_mrf_to_the_dragged_pose() -> None:
    session, clock = fake_session()
    session.connect(1)
    session.request_control(1)
    session.set_enabled(1, "position", False)
    mrf = session.snapshot().frames[0].world_T_mrf
    quat = [1.0, 0.0, 0.0, 0.0]
    import pinocchio as pin

    q = pin.Quaternion(mrf[:3, :3])
    quat = [q.w, q.x, q.y, q.z]
    start = mrf[:3, 3].copy()
    session.gizmo(1, "start", start, quat)
    goal = start + np.array([0.0, 0.05, 0.0])
    session.gizmo(1, "update", goal, quat)
    run(session, clock, 1500, each=lambda: session.relay(1, f"q1;{session.steps + 1};p;0,0,0,0,0,0"))
    np.testing.assert_allclose(mrf_position(session), goal, atol=2e-3)
    session.gizmo(1, "end", goal, quat)
    run(session, clock, 1)
    assert session.rig.report().statuses["gizmo"] == "no_input"


# ---------------------------------------------------------------------------- CLI
def test_cli_options_checked_and_short_run() -> None:
    from qprate.operator import cli

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    for argv, option in ((["--port", "0"], "--port"), (["--watchdog", "5"], "--watchdog"),
                         (["--duration", "-1"], "--duration")):
        with pytest.raises(UsageError) as info:
            cli.main(parser.parse_args(argv))
        assert info.value.option == option
    assert cli.main(parser.parse_args(["--port", str(free_port()), "--duration", "0.5"])) == 0


def test_import_qprate_does_not_import_viser() -> None:
    code = "import sys, qprate, qprate.operator, qprate.operator.session; print(int('viser' in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "0"


# ---------------------------------------------------------------------------- the page in a browser
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def station(tmp_path_factory) -> Iterator[tuple[object, object]]:
    from playwright.sync_api import sync_playwright

    from qprate.operator.page import OperatorPage
    from qprate.resources import scenario_file

    # reach_panda at 250 Hz: the plant, the page and two software-rendered browsers share two cores.
    text = scenario_file("reach_panda").read_text()
    assert "rate = 500.0" in text
    path = tmp_path_factory.mktemp("operator") / "reach_panda_250.toml"
    path.write_text(text.replace("rate = 500.0", "rate = 250.0").replace('name = "reach_panda"',
                                                                          'name = "reach_panda_250"'))
    session = OperatorSession(lambda: ArmRig("scenario", str(path)))
    page = OperatorPage(session, host="127.0.0.1", port=free_port(), frame_rate=15.0)
    page.start()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=GL_FLAGS)
        try:
            yield page, browser
        finally:
            browser.close()
            page.stop()


FAKE_PAD = ("window.__pad = {axes: [0.0, 0.0, 0.0, 0.0], buttons: []};"
            "Object.defineProperty(navigator, 'getGamepads', {value: () => [window.__pad]});")


def open_page(browser, page):
    context = browser.new_context(viewport={"width": 900, "height": 640})
    context.add_init_script(FAKE_PAD)  # a gamepad for the Gamepad API, at rest until a test moves its sticks
    tab = context.new_page()
    tab.goto(page.url)
    tab.get_by_role("button", name="Take control").wait_for(timeout=60_000)
    return tab


def wait_for(predicate, timeout: float = 10.0, what: str = "condition") -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def field(tab, label: str):
    return tab.locator(f"xpath=//label[normalize-space(.)='{label}']/ancestor::div[.//input[not(@type='hidden')]][1]"
                       "//input[not(@type='hidden')]").first


def set_number(tab, label: str, value: float) -> None:
    box = field(tab, label)
    box.fill(f"{value:g}")
    box.press("Enter")


def hold(tab, name: str, seconds: float) -> None:
    button = tab.get_by_role("button", name=name, exact=True)
    bb = button.bounding_box()
    tab.mouse.move(bb["x"] + bb["width"] / 2, bb["y"] + bb["height"] / 2)
    tab.mouse.down()
    time.sleep(seconds)
    tab.mouse.up()


def moved(session: OperatorSession, act, settle: float = 0.4) -> np.ndarray:
    """The MRF's displacement [m] while ``act()`` runs (after ``settle`` s for earlier motion to end)."""
    time.sleep(settle)
    p0 = mrf_position(session)
    act()
    return mrf_position(session) - p0


def stop_latency(session: OperatorSession, act) -> tuple[float, float]:
    """Run ``act()`` and wait for the stick to stop.

    Returns: session-clock seconds from its last sample to the first control step with zero
    operator rate, and wall seconds from ``act``'s start until that stop is seen.
    """
    before = session.last_stop
    t_act = time.monotonic()
    act()
    wait_for(lambda: session.last_stop is not before and session.last_stop != before, timeout=5.0,
             what="the operator stop")
    seen = time.monotonic() - t_act
    t_stop, t_sample = session.last_stop
    return t_stop - t_sample, seen


def test_browser_operator_page(station) -> None:
    """Page load, 3-D view, GUI controls, rate commands, halt, gamepad, hand-over, watchdog on close and on silence."""
    from PIL import Image

    page, browser = station
    session: OperatorSession = page.session
    js = session.rig.joystick
    tab = open_page(browser, page)
    wait_for(lambda: len(session.arbiter.stations) == 1, what="the browser's connection")
    me = session.arbiter.stations[0]
    # The 3-D view is drawn: its screenshot is not blank.
    time.sleep(1.0)
    shot = np.asarray(Image.open(io.BytesIO(tab.locator("canvas").first.screenshot())).convert("L"), dtype=float)
    variance = float(shot.var())
    print(f"\n3-D view screenshot {shot.shape[1]}x{shot.shape[0]} px, grey-level variance {variance:.1f}")
    assert variance > 100.0
    # Take control (free: granted at once); switch the position controller off.
    tab.get_by_role("button", name="Take control").click()
    wait_for(lambda: session.arbiter.holder == me, what="control")
    tab.get_by_label("source position").uncheck()
    wait_for(lambda: not session.rig.junction["position"].enabled, what="the position source off")
    # Gain slider K_HC x = 0.2 and stick x = 1: the dead-man moves the MRF along +x.
    set_number(tab, "K_HC x", 0.2)
    wait_for(lambda: js.gains[0] == 0.2, what="K_HC x = 0.2")
    set_number(tab, "stick x", 1.0)
    wait_for(lambda: session.deflection[0] == 1.0, what="stick x = 1")
    d = moved(session, lambda: hold(tab, "Hold to move (dead-man)", 0.8))
    print(f"dead-man 0.8 s, stick x = 1, K_HC x = 0.2: MRF moved {np.round(d * 1e3, 1)} mm")
    assert d[0] > 0.03 and abs(d[1]) < 0.2 * d[0] and abs(d[2]) < 0.2 * d[0]
    # K_HC x = 0: the same stick moves nothing along x.
    set_number(tab, "K_HC x", 0.0)
    wait_for(lambda: js.gains[0] == 0.0, what="K_HC x = 0")
    d = moved(session, lambda: hold(tab, "Hold to move (dead-man)", 0.5))
    assert abs(d[0]) < 1e-3
    # Keys through the device relay: q moves +z.
    tab.evaluate("() => document.activeElement && document.activeElement.blur()")  # keys act outside text fields

    def key_q() -> None:
        tab.keyboard.down("q")
        time.sleep(0.8)
        tab.keyboard.up("q")

    d = moved(session, key_q)
    print(f"key q 0.8 s: MRF moved {np.round(d * 1e3, 1)} mm")
    assert d[2] > 0.01 and abs(d[0]) < 0.2 * d[2] and abs(d[1]) < 0.2 * d[2]
    # Gamepad through the Gamepad API and the relay: left stick up moves +y.
    tab.evaluate("() => { window.__pad.axes = [0.0, -0.9, 0.0, 0.0]; }")
    d = moved(session, lambda: time.sleep(0.8), settle=0.3)
    tab.evaluate("() => { window.__pad.axes = [0.0, 0.0, 0.0, 0.0]; }")
    print(f"gamepad left stick up 0.8 s: MRF moved {np.round(d * 1e3, 1)} mm")
    assert d[1] > 0.01 and abs(d[0]) < 0.2 * d[1] and abs(d[2]) < 0.2 * d[1]
    # HALT: the dead-man no longer moves the arm; reset halt resumes.
    set_number(tab, "K_HC x", 0.2)
    wait_for(lambda: js.gains[0] == 0.2, what="K_HC x = 0.2")
    tab.get_by_role("button", name="HALT", exact=True).click()
    wait_for(lambda: session.rig.safe.halted, what="the halt latch")
    d = moved(session, lambda: hold(tab, "Hold to move (dead-man)", 0.5))
    assert np.linalg.norm(d) < 1e-3
    tab.get_by_role("button", name="Reset halt").click()
    wait_for(lambda: not session.rig.safe.halted, what="the halt released")
    # A second browser watches: a gain change is refused on its page; control needs the holder's grant.
    second = open_page(browser, page)
    wait_for(lambda: len(session.arbiter.stations) == 2, what="the second browser")
    other = next(s for s in session.arbiter.stations if s != me)
    set_number(second, "K_HC y", 0.05)
    second.get_by_text("refused:", exact=False).first.wait_for(timeout=20_000)
    assert js.gains[1] == 0.1 and session.arbiter.holder == me
    second.get_by_role("button", name="Take control").click()
    wait_for(lambda: session.arbiter.pending == other, what="the request")
    assert session.arbiter.holder == me
    tab.get_by_role("button", name="Grant control").click()
    wait_for(lambda: session.arbiter.holder == other, what="the hand-over")
    # The new holder streams a key; closing its page stops the stick within the watchdog timeout.
    second.evaluate("() => document.activeElement && document.activeElement.blur()")
    second.keyboard.down("w")
    wait_for(lambda: session.rig.report().statuses["joystick"] == "ok", what="the key stream")
    after_sample, after_close = stop_latency(session, second.context.close)
    print(f"closing the holder's page: stick zero {after_sample * 1e3:.0f} ms after its last sample "
          f"(seen {after_close * 1e3:.0f} ms after close(); watchdog timeout {js.timeout * 1e3:.0f} ms)")
    assert after_sample <= js.timeout + session.dt
    wait_for(lambda: session.arbiter.holder is None, what="control freed by the disconnect")
    # A page that stays connected but stops sending (its relay timer cleared): the watchdog stops the stick.
    tab.get_by_role("button", name="Take control").click()
    wait_for(lambda: session.arbiter.holder == me, what="control again")
    tab.evaluate("() => { window.__pad.axes = [0.9, 0.0, 0.0, 0.0]; }")
    wait_for(lambda: session.rig.report().statuses["joystick"] == "ok", what="the gamepad stream")
    after_sample, after_silence = stop_latency(
        session, lambda: tab.evaluate("() => { for (let i = 0; i < 100000; i++) { clearInterval(i); } }"))
    print(f"silent page: stick zero {after_sample * 1e3:.0f} ms after its last sample (seen "
          f"{after_silence * 1e3:.0f} ms after the relay stopped; watchdog timeout {js.timeout * 1e3:.0f} ms)")
    assert after_sample <= js.timeout + session.dt
    assert session.rig.report().statuses["joystick"] == "stale" and session.arbiter.holder == me
    tab.context.close()
