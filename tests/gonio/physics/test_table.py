"""Binned tables: MERL indexing, streaming statistics and exact merges, analytic
fill, nearest and trilinear lookup."""

import math

import numpy as np
import pytest

from gonio.physics.brdf import GGX, Fresnel, Lambert, Microfacet
from gonio.physics.geometry import from_half_diff, to_half_diff
from gonio.physics.table import MERL_SHAPE, BRDFTable, bin_angles, bin_index
from tests.helpers import hemisphere

HALF_PI = 0.5 * math.pi


def test_bin_index_follows_the_merl_definition():
    # θh: floor(sqrt(θh / (π/2)) · 90); θd: floor(θd / (π/2) · 90); φd folded by +π, floor(φd / π · 180)
    rng = np.random.default_rng(0)
    th, td, pd = rng.uniform(0, HALF_PI, 10000), rng.uniform(0, HALF_PI, 10000), rng.uniform(-np.pi, np.pi, 10000)
    i, j, k = bin_index(th, td, pd)
    np.testing.assert_array_equal(i, np.clip(np.floor(np.sqrt(th / HALF_PI) * 90), 0, 89))
    np.testing.assert_array_equal(j, np.clip(np.floor(td / HALF_PI * 90), 0, 89))
    pdf = np.where(pd < 0, pd + np.pi, pd)
    np.testing.assert_array_equal(k, np.clip(np.floor(pdf / np.pi * 180), 0, 179))
    # clamps at the ends, wraps φd = π onto 0 (reciprocity makes φd periodic in π)
    assert [int(x) for x in bin_index(HALF_PI, HALF_PI, np.pi)] == [89, 89, 0]
    assert [int(x) for x in bin_index(0.0, 0.0, 0.0)] == [0, 0, 0]
    # bin 0 of θh is about 0.011° wide
    assert np.degrees(bin_angles()[0][1]) == pytest.approx(0.0111, abs=1e-4)


def test_index_angle_index_is_the_identity_for_every_bin():
    th, td, pd = bin_angles()
    I, J, K = np.meshgrid(np.arange(90), np.arange(90), np.arange(180), indexing="ij")
    i, j, k = bin_index(th[I], td[J], pd[K])
    assert np.array_equal(i, I) and np.array_equal(j, J) and np.array_equal(k, K)
    # ... and through direction vectors and back (rounding included), where φd
    # is defined (θd > 0) and the pair is not on the horizon line θd = 90°.
    wi, wo = from_half_diff(th[I], td[J], pd[K])
    a, _, c, d = to_half_diff(wi, wo)
    i, j, k = bin_index(a, c, d)
    assert np.array_equal(i, I) and np.array_equal(j, J)
    assert np.array_equal(k[:, 1:], K[:, 1:])


def test_other_resolutions():
    t = BRDFTable((16, 8, 12))
    assert t.mean.shape == (16, 8, 12, 3) and t.n_bins == 16 * 8 * 12
    assert [int(x) for x in bin_index(0.99 * HALF_PI, 0.5 * HALF_PI, 0.26, (16, 8, 12))] == [15, 4, 0]
    with pytest.raises(ValueError, match="three positive"):
        BRDFTable((10, 0, 4))


def _samples(n, seed, shape=(6, 5, 4)):
    rng = np.random.default_rng(seed)
    idx = tuple(rng.integers(0, s, n) for s in shape)
    return idx, rng.normal(1.0, 0.3, (n, 3)), rng.uniform(0.1, 2.0, (n, 3)), rng.uniform(0, 0.01, (n, 3))


def test_statistics_match_direct_computation():
    shape = (6, 5, 4)
    idx, v, w, var = _samples(3000, 1, shape)
    t = BRDFTable(shape)
    t.add(idx, v, w, var)
    flat = np.ravel_multi_index(idx, shape)
    b, c = 17, 2
    sel = flat == b
    wb, vb = w[sel, c], v[sel, c]
    mean = np.sum(wb * vb) / np.sum(wb)
    ii = np.unravel_index(b, shape)
    assert t.count[ii][c] == sel.sum()
    assert t.mean[ii][c] == pytest.approx(mean, rel=1e-13)
    assert t.m2[ii][c] == pytest.approx(np.sum(wb * (vb - mean) ** 2), rel=1e-11)
    # standard errors: propagated (the default when samples carry variances) and scatter
    W, W2 = wb.sum(), (wb**2).sum()
    sample_var = np.sum(wb * (vb - mean) ** 2) / (W - W2 / W)
    scatter = sample_var * W2 / W**2
    prop = np.sum(wb**2 * var[sel, c]) / W**2
    assert t.std_error()[ii][c] == pytest.approx(np.sqrt(prop), rel=1e-10)
    assert t.std_error("propagated")[ii][c] == pytest.approx(np.sqrt(prop), rel=1e-10)
    assert t.std_error("scatter")[ii][c] == pytest.approx(np.sqrt(scatter), rel=1e-10)
    assert t.spread()[ii][c] == pytest.approx(np.sqrt(sample_var), rel=1e-10)
    with pytest.raises(ValueError, match="unknown standard-error kind"):
        t.std_error("both")


def test_unit_weights_give_the_textbook_standard_error():
    t = BRDFTable((1, 1, 1))
    x = np.array([1.0, 2.0, 4.0, 7.0])
    t.add((np.zeros(4, int),) * 3, np.repeat(x[:, None], 3, axis=1))
    assert t.std_error()[0, 0, 0, 0] == pytest.approx(np.std(x, ddof=1) / 2, rel=1e-14)
    one = BRDFTable((1, 1, 1))
    one.add(([0], [0], [0]), [[1.0, 1.0, 1.0]], variances=[[0.04, 0.04, 0.04]])
    assert one.std_error()[0, 0, 0, 0] == pytest.approx(0.2)  # one sample: propagated only


def test_streaming_and_merging_equal_one_batch():
    shape = (6, 5, 4)
    idx, v, w, var = _samples(5000, 2, shape)
    whole = BRDFTable(shape)
    whole.add(idx, v, w, var)
    parts = [BRDFTable(shape) for _ in range(3)]
    cuts = [0, 1200, 3900, 5000]
    for p, a, b in zip(parts, cuts[:-1], cuts[1:]):
        for c0 in range(a, b, 700):  # several batches into each part
            c1 = min(b, c0 + 700)
            p.add(tuple(x[c0:c1] for x in idx), v[c0:c1], w[c0:c1], var[c0:c1])
    merged = parts[0].merge(parts[1]).merge(parts[2])
    np.testing.assert_array_equal(merged.count, whole.count)
    for f in ("sum_w", "sum_w2", "mean", "m2", "var_num"):
        np.testing.assert_allclose(getattr(merged, f), getattr(whole, f), rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(merged.std_error(), whole.std_error(), rtol=1e-10)
    with pytest.raises(ValueError, match="shapes"):
        whole.merge(BRDFTable((6, 5, 3)))


def test_compiled_accumulation_equals_the_batch_merge(monkeypatch):
    """The per-sample (West) accumulation of the compiled path and the numpy
    batch-then-merge path give the same statistics, over several batches into
    bins already holding samples, zero weights included."""
    from gonio.physics.table import core

    if core._accumulate is None:
        pytest.skip("numba is not installed or GONIO_NO_JIT is set")
    shape = (6, 5, 4)
    idx, v, w, var = _samples(4000, 3, shape)
    w = w.copy()
    w[::7] = 0.0
    fast, ref = BRDFTable(shape), BRDFTable(shape)
    for c0 in range(0, 4000, 900):
        sl = slice(c0, c0 + 900)
        fast.add(tuple(x[sl] for x in idx), v[sl], w[sl], var[sl])
        with monkeypatch.context() as mp:
            mp.setattr(core, "_accumulate", None)
            ref.add(tuple(x[sl] for x in idx), v[sl], w[sl], var[sl])
    np.testing.assert_array_equal(fast.count, ref.count)
    assert fast.count.sum() == np.count_nonzero(w)
    for f in ("sum_w", "sum_w2", "mean", "m2", "var_num"):
        np.testing.assert_allclose(getattr(fast, f), getattr(ref, f), rtol=1e-11, atol=1e-14)


def test_std_error_of_selected_bins_equals_the_full_computation():
    idx, v, w, var = _samples(800, 4)
    t = BRDFTable((6, 5, 4))
    t.add(idx, v, w, var)
    t.add(idx, v[::-1], w)  # some bins with propagated variances, some without
    m = t.count > 0
    for kind in ("auto", "scatter", "propagated"):
        np.testing.assert_array_equal(t.std_error(kind, where=m), t.std_error(kind)[m])


def test_zero_weight_samples_and_unmeasured_bins():
    t = BRDFTable((2, 2, 2))
    t.add(([0, 0], [0, 0], [0, 1]), [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], weights=[[1.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    assert t.measured[0, 0, 0].tolist() == [True, False, True]
    assert not t.measured[0, 0, 1].any()
    assert t.coverage() == 0.0
    assert np.all(t.std_error()[~t.measured] == 0)


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        ({"values": [[np.nan, 1.0, 1.0]]}, "finite"),
        ({"weights": [[-1.0, 1.0, 1.0]]}, "non-negative"),
        ({"variances": [[np.inf, 0.0, 0.0]]}, "variances"),
        ({"index": ([2], [0], [0])}, "out of range"),
    ],
)
def test_add_rejects_bad_samples(kwargs, msg):
    t = BRDFTable((2, 2, 2))
    args = {"index": ([0], [0], [0]), "values": [[1.0, 1.0, 1.0]]} | kwargs
    with pytest.raises(ValueError, match=msg):
        t.add(**args)
    assert not t.measured.any()  # nothing half-added


def test_from_material_matches_eval_at_bin_angles():
    m = Microfacet(GGX(0.3, 0.3), Fresnel("dielectric", eta=np.full(3, 1.5)), diffuse=np.array([0.3, 0.2, 0.1]))
    shape = (30, 20, 24)
    t = BRDFTable.from_material(m, shape)
    th, td, pd = bin_angles(shape)
    I, J, K = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
    wi, wo = from_half_diff(th[I], td[J], pd[K])
    up = (wi[..., 2] > 0) & (wo[..., 2] > 0)
    np.testing.assert_array_equal(t.mean[up], m.eval(wi, wo)[up])
    # bins whose pair is below the horizon stand for nothing physical: unmeasured
    assert np.array_equal(t.measured, np.repeat(up[..., None], 3, axis=-1))
    assert 0.5 < t.coverage() < 1.0 and np.all(t.std_error() == 0)
    assert t.metadata["source"] == "analytic"


def test_lookup_nearest_and_trilinear():
    lam = Lambert(np.array([0.5, 0.4, 0.3]))
    t = BRDFTable.from_material(lam, (45, 45, 90))
    wi, wo = hemisphere(500, 3), hemisphere(500, 4)
    for method in ("nearest", "trilinear"):
        v, ok = t.lookup(wi, wo, method)
        assert v.shape == (500, 3) and ok.all()
        np.testing.assert_allclose(v, lam.eval(wi, wo), rtol=1e-12)
    # at the angles a bin stands for, trilinear returns the bin's value
    m = Microfacet(GGX(0.4, 0.4), Fresnel("schlick", f0=np.full(3, 0.5)))
    t = BRDFTable.from_material(m, (30, 30, 60))
    th, td, pd = bin_angles(t.shape)
    wi, wo = from_half_diff(th[10], td[7], pd[33])
    v, _ = t.lookup(wi, wo, "trilinear")
    np.testing.assert_allclose(v, t.mean[10, 7, 33], rtol=1e-9)
    # between bins it interpolates: halfway in index space is the average
    v, _ = t.lookup(*from_half_diff(th[10], (td[7] + td[8]) / 2, pd[33]), "trilinear")
    np.testing.assert_allclose(v, 0.5 * (t.mean[10, 7, 33] + t.mean[10, 8, 33]), rtol=1e-9)
    # φd wraps: halfway between the last bin and φd = π (≡ bin 0)
    v, _ = t.lookup(*from_half_diff(th[10], td[7], pd[59] + 0.5 * (np.pi / 60)), "trilinear")
    np.testing.assert_allclose(v, 0.5 * (t.mean[10, 7, 59] + t.mean[10, 7, 0]), rtol=1e-9)
    with pytest.raises(ValueError, match="unknown lookup method"):
        t.lookup(wi, wo, "cubic")


def test_lookup_reports_unmeasured_and_below_horizon():
    t = BRDFTable((10, 10, 20))
    wi, wo = from_half_diff(0.3, 0.4, 0.5)
    v, ok = t.lookup(wi, wo)
    assert not ok.any() and np.all(v == 0)
    v, ok = t.lookup(wi, wo, "trilinear")
    assert not ok.any() and np.all(v == 0)
    i, j, k = bin_index(*np.array(to_half_diff(wi, wo))[[0, 2, 3]], t.shape)
    t.add(([i], [j], [k]), [[1.0, 2.0, 3.0]])
    v, ok = t.lookup(wi, wo, "nearest")
    assert ok.all() and v.tolist() == [1.0, 2.0, 3.0]
    # trilinear with one measured neighbour: that neighbour's value, renormalised
    v, ok = t.lookup(wi, wo, "trilinear")
    assert ok.all() and np.allclose(v, [1.0, 2.0, 3.0])
    # below the surface the BRDF is 0, and that is known
    v, ok = t.lookup(np.array([0.0, 0.6, -0.8]), wo)
    assert ok.all() and np.all(v == 0)


def test_copy_is_independent():
    t = BRDFTable((2, 2, 2))
    c = t.copy()
    c.add(([0], [0], [0]), [[1.0, 1.0, 1.0]])
    assert not t.measured.any() and c.measured[0, 0, 0].all()


def test_above_horizon_mask_and_coverage_of_it():
    from gonio.physics.table import above_horizon

    up = above_horizon(MERL_SHAPE)
    th, td, pd = bin_angles()
    # independent: the z components in angle form
    TH, TD, PD = np.meshgrid(th, td, pd, indexing="ij")
    ci = np.cos(TH) * np.cos(TD) - np.sin(TH) * np.sin(TD) * np.cos(PD)
    co = np.cos(TH) * np.cos(TD) + np.sin(TH) * np.sin(TD) * np.cos(PD)
    sure = np.minimum(np.abs(ci), np.abs(co)) > 1e-12
    assert np.array_equal(up[sure], ((ci > 0) & (co > 0))[sure])
    t = BRDFTable.from_material(Lambert(np.full(3, 0.5)))
    assert t.coverage(up) == 1.0 and t.coverage() == pytest.approx(up.mean())


def test_bin_index_of_any_finite_angle_is_valid():
    i, j, k = bin_index(np.array([-1e308, 1e308, 3.0]), np.array([1e308, -5.0, 2.0]), np.array([1e308, -1e308, 7.5]))
    assert np.all((i >= 0) & (i < 90) & (j >= 0) & (j < 90) & (k >= 0) & (k < 180))
    assert [int(x) for x in bin_index(0.1, 0.2, 0.3 + 4 * np.pi)] == [int(x) for x in bin_index(0.1, 0.2, 0.3)]
