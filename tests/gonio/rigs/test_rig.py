"""A rig stamps every frame with what it knows itself: the stage's read-back
and its own rig time, counted from the connect — never what a camera or a raw
file says, and never a clock's time since boot."""

import json
from dataclasses import replace

import pytest

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.rigs import rig as rig_module
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320


def test_a_frame_s_pose_is_the_stage_read_back_not_the_raw_file_s_own():
    rig = open_rig(load_rig(GONIO4_320))
    with rig:
        rig.move({"yaw": 20.0, "light": 45.0})
        shoot = rig.camera.capture

        def from_a_file(exposure_s, gain=1.0, info=None):  # a raw file carrying a pose and a time of its own
            return replace(shoot(exposure_s, gain, info=info), positions={"yaw": -99.0, "light": 5.0},
                           rig_time_s=12345.0)

        rig.camera.capture = from_a_file
        frame = rig.capture(0.01)
    assert frame.positions["yaw"] == pytest.approx(20.0, abs=1e-3)
    assert frame.positions["light"] == pytest.approx(45.0, abs=1e-3)
    assert frame.rig_time_s < 100.0


def test_rig_time_counts_from_the_connect_not_from_the_clock_s_origin(monkeypatch, tmp_path):
    """On the hardware back end the clock is time.monotonic: seconds since the
    machine booted. A run's rig time must count from its own start (a 90 s run
    printed 'rig time 2770.4 s')."""
    def opened_long_after_boot(rf, scene=None):
        r = real_open(rf, scene)
        r.clock.advance_to(2770.4)
        return r

    real_open = rig_module.open_rig
    monkeypatch.setattr("gonio.acquisition.engine.open_rig", opened_long_after_boot)
    rf = load_rig(GONIO4_320)
    plan = make_plan(rf, PlanOptions("merl-grid", stride=(60, 60, 90)))
    write_plan(plan, tmp_path / "plan.json")
    lines = acquire(AcquireOptions(rf, str(tmp_path / "plan.json"), str(tmp_path / "run"), quiet=True))
    took = float(lines[0].rsplit("rig time ", 1)[1].split()[0])
    assert 0.0 < took < plan["estimate"]["total_s"] * 2 + 60
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["sessions"][0]["started"]["rig_time_s"] < 1.0
    assert manifest["ended"]["rig_time_s"] == pytest.approx(took, abs=0.05)
