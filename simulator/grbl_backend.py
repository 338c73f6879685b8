"""The ``sim-grbl`` back end: the GRBL driver on the GRBL emulator, with the
simulated camera and light (issue 8).

The stage is the real driver (:class:`drivers.grbl.GrblStage`) talking to a
:class:`simulator.grbl_emulator.GrblEmulator` through a pseudo-terminal; the
simulated camera renders the scene at the emulator's machine position — the
truth behind the driver's read-back. So ``gonio acquire`` runs a plan end to
end through the real protocol, and the faults of the serial line (a hard
limit, the port vanishing) reach the engine as they would from a board.

Rig file: the usual tables and backend = "sim-grbl", plus::

    [controller]
    poll_s = 0.2                   # status polls (GRBL: at most 5 Hz)
    board_axes = "XYZ"             # optional: the emulated board's axes (default: X Y Z and any the rig maps)
    [controller.axes.yaw]          # one per axis: its GRBL letter and the angle at its switch
    letter = "X"
    home_deg = 180.0               # default: the axis's max
"""

from __future__ import annotations

from collections.abc import Mapping

from drivers.clock import VirtualClock
from drivers.grbl import GrblAxisSpec, GrblController, GrblStage
from gonio.base.errors import InputError
from simulator.backend import scene_for, simulated_around
from simulator.grbl_emulator import DEFAULT_SETTINGS, GrblEmulator

__all__ = ["create", "axis_specs"]


def axis_specs(rigfile) -> list[GrblAxisSpec]:
    """The GRBL axis of each rig axis, from ``[controller.axes.NAME]``."""
    c = rigfile.controller
    axes = c.get("axes", {})
    if not isinstance(axes, Mapping):
        raise InputError(rigfile.source, "must be a table of [controller.axes.NAME]", field="[controller].axes")
    specs = []
    for name, spec in rigfile.model.axes.items():
        t = axes.get(name)
        if not isinstance(t, Mapping) or not isinstance(t.get("letter"), str) or t["letter"] not in "XYZABC" \
                or len(t["letter"]) != 1:
            raise InputError(rigfile.source, "each axis needs its GRBL letter (X, Y, Z, A, B or C)",
                             field=f"[controller.axes.{name}].letter")
        home = t.get("home_deg", spec.max)
        if isinstance(home, bool) or not isinstance(home, int | float) or not spec.min <= home <= spec.max:
            raise InputError(rigfile.source, f"expected an angle in [{spec.min:g}, {spec.max:g}], got {home!r}",
                             field=f"[controller.axes.{name}].home_deg")
        specs.append(GrblAxisSpec(name, t["letter"], spec.min, spec.max, spec.max_speed, spec.acceleration,
                                  spec.settle_s, float(home)))
    return specs


class _Truth:
    """What the simulated camera sees: the emulator's physical position, in degrees — where the axes stand now
    and, over an exposure, the trajectory the board runs in rig time (its blocks' trapezoids)."""

    def __init__(self, emulator: GrblEmulator, specs: list[GrblAxisSpec]):
        self.emulator, self.specs = emulator, specs
        self.connected = True

    def true_positions(self) -> dict[str, float]:
        # where the axes physically stand (units from the switch at zero), not what the board believes
        with self.emulator._lock:
            return {s.name: self.emulator.physical(s.letter) + s.zero for s in self.specs}

    positions = true_positions

    def true_positions_at(self, t: float) -> dict[str, float]:
        p = self.emulator.position_at(t)
        return {s.name: p[s.letter] + s.zero for s in self.specs}

    def moving_between(self, t0: float, t1: float) -> bool:
        return self.emulator.moving_between(t0, t1)


def create(rigfile, scene=None):
    sc = scene_for(rigfile, scene)
    specs = axis_specs(rigfile)
    letters = "".join(s.letter for s in specs)
    # the board's axes: [controller].board_axes (e.g. "XYZ", a stock board), or
    # every letter the rig maps (a fork with A, B or C where it maps them)
    axes = rigfile.controller.get("board_axes")
    if axes is None:
        axes = "".join(a for a in "XYZABC" if a in letters or a in "XYZ")
    elif not (isinstance(axes, str) and axes and axes == "XYZABC"[:len(axes)]):
        raise InputError(rigfile.source, f"the board's axes in GRBL's order, e.g. \"XYZ\" or \"XYZA\"; got {axes!r}",
                         field="[controller].board_axes")
    settings = dict(DEFAULT_SETTINGS)
    for i, a in enumerate(axes):
        for base in (100, 110, 120, 130):
            settings.setdefault(base + i, DEFAULT_SETTINGS[base])
    for s in specs:
        i = "XYZABC".index(s.letter)
        settings[110 + i] = s.max_speed * 60.0
        settings[120 + i] = s.acceleration
        settings[130 + i] = s.max - s.min
    clock = VirtualClock()
    # the board moves in rig time: its trapezoids run on the clock the camera exposes on
    emulator = GrblEmulator(settings=settings, axes=axes, clock=clock,
                            hard_limit_at_move=sc.faults.get("grbl_hard_limit_at_move", 0)).start()
    poll_s = rigfile.controller.get("poll_s", 0.2)
    stage = GrblStage(GrblController(emulator.port, clock=clock, poll_s=float(poll_s)), specs,
                      after_close=emulator.close)
    dev = simulated_around(rigfile, sc, clock, _Truth(emulator, specs))
    # homing is the engine's or the user's to ask for; the emulator starts locked, as a board does
    return stage, dev.camera, dev.light, clock, {"emulator": emulator, "world": dev.world}
