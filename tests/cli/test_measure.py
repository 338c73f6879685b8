"""gonio demo, reduce, export, compare and calibrate end to end on the simulated rig."""

import json

import numpy as np
import pytest

from gonio.cli.main import main
from gonio.physics.table import read_table
from tests.helpers import rig_file_reads

RIG_READS = {}


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "d"
    with rig_file_reads() as reads:
        assert main(["demo", "--out", str(out), "--quick", "--quiet"]) == 0
    RIG_READS["demo"] = list(reads)
    return out


@pytest.mark.slow
def test_demo_parses_its_rig_file_once(demo):
    # plan, white reference, engine and reducer all take the rig loaded by the command
    assert RIG_READS["demo"] == ["sim:sphere"]


@pytest.mark.slow
def test_demo_writes_everything_and_reports_honest_errors(demo, capsys):
    for name in ("plan.json", "calibration.json", "table.npz", "table.binary", "report.json", "report.md", "slices.png"):
        assert (demo / name).is_file(), name
    assert (demo / "table.binary").stat().st_size == 34_992_012
    assert (demo / "slices.png").read_bytes()[:4] == b"\x89PNG"
    rep = json.loads((demo / "report.json").read_text())
    assert rep["rig_time_s"] > 0 and rep["metrics"]["coverage"] > 0
    z = rep["metrics_vs_pixel_truth"]["z"]
    assert abs(z["mean"]) < 0.1 and z["std"] == pytest.approx(1.0, abs=0.1)
    assert rep["metrics_vs_pixel_truth"]["relative_error_percentiles"]["p50"] < 0.05


@pytest.mark.slow
def test_demo_on_gonio4(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "g"), "--rig", "sim:gonio4", "--quick", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "rig time" in out and "coverage" in out and "z-scores" in out


def test_reduce_cli_and_damaged_frames(demo, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(demo / "run", run)
    assert main(["reduce", str(run), "-o", str(tmp_path / "t.npz"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "coverage" in out and "median relative standard error" in out and "MP/s" in out
    first = sorted((run / "frames").iterdir())[0]
    first.write_bytes(first.read_bytes()[:1000])
    assert main(["reduce", str(run), "-o", str(tmp_path / "t2.npz"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert f"warning: frames/{first.name}: checksum does not match" in out


def test_reduce_bad_input(demo, tmp_path, capsys):
    assert main(["reduce", str(tmp_path), "-o", str(tmp_path / "t.npz"), "--quiet"]) == 2
    assert "not a run directory" in capsys.readouterr().err
    assert main(["reduce", str(demo / "run"), "-o", str(tmp_path / "t.npz"), "--quiet",
                 "--calibration", str(tmp_path / "none.json")]) == 2
    assert "no such calibration file" in capsys.readouterr().err
    # a damaged manifest, or one that is not a gonio run's: one line naming it (it was a traceback, or a reduce)
    for text, why in (("{cut short", "not valid JSON"), ('{"format": "other"}', "not a gonio run manifest")):
        bad = tmp_path / "bad"
        bad.mkdir(exist_ok=True)
        (bad / "manifest.json").write_text(text)
        assert main(["reduce", str(bad), "-o", str(tmp_path / "t.npz"), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert why in err and "manifest.json" in err and "Traceback" not in err
    assert not (tmp_path / "t.npz").exists()


def test_export_marks_unmeasured_and_keeps_filled_apart(demo, tmp_path, capsys):
    table = read_table(demo / "table.npz")
    assert main(["export", str(demo / "table.npz"), "--format", "merl", "-o", str(tmp_path / "t.binary")]) == 0
    stored = np.frombuffer((tmp_path / "t.binary").read_bytes(), "<f8", offset=12).reshape(3, -1).T
    assert np.array_equal(stored < 0, ~table.measured.reshape(-1, 3))
    assert main(["export", str(demo / "table.npz"), "-o", str(tmp_path / "f.npz"), "--fill", "nearest"]) == 0
    with np.load(tmp_path / "f.npz", allow_pickle=False) as z:
        mask, vals = z["filled_mask"], z["filled_mean"]
        assert mask.any() and not (mask & table.measured).any()  # filled only where nothing was measured
        assert np.all(vals[~mask] == 0)
        for c in range(3):  # each filled value is one of the measured values of its channel
            assert np.isin(vals[..., c][mask[..., c]], table.mean[..., c][table.measured[..., c]]).all()
    back = read_table(tmp_path / "f.npz")
    assert np.array_equal(back.measured, table.measured)  # the measured layer is untouched
    assert main(["export", str(demo / "table.npz"), "-o", str(tmp_path / "f.binary"), "--fill", "nearest"]) == 0
    assert (tmp_path / "f.binary.filled.npz").is_file() and "were filled, not measured" in capsys.readouterr().out
    assert main(["export", str(demo / "table.npz"), "-o", str(tmp_path / "f.csv"), "--fill", "nearest"]) == 2
    assert main(["export", str(demo / "table.npz"), "--format", "csv", "-o", str(tmp_path / "f.npz")]) == 2


def test_compare_cli(demo, tmp_path, capsys):
    assert main(["compare", str(demo / "table.npz"), "--material", "plastic-beckmann", "--json",
                 str(tmp_path / "m.json")]) == 0
    out = capsys.readouterr().out
    assert "cosine-weighted RMS" in out and "log error" in out and "z-scores" in out
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["cosine_rms"] > 0 and 0 < m["coverage"] < 1
    assert main(["compare", str(demo / "table.npz"), "--reference", str(demo / "table.npz"), "--json",
                 str(tmp_path / "s.json")]) == 0
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["cosine_rms"] == 0 and s["log_rms"] == 0
    capsys.readouterr()
    assert main(["table", "analytic", "-m", "gold-ggx", "-o", str(tmp_path / "small.npz"), "--resolution", "9,9,18"]) == 0
    assert main(["compare", str(demo / "table.npz"), "--reference", str(tmp_path / "small.npz")]) == 2
    assert "differs" in capsys.readouterr().err


def test_calibrate_white_reference_cli(tmp_path, capsys):
    assert main(["calibrate", "white-reference", "--rig", "sim:sphere", "-o", str(tmp_path / "cal.json")]) == 0
    cal = json.loads((tmp_path / "cal.json").read_text())
    assert cal["format"] == "gonio-calibration" and len(cal["k_rgb"]) == 3 and cal["reference_albedo"] == 0.98
    np.testing.assert_allclose(cal["k_rgb"], [3.0e5, 3.5e5, 2.5e5], rtol=1e-2)
    assert main(["calibrate", "white-reference", "--rig", "sim:sphere", "--albedo", "1.5", "-o",
                 str(tmp_path / "bad.json")]) == 2
    assert not (tmp_path / "bad.json").exists()
