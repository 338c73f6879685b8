"""A Newport SMC100 emulator: controllers at addresses 1, 2, … on one
pseudo-terminal, speaking the addressed ASCII protocol (CR LF) that
drivers.smc100 uses: TS, TP, TE, PA, PR, OR, ST, RS, MM, VA?, SL?/SR?.

Time: the emulator reads the rig's clock (a VirtualClock in the tests, shared
with the driver): a stage moves at its velocity from the time its move was
asked, so every controller on the chain moves at once, and a test never
waits on the wall clock. A controller starts NOT REFERENCED from reset (0A);
a move there is refused (TE: H), as is a target outside its software limits
(TE: G), or in DISABLE (TE: J). Faults for tests: :meth:`mute` (no replies),
:meth:`garble_next`, :meth:`unplug`, :meth:`positioner_error` (any of TS's
positioner error bits, four hex digits, with the state the controller goes
to: a following error or an amplifier fault during a move disables the motor,
DISABLE; a limit switch or an error while homing leaves it NOT REFERENCED),
:meth:`end_of_run` (the stage hits its positive limit switch) and
:meth:`answer_as` (another controller on the chain answers a query).

Two behaviours of the real controller that its driver must read right:

* Home search type (HT, the controller's configuration; ``home_type=`` here):
  0–2 find the home (MZ) switch, here a move to 0. Type 3, "use EoR- switch
  and encoder index", runs onto the negative end-of-run switch and back to the
  encoder index: while the stage is on the switch TS reports its bit (0x0001)
  in HOMING (1E), and the homing goes on — it is not a fault. The switch lies
  at ``eor_negative`` (home coordinates) and the stage stays on it
  ``eor_dwell_s`` (stopping on it and reversing; the emulator's figure). Type 4
  (EoR- switch only, the home on the switch itself) is not emulated.
* JOGGING (46 from READY, 47 from DISABLE): the SMC-RC keypad's jog keys
  (enabled by JM1, the default; JM0 disables them) move the stage at a
  velocity while held (:meth:`jog`; the software limits stop it). The state
  stays JOGGING after the key is released, until JD ("leave JOGGING state",
  which the manual allows only with no key pressed and the stage at rest;
  otherwise refused here with TE D) takes it to READY from JOGGING (35). A move
  asked in JOGGING is refused (TE D, command not allowed).
"""

from __future__ import annotations

from dataclasses import dataclass

from simulator.pty_device import PtyDevice

__all__ = ["Controller", "Smc100Emulator", "fault_state"]

# positioner error bits of TS (SMC100CC/PP user manual, the TS command): four hex digits
NEGATIVE_END_OF_RUN, POSITIVE_END_OF_RUN, PEAK_CURRENT_LIMIT, RMS_CURRENT_LIMIT = 0x001, 0x002, 0x004, 0x008
SHORT_CIRCUIT, FOLLOWING_ERROR, HOMING_TIME_OUT, WRONG_ESP_STAGE = 0x010, 0x020, 0x040, 0x080
DC_VOLTAGE_TOO_LOW, OUTPUT_POWER_EXCEEDED = 0x100, 0x200
END_OF_RUN = NEGATIVE_END_OF_RUN | POSITIVE_END_OF_RUN
#: the faults that open the control loop (the motor is disabled)
MOTOR_FAULTS = (FOLLOWING_ERROR | SHORT_CIRCUIT | RMS_CURRENT_LIMIT | PEAK_CURRENT_LIMIT | DC_VOLTAGE_TOO_LOW
                | OUTPUT_POWER_EXCEEDED)


def fault_state(state: str, bits: int) -> str:
    """The controller state after positioner errors ``bits`` in ``state``.

    After the state diagram of the SMC100CC/PP user manual ("State diagram"
    and the state table of the TS command): a following error during a move
    takes MOVING to DISABLE (3D, "DISABLE from MOVING"; from READY 3C, from
    JOGGING 3E), and MM1 brings it back to READY with its reference kept; an
    error while homing ends in NOT REFERENCED from HOMING (0B); an ESP stage
    error in NOT REFERENCED, ESP stage error (10). This emulator's own
    choices where the diagram names no transition: the amplifier's other
    faults (short circuit, current limits, output power, DC voltage) disable
    the motor as a following error does, and a limit switch (end of run)
    leaves the stage NOT REFERENCED from where it was (0F from MOVING).
    """
    ready, jogging = state in ("32", "33", "34", "35"), state in ("46", "47")
    if bits & WRONG_ESP_STAGE:
        return "10"
    if state in ("1E", "1F"):
        return "0B"
    if bits & END_OF_RUN:
        return "0F" if state == "28" else "11" if jogging else "0E" if ready else state
    if bits & MOTOR_FAULTS:
        return "3D" if state == "28" else "3E" if jogging else "3C" if ready else state
    return state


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
    bits: int = 0  # positioner errors (TS: four hex digits)
    home_type: int = 0  # HT: 0-2 the home switch (here: to 0), 3 the EoR- switch and the encoder index
    eor_negative: float = -3.0  # where the negative end-of-run switch is made (home coordinates)
    eor_dwell_s: float = 0.25  # how long HT 3's search stays on the switch (stopping on it and reversing)
    keypad: bool = True  # JM1: the SMC-RC's jog keys are enabled
    jog_velocity: float = 0.0  # deg/s, signed: a jog key held (0: released)
    phase: str = ""  # HT 3's homing: "seek" (to the switch), "switch" (on it), "index" (back to the index)
    phase_left: float = 0.0  # seconds left on the switch

    def __post_init__(self):
        if self.home_type not in (0, 1, 2, 3):
            raise ValueError(f"home search type (HT) {self.home_type!r}: the emulator runs 0 to 3 (4, the EoR- "
                             "switch alone, is not emulated)")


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
        self._impostors: dict[int, list[int]] = {}  # asked address -> [answering address, replies left]

    # ------------------------------------------------------------ faults
    def positioner_error(self, address: int = 1, bits: int = FOLLOWING_ERROR, state: str | None = None) -> None:
        """Controller ``address`` detects the positioner errors ``bits`` (TS's
        first four hex digits, e.g. 0x0020 following error, 0x0010 short
        circuit): it stops where it is and goes to the state the controller
        goes to (:func:`fault_state`), or to ``state`` if given. The motor
        faults are cleared when the motor is enabled again (MM1), every bit by
        homing (OR) or a reset (RS)."""
        bits = int(bits)
        if not 0 < bits <= 0x3FF:
            raise ValueError(f"positioner error bits are 0x0001 to 0x03FF (ten bits, TS's four hex digits), "
                             f"got 0x{bits:X}")
        with self._lock:
            c = self.controllers[address]
            self._advance(c)  # it stops where the fault finds it
            c.bits |= bits
            c.state = state or fault_state(c.state, bits)
            c.target = c.position
            if c.state not in ("1E", "1F"):
                c.phase = ""  # a homing the fault ended
            if c.state not in ("46", "47"):
                c.jog_velocity = 0.0

    def end_of_run(self, address: int = 1) -> None:
        """The stage runs onto its positive limit switch (0x0002)."""
        self.positioner_error(address, POSITIVE_END_OF_RUN)

    def jog(self, address: int = 1, velocity: float = 5.0) -> None:
        """The SMC-RC's jog key of controller ``address`` is held (``velocity`` deg/s, signed) or released
        (0): from READY the controller goes to JOGGING from READY (46), from DISABLE to JOGGING from DISABLE
        (47), and the stage moves at the velocity until the key is released or a software limit is reached.
        Nothing happens with the keypad disabled (JM0) or in another state."""
        with self._lock:
            c = self.controllers[address]
            self._advance(c)
            if not c.keypad:
                return
            if velocity and c.state in ("32", "33", "34", "35", "3C", "3D", "3E"):
                c.state = "46" if c.state in ("32", "33", "34", "35") else "47"
            if c.state in ("46", "47"):
                c.jog_velocity = float(velocity)

    def answer_as(self, address: int, other: int, n: int = 1) -> None:
        """The next ``n`` replies to queries of controller ``address`` are
        controller ``other``'s: its echo (``12TP…`` to ``1TP``) and its values,
        or the asked controller's values if ``other`` is not on the chain (a
        late answer of another controller, two controllers answering at once,
        or a garbled address)."""
        with self._lock:
            self._impostors[int(address)] = [int(other), int(n)]

    # ------------------------------------------------------------ the controllers
    def _advance(self, c: Controller) -> None:
        """Bring the controller's position up to the clock's time."""
        now = self.clock.now()
        dt, c.since = max(0.0, now - c.since), now
        if c.state in ("46", "47"):  # a jog key held: at its velocity, within the software limits
            c.position = min(max(c.position + c.jog_velocity * dt, c.low), c.high)
            if c.position in (c.low, c.high):
                c.jog_velocity = 0.0
            return
        if c.state in ("1E", "1F") and c.phase:
            dt = self._search_eor(c, dt)
            if c.phase:
                return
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

    @staticmethod
    def _search_eor(c: Controller, dt: float) -> float:
        """HT 3's search for ``dt`` seconds: to the EoR- switch, on it (its bit set), then off it towards the
        index (0). The time left once the stage is off the switch (the rest is a move to 0)."""
        if c.phase == "seek":
            d = max(0.0, c.position - c.eor_negative)  # 0: powered up on the switch already
            if d > c.velocity * dt:
                c.position -= c.velocity * dt
                return 0.0
            dt -= d / c.velocity
            c.position, c.phase, c.phase_left = min(c.position, c.eor_negative), "switch", c.eor_dwell_s
            c.bits |= NEGATIVE_END_OF_RUN  # the switch is made
        if c.phase == "switch":
            if dt < c.phase_left:
                c.phase_left -= dt
                return 0.0
            dt -= c.phase_left
            c.phase, c.phase_left = "", 0.0
            c.bits &= ~NEGATIVE_END_OF_RUN  # off the switch again, on the way to the index
        return dt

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
        impostor = self._impostors.get(addr)
        if impostor and cmd in ("TS", "TP", "TE"):  # another controller answers this query
            impostor[1] -= 1
            if impostor[1] <= 0:
                del self._impostors[addr]
            addr = impostor[0]
            c = self.controllers.get(addr, c)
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
            elif c.state in ("46", "47"):
                c.error = "D"  # no move in JOGGING (leave it with JD)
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
                c.phase = "seek" if c.home_type == 3 else ""
            return None
        if cmd == "ST":
            if c.state in ("28", "1E", "1F"):
                c.target = c.position
                c.state = "33" if c.state == "28" else "0B"
                c.phase = ""
            elif c.state in ("46", "47"):
                c.jog_velocity = 0.0  # stopped; still JOGGING until JD
            return None
        if cmd == "RS":
            c.state, c.bits, c.phase, c.jog_velocity = "0A", 0, "", 0.0
            return None
        if cmd == "JD":
            if c.state in ("46", "47") and c.jog_velocity == 0.0:
                c.state = "35"
            elif c.state in ("46", "47"):
                c.error = "D"  # a jog key is held: the manual allows JD only with the stage at rest
            return None
        if cmd == "JM" and arg in ("0", "1"):
            c.keypad = arg == "1"
            return None
        if cmd == "MM":
            if arg == "1" and c.state in ("3C", "3D", "3E"):
                c.state, c.bits = "34", c.bits & ~MOTOR_FAULTS  # enabled again: the motor faults are cleared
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
