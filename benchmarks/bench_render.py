"""Throughput of the simulated camera: megapixels per second rendered.

Prints a table and writes the figures to benchmarks/results.json (key
"render"). Run from the repository root after installing gonio:

    python benchmarks/bench_render.py [--repeat 5]

Each figure is the best of --repeat captures (wall clock) of one frame at the
rig's home pose; "ideal" lists no effects, "noisy" lists shot noise, read
noise, vignetting and lens distortion. A capture re-renders the radiance (the
pose geometry is cached per pose, as when a bracket is taken at one pose).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from gonio import __version__
from gonio.rigs.rigfile import load_rig
from simulator.scene import load_scene
from simulator.world import build

RESULTS = Path(__file__).with_name("results.json")
NOISY = {"shot_noise": {}, "read_noise": {"sigma_e": 3.0}, "vignetting": {}, "lens_distortion": {"k1": -0.1}}


def measure(rig_name, effects, repeat):
    rig = load_rig(rig_name)
    doc = {"scene": {"seed": 1, "material": "gold-ggx"}, "effects": effects}
    dev = build(rig, load_scene(doc))
    for d in (dev.stage, dev.camera, dev.light):
        d.connect()
    dev.light.on()
    dev.camera.capture(0.003)  # warm-up: geometry cache, first-call costs
    best = float("inf")
    for i in range(repeat):
        t0 = time.perf_counter()
        dev.camera.capture(0.003, info={"pose_index": i})
        best = min(best, time.perf_counter() - t0)
    mp = rig.camera.width * rig.camera.height / 1e6
    return {"rig": rig_name, "scene": "noisy" if effects else "ideal", "megapixels": mp, "seconds": best,
            "megapixels_per_s": mp / best}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    rows = [measure(r, e, args.repeat) for r in ("sim:gonio4", "sim:sphere") for e in ({}, NOISY)]
    print(f"gonio {__version__}, {platform.machine()}, {os.cpu_count()} cores; best of {args.repeat}")
    print(f"{'rig':12s} {'scene':6s} {'MP':>6s} {'s/frame':>8s} {'MP/s':>7s}")
    for r in rows:
        print(f"{r['rig']:12s} {r['scene']:6s} {r['megapixels']:6.3f} {r['seconds']:8.4f} {r['megapixels_per_s']:7.2f}")
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["render"] = {"gonio_version": __version__, "cores": os.cpu_count(), "repeat": args.repeat, "rows": rows,
                         "noisy_effects": sorted(NOISY)}
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
