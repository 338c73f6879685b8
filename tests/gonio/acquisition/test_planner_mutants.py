"""Planner values checked against independent formulas (issue 15, "tests that catch
what they claim"): the SNR signal level with read noise, brackets that are the fewest
with each exposure the longest of its interval, merl-grid targets at bin centres."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from gonio.acquisition.planner import PlanOptions, _dn_for_snr, bracket_for, targets_for
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320


@pytest.mark.parametrize("snr, k, read_e", [(20.0, 2.0, 3.0), (5.0, 1.0, 10.0), (50.0, 0.5, 25.0), (3.0, 4.0, 0.0)])
def test_dn_for_snr_reaches_the_snr_with_read_noise(snr, k, read_e):
    dn = _dn_for_snr(snr, k, read_e)
    e = dn * k  # electrons
    # shot noise √e and read noise σ add in quadrature: SNR = e / √(e + σ²)
    assert e / math.sqrt(e + read_e**2) == pytest.approx(snr, rel=1e-12)


def _uniform_rate_radiance(rig, rates):
    """Radiance (n, 3) whose every channel gives ``rates`` DN/s at gain 1."""
    S = np.asarray(rig.radiometry.sensitivity)
    return np.asarray(rates, dtype=np.float64)[:, None] / S[None, :]


def _levels(rig, opt):
    """Independent: full scale less headroom, and the DN at which e/√(e + σ²) = SNR."""
    full = (rig.white_level - rig.black_level) * (1.0 - opt.headroom)
    k = rig.radiometry.electrons_per_dn / opt.gain
    s2, sig2 = opt.snr**2, rig.radiometry.read_noise_e**2
    e = 0.5 * (s2 + math.sqrt(s2 * s2 + 4.0 * s2 * sig2))  # the root of e² = s²(e + σ²)
    return full, e / k


def test_one_pixel_gets_one_exposure_that_puts_it_at_full_scale():
    rig = load_rig(GONIO4_320)
    opt = PlanOptions()
    full, _ = _levels(rig, opt)
    r = 2.0e5  # DN/s: full scale at ~15 ms, inside the camera's range
    bracket, unserved = bracket_for(rig, _uniform_rate_radiance(rig, [r]), opt)
    assert unserved == 0
    assert bracket == [pytest.approx(full / r, rel=1e-12)]  # the longest exposure that does not saturate it


def test_brackets_are_the_fewest_and_each_exposure_the_longest_it_may_be():
    rig = load_rig(GONIO4_320)
    opt = PlanOptions()
    full, lo = _levels(rig, opt)
    q = full / lo  # one exposure serves rates within a factor q
    ratio = 0.7 * (1.0 / opt.dynamic_range)  # rates spanning 700×: within the planned dynamic range
    rmax = 2.0e5
    rates = rmax * np.geomspace(1.0, 1.0 / ratio, 4001)
    bracket, unserved = bracket_for(rig, _uniform_rate_radiance(rig, rates), opt)
    assert unserved == 0
    # the fewest: greedy stabbing from the brightest with each exposure the longest
    n_min = math.ceil(math.log(ratio) / math.log(q))
    assert abs(math.log(ratio) / math.log(q) - round(math.log(ratio) / math.log(q))) > 0.05  # not a boundary case
    assert len(bracket) == n_min
    # the first (longest-first order: last) exposure puts the brightest pixel exactly at full scale
    assert min(bracket) == pytest.approx(full / rmax, rel=1e-12)
    # the next ones: each at full scale of the brightest pixel the previous ones left unserved
    t = sorted(bracket)
    for a, b in itertools.pairwise(t):
        left = rates[rates * a < lo * (1 - 1e-12)]
        assert b == pytest.approx(full / left.max(), rel=1e-12)
    # every pixel is served: some exposure gives it at least the SNR's level and does not saturate it
    sig = np.asarray(t)[None, :] * rates[:, None]
    assert np.all(((sig >= lo * (1 - 1e-9)) & (sig <= full * (1 + 1e-9))).any(axis=1))


def test_merl_grid_targets_are_bin_centres():
    stride = (8, 8, 16)
    got = np.degrees(targets_for(PlanOptions("merl-grid", stride=stride)))
    want = []
    for i in range(stride[0] // 2, 90, stride[0]):
        for j in range(stride[1] // 2, 90, stride[1]):
            for k in range(stride[2] // 2, 180, stride[2]):
                # MERL: θh index = √(θh / 90°)·90, so the centre of bin i is ((i + ½)/90)²·90°;
                # θd and φd bins are 1° wide: centres (j + ½)° and (k + ½)°
                want.append((((i + 0.5) / 90.0) ** 2 * 90.0, j + 0.5, k + 0.5))
    want = np.array(want)
    assert got.shape == want.shape
    key = lambda a: np.lexsort(a.T[::-1])
    np.testing.assert_allclose(got[key(got)], want[key(want)], rtol=0, atol=1e-12)
