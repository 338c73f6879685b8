"""The two rules every calibration follows (issue 14, decision 0020): an
estimate within 2σ of nominal keeps the nominal value (the others refitted
with it held), and the side files are staged and left only by a calibration
that is written."""

from pathlib import Path

import numpy as np
import pytest

from gonio.calibration.nominal import keep_nominal
from gonio.calibration.sidefiles import SideFiles, relative_to_document, resolve


def test_keep_nominal_holds_the_insignificant_and_refits_the_rest():
    calls = []

    def refit(free):
        calls.append(free.tolist())
        # a correlated fit: with the first held, the second moves
        return np.where(free, [9.0, 4.5, 0.0], 0.0)

    d, held = keep_nominal([0.5, 5.0, 3.0], [1.0, 1.0, 1.0], refit)
    # 0.5σ held; then 0.0 of the third (it was 3σ with the first free) is held too
    assert held.tolist() == [True, False, True] and d.tolist() == [0.0, 4.5, 0.0]
    assert calls == [[False, True, True], [False, True, False]]
    # unobservable (σ inf) and undetermined (σ nan) are held; exactly 2σ is significant
    d, held = keep_nominal([1.0, 2.0, 2.0], [np.inf, np.nan, 1.0], lambda free: np.where(free, 2.0, 0.0))
    assert held.tolist() == [True, True, False] and d.tolist() == [0.0, 0.0, 2.0]
    # nothing significant: all nominal, no refit
    d, held = keep_nominal([0.1, -0.1], [1.0, 1.0], lambda free: pytest.fail("no refit of nothing"))
    assert held.all() and not d.any()


def test_side_files_are_committed_beside_the_document_or_left_nowhere(tmp_path):
    out = tmp_path / "a" / "b" / "cal.json"
    with pytest.raises(RuntimeError), SideFiles(out) as side:
        (side.frames / "x.dng").write_bytes(b"x")
        side.scene.write_text("s")
        raise RuntimeError("refused")
    assert list(tmp_path.iterdir()) == []  # not even the folders made for it
    with SideFiles(out) as side:
        (side.frames / "x.dng").write_bytes(b"1")
        side.scene.write_text("one")
        assert side.rel(side.frames / "x.dng") == "cal.frames/x.dng" and side.rel(side.scene) == "cal-scene.toml"
        assert side.rel(tmp_path / "cam.json") == "../../cam.json"
        side.commit({"k": 1})
    folder = out.parent
    assert sorted(p.name for p in folder.iterdir()) == ["cal-scene.toml", "cal.frames", "cal.json"]
    # a second calibration to the same file replaces its side files whole
    with SideFiles(out) as side:
        (side.frames / "y.dng").write_bytes(b"2")
        side.commit({"k": 2})
    assert [p.name for p in (folder / "cal.frames").iterdir()] == ["y.dng"]
    assert (folder / "cal-scene.toml").read_text() == "one"  # not rendered this time: the earlier one stays
    assert sorted(p.name for p in folder.iterdir()) == ["cal-scene.toml", "cal.frames", "cal.json"]
    # paths are read back relative to the document
    assert resolve(out, "cal.frames/y.dng") == folder / "cal.frames" / "y.dng"
    assert resolve(out, "/abs/x") == Path("/abs/x")
    assert relative_to_document(folder / "cal.frames" / "y.dng", out) == "cal.frames/y.dng"
