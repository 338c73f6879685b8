"""A ChArUco calibration board: its layout, as OpenCV's aruco module builds it.

Shared by the calibration (gonio.calibration.boards), which detects it, and the
simulator, which prints it on the sample holder (simulator.board).
"""

from __future__ import annotations

from dataclasses import dataclass

from gonio.base.errors import InputError

__all__ = ["BoardSpec"]


@dataclass(frozen=True)
class BoardSpec:
    """``squares_x`` × ``squares_y`` chessboard squares of ``square_m``, ArUco
    markers of ``marker_m`` from the OpenCV predefined ``dictionary``."""

    squares_x: int = 5
    squares_y: int = 5
    square_m: float = 0.009
    marker_m: float = 0.0065
    dictionary: str = "DICT_4X4_50"

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def opencv(self):
        """The cv2.aruco.CharucoBoard this describes."""
        import cv2

        if not (self.dictionary.startswith("DICT_") and hasattr(cv2.aruco, self.dictionary)):
            raise InputError("--board-dictionary", f"{self.dictionary!r} is not an OpenCV ArUco dictionary (e.g. "
                             "DICT_4X4_50, DICT_5X5_100)")
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        # a ChArUco board has a marker in every other square, each a different one of the dictionary's: a board
        # with more (100000,100000 asked for 5e9) is not one OpenCV can detect (it failed with a SystemError after
        # the whole capture), so it is refused here, before anything is captured or allocated
        markers, have = self.squares_x * self.squares_y // 2, int(d.bytesList.shape[0])
        if markers > have:
            raise InputError("--board-squares", f"{self.squares_x},{self.squares_y} needs {markers:,} markers; "
                             f"{self.dictionary} has {have}: use fewer squares or a larger dictionary (e.g. "
                             "DICT_4X4_1000)")
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)
