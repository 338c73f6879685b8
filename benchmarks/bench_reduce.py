"""Reducer throughput beside rawpy's decode-only rate on the same files.

    python benchmarks/bench_reduce.py [--rig sim:sphere] [--repeat 3]

Acquires a run on the simulated rig (the sphere's full θd range by default),
then times (a) rawpy decoding every frame (open, copy raw_image_visible: the
physical floor of any raw pipeline), (b) gonio's whole reduction of the run
(checksums, decode, HDR merge, calibration, geometry, binning: the compiled
pass of gonio.reduction.fused) and (c) the same through the numpy reference
path (pose_samples; once, it is slow). Issue 16's targets: (b) within 2 × (a),
and at least 100 MP/s. Writes benchmarks/results.json (key "reduce").
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import rawpy

from gonio import __version__
from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import Journal
from gonio.reduction.reducer import reduce_run
from gonio.rigs.caldocs import Calibration
from gonio.rigs.rigfile import load_rig

RESULTS = Path(__file__).with_name("results.json")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", default="sim:sphere")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    rig = load_rig(args.rig)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        opt = PlanOptions("merl-grid", stride=(1, 2, 1)) if "sphere" in args.rig else PlanOptions("merl-grid", stride=(12, 12, 24))
        write_plan(make_plan(rig, opt), d / "plan.json")
        acquire(AcquireOptions(rig, str(d / "plan.json"), str(d / "run"), quiet=True))
        files = [d / "run" / e["file"] for e in Journal(d / "run" / "journal.jsonl").read() if e["type"] == "frame"]
        pixels = sum(1 for _ in files) * rig.camera.width * rig.camera.height
        cal = Calibration(tuple(rig.radiometry.sensitivity))

        def decode():
            for f in files:
                with rawpy.imread(str(f)) as r:
                    np.array(r.raw_image_visible, copy=True)

        def reduce():
            # the rig loaded again, as gonio reduce does: the sphere's camera side (rays, hit points, frames of
            # the sample's window) computed once per run is part of the figure
            reduce_run(d / "run", load_rig(args.rig), cal)

        def reduce_numpy():
            from gonio.reduction import fused

            was, fused.AVAILABLE = fused.AVAILABLE, False
            try:
                reduce_run(d / "run", load_rig(args.rig), cal)
            finally:
                fused.AVAILABLE = was

        out = {}
        for name, fn, repeat in (("rawpy decode only", decode, args.repeat), ("gonio reduce", reduce, args.repeat),
                                 ("gonio reduce, numpy path", reduce_numpy, 1)):
            fn()
            best = min(_timed(fn) for _ in range(repeat))
            out[name] = {"seconds": best, "frames_per_s": len(files) / best, "megapixels_per_s": pixels / 1e6 / best}
        for v in out.values():
            v["ratio_to_decode"] = v["seconds"] / out["rawpy decode only"]["seconds"]
        # Peak memory (tracemalloc: Python and numpy allocations) reducing half
        # the poses and all of them: it must not grow with the number of frames.
        import tracemalloc

        poses = sorted({e["pose"] for e in Journal(d / "run" / "journal.jsonl").read() if e["type"] == "frame"})
        memory = {}
        for label, subset in (("half the poses", poses[: len(poses) // 2]), ("all poses", poses)):
            tracemalloc.start()
            reduce_run(d / "run", rig, cal, poses=subset)
            memory[label] = {"poses": len(subset), "peak_mb": tracemalloc.get_traced_memory()[1] / 1e6}
            tracemalloc.stop()
    print(f"{args.rig}: {len(files)} frames, {pixels / 1e6:.1f} MP; best of {args.repeat}")
    for k, v in out.items():
        print(f"  {k:26s} {v['seconds']:7.2f} s  {v['frames_per_s']:7.1f} frames/s  {v['megapixels_per_s']:7.1f} MP/s"
              f"  {v['ratio_to_decode']:5.1f} × decode")
    print("  targets (issue 16): gonio reduce within 2 × decode and at least 100 MP/s")
    for k, v in memory.items():
        print(f"  peak memory, {k} ({v['poses']}): {v['peak_mb']:.0f} MB")
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["reduce"] = {"gonio_version": __version__, "rig": args.rig, "frames": len(files), "megapixels": pixels / 1e6,
                         "cores": os.cpu_count(), "repeat": args.repeat, "rows": out, "memory": memory}
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()
