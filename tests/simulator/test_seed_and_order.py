"""The simulator's randomness is seeded by (scene seed, pose, exposure index) — each
part of it matters — and effects run in physical order whatever order a scene lists
them in (issue 15, "tests that catch what they claim": simulator mutants)."""

from __future__ import annotations

import numpy as np

from gonio.rigs.rigfile import load_rig
from simulator.scene import load_scene
from simulator.world import build
from tests.helpers import GONIO4_320

POSE = {"yaw": 10.0, "tilt": -5.0, "spin": 30.0, "light": 50.0}
NOISE = {"shot_noise": {}, "read_noise": {"sigma_e": 3.0}}


def _capture(effects, seed=3, pose_index=2, exposure_index=0, t=0.003):
    sc = load_scene({"scene": {"seed": seed, "material": "gold-ggx"}, "light": {"intensity": [1.0, 0.9, 0.8]},
                     "sensor": {"sensitivity": [3e5, 3.5e5, 2.5e5], "electrons_per_dn": 2.0}, "effects": effects})
    d = build(load_rig(GONIO4_320), sc)
    d.stage.connect()
    d.camera.connect()
    d.light.connect()
    d.light.on()
    d.stage.move(POSE)
    return d.camera.capture(t, 1.0, info={"pose_index": pose_index, "exposure_index": exposure_index}).raw


def test_identical_inputs_give_identical_frames():
    assert np.array_equal(_capture(NOISE), _capture(NOISE))


def test_frames_differ_across_exposure_indices():
    # the same pose, exposure time and scene: only the exposure index differs
    a, b = _capture(NOISE, exposure_index=0), _capture(NOISE, exposure_index=1)
    assert (a != b).mean() > 0.2


def test_frames_differ_across_scene_seeds():
    a, b = _capture(NOISE, seed=3), _capture(NOISE, seed=4)
    assert (a != b).mean() > 0.2


def test_frames_differ_across_poses_indices():
    a, b = _capture(NOISE, pose_index=2), _capture(NOISE, pose_index=3)
    assert (a != b).mean() > 0.2


def test_effects_listed_out_of_order_render_as_in_physical_order():
    # each pair here does not commute: ambient light before or after vignetting,
    # dark current before or after the shot noise, read noise before or after it
    physical = {"ambient_light": {"radiance_rgb": [0.05, 0.05, 0.05]}, "vignetting": {"strength": 1.0},
                "dark_current": {"e_per_s": 2e5}, "shot_noise": {}, "read_noise": {"sigma_e": 3.0}}
    reverse = dict(reversed(list(physical.items())))
    assert list(reverse) != list(physical)
    a, b = _capture(physical), _capture(reverse)
    assert np.array_equal(a, b)
