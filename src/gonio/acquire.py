"""The acquisition engine: runs a plan on a rig and never loses a frame.

For each pose, in the plan's order: move, verify the read-back (retry, then
stop), capture the bracket (adding a shorter exposure when the shortest frame
saturates, a longer one when the longest is too dark), write each frame as a
DNG atomically, then append a line to ``journal.jsonl`` and fsync it. The
journal is the truth of a run: ``--resume`` replays it, keeps every frame whose
file still matches its checksum and captures the rest again; frames are seeded
by (scene seed, pose, exposure index) on simulated rigs, so a resumed run
repeats an uninterrupted one bit for bit.

Run directory::

    RUN/manifest.json    what ran: rig, scene, plan hash, versions, times
    RUN/plan.json        the plan, copied (a run is self-contained)
    RUN/journal.jsonl    one JSON object per line, append-only, fsynced
    RUN/frames/pPPPPP_eEE.dng

Crash-test hook: ``GONIO_CRASH_AT=POINT:N`` (POINT ``frame-written`` — after
the DNG's rename, before its journal line —, ``journal-appended`` or
``pose-done``) makes the process kill itself with SIGKILL at the N-th such
point (``POINT:N:INT`` sends SIGINT instead, as Ctrl+C would); the tests use
it to stop a run at exact places without timing races.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import signal
import sys
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from drivers.errors import DeviceError
from drivers.raw import write_dng
from gonio import __version__
from gonio.errors import GonioError, InputError
from gonio.files import atomic_write, sha256_file
from gonio.plan import check_plan_against_rig, plan_hash, read_plan, summary
from gonio.rig import open_rig
from gonio.rigfile import load_rig, resolve_rig

__all__ = ["RunStopped", "Journal", "AcquireOptions", "acquire", "dry_run"]

RUN_FORMAT = "gonio-run"
RUN_VERSION = 1


class RunStopped(GonioError):
    """A run stopped on a device failure or an interrupt; it can be resumed."""

    exit_status = 1


def _atomic_json(path: Path, obj) -> None:
    atomic_write(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


class _Crash:
    """The GONIO_CRASH_AT hook (see the module docstring)."""

    def __init__(self):
        parts = os.environ.get("GONIO_CRASH_AT", "").split(":")
        self.point = parts[0]
        self.n = int(parts[1]) if len(parts) > 1 and parts[1].isdigit() else 0
        self.signal = signal.SIGINT if len(parts) > 2 and parts[2] == "INT" else signal.SIGKILL
        self.count = 0

    def __call__(self, point: str) -> None:
        if self.n and point == self.point:
            self.count += 1
            if self.count == self.n:
                os.kill(os.getpid(), self.signal)


class Journal:
    """The append-only run journal: one JSON object per line, fsynced."""

    def __init__(self, path: Path):
        self.path = path

    def read(self, repair: bool = False) -> list[dict]:
        """Every entry. A last line cut short (power lost mid-write) is an
        error naming it, or with ``repair`` dropped (the journal is backed up
        first as journal.jsonl.bak)."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        lines = data.split(b"\n")
        entries = []
        for n, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            try:
                entries.append(json.loads(line))
            except ValueError:
                last = n == len(lines) or (n == len(lines) - 1 and not lines[-1])
                if not last:
                    raise InputError(str(self.path), f"line {n} is not valid JSON; the journal is damaged") from None
                if not repair:
                    raise InputError(
                        str(self.path),
                        f"the last line ({n}) is cut short (the run lost power mid-write?); "
                        "resume with --repair-journal to drop it (the journal is backed up first)",
                    ) from None
                shutil.copy2(self.path, self.path.with_suffix(".jsonl.bak"))
                keep = b"\n".join(lines[: n - 1]) + b"\n"
                with open(self.path, "wb") as f:
                    f.write(keep)
                    f.flush()
                    os.fsync(f.fileno())
                break
        return entries

    def append(self, entry: dict) -> None:
        line = (json.dumps(entry, sort_keys=True) + "\n").encode()
        # One write of a whole line, then fsync: a crash leaves the line
        # whole or absent (only power loss can cut it, which read() reports).
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)


@dataclass
class AcquireOptions:
    rig: str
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


def _check_plan_and_rig(opt: AcquireOptions):
    plan, data = read_plan(opt.plan)
    rigfile = load_rig(opt.rig)
    if plan["rig"].get("name") != rigfile.name:
        raise InputError(opt.plan, f"this plan is for rig {plan['rig'].get('name')!r}, not {rigfile.name!r}",
                         field="rig")
    check_plan_against_rig(plan, rigfile, opt.plan)
    return plan, data, rigfile


def _frame_bytes(rigfile) -> int:
    return rigfile.camera.width * rigfile.camera.height * 2 + 16384


def dry_run(opt: AcquireOptions) -> list[str]:
    """Check a plan against a rig (limits, separation, exposures, disk space)
    and return the summary lines; nothing moves."""
    plan, _, rigfile = _check_plan_and_rig(opt)
    frames = plan["estimate"]["frames"]
    need = frames * _frame_bytes(rigfile)
    out = Path(opt.out)
    probe = out if out.exists() else out.parent if str(out.parent) else Path(".")
    free = shutil.disk_usage(probe).free
    if need > free:
        raise InputError(opt.out, f"the run needs about {need / 1e9:.2f} GB for {frames:,} frames; {free / 1e9:.2f} GB free")
    return summary(plan) + [f"disk: about {need / 1e6:.1f} MB for {frames:,} frames ({free / 1e9:.1f} GB free)",
                            "dry run: every pose is within the rig's limits; nothing moved"]


def _prepare_run(opt: AcquireOptions, plan_data: bytes, rigfile, scene_path) -> tuple[Path, dict]:
    out = Path(opt.out)
    manifest_path = out / "manifest.json"
    phash = plan_hash(plan_data)
    if opt.resume:
        if not manifest_path.is_file():
            raise InputError(opt.out, "is not a run directory (no manifest.json); start a run without --resume")
        try:
            manifest = json.loads(manifest_path.read_text())
        except ValueError as e:
            raise InputError(str(manifest_path), f"not valid JSON ({e})") from None
        if manifest.get("format") != RUN_FORMAT:
            raise InputError(str(manifest_path), "not a gonio run manifest")
        if manifest.get("plan_sha256") != phash:
            raise InputError(opt.out, "this run belongs to another plan (the plan's checksum differs); "
                             "give the plan it was started with, or a new --out")
        return out, manifest
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(opt.out, "already exists and is not empty; resume it with --resume or choose a new --out")
    calibration = _calibration_records(opt, rigfile)  # a bad calibration file stops here, before anything is written
    (out / "frames").mkdir(parents=True, exist_ok=True)
    (out / "plan.json").write_bytes(plan_data)
    rig_path = resolve_rig(opt.rig)
    manifest = {
        "format": RUN_FORMAT,
        "version": RUN_VERSION,
        "gonio_version": __version__,
        "plan_sha256": phash,
        "rig": {"spec": opt.rig, "name": rigfile.name, "sha256": sha256_file(rig_path)},
        "scene": None if scene_path is None else {"path": str(scene_path), "sha256": sha256_file(scene_path)},
        "calibration": calibration,
        "sessions": [],
        "ended": None,
    }
    _atomic_json(manifest_path, manifest)
    return out, manifest


def _calibration_records(opt: AcquireOptions, rigfile) -> list[dict]:
    """The calibrations given, validated against the rig and recorded with their
    checksums (absolute paths, so that gonio reduce finds them from anywhere)."""
    if not opt.calibration:
        return []
    from gonio.calibrate import load_calibrations

    cs = load_calibrations([Path(p).resolve() for p in opt.calibration], rigfile)
    return cs.records


def _now(rig) -> dict:
    return {"rig_time_s": rig.clock.now(), "wall_time": datetime.now(UTC).isoformat(timespec="milliseconds")}


def acquire(opt: AcquireOptions) -> list[str]:
    """Run (or resume) a plan; returns summary lines. Raises RunStopped on a
    device failure or Ctrl+C (the run is then resumable), InputError on bad input."""
    plan, plan_data, rigfile = _check_plan_and_rig(opt)
    scene_path = Path(opt.scene) if opt.scene else (rigfile.scene if rigfile.backend == "sim" else None)
    out, manifest = _prepare_run(opt, plan_data, rigfile, scene_path)
    journal = Journal(out / "journal.jsonl")
    entries = journal.read(repair=opt.repair_journal)
    crash = _Crash()

    # What the journal says is done, checked against the files.
    frames: dict[tuple[int, int], dict] = {}
    for e in entries:
        if e.get("type") == "frame":
            frames[(e["pose"], e["exposure"])] = e
    verified: dict[tuple[int, int], dict] = {}
    bad = 0
    for key, e in frames.items():
        p = out / e["file"]
        if p.is_file() and sha256_file(p) == e["sha256"]:
            verified[key] = e
        else:
            bad += 1
    poses_done = {e["pose"] for e in entries if e.get("type") == "pose_done"}

    rig = open_rig(opt.rig, opt.scene)
    resume_cmd = (f"gonio acquire --rig {opt.rig} --plan {opt.plan} --out {opt.out}"
                  + (f" --scene {opt.scene}" if opt.scene else "") + " --resume")
    interrupted = {"flag": False}

    def on_sigint(signum, frame):
        interrupted["flag"] = True

    old_handler = signal.signal(signal.SIGINT, on_sigint) if _main_thread() else None
    bar = None
    total_frames = plan["estimate"]["frames"]
    try:
        rig.connect()
        if not rig.stage.is_homed:
            rig.stage.home()
        session = {"started": _now(rig), "resumed": bool(opt.resume), "verified_frames": len(verified),
                   "frames_to_recapture": bad,
                   # the scene this session rendered (simulated rigs): a resume may use a repaired one
                   "scene": None if scene_path is None else {"path": str(scene_path), "sha256": sha256_file(scene_path)}}
        manifest["sessions"].append(session)
        _atomic_json(out / "manifest.json", manifest)
        journal.append({"type": "session", **session})
        rig.light.on()
        if opt.progress and not opt.quiet:
            from tqdm import tqdm

            # disable=None: no bar when stderr is not a terminal (logs, CI)
            bar = tqdm(total=total_frames, unit="frame", desc="acquire", file=sys.stderr, dynamic_ncols=True,
                       disable=None)
            bar.update(min(len(verified), total_frames))
        written = 0
        est_total = plan["estimate"]["total_s"]
        for step, idx in enumerate(plan["order"]):
            pose = plan["poses"][idx]
            planned = list(pose["bracket"])
            have = {k: e for (p, k), e in verified.items() if p == idx}
            if idx in poses_done and all(k in have for k in range(len(planned))):
                continue
            _move_verified(rig, pose["axes"], opt)
            exposures = list(planned)
            got = dict(have)
            k = 0
            while k < len(exposures):
                if interrupted["flag"]:
                    raise KeyboardInterrupt
                if k not in got:
                    got[k] = _capture_and_write(rig, out, idx, k, exposures[k], journal, crash, plan)
                    written += 1
                    if bar is not None:
                        bar.update(1)
                k += 1
                if k == len(exposures) and len(exposures) - len(planned) < opt.max_extra_exposures:
                    nxt = _adapt(exposures, got, rigfile, opt)
                    if nxt is not None:
                        exposures.append(nxt)
                        if bar is not None:
                            bar.total += 1
                            bar.refresh()
            journal.append({"type": "pose_done", "pose": idx, "exposures": exposures, **_now(rig)})
            crash("pose-done")
            if bar is not None:
                done_share = (step + 1) / max(1, len(plan["order"]))
                bar.set_postfix_str(f"poses {step + 1}/{len(plan['order'])}, rig ETA "
                                    f"{max(0.0, est_total * (1 - done_share)):.0f} s")
        ended = _now(rig)
        journal.append({"type": "end", **ended})
        manifest["ended"] = ended
        session["ended"] = ended
        _atomic_json(out / "manifest.json", manifest)
        return [f"run complete: {len(plan['order'])} poses, {written} frames written this session "
                f"({len(verified)} kept from before, {bad} recaptured); rig time {rig.clock.now():.1f} s",
                f"run directory: {out}"]
    except KeyboardInterrupt:
        _safe_stop(rig, journal, "interrupted")
        raise RunStopped(f"interrupted; the frames written are kept. Resume with: {resume_cmd}") from None
    except DeviceError as e:
        _safe_stop(rig, journal, str(e))
        raise RunStopped(f"stopped: {e}. The journal is consistent; after fixing the rig, resume with: "
                         f"{resume_cmd}") from None
    finally:
        if bar is not None:
            bar.close()
        if old_handler is not None:
            signal.signal(signal.SIGINT, old_handler)
        with contextlib.suppress(DeviceError):  # closing a failed rig must not hide why it failed
            rig.close()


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


def _capture_and_write(rig, out: Path, pose: int, k: int, exposure: float, journal: Journal, crash, plan) -> dict:
    gain = float(plan.get("exposure", {}).get("gain", 1.0))
    frame = rig.capture(exposure, gain, info={"pose_index": pose, "exposure_index": k})
    rel = f"frames/p{pose:05d}_e{k:02d}.dng"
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
    journal.append(entry)
    crash("journal-appended")
    return entry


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


def run_digest(out) -> dict:
    """(pose, exposure) → sha256 of the raw pixel data, from a run's journal
    (the last entry for each frame): what "the same run" means."""
    entries = Journal(Path(out) / "journal.jsonl").read()
    return {(e["pose"], e["exposure"]): e["data_sha256"] for e in entries if e.get("type") == "frame"}
