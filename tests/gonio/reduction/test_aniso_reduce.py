"""Reducing an anisotropic run (issue 31): the plan's 4D table, honest errors against the simulator's truth over the
same pixels, the compiled and numpy paths alike, live reduction and Dask's chunks the same table, and an isotropic
material measured anisotropically flat in φh within its errors."""

import json

import numpy as np
import pytest

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import run_frames
from gonio.physics.brdf import load_material, resolve_material
from gonio.base.tomlfile import read_toml
from gonio.physics.table.aniso import AnisoTable
from gonio.reduction import fused, reducer
from gonio.reduction.hdr import NoiseModel
from gonio.rigs.caldocs import Calibration
from gonio.rigs.rigfile import load_rig
from gonio.studies.truth import truth_as_measured
from tests.helpers import GONIO4_320, NOISY_SCENE

pytestmark = pytest.mark.slow

CAL = Calibration((3.0e5, 3.5e5, 2.5e5))
RUNS = {"brushed": ("brushed-aluminium", (4, 6, 4, 4), (1, 1, 2, 2)),
        "plastic": ("plastic-beckmann", (4, 8, 4, 4), (1, 1, 2, 2))}
#: the brushed sample is mounted turned: its anisotropy's axis 17° from the sample's x (what the fit recovers); one
#: lobe (no Kulla–Conty), so that the fitted family holds the truth
TANGENT_DEG = 17.0
TURNED = {"name": "brushed-turned", "model": "microfacet", "ndf": "ggx", "alpha_x": 0.35, "alpha_y": 0.08,
          "fresnel": "conductor", "eta": [1.66, 0.96, 0.62], "k": [8.1, 6.7, 5.4], "tangent_deg": TANGENT_DEG}
SCENE = NOISY_SCENE.replace('material = "{material}"\n', "") + "[material]\n" + "".join(
    f"{k} = {json.dumps(v)}\n" for k, v in TURNED.items())


def _material(name):
    if name == "brushed-aluminium":  # the scene's: turned, one lobe
        return load_material({"material": TURNED})
    return load_material(read_toml(resolve_material(name), "material"), name=name)


@pytest.fixture(scope="module", params=list(RUNS))
def a_run(request, tmp_path_factory):
    material, shape, stride = RUNS[request.param]
    tmp = tmp_path_factory.mktemp("aniso")
    rig = load_rig(GONIO4_320)
    opt = PlanOptions("merl-grid", stride=stride, prior=material, anisotropic=True, table=shape)
    write_plan(make_plan(rig, opt), tmp / "plan.json")
    scene = SCENE.format(seed=5) if request.param == "brushed" else NOISY_SCENE.format(seed=5, material=material)
    (tmp / "scene.toml").write_text(scene)
    acquire(AcquireOptions(rig, str(tmp / "plan.json"), str(tmp / "run"), scene=str(tmp / "scene.toml"), quiet=True))
    return request.param, rig, tmp / "run", shape


def test_the_run_reduces_into_its_plan_s_table_with_honest_errors(a_run):
    """z = (mean − truth over the same pixels) / standard error has σ 1 ± 0.1: fails with a variance left
    unpropagated (σ ≫ 1), a φh bin taken from the wrong axis (truth and table binned apart: |z| ≫ 1), or the
    table made in MERL's bins."""
    name, rig, run, shape = a_run
    table, rep = reducer.reduce_run(run, rig, CAL)
    assert isinstance(table, AnisoTable) and table.shape == shape and rep["complete"]
    truth, has = truth_as_measured(run, rig, _material(RUNS[name][0]), CAL, NoiseModel())
    m = table.measured
    np.testing.assert_array_equal(m, has)
    se = table.std_error()
    z = ((table.mean - truth) / np.where(m, se, 1.0))[m & (se > 0)]
    assert z.size > 150
    assert abs(np.std(z) - 1.0) < 0.1 and abs(np.mean(z)) < 0.2


def test_the_compiled_pass_is_the_numpy_reducer_s_in_4d(a_run, monkeypatch):
    _, rig, run, _ = a_run
    a, ra = reducer.reduce_run(run, rig, CAL)
    monkeypatch.setattr(fused, "AVAILABLE", False)
    b, rb = reducer.reduce_run(run, rig, CAL)
    assert ra["samples"] == rb["samples"] > 1000
    np.testing.assert_array_equal(a.count, b.count)
    m = b.count > 0
    assert np.max(np.abs(a.mean[m] - b.mean[m]) / (np.abs(b.mean[m]) + b.std_error()[m])) < 1e-9


def test_live_reduction_and_dask_chunks_give_reduce_s_table(a_run):
    """The live table (acquire --reduce) and Dask's sparse chunks, merged, are reduce's in chunks of one pose, bit
    for bit: fails where either makes an isotropic table of a 4D run (the shape read from the plan)."""
    from gonio.reduction.distributed import RunJob, _chunk_task, _merge_sparse
    from gonio.reduction.live import LiveReduction
    from gonio.reduction.reducer import chunks_of

    _, rig, run, shape = a_run
    ref, _ = reducer.reduce_run(run, rig, CAL, chunk_poses=1)
    live = LiveReduction(rig, CAL, shape=reducer.run_table_shape(run))
    by_pose, _ = run_frames(run)
    for p in sorted(by_pose):
        live.add_pose(run, p, by_pose[p])
    got, _ = live.result(run)
    job = RunJob(run, rig, CAL)
    assert job.shape == shape
    chunks = [_chunk_task(str(run), job.rig, job.cal, job.noise, c, job.shape, None, None)
              for c in chunks_of(by_pose, 3)]
    dask_like, _ = _merge_sparse(chunks)
    ref3, _ = reducer.reduce_run(run, rig, CAL, chunk_poses=3)
    for t, r in ((got, ref), (dask_like, ref3)):
        assert isinstance(t, AnisoTable)
        for f in AnisoTable.STATISTICS:
            np.testing.assert_array_equal(getattr(t, f), getattr(r, f))


def test_an_isotropic_material_measured_anisotropically_is_flat_in_phi_h(a_run):
    """Within its standard errors (χ²/dof ≈ 1, p > 0.01), and the brushed metal is not: fails where the frames of
    a row see different parts of their bins (the square's corners turned: 4 % and χ²/dof 1,600 for the plastic)."""
    name, rig, run, _ = a_run
    table, _ = reducer.reduce_run(run, rig, CAL)
    iso = table.isotropy()
    if name == "plastic":
        assert iso["rows"] >= 20 and iso["p_value"] > 0.01 and 0.6 < iso["chi2_per_dof"] < 1.5
        assert iso["relative_rms"] < 0.005
    else:
        assert iso["p_value"] < 1e-6 and iso["relative_rms"] > 0.05


def test_an_isotropic_plan_and_reduction_of_an_anisotropic_sample_say_what_they_fold_away(tmp_path, capsys):
    """The plan's summary (from its prior) and `gonio reduce` (from the run's simulated scene) warn; an isotropic
    scene's run does not. Fails where the check looks at the wrong lobe or at the table instead of the sample."""
    from gonio.cli.main import main

    cal = ["--calibration", str(tmp_path / "cal.json")]
    assert main(["calibrate", "white-reference", "--rig", GONIO4_320, "-o", str(tmp_path / "cal.json")]) == 0
    for material, warned in (("brushed-aluminium", True), ("gold-ggx", False)):
        d = tmp_path / material
        d.mkdir()
        (d / "scene.toml").write_text(NOISY_SCENE.format(seed=5, material=material))
        assert main(["plan", "--rig", GONIO4_320, "--stride", "45,45,90", "--prior", material,
                     "-o", str(d / "plan.json")]) == 0
        assert ("the prior is anisotropic (alpha_x 0.35, alpha_y 0.08)" in capsys.readouterr().out) is warned
        assert main(["acquire", "--rig", GONIO4_320, "--plan", str(d / "plan.json"), "--scene", str(d / "scene.toml"),
                     "--out", str(d / "run"), "--quiet"]) == 0
        capsys.readouterr()
        assert main(["reduce", str(d / "run"), *cal, "-o", str(d / "t.npz"), "--quiet"]) == 0
        out = capsys.readouterr().out
        assert ("warning: the run's scene renders an anisotropic material" in out) is warned


def test_the_fit_with_the_run_recovers_the_sample_within_its_errors(a_run, request):
    """`gonio fit TABLE --run RUN` of the 4D table (issue 31): the turned brushed metal's αx, αy, η, k within 3
    standard errors and its tangent — the angle between its anisotropy's axis and the spin's zero, the tangent
    calibration fitted from the measured highlight — within 0.2° of the scene's; the plastic's isotropic family
    on its 4D table likewise. Fails with the tangent turned the wrong way in the model, the fit's bins without φh,
    or the bins' pixel corrections left out (the centre values of these coarse bins put the tangent 0.3° and η
    hundreds of errors away)."""
    from gonio.studies.fit import parse_model
    from gonio.studies.fitrun import fit_with_run

    name, rig, run, _ = a_run
    if name == "plastic":  # a known gap, kept in view: it passes once the fit models what these coarse bins hold
        request.applymarker(pytest.mark.xfail(strict=True, reason="the isotropic family on this coarse 4D table "
                                              "comes to α 0.10077 ± 1.8e-6 with --run (430 errors; issue 31's note)"))
    table, _ = reducer.reduce_run(run, rig, CAL)
    if name == "brushed":
        family, truth = parse_model("aniso-ggx-conductor"), {"alpha_x": 0.35, "alpha_y": 0.08, "tangent": TANGENT_DEG,
                                                            "eta_r": 1.66, "eta_g": 0.96, "eta_b": 0.62,
                                                            "k_r": 8.1, "k_g": 6.7, "k_b": 5.4}
    else:
        family, truth = parse_model("beckmann-dielectric+diffuse"), {"alpha": 0.1, "eta": 1.5}
    r, _ = fit_with_run(table, family, run, rig, CAL, NoiseModel(), metric="chi2")
    got = dict(zip(r.names, zip(r.x, r.se)))
    for k, v in truth.items():
        x, se = got[k]
        assert abs(x - v) < 3 * se, (k, x, se, v)
    if name == "brushed":
        assert abs(got["tangent"][0] - TANGENT_DEG) < 0.2
    assert 0.8 < r.metrics["chi2_dof"] < 1.3


def test_gonio_fit_with_the_run_records_the_tangent_in_the_run(a_run, tmp_path, capsys):
    """The tangent calibration is written into the run (tangent.json, with its error and the table it came from)
    and into the fitted material (tangent_deg); an isotropic family records none."""
    from gonio.cli.main import main
    from gonio.physics.table.formats import write_npz

    name, rig, run, _ = a_run
    if name == "plastic":
        pytest.skip("the brushed run's: the plastic has no tangent")
    table, _ = reducer.reduce_run(run, rig, CAL)
    write_npz(table, tmp_path / "t.npz")
    assert main(["calibrate", "white-reference", "--rig", GONIO4_320, "-o", str(tmp_path / "cal.json")]) == 0
    args = ["fit", str(tmp_path / "t.npz"), "--run", str(run), "--calibration", str(tmp_path / "cal.json"),
            "--metric", "chi2"]
    (run / "tangent.json").unlink(missing_ok=True)
    assert main([*args, "--model", "ggx-conductor", "-o", str(tmp_path / "iso.toml")]) == 0
    assert not (run / "tangent.json").exists()
    assert main([*args, "--model", "aniso-ggx-conductor", "-o", str(tmp_path / "f.toml")]) == 0
    out = capsys.readouterr().out
    rec = json.loads((run / "tangent.json").read_text())
    assert rec["format"] == "gonio-tangent-calibration" and abs(rec["tangent_deg"] - TANGENT_DEG) < 0.2
    assert 0 < rec["stderr_deg"] < 0.05 and rec["table"] == str(tmp_path / "t.npz")
    assert f"{rec['tangent_deg']:.4f}°" in out and "recorded in" in out
    assert read_toml(tmp_path / "f.toml", "material")["material"]["tangent_deg"] == pytest.approx(rec["tangent_deg"])


def test_acquire_reduce_writes_the_plan_s_4d_table_and_refuses_a_merl_one(tmp_path, capsys):
    """acquire --reduce takes the table's shape from the plan (a MERL-shaped live table of a 4D run would be
    silently isotropic), and a .binary output for a 4D run is refused before anything runs."""
    from gonio.cli.main import main
    from gonio.physics.table.formats import read_aniso_npz

    assert main(["plan", "--rig", GONIO4_320, "--anisotropic", "--resolution", "2,3,2,2", "--prior",
                 "brushed-aluminium", "-o", str(tmp_path / "p.json")]) == 0
    assert main(["calibrate", "white-reference", "--rig", GONIO4_320, "-o", str(tmp_path / "cal.json")]) == 0
    base = ["acquire", "--rig", GONIO4_320, "--plan", str(tmp_path / "p.json"), "--calibration",
            str(tmp_path / "cal.json"), "--quiet"]
    assert main([*base, "--out", str(tmp_path / "bad"), "--reduce", str(tmp_path / "t.binary")]) == 2
    assert "a MERL .binary holds isotropic tables only" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    assert main([*base, "--out", str(tmp_path / "run"), "--reduce", str(tmp_path / "t.npz")]) == 0
    assert read_aniso_npz(tmp_path / "t.npz").shape == (2, 3, 2, 2)
