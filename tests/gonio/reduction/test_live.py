"""Reduction while acquiring (issue 16): ``gonio acquire --reduce TABLE``
shows the coverage as it grows and writes the table of ``gonio reduce`` —
bit for bit with one pose a chunk — also through a stop and a resume."""

import os
import subprocess
import sys

import numpy as np
import pytest

from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.calibration.white import measure_white_reference
from gonio.cli.main import main
from gonio.physics.table import read_table
from gonio.reduction.reducer import reduce_run
from gonio.rigs.caldocs import load_calibrations
from gonio.rigs.rigfile import load_rig
from tests.helpers import SPHERE_256

pytestmark = pytest.mark.slow
FIELDS = ("count", "sum_w", "sum_w2", "mean", "m2", "var_num")


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("live")
    rig = load_rig(SPHERE_256)
    plan = make_plan(rig, PlanOptions("merl-grid", stride=(1, 12, 1), prior="plastic-beckmann"))
    write_plan(plan, d / "plan.json")
    measure_white_reference(rig, 0.98, d / "white.json")
    return d, rig, len(plan["poses"])


def _args(d, out, *extra):
    return ["acquire", "--rig", SPHERE_256, "--plan", str(d / "plan.json"), "--out", str(out), "--quiet", *extra]


def _same(a, b):
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in FIELDS)


def test_the_live_table_is_gonio_reduce_s(setup, tmp_path, capsys):
    d, rig, n = setup
    out = tmp_path / "run"
    assert main(_args(d, out, "--calibration", str(d / "white.json"), "--reduce", str(tmp_path / "live.npz"))) == 0
    text = capsys.readouterr().out
    assert f"of {n} poses" in text and "of the 1,026,858 bins this rig reaches" in text
    live = read_table(tmp_path / "live.npz")
    cal = load_calibrations([d / "white.json"], rig).radiometric
    one, rep = reduce_run(out, rig, cal, chunk_poses=1)
    whole, _ = reduce_run(out, rig, cal)
    # gonio reduce's chunks of one pose, bit for bit (a pose left out or added twice, or reduced with another
    # calibration, would not be), and the whole run's table to the rounding of the sums' order
    assert _same(live, one)
    for f in FIELDS:
        np.testing.assert_allclose(getattr(live, f), getattr(whole, f), rtol=1e-12, atol=0, err_msg=f)
    assert live.metadata["complete"] is True and rep["poses"] == n


def test_a_stopped_run_leaves_its_partial_table_and_the_resume_completes_it(setup, tmp_path):
    d, rig, n = setup
    out = tmp_path / "run"
    cmd = [sys.executable, "-P", "-m", "gonio", *_args(d, out, "--calibration", str(d / "white.json"), "--reduce",
                                                        str(tmp_path / "live.npz"))]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "GONIO_CRASH_AT": "pose-done:3:INT"})  # Ctrl+C after the third pose
    assert r.returncode == 1 and "--resume" in r.stderr, r.stderr
    partial = read_table(tmp_path / "live.npz")
    assert partial.metadata["complete"] is False and 0 < partial.count.sum()
    # the resume takes the calibration the run recorded, re-reduces the poses it finds done, and finishes
    assert main(_args(d, out, "--resume", "--reduce", str(tmp_path / "live.npz"))) == 0
    live = read_table(tmp_path / "live.npz")
    one, _ = reduce_run(out, rig, load_calibrations([d / "white.json"], rig).radiometric, chunk_poses=1)
    assert _same(live, one) and live.count.sum() > partial.count.sum() and live.metadata["complete"] is True


def test_reduce_without_a_radiometric_calibration_is_refused_before_the_run(setup, tmp_path, capsys):
    d, rig, n = setup
    assert main(_args(d, tmp_path / "run", "--reduce", str(tmp_path / "t.npz"))) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs a radiometric calibration" in err
    assert list(tmp_path.iterdir()) == []


def test_a_failing_live_reduction_never_stops_the_run(setup, tmp_path, capsys, monkeypatch):
    """The frames are the data and the live table an extra: an exception in the reduction (a bug, memory)
    had escaped the engine past its stop handling, with a traceback and no `stopped` line."""
    from gonio.acquisition.rundir import run_digest
    from gonio.reduction.live import LiveReduction

    d, rig, n = setup

    def broken(self, run, pose, entries):
        raise MemoryError("no room for the live table")

    monkeypatch.setattr(LiveReduction, "add_pose", broken)
    out = tmp_path / "run"
    assert main(_args(d, out, "--calibration", str(d / "white.json"), "--reduce", str(tmp_path / "live.npz"))) == 0
    text = capsys.readouterr().out
    assert "warning: the live reduction stopped (MemoryError: no room for the live table)" in text
    assert "run complete" in text and not (tmp_path / "live.npz").exists()
    assert len(run_digest(out)) > n  # every frame written
