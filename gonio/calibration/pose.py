"""Geometric calibration, sample pose and axis zeros (issue 7).

``gonio calibrate pose --rig RIG --camera CAM.json -o POSE.json``: board views
at several stage poses (:mod:`gonio.calibration.boards`) and a bundle
adjustment of their corners (:func:`fit_stage`) give each sample axis's zero
offset, the sample's tilt and its offset from the rotation centre, each with
its uncertainty (:class:`gonio.rigs.caldocs.StageGeometry`). A sphere rig has
no stage: the sphere's centre from its silhouette (:func:`calibrate_sphere_pose`).
Each estimate moves the geometry only when it differs from nominal by at
least 2σ (:mod:`gonio.calibration.nominal`, decision 0020).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from drivers.frame import Frame
from drivers.raw import write_dng
from gonio.base.errors import InputError
from gonio.base.files import sha256_file
from gonio.calibration.boards import MIN_IMAGES, board_views, distance_m, reachable, too_few
from gonio.calibration.nominal import K_SIGNIFICANT, keep_nominal, nominal_note
from gonio.calibration.sidefiles import SideFiles
from gonio.rigs.board import BoardSpec
from gonio.rigs.caldocs import StageGeometry, camera_from, document_head
from gonio.rigs.kinematics import Gonio4
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import RigFile

__all__ = ["calibrate_pose", "calibrate_sphere_pose", "camera_frame", "fit_stage", "light_terms",
           "limb_points", "pose_lines", "stage_params"]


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


def stage_params(model) -> list[str]:
    """The names of the stage fit's 8 parameters (as its uncertainties are keyed)."""
    axes = [model.role(r).name for r in ("sample_yaw", "sample_tilt", "sample_spin")]
    return [f"zero_{axes[0]}_deg", f"zero_{axes[1]}_deg", f"zero_{axes[2]}_deg", "tilt_x_deg", "tilt_y_deg",
            "offset_x_m", "offset_y_m", "offset_z_m"]


_N_STAGE = 8


def fit_stage(model, cam, board: BoardSpec, views, free=None) -> tuple[StageGeometry, dict, float]:
    """Least-squares fit of the stage geometry to the board corners seen at
    several stage poses (a bundle adjustment over the 8 parameters, the camera
    held at its calibrated intrinsics and nominal pose). ``views``: [(pose
    read back, object points, image points)]; ``free``: which of the 8 to fit
    (default all; the others held at nominal, 0). Returns (geometry, 1-σ
    uncertainties of the fitted ones, RMS reprojection error in px); the
    uncertainties are the residual-scaled inverse normal matrix."""
    from scipy.optimize import least_squares

    axes = [model.role(r).name for r in ("sample_yaw", "sample_tilt", "sample_spin")]
    free = np.ones(_N_STAGE, dtype=bool) if free is None else np.asarray(free, dtype=bool)
    scale = np.array([0.1, 0.1, 0.1, 0.1, 0.1, 1e-3, 1e-3, 1e-3])

    def geo_of(v):
        x = np.zeros(_N_STAGE)
        x[free] = v
        return StageGeometry({axes[0]: x[0], axes[1]: x[1], axes[2]: x[2]}, (x[3], x[4]), (x[5], x[6], x[7]))

    def resid(v):
        g = geo_of(v)
        return np.concatenate([(_project(model, cam, board, g, pose, obj) - img).reshape(-1)
                               for pose, obj, img in views])

    n = int(free.sum())
    sol = least_squares(resid, np.zeros(n), x_scale=scale[free], method="lm", xtol=1e-12, ftol=1e-12)
    r = sol.fun
    dof = max(1, r.size - n)
    s2 = float(r @ r) / dof
    J = sol.jac
    cov = np.linalg.pinv(J.T @ J) * s2
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    g = geo_of(sol.x)
    names = [k for k, f in zip(stage_params(model), free) if f]
    return g, dict(zip(names, map(float, sd))), math.sqrt(float(r @ r) / max(1, r.size // 2))


def _stage_vector(g: StageGeometry, model) -> np.ndarray:
    axes = [model.role(r).name for r in ("sample_yaw", "sample_tilt", "sample_spin")]
    return np.array([*(g.zero_deg[a] for a in axes), *g.tilt_xy_deg, *g.offset_m], dtype=np.float64)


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

    arm = rig.model.role("light_arm").name
    poses = reachable(rig.model, [{**rig.model.home_pose(), arm: a} for a in (-100.0, -50.0, 50.0, 100.0)])
    rad = rig.radiometry
    full = rig.white_level - rig.black_level
    peak = max(np.asarray(rad.sensitivity) * np.asarray(rad.light_intensity)) / rig.model.light_distance ** 2
    lo, hi = rig.exposure_range
    best, inputs = None, []
    with SideFiles(out) as side:
        r = open_rig(rig, scene)
        with r:
            r.light.on()
            for k, pose in enumerate(poses):
                r.move(pose)
                t = float(min(max(0.3 * full / peak, lo), hi))
                f = r.capture(t, info={"role": "silhouette", "pose_index": k})
                path = write_dng(f, side.frames / f"silhouette-{k:02d}.dng")
                inputs.append({"file": side.rel(path), "sha256": sha256_file(path), "pose": pose})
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
            raise InputError(str(out.with_name(side.frames_name)), f"only {len(pts)} points of the sphere's limb "
                             "stand out; is the sphere in view and lit?")
        d, _ = cam.rays(pts[:, 0], pts[:, 1])
        C = np.asarray(cam.position, dtype=np.float64)
        R = rig.model.radius

        def resid(o):
            return np.linalg.norm(np.cross(o - C, d), axis=1) - R

        # robust (soft L1 beyond a tenth of a pixel's footprint): a limb point on a
        # highlight's edge or a shadow must not pull the fit
        px = float(np.linalg.norm(C)) / cam.fx

        def fit(keep=None, free=None, x0=None):
            free = np.ones(3, dtype=bool) if free is None else free
            x0 = np.zeros(3) if x0 is None else x0

            def r_free(v):
                o = np.zeros(3)
                o[free] = v
                res = resid(o)
                return res if keep is None else res[keep]

            v = least_squares(r_free, x0[free], x_scale=1e-3, loss="soft_l1", f_scale=0.3 * px, xtol=1e-14,
                              ftol=1e-14).x
            o = np.zeros(3)
            o[free] = v
            return o

        o_all = fit()
        res = resid(o_all)
        inl = np.abs(res) < px  # within a pixel of the fitted limb
        s2 = float(res[inl] @ res[inl]) / max(1, int(inl.sum()) - 3)
        # The limb's detection bias depends on how each part of it is lit, which
        # the residuals do not show; a jackknife over eight sectors of the limb
        # (refit leaving each out) measures it, and is the uncertainty reported.
        ang = np.arctan2(pts[:, 1] - c0[1], pts[:, 0] - c0[0])
        sector = ((ang + np.pi) / (2 * np.pi) * 8).astype(int) % 8
        fits = np.asarray([fit(keep=sector != k, x0=o_all) for k in range(8) if (sector != k).sum() > 10])
        n = len(fits)
        sd = np.sqrt((n - 1) / n * np.sum((fits - fits.mean(axis=0)) ** 2, axis=0)) if n > 1 else np.full(3, np.inf)
        depth = float(np.linalg.norm(rig.model.camera_position())) * rel_f * np.abs(np.asarray(cam.forward, float))
        sd = np.hypot(sd, depth)
        o, held = keep_nominal(o_all, sd, lambda free: fit(free=free, x0=o_all))
        names = [f"offset_{a}_m" for a in "xyz"]
        doc = {**document_head(rig, "pose"),
               "zero_deg": {}, "tilt_xy_deg": [0.0, 0.0], "offset_m": [float(v) for v in o],
               "std": {k: float(v) for k, v in zip(names, sd)},
               "estimate": {k: float(v) for k, v in zip(names, o_all)},
               "kept_nominal": [k for k, h in zip(names, held) if h], "significance_sigma": K_SIGNIFICANT,
               "rms_px": float(np.sqrt(s2)) / px,
               "camera": {**cam_input, "file": side.rel(cam_input["file"])} if cam_input else None,
               "images": inputs, "rejected": [], "silhouette_points": int(len(pts)),
               "silhouette_outliers": int((~inl).sum()),
               "notes": "the sphere's centre from its silhouette; the light arm is calibrated by gonio calibrate light"}
        side.commit(doc)
    progress(f"pose: sphere centre from {len(pts)} limb points: offset (mm) "
             + ", ".join(f"{a} {1e3 * v:+.3f} ± {1e3 * e:.2g}" for a, v, e in zip("xyz", o_all, sd))
             + f"; {_kept_summary(doc, 3)}")
    return doc


def calibrate_pose(rig: RigFile, out, board: BoardSpec = BoardSpec(), camera_file=None, images=None, scene=None,
                   progress=print) -> dict:
    """Board images at several stage poses → each sample axis's zero offset,
    the sample's tilt and offset; writes ``out`` (kind "pose"). A sphere rig:
    the sphere's centre from its silhouette (:func:`calibrate_sphere_pose`)."""
    cam, cam_input, rel_f = camera_from(rig, camera_file)
    out = Path(out)
    if not isinstance(rig.model, Gonio4):
        return calibrate_sphere_pose(rig, out, cam, cam_input, rel_f, scene, progress)
    with SideFiles(out) as side:
        shots, used, rejected, scene_path = board_views(rig, side, board, images, scene)
        views = []
        for _, path, pose, obj, img in used:
            if pose:
                views.append((path, {**rig.model.home_pose(), **pose}, obj, img))
            else:
                rejected.append({"file": side.rel(path),
                                 "reason": "records no stage positions (not captured by gonio)"})
        if len(views) < MIN_IMAGES:
            raise too_few(images or out, len(views), len(shots), rejected, "are usable")
        obs = [(p, o, i) for _, p, o, i in views]
        geo, sd, rms = fit_stage(rig.model, cam, board, obs)
        # Along the optical axis the sample's offset trades with the focal length
        # (a narrow field sees f / distance): the focal length's uncertainty adds
        # distance × σf/f there.
        depth = distance_m(rig) * rel_f * np.abs(np.asarray(cam.forward, dtype=np.float64))
        for a, dz in zip("xyz", depth):
            sd[f"offset_{a}_m"] = math.hypot(sd[f"offset_{a}_m"], float(dz))
        names = stage_params(rig.model)
        last = {"rms": rms}

        def refit(free):
            g, _, last["rms"] = fit_stage(rig.model, cam, board, obs, free=free)
            return _stage_vector(g, rig.model)

        x_all = _stage_vector(geo, rig.model)
        x, held = keep_nominal(x_all, np.array([sd[k] for k in names]), refit)
        axes = [rig.model.role(r).name for r in ("sample_yaw", "sample_tilt", "sample_spin")]
        geo = StageGeometry(dict(zip(axes, map(float, x[:3]))), (float(x[3]), float(x[4])),
                            tuple(float(v) for v in x[5:]))
        doc = {**document_head(rig, "pose"),
               "board": asdict(board), "zero_deg": geo.zero_deg, "tilt_xy_deg": list(geo.tilt_xy_deg),
               "offset_m": list(geo.offset_m), "std": sd, "rms_px": last["rms"],
               "estimate": {k: float(v) for k, v in zip(names, x_all)},
               "kept_nominal": [k for k, h in zip(names, held) if h], "significance_sigma": K_SIGNIFICANT,
               "camera": {**cam_input, "file": side.rel(cam_input["file"])} if cam_input else None,
               "images": [{"file": side.rel(p), "sha256": sha256_file(p), "pose": pose} for p, pose, _, _ in views],
               "rejected": rejected, "scene": side.rel(scene_path) if scene_path else None,
               "notes": "spin zero is the board's x axis; a rotation of the sample about world z is the yaw zero; "
                        "the light arm's zero is not seen by board images"}
        side.commit(doc)
    progress(f"pose: {len(views)} views, reprojection RMS {last['rms']:.3f} px; {_kept_summary(doc, len(names))}")
    return doc


def _term(doc: dict, name: str, label: str, value: float, scale: float, unit: str, fmt: str) -> str:
    """One estimate for a person: its value and σ, or, kept nominal, the
    estimate that was not significant."""
    sd, est = doc.get("std", {}), doc.get("estimate", {})
    if name in doc.get("not_observable", []):
        return f"{label}: not observable on this rig, nominal kept"
    if name in doc.get("kept_nominal", []):
        return (f"{label}: {scale * est.get(name, 0.0):{fmt}} ± {scale * sd.get(name, 0.0):.2g}{unit}, "
                f"{nominal_note(doc.get('significance_sigma', K_SIGNIFICANT))}")
    return f"{label}: {scale * value:{fmt}} ± {scale * sd.get(name, 0.0):.2g}{unit}"


def _kept_summary(doc: dict, n: int) -> str:
    k = len(doc.get("kept_nominal", []))
    return (f"{k} of {n} estimates within {doc.get('significance_sigma', K_SIGNIFICANT):g}σ of nominal: nominal kept"
            if k else "every estimate significant")


def light_terms(doc: dict, arm: str, zero: bool = True) -> list[str]:
    """The light's estimates (the arm's zero, with ``zero``; the lamp's height
    and radial place), each with its σ and what became of it."""
    lo = doc["light_offset_m"]
    out = [_term(doc, f"zero_{arm}_deg", "arm zero", doc["zero_deg"].get(arm, 0.0), 1.0, "°", "+.3f")] if zero else []
    return out + [_term(doc, "light_up_m", "lamp up", lo[2], 1e3, " mm", "+.3f"),
                  _term(doc, "light_radial_m", "lamp out", lo[0], 1e3, " mm", "+.2f")]


def pose_lines(doc: dict) -> list[str]:
    sd = doc["std"]
    lines = []
    if "silhouette_points" in doc:
        lines.append(f"sphere centre from {doc['silhouette_points']} points of its silhouette "
                     f"({doc.get('silhouette_outliers', 0)} outliers), RMS {doc['rms_px']:.3f} px")
    elif doc["images"]:
        lines.append(f"stage geometry from {len(doc['images'])} board views, reprojection RMS {doc['rms_px']:.3f} px")
    for k, v in doc["zero_deg"].items():
        lines.append("  " + _term(doc, f"zero_{k}_deg", f"zero of {k}", v, 1.0, "°", "+.4f"))
    if "tilt_x_deg" in sd:
        for i, a in enumerate("xy"):
            lines.append("  " + _term(doc, f"tilt_{a}_deg", f"sample tilt about world {a}", doc["tilt_xy_deg"][i],
                                      1.0, "°", "+.4f"))
    if "offset_x_m" in sd:
        for a, v in zip("xyz", doc["offset_m"]):
            lines.append("  " + _term(doc, f"offset_{a}_m", f"sample offset {a}", v, 1e3, " mm", "+.3f"))
    if "light" in doc:
        lines.append(f"  light from {doc['light']['spots']} mirror spots (RMS {doc['light']['rms_px']:.3f} px):")
        lines += ["    " + t for t in light_terms(doc, "", zero=False)]
    lines.append(f"  {doc['notes']}")
    return lines
