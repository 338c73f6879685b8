"""Newport SMC100 (CC/PP) rotation stages on one daisy-chained serial port.

Commands are ASCII, addressed, ended by CR LF: ``1PA12.5`` (move absolute),
``1TP`` → ``1TP12.50000`` (position), ``1TS`` → ``1TS000033`` (four hex
digits of positioner errors, two of controller state), ``1OR`` (home, "origin
search"), ``1ST`` (stop), ``1TE`` → ``1TEA`` (last command error), ``1RS``
(reset). Set and motion commands have no reply: the state and the error
register say what happened. Motion commands are never retried (a repeated
move could run twice); read-only queries are retried once after a timeout.

States (SMC100 user manual, "TS"): 0A–10 not referenced, 14 configuration,
1E homing, 28 moving, 32–35 ready, 3C–3E disabled.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.clock import Clock, WallClock
from drivers.devices import Axis, AxisLimits, Stage
from drivers.errors import ConfigurationError, DeviceError, DeviceTimeout, Disconnected
from drivers.serialio import SerialLink

__all__ = ["STATES", "ERRORS", "parse_state", "Smc100Bus", "Smc100Axis", "Smc100Stage", "Smc100AxisSpec"]

STATES = {
    "0A": "not referenced from reset", "0B": "not referenced from homing", "0C": "not referenced from "
    "configuration", "0D": "not referenced from disable", "0E": "not referenced from ready", "0F": "not "
    "referenced from moving", "10": "not referenced, ESP stage error", "11": "not referenced from jogging",
    "14": "configuration", "1E": "homing", "1F": "homing (RS-232 commanded)", "28": "moving", "32": "ready from "
    "homing", "33": "ready from moving", "34": "ready from disable", "35": "ready from jogging", "3C": "disable "
    "from ready", "3D": "disable from moving", "3E": "disable from jogging", "46": "jogging from ready",
    "47": "jogging from disable",
}

#: positioner error bits of TS (first four hex digits)
POSITIONER_ERRORS = {
    0x200: "80 W output power exceeded", 0x100: "DC voltage too low", 0x080: "wrong ESP stage",
    0x040: "homing time out", 0x020: "following error", 0x010: "short circuit detection",
    0x008: "RMS current limit", 0x004: "peak current limit", 0x002: "positive end of run",
    0x001: "negative end of run",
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


def parse_state(reply: str, address: int) -> tuple[int, str]:
    """(positioner error bits, state code) from a ``TS`` reply; ValueError
    names what is malformed."""
    head = f"{address}TS"
    if not reply.startswith(head) or len(reply) != len(head) + 6:
        raise ValueError(f"not a TS reply of controller {address}: {reply!r}")
    body = reply[len(head):]
    try:
        bits = int(body[:4], 16)
    except ValueError:
        raise ValueError(f"positioner errors {body[:4]!r} are not hexadecimal in {reply!r}") from None
    state = body[4:].upper()
    if state not in STATES:
        raise ValueError(f"unknown controller state {state!r} in {reply!r}")
    return bits, state


def describe(bits: int, state: str) -> str:
    errs = [m for b, m in POSITIONER_ERRORS.items() if bits & b]
    return STATES[state] + (f" ({'; '.join(errs)})" if errs else "")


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
        """A read-only query (``TP``, ``TS``, ``TE``): its reply, retried once
        after a timeout (a query is safe to repeat)."""
        for attempt in (0, 1):
            try:
                reply = self.link.exchange(f"{address}{command}")
            except DeviceTimeout:
                if attempt:
                    raise
                continue
            want = f"{address}{command}"
            if reply.startswith(want):
                return reply
            if attempt:
                raise DeviceError(self.name, f"reply {reply!r} to {want!r} is not its answer (another "
                                  "controller on the chain answering, or a garbled line)", "unknown")
        raise AssertionError("unreachable")  # pragma: no cover

    def check_error(self, address: int, what: str) -> None:
        """Raise with the controller's own words if the last command failed."""
        code = self.query(address, "TE")[len(f"{address}TE"):]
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
        bits, st = self.state()  # the controller answers at this address
        if st in ("3C", "3D", "3E"):
            self.bus.send(self.address, "MM1")  # leave DISABLE: enter READY

    def _do_close(self) -> None:
        self.bus.close()

    def _do_position(self) -> float:
        reply = self.bus.query(self.address, "TP")
        try:
            return float(reply[len(f"{self.address}TP"):])
        except ValueError:
            raise DeviceError(self.name, f"position reply {reply!r} is not a number", "unknown") from None

    def _do_start_move(self, target: float) -> None:
        self.bus.send(self.address, f"PA{target:.5f}")
        self.bus.check_error(self.address, f"move to {target:.5f}")

    def _do_is_moving(self) -> bool:
        bits, st = self.state()
        if bits & 0x003:
            raise DeviceError(self.name, f"end of run: {describe(bits, st)}", describe(bits, st))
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
