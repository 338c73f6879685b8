"""The trade-off study: outputs, the Pareto front, the fitted slope."""

import csv

import numpy as np
import pytest

from gonio.acquisition.planner import PlanOptions
from gonio.base.errors import InputError
from gonio.rigs.rigfile import load_rig
from gonio.studies import tradeoff as tr
from tests.helpers import SPHERE_256


def test_pareto_front():
    t = [10, 20, 30, 40, 25]
    e = [5.0, 3.0, 3.5, 1.0, 2.0]
    assert tr.pareto(t, e).tolist() == [True, True, False, True, True]


def test_slope_of_a_power_law():
    x = np.array([10.0, 20.0, 40.0, 80.0])
    assert tr._slope(x, 3.0 * x**-0.5) == pytest.approx(-0.5)
    assert np.isnan(tr._slope([5.0, 5.0], [1.0, 2.0]))


def test_settings_cover_six_levels_per_scheme_and_the_exposure_sweeps():
    for sphere in (True, False):
        for quick in (True, False):
            s = tr.settings_for(sphere, quick, "gold-ggx")
            vndf = [o for _, o in s if o.scheme == "vndf-warped"]
            # the material's NDF, the generic prior for the brackets (as every other setting)
            assert vndf and all(o.ndf is not None and o.prior is None for o in vndf)
            for scheme in ("merl-grid", "uniform", "specular-dense"):
                levels = [o for label, o in s if o.scheme == scheme and o.repeats == 1 and o.snr == 20.0]
                assert len(levels) >= 6
            # vndf-warped: at least four levels, no two of the same grid
            assert len(vndf) >= 4 and len({tr.vndf_shape(o.samples) for o in vndf}) == len(vndf)
            assert {o.repeats for _, o in s} == {1, 2, 3} and {o.snr for _, o in s} == {10.0, 20.0, 40.0}
            fly = [o for _, o in s if o.fly]
            assert len(fly) >= 2 and len({o.max_blur for o in fly}) == len(fly)


@pytest.mark.slow
@pytest.mark.timeout(300)  # the sweep, then an adaptive acquisition within its longest plan's rig time
def test_a_small_sweep_writes_csv_markdown_and_plots(tmp_path, monkeypatch):
    small = [("stride 1,30,1", PlanOptions("merl-grid", stride=(1, 30, 1))),
             ("stride 1,15,1", PlanOptions("merl-grid", stride=(1, 15, 1))),
             ("samples 4", PlanOptions("uniform", samples=4)),
             ("fly, blur 4 deg", PlanOptions("merl-grid", stride=(1, 30, 1), fly=True, max_blur=4.0))]
    monkeypatch.setattr(tr, "settings_for", lambda sphere, quick, material=None: small)
    from gonio.studies.adaptiverun import AdaptiveOptions

    # the adaptive rows on the study's own family and a short budget (the family chosen on the pilot and the
    # sweep's longest plan's rig time are the command's defaults; they cost this test a minute more)
    rows = tr.run_tradeoff(load_rig(SPHERE_256), "plastic-beckmann", tmp_path / "t", quick=True, progress=False,
                           adaptive=AdaptiveOptions(0.0, budget_s=35.0, model="beckmann-dielectric+diffuse"))
    assert len(rows) >= 5
    with open(tmp_path / "t" / "tradeoff.csv") as f:
        got = list(csv.DictReader(f))
    assert [r["settings"] for r in got[:4]] == ["stride 1,30,1", "stride 1,15,1", "samples 4", "fly, blur 4 deg"]
    # then an adaptive acquisition's rounds, within the longest plan's rig time: cumulative, each with the error
    # it predicted inside the band it stated, the last no worse than the first
    ad = rows[4:]
    assert all(r["scheme"] == "adaptive" for r in ad) and ad[0]["settings"].startswith("round 0")
    assert all(a["rig_time_s"] < b["rig_time_s"] and a["frames"] < b["frames"] for a, b in zip(ad, ad[1:]))
    assert len(ad) >= 2 and ad[-1]["rig_time_s"] <= 35.0 * 1.2
    assert all(r["band_low"] <= r["predicted_log_rms"] <= r["band_high"] for r in ad)
    assert ad[-1]["filled_log_rms"] <= ad[0]["filled_log_rms"]
    # the fly row: its own series, and its sweeps cover every θd slice between the targets' (the engine's rig
    # clock agreeing with the plan's estimate is checked with the others below)
    assert rows[3]["scheme"] == "merl-grid fly" and rows[3]["coverage"] > rows[1]["coverage"]
    assert set(tr.COLUMNS) == set(got[0])
    for r in rows:
        parts = r["moving_s"] + r["settling_s"] + r["exposing_s"] + r["readout_s"]
        assert parts == pytest.approx(r["rig_time_s"], rel=0.02)
        assert 0 < r["coverage"] < 1 and r["filled_log_rms"] > 0 and r["simulation_s"] > 0 and r["reduction_s"] > 0
    # denser: more rig time, more coverage, a better filled table
    assert rows[1]["rig_time_s"] > rows[0]["rig_time_s"] and rows[1]["coverage"] > rows[0]["coverage"]
    assert rows[1]["filled_log_rms"] < rows[0]["filled_log_rms"]
    assert rows[0]["slope_log_error_vs_log_rig_time"] < 0
    for name in ("tradeoff.md", "error_vs_rig_time.png", "coverage_vs_rig_time.png"):
        assert (tmp_path / "t" / name).is_file()
    assert not (tmp_path / "t" / "runs" / "00" / "frames").exists()  # frames deleted once reduced


def test_bad_input(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        tr.run_tradeoff(load_rig(SPHERE_256), "plastic-beckmann", tmp_path / "x", quick=True, progress=False)
    with pytest.raises(InputError, match="bundled materials"):
        tr.run_tradeoff(load_rig(SPHERE_256), "unobtainium", tmp_path / "y", quick=True, progress=False)
