"""The fields of a cell task script's vision phase: one beam end (or wrist camera), or both ends at once.

Read by :func:`~qprate.tasks.cell_script.parse_beam_task` (format: ``problems/README.md``, "Beam
insertion task"; the phases: :mod:`qprate.tasks.cell_vision`): ``arm`` (``"left"``, ``"right"``
or ``"both"``), the node's ``marker_id``, the beam's ``beam_marker_id`` and the stored
``reference`` image (with ``arm = "both"`` each a list of two, end A then end B), the gains
``K_V`` [1/s], the twist bounds ``max_linear`` [m/s], ``max_angular`` [rad/s] and the end
condition ``position_tolerance`` [m], ``angle_tolerance_deg`` [deg]. Every error is a
:class:`~qprate.errors.TaskScriptError` naming the field, raised while parsing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..multiarm.beam_insertion import ARM_NAMES
from ..sim.scenario import _Table
from ..toml_loader import field_error

#: The largest integer field (a marker id) [-].
INT_MAX = 2**31 - 1
#: ``arm`` of a vision phase that servoes both beam ends at once (:mod:`qprate.tasks.cell_vision`).
BOTH_ARMS = "both"


@dataclass(frozen=True)
class VisionEnd:
    """One beam end of a vision phase over both ends (``arm = "both"``).

    Attributes:
        arm: index of the arm (order of ``ARM_NAMES``) whose camera sees the end (end A: 0, end B: 1).
        marker_id / beam_marker_id: ArUco ids of the node's marker and of the beam's marker near the end.
        reference: path of the end's stored reference image.
    """

    arm: int
    marker_id: int
    beam_marker_id: int
    reference: Path



def _vision_reference(t: _Table, key: str, where: str, folder: Path) -> Path:
    ref = folder / t.string(key)
    if not ref.is_file():
        raise field_error(f"{where}.{key}", f"names no image file ({str(ref)!r}); run "
                                            "problems/make_beam_insertion_assets.py")
    return ref


def _vision_ends(t: _Table, where: str, folder: Path) -> tuple[VisionEnd, ...]:
    """The ends of a vision phase with ``arm = "both"``: item ``i`` of its marker_id, beam_marker_id, reference."""
    lists = {key: t.raw(key, True) for key in ("marker_id", "beam_marker_id", "reference")}
    for key, raw in lists.items():
        if not isinstance(raw, list) or len(raw) != len(ARM_NAMES):
            what = "image files" if key == "reference" else "integers >= 0"
            raise field_error(f"{where}.{key}", f"must be a list of two {what} (end A, end B) with arm = 'both'; "
                                                f"got {raw!r:.60}")
    ends = []
    for i in range(len(ARM_NAMES)):
        e = _Table({f"{key}[{i}]": raw[i] for key, raw in lists.items()}, where)
        marker_id, beam_marker = (e.integer(f"{key}[{i}]", 0, (0, INT_MAX)) for key in ("marker_id", "beam_marker_id"))
        if beam_marker == marker_id:
            raise field_error(f"{where}.beam_marker_id[{i}]", f"= {beam_marker} is the node's marker_id[{i}]; the "
                                                              "beam's marker must have another id")
        ends.append(VisionEnd(i, marker_id, beam_marker, _vision_reference(e, f"reference[{i}]", where, folder)))
    return tuple(ends)


def vision_fields(t: _Table, where: str, folder: Path) -> dict[str, Any]:
    """A vision phase's :class:`~qprate.tasks.cell_script.PhaseSpec` fields (module doc).

    Args:
        t: the phase's table.
        where: its field name (e.g. ``"phase[1]"``).
        folder: the task script's folder (the reference images are found there).

    Raises:
        TaskScriptError: a malformed or missing field, a reference image that is not there.
    """
    arm = t.string("arm", choices=(*ARM_NAMES, BOTH_ARMS))
    if arm == BOTH_ARMS:
        ends = _vision_ends(t, where, folder)
        single: dict[str, Any] = {"arm": 0, "marker_id": ends[0].marker_id, "beam_marker_id": ends[0].beam_marker_id,
                                  "reference": ends[0].reference, "ends": ends}
    else:
        ref = _vision_reference(t, "reference", where, folder)
        marker_id = int(t.number("marker_id", nonnegative=True, maximum=INT_MAX))
        beam_marker = None if "beam_marker_id" not in t.data else t.integer("beam_marker_id", 0, (0, INT_MAX))
        if beam_marker == marker_id:
            raise field_error(where + ".beam_marker_id", f"= {beam_marker} is the node's marker_id; the beam's "
                                                         "marker must have another id")
        single = {"arm": ARM_NAMES.index(arm), "marker_id": marker_id, "beam_marker_id": beam_marker,
                  "reference": ref}
    return {**single, "gains": tuple(float(g) for g in t.vector("gains", 6, scalar_ok=True)),
            "max_linear": t.number("max_linear", positive=True),
            "max_angular": t.number("max_angular", positive=True),
            "position_tolerance": t.number("position_tolerance", positive=True),
            "angle_tolerance": float(np.deg2rad(t.number("angle_tolerance_deg", positive=True)))}


__all__ = ["BOTH_ARMS", "INT_MAX", "VisionEnd", "vision_fields"]
