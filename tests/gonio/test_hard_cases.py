"""No NaN or inf for finite input, in float64 and float32, on the hard cases:
tiny and anisotropic-near-zero widths, grazing and below-horizon cosines,
wi = -wo, wi = wo = n, θh = 0, total internal reflection, strong absorbers,
and values a rounding step outside [-1, 1]."""

import itertools

import numpy as np
import pytest

from gonio import geometry as g
from gonio.brdf import GGX, Beckmann, Fresnel, Microfacet
from gonio.brdf import fresnel as fr

COSINES = [0.0, 1e-8, 1e-20, -1e-12, 1.0, 1.0 + 2.2e-16, -1.0 - 2.2e-16, 0.5]
DTYPES = [np.float64, np.float32]


def _dirs_with_cos(c, phi):
    s = np.sqrt(max(0.0, 1.0 - c * c))
    return np.array([s * np.cos(phi), s * np.sin(phi), c])


def hard_pairs():
    """Direction pairs of every hard kind, as (n, 3) arrays wi, wo."""
    dirs = [_dirs_with_cos(c, p) for c in COSINES for p in (0.0, 2.0)]
    wi, wo = [], []
    for a, b in itertools.product(dirs, dirs):
        wi.append(a)
        wo.append(b)
    for a in dirs:
        wi += [a, a, a]
        wo += [-a, a, np.array([-a[0], -a[1], a[2]])]  # wi = -wo, wi = wo, θh = 0 (mirror)
    n = np.array([0.0, 0.0, 1.0])
    wi += [n, n * (1 + 4e-16), np.array([1.0, 0, 0]), np.array([1.0, 0, 1e-300])]
    wo += [n, n, np.array([-1.0, 0, 0]), np.array([-1.0, 0, 1e-300])]
    return np.array(wi), np.array(wo)


DISTS = [
    GGX(1e-4, 1e-4), GGX(1e-2, 1e-2), GGX(0.5, 0.5), GGX(1.0, 1.0), GGX(0.5, 1e-9), GGX(1e-7, 0.8),
    Beckmann(1e-4, 1e-4), Beckmann(1e-2, 1e-2), Beckmann(0.5, 0.5), Beckmann(1.0, 1.0), Beckmann(0.5, 1e-9),
]
FRESNELS = [
    Fresnel("conductor", eta=np.array([0.18, 0.05, 1.0]), k=np.array([3.42, 1e3, 0.0])),
    Fresnel("dielectric", eta=np.array([1.5, 1.0, 1 / 1.5])),
    Fresnel("schlick", f0=np.array([0.04, 0.0, 1.0])),
]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("dist", DISTS, ids=repr)
def test_model_is_finite_and_non_negative(dist, dtype):
    wi, wo = hard_pairs()
    wi, wo = wi.astype(dtype), wo.astype(dtype)
    for fres in FRESNELS:
        for corr in (True, False):
            f = Microfacet(dist, fres, diffuse=np.array([0.2, 0.0, 1.0]), correlated=corr).eval(wi, wo)
            assert f.dtype == dtype
            assert np.all(np.isfinite(f)), (dist, fres.kind, corr)
            assert np.all(f >= 0)
            below = (wi[:, 2] <= 0) | (wo[:, 2] <= 0)
            assert np.all(f[below] == 0)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("dist", DISTS, ids=repr)
def test_distribution_terms_are_finite(dist, dtype):
    wi, wo = hard_pairs()
    wi, wo = wi.astype(dtype), wo.astype(dtype)
    h = g.half_vector(wi, wo)
    for v in (dist.D(wi), dist.D(h), dist.smith_lambda(wi), dist.projected_lambda(wi), dist.G1(wi), dist.G1(wi, h),
              dist.G2(wi, wo), dist.G2(wi, wo, h, correlated=False), dist.visibility(wi, wo),
              dist.visibility(wi, wo, correlated=False)):
        assert v.dtype == dtype
        assert np.all(np.isfinite(v)) and np.all(v >= 0)


def test_multiple_scattering_is_finite_in_both_dtypes():
    wi, wo = hard_pairs()
    m = Microfacet(GGX(0.5, 1e-9), FRESNELS[0], multiple_scattering=True)
    for dt in DTYPES:
        f = m.eval(wi.astype(dt), wo.astype(dt))
        assert f.dtype == dt and np.all(np.isfinite(f)) and np.all(f >= 0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_fresnel_is_finite_on_hard_cosines(dtype):
    c = np.array(COSINES, dtype=dtype)[:, None]
    for f in (
        fr.fresnel_dielectric(c, np.array([1.5, 1.0, 1 / 1.5, 1e3], dtype=dtype)),
        fr.fresnel_conductor(c, np.array([0.18, 1.0, 0.05, 1e-3], dtype=dtype), np.array([3.42, 0.0, 1e3, 1e3], dtype=dtype)),
        fr.fresnel_schlick(c, np.array([0.0, 0.04, 1.0], dtype=dtype)),
    ):
        assert f.dtype == dtype
        assert np.all(np.isfinite(f)) and np.all((f >= 0) & (f <= 1))


def test_fresnel_limits():
    # total internal reflection returns exactly 1; eta = 1 returns exactly 0
    assert fr.fresnel_dielectric(-0.1, 1.5) == 1.0
    assert fr.fresnel_dielectric(0.0, 1.0) == 0.0 and fr.fresnel_conductor(0.0, 1.0, 0.0) == 0.0
    # a strong absorber is a near-perfect mirror, accurately (no cancellation)
    f = fr.fresnel_conductor(np.linspace(0, 1, 11), 0.05, 1e3)
    assert np.all(f > 0.9999) and np.all(f <= 1.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_geometry_is_finite_on_hard_pairs(dtype):
    wi, wo = hard_pairs()
    wi, wo = wi.astype(dtype), wo.astype(dtype)
    for a in g.to_half_diff(wi, wo):
        assert a.dtype == dtype and np.all(np.isfinite(a))
    for f in (g.cos_phi, g.sin_phi, g.tan2_theta, g.sin_theta, g.normalize):
        assert np.all(np.isfinite(f(wi)))
    assert np.all(np.isfinite(g.normalize(np.zeros((2, 3), dtype=dtype))))


@pytest.mark.parametrize("dist", [GGX(0.2, 0.2), Beckmann(0.2, 0.2), GGX(0.5, 0.1)], ids=repr)
def test_float32_agrees_with_float64_away_from_grazing(dist):
    """float32 is a faithful evaluation, not merely a finite one: relative
    agreement with float64 to 1e-4 wherever both cosines exceed 0.05."""
    rng = np.random.default_rng(5)
    w = rng.normal(size=(20000, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w[:, 2] = np.abs(w[:, 2])
    wi, wo = w[:10000], w[10000:]
    keep = (wi[:, 2] > 0.05) & (wo[:, 2] > 0.05)
    for fres in FRESNELS:
        m = Microfacet(dist, fres, diffuse=np.array([0.2, 0.0, 1.0]))
        f64 = m.eval(wi[keep], wo[keep])
        f32 = m.eval(wi[keep].astype(np.float32), wo[keep].astype(np.float32))
        scale = np.maximum(np.abs(f64), 1e-6 * np.abs(f64).max())
        assert np.max(np.abs(f32 - f64) / scale) < 1e-4, fres.kind


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("dist", [d for d in DISTS if isinstance(d, GGX)], ids=repr)
def test_compiled_kernel_equals_the_numpy_path(dist, dtype):
    """The numba kernel and the numpy expressions compute the same thing, hard
    cases included: to 1e-9 relative in float64, to float32 rounding in float32
    (the kernel computes in float64 and rounds once)."""
    from gonio.brdf import kernels

    if not kernels.AVAILABLE:
        pytest.skip("numba is not installed or GONIO_NO_JIT is set")
    wi, wo = hard_pairs()
    rng = np.random.default_rng(4)
    r = rng.normal(size=(4000, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    r[:, 2] = np.abs(r[:, 2])
    wi = np.concatenate([wi, r[:2000]]).astype(dtype)
    wo = np.concatenate([wo, r[2000:]]).astype(dtype)
    for fres in FRESNELS:
        for corr in (True, False):
            m = Microfacet(dist, fres, correlated=corr)
            a, b = m.specular(wi, wo), m.specular_numpy(wi, wo)
            assert a.dtype == b.dtype == dtype
            a, b = a.astype(np.float64), b.astype(np.float64)
            ok = (wi[:, 2] > 0.05) & (wo[:, 2] > 0.05) if dtype == np.float32 else np.ones(len(wi), bool)
            tol = 1e-4 if dtype == np.float32 else 1e-9
            # relative, with a floor far below the pair's own values: Schlick's
            # (1 - cos)^5 at cos = 1 - 1e-16, or F of an index-1 "conductor", is
            # rounding noise (1e-80, 1e-17) on one path and 0 on the other
            rel_floor = 1e-3 if dtype == np.float32 else 1e-6
            floor = np.maximum(rel_floor * np.abs(b).max(axis=1, keepdims=True), 1e-300)
            err = np.abs(a - b) / np.maximum(np.abs(b), floor)
            assert np.max(err[ok]) < tol, (fres.kind, corr)
            assert np.array_equal(np.isfinite(a), np.isfinite(b))


def test_numpy_path_is_used_without_the_kernel(monkeypatch):
    from gonio.brdf import kernels

    m = Microfacet(GGX(0.3, 0.3), FRESNELS[0])
    wi, wo = hard_pairs()
    monkeypatch.setattr(kernels, "AVAILABLE", False)
    np.testing.assert_array_equal(m.specular(wi, wo), m.specular_numpy(wi, wo))
