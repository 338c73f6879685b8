"""The acquisition engine: journal and manifest, resume after SIGKILL and
Ctrl+C at exact points (bit-identical runs), injected device faults, bad input."""

import hashlib
import json
import os
import subprocess
import sys

import pytest

from gonio.acquisition.engine import AcquireOptions, RunStopped, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import Journal, run_digest
from gonio.base.errors import InputError
from gonio.cli.main import main
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320

SCENE = """
[scene]
seed = 4
material = "gold-ggx"
[sensor]
sensitivity = [3.0e5, 3.5e5, 2.5e5]
[effects.shot_noise]
[effects.read_noise]
"""


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A small gonio4 plan and an uninterrupted reference run of it."""
    d = tmp_path_factory.mktemp("acq")
    plan = make_plan(load_rig(GONIO4_320), PlanOptions("merl-grid", stride=(30, 30, 60), prior="gold-ggx"))
    write_plan(plan, d / "plan.json")
    (d / "scene.toml").write_text(SCENE)
    ref = d / "ref"
    acquire(AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(ref), scene=str(d / "scene.toml"), quiet=True))
    return d, plan, run_digest(ref)


def run_cli(d, out, *extra, env=None, scene=True):
    cmd = [sys.executable, "-P", "-m", "gonio", "acquire", "--rig", GONIO4_320, "--plan", str(d / "plan.json"),
           "--out", str(out), "--quiet", *extra]
    if scene:
        cmd += ["--scene", str(d / "scene.toml")]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, env={**os.environ, **(env or {})})


def test_a_run_writes_frames_journal_and_manifest(small):
    d, plan, digest = small
    ref = d / "ref"
    m = json.loads((ref / "manifest.json").read_text())
    assert m["format"] == "gonio-run" and m["rig"]["spec"] == GONIO4_320 and m["scene"]["sha256"]
    assert m["plan_sha256"] and m["ended"]["rig_time_s"] > 0 and m["gonio_version"] and m["calibration"] == []
    entries = Journal(ref / "journal.jsonl").read()
    frames = [e for e in entries if e["type"] == "frame"]
    assert len(frames) >= plan["estimate"]["frames"] and entries[-1]["type"] == "end"
    assert {e["pose"] for e in entries if e["type"] == "pose_done"} == set(range(len(plan["poses"])))
    for e in frames:
        # the journalled checksum is that of the file's bytes on disk (a check of its length alone passed a
        # checksum of the raw array, or of anything else 64 hex digits long)
        assert e["sha256"] == hashlib.sha256((ref / e["file"]).read_bytes()).hexdigest()
    # frames come in the plan's order
    assert [e["pose"] for e in entries if e["type"] == "pose_done"] == plan["order"]


@pytest.mark.slow
@pytest.mark.parametrize("point", ["frame-written:2", "journal-appended:5", "pose-done:3"])
def test_sigkill_at_any_point_then_resume_gives_the_identical_run(small, tmp_path, point):
    d, plan, digest = small
    out = tmp_path / "run"
    r = run_cli(d, out, env={"GONIO_CRASH_AT": point})
    assert r.returncode == -9  # killed, mid-run
    assert 0 < len(run_digest(out)) < len(digest)
    r = run_cli(d, out, "--resume")
    assert r.returncode == 0, r.stderr
    assert run_digest(out) == digest
    # nothing duplicated: one file and one journal entry per frame (nothing captured twice)
    files = sorted(p.name for p in (out / "frames").iterdir())
    assert len(files) == len(digest) and not any(n.startswith(".") for n in files)
    frame_lines = [e for e in Journal(out / "journal.jsonl").read() if e["type"] == "frame"]
    assert len(frame_lines) == len(digest)


@pytest.mark.slow
def test_a_kill_during_the_resume_then_another_resume_gives_the_identical_run(small, tmp_path):
    """Kill-anywhere includes the resume itself: killed mid-run, then killed
    again while resuming (each session counts its own crash points), then
    resumed to the end — the run is the uninterrupted one, frame for frame."""
    d, plan, digest = small
    out = tmp_path / "run"
    assert run_cli(d, out, env={"GONIO_CRASH_AT": "journal-appended:3"}).returncode == -9
    first = len(run_digest(out))
    assert run_cli(d, out, "--resume", env={"GONIO_CRASH_AT": "frame-written:2"}).returncode == -9
    assert first < len(run_digest(out)) < len(digest)  # the resume wrote frames before it was killed
    r = run_cli(d, out, "--resume")
    assert r.returncode == 0, r.stderr
    assert run_digest(out) == digest
    frame_lines = [e for e in Journal(out / "journal.jsonl").read() if e["type"] == "frame"]
    assert len({(e["pose"], e["exposure"]) for e in frame_lines}) == len(digest)
    assert not any(p.name.startswith(".") for p in (out / "frames").iterdir())  # the killed write's temporary is gone


@pytest.mark.slow
def test_ctrl_c_finishes_the_frame_stops_and_resumes(small, tmp_path):
    d, plan, digest = small
    out = tmp_path / "run"
    r = run_cli(d, out, env={"GONIO_CRASH_AT": "journal-appended:4:INT"})
    assert r.returncode == 1
    assert "interrupted" in r.stderr and "--resume" in r.stderr and r.stderr.count("\n") == 1
    entries = Journal(out / "journal.jsonl").read()
    assert entries[-1]["type"] == "stopped" and sum(e["type"] == "frame" for e in entries) == 4
    assert run_cli(d, out, "--resume").returncode == 0
    assert run_digest(out) == digest


def test_a_damaged_frame_is_captured_again(small, tmp_path):
    d, plan, digest = small
    out = tmp_path / "run"
    opt = AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(out), scene=str(d / "scene.toml"), quiet=True)
    acquire(opt)
    victim = out / [e for e in Journal(out / "journal.jsonl").read() if e["type"] == "frame"][1]["file"]
    victim.write_bytes(victim.read_bytes()[:-100] + b"\0" * 100)
    opt.resume = True
    lines = acquire(opt)
    assert "1 recaptured" in lines[0]
    assert run_digest(out) == digest


@pytest.mark.parametrize(
    "faults, words",
    [
        ('stall_axis = "yaw"\nstall_at_move = 3', "did not finish"),
        ('readback_axis = "tilt"\nreadback_offset_deg = 0.5\nreadback_at_move = 2', "read-back"),
        ("camera_error_at_capture = 4", "did not deliver the frame"),
    ],
)
def test_injected_faults_stop_cleanly_and_the_run_resumes(small, tmp_path, faults, words):
    d, plan, digest = small
    bad = tmp_path / "faulty.toml"
    bad.write_text(SCENE + "[faults]\n" + faults + "\n")
    out = tmp_path / "run"
    opt = AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(out), scene=str(bad), quiet=True)
    with pytest.raises(RunStopped, match=words) as e:
        acquire(opt)
    assert "resume with" in str(e.value)
    entries = Journal(out / "journal.jsonl").read()  # consistent: every line whole
    assert entries[-1]["type"] == "stopped"
    opt.scene, opt.resume = str(d / "scene.toml"), True  # the rig, repaired
    acquire(opt)
    assert run_digest(out) == digest
    sessions = json.loads((out / "manifest.json").read_text())["sessions"]
    assert sessions[0]["scene"]["path"] == str(bad) and sessions[1]["scene"]["path"] == str(d / "scene.toml")


def test_bad_run_directories_and_journals(small, tmp_path, capsys):
    d, plan, digest = small
    base = ["acquire", "--rig", GONIO4_320, "--plan", str(d / "plan.json"), "--quiet", "--scene", str(d / "scene.toml")]
    # not a run directory
    (tmp_path / "x").mkdir()
    assert main(base + ["--out", str(tmp_path / "x"), "--resume"]) == 2
    assert "not a run directory" in capsys.readouterr().err
    # an existing, non-empty directory without --resume
    (tmp_path / "x" / "f").write_text("keep me")
    assert main(base + ["--out", str(tmp_path / "x")]) == 2
    assert "not empty" in capsys.readouterr().err and (tmp_path / "x" / "f").read_text() == "keep me"
    # a run of another plan
    other = make_plan(load_rig(GONIO4_320), PlanOptions("merl-grid", stride=(45, 45, 90)))
    write_plan(other, tmp_path / "other.json")
    ref_copy = tmp_path / "refcopy"
    import shutil

    shutil.copytree(d / "ref", ref_copy)
    before = sorted((p.name, p.stat().st_size) for p in ref_copy.rglob("*"))
    assert main(["acquire", "--rig", GONIO4_320, "--plan", str(tmp_path / "other.json"), "--out", str(ref_copy),
                 "--resume", "--quiet"]) == 2
    assert "belongs to another plan" in capsys.readouterr().err
    # a journal with a cut-short last line
    j = ref_copy / "journal.jsonl"
    j.write_bytes(j.read_bytes() + b'{"type": "fra')
    before = sorted((p.name, p.stat().st_size) for p in ref_copy.rglob("*"))
    assert main(base + ["--out", str(ref_copy), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "cut short" in err and "--repair-journal" in err and err.count("\n") == 1
    assert sorted((p.name, p.stat().st_size) for p in ref_copy.rglob("*")) == before  # nothing changed
    assert main(base + ["--out", str(ref_copy), "--resume", "--repair-journal"]) == 0
    assert (ref_copy / "journal.jsonl.bak").is_file()
    assert run_digest(ref_copy) == digest


def test_plan_pose_outside_limits_and_dry_run(small, tmp_path, capsys):
    d, plan, digest = small
    bad = json.loads((d / "plan.json").read_text())
    bad["poses"][0]["axes"]["tilt"] = 120.0
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    assert main(["acquire", "--rig", GONIO4_320, "--plan", str(tmp_path / "bad.json"), "--out",
                 str(tmp_path / "run"), "--quiet"]) == 2
    assert "poses[0]" in capsys.readouterr().err and not (tmp_path / "run").exists()
    assert main(["acquire", "--rig", GONIO4_320, "--plan", str(d / "plan.json"), "--out", str(tmp_path / "run"),
                 "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "rig time" in out and "nothing moved" in out and not (tmp_path / "run").exists()
    with pytest.raises(InputError, match="for rig 'gonio4', not 'sphere'"):
        acquire(AcquireOptions(load_rig("sim:sphere"), str(d / "plan.json"), str(tmp_path / "r2"), quiet=True))


def test_resuming_a_finished_run_moves_and_writes_nothing(small, tmp_path):
    d, plan, digest = small
    import shutil

    out = tmp_path / "done"
    shutil.copytree(d / "ref", out)
    lines = acquire(AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(out), scene=str(d / "scene.toml"),
                                   quiet=True, resume=True))
    assert "0 frames written this session" in lines[0]
    m = json.loads((out / "manifest.json").read_text())
    last = m["sessions"][-1]
    assert last["ended"]["rig_time_s"] == last["started"]["rig_time_s"]  # no move, no exposure
