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

import hashlib
import json
import math
import os
import re
import shutil
import signal
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gonio.acquisition.brackets import _coarse_camera, bracket_for, predicted_radiance
from gonio.acquisition.engine import AcquireOptions, RunStopped, acquire
from drivers.errors import DeviceError
from gonio.acquisition.planfile import plan_hash, write_plan
from gonio.acquisition.planner import PlanOptions, _poses_sphere, make_plan
from gonio.acquisition.rundir import (
    LOCK_FILE,
    Journal,
    frame_problem,
    last_frames,
    lock_holder,
    lock_run,
    remove_stale_temporaries,
)
from gonio.base.errors import InputError
from gonio.base.files import atomic_write, fsync_dir, sha256_file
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

__all__ = ["AdaptiveOptions", "run_adaptive", "stop_reason", "next_round_reason", "table_error", "pilot_options",
           "counted_rig_time", "table_digest", "FORMAT"]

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
    study compares it with the truth). Returns the record: rounds, stop reason, paths.

    Raises InputError on bad input (nothing written), RunStopped on an interrupt, a device failure or a full
    disk (every file written is kept; the message names the resume command)."""
    out = Path(out)
    say = say or (lambda line: None)
    manifest_path = out / "adaptive.json"
    if out.exists() and not out.is_dir():
        raise InputError(str(out), "is a file; --out names a folder for the acquisition (new or empty)")
    if not out.parent.is_dir():
        raise InputError(str(out), f"the folder {str(out.parent)!r} does not exist")
    leftovers = _start_leftovers(out)  # what a start killed before it wrote adaptive.json left, or None
    if resume and not manifest_path.is_file() and leftovers is not None and opt is not None:
        resume = False  # nothing of it was kept: started again with the settings given
    if resume:
        if not manifest_path.is_file() and leftovers is not None:
            raise InputError(str(out), "was stopped before the acquisition wrote its settings (nothing was measured); "
                             "start it again: give --target-error (and the other settings) instead of --resume")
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
        if out.exists() and leftovers is None and any(out.iterdir()):
            who = lock_holder(out)
            raise InputError(str(out), f"is in use by another gonio process ({who}); choose a new --out" if who else
                             "already exists and is not empty; choose a new --out (or --resume it)")
        man = None
    made = not out.exists()
    try:
        out.mkdir(exist_ok=True)
    except OSError as e:
        raise InputError(str(out), f"cannot be made ({e.strerror})") from None
    lock = lock_run(out)
    resume_cmd = f"gonio acquire --adaptive --rig {rig.spec} --out {out} --resume"
    watch = _SigintWatch()
    try:
        with watch:
            if man is None:
                try:
                    man = _start(rig, out, opt, scene, calibration)
                except BaseException:
                    # a refused start leaves nothing: the folder was new or empty (or held a killed start's
                    # leftovers, which nothing needs)
                    lock.release()
                    lock = None
                    if made:
                        shutil.rmtree(out, ignore_errors=True)
                    else:
                        for p in out.iterdir():
                            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
                    raise
            else:
                man = _read_manifest(manifest_path, out)  # again under the lock: its holder may have changed it
            return _loop(rig, out, opt, man, quiet, say, on_round, resume, watch)
    except KeyboardInterrupt:
        raise RunStopped(f"interrupted; every file written is kept. Resume the adaptive acquisition with: "
                         f"{resume_cmd}") from None
    except DeviceError as e:  # the white reference's rig (a round's run stops with RunStopped)
        raise RunStopped(f"stopped: {e}. After fixing the rig, resume the adaptive acquisition with: "
                         f"{resume_cmd}") from None
    except OSError as e:  # a full disk, a folder made read-only: every file is written atomically, so the step
        # that failed is redone
        what = f"cannot write {e.filename} ({e.strerror})" if e.filename else f"cannot write the acquisition ({e})"
        raise RunStopped(f"stopped: {what}. After freeing space (or making {out} writable), resume the adaptive "
                         f"acquisition with: {resume_cmd}") from None
    finally:
        if lock is not None:
            lock.release()


class _SigintWatch:
    """Sees every Ctrl+C of its span, the ones a handler swallowed included: the engine takes SIGINT for a flag
    it checks between frames, so one that comes during a round's last frame ends nothing (the run is complete)
    and would be lost; Python writes each signal it handles to the wakeup descriptor, whoever handles it."""

    def __init__(self):
        self.r = self.w = None
        self.old = -1

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self.r, self.w = os.pipe()
            os.set_blocking(self.r, False)
            os.set_blocking(self.w, False)
            self.old = signal.set_wakeup_fd(self.w, warn_on_full_buffer=False)
        return self

    def check(self) -> None:
        """Raise KeyboardInterrupt when a SIGINT came since the last look."""
        if self.r is None:
            return
        try:
            got = os.read(self.r, 4096)
        except BlockingIOError:
            return
        if signal.SIGINT in got:
            raise KeyboardInterrupt

    def __exit__(self, *exc):
        if self.r is not None:
            signal.set_wakeup_fd(self.old)
            os.close(self.r)
            os.close(self.w)
            self.r = self.w = None


#: what a start killed before it wrote adaptive.json leaves in OUT (decision 0037)
_START_LEFTOVER = re.compile(r"\.lock|\.calibration\.json\.partial|\.(adaptive|calibration)\.json\..+\.tmp")


def _start_leftovers(out: Path) -> list[Path] | None:
    """The leftovers of a start killed before it wrote its settings (a stale lock, a white reference's staging
    folder, a temporary), when OUT holds those alone and no process holds its lock; else None."""
    if not out.is_dir() or (out / "adaptive.json").exists():
        return None
    found = sorted(out.iterdir())
    if not found or not all(_START_LEFTOVER.fullmatch(p.name) for p in found):
        return None
    who = lock_holder(out)
    if who:
        raise InputError(str(out), f"is in use by another gonio process ({who}); let it finish or stop it")
    return found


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
    rig = man["rig"]
    for key in ("spec", "name"):
        if not (isinstance(rig.get(key), str) and rig[key]):
            raise InputError(str(path), f"expected a string, got {rig.get(key)!r} (the file was edited or damaged)",
                             field=f"rig.{key}")
    if not all(isinstance(c, str) and c for c in man["calibration"]):
        raise InputError(str(path), f"expected a list of calibration files, got {man['calibration']!r}",
                         field="calibration")
    if man.get("scene") is not None and not isinstance(man["scene"], str):
        raise InputError(str(path), f"expected the scene file (a string) or null, got {man['scene']!r}", field="scene")
    return man


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


#: each stored setting: (what it must be, its check)
_SETTINGS = {
    "target_error": ("a log error >= 0", lambda v: _is_number(v) and v >= 0),
    "budget_s": ("rig seconds > 0, or null (no budget)", lambda v: v is None or (_is_number(v) and v > 0)),
    "min_gain": ("a fraction in [0, 1)", lambda v: _is_number(v) and 0 <= v < 1),
    "growth": ("a factor > 1", lambda v: _is_number(v) and v > 1),
    "model": ("a model family (gonio fit's names), or null", lambda v: v is None or isinstance(v, str)),
    "snr": ("a signal-to-noise ratio > 0", lambda v: _is_number(v) and v > 0),
    "pilot_stride": ("three merl-grid strides (integers >= 1), or null",
                     lambda v: v is None or (isinstance(v, list) and len(v) == 3
                                             and all(isinstance(x, int) and not isinstance(x, bool) and x >= 1
                                                     for x in v))),
}


def _stored_options(man: dict, path: Path) -> AdaptiveOptions:
    """The settings adaptive.json keeps, each checked (InputError naming the field and what it must be)."""
    o = dict(man["options"])
    unknown = sorted(set(o) - set(_SETTINGS))
    if unknown:
        raise InputError(str(path), f"unknown setting {unknown[0]!r}: the settings are not gonio's (the file was "
                         f"edited, or written by another program); expected {', '.join(_SETTINGS)}", field="options")
    if "target_error" not in o:
        raise InputError(str(path), "missing: the settings are not gonio's (the file was edited or damaged)",
                         field="options.target_error")
    for key, value in o.items():
        what, ok = _SETTINGS[key]
        if not ok(value):
            raise InputError(str(path), f"expected {what}, got {value!r} (the file was edited or damaged)",
                             field=f"options.{key}")
    o["pilot_stride"] = tuple(o["pilot_stride"]) if o.get("pilot_stride") else None
    try:
        return AdaptiveOptions(**o)
    except InputError as e:  # a model family gonio does not know
        raise InputError(str(path), e.message, field=f"options.{'model' if e.source == '--model' else e.source}") \
            from None


def _start(rig, out: Path, opt: AdaptiveOptions, scene, calibration) -> dict:
    """Check the inputs, then write adaptive.json (first: a start killed after it is resumed)."""
    from gonio.rigs.caldocs import load_calibrations

    paths = [str(Path(p).resolve()) for p in calibration]
    cs = load_calibrations(paths, rig) if paths else None
    if (cs is None or cs.radiometric is None) and rig.backend != "sim":
        raise InputError("--calibration", "an adaptive acquisition reduces every round: give a radiometric "
                         "calibration (gonio calibrate white-reference or radiometric)")
    if scene is not None and not Path(scene).is_file():
        raise InputError(str(scene), "no such scene file")
    for p in out.iterdir():  # a killed start's leftovers (_start_leftovers): nothing of them is kept
        if p.name != LOCK_FILE:
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    man = {"format": FORMAT, "version": VERSION, "rig": {"spec": rig.spec, "name": rig.name, "sha256": rig.sha256},
           "options": {**asdict(opt), "pilot_stride": list(opt.pilot_stride) if opt.pilot_stride else None},
           "scene": str(Path(scene).resolve()) if scene else None, "calibration": paths,
           # no radiometric calibration given: one is measured into OUT/calibration.json (the "calibrated" step)
           "white_reference": cs is None or cs.radiometric is None}
    atomic_write(out / "adaptive.json", (json.dumps(man, indent=1, sort_keys=True) + "\n").encode())
    fsync_dir(out)
    return man


def _calibrate(rig, out: Path, man: dict, journal) -> dict:
    """The "calibrated" step: a white reference measured into OUT/calibration.json when none was given, and
    every calibration's checksum, journalled (the resume's check of them)."""
    from gonio.calibration.white import measure_white_reference

    paths = list(man["calibration"])
    if man.get("white_reference", False):
        scene = man.get("scene")
        measure_white_reference(rig, 0.98, out / "calibration.json", scene=scene)
        paths.append("calibration.json")  # relative to OUT: the acquisition's own, moved with it
    ev = {"event": "calibrated", "calibration": paths,
          "sha256": [sha256_file(_cal_path(out, p)) for p in paths]}
    journal.append(ev)
    return ev


def _cal_path(out: Path, recorded: str) -> Path:
    return Path(recorded) if Path(recorded).is_absolute() else out / recorded


def _calibrations(out: Path, man: dict, events: list[dict]) -> list[str]:
    """The calibration files the rounds are reduced with (absolute): the "calibrated" step's, or in an
    acquisition started before it, those adaptive.json lists (the white reference measured in it appended)."""
    cal = next((e for e in events if e["event"] == "calibrated"), None)
    recorded = cal["calibration"] if cal is not None else man["calibration"]
    return [str(_cal_path(out, p).resolve()) for p in recorded]


def _loop(rig, out: Path, opt: AdaptiveOptions, man: dict, quiet: bool, say, on_round, resume=False,
          watch=None) -> dict:
    from gonio.rigs.caldocs import load_calibrations

    watch = watch or _SigintWatch()
    journal = _Journal(out / "journal.jsonl")
    events, cut = _read_events(journal.path)
    if resume:
        notes = _verify(rig, out, opt, man, events, quiet)  # every refusal before anything is written
        if cut:
            events = journal.read()  # the cut line dropped (the journal backed up first)
        for line in notes:
            say(line)
    elif cut:
        events = journal.read()
    if not any(e["event"] in ("calibrated", "planned") for e in events):
        _calibrate(rig, out, man, journal)
        watch.check()
        events = journal.read()
    calibrations = _calibrations(out, man, events)
    cs = load_calibrations(calibrations, rig)
    noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    scene = Path(man["scene"]) if man.get("scene") else None
    rounds = _rounds(events)
    known = merged = None
    stop = next((e for e in events if e["event"] == "stopped"), None)
    if stop is not None:
        say(f"the adaptive acquisition in {out} stopped already: {stop['why']}")
        return {"rounds": rounds, "stopped": stop["why"], "table": str(out / "table.npz")}
    while True:
        watch.check()
        if not rounds or "fitted" in rounds[-1]:
            k = len(rounds)
            t0 = time.perf_counter()
            plan = _plan_round(rig, out, opt, k, rounds, say, known)
            if isinstance(plan, str):  # a reason to stop
                return _finish(out, rounds, journal, plan, say, merged[1] if merged and merged[0] == k else None)
            ev = {"event": "planned", "round": k, "poses": len(plan["poses"]),
                  "estimate_s": plan["estimate"]["total_s"], "wall_s": time.perf_counter() - t0,
                  "plan_sha256": plan.pop("_sha256"), "plan_digest": plan.pop("_digest"), **plan.pop("_choice", {})}
            watch.check()
            journal.append(ev)
            rounds.append({"round": k, "planned": ev})
        r = rounds[-1]
        k = r["round"]
        rd = _round_dir(out, k)
        if "measured" not in r:
            t0 = time.perf_counter()
            _acquire_round(rig, out, k, man, calibrations, quiet)
            watch.check()  # a Ctrl+C during the round's last frame: the engine finished the run, but it stops here
            t1 = time.perf_counter()
            table, rep = reduce_run(rd / "run", rig, cs.radiometric, noise, camera=cs.camera, stage=cs.stage)
            t2 = time.perf_counter()
            write_table(table, rd / "table.npz")
            ev = {"event": "measured", "round": k, "rig_time_s": run_rig_time(rd / "run"),
                  "counted_s": counted_rig_time(rd / "run", rig), "table_digest": table_digest(table),
                  "table_sha256": sha256_file(rd / "table.npz"),
                  "frames": rep["frames"], "bins": rep["bins_filled"], "acquire_wall_s": t1 - t0,
                  "reduce_wall_s": t2 - t1}
            watch.check()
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
        watch.check()
        journal.append(ev)
        r["fitted"] = ev
        spent = _spent(rounds)
        say(f"round {k}: {r['measured']['frames']:,} frames of {r['planned']['poses']:,} poses, rig time "
            f"{r['measured']['rig_time_s']:.0f} s (total {spent:.0f} s); fitted {ev['family']}; predicted log error "
            f"of the filled table {ev['predicted']:.4g} (band {ev['band'][0]:.4g}–{ev['band'][1]:.4g}; "
            f"{ev['unreachable']:.2g} of it from bins this rig cannot reach)")
        if on_round is not None:
            on_round(k, table, {**r, "spent_s": spent})


def _acquire_round(rig, out: Path, k: int, man: dict, calibrations: list[str], quiet: bool) -> None:
    """Run (or resume) round k's plan in round-KK/run: the engine verifies the frames its journal has and
    captures the rest."""
    rd = _round_dir(out, k)
    run = rd / "run"
    scene = Path(man["scene"]) if man.get("scene") else None
    rscene = _reseeded(scene, rd / "scene.toml", k) if scene is not None else None
    try:
        acquire(AcquireOptions(rig, str(rd / "plan.json"), str(run), scene=str(rscene) if rscene else None,
                               resume=(run / "manifest.json").is_file(), quiet=quiet,
                               calibration=tuple(calibrations)))
    except RunStopped as e:  # the engine's hint resumes the round alone; the acquisition resumes whole
        raise RunStopped(f"round {k}: {str(e).split(' Resume with:')[0].split(' resume with:')[0]} Resume "
                         f"the adaptive acquisition with: gonio acquire --adaptive --rig {rig.spec} --out "
                         f"{out} --resume") from None


def _rounds(events: list[dict]) -> list[dict]:
    rounds: list[dict] = []
    for e in events:
        if e["event"] == "planned":
            rounds.append({"round": e["round"], "planned": e})
        elif e["event"] in ("measured", "fitted"):
            rounds[-1][e["event"]] = e
    return rounds


#: each journal event's fields that the resume reads: (name, check)
_EVENT_FIELDS = {
    "calibrated": (("calibration", lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v)),
                   ("sha256", lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v))),
    "planned": (("poses", lambda v: isinstance(v, int)), ("estimate_s", _is_number)),
    "measured": (("rig_time_s", _is_number), ("frames", lambda v: isinstance(v, int))),
    "fitted": (("family", lambda v: isinstance(v, str)), ("x", lambda v: isinstance(v, list)),
               ("predicted", _is_number)),
    "stopped": (("why", lambda v: isinstance(v, str)),),
}
#: the step before each round step (a round is planned after the last one was fitted)
_PREV = {"planned": "fitted", "measured": "planned", "fitted": "measured"}


def _read_events(path: Path) -> tuple[list[dict], bool]:
    """journal.jsonl's entries, each checked for what the resume reads, in the order the steps write them
    (InputError naming the line otherwise), and whether its last line is cut short (a kill mid-write: dropped
    on the resume, the journal backed up first). Writes nothing."""
    if not path.exists():
        return [], False
    lines = path.read_bytes().split(b"\n")
    events, cut, last = [], False, None
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            e = json.loads(line)
        except ValueError:
            if n == len(lines) or (n == len(lines) - 1 and not lines[-1]):
                cut = True
                break
            raise InputError(str(path), f"line {n} is not valid JSON; the journal is damaged") from None
        ev = e.get("event") if isinstance(e, dict) else None
        if ev not in _EVENT_FIELDS:
            raise InputError(str(path), f"line {n}: not an adaptive step (expected an event of "
                             f"{', '.join(_EVENT_FIELDS)}, got {ev!r}); the journal is damaged (or was edited)")
        for key, ok in _EVENT_FIELDS[ev]:
            if not ok(e.get(key)):
                raise InputError(str(path), f"line {n}: {ev} {key} is {e.get(key)!r}; the journal is damaged (or was "
                                 "edited)")
        if ev in _PREV:
            k = e.get("round")
            if ev == "planned":
                in_order = (last is None and k == 0) or (last is not None and last["event"] == "fitted"
                                                         and k == last["round"] + 1)
            else:
                in_order = last is not None and last["event"] == _PREV[ev] and k == last["round"]
            if not (isinstance(k, int) and not isinstance(k, bool) and in_order):
                raise InputError(str(path), f"line {n}: {ev} round {k!r} out of order; the journal is damaged (or "
                                 "was edited)")
            last = e
        events.append(e)
    return events, cut


# ---------------------------------------------------------------- verifying
def table_digest(table) -> str:
    """The sha256 of a table's statistics (shape and every per-bin array, not its metadata, which names the
    files it came from): the same for a table rebuilt from the same frames, whichever npz bytes hold it."""
    h = hashlib.sha256(repr(tuple(table.shape)).encode())
    for a in (table.count, table.sum_w, table.sum_w2, table.mean, table.m2, table.var_num):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _file_sha(path: Path) -> str | None:
    return sha256_file(path) if path.is_file() else None


def _table_ok(path: Path, sha: str | None, digest: str | None) -> bool:
    """A table file as a step wrote it: its bytes' checksum, else its statistics' digest (a file rebuilt by a
    repair has other bytes); a step journalled before tables had checksums: readable."""
    if not path.is_file():
        return False
    if sha is not None and sha256_file(path) == sha:
        return True
    try:
        got = table_digest(read_table(path))
    except (InputError, OSError, ValueError, KeyError):
        return False
    return digest is None or got == digest if sha is None else got == digest


def _plan_ok(path: Path, planned: dict) -> bool:
    """A round's plan file as planned: its checksum, or (planned again by a repair) its digest; a plan journalled
    without either (and with no run to record it): there."""
    if planned.get("plan_sha256") is None and planned.get("plan_digest") is None:
        return path.is_file() or not path.parent.exists()
    if not path.is_file():
        return False
    data = path.read_bytes()
    if hashlib.sha256(data).hexdigest() == planned.get("plan_sha256"):
        return True
    try:
        return planned.get("plan_digest") is not None and _plan_digest(data) == planned["plan_digest"]
    except ValueError:
        return False


def _run_problem(run: Path) -> str | None:
    """Why a round's run does not hold its frames as its journal says (missing, damaged, unfinished), or None."""
    from gonio.reduction.reducer import run_incomplete

    if not (run / "manifest.json").is_file() or not (run / "journal.jsonl").is_file():
        return "is missing" if not run.exists() else "has no manifest.json or journal.jsonl"
    frames = last_frames(Journal(run / "journal.jsonl").read())
    for e in frames.values():
        why = frame_problem(run, e)
        if why is not None:
            return f"frame {e['file']} is {why}"
    why = run_incomplete(run)
    return why[0] if why else None


def _temporaries(out: Path) -> list[Path]:
    """What kills mid-write left in OUT and its rounds (atomic writes' temporaries, a white reference's
    staging folder, an engine's staging run folder), the rounds' runs' own aside (the engine removes those)."""
    found = []
    for folder in [out, *sorted(out.glob("round-[0-9][0-9]"))]:
        for p in sorted(folder.iterdir()):
            if (_TEMPORARY.fullmatch(p.name) and p.is_file() and not p.is_symlink()) or \
                    (_STAGING.fullmatch(p.name) and p.is_dir() and not p.is_symlink()):
                found.append(p)
    return found


#: an atomic_write temporary (``.NAME.XXXX.tmp``) of the files the acquisition writes
_TEMPORARY = re.compile(r"\.(adaptive\.json|journal\.jsonl(\.bak)?|calibration\.json|table\.npz|material\.toml"
                        r"|plan\.json|scene\.toml)\..+\.tmp")
#: a white reference's staging folder (gonio.calibration.sidefiles), an engine's new run (decision 0024)
_STAGING = re.compile(r"\.calibration\.json\.partial|\.run\.[0-9a-f]{8}\.new")


def _verify(rig, out: Path, opt: AdaptiveOptions, man: dict, events: list[dict], quiet: bool) -> list[str]:
    """Check an acquisition's files against its journal before resuming it (a finished one included), and
    repair what can be made again exactly: frames re-taken by the engine (seeded: the same pixels), tables
    reduced again, models fitted again, plans restored from their run's copy or planned again, a measured
    calibration restored from a run's copy, temporaries removed — each checked against the checksum the
    journal has before it is written. What cannot be (a journal gone while its rounds remain, a calibration
    given from outside that changed) is refused (InputError) before anything is written. Returns a line per
    repair."""
    from gonio.rigs.caldocs import load_calibrations

    rounds = _rounds(events)
    jpath = out / "journal.jsonl"
    for rd in sorted(out.glob("round-[0-9][0-9]")):
        k = int(rd.name[6:])
        if k >= len(rounds) and (rd / "run").exists():
            raise InputError(str(jpath), f"{'is missing' if not jpath.exists() else 'does not record round ' + str(k)}"
                             f", but {rd / 'run'} holds its frames (the journal was deleted, replaced or cut); restore "
                             "it (journal.jsonl.bak is the last repair's copy), or start a new acquisition in a new "
                             "--out")
    # the calibrations: each as recorded, or a measured one restored from a round's copy
    restore = {}
    cal = next((e for e in events if e["event"] == "calibrated"), None)
    if cal is not None:
        recorded = list(zip(cal["calibration"], cal["sha256"]))
    else:  # started before the "calibrated" step: the first round's run recorded them
        m = _json_or_none(_round_dir(out, 0) / "run" / "manifest.json") or {}
        by_file = {c.get("file"): c.get("sha256") for c in m.get("calibration") or [] if isinstance(c, dict)}
        recorded = [(p, by_file.get(str(Path(p).resolve()))) for p in man["calibration"]]
    for p, sha in recorded:
        path = _cal_path(out, p)
        if sha is None or _file_sha(path) == sha:
            continue
        copy = next((c for c in sorted(out.glob("round-[0-9][0-9]/run/calibrations/*.json"))
                     if sha256_file(c) == sha), None)
        if Path(p).is_absolute() or copy is None:
            raise InputError(str(path), f"{'is missing' if not path.exists() else 'changed'} since the acquisition "
                             "recorded it (checksum): its rounds were reduced with it; restore it as it was")
        restore[path] = copy
    rm = _temporaries(out)
    notes = []
    # every refusal above is made before anything is written; now the repairs, in the order the steps were made
    for path, copy in restore.items():
        atomic_write(path, copy.read_bytes())
        notes.append(f"repaired {path}: it had changed since the acquisition measured it; restored from {copy}")
    for p in rm:
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    for run in sorted(out.glob("round-[0-9][0-9]/run")):  # a run's own, under its lock (decision 0024)
        lock = lock_run(run)
        try:
            rm += [run / p for p in remove_stale_temporaries(run)]
        finally:
            lock.release()
    if rm:
        notes.append(f"removed {len(rm)} temporar{'ies' if len(rm) > 1 else 'y'} a stopped write left "
                     f"({', '.join(str(p.relative_to(out)) for p in rm)})")
    calibrations = _calibrations(out, man, events)
    cs = None
    noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    table = None
    for i, r in enumerate(rounds):
        k = r["round"]
        rd = _round_dir(out, k)
        run = rd / "run"
        pl = dict(r["planned"])
        if pl.get("plan_sha256") is None:  # journalled before plans had checksums: the run's record, if any
            pl["plan_sha256"] = (_json_or_none(run / "manifest.json") or {}).get("plan_sha256")
        if not _plan_ok(rd / "plan.json", pl):
            if _plan_ok(run / "plan.json", pl):
                data = (run / "plan.json").read_bytes()
                how = "restored from its run's copy"
            else:
                plan = _plan_round(rig, out, opt, k, rounds[:i], lambda line: None, write=False)
                data = plan.get("_bytes", b"") if isinstance(plan, dict) else b""
                # planned again: the same plan but for its time of making (a run there, if any, checks its bytes)
                if not data or _plan_digest(data) != pl.get("plan_digest") or (run / "manifest.json").is_file():
                    raise InputError(str(rd / "plan.json"), f"{'is missing' if not (rd / 'plan.json').exists() else 'changed'}"
                                     f" since round {k} was planned, and neither its run's copy nor planning it again "
                                     "gives it back; restore it, or start a new acquisition in a new --out")
                how = "planned again"
            rd.mkdir(exist_ok=True)
            atomic_write(rd / "plan.json", data)
            notes.append(f"repaired {rd / 'plan.json'}: {how} (checksum as journalled)")
        if "measured" not in r:
            break
        m = r["measured"]
        why = _run_problem(run)
        retaken = why is not None
        if retaken:
            if run.exists() and not (run / "manifest.json").is_file():
                raise InputError(str(run / "manifest.json"), "is missing: the round's frames cannot be verified; "
                                 "restore it, or start a new acquisition in a new --out")
            _acquire_round(rig, out, k, man, calibrations, quiet)
            notes.append(f"repaired {run}: it {why}; its frames verified and the rest taken again")
        if retaken or not _table_ok(rd / "table.npz", m.get("table_sha256"), m.get("table_digest")):
            if cs is None:
                cs = load_calibrations(calibrations, rig)
            t, _ = reduce_run(run, rig, cs.radiometric, noise, camera=cs.camera, stage=cs.stage)
            if m.get("table_digest") not in (None, table_digest(t)):
                raise InputError(str(rd / "table.npz"), f"reduced again from {run}, it differs from the table round "
                                 f"{k} was fitted to (frames taken again on a real rig are new measurements); "
                                 "start a new acquisition in a new --out")
            if not _table_ok(rd / "table.npz", m.get("table_sha256"), m.get("table_digest")):
                write_table(t, rd / "table.npz")
                notes.append(f"repaired {rd / 'table.npz'}: reduced again from its run (digest as journalled)")
        t = read_table(rd / "table.npz")
        table = t if table is None else table.merge(t)
        if "fitted" not in r:
            break
        f = r["fitted"]
        if f.get("material_sha256") is not None and _file_sha(rd / "material.toml") != f["material_sha256"]:
            _, data = _fitted(opt, k, rounds, table)
            if hashlib.sha256(data).hexdigest() != f["material_sha256"]:
                raise InputError(str(rd / "material.toml"), f"changed since round {k} was fitted, and fitting it "
                                 "again gives another model; restore it, or start a new acquisition in a new --out")
            atomic_write(rd / "material.toml", data)
            notes.append(f"repaired {rd / 'material.toml'}: fitted again (checksum as journalled)")
    stop = next((e for e in events if e["event"] == "stopped"), None)
    if stop is not None and rounds:
        if not _table_ok(out / "table.npz", stop.get("table_sha256"), stop.get("table_digest") or
                         (table_digest(table) if table is not None else None)):
            _write_final(out, table, len(rounds), stop["why"])
            notes.append(f"repaired {out / 'table.npz'}: every round's table merged again")
        last = _round_dir(out, len(rounds) - 1) / "material.toml"
        if _file_sha(out / "material.toml") != stop.get("material_sha256", _file_sha(last)):
            atomic_write(out / "material.toml", last.read_bytes())
            notes.append(f"repaired {out / 'material.toml'}: the last round's model copied again")
    return notes


def _json_or_none(path: Path):
    try:
        return json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None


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


def counted_rig_time(run: Path, rig: RigFile) -> float:
    """A round's rig time as the decisions count it (decision 0037): its plan's estimate (the moves, settling,
    the planned brackets and their read-outs) and every adaptive exposure the engine added (from the journal's
    last ``pose_done`` per pose; seeded frames: the same on a resume), never the clock — which counts again,
    after a kill, a full disk or a device failure, the homing and the move back that an uninterrupted run does
    not make, so that a resumed acquisition would choose another next round and stop elsewhere. On the
    simulator it equals an uninterrupted run's clock."""
    run = Path(run)
    plan = json.loads((run / "plan.json").read_bytes())
    done = {e["pose"]: e["exposures"] for e in Journal(run / "journal.jsonl").read() if e.get("type") == "pose_done"}
    extra = 0.0
    for idx in sorted(done):
        for t in done[idx][len(plan["poses"][idx]["bracket"]):]:
            extra += float(t) + rig.readout_seen(float(t))
    return float(plan["estimate"]["total_s"]) + extra


def _counted(rounds: list[dict]) -> float:
    """The rig time the measured rounds took, as the decisions count it (counted_rig_time; a round journalled
    before it was counted: its clock)."""
    return sum(x["measured"].get("counted_s", x["measured"]["rig_time_s"]) for x in rounds)


def _merged(out: Path, n: int):
    table = None
    for k in range(n):
        t = read_table(_round_dir(out, k) / "table.npz")
        table = t if table is None else table.merge(t)
    return table


def _fitted(opt: AdaptiveOptions, k: int, rounds: list[dict], table):
    """Round k's fit of the merged table (the family chosen on the pilot, refined from the last round's
    parameters) and its material file's bytes."""
    prev = rounds[k - 1]["fitted"] if k > 0 else None
    if prev is not None:
        fam = parse_model(prev["family"])
        res = fit_table(table, fam, "log", x0=np.asarray(prev["x"]))
    elif opt.model is not None:
        res = fit_table(table, parse_model(opt.model), "log")
    else:
        res = compare_families(table, "log")[0]
    return res, dumps_toml(material_doc(res, f"adaptive-round-{k:02d}")).encode()


def _fit_round(rig, out: Path, opt: AdaptiveOptions, k: int, rounds: list[dict], table) -> tuple[dict, dict]:
    """Fit the merged table, write the model, and predict the error from the model as read back (the resumed
    path's)."""
    res, data = _fitted(opt, k, rounds, table)
    rd = _round_dir(out, k)
    atomic_write(rd / "material.toml", data)
    model = load_material(rd / "material.toml")
    err = table_error(table, material_table(model, table.shape), _Maker(rig, model, table.shape, 0.0, opt.snr).reach())
    return {"event": "fitted", "round": k, "family": res.family.name, "x": [float(v) for v in res.x],
            "fit_log_rms": res.metrics["log_rms"], "predicted": err["predicted"], "misfit": err["misfit"],
            "reachable": err["reachable"], "unreachable": err["unreachable"], "band": err["band"],
            "material_sha256": hashlib.sha256(data).hexdigest()}, err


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


def _plan_round(rig, out: Path, opt: AdaptiveOptions, k: int, rounds: list[dict], say, known=None, write=True):
    """Round k's plan, written to its folder (``write``; else its bytes in ``_bytes``, for a repair to compare),
    its checksum in ``_sha256``: the pilot, or the poses chosen for the last fit; or the reason to stop.
    ``known``: (round, merged table, table_error) of the last fit when this process made it — the values
    reading its files back gives (and what a resumed run computes). The rig time spent is counted as the
    plans' estimates and the exposures taken (counted_rig_time), never the clock (decision 0037)."""
    if k == 0:
        return _written(make_plan(rig, pilot_options(rig, opt)), _round_dir(out, k), write)
    spent = _counted(rounds)
    why = stop_reason(opt, spent, [x["fitted"]["predicted"] for x in rounds],
                      [x["fitted"].get("reachable", x["fitted"]["predicted"]) for x in rounds])
    if why:
        return why
    p = rounds[-1]["fitted"]["predicted"]
    # the round's share from the plans' estimates, its cap from the rig time counted (what a crash and its resume
    # cost in rig time must not change the choice: a resumed acquisition chooses as an uninterrupted one)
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
    plan = _written(make_plan(rig, PlanOptions("listed", targets=targets, snr=opt.snr, prior=prior)),
                    _round_dir(out, k), write)
    plan["_choice"] = {"predicted_after": after, "budget_s": budget, "chosen": len(chosen),
                       "chosen_cost_s": float(sum(c.cost_s for c in chosen))}
    say(f"round {k}: chose {len(chosen):,} poses for {budget:.0f} s of rig time (plan: "
        f"{plan['estimate']['total_s']:.0f} s); predicted log error {p:.4g} → {after:.4g}")
    return plan


def _written(plan: dict, rd: Path, write: bool) -> dict:
    if write:
        rd.mkdir(exist_ok=True)
        data = write_plan(plan, rd / "plan.json")
    else:
        with tempfile.TemporaryDirectory() as tmp:
            data = write_plan(plan, Path(tmp) / "plan.json")
        plan["_bytes"] = data
    plan["_sha256"] = plan_hash(data)
    plan["_digest"] = _plan_digest(data)
    return plan


def _plan_digest(data: bytes) -> str:
    """A plan's checksum without its ``created`` time: the same for a round planned again from the same files."""
    doc = json.loads(data)
    doc.pop("created", None)
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _write_final(out: Path, table, n: int, why: str) -> tuple[str, str]:
    """OUT/table.npz: every round's table merged; returns its file's checksum and its digest."""
    table = table.copy()
    table.metadata = {**table.metadata, "adaptive_rounds": n, "adaptive_stop": why}
    write_table(table, out / "table.npz")
    return sha256_file(out / "table.npz"), table_digest(table)


def _finish(out: Path, rounds: list[dict], journal: _Journal, why: str, say, table=None) -> dict:
    table = table if table is not None else _merged(out, len(rounds))
    sha, digest = _write_final(out, table, len(rounds), why)
    last = _round_dir(out, len(rounds) - 1) / "material.toml"
    data = last.read_bytes()
    atomic_write(out / "material.toml", data)
    spent = _spent(rounds)
    journal.append({"event": "stopped", "why": why, "rig_time_s": spent, "counted_s": _counted(rounds),
                    "table_sha256": sha, "table_digest": digest, "material_sha256": hashlib.sha256(data).hexdigest()})
    f = rounds[-1]["fitted"]
    say(f"stopped after {len(rounds)} rounds and {spent:.0f} s of rig time: {why}; predicted log error "
        f"{f['predicted']:.4g} (band {f['band'][0]:.4g}–{f['band'][1]:.4g}); wrote {out / 'table.npz'} and "
        f"{out / 'material.toml'} ({f['family']})")
    return {"rounds": rounds, "stopped": why, "table": str(out / "table.npz")}
