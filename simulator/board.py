"""A ChArUco calibration board on the sample holder (scene table ``[board]``).

::

    [board]
    squares_x = 5              # chessboard squares across and down
    squares_y = 5
    square_m = 0.009           # square side, metres
    marker_m = 0.0065          # ArUco marker side, metres
    dictionary = "DICT_4X4_50" # an OpenCV predefined ArUco dictionary
    white = 0.9                # albedo of the paper and of the white squares
    black = 0.04               # albedo of the ink
    poses = [[0, 0, 0, 0, 0, 0.01], ...]  # optional: a board held in front of the sample

The board is printed centred on the flat sample, as OpenCV's
``CharucoBoard.generateImage`` draws it: board point (X, Y, 0) (OpenCV's
board frame: origin at a corner, x along the first row, y down the columns, z
into the board) is the sample-local point (X - Lx/2, Ly/2 - Y, 0), so the
board seen from the front is not mirrored. Around it the holder is the white
paper.

With ``poses`` the board is not printed on the sample but held in front of it
(how a rig without a sample stage, the sphere, is calibrated): each pose is
a rotation vector (deg) and a translation (m) taking OpenCV's board frame to
the world, and the camera's k-th capture (its ``pose_index``) sees pose
k mod len(poses), lit by the light, in front of whatever else is in view. The texture is drawn at 40 texels per millimetre and box-filtered to
about a pixel's footprint, standing in for the pixel's area integral at
pixel-centre sampling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gonio.base.errors import InputError
from gonio.rigs.board import BoardSpec

__all__ = ["Board", "board_from_table"]

_KEYS = {"squares_x", "squares_y", "square_m", "marker_m", "dictionary", "white", "black", "poses"}


@dataclass(frozen=True)
class Board(BoardSpec):
    """A printed board: the layout, and the albedo of paper and ink."""

    white: float = 0.9
    black: float = 0.04
    poses: tuple = ()  # held boards: (rx, ry, rz deg, x, y, z m) each

    def held(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) of held pose k: world point = R · board point + t."""
        import cv2

        p = self.poses[k % len(self.poses)]
        return cv2.Rodrigues(np.radians(np.asarray(p[:3], dtype=np.float64)))[0], np.asarray(p[3:], dtype=np.float64)

    def texture(self, texels_per_m: float = 40_000.0, blur_m: float = 1.5e-4) -> np.ndarray:
        """Albedo image of the board, float64, row 0 at board Y = 0."""
        import cv2

        lx, ly = self.size_m
        w, h = int(round(lx * texels_per_m)), int(round(ly * texels_per_m))
        img = self.opencv().generateImage((w, h), marginSize=0, borderBits=1).astype(np.float64) / 255.0
        k = max(1, int(round(blur_m * texels_per_m))) | 1  # odd: an even box is centred half a texel off
        img = cv2.blur(img, (k, k))
        return self.black + (self.white - self.black) * img

    def albedo(self, x, y, tex: np.ndarray) -> np.ndarray:
        """Albedo at sample-local points (x, y) (metres, arrays): the board's
        texture inside it, white paper outside."""
        lx, ly = self.size_m
        h, w = tex.shape
        u = (np.asarray(x) + lx / 2) / lx * w
        v = (ly / 2 - np.asarray(y)) / ly * h
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        iu = np.clip(u.astype(np.intp), 0, w - 1)
        iv = np.clip(v.astype(np.intp), 0, h - 1)
        return np.where(inside, tex[iv, iu], self.white)


def board_from_table(source: str, t) -> Board:
    import cv2

    for k in t:
        if k not in _KEYS:
            raise InputError(source, f"unknown key; allowed: {', '.join(sorted(_KEYS))}", field=f"[board].{k}")
    vals = {**Board().__dict__, **dict(t)}
    for k in ("squares_x", "squares_y"):
        v = vals[k]
        if isinstance(v, bool) or not isinstance(v, int) or v < 3:
            raise InputError(source, f"expected an integer >= 3, got {v!r}", field=f"[board].{k}")
    for k in ("square_m", "marker_m", "white", "black"):
        v = vals[k]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
            raise InputError(source, f"expected a number > 0, got {v!r}", field=f"[board].{k}")
    if vals["marker_m"] >= vals["square_m"]:
        raise InputError(source, "the marker must be smaller than the square", field="[board].marker_m")
    if not (vals["black"] < vals["white"] <= 1):
        raise InputError(source, "expected 0 < black < white <= 1", field="[board].white")
    d = vals["dictionary"]
    if not (isinstance(d, str) and d.startswith("DICT_") and hasattr(cv2.aruco, d)):
        raise InputError(source, f"{d!r} is not an OpenCV ArUco dictionary (e.g. DICT_4X4_50, DICT_5X5_100)",
                         field="[board].dictionary")
    poses = vals["poses"]
    if not (isinstance(poses, list | tuple) and all(
            isinstance(q, list | tuple) and len(q) == 6
            and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in q)
            for q in poses)):
        raise InputError(source, "expected a list of [rx, ry, rz, x, y, z] (deg, m) poses", field="[board].poses")
    return Board(int(vals["squares_x"]), int(vals["squares_y"]), float(vals["square_m"]), float(vals["marker_m"]),
                 d, float(vals["white"]), float(vals["black"]), tuple(tuple(float(x) for x in q) for q in poses))
