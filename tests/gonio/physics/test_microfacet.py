"""Normal distributions and Smith masking: normalisation, Heitz's projected-area
identity, known forms of Λ, symmetry, and the limits at the horizon."""

import numpy as np
import pytest
from scipy import integrate, special

from gonio.physics.brdf.microfacet import ALPHA_MIN, GGX, Beckmann, distribution
from tests.helpers import gl, hemisphere, sph

ALPHAS = [1e-3, 0.05, 0.3, 1.0]
ISO = [(cls, a) for cls in (GGX, Beckmann) for a in ALPHAS]


def projected_normal_integral_iso(d, alpha):
    """∫ D(m) cos θm dm by adaptive quadrature in x = tan θm / α (so the lobe
    has unit width in x at any alpha); isotropic: the φ integral is 2π."""

    def f(x):
        t = np.arctan(alpha * x)
        m = sph(t)
        return float(d.D(m)) * np.cos(t) * np.sin(t) * alpha / (1 + (alpha * x) ** 2) * 2 * np.pi

    val, err = integrate.quad(f, 0, np.inf, limit=400, epsabs=1e-12, epsrel=1e-12)
    return val


@pytest.mark.parametrize("cls, alpha", ISO)
def test_ndf_is_normalised(cls, alpha):
    assert projected_normal_integral_iso(cls(alpha, alpha), alpha) == pytest.approx(1.0, abs=1e-8)


def _aniso_projected_integral(d, ax, ay, n=400):
    # In stretched slopes u = (tan θ cos φ / αx, tan θ sin φ / αy) the integral
    # is ∫ P22(u) d²u; here done on a polar grid in u with r = tan(β), β ∈ [0, π/2).
    beta, wb = gl(n, 0.0, 0.5 * np.pi)
    psi, wp = gl(n, 0.0, 2.0 * np.pi)
    B, P = np.meshgrid(beta, psi, indexing="ij")
    r = np.tan(B)
    sx, sy = ax * r * np.cos(P), ay * r * np.sin(P)  # slopes
    m = np.stack((-sx, -sy, np.ones_like(sx)), -1)
    m /= np.linalg.norm(m, axis=-1, keepdims=True)
    # D(m) cos θm dm = D(m) cos⁴θm d²(slope); d²slope = αx αy r dr dψ; dr = sec² β dβ
    jac = ax * ay * r / np.cos(B) ** 2
    return np.sum(np.outer(wb, wp) * d.D(m) * m[..., 2] ** 4 * jac)


@pytest.mark.parametrize("cls", [GGX, Beckmann])
@pytest.mark.parametrize("ax, ay", [(0.3, 0.05), (1.0, 0.2), (0.1, 0.6)])
def test_anisotropic_ndf_is_normalised(cls, ax, ay):
    assert _aniso_projected_integral(cls(ax, ay), ax, ay) == pytest.approx(1.0, abs=2e-4)


def projected_area(d, wo, n_t=500, n_p=400):
    """∫ max(0, wo·m) D(m) dm, wo in the xz-plane. θm by Gauss–Legendre in
    x = tan θm / α mapped to [0, 1); φm integrated on the lit arc only, split
    at the terminator cos φ = -cot θo cot θm, so no kink sits inside a panel."""
    alpha = d.alpha_x
    u, wu = gl(n_t, 0.0, 1.0)
    x = u / (1 - u)
    dx = 1 / (1 - u) ** 2
    t = np.arctan(alpha * x)
    dt = alpha / (1 + (alpha * x) ** 2) * dx
    to = np.arccos(wo[2])
    with np.errstate(divide="ignore"):
        c = -np.cos(to) * np.cos(t) / np.where(np.sin(to) * np.sin(t) > 0, np.sin(to) * np.sin(t), 1e-300)
    phimax = np.arccos(np.clip(c, -1, 1))  # lit for |φ| < phimax
    p, wp = gl(n_p, 0.0, 1.0)
    PH = phimax[:, None] * p[None, :]
    T = np.broadcast_to(t[:, None], PH.shape)
    m = sph(T, PH)
    dot = np.maximum(m @ wo, 0.0)
    inner = np.sum(wp[None, :] * dot * d.D(m), axis=1) * phimax * 2.0  # ± φ
    return np.sum(wu * inner * np.sin(t) * dt)


@pytest.mark.parametrize("cls, alpha", [(c, a) for c in (GGX, Beckmann) for a in (0.05, 0.3, 1.0)])
@pytest.mark.parametrize("theta_o", [0.0, 0.5, 1.2, 1.5])
def test_projected_area_conservation(cls, alpha, theta_o):
    """Heitz 2014 eq. 18: ∫ G1(wo, m) ⟨wo, m⟩ D(m) dm = cos θo."""
    d = cls(alpha, alpha)
    wo = sph(theta_o)
    lhs = float(d.G1(wo)) * projected_area(d, wo)
    assert lhs == pytest.approx(np.cos(theta_o), abs=1e-4)


@pytest.mark.parametrize("alpha", [0.01, 0.2, 0.7, 1.3])
def test_lambda_known_closed_forms(alpha):
    """Λ against Heitz 2014 eqs. 86 and 87 written out here, at a spread of angles."""
    theta = np.linspace(0.01, 1.55, 60)
    w = sph(theta, 0.7)
    a = 1 / (alpha * np.tan(theta))
    ggx = (-1 + np.sqrt(1 + 1 / a**2)) / 2
    beck = (special.erf(a) - 1) / 2 + np.exp(-a * a) / (2 * a * np.sqrt(np.pi))
    # (the textbook form cancels for small Λ: its own error is ~1e-16 absolute)
    np.testing.assert_allclose(GGX(alpha, alpha).smith_lambda(w), ggx, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(Beckmann(alpha, alpha).smith_lambda(w), beck, rtol=1e-7, atol=1e-14)


def test_anisotropic_lambda_uses_projected_width():
    # Λ of an anisotropic lobe is that of an isotropic lobe of width
    # sqrt(αx² cos²φ + αy² sin²φ) (Heitz 2014 eq. 80).
    ax, ay, phi = 0.6, 0.1, 0.4
    w = sph(1.1, phi)
    ae = np.sqrt(ax**2 * np.cos(phi) ** 2 + ay**2 * np.sin(phi) ** 2)
    for cls in (GGX, Beckmann):
        assert cls(ax, ay).smith_lambda(w) == pytest.approx(cls(ae, ae).smith_lambda(w), rel=1e-12)


@pytest.mark.parametrize("cls", [GGX, Beckmann])
def test_masking_ranges_and_limits(cls):
    d = cls(0.4, 0.4)
    w = hemisphere(2000, 7)
    wi, wo = w[:1000], w[1000:]
    for g in (d.G1(w), d.G2(wi, wo), d.G2(wi, wo, correlated=False)):
        assert np.all((g >= 0) & (g <= 1))
    # height-correlated G2 >= separable G2 (Heitz 2014 §6: correlation reduces shadowing)
    assert np.all(d.G2(wi, wo) >= d.G2(wi, wo, correlated=False) - 1e-15)
    assert d.G1([0, 0, 1.0]) == 1.0  # no masking at normal incidence
    assert d.G1([1.0, 0, 0]) == 0.0  # total masking at the horizon
    assert d.G1([0.6, 0, -0.8]) == 0.0  # below the surface
    # the microfacet seen from behind masks nothing of its own: χ⁺(w·m)
    assert d.G1(sph(0.3), m=sph(1.45, np.pi)) == 0.0
    # reciprocal and symmetric in x → -x, y → -y
    np.testing.assert_allclose(d.G2(wi, wo), d.G2(wo, wi), rtol=1e-14)


@pytest.mark.parametrize("cls", [GGX, Beckmann])
def test_visibility_is_g2_over_cosines(cls):
    d = cls(0.35, 0.15)
    wi, wo = hemisphere(500, 8), hemisphere(500, 9)
    for corr in (True, False):
        ref = d.G2(wi, wo, correlated=corr) / (4 * wi[:, 2] * wo[:, 2])
        np.testing.assert_allclose(d.visibility(wi, wo, corr), ref, rtol=1e-12)


def test_ndf_values():
    a = 0.3
    m = sph(0.4)
    t2 = np.tan(0.4) ** 2
    ggx = 1 / (np.pi * a * a * np.cos(0.4) ** 4 * (1 + t2 / a**2) ** 2)  # Walter 2007 eq. 33
    beck = np.exp(-t2 / a**2) / (np.pi * a * a * np.cos(0.4) ** 4)  # Walter 2007 eq. 25
    assert GGX(a, a).D(m) == pytest.approx(ggx, rel=1e-13)
    assert Beckmann(a, a).D(m) == pytest.approx(beck, rel=1e-13)
    assert GGX(a, a).D([0.6, 0, -0.8]) == 0.0 and Beckmann(a, a).D([1.0, 0, 0]) == 0.0


def test_widths_are_validated_and_floored():
    with pytest.raises(ValueError, match="alpha_x"):
        GGX(-0.1, 0.2)
    with pytest.raises(ValueError, match="alpha_y"):
        Beckmann(0.1, float("nan"))
    # below ALPHA_MIN the lobe is evaluated at ALPHA_MIN: finite everywhere
    assert GGX(1e-12, 1e-12).D([0, 0, 1.0]) == pytest.approx(1 / (np.pi * ALPHA_MIN**2))
    with pytest.raises(ValueError, match="unknown distribution"):
        distribution("phong", 0.1)


@pytest.mark.parametrize("cls", [GGX, Beckmann])
def test_quadrature_integrates_the_projected_ndf(cls):
    # nodes are for ∫ g(m) D(m) cos θm dm: g = 1 gives 1, g = cos θm gives the
    # mean cosine computed independently with scipy.
    for alpha in (1e-3, 0.2, 1.0):
        d = cls(alpha, alpha)
        m, w = d.quadrature(128, 8)
        assert np.sum(w) == pytest.approx(1.0, abs=1e-12)

        def f(x, alpha=alpha, d=d):
            t = np.arctan(alpha * x)
            return float(d.D(sph(t))) * np.cos(t) ** 2 * np.sin(t) * alpha / (1 + (alpha * x) ** 2) * 2 * np.pi

        ref = integrate.quad(f, 0, np.inf, limit=400, epsabs=1e-13)[0]
        assert np.sum(w * m[:, 2]) == pytest.approx(ref, abs=2e-5)


# ---- Beckmann's D as the model evaluates it (the compiled kernel where numba is there), against closed forms
# the code did not compute: a kernel checked only against the numpy path would pass a bug made in both

def _beckmann_lambda(t, a):
    """Smith's Λ for Beckmann, exact (Walter et al. 2007, with its erf; Heitz 2014, eq. 87):
    Λ = (erf(ν) − 1)/2 + exp(−ν²)/(2ν√π), ν = 1/(α tan θ)."""
    nu = 1.0 / (a * np.tan(t))
    return 0.5 * (special.erf(nu) - 1.0) + np.exp(-nu * nu) / (2.0 * nu * np.sqrt(np.pi))


@pytest.mark.parametrize("path", ["specular", "specular_numpy"])
@pytest.mark.parametrize("a", [0.1, 0.3, 0.6])
def test_the_model_s_beckmann_lobe_is_the_closed_form(path, a):
    """D F G2 / (4 cos θi cos θo) of a Beckmann model with F = 1 (Schlick's F0 = 1), by ``path`` ("specular": the
    compiled kernel when there), against D = exp(−tan²θh/α²) / (π α² cos⁴θh) (Walter et al. 2007, eq. 25) and
    G2 = 1/(1 + Λi + Λo) written out here, on pairs out of the specular plane with θh up to 60°. A cos³ for the
    cos⁴ is off by cos θh there (up to 2×)."""
    from gonio.physics.brdf import load_material

    m = load_material({"material": {"model": "microfacet", "ndf": "beckmann", "alpha": a, "fresnel": "schlick",
                                    "f0": 1.0, "masking": "height-correlated"}})
    rng = np.random.default_rng(7)
    ti, to = rng.uniform(0.05, 1.3, 40), rng.uniform(0.05, 1.3, 40)
    pi_, po = rng.uniform(0, 2 * np.pi, 40), rng.uniform(0, 2 * np.pi, 40)
    wi = np.stack([np.sin(ti) * np.cos(pi_), np.sin(ti) * np.sin(pi_), np.cos(ti)], axis=-1)
    wo = np.stack([np.sin(to) * np.cos(po), np.sin(to) * np.sin(po), np.cos(to)], axis=-1)
    h = (wi + wo) / np.linalg.norm(wi + wo, axis=-1, keepdims=True)
    keep = h[:, 2] > 0.5  # θh ≤ 60°
    wi, wo, h, ti, to = wi[keep], wo[keep], h[keep], ti[keep], to[keep]
    th = np.arccos(h[:, 2])
    D = np.exp(-np.tan(th) ** 2 / a**2) / (np.pi * a * a * np.cos(th) ** 4)
    G2 = 1.0 / (1.0 + _beckmann_lambda(ti, a) + _beckmann_lambda(to, a))
    ref = D * G2 / (4.0 * np.cos(ti) * np.cos(to))
    got = getattr(m, path)(wi, wo)
    assert keep.sum() >= 15 and th.max() > 0.6
    big = ref > 1e-12 * ref.max()
    np.testing.assert_allclose(got[big], np.repeat(ref[big, None], 3, axis=1), rtol=1e-9)
    # and normalised: ∫ D cos θ dω = 1 over the hemisphere by quadrature of the closed form itself, θ then 2π
    val = integrate.quad(lambda t: np.exp(-np.tan(t) ** 2 / a**2) / (np.pi * a * a * np.cos(t) ** 3)
                         * np.sin(t) * 2 * np.pi, 0, np.pi / 2, limit=200)[0]
    assert val == pytest.approx(1.0, abs=1e-8)
