"""A GRBL 1.1 firmware emulator on a pseudo-terminal, for testing the real
driver through a real serial device node (issue 8).

It speaks the protocol of shared/reference/grbl-protocol.md: the banner on
start and after a soft reset (and, with homing enabled, the alarm lock and
its message), ``ok`` / ``error:N`` for every line, ``$$`` and ``$N=value``,
``$H`` and ``$X``, ``G90``/``G91``, ``G0``/``G1`` with a feed rate, ``G4``,
``M3 S…``/``M5`` (the PWM output a light may hang on), status reports on ``?``
and the real-time bytes ``!`` ``~`` 0x18 0x85 wherever they appear in the
stream. Soft limits ($20) refuse a target outside [-$13x, 0] (GRBL's machine
space after homing) with ALARM:2.

Time: motion advances by ``step_s`` of machine time at each status poll, at
the commanded feed rate (units/min, capped by $11x), so a driver that polls
moves the machine and a test never waits on the wall clock.

Faults for tests: :meth:`trip_hard_limit` (ALARM:1 mid-move, position lost),
:meth:`unplug` (the port vanishes), :meth:`push` (an unsolicited line in the
middle of an exchange), :meth:`garble_next` (the next reply corrupted),
:meth:`mute` (stop answering).
"""

from __future__ import annotations

from simulator.pty_device import PtyDevice

__all__ = ["GrblEmulator", "DEFAULT_SETTINGS"]

DEFAULT_SETTINGS = {
    0: 10.0, 1: 25.0, 20: 1.0, 21: 1.0, 22: 1.0, 23: 0.0, 27: 1.0,
    100: 88.889, 101: 88.889, 102: 88.889, 110: 1800.0, 111: 1800.0, 112: 1800.0,
    120: 50.0, 121: 50.0, 122: 50.0, 130: 360.0, 131: 360.0, 132: 360.0,
}


class GrblEmulator(PtyDevice):
    """``axes``: the GRBL axis letters (X, Y, Z; forks add A, B, C)."""

    thread_name = "grbl-emulator"

    def __init__(self, settings: dict | None = None, axes: str = "XYZ", step_s: float = 0.2,
                 version: str = "1.1h", hard_limit_at_move: int = 0):
        super().__init__()
        self.settings = dict(DEFAULT_SETTINGS if settings is None else settings)
        self.axes = axes
        self.step_s = float(step_s)
        self.version = version
        self.mpos = {a: 0.0 for a in axes}
        self.target = dict(self.mpos)
        self.feed = None  # the modal F word (units/min)
        self.rate = 0.0  # the current move's rate (units/min)
        self.absolute = True
        self.state = "Idle"
        self.homed = False
        self.held = False
        self.spindle = 0.0
        self.lines: list[str] = []  # every line received (for the tests' byte-exact checks)
        self._buf = b""
        self.moves = 0
        self.hard_limit_at_move = int(hard_limit_at_move)  # fault: the N-th move runs into a limit switch

    def _on_start(self) -> None:
        self._reset(banner=True)

    # ------------------------------------------------------------ faults
    def trip_hard_limit(self) -> None:
        with self._lock:
            self.state, self.homed, self.target = "Alarm", False, dict(self.mpos)
            self._send("ALARM:1")

    def push(self, line: str) -> None:
        """An unsolicited line, e.g. in the middle of an exchange."""
        with self._lock:
            self._send(line)

    # ------------------------------------------------------------ the machine
    def _reset(self, banner: bool) -> None:
        moving = self.state in ("Run", "Jog", "Home") and not self.held  # a reset after a feed hold keeps position
        self.target = dict(self.mpos)
        self.held = False
        self.feed = None
        self.absolute = True
        self.spindle = 0.0
        if moving:
            self.state, self.homed = "Alarm", False
            self._send("ALARM:3")
        elif self.state in ("Run", "Jog"):
            self.state = "Idle"
        elif self.settings.get(22, 0.0) == 1.0 and not self.homed:
            self.state = "Alarm"
        elif self.state != "Alarm":
            self.state = "Idle"
        if banner:
            self._send(f"Grbl {self.version} ['$' for help]")
            if self.state == "Alarm":
                self._send("[MSG:'$H'|'$X' to unlock]")

    def _advance(self) -> None:
        """One status poll's worth of motion."""
        if self.state != "Run" or self.held:
            return
        if self.hard_limit_at_move and self.moves == self.hard_limit_at_move:
            self.hard_limit_at_move = 0
            self.state, self.homed, self.target = "Alarm", False, dict(self.mpos)
            self._send("ALARM:1")
            return
        rate = self.rate / 60.0  # units/min → units/s
        dist = {a: self.target[a] - self.mpos[a] for a in self.axes}
        far = sum(d * d for d in dist.values()) ** 0.5  # the rate is along the path (GRBL's vector feed)
        if far == 0:
            self.state = "Idle"
            return
        step = rate * self.step_s
        if step >= far:
            self.mpos = dict(self.target)
            self.state = "Idle"
        else:
            for a in self.axes:
                self.mpos[a] += dist[a] * step / far

    def _status(self) -> str:
        self._advance()
        state = "Hold:0" if self.held and self.state == "Run" else self.state
        pos = ",".join(f"{self.mpos[a]:.3f}" for a in self.axes)
        return f"<{state}|MPos:{pos}|FS:{0 if state != 'Run' else self.rate:.0f},{self.spindle:.0f}>"

    def _line(self, line: str) -> str:
        """The reply to one line (an ok, an error, or lines ending in ok)."""
        self.lines.append(line)
        s = line.strip().upper().replace(" ", "")
        if len(line) > 80:
            return "error:11"
        if s == "":
            return "ok"
        if s == "$$":
            body = [f"${k}={v:.3f}" if v != int(v) or k >= 100 else f"${k}={int(v)}"
                    for k, v in sorted(self.settings.items())]
            return "\n".join(body + ["ok"])
        if s == "$X":
            if self.state == "Alarm":
                self.state = "Idle"
                return "[MSG:Caution: Unlocked]\nok"
            return "ok"
        if s == "$H":
            if self.settings.get(22, 0.0) != 1.0:
                return "error:5"
            self.mpos = {a: 0.0 for a in self.axes}
            self.target = dict(self.mpos)
            self.homed, self.state = True, "Idle"
            return "ok"
        if s.startswith("$") and "=" in s:
            k, _, v = s[1:].partition("=")
            try:
                self.settings[int(k)] = float(v)
            except ValueError:
                return "error:2"
            return "ok"
        if s.startswith("$"):
            return "error:3"
        if self.state == "Alarm":
            return "error:9"
        return self._gcode(s)

    def _gcode(self, s: str) -> str:
        words, i = [], 0
        while i < len(s):
            letter = s[i]
            if not letter.isalpha():
                return "error:1"
            j = i + 1
            while j < len(s) and (s[j].isdigit() or s[j] in ".-+"):
                j += 1
            try:
                words.append((letter, float(s[i + 1 : j])))
            except ValueError:
                return "error:2"
            i = j
        motion, target = None, {}
        for letter, v in words:
            if letter == "G" and v in (90.0, 91.0):
                self.absolute = v == 90.0
            elif letter == "G" and v in (0.0, 1.0):
                motion = v
            elif (letter == "G" and v == 4.0) or letter == "P" or (letter == "M" and v in (3.0, 4.0)):
                pass  # a dwell (G4 P…) takes no machine time here; M3/M4 switch the PWM on at its S level
            elif letter == "F":
                self.feed = v
            elif letter == "M" and v == 5.0:
                self.spindle = 0.0
            elif letter == "S":
                self.spindle = v
            elif letter in self.axes:
                target[letter] = v
            else:
                return "error:20"
        if target and motion is None:
            motion = 1.0
        if motion is not None and target:
            if motion == 1.0 and not self.feed:
                return "error:22"
            new = dict(self.target)
            for a, v in target.items():
                new[a] = v if self.absolute else self.target[a] + v
            if self.settings.get(20, 0.0) == 1.0:
                for k, a in enumerate(self.axes):
                    if not -self.settings.get(130 + k, 1e9) <= new[a] <= 0.0:
                        self.state, self.target = "Alarm", dict(self.mpos)
                        return "ALARM:2"
            # $11x caps each axis's own rate: the vector rate is the fastest at
            # which no moving axis exceeds its cap (G0 moves at that rate)
            d = {a: abs(new[a] - self.target[a]) for a in self.axes}
            norm = sum(v * v for v in d.values()) ** 0.5
            cap = min((self.settings.get(110 + k, 1e9) * norm / d[a] for k, a in enumerate(self.axes) if d[a] > 0),
                      default=1e9)
            self.rate = min(self.feed, cap) if motion == 1.0 else cap
            self.target = new
            self.state = "Run"
            self.moves += 1
        return "ok"

    # ------------------------------------------------------------ I/O
    def _feed(self, chunk: bytes) -> None:
        for b in chunk:
            c = bytes([b])
            if c == b"?":
                self._send(self._status())
            elif c == b"!":
                self.held = True
            elif c == b"~":
                self.held = False
            elif c == b"\x18":
                self._reset(banner=True)
            elif c == b"\x85":
                if self.state == "Jog":
                    self.state, self.target = "Idle", dict(self.mpos)
            elif c == b"\n":
                line = self._buf.decode("ascii", "replace").rstrip("\r")
                self._buf = b""
                for out in self._line(line).split("\n"):
                    self._send(out)
            else:
                self._buf += c
