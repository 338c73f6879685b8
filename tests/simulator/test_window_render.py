"""The simulator renders only the sample's window (issue 16): every frame is
bit for bit the frame of the whole-image path (``World.window = None``), for
the bundled scenes, the misaligned ones, the boards, and scenes with every
effect and the sample cut by the frame's edge or out of view."""

from dataclasses import replace

import numpy as np
import pytest

from gonio.rigs.rigfile import load_rig, resolve_rig
from simulator.scene import load_scene
from simulator.world import build
from tests.helpers import GONIO4_320, SPHERE_256

RIGS = resolve_rig("sim:gonio4").parent
EVERY = {"ambient_light": {"radiance_rgb": [1e-3, 2e-3, 3e-3]}, "vignetting": {}, "lens_distortion": {"k1": -0.3, "k2": 0.1},
         "hot_pixels": {}, "dark_current": {}, "shot_noise": {}, "read_noise": {}, "light_drift": {},
         "camera_intrinsics": {"fx_scale": 1.02, "fy_scale": 0.99, "cx_shift_px": 7.0, "cy_shift_px": -5.0},
         "light_offset": {"radial_m": 0.01, "along_m": 0.02, "up_m": -0.01}}
G4_POSES = [{"yaw": 20.0, "tilt": -15.0, "spin": 30.0, "light": 50.0}, {"yaw": -60.0, "tilt": 40.0, "spin": 0.0,
                                                                        "light": -90.0}]
SPHERE_POSES = [{"light": 90.0}, {"light": -150.0}]
BOARD = {"squares_x": 5, "squares_y": 5, "square_m": 0.009, "marker_m": 0.0065}


def every(offset, material="gold-ggx", seed=3):
    return {"scene": {"seed": seed, "material": material}, "effects": {
        **EVERY, "sample_misalignment": {"tilt_deg": 2.0, "tilt_azimuth_deg": 40.0, "offset_m": offset}}}


def frames(rig, scene, poses, window):
    dev = build(load_rig(rig), load_scene(scene))
    dev.world.window = window
    for d in (dev.stage, dev.camera, dev.light):
        d.connect()
    dev.light.on()
    out = [dev.camera.capture(0.01, info={"pose_index": 0}).raw]  # the home pose
    for i, p in enumerate(poses, 1):
        dev.stage.move(p)
        out.append(dev.camera.capture(0.01, info={"pose_index": i}).raw)
    return np.stack(out), dev.world


CASES = {
    "gonio4": (GONIO4_320, RIGS / "gonio4-scene.toml", G4_POSES),
    "gonio4 misaligned": (GONIO4_320, RIGS / "gonio4-misaligned-scene.toml", G4_POSES),
    "gonio4 every effect": (GONIO4_320, every([0.0, 0.0, 0.0]), G4_POSES),
    "gonio4 cut by the frame's edge": (GONIO4_320, every([0.0, 0.02, 0.012]), G4_POSES),
    "gonio4 out of view": (GONIO4_320, every([0.0, 0.2, 0.0]), G4_POSES[:1]),  # (with the lens's distortion)
    "gonio4 board": (GONIO4_320, {"scene": {"seed": 1}, "board": BOARD, "light": {"intensity": [1.0, 0.8, 0.6]},
                                  "effects": {"lens_distortion": {"k1": -0.2}, "shot_noise": {}}}, G4_POSES),
    "sphere": (SPHERE_256, RIGS / "sphere-scene.toml", SPHERE_POSES),
    "sphere misaligned": (SPHERE_256, RIGS / "sphere-misaligned-scene.toml", SPHERE_POSES),
    "sphere every effect": (SPHERE_256, every([0.001, 0.006, -0.004], "plastic-beckmann"), SPHERE_POSES),
    "sphere cut by the frame's edge": (SPHERE_256, every([0.0, 0.02, 0.02], "plastic-beckmann"), SPHERE_POSES),
    "sphere held board": (SPHERE_256, {"scene": {"seed": 1}, "board": {**BOARD, "poses": [
        [0, 0, 0, 0.0, -0.0225, 0.0225], [20.0, -10.0, 5.0, 0.002, -0.02, 0.02], [0, 0, 0, 0.0, 0.03, 0.0]]},
        "light": {"intensity": [1.0, 0.8, 0.6]}, "effects": {"lens_distortion": {"k1": 0.1}, "read_noise": {}}},
        SPHERE_POSES),
    # ideal scenes: nothing acts on the whole frame, so only the lit window's DN are computed
    "gonio4 ideal": (GONIO4_320, {"scene": {"seed": 1, "material": "gold-ggx"}}, G4_POSES),
    "gonio4 ideal misaligned": (GONIO4_320, {"scene": {"seed": 1, "material": "gold-ggx"}, "effects": {
        "sample_misalignment": {"tilt_deg": 1.0, "offset_m": [0.0, 0.021, -0.003]}, "lens_distortion": {"k1": 0.2}}},
        G4_POSES),
    "sphere ideal held board": (SPHERE_256, {"scene": {"seed": 1}, "board": {**BOARD, "poses": [
        [10.0, 0, 0, 0.0, -0.0225, 0.0225], [0, 0, 0, 0.01, 0.03, 0.0], [0, 0, 0, 0.0, 0.3, 0.0]]},
        "light": {"intensity": [1.0, 0.8, 0.6]}}, SPHERE_POSES),
    "bundled gonio4 (5 MP)": ("sim:gonio4", RIGS / "gonio4-misaligned-scene.toml", G4_POSES[:1]),
    "bundled gonio4 (5 MP) ideal": ("sim:gonio4", {"scene": {"seed": 1, "material": "gold-ggx"}}, G4_POSES),
    "bundled sphere (1.4 MP)": ("sim:sphere", every([0.0005, -0.0003, 0.0002], "plastic-beckmann"), []),
}


@pytest.mark.parametrize("case", list(CASES))
def test_windowed_frames_are_the_whole_frame_s_bit_for_bit(case):
    rig, scene, poses = CASES[case]
    ref, _ = frames(rig, scene, poses, window=None)
    got, world = frames(rig, scene, poses, window=True)
    assert np.array_equal(got, ref)
    w = world.geometry().window
    h, wd = world.camera_model.height, world.camera_model.width
    if case != "gonio4 out of view":
        # the frames show the sample (the comparison is not of black frames) in a window smaller than the frame
        assert (ref > 2 * ref.min() + 50).sum() > 100
        assert 0 < (w[1] - w[0]) * (w[3] - w[2]) < (0.85 if rig == SPHERE_256 else 0.6) * h * wd, w
    else:
        assert w[0] == w[1]
    # the simulator never holds the whole image's rays (770 MB at 24 MP), only a window's
    assert world.camera_model._window_rays[0] != (0, h, 0, wd)


def test_the_cosine_to_the_axis_is_the_whole_image_rays_one():
    """Vignetting's cos of each ray to the optical axis, computed a few rows at a time, is the one of the whole
    image's rays, bit for bit (at a size where the rows come in several blocks)."""
    dev = build(load_rig("sim:sphere"), load_scene({"scene": {"seed": 1, "material": "gold-ggx"}, "effects": {
        "lens_distortion": {"k1": -0.2, "k2": 0.05}, "camera_intrinsics": {"cx_shift_px": 30.0}}}))
    cam = replace(dev.world.camera_model)
    rays, _ = cam.rays()
    assert cam.height * cam.width > 4 * (1 << 18)  # several blocks of rows
    assert np.array_equal(dev.world.cos_off_axis, np.einsum("...i,i->...", rays, cam.forward))
    assert "_window_rays" not in dev.world.camera_model.__dict__
