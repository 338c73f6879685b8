"""The GRBL emulator speaks GRBL 1.1 through a real pseudo-terminal: what a
driver will meet, checked line by line against what GRBL 1.1h's source
prints (report.c, protocol.c, limits.c) — the emulator's own tests."""

import pytest

from drivers.serialio import SerialLink
from simulator.grbl_emulator import GrblEmulator

BANNER = "Grbl 1.1h ['$' for help]"
LOCK = "[MSG:'$H'|'$X' to unlock]"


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


def _silent(link) -> bool:
    """Nothing arrives within 50 ms (the one wall-clock wait these tests make, where silence is the point)."""
    try:
        link.read_line(0.05)
    except Exception:  # noqa: BLE001 - DeviceTimeout: what silence looks like
        return True
    return False


def _homed(link):
    """Past the banner and lock, homed: the common start of the motion tests."""
    assert [link.read_line(2.0) for _ in range(3)] == ["", BANNER, LOCK]
    link.write_line("$H")
    link.write(b"?")
    while link.read_line(2.0) != "ok":
        link.write(b"?")
    assert link.read_line(2.0).startswith("<Idle|")  # the reply to the last poll, after the ok


def test_every_reset_prints_an_empty_line_then_the_banner_then_the_lock(board):
    emu, link = board
    # report_init_message: "\r\nGrbl 1.1h ['$' for help]\r\n"; homing enabled and not homed: locked
    assert [link.read_line(2.0) for _ in range(3)] == ["", BANNER, LOCK]
    assert link.last_received == b"\r\nGrbl 1.1h ['$' for help]\r\n[MSG:'$H'|'$X' to unlock]\r\n"
    assert link.exchange("G1 X-1 F100", 2.0) == "error:9"  # locked
    link.write_line("$X")
    assert _until_ok(link) == (["[MSG:Caution: Unlocked]"], "ok")
    link.write(b"\x18")  # idle and unlocked: the reset keeps the position and prints no lock
    assert [link.read_line(2.0) for _ in range(2)] == ["", BANNER]
    link.write(b"?")
    assert link.read_line(2.0).startswith("<Idle|MPos:0.000,0.000,0.000")


def test_build_info_and_settings(board):
    emu, link = board
    [link.read_line(2.0) for _ in range(3)]
    link.write_line("$I")
    assert _until_ok(link) == (["[VER:1.1h.20190830:]", "[OPT:V,15,128]"], "ok")
    link.write_line("$$")
    lines, end = _until_ok(link)
    assert end == "ok" and "$22=1" in lines and "$130=360.000" in lines and "$25=500.000" in lines


def test_homing_takes_machine_time_and_leaves_the_axes_pulled_off(board):
    """GRBL's cycle (Z, then X and Y) from where the axes stand, at the seek
    rate capped by $11x; afterwards MPos is -$27 (the pull-off) on each axis."""
    emu, link = board
    [link.read_line(2.0) for _ in range(3)]
    emu.settings.update({25: 3000.0, 24: 60.0, 26: 0.0, 27: 2.0, 110: 600.0, 111: 600.0, 112: 600.0})
    emu.phys.update({"X": -100.0, "Y": -40.0, "Z": -10.0})
    # Z: 10 at 600/min, pull 2 at 600, locate 2 at 60, pull 2 at 600; then X, Y: 100 at 600 (seek 3000 capped), …
    per_cycle = 2 / 10 + 2 / 1 + 2 / 10
    duration = emu.homing_duration()
    assert duration == pytest.approx(10 / 10 + per_cycle + 100 / 10 + per_cycle)
    link.write_line("$H")
    polls, last = 0, ""
    while True:
        link.write(b"?")
        polls += 1
        line = link.read_line(2.0)
        if line == "ok":
            break
        last = line
        assert line.startswith("<Home|")
    # one poll per step_s of the cycle, and the one answered by the ok that was already on its way
    assert abs((polls - 1) - duration / emu.step_s) <= 1.01
    assert last == "<Home|MPos:-2.000,-2.000,-2.000|FS:0,0>"  # the deferred report, then the ok
    assert emu.homed and emu.physical("X") == -2.0


def test_a_homing_cycle_that_finds_no_switch_fails_and_resets(board):
    emu, link = board
    [link.read_line(2.0) for _ in range(3)]
    emu.disconnect_switch("X")
    link.write_line("$H")
    lines = []
    while not lines or lines[-1] != LOCK:
        link.write(b"?")
        lines.append(link.read_line(2.0))
    assert lines[-5:] == ["ALARM:9", "ok", "", BANNER, LOCK] and not emu.homed  # $H's ok after the abort


def test_a_reset_while_homing_is_alarm_6(board):
    emu, link = board
    [link.read_line(2.0) for _ in range(3)]
    emu.phys["X"] = -300.0
    link.write_line("$H")
    link.write(b"?")
    assert link.read_line(2.0).startswith("<Home|")
    link.write(b"\x18")
    assert [link.read_line(2.0) for _ in range(5)] == ["ALARM:6", "ok", "", BANNER, LOCK]


def test_a_move_is_idle_until_its_cycle_starts_then_runs(board):
    emu, link = board
    _homed(link)
    assert link.exchange("G90 G1 X-12.000 Y-5.000 F600.0", 2.0) == "ok"
    link.write(b"?")  # answered before the planner starts the cycle: still idle, where it was
    assert link.read_line(2.0).startswith("<Idle|MPos:-1.000,-1.000,-1.000")
    # then GRBL's trapezoid: the path accelerates at the most no axis's $12x (50) allows, up to 600/min, for
    # the 0.2 s of machine time one poll stands for
    norm = (11**2 + 4**2) ** 0.5
    a, v = 50.0 * norm / 11, 10.0
    s = v * v / (2 * a) + v * (0.2 - v / a)  # the ramp (v/a = 0.188 s), then 0.012 s at the rate
    link.write(b"?")
    assert link.read_line(2.0).startswith(f"<Run|MPos:{-1 - 11 / norm * s:.3f},{-1 - 4 / norm * s:.3f},-1.000|FS:600")
    for _ in range(10):
        link.write(b"?")
        last = link.read_line(2.0)
    assert last.startswith("<Idle|MPos:-12.000,-5.000,-1.000")
    assert emu.lines[-1] == "G90 G1 X-12.000 Y-5.000 F600.0"


def test_a_soft_limit_is_critical_gets_its_ok_after_the_reset_and_keeps_the_position(board):
    emu, link = board
    _homed(link)
    assert link.exchange("G1 X-10", 2.0) == "error:22"  # no feed rate yet
    link.write_line("G1 X5 F100")  # outside [-360, 0]
    assert [link.read_line(2.0) for _ in range(2)] == ["ALARM:2", "[MSG:Reset to continue]"]
    link.write(b"?")
    link.write_line("$X")
    assert _silent(link)  # the critical loop: no status report, no reply to a line
    link.write(b"\x18")  # the refused line's ok comes now, after the reset, before the banner
    assert [link.read_line(2.0) for _ in range(4)] == ["ok", "", BANNER, LOCK]
    link.write_line("$X")
    assert _until_ok(link) == (["[MSG:Caution: Unlocked]"], "ok")
    assert emu.homed  # "Machine position retained"


def test_a_hard_limit_is_critical_and_loses_the_position(board):
    emu, link = board
    _homed(link)
    link.exchange("G1 X-100 F600", 2.0)
    link.write(b"??")
    link.read_line(2.0), link.read_line(2.0)
    emu.trip_hard_limit()
    assert [link.read_line(2.0) for _ in range(2)] == ["ALARM:1", "[MSG:Reset to continue]"]
    link.write(b"?")
    assert _silent(link)
    link.write(b"\x18")
    assert [link.read_line(2.0) for _ in range(3)] == ["", BANNER, LOCK]
    assert not emu.homed


def test_hold_reset_and_reset_while_moving(board):
    emu, link = board
    _homed(link)
    link.exchange("G1 X-100 F600", 2.0)
    link.write(b"??")
    link.read_line(2.0), link.read_line(2.0)
    link.write(b"!?")
    assert link.read_line(2.0).startswith("<Hold:0|")
    link.write(b"\x18")  # a reset in a completed hold keeps the position: no alarm
    assert [link.read_line(2.0) for _ in range(2)] == ["", BANNER]
    assert emu.homed
    link.exchange("G1 X-200 F600", 2.0)
    link.write(b"??")
    link.read_line(2.0), link.read_line(2.0)
    link.write(b"\x18")
    assert [link.read_line(2.0) for _ in range(4)] == ["ALARM:3", "", BANNER, LOCK] and not emu.homed
    emu.push("[MSG:unexpected]")
    assert link.read_line(2.0) == "[MSG:unexpected]"


def test_power_cycle_zeroes_the_reported_position_where_the_axes_stand(board):
    emu, link = board
    _homed(link)
    link.exchange("G1 X-30 F6000", 2.0)
    for _ in range(10):
        link.write(b"?")
        link.read_line(2.0)
    assert emu.physical("X") == -30.0
    emu.power_cycle()
    assert [link.read_line(2.0) for _ in range(3)] == ["", BANNER, LOCK]
    link.write(b"?")
    assert link.read_line(2.0).startswith("<Alarm|MPos:0.000,0.000,0.000")
    assert emu.physical("X") == -30.0 and not emu.homed


def test_a_stock_board_has_three_axes_a_fork_more(board):
    emu, link = board
    [link.read_line(2.0) for _ in range(3)]
    link.write(b"?")
    assert link.read_line(2.0).count(",") == 2 + 1  # MPos x,y,z and FS a,b
    with GrblEmulator(axes="XYZA", settings={100: 1, 101: 1, 102: 1, 103: 1}) as fork:
        other = SerialLink(fork.port, name="grbl")
        other.open()
        other.write(b"?")
        assert other.read_line(2.0).startswith("<Alarm|MPos:0.000,0.000,0.000,0.000|")
        other.close()


def test_on_the_rigs_clock_the_board_moves_in_rig_time_polled_or_not():
    """With the rig's clock (the sim-grbl back end) a block runs in rig time: 3 s after its cycle started the
    axis is where GRBL's trapezoid has it after 3 s, however few polls came between (without a clock one poll
    is step_s), and the trajectory between reports is there for the camera; a feed hold stops it at that
    instant."""
    from drivers.clock import VirtualClock

    clock = VirtualClock()
    with GrblEmulator(settings={0: 10, 20: 0, 22: 0, 110: 600.0, 120: 20.0, 130: 360.0}, clock=clock) as emu:
        link = SerialLink(emu.port, name="grbl")
        link.open()
        link.write(b"\x18")
        try:
            assert [link.read_line(2.0) for _ in range(2)] == ["", BANNER]
            assert link.exchange("G90 G1 X-100.000 F600.0", 2.0) == "ok"
            link.write(b"?")
            assert link.read_line(2.0).startswith("<Idle|MPos:0.000")  # the cycle starts after this poll
            t0 = clock.now()
            clock.sleep(3.0)
            link.write(b"?")
            # 10 units/s at 20 units/s²: 0.5 s of ramp (2.5 units), then 2.5 s at the rate
            assert link.read_line(2.0).startswith("<Run|MPos:-27.500,0.000,0.000|FS:600,")
            assert emu.position_at(t0 + 0.25)["X"] == pytest.approx(-0.625)  # on the ramp: a t²/2
            assert emu.moving_between(t0 + 1.0, t0 + 1.1) and not emu.moving_between(t0 - 1.0, t0)
            clock.sleep(1.0)
            link.write(b"!")
            link.write(b"?")
            assert link.read_line(2.0).startswith("<Hold:0|MPos:-37.500")
            clock.sleep(5.0)
            link.write(b"?")
            assert link.read_line(2.0).startswith("<Hold:0|MPos:-37.500")  # held where the hold came
            assert emu.position_at(clock.now())["X"] == pytest.approx(-37.5)
        finally:
            link.close()
