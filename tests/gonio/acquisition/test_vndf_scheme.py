"""The vndf-warped scheme (issue 20): Dupuy and Jakob's sampling as plan targets, following an NDF."""

import json
import math

import numpy as np
import pytest

from gonio.acquisition.planfile import read_plan, write_plan
from gonio.acquisition.planner import (
    VNDF_NODES,
    PlanOptions,
    make_plan,
    plan_targets,
    prior_ndf,
    targets_for,
    vndf_shape,
)
from gonio.physics.brdf import load_material
from gonio.physics.table.rgl import warped_pairs
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320, SPHERE_256


def _ggx_nodes(alpha, n=VNDF_NODES):
    """GGX's D at the scheme's nodes (u = √(2θ/π)), normalised ∫ D cos θ dω = 1 (Walter et al. 2007, eq. 33)."""
    th = np.linspace(0.0, 1.0, n) ** 2 * (math.pi / 2)
    c2 = np.cos(th) ** 2
    return alpha**2 / (math.pi * (c2 * (alpha**2 - 1.0) + 1.0) ** 2)


@pytest.mark.parametrize("alpha", [0.1, 0.3])
def test_at_normal_incidence_the_warped_normals_follow_ggx_s_projected_distribution(alpha):
    """At θi = 0 the VNDF is D cos θm, whose share within θ0 of the normal is tan²θ0 / (α² + tan²θ0) for GGX
    (its CDF in projected area): the warped grid's normals (θh = θm there) hold that share to 1.5/n at θ0 = α
    and 2α. The density without its 2π² u sin θm fails (a warp that takes the columns first is another
    warp of the same density, and passes: right for planning)."""
    n = 24
    wi, wo = warped_pairs(_ggx_nodes(alpha), [0.0], n)
    h = wi + wo
    th = np.arccos(np.clip(h[:, 2] / np.linalg.norm(h, axis=1), -1.0, 1.0))

    def cdf(t):
        return math.tan(t) ** 2 / (alpha**2 + math.tan(t) ** 2)

    # normals beyond 45° send ωo below the horizon at normal incidence: those pairs are left out
    assert len(th) == pytest.approx(n * n * cdf(math.pi / 4), abs=2 * n)
    for t0 in (alpha, 2 * alpha):
        assert np.mean(th < t0) == pytest.approx(cdf(t0) / cdf(math.pi / 4), abs=1.5 / n), t0


@pytest.mark.parametrize("alpha", [0.1, 0.3])
def test_at_normal_incidence_each_row_of_cell_centres_lands_on_its_quantile(alpha):
    """Dupuy and Jakob warp the centres of an n × n grid: at θi = 0 the VNDF is D cos θm, independent of the
    azimuth, so the k-th elevation the grid reaches is the quantile (k + ½)/n of GGX's projected CDF,
    tan²θ / (α² + tan²θ) (Walter et al. 2007), to a twentieth of a cell (the NDF's 64 nodes cost 0.02). A grid
    shifted by half a cell (corners k/n, or (k + 1)/n, for centres) is off by 0.5 — which the share-of-the-lobe
    test above, at 1.5/n, cannot see."""
    n = 24
    wi, wo = warped_pairs(_ggx_nodes(alpha), [0.0], n)
    h = wi + wo
    th = np.unique(np.round(np.arccos(np.clip(h[:, 2] / np.linalg.norm(h, axis=1), -1.0, 1.0)), 9))
    cdf = np.tan(th) ** 2 / (alpha**2 + np.tan(th) ** 2)
    assert th.size == int(n * (1 / (alpha**2 + 1)) + 0.5)  # the rows whose normals stay within 45°
    np.testing.assert_allclose(cdf * n, np.arange(th.size) + 0.5, atol=0.05)


def test_the_incident_elevations_run_evenly_to_85_degrees():
    """The scheme's incidences are n_θi elevations evenly from 0 to 85° (the rigs reach that far; beyond it the
    camera sees the sample edge-on). Each target's pair, rebuilt from (θh, θd, φd) with φh = 0 (θi and θo do
    not depend on φh), has one of its directions on one of them — either, since φd folded into [0, π) may
    swap ωi and ωo (reciprocity) — and each elevation is used, 85° too."""
    from gonio.physics.geometry import from_half_diff

    opt = PlanOptions("vndf-warped", samples=512, ndf=tuple(_ggx_nodes(0.3)))
    t = targets_for(opt)
    nt, _ = vndf_shape(512)
    wi, wo = from_half_diff(t[:, 0], t[:, 1], t[:, 2])
    both = np.degrees(np.arccos(np.clip(np.stack([np.asarray(wi)[:, 2], np.asarray(wo)[:, 2]], 1), -1.0, 1.0)))
    levels = np.linspace(0.0, 85.0, nt)
    off = np.abs(both[:, :, None] - levels)  # (targets, ωi or ωo, level)
    assert nt == 8 and np.all(off.min(axis=(1, 2)) < 1e-6)
    used = {int(k) for k in np.argmin(off.min(axis=1), axis=1)}
    assert used == set(range(nt))


def test_the_prior_s_ndf_is_its_microfacet_distribution():
    """The NDF the scheme takes from the prior's retro-reflection (Dupuy and Jakob's power iteration) is gold's
    GGX D (α 0.2) to 1 % within 30° of the normal, where G(ω, ω) ≈ G1 holds."""
    D = np.asarray(prior_ndf(load_material("gold-ggx")))
    ref = _ggx_nodes(0.2)
    th = np.linspace(0.0, 1.0, VNDF_NODES) ** 2 * 90.0
    near = th <= 30.0
    np.testing.assert_allclose(D[near], ref[near], rtol=0.01)


@pytest.mark.parametrize("rig_path", [GONIO4_320, SPHERE_256])
def test_a_vndf_warped_plan_regenerates_its_targets_and_puts_them_in_the_lobe(tmp_path, rig_path):
    """A plan of the scheme carries its NDF, so its targets come back from the file alone (read_plan,
    plan_targets); for gold's narrow lobe, more of them lie within 15° of the specular direction than merl-grid
    puts there at a like count (0.6 against 0.43)."""
    rig = load_rig(rig_path)
    plan = make_plan(rig, PlanOptions("vndf-warped", samples=512, prior="gold-ggx"))
    assert len(plan["scheme"]["ndf"]) == VNDF_NODES and plan["poses"]
    write_plan(plan, tmp_path / "p.json")
    back, _ = read_plan(tmp_path / "p.json")
    t = plan_targets(back)
    assert len(t) == plan["n_targets"] and np.all(np.isfinite(t))
    assert np.all((t >= 0) & (t <= [math.pi / 2, math.pi / 2, math.pi]))
    grid = plan_targets(make_plan(rig, PlanOptions("merl-grid", stride=(12, 12, 24), prior="gold-ggx")))
    assert np.mean(t[:, 0] < math.radians(15)) > np.mean(grid[:, 0] < math.radians(15)) + 0.1
    json.dumps(back)


def test_a_lambertian_prior_gives_a_broad_ndf_and_finite_targets():
    """A constant retro-reflection has no lobe: the NDF the power iteration gives is broad (at 60° still over a
    fifth of its value at the normal: 0.29), positive everywhere, and the targets spread, all finite."""
    D = np.asarray(prior_ndf(load_material("white-lambert")))
    th = np.linspace(0.0, 1.0, VNDF_NODES) ** 2 * 90.0
    assert np.all(D > 0) and np.interp(60.0, th, D) > D[0] / 5
    t = targets_for(PlanOptions("vndf-warped", samples=200, ndf=tuple(D)))
    assert len(t) > 100 and np.all(np.isfinite(t)) and np.mean(t[:, 0] > math.radians(30)) > 0.2
