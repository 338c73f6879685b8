"""The anisotropic table's bins (issue 31): the bin of a direction pair, through vectors, reciprocity, φh's
circle, the horizon and the measure, against the isotropic bins and closed forms."""

import math

import numpy as np
import pytest

from gonio.base.errors import InputError
from gonio.physics.geometry import from_half_diff, to_half_diff
from gonio.physics.table.anisobins import (above_horizon4, bin_angles4, bin_edges4, bin_index4, bin_measure4,
                                           check_shape4)
from gonio.physics.table.bins import above_horizon, bin_index, bin_measure

SHAPE = (12, 10, 9, 16)


def _pairs(rng, n):
    """Random pairs of directions above the surface (uniform over the hemisphere's area)."""
    def dirs():
        z = rng.uniform(0.02, 1.0, n)
        a = rng.uniform(-math.pi, math.pi, n)
        s = np.sqrt(1 - z * z)
        return np.stack([s * np.cos(a), s * np.sin(a), z], axis=-1)
    return dirs(), dirs()


def test_every_bin_centre_through_its_directions_comes_back_to_its_bin():
    """Stops a half-bin offset of φh's centres or edges, and a φh binned on (-π, π] rather than [0, 2π)."""
    th, ph, td, pd = bin_angles4(SHAPE)
    I, L, J, K = np.meshgrid(*(np.arange(n) for n in SHAPE), indexing="ij")
    keep = above_horizon4(SHAPE)
    wi, wo = from_half_diff(th[I][keep], td[J][keep], pd[K][keep], ph[L][keep])
    got = bin_index4(*to_half_diff(wi, wo), SHAPE)
    for g, want in zip(got, (I[keep], L[keep], J[keep], K[keep])):
        assert np.array_equal(g, want)


def test_a_pair_and_its_reverse_share_a_bin_and_theta_and_phi_d_are_the_isotropic_bins():
    """Reciprocity: exchanging wi and wo keeps h and adds π to φd. Stops a fold of φh (by π, as the isotropic
    φd's), or a φd fold by mirroring (φd → -φd), each of which puts a pair and its reverse apart or an
    anisotropic material's φh and φh + π together."""
    rng = np.random.default_rng(31)
    wi, wo = _pairs(rng, 20000)
    a = bin_index4(*to_half_diff(wi, wo), SHAPE)
    b = bin_index4(*to_half_diff(wo, wi), SHAPE)
    for x, y in zip(a, b):
        assert np.array_equal(x, y)
    th, ph, td, pd = to_half_diff(wi, wo)
    iso = bin_index(th, td, pd, (SHAPE[0], SHAPE[2], SHAPE[3]))
    assert all(np.array_equal(x, y) for x, y in zip((a[0], a[2], a[3]), iso))
    # the pairs turned by π about the normal: the same (θh, θd, φd) bins, φh half the circle away
    rot = np.array([-1.0, -1.0, 1.0])
    c = bin_index4(*to_half_diff(wi * rot, wo * rot), SHAPE)
    assert np.array_equal(c[0], a[0]) and np.array_equal(c[2], a[2]) and np.array_equal(c[3], a[3])
    half = SHAPE[1] // 2
    moved = (c[1] - a[1]) % SHAPE[1]
    assert np.isin(moved, [half - 1, half, half + 1]).all() and np.mean(moved == half) > 0.9


def test_phi_h_is_taken_round_its_circle():
    """φh and φh ± 2π share a bin; just below 0 is the last bin, 0 the first (the docstring's example too)."""
    n = SHAPE[1]
    ph = np.array([0.0, 1e-12, -1e-12, math.pi, -math.pi + 1e-9, 2 * math.pi - 1e-9, 7.0, -7.0, 1e6])
    l = bin_index4(0.3, ph, 0.2, 0.1, SHAPE)[1]
    want = np.floor(np.mod(ph, 2 * math.pi) / (2 * math.pi) * n).astype(int)
    assert l.tolist() == np.minimum(want, n - 1).tolist()
    assert l[0] == 0 and l[2] == n - 1 and l[5] == n - 1
    assert bin_index4(0.3, ph + 2 * math.pi, 0.2, 0.1, SHAPE)[1][[0, 3, 6]].tolist() == l[[0, 3, 6]].tolist()


def test_the_horizon_is_the_isotropic_one_at_every_phi_h_and_holds_every_pair_above_the_surface():
    rng = np.random.default_rng(7)
    wi, wo = _pairs(rng, 20000)
    up = above_horizon4(SHAPE)
    assert up.shape == SHAPE and not up.flags.writeable
    assert np.array_equal(up, np.broadcast_to(above_horizon((12, 9, 16))[:, None], SHAPE))
    assert up[bin_index4(*to_half_diff(wi, wo), SHAPE)].all()


def test_the_measure_sums_over_phi_h_to_the_isotropic_one_and_over_everything_to_pi_squared():
    """Stops a missing or doubled Δφh (2π/n_φh): the total of sin θh cos θd sin θd over θh, θd ∈ [0, π/2],
    φh ∈ [0, 2π), φd ∈ [0, π) is 1 · 2π · ½ · π = π² (the midpoint rule's error at this resolution: 1e-3)."""
    w = bin_measure4(SHAPE)
    assert w.shape == SHAPE and not w.flags.writeable
    assert np.allclose(w.sum(axis=1), bin_measure((12, 9, 16)) * 2 * math.pi, rtol=1e-12, atol=0)
    fine = bin_measure4((90, 8, 90, 180))
    assert fine.sum() == pytest.approx(math.pi**2, rel=1e-3)
    e = bin_edges4(SHAPE)
    assert [len(x) for x in e] == [n + 1 for n in SHAPE]
    assert e[1][0] == 0 and e[1][-1] == pytest.approx(2 * math.pi, abs=1e-15)


@pytest.mark.parametrize("shape, what", [((10, 10, 10), "four positive"), ((10, 0, 10, 10), "four positive"),
                                         (("a", 1, 1, 1), "not four bin counts"),
                                         ((1000, 1000, 1000, 1000), "at most")])
def test_a_resolution_that_is_not_four_counts_or_too_large_is_refused_before_allocation(shape, what):
    with pytest.raises(InputError, match=what) as e:
        check_shape4(shape)
    assert e.value.args and "resolution" in str(e.value)
