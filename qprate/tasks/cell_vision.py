"""The ``vision`` phase kind of the beam cell task: a wrist camera servoed to the stored view of a node.

The MRF is moved to the beam end of the named arm; that arm's
:class:`~qprate.sources.VisionSource` (marker PnP on rendered wrist-camera images, every
``camera.every`` control steps) gives the shared MRF twist (its contribution, in that arm's
MRF axes, is rotated to CRF axes). Done when the image error ``|e_p|`` [m], ``|e_o|`` [rad]
is within the tolerances for ``hold``; on timeout "target never found" (no image showed the
marker), "target lost" or "not converged". The handler's contract is that of
:data:`~qprate.tasks.cell_phases.CELL_PHASE_KINDS`; the source law is in ``docs/equations.md``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import TargetNotFoundError, TaskScriptError
from ..multiarm.beam_insertion import ARM_NAMES, MARKER_LENGTH, load_image
from ..multiarm.beam_scene import PREFIXES
from ..sim.camera import Camera
from ..sources.vision import MarkerDetector, VisionSource
from .cell_report import PhaseReport
from .cell_script import PhaseSpec
from .phases import Hold

if TYPE_CHECKING:
    from .cell import BeamInsertion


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


def vision_phase(run: BeamInsertion, k: int, spec: PhaseSpec, rep: PhaseReport) -> None:
    """The MRF at the arm's beam end; its wrist camera servoed to the stored view of its node's marker."""
    i = spec.arm
    run.move_mrf(("end_a", "end_b")[i])
    camera = run.camera(i)
    every = run.task.camera_every
    period = every * run.dt
    source = VisionSource(np.array(spec.gains), lens=f"{PREFIXES[i]}camera",
                          detector=MarkerDetector(MARKER_LENGTH, marker_id=spec.marker_id),
                          intrinsics=camera.intrinsics, max_linear=spec.max_linear,
                          max_angular=spec.max_angular, timeout=2.5 * period, name=f"vision_{ARM_NAMES[i]}")
    try:
        source.set_reference(reference_image(run, spec, camera))
    except TargetNotFoundError as exc:
        raise TaskScriptError(f"reference image {str(spec.reference)!r} shows no marker id {spec.marker_id}",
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
                rep.reason = (f"lens at the stored view within {spec.position_tolerance * 1e3:.1f} mm / "
                              f"{np.rad2deg(spec.angle_tolerance):.2f} deg "
                              f"({rep.detections}/{rep.images} images with marker id {spec.marker_id})")
                return
        run.step(shared, k, spec, vision_err=(err[0], err[1]))
    cam = f"{PREFIXES[i]}camera"
    if rep.detections == 0:
        rep.reason = (f"target never found: none of the {rep.images} images of {cam} in {spec.timeout:.2f} s "
                      f"showed marker id {spec.marker_id}")
    elif source.target_lost:
        rep.reason = (f"target lost: the last image of {cam} showed no marker id {spec.marker_id} "
                      f"({rep.detections}/{rep.images} images with it)")
    else:
        rep.reason = (f"not converged in {spec.timeout:.2f} s: image error {err[0] * 1e3:.2f} mm / "
                      f"{np.rad2deg(err[1]):.2f} deg (tolerance {spec.position_tolerance * 1e3:.1f} mm / "
                      f"{np.rad2deg(spec.angle_tolerance):.2f} deg)")


__all__ = ["reference_image", "vision_phase"]
