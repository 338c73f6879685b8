"""The adaptive round's arithmetic (issue 20; decision 0036): the predicted error is the trade-off study's
metric, a pose's gain is what measuring it changes, the choice takes the most gain per second, and the
stopping rule stops where it says."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from gonio.physics.brdf import load_material
from gonio.physics.table import BRDFTable, above_horizon, bin_measure, fill_nearest
from gonio.studies.adaptive import Candidate, ErrorMap, block_regions, choose
from gonio.studies.adaptiverun import AdaptiveOptions, next_round_reason, stop_reason
from gonio.studies.compare import compare, material_table

pytestmark = pytest.mark.timeout(60)

SHAPE = (16, 16, 32)


def _table(model, src):
    """A table holding the model's values where ``src`` (shape, or shape + (3,) per channel) says."""
    t = BRDFTable(SHAPE)
    src3 = np.broadcast_to(src.reshape(src.shape[:3] + (-1,)), SHAPE + (3,))
    idx = np.nonzero(src3.any(axis=-1))
    t.add(idx, model[idx], weights=src3[idx].astype(float))  # weight 0: that channel's sample left out
    return t


@pytest.mark.parametrize("per_channel", [False, True])
def test_predicted_error_is_the_filled_tables_log_error_against_the_model(per_channel):
    """With the model for the truth and noiseless sources, the prediction is the number gonio tradeoff measures:
    compare() of the table filled by fill_nearest — with sources below the horizon too (fill_nearest fills from
    them), and channels measured apart (a Bayer pixel measures one). Stops a missing cos θi, the wrong weights or
    denominator (the filled comparison counts every bin and channel above the horizon), a bin filled from the
    wrong source or channel, or the sources masked to the horizon."""
    model = material_table(load_material("gold-ggx"), SHAPE)
    rng = np.random.default_rng(1)
    src = rng.random(SHAPE + (3,) if per_channel else SHAPE) < 0.05
    table = _table(model, src)
    filled = table.copy()
    vals, mask = fill_nearest(table)
    filled.mean[mask] = vals[mask]
    filled.count[mask] = 1
    want = compare(filled, model)["log_rms"]
    emap = ErrorMap(model, table.measured, model, np.zeros(SHAPE))
    assert emap.predicted() == pytest.approx(want, rel=1e-12)
    assert want > 0.05  # a real error: gold's lobe between sparse sources


def _ripple_case():
    """A flat model (0.5) with a ripple that vanishes on a grid of every 4th bin, steep in block 0 and milder in
    block 7 (blocks of 8 × 8 × 16); the grid's bins are the sources, all of value 0.5, so which of several
    equidistant sources fills a bin does not matter (and an independent fill may break ties its own way)."""
    i, j, k = np.meshgrid(*(np.arange(n) for n in SHAPE), indexing="ij")
    regions = block_regions(SHAPE, 2)
    ripple = np.sin(0.25 * np.pi * i) * np.sin(0.25 * np.pi * j) * np.sin(0.25 * np.pi * k)
    model = np.full(SHAPE, 0.5)
    model = np.where(regions == 0, 0.5 * np.exp(3.0 * ripple), model)
    model = np.where(regions == 7, 0.5 * np.exp(1.0 * ripple), model)
    src = np.zeros(SHAPE, bool)
    src[::4, ::4, ::4] = True
    src &= above_horizon(SHAPE)
    return np.repeat(model[..., None], 3, axis=-1), src, regions


def test_a_poses_gain_is_what_measuring_it_changes():
    """The gain of a new source, and the map after adding it, against an independent count: every bin strictly
    nearer to it (a k-d tree's distances) than to the grid's sources takes its value. Stops a box too small for
    the bins the new source takes over, the new source's noise left out, a bin switched on a tie, or the old
    sources' values used for the new one."""
    model, src, _ = _ripple_case()
    noise2 = np.full(SHAPE, 1e-4)
    emap = ErrorMap(model, src, model, noise2)
    up = above_horizon(SHAPE)
    w = np.where(up, bin_measure(SHAPE), 0.0)
    cos = emap.cos[..., None]  # the comparison's cos θi (the first test holds it to compare())
    lm = np.log1p(model * cos)
    e_old = np.where(src, 3e-4, np.sum((np.log1p(0.5 * cos) - lm) ** 2, axis=-1))
    assert float(np.sum(emap.share())) == pytest.approx(float(np.sum(w * e_old)), rel=1e-12)
    cells = np.argwhere(np.ones(SHAPE, bool))
    d_old, _ = cKDTree(np.argwhere(src)).query(cells)
    for b in [(2, 3, 5), (9, 10, 21), (13, 2, 30)]:  # in the steep block, the mild one, a flat one
        flat = int(np.ravel_multi_index(b, SHAPE))
        v = model[b] * 1.1  # measured a little off the model: the new source's own value counts
        d_new = np.linalg.norm(cells - np.array(b), axis=1).reshape(SHAPE)
        takes = d_new < d_old.reshape(SHAPE)
        e_new = np.where(takes, np.sum((np.log1p(v * cos) - lm) ** 2, axis=-1), e_old)
        e_new[b] = 3 * 2e-4
        want = float(np.sum(w * (e_old - e_new)))
        fresh = ErrorMap(model, src, model, noise2)
        gain, _ = fresh.gain(np.array([flat]), v[None], np.array([2e-4]))
        assert gain == pytest.approx(want, rel=1e-9, abs=1e-16)
        fresh.add(np.array([flat]), v[None], np.array([2e-4]))
        assert float(np.sum(fresh.share())) == pytest.approx(float(np.sum(w * e_new)), rel=1e-9)


def _blob_case():
    """A flat model (0.5) with a tall smooth bump in block 7 (A) and a low one in block 3 (B), sources every 4th
    bin. The bumps are wider than the sources' spacing: a bump narrower than that is made worse by a pose at its
    peak (every bin within the spacing would be filled from the peak), which the gain counts."""
    i, j, k = np.meshgrid(*(np.arange(n) for n in SHAPE), indexing="ij")

    def bump(c, amp):
        return amp * np.exp(-((i - c[0]) ** 2 + (j - c[1]) ** 2 + (k - c[2]) ** 2) / (2 * 2.0**2))

    model = 0.5 * (1.0 + bump((12, 12, 26), 8.0) + bump((3, 12, 26), 3.0))
    src = np.zeros(SHAPE, bool)
    src[::4, ::4, ::4] = True
    src &= above_horizon(SHAPE)
    return np.repeat(model[..., None], 3, axis=-1), src, block_regions(SHAPE, 2)


def test_the_choice_takes_the_region_of_most_predicted_error_per_second():
    """On a constructed case the first pose goes to the region of the largest error (A) when poses cost alike,
    and to the milder region B when a pose in A costs 10 times more (A holds under 10 times B's error) — B's error per second is the larger.
    Stops a choice by gain alone, by cost alone, or by the region's bin count."""
    model, src, regions = _blob_case()
    emap = ErrorMap(model, src, model, np.zeros(SHAPE))
    mass = np.bincount(regions.reshape(-1), weights=emap.share().reshape(-1))
    assert np.argmax(mass) == 7 and np.argsort(mass)[-2] == 3 and mass[7] < 10 * mass[3]  # the case it says

    def maker(costs):
        def make(flat, region):
            return Candidate((0.0, 0.0, 0.0), {}, np.array([flat]), costs.get(region, 1.0))
        return make

    allowed = above_horizon(SHAPE)
    chosen, after = choose(ErrorMap(model, src, model, np.zeros(SHAPE)), regions, allowed, maker({}), 1.0)
    assert len(chosen) == 1 and chosen[0].region == 7
    assert after < emap.predicted()
    chosen, _ = choose(ErrorMap(model, src, model, np.zeros(SHAPE)), regions, allowed, maker({7: 10.0}), 1.0)
    assert len(chosen) == 1 and chosen[0].region == 3
    # with time for many, the regions of error get their poses before the four without any (masses ~1e-14)
    chosen, after = choose(ErrorMap(model, src, model, np.zeros(SHAPE)), regions, allowed, maker({}), 40.0)
    seq = [c.region for c in chosen]
    assert mass[[0, 2, 4, 6]].max() < 1e-12
    last_bump = max(n for n, r in enumerate(seq) if r in (7, 3))
    first_flat = min((n for n, r in enumerate(seq) if r in (0, 2, 4, 6)), default=len(seq))
    assert last_bump < first_flat
    assert math.isfinite(after) and after < 0.85 * emap.predicted()


def test_the_choice_stops_at_the_target_and_the_budget():
    """The round ends when the prediction reaches the target (no pose beyond it) or the next pose does not fit
    the budget. Stops a loop that overshoots either."""
    model, src, regions = _blob_case()

    def make(flat, region):
        return Candidate((0.0, 0.0, 0.0), {}, np.array([flat]), 2.0)

    allowed = above_horizon(SHAPE)
    chosen, after = choose(ErrorMap(model, src, model, np.zeros(SHAPE)), regions, allowed, make, 7.0)
    assert len(chosen) == 3  # 3 × 2 s fit in 7 s, a fourth does not
    p0 = ErrorMap(model, src, model, np.zeros(SHAPE)).predicted()
    target = 0.3 * p0
    trail = []
    chosen, after = choose(ErrorMap(model, src, model, np.zeros(SHAPE)), regions, allowed, make, 1e9, target,
                           log=lambda c, p: trail.append(p))
    assert after <= target < trail[-2]  # the last pose crossed the target, the one before had not


def test_the_stopping_rule():
    """Target, budget and diminishing return, in that order; the pilot's round is never judged by its gain, a
    round predicted to reach the target goes ahead however little it buys, and gains are judged on the error in
    the bins the rig reaches."""
    opt = AdaptiveOptions(0.03, budget_s=600.0, min_gain=0.05)
    assert stop_reason(opt, 100.0, [0.2]) is None
    assert "target" in stop_reason(opt, 100.0, [0.2, 0.03])
    assert "budget" in stop_reason(opt, 600.0, [0.2, 0.1])
    assert stop_reason(opt, 100.0, [0.2, 0.199]) is None  # round 1 after the pilot: no judgement of gain yet
    assert "less than the 5 %" in stop_reason(opt, 200.0, [0.2, 0.1, 0.097])
    assert stop_reason(opt, 200.0, [0.2, 0.1, 0.094]) is None
    # judged by the error a round can buy: where most of it lies beyond the rig's reach, the whole hardly moves
    assert "less than the 5 %" in stop_reason(opt, 200.0, [0.2, 0.1, 0.098])
    assert stop_reason(opt, 200.0, [0.2, 0.1, 0.098], reachable=[0.2, 0.05, 0.03]) is None
    assert next_round_reason(opt, 0.1, 0.098, 10, 60.0, 0.03, 0.02) is None
    assert "predicted to lower" in next_round_reason(opt, 0.1, 0.097, 10)
    assert next_round_reason(opt, 0.031, 0.0299, 3) is None  # reaches the target
    assert "no reachable pose" in next_round_reason(opt, 0.1, 0.1, 0)
    with pytest.raises(Exception, match="--target-error"):
        AdaptiveOptions(-1.0)
    with pytest.raises(Exception, match="--budget"):
        AdaptiveOptions(0.03, budget_s=0.0)
    with pytest.raises(Exception, match="--model"):
        AdaptiveOptions(0.03, model="phong")


def test_the_log_noise_of_a_measured_bin_is_its_standard_error_through_the_metric():
    """A table measured 40 times per bin with noise of 5 % (each sample's variance recorded): its standard
    errors, through log_noise2, give the variance of the metric's ln(1 + f cos θi). The reference is a seeded
    Monte Carlo of that very quantity — 20,000 draws of each bin's mean, N(f, SE²), pushed through
    ln(1 + max(f, 0) cos θi) — which agrees to 5 % (its own spread 1 %). Dropping the cos θi of the derivative
    c / (1 + f c) is off by 1/cos² θi: more than 1.5× wherever cos θi < 0.8, and many bins are."""
    from gonio.studies.adaptive import cos_i, log_noise2

    shape = (4, 4, 8)
    m = load_material("plastic-beckmann")
    truth = BRDFTable.from_material(m, shape)
    idx = np.nonzero(above_horizon(shape))
    f = truth.mean[idx]
    sd = 0.05 * f + 1e-3
    rng = np.random.default_rng(20)
    t = BRDFTable(shape)
    k = 40
    rep = tuple(np.repeat(a, k) for a in idx)
    t.add(rep, np.repeat(f, k, axis=0) + rng.normal(0.0, 1.0, (f.shape[0] * k, 3)) * np.repeat(sd, k, axis=0),
          variances=np.repeat(sd, k, axis=0) ** 2)
    mean, se = t.mean[idx], t.std_error()[idx]
    np.testing.assert_allclose(se, sd / math.sqrt(k), rtol=1e-9)  # a real standard error: the propagated one
    c = cos_i(shape)[idx]
    got = log_noise2(mean, se, c)
    draws = mean[None] + rng.normal(0.0, 1.0, (20000,) + mean.shape) * se[None]
    mc = np.var(np.log1p(np.maximum(draws, 0.0) * c[None, :, None]), axis=0)
    assert c.min() > 0 and np.count_nonzero(c < 0.8) >= 10
    np.testing.assert_allclose(got, mc, rtol=0.05)
