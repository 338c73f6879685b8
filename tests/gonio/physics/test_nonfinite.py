"""Non-finite input to the BRDF models: NaN out for that pair, every channel, no
warning, on the compiled and the numpy path alike; the other pairs of the batch
unchanged (issue 15, item 13; gonio.physics._numerics)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from gonio.physics.brdf import GGX, Beckmann, Fresnel, Lambert, Microfacet, kernels

FRESNELS = [
    Fresnel("schlick", f0=np.array([0.04, 0.5, 0.9])),
    Fresnel("conductor", eta=np.array([0.18, 0.42, 1.37]), k=np.array([3.42, 2.35, 1.77])),
    Fresnel("dielectric", eta=np.array([1.5, 1.5, 1.5])),
]
BAD = [np.nan, np.inf, -np.inf]


def _pairs():
    """Four good pairs then, for each non-finite value, that value in each component of wi and of wo."""
    good_i = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [0.0, 0.6, 0.8], [0.3, 0.4, np.sqrt(0.75)]])
    good_o = np.array([[0.0, 0.0, 1.0], [-0.6, 0.0, 0.8], [0.0, 0.8, 0.6], [0.0, 0.0, 1.0]])
    wi, wo = [good_i], [good_o]
    for v in BAD:
        for side in (0, 1):
            for c in range(3):
                a, b = good_i[1].copy(), good_o[1].copy()
                (a if side == 0 else b)[c] = v
                wi.append(a[None])
                wo.append(b[None])
    return np.concatenate(wi), np.concatenate(wo)


def _models():
    out = [("lambert", Lambert(np.array([0.2, 0.5, 0.8])))]
    for dist in (GGX(0.3, 0.3), GGX(0.3, 0.1), Beckmann(1.0, 1.0), Beckmann(0.2, 0.2)):
        for fr in FRESNELS:
            out.append((f"{dist!r}-{fr.kind}", Microfacet(dist, fr, diffuse=np.array([0.1, 0.0, 0.3]))))
    out.append(("ggx-ms", Microfacet(GGX(0.7, 0.7), FRESNELS[1], multiple_scattering=True)))
    return out


MODELS = _models()


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("name, model", MODELS, ids=[n for n, _ in MODELS])
def test_non_finite_direction_gives_nan_without_warning(name, model, compiled, monkeypatch):
    if compiled and not kernels.AVAILABLE:
        pytest.skip("numba is not installed or GONIO_NO_JIT is set")
    if not compiled:
        monkeypatch.setattr(kernels, "AVAILABLE", False)
    wi, wo = _pairs()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a RuntimeWarning fails the test
        out = model.eval(wi, wo)
        spec = model.specular(wi, wo) if isinstance(model, Microfacet) else None
        alone = model.eval(wi[:4], wo[:4])
    assert out.shape == (len(wi), 3)
    assert np.all(np.isfinite(out[:4])) and np.all(out[:4] >= 0)
    np.testing.assert_array_equal(out[:4], alone)  # the bad pairs change nothing else in the batch
    assert np.all(np.isnan(out[4:])), name
    if spec is not None:
        assert np.all(np.isfinite(spec[:4])) and np.all(np.isnan(spec[4:]))


@pytest.mark.parametrize("fr", FRESNELS, ids=[f.kind for f in FRESNELS])
def test_both_paths_agree_on_non_finite_input(fr, monkeypatch):
    if not kernels.AVAILABLE:
        pytest.skip("numba is not installed or GONIO_NO_JIT is set")
    wi, wo = _pairs()
    for dist in (GGX(0.3, 0.3), Beckmann(1.0, 1.0)):
        m = Microfacet(dist, fr)
        fast = m.eval(wi, wo)
        with monkeypatch.context() as mp:
            mp.setattr(kernels, "AVAILABLE", False)
            ref = m.eval(wi, wo)
        np.testing.assert_array_equal(np.isnan(fast), np.isnan(ref))
        np.testing.assert_allclose(fast[:4], ref[:4], rtol=1e-9)


def test_numpy_specular_numpy_follows_the_rule():
    m = Microfacet(Beckmann(1.0, 1.0), FRESNELS[0])
    wi, wo = _pairs()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = m.specular_numpy(wi, wo)
    assert np.all(np.isfinite(out[:4])) and np.all(np.isnan(out[4:]))


def test_multiple_scattering_lobe_alone_follows_the_rule():
    m = Microfacet(GGX(0.7, 0.7), FRESNELS[1], multiple_scattering=True)
    wi, wo = _pairs()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = m._ms.eval(wi, wo)
    assert np.all(np.isfinite(out[:4])) and np.all(out[:4] > 0) and np.all(np.isnan(out[4:]))


def test_float32_input_keeps_float32_and_the_rule():
    m = Microfacet(GGX(0.3, 0.3), FRESNELS[0])
    wi, wo = (a.astype(np.float32) for a in _pairs())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = m.eval(wi, wo)
    assert out.dtype == np.float32 and np.all(np.isnan(out[4:])) and np.all(np.isfinite(out[:4]))
