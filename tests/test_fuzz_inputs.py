"""Fuzzed inputs to every ``gonio`` command that reads a file (issue 15, "keep the campaign"), and to the
commands added since — fit, export in every format, render, fly plans, adaptive acquisition, reduce --dask,
tradeoff, every calibrate kind — with their numbers and options too (issue 30).

Each strategy starts from a valid document of its kind (a bundled material, rig or
scene file; a plan, a calibration, a table and a run directory made once for the
module) and mutates it: a key deleted, a value replaced by a wrong type, NaN, ±inf,
a huge or negative number, an empty string or a nested list, the file truncated, or
its bytes replaced by non-UTF-8 or binary noise. The rule checked on every example:

* the exit status is 0 (some mutations leave a valid document) or 2, nothing else;
* with 2: exactly one line on standard error, no traceback, and nothing written
  (the output path does not exist and the example's folder holds what it held before);
* always: the input files are unchanged, no exception escapes ``main``, and
  ``acquire --dry-run`` creates nothing.

The CLI is called in-process (``gonio.cli.main.main``) for speed. Hypothesis runs
derandomized (deterministic in CI) without an example database.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import shutil
import tempfile
import tomllib
import traceback
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, reject, settings
from hypothesis import strategies as st

from gonio.cli.main import main
from tests.helpers import GONIO4_320

pytestmark = pytest.mark.slow

DATA = Path(str(files("gonio") / "data"))
MATERIALS = sorted((DATA / "materials").glob("*.toml"))
RIGS = sorted(p for p in (DATA / "rigs").glob("*.toml") if not p.name.endswith("-scene.toml"))
SCENES = sorted((DATA / "rigs").glob("*-scene.toml"))


_PHASES = [Phase.explicit, Phase.generate] if os.environ.get("GONIO_FUZZ_NO_SHRINK") else list(Phase)


def fuzz_settings(n: int):
    n *= int(os.environ.get("GONIO_FUZZ_SCALE", "1"))  # the fault campaign (benchmarks/fault_campaign.py) scales it
    return settings(max_examples=n, deadline=None, derandomize=True, database=None, phases=_PHASES,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                           HealthCheck.data_too_large, HealthCheck.filter_too_much])


# ----------------------------------------------------------------------------------------------
# running the CLI and checking the rule


def _snapshot(root: Path) -> dict[str, str]:
    """Every file under root (a file or a folder) with its content's hash; folders as 'dir'."""
    root = Path(root)
    if root.is_file():
        return {str(root): hashlib.sha256(root.read_bytes()).hexdigest()}
    out = {}
    for p in sorted(root.rglob("*")):
        out[str(p)] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


#: Bugs found and not yet fixed, each to be reproduced by a strict xfail at the end of this module:
#: (exception type, a gonio frame "file.py:function" its traceback passes through). An exception
#: matching one of these escaping ``main`` rejects the example instead of failing the fuzz test, so that
#: the fuzz tests keep guarding everything else; when the fix lands, delete the entry.
KNOWN_ESCAPES: set = set()  # every bug found so far is fixed; add (type, "file.py:function") to park one


class Escaped(str):
    """The traceback of an exception that escaped main, with its type and the gonio frames it went through."""

    kind: str
    frames: tuple[str, ...]

    @property
    def known(self) -> bool:
        return any(k in (self.kind, "*") and f in self.frames for k, f in KNOWN_ESCAPES)


def _escaped(e: BaseException) -> Escaped:
    status = Escaped("escaped: " + traceback.format_exc())
    status.kind = type(e).__name__
    frames = []
    for fr in traceback.extract_tb(e.__traceback__):
        parts = Path(fr.filename).parts
        if "gonio" in parts or "simulator" in parts or "drivers" in parts:
            frames.append(f"{Path(fr.filename).name}:{fr.name}")
    status.frames = tuple(frames)
    return status


class WorkStarted(BaseException):
    """Raised in place of a command's work (a fit, a capture, a rig opened) by the tests of the commands whose
    valid inputs would take minutes: reaching it means every input was accepted, so the rule checked is that a
    bad one is refused *before* the work. A BaseException, so that no ``except Exception`` swallows it."""


#: the status of an example whose inputs were all accepted and whose work then started (WorkStarted)
WORK = "work started"


def run_cli(argv: list[str]) -> tuple[object, str, str]:
    """(status, stdout, stderr); status is an :class:`Escaped` for an exception that escaped main, WORK for
    a :class:`WorkStarted`."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main([str(a) for a in argv])
        except SystemExit as e:  # argparse's usage error: exit 2 and one line, as any bad input
            status = e.code if e.code == 2 else f"SystemExit({e.code})"
        except WorkStarted:
            status = WORK
        except BaseException as e:  # noqa: BLE001 - an escaping exception is the failure being looked for
            status = _escaped(e)
    return status, out.getvalue(), err.getvalue()


def check(argv, *, workdir: Path, inputs, outputs, no_create: bool = False, document: bytes | None = None,
          allowed: tuple[str, ...] = (), known: bool = True):
    """Run ``gonio argv`` and assert the bad-input rule (module docstring). allowed: names of files a
    refused command may leave or rewrite (a run's ``.lock``, kept and rewritten with its holder by
    design: decision 0024); known=False: fail on
    the known bugs too (the reproductions)."""
    before_inputs = {}
    for p in inputs:
        before_inputs.update(_snapshot(p))
    before_dir = _snapshot(workdir)
    status, out, err = run_cli(argv)
    if known and isinstance(status, Escaped) and status.known:
        reject()
    context = f"gonio {' '.join(map(str, argv))}\nstatus: {status}\nstderr:\n{err}\nstdout (tail):\n{out[-2000:]}"
    if document is not None:
        context += f"\ndocument ({len(document)} bytes): {document[:1500]!r}"
    assert status in (0, 2, WORK), (f"escaped {getattr(status, 'kind', None)} via {getattr(status, 'frames', None)}\n"
                                    + context)
    assert "Traceback" not in err and "Traceback" not in out, context
    after_inputs = {}
    for p in inputs:
        after_inputs.update(_snapshot(p))
    assert after_inputs == before_inputs, "an input file changed\n" + context
    if no_create:
        for o in outputs:
            assert not Path(o).exists(), f"{o} created\n" + context
    if status == 2:
        lines = err.strip("\n").splitlines()
        assert len(lines) == 1, f"{len(lines)} lines on stderr\n" + context
        for o in outputs:
            assert not Path(o).exists(), f"{o} left behind\n" + context
        def kept(snap):
            return {k: v for k, v in snap.items() if Path(k).name not in allowed}
        assert kept(_snapshot(workdir)) == kept(before_dir), "files left behind\n" + context
    return status, out, err


# ----------------------------------------------------------------------------------------------
# mutations

BAD_VALUES = [
    "", "x", "\u00e9\u0000", -1, 0, 10**13, -(10**13), 1e308, -1e308, math.nan, math.inf, -math.inf,
    0.5, True, [], [[1, 2], [3]], [math.nan, math.nan, math.nan], {}, {"a": {"b": [1]}}, [1.0, "x", 2.0],
]
BAD_JSON_VALUES = BAD_VALUES + [None, 10**400, "NaN"]


def _paths(doc, prefix=()):
    out = [prefix] if prefix else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, prefix + (i,))
    return out


def _copy(doc):
    return json.loads(json.dumps(doc, allow_nan=True))


def _apply(doc, path, action, value):
    doc = _copy(doc)
    node = doc
    for k in path[:-1]:
        node = node[k]
    key = path[-1]
    if action == "delete":
        del node[key]
    elif action == "insert" and isinstance(node, dict):
        node["zz_unknown"] = value
    else:
        node[key] = value
    return doc


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def dumps_toml(doc: dict) -> bytes:
    return "\n".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in doc.items()).encode() + b"\n"


def dumps_json(doc) -> bytes:
    return json.dumps(doc, allow_nan=True, indent=1).encode()


def dumps_jsonl(lines: list) -> bytes:
    return b"".join(json.dumps(x, allow_nan=True).encode() + b"\n" for x in lines)


@st.composite
def byte_damage(draw, raw: bytes):
    """Truncated, emptied, non-UTF-8 or binary noise in place of part of the file."""
    kind = draw(st.sampled_from(["truncate", "empty", "latin1", "noise", "splice", "nul"]))
    if kind == "truncate":
        return raw[:draw(st.integers(1, max(1, len(raw) - 1)))]
    if kind == "empty":
        return b""
    if kind == "latin1":  # valid text, not UTF-8: an é in a string or comment
        i = draw(st.integers(0, len(raw)))
        return raw[:i] + b"# caf\xe9 \xff\xfe\n" + raw[i:] if raw[:i].endswith(b"\n") or i == 0 else \
            raw.replace(b'"', b'"\xe9', 1)
    if kind == "noise":
        return draw(st.binary(min_size=1, max_size=256))
    if kind == "nul":
        return raw.replace(b"\n", b"\x00\n", 1)
    i = draw(st.integers(0, len(raw)))
    j = draw(st.integers(i, min(len(raw), i + 64)))
    return raw[:i] + draw(st.binary(min_size=1, max_size=32)) + raw[j:]


@st.composite
def mutated(draw, raw: bytes, fmt: str):
    """A document of format fmt ('toml', 'json', 'jsonl') given as raw bytes, mutated."""
    if fmt == "toml":
        doc, dumps, bad = tomllib.loads(raw.decode()), dumps_toml, BAD_VALUES
    elif fmt == "json":
        doc, dumps, bad = json.loads(raw), dumps_json, BAD_JSON_VALUES
    else:
        doc = [json.loads(line) for line in raw.decode().splitlines() if line.strip()]
        dumps, bad = dumps_jsonl, BAD_JSON_VALUES
    how = draw(st.sampled_from(["tree", "tree", "tree", "bytes"]))
    if how == "bytes":
        return draw(byte_damage(raw))
    path = draw(st.sampled_from(_paths(doc)))
    action = draw(st.sampled_from(["delete", "replace", "replace", "insert"]))
    value = draw(st.sampled_from(bad))
    return dumps(_apply(doc, path, action, value))


def _npz_arrays(path: Path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@st.composite
def mutated_npz(draw, arrays: dict) -> bytes:
    how = draw(st.sampled_from(["array", "array", "array", "bytes"]))
    if how == "bytes":
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return draw(byte_damage(buf.getvalue()))
    a = dict(arrays)
    key = draw(st.sampled_from(sorted(a)))
    action = draw(st.sampled_from(["delete", "nan", "inf", "negative", "huge", "complex", "float", "string",
                                   "shape", "scalar", "empty", "zero_sum_w", "object"]))
    v = a[key]
    if action == "delete":
        del a[key]
    elif action == "nan" and v.dtype.kind == "f":
        v = v.copy()
        v.flat[draw(st.integers(0, v.size - 1))] = np.nan
        a[key] = v
    elif action == "inf" and v.dtype.kind == "f":
        a[key] = np.full_like(v, np.inf)
    elif action == "negative" and v.dtype.kind in "if":
        a[key] = -np.abs(v) - 1
    elif action == "huge":
        a[key] = np.array([10**13, 10**13, 10**13]) if key == "shape" else np.full(v.shape, 1e308)
    elif action == "complex" and v.dtype.kind in "if":
        a[key] = v.astype(complex) + 1j
    elif action == "float" and v.dtype.kind == "i":
        a[key] = v.astype(float) + 0.5
    elif action == "string":
        a[key] = np.array("x")
    elif action == "shape":
        a[key] = v.reshape(-1)[: max(0, v.size - 3)] if v.ndim else np.array([v, v])
    elif action == "scalar":
        a[key] = np.array(7)
    elif action == "empty":
        a[key] = np.zeros((0,), dtype=v.dtype)
    elif action == "zero_sum_w" and "sum_w" in a:
        a["sum_w"] = np.zeros_like(a["sum_w"])
    elif action == "object":
        a[key] = np.array([1, "x"], dtype=object)
    else:
        a[key] = np.array([[1, 2], [3, 4]])
    buf = io.BytesIO()
    np.savez(buf, **a)
    return buf.getvalue()


@st.composite
def mutated_csv(draw, raw: bytes) -> bytes:
    lines = raw.split(b"\n")
    how = draw(st.sampled_from(["bytes", "cell", "cell", "drop_header", "drop_rows", "extra_col"]))
    if how == "bytes":
        return draw(byte_damage(raw))
    if how == "drop_header":
        return b"\n".join(x for x in lines if not x.startswith(b"#"))
    if how == "drop_rows":
        return b"\n".join(lines[: draw(st.integers(0, len(lines)))])
    i = draw(st.integers(0, min(len(lines) - 1, 40)))
    cells = lines[i].split(b",")
    if how == "extra_col":
        lines[i] = lines[i] + b",1"
    else:
        j = draw(st.integers(0, max(0, len(cells) - 1)))
        cells[j] = draw(st.sampled_from([b"", b"nan", b"inf", b"-1", b"1e308", b"x", b"99999", b"\xff", b"0.5",
                                         b"9x9x18", b"-9x9x18", b"0x0x0", b"100000x100000x100000"]))
        lines[i] = b",".join(cells)
    return b"\n".join(lines)


# ----------------------------------------------------------------------------------------------
# the valid documents, made once


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz-assets")
    made = [
        ["plan", "--rig", GONIO4_320, "--stride", "60,60,90", "-o", d / "plan.json"],
        ["calibrate", "white-reference", "--rig", GONIO4_320, "--albedo", "0.98", "-o", d / "cal.json"],
        ["table", "analytic", "--material", "gold-ggx", "--resolution", "9,9,18", "-o", d / "t.npz"],
        ["table", "convert", d / "t.npz", d / "t.csv"],
        ["acquire", "--rig", GONIO4_320, "--plan", d / "plan.json", "--out", d / "run", "--quiet"],
        ["plan", "--rig", GONIO4_320, "--fly", "--stride", "60,60,90", "-o", d / "fly.json"],
        ["calibrate", "camera", "--rig", GONIO4_320, "-o", d / "camera.json"],
        ["calibrate", "pose", "--rig", GONIO4_320, "--camera", d / "camera.json", "-o", d / "pose.json"],
    ]
    for argv in made:
        status, _, err = run_cli(argv)
        assert status == 0, (argv, status, err)
    return d


def _workdir() -> Path:
    return Path(tempfile.mkdtemp(prefix="gonio-fuzz-"))


@contextlib.contextmanager
def example_dir():
    d = _workdir()
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _write(d: Path, name: str, data: bytes) -> Path:
    p = d / name
    p.write_bytes(data)
    return p


def _raw_docs(paths):
    return [(p.name, p.read_bytes()) for p in paths]


def toml_docs(paths):
    return st.sampled_from(_raw_docs(paths)).flatmap(
        lambda nd: mutated(nd[1], "toml").map(lambda b, n=nd[0]: (n, b)))


# ----------------------------------------------------------------------------------------------
# materials: table analytic --material F, compare T --material F


@fuzz_settings(25)
@given(doc=toml_docs(MATERIALS))
def test_table_analytic_material(assets, doc):
    name, data = doc
    with example_dir() as d:
        f = _write(d, name, data)
        out = d / "out.npz"
        check(["table", "analytic", "--material", f, "--resolution", "5,5,10", "-o", out],
              workdir=d, inputs=[f], outputs=[out], document=data)


@fuzz_settings(15)
@given(doc=toml_docs(MATERIALS))
def test_compare_material(assets, doc):
    name, data = doc
    with example_dir() as d:
        f = _write(d, name, data)
        js = d / "cmp.json"
        check(["compare", assets / "t.npz", "--material", f, "--json", js],
              workdir=d, inputs=[f, assets / "t.npz"], outputs=[js], document=data)


# ----------------------------------------------------------------------------------------------
# rigs: plan --rig F


@fuzz_settings(30)
@given(doc=toml_docs(RIGS))
def test_plan_rig(assets, doc):
    name, data = doc
    with example_dir() as d:
        f = _write(d, name, data)
        for p in SCENES:  # the rig names its scene beside it
            shutil.copy(p, d / p.name)
        out = d / "plan.json"
        check(["plan", "--rig", f, "--stride", "60,60,90", "-o", out],
              workdir=d, inputs=[f], outputs=[out], document=data)


# ----------------------------------------------------------------------------------------------
# scenes: capture --rig sim:gonio4 --scene F


@fuzz_settings(25)
@given(doc=toml_docs(SCENES))
def test_capture_scene(assets, doc):
    name, data = doc
    with example_dir() as d:
        f = _write(d, name, data)
        out = d / "frame.dng"
        png = d / "frame.png"
        rig = "sim:sphere" if name.startswith("sphere") else GONIO4_320  # each scene names its rig
        check(["capture", "--rig", rig, "--scene", f, "--exposure", "0.01", "-o", out, "--png", png],
              workdir=d, inputs=[f], outputs=[out, png], document=data)


GONIO4_SCENES = [p for p in SCENES if p.name.startswith("gonio4")]


@fuzz_settings(20)
@given(doc=toml_docs(GONIO4_SCENES), dry=st.booleans())
def test_acquire_scene(assets, doc, dry):
    name, data = doc
    with example_dir() as d:
        f = _write(d, name, data)
        out = d / "run"
        check(["acquire", "--rig", GONIO4_320, "--plan", assets / "plan.json", "--scene", f, "--out", out,
               "--quiet"] + (["--dry-run"] if dry else []),
              workdir=d, inputs=[f, assets / "plan.json"], outputs=[out], no_create=dry, document=data)


@fuzz_settings(15)
@given(doc=toml_docs(GONIO4_SCENES))
def test_calibrate_white_reference_scene(assets, doc):
    name, data = doc
    with example_dir() as d:
        f = _write(d, name, data)
        out = d / "cal.json"
        check(["calibrate", "white-reference", "--rig", GONIO4_320, "--scene", f, "-o", out],
              workdir=d, inputs=[f], outputs=[out, d / "cal.frames", d / "cal-scene.toml"], document=data)


# ----------------------------------------------------------------------------------------------
# plans: plan --show F, acquire --plan F (--dry-run and a real run)


@fuzz_settings(25)
@given(data=st.data())
def test_plan_show(assets, data):
    doc = data.draw(mutated((assets / "plan.json").read_bytes(), "json"))
    with example_dir() as d:
        f = _write(d, "plan.json", doc)
        check(["plan", "--show", f], workdir=d, inputs=[f], outputs=[], document=doc)


@fuzz_settings(30)
@given(data=st.data())
def test_acquire_plan_dry_run(assets, data):
    doc = data.draw(mutated((assets / "plan.json").read_bytes(), "json"))
    with example_dir() as d:
        f = _write(d, "plan.json", doc)
        out = d / "run"
        check(["acquire", "--rig", GONIO4_320, "--plan", f, "--out", out, "--dry-run", "--quiet"],
              workdir=d, inputs=[f], outputs=[out], no_create=True, document=doc)


@fuzz_settings(25)
@given(data=st.data())
def test_acquire_plan(assets, data):
    doc = data.draw(mutated((assets / "plan.json").read_bytes(), "json"))
    with example_dir() as d:
        f = _write(d, "plan.json", doc)
        out = d / "run"
        check(["acquire", "--rig", GONIO4_320, "--plan", f, "--out", out, "--quiet"],
              workdir=d, inputs=[f], outputs=[out], document=doc)


# ----------------------------------------------------------------------------------------------
# calibrations: calibrate show F, acquire --calibration F --dry-run


@fuzz_settings(25)
@given(data=st.data())
def test_calibrate_show(assets, data):
    doc = data.draw(mutated((assets / "cal.json").read_bytes(), "json"))
    with example_dir() as d:
        f = _write(d, "cal.json", doc)
        check(["calibrate", "show", f], workdir=d, inputs=[f], outputs=[], document=doc)


@fuzz_settings(20)
@given(data=st.data())
def test_acquire_calibration_dry_run(assets, data):
    doc = data.draw(mutated((assets / "cal.json").read_bytes(), "json"))
    with example_dir() as d:
        f = _write(d, "cal.json", doc)
        out = d / "run"
        check(["acquire", "--rig", GONIO4_320, "--plan", assets / "plan.json", "--calibration", f,
               "--out", out, "--dry-run", "--quiet"],
              workdir=d, inputs=[f, assets / "plan.json"], outputs=[out], no_create=True, document=doc)


# ----------------------------------------------------------------------------------------------
# tables: table info F, table convert F OUT, compare F --material M


@fuzz_settings(30)
@given(data=st.data())
def test_table_info_npz(assets, data):
    doc = data.draw(mutated_npz(_npz_arrays(assets / "t.npz")))
    with example_dir() as d:
        f = _write(d, "t.npz", doc)
        check(["table", "info", f], workdir=d, inputs=[f], outputs=[], document=doc)


@fuzz_settings(20)
@given(data=st.data())
def test_table_info_csv(assets, data):
    doc = data.draw(mutated_csv((assets / "t.csv").read_bytes()))
    with example_dir() as d:
        f = _write(d, "t.csv", doc)
        check(["table", "info", f], workdir=d, inputs=[f], outputs=[], document=doc)


@fuzz_settings(25)
@given(data=st.data(), ext=st.sampled_from([".npz", ".csv", ".binary"]))
def test_table_convert(assets, data, ext):
    src = data.draw(st.sampled_from(["npz", "csv"]))
    if src == "npz":
        doc = data.draw(mutated_npz(_npz_arrays(assets / "t.npz")))
    else:
        doc = data.draw(mutated_csv((assets / "t.csv").read_bytes()))
    with example_dir() as d:
        f = _write(d, "in." + src, doc)
        out = d / ("out" + ext)
        check(["table", "convert", f, out], workdir=d, inputs=[f], outputs=[out], document=doc)


@fuzz_settings(15)
@given(data=st.data())
def test_compare_table(assets, data):
    doc = data.draw(mutated_npz(_npz_arrays(assets / "t.npz")))
    with example_dir() as d:
        f = _write(d, "t.npz", doc)
        js = d / "cmp.json"
        check(["compare", f, "--material", "gold-ggx", "--json", js],
              workdir=d, inputs=[f], outputs=[js], document=doc)


# ----------------------------------------------------------------------------------------------
# run files: reduce RUN -o OUT with a mutated manifest.json / journal.jsonl / calibration


def _reduce(assets, name: str, doc: bytes, cal: Path | None = None):
    with example_dir() as d:
        run = d / "run"
        shutil.copytree(assets / "run", run)
        if name == "cal.json":
            cal = _write(d, "cal.json", doc)
        else:
            (run / name).write_bytes(doc)
            cal = assets / "cal.json"
        out = d / "table.binary"  # the smallest writer: a MERL-size .npz costs 0.5 s an example
        check(["reduce", run, "-o", out, "--calibration", cal, "--quiet"],
              workdir=d, inputs=[run, cal], outputs=[out], document=doc)


@fuzz_settings(10)
@given(data=st.data())
def test_reduce_manifest(assets, data):
    _reduce(assets, "manifest.json", data.draw(mutated((assets / "run" / "manifest.json").read_bytes(), "json")))


@fuzz_settings(10)
@given(data=st.data())
def test_reduce_journal(assets, data):
    _reduce(assets, "journal.jsonl", data.draw(mutated((assets / "run" / "journal.jsonl").read_bytes(), "jsonl")))


@fuzz_settings(8)
@given(data=st.data())
def test_reduce_calibration(assets, data):
    _reduce(assets, "cal.json", data.draw(mutated((assets / "cal.json").read_bytes(), "json")))


@fuzz_settings(15)
@given(data=st.data(), name=st.sampled_from(["manifest.json", "journal.jsonl"]))
def test_acquire_resume_run_files(assets, data, name):
    raw = (assets / "run" / name).read_bytes()
    doc = data.draw(mutated(raw, "json" if name.endswith(".json") else "jsonl"))
    with example_dir() as d:
        run = d / "run"
        shutil.copytree(assets / "run", run)
        (run / name).write_bytes(doc)
        check(["acquire", "--rig", GONIO4_320, "--plan", run / "plan.json", "--out", run, "--resume", "--quiet"],
              workdir=d, inputs=[], outputs=[], allowed=(".lock",), document=doc)


# ----------------------------------------------------------------------------------------------
# the commands added since (issue 30): fit, export (every format), render, fly plans, adaptive acquisition,
# reduce --dask, tradeoff and every calibrate kind. A command whose valid inputs would take minutes has its work
# replaced by WorkStarted: an example then either is refused (2, nothing written) or reaches the work.

#: option values a user may type by mistake: not numbers, NaN and the infinities, zero, negative, huge, tiny
BAD_NUMBERS = ["x", "", "nan", "-nan", "inf", "-inf", "0", "-0", "-1", "1e308", "-1e308", "1e-308", "1e400", "0x10",
               "1,2", "2.5", "100000000"]


def _start_work(monkeypatch, *targets):
    """Replace each (module, attribute) by a function raising WorkStarted."""
    import importlib

    def started(*_a, **_k):
        raise WorkStarted()

    for mod, attr in targets:
        monkeypatch.setattr(importlib.import_module(mod), attr, started)


def _no_rig(monkeypatch):
    """Opening the simulated rig is the start of a capture's work (every calibrate kind, acquire, tradeoff)."""
    _start_work(monkeypatch, ("simulator.backend", "create"))


@st.composite
def a_table(draw, assets):
    src = draw(st.sampled_from(["npz", "csv", "good"]))
    if src == "good":
        return "t.npz", (assets / "t.npz").read_bytes()
    if src == "npz":
        return "t.npz", draw(mutated_npz(_npz_arrays(assets / "t.npz")))
    return "t.csv", draw(mutated_csv((assets / "t.csv").read_bytes()))


@fuzz_settings(20)
@given(data=st.data())
def test_fit(assets, data, monkeypatch):
    _start_work(monkeypatch, ("gonio.cli.fit", "fit_table"), ("gonio.cli.fit", "compare_families"))
    name, doc = data.draw(a_table(assets))
    extra = data.draw(st.lists(st.sampled_from([
        ["--cutoff-deg", data.draw(st.sampled_from(BAD_NUMBERS + ["80"]))],
        ["--bound", data.draw(st.sampled_from(["alpha=0:1", "alpha=1:0", "alpha=nan:1", "alpha=-1:inf", "foo=0:1",
                                               "alpha=", "alpha", "=0:1", "alpha=0:1:2", "eta=0.5:0.4",
                                               "diffuse=0:1"]))],
        ["--lobes", "2"], ["--metric", "chi2"], ["--channels", "luminance"], ["--truth", "gold-ggxx"],
        ["--out", "pics"], ["--compare"], ["--model", "ggx-nothing"], ["--model", "beckmann-conductor+diffuse"],
    ]), max_size=3))
    with example_dir() as d:
        f = _write(d, name, doc)
        argv = ["fit", f, "--model", "ggx-conductor", "-o", d / "f.toml"]
        for opt, *value in extra:
            argv += [opt] + [str(d / v) if opt == "--out" else v for v in value]
        check(argv, workdir=d, inputs=[f], outputs=[d / "f.toml", d / "pics"], document=doc)


@fuzz_settings(20)
@given(doc=toml_docs(MATERIALS), fmt=st.sampled_from(["mitsuba", "mitsuba-dict", "pbrt", "rgl-bsdf"]),
       extra=st.sampled_from([[], ["--rgb"], ["--grid", "2,3"], ["--fill", "nearest"], ["--grid", "2,2"]]))
def test_export_material(assets, doc, fmt, extra):
    from gonio.cli.export import SUFFIX

    name, data = doc
    if fmt == "rgl-bsdf" and "--grid" not in extra:
        extra = extra + ["--grid", "2,3"]  # the smallest file: the default grid takes seconds
    with example_dir() as d:
        f = _write(d, name, data)
        out = d / ("out" + SUFFIX[fmt])
        check(["export", f, "--format", fmt, "-o", out, *extra], workdir=d, inputs=[f], outputs=[out], document=data)


@fuzz_settings(20)
@given(data=st.data(), fmt=st.sampled_from(["merl", "npz", "csv", "rgl-bsdf"]),
       extra=st.sampled_from([[], ["--fill", "nearest"], ["--fill", "layer"], ["--rgb"], ["--grid", "2,3"]]))
def test_export_table(assets, data, fmt, extra):
    name, doc = data.draw(a_table(assets))
    ext = {"merl": ".binary", "npz": ".npz", "csv": ".csv", "rgl-bsdf": ".bsdf"}[fmt]
    if fmt == "rgl-bsdf" and "--grid" not in extra:
        extra = extra + ["--grid", "2,3"]
    with example_dir() as d:
        f = _write(d, name, doc)
        out = d / ("out" + ext)
        check(["export", f, "--format", fmt, "-o", out, *extra], workdir=d, inputs=[f],
              outputs=[out, Path(str(out) + ".filled.npz")], document=doc)


@fuzz_settings(20)
@given(data=st.data())
def test_render(assets, data):
    what = data.draw(st.sampled_from(["material", "table", "options"]))
    extra = data.draw(st.lists(st.sampled_from([["--scale"], ["--size"], ["--spp"]]), max_size=2))
    with example_dir() as d:
        if what == "material":
            name, doc = data.draw(toml_docs(MATERIALS))
        elif what == "table":
            name, doc = data.draw(a_table(assets))
        else:
            name, doc = "gold.toml", (DATA / "materials" / "gold-ggx.toml").read_bytes()
        f = _write(d, name, doc)
        argv = ["render", f, "--renderer", "preview", "-o", d / "s.png", "--fill", "nearest"] if what == "table" \
            else ["render", f, "--renderer", "preview", "-o", d / "s.png"]
        sizes = {"--size": "16"}
        for (opt,) in extra:
            sizes[opt] = data.draw(st.sampled_from(BAD_NUMBERS + ["16", "1"]))
        for opt, v in sizes.items():
            argv += [opt, v]
        check(argv, workdir=d, inputs=[f], outputs=[d / "s.png"], document=doc)


@fuzz_settings(20)
@given(data=st.data(), command=st.sampled_from(["show", "dry-run"]))
def test_fly_plan(assets, data, command):
    doc = data.draw(mutated((assets / "fly.json").read_bytes(), "json"))
    with example_dir() as d:
        f = _write(d, "fly.json", doc)
        out = d / "run"
        argv = (["plan", "--show", f] if command == "show" else
                ["acquire", "--rig", GONIO4_320, "--plan", f, "--out", out, "--dry-run", "--quiet"])
        check(argv, workdir=d, inputs=[f], outputs=[out], no_create=True, document=doc)


@fuzz_settings(25)
@given(data=st.data())
def test_acquire_adaptive(assets, data, monkeypatch):
    _no_rig(monkeypatch)
    opts = {"--target-error": "0.05", "--budget": "60", "--min-gain": "0.05"}
    for opt in data.draw(st.lists(st.sampled_from(sorted(opts)), min_size=1, max_size=2, unique=True)):
        opts[opt] = data.draw(st.sampled_from(BAD_NUMBERS))
    extra = data.draw(st.sampled_from([[], ["--model", "ggx-nothing"], ["--model", "ggx-conductor"], ["--resume"],
                                       ["--plan", "p.json"], ["--dry-run"], ["--calibration", "cal.json"]]))
    with example_dir() as d:
        cal = _write(d, "cal.json", data.draw(mutated((assets / "cal.json").read_bytes(), "json")))
        argv = ["acquire", "--adaptive", "--rig", GONIO4_320, "--out", d / "ad", "--quiet"]
        for k, v in opts.items():
            argv += [k, v]
        argv += [str(d / e) if e.endswith(".json") else e for e in extra]
        check(argv, workdir=d, inputs=[cal], outputs=[d / "ad"], allowed=(".lock",))


@fuzz_settings(4)  # a LocalCluster an example (3 s)
@given(data=st.data())
def test_reduce_dask(assets, data):
    name = data.draw(st.sampled_from(["manifest.json", "journal.jsonl"]))
    raw = (assets / "run" / name).read_bytes()
    doc = data.draw(mutated(raw, "json" if name.endswith(".json") else "jsonl"))
    with example_dir() as d:
        run = d / "run"
        shutil.copytree(assets / "run", run)
        (run / name).write_bytes(doc)
        out = d / "table.binary"
        check(["reduce", run, "-o", out, "--calibration", assets / "cal.json", "--quiet", "--dask"],
              workdir=d, inputs=[run], outputs=[out], document=doc)


@fuzz_settings(15)
@given(doc=toml_docs(MATERIALS), out=st.sampled_from(["new", "file", "nested/new"]))
def test_tradeoff(assets, doc, out, monkeypatch):
    _no_rig(monkeypatch)
    name, data = doc
    with example_dir() as d:
        f = _write(d, name, data)
        (d / "file").write_text("mine")
        check(["tradeoff", "--rig", "sim:gonio4", "--material", f, "--out", d / out, "--quiet"], workdir=d,
              inputs=[f, d / "file"], outputs=[] if out == "file" else [d / out], document=data)


CALIBRATE_OPTIONS = {
    "white-reference": ["--albedo"],
    "radiometric": ["--albedo", "--exposure", "--gain", "--warmup-timeout", "--warmup-tolerance",
                    "--linearity-tolerance"],
    "camera": ["--distance-tolerance-mm", "--board-square-mm", "--board-marker-mm", "--board-squares"],
    "pose": ["--board-square-mm", "--board-marker-mm", "--board-squares"],
    "light": [],
}


@fuzz_settings(40)
@given(data=st.data(), kind=st.sampled_from(sorted(CALIBRATE_OPTIONS)))
def test_calibrate(assets, data, kind, monkeypatch):
    """Every calibrate kind, its numbers and the calibrations it reads (--camera, --pose) mutated."""
    _no_rig(monkeypatch)
    with example_dir() as d:
        argv = ["calibrate", kind, "--rig", GONIO4_320, "-o", d / "c.json"]
        for opt in data.draw(st.lists(st.sampled_from(CALIBRATE_OPTIONS[kind] or ["-"]), max_size=2, unique=True)):
            if opt != "-":
                argv += [opt, data.draw(st.sampled_from(BAD_NUMBERS + ["5,5", "100000,100000", "3,x"]))]
        inputs = []
        if kind in ("radiometric", "pose", "light"):
            src = data.draw(st.sampled_from(["camera.json", "pose.json", "cal.json"]))
            f = _write(d, "in-" + src, data.draw(mutated((assets / src).read_bytes(), "json")))
            argv += [data.draw(st.sampled_from(["--camera", "--pose"]) if kind != "pose" else st.just("--camera")), f]
            inputs.append(f)
        check(argv, workdir=d, inputs=inputs, outputs=[d / "c.json", d / "c.frames", d / "c-scene.toml"])


# ----------------------------------------------------------------------------------------------
# the bugs this module found, each reproduced exactly and fixed (they ran as strict xfails until the
# fixes landed): they stay as regression tests, and the fuzz tests above check the same cases again

#: a JSON integer literal beyond a float's range: json reads it as a Python int, and math.isfinite
#: (or isnan) of it raises OverflowError instead of returning False
HUGE_INT = "1" + "0" * 400


def _json_with_huge(path: Path, key: str) -> bytes:
    """path's JSON with the first number of ``key`` (a number or a list of numbers) made HUGE_INT."""
    doc = json.loads(path.read_bytes())
    marker = -123456.25
    node, stack = None, [doc]
    while stack:  # the first dict holding key
        n = stack.pop(0)
        if isinstance(n, dict):
            if key in n:
                node = n
                break
            stack += list(n.values())
        elif isinstance(n, list):
            stack += n
    if isinstance(node[key], list):
        node[key][0] = marker
    else:
        node[key] = marker
    return json.dumps(doc, indent=1).replace(repr(marker), HUGE_INT).encode()


@pytest.mark.parametrize("command", ["plan --show", "acquire --dry-run"])
def test_known_plan_huge_integer(assets, command):
    doc = _json_with_huge(assets / "plan.json", "exposing_s")
    with example_dir() as d:
        f = _write(d, "plan.json", doc)
        out = d / "run"
        argv = (["plan", "--show", f] if command == "plan --show" else
                ["acquire", "--rig", GONIO4_320, "--plan", f, "--out", out, "--dry-run"])
        status, _, err = check(argv, workdir=d, inputs=[f], outputs=[out], no_create=True, document=doc, known=False)
        assert status == 2, err


@pytest.mark.parametrize("command", ["calibrate show", "acquire --calibration --dry-run", "reduce --calibration"])
def test_known_calibration_huge_integer(assets, command):
    doc = _json_with_huge(assets / "cal.json", "k_rgb")
    with example_dir() as d:
        f = _write(d, "cal.json", doc)
        out = d / "out"
        argv = {"calibrate show": ["calibrate", "show", f],
                "acquire --calibration --dry-run": ["acquire", "--rig", GONIO4_320, "--plan", assets / "plan.json",
                                                    "--calibration", f, "--out", out, "--dry-run"],
                "reduce --calibration": ["reduce", assets / "run", "-o", d / "t.binary", "--calibration", f]}[command]
        status, _, err = check(argv, workdir=d, inputs=[f, assets / "run"], outputs=[out, d / "t.binary"],
                               no_create=True, document=doc, known=False)
        assert status == 2, err


def _damaged_npz(path: Path, how: str) -> bytes:
    """The .npz with the local header of its second member renamed ('header': zipfile.BadZipFile "Bad magic
    number for file header") or 16 bytes of its 'count' member's compressed data overwritten with 0xff
    ('data': zlib.error, or BadZipFile "Bad CRC-32"). The central directory is intact, so np.load and
    its file list succeed and the damage shows only when read_npz reads the member."""
    import zipfile

    raw = bytearray(path.read_bytes())
    infos = zipfile.ZipFile(io.BytesIO(bytes(raw))).infolist()
    if how == "header":
        at = infos[1].header_offset
        raw[at:at + 4] = b"PK\x00\x00"
    else:
        info = next(i for i in infos if i.filename == "count.npy")
        at = info.header_offset
        name_len = int.from_bytes(raw[at + 26:at + 28], "little")
        extra_len = int.from_bytes(raw[at + 28:at + 30], "little")
        data = at + 30 + name_len + extra_len
        raw[data + 8:data + 24] = b"\xff" * 16
    return bytes(raw)


@pytest.mark.parametrize("how", ["header", "data"])
@pytest.mark.parametrize("command", ["table info", "table convert", "compare"])
def test_known_npz_damaged_member(assets, command, how):
    doc = _damaged_npz(assets / "t.npz", how)
    with example_dir() as d:
        f = _write(d, "t.npz", doc)
        out = d / "out.csv"
        argv = {"table info": ["table", "info", f], "table convert": ["table", "convert", f, out],
                "compare": ["compare", f, "--material", "gold-ggx", "--json", d / "c.json"]}[command]
        status, _, err = check(argv, workdir=d, inputs=[f], outputs=[out, d / "c.json"], document=doc, known=False)
        assert status == 2, err


def test_known_white_reference_scene_empty_table(assets):
    raw = (DATA / "rigs" / "gonio4-scene.toml").read_text()
    doc = raw.replace("[effects.shot_noise]\n", "[effects.shot_noise]\nfoo = {}\n").encode()
    assert doc != raw.encode()
    with example_dir() as d:
        f = _write(d, "scene.toml", doc)
        out = d / "cal.json"
        status, _, err = check(["calibrate", "white-reference", "--rig", GONIO4_320, "--scene", f, "-o", out],
                               workdir=d, inputs=[f], outputs=[out], document=doc, known=False)
        assert status == 2, err


@pytest.mark.parametrize("damage", ["scene-string", "top-level-scalar"])
def test_known_white_reference_scene_not_a_table(assets, damage):
    doc = tomllib.loads((DATA / "rigs" / "gonio4-scene.toml").read_text())
    if damage == "scene-string":
        doc["scene"] = ""
    else:  # an unknown top-level key that is not a table: dumps_toml ('str' object has no attribute 'items')
        doc = {"zz_unknown": "", **doc}
    data = dumps_toml(doc)
    with example_dir() as d:
        f = _write(d, "scene.toml", data)
        out = d / "cal.json"
        status, _, err = check(["calibrate", "white-reference", "--rig", GONIO4_320, "--scene", f, "-o", out],
                               workdir=d, inputs=[f], outputs=[out], document=data, known=False)
        assert status == 2, err
