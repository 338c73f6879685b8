"""The ``sim-smc100`` back end: the Newport SMC100 driver on its emulator,
with the simulated camera and light (issue 8).

Each rig axis is one SMC100 controller on the chain; the rig file gives its
address::

    [controller.axes.yaw]
    address = 1

The emulator shares the rig's virtual clock, and the simulated camera renders
at the emulator's stage positions — the truth behind the driver's read-back.
"""

from __future__ import annotations

from collections.abc import Mapping

from drivers.clock import VirtualClock
from drivers.smc100 import Smc100AxisSpec, Smc100Bus, Smc100Stage
from gonio.base.errors import InputError
from simulator.backend import scene_for, simulated_around
from simulator.smc100_emulator import Smc100Emulator

__all__ = ["create", "axis_specs"]


def axis_specs(rigfile) -> list[Smc100AxisSpec]:
    axes = rigfile.controller.get("axes", {})
    if not isinstance(axes, Mapping):
        raise InputError(rigfile.source, "must be a table of [controller.axes.NAME]", field="[controller].axes")
    specs = []
    for name, spec in rigfile.model.axes.items():
        t = axes.get(name)
        a = t.get("address") if isinstance(t, Mapping) else None
        if isinstance(a, bool) or not isinstance(a, int) or not 1 <= a <= 31:
            raise InputError(rigfile.source, "each axis needs its controller's address (1 to 31)",
                             field=f"[controller.axes.{name}].address")
        specs.append(Smc100AxisSpec(name, a, spec.min, spec.max, spec.max_speed, spec.acceleration, spec.settle_s))
    return specs


class _Truth:
    def __init__(self, emulator: Smc100Emulator, specs):
        self.emulator, self.specs = emulator, specs
        self.connected = True

    def true_positions(self) -> dict[str, float]:
        with self.emulator._lock:
            out = {}
            for s in self.specs:
                c = self.emulator.controllers[s.address]
                self.emulator._advance(c)
                out[s.name] = c.position
            return out

    positions = true_positions


def create(rigfile, scene=None):
    sc = scene_for(rigfile, scene)
    specs = axis_specs(rigfile)
    clock = VirtualClock()
    emulator = Smc100Emulator(addresses=[s.address for s in specs], clock=clock).start()
    for s in specs:
        c = emulator.controllers[s.address]
        c.low, c.high, c.velocity = s.min, s.max, s.max_speed
    stage = Smc100Stage(Smc100Bus(emulator.port, clock=clock), specs, after_close=emulator.close)
    dev = simulated_around(rigfile, sc, clock, _Truth(emulator, specs))
    return stage, dev.camera, dev.light, clock, {"emulator": emulator, "world": dev.world}
