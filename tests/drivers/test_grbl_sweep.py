"""Fly-scan sweeps through the GRBL driver (issue 17): one G1 line at the sweep's feed, its trajectory known
from GRBL's trapezoid and anchored on the status reports, positions between GRBL's 5 Hz of polls taken from
it, and the time the arm passes a frame's start."""

import math

import pytest

from drivers.clock import VirtualClock
from drivers.errors import ConfigurationError
from drivers.grbl import GrblAxisSpec, GrblController, GrblStage, GrblSweep
from simulator.grbl_emulator import GrblEmulator

# the light arm on Y: 20 deg/s, 40 deg/s² in the rig file; the board's $121 accelerates faster (50), which
# the planner's run-ups allow, and the trajectory is the board's
SPECS = [GrblAxisSpec("yaw", "X", -180.0, 180.0, 30.0, 60.0, 0.0),
         GrblAxisSpec("light", "Y", -170.0, 170.0, 20.0, 40.0, 0.0)]
SETTINGS = {0: 10, 20: 1, 22: 1, 100: 88.889, 101: 88.889, 102: 88.889, 110: 1800.0, 111: 1200.0, 112: 1200.0,
            120: 60.0, 121: 50.0, 122: 40.0, 130: 360.0, 131: 340.0, 132: 10.0}


@pytest.fixture
def board():
    """A homed stage on an emulated board that moves in rig time (the clock the driver polls on)."""
    clock = VirtualClock()
    with GrblEmulator(settings=SETTINGS, clock=clock) as emu:
        stage = GrblStage(GrblController(emu.port, clock=clock, timeout_s=2.0), SPECS)
        stage.connect()
        stage.home()
        stage.move({"light": -60.0})
        yield emu, stage, clock
        stage.close()


def _truth(emu, stage, t):
    """The light arm's physical angle at rig time t on the emulator's trajectory."""
    return emu.position_at(t)["Y"] + stage.axes["light"].zero


def test_a_sweep_is_one_line_whose_positions_follow_the_boards_trapezoid_between_5_hz_polls(board):
    """Frames every 20 ms: the stage's positions equal where the board physically is (GRBL's trapezoid at its
    $121 and the line's F, anchored on the first report after the line), while the board is polled at most
    every poll_s. A driver that returned the last report between polls would be up to 0.2 s × 10 deg/s off;
    one that polled at every frame would poll at 50 Hz; one that took the rig file's acceleration (40) for the
    board's (50) would stray on the ramps."""
    emu, stage, clock = board
    arm = stage.axis("light")
    n_lines = len(emu.lines)
    arm.sweep_to(60.0, 10.0)
    assert emu.lines[n_lines:] == ["G90 G53 G1 Y-110.000 F600.0"]  # one line, at the sweep's feed
    t0, polls0 = clock.now(), len(emu.polled)
    worst, samples = 0.0, 0
    end = t0 + 120.0 / 10.0 + 10.0 / 50.0  # the cruise and the two half-ramps
    while clock.now() < end:
        p = stage.positions()["light"]
        worst = max(worst, abs(p - _truth(emu, stage, clock.now())))
        samples += 1
        clock.sleep(0.02)
    during = [t for t in emu.polled[polls0:] if t < end]
    assert samples > 500 and worst < 1e-9
    assert len(during) <= (end - t0) / 0.2 + 2
    assert all(b - a >= 0.2 - 1e-9 for a, b in zip(during, during[1:]))
    arm.wait(arm.sweep_timeout(60.0, 10.0))
    assert stage.positions()["light"] == pytest.approx(60.0, abs=2e-3) and stage.ctl.sweep is None


@pytest.mark.parametrize("x", [-59.5, -55.0, 0.0, 42.0, 59.9])
def test_the_time_a_sweep_passes_a_position_is_when_the_board_is_there(board, x):
    """On the ramp, the cruise and the run-out: the board's physical position at sweep_passes(x) is x (the
    engine triggers each frame then; on the planned schedule a resumed sweep, which runs up from elsewhere at
    the feed the line rounded, would expose its frames elsewhere)."""
    emu, stage, clock = board
    arm = stage.axis("light")
    assert arm.sweep_passes(x) is None  # no sweep yet
    arm.sweep_to(60.0, 10.0)
    t = arm.sweep_passes(x)
    assert t is not None and t >= clock.now()
    assert _truth(emu, stage, t) == pytest.approx(x, abs=1e-9)


def test_a_sweep_feed_is_rounded_down_to_what_a_line_carries(board):
    """F has one decimal (units/min): 7.77777 deg/s is 466.6/min, never 466.7 — a faster arm than planned
    would blur more than the plan's limit and bring frames closer than the camera's period."""
    emu, stage, clock = board
    stage.axis("light").sweep_to(0.0, 7.77777)
    assert emu.lines[-1] == "G90 G53 G1 Y-170.000 F466.6"


@pytest.mark.parametrize("setting, message", [
    ({121: 20.0}, r"\$121 \(acceleration\) is 20.0 units/s² but the rig file's acceleration is 40 deg/s².*set "
                  r"\$121=40"),
    ({111: 300.0}, r"sweep's 10 deg/s exceeds the board's \$111 \(300 units/min\)"),
])
def test_a_board_set_slower_than_the_rig_file_is_refused_before_it_moves(setting, message):
    clock = VirtualClock()
    with GrblEmulator(settings={**SETTINGS, **setting}, clock=clock) as emu:
        stage = GrblStage(GrblController(emu.port, clock=clock, timeout_s=2.0), SPECS)
        stage.connect()
        stage.home()
        n = len(emu.lines)
        with pytest.raises(ConfigurationError, match=message):
            stage.axis("light").sweep_to(60.0, 10.0)
        assert emu.lines[n:] == [] and stage.ctl.sweep is None
        stage.close()


def test_a_sweep_anchors_on_a_running_report_and_follows_a_board_that_strays():
    """A board already moving at its first report (a real one starts its cycle within milliseconds of the
    line): the anchor is the ramp's time back; a later report off the trajectory by more than the tolerance
    moves the anchor, one within it does not."""
    sw = GrblSweep("Y", 0.0, 100.0, rate=10.0, accel=40.0, tolerance=2e-3)
    assert sw.ramp == pytest.approx(0.25) and sw.duration == pytest.approx(10.25)
    sw.observe(5.0, 0.2, "Run")  # 0.2 units on the ramp: 0.1 s after the start
    assert sw.t_start == pytest.approx(5.0 - math.sqrt(2 * 0.2 / 40.0))
    sw.observe(7.0, sw.at(7.0) + 1e-3, "Run")  # the first report at constant speed refines a ramp's anchor
    assert sw.t_start == pytest.approx(5.0 - math.sqrt(2 * 0.2 / 40.0) - 1e-4) and sw.reanchored == 0
    start = sw.t_start
    sw.observe(7.5, sw.at(7.5) + 1e-3, "Run")  # from then on the report's rounding is kept out
    assert sw.t_start == start and sw.reanchored == 0
    sw.observe(8.0, sw.at(8.0) - 0.05, "Run")  # 5 ms behind its trapezoid: followed
    assert sw.t_start == pytest.approx(start + 0.005) and sw.reanchored == 1
    assert sw.passes(50.0) == pytest.approx(sw.t_start + 0.25 + (50.0 - 1.25) / 10.0)


def test_a_board_already_running_at_the_start_anchors_and_a_ramp_anchor_is_refined_at_constant_speed():
    """A real board starts its cycle within milliseconds of the line's ok, and its first steps may not show: a
    first report of Run at the start still anchors the sweep (else the first frames fall back on the planned
    schedule and the polls go uncapped). An anchor taken on the ramp, where a report's last digit is worth
    √(2 · 0.0005 / a) s, is replaced by the first report at constant speed (0.0005 / v s), once."""
    sw = GrblSweep("Y", 0.0, 100.0, rate=10.0, accel=40.0, tolerance=2e-3)
    sw.observe(3.0, 0.0, "Run")
    assert sw.t_start == 3.0
    truth = 2.99  # the cycle really started 10 ms before that report
    x = 0.25 * 10.0 / 2 + 10.0 * (4.0 - truth - 0.25)  # at constant speed 4 s later
    sw.observe(4.0, round(x, 3), "Run")
    assert sw.t_start == pytest.approx(truth, abs=1e-4) and sw.reanchored == 0
    x = 0.25 * 10.0 / 2 + 10.0 * (5.0 - truth - 0.25)
    sw.observe(5.0, round(x, 3) + 1e-3, "Run")  # rounding from then on: kept
    assert sw.t_start == pytest.approx(truth, abs=1e-4) and sw.reanchored == 0


@pytest.mark.parametrize("how", ["stop", "reset", "alarm", "hold"])
def test_a_sweep_ended_early_leaves_no_trajectory_behind(board, how):
    """Stopped by the engine, reset, ended by an alarm, or held (GRBL's feed-hold pin, a button on the rig): the
    stage's positions are the board's again (a trajectory kept after the line stopped would report an arm
    that goes on moving)."""
    emu, stage, clock = board
    arm = stage.axis("light")
    arm.sweep_to(60.0, 10.0)
    clock.sleep(2.0)
    stage.positions()
    assert stage.ctl.sweep is not None
    if how == "stop":
        stage.stop()
    elif how == "reset":
        stage.ctl.reset()
    elif how == "hold":
        with emu._lock:  # not from the driver: the board's own hold input
            emu._feed(b"!")
        clock.sleep(0.3)
        stage.positions()
    else:
        emu.trip_hard_limit()
        with pytest.raises(Exception):
            stage.ctl.poll()
    assert stage.ctl.sweep is None
    if how != "alarm":
        clock.sleep(0.05)
        assert stage.positions()["light"] == pytest.approx(_truth(emu, stage, clock.now()), abs=1e-3)
        clock.sleep(1.0)
        assert stage.positions()["light"] == pytest.approx(_truth(emu, stage, clock.now()), abs=1e-3)


def test_after_homing_the_cameras_truth_is_the_pull_off_not_the_last_blocks_end(board):
    """The emulator's trajectory for the camera after a homing cycle: the axes at the pull-off, not where the
    last block before the homing (the fixture's move) left them."""
    emu, stage, clock = board
    stage.home()
    assert emu.position_at(clock.now())["Y"] == pytest.approx(-1.0)  # -$27, GRBL's default pull-off


def _triangle_tau(s, length, accel):
    """A rest-to-rest move too short to reach its rate, written out: half the way accelerating at a, half
    decelerating (s = a t²/2 each side, peak speed √(a L), duration 2 √(L/a))."""
    half = math.sqrt(length / accel)
    if s <= length / 2:
        return math.sqrt(2.0 * s / accel)
    return 2.0 * half - math.sqrt(2.0 * (length - s) / accel)


def _trapezoid_tau(s, length, rate, accel):
    """A rest-to-rest move that cruises: ramps of v/a s over v²/(2a) each, the rest at v."""
    ramp, d_ramp = rate / accel, rate * rate / (2.0 * accel)
    if s <= d_ramp:
        return math.sqrt(2.0 * s / accel)
    if s <= length - d_ramp:
        return ramp + (s - d_ramp) / rate
    return 2.0 * ramp + (length - 2.0 * d_ramp) / rate - math.sqrt(2.0 * (length - s) / accel)


@pytest.mark.parametrize("length", [0.5, 1.5, 2.4, 2.6, 6.0])
def test_a_sweep_s_trajectory_is_the_closed_form_triangle_or_trapezoid(length):
    """At 10 units/s and 40 units/s² the two ramps need v²/a = 2.5 units: shorter lines are triangles (peak
    √(a L) < v, no cruise), longer ones trapezoids — between v²/(2a) = 1.25 and 2.5 a rule that took one ramp
    for both would run a trapezoid with a negative cruise. The trigger times and positions are the closed
    forms written out here, forwards and backwards."""
    for sign in (1.0, -1.0):
        sw = GrblSweep("Y", 10.0, 10.0 + sign * length, rate=10.0, accel=40.0, tolerance=2e-3)
        sw.observe(3.0, 10.0, "Idle")
        assert sw.t_start == 3.0
        tri = length < 2.5
        total = 2.0 * math.sqrt(length / 40.0) if tri else 2.0 * 0.25 + (length - 2.5) / 10.0
        assert sw.duration == pytest.approx(total, rel=1e-12)
        if tri:
            assert sw.v == pytest.approx(math.sqrt(40.0 * length), rel=1e-12) and sw.cruise == pytest.approx(0.0)
        for f in (0.05, 0.2, 0.45, 0.5, 0.55, 0.8, 0.97):
            s = f * length
            tau = _triangle_tau(s, length, 40.0) if tri else _trapezoid_tau(s, length, 10.0, 40.0)
            assert sw.passes(10.0 + sign * s) == pytest.approx(3.0 + tau, abs=1e-9)
            assert sw.at(3.0 + tau) == pytest.approx(10.0 + sign * s, abs=1e-9)
        assert sw.at(3.0 + total + 1.0) == pytest.approx(10.0 + sign * length)


def test_a_sweep_too_short_to_reach_its_speed_triggers_where_the_board_is(board):
    """1.5 deg at 10 deg/s on the board's $121 = 50 (both ramps would need 2 deg): a triangle peaking at
    √(50 · 1.5) = 8.66 deg/s, 0.346 s long. Each trigger time is the closed-form triangle's from the anchor,
    and the emulated board is physically at the position then."""
    emu, stage, clock = board
    arm = stage.axis("light")
    arm.sweep_to(-58.5, 10.0)
    sw = stage.ctl.sweep
    t0 = arm.sweep_passes(-60.0)
    assert t0 is not None and sw.t_start == t0
    for x in (-59.9, -59.5, -59.25, -59.0, -58.6):
        s = x + 60.0
        t = arm.sweep_passes(x)
        assert t - t0 == pytest.approx(_triangle_tau(s, 1.5, 50.0), abs=1e-9)
        assert _truth(emu, stage, t) == pytest.approx(x, abs=1e-9)
    arm.wait(arm.sweep_timeout(-58.5, 10.0))
    assert stage.positions()["light"] == pytest.approx(-58.5, abs=2e-3)
