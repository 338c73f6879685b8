"""The watch-folder camera: frames a (here simulated) vendor program saves
into a folder, through the same raw decoding as every other frame."""

import numpy as np
import pytest

from drivers.clock import VirtualClock
from drivers.errors import CaptureError, ConfigurationError
from drivers.frame import Frame
from drivers.raw import write_dng
from drivers.watchfolder import WatchFolderCamera

KW = {"resolution": (64, 48), "cfa_pattern": "RGGB", "black_level": 256, "white_level": 4095}


def _frame(exposure):
    raw = np.random.default_rng(1).integers(256, 4000, (48, 64)).astype(np.uint16)
    return Frame(raw=raw, exposure_s=exposure, gain=1.0, cfa_pattern="RGGB", black_level=np.full((2, 2), 256.0),
                 white_level=4095, rig_time_s=0.0, wall_time=0.0)


def test_a_saved_frame_is_picked_up_and_old_files_are_not(tmp_path):
    write_dng(_frame(0.01), tmp_path / "old.dng")  # there before: not a new frame
    shots = []

    def vendor(exposure, gain):
        shots.append(exposure)
        write_dng(_frame(exposure), tmp_path / f"IMG_{len(shots):04d}.dng")

    cam = WatchFolderCamera(tmp_path, trigger=vendor, clock=VirtualClock(), **KW)
    cam.connect()
    f = cam.capture(0.02)
    assert f.exposure_s == 0.02 and f.info["source_file"].endswith("IMG_0001.dng") and f.raw.shape == (48, 64)
    assert cam.capture(0.04).info["source_file"].endswith("IMG_0002.dng")


def test_the_exposure_the_file_reports_is_verified(tmp_path):
    cam = WatchFolderCamera(tmp_path, trigger=lambda e, g: write_dng(_frame(0.5), tmp_path / "a.dng"),
                            clock=VirtualClock(), **KW)
    cam.connect()
    with pytest.raises(CaptureError, match=r"exposure 0.5 s instead of the 0.02 s asked"):
        cam.capture(0.02)


def test_no_file_a_broken_file_and_a_missing_folder(tmp_path):
    clock = VirtualClock()
    cam = WatchFolderCamera(tmp_path, timeout_s=5.0, clock=clock, **KW)
    cam.connect()
    with pytest.raises(CaptureError, match="no new raw file appeared in .* within 5 s"):
        cam.capture(0.01)
    (tmp_path / "cut.dng").write_bytes(b"II*\0" + b"\0" * 100)  # a half-written or broken file
    with pytest.raises(CaptureError, match="never became a readable raw file"):
        cam.capture(0.01)
    with pytest.raises(ConfigurationError, match="does not exist"):
        WatchFolderCamera(tmp_path / "nope", **KW).connect()


def test_a_trigger_command_that_fails(tmp_path):
    import sys

    cam = WatchFolderCamera(tmp_path, trigger=[sys.executable, "-c", "import sys; sys.exit('no camera on USB')"],
                            clock=VirtualClock(), **KW)
    cam.connect()
    with pytest.raises(CaptureError, match="exited 1: no camera on USB"):
        cam.capture(0.01)
