"""Calibration documents: a rig's measured truth, and the reader of every kind.

A calibration file is JSON::

    {"format": "gonio-calibration", "version": 1, "kind": "radiometric" | "camera" | "pose",
     "rig": NAME, "rig_source": SPEC, "date": ISO 8601, "gonio_version": …, …the kind's own fields}

The calibration procedures (:mod:`gonio.calibration`) write them, the
acquisition engine records them in a run's manifest (file and sha256), and the
reducer applies them: the radiometric kind's K per channel
(:class:`Calibration`), the camera kind's intrinsics (:func:`camera_from`),
the pose kind's stage geometry (:class:`StageGeometry`, :func:`read_pose`).
Every problem raises :class:`gonio.base.errors.InputError` naming the file and field.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from gonio import __version__
from gonio.base.errors import InputError
from gonio.base.files import sha256_file

__all__ = ["CAL_FORMAT", "CAL_KINDS", "CAL_VERSION", "Calibration", "CalibrationSet", "StageGeometry",
           "camera_from", "document_head", "load_calibrations", "read_calibration", "read_calibration_doc",
           "read_pose", "validate_calibration_doc"]

CAL_FORMAT = "gonio-calibration"
CAL_VERSION = 1
CAL_KINDS = ("radiometric", "camera", "pose")


def document_head(rig, kind: str) -> dict:
    """The fields every calibration document begins with, for ``rig`` (a RigFile)."""
    return {"format": CAL_FORMAT, "version": CAL_VERSION, "kind": kind, "rig": rig.name, "rig_source": rig.source,
            "date": datetime.now(UTC).isoformat(timespec="seconds"), "gonio_version": __version__}


def read_calibration_doc(path, kind: str | None = None) -> dict:
    """A calibration file's document, its format, version and kind checked
    (``kind`` None: any of :data:`CAL_KINDS`; files without a kind are
    radiometric, as the first version wrote them)."""
    name = str(path)
    if Path(path).is_dir():  # IsADirectoryError from read_text otherwise (issue 30)
        raise InputError(name, "is a folder; give the calibration file itself (a .json that gonio calibrate wrote)")
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(name, "no such calibration file") from None
    except OSError as e:  # unreadable: a permission, a device, a broken disk
        raise InputError(name, f"cannot be read ({e.strerror or e})") from None
    except ValueError as e:
        raise InputError(name, f"not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != CAL_FORMAT:
        raise InputError(name, f"not a gonio calibration file (format should be {CAL_FORMAT!r})", field="format")
    if doc.get("version") != CAL_VERSION:
        raise InputError(name, f"version {doc.get('version')!r}; this gonio reads {CAL_VERSION}", field="version")
    doc.setdefault("kind", "radiometric")
    if doc["kind"] not in CAL_KINDS:
        raise InputError(name, f"unknown calibration kind {doc['kind']!r}; gonio reads {', '.join(CAL_KINDS)}",
                         field="kind")
    if kind is not None and doc["kind"] != kind:
        raise InputError(name, f"a {doc['kind']} calibration where a {kind} one is needed (gonio calibrate {kind} "
                         "writes one)", field="kind")
    validate_calibration_doc(name, doc)
    return doc


# ------------------------------------------------------------------ validation
# Every field a reader or ``gonio calibrate show`` uses is checked here, once,
# as rig and material files are: a wrong type, a missing field, a number that
# is not finite where a value is applied (json.loads reads NaN and Infinity),
# or one out of its physical range is one InputError naming the file and the
# field, never a KeyError or a table silently made of zeros. A standard error
# may be inf (a geometric estimate that is not observable, written so) but
# not negative; the values that reduce a run must be finite.

_MISSING = object()


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


class _Check:
    """Field checks for one document (``name``: its file)."""

    def __init__(self, name: str, kind: str):
        self.name, self.kind = name, kind

    def fail(self, where: str, what: str):
        fix = "radiometric (or white-reference)" if self.kind == "radiometric" else self.kind
        raise InputError(self.name, f"{what} (the file was edited or damaged: make it again with gonio calibrate "
                         f"{fix})", field=where)

    def get(self, d: dict, key: str, where: str, required: bool):
        v = d.get(key, _MISSING) if isinstance(d, dict) else _MISSING
        if v is _MISSING and required:
            self.fail(where, "missing")
        return v

    def number(self, v, where: str, *, low=None, low_open=False, high=None, finite=True, integer=False):
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.fail(where, f"expected a number, got {_short(v)}")
        if integer and not isinstance(v, int):
            self.fail(where, f"expected a whole number, got {_short(v)}")
        try:
            bad = math.isnan(v) or (finite and math.isinf(v))
        except OverflowError:  # an integer too large for a float (JSON allows any digits)
            bad = True
        if bad:
            self.fail(where, f"expected a finite number, got {_short(v)}")
        if low is not None and (v <= low if low_open else v < low):
            self.fail(where, f"expected a number {'>' if low_open else '≥'} {low:g}, got {_short(v)}")
        if high is not None and v > high:
            self.fail(where, f"expected a number ≤ {high:g}, got {_short(v)}")
        return v

    def field(self, d: dict, key: str, where: str, required: bool = True, none: bool = False, **kw):
        """A number field (``none``: null allowed); returns it, or None when absent."""
        v = self.get(d, key, where, required)
        if v is _MISSING or (none and v is None):
            return None
        return self.number(v, where, **kw)

    def vector(self, d: dict, key: str, where: str, n: int | None, required: bool = True, **kw):
        v = self.get(d, key, where, required)
        if v is _MISSING:
            return None
        if not isinstance(v, list) or (n is not None and len(v) != n) or (n is None and not v):
            self.fail(where, f"expected a list of {n if n is not None else 'one or more'} numbers, got {_short(v)}")
        for i, x in enumerate(v):
            self.number(x, f"{where}[{i}]", **kw)
        return v

    def table(self, d: dict, key: str, where: str, required: bool = True, none: bool = False):
        v = self.get(d, key, where, required)
        if v is _MISSING or (none and v is None):
            return None
        if not isinstance(v, dict):
            self.fail(where, f"expected a table of fields, got {_short(v)}")
        return v

    def numbers(self, d: dict, key: str, where: str, required: bool = True, **kw):
        """A table of names to numbers."""
        v = self.table(d, key, where, required)
        for k, x in (v or {}).items():
            self.number(x, f"{where}.{k}", **kw)
        return v

    def text(self, d: dict, key: str, where: str, required: bool = False, none: bool = True):
        v = self.get(d, key, where, required)
        if v is _MISSING or (none and v is None):
            return None
        if not isinstance(v, str):
            self.fail(where, f"expected text, got {_short(v)}")
        return v

    def items(self, d: dict, key: str, where: str, required: bool = False, kind=dict, none: bool = True):
        """A list of ``kind`` (dict: tables; str: names)."""
        v = self.get(d, key, where, required)
        if v is _MISSING or (none and v is None):
            return []
        if not isinstance(v, list) or not all(isinstance(x, kind) for x in v):
            self.fail(where, f"expected a list of {'tables' if kind is dict else 'names'}, got {_short(v)}")
        return v


def validate_calibration_doc(name: str, doc: dict) -> None:
    """Check a calibration document's fields for its kind (see the comment above); InputError naming the field."""
    c = _Check(name, doc["kind"])
    for key in ("rig", "rig_source", "date", "gonio_version", "scene"):
        c.text(doc, key, key)
    {"radiometric": _check_radiometric, "camera": _check_camera, "pose": _check_pose}[doc["kind"]](c, doc)


#: K's range (DN/s per unit f·cosθi/r²): the reduction divides signals of up to ~1e9 DN/s by K and their variances
#: by K², so a K below 1e-100 (the fuzzer's 1e-308) overflows to inf there; real rigs' K lie within 1e-6 … 1e9.
#: Either bound is 94 orders of magnitude past any rig's, so only damage or a typo meets it.
K_RANGE = (1e-100, 1e100)


def _check_radiometric(c: _Check, doc: dict) -> None:
    for i, k in enumerate(c.vector(doc, "k_rgb", "k_rgb", 3, low=0, low_open=True)):
        if not K_RANGE[0] <= k <= K_RANGE[1]:
            c.fail(f"k_rgb[{i}]", f"expected K within {K_RANGE[0]:g} … {K_RANGE[1]:g} (a rig's K lies within 1e-6 … "
                   f"1e9), got {_short(k)}")
    c.vector(doc, "k_stderr", "k_stderr", 3, required=False, low=0, high=K_RANGE[1])
    c.field(doc, "reference_albedo", "reference_albedo", required=False, none=True, low=0, low_open=True, high=1)
    c.field(doc, "reference_exposure_s", "reference_exposure_s", required=False, none=True, low=0, low_open=True)
    d = c.table(doc, "dark", "dark", required=False, none=True)
    if d is not None:
        exposures = c.vector(d, "exposures_s", "dark.exposures_s", None, low=0, low_open=True)
        pattern = c.text(d, "pattern", "dark.pattern", required=True, none=False)
        if len(pattern) != 4 or set(pattern) - set("RGB"):
            c.fail("dark.pattern", f"expected a CFA pattern of four of R, G, B (e.g. 'RGGB'), got {_short(pattern)}")
        black = c.get(d, "black_per_site", "dark.black_per_site", True)
        if not isinstance(black, list) or len(black) != len(exposures):
            c.fail("dark.black_per_site", f"expected one list per exposure ({len(exposures)}), got {_short(black)}")
        for i, row in enumerate(black):
            if not isinstance(row, list) or len(row) != 4:
                c.fail(f"dark.black_per_site[{i}]", f"expected four numbers (one per CFA site), got {_short(row)}")
            for j, x in enumerate(row):
                c.number(x, f"dark.black_per_site[{i}][{j}]", low=0)
        c.field(d, "read_noise_dn", "dark.read_noise_dn", none=True, low=0)
        c.field(d, "dark_current_dn_per_s", "dark.dark_current_dn_per_s")
        c.field(d, "dark_current_stderr_dn_per_s", "dark.dark_current_stderr_dn_per_s", required=False, none=True,
                low=0)
    w = c.table(doc, "warmup", "warmup", required=False, none=True)
    if w is not None:
        c.field(w, "waited_s", "warmup.waited_s", low=0)
        c.field(w, "frames", "warmup.frames", low=0, integer=True)
        c.field(w, "drift", "warmup.drift")
        c.field(w, "residual_per_minute", "warmup.residual_per_minute")
    lin = c.table(doc, "linearity", "linearity", required=False, none=True)
    if lin is not None:
        c.vector(lin, "max_deviation", "linearity.max_deviation", 3, low=0)
        c.field(lin, "tolerance", "linearity.tolerance", required=False, none=True, low=0, low_open=True)
    for i, s in enumerate(c.items(doc, "saturation", "saturation")):
        c.field(s, "gain", f"saturation[{i}].gain", low=0, low_open=True)
        c.field(s, "level_dn", f"saturation[{i}].level_dn", low=0)
        if not isinstance(c.get(s, "clips_below_white_level", f"saturation[{i}].clips_below_white_level", True),
                          bool):
            c.fail(f"saturation[{i}].clips_below_white_level", "expected true or false")
    for i, e in enumerate(c.items(doc, "inputs", "inputs", kind=object)):
        if isinstance(e, dict):
            c.text(e, "file", f"inputs[{i}].file", none=False)
            c.text(e, "scene", f"inputs[{i}].scene")
            for j, t in enumerate(c.items(e, "exposures_s", f"inputs[{i}].exposures_s", kind=object)):
                c.number(t, f"inputs[{i}].exposures_s[{j}]", low=0, low_open=True)


_CAMERA = ("fx", "fy", "cx", "cy", "k1", "k2")


def _check_camera(c: _Check, doc: dict) -> None:
    cam = c.table(doc, "camera", "camera")
    for k in ("width", "height"):
        c.field(cam, k, f"camera.{k}", low=1, integer=True)
    for k in _CAMERA:
        c.field(cam, k, f"camera.{k}", **({"low": 0, "low_open": True} if k in ("fx", "fy") else {}))
    std = c.table(doc, "std", "std")
    for k in _CAMERA:  # inf: not observable (held); the focal length's is applied, so finite
        c.field(std, k, f"std.{k}", low=0, finite=k == "fx")
    c.numbers(doc, "nominal", "nominal", required=False)
    c.numbers(doc, "estimate", "estimate", required=False)
    c.field(doc, "rms_px", "rms_px", low=0)
    c.field(doc, "significance_sigma", "significance_sigma", required=False, low=0, low_open=True)
    c.items(doc, "images", "images", required=True, kind=object, none=False)
    for i, r in enumerate(c.items(doc, "rejected", "rejected", required=True, none=False)):
        c.text(r, "file", f"rejected[{i}].file", required=True, none=False)
        c.text(r, "reason", f"rejected[{i}].reason", required=True, none=False)
    c.items(doc, "held_nominal", "held_nominal", kind=str)
    c.items(doc, "kept_nominal", "kept_nominal", kind=str)
    model = c.text(doc, "model", "model")
    if model not in (None, "full", "narrow"):
        c.fail("model", f"expected 'full' or 'narrow', got {_short(model)}")
    if model == "narrow":
        c.field(doc, "distance_m", "distance_m", low=0, low_open=True)
        c.field(doc, "distance_tolerance_m", "distance_tolerance_m", low=0)


def _check_pose(c: _Check, doc: dict) -> None:
    c.numbers(doc, "zero_deg", "zero_deg")
    c.vector(doc, "tilt_xy_deg", "tilt_xy_deg", 2)
    c.vector(doc, "offset_m", "offset_m", 3)
    c.vector(doc, "light_offset_m", "light_offset_m", 3, required=False)
    std = c.table(doc, "std", "std")
    for k, x in std.items():  # inf: not observable; nan: a singular fit's (unknown, treated so when it was made)
        if isinstance(x, bool) or not isinstance(x, int | float) or x < 0:
            c.fail(f"std.{k}", f"expected a standard error ≥ 0, got {_short(x)}")
    est = c.table(doc, "estimate", "estimate", required=False) or {}
    for k, x in est.items():
        if isinstance(x, bool) or not isinstance(x, int | float):
            c.fail(f"estimate.{k}", f"expected a number, got {_short(x)}")
    c.field(doc, "rms_px", "rms_px", required=False, low=0)
    c.field(doc, "significance_sigma", "significance_sigma", required=False, low=0, low_open=True)
    c.field(doc, "silhouette_points", "silhouette_points", required=False, low=0, integer=True)
    c.field(doc, "silhouette_outliers", "silhouette_outliers", required=False, low=0, integer=True)
    c.items(doc, "images", "images", kind=object)
    c.items(doc, "kept_nominal", "kept_nominal", kind=str)
    c.items(doc, "not_observable", "not_observable", kind=str)
    c.text(doc, "notes", "notes")
    light = c.table(doc, "light", "light", required=False, none=True)
    if light is not None:
        c.field(light, "spots", "light.spots", low=0, integer=True)
        c.field(light, "rms_px", "light.rms_px", low=0)


# ----------------------------------------------------------------- radiometric
@dataclass(frozen=True)
class Calibration:
    """A radiometric calibration: K per channel (DN/s at unit gain per unit of
    f · cos θi / r², i.e. sensitivity × radiant intensity) with its standard error."""

    k_rgb: tuple
    k_stderr: tuple = (0.0, 0.0, 0.0)
    rig: str = ""
    albedo: float | None = None
    source: str = ""
    date: str = ""
    inputs: list = field(default_factory=list)


def read_calibration(path, doc: dict | None = None) -> Calibration:
    """A radiometric calibration (``doc``: its document, if already read)."""
    name = str(path)
    doc = read_calibration_doc(path, "radiometric") if doc is None else doc
    k = doc.get("k_rgb")
    if not (isinstance(k, list) and len(k) == 3 and all(isinstance(x, int | float) and x > 0 for x in k)):
        raise InputError(name, f"expected three numbers > 0, got {k!r}", field="k_rgb")
    return Calibration(tuple(float(x) for x in k), tuple(float(x) for x in doc.get("k_stderr", [0, 0, 0])),
                       str(doc.get("rig", "")), doc.get("reference_albedo"), name, str(doc.get("date", "")),
                       list(doc.get("inputs", [])))


# ---------------------------------------------------------------------- camera
def camera_from(rig, camera_file, doc: dict | None = None):
    """The rig's camera with the intrinsics of a camera calibration file (or
    nominal), its record for the manifest, and the focal length's relative
    uncertainty (0 for nominal: unknown, not zero — the caller says so)."""
    if camera_file is None:
        return rig.camera, None, 0.0
    name = str(camera_file)
    doc = read_calibration_doc(camera_file, "camera") if doc is None else doc
    c = doc["camera"]
    if (c["width"], c["height"]) != (rig.camera.width, rig.camera.height):
        raise InputError(name, f"a calibration of a {c['width']}×{c['height']} camera; the rig's is "
                         f"{rig.camera.width}×{rig.camera.height}", field="camera")
    rel_f = float(doc["std"]["fx"]) / float(c["fx"])
    return replace(rig.camera, fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"], k1=c["k1"], k2=c["k2"]), \
        {"file": name, "sha256": sha256_file(camera_file)}, rel_f


# ------------------------------------------------------------------------ pose
@dataclass(frozen=True)
class StageGeometry:
    """The calibrated geometry of a gonio4-type stage: each sample axis's zero
    offset (deg; the true angle is the read-back plus it), the sample's
    misalignment as a small world-frame rotation about x and y (deg; a
    rotation about z is the yaw zero), and the sample centre's offset (m,
    world). The same model as the simulator's hidden misalignments."""

    zero_deg: dict
    tilt_xy_deg: tuple = (0.0, 0.0)
    offset_m: tuple = (0.0, 0.0, 0.0)
    #: the lamp's displacement on its arm (radial, along, up), m; its zero is zero_deg[arm]
    light_offset_m: tuple = (0.0, 0.0, 0.0)

    def misalignment(self) -> np.ndarray:
        import cv2

        r = np.radians([self.tilt_xy_deg[0], self.tilt_xy_deg[1], 0.0])
        return cv2.Rodrigues(r)[0]

    def true_pose(self, pose: dict) -> dict:
        return {k: v + self.zero_deg.get(k, 0.0) for k, v in pose.items()}

    def rotation(self, model, pose: dict) -> np.ndarray | None:
        """Sample local → world at a read-back ``pose`` (None for a rig
        without a sample stage, whose sample does not turn)."""
        if not hasattr(model, "sample_rotation"):
            return None
        return self.misalignment() @ model.sample_rotation(self.true_pose(pose))


def read_pose(path, doc: dict | None = None) -> StageGeometry:
    """A pose calibration's stage geometry (``doc``: its document, if already read)."""
    name = str(path)
    doc = read_calibration_doc(path, "pose") if doc is None else doc
    try:
        return StageGeometry({str(k): float(v) for k, v in doc["zero_deg"].items()},
                             tuple(float(v) for v in doc["tilt_xy_deg"]), tuple(float(v) for v in doc["offset_m"]),
                             tuple(float(v) for v in doc.get("light_offset_m", (0.0, 0.0, 0.0))))
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(name, f"a pose calibration without a valid {e} entry") from None


# ------------------------------------------------------------------------- set
@dataclass
class CalibrationSet:
    """The calibrations a reduction uses, by kind, and their records (file,
    sha256, kind, date) for the run manifest and the table's metadata."""

    radiometric: object = None
    camera: object = None
    stage: object = None
    records: list = None


def load_calibrations(paths, rig) -> CalibrationSet:
    """Read calibration files of any kind (one of each at most) for ``rig`` (a RigFile)."""
    out = CalibrationSet(records=[])
    for p in paths:
        doc = read_calibration_doc(p)
        kind = doc["kind"]
        if getattr(out, "stage" if kind == "pose" else kind) is not None:
            raise InputError(str(p), f"a second {kind} calibration; give one of each kind")
        if doc.get("rig") not in (None, "", rig.name):
            raise InputError(str(p), f"a calibration of rig {doc.get('rig')!r}, not {rig.name!r}", field="rig")
        if kind == "radiometric":
            out.radiometric = read_calibration(p, doc)
        elif kind == "camera":
            out.camera = camera_from(rig, p, doc)[0]
        else:
            out.stage = read_pose(p, doc)
        out.records.append({"file": str(p), "sha256": sha256_file(p), "kind": kind, "date": doc.get("date")})
    return out
