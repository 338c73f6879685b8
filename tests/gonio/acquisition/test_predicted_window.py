"""The planner's predicted radiance over the sample's window is the whole frame's, bit for bit: a window
that clipped the sample (a margin dropped, rows off by one) would shorten brackets for the lost pixels."""

import numpy as np
import pytest

from gonio.acquisition import planner
from gonio.physics.brdf import load_material, resolve_material
from gonio.rigs.rigfile import load_rig


@pytest.mark.parametrize("spec", ["sim:gonio4", "sim:sphere"])
def test_the_window_predicts_the_whole_frame_s_radiance(spec, monkeypatch):
    rig = load_rig(spec)
    prior = load_material(resolve_material("gold-ggx"))
    rng = np.random.default_rng(4)
    poses = []
    for _ in range(6):
        pose = rig.model.home_pose()
        for name, a in rig.model.axes.items():
            pose[name] = float(rng.uniform(max(a.min, -80.0), min(a.max, 80.0)))
        poses.append(pose)
    got = [planner.predicted_radiance(rig, prior, p) for p in poses]
    real = rig.model.pixel_geometry
    monkeypatch.setattr(rig.model.__class__, "pixel_geometry",
                        lambda self, pose, cam, window=None, **kw: real(pose, cam, **kw))
    ref = [planner.predicted_radiance(rig, prior, p) for p in poses]
    assert sum(len(r) for r in ref) > 1000
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)
