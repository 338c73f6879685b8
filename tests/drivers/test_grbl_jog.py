"""A stop while the board jogs (GRBL 1.1's ``$J=``: a pendant, another program, or an operator at the port):
the position is kept, as GRBL keeps it through a jog cancel, and not lost to a reset in motion (ALARM:3).

The emulator of simulator/grbl_emulator.py runs no jog, so :class:`JoggingGrbl` adds GRBL 1.1h's jogging
here, from its source (github.com/gnea/grbl): ``$J=`` runs only in Idle or Jog (system.c: error:8 otherwise),
needs an F word (error:22) and a target inside the machine travel when soft limits are on (jog.c: error:15, no
alarm); the motion starts at once in the state Jog (jog_execute wakes the steppers) and leaves the parser's
modal state alone; a feed hold ``!`` or a jog cancel 0x85 during a jog decelerates and cancels it, the state
staying Jog until the axes stop and then Idle with the position kept (protocol.c: a hold never takes JOG to
HOLD, SUSPEND_JOG_CANCEL); a soft reset before the axes have stopped is a reset in motion, ALARM:3, the position
lost (mc_reset). The deceleration lasts v/a and stops v²/2a further on, as GRBL's does; the positions reported
meanwhile run on at the jog's speed to that point (the stand-in's simplification of the ramp down)."""

import re

import pytest

from drivers.clock import VirtualClock
from drivers.grbl import GrblAxisSpec, GrblController, GrblStage
from drivers.serialio import SerialLink
from simulator.grbl_emulator import GrblEmulator

SPECS = [GrblAxisSpec("yaw", "X", -180.0, 180.0, 30.0, 50.0, 0.0),
         GrblAxisSpec("light", "Y", -170.0, 170.0, 20.0, 50.0, 0.0)]
SETTINGS = {0: 10, 20: 1, 22: 1, 100: 88.889, 101: 88.889, 102: 88.889, 110: 1800.0, 111: 1200.0, 112: 1200.0,
            120: 50.0, 121: 50.0, 122: 50.0, 130: 360.0, 131: 340.0, 132: 10.0}


class JoggingGrbl(GrblEmulator):
    """The GRBL emulator with GRBL 1.1's jogging (module docstring)."""

    cancel_at: float | None = None  # when a cancelled jog has decelerated to rest

    def _jog(self, line: str) -> str:
        self.lines.append(line)
        self._sync(self._now())
        if self.state not in ("Idle", "Jog"):
            return "error:8"
        body = line.strip().upper().replace(" ", "")[3:]
        words = re.findall(r"([A-Z])([-+]?[0-9.]+)", body)
        if "".join(f"{k}{v}" for k, v in words) != body:
            return "error:1"
        absolute, machine, feed, target = self.absolute, False, None, {}
        for k, v in words:
            v = float(v)
            if k == "G" and v in (90.0, 91.0):
                absolute = v == 90.0  # for this jog only
            elif k == "G" and v == 53.0:
                machine = True
            elif k == "F":
                feed = v
            elif k in self.axes:
                target[k] = v
            else:
                return "error:16"
        if feed is None:
            return "error:22"
        new = dict(self.target)
        for a, v in target.items():
            new[a] = (v if machine else v + self.work_offset[a]) if absolute else self.mpos[a] + v
        if self._s(20) == 1.0 and any(not -self._s(130 + "XYZABC".index(a)) <= new[a] <= 0.0 for a in self.axes):
            return "error:15"  # jog.c: a jog past the travel is refused, no alarm
        self.target, self.rate, self.state = new, feed, "Jog"
        self._begin(self._now())
        return "ok"

    def _line(self, line: str) -> str | None:
        if line.strip().upper().startswith("$J="):
            return self._jog(line)
        self._settle_jog(self._now())
        if self.state == "Jog" and not line.strip().startswith("$"):
            self.lines.append(line)
            return "error:9"  # protocol.c: G-code is locked out in the alarm and jog states
        return super()._line(line)

    def _settle_jog(self, now: float) -> None:
        """A jog that has ended (at its target, or decelerated after a cancel) leaves the board Idle."""
        if self.state != "Jog":
            return
        if self.cancel_at is not None and now >= self.cancel_at:
            self._halt(self.cancel_at)
            self.state, self.cancel_at = "Idle", None
        else:
            self._sync(now)
        if self.state == "Idle":
            self.target = dict(self.mpos)

    def _advance(self) -> None:
        if self.state != "Jog":
            return super()._advance()
        if self.clock is None:
            self._t += self.step_s
        self._settle_jog(self._now())

    def _reset(self) -> None:
        self._settle_jog(self._now())  # a jog that has stopped by now is Idle: the reset keeps the position
        self.cancel_at = None
        super()._reset()  # one still moving: ALARM:3

    def _feed(self, chunk: bytes) -> None:
        for b in chunk:
            c = bytes([b])
            if c in (b"!", b"\x85") and self.state == "Jog" and not self.critical:
                now = self._now()
                self._settle_jog(now)
                if self.state == "Jog" and self.cancel_at is None and self.run is not None:
                    v = self.run.speed(now)  # decelerate at $12x: at rest after v/a, v²/2a further on
                    self.run.stopped, self.cancel_at = now + v / (2.0 * self.run.a), now + v / self.run.a
                continue
            super()._feed(c)


@pytest.fixture
def jogging():
    clock = VirtualClock()
    with JoggingGrbl(settings=SETTINGS, clock=clock) as emu:
        stage = GrblStage(GrblController(emu.port, clock=clock, timeout_s=2.0), SPECS)
        stage.connect()
        stage.home()
        yield emu, stage, clock
        stage.close()


def test_the_jogging_stand_in_does_what_grbl_1_1_does():
    """Byte by byte: a jog runs in Jog; 0x85 decelerates it (Jog for v/a = 0.2 s) and leaves it Idle where it
    stopped; a reset then keeps the position, one in mid-jog is ALARM:3; $J= is refused without F, past the
    travel, and in the alarm state."""
    clock = VirtualClock()
    with JoggingGrbl(settings={**SETTINGS, 22: 0, 20: 0}, clock=clock) as emu, \
            SerialLink(emu.port, terminator=b"\r\n") as link:
        link.write(b"\x18")  # opening the port flushed the start-up banner: a reset prints it again
        assert [link.read_line(1.0), link.read_line(1.0)] == ["", "Grbl 1.1h ['$' for help]"]
        assert link.exchange("$J=G91X-20", 1.0) == "error:22"
        assert link.exchange("$J=G91X-20F600", 1.0) == "ok"
        assert link.exchange("G1X0F100", 1.0) == "error:9"  # no G-code while jogging
        clock.sleep(0.5)  # 0.2 s ramp over 1 unit, then 10 units/s
        link.write(b"?")
        assert link.read_line(1.0).startswith("<Jog|MPos:-4.000,")
        link.write(b"\x85")
        link.write(b"?")
        assert link.read_line(1.0).startswith("<Jog|MPos:-4.000,")  # decelerating
        clock.sleep(0.2)
        link.write(b"?")
        assert link.read_line(1.0).startswith("<Idle|MPos:-5.000,")  # stopped v²/2a on: the jog cancelled
        assert emu.physical("X") == pytest.approx(-5.0)
        link.write(b"\x18")
        assert [link.read_line(1.0), link.read_line(1.0)] == ["", "Grbl 1.1h ['$' for help]"]
        link.write(b"?")
        assert link.read_line(1.0).startswith("<Idle|MPos:-5.000,")  # kept through a reset at rest
        assert link.exchange("$J=G90X-40F600", 1.0) == "ok"
        clock.sleep(1.0)
        link.write(b"\x18")
        assert link.read_line(1.0) == "ALARM:3"  # a reset in motion
        assert [link.read_line(1.0) for _ in range(3)] == ["", "Grbl 1.1h ['$' for help]",
                                                           "[MSG:'$H'|'$X' to unlock]"]
        assert link.exchange("$J=G91X1F600", 1.0) == "error:8"
    with JoggingGrbl(settings=SETTINGS, clock=clock) as emu, SerialLink(emu.port, terminator=b"\r\n") as link:
        link.write(b"\x18")
        assert [link.read_line(1.0) for _ in range(3)][2] == "[MSG:'$H'|'$X' to unlock]"
        assert link.exchange("$X", 1.0) == "[MSG:Caution: Unlocked]"
        link.read_line(1.0)
        assert link.exchange("$J=G90G53X10F600", 1.0) == "error:15"  # machine space is [-$130, 0]


@pytest.mark.parametrize("how", ["!", "\x85"])
def test_the_stand_in_cancels_a_jog_on_a_hold_or_a_jog_cancel(how):
    clock = VirtualClock()
    with JoggingGrbl(settings={**SETTINGS, 22: 0, 20: 0}, clock=clock) as emu, \
            SerialLink(emu.port, terminator=b"\r\n") as link:
        link.write(b"\x18")
        assert [link.read_line(1.0), link.read_line(1.0)] == ["", "Grbl 1.1h ['$' for help]"]
        assert link.exchange("$J=G91Y-20F600", 1.0) == "ok"
        clock.sleep(1.0)
        link.write(how.encode("latin-1"))
        link.write(b"?")  # (read before the clock moves on)
        assert link.read_line(1.0).startswith("<Jog|MPos:0.000,-9.000,")
        clock.sleep(0.25)
        link.write(b"?")
        assert link.read_line(1.0).startswith("<Idle|MPos:0.000,-10.000,")  # 9 units in 1 s, then v²/2a


def test_a_stop_during_a_jog_keeps_the_position(jogging):
    """A jog of the yaw axis at 10 deg/s, stopped after 1 s: the board ends Idle where the axis stopped, still
    homed, with no alarm; the stage reads that position and moves on without homing again. A stop that reset
    the board while the jog still ran (a soft reset for a jog cancel, or not waiting for the jog to decelerate)
    would be a reset in motion: ALARM:3, the position lost."""
    emu, stage, clock = jogging
    ctl = stage.ctl
    start = stage.positions()["yaw"]
    ctl.command("$J=G91 X-50 F600")
    clock.sleep(1.0)
    assert ctl.poll().state == "Jog"
    stage.stop()
    assert emu.state == "Idle" and emu.homed and "ALARM:3" not in ctl.messages
    assert ctl.alarm is None and stage.is_homed
    here = stage.positions()["yaw"]
    assert here == pytest.approx(emu.physical("X") + stage.axes["yaw"].zero, abs=2e-3)
    assert start - 12.0 < here < start - 9.0  # 1 s at 10 deg/s, and the deceleration
    clock.sleep(1.0)
    assert stage.positions()["yaw"] == pytest.approx(here, abs=2e-3)  # at rest
    assert stage.move({"yaw": here + 5.0})["yaw"] == pytest.approx(here + 5.0, abs=0.012)
