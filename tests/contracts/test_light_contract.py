"""The Light contract (drivers.devices.Light)."""

import pytest

from drivers.errors import LimitViolation, NotConnected


def test_on_off_level(light_factory):
    lt, clock = light_factory()
    assert not lt.is_on
    lt.on(0.5)
    assert lt.is_on and lt.level == 0.5
    lt.set_level(0.25)
    assert lt.level == 0.25 and lt.is_on
    lt.off()
    assert not lt.is_on and lt.level == 0.25


def test_bad_levels_change_nothing(light_factory):
    lt, clock = light_factory()
    lt.on(0.5)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(LimitViolation):
            lt.set_level(bad)
    assert lt.level == 0.5 and lt.is_on
    lt.close()
    with pytest.raises(NotConnected):
        lt.on()
