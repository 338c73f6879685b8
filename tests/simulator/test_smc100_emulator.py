"""The SMC100 emulator's homing onto the EoR- switch (HT 3) and its keypad jogging (JOGGING, JD, JM), byte by
byte through its pseudo-terminal: the controller's behaviour the driver is tested against (SMC100CC/PP user
manual: the HT command's search types, the TS states 46/47 and 35, JD "leave JOGGING state", JM the keypad)."""

import pytest

from drivers.clock import VirtualClock
from drivers.serialio import SerialLink
from simulator.smc100_emulator import Smc100Emulator


def test_ht3_homing_runs_onto_the_eor_switch_and_reports_its_bit_while_homing():
    """Power-up at 12.3, 20 deg/s, the switch at -3: 0.765 s to the switch, 0.25 s on it (TS 0001 in HOMING
    1E, not a fault), 0.15 s back to the encoder index at 0, then READY from HOMING with no bit."""
    clock = VirtualClock()
    with Smc100Emulator(addresses=(1,), clock=clock, home_type=3) as emu, \
            SerialLink(emu.port, terminator=b"\r\n") as link:
        link.write_line("1OR")
        assert link.exchange("1TS", 1.0) == "1TS00001E"  # the line is read before the clock moves on
        clock.sleep(0.5)
        assert link.exchange("1TS", 1.0) == "1TS00001E" and link.exchange("1TP", 1.0) == "1TP2.30000"
        clock.sleep(0.4)  # t = 0.9: on the switch
        assert link.exchange("1TS", 1.0) == "1TS00011E" and link.exchange("1TP", 1.0) == "1TP-3.00000"
        clock.sleep(0.2)  # t = 1.1: off it, 0.085 s on the way back
        assert link.exchange("1TS", 1.0) == "1TS00001E" and link.exchange("1TP", 1.0) == "1TP-1.30000"
        clock.sleep(0.2)
        assert link.exchange("1TS", 1.0) == "1TS000032" and link.exchange("1TP", 1.0) == "1TP0.00000"
        assert link.exchange("1TE", 1.0) == "1TE@"


def test_ht4_is_not_emulated():
    with pytest.raises(ValueError, match="HT.*4"):
        Smc100Emulator(addresses=(1,), home_type=4)


def test_a_keypad_jog_is_jogging_until_jd_and_refuses_moves():
    """A jog key held from READY: JOGGING from READY (46), the stage at the key's velocity; a move is refused
    (TE D) and so is JD while the key is held; released, the state stays 46 until JD takes it to READY from
    JOGGING (35). From DISABLE a jog is JOGGING from DISABLE (47); with the keypad disabled (JM0) a key does
    nothing; a software limit stops a jog."""
    clock = VirtualClock()
    with Smc100Emulator(addresses=(1,), clock=clock) as emu, SerialLink(emu.port, terminator=b"\r\n") as link:
        link.write_line("1OR")
        assert link.exchange("1TS", 1.0) == "1TS00001E"
        clock.sleep(1.0)
        assert link.exchange("1TS", 1.0) == "1TS000032"
        emu.jog(1, 5.0)
        assert link.exchange("1TS", 1.0) == "1TS000046"
        link.write_line("1PA20")
        assert link.exchange("1TE", 1.0) == "1TED"
        clock.sleep(2.0)
        assert link.exchange("1TP", 1.0) == "1TP10.00000"
        link.write_line("1JD")
        assert link.exchange("1TE", 1.0) == "1TED" and link.exchange("1TS", 1.0) == "1TS000046"
        emu.jog(1, 0.0)
        clock.sleep(1.0)
        assert link.exchange("1TP", 1.0) == "1TP10.00000" and link.exchange("1TS", 1.0) == "1TS000046"
        link.write_line("1JD")
        assert link.exchange("1TS", 1.0) == "1TS000035" and link.exchange("1TE", 1.0) == "1TE@"
        emu.controllers[1].high = 12.0
        emu.jog(1, 5.0)
        clock.sleep(1.0)
        assert link.exchange("1TP", 1.0) == "1TP12.00000"
        emu.jog(1, 0.0)
        link.write_line("1JD")
        link.write_line("1MM0")
        assert link.exchange("1TS", 1.0) == "1TS00003C"  # (each command read before the keypad acts)
        emu.jog(1, -5.0)
        assert link.exchange("1TS", 1.0) == "1TS000047"
        emu.jog(1, 0.0)
        link.write_line("1JD")
        link.write_line("1JM0")
        assert link.exchange("1TS", 1.0) == "1TS000035"
        emu.jog(1, 5.0)
        assert link.exchange("1TS", 1.0) == "1TS000035"
