"""The planner: targets map back through the forward kinematics, unreachable
targets are listed, brackets serve every predicted pixel, the optimised order
saves rig time, and the estimate is the simulated rig's clock."""

import json
import math

import numpy as np
import pytest

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import read_plan, summary, write_plan
from gonio.acquisition.planner import PlanOptions, _dn_for_snr, make_plan, plan_targets, predicted_radiance, targets_for
from gonio.base.errors import InputError
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320, SPHERE_256


@pytest.fixture(scope="module")
def g4_plan():
    return make_plan(load_rig(GONIO4_320), PlanOptions("merl-grid", stride=(12, 12, 24)))


def test_every_reachable_target_maps_back_through_fk(g4_plan):
    rig = load_rig(GONIO4_320)
    targets = plan_targets(g4_plan)
    for p in g4_plan["poses"]:
        (n,) = p["targets"]
        th, td, pd, _ = rig.model.forward({**rig.model.home_pose(), **p["axes"]})
        assert abs(th - targets[n, 0]) < 1e-9 and abs(td - targets[n, 1]) < 1e-9
        assert abs(math.remainder(pd - targets[n, 2], 2 * math.pi)) < 1e-9
    unreachable = [n for g in g4_plan["unreachable"].values() for n in g["targets"]]
    listed = set(unreachable) | {p["targets"][0] for p in g4_plan["poses"]}
    assert listed == set(range(len(targets))) and len(unreachable) == len(set(unreachable))  # nothing dropped
    assert all(g["example"] and g["count"] == len(g["targets"]) for g in g4_plan["unreachable"].values())
    assert set(g4_plan["unreachable"]) <= {"below the horizon", "light–camera separation", "axis limits"}


def test_sphere_poses_are_theta_d_slices():
    plan = make_plan(load_rig("sim:sphere"), PlanOptions("uniform", samples=200))
    targets = plan_targets(plan)
    unreachable = {n for g in plan["unreachable"].values() for n in g["targets"]}
    for p in plan["poses"]:
        sep = math.radians(p["axes"]["light"])
        assert sep / 2 == pytest.approx((p["slice"] + 0.5) * math.radians(1.0))  # the centre of a 1° θd bin
        members = [n for n in range(200) if n not in unreachable and int(targets[n, 1] / math.radians(1.0)) == p["slice"]]
        assert len(members) == p["n_targets"]
    assert sum(p["n_targets"] for p in plan["poses"]) + len(unreachable) == 200


def test_schemes_cover_the_domain():
    for scheme in ("merl-grid", "uniform", "specular-dense"):
        t = targets_for(PlanOptions(scheme, samples=4096))
        assert t.min() >= 0 and np.all(t[:, :2] < np.pi / 2) and np.all(t[:, 2] < np.pi)
    u = targets_for(PlanOptions("uniform", samples=4096))
    s = targets_for(PlanOptions("specular-dense", samples=4096))
    assert np.mean(s[:, 0] < 0.2) > 3 * np.mean(u[:, 0] < 0.2)  # denser near the specular peak


def test_brackets_serve_every_predicted_pixel(g4_plan):
    rig = load_rig(GONIO4_320)
    from gonio.acquisition.planner import GENERIC_PRIOR
    from gonio.physics.brdf import load_material

    prior = load_material(GENERIC_PRIOR)
    rad = rig.radiometry
    full = (rig.white_level - rig.black_level) * 0.8
    lo = _dn_for_snr(20.0, rad.electrons_per_dn, rad.read_noise_e)
    for p in g4_plan["poses"][:25]:
        L = predicted_radiance(rig, prior, {**rig.model.home_pose(), **p["axes"]})
        rate = (L * np.array(rad.sensitivity)).reshape(-1)
        rate = rate[rate >= rate.max() * 1e-3]
        dn = rate[:, None] * np.array(p["bracket"])[None, :]
        served = ((dn >= lo * (1 - 1e-9)) & (dn <= full * (1 + 1e-9))).any(axis=1)
        assert served.all()
        # and no fewer exposures would do: dropping any one leaves a pixel unserved
        for k in range(len(p["bracket"])):
            rest = np.delete(dn, k, axis=1)
            assert not ((rest >= lo * (1 - 1e-9)) & (rest <= full * (1 + 1e-9))).any(axis=1).all()


def test_optimised_order_beats_the_given_order(g4_plan):
    opt, given = g4_plan["estimate"], g4_plan["estimate_unordered"]
    assert opt["total_s"] == pytest.approx(opt["moving_s"] + opt["settling_s"] + opt["exposing_s"] + opt["readout_s"])
    factor = (given["moving_s"] + given["settling_s"]) / (opt["moving_s"] + opt["settling_s"])
    assert factor > 1.2
    assert sorted(g4_plan["order"]) == list(range(len(g4_plan["poses"])))
    lines = summary(g4_plan)
    assert "optimised order saves" in lines[3] and "unreachable (below the horizon)" in "\n".join(lines)
    assert "e.g. target" in "\n".join(lines)


@pytest.mark.slow
@pytest.mark.parametrize("rig, opt", [(GONIO4_320, PlanOptions("merl-grid", stride=(18, 18, 36))),
                                      (SPHERE_256, PlanOptions("merl-grid", stride=(30, 10, 60)))])
def test_estimate_matches_the_simulated_rig_clock(tmp_path, rig, opt):
    rig = load_rig(rig)
    plan = make_plan(rig, opt)
    write_plan(plan, tmp_path / "p.json")
    o = AcquireOptions(rig, str(tmp_path / "p.json"), str(tmp_path / "run"), quiet=True, max_extra_exposures=0)
    acquire(o)
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    clock = manifest["ended"]["rig_time_s"] - manifest["sessions"][0]["started"]["rig_time_s"]
    assert clock == pytest.approx(plan["estimate"]["total_s"], rel=0.01)


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda p: "{not json", "not valid JSON"),
        (lambda p: json.dumps({**p, "version": 99}), "plan version 99"),
        (lambda p: json.dumps({**p, "format": "other"}), "not a gonio plan"),
        (lambda p: json.dumps({**p, "order": p["order"][:-1]}), "every pose index"),
        (lambda p: json.dumps({**p, "poses": [{**p["poses"][0], "bracket": [-1.0]}] + p["poses"][1:]}), "poses[0]"),
    ],
)
def test_corrupt_plans(tmp_path, g4_plan, mutate, words):
    path = tmp_path / "bad.json"
    path.write_text(mutate(g4_plan))
    with pytest.raises(InputError, match=words.replace("[", r"\[").replace("]", r"\]")):
        read_plan(path)


def test_ordering_scales_and_improves_on_nearest_neighbour():
    """Thousands of poses order in O(n) memory; 2-opt never makes the tour
    longer than the nearest-neighbour start, and beats the given order."""
    from gonio.acquisition.ordering import _MoveCost, order_poses

    rig = load_rig(GONIO4_320)
    rng = np.random.default_rng(3)
    poses = [{"yaw": float(rng.uniform(-90, 90)), "tilt": float(rng.uniform(-60, 60)),
              "spin": float(rng.uniform(-180, 180)), "light": float(rng.uniform(10, 160))} for _ in range(3000)]
    home = rig.model.home_pose()
    cost = _MoveCost(rig.model, poses, home)

    def length(order):
        rows = np.array([0] + [k + 1 for k in order])
        return float(cost(rows[:-1], rows[1:]).sum())

    opt = order_poses(rig.model, poses, home)
    nn = order_poses(rig.model, poses, home, passes=0)
    assert sorted(opt) == list(range(3000))
    assert length(opt) <= length(nn) and length(nn) < 0.5 * length(list(range(3000)))
    # the cost agrees with the kinematics' own move time
    assert cost(0, 1) == pytest.approx(rig.model.move_time(home, poses[0]), rel=1e-12)


def test_move_time_bound_holds_and_is_tight_for_a_one_axis_sweep(g4_plan):
    """The bound on moving and settling is below what the optimised order
    takes; for poses on one axis, equally spaced, a sweep from the start
    attains it exactly (every pose entered from its neighbour)."""
    from gonio.acquisition.ordering import move_time_bound

    rig = load_rig(GONIO4_320)
    home = rig.model.home_pose()
    e = g4_plan["estimate"]
    bound = move_time_bound(rig.model, [{**home, **p["axes"]} for p in g4_plan["poses"]], home)
    assert bound == pytest.approx(e["moving_settling_bound_s"])
    assert 0 < bound <= e["moving_s"] + e["settling_s"]
    assert e["exposure_fraction"] <= e["exposure_fraction_bound"] < 1
    step = 2.0
    poses = [{**home, "light": home["light"] + step * (k + 1)} for k in range(10)]
    one = rig.model.move_time(home, poses[0])
    assert move_time_bound(rig.model, poses, home) == pytest.approx(10 * one, rel=1e-12)
    assert "at most" in summary(g4_plan)[4]


def test_a_camera_with_discrete_shutter_speeds_gets_only_those(tmp_path):
    """A DSLR's speeds in the rig file: every bracket exposure is one of them,
    and the brackets still serve every predicted pixel (as with free
    exposures, up to the speeds' spacing)."""
    from gonio.rigs.rigfile import resolve_rig

    speeds = [1 / 4000, 1 / 2000, 1 / 1000, 1 / 500, 1 / 250, 1 / 125, 1 / 60, 1 / 30, 1 / 15, 1 / 8, 1 / 4, 1 / 2, 1.0]
    text = resolve_rig(GONIO4_320).read_text().replace(
        "readout_s = 0.05", "readout_s = 0.05\nshutter_speeds_s = [" + ", ".join(f"{s!r}" for s in speeds) + "]")
    text = text.replace('scene = "../../../gonio/data/rigs/gonio4-scene.toml"', f'scene = "{load_rig(GONIO4_320).scene}"')
    (tmp_path / "dslr.toml").write_text(text)
    rig = load_rig(tmp_path / "dslr.toml")
    assert rig.shutter_speeds == tuple(sorted(speeds))
    plan = make_plan(load_rig(str(tmp_path / "dslr.toml")), PlanOptions("merl-grid", stride=(18, 18, 36)))
    used = {t for p in plan["poses"] for t in p["bracket"]}
    assert used and all(any(abs(t - s) < 1e-12 for s in speeds) for t in used)
    free = make_plan(load_rig(GONIO4_320), PlanOptions("merl-grid", stride=(18, 18, 36)))
    assert plan["exposure"]["pixels_out_of_range"] <= free["exposure"]["pixels_out_of_range"] + 5
    bad = text.replace("shutter_speeds_s = [", "shutter_speeds_s = [99.0, ")
    (tmp_path / "bad.toml").write_text(bad)
    with pytest.raises(InputError, match=r"shutter_speeds_s.*within the exposure range"):
        load_rig(tmp_path / "bad.toml")
