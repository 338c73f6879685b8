"""gonio fit's wall time on MERL-resolution tables (issue 18's target: one lobe in under 10 s on two cores).

    python benchmarks/bench_fit.py

Fits the analytic tables of the bundled gold (GGX conductor) and plastic (Beckmann dielectric + diffuse), and
a two-lobe GGX conductor; prints a table and records it in benchmarks/results.json (key "fit").
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from gonio import __version__
from gonio.physics.brdf import load_material
from gonio.physics.table import MERL_SHAPE, BRDFTable
from gonio.studies.fit import fit_table, parse_model

RESULTS = Path(__file__).with_name("results.json")


def cases():
    yield "gold-ggx", "ggx-conductor", 1
    yield "plastic-beckmann", "beckmann-dielectric+diffuse", 1
    yield "gold-ggx", "ggx-conductor", 2


def main():
    rows = []
    print("| material | model | lobes | measured bins | starts | evaluations | wall (s) | log RMS |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for mat, model, lobes in cases():
        table = BRDFTable.from_material(load_material(mat), MERL_SHAPE)
        t0 = time.perf_counter()
        r = fit_table(table, parse_model(model, lobes), "log")
        dt = time.perf_counter() - t0
        rows.append({"material": mat, "model": model, "lobes": lobes, "bins": r.n_bins, "starts": r.starts,
                     "evaluations": r.nfev, "wall_s": dt, "log_rms": r.metrics["log_rms"]})
        print(f"| {mat} | {model} | {lobes} | {r.n_bins:,} | {r.starts} | {r.nfev} | {dt:.2f} | "
              f"{r.metrics['log_rms']:.2g} |")
    res = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    res["fit"] = {"gonio_version": __version__, "rows": rows}
    RESULTS.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
