"""The files of an adaptive acquisition (``gonio acquire --adaptive``; decisions 0036, 0037) and what is read
from them: adaptive.json (its format; the settings it keeps: :mod:`gonio.studies.adaptiveoptions`), the journal
and its events, the rounds' folders, what a killed start or a stopped write leaves, the digests a resume checks
the files against, and the rig time the decisions count. Nothing here decides or drives anything. The folder
``OUT`` holds::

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
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np

from gonio.acquisition.rundir import Journal, frame_problem, last_frames, lock_holder
from gonio.base.errors import InputError
from gonio.base.files import atomic_write, sha256_file
from gonio.base.tomlfile import dumps_toml, read_toml
from gonio.physics.table import read_table
from gonio.rigs.rigfile import RigFile
from gonio.studies.adaptiveoptions import is_number

FORMAT = "gonio-adaptive"
VERSION = 1


# ----------------------------------------------------------------- the folder
def round_dir(out: Path, k: int) -> Path:
    return out / f"round-{k:02d}"


def merged_table(out: Path, n: int):
    table = None
    for k in range(n):
        t = read_table(round_dir(out, k) / "table.npz")
        table = t if table is None else table.merge(t)
    return table


def reseeded_bytes(scene: Path, k: int) -> bytes:
    """A simulated scene with its seed moved by ``k`` (and a relative material made absolute), as a file."""
    doc = read_toml(scene, "scene")
    sc = doc.setdefault("scene", {})
    sc["seed"] = int(sc.get("seed", 1)) + k
    m = sc.get("material")
    if isinstance(m, str) and (scene.parent / m).is_file():
        sc["material"] = str((scene.parent / m).resolve())
    return dumps_toml(doc).encode()


def reseeded(scene: Path, path: Path, k: int) -> Path:
    """:func:`reseeded_bytes` written to ``path``."""
    atomic_write(path, reseeded_bytes(scene, k))
    return path


# ---------------------------------------------------------------- the journal
class AdaptiveJournal(Journal):
    """journal.jsonl: the run journal's append-only, fsynced lines (gonio.acquisition.rundir), one per step,
    typed "adaptive"; a last line cut short by a kill is dropped on reading (the journal backed up first): its
    step is redone, and every step rewrites the same files."""

    def read(self) -> list[dict]:
        return super().read(repair=True)

    def append(self, entry: dict) -> None:
        super().append({"type": "adaptive", **entry})


# ----------------------------------------- adaptive.json and the calibrations
#: what a start killed before it wrote adaptive.json leaves in OUT (decision 0037)
_START_LEFTOVER = re.compile(r"\.lock|\.calibration\.json\.partial|\.(adaptive|calibration)\.json\..+\.tmp")


def start_leftovers(out: Path) -> list[Path] | None:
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


def read_manifest(path: Path, out: Path) -> dict:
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


def cal_path(out: Path, recorded: str) -> Path:
    return Path(recorded) if Path(recorded).is_absolute() else out / recorded


def calibration_files(out: Path, man: dict, events: list[dict]) -> list[str]:
    """The calibration files the rounds are reduced with (absolute): the "calibrated" step's, or in an
    acquisition started before it, those adaptive.json lists (the white reference measured in it appended)."""
    cal = next((e for e in events if e["event"] == "calibrated"), None)
    recorded = cal["calibration"] if cal is not None else man["calibration"]
    return [str(cal_path(out, p).resolve()) for p in recorded]


# ------------------------------------------------------- the journal's events
def rounds_of(events: list[dict]) -> list[dict]:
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
    "planned": (("poses", lambda v: isinstance(v, int)), ("estimate_s", is_number)),
    "measured": (("rig_time_s", is_number), ("frames", lambda v: isinstance(v, int))),
    "fitted": (("family", lambda v: isinstance(v, str)), ("x", lambda v: isinstance(v, list)),
               ("predicted", is_number)),
    "stopped": (("why", lambda v: isinstance(v, str)),),
}
#: the step before each round step (a round is planned after the last one was fitted)
_PREV = {"planned": "fitted", "measured": "planned", "fitted": "measured"}


def read_events(path: Path) -> tuple[list[dict], bool]:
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


# ------------------------------------------------------------------ verifying
def table_digest(table) -> str:
    """The sha256 of a table's statistics (shape and every per-bin array, not its metadata, which names the
    files it came from): the same for a table rebuilt from the same frames, whichever npz bytes hold it."""
    h = hashlib.sha256(repr(tuple(table.shape)).encode())
    for a in (table.count, table.sum_w, table.sum_w2, table.mean, table.m2, table.var_num):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def file_sha(path: Path) -> str | None:
    return sha256_file(path) if path.is_file() else None


def table_ok(path: Path, sha: str | None, digest: str | None) -> bool:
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


def plan_ok(path: Path, planned: dict) -> bool:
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
        return planned.get("plan_digest") is not None and plan_digest(data) == planned["plan_digest"]
    except ValueError:
        return False


def plan_digest(data: bytes) -> str:
    """A plan's checksum without its ``created`` time: the same for a round planned again from the same files."""
    doc = json.loads(data)
    doc.pop("created", None)
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def run_problem(run: Path) -> str | None:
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


def temporaries(out: Path) -> list[Path]:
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


def json_or_none(path: Path):
    try:
        return json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None


# ------------------------------------------------------------------- rig time
def rig_time_spent(rounds: list[dict]) -> float:
    """The rig time the measured rounds took."""
    return sum(x["measured"]["rig_time_s"] for x in rounds)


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


def rig_time_counted(rounds: list[dict]) -> float:
    """The rig time the measured rounds took, as the decisions count it (counted_rig_time; a round journalled
    before it was counted: its clock)."""
    return sum(x["measured"].get("counted_s", x["measured"]["rig_time_s"]) for x in rounds)


def check_round_scene(rd: Path, run: Path, man: dict, k: int, notes: list[str]) -> None:
    """A round's scene (simulated rigs: the acquisition's, reseeded for the round) as its run recorded it
    (sha256 in the run's manifest): changed after the round, it is made again from the acquisition's scene
    when that gives it back, and refused otherwise (the fault campaign found a reseeded round-01/scene.toml
    kept without a word)."""
    recorded = ((json_or_none(run / "manifest.json") or {}).get("scene") or {})
    want = recorded.get("sha256") if isinstance(recorded, dict) else None
    path = rd / "scene.toml"
    if not man.get("scene") or want is None or file_sha(path) == want:
        return
    data = reseeded_bytes(Path(man["scene"]), k)
    if hashlib.sha256(data).hexdigest() != want:
        raise InputError(str(path), f"{'is missing' if not path.exists() else 'changed'} since round {k} was "
                         "measured with it, and the acquisition's scene no longer gives it back; restore it")
    atomic_write(path, data)
    notes.append(f"repaired {path}: made again from the acquisition's scene (checksum as its run recorded it)")
