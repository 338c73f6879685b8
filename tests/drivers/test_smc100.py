"""The SMC100 driver against its emulator through a pseudo-terminal, and the
emulator's own protocol, byte by byte."""

import pytest

from drivers.clock import VirtualClock
from drivers.errors import DeviceError, DeviceTimeout, LimitViolation, NotHomed
from drivers.serialio import SerialLink
from drivers.smc100 import Smc100AxisSpec, Smc100Bus, Smc100Stage, parse_state, reply_value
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
    with Smc100Emulator(addresses=(1,), clock=clock) as emu, SerialLink(emu.port, terminator=b"\r\n") as link:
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
        emu.positioner_error(1, 0x00A0)  # wrong ESP stage and following error: four hex digits
        assert link.exchange("1TS", 1.0) == "1TS00A010"  # not referenced, ESP stage error
    assert parse_state("1TS000033", 1) == (0, "33")
    assert parse_state("1TS02000A", 1) == (0x0200, "0A") and parse_state("12TS00a03D", 12) == (0x00A0, "3D")
    with pytest.raises(ValueError, match="unknown controller state"):
        parse_state("1TS0000ZZ", 1)
    with pytest.raises(ValueError, match="asked controller 1 .* but controller 2 answered"):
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
    with pytest.raises(DeviceError, match=r"positioner error 0x0002 \(positive end of run\): .*home it"):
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


@pytest.fixture
def chain_1_12():
    """Controllers 1 and 12 on one chain: 1 is a prefix of 12's digits."""
    clock = VirtualClock()
    specs = [Smc100AxisSpec("yaw", 1, -170.0, 170.0, 20.0, 80.0), Smc100AxisSpec("light", 12, -170.0, 170.0, 20.0, 80.0)]
    with Smc100Emulator(addresses=(1, 12), clock=clock) as emu:
        stage = Smc100Stage(Smc100Bus(emu.port, clock=clock, timeout_s=1.0), specs)
        stage.connect()
        stage.home()
        stage.move({"yaw": 5.0, "light": 7.0})
        yield emu, stage
        stage.close()


def test_a_reply_from_another_address_is_refused(chain_1_12):
    emu, stage = chain_1_12
    yaw, light = stage.axes["yaw"], stage.axes["light"]
    assert yaw.position() == pytest.approx(5.0) and light.position() == pytest.approx(7.0)
    emu.answer_as(1, 12)  # once: a read-only query is asked again, and the retry gets controller 1's answer
    n = len(emu.lines)
    assert yaw.position() == pytest.approx(5.0)
    assert emu.lines[n:] == ["1TP", "1TP"]
    emu.answer_as(1, 12, n=2)  # twice: refused, naming both addresses and the line received
    with pytest.raises(DeviceError, match=r"asked controller 1 \('1TP'\) but controller 12 answered: "
                       r"'12TP7\.00000'.*same address"):
        yaw.position()
    emu.answer_as(1, 12, n=2)
    with pytest.raises(DeviceError, match=r"asked controller 1 \('1TS'\) but controller 12 answered: '12TS000033'"):
        yaw.is_moving()
    assert yaw.position() == pytest.approx(5.0) and light.position() == pytest.approx(7.0)


def test_the_reply_address_is_all_its_digits_read_as_a_number():
    assert reply_value("12TP7.00000", 12, "TP") == "7.00000"
    assert reply_value("01TP7.00000", 1, "TP") == "7.00000"  # a zero-padded echo is controller 1's
    for reply, asked, got in (("12TP7.00000", 1, 12), ("1TP7.00000", 12, 1), ("21TP7.00000", 2, 21),
                              ("2TP7.00000", 21, 2)):
        with pytest.raises(ValueError, match=rf"asked controller {asked} .* but controller {got} answered"):
            reply_value(reply, asked, "TP")
    with pytest.raises(ValueError, match="is not its answer"):
        reply_value("1TE@", 1, "TP")
    with pytest.raises(ValueError, match="is not its answer"):
        reply_value("TP7.00000", 1, "TP")


@pytest.mark.parametrize("bits, words, state", [
    (0x0010, "short circuit detection", "disable from moving"),
    (0x0020, "following error", "disable from moving"),
    (0x0200, "80 W output power exceeded", "disable from moving"),
    (0x00A0, "wrong ESP stage; following error", "not referenced, ESP stage error"),
    (0x010C, "DC voltage too low; RMS current limit; peak current limit", "disable from moving"),
])
def test_a_positioner_error_during_a_move_is_read_in_hex_and_named(chain, bits, words, state):
    emu, stage, clock = chain
    stage.home()
    yaw = stage.axes["yaw"]
    yaw.move_to(100.0, wait=False)
    clock.sleep(1.0)
    emu.positioner_error(1, bits)
    with pytest.raises(DeviceError, match=rf"positioner error 0x{bits:04X} \({words}\): ") as e:
        yaw.wait(30.0)
    assert e.value.state == f"{state} ({words})"
    assert yaw.position() == pytest.approx(20.0)  # stopped where the fault found it


def test_a_following_error_disables_the_motor_and_a_reconnect_enables_it(chain):
    emu, stage, clock = chain
    stage.home()
    stage.move({"yaw": 100.0}, wait=False)
    clock.sleep(1.0)
    emu.positioner_error(1, 0x0020)
    with pytest.raises(DeviceError, match=r"following error\): the stage could not follow .* motor is disabled: "
                       "close and connect the stage again"):
        stage.axes["yaw"].wait(30.0)
    assert stage.axes["yaw"].is_homed  # DISABLE keeps the reference
    with pytest.raises(DeviceError, match="command not allowed in DISABLE state"):
        stage.move({"yaw": 30.0})
    stage.close()
    stage.connect()  # MM1: READY again
    assert stage.move({"yaw": 30.0})["yaw"] == pytest.approx(30.0)


class _FaultAt(VirtualClock):
    """A virtual clock that calls ``fault`` once, when time passes ``t``
    (a fault in the middle of a wait of the driver's)."""

    def __init__(self, t, fault):
        super().__init__()
        self.t, self.fault = t, fault

    def sleep(self, seconds):
        super().sleep(seconds)
        if self.fault is not None and self.now() >= self.t:
            fault, self.fault = self.fault, None
            fault()


def test_a_homing_time_out_is_named():
    clock = _FaultAt(1.0, lambda: emu.positioner_error(1, 0x0040))
    with Smc100Emulator(addresses=(1,), clock=clock, position=60.0) as emu:
        stage = Smc100Stage(Smc100Bus(emu.port, clock=clock), SPECS[:1])
        stage.connect()
        with pytest.raises(DeviceError, match=r"homing stopped by the controller: positioner error 0x0040 "
                           r"\(homing time out\): .*home it again") as e:
            stage.axes["yaw"].home()
        assert e.value.state == "not referenced from homing (homing time out)"
        assert "1OR" in emu.lines and clock.fault is None
        stage.close()


def test_homing_onto_the_eor_switch_is_not_a_fault():
    """Home search type 3 (EoR- switch and encoder index) runs onto the negative end-of-run switch: TS reports
    0x0001 in HOMING while the stage is on it, and the homing goes on to READY at the index. A driver that took
    every bit during homing for a fault would refuse a controller configured so."""
    clock = VirtualClock()
    with Smc100Emulator(addresses=(1,), clock=clock, home_type=3) as emu:
        stage = Smc100Stage(Smc100Bus(emu.port, clock=clock), SPECS[:1])
        stage.connect()
        yaw = stage.axes["yaw"]
        seen = []
        read = yaw.state
        yaw.state = lambda: seen.append(read()) or seen[-1]
        stage.home()
        assert (0x0001, "1E") in seen and seen[-1] == (0, "32")
        assert stage.is_homed and yaw.position() == pytest.approx(0.0)
        assert stage.move({"yaw": 10.0})["yaw"] == pytest.approx(10.0)
        stage.close()


def test_an_eor_switch_is_still_a_fault_outside_homing():
    """The same controller (HT 3) after homing: a limit switch during a move ends it by name."""
    clock = VirtualClock()
    with Smc100Emulator(addresses=(1,), clock=clock, home_type=3) as emu:
        stage = Smc100Stage(Smc100Bus(emu.port, clock=clock), SPECS[:1])
        stage.connect()
        stage.home()
        stage.move({"yaw": -100.0}, wait=False)
        emu.positioner_error(1, 0x0001)
        with pytest.raises(DeviceError, match=r"positioner error 0x0001 \(negative end of run\)"):
            stage.axes["yaw"].wait(30.0)
        stage.close()


def test_a_stage_jogged_from_the_keypad_is_moving(chain):
    """The SMC-RC's jog key held: the controller is in JOGGING from READY (46) and the stage moves, so the
    driver reports it moving (JOGGING from DISABLE, 47, likewise) — else the engine would take a frame while an
    operator turns the stage; a move asked meanwhile is refused in the controller's words."""
    emu, stage, clock = chain
    stage.home()
    yaw = stage.axes["yaw"]
    emu.jog(1, 5.0)
    assert yaw.is_moving()
    clock.sleep(1.0)
    assert yaw.position() == pytest.approx(5.0) and yaw.is_moving()
    with pytest.raises(DeviceError, match="command not allowed"):
        yaw.move_to(20.0, wait=False)
    emu.jog(1, 0.0)
    stage.bus.send(1, "JD")
    assert not yaw.is_moving()
    stage.bus.send(1, "MM0")
    assert not yaw.is_moving()  # DISABLE from READY
    emu.jog(1, -5.0)
    assert yaw.is_moving() and yaw.state() == (0, "47")
