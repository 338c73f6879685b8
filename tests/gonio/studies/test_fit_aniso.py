"""Anisotropic fit families (issue 31): αx, αy and the tangent angle from a 4D table, reported with αx ≥ αy and the
tangent in (−90°, 90°]; the material file round trip; an isotropic table refused."""

import math

import numpy as np
import pytest

from gonio.base.errors import InputError
from gonio.physics.brdf import load_material
from gonio.physics.table import BRDFTable
from gonio.physics.table.aniso import AnisoTable
from gonio.studies.fit import family_of, fit_table, material_doc, parse_model, truth_of

SHAPE = (8, 12, 6, 6)


def _brushed(ax, ay, tangent_deg, ndf="ggx"):
    return {"material": {"model": "microfacet", "ndf": ndf, "alpha_x": ax, "alpha_y": ay, "fresnel": "conductor",
                         "eta": [1.66, 0.96, 0.62], "k": [8.1, 6.7, 5.4], "tangent_deg": tangent_deg}}


@pytest.mark.parametrize("ndf", ["ggx", "beckmann"])
def test_an_analytic_4d_table_fits_back_to_its_turned_material(ndf):
    """The table holds the model at its bins' centres, as the fit takes it: every parameter back to 1e-6. Fails
    with the tangent turned the wrong way (the model at −17° is another one), or the bins' φh dropped."""
    doc = _brushed(0.35, 0.08, 17.0, ndf)
    t = AnisoTable.from_material(load_material(doc), SHAPE)
    r = fit_table(t, parse_model(f"aniso-{ndf}-conductor"), "log")
    got = dict(zip(r.names, r.x))
    truth = truth_of(doc, r.names)
    for k, v in truth.items():
        assert got[k] == pytest.approx(v, rel=1e-6, abs=1e-6), k
    assert r.metrics["log_rms"] < 1e-9


def test_the_same_model_is_reported_one_way():
    """(αx, αy, τ) is the model (αy, αx, τ + 90°) and τ + 180°: a material written the other way round fits to
    αx ≥ αy, τ in (−90°, 90°]. Fails without the swap (αx 0.08) or the wrap (τ 197°)."""
    t = AnisoTable.from_material(load_material(_brushed(0.08, 0.35, -73.0)), SHAPE)
    r = fit_table(t, parse_model("aniso-ggx-conductor"), "log")
    got = dict(zip(r.names, r.x))
    assert got["alpha_x"] == pytest.approx(0.35, rel=1e-6) and got["alpha_y"] == pytest.approx(0.08, rel=1e-6)
    assert got["tangent"] == pytest.approx(17.0, abs=1e-5)
    doc = material_doc(r, "fitted")
    assert doc["material"]["tangent_deg"] == pytest.approx(17.0, abs=1e-5)
    assert family_of(doc) == parse_model("aniso-ggx-conductor")
    back = load_material(doc)
    wi, wo = np.array([[0.3, 0.2, math.sqrt(0.87)]]), np.array([[-0.25, -0.1, math.sqrt(1 - 0.0725)]])
    np.testing.assert_allclose(back.eval(wi, wo), load_material(_brushed(0.08, 0.35, -73.0)).eval(wi, wo),
                               rtol=1e-5)


def test_an_isotropic_table_is_refused_by_an_anisotropic_family():
    with pytest.raises(InputError, match="needs an anisotropic table"):
        fit_table(BRDFTable((6, 6, 8)), parse_model("aniso-ggx-conductor"))
    with pytest.raises(InputError, match="one lobe"):
        parse_model("aniso-ggx-conductor", lobes=2)


def test_tangent_deg_turns_the_wide_axis_counter_clockwise():
    """tangent_deg = 30: the lobe is wide (αx 0.35) along azimuth 30° and narrow along −30° (the same tilt of the
    half vector, seen at the mirror pair wi = wo = h). Fails with the turn's sign flipped (wide along −30°) — which
    the fits above cannot see, as their tables are made with the same model."""
    m = load_material(_brushed(0.35, 0.08, 30.0))

    def at(azimuth_deg, tilt_deg=12.0):
        t, p = math.radians(tilt_deg), math.radians(azimuth_deg)
        h = np.array([[math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)]])
        return float(m.eval(h, h)[0, 1])

    assert at(30.0) > 20 * at(-30.0)
    assert at(30.0) == pytest.approx(at(210.0), rel=1e-12)  # period 180°


@pytest.mark.parametrize("given, want", [((0.1, 0.3, 160.0), (0.3, 0.1, 70.0)),
                                         ((0.3, 0.1, -90.0), (0.3, 0.1, 90.0)),
                                         ((0.3, 0.1, 170.0), (0.3, 0.1, -10.0)),
                                         ((0.1, 0.3, -175.0), (0.3, 0.1, -85.0))])
def test_one_way_swaps_the_widths_and_wraps_the_tangent(given, want):
    """Each reported triple is the same model as the one found (checked by evaluating both), in the one form.
    Fails without the swap, the wrap, or with a swap that does not turn the tangent by 90°."""
    from gonio.studies.fit import _Layout, _one_way, model_of

    fam = parse_model("aniso-ggx-conductor")
    lay = _Layout(fam, 3)
    x = lay.vector({"alpha_x": given[0], "alpha_y": given[1], "tangent": given[2], "eta": np.ones(3), "k": np.ones(3)})
    before = model_of(fam, lay.values(x))
    J = np.arange(2 * x.size, dtype=float).reshape(2, -1)
    Jx = J.copy()
    _one_way(x, J, lay)
    assert tuple(np.round(x[:3], 9)) == pytest.approx(want)
    wi = np.array([[0.3, 0.2, math.sqrt(0.87)], [0.0, 0.5, math.sqrt(0.75)]])
    wo = np.array([[-0.25, -0.1, math.sqrt(1 - 0.0725)], [0.4, -0.3, math.sqrt(0.75)]])
    np.testing.assert_allclose(model_of(fam, lay.values(x)).eval(wi, wo), before.eval(wi, wo), rtol=1e-12)
    swapped = given[0] < given[1]
    assert np.array_equal(J[:, 0], Jx[:, 1] if swapped else Jx[:, 0])
