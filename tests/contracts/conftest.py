"""Implementations under contract. A factory returns a fresh, connected device
and a function that lets time pass on its clock (virtual for simulated ones)."""

import pytest

from drivers.clock import VirtualClock
from drivers.devices import AxisLimits
from gonio.rigs.rigfile import load_rig
from simulator.light import SimLight
from simulator.stage import SimAxis, SimStage
from tests.helpers import GONIO4_320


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
    from gonio.rigs.rig import open_rig

    rig = open_rig(load_rig(GONIO4_320))
    rig.connect()
    rig.light.on()
    return rig.camera, rig.clock


def _grbl(request, specs, start):
    """A GRBL stage on the emulator, connected, homed and moved to ``start``
    (the simulated devices' home positions: homing leaves GRBL at its
    switches, the axes' maxima); closed at teardown."""
    from drivers.grbl import GrblController, GrblStage
    from simulator.grbl_emulator import GrblEmulator

    emu = GrblEmulator().start()
    clock = VirtualClock()
    stage = GrblStage(GrblController(emu.port, clock=clock), specs)
    stage.connect()
    stage.home()
    stage.move(start)
    request.addfinalizer(lambda: (stage.close(), emu.close()))
    return stage, clock


def grbl_axis(request):
    from drivers.grbl import GrblAxisSpec

    def make():
        stage, clock = _grbl(request, [GrblAxisSpec("axis", "X", -90.0, 90.0, 20.0, 40.0, 0.1)], {"axis": 0.0})
        return stage.axes["axis"], clock

    return make


def grbl_stage(request):
    from drivers.grbl import GrblAxisSpec

    def make():
        specs = [GrblAxisSpec("yaw", "X", -180.0, 180.0, 30.0, 60.0, 0.2),
                 GrblAxisSpec("light", "Y", -170.0, 170.0, 20.0, 30.0, 0.3)]
        return _grbl(request, specs, {"yaw": 0.0, "light": 30.0})

    return make


def _smc(request, specs, start):
    """SMC100 stages on their emulator (sharing the rig clock), connected,
    homed and moved to ``start``; closed at teardown."""
    from drivers.smc100 import Smc100Bus, Smc100Stage
    from simulator.smc100_emulator import Smc100Emulator

    clock = VirtualClock()
    emu = Smc100Emulator(addresses=[s.address for s in specs], clock=clock).start()
    stage = Smc100Stage(Smc100Bus(emu.port, clock=clock), specs)
    stage.connect()
    stage.home()
    stage.move(start)
    request.addfinalizer(lambda: (stage.close(), emu.close()))
    return stage, clock


def smc_axis(request):
    from drivers.smc100 import Smc100AxisSpec

    def make():
        stage, clock = _smc(request, [Smc100AxisSpec("axis", 1, -90.0, 90.0, 20.0, 40.0, 0.1)], {"axis": 0.0})
        return stage.axes["axis"], clock

    return make


def smc_stage(request):
    from drivers.smc100 import Smc100AxisSpec

    def make():
        specs = [Smc100AxisSpec("yaw", 1, -180.0, 180.0, 30.0, 60.0, 0.2),
                 Smc100AxisSpec("light", 2, -170.0, 170.0, 20.0, 30.0, 0.3)]
        return _smc(request, specs, {"yaw": 0.0, "light": 30.0})

    return make


_AXES = {"SimAxis": lambda r: sim_axis, "GrblAxis": grbl_axis, "Smc100Axis": smc_axis}
_STAGES = {"SimStage": lambda r: sim_stage, "GrblStage": grbl_stage, "Smc100Stage": smc_stage}


@pytest.fixture(params=list(_AXES))
def axis_factory(request):
    return _AXES[request.param](request)


@pytest.fixture(params=list(_STAGES))
def stage_factory(request):
    return _STAGES[request.param](request)


def grbl_light(request):
    """A light on a GRBL board's PWM output (the board homed: a locked board refuses M3)."""
    from drivers.grbl import GrblAxisSpec, GrblLight

    def make():
        stage, clock = _grbl(request, [GrblAxisSpec("axis", "X", -90.0, 90.0, 20.0, 40.0)], {"axis": 0.0})
        lt = GrblLight(stage.ctl)
        lt.connect()
        return lt, clock

    return make


def relay_light(request):
    from drivers.relay import SerialRelayLight
    from simulator.relay_emulator import RelayEmulator

    def make():
        relay = RelayEmulator().start()
        lt = SerialRelayLight(relay.port, on="LAMP {level}", off="LAMP OFF", clock=VirtualClock())
        lt.connect()
        request.addfinalizer(lambda: (lt.close(), relay.close()))
        return lt, lt.clock

    return make


_LIGHTS = {"SimLight": lambda r: sim_light, "GrblLight": grbl_light, "SerialRelayLight": relay_light}


@pytest.fixture(params=list(_LIGHTS))
def light_factory(request):
    return _LIGHTS[request.param](request)


def watch_folder_camera(request):
    """A watch-folder camera fed by a stand-in vendor tool that saves the
    frame it is asked for (its exposure and gain) into the folder."""
    import shutil
    import tempfile

    import numpy as np

    from drivers.frame import Frame
    from drivers.raw import write_dng
    from drivers.watchfolder import WatchFolderCamera

    def make():
        folder = tempfile.mkdtemp(prefix="gonio-watch-")
        request.addfinalizer(lambda: shutil.rmtree(folder, ignore_errors=True))  # every run had left two in /tmp
        n = [0]

        def vendor(exposure, gain):
            n[0] += 1
            raw = np.random.default_rng(n[0]).integers(256, 4000, (48, 64)).astype(np.uint16)
            write_dng(Frame(raw=raw, exposure_s=exposure, gain=gain, cfa_pattern="RGGB",
                            black_level=np.full((2, 2), 256.0), white_level=4095, rig_time_s=0.0, wall_time=0.0),
                      f"{folder}/IMG_{n[0]:04d}.dng")

        clock = VirtualClock()
        cam = WatchFolderCamera(folder, trigger=vendor, clock=clock, resolution=(64, 48), cfa_pattern="RGGB",
                                black_level=256, white_level=4095)
        cam.connect()
        request.addfinalizer(cam.close)
        return cam, clock

    return make


def gphoto2_camera(request):
    """The gphoto2 driver on a stand-in gphoto2 program."""
    import sys
    from pathlib import Path

    from drivers.gphoto2cam import Gphoto2Camera

    def make():
        fake = Path(__file__).parents[1] / "drivers" / "fakes" / "gphoto2"
        clock = VirtualClock()
        cam = Gphoto2Camera(program=[sys.executable, str(fake)], clock=clock, resolution=(64, 48), cfa_pattern="RGGB",
                            black_level=256, white_level=4095, exposure_range=(1 / 500, 30.0))
        cam.connect()
        request.addfinalizer(cam.close)
        return cam, clock

    return make


_CAMERAS = {"SimCamera": lambda r: sim_camera, "WatchFolderCamera": watch_folder_camera,
            "Gphoto2Camera": gphoto2_camera}


@pytest.fixture(params=list(_CAMERAS))
def camera_factory(request):
    return _CAMERAS[request.param](request)
