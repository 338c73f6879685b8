"""Newport SMC100 (CC/PP) rotation stages on one daisy-chained serial port.

Commands are ASCII, addressed, ended by CR LF: ``1PA12.5`` (move absolute),
``1TP`` → ``1TP12.50000`` (position), ``1TS`` → ``1TS000033`` (four hex
digits of positioner errors, two of controller state), ``1OR`` (home, "origin
search"), ``1ST`` (stop), ``1TE`` → ``1TEA`` (last command error), ``1RS``
(reset). Set and motion commands have no reply: the state and the error
register say what happened. Motion commands are never retried (a repeated
move could run twice); read-only queries are retried once after a timeout
or a reply that is not their answer.

A reply echoes the address and the command (``12TP…`` answers ``12TP``). The
address of a reply is its whole leading run of digits, read as a number and
compared with the address asked: ``12TP…`` is controller 12's answer, never
controller 1's, and is refused as an answer to ``1TP``.

States (SMC100 user manual, "TS"): 0A–11 not referenced, 14 configuration,
1E–1F homing, 28 moving, 32–35 ready, 3C–3E disabled. The positioner errors
of TS are four hexadecimal digits of bits (``1TS02000A``: 0x0200, 80 W output
power exceeded). Every bit seen during a move ends it (an end of run, a
following error, short circuit, current limits, output power, DC voltage,
wrong ESP stage), and during homing every bit but the end-of-run switches
(which some home search types run onto); the error names each bit in the
controller's words, says what to do, and from the state read back whether
the motor is disabled (connecting again enables it: MM1) or the stage is no
longer referenced (home it).
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.clock import Clock, WallClock
from drivers.devices import Axis, AxisLimits, Stage
from drivers.errors import ConfigurationError, DeviceError, DeviceTimeout, Disconnected
from drivers.serialio import SerialLink

__all__ = ["ERRORS", "POSITIONER_ERRORS", "STATES", "Smc100Axis", "Smc100AxisSpec", "Smc100Bus", "Smc100Stage",
           "describe", "parse_state", "reply_value"]

STATES = {
    "0A": "not referenced from reset", "0B": "not referenced from homing", "0C": "not referenced from "
    "configuration", "0D": "not referenced from disable", "0E": "not referenced from ready", "0F": "not "
    "referenced from moving", "10": "not referenced, ESP stage error", "11": "not referenced from jogging",
    "14": "configuration", "1E": "homing (commanded from RS-232-C)", "1F": "homing (commanded by SMC-RC)",
    "28": "moving", "32": "ready from homing", "33": "ready from moving", "34": "ready from disable",
    "35": "ready from jogging", "3C": "disable from ready", "3D": "disable from moving", "3E": "disable from "
    "jogging", "46": "jogging from ready", "47": "jogging from disable",
}

#: positioner error bits of TS (first four hex digits)
POSITIONER_ERRORS = {
    0x200: "80 W output power exceeded", 0x100: "DC voltage too low", 0x080: "wrong ESP stage",
    0x040: "homing time out", 0x020: "following error", 0x010: "short circuit detection",
    0x008: "RMS current limit", 0x004: "peak current limit", 0x002: "positive end of run",
    0x001: "negative end of run",
}

#: what to do about each positioner error
FAULT_ADVICE = {
    0x200: "lower the velocity or acceleration, and check the load",
    0x100: "check the controller's power supply and its cable",
    0x080: "the stage plugged in is not the one the controller is configured for: plug in the right stage, or "
           "configure the controller for this one",
    0x040: "the home switch was not found in time: check the stage's cable and that nothing blocks the stage",
    0x020: "the stage could not follow its trajectory (blocked, overloaded or asked to go too fast): clear the "
           "obstruction, or lower the velocity or acceleration",
    0x010: "check the motor cable and the stage",
    0x008: "the motor is overloaded: check for a blockage, or lower the acceleration",
    0x004: "the motor is overloaded: check for a blockage, or lower the acceleration",
    0x002: "the stage ran onto a limit switch: keep the rig file's limits inside the switches",
    0x001: "the stage ran onto a limit switch: keep the rig file's limits inside the switches",
}

#: command error codes of TE
ERRORS = {
    "@": "no error", "A": "unknown message code or floating point controller address", "B": "controller address "
    "not correct", "C": "parameter missing or out of range", "D": "command not allowed", "E": "home sequence "
    "already started", "F": "ESP stage name unknown", "G": "displacement out of limits", "H": "command not "
    "allowed in NOT REFERENCED state", "I": "command not allowed in CONFIGURATION state", "J": "command not "
    "allowed in DISABLE state", "K": "command not allowed in READY state", "L": "command not allowed in HOMING "
    "state", "M": "command not allowed in MOVING state", "N": "current position out of software limit",
    "S": "communication time out", "U": "error during EEPROM access", "V": "error during command execution",
    "W": "command not allowed for PP version", "X": "command not allowed for CC version",
}


def reply_value(reply: str, address: int, command: str) -> str:
    """What follows the echo in ``reply``, the answer of controller
    ``address`` to ``command`` (``reply_value("1TP12.5", 1, "TP") == "12.5"``).

    The echo's address is the reply's whole leading run of digits, read as a
    number: ``12TP…`` is controller 12's (not an answer to ``1TP``), ``01TP…``
    controller 1's. ValueError, with the line received, names the controller
    that answered instead, or says the line is not an answer to ``command``.
    """
    want = f"{address}{command}"
    i = 0
    while i < len(reply) and reply[i] in "0123456789":
        i += 1
    if i and int(reply[:i]) != address:
        raise ValueError(f"asked controller {address} ({want!r}) but controller {int(reply[:i])} answered: "
                         f"{reply!r}; another controller on the chain spoke (a late answer, or two controllers set "
                         "to the same address: give each its own with SA) or the line was garbled")
    if not i or reply[i:i + len(command)].upper() != command.upper():
        raise ValueError(f"reply {reply!r} to {want!r} is not its answer (a garbled line, or the answer to "
                         "another command)")
    return reply[i + len(command):]


def parse_state(reply: str, address: int) -> tuple[int, str]:
    """(positioner error bits, state code) from a ``TS`` reply of controller
    ``address``: four hexadecimal digits of errors, two of state (``1TS02000A``:
    0x0200, 80 W output power exceeded, not referenced from reset). ValueError
    names what is malformed."""
    body = reply_value(reply, address, "TS")
    if len(body) != 6:
        raise ValueError(f"not a TS reply of controller {address} (four hex digits of positioner errors, two "
                         f"of state): {reply!r}")
    try:
        bits = int(body[:4], 16)
    except ValueError:
        raise ValueError(f"positioner errors {body[:4]!r} are not hexadecimal in {reply!r}") from None
    state = body[4:].upper()
    if state not in STATES:
        raise ValueError(f"unknown controller state {state!r} in {reply!r}")
    return bits, state


def fault_names(bits: int) -> str:
    """The controller's words for each positioner error bit set, highest bit first."""
    names = [m for b, m in POSITIONER_ERRORS.items() if bits & b]
    if bits & ~0x3FF:
        names.insert(0, f"bits 0x{bits & ~0x3FF:04X}, which the manual does not use")
    return "; ".join(names)


def describe(bits: int, state: str) -> str:
    """The state in words, with the positioner errors set (``disable from
    moving (following error)``)."""
    return STATES[state] + (f" ({fault_names(bits)})" if bits else "")


class Smc100Bus:
    """The serial port the controllers share (addresses 1, 2, … on the chain)."""

    def __init__(self, url: str, clock: Clock | None = None, timeout_s: float = 1.0, poll_s: float = 0.1,
                 name: str = "smc100"):
        self.link = SerialLink(url, baudrate=57600, terminator=b"\r\n", timeout_s=timeout_s, name=name)
        self.clock = clock or WallClock()
        self.poll_s = float(poll_s)
        self.name = name
        self._users = 0

    def open(self) -> None:
        if self._users == 0:
            self.link.open()
        self._users += 1

    def close(self) -> None:
        self._users = max(0, self._users - 1)
        if self._users == 0:
            self.link.close()

    def send(self, address: int, command: str) -> None:
        """A set or motion command: no reply, never retried."""
        self.link.write_line(f"{address}{command}")

    def query(self, address: int, command: str) -> str:
        """A read-only query (``TP``, ``TS``, ``TE``): its reply, checked to be
        the answer of controller ``address`` (:func:`reply_value`). Asked once
        more after a timeout or a reply that is not its answer (a query is safe
        to repeat: a reply from another address, or a garbled line, may be a
        passing fault); then DeviceTimeout, or DeviceError naming the address
        asked, the address that answered and the line received."""
        for attempt in (0, 1):
            try:
                reply = self.link.exchange(f"{address}{command}")
            except DeviceTimeout:
                if attempt:
                    raise
                continue
            try:
                reply_value(reply, address, command)
            except ValueError as e:
                if attempt:
                    raise DeviceError(f"{self.name}.{address}", str(e), "unknown") from None
                continue
            return reply
        raise AssertionError("unreachable")  # pragma: no cover

    def check_error(self, address: int, what: str) -> None:
        """Raise with the controller's own words if the last command failed."""
        code = reply_value(self.query(address, "TE"), address, "TE")
        if code not in ("@", ""):
            raise DeviceError(f"{self.name}.{address}", f"{what}: {ERRORS.get(code, 'unknown error ' + code)}",
                              "command refused")


@dataclass(frozen=True)
class Smc100AxisSpec:
    name: str
    address: int
    min: float
    max: float
    max_speed: float
    acceleration: float
    settle_s: float = 0.0


class Smc100Axis(Axis):
    """One SMC100 controller and its stage."""

    def __init__(self, bus: Smc100Bus, spec: Smc100AxisSpec):
        super().__init__(f"{bus.name}.{spec.name}", AxisLimits(spec.min, spec.max), spec.max_speed,
                         spec.acceleration, spec.settle_s, requires_homing=True, clock=bus.clock,
                         poll_s=bus.poll_s)
        self.bus, self.address = bus, int(spec.address)

    def state(self) -> tuple[int, str]:
        try:
            return parse_state(self.bus.query(self.address, "TS"), self.address)
        except ValueError as e:
            raise DeviceError(self.name, str(e), "unknown") from None

    def _do_connect(self) -> None:
        self.bus.open()
        st = self.state()[1]  # the controller answers at this address
        if st in ("3C", "3D", "3E"):
            self.bus.send(self.address, "MM1")  # leave DISABLE: enter READY

    def _do_close(self) -> None:
        self.bus.close()

    def _do_position(self) -> float:
        reply = self.bus.query(self.address, "TP")
        try:
            return float(reply_value(reply, self.address, "TP"))
        except ValueError:
            raise DeviceError(self.name, f"position reply {reply!r} is not a number", "unknown") from None

    def _do_start_move(self, target: float) -> None:
        self.bus.send(self.address, f"PA{target:.5f}")
        self.bus.check_error(self.address, f"move to {target:.5f}")

    def _fault(self, what: str, bits: int, st: str) -> DeviceError:
        """The error for positioner errors ``bits`` seen in state ``st``: the
        controller's words for each bit, what to do, and the state it is in."""
        advice = list(dict.fromkeys(a for b, a in FAULT_ADVICE.items() if bits & b))
        if st in ("3C", "3D", "3E"):
            advice.append("the motor is disabled: close and connect the stage again to enable it (MM1)")
        elif st.startswith("0") or st in ("10", "11"):
            advice.append("the stage is no longer referenced: home it again")
        return DeviceError(self.name, f"{what} stopped by the controller: positioner error 0x{bits:04X} "
                           f"({fault_names(bits)}): {'; '.join(advice)}", describe(bits, st))

    def _do_is_moving(self) -> bool:
        bits, st = self.state()
        if bits:  # every positioner error ends a move: the controller has stopped, or is stopping, the motor
            raise self._fault("move", bits, st)
        return st in ("28", "1E", "1F", "46", "47")

    def _do_stop(self) -> None:
        self.bus.send(self.address, "ST")

    def _do_home(self, timeout: float) -> None:
        if self._do_is_homed():
            # OR is refused once referenced (READY): a reset returns to NOT REFERENCED first
            self.bus.send(self.address, "RS")
            deadline = self.clock.now() + 10.0
            while not self.state()[1].startswith("0"):
                if self.clock.now() >= deadline:
                    raise DeviceTimeout(self.name, "the controller did not come back from a reset within 10 s",
                                        "unknown")
                self.clock.sleep(self.poll_s)
        self.bus.send(self.address, "OR")
        self.bus.check_error(self.address, "home")
        deadline = self.clock.now() + timeout
        while True:
            bits, st = self.state()
            if bits & ~0x003:  # not the end-of-run switches: home search types 3 and 4 (HT) run onto them
                raise self._fault("homing", bits, st)
            if st in ("32", "33", "34", "35"):
                return
            if st.startswith("0") or st == "10":
                raise DeviceError(self.name, f"homing ended {describe(bits, st)}", describe(bits, st))
            if self.clock.now() >= deadline:
                self.bus.send(self.address, "ST")
                raise DeviceTimeout(self.name, f"homing did not finish within {timeout:.0f} s", "stopped")
            self.clock.sleep(self.poll_s)

    def _do_is_homed(self) -> bool:
        try:
            st = self.state()[1]
        except (DeviceError, Disconnected):
            return False
        return not (st.startswith("0") or st in ("10", "11"))


class Smc100Stage(Stage):
    """Several SMC100 axes on one port. Each controller moves on its own, so
    the base Stage's start-all-then-wait-all is a coordinated move here."""

    def __init__(self, bus: Smc100Bus, specs: list[Smc100AxisSpec], after_close=None):
        self._after_close = after_close  # e.g. an emulator's shutdown
        addresses = [s.address for s in specs]
        if len(set(addresses)) != len(addresses):
            raise ConfigurationError(bus.name, f"each axis needs its own controller address, got {addresses}")
        self.bus = bus
        super().__init__(bus.name, {s.name: Smc100Axis(bus, s) for s in specs}, bus.clock)

    def _do_close(self) -> None:
        super()._do_close()
        if self._after_close is not None:
            self._after_close()
