"""The noise model and the HDR merge against hand-computed values (issue 15, "tests
that catch what they claim": reduction mutants)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.frame import Frame
from gonio.reduction.hdr import NoiseModel, merge_bracket


@pytest.mark.parametrize("signal, gain, want", [
    # var(DN) = DN/k + (σr/k)², k = electrons_per_dn / gain; here electrons_per_dn 2, σr 3 e-
    (100.0, 1.0, 100.0 / 2.0 + (3.0 / 2.0) ** 2),   # 52.25
    (100.0, 2.0, 100.0 / 1.0 + 3.0 ** 2),           # 109
    (100.0, 4.0, 100.0 / 0.5 + (3.0 / 0.5) ** 2),   # 236
    (-5.0, 1.0, (3.0 / 2.0) ** 2),                  # no negative shot noise: the read-noise floor
    (0.0, 8.0, (3.0 / 0.25) ** 2),                  # 144
])
def test_noise_model_variance(signal, gain, want):
    assert NoiseModel(2.0, 3.0).var_dn(signal, gain) == pytest.approx(want, rel=1e-14)


def _frame(signal, t, black=64, white=4095):
    raw = np.full((2, 2), black + signal, dtype=np.uint16)
    return Frame(raw=raw, exposure_s=t, gain=1.0, cfa_pattern="RGGB", black_level=np.full((2, 2), float(black)),
                 white_level=white, rig_time_s=0.0, wall_time=0.0)


def test_merge_weights_use_the_common_first_estimate():
    noise = NoiseModel(2.0, 3.0)
    k, s2 = 2.0, (3.0 / 2.0) ** 2
    # two exposures of one pixel whose noisy rates differ: 100 DN/s (1 s) and 130 DN/s (2 s)
    frames = [_frame(100, 1.0), _frame(260, 2.0)]
    rate, var, valid = merge_bracket(frames, noise)
    est = 130.0  # the first estimate: the longest unsaturated exposure's rate
    r = np.array([100.0, 130.0])
    t = np.array([1.0, 2.0])
    v = (est * t / k + s2) / t**2  # each rate's variance at the common estimate
    w = 1.0 / v
    assert valid.all()
    np.testing.assert_allclose(rate, (w * r).sum() / w.sum(), rtol=1e-13)
    np.testing.assert_allclose(var, 1.0 / w.sum(), rtol=1e-13)
    # weights from each frame's own value would give a different answer: the test can tell
    w_own = 1.0 / ((r * t / k + s2) / t**2)
    assert abs((w_own * r).sum() / w_own.sum() - (w * r).sum() / w.sum()) > 1e-3


def test_merge_ignores_a_saturated_exposure():
    frames = [_frame(100, 1.0), _frame(4095 - 64, 10.0)]
    rate, _, valid = merge_bracket(frames, NoiseModel(2.0, 3.0))
    assert valid.all()
    np.testing.assert_allclose(rate, 100.0, rtol=1e-13)


def _flat(raw, t=1.0, black=64, white=4095):
    return Frame(raw=np.asarray(raw, dtype=np.uint16), exposure_s=t, gain=1.0, cfa_pattern="RGGB",
                 black_level=np.full((2, 2), float(black)), white_level=white, rig_time_s=0.0, wall_time=0.0)


def test_a_frame_is_left_out_where_a_same_colour_neighbour_reads_near_white():
    """A pixel's own reading below white never leaves its frame out (that would keep only the frames whose
    noise went down); a same-colour neighbour (two pixels away) at or above white − 5σ does. The threshold:
    4095 − 5 √((4095 − 64)/2 + 1.5²) = 3870.4 DN. A rule on the pixel's own value, or on the adjacent
    (other-colour) pixels, or a threshold off by a σ, fails."""
    from gonio.reduction.hdr import usable

    raw = np.full((7, 7), 1000)
    raw[3, 3] = 4094  # near white, not saturated: its own frame stays in
    raw[0, 6] = 3870  # below the threshold: nothing happens
    raw[6, 0] = 3871  # at it: its neighbours (4, 0) and (6, 2) lose the frame
    raw[6, 6] = 4095  # saturated: out itself, and its neighbours
    ok = usable(_flat(raw), NoiseModel(2.0, 3.0))
    out = {(1, 3), (5, 3), (3, 1), (3, 5), (4, 0), (6, 2), (6, 6), (4, 6), (6, 4)}
    want = np.ones((7, 7), dtype=bool)
    for p in out:
        want[p] = False
    np.testing.assert_array_equal(ok, want)


def test_the_merge_is_unbiased_next_to_the_white_level():
    """A flat field whose long exposure is expected within 2σ of white, merged 10 times with shot and read
    noise: the mean rate is the true one within 4 of its standard errors. Dropping the long frame where the
    pixel itself reads white keeps only its downward noise: 0.3 to 0.4 % low, 40 to 80 standard errors."""
    noise = NoiseModel(2.0, 3.0)
    rng = np.random.default_rng(0)
    for above_black in (3800.0, 3839.0, 3880.0):  # full scale is 4095 − 256 = 3839 DN; σ there 44 DN
        rate = above_black / 3.5
        got = []
        for _ in range(10):
            frames = []
            for t in (3.5, 0.2):
                e = rng.poisson(rate * t * 2.0, (100, 100)) + rng.normal(0.0, 3.0, (100, 100))
                frames.append(_flat(np.clip(np.rint(256 + e / 2.0), 0, 4095), t, black=256))
            r, _, valid = merge_bracket(frames, noise)
            assert valid.all()
            got.append(r.ravel() / rate - 1.0)
        got = np.concatenate(got)
        assert abs(got.mean()) < 4 * got.std() / np.sqrt(got.size), (above_black, got.mean())
