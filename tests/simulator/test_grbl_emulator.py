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


# ------------------------------------------------------------ jogging (GRBL 1.1's $J=)
# From GRBL 1.1h (github.com/gnea/grbl): system.c runs $J= only in Idle or Jog (error:8); gcode.c requires its F
# (error:22, not modal), allows only G90/G91, G20/G21 and G53 besides the axis words (error:16; an S or T is an
# unused word, error:36), leaves the parser's modes alone and keeps only the target as the parser's position;
# jog.c refuses a target past the travel with error:15 and no alarm, and starts the motion at once in the state
# Jog (no auto cycle start); protocol.c keeps G-code out while jogging (error:9), takes a feed hold or a jog
# cancel (serial.c: 0x85 only in Jog) as a deceleration to rest that stays Jog and then flushes the planner and
# returns to Idle with the parser at the position (SUSPEND_JOG_CANCEL); mc_reset during the jog or its
# deceleration is ALARM:3. doc/markdown/jogging.md: jogs queue in sequence; a feed hold at Idle suspends the board.

JOG_SETTINGS = {0: 10, 20: 0, 22: 0, 100: 88.889, 101: 88.889, 102: 88.889, 110: 1800.0, 111: 1200.0,
                112: 1200.0, 120: 50.0, 121: 50.0, 122: 50.0, 130: 360.0, 131: 340.0, 132: 10.0}


@pytest.fixture
def jog_board():
    """A board on a virtual clock, not homed, soft limits off: machine time is the clock's."""
    from drivers.clock import VirtualClock

    clock = VirtualClock()
    with GrblEmulator(settings=JOG_SETTINGS, clock=clock) as emu:
        link = SerialLink(emu.port, name="grbl")
        link.open()
        link.write(b"\x18")
        assert [link.read_line(2.0) for _ in range(2)] == ["", BANNER]
        yield emu, link, clock
        link.close()


def _poll(link) -> str:
    link.write(b"?")
    return link.read_line(2.0)


def test_a_jog_runs_at_once_in_the_jog_state_on_the_trapezoid_and_leaves_the_parser_alone(jog_board):
    emu, link, clock = jog_board
    assert link.exchange("$J=G91X-20F600", 2.0) == "ok"
    assert _poll(link) == "<Jog|MPos:0.000,0.000,0.000|FS:0,0>"  # running at once (no cycle-start window)
    clock.sleep(0.5)  # the ramp: 0.2 s at 50 units/s² over 1 unit, then 10 units/s
    assert _poll(link) == "<Jog|MPos:-4.000,0.000,0.000|FS:600,0>"
    assert link.exchange("G1X0F100", 2.0) == "error:9"  # G-code is locked out while jogging
    assert link.exchange("$J=G91X-5F600", 2.0) == "ok"  # queued: from the first jog's target
    clock.sleep(10.0)
    assert _poll(link) == "<Idle|MPos:-25.000,0.000,0.000|FS:0,0>"
    assert link.exchange("G1X-1", 2.0) == "error:22"  # the jogs' F was not modal
    assert link.exchange("G1X-1F6000", 2.0) == "ok"  # and their G91 not either: X-1 is absolute
    _poll(link)
    clock.sleep(5.0)
    assert _poll(link).startswith("<Idle|MPos:-1.000,0.000,0.000")
    assert link.exchange("$J=G91Y-40F99999", 2.0) == "ok"  # capped by $111: 20 units/s, after a 0.4 s ramp
    clock.sleep(1.0)
    assert _poll(link) == "<Jog|MPos:-1.000,-16.000,0.000|FS:1200,0>"
    assert link.exchange("$J=G91Y-1S100F600", 2.0) == "error:36"  # an S is an unused word in a jog
    clock.sleep(5.0)
    assert _poll(link).startswith("<Idle|MPos:-1.000,-40.000,")
    for refused, code in (("$J=X-2", 22), ("$J=G0X-2F100", 16), ("$J=G4P1X-2F100", 16), ("$J=M3X-2F100", 16),
                          ("$JX-2F100", 3)):
        assert link.exchange(refused, 2.0) == f"error:{code}", refused
    assert emu.lines[-1] == "$JX-2F100"


@pytest.mark.parametrize("stop", [b"\x85", b"!"])
def test_a_jog_cancel_or_a_feed_hold_decelerates_the_jog_to_idle_and_keeps_the_position(jog_board, stop):
    emu, link, clock = jog_board
    assert link.exchange("$J=G91X-20F600", 2.0) == "ok"
    assert link.exchange("$J=G91X-5F600", 2.0) == "ok"  # queued behind it: flushed by the cancel
    clock.sleep(1.0)  # 1 unit of ramp, 8 at 10 units/s
    link.write(stop + b"?")  # (the report shows the stop was taken before the clock moves on)
    assert link.read_line(2.0) == "<Jog|MPos:-9.000,0.000,0.000|FS:600,0>"  # still Jog, not Hold
    clock.sleep(0.1)  # down the ramp at 50 units/s²: 10·0.1 − 25·0.01
    assert _poll(link) == "<Jog|MPos:-9.750,0.000,0.000|FS:300,0>"
    link.write(b"~")  # a cycle start does not resume a jog being cancelled
    clock.sleep(0.1)  # at rest after v/a = 0.2 s, v²/2a = 1 unit on
    assert _poll(link) == "<Idle|MPos:-10.000,0.000,0.000|FS:0,0>"
    clock.sleep(5.0)
    assert _poll(link) == "<Idle|MPos:-10.000,0.000,0.000|FS:0,0>" and emu.physical("X") == pytest.approx(-10.0)
    assert link.exchange("$J=G91X1F600", 2.0) == "ok"  # from where it stopped (the parser synced to it)
    clock.sleep(2.0)
    assert _poll(link).startswith("<Idle|MPos:-9.000,")
    link.write(b"\x18")  # at rest: the reset keeps the position, no alarm
    assert [link.read_line(2.0) for _ in range(2)] == ["", BANNER]
    assert _poll(link).startswith("<Idle|MPos:-9.000,")


def test_a_jog_cancel_outside_a_jog_does_nothing_and_a_feed_hold_at_idle_suspends(jog_board):
    emu, link, clock = jog_board
    assert link.exchange("G1X-100F600", 2.0) == "ok"
    _poll(link)
    clock.sleep(1.0)
    link.write(b"\x85?")  # serial.c: 0x85 acts only in Jog
    assert link.read_line(2.0).startswith("<Run|")
    assert link.exchange("$J=G91X1F100", 2.0) == "error:8"  # no jog during a cycle
    clock.sleep(20.0)
    assert _poll(link).startswith("<Idle|MPos:-100.000,")
    link.write(b"!?")  # a hold at Idle: a completed hold (jogging.md: "inadvertently suspending Grbl")
    assert link.read_line(2.0).startswith("<Hold:0|MPos:-100.000,")
    assert link.exchange("$J=G91X1F100", 2.0) == "error:8"
    link.write(b"~?")
    assert link.read_line(2.0).startswith("<Idle|MPos:-100.000,")
    assert link.exchange("$J=G91X1F100", 2.0) == "ok"


def test_a_reset_during_a_jog_or_its_deceleration_is_alarm_3_and_loses_the_position(jog_board):
    emu, link, clock = jog_board
    for cancel in (b"", b"\x85"):
        assert link.exchange("$J=G91X-20F600", 2.0) == "ok"
        clock.sleep(1.0)
        if cancel:
            link.write(cancel + b"?")
            assert link.read_line(2.0).startswith("<Jog|")
            clock.sleep(0.1)  # still decelerating
        link.write(b"\x18")
        assert [link.read_line(2.0) for _ in range(4)] == ["ALARM:3", "", BANNER, LOCK]
        assert not emu.homed
        assert link.exchange("$J=G91X1F600", 2.0) == "error:8"  # the alarm lock
        link.write_line("$X")
        assert _until_ok(link) == (["[MSG:Caution: Unlocked]"], "ok")


def test_a_jog_past_the_travel_is_refused_without_an_alarm(board):
    """Soft limits on ($20=1, after homing): machine space is [-$13x, 0]; jog.c answers error:15 and moves
    nothing, where a G1 line to the same target would be ALARM:2."""
    emu, link = board
    _homed(link)
    assert link.exchange("$J=G90G53X10F600", 2.0) == "error:15"
    assert link.exchange("$J=G91X-400F600", 2.0) == "error:15"
    assert _poll(link).startswith("<Idle|MPos:-1.000,-1.000,-1.000")  # no alarm, nothing moved
    assert link.exchange("$J=G53X-100F600", 2.0) == "ok"
    assert _poll(link).startswith("<Jog|")
    assert emu.homed and emu.state == "Jog"
