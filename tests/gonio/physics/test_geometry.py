"""Frame helpers and the Rusinkiewicz half/difference transform."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gonio.physics import geometry as g
from tests.helpers import hemisphere, sph, unit

HALF_PI = 0.5 * np.pi


def test_frame_helpers_known_values():
    w = np.array([0.36, 0.48, 0.8])  # sinθ = 0.6, cosφ = 0.6, sinφ = 0.8
    assert g.cos_theta(w) == pytest.approx(0.8)
    assert g.sin2_theta(w) == pytest.approx(0.36)
    assert g.sin_theta(w) == pytest.approx(0.6)
    assert g.tan2_theta(w) == pytest.approx(0.36 / 0.64)
    assert g.cos_phi(w) == pytest.approx(0.6)
    assert g.sin_phi(w) == pytest.approx(0.8)


def test_frame_helpers_at_pole_and_horizon_are_finite_limits():
    assert g.cos_phi([0.0, 0.0, 1.0]) == 1.0 and g.sin_phi([0.0, 0.0, 1.0]) == 0.0
    t = g.tan2_theta([1.0, 0.0, 0.0])
    assert np.isfinite(t) and t > 1e300
    t32 = g.tan2_theta(np.array([1.0, 0.0, 0.0], dtype=np.float32))
    assert t32.dtype == np.float32 and np.isfinite(t32) and t32 > 1e37
    # a vector a rounding step longer than 1: no NaN from 1 - z² < 0
    long = np.array([0.0, 0.0, 1.0 + 4e-16])
    assert g.sin2_theta(long) == 0.0 and g.sin_theta(long) == 0.0


def test_spherical_round_trip(rng):
    theta = rng.uniform(0, np.pi, 1000)
    phi = rng.uniform(-np.pi, np.pi, 1000)
    t2, p2 = g.vector_to_spherical(g.spherical_to_vector(theta, phi))
    np.testing.assert_allclose(t2, theta, atol=1e-14)
    np.testing.assert_allclose(np.angle(np.exp(1j * (p2 - phi))), 0, atol=1e-13)


def test_half_diff_broadcasts_over_leading_axes(rng):
    wi = hemisphere(24, 1).reshape(2, 3, 4, 3)
    wo = hemisphere(4, 2)  # broadcasts against the last leading axis
    out = g.to_half_diff(wi, wo)
    assert all(a.shape == (2, 3, 4) for a in out)
    wi2, wo2 = g.from_half_diff(out[0], out[2], out[3], out[1])
    assert wi2.shape == (2, 3, 4, 3)
    np.testing.assert_allclose(wi2, wi, atol=1e-12)
    np.testing.assert_allclose(wo2, np.broadcast_to(wo, wi.shape), atol=1e-12)


def _angles_close(a, b, tol=1e-12):
    return np.max(np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))) <= tol


def test_vectors_round_trip_to_1e12_on_random_pairs():
    wi, wo = hemisphere(20000, 3), hemisphere(20000, 4)
    th, ph, td, pd = g.to_half_diff(wi, wo)
    wi2, wo2 = g.from_half_diff(th, td, pd, ph)
    assert np.max(np.abs(wi2 - wi)) < 1e-12
    assert np.max(np.abs(wo2 - wo)) < 1e-12


@pytest.mark.parametrize(
    "th, td, pd, ph",
    [
        (0.0, 0.3, 1.0, 0.0),  # θh = 0: the mirror configuration
        (0.4, 0.0, 0.0, 0.7),  # θd = 0: wi = wo = h
        (0.4, HALF_PI, 0.5, -2.0),  # θd = 90°: wi ⟂ h
        (1e-9, 0.2, 2.0, 1.0),  # θh a hair off the pole
        (0.3, 1e-9, 1.0, 0.2),  # θd a hair off the pole
        (HALF_PI - 1e-9, 0.01, HALF_PI, 0.0),  # half vector at grazing
        (0.7, 0.86, 0.0, 3.0),  # wo at grazing (θh + θd ≈ 90°, φd = 0)
    ],
)
def test_angles_round_trip_including_degenerate_cases(th, td, pd, ph):
    wi, wo = g.from_half_diff(th, td, pd, ph)
    assert abs(np.linalg.norm(wi) - 1) < 1e-15 and abs(np.linalg.norm(wo) - 1) < 1e-15
    th2, ph2, td2, pd2 = g.to_half_diff(wi, wo)
    assert abs(td2 - td) < 1e-12
    if td == HALF_PI:
        # wo = -wi: the pair does not determine h (wi + wo = 2 cos θd h is
        # rounding noise), so only θd and the vectors can round-trip.
        np.testing.assert_allclose(wo, -wi, atol=1e-15)
        wi3, wo3 = g.from_half_diff(th2, td2, pd2, ph2)
        assert np.max(np.abs(wi3 - wi)) < 1e-12 and np.max(np.abs(wo3 - wo)) < 1e-12
        return
    assert abs(th2 - th) < 1e-12
    # φh and φd are well-conditioned only away from the poles (error eps/θ).
    if np.sin(th) > 1e-3:
        assert _angles_close(ph2, ph)
    if np.sin(th) > 1e-3 and np.sin(td) > 1e-3:
        assert _angles_close(pd2, pd)
    wi3, wo3 = g.from_half_diff(th2, td2, pd2, ph2)
    assert np.max(np.abs(wi3 - wi)) < 1e-12 and np.max(np.abs(wo3 - wo)) < 1e-12


@settings(max_examples=300, deadline=None)
@given(
    th=st.floats(0.0, HALF_PI),
    td=st.floats(0.0, HALF_PI),
    pd=st.floats(-np.pi, np.pi),
    ph=st.floats(-np.pi, np.pi),
)
def test_angles_round_trip_property(th, td, pd, ph):
    wi, wo = g.from_half_diff(th, td, pd, ph)
    th2, ph2, td2, pd2 = g.to_half_diff(wi, wo)
    assert abs(td2 - td) < 1e-12
    # h comes from wi + wo = 2 cos θd h: near θd = 90° its angles carry an
    # error of eps / cos θd, intrinsic to the pair of rounded vectors.
    if np.cos(td) > 1e-3:
        assert abs(th2 - th) < 1e-12
    if np.sin(th) > 1e-3 and np.cos(td) > 1e-3:
        assert _angles_close(ph2, ph, 1e-12)
        if np.sin(td) > 1e-3:
            assert _angles_close(pd2, pd, 1e-12)
    wi3, wo3 = g.from_half_diff(th2, td2, pd2, ph2)
    assert np.max(np.abs(wi3 - wi)) < 1e-12 and np.max(np.abs(wo3 - wo)) < 1e-12


def test_known_half_diff_values():
    # wi at 30° and wo at 30° on opposite sides: the mirror pair about n.
    wi, wo = sph(np.radians(30), 0.0), sph(np.radians(30), np.pi)
    th, ph, td, pd = g.to_half_diff(wi, wo)
    assert th == pytest.approx(0, abs=1e-15) and td == pytest.approx(np.radians(30))
    assert pd == pytest.approx(0, abs=1e-15)
    # wi = wo: θd = 0 and h = wi.
    th, ph, td, pd = g.to_half_diff(sph(0.5, 0.25), sph(0.5, 0.25))
    assert th == pytest.approx(0.5) and ph == pytest.approx(0.25) and td == pytest.approx(0, abs=1e-15)


def test_half_vector_of_opposite_directions_is_the_grazing_limit():
    # wi and wo opposite on the horizon: the limit of the symmetric approach is h = n.
    h = g.half_vector([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0])
    np.testing.assert_allclose(h, [0, 0, 1])
    th, ph, td, pd = g.to_half_diff([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0])
    assert th == 0.0 and td == pytest.approx(HALF_PI)
    # wi = -wo off the horizon: some unit h perpendicular to wi, no NaN.
    wi = unit([0.3, -0.2, 0.9])
    h = g.half_vector(wi, -wi)
    assert abs(np.linalg.norm(h) - 1) < 1e-14 and abs(h @ wi) < 1e-14
    h = g.half_vector([0.0, 0.0, 1.0], [0.0, 0.0, -1.0])
    np.testing.assert_allclose(h, [1, 0, 0])


def test_float32_in_float32_out_and_finite():
    wi = np.array([[0, 0, 1], [1, 0, 0], [0.6, 0, 0.8]], dtype=np.float32)
    out = g.to_half_diff(wi, -wi)
    assert all(a.dtype == np.float32 and np.all(np.isfinite(a)) for a in out)
    wi2, wo2 = g.from_half_diff(*(np.float32(x) for x in (0.2, 0.3, 0.4, 0.5)))
    assert wi2.dtype == np.float32


def test_rejects_wrong_vector_shape():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        g.to_half_diff(np.zeros((4, 2)), np.zeros((4, 2)))
