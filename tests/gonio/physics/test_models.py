"""The microfacet model: reciprocity, positivity, energy, a known albedo, and
the Kulla–Conty compensation (white furnace)."""

import numpy as np
import pytest

from gonio.physics.brdf import GGX, Beckmann, Fresnel, Lambert, Microfacet
from gonio.physics.brdf.multiscatter import AlbedoTable, single_scatter_albedo
from tests.helpers import directional_albedo, hemisphere, sph

GOLD = Fresnel("conductor", eta=np.array([0.18, 0.42, 1.37]), k=np.array([3.42, 2.35, 1.77]))
GLASS = Fresnel("dielectric", eta=np.array([1.5, 1.5, 1.5]))
WHITE = Fresnel("schlick", f0=np.ones(3))  # F = 1 exactly


def models():
    out = []
    for cls in (GGX, Beckmann):
        for ax, ay in ((0.05, 0.05), (0.3, 0.3), (1.0, 1.0), (0.4, 0.1)):
            for fres in (GOLD, GLASS):
                for corr in (True, False):
                    out.append(pytest.param(Microfacet(cls(ax, ay), fres, correlated=corr),
                                            id=f"{cls.__name__}-{ax}-{ay}-{fres.kind}-{'corr' if corr else 'sep'}"))
    return out


@pytest.mark.parametrize("model", models())
def test_reciprocity_and_positivity(model):
    wi, wo = hemisphere(5000, 1), hemisphere(5000, 2)
    f = model.eval(wi, wo)
    assert f.shape == (5000, 3)
    assert np.all(f >= 0) and np.all(np.isfinite(f))
    np.testing.assert_allclose(f, model.eval(wo, wi), rtol=1e-12, atol=0)


def test_zero_below_the_surface():
    m = Microfacet(GGX(0.3, 0.3), GOLD, diffuse=np.full(3, 0.5))
    up, down = sph(0.4), sph(2.0, 1.0)
    assert np.all(m.eval(up, down) == 0) and np.all(m.eval(down, up) == 0)
    assert np.all(m.eval(np.array([1.0, 0.0, 0.0]), up) == 0)  # exactly on the horizon


def test_specular_term_matches_an_independent_evaluation():
    """D F G2 / (4 cos θi cos θo) written out from Walter 2007 / Heitz 2014."""
    a = 0.25
    m = Microfacet(GGX(a, a), GOLD)
    wi, wo = hemisphere(300, 3), hemisphere(300, 4)
    h = wi + wo
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    t2 = (1 - h[:, 2] ** 2) / h[:, 2] ** 2
    D = 1 / (np.pi * a * a * h[:, 2] ** 4 * (1 + t2 / a**2) ** 2)

    def lam(w):
        return (-1 + np.sqrt(1 + a * a * (1 - w[:, 2] ** 2) / w[:, 2] ** 2)) / 2

    G2 = 1 / (1 + lam(wi) + lam(wo))
    c = np.sum(wi * h, axis=-1)[:, None]
    n, k = GOLD.eta, GOLD.k
    e = n + 1j * k
    ct = np.sqrt(1 - (1 - c * c) / e**2)
    F = 0.5 * (abs((e * c - ct) / (e * c + ct)) ** 2 + abs((c - e * ct) / (c + e * ct)) ** 2)
    ref = (D * G2 / (4 * wi[:, 2] * wo[:, 2]))[:, None] * F
    np.testing.assert_allclose(m.eval(wi, wo), ref, rtol=1e-10)


def test_diffuse_term_adds_albedo_over_pi():
    spec = Microfacet(GGX(0.3, 0.3), GLASS)
    both = Microfacet(GGX(0.3, 0.3), GLASS, diffuse=np.array([0.5, 0.2, 0.1]))
    wi, wo = hemisphere(100, 5), hemisphere(100, 6)
    np.testing.assert_allclose(both.eval(wi, wo) - spec.eval(wi, wo), np.broadcast_to([0.5 / np.pi, 0.2 / np.pi, 0.1 / np.pi], (100, 3)), rtol=1e-12)
    lam = Lambert(np.full(3, 0.8))
    assert directional_albedo(lam.eval, sph(0.6))[0] == pytest.approx(0.8, abs=1e-6)


def test_known_value_ggx_alpha_1_normal_incidence():
    """A GGX conductor with F = 1, height-correlated G2, α = 1 reflects about
    0.31 of normally incident light (single scattering)."""
    m = Microfacet(GGX(1.0, 1.0), WHITE)
    e = directional_albedo(m.eval, np.array([0.0, 0.0, 1.0]), n_theta=800, n_phi=64)
    assert e[0] == pytest.approx(0.3069, abs=1e-3)
    # gonio's own albedo quadrature agrees with this independent one
    assert single_scatter_albedo(m.distribution, [[0, 0, 1.0]])[0] == pytest.approx(e[0], abs=2e-4)


@pytest.mark.parametrize("cls", [GGX, Beckmann])
@pytest.mark.parametrize("alpha", [1e-3, 0.05, 0.3, 1.0])
@pytest.mark.parametrize("theta", [0.0, 0.7, 1.3])
def test_energy_conservation_single_scattering(cls, alpha, theta):
    """White furnace: with F = 1 the directional albedo never exceeds 1, and is
    close to 1 for a narrow lobe (little masking)."""
    m = Microfacet(cls(alpha, alpha), WHITE)
    e = directional_albedo(m.eval, sph(theta, 0.3))[0]
    assert e <= 1.0 + 1e-4
    if alpha <= 0.05 and theta < 1.0:
        assert e > 0.98


@pytest.mark.parametrize("cls", [GGX, Beckmann])
@pytest.mark.parametrize("ax, ay", [(0.3, 0.3), (0.6, 0.6), (1.0, 1.0), (0.7, 0.15)])
@pytest.mark.parametrize("theta", [0.0, 0.6, 1.1, 1.35])
def test_white_furnace_with_multiple_scattering(cls, ax, ay, theta):
    """With F = 1 and the Kulla–Conty lobe the albedo is 1 within 2e-3 (the
    issue's bound; measured within 1.3e-4, so 1e-3 is asserted)."""
    m = Microfacet(cls(ax, ay), WHITE, multiple_scattering=True)
    e = directional_albedo(m.eval, sph(theta, 0.5))
    assert e[0] == pytest.approx(1.0, abs=1e-3)
    single = directional_albedo(Microfacet(cls(ax, ay), WHITE).eval, sph(theta, 0.5))[0]
    assert single < e[0]  # the lobe adds what single scattering lost


def test_multiple_scattering_lobe_is_reciprocal_and_coloured_by_fresnel():
    m = Microfacet(GGX(0.6, 0.6), GOLD, multiple_scattering=True)
    wi, wo = hemisphere(2000, 7), hemisphere(2000, 8)
    np.testing.assert_allclose(m.eval(wi, wo), m.eval(wo, wi), rtol=1e-12)
    ms = m.eval(wi, wo) - Microfacet(GGX(0.6, 0.6), GOLD).eval(wi, wo)
    assert np.all(ms > 0)
    # gold: red reflects more than blue, in the multiple-scattering lobe too
    assert np.all(ms[:, 0] > ms[:, 2])


def test_multiple_scattering_costs_nothing_unless_asked(monkeypatch):
    calls = []
    orig = AlbedoTable.build.__func__
    monkeypatch.setattr(AlbedoTable, "build", classmethod(lambda cls, *a, **k: calls.append(1) or orig(cls, *a, **k)))
    Microfacet(GGX(0.3, 0.3), GOLD)
    assert calls == []
    Microfacet(GGX(0.3, 0.3), GOLD, multiple_scattering=True)
    assert calls == [1]


def test_albedo_table_interpolates_its_integrand():
    d = GGX(0.5, 0.2)
    t = AlbedoTable.build(d)
    w = hemisphere(40, 9)
    np.testing.assert_allclose(t(w), single_scatter_albedo(d, w), atol=2e-3)
    assert 0 < t.average < 1


def test_two_lobes_are_the_weighted_sum_of_each_lobe_alone():
    """(1 − w) f_s(α) + w f_s(α₂) + ρ/π, against the two single-lobe materials evaluated on their own, on the
    compiled and the numpy path, at random and grazing pairs; reciprocity holds; a non-finite pair is NaN. A
    mix weighted (1, w), or a diffuse term added per lobe, fails."""
    from gonio.physics.brdf import load_material
    from tests.helpers import hemisphere

    base = {"model": "microfacet", "ndf": "ggx", "fresnel": "conductor", "eta": [0.18, 0.42, 1.37],
            "k": [3.42, 2.35, 1.77]}
    two = load_material({"material": {**base, "alpha": 0.3, "second_alpha": 0.05, "second_weight": 0.3,
                                      "diffuse": [0.1, 0.2, 0.3]}})
    a = load_material({"material": {**base, "alpha": 0.3}})
    b = load_material({"material": {**base, "alpha": 0.05}})
    wi, wo = hemisphere(4000, seed=3), hemisphere(4000, seed=4)
    wi[:200, 2] = 1e-4  # grazing
    wi /= np.linalg.norm(wi, axis=-1, keepdims=True)
    want = 0.7 * a.eval(wi, wo) + 0.3 * b.eval(wi, wo) + np.array([0.1, 0.2, 0.3]) / np.pi
    got = two.eval(wi, wo)
    assert np.allclose(got, want, rtol=1e-12, atol=0)
    assert np.allclose(two.specular_numpy(wi, wo) + np.array([0.1, 0.2, 0.3]) / np.pi, want, rtol=1e-9, atol=0)
    assert np.allclose(two.eval(wo, wi), got, rtol=1e-12, atol=0)
    bad = wi.copy()
    bad[0, 0] = np.nan
    assert np.all(np.isnan(two.eval(bad, wo)[0])) and np.all(np.isfinite(two.eval(bad, wo)[1:]))


def test_a_second_lobe_is_refused_with_multiple_scattering_or_half_given():
    from gonio.base.errors import InputError
    from gonio.physics.brdf import load_material

    base = {"model": "microfacet", "ndf": "ggx", "fresnel": "dielectric", "eta": 1.5, "alpha": 0.2}
    with pytest.raises(InputError, match="needs both second_alpha and second_weight"):
        load_material({"material": {**base, "second_alpha": 0.05}})
    with pytest.raises(InputError, match="multiple_scattering is for one lobe"):
        load_material({"material": {**base, "second_alpha": 0.05, "second_weight": 0.2, "multiple_scattering": True}})
    with pytest.raises(InputError, match=r"second_weight.*\[0, 1\]"):
        load_material({"material": {**base, "second_alpha": 0.05, "second_weight": 1.5}})
