"""The white reference: K per channel from a Lambertian target of known albedo.

The reducer turns a rate into BRDF with K_c = sensitivity × the light's radiant
intensity per channel (:class:`gonio.rigs.caldocs.Calibration`). A white
reference measures it: a bracket of a Lambertian target of albedo ρ in the
sample's place (a simulated rig renders one) gives, per pixel of channel c,
K_c = rate · π r² / (ρ cos θi) with cos θi and r from the rig's kinematics.
``gonio calibrate white-reference`` runs it alone (:func:`measure_white_reference`);
``gonio calibrate radiometric`` runs it after the dark frames, warm-up and
linearity sweep (:mod:`gonio.calibration.radiometric`).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from drivers.frame import Frame
from drivers.raw import write_dng
from gonio import __version__
from gonio.acquisition.planner import PlanOptions, bracket_for, predicted_radiance
from gonio.base.errors import InputError
from gonio.base.files import atomic_write, sha256_file
from gonio.calibration.sidefiles import SideFiles
from gonio.physics.brdf import load_material
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import pose_samples
from gonio.rigs.caldocs import CAL_FORMAT, CAL_VERSION, Calibration
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import RigFile
from gonio.rigs.scenes import scene_variant

__all__ = ["MIN_COS_INCIDENCE", "measure_white_reference", "white_reference", "write_calibration"]


#: the steepest incidence a white reference pixel is used at (cos 80°): its K
#: is rate / cos θi, which turns an error δ of the calibrated light direction
#: into a relative error tan θi · δ — 0.5 % at 80° for the 0.05° a sphere
#: rig's arm zero is known to, and without bound towards the terminator
MIN_COS_INCIDENCE = math.cos(math.radians(80.0))


def white_reference(rig: RigFile, frames: list[Frame], albedo: float, noise: NoiseModel | None = None,
                    camera=None, stage=None) -> Calibration:
    """K per channel from frames of a Lambertian target of known ``albedo``:
    K_c = rate · π r² / (ρ cos θi) over the target's pixels of channel c lit
    at θi ≤ 80° (:data:`MIN_COS_INCIDENCE`), averaged with weights
    x = cos θi / r²: the ratio estimator K_c = (π/ρ) Σ rate / Σ x, the best
    linear unbiased one when a pixel's variance grows as its expected signal
    (shot noise; Cochran, *Sampling Techniques*, 3rd ed., §6.2), so that a
    pixel near grazing incidence counts for the little light it gets. The
    weights are the geometry's, never the measurement's (weights from each
    pixel's own measured variance favour the pixels that came out dark, and
    bias K low). Its standard error from the weighted scatter. ``camera``,
    ``stage``: a geometric calibration for cos θi and r (see pose_samples)."""
    noise = noise or NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    unit = Calibration((1.0, 1.0, 1.0))
    s = pose_samples(rig, frames, unit, noise, camera=camera, stage=stage)  # f here is rate r² / cos θi = K ρ/π
    g = s["geometry"]
    cos_i = g.wi[..., 2][s["mask"]]
    x = cos_i / g.light_distance[s["mask"]] ** 2
    k, se = [], []
    for c in range(3):
        pick = (s["channel"] == c) & (cos_i >= MIN_COS_INCIDENCE)
        v = s["f"][pick] * math.pi / albedo
        if v.size < 2:
            raise InputError(rig.source, f"the white reference shows too few unsaturated pixels of channel {'RGB'[c]}; "
                             "use a shorter exposure")
        w = x[pick] / float(np.sum(x[pick]))
        mean = float(np.sum(w * v))
        # the weighted scatter (effective sample size n_eff = 1 / Σw²), not the
        # noise model's: what the pixels disagree by includes the geometry's
        # error, which the noise model does not know
        n_eff = 1.0 / float(np.sum(w * w))
        var = float(np.sum(w * (v - mean) ** 2)) * n_eff / max(n_eff - 1.0, 1.0)
        k.append(mean)
        se.append(math.sqrt(var / n_eff))
    return Calibration(tuple(k), tuple(se), rig.name, albedo)


def write_calibration(cal: Calibration, path, scene: str | None = None) -> None:
    """A radiometric calibration document with K and its standard error,
    written atomically; ``scene``: the scene a simulated rig rendered, as the
    document records it (relative to it)."""
    doc = _document(cal, scene)
    atomic_write(path, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())


def _document(cal: Calibration, scene: str | None = None) -> dict:
    return {"format": CAL_FORMAT, "version": CAL_VERSION, "kind": "radiometric", "rig": cal.rig,
            "date": cal.date or datetime.now(UTC).isoformat(timespec="seconds"), "gonio_version": __version__,
            "k_rgb": list(cal.k_rgb), "k_stderr": list(cal.k_stderr), "reference_albedo": cal.albedo,
            "inputs": cal.inputs, "scene": scene}


def measure_white_reference(rig: RigFile, albedo: float, out: Path, scene: str | None = None) -> Calibration:
    """Capture a bracket of a white reference at the rig's current pose, write
    and return the calibration. Simulated rigs render the target in place of
    their sample; a real rig needs the target mounted. The bracket's frames
    are kept in ``<stem>.frames/`` and the scene rendered in
    ``<stem>-scene.toml`` beside ``out`` (:mod:`gonio.calibration.sidefiles`);
    nothing is written when the reference is refused."""
    out = Path(out)
    target = {"name": "white-reference", "model": "lambert", "diffuse": float(albedo)}
    prior = load_material({"material": {"model": "lambert", "diffuse": albedo}})
    pose = rig.model.home_pose()
    bracket, _ = bracket_for(rig, predicted_radiance(rig, prior, pose), PlanOptions(snr=50.0, dynamic_range=0.05))
    with SideFiles(out) as side:
        scene_path = (scene_variant(Path(scene) if scene else rig.scene, side.scene, target)
                      if rig.backend == "sim" else None)
        inputs = []
        try:
            with open_rig(rig, scene_path) as r:
                r.light.on()
                frames = [r.capture(t, info={"pose_index": 0, "exposure_index": k}) for k, t in enumerate(bracket)]
                r.light.off()
        except InputError as e:
            if scene_path is None or e.source != str(scene_path):
                raise
            # the copy is staged in a folder that is gone once this fails: name the user's file, whose
            # sensor, light and effects the copy holds key for key
            raise InputError(str(scene) if scene else str(rig.scene), e.message, field=e.field) from None
        for k, f in enumerate(frames):
            path = write_dng(f, side.frames / f"reference-{k:02d}.dng")
            inputs.append({"file": side.rel(path), "sha256": sha256_file(path), "role": "white reference",
                           "exposure_s": f.exposure_s, "gain": f.gain})
        cal = white_reference(rig, frames, albedo)
        cal = replace(cal, inputs=inputs)
        side.commit(_document(cal, side.rel(scene_path) if scene_path else None))
    return cal
