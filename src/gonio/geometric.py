"""Geometric calibration, camera (issue 7): intrinsics and distortion from
ChArUco board images (OpenCV's aruco module).

``gonio calibrate camera --rig RIG -o CAM.json`` poses a ChArUco board on the
sample holder at a spread of yaw / tilt / spin positions (the simulated rig
renders it; a real rig needs it mounted), or reads a folder of raw images
(``--images``), detects the board's corners in each, and fits a pinhole model
with radial distortion k1, k2 (OpenCV's ``calibrateCameraExtended``, which
also gives each parameter's standard deviation). Images in which the board is
not found, or too few of its corners, are listed with the reason and left
out; the file is written only when enough images remain.

Detection works on the raw mosaic itself: the black level is subtracted and
each CFA site divided by its channel's nominal sensitivity, so that a neutral
print reads the same through every filter — no demosaicing, whose
interpolation would move the corners.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from drivers.frame import Frame
from drivers.raw import RAW_SUFFIXES, read_raw, write_dng
from gonio import __version__
from gonio.board import BoardSpec
from gonio.errors import InputError
from gonio.files import atomic_write, sha256_file
from gonio.kinematics import Gonio4, Unreachable
from gonio.reduce import CAL_FORMAT, CAL_VERSION, read_calibration_doc
from gonio.rigfile import RigFile, load_rig

__all__ = ["BoardSpec", "board_poses", "detect", "calibrate_camera", "MIN_CORNERS", "MIN_IMAGES"]

#: fewest ChArUco corners an image must show to be used (a homography needs 4;
#: 6 leave some redundancy against a mis-detected corner)
MIN_CORNERS = 6
#: fewest usable images for a calibration (OpenCV needs 3 views of a planar
#: target for the full pinhole model; more make the uncertainty honest)
MIN_IMAGES = 6


def held_board_poses(rig: RigFile, board: BoardSpec) -> list[list[float]]:
    """For a rig without a sample stage (simulated): the board held at the
    sample's place, facing the camera, at the spread of orientations
    :func:`board_poses` gives a stage — [rx, ry, rz (deg), x, y, z (m)], board
    frame to world, the board's centre at the origin."""
    import cv2

    # board x along image right (world +y), y along image down (world -z), z away from the camera
    R0 = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    centre = np.array([board.size_m[0] / 2, board.size_m[1] / 2, 0.0])
    out = []
    for yaw, tilt in _ORIENTATIONS:
        for spin in (0.0, 30.0):
            from gonio.kinematics import rot_x, rot_y, rot_z

            R = rot_z(math.radians(yaw)) @ rot_y(math.radians(tilt)) @ rot_x(math.radians(spin)) @ R0
            rv = np.degrees(cv2.Rodrigues(R)[0].reshape(-1))
            out.append([*map(float, rv), *map(float, -R @ centre)])
    return out


#: (yaw, tilt) of the board views, degrees: frontal, ±30° about each axis, four diagonals, four steep ones
_ORIENTATIONS = ((0, 0), (-30, 0), (30, 0), (0, -30), (0, 30), (-20, -20), (20, 20), (-20, 20), (20, -20),
                 (-35, 15), (35, -15), (10, -35), (-10, 35))


def board_poses(rig: RigFile) -> list[dict]:
    """Stage poses that show the board to the camera at a spread of angles
    (yaw and tilt up to 35°, two spins), lit by the light arm at 30° — the
    spread of orientations a planar-target calibration needs (Zhang 2000)."""
    if not isinstance(rig.model, Gonio4):
        raise InputError(rig.source, "this rig cannot pose a board (no sample stage); calibrate the camera from a "
                         "folder of board images with --images")
    names = {r: rig.model.role(r).name for r in ("sample_yaw", "sample_tilt", "sample_spin", "light_arm")}
    home = rig.model.home_pose()
    out = []
    for yaw, tilt in _ORIENTATIONS:
        for spin in (0.0, 30.0):
            out.append({**home, names["sample_yaw"]: float(yaw), names["sample_tilt"]: float(tilt),
                        names["sample_spin"]: spin, names["light_arm"]: 30.0})
    return _reachable(rig.model, out)


def _reachable(model, poses: list[dict]) -> list[dict]:
    """The poses this rig's limits and light–camera separation allow."""
    keep = []
    for p in poses:
        try:
            model.check_pose(p)
        except Unreachable:
            continue
        keep.append(p)
    return keep


def _gray(frame: Frame, sensitivity) -> np.ndarray:
    """The raw mosaic balanced per CFA site (black subtracted, divided by the
    channel's sensitivity), scaled to 8 bits at its 99.5th percentile."""
    sig = frame.raw.astype(np.float64) - frame.black_map()
    bal = sig / np.asarray(sensitivity, dtype=np.float64)[frame.channel_map()]
    top = float(np.percentile(bal, 99.5))
    if not top > 0:
        return np.zeros(bal.shape, dtype=np.uint8)
    return np.clip(bal / top * 230.0, 0, 255).astype(np.uint8)


def detect(frame: Frame, board: BoardSpec, sensitivity) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """(object points (n, 3), image points (n, 2), "") for a usable image, or
    (None, None, reason)."""
    import cv2

    b = board.opencv()
    corners, ids, marker_corners, marker_ids = cv2.aruco.CharucoDetector(b).detectBoard(_gray(frame, sensitivity))
    if marker_ids is None or len(marker_ids) == 0:
        return None, None, f"no ArUco markers of {board.dictionary} found (is the board in view, lit, and the one " \
                           "configured?)"
    n = 0 if ids is None else len(ids)
    if n < MIN_CORNERS:
        return None, None, f"only {n} board corners found from {len(marker_ids)} markers (needs {MIN_CORNERS}; " \
                           "is the board the configured one, in focus and fully in view?)"
    obj = b.getChessboardCorners()[ids.reshape(-1)]
    return obj.astype(np.float64), corners.reshape(-1, 2).astype(np.float64), ""


def _capture(rig_spec: str, rig: RigFile, folder: Path, board: BoardSpec, scene) -> list[tuple[Frame, str, dict]]:
    """Capture the board at :func:`board_poses` (a simulated rig renders it)."""
    from gonio.demo import scene_variant
    from gonio.rig import open_rig
    from gonio.tomlfile import dumps_toml, read_toml

    scene_path = None
    if rig.backend == "sim":
        scene_path = scene_variant(Path(scene) if scene else rig.scene, folder / "board-scene.toml",
                                   {"name": "holder", "model": "lambert", "diffuse": 0.9})
        doc = read_toml(scene_path, "scene")
        doc.pop("material", None)
        doc.setdefault("board", {k: v for k, v in asdict(board).items()})
        held = not isinstance(rig.model, Gonio4)
        if held:  # no stage to pose it: the board is held in front of the sample
            doc["board"]["poses"] = held_board_poses(rig, board)
        scene_path.write_text(dumps_toml(doc))
        poses = ([rig.model.home_pose()] * len(doc["board"]["poses"])) if held else board_poses(rig)
    else:
        poses = board_poses(rig)
    rad = rig.radiometry
    peak_rate = max(np.asarray(rad.sensitivity) * np.asarray(rad.light_intensity))
    full = rig.white_level - rig.black_level
    lo, hi = rig.exposure_range
    out = []
    r = open_rig(rig_spec, scene_path)
    with r:
        r.light.on()
        for k, pose in enumerate(poses):
            r.move(pose)
            g = rig.model.pixel_geometry(pose, rig.camera)
            ok = g.hit & (g.wi[..., 2] > 0)
            irr = float(np.max(g.wi[..., 2][ok] / g.light_distance[ok] ** 2)) if ok.any() else 1.0
            t = float(min(max(0.6 * full / (peak_rate * 0.9 / math.pi * irr), lo), hi))
            f = r.capture(t, info={"role": "board", "pose_index": k})
            path = write_dng(f, folder / f"board-{k:02d}.dng")
            out.append((f, str(path), pose))
        r.light.off()
    return out


def _read_folder(folder: Path) -> list[tuple[Frame, str, dict]]:
    if not folder.is_dir():
        raise InputError(str(folder), "no such folder of board images")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in RAW_SUFFIXES)
    if not files:
        raise InputError(str(folder), f"holds no raw images ({', '.join(sorted(RAW_SUFFIXES))})")
    out = []
    for p in files:
        try:
            f = read_raw(p)
        except ValueError as e:
            raise InputError(str(p), str(e).split(": ", 1)[-1]) from None
        out.append((f, str(p), dict(f.positions)))
    return out


#: widest normalised image radius (half-diagonal / f) below which the
#: principal point, the aspect ratio and the distortion are not determinable
#: from a planar target and are held at their nominal values (decision 0016)
NARROW_FIELD = 0.15


def distance_m(rig: RigFile) -> float:
    """The nominal camera-to-sample-centre distance, which fixes the scale of a
    narrow-field calibration."""
    return float(np.linalg.norm(rig.model.camera_position()))


def _fit(used, board: BoardSpec, c, distance, tolerance):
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
    if narrow:
        centre = np.array([board.squares_x * board.square_m / 2, board.squares_y * board.square_m / 2, 0.0])
        d = np.array([np.linalg.norm(cv2.Rodrigues(rv)[0] @ centre + tv.reshape(-1)) for rv, tv in zip(rvecs, tvecs)])
        scale = distance / float(np.mean(d))
        rel = math.hypot(float(np.std(d, ddof=1)) / math.sqrt(len(d)) / float(np.mean(d)), tolerance / distance)
        for k in ("fx", "fy"):
            est[k] *= scale
            std[k] = est[k] * rel
        for k in ("cx", "cy", "k1", "k2"):
            std[k] = 0.0  # held at the nominal value, not estimated
    return est, std, float(rms), np.asarray(per_view).reshape(-1), "narrow" if narrow else "full"


def _board_views(rig_spec: str, rig: RigFile, out: Path, board: BoardSpec, images, scene):
    """The board images (captured beside ``out``, or read from ``images``),
    each detected: (all shots, [(frame, path, pose, object points, image
    points)], [{file, reason}] of those without a usable board)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    if images is not None:
        shots = _read_folder(Path(images))
    else:
        folder = out.with_name(out.stem + ".frames")
        folder.mkdir(parents=True, exist_ok=True)
        shots = _capture(rig_spec, rig, folder, board, scene)
    used, rejected = [], []
    for f, path, pose in shots:
        obj, img, why = detect(f, board, rig.radiometry.sensitivity)
        if obj is None:
            rejected.append({"file": path, "reason": why})
        else:
            used.append((f, path, pose, obj, img))
    return shots, used, rejected


def _too_few(where, n_used: int, n_shots: int, rejected: list, what: str):
    lines = "; ".join(f"{Path(r['file']).name}: {r['reason']}" for r in rejected[:5])
    return InputError(str(where), f"only {n_used} of {n_shots} images {what} (needs {MIN_IMAGES}): {lines}")


def calibrate_camera(rig_spec: str, out, board: BoardSpec = BoardSpec(), images=None, scene=None,
                     distance_tolerance_m: float = 1e-3, progress=print) -> dict:
    """Capture (or read) board images, calibrate, write ``out``; returns the document."""
    rig = load_rig(rig_spec)
    out = Path(out)
    shots, used, rejected = _board_views(rig_spec, rig, out, board, images, scene)
    if len(used) < MIN_IMAGES:
        raise _too_few(images or out, len(used), len(shots), rejected, "show the board well enough")
    w, h = rig.camera.width, rig.camera.height
    if any(u[0].raw.shape != (h, w) for u in used):
        bad = next(u[1] for u in used if u[0].raw.shape != (h, w))
        raise InputError(bad, f"image of {used[0][0].raw.shape[1]}×{used[0][0].raw.shape[0]} pixels; the rig's "
                         f"camera is {w}×{h}")
    c = rig.camera
    est, std, rms, per_view, mode = _fit(used, board, c, distance_m(rig), distance_tolerance_m)
    images_doc = [{"file": str(Path(p).relative_to(out.parent)) if Path(p).is_relative_to(out.parent) else p,
                   "sha256": sha256_file(p), "pose": pose, "corners": int(len(obj)), "error_px": float(e)}
                  for (_, p, pose, obj, _), e in zip(used, np.asarray(per_view).reshape(-1))]
    doc = {"format": CAL_FORMAT, "version": CAL_VERSION, "kind": "camera", "rig": rig.name, "rig_source": rig.source,
           "date": datetime.now(UTC).isoformat(timespec="seconds"), "gonio_version": __version__,
           "board": asdict(board), "camera": {"width": w, "height": h, **est}, "std": std, "model": mode,
           "held_nominal": ["cx", "cy", "k1", "k2", "fy/fx"] if mode == "narrow" else [],
           "distance_m": distance_m(rig), "distance_tolerance_m": distance_tolerance_m,
           "nominal": {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "k1": c.k1, "k2": c.k2},
           "rms_px": float(rms), "images": images_doc, "rejected": rejected}
    atomic_write(out, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())
    progress(f"camera: {len(used)} of {len(shots)} images used, reprojection RMS {rms:.3f} px; "
             f"fx {est['fx']:.2f} ± {std['fx']:.2f} (nominal {c.fx:g})")
    return doc


def camera_lines(doc: dict) -> list[str]:
    """A camera calibration document, for a person."""
    cam, std, nom = doc["camera"], doc["std"], doc.get("nominal", {})
    lines = [f"camera {cam['width']}×{cam['height']}, {doc.get('model', 'full')} field model, reprojection RMS "
             f"{doc['rms_px']:.3f} px, {len(doc['images'])} images used, {len(doc['rejected'])} rejected"]
    held = set(doc.get("held_nominal", []))
    for k in ("fx", "fy", "cx", "cy", "k1", "k2"):
        n = f" (nominal {nom[k]:g})" if k in nom else ""
        unc = "held at nominal" if k in held else f"± {std[k]:.2g}"
        lines.append(f"  {k} = {cam[k]:.6g} {unc}{n}")
    if doc.get("model") == "narrow":
        lines.append(f"  scale from the camera-to-sample distance {doc['distance_m']:g} m "
                     f"± {1e3 * doc['distance_tolerance_m']:g} mm")
    for r in doc["rejected"]:
        lines.append(f"  rejected {r['file']}: {r['reason']}")
    return lines


# ------------------------------------------------------------------ sample pose and axis zeros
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


def _camera_frame(cam) -> tuple[np.ndarray, np.ndarray]:
    """(R_cw, C): world → OpenCV camera coordinates, p_c = R_cw (p_w - C)."""
    return np.array([cam.right, cam.down, cam.forward], dtype=np.float64), np.asarray(cam.position, dtype=np.float64)


def _board_to_local(board: BoardSpec):
    """Board frame (OpenCV: origin at a corner, z into the board) → sample
    local: p_local = F p_board + o (simulator.board's convention)."""
    lx, ly = board.squares_x * board.square_m, board.squares_y * board.square_m
    return np.diag([1.0, -1.0, -1.0]), np.array([-lx / 2, ly / 2, 0.0])


def _project(model, cam, board: BoardSpec, geo: StageGeometry, pose: dict, obj: np.ndarray) -> np.ndarray:
    import cv2

    R_cw, C = _camera_frame(cam)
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


def _camera_from(rig: RigFile, camera_file, doc: dict | None = None):
    """The rig's camera with the intrinsics of a camera calibration file (or
    nominal), its record for the manifest, and the focal length's relative
    uncertainty (0 for nominal: unknown, not zero — the caller says so)."""
    from dataclasses import replace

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


def calibrate_sphere_pose(rig: RigFile, rig_spec: str, out: Path, cam, cam_input, rel_f: float, scene,
                          progress=print) -> dict:
    """A sphere rig's sample pose: the sphere's centre, from its silhouette.
    Frames lit from four arm angles are combined (each pixel's brightest), the
    limb is found to a fraction of a pixel, and the centre fitted so that every
    limb pixel's ray passes the sphere tangentially: |(o − C) × d| = R."""
    from scipy.optimize import least_squares

    from gonio.rig import open_rig

    folder = out.with_name(out.stem + ".frames")
    folder.mkdir(parents=True, exist_ok=True)
    arm = rig.model.role("light_arm").name
    poses = _reachable(rig.model, [{**rig.model.home_pose(), arm: a} for a in (-100.0, -50.0, 50.0, 100.0)])
    rad = rig.radiometry
    full = rig.white_level - rig.black_level
    peak = max(np.asarray(rad.sensitivity) * np.asarray(rad.light_intensity)) / rig.model.light_distance ** 2
    lo, hi = rig.exposure_range
    best, inputs = None, []
    r = open_rig(rig_spec, scene)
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
    doc = {"format": CAL_FORMAT, "version": CAL_VERSION, "kind": "pose", "rig": rig.name, "rig_source": rig.source,
           "date": datetime.now(UTC).isoformat(timespec="seconds"), "gonio_version": __version__,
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


def calibrate_pose(rig_spec: str, out, board: BoardSpec = BoardSpec(), camera_file=None, images=None, scene=None,
                   progress=print) -> dict:
    """Board images at several stage poses → each sample axis's zero offset,
    the sample's tilt and offset; writes ``out`` (kind "pose"). A sphere rig:
    the sphere's centre from its silhouette (:func:`calibrate_sphere_pose`)."""
    rig = load_rig(rig_spec)
    if not isinstance(rig.model, Gonio4):
        cam, cam_input, rel_f = _camera_from(rig, camera_file)
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        return calibrate_sphere_pose(rig, rig_spec, out, cam, cam_input, rel_f, scene, progress)
    cam, cam_input, rel_f = _camera_from(rig, camera_file)
    out = Path(out)
    shots, used, rejected = _board_views(rig_spec, rig, out, board, images, scene)
    views = []
    for _, path, pose, obj, img in used:
        if pose:
            views.append((path, {**rig.model.home_pose(), **pose}, obj, img))
        else:
            rejected.append({"file": path, "reason": "records no stage positions (not captured by gonio)"})
    if len(views) < MIN_IMAGES:
        raise _too_few(images or out, len(views), len(shots), rejected, "are usable")
    geo, sd, rms = fit_stage(rig.model, cam, board, [(p, o, i) for _, p, o, i in views])
    # Along the optical axis the sample's offset trades with the focal length
    # (a narrow field sees f / distance): the focal length's uncertainty adds
    # distance × σf/f there.
    depth = distance_m(rig) * rel_f * np.abs(np.asarray(cam.forward, dtype=np.float64))
    for a, dz in zip("xyz", depth):
        sd[f"offset_{a}_m"] = math.hypot(sd[f"offset_{a}_m"], float(dz))
    doc = {"format": CAL_FORMAT, "version": CAL_VERSION, "kind": "pose", "rig": rig.name, "rig_source": rig.source,
           "date": datetime.now(UTC).isoformat(timespec="seconds"), "gonio_version": __version__,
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


# ------------------------------------------------------------------ the light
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
        return _reachable(rig.model, [{**rig.model.home_pose(), arm: a}
                                      for a in (15.0, 30.0, 50.0, 70.0, 90.0, 110.0, 130.0, -20.0, -45.0, -80.0)])
    names = {r: rig.model.role(r).name for r in ("sample_yaw", "sample_tilt", "sample_spin", "light_arm")}
    home = rig.model.home_pose()
    out = []
    for yaw in (10.0, 17.0, 25.0, 32.0):
        for d in (-0.6, 0.0, 0.6):
            for tilt in (-0.4, 0.4):
                out.append({**home, names["sample_yaw"]: yaw, names["sample_tilt"]: tilt, names["sample_spin"]: 0.0,
                            names["light_arm"]: 2 * yaw + d})
    return _reachable(rig.model, out)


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
    R_cw, _ = _camera_frame(cam)
    K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
    img, _ = cv2.projectPoints(((X - C) @ R_cw.T).reshape(1, 1, 3), np.zeros(3), np.zeros(3), K,
                               np.array([cam.k1, cam.k2, 0.0, 0.0, 0.0]))
    return img.reshape(2)


def calibrate_light(rig_spec: str, out, pose_file, camera_file=None, scene=None, progress=print) -> dict:
    """The light arm's zero and the lamp's height and radial displacement from
    the spot a mirror sample reflects at a set of near-specular poses; writes
    ``out``: the pose calibration ``pose_file`` with the light added."""
    from scipy.optimize import least_squares

    from gonio.demo import scene_variant
    from gonio.rig import open_rig

    rig = load_rig(rig_spec)
    cam, _, _ = _camera_from(rig, camera_file)
    if pose_file is not None:
        stage = read_pose(pose_file)
        base = json.loads(Path(pose_file).read_text())
    elif isinstance(rig.model, Gonio4):
        raise InputError("--pose", "a rig with a sample stage needs its pose calibration first (gonio calibrate pose)")
    else:  # a sphere rig: nothing but the light moves
        stage = StageGeometry({})
        base = {"format": CAL_FORMAT, "version": CAL_VERSION, "kind": "pose", "rig": rig.name,
                "rig_source": rig.source, "zero_deg": {}, "tilt_xy_deg": [0.0, 0.0], "offset_m": [0.0, 0.0, 0.0],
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
    r = open_rig(rig_spec, scene_path)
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
