"""The simulated axis's motion: trapezoidal profiles on the rig clock."""

import pytest

from drivers.clock import VirtualClock
from drivers.devices import AxisLimits
from gonio.rigs.kinematics import trapezoid_time
from simulator.stage import Profile, SimAxis


def axis():
    c = VirtualClock()
    a = SimAxis("a", AxisLimits(-180, 180), max_speed=20.0, acceleration=40.0, settle_s=0.25, clock=c)
    a.connect()
    return a, c


@pytest.mark.parametrize("d", [0.5, 5.0, 10.0, 90.0])
def test_move_takes_the_trapezoid_time_plus_settling(d):
    a, c = axis()
    a.move_to(d)
    assert c.now() == pytest.approx(trapezoid_time(d, 20.0, 40.0) + 0.25, rel=1e-12)


def test_profile_kinematics():
    p = Profile(0.0, 0.0, 0.0, 90.0, 20.0, 40.0)
    assert p.state(0.25) == pytest.approx((1.25, 10.0))  # accelerating: s = a t²/2, v = a t
    assert p.state(2.0)[1] == pytest.approx(20.0)  # cruising
    assert p.state(p.end) == (90.0, 0.0) and p.state(p.end + 5) == (90.0, 0.0)


def test_stop_decelerates_over_v2_over_2a():
    a, c = axis()
    a.move_to(90.0, wait=False)
    c.sleep(2.0)  # cruising at 20 deg/s, at 5 + 30 = 35 deg
    at_stop = a.position()
    a.stop()
    a.wait(10.0)
    assert at_stop == pytest.approx(35.0)
    assert a.position() - at_stop == pytest.approx(20.0**2 / (2 * 40.0))  # 5 deg of braking
