"""The proof in simulation for the sphere rig (issue 14, as the gonio4 rig has
in test_hidden_misalignment.py): a sim:sphere whose sphere sits off centre,
whose light arm's zero is off and whose lamp sits low and out on its arm,
under a light of another intensity. The calibrations recover the centre, the
arm's zero and the lamp's height within their stated uncertainty; the lamp's
radial place, which a mirror sphere does not see, is reported as such and kept
nominal (the white reference absorbs its 1/r²); a run reduced with the
calibrations is centred on the truth at the right level, its spread a few
times the noise (the arm's zero is known to ±0.05°), and reduced with the
nominal geometry it is many times worse."""

import numpy as np
import pytest

from drivers.raw import read_raw
from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import run_frames
from gonio.base.tomlfile import dumps_toml, read_toml
from gonio.calibration.light import calibrate_light
from gonio.calibration.pose import calibrate_pose
from gonio.calibration.radiometric import RadiometricOptions, radiometric
from gonio.physics.brdf import load_material, resolve_material
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import pose_samples
from gonio.rigs.caldocs import Calibration, StageGeometry, load_calibrations
from gonio.rigs.rigfile import load_rig
from tests.helpers import SPHERE_256

ZERO = 0.3  # the light arm's zero (deg)
LAMP = (0.003, 0.0, -0.002)  # radial, along, up (m)
OFFSET = (0.0, 0.0003, -0.0002)  # the sphere's centre (m, world); x is along the optical axis
INTENSITY = (1.1, 0.9, 1.2)


@pytest.fixture(scope="module")
def sphere_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("sphere-hidden")
    rig = load_rig(SPHERE_256)
    doc = read_toml(rig.scene, "scene")
    doc["scene"]["rig"] = "sim:sphere"
    doc["light"] = {"intensity": list(INTENSITY)}
    doc.setdefault("effects", {}).update({
        "axis_zero_offsets": {"light": ZERO},
        "sample_misalignment": {"tilt_deg": 0.0, "tilt_azimuth_deg": 0.0, "offset_m": list(OFFSET)},
        "light_offset": {"radial_m": LAMP[0], "along_m": LAMP[1], "up_m": LAMP[2]},
    })
    scene = d / "scene.toml"
    scene.write_text(dumps_toml(doc))
    quiet = {"progress": lambda s: None}
    calibrate_pose(rig, d / "stage.json", scene=scene, **quiet)
    pose = calibrate_light(rig, d / "pose.json", d / "stage.json", scene=scene, **quiet)
    radiometric(rig, d / "rad.json", RadiometricOptions(pose_file=str(d / "pose.json")), scene=scene, **quiet)
    radiometric(rig, d / "rad-nominal.json", RadiometricOptions(), scene=scene, **quiet)
    write_plan(make_plan(rig, PlanOptions("merl-grid", stride=(1, 15, 1))), d / "plan.json")
    acquire(AcquireOptions(rig, str(d / "plan.json"), str(d / "run"), scene=str(scene), quiet=True,
                           calibration=(str(d / "rad.json"), str(d / "pose.json"))))
    return d, rig, pose


@pytest.mark.slow
def test_sphere_calibrations_recover_the_hidden_lamp_and_centre(sphere_run):
    _, _, pose = sphere_run
    sd = pose["std"]
    est, s = pose["zero_deg"]["light"], sd["zero_light_deg"]
    assert abs(est - ZERO) < 3 * s and s < 0.1 and abs(est) > 2 * s, (est, s)
    up = pose["light_offset_m"][2]
    assert abs(up - LAMP[2]) < 3 * sd["light_up_m"] and sd["light_up_m"] < 1e-3, (up, sd["light_up_m"])
    # across the view the centre is found; along it (x) it is not significant and stays nominal
    for i, axis in ((1, "y"), (2, "z")):
        assert abs(pose["offset_m"][i] - OFFSET[i]) < 3 * sd[f"offset_{axis}_m"], axis
    assert "offset_x_m" in pose["kept_nominal"] and pose["offset_m"][0] == 0.0
    # the lamp's radial place: not seen by a mirror sphere, said so, and nominal
    assert pose["not_observable"] == ["light_radial_m"] and pose["light_offset_m"][0] == 0.0
    assert "light_radial_m" not in pose["estimate"]


def _pixel_errors(d, rig, cal, stage):
    """Per pixel of every pose: the reduced value's z-score against the true
    BRDF at the pixel's true directions, and the ratio to it."""
    true_stage = StageGeometry({"light": ZERO}, (0.0, 0.0), OFFSET, LAMP)
    true_k = Calibration(tuple(np.asarray(rig.radiometry.sensitivity) * np.asarray(INTENSITY)))
    material = load_material(resolve_material("plastic-beckmann"))
    noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    by_pose, _ = run_frames(d / "run")
    z, ratio = [], []
    for p in sorted(by_pose):
        frames = [read_raw(d / "run" / e["file"]) for e in by_pose[p]]
        s = pose_samples(rig, frames, cal, noise, stage=stage)
        t = pose_samples(rig, frames, true_k, noise, stage=true_stage)
        both = s["mask"] & t["mask"]
        pick = both[s["mask"]]
        f, v, ch = s["f"][pick], s["var"][pick], s["channel"][pick]
        g = t["geometry"]
        truth = material.eval(g.wi[both], g.wo[both])[np.arange(ch.size), ch]
        if truth.size == 0:  # a pose whose every pixel is saturated or unlit
            continue
        ok = truth > 0.05 * truth.max()
        z.append(((f - truth) / np.sqrt(v))[ok])
        ratio.append((f / truth)[ok])
    return np.concatenate(z), np.concatenate(ratio)


@pytest.mark.slow
def test_sphere_calibrated_reduction_matches_truth_and_nominal_is_biased(sphere_run):
    d, rig, _ = sphere_run
    cal = load_calibrations([d / "rad.json", d / "pose.json"], rig)
    nominal = load_calibrations([d / "rad-nominal.json"], rig)
    z, r = _pixel_errors(d, rig, cal.radiometric, cal.stage)
    zn, rn = _pixel_errors(d, rig, nominal.radiometric, None)
    # calibrated: centred, the level right (the lamp's radial place, kept
    # nominal, absorbed by the white reference measured with the same
    # geometry), the spread a few times the noise: the arm's zero is known to
    # ±0.05° (the silhouette's centre limits it), which the highlight's pixels
    # show. Measured: calibrated z +0.05 ± 2.7, median ratio 1.0005, mean
    # |ratio − 1| 2.0 %; nominal z −3.8 ± 35, median ratio 0.990, 5.2 %.
    assert abs(np.mean(z)) < 0.3 and np.std(z) < 3.5, (np.mean(z), np.std(z))
    assert abs(np.median(r) - 1) < 3e-3, np.median(r)
    # nominal: the sphere 0.36 mm off and the lamp 0.3° and 2 mm off make the
    # highlight's pixels many standard errors wrong
    assert np.std(zn) > 5 * np.std(z), (np.std(zn), np.std(z))
    assert np.mean(np.abs(rn - 1)) > 2 * np.mean(np.abs(r - 1))
