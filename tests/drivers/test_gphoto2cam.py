"""The gphoto2 camera driver against a stand-in gphoto2 program."""

import sys
from pathlib import Path

import pytest

from drivers.errors import CaptureError, Disconnected, LimitViolation
from drivers.gphoto2cam import Gphoto2Camera, parse_choices, shutter_seconds

FAKE = [sys.executable, str(Path(__file__).with_name("fakes") / "gphoto2")]
KW = {"resolution": (64, 48), "cfa_pattern": "RGGB", "black_level": 256, "white_level": 4095}


def test_shutter_speeds_parse():
    assert shutter_seconds("1/250") == pytest.approx(0.004) and shutter_seconds("30") == 30.0
    assert shutter_seconds("2.5s") == 2.5 and shutter_seconds("bulb") is None
    assert parse_choices("Label: x\nChoice: 0 1/4000\nChoice: 1 1/2000\n") == ["1/4000", "1/2000"]


def test_capture_sets_speed_and_iso_and_decodes_the_raw():
    cam = Gphoto2Camera(program=FAKE, **KW)
    cam.connect()
    try:
        assert cam.speeds["1/125"] == pytest.approx(0.008) and "bulb" not in cam.speeds
        f = cam.capture(1 / 125, gain=4.0)
        assert f.exposure_s == pytest.approx(0.008) and f.gain == 4.0
        assert f.info["shutterspeed"] == "1/125" and f.info["iso"] == 400 and f.raw.shape == (48, 64)
        with pytest.raises(LimitViolation, match=r"0.01 s is not a shutter speed.*nearest are 0.00?8 s, 0.0166"):
            cam.capture(0.01)
    finally:
        cam.close()


def test_no_camera_and_a_hung_camera(monkeypatch):
    monkeypatch.setenv("FAKE_GPHOTO2", "absent")
    with pytest.raises(Disconnected, match="no camera answers"):
        Gphoto2Camera(program=FAKE, **KW).connect()
    monkeypatch.setenv("FAKE_GPHOTO2", "busy")
    with pytest.raises(CaptureError, match="did not finish .* within 0.5 s"):
        Gphoto2Camera(program=FAKE, timeout_s=0.5, **KW).connect()


def test_each_capture_decodes_its_own_download():
    """The second capture returns the second file gphoto2 downloaded, not the first one again: the
    fake writes each DNG with the shutter speed set, so two speeds tell the files apart."""
    cam = Gphoto2Camera(program=FAKE, **KW)
    cam.connect()
    try:
        first = cam.capture(1 / 125, gain=1.0)
        second = cam.capture(1 / 30, gain=2.0)
        assert first.exposure_s == pytest.approx(1 / 125)
        assert second.exposure_s == pytest.approx(1 / 30) and second.gain == 2.0
        assert second.info["shutterspeed"] == "1/30" and second.info["iso"] == 200
    finally:
        cam.close()
