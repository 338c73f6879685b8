"""Journal.read on a journal whose last line was cut short: whether it ends in a newline or not, it is the last
line (power lost mid-write) — an error naming --repair-journal, or with repair dropped after a backup — and
never mid-file damage, which is refused even with repair."""

import json

import pytest

from gonio.acquisition.rundir import Journal
from gonio.base.errors import InputError

GOOD = [{"type": "session", "n": 1}, {"type": "pose_done", "pose": 0, "exposures": [0.01, 0.04]}]
CUT = b'{"type": "pose_done", "pose": 1, "expo'


def _journal(tmp_path, tail: bytes) -> Journal:
    path = tmp_path / "journal.jsonl"
    path.write_bytes(b"".join(json.dumps(e).encode() + b"\n" for e in GOOD) + tail)
    return Journal(path)


@pytest.mark.parametrize("tail", [CUT, CUT + b"\n"], ids=["no-newline", "newline"])
def test_a_cut_short_last_line_is_named_and_repaired(tmp_path, tail):
    j = _journal(tmp_path, tail)
    before = j.path.read_bytes()
    with pytest.raises(InputError, match=r"the last line \(3\) is cut short.*--repair-journal"):
        j.read()
    assert j.path.read_bytes() == before  # nothing changed without repair
    assert j.read(repair=True) == GOOD
    assert j.path.with_suffix(".jsonl.bak").read_bytes() == before
    assert j.read() == GOOD  # repaired: whole lines only, and it reads cleanly again
    assert j.path.read_bytes().endswith(b"\n")


def test_damage_before_the_last_line_is_refused_even_with_repair(tmp_path):
    j = _journal(tmp_path, CUT + b"\n" + json.dumps(GOOD[0]).encode() + b"\n")
    before = j.path.read_bytes()
    for repair in (False, True):
        with pytest.raises(InputError, match=r"line 3 is not valid JSON; the journal is damaged"):
            j.read(repair=repair)
    assert j.path.read_bytes() == before and not j.path.with_suffix(".jsonl.bak").exists()


FLY = {"type": "frame", "pose": 0, "exposure": 0, "file": "frames/p00000_e00.dng", "sha256": "a" * 64,
       "data_sha256": "b" * 64, "exposure_s": 0.01, "saturated_fraction": 0.0, "max_signal_dn": 100,
       "rig_time_s": 1.0, "positions": {"light": 10.0, "yaw": 0.0}, "positions_end": {"light": 10.5, "yaw": 0.0},
       "rig_time_end_s": 1.01, "sweep": {"exposure": 0, "frame": 3}, "late_s": 0.0}


def _edit(change):
    e = json.loads(json.dumps(FLY))
    change(e)
    return e


@pytest.mark.parametrize("damage,words", [
    (lambda e: e.pop("positions_end"), "frame positions_end must map each axis"),
    (lambda e: e.update(sweep="x"), "frame sweep must be {exposure, frame}"),
    (lambda e: e["sweep"].update(frame=-1), "frame sweep must be {exposure, frame}"),
    (lambda e: e["positions_end"].update(light=float("nan")), "frame positions_end must map each axis"),
    (lambda e: e["positions"].update(light="10"), "frame positions must map each axis"),
    (lambda e: e["positions_end"].pop("yaw"), "frame positions_end must name the axes its positions name"),
], ids=["no positions_end", "sweep a string", "a negative frame", "a NaN end", "a string position", "an axis lost"])
def test_a_damaged_fly_frame_line_is_refused_naming_it(tmp_path, damage, words):
    """The fault campaign's find: a fly frame line without positions_end was a KeyError traceback in
    gonio reduce (the reducer's geometry reads both stamps) and was accepted by acquire --resume, as was a
    sweep of "x". The journal's reader refuses them, for every reader at once."""
    path = tmp_path / "journal.jsonl"
    path.write_text(json.dumps(GOOD[0]) + "\n" + json.dumps(FLY) + "\n")
    assert Journal(path).read()[1] == FLY
    path.write_text(json.dumps(GOOD[0]) + "\n" + json.dumps(_edit(damage)) + "\n")
    with pytest.raises(InputError, match=r"line 2: " + words.replace("{", r"\{").replace("}", r"\}")):
        Journal(path).read()


def test_each_line_carries_a_checksum_of_its_content_and_reads_back_as_written(tmp_path):
    """Journal.append writes each line's CRC-32 beside it and read gives the entries back without it, floats bit
    for bit (shortest-repr JSON round-trips); a line without one (a journal from before decision 0039) is read
    as it is. Stops a checksum over text the reader does not rebuild (unsorted keys, the checksum included):
    every line of every run would be refused."""
    j = Journal(tmp_path / "journal.jsonl")
    entries = [GOOD[0], {**FLY, "positions": {"light": 0.1 + 0.2, "yaw": -1e-300}, "note": "ŝ"}, GOOD[1]]
    for e in entries:
        j.append(e)
    assert all('"crc32": ' in line for line in j.path.read_text().splitlines())
    assert j.read() == entries
    with open(j.path, "a") as f:
        f.write(json.dumps(GOOD[1]) + "\n")  # no checksum
    assert j.read() == [*entries, GOOD[1]]


@pytest.mark.parametrize("edit", [
    lambda e: e["positions"].update(light=e["positions"]["light"] + 1.0),   # the fault campaign's hand edit
    lambda e: e["positions_end"].update(light=10.500000000000002),         # one ulp: a flipped low bit
    lambda e: e.update(exposure_s=0.02),
    lambda e: e.update(crc32="00000000"),
], ids=["a position moved 1 deg", "an end moved 1 ulp", "an exposure changed", "the checksum changed"])
def test_a_line_whose_content_no_longer_matches_its_checksum_is_refused_naming_it(tmp_path, edit):
    """The fault campaign's last find (issue 30): a fly frame's journalled positions moved by 1° by hand were
    accepted by --resume and would have been reduced as geometry nobody measured; the frame's file checksum
    cannot see it (the positions are not in the file). Every reader of the journal refuses the line, naming it
    and how to go on; nothing is written."""
    j = Journal(tmp_path / "journal.jsonl")
    j.append(GOOD[0])
    j.append(FLY)
    lines = j.path.read_text().splitlines()
    e = json.loads(lines[1])
    edit(e)
    j.path.write_text(lines[0] + "\n" + json.dumps(e, sort_keys=True) + "\n")
    before = j.path.read_bytes()
    for repair in (False, True):
        with pytest.raises(InputError, match=r"line 2: its content does not match its checksum .*delete it \(a "
                                             r"deleted frame line's frame is captured again by --resume\)"):
            j.read(repair=repair)
    assert j.path.read_bytes() == before and not j.path.with_suffix(".jsonl.bak").exists()
