"""gonio acquire --adaptive end to end on the gonio4 test rig (issue 20; decision 0036): the stopping rule is
honest against the truth, a diffuse sample stops after its pilot, and bad settings are refused in one line.
Stopped and resumed acquisitions: test_adaptive_resume.py (kill -9 mid-round among them), test_adaptive_repair.py,
test_adaptive_interrupt.py."""

from __future__ import annotations

import pytest

from gonio.physics.brdf import load_material
from gonio.physics.table import read_table
from gonio.rigs.rigfile import load_rig
from gonio.studies.adaptiverun import AdaptiveOptions, run_adaptive
from gonio.studies.compare import material_table
from gonio.studies.tradeoff import measured_and_filled
from tests.gonio.studies.adaptive_cases import events
from tests.helpers import GONIO4_320, NOISY_SCENE


def _truth_errors(material):
    truth = load_material(material)
    rows = []

    def on_round(k, table, rec):
        _, mf = measured_and_filled(table, material_table(truth, table.shape))
        rows.append((k, rec["spent_s"], mf["log_rms"], rec["fitted"]["predicted"], rec["fitted"]["band"]))
    return rows, on_round


@pytest.mark.slow
def test_a_diffuse_sample_stops_after_its_pilot_within_the_stated_band(tmp_path):
    """White Lambert: its filled table's error is noise alone (a filled bin and the truth differ only by cos θi,
    which the metric applies to both), so the fit explains the data and the pilot's round is the last — seconds
    of rig time, not minutes; the error against the truth lies in the stated band. Stops a rule that runs rounds
    regardless of the prediction, or a prediction that ignores what the fit says."""
    scene = tmp_path / "scene.toml"
    scene.write_text(NOISY_SCENE.format(seed=3, material="white-lambert"))
    rows, on_round = _truth_errors("white-lambert")
    rec = run_adaptive(load_rig(GONIO4_320), tmp_path / "out", AdaptiveOptions(0.03, budget_s=600.0), scene=str(scene),
                       on_round=on_round)
    assert len(rec["rounds"]) == 1 and "target" in rec["stopped"]
    (k, spent, actual, predicted, band), = rows
    assert spent < 60 and predicted < 0.03
    assert band[0] <= actual <= band[1]
    assert (tmp_path / "out" / "table.npz").is_file() and (tmp_path / "out" / "material.toml").is_file()


def _rounds_against_the_truth(out, material):
    """Each round's (counted rig time, error of its merged table against the truth, the error it predicted and
    its band), read back from an acquisition's folder: round 0's merged table is round-00/table.npz, the last
    round's is table.npz (the reference has two rounds)."""
    truth = load_material(material)
    fitted = {e["round"]: e for e in events(out) if e["event"] == "fitted"}
    counted = {e["round"]: e["counted_s"] for e in events(out) if e["event"] == "measured"}
    assert sorted(fitted) == [0, 1]
    rows = []
    for k, path in ((0, out / "round-00" / "table.npz"), (1, out / "table.npz")):
        table = read_table(path)
        _, mf = measured_and_filled(table, material_table(truth, table.shape))
        rows.append((sum(counted[j] for j in range(k + 1)), mf["log_rms"], fitted[k]["predicted"], fitted[k]["band"]))
    return rows


@pytest.mark.slow
def test_an_adaptive_acquisition_stops_honestly_within_its_band_and_beats_a_fixed_plan(adaptive_reference):
    """The uninterrupted gold acquisition (the session's reference, conftest.py) stops honestly: its error
    against the truth is inside the stated band at every round, and well below a fixed plan's at like rig
    time. Stops a band that does not hold the truth, or a round chosen where the error is not."""
    out = adaptive_reference()
    rows = _rounds_against_the_truth(out, "gold-ggx")
    assert all(band[0] <= actual <= band[1] for _, actual, _, band in rows), rows
    spent, actual, _, _ = rows[-1]
    # fixed merl-grid on this rig and scene (bench_adaptive): 0.199 at 37 s (30,30,60), 0.155 at 54 s (log–log
    # between it and 0.088 at 129 s), so about 0.175 at the reference's 45 s; its 7 s round brings the pilot's
    # 0.199 (the pilot is a fixed plan) to 0.145
    assert rows[0][1] > 0.18 and spent < 50 and actual < 0.16


@pytest.mark.timeout(60)
@pytest.mark.parametrize("args, message", [
    (["--adaptive"], "--adaptive: needs --target-error"),
    (["--adaptive", "--target-error", "0.03", "--plan", "p.json"], "--plan: not with --adaptive"),
    (["--adaptive", "--target-error", "0.03", "--reduce", "t.npz"], "--reduce: not with --adaptive"),
    (["--target-error", "0.03", "--plan", "p.json"], "--target-error: applies to an adaptive acquisition only"),
    (["--adaptive", "--target-error", "-1"], "--target-error: expected a log error >= 0"),
    (["--adaptive", "--target-error", "0.03", "--budget", "0"], "--budget: expected rig seconds > 0"),
    (["--adaptive", "--target-error", "0.03", "--model", "phong"], "--model: unknown model 'phong'"),
    (["--adaptive", "--resume"], "holds no adaptive acquisition to resume"),
    ([], "needs --plan PLAN.json"),
    (["--adaptive", "--target-error", "0.03", "--calibration", "missing.json"], "no such calibration file"),
])
def test_bad_adaptive_settings_are_refused_in_one_line(tmp_path, capsys, args, message):
    from gonio.cli.main import main

    out = tmp_path / "out"
    args = [str(tmp_path / a) if a.endswith(".json") and a != "p.json" else a for a in args]
    assert main(["acquire", "--rig", GONIO4_320, "--out", str(out), "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # a refused start leaves nothing (not even the lock: a retry would be refused)


def test_out_naming_a_file_is_refused(tmp_path, capsys):
    from gonio.cli.main import main

    (tmp_path / "f").write_text("mine")
    assert main(["acquire", "--adaptive", "--target-error", "0.03", "--rig", GONIO4_320, "--out",
                 str(tmp_path / "f")]) == 2
    assert "is a file" in capsys.readouterr().err and (tmp_path / "f").read_text() == "mine"


@pytest.mark.timeout(60)
@pytest.mark.parametrize("manifest, message", [
    ("{bad", "cannot be read as JSON"),
    ('{"format": "gonio-plan", "version": 1}', "not a gonio-adaptive version 1 file"),
    ('{"format": "gonio-adaptive", "version": 1, "rig": {"spec": "sim:sphere", "name": "sphere", "sha256": "0"}, '
     '"options": {"target_error": 0.03}, "calibration": []}', "was acquired on rig 'sim:sphere'"),
    ('{"format": "gonio-adaptive", "version": 1, "rig": {"spec": "x", "name": "gonio4", "sha256": "RIG"}, '
     '"options": {"target_error": 0.03, "colour": 1}, "calibration": []}', "the settings are not gonio's"),
    # issue 30 item 7: a damaged setting is named with what it must be, not "the settings are not gonio's"
    ('{"format": "gonio-adaptive", "version": 1, "rig": {"spec": "x", "name": "gonio4", "sha256": "RIG"}, '
     '"options": {"target_error": 0.03, "budget_s": "x"}, "calibration": []}',
     "adaptive.json: options.budget_s: expected rig seconds > 0, or null (no budget), got 'x'"),
    ('{"format": "gonio-adaptive", "version": 1, "rig": {"spec": "x", "name": "gonio4", "sha256": "RIG"}, '
     '"options": {"target_error": 0.03, "pilot_stride": [1, 0, 2]}, "calibration": []}',
     "options.pilot_stride: expected three merl-grid strides"),
    ('{"format": "gonio-adaptive", "version": 1, "rig": {"spec": "x", "name": "gonio4", "sha256": "RIG"}, '
     '"options": {"target_error": 0.03, "model": "phong"}, "calibration": []}', "options.model: unknown model"),
])
def test_a_damaged_or_foreign_acquisition_is_refused_on_resume(tmp_path, capsys, manifest, message):
    """--resume reads adaptive.json before anything else: a damaged file, another format, another rig, unknown
    settings — one line, exit 2, the folder as it was."""
    from gonio.cli.main import main

    out = tmp_path / "out"
    out.mkdir()
    (out / "adaptive.json").write_text(manifest.replace("RIG", load_rig(GONIO4_320).sha256))
    assert main(["acquire", "--adaptive", "--resume", "--rig", GONIO4_320, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in out.iterdir()) == ["adaptive.json"]


def test_min_gain_out_of_range_is_refused(tmp_path, capsys):
    from gonio.cli.main import main

    assert main(["acquire", "--adaptive", "--target-error", "0.03", "--min-gain", "1.5", "--rig", GONIO4_320,
                 "--out", str(tmp_path / "o")]) == 2
    assert "--min-gain: expected a fraction in [0, 1)" in capsys.readouterr().err and not (tmp_path / "o").exists()
