"""Fly scans against stop-and-go: rig time and exposure fraction of the planner's estimates, with the scene's
prior, on both bundled rigs; and the planner's compute time.

    python benchmarks/bench_fly.py

Prints the README's table ("Fly scans") and writes benchmarks/results.json (key "fly"). The estimates are the
engine's rig clock to 0.3 % (tests/gonio/acquisition/test_fly.py); the error each buys is the trade-off
study's (gonio tradeoff).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from gonio import __version__
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.rigs.rigfile import load_rig

RESULTS = Path(__file__).with_name("results.json")


def cases():
    for spec, prior in (("sim:sphere", "plastic-beckmann"), ("sim:gonio4", "gold-ggx")):
        dense = ("stop-and-go 1,1,1 (every slice)", PlanOptions(stride=(1, 1, 1), prior=prior)) if spec == "sim:sphere" \
            else ("stop-and-go 4,4,8", PlanOptions(stride=(4, 4, 8), prior=prior))
        yield spec, "stop-and-go 8,8,16", PlanOptions(prior=prior)
        yield (spec, *dense)
        # the blur limits a MERL table's bins call for, then the finest at which the exposure target is met: the
        # long exposures' share grows as the frames get denser, up to the read-out's bound
        for b in (2.0, 1.0, 0.5) + ((0.06,) if spec == "sim:sphere" else (0.4,)):
            yield spec, f"fly 8,8,16, blur {b:g}°", PlanOptions(prior=prior, fly=True, max_blur=b)
        if spec == "sim:gonio4":
            yield spec, "fly 8,8,16, blur 0.5°, --fly-range full", PlanOptions(prior=prior, fly=True, max_blur=0.5,
                                                                               fly_range="full")


def main():
    rows = []
    print("| rig | plan | poses / groups | sweeps | frames | rig time (s) | exposing | planning (s) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for spec, label, opt in cases():
        rig = load_rig(spec)
        t0 = time.perf_counter()
        e = make_plan(rig, opt)["estimate"]
        dt = time.perf_counter() - t0
        rows.append({"rig": spec, "plan": label, "poses": e["poses"], "sweeps": e.get("sweeps"), "frames": e["frames"],
                     "rig_time_s": e["total_s"], "exposure_fraction": e["exposure_fraction"], "planning_s": dt})
        print(f"| {spec} | {label} | {e['poses']:,} | {e.get('sweeps') or ''} | {e['frames']:,} | "
              f"{e['total_s']:,.0f} | {100 * e['exposure_fraction']:.1f} % | {dt:.1f} |")
    res = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    res["fly"] = {"gonio_version": __version__, "rows": rows}
    RESULTS.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
