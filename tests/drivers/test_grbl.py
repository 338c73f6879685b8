"""The GRBL driver against the GRBL emulator through a pseudo-terminal: the
real driver through a real device node. The rig clock is virtual, so status
polling costs no wall time; only the no-reply test (50 ms) and the silent
homing (a read timeout per poll, as on a real board) wait."""

import json

import pytest

from drivers.clock import VirtualClock
from drivers.errors import ConfigurationError, DeviceError, DeviceTimeout, Disconnected, LimitViolation, NotHomed
from drivers.grbl import ControllerAlarm, ControllerError, GrblAxisSpec, GrblController, GrblLight, GrblStage
from simulator.grbl_emulator import GrblEmulator

SPECS = [GrblAxisSpec("yaw", "X", -180.0, 180.0, 30.0, 60.0, 0.0),
         GrblAxisSpec("light", "Y", -170.0, 170.0, 20.0, 30.0, 0.0)]
SETTINGS = {0: 10, 20: 1, 22: 1, 100: 88.889, 101: 88.889, 102: 88.889, 110: 1800.0, 111: 1200.0, 112: 1200.0,
            130: 360.0, 131: 340.0, 132: 10.0, 30: 1000.0}


def _stage(emu, state_file=None, homing=True, specs=SPECS, **kw):
    ctl = GrblController(emu.port, clock=VirtualClock(), timeout_s=2.0)
    return GrblStage(ctl, specs, expected_settings={100: 88.889, 22: 1} if homing else None, homing=homing,
                     state_file=state_file, **kw)


@pytest.fixture
def rig():
    with GrblEmulator(settings=SETTINGS) as emu:
        stage = _stage(emu)
        stage.connect()
        yield emu, stage.ctl, stage, stage.ctl.clock
        stage.close()


def test_connect_reads_the_banner_settings_build_and_axes(rig):
    emu, ctl, stage, _ = rig
    assert ctl.version == "1.1h" and ctl.settings[130] == 360.0 and stage.warnings == []
    assert ctl.build == "1.1h.20190830:" and ctl.axes == "XYZ"
    assert not stage.is_homed and ctl.status.state == "Alarm"  # powered up locked: the position is not known


def test_settings_the_rig_does_not_expect_warn_or_refuse():
    with GrblEmulator() as emu:
        stage = GrblStage(GrblController(emu.port, clock=VirtualClock()), SPECS, expected_settings={100: 100.0})
        stage.connect()
        assert stage.warnings == ["$100 is 88.889 on the board, the rig file expects 100"]
        stage.close()
        strict = GrblStage(GrblController(emu.port, clock=VirtualClock()), SPECS, {100: 100.0}, strict=True)
        with pytest.raises(ConfigurationError, match=r"\$100 is 88.889"):
            strict.connect()


def test_a_rig_that_maps_an_axis_the_board_lacks_is_refused_on_connect():
    """Stock GRBL: X, Y, Z. A rig with its light on A must be refused with the
    letters the board lacks, not crash later on the status report (IndexError)."""
    specs = SPECS + [GrblAxisSpec("arm", "A", -170.0, 170.0, 20.0, 30.0)]
    with GrblEmulator(settings=SETTINGS, axes="XYZ") as emu:
        stage = _stage(emu, specs=specs)
        with pytest.raises(ConfigurationError, match=r"the board has 3 axes \(X Y Z.*lacks A.*maps arm to A.*"
                                                     r"grblHAL"):
            stage.connect()
        assert not stage.ctl.link.is_open
    with GrblEmulator(settings={**SETTINGS, 103: 88.889, 113: 1200.0, 133: 340.0}, axes="XYZA") as fork:
        stage = _stage(fork, specs=specs)
        stage.connect()
        stage.home()
        assert set(stage.positions()) == {"yaw", "light", "arm"}
        stage.close()


def test_home_then_a_coordinated_move_in_one_line(rig):
    emu, ctl, stage, clock = rig
    with pytest.raises(NotHomed):
        stage.move({"yaw": 10.0})
    stage.home()
    # GRBL leaves each axis pulled off its switch (machine 0) by $27
    assert stage.positions() == {"yaw": 179.0, "light": 169.0}
    t0 = clock.now()
    pos = stage.move({"yaw": 20.0, "light": 110.0})
    assert pos == pytest.approx({"yaw": 20.0, "light": 110.0}, abs=0.012)
    # one line, both axes, at the vector feed that keeps each under its own speed
    assert emu.lines[-1].startswith("G90 G53 G1 X-160.000 Y-60.000 F")
    feed = float(emu.lines[-1].split("F")[1])
    assert feed == pytest.approx(30.0 * 60 * (159**2 + 59**2) ** 0.5 / 159, rel=1e-3)
    # the cruise and GRBL's two half-ramps (v/a: yaw's 30 deg/s at $120 = 50, the default), polled at 5 Hz on
    # the rig clock
    assert clock.now() - t0 == pytest.approx(159 / 30.0 + 30.0 / 50.0, abs=0.21)


def test_a_move_has_arrived_only_at_its_target_not_at_the_idle_before_its_cycle(rig):
    """GRBL answers a motion line's ok when it is queued; a ? answered before
    the cycle starts says Idle where the axes still are. The move must not end there."""
    emu, ctl, stage, _ = rig
    stage.home()
    pos = stage.move({"yaw": 100.0})
    assert pos["yaw"] == pytest.approx(100.0, abs=0.012) and emu.physical("X") == pytest.approx(-80.0)


def test_soft_limits_are_checked_before_any_line(rig):
    emu, ctl, stage, _ = rig
    stage.home()
    n = len(emu.lines)
    with pytest.raises(LimitViolation):
        stage.move({"yaw": 10.0, "light": 175.0})
    assert len(emu.lines) == n


def test_a_hard_limit_alarm_resets_the_board_and_leaves_the_rig_not_homed(rig):
    """ALARM:1 is critical: GRBL answers nothing until a soft reset. The driver
    resets it, says the position is lost, and the board answers again — the
    next status poll and the light's M5 work, instead of timing out."""
    emu, ctl, stage, _ = rig
    light = GrblLight(ctl)
    light.connect()
    stage.home()
    light.on(0.5)
    stage.move({"yaw": 0.0}, wait=False)
    emu.trip_hard_limit()
    with pytest.raises(ControllerAlarm, match=r"ALARM:1 \(Hard limit\).*driver reset the board.*gonio rig home") as e:
        ctl.wait_idle(30.0)
    assert e.value.code == 1 and not stage.is_homed and emu.resets >= 2
    assert ctl.poll().state == "Alarm"  # answered: the board is out of its critical loop, in the alarm lock
    light.off()  # a locked board refuses M5 and has switched its output off: no timeout, no error
    with pytest.raises(NotHomed):
        stage.move({"yaw": 10.0})
    stage.home()
    assert stage.move({"yaw": 10.0})["yaw"] == pytest.approx(10.0, abs=0.012)


def test_a_soft_limit_alarm_is_reset_and_unlocked_and_keeps_the_position():
    """The board's travel shorter than the rig file's limits: GRBL refuses the
    target with ALARM:2 (no ok) and waits for a reset; the position is
    retained, so the driver resets, unlocks and stays homed."""
    with GrblEmulator(settings={**SETTINGS, 130: 100.0}) as emu:
        stage = _stage(emu)
        stage.connect()
        stage.home()
        with pytest.raises(ControllerAlarm, match=r"ALARM:2 \(Soft limit\).*reset the board.*unlocked it.*"
                                                  r"position is kept.*rig file's axis limits") as e:
            stage.move({"yaw": 0.0})
        assert e.value.code == 2 and stage.is_homed and emu.homed
        assert emu.lines[-1] == "$X"
        assert stage.move({"yaw": 150.0})["yaw"] == pytest.approx(150.0, abs=0.012)
        stage.close()


def test_stop_ends_cleanly_after_the_empty_line_a_reset_prints(rig):
    """A stop is hold, wait for Hold:0, soft reset: the reset's reply starts
    with an empty line, which is GRBL's and not garbage."""
    emu, ctl, stage, _ = rig
    stage.home()
    stage.move({"yaw": 0.0}, wait=False)
    for _ in range(3):
        ctl.poll()
    stage.stop()
    assert emu.resets >= 2 and emu.homed  # the reset in the completed hold kept the position
    assert stage.is_homed
    here = stage.positions()["yaw"]
    assert 0.0 < here < 179.0 and stage.move({"yaw": here - 5})["yaw"] == pytest.approx(here - 5, abs=0.012)


def test_refused_lines_pushed_messages_and_garbage(rig):
    emu, ctl, stage, _ = rig
    with pytest.raises(ControllerError, match=r"error:9 \(G-code lock\): G-code commands are locked out during "
                                              r"alarm or jog state.*'G1 X-1 F10'"):
        ctl.command("G1 X-1 F10")
    emu.push("[MSG:Caution: door]")
    ctl.unlock()  # the pushed message in the middle of the exchange is taken and kept
    assert "Caution: door" in ctl.messages
    emu.push("")  # an empty line is GRBL's (before a banner), not garbage
    ctl.command("G4 P0")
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


@pytest.mark.parametrize("seek, cap", [(500.0, 1800.0), (5000.0, 100.0), (2000.0, 60.0)])
def test_the_homing_timeout_covers_the_board_s_own_cycle(seek, cap):
    """The seek rate $25 as the axes' $11x cap it: a $25 above $110 must not
    shorten the timeout below what the board takes (here from the far end of
    every axis, the longest search)."""
    settings = {**SETTINGS, 25: seek, 24: 50.0, 27: 1.0, 110: cap, 111: cap, 112: cap}
    with GrblEmulator(settings=settings, start_at={"X": -359.0, "Y": -339.0, "Z": -9.0}) as emu:
        stage = _stage(emu)
        stage.connect()
        takes = emu.homing_duration()
        assert stage.ctl.homing_timeout() >= takes
        t0 = stage.ctl.clock.now()
        stage.home()  # within the default timeout, on the rig clock
        assert stage.is_homed and stage.ctl.clock.now() - t0 == pytest.approx(takes, abs=0.5)
        stage.close()


def test_a_homing_timeout_resets_the_board_so_it_answers_again(rig):
    emu, ctl, stage, clock = rig
    emu.phys["X"] = -300.0  # a long search: 300 at 500/min is 36 s
    t0 = clock.now()
    with pytest.raises(DeviceTimeout, match=r"homing did not finish within 5 s; the driver reset the board.*"
                                            r"ALARM:6.*\$25 seek"):
        ctl.home(timeout=5.0)
    assert clock.now() - t0 == pytest.approx(5.0, abs=0.25) and not stage.is_homed
    assert ctl.poll().state == "Alarm"  # the board answers: reset out of its homing cycle, locked


def test_a_homing_that_finds_no_switch_is_alarm_9(rig):
    emu, ctl, stage, _ = rig
    emu.disconnect_switch("Y")
    with pytest.raises(ControllerAlarm, match=r"ALARM:9 \(Homing fail\).*check wiring.*reset itself"):
        stage.home()
    assert not stage.is_homed and ctl.poll().state == "Alarm"


def test_a_board_silent_while_it_homes_is_waited_for():
    """Real GRBL sends no status report during a homing cycle (one deferred
    report at its end): the driver must wait the silent polls out."""
    fast = {**SETTINGS, 24: 6000.0, 25: 6000.0, 26: 0.0, 27: 1.0, 112: 6000.0, 110: 6000.0, 111: 6000.0}
    with GrblEmulator(settings=fast, silent_homing=True) as emu:
        stage = _stage(emu)
        stage.connect()
        stage.home()
        assert stage.is_homed and stage.positions() == {"yaw": 179.0, "light": 169.0}
        stage.close()


def test_a_light_on_the_pwm_output(rig):
    emu, ctl, stage, _ = rig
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
    with GrblEmulator(settings={0: 10, 20: 0, 22: 0, 100: 88.889, 101: 88.889, 102: 88.889, 110: 1800.0,
                                111: 1200.0}) as emu:
        stage = _stage(emu, homing=False)
        stage.connect()
        with pytest.raises(NotHomed, match="no home switches.*gonio rig zero"):
            stage.home()
        with pytest.raises(NotHomed, match="needs a zero.*gonio rig zero"):
            stage.move({"yaw": 1.0})
        with pytest.raises(ConfigurationError, match="missing: light"):
            stage.set_zero({"yaw": 10.0})
        stage.set_zero({"yaw": 10.0, "light": 45.0})
        assert stage.positions() == {"yaw": 10.0, "light": 45.0}
        assert stage.move({"yaw": 25.0})["yaw"] == pytest.approx(25.0, abs=0.012)
        assert emu.lines[-1].startswith("G90 G53 G1 X15.000")  # machine = angle − the declared zero
        stage.close()


# ------------------------------------------------------------ state between commands
def test_a_second_process_finds_the_board_homed_and_does_not_home_again(tmp_path):
    state = tmp_path / "rig.state.json"
    with GrblEmulator(settings=SETTINGS) as emu:
        first = _stage(emu, state_file=state)
        first.connect()
        first.home()
        first.move({"yaw": 100.0, "light": 20.0})
        first.close()
        doc = json.loads(state.read_text())
        assert doc["valid"] and doc["mpos"] == {"X": -80.0, "Y": -150.0} and doc["board"]["axes"] == "XYZ"
        second = _stage(emu, state_file=state)
        second.connect()  # the connect's soft reset keeps an idle board's position
        assert second.is_homed and second.restored and emu.lines.count("$H") == 1
        assert second.positions() == pytest.approx({"yaw": 100.0, "light": 20.0}, abs=0.012)
        second.move({"yaw": 90.0})
        assert emu.lines.count("$H") == 1
        second.close()


def test_a_power_cycled_or_moved_board_is_not_taken_as_homed(tmp_path):
    state = tmp_path / "rig.state.json"
    with GrblEmulator(settings=SETTINGS) as emu:
        first = _stage(emu, state_file=state)
        first.connect()
        first.home()
        first.move({"yaw": 100.0})
        first.close()
        emu.power_cycle()  # boots locked at MPos 0 where the axes stand
        second = _stage(emu, state_file=state)
        second.connect()
        assert not second.is_homed and any("alarm lock" in w for w in second.warnings)
        second.home()
        second.move({"yaw": 100.0})
        second.close()
        valid = state.read_text()
        emu.state = "Idle"  # another program unlocked it and moved X
        emu.phys["X"] -= 10.0
        third = _stage(emu, state_file=state)
        third.connect()
        assert not third.is_homed and any("not where gonio left it" in w for w in third.warnings)
        third.close()
        with GrblEmulator(settings={**SETTINGS, 100: 100.0}) as other:  # other steps per unit: another meaning
            state.write_text(valid)
            recorded = json.loads(valid)["mpos"]
            other.state = "Idle"  # unlocked, and standing exactly where the file says: only the identity differs
            other.phys.update(recorded)
            other.origin = {a: 0.0 for a in other.axes}
            other.phys["Z"] = 0.0
            fourth = _stage(other, state_file=state)
            fourth.connect()
            assert not fourth.is_homed and any("another board or other settings" in w for w in fourth.warnings)
            fourth.close()


def test_the_board_s_axes_are_the_fewer_of_its_report_and_its_settings():
    """A status report with four coordinates but $$ settings for three axes
    (a fork that reports a phantom axis) must not pass a rig's A."""
    specs = SPECS + [GrblAxisSpec("arm", "A", -170.0, 170.0, 20.0, 30.0)]
    with GrblEmulator(settings=SETTINGS, axes="XYZA") as emu:  # no $103, $113, $123, $133
        stage = _stage(emu, specs=specs)
        with pytest.raises(ConfigurationError, match="lacks A"):
            stage.connect()


def test_a_crash_mid_move_leaves_a_state_the_next_process_trusts(tmp_path):
    """The process dies after sending a move: the board finishes it on its own;
    the state recorded the target, so the next connect trusts the board there."""
    state = tmp_path / "rig.state.json"
    with GrblEmulator(settings=SETTINGS) as emu:
        first = _stage(emu, state_file=state)
        first.connect()
        first.home()
        first.move({"yaw": 100.0}, wait=False)
        first.ctl.link.close()  # killed: no close, no last state
        second = _stage(emu, state_file=state)
        second.connect()  # finds the move still running, waits for its end before the reset (no ALARM:3)
        assert second.is_homed and second.positions()["yaw"] == pytest.approx(100.0, abs=0.012)
        assert emu.homed
        second.close()


def test_a_zero_declared_in_one_process_holds_in_the_next(tmp_path):
    state = tmp_path / "rig.state.json"
    no_homing = {0: 10, 20: 0, 22: 0, 100: 88.889, 101: 88.889, 102: 88.889, 110: 1800.0, 111: 1200.0}
    with GrblEmulator(settings=no_homing) as emu:
        first = _stage(emu, state_file=state, homing=False)
        first.connect()
        first.set_zero({"yaw": 0.0, "light": 40.0})
        first.close()
        second = _stage(emu, state_file=state, homing=False)
        second.connect()
        assert second.is_homed and second.positions() == pytest.approx({"yaw": 0.0, "light": 40.0}, abs=0.012)
        assert second.move({"light": 60.0})["light"] == pytest.approx(60.0, abs=0.012)
        second.close()
        emu.power_cycle()  # no homing: boots idle at MPos 0, the zero's meaning is gone
        third = _stage(emu, state_file=state, homing=False)
        third.connect()
        assert not third.is_homed
        third.close()


def test_a_state_file_that_cannot_be_written_is_a_warning_not_a_failure(tmp_path):
    with GrblEmulator(settings=SETTINGS) as emu:
        stage = _stage(emu, state_file=tmp_path / "missing-folder" / "rig.state.json")
        stage.connect()
        stage.home()
        assert stage.is_homed and any("cannot keep the rig's state" in w for w in stage.warnings)
        stage.close()


def test_the_homing_timeout_covers_axes_that_share_a_cycle():
    """GRBL homes X and Y together at the slower axis's $11x: a fast X with a
    long travel beside a slow Y must not get X's own short deadline."""
    settings = {**SETTINGS, 25: 1800.0, 110: 1800.0, 111: 60.0, 130: 360.0, 131: 10.0}
    with GrblEmulator(settings=settings, start_at={"X": -359.0, "Y": -9.0}) as emu:
        stage = _stage(emu)
        stage.connect()
        takes = emu.homing_duration()
        assert takes > 300 and stage.ctl.homing_timeout() >= takes
        stage.home()
        assert stage.is_homed
        stage.close()


def test_a_board_with_a_work_offset_left_by_another_program_moves_in_machine_coordinates(rig):
    """A G54 or G92 left on the board shifts G90 targets; the driver's targets
    are machine positions (G53), what the status report's MPos shows."""
    emu, ctl, stage, _ = rig
    emu.work_offset["X"] = 5.0
    stage.home()
    assert stage.move({"yaw": 100.0})["yaw"] == pytest.approx(100.0, abs=0.012)
    assert emu.physical("X") == pytest.approx(-80.0)


def test_a_reset_nobody_asked_for_mid_move_is_reported_at_once(rig):
    emu, ctl, stage, clock = rig
    stage.home()
    stage.move({"yaw": 0.0}, wait=False)
    t0 = clock.now()
    emu.power_cycle()
    with pytest.raises(DeviceError, match="reset itself.*position restarted at 0"):
        ctl.wait_idle(60.0, target={"X": -180.0})
    assert clock.now() - t0 < 1.0 and not stage.is_homed


def test_lines_the_board_may_send_that_are_not_errors_or_garbage(rig):
    """A startup block's echo (>G21:ok) after a reset or homing, and
    grblHAL's own banner, are GRBL's lines."""
    from drivers.grbl_protocol import classify

    emu, ctl, stage, _ = rig
    assert classify(">G21:ok") == ("startup", "G21:ok")
    assert classify("GrblHAL 1.1f ['$' or '$HELP' for help]") == ("banner", "1.1f")
    emu.push(">G21:ok")
    ctl.command("$$")  # the echo in the middle of an exchange is taken, not refused
    assert "G21:ok" in ctl.messages
    emu.push("<Idle|MPos:0.0#0,0,0|FS:0,0>")  # a status report that does not parse: DeviceError, not ValueError
    with pytest.raises(DeviceError):
        ctl.poll()


def test_a_mute_board_while_homing_times_out_on_the_rig_clock(rig):
    emu, ctl, stage, clock = rig
    emu.mute()
    ctl.link.timeout_s = 0.1  # the reset after the timeout waits this long for a banner that never comes
    with pytest.raises(DeviceTimeout):
        ctl.home(timeout=0.4)


def test_after_a_reboot_on_opening_the_port_a_zero_is_not_trusted(tmp_path):
    """An Arduino resets when its port opens (DTR): with no homing ($22=0) it
    boots idle at MPos 0 — which matches a zero declared where the board had
    just powered up. The banner instead of a status report gives it away."""
    state = tmp_path / "rig.state.json"
    no_homing = {0: 10, 20: 0, 22: 0, 100: 88.889, 101: 88.889, 102: 88.889, 110: 1800.0, 111: 1200.0}
    with GrblEmulator(settings=no_homing) as emu:
        first = _stage(emu, state_file=state, homing=False)
        first.connect()
        first.set_zero({"yaw": 0.0, "light": 40.0})  # at MPos 0, 0
        first.close()
        emu.reboot_on_next_byte()
        second = _stage(emu, state_file=state, homing=False)
        second.connect()
        assert not second.is_homed and any("DTR" in w for w in second.warnings)
        second.close()


def test_a_corrected_home_deg_holds_after_a_restore(tmp_path):
    state = tmp_path / "rig.state.json"
    with GrblEmulator(settings=SETTINGS) as emu:
        first = _stage(emu, state_file=state)
        first.connect()
        first.home()
        first.close()
        moved = [GrblAxisSpec("yaw", "X", -180.0, 180.0, 30.0, 60.0, 0.0, home_deg=170.0), SPECS[1]]
        second = _stage(emu, state_file=state, specs=moved)
        second.connect()
        assert second.is_homed and second.positions()["yaw"] == pytest.approx(169.0)  # the switch at 170, pulled off 1
        second.close()


def test_a_state_file_edited_into_another_shape_is_a_warning(tmp_path):
    state = tmp_path / "rig.state.json"
    with GrblEmulator(settings=SETTINGS) as emu:
        first = _stage(emu, state_file=state)
        first.connect()
        first.home()
        first.close()
        doc = json.loads(state.read_text())
        doc["axes"] = ["yaw", "light"]
        state.write_text(json.dumps(doc))
        second = _stage(emu, state_file=state)
        second.connect()
        assert not second.is_homed and any("does not hold a rig state" in w for w in second.warnings)
        second.close()
