"""The compiled kernels called directly (gonio.physics.brdf.kernels): the
non-finite rule applied in the loop and the computation dtype taken from the
caller (decision 0028). Their agreement with the numpy path is in
test_hard_cases.py."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from gonio.physics.brdf import kernels

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed or GONIO_NO_JIT is set")

GOLD = dict(kind="conductor", eta=np.array([0.18, 0.42, 1.37]), k=np.array([3.42, 2.35, 1.77]), f0=None)
GLASS = dict(kind="dielectric", eta=np.array([1.5, 1.5, 1 / 1.5]), k=None, f0=None)
SCHLICK = dict(kind="schlick", eta=None, k=None, f0=np.array([0.04, 0.5, 0.9]))
# (ndf, alpha): the GGX loops in float32 and float64 arithmetic, the Beckmann loop
LOBES = [("ggx", 0.3), ("ggx", kernels.F32_ALPHA_MIN / 2), ("beckmann", 0.3)]


def _pairs(n=64, seed=3):
    """n pairs above the surface, then every non-finite value in every
    component of wi and of wo (one per pair), a block boundary crossed."""
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(2 * n, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w[:, 2] = np.abs(w[:, 2]) + 0.05
    wi, wo = w[:n], w[n:]
    bad_i, bad_o = [], []
    for v in (np.nan, np.inf, -np.inf):
        for side in (0, 1):
            for c in range(3):
                a, b = wi[0].copy(), wo[0].copy()
                (a if side == 0 else b)[c] = v
                bad_i.append(a)
                bad_o.append(b)
    k = len(bad_i)
    # the bad pairs spread through a batch longer than one block (256 pairs)
    wi = np.concatenate([np.tile(wi, (5, 1)), bad_i])
    wo = np.concatenate([np.tile(wo, (5, 1)), bad_o])
    order = np.random.default_rng(seed + 1).permutation(len(wi))
    return wi[order], wo[order], order >= len(wi) - k


def _eval(wi, wo, ndf, alpha, fres, dtype, diffuse=None):
    return kernels.microfacet_specular(wi, wo, ndf, alpha, alpha, fres["kind"], fres["eta"], fres["k"],
                                       fres["f0"], True, np.dtype(dtype), diffuse)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("fres", [GOLD, GLASS, SCHLICK], ids=lambda f: f["kind"])
@pytest.mark.parametrize("ndf, alpha", LOBES)
def test_kernel_applies_the_non_finite_rule(ndf, alpha, fres, dtype):
    """A pair with a NaN or ±inf component is NaN in every channel, straight
    from the kernel (no isfinite pass before it), without a warning; every
    other pair is what it is without the bad ones in the batch. Fails if a
    loop drops the rule (a bad pair would be 0 or a finite value), or if the
    NaN leaks into a neighbouring pair of the same vector lane block."""
    wi, wo, bad = _pairs()
    wi, wo = wi.astype(dtype), wo.astype(dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = _eval(wi, wo, ndf, alpha, fres, dtype, diffuse=np.array([0.1, 0.0, 0.3]))
        alone = _eval(wi[~bad], wo[~bad], ndf, alpha, fres, dtype, diffuse=np.array([0.1, 0.0, 0.3]))
    assert out.dtype == dtype
    assert np.all(np.isnan(out[bad]))
    assert np.all(np.isfinite(out[~bad])) and np.all(out[~bad] >= 0)
    np.testing.assert_array_equal(out[~bad], alone)


@pytest.mark.parametrize("ndf", ["ggx", "beckmann"])
def test_kernel_computes_in_the_dtype_it_is_given(ndf):
    """Mixed float32 / float64 directions are computed in the dtype the caller
    names (float64 for a mixed pair, as float_dtype decides), both operands
    converted: fails if the second operand is rounded to the first one's
    dtype (float32 here) instead."""
    wi, wo, bad = _pairs()
    wi, wo = wi[~bad], wo[~bad]
    w32 = wi.astype(np.float32)
    ref = _eval(w32.astype(np.float64), wo, ndf, 0.3, GOLD, np.float64)
    mixed = _eval(w32, wo, ndf, 0.3, GOLD, np.float64)
    assert mixed.dtype == np.float64
    np.testing.assert_array_equal(mixed, ref)
    # and the other way round: float64 first, float32 second
    o32 = wo.astype(np.float32)
    np.testing.assert_array_equal(_eval(wi, o32, ndf, 0.3, GOLD, np.float64),
                                  _eval(wi, o32.astype(np.float64), ndf, 0.3, GOLD, np.float64))
