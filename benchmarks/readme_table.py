"""Render benchmarks/results.json into the README's performance table.

    python benchmarks/readme_table.py      # rewrites the block between the markers
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- perf:begin -->", "<!-- perf:end -->"


def targets(results: dict) -> list[str]:
    """The performance targets of issue 6 beside the measured figures."""
    rows = ["| target | measured | met |", "|---|---|---|"]
    b = results.get("brdf")
    if b:
        gold = [r for r in b["evaluation"] if r["case"] == "GGX conductor"] or b["evaluation"]
        for dt in ("float32", "float64"):
            g = [r for r in gold if r["dtype"] == dt]
            if not g:
                continue
            lo, hi = min(r["pairs_per_s"] for r in g), max(r["pairs_per_s"] for r in g)
            sizes = sorted({r["pairs"] for r in g})
            span = f"{lo / 1e6:.0f}–{hi / 1e6:.0f}" if len(sizes) > 1 else f"{hi / 1e6:.0f}"
            rows.append(f"| BRDF evaluation ≥ 150 M RGB evaluations/s (GGX conductor) | {span} M/s ({dt}, "
                        f"{' and '.join(f'{n:.0e}' for n in sizes)} pairs) | {'yes' if lo >= 150e6 else 'no'} |")
    r = results.get("reduce")
    if r:
        ratio = r["rows"]["gonio reduce"]["seconds"] / r["rows"]["rawpy decode only"]["seconds"]
        rows.append(f"| reduction ≤ 2 × rawpy's decode-only time | {ratio:.0f} × | {'yes' if ratio <= 2 else 'no'} |")
        m = r.get("memory")
        if m:
            half, full = m["half the poses"], m["all poses"]
            grows = full["peak_mb"] > 1.25 * half["peak_mb"]
            rows.append(f"| reducer memory does not grow with the frames | peak {half['peak_mb']:.0f} MB for "
                        f"{half['poses']} poses, {full['peak_mb']:.0f} MB for {full['poses']} | {'no' if grows else 'yes'} |")
    p = results.get("plan")
    if p:
        for row in p["rows"]:
            if "stride 8,8,16" in row["args"] or "stride 1,1,1" in row["args"]:
                e = row["estimate"]
                per_pose_move = (e["moving_s"] + e["settling_s"]) / max(1, e["poses"])
                per_pose_exp = e["exposing_s"] / max(1, e["poses"])
                bound = e.get("exposure_fraction_bound")
                why = "" if e["exposure_fraction"] >= 0.8 else (
                    f"; per pose {per_pose_move:.2f} s of moving and settling against {per_pose_exp:.2f} s of "
                    "exposure" + (f"; no order can exceed {100 * bound:.1f} % on this rig (the shortest move into "
                                  "each pose, summed, bounds the motion): its axes' acceleration and settling "
                                  "forbid 80 %" if bound is not None and bound < 0.8 else ""))
                rows.append(f"| exposure fraction ≥ 80 % ({row['rig']} {row['args']}) | "
                            f"{100 * e['exposure_fraction']:.1f} %{why} | {'yes' if e['exposure_fraction'] >= 0.8 else 'no'} |")
    return rows


def render(results: dict) -> str:
    b = results["brdf"]
    lines = ["Targets (issue 6) beside the measured figures:", "", *targets(results), "",
        f"BRDF evaluation (RGB per pair), best of {b['repeat']}, {b['cores']} cores, numpy {b['numpy']}:",
        "",
        "| model | pairs | float64, M pairs/s | float32, M pairs/s |",
        "|---|---:|---:|---:|",
    ]
    by = {}
    for r in b["evaluation"]:
        by.setdefault((r["case"], r["pairs"]), {})[r["dtype"]] = r["pairs_per_s"] / 1e6
    for (case, n), d in by.items():
        lines.append(f"| {case} | {n:,} | {d.get('float64', float('nan')):.2f} | {d.get('float32', float('nan')):.2f} |")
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
