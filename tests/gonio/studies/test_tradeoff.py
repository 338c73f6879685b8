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


SMALL = [("stride 1,30,1", PlanOptions("merl-grid", stride=(1, 30, 1))),
         ("stride 1,15,1", PlanOptions("merl-grid", stride=(1, 15, 1))),
         ("samples 4", PlanOptions("uniform", samples=4)),
         ("fly, blur 4 deg", PlanOptions("merl-grid", stride=(1, 30, 1), fly=True, max_blur=4.0))]


@pytest.mark.slow
def test_a_small_sweep_writes_csv_markdown_and_plots(tmp_path, monkeypatch):
    """Four settings on the 256² sphere; the adaptive acquisition that follows them is the next test's (here a
    stand-in that records the budget it is given and returns one row, so that its rows are seen written)."""
    monkeypatch.setattr(tr, "settings_for", lambda sphere, quick, material=None: SMALL)
    given = []

    def adaptive_rows(rig, out, scene, ref, truth, budget_s, keep_runs, first_id, opt=None):
        given.append((budget_s, first_id, opt))
        return [{"id": f"{first_id:02d}", "scheme": "adaptive", "settings": "round 0 (x)", "poses": 3, "frames": 3,
                 "rig_time_s": 1.0, "moving_s": 0.25, "settling_s": 0.25, "exposing_s": 0.25, "readout_s": 0.25,
                 "simulation_s": 1.0, "reduction_s": 1.0, "coverage": 0.01, "coverage_green": 0.01,
                 "cosine_rms": 9.0, "log_rms": 9.0, "filled_cosine_rms": 9.0, "filled_log_rms": 9.0,
                 "predicted_log_rms": 0.1, "band_low": 0.05, "band_high": 0.2}]

    monkeypatch.setattr(tr, "_adaptive_rows", adaptive_rows)
    rows = tr.run_tradeoff(load_rig(SPHERE_256), "plastic-beckmann", tmp_path / "t", quick=True, progress=False)
    assert len(rows) == 5 and rows[4]["scheme"] == "adaptive"
    # the adaptive acquisition is given the longest plan's rig time for its budget, no settings of its own
    assert given == [(max(r["rig_time_s"] for r in rows[:4]), 4, None)]
    with open(tmp_path / "t" / "tradeoff.csv") as f:
        got = list(csv.DictReader(f))
    assert [r["settings"] for r in got] == ["stride 1,30,1", "stride 1,15,1", "samples 4", "fly, blur 4 deg",
                                           "round 0 (x)"]
    # the fly row: its own series, and its sweeps cover every θd slice between the targets'
    assert rows[3]["scheme"] == "merl-grid fly" and rows[3]["coverage"] > rows[1]["coverage"]
    assert set(tr.COLUMNS) == set(got[0])
    # the Pareto front over every row, the adaptive's too (its 1 s of rig time is the shortest: on the front)
    assert [r["pareto"] for r in rows] == tr.pareto([r["rig_time_s"] for r in rows],
                                                    [r["filled_log_rms"] for r in rows]).tolist()
    assert rows[4]["pareto"] is True and got[4]["pareto"] == "True"
    for r in rows[:4]:
        parts = r["moving_s"] + r["settling_s"] + r["exposing_s"] + r["readout_s"]
        assert parts == pytest.approx(r["rig_time_s"], rel=0.02)
        assert 0 < r["coverage"] < 1 and r["filled_log_rms"] > 0 and r["simulation_s"] > 0 and r["reduction_s"] > 0
    # denser: more rig time, more coverage, a better filled table
    assert rows[1]["rig_time_s"] > rows[0]["rig_time_s"] and rows[1]["coverage"] > rows[0]["coverage"]
    assert rows[1]["filled_log_rms"] < rows[0]["filled_log_rms"]
    assert rows[0]["slope_log_error_vs_log_rig_time"] < 0
    for name in ("tradeoff.md", "error_vs_rig_time.png", "coverage_vs_rig_time.png"):
        assert (tmp_path / "t" / name).is_file()
    assert "round 0 (x)" in (tmp_path / "t" / "tradeoff.md").read_text()
    assert not (tmp_path / "t" / "runs" / "00" / "frames").exists()  # frames deleted once reduced


@pytest.mark.slow
def test_the_adaptive_rows_are_its_rounds_cumulative_within_the_budget_and_the_band(tmp_path):
    """The study's adaptive acquisition (its own family, a budget of 25 s of rig time: the pilot and one round),
    as run_tradeoff runs it after the sweep: a row per round, cumulative, each with the error it predicted
    inside the band it stated, the last no worse than the first, the rig time split into its parts."""
    from gonio.calibration.white import measure_white_reference
    from gonio.physics.brdf import load_material
    from gonio.physics.brdf.material import read_material_file, resolve_material
    from gonio.rigs.scenes import scene_variant
    from gonio.studies.adaptiverun import AdaptiveOptions

    rig, out = load_rig(SPHERE_256), tmp_path / "t"
    out.mkdir()
    mpath = resolve_material("plastic-beckmann")
    truth = load_material(read_material_file(mpath), name=str(mpath))
    scene = scene_variant(rig.scene, out / "scene.toml", mpath, noise=True)
    measure_white_reference(rig, 0.98, out / "calibration.json", scene=str(scene))
    ad = tr._adaptive_rows(rig, out, scene, None, truth, 25.0, False, 4,
                           AdaptiveOptions(0.0, budget_s=25.0, model="beckmann-dielectric+diffuse"))
    assert len(ad) >= 2 and ad[-1]["rig_time_s"] <= 25.0 * 1.2
    assert [r["id"] for r in ad] == [f"{4 + k:02d}" for k in range(len(ad))]
    assert all(r["scheme"] == "adaptive" for r in ad) and ad[0]["settings"].startswith("round 0")
    assert all(a["rig_time_s"] < b["rig_time_s"] and a["frames"] < b["frames"] for a, b in zip(ad, ad[1:]))
    assert all(r["band_low"] <= r["predicted_log_rms"] <= r["band_high"] for r in ad)
    assert ad[-1]["filled_log_rms"] <= ad[0]["filled_log_rms"]
    for r in ad:
        parts = r["moving_s"] + r["settling_s"] + r["exposing_s"] + r["readout_s"]
        assert parts == pytest.approx(r["rig_time_s"], rel=0.02)
        assert 0 < r["coverage"] < 1 and r["filled_log_rms"] > 0 and r["simulation_s"] > 0 and r["reduction_s"] > 0
        assert set(tr.COLUMNS) - set(r) <= {"slope_log_error_vs_log_rig_time", "pareto"}
    assert not list((out / "adaptive").glob("round-*/run/frames"))  # frames deleted once reduced


def test_bad_input(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        tr.run_tradeoff(load_rig(SPHERE_256), "plastic-beckmann", tmp_path / "x", quick=True, progress=False)
    with pytest.raises(InputError, match="bundled materials"):
        tr.run_tradeoff(load_rig(SPHERE_256), "unobtainium", tmp_path / "y", quick=True, progress=False)
