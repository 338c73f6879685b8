"""Issue 14 on the table commands: one bin convention (compare --material and
--reference agree), filled layers shown as filled, negative means located,
one coverage denominator, and a reduce without a calibration that says what
to do."""

import json
import math
import shutil

import numpy as np
import pytest

from gonio.cli.main import main
from gonio.physics.brdf import load_material, resolve_material
from gonio.physics.geometry import from_half_diff, to_half_diff
from gonio.physics.table import (
    MERL_SHAPE,
    BRDFTable,
    FilledLayer,
    above_horizon,
    bin_index,
    fill_nearest,
    read_table,
    write_table,
)
from tests.helpers import SPHERE_256

HALF_PI = 0.5 * math.pi


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _pixels_table(material, shape, n_bins, seed, noise=0.02):
    """A measurement as a reducer makes one: random pixels inside random bins
    (uniform in each bin's index coordinates), the BRDF there with 2 % noise,
    each sample's variance carried."""
    rng = np.random.default_rng(seed)
    nh, nd, nphi = shape
    i = rng.integers(0, nh, n_bins)
    j = rng.integers(0, nd, n_bins)
    k = rng.integers(0, nphi, n_bins)
    per = 6
    u = np.repeat(i, per) + rng.uniform(0, 1, n_bins * per)
    th = (u / nh) ** 2 * HALF_PI
    td = (np.repeat(j, per) + rng.uniform(0, 1, n_bins * per)) * HALF_PI / nd
    pd = (np.repeat(k, per) + rng.uniform(0, 1, n_bins * per)) * math.pi / nphi
    wi, wo = from_half_diff(th, td, pd)
    up = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    wi, wo = wi[up], wo[up]
    f = material.eval(wi, wo)
    f = f * (1 + noise * rng.standard_normal(f.shape))
    a, _, c, d = to_half_diff(wi, wo)
    t = BRDFTable(shape, {"source": "run:synthetic", "uncertainty": "propagated"})
    t.add(bin_index(a, c, d, shape), f, variances=(noise * f) ** 2 + 1e-30)
    return t


def test_compare_with_a_material_and_with_its_analytic_table_agree(tmp_path, capsys):
    """The same measurement against --material M and against --reference
    (table analytic -m M): the same numbers (they used the bin centre and the
    start angle: on the README's sphere table cosine RMS 0.0113 against 0.0038)."""
    shape = (30, 30, 60)
    m = load_material(resolve_material("gold-ggx"))
    meas = tmp_path / "meas.npz"
    write_table(_pixels_table(m, shape, 6000, 1), meas)
    ref = tmp_path / "ref.npz"
    assert run(capsys, "table", "analytic", "-m", "gold-ggx", "-o", ref, "--resolution", "30,30,60")[0] == 0
    assert run(capsys, "compare", meas, "--material", "gold-ggx", "--json", tmp_path / "a.json")[0] == 0
    assert run(capsys, "compare", meas, "--reference", ref, "--json", tmp_path / "b.json")[0] == 0
    a, b = (json.loads((tmp_path / f"{x}.json").read_text()) for x in "ab")
    assert a["bins_compared"] == b["bins_compared"] > 3000
    for key in ("cosine_rms", "log_rms", "coverage"):
        assert a[key] == b[key], key
    assert a["relative_error_percentiles"] == b["relative_error_percentiles"] and a["z"] == b["z"]
    # and --samples averages over the bin in both
    assert run(capsys, "table", "analytic", "-m", "gold-ggx", "-o", tmp_path / "ref3.npz", "--resolution", "30,30,60",
               "--samples", "3")[0] == 0
    assert run(capsys, "compare", meas, "--material", "gold-ggx", "--samples", "3", "--json", tmp_path / "c.json")[0] == 0
    assert run(capsys, "compare", meas, "--reference", tmp_path / "ref3.npz", "--json", tmp_path / "d.json")[0] == 0
    c, d = (json.loads((tmp_path / f"{x}.json").read_text()) for x in "cd")
    assert c["cosine_rms"] == d["cosine_rms"] and c["z"] == d["z"]
    code, _, err = run(capsys, "compare", meas, "--reference", ref, "--samples", "3")
    assert code == 2 and "--material only" in err


def _sparse_measured(seed=5, n=20000):
    """A MERL-resolution table with n measured bins of a material, 1 % noise."""
    m = load_material(resolve_material("plastic-beckmann"))
    return _pixels_table(m, MERL_SHAPE, n, seed, noise=0.01)


@pytest.fixture(scope="module")
def filled(tmp_path_factory):
    """t.binary: a sparse measurement; f.binary: `gonio export --fill nearest`
    of it; f.npz: the same filled layer in an .npz (the code export uses)."""
    d = tmp_path_factory.mktemp("filled")
    t = _sparse_measured()
    write_table(t, d / "t.binary")
    assert main(["export", str(d / "t.binary"), "-o", str(d / "f.binary"), "--fill", "nearest"]) == 0
    t.filled = FilledLayer(*fill_nearest(t), "nearest")
    write_table(t, d / "f.npz")
    return d


@pytest.mark.slow
def test_a_filled_binary_reads_back_filled_not_measured(filled, capsys):
    """table info names the filled layer and keeps the measurement's coverage;
    compare leaves the filled bins out (a .binary exported with --fill read
    as 100 % measured, and compare compared every filled bin)."""
    t = read_table(filled / "t.binary")
    f = read_table(filled / "f.binary")
    assert f.filled is not None and np.array_equal(f.measured, t.measured)
    assert f.filled.mask.any() and not (f.filled.mask & f.measured).any()
    code, out, _ = run(capsys, "table", "info", filled / "f.binary")
    assert code == 0 and "filled layer:" in out and "f.binary.filled.npz" in out
    info_t = run(capsys, "table", "info", filled / "t.binary")[1]
    assert "none flagged" in info_t  # a .binary without a side file says it cannot tell
    cov_t = next(line for line in info_t.splitlines() if line.startswith("coverage:"))
    cov_f = next(line for line in out.splitlines() if line.startswith("coverage:"))
    assert cov_f.startswith(cov_t) and "100.00 %" not in cov_f
    assert run(capsys, "compare", filled / "f.binary", "--material", "plastic-beckmann", "--json",
               filled / "f.json")[0] == 0
    m = json.loads((filled / "f.json").read_text())
    assert m["bins_compared"] == int((t.measured.any(axis=-1) & above_horizon(MERL_SHAPE)).sum())
    # the .npz's filled layer too
    code, out, _ = run(capsys, "table", "info", filled / "f.npz")
    assert "filled layer:" in out and "filled_mean" in out


@pytest.mark.slow
def test_filled_layers_survive_convert_and_a_stale_side_file_is_refused(filled, tmp_path, capsys):
    assert run(capsys, "table", "convert", filled / "f.binary", tmp_path / "c.binary")[0] == 0
    assert (tmp_path / "c.binary").read_bytes() == (filled / "f.binary").read_bytes()
    back, ref = read_table(tmp_path / "c.binary"), read_table(filled / "f.binary")
    assert np.array_equal(back.filled.mask, ref.filled.mask) and np.array_equal(back.measured, ref.measured)
    code, out, _ = run(capsys, "table", "convert", filled / "f.binary", tmp_path / "c.csv")
    assert code == 0 and "filled layer" in out and "not written" in out
    # the .binary changed after its side file was written: refused, naming the side file
    shutil.copy(filled / "f.binary", tmp_path / "x.binary")
    shutil.copy(filled / "f.binary.filled.npz", tmp_path / "x.binary.filled.npz")
    data = bytearray((tmp_path / "x.binary").read_bytes())
    data[-8:] = np.array([1.0], "<f8").tobytes()
    (tmp_path / "x.binary").write_bytes(bytes(data))
    code, _, err = run(capsys, "table", "info", tmp_path / "x.binary")
    assert code == 2 and err.count("\n") == 1 and "x.binary.filled.npz" in err and "checksum" in err
    # writing a .binary without a filled layer over it removes the stale side file
    assert run(capsys, "export", filled / "t.binary", "-o", tmp_path / "x.binary")[0] == 0
    assert not (tmp_path / "x.binary.filled.npz").exists()
    assert read_table(tmp_path / "x.binary").filled is None


def test_analytic_tables_say_they_are_computed(tmp_path, capsys):
    out = tmp_path / "g.npz"
    assert run(capsys, "table", "analytic", "-m", "gold-ggx", "-o", out, "--resolution", "18,18,36")[0] == 0
    code, text, _ = run(capsys, "table", "info", out)
    assert code == 0 and "computed, not measured" in text and "bin's centre" in text
    assert "samples per bin" not in text and "100.00 % of the" in text


def test_table_info_locates_negative_means(tmp_path, capsys):
    """Where the negative means are (θh/θd/φd ranges, from the bins' edges)
    and whether noise explains them (mean against its standard error)."""
    shape = (30, 30, 60)
    t = BRDFTable(shape, {"source": "run:synthetic", "uncertainty": "propagated"})
    # green: three within 2σ of 0, one at -2.5σ, one at -5σ; red and blue positive
    bins = [(10, 4, 7), (12, 6, 9), (20, 25, 30), (22, 26, 40), (25, 28, 59)]
    means = [-0.01, -0.02, -0.015, -0.025, -0.05]
    for (i, j, k), x in zip(bins, means):
        t.add(([i], [j], [k]), [[0.5, x, 0.5]], variances=[[1e-4, 1e-4, 1e-4]])  # σ = 0.01
    write_table(t, tmp_path / "neg.npz")
    code, out, _ = run(capsys, "table", "info", tmp_path / "neg.npz")
    assert code == 0
    line = next(x for x in out.splitlines() if x.startswith("negative means, G"))
    assert "negative means, R" not in out and "negative means, B" not in out
    deg = 90.0
    lo, hi = (10 / 30) ** 2 * deg, (26 / 30) ** 2 * deg  # θh: edges of bins 10 and 25 + 1
    assert f"5 of 5 measured bins, at θh {lo:.1f}–{hi:.1f}°" in line
    assert f"θd {4 * 3.0:.1f}–{29 * 3.0:.1f}°" in line and "φd 21–180°" in line
    assert "3 within 2 standard errors of 0" in line and "1 between 2 and 3" in line
    assert "1 more than 3 standard errors below 0 (z down to -5.00" in line
    assert "lowest -0.05 ± 0.01 1/sr" in line and "(bin 25, 28, 59)" in line
    assert "a MERL .binary holds negative means as 0" in out


DARK_SCENE = """[scene]
seed = 3
rig = "sim:sphere"

[material]
name = "dark-lambert"
model = "lambert"
diffuse = 0.002

[light]
intensity = [1.0, 1.0, 1.0]

[sensor]
sensitivity = [3.0e5, 3.5e5, 2.5e5]
electrons_per_dn = 2.0

[effects.shot_noise]
[effects.read_noise]
sigma_e = 3.0
"""


@pytest.fixture(scope="module")
def dark_run(tmp_path_factory):
    """Two poses of a dark sphere (noise about a BRDF near 0), no calibration yet."""
    d = tmp_path_factory.mktemp("dark")
    (d / "scene.toml").write_text(DARK_SCENE)
    assert main(["plan", "--rig", SPHERE_256, "--stride", "1,45,1", "-o", str(d / "p.json")]) == 0
    assert main(["acquire", "--rig", SPHERE_256, "--plan", str(d / "p.json"), "--out", str(d / "run"), "--scene",
                 str(d / "scene.toml"), "--quiet"]) == 0
    return d


def test_reduce_without_a_calibration_says_how_to_make_one(dark_run, tmp_path, capsys):
    run_dir = tmp_path / "run"
    shutil.copytree(dark_run / "run", run_dir)
    code, _, err = run(capsys, "reduce", run_dir, "-o", tmp_path / "t.npz", "--quiet")
    assert code == 2 and err.count("\n") == 1
    assert f"gonio calibrate white-reference --rig {SPHERE_256} -o {run_dir / 'calibration.json'}" in err
    assert "--calibration" in err
    assert not (tmp_path / "t.npz").exists()


def test_reduce_info_and_compare_print_one_coverage_and_reduce_locates_negative_means(dark_run, tmp_path, capsys):
    run_dir = tmp_path / "run"
    shutil.copytree(dark_run / "run", run_dir)
    assert main(["calibrate", "white-reference", "--rig", SPHERE_256, "-o", str(run_dir / "calibration.json")]) == 0
    capsys.readouterr()
    code, red, _ = run(capsys, "reduce", run_dir, "-o", tmp_path / "t.npz", "--quiet")
    assert code == 0
    t = read_table(tmp_path / "t.npz")
    # the negative means the reducer wrote are where the summary says, per channel
    for c, name in enumerate("RGB"):
        neg = t.measured[..., c] & (t.mean[..., c] < 0)
        if neg.any():
            assert f"negative means, {name}: {int(neg.sum()):,} of {int(t.measured[..., c].sum()):,} measured" in red
    assert "negative means" in red and "standard errors" in red
    info = run(capsys, "table", "info", tmp_path / "t.npz")[1]
    cmp = run(capsys, "compare", tmp_path / "t.npz", "--material", "plastic-beckmann")[1]

    def cov(text):
        (line,) = [x for x in text.splitlines() if x.startswith("coverage:")]
        return line.split("; ")[0]

    assert cov(red) == cov(info) == cov(cmp)
    # the denominator, in words and number: the bins some pair above the surface reaches
    assert "of the 1,114,044 bins with a direction pair above the horizon" in cov(red)
    assert [x for x in info.splitlines() if x.startswith("negative means")] == \
        [x for x in red.splitlines() if x.startswith("negative means")]
