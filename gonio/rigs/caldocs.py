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
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from gonio import __version__
from gonio.base.errors import InputError
from gonio.base.files import sha256_file

__all__ = ["CAL_FORMAT", "CAL_VERSION", "CAL_KINDS", "Calibration", "CalibrationSet", "StageGeometry",
           "camera_from", "document_head", "load_calibrations", "read_calibration", "read_calibration_doc",
           "read_pose"]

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
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(name, "no such calibration file") from None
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
    return doc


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
