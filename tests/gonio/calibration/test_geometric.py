"""Camera calibration from ChArUco images on the simulated rig: the hidden
true intrinsics are recovered within the stated uncertainty; bad image sets
are refused, naming the images and why, and write no file."""

import json

import numpy as np
import pytest

from gonio.base.errors import InputError
from gonio.base.tomlfile import dumps_toml, read_toml
from gonio.calibration.camera import BoardSpec, calibrate_camera
from gonio.cli.main import main
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320, SPHERE_256


def _scene(tmp_path, rig=GONIO4_320, board=None, **effects):
    r = load_rig(rig)
    doc = read_toml(r.scene, "scene")
    doc["scene"]["rig"] = rig
    doc.setdefault("effects", {}).update(effects)
    if board is not None:
        doc["board"] = board
    p = tmp_path / "scene.toml"
    p.write_text(dumps_toml(doc))
    return p


@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    """A camera whose true focal length is 1.2 % longer than nominal and whose
    principal point is 3 px off (the narrow field cannot see the latter)."""
    d = tmp_path_factory.mktemp("cam")
    scene = _scene(d, camera_intrinsics={"fx_scale": 1.012, "fy_scale": 1.012, "cx_shift_px": 3.0,
                                         "cy_shift_px": -2.0})
    out = d / "cam.json"
    doc = calibrate_camera(load_rig(GONIO4_320), out, scene=scene, progress=lambda s: None)
    return d, out, doc


def test_recovers_the_hidden_focal_length(hidden):
    _, out, doc = hidden
    truth = 3600.0 * 1.012
    fx, sx = doc["camera"]["fx"], doc["std"]["fx"]
    assert doc["model"] == "narrow" and doc["rejected"] == []
    assert abs(fx / truth - 1) < 0.005  # the 0.5 %
    assert abs(fx - truth) < 3 * sx  # and within the stated uncertainty
    assert sx / fx < 0.002  # which is not inflated to pass
    # the nominal focal length is measurably wrong: 1.2 % is many standard errors
    assert abs(3600.0 - fx) > 10 * sx
    assert doc["rms_px"] < 0.5 and len(doc["images"]) >= 20
    on_disk = json.loads(out.read_text())
    assert on_disk["camera"] == doc["camera"]
    # each image's recorded checksum is that of its file's bytes beside the document (a check of its length
    # alone passed every image recorded with another image's checksum)
    import hashlib

    for i in on_disk["images"]:
        assert i["sha256"] == hashlib.sha256((out.parent / i["file"]).read_bytes()).hexdigest(), i["file"]


def test_the_same_images_from_a_folder_give_the_same_fit(hidden, tmp_path):
    d, _, doc = hidden
    again = calibrate_camera(load_rig(GONIO4_320), tmp_path / "again.json", images=d / "cam.frames", progress=lambda s: None)
    assert again["camera"]["fx"] == pytest.approx(doc["camera"]["fx"], rel=1e-9)


def test_a_board_that_is_not_the_configured_one_is_refused(tmp_path):
    scene = _scene(tmp_path, board={})  # the board on the holder: DICT_4X4_50
    out = tmp_path / "cam.json"
    with pytest.raises(InputError, match=r"only 0 of \d+ images.*board-00\.dng: no ArUco markers of DICT_5X5_50"):
        calibrate_camera(load_rig(GONIO4_320), out, BoardSpec(dictionary="DICT_5X5_50"), scene=scene, progress=lambda s: None)
    assert not out.exists()


def test_a_folder_without_usable_images(tmp_path):
    (tmp_path / "notes.txt").write_text("no images here")
    with pytest.raises(InputError, match="holds no raw images"):
        calibrate_camera(load_rig(GONIO4_320), tmp_path / "c.json", images=tmp_path, progress=lambda s: None)
    # raw frames of something else (dark frames of the radiometric calibration)
    from drivers.raw import write_dng
    from gonio.rigs.rig import open_rig

    r = open_rig(load_rig(GONIO4_320))
    with r:
        for k in range(7):
            write_dng(r.camera.capture(0.01), tmp_path / f"dark-{k}.dng")
    with pytest.raises(InputError, match=r"only 0 of 7 images.*dark-0\.dng: no ArUco markers"):
        calibrate_camera(load_rig(GONIO4_320), tmp_path / "c.json", images=tmp_path, progress=lambda s: None)
    assert not (tmp_path / "c.json").exists()
    with pytest.raises(InputError, match="no such folder"):
        calibrate_camera(load_rig(GONIO4_320), tmp_path / "c.json", images=tmp_path / "missing", progress=lambda s: None)


def test_a_rig_without_a_sample_stage_is_calibrated_with_a_held_board(tmp_path):
    """sim:sphere cannot pose a board: the simulator shows it held in front of
    the sphere at the same spread of orientations; the focal length is found."""
    scene = _scene(tmp_path, rig="sim:sphere", camera_intrinsics={"fx_scale": 1.01, "fy_scale": 1.01,
                                                                  "cx_shift_px": 0.0, "cy_shift_px": 0.0})
    doc = calibrate_camera(load_rig(SPHERE_256), tmp_path / "c.json", scene=scene, progress=lambda s: None)
    fx, sx = doc["camera"]["fx"], doc["std"]["fx"]
    assert doc["rejected"] == [] and abs(fx - 4040.0) < 3 * sx and abs(fx / 4040.0 - 1) < 0.005
    # a real rig without a stage has no one to hold the board: it needs images
    from gonio.calibration.boards import board_poses

    with pytest.raises(InputError, match="cannot pose a board.*--images"):
        board_poses(load_rig(SPHERE_256))


def test_a_board_in_a_sphere_scene_is_refused(tmp_path):
    from gonio.rigs.rig import open_rig

    scene = _scene(tmp_path, rig="sim:sphere", board={})
    with pytest.raises(InputError, match="needs a flat sample holder"):
        open_rig(load_rig(SPHERE_256), scene)


def test_wide_field_camera_fits_principal_point_and_distortion(tmp_path):
    """A short lens close to the sample: the full model (f, principal point,
    k1) is determinable and found."""
    from gonio.rigs.rigfile import resolve_rig

    doc = read_toml(resolve_rig(GONIO4_320), "rig")
    doc["rig"]["scene"] = str((load_rig(GONIO4_320).scene).resolve())
    doc["geometry"]["camera_distance_m"] = 0.25
    doc["camera"].update({"width": 640, "height": 480, "fx": 1400.0})
    rig_path = tmp_path / "wide.toml"
    rig_path.write_text(dumps_toml(doc))
    scene = _scene(tmp_path, rig=str(rig_path), lens_distortion={"k1": -0.08, "k2": 0.0},
                   camera_intrinsics={"fx_scale": 1.01, "fy_scale": 1.01, "cx_shift_px": 6.0, "cy_shift_px": -4.0})
    out = calibrate_camera(load_rig(str(rig_path)), tmp_path / "c.json", scene=scene, progress=lambda s: None)
    c, s = out["camera"], out["std"]
    assert out["model"] == "full"
    for k, truth in (("fx", 1414.0), ("fy", 1414.0), ("cx", 319.5 + 6.0), ("cy", 239.5 - 4.0), ("k1", -0.08)):
        assert abs(c[k] - truth) < max(4 * s[k], 1e-9), (k, c[k], truth, s[k])
    # the 45 mm board spans a third of this field, so k1 and f trade: σf ≈ 0.3 %
    assert abs(c["fx"] / 1414.0 - 1) < 0.01 and s["fx"] / c["fx"] < 0.005


def test_cli_camera_and_show(hidden, tmp_path, capsys):
    d, out, _ = hidden
    assert main(["calibrate", "show", str(out)]) == 0
    text = capsys.readouterr().out
    assert "narrow field model" in text and "fx = " in text and "held at nominal" in text
    assert main(["calibrate", "camera", "--rig", GONIO4_320, "--images", str(d / "cam.frames"),
                 "-o", str(tmp_path / "c.json")]) == 0
    assert "wrote" in capsys.readouterr().out
    assert main(["calibrate", "camera", "--rig", GONIO4_320, "--board-dictionary", "DICT_NOPE",
                 "-o", str(tmp_path / "x.json")]) == 2
    assert "not an OpenCV ArUco dictionary" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_spot_centroid_finds_a_spot_and_refuses_flat_or_saturated_frames():
    from drivers.frame import Frame
    from gonio.calibration.light import spot_centroid

    def frame(raw):
        return Frame(raw=raw.astype(np.uint16), exposure_s=0.01, gain=1.0, cfa_pattern="RGGB",
                     black_level=np.full((2, 2), 256.0), white_level=4095, rig_time_s=0.0, wall_time=0.0)

    rng = np.random.default_rng(2)
    v, u = np.mgrid[0:60, 0:80]
    spot = 256 + 2000 * np.exp(-((u - 41.3) ** 2 + (v - 22.7) ** 2) / (2 * 2.0**2)) + rng.normal(0, 1.5, (60, 80))
    sens = (1.0, 1.0, 1.0)
    c, why = spot_centroid(frame(np.round(spot)), sens)
    assert why == "" and np.allclose(c, (41.3, 22.7), atol=0.02)
    c, why = spot_centroid(frame(np.round(256 + rng.normal(0, 1.5, (60, 80)))), sens)
    assert c is None and "no specular spot" in why
    sat = np.minimum(np.round(spot * 3), 4095)
    c, why = spot_centroid(frame(sat), sens)
    assert c is None and "saturated" in why
    # a noise-free frame (an ideal scene): its background is all one value
    # (the scatter of "the pixels below the median" was nan, and refused it)
    clean = 256 + np.round(2000 * np.exp(-((u - 41.3) ** 2 + (v - 22.7) ** 2) / (2 * 2.0**2)))
    c, why = spot_centroid(frame(clean), sens)
    assert why == "" and np.allclose(c, (41.3, 22.7), atol=0.02)


def test_light_on_a_sphere_rig_from_a_mirror_sphere(tmp_path):
    """sim:sphere has no stage: its light's arm zero and height come from the
    lamp's image on a mirror sphere at ten arm angles."""
    from gonio.calibration.light import calibrate_light

    scene = _scene(tmp_path, rig="sim:sphere", axis_zero_offsets={"light": 0.3},
                   light_offset={"radial_m": 0.003, "along_m": 0.0, "up_m": 0.002})
    doc = calibrate_light(load_rig(SPHERE_256), tmp_path / "pose.json", None, scene=scene, progress=lambda s: None)
    sd = doc["std"]
    assert abs(doc["zero_deg"]["light"] - 0.3) < 3 * sd["zero_light_deg"] and sd["zero_light_deg"] < 0.06
    assert abs(doc["light_offset_m"][2] - 0.002) < 3 * sd["light_up_m"] and sd["light_up_m"] < 1e-3
    # the radial place is not seen by a mirror sphere: not fitted, nominal, and said so
    assert doc["not_observable"] == ["light_radial_m"] and doc["light_offset_m"][0] == 0.0
    assert doc["kept_nominal"] == []
    with pytest.raises(InputError, match="needs its pose calibration first"):
        calibrate_light(load_rig(GONIO4_320), tmp_path / "x.json", None, progress=lambda s: None)


def test_sphere_centre_from_its_silhouette(tmp_path):
    """sim:sphere's pose: the sphere sits 2, −1.5, 1 mm off; its silhouette
    under four lights gives the centre within the stated (jackknife)
    uncertainty, across the view to a few hundredths of a millimetre."""
    from gonio.calibration.pose import calibrate_pose
    from gonio.calibration.show import show_lines

    truth = (0.002, -0.0015, 0.001)
    scene = _scene(tmp_path, rig="sim:sphere",
                   sample_misalignment={"tilt_deg": 0.0, "tilt_azimuth_deg": 0.0, "offset_m": list(truth)})
    doc = calibrate_pose(load_rig(SPHERE_256), tmp_path / "pose.json", scene=scene, progress=lambda s: None)
    for k, axis in enumerate("xyz"):
        est, sd = doc["offset_m"][k], doc["std"][f"offset_{axis}_m"]
        assert abs(est - truth[k]) < 3 * sd, (axis, est, truth[k], sd)
    assert doc["std"]["offset_y_m"] < 5e-5 and doc["std"]["offset_z_m"] < 5e-5
    assert doc["silhouette_points"] > 200
    assert "sphere's centre" in "\n".join(show_lines(tmp_path / "pose.json"))


def test_bad_camera_command_arguments(tmp_path, capsys):
    for args, words in ((["--board-squares", "5"], "expected two integers X,Y"),
                        (["--board-squares", "2,5"], "at least 3 × 3 squares"),
                        (["--board-marker-mm", "12"], "markers smaller than squares"),
                        (["--distance-tolerance-mm", "0"], "expected a distance uncertainty in (0, 1000] mm"),
                        (["--distance-tolerance-mm", "inf"], "expected a distance uncertainty in (0, 1000] mm")):
        assert main(["calibrate", "camera", "--rig", GONIO4_320, "-o", str(tmp_path / "c.json"), *args]) == 2
        assert words in capsys.readouterr().err
    assert not (tmp_path / "c.json").exists()
