"""What a rig can reach and resolve (issue 16): the θd range of its light arm,
the reachable bins, their coverage weighted by the (ωi, ωo) measure, and the
bins narrower in θh than a pixel's step — each against values worked out here."""

import math

import numpy as np
import pytest

from gonio.physics.geometry import to_half_diff
from gonio.physics.table import (
    REACHABLE_KEY,
    THETA_H_STEP_KEY,
    BRDFTable,
    above_horizon,
    bin_measure,
    coverage_counts,
    reachable_bins,
)
from gonio.rigs.rigfile import load_rig
from tests.helpers import pinhole_geometry


@pytest.mark.parametrize("spec", ["sim:sphere", "sim:gonio4"])
def test_the_theta_d_range_is_half_the_light_camera_angle_over_the_arms_travel(spec):
    # both bundled arms travel −170…170° with an 8° separation: the light–camera angle runs 8…170°, θd 4…85°
    # (a range without the separation started at 0; one without the halving ran to 170)
    assert load_rig(spec).model.theta_d_range() == (4.0, 85.0)


def test_the_theta_d_range_folds_an_arm_that_passes_behind_the_sample():
    from dataclasses import replace

    m = load_rig("sim:sphere").model
    arm = m.role("light_arm")
    # an arm from 20° to 250°: the angle to the camera rises to 180° (behind the sample) and falls to 110°
    axes = {**m.axes, arm.name: replace(arm, min=20.0, max=250.0)}
    assert replace(m, axes=axes).theta_d_range() == (10.0, 90.0)
    axes = {**m.axes, arm.name: replace(arm, min=-30.0, max=-10.0)}
    assert replace(m, axes=axes).theta_d_range() == (5.0, 15.0)


def test_reachable_bins_are_above_the_horizon_and_meet_the_theta_d_range():
    shape = (9, 9, 18)  # θd bins 10° wide
    r = reachable_bins(shape, (12.0, 50.0))
    cols = np.flatnonzero(r.any(axis=(0, 2)))
    assert list(cols) == [1, 2, 3, 4]  # [10, 20) … [40, 50): [50, 60) only touches 50°
    assert not (r & ~above_horizon(shape)).any()
    assert np.array_equal(r[:, 1:5], above_horizon(shape)[:, 1:5])


def test_the_bin_measure_integrates_the_measure_of_direction_pairs():
    # ∫ sin θh cos θd sin θd dθh dθd dφd over θh, θd ∈ [0, π/2], φd ∈ [0, π] = 1 · ½ · π (the midpoint rule of
    # each bin: close to it at MERL's resolution); a measure without cos θd integrates to π, without sin θh to π²/4
    w = bin_measure((90, 90, 180))
    assert w.sum() == pytest.approx(math.pi / 2, rel=1e-3)
    # and one bin's value, by hand: θh bin 10 spans ((10/90)², (11/90)²)·90°, its centre at ((10.5/90)²)·90°
    th, dth = (10.5 / 90) ** 2 * math.pi / 2, ((11 / 90) ** 2 - (10 / 90) ** 2) * math.pi / 2
    td, dtd, dpd = 30.5 * math.pi / 180, math.pi / 180, math.pi / 180
    assert w[10, 30, 7] == pytest.approx(math.sin(th) * dth * math.sin(td) * math.cos(td) * dtd * dpd, rel=1e-12)


def test_coverage_of_the_reachable_bins_per_channel_and_weighted():
    shape = (9, 9, 18)
    t = BRDFTable(shape, {REACHABLE_KEY: [12.0, 50.0], THETA_H_STEP_KEY: 3.0})
    reach = reachable_bins(shape, (12.0, 50.0))
    idx = np.argwhere(reach)
    rng = np.random.default_rng(4)
    green = idx[rng.choice(len(idx), 40, replace=False)]
    t.count[tuple(green.T) + (1,)] = 1  # 40 reachable bins measured in green
    t.count[tuple(green[:10].T) + (0,)] = 1  # 10 of them in red and blue too
    t.count[tuple(green[:10].T) + (2,)] = 1
    t.count[0, 0, 0, :] = 1  # a measured bin outside the θd range (θd 0–10°): not counted as reachable
    cov = coverage_counts(t)["reachable"]
    assert cov["bins"] == int(reach.sum()) and cov["per_channel"] == [10, 40, 10] and cov["all_channels"] == 10
    # weighted by sin θh sin θd cos θd × the bin's extent, computed here from the bin centres
    nh, nd, nphi = shape
    th = ((np.arange(nh) + 0.5) / nh) ** 2 * math.pi / 2
    dth = ((np.arange(1, nh + 1) / nh) ** 2 - (np.arange(nh) / nh) ** 2) * math.pi / 2
    td = (np.arange(nd) + 0.5) * math.pi / 2 / nd
    w = (np.sin(th) * dth)[:, None, None] * (np.sin(td) * np.cos(td))[None, :, None] * np.ones(nphi)
    total = w[reach].sum()
    assert cov["weighted_per_channel"][1] == pytest.approx(w[tuple(green.T)].sum() / total, rel=1e-12)
    assert cov["weighted_all_channels"] == pytest.approx(w[tuple(green[:10].T)].sum() / total, rel=1e-12)
    # θh bins narrower than 3°: widths (2i + 1)/81 · 90° < 3° for i = 0 (1.1°) and 1 (3.3° is not)
    assert cov["finer_than_a_pixel"] == int(reach[0].sum())
    assert cov["finer_than_a_pixel_measured"] == int(sum(g[0] == 0 for g in green))
    # a table whose metadata lacks or mangles the range has no reachable block (and no error)
    for bad in (None, [50.0, 12.0], ["a", 1], [0, float("nan")], {"lo": 1}):
        t.metadata[REACHABLE_KEY] = bad
        assert "reachable" not in coverage_counts(t)


@pytest.mark.parametrize("spec, pose", [("sim:sphere", {"light": 60.0}),
                                        ("sim:gonio4", {"yaw": 0.0, "tilt": 0.0, "spin": 0.0, "light": 40.0})])
def test_the_theta_h_step_is_what_theta_h_does_between_neighbouring_pixels(spec, pose):
    """The step the rig model predicts, against θh of neighbouring pixels from the pinhole written in the tests:
    at the middle of the sphere's image (where it is least) and over the flat sample."""
    rf = load_rig(spec)
    pose = {**rf.model.home_pose(), **pose}
    hit, wi, wo, _, _ = pinhole_geometry(rf, pose)
    th, _, _, _ = to_half_diff(wi, wo)
    v, u = rf.camera.height // 2, rf.camera.width // 2
    assert hit[v, u] and hit[v, u + 1] and hit[v + 1, u]
    step = math.degrees(math.hypot(th[v, u + 1] - th[v, u], th[v + 1, u] - th[v, u]))
    # the largest neighbour step over the sample's middle, against the model's (a small-angle estimate)
    predicted = rf.model.theta_h_step_deg(rf.camera)
    if spec == "sim:sphere":
        # θh's gradient is the normal's turn per pixel; its size is the same in any direction on the screen
        assert step == pytest.approx(predicted, rel=0.05)
    else:
        grad = np.hypot(np.diff(th, axis=1)[:-1, :], np.diff(th, axis=0)[:, :-1])[hit[:-1, :-1] & hit[1:, 1:]]
        assert np.degrees(grad).max() <= predicted * 1.05 and np.degrees(np.median(grad)) >= predicted * 0.3


@pytest.mark.parametrize("spec, side, megapixels", [("sim:sphere", (1360, 1024), 1.3), ("sim:sphere-24mp", (6000, 4000), 24)])
def test_the_bundled_sphere_rigs_are_real_sensors_filled_by_the_sphere(spec, side, megapixels):
    rf = load_rig(spec)
    cam, m = rf.camera, rf.model
    assert (cam.width, cam.height) == side and cam.width * cam.height >= megapixels * 1e6 * 0.99
    # the sphere's silhouette: a cone of half-angle asin(R/D) about the axis, radius f·tan of it on the sensor
    diameter = 2 * cam.fx * math.tan(math.asin(m.radius / m.camera_distance))
    assert 0.8 * cam.height <= diameter < cam.height  # most of the short side, and all of the sphere in view


@pytest.mark.slow
def test_one_pose_of_the_bundled_sphere_measures_its_theta_d_slice_in_every_channel(tmp_path):
    """Issue 16's point: at the bundled 1.4 MP resolution a θd slice's pose (with its neighbours') holds a red,
    a green and a blue pixel in nearly every bin of the slice, by the measure (at the 256-pixel size of before,
    a full run held 9 % of the bins in all three channels); the θh bins narrower than a pixel are the rest."""
    from gonio.acquisition.engine import AcquireOptions, acquire
    from gonio.acquisition.planfile import write_plan
    from gonio.acquisition.planner import PlanOptions, make_plan
    from gonio.physics.table import bin_edges
    from gonio.reduction.reducer import reduce_run
    from gonio.rigs.caldocs import Calibration

    rig = load_rig("sim:sphere")
    plan = make_plan(rig, PlanOptions("merl-grid", stride=(1, 1, 1), prior="plastic-beckmann"))
    # the poses of θd bins 44, 45 and 46 (the light 89°, 91° and 93° from the camera): θd varies over the sphere
    # with the parallax of a lamp 0.8 m away, so a slice's bins take pixels of its neighbours' poses too
    keep = [p for p in plan["poses"] if round(p["axes"]["light"]) in (89, 91, 93)]
    assert len(keep) == 3
    plan["poses"], plan["order"] = keep, [0, 1, 2]
    write_plan(plan, tmp_path / "plan.json")
    acquire(AcquireOptions(rig, str(tmp_path / "plan.json"), str(tmp_path / "run"), quiet=True))
    table, rep = reduce_run(tmp_path / "run", rig, Calibration((3.0e5, 3.5e5, 2.5e5)))
    cov = rep["coverage_counts"]["reachable"]
    assert cov["theta_d_deg"] == [4.0, 85.0] and cov["theta_h_step_deg"] == pytest.approx(0.124, abs=5e-4)
    j = 45
    reach = reachable_bins(table.shape, cov["theta_d_deg"])[:, j]
    w = bin_measure(table.shape)[:, j]
    full = table.measured.all(-1)[:, j]
    frac = np.sum(w[full & reach]) / np.sum(w[reach])
    assert frac >= 0.95
    # and the report's reason holds: the θh bins narrower than a pixel's step are missed far more often
    eh, _, _ = bin_edges(table.shape)
    fine = (np.diff(eh) < math.radians(cov["theta_h_step_deg"]))[:, None] & reach
    coarse = reach & ~fine
    # (by count: 0 % of the finer bins here, 75 % of the others, whose count the next-finest bins dominate)
    assert np.mean(full[fine]) < 0.1 < 0.5 < np.mean(full[coarse])
