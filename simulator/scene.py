"""Scene files: what the simulated rig looks at and how its sensor responds.

::

    [scene]
    seed = 1                          # seeds every random draw of the run
    material = "gold-ggx"             # a bundled material, a path, or an inline [material] table
    rig = "sim:gonio4"                # optional: the rig this scene is for

    [light]
    intensity = [1.0, 1.0, 1.0]       # radiant intensity per channel, W/sr
    warmup_s = 0.0                    # first-order warm-up time constant (0: none)

    [sensor]
    sensitivity = [3e5, 3.5e5, 2.5e5] # DN per (W sr⁻¹ m⁻²) per second at gain 1, per channel
    electrons_per_dn = 2.0            # conversion gain at gain 1 (for the noise effects)

    [effects.shot_noise]              # each listed effect, with its parameters
    [effects.read_noise]
    sigma_e = 3.0

    [motion]                          # optional: frames exposed while the stage moves (fly scans)
    substep_deg = 0.25                # largest axis step between the sub-exposures a frame is rendered at

    [board]                           # optional: a ChArUco board on the sample holder
    squares_x = 5                     # (simulator.board); rendered instead of the material

    [faults]                          # fault injection for tests of the engine (all optional)
    stall_axis = "yaw"                # this axis's N-th move never arrives (a timeout)
    stall_at_move = 3
    readback_axis = "tilt"            # from its N-th move on, this axis reads back off target
    readback_offset_deg = 0.5
    readback_at_move = 2
    camera_error_at_capture = 7       # the N-th capture fails
    lamp_fails_at_capture = 9         # from the N-th capture on, the lamp emits nothing
    grbl_hard_limit_at_move = 4       # sim-grbl: the N-th move runs into a limit switch (ALARM:1)

A relative ``material`` path is resolved against the scene file's folder.
Values have upper bounds far beyond any rig (``MAX_INTENSITY`` and the rest,
each with its reason) so that no product in the rendering overflows.
Every problem raises :class:`gonio.base.errors.InputError` naming the file and field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gonio.base.errors import InputError
from gonio.base.tomlfile import read_toml
from gonio.physics.brdf.material import load_material, read_material_file, resolve_material
from simulator.board import board_from_table
from simulator.effects import ORDER, make_effect

__all__ = ["Scene", "load_scene"]

_SECTIONS = {
    "scene": {"seed", "material", "rig", "description"},
    "light": {"intensity", "warmup_s"},
    "sensor": {"sensitivity", "electrons_per_dn"},
    "effects": None,
    "material": None,
    "board": None,
    "motion": {"substep_deg"},
    "faults": {"stall_axis", "stall_at_move", "readback_axis", "readback_offset_deg", "readback_at_move",
               "camera_error_at_capture", "lamp_fails_at_capture", "grbl_hard_limit_at_move"},
}


@dataclass(frozen=True)
class Scene:
    """A validated scene."""

    source: str
    seed: int
    material_doc: dict
    material_name: str
    intensity: np.ndarray
    warmup_s: float
    sensitivity: np.ndarray
    electrons_per_dn: float
    effects: tuple = ()
    faults: dict = field(default_factory=dict)
    rig: str | None = None
    material: object = field(default=None, compare=False)
    board: object = None
    #: a moving frame's sub-exposures are at most this far apart on any axis (deg; simulator.world.radiance_over)
    substep_deg: float = 0.25

    def effect(self, name):
        for e in self.effects:
            if e.name == name:
                return e
        return None


# Upper bounds of the scene's values, each far beyond any physical rig and far
# below where the rendering's products (intensity × sensitivity × exposure ×
# BRDF, all < 1e4 here) would overflow float64 to inf:
#: radiant intensity, W/sr: a 1 kW lamp is about 80 W/sr; 1e6 is ten thousand of them
MAX_INTENSITY = 1e6
#: DN per (W sr⁻¹ m⁻²) per second: the default is 3e5; 1e12 saturates a 16-bit
#: sensor in a nanosecond under a milliwatt per steradian
MAX_SENSITIVITY = 1e12
#: electrons per DN: real sensors have 0.1 to 100
MAX_ELECTRONS_PER_DN = 1e4
#: the lamp's warm-up time constant, s: a day (real lamps: minutes)
MAX_WARMUP_S = 86400.0
#: a moving frame's sub-step, deg: at least a micro-degree (a 0.5 deg blur is then 500,000 renders); at most 10 deg
MIN_SUBSTEP_DEG, MAX_SUBSTEP_DEG = 1e-6, 10.0
#: the run's seed: numpy's seed sequence takes any integer >= 0; 2**63 - 1
#: keeps it an int64 in every file that records it
MAX_SEED = 2**63 - 1


def _num(source, section, key, v, lo=0.0, lo_open=False, hi=math.inf):
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < lo or (lo_open and v == lo) \
            or v > hi:
        bound = f"> {lo:g}" if lo_open else f">= {lo:g}"
        if hi < math.inf:
            bound += f" and <= {hi:g}"
        raise InputError(source, f"expected a finite number {bound}, got {v!r}", field=f"[{section}].{key}")
    return float(v)


def _rgb(source, section, key, v, lo_open=True, hi=math.inf):
    vals = v if isinstance(v, list) else [v]
    if len(vals) not in (1, 3):
        raise InputError(source, f"expected a number or a list of three (R, G, B), got {v!r}", field=f"[{section}].{key}")
    return np.broadcast_to(np.array([_num(source, section, key, x, 0.0, lo_open, hi) for x in vals]), (3,)).copy()


def load_scene(source: str | Path | Mapping, name: str | None = None) -> Scene:
    """A scene from a TOML file or a mapping of the same structure."""
    base = Path(".")
    if isinstance(source, Mapping):
        doc, name = source, name or "<mapping>"
    else:
        name = str(source)
        base = Path(source).parent
        doc = read_toml(source, "scene")
    for sec in doc:
        if sec not in _SECTIONS:
            raise InputError(name, f"unknown table [{sec}]; a scene has: {', '.join('[' + s + ']' for s in _SECTIONS)}")
    for sec, keys in _SECTIONS.items():
        t = doc.get(sec, {})
        if not isinstance(t, Mapping):
            raise InputError(name, "must be a table", field=f"[{sec}]")
        if keys is not None:
            for k in t:
                if k not in keys:
                    raise InputError(name, f"unknown key; allowed: {', '.join(sorted(keys))}", field=f"[{sec}].{k}")
    sc, light, sensor = doc.get("scene", {}), doc.get("light", {}), doc.get("sensor", {})
    seed = sc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise InputError(name, f"expected an integer >= 0 (and <= 2**63 - 1), got {seed!r}", field="[scene].seed")
    rig = sc.get("rig")
    if rig is not None and not isinstance(rig, str):
        raise InputError(name, f"expected a rig name or path, got {rig!r}", field="[scene].rig")

    if "material" in doc:
        if "material" in sc:
            raise InputError(name, "give [scene].material or a [material] table, not both", field="[scene].material")
        mdoc, mname = {"material": dict(doc["material"])}, f"{name} [material]"
    elif "material" not in sc and "board" in doc:
        mdoc, mname = {"material": {"name": "board", "model": "lambert", "diffuse": 0.9}}, f"{name} [board]"
    elif "material" in sc:
        spec = sc["material"]
        if not isinstance(spec, str):
            raise InputError(name, f"expected a bundled material name or a path, got {spec!r}", field="[scene].material")
        cand = base / spec
        try:
            path = cand if cand.is_file() else resolve_material(spec)
        except InputError as e:
            raise InputError(name, e.message, field="[scene].material") from None
        mdoc, mname = read_material_file(path), str(path)
    else:
        raise InputError(name, "missing; name a material (bundled or a path) or add a [material] table", field="[scene].material")

    effects = []
    for ename, params in doc.get("effects", {}).items():
        if not isinstance(params, Mapping):
            raise InputError(name, "each effect is a table of its parameters (may be empty)", field=f"[effects.{ename}]")
        try:
            effects.append(make_effect(ename, dict(params)))
        except ValueError as e:
            raise InputError(name, str(e), field=f"[effects.{ename}]") from None
    effects.sort(key=lambda e: ORDER.index(e.name))

    # the material as it will be rendered: multiple scattering on when the effect asks
    render_doc = {"material": dict(mdoc["material"])}
    for e in effects:
        if hasattr(e, "adjust_material"):
            render_doc = e.adjust_material(render_doc)
    material = load_material(render_doc, name=mname)
    mat_name = str(mdoc["material"].get("name", Path(mname).stem))

    faults = dict(doc.get("faults", {}))
    for key, v in faults.items():
        want_str = key.endswith("_axis")
        want_int = key.endswith(("_at_move", "_at_capture"))
        ok = isinstance(v, str) if want_str else (isinstance(v, int) and not isinstance(v, bool) and v >= 1) if want_int \
            else (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v))
        if not ok:
            kind = "an axis name" if want_str else "an integer >= 1" if want_int else "a finite number"
            raise InputError(name, f"expected {kind}, got {v!r}", field=f"[faults].{key}")

    return Scene(
        source=name,
        faults=faults,
        seed=seed,
        material_doc=mdoc,
        material_name=mat_name,
        intensity=_rgb(name, "light", "intensity", light.get("intensity", 1.0), hi=MAX_INTENSITY),
        warmup_s=_num(name, "light", "warmup_s", light.get("warmup_s", 0.0), hi=MAX_WARMUP_S),
        sensitivity=_rgb(name, "sensor", "sensitivity", sensor.get("sensitivity", 3e5), hi=MAX_SENSITIVITY),
        electrons_per_dn=_num(name, "sensor", "electrons_per_dn", sensor.get("electrons_per_dn", 2.0), 0.0, True,
                              hi=MAX_ELECTRONS_PER_DN),
        effects=tuple(effects),
        rig=rig,
        material=material,
        board=board_from_table(name, doc["board"]) if "board" in doc else None,
        substep_deg=_num(name, "motion", "substep_deg", doc.get("motion", {}).get("substep_deg", 0.25),
                         MIN_SUBSTEP_DEG, hi=MAX_SUBSTEP_DEG),
    )
