"""The vision controller: fiducial scene, marker PnP, lost targets, bad images, and the closed visual loop.

Frames: World (inertial); L = the lens frame (OpenCV convention, MuJoCo site and Pinocchio
frame ``camera``); T = the marker frame (``cv2.aruco`` convention, site
``fiducial/marker``); V = the lens pose of the stored image; MRF = the tool tip. Units:
[m], [rad] (figures printed in mm and deg), [px], [s].

Images are rendered at 640 x 480 px: at 0.3 m the 0.08 m marker is then about 110 px wide
(at 320 x 240 the rotation error of a single-marker PnP reaches about 2 deg). In the closed
loop the controller runs at the plant's 500 Hz and a new image is rendered and processed
every ``VISION_EVERY`` = 10 control steps (50 Hz); between images the source holds the
last measurement, so the commanded MRF twist (MRF axes) is held.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate.errors import InputShapeError, InvalidParameterError, NonFiniteInputError, QprateError
from qprate.resolvers import QPResolver, ReferenceResolver
from qprate.sim import Camera, CameraIntrinsics, Plant, SceneItem
from qprate.sources.position import PositionSource
from qprate.sources.vision import (
    STATUS_NO_REFERENCE,
    GroundTruthTargetPose,
    MarkerDetector,
    TargetNotFoundError,
    VisionSource,
)

ROOT = Path(__file__).resolve().parents[1]
Q_REF = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])  # Panda: camera looking down
WIDTH, HEIGHT = 640, 480
MARKER = 0.08  # [m]
FACING = np.diag([1.0, -1.0, -1.0])  # L_R_T of a marker facing the lens, upright in the image
#: L_T_T of the reference view: 0.30 m in front of the lens, tilted (about 28 deg) so PnP is well conditioned.
REF_VIEW = pin.SE3(FACING @ pin.exp3(np.array([0.25, -0.15, 0.4])), np.array([0.0, 0.0, 0.30]))
VISION_EVERY = 10  # control steps per image
PNP_POS_TOL = 3e-3  # [m]
PNP_ANGLE_TOL = np.deg2rad(0.5)  # [rad]
POS_TOL = 2e-3  # [m]
ANGLE_TOL = np.deg2rad(0.5)  # [rad]


def _angle(rot: np.ndarray) -> float:
    return float(np.linalg.norm(pin.log3(rot)))


def _scene_plant(world_T_target: pin.SE3) -> Plant:
    item = SceneItem("fiducial", tuple(world_T_target.translation.tolist()),
                     tuple(pin.rpy.matrixToRpy(world_T_target.rotation).tolist()))
    return Plant.from_shipped("panda", [item])


def _demo_setup() -> tuple[qprate.Arm, Plant]:
    """The Panda with the fiducial placed so that the lens sees it as REF_VIEW at Q_REF."""
    arm = qprate.load_arm("panda")
    arm.set_mrf("tool_tip")
    arm.update(Q_REF)
    plant = _scene_plant(arm.frame_pose("camera") * REF_VIEW)
    plant.reset(Q_REF, arm)
    return arm, plant


def _lens_ik(arm: qprate.Arm, q0: np.ndarray, world_T_goal: pin.SE3) -> np.ndarray:
    """Joint angles putting the arm's ``camera`` frame at ``world_T_goal`` (Gauss-Newton on log6)."""
    q, fid = q0.copy(), arm.frame_id("camera")
    for _ in range(50):
        arm.update(q)
        err = pin.log6(arm.frame_pose("camera").actInv(world_T_goal)).vector
        if np.linalg.norm(err) < 1e-12:
            break
        jac = pin.computeFrameJacobian(arm.model, arm.data, q, fid, pin.LOCAL)
        q = q + np.linalg.lstsq(jac, err, rcond=None)[0]
    assert np.linalg.norm(err) < 1e-9
    return arm.check_within_limits(q)


# ---------------------------------------------------------------------- scene and texture
def test_texture_file_is_what_the_generator_writes() -> None:
    spec = importlib.util.spec_from_file_location("make_textures", ROOT / "models" / "make_textures.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    image = module.marker_image()
    assert image.shape == (360, 360) and image.dtype == np.uint8
    stale = "qprate/data/models/textures is stale: run models/make_textures.py"
    assert module.OUT.read_bytes() == module._png(image), stale
    # The black square spans 0.08 m of the 0.12 m face: 240 of 360 px, centred.
    dark = np.flatnonzero((image < 128).any(axis=0))
    assert (dark.min(), dark.max()) == (60, 299)


def test_marker_frame_is_the_scene_item_frame() -> None:
    world_T_item = pin.SE3(pin.exp3(np.array([0.3, -0.2, 1.0])), np.array([0.5, 0.1, 0.2]))
    plant = _scene_plant(world_T_item)
    np.testing.assert_allclose(plant.site_pose("fiducial/marker"), world_T_item.homogeneous, atol=1e-12)


# ---------------------------------------------------------------------- PnP from images
CAMERA_VIEWS = [  # L_T_T at which the marker is imaged
    REF_VIEW,
    pin.SE3(FACING, np.array([0.0, 0.0, 0.30])),
    pin.SE3(FACING @ pin.exp3(np.array([0.3, 0.2, 0.5])), np.array([0.05, -0.03, 0.35])),
    pin.SE3(FACING @ pin.exp3(np.array([-0.2, 0.35, -0.8])), np.array([-0.02, 0.04, 0.25])),
    pin.SE3(FACING @ pin.exp3(np.array([0.15, -0.1, 2.5])), np.array([0.03, 0.0, 0.32])),
]


@pytest.mark.parametrize("view", range(len(CAMERA_VIEWS)))
def test_pnp_pose_from_rendered_image_matches_ground_truth(view: int) -> None:
    arm = qprate.load_arm("panda")
    arm.update(Q_REF)
    plant = _scene_plant(arm.frame_pose("camera") * CAMERA_VIEWS[view])
    plant.reset(Q_REF, arm)
    truth = GroundTruthTargetPose(plant).read()
    np.testing.assert_allclose(truth.homogeneous, CAMERA_VIEWS[view].homogeneous, atol=1e-9)
    detector = MarkerDetector(MARKER)
    with Camera(plant, width=WIDTH, height=HEIGHT) as camera:
        image = camera.render()
        found = detector.estimate(image, camera.intrinsics)
        assert found is not None, "the marker is not detected"
        expected_px = camera.intrinsics.project(np.array([truth.act(p) for p in detector.object_points]))
    err = truth.actInv(found.lens_T_target)
    pos_err, ang_err = float(np.linalg.norm(err.translation)), _angle(err.rotation)
    corner_err = float(np.abs(found.corners - expected_px).max())
    print(f"view {view} at {np.linalg.norm(truth.translation):.3f} m: PnP error {pos_err * 1e3:.3f} mm, "
          f"{np.rad2deg(ang_err):.3f} deg; corners {corner_err:.3f} px from the projected model, "
          f"reprojection RMS {found.reprojection_error:.3f} px")
    assert corner_err < 0.5
    assert pos_err < PNP_POS_TOL
    assert ang_err < PNP_ANGLE_TOL


# ---------------------------------------------------------------------- statuses, lost target, bad images
def test_lost_target_contributes_zero_with_status_no_target() -> None:
    arm, plant = _demo_setup()
    source = VisionSource(2.0)
    arm.update(Q_REF)
    assert source.contribution(arm, t=0.0).status == STATUS_NO_REFERENCE
    with Camera(plant, width=WIDTH, height=HEIGHT) as camera:
        source.intrinsics = camera.intrinsics
        reference = camera.render()
        source.set_reference(reference)
        assert source.contribution(arm, t=0.0).status == "no_input"
        assert source.set_image(reference, t=0.0)
        out = source.contribution(arm, t=0.0)
        assert out.status == "ok" and out.valid and out.coords == "mrf"
        assert np.linalg.norm(out.rate) < 1e-9  # at the reference pose: same image, zero error
        # Turn the arm away: the marker leaves the field of view.
        q_away = Q_REF.copy()
        q_away[0] += 1.0
        plant.reset(q_away, arm)
        image = camera.render()
        with pytest.raises(TargetNotFoundError):
            source.set_reference(image)
        assert not source.set_image(image, t=0.02)
        arm.update(q_away)
        out = source.contribution(arm, t=0.02)
        print(f"marker out of view: status {out.status!r}, rate {out.rate.tolist()}, lost {source.lost_images}")
        assert out.status == "no_target" and not out.valid
        assert np.array_equal(out.rate, np.zeros(6))
        assert source.target_lost and source.lost_images == 1 and source.last_detection is None
        assert np.array_equal(source.rate(arm), np.zeros(6))
        # Back in view: contributes again; then the measurement ages past the timeout.
        plant.reset(Q_REF, arm)
        assert source.set_image(camera.render(), t=0.04)
        arm.update(Q_REF)
        assert source.contribution(arm, t=0.05).status == "ok"
        assert source.contribution(arm, t=0.04 + 0.25).status == "stale"
        source.disable()
        assert source.contribution(arm, t=0.05).status == "disabled"


@pytest.mark.parametrize(
    ("image", "error"),
    [
        (np.zeros((HEIGHT, WIDTH), dtype=np.uint8), InputShapeError),
        (np.zeros((HEIGHT, WIDTH, 4), dtype=np.uint8), InputShapeError),
        (np.zeros((0, WIDTH, 3), dtype=np.uint8), InputShapeError),
        (np.zeros((HEIGHT // 2, WIDTH // 2, 3), dtype=np.uint8), InputShapeError),  # not the intrinsics' size
        (np.zeros((HEIGHT, WIDTH, 3)), InputShapeError),  # float: must be uint8
        (np.full((HEIGHT, WIDTH, 3), np.nan), NonFiniteInputError),
        ([[0, 0, 0]], InputShapeError),
    ],
    ids=["gray", "rgba", "empty", "wrong_size", "float", "nan", "list"],
)
def test_malformed_images_raise_named_errors_and_change_nothing(image: object, error: type[Exception]) -> None:
    arm = qprate.load_arm("panda")
    arm.update(Q_REF)
    intrinsics = CameraIntrinsics.from_fovy(60.0, WIDTH, HEIGHT)
    source = VisionSource(2.0, intrinsics=intrinsics)
    source.set_reference_pose(REF_VIEW)
    source.set_pose(REF_VIEW, t=0.0)
    with pytest.raises(error) as info:
        source.set_image(image, t=0.0)  # type: ignore[arg-type]
    assert isinstance(info.value, QprateError)
    print(f"{type(info.value).__name__}: {info.value}")
    with pytest.raises(error):
        source.set_reference(image)  # type: ignore[arg-type]
    assert source.contribution(arm, t=0.0).status == "ok" and source.lost_images == 0
    assert np.allclose(source.reference.homogeneous, REF_VIEW.homogeneous)  # type: ignore[union-attr]


def test_missing_intrinsics_and_bad_parameters_raise() -> None:
    source = VisionSource(1.0)
    with pytest.raises(InvalidParameterError, match="intrinsics"):
        source.set_image(np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8), t=0.0)
    with pytest.raises(InvalidParameterError):
        VisionSource(-1.0)
    with pytest.raises(InvalidParameterError):
        VisionSource(1.0, timeout=0.0)
    with pytest.raises(InvalidParameterError):
        MarkerDetector(0.0)
    with pytest.raises(InvalidParameterError):
        MarkerDetector(MARKER, marker_id=50)
    with pytest.raises(InputShapeError):
        source.set_pose(np.eye(3), t=0.0)
    with pytest.raises(InvalidParameterError):
        source.error(REF_VIEW)


# ---------------------------------------------------------------------- error and Eq. 1, from ground truth
def test_error_is_the_position_error_and_moves_the_lens_as_commanded(rng: np.random.Generator) -> None:
    """Lens as MRF, V as DES, Target as CRF; then Eq. 1 to the tool tip moves the lens by K_V e."""
    gains = np.array([1.0, 2.0, 3.0, 0.5, 1.5, 2.5])
    for _ in range(5):
        arm = qprate.load_arm("panda")
        q = Q_REF + rng.uniform(-0.3, 0.3, arm.nv)
        arm.update(q)
        world_T_lens = arm.frame_pose("camera")
        world_T_target = world_T_lens * pin.SE3(FACING @ pin.exp3(rng.uniform(-0.4, 0.4, 3)),
                                                rng.uniform([-0.05, -0.05, 0.25], [0.05, 0.05, 0.35]))
        view_T_target = REF_VIEW * pin.SE3(pin.exp3(rng.uniform(-0.2, 0.2, 3)), rng.uniform(-0.05, 0.05, 3))
        lens_T_target = world_T_lens.actInv(world_T_target)
        source = VisionSource(gains)
        source.set_reference_pose(view_T_target)
        source.set_pose(lens_T_target, t=0.0)
        # The position controller's error with MRF = lens, CRF = target, DES = V.
        arm.set_crf(world_T_target)
        arm.set_mrf("camera")
        arm.update(q)
        expected = PositionSource(view_T_target.inverse()).error(arm)
        np.testing.assert_allclose(source.error(), expected, atol=1e-12)
        # Eq. 1 with the tool tip as MRF: the lens origin moves with K_V e (T axes).
        arm.set_mrf("tool_tip")
        arm.update(q)
        out = source.contribution(arm, t=0.0)
        assert out.coords == "mrf" and out.status == "ok"
        wrist = arm.mrf_twist_to_wrist(out.rate, coords_in="mrf", coords_out="world")
        qdot = np.linalg.lstsq(arm.jacobian("world"), wrist, rcond=None)[0]
        lens_twist = arm.jacobian("world", frame="camera") @ qdot
        world_R_T = world_T_target.rotation
        commanded = np.concatenate([world_R_T @ (gains * expected)[:3], world_R_T @ (gains * expected)[3:]])
        np.testing.assert_allclose(lens_twist, commanded, atol=1e-9)
        # A lens given as Wrist_T_L gives the same contribution.
        by_pose = VisionSource(gains, lens=arm.world_T_wrist.actInv(world_T_lens))
        by_pose.set_reference_pose(view_T_target)
        by_pose.set_pose(lens_T_target, t=0.0)
        np.testing.assert_allclose(by_pose.contribution(arm, t=0.0).rate, out.rate, atol=1e-12)


# ---------------------------------------------------------------------- the closed visual loop
@pytest.mark.parametrize("mode", ["qp", "reference"])
def test_visual_servo_returns_to_the_stored_view(mode: str) -> None:
    arm, plant = _demo_setup()
    wall = time.perf_counter()
    with Camera(plant, width=WIDTH, height=HEIGHT) as camera:
        source = VisionSource(2.0, intrinsics=camera.intrinsics, max_linear=0.2, max_angular=1.0)
        source.set_reference(camera.render())
        world_T_capture = pin.SE3(camera.world_T_lens())  # ground truth, for measuring only
        # Start: the lens offset by 10 cm and 10 deg in its own frame at capture.
        axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
        offset = pin.SE3(pin.exp3(np.deg2rad(10.0) * axis), np.array([-0.06, 0.04, -0.07]))
        q0 = _lens_ik(arm, Q_REF, world_T_capture * offset)
        plant.reset(q0, arm)
        start = world_T_capture.actInv(pin.SE3(camera.world_T_lens()))
        assert 0.099 < np.linalg.norm(start.translation) < 0.101
        assert abs(np.rad2deg(_angle(start.rotation)) - 10.0) < 0.01
        resolver = QPResolver() if mode == "qp" else ReferenceResolver()
        controller = qprate.RateController(arm, resolver, plant.control_period, q0)
        statuses: set[str] = set()
        hold, t_conv, max_steps = 0, None, round(8.0 / plant.control_period)
        for k in range(max_steps):
            t = plant.time
            if k % VISION_EVERY == 0:
                source.set_image(camera.render(), t=t)
            q_meas = plant.read_joints(arm)
            arm.update(q_meas)
            out = source.contribution(arm, t=t)
            statuses.add(out.status)
            step = controller.step(out.rate, out.coords, q_measured=q_meas)
            plant.command(step.q_cmd, arm)
            plant.step()
            err = world_T_capture.actInv(pin.SE3(camera.world_T_lens()))
            pos_err, ang_err = float(np.linalg.norm(err.translation)), _angle(err.rotation)
            if pos_err < POS_TOL and ang_err < ANGLE_TOL:
                t_conv = plant.time if hold == 0 else t_conv
                hold += 1
                if hold * plant.control_period >= 1.0:
                    break
            else:
                hold = 0
    wall = time.perf_counter() - wall
    assert t_conv is not None, (f"not converged in {max_steps} steps: "
                                f"{pos_err * 1e3:.2f} mm {np.rad2deg(ang_err):.2f} deg")
    print(f"{mode}: start {np.linalg.norm(start.translation) * 1e3:.1f} mm {np.rad2deg(_angle(start.rotation)):.2f} "
          f"deg; within {POS_TOL * 1e3:.0f} mm / {np.rad2deg(ANGLE_TOL):.1f} deg from t = {t_conv:.3f} s "
          f"(held 1 s); final at "
          f"t = {plant.time:.3f} s: {pos_err * 1e3:.3f} mm {np.rad2deg(ang_err):.3f} deg; "
          f"{source.lost_images} images without the marker; wall {wall:.1f} s")
    assert statuses == {"ok"} and source.lost_images == 0
    assert pos_err < POS_TOL
    assert ang_err < ANGLE_TOL


def test_ground_truth_pose_loop_converges_without_images() -> None:
    """The control law alone: the same start, measured by GroundTruthTargetPose at every step (no rendering)."""
    arm, plant = _demo_setup()
    truth = GroundTruthTargetPose(plant)
    source = VisionSource(2.0, max_linear=0.2, max_angular=1.0)
    source.set_reference_pose(truth.read())
    world_T_capture = truth.world_T_lens()
    offset = pin.SE3(pin.exp3(np.deg2rad(10.0) * np.array([0.0, 0.6, 0.8])), np.array([0.06, -0.05, 0.06]))
    q0 = _lens_ik(arm, Q_REF, world_T_capture * offset)
    plant.reset(q0, arm)
    controller = qprate.RateController(arm, QPResolver(), plant.control_period, q0)
    for _ in range(round(4.0 / plant.control_period)):
        source.set_pose(truth.read(), t=plant.time)
        q_meas = plant.read_joints(arm)
        arm.update(q_meas)
        out = source.contribution(arm, t=plant.time)
        assert out.status == "ok"
        plant.command(controller.step(out.rate, out.coords, q_measured=q_meas).q_cmd, arm)
        plant.step()
    err = world_T_capture.actInv(truth.world_T_lens())
    print(f"ground-truth loop after 4 s: {np.linalg.norm(err.translation) * 1e3:.4f} mm "
          f"{np.rad2deg(_angle(err.rotation)):.4f} deg")
    assert np.linalg.norm(err.translation) < 0.25 * POS_TOL
    assert _angle(err.rotation) < 0.25 * ANGLE_TOL
