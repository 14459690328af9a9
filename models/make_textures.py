"""Write the fiducial texture of ``qprate/data/models/textures/`` (deterministic: same bytes on every run).

``aruco_4x4_50_id0.png``: ArUco marker id 0 of ``cv2.aruco.DICT_4X4_50`` (6 x 6 cells: the
4 x 4 code bits inside a one-cell black border), ``CELL_PX`` pixels per cell, surrounded by
a white margin of ``MARGIN_CELLS`` cells on every side. The image is square,
``(6 + 2 MARGIN_CELLS) CELL_PX`` pixels wide, 8-bit greyscale, and is shown unflipped on the
face of ``qprate/data/models/scenes/fiducial.xml``, which scales it so that the black square (the
marker's outer corners) is 0.08 m wide: with ``MARGIN_CELLS = 1.5`` the whole face is
``0.08 * 9 / 6 = 0.12`` m wide.

Run from anywhere: ``python models/make_textures.py [--out DIR]`` (default: the package data
folder ``qprate/data/models/textures`` of this checkout).
"""

from __future__ import annotations

import argparse
import zlib
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

#: ArUco dictionary and marker id of the target.
DICTIONARY = cv2.aruco.DICT_4X4_50
MARKER_ID = 0
#: Marker cells per side (4 code bits + 2 border cells).
MARKER_CELLS = 6
#: Pixels per cell.
CELL_PX = 40
#: White margin around the black square [cells].
MARGIN_CELLS = 1.5

#: File name of the texture.
FILE_NAME = "aruco_4x4_50_id0.png"
#: The shipped texture (in the package data of this checkout).
OUT = Path(__file__).resolve().parents[1] / "qprate" / "data" / "models" / "textures" / FILE_NAME


def marker_image() -> np.ndarray:
    """The texture: ``(N, N)`` uint8, marker ``MARKER_ID`` with its white margin."""
    side = MARKER_CELLS * CELL_PX
    dictionary = cv2.aruco.getPredefinedDictionary(DICTIONARY)
    marker = cv2.aruco.generateImageMarker(dictionary, MARKER_ID, side, borderBits=1)
    margin = round(MARGIN_CELLS * CELL_PX)
    return np.pad(marker, margin, mode="constant", constant_values=255)


def _png(image: np.ndarray) -> bytes:
    """Encode an 8-bit greyscale image as PNG bytes with no timestamp or other metadata."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")

    height, width = image.shape
    header = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 0, 0, 0, 0])
    raw = b"".join(b"\x00" + image[i].tobytes() for i in range(height))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")


def main(argv: Sequence[str] | None = None) -> int:
    """Write the texture file into ``--out`` (default the folder of :data:`OUT`); return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT.parent,
                        help="output folder (default: qprate/data/models/textures of this checkout)")
    out: Path = parser.parse_args(argv).out
    out.mkdir(parents=True, exist_ok=True)
    image = marker_image()
    path = out / FILE_NAME
    path.write_bytes(_png(np.ascontiguousarray(image, dtype=np.uint8)))
    print(f"wrote {path} ({image.shape[1]} x {image.shape[0]} px)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
