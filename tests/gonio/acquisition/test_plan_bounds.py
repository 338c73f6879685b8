"""Plan settings, rig sizes and scene values outside their documented bounds are refused
at the validation layer, with one InputError each (issue 15, item 12)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from gonio.acquisition.planner import MAX_SAMPLES, PlanOptions, make_plan, max_snr
from gonio.base.errors import InputError
from gonio.cli.main import main
from gonio.rigs.rigfile import load_rig
from simulator.scene import load_scene
from tests.helpers import GONIO4_320


@pytest.mark.parametrize("kw, option", [
    ({"seed": -1}, "--seed"),
    ({"seed": 2**64}, "--seed"),
    ({"samples": 10_000_000_000_000}, "--samples"),
    ({"samples": 0}, "--samples"),
    ({"snr": math.inf}, "--snr"),
    ({"snr": math.nan}, "--snr"),
    ({"snr": 0.0}, "--snr"),
    ({"stride": (0, 8, 16)}, "--stride"),
    ({"stride": (8, 8, 1000)}, "--stride"),
    ({"gain": -1.0}, "gain"),
    ({"gain": math.nan}, "gain"),
    ({"gain": 1e308}, "gain"),
    ({"headroom": 1.0}, "headroom"),
    ({"repeats": 0}, "repeats"),
    ({"scheme": "nope"}, "--scheme"),
])
def test_plan_options_out_of_bounds(kw, option):
    with pytest.raises(InputError) as e:
        PlanOptions(**kw)
    assert e.value.source == option


def test_plan_options_at_the_bounds_are_accepted():
    PlanOptions("uniform", samples=MAX_SAMPLES, seed=2**63 - 1, snr=1e4)
    PlanOptions("merl-grid", stride=(90, 90, 180))


def test_make_plan_refuses_an_snr_no_frame_reaches():
    rig = load_rig(GONIO4_320)
    # independently: 4095 DN × 0.8 (headroom) × 2 e-/DN = 6552 e-, read noise 3 e-
    e = (rig.white_level - rig.black_level) * 0.8 * rig.radiometry.electrons_per_dn
    ceiling = e / math.sqrt(e + rig.radiometry.read_noise_e ** 2)
    assert max_snr(rig) == pytest.approx(ceiling, rel=1e-12)
    with pytest.raises(InputError, match="beyond what one frame"):
        make_plan(rig, PlanOptions("merl-grid", stride=(45, 45, 90), snr=ceiling * 1.01))


@pytest.mark.parametrize("argv", [["--seed", "-1"], ["--samples", "10000000000000", "--scheme", "uniform"],
                                  ["--snr", "inf"]])
def test_plan_command_refuses_in_one_line(tmp_path, capsys, argv):
    out = tmp_path / "p.json"
    code = main(["plan", "--rig", GONIO4_320, "-o", str(out), *argv])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert argv[0] in err
    assert not out.exists()


def _rig_file(tmp_path, old, new):
    text = Path(GONIO4_320).read_text()
    assert old in text
    p = tmp_path / "rig.toml"
    p.write_text(text.replace(old, new).replace('scene = "../../../gonio/data/rigs/gonio4-scene.toml"', ""))
    return p


@pytest.mark.parametrize("old, new, field", [
    ("width = 320", "width = 10000000000000", "[camera].width"),
    ("height = 240", "height = 100000", "[camera].height"),
    ("width = 320", "width = 40000", "[camera].width"),  # 40,000 × 240 fine: the side alone is not the limit
])
def test_rig_sensor_size_bound(tmp_path, old, new, field):
    p = _rig_file(tmp_path, old, new)
    if new == "width = 40000":
        assert load_rig(str(p)).camera.width == 40000
        p = _rig_file(tmp_path, "height = 240", "height = 40000")
        p.write_text(p.read_text().replace("width = 320", "width = 40000"))
    with pytest.raises(InputError) as e:
        load_rig(str(p))
    assert e.value.field == field


def _scene(**light):
    return {"scene": {"seed": 1, "material": "gold-ggx"}, "light": light}


@pytest.mark.parametrize("doc, field", [
    (_scene(intensity=1e308), "[light].intensity"),
    (_scene(intensity=[1.0, 1e7, 1.0]), "[light].intensity"),
    (_scene(warmup_s=1e300), "[light].warmup_s"),
    ({"scene": {"seed": 2**64, "material": "gold-ggx"}}, "[scene].seed"),
    ({"scene": {"material": "gold-ggx"}, "sensor": {"sensitivity": 1e300}}, "[sensor].sensitivity"),
    ({"scene": {"material": "gold-ggx"}, "sensor": {"electrons_per_dn": 1e300}}, "[sensor].electrons_per_dn"),
])
def test_scene_value_bounds(doc, field):
    with pytest.raises(InputError) as e:
        load_scene(doc)
    assert e.value.field == field


def test_scene_values_at_the_bounds_are_accepted():
    s = load_scene(_scene(intensity=1e6))
    assert s.intensity.tolist() == [1e6] * 3
