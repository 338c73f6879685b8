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


def _fresnel_unpolarised(cos_i, eta):
    """Fresnel's equations for a real index (Hecht, Optics, 5th ed., eqs. 4.34 and 4.40), written out here so
    the reference is not gonio's own: the mean of r_s² and r_p² from ε cos θi = n cos θt, sin θt = sin θi / η."""
    sin_t = np.sqrt(1.0 - cos_i**2) / eta
    cos_t = np.sqrt(1.0 - sin_t**2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs**2 + rp**2)


def test_schlick_s_export_reflects_as_the_exact_fresnel_of_its_index_at_every_angle():
    """In the specular plane (θi = θo, h the normal, θd = θi) Mitsuba's value over gonio's is F_exact / F_Schlick
    at θi: the exact Fresnel of η = (1 + √F0)/(1 − √F0) (F0 = 0.04 is glass, η = 1.5; its 60° value 0.0892 from
    Rs 0.1766, Rp 0.0018) over Schlick's. An index inverted to 1/η (a ray leaving glass) reflects totally past
    its critical angle, 41.8°, and fails at 60°; normal incidence alone cannot tell η from 1/η."""
    mi.set_variant("scalar_rgb")
    f0 = np.array([0.9, 0.6, 0.04])
    m = load_material(_mat(ndf="ggx", alpha=0.3, fresnel="schlick", f0=f0.tolist(), masking="separable"))
    d, _ = mitsuba_dict(m)
    eta = (1.0 + np.sqrt(f0)) / (1.0 - np.sqrt(f0))
    assert eta[2] == pytest.approx(1.5)
    assert _fresnel_unpolarised(np.array(0.5), 1.5) == pytest.approx(0.5 * (0.17664 + 0.00177), rel=1e-3)
    t = np.radians([0.0, 20.0, 40.0, 45.0, 60.0, 70.0, 80.0])
    wi = np.stack([np.sin(t), 0 * t, np.cos(t)], axis=-1)
    wo = wi * [-1.0, 1.0, 1.0]
    mu = np.cos(t)[:, None]
    ratio = _eval(mi.load_dict(d), wi, wo) / (m.eval(wi, wo) * wo[:, 2:3])
    schlick = f0 + (1.0 - f0) * (1.0 - mu) ** 5
    np.testing.assert_allclose(ratio, _fresnel_unpolarised(mu, eta) / schlick, rtol=1e-4)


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
    um, vm = rgl.warp(fields["vndf"][0, t], U.ravel(), V.ravel())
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


# ------------------------------------------------------------------------------------------ gonio render
def _disc_mean(img, r_max=0.9):
    n = img.shape[0]
    y, x = np.mgrid[1:-1:n * 1j, -1:1:n * 1j]
    inside = x * x + y * y < r_max**2
    return img[inside].mean(axis=0), x[inside], y[inside]


def test_mitsuba_renders_a_lambertian_sphere_as_the_radiometry_says():
    """A Lambertian sphere (ρ) under the uniform environment L and the point light: the mean radiance over the
    disc is ρ L (the environment, all of it visible to a convex surface) plus ρ/π times the mean of I cos/d²
    over the pixels (the light). Both the plugin and a sampled .bsdf render agree with it to 1 % (Monte Carlo
    at 64 spp). The light's intensity off by its distance squared, or the environment's radiance off, fails."""
    from gonio.studies.fitplots import SPHERE_LIGHT
    from gonio.studies.render import ENV_RADIANCE, LIGHT_DISTANCE, measured_plugin, render_mitsuba

    rho = np.array([0.6, 0.4, 0.2])
    m = load_material({"material": {"model": "lambert", "diffuse": rho.tolist()}})
    ell = np.asarray(SPHERE_LIGHT) / np.linalg.norm(SPHERE_LIGHT)
    plugin, _ = mitsuba_dict(m)
    got, x, y = _disc_mean(render_mitsuba(plugin, size=96, spp=64))
    nrm = np.stack([x, y, np.sqrt(1 - x * x - y * y)], axis=-1)
    to_light = ell * LIGHT_DISTANCE - nrm
    d2 = np.sum(to_light**2, axis=-1)
    cos = np.maximum(np.sum(nrm * to_light, axis=-1) / np.sqrt(d2), 0.0)
    want = rho * ENV_RADIANCE + rho / math.pi * np.mean(LIGHT_DISTANCE**2 * cos / d2)
    np.testing.assert_allclose(got, want, rtol=0.01)
    sampled, keep = measured_plugin(m.eval, "lambert", grid=(8, 16))
    got2, _, _ = _disc_mean(render_mitsuba(sampled, size=96, spp=64))
    keep.cleanup()
    np.testing.assert_allclose(got2, want, rtol=0.01)


def test_gonio_render_writes_the_picture_and_refuses_what_it_cannot_render(tmp_path, capsys):
    """A bundled material renders with Mitsuba (the notes printed) and with the preview; a material Mitsuba
    has no plugin for is refused with the advice to sample it; a table with holes wants --fill."""
    assert main(["render", "gold-ggx", "-o", str(tmp_path / "g.png"), "--size", "32", "--spp", "4"]) == 0
    assert "masking" in capsys.readouterr().out and (tmp_path / "g.png").stat().st_size > 0
    assert main(["render", "gold-ggx", "-o", str(tmp_path / "p.png"), "--renderer", "preview", "--size", "32"]) == 0
    src = tmp_path / "m.toml"
    src.write_text('[material]\nmodel = "microfacet"\nalpha = 0.2\nfresnel = "conductor"\neta = 0.2\nk = 3.0\n'
                   'diffuse = 0.1\n')
    capsys.readouterr()
    assert main(["render", str(src), "-o", str(tmp_path / "m.png"), "--size", "16", "--spp", "1"]) == 2
    assert "--sampled" in capsys.readouterr().err and not (tmp_path / "m.png").exists()
    assert main(["render", str(src), "-o", str(tmp_path / "m.png"), "--size", "16", "--spp", "1", "--sampled"]) == 0
    holed = BRDFTable((10, 10, 20))
    holed.add(([1], [1], [1]), [[0.1, 0.1, 0.1]])
    from gonio.physics.table import write_table

    write_table(holed, tmp_path / "h.npz")
    capsys.readouterr()
    assert main(["render", str(tmp_path / "h.npz"), "-o", str(tmp_path / "h.png"), "--size", "16"]) == 2
    assert "--fill" in capsys.readouterr().err and not (tmp_path / "h.png").exists()


# ------------------------------------------------------------------------------------------ reading .bsdf
@pytest.mark.parametrize("rgb", [True, False], ids=["rgb", "spectral"])
def test_gonio_reads_a_bsdf_as_mitsuba_evaluates_it(tmp_path, rgb):
    """gonio's reader of .bsdf files (its own port of measured.cpp's eval: the inverse warp of the θi-blended
    VNDF, the bilinear spectra, D/4σ) gives Mitsuba's eval on random pairs to float32 precision (1e-4), for
    the plastic, whose sharp lobe and diffuse part exercise every cell; a spectral file's R, G and B are its
    bands' means. A blend of the θi slices in the wrong order, the CDF's previous entry off by one, or the
    azimuth not taken relative to φi fails."""
    mi.set_variant("scalar_rgb" if rgb else "scalar_spectral")
    m = load_material("plastic-beckmann")
    path = tmp_path / "p.bsdf"
    rgl.write_bsdf(path, m.eval, "plastic", n_theta_i=12, n=24, rgb=rgb)
    ours = rgl.BsdfFile(rgl.read_tensor_file(path))
    rng = np.random.default_rng(4)
    wi, wo = _dirs(rng, 300, 88.0), _dirs(rng, 300, 88.0)
    near = _dirs(rng, 100, 1.5)  # half vectors within 1.5° of the normal: the warp's first columns
    wi = np.concatenate([wi, _dirs(rng, 100, 80.0)])
    wo = np.concatenate([wo, 2.0 * np.sum(wi[300:] * near, axis=-1)[:, None] * near - wi[300:]])
    keep = wo[:, 2] > 0.02
    wi, wo = wi[keep], wo[keep]
    got = _eval(mi.load_dict({"type": "measured", "filename": str(path)}), wi, wo,
                None if rgb else [650.0, 540.0, 450.0, 600.0])
    mine = ours.eval(wi, wo) * wo[:, 2:3]
    big = got > 1e-3 * got.max()
    np.testing.assert_allclose(mine[big], got[big], rtol=1e-4)


def test_an_exported_bsdf_read_back_compares_with_its_source(tmp_path, capsys):
    """gonio table info and gonio compare read a .bsdf: the gold table exported (16 × 32²) and read back at
    MERL's bins agrees with the table it came from to a median 0.1 % (log error 0.007; bins with a direction
    beyond 89° are left out, where f cos θo over cos θo is the interpolation's error magnified). Writing a
    .bsdf through the table writer, or reading a file that is not one, is refused in one line."""
    m = load_material("gold-ggx")
    src = tmp_path / "gold.npz"
    from gonio.physics.table import write_table

    write_table(BRDFTable.from_material(m), src)
    out = tmp_path / "gold.bsdf"
    assert main(["export", str(src), "--format", "rgl-bsdf", "-o", str(out)]) == 0
    capsys.readouterr()
    assert main(["table", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "RGL .bsdf" in text and "vndf 1×16×32×32" in text and "description: gonio" in text
    assert main(["compare", str(src), "--reference", str(out)]) == 0
    text = capsys.readouterr().out
    med = float(text.split("relative error: median ")[1].split(" %")[0])
    log = float(text.split("log error (Löw 2012): ")[1].split()[0])
    assert med < 0.3 and log < 0.01, text
    assert main(["table", "convert", str(src), str(tmp_path / "x.bsdf")]) == 2
    assert "gonio export" in capsys.readouterr().err
    bad = tmp_path / "bad.bsdf"
    bad.write_bytes(b"tensor_file\0\x01\x00\x05\x00\x00\x00")
    assert main(["table", "info", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.bsdf" in err[0]


# ------------------------------------------------------------------------------------------ pbrt-v4
#: the parameters pbrt-v4's material constructors read (src/pbrt/materials.cpp), by material type and value type
PBRT_PARAMS = {
    "conductor": {"eta": "rgb", "k": "rgb", "uroughness": "float", "vroughness": "float", "remaproughness": "bool"},
    "coateddiffuse": {"reflectance": "rgb", "uroughness": "float", "vroughness": "float", "eta": "float",
                      "albedo": "rgb", "remaproughness": "bool"},
    "diffuse": {"reflectance": "rgb"},
    "mix": {"materials": "string", "amount": "float"},
}


def _pbrt_parse(text):
    """pbrt-v4's directive syntax, as far as MakeNamedMaterial goes: {name: {param: (type, values)}}."""
    import shlex

    toks = shlex.split("\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#")),
                       posix=True)
    out, cur, i = {}, None, 0
    while i < len(toks):
        t = toks[i]
        if t == "MakeNamedMaterial":
            cur = out.setdefault(toks[i + 1], {})
            i += 2
            continue
        ptype, pname = t.split()
        i += 1
        if toks[i] == "[":
            j = toks.index("]", i)
            vals, i = toks[i + 1 : j], j + 1
        else:
            vals, i = [toks[i]], i + 1
        cur[pname] = (ptype, vals)
    return out


@pytest.mark.parametrize("doc, kind", [
    (_mat(ndf="ggx", alpha_x=0.3, alpha_y=0.1, **GOLD), "conductor"),
    (_mat(ndf="ggx", alpha=0.2, second_alpha=0.05, second_weight=0.3, **GOLD), "mix"),
    (_mat(ndf="ggx", alpha=0.1, fresnel="dielectric", eta=1.5, diffuse=[0.6, 0.08, 0.05]), "coateddiffuse"),
    ({"material": {"model": "lambert", "diffuse": [0.6, 0.5, 0.2]}}, "diffuse"),
])
def test_a_pbrt_export_names_pbrt_v4_s_parameters_with_the_material_s_values(tmp_path, doc, kind):
    """Not loaded by pbrt (none is installable here): every directive uses a parameter pbrt-v4's constructor
    reads, with its type; α is given as it is (remaproughness false; pbrt's default would remap it); the mix's
    amount is the second lobe's weight (pbrt picks materials[1] with probability amount) and names materials
    defined before it."""
    from gonio.physics.brdf.pbrt import pbrt_material

    m = load_material(doc)
    text, _ = pbrt_material(m, "m")
    mats = _pbrt_parse(text)
    assert list(mats)[-1] == "m" and mats["m"]["type"] == ("string", [kind])
    for name, params in mats.items():
        t = params["type"][1][0]
        for p, (ptype, vals) in params.items():
            if p != "type":
                assert PBRT_PARAMS[t][p] == ptype, (name, p)
        if t in ("conductor", "coateddiffuse"):
            assert params["remaproughness"] == ("bool", ["false"])
    top = mats["m"]
    if kind == "mix":
        a, b = top["materials"][1]
        assert list(mats).index(a) < list(mats).index("m") and float(top["amount"][1][0]) == 0.3
        assert float(mats[a]["uroughness"][1][0]) == 0.2 and float(mats[b]["uroughness"][1][0]) == 0.05
    elif kind == "conductor":
        assert [float(x) for x in top["uroughness"][1] + top["vroughness"][1]] == [0.3, 0.1]
        assert [float(x) for x in top["eta"][1]] == GOLD["eta"] and [float(x) for x in top["k"][1]] == GOLD["k"]
    elif kind == "coateddiffuse":
        assert float(top["eta"][1][0]) == 1.5 and [float(x) for x in top["reflectance"][1]] == [0.6, 0.08, 0.05]
    else:
        assert [float(x) for x in top["reflectance"][1]] == [0.6, 0.5, 0.2]


def test_a_material_pbrt_has_no_equivalent_for_is_refused(tmp_path, capsys):
    """Beckmann (pbrt-v4 has Trowbridge–Reitz only): one line, exit 2, nothing written."""
    out = tmp_path / "p.pbrt"
    assert main(["export", "plastic-beckmann", "--format", "pbrt", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Trowbridge" in err[0] and not out.exists()
    assert main(["export", "gold-ggx", "--format", "pbrt", "-o", str(out)]) == 0 and out.exists()


@pytest.mark.parametrize("change, says", [
    (lambda f: f.update(jacobian=np.zeros(0, np.uint8)), "'jacobian'"),
    (lambda f: f.update(theta_i=np.zeros(0, np.float32)), "'theta_i'"),
    (lambda f: f.update(vndf=f["vndf"][0]), "'vndf'"),
    (lambda f: f.update(rgb=f["rgb"][:, :2]), "do not share"),
    (lambda f: f.update(vndf=np.zeros_like(f["vndf"])), "zero everywhere"),
    (lambda f: f.update(sigma=np.zeros_like(f["sigma"])), "sigma"),
    (lambda f: f.update(ndf=f["ndf"][:, :1]), "under 2 wide"),
    (lambda f: f["rgb"].__setitem__((0, 0, 0, 0, 0), np.nan), "non-finite"),
], ids=["empty-jacobian", "no-theta", "3d-vndf", "rgb-shape", "zero-vndf", "zero-sigma", "narrow-ndf", "nan"])
def test_a_malformed_bsdf_is_refused_in_one_line(tmp_path, capsys, change, says):
    """A valid export with one field broken: gonio table info names the field, exit 2 (no traceback, no NaN)."""
    m = load_material({"material": {"model": "lambert", "diffuse": 0.5}})
    fields = {k: np.array(v) for k, v in rgl.build_bsdf(m.eval, "l", n_theta_i=4, n=8, rgb=True).items()}
    change(fields)
    p = tmp_path / "m.bsdf"
    rgl.write_tensor_file(p, fields)
    assert main(["table", "info", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err


def test_a_bsdf_read_at_the_horizon_stays_bounded(tmp_path):
    """f is the file's f cos θo over cos θo, which the file does not bring to 0 at the horizon: the division
    stops at cos 89°, so a direction at the horizon gives a finite value no larger than the file's f cos θo
    over cos 89° (without the guard, 1e297 at cos θo = 1e-300)."""
    m = load_material({"material": {"model": "lambert", "diffuse": 0.2}})
    path = tmp_path / "l.bsdf"
    rgl.write_bsdf(path, m.eval, "l", n_theta_i=8, n=16, rgb=True)
    f = rgl.BsdfFile(rgl.read_tensor_file(path))
    t = math.radians(60)
    wi = np.array([[math.sin(t), 0, math.cos(t)]] * 2)
    wo = np.array([[-1.0, 0.0, 1e-300], [-math.sqrt(1 - 1e-6), 0.0, 1e-3]])
    v = f.eval(wi, wo)
    assert np.all(np.isfinite(v)) and np.all(v < 0.2 / math.pi * 60)


def test_a_grid_too_large_to_build_is_refused_before_any_work(tmp_path, capsys):
    assert main(["export", "gold-ggx", "--format", "rgl-bsdf", "--grid", "256,512", "-o", str(tmp_path / "b.bsdf")]) == 2
    assert "MB" in capsys.readouterr().err and not (tmp_path / "b.bsdf").exists()


def test_fill_layer_takes_the_table_s_own_filled_layer(tmp_path, capsys):
    """--fill layer: refused (one line, the command that writes a layer named) on a table without one; a table
    written with its nearest-filled layer exports, and evaluates to the Lambertian's ρ/π (two thirds of its
    bins are the layer's)."""
    t = BRDFTable.from_material(load_material("white-lambert"), (10, 10, 20))
    holed = BRDFTable((10, 10, 20))
    idx = np.nonzero(t.measured.all(axis=-1))
    keep = tuple(a[::3] for a in idx)
    holed.add(keep, t.mean[keep])
    from gonio.physics.table import write_table

    write_table(holed, tmp_path / "h.npz")
    out = tmp_path / "h.bsdf"
    assert main(["export", str(tmp_path / "h.npz"), "--format", "rgl-bsdf", "--fill", "layer", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--fill nearest" in err[0] and not out.exists()
    assert main(["export", str(tmp_path / "h.npz"), "-o", str(tmp_path / "f.npz"), "--fill", "nearest"]) == 0
    assert main(["export", str(tmp_path / "f.npz"), "--format", "rgl-bsdf", "--fill", "layer", "--grid", "4,8",
                 "-o", str(out)]) == 0
    f = rgl.BsdfFile(rgl.read_tensor_file(out))
    wi = wo = np.array([[0.0, 0.0, 1.0]])
    np.testing.assert_allclose(f.eval(wi, wo), 0.98 / math.pi * np.ones((1, 3)), rtol=1e-3)  # white-lambert
