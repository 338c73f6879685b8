"""Bad input documents through the command line (issue 15, items 7, 9 and 12):
damaged calibration files (`gonio calibrate show`, `reduce`, `acquire`), TOML
files that are not UTF-8, a calibration's output path that cannot be written,
and `compare --json` written as strict JSON. Each refusal: exit 2, one line on
standard error, no traceback (in process, a traceback is an exception out of
main), nothing written."""

import copy
import json
import math

import numpy as np
import pytest

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.cli.main import main
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320

HEAD = {"format": "gonio-calibration", "version": 1, "rig": "gonio4", "rig_source": "sim:gonio4",
        "date": "2026-01-01T00:00:00+00:00", "gonio_version": "0.1.0"}
RADIOMETRIC = {**HEAD, "kind": "radiometric", "k_rgb": [3.0e5, 3.5e5, 2.5e5], "k_stderr": [30.0, 23.0, 27.0],
               "reference_albedo": 0.98, "reference_exposure_s": 0.02,
               "dark": {"black_per_site": [[256.0, 256.0, 256.0, 256.0], [256.1, 256.0, 255.9, 256.0]],
                        "dark_current_dn_per_s": 0.02, "dark_current_stderr_dn_per_s": 0.07,
                        "exposures_s": [0.004, 0.008], "pattern": "RGGB", "read_noise_dn": 1.5},
               "warmup": {"drift": -4e-5, "frames": 4, "residual_per_minute": -9e-5, "tolerance": 0.001,
                          "waited_s": 30.2, "window_s": 30.0},
               "linearity": {"frames_used": [6, 5, 6], "max_deviation": [4e-4, 2.7e-4, 2.6e-4], "tolerance": 0.01},
               "saturation": [{"clips_below_white_level": False, "exposure_s": 0.1, "gain": 1.0, "level_dn": 4095.0,
                               "white_level": 4095}],
               "inputs": [{"exposure_s": 0.004, "file": "r.frames/dark-0.dng", "gain": 1.0, "role": "dark",
                           "sha256": "0" * 64}]}
CAMERA = {**HEAD, "kind": "camera",
          "camera": {"cx": 159.5, "cy": 119.5, "fx": 3600.0, "fy": 3600.0, "height": 240, "k1": 0.0, "k2": 0.0,
                     "width": 320},
          "std": {"cx": 0.0, "cy": 0.0, "fx": 3.6, "fy": 3.6, "k1": 0.0, "k2": 0.0}, "model": "narrow",
          "distance_m": 1.0, "distance_tolerance_m": 0.001, "estimate": {"fx": 3599.6, "fy": 3599.6},
          "held_nominal": ["cx", "cy", "k1", "k2", "fy/fx"], "kept_nominal": ["fx", "fy"],
          "nominal": {"cx": 159.5, "cy": 119.5, "fx": 3600.0, "fy": 3600.0, "k1": 0.0, "k2": 0.0},
          "rejected": [], "images": [], "rms_px": 0.15, "significance_sigma": 2.0}
POSE = {**HEAD, "kind": "pose", "zero_deg": {"spin": 0.0, "tilt": 0.0, "yaw": 0.0}, "tilt_xy_deg": [0.0, 0.0],
        "offset_m": [0.0, 0.0, 0.0], "light_offset_m": [0.0, 0.0, 0.0],
        "std": {"zero_yaw_deg": 0.02, "tilt_x_deg": 0.04, "offset_x_m": 0.001, "light_radial_m": math.inf},
        "estimate": {"zero_yaw_deg": -0.0006}, "kept_nominal": ["zero_yaw_deg"], "not_observable": [],
        "images": [{"file": "p.frames/board-00.dng"}], "rejected": [], "rms_px": 0.17, "significance_sigma": 2.0,
        "notes": "spin zero is the board's x axis"}
BASE = {"radiometric": RADIOMETRIC, "camera": CAMERA, "pose": POSE}

DROP = object()
#: (kind, field path, damaged value or DROP, the field the message must name)
DAMAGE = [
    ("radiometric", "k_stderr", "x", "k_stderr"),
    ("radiometric", "k_stderr.1", "x", "k_stderr[1]"),
    ("radiometric", "k_stderr", [1.0, 2.0], "k_stderr"),
    ("radiometric", "k_stderr.0", -1.0, "k_stderr[0]"),
    ("radiometric", "k_rgb.0", math.inf, "k_rgb[0]"),  # json writes Infinity; Python's json reads it back
    ("radiometric", "k_rgb.2", math.nan, "k_rgb[2]"),
    ("radiometric", "k_rgb.1", True, "k_rgb[1]"),
    ("radiometric", "k_rgb", DROP, "k_rgb"),
    ("radiometric", "reference_albedo", "white", "reference_albedo"),
    ("radiometric", "reference_albedo", 1.5, "reference_albedo"),
    ("radiometric", "dark.exposures_s", DROP, "dark.exposures_s"),  # a partial dark
    ("radiometric", "dark.pattern", DROP, "dark.pattern"),
    ("radiometric", "dark.read_noise_dn", "x", "dark.read_noise_dn"),
    ("radiometric", "dark.black_per_site.1", [256.0, 256.0], "dark.black_per_site[1]"),
    ("radiometric", "dark.black_per_site", [[256.0] * 4], "dark.black_per_site"),
    ("radiometric", "dark.dark_current_dn_per_s", None, "dark.dark_current_dn_per_s"),
    ("radiometric", "dark", [1, 2], "dark"),
    ("radiometric", "warmup.waited_s", "long", "warmup.waited_s"),
    ("radiometric", "linearity.max_deviation", None, "linearity.max_deviation"),
    ("radiometric", "saturation", [{"gain": 1.0}], "saturation[0].level_dn"),
    ("radiometric", "inputs", [{"file": 7}], "inputs[0].file"),
    ("camera", "camera", DROP, "camera"),
    ("camera", "camera.fx", "x", "camera.fx"),
    ("camera", "camera.fx", 0.0, "camera.fx"),
    ("camera", "camera.cx", math.inf, "camera.cx"),
    ("camera", "camera.width", 320.5, "camera.width"),
    ("camera", "camera.k1", DROP, "camera.k1"),
    ("camera", "std", DROP, "std"),
    ("camera", "std.fx", math.inf, "std.fx"),
    ("camera", "rms_px", "x", "rms_px"),
    ("camera", "rejected", [{"file": 1, "reason": "blurred"}], "rejected[0].file"),
    ("camera", "distance_m", DROP, "distance_m"),
    ("pose", "zero_deg.yaw", "x", "zero_deg.yaw"),
    ("pose", "zero_deg", [0.0], "zero_deg"),
    ("pose", "tilt_xy_deg", DROP, "tilt_xy_deg"),
    ("pose", "offset_m", [0.0, 0.0], "offset_m"),
    ("pose", "light_offset_m.0", math.nan, "light_offset_m[0]"),
    ("pose", "std.tilt_x_deg", -1.0, "std.tilt_x_deg"),
    ("pose", "light", {"spots": "many", "rms_px": 0.1}, "light.spots"),
]


def damaged(kind, path, value):
    doc = copy.deepcopy(BASE[kind])
    *parents, last = path.split(".")
    d = doc
    for p in parents:
        d = d[int(p)] if isinstance(d, list) else d[p]
    key = int(last) if isinstance(d, list) else last
    if value is DROP:
        del d[key]
    else:
        d[key] = value
    return doc


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A finished six-pose gonio4 run, the good calibrations and a plan."""
    d = tmp_path_factory.mktemp("docs")
    rig = load_rig(GONIO4_320)
    write_plan(make_plan(rig, PlanOptions("merl-grid", stride=(45, 45, 90), prior="gold-ggx")), d / "plan.json")
    (d / "scene.toml").write_text('[scene]\nseed = 4\nmaterial = "gold-ggx"\n')
    acquire(AcquireOptions(rig, str(d / "plan.json"), str(d / "run"), scene=str(d / "scene.toml"), quiet=True))
    for kind, doc in BASE.items():
        (d / f"{kind}.json").write_text(json.dumps(doc))
    return d


def listing(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def refused(capsys, argv, name, field):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert code == 2, (argv, out, err)
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert str(name) in err and f": {field}: " in err, err
    return err


def test_the_good_documents_are_read(run, capsys):
    """The base documents of the damage table are valid (each refusal below is
    its one damage), as the files gonio itself writes are (tests/cli/test_measure.py)."""
    for kind in BASE:
        assert main(["calibrate", "show", str(run / f"{kind}.json")]) == 0
    out = capsys.readouterr().out
    assert "K (DN/s" in out and "dark: read noise 1.5 DN" in out and "fx = 3600" in out and "zero of yaw" in out
    assert main(["reduce", str(run / "run"), "-o", str(run / "ok.binary"), "--quiet"]
                + [str(a) for k in BASE for a in ("--calibration", run / f"{k}.json")]) == 0
    capsys.readouterr()


@pytest.mark.parametrize("kind, path, value, field", DAMAGE, ids=[f"{k}:{p}" for k, p, _, _ in DAMAGE])
def test_a_damaged_calibration_is_refused_naming_its_field(run, tmp_path, capsys, kind, path, value, field):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(damaged(kind, path, value)))
    before = listing(tmp_path)
    refused(capsys, ["calibrate", "show", bad], bad, field)
    extra = [] if kind == "radiometric" else ["--calibration", run / "radiometric.json"]
    refused(capsys, ["reduce", run / "run", "-o", tmp_path / "t.npz", "--quiet", "--calibration", bad, *extra],
            bad, field)
    refused(capsys, ["acquire", "--rig", GONIO4_320, "--plan", run / "plan.json", "--out", tmp_path / "out",
                     "--scene", run / "scene.toml", "--quiet", "--calibration", bad], bad, field)
    assert listing(tmp_path) == before  # no table, no run directory


def test_infinity_in_k_rgb_no_longer_makes_a_table_of_zeros(run, tmp_path, capsys):
    """The file as a person's editor or a script would leave it: the JSON
    text `Infinity`, which Python's json reads as inf (a K of inf gave f = 0
    in every R bin, exit 0)."""
    bad = tmp_path / "inf.json"
    bad.write_text(json.dumps(RADIOMETRIC).replace("300000.0", "Infinity"))
    assert "Infinity" in bad.read_text()
    err = refused(capsys, ["reduce", run / "run", "-o", tmp_path / "t.npz", "--quiet", "--calibration", bad],
                  bad, "k_rgb[0]")
    assert "finite" in err and not (tmp_path / "t.npz").exists()


# ------------------------------------------------------------------ TOML files that are not UTF-8
LATIN1 = '[material]\nname = "caf\xe9"\nmodel = "lambert"\ndiffuse = 0.5\n'.encode("latin-1")


@pytest.mark.parametrize("kind", ["material", "rig", "scene"])
def test_a_toml_file_that_is_not_utf8_is_one_line(tmp_path, capsys, kind):
    bad = tmp_path / f"{kind}.toml"
    bad.write_bytes(LATIN1)
    argv = {"material": ["table", "analytic", "--material", bad, "-o", tmp_path / "t.npz"],
            "rig": ["plan", "--rig", bad, "-o", tmp_path / "p.json"],
            "scene": ["calibrate", "white-reference", "--rig", GONIO4_320, "--scene", bad, "-o",
                      tmp_path / "c.json"]}[kind]
    before = listing(tmp_path)
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and str(bad) in err
    assert "UTF-8" in err and "0xe9" in err and f"save the {kind} file as UTF-8" in err
    assert listing(tmp_path) == before


def test_read_toml_names_the_byte(tmp_path):
    from gonio.base.errors import InputError
    from gonio.base.tomlfile import read_toml

    (tmp_path / "m.toml").write_bytes(b"\xff\xfe[\x00m\x00")  # UTF-16, as some editors save
    with pytest.raises(InputError, match=r"not a text file in UTF-8 \(byte 0 is 0xff\)"):
        read_toml(tmp_path / "m.toml", "material")


# ------------------------------------------------------------------ a calibration's output path
@pytest.mark.parametrize("kind", ["white-reference", "radiometric", "camera", "pose", "light"])
def test_a_calibration_into_a_missing_folder_is_refused_before_the_capture(tmp_path, capsys, kind):
    """One rule for every command's file output (issue 30, gonio.base.outputs): its folder must exist.
    `calibrate white-reference -o missing/w.json` made the folder silently while `fit -o missing/f.toml`
    refused; now every calibration refuses, naming the folder, before a frame is captured."""
    code = main(["calibrate", kind, "--rig", GONIO4_320, "-o", str(tmp_path / "nodir" / "c.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "does not exist; make it first" in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("where", ["a file in a folder's place", "a folder in the file's place"])
def test_a_calibration_output_that_cannot_be_written_is_one_line(tmp_path, capsys, where):
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "c.json" if where.startswith("a file") else tmp_path
    before = listing(tmp_path)
    for kind in ("white-reference", "radiometric"):
        code = main(["calibrate", kind, "--rig", GONIO4_320, "-o", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1, err
        assert ("'" + str(tmp_path / "afile") + "' is a file, not a folder" in err if where.startswith("a file")
                else "is a folder; give the path of the file" in err)
    assert listing(tmp_path) == before


# ------------------------------------------------------------------ compare --json
def _strict(text):
    def refuse(name):
        raise ValueError(f"{name} is not JSON")

    return json.loads(text, parse_constant=refuse)


def test_compare_json_is_strict_json(tmp_path, capsys):
    """A table with no bin measured: the RMS metrics have no value, written as
    null (json.dumps wrote NaN, which no strict JSON parser reads)."""
    from gonio.physics.table import BRDFTable, write_table

    write_table(BRDFTable((9, 9, 18)), tmp_path / "empty.npz")
    assert main(["compare", str(tmp_path / "empty.npz"), "--material", "gold-ggx", "--json",
                 str(tmp_path / "m.json")]) == 0
    capsys.readouterr()
    m = _strict((tmp_path / "m.json").read_text())
    assert m["bins_compared"] == 0 and m["cosine_rms"] is None and m["log_rms"] is None


def test_compare_json_into_a_missing_folder_is_refused_before_the_work(tmp_path, capsys):
    from gonio.physics.table import BRDFTable, write_table

    write_table(BRDFTable((9, 9, 18)), tmp_path / "empty.npz")
    code = main(["compare", str(tmp_path / "empty.npz"), "--material", "gold-ggx", "--json",
                 str(tmp_path / "nodir" / "m.json")])
    out, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and "does not exist" in err and out == ""


# ---------------------------------------------------------------- the fault campaign's second run (issue 15)
def _one_line(capsys):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("gonio: error: ") and "Traceback" not in err, err
    return err


def _table_npz(tmp_path, change):
    """A small measured .npz written by gonio, then one of its arrays replaced."""
    import io
    import zipfile

    import numpy as np

    from gonio.physics.table import BRDFTable, write_table

    t = BRDFTable((9, 9, 18))
    t.add((np.array([1, 2]), np.array([3, 3]), np.array([4, 5])), np.array([[0.1, 0.2, 0.3], [0.2, 0.3, 0.4]]))
    good = tmp_path / "good.npz"
    write_table(t, good)
    with np.load(good, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(buf.getvalue())
    assert zipfile.is_zipfile(bad)
    return bad


def _set(key, fn):
    def change(a):
        a[key] = fn(a[key])
    return change


@pytest.mark.parametrize("case, change, words", [
    # table info's median of two such means overflowed to inf (a RuntimeWarning out of main)
    ("a mean of 1e308", _set("mean", lambda m: m + 1e308 * (m > 0)), "beyond ±1e+100"),
    ("a weight of 1e-300", _set("sum_w", lambda w: np.where(w > 0, 1e-300, 0.0)), "between 0 and 1e-100"),
    ("Σw² above (Σw)²", _set("sum_w2", lambda w2: w2 * 4.0), "sum of squared weights"),
    # int() of a complex array warned (ComplexWarning out of main) and took the real part
    ("a complex shape", _set("shape", lambda s: s.astype(complex)), "shape holds complex128"),
    ("a float version", _set("version", lambda v: v.astype(float)), "version holds float64"),
])
@pytest.mark.parametrize("command", ["info", "compare"])
def test_a_table_beyond_a_tables_values_is_refused(tmp_path, capsys, case, change, words, command):
    bad = _table_npz(tmp_path, change)
    argv = (["table", "info", str(bad)] if command == "info" else
            ["compare", str(bad), "--material", "gold-ggx", "--json", str(tmp_path / "c.json")])
    assert main(argv) == 2
    err = _one_line(capsys)
    assert str(bad) in err and words in err, err
    assert not (tmp_path / "c.json").exists()


def test_a_merl_binary_beyond_a_tables_values_is_refused(tmp_path, capsys):
    import numpy as np

    data = np.full(3 * 90 * 90 * 180, 0.5)
    data[7] = 1e300
    f = tmp_path / "huge.binary"
    f.write_bytes(np.array([90, 90, 180], "<i4").tobytes() + data.astype("<f8").tobytes())
    assert main(["table", "info", str(f)]) == 2
    assert "beyond ±1e+100" in _one_line(capsys)


@pytest.mark.parametrize("key, value, words", [
    ("sphere_radius_m", 1e200, "<= 100"),  # the ray–sphere intersection overflowed (OverflowError out of plan)
    ("sphere_radius_m", 0.9, "holds its camera or its light"),
    ("camera_distance_m", 1e300, "<= 100"),
])
def test_a_rig_beyond_a_room_is_refused(tmp_path, capsys, key, value, words):
    from importlib.resources import files

    text = (files("gonio") / "data" / "rigs" / "sphere.toml").read_text()
    lines = [f"{key} = {value!r}" if line.startswith(f"{key} =") else line for line in text.splitlines()]
    lines = [line for line in lines if not line.startswith("scene =")]
    rig = tmp_path / "big.toml"
    rig.write_text("\n".join(lines) + "\n")
    assert main(["plan", "--rig", str(rig), "--scheme", "merl-grid", "--stride", "45,45,90", "-o",
                 str(tmp_path / "p.json")]) == 2
    err = _one_line(capsys)
    assert f"[geometry].{key}" in err and words in err, err
    assert not (tmp_path / "p.json").exists()


def test_a_plan_with_half_the_motion_bound_is_refused(tmp_path, capsys):
    rig = load_rig(GONIO4_320)
    plan = make_plan(rig, PlanOptions("merl-grid", stride=(45, 45, 90)))
    assert "moving_settling_bound_s" in plan["estimate"]
    del plan["estimate"]["moving_settling_bound_s"]  # plan --show read it (KeyError out of main)
    write_plan(plan, tmp_path / "p.json")
    assert main(["plan", "--show", str(tmp_path / "p.json")]) == 2
    err = _one_line(capsys)
    assert "estimate.moving_settling_bound_s" in err and "without" in err
