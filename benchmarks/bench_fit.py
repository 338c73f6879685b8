"""gonio fit's wall time on MERL-resolution tables (issue 18's target: one lobe in under 10 s on two cores).

    python benchmarks/bench_fit.py
    python benchmarks/bench_fit.py --screen

Fits the analytic tables of the bundled gold (GGX conductor) and plastic (Beckmann dielectric + diffuse), and
a two-lobe GGX conductor; prints a table and records it in benchmarks/results.json (key "fit").

``--screen``: what screening the coarse grid's starts costs in accuracy (decision 0040). Every family, one
lobe and two, fitted to each bundled material's table — exact, and with 5 % log-normal noise on a random
third of the bins — once from the starts screened (``SCREENED_STARTS``) and once from every start; prints the
worst ratio of their costs and the time each took (key "fit_screen").
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from gonio import __version__
from gonio.physics.brdf import load_material
from gonio.physics.table import MERL_SHAPE, BRDFTable
from gonio.studies import fit as fitmod
from gonio.studies.fit import FAMILIES, Family, fit_table, parse_model

RESULTS = Path(__file__).with_name("results.json")


def cases():
    yield "gold-ggx", "ggx-conductor", 1
    yield "plastic-beckmann", "beckmann-dielectric+diffuse", 1
    yield "gold-ggx", "ggx-conductor", 2


def _screen_tables(shape=(30, 30, 60)):
    rng = np.random.default_rng(7)
    for mat in ("gold-ggx", "plastic-beckmann", "white-lambert", "brushed-aluminium"):
        exact = BRDFTable.from_material(load_material(mat), shape)
        yield mat, exact
        noisy = BRDFTable.from_material(load_material(mat), shape)
        drop = rng.random(shape)[..., None] > 1 / 3
        noisy.mean *= np.exp(0.05 * rng.standard_normal(noisy.mean.shape))
        for a in (noisy.count, noisy.sum_w, noisy.sum_w2, noisy.mean):
            a[np.broadcast_to(drop, a.shape)] = 0
        yield mat + " (noisy third)", noisy


def screen():
    rows, worst = [], 1.0
    print("| table | family | lobes | cost, screened / every start | wall screened (s) | wall every (s) |")
    print("|---|---|---:|---:|---:|---:|")
    for name, table in _screen_tables():
        for lobes in (1, 2):
            for f in FAMILIES:
                fam = Family(f.ndf, f.fresnel, f.diffuse, lobes, f.masking)
                out = {}
                for label, k in (("screened", fitmod.SCREENED_STARTS), ("every", 0)):
                    keep, fitmod.SCREENED_STARTS = fitmod.SCREENED_STARTS, k
                    try:
                        t0 = time.perf_counter()
                        r = fit_table(table, fam, "log")
                        out[label] = (r.cost, time.perf_counter() - t0)
                    finally:
                        fitmod.SCREENED_STARTS = keep
                # a cost at the noise floor or at 0 (an exact table of the family): both ends equal within 1e-9
                ratio = (out["screened"][0] + 1e-9) / (out["every"][0] + 1e-9)
                worst = max(worst, ratio)
                rows.append({"table": name, "family": fam.label, "lobes": lobes, "ratio": ratio,
                             "wall_screened_s": out["screened"][1], "wall_every_s": out["every"][1]})
                print(f"| {name} | {fam.label} | {lobes} | {ratio:.6f} | {out['screened'][1]:.2f} | "
                      f"{out['every'][1]:.2f} |", flush=True)
    total = [sum(r[k] for r in rows) for k in ("wall_screened_s", "wall_every_s")]
    print(f"\nworst ratio {worst:.6f}; wall {total[0]:.1f} s screened, {total[1]:.1f} s from every start")
    res = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    res["fit_screen"] = {"gonio_version": __version__, "screened_starts": fitmod.SCREENED_STARTS, "worst": worst,
                         "wall_screened_s": total[0], "wall_every_s": total[1], "rows": rows}
    RESULTS.write_text(json.dumps(res, indent=1) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--screen", action="store_true", help="the accuracy the screening of the starts costs")
    if ap.parse_args().screen:
        return screen()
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
