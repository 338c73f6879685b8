"""Reduction on a Dask cluster (issue 16): a two-worker LocalCluster gives
the single-process table — bit for bit with the same chunks, to 1e-12 with any
— for one run and for a library of runs through ``gonio reduce --dask``."""

import numpy as np
import pytest

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.calibration.white import measure_white_reference
from gonio.cli.main import main
from gonio.physics.table import read_table
from gonio.reduction.reducer import reduce_run
from gonio.rigs.caldocs import load_calibrations
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320, SPHERE_256

distributed = pytest.importorskip("distributed")  # the test extra installs gonio[dask]; a bare install skips

pytestmark = pytest.mark.slow
FIELDS = ("count", "sum_w", "sum_w2", "mean", "m2", "var_num")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two runs with their white references: the sphere (6 poses of neighbouring θd slices, whose bins overlap
    at the slices' edges — the parallax — so chunks share bins) and gonio4."""
    d = tmp_path_factory.mktemp("dask")
    out = []
    for name, spec, opt in (("sphere", SPHERE_256, PlanOptions("merl-grid", stride=(1, 1, 1))),
                            ("gonio4", GONIO4_320, PlanOptions("merl-grid", stride=(45, 30, 60)))):
        rig = load_rig(spec)
        run = d / name
        plan = make_plan(rig, opt)
        if name == "sphere":
            plan["poses"] = [p for p in plan["poses"] if 60 < p["axes"]["light"] < 73]
            plan["order"] = list(range(len(plan["poses"])))
        write_plan(plan, d / f"{name}.json")
        acquire(AcquireOptions(rig, str(d / f"{name}.json"), str(run), quiet=True))
        measure_white_reference(rig, 0.98, run / "calibration.json")
        out.append((run, rig))
    return d, out


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def _cal(run, rig):
    return load_calibrations([run / "calibration.json"], rig).radiometric


def test_a_run_on_two_workers_is_the_single_process_table(runs, client):
    from gonio.reduction.distributed import RunJob, reduce_runs_dask

    _, ((run, rig), _) = runs
    assert len(client.scheduler_info()["workers"]) == 2
    cal = _cal(run, rig)
    (t_dask, rep), = reduce_runs_dask([RunJob(run, rig, cal)], client, chunk_poses=2)
    t_same, rep_same = reduce_run(run, rig, cal, chunk_poses=2)
    t_whole, _ = reduce_run(run, rig, cal)
    assert rep["poses"] == 6 and rep["frames"] == rep_same["frames"] > 5 and rep["complete"]
    for f in FIELDS:
        # the same chunks merged in the same order: the same bits (a chunk lost, counted twice, or reduced
        # with another rig, calibration or noise model than the client's would not be)
        assert np.array_equal(getattr(t_dask, f), getattr(t_same, f)), f
        # and any chunking: the sums in another order, to their rounding
        np.testing.assert_allclose(getattr(t_dask, f), getattr(t_whole, f), rtol=1e-12, atol=0, err_msg=f)
    assert t_dask.metadata == t_same.metadata and rep == rep_same


def test_reduce_a_library_of_runs_on_a_scheduler_s_address(runs, client, tmp_path, capsys):
    """The CLI against a running scheduler, as on a real cluster (`--dask --scheduler tcp://HOST:8786`); `--dask` alone
    starts a LocalCluster the same way, with one worker per core (not run here: a second cluster's start)."""
    d, jobs = runs
    address = client.scheduler.address
    argv = ["reduce", *(str(r) for r, _ in jobs), "--dask", "--scheduler", address, "--chunk-poses", "3", "-o",
            str(tmp_path / "lib"), "--quiet"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert f"dask: {address}, 2 workers" in out
    for run, rig in jobs:
        got = read_table(tmp_path / "lib" / f"{run.name}.npz")
        want, _ = reduce_run(run, rig, _cal(run, rig), chunk_poses=3)
        for f in FIELDS:
            assert np.array_equal(getattr(got, f), getattr(want, f)), (run.name, f)
        assert got.metadata["calibrations"][0]["kind"] == "radiometric"


def test_a_bad_dask_address_or_chunk_is_one_line(runs, tmp_path, capsys):
    d, ((run, _), _) = runs
    for extra, words in ((["--dask", "--scheduler", "nonsense"], "no Dask scheduler answers there"),
                         (["--scheduler", "tcp://127.0.0.1:8786"], "give --dask too"),
                         (["--chunk-poses", "0"], "expected a number of poses >= 1")):
        assert main(["reduce", str(run), "-o", str(tmp_path / "t.npz"), "--quiet", *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, err
    assert not (tmp_path / "t.npz").exists()
    # several runs need a folder, not a table file
    (tmp_path / "file.npz").write_bytes(b"")
    assert main(["reduce", str(run), str(d / "gonio4"), "-o", str(tmp_path / "file.npz"), "--quiet"]) == 2
    assert "names a folder" in capsys.readouterr().err
    assert main(["reduce", str(run), str(d / "gonio4"), "-o", str(tmp_path / "new.npz"), "--quiet"]) == 2
    assert "names a folder" in capsys.readouterr().err and not (tmp_path / "new.npz").exists()


def test_a_worker_that_cannot_see_the_run_says_so(runs, client, tmp_path):
    """On a cluster without a shared file system every frame read failed as undecodable and the table came
    back empty (exit 0 with --allow-incomplete)."""
    import shutil

    from gonio.reduction.distributed import RunJob, TaskFailed, gather_run, submit_runs

    _, ((run, rig), _) = runs
    moved = tmp_path / "elsewhere"
    shutil.copytree(run, moved)
    handles = submit_runs([RunJob(moved, rig, _cal(run, rig))], client, 2)
    shutil.rmtree(moved / "frames")  # as a worker without the client's file system sees it
    with pytest.raises(TaskFailed, match=r"cannot see .*the same path on every worker"):
        gather_run(client, handles[0])


def test_a_frame_gone_between_the_workers_check_and_its_read_is_reported_as_unseen(runs, tmp_path, monkeypatch):
    """The race the test above can run into (a task already past its check when the frames go): the raw
    FileNotFoundError of a frame read was reported instead of what it means. In process, deterministic."""
    import shutil

    from gonio.acquisition.rundir import run_frames
    from gonio.reduction import distributed as dd
    from gonio.reduction.reducer import chunks_of

    _, ((run, rig), _) = runs
    moved = tmp_path / "elsewhere"
    shutil.copytree(run, moved)
    real = dd.reduce_chunk

    def vanishing(r, *args):
        shutil.rmtree(moved / "frames")
        return real(r, *args)

    monkeypatch.setattr(dd, "reduce_chunk", vanishing)
    job = dd.RunJob(moved, rig, _cal(run, rig))
    chunk = chunks_of(run_frames(moved)[0], 2)[0]
    with pytest.raises(RuntimeError, match=r"cannot see .*/frames/p\d+_e\d+\.dng .*: the runs must be at the same path"):
        dd._chunk_task(str(moved), job.rig, job.cal, job.noise, chunk, job.shape, job.camera, job.stage)
