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
resuming a run and for the reducer alike.

The manifest's ``calibration`` list records each calibration by ``kind``,
``sha256``, ``date``, the file given (``file``, absolute) and the run's copy
(``path``, relative to the run directory); :func:`recorded_calibrations` is
how a reader finds them — the copy wherever the run has been moved, or the
absolute ``file`` of a manifest written before runs carried copies.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from gonio.base.errors import InputError
from gonio.base.files import atomic_write, sha256_file

__all__ = ["RUN_FORMAT", "RUN_VERSION", "Journal", "calibration_copy", "frame_file", "frame_problem", "last_frames",
           "read_manifest", "recorded_calibrations", "run_digest", "run_frames", "write_json"]

RUN_FORMAT = "gonio-run"
RUN_VERSION = 1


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
    """A run's manifest, its format checked."""
    try:
        manifest = json.loads(Path(path).read_text())
    except ValueError as e:
        raise InputError(str(path), f"not valid JSON ({e})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != RUN_FORMAT:
        raise InputError(str(path), "not a gonio run manifest")
    return manifest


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
    for (p, _), e in sorted(last_frames(Journal(jpath).read()).items()):
        why = frame_problem(run, e)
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
