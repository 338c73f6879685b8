"""Anisotropic plans (issue 31): targets in (θh, θd, φd, φh), the spin setting φh, the bins' targets inside their
bins, the plan file recording its table, and the rigs and options that cannot make one refused in one line."""

import math

import numpy as np
import pytest

from gonio.acquisition.planfile import read_plan, summary, write_plan
from gonio.acquisition.planner import PlanOptions, make_plan, plan_table_shape, plan_targets, targets_for
from gonio.base.errors import InputError
from gonio.cli.main import main
from gonio.physics.geometry import from_half_diff
from gonio.physics.table.anisobins import above_horizon4, bin_index4
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320, SPHERE_256

SHAPE = (4, 6, 4, 4)


@pytest.fixture(scope="module")
def plan():
    return make_plan(load_rig(GONIO4_320), PlanOptions("merl-grid", stride=(1, 1, 2, 2), anisotropic=True,
                                                       table=SHAPE))


def test_every_pose_reaches_its_target_phi_h_included(plan):
    """Fails where the spin is left free (φh whatever the isotropic pose gives) or turned the wrong way (φh − δ for
    φh + δ)."""
    rig = load_rig(GONIO4_320)
    targets = plan_targets(plan)
    assert targets.shape[1] == 4 and len(plan["poses"]) > 20
    for p in plan["poses"]:
        (n,) = p["targets"]
        th, td, pd, ph = rig.model.forward({**rig.model.home_pose(), **p["axes"]})
        assert abs(th - targets[n, 0]) < 1e-9 and abs(td - targets[n, 1]) < 1e-9
        assert abs(math.remainder(pd - targets[n, 2], 2 * math.pi)) < 1e-9
        assert abs(math.remainder(ph - targets[n, 3], 2 * math.pi)) < 1e-9


def test_targets_of_one_row_differ_by_the_spin_alone():
    """The frames of one (θh, θd, φd) must see the same directions turned in φh (decision 0042): fails where each
    4D target takes its own nearest pose (the light on the other side of the camera for 134 of these 3,584)."""
    from gonio.acquisition.planner import _poses_gonio4

    targets = targets_for(PlanOptions("merl-grid", stride=(1, 1, 1, 1), anisotropic=True, table=(8, 8, 8, 8)))
    poses, _ = _poses_gonio4(load_rig(GONIO4_320).model, targets)
    rows: dict = {}
    for p in poses:
        rows.setdefault(tuple(np.round(targets[p["targets"][0], :3], 12)), []).append(p["axes"])
    assert sum(len(v) == 8 for v in rows.values()) > 300
    for row in rows.values():
        for axis in ("yaw", "tilt", "light"):
            assert max(abs(q[axis] - row[0][axis]) for q in row) < 1e-9
        assert len({round(q["spin"], 6) for q in row}) == len(row)


def test_merl_grid_targets_lie_in_their_bins_and_above_the_horizon():
    """Each picked bin of the table gets one target inside it: its centre, or where the horizon cuts the bin and its
    centre is below, a point inside it above the horizon. Fails with the targets of another stride's bins, or with a
    cut bin's target left at its centre (below the horizon: an empty bin)."""
    shape = (6, 4, 6, 4)
    t = targets_for(PlanOptions("merl-grid", stride=(1, 2, 1, 1), anisotropic=True, table=shape))
    assert len(t) == 6 * 2 * 6 * 4
    i, l, j, k = bin_index4(t[:, 0], t[:, 3], t[:, 1], t[:, 2], shape)
    assert len(set(zip(i, l, j, k))) == len(t) and set(l) == {1, 3}  # a stride of 2 from half a stride
    wi, wo = (np.asarray(x) for x in from_half_diff(t[:, 0], t[:, 1], t[:, 2], t[:, 3]))
    up = above_horizon4(shape)[i, l, j, k]
    above = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    assert np.all(above[up])  # every bin a pair above can reach has a target above
    assert np.sum(up) > np.sum(above & (np.abs(t[:, 1] % (np.pi / 12) - np.pi / 24) < 1e-12))  # some were moved


def test_plan_file_records_its_table_and_regenerates_its_targets(plan, tmp_path):
    write_plan(plan, tmp_path / "p.json")
    back, _ = read_plan(tmp_path / "p.json")
    assert plan_table_shape(back) == SHAPE and back["scheme"]["anisotropic"] is True
    np.testing.assert_array_equal(plan_targets(back), targets_for(PlanOptions(
        "merl-grid", stride=(1, 1, 2, 2), anisotropic=True, table=SHAPE)))
    assert any("anisotropic" in line and "4 × 6 × 4 × 4" in line for line in summary(back))
    back["scheme"]["table"] = [4, 6, 0, 4]
    with pytest.raises(InputError, match="table"):
        write_plan(back, tmp_path / "bad.json")
        read_plan(tmp_path / "bad.json")


def test_uniform_targets_cover_phi_h_over_the_whole_circle():
    t = targets_for(PlanOptions("uniform", samples=400, anisotropic=True))
    assert t.shape == (400, 4) and t[:, 3].min() < 0.1 and t[:, 3].max() > 2 * np.pi - 0.1


def test_the_sphere_and_what_the_plans_cannot_do_are_refused_in_one_line(capsys):
    with pytest.raises(InputError, match="cannot turn its sample"):
        make_plan(load_rig(SPHERE_256), PlanOptions("merl-grid", stride=(1, 1, 1, 1), anisotropic=True,
                                                    table=(2, 2, 2, 2)))
    with pytest.raises(InputError, match="stop-and-go"):
        PlanOptions("merl-grid", stride=(1, 1, 1, 1), anisotropic=True, fly=True)
    with pytest.raises(InputError, match="four strides"):
        PlanOptions("merl-grid", stride=(8, 8, 16), anisotropic=True)
    with pytest.raises(InputError, match="anisotropic"):
        PlanOptions("merl-grid", table=(4, 4, 4, 4))
    with pytest.raises(InputError, match="no anisotropic form"):
        targets_for(PlanOptions("vndf-warped", anisotropic=True, ndf=(1.0,) * 64, stride=(1, 1, 1, 1)))
    assert main(["plan", "--rig", SPHERE_256, "--anisotropic", "-o", "x.json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sim:gonio4" in err[0]
    assert main(["plan", "--rig", GONIO4_320, "--resolution", "4,4,4,4", "-o", "x.json"]) == 2
    assert "add --anisotropic" in capsys.readouterr().err
