"""Rig files: a rig's geometry, axes, camera and back end, validated.

::

    [rig]
    name = "gonio4"
    kinematics = "gonio4"          # or "sphere"
    backend = "sim"                # the entry point in group gonio.backends
    scene = "gonio4-scene.toml"    # simulated back ends: the default scene (relative to this file)

    [geometry]
    camera_distance_m = 1.0
    light_distance_m = 0.8
    min_separation_deg = 8.0       # the light arm cannot come nearer the camera than this
    sample_size_m = 0.05           # gonio4: side of the square sample
    # sphere_radius_m = 0.02       # sphere

    [camera]
    width = 320
    height = 240
    fx = 3000.0                    # focal length in pixels (fy, cx, cy optional)
    cfa = "RGGB"
    black_level = 256
    white_level = 4095
    exposure_range_s = [1e-5, 30.0]
    gain_range = [1.0, 16.0]

    [axes.yaw]                     # one table per axis
    role = "sample_yaw"            # sample_yaw | sample_tilt | sample_spin | light_arm
    min = -180.0
    ...

    [controller]                   # optional: the back end's own settings, which it validates
    port = "/dev/ttyUSB0"          # (e.g. a GRBL board's port and axis letters: drivers.grbl)
    max = 180.0
    max_speed = 30.0               # deg/s
    acceleration = 60.0            # deg/s²
    settle_s = 0.2
    home = 0.0

Bundled rigs are addressed as ``sim:NAME`` (``sim:gonio4``, ``sim:sphere``).
Every problem raises :class:`gonio.base.errors.InputError` naming the file and field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from gonio.base.errors import InputError
from gonio.base.files import sha256_file
from gonio.base.tomlfile import read_toml
from gonio.rigs.kinematics import AxisSpec, CameraModel, Gonio4, RigModel, Sphere

__all__ = ["RigFile", "Radiometry", "load_rig", "bundled_rigs", "resolve_rig"]


@dataclass(frozen=True)
class Radiometry:
    """What the planner assumes of light and sensor: DN = black +
    sensitivity_c · t · gain · L, L = f · light_intensity_c · cos θi / r²;
    noise from electrons_per_dn (at gain 1) and read_noise_e."""

    sensitivity: tuple = (3.0e5, 3.5e5, 2.5e5)
    light_intensity: tuple = (1.0, 1.0, 1.0)
    electrons_per_dn: float = 2.0
    read_noise_e: float = 3.0


ROLES = {
    "gonio4": ("sample_yaw", "sample_tilt", "sample_spin", "light_arm"),
    "sphere": ("light_arm",),
}
_RIG_KEYS = {"name", "kinematics", "backend", "scene", "description"}
_GEOM_KEYS = {
    "gonio4": {"camera_distance_m", "light_distance_m", "min_separation_deg", "sample_size_m"},
    "sphere": {"camera_distance_m", "light_distance_m", "min_separation_deg", "sphere_radius_m"},
}
_CAM_KEYS = {"width", "height", "fx", "fy", "cx", "cy", "cfa", "black_level", "white_level", "shutter_speeds_s",
             "exposure_range_s", "gain_range", "readout_s", "overlapped_readout"}
_RAD_KEYS = {"sensitivity", "light_intensity", "electrons_per_dn", "read_noise_e"}
_AXIS_KEYS = {"role", "min", "max", "max_speed", "acceleration", "settle_s", "home"}


@dataclass(frozen=True)
class RigFile:
    """A validated rig file."""

    source: str
    name: str
    backend: str
    model: RigModel
    camera: CameraModel
    cfa: str
    black_level: float
    white_level: int
    exposure_range: tuple[float, float]
    gain_range: tuple[float, float]
    scene: Path | None
    readout_s: float = 0.05
    radiometry: Radiometry = Radiometry()
    #: the camera exposes the next frame while it reads out the last (interline CCDs, global-shutter CMOS):
    #: frames then come every max(exposure, read-out), not exposure + read-out (:meth:`frame_period`)
    overlapped_readout: bool = False
    description: str = ""
    #: the back end's own table (a controller's port, axis letters, …), validated by the back end
    controller: dict = field(default_factory=dict)
    #: a camera with discrete shutter speeds (a DSLR): the exposures it can take; None: any in range
    shutter_speeds: tuple | None = None
    #: the rig as the user named it (``sim:NAME`` or the path as given), and the
    #: sha256 of the file read: plans and run manifests record both
    spec: str = ""
    sha256: str = ""

    def readout_seen(self, exposure_s: float) -> float:
        """The read-out time a frame of ``exposure_s`` adds between it and the next frame: all of it, or with an
        overlapped read-out only what the next exposure does not hide, max(0, read-out − exposure)."""
        return max(0.0, self.readout_s - exposure_s) if self.overlapped_readout else self.readout_s


# A camera's size: the largest sensors made (medium format, 150 MP, 14,204 ×
# 10,652; pixel-shift composites ~400 MP) fit well inside, with a side four
# times the longest; a frame beyond it (the simulator renders it and the
# reduction holds a few float64 copies of it) would not fit in memory: a rig
# file asking for more is a typo, refused before anything is allocated.
MAX_SENSOR_SIDE = 65_535
# No gonioreflectometer is larger than a room: lengths (distances, the sample's size) up to 100 m, which keeps
# every product of the ray geometry finite (a sphere radius of 1e200 m overflowed its ray intersection).
MAX_LENGTH_M = 100.0
# Focal lengths in pixels: one pixel is a field of view of over 90° either side of the axis, beyond any lens
# the pinhole model describes; 1e8 is a telescope's. Outside them the rays' arithmetic leaves float64.
MIN_FOCAL_PX, MAX_FOCAL_PX = 1.0, 1e8
MAX_SENSOR_PIXELS = 500_000_000


def bundled_rigs() -> dict[str, Path]:
    """The rigs shipped with gonio, by name (address them as sim:NAME)."""
    root = resources.files("gonio") / "data" / "rigs"
    return {p.name[:-5]: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml") and "scene" not in p.name}


def resolve_rig(spec: str | Path) -> Path:
    """A rig file's path from ``sim:NAME`` or a path."""
    s = str(spec)
    if s.startswith("sim:"):
        rigs = bundled_rigs()
        if s[4:] not in rigs:
            raise InputError(s, f"no bundled rig {s[4:]!r}; bundled rigs: {', '.join('sim:' + n for n in sorted(rigs))}")
        return rigs[s[4:]]
    p = Path(s)
    if not p.is_file():
        raise InputError(s, "no such rig file; give a path or sim:NAME (sim:gonio4, sim:sphere)")
    return p


class _T:
    """Typed reads from one table of a rig file."""

    def __init__(self, table, source, section, allowed):
        if not isinstance(table, Mapping):
            raise InputError(source, "must be a table", field=f"[{section}]")
        for k in table:
            if k not in allowed:
                raise InputError(source, f"unknown key; allowed: {', '.join(sorted(allowed))}", field=f"[{section}].{k}")
        self.t, self.source, self.section = table, source, section

    def field(self, key):
        return f"[{self.section}].{key}"

    def num(self, key, default=None, lo=None, lo_open=False, integer=False, hi=None):
        if key not in self.t:
            if default is None:
                raise InputError(self.source, "missing", field=self.field(key))
            return default
        v = self.t[key]
        ok = not isinstance(v, bool) and isinstance(v, int if integer else int | float) and math.isfinite(v)
        if ok and lo is not None:
            ok = v > lo if lo_open else v >= lo
        if ok and hi is not None:
            ok = v <= hi
        if not ok:
            kind = "an integer" if integer else "a finite number"
            bound = "" if lo is None else (f" > {lo:g}" if lo_open else f" >= {lo:g}")
            if hi is not None:
                bound += f"{' and' if bound else ''} <= {hi:,}"
            raise InputError(self.source, f"expected {kind}{bound}, got {v!r}", field=self.field(key))
        return int(v) if integer else float(v)

    def string(self, key, choices=None, default=None):
        if key not in self.t:
            if default is None:
                raise InputError(self.source, "missing" + (f"; expected one of: {', '.join(choices)}" if choices else ""), field=self.field(key))
            return default
        v = self.t[key]
        if not isinstance(v, str) or (choices and v not in choices):
            want = f"one of: {', '.join(choices)}" if choices else "a string"
            raise InputError(self.source, f"expected {want}, got {v!r}", field=self.field(key))
        return v

    def flag(self, key, default: bool) -> bool:
        v = self.t.get(key, default)
        if not isinstance(v, bool):
            raise InputError(self.source, f"expected true or false, got {v!r}", field=self.field(key))
        return v

    def pair(self, key, default):
        v = self.t.get(key, list(default))
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
                and 0 < v[0] <= v[1]):
            raise InputError(self.source, f"expected [min, max] with 0 < min <= max, got {v!r}", field=self.field(key))
        return float(v[0]), float(v[1])


def load_rig(spec: str | Path) -> RigFile:
    """Read and validate a rig file (a path, or ``sim:NAME`` for a bundled rig)."""
    path = resolve_rig(spec)
    src = str(spec) if str(spec).startswith("sim:") else str(path)
    doc = read_toml(path, "rig", name=src)
    for sec in doc:
        if sec not in ("rig", "geometry", "camera", "axes", "radiometry", "controller"):
            raise InputError(src, f"unknown table [{sec}]; a rig file has [rig], [geometry], [camera], [radiometry], "
                             "[axes.NAME], [controller]")
    controller = doc.get("controller", {})
    if not isinstance(controller, Mapping):
        raise InputError(src, "must be a table (the back end's own settings: port, axis letters, …)",
                         field="[controller]")
    rad = _T(doc.get("radiometry", {}), src, "radiometry", _RAD_KEYS)

    def rgb(key, default):
        v = rad.t.get(key, list(default))
        vals = v if isinstance(v, list) else [v]
        if len(vals) not in (1, 3) or not all(isinstance(x, int | float) and not isinstance(x, bool)
                                               and math.isfinite(x) and x > 0 for x in vals):
            raise InputError(src, f"expected a number > 0 or three (R, G, B), got {v!r}", field=f"[radiometry].{key}")
        return tuple(float(x) for x in (vals * 3 if len(vals) == 1 else vals))

    radiometry = Radiometry(rgb("sensitivity", Radiometry.sensitivity), rgb("light_intensity", Radiometry.light_intensity),
                            rad.num("electrons_per_dn", default=2.0, lo=0.0, lo_open=True),
                            rad.num("read_noise_e", default=3.0, lo=0.0))
    rig = _T(doc.get("rig", {}), src, "rig", _RIG_KEYS)
    kind = rig.string("kinematics", choices=sorted(ROLES))
    name = rig.string("name", default=path.stem)
    backend = rig.string("backend", default="sim")
    scene = rig.t.get("scene")
    if scene is not None and not isinstance(scene, str):
        raise InputError(src, f"expected a scene file path, got {scene!r}", field="[rig].scene")
    geo = _T(doc.get("geometry", {}), src, "geometry", _GEOM_KEYS[kind])
    dc = geo.num("camera_distance_m", lo=0.0, lo_open=True, hi=MAX_LENGTH_M)
    dl = geo.num("light_distance_m", lo=0.0, lo_open=True, hi=MAX_LENGTH_M)
    sep = geo.num("min_separation_deg", default=0.0, lo=0.0)
    cam = _T(doc.get("camera", {}), src, "camera", _CAM_KEYS)
    w = cam.num("width", lo=2, integer=True, hi=MAX_SENSOR_SIDE)
    h = cam.num("height", lo=2, integer=True, hi=MAX_SENSOR_SIDE)
    if w * h > MAX_SENSOR_PIXELS:
        raise InputError(src, f"width × height = {w * h:,} pixels, more than {MAX_SENSOR_PIXELS:,} (no camera has as "
                         "many; a frame of them would not fit in memory)", field="[camera].width")
    fx = cam.num("fx", lo=MIN_FOCAL_PX, hi=MAX_FOCAL_PX)
    camera = CameraModel.looking_at_origin(
        w, h, fx, cam.num("fy", default=fx, lo=MIN_FOCAL_PX, hi=MAX_FOCAL_PX),
        cam.num("cx", default=(w - 1) / 2, lo=-10.0 * w, hi=11.0 * w),
        cam.num("cy", default=(h - 1) / 2, lo=-10.0 * h, hi=11.0 * h), distance=dc,
    )
    cfa = cam.string("cfa", choices=["BGGR", "GBRG", "GRBG", "RGGB"], default="RGGB")
    white = cam.num("white_level", default=4095, lo=1, integer=True)
    black = cam.num("black_level", default=0.0, lo=0.0)
    if black >= white or white > 65535:
        raise InputError(src, f"need black_level < white_level <= 65535, got {black:g} and {white}", field="[camera].white_level")

    speeds = cam.t.get("shutter_speeds_s")
    if speeds is not None:
        lo_e, hi_e = cam.pair("exposure_range_s", (1e-5, 30.0))
        if not (isinstance(speeds, list) and speeds and all(
                isinstance(x, int | float) and not isinstance(x, bool) and lo_e <= x <= hi_e for x in speeds)):
            raise InputError(src, f"expected a list of exposures (s) within the exposure range [{lo_e:g}, {hi_e:g}], "
                             f"got {speeds!r}", field="[camera].shutter_speeds_s")
        speeds = tuple(sorted(float(x) for x in speeds))

    axes_doc = doc.get("axes", {})
    if not isinstance(axes_doc, Mapping) or not axes_doc:
        raise InputError(src, "missing; a rig needs one [axes.NAME] table per axis", field="[axes]")
    axes = {}
    for an, at in axes_doc.items():
        t = _T(at, src, f"axes.{an}", _AXIS_KEYS)
        role = t.string("role", choices=ROLES[kind])
        lo_, hi_ = t.num("min"), t.num("max")
        if lo_ > hi_:
            raise InputError(src, f"min {lo_:g} > max {hi_:g}", field=f"[axes.{an}].min")
        home = t.num("home", default=0.0)
        if not lo_ <= home <= hi_:
            raise InputError(src, f"home {home:g} outside [min, max] = [{lo_:g}, {hi_:g}]", field=f"[axes.{an}].home")
        axes[an] = AxisSpec(an, role, lo_, hi_, t.num("max_speed", lo=0.0, lo_open=True),
                            t.num("acceleration", lo=0.0, lo_open=True), t.num("settle_s", default=0.0, lo=0.0), home)
    roles = [a.role for a in axes.values()]
    for r in ROLES[kind]:
        if roles.count(r) != 1:
            raise InputError(src, f"a {kind} rig needs exactly one axis with role {r!r}, found {roles.count(r)}", field="[axes]")
    if kind == "gonio4":
        model = Gonio4(name, axes, dc, dl, sep, sample_size=geo.num("sample_size_m", lo=0.0, lo_open=True,
                                                                     hi=MAX_LENGTH_M))
    else:
        radius = geo.num("sphere_radius_m", lo=0.0, lo_open=True, hi=MAX_LENGTH_M)
        if radius >= min(dc, dl):
            raise InputError(src, f"a sphere of radius {radius:g} m holds its camera or its light (at {dc:g} and "
                             f"{dl:g} m from its centre)", field="[geometry].sphere_radius_m")
        model = Sphere(name, axes, dc, dl, sep, radius=radius)
    try:
        model.check_pose(model.home_pose())
    except Exception as e:
        raise InputError(src, f"the home pose is not a valid measuring pose: {e}", field="[axes]") from None
    return RigFile(
        source=src, name=name, backend=backend, model=model, camera=camera, cfa=cfa, black_level=black,
        white_level=white, exposure_range=cam.pair("exposure_range_s", (1e-5, 30.0)),
        gain_range=cam.pair("gain_range", (1.0, 16.0)), scene=(path.parent / scene) if scene else None,
        readout_s=cam.num("readout_s", default=0.05, lo=0.0), radiometry=radiometry,
        overlapped_readout=cam.flag("overlapped_readout", False),
        description=str(rig.t.get("description", "")), controller=dict(controller), shutter_speeds=speeds,
        spec=str(spec), sha256=sha256_file(path),
    )
