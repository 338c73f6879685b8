"""The Camera contract (drivers.devices.Camera)."""

import numpy as np
import pytest

from drivers.errors import LimitViolation, NotConnected


def test_capture_metadata_complete(camera_factory):
    cam, clock = camera_factory()
    t0 = clock.now()
    f = cam.capture(0.004, 2.0, info={"pose_index": 7})
    w, h = cam.resolution
    assert f.raw.shape == (h, w) and f.raw.dtype == np.uint16
    assert f.exposure_s == 0.004 and f.gain == 2.0
    assert f.cfa_pattern == cam.cfa_pattern and f.white_level == cam.white_level
    assert np.array_equal(f.black_level, cam.black_level)
    assert f.rig_time_s == t0 and f.wall_time > 1.6e9
    # (read-back positions are the rig's to stamp, not the camera's: gonio.rigs.rig.Rig.capture)
    assert all(isinstance(v, float) for v in f.positions.values())
    assert f.info["pose_index"] == 7
    assert clock.now() >= t0 + 0.004  # exposing takes rig time
    assert f.raw.max() <= cam.white_level


def test_out_of_range_requests_capture_nothing(camera_factory):
    cam, clock = camera_factory()
    t0 = clock.now()
    lo, hi = cam.exposure_range
    for e in (lo / 2, hi * 2, float("nan")):
        with pytest.raises(LimitViolation, match="nothing captured"):
            cam.capture(e)
    with pytest.raises(LimitViolation, match="gain"):
        cam.capture(0.01, cam.gain_range[1] * 2)
    assert clock.now() == t0
    cam.close()
    with pytest.raises(NotConnected):
        cam.capture(0.01)
