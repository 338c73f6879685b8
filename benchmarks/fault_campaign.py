"""Fault campaign (issues 15, 30): gonio's run safety under kills, interrupts, damage, bad input and full disks,
for stop-and-go, fly (continuous sweep) and adaptive acquisitions.

    python benchmarks/fault_campaign.py [--quick] [--modes stop,fly,adaptive,input] [--only CATEGORY,...]
                                        [--seed 15] [--kills 40] [--sigints 4] [--fuzz-scale 2] [--fly-kills 16]
                                        [--fly-sigints 7] [--ad-kills 8] [--ad-sigints 7] [--workers 2]
                                        [--json PATH] [--keep DIR]

``--quick`` takes small counts of every category; ``--modes`` and ``--only`` (e.g. ``--only fly-kill,ad-damage``)
choose what runs. Modes beside the stop-and-go one of issue 15 (below):

* fly: ``gonio plan --fly`` on tests/data/rigs/sphere-256.toml (the fly tests' plan cut to 24 frames in 9 sweeps),
  its white reference, run and reduced table; kill -9 at random crash points (and again in the resume), SIGINT at
  crash points and in a sweep's run-up (a hooked gonio: ``HOOK``), on-disk damage (the stop-and-go list and the
  sweep fields of a frame line) through ``acquire --resume`` and ``reduce``, full and read-only disk. A resumed fly
  run must be the uninterrupted one bit for bit: raw frames, journalled positions (start and end), reduced table.
* adaptive: ``gonio acquire --adaptive`` on tests/data/rigs/gonio4-320.toml (gold-ggx, the resume tests'
  settings: a 21-pose pilot and one 2-pose round); kill -9 anywhere in any round (crash points count over the
  process), SIGINT between rounds, in a round, in a fit, a choice, a reduction; damage of a finished acquisition
  (each must be repaired to the reference, a second resume writing nothing, or refused in one line naming it,
  nothing written); full disks of several sizes. A resumed acquisition must make the same choices (every planned,
  measured, fitted event's decisions, the stop) and give the same round plans, tables, materials and frames.
* input: bad input to fit, export (every format), render, plan --fly, acquire --adaptive, reduce --dask, tradeoff
  and every calibrate kind (outputs in missing or read-only folders or where a folder is, NaN/inf/negative
  numbers, folders for files, calibrations of the wrong kind, options that do not apply).

The stop-and-go mode (issue 15):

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
KINDS = ("traceback", "left_behind", "wrong_exit", "bad_message", "lost_frames", "not_repaired", "accepted")
HEAD = {"traceback": "tracebacks", "left_behind": "files left", "wrong_exit": "wrong exit", "bad_message": "bad msg",
        "lost_frames": "lost/wrong frames", "not_repaired": "repaired-but-not", "accepted": "damage accepted"}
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

    prefix = ""  # the categories' prefix (stop-and-go: none, the campaign of issue 15)
    fly = False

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

    def extra_checks(self, case: Case, out: Path, what: str) -> None:
        """What a mode checks beyond the frames' digest (fly: positions and the reduced table)."""


def run(case: Case, cmd, env=None, timeout=180, check_traceback=True):
    shown = " ".join(f"{k}={v}" for k, v in (env or {}).items()) + (" " if env else "") + " ".join(map(str, cmd))
    if cmd[:3] == [sys.executable, "-P", "-c"]:  # a hooked gonio (see HOOK): shown as the command it wraps
        shown = shown.replace(" ".join(map(str, cmd[:4])), "[hooked] gonio", 1)
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})})
    except subprocess.TimeoutExpired as e:
        err = e.stderr.decode(errors="replace") if isinstance(e.stderr, bytes) else (e.stderr or "")
        case.steps.append((shown, "timeout", err))
        case.fail("wrong_exit", f"{shown}: still running after {timeout} s (killed)")
        r = subprocess.CompletedProcess(cmd, 124, "", err)
        return r
    case.steps.append((shown, r.returncode, r.stderr))
    if check_traceback and ("Traceback" in r.stderr or "Traceback" in r.stdout):
        case.fail("traceback", f"{shown}: a traceback")
    return r


def snapshot(root: Path, locks: bool = False) -> dict:
    """Every path under root with its content's hash (a folder as 'dir'); a run's .lock by name only (a refused
    command may rewrite who last held it), or by its content too with ``locks``."""
    out = {}
    for p in sorted(Path(root).rglob("*")):
        rel = str(p.relative_to(root))
        if p.name == ".lock" and not locks:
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
    ref.extra_checks(case, out, what)


def resume_to_end(case: Case, ref: Ref, out: Path, unique=True, what="resume") -> None:
    r = run(case, ref.resume_cmd(out))
    if r.returncode != 0:
        case.fail("wrong_exit", f"{what}: exit {r.returncode}, expected 0")
        return
    verify_run(case, ref, out, unique=unique)


# ---------------------------------------------------------------------------------------------------- kills
def kill_trial(ref: Ref, d: Path, i: int, first: tuple, second: tuple | None) -> Case:
    case = Case(ref.prefix + "kill -9 (+ resume)", f"kill #{i} {first[0]}:{first[1]}" + (f", resume {second[0]}:{second[1]}"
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
    case = Case(ref.prefix + "SIGINT (Ctrl+C)", f"SIGINT #{i} at {point}:{n}" + (" during a resume" if during_resume else ""))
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
    planned, extra = ref.planned[len(ref.planned) // 2], (ref.extras[len(ref.extras) // 2] if ref.extras else None)
    fr = lambda run, k: run / "frames" / f"p{k[0]:05d}_e{k[1]:02d}.dng"  # noqa: E731
    out = {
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
    if extra is None:  # a plan without adaptive extra exposures (a fly plan's sweeps take none)
        out = {k: v for k, v in out.items() if not k.startswith("extra frame")}
    if ref.fly:  # a sweep's own fields in a frame line
        out["frame line positions_end dropped"] = (_edit_frame_line(_drop("positions_end")), [], "refuse")
        out["frame line sweep a string"] = (_edit_frame_line(_set("sweep", "x")), [], "refuse")
        out["frame line positions moved 1 deg"] = (_edit_frame_line(
            lambda e: {**e, "positions": {a: v + 1.0 for a, v in e["positions"].items()}}), [], "either")
        last = max(ref.planned)
        out["last sweep's frame deleted"] = (lambda run: fr(run, last).unlink(), [last], "repair")
    return out


def damage_resume(ref: Ref, d: Path, name: str, spec) -> Case:
    damage, victims, expect = spec
    case = Case(ref.prefix + "damage → --resume", name)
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
    case = Case(ref.prefix + "damage → reduce", name)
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
            case.fail("accepted", "reduce: exit 0 on a damaged run")
        after = {k: v for k, v in snapshot(d).items() if k != "t.npz"}
        if after != before:
            case.fail("left_behind", f"reduce: changed {diff(before, after)}")
        if name == "calibration copy damaged":
            case.fail("accepted", "reduce: exit 0 with a damaged calibration copy")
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
    case = Case(ref.prefix + "full / read-only disk", "full disk" + (" --dry-run" if dry else " mid-run"))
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
    case = Case(ref.prefix + "full / read-only disk", "read-only disk" + (" --dry-run" if dry else " run"))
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


# ---------------------------------------------------------------------------------------------------- fly
TESTS_RIGS = ROOT / "tests" / "data" / "rigs"
SPHERE_256 = str(TESTS_RIGS / "sphere-256.toml")
GONIO4_320 = str(TESTS_RIGS / "gonio4-320.toml")
#: the fly tests' noisy scene (tests/gonio/acquisition/test_fly.py: NOISY)
FLY_SCENE = """
[scene]
seed = 3
material = "plastic-beckmann"
[sensor]
sensitivity = [3.0e5, 3.5e5, 2.5e5]
[motion]
substep_deg = 0.25
[effects.shot_noise]
[effects.read_noise]
"""
#: a gonio run in this process with hooks the engine does not have (the tests' monkeypatches, here in a
#: subprocess): FAULT_RUNUP_SWEEP=K sends SIGINT in the run-up of the process's K-th sweep (counted from 0: the
#: first wait after the sweep starts); FAULT_SIGINT_IN=NAME:N sends SIGINT on entering the N-th call of
#: gonio.studies.adaptiverun.NAME (fit_table, choose, reduce_run, write_table): Ctrl+C in a fit, a choice, ...
HOOK = r"""
import os, signal, sys
from gonio.cli.main import main
k = os.environ.get("FAULT_RUNUP_SWEEP")
if k is not None:
    from drivers.clock import VirtualClock
    from simulator.stage import SimAxis
    state = {"n": 0, "armed": False}
    started, sleep = SimAxis._do_start_sweep, VirtualClock.sleep
    def start_sweep(self, target, speed):
        started(self, target, speed)
        state["armed"] = state["n"] == int(k)
        state["n"] += 1
    def sleep_then_interrupt(self, seconds):
        if state["armed"]:
            state["armed"] = False
            os.kill(os.getpid(), signal.SIGINT)
        sleep(self, seconds)
    SimAxis._do_start_sweep, VirtualClock.sleep = start_sweep, sleep_then_interrupt
hook = os.environ.get("FAULT_SIGINT_IN")
if hook:
    from gonio.studies import adaptiverun
    name, n = hook.split(":")
    real, calls = getattr(adaptiverun, name), [0]
    def interrupting(*a, **kw):
        calls[0] += 1
        if calls[0] == int(n):
            os.kill(os.getpid(), signal.SIGINT)
        return real(*a, **kw)
    setattr(adaptiverun, name, interrupting)
sys.exit(main(sys.argv[1:]))
"""
HOOKED = [sys.executable, "-P", "-c", HOOK]


def _gonio(*args, timeout=300):
    r = subprocess.run([*PY, *map(str, args)], capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"gonio {' '.join(map(str, args))}: exit {r.returncode}: {r.stderr.strip()[-400:]}")
    return r


def table_of(path: Path) -> str:
    from gonio.physics.table import read_table
    from gonio.studies.adaptiverun import table_digest

    return table_digest(read_table(path))


class FlyRef(Ref):
    """A fly reference on the small sphere rig, made through the CLI: ``gonio plan --fly`` (the fly tests' plan:
    stride 1,30,1, blur 2 deg), cut to 4 of its 7 groups (3 frames × 3 exposures, 4 × 3, 1 × 2, 1 × 1: 24 frames,
    9 sweeps, as the kill test cuts it), a white reference, the uninterrupted run and its reduced table."""

    prefix = "fly: "
    fly = True

    def __init__(self, base: Path):
        self.base = base = base / "fly"
        base.mkdir()
        self.rig_spec = SPHERE_256
        self.scene = base / "noisy.toml"
        self.scene.write_text(FLY_SCENE)
        _gonio("plan", "--rig", SPHERE_256, "--fly", "--stride", "1,30,1", "--max-blur", "2", "--prior",
               "plastic-beckmann", "-o", base / "full-plan.json")
        full = json.loads((base / "full-plan.json").read_text())
        g = full["poses"]
        pick = [g[0], dict(g[1], frames=min(4, g[1]["frames"])),
                next(p for p in g if p["frames"] == 1 and len(p["bracket"]) == 2),
                next(p for p in g if p["frames"] == 1 and len(p["bracket"]) == 1)]
        self.plan = {**full, "poses": pick, "order": list(range(len(pick)))}
        self.plan_path = base / "plan.json"
        write_plan(self.plan, self.plan_path)
        self.white = base / "white.json"
        _gonio("calibrate", "white-reference", "--rig", SPHERE_256, "--scene", self.scene, "-o", self.white)
        self.run = base / "ref"
        _gonio(*self.acquire_cmd(self.run)[len(PY):])
        self.table = base / "ref.npz"
        _gonio("reduce", self.run, "-o", self.table, "--quiet")
        self.table_digest = table_of(self.table)
        self.digest = run_digest(self.run)
        entries = Journal(self.run / "journal.jsonl").read()
        self.positions = {k: (e["positions"], e.get("positions_end")) for k, e in last_frames(entries).items()}
        frames = [e for e in entries if e["type"] == "frame"]
        self.points = {"frame-written": len(frames), "journal-appended": len(frames),
                       "pose-done": sum(e["type"] == "pose_done" for e in entries)}
        self.extras = sorted(k for k in self.digest if k[1] >= len(self.plan["poses"][k[0]]["bracket"]))
        self.planned = sorted(k for k in self.digest if k not in self.extras)
        # the sweeps in the order they run: a sweep per exposure of each group (frames before the k-th sweep)
        self.sweeps_before = []
        n = 0
        for i in self.plan["order"]:
            for _ in self.plan["poses"][i]["bracket"]:
                self.sweeps_before.append(n)
                n += self.plan["poses"][i]["frames"]
        self.frame_bytes = 256 * 256 * 2 + 16384

    def acquire_cmd(self, out, *extra, calibration=True, hooked=False):
        return [*(HOOKED if hooked else PY), "acquire", "--rig", self.rig_spec, "--plan", str(self.plan_path),
                "--out", str(out), "--scene", str(self.scene), "--quiet",
                *(["--calibration", str(self.white)] if calibration and "--resume" not in extra else []), *extra]

    def extra_checks(self, case: Case, out: Path, what: str) -> None:
        """A fly run resumed is the uninterrupted one: every frame's journalled positions (start and end of its
        exposure, on the 1e-6 deg step) and the reduced table's every statistic, bit for bit."""
        try:
            got = {k: (e["positions"], e.get("positions_end"))
                   for k, e in last_frames(Journal(out / "journal.jsonl").read()).items()}
        except Exception as e:  # noqa: BLE001 - verify_run has counted it
            return
        moved = [k for k in self.positions if k in got and got[k] != self.positions[k]]
        if moved:
            case.fail("lost_frames", f"{what}: {len(moved)} frames journalled at other positions, e.g. {moved[0]}: "
                      f"{got[moved[0]]} for {self.positions[moved[0]]}")
        table = out.parent / (out.name + "-table.npz")
        # with the reference's own white reference: the run's copy may be damage a case makes on purpose
        r = run(case, [*PY, "reduce", str(out), "-o", str(table), "--calibration", str(self.white), "--quiet"])
        if r.returncode != 0:
            case.fail("wrong_exit", f"{what}: reduce exit {r.returncode}, expected 0")
        elif table_of(table) != self.table_digest:
            case.fail("lost_frames", f"{what}: the reduced table's statistics differ from the uninterrupted run's")
        table.unlink(missing_ok=True)


def fly_runup_sigint(ref: FlyRef, d: Path, i: int, sweep: int, during_resume: bool) -> Case:
    """SIGINT in a sweep's run-up (the engine waiting for the arm to reach the first frame's start): exit 1, one
    line with --resume, the journal ending "stopped", no frame taken after the interrupt; the resume repeats the
    uninterrupted run."""
    case = Case(ref.prefix + "SIGINT (Ctrl+C)", f"SIGINT #{i} in the run-up of sweep {sweep}"
                + (" during a resume" if during_resume else ""))
    out = d / "run"
    before = ref.sweeps_before[sweep]
    if during_resume:  # killed in the first sweep; the resume's sweeps counted from its own start
        r = run(case, ref.acquire_cmd(out), env={"GONIO_CRASH_AT": "journal-appended:2"})
        if r.returncode != -9:
            case.fail("wrong_exit", f"the first run: exit {r.returncode}, expected -9")
        kept = len(run_digest(out))
        r = run(case, ref.acquire_cmd(out, "--resume", hooked=True), env={"FAULT_RUNUP_SWEEP": str(sweep)})
        before = None  # where the resume's sweeps start depends on what it kept
        case.notes.append(f"(the resume kept {kept} frames)")
    else:
        r = run(case, ref.acquire_cmd(out, hooked=True), env={"FAULT_RUNUP_SWEEP": str(sweep)})
    expect_stopped(case, r, out, "the interrupted run")
    if "run complete" in r.stdout:
        case.fail("lost_frames", "the interrupted run went on to 'run complete'")
    if before is not None:
        try:
            n = sum(e["type"] == "frame" for e in Journal(out / "journal.jsonl").read())
        except Exception:  # noqa: BLE001 - expect_stopped counted it
            n = None
        if n is not None and n != before:
            case.fail("lost_frames", f"{n} frames journalled, expected the {before} before the interrupted sweep "
                      "(a frame taken after Ctrl+C)")
    resume_to_end(case, ref, out)
    return case


# ---------------------------------------------------------------------------------------------------- adaptive
#: tests/helpers.py's NOISY_SCENE for gold-ggx, seed 1 (the adaptive resume tests' scene)
AD_SCENE = """
[scene]
seed = 1
material = "gold-ggx"
[sensor]
sensitivity = [3.0e5, 3.5e5, 2.5e5]
electrons_per_dn = 2.0
[effects.shot_noise]
[effects.read_noise]
sigma_e = 3.0
"""
#: the adaptive resume tests' settings: the pilot (21 poses, 40 frames) and one round of 2 poses in the 5 s its
#: 43 s budget leaves (tests/gonio/studies/test_adaptive_resume.py)
AD_SETTINGS = ("--target-error", "0.08", "--budget", "43", "--model", "ggx-conductor")
#: the keys of a journal event that a resumed acquisition must repeat (the resume tests' _assert_same_choices)
AD_KEYS = ("poses", "estimate_s", "budget_s", "predicted_after", "chosen", "counted_s", "table_digest", "family", "x",
           "predicted", "material_sha256")


def _ad_events(out: Path) -> list:
    return [json.loads(x) for x in (out / "journal.jsonl").read_text().splitlines() if x.strip()]


class AdRef:
    """An uninterrupted adaptive acquisition through the CLI (gonio4-320, gold-ggx): its journal's decisions,
    every round's plan, material, table and frames, the final table and material."""

    prefix = "adaptive: "

    def __init__(self, base: Path):
        self.base = base = base / "adaptive"
        base.mkdir()
        self.scene = base / "scene.toml"
        self.scene.write_text(AD_SCENE)
        self.out = base / "ref"
        _gonio(*self.start_cmd(self.out)[len(PY):], timeout=600)
        self.events = _ad_events(self.out)
        self.rounds = sum(e["event"] == "planned" for e in self.events)
        frames = sum(e.get("frames", 0) for e in self.events if e["event"] == "measured")
        poses = sum(e.get("poses", 0) for e in self.events if e["event"] == "planned")
        self.points = {"frame-written": frames, "journal-appended": frames, "pose-done": poses}
        self.pilot_poses = next(e["poses"] for e in self.events if e["event"] == "planned")
        self.table = table_of(self.out / "table.npz")
        self.files = {str(p.relative_to(self.out)): p.read_bytes() for p in self.out.rglob("*.toml")}
        self.files["calibration.json"] = (self.out / "calibration.json").read_bytes()
        self.round_tables = {k: table_of(self.out / f"round-{k:02d}" / "table.npz") for k in range(self.rounds)}
        self.round_frames = {k: run_digest(self.out / f"round-{k:02d}" / "run") for k in range(self.rounds)}
        self.size = sum(p.stat().st_size for p in self.out.rglob("*") if p.is_file())

    def start_cmd(self, out, *extra, hooked=False):
        return [*(HOOKED if hooked else PY), "acquire", "--adaptive", "--rig", GONIO4_320, "--out", str(out),
                "--scene", str(self.scene), "--quiet", *AD_SETTINGS, *extra]

    def resume_cmd(self, out, hooked=False):
        return [*(HOOKED if hooked else PY), "acquire", "--adaptive", "--rig", GONIO4_320, "--out", str(out),
                "--quiet", "--resume"]


def ad_verify(case: Case, ref: AdRef, out: Path, what="the resumed acquisition", kind="lost_frames",
              exact: bool = False) -> bool:
    """The acquisition makes the uninterrupted one's choices and results: every planned/measured/fitted event's
    decision keys, one stop for the same reason, every round's plan (poses, order), material, table statistics and
    frames (their raw data, each file its journalled checksum), the final table and material, the calibration;
    no temporaries. Returns whether it is."""
    n0 = sum(case.fails.values())
    try:
        ev = _ad_events(out)
    except Exception as e:  # noqa: BLE001
        case.fail(kind, f"{what}: journal.jsonl does not read ({type(e).__name__}: {e})")
        return False
    for k in ("planned", "measured", "fitted"):
        a, b = [e for e in ref.events if e["event"] == k], [e for e in ev if e["event"] == k]
        if len(a) != len(b):
            case.fail(kind, f"{what}: {len(b)} '{k}' events, the uninterrupted one has {len(a)}")
            continue
        for x, y in zip(a, b):
            bad = [key for key in AD_KEYS if x.get(key) != y.get(key)]
            if bad:
                case.fail(kind, f"{what}: round {x.get('round')}'s '{k}' differs in {bad}")
    sa, sb = [e["why"] for e in ref.events if e["event"] == "stopped"], [e.get("why") for e in ev
                                                                          if e["event"] == "stopped"]
    if sa != sb:
        case.fail(kind, f"{what}: stopped {sb}, the uninterrupted one {sa}")
    for k in range(ref.rounds):
        rd = out / f"round-{k:02d}"
        try:
            pa = json.loads((ref.out / f"round-{k:02d}" / "plan.json").read_text())
            pb = json.loads((rd / "plan.json").read_text())
            if (pa["poses"], pa["order"]) != (pb["poses"], pb["order"]):
                case.fail(kind, f"{what}: round {k}'s plan differs")
            if table_of(rd / "table.npz") != ref.round_tables[k]:
                case.fail(kind, f"{what}: round {k}'s table differs")
            digest = run_digest(rd / "run")
            if digest != ref.round_frames[k]:
                case.fail(kind, f"{what}: round {k}'s frames differ ({len(ref.round_frames[k].keys() - digest.keys())}"
                          f" missing, {sum(digest.get(x) != v for x, v in ref.round_frames[k].items())} differ)")
            for e in last_frames(Journal(rd / "run" / "journal.jsonl").read()).values():
                p = rd / "run" / e["file"]
                if not p.is_file() or hashlib.sha256(p.read_bytes()).hexdigest() != e["sha256"]:
                    case.fail(kind, f"{what}: round {k}'s {e['file']} missing or not its checksum")
        except Exception as e:  # noqa: BLE001 - a file missing or unreadable is the failure
            case.fail(kind, f"{what}: round {k}: {type(e).__name__}: {str(e)[:200]}")
    for name, data in ref.files.items():
        p = out / name
        if name == "calibration.json" and not exact:  # measured again (a kill before the first round): its date
            try:  # and frames' metadata differ, its K must not
                ka, kb = (json.loads(x) for x in (data, p.read_bytes()))
                same = (ka["k_rgb"], ka.get("k_stderr")) == (kb["k_rgb"], kb.get("k_stderr"))
            except Exception:  # noqa: BLE001
                same = False
            if not same:
                case.fail(kind, f"{what}: calibration.json's K missing or not the uninterrupted one's")
        elif not p.is_file() or p.read_bytes() != data:
            case.fail(kind, f"{what}: {name} missing or not the uninterrupted one's")
    try:
        if table_of(out / "table.npz") != ref.table:
            case.fail(kind, f"{what}: table.npz's statistics differ")
    except Exception as e:  # noqa: BLE001
        case.fail(kind, f"{what}: table.npz: {type(e).__name__}: {str(e)[:200]}")
    temps = [str(p.relative_to(out)) for p in out.rglob("*") if p.name != ".lock"
             and (p.name.startswith(".") or p.name.endswith(".tmp") or p.name.endswith(".partial"))]
    if temps:
        case.fail("left_behind", f"{what}: temporaries left: {temps[:4]}")
    return sum(case.fails.values()) == n0


def ad_resume_to_end(case: Case, ref: AdRef, out: Path, what="resume") -> None:
    r = run(case, ref.resume_cmd(out), timeout=400)
    if r.returncode != 0:
        case.fail("wrong_exit", f"{what}: exit {r.returncode}, expected 0")
        return
    ad_verify(case, ref, out)


def ad_kill_trial(ref: AdRef, d: Path, i: int, first: tuple, second: tuple | None) -> Case:
    """kill -9 at a crash point counted over the process (so anywhere in any round), a third of them killed
    again in the resume, then --resume to the end: the uninterrupted acquisition's choices and results."""
    case = Case(ref.prefix + "kill -9 (+ resume)", f"kill #{i} {first[0]}:{first[1]}"
                + (f", resume {second[0]}:{second[1]}" if second else ""))
    out = d / "ad"
    r = run(case, ref.start_cmd(out), env={"GONIO_CRASH_AT": f"{first[0]}:{first[1]}"}, timeout=400)
    if r.returncode != -9:
        case.fail("wrong_exit", f"the first run: exit {r.returncode}, expected -9 (killed)")
    if second:
        r = run(case, ref.resume_cmd(out), env={"GONIO_CRASH_AT": f"{second[0]}:{second[1]}"}, timeout=400)
        if r.returncode == 0:
            case.notes.append("(the resume finished before its crash point)")
        elif r.returncode != -9:
            case.fail("wrong_exit", f"the killed resume: exit {r.returncode}, expected -9")
    ad_resume_to_end(case, ref, out)
    return case


def ad_sigint_trial(ref: AdRef, d: Path, i: int, how: str, during_resume: bool = False) -> Case:
    """Ctrl+C at a point (``POINT:N``: the engine's hook with :INT; ``in NAME:N``: on entering the N-th call of
    adaptiverun.NAME — a fit, a choice, a reduction, a table written): exit 1, one line with the resume command
    (naming the acquisition's folder); then --resume to the uninterrupted acquisition."""
    case = Case(ref.prefix + "SIGINT (Ctrl+C)", f"SIGINT #{i} {how}" + (" during a resume" if during_resume else ""))
    out = d / "ad"
    hooked = how.startswith("in ")
    env = {"FAULT_SIGINT_IN": how[3:]} if hooked else {"GONIO_CRASH_AT": f"{how}:INT"}
    if during_resume:
        r = run(case, ref.start_cmd(out), env={"GONIO_CRASH_AT": "frame-written:5"}, timeout=400)
        if r.returncode != -9:
            case.fail("wrong_exit", f"the first run: exit {r.returncode}, expected -9")
        r = run(case, ref.resume_cmd(out, hooked=hooked), env=env, timeout=400)
    else:
        r = run(case, ref.start_cmd(out, hooked=hooked), env=env, timeout=400)
    if r.returncode != 1:
        case.fail("wrong_exit", f"the interrupted acquisition: exit {r.returncode}, expected 1")
    one_line(case, r, "the interrupted acquisition", "--resume")
    if r.returncode == 1 and str(out) not in r.stderr:
        case.fail("bad_message", "the resume command does not name the acquisition's folder")
    ad_resume_to_end(case, ref, out)
    return case


def _ad_swap(a: Path, b: Path) -> None:
    da, db = a.read_bytes(), b.read_bytes()
    a.write_bytes(db)
    b.write_bytes(da)


def _ad_edit_json(name, change):
    def edit(out):
        doc = json.loads((out / name).read_text())
        change(doc)
        (out / name).write_text(json.dumps(doc))
    return edit


def _ad_temporaries(out):
    (out / ".table.npz.x1y2z3.tmp").write_bytes(b"half")
    (out / "round-01" / ".plan.json.abcdefgh.tmp").write_bytes(b"half")
    (out / "round-00" / "run" / "frames" / ".p00001_e00.abcd1234.dng").write_bytes(b"half")
    (out / ".calibration.json.partial").mkdir()


def _ad_journal_edit(change):
    def edit(out):
        lines = (out / "journal.jsonl").read_text().splitlines()
        (out / "journal.jsonl").write_text("\n".join(change(lines)) + "\n")
    return edit


def _ad_scene_reseeded(out):
    p = out / "round-01" / "scene.toml"
    p.write_text(re.sub(r"seed = \d+", "seed = 99", p.read_text()))


def ad_damages(ref: AdRef) -> dict:
    """name → (damage(out), a word the refusal must name). Each resume must repair to the uninterrupted
    acquisition or refuse, naming the damage, with nothing written."""
    r0, r1 = "round-00", f"round-{ref.rounds - 1:02d}"
    frame0 = sorted(ref.round_frames[0])[len(ref.round_frames[0]) // 2]
    fname = lambda k: f"p{k[0]:05d}_e{k[1]:02d}.dng"  # noqa: E731
    f1 = fname(sorted(ref.round_frames[ref.rounds - 1])[0])
    return {
        "table.npz garbage": (lambda o: (o / "table.npz").write_bytes(b"garbage"), "table.npz"),
        "table.npz deleted": (lambda o: (o / "table.npz").unlink(), "table.npz"),
        "material.toml deleted": (lambda o: (o / "material.toml").unlink(), "material.toml"),
        f"{r1}/ deleted": (lambda o: shutil.rmtree(o / r1), r1),
        "a pilot frame flipped": (lambda o: _flip(o / r0 / "run" / "frames" / fname(frame0)), fname(frame0)),
        "a pilot frame truncated": (lambda o: _truncate(o / r0 / "run" / "frames" / fname(frame0)), fname(frame0)),
        f"a {r1} frame deleted": (lambda o: (o / r1 / "run" / "frames" / f1).unlink(), f1),
        "pilot frames/ deleted": (lambda o: shutil.rmtree(o / r0 / "run" / "frames"), "frames"),
        "round tables swapped": (lambda o: _ad_swap(o / r0 / "table.npz", o / r1 / "table.npz"), "table.npz"),
        f"{r1}/table.npz deleted": (lambda o: (o / r1 / "table.npz").unlink(), "table.npz"),
        "round plans swapped": (lambda o: _ad_swap(o / r0 / "plan.json", o / r1 / "plan.json"), "plan.json"),
        "round plans and their runs' copies swapped": (
            lambda o: (_ad_swap(o / r0 / "plan.json", o / r1 / "plan.json"),
                       _ad_swap(o / r0 / "run" / "plan.json", o / r1 / "run" / "plan.json")), "plan.json"),
        "round materials swapped": (lambda o: _ad_swap(o / r0 / "material.toml", o / r1 / "material.toml"),
                                    "material.toml"),
        f"{r1}/scene.toml reseeded": (_ad_scene_reseeded, "scene.toml"),
        "calibration.json's K changed": (_ad_edit_json("calibration.json", lambda c: c.__setitem__(
            "k_rgb", [x * 1.1 for x in c["k_rgb"]])), "calibration.json"),
        "calibration.json deleted": (lambda o: (o / "calibration.json").unlink(), "calibration.json"),
        "temporaries left": (_ad_temporaries, ""),
        "stale .lock of a dead pid": (_stale_lock, ""),
        "journal.jsonl deleted": (lambda o: (o / "journal.jsonl").unlink(), "journal.jsonl"),
        "journal.jsonl torn last line": (lambda o: (o / "journal.jsonl").write_bytes(
            (o / "journal.jsonl").read_bytes() + b'{"event": "pla'), "journal.jsonl"),
        "journal.jsonl garbage line in the middle": (_ad_journal_edit(
            lambda ls: ls[:2] + ["\x00garbage{"] + ls[2:]), "journal.jsonl"),
        "journal.jsonl's last line dropped": (_ad_journal_edit(lambda ls: ls[:-1]), "journal.jsonl"),
        "a round's run journal deleted": (lambda o: (o / r0 / "run" / "journal.jsonl").unlink(), "journal.jsonl"),
        "adaptive.json deleted": (lambda o: (o / "adaptive.json").unlink(), "adaptive.json"),
        "adaptive.json options.budget_s a string": (_ad_edit_json("adaptive.json", lambda a: a["options"].__setitem__(
            "budget_s", "x")), "options.budget_s"),
        "adaptive.json options.target_error negative": (_ad_edit_json(
            "adaptive.json", lambda a: a["options"].__setitem__("target_error", -1)), "options.target_error"),
        "adaptive.json options.target_error changed": (_ad_edit_json(
            "adaptive.json", lambda a: a["options"].__setitem__("target_error", 0.5)), "adaptive.json"),
        "adaptive.json options.model unknown": (_ad_edit_json(
            "adaptive.json", lambda a: a["options"].__setitem__("model", "phong")), "options.model"),
        "adaptive.json options.growth NaN": (lambda o: (o / "adaptive.json").write_text(
            (o / "adaptive.json").read_text().replace('"growth": 2.0', '"growth": NaN')), "options.growth"),
        "adaptive.json rig sha256 changed": (_ad_edit_json(
            "adaptive.json", lambda a: a["rig"].__setitem__("sha256", "0" * 64)), "rig"),
    }


def ad_damage_resume(ref: AdRef, d: Path, name: str, spec) -> Case:
    """A finished acquisition damaged, then --resume: repaired to the uninterrupted acquisition (a second
    resume then writes nothing), or refused in one line naming the damage, with nothing written."""
    damage, word = spec
    case = Case(ref.prefix + "damage → --resume", name)
    out = d / "ad"
    shutil.copytree(ref.out, out, symlinks=True)
    pristine = snapshot(d, locks=True)
    damage(out)
    before = snapshot(d)
    if snapshot(d, locks=True) == pristine:  # a stale lock's damage is its content: the acquisition leaves its .lock
        raise RuntimeError(f"the damage {name!r} changed nothing (the campaign's mistake)")
    r = run(case, ref.resume_cmd(out), timeout=400)
    if r.returncode == 0:
        case.notes.append("(repaired)" if "repaired" in r.stdout or "removed" in r.stdout else
                          "(exit 0, nothing said repaired)")
        if not ad_verify(case, ref, out, "the resumed acquisition", kind="accepted", exact=True):
            return case
        again = snapshot(d)
        r2 = run(case, ref.resume_cmd(out))
        if r2.returncode != 0 or snapshot(d) != again:
            case.fail("not_repaired", f"a second resume: exit {r2.returncode}, changed {diff(again, snapshot(d))}")
    elif r.returncode == 2:
        case.notes.append("(refused)")
        expect_bad_input(case, r, d, before, "resume")
        if word and word not in r.stderr:
            case.fail("bad_message", f"the refusal does not name {word!r}")
    else:
        case.fail("wrong_exit", f"resume: exit {r.returncode}, expected 0 (repaired) or 2 (refused)")
    return case


def ad_full_disk(ref: AdRef, d: Path, fraction: float, why_not) -> Case:
    """An adaptive acquisition on a real full disk (tmpfs of a fraction of the finished one's size, private mount
    namespace): exit 1, one line with "No space left" and the resume command; copied out, --resume gives the
    uninterrupted acquisition."""
    case = Case(ref.prefix + "full / read-only disk", f"full disk at {fraction:.0%} of the acquisition's size")
    if why_not:
        case.skipped = f"unshare/mount not permitted: {why_not}"
        return case
    mnt, copy = d / "mnt", d / "copy"
    r = _ns(case, mnt, f"size={int(ref.size * fraction) // 1024}k", ref.start_cmd(mnt / "ad"),
            after=f"cp -a '{mnt}/ad' '{copy}';")
    if r.returncode == 97:
        case.skipped = "tmpfs mount failed"
        return case
    if r.returncode != 1:
        case.fail("wrong_exit", f"the acquisition on a full disk: exit {r.returncode}, expected 1")
    one_line(case, r, "the acquisition on a full disk", "--resume")
    if "No space left" not in r.stderr:
        case.fail("bad_message", "no 'No space left on device' in the message")
    if not copy.is_dir():
        case.fail("lost_frames", "nothing to resume (no folder)")
        return case
    ad_resume_to_end(case, ref, copy)
    return case


# ---------------------------------------------------------------------------------------------------- bad input
MATERIAL = str(ROOT / "gonio" / "data" / "materials" / "gold-ggx.toml")
EXPORT_FORMATS = {"merl": ".binary", "npz": ".npz", "csv": ".csv", "mitsuba": ".xml", "mitsuba-dict": ".json",
                  "pbrt": ".pbrt", "rgl-bsdf": ".bsdf"}


class Inputs:
    """Files the bad-input cases read (never write): the fly reference's table, run and white reference, a
    gonio4-320 white reference, a bundled material's file, a plan."""

    def __init__(self, base: Path, fly: FlyRef):
        self.fly = fly
        self.table, self.run, self.sphere_cal, self.plan = fly.table, fly.run, fly.white, fly.plan_path
        self.cal4 = base / "inputs" / "white4.json"
        self.cal4.parent.mkdir()
        _gonio("calibrate", "white-reference", "--rig", GONIO4_320, "-o", self.cal4)


def _bad_input_groups(inp: Inputs) -> dict:
    """command group → [(name, argv after 'gonio' (D: the case folder), options)]. Options: ro (run with D/ro a
    read-only tmpfs, in a private mount namespace), usage (argparse's own refusal — usage lines, then
    'gonio CMD: error:' — accepted), exits (statuses accepted besides 2, with one line), timeout."""
    T, M, RUN, CAL4, CALS, PLAN = inp.table, MATERIAL, inp.run, inp.cal4, inp.sphere_cal, inp.plan
    R4, RS = GONIO4_320, SPHERE_256
    g = {}
    fitb = ["fit", "D/t.npz", "--model", "ggx-conductor"]
    g["fit"] = [
        ("TABLE missing", ["fit", "D/no.npz", "--model", "ggx-conductor", "-o", "D/f.toml"], {}),
        ("TABLE a folder", ["fit", "D/adir", "--model", "ggx-conductor", "-o", "D/f.toml"], {}),
        ("-o in a missing folder", [*fitb, "-o", "D/no/f.toml"], {}),
        ("-o in a read-only folder", [*fitb, "-o", "D/ro/f.toml"], {"ro": True}),
        ("-o a folder", [*fitb, "-o", "D/adir"], {}),
        ("-o the input table", [*fitb, "-o", "D/t.npz"], {}),
        ("--out a file", [*fitb, "--out", "D/afile"], {}),
        ("--out in a read-only folder", [*fitb, "--out", "D/ro/pics"], {"ro": True}),
        ("--cutoff-deg nan", [*fitb, "--cutoff-deg", "nan", "-o", "D/f.toml"], {}),
        ("--cutoff-deg inf", [*fitb, "--cutoff-deg", "inf", "-o", "D/f.toml"], {}),
        ("--cutoff-deg -5", [*fitb, "--cutoff-deg", "-5", "-o", "D/f.toml"], {}),
        ("--bound alpha=nan:1", [*fitb, "--bound", "alpha=nan:1", "-o", "D/f.toml"], {}),
        ("--bound alpha=0.5:0.1 (empty)", [*fitb, "--bound", "alpha=0.5:0.1", "-o", "D/f.toml"], {}),
        ("--bound alpha=-inf:inf", [*fitb, "--bound", "alpha=-inf:inf", "-o", "D/f.toml"], {}),
        ("--bound unknown=0:1", [*fitb, "--bound", "nope=0:1", "-o", "D/f.toml"], {}),
        ("--model phong", ["fit", "D/t.npz", "--model", "phong", "-o", "D/f.toml"], {}),
        ("--rig without --run", [*fitb, "--rig", R4, "-o", "D/f.toml"], {}),
        ("--calibration without --run", [*fitb, "--calibration", str(CALS), "-o", "D/f.toml"], {}),
        ("--run a non-run", [*fitb, "--run", "D/nonempty", "-o", "D/f.toml"], {}),
        ("--truth missing", [*fitb, "--out", "D/pics", "--truth", "D/no.toml"], {}),
        ("TABLE a garbage .npz", ["fit", "D/garbage.npz", "--model", "ggx-conductor", "-o", "D/f.toml"], {}),
    ]
    ex = []
    for fmt, ext in EXPORT_FORMATS.items():
        src = M if fmt in ("mitsuba", "mitsuba-dict", "pbrt") else "D/t.npz"
        fill = ["--fill", "nearest"] if fmt == "rgl-bsdf" else []
        base = ["export", src, "--format", fmt, *fill]
        ex += [(f"{fmt}: -o in a missing folder", [*base, "-o", f"D/no/x{ext}"], {}),
               (f"{fmt}: -o in a read-only folder", [*base, "-o", f"D/ro/x{ext}"], {"ro": True}),
               (f"{fmt}: -o a folder", [*base, "-o", "D/adir"], {}),
               (f"{fmt}: INPUT missing", ["export", "D/no" + (".toml" if src == M else ".npz"), "--format", fmt,
                                          *fill, "-o", f"D/x{ext}"], {}),
               (f"{fmt}: INPUT a folder", ["export", "D/adir", "--format", fmt, *fill, "-o", f"D/x{ext}"], {})]
    ex += [
        ("merl --grid 4,8 (does not apply)", ["export", "D/t.npz", "--format", "merl", "--grid", "4,8", "-o",
                                              "D/x.binary"], {}),
        ("npz --rgb (does not apply)", ["export", "D/t.npz", "--format", "npz", "--rgb", "-o", "D/x.npz"], {}),
        ("csv --grid 4,8 (does not apply)", ["export", "D/t.npz", "--format", "csv", "--grid", "4,8", "-o",
                                             "D/x.csv"], {}),
        ("pbrt --rgb (does not apply)", ["export", M, "--format", "pbrt", "--rgb", "-o", "D/x.pbrt"], {}),
        ("mitsuba --fill nearest (does not apply)", ["export", M, "--format", "mitsuba", "--fill", "nearest", "-o",
                                                     "D/x.xml"], {}),
        ("mitsuba-dict --grid 4,8 (does not apply)", ["export", M, "--format", "mitsuba-dict", "--grid", "4,8", "-o",
                                                      "D/x.json"], {}),
        ("rgl-bsdf --grid 0,8", ["export", "D/t.npz", "--format", "rgl-bsdf", "--fill", "nearest", "--grid", "0,8",
                                 "-o", "D/x.bsdf"], {"usage": True}),
        ("rgl-bsdf --grid nan,8", ["export", "D/t.npz", "--format", "rgl-bsdf", "--fill", "nearest", "--grid",
                                   "nan,8", "-o", "D/x.bsdf"], {"usage": True}),
        ("rgl-bsdf a table with holes, no --fill", ["export", "D/t.npz", "--format", "rgl-bsdf", "-o", "D/x.bsdf"], {}),
        ("mitsuba of a table", ["export", "D/t.npz", "--format", "mitsuba", "-o", "D/x.xml"], {}),
        ("pbrt of a table", ["export", "D/t.npz", "--format", "pbrt", "-o", "D/x.pbrt"], {}),
        ("merl of a material", ["export", M, "--format", "merl", "-o", "D/x.binary"], {}),
        ("npz -o the input itself", ["export", "D/t.npz", "--format", "npz", "-o", "D/t.npz"], {}),
        ("-o an unknown extension", ["export", "D/t.npz", "-o", "D/x.xyz"], {}),
        ("INPUT a garbage .npz", ["export", "D/garbage.npz", "--format", "csv", "-o", "D/x.csv"], {}),
        ("INPUT a material with a NaN", ["export", "D/nan.toml", "--format", "mitsuba", "-o", "D/x.xml"], {}),
    ]
    g["export"] = ex
    rb = ["render", M, "--renderer", "preview", "--size", "32"]
    g["render"] = [
        ("-o in a missing folder", [*rb, "-o", "D/no/x.png"], {}),
        ("-o in a read-only folder", [*rb, "-o", "D/ro/x.png"], {"ro": True}),
        ("-o a folder", [*rb, "-o", "D/adir"], {}),
        ("-o not a .png", [*rb, "-o", "D/x.jpg"], {}),
        ("--size 0", ["render", M, "--renderer", "preview", "--size", "0", "-o", "D/x.png"], {}),
        ("--size -5", ["render", M, "--renderer", "preview", "--size", "-5", "-o", "D/x.png"], {}),
        ("--size 10^6", ["render", M, "--renderer", "preview", "--size", "1000000", "-o", "D/x.png"], {}),
        ("--spp 0", ["render", M, "--renderer", "mitsuba", "--size", "32", "--spp", "0", "-o", "D/x.png"], {}),
        ("--spp -1", ["render", M, "--renderer", "mitsuba", "--size", "32", "--spp", "-1", "-o", "D/x.png"], {}),
        ("--scale nan", [*rb, "--scale", "nan", "-o", "D/x.png"], {}),
        ("--scale inf", [*rb, "--scale", "inf", "-o", "D/x.png"], {}),
        ("--scale -1", [*rb, "--scale", "-1", "-o", "D/x.png"], {}),
        ("INPUT missing", ["render", "D/no.toml", "--renderer", "preview", "-o", "D/x.png"], {}),
        ("INPUT a folder", ["render", "D/adir", "--renderer", "preview", "-o", "D/x.png"], {}),
        ("INPUT a garbage .npz", ["render", "D/garbage.npz", "--renderer", "preview", "-o", "D/x.png"], {}),
        ("--sampled with a table", ["render", "D/t.npz", "--renderer", "mitsuba", "--sampled", "--fill", "nearest",
                                    "--size", "32", "-o", "D/x.png"], {}),
        ("--sampled with --renderer preview", [*rb, "--sampled", "-o", "D/x.png"], {}),
        ("--fill with a material", [*rb, "--fill", "nearest", "-o", "D/x.png"], {}),
        ("--spp with --renderer preview", [*rb, "--spp", "8", "-o", "D/x.png"], {}),
    ]
    pf = ["plan", "--rig", RS, "--fly", "--stride", "1,30,1"]
    g["plan --fly"] = [
        ("--max-blur nan", [*pf, "--max-blur", "nan", "-o", "D/p.json"], {}),
        ("--max-blur inf", [*pf, "--max-blur", "inf", "-o", "D/p.json"], {}),
        ("--max-blur -1", [*pf, "--max-blur", "-1", "-o", "D/p.json"], {}),
        ("--max-blur 0", [*pf, "--max-blur", "0", "-o", "D/p.json"], {}),
        ("--max-blur without --fly", ["plan", "--rig", RS, "--max-blur", "1", "-o", "D/p.json"], {}),
        ("--fly-range full without --fly", ["plan", "--rig", RS, "--fly-range", "full", "-o", "D/p.json"], {}),
        ("-o in a missing folder", [*pf, "-o", "D/no/p.json"], {}),
        ("-o in a read-only folder", [*pf, "-o", "D/ro/p.json"], {"ro": True}),
        ("-o a folder", [*pf, "-o", "D/adir"], {}),
        ("--snr nan", [*pf, "--snr", "nan", "-o", "D/p.json"], {}),
        ("--snr -1", [*pf, "--snr", "-1", "-o", "D/p.json"], {}),
        ("--snr inf", [*pf, "--snr", "inf", "-o", "D/p.json"], {}),
        ("--prior missing", [*pf, "--prior", "D/no.toml", "-o", "D/p.json"], {}),
        ("--prior a folder", [*pf, "--prior", "D/adir", "-o", "D/p.json"], {}),
        ("--prior with a NaN", [*pf, "--prior", "D/nan.toml", "-o", "D/p.json"], {}),
        ("--rig a folder", ["plan", "--rig", "D/adir", "--fly", "-o", "D/p.json"], {}),
        ("--fly --samples 0", ["plan", "--rig", RS, "--fly", "--scheme", "uniform", "--samples", "0", "-o",
                               "D/p.json"], {}),
        ("--show a folder", ["plan", "--show", "D/adir"], {}),
        ("--show with --fly", ["plan", "--show", str(PLAN), "--fly"], {}),
    ]
    ab = ["acquire", "--adaptive", "--rig", R4, "--quiet"]
    te = ["--target-error", "0.08"]
    g["acquire --adaptive"] = [
        ("--target-error nan", [*ab, "--out", "D/ad", "--target-error", "nan"], {}),
        ("--target-error inf", [*ab, "--out", "D/ad", "--target-error", "inf"], {}),
        ("--target-error -1", [*ab, "--out", "D/ad", "--target-error", "-1"], {}),
        ("--budget nan", [*ab, "--out", "D/ad", *te, "--budget", "nan"], {}),
        ("--budget inf", [*ab, "--out", "D/ad", *te, "--budget", "inf"], {}),
        ("--budget -5", [*ab, "--out", "D/ad", *te, "--budget", "-5"], {}),
        ("--min-gain nan", [*ab, "--out", "D/ad", *te, "--min-gain", "nan"], {}),
        ("--min-gain -0.1", [*ab, "--out", "D/ad", *te, "--min-gain", "-0.1"], {}),
        ("--out a file", [*ab, "--out", "D/afile", *te], {}),
        ("--out a non-empty folder", [*ab, "--out", "D/nonempty", *te], {}),
        ("--out in a read-only folder", [*ab, "--out", "D/ro/ad", *te], {"ro": True}),
        ("--calibration a folder", [*ab, "--out", "D/ad", *te, "--calibration", "D/adir"], {}),
        ("--calibration a plan (not a calibration)", [*ab, "--out", "D/ad", *te, "--calibration", str(PLAN)], {}),
        ("--calibration of another rig", [*ab, "--out", "D/ad", *te, "--calibration", str(CALS)], {}),
        ("--scene a folder", [*ab, "--out", "D/ad", *te, "--scene", "D/adir"], {}),
        ("--scene missing", [*ab, "--out", "D/ad", *te, "--scene", "D/no.toml"], {}),
        ("--model phong", [*ab, "--out", "D/ad", *te, "--model", "phong"], {}),
        ("--dry-run (does not apply)", [*ab, "--out", "D/ad", *te, "--dry-run"], {}),
        ("--repair-journal without --resume", [*ab, "--out", "D/ad", *te, "--repair-journal"], {}),
        ("--min-gain without --adaptive", ["acquire", "--rig", R4, "--plan", str(PLAN), "--out", "D/r",
                                           "--min-gain", "0.1"], {}),
        ("--resume of a non-acquisition", [*ab, "--out", "D/nonempty", "--resume"], {}),
    ]
    rd = ["reduce", str(RUN), "--dask", "--quiet"]
    g["reduce --dask"] = [
        ("--scheduler without --dask", ["reduce", str(RUN), "--scheduler", "tcp://127.0.0.1:8786", "-o", "D/t2.npz",
                                        "--quiet"], {}),
        ("--chunk-poses 0", [*rd, "--chunk-poses", "0", "-o", "D/t2.npz"], {}),
        ("--chunk-poses -1", [*rd, "--chunk-poses", "-1", "-o", "D/t2.npz"], {}),
        ("-o in a missing folder", [*rd, "-o", "D/no/t2.npz"], {}),
        ("-o in a read-only folder", [*rd, "-o", "D/ro/t2.npz"], {"ro": True}),
        ("-o a folder", [*rd, "-o", "D/adir"], {}),
        ("a non-run", ["reduce", "D/nonempty", "--dask", "--quiet", "-o", "D/t2.npz"], {}),
        ("the same run twice", ["reduce", str(RUN), str(RUN), "--dask", "--quiet", "-o", "D/lib"], {}),
        ("--rig of another rig", [*rd, "--rig", R4, "-o", "D/t2.npz"], {}),
        ("--calibration a folder", [*rd, "--calibration", "D/adir", "-o", "D/t2.npz"], {}),
        ("--calibration of another rig", [*rd, "--calibration", str(CAL4), "-o", "D/t2.npz"], {}),
        ("--scheduler not an address", [*rd, "--scheduler", "not-an-address", "-o", "D/t2.npz"], {}),
        ("--scheduler nobody listens (loopback)", [*rd, "--scheduler", "tcp://127.0.0.1:9", "-o", "D/t2.npz"],
         {"exits": (1,), "timeout": 120}),
    ]
    tb = ["tradeoff", "--rig", "sim:sphere", "--quick", "--quiet"]
    g["tradeoff"] = [
        ("--out a file", [*tb, "--material", "gold-ggx", "--out", "D/afile"], {}),
        ("--out a non-empty folder", [*tb, "--material", "gold-ggx", "--out", "D/nonempty"], {}),
        ("--out in a read-only folder", [*tb, "--material", "gold-ggx", "--out", "D/ro/t"], {"ro": True}),
        ("--material missing", [*tb, "--material", "D/no.toml", "--out", "D/t"], {}),
        ("--material a folder", [*tb, "--material", "D/adir", "--out", "D/t"], {}),
        ("--material with a NaN", [*tb, "--material", "D/nan.toml", "--out", "D/t"], {}),
        ("--material unknown name", [*tb, "--material", "unobtainium", "--out", "D/t"], {}),
    ]
    cw = ["calibrate", "white-reference", "--rig", R4]
    cr = ["calibrate", "radiometric", "--rig", R4]
    cc = ["calibrate", "camera", "--rig", R4]
    cp = ["calibrate", "pose", "--rig", R4]
    cl = ["calibrate", "light", "--rig", R4]
    g["calibrate"] = [
        ("white-reference --albedo nan", [*cw, "--albedo", "nan", "-o", "D/c.json"], {}),
        ("white-reference --albedo inf", [*cw, "--albedo", "inf", "-o", "D/c.json"], {}),
        ("white-reference --albedo 0", [*cw, "--albedo", "0", "-o", "D/c.json"], {}),
        ("white-reference --albedo -1", [*cw, "--albedo", "-1", "-o", "D/c.json"], {}),
        ("white-reference --albedo 1.5", [*cw, "--albedo", "1.5", "-o", "D/c.json"], {}),
        ("white-reference -o in a missing folder", [*cw, "-o", "D/no/c.json"], {}),
        ("white-reference -o in a read-only folder", [*cw, "-o", "D/ro/c.json"], {"ro": True}),
        ("white-reference -o a folder", [*cw, "-o", "D/adir"], {}),
        ("white-reference --scene a folder", [*cw, "--scene", "D/adir", "-o", "D/c.json"], {}),
        ("white-reference -o a calibration's .frames folder name", [*cw, "-o", "D/adir.frames"], {}),
        ("radiometric --exposure nan", [*cr, "--exposure", "nan", "-o", "D/c.json"], {}),
        ("radiometric --exposure -1", [*cr, "--exposure", "-1", "-o", "D/c.json"], {}),
        ("radiometric --gain 0", [*cr, "--gain", "0", "-o", "D/c.json"], {}),
        ("radiometric --gain nan", [*cr, "--gain", "nan", "-o", "D/c.json"], {}),
        ("radiometric --warmup-timeout -1", [*cr, "--warmup-timeout", "-1", "-o", "D/c.json"], {}),
        ("radiometric --warmup-timeout inf", [*cr, "--warmup-timeout", "inf", "-o", "D/c.json"], {}),
        ("radiometric --warmup-tolerance nan", [*cr, "--warmup-tolerance", "nan", "-o", "D/c.json"], {}),
        ("radiometric --linearity-tolerance -1", [*cr, "--linearity-tolerance", "-1", "-o", "D/c.json"], {}),
        ("radiometric --camera a white reference (wrong kind)", [*cr, "--camera", str(CAL4), "-o", "D/c.json"], {}),
        ("radiometric --pose a white reference (wrong kind)", [*cr, "--pose", str(CAL4), "-o", "D/c.json"], {}),
        ("radiometric -o in a missing folder", [*cr, "-o", "D/no/c.json"], {}),
        ("radiometric -o a folder", [*cr, "-o", "D/adir"], {}),
        ("camera --images missing", [*cc, "--images", "D/nope", "-o", "D/c.json"], {}),
        ("camera --images a file", [*cc, "--images", "D/afile", "-o", "D/c.json"], {}),
        ("camera --images an empty folder", [*cc, "--images", "D/adir", "-o", "D/c.json"], {}),
        ("camera --board-squares 0,5", [*cc, "--board-squares", "0,5", "-o", "D/c.json"], {}),
        ("camera --board-square-mm nan", [*cc, "--board-square-mm", "nan", "-o", "D/c.json"], {}),
        ("camera --board-square-mm -9", [*cc, "--board-square-mm", "-9", "-o", "D/c.json"], {}),
        ("camera --board-marker-mm 20 (beyond the square)", [*cc, "--board-marker-mm", "20", "-o", "D/c.json"], {}),
        ("camera --board-marker-mm inf", [*cc, "--board-marker-mm", "inf", "-o", "D/c.json"], {}),
        ("camera --board-dictionary NOPE", [*cc, "--board-dictionary", "NOPE", "-o", "D/c.json"], {}),
        ("camera --distance-tolerance-mm nan", [*cc, "--distance-tolerance-mm", "nan", "-o", "D/c.json"], {}),
        ("camera --distance-tolerance-mm -1", [*cc, "--distance-tolerance-mm", "-1", "-o", "D/c.json"], {}),
        ("camera -o in a read-only folder", [*cc, "-o", "D/ro/c.json"], {"ro": True}),
        ("camera -o a folder", [*cc, "-o", "D/adir"], {}),
        ("pose --camera a white reference (wrong kind)", [*cp, "--camera", str(CAL4), "-o", "D/c.json"], {}),
        ("pose --camera a folder", [*cp, "--camera", "D/adir", "-o", "D/c.json"], {}),
        ("pose --images a file", [*cp, "--images", "D/afile", "-o", "D/c.json"], {}),
        ("pose --board-square-mm inf", [*cp, "--board-square-mm", "inf", "-o", "D/c.json"], {}),
        ("pose -o in a missing folder", [*cp, "-o", "D/no/c.json"], {}),
        ("pose -o in a read-only folder", [*cp, "-o", "D/ro/c.json"], {"ro": True}),
        ("light --pose a white reference (wrong kind)", [*cl, "--pose", str(CAL4), "-o", "D/c.json"], {}),
        ("light --camera a white reference (wrong kind)", [*cl, "--camera", str(CAL4), "-o", "D/c.json"], {}),
        ("light --pose missing", [*cl, "--pose", "D/no.json", "-o", "D/c.json"], {}),
        ("light -o a folder", [*cl, "-o", "D/adir"], {}),
        ("light -o in a read-only folder", [*cl, "-o", "D/ro/c.json"], {"ro": True}),
        ("show a folder", ["calibrate", "show", "D/adir"], {}),
        ("show missing", ["calibrate", "show", "D/no.json"], {}),
        ("show a plan (not a calibration)", ["calibrate", "show", str(PLAN)], {}),
        ("show --rig of another rig", ["calibrate", "show", str(CALS), "--rig", R4], {}),
        ("show a calibration whose frame changed", ["calibrate", "show", "D/cal/white4.json"], {}),
        ("show a calibration with K NaN", ["calibrate", "show", "D/cal/nan.json"], {}),
    ]
    return g


def bad_inputs_new(inp: Inputs, d: Path, group: str, why_not) -> list:
    """Bad input to the newer commands: exit 2, one 'gonio: error: ' line, nothing written in the case folder
    (where every output points)."""
    (d / "afile").write_text("x")
    (d / "adir").mkdir()
    (d / "nonempty").mkdir()
    (d / "nonempty" / "keep").write_text("keep me")
    (d / "ro").mkdir()
    (d / "garbage.npz").write_bytes(b"PK\x03\x04garbage")
    shutil.copy(inp.table, d / "t.npz")
    (d / "nan.toml").write_text(Path(MATERIAL).read_text().replace("alpha = 0.2", "alpha = nan"))
    cal = d / "cal"
    cal.mkdir()
    shutil.copy(inp.cal4, cal / "white4.json")
    shutil.copytree(inp.cal4.with_suffix(".frames"), cal / "white4.frames")
    scene = inp.cal4.parent / "white4-scene.toml"
    if scene.is_file():
        shutil.copy(scene, cal / "white4-scene.toml")
    _flip(next((cal / "white4.frames").glob("*.dng")))
    doc = json.loads(inp.cal4.read_text())
    doc["k_rgb"] = [float("nan")] * len(doc.get("k_rgb", [0, 0, 0]))
    (cal / "nan.json").write_text(json.dumps(doc))
    shutil.copytree(inp.cal4.with_suffix(".frames"), cal / "nan.frames")
    cases = []
    for name, argv, opt in _bad_input_groups(inp)[group]:
        case = Case("bad input (newer commands)", f"{group} {name}")
        cmd = [*PY, *[a.replace("D/", f"{d}/", 1) if a.startswith("D/") else a for a in map(str, argv)]]
        before = snapshot(d)
        if opt.get("ro"):
            if why_not:
                case.skipped = f"unshare/mount not permitted: {why_not}"
                cases.append(case)
                continue
            r = _ns(case, d / "ro", "ro,size=64k", cmd)
        else:
            r = run(case, cmd, timeout=opt.get("timeout", 120))
        cases.append(case)
        ok_exits = (2, *opt.get("exits", ()))
        if r.returncode not in ok_exits:
            case.fail("wrong_exit", f"exit {r.returncode}, expected {' or '.join(map(str, ok_exits))}")
        lines = r.stderr.strip("\n").splitlines()
        if opt.get("usage") and lines and re.match(r"gonio \S+: error: ", lines[-1]) and (
                len(lines) == 1 or lines[0].startswith("usage:")):
            pass  # argparse's own refusal of a value its type does not take (gonio's parser: one line)
        else:
            one_line(case, r, name)
        after = snapshot(d)
        if after != before:
            case.fail("left_behind", f"changed {diff(before, after)}")
    return cases


# ---------------------------------------------------------------------------------------------------- main
#: category keys (--only) by mode (--modes)
CATEGORIES = {"stop": ("kill", "sigint", "damage", "disk", "lock", "args", "fuzz"),
              "fly": ("fly-kill", "fly-sigint", "fly-damage", "fly-disk"),
              "adaptive": ("ad-kill", "ad-sigint", "ad-damage", "ad-disk"),
              "input": ("newargs",)}
#: (stop-and-go kills, sigints, races, fuzz scale, fly kills, fly sigints, adaptive kills, adaptive sigints)
PRESETS = {"quick": dict(kills=6, sigints=2, races=1, fuzz_scale=1, fly_kills=4, fly_sigints=3, ad_kills=2,
                         ad_sigints=2, ad_damage="some"),
           "full": dict(kills=40, sigints=4, races=3, fuzz_scale=2, fly_kills=16, fly_sigints=7, ad_kills=8,
                        ad_sigints=7, ad_damage="all")}
AD_SIGINTS = ["pose-done:{pilot}", "frame-written:10", "in fit_table:1", "pose-done:{pilot1}", "in choose:1",
              "in reduce_run:2", "journal-appended:{last}"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--quick", action="store_true", help="small counts of every category (a few minutes)")
    ap.add_argument("--kills", type=int, help="stop-and-go kill -9 trials (a third also kill the resume; 40)")
    ap.add_argument("--sigints", type=int, help="stop-and-go SIGINT trials (4)")
    ap.add_argument("--races", type=int, help="pairs of resumes started at once (3)")
    ap.add_argument("--fuzz-scale", type=int, help="GONIO_FUZZ_SCALE (388 examples × scale; 2)")
    ap.add_argument("--fly-kills", type=int, help="fly kill -9 trials (16)")
    ap.add_argument("--fly-sigints", type=int, help="fly SIGINT trials, crash points and run-ups (7)")
    ap.add_argument("--ad-kills", type=int, help="adaptive kill -9 trials (8)")
    ap.add_argument("--ad-sigints", type=int, help=f"adaptive SIGINT trials (up to {len(AD_SIGINTS) + 1}; 7)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--modes", default="", help="comma-separated modes (stop,fly,adaptive,input); default all")
    ap.add_argument("--only", default="", help="comma-separated categories: " + ", ".join(
        f"{m}: {','.join(c)}" for m, c in CATEGORIES.items()) + "; default every category of --modes")
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--keep", metavar="DIR", help="work in DIR and keep it (default: a temporary folder)")
    args = ap.parse_args(argv)
    preset = PRESETS["quick" if args.quick else "full"]
    for k, v in preset.items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)
    modes = set(filter(None, args.modes.split(","))) or set(CATEGORIES)
    if modes - set(CATEGORIES):
        ap.error(f"--modes: unknown {sorted(modes - set(CATEGORIES))}")
    known = {c for cs in CATEGORIES.values() for c in cs}
    only = set(filter(None, args.only.split(","))) or {c for m in modes for c in CATEGORIES[m]}
    if only - known:
        ap.error(f"--only: unknown {sorted(only - known)}")
    t0 = time.perf_counter()
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="gonio-faults-"))
    base.mkdir(parents=True, exist_ok=True)
    done = []
    try:
        rng = random.Random(args.seed)
        jobs = []  # (callable, args) each given its own folder
        counter = iter(range(10**6))

        def job(fn, *a):
            jobs.append((fn, a))

        refs = {}
        need_stop = only & set(CATEGORIES["stop"]) - {"fuzz"}
        need_fly = bool(only & (set(CATEGORIES["fly"]) | {"newargs"}))
        need_ad = bool(only & set(CATEGORIES["adaptive"]))
        with ThreadPoolExecutor(max_workers=args.workers) as ex:  # the references, side by side
            futs = {}
            if need_stop:
                futs["stop"] = ex.submit(Ref, base)
            if need_fly:
                futs["fly"] = ex.submit(FlyRef, base)
            if need_ad:
                futs["ad"] = ex.submit(AdRef, base)
            for k, f in futs.items():
                refs[k] = f.result()
        print(f"  references made in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        ref, fly, ad = refs.get("stop"), refs.get("fly"), refs.get("ad")
        why_not = _unshare_ok() if only & {"disk", "fly-disk", "ad-disk", "newargs"} else None

        if "fuzz" in only:
            job(fuzz, args.fuzz_scale)  # the longest: first
        if ad and "ad-kill" in only:
            for i in range(args.ad_kills):
                p1 = POINTS[i % 3] if i < 3 else rng.choice(POINTS)
                first = (p1, rng.randint(1, ad.points[p1]))
                second = None
                if i % 3 == 2:
                    p2 = rng.choice(POINTS)
                    second = (p2, rng.randint(1, max(1, ad.points[p2] - first[1] if p2 == p1 else ad.points[p2])))
                job(ad_kill_trial, ad, None, i, first, second)
        if ad and "ad-damage" in only:
            dmg = ad_damages(ad)
            names = sorted(dmg) if args.ad_damage == "all" else sorted(dmg)[::4]
            for name in names:
                job(ad_damage_resume, ad, None, name, dmg[name])
        if ad and "ad-sigint" in only:
            pts = [p.format(pilot=ad.pilot_poses, pilot1=ad.pilot_poses + 1, last=ad.points["journal-appended"])
                   for p in AD_SIGINTS]
            for i in range(min(args.ad_sigints, len(pts))):
                job(ad_sigint_trial, ad, None, i, pts[i])
            if args.ad_sigints > len(pts) or args.quick:
                job(ad_sigint_trial, ad, None, len(pts), "in fit_table:1", True)
        if ad and "ad-disk" in only:
            for fraction in ((0.5,) if args.quick else (0.25, 0.6, 0.95)):
                job(ad_full_disk, ad, None, fraction, why_not)
        if fly and "fly-kill" in only:
            for i in range(args.fly_kills):
                p1 = POINTS[i % 3] if i < 3 else rng.choice(POINTS)
                first = (p1, rng.randint(1, fly.points[p1]))
                second = None
                if i % 3 == 2:
                    p2 = rng.choice(POINTS)
                    second = (p2, rng.randint(1, fly.points[p2]))
                job(kill_trial, fly, None, i, first, second)
        if fly and "fly-sigint" in only:
            n_sweeps = len(fly.sweeps_before)
            for i in range(args.fly_sigints):
                if i % 2 == 0:  # a run-up: the first sweep, the second, then random ones
                    sweep = min(i // 2, n_sweeps - 1) if i < 4 else rng.randrange(n_sweeps)
                    job(fly_runup_sigint, fly, None, i, sweep, i == args.fly_sigints - 1)
                else:
                    p = POINTS[(i // 2) % 3]
                    job(sigint_trial, fly, None, i, p, rng.randint(1, fly.points[p] - 1), i == args.fly_sigints - 2)
        if fly and "fly-damage" in only:
            for name, spec in damages(fly).items():
                job(damage_resume, fly, None, name, spec)
                job(damage_reduce, fly, None, name, spec)
        if fly and "fly-disk" in only:
            job(full_disk, fly, None, False, why_not)
            job(full_disk, fly, None, True, why_not)
            job(read_only_disk, fly, None, False, why_not)
        if "newargs" in only:
            inp = Inputs(base, fly)
            for group in _bad_input_groups(inp):
                job(bad_inputs_new, inp, None, group, why_not)
        if ref and "kill" in only:
            for i in range(args.kills):
                p1 = POINTS[i % 3] if i < 3 else rng.choice(POINTS)
                first = (p1, rng.randint(1, ref.points[p1]))
                second = None
                if i % 3 == 2:
                    p2 = rng.choice(POINTS)
                    second = (p2, rng.randint(1, ref.points[p2]))
                job(kill_trial, ref, None, i, first, second)
        if ref and "sigint" in only:
            for i in range(args.sigints):
                p = POINTS[i % 3]
                job(sigint_trial, ref, None, i, p, rng.randint(1, ref.points[p] - 1), i == args.sigints - 1)
        if ref and "damage" in only:
            for name, spec in damages(ref).items():
                job(damage_resume, ref, None, name, spec)
                job(damage_reduce, ref, None, name, spec)
        if ref and "disk" in only:
            for dry in (False, True):
                job(full_disk, ref, None, dry, why_not)
                job(read_only_disk, ref, None, dry, why_not)
        if ref and "lock" in only:
            job(lock_held_fresh, ref, None, False)
            job(lock_held_fresh, ref, None, True)
            job(two_resumes_held, ref, None)
            for i in range(args.races):
                job(two_resumes_race, ref, None, i)
        if ref and "args" in only:
            job(bad_arguments, ref, None)

        lock = threading.Lock()

        def execute(item):
            fn, a = item
            a = list(a)
            if None in a:
                with lock:
                    d = base / f"case{next(counter):03d}"
                d.mkdir()
                a[a.index(None)] = d
            t = time.perf_counter()
            try:
                res = fn(*a)
            except Exception as e:  # noqa: BLE001 - a campaign bug or an unexpected state: count it, go on
                res = Case("campaign errors", f"{fn.__name__}"
                           f"{tuple(x for x in a if not isinstance(x, Ref | AdRef | Inputs))}")
                res.fail("wrong_exit", f"the case raised {type(e).__name__}: {e}")
            res = res if isinstance(res, list) else [res]
            with lock:
                done.extend(res)
                bad = sum(not c.ok for c in res)
                print(f"  [{len(done):4d}] {'ok  ' if not bad else 'FAIL'} {time.perf_counter() - t:5.1f} s "
                      f"{res[0].category}: {res[0].name}" + (f" (+{len(res) - 1} cases, {bad} failing)"
                                                             if len(res) > 1 else ""), file=sys.stderr, flush=True)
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
