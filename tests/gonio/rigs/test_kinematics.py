"""Rig kinematics: FK(IK(x)) = x, the choice among solutions, unreachable
targets, the home poses, and per-pixel geometry against direct computation."""

import math

import numpy as np
import pytest

from gonio.physics.geometry import to_half_diff
from gonio.rigs.kinematics import Unreachable, trapezoid_time
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320


@pytest.fixture(scope="module")
def g4():
    return load_rig(GONIO4_320)


@pytest.fixture(scope="module")
def sphere():
    return load_rig("sim:sphere")


def _angle_err(a, b):
    return abs(math.remainder(a - b, 2 * math.pi))


def test_fk_of_ik_is_the_target_anisotropic(g4):
    m = g4.model
    rng = np.random.default_rng(1)
    n = 0
    while n < 400:
        th, td = rng.uniform(0, 1.3), rng.uniform(0.08, 1.4)
        pd, ph = rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi)
        try:
            pose = m.inverse(th, td, pd, ph)
        except Unreachable:
            continue
        n += 1
        m.check_pose(pose)
        th2, td2, pd2, ph2 = m.forward(pose)
        assert abs(th2 - th) < 1e-9 and abs(td2 - td) < 1e-9
        assert _angle_err(pd2, pd) < 1e-9 and _angle_err(ph2, ph) < 1e-9


def test_isotropic_targets_leave_spin_where_it_is(g4):
    m = g4.model
    current = {**m.home_pose(), "spin": 37.0}
    pose = m.inverse(0.3, 0.5, 1.0, None, current=current)
    assert pose["spin"] == 37.0
    th, td, pd, _ = m.forward(pose)
    assert abs(th - 0.3) < 1e-9 and abs(td - 0.5) < 1e-9 and _angle_err(pd, 1.0) < 1e-9


def test_the_nearest_solution_is_chosen(g4):
    m = g4.model
    # with the light on the left, a target that either side reaches keeps it on the left
    left = {**m.home_pose(), "light": -40.0}
    right = {**m.home_pose(), "light": 40.0}
    assert m.inverse(0.2, 0.35, 0.5, None, current=left)["light"] < 0
    assert m.inverse(0.2, 0.35, 0.5, None, current=right)["light"] > 0
    # the light arm angle is the light–camera separation, 2 θd
    assert abs(m.inverse(0.2, 0.35, 0.5, None, current=right)["light"]) == pytest.approx(math.degrees(0.7))


@pytest.mark.parametrize(
    "target, words",
    [
        ((0.2, math.radians(3.0), 0.0), "minimum 8 deg"),  # near retro-reflection: the arm blocks the camera
        ((1.2, 1.0, 0.0), "below the sample's horizon"),
        ((0.1, math.radians(89.0), math.pi / 2), "no pose reaches"),  # separation 178° > the arm's 170° limit
    ],
)
def test_unreachable_targets_say_why(g4, target, words):
    with pytest.raises(Unreachable, match=words):
        g4.model.inverse(*target)


def test_home_poses_are_measuring_poses(g4, sphere):
    th, td, pd, ph = g4.model.forward(g4.model.home_pose())
    assert 0 < td < math.pi / 2 and th < math.pi / 2
    for rig in (g4, sphere):
        g = rig.model.pixel_geometry(rig.model.home_pose(), rig.camera)
        lit = g.hit & (g.wi[..., 2] > 0) & (g.wo[..., 2] > 0)
        assert lit.sum() > 1000  # the sample is in view and lit
    # how many pixels, from the projected outline of the sample (a count `> 1000` passed a sample a quarter or
    # twice its size in the image: a radius or distance read wrongly, a focal length in the wrong units)
    m, cam = g4.model, g4.camera
    g = m.pixel_geometry(m.home_pose(), cam)
    assert m.home_pose()["yaw"] == m.home_pose()["tilt"] == 0  # the square faces the camera
    side_px = cam.fx * m.sample_size / m.camera_distance
    assert g.hit.sum() == pytest.approx(side_px**2, rel=0.01)
    assert np.array_equal(g.hit & (g.wi[..., 2] > 0) & (g.wo[..., 2] > 0), g.hit)  # a flat sample: all lit
    m, cam = sphere.model, sphere.camera
    g = m.pixel_geometry(m.home_pose(), cam)
    R, d = m.radius, m.camera_distance
    r_px = cam.fx * R / math.sqrt(d * d - R * R)  # the tangent cone's radius on the image
    disc = math.pi * r_px**2
    assert g.hit.sum() == pytest.approx(disc, rel=0.005)
    # lit and seen: half the disc plus half the terminator's ellipse, (1 + cos α)/2 of it for the light–camera
    # separation α (= the light arm's angle), to the few per cent of the light and camera being near
    lit = g.hit & (g.wi[..., 2] > 0) & (g.wo[..., 2] > 0)
    alpha = math.radians(m.home_pose()["light"])
    assert lit.sum() == pytest.approx(disc * (1 + math.cos(alpha)) / 2, rel=0.02)


def test_gonio4_pixel_geometry_matches_direct_computation(g4):
    m, cam = g4.model, g4.camera
    pose = {"yaw": 20.0, "tilt": -10.0, "spin": 45.0, "light": 70.0}
    g = m.pixel_geometry(pose, cam)
    R = m.sample_rotation(pose)
    n = R[:, 2]
    for v, u in [(120, 160), (100, 140), (130, 175)]:
        # the ray through pixel (u, v) of a pinhole on +x looking at the origin
        d = np.array([-1.0, (u - cam.cx) / cam.fx, -(v - cam.cy) / cam.fy])
        d /= np.linalg.norm(d)
        o = np.array([m.camera_distance, 0, 0])
        t = -(o @ n) / (d @ n)
        p = o + t * d
        assert g.hit[v, u]
        np.testing.assert_allclose(g.point[v, u], p, atol=1e-12)
        light = m.light_distance * np.array([math.cos(math.radians(70)), math.sin(math.radians(70)), 0])
        np.testing.assert_allclose(g.wi[v, u], R.T @ ((light - p) / np.linalg.norm(light - p)), atol=1e-12)
        np.testing.assert_allclose(g.wo[v, u], R.T @ (-d), atol=1e-12)
        assert g.light_distance[v, u] == pytest.approx(np.linalg.norm(light - p), rel=1e-12)
    # the sample's image has the sample's area: Σ footprint = side²
    assert g.footprint[g.hit].sum() == pytest.approx(m.sample_size**2, rel=0.02)
    assert not g.hit[0, 0]


def test_sphere_geometry_and_specular_point(sphere):
    m, cam = sphere.model, sphere.camera
    g = m.pixel_geometry(m.home_pose(), cam)
    nrm = g.point[g.hit] / m.radius
    np.testing.assert_allclose(np.linalg.norm(g.point[g.hit], axis=-1), m.radius, rtol=1e-12)
    np.testing.assert_allclose(g.wo[g.hit][:, 2], np.einsum("ij,ij->i", nrm, -(g.point[g.hit] - cam.position)
                               / np.linalg.norm(g.point[g.hit] - cam.position, axis=-1, keepdims=True)), atol=1e-12)
    # the pixel nearest the mirror point sees θh ≈ 0 there
    sp = m.specular_point(m.home_pose())
    th, _, _, _ = to_half_diff(g.wi, g.wo)
    v, u = np.unravel_index(np.argmin(np.where(g.hit, th, np.inf)), th.shape)
    assert np.linalg.norm(g.point[v, u] - sp) < 2 * m.camera_distance / cam.fx
    assert th[v, u] < 0.01
    # the hit pixels' solid angles add up to the sphere's: 2π (1 - cos β), sin β = r / D
    beta = math.asin(m.radius / m.camera_distance)
    assert g.solid_angle[g.hit].sum() == pytest.approx(2 * math.pi * (1 - math.cos(beta)), rel=0.01)


def test_trapezoid_time():
    assert trapezoid_time(0.0, 10, 10) == 0.0
    assert trapezoid_time(10.0, 5.0, 10.0) == pytest.approx(2.5)  # 0.5 up, 1.5 cruise, 0.5 down
    assert trapezoid_time(1.0, 5.0, 10.0) == pytest.approx(2 * math.sqrt(0.1))  # triangular
    assert trapezoid_time(-10.0, 5.0, 10.0) == trapezoid_time(10.0, 5.0, 10.0)
