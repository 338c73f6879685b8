"""gonio acquire through the real drivers on their emulators (sim-grbl, sim-smc100):
a plan end to end, a run gonio reduce accepts, and a hard-limit alarm that
stops the run with the journal consistent and resumable."""

import json

import numpy as np
import pytest

from gonio.acquisition.engine import AcquireOptions, RunStopped, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import Journal
from gonio.base.tomlfile import dumps_toml, read_toml
from gonio.reduction.reducer import reduce_run
from gonio.rigs.caldocs import Calibration
from gonio.rigs.rigfile import load_rig, resolve_rig
from tests.helpers import GONIO4_320

LETTERS = {"yaw": "X", "tilt": "Y", "spin": "Z", "light": "A"}


def _rig(tmp_path, faults=None, backend="sim-grbl", ideal=False):
    """The bundled gonio4 on the sim-grbl (or sim-smc100) back end (its scene, with faults; ``ideal``: without
    its noise, the 0.25 deg sub-steps of a moving frame stated)."""
    base = load_rig(GONIO4_320)
    scene = tmp_path / "scene.toml"
    doc = read_toml(base.scene, "scene")
    doc["scene"]["rig"] = str(tmp_path / "rig.toml")
    if faults:
        doc["faults"] = faults
    if ideal:
        doc.pop("effects", None)
        doc["motion"] = {"substep_deg": 0.25}
    scene.write_text(dumps_toml(doc))
    text = resolve_rig(GONIO4_320).read_text()
    text = text.replace('backend = "sim"', f'backend = "{backend}"').replace('scene = "../../../gonio/data/rigs/gonio4-scene.toml"',
                                                                       f'scene = "{scene}"')
    if backend == "sim-grbl":
        text += "".join(f'\n[controller.axes.{a}]\nletter = "{x}"\n' for a, x in LETTERS.items())
    else:
        text += "".join(f"\n[controller.axes.{a}]\naddress = {k + 1}\n" for k, a in enumerate(LETTERS))
    (tmp_path / "rig.toml").write_text(text)
    return str(tmp_path / "rig.toml")


@pytest.mark.parametrize("backend", ["sim-grbl", "sim-smc100"])
def test_a_plan_end_to_end_through_a_real_driver(tmp_path, backend):
    rig = load_rig(_rig(tmp_path, backend=backend))
    plan = make_plan(rig, PlanOptions("merl-grid", stride=(30, 30, 60)))
    write_plan(plan, tmp_path / "plan.json")
    lines = acquire(AcquireOptions(rig, str(tmp_path / "plan.json"), str(tmp_path / "run"), quiet=True))
    assert any("run complete" in ln for ln in lines)
    frames = [e for e in Journal(tmp_path / "run" / "journal.jsonl").read() if e["type"] == "frame"]
    assert len({e["pose"] for e in frames}) == len(plan["poses"])
    # every frame's read-back is the planned pose: the board went where it was told
    want = {i: p["axes"] for i, p in enumerate(plan["poses"])}
    for e in frames:
        for axis, v in want[e["pose"]].items():
            assert e["positions"][axis] == pytest.approx(v, abs=2e-3)
    table, rep = reduce_run(tmp_path / "run", rig, Calibration(tuple(rig.radiometry.sensitivity)))
    assert rep["frames"] == len(frames) and rep["problems"] == [] and table.coverage() > 0


def test_a_hard_limit_alarm_stops_the_run_consistently_and_it_resumes(tmp_path):
    rig = load_rig(_rig(tmp_path, faults={"grbl_hard_limit_at_move": 4}))
    write_plan(make_plan(rig, PlanOptions("merl-grid", stride=(30, 30, 60))), tmp_path / "plan.json")
    opt = AcquireOptions(rig, str(tmp_path / "plan.json"), str(tmp_path / "run"), quiet=True)
    with pytest.raises(RunStopped, match=r"ALARM:1 \(Hard limit\): Hard limit has been triggered.*driver reset the "
                                         r"board.*journal is consistent.*resume"):
        acquire(opt)
    done = {e["pose"] for e in Journal(tmp_path / "run" / "journal.jsonl").read() if e["type"] == "pose_done"}
    assert 0 < len(done) < 21
    # a new session (the board reset, homed again): the fault was the emulator's first life
    doc = read_toml(tmp_path / "scene.toml", "scene")
    doc.pop("faults")
    (tmp_path / "scene.toml").write_text(dumps_toml(doc))
    from dataclasses import replace

    lines = acquire(replace(opt, resume=True))
    assert any("run complete" in ln for ln in lines)
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert len(manifest["sessions"]) == 2
    poses = {e["pose"] for e in Journal(tmp_path / "run" / "journal.jsonl").read() if e["type"] == "pose_done"}
    assert poses == set(range(21))


def test_commissioning_commands_on_the_grbl_rig(tmp_path, capsys):
    from gonio.cli.main import main

    rig = _rig(tmp_path)
    assert main(["rig", "status", "--rig", rig]) == 0
    out = capsys.readouterr().out
    assert "not homed" in out and "controller: GRBL 1.1h" in out
    assert main(["rig", "move", "--rig", rig, "yaw=10", "light=40"]) == 0
    out = capsys.readouterr().out
    assert "homing first" in out and "yaw = 10.0000 deg" in out and "light = 40.0000 deg" in out
    assert main(["rig", "home", "--rig", rig]) == 0
    assert main(["rig", "move", "--rig", rig, "light=2"]) == 2  # inside the light–camera separation
    assert "nothing moved" in capsys.readouterr().err
    assert main(["capture", "--rig", rig, "--at", "yaw=20,light=45", "--exposure", "0.01",
                 "-o", str(tmp_path / "f.dng")]) == 0
    assert (tmp_path / "f.dng").is_file()
    assert main(["rig", "status", "--rig", "sim:sphere"]) == 0
    assert main(["rig", "zero", "--rig", "sim:sphere", "light=40"]) == 2
    assert "takes no manual zero" in capsys.readouterr().err
    assert main(["rig", "zero", "--rig", rig, "yaw=0", "tilt=0", "spin=0", "light=90"]) == 0
    assert "; homed" in capsys.readouterr().out  # zeroed: the position is known


def test_an_emulated_rig_without_axis_letters_or_addresses_is_refused(tmp_path, capsys):
    from pathlib import Path

    from gonio.cli.main import main

    rig = Path(_rig(tmp_path))
    rig.write_text(rig.read_text().replace('[controller.axes.tilt]\nletter = "Y"\n', ""))
    assert main(["rig", "status", "--rig", str(rig)]) == 2
    assert "[controller.axes.tilt].letter" in capsys.readouterr().err
    rig = Path(_rig(tmp_path, backend="sim-smc100"))
    rig.write_text(rig.read_text().replace("address = 2", "address = 40"))
    assert main(["rig", "status", "--rig", str(rig)]) == 2
    assert "[controller.axes.tilt].address" in capsys.readouterr().err


FLY = PlanOptions("merl-grid", stride=(30, 30, 60), fly=True, max_blur=2.0)


@pytest.mark.slow
def test_a_fly_plan_through_the_grbl_driver_matches_the_truth_over_its_exposures(tmp_path):
    """Sweeps on the emulated board (one G1 line each, in rig time, on GRBL's trapezoid): every frame triggered
    on time where the arm passes its start, its stamps from the trajectory the status reports anchor, and the
    reduced table of an ideal scene within the truth's range over each frame's exposure (at the very pixels the
    reducer took). Stamps taken from the last 5 Hz report instead put the truth up to 0.2 s of sweep away."""
    import numpy as np

    from gonio.physics.brdf import load_material
    from gonio.physics.brdf.material import read_material_file, resolve_material
    from gonio.reduction.hdr import NoiseModel
    from gonio.studies.demo import truth_as_measured

    rig = load_rig(_rig(tmp_path, ideal=True))
    plan = make_plan(rig, FLY)
    # the first sweep groups up to about 40 frames (of 111): sweeps at several arm angles, each on its trapezoid,
    # the whole plan's checks on a third of its frames
    n = int(np.searchsorted(np.cumsum([len(p["bracket"]) * p["frames"] for p in plan["poses"]]), 40)) + 1
    assert 2 < n < len(plan["poses"])
    plan = {**plan, "poses": plan["poses"][:n], "order": list(range(n))}
    write_plan(plan, tmp_path / "plan.json")
    acquire(AcquireOptions(rig, str(tmp_path / "plan.json"), str(tmp_path / "run"), quiet=True))
    frames = [e for e in Journal(tmp_path / "run" / "journal.jsonl").read() if e["type"] == "frame"]
    groups = {i: g for i, g in enumerate(plan["poses"])}
    assert len(frames) == sum(g["frames"] * len(g["bracket"]) for g in plan["poses"])
    for e in frames:
        g = groups[e["pose"]]
        assert e["late_s"] == 0.0
        # centred where the plan puts it, but for the feed a G1 line carries (0.1 units/min, rounded down)
        mid = 0.5 * (e["positions"]["light"] + e["positions_end"]["light"])
        assert mid == pytest.approx(g["first"] + e["sweep"]["frame"] * g["step"], abs=0.02)
    cal = Calibration(tuple(rig.radiometry.sensitivity))
    noise = NoiseModel(2.0, 3.0)
    table, rep = reduce_run(tmp_path / "run", rig, cal, noise)
    assert rep["problems"] == [] and rep["frames"] == len(frames)
    truth = load_material(read_material_file(resolve_material("gold-ggx")))
    mid, has = truth_as_measured(tmp_path / "run", rig, truth, cal, noise, at=0.5)
    at = [truth_as_measured(tmp_path / "run", rig, truth, cal, noise, at=a)[0] for a in (0.0, 1.0)] + [mid]
    lo, hi = np.minimum.reduce(at), np.maximum.reduce(at)
    ok = has & (table.count > 0) & (mid > 0)
    assert ok.sum() > 500
    tol = 2e-2 * mid + 1e-6
    inside = (table.mean >= lo - tol) & (table.mean <= hi + tol)
    assert inside[ok].mean() > 0.99, inside[ok].mean()


def _cli(rig, plan, out, env=None):
    import os
    import subprocess
    import sys

    cmd = [sys.executable, "-P", "-m", "gonio", "acquire", "--rig", rig, "--plan", str(plan), "--out", str(out),
           "--quiet", *(["--resume"] if (out / "journal.jsonl").exists() else [])]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=240, env={**os.environ, **(env or {})})


@pytest.mark.slow
def test_kill_mid_sweep_through_the_grbl_driver_then_resume_repeats_the_uninterrupted_run(tmp_path):
    """kill -9 in the middle of sweeps on the emulated board (the new process homes it again), then --resume:
    every frame's raw pixels equal an uninterrupted run's. A resumed sweep runs up from another place; frames
    triggered on the planned schedule rather than where the arm passes their start would expose elsewhere
    (the line's feed is rounded down to 0.1 units/min), and their pixels would differ."""
    from gonio.acquisition.rundir import last_frames, run_digest

    rig_path = _rig(tmp_path)
    plan = make_plan(load_rig(rig_path), FLY)
    # the first sweep groups that reach past both kills (the 9th journal entry, then the 40th frame the resumed
    # session writes: about frame 49) hold the whole test: 7 of its 10 groups, 75 of 111 frames
    frames = np.cumsum([len(p["bracket"]) * p["frames"] for p in plan["poses"]])
    n = int(np.searchsorted(frames, 9 + 40 + 5)) + 1
    write_plan({**plan, "poses": plan["poses"][:n], "order": list(range(n))}, tmp_path / "plan.json")
    ref, out = tmp_path / "ref", tmp_path / "run"
    assert _cli(rig_path, tmp_path / "plan.json", ref).returncode == 0
    assert _cli(rig_path, tmp_path / "plan.json", out, env={"GONIO_CRASH_AT": "journal-appended:9"}).returncode == -9
    assert _cli(rig_path, tmp_path / "plan.json", out, env={"GONIO_CRASH_AT": "frame-written:40"}).returncode == -9
    r = _cli(rig_path, tmp_path / "plan.json", out)
    assert r.returncode == 0, r.stderr
    assert run_digest(out) == run_digest(ref)
    # and every frame's stamps, at the exposure's start and end, the same floats (journalled on the mechanics'
    # step): a resumed sweep triggered where the arm passes each frame's start, as the uninterrupted one did
    a, b = (last_frames(Journal(d / "journal.jsonl").read()) for d in (ref, out))
    assert a.keys() == b.keys()
    assert any(a[k]["rig_time_s"] != b[k]["rig_time_s"] for k in a)
    for k in a:
        assert (a[k]["positions"], a[k]["positions_end"]) == (b[k]["positions"], b[k]["positions_end"]), k
