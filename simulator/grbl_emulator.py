"""A GRBL 1.1 firmware emulator on a pseudo-terminal, for testing the real
driver through a real serial device node (issues 8 and 13).

It speaks the protocol of shared/reference/grbl-protocol.md, and does what
GRBL 1.1h's source does where a host can see it (protocol.c, report.c,
limits.c, motion_control.c of github.com/gnea/grbl):

- Every reset (power-up and 0x18) prints ``\\r\\nGrbl 1.1h ['$' for help]\\r\\n``:
  an empty line, then the banner; in the alarm state the lock message
  ``[MSG:'$H'|'$X' to unlock]`` follows. With homing enabled ($22=1) the
  board powers up locked. A soft reset keeps the machine position unless it
  came during motion (ALARM:3, position lost) or during homing (ALARM:6); a
  reset in a completed feed hold (``Hold:0``) keeps it.
- Power-up zeroes the machine position wherever the axes stand
  (:meth:`power_cycle`); the emulator keeps the physical position apart
  (:meth:`physical`), so a test can tell a board that lost its position from
  one that kept it.
- Hard and soft limits (ALARM:1, ALARM:2) are critical: the board prints
  ``[MSG:Reset to continue]`` and answers nothing — no ``?``, no line — until
  it gets a soft reset, after which it is in the alarm lock. A soft-limit
  target (outside [-$13x, 0], GRBL's machine space after homing, with $20=1)
  gets its ``ok`` only after that reset, before the banner; the position is
  kept. A hard limit loses it. A failed or reset homing cycle likewise
  answers its ``$H`` with ``ok`` after the alarm (ALARM:9, ALARM:6).
- ``$H`` runs GRBL's homing cycle: Z first, then X and Y together, then each
  further axis; per cycle a search towards the switches at the seek rate $25,
  a pull-off, a locate at the feed rate $24 and a final pull-off ($27), every
  rate capped by the axes' $11x as GRBL's planner caps it. Afterwards the
  machine position is ``-$27`` on each axis (the switch is machine 0, the
  pull-off leaves the axis short of it), as GRBL sets it. Homing takes machine
  time (:meth:`homing_duration`); :meth:`disconnect_switch` makes the search
  fail with ALARM:9 after 1.5 × the travel.
- A motion line is answered ``ok`` when it is queued; the cycle starts after
  the next status poll, which still reports ``Idle`` at the old position (the
  window between a line's ``ok`` and GRBL's auto cycle start).
- Jogging, ``$J=…`` (system.c, gcode.c, jog.c, protocol.c, serial.c; doc/markdown/jogging.md): accepted only
  in Idle or Jog (``error:8``; ``$J`` without ``=``: ``error:3``); F required on every jog and not modal
  (``error:22``); besides the axis words only G90/G91, G20/G21 and G53, for that jog alone (G0, G1, G4, M…:
  ``error:16``; S, T, P: unused words, ``error:36``); with soft limits a target outside the machine travel is
  ``error:15``, nothing moves and no alarm. The jog starts at once in the state ``Jog`` (jog_execute wakes the
  steppers: no cycle-start window) on the same trapezoid as a G1 line, its rate capped by $11x; further jogs
  queue behind it (each from rest here, where GRBL's planner joins them), a G91 jog from the last one's
  target; the parser keeps its modes. G-code during a jog: ``error:9``. A jog cancel 0x85 (acted on only in
  Jog) or a feed hold ``!`` during a jog decelerates it from its speed to rest at its acceleration (v/a
  seconds, v²/2a further on), the report saying ``Jog`` meanwhile, then flushes the queued jogs and returns to
  ``Idle`` with the position kept and the parser synced to it; ``~`` does not resume it. A soft reset before
  the axes are at rest, decelerating or not, is a reset in motion: ALARM:3, the position lost. A feed hold
  at rest is a completed hold, ``Hold:0``, until ``~`` or a reset (jogging.md: a hold sent after a jog ended
  "inadvertently suspends" the board; GRBL then reads no line until the resume, the emulator still answers).
- ``$$``, ``$N=value``, ``$I`` (``[VER:1.1h.20190825:…]``, ``[OPT:V,15,128]``),
  ``$X``, ``G90``/``G91``, ``G0``/``G1`` with a feed rate, ``G4``,
  ``M3 S…``/``M5`` (the PWM output a light may hang on), and the real-time
  bytes ``?`` ``!`` ``~`` 0x18 0x85 wherever they appear in the stream;
  ``G53`` for machine coordinates, and a work offset (:attr:`work_offset`,
  what a G54 or G92 left by another program does) on targets without it.

Motion: a line from rest to rest runs GRBL's trapezoid (planner.c): the
block accelerates at $12x and cruises at its feed rate, each capped so that
no axis exceeds its own $12x or $11x (``limit_value_by_axis_maximum``), and
decelerates to stop at its target; a line too short to reach the rate is a
triangle. Machine time: the rig's ``clock`` when one is given (the sim-grbl
back end shares its virtual clock, so that the board moves in rig time
whether it is polled or not, and :meth:`physical_at` gives the trajectory the
simulated camera integrates a fly-scan frame over); without one, ``step_s`` of
machine time passes at each status poll, so a driver that polls moves the
machine and a test never waits on the wall clock. One deliberate difference from the firmware: GRBL answers no
``?`` during a homing cycle (it sends one deferred report at its end); the
emulator answers each with ``<Home|…>`` so that the polls that pace the rig's
virtual clock get a reply — ``silent_homing=True`` restores the firmware's
silence (and costs a test one read timeout per poll).

Faults for tests: :meth:`trip_hard_limit` (ALARM:1 mid-move),
``hard_limit_at_move`` (the N-th move runs into a switch), :meth:`power_cycle`,
:meth:`reboot_on_next_byte` (an Arduino's DTR auto-reset when a port opens),
:meth:`disconnect_switch`, :meth:`unplug` (the port vanishes), :meth:`push` (an
unsolicited line in the middle of an exchange), :meth:`garble_next` (the next
reply corrupted), :meth:`mute` (stop answering).
"""

from __future__ import annotations

from simulator.pty_device import PtyDevice

__all__ = ["GrblEmulator", "DEFAULT_SETTINGS", "HOMING_CYCLES"]

DEFAULT_SETTINGS = {
    0: 10.0, 1: 25.0, 10: 1.0, 20: 1.0, 21: 1.0, 22: 1.0, 23: 0.0, 24: 25.0, 25: 500.0, 26: 250.0, 27: 1.0,
    100: 88.889, 101: 88.889, 102: 88.889, 110: 1800.0, 111: 1800.0, 112: 1800.0,
    120: 50.0, 121: 50.0, 122: 50.0, 130: 360.0, 131: 360.0, 132: 360.0,
}

#: GRBL 1.1's default homing cycles (config.h: HOMING_CYCLE_0 = Z, HOMING_CYCLE_1
#: = X and Y); a fork's further axes home one after the other
HOMING_CYCLES = ("Z", "XY", "A", "B", "C")

_LETTERS = "XYZABC"
_VERSION_BUILD = "20190830"  # GRBL 1.1h's build date (grbl.h, GRBL_VERSION_BUILD)


class _Move:
    """One block from rest to rest along a straight line (GRBL's planner.c with no block after it): accelerate
    at ``accel`` (units/s²) to ``rate`` (units/s), cruise, decelerate to stop at the target; a triangle where the
    block is too short to reach the rate. Positions in units from the switches; ``stopped``: a hold froze it;
    :meth:`decelerate`: a hold that ramps it down (a jog's cancel)."""

    def __init__(self, t0: float, start: dict, target: dict, rate: float, accel: float):
        self.t0, self.start, self.target = float(t0), dict(start), dict(target)
        self.length = sum((target[a] - start[a]) ** 2 for a in start) ** 0.5
        v, a = float(rate), float(accel)
        if v * v / a > self.length:  # no room to reach the rate: a triangle
            v = (a * self.length) ** 0.5
        self.v, self.a = v, a
        self.ramp = v / a if v > 0 else 0.0
        self.cruise = (self.length - v * self.ramp) / v if v > 0 else 0.0
        self.duration = 2.0 * self.ramp + self.cruise  # the planned profile's
        self.end = self.t0 + self.duration  # when it comes to rest (sooner after a deceleration)
        self.stopped = float("inf")
        self.cut: tuple[float, float, float] | None = None  # (t, s, v) where a deceleration began

    def decelerate(self, t: float) -> None:
        """From machine time t, down from the speed there to rest at the block's acceleration (stepper.c's
        RAMP_DECEL of a hold: ``v²/2a`` further on, ``v/a`` later), never past the target."""
        if self.cut is not None or t >= self.end:
            return
        s, v = self.distance(t), self.speed(t)
        self.cut = (max(t, self.t0), s, v)
        self.end = self.cut[0] + (v / self.a if v > 0 else 0.0)

    def distance(self, t: float) -> float:
        t = min(t, self.stopped)
        if self.cut is not None and t >= self.cut[0]:
            tc, s, v = self.cut
            dt = min(t - tc, v / self.a if v > 0 else 0.0)
            return min(self.length, s + v * dt - 0.5 * self.a * dt * dt)
        tau = t - self.t0
        total = self.duration
        if tau <= 0 or self.length == 0:
            return 0.0
        if tau >= total:
            return self.length
        if tau < self.ramp:
            return 0.5 * self.a * tau * tau
        if tau < self.ramp + self.cruise:
            return 0.5 * self.v * self.ramp + self.v * (tau - self.ramp)
        r = total - tau
        return self.length - 0.5 * self.a * r * r

    def speed(self, t: float) -> float:
        if t >= self.stopped:
            return 0.0
        if self.cut is not None and t >= self.cut[0]:
            return max(0.0, self.cut[2] - self.a * (t - self.cut[0]))
        tau = t - self.t0
        total = self.duration
        if tau <= 0 or tau >= total:
            return 0.0
        return min(self.v, self.a * tau, self.a * (total - tau))

    def at(self, t: float) -> dict:
        if self.length == 0:
            return dict(self.target)
        s = self.distance(t)
        if s >= self.length:
            return dict(self.target)
        f = s / self.length
        return {k: self.start[k] + (self.target[k] - self.start[k]) * f for k in self.start}


class GrblEmulator(PtyDevice):
    """``axes``: the board's axis letters (stock GRBL: X, Y, Z; forks add A,
    B, C). ``start_at``: where the axes physically stand at power-up, in
    units from their switches (≤ 0; the board reads 0 there)."""

    thread_name = "grbl-emulator"

    def __init__(self, settings: dict | None = None, axes: str = "XYZ", step_s: float = 0.2,
                 version: str = "1.1h", hard_limit_at_move: int = 0, start_at: dict | None = None,
                 build_info: str = "", silent_homing: bool = False, clock=None):
        super().__init__()
        self.clock = clock  # machine time: the rig's clock, or (None) step_s per status poll
        self._t = 0.0  # machine time without a clock
        self.run: _Move | None = None  # the block being executed
        self._jogs: list[tuple[dict, float]] = []  # jogs queued behind the running one: (machine target, rate)
        self._jog_cancel = False  # a jog cancel (0x85, or a hold in Jog) is decelerating the jog
        self._past: list[_Move] = []  # the last few blocks run (the camera's truth over an exposure)
        self.settings = dict(DEFAULT_SETTINGS if settings is None else settings)
        self.axes = axes
        self.step_s = float(step_s)
        self.version = version
        self.build_info = build_info
        self.silent_homing = bool(silent_homing)
        # the physical position (units from the switch) and where the board's machine 0 is in it
        self.phys = {a: float((start_at or {}).get(a, 0.0)) for a in axes}
        self.origin = dict(self.phys)
        self.target = dict(self.mpos)
        self.feed = None  # the modal F word (units/min)
        self.rate = 0.0  # the current move's rate (units/min)
        self.absolute = True
        self.state = "Alarm" if self._s(22) == 1.0 else "Idle"  # HOMING_INIT_LOCK
        self.homed = False  # the board's position agrees with the switches
        self.held = False
        self.critical = False  # after ALARM:1/2: deaf to all but a reset
        self.queued = False  # a motion line answered ok, its cycle not started yet
        self.homing_left = None  # machine seconds left in a homing cycle
        self._homing_at = 0.0  # machine time when homing_left was last counted
        self.switch_missing = set()
        self.work_offset = {a: 0.0 for a in axes}  # G54 (+G92) left from another program: work = machine − offset
        self._line_pending = False  # a line whose ok comes after the reset that ends a critical alarm
        self._reboot_armed = False
        self.spindle = 0.0
        self.lines: list[str] = []  # every line received (for the tests' byte-exact checks)
        self.polled: list[float] = []  # the machine time of every status poll (the tests count their rate)
        self.resets = 0
        self._buf = b""
        self.moves = 0
        self.hard_limit_at_move = int(hard_limit_at_move)  # fault: the N-th move runs into a limit switch

    def _s(self, k: int, default: float = 0.0) -> float:
        return float(self.settings.get(k, DEFAULT_SETTINGS.get(k, default)))

    @property
    def mpos(self) -> dict:
        """The machine position the board reports."""
        return {a: self.phys[a] - self.origin[a] for a in self.axes}

    def physical(self, letter: str) -> float:
        """Where the axis really stands, in units from its switch (the truth
        behind the board's report): at the clock's now when the board runs on one."""
        if self.clock is not None and self.run is not None:
            return self.run.at(self.clock.now())[letter]
        return self.phys[letter]

    def _on_start(self) -> None:
        self._banner()

    # ------------------------------------------------------------ faults
    def trip_hard_limit(self) -> None:
        with self._lock:
            self._critical_alarm(1)

    def push(self, line: str) -> None:
        """An unsolicited line, e.g. in the middle of an exchange."""
        with self._lock:
            self._send(line)

    def power_cycle(self) -> None:
        """The board loses power and boots: the axes stay where they are, the
        machine position reads 0 there, the lock is on if homing is enabled."""
        with self._lock:
            self._boot()

    def _boot(self) -> None:
        """Power-up (the caller holds the lock)."""
        self._halt(self._now())
        self.origin = dict(self.phys)
        self.target = dict(self.mpos)
        self.homed = self.critical = self.held = self.queued = self._line_pending = False
        self.homing_left = None
        self.feed, self.absolute, self.spindle = None, True, 0.0
        self.state = "Alarm" if self._s(22) == 1.0 else "Idle"
        self._banner()

    def reboot_on_next_byte(self) -> None:
        """What an Arduino's DTR auto-reset does when a host opens the port:
        the board reboots, and the first bytes sent lose themselves in its
        boot (here: the next byte received is dropped and the board boots)."""
        with self._lock:
            self._reboot_armed = True

    def disconnect_switch(self, letter: str) -> None:
        """The axis's home switch is unwired: homing searches and fails (ALARM:9)."""
        with self._lock:
            self.switch_missing.add(letter)

    # ------------------------------------------------------------ the machine
    def _banner(self) -> None:
        self._send("")  # report_init_message: "\r\nGrbl …\r\n"
        self._send(f"Grbl {self.version} ['$' for help]")
        if self.state == "Alarm":
            self._send("[MSG:'$H'|'$X' to unlock]")

    def _critical_alarm(self, code: int) -> None:
        """ALARM:1 (position lost) or ALARM:2 (kept): the board stops, reports,
        and waits for a reset."""
        self._halt(self._now())
        self.state, self.target, self.queued, self.held = "Alarm", dict(self.mpos), False, False
        self.homing_left = None
        if code == 1:
            self.homed = False
        self.critical = True
        self.spindle = 0.0
        self._send(f"ALARM:{code}")
        self._send("[MSG:Reset to continue]")

    def _reset(self) -> None:
        self.resets += 1
        self._halt(self._now())
        if self.critical:
            self.critical = False  # out of the critical loop: still in the alarm state
            if self._line_pending:
                self._send("ok")
        elif self.state == "Home":
            self.state, self.homed, self.homing_left = "Alarm", False, None
            self._send("ALARM:6")
            self._send("ok")  # system_execute_line returns STATUS_OK for the aborted $H
        elif self.state in ("Run", "Jog") and not self.held:
            self.state, self.homed = "Alarm", False
            self._send("ALARM:3")
        elif self.state in ("Run", "Jog", "Hold"):
            self.state = "Idle"  # a reset in a completed hold keeps the position
        self.target = dict(self.mpos)
        self.held = self.queued = self._line_pending = False
        self.feed = None
        self.absolute = True
        self.spindle = 0.0
        self._banner()

    def homing_duration(self) -> float:
        """Machine seconds GRBL's homing cycle takes from where the axes stand
        (limits.c, limits_go_home): per cycle, the search at the seek rate to
        the farthest switch, a pull-off, the locate at the feed rate over the
        pull-off, the final pull-off, and the debounce delay $26 after each;
        each rate capped by the slowest axis of the cycle (the planner limits
        the vector so that no axis exceeds its $11x)."""
        total = 0.0
        for cycle in HOMING_CYCLES:
            axes = [a for a in cycle if a in self.axes]
            if not axes:
                continue
            cap = min(self._s(110 + _LETTERS.index(a), 1e9) for a in axes)
            seek, feed = min(self._s(25), cap) / 60.0, min(self._s(24), cap) / 60.0
            pull = self._s(27)
            search = max((1.5 * self._s(130 + _LETTERS.index(a)) if a in self.switch_missing
                          else -self.phys[a]) for a in axes)
            total += search / seek + pull / seek + pull / feed + pull / seek + 4 * self._s(26) / 1000.0
        return total

    def _home_done(self) -> None:
        missing = [a for a in self.axes if a in self.switch_missing]
        if missing:
            self._past = []
            for a in missing:  # searched 1.5 × the travel towards the switch and found nothing
                self.phys[a] = min(0.0, self.phys[a] + 1.5 * self._s(130 + _LETTERS.index(a)))
            self.state, self.homed, self.homing_left = "Alarm", False, None
            self._send("ALARM:9")
            self._send("ok")  # the $H line's status (STATUS_OK after the abort), then the reset's banner
            self._reset_after_alarm()
            return
        pull = self._s(27)
        self._past = []  # the axes stand at the pull-off now, not where the last block left them
        for a in self.axes:
            self.phys[a] = -pull
            self.origin[a] = 0.0  # the switch is machine 0
        self.target = dict(self.mpos)
        self.homing_left = None
        self.homed, self.state = True, "Idle"
        self._send(self._report("Home"))  # the deferred status report, then the $H line's ok
        self._send("ok")

    def _reset_after_alarm(self) -> None:
        """mc_reset after a failed homing: the board re-initialises and prints its banner."""
        self.target = dict(self.mpos)
        self.held = self.queued = False
        self.feed, self.absolute, self.spindle = None, True, 0.0
        self._banner()

    # ------------------------------------------------------------ machine time and motion
    def _now(self) -> float:
        return self.clock.now() if self.clock is not None else self._t

    def _begin(self, now: float, target: dict | None = None, rate: float | None = None) -> None:
        """Start the block to ``target`` (machine coordinates; default :attr:`target`) at ``rate`` (units/min;
        default :attr:`rate`) from where the axes stand (at rest: a cycle start, a resume, a jog)."""
        start = dict(self.phys)
        machine = self.target if target is None else target
        target = {a: machine[a] + self.origin[a] for a in self.axes}
        d = {a: abs(target[a] - start[a]) for a in self.axes}
        norm = sum(v * v for v in d.values()) ** 0.5
        # limit_value_by_axis_maximum: the block's acceleration is the largest at which no axis exceeds its $12x
        accel = min((self._s(120 + _LETTERS.index(a), 1e9) * norm / d[a] for a in self.axes if d[a] > 0),
                    default=1e9)
        self.run = _Move(now, start, target, (self.rate if rate is None else rate) / 60.0, accel)
        self._past = (self._past + [self.run])[-4:]

    def _halt(self, now: float) -> None:
        """The block stops where it is now (a hold, an alarm, a reset); one that has ended by now leaves the
        machine idle, as the polls it was not given would have found it."""
        self._sync(now)
        if self.run is not None:
            self.run.stopped = now
            self.run = None
        self._jogs = []  # the planner's queued jogs go with it

    def _sync(self, now: float) -> None:
        """The axes where the running block has them at ``now``; at its end the next queued jog starts (from
        rest, where GRBL's planner would join the blocks), or the machine is idle. A jog that ends leaves the
        parser at the jog's target; one cancelled, at where it stopped (protocol.c: plan_reset, gc_sync_position)."""
        while self.run is not None:
            self.phys.update(self.run.at(now))
            if now < self.run.end:
                return
            end = self.run.end
            self.phys.update(self.run.at(end))
            self.run = None
            if self.state == "Jog" and self._jogs and not self._jog_cancel:
                target, rate = self._jogs.pop(0)
                self._begin(end, target, rate)
                continue
            if self.state == "Jog" and self._jog_cancel:
                self.target = dict(self.mpos)
            self._jogs, self._jog_cancel = [], False
            self.state = "Idle"

    def _cancel_jog(self, now: float) -> None:
        """A jog cancel, or a feed hold in Jog (protocol.c: a hold never takes JOG to HOLD; SUSPEND_JOG_CANCEL):
        the jog decelerates to rest at its acceleration, the state staying Jog meanwhile, the queued jogs flushed."""
        if self.state != "Jog" or self._jog_cancel or self.run is None:
            return
        self.run.decelerate(now)
        self._jogs, self._jog_cancel = [], True

    def position_at(self, t: float) -> dict:
        """The physical position (units from the switches) at machine time ``t`` on the blocks run lately: the
        trajectory behind the status reports (for the simulated camera's exposure; meaningful with a clock)."""
        with self._lock:
            for move in reversed(self._past):
                if t >= move.t0:
                    return move.at(t)
            return dict(self._past[0].start) if self._past else dict(self.phys)

    def moving_between(self, t0: float, t1: float) -> bool:
        """Whether a block ran at some time in [t0, t1)."""
        with self._lock:
            return any(m.end > m.t0 and t0 < min(m.end, m.stopped) and t1 > m.t0 for m in self._past)

    def _advance(self) -> None:
        """One status poll: machine time passes (step_s of it without a clock), motion or homing follows it."""
        if self.clock is None:
            self._t += self.step_s
        now = self._now()
        if self.state == "Home":
            self.homing_left -= now - self._homing_at
            self._homing_at = now
            if self.homing_left <= 0:
                self._home_done()
            return
        if self.queued:
            self.queued = False  # the cycle starts after this poll: this report still says Idle
            self.state = "Run"
            if not self.held:
                self._begin(now)
            return
        if self.state not in ("Run", "Jog") or self.held:
            return
        if self.hard_limit_at_move and self.moves == self.hard_limit_at_move:
            self.hard_limit_at_move = 0
            self._critical_alarm(1)
            return
        self._sync(now)

    def _report(self, state: str) -> str:
        pos = ",".join(f"{v:.3f}" for v in self.mpos.values())
        # FS: the real-time feed rate (st_get_realtime_rate), on the ramps too
        feed = self.run.speed(self._now()) * 60.0 if state in ("Run", "Jog") and self.run is not None else 0.0
        return f"<{state}|MPos:{pos}|FS:{feed:.0f},{self.spindle:.0f}>"

    def _status(self) -> str | None:
        shown = "Idle" if self.queued else None
        homing = self.state == "Home"
        self._advance()
        if homing and self.state != "Home":
            return None  # the cycle ended at this poll: its deferred report and the ok are sent
        if self.state == "Home":
            return None if self.silent_homing else self._report("Home")
        if shown is None:
            shown = "Hold:0" if self.held and self.state == "Run" else self.state
        return self._report(shown)

    def _line(self, line: str) -> str | None:
        """The reply to one line (an ok, an error, or lines ending in ok; None:
        no reply now)."""
        self.lines.append(line)
        self._sync(self._now())  # a block that ended since the last poll has ended for this line too
        s = line.strip().upper().replace(" ", "")
        if len(line) > 80:
            return "error:11"
        if self.state == "Home":
            return None  # GRBL reads no line until its homing cycle ends (the host waits for the $H's ok)
        if s == "":
            return "ok"
        if s == "$$":
            body = [f"${k}={v:.3f}" if v != int(v) or k >= 100 or k in (24, 25, 27) else f"${k}={int(v)}"
                    for k, v in sorted(self.settings.items())]
            return "\n".join(body + ["ok"])
        if s.startswith("$J"):
            # system.c: a jog only in Idle or Jog, and only as "$J="
            if self.state not in ("Idle", "Jog"):
                return "error:8"
            return self._jog(s[3:]) if s[2:3] == "=" else "error:3"
        if s == "$I":
            return f"[VER:{self.version}.{_VERSION_BUILD}:{self.build_info}]\n[OPT:V,15,128]\nok"
        if s == "$X":
            if self.state == "Alarm":
                self.state = "Idle"
                return "[MSG:Caution: Unlocked]\nok"
            return "ok"
        if s == "$H":
            if self._s(22) != 1.0:
                return "error:5"
            if self.state not in ("Idle", "Alarm"):
                return "error:8"
            for a in self.axes:  # sys_position is zeroed as each cycle starts: the old position is gone
                self.origin[a] = self.phys[a]
            self.homed = False
            self.state = "Home"
            self.homing_left = self.homing_duration()
            self._homing_at = self._now()
            return None  # ok when the cycle ends
        if s.startswith("$") and "=" in s:
            k, _, v = s[1:].partition("=")
            try:
                self.settings[int(k)] = float(v)
            except ValueError:
                return "error:2"
            return "ok"
        if s.startswith("$"):
            return "error:3"
        if self.state in ("Alarm", "Jog"):
            return "error:9"  # protocol.c: G-code is locked out in the alarm and jog states
        return self._gcode(s)

    @staticmethod
    def _words(s: str) -> list | str:
        """The words of a line, or the error its syntax earns."""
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
        return words

    def _jog(self, body: str) -> str:
        """``$J=…`` in Idle or Jog (gcode.c, jog.c of GRBL 1.1h): F required and not modal (error:22); besides
        the axis words only G90/G91, G20/G21 and G53, for this jog alone (another command: error:16; an S, T or
        P: unused, error:36); a target past the travel with soft limits on: error:15, nothing moves, no alarm.
        The jog starts at once in the state Jog, or queues behind the running one; the parser keeps its modes
        and takes the target as its position (a later G91 jog starts from it)."""
        words = self._words(body)
        if isinstance(words, str):
            return words
        absolute, machine, scale, feed, target, commands, unused = self.absolute, False, 1.0, None, {}, False, False
        for letter, v in words:
            if letter == "G" and v in (90.0, 91.0):
                absolute = v == 90.0
            elif letter == "G" and v in (20.0, 21.0):
                scale = 25.4 if v == 20.0 else 1.0
            elif letter == "G" and v == 53.0:
                machine = True
            elif (letter == "G" and v in (0.0, 1.0, 4.0)) or (letter == "M" and v in (3.0, 4.0, 5.0)):
                commands = True  # a command GRBL knows but a jog may not carry
            elif letter == "F":
                feed = v
            elif letter == "N":
                pass
            elif letter in "STP":
                unused = True
            elif letter in self.axes:
                target[letter] = v
            else:
                return "error:20"
        if feed is None:
            return "error:22"
        if unused and not any(k == "G" and v == 4.0 for k, v in words):
            return "error:36"
        if commands:
            return "error:16"
        new = dict(self.target)  # from the parser's position: the last jog's target while one is queued
        for a, v in target.items():
            v *= scale
            new[a] = v if machine else (v + self.work_offset[a] if absolute else self.target[a] + v)
        if self._s(20) == 1.0 and any(not -self._s(130 + _LETTERS.index(a), 1e9) <= new[a] <= 0.0
                                      for a in self.axes):
            return "error:15"  # jog.c: system_check_travel_limits, the jog ignored without an alarm
        d = {a: abs(new[a] - self.target[a]) for a in self.axes}
        if not any(d.values()):
            return "ok"  # the planner drops an empty block: nothing runs
        norm = sum(v * v for v in d.values()) ** 0.5
        cap = min(self._s(110 + _LETTERS.index(a), 1e9) * norm / d[a] for a in self.axes if d[a] > 0)
        rate = min(feed * scale, cap)
        self.target = new
        self.moves += 1
        if self._jog_cancel:
            return "ok"  # planned, and flushed with the rest when the cancelled jog comes to rest
        if self.state == "Idle":
            self.state = "Jog"  # jog_execute wakes the steppers itself: no cycle-start window
            self._begin(self._now(), new, rate)
        else:
            self._jogs.append((new, rate))
        return "ok"

    def _gcode(self, s: str) -> str | None:
        words = self._words(s)
        if isinstance(words, str):
            return words
        motion, target, machine = None, {}, False
        for letter, v in words:
            if letter == "G" and v in (90.0, 91.0):
                self.absolute = v == 90.0
            elif letter == "G" and v == 53.0:
                machine = True  # this block's targets are machine coordinates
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
                if not self.absolute:
                    new[a] = self.target[a] + v
                else:
                    new[a] = v if machine else v + self.work_offset[a]
            if self._s(20) == 1.0:
                for k, a in enumerate(self.axes):
                    if not -self._s(130 + _LETTERS.index(a), 1e9) <= new[a] <= 0.0:
                        # limits_soft_check: the line's ok comes only after the reset (gc_execute_line
                        # returns STATUS_OK once mc_line is aborted), before the banner
                        self._critical_alarm(2)
                        self._line_pending = True
                        return None
            # $11x caps each axis's own rate: the vector rate is the fastest at
            # which no moving axis exceeds its cap (G0 moves at that rate)
            d = {a: abs(new[a] - self.target[a]) for a in self.axes}
            norm = sum(v * v for v in d.values()) ** 0.5
            cap = min((self._s(110 + _LETTERS.index(a), 1e9) * norm / d[a] for a in self.axes if d[a] > 0),
                      default=1e9)
            self.rate = min(self.feed, cap) if motion == 1.0 else cap
            self.target = new
            if self.state == "Run" and not self.held and self.run is not None:
                self._halt(self._now())  # a new target while running: the emulator replans from rest
                if self.state == "Run":
                    self._begin(self._now())
            if self.state == "Idle":
                self.queued = True
            self.moves += 1
        return "ok"

    # ------------------------------------------------------------ I/O
    def _feed(self, chunk: bytes) -> None:
        for b in chunk:
            c = bytes([b])
            if self._reboot_armed:
                self._reboot_armed = False
                self._boot()
                continue
            if c == b"\x18":
                self._reset()
                self._buf = b""  # serial_reset_read_buffer
            elif self.critical:
                continue  # the critical loop: nothing but a reset is heard
            elif c == b"?":
                self.polled.append(self._now())
                out = self._status()
                if out is not None:
                    self._send(out)
            elif c == b"!":
                self._sync(self._now())
                if self.state == "Jog":
                    self._cancel_jog(self._now())  # a hold cancels a jog: it decelerates, then Idle
                elif self.state == "Run" or self.queued:
                    self._halt(self._now())  # the emulator holds at once (GRBL decelerates to Hold:0)
                    self.held = True
                elif self.state == "Idle":
                    self.state, self.held = "Run", True  # a hold at rest is complete at once: Hold:0
            elif c == b"~":
                if self.held and self.state == "Run" and not self.queued:
                    self._begin(self._now())  # the rest of the block, from rest (none: Idle at the next look)
                self.held = False
            elif c == b"\x85":
                self._sync(self._now())
                self._cancel_jog(self._now())  # serial.c: only in Jog
            elif c == b"\n":
                line = self._buf.decode("ascii", "replace").rstrip("\r")
                self._buf = b""
                out = self._line(line)
                if out is not None:
                    for part in out.split("\n"):
                        self._send(part)
            else:
                self._buf += c
