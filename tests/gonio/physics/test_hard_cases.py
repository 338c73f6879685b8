"""No NaN or inf for finite input, in float64 and float32, on the hard cases:
tiny and anisotropic-near-zero widths, grazing and below-horizon cosines,
wi = -wo, wi = wo = n, θh = 0, total internal reflection, strong absorbers,
and values a rounding step outside [-1, 1]."""

import itertools

import numpy as np
import pytest

from gonio.physics import geometry as g
from gonio.physics.brdf import GGX, Beckmann, Fresnel, Microfacet
from gonio.physics.brdf import fresnel as fr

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
@pytest.mark.parametrize("dist", DISTS, ids=repr)
def test_compiled_kernel_equals_the_numpy_path(dist, dtype):
    """The numba kernels and the numpy expressions compute the same thing, hard
    cases included: to 1e-9 relative in float64, to float32's budget in float32
    (where the kernel computes in float32 arithmetic for widths ≥ 1e-3)."""
    from gonio.physics.brdf import kernels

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
            # rounding noise (1e-80, 1e-17) on one path and 0 on the other, as
            # is a float32 Beckmann value below float32's smallest normal number
            # (float64 arithmetic, rounded to a subnormal; 0 in float32 arithmetic)
            rel_floor = 1e-3 if dtype == np.float32 else 1e-6
            floor = np.maximum(rel_floor * np.abs(b).max(axis=1, keepdims=True), np.finfo(dtype).tiny)
            err = np.abs(a - b) / np.maximum(np.abs(b), floor)
            assert np.max(err[ok]) < tol, (fres.kind, corr)
            assert np.array_equal(np.isfinite(a), np.isfinite(b))


@pytest.mark.parametrize("alpha", [1e-3, 1e-2, 0.1, 0.5, 1.0])
def test_float32_arithmetic_keeps_the_float32_budget(alpha):
    """The GGX kernel computes float32 input in float32 arithmetic (for widths
    of at least F32_ALPHA_MIN): against float64 truth it adds at most 2e-4
    relative (floor: 1e-3 of the pair's largest channel) to the error that
    rounding the directions to float32 causes by itself, wherever both cosines
    exceed 0.05 — except within 1e-5 of a dielectric's critical angle
    (sin θd = η for η < 1), where F's slope is infinite and float32
    arithmetic in any form loses more: there it stays within 1e-3.
    Pairs are drawn uniformly and around the specular peak."""
    from gonio.physics.brdf import kernels

    if not kernels.AVAILABLE:
        pytest.skip("numba is not installed or GONIO_NO_JIT is set")
    assert alpha >= kernels.F32_ALPHA_MIN
    rng = np.random.default_rng(11)

    def hemi(n):
        w = rng.normal(size=(n, 3))
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        w[:, 2] = np.abs(w[:, 2])
        return w

    n = 40000
    wi, wo, h = hemi(n), hemi(n), hemi(n)
    h[:, :2] *= 3 * alpha  # half vectors within a few widths of the normal
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    wi = np.concatenate([wi, wi])
    wo = np.concatenate([wo, 2 * np.sum(wi[:n] * h, axis=1, keepdims=True) * h - wi[:n]])
    keep = (wi[:, 2] > 0.05) & (wo[:, 2] > 0.05)
    wi, wo = wi[keep], wo[keep]
    a32, b32 = wi.astype(np.float32), wo.astype(np.float32)
    cos_d = np.sum(wi * g.half_vector(wi, wo), axis=-1)
    sin_d = np.sqrt(np.clip(1.0 - cos_d * cos_d, 0.0, 1.0))
    for fres in FRESNELS:
        edge = np.zeros((len(wi), 3), bool)
        if fres.kind == "dielectric":
            edge = (fres.eta < 1) & (np.abs(sin_d[:, None] - fres.eta) < 1e-5)
        for corr in (True, False):
            m = Microfacet(GGX(alpha, alpha), fres, correlated=corr)
            truth = m.specular(wi, wo)
            rounded_inputs = m.specular(a32.astype(np.float64), b32.astype(np.float64))
            f32 = m.specular(a32, b32)
            # the float32 arithmetic is what is measured, not float64 rounded once
            assert np.any(f32 != rounded_inputs.astype(np.float32))
            floor = np.maximum(np.abs(truth), 1e-3 * np.abs(truth).max(axis=1, keepdims=True) + 1e-300)
            e_in = np.abs(rounded_inputs - truth) / floor
            e_32 = np.abs(f32.astype(np.float64) - truth) / floor
            assert np.max((e_32 - 2 * e_in)[~edge]) < 2e-4, (fres.kind, corr)
            assert np.max(e_32[edge], initial=0.0) < 1e-3, (fres.kind, corr)


def test_narrow_lobes_in_float32_are_computed_in_float64():
    """Below F32_ALPHA_MIN the kernel computes float32 input in float64 and
    rounds once: equal to the float64 result rounded (on pairs away from the
    horizon, where the dtype's own guard thresholds do not come in)."""
    from gonio.physics.brdf import kernels

    if not kernels.AVAILABLE:
        pytest.skip("numba is not installed or GONIO_NO_JIT is set")
    rng = np.random.default_rng(12)
    w = rng.normal(size=(4000, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w[:, 2] = np.abs(w[:, 2]) + 0.05
    a, b = w[:2000].astype(np.float32), w[2000:].astype(np.float32)
    for fres in FRESNELS:
        m = Microfacet(GGX(kernels.F32_ALPHA_MIN / 2, 0.3), fres)
        ref = m.specular(a.astype(np.float64), b.astype(np.float64))
        ref = np.minimum(ref, np.finfo(np.float32).max).astype(np.float32)
        np.testing.assert_array_equal(m.specular(a, b), ref)


@pytest.mark.parametrize("dist", [GGX(0.3, 0.1), Beckmann(0.2, 0.2)], ids=repr)
def test_kernel_adds_the_diffuse_term_as_the_numpy_path_does(dist, monkeypatch):
    """eval with a Lambertian term: the kernel adds ρ/π in its loop; the same
    values as the numpy path (specular + ρ/π where both directions are up)."""
    from gonio.physics.brdf import kernels

    if not kernels.AVAILABLE:
        pytest.skip("numba is not installed or GONIO_NO_JIT is set")
    wi, wo = hard_pairs()
    for fres in FRESNELS:
        m = Microfacet(dist, fres, diffuse=np.array([0.2, 0.0, 1.0]))
        fast = m.eval(wi, wo)
        with monkeypatch.context() as mp:
            mp.setattr(kernels, "AVAILABLE", False)
            ref = m.eval(wi, wo)
        floor = np.maximum(1e-6 * np.abs(ref).max(axis=1, keepdims=True), 1e-300)
        assert np.max(np.abs(fast - ref) / np.maximum(np.abs(ref), floor)) < 1e-9, fres.kind
        below = (wi[:, 2] <= 0) | (wo[:, 2] <= 0)
        assert np.all(fast[below] == 0) and np.all(fast[~below][:, 2] >= 1.0 / np.pi * (1 - 1e-15))


def test_numpy_path_is_used_without_the_kernel(monkeypatch):
    from gonio.physics.brdf import kernels

    m = Microfacet(GGX(0.3, 0.3), FRESNELS[0])
    wi, wo = hard_pairs()
    monkeypatch.setattr(kernels, "AVAILABLE", False)
    np.testing.assert_array_equal(m.specular(wi, wo), m.specular_numpy(wi, wo))
