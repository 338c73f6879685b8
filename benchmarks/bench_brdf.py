"""Throughput of BRDF evaluation and of the table paths.

Prints a table and writes the figures to benchmarks/results.json (key
"brdf"). Run from the repository root after installing gonio:

    python benchmarks/bench_brdf.py [--pairs 1000000,10000000] [--repeat 5]

Each figure is the best of --repeat runs (wall clock, time.perf_counter), on
direction pairs drawn uniformly over the upper hemisphere with a fixed seed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from gonio import __version__
from gonio.physics.brdf import GGX, Beckmann, Fresnel, Microfacet
from gonio.physics.geometry import from_half_diff, to_half_diff
from gonio.physics.table import BRDFTable, read_table, write_table

RESULTS = Path(__file__).with_name("results.json")

GOLD = Fresnel("conductor", eta=np.array([0.18, 0.42, 1.37]), k=np.array([3.42, 2.35, 1.77]))
GLASS = Fresnel("dielectric", eta=np.array([1.5, 1.5, 1.5]))
SCHLICK = Fresnel("schlick", f0=np.array([0.9, 0.6, 0.3]))


def hemisphere(n, seed):
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(n, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w[:, 2] = np.abs(w[:, 2])
    return w


def best(fn, repeat):
    fn()  # warm-up: page faults and first-call costs out of the figure
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", default="1000000,10000000",
                    help="direction pairs per evaluation, comma-separated sizes (default 1e6 and 1e7)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per figure; the best is kept (default 5)")
    args = ap.parse_args(argv)
    sizes = [int(float(x)) for x in str(args.pairs).split(",") if x.strip()]
    cases = [
        ("GGX conductor", Microfacet(GGX(0.2, 0.2), GOLD)),
        ("GGX dielectric + diffuse", Microfacet(GGX(0.2, 0.2), GLASS, diffuse=np.array([0.5, 0.2, 0.1]))),
        ("Beckmann conductor", Microfacet(Beckmann(0.2, 0.2), GOLD)),
        ("Beckmann dielectric", Microfacet(Beckmann(0.2, 0.2), GLASS)),
        ("GGX anisotropic Schlick", Microfacet(GGX(0.4, 0.1), SCHLICK)),
        ("GGX conductor + multiple scattering", Microfacet(GGX(0.5, 0.5), GOLD, multiple_scattering=True)),
    ]
    rows = []
    for n in sizes:
        wi64, wo64 = hemisphere(n, 1), hemisphere(n, 2)
        for dtype in (np.float64, np.float32):
            wi, wo = wi64.astype(dtype), wo64.astype(dtype)
            for name, model in cases:
                t = best(lambda m=model, a=wi, b=wo: m.eval(a, b), args.repeat)
                rows.append({"case": name, "dtype": np.dtype(dtype).name, "pairs": n, "seconds": t,
                             "pairs_per_s": n / t})
            del wi, wo
    n = sizes[0]
    wi64, wo64 = hemisphere(n, 1), hemisphere(n, 2)
    t = best(lambda: to_half_diff(wi64, wo64), args.repeat)
    other = [{"case": "to_half_diff", "pairs": n, "seconds": t, "pairs_per_s": n / t}]
    th, _, td, pd = to_half_diff(wi64, wo64)
    t = best(lambda: from_half_diff(th, td, pd), args.repeat)
    other.append({"case": "from_half_diff", "pairs": n, "seconds": t, "pairs_per_s": n / t})
    gold = Microfacet(GGX(0.2, 0.2), GOLD)
    t = best(lambda: BRDFTable.from_material(gold), max(1, args.repeat // 2))
    other.append({"case": "analytic MERL table (1,458,000 bins)", "seconds": t, "pairs_per_s": 1_458_000 / t})
    table = BRDFTable.from_material(gold)
    with tempfile.TemporaryDirectory() as d:
        for ext in (".binary", ".npz", ".csv"):
            p = os.path.join(d, "t" + ext)
            tw = best(lambda p=p: write_table(table, p), 1)
            tr = best(lambda p=p: read_table(p), 1)
            other.append({"case": f"write {ext} (MERL size)", "seconds": tw})
            other.append({"case": f"read {ext} (MERL size)", "seconds": tr})

    print(f"gonio {__version__}, numpy {np.__version__}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; best of {args.repeat}")
    print(f"{'BRDF evaluation':40s} {'pairs':>10s} {'dtype':8s} {'M pairs/s':>10s}")
    for r in rows:
        print(f"{r['case']:40s} {r['pairs']:10,d} {r['dtype']:8s} {r['pairs_per_s'] / 1e6:10.2f}")
    for r in other:
        rate = f"{r['pairs_per_s'] / 1e6:10.2f} M/s" if "pairs_per_s" in r else ""
        print(f"{r['case']:40s} {r['seconds']:8.3f} s {rate}")

    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["brdf"] = {
        "gonio_version": __version__,
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cores": os.cpu_count(),
        "repeat": args.repeat,
        "evaluation": rows,
        "other": other,
    }
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
