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
