"""gonio demo, reduce, export, compare and calibrate end to end on the simulated rig."""

import json

import numpy as np
import pytest

from gonio.cli.main import main
from gonio.physics.table import read_table, write_table
from tests.helpers import GONIO4_320, SPHERE_256, rig_file_reads

RIG_READS = {}


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "d"
    with rig_file_reads() as reads:
        assert main(["demo", "--rig", SPHERE_256, "--out", str(out), "--quick", "--quiet"]) == 0
    RIG_READS["demo"] = list(reads)
    return out


@pytest.mark.slow
def test_demo_parses_its_rig_file_once(demo):
    # plan, white reference, engine and reducer all take the rig loaded by the command
    assert RIG_READS["demo"] == [SPHERE_256]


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
def test_demo_on_gonio4(tmp_path, capsys, monkeypatch):
    import gonio.studies.demo as demo_mod

    # the quick demo's plan on gonio4 (every 18th bin per axis) made coarser, every 30th (21 poses): what is
    # checked is that the figures printed are those on disk, not what the density buys
    real = demo_mod.PlanOptions
    monkeypatch.setattr(demo_mod, "PlanOptions", lambda scheme, stride, **k: real(
        scheme, stride=(30, 30, 60) if tuple(stride) == (18, 18, 36) else stride, **k))
    assert main(["demo", "--out", str(tmp_path / "g"), "--rig", GONIO4_320, "--quick", "--quiet"]) == 0
    assert len(json.loads((tmp_path / "g" / "plan.json").read_text())["poses"]) == 21
    out = capsys.readouterr().out
    assert "rig time" in out and "coverage" in out and "z-scores" in out
    # the printed figures are those of report.json and of the run on disk (a check for three words passed a
    # summary that printed the bin-centre metrics twice, or the plan's frame count for the run's)
    import re

    rep = json.loads((tmp_path / "g" / "report.json").read_text())
    journal = [json.loads(x) for x in (tmp_path / "g" / "run" / "journal.jsonl").read_text().splitlines() if x.strip()]
    manifest = json.loads((tmp_path / "g" / "run" / "manifest.json").read_text())
    frames = [e for e in journal if e["type"] == "frame"]
    poses = {e["pose"] for e in journal if e["type"] == "pose_done"}
    rig = re.search(r"rig time: ([\d.]+) s \([\d.]+ min\) for (\d+) poses, (\d+) frames "
                    r"\(plan estimate ([\d.]+) s for (\d+) frames", out)
    assert rig, out
    assert float(rig[1]) == pytest.approx(manifest["ended"]["rig_time_s"], abs=0.05)
    assert (int(rig[2]), int(rig[3])) == (len(poses), len(frames)) == (rep["reduce"]["poses"], rep["reduce"]["frames"])
    assert len(frames) == len(list((tmp_path / "g" / "run" / "frames").glob("*.dng")))
    assert float(rig[4]) == pytest.approx(rep["plan_estimate"]["total_s"], abs=0.05)
    assert int(rig[5]) == rep["plan_estimate"]["frames"]
    rms = [float(x) for x in re.findall(r"cosine-weighted RMS \(Ngan 2005\): (\S+) 1/sr", out)]
    cov = re.search(r"coverage: ([\d.]+) % of the ([\d,]+) bins", out)
    z = [tuple(map(float, t)) for t in re.findall(r"z-scores against the table's standard errors: mean (\S+), std (\S+),", out)]
    assert len(rms) == 2 and len(z) == 2 and cov, out
    for k, key in enumerate(("metrics", "metrics_vs_pixel_truth")):
        assert rms[k] == pytest.approx(rep[key]["cosine_rms"], rel=1e-3)
        assert z[k] == pytest.approx((rep[key]["z"]["mean"], rep[key]["z"]["std"]), abs=1e-3)
    assert float(cov[1]) == pytest.approx(100 * rep["metrics"]["coverage"], abs=0.005)
    assert int(cov[2].replace(",", "")) == rep["metrics"]["coverage_counts"]["bins"]


def test_reduce_cli_and_damaged_frames(demo, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(demo / "run", run)
    assert main(["reduce", str(run), "-o", str(tmp_path / "t.npz"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "coverage" in out and "median relative standard error" in out and "MP/s" in out
    first = sorted((run / "frames").iterdir())[0]
    first.write_bytes(first.read_bytes()[:1000])
    assert main(["reduce", str(run), "-o", str(tmp_path / "t2.npz"), "--quiet"]) == 1  # incomplete (issue 15)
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
    # the metric's value, against Ngan 2005's definition written here: the (wi, wo)-measure-weighted RMS of
    # (f_table − f_ref)·cos θi over the bins both hold, with the reference evaluated at bin centres found by
    # the test's own half/difference → (wi, wo) rotation, and handed in as reference values (a check of
    # `> 0` alone passed a metric without the cos θi, or without the weights)
    import math

    from gonio.physics.brdf.material import load_material, resolve_material
    from gonio.studies.compare import compare

    table = read_table(demo / "table.npz")
    nh, nd, nphi = table.shape
    idx = np.nonzero(table.measured.any(-1))
    th, td, pd = ((idx[0] + 0.5) / nh) ** 2 * (math.pi / 2), (idx[1] + 0.5) * (math.pi / 2 / nd), (idx[2] + 0.5) * (math.pi / nphi)
    d = np.stack([np.sin(td) * np.cos(pd), np.sin(td) * np.sin(pd), np.cos(td)], -1)  # wi in the half-vector frame
    c, s_ = np.cos(th), np.sin(th)
    wi = np.stack([c * d[:, 0] + s_ * d[:, 2], d[:, 1], -s_ * d[:, 0] + c * d[:, 2]], -1)  # rotated by θh about y
    h = np.stack([s_, np.zeros_like(s_), c], -1)
    wo = 2 * np.sum(wi * h, -1, keepdims=True) * h - wi
    up = (wi[:, 2] > 0) & (wo[:, 2] > 0)  # bins whose centre pair is above the surface
    idx, wi, wo, th, td = tuple(a[up] for a in idx), wi[up], wo[up], th[up], td[up]
    f_ref = load_material(resolve_material("plastic-beckmann")).eval(wi, wo)
    ref, ref_has = np.zeros(table.mean.shape), np.zeros(table.mean.shape, dtype=bool)
    ref[idx], ref_has[idx] = f_ref, True
    # dωi dωo ∝ sin θh sin θd cos θd dθh (dθd, dφd uniform), dθh from MERL's squared θh edges
    w = np.sin(th) * np.sin(td) * np.cos(td) * (((idx[0] + 1) / nh) ** 2 - (idx[0] / nh) ** 2)
    both = table.measured[idx]
    res = (table.mean[idx] - f_ref) * wi[:, 2:3]
    W = np.broadcast_to(w[:, None], both.shape)
    expected = math.sqrt(np.sum(W[both] * res[both] ** 2) / np.sum(W[both]))
    assert compare(table, ref, ref_has)["cosine_rms"] == pytest.approx(expected, rel=1e-9)
    # and through the CLI's own --material reference, on the same table with only those bins measured (the
    # bins cut by the horizon with their centre below it take their value over their part above: left out)
    keep = np.zeros(table.mean.shape, dtype=bool)
    keep[idx] = True
    for name in ("count", "sum_w", "sum_w2", "mean", "m2", "var_num"):
        getattr(table, name)[~keep] = 0
    write_table(table, tmp_path / "centres.npz")
    assert main(["compare", str(tmp_path / "centres.npz"), "--material", "plastic-beckmann", "--json",
                 str(tmp_path / "c.json")]) == 0
    c = json.loads((tmp_path / "c.json").read_text())
    assert c["cosine_rms"] == pytest.approx(expected, rel=1e-9) and c["bins_compared"] == int(both.any(-1).sum())
    assert main(["compare", str(demo / "table.npz"), "--reference", str(demo / "table.npz"), "--json",
                 str(tmp_path / "s.json")]) == 0
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["cosine_rms"] == 0 and s["log_rms"] == 0
    capsys.readouterr()
    assert main(["table", "analytic", "-m", "gold-ggx", "-o", str(tmp_path / "small.npz"), "--resolution", "9,9,18"]) == 0
    assert main(["compare", str(demo / "table.npz"), "--reference", str(tmp_path / "small.npz")]) == 2
    assert "differs" in capsys.readouterr().err


def test_calibrate_white_reference_cli(tmp_path, capsys):
    assert main(["calibrate", "white-reference", "--rig", SPHERE_256, "-o", str(tmp_path / "cal.json")]) == 0
    cal = json.loads((tmp_path / "cal.json").read_text())
    assert cal["format"] == "gonio-calibration" and len(cal["k_rgb"]) == 3 and cal["reference_albedo"] == 0.98
    np.testing.assert_allclose(cal["k_rgb"], [3.0e5, 3.5e5, 2.5e5], rtol=1e-2)
    assert main(["calibrate", "white-reference", "--rig", SPHERE_256, "--albedo", "1.5", "-o",
                 str(tmp_path / "bad.json")]) == 2
    assert not (tmp_path / "bad.json").exists()


# ------------------------------------------------------------------ issue 14: calibrations
def _tree(folder):
    """Every file under ``folder`` with its checksum (folders as None): what a
    refused calibration must leave as it was."""
    import hashlib

    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None)
            for p in sorted(folder.rglob("*"))}


def test_calibrate_help_names_both_simulated_rigs(capsys):
    for kind in ("camera", "pose", "light", "radiometric", "white-reference"):
        with pytest.raises(SystemExit) as e:
            main(["calibrate", kind, "--help"])
        assert e.value.code == 0
        out = " ".join(capsys.readouterr().out.split())
        assert "sim:gonio4 / sim:sphere" in out, kind


@pytest.mark.slow
def test_sphere_calibrations_keep_an_ideal_rig_nominal(tmp_path, capsys):
    """The README's order on sim:sphere's default scene (ideal geometry): no
    estimate is significant, so the rig stays exactly as drawn. The light's
    fit once reported the lamp −71.6 ± 33 mm out (its radial place, which a
    mirror sphere does not see, traded for the pose's −0.63 mm depth) and made
    a reduced table 17 % low."""
    cal = tmp_path / "cal"
    cal.mkdir()
    assert main(["calibrate", "camera", "--rig", SPHERE_256, "-o", str(cal / "camera.json")]) == 0
    assert main(["calibrate", "pose", "--rig", SPHERE_256, "--camera", str(cal / "camera.json"),
                 "-o", str(cal / "stage.json")]) == 0
    capsys.readouterr()
    assert main(["calibrate", "light", "--rig", SPHERE_256, "--camera", str(cal / "camera.json"),
                 "--pose", str(cal / "stage.json"), "-o", str(cal / "pose.json")]) == 0
    out = capsys.readouterr().out
    cam = json.loads((cal / "camera.json").read_text())
    pose = json.loads((cal / "pose.json").read_text())
    assert cam["camera"]["fx"] == 4000.0 and cam["kept_nominal"] == ["fx", "fy"]
    assert pose["offset_m"] == [0.0, 0.0, 0.0] and pose["light_offset_m"] == [0.0, 0.0, 0.0]
    assert pose["zero_deg"] == {"light": 0.0}
    assert set(pose["kept_nominal"]) == {"offset_x_m", "offset_y_m", "offset_z_m", "zero_light_deg", "light_up_m"}
    assert pose["not_observable"] == ["light_radial_m"]
    # each estimate is still reported, with its σ and what became of it
    assert "lamp up: " in out and "consistent with nominal (|d| < 2σ): nominal kept" in out
    assert "lamp out: not observable on this rig, nominal kept" in out
    for k, v in pose["estimate"].items():
        assert abs(v) < 2 * pose["std"][k], k
    # the recorded paths are relative to the file that records them
    assert pose["light"]["from_pose_file"] == "stage.json" and pose["camera"]["file"] == "camera.json"
    assert pose["light"]["scene"] == "pose-scene.toml" and (cal / "pose-scene.toml").is_file()
    for e in pose["images"] + pose["light"]["inputs"]:
        assert (cal / e["file"]).is_file(), e["file"]


def test_white_reference_side_files_beside_it_and_relative_to_it(tmp_path, monkeypatch, capsys):
    """One naming rule: <stem>-scene.toml and <stem>.frames/ beside the file,
    recorded relative to it (the white reference wrote a fixed-name
    reference-scene.toml, recorded relative to the working directory, and
    kept no frames)."""
    from gonio.base.files import sha256_file

    work = tmp_path / "work"
    work.mkdir()
    (tmp_path / "cal").mkdir()
    monkeypatch.chdir(work)
    assert main(["calibrate", "white-reference", "--rig", SPHERE_256, "-o", "../cal/ref.json"]) == 0
    cal = tmp_path / "cal"
    doc = json.loads((cal / "ref.json").read_text())
    assert sorted(p.name for p in cal.iterdir()) == ["ref-scene.toml", "ref.frames", "ref.json"]
    assert list(work.iterdir()) == []
    assert doc["scene"] == "ref-scene.toml"
    assert len(doc["inputs"]) >= 2
    for e in doc["inputs"]:
        assert e["file"].startswith("ref.frames/") and sha256_file(cal / e["file"]) == e["sha256"]
    capsys.readouterr()
    # show resolves them relative to the file, from wherever it is run; a moved folder still reads
    (tmp_path / "cal").rename(tmp_path / "moved")
    monkeypatch.chdir(tmp_path)
    assert main(["calibrate", "show", "moved/ref.json"]) == 0
    out = capsys.readouterr().out
    assert "frames with checksums, e.g. moved/ref.frames/reference-00.dng" in out
    assert "scene (simulated rig): moved/ref-scene.toml" in out


def test_show_a_white_reference_as_the_demo_wrote_it(tmp_path, capsys):
    """`gonio calibrate show` on a white reference whose inputs record a scene
    and a bracket, not frames (what `gonio demo` wrote as calibration.json):
    it died with KeyError: 'file'."""
    doc = {"format": "gonio-calibration", "version": 1, "kind": "radiometric", "rig": "sphere",
           "date": "2026-01-01T00:00:00+00:00", "gonio_version": "0.1.0", "k_rgb": [3e5, 3.5e5, 2.5e5],
           "k_stderr": [50.0, 40.0, 45.0], "reference_albedo": 0.98,
           "inputs": [{"scene": "gonio-demo/reference-scene.toml", "exposures_s": [0.002, 0.008, 0.032]}]}
    (tmp_path / "calibration.json").write_text(json.dumps(doc))
    assert main(["calibrate", "show", str(tmp_path / "calibration.json")]) == 0
    out = capsys.readouterr().out
    assert "K (DN/s" in out and "a bracket of 3 exposures" in out and "reference-scene.toml (as recorded)" in out


def test_a_bad_scene_given_to_the_white_reference_is_named_not_its_staged_copy(tmp_path, capsys):
    """The white reference renders a copy of the scene with the target as material; a value the simulator
    refuses in it was reported against that copy, in a staging folder gone once the command had failed."""
    scene = tmp_path / "my-scene.toml"
    scene.write_text('[scene]\nseed = 1\nmaterial = "gold-ggx"\n[effects.read_noise]\nsigma_e = -3.0\n')
    assert main(["calibrate", "white-reference", "--rig", SPHERE_256, "--scene", str(scene), "-o",
                 str(tmp_path / "w.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"gonio: error: {scene}: [effects.read_noise]: "), err
    assert "sigma_e" in err and sorted(p.name for p in tmp_path.iterdir()) == ["my-scene.toml"]


def test_a_refused_calibration_leaves_the_output_folder_as_it_was(tmp_path, capsys):
    """A refusal writes nothing, and removes what it had staged: an earlier
    calibration to the same file, its frames and its scene stay untouched
    (they had been replaced by the refused one's frames and scene)."""
    from gonio.base.tomlfile import dumps_toml, read_toml
    from gonio.rigs.rigfile import load_rig

    cal = tmp_path / "cal"
    cal.mkdir()
    assert main(["calibrate", "radiometric", "--rig", SPHERE_256, "-o", str(cal / "rad.json")]) == 0
    before = _tree(tmp_path)
    assert "cal/rad.frames" in before and "cal/rad-scene.toml" in before
    capsys.readouterr()
    # linearity beyond the stated tolerance: one line, exit 2, nothing changed
    assert main(["calibrate", "radiometric", "--rig", SPHERE_256, "--linearity-tolerance", "1e-6",
                 "-o", str(cal / "rad.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not linear within the tolerance" in err and "--linearity-tolerance" in err
    assert _tree(tmp_path) == before
    # a saturated reference, to a new file: nothing is made
    assert main(["calibrate", "radiometric", "--rig", SPHERE_256, "--exposure", "1", "-o",
                 str(cal / "saturated.json")]) == 2
    assert "saturated" in capsys.readouterr().err
    assert _tree(tmp_path) == before
    # a light whose lamp is dead: no spot, refused, nothing left
    doc = read_toml(load_rig(SPHERE_256).scene, "scene")
    doc["scene"]["rig"] = "sim:sphere"
    doc["faults"] = {"lamp_fails_at_capture": 1}
    (tmp_path / "dead.toml").write_text(dumps_toml(doc))
    before = _tree(tmp_path)
    assert main(["calibrate", "light", "--rig", SPHERE_256, "--scene", str(tmp_path / "dead.toml"),
                 "-o", str(cal / "pose.json")]) == 2
    assert "only 0 usable spots" in capsys.readouterr().err
    assert _tree(tmp_path) == before
    # a board on the holder that is not the configured one
    doc = read_toml(load_rig(GONIO4_320).scene, "scene")
    doc["scene"]["rig"] = "sim:gonio4"
    doc["board"] = {}  # DICT_4X4_50
    (tmp_path / "board.toml").write_text(dumps_toml(doc))
    before = _tree(tmp_path)
    assert main(["calibrate", "camera", "--rig", GONIO4_320, "--scene", str(tmp_path / "board.toml"),
                 "--board-dictionary", "DICT_5X5_50", "-o", str(cal / "camera.json")]) == 2
    assert "no ArUco markers" in capsys.readouterr().err
    assert _tree(tmp_path) == before
