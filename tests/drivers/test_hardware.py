"""The hardware back end assembles real drivers from a rig file: here a GRBL
board (its emulator on a pseudo-terminal), a watch-folder camera fed by a
stand-in vendor tool, and a light on the board's PWM output — commissioned
with gonio rig and gonio capture as a user would, in one process and across
several (the board outlives each command, as a real one does)."""

import subprocess
import sys
from pathlib import Path

import pytest

from gonio.cli.main import main
from gonio.rigs.rigfile import load_rig, resolve_rig
from simulator.grbl_emulator import DEFAULT_SETTINGS, GrblEmulator
from tests.helpers import GONIO4_320

SHOOT = Path(__file__).with_name("fakes") / "vendor_shoot.py"


FORK = {**DEFAULT_SETTINGS, 30: 1000.0, 103: 88.889, 113: 1800.0, 123: 50.0, 133: 360.0}


def _rig(tmp_path, port, camera_type="watch-folder", light="grbl-pwm", homing=True):
    text = resolve_rig(GONIO4_320).read_text()
    text = text.replace('backend = "sim"', 'backend = "hardware"').replace('scene = "../../../gonio/data/rigs/gonio4-scene.toml"\n', "")
    (tmp_path / "incoming").mkdir(exist_ok=True)
    text += f'''
[controller]
type = "grbl"
port = "{port}"
homing = {"true" if homing else "false"}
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
    # a 4-axis fork (grblHAL): the light on A; 5 s of machine time per status poll, so that the
    # real driver's 5 Hz polling on the wall clock (the hardware back end's) ends homing and moves in a few polls
    with GrblEmulator(settings=FORK, axes="XYZA", step_s=5.0) as emu:
        yield emu


def _gonio(*args, cwd=None):
    """A command in a process of its own, as a user runs them one after the other."""
    r = subprocess.run([sys.executable, "-P", "-m", "gonio", *args], capture_output=True, text=True, timeout=120,
                       cwd=cwd)
    return r.returncode, r.stdout, r.stderr


def test_commission_a_grbl_rig_with_a_watch_folder_camera(tmp_path, board, capsys):
    rig = _rig(tmp_path, board.port)
    assert main(["rig", "status", "--rig", rig]) == 0
    assert "controller: GRBL 1.1h (1.1h.20190830:), axes X Y Z A" in capsys.readouterr().out
    # near the switches, so the wall-clock polling of real hardware stays short
    assert main(["capture", "--rig", rig, "--at", "yaw=178,light=168", "--exposure", "0.01",
                 "-o", str(tmp_path / "f.dng")]) == 0
    from drivers.raw import read_raw

    f = read_raw(tmp_path / "f.dng")  # the rig stamps the stage's read-back on a real camera's frame
    assert f.positions["yaw"] == pytest.approx(178.0, abs=1e-3) and f.positions["light"] == pytest.approx(168.0, abs=1e-3)
    assert "$H" in board.lines and any(ln.startswith("G90 G53 G1 X-2.000") for ln in board.lines)
    assert any(ln.startswith("M3 S") for ln in board.lines)  # the light on the PWM output
    # the rig clock counts from the command's start, not the machine's boot (time.monotonic)
    out = capsys.readouterr().out
    assert 0.0 <= f.rig_time_s < 60.0 and f"rig clock {f.rig_time_s:.3f} s" in out


@pytest.mark.slow
def test_homed_in_one_command_still_homed_in_the_next(tmp_path, board):
    """rig home, then rig move in a second process: the board kept its
    position through the second connect's soft reset, the state file says it
    was homed there, so the move goes without homing again."""
    rig = _rig(tmp_path, board.port)
    code, out, err = _gonio("rig", "home", "--rig", rig)
    assert code == 0, err
    assert board.lines.count("$H") == 1 and (tmp_path / "hw.state.json").is_file()
    code, out, err = _gonio("rig", "move", "--rig", rig, "yaw=170", "light=160")
    assert code == 0, err
    assert "homing first" not in out and "position kept from the last command" in out
    assert board.lines.count("$H") == 1 and "  yaw = 170.0000 deg" in out
    board.power_cycle()  # the board lost power: locked again, so the next command homes
    code, out, err = _gonio("rig", "move", "--rig", rig, "yaw=172")
    assert code == 0, err
    assert "homing first" in out and board.lines.count("$H") == 2


@pytest.mark.slow
def test_a_zero_declared_in_one_command_holds_in_the_next(tmp_path):
    """homing = false: rig zero … light=40, then rig move light=60 in a second
    process works (it used to say "homing first…" and then that the rig has no
    home switches: the zero lived in one process only)."""
    with GrblEmulator(settings={**FORK, 20: 0.0, 22: 0.0}, axes="XYZA", step_s=5.0) as emu:
        rig = _rig(tmp_path, emu.port, homing=False)
        Path(rig).write_text(Path(rig).read_text().replace('"22" = 1', '"22" = 0'))
        code, out, err = _gonio("rig", "move", "--rig", rig, "light=60")
        assert code == 2 and "homing first" not in out and "gonio rig zero" in err  # nothing declared yet
        code, out, err = _gonio("rig", "zero", "--rig", rig, "yaw=0", "tilt=0", "spin=0", "light=40")
        assert code == 0, err
        code, out, err = _gonio("rig", "move", "--rig", rig, "light=60")
        assert code == 0, err
        assert "homing first" not in out and "  light = 60.0000 deg" in out and "$H" not in emu.lines
        assert emu.physical("A") == pytest.approx(20.0, abs=0.012)  # 20 degrees from where it was declared 40


def test_a_stock_three_axis_board_under_a_four_axis_rig_file_is_refused(tmp_path, capsys):
    with GrblEmulator(settings={**DEFAULT_SETTINGS, 30: 1000.0}, axes="XYZ") as emu:
        rig = _rig(tmp_path, emu.port)
        assert main(["rig", "status", "--rig", rig]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1
        assert "the board has 3 axes (X Y Z" in err and "lacks A; the rig file maps light to A" in err
        assert "grblHAL" in err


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
    rig = open_rig(load_rig(Path(__file__).parents[2] / "docs" / "rigs" / "grbl-sphere.toml"))
    assert [a.spec.letter for a in rig.stage.axes.values()] == ["X"]  # fits a stock three-axis board
    assert rig.stage.state_file.name == "grbl-sphere.state.json" and rig.stage.state_file.parent.name == "rigs"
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
