"""The acquisition engine: runs a plan on a rig and never loses a frame.

For each pose, in the plan's order: move, verify the read-back (retry, then
stop), capture the bracket (adding a shorter exposure when the shortest frame
saturates, a longer one when the longest is too dark), write each frame as a
DNG atomically, then append a line to ``journal.jsonl`` and fsync it. The
journal is the truth of a run: ``--resume`` replays it, keeps every frame whose
file still matches its checksum and captures the rest again; frames are seeded
by (scene seed, pose, exposure index) on simulated rigs, so a resumed run
repeats an uninterrupted one bit for bit.

The run directory's format (manifest, journal, frame files, checksums) is
:mod:`gonio.acquisition.rundir`.

Crash-test hook: ``GONIO_CRASH_AT=POINT:N`` (POINT ``frame-written`` — after
the DNG's rename, before its journal line —, ``journal-appended`` or
``pose-done``) makes the process kill itself with SIGKILL at the N-th such
point of the process, counted over all the runs it makes (an adaptive
acquisition's rounds) (``POINT:N:INT`` sends SIGINT instead, as Ctrl+C would; ``POINT:N:STOP``
SIGSTOP, which freezes the process there, holding the run's lock, until it is
killed or continued); the tests use it to stop a run at exact places without
timing races.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
import shutil
import signal
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from drivers.errors import ConfigurationError, DeviceError
from drivers.raw import write_dng
from gonio import __version__
from gonio.acquisition.fly import frame_exposure_index, sweep_schedule
from gonio.acquisition.planfile import check_plan_against_rig, plan_hash, read_plan, summary
from gonio.acquisition.rundir import (
    RUN_FORMAT,
    RUN_VERSION,
    Journal,
    RunLock,
    calibration_copy,
    frame_file,
    frame_problem,
    last_frames,
    lock_holder,
    lock_run,
    read_manifest,
    remove_stale_temporaries,
    write_json,
)
from gonio.base.errors import GonioError, InputError
from gonio.base.files import atomic_write, fsync_dir, sha256_file
from gonio.base.progress import Phase
from gonio.rigs.caldocs import load_calibrations
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import RigFile

__all__ = ["RunStopped", "AcquireOptions", "acquire", "dry_run"]


class RunStopped(GonioError):
    """A run stopped on a device failure or an interrupt; it can be resumed."""

    exit_status = 1


class _Crash:
    """The GONIO_CRASH_AT hook (see the module docstring). The points are counted over the process, not the run:
    an adaptive acquisition runs a plan per round in one process, and its tests stop it inside a later round."""

    _counts: dict = {}

    def __init__(self):
        parts = os.environ.get("GONIO_CRASH_AT", "").split(":")
        self.point = parts[0]
        self.n = int(parts[1]) if len(parts) > 1 and parts[1].isdigit() else 0
        how = parts[2] if len(parts) > 2 else ""
        self.signal = {"INT": signal.SIGINT, "STOP": signal.SIGSTOP}.get(how, signal.SIGKILL)

    def __call__(self, point: str) -> None:
        if self.n and point == self.point:
            n = _Crash._counts[point] = _Crash._counts.get(point, 0) + 1
            if n == self.n:
                os.kill(os.getpid(), self.signal)


@dataclass
class AcquireOptions:
    rig: RigFile  # loaded once by the caller (gonio.rigs.rigfile.load_rig)
    plan: str
    out: str
    scene: str | None = None
    resume: bool = False
    repair_journal: bool = False
    quiet: bool = False
    tolerance_deg: float = 0.01
    retries: int = 2
    max_extra_exposures: int = 3
    saturated_limit: float = 1e-3  # fraction of pixels at the white level that calls for a shorter exposure
    progress: bool = True
    extra: dict = field(default_factory=dict)
    calibration: tuple = ()  # calibration files to record in the manifest
    # called after each pose is closed (and for each pose a resume finds done) with the run directory, the
    # pose's index and its frames' journal entries; returns a short status for the progress bar, or None
    # (gonio acquire --reduce: the live table). The engine does not reduce: the layers above it do.
    on_pose: object = None


def _check_plan(opt: AcquireOptions) -> tuple[dict, bytes]:
    """The plan file, read and checked against the rig (its name, limits, exposures)."""
    plan, data = read_plan(opt.plan)
    if plan["rig"].get("name") != opt.rig.name:
        raise InputError(opt.plan, f"this plan is for rig {plan['rig'].get('name')!r}, not {opt.rig.name!r}",
                         field="rig")
    check_plan_against_rig(plan, opt.rig, opt.plan)
    return plan, data


def _frame_bytes(rigfile) -> int:
    return rigfile.camera.width * rigfile.camera.height * 2 + 16384


def dry_run(opt: AcquireOptions) -> list[str]:
    """Check a plan against a rig (limits, separation, exposures, disk space)
    and return the summary lines; nothing moves, nothing is written. The scene and
    the calibrations are checked as a run would check them."""
    plan, _ = _check_plan(opt)
    rigfile = opt.rig
    open_rig(rigfile, _scene_path(opt))  # builds the devices (a simulated rig's scene, read and checked)
    _calibration_records(opt, rigfile)
    frames = plan["estimate"]["frames"]
    # the adaptive exposures may add up to max_extra_exposures a pose (the engine stops there)
    most = frames + sum(p.get("kind") != "sweep" for p in plan["poses"]) * opt.max_extra_exposures  # sweeps: none
    need, need_most = frames * _frame_bytes(rigfile), most * _frame_bytes(rigfile)
    out = Path(opt.out)
    probe = out if out.exists() else next((p for p in out.absolute().parents if p.exists()), Path("."))
    if out.exists() and not out.is_dir():
        raise InputError(opt.out, "exists and is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(opt.out, f"cannot be written: {probe} is not writable")
    free = shutil.disk_usage(probe).free
    if need > free:
        raise InputError(opt.out, f"the run needs about {need / 1e9:.2f} GB for {frames:,} frames; {free / 1e9:.2f} GB free")
    lines = [(f"disk: about {need / 1e6:.1f} MB for {frames:,} frames, up to {need_most / 1e6:.1f} MB for {most:,} if "
              f"every pose takes {opt.max_extra_exposures} adaptive exposures ({free / 1e9:.1f} GB free)") if most > frames
             else f"disk: about {need / 1e6:.1f} MB for {frames:,} frames ({free / 1e9:.1f} GB free)"]
    if need_most > free:
        lines.append(f"  note: {free / 1e9:.2f} GB free may not hold every adaptive exposure; a full disk stops the "
                     "run cleanly (resume it after freeing space)")
    return summary(plan) + lines + ["dry run: every pose is within the rig's limits; nothing moved"]


def _scene_path(opt: AcquireOptions) -> Path | None:
    """The scene (simulated rigs: given, or the rig's own), checked to exist; None for a real rig."""
    path = Path(opt.scene) if opt.scene else (opt.rig.scene if opt.rig.backend == "sim" else None)
    if path is not None and not path.is_file():
        raise InputError(str(path), "no such scene file" if not path.exists() else "not a file", field=None)
    return path


def _prepare_run(opt: AcquireOptions, plan_data: bytes, rigfile, scene_path) -> tuple[Path, Path | None, dict,
                                                                                      RunLock]:
    """(run directory, staging directory or None, manifest, lock held). A resumed run is locked in place. A new
    one is built complete (plan, calibration copies, manifest) under a temporary sibling name, locked, and
    renamed into place by :func:`_publish` once the rig has connected: a failure before leaves nothing."""
    out = Path(opt.out)
    manifest_path = out / "manifest.json"
    phash = plan_hash(plan_data)
    if opt.resume:
        if not manifest_path.is_file():
            raise InputError(opt.out, "is not a run directory (no manifest.json); start a run without --resume")
        _check_run(opt, manifest_path, phash)  # before the lock: a run refused gets no lock file
        lock = lock_run(out)
        try:  # and again under it: the process that held it may have changed the manifest
            return out, None, _check_run(opt, manifest_path, phash), lock
        except BaseException:
            lock.release()
            raise
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        who = lock_holder(out) if out.is_dir() else None
        if who:
            raise InputError(opt.out, f"is in use by another gonio process ({who}); choose a new --out")
        raise InputError(opt.out, "already exists and is not empty; resume it with --resume or choose a new --out")
    calibration, copies = _calibration_records(opt, rigfile)  # a bad calibration stops here, before anything is written
    manifest = {
        "format": RUN_FORMAT,
        "version": RUN_VERSION,
        "gonio_version": __version__,
        "plan_sha256": phash,
        "rig": {"spec": rigfile.spec, "name": rigfile.name, "sha256": rigfile.sha256},
        "scene": None if scene_path is None else {"path": str(scene_path), "sha256": sha256_file(scene_path)},
        "calibration": calibration,
        "sessions": [],
        "ended": None,
    }
    here = out.absolute()  # "--out ." has no name of its own to build a sibling from
    parent = here.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        while True:  # os.mkdir, not tempfile.mkdtemp: the folder gets the umask's mode, not 0700
            staging = parent / f".{here.name}.{secrets.token_hex(4)}.new"
            try:
                os.mkdir(staging)
                break
            except FileExistsError:
                continue
    except OSError as e:  # a read-only or full file system: nothing was made
        raise InputError(opt.out, f"cannot create the run directory ({e.strerror or e})") from None
    try:
        lock = lock_run(staging)  # the flock is on the file, so it moves with the rename
        (staging / "frames").mkdir()
        atomic_write(staging / "plan.json", plan_data)
        for rel, data in copies.items():
            (staging / rel).parent.mkdir(exist_ok=True)
            atomic_write(staging / rel, data)
        write_json(staging / "manifest.json", manifest)
    except OSError as e:  # a full disk: the half-made run goes, so nothing is left
        shutil.rmtree(staging, ignore_errors=True)
        raise InputError(opt.out, f"cannot create the run directory ({e.strerror or e}); nothing was written") from None
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return here, staging, manifest, lock  # absolute: the rename may replace an empty --out that is the cwd


def _check_run(opt: AcquireOptions, manifest_path: Path, phash: str) -> dict:
    manifest = read_manifest(manifest_path)
    if manifest.get("plan_sha256") != phash:
        raise InputError(opt.out, "this run belongs to another plan (the plan's checksum differs); "
                         "give the plan it was started with, or a new --out")
    return manifest


def _publish(staging: Path, out: Path) -> None:
    """Rename a new run's staging directory into place (onto nothing, or an empty directory: a rename cannot
    replace a directory that is not empty, so of two fresh starts on one --out only one gets it)."""
    try:
        os.rename(staging, out.absolute())
    except OSError:
        who = lock_holder(out) if out.is_dir() else None
        raise InputError(str(out), f"is in use by another gonio process ({who}); choose a new --out" if who else
                         "appeared while this run was being prepared (another run?); choose a new --out") from None
    with contextlib.suppress(OSError):
        fsync_dir(out.parent if str(out.parent) else Path("."))


def _calibration_records(opt: AcquireOptions, rigfile) -> tuple[list[dict], dict[str, bytes]]:
    """The calibrations given, validated against the rig, and their copies for
    the run directory (relative path → bytes): a run carries its calibrations
    as it carries its plan, so it can be moved (decision 0022). Each record
    keeps the file given (``file``, absolute: where it came from, and what
    readers before the copies read) and names the run's copy (``path``,
    relative to the run directory), both with the one checksum."""
    if not opt.calibration:
        return [], {}
    paths = [Path(p).resolve() for p in opt.calibration]
    cs = load_calibrations(paths, rigfile)
    copies = {}
    for rec, path in zip(cs.records, paths):
        data = path.read_bytes()
        if hashlib.sha256(data).hexdigest() != rec["sha256"]:  # rewritten while we read it
            raise InputError(str(path), "changed while it was being read; give it again")
        rec["path"] = calibration_copy(rec["kind"])
        copies[rec["path"]] = data
    return cs.records, copies


def _now(rig) -> dict:
    return {"rig_time_s": rig.time(), "wall_time": datetime.now(UTC).isoformat(timespec="milliseconds")}


def acquire(opt: AcquireOptions) -> list[str]:
    """Run (or resume) a plan; returns summary lines. Raises RunStopped on a
    device failure or Ctrl+C (the run is then resumable), InputError on bad input."""
    plan, plan_data = _check_plan(opt)
    rigfile = opt.rig
    scene_path = _scene_path(opt)
    # every input checked before anything is created: the plan (above), the scene (building the devices reads
    # and checks it; nothing connects yet), the run directory and the calibrations (in _prepare_run)
    rig = open_rig(rigfile, opt.scene)
    out, staging, manifest, lock = _prepare_run(opt, plan_data, rigfile, scene_path)
    journal = Journal(out / "journal.jsonl")
    try:
        if staging is None:  # a resume: the journal read (and repaired) under the lock, then what a kill left
            entries = journal.read(repair=opt.repair_journal)
            remove_stale_temporaries(out)
            # a frames/ deleted by hand (the journal then names no file that verifies): made again, so that the
            # resume recaptures every frame into it rather than failing each write as if the disk were full
            if (out / "frames").exists() and not (out / "frames").is_dir():
                raise InputError(str(out / "frames"), "is not a folder: a run keeps its frames in RUN/frames/ (move "
                                 "the file away and resume)")
            (out / "frames").mkdir(exist_ok=True)
        else:  # a new run: published only once the rig answers, so a rig that does not leaves no directory
            entries = []
            try:
                _connect(rig, rigfile)
            except DeviceError as e:
                raise RunStopped(f"stopped: {e}. Nothing moved and no run directory was made; after fixing the "
                                 "rig, run the same command again") from None
            _publish(staging, out)
            staging = None
        # What the journal says is done, checked against the files.
        frames = last_frames(entries)
        verified = {key: e for key, e in frames.items() if frame_problem(out, e) is None}
        bad = len(frames) - len(verified)
        poses_done = {e["pose"] for e in entries if e.get("type") == "pose_done"}
    except BaseException:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        lock.release()
        with contextlib.suppress(DeviceError):
            rig.close()
        raise
    crash = _Crash()

    resume_cmd = (f"gonio acquire --rig {rigfile.spec} --plan {opt.plan} --out {opt.out}"
                  + (f" --scene {opt.scene}" if opt.scene else "") + " --resume")
    interrupted = {"flag": False}

    def on_sigint(signum, frame):
        interrupted["flag"] = True

    old_handler = signal.signal(signal.SIGINT, on_sigint) if _main_thread() else None
    bar = None
    n_poses = len(plan["order"])
    try:
        if opt.resume:
            _connect(rig, rigfile)
        if not rig.stage.is_homed:
            rig.stage.home()
        session = {"started": _now(rig), "resumed": bool(opt.resume), "verified_frames": len(verified),
                   "frames_to_recapture": bad,
                   # the scene this session rendered (simulated rigs): a resume may use a repaired one
                   "scene": None if scene_path is None else {"path": str(scene_path), "sha256": sha256_file(scene_path)}}
        manifest["sessions"].append(session)
        write_json(out / "manifest.json", manifest)
        journal.append({"type": "session", **session})
        rig.light.on()
        # Progress counts poses: their number is fixed by the plan, so the bar's fraction only grows; frames
        # are not (the adaptive exposures add some as the run goes: 1,078 planned, 1,972 taken on gonio4 with
        # the generic prior), so they are counted beside it, with the adaptive ones apart.
        bar = Phase("acquire", total=n_poses, unit="pose", enabled=opt.progress and not opt.quiet)
        written = extra = 0
        est_total = plan["estimate"]["total_s"]
        for step, idx in enumerate(plan["order"]):
            pose = plan["poses"][idx]
            sweep = pose.get("kind") == "sweep"
            # a sweep group's frames: every exposure's sweep over its frames (gonio.acquisition.fly)
            planned = [t for t in pose["bracket"] for _ in range(pose["frames"])] if sweep else list(pose["bracket"])
            have = {k: e for (p, k), e in verified.items() if p == idx}
            journalled = {k: e for (p, k), e in frames.items() if p == idx}
            # done when closed and every frame the journal has for it still verifies, the adaptive extras
            # beyond the planned bracket included (a pose was skipped once its planned frames verified)
            if idx in poses_done and all(k in have for k in range(len(planned))) and have.keys() >= journalled.keys():
                if interrupted["flag"]:  # a long re-reduction of the poses done (--resume --reduce) stops too
                    raise KeyboardInterrupt
                if opt.on_pose is not None:
                    status = opt.on_pose(out, idx, [have[k] for k in sorted(have)])
                    if status:
                        bar.postfix(status)
                bar.update(1)
                continue
            if sweep:
                got, n_new = _run_sweeps(rig, out, idx, pose, have, journal, crash, plan, opt, interrupted)
                written += n_new
                journal.append({"type": "pose_done", "pose": idx, "exposures": planned, **_now(rig)})
                crash("pose-done")
                status = opt.on_pose(out, idx, [got[k] for k in sorted(got)]) if opt.on_pose is not None else None
                bar.postfix(f"frames {written}, rig ETA {max(0.0, est_total * (1 - (step + 1) / max(1, n_poses))):.0f} s"
                            + (f", {status}" if status else ""))
                bar.update(1)
                continue
            _move_verified(rig, pose["axes"], opt)
            exposures = list(planned)
            # the extras the journal has, at the exposures they were taken at: one that fails verification is
            # captured again as it was (its index and exposure), not adapted anew
            while len(exposures) in journalled:
                exposures.append(journalled[len(exposures)]["exposure_s"])
            got = dict(have)
            k = 0
            while k < len(exposures):
                if interrupted["flag"]:
                    raise KeyboardInterrupt
                if k not in got:
                    got[k] = _capture_and_write(rig, out, idx, k, exposures[k], journal, crash, plan)
                    written += 1
                    extra += k >= len(planned)
                k += 1
                if k == len(exposures) and len(exposures) - len(planned) < opt.max_extra_exposures:
                    nxt = _adapt(exposures, got, rigfile, opt)
                    if nxt is not None:
                        exposures.append(nxt)
            journal.append({"type": "pose_done", "pose": idx, "exposures": exposures, **_now(rig)})
            crash("pose-done")
            status = opt.on_pose(out, idx, [got[k] for k in sorted(got)]) if opt.on_pose is not None else None
            bar.postfix(f"frames {written} ({extra} adaptive), rig ETA "
                        f"{max(0.0, est_total * (1 - (step + 1) / max(1, n_poses))):.0f} s"
                        + (f", {status}" if status else ""))
            bar.update(1)
        bar.done(f"{n_poses:,} poses, {written:,} frames written ({extra:,} adaptive), {rig.time():.1f} s of rig time")
        ended = _now(rig)
        journal.append({"type": "end", **ended})
        manifest["ended"] = ended
        session["ended"] = ended
        write_json(out / "manifest.json", manifest)
        return [f"run complete: {len(plan['order'])} poses, {written} frames written this session "
                f"({len(verified)} kept from before, {bad} recaptured); rig time {rig.time():.1f} s",
                f"run directory: {out}"]
    except KeyboardInterrupt:
        _safe_stop(rig, journal, "interrupted")
        raise RunStopped(f"interrupted; the frames written are kept. Resume with: {resume_cmd}") from None
    except DeviceError as e:
        _safe_stop(rig, journal, str(e))
        raise RunStopped(f"stopped: {e}. The journal is consistent; after fixing the rig, resume with: "
                         f"{resume_cmd}") from None
    except OSError as e:  # a full disk (ENOSPC from the DNG writer), a run folder made read-only: the frame in
        # flight was never journalled (its temporary is removed), every line before it is whole
        what = f"cannot write {e.filename} ({e.strerror})" if e.filename else f"cannot write the run ({e})"
        _safe_stop(rig, journal, what)
        raise RunStopped(f"stopped: {what}. The journal is consistent; after freeing space (or making the run "
                         f"writable), resume with: {resume_cmd}") from None
    finally:
        if bar is not None:
            bar.close()
        if old_handler is not None:
            signal.signal(signal.SIGINT, old_handler)
        with contextlib.suppress(DeviceError):  # closing a failed rig must not hide why it failed
            rig.close()
        lock.release()


def _connect(rig, rigfile) -> None:
    try:
        rig.connect()
    except ConfigurationError as e:  # the rig file and the controller disagree: nothing has moved
        raise InputError(rigfile.source, e.what + "; nothing moved") from None


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _safe_stop(rig, journal, why: str) -> None:
    """Motors stop, the light goes off, the journal says why; never raises."""
    for action in (rig.stage.stop, rig.light.off):
        with contextlib.suppress(Exception):  # the rig may be the thing that failed
            action()
    with contextlib.suppress(OSError):  # a full disk must not hide the original error
        journal.append({"type": "stopped", "reason": why, **_now(rig)})


def _move_verified(rig, axes: dict, opt: AcquireOptions) -> None:
    """Move, then check every axis's read-back against its target; retry the
    move ``opt.retries`` times, then stop with a DeviceError naming the axis."""
    for attempt in range(opt.retries + 1):
        got = rig.move(axes)
        off = {n: got[n] - t for n, t in axes.items() if abs(got[n] - t) > opt.tolerance_deg}
        if not off:
            return
    n, d = next(iter(off.items()))
    raise DeviceError(f"stage.{n}", f"read-back {got[n]:.4f} deg is {d:+.4f} deg off the target {axes[n]:.4f} deg "
                      f"after {opt.retries + 1} attempts (tolerance {opt.tolerance_deg:g} deg)", "stopped")


def _runs(ks: list[int]) -> list[list[int]]:
    """``ks`` (frame indices in a sweep's direction) cut where they stop being consecutive."""
    out: list[list[int]] = []
    for k in ks:
        if out and abs(k - out[-1][-1]) == 1:
            out[-1].append(k)
        else:
            out.append([k])
    return out


def _run_sweeps(rig, out: Path, idx: int, group: dict, have: dict, journal: Journal, crash, plan, opt,
                interrupted) -> tuple[dict, int]:
    """A sweep group: per exposure, a sweep of the light arm over the frames not yet verified (all of them on a
    first run; on a resume, from the first missing frame on, each run of missing frames with its own run-up
    outside the measured range), a frame triggered when the arm passes each frame's start on its trapezoid,
    stamped with the positions at the exposure's start and end. Returns (frames by exposure index, frames
    written)."""
    axis = group["axis"]
    spec = rig.model.axes[axis]
    n = int(group["frames"])
    got, written = dict(have), 0
    for e, t in enumerate(group["bracket"]):
        order = list(range(n)) if e % 2 == 0 else list(range(n - 1, -1, -1))
        missing = [k for k in order if frame_exposure_index(group, e, k) not in got]
        for run in _runs(missing):
            # Ctrl+C is looked at after every wait, before what comes next: the move to the run-up's start, the
            # run-up and the gaps between frames take seconds on a real rig, and a frame (or a sweep) started
            # after it would run on, through a last sweep's frames to "run complete"
            if interrupted["flag"]:
                raise KeyboardInterrupt
            sch = sweep_schedule(group, e, run, spec, rig.file.readout_s)
            _move_verified(rig, {**group["axes"], axis: sch["start"]}, opt)
            if interrupted["flag"]:
                raise KeyboardInterrupt
            rig.model.check_pose({**rig.stage.positions(), axis: sch["end"]})
            ax = rig.stage.axis(axis)
            t0 = rig.time()
            ax.sweep_to(sch["end"], sch["speed"])
            try:
                for k, offset, at in zip(run, sch["offsets"], sch["starts"]):
                    # when the arm passes the frame's start: on the trajectory the stage reports (GRBL's, anchored
                    # on its status reports), else on the planned trapezoid from the sweep's start
                    due = ax.sweep_passes(at)
                    wait = (t0 + offset if due is None else due) - rig.time()
                    if wait > 0:
                        rig.clock.sleep(wait)
                    if interrupted["flag"]:  # during the run-up or the gap: no frame after it
                        raise KeyboardInterrupt
                    x = frame_exposure_index(group, e, k)
                    got[x] = _capture_and_write(rig, out, idx, x, t, journal, crash, plan, sweep=(e, k),
                                                late_s=max(0.0, -wait))
                    written += 1
            except BaseException:
                rig.stage.stop()
                raise
            ax.wait(ax.sweep_timeout(sch["end"], sch["speed"]))
    return got, written


def _capture_and_write(rig, out: Path, pose: int, k: int, exposure: float, journal: Journal, crash, plan,
                       sweep=None, late_s: float = 0.0) -> dict:
    gain = float(plan.get("exposure", {}).get("gain", 1.0))
    info = {"pose_index": pose, "exposure_index": k}
    frame = rig.capture(exposure, gain, info=info) if sweep is None else rig.capture_moving(exposure, gain, info=info)
    rel = frame_file(pose, k)
    path = write_dng(frame, out / rel)
    crash("frame-written")
    stats = frame.statistics()
    signal_max = int(frame.raw.max()) - int(frame.black_level.max())
    entry = {
        "type": "frame", "pose": pose, "exposure": k, "exposure_s": exposure, "gain": gain, "file": rel,
        "sha256": sha256_file(path), "data_sha256": hashlib.sha256(frame.raw.tobytes()).hexdigest(),
        "rig_time_s": frame.rig_time_s, "positions": frame.positions,
        "saturated_fraction": max(s["saturated_fraction"] for s in stats.values()), "max_signal_dn": signal_max,
    }
    if sweep is not None:  # a fly frame: where the exposure ended too, and which frame of which sweep it is
        entry.update(positions=_on_step(frame.positions), positions_end=_on_step(frame.info["positions_end"]),
                     rig_time_end_s=frame.info["rig_time_end_s"], sweep={"exposure": sweep[0], "frame": sweep[1]},
                     late_s=late_s)
    journal.append(entry)
    crash("journal-appended")
    return entry


#: a fly frame's stamps are journalled on the mechanics' step (deg), as the simulator renders its sub-exposure poses
#: (far below any encoder's: GRBL reports 1e-3 deg): the trajectory of a sweep read at a resumed run's other rig
#: times, from another run-up, gives the same positions to 1e-13 deg only, and the journal (the reducer's geometry)
#: would not repeat the uninterrupted run's
STAMP_STEP_DECIMALS = 6


def _on_step(positions: dict) -> dict:
    return {k: round(float(v), STAMP_STEP_DECIMALS) for k, v in positions.items()}


def _adapt(exposures: list[float], frames: dict, rigfile, opt: AcquireOptions):
    """A further exposure when the bracket's shortest frame saturates (a
    quarter of it) or its longest is too dark (four times it), within the
    camera's range; None when the bracket is good."""
    emin, emax = rigfile.exposure_range
    shortest = min(range(len(exposures)), key=lambda i: exposures[i])
    longest = max(range(len(exposures)), key=lambda i: exposures[i])
    speeds = getattr(rigfile, "shutter_speeds", None)
    if shortest in frames and frames[shortest]["saturated_fraction"] > opt.saturated_limit:
        t = exposures[shortest] / 4.0
        if speeds:  # a discrete camera: the longest of its speeds at or below a quarter
            below = [s for s in speeds if s <= t * (1 + 1e-12)]
            t = max(below) if below else None
        return t if t is not None and t >= emin and t not in exposures else None
    full = rigfile.white_level - rigfile.black_level
    if longest in frames and frames[longest]["max_signal_dn"] < 0.05 * full:
        t = exposures[longest] * 4.0
        if speeds:  # the shortest of its speeds at or above four times
            above = [s for s in speeds if s >= t * (1 - 1e-12)]
            t = min(above) if above else None
        return t if t is not None and t <= emax and t not in exposures else None
    return None

