"""The ``vision`` phase kind of the beam cell task: a beam end (or a wrist camera) servoed to a stored view of a node.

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

Frames: the beam frame B (``beam/beam``, :mod:`qprate.multiarm.beam_insertion`); a marker frame
(``cv2.aruco`` convention, :mod:`qprate.sources.marker`) per fiducial tab of the beam, at the
sites ``beam/marker_end_a`` / ``beam/marker_end_b`` of ``qprate/data/models/scenes/beam.xml``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from ..errors import TargetNotFoundError, TaskScriptError
from ..multiarm.beam_insertion import ARM_NAMES, MARKER_LENGTH, MRF_POINTS, load_image
from ..multiarm.beam_scene import PREFIXES
from ..sim.camera import Camera
from ..sources.relative_vision import RelativeVisionSource
from ..sources.vision import MarkerDetector, VisionSource
from .cell_report import PhaseReport
from .cell_script import PhaseSpec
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


def reference_image(run: BeamInsertion, spec: PhaseSpec, camera: Camera) -> np.ndarray:
    """The stored ``(H, W, 3)`` uint8 RGB view of a vision phase (read once per arm and file).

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
    if spec.beam_marker_id not in BEAM_MARKERS:
        ids = ", ".join(f"{m} (end {'AB'[k]})" for k, m in enumerate(BEAM_MARKER_IDS))
        raise TaskScriptError(f"beam_marker_id {spec.beam_marker_id} is no marker of the beam; its markers are {ids}",
                              f"phase.{spec.name}.beam_marker_id")
    end = MRF_POINTS[("end_a", "end_b")[i]]
    return RelativeVisionSource(np.array(spec.gains), target=node,
                                marker=MarkerDetector(BEAM_MARKER_LENGTH, marker_id=spec.beam_marker_id),
                                marker_T_mrf=BEAM_MARKERS[spec.beam_marker_id].actInv(end), **common)


def vision_phase(run: BeamInsertion, k: int, spec: PhaseSpec, rep: PhaseReport) -> None:
    """The MRF at the arm's beam end; the beam end (or the wrist camera) servoed to the stored view of its node."""
    i = spec.arm
    run.move_mrf(("end_a", "end_b")[i])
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
    cam = f"{PREFIXES[i]}camera"
    if rep.detections == 0:
        rep.reason = (f"target never found: none of the {rep.images} images of {cam} in {spec.timeout:.2f} s "
                      f"showed {markers}")
    elif source.target_lost:
        rep.reason = (f"target lost: the last image of {cam} did not show {markers} "
                      f"({rep.detections}/{rep.images} images with them)")
    else:
        rep.reason = (f"not converged in {spec.timeout:.2f} s: image error {err[0] * 1e3:.2f} mm / "
                      f"{np.rad2deg(err[1]):.2f} deg (tolerance {spec.position_tolerance * 1e3:.1f} mm / "
                      f"{np.rad2deg(spec.angle_tolerance):.2f} deg)")


__all__ = ["BEAM_MARKERS", "BEAM_MARKER_IDS", "BEAM_MARKER_LENGTH", "reference_image", "vision_phase",
           "vision_source"]
