"""gonio fit (issue 18): analytic tables fitted back to their materials, Schlick's flaw at an index near 1,
the material file gonio's other commands read, uncertainties that are honest, bad input refused."""


import numpy as np
import pytest

from gonio.cli.main import main
from gonio.physics.brdf import load_material
from gonio.physics.brdf.material import read_material_file
from gonio.physics.table import BRDFTable, read_table, write_table
from gonio.studies.fit import fit_data, fit_table, parse_model

SHAPE = (20, 20, 40)


def _mat(**t):
    return {"material": {"model": "microfacet", "masking": "height-correlated", **t}}


#: (family, lobes, material, the material's parameters by the fit's names)
CASES = [
    ("ggx-conductor", 1, _mat(ndf="ggx", alpha=0.2, fresnel="conductor", eta=[0.18, 0.42, 1.37], k=[3.42, 2.35, 1.77]),
     {"alpha": 0.2, "eta_r": 0.18, "eta_g": 0.42, "eta_b": 1.37, "k_r": 3.42, "k_g": 2.35, "k_b": 1.77}),
    ("beckmann-conductor", 1, _mat(ndf="beckmann", alpha=0.07, fresnel="conductor", eta=[1.2, 1.0, 0.8],
                                   k=[7.0, 6.5, 5.5]),
     {"alpha": 0.07, "eta_r": 1.2, "eta_g": 1.0, "eta_b": 0.8, "k_r": 7.0, "k_g": 6.5, "k_b": 5.5}),
    ("beckmann-dielectric+diffuse", 1, _mat(ndf="beckmann", alpha=0.1, fresnel="dielectric", eta=1.5,
                                            diffuse=[0.6, 0.08, 0.05]),
     {"alpha": 0.1, "eta": 1.5, "diffuse_r": 0.6, "diffuse_g": 0.08, "diffuse_b": 0.05}),
    ("ggx-schlick+diffuse", 1, _mat(ndf="ggx", alpha=0.3, fresnel="schlick", f0=[0.9, 0.6, 0.3],
                                    diffuse=[0.1, 0.2, 0.3]),
     {"alpha": 0.3, "f0_r": 0.9, "f0_g": 0.6, "f0_b": 0.3, "diffuse_r": 0.1, "diffuse_g": 0.2, "diffuse_b": 0.3}),
    ("ggx-conductor", 2, _mat(ndf="ggx", alpha=0.3, fresnel="conductor", eta=[0.18, 0.42, 1.37], k=[3.42, 2.35, 1.77],
                              second_alpha=0.05, second_weight=0.3),
     {"alpha": 0.3, "eta_r": 0.18, "eta_g": 0.42, "eta_b": 1.37, "k_r": 3.42, "k_g": 2.35, "k_b": 1.77,
      "second_alpha": 0.05, "second_weight": 0.3}),
    ("ggx-dielectric+diffuse", 2, _mat(ndf="ggx", alpha=0.25, fresnel="dielectric", eta=1.45, diffuse=[0.3, 0.3, 0.5],
                                       second_alpha=0.04, second_weight=0.4),
     {"alpha": 0.25, "eta": 1.45, "diffuse_r": 0.3, "diffuse_g": 0.3, "diffuse_b": 0.5, "second_alpha": 0.04,
      "second_weight": 0.4}),
]


@pytest.mark.parametrize("family, lobes, doc, want", CASES, ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_a_table_made_from_a_model_is_fitted_back_to_its_parameters(family, lobes, doc, want):
    """Each family, conductor and dielectric, one and two lobes, from the grid's starts (none of which is the
    answer): the material's own numbers to 1e-6 relative. A fit that took the model elsewhere than the bin
    centre a table holds, swapped a channel's η and k, or mixed the second lobe in other than (1 − w, w)
    would land elsewhere."""
    table = BRDFTable.from_material(load_material(doc), SHAPE)
    r = fit_table(table, parse_model(family, lobes), "log")
    got = dict(zip(r.names, r.x))
    assert set(got) == set(want)
    for name, v in want.items():
        assert got[name] == pytest.approx(v, rel=1e-6), (name, got[name], v)
    assert r.metrics["log_rms"] < 1e-9 and r.metrics["chi2_dof"] is None  # an analytic table has no errors


def test_schlicks_flaw_at_an_index_near_one():
    """A dielectric of η = 1.05 (F0 = 5.9e-4): the exact Fresnel fits it to rounding, Schlick's cannot. Its
    F0 goes to 0 (the bound) while its (1 − cos)^5 term still rises to 1 at grazing, so it misses the whole
    lobe: the median relative error is about 100 %, and up to 8× above the data at moderate angles, 17× near
    grazing."""
    m = load_material(_mat(ndf="ggx", alpha=0.2, fresnel="dielectric", eta=1.05))
    table = BRDFTable.from_material(m, SHAPE)
    exact = fit_table(table, parse_model("ggx-dielectric"), "log")
    schlick = fit_table(table, parse_model("ggx-schlick"), "log")
    assert dict(zip(exact.names, exact.x))["eta"] == pytest.approx(1.05, rel=1e-6)
    assert exact.metrics["log_rms"] < 1e-9
    f0 = dict(zip(schlick.names, schlick.x))
    assert all(f0[f"f0_{c}"] < 1e-4 for c in "rgb") and set(schlick.at_bound) >= {"f0_r", "f0_g", "f0_b"}
    assert schlick.metrics["log_rms"] > 1e8 * exact.metrics["log_rms"] and schlick.metrics["log_rms"] > 0.01
    d = fit_data(table)
    p, f = schlick.model.eval(d.wi, d.wo)[:, 1], d.f[:, 1]
    rel = np.abs(p - f)[f > 0] / f[f > 0]
    assert np.median(rel) > 0.9 and rel.max() > 10


def _noisy(material, seed, shape=SHAPE, rel=0.03):
    """A table of ``material`` with Gaussian noise of standard deviation ``rel`` of each value (at least 1e-4),
    whose bins carry that as their propagated variance: errors that are honest by construction."""
    truth = BRDFTable.from_material(material, shape)
    rng = np.random.default_rng(seed)
    f = truth.mean
    sd = np.maximum(rel * f, 1e-4)
    has = truth.measured.all(axis=-1)
    t = BRDFTable(shape)
    idx = np.nonzero(has)
    t.add(idx, f[idx] + rng.normal(0.0, 1.0, f[idx].shape) * sd[idx], variances=sd[idx] ** 2)
    return t


@pytest.mark.slow
def test_the_reported_standard_errors_are_honest():
    """Over 40 noise seeds, the parameters' z-scores (fit − truth) / standard error, pooled over the five
    parameters, have standard deviation within 1 ± 0.2 (χ² with the table's own errors; 200 z-scores: the
    sample's own spread is 0.05), each parameter's within 1 ± 0.35 (3 of its sampling spread over 40), and
    χ²/dof is near 1. Standard errors from the coarse subsample's Jacobian (1.6× too large at this size), or
    residuals not divided by the table's errors, put the spread far from 1."""
    m = load_material("plastic-beckmann")
    want = {"alpha": 0.1, "eta": 1.5, "diffuse_r": 0.6, "diffuse_g": 0.08, "diffuse_b": 0.05}
    z = {k: [] for k in want}
    for seed in range(40):
        # bounds that keep one start of each parameter's grid: the errors do not depend on the start
        r = fit_table(_noisy(m, seed, shape=(14, 14, 28)), parse_model("beckmann-dielectric+diffuse"), "chi2",
                      bounds={"alpha": (0.05, 0.2), "eta": (1.4, 1.7), "diffuse": (0.01, 0.9)})
        assert r.metrics["chi2_dof"] == pytest.approx(1.0, abs=0.1)
        for name, x, se in zip(r.names, r.x, r.se):
            z[name].append((x - want[name]) / se)
    pooled = np.concatenate([np.asarray(v) for v in z.values()])
    assert 0.8 <= pooled.std(ddof=1) <= 1.2, pooled.std(ddof=1)
    assert abs(pooled.mean()) < 0.25, pooled.mean()
    for name, zs in z.items():
        assert 0.65 <= np.std(zs, ddof=1) <= 1.35, (name, np.std(zs, ddof=1))


def _shot_noisy(material, seed, shape=(20, 20, 40), c=2e-4):
    """A table as the reducer makes one: noise of variance c · f (photon shot noise), and each bin's variance
    recorded at its own measured value, c · f_measured, the table saying so (VARIANCE_KEY)."""
    from gonio.physics.table import VARIANCE_KEY, VARIANCE_SHOT

    truth = BRDFTable.from_material(material, shape)
    rng = np.random.default_rng(seed)
    idx = np.nonzero(truth.measured.all(axis=-1))
    f = truth.mean[idx]
    y = f + rng.normal(0.0, 1.0, f.shape) * np.sqrt(c * f)
    t = BRDFTable(shape, {VARIANCE_KEY: VARIANCE_SHOT})
    t.add(idx, y, variances=c * np.maximum(y, 1e-6))
    return t


def test_chi2_on_errors_that_follow_the_means_is_reweighted_at_the_model():
    """Errors taken at each bin's own measured value favour the bins whose noise went down: χ² weighted by
    them (Neyman's) fits the diffuse albedo low by about the bins' relative variance, here more than 3
    standard errors in red. Reweighted at the model (what the table's VARIANCE_KEY asks for), every parameter
    is within 3 standard errors and χ²/dof is 1."""
    m = load_material("plastic-beckmann")
    want = {"alpha": 0.1, "eta": 1.5, "diffuse_r": 0.6, "diffuse_g": 0.08, "diffuse_b": 0.05}
    fam = parse_model("beckmann-dielectric+diffuse")
    bounds = {"alpha": (0.05, 0.2), "eta": (1.4, 1.7), "diffuse": (0.01, 0.9)}
    t = _shot_noisy(m, 3)
    r = fit_table(t, fam, "chi2", bounds=bounds)
    assert r.metrics["reweighted"] >= 1 and r.metrics["chi2_dof"] == pytest.approx(1.0, abs=0.05)
    z = {n: (x - want[n]) / se for n, x, se in zip(r.names, r.x, r.se)}
    assert max(abs(v) for v in z.values()) < 3, z
    t.metadata = {}  # the same numbers, the errors taken as they are
    plain = fit_table(t, fam, "chi2", bounds=bounds)
    assert "reweighted" not in plain.metrics
    q = plain.names.index("diffuse_r")
    assert (plain.x[q] - 0.6) / plain.se[q] < -3, plain.x[q]


@pytest.mark.parametrize("metric", ["chi2", "log"])
def test_the_calibration_share_is_the_refit_of_a_scaled_channel(metric):
    """A calibration's error scales a whole channel. The sensitivity the fit reports (a Gauss–Newton step per
    unit scale) predicts what refitting the table with its red channel 0.1 % higher does, to 2 % of the change
    or 1e-3 of a standard error; the diffuse red albedo takes most of it (0.6 · 1e-3 and the red specular's
    share), green and blue next to none. A sign error, a
    missing factor of f, or the wrong channel fails."""
    m = load_material("plastic-beckmann")
    fam = parse_model("beckmann-dielectric+diffuse")
    t = _noisy(m, 2, shape=(14, 14, 28))
    r = fit_table(t, fam, metric)
    scaled = BRDFTable(t.shape, t.metadata)
    idx = np.nonzero(t.measured.all(axis=-1))
    s = np.array([1.001, 1.0, 1.0])
    scaled.add(idx, t.mean[idx] * s, variances=(t.std_error()[idx] * s) ** 2)
    moved = fit_table(scaled, fam, metric, x0=r.x).x - r.x
    predicted = r.scale_sensitivity[:, 0] * 1e-3
    np.testing.assert_allclose(predicted, moved, rtol=0.02, atol=1e-3 * np.nanmax(r.se))
    q = r.names.index("diffuse_r")
    assert moved[q] == pytest.approx(0.6e-3, rel=0.15)  # 0.6 · 1e-3, and the red specular's share
    for other in ("diffuse_g", "diffuse_b"):
        assert abs(moved[r.names.index(other)]) < 0.1 * moved[q]
    se = r.calibration_se([1e-3, 0.0, 0.0])
    np.testing.assert_allclose(se, np.abs(predicted), rtol=1e-12)


def test_the_log_metric_scales_its_covariance_by_the_residual():
    """Under log (no errors used), the standard errors come from the residual variance: the same noisy
    table gives standard errors of the same order as χ²'s, not the (JᵀJ)⁻¹ of unit residuals."""
    m = load_material("plastic-beckmann")
    t = _noisy(m, 5)
    a = fit_table(t, parse_model("beckmann-dielectric+diffuse"), "chi2")
    b = fit_table(t, parse_model("beckmann-dielectric+diffuse"), "log")
    ratio = b.se[0] / a.se[0]
    assert 0.1 < ratio < 10, ratio


def test_the_fitted_material_is_a_material_file_gonio_reads(tmp_path, capsys):
    """gonio fit writes a material file: load_material takes it, gonio table analytic makes the fitted table
    from it, and its comment block carries the table's checksum, the metric and the uncertainties."""
    src = tmp_path / "gold.npz"
    write_table(BRDFTable.from_material(load_material("gold-ggx"), SHAPE), src)
    out = tmp_path / "fitted.toml"
    assert main(["fit", str(src), "--model", "ggx-conductor", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "alpha" in printed and "standard error" in printed and "wrote" in printed
    text = out.read_text()
    assert text.startswith("# fitted by gonio") and "sha256" in text and "metric log" in text
    doc = read_material_file(out)
    assert doc["material"]["alpha"] == pytest.approx(0.2, rel=1e-6)
    assert doc["material"]["k"] == pytest.approx([3.42, 2.35, 1.77], rel=1e-6)
    tab = tmp_path / "again.npz"
    assert main(["table", "analytic", "--material", str(out), "--resolution", "20,20,40", "-o", str(tab)]) == 0
    again, src_t = read_table(tab), read_table(src)
    ok = src_t.measured
    assert np.allclose(again.mean[ok], src_t.mean[ok], rtol=1e-5, atol=1e-9)


def test_compare_prints_every_family_best_first(tmp_path, capsys):
    src = tmp_path / "plastic.npz"
    write_table(BRDFTable.from_material(load_material("plastic-beckmann"), (10, 10, 20)), src)
    assert main(["fit", str(src), "--compare"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("| ") and "model" not in ln]
    assert len(lines) == 8
    assert lines[0].startswith("| beckmann-dielectric+diffuse |")  # the family it was made from, exact, first


@pytest.mark.parametrize("args, message", [
    (["--model", "ggx-velvet"], "unknown model 'ggx-velvet'; known: beckmann-conductor"),
    (["--model", "ggx-conductor", "--bound", "alpha=0.5:0.6"], "exclude every start of the grid"),
    (["--model", "ggx-conductor", "--bound", "alpah=0.1:0.2"], "expected NAME=LO:HI"),
    (["--model", "ggx-conductor", "--metric", "chi2"], "carries no standard errors"),
    (["--model", "ggx-conductor", "--cutoff-deg", "95"], "an angle in (0, 90]"),
    (["--model", "ggx-conductor", "--bound", "alpha=0.1:0.1"], "LO < HI"),
    (["--model", "ggx-conductor", "--bound", "second_alpha=0.01:0.1"], "give --lobes 2"),
    (["--model", "ggx-conductor", "--out", "{tmp}/gold.npz"], "is a file; --out names a folder"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, args, message):
    src = tmp_path / "gold.npz"
    write_table(BRDFTable.from_material(load_material("gold-ggx"), (20, 20, 40)), src)
    out = tmp_path / "fitted.toml"
    assert main(["fit", str(src), *[a.format(tmp=tmp_path) for a in args], "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()
    assert main(["fit", str(src), "--model", "ggx-conductor", "-o", str(tmp_path / "nowhere" / "f.toml")]) == 2


def test_a_luminance_fit_of_two_lobes_gives_grey_parameters():
    """--channels luminance with a second lobe: the one-lobe optimum's grey parameters seed the second lobe
    (they came back as three equal channels and did not fit the one-wide slots)."""
    m = load_material(_mat(ndf="ggx", alpha=0.25, fresnel="dielectric", eta=1.45, diffuse=0.3, second_alpha=0.04,
                           second_weight=0.4))
    r = fit_table(BRDFTable.from_material(m, (12, 12, 24)), parse_model("ggx-dielectric+diffuse", 2), "log",
                  "luminance")
    got = dict(zip(r.names, r.x))
    assert set(got) == {"alpha", "eta", "diffuse", "second_alpha", "second_weight"}
    assert got["alpha"] == pytest.approx(0.25, rel=1e-4) and got["second_weight"] == pytest.approx(0.4, rel=1e-4)


def test_a_table_with_no_measured_bins_is_refused(tmp_path, capsys):
    src = tmp_path / "empty.npz"
    write_table(BRDFTable((20, 20, 40)), src)
    out = tmp_path / "fitted.toml"
    assert main(["fit", str(src), "--model", "ggx-conductor", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no measured bins" in err[0] and not out.exists()


def test_a_rendered_lambertian_sphere_is_albedo_over_pi_times_the_cosine():
    """One bounce under a point light of unit irradiance: a Lambertian sphere's radiance is ρ/π · cos(n, L),
    at every pixel (a frame built wrong, or the cosine of the view instead of the light, fails)."""
    from gonio.physics.brdf import Lambert
    from gonio.studies.fitplots import SPHERE_LIGHT, render_sphere

    size = 64
    img = render_sphere(Lambert(np.array([0.5, 0.25, 0.125])).eval, size=size)
    y, x = np.mgrid[1:-1:size * 1j, -1:1:size * 1j]
    r2 = x * x + y * y
    on = r2 < 1
    n = np.stack([x, y, np.sqrt(np.clip(1 - r2, 0, None))], axis=-1)
    ell = SPHERE_LIGHT / np.linalg.norm(SPHERE_LIGHT)
    want = np.clip(n @ ell, 0, None)[..., None] * np.array([0.5, 0.25, 0.125]) / np.pi
    assert np.allclose(img[on], want[on], atol=1e-12) and np.all(img[~on] == 0)


def test_fit_out_writes_its_pictures(tmp_path, capsys):
    src = tmp_path / "gold.npz"
    write_table(BRDFTable.from_material(load_material("gold-ggx"), (20, 20, 40)), src)
    assert main(["fit", str(src), "--model", "ggx-schlick", "-o", str(tmp_path / "f.toml"), "--out",
                 str(tmp_path / "plots"), "--truth", "gold-ggx"]) == 0
    for name in ("slices.png", "residuals.png", "spheres.png"):
        p = tmp_path / "plots" / name
        assert p.stat().st_size > 10_000 and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"




@pytest.mark.slow
@pytest.mark.parametrize("rig_name, material, family, stride, truth", [
    ("sphere", "plastic-beckmann", "beckmann-dielectric+diffuse", (1, 15, 1),
     {"alpha": 0.1, "eta": 1.5, "diffuse_r": 0.6, "diffuse_g": 0.08, "diffuse_b": 0.05}),
    ("gonio4", "gold-ggx", "ggx-conductor", (30, 30, 60),
     {"alpha": 0.2, "eta_r": 0.18, "eta_g": 0.42, "eta_b": 1.37, "k_r": 3.42, "k_g": 2.35, "k_b": 1.77}),
])
def test_a_table_measured_on_the_simulated_rig_is_fitted_back_with_its_run(tmp_path, rig_name, material, family,
                                                                           stride, truth):
    """Measured with noise on each test rig and fitted by χ²: at the bins' centres the fit is off by more than
    3 of its standard errors and χ²/dof is over 1.2 (the pixels within a bin do not spread evenly; on the
    demo's denser tables, 100 standard errors); with the run, each bin's model
    value the average over its own pixels and the χ² reweighted at the model (the table's errors follow its
    means), χ²/dof is 1 and every parameter is within 3 standard errors of the scene's material. Weighted by
    the errors as they are, the sphere's red albedo is 5 standard errors low."""
    from gonio.acquisition.engine import AcquireOptions, acquire
    from gonio.acquisition.planfile import write_plan
    from gonio.acquisition.planner import PlanOptions, make_plan
    from gonio.reduction.hdr import NoiseModel
    from gonio.reduction.reducer import reduce_run
    from gonio.rigs.caldocs import Calibration
    from gonio.rigs.rigfile import load_rig
    from gonio.studies.fitrun import fit_with_run
    from tests.helpers import GONIO4_320, NOISY_SCENE, SPHERE_256

    rig = load_rig(SPHERE_256 if rig_name == "sphere" else GONIO4_320)
    write_plan(make_plan(rig, PlanOptions("merl-grid", stride=stride, prior=material)), tmp_path / "plan.json")
    (tmp_path / "scene.toml").write_text(NOISY_SCENE.format(seed=1, material=material))
    acquire(AcquireOptions(rig, str(tmp_path / "plan.json"), str(tmp_path / "run"), scene=str(tmp_path / "scene.toml"),
                           quiet=True))
    cal, noise = Calibration((3.0e5, 3.5e5, 2.5e5)), NoiseModel(2.0, 3.0)  # the scene's exact K
    table, _ = reduce_run(tmp_path / "run", rig, cal, noise)
    fam = parse_model(family)
    plain = fit_table(table, fam, "chi2")
    # at the centres: χ²/dof 1.43 on the sphere, 9.7 on gonio4; a parameter 3.6 and 9.5 standard errors off
    assert plain.metrics["chi2_dof"] > 1.2
    assert max(abs(x - truth[n]) / se for n, x, se in zip(plain.names, plain.x, plain.se)) > 3
    r, rounds = fit_with_run(table, fam, tmp_path / "run", rig, cal, noise, "chi2")
    assert r.metrics["chi2_dof"] == pytest.approx(1.0, abs=0.05) and 2 <= len(rounds) <= 5
    for n, x, se in zip(r.names, r.x, r.se):
        assert abs(x - truth[n]) < 3 * se, (n, x, truth[n], se)


def _few_bins(material, seed, bins, shape=(6, 6, 12), rel=0.03):
    """A table of ``material`` measured in only the ``bins`` (flat indices into the bins whose centre pair is
    above the horizon), Gaussian noise of sd ``rel`` of each value, that sd its error. Returns the table and,
    per measured bin, (ωi, ωo) at its centre, the noisy value and its sd — written here from the bin
    centres ((i + ½)/n)² π/2, (j + ½)(π/2)/n, (k + ½)π/n and the half/difference frame, not read back through
    the fit."""
    from gonio.physics.geometry import from_half_diff
    from gonio.physics.table import bin_angles

    th, td, pd = bin_angles(shape)
    I, J, K = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
    wi, wo = (np.asarray(w) for w in from_half_diff(th[I], td[J], pd[K]))
    up = np.nonzero(((wi[..., 2] > 1e-3) & (wo[..., 2] > 1e-3)).ravel())[0]
    pick = up[np.asarray(bins)]
    idx = np.unravel_index(pick, shape)
    rng = np.random.default_rng(seed)
    f = material.eval(wi[idx], wo[idx])
    sd = np.maximum(rel * f, 1e-4)
    y = f + rng.normal(0.0, 1.0, f.shape) * sd
    t = BRDFTable(shape)
    t.add(idx, y, variances=sd**2)
    return t, wi[idx], wo[idx], y, sd


def test_chi2_per_degree_of_freedom_counts_the_parameters():
    """Twelve bins (36 residuals) and five parameters: χ²/dof is Σ ((f_model − f)/σ)² / (36 − 5), computed
    here from the fitted material's own evaluation at the bin centres — n/m = 14 %, which a χ²/dof that
    forgot the parameters (Σ/36) cannot hide at this tolerance; the reported dof is 31 and χ² (the cost) the
    sum itself."""
    m = load_material("plastic-beckmann")
    t, wi, wo, y, sd = _few_bins(m, 11, np.arange(0, 120, 10))
    r = fit_table(t, parse_model("beckmann-dielectric+diffuse"), "chi2")
    chi2 = float(np.sum(((r.model.eval(wi, wo) - y) / sd) ** 2))
    assert r.n_bins == 12 and r.dof == 36 - 5
    assert r.cost == pytest.approx(chi2, rel=1e-9)
    assert r.metrics["chi2_dof"] == pytest.approx(chi2 / 31, rel=1e-9)


def test_the_two_lobe_covariance_is_the_gauss_newton_one_after_the_lobes_are_swapped():
    """A two-lobe fit refined from the swapped representation (α = 0.08, α₂ = 0.3, w = 0.7) is reported with
    the sharper lobe second (α = 0.3, α₂ = 0.08, w = 0.3). Its standard errors and correlations are those of
    (JᵀJ)⁻¹ with J the χ² residuals' Jacobian in the reported parameters, taken here by central differences of
    the material's own evaluation: swapping the lobes maps w to 1 − w, which flips the sign of w's column —
    without it w's correlations with α, η, α₂ come out with the wrong sign."""
    truth = {"alpha": 0.3, "eta": 1.5, "second_alpha": 0.08, "second_weight": 0.3}
    mat = load_material(_mat(ndf="ggx", fresnel="dielectric", **truth))
    t, wi, wo, y, sd = _few_bins(mat, 3, np.arange(0, 600, 2), shape=(12, 12, 24))
    r = fit_table(t, parse_model("ggx-dielectric", 2), "chi2", x0=[0.08, 1.5, 0.3, 0.7])
    assert r.names == list(truth) and not r.at_bound
    assert r.x[0] > r.x[2] and r.x == pytest.approx(list(truth.values()), rel=0.05)

    def residuals(x):
        doc = _mat(ndf="ggx", fresnel="dielectric", **dict(zip(r.names, (float(v) for v in x))))
        return (((load_material(doc).eval(wi, wo) - y) / sd)).ravel()

    J = np.empty((y.size, 4))
    for q in range(4):
        h = 1e-6 * abs(r.x[q])
        up, down = r.x.copy(), r.x.copy()
        up[q] += h
        down[q] -= h
        J[:, q] = (residuals(up) - residuals(down)) / (2 * h)
    cov = np.linalg.inv(J.T @ J)
    se = np.sqrt(np.diag(cov))
    np.testing.assert_allclose(r.se, se, rtol=0.02)
    np.testing.assert_allclose(r.corr, cov / np.outer(se, se), atol=0.02)
    assert abs(r.corr[0, 3]) > 0.3  # w is correlated with α: a sign error shows


def test_only_the_starts_nearest_the_table_are_optimised(monkeypatch):
    """Decision 0040: of a conductor's 18 grid starts, the SCREENED_STARTS whose cost at the start is lowest are
    optimised. Gold's lobe (α 0.2) is nowhere near the grid's α 0.03: none of those six is kept, and the fit
    still lands on gold. Stops a screen that keeps the worst starts (the exact-table tests above pass even
    then), or one that keeps them all (the cost it was made to save)."""
    from gonio.studies import fit as fitmod

    coarse = []
    real = fitmod._lsq

    def recording(fun, x0, lo, hi, tight, most):
        if not tight:  # the coarse pass, one call per start optimised
            coarse.append(np.array(x0))
        return real(fun, x0, lo, hi, tight, most)

    monkeypatch.setattr(fitmod, "_lsq", recording)
    table = BRDFTable.from_material(load_material("gold-ggx"), SHAPE)
    r = fit_table(table, parse_model("ggx-conductor", 1), "log")
    assert r.starts == 18 and len(coarse) == fitmod.SCREENED_STARTS == 6
    assert all(x[0] >= 0.1 for x in coarse), [x[0] for x in coarse]  # α is the first parameter
    assert dict(zip(r.names, r.x))["alpha"] == pytest.approx(0.2, rel=1e-6)
