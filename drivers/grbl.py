"""GRBL 1.1 motion controller over a serial link (issue 8, first driver).

One controller drives several gonio axes, each mapped to a GRBL axis letter;
degrees are GRBL "units" (steps per unit make them so). GRBL's machine space
after homing is [-max travel, 0]; a gonio axis whose home switch sits at
``home_deg`` has machine coordinate ``deg - home_deg``.

Connect resets the board (0x18: a known state and its banner, whatever the
board did before), reads ``$$`` and compares the settings the rig expects
(warnings, or a refusal with ``strict``). Every line is sent and its ``ok`` /
``error:N`` awaited before the next (send-response: the robust mode, and the
only one for settings). Status is polled with ``?`` at ``poll_s`` (≥ 0.2 s:
GRBL's 5 Hz) on the rig clock. Pushed lines (status reports, ``[MSG:…]``,
``ALARM:N``) are handled wherever they arrive. Soft limits are checked in
degrees before any line is sent. An alarm that loses the position (hard
limit, reset while moving, a failed homing) leaves the axes not homed; a
vanished port leaves them not homed and disconnected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Mapping

from drivers.clock import Clock, WallClock
from drivers.devices import Axis, AxisLimits, Light, Stage
from drivers.errors import ConfigurationError, DeviceError, DeviceTimeout, Disconnected, NotHomed
from drivers.grbl_protocol import (POSITION_LOST, REALTIME, Status, alarm_message, classify, error_message,
                                   move_line, parse_settings, parse_status)
from drivers.serialio import SerialLink

__all__ = ["GrblAxisSpec", "GrblController", "GrblAxis", "GrblStage", "GrblLight", "ControllerError",
           "ControllerAlarm"]


class ControllerError(DeviceError):
    """The controller refused a line (``error:N``)."""


class ControllerAlarm(DeviceError):
    """The controller raised an alarm (``ALARM:N``); ``code`` says which."""

    def __init__(self, device: str, code: int, state: str | None = None):
        self.code = int(code)
        super().__init__(device, alarm_message(code), state)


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


class GrblController:
    """The board behind one serial port."""

    def __init__(self, url: str, clock: Clock | None = None, poll_s: float = 0.2, timeout_s: float = 2.0,
                 homing_timeout_s: float = 120.0, name: str = "grbl"):
        self.link = SerialLink(url, terminator=b"\n", timeout_s=timeout_s, name=name)
        self.clock = clock or WallClock()
        self.poll_s = max(0.2, float(poll_s))
        self.homing_timeout_s = float(homing_timeout_s)
        self.name = name
        self.version = None
        self.homed = False
        self.settings: dict[int, float] = {}
        self.status: Status | None = None
        self.messages: list[str] = []
        self._wco = None
        self._reset_sent = False

    # ------------------------------------------------------------ lines
    def _handle_pushed(self, kind, value, line) -> None:
        if kind == "status":
            self.status = parse_status(value, self._wco)
            self._wco = self.status.wco
        elif kind == "alarm":
            if value in POSITION_LOST:
                self.homed = False
            raise ControllerAlarm(self.name, value, "alarm: unlock with $X or home" if value not in POSITION_LOST
                                  else "alarm: position lost, not homed")
        elif kind in ("msg", "feedback"):
            self.messages.append(value)
        elif kind == "banner":
            self.version = value
            if not self._reset_sent:
                self.homed = False  # a board that reset on its own has lost its position
            self._reset_sent = False
        elif kind == "unknown":
            raise DeviceError(self.name, f"a reply that is not GRBL's: {line!r} (sent {self.link.last_sent!r})",
                              "unknown")

    def _read(self, timeout: float | None = None):
        try:
            line = self.link.read_line(timeout)
        except Disconnected:
            self.homed = False
            raise
        return line, *classify(line)

    def command(self, text: str, timeout: float | None = None) -> list[str]:
        """Send one line, return the lines before its ``ok``; ``error:N`` raises
        ControllerError, ``ALARM:N`` ControllerAlarm."""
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
        """One status report (``?``)."""
        try:
            self.link.write(REALTIME["status"])
        except Disconnected:
            self.homed = False
            raise
        while True:
            line, kind, value = self._read()
            self._handle_pushed(kind, value, line)
            if kind == "status":
                return self.status

    # ------------------------------------------------------------ life
    def connect(self, expected: Mapping[int, float] | None = None, strict: bool = False) -> list[str]:
        """Open, reset, read the settings; returns warnings about settings that
        differ from ``expected`` (a refusal with ``strict``)."""
        self.link.open()
        self.link.write(REALTIME["reset"])
        for _ in range(50):  # what a board sends before its banner: a few lines at most
            try:
                line, kind, value = self._read(self.link.timeout_s)
            except DeviceTimeout:
                self.link.close()
                raise DeviceTimeout(self.name, f"no GRBL banner after a reset on {self.link.url} (is it a GRBL "
                                    "board, at 115200 baud?)", "not connected") from None
            if kind == "banner":
                self.version = value
                break
        else:
            self.link.close()
            raise DeviceError(self.name, f"50 lines after a reset on {self.link.url} and no GRBL banner (last "
                              f"{line!r})", "not connected")
        self.homed = False
        self.settings = parse_settings(self.command("$$"))
        warnings = []
        for k, v in (expected or {}).items():
            have = self.settings.get(k)
            if have is None or not math.isclose(have, v, rel_tol=1e-6, abs_tol=1e-9):
                warnings.append(f"${k} is {have!r} on the board, the rig file expects {v:g}")
        if warnings and strict:
            self.link.close()
            raise ConfigurationError(self.name, "; ".join(warnings) + " (fix the board's settings or the rig file)")
        return warnings

    def close(self) -> None:
        self.link.close()

    def homing_timeout(self) -> float:
        """How long ``$H`` may take: the search at the seek rate ($25) over
        1.5 × the longest travel ($13x) — GRBL's own search distance — and the
        locate at the feed rate ($24) over 5 × the pull-off ($27), twice, plus
        a margin; never less than ``homing_timeout_s``'s floor of 10 s."""
        st = self.settings
        travel = max((st.get(130 + i, 0.0) for i in range(6)), default=0.0)
        seek = max(st.get(25, 500.0), 1e-6) / 60.0
        feed = max(st.get(24, 25.0), 1e-6) / 60.0
        pull = st.get(27, 1.0)
        return max(10.0, 1.5 * travel / seek + 2 * 5 * pull / feed + 10.0)

    def home(self) -> None:
        self.command("$H", timeout=self.homing_timeout() if self.settings else self.homing_timeout_s)
        self.homed = True

    def unlock(self) -> None:
        self.command("$X")

    def move(self, machine: Mapping[str, float], feed: float) -> None:
        letters = {k: k for k in machine}
        self.command(move_line(dict(machine), letters, feed))

    def wait_idle(self, timeout: float) -> Status:
        deadline = self.clock.now() + timeout
        while True:
            st = self.poll()
            if st.state == "Idle":
                return st
            if st.state == "Alarm":
                raise DeviceError(self.name, f"the board went into alarm during the move ({self.messages[-1:]})",
                                  "alarm: unlock with $X or home")
            if self.clock.now() >= deadline:
                self.hold()
                raise DeviceTimeout(self.name, f"the move did not end within {timeout:.1f} s (last status "
                                    f"{st.state}); feed hold sent", "held")
            self.clock.sleep(self.poll_s)

    def hold(self) -> None:
        self.link.write(REALTIME["hold"])

    def stop(self) -> None:
        """Stop now, keeping the position: feed hold, wait until the hold is
        complete (Hold:0), then a soft reset to drop the rest of the move
        (GRBL keeps its position through a reset in a completed hold)."""
        self.hold()
        for _ in range(50):
            st = self.poll()
            if st.state not in ("Run", "Jog") and not (st.state == "Hold" and st.substate != 0):
                break
            self.clock.sleep(self.poll_s)
        self._reset_sent = True
        self.link.write(REALTIME["reset"])
        while True:
            line, kind, value = self._read()
            self._handle_pushed(kind, value, line)
            if kind == "banner":
                return

    def resume(self) -> None:
        self.link.write(REALTIME["resume"])

    def soft_reset(self) -> None:
        self.link.write(REALTIME["reset"])

    def jog_cancel(self) -> None:
        self.link.write(REALTIME["jog_cancel"])


class GrblAxis(Axis):
    """One gonio axis on a :class:`GrblController`."""

    def __init__(self, controller: GrblController, spec: GrblAxisSpec, clock: Clock | None = None):
        super().__init__(f"{controller.name}.{spec.name}", AxisLimits(spec.min, spec.max), spec.max_speed,
                         spec.acceleration, spec.settle_s, requires_homing=True, clock=clock or controller.clock,
                         poll_s=controller.poll_s)
        self.ctl = controller
        self.spec = spec
        self.zero = spec.zero  # the angle at machine 0: the home switch, or a manual zero

    def _machine(self, deg: float) -> float:
        return deg - self.zero

    def _do_position(self) -> float:
        st = self.ctl.poll()
        if st.mpos is None:
            raise DeviceError(self.name, "the board reports work positions without their offset yet", "unknown")
        return st.mpos["XYZABC".index(self.spec.letter)] + self.zero

    def _do_start_move(self, target: float) -> None:
        self.ctl.move({self.spec.letter: self._machine(target)}, self.max_speed * 60.0)

    def _do_is_moving(self) -> bool:
        return self.ctl.poll().state in ("Run", "Jog", "Home", "Hold")

    def _do_wait(self, timeout: float) -> bool:
        try:
            self.ctl.wait_idle(timeout)
        except DeviceTimeout:
            return False
        return True

    def _do_stop(self) -> None:
        self.ctl.stop()

    def _do_home(self, timeout: float) -> None:
        self.ctl.home()

    def _do_is_homed(self) -> bool:
        return self.ctl.homed


class GrblStage(Stage):
    """The axes of one GRBL board, moved together in one G1 line (GRBL runs
    lines one after the other: separate lines would not be coordinated)."""

    def __init__(self, controller: GrblController, specs: list[GrblAxisSpec], expected_settings=None,
                 strict: bool = False, after_close=None, homing: bool = True):
        self.ctl = controller
        self.homing = bool(homing)  # False: a rig without home switches, zeroed by hand (set_zero)
        self._after_close = after_close  # e.g. an emulator's shutdown
        self.expected_settings = dict(expected_settings or {})
        self.strict = strict
        self.warnings: list[str] = []
        letters = [s.letter for s in specs]
        if len(set(letters)) != len(letters) or not set(letters) <= set("XYZABC"):
            raise ConfigurationError(controller.name, f"axis letters must be distinct GRBL axes (X Y Z A B C), got "
                                     f"{letters}")
        super().__init__(controller.name, {s.name: GrblAxis(controller, s) for s in specs}, controller.clock)

    def _do_connect(self) -> None:
        self.warnings = self.ctl.connect(self.expected_settings, self.strict)
        for a in self.axes.values():
            a.connect()

    def _do_close(self) -> None:
        self.ctl.close()
        if self._after_close is not None:
            self._after_close()

    def positions(self) -> dict[str, float]:
        """Every axis from one status report (the base Stage would poll once per axis)."""
        with self._lock:
            self._require_connected()
            st = self.ctl.poll()
            if st.mpos is None:
                raise DeviceError(self.name, "the board reports work positions without their offset yet", "unknown")
            return {n: st.mpos["XYZABC".index(a.spec.letter)] + a.zero for n, a in self.axes.items()}

    def home(self) -> None:
        with self._lock:
            self._require_connected()
            if not self.homing:
                raise NotHomed(self.name, "this rig has no home switches (homing = false): bring the axes to known "
                               "angles by hand and declare them with set_zero (gonio rig zero AXIS=DEG …)",
                               "not zeroed")
            self.ctl.home()
            for a in self.axes.values():
                a.zero = a.spec.zero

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
                a.zero = deg - st.mpos["XYZABC".index(a.spec.letter)]
            self.ctl.homed = True

    def move(self, targets: Mapping[str, float], wait: bool = True, timeout: float | None = None) -> dict[str, float]:
        with self._lock:
            self._require_connected()
            checked = self.check_targets(targets)  # names and soft limits, before any line is sent
            if not self.ctl.homed:
                raise NotHomed(self.name, "needs homing before a move (the board's position is not known); "
                               "call home()", "not homed")
            if timeout is None:
                timeout = max((self.axes[n]._default_timeout(t) for n, t in checked.items()), default=0.0)
            here = self.positions()
            dist = {n: abs(t - here[n]) for n, t in checked.items()}
            norm = math.sqrt(sum(d * d for d in dist.values()))
            if norm == 0:
                return here
            # the vector feed at which no axis exceeds its own speed
            feed = min(self.axes[n].max_speed * 60.0 * norm / d for n, d in dist.items() if d > 0)
            self.ctl.move({self.axes[n].spec.letter: self.axes[n]._machine(t) for n, t in checked.items()}, feed)
            if wait:
                self.ctl.wait_idle(timeout)
                # the mechanics ring after the steps stop: the slowest-settling axis moved
                self.clock.sleep(max(self.axes[n].settle_s for n in checked))
            return self.positions()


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
