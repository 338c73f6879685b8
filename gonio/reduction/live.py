"""Reduction while acquiring: ``gonio acquire --reduce TABLE``.

The engine calls :meth:`LiveReduction.add_pose` as each pose closes (and, on
a resume, for each pose found done), with the pose's journalled frames. Each
pose is reduced on its own (:func:`gonio.reduction.reducer.reduce_chunk`) and
kept as the bins it filled; a running table of every pose so far gives the
coverage the progress bar shows, so a user sees the holes before the run
ends. :meth:`LiveReduction.result` merges the poses in pose order: for a
finished run the table of ``gonio reduce RUN --chunk-poses 1`` bit for bit,
and of ``gonio reduce RUN`` to the rounding of the sums' order (1e-12
relative). A stopped run's holds its closed poses only (``gonio reduce`` also
takes the frames of a pose cut short). A pose captured again (a resume that
recaptured a damaged frame) replaces its earlier reduction.

Memory: the bins a pose filled (a sphere pose at 1.4 MP: about 50,000
entries, 2.7 MB) for every pose, and one running table.
"""

from __future__ import annotations

from pathlib import Path

from gonio.acquisition.rundir import run_frames
from gonio.physics.table import MERL_SHAPE, BRDFTable
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import add_counts, finish, new_counts, new_table, reduce_chunk, run_incomplete

__all__ = ["LiveReduction"]

class LiveReduction:
    """A table that grows as the poses of a run are captured (see the module docstring)."""

    def __init__(self, rig, cal, camera=None, stage=None, noise: NoiseModel | None = None, shape=MERL_SHAPE):
        self.rig, self.cal, self.camera, self.stage, self.shape = rig, cal, camera, stage, tuple(shape)
        self.noise = noise or NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
        self._poses: dict[int, tuple] = {}
        self._running: BRDFTable | None = None
        self._stale = False  # a pose replaced: the running table is rebuilt on the next status

    def add_pose(self, run, pose: int, entries: list[dict]) -> str:
        """Reduce one pose's frames into the live table; returns the coverage, for a progress bar."""
        table, counts = reduce_chunk(Path(run), self.rig, self.cal, self.noise, {int(pose): entries}, self.shape,
                                     self.camera, self.stage)
        idx, stats = table.entries()
        packed = (idx, stats, counts, table.metadata)
        if self._running is None:
            self._running = new_table(self.shape, table.metadata)
        if int(pose) in self._poses:
            self._stale = True
        else:
            self._running.merge_entries(idx, packed[1])
        self._poses[int(pose)] = packed
        if self._stale:
            self._running = self._merged()[0]
            self._stale = False
        return self.status()

    @property
    def poses(self) -> int:
        """How many poses the table holds."""
        return len(self._poses)

    def status(self) -> str:
        if self._running is None:
            return "coverage: nothing yet"
        m = self._running.measured.all(-1)
        from gonio.physics.table import coverage_counts

        r = coverage_counts(self._running).get("reachable")
        if r:
            return f"coverage {100 * r['weighted_all_channels']:.1f} % of the reachable measure"
        return f"{int(m.sum()):,} bins in all channels"

    def _merged(self) -> tuple[BRDFTable, dict]:
        table = new_table(self.shape, next(iter(self._poses.values()))[3] if self._poses else {})
        counts = new_counts()
        for pose in sorted(self._poses):  # pose order, as reduce_run's chunks
            idx, stats, c, _ = self._poses[pose]
            table.merge_entries(idx, stats)
            add_counts(counts, c)
        return table, counts

    def result(self, run) -> tuple[BRDFTable, dict]:
        """The table of every pose added, and its report (:func:`gonio.reduction.reducer.reduce_run`'s), from
        the run's journal as it is now: a run stopped before its end is reported incomplete."""
        run = Path(run)
        by_pose, problems = run_frames(run)
        table, counts = self._merged()
        if not self._poses:
            table = new_table(self.shape, reduce_chunk(run, self.rig, self.cal, self.noise, {}, self.shape,
                                                      self.camera, self.stage)[0].metadata)
        return table, finish(run, table, counts, len(self._poses), problems, run_incomplete(run))
