"""Adaptive acquisition in rounds: a pilot, a fit, then poses where they buy the most accuracy per second
(``gonio acquire --adaptive``; issue 20, decision 0036).

A round is an ordinary plan and run (the planner's ``listed`` scheme, the engine, the reducer): nothing here
touches a device. The folder ``OUT`` holds::

    adaptive.json        the settings, the rig, the scene and calibration (written once)
    journal.jsonl        one fsynced line per step: planned, measured, fitted, stopped
    calibration.json     a white reference measured at the start (simulated rigs, when none is given)
    round-KK/plan.json   round KK's plan (round 00: the pilot)
    round-KK/scene.toml  simulated rigs: the scene reseeded for the round (seed + KK), so that no two rounds
                         repeat one noise
    round-KK/run/        the round's run directory (manifest, journal, frames)
    round-KK/table.npz   the round's reduced table
    round-KK/material.toml  the model fitted to every round up to KK
    table.npz            every round's table merged (exact), at the stop
    material.toml        the last fitted model

Each step's files are written (atomically) before its journal line, so a crash anywhere — kill -9 mid-round
included — is resumed by ``--resume``: the last line says what was done; a round planned but not measured is
resumed by the engine from its own journal, a round measured but not fitted is fitted, and so on. Every
decision is made from files read back from disk, so a resumed run makes the choices an uninterrupted one makes.

Stopping: at the target (the predicted log error of the filled table at most ``target_error``), at the budget
(rig seconds), or when a round bought — or the next one is predicted to buy — less than ``min_gain`` of the
error. Each round may spend up to (growth − 1) × the rig time spent so far (rounds double the total by
default), at least the pilot's.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gonio.acquisition.brackets import _coarse_camera, bracket_for, predicted_radiance
from gonio.acquisition.engine import AcquireOptions, RunStopped, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, _poses_sphere, make_plan
from gonio.acquisition.rundir import Journal, lock_run
from gonio.base.errors import InputError
from gonio.base.files import atomic_write, fsync_dir
from gonio.base.tomlfile import dumps_toml, read_toml
from gonio.physics.brdf import load_material
from gonio.physics.geometry import to_half_diff
from gonio.physics.table import reachable_bins, read_table, write_table
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import reduce_run
from gonio.rigs.kinematics import Sphere, Unreachable
from gonio.rigs.rigfile import RigFile
from gonio.studies.adaptive import (
    BAND_FACTOR,
    CANDIDATES_PER_REGION,
    Candidate,
    ErrorMap,
    bin_target,
    block_regions,
    choose,
    cos_i,
    footprint,
    log_noise2,
    slice_regions,
)
from gonio.studies.compare import material_table
from gonio.studies.fit import compare_families, fit_table, material_doc, parse_model

__all__ = ["AdaptiveOptions", "run_adaptive", "stop_reason", "next_round_reason", "table_error", "pilot_options", "FORMAT"]

FORMAT = "gonio-adaptive"
VERSION = 1
#: the pixel grid a candidate's footprint is predicted on: about this many pixels (every pixel of a small camera:
#: with 3,000 the 256² sphere's slices were predicted to cover a tenth of the bins they did, and rounds stopped
#: for a gain they underestimated)
FOOTPRINT_PIXELS = 20_000
#: the bins a sphere's poses cover, per rig file and table shape (_Maker.reach)
_REACH: dict = {}
#: a round aims at this fraction of the target error (see _plan_round)
AIM = 0.95


@dataclass(frozen=True)
class AdaptiveOptions:
    """The settings of an adaptive acquisition (module docstring)."""

    target_error: float
    budget_s: float | None = None  # rig seconds; None: no budget (the target or min_gain stops it)
    min_gain: float = 0.05  # a round must lower the predicted error by at least this fraction
    growth: float = 2.0
    model: str | None = None  # a family (gonio fit's names); None: the best of gonio fit --compare on the pilot
    snr: float = 20.0
    pilot_stride: tuple | None = None  # merl-grid stride of the pilot; None: pilot_options' default

    def __post_init__(self):
        if not (isinstance(self.target_error, int | float) and math.isfinite(self.target_error)
                and self.target_error >= 0):
            raise InputError("--target-error", f"expected a log error >= 0, got {self.target_error!r}")
        if self.budget_s is not None and not (math.isfinite(self.budget_s) and self.budget_s > 0):
            raise InputError("--budget", f"expected rig seconds > 0, got {self.budget_s!r}")
        if not (math.isfinite(self.min_gain) and 0 <= self.min_gain < 1):
            raise InputError("--min-gain", f"expected a fraction in [0, 1), got {self.min_gain!r}")
        if not (math.isfinite(self.growth) and self.growth > 1):
            raise InputError("growth", f"expected a factor > 1, got {self.growth!r}")
        if self.model is not None:
            parse_model(self.model)


def pilot_options(rig: RigFile, opt: AdaptiveOptions) -> PlanOptions:
    """The pilot: a coarse merl-grid (gonio4: every 30th bin per axis, 21 poses; the sphere: every 30th θd
    slice), on the generic prior — seconds of rig time, enough to fit a model to."""
    sphere = isinstance(rig.model, Sphere)
    stride = tuple(opt.pilot_stride) if opt.pilot_stride else ((1, 30, 1) if sphere else (30, 30, 60))
    return PlanOptions("merl-grid", stride=stride, snr=opt.snr)


# ------------------------------------------------------------------ the error
def table_error(table, model_values, reachable=None) -> dict:
    """The predicted log error of ``table`` filled by nearest measured bin, with ``model_values`` (shape +
    (3,)) for the truth, and its band (module docstring of :mod:`gonio.studies.adaptive`): {predicted,
    misfit (D), unreachable (the share of the prediction from bins the rig cannot reach), band: [low, high],
    map (the ErrorMap)}.

    ``reachable`` (bool, shape): the bins the rig can measure. Beyond them the predicted error is the model's
    extrapolation alone, which no round can check or lower (a Lambertian fitted with a faint specular lobe
    predicts a grazing rise there that the truth has not): that share, U, may be anything from none to twice
    the model's, so the band is [max(0, P_reach − 2D), P + 2D + U], P_reach being the reachable bins' share."""
    mean = table.mean
    se = table.std_error()
    emap = ErrorMap(model_values, table.measured, mean, log_noise2(mean, se, cos_i(table.shape)))
    src = emap.src & emap.up[..., None]
    c = np.broadcast_to(emap.cos[..., None], src.shape)[src]
    r = np.log1p(np.maximum(mean[src], 0.0) * c) - emap.lm[src]
    w = np.broadcast_to(emap.w[..., None], src.shape)[src]
    excess = np.maximum(r * r - emap.noise2[src], 0.0)
    d = math.sqrt(float(np.sum(w * excess)) / max(float(w.sum()), 1e-300))
    share = emap.share()
    p = math.sqrt(float(share.sum()) / emap.denominator)  # emap.predicted(), from the share taken once
    far = ~np.asarray(reachable, dtype=bool) if reachable is not None else np.zeros(table.shape, dtype=bool)
    u = math.sqrt(float(share[far].sum()) / emap.denominator)
    p_reach = math.sqrt(float(share[~far].sum()) / emap.denominator)
    band = [max(0.0, p_reach - BAND_FACTOR * d), p + BAND_FACTOR * d + u]
    return {"predicted": p, "reachable": p_reach, "misfit": d, "unreachable": u, "band": band, "map": emap}


# ----------------------------------------------------------------- candidates
class _Maker:
    """A rig's candidates (gonio.studies.adaptive.Candidate): a pose at a bin, the bins its frame covers on a
    coarse pixel grid, its bracket for the fitted model, and its cost."""

    def __init__(self, rig: RigFile, model, shape, move_s: float, snr: float):
        self.rig, self.model, self.shape, self.move_s = rig, model, shape, move_s
        cam = rig.camera
        self.cam = _coarse_camera(cam, max(1, int(round(math.sqrt(cam.width * cam.height / FOOTPRINT_PIXELS)))))
        self.home = rig.model.home_pose()
        self.popt = PlanOptions(snr=snr)
        self.sphere = isinstance(rig.model, Sphere)

    def __call__(self, flat: int, region: int) -> Candidate | None:
        t = bin_target(flat, self.shape)
        if self.sphere:
            poses, _ = _poses_sphere(self.rig.model, np.array([t]), self.popt)
            if not poses:
                return None
            axes = poses[0]["axes"]
        else:
            try:
                axes = self.rig.model.inverse(*t, None, current=self.home)
            except Unreachable:
                return None
        pose = {**self.home, **axes}
        g = self.rig.model.pixel_geometry(pose, self.cam, window=True)
        ok = g.hit & (g.wi[..., 2] > 0) & (g.wo[..., 2] > 0)
        if not ok.any():
            return None
        th, _, td, pd = to_half_diff(g.wi[ok], g.wo[ok])
        bins = footprint(th, td, np.mod(pd, math.pi), self.shape)
        # the bracket as the round's plan will choose it (the planner's own pixel grid), so that the cost the
        # choice weighs is the rig time the plan takes (a finer grid sees a sphere's highlight the planner's
        # misses, and chose shorter brackets than the plan then ran)
        bracket, _ = bracket_for(self.rig, predicted_radiance(self.rig, self.model, pose), self.popt)
        readout = 0.0 if self.rig.overlapped_readout else self.rig.readout_s * len(bracket)
        cost = float(sum(bracket)) + readout + self.move_s
        return Candidate(t, axes, bins, cost)

    def reach(self) -> np.ndarray:
        """The bins some pose of the rig covers (bool, shape): within its θd range; on the sphere, where a
        frame holds a θd slice but not every (θh, φd) of it, the union of the slices' footprints."""
        reach = reachable_bins(self.shape, self.rig.model.theta_d_range())
        if not self.sphere:
            return reach
        key = (self.rig.spec, self.rig.sha256, tuple(self.shape))
        if key in _REACH:  # the footprints are geometry alone: the same every round
            return _REACH[key]
        seen = np.zeros(self.shape, dtype=bool)
        for j in np.nonzero(reach.any(axis=(0, 2)))[0]:
            ks = np.nonzero(reach[:, j, :].any(axis=0))[0]
            i = int(np.nonzero(reach[:, j, ks[len(ks) // 2]])[0][0])
            c = self(int(np.ravel_multi_index((i, j, int(ks[len(ks) // 2])), self.shape)), int(j))
            if c is not None:
                seen.reshape(-1)[c.sources] = True
        out = seen & reach
        out.setflags(write=False)
        _REACH[key] = out
        return out


# ------------------------------------------------------------------- journal
class _Journal(Journal):
    """journal.jsonl: the run journal's append-only, fsynced lines (gonio.acquisition.rundir), one per step,
    typed "adaptive"; a last line cut short by a kill is dropped on reading (the journal backed up first): its
    step is redone, and every step rewrites the same files."""

    def read(self) -> list[dict]:
        return super().read(repair=True)

    def append(self, entry: dict) -> None:
        super().append({"type": "adaptive", **entry})


def _spent(rounds: list[dict]) -> float:
    """The rig time the measured rounds took."""
    return sum(x["measured"]["rig_time_s"] for x in rounds)


def _round_dir(out: Path, k: int) -> Path:
    return out / f"round-{k:02d}"


def _reseeded(scene: Path, path: Path, k: int) -> Path:
    """A copy of a simulated scene with its seed moved by ``k`` (and a relative material made absolute)."""
    doc = read_toml(scene, "scene")
    sc = doc.setdefault("scene", {})
    sc["seed"] = int(sc.get("seed", 1)) + k
    m = sc.get("material")
    if isinstance(m, str) and (scene.parent / m).is_file():
        sc["material"] = str((scene.parent / m).resolve())
    atomic_write(path, dumps_toml(doc).encode())
    return path


# ----------------------------------------------------------------------- run
def run_adaptive(rig: RigFile, out, opt: AdaptiveOptions | None = None, scene: str | None = None,
                 calibration=(), resume: bool = False, quiet: bool = True, say=None, on_round=None) -> dict:
    """Run (or resume) an adaptive acquisition into the folder ``out`` (module docstring). ``say(line)`` gets
    a line per step; ``on_round(k, table, record)`` the merged table after each round's fit (the trade-off
    study compares it with the truth). Returns the record: rounds, stop reason, paths."""
    out = Path(out)
    say = say or (lambda line: None)
    manifest_path = out / "adaptive.json"
    if out.exists() and not out.is_dir():
        raise InputError(str(out), "is a file; --out names a folder for the acquisition (new or empty)")
    if not out.parent.is_dir():
        raise InputError(str(out), f"the folder {str(out.parent)!r} does not exist")
    if resume:
        man = _read_manifest(manifest_path, out)
        if man["rig"]["name"] != rig.name or man["rig"].get("sha256") != rig.sha256:
            raise InputError(str(out), f"was acquired on rig {man['rig']['spec']!r} ({man['rig']['name']}); resume it "
                             "on the same rig file, unchanged")
        stored = _stored_options(man, manifest_path)
        if opt is not None and opt != stored:
            raise InputError("--resume", "continues the acquisition with the settings it was started with; leave "
                             "out --target-error, --budget and the other settings (or give them as they were)")
        for flag, given, kept in (("--scene", scene, man.get("scene")), ("--calibration", list(calibration), None)):
            if given and (flag == "--calibration" or str(Path(given).resolve()) != kept):
                raise InputError(flag, "the acquisition keeps the scene and calibrations it was started with "
                                 f"({manifest_path}); leave it out on --resume")
        opt = stored
    else:
        if opt is None:
            raise InputError("--adaptive", "needs --target-error")
        if out.exists() and any(out.iterdir()):
            raise InputError(str(out), "already exists and is not empty; choose a new --out (or --resume it)")
    made = not out.exists()
    try:
        out.mkdir(exist_ok=True)
    except OSError as e:
        raise InputError(str(out), f"cannot be made ({e.strerror})") from None
    lock = lock_run(out)
    try:
        if not resume:
            try:
                man = _start(rig, out, opt, scene, calibration)
            except BaseException:
                # a refused start leaves nothing: the folder was new or empty
                lock.release()
                lock = None
                if made:
                    shutil.rmtree(out)
                else:
                    for p in out.iterdir():
                        shutil.rmtree(p) if p.is_dir() else p.unlink()
                raise
        return _loop(rig, out, opt, man, quiet, say, on_round)
    finally:
        if lock is not None:
            lock.release()


def _read_manifest(path: Path, out: Path) -> dict:
    if not path.is_file():
        raise InputError(str(out), "holds no adaptive acquisition to resume (no adaptive.json); start one without "
                         "--resume")
    try:
        man = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(str(path), f"cannot be read as JSON ({e})") from None
    if not isinstance(man, dict) or man.get("format") != FORMAT or man.get("version") != VERSION:
        raise InputError(str(path), f"not a {FORMAT} version {VERSION} file", field="format")
    for key, kind in (("rig", dict), ("options", dict), ("calibration", list)):
        if not isinstance(man.get(key), kind):
            raise InputError(str(path), f"missing or not a {kind.__name__}", field=key)
    return man


def _stored_options(man: dict, path: Path) -> AdaptiveOptions:
    o = dict(man["options"])
    try:
        o["pilot_stride"] = tuple(o["pilot_stride"]) if o.get("pilot_stride") else None
        return AdaptiveOptions(**o)
    except TypeError as e:
        raise InputError(str(path), f"the settings are not gonio's ({e})", field="options") from None


def _start(rig, out: Path, opt: AdaptiveOptions, scene, calibration) -> dict:
    from gonio.calibration.white import measure_white_reference
    from gonio.rigs.caldocs import load_calibrations

    paths = [str(Path(p).resolve()) for p in calibration]
    cs = load_calibrations(paths, rig) if paths else None
    if cs is None or cs.radiometric is None:
        if rig.backend != "sim":
            raise InputError("--calibration", "an adaptive acquisition reduces every round: give a radiometric "
                             "calibration (gonio calibrate white-reference or radiometric)")
        measure_white_reference(rig, 0.98, out / "calibration.json", scene=scene)
        paths.append(str((out / "calibration.json").resolve()))
    man = {"format": FORMAT, "version": VERSION, "rig": {"spec": rig.spec, "name": rig.name, "sha256": rig.sha256},
           "options": {**asdict(opt), "pilot_stride": list(opt.pilot_stride) if opt.pilot_stride else None},
           "scene": str(Path(scene).resolve()) if scene else None, "calibration": paths}
    atomic_write(out / "adaptive.json", (json.dumps(man, indent=1, sort_keys=True) + "\n").encode())
    fsync_dir(out)
    return man


def _loop(rig, out: Path, opt: AdaptiveOptions, man: dict, quiet: bool, say, on_round) -> dict:
    from gonio.rigs.caldocs import load_calibrations

    journal = _Journal(out / "journal.jsonl")
    events = journal.read()
    cs = load_calibrations(man["calibration"], rig)
    noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    scene = Path(man["scene"]) if man.get("scene") else None
    rounds: list[dict] = []
    for e in events:
        if e["event"] == "planned":
            rounds.append({"round": e["round"], "planned": e})
        elif e["event"] in ("measured", "fitted"):
            rounds[-1][e["event"]] = e
    known = merged = None
    stop = next((e for e in events if e["event"] == "stopped"), None)
    if stop is not None:
        say(f"the adaptive acquisition in {out} stopped already: {stop['why']}")
        return {"rounds": rounds, "stopped": stop["why"], "table": str(out / "table.npz")}
    while True:
        if not rounds or "fitted" in rounds[-1]:
            k = len(rounds)
            t0 = time.perf_counter()
            plan = _plan_round(rig, out, opt, k, rounds, say, known)
            if isinstance(plan, str):  # a reason to stop
                return _finish(out, rounds, journal, plan, say, merged[1] if merged and merged[0] == k else None)
            ev = {"event": "planned", "round": k, "poses": len(plan["poses"]),
                  "estimate_s": plan["estimate"]["total_s"], "wall_s": time.perf_counter() - t0,
                  **plan.pop("_choice", {})}
            journal.append(ev)
            rounds.append({"round": k, "planned": ev})
        r = rounds[-1]
        k = r["round"]
        rd = _round_dir(out, k)
        if "measured" not in r:
            run = rd / "run"
            rscene = _reseeded(scene, rd / "scene.toml", k) if scene is not None else None
            t0 = time.perf_counter()
            try:
                acquire(AcquireOptions(rig, str(rd / "plan.json"), str(run), scene=str(rscene) if rscene else None,
                                       resume=(run / "manifest.json").is_file(), quiet=quiet,
                                       calibration=tuple(man["calibration"])))
            except RunStopped as e:  # the engine's hint resumes the round alone; the acquisition resumes whole
                raise RunStopped(f"round {k}: {str(e).split(' Resume with:')[0].split(' resume with:')[0]} Resume "
                                 f"the adaptive acquisition with: gonio acquire --adaptive --rig {rig.spec} --out "
                                 f"{out} --resume") from None
            t1 = time.perf_counter()
            table, rep = reduce_run(run, rig, cs.radiometric, noise, camera=cs.camera, stage=cs.stage)
            t2 = time.perf_counter()
            write_table(table, rd / "table.npz")
            spent = run_rig_time(run)
            ev = {"event": "measured", "round": k, "rig_time_s": spent, "frames": rep["frames"],
                  "bins": rep["bins_filled"], "acquire_wall_s": t1 - t0, "reduce_wall_s": t2 - t1}
            journal.append(ev)
            r["measured"] = ev
        # every round's table merged, as read back from its file (the last merge kept: one file read per round)
        if merged is not None and merged[0] == len(rounds) - 1:
            table = merged[1].merge(read_table(rd / "table.npz"))
        else:
            table = _merged(out, len(rounds))
        merged = (len(rounds), table)
        t0 = time.perf_counter()
        ev, err = _fit_round(rig, out, opt, k, rounds, table)
        # the next plan's inputs as it would read them back (the same files; a resumed run computes them anew)
        known = (k, table, err)
        ev["wall_s"] = time.perf_counter() - t0
        journal.append(ev)
        r["fitted"] = ev
        spent = _spent(rounds)
        say(f"round {k}: {r['measured']['frames']:,} frames of {r['planned']['poses']:,} poses, rig time "
            f"{r['measured']['rig_time_s']:.0f} s (total {spent:.0f} s); fitted {ev['family']}; predicted log error "
            f"of the filled table {ev['predicted']:.4g} (band {ev['band'][0]:.4g}–{ev['band'][1]:.4g}; "
            f"{ev['unreachable']:.2g} of it from bins this rig cannot reach)")
        if on_round is not None:
            on_round(k, table, {**r, "spent_s": spent})


def run_rig_time(run: Path) -> float:
    """A run's rig time over all its sessions, from its journal: each session's clock starts at its own connect,
    so a resumed run adds its killed session's (to its last journalled entry: a frame cut off by the kill was
    never written) to the rest."""
    total, start, last = 0.0, None, None
    for e in Journal(Path(run) / "journal.jsonl").read():
        if e.get("type") == "session":
            if start is not None:
                total += last - start
            start = last = float(e["started"]["rig_time_s"])
        elif start is not None and isinstance(e.get("rig_time_s"), int | float):
            last = float(e["rig_time_s"])
    return total + (last - start if start is not None else 0.0)


def _merged(out: Path, n: int):
    table = None
    for k in range(n):
        t = read_table(_round_dir(out, k) / "table.npz")
        table = t if table is None else table.merge(t)
    return table


def _fit_round(rig, out: Path, opt: AdaptiveOptions, k: int, rounds: list[dict], table) -> tuple[dict, dict]:
    """Fit the merged table (the family chosen on the pilot, refined from the last round's parameters), write
    the model, and predict the error from the model as read back (the resumed path's)."""
    prev = rounds[k - 1]["fitted"] if k > 0 else None
    if prev is not None:
        fam = parse_model(prev["family"])
        res = fit_table(table, fam, "log", x0=np.asarray(prev["x"]))
    elif opt.model is not None:
        res = fit_table(table, parse_model(opt.model), "log")
    else:
        res = compare_families(table, "log")[0]
    rd = _round_dir(out, k)
    doc = material_doc(res, f"adaptive-round-{k:02d}")
    atomic_write(rd / "material.toml", dumps_toml(doc).encode())
    model = load_material(rd / "material.toml")
    err = table_error(table, material_table(model, table.shape), _Maker(rig, model, table.shape, 0.0, opt.snr).reach())
    return {"event": "fitted", "round": k, "family": res.family.name, "x": [float(v) for v in res.x],
            "fit_log_rms": res.metrics["log_rms"], "predicted": err["predicted"], "misfit": err["misfit"],
            "reachable": err["reachable"], "unreachable": err["unreachable"], "band": err["band"]}, err


def stop_reason(opt: AdaptiveOptions, spent_s: float, predicted: list[float],
                reachable: list[float] | None = None) -> str | None:
    """Why to stop after the rounds so far (their predicted errors, in order; ``spent_s`` of rig time), or
    None: at the target, at the budget, or when the last round (not the pilot) bought less than
    ``min_gain`` of the error it could buy — the share from bins the rig reaches (``reachable``, in order;
    default: all of it): the rest no round lowers, and a round judged by the whole would look idle."""
    p = predicted[-1]
    buyable = reachable if reachable is not None else predicted
    if p <= opt.target_error:
        return f"the predicted error {p:.4g} is at the target {opt.target_error:g}"
    if opt.budget_s is not None and spent_s >= opt.budget_s:
        return f"the budget is spent ({spent_s:.0f} s of {opt.budget_s:g} s)"
    if len(buyable) >= 3:  # the pilot's round says where the error is; the rounds after it say what time buys
        before, now = buyable[-2], buyable[-1]
        if before > 0 and (before - now) / before < opt.min_gain:
            return (f"round {len(buyable) - 1} lowered the error it can buy (predicted, in the bins this rig reaches) "
                    f"by {100 * (before - now) / before:.1f} %, less than the {100 * opt.min_gain:g} % a round must buy")
    return None


def next_round_reason(opt: AdaptiveOptions, predicted: float, after: float, chosen: int,
                      budget_s: float = math.inf, buyable: float | None = None,
                      buyable_after: float | None = None) -> str | None:
    """Why not to run the round chosen (``chosen`` poses in ``budget_s`` of rig time, predicted to take the error
    from ``predicted`` to ``after``; its reachable share from ``buyable`` to ``buyable_after``, default the
    same), or None: nothing chosen, or a round that neither reaches the target nor buys ``min_gain`` of the
    error it can buy."""
    b0 = predicted if buyable is None else buyable
    b1 = after if buyable_after is None else buyable_after
    if not chosen:
        return (f"no reachable pose is predicted to lower the error within the round's {budget_s:.0f} s of rig time"
                if math.isfinite(budget_s) else "no reachable pose is predicted to lower the error")
    if after > opt.target_error and (b0 <= 0 or (b0 - b1) / b0 < opt.min_gain):
        gain = 100 * (b0 - b1) / b0 if b0 > 0 else 0.0
        return (f"the next round is predicted to lower the error it can buy by {gain:.1f} %, less than the "
                f"{100 * opt.min_gain:g} % a round must buy")
    return None


def _plan_round(rig, out: Path, opt: AdaptiveOptions, k: int, rounds: list[dict], say, known=None):
    """Round k's plan, written to its folder: the pilot, or the poses chosen for the last fit; or the reason
    to stop. ``known``: (round, merged table, table_error) of the last fit when this process made it — the
    values reading its files back gives (and what a resumed run computes)."""
    rd = _round_dir(out, k)
    rd.mkdir(exist_ok=True)
    if k == 0:
        plan = make_plan(rig, pilot_options(rig, opt))
        write_plan(plan, rd / "plan.json")
        return plan
    spent = _spent(rounds)
    why = stop_reason(opt, spent, [x["fitted"]["predicted"] for x in rounds],
                      [x["fitted"].get("reachable", x["fitted"]["predicted"]) for x in rounds])
    if why:
        return why
    p = rounds[-1]["fitted"]["predicted"]
    # the round's share from the plans' estimates (what a crash and its resume cost in rig time must not change
    # the choice: a resumed acquisition chooses as an uninterrupted one); the budget from the rig time spent
    planned = [x["planned"]["estimate_s"] for x in rounds]
    budget = max(planned[0], (opt.growth - 1.0) * sum(planned))
    if opt.budget_s is not None:
        budget = min(budget, opt.budget_s - spent)
    model = load_material(_round_dir(out, k - 1) / "material.toml")
    if known is not None and known[0] == k - 1:
        table, err = known[1], known[2]
    else:
        table = _merged(out, k)
        err = table_error(table, material_table(model, table.shape),
                          _Maker(rig, model, table.shape, 0.0, opt.snr).reach())
    emap = err["map"]
    last_plan = json.loads((_round_dir(out, k - 1) / "plan.json").read_text())
    e = last_plan["estimate"]
    move_s = (e["moving_s"] + e["settling_s"]) / max(1, e["poses"])
    nu2 = float(np.median(emap.noise2[emap.src]))
    shape = table.shape
    regions = slice_regions(shape) if isinstance(rig.model, Sphere) else block_regions(shape)  # one frame: a slice
    allowed = reachable_bins(shape, rig.model.theta_d_range()) & ~emap.src.all(axis=-1)
    maker = _Maker(rig, model, shape, move_s, opt.snr)
    # aimed a little below the target: a round's realised error came out 2–3 % above its prediction on gonio4
    # (the footprints are predicted on a coarse pixel grid; decision 0036)
    sphere = isinstance(rig.model, Sphere)
    chosen, after = choose(emap, regions, allowed, maker, budget, AIM * opt.target_error, nu2,
                           tries=1 if sphere else CANDIDATES_PER_REGION, one_pose_per_region=sphere)
    if not chosen and opt.budget_s is not None and budget >= opt.budget_s - spent - 1e-9:  # the cap binds
        return (f"the budget is spent ({spent:.0f} s of {opt.budget_s:g} s: no pose fits in the {budget:.0f} s "
                "left)")
    # the unreachable share is the same before and after (no pose lowers it; the shares add in squares)
    u2 = err["unreachable"] ** 2
    why = next_round_reason(opt, p, after, len(chosen), budget, math.sqrt(max(p * p - u2, 0.0)),
                            math.sqrt(max(after * after - u2, 0.0)))
    if why:
        return why
    targets = tuple(tuple(c.target) for c in chosen)
    prior = read_toml(_round_dir(out, k - 1) / "material.toml", "material")
    plan = make_plan(rig, PlanOptions("listed", targets=targets, snr=opt.snr, prior=prior))
    write_plan(plan, rd / "plan.json")
    plan["_choice"] = {"predicted_after": after, "budget_s": budget, "chosen": len(chosen),
                       "chosen_cost_s": float(sum(c.cost_s for c in chosen))}
    say(f"round {k}: chose {len(chosen):,} poses for {budget:.0f} s of rig time (plan: "
        f"{plan['estimate']['total_s']:.0f} s); predicted log error {p:.4g} → {after:.4g}")
    return plan


def _finish(out: Path, rounds: list[dict], journal: _Journal, why: str, say, table=None) -> dict:
    table = table.copy() if table is not None else _merged(out, len(rounds))
    table.metadata = {**table.metadata, "adaptive_rounds": len(rounds), "adaptive_stop": why}
    write_table(table, out / "table.npz")
    last = _round_dir(out, len(rounds) - 1) / "material.toml"
    atomic_write(out / "material.toml", last.read_bytes())
    spent = _spent(rounds)
    journal.append({"event": "stopped", "why": why, "rig_time_s": spent})
    f = rounds[-1]["fitted"]
    say(f"stopped after {len(rounds)} rounds and {spent:.0f} s of rig time: {why}; predicted log error "
        f"{f['predicted']:.4g} (band {f['band'][0]:.4g}–{f['band'][1]:.4g}); wrote {out / 'table.npz'} and "
        f"{out / 'material.toml'} ({f['family']})")
    return {"rounds": rounds, "stopped": why, "table": str(out / "table.npz")}

