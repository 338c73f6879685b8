"""A light switched by a serial relay or lamp controller (issue 8): any
device that takes a line to switch on and one to switch off, and answers with
a known line (configurable, since every relay board has its own words), over
the same serial link as the motion controllers.

Rig file (hardware back end)::

    [controller.light]
    type = "serial-relay"
    port = "/dev/ttyACM0"
    on = "RELAY1 ON"               # a {level} field sets a dimmable source's level (0-100)
    off = "RELAY1 OFF"
    reply = "OK"                   # what the relay answers; anything else is an error
"""

from __future__ import annotations

from drivers.clock import Clock
from drivers.devices import Light
from drivers.errors import DeviceError
from drivers.serialio import SerialLink

__all__ = ["SerialRelayLight"]


class SerialRelayLight(Light):
    def __init__(self, port: str, on: str, off: str, reply: str = "OK", baudrate: int = 9600,
                 terminator: bytes = b"\n", timeout_s: float = 1.0, clock: Clock | None = None, name: str = "light"):
        super().__init__(name, clock)
        self.link = SerialLink(port, baudrate=baudrate, terminator=terminator, timeout_s=timeout_s, name=name)
        self.on_line, self.off_line, self.reply = on, off, reply

    def _do_connect(self) -> None:
        self.link.open()

    def _do_close(self) -> None:
        self.link.close()

    def _do_set(self, on: bool, level: float) -> None:
        line = self.on_line.format(level=round(100 * level)) if on else self.off_line.format(level=0)
        got = self.link.exchange(line)
        if got.strip() != self.reply:
            raise DeviceError(self.name, f"the relay answered {got!r} to {line!r} (expected {self.reply!r})",
                              "unknown: check the lamp")
