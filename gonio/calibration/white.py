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
from gonio import __version__
from gonio.acquisition.planner import PlanOptions, bracket_for, predicted_radiance
from gonio.base.errors import InputError
from gonio.physics.brdf import load_material
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import pose_samples
from gonio.rigs.caldocs import CAL_FORMAT, CAL_VERSION, Calibration
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import RigFile
from gonio.rigs.scenes import scene_variant

__all__ = ["measure_white_reference", "white_reference", "write_calibration"]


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


def write_calibration(cal: Calibration, path) -> None:
    """A radiometric calibration document with K and its standard error."""
    doc = {"format": CAL_FORMAT, "version": CAL_VERSION, "kind": "radiometric", "rig": cal.rig,
           "date": cal.date or datetime.now(UTC).isoformat(timespec="seconds"), "gonio_version": __version__,
           "k_rgb": list(cal.k_rgb), "k_stderr": list(cal.k_stderr), "reference_albedo": cal.albedo,
           "inputs": cal.inputs}
    Path(path).write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")


def measure_white_reference(rig: RigFile, albedo: float, out: Path, scene: str | None = None) -> Calibration:
    """Capture a bracket of a white reference at the rig's current pose, write
    and return the calibration. Simulated rigs render the target in place of
    their sample; a real rig needs the target mounted."""
    out = Path(out)
    target = {"name": "white-reference", "model": "lambert", "diffuse": float(albedo)}
    scene_path = (scene_variant(Path(scene) if scene else rig.scene, out.parent / "reference-scene.toml", target)
                  if rig.backend == "sim" else None)
    prior = load_material({"material": {"model": "lambert", "diffuse": albedo}})
    pose = rig.model.home_pose()
    bracket, _ = bracket_for(rig, predicted_radiance(rig, prior, pose), PlanOptions(snr=50.0, dynamic_range=0.05))
    with open_rig(rig, scene_path) as r:
        r.light.on()
        frames = [r.capture(t, info={"pose_index": 0, "exposure_index": k}) for k, t in enumerate(bracket)]
    cal = white_reference(rig, frames, albedo)
    cal = replace(cal, inputs=[{"scene": str(scene_path) if scene_path else None, "exposures_s": bracket}])
    write_calibration(cal, out)
    return cal
