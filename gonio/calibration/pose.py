"""Geometric calibration, sample pose and axis zeros (issue 7).

``gonio calibrate pose --rig RIG --camera CAM.json -o POSE.json``: board views
at several stage poses (:mod:`gonio.calibration.boards`) and a bundle
adjustment of their corners (:func:`fit_stage`) give each sample axis's zero
offset, the sample's tilt and its offset from the rotation centre, each with
its uncertainty (:class:`gonio.rigs.caldocs.StageGeometry`). A sphere rig has
no stage: the sphere's centre from its silhouette (:func:`calibrate_sphere_pose`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from drivers.frame import Frame
from drivers.raw import write_dng
from gonio.base.errors import InputError
from gonio.base.files import atomic_write, sha256_file
from gonio.calibration.boards import MIN_IMAGES, board_views, distance_m, reachable, too_few
from gonio.rigs.board import BoardSpec
from gonio.rigs.caldocs import StageGeometry, camera_from, document_head
from gonio.rigs.kinematics import Gonio4
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import RigFile

__all__ = ["calibrate_pose", "calibrate_sphere_pose", "camera_frame", "fit_stage", "limb_points", "pose_lines"]


def camera_frame(cam) -> tuple[np.ndarray, np.ndarray]:
    """(R_cw, C): world → OpenCV camera coordinates, p_c = R_cw (p_w - C)."""
    return np.array([cam.right, cam.down, cam.forward], dtype=np.float64), np.asarray(cam.position, dtype=np.float64)


def _board_to_local(board: BoardSpec):
    """Board frame (OpenCV: origin at a corner, z into the board) → sample
    local: p_local = F p_board + o (simulator.board's convention)."""
    lx, ly = board.squares_x * board.square_m, board.squares_y * board.square_m
    return np.diag([1.0, -1.0, -1.0]), np.array([-lx / 2, ly / 2, 0.0])


def _project(model, cam, board: BoardSpec, geo: StageGeometry, pose: dict, obj: np.ndarray) -> np.ndarray:
    import cv2

    R_cw, C = camera_frame(cam)
    F, o = _board_to_local(board)
    R = geo.rotation(model, pose)
    pw = (obj @ F.T + o) @ R.T + np.asarray(geo.offset_m)
    pc = (pw - C) @ R_cw.T
    K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
    img, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K,
                               np.array([cam.k1, cam.k2, 0.0, 0.0, 0.0]))
    return img.reshape(-1, 2)


def fit_stage(model, cam, board: BoardSpec, views) -> tuple[StageGeometry, dict, float]:
    """Least-squares fit of the stage geometry to the board corners seen at
    several stage poses (a bundle adjustment over the 8 parameters, the camera
    held at its calibrated intrinsics and nominal pose). ``views``: [(pose
    read back, object points, image points)]. Returns (geometry, 1-σ
    uncertainties, RMS reprojection error in px); the uncertainties are the
    residual-scaled inverse normal matrix."""
    from scipy.optimize import least_squares

    axes = [model.role(r).name for r in ("sample_yaw", "sample_tilt", "sample_spin")]

    def geo_of(x):
        return StageGeometry({axes[0]: x[0], axes[1]: x[1], axes[2]: x[2]}, (x[3], x[4]), (x[5], x[6], x[7]))

    def resid(x):
        g = geo_of(x)
        return np.concatenate([(_project(model, cam, board, g, pose, obj) - img).reshape(-1)
                               for pose, obj, img in views])

    sol = least_squares(resid, np.zeros(8), x_scale=np.array([0.1, 0.1, 0.1, 0.1, 0.1, 1e-3, 1e-3, 1e-3]),
                        method="lm", xtol=1e-12, ftol=1e-12)
    r = sol.fun
    dof = max(1, r.size - 8)
    s2 = float(r @ r) / dof
    J = sol.jac
    cov = np.linalg.pinv(J.T @ J) * s2
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    g = geo_of(sol.x)
    names = [f"zero_{axes[0]}_deg", f"zero_{axes[1]}_deg", f"zero_{axes[2]}_deg", "tilt_x_deg", "tilt_y_deg",
             "offset_x_m", "offset_y_m", "offset_z_m"]
    return g, dict(zip(names, map(float, sd))), math.sqrt(float(r @ r) / max(1, r.size // 2))


def _superpixels(frame: Frame) -> np.ndarray:
    """The black-subtracted raw over 2 × 2 CFA blocks, each site scaled by its
    own bright level (90th percentile) before the four are summed: a coloured
    sample would otherwise weight the block towards one site and move its
    centre off the block's (a red sphere's edges came out 0.4 px off)."""
    sig = frame.raw.astype(np.float64) - frame.black_map()
    h, w = (sig.shape[0] // 2) * 2, (sig.shape[1] // 2) * 2
    out = np.zeros((h // 2, w // 2))
    for a in (0, 1):
        for b in (0, 1):
            site = sig[a:h:2, b:w:2]
            top = float(np.percentile(site, 90.0))
            out += site / top if top > 0 else 0.0
    return out


def limb_points(img: np.ndarray, centre, radius: float, rays: int = 360) -> np.ndarray:
    """Sub-pixel points (u, v) of a bright disk's edge: along rays from
    ``centre``, the steepest fall of the profile (the limb is a step onto the
    dark background; the shading inside is smooth), located by a parabola
    through the derivative's three samples around its minimum. Rays whose
    inside is dark (an unlit limb) are left out."""
    from scipy import ndimage

    cu, cv = centre
    step = 0.25
    rs = np.arange(0.85 * radius, 1.2 * radius, step)  # the limb, not a highlight inside it
    top = float(np.percentile(img, 90.0))  # a typical lit level (specular highlights are a few percent)
    out = []
    for a in np.linspace(0.0, 2 * np.pi, rays, endpoint=False):
        u, v = cu + rs * np.cos(a), cv + rs * np.sin(a)
        prof = ndimage.map_coordinates(img, [v, u], order=1, mode="nearest")
        if float(np.median(prof[rs <= 0.92 * radius])) < 0.2 * top:
            continue
        der = np.diff(prof)
        k = int(np.argmin(der))
        if not 0 < k < der.size - 1 or der[k] > -0.1 * top * step:
            continue
        y0, y1, y2 = der[k - 1], der[k], der[k + 1]
        den = y0 - 2 * y1 + y2
        off = 0.5 * (y0 - y2) / den if den != 0 else 0.0
        r = rs[k] + (0.5 + off) * step  # the derivative sample k sits between rs[k] and rs[k + 1]
        out.append((cu + r * np.cos(a), cv + r * np.sin(a)))
    return np.asarray(out)


def calibrate_sphere_pose(rig: RigFile, out: Path, cam, cam_input, rel_f: float, scene,
                          progress=print) -> dict:
    """A sphere rig's sample pose: the sphere's centre, from its silhouette.
    Frames lit from four arm angles are combined (each pixel's brightest), the
    limb is found to a fraction of a pixel, and the centre fitted so that every
    limb pixel's ray passes the sphere tangentially: |(o − C) × d| = R."""
    from scipy.optimize import least_squares

    folder = out.with_name(out.stem + ".frames")
    folder.mkdir(parents=True, exist_ok=True)
    arm = rig.model.role("light_arm").name
    poses = reachable(rig.model, [{**rig.model.home_pose(), arm: a} for a in (-100.0, -50.0, 50.0, 100.0)])
    rad = rig.radiometry
    full = rig.white_level - rig.black_level
    peak = max(np.asarray(rad.sensitivity) * np.asarray(rad.light_intensity)) / rig.model.light_distance ** 2
    lo, hi = rig.exposure_range
    best, inputs = None, []
    r = open_rig(rig, scene)
    with r:
        r.light.on()
        for k, pose in enumerate(poses):
            r.move(pose)
            t = float(min(max(0.3 * full / peak, lo), hi))
            f = r.capture(t, info={"role": "silhouette", "pose_index": k})
            path = write_dng(f, folder / f"silhouette-{k:02d}.dng")
            inputs.append({"file": str(Path(path).relative_to(out.parent)), "sha256": sha256_file(path),
                           "pose": pose})
            g = _superpixels(f)
            best = g if best is None else np.maximum(best, g)
        r.light.off()
    # first guess: the nominal image of the sphere's centre and its radius in pixels
    c0 = np.array([cam.cx, cam.cy])
    r0 = cam.fx * rig.model.radius / float(np.linalg.norm(rig.model.camera_position()))
    # on 2 × 2 superpixels (a coloured sample makes the raw mosaic a checkerboard);
    # superpixel (i, j) is centred on pixel (2i + 0.5, 2j + 0.5)
    pts = 2.0 * limb_points(best, (c0 - 0.5) / 2.0, r0 / 2.0) + 0.5
    if len(pts) < 30:
        raise InputError(str(folder), f"only {len(pts)} points of the sphere's limb stand out; is the sphere in "
                         "view and lit?")
    d, _ = cam.rays(pts[:, 0], pts[:, 1])
    C = np.asarray(cam.position, dtype=np.float64)
    R = rig.model.radius

    def resid(o):
        return np.linalg.norm(np.cross(o - C, d), axis=1) - R

    # robust (soft L1 beyond a tenth of a pixel's footprint): a limb point on a
    # highlight's edge or a shadow must not pull the fit
    px = float(np.linalg.norm(C)) / cam.fx
    sol = least_squares(resid, np.zeros(3), x_scale=1e-3, loss="soft_l1", f_scale=0.3 * px, xtol=1e-14,
                        ftol=1e-14)
    res = resid(sol.x)
    inl = np.abs(res) < px  # within a pixel of the fitted limb
    s2 = float(res[inl] @ res[inl]) / max(1, int(inl.sum()) - 3)
    # The limb's detection bias depends on how each part of it is lit, which
    # the residuals do not show; a jackknife over eight sectors of the limb
    # (refit leaving each out) measures it, and is the uncertainty reported.
    ang = np.arctan2(pts[:, 1] - c0[1], pts[:, 0] - c0[0])
    sector = ((ang + np.pi) / (2 * np.pi) * 8).astype(int) % 8
    fits = []
    for k in range(8):
        keep = sector != k
        if keep.sum() > 10:
            fits.append(least_squares(lambda o, keep=keep: resid(o)[keep], sol.x, x_scale=1e-3, loss="soft_l1",
                                      f_scale=0.3 * px).x)
    fits = np.asarray(fits)
    n = len(fits)
    sd = np.sqrt((n - 1) / n * np.sum((fits - fits.mean(axis=0)) ** 2, axis=0)) if n > 1 else np.full(3, np.inf)
    depth = float(np.linalg.norm(rig.model.camera_position())) * rel_f * np.abs(np.asarray(cam.forward, float))
    sd = np.hypot(sd, depth)
    doc = {**document_head(rig, "pose"),
           "zero_deg": {}, "tilt_xy_deg": [0.0, 0.0], "offset_m": [float(v) for v in sol.x],
           "std": {f"offset_{a}_m": float(v) for a, v in zip("xyz", sd)},
           "rms_px": float(np.sqrt(s2)) / px, "camera": cam_input,
           "images": inputs, "rejected": [], "silhouette_points": int(len(pts)),
           "silhouette_outliers": int((~inl).sum()),
           "notes": "the sphere's centre from its silhouette; the light arm is calibrated by gonio calibrate light"}
    atomic_write(out, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())
    progress(f"pose: sphere centre from {len(pts)} limb points: offset (mm) "
             + ", ".join(f"{a} {1e3 * v:+.3f} ± {1e3 * e:.2g}" for a, v, e in zip("xyz", sol.x, sd)))
    return doc


def calibrate_pose(rig: RigFile, out, board: BoardSpec = BoardSpec(), camera_file=None, images=None, scene=None,
                   progress=print) -> dict:
    """Board images at several stage poses → each sample axis's zero offset,
    the sample's tilt and offset; writes ``out`` (kind "pose"). A sphere rig:
    the sphere's centre from its silhouette (:func:`calibrate_sphere_pose`)."""
    if not isinstance(rig.model, Gonio4):
        cam, cam_input, rel_f = camera_from(rig, camera_file)
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        return calibrate_sphere_pose(rig, out, cam, cam_input, rel_f, scene, progress)
    cam, cam_input, rel_f = camera_from(rig, camera_file)
    out = Path(out)
    shots, used, rejected = board_views(rig, out, board, images, scene)
    views = []
    for _, path, pose, obj, img in used:
        if pose:
            views.append((path, {**rig.model.home_pose(), **pose}, obj, img))
        else:
            rejected.append({"file": path, "reason": "records no stage positions (not captured by gonio)"})
    if len(views) < MIN_IMAGES:
        raise too_few(images or out, len(views), len(shots), rejected, "are usable")
    geo, sd, rms = fit_stage(rig.model, cam, board, [(p, o, i) for _, p, o, i in views])
    # Along the optical axis the sample's offset trades with the focal length
    # (a narrow field sees f / distance): the focal length's uncertainty adds
    # distance × σf/f there.
    depth = distance_m(rig) * rel_f * np.abs(np.asarray(cam.forward, dtype=np.float64))
    for a, dz in zip("xyz", depth):
        sd[f"offset_{a}_m"] = math.hypot(sd[f"offset_{a}_m"], float(dz))
    doc = {**document_head(rig, "pose"),
           "board": asdict(board), "zero_deg": geo.zero_deg, "tilt_xy_deg": list(geo.tilt_xy_deg),
           "offset_m": list(geo.offset_m), "std": sd, "rms_px": rms, "camera": cam_input,
           "images": [{"file": str(Path(p).relative_to(out.parent)) if Path(p).is_relative_to(out.parent) else p,
                       "sha256": sha256_file(p), "pose": pose} for p, pose, _, _ in views],
           "rejected": rejected,
           "notes": "spin zero is the board's x axis; a rotation of the sample about world z is the yaw zero; "
                    "the light arm's zero is not seen by board images"}
    atomic_write(out, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())
    z = ", ".join(f"{k} {v:+.3f}°" for k, v in geo.zero_deg.items())
    progress(f"pose: {len(views)} views, reprojection RMS {rms:.3f} px; zeros {z}; sample tilt "
             f"({geo.tilt_xy_deg[0]:+.3f}°, {geo.tilt_xy_deg[1]:+.3f}°)")
    return doc


def pose_lines(doc: dict) -> list[str]:
    sd = doc["std"]
    lines = []
    if "silhouette_points" in doc:
        lines.append(f"sphere centre from {doc['silhouette_points']} points of its silhouette "
                     f"({doc.get('silhouette_outliers', 0)} outliers), RMS {doc['rms_px']:.3f} px")
    elif doc["images"]:
        lines.append(f"stage geometry from {len(doc['images'])} board views, reprojection RMS {doc['rms_px']:.3f} px")
    for k, v in doc["zero_deg"].items():
        lines.append(f"  zero of {k}: {v:+.4f}° ± {sd.get(f'zero_{k}_deg', 0.0):.2g}°")
    if "tilt_x_deg" in sd:
        lines.append(f"  sample tilt about world x, y: {doc['tilt_xy_deg'][0]:+.4f}° ± {sd['tilt_x_deg']:.2g}°, "
                     f"{doc['tilt_xy_deg'][1]:+.4f}° ± {sd['tilt_y_deg']:.2g}°")
    if "offset_x_m" in sd:
        lines.append("  sample offset (mm): " + ", ".join(
            f"{a} {1e3 * v:+.3f} ± {1e3 * sd[f'offset_{a}_m']:.2g}" for a, v in zip("xyz", doc["offset_m"])))
    if "light" in doc:
        lo = doc["light_offset_m"]
        lines.append(f"  light from {doc['light']['spots']} mirror spots (RMS {doc['light']['rms_px']:.3f} px): lamp "
                     f"{1e3 * lo[2]:+.3f} ± {1e3 * sd['light_up_m']:.2g} mm up, {1e3 * lo[0]:+.2f} ± "
                     f"{1e3 * sd['light_radial_m']:.2g} mm out")
    lines.append(f"  {doc['notes']}")
    return lines
