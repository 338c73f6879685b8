"""The Axis contract (drivers.devices.Axis)."""

import math

import pytest

from drivers.errors import DeviceTimeout, LimitViolation, NotConnected


def test_readback_after_a_move(axis_factory):
    a, clock = axis_factory()
    t0 = clock.now()
    assert a.move_to(42.5) == pytest.approx(42.5, abs=1e-9)
    assert a.position() == pytest.approx(42.5, abs=1e-9)
    assert not a.is_moving()
    assert clock.now() > t0  # the move took (rig) time


def test_limits_refused_before_any_motion(axis_factory):
    a, clock = axis_factory()
    start, t0 = a.position(), clock.now()
    for bad in (a.limits.max + 0.001, a.limits.min - 5):
        with pytest.raises(LimitViolation) as e:
            a.move_to(bad)
        assert "outside the limits" in str(e.value) and "not moved" in str(e.value)
    assert a.position() == start and clock.now() == t0 and not a.is_moving()
    for bad in (math.nan, math.inf, "ten"):
        with pytest.raises(ValueError):
            a.move_to(bad)


def test_timeout_raised_and_axis_stopped(axis_factory):
    a, clock = axis_factory()
    with pytest.raises(DeviceTimeout) as e:
        a.move_to(a.limits.max, timeout=0.2)
    assert "stopped" in str(e.value)
    a.wait(10.0)  # the stop finishes decelerating
    p = a.position()
    assert a.limits.min <= p < a.limits.max and not a.is_moving()


def test_stop_interrupts_a_move(axis_factory):
    a, clock = axis_factory()
    a.move_to(-60.0)
    a.move_to(60.0, wait=False)
    clock.sleep(0.8)
    assert a.is_moving()
    a.stop()
    a.wait(10.0)
    p = a.position()
    assert -60.0 < p < 60.0 and not a.is_moving()


def test_default_timeout_scales_with_distance(axis_factory):
    a, clock = axis_factory()
    t0 = clock.now()
    a.move_to(a.limits.min)  # a long move must not time out by default
    long_move = clock.now() - t0
    t1 = clock.now()
    a.move_to(a.limits.min + 1.0)
    assert clock.now() - t1 < long_move


def test_home_and_not_connected(axis_factory):
    a, clock = axis_factory()
    a.move_to(20.0)
    a.home()
    assert a.is_homed
    a.close()
    with pytest.raises(NotConnected):
        a.position()
    with pytest.raises(NotConnected):
        a.move_to(1.0)
