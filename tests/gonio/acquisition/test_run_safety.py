"""Run safety (issue 15): every journalled frame that fails verification is
captured again (adaptive extras too), one process at a time on a run (the
lock), every input checked before anything is made (and a new run directory
appears whole or not at all), a kill's temporaries removed on resume, repairs
written atomically, and damaged run files refused with one line through both
``gonio acquire --resume`` and ``gonio reduce``."""

import errno
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys

import pytest

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import Journal, frame_problem, last_frames, run_digest
from gonio.base.files import sha256_file
from gonio.calibration.white import measure_white_reference
from gonio.cli.main import main
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """A 6-pose gonio4 plan (one planned exposure a pose; the rig's own scene makes the engine add adaptive
    ones) and an uninterrupted run of it that records a white reference."""
    d = tmp_path_factory.mktemp("safety")
    rig = load_rig(GONIO4_320)
    measure_white_reference(rig, 0.98, d / "white.json")
    plan = make_plan(rig, PlanOptions("merl-grid", stride=(45, 45, 90)))
    write_plan(plan, d / "plan.json")
    acquire(AcquireOptions(rig, str(d / "plan.json"), str(d / "ref"), quiet=True, calibration=(str(d / "white.json"),)))
    return d, plan, run_digest(d / "ref")


def _copy(d, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(d / "ref", out)
    return out


def _args(d, out, *extra):
    return ["acquire", "--rig", GONIO4_320, "--plan", str(d / "plan.json"), "--out", str(out), "--quiet", *extra]


def _snapshot(root):
    """Every path under root with its size and time; the lock file by name only (a resume refused for what
    it read under the lock has rewritten who held it last: decision 0023)."""
    return sorted((str(p.relative_to(root)), *((0, 0) if p.name == ".lock" else (p.stat().st_size, p.stat().st_mtime_ns)))
                  for p in root.rglob("*"))


def _one_line_error(capsys):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("gonio: error: ") and "Traceback" not in err, err
    return err


# ------------------------------------------------------------------ item 1
def test_damaged_adaptive_extras_are_captured_again(ref, tmp_path):
    d, plan, digest = ref
    out = _copy(d, tmp_path)
    frames = last_frames(Journal(out / "journal.jsonl").read())
    extras = sorted(k for k in frames if k[1] >= len(plan["poses"][k[0]]["bracket"]))
    assert len(extras) >= 2  # the plan brackets one exposure; the engine adds more
    deleted, damaged = out / frames[extras[0]]["file"], out / frames[extras[-1]]["file"]
    deleted.unlink()
    damaged.write_bytes(damaged.read_bytes()[:-64] + b"\0" * 64)
    lines = acquire(AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(out), quiet=True, resume=True))
    assert "2 recaptured" in lines[0]
    after = last_frames(Journal(out / "journal.jsonl").read())
    for key, path in ((extras[0], deleted), (extras[-1], damaged)):
        assert path.is_file() and sha256_file(path) == after[key]["sha256"]  # on disk, matching its journal line
        assert after[key]["exposure_s"] == frames[key]["exposure_s"]  # the same exposure, taken again
    assert all(frame_problem(out, e) is None for e in after.values())
    assert run_digest(out) == digest  # the same pixels as the uninterrupted run


# ------------------------------------------------------------------ item 2
def _start_and_freeze(d, out, point, *extra):
    """`gonio acquire` in another process, frozen (SIGSTOP, by the engine's crash hook) at ``point`` holding
    the run's lock; returns the Popen once it has stopped (waitpid: no sleeping)."""
    p = subprocess.Popen([sys.executable, "-P", "-m", "gonio", *_args(d, out, *extra)],
                         env={**os.environ, "GONIO_CRASH_AT": f"{point}:STOP"},
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status = os.waitpid(p.pid, os.WUNTRACED)
    assert os.WIFSTOPPED(status), status
    return p


def _kill(p):
    os.kill(p.pid, signal.SIGKILL)
    p.wait()


def test_one_process_at_a_time_on_a_run(ref, tmp_path, capsys):
    d, plan, digest = ref
    out = tmp_path / "run"
    holder = f"pid {{}} on {socket.gethostname()}"
    p = _start_and_freeze(d, out, "frame-written:2")  # a fresh start, frozen mid-run
    try:
        before = _snapshot(out)
        assert main(_args(d, out)) == 2  # a second fresh start on the same --out
        assert holder.format(p.pid) in _one_line_error(capsys)
        assert main(_args(d, out, "--resume")) == 2  # a resume while it runs
        assert "in use by another gonio process" in (err := _one_line_error(capsys)) and holder.format(p.pid) in err
        assert _snapshot(out) == before  # the refused ones wrote nothing
    finally:
        _kill(p)
    q = _start_and_freeze(d, out, "journal-appended:1", "--resume")  # the kernel released the dead one's lock
    try:
        assert main(_args(d, out, "--resume")) == 2  # two resumes at once
        assert holder.format(q.pid) in _one_line_error(capsys)
    finally:
        _kill(q)
    assert main(_args(d, out, "--resume")) == 0
    entries = Journal(out / "journal.jsonl").read()
    assert sum(e["type"] == "end" for e in entries) == 1
    assert [e["pose"] for e in entries if e["type"] == "pose_done"] == plan["order"]  # no pose closed twice
    assert run_digest(out) == digest


# ------------------------------------------------------------------ item 3
def _plan_with(d, tmp_path, change):
    p = json.loads((d / "plan.json").read_text())
    change(p)
    (tmp_path / "bad.json").write_text(json.dumps(p))
    return tmp_path / "bad.json"


def _set_gain(g):
    return lambda p: p["exposure"].__setitem__("gain", g)


BAD_PLANS = {
    "order as floats": lambda p: p.__setitem__("order", [float(i) for i in p["order"]]),
    "order as bools": lambda p: p.update(order=[True, False], poses=p["poses"][:2]),
    "estimate empty": lambda p: p.__setitem__("estimate", {}),
    "estimate frames missing": lambda p: p["estimate"].pop("frames"),
    "gain -1": _set_gain(-1), "gain 0": _set_gain(0), "gain NaN": _set_gain(math.nan), "gain 1e308": _set_gain(1e308),
    "gain as text": _set_gain("1"),
    "exposure infinite": lambda p: p["poses"][0].__setitem__("bracket", [math.inf]),
    "no exposure table": lambda p: p.pop("exposure"),
}


@pytest.mark.parametrize("dry", [False, True], ids=["run", "dry-run"])
@pytest.mark.parametrize("case", list(BAD_PLANS))
def test_a_bad_plan_is_refused_before_anything_is_made(ref, tmp_path, capsys, case, dry):
    d, plan, digest = ref
    bad = _plan_with(d, tmp_path, BAD_PLANS[case])
    out = tmp_path / "out" / "run"
    argv = ["acquire", "--rig", GONIO4_320, "--plan", str(bad), "--out", str(out), "--quiet"]
    assert main(argv + (["--dry-run"] if dry else [])) == 2
    _one_line_error(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json"]  # no --out, no parent made, no staging


@pytest.mark.parametrize("case", ["missing scene", "scene not TOML", "scene with an unknown table", "calibration"])
def test_bad_scene_or_calibration_is_refused_before_anything_is_made(ref, tmp_path, capsys, case):
    d, plan, digest = ref
    f = tmp_path / "in.toml"
    extra = {"missing scene": ["--scene", str(tmp_path / "nope.toml")], "scene not TOML": ["--scene", str(f)],
             "scene with an unknown table": ["--scene", str(f)], "calibration": ["--calibration", str(f)]}[case]
    f.write_text({"scene not TOML": "junk =", "scene with an unknown table": "[nonsense]\n"}.get(case, "{}"))
    for dry in ([], ["--dry-run"]):
        assert main(_args(d, tmp_path / "run", *extra, *dry)) == 2
        _one_line_error(capsys)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["in.toml"]


def test_a_failure_while_making_the_run_directory_leaves_nothing(ref, tmp_path, monkeypatch, capsys):
    d, plan, digest = ref
    from gonio.acquisition import engine

    def full_disk(path, obj):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(engine, "write_json", full_disk)  # the manifest, written last
    assert main(_args(d, tmp_path / "run")) == 2
    assert "No space left on device" in _one_line_error(capsys)
    assert list(tmp_path.iterdir()) == []  # neither the run nor its staging folder


# ------------------------------------------------------------------ item 4
def test_a_full_disk_stops_the_run_cleanly_and_it_resumes(ref, tmp_path, monkeypatch, capsys):
    d, plan, digest = ref
    from gonio.acquisition import engine

    real, calls = engine.write_dng, []

    def dng_writer_on_a_full_disk(frame, path):
        calls.append(path)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(frame, path)

    monkeypatch.setattr(engine, "write_dng", dng_writer_on_a_full_disk)
    out = tmp_path / "run"
    assert main(_args(d, out)) == 1
    err = _one_line_error(capsys)
    assert "No space left on device" in err and "resume with: gonio acquire" in err and "--resume" in err
    entries = Journal(out / "journal.jsonl").read()  # consistent: every line whole
    assert entries[-1]["type"] == "stopped" and sum(e["type"] == "frame" for e in entries) == 2
    monkeypatch.undo()  # space freed
    assert main(_args(d, out, "--resume")) == 0
    assert run_digest(out) == digest


def test_dry_run_counts_the_adaptive_exposures(ref, tmp_path, capsys):
    d, plan, digest = ref
    assert main(_args(d, tmp_path / "a" / "run", "--dry-run")) == 0
    out = capsys.readouterr().out
    assert f"for {plan['estimate']['frames']} frames, up to " in out
    assert f"for {plan['estimate']['frames'] + 3 * len(plan['poses'])} if every pose takes 3 adaptive" in out
    assert list(tmp_path.iterdir()) == []


def _in_a_read_only_mount(directory, argv):
    """argv run with ``directory`` a read-only tmpfs, in a mount namespace of its own (root writes through
    a 0o555 mode, so a real read-only file system is how a root CI sees EROFS); None where the machine
    does not allow one."""
    if not shutil.which("unshare"):
        return None
    probe = subprocess.run(["unshare", "-m", "sh", "-c", 'mount -t tmpfs -o ro none "$1"', "sh", str(directory)],
                           capture_output=True)
    if probe.returncode != 0:
        return None
    return subprocess.run(["unshare", "-m", "sh", "-c", 'mount -t tmpfs -o ro none "$1" && shift && exec "$@"', "sh",
                           str(directory), *argv], capture_output=True, text=True, timeout=60)


def test_a_read_only_out_is_refused_by_dry_run_and_run(ref, tmp_path, capsys):
    d, plan, digest = ref
    ro = tmp_path / "ro"
    ro.mkdir()
    for dry in (["--dry-run"], []):
        if os.geteuid() != 0:
            ro.chmod(0o555)
            try:
                assert main(_args(d, ro / "run", *dry)) == 2
                err = _one_line_error(capsys)
            finally:
                ro.chmod(0o755)
        else:
            r = _in_a_read_only_mount(ro, [sys.executable, "-P", "-m", "gonio", *_args(d, ro / "run", *dry)])
            if r is None:
                pytest.skip("root, and no mount namespace to make a read-only file system in")
            assert r.returncode == 2, r.stderr
            err = r.stderr
            assert err.count("\n") == 1 and err.startswith("gonio: error: ") and "Traceback" not in err, err
        assert "cannot" in err and str(ro / "run") in err
    assert list(ro.iterdir()) == []


def test_a_new_run_directory_gets_the_umask_mode_and_a_lock_file(ref, tmp_path):
    d, plan, digest = ref
    out = tmp_path / "run"
    acquire(AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(out), quiet=True))
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask
    assert json.loads((out / ".lock").read_text())["pid"] == os.getpid()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    assert run_digest(out) == digest


# ------------------------------------------------------------------ item 5
def test_resume_removes_a_kills_temporaries(ref, tmp_path):
    d, plan, digest = ref
    out = _copy(d, tmp_path)
    left = [out / "frames" / ".p00003_e00.k2j4x8q1.dng", out / ".manifest.json.a8d7f6e5.tmp",
            out / ".journal.jsonl.q1w2e3r4.tmp"]
    for p in left:
        p.write_bytes(b"half a file")
    keep = out / "frames" / "notes.txt"
    keep.write_text("mine")
    acquire(AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(out), quiet=True, resume=True))
    assert not any(p.exists() for p in left) and keep.read_text() == "mine"
    assert run_digest(out) == digest


def test_resume_after_frames_was_deleted_captures_every_frame_again(ref, tmp_path, capsys):
    """The fault campaign's find: with frames/ gone every write failed, reported as a full disk, on every resume."""
    d, plan, digest = ref
    out = _copy(d, tmp_path)
    shutil.rmtree(out / "frames")
    assert main(_args(d, out, "--resume")) == 0
    assert f"{len(digest)} recaptured" in capsys.readouterr().out
    assert run_digest(out) == digest


def test_resume_with_a_file_in_place_of_frames_is_one_line(ref, tmp_path, capsys):
    d, plan, digest = ref
    out = _copy(d, tmp_path)
    shutil.rmtree(out / "frames")
    (out / "frames").write_text("not a folder")
    assert main(_args(d, out, "--resume")) == 2
    err = _one_line_error(capsys)
    assert f"{out / 'frames'}: is not a folder" in err


def test_repair_journal_replaces_the_journal_atomically(ref, tmp_path, monkeypatch):
    d, plan, digest = ref
    out = _copy(d, tmp_path)
    j = out / "journal.jsonl"
    damaged = j.read_bytes() + b'{"type": "fra'
    j.write_bytes(damaged)
    inode = j.stat().st_ino
    import builtins

    real_open = builtins.open

    def no_rewrite_in_place(file, mode="r", *a, **k):
        assert not (str(file).endswith("journal.jsonl") and "w" in mode), "the journal rewritten in place"
        return real_open(file, mode, *a, **k)

    monkeypatch.setattr(builtins, "open", no_rewrite_in_place)
    acquire(AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(out), quiet=True, resume=True,
                           repair_journal=True))
    assert j.stat().st_ino != inode  # a new file renamed onto the journal, not the old one truncated
    assert (out / "journal.jsonl.bak").read_bytes() == damaged
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    assert run_digest(out) == digest


# ------------------------------------------------------------------ item 8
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
        e = json.loads(lines[n])
        lines[n] = json.dumps(change(e))
        (run / "journal.jsonl").write_text("\n".join(lines) + "\n")
    return edit


def _set(key, value):
    def change(e):
        e[key] = value
        return e
    return change


def _drop(key):
    def change(e):
        del e[key]
        return e
    return change


DAMAGE = {
    "manifest empty": lambda run: (run / "manifest.json").write_bytes(b""),
    "manifest binary": lambda run: (run / "manifest.json").write_bytes(bytes(range(256))),
    "manifest a list": lambda run: (run / "manifest.json").write_text("[1, 2]"),
    "manifest without rig": _edit_manifest(lambda m: m.pop("rig")),
    "manifest rig a string": _edit_manifest(lambda m: m.__setitem__("rig", "sim:gonio4")),
    "manifest sessions a dict": _edit_manifest(lambda m: m.__setitem__("sessions", {})),
    "frame without file": _edit_frame_line(_drop("file")),
    "frame file elsewhere": _edit_frame_line(_set("file", "../../etc/passwd")),
    "frame without sha256": _edit_frame_line(_drop("sha256")),
    "journal line a list": _edit_frame_line(lambda e: [1, 2]),
    "pose not an integer": _edit_frame_line(_set("pose", 0.5)),
    "pose a string": _edit_frame_line(_set("pose", "0")),
    "exposure_s a string": _edit_frame_line(_set("exposure_s", "x")),
}


@pytest.mark.parametrize("command", ["resume", "reduce"])
@pytest.mark.parametrize("case", list(DAMAGE))
def test_damaged_run_files_are_refused_with_one_line(ref, tmp_path, capsys, case, command):
    d, plan, digest = ref
    out = _copy(d, tmp_path)
    DAMAGE[case](out)
    before = _snapshot(tmp_path)
    argv = (_args(d, out, "--resume") if command == "resume" else
            ["reduce", str(out), "-o", str(tmp_path / "t.npz"), "--quiet"])
    assert main(argv) == 2
    err = _one_line_error(capsys)
    assert str(out / ("journal.jsonl" if case.startswith(("frame", "journal", "pose", "exposure")) else
                      "manifest.json")) in err
    assert _snapshot(tmp_path) == before  # nothing written: no table, no lock file, no journal line
