"""GRBL 1.1 motion controller over a serial link (issues 8 and 13).

One controller drives several gonio axes, each mapped to a GRBL axis letter;
degrees are GRBL "units" (steps per unit make them so). GRBL's machine space
after homing is [-max travel, 0]; a gonio axis whose home switch sits at
``home_deg`` has machine coordinate ``deg - home_deg``.

Connect soft-resets the board (0x18: a known parser state and its banner,
after the empty line GRBL prints before it; an idle board keeps its machine
position through it), reads ``$$`` and ``$I``, polls one status report, and
checks the board's axes (the report's coordinates and the ``$$`` axis
settings) against the rig's letters. Every line is sent and its ``ok`` /
``error:N`` awaited before the next (send-response: the robust mode, and the
only one for settings). Status is polled with ``?`` at ``poll_s`` (≥ 0.2 s:
GRBL's 5 Hz) on the rig clock. Pushed lines (status reports, ``[MSG:…]``,
``ALARM:N``, the banner) are handled wherever they arrive. Soft limits are
checked in degrees before any line is sent.

Alarms are decoded to what the board needs next and the driver does it: after
a hard or soft limit (ALARM:1, 2) GRBL answers nothing until a soft reset, so
the driver resets it, and unlocks it ($X) where the position is kept
(ALARM:2); after the alarms that lose the position (1, 3, 6–10) the axes are
not homed. A move has arrived when the board reports ``Idle`` with its
machine position at the target within a step (an ``Idle`` seen between a
line's ``ok`` and the start of its cycle is not arrival). Homing polls on the
rig clock with a deadline from the board's own rates (``$25`` as the axes'
``$11x`` cap it) and, past it, resets the board so that it answers again.

Fly scans (issue 17): :meth:`GrblAxis.sweep_to` sends one G1 line at the
sweep's feed rate. GRBL runs a line from rest to rest as a trapezoid at the
board's own $12x and the line's F (capped by $11x), so the driver knows the
trajectory once it knows when the cycle started: the first status report
after the line anchors it on the rig clock (idle at the start: it starts now;
already running: the ramp's time back), and later reports check it (one that
strays by more than two of the report's thousandths re-anchors it, counted in
:attr:`GrblSweep.reanchored`). Frames come faster than GRBL's 5 Hz of status
polls, so between polls the stage's positions are the trajectory's, and
:meth:`GrblAxis.sweep_passes` tells the engine when the arm passes a frame's
start.

Between commands a :class:`GrblStage` keeps what a soft reset does not lose
and the board cannot say — that it was homed or zeroed, and the angles of its
machine zero — in a state file (``state_file``) with the board's identity
(version, ``$I`` build info, axes, steps per unit) and its machine position;
on connect, an idle board at that position is taken as homed, a board in its
alarm lock (power-up, or an alarm that lost the position) or elsewhere is not.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from drivers.clock import Clock, WallClock
from drivers.devices import Axis, AxisLimits, Light, Stage
from drivers.errors import ConfigurationError, DeviceError, DeviceTimeout, Disconnected, NotHomed
from drivers.grbl_protocol import (
    AXIS_LETTERS,
    CRITICAL,
    POSITION_LOST,
    REALTIME,
    RESETS_ITSELF,
    Status,
    alarm_message,
    classify,
    error_message,
    move_line,
    parse_build_info,
    parse_settings,
    parse_status,
)
from drivers.serialio import SerialLink
from drivers.statefile import read_state, write_state

__all__ = ["GrblAxisSpec", "GrblController", "GrblAxis", "GrblStage", "GrblLight", "GrblSweep", "ControllerError",
           "ControllerAlarm"]

#: the state file's format (a newer driver may read an older file, never the reverse)
STATE_FORMAT = 1


class ControllerError(DeviceError):
    """The controller refused a line (``error:N``)."""


class ControllerAlarm(DeviceError):
    """The controller raised an alarm (``ALARM:N``); ``code`` says which,
    the message what the driver did about it and what the user must do."""

    def __init__(self, device: str, code: int, state: str | None = None, detail: str = ""):
        self.code = int(code)
        super().__init__(device, alarm_message(code) + (f" {detail}" if detail else ""), state)


@dataclass(frozen=True)
class GrblAxisSpec:
    name: str
    letter: str
    min: float
    max: float
    max_speed: float  # deg/s
    acceleration: float  # deg/s²
    settle_s: float = 0.0
    home_deg: float | None = None  # the angle at the home switch (machine 0); default: max

    @property
    def zero(self) -> float:
        return self.max if self.home_deg is None else float(self.home_deg)


class GrblSweep:
    """The trajectory of one sweep line, as GRBL runs it (planner.c, a block from rest to rest): accelerate at
    ``accel`` (units/s²) to ``rate`` (units/s), cruise, decelerate to stop at ``target`` (a triangle when too
    short to reach the rate); machine units, rig time. ``t_start`` is None until a status report anchors it."""

    def __init__(self, letter: str, start: float, target: float, rate: float, accel: float, tolerance: float):
        self.letter, self.start, self.target = letter, float(start), float(target)
        self.length = abs(self.target - self.start)
        self.sign = 1.0 if self.target >= self.start else -1.0
        v, a = float(rate), float(accel)
        if v * v / a > self.length:  # no room to reach the rate: a triangle
            v = math.sqrt(a * self.length)
        self.v, self.a = v, a
        self.ramp = v / a if v > 0 else 0.0
        self.cruise = (self.length - v * self.ramp) / v if v > 0 else 0.0
        self.duration = 2.0 * self.ramp + self.cruise
        self.tolerance = float(tolerance)  # how far a report may stray before the anchor moves
        self.t_start: float | None = None
        self.reanchored = 0
        self._coarse = False  # anchored on the ramp, where a report's quantum is amplified (τ = √(2s/a))

    def _distance(self, tau: float) -> float:
        if tau <= 0:
            return 0.0
        if tau >= self.duration:
            return self.length
        if tau < self.ramp:
            return 0.5 * self.a * tau * tau
        if tau < self.ramp + self.cruise:
            return 0.5 * self.v * self.ramp + self.v * (tau - self.ramp)
        r = self.duration - tau
        return self.length - 0.5 * self.a * r * r

    def _tau(self, s: float) -> float:
        """The time from the cycle's start at which the axis has travelled ``s`` (the trapezoid's inverse)."""
        s = min(max(s, 0.0), self.length)
        head = 0.5 * self.v * self.ramp
        if s <= head:
            return math.sqrt(2.0 * s / self.a)
        if s <= self.length - head:
            return self.ramp + (s - head) / self.v
        return self.duration - math.sqrt(2.0 * (self.length - s) / self.a)

    def at(self, t: float) -> float:
        """The machine position at rig time t (at the start until anchored)."""
        if self.t_start is None:
            return self.start
        return self.start + self.sign * self._distance(t - self.t_start)

    def passes(self, x: float) -> float | None:
        """The rig time at which the axis passes machine position x (None until anchored)."""
        if self.t_start is None:
            return None
        return self.t_start + self._tau(self.sign * (x - self.start))

    def observe(self, t: float, x: float, state: str) -> None:
        """A status report at rig time t with the axis at x (machine units, three decimals)."""
        s = self.sign * (x - self.start)
        if self.t_start is None:
            if state == "Idle" and abs(s) <= self.tolerance:
                self.t_start = t  # the cycle starts after this report (the window after the line's ok)
            elif state == "Run" or (state == "Idle" and s > 0):
                # already moving (a real board starts its cycle within milliseconds of the ok, and its first
                # steps may not show yet): the ramp's time back
                self.t_start = t - self._tau(max(s, 0.0))
                self._coarse = True
            return
        tau = t - self.t_start
        if state == "Run" and self._coarse and self.ramp < tau < self.ramp + self.cruise \
                and self.ramp < self._tau(s) < self.ramp + self.cruise:
            # the first report at constant speed: its quantum costs 0.0005/v s there, not √(2 · 0.0005/a)
            self.t_start = t - self._tau(s)
            self._coarse = False
            return
        if state == "Run" and abs(self.at(t) - x) > self.tolerance:
            self.t_start = t - self._tau(s)  # the board is not where its trapezoid says: follow the reports
            self.reanchored += 1


class GrblController:
    """The board behind one serial port."""

    def __init__(self, url: str, clock: Clock | None = None, poll_s: float = 0.2, timeout_s: float = 2.0,
                 homing_timeout_s: float = 120.0, name: str = "grbl"):
        self.link = SerialLink(url, terminator=b"\n", timeout_s=timeout_s, name=name)
        self.clock = clock or WallClock()
        self.poll_s = max(0.2, float(poll_s))
        self.homing_timeout_s = float(homing_timeout_s)  # without settings to scale it
        self.name = name
        self.version = None
        self.build = ""  # the [VER:…] of $I
        self.axes = ""  # the board's axis letters (X, Y, Z on stock GRBL)
        self.homed = False  # the position is valid and its zero known
        self.settings: dict[int, float] = {}
        self.status: Status | None = None
        self.messages: list[str] = []
        self.alarm: int | None = None  # the last alarm seen
        self.booted = False  # the last connect found the board rebooted by the port's opening
        self._wco = None
        self._resetting = False
        self.sweep: GrblSweep | None = None  # the sweep line running, if any
        self.polled_at = -math.inf  # rig time of the last status report

    # ------------------------------------------------------------ lines
    def _write(self, data: bytes) -> None:
        try:
            self.link.write(data)
        except Disconnected:
            self.homed = False
            self.sweep = None
            raise

    def _handle_pushed(self, kind, value, line) -> None:
        if kind == "status":
            try:
                self.status = parse_status(value, self._wco)
            except ValueError as e:
                raise DeviceError(self.name, f"a status report that does not parse: {e} (noise on the line?)",
                                  "unknown") from None
            self._wco = self.status.wco
        elif kind == "alarm":
            self._on_alarm(value)
        elif kind in ("msg", "feedback", "startup"):
            self.messages.append(value)
        elif kind == "banner":
            self.version = value
            self.sweep = None  # a reset, asked for or not: no line runs
            if not self._resetting:
                # a reset no one asked for: power, a USB drop, a DTR pulse, a brown-out — the
                # machine position restarts at 0 wherever the axes stand, and a move in flight is gone
                self.homed = False
                raise DeviceError(self.name, "the board reset itself (it printed its banner unasked: power, a "
                                  "USB drop or a DTR pulse); its position restarted at 0 where the axes stand: "
                                  "home the rig (gonio rig home), or declare its angles again (gonio rig zero)",
                                  "reset, position lost")
        elif kind == "unknown":
            raise DeviceError(self.name, f"a reply that is not GRBL's: {line!r} (sent {self.link.last_sent!r})",
                              "unknown")
        # "blank" (the line before every banner), and a stray ok or setting: nothing to do

    def _read(self, timeout: float | None = None):
        try:
            line = self.link.read_line(timeout)
        except Disconnected:
            self.homed = False
            raise
        return line, *classify(line)

    def _until_banner(self, why: str) -> None:
        """Read up to the banner that follows a reset; every other line is
        kept (messages) or dropped (stale replies, the alarm that the reset
        itself raises)."""
        self._resetting = True
        try:
            for _ in range(100):
                try:
                    line, kind, value = self._read(self.link.timeout_s)
                except DeviceTimeout:
                    raise DeviceTimeout(self.name, f"no GRBL banner after {why} on {self.link.url} (is it a GRBL "
                                        "board, at 115200 baud?)", "unknown") from None
                if kind == "banner":
                    self.version = value
                    return
                if kind in ("msg", "feedback"):
                    self.messages.append(value)
                elif kind == "alarm":
                    self.alarm = value
                    if value in POSITION_LOST:
                        self.homed = False
            raise DeviceError(self.name, f"100 lines after {why} and no GRBL banner (last {line!r})", "unknown")
        finally:
            self._resetting = False

    def reset(self, why: str = "a soft reset") -> None:
        """Soft reset (0x18) and wait for the banner. An idle board, or one in
        a completed hold, keeps its position; one in motion loses it (ALARM:3)."""
        self.sweep = None
        self._write(REALTIME["reset"])
        self._until_banner(why)

    def _on_alarm(self, code: int) -> None:
        """Do what the board needs after ``ALARM:code``, then raise it with
        what was done and what is left to the user."""
        self.alarm = code
        lost = code in POSITION_LOST
        if lost:
            self.homed = False
        done = ""
        if code in CRITICAL:
            # GRBL now prints [MSG:Reset to continue] and answers nothing, not even ?, until a reset
            self.reset(f"ALARM:{code}")
            done = "The driver reset the board (GRBL answers nothing after this alarm until it is reset)"
            if not lost:
                self.command("$X")
                done += " and unlocked it ($X): the position is kept."
            else:
                done += "."
        elif code in RESETS_ITSELF:
            self._until_banner(f"ALARM:{code}")
            done = "The board reset itself."
        if code == 2:
            nxt = (" The target lies outside the board's travel ($130…): the rig file's axis limits and the "
                   "board's max travel disagree.")
        elif lost:
            nxt = (" Home the rig before the next move (gonio rig home), or on a rig without home switches "
                   "declare its angles again (gonio rig zero).")
        else:
            nxt = ""
        raise ControllerAlarm(self.name, code, "alarm: position lost, not homed" if lost else "alarm",
                              (done + nxt).strip())

    def command(self, text: str, timeout: float | None = None) -> list[str]:
        """Send one line, return the lines before its ``ok``; ``error:N`` raises
        ControllerError, ``ALARM:N`` ControllerAlarm (after the driver did
        what the alarm needs)."""
        try:
            self.link.write_line(text)
        except Disconnected:
            self.homed = False
            raise
        out = []
        while True:
            line, kind, value = self._read(timeout)
            if kind == "ok":
                return out
            if kind == "error":
                raise ControllerError(self.name, f"{error_message(value)} (line {text!r})", "idle, line refused")
            if kind == "setting":
                out.append(line)
                continue
            self._handle_pushed(kind, value, line)
            if kind in ("msg", "feedback"):
                out.append(line)

    def poll(self) -> Status:
        """One status report (``?``), timestamped on the rig clock; during a sweep it anchors or checks the
        sweep's trajectory."""
        self._write(REALTIME["status"])
        while True:
            line, kind, value = self._read()
            self._handle_pushed(kind, value, line)
            if kind == "status":
                self.polled_at = self.clock.now()
                self._follow_sweep(self.status)
                return self.status

    def _follow_sweep(self, st: Status) -> None:
        sw = self.sweep
        if sw is None:
            return
        if st.state not in ("Run", "Idle") or st.mpos is None:
            self.sweep = None  # held, in alarm, reset: the trajectory is no longer the line's
            return
        x = st.mpos[AXIS_LETTERS.index(sw.letter)]
        sw.observe(self.polled_at, x, st.state)
        if st.state == "Idle" and abs(x - sw.target) <= sw.tolerance:
            self.sweep = None  # arrived

    # ------------------------------------------------------------ life
    def connect(self, expected: Mapping[int, float] | None = None, strict: bool = False) -> list[str]:
        """Open, reset, read the settings, the build info and one status
        report; returns warnings about settings that differ from ``expected``
        (a refusal with ``strict``). Whether the position is still valid is
        the stage's to decide (:attr:`homed` is False here)."""
        self.link.open()
        try:
            self.booted = self._probe()
            self.reset("a reset")
        except DeviceError as e:
            self.link.close()
            raise DeviceTimeout(self.name, e.what, "not connected") from None
        self.homed = False
        self.settings = parse_settings(self.command("$$"))
        try:
            self.build = parse_build_info(self.command("$I"))
        except ControllerError:
            self.build = ""  # a firmware without $I: identified by version and settings alone
        st = self.poll()
        coords = st.mpos if st.mpos is not None else (st.wpos or ())
        n_settings = sum(1 for i in range(len(AXIS_LETTERS)) if 100 + i in self.settings)
        n = min(len(coords), n_settings) if n_settings else len(coords)
        self.axes = AXIS_LETTERS[:n]
        warnings = []
        for k, v in (expected or {}).items():
            have = self.settings.get(k)
            if have is None or not math.isclose(have, v, rel_tol=1e-6, abs_tol=1e-9):
                warnings.append(f"${k} is {have!r} on the board, the rig file expects {v:g}")
        if warnings and strict:
            self.link.close()
            raise ConfigurationError(self.name, "; ".join(warnings) + " (fix the board's settings or the rig file)")
        return warnings

    def _probe(self) -> bool:
        """Before the connect's reset: did opening the port reboot the board
        (an Arduino's DTR auto-reset: its banner comes instead of the status
        report), and is it still running a move a previous command started
        (a reset now would lose the position: ALARM:3)? Waits for such a move
        to end. True when the board booted. A board that answers nothing (in
        a critical alarm's loop, or booting slowly) is left to the reset."""
        self._write(REALTIME["status"])
        for _ in range(20):
            try:
                line, kind, value = self._read(self.link.timeout_s)
            except DeviceTimeout:
                return False
            if kind == "banner":
                self.version = value
                return True
            if kind != "status":
                continue  # the empty line before a banner, messages, an old reply
            try:
                st = parse_status(value)
            except ValueError:
                return False
            deadline = self.clock.now() + max(60.0, self.homing_timeout_s)
            while st.state in ("Run", "Jog", "Home") and self.clock.now() < deadline:
                self.clock.sleep(self.poll_s)
                st = self.poll()
            if st.state in ("Run", "Jog"):
                self.stop()  # hold first: a reset in a completed hold keeps the position
            return False
        return False

    def close(self) -> None:
        self.link.close()

    def identity(self) -> dict:
        """What names this board and the meaning of its positions: a state
        recorded for another board, or for other steps per unit, is not this one's."""
        return {"url": self.link.url, "version": self.version, "build": self.build, "axes": self.axes,
                "steps_per_unit": {L: self.settings.get(100 + i) for i, L in enumerate(self.axes)},
                "homing_dir_mask": self.settings.get(23)}

    def step(self, letter: str) -> float:
        """One step of the axis in units ($10x steps per unit)."""
        spu = self.settings.get(100 + AXIS_LETTERS.index(letter), 0.0)
        return 1.0 / spu if spu > 0 else 0.001

    def homing_timeout(self) -> float:
        """How long ``$H`` may take, as an upper bound of GRBL's own cycle
        (limits.c): per axis, the search over 1.5 × the longest travel of
        its cycle ($13x), two pull-offs and the locate over 5 × the pull-off
        ($27), the debounce delay $26 after each phase and a ramp into each.
        The board groups axes into cycles (Z, then X and Y, by default) that
        move together at the slowest axis's $11x, and a host cannot read the
        grouping (a build option): so every axis is taken at the seek rate $25
        and feed rate $24 capped by the slowest $11x of all, searching the
        longest travel of all, the axes one after another; plus 10 s, and
        never under 10 s."""
        st = self.settings
        axes = [i for i in range(len(AXIS_LETTERS)) if 130 + i in st]
        if not axes:
            return self.homing_timeout_s
        cap = min(st.get(110 + i, math.inf) for i in axes)
        seek = max(min(st.get(25, 500.0), cap), 1e-6) / 60.0
        feed = max(min(st.get(24, 25.0), cap), 1e-6) / 60.0
        pull = st.get(27, 1.0)
        travel = max(st[130 + i] for i in axes)
        accel = max(min(st.get(120 + i, 10.0) for i in axes), 1e-6)
        per_axis = (1.5 * travel / seek + 2 * pull / seek + 5 * pull / feed + 4 * st.get(26, 250.0) / 1000.0
                    + 4 * seek / accel)
        return max(10.0, len(axes) * per_axis + 10.0)

    def home(self, timeout: float | None = None) -> None:
        """``$H``, polled on the rig clock until its ``ok``. GRBL answers no
        ``?`` while it homes (one deferred report comes at the end), so a poll
        without a reply is waited for ``poll_s`` and not an error. Past the
        deadline the board is reset (ALARM:6), so that it answers again, and
        DeviceTimeout says so."""
        limit = self.homing_timeout() if timeout is None else float(timeout)
        self.homed = False
        self.sweep = None
        self._write(b"$H\n")
        deadline = self.clock.now() + limit
        while True:
            if self.clock.now() >= deadline:
                self._abort_homing(limit)
            self._write(REALTIME["status"])
            replied = False
            while True:
                t0 = self.clock.now()
                try:
                    line, kind, value = self._read(self.poll_s)
                except DeviceTimeout:
                    # silent while homing: the read waited poll_s of wall time; a virtual
                    # rig clock did not see it pass, so let it (or a mute board never times out)
                    self.clock.sleep(max(0.0, self.poll_s - (self.clock.now() - t0)))
                    break
                if kind == "ok":
                    self.homed, self.alarm = True, None
                    return
                if kind == "error":
                    raise ControllerError(self.name, f"{error_message(value)} (line '$H')", "not homed")
                self._handle_pushed(kind, value, line)  # an alarm (ALARM:9: no switch found) raises
                if kind == "status":
                    replied = True
                    break
            if replied:
                self.clock.sleep(self.poll_s)

    def _abort_homing(self, limit: float) -> None:
        self.homed = False
        self.reset("the homing timeout")
        raise DeviceTimeout(self.name, f"homing did not finish within {limit:.0f} s; the driver reset the board "
                            "(GRBL reports ALARM:6, homing reset), so it answers again. Check the home switches and "
                            "their wiring, and the homing rates ($25 seek, $24 feed, each capped by the axis's "
                            "$11x) against the travel ($13x), then home again", "alarm, not homed")

    def unlock(self) -> None:
        self.command("$X")

    def move(self, machine: Mapping[str, float], feed: float) -> None:
        letters = {k: k for k in machine}
        self.command(move_line(dict(machine), letters, feed))

    def _arrived(self, st: Status, target: Mapping[str, float] | None) -> bool:
        if st.state != "Idle":
            return False
        if not target:
            return True
        if st.mpos is None:
            raise DeviceError(self.name, "the board reports work positions without their offset yet", "unknown")
        # within a step, and the 3 decimals the report prints
        return all(abs(st.mpos[AXIS_LETTERS.index(L)] - v) <= self.step(L) + 5e-4 for L, v in target.items())

    def wait_idle(self, timeout: float, target: Mapping[str, float] | None = None) -> Status:
        """Poll until the move has arrived: ``Idle``, and with ``target``
        (machine coordinates by letter) the position at it within a step.
        A move's line is ``ok``-ed when it is queued and GRBL may still report
        ``Idle`` before its cycle starts; without the target check that
        ``Idle`` would pass for arrival."""
        deadline = self.clock.now() + timeout
        while True:
            st = self.poll()
            if self._arrived(st, target):
                return st
            if st.state == "Alarm":
                raise DeviceError(self.name, f"the board went into alarm during the move ({self.messages[-1:]})",
                                  "alarm: unlock with $X or home")
            if self.clock.now() >= deadline:
                if st.state in ("Run", "Jog"):
                    self.hold()
                    raise DeviceTimeout(self.name, f"the move did not end within {timeout:.1f} s (last status "
                                        f"{st.state}); feed hold sent", "held")
                where = ", ".join(f"{L}{st.mpos[AXIS_LETTERS.index(L)]:.3f}" for L in (target or {})) \
                    if st.mpos is not None else "?"
                raise DeviceTimeout(self.name, f"the board is {st.state} at {where} but the move to "
                                    f"{', '.join(f'{L}{v:.3f}' for L, v in (target or {}).items())} has not "
                                    f"arrived within {timeout:.1f} s", st.state)
            self.clock.sleep(self.poll_s)

    def hold(self) -> None:
        self._write(REALTIME["hold"])

    def stop_timeout(self) -> float:
        """How long a feed hold may take to bring the axes to rest: GRBL decelerates a block at its
        acceleration, which no axis's $12x is exceeded by, from at most its rate, capped by each axis's $11x —
        so within the slowest axis's ($11x / 60) / $12x seconds; doubled, plus a second, and never under 10 s
        (without the settings: 10 s)."""
        st = self.settings
        spans = [st[110 + i] / 60.0 / st[120 + i] for i in range(len(AXIS_LETTERS))
                 if st.get(110 + i, 0.0) > 0 and st.get(120 + i, 0.0) > 0]
        return max(10.0, 2.0 * max(spans, default=0.0) + 1.0)

    def stop(self) -> None:
        """Stop now, keeping the position: feed hold, wait until the axes are
        at rest (a cycle's hold complete, Hold:0; a jog, which GRBL 1.1
        cancels on a hold, back in Idle), then a soft reset to drop the rest
        of the move (GRBL keeps its position through a reset at rest; one
        while the axes still decelerate is a reset in motion, ALARM:3). The
        wait is scaled to the board's own deceleration (:meth:`stop_timeout`);
        past it the reset stops the axes anyway, and the position is lost."""
        self.sweep = None
        self.hold()
        deadline = self.clock.now() + self.stop_timeout()
        while True:
            st = self.poll()
            if st.state not in ("Run", "Jog") and not (st.state == "Hold" and st.substate != 0):
                break
            if self.clock.now() >= deadline:
                break
            self.clock.sleep(self.poll_s)
        self.reset("a stop")

    def resume(self) -> None:
        self._write(REALTIME["resume"])

    def jog_cancel(self) -> None:
        self._write(REALTIME["jog_cancel"])


class GrblAxis(Axis):
    """One gonio axis on a :class:`GrblController`."""

    def __init__(self, controller: GrblController, spec: GrblAxisSpec, clock: Clock | None = None):
        super().__init__(f"{controller.name}.{spec.name}", AxisLimits(spec.min, spec.max), spec.max_speed,
                         spec.acceleration, spec.settle_s, requires_homing=True, clock=clock or controller.clock,
                         poll_s=controller.poll_s)
        self.ctl = controller
        self.spec = spec
        self.zero = spec.zero  # the angle at machine 0: the home switch, or a manual zero
        self._pending = None  # the machine target of a move started on this axis alone

    def _machine(self, deg: float) -> float:
        return deg - self.zero

    def _mpos(self, st: Status) -> float:
        if st.mpos is None:
            raise DeviceError(self.name, "the board reports work positions without their offset yet", "unknown")
        i = AXIS_LETTERS.index(self.spec.letter)
        if i >= len(st.mpos):
            raise DeviceError(self.name, f"the board reports {len(st.mpos)} axes, none for {self.spec.letter}",
                              "unknown")
        return st.mpos[i]

    def _do_position(self) -> float:
        return self._mpos(self.ctl.poll()) + self.zero

    def _do_start_move(self, target: float) -> None:
        machine = self._machine(target)
        self.ctl.move({self.spec.letter: machine}, self.max_speed * 60.0)
        self._pending = machine  # arrival is this position, not the Idle before the cycle starts

    def _do_start_sweep(self, target: float, speed: float) -> None:
        """One G1 line at ``speed``: GRBL runs it at the board's own $12x and the line's F, which the planner's
        run-ups assume are the rig file's acceleration and at most its speed — a board set otherwise is refused
        before it moves, naming the setting."""
        i = AXIS_LETTERS.index(self.spec.letter)
        accel, rate = self.ctl.settings.get(120 + i), self.ctl.settings.get(110 + i)
        if accel is None or rate is None:
            raise ConfigurationError(self.name, f"the board did not report ${110 + i} and ${120 + i} (its rate and "
                                     "acceleration) in $$: a sweep's trajectory is GRBL's trapezoid at them, so it "
                                     "cannot fly-scan; check the firmware (GRBL 1.1 lists them)")
        if accel < self.acceleration * (1 - 1e-9):
            raise ConfigurationError(self.name, f"the board's ${120 + i} (acceleration) is {accel!r} units/s² but the "
                                     f"rig file's acceleration is {self.acceleration:g} deg/s²: the sweep's run-up "
                                     f"would be too short; set ${120 + i}={self.acceleration:g} (or lower the rig "
                                     "file's acceleration and plan again)")
        cap = rate / 60.0
        if speed > cap * (1 + 1e-9):
            raise ConfigurationError(self.name, f"the sweep's {speed:g} deg/s exceeds the board's ${110 + i} "
                                     f"({cap * 60:g} units/min): raise it or lower the rig file's max_speed")
        here = self._mpos(self.ctl.poll())
        machine = round(self._machine(target), 3)  # as the line carries it (three decimals)
        # what the line carries (move_line prints one decimal), rounded down: never faster than planned, so
        # that the blur stays within its limit and the frames no closer than the camera's period
        feed = math.floor(speed * 600.0 * (1 + 1e-12)) / 10.0
        if feed <= 0:
            raise ConfigurationError(self.name, f"a sweep at {speed:g} deg/s is below the 0.1 units/min a G1 line "
                                     "can carry")
        # the board's acceleration, not the rig file's: the trajectory is the board's
        self.ctl.sweep = GrblSweep(self.spec.letter, here, machine, feed / 60.0, accel,
                                   tolerance=2e-3 + self.ctl.step(self.spec.letter))
        try:
            self.ctl.move({self.spec.letter: machine}, feed)
        except BaseException:
            self.ctl.sweep = None
            raise
        self._pending = machine

    def sweep_passes(self, position: float) -> float | None:
        """The rig time at which the running sweep passes ``position`` (deg), from its trajectory: the engine
        triggers a frame then. None when no sweep runs or no status report has anchored it yet."""
        sw = self.ctl.sweep
        if sw is None or sw.letter != self.spec.letter:
            return None
        return sw.passes(self._machine(position))

    def _do_is_moving(self) -> bool:
        st = self.ctl.poll()
        if st.state in ("Run", "Jog", "Home", "Hold"):
            return True
        if self._pending is not None and self.ctl._arrived(st, {self.spec.letter: self._pending}):
            self._pending = None
        return self._pending is not None and st.state == "Idle"

    def _do_wait(self, timeout: float) -> bool:
        target = None if self._pending is None else {self.spec.letter: self._pending}
        try:
            self.ctl.wait_idle(timeout, target=target)
        except DeviceTimeout:
            return False
        self._pending = None
        return True

    def _do_stop(self) -> None:
        self._pending = None  # stopped short of it: the stop's position is where it stays
        self.ctl.stop()

    def _do_home(self, timeout: float) -> None:
        self.ctl.home()

    def _do_is_homed(self) -> bool:
        return self.ctl.homed


class GrblStage(Stage):
    """The axes of one GRBL board, moved together in one G1 line (GRBL runs
    lines one after the other: separate lines would not be coordinated).

    ``state_file``: where the stage keeps, between commands, that the board
    was homed or zeroed and the angles of its machine zero (None: each
    process starts not homed)."""

    def __init__(self, controller: GrblController, specs: list[GrblAxisSpec], expected_settings=None,
                 strict: bool = False, after_close=None, homing: bool = True, state_file=None):
        self.ctl = controller
        self.homing = bool(homing)  # False: a rig without home switches, zeroed by hand (set_zero)
        self._after_close = after_close  # e.g. an emulator's shutdown
        self.expected_settings = dict(expected_settings or {})
        self.strict = strict
        self.state_file = Path(state_file) if state_file is not None else None
        self.warnings: list[str] = []
        self.restored = False  # the last connect found the board homed (or zeroed) from before
        self._state_failed = False
        letters = [s.letter for s in specs]
        if len(set(letters)) != len(letters) or not set(letters) <= set(AXIS_LETTERS):
            raise ConfigurationError(controller.name, f"axis letters must be distinct GRBL axes (X Y Z A B C), got "
                                     f"{letters}")
        super().__init__(controller.name, {s.name: GrblAxis(controller, s) for s in specs}, controller.clock)

    # ------------------------------------------------------------ connect, close, state
    def _do_connect(self) -> None:
        self.warnings = self.ctl.connect(self.expected_settings, self.strict)
        if self.homing and self.ctl.settings.get(23, 0.0):
            self.warnings.append(f"$23 = {self.ctl.settings[23]:g}: some axes home towards their negative end, "
                                 "where GRBL's machine space is [0, travel] and the switch is not machine 0; the "
                                 "rig file's home_deg is the angle at machine 0 for those axes")
        lacking = [(n, a.spec.letter) for n, a in self.axes.items() if a.spec.letter not in self.ctl.axes]
        if lacking:
            self.ctl.close()
            have = self.ctl.axes or "none"
            raise ConfigurationError(
                self.name, f"the board has {len(self.ctl.axes)} axes ({' '.join(have)}: its status report and its "
                f"$$ settings) and lacks {', '.join(L for _, L in lacking)}; the rig file maps "
                f"{', '.join(f'{n} to {L}' for n, L in lacking)}. A fourth axis needs a firmware that has one "
                "(grblHAL, or a 4-axis GRBL fork); on a stock board map at most three axes to X, Y and Z "
                "([controller.axes.NAME] letter)")
        for a in self.axes.values():
            a.connect()
        self.restored = self._restore()

    def _do_close(self) -> None:
        try:
            if self.state_file is not None and self.ctl.link.is_open:
                try:
                    self._save(self.ctl.poll())
                except DeviceError:
                    self._save(None)  # the position cannot be read: whatever was kept is not trusted
        finally:
            self.ctl.sweep = None
            self.ctl.close()
            if self._after_close is not None:
                self._after_close()

    def _board_mpos(self, st: Status | None) -> dict | None:
        if st is None or st.mpos is None:
            return None
        return {a.spec.letter: st.mpos[AXIS_LETTERS.index(a.spec.letter)] for a in self.axes.values()}

    def _save(self, st: Status | None, target: Mapping[str, float] | None = None) -> None:
        """Record the state: valid (homed or zeroed) with the zero angles and
        the machine position (and a target being moved to), or not valid."""
        if self.state_file is None:
            return
        mpos = self._board_mpos(st)
        if target and mpos is not None:
            target = {**mpos, **target}  # the axes not moved stay where they are
        doc = {"format": STATE_FORMAT, "board": self.ctl.identity(),
               "valid": bool(self.ctl.homed and mpos is not None),
               "how": "homed" if self.homing else "zeroed",
               "axes": {n: {"letter": a.spec.letter, "zero_deg": a.zero} for n, a in self.axes.items()},
               "mpos": mpos, "target": dict(target) if target else None,
               "written": datetime.now(UTC).isoformat(timespec="seconds")}
        try:
            write_state(self.state_file, doc)
        except OSError as e:
            if not self._state_failed:  # once: the rig works on, a later command homes (or zeroes) again
                self._state_failed = True
                self.warnings.append(f"cannot keep the rig's state in {self.state_file} ({e.strerror or e}); the "
                                     "next command will home (or need a zero) again")

    def _restore(self) -> bool:
        """Is the board's position still the one gonio homed or zeroed? Only
        when the board is idle after the reset (not in its alarm lock), the
        state file is this board's (same identity, the same axes), and the
        board stands where the file says it was left (or at the target of a
        move the last command started) within a step."""
        st = self.ctl.status
        if self.state_file is None or st is None:
            return False
        doc, why = read_state(self.state_file)
        if why is None and doc is not None and not (isinstance(doc.get("axes"), dict)
                                                    and all(isinstance(v, dict) for v in doc["axes"].values())
                                                    and isinstance(doc.get("board"), dict)):
            why = f"{self.state_file} does not hold a rig state (edited by hand?)"
        if why:
            self.warnings.append(f"the rig's state file is unreadable ({why}); homing (or a zero) is needed")
            return False
        if doc is None or not doc.get("valid") or doc.get("format") != STATE_FORMAT:
            return False
        if self.ctl.booted:
            self.warnings.append("the board rebooted when its port was opened (an Arduino's DTR auto-reset): its "
                                 "position restarted at 0; homing (or a zero) is needed — disable the auto-reset to "
                                 "keep the position between commands")
            return False
        if doc.get("board") != self.ctl.identity():
            self.warnings.append(f"{self.state_file} was written for another board or other settings; homing (or a "
                                 "zero) is needed")
            return False
        if st.state == "Alarm":
            self.warnings.append("the board is in its alarm lock after the reset (it was powered up, or an alarm "
                                 "lost its position): homing (or a zero) is needed")
            return False
        axes = doc.get("axes") or {}
        if set(axes) != set(self.axes) or any(axes[n].get("letter") != a.spec.letter for n, a in self.axes.items()):
            return False
        here = self._board_mpos(st)
        if here is None or st.state != "Idle":
            return False

        def at(where) -> bool:
            return isinstance(where, dict) and all(
                isinstance(where.get(L), int | float) and abs(here[L] - where[L]) <= self.ctl.step(L) + 5e-4
                for L in here)

        if not (at(doc.get("mpos")) or at(doc.get("target"))):
            self.warnings.append("the board stands at " + ", ".join(f"{L}{v:.3f}" for L, v in here.items())
                                 + ", not where gonio left it: it was reset, power-cycled or moved by another "
                                 "program; homing (or a zero) is needed")
            return False
        try:
            zeros = {n: float(axes[n]["zero_deg"]) for n in self.axes}
        except (KeyError, TypeError, ValueError):
            return False
        for n, a in self.axes.items():
            # homed: machine 0 is the switch, whose angle is the rig file's (home_deg may have been
            # corrected since); zeroed by hand: the angles declared then
            a.zero = a.spec.zero if self.homing else zeros[n]
        self.ctl.homed = True
        return True

    # ------------------------------------------------------------ the stage
    def positions(self) -> dict[str, float]:
        """Every axis from one status report (the base Stage would poll once per axis). During a sweep, less
        than ``poll_s`` after the last report (frames come faster than GRBL's 5 Hz of polls): that report's
        positions, with the sweeping axis on the trajectory the reports anchor."""
        with self._lock:
            self._require_connected()
            sw, st = self.ctl.sweep, self.ctl.status
            now = self.clock.now()
            fresh = sw is not None and sw.t_start is not None and st is not None and st.mpos is not None \
                and now - self.ctl.polled_at < self.ctl.poll_s
            if fresh:
                return self._with_sweep(st, sw, now)
            st = self.ctl.poll()
            if sw is not None and self.ctl.sweep is sw and sw.t_start is not None:
                # the report's three decimals: the trajectory it checked, at the report's time, is the finer position
                return self._with_sweep(st, sw, self.ctl.polled_at)
            return self._with_sweep(st, None, now)

    def _with_sweep(self, st: Status, sw: GrblSweep | None, t: float) -> dict[str, float]:
        """The report's positions in degrees, the sweeping axis (if any) on its trajectory at rig time t."""
        return {n: (sw.at(t) if sw is not None and a.spec.letter == sw.letter else a._mpos(st)) + a.zero
                for n, a in self.axes.items()}

    def home(self) -> None:
        with self._lock:
            self._require_connected()
            if not self.homing:
                raise NotHomed(self.name, "this rig has no home switches (homing = false): bring the axes to known "
                               "angles by hand and declare them with set_zero (gonio rig zero AXIS=DEG …)",
                               "not zeroed")
            self._save(None)  # while homing, nothing kept from before holds
            self.ctl.home()
            for a in self.axes.values():
                a.zero = a.spec.zero
            self._save(self.ctl.poll())

    def set_zero(self, angles: Mapping[str, float]) -> None:
        """Declare that the axes stand at ``angles`` now (a rig without home
        switches, or a re-zero after a lost position): every axis must be
        named; the board is unlocked ($X) if it was in its alarm lock."""
        with self._lock:
            self._require_connected()
            missing = [n for n in self.axes if n not in angles]
            if missing:
                raise ConfigurationError(self.name, f"a zero names every axis; missing: {', '.join(missing)}")
            checked = self.check_targets(angles)
            st = self.ctl.poll()
            if st.state == "Alarm":
                self.ctl.unlock()
                st = self.ctl.poll()
            if st.state != "Idle" or st.mpos is None:
                raise DeviceError(self.name, f"cannot zero while {st.state}", st.state)
            for n, deg in checked.items():
                a = self.axes[n]
                a.zero = deg - a._mpos(st)
            self.ctl.homed = True
            self._save(st)

    def move(self, targets: Mapping[str, float], wait: bool = True, timeout: float | None = None) -> dict[str, float]:
        with self._lock:
            self._require_connected()
            checked = self.check_targets(targets)  # names and soft limits, before any line is sent
            if not self.ctl.homed:
                raise NotHomed(self.name, "needs homing before a move (the board's position is not known); "
                               "call home()" if self.homing else "needs a zero before a move (this rig has no home "
                               "switches): declare the angles with set_zero (gonio rig zero AXIS=DEG …)",
                               "not homed" if self.homing else "not zeroed")
            if timeout is None:
                timeout = max((self.axes[n]._default_timeout(t) for n, t in checked.items()), default=0.0)
            here = self.positions()
            dist = {n: abs(t - here[n]) for n, t in checked.items()}
            norm = math.sqrt(sum(d * d for d in dist.values()))
            if norm == 0:
                return here
            # the vector feed at which no axis exceeds its own speed
            feed = min(self.axes[n].max_speed * 60.0 * norm / d for n, d in dist.items() if d > 0)
            machine = {self.axes[n].spec.letter: self.axes[n]._machine(t) for n, t in checked.items()}
            self._save(self.ctl.status, target=machine)  # a crash mid-move: the board ends at the target
            self.ctl.move(machine, feed)
            if wait:
                st = self.ctl.wait_idle(timeout, target=machine)
                self._save(st)
                # the mechanics ring after the steps stop: the slowest-settling axis moved
                self.clock.sleep(max(self.axes[n].settle_s for n in checked))
            return self.positions()

    def stop(self) -> None:
        """One feed hold and reset for the board (the base Stage would stop
        it once per axis); no lock: a stop must not wait for a move."""
        if self._connected:
            self.ctl.stop()


class GrblLight(Light):
    """A light on the controller's spindle PWM output: ``M3 S<level × $30>``
    on, ``M5`` off ($30 is the PWM's full scale, "max spindle speed")."""

    def __init__(self, controller: GrblController, name: str = "light"):
        super().__init__(f"{controller.name}.{name}", controller.clock)
        self.ctl = controller

    def _do_set(self, on: bool, level: float) -> None:
        if on:
            full = self.ctl.settings.get(30, 1000.0)
            try:
                self.ctl.command(f"M3 S{level * full:.0f}")
            except ControllerError as e:
                raise ControllerError(self.name, f"the light hangs on the board's PWM output, which a locked board "
                                      f"refuses: home the rig first ({e})", "off") from None
        else:
            try:
                self.ctl.command("M5")
            except ControllerError:
                pass  # a board in alarm refuses M5, and has switched its PWM output off itself
