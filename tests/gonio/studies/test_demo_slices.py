"""The demo's slices.png (issue 14, item 4): the truth is drawn pooled over the
same bins as the measured points (never at φd = 90° alone), the slices are
ones the plan covers, and all three channels are shown."""

import numpy as np
import pytest

from gonio.physics.table import BRDFTable
from gonio.studies.demo import plan_theta_d_bins, slice_curves, slices_figure
from tests.helpers import GONIO4_320

SHAPE = (12, 18, 36)  # φd bins 5° wide: centres 77.5° … 102.5° lie within 15° of 90°


def _pooled_by_hand(table, truth, j, c, lo=75.0, hi=105.0):
    """The truth pooled per θh bin over the measured bins of slice j whose φd
    centre is in [lo, hi], written out bin by bin (independent of slice_curves)."""
    nphi = table.shape[2]
    out = {}
    for i in range(table.shape[0]):
        vals = [truth[i, j, k, c] for k in range(nphi)
                if lo <= (k + 0.5) * 180.0 / nphi <= hi and table.count[i, j, k, c] > 0]
        if vals:
            out[i] = sum(vals) / len(vals)
    return out


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(7)
    nh, nd, nphi = SHAPE
    i, _, k = np.meshgrid(np.arange(nh), np.arange(nd), np.arange(nphi), indexing="ij")
    phi = (k + 0.5) * 180.0 / nphi
    # a truth that changes strongly with φd across the window (and per channel): its value at 90° is far from
    # its mean over the window's measured bins
    truth = np.stack([(1.0 + i) * (0.2 + ((phi - 70.0) / 40.0) ** 3) * (1.0 + 0.3 * c) for c in range(3)], axis=-1)
    table = BRDFTable(SHAPE)
    # measured: slices 2, 5, 10 and 15 at a few φd of the window, unevenly (more bins above 90° than below)
    sel = []
    for jj in (2, 5, 10, 15):
        for ii in range(nh):
            for kk in rng.choice(np.arange(16, 21), size=rng.integers(1, 4), replace=False):
                sel.append((ii, jj, int(kk)))
    sel.append((3, 7, 2))  # slice 7: measured only far outside the window (φd 12.5°)
    idx = tuple(np.array(x) for x in zip(*sel))
    for _ in range(2):  # two samples per bin, so every bin has a standard error
        vals = truth[idx] * (1.0 + 0.01 * rng.standard_normal((len(sel), 3)))
        table.add(idx, vals, variances=np.full((len(sel), 3), 1e-4))
    return table, truth


def test_the_plotted_truth_is_the_truth_pooled_like_the_points(case):
    table, truth = case
    curves = slice_curves(table, truth)
    assert {cv["channel"] for cv in curves} == {0, 1, 2}  # all three channels, not green alone
    k90 = int(90.0 / 180.0 * SHAPE[2])  # the φd = 90° bin the old plot drew the truth at
    for cv in curves:
        j, c = cv["j"], cv["channel"]
        by_hand = _pooled_by_hand(table, truth, j, c)
        rows = [int(i) for i in cv["i"]]
        assert rows == sorted(by_hand) and len(cv["theta_h_deg"]) == len(rows)
        np.testing.assert_allclose(cv["truth"], [by_hand[r] for r in rows], rtol=1e-12)
        # and it is not the value at φd = 90° (which reads as a bias of tens of percent here)
        at90 = truth[rows, j, k90, c]
        assert np.max(np.abs(cv["truth"] / at90 - 1)) > 0.1
        # the points are pooled over the same bins: measured and truth agree to the 1 % noise
        assert np.max(np.abs(cv["measured"] / cv["truth"] - 1)) < 0.05
        assert np.all(cv["stderr"] > 0) and np.all(cv["bins"] >= 1)


def test_the_figure_draws_exactly_those_curves_in_three_panels(case):
    table, truth = case
    curves = slice_curves(table, truth)
    fig = slices_figure(curves, "test")
    try:
        axes = fig.get_axes()
        assert [ax.get_title() for ax in axes] == ["R", "G", "B"]
        drawn = {ln.get_gid(): ln for ax in axes for ln in ax.get_lines() if (ln.get_gid() or "").startswith("truth")}
        assert len(drawn) == len(curves)
        for cv in curves:
            ln = drawn[f"truth-{cv['channel']}-{cv['j']}"]
            assert ln in axes[cv["channel"]].get_lines()
            np.testing.assert_array_equal(ln.get_xdata(), cv["theta_h_deg"])
            np.testing.assert_array_equal(ln.get_ydata(), cv["truth"])
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


def test_slices_are_ones_the_plan_covers(case):
    table, truth = case
    # nearest 10°, 30°, 60° among all slices measured in the window: 2 (12.5°), 5 (27.5°), 10 (52.5°)
    assert sorted({cv["j"] for cv in slice_curves(table, truth)}) == [2, 5, 10]
    # the plan covers 5, 7 and 15 only: 7 has nothing in the window, so 5 and 15 (2 and 10 are not the plan's)
    assert sorted({cv["j"] for cv in slice_curves(table, truth, covered_j=[5, 7, 15])}) == [5, 15]
    assert slice_curves(table, truth, covered_j=[7]) == []


def test_the_theta_d_bins_of_a_plan():
    from gonio.acquisition.planner import PlanOptions, make_plan, plan_targets
    from gonio.rigs.rigfile import load_rig

    sphere = make_plan(load_rig("sim:sphere"), PlanOptions("merl-grid", stride=(45, 30, 90)))
    assert list(plan_theta_d_bins(sphere)) == sorted(p["slice"] for p in sphere["poses"])
    g4 = make_plan(load_rig(GONIO4_320), PlanOptions("merl-grid", stride=(30, 30, 60)))
    t = plan_targets(g4)
    reached = sorted({int(t[p["targets"][0], 1] / (np.pi / 2) * 90) for p in g4["poses"]})
    assert list(plan_theta_d_bins(g4)) == reached
