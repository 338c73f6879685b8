"""The simulated camera's physics: an ideal scene renders the analytic
prediction, exposure is linear, effects run only when listed, noise is seeded."""

import math

import numpy as np
import pytest

from drivers.frame import cfa_channel_map
from gonio.rigs.rigfile import load_rig
from simulator import effects as fx
from simulator.scene import load_scene
from simulator.world import build
from tests.helpers import GONIO4_320, pinhole_geometry

GOLD = {"model": "microfacet", "ndf": "ggx", "alpha": 0.2, "fresnel": "conductor",
        "eta": [0.18, 0.42, 1.37], "k": [3.42, 2.35, 1.77]}
PLASTIC = {"model": "microfacet", "ndf": "beckmann", "alpha": 0.1, "fresnel": "dielectric", "eta": 1.5,
           "diffuse": [0.6, 0.08, 0.05]}


def scene(material=GOLD, effects=None, seed=3, intensity=(1.0, 0.9, 0.8), sensitivity=(3e5, 3.5e5, 2.5e5)):
    return load_scene({"scene": {"seed": seed}, "material": material, "light": {"intensity": list(intensity)},
                       "sensor": {"sensitivity": list(sensitivity), "electrons_per_dn": 2.0},
                       "effects": effects or {}})


def devices(rig=GONIO4_320, **kw):
    d = build(load_rig(rig), scene(**kw))
    d.stage.connect()
    d.camera.connect()
    d.light.connect()
    d.light.on()
    return d


@pytest.mark.parametrize("rig, material, pose", [
    (GONIO4_320, GOLD, {"yaw": 10.0, "tilt": -5.0, "spin": 30.0, "light": 50.0}),
    ("sim:sphere", PLASTIC, {"light": 60.0}),
])
def test_ideal_scene_renders_the_analytic_prediction(rig, material, pose):
    """raw − black = sensitivity_c · t · g · f_c(wi, wo) · I_c · cos θi / r², to the
    rounding of quantisation, at every unsaturated pixel."""
    d = devices(rig, material=material)
    d.stage.move(pose)
    t, gain = 0.003, 1.5
    f = d.camera.capture(t, gain)
    rf = load_rig(rig)
    # the prediction's geometry from a pinhole written here, not from the simulator's own pixel_geometry (which
    # the renderer calls: a wrong ray, light position or normal there was in both sides of the old comparison)
    hit, wi, wo, r_l, edge = pinhole_geometry(rf, pose)
    brdf = d.world.scene.material.eval(wi, wo)
    ch = cfa_channel_map("RGGB", *f.raw.shape)
    fc = np.take_along_axis(brdf, ch[..., None].astype(int), -1)[..., 0]
    I = np.array([1.0, 0.9, 0.8])[ch]
    S = np.array([3e5, 3.5e5, 2.5e5])[ch]
    expected = np.where(hit, S * t * gain * fc * I * np.maximum(wi[..., 2], 0) / r_l**2, 0.0)
    signal = f.raw.astype(float) - 256
    ok = (expected + 256 < 4095 - 1) & ~edge
    assert ok.sum() > 0.5 * ok.size and edge.sum() < 0.01 * edge.size
    assert np.max(np.abs(signal[ok] - expected[ok])) <= 0.5 + 1e-9
    assert (signal[hit & ok] > 0).mean() > 0.5  # the sample is really lit, not all black
    assert np.all(f.raw[~ok & ~edge] == 4095)  # clipped at the white level, nothing wraps


def test_doubling_the_exposure_doubles_the_signal():
    d = devices()
    a = d.camera.capture(0.002).raw.astype(float) - 256
    b = d.camera.capture(0.004).raw.astype(float) - 256
    ok = b < 4095 - 256 - 1
    assert np.max(np.abs(b[ok] - 2 * a[ok])) <= 1.5  # two roundings
    assert b[ok].max() > 100


def test_ideal_frames_repeat_exactly_and_noise_is_seeded():
    d = devices()
    a, b = d.camera.capture(0.003), d.camera.capture(0.003)
    assert np.array_equal(a.raw, b.raw)  # no noise unless listed
    n = devices(effects={"shot_noise": {}, "read_noise": {"sigma_e": 3.0}})
    x = n.camera.capture(0.003, info={"pose_index": 5, "exposure_index": 1})
    y = n.camera.capture(0.003, info={"pose_index": 5, "exposure_index": 1})
    z = n.camera.capture(0.003, info={"pose_index": 6, "exposure_index": 1})
    assert np.array_equal(x.raw, y.raw) and not np.array_equal(x.raw, z.raw)
    # the noise has the physics' size: shot noise of signal·k electrons plus read noise
    ideal = a.raw.astype(float) - 256
    diff = (x.raw.astype(float) - 256) - ideal
    sel = (ideal > 200) & (ideal < 3000)
    k = 2.0
    pred = np.sqrt(ideal[sel] / k + (3.0 / k) ** 2)
    assert np.std(diff[sel] / pred) == pytest.approx(1.0, abs=0.05)
    assert abs(np.mean(diff[sel] / pred)) < 0.05


def test_hot_pixels_only_when_listed_and_fixed():
    clean = devices().camera.capture(0.01).raw
    d = devices(effects={"hot_pixels": {"fraction": 2e-3, "e_per_s": 1e6}})
    a = d.camera.capture(0.01, info={"pose_index": 1}).raw
    b = d.camera.capture(0.01, info={"pose_index": 2}).raw
    hot = a.astype(int) - clean > 1000
    assert 0.001 < hot.mean() < 0.004
    assert np.array_equal(hot, b.astype(int) - clean > 1000)  # the same pixels every frame
    assert np.array_equal(a[~hot], clean[~hot])


def _forbid_all_hooks(monkeypatch, allowed=()):
    calls = []
    for name, cls in fx.EFFECTS.items():
        for hook in ("configure", "radiance", "electrons", "adjust_material"):
            if hook in cls.__dict__ or hook == "configure":
                orig = getattr(cls, hook)

                def spy(self, *a, _orig=orig, _name=name, _hook=hook):
                    calls.append((_name, _hook))
                    if _name not in allowed:
                        raise AssertionError(f"effect {_name}.{_hook} ran but the scene does not list it")
                    return _orig(self, *a)

                monkeypatch.setattr(cls, hook, spy)
    return calls


def test_effects_the_scene_does_not_list_never_run(monkeypatch):
    calls = _forbid_all_hooks(monkeypatch)
    devices().camera.capture(0.003)
    assert calls == []
    monkeypatch.undo()
    calls = _forbid_all_hooks(monkeypatch, allowed=("read_noise", "vignetting"))
    devices(effects={"read_noise": {}, "vignetting": {}}).camera.capture(0.003)
    assert {c[0] for c in calls} == {"read_noise", "vignetting"}


def test_vignetting_ambient_and_drift():
    base = devices(material={"model": "lambert", "diffuse": 0.8}, rig="sim:sphere")
    v = devices(material={"model": "lambert", "diffuse": 0.8}, rig="sim:sphere", effects={"vignetting": {}})
    a = base.camera.capture(0.003).raw.astype(float) - 256
    b = v.camera.capture(0.003).raw.astype(float) - 256
    cos4 = base.world.cos_off_axis ** 4
    lit = a > 300
    np.testing.assert_allclose(b[lit], a[lit] * cos4[lit], atol=1.0)
    amb = devices(effects={"ambient_light": {"radiance_rgb": [1.0, 1.0, 1.0]}}).camera.capture(0.003).raw.astype(float)
    clean = devices().camera.capture(0.003).raw.astype(float)
    bg = cfa_channel_map("RGGB", *clean.shape) == 1
    far = np.zeros_like(bg)
    far[:20, :20] = True  # off the sample: background
    assert np.allclose(amb[bg & far] - clean[bg & far], 3.5e5 * 0.003 * 1.0, atol=0.5)
    d = devices(effects={"light_drift": {"per_hour": 0.5}})
    x = d.camera.capture(0.003).raw.astype(float) - 256
    d.clock.sleep(3600.0)
    y = d.camera.capture(0.003).raw.astype(float) - 256
    ok = (x > 200) & (y < 3000)
    assert np.median(y[ok] / x[ok]) == pytest.approx(1.5, rel=0.01)


def test_misalignment_and_stage_errors_are_hidden_from_the_readback():
    nominal = devices()
    tilted = devices(effects={"sample_misalignment": {"tilt_deg": 1.0}})
    assert not np.array_equal(nominal.camera.capture(0.003).raw, tilted.camera.capture(0.003).raw)
    assert tilted.stage.positions() == nominal.stage.positions()
    d = devices(effects={"stage_backlash": {"degrees": 0.2}, "stage_positioning_error": {"sigma_deg": 0.01}})
    d.stage.move({"yaw": 10.0})
    up = d.stage.true_positions()["yaw"]
    d.stage.move({"yaw": 20.0})
    d.stage.move({"yaw": 10.0})
    down = d.stage.true_positions()["yaw"]
    assert d.stage.positions()["yaw"] == 10.0
    assert down - up == pytest.approx(0.2, abs=0.06)  # the play, plus two positioning errors


def test_sphere_highlight_is_where_the_geometry_puts_it():
    d = devices("sim:sphere", material=PLASTIC)
    d.stage.move({"light": 50.0})
    f = d.camera.capture(0.0005)
    rf = load_rig("sim:sphere")
    p = rf.model.specular_point({"light": 50.0})
    cam = rf.camera
    ray = p - cam.position
    u = cam.cx + cam.fx * (ray @ cam.right) / (ray @ cam.forward)
    v = cam.cy + cam.fy * (ray @ cam.down) / (ray @ cam.forward)
    g = f.raw.astype(float)
    g[cfa_channel_map("RGGB", *g.shape) != 1] = 0
    vv, uu = np.unravel_index(np.argmax(g), g.shape)
    assert math.hypot(uu - u, vv - v) < 4.0
    assert u > cam.cx + 20  # the light is on the image's right (+y), so is the highlight


def test_light_warmup():
    d = build(load_rig(GONIO4_320), load_scene({"scene": {"seed": 1}, "material": GOLD,
                                                  "light": {"warmup_s": 60.0}}))
    d.light.connect()
    d.light.on()
    first = d.light.output()
    d.clock.sleep(600.0)
    assert first == pytest.approx(0.8) and d.light.output() == pytest.approx(1.0, abs=1e-4)


def test_dark_current_distortion_and_multiple_scattering():
    clean = devices().camera.capture(0.5 / 100).raw.astype(float)
    dark = devices(effects={"dark_current": {"e_per_s": 400.0}}).camera.capture(0.5 / 100).raw.astype(float)
    # 400 e/s · 5 ms = 2 e = 1 DN at 2 e/DN, on every unsaturated pixel
    ok = clean < 4000
    assert np.allclose(dark[ok] - clean[ok], 1.0, atol=0.5 + 1e-9)
    # lens distortion: each pixel's ray, projected through the distortion model, lands on that pixel
    lam = {"model": "lambert", "diffuse": 0.8}
    d = devices(material=lam, effects={"lens_distortion": {"k1": -40.0, "k2": 500.0}})
    cam = d.world.camera_model
    rays, _ = cam.rays()
    x, y = (rays @ cam.right) / (rays @ cam.forward), (rays @ cam.down) / (rays @ cam.forward)
    r2 = x * x + y * y
    scale = 1 + cam.k1 * r2 + cam.k2 * r2 * r2
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    np.testing.assert_allclose(cam.cx + cam.fx * x * scale, u, atol=1e-6)
    np.testing.assert_allclose(cam.cy + cam.fy * y * scale, v, atol=1e-6)
    a = devices(material=lam).camera.capture(0.003).raw > 300
    b = d.camera.capture(0.003).raw > 300
    assert b.sum() < 0.97 * a.sum()  # barrel distortion shrinks the sample's image
    # multiple scattering brightens a rough metal away from the peak
    rough = {**GOLD, "alpha": 0.8}
    s = devices(material=rough).camera.capture(0.01).raw.astype(float)
    m = devices(material=rough, effects={"multiple_scattering": {}}).camera.capture(0.01).raw.astype(float)
    lit = (s > 300) & (m < 4000)
    assert np.median(m[lit] / s[lit]) > 1.05


def test_stage_faults_unplug_and_hard_limit():
    from drivers.errors import DeviceError, Disconnected, NotHomed

    d = devices(effects={"stage_positioning_error": {"sigma_deg": 5.0}})
    yaw = d.stage.axes["yaw"]
    with pytest.raises(DeviceError, match="hard limit switch") as e:
        for target in (179.5, -179.5) * 20:  # a 5° error past a limit 1° beyond the soft one
            d.stage.move({"yaw": target})
    assert "not homed" in str(e.value) and not yaw.is_homed
    with pytest.raises(NotHomed):
        d.stage.move({"yaw": 0.0})
    yaw.home()
    assert yaw.is_homed and d.stage.move({"yaw": 5.0})["yaw"] == 5.0
    light = d.stage.axes["light"]
    light.unplug()
    with pytest.raises(Disconnected, match="stopped answering"):
        d.stage.move({"light": 40.0})
    assert not light.is_homed


def test_frames_carry_the_stage_read_back():
    """The simulated camera stamps its stage's read-back; Rig.capture does for
    any camera that cannot (tests/drivers/test_hardware.py)."""
    from gonio.rigs.rig import open_rig

    rig = open_rig(load_rig(GONIO4_320))
    with rig:
        rig.move({"yaw": 12.0, "light": 50.0})
        f = rig.capture(0.01)
    assert f.positions["yaw"] == 12.0 and f.positions["light"] == 50.0 and set(f.positions) == set(rig.model.axes)
