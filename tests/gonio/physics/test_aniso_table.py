"""The anisotropic table (issue 31): its statistics are the isotropic table's (exact merge, entries, standard
errors), its analytic fill agrees with the isotropic bins for an isotropic material and varies in φh for an
anisotropic one, its lookups find the bins and interpolate between them, its coverage is weighted by measure."""

import math

import numpy as np
import pytest

from gonio.physics.brdf.models import Fresnel, Microfacet
from gonio.physics.brdf.microfacet import GGX
from gonio.physics.table.aniso import AnisoTable
from gonio.physics.table.anisobins import above_horizon4, bin_angles4, bin_index4, bin_measure4
from gonio.physics.table.bins import bin_values
from gonio.physics.geometry import from_half_diff, to_half_diff

SHAPE = (10, 8, 9, 12)
GOLD = Fresnel("conductor", eta=np.array([0.18, 0.42, 1.37]), k=np.array([3.42, 2.35, 1.77]))
ISO = Microfacet(GGX(0.3, 0.3), GOLD)
ANISO = Microfacet(GGX(0.1, 0.45), GOLD)


def _pairs(rng, n, zmin=0.05):
    def dirs():
        z = rng.uniform(zmin, 1.0, n)
        a = rng.uniform(-math.pi, math.pi, n)
        s = np.sqrt(1 - z * z)
        return np.stack([s * np.cos(a), s * np.sin(a), z], axis=-1)
    return dirs(), dirs()


def _samples(rng, n):
    wi, wo = _pairs(rng, n)
    idx = bin_index4(*to_half_diff(wi, wo), SHAPE)
    values = ANISO.eval(wi, wo) * rng.uniform(0.9, 1.1, (n, 1))
    return idx, values, rng.uniform(0.5, 2.0, (n, 3)), rng.uniform(0.0, 1e-3, (n, 3))


def test_a_table_built_in_two_parts_and_merged_is_the_table_built_at_once():
    """The exact merge (Chan et al.) through the shared statistics; stops a flat index that is not C order over
    four axes (the parts would land in other bins than the whole) and a merge of other kinds of table."""
    rng = np.random.default_rng(1)
    idx, v, w, var = _samples(rng, 6000)
    whole, a, b = AnisoTable(SHAPE), AnisoTable(SHAPE), AnisoTable(SHAPE)
    whole.add(idx, v, w, var)
    a.add(tuple(x[:2500] for x in idx), v[:2500], w[:2500], var[:2500])
    b.add(tuple(x[2500:] for x in idx), v[2500:], w[2500:], var[2500:])
    m = a.merge(b)
    assert isinstance(m, AnisoTable) and m.shape == SHAPE
    assert np.array_equal(m.count, whole.count)
    for f in ("sum_w", "mean", "m2", "var_num"):
        assert np.allclose(getattr(m, f), getattr(whole, f), rtol=1e-12, atol=1e-15), f
    assert np.allclose(m.std_error(), whole.std_error(), rtol=1e-10, atol=0)
    c = AnisoTable(SHAPE)
    c.merge_entries(*a.entries())
    c.merge_entries(*b.entries())
    assert all(np.array_equal(getattr(c, f), getattr(m, f)) for f in AnisoTable.STATISTICS)
    # a sample's bin is the one bin_index4 gave: the mean there is that sample's value
    one = AnisoTable(SHAPE)
    one.add(tuple(x[:1] for x in idx), v[:1])
    assert np.array_equal(one.mean[tuple(x[0] for x in idx)], v[0]) and one.count.sum() == 3
    from gonio.physics.table import BRDFTable
    with pytest.raises(ValueError, match="cannot merge"):
        a.merge(BRDFTable((10, 9, 12)))


def test_an_isotropic_material_fills_every_phi_h_with_the_isotropic_bins_values():
    """The analytic fill against the isotropic code path (bins.bin_values, which computes at φh = 0): the same at
    every φh to 1e-12. Stops a φh dropped from the fill's directions being caught only by anisotropic data."""
    t = AnisoTable.from_material(ISO, SHAPE)
    iso = bin_values(ISO, (10, 9, 12))
    up = above_horizon4(SHAPE)
    # where the centre's pair is above the surface (the bins cut by the horizon whose centre is below take
    # another value here than the isotropic quadrature of their part above: the highest pair's)
    th, ph, td, pd = (a.reshape(-1) for a in np.meshgrid(*bin_angles4(SHAPE), indexing="ij"))
    wi, wo = from_half_diff(th, td, pd, ph)
    centre_up = ((wi[:, 2] > 0) & (wo[:, 2] > 0)).reshape(SHAPE)
    assert centre_up.sum() > 0.85 * up.sum()
    want = np.broadcast_to(iso[:, None], SHAPE + (3,))
    assert np.allclose(t.mean[centre_up], want[centre_up], rtol=1e-12, atol=0)
    assert np.all(t.mean[up & ~centre_up] > 0) and np.all(t.mean[~up] == 0)
    assert np.array_equal(t.measured.all(axis=-1), up)


def test_an_anisotropic_material_varies_in_phi_h_as_the_material_does_at_the_bin_centres():
    t = AnisoTable.from_material(ANISO, SHAPE)
    th, ph, td, pd = bin_angles4(SHAPE)
    i, j, k = 3, 2, 4
    wi, wo = from_half_diff(th[i], td[j], pd[k], ph)
    assert np.allclose(t.mean[i, :, j, k], ANISO.eval(wi, wo), rtol=1e-12)
    # GGX(0.1, 0.45): φh = 0 (along the narrow width) and 90° differ by a large factor
    assert t.mean[i, 0, j, k, 1] / t.mean[i, 2, j, k, 1] > 2 or t.mean[i, 2, j, k, 1] / t.mean[i, 0, j, k, 1] > 2


def test_lookups_find_the_bins_interpolate_between_them_and_are_reciprocal():
    """Nearest lookup at the bin centres is the table; linear lookup there too (its nodes are the centres);
    between them, linear is nearer the material than nearest (a quadrilinear weight with a swapped axis would
    not be); a pair and its reverse give the same values; below the surface 0, valid."""
    t = AnisoTable.from_material(ANISO, (24, 24, 24, 48))
    th, ph, td, pd = bin_angles4(t.shape)
    rng = np.random.default_rng(5)
    sel = [rng.integers(0, n, 300) for n in t.shape]
    sel = [s[above_horizon4(t.shape)[tuple(sel)]] for s in sel]
    wi, wo = from_half_diff(th[sel[0]], td[sel[2]], pd[sel[3]], ph[sel[1]])
    ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    want = t.mean[tuple(s[ok] for s in sel)]
    for method in ("nearest", "linear"):
        got, valid = t.lookup(wi[ok], wo[ok], method)
        assert valid.all() and np.allclose(got, want, rtol=1e-9), method
    wi, wo = _pairs(rng, 4000, zmin=0.35)  # θ ≤ 70°
    f = ANISO.eval(wi, wo)[:, 1]
    err = {m: np.median(np.abs(t.lookup(wi, wo, m)[0][:, 1] - f) / f) for m in ("nearest", "linear")}
    assert err["linear"] < 0.6 * err["nearest"], err
    for m in ("nearest", "linear"):
        assert np.allclose(t.lookup(wi, wo, m)[0], t.lookup(wo, wi, m)[0], rtol=1e-12), m
    below = np.array([[0.3, 0.0, -0.95]])
    vals, valid = t.lookup(below, wo[:1])
    assert np.all(vals == 0) and valid.all()
    with pytest.raises(ValueError, match="unknown lookup"):
        t.lookup(wi, wo, "cubic")


def test_the_coverage_is_weighted_by_the_bins_measure_per_channel():
    """Half the φh circle measured in green only: green's share is ½ exactly (the measure is the same at every
    φh), red's 0; the θh = 0 row alone weighs its sin θh share, not its count's."""
    t = AnisoTable(SHAPE)
    up = above_horizon4(SHAPE)
    idx = np.nonzero(up[:, :4])
    w = np.zeros((idx[0].size, 3))
    w[:, 1] = 1.0
    t.add(idx, np.ones((idx[0].size, 3)), weights=w)
    cov = t.coverage_weighted()
    assert cov[0] == 0 and cov[1] == pytest.approx(0.5, rel=1e-12) and cov[2] == 0
    t2 = AnisoTable(SHAPE)
    idx = np.nonzero(up[:1])
    t2.add(idx, np.ones((idx[0].size, 3)))
    m = np.where(up, bin_measure4(SHAPE), 0.0)
    assert t2.coverage_weighted()[0] == pytest.approx(m[0].sum() / m.sum(), rel=1e-12)
    assert t2.coverage_weighted()[0] < np.count_nonzero(up[0]) / np.count_nonzero(up)


def _noisy(material, rng, k=6, sigma=0.05, shape=SHAPE, more=0):
    """k samples a bin at its centre's value with a relative noise σ, each carrying its variance; ``more``
    samples again in the second half of the φh circle (errors there √(k + more)/√k times smaller)."""
    truth = AnisoTable.from_material(material, shape)
    up = above_horizon4(shape)
    t = AnisoTable(shape)
    for s in range(k + more):
        idx = np.nonzero(up if s < k else up & (np.arange(shape[1]) >= shape[1] // 2)[None, :, None, None])
        f = truth.mean[idx]
        t.add(idx, f * (1 + sigma * rng.standard_normal(f.shape)), variances=(sigma * f) ** 2)
    return t


def test_an_isotropic_sample_is_found_isotropic_within_its_errors_and_an_anisotropic_one_is_not():
    """χ²/dof of the φh variation is 1 ± 0.05 for a noisy isotropic table (8 φh bins a row: a dof of n rather
    than n - 1 reads 0.875, an error taken as σ rather than σ² reads far off) and huge for brushed-metal GGX;
    the relative RMS is the size of the variation, not of the noise."""
    rng = np.random.default_rng(3)
    iso = _noisy(ISO, rng).isotropy()
    assert iso["rows"] > 1000 and iso["dof"] == 7 * iso["rows"]
    assert iso["chi2_per_dof"] == pytest.approx(1.0, abs=0.05) and iso["p_value"] > 1e-3
    assert iso["relative_rms"] < 0.05
    # errors 5 times smaller on half the circle: the row's mean must weigh them (an unweighted mean reads ~7)
    uneq = _noisy(ISO, rng, k=1, more=24).isotropy()
    assert uneq["chi2_per_dof"] == pytest.approx(1.0, abs=0.08)
    an = _noisy(ANISO, rng).isotropy()
    assert an["chi2_per_dof"] > 100 and an["p_value"] < 1e-12 and an["relative_rms"] > 0.3


def test_an_analytic_table_has_no_errors_to_test_but_its_variation_is_measured():
    iso = AnisoTable.from_material(ISO, SHAPE).isotropy()
    assert iso["rows"] == 0 and iso["chi2_per_dof"] is None and iso["p_value"] is None
    assert iso["relative_rms"] < 1e-12
    an = AnisoTable.from_material(ANISO, SHAPE).isotropy()
    assert an["relative_rms"] > 0.3
    assert AnisoTable(SHAPE).isotropy() == {"rows": 0, "dof": 0, "chi2_per_dof": None, "p_value": None,
                                           "relative_rms": 0.0}
