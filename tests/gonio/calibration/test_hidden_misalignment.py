"""The proof in simulation (issue 7): a rig whose camera, stage and arm zeros,
sample mounting, lamp position and light intensity all differ from its drawing. The calibrations
recover each hidden value within their stated uncertainty; a run reduced with
them matches the truth within its noise, and the same run reduced with the
nominal geometry is measurably biased."""

import math
from dataclasses import replace

import numpy as np
import pytest

from drivers.raw import read_raw
from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import run_frames
from gonio.base.tomlfile import dumps_toml, read_toml
from gonio.calibration.camera import calibrate_camera
from gonio.calibration.light import calibrate_light
from gonio.calibration.pose import calibrate_pose
from gonio.calibration.radiometric import RadiometricOptions, radiometric
from gonio.physics.brdf import load_material, resolve_material
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import pose_samples
from gonio.rigs.caldocs import Calibration, StageGeometry, load_calibrations
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320

FX_SCALE = 1.012
ZEROS = {"yaw": 0.2, "tilt": -0.15, "spin": 0.3, "light": 0.25}
LAMP = (0.004, 0.0, -0.002)  # radial, along, up (m): the lamp off its place on the arm
TILT_DEG, TILT_AZ = 0.3, 30.0
OFFSET = (0.0005, -0.001, 0.0008)
INTENSITY = (1.1, 0.9, 1.2)


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("hidden")
    rig = load_rig(GONIO4_320)
    doc = read_toml(rig.scene, "scene")
    doc["scene"]["rig"] = "sim:gonio4"
    doc["light"] = {"intensity": list(INTENSITY)}
    doc.setdefault("effects", {}).update({
        "camera_intrinsics": {"fx_scale": FX_SCALE, "fy_scale": FX_SCALE, "cx_shift_px": 0.0, "cy_shift_px": 0.0},
        "axis_zero_offsets": dict(ZEROS),
        "sample_misalignment": {"tilt_deg": TILT_DEG, "tilt_azimuth_deg": TILT_AZ, "offset_m": list(OFFSET)},
        "light_offset": {"radial_m": LAMP[0], "along_m": LAMP[1], "up_m": LAMP[2]},
    })
    scene = d / "scene.toml"
    scene.write_text(dumps_toml(doc))
    quiet = {"progress": lambda s: None}
    cam = calibrate_camera(rig, d / "cam.json", scene=scene, **quiet)
    calibrate_pose(rig, d / "stage.json", camera_file=d / "cam.json", scene=scene, **quiet)
    pose = calibrate_light(rig, d / "pose.json", d / "stage.json", camera_file=d / "cam.json", scene=scene,
                           **quiet)
    radiometric(rig, d / "rad.json", RadiometricOptions(camera_file=str(d / "cam.json"),
                                                                 pose_file=str(d / "pose.json")), scene=scene, **quiet)
    radiometric(rig, d / "rad-nominal.json", RadiometricOptions(), scene=scene, **quiet)
    write_plan(make_plan(rig, PlanOptions("merl-grid", stride=(18, 18, 36))), d / "plan.json")
    acquire(AcquireOptions(rig, str(d / "plan.json"), str(d / "run"), scene=str(scene), quiet=True,
                           calibration=(str(d / "rad.json"), str(d / "cam.json"), str(d / "pose.json"))))
    return d, rig, cam, pose


def test_calibrations_recover_the_hidden_values(rig_run):
    d, rig, cam, pose = rig_run
    fx = 3600.0 * FX_SCALE
    assert abs(cam["camera"]["fx"] - fx) < 3 * cam["std"]["fx"] and abs(cam["camera"]["fx"] / fx - 1) < 0.005
    sd = pose["std"]
    for axis, truth in ZEROS.items():
        est, s = pose["zero_deg"][axis], sd[f"zero_{axis}_deg"]
        assert abs(est - truth) < 3 * s and s < 0.06, (axis, est, truth, s)
    a = math.radians(TILT_AZ)
    for k, truth in (("tilt_x_deg", TILT_DEG * math.cos(a)), ("tilt_y_deg", TILT_DEG * math.sin(a))):
        est = pose["tilt_xy_deg"][0 if k == "tilt_x_deg" else 1]
        assert abs(est - truth) < 3 * sd[k] and sd[k] < 0.06, (k, est, truth, sd[k])
    for i, axis in enumerate("xyz"):
        assert abs(pose["offset_m"][i] - OFFSET[i]) < 3 * sd[f"offset_{axis}_m"], axis
    # the lamp: its height to a millimetre; its radial place only loosely (the
    # spots barely see it), but within its stated uncertainty
    up, radial = pose["light_offset_m"][2], pose["light_offset_m"][0]
    assert abs(up - LAMP[2]) < 3 * sd["light_up_m"] and sd["light_up_m"] < 1e-3
    assert abs(radial - LAMP[0]) < 3 * sd["light_radial_m"]
    # K is what the white reference sees: the intensity at the lamp's distance
    # as calibrated. The radial place is known only to its σ (2 mm here; kept
    # nominal when within 2σ), so K is K_true (L + dr_cal)² / (L + dr_true)²,
    # which the reduction, with the same geometry, undoes
    cs = load_calibrations([d / "rad.json"], rig)
    k_true = np.asarray(rig.radiometry.sensitivity) * np.asarray(INTENSITY)
    L = rig.model.light_distance
    seen = k_true * ((L + pose["light_offset_m"][0]) / (L + LAMP[0])) ** 2
    assert np.all(np.abs(np.asarray(cs.radiometric.k_rgb) / seen - 1) < 3e-3)


def _pixel_errors(d, rig, cal, camera, stage):
    """Per pixel of every third pose: the reduced value's z-score against the
    true BRDF at the pixel's true directions, the ratio to it, and the angle
    between the reduced and the true direction to the light (deg)."""
    a = math.radians(TILT_AZ)
    true_stage = StageGeometry(dict(ZEROS), (TILT_DEG * math.cos(a), TILT_DEG * math.sin(a)), OFFSET, LAMP)
    true_cam = replace(rig.camera, fx=rig.camera.fx * FX_SCALE, fy=rig.camera.fy * FX_SCALE)
    true_k = Calibration(tuple(np.asarray(rig.radiometry.sensitivity) * np.asarray(INTENSITY)))
    material = load_material(resolve_material("gold-ggx"))
    noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    by_pose, _ = run_frames(d / "run")
    z, ratio, angle = [], [], []
    for p in sorted(by_pose)[::3]:
        frames = [read_raw(d / "run" / e["file"]) for e in by_pose[p]]
        s = pose_samples(rig, frames, cal, noise, camera=camera, stage=stage)
        t = pose_samples(rig, frames, true_k, noise, camera=true_cam, stage=true_stage)
        both = s["mask"] & t["mask"]
        pick = both[s["mask"]]
        f, v, ch = s["f"][pick], s["var"][pick], s["channel"][pick]
        wi_t, wo_t = t["geometry"].wi[both], t["geometry"].wo[both]
        truth = material.eval(wi_t, wo_t)[np.arange(ch.size), ch]
        ok = truth > 0.05 * truth.max()
        z.append(((f - truth) / np.sqrt(v))[ok])
        ratio.append((f / truth)[ok])
        cosang = np.clip(np.sum(wi_t * s["geometry"].wi[both], axis=-1), -1.0, 1.0)
        angle.append(np.degrees(np.arccos(cosang)))
    return np.concatenate(z), np.concatenate(ratio), np.concatenate(angle)


@pytest.mark.slow
def test_calibrated_reduction_matches_truth_and_nominal_is_biased(rig_run):
    d, rig, _, _ = rig_run
    cal = load_calibrations([d / "rad.json", d / "cam.json", d / "pose.json"], rig)
    nominal = load_calibrations([d / "rad-nominal.json"], rig)
    z, r, ang = _pixel_errors(d, rig, cal.radiometric, cal.camera, cal.stage)
    zn, rn, angn = _pixel_errors(d, rig, nominal.radiometric, None, None)
    # calibrated: residuals at the noise (z-scores of unit spread, centred),
    # directions within 0.1°
    assert abs(np.mean(z)) < 0.3 and np.std(z) < 1.15, (np.mean(z), np.std(z))
    assert abs(np.median(r) - 1) < 5e-3 and np.max(ang) < 0.1
    # nominal: biased, many times the noise, and directions off by tenths of a degree
    # (measured: calibrated z −0.16 ± 1.05, nominal z 0.20 ± 2.2; median ratio
    # 0.998 against 1.010; light direction off by 0.02° against 0.5°)
    assert abs(np.mean(zn)) > 1.0 or np.std(zn) > 1.8, (np.mean(zn), np.std(zn))
    assert np.mean(angn) > 0.3 and np.mean(angn) > 5 * np.mean(ang)
    assert abs(np.median(rn) - 1) > 3 * abs(np.median(r) - 1)
    # ...by the geometry, not by a white reference gone wrong: its K averaged
    # with weights from each pixel's measured variance favoured the pixels the
    # nominal mask wrongly counts as the sample (dark ones): the median ratio was 7.2
    assert abs(np.median(rn) - 1) < 0.03, np.median(rn)


def test_the_run_records_its_calibrations_and_reduce_uses_them(rig_run, tmp_path, capsys):
    import json

    from gonio.cli.main import main
    from gonio.physics.table import read_table

    d, _, _, _ = rig_run
    manifest = json.loads((d / "run" / "manifest.json").read_text())
    assert [c["kind"] for c in manifest["calibration"]] == ["radiometric", "camera", "pose"]
    assert main(["reduce", str(d / "run"), "-o", str(tmp_path / "t.npz"), "--quiet"]) == 0
    t = read_table(tmp_path / "t.npz")
    assert [c["kind"] for c in t.metadata["calibrations"]] == ["radiometric", "camera", "pose"]
    # the original changed after the run recorded it: the run reduces with its own copy, and says so
    original = (d / "pose.json").read_text()
    (d / "pose.json").write_text(original.replace('"rms_px"', '"rms_px_"'))
    assert main(["reduce", str(d / "run"), "-o", str(tmp_path / "v.npz"), "--quiet"]) == 0
    assert "changed since the run recorded it; reducing with the run's copy" in capsys.readouterr().out
    (d / "pose.json").write_text(original)
    # the run's own copy changed: refused
    copy = d / "run" / "calibrations" / "pose.json"
    kept = copy.read_text()
    copy.write_text(kept.replace('"rms_px"', '"rms_px_"'))
    try:
        assert main(["reduce", str(d / "run"), "-o", str(tmp_path / "u.npz"), "--quiet"]) == 2
        assert "changed since the run recorded it" in capsys.readouterr().err
        assert not (tmp_path / "u.npz").exists()
    finally:
        copy.write_text(kept)  # the run is shared by the module's tests
