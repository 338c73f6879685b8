"""The Stage contract (drivers.devices.Stage)."""

import pytest

from drivers.errors import ConfigurationError, LimitViolation


def test_coordinated_move_and_readback(stage_factory):
    s, clock = stage_factory()
    pos = s.move({"yaw": 20.0, "light": 60.0})
    assert pos["yaw"] == pytest.approx(20.0) and pos["light"] == pytest.approx(60.0)
    assert s.positions() == pos


def test_one_bad_target_moves_nothing(stage_factory):
    s, clock = stage_factory()
    before, t0 = s.positions(), clock.now()
    with pytest.raises(LimitViolation):
        s.move({"yaw": 10.0, "light": 500.0})
    with pytest.raises(ConfigurationError, match="no axis 'roll'; this stage has: yaw, light"):
        s.move({"yaw": 10.0, "roll": 1.0})
    assert s.positions() == before and clock.now() == t0


def test_coordinated_move_takes_the_slowest_axis_time(stage_factory):
    s, clock = stage_factory()
    t0 = clock.now()
    s.move({"yaw": 1.0})
    short = clock.now() - t0
    t1 = clock.now()
    s.move({"yaw": 2.0, "light": 150.0})
    both = clock.now() - t1
    t2 = clock.now()
    s.move({"light": 30.0})
    assert both > short and abs((clock.now() - t2) - both) < 0.5


def test_stop_stops_every_axis(stage_factory):
    s, clock = stage_factory()
    s.move({"yaw": 100.0, "light": 100.0}, wait=False)
    clock.sleep(0.5)
    s.stop()
    for a in s.axes.values():
        a.wait(10.0)
    pos = s.positions()
    assert pos["yaw"] < 100.0 and pos["light"] < 100.0
