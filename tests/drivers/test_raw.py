"""Frames to DNG and back through rawpy (LibRaw), bit-exact, with metadata."""

import numpy as np
import pytest
import rawpy

from drivers.frame import Frame, cfa_channel_map
from drivers.raw import read_raw, write_dng


def frame(pattern="RGGB", h=40, w=60):
    rng = np.random.default_rng(2)
    return Frame(raw=rng.integers(0, 4096, (h, w)).astype(np.uint16), exposure_s=1 / 3, gain=2.0, cfa_pattern=pattern,
                 black_level=[[256, 257], [258, 259]], white_level=4095, rig_time_s=12.5, wall_time=1.8e9,
                 positions={"yaw": 1.25, "light": -30.0}, camera="simcam", info={"pose_index": 4})


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_dng_round_trip_through_rawpy(tmp_path, pattern):
    f = frame(pattern)
    p = write_dng(f, tmp_path / "f.dng")
    with rawpy.imread(str(p)) as r:  # LibRaw itself, not our reader
        assert np.array_equal(r.raw_image_visible, f.raw)
        assert r.white_level == 4095
        desc = r.color_desc.decode()
        assert "".join(desc[c] for c in r.raw_pattern.reshape(-1)) == pattern
        black = [r.black_level_per_channel[c] for c in r.raw_pattern.reshape(-1)]
        assert black == [256, 257, 258, 259]
        assert r.other.shutter_speed == pytest.approx(1 / 3, rel=1e-6)
    g = read_raw(p)
    assert np.array_equal(g.raw, f.raw) and g.cfa_pattern == pattern
    assert np.array_equal(g.black_level, f.black_level) and g.white_level == 4095
    assert g.exposure_s == f.exposure_s and g.gain == 2.0 and g.rig_time_s == 12.5
    assert g.positions == f.positions and g.info == f.info and g.camera == "simcam"
    assert [x.name for x in tmp_path.iterdir()] == ["f.dng"]  # no temporary left behind


def test_reading_garbage_is_a_clear_error(tmp_path):
    p = tmp_path / "x.dng"
    p.write_bytes(b"this is not a raw file" * 10)
    with pytest.raises(ValueError, match="not a raw file LibRaw can read"):
        read_raw(p)


def test_frame_validation():
    with pytest.raises(ValueError, match="uint16"):
        Frame(np.zeros((4, 4)), 0.1, 1.0, "RGGB", 0, 4095, 0.0, 0.0)
    with pytest.raises(ValueError, match="black level"):
        Frame(np.zeros((4, 4), np.uint16), 0.1, 1.0, "RGGB", 5000, 4095, 0.0, 0.0)
    with pytest.raises(ValueError, match="exposure"):
        Frame(np.zeros((4, 4), np.uint16), 0.0, 1.0, "RGGB", 0, 4095, 0.0, 0.0)
    assert cfa_channel_map("GBRG", 2, 2).tolist() == [[1, 2], [0, 1]]
    s = frame().statistics()
    assert set(s) == {"R", "G", "B"} and 0 <= s["G"]["saturated_fraction"] <= 1
