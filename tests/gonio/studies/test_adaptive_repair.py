"""gonio acquire --adaptive --resume of a finished acquisition (issue 30, items 11, 12; decisions 0036, 0037):
it verifies the acquisition as the engine's resume verifies a run, repairing what can be made again exactly and
refusing, with nothing written, what cannot. Each test copies the uninterrupted acquisition (the
``adaptive_reference`` fixture, conftest.py) and damages the copy."""

from __future__ import annotations

import json
import shutil

import pytest

from gonio.acquisition.rundir import Journal, frame_problem, last_frames
from gonio.physics.table import read_table
from gonio.studies.adaptiverun import table_digest
from tests.gonio.studies.adaptive_cases import main, one_line, snapshot


@pytest.fixture(scope="module")
def finished(adaptive_reference):
    """The uninterrupted acquisition (never written: each test copies it) and what the repaired copies must
    equal, read once for the module: each round's frames (keys), model, scene, plan (but for its time) and table
    digest; the final table's digest; the calibration."""
    whole = adaptive_reference()
    rounds = []
    for k in (0, 1):
        rw = whole / f"round-{k:02d}"
        rounds.append({"frames": last_frames(Journal(rw / "run" / "journal.jsonl").read()).keys(),
                       "material": (rw / "material.toml").read_bytes(), "scene": (rw / "scene.toml").read_bytes(),
                       "plan": {**json.loads((rw / "plan.json").read_bytes()), "created": 0},
                       "table": _table(rw / "table.npz")})
    return {"dir": whole, "rounds": rounds, "table": _table(whole / "table.npz"),
            "calibration": (whole / "calibration.json").read_bytes()}


def _table(path):
    return path.read_bytes(), table_digest(read_table(path))


def _same_statistics(path, want):
    """The table's statistics are the reference's (its digest; the same bytes have the same digest, and reading a
    table back costs a second, so the file is read as a table only when its bytes differ)."""
    data, digest = want
    return path.read_bytes() == data or table_digest(read_table(path)) == digest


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


#: the damages whose repaired acquisition is resumed once more (it must find nothing to do and write nothing):
#: one repaired by taking frames again, one by reducing tables again, one by planning (and measuring) a round again
RESUMED_AGAIN = {"a frame flipped", "round tables swapped", "round-01 deleted"}


@pytest.mark.slow
@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_resume_of_a_finished_acquisition_repairs_its_damage(finished, tmp_path, capsys, damage):
    """--resume of a finished acquisition verifies it as the engine's resume verifies a run: each damage is
    repaired (frames taken again, tables reduced again, models fitted again, plans restored or planned again,
    the measured calibration restored from a run's copy, temporaries removed), said in a line, and the files
    are the uninterrupted acquisition's again. Stops a resume that says "stopped already" over damage. A
    repair by frames, by a reduction and by planning is resumed again: it finds nothing to do, writes nothing."""
    out = tmp_path / "ad"
    shutil.copytree(finished["dir"], out)
    DAMAGE[damage](out)
    assert main("--out", str(out), "--resume") == 0, capsys.readouterr().err
    said = capsys.readouterr().out
    assert ("repaired" in said or "removed" in said) and "stopped already" in said
    # as the uninterrupted acquisition: every frame verifies, every file its bytes (a plan planned again: but for
    # its time), every table its statistics; no temporary is left
    for k, want in enumerate(finished["rounds"]):
        rd = out / f"round-{k:02d}"
        frames = last_frames(Journal(rd / "run" / "journal.jsonl").read())
        assert frames.keys() == want["frames"]
        assert all(frame_problem(rd / "run", e) is None for e in frames.values())
        assert (rd / "material.toml").read_bytes() == want["material"]
        assert (rd / "scene.toml").read_bytes() == want["scene"]
        assert {**json.loads((rd / "plan.json").read_bytes()), "created": 0} == want["plan"]
        assert _same_statistics(rd / "table.npz", want["table"])
    assert _same_statistics(out / "table.npz", finished["table"])
    assert (out / "calibration.json").read_bytes() == finished["calibration"]
    assert sorted(p.name for p in out.rglob(".*") if p.name != ".lock") == []
    if damage not in RESUMED_AGAIN:
        return
    # and repaired once: resumed again, it finds nothing to do and writes nothing
    before = snapshot(out)
    assert main("--out", str(out), "--resume") == 0
    said = capsys.readouterr().out
    assert "stopped already" in said and "repaired" not in said and snapshot(out) == before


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
    shutil.copytree(finished["dir"], out)
    make, words = REFUSED[damage]
    make(out)
    before = snapshot(out)
    assert main("--out", str(out), "--resume") == 2
    assert words in one_line(capsys.readouterr().err)
    assert snapshot(out) == before
