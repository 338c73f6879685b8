"""The reducer end to end on simulated runs: exact on an ideal scene, honest
uncertainties on a noisy one, damaged frames skipped, chunks merge exactly."""


import numpy as np
import pytest

from drivers.raw import read_raw
from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import Journal
from gonio.physics.brdf import load_material, resolve_material
from gonio.physics.geometry import to_half_diff
from gonio.physics.table import bin_index
from gonio.reduction.hdr import NoiseModel, merge_bracket
from gonio.reduction.reducer import pose_samples, reduce_run
from gonio.rigs.caldocs import Calibration
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320, SPHERE_256, pinhole_geometry

SENS = np.array([3.0e5, 3.5e5, 2.5e5])
CASES = {
    GONIO4_320: ("gold-ggx", PlanOptions("merl-grid", stride=(18, 18, 36), prior="gold-ggx")),
    SPHERE_256: ("plastic-beckmann", PlanOptions("merl-grid", stride=(1, 9, 1), prior="plastic-beckmann")),
}


def scene_text(material, effects=""):
    return (f'[scene]\nseed = 2\nmaterial = "{material}"\n[sensor]\nsensitivity = [3.0e5, 3.5e5, 2.5e5]\n'
            f"electrons_per_dn = 2.0\n{effects}")


def run(tmp, rig, effects="", single=False):
    material, opt = CASES[rig]
    rig = load_rig(rig)
    plan = make_plan(rig, opt)
    if single:  # one exposure per pose: the shortest of the bracket (unsaturated for the true material)
        for p in plan["poses"]:
            p["bracket"] = [min(p["bracket"])]
    write_plan(plan, tmp / "plan.json")
    (tmp / "scene.toml").write_text(scene_text(material, effects))
    acquire(AcquireOptions(rig, str(tmp / "plan.json"), str(tmp / "run"), scene=str(tmp / "scene.toml"), quiet=True,
                           max_extra_exposures=0))
    return load_material(resolve_material(material))


def frames_by_pose(out):
    by = {}
    for e in Journal(out / "journal.jsonl").read():
        if e["type"] == "frame":
            by.setdefault(e["pose"], []).append(read_raw(out / e["file"]))
    return by


def independent_geometry(rf, frame, s):
    """wi, wo (in a tangent frame of the surface) and the lamp distance at the pixels the reducer used,
    from the pinhole written in tests/helpers.py rather than the rig model's pixel_geometry that the
    reducer (and the simulator) call: a truth evaluated at the reducer's own directions agreed with a
    reducer that put every pixel at the wrong angles. Also checks that the reducer's directions are these
    (cos θi, cos θo and wi·wo: the materials are isotropic, so the tangent frame is free)."""
    mask = s["mask"]
    hit, wi, wo, r_l, _ = pinhole_geometry(rf, {**rf.model.home_pose(), **frame.positions})
    assert not (mask & ~hit).any()  # every pixel used sees the sample
    wi, wo, r_l = wi[mask], wo[mask], r_l[mask]
    g = s["geometry"]
    gi, go = g.wi[mask], g.wo[mask]
    np.testing.assert_allclose(gi[:, 2], wi[:, 2], atol=1e-9)
    np.testing.assert_allclose(go[:, 2], wo[:, 2], atol=1e-9)
    np.testing.assert_allclose(np.sum(gi * go, -1), np.sum(wi * wo, -1), atol=1e-9)
    np.testing.assert_allclose(g.light_distance[mask], r_l, rtol=1e-12)
    return wi, wo, r_l


EXACT = Calibration(tuple(SENS))  # K = sensitivity × intensity (1 W/sr): the scene's truth


@pytest.mark.slow
@pytest.mark.parametrize("rig", list(CASES))
def test_ideal_scene_is_reduced_exactly(tmp_path, rig):
    """Every filled bin equals the analytic BRDF averaged over the pixels that
    fell into it: to 1e-6 once the sensor's rounding to whole DN is applied to
    the prediction, and within that rounding's bound without it."""
    material = run(tmp_path, rig, single=True)
    rf = load_rig(rig)
    table, rep = reduce_run(tmp_path / "run", rf, EXACT)
    assert rep["problems"] == [] and rep["samples"] > 1000
    acc = {}
    noise = NoiseModel()
    for p, frames in frames_by_pose(tmp_path / "run").items():
        (f,) = frames
        s = pose_samples(rf, frames, EXACT, noise)  # which pixels the reducer used
        mask = s["mask"]
        wi, wo, r_l = independent_geometry(rf, f, s)
        ch = f.channel_map()[mask]
        truth = material.eval(wi, wo)[np.arange(ch.size), ch]
        geom = wi[:, 2] / r_l**2
        dn = 256.0 + SENS[ch] * f.exposure_s * truth * geom
        quantised = (np.rint(dn) - 256.0) / (f.exposure_s * SENS[ch] * geom)
        bound = 0.5 / (f.exposure_s * SENS[ch] * geom)
        th, _, td, pd = to_half_diff(wi, wo)
        i, j, k = bin_index(th, td, pd)
        for key in zip(i, j, k, ch, quantised, truth, bound):
            a = acc.setdefault(key[:4], [0, 0.0, 0.0, 0.0])
            a[0] += 1
            a[1] += key[4]
            a[2] += key[5]
            a[3] += key[6]
    assert len(acc) == int(table.measured.sum())
    worst_q = worst_t = 0.0
    for (i, j, k, c), (n, q, t, b) in acc.items():
        m = table.mean[i, j, k, c]
        assert table.count[i, j, k, c] == n
        worst_q = max(worst_q, abs(m - q / n) / max(abs(q / n), 1e-300))
        assert abs(m - t / n) <= b / n * (1 + 1e-9) + 1e-15
        worst_t = max(worst_t, abs(m - t / n) / (t / n))
    assert worst_q < 1e-6
    # the bins' values are those of the material at the bin's angles, within the bin's own spread
    from gonio.studies.compare import material_table

    ref = material_table(material, table.shape)
    sp = table.spread()
    sel = table.count >= 3
    assert sel.sum() > 100
    close = np.abs(table.mean - ref)[sel] <= 2 * sp[sel] + 0.05 * ref[sel]
    assert close.mean() > 0.95


@pytest.mark.slow
@pytest.mark.parametrize("rig", list(CASES))
def test_noisy_scene_uncertainty_is_honest(tmp_path, rig):
    material = run(tmp_path, rig, effects="[effects.shot_noise]\n[effects.read_noise]\nsigma_e = 3.0\n")
    rf = load_rig(rig)
    table, rep = reduce_run(tmp_path / "run", rf, EXACT)
    sums, counts = np.zeros(table.mean.shape), np.zeros(table.mean.shape)
    for p, frames in frames_by_pose(tmp_path / "run").items():
        s = pose_samples(rf, frames, EXACT, NoiseModel())
        wi, wo, _ = independent_geometry(rf, frames[0], s)
        truth = material.eval(wi, wo)[np.arange(s["channel"].size), s["channel"]]
        th, _, td, pd = to_half_diff(wi, wo)
        i, j, k = bin_index(th, td, pd)
        assert all(np.array_equal(a, b) for a, b in zip((i, j, k), s["index"]))  # the reducer binned them there
        np.add.at(sums, (i, j, k, s["channel"]), truth)
        np.add.at(counts, (i, j, k, s["channel"]), 1)
    se = table.std_error()
    sel = table.measured & (se > 0)
    z = (table.mean[sel] - sums[sel] / counts[sel]) / se[sel]
    assert z.size > 500
    assert abs(z.mean()) < 0.1
    assert np.std(z) == pytest.approx(1.0, abs=0.1)


def test_hdr_merge_properties():
    from drivers.frame import Frame

    true_rate = np.array([[1e3, 1e5], [3e5, 1e6]])  # DN/s

    def frame(t):
        dn = np.clip(np.rint(256 + true_rate * t), 0, 4095).astype(np.uint16)
        return Frame(dn, t, 1.0, "RGGB", 256, 4095, 0.0, 0.0)

    rate, var, valid = merge_bracket([frame(1e-3), frame(1e-2)], NoiseModel())
    assert valid.all() and np.all(var > 0) and np.all(np.isfinite(rate))
    # 1e6 DN/s saturates at 10 ms: only the 1 ms frame counts for it
    assert rate[1, 1] == pytest.approx(1e6, rel=1e-3)
    np.testing.assert_allclose(rate, true_rate, rtol=2e-2)
    # saturated in every exposure: invalid, never NaN
    rate, var, valid = merge_bracket([frame(1.0)], NoiseModel())
    assert not valid[1, 1] and rate[1, 1] == 0 and var[1, 1] == 0


def test_white_reference_recovers_k(tmp_path):
    from gonio.calibration.white import measure_white_reference

    cal = measure_white_reference(load_rig(GONIO4_320), 0.9, tmp_path / "cal.json")
    np.testing.assert_allclose(cal.k_rgb, SENS, rtol=5e-3)  # the scene's sensitivity × intensity (1 W/sr)
    assert all(0 < s < 0.01 * k for s, k in zip(cal.k_stderr, cal.k_rgb))


def test_damaged_frames_are_skipped_and_chunks_merge_exactly(tmp_path):
    run(tmp_path, GONIO4_320)
    rf = load_rig(GONIO4_320)
    out = tmp_path / "run"
    shape = (30, 30, 60)  # the merge is exact at any resolution; a small table keeps the test quick
    whole, _ = reduce_run(out, rf, EXACT, shape=shape)
    poses = sorted({e["pose"] for e in Journal(out / "journal.jsonl").read() if e["type"] == "frame"})
    a, _ = reduce_run(out, rf, EXACT, poses=poses[: len(poses) // 2], shape=shape)
    b, _ = reduce_run(out, rf, EXACT, poses=poses[len(poses) // 2 :], shape=shape)
    merged = a.merge(b)
    assert np.array_equal(merged.count, whole.count)
    np.testing.assert_allclose(merged.mean, whole.mean, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(merged.std_error(), whole.std_error(), rtol=1e-10, atol=1e-300)
    frames = [e for e in Journal(out / "journal.jsonl").read() if e["type"] == "frame"]
    victim = out / frames[0]["file"]
    victim.write_bytes(victim.read_bytes()[: len(victim.read_bytes()) // 2])  # truncated
    table, rep = reduce_run(out, rf, EXACT, shape=shape)
    assert len(rep["problems"]) == 1 and "checksum" in rep["problems"][0] and frames[0]["file"] in rep["problems"][0]
    assert rep["frames"] == len(frames) - 1
