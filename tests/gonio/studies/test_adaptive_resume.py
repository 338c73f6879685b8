"""gonio acquire --adaptive stopped and resumed (issue 30, item 10; decisions 0036, 0037): whatever stops an
acquisition — kill -9 (in round 0 and in round 1), Ctrl+C (in a round's frames, in a fit, in a choice), a full
disk (writing a frame, writing a table), a device failure, a concurrent resume refused — the resumed one makes
the choices an uninterrupted one makes.

The stops are stacked: one acquisition is stopped at each step in turn, each resume going on from the last stop,
and compared once with the uninterrupted one (the ``adaptive_reference`` fixture, conftest.py). Each resume
starts from a stop of its own kind as a separate acquisition's would (the engine and the acquisition recover
from what is on disk, and the rig clock restarts at each connect), at a third of the cost. A kill -9 from
scratch in round 1 (the case an earlier version got wrong: the resumed session's homing and moves counted in the
stop's seconds) is test_adaptive_run.py's kill test. The starts killed in their first seconds and Ctrl+C between
rounds: test_adaptive_interrupt.py; the repairs of a finished acquisition: test_adaptive_repair.py."""

from __future__ import annotations

import errno
import os

import pytest

from gonio.acquisition.rundir import Journal, last_frames
from tests.gonio.studies.adaptive_cases import (
    SETTINGS,
    assert_same_choices,
    cli,
    events,
    main,
    one_line,
    resume_command,
    snapshot,
)

#: the pilot's frames (round 0; the reference's journal has them)
PILOT_FRAMES = 40


def _journalled_frames(out, k):
    return len(last_frames(Journal(out / f"round-{k:02d}" / "run" / "journal.jsonl").read()))


@pytest.mark.slow
def test_a_kill_a_full_disk_a_device_failure_and_ctrl_c_in_a_fit_and_a_choice_then_resumed_choose_as_uninterrupted(
        adaptive_reference, adaptive_scene, tmp_path, monkeypatch, capsys):
    """One acquisition, stopped seven times and resumed after each: (1) frozen at its 8th frame holding the
    locks, a concurrent --resume is refused (exit 2, one line, nothing written), then it is killed -9 (round 0);
    (2) the disk full at the resumed session's 5th frame; (3) the camera failing at its 5th capture; (4) the
    disk full writing round-00/table.npz; (5) Ctrl+C in the pilot's fit; (6) Ctrl+C in round 1's choice. Each
    exit 1 with one line naming the cause and the resume command (not a bare "interrupted"); (7) resumed, every
    plan, share of rig time, fit, the stop reason and the final table equal the uninterrupted acquisition's.
    Stops decisions made from the rig clock, which counts a resumed session's homing and moves again (a full
    disk in round 0 made round 1 smaller), and a stop that loses or re-counts a step."""
    from gonio.acquisition import engine
    from gonio.studies import adaptiverun

    scene = tmp_path / "scene.toml"  # the acquisition's own: the device failure is written into it, then repaired
    scene.write_text(adaptive_scene.read_text())
    out = tmp_path / "ad"

    # (1) kill -9 in round 0, after a concurrent resume is refused
    p = cli(out, "--scene", str(scene), *SETTINGS, env={"GONIO_CRASH_AT": "frame-written:8:STOP"}, popen=True)
    try:
        _, status = os.waitpid(p.pid, os.WUNTRACED)  # frozen at its 8th frame, holding the locks
        assert os.WIFSTOPPED(status)
        before = snapshot(out)
        assert main("--out", str(out), "--resume") == 2
        assert "in use by another gonio process" in one_line(capsys.readouterr().err)
        assert snapshot(out) == before
    finally:
        p.kill()
        p.wait()
    assert p.returncode == -9
    assert [e["event"] for e in events(out)][-1] == "planned" and events(out)[-1]["round"] == 0
    n = _journalled_frames(out, 0)
    assert 0 < n < 8

    # (2) the disk full at the resumed session's 5th frame
    real, calls = engine.write_dng, []

    def full(frame, path):
        calls.append(path)
        if len(calls) == 5:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(frame, path)

    monkeypatch.setattr(engine, "write_dng", full)
    assert main("--out", str(out), "--resume") == 1
    line = one_line(capsys.readouterr().err)
    assert "No space left on device" in line and resume_command(out) in line
    monkeypatch.undo()  # space freed
    assert events(out)[-1]["event"] == "planned" and n < _journalled_frames(out, 0) < PILOT_FRAMES
    n = _journalled_frames(out, 0)

    # (3) the camera fails at the resumed session's 5th capture
    scene.write_text(adaptive_scene.read_text() + "[faults]\ncamera_error_at_capture = 5\n")
    assert main("--out", str(out), "--resume") == 1
    line = one_line(capsys.readouterr().err)
    assert "did not deliver the frame" in line and resume_command(out) in line
    scene.write_text(adaptive_scene.read_text())  # the rig repaired (the acquisition keeps its scene file)
    assert events(out)[-1]["event"] == "planned" and n < _journalled_frames(out, 0) < PILOT_FRAMES

    # (4) the disk full writing the pilot's table (its frames all taken)
    def full_table(table, path):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(adaptiverun, "write_table", full_table)
    assert main("--out", str(out), "--resume") == 1
    line = one_line(capsys.readouterr().err)
    assert "No space left on device" in line and "round-00/table.npz" in line and resume_command(out) in line
    monkeypatch.undo()
    assert events(out)[-1]["event"] == "planned" and _journalled_frames(out, 0) == PILOT_FRAMES

    # (5) Ctrl+C in the pilot's fit, (6) in round 1's choice
    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(adaptiverun, "fit_table", interrupt)
    assert main("--out", str(out), "--resume") == 1
    line = one_line(capsys.readouterr().err)
    assert "interrupted" in line and resume_command(out) in line
    monkeypatch.undo()
    assert [e["event"] for e in events(out)][-1] == "measured"
    monkeypatch.setattr(adaptiverun, "choose", interrupt)
    assert main("--out", str(out), "--resume") == 1
    line = one_line(capsys.readouterr().err)
    assert "interrupted" in line and resume_command(out) in line
    assert [e["event"] for e in events(out)][-1] == "fitted"
    monkeypatch.undo()

    # (7) resumed to the end
    assert main("--out", str(out), "--resume") == 0, capsys.readouterr().err
    assert_same_choices(adaptive_reference(), out)


@pytest.mark.slow
def test_ctrl_c_in_round_0_then_kill_9_in_round_1_then_resumed_chooses_as_uninterrupted(
        adaptive_reference, adaptive_scene, tmp_path, capsys):
    """Ctrl+C at the pilot's 10th frame (exit 1, one line with the resume command); resumed, killed -9 at round
    1's 2nd frame; resumed again, the acquisition equals the uninterrupted one: a killed round's run resumes
    from its journal, and its killed session's rig time does not change the stop reason. Stops a resume that
    replans a round from a refit of a partial table, re-runs the round's captured frames, counts only the last
    session's rig time, or lets a crash change the next round's share or the stop reason's seconds."""
    out = tmp_path / "ad"
    r = cli(out, "--scene", str(adaptive_scene), *SETTINGS, env={"GONIO_CRASH_AT": "frame-written:10:INT"})
    assert r.returncode == 1 and resume_command(out) in one_line(r.stderr)
    assert events(out)[-1]["event"] == "planned" and events(out)[-1]["round"] == 0
    left = PILOT_FRAMES - _journalled_frames(out, 0)
    assert 0 < left < PILOT_FRAMES
    r = cli(out, "--resume", env={"GONIO_CRASH_AT": f"frame-written:{left + 2}"})  # round 1's 2nd frame
    assert r.returncode == -9, r.stderr
    assert [e["event"] for e in events(out)][-1] == "planned" and events(out)[-1]["round"] == 1
    assert _journalled_frames(out, 1) == 1
    assert main("--out", str(out), "--resume") == 0, capsys.readouterr().err
    assert "stopped after 2 rounds" in capsys.readouterr().out
    whole = adaptive_reference()
    assert_same_choices(whole, out)
    # the killed round's rig time counts its killed session too (the clock restarts at each connect): a resume
    # that counted only its last session would measure round 1 at about half the uninterrupted one's
    measured = [[e["rig_time_s"] for e in events(d) if e["event"] == "measured"] for d in (whole, out)]
    assert measured[1][1] > measured[0][1] * 0.9
