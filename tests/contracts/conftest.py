"""Implementations under contract. A factory returns a fresh, connected device
and a function that lets time pass on its clock (virtual for simulated ones)."""

import pytest

from drivers.clock import VirtualClock
from drivers.devices import AxisLimits
from simulator.light import SimLight
from simulator.stage import SimAxis, SimStage


def sim_axis():
    clock = VirtualClock()
    a = SimAxis("sim.axis", AxisLimits(-90.0, 90.0), max_speed=20.0, acceleration=40.0, settle_s=0.1, clock=clock)
    a.connect()
    return a, clock


def sim_stage():
    clock = VirtualClock()
    axes = {
        "yaw": SimAxis("stage.yaw", AxisLimits(-180, 180), 30.0, 60.0, 0.2, clock=clock),
        "light": SimAxis("stage.light", AxisLimits(-170, 170), 20.0, 30.0, 0.3, clock=clock, home=30.0),
    }
    s = SimStage("stage", axes, clock=clock)
    s.connect()
    return s, clock


def sim_light():
    clock = VirtualClock()
    lt = SimLight("light", clock=clock)
    lt.connect()
    return lt, clock


def sim_camera():
    from gonio.rig import open_rig

    rig = open_rig("sim:gonio4")
    rig.connect()
    rig.light.on()
    return rig.camera, rig.clock


@pytest.fixture(params=[sim_axis], ids=["SimAxis"])
def axis_factory(request):
    return request.param


@pytest.fixture(params=[sim_stage], ids=["SimStage"])
def stage_factory(request):
    return request.param


@pytest.fixture(params=[sim_light], ids=["SimLight"])
def light_factory(request):
    return request.param


@pytest.fixture(params=[sim_camera], ids=["SimCamera"])
def camera_factory(request):
    return request.param
