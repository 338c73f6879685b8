"""The GRBL driver against the GRBL emulator through a pseudo-terminal: the
real driver through a real device node. The rig clock is virtual, so status
polling costs no wall time; only the one no-reply test waits (50 ms)."""

import pytest

from drivers.clock import VirtualClock
from drivers.errors import ConfigurationError, DeviceError, DeviceTimeout, Disconnected, LimitViolation, NotHomed
from drivers.grbl import ControllerAlarm, ControllerError, GrblAxisSpec, GrblController, GrblStage
from simulator.grbl_emulator import GrblEmulator

SPECS = [GrblAxisSpec("yaw", "X", -180.0, 180.0, 30.0, 60.0, 0.0),
         GrblAxisSpec("light", "Y", -170.0, 170.0, 20.0, 30.0, 0.0)]


@pytest.fixture
def rig():
    with GrblEmulator(settings={0: 10, 20: 1, 22: 1, 100: 88.889, 101: 88.889, 110: 1800.0, 111: 1200.0,
                                130: 360.0, 131: 340.0, 132: 10.0}) as emu:
        clock = VirtualClock()
        ctl = GrblController(emu.port, clock=clock, timeout_s=2.0)
        stage = GrblStage(ctl, SPECS, expected_settings={100: 88.889, 22: 1})
        stage.connect()
        yield emu, ctl, stage, clock
        stage.close()


def test_connect_reads_the_banner_and_settings(rig):
    emu, ctl, stage, _ = rig
    assert ctl.version == "1.1h" and ctl.settings[130] == 360.0 and stage.warnings == []
    assert not stage.is_homed


def test_settings_the_rig_does_not_expect_warn_or_refuse():
    with GrblEmulator() as emu:
        ctl = GrblController(emu.port, clock=VirtualClock())
        stage = GrblStage(ctl, SPECS, expected_settings={100: 100.0})
        stage.connect()
        assert stage.warnings == ["$100 is 88.889 on the board, the rig file expects 100"]
        stage.close()
        strict = GrblStage(GrblController(emu.port, clock=VirtualClock()), SPECS, {100: 100.0}, strict=True)
        with pytest.raises(ConfigurationError, match=r"\$100 is 88.889"):
            strict.connect()


def test_home_then_a_coordinated_move_in_one_line(rig):
    emu, ctl, stage, clock = rig
    with pytest.raises(NotHomed):
        stage.move({"yaw": 10.0})
    stage.home()
    assert stage.positions() == {"yaw": 180.0, "light": 170.0}  # the switches: machine 0
    t0 = clock.now()
    pos = stage.move({"yaw": 20.0, "light": 110.0})
    assert pos == pytest.approx({"yaw": 20.0, "light": 110.0})
    # one line, both axes, at the vector feed that keeps each under its own speed
    assert emu.lines[-1].startswith("G90 G1 X-160.000 Y-60.000 F")
    feed = float(emu.lines[-1].split("F")[1])
    assert feed == pytest.approx(30.0 * 60 * (160**2 + 60**2) ** 0.5 / 160, rel=1e-3)
    assert clock.now() - t0 == pytest.approx(160 / 30.0, abs=0.45)  # polled at 5 Hz on the rig clock


def test_soft_limits_are_checked_before_any_line(rig):
    emu, ctl, stage, _ = rig
    stage.home()
    n = len(emu.lines)
    with pytest.raises(LimitViolation):
        stage.move({"yaw": 10.0, "light": 175.0})
    assert len(emu.lines) == n


def test_a_hard_limit_alarm_mid_move_leaves_the_rig_not_homed(rig):
    emu, ctl, stage, _ = rig
    stage.home()
    stage.move({"yaw": 0.0}, wait=False)
    emu.trip_hard_limit()
    with pytest.raises(ControllerAlarm, match="ALARM:1: Hard limit triggered.*home again"):
        ctl.wait_idle(30.0)
    assert not stage.is_homed
    with pytest.raises(NotHomed):
        stage.move({"yaw": 10.0})


def test_refused_lines_pushed_messages_and_garbage(rig):
    emu, ctl, stage, _ = rig
    with pytest.raises(ControllerError, match=r"error:9: G-code locked out during alarm or jog state.*'G1 X-1 F10'"):
        ctl.command("G1 X-1 F10")
    emu.push("[MSG:Caution: door]")
    ctl.unlock()  # the pushed message in the middle of the exchange is taken and kept
    assert "Caution: door" in ctl.messages
    emu.garble_next()
    with pytest.raises(DeviceError, match="not GRBL's"):
        ctl.command("G4 P0")


def test_no_reply_is_a_timeout_with_the_exchange(rig):
    emu, ctl, stage, _ = rig
    emu.mute()
    with pytest.raises(DeviceTimeout, match=r"no complete reply within 0.05 s \(sent b'\$\$\\n'"):
        ctl.command("$$", timeout=0.05)


def test_the_port_vanishing_mid_move_is_disconnected_and_not_homed(rig):
    emu, ctl, stage, _ = rig
    stage.home()
    stage.move({"yaw": 0.0}, wait=False)
    emu.unplug()
    with pytest.raises(Disconnected):
        for _ in range(20):
            ctl.poll()
    assert not ctl.homed


def test_homing_timeout_scales_with_travel_and_rates(rig):
    emu, ctl, stage, _ = rig
    ctl.settings.update({25: 500.0, 24: 25.0, 27: 1.0, 130: 360.0, 131: 340.0})
    # 1.5 × 360 at 500/min, 2 × 5 × 1 at 25/min, 10 s margin
    assert ctl.homing_timeout() == pytest.approx(1.5 * 360 / (500 / 60) + 10 / (25 / 60) + 10.0)
    ctl.settings[25] = 5000.0
    assert ctl.homing_timeout() < 60.0


def test_a_light_on_the_pwm_output(rig):
    from drivers.grbl import GrblLight

    emu, ctl, stage, _ = rig
    ctl.settings[30] = 1000.0
    light = GrblLight(ctl)
    light.connect()
    stage.home()
    light.on(0.5)
    assert emu.lines[-1] == "M3 S500" and emu.spindle == 500.0 and light.is_on
    light.off()
    assert emu.lines[-1] == "M5" and emu.spindle == 0.0


def test_a_rig_without_home_switches_is_zeroed_by_hand():
    """homing = false: $22=0 on the board (no lock at start); home() says how
    to zero; set_zero declares the angles the axes stand at, after which
    moves and read-backs are in those angles."""
    with GrblEmulator(settings={0: 10, 20: 0, 22: 0, 110: 1800.0, 111: 1200.0}) as emu:
        ctl = GrblController(emu.port, clock=VirtualClock())
        stage = GrblStage(ctl, SPECS, homing=False)
        stage.connect()
        with pytest.raises(NotHomed, match="no home switches.*gonio rig zero"):
            stage.home()
        with pytest.raises(NotHomed):
            stage.move({"yaw": 1.0})
        with pytest.raises(ConfigurationError, match="missing: light"):
            stage.set_zero({"yaw": 10.0})
        stage.set_zero({"yaw": 10.0, "light": 45.0})
        assert stage.positions() == {"yaw": 10.0, "light": 45.0}
        assert stage.move({"yaw": 25.0})["yaw"] == pytest.approx(25.0)
        assert emu.lines[-1].startswith("G90 G1 X15.000")  # machine = angle − the declared zero
        stage.close()
