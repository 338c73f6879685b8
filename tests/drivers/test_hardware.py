"""The hardware back end assembles real drivers from a rig file: here a GRBL
board (its emulator on a pseudo-terminal), a watch-folder camera fed by a
stand-in vendor tool, and a light on the board's PWM output — commissioned
with gonio rig and gonio capture as a user would."""

import sys
from pathlib import Path

import pytest

from gonio.cli.main import main
from gonio.rigs.rigfile import resolve_rig
from simulator.grbl_emulator import DEFAULT_SETTINGS, GrblEmulator
from gonio.rigs.rigfile import load_rig

SHOOT = Path(__file__).with_name("fakes") / "vendor_shoot.py"


def _rig(tmp_path, port, camera_type="watch-folder", light="grbl-pwm"):
    text = resolve_rig("sim:gonio4").read_text()
    text = text.replace('backend = "sim"', 'backend = "hardware"').replace('scene = "gonio4-scene.toml"\n', "")
    (tmp_path / "incoming").mkdir(exist_ok=True)
    text += f'''
[controller]
type = "grbl"
port = "{port}"
[controller.settings]
"22" = 1
[controller.axes.yaw]
letter = "X"
[controller.axes.tilt]
letter = "Y"
[controller.axes.spin]
letter = "Z"
[controller.axes.light]
letter = "A"
[controller.camera]
type = "{camera_type}"
folder = "{tmp_path / 'incoming'}"
trigger = ["{sys.executable}", "{SHOOT}", "{tmp_path / 'incoming'}", "{{exposure}}"]
[controller.light]
type = "{light}"
'''
    p = tmp_path / "hw.toml"
    p.write_text(text)
    return str(p)


@pytest.fixture
def board():
    with GrblEmulator(settings={**DEFAULT_SETTINGS, 30: 1000.0}, axes="XYZA") as emu:
        yield emu


def test_commission_a_grbl_rig_with_a_watch_folder_camera(tmp_path, board, capsys):
    rig = _rig(tmp_path, board.port)
    assert main(["rig", "status", "--rig", rig]) == 0
    assert "controller: GRBL 1.1h" in capsys.readouterr().out
    # near the switches, so the wall-clock polling of real hardware stays short
    assert main(["capture", "--rig", rig, "--at", "yaw=178,light=168", "--exposure", "0.01",
                 "-o", str(tmp_path / "f.dng")]) == 0
    from drivers.raw import read_raw

    f = read_raw(tmp_path / "f.dng")  # the rig stamps the stage's read-back on a real camera's frame
    assert f.positions["yaw"] == pytest.approx(178.0, abs=1e-3) and f.positions["light"] == pytest.approx(168.0, abs=1e-3)
    assert "$H" in board.lines and any(ln.startswith("G90 G1 X-2.000") for ln in board.lines)
    assert any(ln.startswith("M3 S") for ln in board.lines)  # the light on the PWM output


def test_bad_controller_tables_name_the_key(tmp_path, board, capsys):
    rig = _rig(tmp_path, board.port, camera_type="webcam")
    assert main(["rig", "status", "--rig", rig]) == 2
    assert "[controller.camera].type: 'webcam'" in capsys.readouterr().err
    rig = _rig(tmp_path, "/dev/does-not-exist")
    assert main(["rig", "status", "--rig", rig]) == 2
    assert "cannot open /dev/does-not-exist" in capsys.readouterr().err


def test_the_documented_example_rig_files_are_valid():
    from gonio.rigs.rig import open_rig

    rig = open_rig(load_rig(Path(__file__).parents[2] / "docs" / "rigs" / "grbl-gonio4.toml"))  # builds, does not connect
    assert type(rig.stage).__name__ == "GrblStage" and type(rig.camera).__name__ == "WatchFolderCamera"
    assert rig.stage.ctl.link.url == "hwgrep://1a86:7523" and rig.stage.expected_settings[100] == 160.0
    rig = open_rig(load_rig(Path(__file__).parents[2] / "docs" / "rigs" / "smc100-gonio4.toml"))
    assert type(rig.stage).__name__ == "Smc100Stage" and type(rig.camera).__name__ == "Gphoto2Camera"
    assert type(rig.light).__name__ == "SerialRelayLight" and sorted(a.address for a in rig.stage.axes.values()) \
        == [1, 2, 3, 4]


@pytest.mark.parametrize("edit, words", [
    (lambda t: t.replace('type = "grbl"', 'type = "tinyg"'), "[controller].type: 'tinyg'"),
    (lambda t: t.replace('[controller.axes.spin]\nletter = "Z"', '[controller.axes.spin]\nletter = "Q"'),
     "[controller.axes.spin].letter"),
    (lambda t: t.replace('"22" = 1', '"x22" = 1'), "[controller.settings]"),
    (lambda t: t.replace('type = "grbl-pwm"', 'type = "torch"'), "[controller.light].type: 'torch'"),
    (lambda t: t.replace('trigger = [', 'trigger = "shoot" #['), "[controller.camera].trigger"),
])
def test_each_bad_controller_key_is_named(tmp_path, board, capsys, edit, words):
    rig = _rig(tmp_path, board.port)
    Path(rig).write_text(edit(Path(rig).read_text()))
    assert main(["rig", "status", "--rig", rig]) == 2
    assert words in capsys.readouterr().err


def test_bad_rig_command_arguments(tmp_path, board, capsys):
    rig = _rig(tmp_path, board.port)
    assert main(["rig", "move", "--rig", rig, "yaw10"]) == 2
    assert "expected AXIS=DEG" in capsys.readouterr().err
    assert main(["rig", "move", "--rig", rig, "roll=3"]) == 2
    assert "no axis 'roll'" in capsys.readouterr().err
