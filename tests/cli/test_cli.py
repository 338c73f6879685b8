"""The gonio command line: help, the table commands end to end, and bad input
(one line on stderr, exit status 2, nothing written)."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gonio
from gonio.cli.main import main
from gonio.physics.brdf.fresnel import fresnel_conductor, fresnel_dielectric
from tests.helpers import SPHERE_256, rig_file_reads


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_help_describes_every_command_and_option(capsys):
    for argv, words in [
        (["--help"], ["table"]),
        (["table", "--help"], ["analytic", "info", "convert"]),
        (["table", "analytic", "--help"], ["--material", "--output", "--resolution", "gold-ggx"]),
        (["table", "info", "--help"], ["FILE"]),
        (["table", "convert", "--help"], ["IN", "OUT"]),
    ]:
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0
        out = capsys.readouterr().out
        for w in words:
            assert w in out, (argv, w)


@pytest.mark.slow
def test_each_command_parses_its_rig_file_once(tmp_path, capsys, monkeypatch):
    # the 256-pixel sphere rig (the tests' SPHERE_256) as a user's own file, named as a user types it
    (tmp_path / "sphere.toml").write_text(Path(SPHERE_256).read_text().replace(
        "../../../gonio/data/rigs/sphere-scene.toml", "sphere-scene.toml"))
    (tmp_path / "sphere-scene.toml").write_bytes((Path(gonio.__file__).parent / "data" / "rigs" /
                                                  "sphere-scene.toml").read_bytes())
    monkeypatch.chdir(tmp_path)
    rig = "./sphere.toml"
    for argv in (["plan", "--rig", rig, "--stride", "8,4,16", "-o", "p.json"],
                 ["acquire", "--rig", rig, "--plan", "p.json", "--out", "run", "--dry-run"],
                 ["acquire", "--rig", rig, "--plan", "p.json", "--out", "run", "--quiet"],
                 ["calibrate", "white-reference", "--rig", rig, "-o", "cal.json"],
                 ["reduce", "run", "--calibration", "cal.json", "-o", "t.npz", "--quiet"],
                 ["capture", "--rig", rig, "--exposure", "0.002", "-o", "f.dng"],
                 ["rig", "status", "--rig", rig]):
        with rig_file_reads() as reads:
            assert main(argv) == 0, argv
        assert reads == [rig], argv
    # plans and manifests record the rig as it was named, and the file's own checksum
    want = {"spec": rig, "name": "sphere", "sha256": hashlib.sha256((tmp_path / "sphere.toml").read_bytes()).hexdigest()}
    assert json.loads((tmp_path / "p.json").read_text())["rig"] == want
    assert json.loads((tmp_path / "run" / "manifest.json").read_text())["rig"] == want


def test_console_script_module_runs():
    r = subprocess.run([sys.executable, "-P", "-m", "gonio", "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("gonio ")


# ---------------------------------------------------------------------------
# An independent evaluation of the model at the MERL bin centres (the angles a
# bin stands for, decision 0021), written from the formulas in angle form (no
# direction vectors, none of gonio's BRDF code):
# wi·n = cos θh cos θd − sin θh sin θd cos φd, wo·n = cos θh cos θd + sin θh sin θd cos φd,
# wi·h = cos θd; D and Λ of Walter 2007 / Heitz 2014.
def independent_merl(ndf, alpha, fresnel):
    i, j, k = np.meshgrid(np.arange(90), np.arange(90), np.arange(180), indexing="ij")
    th = ((i + 0.5) / 90.0) ** 2 * (np.pi / 2)
    td = (j + 0.5) * (np.pi / 2) / 90.0
    pd = (k + 0.5) * np.pi / 180.0
    ci = np.cos(th) * np.cos(td) - np.sin(th) * np.sin(td) * np.cos(pd)
    co = np.cos(th) * np.cos(td) + np.sin(th) * np.sin(td) * np.cos(pd)
    up = (ci > 0) & (co > 0)
    ci_s, co_s = np.where(up, ci, 1.0), np.where(up, co, 1.0)
    t2h = np.tan(th) ** 2
    if ndf == "ggx":
        D = 1 / (np.pi * alpha**2 * np.cos(th) ** 4 * (1 + t2h / alpha**2) ** 2)

        def lam(c):
            return (-1 + np.sqrt(1 + alpha**2 * (1 - c * c) / (c * c))) / 2
    else:
        from scipy.special import erf

        D = np.exp(-t2h / alpha**2) / (np.pi * alpha**2 * np.cos(th) ** 4)

        def lam(c):
            s = np.sqrt(np.maximum(1 - c * c, 1e-300))  # c = 1: Λ = 0 in the limit
            a = c / (alpha * s)
            with np.errstate(over="ignore"):
                return np.where(a > 30, 0.0, (erf(a) - 1) / 2 + np.exp(-a * a) / (2 * a * np.sqrt(np.pi)))

    G2 = 1 / (1 + lam(ci_s) + lam(co_s))
    F = fresnel(np.cos(td)[..., None])
    f = (D * G2 / (4 * ci_s * co_s))[..., None] * F
    return f, up, np.minimum(np.abs(ci), np.abs(co))


GOLD_ETA, GOLD_K = np.array([0.18, 0.42, 1.37]), np.array([3.42, 2.35, 1.77])


@pytest.mark.slow
@pytest.mark.parametrize(
    "ndf, alpha, fres_toml, fres",
    [
        ("ggx", 0.2, 'fresnel = "conductor"\neta = [0.18, 0.42, 1.37]\nk = [3.42, 2.35, 1.77]',
         lambda c: fresnel_conductor(c, GOLD_ETA, GOLD_K)),
        ("beckmann", 0.15, 'fresnel = "dielectric"\neta = [1.45, 1.5, 1.55]',
         lambda c: fresnel_dielectric(c, np.array([1.45, 1.5, 1.55]))),
    ],
)
def test_analytic_table_matches_an_independent_evaluation(capsys, tmp_path, ndf, alpha, fres_toml, fres):
    mat = tmp_path / "m.toml"
    mat.write_text(f'[material]\nmodel = "microfacet"\nndf = "{ndf}"\nalpha = {alpha}\n{fres_toml}\n')
    out = tmp_path / "t.binary"
    code, stdout, err = run(capsys, "table", "analytic", "--material", str(mat), "-o", str(out))
    assert code == 0 and err == ""
    assert "compute time" in stdout
    data = out.read_bytes()
    assert len(data) == 34_992_012
    assert np.frombuffer(data[:12], "<i4").tolist() == [90, 90, 180]
    stored = np.frombuffer(data, "<f8", offset=12).reshape(3, 90, 90, 180).transpose(1, 2, 3, 0)
    brdf = stored * np.array([1 / 1500, 1.15 / 1500, 1.66 / 1500])
    ref, up, cmin = independent_merl(ndf, alpha, fres)
    # a bin no pair above the surface reaches is unmeasured: negative in every
    # channel. The highest pair of a bin: its lowest θh and θd, its φd nearest 90°.
    e = np.arange(91)
    eh, ed, ep = (e / 90.0) ** 2 * (np.pi / 2), e * (np.pi / 2) / 90.0, np.arange(181) * np.pi / 180.0
    cphi = np.where((ep[:-1] <= np.pi / 2) & (ep[1:] >= np.pi / 2), 0.0,
                    np.minimum(np.abs(np.cos(ep[:-1])), np.abs(np.cos(ep[1:]))))
    top = (np.cos(eh[:-1])[:, None, None] * np.cos(ed[:-1])[None, :, None]
           - np.sin(eh[:-1])[:, None, None] * np.sin(ed[:-1])[None, :, None] * cphi[None, None, :])
    assert np.all(stored[top < -1e-12] < 0) and np.all(stored[top > 1e-12] >= 0)
    # where the centre's pair is above the surface the bin holds the model there
    # (a centre exactly on the horizon is decided by rounding; skip those)
    sure = up & (cmin > 1e-9)
    np.testing.assert_allclose(brdf[sure], ref[sure], rtol=1e-9, atol=0)


def test_analytic_info_convert(capsys, tmp_path):
    out = tmp_path / "g.npz"
    code, stdout, _ = run(capsys, "table", "analytic", "-m", "gold-ggx", "-o", str(out), "--resolution", "30,30,60")
    assert code == 0 and "30 × 30 × 60 = 54,000 bins" in stdout
    code, stdout, _ = run(capsys, "table", "info", str(out))
    assert code == 0
    assert "30 theta_h" in stdout and "analytic (gold-ggx)" in stdout and "coverage:" in stdout
    assert "R: BRDF" in stdout and "computed, not measured" in stdout and "samples per bin" not in stdout
    assert "100.00 % of the" in stdout and "above the horizon" in stdout
    csv = tmp_path / "g.csv"
    code, stdout, _ = run(capsys, "table", "convert", str(out), str(csv))
    assert code == 0 and csv.read_text().count("\n") > 1000


def test_merl_convert_round_trip_is_byte_exact(capsys, tmp_path):
    a, b, c = tmp_path / "a.binary", tmp_path / "b.npz", tmp_path / "c.binary"
    assert run(capsys, "table", "analytic", "-m", "plastic-beckmann", "-o", str(a))[0] == 0
    assert run(capsys, "table", "convert", str(a), str(b))[0] == 0
    assert run(capsys, "table", "convert", str(b), str(c))[0] == 0
    assert a.read_bytes() == c.read_bytes()


@pytest.mark.parametrize(
    "argv, words",
    [
        (["table", "analytic", "-m", "{tmp}/nope.toml", "-o", "{tmp}/o.binary"], "no such material file"),
        (["table", "analytic", "-m", "{tmp}/bad.toml", "-o", "{tmp}/o.binary"], "[material].alpha: expected a number"),
        (["table", "analytic", "-m", "{tmp}/unknown.toml", "-o", "{tmp}/o.binary"], "[material].roughness: unknown key"),
        (["table", "analytic", "-m", "{tmp}/model.toml", "-o", "{tmp}/o.binary"], "[material].model: unknown value 'phong'"),
        (["table", "analytic", "-m", "gold-ggx", "-o", "{tmp}/o.txt"], "unknown table format '.txt'"),
        (["table", "analytic", "-m", "gold-ggx", "-o", "{tmp}/o.binary", "--resolution", "10,10,10"], "MERL .binary holds"),
        (["table", "info", "{tmp}/short.binary"], "truncated"),
        (["table", "info", "{tmp}/missing.npz"], "no such file"),
        (["table", "convert", "{tmp}/short.binary", "{tmp}/o.npz"], "truncated"),
    ],
)
def test_bad_input_one_line_exit_2_nothing_written(capsys, tmp_path, argv, words):
    (tmp_path / "bad.toml").write_text('[material]\nmodel = "microfacet"\nalpha = -0.1\nfresnel = "schlick"\nf0 = 0.04\n')
    (tmp_path / "unknown.toml").write_text('[material]\nmodel = "lambert"\ndiffuse = 0.5\nroughness = 1\n')
    (tmp_path / "model.toml").write_text('[material]\nmodel = "phong"\n')
    (tmp_path / "short.binary").write_bytes(np.array([90, 90, 180], "<i4").tobytes() + b"\x00" * 100)
    before = sorted(p.name for p in tmp_path.iterdir())
    code, out, err = run(capsys, *[a.format(tmp=tmp_path) for a in argv])
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("gonio: error: ") and words in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_bad_resolution_is_an_argument_error(capsys):
    with pytest.raises(SystemExit) as e:
        main(["table", "analytic", "-m", "gold-ggx", "-o", "x.npz", "--resolution", "90,90"])
    assert e.value.code == 2
    assert "three positive bin counts" in capsys.readouterr().err
