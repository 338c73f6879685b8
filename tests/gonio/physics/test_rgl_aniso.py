"""Anisotropic RGL .bsdf files (issue 31) as Mitsuba 3's measured plugin reads them: at the file's nodes it returns
the source's f cos θo to float32 precision, and over random pairs on the whole hemisphere of incidence (φi from 0 to
2π) a median within 5 % of the material — where the isotropic file of the same material is 67 % off."""

import math

import mitsuba as mi
import numpy as np
import pytest

from gonio.cli.main import main
from gonio.physics.brdf import load_material
from gonio.physics.table import rgl
from gonio.physics.table.rglaniso import build_bsdf_aniso
from tests.gonio.physics.test_renderer_exports import _eval  # Mitsuba's eval at pairs, one at a time

LUMA = np.array([0.2126, 0.7152, 0.0722])
TURNED = {"material": {"model": "microfacet", "ndf": "ggx", "alpha_x": 0.35, "alpha_y": 0.08, "fresnel": "conductor",
                       "eta": [1.66, 0.96, 0.62], "k": [8.1, 6.7, 5.4], "tangent_deg": 17.0}}


def _load(fields, tmp_path):
    mi.set_variant("scalar_rgb")
    path = tmp_path / "a.bsdf"
    rgl.write_tensor_file(path, fields)
    return mi.load_dict({"type": "measured", "filename": str(path)})


@pytest.fixture(scope="module")
def brushed(tmp_path_factory):
    m = load_material("brushed-aluminium")
    fields = build_bsdf_aniso(m.eval, "brushed", n_theta_i=16, n_phi_i=25, n=32, rgb=True)
    return m, fields, _load(fields, tmp_path_factory.mktemp("bsdf"))


def _node_pairs(fields, a, t):
    """The file's node pairs of slice (φi a, θi t): ωi, and ωo = reflect(ωi, ωm) at the warped grid's nodes."""
    n = fields["vndf"].shape[-1]
    g = np.linspace(0.0, 1.0, n)
    U, V = np.meshgrid(g, g)
    ti, pi_ = float(fields["theta_i"][t]), float(fields["phi_i"][a])
    wi = np.array([math.sin(ti) * math.cos(pi_), math.sin(ti) * math.sin(pi_), math.cos(ti)])
    um, vm = rgl.warp(fields["vndf"][a, t], U.reshape(-1), V.reshape(-1))
    th, ph = um * um * 0.5 * math.pi, 2.0 * math.pi * vm - math.pi
    mm = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    wo = 2.0 * (mm @ wi)[:, None] * mm - wi
    up = wo[:, 2] > 0.02
    return np.broadcast_to(wi, wo[up].shape), wo[up]


def test_a_spectral_anisotropic_file_carries_each_channel_on_its_band(tmp_path):
    """The spectral file (what pbrt-v4 and Mitsuba's spectral variants read): at a node, 650, 540 and 450 nm give the
    R, G and B values. Fails with the spectra's channel and wavelength axes confused with φi's."""
    mi.set_variant("scalar_spectral")
    m = load_material(TURNED)
    fields = build_bsdf_aniso(m.eval, "turned", n_theta_i=6, n_phi_i=5, n=12)
    assert fields["spectra"].shape == (5, 6, 6, 12, 12) and "rgb" not in fields
    path = tmp_path / "s.bsdf"
    rgl.write_tensor_file(path, fields)
    b = mi.load_dict({"type": "measured", "filename": str(path)})
    wi, wo = _node_pairs(fields, 1, 3)
    ref = m.eval(wi, wo) * wo[:, 2:3]
    got = _eval(b, wi, wo, wavelengths=[650.0, 540.0, 450.0, 600.0])
    big = ref > 1e-3 * ref.max()
    np.testing.assert_allclose(got[big], ref[big], rtol=3e-4)


def test_mitsuba_returns_the_source_at_the_file_s_nodes(brushed):
    """At a node (φi, θi) × the warped grid, Mitsuba's value is f cos θo to 3e-4 (float32). Fails with φm taken
    relative to φi (the isotropic convention), the slices in (θi, φi) order, σ at the wrong incident azimuth, or a
    missing 4σ/D factor."""
    m, fields, b = brushed
    mi.set_variant("scalar_rgb")
    for a, t in ((3, 5), (10, 9), (20, 12)):
        wi, wo = _node_pairs(fields, a, t)
        ref = m.eval(wi, wo) * wo[:, 2:3]
        got = _eval(b, wi, wo)
        big = ref > 1e-3 * ref.max()
        np.testing.assert_allclose(got[big], ref[big], rtol=3e-4)


def _pairs(n=1500, max_deg=70.0, seed=3):
    rng = np.random.default_rng(seed)

    def dirs():
        z = rng.uniform(math.cos(math.radians(max_deg)), 1.0, n)
        p = rng.uniform(0.0, 2.0 * math.pi, n)
        s = np.sqrt(1.0 - z * z)
        return np.stack([s * np.cos(p), s * np.sin(p), z], axis=-1)

    return dirs(), dirs()


def test_between_the_nodes_mitsuba_is_within_five_percent_of_the_material_over_the_whole_hemisphere(brushed,
                                                                                                    tmp_path):
    """The issue's target: median relative error ≤ 5 % over random pairs with θi, θo ≤ 70° and φi over the whole
    turn (measured 1.0 % for brushed aluminium, 16 × 25 × 32²); the turned brushing too. Fails with φm relative
    to φi, or σ taken at another incident azimuth."""
    m, _, b = brushed
    wi, wo = _pairs()
    for model, bsdf in ((m, b), (load_material(TURNED), None)):
        if bsdf is None:
            bsdf = _load(build_bsdf_aniso(model.eval, "turned", rgb=True), tmp_path)
        ref = (model.eval(wi, wo) * wo[:, 2:3]) @ LUMA
        got = _eval(bsdf, wi, wo) @ LUMA
        ok = ref > 0
        rel = np.abs(got[ok] - ref[ok]) / ref[ok]
        assert np.median(rel) < 0.05 and np.quantile(rel, 0.9) < 0.2


def test_export_anisotropic_writes_what_mitsuba_reads_and_the_isotropic_one_is_refused_naming_the_flag(tmp_path,
                                                                                                     capsys):
    out = tmp_path / "ba.bsdf"
    assert main(["export", "brushed-aluminium", "--format", "rgl-bsdf", "-o", str(out)]) == 2
    assert "give --anisotropic for an anisotropic .bsdf" in capsys.readouterr().err
    assert main(["export", "brushed-aluminium", "--format", "rgl-bsdf", "--anisotropic", "--rgb", "--grid", "8,16",
                 "-o", str(out)]) == 0
    f = rgl.read_tensor_file(out)
    assert f["phi_i"].size == 25 and f["phi_i"][0] == pytest.approx(-math.pi) and f["phi_i"][-1] == pytest.approx(math.pi)
    assert f["rgb"].shape == (25, 8, 3, 16, 16) and f["vndf"].shape == (25, 8, 16, 16)
    mi.set_variant("scalar_rgb")
    b = mi.load_dict({"type": "measured", "filename": str(out)})
    wi, wo = _pairs(200, seed=5)
    m = load_material("brushed-aluminium")
    rel = np.abs(_eval(b, wi, wo) @ LUMA - (m.eval(wi, wo) * wo[:, 2:3]) @ LUMA) / ((m.eval(wi, wo) * wo[:, 2:3]) @ LUMA)
    assert np.median(rel) < 0.1  # a coarse 8 × 16² grid
    assert main(["export", "gold-ggx", "--format", "mitsuba", "--anisotropic", "-o", str(tmp_path / "g.xml")]) == 2
    assert "applies to --format rgl-bsdf only" in capsys.readouterr().err
