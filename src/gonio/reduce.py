"""The reducer: raw brackets of a run to a binned BRDF table with uncertainties.

Per frame (shared/reference/raw-and-hdr.md): decode through rawpy
(:func:`drivers.raw.read_raw`, the same path for simulated DNGs and a real
camera's raw files), subtract the black level of each CFA site, mask pixels at
or above the white level, divide by exposure and gain: a rate in DN/s at unit
gain, each CFA site a sample of its own channel (no demosaicing).

Per bracket: the inverse-variance weighted mean of the unsaturated exposures,
with the variance of each from the noise model — shot noise of the signal in
electrons plus read noise, var(DN) = DN/k + (σr/k)², k = electrons per DN at
that gain — evaluated at a first estimate (the longest unsaturated exposure's)
so that weights do not follow each frame's own noise. A pixel saturated in
every exposure is marked invalid, never NaN. Never OpenCV's MergeDebevec: its
weights span the container's range and reward saturated 12-bit data.

Radiance to BRDF: the rate is K_c · f · cos θi / r², K_c = sensitivity × the
light's radiant intensity per channel, which a white-reference measurement
calibrates (a Lambertian target of albedo ρ: K_c = rate · π r² / (ρ cos θi)).
So f = rate · r² / (K_c cos θi), with cos θi and r from the rig's forward
kinematics at the read-back pose, per pixel.

Binning: (θh, θd, φd) of each pixel's (wi, wo) into the table with equal
weights (the bin mean is then the plain mean of its pixels' values) and each
sample's propagated variance, so the standard error is the measurement's.
Tables of parts merge exactly (gonio.table), so a run can be reduced in chunks.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from scipy import ndimage

from drivers.frame import Frame
from drivers.raw import read_raw
from gonio import __version__
from gonio.errors import InputError
from gonio.files import sha256_file
from gonio.geometry import to_half_diff
from gonio.rigfile import RigFile
from gonio.table import MERL_SHAPE, BRDFTable, above_horizon, bin_index

__all__ = [
    "NoiseModel",
    "Calibration",
    "read_calibration",
    "write_calibration",
    "linearize",
    "merge_bracket",
    "pose_samples",
    "reduce_run",
    "white_reference",
]

CAL_FORMAT = "gonio-calibration"
CAL_VERSION = 1


@dataclass(frozen=True)
class NoiseModel:
    """Sensor noise: ``electrons_per_dn`` at gain 1 and read noise in electrons."""

    electrons_per_dn: float = 2.0
    read_noise_e: float = 3.0

    def var_dn(self, signal_dn, gain):
        k = self.electrons_per_dn / gain
        return np.maximum(signal_dn, 0.0) / k + (self.read_noise_e / k) ** 2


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


def write_calibration(cal: Calibration, path) -> None:
    doc = {"format": CAL_FORMAT, "version": CAL_VERSION, "kind": "radiometric", "rig": cal.rig,
           "date": cal.date or datetime.now(UTC).isoformat(timespec="seconds"), "gonio_version": __version__,
           "k_rgb": list(cal.k_rgb), "k_stderr": list(cal.k_stderr), "reference_albedo": cal.albedo,
           "inputs": cal.inputs}
    Path(path).write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")


CAL_KINDS = ("radiometric", "camera", "pose")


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


# ----------------------------------------------------------------- per frame
def linearize(frame: Frame, noise: NoiseModel):
    """(rate, variance of the rate, valid) per pixel: DN/s at unit gain."""
    raw = frame.raw.astype(np.float64)
    signal = raw - frame.black_map()
    valid = frame.raw < frame.white_level
    scale = 1.0 / (frame.exposure_s * frame.gain)
    rate = signal * scale
    var = noise.var_dn(signal, frame.gain) * scale * scale
    return rate, var, valid


def merge_bracket(frames: list[Frame], noise: NoiseModel):
    """Inverse-variance HDR merge of one pose's frames.

    Returns (rate, variance, valid); invalid pixels (saturated in every
    exposure) have rate 0 and variance 0 and must be ignored.
    """
    if not frames:
        raise ValueError("an empty bracket")
    order = sorted(range(len(frames)), key=lambda i: frames[i].exposure_s * frames[i].gain)
    lin = [linearize(frames[i], noise) for i in order]
    # First estimate: the longest unsaturated exposure of each pixel.
    est = np.zeros(frames[0].raw.shape)
    have = np.zeros(frames[0].raw.shape, dtype=bool)
    for rate, _, ok in lin:  # shortest to longest: later (longer) ones overwrite
        est = np.where(ok, rate, est)
        have |= ok
    wsum = np.zeros_like(est)
    acc = np.zeros_like(est)
    for i, (rate, _, ok) in zip(order, lin):
        f = frames[i]
        tg = f.exposure_s * f.gain
        # variance of this exposure's rate at the common estimate (not at its own noisy value)
        var = noise.var_dn(np.maximum(est, 0.0) * tg, f.gain) / (tg * tg)
        w = np.where(ok, 1.0 / var, 0.0)  # var > 0 always: read noise floor
        wsum += w
        acc += w * rate
    valid = have & (wsum > 0)
    ws = np.where(valid, wsum, 1.0)
    return np.where(valid, acc / ws, 0.0), np.where(valid, 1.0 / ws, 0.0), valid


# ------------------------------------------------------------------ per pose
def pose_samples(rig: RigFile, frames: list[Frame], cal: Calibration, noise: NoiseModel, pose=None, erode: int = 1,
                 camera=None, stage=None, shape=MERL_SHAPE):
    """The BRDF samples of one pose's bracket.

    ``camera`` (a calibrated CameraModel) and ``stage`` (a calibrated stage
    geometry, gonio.geometric.StageGeometry: axis zeros, sample tilt and
    offset) replace the rig file's nominal geometry when given.

    Returns a dict: ``mask`` (h, w) pixels used, ``index`` (i, j, k) arrays,
    ``channel`` (n,), ``f`` (n,), ``var`` (n,), ``geometry``. Pixels used:
    those that see the sample with both directions above its surface, the
    sample's image eroded by ``erode`` pixels (edge pixels of a real image mix
    sample and background), and valid in the merge. ``index``: bins of a
    table of ``shape``.
    """
    pose = dict(frames[0].positions) if pose is None else pose
    full_pose = {**rig.model.home_pose(), **pose}
    cam = rig.camera if camera is None else camera
    if stage is None:
        g = rig.model.pixel_geometry(full_pose, cam)
    else:
        g = rig.model.pixel_geometry(stage.true_pose(full_pose), cam, rotation=stage.rotation(rig.model, full_pose),
                                     offset=np.asarray(stage.offset_m, dtype=np.float64),
                                     light_offset=getattr(stage, "light_offset_m", None))
    rate, var, valid = merge_bracket(frames, noise)
    inside = g.hit
    if erode:
        inside = ndimage.binary_erosion(inside, iterations=erode)
    mask = inside & valid & (g.wi[..., 2] > 0) & (g.wo[..., 2] > 0)
    ch = frames[0].channel_map()[mask].astype(np.intp)
    K = np.asarray(cal.k_rgb)[ch]
    geom = g.wi[..., 2][mask] / g.light_distance[mask] ** 2  # cos θi / r²
    f = rate[mask] / (K * geom)
    v = var[mask] / (K * geom) ** 2
    th, _, td, pd = to_half_diff(g.wi[mask], g.wo[mask])
    return {"mask": mask, "index": bin_index(th, td, pd, shape), "channel": ch, "f": f, "var": v, "geometry": g,
            "rate": rate[mask]}


def add_samples(table: BRDFTable, s) -> int:
    n = len(s["f"])
    if n == 0:
        return 0
    onehot = np.zeros((n, 3))
    onehot[np.arange(n), s["channel"]] = 1.0
    table.add(s["index"], np.repeat(s["f"][:, None], 3, axis=1), weights=onehot,
              variances=np.repeat(s["var"][:, None], 3, axis=1))
    return n


# ------------------------------------------------------------------- per run
def run_frames(run: Path) -> tuple[dict[int, list[dict]], list[str]]:
    """The journaled frames of a run by pose (the last entry per frame), and
    the problems found (missing or damaged files), which are skipped."""
    from gonio.acquire import Journal

    jpath = run / "journal.jsonl"
    if not (run / "manifest.json").is_file() or not jpath.is_file():
        raise InputError(str(run), "is not a run directory (needs manifest.json and journal.jsonl)")
    last: dict[tuple[int, int], dict] = {}
    for e in Journal(jpath).read():
        if e.get("type") == "frame":
            last[(e["pose"], e["exposure"])] = e
    by_pose: dict[int, list[dict]] = {}
    problems = []
    for (p, _), e in sorted(last.items()):
        path = run / e["file"]
        if not path.is_file():
            problems.append(f"{e['file']}: missing; skipped")
            continue
        if sha256_file(path) != e["sha256"]:
            problems.append(f"{e['file']}: checksum does not match the journal (damaged); skipped")
            continue
        by_pose.setdefault(p, []).append(e)
    return by_pose, problems


def reduce_run(run, rig: RigFile, cal: Calibration, noise: NoiseModel | None = None, poses=None,
               shape=MERL_SHAPE, progress=None, camera=None, stage=None) -> tuple[BRDFTable, dict]:
    """Reduce a run directory (optionally only ``poses``) to a table; returns
    (table, report). Damaged or unreadable frames are reported and skipped.
    ``progress``, if given, is called once with the number of poses and
    returns the function called after each pose (a progress bar's update).
    ``camera`` and ``stage``: a geometric calibration (see pose_samples)."""
    run = Path(run)
    noise = noise or NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    by_pose, problems = run_frames(run)
    if poses is not None:
        by_pose = {p: v for p, v in by_pose.items() if p in set(poses)}
    step = progress(len(by_pose)) if progress is not None else None
    table = BRDFTable(shape, {"source": f"run:{run.name}", "uncertainty": "propagated", "rig": rig.name,
                              "calibration": cal.source, "gonio_version": __version__})
    n_frames = n_samples = n_pixels = 0
    for p in sorted(by_pose):
        frames = []
        for e in by_pose[p]:
            try:
                frames.append(read_raw(run / e["file"]))
            except ValueError as err:
                problems.append(f"{e['file']}: {err}; skipped")
        if frames:
            s = pose_samples(rig, frames, cal, noise, camera=camera, stage=stage, shape=shape)
            n_samples += add_samples(table, s)
            n_frames += len(frames)
            n_pixels += sum(f.raw.size for f in frames)
        if step is not None:
            step(1)
    up = above_horizon(table.shape)
    green = np.zeros(table.count.shape, dtype=bool)
    green[..., 1] = True
    ok = np.flatnonzero(green & (table.count > 0) & (table.mean > 0))  # measured green bins, mean > 0
    se, mean = table.std_error(where=np.unravel_index(ok, green.shape)), table.mean.reshape(-1)[ok]
    ok = ok.size > 0
    report = {"frames": n_frames, "poses": len(by_pose), "samples": n_samples, "pixels": n_pixels,
              "bins_filled": int(np.any(table.measured, axis=-1).sum()), "coverage": table.coverage(up),
              "median_relative_stderr": float(np.median(se / mean)) if ok else math.nan,
              "problems": problems}
    return table, report


def white_reference(rig: RigFile, frames: list[Frame], albedo: float, noise: NoiseModel | None = None,
                    camera=None, stage=None) -> Calibration:
    """K per channel from frames of a Lambertian target of known ``albedo``:
    K_c = rate · π r² / (ρ cos θi), averaged over the target's pixels of
    channel c; its standard error from their scatter. ``camera``, ``stage``:
    a geometric calibration for cos θi and r (see pose_samples)."""
    noise = noise or NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    unit = Calibration((1.0, 1.0, 1.0))
    s = pose_samples(rig, frames, unit, noise, camera=camera, stage=stage)  # f here is rate r² / cos θi = K ρ/π
    k, se = [], []
    for c in range(3):
        v = s["f"][s["channel"] == c] * math.pi / albedo
        if v.size < 2:
            raise InputError(rig.source, f"the white reference shows too few unsaturated pixels of channel {'RGB'[c]}; "
                             "use a shorter exposure")
        k.append(float(np.mean(v)))
        se.append(float(np.std(v, ddof=1) / math.sqrt(v.size)))
    return Calibration(tuple(k), tuple(se), rig.name, albedo)
