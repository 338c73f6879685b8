"""The GRBL emulator speaks GRBL 1.1 through a real pseudo-terminal: what a
driver will meet, checked line by line (the emulator's own tests)."""

import pytest

from drivers.serialio import SerialLink
from simulator.grbl_emulator import GrblEmulator


@pytest.fixture
def board():
    with GrblEmulator() as emu:
        link = SerialLink(emu.port, name="grbl")
        link.open()  # pyserial flushes what arrived before: the start-up banner
        link.write(b"\x18")  # a soft reset prints it again (what a driver does on connect)
        yield emu, link
        link.close()


def _until_ok(link, timeout=2.0):
    out = []
    while True:
        line = link.read_line(timeout)
        if line == "ok" or line.startswith(("error:", "ALARM:")):
            return out, line
        out.append(line)


def test_banner_alarm_lock_and_unlock(board):
    emu, link = board
    assert link.read_line(2.0) == "Grbl 1.1h ['$' for help]"
    assert link.read_line(2.0) == "[MSG:'$H'|'$X' to unlock]"  # homing enabled, not homed yet
    assert link.exchange("G1 X-1 F100", 2.0) == "error:9"  # locked
    link.write_line("$X")
    assert _until_ok(link) == (["[MSG:Caution: Unlocked]"], "ok")


def test_settings_homing_moves_and_status(board):
    emu, link = board
    link.read_line(2.0), link.read_line(2.0)  # banner, lock message
    link.write_line("$$")
    lines, end = _until_ok(link)
    assert end == "ok" and "$22=1" in lines and "$130=360.000" in lines
    assert link.exchange("$H", 2.0) == "ok" and emu.homed
    assert link.exchange("G90 G1 X-10.000 Y-5.000 F600.0", 2.0) == "ok"
    link.write(b"?")
    first = link.read_line(2.0)
    assert first.startswith("<Run|MPos:-1.789,-0.894,0.000")  # 600/min for 0.2 s: 2 units along the path
    for _ in range(10):
        link.write(b"?")
        last = link.read_line(2.0)
    assert last.startswith("<Idle|MPos:-10.000,-5.000,0.000")
    assert emu.lines[-1] == "G90 G1 X-10.000 Y-5.000 F600.0"


def test_soft_limit_alarm_feed_missing_and_hold(board):
    emu, link = board
    link.read_line(2.0), link.read_line(2.0)
    link.exchange("$H", 2.0)
    assert link.exchange("G1 X-10", 2.0) == "error:22"  # no feed rate yet
    assert link.exchange("G1 X5 F100", 2.0) == "ALARM:2"  # outside [-360, 0]
    link.write(b"?")
    assert link.read_line(2.0).startswith("<Alarm|")
    link.write_line("$X")
    _until_ok(link)
    link.exchange("G1 X-100 F600", 2.0)
    link.write(b"!?")
    assert link.read_line(2.0).startswith("<Hold:0|")
    link.write(b"~?")
    assert link.read_line(2.0).startswith("<Run|")


def test_reset_while_moving_and_faults(board):
    emu, link = board
    link.read_line(2.0), link.read_line(2.0)
    link.exchange("$H", 2.0)
    link.exchange("G1 X-100 F600", 2.0)
    link.write(b"\x18")
    assert link.read_line(2.0) == "ALARM:3" and not emu.homed
    assert link.read_line(2.0).startswith("Grbl 1.1h")
    assert link.read_line(2.0) == "[MSG:'$H'|'$X' to unlock]"  # position lost: locked until homed
    emu.push("[MSG:unexpected]")
    assert link.read_line(2.0) == "[MSG:unexpected]"
    emu.trip_hard_limit()
    assert link.read_line(2.0) == "ALARM:1"
