"""Radiometric calibration on the simulated rig: recovers the scene's hidden
light intensity, the sensor's read noise and black level, waits out a
warming lamp, and refuses bad data without writing a calibration file."""

import json
import math
import re

import numpy as np
import pytest

from gonio.base.errors import InputError
from gonio.base.files import sha256_file
from gonio.base.tomlfile import dumps_toml, read_toml
from gonio.calibration.radiometric import RadiometricOptions, dark_statistics, linearity, radiometric
from gonio.calibration.show import show_lines
from gonio.cli.main import main
from gonio.rigs.caldocs import read_calibration
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320, SPHERE_256


def _scene(tmp_path, **light):
    """The gonio4 default scene with a brighter, hidden light intensity and
    the given [light] options (the rig file's nominal radiometry is not told)."""
    rig = load_rig(GONIO4_320)
    doc = read_toml(rig.scene, "scene")
    doc["light"] = {"intensity": [1.1, 0.9, 1.2], **light}
    doc["scene"]["rig"] = "sim:gonio4"
    p = tmp_path / "scene.toml"
    p.write_text(dumps_toml(doc))
    return p, rig


def test_recovers_the_hidden_light_and_sensor(tmp_path):
    scene, rig = _scene(tmp_path)
    out = tmp_path / "cal" / "radiometric.json"
    doc = radiometric(load_rig(GONIO4_320), out, RadiometricOptions(gains=(1.0, 4.0)), scene=scene, progress=lambda s: None)
    truth = np.asarray(rig.radiometry.sensitivity) * np.array([1.1, 0.9, 1.2])
    k, se = np.array(doc["k_rgb"]), np.array(doc["k_stderr"])
    assert np.all(se > 0) and np.all(se < 1e-3 * k)
    assert np.all(np.abs(k - truth) < 4 * se + 1e-4 * truth), (k, truth, se)
    # read noise of the scene (3 e⁻ at 2 e⁻/DN) and the rig's black level
    assert doc["dark"]["read_noise_dn"] == pytest.approx(1.5, rel=0.05)
    assert np.allclose(doc["dark"]["black_per_site"], rig.black_level, atol=0.2)
    assert abs(doc["dark"]["dark_current_dn_per_s"]) < 1.0
    # the simulated sensor is linear: what is left is noise
    assert max(doc["linearity"]["max_deviation"]) < 1e-3 and doc["linearity"]["tolerance"] == 0.01
    assert [s["gain"] for s in doc["saturation"]] == [1.0, 4.0]
    assert all(s["level_dn"] == rig.white_level and not s["clips_below_white_level"] for s in doc["saturation"])
    assert doc["warmup"]["waited_s"] <= 40 and abs(doc["warmup"]["drift"]) < 2e-3
    # every frame kept with its checksum; the reducer reads the file
    for e in doc["inputs"]:
        assert sha256_file(out.parent / e["file"]) == e["sha256"]
    assert {e["role"] for e in doc["inputs"]} == {"dark", "warm-up", "linearity", "saturation"}
    cal = read_calibration(out)
    assert cal.k_rgb == tuple(doc["k_rgb"])
    text = "\n".join(show_lines(out))
    assert "read noise" in text and "linearity" in text and "saturation at gain 4" in text


@pytest.mark.slow
def test_waits_for_a_warming_light_and_reports_its_drift(tmp_path):
    scene, rig = _scene(tmp_path, warmup_s=120.0)
    out = tmp_path / "cal.json"
    doc = radiometric(load_rig(GONIO4_320), out, RadiometricOptions(), scene=scene, progress=lambda s: None)
    w = doc["warmup"]
    # output 1 - 0.2 exp(-t/120): a change below 1e-3 over 30 s needs
    # 0.2 (1 - e^(-1/4)) e^(-t/120) < 1e-3, t > 120 ln(44.2) ≈ 455 s
    assert 440 <= w["waited_s"] <= 520, w
    assert 0.15 < w["drift"] < 0.2
    assert abs(w["residual_per_minute"]) < 5e-3
    # K is the light as it is once stable by the tolerance: 1 - 0.2 e^(-t/120)
    # of full output, still 0.4 % short of it (a tighter tolerance waits longer)
    output = 1 - 0.2 * math.exp(-w["waited_s"] / 120.0)
    truth = np.asarray(rig.radiometry.sensitivity) * np.array([1.1, 0.9, 1.2]) * output
    k = np.array(doc["k_rgb"])
    assert np.all(np.abs(k / truth - 1) < 1e-3), k / truth


def test_a_light_that_never_settles_is_an_error_and_writes_nothing(tmp_path):
    scene, _ = _scene(tmp_path, warmup_s=2000.0)
    out = tmp_path / "cal.json"
    with pytest.raises(InputError, match="did not settle within 60 s"):
        radiometric(load_rig(GONIO4_320), out, RadiometricOptions(warmup_timeout_s=60.0), scene=scene, progress=lambda s: None)
    assert not out.exists()


def test_a_saturated_reference_is_an_error_naming_the_frame(tmp_path):
    scene, _ = _scene(tmp_path)
    out = tmp_path / "cal.json"
    with pytest.raises(InputError, match=r"sweep-.*\.dng.*saturated.*shorten --exposure"):
        radiometric(load_rig(GONIO4_320), out, RadiometricOptions(exposure_s=0.5), scene=scene, progress=lambda s: None)
    assert not out.exists()


def test_linearity_fit_and_non_monotone_sweeps():
    t = np.array([0.01, 0.02, 0.04, 0.08, 0.16])
    rate = np.array([1e4, 2e4, 3e4])
    y = t[:, None] * rate
    y[2, 1] *= 1.01  # a 1 % bump in green
    lin = linearity(t, y, 4000.0)
    assert np.allclose(lin["rate_dn_per_s"][0], 1e4) and lin["max_deviation"][0] < 1e-12
    assert 0.005 < lin["max_deviation"][1] < 0.01
    bad = y.copy()
    bad[3, 0] = 0.5 * bad[2, 0]
    names = [f"f{k}.dng" for k in range(5)]
    with pytest.raises(InputError, match=r"f3\.dng.*not monotone in channel R.*f2\.dng"):
        linearity(t, bad, 4000.0, names)
    with pytest.raises(InputError, match="fewer than three frames"):
        linearity(t[:2], y[:2], 4000.0)


def test_dark_statistics_from_known_frames():
    from drivers.frame import Frame

    rng = np.random.default_rng(1)

    def frame(t, black):
        raw = np.full((64, 64), black, dtype=np.float64) + 10.0 * t + rng.normal(0, 2.0, (64, 64))
        return Frame(raw=np.round(raw).astype(np.uint16), exposure_s=t, gain=1.0, cfa_pattern="RGGB",
                     black_level=np.full((2, 2), 100.0), white_level=4095, rig_time_s=0.0, wall_time=0.0)

    d = dark_statistics({t: [frame(t, 100), frame(t, 100)] for t in (0.1, 1.0, 10.0)})
    assert d["read_noise_dn"] == pytest.approx(math.hypot(2.0, 1 / math.sqrt(12)), rel=0.05)
    assert d["dark_current_dn_per_s"] == pytest.approx(10.0, rel=0.01)
    # its standard error from the scatter about the line (the mean of 2 × 4096
    # pixels of σ ≈ 2 DN is good to ~0.02 DN; over 0.1–10 s that is ~0.003 DN/s)
    se = d["dark_current_stderr_dn_per_s"]
    assert 0 < se < 0.02 and abs(d["dark_current_dn_per_s"] - 10.0) < 4 * se + 0.01
    one = dark_statistics({0.1: [frame(0.1, 100), frame(0.1, 100)], 1.0: [frame(1.0, 100), frame(1.0, 100)]})
    assert one["dark_current_stderr_dn_per_s"] is None  # two exposures: a line, no scatter to measure


def test_linearity_uses_the_same_unclipped_pixels():
    """A target lit unevenly (a sphere: cos θi from 1 to 0) clips its
    brightest pixels while its mean is still far below full scale; a mean with
    clipped pixels in it reads as a non-linear sensor (sim:sphere reported
    34 % on an ideal sensor). Frames are used only while none of the pixels
    averaged is above 90 % of full scale."""
    full = 3839.0
    t = 0.01 * np.sqrt(2.0) ** np.arange(-3, 6)
    bright = np.linspace(0.02, 1.0, 500)  # the pixels' relative irradiance
    rate = 0.5 * full / 0.01  # the brightest at half of full scale at 0.01 s
    sig = np.minimum(t[:, None] * rate * bright[None, :], full)  # clipped at full scale
    means = np.repeat(sig.mean(axis=1)[:, None], 3, axis=1)
    peaks = np.repeat(sig.max(axis=1)[:, None], 3, axis=1)
    lin = linearity(t, means, full, peaks=peaks)
    assert max(lin["max_deviation"]) < 1e-12 and lin["frames_used"] == [5, 5, 5]
    assert lin["rate_dn_per_s"][0] == pytest.approx(rate * bright.mean(), rel=1e-12)
    # the mean alone lets the clipped frames in
    assert max(linearity(t, means, full)["max_deviation"]) > 0.1


def test_cli_radiometric_and_show(tmp_path, capsys):
    out = tmp_path / "c.json"
    assert main(["calibrate", "radiometric", "--rig", SPHERE_256, "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "K (DN/s" in printed and f"wrote {out}" in printed
    assert re.search(r"dark current -?[0-9.e-]+ ± [0-9.e-]+ DN/s", printed), printed
    doc = json.loads(out.read_text())
    # an ideal linear sensor on a sphere: linear to the noise (it read R 34 %, G 21 %, B 22 %)
    assert max(doc["linearity"]["max_deviation"]) < 1e-3, doc["linearity"]
    assert min(doc["linearity"]["frames_used"]) >= 3
    assert main(["calibrate", "show", str(out)]) == 0
    assert "warm-up: waited" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["kind"] == "radiometric" and doc["rig"] == "sphere"
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["calibrate", "show", str(bad)]) == 2
    assert "not a gonio calibration file" in capsys.readouterr().err
    assert main(["calibrate", "radiometric", "--rig", SPHERE_256, "--albedo", "1.5", "-o", str(tmp_path / "x.json")]) == 2
    assert not (tmp_path / "x.json").exists()
    capsys.readouterr()
    assert main(["calibrate", "radiometric", "--rig", SPHERE_256, "--linearity-tolerance", "0", "-o",
                 str(tmp_path / "x.json")]) == 2
    assert "--linearity-tolerance: 0 is not a relative tolerance" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json", "c-scene.toml", "c.frames", "c.json"]


def test_a_lamp_failing_during_the_sweep_is_a_non_monotone_error(tmp_path):
    """The lamp burns out in the middle of the exposure sweep (captures 1–18
    are the dark frames, 19–22 the warm-up, 23–31 the sweep; it fails at the
    27th): the signal falls as the exposure rises; the error names the frames,
    and no calibration file is written."""
    scene, _ = _scene(tmp_path)
    doc = read_toml(scene, "scene")
    doc["faults"] = {"lamp_fails_at_capture": 27}
    scene.write_text(dumps_toml(doc))
    out = tmp_path / "cal.json"
    with pytest.raises(InputError, match=r"sweep-.*\.dng.*not monotone in channel R.*\(.*sweep-.*\.dng\)"):
        radiometric(load_rig(GONIO4_320), out, RadiometricOptions(), scene=scene, progress=lambda s: None)
    assert not out.exists()


def _flat(t, level):
    """A 2 × 2 dark frame at ``level`` DN everywhere (one pixel per CFA site)."""
    from drivers.frame import Frame

    return Frame(raw=np.full((2, 2), level, dtype=np.uint16), exposure_s=t, gain=1.0, cfa_pattern="RGGB",
                 black_level=np.full((2, 2), 100.0), white_level=4095, rig_time_s=0.0, wall_time=0.0)


def test_the_dark_current_s_standard_error_is_the_least_squares_slope_s():
    """Mean black levels 101, 103, 102 DN at 1, 2, 3 s: the line is 0.5 DN/s, its residuals −½, 1, −½ (1.5 DN²
    on 3 − 2 = 1 degree of freedom), Σ(t − t̄)² = 2, so the slope's standard error is √(1.5 / 1 / 2) = 0.866
    DN/s (Draper & Smith §1.4) — and what scipy's linregress says. Dividing by n − 1 would give 0.612."""
    from scipy import stats

    levels = {1.0: 101, 2.0: 103, 3.0: 102}
    d = dark_statistics({t: [_flat(t, v), _flat(t, v)] for t, v in levels.items()})
    assert d["dark_current_dn_per_s"] == pytest.approx(0.5, abs=1e-12)
    assert d["dark_current_stderr_dn_per_s"] == pytest.approx(math.sqrt(0.75), rel=1e-12)
    fit = stats.linregress(list(levels), list(levels.values()))
    assert d["dark_current_stderr_dn_per_s"] == pytest.approx(fit.stderr, rel=1e-12)
    four = {0.5: 100, 1.0: 104, 2.0: 103, 4.0: 109}
    d4 = dark_statistics({t: [_flat(t, v), _flat(t, v)] for t, v in four.items()})
    assert d4["dark_current_stderr_dn_per_s"] == pytest.approx(stats.linregress(list(four), list(four.values()))
                                                                .stderr, rel=1e-12)


def test_the_dark_current_s_standard_error_is_unbiased_over_many_darks():
    """Monte Carlo, seeded: 1500 sets of dark frames (3 exposures, 2 frames of 2 × 2 pixels, σ = 20 DN) whose
    true dark current is 3 DN/s. The slope's true variance is σ_y² / Σ(t − t̄)² with σ_y² = (σ² + 1/12) / 8 (the
    mean of 8 pixels, rounded to whole DN); the mean of the reported standard error squared matches it to 10 %
    (its spread: √(2 / 1500) = 3.7 %), and so does the scatter of the slopes. On n − 1 degrees of freedom the
    mean would be half of it."""
    from drivers.frame import Frame

    rng = np.random.default_rng(30)
    t = np.array([0.5, 2.0, 8.0])
    sigma = 20.0
    var_y = (sigma**2 + 1.0 / 12.0) / 8.0
    true_var = var_y / float(np.sum((t - t.mean()) ** 2))
    se2, slopes = [], []
    for _ in range(1500):
        darks = {}
        for ti in t:
            raw = np.round(1000.0 + 3.0 * ti + rng.normal(0.0, sigma, (2, 2, 2))).astype(np.uint16)
            darks[float(ti)] = [Frame(raw=r, exposure_s=float(ti), gain=1.0, cfa_pattern="RGGB",
                                      black_level=np.full((2, 2), 1000.0), white_level=4095, rig_time_s=0.0,
                                      wall_time=0.0) for r in raw]
        d = dark_statistics(darks)
        se2.append(d["dark_current_stderr_dn_per_s"] ** 2)
        slopes.append(d["dark_current_dn_per_s"])
    assert np.mean(se2) == pytest.approx(true_var, rel=0.10)
    assert np.var(slopes) == pytest.approx(true_var, rel=0.12) and np.mean(slopes) == pytest.approx(3.0, abs=0.1)
