"""A Newport SMC100 emulator: controllers at addresses 1, 2, … on one
pseudo-terminal, speaking the addressed ASCII protocol (CR LF) that
drivers.smc100 uses: TS, TP, TE, PA, PR, OR, ST, RS, MM, VA?, SL?/SR?.

Time: the emulator reads the rig's clock (a VirtualClock in the tests, shared
with the driver): a stage moves at its velocity from the time its move was
asked, so every controller on the chain moves at once, and a test never
waits on the wall clock. A controller starts NOT REFERENCED from reset (0A);
a move there is refused (TE: H), as is a target outside its software limits
(TE: G). Faults for tests: :meth:`mute` (no replies), :meth:`garble_next`,
:meth:`unplug`, :meth:`end_of_run` (the stage hits its positive limit switch).
"""

from __future__ import annotations

from dataclasses import dataclass

from simulator.pty_device import PtyDevice

__all__ = ["Smc100Emulator", "Controller"]


@dataclass
class Controller:
    position: float = 0.0
    target: float = 0.0
    since: float = 0.0  # rig time of the last update of position
    state: str = "0A"
    error: str = "@"
    velocity: float = 20.0  # deg/s
    low: float = -170.0
    high: float = 170.0
    bits: int = 0


class Smc100Emulator(PtyDevice):
    thread_name = "smc100-emulator"

    def __init__(self, addresses=(1,), clock=None, **controller_kw):
        from drivers.clock import VirtualClock

        super().__init__()
        # where each stage happens to be at power-up: unknown until it is homed
        controller_kw.setdefault("position", 12.3)
        self.controllers = {int(a): Controller(**controller_kw) for a in addresses}
        self.clock = clock or VirtualClock()
        self.lines: list[str] = []
        self._buf = b""

    def end_of_run(self, address: int = 1) -> None:
        with self._lock:
            c = self.controllers[address]
            c.bits |= 0x002
            c.state, c.target = "0F", c.position  # NOT REFERENCED from MOVING

    # the controllers
    def _advance(self, c: Controller) -> None:
        """Bring the controller's position up to the clock's time."""
        now = self.clock.now()
        dt, c.since = max(0.0, now - c.since), now
        if c.state in ("1E", "1F"):  # homing: to 0 at the velocity
            c.target = 0.0
        if c.state not in ("28", "1E", "1F"):
            return
        d = c.target - c.position
        step = c.velocity * dt
        if abs(d) <= step:
            c.position = c.target
            c.state = "32" if c.state in ("1E", "1F") else "33"
        else:
            c.position += step if d > 0 else -step

    def _reply(self, line: str) -> str | None:
        self.lines.append(line)
        i = 0
        while i < len(line) and line[i].isdigit():
            i += 1
        if i == 0:
            return None
        addr, cmd, arg = int(line[:i]), line[i : i + 2].upper(), line[i + 2 :]
        c = self.controllers.get(addr)
        if c is None:
            return None  # nobody at that address answers
        self._advance(c)
        referenced = not (c.state.startswith("0") or c.state in ("10", "11"))
        if cmd == "TS":
            return f"{addr}TS{c.bits:04X}{c.state}"
        if cmd == "TP":
            return f"{addr}TP{c.position:.5f}"
        if cmd == "TE":
            e, c.error = c.error, "@"
            return f"{addr}TE{e}"
        if cmd in ("PA", "PR"):
            try:
                v = float(arg)
            except ValueError:
                c.error = "C"
                return None
            t = v if cmd == "PA" else c.target + v
            if not referenced:
                c.error = "H"
            elif c.state in ("3C", "3D", "3E"):
                c.error = "J"
            elif not c.low <= t <= c.high:
                c.error = "G"
            else:
                c.target, c.state = t, "28"
            return None
        if cmd == "OR":
            if c.state in ("1E", "1F"):
                c.error = "E"
            elif referenced:
                c.error = "K"
            else:
                c.state, c.bits = "1E", 0
            return None
        if cmd == "ST":
            if c.state in ("28", "1E", "1F"):
                c.target = c.position
                c.state = "33" if c.state == "28" else "0B"
            return None
        if cmd == "RS":
            c.state, c.bits = "0A", 0
            return None
        if cmd == "MM":
            if arg == "1" and c.state in ("3C", "3D", "3E"):
                c.state = "34"
            elif arg == "0" and c.state in ("32", "33", "34", "35"):
                c.state = "3C"
            return None
        c.error = "A"
        return None

    def _feed(self, chunk: bytes) -> None:
        self._buf += chunk
        while b"\r\n" in self._buf:
            raw, self._buf = self._buf.split(b"\r\n", 1)
            out = self._reply(raw.decode("ascii", "replace"))
            if out is not None:
                self._send(out)
