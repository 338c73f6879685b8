"""A lamp on a serial relay, against a relay emulated on a pseudo-terminal."""

import pytest

from drivers.errors import DeviceError
from drivers.relay import SerialRelayLight
from simulator.relay_emulator import RelayEmulator

Relay = RelayEmulator


def test_on_off_and_level():
    with Relay() as relay:
        light = SerialRelayLight(relay.port, on="LAMP {level}", off="LAMP OFF")
        light.connect()
        light.on(0.25)
        light.off()
        light.close()
    assert relay.lines == ["LAMP 25", "LAMP OFF"]


def test_an_unexpected_answer_is_an_error():
    with Relay(answer="ERR 3") as relay:
        light = SerialRelayLight(relay.port, on="ON", off="OFF")
        light.connect()
        with pytest.raises(DeviceError, match=r"answered 'ERR 3' to 'ON' \(expected 'OK'\)"):
            light.on()
        light.close()
