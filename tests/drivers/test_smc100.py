"""The SMC100 driver against its emulator through a pseudo-terminal, and the
emulator's own protocol, byte by byte."""

import pytest

from drivers.clock import VirtualClock
from drivers.errors import DeviceError, DeviceTimeout, LimitViolation, NotHomed
from drivers.serialio import SerialLink
from drivers.smc100 import Smc100AxisSpec, Smc100Bus, Smc100Stage, parse_state
from simulator.smc100_emulator import Smc100Emulator

SPECS = [Smc100AxisSpec("yaw", 1, -170.0, 170.0, 20.0, 80.0), Smc100AxisSpec("light", 2, -170.0, 170.0, 20.0, 80.0)]


@pytest.fixture
def chain():
    clock = VirtualClock()
    with Smc100Emulator(addresses=(1, 2), clock=clock) as emu:
        stage = Smc100Stage(Smc100Bus(emu.port, clock=clock, timeout_s=1.0), SPECS)
        stage.connect()
        yield emu, stage, clock
        stage.close()


def test_the_emulator_speaks_the_protocol():
    clock = VirtualClock()
    with Smc100Emulator(addresses=(1,), clock=clock) as emu:
        with SerialLink(emu.port, terminator=b"\r\n") as link:
            assert link.exchange("1TS", 1.0) == "1TS00000A"  # not referenced from reset
            link.write_line("1PA10")
            assert link.exchange("1TE", 1.0) == "1TEH"  # not allowed while not referenced
            link.write_line("1OR")
            assert link.exchange("1TS", 1.0) == "1TS00001E"  # homing
            clock.sleep(1.0)
            assert link.exchange("1TS", 1.0) == "1TS000032"  # ready from homing
            link.write_line("1PA200")
            assert link.exchange("1TE", 1.0) == "1TEG"  # outside the software limits
            link.write_line("1PA1.5")
            assert link.exchange("1TS", 1.0) == "1TS000028"  # moving
            clock.sleep(1.0)
            assert link.exchange("1TP", 1.0) == "1TP1.50000"
            assert link.exchange("1TS", 1.0) == "1TS000033"
    assert parse_state("1TS000033", 1) == (0, "33")
    with pytest.raises(ValueError, match="unknown controller state"):
        parse_state("1TS0000ZZ", 1)
    with pytest.raises(ValueError, match="not a TS reply"):
        parse_state("2TS000033", 1)


def test_home_then_move_both_axes(chain):
    emu, stage, clock = chain
    assert not stage.is_homed
    with pytest.raises(NotHomed):
        stage.move({"yaw": 10.0})
    stage.home()
    assert stage.is_homed and stage.positions() == {"yaw": 0.0, "light": 0.0}
    t0 = clock.now()
    pos = stage.move({"yaw": 40.0, "light": -20.0})
    assert pos == pytest.approx({"yaw": 40.0, "light": -20.0})
    assert clock.now() - t0 == pytest.approx(40.0 / 20.0, abs=0.25)  # the slower axis's time
    assert "1PA40.00000" in emu.lines and "2PA-20.00000" in emu.lines


def test_limits_refused_before_sending_and_a_refusal_explained(chain):
    emu, stage, _ = chain
    stage.home()
    n = len(emu.lines)
    with pytest.raises(LimitViolation):
        stage.move({"yaw": 171.0})
    assert not any("PA" in ln for ln in emu.lines[n:])  # no motion command sent
    emu.controllers[1].high = 50.0  # the controller's own limit is tighter than the rig file's
    with pytest.raises(DeviceError, match="displacement out of limits"):
        stage.move({"yaw": 60.0})


def test_end_of_run_no_reply_and_garbage(chain):
    emu, stage, _ = chain
    stage.home()
    stage.move({"yaw": 100.0}, wait=False)
    emu.end_of_run(1)
    with pytest.raises(DeviceError, match="end of run.*positive end of run"):
        stage.axes["yaw"].wait(30.0)
    assert not stage.axes["yaw"].is_homed
    emu.garble_next()  # a read-only query is retried once
    assert stage.axes["light"].position() == pytest.approx(0.0)
    emu.garble_next(2)
    with pytest.raises(DeviceError, match="is not its answer"):
        stage.axes["light"].position()
    emu.mute()
    with pytest.raises(DeviceTimeout, match=r"no complete reply.*sent b'2TP\\r\\n'"):
        stage.bus.link.timeout_s = 0.02
        stage.axes["light"].position()
