"""The browser operator station (qprate.operator): its core without a browser, then the page in headless Chromium.

The core tests run the session on a fake clock (hand-over, validation, watchdog, shared
control, the session's records, the dual-arm beam cell). The browser tests (marked
``browser``; ``python -m pytest -m browser tests/test_operator.py``, kept out of the parallel
run) serve the page on 127.0.0.1 at a free port and drive it with Playwright through the
system Chromium (``/usr/bin/chromium``, installed by ``.ci/system-deps.sh``; nothing is
downloaded), software WebGL (SwiftShader). They check what the page did from the session's
own records (:mod:`qprate.operator.records`): the samples it received and when, the
operator's rate and the safety layer's factor of every control step, and the MRF's motion,
waiting on conditions (with timeouts) rather than for fixed times.
"""

from __future__ import annotations

import argparse
import io
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from qprate.errors import InvalidParameterError, NonFiniteInputError, SettingRangeError, UnknownSourceError, UsageError
from qprate.operator import ControlArbiter, parse_relay, pose_deflection
from qprate.operator.controls import check_pose, check_rate_gains
from qprate.operator.records import INPUT_KINDS, live_time
from qprate.operator.rigs import ArmRig
from qprate.operator.session import OperatorSession
from qprate.tasks.cell_script import load_beam_task

#: Phases of the shipped beam task (the cell rig's progress reads "phase k/N").
N_PHASES = len(load_beam_task(None).phases)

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
    assert session.rig.halted
    with pytest.raises(InvalidParameterError):
        session.reset_halt(2)
    session.reset_halt(1)
    assert not session.rig.halted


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


# ---------------------------------------------------------------------------- core: the session's records
def test_live_time_closed_form() -> None:
    # Stretches: [0, 0.1] and [0.1, 0.2] (next sample), the zero sample left out, [1.0, 1.1] (t_end).
    times = np.array([0.0, 0.1, 0.2, 1.0])
    samples = np.array([[1.0, 0, 0, 0, 0, 0], [0, 0, -0.5, 0, 0, 0], [0.0] * 6, [0, 1.0, 0, 0, 0, 0]])
    assert live_time(times, samples, 0.25, t_end=1.1) == pytest.approx(0.3, rel=1e-12)
    # The watchdog cuts a lone sample at the timeout; a deflection inside the dead band is not live.
    assert live_time(times[3:], samples[3:], 0.25) == 0.25
    assert live_time(times[:1], 0.04 * samples[:1], 0.25, deadband=0.05) == 0.0
    assert live_time(np.zeros(0), np.zeros((0, 6)), 0.25) == 0.0


def test_session_records_every_sample_and_step() -> None:
    session, clock = fake_session()
    session.connect(1)
    session.connect(2)
    session.request_control(1)
    session.push_rate(1, [0.5, 0, 0, 0, 0, 0])
    t_push = clock.t
    with pytest.raises(InvalidParameterError):
        session.push_rate(2, [1.0, 0, 0, 0, 0, 0])  # a watcher's sample is refused before it is recorded
    rates, scales, mrfs, times = [], [], [], []
    for k in range(40):
        if k == 10:
            assert session.relay(1, "q1;5;k;0,0,1,0,0,0")
            assert not session.relay(1, "q1;4;k;0,0,-1,0,0,0")  # older than the newest: dropped, recorded unused
        arm = session.rig.arm
        arm.update(session.rig.plant.read_joints(arm))
        mrfs.append(arm.world_T_mrf.translation.copy())  # the MRF at the step's encoders
        times.append(clock.t)
        session.step()
        rates.append(session.rig.operator_rate)
        scales.append(session.rig.safety_scale)
        clock.t += session.dt
    inputs = session.input_table()
    assert [INPUT_KINDS[k] for k in inputs.kind] == ["stick", "relay", "relay"]
    np.testing.assert_array_equal(inputs.time, [t_push, times[10], times[10]])
    np.testing.assert_array_equal(inputs.used, [True, True, False])
    np.testing.assert_array_equal(inputs.sample[1], [0, 0, 1, 0, 0, 0])
    t_used, s_used = inputs.samples(("relay",))
    np.testing.assert_array_equal(t_used, [times[10]])
    np.testing.assert_array_equal(s_used, [[0, 0, 1, 0, 0, 0]])
    steps = session.step_table()
    np.testing.assert_array_equal(steps.time, times)
    np.testing.assert_array_equal(steps.lag, np.zeros(40))  # the fake clock stands still within a step
    np.testing.assert_array_equal(steps.rate, rates)
    np.testing.assert_array_equal(steps.scale, scales)
    np.testing.assert_array_equal(steps.mrf, mrfs)
    # The first stick sample moves x, the relay line z from step 10 on (rate mode, CRF axes).
    assert np.all(steps.rate[1:10, 0] > 0) and np.all(steps.rate[:10, 2] == 0) and np.all(steps.rate[11:, 2] > 0)
    np.testing.assert_array_equal(steps.travel(session.dt), np.sum(rates, axis=0) * session.dt)
    np.testing.assert_array_equal(steps.travel(session.dt, times[10], times[20], scaled=True),
                                  np.sum(np.array(rates[10:21]) * np.array(scales[10:21])[:, None], axis=0)
                                  * session.dt)


# ---------------------------------------------------------------------------- core: the beam cell
def cell_session() -> tuple[OperatorSession, FakeClock]:
    from qprate.operator.cell_rig import CellRig

    clock = FakeClock()
    session = OperatorSession(lambda: CellRig("beam_insertion"), clock=clock)
    session.connect(1)
    session.request_control(1)
    return session, clock


def cell_threads() -> int:
    return sum(t.name == "qprate-operator-cell" for t in threading.enumerate())


def test_cell_operator_twist_adds_to_the_shared_command_and_halt_holds_both_arms() -> None:
    from qprate.tasks.cell_script import load_beam_task

    alone, c_alone = cell_session()  # the same task without the operator: what the phases alone do
    shared, c_shared = cell_session()
    try:
        rig = shared.rig
        assert load_beam_task().phases[0].joystick is not None and rig.task_script.phases[0].joystick is None
        snap = shared.snapshot()
        assert len(snap.frames) == 2 and [a.name for a in snap.report.arms] == ["left", "right"]
        assert snap.report.task == f"phase 1/{N_PHASES} 'approach' (position) running"
        assert snap.report.enabled == {"task": True, "joystick": True, "gizmo": True}
        k_p = rig.task_script.phases[0].gains[2]
        # 0.4 s of the operator's +z stick during the approach, then 0.6 s released.
        shared.set_deflection(1, 2, 1.0)
        run(alone, c_alone, 100)
        run(shared, c_shared, 100, each=lambda: shared.deadman(1))
        run(alone, c_alone, 150)
        run(shared, c_shared, 150)
        a, b = alone.step_table(), shared.step_table()
        assert np.all(a.rate == 0) and np.all(b.rate[:, [0, 1, 3, 4, 5]] == 0) and b.rate[:, 2].max() > 0
        # The shared MRF's deviation follows the phase's pose feedback: dD/dt = s v - K_P D (Euler, per step).
        v = b.rate[:, 2] * b.scale
        pred = np.zeros(v.size)
        for k in range(1, v.size):
            pred[k] = pred[k - 1] + shared.dt * (v[k - 1] - k_p * pred[k - 1])
        dev = b.mrf - a.mrf
        print(f"\ncell: operator +z 0.4 s: shared MRF {dev[99, 2] * 1e3:.1f} mm above the phases' own path "
              f"(pose feedback predicts {pred[99] * 1e3:.1f} mm), {dev[-1, 2] * 1e3:.1f} mm 0.6 s after release")
        assert pred[99] > 0.02
        np.testing.assert_allclose(dev[50:, 2], pred[50:], atol=2.5e-3)
        np.testing.assert_allclose(dev[:, :2], 0.0, atol=1.5e-3)
        version = shared.version
        shared.set_mode(1, "qp")  # the running mode: nothing happens
        assert shared.version == version and shared.rig.loop is rig.loop
        # HALT holds both arms at their angles whatever the operator sends; reset resumes.
        shared.halt(1)
        run(shared, c_shared, 1)
        held = [q.copy() for q in rig.loop.controller.q_cmd]
        start = c_shared.t
        run(shared, c_shared, 100, each=lambda: shared.deadman(1))
        assert rig.halted and np.all(shared.step_table().scale[shared.step_table().time >= start] == 0.0)
        for q, q0 in zip(rig.loop.controller.q_cmd, held, strict=True):
            np.testing.assert_array_equal(q, q0)
        shared.reset_halt(1)
        run(shared, c_shared, 50, each=lambda: shared.deadman(1))
        assert not rig.halted
        assert max(np.abs(q - q0).max() for q, q0 in zip(rig.loop.controller.q_cmd, held, strict=True)) > 1e-3
        # Let go: the approach phase still reaches its goal and the next phase starts.
        for _ in range(1000):
            if not shared.rig.report().task.startswith(f"phase 1/{N_PHASES}"):
                break
            run(shared, c_shared, 5)
        assert shared.rig.report().task.startswith(f"phase 2/{N_PHASES} 'vision_ends'")  # not "phases ended: FAILED"
    finally:
        alone.close()
        shared.close()
    assert cell_threads() == 0


def test_cell_mode_change_restarts_the_task_in_that_mode() -> None:
    """The beam cell's resolver mode is chosen on the page: the task starts again in the new mode."""
    session, clock = cell_session()
    try:
        rig = session.rig
        run(session, clock, 50)
        old_plant, old_loop, version = rig.plant, rig.loop, session.version
        assert rig.mode == "qp" and rig.loop.controller.resolver.mode == "qp"
        with pytest.raises(InvalidParameterError, match="resolver mode"):
            session.set_mode(1, "fast")
        assert rig.plant is old_plant and session.version == version  # nothing changed
        session.connect(2)
        with pytest.raises(InvalidParameterError, match="does not hold control"):
            session.set_mode(2, "reference")  # a watcher
        session.set_mode(1, "reference")
        assert session.rig is rig and rig.mode == "reference" and rig.task_script.resolver == "reference"
        assert rig.plant is not old_plant and rig.loop is not old_loop and session.version == version + 1
        assert rig.loop.controller.resolver.mode == "reference"
        assert rig.plant.time == 0.0 and rig.report().task.startswith(f"phase 1/{N_PHASES}")  # from the task's start
        run(session, clock, 50)
        assert rig.plant.time > 0.0 and cell_threads() == 1  # the old task thread ended
    finally:
        session.close()
    assert cell_threads() == 0


# ---------------------------------------------------------------------------- CLI
def test_cli_options_checked_and_short_runs() -> None:
    from qprate.operator import cli

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    for argv, option in ((["--port", "0"], "--port"), (["--watchdog", "5"], "--watchdog"),
                         (["--duration", "-1"], "--duration")):
        with pytest.raises(UsageError) as info:
            cli.main(parser.parse_args(argv))
        assert info.value.option == option
    assert cli.main(parser.parse_args(["--port", str(free_port()), "--duration", "0.5"])) == 0
    assert cli.main(parser.parse_args(["--task", "beam_insertion", "--port", str(free_port()),
                                       "--duration", "0.5"])) == 0
    assert cell_threads() == 0


def test_import_qprate_does_not_import_viser() -> None:
    code = "import sys, qprate, qprate.operator, qprate.operator.session; print(int('viser' in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "0"


# ---------------------------------------------------------------------------- the page in a browser
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


#: The stations' operator watchdog [s]: long enough for a loaded 2-core machine, where the
#: software-rendered browsers' 50 ms input streams arrive late and in bursts.
WATCHDOG = 0.5
FAKE_PAD = ("window.__pad = {axes: [0.0, 0.0, 0.0, 0.0], buttons: []};"
            "Object.defineProperty(navigator, 'getGamepads', {value: () => [window.__pad]});")


@dataclass
class Station:
    """A served page, the browser tab that holds control and the tabs opened so far."""

    page: Any
    session: OperatorSession
    tab: Any
    me: int
    contexts: list[Any]


@dataclass(frozen=True)
class Motion:
    """What one rate command did, from the session's records (``t0``..``t1`` on the session clock)."""

    live: float  # s the input's newest sample was deflected and fresh
    samples: np.ndarray  # (n, 6) the used samples
    rate: np.ndarray  # (m, 6) the operator's rate of every step
    travel: np.ndarray  # (6,) sum of the rates times dt
    passed: np.ndarray  # (6,) the same scaled by the safety layer's factor of each step
    moved: np.ndarray  # (3,) the MRF's displacement


@pytest.fixture(scope="module")
def chromium() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=GL_FLAGS)
        try:
            yield browser
        finally:
            browser.close()


def open_page(browser: Any, station: Station | Any, contexts: list[Any] | None = None, *,
              size: tuple[int, int] = (900, 640)) -> Any:
    page = station.page if isinstance(station, Station) else station
    context = browser.new_context(viewport={"width": size[0], "height": size[1]})
    (station.contexts if isinstance(station, Station) else contexts).append(context)
    context.add_init_script(FAKE_PAD)  # a gamepad for the Gamepad API, at rest until a test moves its sticks
    tab = context.new_page()
    tab.goto(page.url)
    tab.get_by_role("button", name="Take control").wait_for(timeout=60_000)
    return tab


def serve(browser: Any, factory: Callable[[], Any], setup: Callable[[OperatorSession], None] = lambda s: None
          ) -> Iterator[Station]:
    """A page on 127.0.0.1 at a free port with one tab holding control; everything is stopped afterwards."""
    from qprate.operator.page import OperatorPage

    session = OperatorSession(factory)
    try:
        setup(session)
        # The view redrawn 5 times a second and the panels twice: software-rendered browsers share the two cores.
        page = OperatorPage(session, host="127.0.0.1", port=free_port(), frame_rate=5.0, plot_rate=2.0)
    except BaseException:
        session.close()
        raise
    contexts: list[Any] = []
    try:
        page.start()
        tab = open_page(browser, page, contexts)
        wait_for(lambda: len(session.arbiter.stations) == 1, what="the browser's connection")
        me = session.arbiter.stations[0]
        tab.get_by_role("button", name="Take control").click()
        wait_for(lambda: session.arbiter.holder == me, what="control")
        yield Station(page, session, tab, me, contexts)
    finally:
        for context in contexts:
            try:
                context.close()
            except Exception:  # already closed by a test
                pass
        page.stop()


def wait_for(predicate: Callable[[], Any], timeout: float = 20.0, what: str = "condition") -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def field(tab: Any, label: str) -> Any:
    return tab.locator(f"xpath=//label[normalize-space(.)='{label}']/ancestor::div[.//input[not(@type='hidden')]][1]"
                       "//input[not(@type='hidden')]").first


def set_number(tab: Any, label: str, value: float) -> None:
    """Type ``value`` into a slider's number box as a user does, key by key (the page sees each partial number)."""
    box = field(tab, label)
    box.click()
    box.press("Control+a")
    box.press_sequentially(f"{value:g}")
    box.press("Enter")
    box.blur()


def blur(tab: Any) -> None:
    tab.evaluate("() => document.activeElement && document.activeElement.blur()")  # keys act outside text fields


def screenshot_variance(tab: Any) -> float:
    from PIL import Image

    png = tab.locator("canvas").first.screenshot()
    return float(np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float).var())


def live(session: OperatorSession, kinds: tuple[str, ...], t0: float) -> float:
    times, samples = session.input_table(t0).samples(kinds, t0)
    return live_time(times, samples, WATCHDOG, t_end=session.clock(), deadband=session.rig.joystick.deadband[0])


def settle(session: OperatorSession, span: float = 0.3, tol: float = 3e-4) -> None:
    """Wait until the MRF has moved less than ``tol`` [m] and the operator's rate was zero over ``span`` [s]."""

    def still() -> bool:
        now = session.clock()
        steps = session.step_table(now - span - 0.05)
        m = steps.window(now - span)
        if m.sum() < 10 or steps.time[0] > now - span:
            return False
        return bool(np.ptp(steps.mrf[m], axis=0).max() < tol and not np.any(steps.rate[m]))

    wait_for(still, what="the MRF at rest")


def rate_command(session: OperatorSession, start: Callable[[], Any], stop: Callable[[], Any], kinds: tuple[str, ...],
                 min_live: float) -> Motion:
    """Start an input, keep it until the session has received ``min_live`` s of it, stop it; what it did.

    The window ends once the operator's rate has been zero for longer than the watchdog and the
    MRF is at rest again, so it holds the whole motion the input caused.
    """
    settle(session)
    t0 = session.clock()
    start()
    try:
        wait_for(lambda: live(session, kinds, t0) >= min_live, what=f"{min_live:g} s of {'/'.join(kinds)} input")
    finally:
        stop()
    settle(session, span=WATCHDOG + 0.1 if "deadman" in kinds else 0.3)  # the dead-man's last sample stands
    t1 = session.clock()
    times, samples = session.input_table(t0).samples(kinds, t0, t1)
    steps = session.step_table(t0)
    m = steps.window(t0, t1)
    dt = session.dt
    return Motion(live_time(times, samples, WATCHDOG, t_end=t1, deadband=session.rig.joystick.deadband[0]),
                  samples, steps.rate[m], steps.travel(dt, t0, t1), steps.travel(dt, t0, t1, scaled=True),
                  steps.mrf[m][-1] - steps.mrf[m][0])


def halted_command(session: OperatorSession, start: Callable[[], Any], stop: Callable[[], Any],
                   kinds: tuple[str, ...]) -> tuple[Motion, list[np.ndarray], list[np.ndarray]]:
    """A rate command while halted: what it did, and every arm's commanded angles before and after it."""
    def held_step() -> bool:
        scale = session.step_table(session.clock() - 2.0).scale  # the real-time thread may run late
        return scale.size > 0 and scale[-1] == 0.0

    wait_for(held_step, what="a held step")
    with session.lock:
        held = session.rig.commanded()
    m = rate_command(session, start, stop, kinds, 0.3)
    with session.lock:
        after = session.rig.commanded()
    return m, held, after


def check_motion(m: Motion, axis: int, rate: float, what: str, rel: float = 0.1, atol: float = 2e-3) -> None:
    """The command moved the MRF along ``axis`` only, at the steady rate ``rate`` [m/s], by what was passed on."""
    off = [a for a in range(3) if a != axis]
    print(f"{what}: input live {m.live:.2f} s ({len(m.samples)} samples), commanded "
          f"{m.travel[axis] * 1e3:.1f} mm, passed on by the safety layer {m.passed[axis] * 1e3:.1f} mm, "
          f"MRF moved {np.round(m.moved * 1e3, 1)} mm")
    assert np.all(m.rate[:, [a for a in range(6) if a != axis]] == 0.0)  # the rate has the commanded axis only
    np.testing.assert_allclose(m.rate[:, axis].max() if rate > 0 else m.rate[:, axis].min(), rate, rtol=1e-12)
    assert np.sign(m.passed[axis]) == np.sign(rate) and abs(m.passed[axis]) > 0.01
    assert abs(m.moved[axis] - m.passed[axis]) <= rel * abs(m.passed[axis]) + atol
    assert np.all(np.abs(m.moved[off]) <= 0.5 * rel * abs(m.passed[axis]) + atol)


def hold_button(tab: Any, name: str) -> tuple[Callable[[], None], Callable[[], None]]:
    button = tab.get_by_role("button", name=name, exact=True)

    def down() -> None:
        button.scroll_into_view_if_needed()
        bb = button.bounding_box()
        tab.mouse.move(bb["x"] + bb["width"] / 2, bb["y"] + bb["height"] / 2)
        tab.mouse.down()

    return down, tab.mouse.up


def keys(tab: Any, key: str) -> tuple[Callable[[], None], Callable[[], None]]:
    return (lambda: tab.keyboard.down(key)), (lambda: tab.keyboard.up(key))


def first_step_after(session: OperatorSession, t: float) -> float:
    steps = session.step_table(t)
    return float(steps.time[steps.time > t][0])


# ---------------------------------------------------------------------------- one arm
@pytest.fixture(scope="class")
def arm_station(chromium: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Station]:
    from qprate.resources import scenario_file

    # reach_panda at 250 Hz: the plant, the page and two software-rendered browsers share two cores.
    text = scenario_file("reach_panda").read_text()
    assert "rate = 500.0" in text
    path = tmp_path_factory.mktemp("operator") / "reach_panda_250.toml"
    path.write_text(text.replace("rate = 500.0", "rate = 250.0").replace('name = "reach_panda"',
                                                                          'name = "reach_panda_250"'))
    yield from serve(chromium, lambda: ArmRig("scenario", str(path), timeout=WATCHDOG))


@pytest.fixture(scope="class")
def watcher(chromium: Any, arm_station: Station) -> Iterator[tuple[Any, int]]:
    """A second browser on the arm's page (a smaller window: it needs the panel, hardly the view) and its id."""
    s = arm_station.session
    known = set(s.arbiter.stations)
    tab = open_page(chromium, arm_station, size=(700, 480))
    wait_for(lambda: len(set(s.arbiter.stations) - known) == 1, what="the second browser")
    yield tab, next(iter(set(s.arbiter.stations) - known))


def take_control(st: Station) -> None:
    """The main tab holds control (given back to it through the session when another station has it)."""
    s = st.session
    if s.arbiter.holder != st.me:
        if s.arbiter.holder is not None:
            s.release(s.arbiter.holder)
        s.request_control(st.me)


def fresh(st: Station) -> None:
    """The task restarted (the arm at its start), the main tab holding control, the position source off (GUI)."""
    from playwright.sync_api import expect

    s = st.session
    take_control(st)
    s.restart(st.me)
    box = st.tab.get_by_label("source position")
    expect(box).to_be_checked(timeout=20_000)  # the panel follows the restarted task
    box.uncheck()
    wait_for(lambda: not s.snapshot().report.enabled["position"], what="the position source off")


@pytest.mark.browser
class TestArmPage:
    """One arm (reach_panda at 250 Hz) on the page, one focused check per test."""

    def test_page_loads_and_draws_the_plant(self, arm_station: Station) -> None:
        st = arm_station
        assert st.page.server.get_host() == "127.0.0.1" and st.page.url.startswith("http://127.0.0.1:")
        st.tab.get_by_text("watchdog:", exact=False).first.wait_for(timeout=20_000)
        wait_for(lambda: screenshot_variance(st.tab) > 100.0, what="a drawn 3-D view")
        variance = screenshot_variance(st.tab)
        print(f"\n3-D view screenshot 900x640 px, grey-level variance {variance:.1f}")
        assert variance > 100.0

    def test_source_switch_and_gain_slider_change_state_and_motion(self, arm_station: Station) -> None:
        from playwright.sync_api import expect

        st, s = arm_station, arm_station.session
        take_control(st)
        s.restart(st.me)
        e0 = s.snapshot().report.pose_error[0]  # the arm at its start
        box = st.tab.get_by_label("source position")
        expect(box).to_be_checked(timeout=20_000)
        wait_for(lambda: s.snapshot().report.pose_error[0] < e0 - 0.02, what="the position source moving the arm")
        box.uncheck()  # the position source off: the arm stops where it is
        wait_for(lambda: not s.snapshot().report.enabled["position"], what="the position source off")
        settle(s)
        js = s.rig.joystick
        set_number(st.tab, "K_HC x", 0.2)
        wait_for(lambda: js.gains[0] == 0.2, what="K_HC x = 0.2")
        set_number(st.tab, "stick x", 0.5)
        wait_for(lambda: s.deflection[0] == 0.5, what="stick x = 0.5")
        m = rate_command(s, *hold_button(st.tab, "Hold to move (dead-man)"), ("deadman",), 0.3)
        np.testing.assert_array_equal(m.samples, np.tile([0.5, 0, 0, 0, 0, 0], (len(m.samples), 1)))
        check_motion(m, 0, 0.2 * (0.5 - js.deadband[0]), "dead-man, stick x = 0.5, K_HC x = 0.2")
        set_number(st.tab, "K_HC x", 0.0)  # the same stick with K_HC x = 0 moves nothing
        wait_for(lambda: js.gains[0] == 0.0, what="K_HC x = 0")
        m = rate_command(s, *hold_button(st.tab, "Hold to move (dead-man)"), ("deadman",), 0.3)
        assert m.live >= 0.3 and np.all(m.rate == 0.0) and np.all(np.abs(m.moved) < 5e-4)

    def test_keys_move_the_mrf_in_the_commanded_direction(self, arm_station: Station) -> None:
        st = arm_station
        fresh(st)
        blur(st.tab)
        js = st.session.rig.joystick
        m = rate_command(st.session, *keys(st.tab, "q"), ("relay",), 0.5)
        assert np.all(m.samples[np.any(m.samples != 0, axis=1)] == [0, 0, 1, 0, 0, 0])
        check_motion(m, 2, js.gains[2] * (1.0 - js.deadband[2]), "key q (+z)")

    def test_gamepad_moves_the_mrf_in_the_commanded_direction(self, arm_station: Station) -> None:
        st = arm_station
        fresh(st)
        js = st.session.rig.joystick
        m = rate_command(st.session, lambda: st.tab.evaluate("() => { window.__pad.axes = [0.0, -0.9, 0.0, 0.0]; }"),
                         lambda: st.tab.evaluate("() => { window.__pad.axes = [0.0, 0.0, 0.0, 0.0]; }"),
                         ("relay",), 0.5)
        assert np.all(m.samples[np.any(m.samples != 0, axis=1)] == [0, 0.9, 0, 0, 0, 0])
        check_motion(m, 1, js.gains[1] * (0.9 - js.deadband[1]), "gamepad left stick up (+y)")

    def test_halt_holds_the_arm_and_reset_resumes(self, arm_station: Station) -> None:
        st, s = arm_station, arm_station.session
        fresh(st)
        set_number(st.tab, "stick x", 1.0)
        wait_for(lambda: s.deflection[0] == 1.0, what="stick x = 1")
        settle(s)
        st.tab.get_by_role("button", name="HALT", exact=True).click()
        wait_for(lambda: s.snapshot().report.halted, what="the halt latch")
        m, held, after = halted_command(s, *hold_button(st.tab, "Hold to move (dead-man)"), ("deadman",))
        print(f"halted: dead-man live {m.live:.2f} s, commanded {m.travel[0] * 1e3:.1f} mm, passed on "
              f"{m.passed[0] * 1e3:.1f} mm, MRF moved {np.round(m.moved * 1e3, 2)} mm")
        # Nothing of the command passed the latch; the servos hold the angles the halt took (the MRF
        # moves only by their settling under gravity, well under a millimetre or two).
        assert m.travel[0] > 0.01 and np.all(m.passed == 0.0)
        np.testing.assert_array_equal(after[0], held[0])
        assert np.all(np.abs(m.moved) < 2e-3) and np.linalg.norm(m.moved) < 0.05 * m.travel[0]
        st.tab.get_by_role("button", name="Reset halt").click()
        wait_for(lambda: not s.snapshot().report.halted, what="the halt released")
        js = s.rig.joystick
        m = rate_command(s, *hold_button(st.tab, "Hold to move (dead-man)"), ("deadman",), 0.3)
        check_motion(m, 0, js.gains[0] * (1.0 - js.deadband[0]), "after reset halt: dead-man, stick x = 1")

    def test_second_browser_watches_until_the_holder_grants_control(self, arm_station: Station,
                                                                     watcher: tuple[Any, int]) -> None:
        st, s = arm_station, arm_station.session
        second, other = watcher
        take_control(st)
        k_y = s.rig.joystick.gains[1]
        box = field(second, "K_HC y")  # a watcher's change is refused, with the message on its page
        box.fill("0.05")
        box.press("Enter")
        second.get_by_text("refused:", exact=False).first.wait_for(timeout=20_000)
        assert s.rig.joystick.gains[1] == k_y and s.arbiter.holder == st.me
        second.get_by_role("button", name="Take control").click()
        wait_for(lambda: s.arbiter.pending == other, what="the request")
        assert s.arbiter.holder == st.me  # a request is not control
        st.tab.get_by_role("button", name="Grant control").click()
        wait_for(lambda: s.arbiter.holder == other, what="the hand-over")
        second.get_by_text("You hold control.").wait_for(timeout=20_000)
        set_number(second, "K_HC y", 0.15)  # now it holds control: accepted
        wait_for(lambda: s.rig.joystick.gains[1] == 0.15, what="K_HC y = 0.15 from the new holder")
        second.get_by_role("button", name="Release control").click()
        wait_for(lambda: s.arbiter.holder is None, what="control released")

    def test_closing_the_holders_page_stops_the_stick_in_time(self, arm_station: Station,
                                                             watcher: tuple[Any, int]) -> None:
        st, s = arm_station, arm_station.session
        second, other = watcher
        fresh(st)
        s.release(st.me)
        second.get_by_role("button", name="Take control").click()
        wait_for(lambda: s.arbiter.holder == other, what="control taken by the second browser")
        blur(second)
        t0 = s.clock()
        second.keyboard.down("w")
        wait_for(lambda: live(s, ("relay",), t0) >= 0.2, what="the key stream")
        t_close = s.clock()
        second.context.close()
        wait_for(lambda: s.arbiter.holder is None and s.snapshot().report.statuses["joystick"] == "no_input",
                 what="the disconnect")
        wall = s.clock() - t_close
        t_stop, t_sample = s.last_stop
        assert t_sample == s.input_table(t0).samples(("relay",))[0][-1]  # the stop after the page's last sample
        print(f"closing the holder's page: stick zero at the step {(t_stop - t_sample) * 1e3:.0f} ms after its last "
              f"sample (disconnect seen {wall * 1e3:.0f} ms after close(); watchdog {WATCHDOG * 1e3:.0f} ms)")
        # Stopped by the disconnect, or at the latest by the watchdog at its first step past the timeout.
        assert t_stop <= t_sample + WATCHDOG or t_stop == first_step_after(s, t_sample + WATCHDOG)

    def test_silent_page_stops_the_stick_at_the_watchdog_timeout(self, arm_station: Station) -> None:
        st, s = arm_station, arm_station.session
        fresh(st)
        t0 = s.clock()
        st.tab.evaluate("() => { window.__pad.axes = [0.9, 0.0, 0.0, 0.0]; }")
        wait_for(lambda: live(s, ("relay",), t0) >= 0.2, what="the gamepad stream")
        t_silent = s.clock()
        st.tab.evaluate("() => { for (let i = 0; i < 100000; i++) { clearInterval(i); } }")  # the page goes silent
        wait_for(lambda: s.snapshot().report.statuses["joystick"] == "stale", what="the watchdog stop")
        wall = s.clock() - t_silent
        t_stop, t_sample = s.last_stop
        assert t_sample == s.input_table(t0).samples(("relay",))[0][-1]  # the stop after the page's last sample
        print(f"silent page: stick zero at the step {(t_stop - t_sample) * 1e3:.0f} ms after its last sample (stale "
              f"seen {wall * 1e3:.0f} ms after the relay stopped; watchdog {WATCHDOG * 1e3:.0f} ms, control period "
              f"{s.dt * 1e3:.0f} ms)")
        # The watchdog stopped it, at exactly the first control step more than the timeout after the sample.
        assert t_stop == first_step_after(s, t_sample + WATCHDOG)
        assert s.arbiter.holder == st.me and not np.any(s.snapshot().report.operator_rate)


# ---------------------------------------------------------------------------- the dual-arm beam cell
@pytest.fixture(scope="class")
def cell_station(chromium: Any) -> Iterator[Station]:
    from qprate.operator.cell_rig import CellRig

    # The phases' own command off from the start: the operator alone moves the shared MRF (the
    # approach phase then times out and the cell holds; the MRF stays at the beam's top face).
    yield from serve(chromium, lambda: CellRig("beam_insertion", timeout=WATCHDOG),
                     setup=lambda s: s.rig.set_enabled("task", False))


@pytest.mark.browser
class TestCellPage:
    """The dual-arm beam cell (``--task beam_insertion``) on the page."""

    def test_cell_two_arms_rate_command_moves_the_shared_mrf_and_halt_holds_both(self, cell_station: Station) -> None:
        from playwright.sync_api import expect

        st, s = cell_station, cell_station.session
        snap = s.snapshot()
        assert len(snap.frames) == 2 and [a.name for a in snap.report.arms] == ["left", "right"]
        for arm in ("left", "right"):  # a status row per arm
            expect(st.tab.locator("td", has_text=arm).first).to_be_visible(timeout=20_000)
        expect(st.tab.get_by_label("source task")).not_to_be_checked()
        blur(st.tab)
        js = s.rig.joystick
        m = rate_command(s, *keys(st.tab, "q"), ("relay",), 0.5)
        check_motion(m, 2, js.gains[2] * (1.0 - js.deadband[2]), "cell: key q (+z of the shared MRF)",
                     rel=0.15, atol=3e-3)
        settle(s)
        st.tab.get_by_role("button", name="HALT", exact=True).click()
        wait_for(lambda: s.snapshot().report.halted, what="the cell's halt latch")
        blur(st.tab)
        m, held, after = halted_command(s, *keys(st.tab, "q"), ("relay",))
        print(f"cell halted: key q live {m.live:.2f} s, commanded {m.travel[2] * 1e3:.1f} mm, passed on "
              f"{m.passed[2] * 1e3:.1f} mm, shared MRF moved {np.round(m.moved * 1e3, 2)} mm")
        assert m.travel[2] > 0.01 and np.all(m.passed == 0.0)
        assert len(held) == 2
        for q, q0 in zip(after, held, strict=True):  # both arms held at the angles the halt took
            np.testing.assert_array_equal(q, q0)
        assert np.all(np.abs(m.moved) < 2e-3) and np.linalg.norm(m.moved) < 0.05 * m.travel[2]
        st.tab.get_by_role("button", name="Reset halt").click()
        wait_for(lambda: not s.snapshot().report.halted, what="the halt released")
        wait_for(lambda: screenshot_variance(st.tab) > 100.0, what="a drawn 3-D view")  # drawn by now, as a rule
        print(f"cell: 3-D view screenshot grey-level variance {screenshot_variance(st.tab):.1f}")
