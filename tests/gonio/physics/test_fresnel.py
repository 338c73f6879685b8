"""Fresnel reflectance: exact dielectric and conductor, Schlick."""

import numpy as np
import pytest

from gonio.physics.brdf import fresnel as fr


def complex_fresnel(c, n, k):
    """Reference: the textbook complex form, written here independently."""
    e = n + 1j * k
    ct = np.sqrt(1 - (1 - c * c) / e**2 + 0j)
    rp = (e * c - ct) / (e * c + ct)
    rs = (c - e * ct) / (c + e * ct)
    return 0.5 * (abs(rp) ** 2 + abs(rs) ** 2)


C = np.linspace(1e-6, 1.0, 2001)


def test_dielectric_normal_incidence_and_brewster():
    assert fr.fresnel_dielectric(1.0, 1.5) == pytest.approx(0.04, abs=1e-15)
    # At Brewster's angle the p-polarised part vanishes: F = Rs/2.
    tb = np.arctan(1.5)
    ci, ct = np.cos(tb), np.sqrt(1 - np.sin(tb) ** 2 / 1.5**2)
    rs = (ci - 1.5 * ct) / (ci + 1.5 * ct)
    assert fr.fresnel_dielectric(ci, 1.5) == pytest.approx(0.5 * rs * rs, rel=1e-12)


@pytest.mark.parametrize("eta", [1.1, 1.5, 2.4, 1 / 1.5])
def test_dielectric_matches_complex_form_with_k0(eta):
    ref = complex_fresnel(C, eta, 0.0)
    ref = np.where(np.isnan(ref), 1.0, ref)  # TIR in the reference: |r| = 1
    np.testing.assert_allclose(fr.fresnel_dielectric(C, eta), ref, atol=1e-12)


def test_dielectric_total_internal_reflection_and_inside_flip():
    # Light inside glass (cos < 0 means it arrives from the other side):
    # beyond the critical angle asin(1/1.5) everything is reflected.
    crit = np.arcsin(1 / 1.5)
    assert fr.fresnel_dielectric(-np.cos(crit + 0.01), 1.5) == 1.0
    assert fr.fresnel_dielectric(-np.cos(crit - 0.01), 1.5) < 1.0
    # The inside view with eta equals the outside view with 1/eta.
    np.testing.assert_allclose(fr.fresnel_dielectric(-C, 1.5), fr.fresnel_dielectric(C, 1 / 1.5), atol=1e-15)
    assert fr.fresnel_dielectric(0.2, 1 / 1.5) == 1.0


@pytest.mark.parametrize("n, k", [(0.18, 3.42), (1.66, 8.1), (0.05, 1e3), (3.0, 0.01), (1.5, 0.0)])
def test_conductor_matches_complex_form(n, k):
    np.testing.assert_allclose(fr.fresnel_conductor(C, n, k), complex_fresnel(C, n, k), atol=1e-12, rtol=1e-12)


def test_conductor_broadcasts_per_channel():
    f = fr.fresnel_conductor(C[:, None], np.array([0.18, 0.42, 1.37]), np.array([3.42, 2.35, 1.77]))
    assert f.shape == (len(C), 3)
    np.testing.assert_allclose(f[:, 1], complex_fresnel(C, 0.42, 2.35), atol=1e-12)


def test_matched_indices_exact_is_zero_schlick_is_not():
    """Schlick's approximation does not vanish when the two indices are equal
    (F0 = 0 still gives (1 - cos θ)^5), while the exact formulas do."""
    c = np.linspace(0.0, 1.0, 101)
    assert np.all(fr.fresnel_dielectric(c, 1.0) == 0.0)
    assert np.all(fr.fresnel_conductor(c, 1.0, 0.0) < 1e-15)
    f0 = fr.schlick_f0(1.0)
    assert f0 == 0.0
    s = fr.fresnel_schlick(c, f0)
    np.testing.assert_allclose(s, (1 - c) ** 5, atol=1e-15)
    assert s[0] == 1.0 and s[50] > 0.03


@pytest.mark.parametrize(
    "func",
    [
        lambda c: fr.fresnel_dielectric(c, 1.5),
        lambda c: fr.fresnel_dielectric(c, 1.0001),
        lambda c: fr.fresnel_conductor(c, 0.18, 3.42),
        lambda c: fr.fresnel_conductor(c, 1.5, 0.0),
        lambda c: fr.fresnel_schlick(c, 0.04),
    ],
)
def test_reflectance_goes_to_one_at_grazing(func):
    assert func(0.0) == pytest.approx(1.0, abs=1e-12)
    vals = func(np.array([1e-2, 1e-4, 1e-8]))
    assert np.all(np.diff(vals) > 0)  # rising toward grazing
    assert vals[-1] > 0.999


def test_schlick_f0_of_conductor_is_exact_normal_incidence():
    assert fr.schlick_f0(0.18, 3.42) == pytest.approx(float(fr.fresnel_conductor(1.0, 0.18, 3.42)), rel=1e-12)


def test_hemispherical_average_known_values():
    # F = 1 everywhere averages to 1; Schlick with F0 has the closed form F0 + (1 - F0)/21.
    assert fr.hemispherical_average(lambda mu: np.ones_like(mu))[0] == pytest.approx(1.0, abs=1e-14)
    avg = fr.hemispherical_average(lambda mu: fr.fresnel_schlick(mu, 0.04))
    assert avg[0] == pytest.approx(0.04 + 0.96 / 21, abs=1e-12)


# ---- the Fresnel term as the model evaluates it (the compiled kernel where numba is there), against references
# the code did not compute: a kernel checked only against the numpy path would pass a bug made in both

def _hecht(c, n):
    """Fresnel's equations for a real index n (Hecht, *Optics*, ch. 4; Born & Wolf §1.5), from Snell's law
    sin θt = sin θi / n, unpolarised: (Rs + Rp)/2 with rs = (cos θi − n cos θt)/(cos θi + n cos θt) and
    rp = (n cos θi − cos θt)/(n cos θi + cos θt)."""
    st = np.sqrt(1.0 - c * c) / n
    ct = np.sqrt(1.0 - st * st)
    rs = (c - n * ct) / (c + n * ct)
    rp = (n * c - ct) / (n * c + ct)
    return 0.5 * (rs * rs + rp * rp)


def _mirror_fresnel(doc_fresnel, theta, path):
    """F(θ) as a GGX model (α = 0.3) evaluates it, by ``path`` ("specular": the compiled kernel when there,
    "specular_numpy"), read off in the mirror configuration (θi = θo = θ, φo = φi + π: h is the normal and θd
    = θ) as f · 4 cos²θ / (D G2) with GGX's D(n) = 1/(π α²) and height-correlated G2 = 1/(1 + 2Λ),
    Λ = (√(1 + α² tan²θ) − 1)/2 (Walter et al. 2007; Heitz 2014, eqs. 85–86) written out here."""
    from gonio.physics.brdf import load_material

    a = 0.3
    m = load_material({"material": {"model": "microfacet", "ndf": "ggx", "alpha": a,
                                    "masking": "height-correlated", **doc_fresnel}})
    t = np.asarray(theta, dtype=np.float64)
    wi = np.stack([np.sin(t), 0 * t, np.cos(t)], axis=-1)
    wo = wi * [-1.0, 1.0, 1.0]
    lam = 0.5 * (np.sqrt(1.0 + a * a * np.tan(t) ** 2) - 1.0)
    dg = (1.0 / (np.pi * a * a)) / (1.0 + 2.0 * lam)
    return getattr(m, path)(wi, wo) * (4.0 * np.cos(t) ** 2 / dg)[:, None]


PATHS = ["specular", "specular_numpy"]


@pytest.mark.parametrize("path", PATHS)
def test_the_model_s_glass_reflects_the_published_values(path):
    """Glass, n = 1.5: at 45° Rs = 0.0920 and Rp = 0.00846 (the textbook values for air to glass), so
    F = 0.0502; at normal incidence 0.04; at Brewster's angle (56.3°) Rp = 0 and F = Rs/2 = ((n² − 1)/(n² +
    1))²/2 = 0.07396. A Snell's law without the square of η, or r⊥ with another denominator, is off by far
    more than these digits."""
    t = np.array([0.0, np.pi / 4, np.arctan(1.5)])
    F = _mirror_fresnel({"fresnel": "dielectric", "eta": 1.5}, t, path)
    np.testing.assert_allclose(F[0], 0.04, rtol=1e-9)
    np.testing.assert_allclose(F[1], 0.5 * (0.0920 + 0.00846), rtol=2e-3)
    np.testing.assert_allclose(F[2], 0.5 * (1.25 / 3.25) ** 2, rtol=1e-9)


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("eta", [1.33, 1.5, 2.4])
def test_the_model_s_dielectric_is_fresnel_s_equations_at_every_angle(path, eta):
    t = np.radians(np.linspace(0.0, 88.0, 45))
    F = _mirror_fresnel({"fresnel": "dielectric", "eta": eta}, t, path)
    np.testing.assert_allclose(F, np.repeat(_hecht(np.cos(t), eta)[:, None], 3, axis=1), rtol=1e-9)


@pytest.mark.parametrize("path", PATHS)
def test_the_model_s_gold_is_the_complex_fresnel_of_its_index(path):
    """Gold's η + ik per channel (the project's RGB gold: 0.18 + 3.42i, 0.42 + 2.35i, 1.37 + 1.77i; the green
    one Johnson and Christy's near 550 nm), against the complex form written in this file; at normal incidence
    ((n − 1)² + k²)/((n + 1)² + k²): 0.777 in green."""
    eta, k = [0.18, 0.42, 1.37], [3.42, 2.35, 1.77]
    t = np.radians(np.linspace(0.0, 88.0, 45))
    F = _mirror_fresnel({"fresnel": "conductor", "eta": eta, "k": k}, t, path)
    ref = np.stack([complex_fresnel(np.cos(t), n, kk) for n, kk in zip(eta, k)], axis=1)
    np.testing.assert_allclose(F, ref, rtol=1e-9)
    assert F[0, 1] == pytest.approx(((0.42 - 1) ** 2 + 2.35**2) / ((1.42) ** 2 + 2.35**2), rel=1e-9)
    assert F[0, 1] == pytest.approx(0.777, abs=1e-3)
