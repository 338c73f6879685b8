"""Cost of the simulated camera: milliseconds per frame, against the sensor's and the sample window's megapixels.

Prints a table and writes the figures to benchmarks/results.json (key
"render"). Run from the repository root after installing gonio:

    python benchmarks/bench_render.py [--repeat 5] [--rigs sim:gonio4,sim:sphere,sim:sphere-24mp]

For each rig, scene and path: "window" renders the sample's window only (the
simulator's own path), "whole" the whole frame (``World.window = None``, the
path before issue 16; the frames are the same bit for bit). "ideal" lists no
effects, "noisy" shot noise, read noise, vignetting and lens distortion.
"same pose" is the best of --repeat captures at the home pose (its geometry
cached, as when a bracket is taken at one pose); "new pose" the best of
--repeat captures each after a small move (the geometry computed again: the
whole of it on a flat sample, the light's side on the sphere, whose camera side
is the same at every pose).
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
RIGS = ("sim:gonio4", "sim:sphere", "sim:sphere-24mp")


def measure(rig_name, effects, repeat, window=True):
    rig = load_rig(rig_name)
    doc = {"scene": {"seed": 1, "material": "gold-ggx"}, "effects": effects}
    dev = build(rig, load_scene(doc))
    dev.world.window = True if window else None
    for d in (dev.stage, dev.camera, dev.light):
        d.connect()
    dev.light.on()
    dev.camera.capture(0.003)  # warm-up: geometry cache, first-call costs, the vignetting's cosines
    same = float("inf")
    for i in range(repeat):
        t0 = time.perf_counter()
        dev.camera.capture(0.003, info={"pose_index": i})
        same = min(same, time.perf_counter() - t0)
    arm = rig.model.role("light_arm").name
    new = float("inf")
    for i in range(repeat):
        dev.stage.move({arm: rig.model.home_pose()[arm] + 1.0 + i})
        t0 = time.perf_counter()
        dev.camera.capture(0.003, info={"pose_index": repeat + i})
        new = min(new, time.perf_counter() - t0)
    y0, y1, x0, x1 = dev.world.geometry().window or (0, rig.camera.height, 0, rig.camera.width)
    return {"rig": rig_name, "scene": "noisy" if effects else "ideal", "path": "window" if window else "whole",
            "sensor_mp": rig.camera.width * rig.camera.height / 1e6, "window_mp": (y1 - y0) * (x1 - x0) / 1e6,
            "ms_same_pose": 1e3 * same, "ms_new_pose": 1e3 * new,
            # the figures of before (benchmarks/readme_table.py reads them): the sensor's megapixels per second
            "megapixels": rig.camera.width * rig.camera.height / 1e6, "seconds": same,
            "megapixels_per_s": rig.camera.width * rig.camera.height / 1e6 / same}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--rigs", default=",".join(RIGS), help="comma-separated rig specs")
    args = ap.parse_args(argv)
    rows = [measure(r, e, args.repeat, w) for r in args.rigs.split(",") for e in ({}, NOISY) for w in (False, True)]
    print(f"gonio {__version__}, {platform.machine()}, {os.cpu_count()} cores; best of {args.repeat}")
    print(f"{'rig':16s} {'scene':6s} {'path':6s} {'sensor MP':>9s} {'window MP':>9s} {'ms same pose':>12s} "
          f"{'ms new pose':>11s}")
    for r in rows:
        print(f"{r['rig']:16s} {r['scene']:6s} {r['path']:6s} {r['sensor_mp']:9.3f} {r['window_mp']:9.3f} "
              f"{r['ms_same_pose']:12.1f} {r['ms_new_pose']:11.1f}")
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["render"] = {"gonio_version": __version__, "cores": os.cpu_count(), "repeat": args.repeat, "rows": rows,
                         "noisy_effects": sorted(NOISY)}
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
