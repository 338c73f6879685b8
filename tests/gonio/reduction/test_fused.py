"""The compiled pass per pose (gonio.reduction.fused) against the numpy reducer it replaces.

The numpy path (pose_samples: hdr.merge_bracket, the rig's pixel_geometry,
to_half_diff, bin_index, BRDFTable.add) is the reference: the fused pass must
give the same pixels, in the same order, in the same bins, with the same f
and variance to rounding, on real simulated runs (noise and saturation in the
brackets), on both rig kinds and through a stage calibration; and its pieces
(the merge, atan2, the bin) must hold on hard cases the runs never reach.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.frame import Frame
from drivers.raw import read_raw
from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import Journal
from gonio.physics.geometry import to_half_diff
from gonio.physics.table import MERL_SHAPE, BRDFTable, bin_index
from gonio.physics.table.anisobins import bin_index4
from gonio.reduction import fused, reducer
from gonio.reduction.hdr import NoiseModel, merge_bracket
from gonio.rigs.caldocs import Calibration, StageGeometry
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320, SPHERE_256, hemisphere

pytestmark = pytest.mark.skipif(not fused.AVAILABLE, reason="the fused pass needs numba")

CAL = Calibration((3.0e5, 3.5e5, 2.5e5))
NOISE = NoiseModel()
SCENE = ('[scene]\nseed = 3\nmaterial = "{m}"\n[sensor]\nsensitivity = [3.0e5, 3.5e5, 2.5e5]\nelectrons_per_dn = 2.0\n'
         "[effects.shot_noise]\n[effects.read_noise]\nsigma_e = 3.0\n")
RUNS = {SPHERE_256: ("gold-ggx", PlanOptions("merl-grid", stride=(1, 15, 1), prior="gold-ggx")),
        GONIO4_320: ("gold-ggx", PlanOptions("merl-grid", stride=(18, 18, 36), prior="gold-ggx"))}


@pytest.fixture(scope="module", params=list(RUNS), ids=["sphere", "gonio4"])
def a_run(request, tmp_path_factory):
    """A noisy run whose brackets saturate the specular peak in their longer exposures."""
    material, opt = RUNS[request.param]
    tmp = tmp_path_factory.mktemp("fused")
    rig = load_rig(request.param)
    write_plan(make_plan(rig, opt), tmp / "plan.json")
    (tmp / "scene.toml").write_text(SCENE.format(m=material))
    acquire(AcquireOptions(rig, str(tmp / "plan.json"), str(tmp / "run"), scene=str(tmp / "scene.toml"), quiet=True))
    by = {}
    for e in Journal(tmp / "run" / "journal.jsonl").read():
        if e["type"] == "frame":
            by.setdefault(e["pose"], []).append(read_raw(tmp / "run" / e["file"]))
    return rig, tmp / "run", by


def _compare(rig, frames, stage=None):
    s = reducer.pose_samples(rig, frames, CAL, NOISE, stage=stage)
    g = reducer.PoseGeometry(rig, None, stage, erode=1)
    flat, f, var = g.samples(frames, dict(frames[0].positions), CAL, MERL_SHAPE, fused.bracket_params(frames, NOISE))
    keep = flat >= 0
    i, j, k = s["index"]
    ref = ((i * MERL_SHAPE[1] + j) * MERL_SHAPE[2] + k) * 3 + s["channel"]
    # the same pixels in the same (row-major) order, in the same bins and channels
    np.testing.assert_array_equal(flat[keep], ref)
    np.testing.assert_allclose(f[keep], s["f"], rtol=1e-10, atol=0)
    np.testing.assert_allclose(var[keep], s["var"], rtol=1e-10, atol=0)
    return s


@pytest.mark.slow
def test_every_pose_s_samples_are_the_numpy_path_s(a_run):
    rig, _, by = a_run
    saturated = 0
    for frames in by.values():
        s = _compare(rig, frames)
        saturated += sum(int(np.count_nonzero(f.raw[s["mask"]] >= f.white_level)) for f in frames)
    assert saturated > 0  # the runs exercise the merge's saturation path


@pytest.mark.slow
def test_a_stage_calibration_moves_the_fused_geometry_as_it_moves_pose_samples(a_run):
    """An axis zero, a tilt, a sample offset and a lamp offset: the sphere's path forms wi from the
    calibrated light position and sample centre, the flat sample's from the calibrated pixel geometry."""
    rig, _, by = a_run
    arm = next(n for n, a in rig.model.axes.items() if a.role == "light_arm")
    stage = StageGeometry({arm: 0.7}, (0.3, -0.2), (0.0004, -0.0003, 0.0002), (0.002, -0.001, 0.0015))
    poses = sorted(by)
    for p in poses[:: max(1, len(poses) // 4)]:
        _compare(rig, by[p], stage)


@pytest.mark.slow
def test_a_reduced_table_is_the_numpy_reducer_s(a_run, monkeypatch):
    rig, run, _ = a_run
    a, ra = reducer.reduce_run(run, rig, CAL)
    monkeypatch.setattr(fused, "AVAILABLE", False)
    b, rb = reducer.reduce_run(run, rig, CAL)
    assert ra["samples"] == rb["samples"] > 1000
    np.testing.assert_array_equal(a.count, b.count)
    m = b.count > 0
    scale = np.abs(b.mean[m]) + b.std_error()[m]  # a mean near 0 is compared at its uncertainty's scale
    assert np.max(np.abs(a.mean[m] - b.mean[m]) / scale) < 1e-9
    np.testing.assert_allclose(a.var_num[m], b.var_num[m], rtol=1e-9)
    np.testing.assert_array_equal(a.sum_w, b.sum_w)


def _frame(dn, t, gain=1.0, black=(256, 250, 260, 248), white=4095):
    return Frame(np.asarray(dn, dtype=np.uint16), t, gain, "GRBG", np.array(black, dtype=np.float64).reshape(2, 2),
                 white, 0.0, 0.0)


def test_the_merge_is_hdr_merge_bracket_s_saturation_and_black_included():
    """Synthetic brackets with every case of the merge: unsaturated in all, saturated in the longer ones,
    saturated in every exposure (no sample), below black (a negative rate), gains other than 1; and the
    radiometry f = rate r² / (K cos θi) at a known geometry."""
    rng = np.random.default_rng(5)
    h, w = 6, 8
    rate = rng.uniform(-50.0, 2e6, (h, w))
    rate[0, :3] = 5e9  # saturated everywhere
    rate[1, 0] = -400.0  # below black
    frames = [_frame(np.clip(np.rint(256 + rate * t * g), 0, 4095), t, g)
              for t, g in ((1e-3, 1.0), (2e-4, 2.0), (4e-5, 1.0), (1e-2, 4.0))]
    ref_rate, ref_var, valid = merge_bracket(frames, NOISE)
    assert not valid[0, :3].any() and valid.sum() > 30
    ys, xs = np.nonzero(np.ones((h, w), dtype=bool))
    pix, site = fused.pixels(ys, xs, w)
    n = len(pix)
    wi = np.tile(fused_unit([0.3, -0.2, 0.8]), (n, 1))
    wo = np.tile(fused_unit([-0.1, 0.4, 0.7]), (n, 1))
    below = np.zeros(n, dtype=bool)
    below[[9, 17, 25]] = True  # wo below the surface (seen from behind)
    wo[below] = fused_unit([0.2, 0.1, -0.3])
    wi[[33, 41]] = fused_unit([0.5, 0.5, -0.01])  # the light below the surface
    below[[33, 41]] = True
    r = np.full(n, 0.8)
    K = np.array([2.0, 3.0, 5.0])
    cfa = frames[0].channel_map()
    flat, f, var = fused.samples_from_directions(fused.bracket_params(frames, NOISE), pix, site, cfa[:2, :2],
                                                 wi, wo, r, K, MERL_SHAPE)
    ok = valid.reshape(-1) & ~below
    np.testing.assert_array_equal(flat >= 0, ok)
    g = K[cfa.reshape(-1)] * wi[:, 2] / r**2
    np.testing.assert_allclose(f[ok], (ref_rate.reshape(-1) / g)[ok], rtol=1e-12)
    np.testing.assert_allclose(var[ok], (ref_var.reshape(-1) / g**2)[ok], rtol=1e-12)
    assert np.all(f[~ok] == 0) and np.all(var[~ok] == 0)
    np.testing.assert_array_equal(flat[ok] % 3, cfa.reshape(-1)[ok])


def fused_unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _ulps(a, b):
    return np.abs(a - b) / np.spacing(np.maximum(np.abs(b), 1e-300))


def test_atan2_is_numpy_s_to_two_ulps_signed_zeros_and_axes_included():
    rng = np.random.default_rng(7)
    n = 200_000
    y = rng.normal(size=n) * 10.0 ** rng.uniform(-12, 6, n)
    x = rng.normal(size=n) * 10.0 ** rng.uniform(-12, 6, n)
    special = [(0.0, 1.0), (-0.0, 1.0), (0.0, -1.0), (-0.0, -1.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 0.0),
               (-0.0, 0.0), (0.0, -0.0), (1e-300, -1.0), (3.0, 3.0), (-3.0, -3.0), (1.0, -0.0), (5e-324, 1.0),
               (math.tan(math.pi / 8), 1.0), (1.0, math.tan(math.pi / 8)), (1e300, 1e-300)]
    y = np.concatenate([y, [a for a, _ in special]])
    x = np.concatenate([x, [b for _, b in special]])
    got = np.array([fused._atan2(a, b) for a, b in zip(y[-len(special):], x[-len(special):])])
    ref = np.arctan2(y, x)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(ref[-len(special):]))
    assert _ulps(got, ref[-len(special):]).max() <= 2
    bulk = _vector_atan2(y[:n], x[:n])
    assert _ulps(bulk, ref[:n]).max() <= 2


def _vector_atan2(y, x):
    import numba

    @numba.njit
    def run(y, x, out):
        for q in range(y.shape[0]):
            out[q] = fused._atan2(y[q], x[q])

    out = np.empty_like(y)
    run(y, x, out)
    return out


def _bins(wi, wo, shape=MERL_SHAPE):
    return np.array([int(fused._bin(*a, *b, *fused._dims(shape))) for a, b in zip(wi, wo)])


def test_the_bin_of_a_pair_is_bin_index_s_on_hard_pairs():
    """Random pairs and the cases with guards: the pole (wi = wo, h = n), the mirror pair at grazing
    θd (h projected), wi = −wo on the horizon (the degenerate half vector), φd = ±π, a coarse table."""
    wi = hemisphere(4000, seed=11)
    wo = hemisphere(4000, seed=12)
    e = 1e-9
    hard_i = [[0, 0, 1], [0.6, 0.0, 0.8], [1.0, 0, 0], [0, 1.0, 0], [0.7, 0.1, math.sqrt(1 - 0.5)],
              [math.cos(e), 0, math.sin(e)], [0.3, 0.4, math.sqrt(1 - 0.25)], [0.6, 0.0, 0.8], [0.0, 0.6, 0.8]]
    hard_o = [[0, 0, 1], [0.6, 0.0, 0.8], [-1.0, 0, 0], [0, -1.0, 0], [-0.7, -0.1, math.sqrt(1 - 0.5)],
              [-math.cos(e), 0, math.sin(e)], [-0.3, 0.4, math.sqrt(1 - 0.25)], [-0.6, 0.0, -0.8], [0.0, -0.6, -0.8]]
    # (the last two: wi = −wo off the horizon, h the perpendicular to wi nearest the normal)
    wi = np.concatenate([wi, hard_i])
    wo = np.concatenate([wo, hard_o])
    for shape in (MERL_SHAPE, (7, 5, 9)):
        th, _, td, pd = to_half_diff(wi, wo)
        i, j, k = bin_index(th, td, pd, shape)
        np.testing.assert_array_equal(_bins(wi, wo, shape), (i * shape[1] + j) * shape[2] + k)


def test_the_anisotropic_bin_of_a_pair_is_bin_index4_s_on_hard_pairs():
    """The 4D bin (issue 31): φh's bin as bin_index4 takes it, in C order (θh, φh, θd, φd). Hard pairs: the pole
    (φh 0), h in the x–z plane on either side (φh 0 and ±π: atan2's signed zero), φh a rounding step below 0
    (mod 2π rounds to 2π: the last bin), and random pairs, on two shapes. Fails with φh taken in (−π, π] unshifted,
    with the φh and θd axes swapped in the flat index, or with the isotropic bin (φh dropped)."""
    from gonio.physics.geometry import from_half_diff

    wi = hemisphere(4000, seed=21)
    wo = hemisphere(4000, seed=22)
    hi, ho = from_half_diff(np.array([0.0, 0.3, 0.3, 0.3, 0.4]), np.array([0.2, 0.2, 0.2, 0.2, 0.3]),
                            np.array([0.5, 0.5, 0.5, 0.5, 1.0]), np.array([1.0, 0.0, math.pi, -math.pi, -1e-17]))
    wi = np.concatenate([wi, np.asarray(hi)])
    wo = np.concatenate([wo, np.asarray(ho)])
    for shape in ((16, 16, 16, 16), (7, 5, 9, 11)):
        th, ph, td, pd = to_half_diff(wi, wo)
        i, l, j, k = bin_index4(th, ph, td, pd, shape)
        want = ((i * shape[1] + l) * shape[2] + j) * shape[3] + k
        np.testing.assert_array_equal(_bins(wi, wo, shape), want)
    assert len(np.unique(l)) == shape[1]  # every φh bin met: the φh axis is in the index


def test_the_angles_are_to_half_diff_s_to_a_few_ulps_up_to_grazing_theta_d():
    """Near θd = 90° the half vector is the direction of a vanishing sum, and without its projection
    perpendicular to wi − wo (geometry.half_vector) its tilt, eps / cos θd, reaches 1e-9 rad here."""
    from gonio.physics.geometry import from_half_diff

    rng = np.random.default_rng(13)
    n = 3000
    th = rng.uniform(0.0, 0.5, n)
    td = np.concatenate([rng.uniform(0.0, 1.5, n // 2), math.pi / 2 - 10.0 ** rng.uniform(-8, -3, n - n // 2)])
    pd = rng.uniform(-math.pi, math.pi, n)
    wi, wo = from_half_diff(th, td, pd, rng.uniform(-math.pi, math.pi, n))
    ref_th, _, ref_td, ref_pd = to_half_diff(wi, wo)
    ref_ph = to_half_diff(wi, wo)[1]
    got = np.array([fused._angles(*a, *b) for a, b in zip(wi, wo)])
    np.testing.assert_allclose(got[:, 0], ref_th, rtol=0, atol=1e-13)
    # φh (issue 31): ill-conditioned near θh = 0 only (an error of eps/θh)
    dph = np.abs(np.angle(np.exp(1j * (got[:, 3] - ref_ph))))
    assert np.all(dph <= 1e-13 + 1e-15 / np.maximum(ref_th, 1e-300))
    np.testing.assert_allclose(got[:, 1], ref_td, rtol=0, atol=1e-13)
    # φd: ill-conditioned near θh = 0 and θd = 0, an error of eps/θ there (to_half_diff's docstring); ±π
    # are one angle
    dphi = np.abs(np.angle(np.exp(1j * (got[:, 2] - ref_pd))))
    assert np.all(dphi <= 1e-13 + 1e-15 / np.maximum(ref_th, 1e-300) + 1e-15 / np.maximum(ref_td, 1e-300))


def test_add_unit_is_add_with_one_hot_weights_bit_for_bit_on_any_number_of_threads():
    rng = np.random.default_rng(3)
    shape = (9, 8, 10)
    n = 50_000
    flat = rng.integers(0, np.prod(shape) * 3, n)
    flat[rng.random(n) < 0.1] = -1  # no sample
    x = rng.normal(1.0, 0.5, n)
    v = rng.uniform(0.0, 0.1, n)
    a = BRDFTable(shape)
    assert a.add_unit(flat, x, v) == int(np.count_nonzero(flat >= 0))
    b = BRDFTable(shape)
    keep = flat >= 0
    i, c = np.divmod(flat[keep], 3)
    w = np.zeros((keep.sum(), 3))
    w[np.arange(keep.sum()), c] = 1.0
    b.add(np.unravel_index(i, shape), np.repeat(x[keep, None], 3, 1), weights=w, variances=np.repeat(v[keep, None], 3, 1))
    from gonio.physics.table import core

    for parts in (1, 3):
        t = BRDFTable(shape)
        core._accumulate_unit(flat, x, v, *(getattr(t, f).reshape(-1) for f in core._FIELDS), parts)
        for f in core._FIELDS:
            np.testing.assert_array_equal(getattr(t, f), getattr(b, f))
    for f in core._FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


@pytest.mark.parametrize("bad", ["index", "nan", "inf", "negative variance"])
def test_add_unit_refuses_a_bad_batch_and_leaves_the_table_as_it_was(bad):
    shape = (4, 4, 4)
    t = BRDFTable(shape)
    t.add_unit(np.array([0, 5, 7]), np.ones(3), np.ones(3))
    before = {f: getattr(t, f).copy() for f in ("count", "mean", "var_num")}
    flat, x, v = np.array([1, 2, 3]), np.ones(3), np.ones(3)
    if bad == "index":
        flat[2] = np.prod(shape) * 3
    elif bad == "nan":
        x[1] = np.nan
    elif bad == "inf":
        v[0] = np.inf
    else:
        v[2] = -1e-3
    with pytest.raises(ValueError, match="samples not added"):
        t.add_unit(flat, x, v)
    for f, a in before.items():
        np.testing.assert_array_equal(getattr(t, f), a)


@pytest.mark.slow
def test_the_demo_s_truth_is_the_numpy_path_s(a_run, monkeypatch):
    """gonio demo's ground truth (the material averaged over the reducer's own pixels per bin) through the
    fused pass's pixels and directions, against pose_samples'."""
    from gonio.physics.brdf import load_material, resolve_material
    from gonio.studies.demo import truth_as_measured

    rig, run, _ = a_run
    material = load_material(resolve_material("gold-ggx"))
    a, has_a = truth_as_measured(run, rig, material, CAL, NOISE)
    monkeypatch.setattr(fused, "AVAILABLE", False)
    b, has_b = truth_as_measured(run, rig, material, CAL, NOISE)
    np.testing.assert_array_equal(has_a, has_b)
    assert has_b.sum() > 1000
    np.testing.assert_allclose(a[has_b], b[has_b], rtol=1e-9)
