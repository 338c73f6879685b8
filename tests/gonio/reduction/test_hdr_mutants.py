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
