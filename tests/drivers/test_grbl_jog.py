"""A stop while the board jogs (GRBL 1.1's ``$J=``: a pendant, another program, or an operator at the port):
the position is kept, as GRBL keeps it through a jog cancel, and not lost to a reset in motion (ALARM:3).

The board is simulator/grbl_emulator.py's, which runs GRBL 1.1h's jogging (its own tests, in
tests/simulator/test_grbl_emulator.py, check it against the firmware's source): a jog runs at once in the state
Jog; a feed hold or a jog cancel decelerates it at the axes' acceleration, the state staying Jog until the axes
are at rest and then Idle with the position kept; a soft reset before then is a reset in motion, ALARM:3."""

import pytest

from drivers.clock import VirtualClock
from drivers.grbl import GrblAxisSpec, GrblController, GrblStage
from simulator.grbl_emulator import GrblEmulator

SPECS = [GrblAxisSpec("yaw", "X", -180.0, 180.0, 30.0, 50.0, 0.0),
         GrblAxisSpec("light", "Y", -170.0, 170.0, 20.0, 50.0, 0.0)]
SETTINGS = {0: 10, 20: 1, 22: 1, 100: 88.889, 101: 88.889, 102: 88.889, 110: 1800.0, 111: 1200.0, 112: 1200.0,
            120: 50.0, 121: 50.0, 122: 50.0, 130: 360.0, 131: 340.0, 132: 10.0}


@pytest.fixture
def jogging():
    clock = VirtualClock()
    with GrblEmulator(settings=SETTINGS, clock=clock) as emu:
        stage = GrblStage(GrblController(emu.port, clock=clock, timeout_s=2.0), SPECS)
        stage.connect()
        stage.home()
        yield emu, stage, clock
        stage.close()


def test_a_stop_during_a_jog_keeps_the_position(jogging):
    """A jog of the yaw axis at 10 deg/s, stopped after 1 s: the board ends Idle where the axis stopped, still
    homed, with no alarm; the stage reads that position and moves on without homing again. A stop that reset
    the board while the jog still ran (a soft reset for a jog cancel, or not waiting for the jog to decelerate)
    would be a reset in motion: ALARM:3, the position lost."""
    emu, stage, clock = jogging
    ctl = stage.ctl
    start = stage.positions()["yaw"]
    ctl.command("$J=G91 X-50 F600")
    clock.sleep(1.0)
    assert ctl.poll().state == "Jog"
    stage.stop()
    assert emu.state == "Idle" and emu.homed and "ALARM:3" not in ctl.messages
    assert ctl.alarm is None and stage.is_homed
    here = stage.positions()["yaw"]
    assert here == pytest.approx(emu.physical("X") + stage.axes["yaw"].zero, abs=2e-3)
    assert start - 12.0 < here < start - 9.0  # 1 s at 10 deg/s, and the deceleration
    clock.sleep(1.0)
    assert stage.positions()["yaw"] == pytest.approx(here, abs=2e-3)  # at rest
    assert stage.move({"yaw": here + 5.0})["yaw"] == pytest.approx(here + 5.0, abs=0.012)


def test_a_stop_waits_as_long_as_the_board_takes_to_decelerate():
    """A heavy arm's gentle acceleration ($120 = 0.5 deg/s²): a jog at 10 deg/s takes v/a = 20 s to come to
    rest after the hold, 100 deg on. The stop waits that long (its wait scaled by the board's own $11x/$12x, not
    a fixed count of polls), so the reset that follows finds the axes at rest: no ALARM:3, still homed."""
    clock = VirtualClock()
    with GrblEmulator(settings={**SETTINGS, 120: 0.5}, clock=clock) as emu:
        stage = GrblStage(GrblController(emu.port, clock=clock, timeout_s=2.0), SPECS)
        stage.connect()
        stage.home()
        start = stage.positions()["yaw"]
        stage.ctl.command("$J=G91 X-300 F600")
        clock.sleep(22.0)  # 20 s of ramp (100 deg), 2 s at 10 deg/s
        assert stage.ctl.poll().state == "Jog"
        t0 = clock.now()
        stage.stop()
        assert 20.0 <= clock.now() - t0 < 25.0  # the deceleration, and a poll or two
        assert emu.state == "Idle" and emu.homed and stage.ctl.alarm is None and stage.is_homed
        assert stage.positions()["yaw"] == pytest.approx(start - 220.0, abs=2e-3)  # 120 deg, and v²/2a = 100
        stage.close()
