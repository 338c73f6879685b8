"""Reduction on a Dask cluster: ``gonio reduce RUN… --dask [ADDRESS]``.

Each run's poses are cut into chunks (:func:`gonio.reduction.reducer.chunks_of`);
each chunk is one task, :func:`gonio.reduction.reducer.reduce_chunk` on a
worker, which reads its frames from the run directory and returns the chunk's
table; the client merges a run's chunk tables in the chunks' order
(:func:`gonio.reduction.reducer.merge_chunks`, exact). So a run reduced on a
cluster equals ``reduce_run(..., chunk_poses=N)`` with the same chunks bit for
bit, and the unchunked table to the rounding of the sums' order (1e-12
relative). Many runs (a material library) are one task graph: every chunk of
every run is scheduled at once.

Workers read the run directories at the paths the client gives: on a real
cluster those must be on a file system every worker sees (NFS, a parallel file
system), and gonio must be installed on the workers (the tasks are gonio's
functions). With no address a ``LocalCluster`` on this machine (one worker per
core, one thread each: the decoding and binning hold the GIL between numpy
calls). Progress is Dask's own (``distributed.progress``) on a terminal.

Dask is an optional extra: ``pip install 'gonio[dask]'``.
"""

from __future__ import annotations

import os
from pathlib import Path

from gonio.acquisition.rundir import run_frames
from gonio.base.errors import GonioError, InputError
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import (add_counts, chunks_of, finish, new_counts, new_table, reduce_chunk, run_incomplete,
                                     run_table_shape)

__all__ = ["RunJob", "TaskFailed", "client_for", "gather_run", "reduce_runs_dask", "submit_runs"]

#: a run's poses per task: a few seconds of work at the bundled resolutions, few enough tasks per run for the
#: scheduler (its overhead is about a millisecond a task), enough to spread one run over many workers
CHUNK_POSES = 8


class RunJob:
    """One run to reduce: its directory, rig, radiometric calibration and
    geometric calibrations (as :func:`gonio.reduction.reducer.reduce_run`)."""

    def __init__(self, run, rig, cal, camera=None, stage=None, noise: NoiseModel | None = None, shape=None):
        self.run, self.rig, self.cal, self.camera, self.stage = Path(run), rig, cal, camera, stage
        self.noise = noise or NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
        # the run's own table (an anisotropic plan's 4D one, else MERL's), read on the client
        self.shape = run_table_shape(self.run) if shape is None else tuple(shape)


#: a table's statistics (:class:`gonio.physics.table.BRDFTable`)
class TaskFailed(GonioError):
    """A Dask task failed on a worker (its message says where and why); exit status 1."""

    exit_status = 1


def _chunk_task(run, *args):
    """:func:`reduce_chunk` on a worker, its table sent back as the bins it holds: a MERL-size table is 210 MB
    of statistics, of which a chunk of a few poses fills a few percent (sending it whole made two local
    workers slower than one process). A worker that cannot see the run's frames says so by name: read_raw's
    ValueError would report every frame as undecodable and return an empty table."""
    entries = args[3]

    def missing():
        return [e["file"] for es in entries.values() for e in es if not (Path(run) / e["file"]).is_file()]

    if not Path(run).is_dir() or missing():
        raise _cannot_see(run, missing())
    try:
        table, counts = reduce_chunk(run, *args)
    except FileNotFoundError:  # a frame there at the check and gone in the middle of its read
        raise _cannot_see(run, missing()) from None
    if counts["problems"] and missing():  # gone before its read: reported as undecodable, skipped
        raise _cannot_see(run, missing())
    return table.shape, table.metadata, *table.entries(), counts


def _cannot_see(run, missing: list[str]) -> RuntimeError:
    import socket

    return RuntimeError(f"worker {socket.gethostname()} cannot see {run}"
                        + (f"/{missing[0]}" if missing else "")
                        + (f" (and {len(missing) - 1} more frames)" if len(missing) > 1 else "")
                        + ": the runs must be at the same path on every worker (a shared file system)")


def _merge_sparse(results):
    """The chunks' sparse tables merged in order into one (:meth:`BRDFTable.merge_entries`: what
    :func:`merge_chunks` gives from the whole tables, bit for bit) and their counts summed."""
    table, counts = None, new_counts()
    for shape, metadata, idx, stats, c in results:
        if table is None:
            table = new_table(shape, metadata)
        table.merge_entries(idx, stats)  # into the empty table: the first chunk's exactly
        add_counts(counts, c)
    return table, counts


def _dask():
    try:
        import distributed
    except ImportError:
        raise InputError("--dask", "needs Dask's distributed scheduler, an optional extra: pip install "
                         "'gonio[dask]'") from None
    return distributed


def client_for(address: str | None, stack):
    """A client of the scheduler at ``address`` (e.g. ``tcp://10.0.0.5:8786``), or of a new LocalCluster on
    this machine (one single-threaded worker process per core) when None; both closed by ``stack`` (a
    contextlib.ExitStack), the cluster even when its client fails. Waits up to 30 s for a first worker: a
    scheduler without any would hold the tasks forever."""
    distributed = _dask()
    if address:
        try:
            client = stack.enter_context(distributed.Client(address, timeout="10s"))
        except (OSError, TimeoutError, ValueError) as e:  # refused or silent (after 10 s); a malformed address
            raise InputError(address, f"no Dask scheduler answers there ({e}); start one with `dask scheduler` and "
                             "workers with `dask worker ADDRESS`, or leave --scheduler out for a cluster on this "
                             "machine") from None
        try:
            client.wait_for_workers(1, timeout=30)
        except (TimeoutError, OSError):
            raise InputError(address, "the scheduler has no worker (30 s): start some with `dask worker "
                             f"{address}`") from None
        return client
    cluster = stack.enter_context(distributed.LocalCluster(
        n_workers=max(1, min(os.cpu_count() or 1, 8)), threads_per_worker=1, processes=True,
        dashboard_address=":0"))  # any free port, never a clash
    return stack.enter_context(distributed.Client(cluster))


def submit_runs(jobs: list[RunJob], client, chunk_poses: int = CHUNK_POSES):
    """Every job's chunks submitted at once (one task graph for a library); returns a handle per job, for
    :func:`gather_run` in any order."""
    handles = []
    for job in jobs:
        by_pose, problems = run_frames(job.run)
        incomplete = run_incomplete(job.run)
        fs = [client.submit(_chunk_task, str(job.run), job.rig, job.cal, job.noise, c, job.shape, job.camera,
                            job.stage, pure=False) for c in chunks_of(by_pose, chunk_poses)]
        handles.append((job, len(by_pose), problems, incomplete, fs))
    return handles


def gather_run(client, handle, progress: bool = False):
    """One run's (table, report): its chunks gathered (only its own: the others' stay on the workers) and
    merged in order."""
    job, n_poses, problems, incomplete, fs = handle
    if progress:
        _dask().progress(fs)
    try:
        results = client.gather(fs)  # in the order submitted: the run's chunks in order
    except Exception as e:  # the task's own exception, re-raised here by Dask
        raise TaskFailed(f"{job.run}: a Dask task failed: {type(e).__name__}: {e}") from None
    table, counts = _merge_sparse(results)
    return table, finish(job.run, table, counts, n_poses, problems, incomplete)


def reduce_runs_dask(jobs: list[RunJob], client, chunk_poses: int = CHUNK_POSES, progress: bool = False):
    """Reduce every job's run on the cluster of ``client``; returns [(table, report)] in the jobs' order."""
    return [gather_run(client, h, progress) for h in submit_runs(jobs, client, chunk_poses)]
