"""Adaptive acquisition against fixed merl-grid plans on the test rigs, every bundled material, noise on.

    PYTHONPATH=. python benchmarks/bench_adaptive.py gonio4 [MATERIAL ...]
    PYTHONPATH=. python benchmarks/bench_adaptive.py sphere [MATERIAL ...]
    PYTHONPATH=. python benchmarks/bench_adaptive.py gonio4 --fixed-from adaptive-gonio4.json [MATERIAL ...]

gonio4: tests/data/rigs/gonio4-320.toml (sim:gonio4's kinematics and scene, a 320 × 240 camera); sphere:
tests/data/rigs/sphere-256.toml (sim:sphere's, 256 × 256). Prints, per material: the fixed plans' rig time
and filled-table log error (Löw 2012) against the truth; each adaptive round's rig time, error against the
truth, predicted error and stated band; and writes the rows to adaptive-<rig>.json in the working folder
(issue 20; decision 0036). The adaptive acquisition's target is what the fixed plans reach at 30 minutes of
rig time (gonio4: interpolated in log–log between the two levels about it; the sphere, whose every slice takes
five minutes: the densest plan's), its budget 10 minutes (the sphere: 5). ``--fixed-from`` reuses a earlier
run's fixed rows (the same rig and scenes: they do not depend on the adaptive code).
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.physics.brdf import load_material
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import reduce_run
from gonio.rigs.caldocs import Calibration
from gonio.rigs.rigfile import load_rig
from gonio.studies.adaptiverun import AdaptiveOptions, run_adaptive
from gonio.studies.compare import material_table
from gonio.studies.tradeoff import measured_and_filled
from tests.helpers import GONIO4_320, NOISY_SCENE, SPHERE_256

MATERIALS = ("gold-ggx", "plastic-beckmann", "brushed-aluminium", "white-lambert")
FIXED = {"gonio4": [(30, 30, 60), (18, 18, 36), (12, 12, 24), (9, 9, 18), (6, 6, 12)],
         "sphere": [(1, 30, 1), (1, 12, 1), (1, 6, 1), (1, 3, 1), (1, 1, 1)]}


def _target(fixed: list[dict], which: str) -> tuple[float, float]:
    """The fixed plans' filled-table error at 30 minutes of rig time, and the adaptive budget (module docstring)."""
    if which == "sphere":
        return fixed[-1]["filled_log_rms"], 300.0
    t = np.array([f["rig_time_s"] for f in fixed])
    e = np.array([f["filled_log_rms"] for f in fixed])
    k = int(np.clip(np.searchsorted(t, 1800.0), 1, len(t) - 1))
    slope = math.log(e[k] / e[k - 1]) / math.log(t[k] / t[k - 1])
    return float(e[k - 1] * (1800.0 / t[k - 1]) ** slope), 600.0


def main() -> None:
    which = sys.argv[1]
    args = sys.argv[2:]
    earlier = {}
    if args[:1] == ["--fixed-from"]:
        earlier = json.loads(Path(args[1]).read_text())
        args = args[2:]
    materials = args or MATERIALS
    rig = load_rig(GONIO4_320 if which == "gonio4" else SPHERE_256)
    cal, noise = Calibration((3.0e5, 3.5e5, 2.5e5)), NoiseModel(2.0, 3.0)  # the scene's exact K
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mat in materials:
            d = Path(tmp) / mat
            d.mkdir()
            (d / "scene.toml").write_text(NOISY_SCENE.format(seed=1, material=mat))
            truth = load_material(mat)
            ref = None
            fixed = list(earlier.get(mat, {}).get("fixed", []))
            for n, st in enumerate(FIXED[which] if not fixed else []):
                plan = make_plan(rig, PlanOptions("merl-grid", stride=st))
                write_plan(plan, d / f"plan-{n}.json")
                acquire(AcquireOptions(rig, str(d / f"plan-{n}.json"), str(d / f"run-{n}"), scene=str(d / "scene.toml"),
                                       quiet=True))
                table, _ = reduce_run(d / f"run-{n}", rig, cal, noise)
                ref = material_table(truth, table.shape) if ref is None else ref
                shutil.rmtree(d / f"run-{n}")
                _, mf = measured_and_filled(table, ref)
                fixed.append({"stride": list(st), "rig_time_s": plan["estimate"]["total_s"], "filled_log_rms": mf["log_rms"]})
                print(f"{mat:18s} merl-grid {st}: rig {plan['estimate']['total_s']:7.0f} s  filled log {mf['log_rms']:.4f}",
                      flush=True)
            if ref is None:
                from gonio.physics.table import MERL_SHAPE

                ref = material_table(truth, MERL_SHAPE)
            target, budget = _target(fixed, which)
            print(f"{mat:18s} adaptive: target {target:.4f} (the fixed plans' at 30 min), budget {budget:g} s", flush=True)
            rounds = []
            t0 = time.perf_counter()

            def on_round(k, table, rec, rounds=rounds, ref=ref, t0=t0):
                _, mf = measured_and_filled(table, ref)
                f = rec["fitted"]
                rounds.append({"round": k, "rig_time_s": rec["spent_s"], "filled_log_rms": mf["log_rms"],
                               "predicted": f["predicted"], "band": f["band"], "family": f["family"],
                               "wall_s": time.perf_counter() - t0})
                inside = f["band"][0] <= mf["log_rms"] <= f["band"][1]
                print(f"{mat:18s} adaptive round {k}: rig {rec['spent_s']:7.0f} s  filled log {mf['log_rms']:.4f}  "
                      f"predicted {f['predicted']:.4f} band {f['band'][0]:.4f}–{f['band'][1]:.4f} "
                      f"{'inside' if inside else 'OUTSIDE'}  ({f['family']}, {time.perf_counter() - t0:.0f} s wall)",
                      flush=True)

            rec = run_adaptive(rig, d / "adaptive", AdaptiveOptions(target, budget_s=budget), scene=str(d / "scene.toml"),
                               on_round=on_round)
            print(f"{mat:18s} adaptive stopped: {rec['stopped']}", flush=True)
            results[mat] = {"fixed": fixed, "target": target, "budget_s": budget, "adaptive": rounds,
                            "stopped": rec["stopped"]}
            Path(f"adaptive-{which}.json").write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
