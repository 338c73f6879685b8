"""The ``sim`` back end: entry point ``gonio.backends:sim``.

Builds the simulated devices of a rig file around a scene (the rig file's
default scene unless one is given) and returns them as a :class:`gonio.rig.Rig`.
"""

from __future__ import annotations

from gonio.errors import InputError
from simulator.scene import load_scene
from simulator.world import build

__all__ = ["create"]


def create(rigfile, scene=None):
    from gonio.rig import Rig  # the value type the application asked for; no logic of it is used

    source = scene if scene is not None else rigfile.scene
    if source is None:
        raise InputError(rigfile.source, "a simulated rig needs a scene: give one, or name a default in [rig].scene")
    sc = load_scene(source)
    if sc.rig is not None and scene is not None and sc.rig not in (rigfile.source, rigfile.name, f"sim:{rigfile.name}"):
        raise InputError(str(source), f"this scene is for rig {sc.rig!r}, not {rigfile.source!r}", field="[scene].rig")
    dev = build(rigfile, sc)
    return Rig(rigfile, dev.stage, dev.camera, dev.light, dev.clock, extra=dev)
