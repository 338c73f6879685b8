"""A raw frame as a camera delivers it, with everything needed to reduce it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Frame", "CFA_PATTERNS", "cfa_channel_map"]

#: Bayer patterns by name: the colour (0 R, 1 G, 2 B) of the 2×2 sites
#: (0,0), (0,1), (1,0), (1,1).
CFA_PATTERNS = {
    "RGGB": ((0, 1), (1, 2)),
    "BGGR": ((2, 1), (1, 0)),
    "GRBG": ((1, 0), (2, 1)),
    "GBRG": ((1, 2), (0, 1)),
}


def cfa_channel_map(pattern: str, height: int, width: int) -> np.ndarray:
    """(height, width) array of the colour index (0 R, 1 G, 2 B) of every pixel.

    >>> cfa_channel_map("RGGB", 2, 4).tolist()
    [[0, 1, 0, 1], [1, 2, 1, 2]]
    """
    if pattern not in CFA_PATTERNS:
        raise ValueError(f"unknown CFA pattern {pattern!r}; expected one of {sorted(CFA_PATTERNS)}")
    tile = np.array(CFA_PATTERNS[pattern], dtype=np.uint8)
    return np.tile(tile, ((height + 1) // 2, (width + 1) // 2))[:height, :width]


@dataclass(frozen=True)
class Frame:
    """Raw CFA data and its metadata.

    Attributes
    ----------
    raw : (height, width) uint16 sensor values (DN), CFA mosaic, no processing
    exposure_s : exposure time in seconds, as the camera reports it
    gain : analogue gain (1 = base ISO)
    cfa_pattern : "RGGB", "BGGR", "GRBG" or "GBRG"
    black_level : (2, 2) black level of each CFA site, DN
    white_level : the largest value the sensor delivers (saturation), DN
    rig_time_s : capture start on the rig clock (virtual for simulated rigs)
    wall_time : capture start, seconds since the Unix epoch (wall clock)
    positions : axis positions read back at capture, degrees, by axis name
    camera : the camera's name
    info : further metadata (scene, pose index, …), JSON-serialisable
    """

    raw: np.ndarray
    exposure_s: float
    gain: float
    cfa_pattern: str
    black_level: np.ndarray
    white_level: int
    rig_time_s: float
    wall_time: float
    positions: dict[str, float] = field(default_factory=dict)
    camera: str = "camera"
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        raw = np.asarray(self.raw)
        if raw.ndim != 2 or raw.dtype != np.uint16:
            raise ValueError(f"raw must be a 2-D uint16 array, got {raw.dtype} of shape {raw.shape}")
        if self.cfa_pattern not in CFA_PATTERNS:
            raise ValueError(f"unknown CFA pattern {self.cfa_pattern!r}")
        bl = np.broadcast_to(np.asarray(self.black_level, dtype=np.float64), (2, 2)).copy()
        object.__setattr__(self, "black_level", bl)
        if not (np.isfinite(self.exposure_s) and self.exposure_s > 0):
            raise ValueError(f"exposure_s must be > 0, got {self.exposure_s!r}")
        if not (np.isfinite(self.gain) and self.gain > 0):
            raise ValueError(f"gain must be > 0, got {self.gain!r}")
        if not (0 < int(self.white_level) <= 65535) or np.any(bl >= self.white_level) or np.any(bl < 0):
            raise ValueError(f"need 0 <= black level < white level <= 65535, got {bl.tolist()} and {self.white_level}")

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.raw.shape)

    def channel_map(self) -> np.ndarray:
        """The colour index (0 R, 1 G, 2 B) of every pixel."""
        return cfa_channel_map(self.cfa_pattern, *self.raw.shape)

    def black_map(self) -> np.ndarray:
        """The black level of every pixel (its CFA site's), float64."""
        h, w = self.raw.shape
        return np.tile(self.black_level, ((h + 1) // 2, (w + 1) // 2))[:h, :w]

    def statistics(self) -> dict:
        """Per channel min, max and saturated fraction (raw DN)."""
        cm = self.channel_map()
        out = {}
        for c, name in enumerate("RGB"):
            v = self.raw[cm == c]
            out[name] = {
                "min": int(v.min()),
                "max": int(v.max()),
                "saturated_fraction": float(np.mean(v >= self.white_level)),
            }
        return out
