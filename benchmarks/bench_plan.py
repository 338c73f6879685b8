"""The bundled example plans: rig time and its breakdown, optimised order
against the scheme's order, and the planner's compute time.

    python benchmarks/bench_plan.py

Writes benchmarks/results.json (key "plan"). The examples are the commands of
the README's "Plan and acquire" section.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from gonio import __version__
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.rigs.rigfile import load_rig

RESULTS = Path(__file__).with_name("results.json")
EXAMPLES = [
    ("sim:gonio4", PlanOptions("merl-grid", stride=(8, 8, 16)), "--scheme merl-grid --stride 8,8,16"),
    ("sim:gonio4", PlanOptions("uniform", samples=512), "--scheme uniform --samples 512"),
    ("sim:gonio4", PlanOptions("specular-dense", samples=512), "--scheme specular-dense --samples 512"),
    ("sim:sphere", PlanOptions("merl-grid", stride=(1, 1, 1)), "--scheme merl-grid --stride 1,1,1"),
    ("sim:sphere", PlanOptions("merl-grid", stride=(8, 4, 16)), "--scheme merl-grid --stride 8,4,16"),
]


def main():
    rows = []
    for rig, opt, args in EXAMPLES:
        t0 = time.perf_counter()
        plan = make_plan(load_rig(rig), opt)  # the rig file's parse is part of planning, as in gonio plan
        dt = time.perf_counter() - t0
        e, u = plan["estimate"], plan["estimate_unordered"]
        rows.append({"rig": rig, "args": args, "targets": plan["n_targets"],
                     "unreachable": sum(g["count"] for g in plan["unreachable"].values()),
                     "poses": e["poses"], "frames": e["frames"], "estimate": e, "unordered_total_s": u["total_s"],
                     "order_speedup": u["total_s"] / e["total_s"], "plan_seconds": dt})
        print(f"{rig:11s} {args:40s} poses {e['poses']:5d} frames {e['frames']:5d} rig {e['total_s']:8.1f} s "
              f"(unordered {u['total_s']:8.1f} s) exposure fraction {100 * e['exposure_fraction']:5.1f} % "
              f"planned in {dt:.2f} s")
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["plan"] = {"gonio_version": __version__, "rows": rows}
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
