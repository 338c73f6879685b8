"""gonio acquire --adaptive stopped and resumed (issue 30, items 9–13; decisions 0036, 0037): whatever stops an
acquisition — kill -9, Ctrl+C, a full disk, a device failure, a concurrent resume refused — the resumed one makes
the choices an uninterrupted one makes; a start killed in its first seconds is started again or resumed; --resume
of a finished acquisition verifies it, repairing what can be made again exactly and refusing, with nothing
written, what cannot; Ctrl+C between rounds and during a fit or a choice stops with the resume command.

The acquisition: gold-ggx on the 320 × 240 gonio4, the pilot (21 poses, 38 s) and one round of 2 poses in the
5 s its 43 s budget leaves — about 17 s of compute, made once for the module and copied by the damage tests."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

from gonio.acquisition.rundir import Journal, frame_problem, last_frames
from gonio.physics.table import read_table
from gonio.rigs.rigfile import load_rig
from gonio.studies.adaptiverun import AdaptiveOptions, run_adaptive, table_digest
from tests.helpers import GONIO4_320, NOISY_SCENE

OPT = AdaptiveOptions(0.08, budget_s=43.0, model="ggx-conductor")
SETTINGS = ("--target-error", "0.08", "--budget", "43", "--model", "ggx-conductor")


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "scene.toml"
    path.write_text(NOISY_SCENE.format(seed=1, material="gold-ggx"))
    return path


@pytest.fixture(scope="module")
def finished(tmp_path_factory, scene):
    """An uninterrupted acquisition, finished (the reference; damage tests copy it)."""
    out = tmp_path_factory.mktemp("whole") / "ad"
    rec = run_adaptive(load_rig(GONIO4_320), out, OPT, scene=str(scene))
    assert len(rec["rounds"]) == 2 and "budget" in rec["stopped"]
    return out


def _events(out):
    return [json.loads(x) for x in (out / "journal.jsonl").read_text().splitlines() if x.strip()]


def _main(*args):
    from gonio.cli.main import main

    return main(["acquire", "--adaptive", "--rig", GONIO4_320, "--quiet", *args])


def _cli(out, *extra, env=None, popen=False):
    cmd = [sys.executable, "-P", "-m", "gonio", "acquire", "--adaptive", "--rig", GONIO4_320, "--out", str(out),
           "--quiet", *extra]
    env = {**os.environ, "PYTHONPATH": os.getcwd(), **(env or {})}
    if popen:
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)


def _snapshot(out):
    """Every file's bytes (a lock file's name only: a refused command may rewrite who last held it, 0024)."""
    return {str(p.relative_to(out)): (b"" if p.name == ".lock" else p.read_bytes())
            for p in sorted(out.rglob("*")) if p.is_file()}


def _one_line(text):
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


def _resume_command(out):
    return f"gonio acquire --adaptive --rig {GONIO4_320} --out {out} --resume"


def _assert_same_choices(whole, out):
    """The resumed acquisition's every decision, and what it measured, equal the uninterrupted one's."""
    a, b = _events(whole), _events(out)
    for kind in ("planned", "measured", "fitted"):
        ea, eb = [e for e in a if e["event"] == kind], [e for e in b if e["event"] == kind]
        assert len(ea) == len(eb), kind
        for x, y in zip(ea, eb):
            for key in ("poses", "estimate_s", "budget_s", "predicted_after", "chosen", "counted_s", "table_digest",
                        "family", "x", "predicted", "material_sha256"):
                assert x.get(key) == y.get(key), (kind, x["round"], key)
    sa, sb = [e for e in a if e["event"] == "stopped"], [e for e in b if e["event"] == "stopped"]
    assert [e["why"] for e in sa] == [e["why"] for e in sb] and len(sb) == 1
    for k in range(len([e for e in a if e["event"] == "planned"])):
        pa, pb = (json.loads((d / f"round-{k:02d}" / "plan.json").read_bytes()) for d in (whole, out))
        assert pa["poses"] == pb["poses"] and pa["order"] == pb["order"]
        assert (whole / f"round-{k:02d}" / "material.toml").read_bytes() == \
            (out / f"round-{k:02d}" / "material.toml").read_bytes()
    ta, tb = read_table(whole / "table.npz"), read_table(out / "table.npz")
    assert np.array_equal(ta.count, tb.count) and np.array_equal(ta.mean, tb.mean)


# ------------------------------------------------------------------ item 10
def _kill_in_round_0_after_a_concurrent_resume_is_refused(out, scene, monkeypatch, capsys):
    p = _cli(out, "--scene", str(scene), *SETTINGS, env={"GONIO_CRASH_AT": "frame-written:10:STOP"}, popen=True)
    try:
        _, status = os.waitpid(p.pid, os.WUNTRACED)  # frozen at its 10th frame, holding the locks
        assert os.WIFSTOPPED(status)
        before = _snapshot(out)
        assert _main("--out", str(out), "--resume") == 2
        assert "in use by another gonio process" in _one_line(capsys.readouterr().err)
        assert _snapshot(out) == before
    finally:
        p.kill()
        p.wait()


def _kill_in_round_1(out, scene, monkeypatch, capsys):
    r = _cli(out, "--scene", str(scene), *SETTINGS, env={"GONIO_CRASH_AT": "frame-written:42"})  # round 0: 40
    assert r.returncode == -9, r.stderr
    assert [e["event"] for e in _events(out)][-1] == "planned" and _events(out)[-1]["round"] == 1


def _ctrl_c_in_round_0(out, scene, monkeypatch, capsys):
    r = _cli(out, "--scene", str(scene), *SETTINGS, env={"GONIO_CRASH_AT": "frame-written:10:INT"})
    assert r.returncode == 1 and _resume_command(out) in _one_line(r.stderr)


def _full_disk_in_round_0(out, scene, monkeypatch, capsys):
    from gonio.acquisition import engine

    real, calls = engine.write_dng, []

    def full(frame, path):
        calls.append(path)
        if len(calls) == 10:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(frame, path)

    monkeypatch.setattr(engine, "write_dng", full)
    assert _main("--out", str(out), "--scene", str(scene), *SETTINGS) == 1
    line = _one_line(capsys.readouterr().err)
    assert "No space left on device" in line and _resume_command(out) in line
    monkeypatch.undo()  # space freed


def _full_disk_writing_a_table(out, scene, monkeypatch, capsys):
    from gonio.studies import adaptiverun

    def full(table, path):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(adaptiverun, "write_table", full)
    assert _main("--out", str(out), "--scene", str(scene), *SETTINGS) == 1
    line = _one_line(capsys.readouterr().err)
    assert "No space left on device" in line and "round-00/table.npz" in line and _resume_command(out) in line
    monkeypatch.undo()


def _device_failure_in_round_0(out, scene, monkeypatch, capsys):
    faulty = out.parent / "faulty.toml"
    faulty.write_text(scene.read_text() + "[faults]\ncamera_error_at_capture = 10\n")
    assert _main("--out", str(out), "--scene", str(faulty), *SETTINGS) == 1
    line = _one_line(capsys.readouterr().err)
    assert "did not deliver the frame" in line and _resume_command(out) in line
    faulty.write_text(scene.read_text())  # the rig repaired (the acquisition keeps its scene file)


@pytest.mark.slow
@pytest.mark.parametrize("stop", [_kill_in_round_0_after_a_concurrent_resume_is_refused, _kill_in_round_1,
                                  _ctrl_c_in_round_0, _full_disk_in_round_0, _full_disk_writing_a_table,
                                  _device_failure_in_round_0], ids=lambda f: f.__name__.strip("_"))
def test_a_stopped_and_resumed_acquisition_chooses_as_an_uninterrupted_one(finished, scene, tmp_path, monkeypatch,
                                                                           capsys, stop):
    """Each stop, then --resume: every plan, share of rig time, fit, the stop reason and the final table equal
    the uninterrupted acquisition's. Stops decisions made from the rig clock, which counts the resumed
    session's homing and move again (a full disk in round 0 made round 1 smaller; a kill in round 1 changed the
    stop reason's seconds)."""
    out = tmp_path / "ad"
    stop(out, scene, monkeypatch, capsys)
    assert _main("--out", str(out), "--resume") == 0, capsys.readouterr().err
    _assert_same_choices(finished, out)


# ------------------------------------------------------------------ item 13
@pytest.mark.slow
def test_ctrl_c_between_rounds_stops_with_the_resume_command(scene, tmp_path):
    """SIGINT at the pilot's last pose: the engine finishes its run (nothing is left to stop), and the
    acquisition stops there — exit 1, one line with the resume command — instead of running round 1."""
    out = tmp_path / "ad"
    r = _cli(out, "--scene", str(scene), *SETTINGS, env={"GONIO_CRASH_AT": "pose-done:21:INT"})
    assert r.returncode == 1, r.stderr
    assert "interrupted" in _one_line(r.stderr) and _resume_command(out) in r.stderr
    assert not (out / "round-01").exists()
    assert [e["event"] for e in _events(out)] == ["calibrated", "planned"]


@pytest.mark.slow
def test_ctrl_c_during_a_fit_or_a_choice_stops_with_the_resume_command(finished, scene, tmp_path, monkeypatch,
                                                                        capsys):
    """Ctrl+C in the pilot's fit, then (resumed) in round 1's choice: each exit 1 and one line with the resume
    command, not a bare "interrupted"; resumed again, the acquisition equals the uninterrupted one."""
    from gonio.studies import adaptiverun

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    out = tmp_path / "ad"
    monkeypatch.setattr(adaptiverun, "fit_table", interrupt)
    assert _main("--out", str(out), "--scene", str(scene), *SETTINGS) == 1
    line = _one_line(capsys.readouterr().err)
    assert "interrupted" in line and _resume_command(out) in line
    monkeypatch.undo()
    monkeypatch.setattr(adaptiverun, "choose", interrupt)
    assert _main("--out", str(out), "--resume") == 1
    assert _resume_command(out) in _one_line(capsys.readouterr().err)
    assert [e["event"] for e in _events(out)][-1] == "fitted"
    monkeypatch.undo()
    assert _main("--out", str(out), "--resume") == 0
    _assert_same_choices(finished, out)


# ------------------------------------------------------------------- item 9
@pytest.mark.parametrize("how", ["again", "resume"])
def test_a_start_killed_in_its_first_seconds_is_started_again_or_resumed(scene, tmp_path, capsys, how):
    """A kill in the first seconds left a stale lock (its process is dead: nobody holds the flock) and the white
    reference's staging folder: the same command starts it (or --resume with the settings), nothing deleted by
    hand. The target is the pilot's, so that it stops there."""
    out = tmp_path / "ad"
    (out / ".calibration.json.partial" / "calibration.frames").mkdir(parents=True)
    (out / ".calibration.json.partial" / "calibration.frames" / "reference-00.dng").write_bytes(b"half")
    (out / ".lock").write_text('{"pid": 999999999, "host": "h", "since": "2020"}\n')
    args = ["--out", str(out), "--scene", str(scene), "--target-error", "0.5", "--model", "ggx-conductor"]
    assert _main(*args, *(["--resume"] if how == "resume" else [])) == 0, capsys.readouterr().err
    assert "at the target" in _events(out)[-1]["why"] and not (out / ".calibration.json.partial").exists()


def test_resume_of_a_start_killed_before_its_settings_says_to_start_it_again(tmp_path, capsys):
    out = tmp_path / "ad"
    (out / ".calibration.json.partial").mkdir(parents=True)
    (out / ".lock").write_text("")
    before = _snapshot(out)
    assert _main("--out", str(out), "--resume") == 2
    assert "start it again: give --target-error" in _one_line(capsys.readouterr().err)
    assert _snapshot(out) == before


def test_a_start_killed_during_its_white_reference_is_resumed(scene, tmp_path, monkeypatch, capsys):
    """Stopped while measuring the white reference (after adaptive.json): --resume measures it and goes on."""
    from gonio.calibration import white

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    out = tmp_path / "ad"
    monkeypatch.setattr(white, "measure_white_reference", interrupt)
    assert _main("--out", str(out), "--scene", str(scene), "--target-error", "0.5", "--model", "ggx-conductor") == 1
    assert _resume_command(out) in _one_line(capsys.readouterr().err)
    monkeypatch.undo()
    assert _main("--out", str(out), "--resume") == 0, capsys.readouterr().err
    assert "at the target" in _events(out)[-1]["why"]


# ------------------------------------------------------------ items 11, 12
def _swap(a, b):
    da, db = a.read_bytes(), b.read_bytes()
    a.write_bytes(db)
    b.write_bytes(da)


def _flip(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _edit_k(path):
    doc = json.loads(path.read_text())
    doc["k_rgb"] = [x * 1.1 for x in doc["k_rgb"]]
    path.write_text(json.dumps(doc))


def _temporaries(out):
    (out / ".table.npz.x1y2z3.tmp").write_bytes(b"half")
    (out / "round-01" / ".plan.json.abcdefgh.tmp").write_bytes(b"half")
    (out / "round-00" / "run" / "frames" / ".p00001_e00.abcd1234.dng").write_bytes(b"half")
    (out / ".calibration.json.partial").mkdir()


DAMAGE = {
    "table.npz garbage": lambda out: (out / "table.npz").write_bytes(b"garbage"),
    "round-01 deleted": lambda out: shutil.rmtree(out / "round-01"),
    "a frame flipped": lambda out: _flip(out / "round-00" / "run" / "frames" / "p00003_e00.dng"),
    "a frame deleted": lambda out: (out / "round-01" / "run" / "frames" / "p00000_e00.dng").unlink(),
    "round tables swapped": lambda out: _swap(out / "round-00" / "table.npz", out / "round-01" / "table.npz"),
    "round plans swapped": lambda out: _swap(out / "round-00" / "plan.json", out / "round-01" / "plan.json"),
    "round materials swapped": lambda out: _swap(out / "round-00" / "material.toml", out / "round-01" / "material.toml"),
    "calibration K changed": lambda out: _edit_k(out / "calibration.json"),
    "temporaries left": _temporaries,
    # the fault campaign's find: a round's scene reseeded after the round was kept without a word
    "a round's scene reseeded": lambda out: (out / "round-01" / "scene.toml").write_text(
        (out / "round-01" / "scene.toml").read_text().replace("seed = ", "seed = 9", 1)),
}


@pytest.mark.slow
@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_resume_of_a_finished_acquisition_repairs_its_damage(finished, tmp_path, capsys, damage):
    """--resume of a finished acquisition verifies it as the engine's resume verifies a run: each damage is
    repaired (frames taken again, tables reduced again, models fitted again, plans restored or planned again,
    the measured calibration restored from a run's copy, temporaries removed), said in a line, and the files
    are the uninterrupted acquisition's again. Stops a resume that says "stopped already" over damage."""
    out = tmp_path / "ad"
    shutil.copytree(finished, out)
    DAMAGE[damage](out)
    assert _main("--out", str(out), "--resume") == 0, capsys.readouterr().err
    said = capsys.readouterr().out
    assert ("repaired" in said or "removed" in said) and "stopped already" in said
    # as the uninterrupted acquisition: every frame verifies, every file its bytes (a plan planned again: but for
    # its time), every table its statistics; no temporary is left
    for k in (0, 1):
        rd, rw = out / f"round-{k:02d}", finished / f"round-{k:02d}"
        frames = last_frames(Journal(rd / "run" / "journal.jsonl").read())
        assert frames.keys() == last_frames(Journal(rw / "run" / "journal.jsonl").read()).keys()
        assert all(frame_problem(rd / "run", e) is None for e in frames.values())
        assert (rd / "material.toml").read_bytes() == (rw / "material.toml").read_bytes()
        assert (rd / "scene.toml").read_bytes() == (rw / "scene.toml").read_bytes()
        pa, pb = (json.loads((d / "plan.json").read_bytes()) for d in (rd, rw))
        assert {**pa, "created": 0} == {**pb, "created": 0}
        assert table_digest(read_table(rd / "table.npz")) == table_digest(read_table(rw / "table.npz"))
    assert table_digest(read_table(out / "table.npz")) == table_digest(read_table(finished / "table.npz"))
    assert (out / "calibration.json").read_bytes() == (finished / "calibration.json").read_bytes()
    assert sorted(p.name for p in out.rglob(".*") if p.name != ".lock") == []
    # and repaired once: resumed again, it finds nothing to do and writes nothing
    before = _snapshot(out)
    assert _main("--out", str(out), "--resume") == 0
    said = capsys.readouterr().out
    assert "stopped already" in said and "repaired" not in said and _snapshot(out) == before


REFUSED = {
    "journal.jsonl deleted": (lambda out: (out / "journal.jsonl").unlink(), "journal.jsonl: is missing"),
    "a plan and its run's copy swapped": (
        lambda out: (_swap(out / "round-00" / "plan.json", out / "round-01" / "plan.json"),
                     _swap(out / "round-00" / "run" / "plan.json", out / "round-01" / "run" / "plan.json")),
        "round-00/plan.json: changed since round 0 was planned"),
}


@pytest.mark.slow
@pytest.mark.parametrize("damage", sorted(REFUSED))
def test_resume_of_a_finished_acquisition_refuses_what_it_cannot_repair_writing_nothing(finished, tmp_path, capsys,
                                                                                       damage):
    """A journal deleted (item 12: it wrote a new journal and overwrote round-00/plan.json before refusing), a
    plan whose run's copy is gone too: one line naming the damage, exit 2, nothing written."""
    out = tmp_path / "ad"
    shutil.copytree(finished, out)
    make, words = REFUSED[damage]
    make(out)
    before = _snapshot(out)
    assert _main("--out", str(out), "--resume") == 2
    assert words in _one_line(capsys.readouterr().err)
    assert _snapshot(out) == before
