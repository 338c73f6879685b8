"""Rig files and scene files: the bundled ones load; every bad input names the
file and the field."""

import hashlib

import pytest

from gonio.base.errors import InputError
from gonio.rigs.rig import backends, open_rig
from gonio.rigs.rigfile import bundled_rigs, load_rig
from simulator.scene import load_scene

GOOD = """
[rig]
name = "t"
kinematics = "gonio4"
[geometry]
camera_distance_m = 1.0
light_distance_m = 0.8
min_separation_deg = 8.0
sample_size_m = 0.05
[camera]
width = 64
height = 48
fx = 500.0
[axes.yaw]
role = "sample_yaw"
min = -90.0
max = 90.0
max_speed = 10.0
acceleration = 20.0
[axes.tilt]
role = "sample_tilt"
min = -90.0
max = 90.0
max_speed = 10.0
acceleration = 20.0
[axes.spin]
role = "sample_spin"
min = -180.0
max = 180.0
max_speed = 10.0
acceleration = 20.0
[axes.light]
role = "light_arm"
min = -170.0
max = 170.0
max_speed = 10.0
acceleration = 20.0
home = 30.0
"""


def test_bundled_rigs_and_backend_registry():
    assert {"gonio4", "sphere"} <= set(bundled_rigs())
    assert "sim" in backends()
    for name in ("sim:gonio4", "sim:sphere"):
        rf = load_rig(name)
        assert rf.backend == "sim" and rf.scene is not None and rf.scene.is_file()
        rig = open_rig(rf)  # the loaded file is passed down, not parsed again
        assert rig.file is rf and rig.model is rf.model
        assert rf.spec == name and rf.sha256 == hashlib.sha256(bundled_rigs()[name[4:]].read_bytes()).hexdigest()


def test_a_good_file_loads(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text(GOOD)
    rf = load_rig(p)
    assert rf.name == "t" and list(rf.model.axes) == ["yaw", "tilt", "spin", "light"]
    assert rf.camera.width == 64 and rf.camera.cx == pytest.approx(31.5)


@pytest.mark.parametrize(
    "old, new, field, words",
    [
        ('name = "t"', 'name = "t"\ncolour = 1', "[rig].colour", "unknown key"),
        ('kinematics = "gonio4"', 'kinematics = "hexapod"', "[rig].kinematics", "expected one of"),
        ("camera_distance_m = 1.0\n", "", "[geometry].camera_distance_m", "missing"),
        ("min = -90.0\nmax = 90.0\nmax_speed = 10.0\nacceleration = 20.0\n[axes.tilt]",
         "min = 90.0\nmax = -90.0\nmax_speed = 10.0\nacceleration = 20.0\n[axes.tilt]", "[axes.yaw].min", "> max"),
        ('role = "sample_spin"', 'role = "sample_tilt"', "[axes]", "exactly one axis with role"),
        ("home = 30.0", "home = 3.0", "[axes]", "minimum separation"),
        ("width = 64", "width = -64", "[camera].width", "expected an integer"),
        ("fx = 500.0", 'fx = "wide"', "[camera].fx", "expected a finite number"),
        ("max_speed = 10.0\nacceleration = 20.0\nhome = 30.0", "max_speed = 0.0\nacceleration = 20.0\nhome = 30.0",
         "[axes.light].max_speed", "> 0"),
    ],
)
def test_bad_rig_files(tmp_path, old, new, field, words):
    assert old in GOOD
    p = tmp_path / "rig.toml"
    p.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(InputError) as e:
        load_rig(p)
    assert e.value.field == field and words in str(e.value) and str(p) in str(e.value)


def test_unknown_rig_names():
    with pytest.raises(InputError, match="bundled rigs: sim:gonio4, sim:sphere"):
        load_rig("sim:hexapod")
    with pytest.raises(InputError, match="no such rig file"):
        load_rig("/nonexistent/rig.toml")


@pytest.mark.parametrize(
    "doc, field, words",
    [
        ({"scene": {"seed": 1}, "material": {"model": "lambert", "diffuse": 0.5}, "lights": {}}, None, "unknown table [lights]"),
        ({"scene": {"seed": -1, "material": "gold-ggx"}}, "[scene].seed", "integer >= 0"),
        ({"scene": {"seed": 1}}, "[scene].material", "missing"),
        ({"scene": {"material": "nope"}}, "[scene].material", "bundled materials"),
        ({"scene": {"material": "gold-ggx"}, "effects": {"fog": {}}}, "[effects.fog]", "unknown effect 'fog'"),
        ({"scene": {"material": "gold-ggx"}, "effects": {"read_noise": {"sigma": 1}}}, "[effects.read_noise]", "no parameter 'sigma'"),
        ({"scene": {"material": "gold-ggx"}, "light": {"intensity": [1, -1, 1]}}, "[light].intensity", "> 0"),
        ({"scene": {"material": "gold-ggx"}, "effects": {"read_noise": {"sigma_e": -1}}}, "[effects.read_noise]", ">= 0"),
        ({"scene": {"material": "gold-ggx"}, "effects": {"hot_pixels": {"fraction": 2}}}, "[effects.hot_pixels]", "[0, 1]"),
        ({"scene": {"material": "gold-ggx"}, "effects": {"ambient_light": {"radiance_rgb": [1, 2]}}}, "[effects.ambient_light]", "list of 3"),
        ({"scene": {"material": "gold-ggx"}, "effects": {"shot_noise": 1}}, "[effects.shot_noise]", "table"),
        ({"scene": {"material": "gold-ggx"}, "sensor": {"gain": 2}}, "[sensor].gain", "unknown key"),
        ({"scene": {"material": "gold-ggx"}, "material": {"model": "lambert", "diffuse": 0.5}}, "[scene].material", "not both"),
        ({"material": {"model": "lambert", "diffuse": 0.5, "alpha": 1}}, "[material].alpha", "unknown key"),
    ],
)
def test_bad_scenes(doc, field, words):
    with pytest.raises(InputError) as e:
        load_scene(doc)
    assert e.value.field == field and words in str(e.value)
