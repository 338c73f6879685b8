"""A run carries its calibrations (issue 14, item 8; decision 0022): the engine
copies each calibration given into RUN/calibrations/ with its checksum and
records the copy relative to the run, so a run moved elsewhere — its original
calibration files deleted — reduces to the same table; a manifest written
before (absolute paths) still reads."""

import hashlib
import json
import shutil

import numpy as np
import pytest

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.base.errors import InputError
from gonio.calibration.white import measure_white_reference
from gonio.reduction.reducer import reduce_run
from gonio.rigs.caldocs import load_calibrations
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("move")
    rig = load_rig(GONIO4_320)
    (d / "cal").mkdir()
    measure_white_reference(rig, 0.98, d / "cal" / "white.json")
    write_plan(make_plan(rig, PlanOptions("merl-grid", stride=(45, 45, 90), prior="gold-ggx")), d / "plan.json")
    acquire(AcquireOptions(rig, str(d / "plan.json"), str(d / "run"), quiet=True,
                           calibration=(str(d / "cal" / "white.json"),)))
    cs = load_calibrations([d / "cal" / "white.json"], rig)
    table, _ = reduce_run(d / "run", rig, cs.radiometric)
    return d, rig, table


def _own_run(d, tmp_path):
    """A run of the module's plan with its own calibration file (to delete)."""
    (tmp_path / "cal").mkdir()
    shutil.copy(d / "cal" / "white.json", tmp_path / "cal" / "white.json")
    acquire(AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(tmp_path / "run"), quiet=True,
                           calibration=(str(tmp_path / "cal" / "white.json"),)))
    return tmp_path / "run"


def test_the_run_holds_a_copy_of_each_calibration_with_its_checksum(run):
    d, _, _ = run
    (rec,) = json.loads((d / "run" / "manifest.json").read_text())["calibration"]
    assert rec["kind"] == "radiometric" and rec["path"] == "calibrations/radiometric.json"
    copy = d / "run" / rec["path"]
    assert copy.read_bytes() == (d / "cal" / "white.json").read_bytes()
    assert hashlib.sha256(copy.read_bytes()).hexdigest() == rec["sha256"]
    assert rec["file"] == str((d / "cal" / "white.json").resolve())  # where it came from


def test_a_moved_run_reduces_to_the_same_table_without_its_original_files(run, tmp_path):
    d, rig, table = run
    moved = tmp_path / "elsewhere" / "run-moved"
    shutil.move(_own_run(d, tmp_path), moved)
    shutil.rmtree(tmp_path / "cal")
    manifest = json.loads((moved / "manifest.json").read_text())
    from gonio.acquisition.rundir import recorded_calibrations  # (here: the module's other tests run without it)

    paths, notes = recorded_calibrations(moved, manifest)
    assert paths == [moved / "calibrations" / "radiometric.json"] and notes == []
    t2, _ = reduce_run(moved, rig, load_calibrations(paths, rig).radiometric)
    assert np.array_equal(t2.count, table.count) and np.array_equal(t2.mean, table.mean)
    assert np.array_equal(t2.std_error(), table.std_error())


def test_a_manifest_with_absolute_paths_still_reads(run, tmp_path):
    from gonio.acquisition.rundir import recorded_calibrations

    d, _, _ = run
    old = {"calibration": [{"file": str(d / "cal" / "white.json"), "kind": "radiometric",
                            "sha256": hashlib.sha256((d / "cal" / "white.json").read_bytes()).hexdigest()}]}
    assert recorded_calibrations(tmp_path, old) == ([d / "cal" / "white.json"], [])
    assert recorded_calibrations(tmp_path, {}) == ([], [])


def test_a_changed_copy_is_refused_a_changed_original_only_noted(run, tmp_path):
    from gonio.acquisition.rundir import recorded_calibrations

    d, _, _ = run
    moved = tmp_path / "run"
    shutil.copytree(d / "run", moved)
    manifest = json.loads((moved / "manifest.json").read_text())
    orig = tmp_path / "white.json"
    shutil.copy(d / "cal" / "white.json", orig)
    manifest["calibration"][0]["file"] = str(orig)
    orig.write_text(orig.read_text().replace('"k_rgb"', '"k_rgb" ', 1))  # calibrated again since the run
    paths, notes = recorded_calibrations(moved, manifest)
    assert paths == [moved / "calibrations" / "radiometric.json"]
    assert len(notes) == 1 and str(orig) in notes[0] and "run's copy" in notes[0]
    copy = moved / "calibrations" / "radiometric.json"
    copy.write_text(copy.read_text().replace('"k_rgb"', '"k_rgb" ', 1))
    with pytest.raises(InputError, match="changed since the run recorded it"):
        recorded_calibrations(moved, manifest)


def test_a_bad_calibration_writes_nothing(run, tmp_path):
    d, rig, _ = run
    bad = tmp_path / "bad.json"
    bad.write_text("{cut short")
    with pytest.raises(InputError, match="not valid JSON"):
        acquire(AcquireOptions(rig, str(d / "plan.json"), str(tmp_path / "r"), quiet=True, calibration=(str(bad),)))
    assert not (tmp_path / "r").exists()


def test_gonio_reduce_of_a_moved_run(run, tmp_path, capsys):
    from gonio.cli.main import main
    from gonio.physics.table import read_table

    d, _, _ = run
    _own_run(d, tmp_path)
    assert main(["reduce", str(tmp_path / "run"), "-o", str(tmp_path / "before.npz"), "--quiet"]) == 0
    shutil.move(tmp_path / "run", tmp_path / "moved")
    shutil.rmtree(tmp_path / "cal")
    assert main(["reduce", str(tmp_path / "moved"), "-o", str(tmp_path / "after.npz"), "--quiet"]) == 0
    a, b = read_table(tmp_path / "before.npz"), read_table(tmp_path / "after.npz")
    assert np.array_equal(a.count, b.count) and np.array_equal(a.mean, b.mean)
