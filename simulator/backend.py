"""The ``sim`` back end: entry point ``gonio.backends:sim``.

Builds the simulated devices of a rig file around a scene (the rig file's
default scene unless one is given). Like every back end it returns the
devices — (stage, camera, light, clock, extra) — and the application wraps
them in its Rig; nothing of gonio's application layer is imported here.
"""

from __future__ import annotations

from gonio.base.errors import InputError
from simulator.scene import load_scene
from simulator.world import build

__all__ = ["create", "scene_for", "simulated_around"]


def scene_for(rigfile, scene=None):
    """The scene a simulated rig renders: ``scene``, or the rig file's default."""
    source = scene if scene is not None else rigfile.scene
    if source is None:
        raise InputError(rigfile.source, "a simulated rig needs a scene: give one, or name a default in [rig].scene")
    sc = load_scene(source)
    if sc.rig is not None and scene is not None and sc.rig not in (rigfile.source, rigfile.name, f"sim:{rigfile.name}"):
        raise InputError(str(source), f"this scene is for rig {sc.rig!r}, not {rigfile.source!r}", field="[scene].rig")
    return sc


def simulated_around(rigfile, sc, clock, truth):
    """The simulated camera and light for a stage that is not the simulator's
    own (a real driver on an emulator): ``truth`` gives the true positions
    (``true_positions()``, ``positions()``, ``connected``)."""
    dev = build(rigfile, sc, clock=clock)
    dev.world.stage = truth
    return dev


def create(rigfile, scene=None):
    sc = scene_for(rigfile, scene)
    dev = build(rigfile, sc)
    return dev.stage, dev.camera, dev.light, dev.clock, dev
