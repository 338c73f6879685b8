"""gonio export for renderers (issue 19), checked by Mitsuba 3 itself: the analytic exports' eval against gonio's
model, the RGL .bsdf export loaded by Mitsuba's ``measured`` plugin against its source, bad input refused."""

import math

import mitsuba as mi
import numpy as np
import pytest

from gonio.cli.main import main
from gonio.physics.brdf import load_material
from gonio.physics.brdf.mitsuba import masking_gap, mitsuba_dict, mitsuba_xml, schlick_eta
from gonio.physics.table import BRDFTable, rgl


def _mat(**t):
    return {"material": {"model": "microfacet", **t}}


GOLD = dict(fresnel="conductor", eta=[0.18, 0.42, 1.37], k=[3.42, 2.35, 1.77])


def _dirs(rng, n, max_deg=89.0):
    t = np.arccos(rng.uniform(math.cos(math.radians(max_deg)), 1.0, n))
    p = rng.uniform(0.0, 2.0 * math.pi, n)
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)


def _eval(bsdf, wi, wo, wavelengths=None):
    out = []
    for a, b in zip(wi, wo):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*a)
        if wavelengths is not None:
            si.wavelengths = mi.Spectrum(wavelengths)
        v = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(*b))
        out.append([v[0], v[1], v[2]])
    return np.array(out)


def _pairs(seed=0):
    """Random pairs over the hemisphere, and grazing ones (both directions beyond 80°)."""
    rng = np.random.default_rng(seed)
    wi = np.concatenate([_dirs(rng, 300), _dirs(rng, 100, 89.5)[:, [0, 1, 2]]])
    wo = np.concatenate([_dirs(rng, 300), _dirs(rng, 100, 89.5)])
    g = np.arange(300, 400)
    for w in (wi, wo):  # the grazing block: elevations 80–89.5°
        t = rng.uniform(math.radians(80), math.radians(89.5), g.size)
        p = rng.uniform(0, 2 * math.pi, g.size)
        w[g] = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)
    return wi, wo


#: Mitsuba's Beckmann G1 is Walter et al. 2007's rational approximation (its eq. 27), within 0.6 % of the exact
#: erf form gonio evaluates; GGX's is exact, so its exports agree to float32 precision
BECKMANN_RTOL = 6e-3


@pytest.mark.parametrize("doc, rtol", [
    (_mat(ndf="ggx", alpha=0.2, masking="separable", **GOLD), 1e-4),
    (_mat(ndf="beckmann", alpha_x=0.3, alpha_y=0.1, masking="separable", **GOLD), BECKMANN_RTOL),
    (_mat(ndf="ggx", alpha_x=0.3, alpha_y=0.1, masking="separable", **GOLD), 1e-4),
    (_mat(ndf="ggx", alpha=0.2, masking="separable", second_alpha=0.05, second_weight=0.3, **GOLD), 1e-4),
    (_mat(ndf="ggx", alpha=0.1, fresnel="dielectric", eta=1.5, masking="separable"), 1e-4),
    (_mat(ndf="beckmann", alpha=0.1, fresnel="dielectric", eta=1.5, masking="separable"), BECKMANN_RTOL),
    ({"material": {"model": "lambert", "diffuse": [0.6, 0.5, 0.2]}}, 1e-5),
], ids=["ggx-conductor", "anisotropic-beckmann", "anisotropic-ggx", "two-lobes", "ggx-dielectric",
        "beckmann-dielectric", "lambert"])
def test_a_mitsuba_export_evaluates_as_gonio_s_model(doc, rtol):
    """Mitsuba's eval (f cos θo) of the dictionary and of the XML equals gonio's model times cos θo — to float32
    precision for GGX, to Mitsuba's approximation of Beckmann's masking for Beckmann — where the value is above
    1e-4 of the peak, on random and grazing pairs; the XML and the dictionary give the same numbers. A swapped
    alpha_u/alpha_v, a lobe weight the wrong way round, eta for k, or the cosine left out fails."""
    mi.set_variant("scalar_rgb")
    m = load_material(doc)
    d, _ = mitsuba_dict(m)
    xml, _ = mitsuba_xml(m, "m")
    wi, wo = _pairs()
    ref = m.eval(wi, wo) * wo[:, 2:3]
    got = _eval(mi.load_dict(d), wi, wo)
    big = ref > 1e-4 * ref.max()
    np.testing.assert_allclose(got[big], ref[big], rtol=rtol)
    assert np.all(np.abs(got[~big]) <= 2e-4 * ref.max())
    np.testing.assert_array_equal(_eval(mi.load_string(xml), wi[:40], wo[:40]), got[:40])


def test_the_masking_note_states_mitsuba_s_shortfall():
    """A height-correlated material exported (Mitsuba's masking is separable): at θi = θo = 80° in the specular
    plane Mitsuba's value is lower by the fraction the note states (4.2 % for gold), and equal at normal
    incidence."""
    mi.set_variant("scalar_rgb")
    m = load_material("gold-ggx")
    d, notes = mitsuba_dict(m)
    gap = masking_gap(m)
    assert any(f"{100 * gap:.2g} % lower" in n for n in notes) and 0.03 < gap < 0.06
    t = math.radians(80)
    wi, wo = np.array([[math.sin(t), 0, math.cos(t)], [0, 0, 1.0]]), np.array([[-math.sin(t), 0, math.cos(t)],
                                                                              [0, 0, 1.0]])
    got = _eval(mi.load_dict(d), wi, wo)
    ref = m.eval(wi, wo) * wo[:, 2:3]
    np.testing.assert_allclose(got[0] / ref[0], 1 - gap, rtol=1e-4)
    np.testing.assert_allclose(got[1], ref[1], rtol=1e-5)


def test_schlick_is_exported_as_the_index_of_its_f0():
    """Schlick's F0 becomes the real index with that normal reflectance: Mitsuba's value equals gonio's at
    normal incidence, and the note gives the largest difference over angles."""
    mi.set_variant("scalar_rgb")
    m = load_material(_mat(ndf="ggx", alpha=0.3, fresnel="schlick", f0=[0.9, 0.6, 0.04], masking="separable"))
    d, notes = mitsuba_dict(m)
    eta = schlick_eta([0.9, 0.6, 0.04])
    np.testing.assert_allclose(((eta - 1) / (eta + 1)) ** 2, [0.9, 0.6, 0.04], rtol=1e-12)
    assert d["eta"]["value"] == pytest.approx(eta.tolist()) and any("Schlick" in n for n in notes)
    wi = wo = np.array([[0.0, 0.0, 1.0]])
    np.testing.assert_allclose(_eval(mi.load_dict(d), wi, wo), m.eval(wi, wo), rtol=1e-5)


@pytest.mark.parametrize("doc, why", [
    (_mat(ndf="ggx", alpha=0.2, diffuse=[0.1, 0.1, 0.1], **GOLD), "no sum of BSDFs"),
    (_mat(ndf="ggx", alpha=0.2, fresnel="dielectric", eta=[1.5, 1.52, 1.55]), "one index"),
    (_mat(ndf="ggx", alpha_x=0.2, alpha_y=0.1, fresnel="dielectric", eta=1.5), "isotropic"),
])
def test_a_material_mitsuba_has_no_equivalent_for_is_refused(tmp_path, capsys, doc, why):
    """One line naming why, exit 2, nothing written."""
    src = tmp_path / "m.toml"
    src.write_text("[material]\n" + "".join(f"{k} = {v!r}\n".replace("'", '"') for k, v in doc["material"].items()))
    out = tmp_path / "m.xml"
    assert main(["export", str(src), "--format", "mitsuba", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and why in err[0] and not out.exists()


# ------------------------------------------------------------------------------------------ RGL .bsdf
def _nodes(fields, t):
    """The directions of θi node t's warped-grid nodes: (wi, wo, above the horizon)."""
    ti = float(fields["theta_i"][t])
    wi = np.array([math.sin(ti), 0.0, math.cos(ti)])
    n = fields["luminance"].shape[-1]
    g = np.linspace(0.0, 1.0, n)
    U, V = np.meshgrid(g, g)
    um, vm = rgl._warp(fields["vndf"][0, t], U.ravel(), V.ravel())
    m = rgl._sph(rgl._u2theta(um), 2.0 * math.pi * vm - math.pi)
    wo = 2.0 * (m @ wi)[:, None] * m - wi
    return np.broadcast_to(wi, wo.shape), wo, wo[:, 2] > 0.02


@pytest.mark.parametrize("material, between", [("gold-ggx", 1e-2), ("plastic-beckmann", 2e-2),
                                               ("white-lambert", 1e-2)])
def test_an_rgl_bsdf_export_evaluates_to_its_source_in_mitsuba(tmp_path, material, between):
    """Written from a material and loaded by Mitsuba's measured plugin (RGB variant): at the file's own nodes
    (θi nodes × the warped grid) Mitsuba returns f cos θo to 3e-4; between them, on random pairs below 80°, the
    weighted L1 error is under ``between`` (measured at 16 × 32²: gold 3.3e-3, plastic 7.3e-3, Lambert 7e-3).
    A transposed grid, a missing 4σ/D factor, a warp that is not the reader's, or σ at the wrong node fails."""
    mi.set_variant("scalar_rgb")
    m = load_material(material)
    fields = rgl.build_bsdf(m.eval, material, n_theta_i=16, n=32, rgb=True)
    path = tmp_path / "m.bsdf"
    rgl.write_tensor_file(path, fields)
    b = mi.load_dict({"type": "measured", "filename": str(path)})
    for t in (1, 7, 12):
        wi, wo, up = _nodes(fields, t)
        ref = m.eval(wi[up], wo[up]) * wo[up, 2:3]
        got = _eval(b, wi[up], wo[up])
        big = ref > 1e-3 * ref.max()
        np.testing.assert_allclose(got[big], ref[big], rtol=3e-4)  # float32: the stored values and the warp
    rng = np.random.default_rng(2)
    wi, wo = _dirs(rng, 300, 80.0), _dirs(rng, 300, 80.0)
    ref = m.eval(wi, wo) * wo[:, 2:3]
    got = _eval(b, wi, wo)
    assert np.abs(got - ref).sum() / ref.sum() < between


def test_a_spectral_rgl_bsdf_carries_each_channel_on_its_band(tmp_path):
    """The spectral file (the default, what pbrt-v4 and Mitsuba's spectral variants read): at a node, 650, 540
    and 450 nm give the R, G and B values (the bands' flat parts)."""
    mi.set_variant("scalar_spectral")
    m = load_material("gold-ggx")
    fields = rgl.build_bsdf(m.eval, "gold", n_theta_i=8, n=16)
    assert fields["spectra"].shape == (1, 8, 6, 16, 16) and "rgb" not in fields
    path = tmp_path / "g.bsdf"
    rgl.write_tensor_file(path, fields)
    b = mi.load_dict({"type": "measured", "filename": str(path)})
    wi, wo, up = _nodes(fields, 4)
    wi, wo = wi[up][::7], wo[up][::7]
    ref = m.eval(wi, wo) * wo[:, 2:3]
    got = _eval(b, wi, wo, wavelengths=[650.0, 540.0, 450.0, 600.0])
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-7)


def test_a_table_exported_to_rgl_bsdf_is_its_lookup_and_holes_need_fill(tmp_path, capsys):
    """gonio export TABLE --format rgl-bsdf: a complete table's file evaluates in Mitsuba to the table's own
    trilinear lookup at the file's nodes; a table with holes is refused (exit 2, nothing written) unless --fill
    names how they were filled."""
    mi.set_variant("scalar_spectral")
    m = load_material("gold-ggx")
    t = BRDFTable.from_material(m, (45, 45, 90))
    src = tmp_path / "gold.npz"
    from gonio.physics.table import write_table

    write_table(t, src)
    out = tmp_path / "gold.bsdf"
    assert main(["export", str(src), "--format", "rgl-bsdf", "-o", str(out), "--grid", "8,24"]) == 0
    fields = rgl.read_tensor_file(out)
    b = mi.load_dict({"type": "measured", "filename": str(out)})
    wi, wo, up = _nodes(fields, 5)
    wi, wo = wi[up][::5], wo[up][::5]
    ref = t.lookup(wi, wo, "trilinear")[0] * wo[:, 2:3]
    got = _eval(b, wi, wo, wavelengths=[650.0, 540.0, 450.0, 600.0])
    big = ref > 1e-3 * ref.max()
    np.testing.assert_allclose(got[big], ref[big], rtol=1e-4)
    holed = BRDFTable((45, 45, 90))
    idx = np.nonzero(t.measured.all(axis=-1))
    keep = tuple(a[::2] for a in idx)
    holed.add(keep, t.mean[keep])
    write_table(holed, tmp_path / "holed.npz")
    capsys.readouterr()
    assert main(["export", str(tmp_path / "holed.npz"), "--format", "rgl-bsdf", "-o", str(tmp_path / "h.bsdf")]) == 2
    err = capsys.readouterr().err
    assert "--fill" in err and not (tmp_path / "h.bsdf").exists()
    assert main(["export", str(tmp_path / "holed.npz"), "-o", str(tmp_path / "h.bsdf"), "--fill", "nearest",
                 "--grid", "4,8"]) == 0
    assert (tmp_path / "h.bsdf").exists()


def test_a_file_that_is_not_a_tensor_file_is_named_so(tmp_path):
    p = tmp_path / "x.bsdf"
    p.write_bytes(b"not a tensor file at all")
    with pytest.raises(ValueError, match="not a tensor file"):
        rgl.read_tensor_file(p)
    fields = {"a": np.arange(5, dtype=np.float32), "b": np.frombuffer(b"hi", dtype=np.uint8)}
    rgl.write_tensor_file(p, fields)
    back = rgl.read_tensor_file(p)
    np.testing.assert_array_equal(back["a"], fields["a"])
    assert bytes(back["b"]) == b"hi"
    p.write_bytes(p.read_bytes()[:-3])
    with pytest.raises(ValueError, match="past the end"):
        rgl.read_tensor_file(p)
