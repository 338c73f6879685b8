"""The reducer: raw brackets of a run to a binned BRDF table with uncertainties.

Each pose's bracket is decoded and merged (:mod:`gonio.reduction.hdr`). Radiance to BRDF: the rate is K_c · f · cos θi / r², K_c = sensitivity × the
light's radiant intensity per channel, which a white-reference measurement
calibrates (a Lambertian target of albedo ρ: K_c = rate · π r² / (ρ cos θi)).
So f = rate · r² / (K_c cos θi), with cos θi and r from the rig's forward
kinematics at the read-back pose, per pixel.

Binning: (θh, θd, φd) of each pixel's (wi, wo) into the table with equal
weights (the bin mean is then the plain mean of its pixels' values) and each
sample's propagated variance, so the standard error is the measurement's.
Tables of parts merge exactly (gonio.physics.table), so a run can be reduced in chunks.

The report says the coverage against the one denominator of every coverage
(the bins a table can hold, :func:`gonio.physics.table.coverage_counts`) and
where the negative means are, in standard errors of their bins
(:func:`gonio.physics.table.negative_means`: a MERL export writes them as 0).
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from scipy import ndimage

from drivers.frame import Frame
from drivers.raw import read_raw
from gonio import __version__
from gonio.acquisition.rundir import Journal, run_frames

try:  # the run's lock (who is writing it now), where the run directory format has one
    from gonio.acquisition.rundir import lock_holder
except ImportError:  # pragma: no cover
    lock_holder = None
from gonio.physics.geometry import to_half_diff
from gonio.physics.table import (
    MERL_SHAPE,
    REACHABLE_KEY,
    THETA_H_STEP_KEY,
    VARIANCE_KEY,
    VARIANCE_SHOT,
    BRDFTable,
    bin_index,
    coverage_counts,
    negative_means,
)
from gonio.physics.table.aniso import AnisoTable
from gonio.physics.table.anisobins import bin_index4
from gonio.reduction import fused
from gonio.reduction.hdr import NoiseModel, merge_bracket
from gonio.rigs.caldocs import Calibration
from gonio.rigs.kinematics import Sphere
from gonio.rigs.rigfile import RigFile

__all__ = ["PoseGeometry", "new_table", "run_table_shape", "add_counts", "add_samples", "chunks_of", "exposure_average_correction", "finish", "frame_units", "placed_geometry", "placement", "unit_pose", "merge_chunks", "new_counts", "pose_samples", "reduce_chunk", "reduce_run",
           "run_incomplete"]


# ------------------------------------------------------------------ per pose
def pose_samples(rig: RigFile, frames: list[Frame], cal: Calibration, noise: NoiseModel, pose=None, erode: int = 1,
                 camera=None, stage=None, shape=MERL_SHAPE):
    """The BRDF samples of one pose's bracket.

    ``camera`` (a calibrated CameraModel) and ``stage`` (a calibrated stage
    geometry, gonio.rigs.caldocs.StageGeometry: axis zeros, sample tilt and
    offset) replace the rig file's nominal geometry when given.

    Returns a dict: ``mask`` (h, w) pixels used, ``index`` (i, j, k) arrays,
    ``channel`` (n,), ``f`` (n,), ``var`` (n,), ``geometry``. Pixels used:
    those that see the sample with both directions above its surface, the
    sample's image eroded by ``erode`` pixels (edge pixels of a real image mix
    sample and background), and valid in the merge. ``index``: bins of a
    table of ``shape``.
    """
    pose = dict(frames[0].positions) if pose is None else pose
    full_pose = {**rig.model.home_pose(), **pose}
    g = placed_geometry(rig.model, rig.camera if camera is None else camera, stage, full_pose, disc=len(shape) == 4)
    rate, var, valid = merge_bracket(frames, noise)
    inside = g.hit
    if erode:
        inside = ndimage.binary_erosion(inside, iterations=erode)
    mask = inside & valid & (g.wi[..., 2] > 0) & (g.wo[..., 2] > 0)
    ch = frames[0].channel_map()[mask].astype(np.intp)
    K = np.asarray(cal.k_rgb)[ch]
    geom = g.wi[..., 2][mask] / g.light_distance[mask] ** 2  # cos θi / r²
    f = rate[mask] / (K * geom)
    v = var[mask] / (K * geom) ** 2
    th, ph, td, pd = to_half_diff(g.wi[mask], g.wo[mask])
    # an anisotropic table's four bin axes (φh from the sample's tangent, its local x), or the isotropic three
    index = bin_index4(th, ph, td, pd, shape) if len(shape) == 4 else bin_index(th, td, pd, shape)
    return {"mask": mask, "index": index, "channel": ch, "f": f, "var": v, "geometry": g, "rate": rate[mask]}


def placement(model, stage, full_pose):
    """(pose, rotation, offset, light offset) that place the sample and the lamp at ``full_pose``: the nominal
    geometry (``stage`` None), or a geometric calibration's (gonio.rigs.caldocs.StageGeometry)."""
    if stage is None:
        return full_pose, None, np.zeros(3), None
    return (stage.true_pose(full_pose), stage.rotation(model, full_pose),
            np.asarray(stage.offset_m, dtype=np.float64), getattr(stage, "light_offset_m", None))


def placed_geometry(model, camera, stage, full_pose, window=None, disc: bool = False):
    """The rig's pixel geometry at ``full_pose``, placed by :func:`placement`. ``disc``: a flat sample's inscribed
    disc only (an anisotropic table's pixels: :meth:`gonio.rigs.kinematics.Gonio4.pixel_geometry`)."""
    pose_g, rotation, offset, light = placement(model, stage, full_pose)
    extra = {"disc": True} if disc else {}
    return model.pixel_geometry(pose_g, camera, rotation=rotation, offset=offset, light_offset=light, window=window,
                                **extra)


class PoseGeometry:
    """The fused path's geometry of a run's poses (:mod:`gonio.reduction.fused`): for a spherical sample,
    whose camera side does not depend on the pose, the pixels that see it and their surface points, frames
    and wo are gathered once per (camera, offset) and only the light moves; any other rig's geometry is
    the rig's own per pose."""

    def __init__(self, rig: RigFile, camera, stage, erode: int):
        self.rig, self.cam, self.stage, self.erode = rig, rig.camera if camera is None else camera, stage, erode
        self._sphere = None
        self._last = None  # the last pose's (pose, geometry, pixels) of a rig whose geometry is per pose
        self._lock = threading.Lock()

    def _inside(self, hit):
        return ndimage.binary_erosion(hit, iterations=self.erode) if self.erode else hit

    def samples(self, frames, pose, cal, shape, bracket):
        """The pose's samples (flat, f, var) through the fused pass, its kernel on every core. The sphere's
        camera side is built once (under a lock: thread-safe)."""
        model = self.rig.model
        full_pose = {**model.home_pose(), **pose}
        cfa = frames[0].channel_map()[:2, :2]
        width = frames[0].raw.shape[1]
        K = np.asarray(cal.k_rgb, dtype=np.float64)
        if isinstance(model, Sphere):  # the sphere: the light moves, nothing else does
            offset = np.zeros(3) if self.stage is None else np.asarray(self.stage.offset_m, dtype=np.float64)
            key = (tuple(offset), width)
            with self._lock:
                self._sphere_side(model, full_pose, offset, key, width)
            _, pix, site, G = self._sphere
            pose_g, _, _, light = placement(model, self.stage, full_pose)
            return fused.samples_from_light(bracket, pix, site, cfa, G, model.light_position(pose_g, light), K, shape)
        return self._per_pose(model, full_pose, cfa, width, K, shape, bracket)

    def _sphere_side(self, model, full_pose, offset, key, width):
        """The sphere's pixels and their pose-independent geometry, gathered once per (offset, width)."""
        if self._sphere is not None and self._sphere[0] == key:
            return
        # the sample's window (pose-independent here), at least erode pixels beyond the sample's image, so that
        # the erosion inside it is the whole frame's
        y0, y1, x0, x1 = win = model.sample_window(full_pose, self.cam, offset=offset, margin=max(2, self.erode + 1))
        hit, p, tx, ty, nrm, wo, _, _ = model.camera_side(self.cam, offset, win)
        ys, xs = np.nonzero(self._inside(hit))
        pix, site = fused.pixels(ys + y0, xs + x0, width)
        self._sphere = (key, pix, site, fused.light_geometry(p, tx, ty, nrm, wo, ys * hit.shape[1] + xs))

    def _per_pose(self, model, full_pose, cfa, width, K, shape, bracket):
        margin = max(2, self.erode + 1)
        pose_g, rotation, offset, light = placement(model, self.stage, full_pose)
        win = model.sample_window(pose_g, self.cam, rotation=rotation, offset=offset, margin=margin)
        extra = {"disc": True} if len(shape) == 4 else {}  # an anisotropic table: the sample's disc (decision 0042)
        g = model.pixel_geometry(pose_g, self.cam, rotation=rotation, offset=offset, light_offset=light, window=win,
                                 **extra)
        ys, xs = np.nonzero(self._inside(g.hit))
        self._last = (full_pose, g, ys, xs, win)
        pix, site = fused.pixels(ys + win[0], xs + win[2], width)
        return fused.samples_from_directions(bracket, pix, site, cfa, g.wi[ys, xs], g.wo[ys, xs],
                                             g.light_distance[ys, xs], K, shape)

    def _to_light(self, full_pose):
        """The sphere's pixels' vectors to the lamp at ``full_pose``, (3, n)."""
        pose_g, _, _, light = placement(self.rig.model, self.stage, full_pose)
        return self.rig.model.light_position(pose_g, light)[:, None] - self._sphere[3][0:3]

    def _at(self, full_pose):
        """A per-pose rig's geometry at ``full_pose`` over the last :meth:`samples` call's window, and that call's
        pixels (the light moved: the same pixels see the sample)."""
        if self._last is None:
            raise ValueError("PoseGeometry: call samples() first")
        last_pose, g, ys, xs, win = self._last
        if full_pose != last_pose:
            g = placed_geometry(self.rig.model, self.cam, self.stage, full_pose, win)
        return g, ys, xs

    def _spherical(self):
        return self._sphere is not None and isinstance(self.rig.model, Sphere)

    def directions(self, pose):
        """(wi, wo), (n, 3) in the sample's frame at ``pose``, of the pixels the last :meth:`samples` call
        went through, in its order (the simulator's truth is evaluated there)."""
        full_pose = {**self.rig.model.home_pose(), **pose}
        if self._spherical():
            G = self._sphere[3]
            to_l = self._to_light(full_pose)
            to_l /= np.sqrt(np.einsum("ij,ij->j", to_l, to_l))
            wi = np.stack([np.einsum("ij,ij->j", to_l, G[r:r + 3]) for r in (3, 6, 9)], axis=-1)
            return wi, G[12:15].T.copy()
        g, ys, xs = self._at(full_pose)
        return g.wi[ys, xs], g.wo[ys, xs]

    def irradiance_factor(self, pose) -> np.ndarray:
        """max(cos θi, 0) / r² at ``pose`` for the pixels of the last :meth:`samples` call, in its order: the
        light moved to another instant of a fly frame's exposure (only the light moves during a sweep)."""
        full_pose = {**self.rig.model.home_pose(), **pose}
        if self._spherical():
            to_l = self._to_light(full_pose)
            r2 = np.einsum("ij,ij->j", to_l, to_l)
            return np.maximum(np.einsum("ij,ij->j", to_l, self._sphere[3][9:12]), 0.0) / (r2 * np.sqrt(r2))
        g, ys, xs = self._at(full_pose)
        return np.maximum(g.wi[ys, xs, 2], 0.0) / g.light_distance[ys, xs] ** 2


def exposure_average_correction(factor, entries: list[dict]) -> np.ndarray:
    """The factor that turns a fly frame's f, divided by the irradiance factor E = cos θi / r² at mid-exposure,
    into one divided by E averaged over the exposure (Simpson's rule over its start, middle and end, the
    longest exposure's: it carries the merge's weight): the rate is K ⟨f E⟩, so f = rate / (K ⟨E⟩) is a
    positively weighted mean of f over the exposure — within its range even where grazing light makes E
    change faster than f (decision 0030). ``factor``: pose → E per pixel. 1 where E vanishes throughout."""
    e = max(entries, key=lambda x: x["exposure_s"])
    E0, Em, E1 = (factor(unit_pose([e], a)) for a in (0.0, 0.5, 1.0))
    mean = (E0 + 4.0 * Em + E1) / 6.0
    # where the light is below the horizon all exposure long nothing was measured (the kernel marks those)
    return np.where(mean > 0, Em / np.where(mean > 0, mean, 1.0), 1.0)


def add_samples(table: BRDFTable, s) -> int:
    n = len(s["f"])
    if n == 0:
        return 0
    onehot = np.zeros((n, 3))
    onehot[np.arange(n), s["channel"]] = 1.0
    table.add(s["index"], np.repeat(s["f"][:, None], 3, axis=1), weights=onehot,
              variances=np.repeat(s["var"][:, None], 3, axis=1))
    return n


# ------------------------------------------------------------------- per run
def new_table(shape, metadata: dict | None = None) -> BRDFTable | AnisoTable:
    """An empty table of ``shape``: anisotropic for four bin counts, isotropic for three."""
    return (AnisoTable if len(tuple(shape)) == 4 else BRDFTable)(shape, metadata)


def _table(run: Path, rig: RigFile, cal: Calibration, shape, camera) -> BRDFTable | AnisoTable:
    return new_table(shape, {"source": f"run:{run.name}", "uncertainty": "propagated", "rig": rig.name,
                             "calibration": cal.source, "gonio_version": __version__,
                             VARIANCE_KEY: VARIANCE_SHOT,  # each pixel's variance at its own merged rate (hdr)
                             # what the rig can reach and resolve, for every later coverage report
                             REACHABLE_KEY: list(rig.model.theta_d_range()),
                             THETA_H_STEP_KEY: rig.model.theta_h_step_deg(rig.camera if camera is None else camera)})


def reduce_chunk(run, rig: RigFile, cal: Calibration, noise: NoiseModel, entries: dict, shape=MERL_SHAPE,
                 camera=None, stage=None, step=None) -> tuple[BRDFTable, dict]:
    """One chunk of a run: the poses of ``entries`` ({pose: its journal frame entries}, :func:`run_frames`),
    in sorted order, into a table of their own. Returns (table, counts): ``frames``, ``samples``, ``pixels``
    and ``problems`` (frames that could not be decoded, skipped). The unit of work of :func:`reduce_run`'s
    chunks and of a Dask task (:mod:`gonio.reduction.distributed`): the same chunk gives the same table."""
    run = Path(run)
    table = _table(run, rig, cal, shape, camera)
    counts = new_counts()
    # the compiled pass per pose (gonio.reduction.fused) where numba is, pose_samples' numpy path otherwise
    geometry = PoseGeometry(rig, camera, stage, erode=1) if fused.AVAILABLE else None

    def read(unit):
        _, es, _ = unit
        frames, problems = [], []
        for e in es:
            try:
                frames.append(read_raw(run / e["file"]))
            except ValueError as err:
                problems.append(f"{e['file']}: {err}; skipped")
        # the bracket's stacked frames too, on the reading thread
        return frames, problems, (fused.bracket_params(frames, noise) if frames and geometry is not None else None)

    # the next pose read and decoded on a thread while the compiled pass (on every core, without the GIL)
    # reduces this one; the samples added in pose order
    units = frame_units(entries)
    last = {u[0]: i for i, u in enumerate(units)}  # a pose's last unit: its step of the progress
    for i, (unit, (frames, problems, bracket)) in enumerate(_ordered(read, units, 1)):
        counts["problems"] += problems
        pose = unit[2] if unit[2] is not None else dict(frames[0].positions) if frames else None
        if bracket is not None:
            flat, f, var = geometry.samples(frames, pose, cal, shape, bracket)
            if unit[2] is not None:  # a fly frame: the irradiance averaged over its exposure
                c = exposure_average_correction(geometry.irradiance_factor, unit[1])
                f, var = f * c, var * (c * c)
            counts["samples"] += table.add_unit(flat, f, var)
        elif frames:
            s = pose_samples(rig, frames, cal, noise, pose=pose, camera=camera, stage=stage, shape=shape)
            if unit[2] is not None:
                m = s["mask"]

                def factor(p, m=m):
                    g = placed_geometry(rig.model, camera or rig.camera, stage, {**rig.model.home_pose(), **p})
                    return np.maximum(g.wi[..., 2][m], 0.0) / g.light_distance[m] ** 2

                c = exposure_average_correction(factor, unit[1])
                s = {**s, "f": s["f"] * c, "var": s["var"] * c * c}
            counts["samples"] += add_samples(table, s)
        if frames:
            counts["frames"] += len(frames)
            counts["pixels"] += sum(f.raw.size for f in frames)
        if step is not None and last[unit[0]] == i:
            step(1)
    return table, counts


def frame_units(entries: dict) -> list[tuple]:
    """The units a chunk reduces, in order: (pose, its journal frame entries, None) for a pose's bracket (its
    geometry the frames' read-back positions), and for a fly scan's sweep group, one (pose, the frames of one
    frame index across the bracket's sweeps, mid-exposure pose) per frame index: those frames are centred on
    one position (gonio.acquisition.fly), so they merge as a bracket, and their pixels are binned with the
    geometry at mid-exposure — the mean of the positions stamped at each exposure's start and end (decision
    0030: the blur the plan bounds is under a fraction of a bin)."""
    units = []
    for p in sorted(entries):
        es = entries[p]
        fly = [e for e in es if isinstance(e.get("sweep"), dict)]
        if not fly:
            units.append((p, es, None))
            continue
        by_k: dict[int, list[dict]] = {}
        for e in fly:
            by_k.setdefault(int(e["sweep"]["frame"]), []).append(e)
        for k in sorted(by_k):
            units.append((p, by_k[k], unit_pose(by_k[k])))
    return units


def unit_pose(entries: list[dict], at: float = 0.5) -> dict:
    """The pose of a fly unit's frames at fraction ``at`` of their exposures (0: the start, 0.5: mid-exposure,
    1: the end), from the positions stamped at both, averaged over the bracket's frames."""
    return {a: float(np.mean([(1.0 - at) * e["positions"][a] + at * e["positions_end"][a] for e in entries]))
            for a in entries[0]["positions"]}


def _ordered(fn, keys, workers: int):
    """(key, fn(key)) in the keys' order, fn running on ``workers`` threads (at least one ahead of the
    caller, which works on the results meanwhile), at most workers + 1 results held at once: memory stays
    that of a few poses, however many there are."""
    keys = list(keys)
    if not keys:
        return
    ahead = max(1, int(workers)) + 1
    with ThreadPoolExecutor(max_workers=max(1, int(workers))) as pool:
        pending = [pool.submit(fn, k) for k in keys[:ahead]]
        for i, k in enumerate(keys):
            cur = pending.pop(0).result()
            if i + ahead < len(keys):
                pending.append(pool.submit(fn, keys[i + ahead]))
            yield k, cur


def chunks_of(by_pose: dict, chunk_poses: int | None) -> list[dict]:
    """The poses in sorted order, ``chunk_poses`` at a time (all in one chunk for None)."""
    keys = sorted(by_pose)
    n = len(keys) if not chunk_poses else int(chunk_poses)
    return [{k: by_pose[k] for k in keys[i:i + n]} for i in range(0, len(keys), max(n, 1))] or [{}]


def new_counts() -> dict:
    """A chunk's counts before its first pose (see :func:`reduce_chunk`)."""
    return {"frames": 0, "samples": 0, "pixels": 0, "problems": []}


def add_counts(total: dict, c: dict) -> dict:
    """``c``'s counts added into ``total`` (returned)."""
    for k in ("frames", "samples", "pixels"):
        total[k] += c[k]
    total["problems"] += c["problems"]
    return total


def merge_chunks(results) -> tuple[BRDFTable, dict]:
    """The chunks' (table, counts), merged in the order given (:meth:`BRDFTable.merge` is exact; the order
    fixes the last bits of the sums, so the same chunks in the same order give the same table, bit for bit)."""
    table, counts = None, new_counts()
    for t, c in results:
        table = t if table is None else table.merge(t)
        add_counts(counts, c)
    return table, counts


def finish(run, table: BRDFTable, counts: dict, n_poses: int, problems: list[str], incomplete: list[str]) -> dict:
    """A reduced run's report, and its completeness in the table's metadata. ``problems``: the journalled
    frames missing or damaged (:func:`run_frames`); ``incomplete``: :func:`run_incomplete`'s reasons."""
    n_missing = len(problems)
    problems = problems + counts["problems"]
    incomplete = list(incomplete)
    if n_missing:
        incomplete.append(f"{n_missing} journalled frame{'s' * (n_missing != 1)} missing or damaged (gonio acquire "
                          "--resume captures them again)")
    if len(problems) > n_missing:
        k = len(problems) - n_missing
        incomplete.append(f"{k} frame{'s' * (k != 1)} that could not be decoded")
    table.metadata["complete"] = not incomplete
    if incomplete:
        table.metadata["incomplete"] = "; ".join(incomplete)
    green = np.zeros(table.count.shape, dtype=bool)
    green[..., 1] = True
    ok = np.flatnonzero(green & (table.count > 0) & (table.mean > 0))  # measured green bins, mean > 0
    se, mean = table.std_error(where=np.unravel_index(ok, green.shape)), table.mean.reshape(-1)[ok]
    ok = ok.size > 0
    cov = coverage_counts(table)
    return {"frames": counts["frames"], "poses": n_poses, "samples": counts["samples"], "pixels": counts["pixels"],
            "bins_filled": int(np.any(table.measured, axis=-1).sum()), "coverage": cov["fraction"],
            "coverage_counts": cov, "negative_means": negative_means(table),
            "median_relative_stderr": float(np.median(se / mean)) if ok else math.nan,
            "problems": problems, "complete": not incomplete, "incomplete": incomplete}


def run_table_shape(run) -> tuple[int, ...]:
    """The table a run is reduced into: an anisotropic plan's (its ``scheme.table``, four bin counts; issue 31), or
    MERL's. Read from the run's own plan.json; a run without one (or an isotropic plan) is MERL's."""
    from gonio.acquisition.planfile import read_plan
    from gonio.acquisition.planner import plan_table_shape

    path = Path(run) / "plan.json"
    if not path.is_file():
        return MERL_SHAPE
    plan, _ = read_plan(path)
    return plan_table_shape(plan, str(path))


def reduce_run(run, rig: RigFile, cal: Calibration, noise: NoiseModel | None = None, poses=None,
               shape=None, progress=None, camera=None, stage=None,
               chunk_poses: int | None = None) -> tuple[BRDFTable | AnisoTable, dict]:
    """Reduce a run directory (optionally only ``poses``) to a table; returns
    (table, report). Damaged or unreadable frames are reported and skipped.
    ``progress``, if given, is called once with the number of poses and
    returns the function called after each pose (a progress bar's update).
    ``camera`` and ``stage``: a geometric calibration (see pose_samples).
    ``chunk_poses``: reduce the poses that many at a time, each chunk into a
    table of its own, merged in order — what ``gonio reduce --dask`` does with
    the same chunks, bit for bit (None: one chunk, the whole run). ``shape``: the table's bins; None: the
    run's own (:func:`run_table_shape`: an anisotropic plan's 4D table, else MERL's)."""
    run = Path(run)
    shape = run_table_shape(run) if shape is None else tuple(shape)
    noise = noise or NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    by_pose, problems = run_frames(run)
    incomplete = run_incomplete(run)
    if poses is not None:
        by_pose = {p: v for p, v in by_pose.items() if p in set(poses)}
    step = progress(len(by_pose)) if progress is not None else None
    table, counts = merge_chunks(reduce_chunk(run, rig, cal, noise, c, shape, camera, stage, step)
                                 for c in chunks_of(by_pose, chunk_poses))
    return table, finish(run, table, counts, len(by_pose), problems, incomplete)


def run_incomplete(run) -> list[str]:
    """Why a run's journal says it is not finished (empty if it is): a run is
    complete when its journal's last ``session``/``stopped``/``end`` entry is
    an ``end`` — the engine writes it after the last pose, so a run killed,
    interrupted or stopped by a device, or still being written, has none. The
    frames themselves are checked by the reducer (missing or damaged ones make
    a finished run incomplete too)."""
    run = Path(run)
    entries = [e for e in Journal(run / "journal.jsonl").read() if isinstance(e, dict)]
    why = []
    holder = lock_holder(run) if lock_holder is not None else None
    if holder is not None:
        why.append(f"it is being written now ({holder})")
    if not entries:
        return why + ["its journal is empty: nothing was captured"]
    life = [e for e in entries if e.get("type") in ("session", "stopped", "end")]
    last = life[-1] if life else {}
    if last.get("type") == "stopped":
        why.append(f"it stopped before its end ({last.get('reason', 'no reason recorded')}); resume it with gonio "
                   "acquire --resume")
    elif last.get("type") != "end" and holder is None:
        poses = len({e.get("pose") for e in entries if e.get("type") == "pose_done"})
        why.append(f"its journal has no end entry, so it was killed mid-run ({poses} pose{'s' * (poses != 1)} "
                   "finished); resume it with gonio acquire --resume")
    return why
