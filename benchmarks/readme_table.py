"""Render benchmarks/results.json into the README's performance table.

    python benchmarks/readme_table.py      # rewrites the block between the markers
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- perf:begin -->", "<!-- perf:end -->"


def render(results: dict) -> str:
    b = results["brdf"]
    lines = [
        f"BRDF evaluation, {b['evaluation'][0]['pairs']:,} direction pairs (RGB per pair), best of {b['repeat']}, "
        f"{b['cores']} cores, numpy {b['numpy']}:",
        "",
        "| model | float64, M pairs/s | float32, M pairs/s |",
        "|---|---:|---:|",
    ]
    by = {}
    for r in b["evaluation"]:
        by.setdefault(r["case"], {})[r["dtype"]] = r["pairs_per_s"] / 1e6
    for case, d in by.items():
        lines.append(f"| {case} | {d.get('float64', float('nan')):.2f} | {d.get('float32', float('nan')):.2f} |")
    lines += ["", "| operation | seconds | rate |", "|---|---:|---:|"]
    for r in b["other"]:
        rate = f"{r['pairs_per_s'] / 1e6:.2f} M/s" if "pairs_per_s" in r else ""
        lines.append(f"| {r['case']} | {r['seconds']:.3f} | {rate} |")
    if "render" in results:
        r = results["render"]
        lines += ["", f"Simulated camera, one frame at the home pose, best of {r['repeat']} "
                  f"(noisy: {', '.join(r['noisy_effects'])}):", "",
                  "| rig | scene | megapixels | s per frame | MP/s |", "|---|---|---:|---:|---:|"]
        for row in r["rows"]:
            lines.append(f"| {row['rig']} | {row['scene']} | {row['megapixels']:.3f} | {row['seconds']:.4f} | "
                         f"{row['megapixels_per_s']:.2f} |")
    if "reduce" in results:
        r = results["reduce"]
        lines += ["", f"Reducer on a {r['rig']} run ({r['frames']} frames, {r['megapixels']:.1f} MP), best of {r['repeat']}:",
                  "", "| step | seconds | frames/s | MP/s |", "|---|---:|---:|---:|"]
        for name, v in r["rows"].items():
            lines.append(f"| {name} | {v['seconds']:.2f} | {v['frames_per_s']:.1f} | {v['megapixels_per_s']:.1f} |")
    if "plan" in results:
        lines += ["", "Bundled example plans (`gonio plan --rig RIG ARGS`; rig time on the simulated rig's clock):", "",
                  "| rig | args | poses | frames | rig time | moving | settling | exposing | read-out | "
                  "exposure fraction | scheme order | planned in |",
                  "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in results["plan"]["rows"]:
            e = r["estimate"]
            lines.append(
                f"| {r['rig']} | `{r['args']}` | {r['poses']:,} | {r['frames']:,} | {e['total_s']:.0f} s | "
                f"{e['moving_s']:.0f} s | {e['settling_s']:.0f} s | {e['exposing_s']:.0f} s | {e['readout_s']:.0f} s | "
                f"{100 * e['exposure_fraction']:.1f} % | {r['unordered_total_s']:.0f} s | {r['plan_seconds']:.2f} s |")
    return "\n".join(lines)


def main():
    results = json.loads((ROOT / "benchmarks" / "results.json").read_text())
    readme = ROOT / "README.md"
    text = readme.read_text()
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    readme.write_text(text[:a] + "\n" + render(results) + "\n" + text[b:])
    print(f"updated {readme}")


if __name__ == "__main__":
    main()
