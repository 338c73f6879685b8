"""Geometric calibration, camera (issue 7): intrinsics and distortion from
ChArUco board images (OpenCV's aruco module).

``gonio calibrate camera --rig RIG -o CAM.json`` poses a ChArUco board on the
sample holder at a spread of yaw / tilt / spin positions (the simulated rig
renders it; a real rig needs it mounted), or reads a folder of raw images
(``--images``), detects the board's corners in each (:mod:`gonio.calibration.boards`),
and fits a pinhole model with radial distortion k1, k2 (OpenCV's
``calibrateCameraExtended``, which also gives each parameter's standard
deviation). Images in which the board is not found, or too few of its corners,
are listed with the reason and left out; the file is written only when enough
images remain. An estimate that differs from the rig file's nominal value by
less than 2σ keeps the nominal value (:mod:`gonio.calibration.nominal`,
decision 0020).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from gonio.base.errors import InputError
from gonio.base.files import sha256_file
from gonio.calibration.boards import MIN_IMAGES, board_views, distance_m, too_few
from gonio.calibration.nominal import K_SIGNIFICANT, keep_nominal, nominal_note
from gonio.calibration.sidefiles import SideFiles, resolve
from gonio.rigs.board import BoardSpec
from gonio.rigs.caldocs import document_head
from gonio.rigs.rigfile import RigFile

__all__ = ["BoardSpec", "NARROW_FIELD", "calibrate_camera", "camera_lines"]

#: widest normalised image radius (half-diagonal / f) below which the
#: principal point, the aspect ratio and the distortion are not determinable
#: from a planar target and are held at their nominal values (decision 0016)
NARROW_FIELD = 0.15


#: the camera's parameters in the groups OpenCV can hold (CALIB_FIX_*)
_GROUPS = {"focal": ("fx", "fy"), "principal": ("cx", "cy"), "k1": ("k1",), "k2": ("k2",)}


def _fit(used, board: BoardSpec, c, distance, tolerance, hold=()):
    """Fit the pinhole model to the detected corners. Returns (estimate, std,
    rms, per-view errors, mode).

    Wide field ("full"): focal lengths, principal point, k1, k2 (Zhang 2000;
    OpenCV). Narrow field ("narrow", the usual goniometer camera: a long lens
    at a metre): only the focal length is fitted, and under near-orthographic
    projection the image fixes f / d, not f: the fit's f is rescaled by the
    rig's camera-to-sample distance D over the fitted mean distance of the
    board's centre, f = f_fit · D / d̄ (the board turns about the sample
    centre, so its centre stays at D). The uncertainty combines the spread of
    the per-view distances and the distance's ``tolerance``.
    """
    import cv2

    w, h = c.width, c.height
    K0 = np.array([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]])
    d0 = np.array([c.k1, c.k2, 0.0, 0.0, 0.0])
    narrow = math.hypot(w / 2, h / 2) / c.fx < NARROW_FIELD
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3
    if narrow:
        flags |= cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_ASPECT_RATIO
    fix = {"focal": cv2.CALIB_FIX_FOCAL_LENGTH, "principal": cv2.CALIB_FIX_PRINCIPAL_POINT, "k1": cv2.CALIB_FIX_K1,
           "k2": cv2.CALIB_FIX_K2}
    for g in hold:
        flags |= fix[g]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, K, dist, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
        [u[3].astype(np.float32) for u in used], [u[4].astype(np.float32) for u in used], (w, h), K0, d0,
        flags=flags, criteria=crit)
    std_in = np.asarray(std_in).reshape(-1)
    dist = dist.reshape(-1)
    est = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
           "k1": float(dist[0]), "k2": float(dist[1])}
    # OpenCV's standard deviations take the reprojection residuals as the only error
    std = {"fx": float(std_in[0]), "fy": float(std_in[1]), "cx": float(std_in[2]), "cy": float(std_in[3]),
           "k1": float(std_in[4]), "k2": float(std_in[5])}
    if narrow and "focal" not in hold:
        centre = np.array([board.squares_x * board.square_m / 2, board.squares_y * board.square_m / 2, 0.0])
        d = np.array([np.linalg.norm(cv2.Rodrigues(rv)[0] @ centre + tv.reshape(-1)) for rv, tv in zip(rvecs, tvecs)])
        scale = distance / float(np.mean(d))
        rel = math.hypot(float(np.std(d, ddof=1)) / math.sqrt(len(d)) / float(np.mean(d)), tolerance / distance)
        for k in ("fx", "fy"):
            est[k] *= scale
            std[k] = est[k] * rel
    if narrow:
        for k in ("cx", "cy", "k1", "k2"):
            std[k] = 0.0  # held at the nominal value, not estimated
    for g in hold:
        for k in _GROUPS[g]:
            std[k] = 0.0  # held at the nominal value by the caller
    return est, std, float(rms), np.asarray(per_view).reshape(-1), "narrow" if narrow else "full"


def calibrate_camera(rig: RigFile, out, board: BoardSpec = BoardSpec(), images=None, scene=None,
                     distance_tolerance_m: float = 1e-3, progress=print) -> dict:
    """Capture (or read) board images, calibrate, write ``out``; returns the document."""
    out = Path(out)
    c = rig.camera
    nominal = {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "k1": c.k1, "k2": c.k2}
    with SideFiles(out) as side:
        shots, used, rejected, scene_path = board_views(rig, side, board, images, scene)
        if len(used) < MIN_IMAGES:
            raise too_few(images or out, len(used), len(shots), rejected, "show the board well enough")
        w, h = c.width, c.height
        if any(u[0].raw.shape != (h, w) for u in used):
            bad = next(u[1] for u in used if u[0].raw.shape != (h, w))
            raise InputError(bad, f"image of {used[0][0].raw.shape[1]}×{used[0][0].raw.shape[0]} pixels; the rig's "
                             f"camera is {w}×{h}")
        fit = _fit(used, board, c, distance_m(rig), distance_tolerance_m)
        est_all, std, _, _, mode = fit
        groups = [g for g in _GROUPS if mode == "full" or g == "focal"]

        def z(est):  # a group's significance: its members' largest |d| / σ (σ of the fit with all free)
            return np.array([max(abs(est[k] - nominal[k]) / std[k] if std[k] > 0 else math.inf for k in _GROUPS[g])
                             for g in groups])

        last = {"fit": fit}

        def refit(free):
            hold = [g for g, f in zip(groups, free) if not f]
            if mode == "narrow":  # the focal length is all it fits: held, there is nothing left to fit
                est = {**est_all, "fx": nominal["fx"], "fy": nominal["fy"]}
                last["fit"] = (est, *fit[1:])
                return np.zeros(len(groups))
            last["fit"] = _fit(used, board, c, distance_m(rig), distance_tolerance_m, hold=hold)
            return z(last["fit"][0])

        _, held = keep_nominal(z(est_all), np.full(len(groups), 1.0), refit)
        est, _, rms, per_view, _ = last["fit"]
        est = dict(est)  # the all-free fit's estimate stays as it was (it is recorded)
        kept = [k for g, hd in zip(groups, held) if hd for k in _GROUPS[g]]
        for k in kept:
            est[k] = float(nominal[k])
        images_doc = [{"file": side.rel(p), "sha256": sha256_file(p), "pose": pose, "corners": int(len(obj)),
                       "error_px": float(e)}
                      for (_, p, pose, obj, _), e in zip(used, np.asarray(per_view).reshape(-1))]
        doc = {**document_head(rig, "camera"),
               "board": asdict(board), "camera": {"width": w, "height": h, **est}, "std": std, "model": mode,
               "held_nominal": ["cx", "cy", "k1", "k2", "fy/fx"] if mode == "narrow" else [],
               "estimate": {k: float(est_all[k]) for k in kept}, "kept_nominal": kept,
               "significance_sigma": K_SIGNIFICANT,
               "distance_m": distance_m(rig), "distance_tolerance_m": distance_tolerance_m,
               "nominal": nominal, "rms_px": float(rms), "images": images_doc, "rejected": rejected,
               "scene": side.rel(scene_path) if scene_path else None}
        side.commit(doc)
    fx = (f"fx {est_all['fx']:.2f} ± {std['fx']:.2f}, {nominal_note()}" if "fx" in kept
          else f"fx {est['fx']:.2f} ± {std['fx']:.2f}")
    progress(f"camera: {len(used)} of {len(shots)} images used, reprojection RMS {rms:.3f} px; {fx} "
             f"(nominal {c.fx:g})")
    return doc


def camera_lines(doc: dict, path=None) -> list[str]:
    """A camera calibration document, for a person (``path``: the document's,
    to show the files it records from here)."""
    cam, std, nom = doc["camera"], doc["std"], doc.get("nominal", {})
    lines = [f"camera {cam['width']}×{cam['height']}, {doc.get('model', 'full')} field model, reprojection RMS "
             f"{doc['rms_px']:.3f} px, {len(doc['images'])} images used, {len(doc['rejected'])} rejected"]
    held = set(doc.get("held_nominal", []))
    kept, est = set(doc.get("kept_nominal", [])), doc.get("estimate", {})
    for k in ("fx", "fy", "cx", "cy", "k1", "k2"):
        n = f" (nominal {nom[k]:g})" if k in nom else ""
        if k in held:
            unc = "held at nominal"
        elif k in kept:
            unc = (f"(estimate {est.get(k, cam[k]):.6g} ± {std[k]:.2g}, "
                   f"{nominal_note(doc.get('significance_sigma', K_SIGNIFICANT))})")
        else:
            unc = f"± {std[k]:.2g}"
        lines.append(f"  {k} = {cam[k]:.6g} {unc}{n}")
    if doc.get("model") == "narrow":
        lines.append(f"  scale from the camera-to-sample distance {doc['distance_m']:g} m "
                     f"± {1e3 * doc['distance_tolerance_m']:g} mm")
    for r in doc["rejected"]:
        lines.append(f"  rejected {resolve(path, r['file']) if path is not None else r['file']}: {r['reason']}")
    return lines
