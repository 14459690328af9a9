"""The beam's own markers and the relative visual servo of the beam insertion: beam ends to nodes, robust to the grasp.

Frames: World; the beam frame B (``beam/beam``); the node markers T (sites
``beam_nodes/marker_a`` / ``_b``) and the beam's markers M (sites ``beam/marker_end_a`` /
``_b``), both in the ``cv2.aruco`` convention; the MRF at a beam end (site ``beam/end_a`` /
``_b``, the beam's axes). Units: [m], [rad] (printed in mm and deg), [px], [s].

A grasp calibration error ``B_T_B'`` puts the plant's beam at ``start * B_T_B'`` in the hands
while the controller's model assumes ``start``. The wrist cameras see each node's marker and
the beam's marker near that end in one image (640 x 480 px at about 0.15-0.2 m): the pose of
the beam end relative to the node's marker is measured there, against the same pose in the
stored image, so the servo moves the beam end, not the camera, to where the stored image had
it. Figures of the shipped geometry (rendered by MuJoCo's offscreen renderer): each marker's
PnP orientation is good to about 0.15 deg (the corners are found to about 0.2 px), the
relative pose to about 0.5 mm and 0.2 deg.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from qprate.errors import InputShapeError, InvalidParameterError, TargetNotFoundError, TaskScriptError
from qprate.models import load_arm
from qprate.multiarm import beam_insertion as bi
from qprate.multiarm.beam_scene import PREFIXES, BeamScene
from qprate.resources import models_dir
from qprate.sim import Camera, CameraIntrinsics
from qprate.sources.marker import MarkerDetector
from qprate.sources.relative_vision import RelativeVisionSource
from qprate.tasks import BeamInsertion, load_beam_task
from qprate.tasks.cell_script import PhaseSpec, parse_beam_task
from qprate.tasks.cell_vision import BEAM_MARKER_IDS, BEAM_MARKER_LENGTH, BEAM_MARKERS, ends_source, vision_source
from qprate.toml_loader import read_toml

WIDTH, HEIGHT = 640, 480
#: Tolerances of the measured relative pose against the plant's truth.
REL_POS_TOL = 1e-3  # [m]
REL_ANGLE_TOL = np.deg2rad(0.2)  # [rad]
#: A grasp calibration error of the campaign's size: 5 mm along the beam's -y (World +x at the
#: nodes, across the sockets) and 0.5 deg about its z: the ends move 8.9 mm and 1.1 mm across.
GRASP_ERROR = pin.SE3(pin.exp3(np.deg2rad(0.5) * np.array([0.0, 0.0, 1.0])), np.array([0.0, -0.005, 0.0]))
#: Largest lateral offset of a beam end from its socket's axis after the vision phases [m].
LATERAL_TOL = 1.5e-3


def _angle(rot: np.ndarray) -> float:
    return float(np.linalg.norm(pin.log3(rot)))


def _site(scene: BeamScene, name: str) -> pin.SE3:
    d, s = scene.plant.data, scene.plant.site_id(name)
    return pin.SE3(d.site_xmat[s].reshape(3, 3).copy(), d.site_xpos[s].copy())


def _pose(scene: BeamScene, world_T_beam: pin.SE3, grasp_error: pin.SE3) -> None:
    """Both tools on their grasps of a beam at ``world_T_beam`` (the model's), the plant's beam at ``* grasp_error``."""
    plant = scene.plant
    full = plant.home()
    for p, q in zip(PREFIXES, bi.grasp_configurations(world_T_beam), strict=True):
        full[plant.joint_index(p)] = q
    plant.reset(full)
    scene.place_beam(world_T_beam * grasp_error)


@pytest.fixture(scope="module")
def cell() -> Iterator[tuple[BeamScene, list[Camera]]]:
    scene = bi.build_scene()
    cams = [Camera(scene.plant, p, width=WIDTH, height=HEIGHT) for p in PREFIXES]
    yield scene, cams
    for c in cams:
        c.close()


def _source(i: int, **kw: object) -> RelativeVisionSource:
    end = bi.MRF_POINTS[("end_a", "end_b")[i]]
    mid = BEAM_MARKER_IDS[i]
    return RelativeVisionSource(2.0, target=MarkerDetector(bi.MARKER_LENGTH, marker_id=bi.MARKER_IDS[i]),
                                marker=MarkerDetector(BEAM_MARKER_LENGTH, marker_id=mid),
                                marker_T_mrf=BEAM_MARKERS[mid].actInv(end), **kw)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- the beam's markers
def test_beam_markers_are_the_sites_and_tabs_of_the_beam_model(cell: tuple[BeamScene, list[Camera]]) -> None:
    scene, _ = cell
    m = scene.plant.model
    beam = scene.beam_pose()
    for label, mid in zip(bi.NODE_LABELS, BEAM_MARKER_IDS, strict=True):
        site = beam.actInv(_site(scene, f"beam/marker_end_{label}"))
        err = BEAM_MARKERS[mid].actInv(site)
        assert np.linalg.norm(err.translation) < 1e-9 and _angle(err.rotation) < 1e-8, label
        # The tab: its top face is the marker face, 4/3 of the black square wide, textured with the id.
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"beam/tab_{label}")
        np.testing.assert_allclose(m.geom_size[g], [2 / 3 * BEAM_MARKER_LENGTH, 2 / 3 * BEAM_MARKER_LENGTH, 0.002])
        geom = pin.SE3(pin.Quaternion(*m.geom_quat[g]).matrix(), m.geom_pos[g].copy())
        face = BEAM_MARKERS[mid].actInv(geom * pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.002])))
        assert np.linalg.norm(face.translation) < 2e-7 and _angle(face.rotation) < 1e-8, label
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0  # visual only
        tex = m.mat_texid[m.geom_matid[g]][mujoco.mjtTextureRole.mjTEXROLE_RGB]
        assert m.tex(int(tex)).name == f"beam/aruco_end_{label}"
        assert (models_dir() / "textures" / f"aruco_4x4_50_id{mid}.png").is_file()
    b = scene.beam_body
    assert m.body_mass[b] == 2.0  # the tabs add no mass


# ---------------------------------------------------------------------------- the measurement
#: Poses of the model's beam relative to the pre-insertion pose (position [m], rpy [deg]) and
#: whether the plant's beam has the grasp error: the stored view, the approach's goal, others.
POSES = [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False),
         ((0.012, -0.010, 0.025), (1.0, -1.0, 2.0), True),
         ((-0.006, 0.008, 0.010), (-0.8, 0.5, -1.5), True),
         ((0.004, 0.004, -0.008), (0.5, 0.8, 1.0), True)]


@pytest.mark.parametrize("k", range(len(POSES)))
def test_relative_pose_from_one_image_is_the_plant_s(cell: tuple[BeamScene, list[Camera]], k: int) -> None:
    scene, cams = cell
    dp, rpy, with_error = POSES[k]
    pose = pin.SE3(pin.rpy.rpyToMatrix(*np.deg2rad(rpy)) @ bi.PRE_INSERT.rotation,
                   bi.PRE_INSERT.translation + np.array(dp))
    _pose(scene, pose, GRASP_ERROR if with_error else pin.SE3.Identity())
    for i, label in enumerate(bi.NODE_LABELS):
        source = _source(i, intrinsics=cams[i].intrinsics)
        assert source.set_image(cams[i].render(), t=0.0)
        node = _site(scene, f"{bi.NODES_ITEM}/marker_{label}")
        truth = node.actInv(_site(scene, f"beam/marker_end_{label}"))
        err = truth.actInv(source.measurement)
        # The beam end (the MRF) in the node marker's frame: the site end_x with the beam's axes.
        end = node.actInv(pin.SE3(scene.beam_pose().rotation, _site(scene, f"beam/end_{label}").translation))
        end_err = end.actInv(source.target_T_mrf())
        print(f"pose {k} node {label}: T_T_M {np.linalg.norm(err.translation) * 1e3:.3f} mm "
              f"{np.rad2deg(_angle(err.rotation)):.3f} deg; beam end "
              f"{np.linalg.norm(end_err.translation) * 1e3:.3f} mm")
        assert np.linalg.norm(err.translation) < REL_POS_TOL and _angle(err.rotation) < REL_ANGLE_TOL
        assert np.linalg.norm(end_err.translation) < REL_POS_TOL and _angle(end_err.rotation) < REL_ANGLE_TOL


def test_shipped_references_show_both_markers_where_the_plant_has_them(cell: tuple[BeamScene, list[Camera]]) -> None:
    scene, cams = cell
    _pose(scene, bi.PRE_INSERT, pin.SE3.Identity())
    for i, label in enumerate(bi.NODE_LABELS):
        source = _source(i, intrinsics=cams[i].intrinsics)
        stored = source.set_reference(bi.load_image(bi.tasks_dir() / f"beam_node_{label}_ref.png"))
        truth = _site(scene, f"{bi.NODES_ITEM}/marker_{label}").actInv(_site(scene, f"beam/marker_end_{label}"))
        err = truth.actInv(stored)
        assert np.linalg.norm(err.translation) < REL_POS_TOL and _angle(err.rotation) < REL_ANGLE_TOL
        # Measured again in a fresh render of the same state, the error is zero.
        assert source.set_image(cams[i].render(), t=0.0)
        assert np.linalg.norm(source.error()) < 1e-9


# ---------------------------------------------------------------------------- the law, from ground truth
def test_error_is_the_mrf_pose_error_and_moves_the_mrf_as_commanded(rng: np.random.Generator) -> None:
    """``T_T_MRF = T_T_M M_T_MRF`` against ``T_T_D``; the twist ``K_V e`` (T axes) re-expressed in MRF axes."""
    gains = np.array([1.0, 2.0, 3.0, 0.5, 1.5, 2.5])
    arm = load_arm("panda")
    for _ in range(5):
        marker_T_mrf = pin.SE3(pin.exp3(rng.uniform(-1, 1, 3)), rng.uniform(-0.2, 0.2, 3))
        src = RelativeVisionSource(gains, target=MarkerDetector(0.06, marker_id=1),
                                   marker=MarkerDetector(0.04, marker_id=3), marker_T_mrf=marker_T_mrf)
        ref = pin.SE3(pin.exp3(rng.uniform(-1, 1, 3)), rng.uniform(-0.2, 0.2, 3))
        meas = ref * pin.SE3(pin.exp3(rng.uniform(-0.2, 0.2, 3)), rng.uniform(-0.02, 0.02, 3))
        assert src.contribution(arm, t=0.0).status == "no_reference"
        src.set_reference_pose(ref)
        assert src.contribution(arm, t=0.0).status == "no_input"
        src.set_pose(meas, t=0.0)
        mrf, des = meas * marker_T_mrf, ref * marker_T_mrf
        e = src.error()
        np.testing.assert_allclose(e[:3], des.translation - mrf.translation, atol=1e-12)
        np.testing.assert_allclose(e[3:], mrf.rotation @ pin.log3(mrf.rotation.T @ des.rotation), atol=1e-12)
        out = src.contribution(arm, t=0.0)  # the arm's kinematics are not used
        assert out.coords == "mrf" and out.status == "ok"
        np.testing.assert_allclose(mrf.rotation @ out.rate[:3], gains[:3] * e[:3], atol=1e-12)
        np.testing.assert_allclose(mrf.rotation @ out.rate[3:], gains[3:] * e[3:], atol=1e-12)
        # Integrating the commanded MRF twist (MRF axes, relative to T) drives the error to zero.
        for _ in range(1500):
            x = src.contribution(arm, t=0.0).rate
            mrf = mrf * pin.exp6(pin.Motion(0.02 * x))
            src.set_pose(mrf * marker_T_mrf.inverse(), t=0.0)
        assert np.linalg.norm(src.error()) < 1e-6


def test_statuses_bounds_and_bad_input() -> None:
    arm = load_arm("panda")
    t, m = MarkerDetector(0.06, marker_id=1), MarkerDetector(0.04, marker_id=3)
    src = RelativeVisionSource(1.0, target=t, marker=m, max_linear=0.01, max_angular=0.02, timeout=0.1,
                               intrinsics=CameraIntrinsics.from_fovy(60.0, WIDTH, HEIGHT))
    src.set_reference_pose(pin.SE3.Identity())
    src.set_pose(pin.SE3(pin.exp3(np.array([0.0, 0.0, 0.5])), np.array([0.1, 0.0, 0.0])), t=0.0)
    out = src.contribution(arm, t=0.05)
    assert out.status == "ok"
    assert np.linalg.norm(out.rate[:3]) == pytest.approx(0.01) and np.linalg.norm(out.rate[3:]) == pytest.approx(0.02)
    assert src.contribution(arm, t=0.2).status == "stale"
    # An image without the markers: dropped, counted, "no_target" until both are seen again.
    white = np.full((HEIGHT, WIDTH, 3), 255, np.uint8)
    assert not src.set_image(white, t=0.3) and src.lost_images == 1 and src.target_lost
    assert src.contribution(arm, t=0.3).status == "no_target"
    with pytest.raises(TargetNotFoundError, match="1 nor 3"):
        src.set_reference(white)
    before = src.desired
    with pytest.raises(InputShapeError):
        src.set_image(white[:, :, :2], t=0.4)
    with pytest.raises(InputShapeError):
        src.set_image(white[:100], t=0.4)  # not the intrinsics' size
    assert src.lost_images == 1 and src.desired == before
    with pytest.raises(InvalidParameterError, match="different ids"):
        RelativeVisionSource(1.0, target=t, marker=MarkerDetector(0.04, marker_id=1))
    import cv2

    with pytest.raises(InvalidParameterError, match=r"same cv2\.aruco dictionary"):
        RelativeVisionSource(1.0, target=t, marker=MarkerDetector(0.04, marker_id=3, dictionary=cv2.aruco.DICT_5X5_50))
    with pytest.raises(InvalidParameterError, match="MarkerDetector"):
        RelativeVisionSource(1.0, target=t, marker=object())  # type: ignore[arg-type]
    with pytest.raises(InputShapeError):
        RelativeVisionSource(1.0, target=t, marker=m, marker_T_mrf=np.eye(3))
    with pytest.raises(InvalidParameterError, match="K_V"):
        RelativeVisionSource(-1.0, target=t, marker=m)
    with pytest.raises(InvalidParameterError, match="intrinsics"):
        RelativeVisionSource(1.0, target=t, marker=m).set_image(white)


# ---------------------------------------------------------------------------- the task script
def _one_arm_phase(data: dict, **fields: object) -> dict:
    """A one-arm vision phase made from the shipped both-ends phase (end A's camera, node and marker)."""
    both = next(p for p in data["phase"] if p.get("arm") == "both")
    one = {k: v for k, v in both.items() if k not in ("arm", "marker_id", "beam_marker_id", "reference")}
    one.update(name="vision_a", arm="left", marker_id=1, beam_marker_id=3, reference="beam_node_a_ref.png")
    one.update(fields)
    return one


def test_beam_marker_id_is_read_and_checked() -> None:
    data = read_toml(bi.default_task_path(), TaskScriptError, "task script")
    base = bi.default_task_path().parent
    force = [p for p in data["phase"] if p["kind"] == "force"]
    one = dict(data, phase=[data["phase"][0], _one_arm_phase(data), *force])
    task = parse_beam_task(one, base_dir=base)
    spec = task.phases[1]
    assert (spec.name, spec.arm, spec.marker_id, spec.beam_marker_id, spec.ends) == ("vision_a", 0, 1, 3, ())
    lens = parse_beam_task(dict(one, phase=[data["phase"][0], {k: v for k, v in one["phase"][1].items()
                                                               if k != "beam_marker_id"}, *force]), base_dir=base)
    assert lens.phases[1].beam_marker_id is None
    for value, fragment in ((1, "is the node's marker_id"), (2.5, "must be an integer"), (-1, "must be an integer in")):
        bad = dict(data, phase=[data["phase"][0], _one_arm_phase(data, beam_marker_id=value), *force])
        with pytest.raises(TaskScriptError, match=fragment) as info:
            parse_beam_task(bad, base_dir=base)
        assert info.value.field == "phase[1].beam_marker_id"
    # An id that is no marker of the beam is refused when the phase builds its source.
    scene = bi.build_scene()
    with Camera(scene.plant, PREFIXES[0], width=WIDTH, height=HEIGHT) as cam:
        with pytest.raises(TaskScriptError, match="no marker of the beam") as info:
            vision_source(dataclasses.replace(spec, beam_marker_id=7), cam, 0.1)
        assert info.value.field == "phase.vision_a.beam_marker_id"
        both = load_beam_task().phases[1]
        ends = (both.ends[0], dataclasses.replace(both.ends[1], beam_marker_id=7))
        with pytest.raises(TaskScriptError, match="no marker of the beam") as info:
            ends_source(dataclasses.replace(both, ends=ends), [cam, cam], 0.1)
        assert info.value.field == "phase.vision_ends.beam_marker_id[1]"


# ---------------------------------------------------------------------------- the closed loop
def _lateral_offsets(run: BeamInsertion) -> np.ndarray:
    """``(2, 2)`` World (x, y) offsets of the end faces' bottom edges from their seats (plant truth) [m]."""
    beam = run.scene.beam_pose()
    ends = beam.translation + bi.BEAM_END_POINTS @ beam.rotation.T
    seats = np.array([_site(run.scene, f"{bi.NODES_ITEM}/seat_{n}").translation for n in bi.NODE_LABELS])
    return (ends - seats)[:, :2]


def _lens_phases(both: PhaseSpec) -> tuple[PhaseSpec, ...]:
    """One-arm lens-servo phases A, B, A, B made from a both-ends phase (its ends' cameras, nodes, views)."""
    return tuple(dataclasses.replace(both, name=f"lens_{k}", arm=e.arm, marker_id=e.marker_id, beam_marker_id=None,
                                     reference=e.reference, ends=())
                 for k, e in enumerate(both.ends * 2))


@pytest.mark.parametrize("relative", [True, False])
def test_vision_phases_put_the_beam_ends_over_their_sockets_despite_the_grasp_error(relative: bool) -> None:
    """The beam's markers put the ends within 1.5 mm of the socket axes; the lens servo keeps the grasp error.

    Relative: the shipped both-ends phase; lens: one camera after the other, A, B, A, B.
    """
    task = load_beam_task()
    approach, both = (p for p in task.phases if p.kind != "force")
    phases = (approach, both) if relative else (approach, *_lens_phases(both))
    run = BeamInsertion(dataclasses.replace(task, phases=phases), seed=3, perturbation=(0.03, np.deg2rad(5.0)),
                        grasp_error=GRASP_ERROR)
    report = run.run()
    off = _lateral_offsets(run)
    lateral = np.linalg.norm(off, axis=1)
    print(f"{'relative' if relative else 'lens'} servo: ends A, B {lateral[0] * 1e3:.2f} mm, {lateral[1] * 1e3:.2f} mm "
          f"off their sockets' axes; " + ", ".join(f"{p.name} {p.duration:.2f} s" for p in report.phases))
    assert report.success, report.reason
    if relative:
        assert np.all(lateral < LATERAL_TOL)
        assert all(p.detections == p.images for p in report.phases if p.kind == "vision")
    else:
        assert lateral.max() > 5e-3  # the grasp error, untouched by a servo of the cameras
