"""An anisotropic material has no isotropic .bsdf (issue 31, its first part): the export is refused with the
size of what the file would get wrong, never written as an approximation; isotropic_gap measures it."""

import pytest

from gonio.cli.main import main
from gonio.physics.brdf import load_material
from gonio.physics.brdf.models import isotropic_gap


@pytest.mark.parametrize("name", ["gold-ggx", "plastic-beckmann", "white-lambert"])
def test_an_isotropic_material_is_its_own_isotropic_version(name):
    """Turning a pair about the normal changes nothing for an isotropic material: the gap is rounding. Stops a
    turn that moves ωi and ωo by different angles (it would change their relative azimuth)."""
    gap = isotropic_gap(load_material(name))
    assert gap["pairs"] == 5_000 and gap["median"] < 1e-12 and gap["p99"] < 1e-12


def test_brushed_aluminiums_gap_is_the_one_renderers_see():
    """The reference the code did not compute: issue 31's measurement of gonio's isotropic .bsdf of brushed
    aluminium in RGL's reader (powitacq) and Mitsuba's measured plugin, a median 61 % (p99 1,800 %) from the
    material over random pairs. The file adds its own interpolation error, so the gap of the material from its
    isotropic version is near that, not equal: 67 %. Stops a gap taken in the material's own frame only (0),
    or against the wrong turn (ωi kept where it is)."""
    gap = isotropic_gap(load_material("brushed-aluminium"))
    assert 0.5 < gap["median"] < 0.8 and 10 < gap["p99"] < 40
    again = isotropic_gap(load_material("brushed-aluminium"))
    assert again == gap  # seeded: the figure the refusal prints is the same each time


def test_an_anisotropic_material_is_refused_as_an_isotropic_bsdf(tmp_path, capsys):
    out = tmp_path / "ba.bsdf"
    assert main(["export", "brushed-aluminium", "--format", "rgl-bsdf", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "brushed-aluminium: is anisotropic (alpha_x 0.35, alpha_y 0.08)" in err
    assert "a median 67% (p99 2" in err
    assert "--format mitsuba or --format pbrt" in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_the_same_material_made_isotropic_is_written(tmp_path, capsys):
    """The refusal is anisotropy's, not the material's: brushed aluminium with αy = αx exports."""
    doc = tmp_path / "iso.toml"
    doc.write_text('[material]\nname = "iso"\nmodel = "microfacet"\nndf = "ggx"\nalpha_x = 0.35\nalpha_y = 0.35\n'
                   'fresnel = "conductor"\neta = [1.66, 0.96, 0.62]\nk = [8.1, 6.7, 5.4]\n')
    out = tmp_path / "iso.bsdf"
    assert main(["export", str(doc), "--format", "rgl-bsdf", "--grid", "4,8", "-o", str(out)]) == 0, \
        capsys.readouterr().err
    assert out.stat().st_size > 0


def test_what_a_renderer_export_leaves_out_is_sized_and_its_tangent_frame_stated(tmp_path, capsys):
    """Issue 31: brushed aluminium's Mitsuba and pbrt files carry both widths; the note states the frame their u
    axis must follow and the size of the Kulla–Conty lobe left out. The issue's measurement in Mitsuba: a median
    57 % from the material (and 1.7e-4 from it without the lobe), so the lobe's own gap is near that: fails where
    the gap compares the material with itself (0) or sizes the lobe against the wrong model."""
    from gonio.physics.brdf.models import eval_gap, single_scattering_gap

    f = load_material("gold-ggx").eval
    assert eval_gap(f, lambda wi, wo: 2.0 * f(wi, wo)) == {"median": 1.0, "p99": 1.0, "pairs": 5000}
    gap = single_scattering_gap(load_material("brushed-aluminium"))
    assert 0.45 < gap["median"] < 0.7
    for fmt, widths in (("mitsuba", ('name="alpha_u" value="0.35"', 'name="alpha_v" value="0.08"')),
                        ("pbrt", ('"float uroughness" [ 0.35 ]', '"float vroughness" [ 0.08 ]'))):
        out = tmp_path / ("ba.xml" if fmt == "mitsuba" else "ba.pbrt")
        assert main(["export", "brushed-aluminium", "--format", fmt, "-o", str(out)]) == 0
        notes = capsys.readouterr().out
        text = out.read_text()
        assert all(w in text for w in widths)
        assert "tangent frame:" in notes and "dp/du" in notes
        assert f"a median {gap['median']:.0%} (p99 {gap['p99']:.0%})" in notes
