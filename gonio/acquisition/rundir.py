"""The run directory: what the acquisition engine writes and the reducer reads.

::

    RUN/manifest.json    what ran: rig, scene, plan hash, calibrations, versions, sessions, times
    RUN/plan.json        the plan, copied (a run is self-contained)
    RUN/calibrations/KIND.json   the calibrations given to the engine, copied (decision 0022)
    RUN/journal.jsonl    one JSON object per line, append-only, fsynced
    RUN/frames/pPPPPP_eEE.dng

The journal is the truth of a run: a ``frame`` entry names its file and the
file's sha256 (and the sha256 of the raw pixel data, the run's digest), a
``pose_done`` entry closes a pose, ``session``, ``stopped`` and ``end`` entries
say when and why the engine started and stopped. A frame counts only when its
file is there and matches its checksum (:func:`frame_problem`), for the engine
resuming a run and for the reducer alike. Each line carries the CRC-32 of its
own content (``crc32``, decision 0039): a number changed in a line that still
parses — a flipped bit, a hand edit of a fly frame's positions — is refused
with the line named, not reduced as geometry nobody measured.

The manifest's ``calibration`` list records each calibration by ``kind``,
``sha256``, ``date``, the file given (``file``, absolute) and the run's copy
(``path``, relative to the run directory); :func:`recorded_calibrations` is
how a reader finds them — the copy wherever the run has been moved, or the
absolute ``file`` of a manifest written before runs carried copies.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import re
import socket
import zlib
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path

from gonio.base.errors import InputError
from gonio.base.files import atomic_write, new_file_mode, sha256_file

__all__ = ["LINE_CRC", "LOCK_FILE", "RUN_FORMAT", "RUN_VERSION", "Journal", "RunLock", "calibration_copy",
           "frame_file", "frame_problem", "last_frames", "line_crc", "lock_holder", "lock_run", "read_manifest",
           "recorded_calibrations", "remove_stale_temporaries", "run_digest", "run_frames", "write_json"]

RUN_FORMAT = "gonio-run"
RUN_VERSION = 1

#: the run's lock file (decision 0024): an exclusive flock held by the process that writes the run, for as long
#: as it writes; the file says who (pid, host, since) and is left in place when the lock is released
LOCK_FILE = ".lock"


class RunLock:
    """An exclusive lock on a run directory, held until :meth:`release` (or the process ends: the kernel releases
    a flock when its holder dies, so a killed run never leaves a lock behind)."""

    def __init__(self, fd: int, path: Path):
        self.fd, self.path = fd, path

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the only descriptor releases the flock
            self.fd = None


def _holder_text(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0))
        return f"pid {int(info['pid'])} on {info['host']}, since {info['since']}"
    except (ValueError, KeyError, TypeError, OSError):  # the holder has not written who it is yet
        return "a process that has not yet said who it is"


def lock_run(run) -> RunLock:
    """Take the run's lock, or raise InputError saying who holds it."""
    run = Path(run)
    path = run / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, new_file_mode())
    except OSError as e:  # a read-only run (or file system): nothing can be resumed there
        raise InputError(str(run), f"cannot be written ({e.strerror}); a run is resumed where it can write") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        who = _holder_text(fd)
        os.close(fd)
        raise InputError(str(run), f"is in use by another gonio process ({who}); let it finish or stop it, "
                         "then resume") from None
    except BaseException:
        os.close(fd)
        raise
    info = {"pid": os.getpid(), "host": socket.gethostname(),
            "since": datetime.now(UTC).isoformat(timespec="seconds")}
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    return RunLock(fd, path)


def lock_holder(run) -> str | None:
    """Who holds the run's lock ("pid N on HOST, since T"), or None when nobody does. Writes nothing."""
    path = Path(run) / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # no lock file: never locked (a run written before runs had locks), or not a run
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _holder_text(fd)
        return None
    finally:
        os.close(fd)  # also releases the shared lock taken to look


#: the temporaries of an interrupted atomic write: the DNG writer's ``.{stem}.XXXX.dng`` in frames/
#: (drivers.raw.write_dng) and atomic_write's ``.{name}.XXXX.tmp`` (manifest, plan, journal repair, copies)
_FRAME_TMP = re.compile(r"\.p\d{5}_e\d{2}\..+\.dng")
_FILE_TMP = re.compile(r"\.(manifest\.json|plan\.json|journal\.jsonl|journal\.jsonl\.bak|[a-z_]+\.json)\..+\.tmp")


def remove_stale_temporaries(run) -> list[str]:
    """Remove what a kill mid-write left behind (the temporary files of atomic writes: only the process that
    made one could have renamed it, and it is gone); returns their paths relative to the run. Call it only
    holding the run's lock."""
    run = Path(run)
    gone = []
    for folder, pattern in ((run / "frames", _FRAME_TMP), (run, _FILE_TMP), (run / "calibrations", _FILE_TMP)):
        if not folder.is_dir():
            continue
        for p in sorted(folder.iterdir()):
            if pattern.fullmatch(p.name) and p.is_file() and not p.is_symlink():
                p.unlink()
                gone.append(str(p.relative_to(run)))
    return gone


def frame_file(pose: int, exposure: int) -> str:
    """A frame's path relative to the run directory."""
    return f"frames/p{pose:05d}_e{exposure:02d}.dng"


def calibration_copy(kind: str) -> str:
    """Where a run keeps its copy of a calibration of ``kind``, relative to the
    run directory (a run records one calibration of each kind at most)."""
    return f"calibrations/{kind}.json"


def recorded_calibrations(run, manifest: dict) -> tuple[list[Path], list[str]]:
    """The calibration files a run's manifest records, as paths to read, and
    notes for the user. Each is the run's own copy (the record's ``path``,
    relative to the run directory: it moves with the run), or in a manifest
    written before runs carried copies, the absolute ``file`` recorded. A file
    that no longer matches its recorded checksum is refused (InputError); a
    missing one is left for the calibration reader to name. The original of a
    copy that has changed since (a rig calibrated again) is only noted: the run
    is reduced with what it recorded."""
    run = Path(run)
    paths, notes = [], []
    for c in manifest.get("calibration") or []:
        if not (isinstance(c, dict) and isinstance(c.get("path") or c.get("file"), str)
                and isinstance(c.get("sha256"), str)):
            raise InputError(str(run / "manifest.json"), f"a calibration record that is not one: {c!r} (the manifest "
                             "was edited or damaged); give --calibration FILE")
        path = run / c["path"] if c.get("path") else Path(c["file"])
        if path.is_file() and sha256_file(path) != c.get("sha256"):
            raise InputError(str(path), "this calibration changed since the run recorded it (checksum); give "
                             "--calibration explicitly to use it as it is")
        if c.get("path") and c.get("file") and Path(c["file"]).is_file() and sha256_file(c["file"]) != c.get("sha256"):
            notes.append(f"{c['file']} changed since the run recorded it; reducing with the run's copy "
                         f"{path} (give --calibration {c['file']} to use the new one)")
        paths.append(path)
    return paths, notes


def write_json(path: Path, obj) -> None:
    """A JSON document (the manifest), written atomically."""
    atomic_write(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


def read_manifest(path: Path) -> dict:
    """A run's manifest, its format and the fields its readers use checked
    (InputError naming the file and the field otherwise)."""
    name = str(path)
    try:
        manifest = json.loads(Path(path).read_bytes())
    except OSError as e:
        raise InputError(name, f"cannot be read ({e.strerror})") from None
    except ValueError as e:  # JSONDecodeError, and UnicodeDecodeError for a binary file
        raise InputError(name, f"not valid JSON ({e}); the manifest is damaged") from None
    if not isinstance(manifest, dict) or manifest.get("format") != RUN_FORMAT:
        raise InputError(name, f"not a gonio run manifest (format should be {RUN_FORMAT!r})", field="format")
    rig = manifest.get("rig")
    if not (isinstance(rig, dict) and all(isinstance(rig.get(k), str) and rig.get(k) for k in ("spec", "name"))):
        raise InputError(name, f"expected the run's rig ({{spec, name, sha256}}), got {rig!r} (the manifest was "
                         "edited or damaged)", field="rig")
    if not isinstance(manifest.get("plan_sha256"), str):
        raise InputError(name, f"expected the plan's sha256, got {manifest.get('plan_sha256')!r}",
                         field="plan_sha256")
    for key, kind in (("sessions", list), ("calibration", list)):
        if manifest.get(key) is not None and not isinstance(manifest[key], kind):
            raise InputError(name, f"expected a {kind.__name__}, got {manifest[key]!r}", field=key)
    manifest.setdefault("sessions", [])
    if not all(isinstance(s, dict) for s in manifest["sessions"] or []):
        raise InputError(name, "every session must be an object", field="sessions")
    return manifest


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _is_num(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _entry_problem(e) -> str | None:
    """What is wrong with a journal entry as its readers use it, or None."""
    if not isinstance(e, dict):
        return f"expected a JSON object, got {type(e).__name__}"
    kind = e.get("type")
    if not isinstance(kind, str):
        return f"no entry type (got {kind!r})"
    if kind == "frame":
        for key in ("pose", "exposure"):
            if not _is_int(e.get(key)):
                return f"frame {key} must be an integer >= 0, got {e.get(key)!r}"
        f = e.get("file")
        if not (isinstance(f, str) and f == frame_file(e["pose"], e["exposure"])):
            return (f"frame file must be {frame_file(e['pose'], e['exposure'])!r} (its pose and exposure), "
                    f"got {f!r}")
        for key in ("sha256", "data_sha256"):
            if not (isinstance(e.get(key), str) and len(e[key]) == 64):
                return f"frame {key} must be a sha256 (64 hex digits), got {e.get(key)!r}"
        for key in ("exposure_s", "saturated_fraction", "max_signal_dn"):
            if not _is_num(e.get(key)):
                return f"frame {key} must be a finite number, got {e.get(key)!r}"
        stamps = ("positions", "positions_end") if "sweep" in e else ("positions",)
        for key in stamps:  # the reducer's geometry: a fly frame's start and end, a frame at rest its one reading
            v = e.get(key)
            if key in e or key == "positions_end":
                if not (isinstance(v, dict) and v and all(isinstance(a, str) and _is_num(x) for a, x in v.items())):
                    return f"frame {key} must map each axis to a finite position, got {v!r}"
        if "sweep" in e:  # a fly frame: which exposure of the bracket, which frame of the sweep
            sw = e["sweep"]
            if not (isinstance(sw, dict) and _is_int(sw.get("exposure")) and _is_int(sw.get("frame"))):
                return f"frame sweep must be {{exposure, frame}} (integers >= 0), got {sw!r}"
            if set(e["positions_end"]) != set(e["positions"]):
                return "frame positions_end must name the axes its positions name"
    elif kind == "pose_done":
        if not _is_int(e.get("pose")):
            return f"pose_done pose must be an integer >= 0, got {e.get('pose')!r}"
        ex = e.get("exposures")
        if not (isinstance(ex, list) and all(_is_num(t) and t > 0 for t in ex)):
            return f"pose_done exposures must be a list of exposures > 0, got {ex!r}"
    return None


#: the key of a journal line's own checksum (decision 0039)
LINE_CRC = "crc32"


def line_crc(entry: dict) -> str:
    """The CRC-32 of a journal entry's canonical JSON (sorted keys, its own checksum left out), 8 hex digits. JSON
    reads back every float it wrote exactly (Python writes the shortest repr that round-trips), so the checksum
    of a line read back is the checksum it was written with."""
    body = {k: v for k, v in entry.items() if k != LINE_CRC}
    return f"{zlib.crc32(json.dumps(body, sort_keys=True).encode()):08x}"


class Journal:
    """The append-only run journal: one JSON object per line, fsynced, each with its own checksum (``crc32``;
    a line without one, from a journal written before decision 0039, is read as it is)."""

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
                entry = json.loads(line)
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
                # both written atomically: a crash while repairing leaves the journal as it was, or repaired
                atomic_write(self.path.with_suffix(".jsonl.bak"), data)
                atomic_write(self.path, b"\n".join(lines[: n - 1]) + b"\n")
                break
            why = _entry_problem(entry)
            if why is not None:
                raise InputError(str(self.path), f"line {n}: {why}; the journal is damaged (or was edited)")
            if LINE_CRC in entry:
                crc = entry.pop(LINE_CRC)
                if crc != line_crc(entry):
                    raise InputError(str(self.path), f"line {n}: its content does not match its checksum "
                                     f"({LINE_CRC} {crc!r}): the journal is damaged (or was edited); restore the "
                                     "line from a copy of the run, or delete it (a deleted frame line's frame is "
                                     "captured again by --resume)")
            entries.append(entry)
        return entries

    def append(self, entry: dict) -> None:
        line = (json.dumps({**entry, LINE_CRC: line_crc(entry)}, sort_keys=True) + "\n").encode()
        # One write of a whole line, then fsync: a crash leaves the line
        # whole or absent (only power loss can cut it, which read() reports).
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)


def last_frames(entries: list[dict]) -> dict[tuple[int, int], dict]:
    """(pose, exposure) → the journal's last ``frame`` entry for it (a
    recaptured frame supersedes the one before)."""
    return {(e["pose"], e["exposure"]): e for e in entries if e.get("type") == "frame"}


def frame_problem(run: Path, entry: dict) -> str | None:
    """Why a journalled frame does not count (its file is missing, or does not
    match the journal's checksum), or None when it does."""
    path = Path(run) / entry["file"]
    if not path.is_file():
        return "missing"
    if sha256_file(path) != entry["sha256"]:
        return "checksum does not match the journal (damaged)"
    return None


def run_frames(run: Path) -> tuple[dict[int, list[dict]], list[str]]:
    """The journalled frames of a run by pose (the last entry per frame), and
    the problems found (missing or damaged files), which are skipped."""
    run = Path(run)
    jpath = run / "journal.jsonl"
    if not (run / "manifest.json").is_file() or not jpath.is_file():
        raise InputError(str(run), "is not a run directory (needs manifest.json and journal.jsonl)")
    by_pose: dict[int, list[dict]] = {}
    problems = []
    frames = sorted(last_frames(Journal(jpath).read()).items())
    # the checksums on every core (hashlib releases the GIL), the results in the journal's order
    with ThreadPoolExecutor(max_workers=min(8, os.cpu_count() or 1)) as pool:
        whys = list(pool.map(lambda item: frame_problem(run, item[1]), frames))
    for ((p, _), e), why in zip(frames, whys):
        if why is not None:
            problems.append(f"{e['file']}: {why}; skipped")
            continue
        by_pose.setdefault(p, []).append(e)
    return by_pose, problems


def run_digest(out) -> dict:
    """(pose, exposure) → sha256 of the raw pixel data, from a run's journal
    (the last entry for each frame): what "the same run" means."""
    entries = Journal(Path(out) / "journal.jsonl").read()
    return {key: e["data_sha256"] for key, e in last_frames(entries).items()}
