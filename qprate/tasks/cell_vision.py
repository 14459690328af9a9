"""The ``vision`` phase kind of the beam cell task: beam ends (or a wrist camera) servoed to stored views of the nodes.

The MRF is moved to the beam end of the named arm; that arm's wrist camera is rendered every
``camera.every`` control steps and a vision source gives the shared MRF twist (its
contribution, in that arm's MRF axes, is rotated to CRF axes). Two laws (``docs/equations.md``,
"Vision"):

* with ``beam_marker_id`` (the beam's own marker near that end, :data:`BEAM_MARKERS`): a
  :class:`~qprate.sources.relative_vision.RelativeVisionSource` servoes the **beam end** to its
  pose relative to the node's marker in the stored image, both markers measured in one image;
  the error depends neither on the camera's pose nor on how the beam sits in the hands, so a
  grasp calibration error does not shift the end;
* without it: a :class:`~qprate.sources.VisionSource` servoes the **wrist camera** to the stored
  view of the node's marker (the beam end follows only as far as the grasp is what the
  controller's model assumes).

Done when the error ``|e_p|`` [m], ``|e_o|`` [rad] (of the beam end, or of the lens) is within
the tolerances for ``hold``; on timeout "target never found" (no image showed the markers),
"target lost" or "not converged". The handler's contract is that of
:data:`~qprate.tasks.cell_phases.CELL_PHASE_KINDS`.

A phase with ``arm = "both"`` (``PhaseSpec.ends``, :func:`ends_phase`) servoes **both beam ends
at once**: the MRF at :data:`MRF_POINT` (``mid``, the beam's axes), both wrist cameras rendered
every ``camera.every`` steps, each image measured for its own end as above, and a
:class:`~qprate.sources.beam_ends_vision.BeamEndsVisionSource` gives one MRF twist from both
ends' errors (rotated to the beam's axes): the mean moves the beam, the difference turns it, the
ends' orientation errors give the roll about the beam axis (``docs/equations.md``, "Vision",
"Both ends of a beam"). Done when each end's error less its share of the stretch (the change of
the measured distance between the ends, which no rigid motion corrects) is within
``position_tolerance`` and the rotation still to be made within ``angle_tolerance``, in ``hold``
worth of image pairs.

Frames: the beam frame B (``beam/beam``, :mod:`qprate.multiarm.beam_insertion`); a marker frame
(``cv2.aruco`` convention, :mod:`qprate.sources.marker`) per fiducial tab of the beam, at the
sites ``beam/marker_end_a`` / ``beam/marker_end_b`` of ``qprate/data/models/scenes/beam.xml``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from ..errors import TargetNotFoundError, TaskScriptError
from ..multiarm.beam_insertion import ARM_NAMES, MARKER_LENGTH, MRF_POINTS, load_image
from ..multiarm.beam_scene import PREFIXES
from ..sim.camera import Camera
from ..sources.beam_ends_vision import BeamEndsVisionSource
from ..sources.relative_vision import RelativeVisionSource
from ..sources.vision import MarkerDetector, VisionSource
from .cell_report import PhaseReport
from .cell_script import PhaseSpec, VisionEnd
from .phases import Hold

if TYPE_CHECKING:
    from .cell import BeamInsertion

#: Side of the black squares of the beam's markers [m] (``beam.xml``: 0.05 m tab faces, 1/8 white margin).
BEAM_MARKER_LENGTH = 0.0375
#: The beam's markers (ArUco ``DICT_4X4_50``): id -> ``B_T_M`` [SE3, m], the marker frame in the beam
#: frame: id 3 near end A (left arm), id 4 near end B (right arm), on the -y side face, tilted 40 deg
#: about the beam's y axis so that the face normal leans towards the beam's centre (``beam.xml``).
BEAM_MARKERS: dict[int, pin.SE3] = {
    3: pin.SE3(pin.rpy.rpyToMatrix(0.0, np.deg2rad(-40.0), 0.0), np.array([0.35, -0.05, 0.025])),
    4: pin.SE3(pin.rpy.rpyToMatrix(0.0, np.deg2rad(40.0), 0.0), np.array([-0.35, -0.05, 0.025])),
}
#: The beam's marker ids in the order of the arms (end A, end B).
BEAM_MARKER_IDS = (3, 4)
#: The MRF points of the beam ends, in the order of the arms (:data:`~qprate.multiarm.beam_insertion.MRF_POINTS`).
END_POINTS = ("end_a", "end_b")
#: The MRF point of a phase over both ends: the top-face centre, between the ends.
MRF_POINT = "mid"


def reference_image(run: BeamInsertion, spec: PhaseSpec | VisionEnd, camera: Camera) -> np.ndarray:
    """The stored ``(H, W, 3)`` uint8 RGB view of a vision phase, or of one end of it (read once per arm and file).

    Raises:
        TaskScriptError: the image is missing, or its size is not the camera's.
    """
    assert spec.reference is not None
    key = (spec.arm, spec.reference)
    if key not in run.references:
        image = load_image(spec.reference)
        if image.shape[:2] != (camera.intrinsics.height, camera.intrinsics.width):
            raise TaskScriptError(f"reference image {str(spec.reference)!r} is {image.shape[1]} x "
                                  f"{image.shape[0]} px but camera.width x height is "
                                  f"{camera.intrinsics.width} x {camera.intrinsics.height}", "camera")
        run.references[key] = image
    return run.references[key]


def _beam_marker(marker_id: int, field: str) -> pin.SE3:
    """``B_T_M`` of the beam's marker ``marker_id`` (:data:`BEAM_MARKERS`); TaskScriptError naming ``field`` if none."""
    if marker_id not in BEAM_MARKERS:
        ids = ", ".join(f"{m} (end {'AB'[k]})" for k, m in enumerate(BEAM_MARKER_IDS))
        raise TaskScriptError(f"beam_marker_id {marker_id} is no marker of the beam; its markers are {ids}", field)
    return BEAM_MARKERS[marker_id]


def vision_source(spec: PhaseSpec, camera: Camera, period: float) -> VisionSource | RelativeVisionSource:
    """The phase's source: relative (beam end to node) with ``beam_marker_id``, else the lens servo.

    Args:
        spec: the vision phase.
        camera: its arm's wrist camera.
        period: time between images [s] (a measurement is stale after 2.5 of them).

    Raises:
        TaskScriptError: ``beam_marker_id`` is no marker of the beam (:data:`BEAM_MARKERS`).
    """
    i = spec.arm
    node = MarkerDetector(MARKER_LENGTH, marker_id=spec.marker_id)
    common: dict[str, Any] = {"intrinsics": camera.intrinsics, "max_linear": spec.max_linear,
                              "max_angular": spec.max_angular, "timeout": 2.5 * period,
                              "name": f"vision_{ARM_NAMES[i]}"}
    if spec.beam_marker_id is None:
        return VisionSource(np.array(spec.gains), lens=f"{PREFIXES[i]}camera", detector=node, **common)
    beam_T_marker = _beam_marker(spec.beam_marker_id, f"phase.{spec.name}.beam_marker_id")
    end = MRF_POINTS[END_POINTS[i]]
    return RelativeVisionSource(np.array(spec.gains), target=node,
                                marker=MarkerDetector(BEAM_MARKER_LENGTH, marker_id=spec.beam_marker_id),
                                marker_T_mrf=beam_T_marker.actInv(end), **common)


def ends_source(spec: PhaseSpec, cameras: Sequence[Camera], period: float) -> BeamEndsVisionSource:
    """The source of a vision phase over both ends: both beam ends to their nodes, one twist of the MRF at ``mid``.

    End ``i`` of ``spec.ends`` is end A / B (:data:`END_POINTS`), seen by ``cameras[i]``; the
    MRF is :data:`MRF_POINT` (beam axes), so both ends' errors are rotated to the beam's axes.

    Args:
        spec: the vision phase (``arm = "both"``).
        cameras: the ends' wrist cameras.
        period: time between images [s] (a measurement is stale after 2.5 of them).

    Raises:
        TaskScriptError: a ``beam_marker_id`` is no marker of the beam (:data:`BEAM_MARKERS`).
    """
    mrf = MRF_POINTS[MRF_POINT]
    marker_T_ends, mrf_T_ends = [], []
    for k, e in enumerate(spec.ends):
        end = MRF_POINTS[END_POINTS[k]]
        marker_T_ends.append(_beam_marker(e.beam_marker_id, f"phase.{spec.name}.beam_marker_id[{k}]").actInv(end))
        mrf_T_ends.append(mrf.actInv(end))
    return BeamEndsVisionSource(
        np.array(spec.gains), targets=[MarkerDetector(MARKER_LENGTH, marker_id=e.marker_id) for e in spec.ends],
        markers=[MarkerDetector(BEAM_MARKER_LENGTH, marker_id=e.beam_marker_id) for e in spec.ends],
        marker_T_ends=marker_T_ends, mrf_T_ends=mrf_T_ends, intrinsics=[c.intrinsics for c in cameras],
        max_linear=spec.max_linear, max_angular=spec.max_angular, timeout=2.5 * period, name="vision_ends")


def failure_reason(spec: PhaseSpec, camera: str, markers: str, images: int, detections: int, lost: bool,
                   err: list[float], what: str) -> str:
    """Why a vision phase timed out: its camera never saw its markers, lost them, or did not converge.

    Args:
        spec: the phase.
        camera: the camera's name.
        markers: what its images had to show.
        images: how many images the camera took.
        detections: how many of them showed the markers.
        lost: whether its last image did not show them.
        err: the last error ``[|e_p| [m], |e_o| [rad]]``.
        what: the error's name in the text.
    """
    if detections == 0:
        return (f"target never found: none of the {images} images of {camera} in {spec.timeout:.2f} s "
                f"showed {markers}")
    if lost:
        return (f"target lost: the last image of {camera} did not show {markers} "
                f"({detections}/{images} images with them)")
    return (f"not converged in {spec.timeout:.2f} s: {what} {err[0] * 1e3:.2f} mm / {np.rad2deg(err[1]):.2f} deg "
            f"(tolerance {spec.position_tolerance * 1e3:.2f} mm / {np.rad2deg(spec.angle_tolerance):.2f} deg)")


def vision_phase(run: BeamInsertion, k: int, spec: PhaseSpec, rep: PhaseReport) -> None:
    """The MRF at the arm's beam end; the beam end (or the wrist camera) servoed to the stored view of its node.

    A phase over both ends (``spec.ends``) runs :func:`ends_phase` instead.
    """
    if spec.ends:
        ends_phase(run, k, spec, rep)
        return
    i = spec.arm
    run.move_mrf(END_POINTS[i])
    camera = run.camera(i)
    every = run.task.camera_every
    period = every * run.dt
    source = vision_source(spec, camera, period)
    relative = isinstance(source, RelativeVisionSource)
    markers = f"marker id {spec.marker_id}" + (f" and beam marker id {spec.beam_marker_id}" if relative else "")
    try:
        source.set_reference(reference_image(run, spec, camera))
    except TargetNotFoundError as exc:
        raise TaskScriptError(f"reference image {str(spec.reference)!r} does not show {markers}",
                              f"phase.{spec.name}.reference") from exc
    arm = run.arms[i]
    shared_buf = run.shared_buffer
    err = [np.nan, np.nan]

    def shared(t: float, c: Any) -> np.ndarray:
        source.contribution_into(arm, t, "crf", shared_buf)  # zero without a valid measurement
        return shared_buf

    held_images = Hold(round(spec.hold / period))
    for n in range(round(spec.timeout / run.dt)):
        if n % every == 0:
            found = source.set_image(camera.render(), t=run.plant.time)
            rep.images += 1
            if found:
                rep.detections += 1
                e = source.error()
                err[0], err[1] = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
                rep.control_error = (err[0], err[1])
                ok = err[0] < spec.position_tolerance and err[1] < spec.angle_tolerance
                done = held_images.update(ok)
            else:
                done = held_images.update(False)
            if done:
                rep.success = True
                what = (f"beam end at its stored pose relative to marker id {spec.marker_id}" if relative
                        else "lens at the stored view")
                rep.reason = (f"{what} within {spec.position_tolerance * 1e3:.1f} mm / "
                              f"{np.rad2deg(spec.angle_tolerance):.2f} deg "
                              f"({rep.detections}/{rep.images} images with {markers})")
                return
        run.step(shared, k, spec, vision_err=(err[0], err[1]))
    rep.reason = failure_reason(spec, f"{PREFIXES[i]}camera", markers, rep.images, rep.detections,
                                source.target_lost, err, "image error")


def ends_phase(run: BeamInsertion, k: int, spec: PhaseSpec, rep: PhaseReport) -> None:
    """The MRF at ``mid``; both beam ends servoed at once to their stored poses relative to their nodes (module doc).

    Every ``camera.every`` steps both wrist cameras are rendered; done when both ends' errors are
    within the tolerances in ``hold`` worth of consecutive image pairs. ``rep.images`` /
    ``rep.detections`` count the images of both cameras; ``rep.control_error`` is the larger of
    the ends' ``|e_p|`` [m] and of their ``|e_o|`` [rad].
    """
    run.move_mrf(MRF_POINT)
    cameras = [run.camera(e.arm) for e in spec.ends]
    every = run.task.camera_every
    period = every * run.dt
    source = ends_source(spec, cameras, period)
    names = [f"marker id {e.marker_id} and beam marker id {e.beam_marker_id}" for e in spec.ends]
    for i, (e, cam) in enumerate(zip(spec.ends, cameras, strict=True)):
        try:
            source.set_reference(i, reference_image(run, e, cam))
        except TargetNotFoundError as exc:
            raise TaskScriptError(f"reference image {str(e.reference)!r} does not show {names[i]}",
                                  f"phase.{spec.name}.reference[{i}]") from exc
    arm = run.arms[0]  # the shared MRF: any arm's
    shared_buf = run.shared_buffer
    err = [np.nan, np.nan]
    found = [0, 0]

    def shared(t: float, c: Any) -> np.ndarray:
        source.contribution_into(arm, t, "crf", shared_buf)  # zero unless both ends have a valid measurement
        return shared_buf

    held_images = Hold(round(spec.hold / period))
    for n in range(round(spec.timeout / run.dt)):
        if n % every == 0:
            seen = [source.set_image(i, cam.render(), t=run.plant.time) for i, cam in enumerate(cameras)]
            rep.images += len(cameras)
            rep.detections += sum(seen)
            for i, s in enumerate(seen):
                found[i] += s
            ok = all(seen)
            if ok:
                errors = source.errors()
                rigid = source.rigid_errors(errors)
                err[0] = float(np.linalg.norm(rigid.ends, axis=1).max())
                err[1] = float(np.linalg.norm(rigid.rotation))
                rep.control_error = (err[0], err[1])
                ok = err[0] < spec.position_tolerance and err[1] < spec.angle_tolerance
            if held_images.update(ok):
                rep.success = True
                measured = np.linalg.norm(errors.reshape(2, 2, 3), axis=2)  # per end |e_p|, |e_o|
                rep.reason = (f"both beam ends at their stored poses relative to marker ids "
                              f"{spec.ends[0].marker_id} and {spec.ends[1].marker_id} within "
                              f"{spec.position_tolerance * 1e3:.2f} mm / {np.rad2deg(spec.angle_tolerance):.2f} deg "
                              f"({rep.detections}/{rep.images} images with their markers; measured errors A "
                              f"{measured[0, 0] * 1e3:.2f} mm / {np.rad2deg(measured[0, 1]):.2f} deg, B "
                              f"{measured[1, 0] * 1e3:.2f} mm / {np.rad2deg(measured[1, 1]):.2f} deg, of which "
                              f"stretch {rigid.stretch * 1e3:+.2f} mm)")
                return
        run.step(shared, k, spec, vision_err=(err[0], err[1]))
    cams = [f"{PREFIXES[e.arm]}camera" for e in spec.ends]
    never = [i for i in range(len(cameras)) if found[i] == 0]
    lost = [i for i in range(len(cameras)) if source.ends[i].target_lost]
    i = (never or lost or [0])[0]  # the camera that never saw its markers, or lost them
    rep.reason = failure_reason(spec, cams[i], names[i], rep.images // len(cameras), found[i], bool(lost), err,
                                "the worse end's image error")


__all__ = ["BEAM_MARKERS", "BEAM_MARKER_IDS", "BEAM_MARKER_LENGTH", "END_POINTS", "MRF_POINT", "ends_phase",
           "ends_source", "failure_reason", "reference_image", "vision_phase", "vision_source"]
