"""Two pandas holding a welded beam in the MuJoCo plant: load balancing, FMA, re-estimation.

The plant (:class:`qprate.multiarm.beam_scene.BeamScene`) is dual_panda with a 0.9 m, 2 kg
free beam welded to both tools at grasp time; the controller
(:class:`qprate.multiarm.plant_loop.BeamCellLoop`) sees only encoders and the two F/T
sensors. Each arm gets the shared MRF twist plus its own FMA correction. Figures are
printed (run with ``-s``).
"""

from __future__ import annotations

import functools
import logging

import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate.errors import InvalidParameterError
from qprate.multiarm import Cell, CoupledCellController
from qprate.multiarm.beam_scene import BEAM_MASS, PREFIXES, BeamScene, tool_ik
from qprate.multiarm.load_balance import payload_wrench
from qprate.multiarm.plant_loop import (
    BeamCellLoop,
    CalibrationError,
    ScriptedTwist,
    SharedMotion,
    hold,
    miscalibrated_arm,
    vertical_shares,
    weights_for_vertical_share,
)

#: Beam centre at grasp [m]; beam along World y, tools pointing down onto its top face.
BEAM_CENTRE = np.array([0.45, 0.0, 0.30])
POS_TOL, ANG_TOL = 1e-3, 1e-2
DT = 2e-3


@functools.cache
def grasp_configurations() -> tuple[np.ndarray, np.ndarray]:
    """Joint angles putting each tool tip on its grasp site, tool axis down (plant = nominal model)."""
    guesses = (np.array([-0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8]), np.array([0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8]))
    out = []
    for prefix, y, guess in zip(PREFIXES, (0.4, -0.4), guesses, strict=True):
        arm = qprate.load_arm("dual_panda", prefix)
        tip = pin.SE3(np.diag([1.0, -1.0, -1.0]), BEAM_CENTRE + np.array([0.0, y, 0.025]))
        out.append(tool_ik(arm, f"{prefix}tool_tip", tip, guess))
    return out[0], out[1]


@pytest.fixture(scope="module")
def scene() -> BeamScene:
    return BeamScene(pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, np.pi / 2), BEAM_CENTRE))


def make_loop(scene: BeamScene, steps: int, **kwargs: object) -> BeamCellLoop:
    loop = BeamCellLoop(scene, grasp_configurations(), steps=steps, position_tolerance=POS_TOL,
                        angle_tolerance=ANG_TOL, **kwargs)  # type: ignore[arg-type]
    loop.start()
    return loop


# ---------------------------------------------------------------------------- scene
def test_weld_grasp_has_no_jump_and_sensors_carry_the_beam(scene: BeamScene) -> None:
    loop = make_loop(scene, 250, fma=False)
    v0 = scene.weld_violation()
    log = loop.run(hold(loop.cell.world_T_mrf()), 250)
    v1 = scene.weld_violation()
    fz = log.force_world[-1, :, 2]
    print(f"weld violation at grasp {v0.position.max():.2e} m / {v0.angle.max():.2e} rad, "
          f"after 0.5 s {v1.position.max():.2e} m / {v1.angle.max():.2e} rad; "
          f"vertical forces on the beam {fz.round(3)} N (weight {BEAM_MASS * 9.81:.3f} N)")
    assert v0.position.max() < 1e-9 and v0.angle.max() < 1e-9
    assert v1.position.max() < 1e-4 and v1.angle.max() < 1e-3
    assert abs(fz.sum() - BEAM_MASS * 9.81) < 0.05 * BEAM_MASS * 9.81
    scene.release()
    assert not scene.grasped


# ---------------------------------------------------------------------------- (a) load balancing
@pytest.mark.parametrize("share", [0.5, 0.7])
def test_load_balancing_in_the_plant_settles_to_the_commanded_shares(scene: BeamScene, share: float) -> None:
    steps = 3000  # 6 s held still
    loop = make_loop(scene, steps)
    weights, s = weights_for_vertical_share(loop.payload_T_grasps, share, BEAM_MASS, loop.mrf_com)
    loop.set_weights(weights)
    predicted = vertical_shares(loop.balancer, payload_wrench(BEAM_MASS, loop.mrf_com), np.eye(3))  # type: ignore[arg-type]
    np.testing.assert_allclose(predicted, [share, 1.0 - share], atol=1e-9)
    log = loop.run(hold(loop.cell.world_T_mrf()), steps)
    window = slice(steps - 250, steps)  # the last 0.5 s
    f_mrf, f_des = log.f_mrf[window].mean(axis=0), log.f_des[window].mean(axis=0)
    fz = log.force_world[window, :, 2].mean(axis=0)
    measured = fz / fz.sum()
    force_err = np.linalg.norm(f_mrf[:, :3] - f_des[:, :3], axis=1) / np.linalg.norm(f_des[:, :3], axis=1)
    moment_err = np.linalg.norm(f_mrf[:, 3:] - f_des[:, 3:], axis=1) / np.linalg.norm(f_des[:, 3:], axis=1)
    share_err = np.abs(measured - predicted) / predicted
    print(f"\nshare {share:.0%}: relative weight s = {s:.4f}; commanded F_DES (MRF) {f_des.round(3).tolist()}")
    print(f"  measured F_MRF {f_mrf.round(3).tolist()}")
    print(f"  vertical shares (plant) {measured.round(4)} vs {predicted.round(4)}: rel. error {share_err.round(4)}; "
          f"force error {force_err.round(4)}, moment error {moment_err.round(4)} (relative)")
    assert np.all(share_err < 0.05)
    assert np.all(force_err < 0.05)
    assert np.all(moment_err < 0.05)


# ---------------------------------------------------------------------------- (b) calibration
def moved_run(scene: BeamScene, fma: bool) -> tuple[BeamCellLoop, np.ndarray]:
    """0.5 s hold, 4 s motion (0.3 m up, 30 deg about the beam axis), 1 s hold; miscalibrated model."""
    cal = CalibrationError(
        base_offsets=np.array([[0.0, 0.0, 0.0], [0.003, 0.0, 0.004]]),  # 5 mm, right base
        joint_offsets=np.deg2rad(0.5) * np.array([[0, 1, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 1, 0]]),
    )
    arms = [qprate.load_arm("dual_panda", "left_"), miscalibrated_arm("right_", cal.base_offsets[1])]
    steps = 2750
    loop = make_loop(scene, steps, arms=arms, calibration=cal, fma=fma)
    start = loop.cell.world_T_mrf()
    lift = np.array([0.0, 0.0, 0.3])  # 0.3 m up; rotation -30 deg about World y (the beam's axis)
    goal = pin.SE3(pin.rpy.rpyToMatrix(0.0, -np.pi / 6, 0.0) @ start.rotation, start.translation + lift)
    motion = SharedMotion(start, goal, 0.5, 4.0)
    log = loop.run(motion, steps)
    return loop, log.squeeze[250:steps].copy()  # from the start of the motion


def test_fma_keeps_the_squeeze_bounded_under_calibration_error(scene: BeamScene) -> None:
    loop_on, sq_on = moved_run(scene, fma=True)
    moved = np.linalg.norm(loop_on.log.beam_pos[-1] - loop_on.log.beam_pos[0])
    loop_off, sq_off = moved_run(scene, fma=False)
    peak_on, peak_off = np.abs(sq_on).max(), np.abs(sq_off).max()
    print(f"\nbeam moved {moved:.3f} m; peak squeeze with FMA {peak_on:.3f} N, without {peak_off:.3f} N "
          f"(final {sq_on[-1]:.3f} / {sq_off[-1]:.3f} N); re-estimations {len(loop_on.cell.events)} / "
          f"{len(loop_off.cell.events)}")
    assert moved > 0.29
    assert peak_on < 1.0
    assert peak_off > 2.0 * peak_on
    assert abs(sq_off[-1]) > 2.0 * np.abs(sq_on[-500:]).max()


# ---------------------------------------------------------------------------- (c) long joint motion
def divergence_run(scene: BeamScene, steps: int) -> None:
    loop = make_loop(scene, steps, auto_reestimate=False)
    twist = ScriptedTwist(amplitudes=[0.05, 0.0, 0.1, 0.0, -0.25, 0.0], periods=[6.0, 1.0, 10.0, 1.0, 8.0, 1.0])
    log = loop.run(twist, steps)
    div = log.view("divergence")
    t = log.view("time")
    slope_p, _ = np.polyfit(t, div[:, 0], 1)
    slope_a, _ = np.polyfit(t, div[:, 1], 1)
    rise_p, rise_a = slope_p * (t[-1] - t[0]), slope_a * (t[-1] - t[0])
    travel = np.ptp(log.view("beam_pos"), axis=0)
    print(f"\n{steps} steps ({t[-1] - t[0]:.1f} s), beam travel {travel.round(3)} m: max divergence "
          f"{div[:, 0].max() * 1e3:.3f} mm / {div[:, 1].max():.2e} rad; fitted rise {rise_p * 1e3:+.4f} mm / "
          f"{rise_a:+.2e} rad over the run; peak |squeeze| {np.abs(log.view('squeeze')).max():.3f} N")
    assert div[:, 0].max() < POS_TOL and div[:, 1].max() < ANG_TOL
    assert rise_p < 0.1 * POS_TOL and rise_a < 0.1 * ANG_TOL
    assert not loop.cell.events


def test_joint_motion_keeps_the_grasp_consistent_short(scene: BeamScene) -> None:
    divergence_run(scene, 2500)


@pytest.mark.slow
def test_joint_motion_keeps_the_grasp_consistent_10000_steps(scene: BeamScene) -> None:
    divergence_run(scene, 10_000)


# ---------------------------------------------------------------------------- (d) re-estimation
def test_injected_mrf_error_triggers_a_logged_reestimation(scene: BeamScene,
                                                           caplog: pytest.LogCaptureFixture) -> None:
    loop = make_loop(scene, 600)
    cmd = hold(loop.cell.world_T_mrf())
    loop.run(cmd, 200)
    assert not loop.cell.events and not loop.log.view("reestimated").any()
    error = pin.SE3(np.eye(3), np.array([0.0, 0.0, 2.5e-3]))  # 2.5 mm > 1 mm tolerance
    with caplog.at_level(logging.INFO, logger="qprate.multiarm"):
        loop.inject_mrf_error(1, error)
        loop.run(cmd, 400)
    flags = np.flatnonzero(loop.log.view("reestimated"))
    rec = loop.cell.events[0]
    print(f"\nre-estimations at steps {flags.tolist()}: divergence {rec.before.position * 1e3:.3f} mm -> "
          f"{rec.after.position * 1e3:.2e} mm; log: {caplog.messages[:1]}")
    assert flags.size == 1 and flags[0] == 200
    assert rec.before.position > POS_TOL and rec.after.position < 1e-9
    assert any("re-estimated" in m for m in caplog.messages)
    div = loop.log.view("divergence")
    assert div[-1, 0] < POS_TOL


# ---------------------------------------------------------------------------- (e) any cell controller
def test_loop_refuses_unknown_controller_settings_before_building_anything() -> None:
    q0 = (np.zeros(7), np.zeros(7))
    for kwargs, match in (({"method": "stacked"}, "method"), ({"fma_combine": "sum"}, "fma_combine"),
                          ({"controller_factory": 3}, "controller_factory"),
                          ({"method": "coupled", "resolver": "reference"}, "QPResolver")):
        with pytest.raises(InvalidParameterError, match=match):
            BeamCellLoop(None, q0, **kwargs)  # type: ignore[arg-type]


def test_loop_drives_the_coupled_controller_with_the_mean_fma_correction(scene: BeamScene) -> None:
    """method="coupled": one QP over both arms; its equalities keep the arms' MRF twists equal."""
    loop = make_loop(scene, 100, method="coupled")
    assert loop.controller.method == "coupled"
    log = loop.run(hold(loop.cell.world_T_mrf()), 100)
    assert np.nanmax(log.view("twist_mismatch")) <= 1e-9
    assert scene.weld_violation().position.max() < 1e-4


def test_loop_takes_a_controller_factory(scene: BeamScene) -> None:
    built = []

    def factory(cell: Cell, dt: float, q0: list[np.ndarray]) -> CoupledCellController:
        built.append((dt, [q.copy() for q in q0]))
        return CoupledCellController(cell, dt, q0)

    loop = make_loop(scene, 20, controller_factory=factory, fma_combine="mean")
    assert len(built) == 1 and built[0][0] == loop.dt and loop.controller.cell is loop.cell
    loop.run(hold(loop.cell.world_T_mrf()), 20)
    assert loop.log.count == 20

    def wrong(cell: Cell, dt: float, q0: list[np.ndarray]) -> object:
        return object()

    with pytest.raises(InvalidParameterError, match="CellController"):
        make_loop(scene, 5, controller_factory=wrong)
