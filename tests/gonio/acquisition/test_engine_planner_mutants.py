"""Issue 15, "tests that catch what they claim": the planner's 2-opt step checked
against a brute-force optimum, the journal's fsync per appended line, and the
engine's adaptive exposures (``_adapt`` alone, and end to end on sim:gonio4) — each
against expectations computed here, not by the code under test."""

from __future__ import annotations

import itertools
import json
import math
import os
from types import SimpleNamespace

import pytest

from gonio.acquisition.engine import AcquireOptions, _adapt, acquire
from gonio.acquisition.ordering import order_poses
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import Journal
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320


# ------------------------------------------------------------------ planner: 2-opt
def _axis(v=10.0, a=20.0, settle=0.1):
    return SimpleNamespace(max_speed=v, acceleration=a, settle_s=settle)


# Two identical axes; a move takes its slowest axis's trapezoid (or triangle) plus that axis's settling.
_MODEL = SimpleNamespace(axes={"x": _axis(), "y": _axis()})
_START = {"x": 0.0, "y": 0.0}
# Found by search: nearest neighbour goes 3, 1, 2, … and the crossing it leaves is undone by
# reversing (1, 2), which 2-opt finds; that tour is the optimum of all 720 orders.
_POSES = [{"x": 35.0, "y": 34.0}, {"x": 12.0, "y": 25.0}, {"x": 3.0, "y": 32.0},
          {"x": 10.0, "y": 13.0}, {"x": 38.0, "y": 21.0}, {"x": 34.0, "y": 7.0}]


def _move(p, q):
    """Independent rig time of a move: d/v + v/a when the axis reaches its speed, 2√(d/a) when not."""
    worst = 0.0
    for name, s in _MODEL.axes.items():
        d = abs(q[name] - p[name])
        if d == 0:
            continue
        t = d / s.max_speed + s.max_speed / s.acceleration if d >= s.max_speed**2 / s.acceleration \
            else 2.0 * math.sqrt(d / s.acceleration)
        worst = max(worst, t + s.settle_s)
    return worst


def _length(order):
    pts = [_START] + [_POSES[i] for i in order]
    return sum(_move(a, b) for a, b in itertools.pairwise(pts))


def _nearest_neighbour():
    """Independent nearest-neighbour tour; every choice is strict (no ties to break)."""
    left, here, tour = list(range(len(_POSES))), _START, []
    while left:
        c = sorted((_move(here, _POSES[i]), i) for i in left)
        assert len(c) == 1 or c[1][0] - c[0][0] > 1e-6  # a unique nearest pose
        tour.append(c[0][1])
        left.remove(c[0][1])
        here = _POSES[c[0][1]]
    return tour


def test_two_opt_improves_on_nearest_neighbour_to_the_brute_force_optimum():
    nn = _nearest_neighbour()
    best = min(_length(p) for p in itertools.permutations(range(len(_POSES))))
    assert _length(nn) > best + 0.1  # the instance: nearest neighbour alone is not optimal
    order = order_poses(_MODEL, [dict(p) for p in _POSES], dict(_START))
    assert sorted(order) == list(range(len(_POSES)))
    assert _length(order) < _length(nn) - 0.1  # strictly better than nearest neighbour
    assert _length(order) == pytest.approx(best, abs=1e-9)  # and the optimum
    # without its 2-opt passes the ordering is the nearest-neighbour tour computed here
    assert order_poses(_MODEL, [dict(p) for p in _POSES], dict(_START), passes=0) == nn


# ------------------------------------------------------------------ engine: journal fsync
def test_every_appended_journal_line_is_fsynced_before_append_returns(tmp_path, monkeypatch):
    path = tmp_path / "journal.jsonl"
    synced = []  # (inode, size at the fsync) for every fsync of any file
    real_fsync = os.fsync

    def recording_fsync(fd):
        st = os.fstat(fd)
        synced.append((st.st_ino, st.st_size))
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    journal = Journal(path)
    entries = [{"type": "session", "n": k, "pad": "x" * k} for k in range(5)]
    for k, entry in enumerate(entries):
        before = len(synced)
        journal.append(entry)
        size = path.stat().st_size
        ino = path.stat().st_ino
        # this append fsynced the journal itself, once the whole line was written (its size at the fsync is
        # the size after the line), before returning
        mine = [s for s in synced[before:] if s[0] == ino]
        assert mine and mine[-1][1] == size, (k, synced[before:], size)
    lines = path.read_bytes().splitlines()
    assert [{k: v for k, v in json.loads(x).items() if k != "crc32"} for x in lines] == entries  # one line each


# ------------------------------------------------------------------ engine: adaptive exposures
_G4 = load_rig(GONIO4_320)
_OPT = AcquireOptions(_G4, "plan.json", "run", quiet=True)
_FULL = _G4.white_level - _G4.black_level


def _frame(sat=0.0, signal=None):
    return {"saturated_fraction": sat, "max_signal_dn": int(0.5 * _FULL) if signal is None else signal}


def test_adapt_values_against_independent_expectations():
    emin, emax = _G4.exposure_range
    assert (emin, emax) == (1e-5, 30.0) and _G4.shutter_speeds in (None, [], ())
    sat, dark = _frame(sat=0.5, signal=_FULL), _frame(signal=int(0.04 * _FULL))
    # the shortest frame saturates: a quarter of it (whatever the bracket's order)
    assert _adapt([0.01, 0.04], {0: sat, 1: sat}, _G4, _OPT) == pytest.approx(0.0025, rel=1e-15)
    assert _adapt([0.04, 0.01], {0: _frame(), 1: sat}, _G4, _OPT) == pytest.approx(0.0025, rel=1e-15)
    # the longest frame is too dark (< 5 % of full scale): four times it
    assert _adapt([0.01, 0.1], {0: dark, 1: dark}, _G4, _OPT) == pytest.approx(0.4, rel=1e-15)
    assert _adapt([0.1, 0.01], {0: dark, 1: _frame()}, _G4, _OPT) == pytest.approx(0.4, rel=1e-15)
    # a good bracket: nothing more; saturation at the limit (not above it) is good
    assert _adapt([0.01, 0.1], {0: _frame(), 1: _frame()}, _G4, _OPT) is None
    assert _adapt([0.01], {0: _frame(sat=_OPT.saturated_limit)}, _G4, _OPT) is None
    assert _adapt([0.01], {0: _frame(signal=int(0.06 * _FULL))}, _G4, _OPT) is None
    # at the camera's range: a quarter of the shortest reaching emin exactly is taken, below it not
    assert _adapt([4 * emin], {0: sat}, _G4, _OPT) == pytest.approx(emin, rel=1e-15)
    assert _adapt([emin], {0: sat}, _G4, _OPT) is None
    assert _adapt([3 * emin], {0: sat}, _G4, _OPT) is None
    # four times the longest reaching emax exactly is taken, above it not
    assert _adapt([emax / 4], {0: dark}, _G4, _OPT) == pytest.approx(emax, rel=1e-15)
    assert _adapt([emax], {0: dark}, _G4, _OPT) is None
    assert _adapt([emax / 2], {0: dark}, _G4, _OPT) is None


def test_adapt_on_a_camera_with_discrete_shutter_speeds():
    cam = SimpleNamespace(exposure_range=(1 / 1000, 1.0), shutter_speeds=[1 / 1000, 1 / 250, 1 / 60, 1 / 15, 1 / 4, 1.0],
                          white_level=4095, black_level=256)
    sat, dark = _frame(sat=0.5, signal=3839), _frame(signal=10)
    # a quarter of 1/15 is 1/60: the longest speed at or below it
    assert _adapt([1 / 15], {0: sat}, cam, _OPT) == pytest.approx(1 / 60, rel=1e-12)
    # a quarter of 1/60 is 1/240: the longest at or below is 1/250
    assert _adapt([1 / 60], {0: sat}, cam, _OPT) == pytest.approx(1 / 250, rel=1e-12)
    # four times 1/60 is 1/15; four times 1/15 is 4/15: the shortest at or above is 1 s
    assert _adapt([1 / 60], {0: dark}, cam, _OPT) == pytest.approx(1 / 15, rel=1e-12)
    assert _adapt([1 / 15], {0: dark}, cam, _OPT) == pytest.approx(1.0, rel=1e-12)
    # nothing below the shortest speed, nothing above the longest
    assert _adapt([1 / 1000], {0: sat}, cam, _OPT) is None
    assert _adapt([1.0], {0: dark}, cam, _OPT) is None


SCENE = """
[scene]
seed = 4
material = "gold-ggx"
[sensor]
sensitivity = [3.0e5, 3.5e5, 2.5e5]
[effects.shot_noise]
[effects.read_noise]
"""


def test_a_saturated_bracket_gets_a_quarter_exposure_in_the_journal(tmp_path):
    rig = load_rig(GONIO4_320)
    plan = make_plan(rig, PlanOptions("merl-grid", stride=(60, 60, 90)))
    emax = rig.exposure_range[1]
    forced = plan["order"][0]
    plan["poses"][forced]["bracket"] = [emax]  # the camera's longest: saturates
    write_plan(plan, tmp_path / "plan.json")
    (tmp_path / "scene.toml").write_text(SCENE)
    acquire(AcquireOptions(rig, str(tmp_path / "plan.json"), str(tmp_path / "run"),
                           scene=str(tmp_path / "scene.toml"), quiet=True, progress=False))
    entries = Journal(tmp_path / "run" / "journal.jsonl").read()
    frames = {(e["pose"], e["exposure"]): e for e in entries if e["type"] == "frame"}
    assert frames[(forced, 0)]["exposure_s"] == emax
    assert frames[(forced, 0)]["saturated_fraction"] > _OPT.saturated_limit  # the premise: it did saturate
    # a frame beyond the planned bracket, at a quarter of the saturated one
    assert (forced, 1) in frames
    assert frames[(forced, 1)]["exposure_s"] == pytest.approx(emax / 4, rel=1e-15)
    done = [e for e in entries if e["type"] == "pose_done" and e["pose"] == forced]
    assert len(done) == 1 and done[0]["exposures"][:2] == pytest.approx([emax, emax / 4], rel=1e-15)
    # every further exposure a quarter of the one before, at most max_extra_exposures of them
    ex = done[0]["exposures"]
    assert 2 <= len(ex) <= 1 + _OPT.max_extra_exposures
    assert all(b == pytest.approx(a / 4, rel=1e-15) for a, b in itertools.pairwise(ex))
