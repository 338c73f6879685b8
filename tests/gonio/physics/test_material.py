"""Material files: every key, the bundled examples, and every kind of bad input."""

import numpy as np
import pytest

from gonio.base.errors import InputError
from gonio.physics.brdf import GGX, Beckmann, Lambert, Microfacet, bundled_materials, load_material, resolve_material
from gonio.physics.brdf.fresnel import fresnel_conductor, schlick_f0

GOLD = {
    "model": "microfacet", "ndf": "ggx", "alpha": 0.2, "fresnel": "conductor",
    "eta": [0.18, 0.42, 1.37], "k": [3.42, 2.35, 1.77], "diffuse": [0.0, 0.0, 0.0],
    "masking": "height-correlated", "multiple_scattering": False,
}


def mat(**kw):
    d = dict(GOLD)
    for k, v in kw.items():
        if v is None:
            d.pop(k, None)
        else:
            d[k] = v
    return {"material": d}


def test_the_issue_example_loads_from_a_file(tmp_path):
    p = tmp_path / "gold.toml"
    p.write_text(
        '[material]\nmodel = "microfacet"\nndf = "ggx"\nalpha = 0.2\nfresnel = "conductor"\n'
        'eta = [0.18, 0.42, 1.37]\nk = [3.42, 2.35, 1.77]\ndiffuse = [0.0, 0.0, 0.0]\n'
        'masking = "height-correlated"\nmultiple_scattering = false\n'
    )
    m = load_material(p)
    assert isinstance(m, Microfacet) and isinstance(m.distribution, GGX)
    assert m.distribution.alpha_x == m.distribution.alpha_y == 0.2 and m.correlated
    f = m.eval(np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, 1.0]]))
    assert f.shape == (1, 3)
    # at normal incidence: D(n) F(1) G2 / 4 with D(n) = 1/(π α²), G2 = 1
    expected = fresnel_conductor(1.0, np.array(GOLD["eta"]), np.array(GOLD["k"])) / (np.pi * 0.04 * 4)
    np.testing.assert_allclose(f[0], expected, rtol=1e-12)
    assert load_material(mat()).eval([0, 0, 1.0], [0, 0, 1.0]) == pytest.approx(f[0], rel=1e-15)


def test_every_option():
    m = load_material(mat(ndf="beckmann", alpha=None, alpha_x=0.3, alpha_y=0.1, masking="separable",
                          diffuse=0.25, multiple_scattering=True))
    assert isinstance(m.distribution, Beckmann) and (m.distribution.alpha_x, m.distribution.alpha_y) == (0.3, 0.1)
    assert not m.correlated and m.multiple_scattering and np.all(m.diffuse == 0.25)
    d = load_material(mat(fresnel="dielectric", eta=1.5, k=None))
    assert d.fresnel.kind == "dielectric" and np.all(d.fresnel.eta == 1.5)
    s = load_material(mat(fresnel="schlick", eta=None, k=None, f0=[0.9, 0.5, 0.2]))
    assert s.fresnel.kind == "schlick" and s.fresnel.f0.tolist() == [0.9, 0.5, 0.2]
    s2 = load_material(mat(fresnel="schlick"))  # F0 from eta and k
    np.testing.assert_allclose(s2.fresnel.f0, schlick_f0(np.array(GOLD["eta"]), np.array(GOLD["k"])))
    lam = load_material({"material": {"model": "lambert", "diffuse": [0.5, 0.4, 0.3], "name": "grey"}})
    assert isinstance(lam, Lambert)
    assert load_material(mat(ndf=None)).distribution.__class__ is GGX  # ndf defaults to ggx


def test_bundled_materials_load_and_resolve():
    names = bundled_materials()
    assert {"gold-ggx", "plastic-beckmann", "brushed-aluminium", "white-lambert"} <= set(names)
    for name in names:
        m = load_material(resolve_material(name))
        f = m.eval(np.array([0.3, 0.0, 0.954]), np.array([-0.3, 0.1, 0.949]))
        assert np.all(np.isfinite(f)) and np.all(f > 0)


@pytest.mark.parametrize(
    "doc, field, words",
    [
        (mat(roughness=0.2), "[material].roughness", "unknown key"),
        (mat(model="phong"), "[material].model", "unknown value 'phong'"),
        (mat(model=None), "[material].model", "missing"),
        (mat(ndf="blinn"), "[material].ndf", "expected one of: beckmann, ggx"),
        (mat(alpha=-0.1), "[material].alpha", "expected a number in"),
        (mat(alpha=0.0), "[material].alpha", "expected a number in"),
        (mat(alpha="0.2"), "[material].alpha", "expected a number"),
        (mat(alpha=True), "[material].alpha", "expected a number"),
        (mat(alpha=None), "[material].alpha", "missing"),
        (mat(alpha_x=0.2), "[material].alpha", "not both"),
        (mat(alpha=None, alpha_x=0.2), "[material].alpha_y", "missing"),
        (mat(fresnel="metal"), "[material].fresnel", "unknown value"),
        (mat(eta=[0.18, 0.42]), "[material].eta", "three"),
        (mat(eta=[0.18, -0.42, 1.0]), "[material].eta", "expected"),
        (mat(k=None), "[material].k", "missing"),
        (mat(fresnel="dielectric"), "[material].k", "not used"),
        (mat(fresnel="schlick", f0=0.5), "[material].eta", "not both"),
        (mat(fresnel="schlick", eta=None, k=None), "[material].f0", "missing"),
        (mat(diffuse=[0.5, 1.5, 0.0]), "[material].diffuse", "[0, 1]"),
        (mat(masking="smith"), "[material].masking", "height-correlated"),
        (mat(multiple_scattering="yes"), "[material].multiple_scattering", "true or false"),
        ({"material": {"model": "lambert", "diffuse": 0.5, "alpha": 0.1}}, "[material].alpha", "for model 'lambert'"),
        ({"materials": {}}, None, "unknown table"),
        ({}, "[material]", "missing"),
    ],
)
def test_bad_input_names_the_field(doc, field, words):
    with pytest.raises(InputError) as e:
        load_material(doc)
    assert e.value.field == field
    assert words in str(e.value)
    assert str(e.value).startswith("<mapping>: ")


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_material(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[material\nmodel = 1")
    with pytest.raises(InputError, match=r"bad\.toml: not valid TOML"):
        load_material(bad)
    with pytest.raises(InputError, match="is a directory"):
        load_material(tmp_path)
    with pytest.raises(InputError, match="bundled materials: .*gold-ggx"):
        resolve_material("no-such-material")
