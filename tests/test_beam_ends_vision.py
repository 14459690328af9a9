"""Both beam ends servoed at once by one MRF twist (qprate.sources.beam_ends_vision, docs/equations.md "Vision").

Frames: World; the beam frame B (origin at the beam's centre, +x towards end A, +z normal to
the top face); the MRF C at the top-face centre (``MRF_POINTS["mid"]``, the beam's axes, a
height ``h`` above the centre); the end frames E_A, E_B at the end-face centres; node target
markers T_A, T_B at fixed World poses; the beam's markers near the ends (``BEAM_MARKERS``).
Units: [m], [rad], [s]. The law is checked against closed forms on exact (ground-truth) relative
poses; the last test runs the shipped task's approach and both-ends phase in the beam cell.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pinocchio as pin
import pytest

from qprate.errors import InputShapeError, InvalidParameterError, TargetNotFoundError, TaskScriptError
from qprate.models import load_arm
from qprate.multiarm import beam_insertion as bi
from qprate.sources.beam_ends_vision import MIN_SPAN, BeamEndsVisionSource
from qprate.sources.marker import MarkerDetector
from qprate.tasks import BeamInsertion, load_beam_task
from qprate.tasks.cell_script import parse_beam_task
from qprate.tasks.cell_vision import BEAM_MARKER_IDS, BEAM_MARKER_LENGTH, BEAM_MARKERS
from qprate.toml_loader import read_toml

MID = bi.MRF_POINTS["mid"]
ENDS = (bi.MRF_POINTS["end_a"], bi.MRF_POINTS["end_b"])
#: Height of the MRF above the beam's centre [m].
H = float(MID.translation[2])
#: The node markers' World poses (arbitrary; the law does not depend on them).
NODES = (pin.SE3(pin.rpy.rpyToMatrix(0.3, -1.1, 0.4), np.array([0.56, 0.41, 0.25])),
         pin.SE3(pin.rpy.rpyToMatrix(-0.2, -1.0, 2.9), np.array([0.56, -0.41, 0.26])))
GAINS = np.array([1.0, 2.0, 3.0, 0.5, 1.5, 2.5])
ARM = load_arm("panda")  # the source uses no kinematics of the arm


def _source(gains: float | np.ndarray = GAINS, **kw: object) -> BeamEndsVisionSource:
    return BeamEndsVisionSource(
        gains, targets=[MarkerDetector(bi.MARKER_LENGTH, marker_id=m) for m in bi.MARKER_IDS],
        markers=[MarkerDetector(BEAM_MARKER_LENGTH, marker_id=m) for m in BEAM_MARKER_IDS],
        marker_T_ends=[BEAM_MARKERS[m].actInv(e) for m, e in zip(BEAM_MARKER_IDS, ENDS, strict=True)],
        mrf_T_ends=[MID.actInv(e) for e in ENDS], **kw)  # type: ignore[arg-type]


def _rel(i: int, world_T_beam: pin.SE3) -> pin.SE3:
    """``T_i_T_M_i`` of a beam at ``world_T_beam``."""
    return NODES[i].actInv(world_T_beam * BEAM_MARKERS[BEAM_MARKER_IDS[i]])


def _place(src: BeamEndsVisionSource, desired: pin.SE3, actual: pin.SE3, t: float = 0.0) -> None:
    for i in range(2):
        src.set_reference_pose(i, _rel(i, desired))
        src.set_pose(i, _rel(i, actual), t=t)


def _desired() -> pin.SE3:
    return pin.SE3(pin.rpy.rpyToMatrix(0.02, -0.01, np.pi / 2 + 0.03), np.array([0.45, 0.0, 0.3]))


# ---------------------------------------------------------------------------- the errors
def test_errors_are_the_ends_pose_errors_in_mrf_axes(rng: np.random.Generator) -> None:
    src = _source()
    assert np.allclose(src.span, [-bi.BEAM_SIZE[0], 0.0, 0.0]) and np.allclose(src.midpoint, [0.0, 0.0, -H])
    for _ in range(5):
        desired = _desired()
        actual = desired * pin.SE3(pin.exp3(rng.uniform(-0.1, 0.1, 3)), rng.uniform(-0.03, 0.03, 3))
        _place(src, desired, actual)
        c_r_w = (actual * MID).rotation.T
        want = np.array([np.concatenate([c_r_w @ ((desired * e).translation - (actual * e).translation),
                                         pin.log3(actual.rotation.T @ desired.rotation)]) for e in ENDS])
        np.testing.assert_allclose(src.errors(), want, atol=1e-12)


# ---------------------------------------------------------------------------- the law, closed forms
def test_a_pure_translation_error_gives_only_a_linear_velocity(rng: np.random.Generator) -> None:
    src = _source()
    for _ in range(5):
        desired, delta = _desired(), rng.uniform(-0.03, 0.03, 3)  # World [m]
        actual = pin.SE3(desired.rotation, desired.translation + delta)
        _place(src, desired, actual)
        out = src.contribution(ARM, t=0.0)
        assert out.valid and out.status == "ok" and out.coords == "mrf"
        c_r_w = actual.rotation.T  # C has the beam's axes
        np.testing.assert_allclose(out.rate[:3], GAINS[:3] * (c_r_w @ -delta), atol=1e-14)
        np.testing.assert_allclose(out.rate[3:], 0.0, atol=1e-14)


@pytest.mark.parametrize("deg", [2.0, -7.0, 20.0])
def test_a_yaw_about_the_centre_gives_the_closed_form_omega_and_no_linear_velocity(deg: float) -> None:
    """``r x (e_B - e_A) / |r|^2 = -sin(theta) z`` exactly; the ends' mean error is zero, and ``w x m = 0``."""
    src = _source()
    theta = np.deg2rad(deg)
    desired = _desired()
    _place(src, desired, desired * pin.SE3(pin.exp3(np.array([0.0, 0.0, theta])), np.zeros(3)))
    out = src.contribution(ARM, t=0.0)
    np.testing.assert_allclose(out.rate[3:], [0.0, 0.0, -GAINS[5] * np.sin(theta)], atol=1e-14)
    np.testing.assert_allclose(out.rate[:3], 0.0, atol=1e-14)


@pytest.mark.parametrize("deg", [3.0, -12.0])
def test_a_pitch_about_the_centre_moves_the_mrf_about_the_centre(deg: float) -> None:
    """Pitch ``phi`` about the beam y through its centre: ``w = -K_wy sin(phi) y``, ``v = -w x m = -K_wy h sin(phi) x``.

    (``m = -h z``: the MRF turns about the centre.)
    """
    src = _source()
    phi = np.deg2rad(deg)
    desired = _desired()
    _place(src, desired, desired * pin.SE3(pin.exp3(np.array([0.0, phi, 0.0])), np.zeros(3)))
    out = src.contribution(ARM, t=0.0)
    np.testing.assert_allclose(out.rate[3:], [0.0, -GAINS[4] * np.sin(phi), 0.0], atol=1e-14)
    np.testing.assert_allclose(out.rate[:3], [-GAINS[4] * H * np.sin(phi), 0.0, 0.0], atol=1e-14)


def test_a_roll_about_the_beam_axis_comes_from_the_ends_orientation_errors() -> None:
    """The ends do not move under a roll ``psi`` about r: ``w = -K_wx psi x`` from ``e_o``, ``v = K_wx psi h y``."""
    src = _source()
    psi = np.deg2rad(1.5)
    desired = _desired()
    _place(src, desired, desired * pin.SE3(pin.exp3(np.array([psi, 0.0, 0.0])), np.zeros(3)))
    np.testing.assert_allclose(src.errors()[:, :3], 0.0, atol=1e-14)
    out = src.contribution(ARM, t=0.0)
    np.testing.assert_allclose(out.rate[3:], [-GAINS[3] * psi, 0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(out.rate[:3], [0.0, GAINS[3] * psi * H, 0.0], atol=1e-14)


def test_equal_gains_move_each_end_by_its_error_less_its_share_of_the_stretch(rng: np.random.Generator) -> None:
    """``v + w x p_i = k (eps_i,p -/+ d_par r_hat / 2)`` (the rigid least-squares correction), any error."""
    k = 2.0
    src = _source(k)
    r_hat = np.array([-1.0, 0.0, 0.0])
    for _ in range(5):
        desired = _desired()
        actual = desired * pin.SE3(pin.exp3(rng.uniform(-0.1, 0.1, 3)), rng.uniform(-0.03, 0.03, 3))
        _place(src, desired, actual)
        # A measurement error along the beam at end B: the ends' measured distance changes.
        src.set_pose(1, _rel(1, actual * pin.SE3(np.eye(3), np.array([rng.uniform(-2e-3, 2e-3), 0.0, 0.0]))), t=0.0)
        eps = src.errors()
        d_par = float(r_hat @ (eps[1, :3] - eps[0, :3]))
        rate = src.contribution(ARM, t=0.0).rate
        rigid = src.rigid_errors()
        assert rigid.stretch == pytest.approx(d_par, abs=1e-15)
        for i, sign in ((0, 1.0), (1, -1.0)):
            p_i = src.mrf_T_ends[i].translation
            want = eps[i, :3] + sign * 0.5 * d_par * r_hat
            np.testing.assert_allclose(rate[:3] + np.cross(rate[3:], p_i), k * want, atol=1e-14)
            np.testing.assert_allclose(rigid.ends[i], want, atol=1e-15)
        np.testing.assert_allclose(rigid.rotation, rate[3:] / k, atol=1e-15)
        np.testing.assert_allclose(src.raw_command(eps), np.concatenate([rigid.ends.mean(axis=0), rigid.rotation]),
                                   atol=1e-15)


def test_integrating_the_twist_brings_both_ends_to_their_poses() -> None:
    """The MRF twist (MRF axes) integrated on the beam: both ends converge, within the bounds."""
    src = _source(3.0, max_linear=0.05, max_angular=0.2)
    desired = _desired()
    beam = desired * pin.SE3(pin.rpy.rpyToMatrix(*np.deg2rad([4.0, -3.0, 5.0])), np.array([0.03, -0.02, 0.025]))
    dt = 0.01
    for n in range(1000):
        _place(src, desired, beam, t=n * dt)
        rate = src.contribution(ARM, t=n * dt).rate
        assert np.linalg.norm(rate[:3]) <= 0.05 + 1e-12 and np.linalg.norm(rate[3:]) <= 0.2 + 1e-12
        beam = beam * MID * pin.exp6(pin.Motion(dt * rate)) * MID.inverse()
    for e in ENDS:
        assert np.linalg.norm((beam * e).translation - (desired * e).translation) < 1e-9
    assert np.linalg.norm(pin.log3(beam.rotation.T @ desired.rotation)) < 1e-9


# ---------------------------------------------------------------------------- statuses and bad input
def test_no_valid_measurement_at_either_end_gives_zero_with_its_status() -> None:
    src = _source(timeout=0.1)
    desired = _desired()
    actual = pin.SE3(desired.rotation, desired.translation + np.array([0.01, 0.0, 0.0]))

    def check(status: str, ends: tuple[str, str], t: float = 0.0) -> None:
        out = src.contribution(ARM, t=t)
        assert (out.status, out.valid, src.end_statuses) == (status, status == "ok", ends)
        if not out.valid:
            assert np.all(out.rate == 0.0)

    check("no_reference", ("no_reference", "no_reference"))
    src.set_reference_pose(0, _rel(0, desired))
    check("no_reference", ("no_input", "no_reference"))
    src.set_reference_pose(1, _rel(1, desired))
    check("no_input", ("no_input", "no_input"))
    src.set_pose(1, _rel(1, actual), t=0.0)
    check("no_input", ("no_input", "ok"))
    src.set_pose(0, _rel(0, actual), t=0.0)
    check("ok", ("ok", "ok"))
    src.set_pose(0, _rel(0, actual), t=0.15)
    check("stale", ("ok", "stale"), t=0.15)  # end B's measurement is 0.15 s old
    src.set_pose(1, None, t=0.15)
    check("no_target", ("ok", "no_target"), t=0.15)
    src.set_pose(1, _rel(1, actual), t=0.15)
    check("ok", ("ok", "ok"), t=0.15)
    src.disable()
    assert src.contribution(ARM, t=0.15).status == "disabled"


def test_bad_input_raises_named_errors_before_any_change() -> None:
    src = _source()
    desired = _desired()
    _place(src, desired, desired)
    before = [e.measurement for e in src.ends]
    for end in (2, -1, "a", True, 0.0):
        with pytest.raises(InvalidParameterError, match="end must be 0"):
            src.set_pose(end, _rel(0, desired), t=0.0)  # type: ignore[arg-type]
    with pytest.raises(InputShapeError):
        src.set_pose(0, np.eye(3), t=0.0)
    with pytest.raises(InputShapeError):
        src.set_image(0, np.zeros((10, 10, 2), np.uint8), t=0.0, intrinsics=np.eye(3))
    with pytest.raises(InvalidParameterError, match="intrinsics"):
        src.set_image(1, np.zeros((48, 64, 3), np.uint8), t=0.0)
    with pytest.raises(TargetNotFoundError, match="1 nor 3"):
        src.set_reference(0, np.full((48, 64, 3), 255, np.uint8), intrinsics=np.diag([50.0, 50.0, 1.0]))
    with pytest.raises(InputShapeError):
        src.raw_command(np.zeros((2, 3)))
    assert [e.measurement for e in src.ends] == before and all(e.lost_images == 0 for e in src.ends)
    assert np.linalg.norm(src.errors()) < 1e-12  # the reference is the one stored first
    ok = {"targets": [MarkerDetector(0.06, marker_id=1), MarkerDetector(0.06, marker_id=2)],
          "markers": [MarkerDetector(0.04, marker_id=3), MarkerDetector(0.04, marker_id=4)],
          "marker_T_ends": [pin.SE3.Identity()] * 2,
          "mrf_T_ends": [pin.SE3(np.eye(3), np.array([0.4, 0.0, 0.0])), pin.SE3(np.eye(3), np.array([-0.4, 0.0, 0.0]))]}
    BeamEndsVisionSource(1.0, **ok)  # type: ignore[arg-type]
    bad: list[tuple[dict[str, object], type[Exception], str]] = [
        ({"targets": ok["targets"][:1]}, InvalidParameterError, "targets must be a pair"),
        ({"intrinsics": None}, InvalidParameterError, "intrinsics must be a pair"),
        ({"markers": [MarkerDetector(0.04, marker_id=1), ok["markers"][1]]}, InvalidParameterError, "different ids"),
        ({"marker_T_ends": [np.eye(3), pin.SE3.Identity()]}, InputShapeError, r"marker_T_ends\[0\]"),
        ({"mrf_T_ends": [pin.SE3.Identity(), pin.SE3(np.eye(3), np.array([0.5 * MIN_SPAN, 0.0, 0.0]))]},
         InvalidParameterError, "apart"),
        ({"max_linear": -1.0}, InvalidParameterError, "max_linear"),
        ({"timeout": 0.0}, InvalidParameterError, "timeout"),
    ]
    for change, error, fragment in bad:
        with pytest.raises(error, match=fragment):
            BeamEndsVisionSource(1.0, **{**ok, **change})  # type: ignore[arg-type]
    with pytest.raises(InvalidParameterError, match="K_V"):
        BeamEndsVisionSource(-1.0, **ok)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- the task script
def test_a_both_ends_phase_is_read_and_checked() -> None:
    task = load_beam_task()
    spec = next(p for p in task.phases if p.kind == "vision")
    assert [(e.arm, e.marker_id, e.beam_marker_id, e.reference.name) for e in spec.ends] == [
        (0, 1, 3, "beam_node_a_ref.png"), (1, 2, 4, "beam_node_b_ref.png")]
    assert (spec.arm, spec.marker_id, spec.beam_marker_id, spec.reference) == (0, 1, 3, spec.ends[0].reference)
    data = read_toml(bi.default_task_path(), TaskScriptError, "task script")
    base = bi.default_task_path().parent
    k = [p["name"] for p in data["phase"]].index(spec.name)
    cases = [("marker_id", [1], "phase[1].marker_id", "must be a list of two"),
             ("beam_marker_id", 3, "phase[1].beam_marker_id", "must be a list of two"),
             ("beam_marker_id", [3, 2], "phase[1].beam_marker_id[1]", "is the node's marker_id[1]"),
             ("beam_marker_id", [3.5, 4], "phase[1].beam_marker_id[0]", "must be an integer"),
             ("marker_id", [-1, 2], "phase[1].marker_id[0]", "must be an integer in"),
             ("reference", ["beam_node_a_ref.png", "missing.png"], "phase[1].reference[1]", "names no image file")]
    for key, value, fld, fragment in cases:
        bad = dict(data, phase=[dict(p) for p in data["phase"]])
        bad["phase"][k][key] = value
        with pytest.raises(TaskScriptError, match=re.escape(fragment)) as info:
            parse_beam_task(bad, base_dir=base)
        assert info.value.field == fld, info.value
    bad = dict(data, phase=[dict(p) for p in data["phase"]])
    del bad["phase"][k]["beam_marker_id"]
    with pytest.raises(TaskScriptError, match="missing") as info:
        parse_beam_task(bad, base_dir=base)
    assert info.value.field == "phase[1].beam_marker_id"


# ---------------------------------------------------------------------------- the closed loop
def test_the_both_ends_phase_puts_both_ends_over_their_sockets_despite_the_grasp_error() -> None:
    """Approach, then the shipped both-ends phase from a perturbed start with a grasp error: both ends centred."""
    task = load_beam_task()
    spec = next(p for p in task.phases if p.kind == "vision")
    grasp_error = pin.SE3(pin.exp3(np.deg2rad(0.5) * np.array([0.0, 0.0, 1.0])), np.array([0.0, -0.005, 0.0]))
    run = BeamInsertion(dataclasses.replace(task, phases=task.phases[:2]), seed=35,
                        perturbation=(0.03, np.deg2rad(5.0)), grasp_error=grasp_error)
    report = run.run()
    vision = report.phases[1]
    beam = run.scene.beam_pose()
    ends = beam.translation + bi.BEAM_END_POINTS @ beam.rotation.T
    pre = bi.PRE_INSERT.translation + bi.BEAM_END_POINTS @ bi.PRE_INSERT.rotation.T
    across = (ends - pre)[:, 0]  # World x: across the sockets (1 mm clearance per side)
    print(f"{vision.reason}; ends A, B {across[0] * 1e3:+.3f} mm, {across[1] * 1e3:+.3f} mm across, "
          f"{vision.duration:.2f} s")
    assert report.success, report.reason
    assert vision.name == spec.name and vision.detections == vision.images > 0 and vision.images % 2 == 0
    assert vision.control_error[0] < spec.position_tolerance and vision.control_error[1] < spec.angle_tolerance
    assert np.all(np.abs(across) < 0.3e-3)
    assert vision.duration < spec.timeout


def test_an_occluded_node_fails_the_both_ends_phase_naming_the_camera_and_markers() -> None:
    task = load_beam_task()
    spec = dataclasses.replace(next(p for p in task.phases if p.kind == "vision"), timeout=0.4)
    report = BeamInsertion(dataclasses.replace(task, phases=(spec,)), seed=0, occlude=("a",)).run()
    failed = report.failed_phase
    assert not report.success and failed is not None and failed.name == spec.name
    print(failed.reason)
    assert failed.reason.startswith("target never found: none of the 4 images of left_camera in 0.40 s showed "
                                    "marker id 1 and beam marker id 3")
    assert failed.images == 8 and failed.duration == pytest.approx(0.4, abs=0.01)
