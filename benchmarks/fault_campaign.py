"""Fault campaign (issue 15): gonio's run safety under kills, interrupts, damage, bad input and full disks.

    python benchmarks/fault_campaign.py [--seed 15] [--kills 40] [--sigints 4] [--fuzz-scale 2] [--workers 2]
                                        [--json PATH] [--keep DIR]

Makes one reference run (sim:gonio4, a 6-pose plan whose poses take adaptive extra exposures, a white
reference calibration) and then, each case in its own folder, through the CLI in subprocesses:

* kill -9 at a random crash point (``GONIO_CRASH_AT``: frame-written, journal-appended, pose-done, N in range),
  a third of them killed again during the resume, then ``--resume`` to the end;
* SIGINT (Ctrl+C) at random points: exit 1, one line with the resume hint, journal ending "stopped", resume;
* on-disk damage of a finished run (frames planned and adaptive-extra deleted/truncated/flipped, journal and
  manifest damage, stale temporaries and locks, ...), each through ``acquire --resume`` and ``reduce``;
* a real full disk and a real read-only disk (tmpfs in a private mount namespace: ``unshare -m``), for a run
  and ``--dry-run``; the partial run of the full disk is copied out and resumed;
* two processes on one run (a resume against a run held by a SIGSTOPped process, two resumes at once);
* the hypothesis fuzz module over every file-reading command (tests/test_fuzz_inputs.py, GONIO_FUZZ_SCALE).

A case is judged by the rules of issue 15 (bad input: exit 2, one "gonio: error: " line, nothing written;
device failure, interrupt, full disk: exit 1, one line with "--resume", then a resume to the reference run;
kill -9: the resume gives the reference run, one journal line per frame, no temporaries, checksums true).
Prints a table per category and each failing case (its commands, exit status, stderr); writes the figures
with --json PATH. Exit status 0 when no case failed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import Journal, last_frames, run_digest
from gonio.calibration.white import measure_white_reference
from gonio.rigs.rigfile import load_rig

ROOT = Path(__file__).resolve().parents[1]
PY = [sys.executable, "-P", "-m", "gonio"]
KINDS = ("traceback", "left_behind", "wrong_exit", "bad_message", "lost_frames", "not_repaired")
HEAD = {"traceback": "tracebacks", "left_behind": "files left", "wrong_exit": "wrong exit", "bad_message": "bad msg",
        "lost_frames": "lost/wrong frames", "not_repaired": "repaired-but-not"}
POINTS = ("frame-written", "journal-appended", "pose-done")


# ---------------------------------------------------------------------------------------------------- cases
@dataclass
class Case:
    category: str
    name: str
    steps: list = field(default_factory=list)  # (command, exit status, stderr)
    fails: dict = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    notes: list = field(default_factory=list)
    skipped: str | None = None
    count: int = 1  # examples a case stands for (the fuzz module: its examples)
    failed_examples: int = 0

    def fail(self, kind: str, why: str) -> None:
        self.fails[kind] += 1
        self.notes.append(f"{kind}: {why}")

    @property
    def ok(self) -> bool:
        return self.skipped is None and not any(self.fails.values())


class Ref:
    """The reference: plan, white reference, the uninterrupted run and its figures."""

    def __init__(self, base: Path):
        self.base = base
        rig = load_rig("sim:gonio4")
        self.white = base / "white.json"
        measure_white_reference(rig, 0.98, self.white)
        self.plan = make_plan(rig, PlanOptions("merl-grid", stride=(45, 45, 90)))
        self.plan_path = base / "plan.json"
        write_plan(self.plan, self.plan_path)
        self.run = base / "ref"
        acquire(AcquireOptions(rig, str(self.plan_path), str(self.run), quiet=True, calibration=(str(self.white),)))
        self.digest = run_digest(self.run)
        entries = Journal(self.run / "journal.jsonl").read()
        frames = [e for e in entries if e["type"] == "frame"]
        self.points = {"frame-written": len(frames), "journal-appended": len(frames),
                       "pose-done": sum(e["type"] == "pose_done" for e in entries)}
        self.extras = sorted(k for k in self.digest if k[1] >= len(self.plan["poses"][k[0]]["bracket"]))
        self.planned = sorted(k for k in self.digest if k[1] < len(self.plan["poses"][k[0]]["bracket"]))
        self.frame_bytes = rig.camera.width * rig.camera.height * 2 + 16384

    def acquire_cmd(self, out, *extra, calibration=True):
        return [*PY, "acquire", "--rig", "sim:gonio4", "--plan", str(self.plan_path), "--out", str(out), "--quiet",
                *(["--calibration", str(self.white)] if calibration and "--resume" not in extra else []), *extra]

    def resume_cmd(self, out, *extra):
        return self.acquire_cmd(out, "--resume", *extra)


def run(case: Case, cmd, env=None, timeout=180, check_traceback=True):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})})
    shown = " ".join(f"{k}={v}" for k, v in (env or {}).items()) + (" " if env else "") + " ".join(map(str, cmd))
    case.steps.append((shown, r.returncode, r.stderr))
    if check_traceback and ("Traceback" in r.stderr or "Traceback" in r.stdout):
        case.fail("traceback", f"{shown}: a traceback")
    return r


def snapshot(root: Path) -> dict:
    """Every path under root with its content's hash (a folder as 'dir'); a run's .lock by name only."""
    out = {}
    for p in sorted(Path(root).rglob("*")):
        rel = str(p.relative_to(root))
        if p.name == ".lock":
            out[rel] = "lock"
        elif p.is_symlink():
            out[rel] = "link"
        elif p.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def diff(a: dict, b: dict) -> str:
    changed = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    return ", ".join(changed[:6]) + (" ..." if len(changed) > 6 else "")


def one_line(case: Case, r, what: str, contains: str | None = None) -> None:
    lines = r.stderr.strip("\n").splitlines()
    if len(lines) != 1 or not lines[0].startswith("gonio: error: "):
        case.fail("bad_message", f"{what}: {len(lines)} stderr lines, not one 'gonio: error: ' line")
    elif contains and contains not in lines[0]:
        case.fail("bad_message", f"{what}: the line does not contain {contains!r}")


def expect_bad_input(case: Case, r, root: Path, before: dict, what: str) -> None:
    if r.returncode != 2:
        case.fail("wrong_exit", f"{what}: exit {r.returncode}, expected 2")
    one_line(case, r, what)
    after = snapshot(root)
    if after != before:
        case.fail("left_behind", f"{what}: changed {diff(before, after)}")


def expect_stopped(case: Case, r, run_dir: Path, what: str, last_stopped=True) -> None:
    if r.returncode != 1:
        case.fail("wrong_exit", f"{what}: exit {r.returncode}, expected 1")
    one_line(case, r, what, "--resume")
    try:
        entries = Journal(run_dir / "journal.jsonl").read()
    except Exception as e:  # noqa: BLE001 - a journal the reader refuses is the failure
        case.fail("lost_frames", f"{what}: the journal does not read back ({e})")
        return
    if last_stopped and (not entries or entries[-1].get("type") != "stopped"):
        case.fail("lost_frames", f"{what}: the journal's last entry is {entries[-1].get('type') if entries else None}")


def verify_run(case: Case, ref: Ref, out: Path, unique=True, what="the resumed run") -> None:
    """The run is the reference: digest, one frame line per frame (unique), checksums, no temporaries."""
    try:
        entries = Journal(out / "journal.jsonl").read()
        digest = run_digest(out)
    except Exception as e:  # noqa: BLE001
        case.fail("lost_frames", f"{what}: the journal does not read back ({e})")
        return
    if digest != ref.digest:
        missing = len(ref.digest.keys() - digest.keys())
        wrong = sum(1 for k in digest if k in ref.digest and digest[k] != ref.digest[k])
        extra = len(digest.keys() - ref.digest.keys())
        case.fail("lost_frames", f"{what}: digest differs ({missing} missing, {wrong} wrong, {extra} extra)")
    frame_lines = [e for e in entries if e.get("type") == "frame"]
    if unique and len(frame_lines) != len({(e["pose"], e["exposure"]) for e in frame_lines}):
        case.fail("lost_frames", f"{what}: {len(frame_lines)} frame lines for "
                  f"{len({(e['pose'], e['exposure']) for e in frame_lines})} frames (some captured twice)")
    pd = [e["pose"] for e in entries if e.get("type") == "pose_done"]
    if unique and len(pd) != len(set(pd)):
        case.fail("lost_frames", f"{what}: a pose closed twice in the journal")
    if not entries or entries[-1].get("type") != "end":
        case.fail("lost_frames", f"{what}: the journal does not end with 'end'")
    for e in last_frames(entries).values():
        p = out / e["file"]
        if not p.is_file() or hashlib.sha256(p.read_bytes()).hexdigest() != e["sha256"]:
            case.fail("lost_frames", f"{what}: {e['file']} missing or not its journalled checksum")
    frames = out / "frames"
    temps = [p.name for p in frames.iterdir() if p.name.startswith(".")] if frames.is_dir() else ["no frames/"]
    temps += [p.name for p in out.iterdir() if p.name.endswith(".tmp") or p.name.endswith(".new")]
    if temps:
        case.fail("left_behind", f"{what}: temporaries left: {temps[:4]}")
    staging = [p.name for p in out.parent.iterdir() if p.name.endswith(".new")]
    if staging:
        case.fail("left_behind", f"{what}: staging folders left: {staging}")


def resume_to_end(case: Case, ref: Ref, out: Path, unique=True, what="resume") -> None:
    r = run(case, ref.resume_cmd(out))
    if r.returncode != 0:
        case.fail("wrong_exit", f"{what}: exit {r.returncode}, expected 0")
        return
    verify_run(case, ref, out, unique=unique)


# ---------------------------------------------------------------------------------------------------- kills
def kill_trial(ref: Ref, d: Path, i: int, first: tuple, second: tuple | None) -> Case:
    case = Case("kill -9 (+ resume)", f"kill #{i} {first[0]}:{first[1]}" + (f", resume {second[0]}:{second[1]}"
                                                                         if second else ""))
    out = d / "run"
    r = run(case, ref.acquire_cmd(out), env={"GONIO_CRASH_AT": f"{first[0]}:{first[1]}"})
    if r.returncode != -9:
        case.fail("wrong_exit", f"the first run: exit {r.returncode}, expected -9 (killed)")
    if second:
        try:
            done = len(run_digest(out))
        except Exception:  # noqa: BLE001
            done = 0
        left = max(1, (len(ref.digest) - done) if second[0] != "pose-done" else ref.points["pose-done"])
        n = 1 + (second[1] - 1) % left  # in range of what the resume has left to do
        case.name = case.name.rsplit(":", 1)[0] + f":{n}"
        r = run(case, ref.resume_cmd(out), env={"GONIO_CRASH_AT": f"{second[0]}:{n}"})
        if r.returncode == 0:
            case.notes.append("(the resume finished before its crash point)")
        elif r.returncode != -9:
            case.fail("wrong_exit", f"the killed resume: exit {r.returncode}, expected -9")
    resume_to_end(case, ref, out)
    return case


def sigint_trial(ref: Ref, d: Path, i: int, point: str, n: int, during_resume: bool) -> Case:
    case = Case("SIGINT (Ctrl+C)", f"SIGINT #{i} at {point}:{n}" + (" during a resume" if during_resume else ""))
    out = d / "run"
    if during_resume:
        r = run(case, ref.acquire_cmd(out), env={"GONIO_CRASH_AT": "frame-written:2"})
        if r.returncode != -9:
            case.fail("wrong_exit", f"the first run: exit {r.returncode}, expected -9")
        r = run(case, ref.resume_cmd(out), env={"GONIO_CRASH_AT": f"{point}:{n}:INT"})
    else:
        r = run(case, ref.acquire_cmd(out), env={"GONIO_CRASH_AT": f"{point}:{n}:INT"})
    expect_stopped(case, r, out, "the interrupted run")
    resume_to_end(case, ref, out)
    return case


# ---------------------------------------------------------------------------------------------------- damage
def _flip(p: Path) -> None:
    b = bytearray(p.read_bytes())
    for k in range(len(b) // 2, len(b) // 2 + 32):
        b[k] ^= 0xFF
    p.write_bytes(bytes(b))


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 3])


def _frame(ref: Ref, which: str):
    return ref.run / "frames" / f"p{which[0]:05d}_e{which[1]:02d}.dng"


def _edit_manifest(change):
    def edit(run):
        m = json.loads((run / "manifest.json").read_text())
        change(m)
        (run / "manifest.json").write_text(json.dumps(m))
    return edit


def _edit_frame_line(change):
    def edit(run):
        lines = (run / "journal.jsonl").read_text().splitlines()
        n = next(i for i, s in enumerate(lines) if '"type": "frame"' in s)
        lines[n] = json.dumps(change(json.loads(lines[n])))
        (run / "journal.jsonl").write_text("\n".join(lines) + "\n")
    return edit


def _set(key, value):
    return lambda e: {**e, key: value}


def _drop(key):
    return lambda e: {k: v for k, v in e.items() if k != key}


def _journal_middle_garbage(run):
    lines = (run / "journal.jsonl").read_bytes().split(b"\n")
    lines.insert(len(lines) // 2, b"\x00\xffgarbage{")
    (run / "journal.jsonl").write_bytes(b"\n".join(lines))


def _plan_changed(run):
    p = json.loads((run / "plan.json").read_text())
    p["poses"][0]["bracket"] = [x * 2 for x in p["poses"][0]["bracket"]]
    (run / "plan.json").write_text(json.dumps(p))


def _stale_lock(run):
    (run / ".lock").write_text(json.dumps({"pid": 999999, "host": os.uname().nodename, "since": "2020-01-01T00:00:00"}))


def _calibration_damaged(run):
    c = next((run / "calibrations").glob("*.json"))
    c.write_bytes(c.read_bytes()[:-20] + b"!!garbage!!")


def damages(ref: Ref) -> dict:
    """name → (damage(run), frames it damages [(pose, exposure)], what resume should do: 'repair' | 'refuse' |
    'either')."""
    planned, extra = ref.planned[len(ref.planned) // 2], ref.extras[len(ref.extras) // 2]
    fr = lambda run, k: run / "frames" / f"p{k[0]:05d}_e{k[1]:02d}.dng"  # noqa: E731
    return {
        "planned frame deleted": (lambda run: fr(run, planned).unlink(), [planned], "repair"),
        "planned frame truncated": (lambda run: _truncate(fr(run, planned)), [planned], "repair"),
        "planned frame bytes flipped": (lambda run: _flip(fr(run, planned)), [planned], "repair"),
        "extra frame deleted": (lambda run: fr(run, extra).unlink(), [extra], "repair"),
        "extra frame truncated": (lambda run: _truncate(fr(run, extra)), [extra], "repair"),
        "extra frame bytes flipped": (lambda run: _flip(fr(run, extra)), [extra], "repair"),
        "frames/ deleted": (lambda run: shutil.rmtree(run / "frames"), sorted(ref.digest), "repair"),
        "stale temporary DNG": (lambda run: (run / "frames" / ".p00001_e00.a1b2c3d4.dng").write_bytes(b"half"), [],
                                "repair"),
        "stale temporary manifest": (lambda run: (run / ".manifest.json.a1b2c3d4.tmp").write_bytes(b"{"), [],
                                     "repair"),
        "stale .lock of a dead pid": (_stale_lock, [], "repair"),
        "torn last journal line": (lambda run: (run / "journal.jsonl").write_bytes(
            (run / "journal.jsonl").read_bytes() + b'{"type": "fra'), [], "refuse"),
        "garbage journal line in the middle": (_journal_middle_garbage, [], "refuse"),
        "journal deleted": (lambda run: (run / "journal.jsonl").unlink(), [], "either"),
        "plan.json changed after the start": (_plan_changed, [], "either"),
        "calibration copy damaged": (_calibration_damaged, [], "either"),
        "manifest empty": (lambda run: (run / "manifest.json").write_bytes(b""), [], "refuse"),
        "manifest binary": (lambda run: (run / "manifest.json").write_bytes(bytes(range(256))), [], "refuse"),
        "manifest a list": (lambda run: (run / "manifest.json").write_text("[1, 2]"), [], "refuse"),
        "manifest without rig": (_edit_manifest(lambda m: m.pop("rig")), [], "refuse"),
        "manifest rig a string": (_edit_manifest(lambda m: m.__setitem__("rig", "sim:gonio4")), [], "refuse"),
        "manifest sessions a dict": (_edit_manifest(lambda m: m.__setitem__("sessions", {})), [], "refuse"),
        "frame line without file": (_edit_frame_line(_drop("file")), [], "refuse"),
        "frame line file elsewhere": (_edit_frame_line(_set("file", "../../etc/passwd")), [], "refuse"),
        "frame line without sha256": (_edit_frame_line(_drop("sha256")), [], "refuse"),
        "journal line a list": (_edit_frame_line(lambda e: [1, 2]), [], "refuse"),
        "pose not an integer": (_edit_frame_line(_set("pose", 0.5)), [], "refuse"),
        "pose a string": (_edit_frame_line(_set("pose", "0")), [], "refuse"),
        "exposure_s a string": (_edit_frame_line(_set("exposure_s", "x")), [], "refuse"),
    }


def damage_resume(ref: Ref, d: Path, name: str, spec) -> Case:
    damage, victims, expect = spec
    case = Case("damage → --resume", name)
    out = d / "run"
    shutil.copytree(ref.run, out, symlinks=True)
    damage(out)
    before = snapshot(d)
    r = run(case, ref.resume_cmd(out))
    if expect == "repair" or (expect == "either" and r.returncode == 0):
        if r.returncode != 0:
            case.fail("wrong_exit", f"resume: exit {r.returncode}, expected 0")
            return case
        verify_run(case, ref, out, unique=False)
        m = re.search(r"(\d+) recaptured", r.stdout)
        after = last_frames(Journal(out / "journal.jsonl").read()) if (out / "journal.jsonl").is_file() else {}
        for k in victims:
            p = out / "frames" / f"p{k[0]:05d}_e{k[1]:02d}.dng"
            if k not in after or not p.is_file() or hashlib.sha256(p.read_bytes()).hexdigest() != after[k]["sha256"]:
                case.fail("not_repaired", f"{p.name} not recaptured")
        if victims and m and int(m.group(1)) < len(victims) and name != "frames/ deleted":
            case.fail("not_repaired", f"resume reports {m.group(1)} recaptured for {len(victims)} damaged")
        if name == "calibration copy damaged":
            case.notes.append("resume accepted the run with a damaged calibration copy (exit 0)")
    else:
        expect_bad_input(case, r, d, before, "resume")
    return case


def damage_reduce(ref: Ref, d: Path, name: str, spec) -> Case:
    damage, victims, expect = spec
    case = Case("damage → reduce", name)
    out = d / "run"
    shutil.copytree(ref.run, out, symlinks=True)
    damage(out)
    before = snapshot(d)
    table = d / "t.npz"
    r = run(case, [*PY, "reduce", str(out), "-o", str(table), "--quiet"])
    if r.returncode == 2:
        expect_bad_input(case, r, d, before, "reduce")
    elif r.returncode == 1:  # incomplete: the table is written, marked so, one line says it
        one_line(case, r, "reduce", "incomplete")
        after = {k: v for k, v in snapshot(d).items() if k != "t.npz"}
        if after != before:
            case.fail("left_behind", f"reduce: changed {diff(before, after)}")
        if not victims and expect == "refuse":
            case.fail("wrong_exit", "reduce: exit 1 (incomplete) for a damaged run file, expected 2")
    elif r.returncode == 0:
        if victims or expect == "refuse":
            case.fail("wrong_exit", "reduce: exit 0 on a damaged run")
        after = {k: v for k, v in snapshot(d).items() if k != "t.npz"}
        if after != before:
            case.fail("left_behind", f"reduce: changed {diff(before, after)}")
        if name == "calibration copy damaged":
            case.fail("wrong_exit", "reduce: exit 0 with a damaged calibration copy")
        if name == "plan.json changed after the start":  # reduce reads the journal's positions, not plan.json
            case.notes.append("reduce does not read RUN/plan.json (exit 0)")
    else:
        case.fail("wrong_exit", f"reduce: exit {r.returncode}")
    return case


# ---------------------------------------------------------------------------------------------------- disks
def _unshare_ok() -> str | None:
    try:
        r = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=16k none /mnt && umount /mnt"],
                           capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        return str(e)
    return None if r.returncode == 0 else (r.stderr.strip() or f"exit {r.returncode}")


def _ns(case: Case, mnt: Path, opts: str, inner: list[str], after: str = "", env=None):
    """``inner`` run on a tmpfs mounted at mnt (opts) in a private mount namespace; then ``after`` (shell)."""
    mnt.mkdir(parents=True, exist_ok=True)
    q = " ".join("'" + str(a).replace("'", "'\\''") + "'" for a in inner)
    script = (f"mount -t tmpfs -o {opts} none '{mnt}' || exit 97; {q}; rc=$?; {after} exit $rc")
    return run(case, ["unshare", "-m", "sh", "-c", script], env=env)


def full_disk(ref: Ref, d: Path, dry: bool, why_not) -> Case:
    case = Case("full / read-only disk", "full disk" + (" --dry-run" if dry else " mid-run"))
    if why_not:
        case.skipped = f"unshare/mount not permitted: {why_not}"
        return case
    mnt, copy = d / "mnt", d / "copy"
    size_k = (5 * ref.frame_bytes + 96 * 1024) // 1024  # plan, manifest, calibration copy, journal and ~4 frames
    if dry:
        r = _ns(case, mnt, f"size={size_k}k", ref.acquire_cmd(mnt / "run", "--dry-run"),
                after=f"ls -A '{mnt}' > '{d}/listing';")
        if r.returncode not in (0, 2):
            case.fail("wrong_exit", f"dry run on a small disk: exit {r.returncode}, expected 0 or 2")
        if r.returncode == 2:
            one_line(case, r, "dry run")
        if (d / "listing").read_text().strip():
            case.fail("left_behind", f"dry run made {(d / 'listing').read_text().split()}")
        return case
    r = _ns(case, mnt, f"size={size_k}k", ref.acquire_cmd(mnt / "run"), after=f"cp -a '{mnt}/run' '{copy}';")
    if r.returncode == 97:
        case.skipped = "tmpfs mount failed"
        return case
    expect_stopped(case, r, copy, "the run on a full disk")
    if "No space left" not in r.stderr:
        case.fail("bad_message", "no 'No space left on device' in the message")
    try:
        n = len(run_digest(copy))
        case.notes.append(f"{n} of {len(ref.digest)} frames fitted")
    except Exception as e:  # noqa: BLE001 - a disk full before the journal's first line leaves none to count
        case.notes.append(f"no journal to count the frames of ({type(e).__name__})")
    resume_to_end(case, ref, copy, unique=False)
    # a disk too small for even the run directory: exit 2, nothing left
    tiny = d / "tiny"
    r = _ns(case, tiny, "size=8k", ref.acquire_cmd(tiny / "run"), after=f"ls -A '{tiny}' > '{d}/listing2';")
    if r.returncode != 2:
        case.fail("wrong_exit", f"a disk too small for the run directory: exit {r.returncode}, expected 2")
    one_line(case, r, "tiny disk")
    if (d / "listing2").read_text().strip():
        case.fail("left_behind", f"tiny disk: left {(d / 'listing2').read_text().split()}")
    return case


def read_only_disk(ref: Ref, d: Path, dry: bool, why_not) -> Case:
    case = Case("full / read-only disk", "read-only disk" + (" --dry-run" if dry else " run"))
    if why_not:
        case.skipped = f"unshare/mount not permitted: {why_not}"
        return case
    mnt = d / "mnt"
    extra = ["--dry-run"] if dry else []
    for target in (mnt / "run", mnt / "a" / "run"):
        r = _ns(case, mnt, "ro,size=1m", ref.acquire_cmd(target, *extra), after=f"ls -A '{mnt}' > '{d}/listing';")
        if r.returncode == 97:
            case.skipped = "tmpfs mount failed"
            return case
        if r.returncode != 2:
            case.fail("wrong_exit", f"{target}: exit {r.returncode}, expected 2")
        one_line(case, r, str(target))
        if (d / "listing").read_text().strip():
            case.fail("left_behind", f"left {(d / 'listing').read_text().split()}")
    if not dry:  # a finished run on a read-only disk, resumed (a damaged frame to recapture): refused, exit 2
        src = d / "src"
        shutil.copytree(ref.run, src)
        _flip(src / "frames" / f"p{ref.planned[0][0]:05d}_e{ref.planned[0][1]:02d}.dng")
        r = _ns(case, mnt, "size=4m", ["sh", "-c", f"cp -a '{src}' '{mnt}/run' && mount -o remount,ro '{mnt}' && "
                                       + " ".join(f"'{a}'" for a in ref.resume_cmd(mnt / "run"))])
        if r.returncode not in (1, 2):
            case.fail("wrong_exit", f"resume on a read-only disk: exit {r.returncode}, expected 2 (or 1)")
        one_line(case, r, "resume on a read-only disk")
    return case


# ---------------------------------------------------------------------------------------------------- locks
def _freeze(ref: Ref, cmd, point: str):
    p = subprocess.Popen(cmd, env={**os.environ, "GONIO_CRASH_AT": f"{point}:STOP"},
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status = os.waitpid(p.pid, os.WUNTRACED)
    return p, os.WIFSTOPPED(status)


def _finish(p, kill: bool) -> int:
    os.kill(p.pid, signal.SIGKILL if kill else signal.SIGCONT)
    return p.wait(timeout=180)


def lock_held_fresh(ref: Ref, d: Path, continue_it: bool) -> Case:
    case = Case("two processes on one run", "resume while a fresh run is held (SIGSTOP)"
                + (", then it continues" if continue_it else ", then it is killed"))
    out = d / "run"
    p, stopped = _freeze(ref, ref.acquire_cmd(out), "frame-written:3")
    try:
        if not stopped:
            case.fail("wrong_exit", "the holder did not stop")
            return case
        before = snapshot(d)
        for what, cmd in (("second resume", ref.resume_cmd(out)), ("second fresh start", ref.acquire_cmd(out))):
            r = run(case, cmd)
            expect_bad_input(case, r, d, before, what)
            if f"pid {p.pid}" not in r.stderr:
                case.fail("bad_message", f"{what}: the holder (pid {p.pid}) not named")
    finally:
        rc = _finish(p, kill=not continue_it)
    if continue_it:
        if rc != 0:
            case.fail("wrong_exit", f"the held run, continued: exit {rc}")
        verify_run(case, ref, out, what="the continued run")
    else:
        resume_to_end(case, ref, out)
    ends = sum(e.get("type") == "end" for e in Journal(out / "journal.jsonl").read())
    if ends != 1:
        case.fail("lost_frames", f"{ends} 'end' lines")
    return case


def two_resumes_held(ref: Ref, d: Path) -> Case:
    case = Case("two processes on one run", "two resumes: one held (SIGSTOP), one refused, the held continues")
    out = d / "run"
    r = run(case, ref.acquire_cmd(out), env={"GONIO_CRASH_AT": "journal-appended:3"})
    p, stopped = _freeze(ref, ref.resume_cmd(out), "journal-appended:1")
    try:
        before = snapshot(d)
        r = run(case, ref.resume_cmd(out))
        expect_bad_input(case, r, d, before, "the second resume")
        if f"pid {p.pid}" not in r.stderr:
            case.fail("bad_message", f"the holder (pid {p.pid}) not named")
    finally:
        rc = _finish(p, kill=False)
    if rc != 0:
        case.fail("wrong_exit", f"the held resume, continued: exit {rc}")
    verify_run(case, ref, out, what="the run")
    ends = sum(e.get("type") == "end" for e in Journal(out / "journal.jsonl").read())
    if ends != 1:
        case.fail("lost_frames", f"{ends} 'end' lines")
    return case


def two_resumes_race(ref: Ref, d: Path, i: int) -> Case:
    case = Case("two processes on one run", f"two resumes started at once #{i}")
    out = d / "run"
    run(case, ref.acquire_cmd(out), env={"GONIO_CRASH_AT": f"frame-written:{2 + i}"})
    cmd = ref.resume_cmd(out)
    ps = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    res = [(p.communicate(timeout=180), p.returncode) for p in ps]
    for (so, se), rc in res:
        case.steps.append((" ".join(cmd) + "  (one of two at once)", rc, se))
        if "Traceback" in se:
            case.fail("traceback", "a traceback")
    rcs = sorted(rc for _, rc in res)
    if rcs not in ([0, 2], [0, 0]):
        case.fail("wrong_exit", f"exit statuses {rcs}, expected 0 and 2 (or 0 and 0 when they did not overlap)")
    for (so, se), rc in res:
        if rc == 2:
            lines = se.strip().splitlines()
            if len(lines) != 1 or "in use by another gonio process (pid" not in lines[0]:
                case.fail("bad_message", f"the refused one: {se.strip()[:200]!r}")
    if rcs == [0, 0]:
        case.notes.append("(the two did not overlap)")
    verify_run(case, ref, out, what="the run")
    ends = sum(e.get("type") == "end" for e in Journal(out / "journal.jsonl").read())
    if ends != 1:
        case.fail("lost_frames", f"{ends} 'end' lines")
    return case


# ---------------------------------------------------------------------------------------------------- bad args
def bad_arguments(ref: Ref, d: Path) -> list:
    (d / "afile").write_text("x")
    (d / "nonempty").mkdir()
    (d / "nonempty" / "keep").write_text("keep me")
    cmds = {
        "plan missing": [*PY, "acquire", "--rig", "sim:gonio4", "--plan", str(d / "nope.json"), "--out",
                         str(d / "r1"), "--quiet"],
        "rig unknown": [*PY, "acquire", "--rig", "sim:nope", "--plan", str(ref.plan_path), "--out", str(d / "r2"),
                        "--quiet"],
        "--out is a file": ref.acquire_cmd(d / "afile"),
        "--out not empty": ref.acquire_cmd(d / "nonempty"),
        "--resume of a non-run": ref.resume_cmd(d / "nonempty"),
        "calibration missing": [*ref.acquire_cmd(d / "r3", calibration=False), "--calibration", str(d / "no.json")],
        "scene missing": [*ref.acquire_cmd(d / "r4"), "--scene", str(d / "no.toml")],
        "reduce a non-run": [*PY, "reduce", str(d / "nonempty"), "-o", str(d / "t.npz"), "--quiet"],
        "reduce a missing dir": [*PY, "reduce", str(d / "nope"), "-o", str(d / "t.npz"), "--quiet"],
        "reduce -o into a missing dir": [*PY, "reduce", str(ref.run), "-o", str(d / "no" / "t.npz"), "--quiet"],
        "reduce -o unknown format": [*PY, "reduce", str(ref.run), "-o", str(d / "t.xyz"), "--quiet"],
    }
    cases = []
    for name, cmd in cmds.items():
        case = Case("bad arguments", name)
        before = snapshot(d)
        r = run(case, cmd)
        expect_bad_input(case, r, d, before, name)
        cases.append(case)
    return cases


# ---------------------------------------------------------------------------------------------------- fuzz
def fuzz(scale: int) -> Case:
    case = Case("fuzzed inputs (hypothesis)", f"tests/test_fuzz_inputs.py × {scale}")
    cmd = [sys.executable, "-P", "-m", "pytest", "-q", "-p", "no:cacheprovider", "--hypothesis-show-statistics",
           "tests/test_fuzz_inputs.py"]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900,
                       env={**os.environ, "GONIO_FUZZ_SCALE": str(scale), "GONIO_FUZZ_NO_SHRINK": "1"})
    shown = f"GONIO_FUZZ_SCALE={scale} GONIO_FUZZ_NO_SHRINK=1 " + " ".join(cmd[2:])
    passing = failing = 0
    for m in re.finditer(r"(\d+) passing, (\d+) failing", r.stdout):
        passing, failing = passing + int(m.group(1)), failing + int(m.group(2))
    failed_tests = re.findall(r"^FAILED (\S+)", r.stdout, re.M)
    case.count = passing + failing
    case.failed_examples = max(failing, len(failed_tests))
    case.steps.append((shown, r.returncode, "\n".join(r.stdout.strip().splitlines()[-8:])))
    if r.returncode != 0:
        case.fail("wrong_exit", f"pytest exit {r.returncode}; failed: {failed_tests}")
        for t in failed_tests:
            case.notes.append(f"failed: {t}")
    return case


# ---------------------------------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--kills", type=int, default=40, help="kill -9 trials (a third also kill the resume)")
    ap.add_argument("--sigints", type=int, default=4)
    ap.add_argument("--races", type=int, default=3, help="pairs of resumes started at once")
    ap.add_argument("--fuzz-scale", type=int, default=2, help="GONIO_FUZZ_SCALE (388 examples × scale)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", default="", help="comma-separated categories to run (kill,sigint,damage,disk,lock,"
                    "args,fuzz); default all")
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--keep", metavar="DIR", help="work in DIR and keep it (default: a temporary folder)")
    args = ap.parse_args(argv)
    only = set(filter(None, args.only.split(","))) or {"kill", "sigint", "damage", "disk", "lock", "args", "fuzz"}
    t0 = time.perf_counter()
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="gonio-faults-"))
    base.mkdir(parents=True, exist_ok=True)
    try:
        ref = Ref(base)
        rng = random.Random(args.seed)
        jobs = []  # (callable, args) each given its own folder
        counter = iter(range(10**6))

        def job(fn, *a):
            jobs.append((fn, a))

        if "fuzz" in only:
            job(fuzz, args.fuzz_scale)  # the longest: first
        if "kill" in only:
            for i in range(args.kills):
                p1 = POINTS[i % 3] if i < 3 else rng.choice(POINTS)
                first = (p1, rng.randint(1, ref.points[p1]))
                second = None
                if i % 3 == 2:
                    p2 = rng.choice(POINTS)
                    second = (p2, rng.randint(1, ref.points[p2]))
                job(kill_trial, ref, None, i, first, second)
        if "sigint" in only:
            for i in range(args.sigints):
                p = POINTS[i % 3]
                job(sigint_trial, ref, None, i, p, rng.randint(1, ref.points[p] - 1), i == args.sigints - 1)
        if "damage" in only:
            for name, spec in damages(ref).items():
                job(damage_resume, ref, None, name, spec)
                job(damage_reduce, ref, None, name, spec)
        if "disk" in only:
            why_not = _unshare_ok()
            for dry in (False, True):
                job(full_disk, ref, None, dry, why_not)
                job(read_only_disk, ref, None, dry, why_not)
        if "lock" in only:
            job(lock_held_fresh, ref, None, False)
            job(lock_held_fresh, ref, None, True)
            job(two_resumes_held, ref, None)
            for i in range(args.races):
                job(two_resumes_race, ref, None, i)
        if "args" in only:
            job(bad_arguments, ref, None)

        lock = threading.Lock()
        done = []

        def execute(item):
            fn, a = item
            a = list(a)
            if None in a:
                with lock:
                    d = base / f"case{next(counter):03d}"
                d.mkdir()
                a[a.index(None)] = d
            try:
                res = fn(*a)
            except Exception as e:  # noqa: BLE001 - a campaign bug or an unexpected state: count it, go on
                res = Case("campaign errors", f"{fn.__name__}{tuple(x for x in a if not isinstance(x, Ref))}")
                res.fail("wrong_exit", f"the case raised {type(e).__name__}: {e}")
            res = res if isinstance(res, list) else [res]
            with lock:
                done.extend(res)
                print(f"  [{len(done):3d}] {'ok  ' if all(c.ok for c in res) else 'FAIL'} "
                      f"{res[0].category}: {res[0].name}", file=sys.stderr, flush=True)
            return res

        with ThreadPoolExecutor(max_workers=args.workers) as ex:
            list(ex.map(execute, jobs))
    finally:
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
    wall = time.perf_counter() - t0
    return report(done, wall, args)


def report(cases: list, wall: float, args) -> int:
    order = []
    for c in cases:
        if c.category not in order:
            order.append(c.category)
    rows = {}
    for cat in order:
        cs = [c for c in cases if c.category == cat]
        row = {"cases": sum(c.count for c in cs if not c.skipped), "skipped": sum(1 for c in cs if c.skipped),
               "passed": sum((c.count - c.failed_examples) if c.count > 1 else int(c.ok) for c in cs if not c.skipped)}
        for k in KINDS:
            row[k] = sum(c.fails[k] for c in cs)
        row["failed"] = sum(1 for c in cs if not c.skipped and not c.ok)
        rows[cat] = row
    total = {k: sum(r[k] for r in rows.values()) for k in ("cases", "skipped", "passed", *KINDS, "failed")}
    cols = ["cases", "passed", "skipped", *KINDS]
    w = max(len(c) for c in [*order, "total"]) + 2
    print(f"fault campaign: seed {args.seed}, {wall:.0f} s wall, {args.workers} workers")
    print(" " * w + "".join(f"{HEAD.get(c, c):>18s}" for c in cols))
    for cat in [*order, "total"]:
        r = rows.get(cat, total)
        print(f"{cat:{w}s}" + "".join(f"{r[c]:18d}" for c in cols))
    fuzzc = [c for c in cases if c.category.startswith("fuzz")]
    for c in fuzzc:
        print(f"fuzz: {c.count} examples run, {c.failed_examples} failing ({c.name})")
    bad = [c for c in cases if not c.ok]
    for c in bad:
        print(f"\n{'SKIPPED' if c.skipped else 'FAILED'}: {c.category}: {c.name}")
        if c.skipped:
            print(f"  {c.skipped}")
        for n in c.notes:
            print(f"  - {n}")
        for cmd, rc, err in c.steps:
            print(f"  $ {cmd}\n    exit {rc}")
            for line in err.strip().splitlines()[:4]:
                print(f"    | {line[:300]}")
    if args.json:
        out = {"seed": args.seed, "wall_s": wall, "workers": args.workers, "categories": rows, "total": total,
               "fuzz_examples": sum(c.count for c in fuzzc),
               "failures": [{"category": c.category, "name": c.name, "skipped": c.skipped, "notes": c.notes,
                             "steps": [{"command": s[0], "exit": s[1], "stderr": s[2]} for s in c.steps]}
                            for c in bad],
               "cases": [{"category": c.category, "name": c.name, "ok": c.ok, "skipped": c.skipped, "notes": c.notes,
                          "steps": [{"command": s[0], "exit": s[1], "stderr": s[2][-500:]} for s in c.steps]}
                         for c in cases]}
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0 if total["failed"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
