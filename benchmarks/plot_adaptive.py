"""The README's plot of adaptive against fixed plans, from bench_adaptive.py's JSON files.

    python benchmarks/plot_adaptive.py adaptive-gonio4.json adaptive-sphere.json -o adaptive-vs-fixed.png

(the README's: docs/adaptive/adaptive-vs-fixed.png, from docs/adaptive/*.json)

One row per rig, one panel per material: the fixed merl-grid plans' filled-table log error against rig time,
each adaptive round's error against the truth, the error it predicted with its stated band, and the target.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402

MATERIALS = ("gold-ggx", "plastic-beckmann", "brushed-aluminium", "white-lambert")
RIGS = {"gonio4": "gonio4 (320 × 240)", "sphere": "sphere (256 × 256)"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("files", nargs="+")
    ap.add_argument("-o", "--output", required=True)
    a = ap.parse_args()
    data = {Path(f).stem.removeprefix("adaptive-"): json.loads(Path(f).read_text()) for f in a.files}
    fig, axes = plt.subplots(len(data), len(MATERIALS), figsize=(14, 3.3 * len(data)), dpi=100, squeeze=False)
    for row, (rig, res) in enumerate(data.items()):
        for col, mat in enumerate(MATERIALS):
            ax = axes[row][col]
            r = res.get(mat)
            if r is None:
                ax.set_visible(False)
                continue
            fx = r["fixed"]
            ax.plot([f["rig_time_s"] for f in fx], [f["filled_log_rms"] for f in fx], "o-", color="tab:blue", ms=4,
                    label="merl-grid (fixed)")
            ad = r["adaptive"]
            t = [x["rig_time_s"] for x in ad]
            p = [x["predicted"] for x in ad]
            ax.errorbar(t, p, yerr=[[x["predicted"] - x["band"][0] for x in ad], [x["band"][1] - x["predicted"] for x in ad]],
                        fmt="none", ecolor="gray", capsize=3, lw=1, label="adaptive: predicted, band")
            ax.plot(t, [x["filled_log_rms"] for x in ad], "s-", color="black", ms=4, label="adaptive: against the truth")
            ax.axhline(r["target"], ls="--", color="tab:red", lw=1, label="target")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())  # the sphere's decade: minor labels overlap
            ax.yaxis.set_minor_formatter(NullFormatter())
            ax.set_title(f"{mat} on {RIGS.get(rig, rig)}", fontsize=9)
            ax.set_xlabel("rig time (s)", fontsize=8)
            if col == 0:
                ax.set_ylabel("filled table's log error", fontsize=8)
            ax.tick_params(labelsize=7)
            if row == 0 and col == 0:
                ax.legend(fontsize=6)
    fig.tight_layout()
    Path(a.output).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.output)


if __name__ == "__main__":
    main()
