"""Board views for the geometric calibrations: a ChArUco board on the sample
holder at a spread of stage poses (or held in front of a rig without a stage),
captured through the rig (a simulated rig renders it) or read from a folder of
raw images, and its corners detected (OpenCV's aruco module).

Detection works on the raw mosaic itself: the black level is subtracted and
each CFA site divided by its channel's nominal sensitivity, so that a neutral
print reads the same through every filter — no demosaicing, whose
interpolation would move the corners.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from drivers.frame import Frame
from drivers.raw import RAW_SUFFIXES, read_raw, write_dng
from gonio.base.errors import InputError
from gonio.base.tomlfile import dumps_toml, read_toml
from gonio.rigs.board import BoardSpec
from gonio.rigs.kinematics import Gonio4, Unreachable, rot_x, rot_y, rot_z
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import RigFile
from gonio.rigs.scenes import scene_variant

__all__ = ["MIN_CORNERS", "MIN_IMAGES", "board_poses", "board_views", "detect", "distance_m", "held_board_poses",
           "reachable", "too_few"]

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
    return reachable(rig.model, out)


def reachable(model, poses: list[dict]) -> list[dict]:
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


def _capture(rig: RigFile, folder: Path, scene_out: Path, board: BoardSpec, scene):
    """Capture the board at :func:`board_poses` (a simulated rig renders it,
    from a copy of its scene written to ``scene_out``) into ``folder``:
    ([(frame, path, pose)], the scene rendered or None)."""
    scene_path = None
    if rig.backend == "sim":
        scene_path = scene_variant(Path(scene) if scene else rig.scene, scene_out,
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
    r = open_rig(rig, scene_path)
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
    return out, scene_path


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


def distance_m(rig: RigFile) -> float:
    """The nominal camera-to-sample-centre distance, which fixes the scale of a
    narrow-field calibration."""
    return float(np.linalg.norm(rig.model.camera_position()))


def board_views(rig: RigFile, side, board: BoardSpec, images, scene):
    """The board images (captured into the calibration's side files ``side``,
    a :class:`gonio.calibration.sidefiles.SideFiles`, or read from
    ``images``), each detected: (all shots, [(frame, path, pose, object points,
    image points)], [{file, reason}] of those without a usable board (the file
    as the document records it), the scene rendered or None)."""
    scene_path = None
    if images is not None:
        shots = _read_folder(Path(images))
    else:
        shots, scene_path = _capture(rig, side.frames, side.scene, board, scene)
    used, rejected = [], []
    for f, path, pose in shots:
        obj, img, why = detect(f, board, rig.radiometry.sensitivity)
        if obj is None:
            rejected.append({"file": side.rel(path), "reason": why})
        else:
            used.append((f, path, pose, obj, img))
    return shots, used, rejected, scene_path


def too_few(where, n_used: int, n_shots: int, rejected: list, what: str):
    lines = "; ".join(f"{Path(r['file']).name}: {r['reason']}" for r in rejected[:5])
    return InputError(str(where), f"only {n_used} of {n_shots} images {what} (needs {MIN_IMAGES}): {lines}")
