"""A stand-in for a camera vendor's command-line tool: 'shoots' by saving a
DNG of the given exposure into the watch folder (argv: folder exposure)."""

import sys
import time
from pathlib import Path

import numpy as np

from drivers.frame import Frame
from drivers.raw import write_dng

folder, exposure = Path(sys.argv[1]), float(sys.argv[2])
raw = np.random.default_rng(5).integers(256, 4000, (240, 320)).astype(np.uint16)
write_dng(Frame(raw=raw, exposure_s=exposure, gain=1.0, cfa_pattern="RGGB", black_level=np.full((2, 2), 256.0),
                white_level=4095, rig_time_s=0.0, wall_time=time.time()), folder / f"IMG_{time.time_ns()}.dng")
