"""gonio demo (issue 14, items 6, 8, 12): each phase says what it did when
stderr is not a terminal, the plan's prior is the scene's own material, and
the run records (and carries) the white reference it is reduced with."""

import contextlib
import io
import json

import pytest

from gonio.acquisition.planfile import summary
from gonio.rigs.rigfile import load_rig
from gonio.studies.demo import run_demo
from tests.helpers import SPHERE_256

PHASES = ("white reference", "plan", "acquire", "reduce", "ground truth", "report")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "d"
    err = io.StringIO()  # not a terminal: no bars, one line per phase
    with contextlib.redirect_stderr(err):
        lines = run_demo(out, load_rig(SPHERE_256), quick=True)
    return out, lines, err.getvalue()


@pytest.mark.slow
def test_each_phase_prints_one_line_off_a_terminal(demo):
    out, _, err = demo
    got = err.splitlines()
    assert [g.split(":")[0] for g in got] == list(PHASES), got
    assert all(g.endswith(" s") and " in " in g for g in got)
    plan = json.loads((out / "plan.json").read_text())
    assert got[1].startswith(f"plan: {len(plan['poses'])} poses")
    assert "\r" not in err  # no bar drawn into a log


@pytest.mark.slow
def test_the_plan_assumes_the_scenes_material(demo):
    out, lines, _ = demo
    plan = json.loads((out / "plan.json").read_text())
    prior = plan["exposure"]["prior"]
    assert prior["material"]["name"] == "plastic-beckmann"  # the scene's, not "generic-prior"
    from gonio.studies.demo import scene_prior

    assert prior == scene_prior(load_rig(SPHERE_256).scene)
    assert not any("generic material" in x for x in summary(plan))
    assert any(f"for {plan['estimate']['frames']} frames" in x for x in lines)


@pytest.mark.slow
def test_the_demo_run_carries_its_white_reference(demo):
    out, _, _ = demo
    (rec,) = json.loads((out / "run" / "manifest.json").read_text())["calibration"]
    assert rec["kind"] == "radiometric"
    assert (out / "run" / rec["path"]).read_bytes() == (out / "calibration.json").read_bytes()


def test_quiet_prints_no_progress(tmp_path, capsys, monkeypatch):
    # the phases without the work: what quiet means for each of them
    import gonio.studies.demo as demo_mod

    class Stop(Exception):
        pass

    def no_acquire(opt):
        raise Stop

    monkeypatch.setattr(demo_mod, "acquire", no_acquire)
    with pytest.raises(Stop):
        run_demo(tmp_path / "q", load_rig(SPHERE_256), quick=True, quiet=True)
    assert capsys.readouterr().err == ""
    with pytest.raises(Stop):
        run_demo(tmp_path / "v", load_rig(SPHERE_256), quick=True)
    assert [x.split(":")[0] for x in capsys.readouterr().err.splitlines()] == ["white reference", "plan"]


def test_the_demo_ends_by_fitting_the_scenes_family_beside_the_truth(demo):
    """The measured table fitted with the scene's own family (plastic: Beckmann dielectric + diffuse), each
    bin's model averaged over the run's pixels: every parameter printed with its standard error beside the
    truth, within 3 of them, and fitted.toml loads."""
    from gonio.physics.brdf import load_material

    out, lines, _ = demo
    i = next(k for k, x in enumerate(lines) if x.startswith("fit of the scene's family (beckmann-dielectric+diffuse"))
    rows = {x.split()[0]: x.split() for x in lines[i + 1 : i + 6]}
    assert set(rows) == {"alpha", "eta", "diffuse_r", "diffuse_g", "diffuse_b"}
    truth = {"alpha": 0.1, "eta": 1.5, "diffuse_r": 0.6, "diffuse_g": 0.08, "diffuse_b": 0.05}
    for name, row in rows.items():
        assert row[2] == "±" and row[-2] == "truth" and float(row[-1]) == truth[name]
        assert row[4] == "(calibration" and 0 < float(row[5].rstrip(")")) <= float(row[3])
        assert abs(float(row[1]) - truth[name]) < 3 * float(row[3]), row  # within 3 standard errors
    load_material(out / "fitted.toml")


@pytest.mark.slow
def test_gonio_fit_with_the_run_lists_the_calibrations_share(demo, tmp_path, capsys):
    """gonio fit --run on the demo's table: each parameter's standard error with the white reference's share
    (the run's own calibration, K's relative error) beside it, no larger than the whole; the material loads.
    Every share 0 (the calibration not passed on) or above the total fails."""
    from gonio.cli.main import main
    from gonio.physics.brdf import load_material

    out = demo[0]
    rc = main(["fit", str(out / "table.npz"), "--model", "beckmann-dielectric+diffuse", "--metric", "chi2",
               "--run", str(out / "run"), "-o", str(tmp_path / "f.toml")])
    text = capsys.readouterr().out
    assert rc == 0, text
    lines = text.splitlines()
    i = next(k for k, x in enumerate(lines) if x.startswith("parameter "))
    assert lines[i].endswith("of which the calibration's")
    for row in (x.split() for x in lines[i + 1 : i + 6]):
        total, cal = float(row[2]), float(row[3])
        assert 0 < cal <= total, row
    load_material(tmp_path / "f.toml")


@pytest.mark.slow
def test_the_demo_of_an_anisotropic_scene_measures_it_in_4d(tmp_path):
    """gonio demo --scene sim:gonio4-aniso (issue 31), on the small gonio4 rig: an anisotropic plan, a 4D table
    whose errors hold against the truth over its pixels, anisotropic beyond them, and the aniso- family's fit with
    the tangent; no MERL .binary or isotropic slices. Fails where the demo takes the isotropic path for an
    anisotropic scene (a MERL table, the tangent never fitted) or renders the rig's own scene instead."""
    from gonio.physics.table.formats import read_aniso_npz
    from gonio.rigs.scenes import resolve_scene
    from tests.helpers import GONIO4_320

    lines = run_demo(tmp_path / "d", load_rig(GONIO4_320), quick=True, quiet=True,
                     scene=resolve_scene("sim:gonio4-aniso"))
    text = "\n".join(lines)
    assert "brushed-aluminium-turned" in lines[0] and "anisotropic table: 4 × 6 × 4 × 4 bins" in text
    t = read_aniso_npz(tmp_path / "d" / "table.npz")
    assert t.isotropy()["p_value"] < 1e-6
    report = json.loads((tmp_path / "d" / "report.json").read_text())
    assert abs(report["metrics_vs_pixel_truth"]["z"]["std"] - 1.0) < 0.15
    tangent = next(ln for ln in lines if ln.strip().startswith("tangent"))
    assert abs(float(tangent.split()[1]) - 17.0) < 0.5  # one round of the pixels' correction (--quick)
    assert not (tmp_path / "d" / "table.binary").exists() and not (tmp_path / "d" / "slices.png").exists()


def test_a_bundled_scene_is_found_by_name_and_an_unknown_one_named_with_the_bundled_ones(tmp_path):
    from gonio.base.errors import InputError
    from gonio.rigs.scenes import resolve_scene

    assert resolve_scene("sim:gonio4-aniso").name == "gonio4-aniso-scene.toml"
    with pytest.raises(InputError, match="bundled: .*sim:gonio4-aniso"):
        resolve_scene("sim:gonio5")
    with pytest.raises(InputError, match="no such scene file"):
        resolve_scene(str(tmp_path / "none.toml"))
