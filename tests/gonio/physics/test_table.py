"""Binned tables: MERL indexing, streaming statistics and exact merges, analytic
fill, nearest and trilinear lookup."""

import math

import numpy as np
import pytest

from gonio.physics.brdf import GGX, Fresnel, Lambert, Microfacet
from gonio.physics.geometry import from_half_diff, to_half_diff
from gonio.physics.table import MERL_SHAPE, BRDFTable, bin_angles, bin_edges, bin_index
from tests.helpers import hemisphere

HALF_PI = 0.5 * math.pi


# MERL's reader, BRDFRead.cpp (Matusik et al. 2003), its three index functions
# statement by statement in Python's own scalar arithmetic (C doubles, (int)
# truncation): written from the reference, independent of gonio's code.
def merl_theta_half_index(theta_half):
    if theta_half <= 0.0:
        return 0
    theta_half_deg = (theta_half / (math.pi / 2.0)) * 90
    temp = math.sqrt(theta_half_deg * 90)
    return min(max(int(temp), 0), 89)


def merl_theta_diff_index(theta_diff):
    tmp = int(theta_diff / (math.pi * 0.5) * 90)
    return min(max(tmp, 0), 89)  # if tmp < 0: 0; elif tmp < 89: tmp; else 89


def merl_phi_diff_index(phi_diff):
    if phi_diff < 0.0:
        phi_diff += math.pi
    tmp = int(phi_diff / math.pi * 360 / 2)
    return min(max(tmp, 0), 179)  # if tmp < 0: 0; elif tmp < 179: tmp; else 179


def _around(x, n=3):
    """x and its n floating-point neighbours on either side."""
    out = [x]
    lo = hi = x
    for _ in range(n):
        lo, hi = math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf)
        out += [lo, hi]
    return out


def _edge_angles():
    """Every bin edge of every axis as the several floats one may compute it as, each ± 3 ulps."""
    th, td, pd = [], [], []
    for i in range(91):
        for x in ((i / 90) ** 2 * (math.pi / 2), i * i / 8100 * (math.pi / 2), (i / 90) ** 2 * math.pi / 2):
            th += _around(x)
    for j in range(91):
        for x in (j * (math.pi / 2) / 90, j / 90 * (math.pi / 2), j * math.pi / 180):
            td += _around(x)
    for k in range(181):
        for x in (k * math.pi / 180, k / 180 * math.pi):
            pd += _around(x) + _around(x - math.pi)
    # φd as atan2 gives it, [-π, π]: the domain of MERL's fold
    return th, td, [x for x in pd if -math.pi <= x <= math.pi]


def test_bin_index_follows_the_merl_definition():
    rng = np.random.default_rng(0)
    th, td, pd = rng.uniform(0, HALF_PI, 10000), rng.uniform(0, HALF_PI, 10000), rng.uniform(-np.pi, np.pi, 10000)
    i, j, k = bin_index(th, td, pd)
    assert i.tolist() == [merl_theta_half_index(x) for x in th.tolist()]
    assert j.tolist() == [merl_theta_diff_index(x) for x in td.tolist()]
    assert k.tolist() == [merl_phi_diff_index(x) for x in pd.tolist()]
    # clamps at the ends as MERL's reader does: φd = π lands in the last bin
    assert [int(x) for x in bin_index(HALF_PI, HALF_PI, np.pi)] == [89, 89, 179]
    assert [int(x) for x in bin_index(0.0, 0.0, 0.0)] == [0, 0, 0]
    assert [int(x) for x in bin_index(0.0, 0.0, -np.pi)] == [0, 0, 0]
    # bin 0 of θh is about 0.011° wide
    assert np.degrees(bin_edges()[0][1]) == pytest.approx(0.0111, abs=1e-4)


def test_an_angle_on_a_bin_edge_falls_where_merls_reader_puts_it():
    """Edges included: every edge of every axis, computed several ways and
    ± 3 ulps, gets MERL's bin (an offset of 1e-9 bin sent some of them to the
    neighbour: 1 ulp below bin i's edge is bin i - 1 in MERL's reader)."""
    th, td, pd = _edge_angles()
    i, _, _ = bin_index(np.array(th), 0.3, 0.3)
    _, j, _ = bin_index(0.3, np.array(td), 0.3)
    _, _, k = bin_index(0.3, 0.3, np.array(pd))
    assert i.tolist() == [merl_theta_half_index(x) for x in th]
    assert j.tolist() == [merl_theta_diff_index(x) for x in td]
    assert k.tolist() == [merl_phi_diff_index(x) for x in pd]


def test_a_direction_built_on_a_bin_edge_is_looked_up_in_merls_bin():
    """Direction pairs built from edge angles (one axis exactly on an edge,
    the others anywhere): nearest lookup returns the value of the bin MERL's
    index formulas give for the pair's angles (gonio.physics.geometry's
    to_half_diff, not the table code)."""
    shape = MERL_SHAPE
    t = BRDFTable(shape)
    t.count[...] = 1
    t.mean[...] = np.arange(t.n_bins, dtype=np.float64).reshape(shape)[..., None]  # each bin holds its flat index
    rng = np.random.default_rng(7)
    th_e, td_e, pd_e = (np.array(a) for a in _edge_angles())
    n = 3000
    th = ((rng.integers(0, 90, n) + rng.uniform(0, 1, n)) / 90) ** 2 * HALF_PI
    td = (rng.integers(0, 90, n) + rng.uniform(0, 1, n)) * HALF_PI / 90
    pd = (rng.integers(0, 180, n) + rng.uniform(0, 1, n)) * np.pi / 180
    axis = np.arange(n) % 3
    th = np.where(axis == 0, rng.choice(th_e, n), th)
    td = np.where(axis == 1, rng.choice(td_e, n), td)
    pd = np.where(axis == 2, rng.choice(pd_e, n), pd)
    wi, wo = from_half_diff(th, td, pd)
    up = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    wi, wo = wi[up], wo[up]
    a, _, c, d = to_half_diff(wi, wo)
    want = [(merl_theta_half_index(x) * 90 + merl_theta_diff_index(y)) * 180 + merl_phi_diff_index(z)
            for x, y, z in zip(a.tolist(), c.tolist(), d.tolist())]
    v, ok = t.lookup(wi, wo, "nearest")
    assert ok.all() and v[:, 0].astype(int).tolist() == want


def test_index_angle_index_is_the_identity_for_every_bin():
    th, td, pd = bin_angles()
    # the angle a bin stands for is its centre, half a bin from both edges (written out here)
    i = np.arange(90)
    np.testing.assert_allclose(th, ((i + 0.5) / 90) ** 2 * HALF_PI, rtol=1e-15)
    np.testing.assert_allclose(pd, (np.arange(180) + 0.5) * np.pi / 180, rtol=1e-15)
    I, J, K = np.meshgrid(np.arange(90), np.arange(90), np.arange(180), indexing="ij")
    i, j, k = bin_index(th[I], td[J], pd[K])
    assert np.array_equal(i, I) and np.array_equal(j, J) and np.array_equal(k, K)
    # ... and through direction vectors and back (rounding included), every bin
    wi, wo = from_half_diff(th[I], td[J], pd[K])
    a, _, c, d = to_half_diff(wi, wo)
    i, j, k = bin_index(a, c, d)
    assert np.array_equal(i, I) and np.array_equal(j, J) and np.array_equal(k, K)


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


def test_from_material_holds_the_material_at_the_bin_centres():
    m = Microfacet(GGX(0.3, 0.3), Fresnel("dielectric", eta=np.full(3, 1.5)), diffuse=np.array([0.3, 0.2, 0.1]))
    shape = (30, 20, 24)
    t = BRDFTable.from_material(m, shape)
    I, J, K = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
    # the centres, written out: halfway in the square-root coordinate of θh, halfway in θd and φd
    wi, wo = from_half_diff(((I + 0.5) / 30) ** 2 * HALF_PI, (J + 0.5) * HALF_PI / 20, (K + 0.5) * np.pi / 24)
    up = (wi[..., 2] > 0) & (wo[..., 2] > 0)
    np.testing.assert_allclose(t.mean[up], m.eval(wi, wo)[up], rtol=1e-14)
    # every bin a pair above the surface reaches holds a value: those whose
    # centre is above it and those cut by the horizon (their part above)
    from gonio.physics.table import above_horizon

    reach = above_horizon(shape)
    assert np.array_equal(t.measured, np.repeat(reach[..., None], 3, axis=-1))
    assert (up <= reach).all() and (reach & ~up).any() and np.all(t.mean[reach & ~up] > 0)
    # the others stand for nothing physical: unmeasured
    assert 0.5 < t.coverage() < 1.0 and np.all(t.std_error() == 0)
    assert t.metadata["source"] == "analytic" and t.metadata["bin_value"] == "bin centre"
    with pytest.raises(ValueError, match="samples"):
        BRDFTable.from_material(m, shape, samples=0)


def _brute_bin_average(material, shape, b, n=48):
    """The average of the BRDF over bin b by the pair measure, by a dense
    midpoint grid in the angles themselves (θh, θd, φd; weight sin θh sin θd
    cos θd), leaving out points with a direction below the surface."""
    eh, ed, ep = bin_edges(shape)
    i, j, k = b
    g = (np.arange(n) + 0.5) / n
    th = eh[i] + (eh[i + 1] - eh[i]) * g
    td = ed[j] + (ed[j + 1] - ed[j]) * g
    pd = ep[k] + (ep[k + 1] - ep[k]) * g
    TH, TD, PD = np.meshgrid(th, td, pd, indexing="ij")
    wi, wo = from_half_diff(TH, TD, PD)
    w = np.sin(TH) * np.sin(TD) * np.cos(TD) * ((wi[..., 2] > 0) & (wo[..., 2] > 0))
    return (w[..., None] * material.eval(wi, wo)).sum(axis=(0, 1, 2)) / w.sum()


def test_an_analytic_bin_holds_the_average_over_the_bin():
    """samples = n: the BRDF's average over each bin (pair measure), against a
    dense brute-force average; the centre value (samples = 1) is that average
    to second order: its error falls about 4-fold when the bins halve."""
    m = Microfacet(GGX(0.15, 0.15), Fresnel("schlick", f0=np.full(3, 0.9)), diffuse=np.array([0.1, 0.1, 0.1]))
    shape = (12, 10, 12)
    avg = BRDFTable.from_material(m, shape, samples=4)
    ctr = BRDFTable.from_material(m, shape)
    assert avg.metadata["bin_value"] == "bin average, 4³ Gauss-Legendre points"
    assert np.array_equal(avg.measured, ctr.measured)
    # near the specular peak, in the flanks, at grazing θd, and bins cut by
    # the horizon with their centre above it and below it
    from gonio.physics.table import above_horizon

    wi, wo = from_half_diff(*np.meshgrid(*bin_angles(shape), indexing="ij"))
    centre_up = (wi[..., 2] > 0) & (wo[..., 2] > 0)
    cut_below = np.argwhere(above_horizon(shape) & ~centre_up)
    bins = [(1, 2, 3), (3, 4, 5), (5, 1, 0), (2, 9, 6), (7, 2, 1), (5, 5, 0)]
    cut = [tuple(cut_below[0]), tuple(cut_below[len(cut_below) // 2])]
    for b in bins + cut:
        assert avg.measured[b].all(), b
        ref = _brute_bin_average(m, shape, b)
        # where the horizon cuts a bin its indicator is in the integrand, and
        # the rule converges slowly there: a few per cent, not 0.2 %
        np.testing.assert_allclose(avg.mean[b], ref, rtol=0.08 if b in cut else 2e-3, err_msg=str(b))
    # second order: the centre's error against the average, bins of half the width
    fine = (24, 20, 24)
    e_coarse = abs(ctr.mean[(3, 4, 5)][0] - _brute_bin_average(m, shape, (3, 4, 5))[0])
    f_ctr = BRDFTable.from_material(m, fine).mean[(6, 8, 10)][0]
    e_fine = abs(f_ctr - _brute_bin_average(m, fine, (6, 8, 10))[0])
    assert 2.5 < e_coarse / e_fine < 6.5


def test_lookup_nearest_and_trilinear():
    lam = Lambert(np.array([0.5, 0.4, 0.3]))
    t = BRDFTable.from_material(lam, (45, 45, 90))
    wi, wo = hemisphere(500, 3), hemisphere(500, 4)
    for method in ("nearest", "trilinear"):
        v, ok = t.lookup(wi, wo, method)
        assert v.shape == (500, 3) and ok.all()
        np.testing.assert_allclose(v, lam.eval(wi, wo), rtol=1e-12)
    # at the angles a bin stands for (its centre), trilinear returns the bin's value
    m = Microfacet(GGX(0.4, 0.4), Fresnel("schlick", f0=np.full(3, 0.5)))
    t = BRDFTable.from_material(m, (30, 30, 60))
    th, td, pd = bin_angles(t.shape)
    wi, wo = from_half_diff(th[10], td[7], pd[33])
    v, _ = t.lookup(wi, wo, "trilinear")
    np.testing.assert_allclose(v, t.mean[10, 7, 33], rtol=1e-9)
    # between bins it interpolates: halfway in index space is the average
    v, _ = t.lookup(*from_half_diff(th[10], (td[7] + td[8]) / 2, pd[33]), "trilinear")
    np.testing.assert_allclose(v, 0.5 * (t.mean[10, 7, 33] + t.mean[10, 8, 33]), rtol=1e-9)
    # φd wraps: at φd = π, halfway between the last bin's centre and bin 0's (≡ π + half a bin)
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
    """The bins a table can hold: those some pair above the surface reaches.
    Independent: the z components in angle form on a 3-point grid per axis
    that includes each bin's edges (and φd = 90°, an edge at this resolution)."""
    from gonio.physics.table import above_horizon

    shape = (30, 30, 60)
    up = above_horizon(shape)
    eh, ed, ep = bin_edges(shape)
    best = np.full(shape, -np.inf)
    for a in (0.0, 0.5, 1.0):
        th = (eh[:-1] + a * np.diff(eh))[:, None, None]
        for b in (0.0, 0.5, 1.0):
            td = (ed[:-1] + b * np.diff(ed))[None, :, None]
            for c in (0.0, 0.5, 1.0):
                pd = (ep[:-1] + c * np.diff(ep))[None, None, :]
                ci = np.cos(th) * np.cos(td) - np.sin(th) * np.sin(td) * np.cos(pd)
                co = np.cos(th) * np.cos(td) + np.sin(th) * np.sin(td) * np.cos(pd)
                best = np.maximum(best, np.minimum(ci, co))
    sure = np.abs(best) > 1e-12
    assert np.array_equal(up[sure], (best > 0)[sure]) and sure.mean() > 0.99
    t = BRDFTable.from_material(Lambert(np.full(3, 0.5)), shape)
    assert t.coverage(up) == 1.0 and t.coverage() == pytest.approx(up.mean())


def test_bin_index_of_any_finite_angle_is_valid():
    i, j, k = bin_index(np.array([-1e308, 1e308, 3.0]), np.array([1e308, -5.0, 2.0]), np.array([1e308, -1e308, 7.5]))
    assert np.all((i >= 0) & (i < 90) & (j >= 0) & (j < 90) & (k >= 0) & (k < 180))
    assert [int(x) for x in bin_index(0.1, 0.2, 0.3 + 4 * np.pi)] == [int(x) for x in bin_index(0.1, 0.2, 0.3)]


def test_merge_entries_is_merge_bit_for_bit():
    """What a Dask chunk sends back (the entries it holds) merges to merge()'s exact bits, overlapping
    entries included (where both tables hold samples the asymmetric Chan update runs)."""
    from gonio.physics.table import BRDFTable

    rng = np.random.default_rng(7)
    shape = (9, 9, 18)

    def table(n):
        t = BRDFTable(shape)
        idx = tuple(rng.integers(0, m, n) for m in shape)
        t.add(idx, rng.random((n, 3)), weights=rng.random((n, 3)) + 0.1, variances=rng.random((n, 3)) * 1e-3)
        return t

    a, b = table(400), table(300)
    want = a.merge(b)
    held = np.flatnonzero(b.count.reshape(-1) > 0)
    assert 0 < held.size < b.count.size and (a.count.reshape(-1)[held] > 0).any()  # some entries in both
    fields = ("count", "sum_w", "sum_w2", "mean", "m2", "var_num")
    got = a.copy()
    got.merge_entries(held, {f: getattr(b, f).reshape(-1)[held] for f in fields})
    for f in fields:
        assert np.array_equal(getattr(got, f), getattr(want, f)), f
