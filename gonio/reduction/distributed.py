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

import numpy as np

from gonio.acquisition.rundir import run_frames
from gonio.base.errors import InputError
from gonio.physics.table import MERL_SHAPE, BRDFTable
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import chunks_of, finish, reduce_chunk, run_incomplete

__all__ = ["RunJob", "client_for", "reduce_runs_dask"]

#: a run's poses per task: a few seconds of work at the bundled resolutions, few enough tasks per run for the
#: scheduler (its overhead is about a millisecond a task), enough to spread one run over many workers
CHUNK_POSES = 8


class RunJob:
    """One run to reduce: its directory, rig, radiometric calibration and
    geometric calibrations (as :func:`gonio.reduction.reducer.reduce_run`)."""

    def __init__(self, run, rig, cal, camera=None, stage=None, noise: NoiseModel | None = None, shape=MERL_SHAPE):
        self.run, self.rig, self.cal, self.camera, self.stage = Path(run), rig, cal, camera, stage
        self.noise = noise or NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
        self.shape = tuple(shape)


#: a table's statistics (:class:`gonio.physics.table.BRDFTable`)
_FIELDS = ("count", "sum_w", "sum_w2", "mean", "m2", "var_num")


def _chunk_task(*args):
    """:func:`reduce_chunk` on a worker, its table sent back as the bins it holds: a MERL-size table is 210 MB
    of statistics, of which a chunk of a few poses fills a few percent (sending it whole made two local
    workers slower than one process)."""
    table, counts = reduce_chunk(*args)
    idx = np.flatnonzero(table.count.reshape(-1) > 0)  # an unmeasured entry holds 0 in every statistic
    return table.shape, table.metadata, idx, {f: getattr(table, f).reshape(-1)[idx] for f in _FIELDS}, counts


def _merge_sparse(results):
    """The chunks' sparse tables merged in order into one (:meth:`BRDFTable.merge_entries`: what
    :func:`merge_chunks` gives from the whole tables, bit for bit) and their counts summed."""
    table, counts = None, {"frames": 0, "samples": 0, "pixels": 0, "problems": []}
    for shape, metadata, idx, stats, c in results:
        if table is None:
            table = BRDFTable(shape, metadata)
            for f, v in stats.items():
                getattr(table, f).reshape(-1)[idx] = v
        else:
            table.merge_entries(idx, stats)
        for k in ("frames", "samples", "pixels"):
            counts[k] += c[k]
        counts["problems"] += c["problems"]
    return table, counts


def _dask():
    try:
        import distributed
    except ImportError:
        raise InputError("--dask", "needs Dask's distributed scheduler, an optional extra: pip install "
                         "'gonio[dask]'") from None
    return distributed


def client_for(address: str | None):
    """A client of the scheduler at ``address`` (e.g. ``tcp://10.0.0.5:8786``), or of a new LocalCluster on
    this machine (one single-threaded worker process per core) when None. Closing the client closes a
    LocalCluster it made."""
    distributed = _dask()
    if address:
        try:
            return distributed.Client(address, timeout="10s")
        except (OSError, TimeoutError, ValueError) as e:  # refused or silent (after 10 s); a malformed address
            raise InputError(address, f"no Dask scheduler answers there ({e}); start one with `dask scheduler` and "
                             "workers with `dask worker ADDRESS`, or leave the address out for a cluster on this "
                             "machine") from None
    cluster = distributed.LocalCluster(n_workers=max(1, min(os.cpu_count() or 1, 8)), threads_per_worker=1,
                                       processes=True, dashboard_address=":0")  # any free port, never a clash
    client = distributed.Client(cluster)
    client._gonio_cluster = cluster  # closed with the client (see reduce_runs_dask)
    return client


def reduce_runs_dask(jobs: list[RunJob], client, chunk_poses: int = CHUNK_POSES, progress: bool = False):
    """Reduce every job's run on the cluster of ``client``; returns [(table, report)] in the jobs' order."""
    distributed = _dask()
    plans = []
    futures = []
    for job in jobs:
        by_pose, problems = run_frames(job.run)
        incomplete = run_incomplete(job.run)
        chunks = chunks_of(by_pose, chunk_poses)
        fs = [client.submit(_chunk_task, str(job.run), job.rig, job.cal, job.noise, c, job.shape, job.camera,
                            job.stage, pure=False) for c in chunks]
        plans.append((job, len(by_pose), problems, incomplete, len(fs)))
        futures += fs
    if progress:
        distributed.progress(futures)
    results = client.gather(futures)  # in the order submitted: each run's chunks in order
    out, k = [], 0
    for job, n_poses, problems, incomplete, n in plans:
        table, counts = _merge_sparse(results[k:k + n])
        k += n
        out.append((table, finish(job.run, table, counts, n_poses, problems, incomplete)))
    return out
