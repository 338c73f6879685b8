"""docs/scenes.md, the scene file format's reference, kept true to the code;
and the bundled misaligned scenes it describes (issue 14, item 13).

The reference is read by its markup: a heading ``### `[table]` `` (or
``#### `[effects.NAME]` ``) opens a table's entry, and each row
``| `key` | type | default | meaning |`` below it documents one key, its
default a TOML literal in backticks or "—" for none."""

import math
import re
import tomllib
from dataclasses import MISSING, fields
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from gonio.base.errors import InputError
from gonio.base.tomlfile import read_toml
from gonio.physics.brdf import material as material_module
from gonio.rigs.rigfile import bundled_rigs, load_rig
from simulator import board as board_module
from simulator import scene as scene_module
from simulator.backend import scene_for
from simulator.effects import EFFECTS, LIMIT_DEFAULT, LIMITS
from simulator.scene import load_scene
from simulator.world import build
from tests.helpers import GONIO4_320, SPHERE_256

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "scenes.md"
RIGS = Path(str(resources.files("gonio") / "data" / "rigs"))
MISALIGNED = {"gonio4-misaligned-scene.toml": "gonio4", "sphere-misaligned-scene.toml": "sphere"}
NONE = "—"


def _section(text: str, title: str) -> str:
    """The body of the level-2 section ``## title`` (up to the next one)."""
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.MULTILINE | re.DOTALL)
    assert m, f"docs/scenes.md has no section '## {title}'"
    return m.group(1)


def documented_keys() -> dict[str, dict[str, str]]:
    """{table: {key: default cell}} from the reference's markup."""
    out: dict[str, dict[str, str]] = {}
    current = None
    for line in _section(DOC.read_text(), "Reference").splitlines():
        h = re.match(r"^#{3,4} (.*)$", line)
        if h:
            t = re.fullmatch(r"`\[([a-z_.]+|effects\.NAME)\]`", h.group(1).strip())
            current = t.group(1) if t and t.group(1) != "effects.NAME" else None
            if current is not None:
                assert current not in out, f"[{current}] is documented twice"
                out[current] = {}
            continue
        row = re.match(r"^\| `([a-z_0-9]+)` \|([^|]*)\|([^|]*)\|", line)
        if row:
            assert current is not None, f"a key row outside a table's entry: {line}"
            key, default = row.group(1), row.group(3).strip()
            assert key not in out[current], f"[{current}].{key} is documented twice"
            out[current][key] = default
    return out


def _value(cell: str, where: str):
    m = re.fullmatch(r"`(.+)`", cell)
    assert m, f"{where}: the default must be a TOML literal in backticks or {NONE!r}, got {cell!r}"
    return tomllib.loads(f"v = {m.group(1)}")["v"]


def _same(a, b) -> bool:
    if isinstance(a, list | tuple) or isinstance(b, list | tuple):
        return isinstance(a, list | tuple) and isinstance(b, list | tuple) and len(a) == len(b) and all(
            _same(x, y) for x, y in zip(a, b))
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in (a, b)):
        return a == b
    return math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)


# ---------------------------------------------------------------- the reference


def test_every_key_the_parser_accepts_is_documented_and_every_documented_key_is_accepted():
    doc = documented_keys()
    tables = {t.split(".")[0] for t in doc}
    assert tables == set(scene_module._SECTIONS), "the scene's tables, documented vs accepted"
    for sec, keys in scene_module._SECTIONS.items():
        if keys is not None:
            assert set(doc[sec]) == keys, f"[{sec}]: documented vs accepted"
    effects = {t.split(".", 1)[1]: keys for t, keys in doc.items() if t.startswith("effects.")}
    assert set(effects) == set(EFFECTS), "effects: documented vs known"
    for name, cls in EFFECTS.items():
        assert set(effects[name]) == {f.name for f in fields(cls)}, f"[effects.{name}]: parameters"
    assert set(doc["board"]) == board_module._KEYS, "[board]: documented vs accepted"
    accepted = set().union(*material_module._KEYS.values())
    assert set(doc["material"]) == accepted, "[material]: documented vs accepted"


def test_documented_defaults_are_the_codes():
    doc = documented_keys()
    for name, cls in EFFECTS.items():
        for f in fields(cls):
            cell = doc[f"effects.{name}"][f.name]
            assert f.default is not MISSING
            assert _same(_value(cell, f"[effects.{name}].{f.name}"), f.default), (name, f.name, cell, f.default)
    ref = board_module.Board()
    for key, cell in doc["board"].items():
        assert _same(_value(cell, f"[board].{key}"), getattr(ref, key)), (key, cell, getattr(ref, key))
    # [scene], [light], [sensor]: what a scene that leaves them out gets
    sc = load_scene({"scene": {"material": "gold-ggx"}})
    got = {("scene", "seed"): sc.seed, ("light", "intensity"): sc.intensity, ("light", "warmup_s"): sc.warmup_s,
           ("sensor", "sensitivity"): sc.sensitivity, ("sensor", "electrons_per_dn"): sc.electrons_per_dn}
    for sec in ("scene", "light", "sensor"):
        for key, cell in doc[sec].items():
            if (sec, key) in got:
                want = got[(sec, key)]
                v = _value(cell, f"[{sec}].{key}")
                v = np.broadcast_to(np.asarray(v, dtype=float), np.shape(want)).tolist()
                assert _same(v, np.asarray(want).tolist()), (sec, key, cell, want)
            else:  # no default in the code: nothing is assumed
                assert cell == NONE, f"[{sec}].{key}: documented default {cell} but the code has none"
    assert sc.rig is None
    for key, cell in doc["faults"].items():
        assert cell == NONE, f"[faults].{key}: a fault is off unless given"


def test_every_fault_the_simulator_reads_is_accepted_and_every_accepted_one_is_read():
    read = set()
    for path in (ROOT / "simulator").glob("*.py"):
        src = path.read_text()
        read |= set(re.findall(r"faults\.get\(\s*\"([a-z_0-9]+)\"", src))
        read |= set(re.findall(r"faults\[\s*\"([a-z_0-9]+)\"\s*\]", src))
    assert read, "no fault reads found: has the simulator's fault code moved?"
    assert read == scene_module._SECTIONS["faults"], ("read but rejected by the validator",
                                                       read - scene_module._SECTIONS["faults"],
                                                       "accepted but never read", scene_module._SECTIONS["faults"] - read)


def test_the_worked_example_renders():
    example = re.search(r"```toml\n(.*?)```", _section(DOC.read_text(), "A worked example"), re.DOTALL)
    assert example, "the worked example has no ```toml block"
    doc = tomllib.loads(example.group(1))
    sc = load_scene(doc, name="docs/scenes.md example")
    dev = build(load_rig(sc.rig), sc)
    for d in (dev.stage, dev.camera, dev.light):
        d.connect()
    dev.light.on()
    frame = dev.camera.capture(0.005)
    assert frame.raw.max() > frame.raw.min()
    assert {e.name for e in sc.effects} == set(doc["effects"])


# ------------------------------------------------- the bundled misaligned scenes


def test_every_bundled_file_is_a_rig_or_a_scene_for_a_bundled_rig():
    rigs = bundled_rigs()
    files = sorted(p for p in RIGS.iterdir() if p.suffix == ".toml")
    assert set(MISALIGNED) <= {p.name for p in files}
    for p in files:
        if p.stem in rigs:
            assert load_rig(f"sim:{p.stem}").scene.is_file()
        else:  # not listed as a rig: it must be a scene, for a rig that is
            sc = load_scene(p)
            assert sc.rig is not None and sc.rig.removeprefix("sim:") in rigs, (p.name, sc.rig)


def _flat(doc: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in doc.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
            if not v:
                out[f"{prefix}{k}"] = {}  # an effect listed with its defaults
        else:
            out[f"{prefix}{k}"] = v
    return out


def documented_truth(name: str) -> dict:
    """{scene key path: value} from the rows of ``### NAME``."""
    body = _section(DOC.read_text(), "The bundled misaligned scenes")
    m = re.search(rf"^### {re.escape(name)}\n(.*?)(?=^### |\Z)", body, re.MULTILINE | re.DOTALL)
    assert m, f"docs/scenes.md documents no table for {name}"
    out = {}
    for line in m.group(1).splitlines():
        row = re.match(r"^\|[^|]*\| `([a-z_.]+)` = `([^`]+)` \|", line)
        if row:
            assert row.group(1) not in out, f"{name}: {row.group(1)} documented twice"
            out[row.group(1)] = tomllib.loads(f"v = {row.group(2)}")["v"]
    return out


@pytest.mark.parametrize("name", sorted(MISALIGNED))
def test_a_misaligned_scene_is_its_rigs_default_scene_with_exactly_the_documented_values(name):
    rig = load_rig(f"sim:{MISALIGNED[name]}")
    truth = documented_truth(name)
    mis = _flat(read_toml(RIGS / name, "scene"))
    base = _flat(read_toml(rig.scene, "scene"))
    mis.pop("scene.description", None)
    base.pop("scene.description", None)
    # every value the scene changes is documented, and nothing else differs
    changed = {k for k in set(mis) | set(base) if not (k in mis and k in base and _same(mis[k], base[k]))}
    assert changed == set(truth), ("undocumented", changed - set(truth), "documented but not in the scene",
                                   set(truth) - changed)
    for k, v in truth.items():
        assert _same(mis[k], v), (name, k, mis[k], v)


@pytest.mark.parametrize("name", sorted(MISALIGNED))
def test_a_misaligned_scene_hides_its_values_where_its_rig_renders_them(name):
    rigfile = load_rig(f"sim:{MISALIGNED[name]}")
    sc = scene_for(rigfile, RIGS / name)  # accepted by its rig (the [scene].rig check)
    zeros = sc.effect("axis_zero_offsets")
    for axis in ("yaw", "tilt", "spin", "light"):
        v = getattr(zeros, axis)
        assert v == 0.0 or axis in rigfile.model.axes, f"{name}: a zero offset on {axis!r}, an axis the rig lacks"
        assert abs(v) <= 0.5
    assert any(getattr(zeros, a) for a in rigfile.model.axes)
    mis = sc.effect("sample_misalignment")
    if not hasattr(rigfile.model, "sample_rotation"):  # a sphere turns nothing: a tilt would be documented but unseen
        assert mis.tilt_deg == 0.0
    assert 0 < max(map(abs, mis.offset_m)) <= 2e-3 and abs(mis.tilt_deg) <= 0.5
    lamp = sc.effect("light_offset")
    assert lamp.up_m != 0.0 and max(abs(lamp.radial_m), abs(lamp.up_m)) <= 3e-3
    cam = sc.effect("camera_intrinsics")
    assert cam.fx_scale == cam.fy_scale != 1.0 and abs(cam.fx_scale - 1) <= 0.02
    other = "sphere" if MISALIGNED[name] == "gonio4" else "gonio4"
    with pytest.raises(InputError, match="this scene is for rig"):
        scene_for(load_rig(f"sim:{other}"), RIGS / name)


def test_the_camera_calibration_finds_the_gonio4_scenes_hidden_focal_length(tmp_path):
    from gonio.calibration.camera import calibrate_camera

    rig = load_rig(GONIO4_320)
    scale = documented_truth("gonio4-misaligned-scene.toml")["effects.camera_intrinsics.fx_scale"]
    cam = calibrate_camera(rig, tmp_path / "cam.json", scene=str(RIGS / "gonio4-misaligned-scene.toml"),
                           progress=lambda s: None)
    fx, sd = cam["camera"]["fx"], cam["std"]["fx"]
    assert abs(fx - rig.camera.fx * scale) < 3 * sd, (fx, rig.camera.fx * scale, sd)
    assert abs(fx - rig.camera.fx) > 3 * sd  # the hidden value is seen, not the drawing's


def test_the_pose_calibration_finds_the_sphere_scenes_hidden_centre_across_the_view(tmp_path):
    from gonio.calibration.pose import calibrate_pose

    offset = documented_truth("sphere-misaligned-scene.toml")["effects.sample_misalignment.offset_m"]
    doc = calibrate_pose(load_rig(SPHERE_256), tmp_path / "pose.json",
                         scene=str(RIGS / "sphere-misaligned-scene.toml"), progress=lambda s: None)
    # across the view (y, z) the nominal camera's focal length barely matters; along it (x) it does
    for i, a in ((1, "y"), (2, "z")):
        sd = doc["std"][f"offset_{a}_m"]
        assert abs(doc["offset_m"][i] - offset[i]) < 3 * sd and sd < 5e-5, (a, doc["offset_m"][i], offset[i], sd)


@pytest.mark.parametrize("effect, values", [
    ("sample_misalignment", {"offset_m": [1e308, 0.0, 0.0]}),  # the fuzz module's find: t² overflowed to inf
    ("sample_misalignment", {"offset_m": [0.0, 0.0, -1.5]}),
    ("light_offset", {"radial_m": 2.0}),
    ("axis_zero_offsets", {"yaw": -1e300}),
    ("camera_intrinsics", {"fx_scale": 1e200}),
    ("camera_intrinsics", {"fy_scale": 1e-300}),  # the rays' solid angle divided by fx·fy = 0
    ("ambient_light", {"radiance_rgb": [1e7, 0.0, 0.0]}),
    ("read_noise", {"sigma_e": 1e13}),
])
def test_an_effect_value_past_its_bound_is_refused_with_the_bound(effect, values):
    (key, value), = values.items()
    doc = {"scene": {"seed": 1, "material": "gold-ggx"}, "effects": {effect: values}}
    with pytest.raises(InputError) as e:
        load_scene(doc)
    limit = LIMITS.get(key, LIMIT_DEFAULT)
    assert key in str(e.value) and (f"±{limit:g}" in str(e.value) or f"[{1 / limit:g}, {limit:g}]" in str(e.value))
    # and the bound itself is accepted (a test that refused everything would pass above)
    ok = [math.copysign(limit, v) for v in value] if isinstance(value, list) else math.copysign(limit, value)
    if key.endswith("_scale") and value < 1:
        ok = 1.0 / limit  # a scale's lower bound
    load_scene({**doc, "effects": {effect: {key: ok}}})
