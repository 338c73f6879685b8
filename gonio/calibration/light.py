"""Geometric calibration, the light (issue 7): the light arm's zero and the
lamp's place on it, from the spot a mirror reflects.

``gonio calibrate light --rig RIG --pose POSE.json -o POSE.json``: a flat
mirror in the sample's place (a simulated rig renders one) at near-specular
poses; the spot's image positions are fitted (:func:`predict_spot`) for the
arm's zero, the lamp's height and its radial displacement. On a sphere rig the
sample is a mirror sphere and the lamp's image on it is fitted at a spread of
arm angles.
"""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from drivers.frame import Frame
from drivers.raw import write_dng
from gonio import __version__
from gonio.base.errors import InputError
from gonio.base.files import atomic_write, sha256_file
from gonio.calibration.boards import reachable
from gonio.calibration.pose import camera_frame
from gonio.rigs.caldocs import StageGeometry, camera_from, document_head, read_pose
from gonio.rigs.kinematics import Gonio4
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import RigFile
from gonio.rigs.scenes import scene_variant

__all__ = ["MIRROR", "calibrate_light", "light_poses", "predict_spot", "spot_centroid"]

MIRROR = {"name": "mirror", "model": "microfacet", "ndf": "ggx", "alpha": 0.005, "fresnel": "conductor",
          "eta": [0.15, 0.14, 0.13], "k": [3.6, 3.0, 2.4]}


def light_poses(rig: RigFile) -> list[dict]:
    """Poses that put the light's mirror image on a flat mirror sample near its
    centre: yaw y with the arm near 2y (the specular configuration for the
    fixed camera), stepped ±0.6° in arm and ±0.4° in tilt so the spot moves.
    A sphere rig: the arm at a spread of angles (a mirror sphere shows the
    lamp's image at every one)."""
    if not isinstance(rig.model, Gonio4):
        arm = rig.model.role("light_arm").name
        return reachable(rig.model, [{**rig.model.home_pose(), arm: a}
                                      for a in (15.0, 30.0, 50.0, 70.0, 90.0, 110.0, 130.0, -20.0, -45.0, -80.0)])
    names = {r: rig.model.role(r).name for r in ("sample_yaw", "sample_tilt", "sample_spin", "light_arm")}
    home = rig.model.home_pose()
    out = []
    for yaw in (10.0, 17.0, 25.0, 32.0):
        for d in (-0.6, 0.0, 0.6):
            for tilt in (-0.4, 0.4):
                out.append({**home, names["sample_yaw"]: yaw, names["sample_tilt"]: tilt, names["sample_spin"]: 0.0,
                            names["light_arm"]: 2 * yaw + d})
    return reachable(rig.model, out)


def spot_centroid(frame: Frame, sensitivity) -> tuple[np.ndarray | None, str]:
    """The intensity-weighted centroid (u, v) of the brightest spot: the
    pixels above 10 % of the peak connected to it. None with a reason when
    there is no spot or it is saturated."""
    from scipy import ndimage

    sig = frame.raw.astype(np.float64) - frame.black_map()
    bal = sig / np.asarray(sensitivity, dtype=np.float64)[frame.channel_map()]
    if np.any(frame.raw >= frame.white_level):
        return None, "the spot is saturated"
    peak = float(bal.max())
    noise = float(np.std(bal[bal < np.percentile(bal, 50)])) if bal.size > 4 else 0.0
    if not peak > 20 * max(noise, 1e-300):
        return None, "no specular spot stands out of the background"
    lab, _ = ndimage.label(bal > 0.1 * peak)
    region = lab == lab[np.unravel_index(np.argmax(bal), bal.shape)]
    w = np.where(region, bal, 0.0)
    v, u = np.mgrid[0 : bal.shape[0], 0 : bal.shape[1]]
    return np.array([float((w * u).sum() / w.sum()), float((w * v).sum() / w.sum())]), ""


def predict_spot(model, cam, stage: StageGeometry, pose: dict) -> np.ndarray:
    """Where the light's mirror image appears (pixel) for a flat mirror sample
    at ``pose``: mirror the light in the sample's plane; the spot is where the
    line from the camera to the mirrored light meets the plane."""
    import cv2

    true = stage.true_pose(pose)
    C = np.asarray(cam.position, dtype=np.float64)
    o = np.asarray(stage.offset_m, dtype=np.float64)
    if isinstance(model, Gonio4):
        n = stage.rotation(model, pose)[:, 2]
        L = model.light_position(true, stage.light_offset_m)
        Lm = L - 2.0 * np.dot(L - o, n) * n
        t = np.dot(o - C, n) / np.dot(Lm - C, n)
        X = C + t * (Lm - C)
    else:  # a mirror sphere: the point whose normal bisects the directions to lamp and camera
        X = model.specular_point(true, stage.light_offset_m, centre=o)
    R_cw, _ = camera_frame(cam)
    K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
    img, _ = cv2.projectPoints(((X - C) @ R_cw.T).reshape(1, 1, 3), np.zeros(3), np.zeros(3), K,
                               np.array([cam.k1, cam.k2, 0.0, 0.0, 0.0]))
    return img.reshape(2)


def calibrate_light(rig: RigFile, out, pose_file, camera_file=None, scene=None, progress=print) -> dict:
    """The light arm's zero and the lamp's height and radial displacement from
    the spot a mirror sample reflects at a set of near-specular poses; writes
    ``out``: the pose calibration ``pose_file`` with the light added."""
    from scipy.optimize import least_squares

    cam, _, _ = camera_from(rig, camera_file)
    if pose_file is not None:
        stage = read_pose(pose_file)
        base = json.loads(Path(pose_file).read_text())
    elif isinstance(rig.model, Gonio4):
        raise InputError("--pose", "a rig with a sample stage needs its pose calibration first (gonio calibrate pose)")
    else:  # a sphere rig: nothing but the light moves
        stage = StageGeometry({})
        base = {**document_head(rig, "pose"), "zero_deg": {}, "tilt_xy_deg": [0.0, 0.0], "offset_m": [0.0, 0.0, 0.0],
                "std": {}, "rms_px": 0.0, "images": [], "rejected": [], "camera": None}
    out = Path(out)
    folder = out.with_name(out.stem + ".frames")
    folder.mkdir(parents=True, exist_ok=True)
    scene_path = None
    if rig.backend == "sim":
        scene_path = scene_variant(Path(scene) if scene else rig.scene, folder / "mirror-scene.toml", dict(MIRROR))
    arm = rig.model.role("light_arm").name
    lo, hi = rig.exposure_range
    views, rejected, inputs = [], [], []
    r = open_rig(rig, scene_path)
    with r:
        r.light.on()
        for k, pose in enumerate(light_poses(rig)):
            r.move(pose)
            t, level = float(min(max(1e-3, lo), hi)), 1.0
            for _ in range(12):  # shorten, then dim, until the spot is unsaturated
                r.light.on(level)
                f = r.capture(t, info={"role": "light", "pose_index": k, "light_level": level})
                if not np.any(f.raw >= f.white_level):
                    break
                if t > lo:
                    t = max(lo, t / 8)
                else:
                    level /= 10
            path = write_dng(f, folder / f"spot-{k:02d}.dng")
            inputs.append({"file": str(Path(path).relative_to(out.parent)), "sha256": sha256_file(path),
                           "pose": pose})
            c, why = spot_centroid(f, rig.radiometry.sensitivity)
            if c is None:
                rejected.append({"file": str(path), "reason": why})
            else:
                views.append((pose, c))
        r.light.off()
    if len(views) < 6:
        lines = "; ".join(f"{Path(x['file']).name}: {x['reason']}" for x in rejected[:5])
        raise InputError(str(out), f"only {len(views)} usable spots (needs 6): {lines}")
    L = rig.model.light_distance

    def stage_of(x):
        return StageGeometry({**stage.zero_deg, arm: x[0]}, stage.tilt_xy_deg, stage.offset_m, (x[2], 0.0, x[1]))

    def resid(x):
        g = stage_of(x)
        return np.concatenate([predict_spot(rig.model, cam, g, p) - c for p, c in views])

    sol = least_squares(resid, np.zeros(3), x_scale=np.array([0.1, 1e-3, 1e-2]), method="lm", xtol=1e-14, ftol=1e-14)
    res = sol.fun
    s2 = float(res @ res) / max(1, res.size - 3)
    sd = np.sqrt(np.maximum(np.diag(np.linalg.pinv(sol.jac.T @ sol.jac) * s2), 0.0))
    # the stage's own uncertainty moves the mirror: a yaw (tilt) error of σ
    # turns the reflection by 2σ, seen as the arm's zero (the lamp's height)
    ssd = base.get("std", {})
    sd_arm, sd_up = float(sd[0]), float(sd[1])
    if isinstance(rig.model, Gonio4):
        yaw, tilt = rig.model.role("sample_yaw").name, rig.model.role("sample_tilt").name
        sd_arm = math.hypot(sd_arm, 2 * ssd.get(f"zero_{yaw}_deg", 0.0))
        sd_up = math.hypot(sd_up, 2 * math.radians(ssd.get(f"zero_{tilt}_deg", 0.0)) * L)
    g = stage_of(sol.x)
    doc = dict(base)
    doc.update({"date": datetime.now(UTC).isoformat(timespec="seconds"), "gonio_version": __version__,
                "zero_deg": g.zero_deg, "light_offset_m": list(g.light_offset_m),
                "std": {**ssd, f"zero_{arm}_deg": sd_arm, "light_up_m": sd_up, "light_radial_m": float(sd[2])},
                "light": {"spots": len(views), "rms_px": math.sqrt(float(res @ res) / len(views)),
                          "inputs": inputs, "rejected": rejected, "from_pose_file": str(pose_file),
                          "notes": "the lamp's displacement along the arm's sweep is the arm's zero"},
                "notes": ("spin zero is the board's x axis; a rotation of the sample about world z is the yaw zero; "
                          if isinstance(rig.model, Gonio4) else "")
                + "the lamp's place along the arm's sweep is the arm's zero"})
    atomic_write(out, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())
    progress(f"light: {len(views)} spots, RMS {doc['light']['rms_px']:.3f} px; arm zero {g.zero_deg[arm]:+.3f}° "
             f"± {sd_arm:.2g}°, lamp {1e3 * g.light_offset_m[2]:+.2f} mm up, {1e3 * g.light_offset_m[0]:+.1f} mm out")
    return doc
