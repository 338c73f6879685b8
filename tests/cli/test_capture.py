"""gonio capture end to end on both simulated rigs, and its bad input."""

import numpy as np
import pytest
import rawpy

from gonio.cli.main import main


@pytest.mark.parametrize("rig, at", [("sim:gonio4", "yaw=-15,light=60"), ("sim:sphere", None)])
def test_capture_writes_a_dng_rawpy_opens(capsys, tmp_path, rig, at):
    out, png = tmp_path / "f.dng", tmp_path / "f.png"
    argv = ["capture", "--rig", rig, "--exposure", "0.01", "-o", str(out), "--png", str(png)]
    if at:
        argv += ["--at", at]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "R: min" in text and "saturated" in text and "preview:" in text
    with rawpy.imread(str(out)) as r:
        raw = r.raw_image_visible.copy()
        assert r.white_level == 4095
    assert raw.max() > 300  # something lit is in view at the rig's home pose
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if at:
        assert "yaw=-15.000" in text and "light=60.000" in text


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--rig", "sim:gonio4", "--at", "roll=3"], "no axis 'roll'"),
        (["--rig", "sim:gonio4", "--at", "light=3"], "minimum separation"),
        (["--rig", "sim:gonio4", "--at", "tilt=120"], "outside its limits"),
        (["--rig", "sim:hexapod"], "no bundled rig"),
        (["--rig", "sim:gonio4", "--exposure", "100"], "outside the camera's"),
        (["--rig", "sim:gonio4", "--scene", "{tmp}/missing.toml"], "no such file; give the path of a scene"),
    ],
)
def test_bad_input_one_line_exit_2_nothing_written(capsys, tmp_path, extra, words):
    out = tmp_path / "f.dng"
    argv = ["capture", "--exposure", "0.002", "-o", str(out)] + [a.format(tmp=tmp_path) for a in extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err
    assert not out.exists()


def test_bad_pose_syntax_is_an_argument_error(capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["capture", "--rig", "sim:gonio4", "--at", "yaw", "--exposure", "0.01", "-o", str(tmp_path / "x.dng")])
    assert e.value.code == 2 and "AXIS=DEG" in capsys.readouterr().err


def test_capture_is_repeatable(capsys, tmp_path):
    a, b = tmp_path / "a.dng", tmp_path / "b.dng"
    for p in (a, b):
        assert main(["capture", "--rig", "sim:gonio4", "--exposure", "0.003", "-o", str(p)]) == 0
    with rawpy.imread(str(a)) as ra, rawpy.imread(str(b)) as rb:
        assert np.array_equal(ra.raw_image_visible, rb.raw_image_visible)
