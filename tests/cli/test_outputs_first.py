"""Every command checks every output before the work (issue 30, items 1 and 2; gonio.base.outputs).

For each command that writes, and each place it cannot write — a folder that does not exist, a folder where
the file goes (a file where a folder goes), a file where a folder lies on the way, a folder that is not
writable — the command exits 2 with one line on standard error naming the path, writes nothing, and never
starts its work: the work function is replaced by one that fails the test if it is called (``gonio fit -o
ro/f.toml`` fitted for 11 s and then printed an OSError traceback; ``reduce`` did so after the whole
reduction; ``fit -o f.toml --out ro/pics`` left f.toml behind).

A folder that is not writable is simulated by denying ``os.access`` for it (the test runs as root in CI,
which writes through any mode); one case runs on a real read-only file system in a mount namespace where
the machine allows one.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from gonio.cli.main import main
from tests.helpers import GONIO4_320

pytestmark = pytest.mark.timeout(60)


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    """A small analytic table, a six-pose plan, a white reference and the run it was measured with."""
    d = tmp_path_factory.mktemp("assets")
    quiet = ["--quiet"]
    assert main(["table", "analytic", "-m", "gold-ggx", "--resolution", "8,8,16", "-o", str(d / "t.npz")]) == 0
    assert main(["plan", "--rig", GONIO4_320, "--stride", "45,45,90", "-o", str(d / "p.json")]) == 0
    assert main(["calibrate", "white-reference", "--rig", GONIO4_320, "-o", str(d / "w.json")]) == 0
    assert main(["acquire", "--rig", GONIO4_320, "--plan", str(d / "p.json"), "--out", str(d / "run"),
                 "--calibration", str(d / "w.json"), *quiet]) == 0
    return d


def _never(*_a, **_k):
    raise AssertionError("the work started before the outputs were checked")


# (name, argv with {out}, the output's kind ("file" or "folder"), its suffix, what to replace by _never)
COMMANDS = [
    ("fit -o", ["fit", "{t}", "--model", "ggx-conductor", "-o", "{out}"], "file", ".toml",
     [("gonio.cli.fit", "fit_table")]),
    ("fit --out", ["fit", "{t}", "--model", "ggx-conductor", "-o", "{ok}/f.toml", "--out", "{out}"], "folder", "",
     [("gonio.cli.fit", "fit_table")]),
    ("fit --compare --out", ["fit", "{t}", "--compare", "--out", "{out}"], "folder", "",
     [("gonio.cli.fit", "compare_families")]),
    ("plan -o", ["plan", "--rig", GONIO4_320, "--stride", "45,45,90", "-o", "{out}"], "file", ".json",
     [("gonio.cli.run", "make_plan")]),
    ("plan --fly -o", ["plan", "--rig", GONIO4_320, "--fly", "--stride", "45,45,90", "-o", "{out}"], "file", ".json",
     [("gonio.cli.run", "make_plan")]),
    ("render -o", ["render", "gold-ggx", "--renderer", "preview", "--size", "16", "-o", "{out}"], "file", ".png",
     [("gonio.studies.fitplots", "render_sphere"), ("gonio.studies.render", "render_mitsuba")]),
    ("table analytic -o", ["table", "analytic", "-m", "gold-ggx", "--resolution", "4,4,8", "-o", "{out}"], "file",
     ".npz", [("gonio.physics.table.core:BRDFTable", "from_material")]),
    ("table convert", ["table", "convert", "{t}", "{out}"], "file", ".csv", [("gonio.cli.table", "read_any_table")]),
    ("reduce -o", ["reduce", "{run}", "--calibration", "{w}", "--quiet", "-o", "{out}"], "file", ".npz",
     [("gonio.reduction.reducer", "reduce_run")]),
    ("reduce --dask -o", ["reduce", "{run}", "--calibration", "{w}", "--quiet", "--dask", "-o", "{out}"], "file",
     ".npz", [("gonio.reduction.distributed", "client_for")]),
    ("export -o", ["export", "{t}", "--format", "csv", "-o", "{out}"], "file", ".csv",
     [("gonio.cli.measure", "read_any_table")]),
    ("export rgl-bsdf -o", ["export", "gold-ggx", "--format", "rgl-bsdf", "--grid", "2,3", "-o", "{out}"], "file",
     ".bsdf", [("gonio.cli.export", "write_bsdf")]),
    ("export mitsuba -o", ["export", "gold-ggx", "--format", "mitsuba", "-o", "{out}"], "file", ".xml",
     [("gonio.cli.export", "mitsuba_xml")]),
    ("compare --json", ["compare", "{t}", "--material", "gold-ggx", "--json", "{out}"], "file", ".json",
     [("gonio.cli.measure", "compare")]),
    ("capture -o", ["capture", "--rig", GONIO4_320, "--exposure", "0.01", "-o", "{out}"], "file", ".dng",
     [("gonio.cli.capture", "open_rig")]),
    ("calibrate white-reference -o", ["calibrate", "white-reference", "--rig", GONIO4_320, "-o", "{out}"], "file",
     ".json", [("gonio.calibration.white", "measure_white_reference")]),
    ("calibrate radiometric -o", ["calibrate", "radiometric", "--rig", GONIO4_320, "-o", "{out}"], "file", ".json",
     [("gonio.calibration.radiometric", "radiometric")]),
    ("calibrate camera -o", ["calibrate", "camera", "--rig", GONIO4_320, "-o", "{out}"], "file", ".json",
     [("gonio.calibration.camera", "calibrate_camera")]),
    ("tradeoff --out", ["tradeoff", "--rig", "sim:gonio4", "--material", "gold-ggx", "--out", "{out}"], "folder", "",
     [("gonio.studies.tradeoff", "run_tradeoff")]),
    ("demo --out", ["demo", "--rig", GONIO4_320, "--quick", "--out", "{out}"], "folder", "",
     [("gonio.studies.demo", "run_demo")]),
    ("acquire --out", ["acquire", "--rig", GONIO4_320, "--plan", "{p}", "--out", "{out}", "--quiet"], "folder", "",
     [("simulator.backend", "create")]),
    ("acquire --dry-run --out", ["acquire", "--rig", GONIO4_320, "--plan", "{p}", "--out", "{out}", "--dry-run"],
     "folder", "", []),
    ("acquire --reduce", ["acquire", "--rig", GONIO4_320, "--plan", "{p}", "--out", "{ok}/run", "--calibration",
                          "{w}", "--reduce", "{out}", "--quiet"], "file", ".npz", [("simulator.backend", "create")]),
    ("acquire --adaptive --out", ["acquire", "--adaptive", "--rig", GONIO4_320, "--target-error", "0.05", "--out",
                                  "{out}", "--quiet"], "folder", "", [("simulator.backend", "create")]),
    ("reduce RUN RUN2 -o DIR", ["reduce", "{run}", "{run2}", "--calibration", "{w}", "--quiet", "-o", "{out}"],
     "folder", "", [("gonio.reduction.reducer", "reduce_run")]),
]

PLACES = ["missing folder", "a folder in its place", "a file on its way", "not writable"]


def _target(spec: str):
    """A module ("gonio.cli.fit") or a class in one ("gonio.physics.table.core:BRDFTable")."""
    import importlib

    mod, _, cls = spec.partition(":")
    return getattr(importlib.import_module(mod), cls) if cls else importlib.import_module(mod)


@pytest.mark.parametrize("place", PLACES)
@pytest.mark.parametrize("name,argv,kind,suffix,work", COMMANDS, ids=[c[0] for c in COMMANDS])
def test_an_output_that_cannot_be_written_is_refused_before_the_work(assets, tmp_path, monkeypatch, capsys, name,
                                                                     argv, kind, suffix, work, place):
    for target, attr in work:
        monkeypatch.setattr(_target(target), attr, _never)
    if "{run2}" in argv:
        shutil.copytree(assets / "run", tmp_path / "run2")
    ws = tmp_path / "ws"
    ws.mkdir()
    (ws / "afile").write_text("x")
    (ws / "ro").mkdir()
    (ws / "ok").mkdir()
    leaf = "o" + suffix
    if place == "missing folder":
        if kind == "folder":
            pytest.skip("a folder output may be new: the command makes it")
        out = ws / "missing" / leaf
    elif place == "a folder in its place":
        out = ws / "ok" if kind == "file" else ws / "afile"
    elif place == "a file on its way":
        out = ws / "afile" / leaf
    else:
        out = ws / "ro" / leaf
        real = os.access

        def access(path, mode, *a, **k):
            if Path(path).absolute() == (ws / "ro").absolute() and mode & os.W_OK:
                return False
            return real(path, mode, *a, **k)

        monkeypatch.setattr("gonio.base.outputs.os.access", access)
    before = listing(tmp_path)
    words = {"t": assets / "t.npz", "run": assets / "run", "run2": tmp_path / "run2", "w": assets / "w.json",
             "ok": ws / "ok", "out": out, "p": assets / "p.json"}
    code = main([a.format(**{k: str(v) for k, v in words.items()}) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("gonio: error: ") and "Traceback" not in err, err
    assert str(out) in err, err
    assert listing(tmp_path) == before  # nothing written (fit -o f.toml --out BAD left f.toml)


def test_an_output_on_a_real_read_only_file_system_is_refused_before_the_fit(assets, tmp_path):
    """The issue's own case, on a real read-only mount (root writes through a 0o555 mode): one line, exit 2,
    well before the 11 s fit it used to run first."""
    if not shutil.which("unshare"):
        pytest.skip("no unshare")
    ro = tmp_path / "ro"
    ro.mkdir()
    probe = subprocess.run(["unshare", "-m", "sh", "-c", 'mount -t tmpfs -o ro none "$1"', "sh", str(ro)],
                           capture_output=True)
    if probe.returncode != 0:
        pytest.skip("no mount namespace to make a read-only file system in")
    argv = [sys.executable, "-P", "-m", "gonio", "fit", str(assets / "t.npz"), "--model", "ggx-conductor", "-o",
            str(ro / "f.toml")]
    r = subprocess.run(["unshare", "-m", "sh", "-c", 'mount -t tmpfs -o ro none "$1" && shift && exec "$@"', "sh",
                        str(ro), *argv], capture_output=True, text=True, timeout=50)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "not writable (or is on a read-only file system)" in r.stderr, r.stderr
    assert list(ro.iterdir()) == []


# ------------------------------------------------------------------ the input itself as the output
@pytest.mark.parametrize("argv", [
    ["export", "{t}", "--format", "npz", "-o", "{t}"],
    ["table", "convert", "{t}", "{t}"],
    ["fit", "{toml}", "--model", "ggx-conductor", "-o", "{toml}"],
], ids=["export", "table convert", "fit"])
def test_the_input_as_the_output_is_refused(assets, tmp_path, capsys, argv):
    t = tmp_path / "t.npz"
    shutil.copy(assets / "t.npz", t)
    toml = tmp_path / "m.toml"
    toml.write_text("x")
    before = {p: p.read_bytes() for p in (t, toml)}
    code = main([a.format(t=t, toml=toml) for a in argv])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "is the input" in err or "a table" in err, err
    assert {p: p.read_bytes() for p in (t, toml)} == before


# ------------------------------------------------------------------ item 2: a folder where a file is expected
@pytest.mark.parametrize("argv", [
    ["calibrate", "show", "{dir}"],
    ["calibrate", "light", "--rig", GONIO4_320, "--pose", "{dir}", "-o", "{ws}/p.json"],
    ["calibrate", "radiometric", "--rig", GONIO4_320, "--pose", "{dir}", "-o", "{ws}/r.json"],
    ["acquire", "--rig", GONIO4_320, "--plan", "{p}", "--out", "{ws}/run", "--calibration", "{dir}"],
    ["acquire", "--rig", GONIO4_320, "--plan", "{p}", "--out", "{ws}/run", "--calibration", "{dir}", "--dry-run"],
    ["acquire", "--adaptive", "--rig", GONIO4_320, "--target-error", "0.05", "--out", "{ws}/ad", "--calibration",
     "{dir}"],
    ["plan", "--show", "{dir}"],
    ["acquire", "--rig", GONIO4_320, "--plan", "{dir}", "--out", "{ws}/run"],
    ["table", "info", "{dir}"],
    ["fit", "{dir}", "--model", "ggx-conductor", "-o", "{ws}/f.toml"],
    ["reduce", "{p}", "-o", "{ws}/t.npz"],
], ids=["calibrate show", "calibrate light --pose", "calibrate radiometric --pose", "acquire --calibration",
        "acquire --dry-run --calibration", "acquire --adaptive --calibration", "plan --show", "acquire --plan",
        "table info", "fit", "reduce a file"])
def test_a_folder_where_a_file_is_expected_is_one_line(assets, tmp_path, capsys, argv):
    ws = tmp_path / "ws"
    ws.mkdir()
    d = ws / "adir"
    d.mkdir()
    before = listing(tmp_path)
    code = main([a.format(dir=d, ws=ws, p=assets / "p.json") for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("gonio: error: ") and "Traceback" not in err, err
    assert "folder" in err or "is a file" in err, err
    assert listing(tmp_path) == before


# ------------------------------------------------------------------ item 5: a calibration of the wrong kind
@pytest.mark.parametrize("option,kind", [("--pose", "pose"), ("--camera", "camera")])
def test_a_calibration_of_another_kind_is_refused_naming_the_kind(assets, tmp_path, capsys, option, kind):
    """`calibrate radiometric --pose white.json` (a radiometric calibration) was accepted."""
    code = main(["calibrate", "radiometric", "--rig", GONIO4_320, option, str(assets / "w.json"), "-o",
                 str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert f"a radiometric calibration where a {kind} one is needed" in err and str(assets / "w.json") in err
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ item 8: tradeoff --out FILE
def test_tradeoff_into_an_existing_file_is_one_line(tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("mine")
    assert main(["tradeoff", "--rig", "sim:gonio4", "--material", "gold-ggx", "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is a file" in err and "NotADirectoryError" not in err, err
    assert f.read_text() == "mine" and listing(tmp_path) == ["f"]


def test_a_missing_output_folder_is_one_rule_for_every_command(assets, tmp_path, capsys):
    """`calibrate white-reference -o missing/w.json` made the folder (exit 0) where `fit -o missing/f.toml`
    refused: now both refuse, in the same words."""
    msgs = []
    for argv in (["calibrate", "white-reference", "--rig", GONIO4_320, "-o", str(tmp_path / "m" / "w.json")],
                 ["fit", str(assets / "t.npz"), "--model", "ggx-conductor", "-o", str(tmp_path / "m" / "f.toml")],
                 ["table", "analytic", "-m", "gold-ggx", "-o", str(tmp_path / "m" / "t.npz")]):
        assert main(argv) == 2
        msgs.append(capsys.readouterr().err.split(": ", 3)[-1])
    assert len(set(msgs)) == 1 and "does not exist; make it first" in msgs[0], msgs
    assert list(tmp_path.iterdir()) == []


def test_json_output_of_compare_keeps_its_one_rule(assets, tmp_path, capsys):
    """The --json written after a good compare is strict JSON (the check before the work must not change it)."""
    assert main(["compare", str(assets / "t.npz"), "--material", "gold-ggx", "--json", str(tmp_path / "m.json")]) == 0
    assert json.loads((tmp_path / "m.json").read_text())
