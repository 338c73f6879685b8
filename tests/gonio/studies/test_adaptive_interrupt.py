"""gonio acquire --adaptive stopped where nothing is measured yet or between rounds (issue 30, items 9, 13;
decisions 0036, 0037): a start killed in its first seconds is started again or resumed, nothing deleted by hand;
Ctrl+C at a round's end stops there with the resume command. (Ctrl+C in a round's frames, a fit or a choice, and
the other stops: test_adaptive_resume.py.)"""

from __future__ import annotations

import pytest

from tests.gonio.studies.adaptive_cases import SETTINGS, cli, events, main, one_line, resume_command, snapshot


# ------------------------------------------------------------------ item 13
@pytest.mark.slow
def test_ctrl_c_between_rounds_stops_with_the_resume_command(adaptive_scene, tmp_path):
    """SIGINT at the pilot's last pose: the engine finishes its run (nothing is left to stop), and the
    acquisition stops there — exit 1, one line with the resume command — instead of running round 1."""
    out = tmp_path / "ad"
    r = cli(out, "--scene", str(adaptive_scene), *SETTINGS, env={"GONIO_CRASH_AT": "pose-done:21:INT"})
    assert r.returncode == 1, r.stderr
    assert "interrupted" in one_line(r.stderr) and resume_command(out) in r.stderr
    assert not (out / "round-01").exists()
    assert [e["event"] for e in events(out)] == ["calibrated", "planned"]


# ------------------------------------------------------------------- item 9
@pytest.mark.parametrize("how", ["again", "resume"])
def test_a_start_killed_in_its_first_seconds_is_started_again_or_resumed(adaptive_scene, tmp_path, capsys, how):
    """A kill in the first seconds left a stale lock (its process is dead: nobody holds the flock) and the white
    reference's staging folder: the same command starts it (or --resume with the settings), nothing deleted by
    hand. The target is the pilot's, so that it stops there."""
    out = tmp_path / "ad"
    (out / ".calibration.json.partial" / "calibration.frames").mkdir(parents=True)
    (out / ".calibration.json.partial" / "calibration.frames" / "reference-00.dng").write_bytes(b"half")
    (out / ".lock").write_text('{"pid": 999999999, "host": "h", "since": "2020"}\n')
    args = ["--out", str(out), "--scene", str(adaptive_scene), "--target-error", "0.5", "--model", "ggx-conductor"]
    assert main(*args, *(["--resume"] if how == "resume" else [])) == 0, capsys.readouterr().err
    assert "at the target" in events(out)[-1]["why"] and not (out / ".calibration.json.partial").exists()


def test_resume_of_a_start_killed_before_its_settings_says_to_start_it_again(tmp_path, capsys):
    out = tmp_path / "ad"
    (out / ".calibration.json.partial").mkdir(parents=True)
    (out / ".lock").write_text("")
    before = snapshot(out)
    assert main("--out", str(out), "--resume") == 2
    assert "start it again: give --target-error" in one_line(capsys.readouterr().err)
    assert snapshot(out) == before


def test_a_start_killed_during_its_white_reference_is_resumed(adaptive_scene, tmp_path, monkeypatch, capsys):
    """Stopped while measuring the white reference (after adaptive.json): --resume measures it and goes on."""
    from gonio.calibration import white

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    out = tmp_path / "ad"
    monkeypatch.setattr(white, "measure_white_reference", interrupt)
    assert main("--out", str(out), "--scene", str(adaptive_scene), "--target-error", "0.5", "--model",
                "ggx-conductor") == 1
    assert resume_command(out) in one_line(capsys.readouterr().err)
    monkeypatch.undo()
    assert main("--out", str(out), "--resume") == 0, capsys.readouterr().err
    assert "at the target" in events(out)[-1]["why"]
