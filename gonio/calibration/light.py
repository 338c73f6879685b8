"""Geometric calibration, the light (issue 7): the light arm's zero and the
lamp's place on it, from the spot a mirror reflects.

``gonio calibrate light --rig RIG --pose POSE.json -o POSE.json``: a flat
mirror in the sample's place (a simulated rig renders one) at near-specular
poses; the spot's image positions are fitted (:func:`predict_spot`) for the
arm's zero, the lamp's height and its radial displacement. On a sphere rig the
sample is a mirror sphere and the lamp's image on it is fitted at a spread of
arm angles for the arm's zero and the lamp's height; the lamp's radial place
is not observable there (:data:`SPHERE_UNOBSERVABLE`) and stays nominal.

Each estimate moves the geometry only when it differs from nominal by at
least 2σ (:mod:`gonio.calibration.nominal`, decision 0020).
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
from gonio.base.errors import InputError
from gonio.base.files import sha256_file
from gonio.calibration.boards import reachable
from gonio.calibration.nominal import K_SIGNIFICANT, keep_nominal
from gonio.calibration.pose import camera_frame, light_terms
from gonio.calibration.sidefiles import SideFiles, relative_to_document, resolve
from gonio.rigs.caldocs import StageGeometry, camera_from, document_head, read_pose
from gonio.rigs.kinematics import Gonio4
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import RigFile
from gonio.rigs.scenes import scene_variant

__all__ = ["MIRROR", "MIRROR_SPHERE", "SPHERE_UNOBSERVABLE", "calibrate_light", "light_poses", "mirror_for",
           "predict_spot", "spot_centroid"]

MIRROR = {"name": "mirror", "model": "microfacet", "ndf": "ggx", "alpha": 0.005, "fresnel": "conductor",
          "eta": [0.15, 0.14, 0.13], "k": [3.6, 3.0, 2.4]}

#: The mirror sphere of a sphere rig: a satin-polished ball (GGX α = 0.02)
#: rather than a polished one. A point lamp's image on a polished ball
#: (α = 0.005, r = 25 mm, 4000 px/m) is 2–4 pixels wide, and its centroid is
#: pulled towards pixel centres by up to 0.25 px (measured on the ideal
#: sim:sphere scene: 0.084 px RMS against the true specular point); at
#: α = 0.02 it spans ~25 pixels and the centroid is within 0.025 px (noise-free)
#: — it is still a point's image: the centroid of a symmetric lobe.
MIRROR_SPHERE = {**MIRROR, "name": "mirror-sphere", "alpha": 0.02}

#: What the lamp's image on a mirror sphere cannot see. Its radial place on
#: the arm changes the direction from the sphere to the lamp only by the
#: parallax of the sphere's radius r against the lamp's distance L: on
#: sim:sphere (r = 25 mm, L = 0.8 m) 1 mm of it moves the spot by at most
#: 0.001 px, in the pattern (∝ sin of the arm angle) of a 9 µm shift of the
#: sphere along the optical axis, which the silhouette knows only to ±1 mm.
#: Fitted, it came out −71.6 ± 33 mm on the ideal rig (a −0.63 mm depth error
#: of the pose calibration, seen through that lever arm) and made a reduced
#: table 17 % low through 1/r². It stays nominal; to first order it only scales
#: the irradiance, which a white reference measured at the same place absorbs.
SPHERE_UNOBSERVABLE = ("light_radial_m",)

#: the fit's scale of each parameter: the arm's zero (deg), the lamp's height and radial place (m)
_X_SCALE = np.array([0.1, 1e-3, 1e-2])


def mirror_for(rig: RigFile) -> dict:
    """The mirror a simulated rig renders for this calibration: a flat one on a
    stage, a mirror sphere on a sphere rig."""
    return dict(MIRROR if isinstance(rig.model, Gonio4) else MIRROR_SPHERE)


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
    # the background's scatter: the pixels at or below the median (a noise-free
    # frame's background is all one value, so "below" would be none of them and
    # its std nan, which refused every spot)
    noise = float(np.std(bal[bal <= np.percentile(bal, 50)])) if bal.size > 4 else 0.0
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


def _rebased(doc: dict, src, out: Path) -> dict:
    """A copy of calibration document ``src``'s ``doc`` whose recorded paths
    (relative to ``src``) are made relative to ``out``, where it is rewritten."""
    doc = json.loads(json.dumps(doc))

    def move(p):
        return relative_to_document(resolve(src, p), out)

    for key in ("images", "rejected"):
        for e in doc.get(key) or []:
            if isinstance(e, dict) and isinstance(e.get("file"), str):
                e["file"] = move(e["file"])
    if isinstance(doc.get("camera"), dict) and isinstance(doc["camera"].get("file"), str):
        doc["camera"]["file"] = move(doc["camera"]["file"])
    if isinstance(doc.get("scene"), str):
        doc["scene"] = move(doc["scene"])
    return doc


def calibrate_light(rig: RigFile, out, pose_file, camera_file=None, scene=None, progress=print) -> dict:
    """The light arm's zero and the lamp's height and radial displacement from
    the spot a mirror sample reflects at a set of near-specular poses; writes
    ``out``: the pose calibration ``pose_file`` with the light added."""
    sphere = not isinstance(rig.model, Gonio4)
    cam, cam_input, rel_f = camera_from(rig, camera_file)
    out = Path(out)
    if pose_file is not None:
        stage = read_pose(pose_file)
        base = _rebased(json.loads(Path(pose_file).read_text()), pose_file, out)
    elif not sphere:
        raise InputError("--pose", "a rig with a sample stage needs its pose calibration first (gonio calibrate pose)")
    else:  # a sphere rig: nothing but the light moves
        stage = StageGeometry({})
        base = {**document_head(rig, "pose"), "zero_deg": {}, "tilt_xy_deg": [0.0, 0.0], "offset_m": [0.0, 0.0, 0.0],
                "std": {}, "rms_px": 0.0, "images": [], "rejected": [], "camera": None}
    lo, hi = rig.exposure_range
    views, rejected, inputs = [], [], []
    with SideFiles(out) as side:
        scene_path = None
        if rig.backend == "sim":
            scene_path = scene_variant(Path(scene) if scene else rig.scene, side.scene, mirror_for(rig))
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
                path = write_dng(f, side.frames / f"spot-{k:02d}.dng")
                inputs.append({"file": side.rel(path), "sha256": sha256_file(path), "pose": pose})
                c, why = spot_centroid(f, rig.radiometry.sensitivity)
                if c is None:
                    rejected.append({"file": side.rel(path), "reason": why})
                else:
                    views.append((pose, c))
            r.light.off()
        if len(views) < 6:
            lines = "; ".join(f"{Path(x['file']).name}: {x['reason']}" for x in rejected[:5])
            raise InputError(str(out), f"only {len(views)} usable spots (needs 6): {lines}")
        doc, line = _fit_light(rig, cam, rel_f, stage, base, views, sphere)
        doc.update({"date": datetime.now(UTC).isoformat(timespec="seconds"), "gonio_version": __version__})
        doc["light"].update({"inputs": inputs, "rejected": rejected,
                             "from_pose_file": side.rel(pose_file) if pose_file is not None else None,
                             "camera": ({**cam_input, "file": side.rel(cam_input["file"])} if cam_input else None),
                             "scene": side.rel(scene_path) if scene_path else None})
        side.commit(doc)
    progress(line)
    return doc


def _fit_light(rig, cam, rel_f, stage: StageGeometry, base: dict, views, sphere: bool) -> tuple[dict, str]:
    """The least-squares fit of the spots, each estimate kept nominal unless
    significant; returns (the document, the progress line)."""
    from scipy.optimize import least_squares

    arm = rig.model.role("light_arm").name
    L = rig.model.light_distance
    names = [f"zero_{arm}_deg", "light_up_m", "light_radial_m"]
    fitted = np.array([not (sphere and n in SPHERE_UNOBSERVABLE) for n in names])

    def stage_of(x, geo=stage):
        return StageGeometry({**geo.zero_deg, arm: x[0]}, geo.tilt_xy_deg, geo.offset_m, (x[2], 0.0, x[1]))

    def resid(x, camera=cam, geo=stage):
        g = stage_of(x, geo)
        return np.concatenate([predict_spot(rig.model, camera, g, p) - c for p, c in views])

    def fit(free):
        """(deviations (3,), the least-squares solution) with the others at 0."""
        def r_free(v):
            x = np.zeros(3)
            x[free] = v
            return resid(x)

        sol = least_squares(r_free, np.zeros(int(free.sum())), x_scale=_X_SCALE[free], method="lm", xtol=1e-14,
                            ftol=1e-14)
        x = np.zeros(3)
        x[free] = sol.x
        return x, sol

    x_all, sol = fit(fitted)
    res = sol.fun
    n_free = int(fitted.sum())
    s2 = float(res @ res) / max(1, res.size - n_free)
    J = sol.jac
    pinv = np.linalg.pinv(J.T @ J)
    cov = pinv * s2
    ssd = base.get("std", {})
    if sphere:
        # What the fit holds fixed moves the spots too: the sphere's centre (from
        # the pose calibration, σ per axis) and the focal length (σf/f) — their
        # uncertainties reach the estimates through A = (JᵀJ)⁻¹ Jᵀ J_n (linear
        # propagation, GUM §5.1.2). A sideways shift of 10 µm moves every spot
        # by 0.04 px, as 0.045° of arm zero would.
        o = np.asarray(stage.offset_m, dtype=np.float64)
        cols, sig = [], []
        for i, axis in enumerate("xyz"):
            h = 1e-5
            geo = StageGeometry(stage.zero_deg, stage.tilt_xy_deg, tuple(o + h * np.eye(3)[i]), stage.light_offset_m)
            cols.append((resid(x_all, geo=geo) - res) / h)
            sig.append(float(ssd.get(f"offset_{axis}_m", 0.0)))
        h = 1e-4
        scaled = replace(cam, fx=cam.fx * (1 + h), fy=cam.fy * (1 + h))
        cols.append((resid(x_all, camera=scaled) - res) / h)
        sig.append(float(rel_f))
        A = pinv @ J.T @ np.stack(cols, axis=1)
        cov = cov + A @ np.diag(np.square(sig)) @ A.T
    sd = np.full(3, np.inf)
    sd[fitted] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    if not sphere:
        # the stage's own uncertainty moves the mirror: a yaw (tilt) error of σ
        # turns the reflection by 2σ, seen as the arm's zero (the lamp's height)
        yaw, tilt = rig.model.role("sample_yaw").name, rig.model.role("sample_tilt").name
        sd[0] = math.hypot(sd[0], 2 * ssd.get(f"zero_{yaw}_deg", 0.0))
        sd[1] = math.hypot(sd[1], 2 * math.radians(ssd.get(f"zero_{tilt}_deg", 0.0)) * L)
    d, held = keep_nominal(x_all, sd, lambda free: fit(free & fitted)[0])
    g = stage_of(d)
    final = resid(d)
    estimate = {n: float(v) for n, v, f in zip(names, x_all, fitted) if f}
    kept = [n for n, h, f in zip(names, held, fitted) if h and f]
    unobservable = [n for n, f in zip(names, fitted) if not f]
    doc = dict(base)
    std = {k: v for k, v in ssd.items() if k not in names}  # a light calibrated before is replaced whole
    std.update({n: float(v) for n, v, f in zip(names, sd, fitted) if f})
    doc.update({"zero_deg": g.zero_deg, "light_offset_m": [float(v) for v in g.light_offset_m], "std": std,
                "estimate": {**{k: v for k, v in base.get("estimate", {}).items() if k not in names}, **estimate},
                "kept_nominal": [k for k in base.get("kept_nominal", []) if k not in names] + kept,
                "not_observable": list(unobservable), "significance_sigma": K_SIGNIFICANT,
                "light": {"spots": len(views), "rms_px": math.sqrt(float(final @ final) / len(views)),
                          "notes": "the lamp's displacement along the arm's sweep is the arm's zero"
                          + ("; its radial place is not seen by a mirror sphere (the sphere's radius against "
                             "the lamp's distance is no lever arm): nominal kept" if sphere else "")},
                "notes": ("spin zero is the board's x axis; a rotation of the sample about world z is the yaw zero; "
                          if not sphere else "")
                + "the lamp's place along the arm's sweep is the arm's zero"})
    line = f"light: {len(views)} spots, RMS {doc['light']['rms_px']:.3f} px; " + "; ".join(light_terms(doc, arm))
    return doc, line
