"""Write the assets of the beam-insertion task (deterministic textures; rendered reference views).

* ``models/textures/aruco_4x4_50_id1.png`` and ``_id2.png``: the ArUco targets of nodes A and
  B (:func:`qprate.multiarm.beam_insertion.marker_texture`, 320 x 320 px 8-bit grey);
* ``problems/tasks/beam_node_a_ref.png`` and ``beam_node_b_ref.png``: the left and right
  wrist-camera views (RGB, ``camera.width`` x ``camera.height`` of the task script) with the
  beam grasped at the pre-insertion pose
  (:func:`qprate.multiarm.beam_insertion.render_references`): the stored images the vision
  phases servo to.

Run from anywhere: ``python problems/tasks/make_beam_insertion_assets.py``. The textures
must exist before the scene compiles, so they are written first.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))  # this checkout's qprate, before any installed copy


def main() -> None:
    """Write the textures, then render and write the reference images."""
    from qprate.multiarm import beam_insertion as bi
    from qprate.tasks import load_beam_task

    for marker_id in bi.MARKER_IDS:
        path = bi.texture_path(marker_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), bi.marker_texture(marker_id))
        print(f"wrote {path}")
    task = load_beam_task(HERE / "beam_insertion.toml")
    images = bi.render_references(*task.camera_size)
    for label, image in zip(bi.NODE_LABELS, images, strict=True):
        path = HERE / f"beam_node_{label}_ref.png"
        cv2.imwrite(str(path), image[:, :, ::-1])
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
