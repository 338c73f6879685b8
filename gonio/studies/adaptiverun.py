"""Adaptive acquisition in rounds: a pilot, a fit, then poses where they buy the most accuracy per second
(``gonio acquire --adaptive``; issue 20, decision 0036).

A round is an ordinary plan and run (the planner's ``listed`` scheme, the engine, the reducer): nothing here
touches a device. The folder ``OUT`` holds adaptive.json (the settings), journal.jsonl (one fsynced line per
step: planned, measured, fitted, stopped), a folder per round (its plan, run, table and model) and, at the stop,
every round's table merged and the last model (the list: :mod:`gonio.studies.adaptivestate`).

Each step's files are written (atomically) before its journal line, so a crash anywhere — kill -9 mid-round
included — is resumed by ``--resume``: the last line says what was done; a round planned but not measured is
resumed by the engine from its own journal, a round measured but not fitted is fitted, and so on. Every
decision is made from files read back from disk, so a resumed run makes the choices an uninterrupted one makes.

Stopping: at the target (the predicted log error of the filled table at most ``target_error``), at the budget
(rig seconds), or when a round bought — or the next one is predicted to buy — less than ``min_gain`` of the
error. Each round may spend up to (growth − 1) × the rig time spent so far (rounds double the total by
default), at least the pilot's.

Here: the run loop, its start, the verified resume and the finish. The settings are
:mod:`gonio.studies.adaptiveoptions`; the files, the journal's events, the digests and the rig time counted,
:mod:`gonio.studies.adaptivestate`; one round's error, fit, plan and stop rules, :mod:`gonio.studies.adaptiveround`.
``fit_table``, ``choose``, ``reduce_run`` and ``write_table`` are looked up in this module at each call (the
tests and the fault campaign patch them here); the first two are passed to the round's functions.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import threading
import time
from dataclasses import asdict
from pathlib import Path

from drivers.errors import DeviceError
from gonio.acquisition.engine import AcquireOptions, RunStopped, acquire
from gonio.acquisition.rundir import LOCK_FILE, lock_holder, lock_run, remove_stale_temporaries
from gonio.base.errors import InputError
from gonio.base.files import atomic_write, fsync_dir, sha256_file
from gonio.physics.table import read_table, write_table
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import reduce_run
from gonio.rigs.rigfile import RigFile
from gonio.studies.adaptive import choose
from gonio.studies.adaptiveoptions import AdaptiveOptions, pilot_options, stored_options
from gonio.studies.adaptiveround import fit_round, fitted, next_round_reason, plan_round, stop_reason, table_error
from gonio.studies.adaptivestate import (
    FORMAT,
    VERSION,
    AdaptiveJournal,
    cal_path,
    calibration_files,
    counted_rig_time,
    file_sha,
    json_or_none,
    merged_table,
    plan_digest,
    plan_ok,
    read_events,
    read_manifest,
    check_round_scene,
    reseeded,
    rig_time_counted,
    rig_time_spent,
    rounds_of,
    round_dir,
    run_problem,
    run_rig_time,
    start_leftovers,
    table_digest,
    table_ok,
    temporaries,
)
from gonio.studies.fit import fit_table

__all__ = ["AdaptiveOptions", "run_adaptive", "stop_reason", "next_round_reason", "table_error", "pilot_options",
           "counted_rig_time", "table_digest", "FORMAT"]


# ------------------------------------------------------------------------ run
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
    leftovers = start_leftovers(out)  # what a start killed before it wrote adaptive.json left, or None
    if resume and not manifest_path.is_file() and leftovers is not None and opt is not None:
        resume = False  # nothing of it was kept: started again with the settings given
    if resume:
        if not manifest_path.is_file() and leftovers is not None:
            raise InputError(str(out), "was stopped before the acquisition wrote its settings (nothing was measured); "
                             "start it again: give --target-error (and the other settings) instead of --resume")
        man = read_manifest(manifest_path, out)
        if man["rig"]["name"] != rig.name or man["rig"].get("sha256") != rig.sha256:
            raise InputError(str(out), f"was acquired on rig {man['rig']['spec']!r} ({man['rig']['name']}); resume it "
                             "on the same rig file, unchanged")
        stored = stored_options(man, manifest_path)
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
                man = read_manifest(manifest_path, out)  # again under the lock: its holder may have changed it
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
    for p in out.iterdir():  # a killed start's leftovers (start_leftovers): nothing of them is kept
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
          "sha256": [sha256_file(cal_path(out, p)) for p in paths]}
    journal.append(ev)
    return ev


def _loop(rig, out: Path, opt: AdaptiveOptions, man: dict, quiet: bool, say, on_round, resume=False,
          watch=None) -> dict:
    from gonio.rigs.caldocs import load_calibrations

    watch = watch or _SigintWatch()
    journal = AdaptiveJournal(out / "journal.jsonl")
    events, cut = read_events(journal.path)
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
    calibrations = calibration_files(out, man, events)
    cs = load_calibrations(calibrations, rig)
    noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    scene = Path(man["scene"]) if man.get("scene") else None
    rounds = rounds_of(events)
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
            plan = plan_round(rig, out, opt, k, rounds, say, known, choose=choose)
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
        rd = round_dir(out, k)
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
            table = merged_table(out, len(rounds))
        merged = (len(rounds), table)
        t0 = time.perf_counter()
        ev, err = fit_round(rig, out, opt, k, rounds, table, fit_table=fit_table)
        # the next plan's inputs as it would read them back (the same files; a resumed run computes them anew)
        known = (k, table, err)
        ev["wall_s"] = time.perf_counter() - t0
        watch.check()
        journal.append(ev)
        r["fitted"] = ev
        spent = rig_time_spent(rounds)
        say(f"round {k}: {r['measured']['frames']:,} frames of {r['planned']['poses']:,} poses, rig time "
            f"{r['measured']['rig_time_s']:.0f} s (total {spent:.0f} s); fitted {ev['family']}; predicted log error "
            f"of the filled table {ev['predicted']:.4g} (band {ev['band'][0]:.4g}–{ev['band'][1]:.4g}; "
            f"{ev['unreachable']:.2g} of it from bins this rig cannot reach)")
        if on_round is not None:
            on_round(k, table, {**r, "spent_s": spent})


def _acquire_round(rig, out: Path, k: int, man: dict, calibrations: list[str], quiet: bool) -> None:
    """Run (or resume) round k's plan in round-KK/run: the engine verifies the frames its journal has and
    captures the rest."""
    rd = round_dir(out, k)
    run = rd / "run"
    scene = Path(man["scene"]) if man.get("scene") else None
    rscene = reseeded(scene, rd / "scene.toml", k) if scene is not None else None
    try:
        acquire(AcquireOptions(rig, str(rd / "plan.json"), str(run), scene=str(rscene) if rscene else None,
                               resume=(run / "manifest.json").is_file(), quiet=quiet,
                               calibration=tuple(calibrations)))
    except RunStopped as e:  # the engine's hint resumes the round alone; the acquisition resumes whole
        raise RunStopped(f"round {k}: {str(e).split(' Resume with:')[0].split(' resume with:')[0]} Resume "
                         f"the adaptive acquisition with: gonio acquire --adaptive --rig {rig.spec} --out "
                         f"{out} --resume") from None


def _verify(rig, out: Path, opt: AdaptiveOptions, man: dict, events: list[dict], quiet: bool) -> list[str]:
    """Check an acquisition's files against its journal before resuming it (a finished one included), and
    repair what can be made again exactly: frames re-taken by the engine (seeded: the same pixels), tables
    reduced again, models fitted again, plans restored from their run's copy or planned again, a measured
    calibration restored from a run's copy, temporaries removed — each checked against the checksum the
    journal has before it is written. What cannot be (a journal gone while its rounds remain, a calibration
    given from outside that changed) is refused (InputError) before anything is written. Returns a line per
    repair."""
    from gonio.rigs.caldocs import load_calibrations

    rounds = rounds_of(events)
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
        m = json_or_none(round_dir(out, 0) / "run" / "manifest.json") or {}
        by_file = {c.get("file"): c.get("sha256") for c in m.get("calibration") or [] if isinstance(c, dict)}
        recorded = [(p, by_file.get(str(Path(p).resolve()))) for p in man["calibration"]]
    for p, sha in recorded:
        path = cal_path(out, p)
        if sha is None or file_sha(path) == sha:
            continue
        copy = next((c for c in sorted(out.glob("round-[0-9][0-9]/run/calibrations/*.json"))
                     if sha256_file(c) == sha), None)
        if Path(p).is_absolute() or copy is None:
            raise InputError(str(path), f"{'is missing' if not path.exists() else 'changed'} since the acquisition "
                             "recorded it (checksum): its rounds were reduced with it; restore it as it was")
        restore[path] = copy
    rm = temporaries(out)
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
    calibrations = calibration_files(out, man, events)
    cs = None
    noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    table = None
    for i, r in enumerate(rounds):
        k = r["round"]
        rd = round_dir(out, k)
        run = rd / "run"
        pl = dict(r["planned"])
        if pl.get("plan_sha256") is None:  # journalled before plans had checksums: the run's record, if any
            pl["plan_sha256"] = (json_or_none(run / "manifest.json") or {}).get("plan_sha256")
        if not plan_ok(rd / "plan.json", pl):
            if plan_ok(run / "plan.json", pl):
                data = (run / "plan.json").read_bytes()
                how = "restored from its run's copy"
            else:
                plan = plan_round(rig, out, opt, k, rounds[:i], lambda line: None, write=False, choose=choose)
                data = plan.get("_bytes", b"") if isinstance(plan, dict) else b""
                # planned again: the same plan but for its time of making (a run there, if any, checks its bytes)
                if not data or plan_digest(data) != pl.get("plan_digest") or (run / "manifest.json").is_file():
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
        check_round_scene(rd, run, man, k, notes)
        why = run_problem(run)
        retaken = why is not None
        if retaken:
            if run.exists() and not (run / "manifest.json").is_file():
                raise InputError(str(run / "manifest.json"), "is missing: the round's frames cannot be verified; "
                                 "restore it, or start a new acquisition in a new --out")
            _acquire_round(rig, out, k, man, calibrations, quiet)
            notes.append(f"repaired {run}: it {why}; its frames verified and the rest taken again")
        if retaken or not table_ok(rd / "table.npz", m.get("table_sha256"), m.get("table_digest")):
            if cs is None:
                cs = load_calibrations(calibrations, rig)
            t, _ = reduce_run(run, rig, cs.radiometric, noise, camera=cs.camera, stage=cs.stage)
            if m.get("table_digest") not in (None, table_digest(t)):
                raise InputError(str(rd / "table.npz"), f"reduced again from {run}, it differs from the table round "
                                 f"{k} was fitted to (frames taken again on a real rig are new measurements); "
                                 "start a new acquisition in a new --out")
            if not table_ok(rd / "table.npz", m.get("table_sha256"), m.get("table_digest")):
                write_table(t, rd / "table.npz")
                notes.append(f"repaired {rd / 'table.npz'}: reduced again from its run (digest as journalled)")
        t = read_table(rd / "table.npz")
        table = t if table is None else table.merge(t)
        if "fitted" not in r:
            break
        f = r["fitted"]
        if f.get("material_sha256") is not None and file_sha(rd / "material.toml") != f["material_sha256"]:
            _, data = fitted(opt, k, rounds, table, fit_table=fit_table)
            if hashlib.sha256(data).hexdigest() != f["material_sha256"]:
                raise InputError(str(rd / "material.toml"), f"changed since round {k} was fitted, and fitting it "
                                 "again gives another model; restore it, or start a new acquisition in a new --out")
            atomic_write(rd / "material.toml", data)
            notes.append(f"repaired {rd / 'material.toml'}: fitted again (checksum as journalled)")
    stop = next((e for e in events if e["event"] == "stopped"), None)
    if stop is not None and rounds:
        if not table_ok(out / "table.npz", stop.get("table_sha256"), stop.get("table_digest") or
                         (table_digest(table) if table is not None else None)):
            _write_final(out, table, len(rounds), stop["why"])
            notes.append(f"repaired {out / 'table.npz'}: every round's table merged again")
        last = round_dir(out, len(rounds) - 1) / "material.toml"
        if file_sha(out / "material.toml") != stop.get("material_sha256", file_sha(last)):
            atomic_write(out / "material.toml", last.read_bytes())
            notes.append(f"repaired {out / 'material.toml'}: the last round's model copied again")
    return notes


def _write_final(out: Path, table, n: int, why: str) -> tuple[str, str]:
    """OUT/table.npz: every round's table merged; returns its file's checksum and its digest."""
    table = table.copy()
    table.metadata = {**table.metadata, "adaptive_rounds": n, "adaptive_stop": why}
    write_table(table, out / "table.npz")
    return sha256_file(out / "table.npz"), table_digest(table)


def _finish(out: Path, rounds: list[dict], journal: AdaptiveJournal, why: str, say, table=None) -> dict:
    table = table if table is not None else merged_table(out, len(rounds))
    sha, digest = _write_final(out, table, len(rounds), why)
    last = round_dir(out, len(rounds) - 1) / "material.toml"
    data = last.read_bytes()
    atomic_write(out / "material.toml", data)
    spent = rig_time_spent(rounds)
    journal.append({"event": "stopped", "why": why, "rig_time_s": spent, "counted_s": rig_time_counted(rounds),
                    "table_sha256": sha, "table_digest": digest, "material_sha256": hashlib.sha256(data).hexdigest()})
    f = rounds[-1]["fitted"]
    say(f"stopped after {len(rounds)} rounds and {spent:.0f} s of rig time: {why}; predicted log error "
        f"{f['predicted']:.4g} (band {f['band'][0]:.4g}–{f['band'][1]:.4g}); wrote {out / 'table.npz'} and "
        f"{out / 'material.toml'} ({f['family']})")
    return {"rounds": rounds, "stopped": why, "table": str(out / "table.npz")}
