"""Fly scans (issue 17): sweeps planned within the blur limit, the simulated camera integrating over the motion,
an ideal scene measured by fly scan against the truth over each exposure, resume after kill -9 mid-sweep."""

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from drivers.clock import VirtualClock
from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.fly import sweep_schedule
from gonio.acquisition.planfile import check_plan_against_rig, read_plan, write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import Journal, last_frames, run_digest, run_frames
from gonio.base.errors import InputError
from gonio.physics.geometry import from_half_diff
from gonio.physics.table import MERL_SHAPE
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import frame_units, reduce_run
from gonio.rigs.caldocs import Calibration
from gonio.rigs.rigfile import load_rig
from gonio.studies.demo import truth_as_measured
from simulator.scene import load_scene
from simulator.world import build
from tests.helpers import GONIO4_320, SPHERE_256

SENS = (3.0e5, 3.5e5, 2.5e5)
EXACT = Calibration(SENS)  # K = sensitivity × intensity (1 W/sr): the ideal scene's truth
IDEAL = """
[scene]
seed = 3
material = "plastic-beckmann"
[sensor]
sensitivity = [3.0e5, 3.5e5, 2.5e5]
[motion]
substep_deg = 0.25
"""
NOISY = IDEAL + "[effects.shot_noise]\n[effects.read_noise]\n"
#: bins whose centre has light and camera above this cosine (6 deg of elevation) hold the truth's range to 2 %
ELEVATION = 0.1
SPHERE_OPT = PlanOptions("merl-grid", stride=(1, 30, 1), fly=True, max_blur=2.0, prior="plastic-beckmann")


@pytest.fixture(scope="module")
def sphere_run(tmp_path_factory):
    """A fly plan on the small sphere rig and its run in an ideal scene."""
    d = tmp_path_factory.mktemp("fly")
    rig = load_rig(SPHERE_256)
    plan = make_plan(rig, SPHERE_OPT)
    write_plan(plan, d / "plan.json")
    (d / "ideal.toml").write_text(IDEAL)
    (d / "noisy.toml").write_text(NOISY)
    acquire(AcquireOptions(rig, str(d / "plan.json"), str(d / "run"), scene=str(d / "ideal.toml"), quiet=True))
    return d, rig, plan


@pytest.mark.parametrize("rig_path, opt", [
    (SPHERE_256, SPHERE_OPT),
    (GONIO4_320, PlanOptions("merl-grid", stride=(30, 30, 60), fly=True, max_blur=1.0, prior="gold-ggx"))])
def test_a_fly_plan_keeps_every_frame_within_the_blur_limit(rig_path, opt):
    """Every sweep's speed blurs a frame by at most the limit, recomputed here from the rig's own pixel geometry
    at frame centres (not the plan's stated rates): a spacing taken from θd alone (θh and φd move too), or the
    frame spacing stretched to reach the path's end, passed a planner that wrote blur above the limit."""
    rig = load_rig(rig_path)
    plan = make_plan(rig, opt)
    assert plan["poses"] and all(p["kind"] == "sweep" for p in plan["poses"])
    from gonio.acquisition.fly import blur_rates

    home = rig.model.home_pose()
    for g in plan["poses"][:6]:
        for k in (0, g["frames"] // 2, g["frames"] - 1):
            pose = {**home, **g["axes"], g["axis"]: g["first"] + k * g["step"]}
            rate = blur_rates(rig, pose, g["axis"])
            for t, v in zip(g["bracket"], g["speeds"]):
                assert np.all(rate * v * t <= opt.max_blur * 1.05), (g, k, rate * v * t)
        # frames back to back at most: an exposure and its read-out fit between two frame starts
        for t, v in zip(g["bracket"], g["speeds"]):
            assert abs(g["step"]) / v >= t + rig.readout_s - 1e-9 or g["frames"] == 1
    e = plan["estimate"]
    assert e["blur_deg"]["theta_d"] <= opt.max_blur and e["sweeps"] >= len(plan["poses"])
    assert abs(e["total_s"] - (e["moving_s"] + e["settling_s"] + e["exposing_s"] + e["readout_s"])) < 1e-6


def test_a_plan_whose_sweep_blurs_beyond_its_limit_is_refused(sphere_run, tmp_path):
    """A sweep sped up (or its limit lowered) after planning: the check before anything moves refuses it and says
    why — a plan file is data a person may edit."""
    d, rig, plan = sphere_run
    bad = json.loads(json.dumps(plan))
    bad["poses"][0]["speeds"] = [2 * v for v in bad["poses"][0]["speeds"]]
    write_plan(bad, tmp_path / "bad.json")
    p, _ = read_plan(tmp_path / "bad.json")
    with pytest.raises(InputError, match="blurs a frame by|cannot hold an exposure"):
        check_plan_against_rig(p, rig, "bad.json")
    low = json.loads(json.dumps(plan))
    low["scheme"]["max_blur_deg"] = 0.1
    with pytest.raises(InputError, match="beyond the plan's limit of 0.1 deg"):
        check_plan_against_rig(low, rig, "low.json")
    with pytest.raises(InputError, match="--max-blur"):
        PlanOptions(fly=True, max_blur=0.0)
    # a sweep edited to run the arm through the camera (both ends legal, the path between them not)
    cross = json.loads(json.dumps(plan))
    g = cross["poses"][0]
    g["first"], g["step"] = -60.0, abs(g["step"])
    g["frames"], g["axes"]["light"] = int(120 / g["step"]) + 1, -60.0
    with pytest.raises(InputError, match="through the camera"):
        check_plan_against_rig(cross, rig, "cross.json")


def test_the_simulated_camera_integrates_a_frame_over_the_motion(tmp_path):
    """A frame exposed while the arm sweeps is the mean of the frames at rest at the sub-exposures' midpoints
    (an independent sum of stationary renders): rendering at the exposure's start — a camera that ignores the
    motion — is far from it, and so is the mid-exposure frame alone on the specular highlight's edge."""
    (tmp_path / "s.toml").write_text(IDEAL)
    rig = load_rig(SPHERE_256)
    scene = load_scene(tmp_path / "s.toml")
    dev = build(rig, scene, VirtualClock())
    dev.stage.connect()
    dev.camera.connect()
    dev.light.connect()
    dev.light.on()
    arm = dev.stage.axis("light")
    arm.move_to(30.0)
    arm.sweep_to(60.0, 5.0)
    clock = dev.clock
    clock.sleep(8.0 / 30.0 + 1.5)  # past the ramp (5/30 s), at constant speed
    t0, exposure = clock.now(), 0.3  # 1.5 deg of travel: n = 6 sub-steps of 0.25 deg
    p0 = arm.true_position_at(t0)
    moving = dev.camera.expected_signal(exposure, rig_time_s=t0)
    L = dev.world.radiance_over(dev.camera._channels, t0, exposure)
    assert dev.world.last_substeps == 6
    # the reference: at rest at each sub-step's position
    dev2 = build(rig, scene, VirtualClock())
    for d_ in (dev2.stage, dev2.camera, dev2.light):
        d_.connect()
    dev2.light.on()
    ref = np.zeros_like(L)
    for j in range(6):
        dev2.stage.axis("light").move_to(round(p0 + (j + 0.5) * 0.25, 6))
        ref += dev2.world.radiance(dev2.camera._channels, dev2.clock.now())
    ref /= 6
    lit = ref > 0
    assert np.allclose(L[lit], ref[lit], rtol=1e-9, atol=0)
    dev2.stage.axis("light").move_to(p0)
    start = dev2.world.radiance(dev2.camera._channels, dev2.clock.now())
    assert np.max(np.abs(start[lit] - ref[lit]) / ref[lit]) > 1e-2
    assert moving.shape == L.shape


def test_frames_are_centred_where_the_plan_puts_them(sphere_run):
    """The reducer's mid-exposure pose of frame k is the plan's centre first + k·step for every exposure of
    the bracket (from the positions stamped at both ends, not from the plan): a stamp at the read-out's end
    (the position read after the frame is delivered) or an engine that triggers at the wrong point of the
    ramp puts it elsewhere."""
    d, rig, plan = sphere_run
    by_pose, problems = run_frames(d / "run")
    assert not problems
    units = frame_units(by_pose)
    n = 0
    for p, es, mid in units:
        g = plan["poses"][p]
        k = es[0]["sweep"]["frame"]
        assert len(es) == len(g["bracket"])
        for e in es:  # each exposure's frame on its own is centred there too
            c = 0.5 * (e["positions"]["light"] + e["positions_end"]["light"])
            assert c == pytest.approx(g["first"] + k * g["step"], abs=1e-6)
            # (to 1e-6 relative, and the stamps' step: each is journalled to 1e-6 deg, the mechanics' step)
            assert e["positions_end"]["light"] - e["positions"]["light"] == pytest.approx(
                sweep_schedule(g, e["sweep"]["exposure"], [k], rig.model.axes["light"], rig.readout_s)["direction"]
                * g["speeds"][e["sweep"]["exposure"]] * e["exposure_s"], rel=1e-6, abs=1e-6)
        n += 1
    assert n == sum(g["frames"] for g in plan["poses"])


@pytest.mark.slow
def test_an_ideal_scene_measured_by_fly_scan_matches_the_truth_over_its_exposures(sphere_run):
    """Every measured bin lies within the truth's range over its frames' exposures (the truth at the start,
    quarter, middle, three quarters and end of each exposure, at the very pixels and bins the reducer took):
    the blur bound the plan states. And the measurement is the exposure's mean, not its start: it is much
    nearer the mid-exposure truth than the start's truth is — a camera that renders at the exposure's start,
    or a reducer that bins at the start's geometry, fails that."""
    d, rig, plan = sphere_run
    noise = NoiseModel(2.0, 3.0)
    table, rep = reduce_run(d / "run", rig, EXACT, noise)
    from gonio.physics.brdf import load_material
    from gonio.physics.brdf.material import read_material_file, resolve_material

    truth = load_material(read_material_file(resolve_material("plastic-beckmann")))
    at = {a: truth_as_measured(d / "run", rig, truth, EXACT, noise, at=a) for a in (0.0, 0.25, 0.5, 0.75, 1.0)}
    mid, has = at[0.5]
    meas = table.mean
    # Bins whose centre has light and camera 6 deg or more above the horizon to 2 %; nearer the horizon the
    # irradiance factor cos θi / r², averaged over the exposure by Simpson's rule from three instants, has a kink
    # where the light crosses it, which the rule does not follow (held apart below)
    nh, nd, npd = MERL_SHAPE
    i, j, k = np.meshgrid(np.arange(nh), np.arange(nd), np.arange(npd), indexing="ij")
    wi, wo = from_half_diff(((i + 0.5) / nh) ** 2 * np.pi / 2, (j + 0.5) * np.pi / 2 / nd, (k + 0.5) * np.pi / npd,
                            np.zeros(i.shape))
    above = (np.asarray(wi)[..., 2] > ELEVATION) & (np.asarray(wo)[..., 2] > ELEVATION)
    ok = has & (table.count > 0) & (mid > 0) & above[..., None]
    assert ok.sum() > 5000
    lo = np.minimum.reduce([v for v, _ in at.values()])
    hi = np.maximum.reduce([v for v, _ in at.values()])
    # a 12-bit frame's rounding (half a DN of a few hundred) and the radiometric factor's change over the
    # exposure (under 1 % at 2 deg of blur above 6 deg of elevation)
    tol = 2e-2 * mid + 1e-6
    assert np.all(meas[ok] >= lo[ok] - tol[ok]) and np.all(meas[ok] <= hi[ok] + tol[ok])
    inside = (meas[ok] >= lo[ok] - 2e-3 * mid[ok]) & (meas[ok] <= hi[ok] + 2e-3 * mid[ok])
    assert inside.mean() > 0.99  # and nearly all to 0.2 %
    # 1 to 6 deg above the horizon: the irradiance averaged over the exposure keeps the estimate a weighted mean
    # of f (the mid-exposure factor alone put the 99th percentile at 27 % outside the range, the worst at 6.5×)
    low = np.minimum(np.asarray(wi)[..., 2], np.asarray(wo)[..., 2])
    near = has & (table.count > 0) & (mid > 0) & ((low > 0.02) & (low <= ELEVATION))[..., None]
    out = np.maximum(lo[near] - meas[near], meas[near] - hi[near]) / mid[near]
    assert near.sum() > 1000 and np.percentile(out, 99) < 0.1 and out.max() < 0.5
    start = at[0.0][0]
    moved = ok & (np.abs(start - mid) > 1e-2 * mid)  # bins where the exposure's start differs from its middle
    assert moved.sum() > 500
    ratio = np.abs(meas[moved] - mid[moved]) / np.abs(start[moved] - mid[moved])
    assert np.median(ratio) < 0.2, np.median(ratio)
    assert rep["complete"] and table.shape == MERL_SHAPE


def _cli(d, out, *extra, env=None):
    cmd = [sys.executable, "-P", "-m", "gonio", "acquire", "--rig", SPHERE_256, "--plan", str(d / "plan.json"),
           "--out", str(out), "--scene", str(d / "noisy.toml"), "--quiet", *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=240, env={**os.environ, **(env or {})})


@pytest.mark.slow
def test_kill_mid_sweep_then_resume_repeats_the_uninterrupted_run(sphere_plan, tmp_path):
    """kill -9 at the end of a group's last sweep (its frames journalled, the group not closed), then --resume
    killed again mid-sweep (a frame's file written, its line not: inside the next group's second exposure, swept
    back): the sweeps restart from the first missing frame with their own run-up, and the run is the
    uninterrupted one bit for bit — every frame's raw pixels (noise seeded per frame), every journalled position
    at the exposures' starts and ends, and the reduced table's every array. The stamps were 1e-13 deg off (a
    trajectory read at other rig times) and the table's statistics 1e-14 relative."""
    # the plan's first group (3 frames × 3 exposures) and its second cut to 4 frames: 21 frames hold both kills
    # (the whole plan's 102 frames made this test take 46 s for nothing more it checks)
    g0, g1 = sphere_plan["poses"][0], dict(sphere_plan["poses"][1], frames=4)
    assert (g0["frames"], len(g0["bracket"]), len(g1["bracket"])) == (3, 3, 3)
    write_plan({**sphere_plan, "poses": [g0, g1], "order": [0, 1]}, tmp_path / "plan.json")
    (tmp_path / "noisy.toml").write_text(NOISY)
    ref, out = tmp_path / "ref", tmp_path / "run"
    assert _cli(tmp_path, ref).returncode == 0
    assert _cli(tmp_path, out, env={"GONIO_CRASH_AT": "journal-appended:9"}).returncode == -9
    assert _cli(tmp_path, out, "--resume", env={"GONIO_CRASH_AT": "frame-written:6"}).returncode == -9
    r = _cli(tmp_path, out, "--resume")
    assert r.returncode == 0, r.stderr
    assert run_digest(out) == run_digest(ref)
    sessions = [e for e in Journal(out / "journal.jsonl").read() if e.get("type") == "session"]
    assert len(sessions) == 3
    # each resumed sweep ran up from elsewhere, at other rig times: the journal's stamps are still the same floats
    a, b = (last_frames(Journal(d / "journal.jsonl").read()) for d in (ref, out))
    assert a.keys() == b.keys() and len(a) == 21
    moved = [k for k in a if a[k]["rig_time_s"] != b[k]["rig_time_s"]]
    assert len(moved) >= 12  # the frames the resumes took, at other rig times
    for k in a:
        assert (a[k]["positions"], a[k]["positions_end"]) == (b[k]["positions"], b[k]["positions_end"]), k
    rig = load_rig(SPHERE_256)
    (ta, _), (tb, _) = (reduce_run(d, rig, EXACT, NoiseModel(2.0, 3.0)) for d in (ref, out))
    for name in ("count", "sum_w", "sum_w2", "mean", "m2", "var_num"):
        assert np.array_equal(getattr(ta, name), getattr(tb, name)), name
    assert ta.count.sum() > 0


@pytest.mark.slow
@pytest.mark.parametrize("sweep", [1, 3], ids=["second-sweep", "last-sweep"])
def test_ctrl_c_in_a_sweeps_run_up_stops_before_its_first_frame_and_resumes(sphere_plan, tmp_path, capsys,
                                                                           monkeypatch, sweep):
    """Ctrl+C while the arm runs up to a sweep's first frame (the engine waiting for it to pass the frame's
    start: seconds on a real rig): the run stops there — no frame taken after it, exit 1, one line with the
    exact resume command, the journal closed by its "stopped" line — and the resume repeats the uninterrupted
    run. The engine looked at the interrupt before the wait only: it took the frame, and on a last sweep of one
    frame went on to "run complete", exit 0. The plan: a group of 3 frames × 3 exposures, then one of 1 frame;
    SIGINT in the run-up of its second sweep (3 frames taken before) or of its last (9 before)."""
    import signal

    from drivers.clock import VirtualClock
    from gonio.cli.main import main
    from simulator.stage import SimAxis

    g = dict(sphere_plan["poses"][1], frames=3)
    last = next(p for p in sphere_plan["poses"] if p["frames"] == 1 and len(p["bracket"]) == 1)
    write_plan({**sphere_plan, "poses": [g, last], "order": [0, 1]}, tmp_path / "plan.json")
    (tmp_path / "s.toml").write_text(NOISY)
    args = ["acquire", "--rig", SPHERE_256, "--plan", str(tmp_path / "plan.json"), "--scene",
            str(tmp_path / "s.toml"), "--quiet"]
    assert main([*args, "--out", str(tmp_path / "ref")]) == 0
    capsys.readouterr()
    started, sleep = SimAxis._do_start_sweep, VirtualClock.sleep
    state = {"sweeps": 0, "armed": False}

    def start_sweep(self, target, speed):
        started(self, target, speed)
        state["armed"] = state["sweeps"] == sweep
        state["sweeps"] += 1

    def sleep_then_interrupt(self, seconds):
        if state["armed"]:  # the first wait after the sweep starts: the run-up to its first frame
            state["armed"] = False
            os.kill(os.getpid(), signal.SIGINT)
        sleep(self, seconds)

    monkeypatch.setattr(SimAxis, "_do_start_sweep", start_sweep)
    monkeypatch.setattr(VirtualClock, "sleep", sleep_then_interrupt)
    out = tmp_path / "run"
    assert main([*args, "--out", str(out)]) == 1
    cap = capsys.readouterr()
    resume = (f"gonio acquire --rig {SPHERE_256} --plan {tmp_path / 'plan.json'} --out {out} --scene "
              f"{tmp_path / 's.toml'} --resume")
    assert cap.err.startswith("gonio: error: interrupted") and cap.err.strip().endswith(resume), cap.err
    assert len(cap.err.strip().splitlines()) == 1 and "run complete" not in cap.out
    entries = Journal(out / "journal.jsonl").read()
    assert entries[-1]["type"] == "stopped" and entries[-1]["reason"] == "interrupted"
    assert sum(e["type"] == "frame" for e in entries) == {1: 3, 3: 9}[sweep]
    monkeypatch.undo()
    assert main([*args, "--out", str(out), "--resume"]) == 0
    assert run_digest(out) == run_digest(tmp_path / "ref")


def _overlapped_rig(tmp_path):
    """The small sphere rig with a camera that exposes while it reads out (as the bundled rigs' sensors do)."""
    from pathlib import Path

    text = Path(SPHERE_256).read_text()
    scene = (Path(SPHERE_256).parent / "../../../gonio/data/rigs/sphere-scene.toml").resolve()
    text = text.replace('scene = "../../../gonio/data/rigs/sphere-scene.toml"', f'scene = "{scene}"')
    text = text.replace("readout_s = 0.05\n", "readout_s = 0.05\noverlapped_readout = true\n")
    (tmp_path / "rig.toml").write_text(text)
    return load_rig(str(tmp_path / "rig.toml"))


@pytest.mark.parametrize("exposure, period", [(0.01, 0.05), (0.2, 0.2)])
def test_an_overlapped_read_out_gives_frames_every_max_of_exposure_and_read_out(tmp_path, exposure, period):
    """Frames taken back to back start every max(exposure, read-out) on a camera with an overlapped read-out,
    every exposure + read-out on one without: a camera that ignores the flag, or hides the read-out
    altogether (frames every exposure), fails."""
    from gonio.rigs.rig import open_rig

    for overlapped in (True, False):
        rig = _overlapped_rig(tmp_path) if overlapped else load_rig(SPHERE_256)
        (tmp_path / "s.toml").write_text(IDEAL)
        with open_rig(rig, tmp_path / "s.toml") as r:
            starts = [r.capture(exposure).rig_time_s for _ in range(4)]
        want = period if overlapped else exposure + 0.05
        assert np.diff(starts) == pytest.approx([want] * 3, rel=1e-9), (overlapped, starts)


def test_the_estimate_of_an_overlapped_camera_matches_the_engines_clock(tmp_path):
    """A stop-and-go and a fly plan on a rig whose camera overlaps its read-out: the plan's rig time is the
    engine's, to 0.3 % (the read-out counted where it is hidden, as a camera without the overlap
    has it, misses by 1.3 % here)."""
    rig = _overlapped_rig(tmp_path)
    (tmp_path / "s.toml").write_text(IDEAL)
    for n, opt in enumerate((PlanOptions("merl-grid", stride=(1, 15, 1), prior="plastic-beckmann"),
                             replace_opt(SPHERE_OPT, 4.0))):
        plan = make_plan(rig, opt)
        write_plan(plan, tmp_path / f"p{n}.json")
        acquire(AcquireOptions(rig, str(tmp_path / f"p{n}.json"), str(tmp_path / f"r{n}"), scene=str(tmp_path / "s.toml"),
                               quiet=True, max_extra_exposures=0))
        m = json.loads((tmp_path / f"r{n}" / "manifest.json").read_text())
        took = m["ended"]["rig_time_s"] - m["sessions"][0]["started"]["rig_time_s"]
        assert took == pytest.approx(plan["estimate"]["total_s"], rel=3e-3), (n, took, plan["estimate"])


def replace_opt(opt, max_blur):
    from dataclasses import replace

    return replace(opt, max_blur=max_blur)


def test_a_velocity_ripple_moves_the_mechanics_against_the_read_back_during_sweeps_only(tmp_path):
    """[effects.velocity_ripple]: during a sweep's constant speed the true position is the read-back plus
    fraction · v · (1 − cos 2πτ/T) / (2π/T) (the integral of the speed's ripple; written out here); at rest,
    during the ramps and on a full-speed move between poses it is the read-back. A fly frame is rendered where
    the mechanics are, so it differs from the unrippled scene's while its stamps (read back) do not."""
    import math

    (tmp_path / "r.toml").write_text(IDEAL + "[effects.velocity_ripple]\nfraction = 0.05\nperiod_s = 0.4\n")
    rig = load_rig(SPHERE_256)
    dev = build(rig, load_scene(tmp_path / "r.toml"), VirtualClock())
    for d_ in (dev.stage, dev.camera, dev.light):
        d_.connect()
    dev.light.on()
    arm = dev.stage.axis("light")
    clock = dev.clock
    arm.move_to(60.0)  # full speed: no ripple on the way
    assert arm.true_position_at(clock.now()) == pytest.approx(arm.position(), abs=1e-12)
    arm.move_to(30.0)
    arm.sweep_to(60.0, 5.0)
    t_c = clock.now() + 5.0 / 30.0  # the ramp's end
    clock.sleep(0.05)
    assert arm.true_position_at(clock.now()) == pytest.approx(arm.position(), abs=1e-12)  # in the ramp
    for tau in (0.1, 0.2, 0.33):
        clock.sleep(t_c + tau - clock.now())
        w = 2 * math.pi / 0.4
        want = 0.05 * 5.0 * (1 - math.cos(w * tau)) / w
        assert arm.true_position_at(clock.now()) - arm.position() == pytest.approx(want, rel=1e-9, abs=1e-12)
    L = dev.world.radiance_over(dev.camera._channels, clock.now(), 0.1)
    (tmp_path / "i.toml").write_text(IDEAL)
    dev2 = build(rig, load_scene(tmp_path / "i.toml"), VirtualClock())
    for d_ in (dev2.stage, dev2.camera, dev2.light):
        d_.connect()
    dev2.light.on()
    a2 = dev2.stage.axis("light")
    a2.move_to(60.0)
    a2.move_to(30.0)
    a2.sweep_to(60.0, 5.0)
    dev2.clock.sleep(clock.now() - dev2.clock.now())
    assert a2.position() == pytest.approx(arm.position(), abs=1e-9)
    L2 = dev2.world.radiance_over(dev2.camera._channels, dev2.clock.now(), 0.1)
    assert np.max(np.abs(L - L2)) > 1e-6 * np.max(L2)  # 0.03 deg of ripple: 1e-4 of the peak here




def test_a_read_out_bound_sweep_runs_to_its_end(tmp_path):
    """Exposures shorter than the read-out on an overlapped camera sweep with frames one read-out apart: the
    camera compared the next exposure's end with the last read-out's by the clock's sums and found frames
    late by 1e-16 s, which stopped half such runs (a review found 9 of 18). The planner keeps a part in a
    billion of margin and the camera and rig ignore sub-nanosecond holds; this group (0.5 deg, its short
    exposures alone) was one that stopped."""
    import copy

    rig = _overlapped_rig(tmp_path)
    plan = make_plan(rig, replace_opt(SPHERE_OPT, 0.5))
    g = copy.deepcopy(plan["poses"][3])
    keep = [i for i, t in enumerate(g["bracket"]) if t < rig.readout_s]
    assert keep and g["frames"] > 1
    g["bracket"], g["speeds"] = [g["bracket"][i] for i in keep], [g["speeds"][i] for i in keep]
    assert all(abs(g["step"] / v - rig.readout_s) < 1e-6 for v in g["speeds"])  # read-out-bound indeed
    plan["poses"], plan["order"] = [g], [0]
    write_plan(plan, tmp_path / "p.json")
    (tmp_path / "s.toml").write_text(IDEAL)
    acquire(AcquireOptions(rig, str(tmp_path / "p.json"), str(tmp_path / "r"), scene=str(tmp_path / "s.toml"),
                           quiet=True, max_extra_exposures=0))
    frames = [e for e in Journal(tmp_path / "r" / "journal.jsonl").read() if e.get("type") == "frame"]
    assert len(frames) == g["frames"] * len(keep)


def test_a_path_of_one_frame_keeps_a_speed_within_the_blur(tmp_path):
    """A path whose range collapses to one point (targets at one separation, clipped at an end) is one frame:
    its spacing is 0, and a speed taken from it was 0, so the group — and its targets — vanished from the plan
    without a word. It keeps the nominal spacing's speed, within the blur limit, and passes the plan check."""
    from gonio.acquisition import fly
    from gonio.acquisition.planner import _prior

    rig = load_rig(SPHERE_256)
    opt = PlanOptions(fly=True, max_blur=1.0, prior="plastic-beckmann")
    prior, _ = _prior(opt)
    rate = np.array([0.5, 0.5, 0.5])
    groups, _ = fly._bracket_groups(rig, prior, opt, {}, "light", 90.0, 90.0, 2.0, rate, {"n_targets": 1})
    assert len(groups) == 1 and groups[0]["frames"] == 1
    g = groups[0]
    assert all(v > 0 for v in g["speeds"])
    assert max(g["blur_deg"].values()) <= 1.0
    fly.check_sweep(rig.model, g, rig.readout_s, 1.0, "poses[0]", "test")


@pytest.mark.parametrize("edit, message", [
    (lambda p: p["poses"][0].update(speeds=[1.0]), "poses[0].speeds: expected one speed > 0"),
    (lambda p: p["poses"][0].update(kind="wobble"), "poses[0].kind: unknown kind 'wobble'"),
    (lambda p: p["poses"][0].update(frames=0), "poses[0].frames: expected an integer >= 1"),
    (lambda p: p["poses"][0].update(rate=[0.5, -1.0, 0.5]), "poses[0].rate: expected three rates >= 0"),
    (lambda p: p["poses"][0].update(axis="yaw"), "poses[0].axis: a sweep names its axis"),
    (lambda p: p["scheme"].pop("max_blur_deg"), "scheme.max_blur_deg: a plan with sweeps states its blur limit"),
])
def test_a_malformed_sweep_is_refused_in_one_line_and_nothing_is_written(sphere_run, tmp_path, capsys, edit, message):
    """Each sweep field the engine reads, broken in a plan file: exit 2, the file and the field named, no run
    directory made (a check that let a wrong count or a missing blur limit through would start the run)."""
    from gonio.cli.main import main

    d, rig, plan = sphere_run
    bad = json.loads(json.dumps(plan))
    edit(bad)
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    out = tmp_path / "run"
    assert main(["acquire", "--rig", SPHERE_256, "--plan", str(tmp_path / "bad.json"), "--out", str(out),
                 "--scene", str(d / "ideal.toml"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and "bad.json" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.fixture(scope="module")
def sphere_plan():
    """SPHERE_OPT's plan alone (no run): for the tests of what a plan file may hold."""
    return make_plan(load_rig(SPHERE_256), SPHERE_OPT)


@pytest.mark.parametrize("edit, message", [
    (lambda g: g.update(frames=10**12), "poses[1].frames: at most 100,000 frames a sweep"),
    (lambda g: g.update(frames=100_001), "poses[1].frames: at most 100,000 frames a sweep"),
    (lambda g: g.update(step=1e308), "poses[1].step: at most 360 deg between frames"),
    (lambda g: g.update(step=-400.0), "poses[1].step: at most 360 deg between frames"),
    (lambda g: g.update(frames=1000), "poses[1].frames: the sweep's frames span"),
    (lambda g: g.update(bracket=g["bracket"] * 40_000, speeds=g["speeds"] * 40_000),
     "poses[1].bracket: at most 1,000,000 frames a sweep group"),
], ids=["frames-1e12", "frames-100001", "step-1e308", "step-400", "span", "bracket"])
@pytest.mark.parametrize("command", ["acquire", "dry-run", "show"])
def test_a_sweep_too_large_to_hold_is_refused_when_the_plan_is_read(sphere_plan, tmp_path, capsys, edit, message,
                                                                    command):
    """A sweep group asking for 10^12 frames (or a step of 1e308 deg) was read without a word: gonio plan --show
    printed its summary and gonio acquire (--dry-run too) died of a MemoryError building the frames' schedule.
    Every command refuses it when the plan file is read: exit 2, one line naming the pose, the field and the
    bound, nothing written."""
    from gonio.cli.main import main

    bad = json.loads(json.dumps(sphere_plan))
    edit(bad["poses"][1])
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    out = tmp_path / "run"
    args = {"show": ["plan", "--show", str(tmp_path / "bad.json")]}.get(command) or [
        "acquire", "--rig", SPHERE_256, "--plan", str(tmp_path / "bad.json"), "--out", str(out), "--quiet",
        *(["--dry-run"] if command == "dry-run" else [])]
    assert main(args) == 2
    cap = capsys.readouterr()
    assert message in cap.err and "bad.json" in cap.err and len(cap.err.strip().splitlines()) == 1, cap.err
    assert cap.out == "" and not out.exists() and sorted(os.listdir(tmp_path)) == ["bad.json"]


@pytest.mark.parametrize("args, message", [
    (["--max-blur", "1"], "--max-blur: applies to fly scans only"),
    (["--fly-range", "full"], "--fly-range: applies to fly scans only"),
    (["--fly", "--max-blur", "20"], "--max-blur: expected a number of degrees from 0.01 to 10"),
])
def test_fly_options_out_of_place_or_range_are_refused(tmp_path, capsys, args, message):
    from gonio.cli.main import main

    assert main(["plan", "--rig", SPHERE_256, *args, "-o", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "p.json").exists()


@pytest.mark.parametrize("table, message", [
    ("[motion]\nsubstep_deg = 0\n", "[motion].substep_deg: expected a finite number >= 1e-06"),
    ("[motion]\nstep = 1\n", "[motion].step: unknown key"),
    ("[effects.velocity_ripple]\nperiod_s = 0\n", "period_s must be > 0"),
    ("[effects.velocity_ripple]\nfraction = 2\n", "fraction must be in [0, 1]"),
])
def test_bad_motion_settings_in_a_scene_are_refused(tmp_path, table, message):
    (tmp_path / "s.toml").write_text(IDEAL.replace("[motion]\nsubstep_deg = 0.25\n", "") + table)
    with pytest.raises(InputError, match=re.escape(message)):
        load_scene(tmp_path / "s.toml")


def test_an_overlapped_read_out_that_is_not_a_boolean_is_refused(tmp_path):
    rig = _overlapped_rig(tmp_path)  # writes rig.toml with the flag
    text = (tmp_path / "rig.toml").read_text().replace("overlapped_readout = true", 'overlapped_readout = "yes"')
    (tmp_path / "rig.toml").write_text(text)
    assert rig.overlapped_readout
    with pytest.raises(InputError, match=re.escape("[camera].overlapped_readout: expected true or false")):
        load_rig(str(tmp_path / "rig.toml"))


@pytest.mark.parametrize("rig_path, opt", [
    (SPHERE_256, SPHERE_OPT),
    (GONIO4_320, PlanOptions("merl-grid", stride=(30, 30, 60), fly=True, max_blur=1.0, prior="gold-ggx"))])
def test_each_group_is_swept_from_the_end_nearer_where_the_last_left_the_arm(rig_path, opt):
    """Walking the tour, a group of an even number of sweeps ends where it began and of an odd number at its far
    end; the next one starts from whichever end is the quicker to reach (its frames the same centres). A
    planner that swept every group the same way ran the arm back across each path: 13 % more rig time on
    sim:gonio4's 8,8,16 fly plan at 0.5 deg."""
    from gonio.acquisition.ordering import move_and_settle

    rig = load_rig(rig_path)
    plan = make_plan(rig, opt)
    home = rig.model.home_pose()
    here, turned = dict(home), 0
    for i in plan["order"]:
        g = plan["poses"][i]
        spec = rig.model.axes[g["axis"]]
        n = g["frames"]
        other = dict(g, first=g["first"] + (n - 1) * g["step"], step=-g["step"])
        costs = [sum(move_and_settle(rig.model, here, {**here, **c["axes"], c["axis"]:
                                                       sweep_schedule(c, 0, range(n), spec, rig.readout_s)["start"]}))
                 for c in (g, other)]
        assert costs[0] <= costs[1] + 1e-9 or n == 1  # one frame: a step of 0, swept forward
        turned += g["step"] < 0
        last = len(g["bracket"]) - 1
        ks = range(n) if last % 2 == 0 else range(n - 1, -1, -1)
        here = {**here, **g["axes"], g["axis"]: sweep_schedule(g, last, ks, spec, rig.readout_s)["end"]}
        # the same frame centres either way
        assert sorted(g["first"] + k * g["step"] for k in range(n)) == pytest.approx(
            sorted(other["first"] + k * other["step"] for k in range(n)))
    assert turned > 0
