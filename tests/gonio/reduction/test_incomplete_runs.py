"""`gonio reduce` of a run that is not complete (issue 15, item 6): killed
before its `end` line, stopped, with frames missing or damaged, or with an
empty journal. The summary says so and the exit status is 1, with nothing
written (issue 30: a partial table was written before the stop); with
--allow-incomplete the table is written, says so in its metadata, and the exit
status is 0 (it was 0, with at most a warning; an empty journal printed
"median relative standard error nan %")."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.cli.main import main
from gonio.physics.table import read_table
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320

SCENE = ('[scene]\nseed = 4\nmaterial = "gold-ggx"\n[sensor]\nsensitivity = [3.0e5, 3.5e5, 2.5e5]\n')
CAL = {"format": "gonio-calibration", "version": 1, "kind": "radiometric", "rig": "gonio4",
       "k_rgb": [3.0e5, 3.5e5, 2.5e5], "k_stderr": [30.0, 30.0, 30.0]}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A finished six-pose gonio4 run, and the same plan killed (SIGKILL, the
    engine's own crash point) after its fourth pose."""
    d = tmp_path_factory.mktemp("incomplete")
    rig = load_rig(GONIO4_320)
    write_plan(make_plan(rig, PlanOptions("merl-grid", stride=(45, 45, 90), prior="gold-ggx")), d / "plan.json")
    (d / "scene.toml").write_text(SCENE)
    (d / "cal.json").write_text(json.dumps(CAL))
    acquire(AcquireOptions(rig, str(d / "plan.json"), str(d / "done"), scene=str(d / "scene.toml"), quiet=True))
    r = subprocess.run([sys.executable, "-P", "-m", "gonio", "acquire", "--rig", GONIO4_320, "--plan",
                        str(d / "plan.json"), "--out", str(d / "killed"), "--scene", str(d / "scene.toml"), "--quiet"],
                       check=False, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "GONIO_CRASH_AT": "pose-done:4"})
    assert r.returncode == -9, r.stderr  # killed mid-run: no end line
    return d


def metadata(path) -> dict:
    """A .npz table's metadata (read alone: the statistics of a MERL-sized table take a second to decompress)."""
    with np.load(path) as z:
        return json.loads(str(z["metadata"][()]))


def reduce(capsys, run, out, *extra):
    code = main(["reduce", str(run), "-o", str(out), "--quiet", "--calibration", str(run.parent / "cal.json"),
                 *extra])
    o, e = capsys.readouterr()
    return code, o, e


def copy(runs, tmp_path, name="done"):
    shutil.copytree(runs / name, tmp_path / name)
    shutil.copy(runs / "cal.json", tmp_path / "cal.json")
    return tmp_path / name


def test_a_finished_run_is_complete(runs, tmp_path, capsys):
    code, out, err = reduce(capsys, runs / "done", tmp_path / "t.npz")
    assert code == 0 and err == "" and "incomplete" not in out
    meta = metadata(tmp_path / "t.npz")
    assert meta["complete"] is True and "incomplete" not in meta


def test_a_killed_run_is_reduced_but_says_it_is_incomplete(runs, tmp_path, capsys):
    code, out, err = reduce(capsys, runs / "killed", tmp_path / "t.npz")
    assert code == 1
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "incomplete" in err and "no end entry" in err and "--allow-incomplete" in err and "--resume" in err
    assert "incomplete run: its journal has no end entry" in out and "4 poses finished" in out
    assert "not written" in err and list(tmp_path.iterdir()) == []  # a refusal writes nothing
    # accepted on request: exit 0, and the table says it
    code, out, err = reduce(capsys, runs / "killed", tmp_path / "u.npz", "--allow-incomplete")
    assert code == 0 and err == "" and "incomplete run" in out
    meta = metadata(tmp_path / "u.npz")  # what was measured is kept, marked
    assert meta["complete"] is False and "no end entry" in meta["incomplete"]


def test_a_stopped_run_names_why_it_stopped(runs, tmp_path, capsys):
    run = copy(runs, tmp_path)
    lines = (run / "journal.jsonl").read_text().splitlines()
    assert json.loads(lines[-1])["type"] == "end"
    lines[-1] = json.dumps({"type": "stopped", "reason": "interrupted", "rig_time_s": 1.0})
    (run / "journal.jsonl").write_text("\n".join(lines) + "\n")
    code, _, err = reduce(capsys, run, tmp_path / "t.binary")
    assert code == 1 and "stopped before its end (interrupted)" in err and err.count("\n") == 1


@pytest.mark.parametrize("damage", ["missing", "damaged"])
def test_a_finished_run_with_a_frame_missing_or_damaged_is_incomplete(runs, tmp_path, capsys, damage):
    run = copy(runs, tmp_path)
    victim = sorted((run / "frames").iterdir())[2]
    if damage == "missing":
        victim.unlink()
    else:
        victim.write_bytes(victim.read_bytes()[:-64] + b"\0" * 64)
    code, out, err = reduce(capsys, run, tmp_path / "t.binary")  # (the metadata's mark: the killed run's test)
    assert code == 1 and "1 journalled frame missing or damaged" in err and err.count("\n") == 1
    assert f"warning: frames/{victim.name}" in out and "incomplete run: 1 journalled frame" in out
    assert not (tmp_path / "t.binary").exists()
    code, out, err = reduce(capsys, run, tmp_path / "t.binary", "--allow-incomplete")
    assert code == 0 and "a .binary table cannot say so (write .npz to keep the mark)" in out


def test_an_empty_journal_says_nothing_was_captured_not_nan(runs, tmp_path, capsys):
    run = copy(runs, tmp_path)
    (run / "journal.jsonl").write_text("")
    code, out, err = reduce(capsys, run, tmp_path / "t.npz")
    assert code == 1 and "journal is empty" in err and not (tmp_path / "t.npz").exists()
    assert "nan" not in out.lower() and "reduced 0 frames of 0 poses" in out
    assert reduce(capsys, run, tmp_path / "t.npz", "--allow-incomplete")[0] == 0
    t = read_table(tmp_path / "t.npz")
    assert t.metadata["complete"] is False and not np.any(t.count)


def test_a_run_being_written_says_so(runs, tmp_path, capsys):
    """A run another process holds the lock of (acquiring it now) is not
    complete, whatever its journal says so far."""
    from gonio.acquisition import rundir

    if not hasattr(rundir, "lock_run"):
        pytest.skip("this run directory format has no lock")
    run = copy(runs, tmp_path, "killed")
    lock = rundir.lock_run(run)
    try:
        code, _, err = reduce(capsys, run, tmp_path / "t.binary")
    finally:
        lock.release()
    assert code == 1 and "it is being written now (pid" in err and "no end entry" not in err
