"""Write the assets of the beam-insertion task (deterministic textures; rendered reference views).

Into the data folder ``DIR`` (default: the package data folder ``qprate/data`` of this
checkout, where qprate reads them from):

* ``DIR/models/textures/aruco_4x4_50_id1.png`` and ``_id2.png``: the ArUco targets of nodes A
  and B (:func:`qprate.multiarm.beam_insertion.marker_texture`, 320 x 320 px 8-bit grey);
* ``DIR/models/textures/aruco_4x4_50_id3.png`` and ``_id4.png``: the beam's own markers near
  ends A and B (:data:`qprate.tasks.cell_vision.BEAM_MARKER_IDS`, the same kind of texture),
  on the fiducial tabs of ``models/scenes/beam.xml``;
* ``DIR/tasks/beam_node_a_ref.png`` and ``beam_node_b_ref.png``: the left and right
  wrist-camera views (RGB, ``camera.width`` x ``camera.height`` of the shipped task script
  ``beam_insertion.toml``) with the beam grasped at the pre-insertion pose
  (:func:`qprate.multiarm.beam_insertion.render_references`): the stored images the vision
  phases servo to (each shows its node's marker and the beam's marker near that end).

Run from anywhere: ``python problems/make_beam_insertion_assets.py [--out DIR]``. The
textures are written first; the views are rendered with the scene files and textures of the
models folder qprate loads (:func:`qprate.resources.models_dir`), so with the default ``DIR``
they show the textures just written.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import cv2

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # this checkout's qprate, before any installed copy
#: The package data folder of this checkout.
DEFAULT_OUT = HERE.parent / "qprate" / "data"


def main(argv: Sequence[str] | None = None) -> int:
    """Write the textures, then render and write the reference images; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help="data folder to write into (default: qprate/data of this checkout)")
    out: Path = parser.parse_args(argv).out

    from qprate.multiarm import beam_insertion as bi
    from qprate.resources import task_file
    from qprate.tasks import load_beam_task
    from qprate.tasks.cell_vision import BEAM_MARKER_IDS

    textures = out / "models" / "textures"
    textures.mkdir(parents=True, exist_ok=True)
    for marker_id in (*bi.MARKER_IDS, *BEAM_MARKER_IDS):
        path = textures / bi.texture_path(marker_id).name
        cv2.imwrite(str(path), bi.marker_texture(marker_id))
        print(f"wrote {path}")
    task = load_beam_task(task_file("beam_insertion"))
    images = bi.render_references(*task.camera_size)
    tasks = out / "tasks"
    tasks.mkdir(parents=True, exist_ok=True)
    for label, image in zip(bi.NODE_LABELS, images, strict=True):
        path = tasks / f"beam_node_{label}_ref.png"
        cv2.imwrite(str(path), image[:, :, ::-1])
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
