"""The sample's window (issue 16): the rays of a crop of the image, the pixel
bounding box of the sample's image, and the pixel geometry of that crop —
against the whole image's, and against a projection of the sample's outline
written here."""

import math
from dataclasses import replace

import numpy as np
import pytest

from gonio.rigs.kinematics import CameraModel, Gonio4, rot_x, rot_y, rot_z
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320, SPHERE_256

FIELDS = ("hit", "point", "wi", "wo", "light_distance", "solid_angle", "footprint")


def wide(k1=0.0, k2=0.0, **kw):
    """A short lens (fx = 400 px on 320 × 240): distortion of a few tenths moves the sample's edge by pixels."""
    return CameraModel.looking_at_origin(320, 240, 400.0, k1=k1, k2=k2, **kw)


def test_the_rays_of_a_window_are_the_crop_of_the_whole_image_s():
    cam = CameraModel.looking_at_origin(64, 48, 300.0, cx=30.2, cy=25.7, k1=-0.3, k2=0.1)
    d, s = cam.rays()
    d, s = d.copy(), s.copy()
    for win in [(0, 48, 0, 64), (3, 17, 5, 40), (0, 1, 63, 64), (47, 48, 0, 64), (10, 10, 0, 0), (20, 21, 7, 8)]:
        y0, y1, x0, x1 = win
        dw, sw = cam.rays(window=win)
        assert dw.shape == (y1 - y0, x1 - x0, 3) and sw.shape == (y1 - y0, x1 - x0)
        assert np.array_equal(dw, d[y0:y1, x0:x1]) and np.array_equal(sw, s[y0:y1, x0:x1])
        # the most recent window is cached, read-only
        assert cam.rays(window=win)[0] is dw and not dw.flags.writeable and not sw.flags.writeable
    # the whole image after a window: as before
    d2, s2 = cam.rays()
    assert np.array_equal(d2, d) and np.array_equal(s2, s) and cam.rays()[0] is d2
    assert cam.rays(window=(0, 48, 0, 64))[0] is d2  # the whole image is the window of all of it
    for bad in [(0, 49, 0, 64), (-1, 4, 0, 4), (5, 4, 0, 4), (0, 4, 3, 65)]:
        with pytest.raises(ValueError, match="window"):
            cam.rays(window=bad)
    with pytest.raises(ValueError, match="not both"):
        cam.rays(np.zeros(2), np.zeros(2), window=(0, 1, 0, 1))


# ------------------------------------------------------------------ the window against the sample's outline


def _project(cam, dirs):
    """(u, v) of ray directions (n, 3) from the camera: the reference rigs' pinhole (on +x looking at the origin,
    image right = +y, down = -z), then OpenCV's x_d = x (1 + k1 r² + k2 r⁴)."""
    x, y = dirs[:, 1] / -dirs[:, 0], -dirs[:, 2] / -dirs[:, 0]
    r2 = x * x + y * y
    s = 1.0 + cam.k1 * r2 + cam.k2 * r2 * r2
    return cam.cx + cam.fx * x * s, cam.cy + cam.fy * y * s


def _sphere_box(cam, centre, radius):
    """The continuous bounding box of a sphere's image: the cone of rays from the camera touching it."""
    a = centre - cam.position
    D = np.linalg.norm(a)
    a /= D
    e1 = np.cross(a, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    al = math.asin(radius / D)
    phi = np.linspace(0, 2 * math.pi, 200_000, endpoint=False)[:, None]
    u, v = _project(cam, math.cos(al) * a + math.sin(al) * (np.cos(phi) * e1 + np.sin(phi) * e2))
    return v.min(), v.max(), u.min(), u.max()


def _square_box(cam, centre, side):
    """The continuous bounding box of the image of a square facing the camera (in the world's y–z plane)."""
    s = np.linspace(-side / 2, side / 2, 50_001)
    e = np.full_like(s, side / 2)
    yz = np.concatenate([np.stack(c, -1) for c in ((s, e), (s, -e), (e, s), (-e, s))])
    p = centre + np.column_stack((np.zeros(len(yz)), yz))
    u, v = _project(cam, p - cam.position)
    return v.min(), v.max(), u.min(), u.max()


def _expected(cam, box, margin):
    vmin, vmax, umin, umax = box
    clip = lambda x, n: int(min(max(x, 0), n))  # noqa: E731
    return (clip(math.floor(vmin) - margin, cam.height), clip(math.floor(vmax) + 1 + margin, cam.height),
            clip(math.floor(umin) - margin, cam.width), clip(math.floor(umax) + 1 + margin, cam.width))


def _near_integer(box):
    return any(abs(x - round(x)) < 1e-3 for x in box)


@pytest.mark.parametrize("k1, k2", [(0.0, 0.0), (-0.4, 0.0), (0.5, -0.2)])
@pytest.mark.parametrize("margin", [0, 2, 5])
def test_the_window_is_the_sample_s_outline_padded_by_the_margin(k1, k2, margin):
    """Against the bounding box of the sample's image projected here (a sphere's tangent cone, a square's border)
    through the forward distortion: the window is that box's pixel centres padded by the margin, exactly, and the
    hit pixels span the box (a window one pixel short, without its margin, or with the distortion left out of the
    projection differs by a pixel or more: the distortion moves most of these edges by 2 to 10 pixels)."""
    cam = wide(k1, k2)
    sphere = replace(load_rig(SPHERE_256).model, radius=0.06)
    square = replace(load_rig(GONIO4_320).model, sample_size=0.12)
    facing = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # the square's normal towards the camera
    pinhole = replace(cam, k1=0.0, k2=0.0)
    rng = np.random.default_rng(7)
    checked = moved = 0
    for _ in range(12):
        rho, phi = rng.uniform(0.14, 0.2), rng.uniform(0, 2 * math.pi)  # off the axis, where distortion is felt
        off = np.array([0.0, rho * math.cos(phi), 0.8 * rho * math.sin(phi)])
        for m, outline in [(sphere, lambda c, o=off: _sphere_box(c, o, sphere.radius)),
                           (square, lambda c, o=off: _square_box(c, o, square.sample_size))]:
            box = outline(cam)
            if _near_integer(box):
                continue
            rotation = facing if m is square else None
            win = m.sample_window(m.home_pose(), cam, rotation=rotation, offset=off, margin=margin)
            assert win == _expected(cam, box, margin), (type(m).__name__, off, box)
            hit = m.pixel_geometry(m.home_pose(), cam, rotation=rotation, offset=off).hit
            ys, xs = np.nonzero(hit)
            vmin, vmax, umin, umax = box
            span = (ys.min(), ys.max(), xs.min(), xs.max())
            if m is sphere or k1 <= 0:  # (a pincushion square's extremes are its sharp corners, between pixels)
                assert span == (math.ceil(vmin), math.floor(vmax), math.ceil(umin), math.floor(umax))
            else:
                assert win[0] <= span[0] and span[1] < win[1] and win[2] <= span[2] and span[3] < win[3]
            moved += max(abs(a - b) for a, b in zip(outline(pinhole), box, strict=True)) > 1.5
            checked += 1
    assert checked >= 18
    assert (moved >= checked // 2) == bool(k1 or k2)  # the distortion matters here


def _random_case(rng, rigs):
    rig = rigs[rng.integers(len(rigs))]
    m, cam = rig.model, rig.camera
    fx = float(np.exp(rng.uniform(math.log(150.0), math.log(8000.0))))
    k = rng.integers(4)
    k1 = 0.0 if k == 0 else float(rng.uniform(-0.3, 0.3))
    k2 = 0.0 if k < 2 else float(rng.uniform(-0.3, 0.3))
    cam = replace(cam, fx=fx, fy=fx * rng.uniform(0.95, 1.05), cx=cam.cx + rng.normal(0, 15),
                  cy=cam.cy + rng.normal(0, 15), k1=k1, k2=k2)
    size = min(0.5, float(rng.uniform(0.2, 1.0)) * 320 / fx)  # metres at 1 m: a fifth to all of the frame across
    m = replace(m, sample_size=size) if isinstance(m, Gonio4) else replace(m, radius=size / 2)
    pose = {n: float(rng.uniform(a.min, a.max)) for n, a in m.axes.items()}
    mis = rot_x(rng.normal(0, 0.05)) @ rot_y(rng.normal(0, 0.05)) @ rot_z(rng.normal(0, 0.05))
    rotation = mis @ m.sample_rotation(pose) if isinstance(m, Gonio4) else mis
    off = np.clip(rng.normal(0, 0.5 * 160 / fx, 3), -0.3, 0.3)  # up to past the frame's edge
    return m, cam, pose, rotation, off


def test_every_pixel_that_sees_the_sample_is_in_its_window():
    """Seeded random rigs, poses, misalignments, offsets (samples partly and wholly out of frame) and distortions:
    the whole frame's hit mask lies inside the window; most windows are a small part of the frame."""
    rigs = [load_rig(GONIO4_320), load_rig(SPHERE_256)]
    rng = np.random.default_rng(16)
    kinds = {"full": 0, "empty": 0, "part": 0, "edge": 0}
    for _ in range(400):
        m, cam, pose, rotation, off = _random_case(rng, rigs)
        win = m.sample_window(pose, cam, rotation=rotation, offset=off)
        y0, y1, x0, x1 = win
        hit = m.pixel_geometry(pose, cam, rotation=rotation, offset=off).hit
        assert not hit[:y0].any() and not hit[y1:].any() and not hit[:, :x0].any() and not hit[:, x1:].any(), \
            (type(m).__name__, cam, pose, rotation, off, win)
        full = win == (0, cam.height, 0, cam.width)
        kinds["full" if full else "empty" if y0 == y1 else "part"] += 1
        kinds["edge"] += (not full and y0 < y1 and hit.any() and (hit[0].any() or hit[-1].any() or hit[:, 0].any()
                                                                  or hit[:, -1].any()))
    # the cases are not vacuous: windows smaller than the frame, samples cut by its edge, out of view or facing away
    assert kinds["part"] > 150 and kinds["full"] < 120 and kinds["edge"] > 20 and kinds["empty"] > 20, kinds


@pytest.mark.parametrize("spec", [GONIO4_320, SPHERE_256])
@pytest.mark.parametrize("k1, k2, tilt", [(0.0, 0.0, 0.0), (-0.2, 0.05, 0.01), (0.15, 0.0, 0.03)])
def test_windowed_pixel_geometry_is_the_crop_of_the_whole_frame_s(spec, k1, k2, tilt):
    rig = load_rig(spec)
    m = rig.model
    cam = replace(rig.camera, fx=rig.camera.fx / 3, fy=rig.camera.fy / 3, k1=k1, k2=k2)
    poses = [m.home_pose(), {**m.home_pose(), "light": -75.0}]
    if isinstance(m, Gonio4):
        poses += [{"yaw": 30.0, "tilt": -20.0, "spin": 45.0, "light": 70.0}, {"yaw": 75.0, "tilt": 5.0, "spin": 0.0,
                                                                              "light": 120.0}]
    off = np.array([0.002, -0.004, 0.003]) if tilt else np.zeros(3)
    for pose in poses:
        R = rot_x(tilt) @ rot_y(-tilt)
        rotation = R @ m.sample_rotation(pose) if isinstance(m, Gonio4) else (R if tilt else None)
        full = m.pixel_geometry(pose, cam, rotation=rotation, offset=off, light_offset=(0.01, 0.0, -0.002))
        assert full.window is None
        win = m.sample_window(pose, cam, rotation=rotation, offset=off)
        assert 0 < (win[1] - win[0]) * (win[3] - win[2]) < 0.3 * cam.width * cam.height
        y0, y1, x0, x1 = win
        for arg in (True, win):
            g = m.pixel_geometry(pose, cam, rotation=rotation, offset=off, light_offset=(0.01, 0.0, -0.002),
                                 window=arg)
            assert g.window == win
            for f in FIELDS:
                a, b = getattr(full, f)[y0:y1, x0:x1], getattr(g, f)
                assert a.shape == b.shape, f
                if f == "hit":
                    assert np.array_equal(a, b)
                else:
                    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12, err_msg=f)
        assert full.hit.sum() == g.hit.sum() > 100  # every hit is in the window


def test_the_sphere_caches_only_its_window_and_the_camera_only_the_last_window_s_rays():
    rig = load_rig("sim:sphere")  # 1.4 MP: its whole image's rays are 45 MB
    m, cam = rig.model, replace(rig.camera)
    g = m.pixel_geometry(m.home_pose(), cam, window=True)
    y0, y1, x0, x1 = g.window
    shape = (y1 - y0, x1 - x0)
    assert shape[0] < cam.height and g.hit.shape == shape
    assert all(a.shape[:2] == shape for a in m._camera_cache[2])
    assert cam._window_rays[0] == g.window and cam._window_rays[1][0].shape[:2] == shape
    again = m.pixel_geometry({"light": -60.0}, cam, window=True)  # another pose: the camera side is shared
    assert again.window == g.window and again.point is g.point


def test_a_sample_turned_away_from_the_camera_has_an_empty_window():
    rig = load_rig(GONIO4_320)
    m, cam = rig.model, rig.camera
    pose = {"yaw": 180.0, "tilt": 0.0, "spin": 0.0, "light": 30.0}  # its back to the camera
    assert m.sample_window(pose, cam) == (0, 0, 0, 0)
    g = m.pixel_geometry(pose, cam, window=True)
    assert g.hit.shape == (0, 0) and g.wi.shape == (0, 0, 3)
    assert not m.pixel_geometry(pose, cam).hit.any()
    # a sample far out of view: empty too; one behind the camera, or a distortion that folds back: the whole frame
    assert m.sample_window(m.home_pose(), cam, offset=np.array([0.0, 0.5, 0.0])) == (0, 0, 0, 0)
    barrel = replace(cam, k1=-0.3, k2=0.1)  # beyond the image's corner, where no pixel's ray is: out of view too
    assert m.sample_window(m.home_pose(), barrel, offset=np.array([0.0, 0.5, 0.0])) == (0, 0, 0, 0)
    assert m.sample_window(m.home_pose(), barrel, offset=np.array([0.0, 0.0, -0.04])) == (171, 240, 67, 252)
    # (lying flat just below the camera, its near half behind the camera's plane)
    assert m.sample_window(m.home_pose(), cam, offset=np.array([1.0, 0.0, -0.1]), rotation=np.eye(3)) == \
        (0, 240, 0, 320)
    folded = replace(cam, fx=200.0, fy=200.0, k1=-2.0)  # x (1 - 2 r²) turns back at r = 0.41, inside the image
    assert m.sample_window(m.home_pose(), folded) == (0, 240, 0, 320)
    s = load_rig(SPHERE_256).model
    assert s.sample_window(s.home_pose(), cam, offset=np.array([0.99, 0.0, 0.0])) == (0, 240, 0, 320)  # inside it


def test_the_bundled_gonio4_is_a_real_sensor_its_sample_filling_part_of_the_frame():
    """sim:gonio4's camera is a 5 MP machine-vision camera (2448 × 2048, fx 14,500 px behind a 50 mm lens): the
    50 mm sample is 725 pixels across at 1 m, a tenth of the frame, and its window holds it with the margin."""
    rf = load_rig("sim:gonio4")
    m, cam = rf.model, rf.camera
    assert (cam.width, cam.height) == (2448, 2048) and cam.width * cam.height >= 5e6
    side = cam.fx * m.sample_size / m.camera_distance
    assert side == pytest.approx(725, abs=1) and 0.25 * cam.height < side < 0.5 * cam.height
    g = m.pixel_geometry(m.home_pose(), cam, window=True)
    y0, y1, x0, x1 = g.window
    assert g.hit.sum() == pytest.approx(side**2, rel=0.01)
    ys, xs = np.nonzero(g.hit)  # in the window's own rows and columns
    assert (y0 + ys.min() - 2, y0 + ys.max() + 3, x0 + xs.min() - 2, x0 + xs.max() + 3) == (y0, y1, x0, x1), \
        "the sample's pixels padded by the margin of 2"
