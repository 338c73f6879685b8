"""The simulator's ground truth for a run: the true material averaged over exactly the pixels the reducer put
in each bin (what ``gonio demo`` compares a measurement with, and what ``gonio fit --run`` takes a model's
value in a bin to be)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.raw import read_raw
from gonio.acquisition.rundir import run_frames
from gonio.reduction import fused
from gonio.reduction.reducer import PoseGeometry, frame_units, pose_samples, run_table_shape, unit_pose

__all__ = ["truth_as_measured"]


def truth_as_measured(run: Path, rig, material, cal, noise, progress=None, at=None,
                      shape=None) -> tuple[np.ndarray, np.ndarray]:
    """The true material averaged over exactly the pixels the reducer put in
    each bin (the simulator's ground truth for a run): (values, bins present).
    ``progress``: as :func:`gonio.reduction.reducer.reduce_run` takes it (per pose). ``at``: for a fly
    scan's frames, the truth at that fraction of each unit's longest exposure (0: its start, 1: its end) at the
    pixels and bins the reducer took at mid-exposure; None: at mid-exposure. ``shape``: the table's bins; None:
    the run's own (:func:`gonio.reduction.reducer.run_table_shape`: an anisotropic plan's 4D table, else MERL's)."""
    shape = run_table_shape(run) if shape is None else tuple(shape)
    sums = np.zeros(shape + (3,))
    counts = np.zeros(shape + (3,))
    by_pose, _ = run_frames(run)
    step = progress(len(by_pose)) if progress is not None else None
    geometry = PoseGeometry(rig, None, None, erode=1) if fused.AVAILABLE else None
    units = frame_units(by_pose)
    last = {u[0]: i for i, u in enumerate(units)}
    for n, (p, es, mid) in enumerate(units):
        frames = [read_raw(run / e["file"]) for e in es]
        if geometry is not None:  # the reducer's compiled pass: its pixels, bins and channels
            pose = dict(frames[0].positions) if mid is None else mid
            flat, _, _ = geometry.samples(frames, pose, cal, shape, fused.bracket_params(frames, noise))
            if mid is not None and at is not None:  # the same pixels, at another instant of the exposure
                pose = _instant(es, at)
            wi, wo = geometry.directions(pose)
            keep = flat >= 0
            flat = flat[keep]
            f = material.eval(wi[keep], wo[keep])[np.arange(flat.size), flat % 3]
            sums.reshape(-1)[:] += np.bincount(flat, f, sums.size)
            counts.reshape(-1)[:] += np.bincount(flat, None, counts.size)
        else:
            s = pose_samples(rig, frames, cal, noise, pose=mid, shape=shape)
            if mid is not None and at is not None:  # the same pixels, at another instant of the exposure
                s = {**s, "geometry": rig.model.pixel_geometry({**rig.model.home_pose(), **_instant(es, at)},
                                                               rig.camera)}
            g, mask = s["geometry"], s["mask"]
            f = material.eval(g.wi[mask], g.wo[mask])[np.arange(s["channel"].size), s["channel"]]
            np.add.at(sums, (*s["index"], s["channel"]), f)
            np.add.at(counts, (*s["index"], s["channel"]), 1)
        if step is not None and last[p] == n:
            step(1)
    has = counts > 0
    return np.where(has, sums / np.where(has, counts, 1), 0.0), has


def _instant(entries: list[dict], at: float) -> dict:
    """The pose at fraction ``at`` of a fly unit's longest exposure, which spans the widest travel (it is swept
    the slowest, a frame spacing per frame) and carries the merge's weight. Not the bracket's poses averaged
    at ``at``: its sweeps alternate direction, and their starts averaged sit near mid-exposure."""
    return unit_pose([max(entries, key=lambda e: e["exposure_s"])], at)
