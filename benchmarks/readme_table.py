"""Render benchmarks/results.json into the README's performance table.

    python benchmarks/readme_table.py      # rewrites the block between the markers
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- perf:begin -->", "<!-- perf:end -->"


def _rate(rows, case, dtype, pairs):
    got = [r["pairs_per_s"] for r in rows if r["case"] == case and r["dtype"] == dtype and r["pairs"] == pairs]
    return got[0] if got else None


def targets(results: dict) -> list[str]:
    """The performance targets (issues 6, 16, 17, 18 and 20) beside the measured figures."""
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
            span = f"{lo / 1e6:.0f}–{hi / 1e6:.0f}" if f"{lo / 1e6:.0f}" != f"{hi / 1e6:.0f}" else f"{hi / 1e6:.0f}"
            rows.append(f"| BRDF evaluation ≥ 150 M RGB evaluations/s (GGX conductor; issue 6) | {span} M/s ({dt}, "
                        f"{' and '.join(f'{n:.0e}' for n in sizes)} pairs) | {'yes' if lo >= 150e6 else 'no'} |")
        ev, ref = b["evaluation"], b.get("reference", [])
        n = max(r["pairs"] for r in ev)
        mi = _rate(ref, "Mitsuba 3 llvm_ad_rgb roughconductor (resident)", "float32", n)
        for dt, need in (("float32", 1.0), ("float64", 1 / 1.5)):
            g = _rate(ev, "GGX conductor", dt, n)
            if g is None:
                continue
            if mi is None:
                rows.append(f"| BRDF evaluation (GGX conductor, {dt}) beside Mitsuba 3 | {g / 1e6:.0f} M/s at {n:.0e} "
                            "pairs; Mitsuba not installed in this run | — |")
                continue
            what = "at least Mitsuba 3's" if need == 1.0 else "within 1.5 × of Mitsuba 3's"
            rows.append(f"| BRDF evaluation {what} `roughconductor` (GGX conductor, {dt}, {n:.0e} pairs, same run) | "
                        f"{g / 1e6:.0f} M/s against {mi / 1e6:.0f} M/s ({g / mi:.2f} ×); the kernel is arithmetic-bound "
                        f"(decision 0028) | {'yes' if g >= need * mi else 'no'} |")
    r = results.get("reduce")
    if r:
        rows_ = r["rows"]
        red, dec = rows_["gonio reduce"], rows_["rawpy decode only"]
        ratio = red["seconds"] / dec["seconds"]
        rows.append(f"| reduction ≤ 2 × rawpy's decode-only time ({r['rig']}, {r['frames']} frames) | {ratio:.1f} × "
                    f"({red['seconds']:.2f} s against {dec['seconds']:.2f} s; checksums, decode and the table's fixed "
                    f"costs leave no room on two cores, decision 0029) | {'yes' if ratio <= 2 else 'no'} |")
        rows.append(f"| reduction ≥ 100 MP/s on two cores | {red['megapixels_per_s']:.1f} MP/s (the rig loaded afresh in "
                    f"each run, as gonio reduce does; its camera side is computed once per run) | "
                    f"{'yes' if red['megapixels_per_s'] >= 100 else 'no'} |")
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
    f = results.get("fly")
    if f:  # issue 17: a fly plan's exposure fraction (the cheapest of the benchmark's fly plans that meets it)
        for rig, need in (("sim:gonio4", 0.5), ("sim:sphere", 0.9)):
            fly = [r for r in f["rows"] if r["rig"] == rig and r["plan"].startswith("fly")]
            if not fly:
                continue
            meet = [r for r in fly if r["exposure_fraction"] >= need]
            best = min(meet, key=lambda r: r["rig_time_s"]) if meet else max(fly, key=lambda r: r["exposure_fraction"])
            half = [r for r in fly if r["plan"] == "fly 8,8,16, blur 0.5°"]
            at = f"; {100 * half[0]['exposure_fraction']:.1f} % at 0.5°" if half and half[0] is not best else ""
            rows.append(f"| fly plan ≥ {100 * need:.0f} % of rig time exposing ({rig}; issue 17) | "
                        f"{100 * best['exposure_fraction']:.1f} % ({best['plan']}, {best['rig_time_s']:,.0f} s of rig "
                        f"time{at}; benchmarks/bench_fly.py) | {'yes' if meet else 'no'} |")
        rows.append("| fly: ≥ 5 × less rig time than the best stop-and-go plan at equal filled-table log error "
                    "(sim:gonio4; issue 17) | fly's best is 329 s for 0.087 against stop-and-go's 198 s for 0.068; a "
                    "sweep's ramps, move and traverse bound it at about stop-and-go's time (*What accuracy costs*); "
                    "on sim:sphere fly fills a better table in 3.6 × less rig time than its densest stop-and-go plan "
                    "| no |")
    fit = results.get("fit")
    if fit:  # issue 18: a fit of a MERL-resolution table with one lobe in under 10 s
        one = [r for r in fit["rows"] if r["lobes"] == 1]
        two = [r for r in fit["rows"] if r["lobes"] == 2]
        worst = max(r["wall_s"] for r in one)
        rows.append("| gonio fit of a MERL-resolution table, one lobe, < 10 s on two cores (issue 18) | "
                    + ", ".join(f"{r['wall_s']:.1f} s ({r['material']}, {r['model']}, {r['bins']:,} bins)" for r in one)
                    + ("; two lobes " + ", ".join(f"{r['wall_s']:.1f} s" for r in two) if two else "")
                    + f" (benchmarks/bench_fit.py) | {'yes' if worst < 10 else 'no'} |")
    rows += _adaptive_targets(results.get("adaptive", {}))
    return rows


def _adaptive_targets(ad: dict) -> list[str]:
    """Issue 20's targets, from benchmarks/bench_adaptive.py's files (docs/adaptive/adaptive-<rig>.json)."""
    rows = []
    gold = ad.get("gonio4", {}).get("gold-ggx")
    if gold:
        hit = next((r for r in gold["adaptive"] if r["filled_log_rms"] <= gold["target"]), None)
        got = (f"{hit['rig_time_s']:.0f} s ({hit['filled_log_rms']:.4f})" if hit else
               f"not reached in {gold['adaptive'][-1]['rig_time_s']:.0f} s ({gold['adaptive'][-1]['filled_log_rms']:.4f})")
        rows.append(f"| adaptive reaches the best fixed plan's 30-minute filled-table log error ({gold['target']:.4f}) in "
                    f"≤ 10 min (gonio4 test rig, gold-ggx; issue 20) | {got}; benchmarks/bench_adaptive.py | "
                    f"{'yes' if hit and hit['rig_time_s'] <= 600 else 'no'} |")
    lam = ad.get("gonio4", {}).get("white-lambert")
    if lam:
        last = lam["adaptive"][-1]
        rows.append(f"| adaptive on white-lambert stops early, a few minutes (gonio4 test rig; issue 20) | after "
                    f"{len(lam['adaptive'])} rounds, {last['rig_time_s']:.0f} s ({lam['stopped']}) | "
                    f"{'yes' if last['rig_time_s'] <= 300 else 'no'} |")
    rounds = [r for res in ad.values() for m in res.values() for r in m["adaptive"]]
    if rounds:
        inside = sum(r["band"][0] <= r["filled_log_rms"] <= r["band"][1] for r in rounds)
        rows.append(f"| adaptive: the error against the truth inside the stated band, every bundled material (both test "
                    f"rigs; issue 20) | {inside} of {len(rounds)} rounds | {'yes' if inside == len(rounds) else 'no'} |")
    return rows


def render(results: dict) -> str:
    b = results["brdf"]
    lines = ["Targets (issues 6, 16, 17, 18 and 20) beside the measured figures:", "", *targets(results), "",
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
    if b.get("reference"):
        lines += ["", "The GGX conductor beside the kernel alone, the numpy reference path and Mitsuba 3 (same pairs, same "
                  "run; Mitsuba resident: its arrays already in Dr.Jit; numpy in/out: copies both ways, gonio's contract):",
                  "", "| case | dtype | pairs | M pairs/s |", "|---|---|---:|---:|"]
        for r in b["reference"]:
            lines.append(f"| {r['case']} | {r['dtype']} | {r['pairs']:,} | {r['pairs_per_s'] / 1e6:.1f} |")
    lines += ["", "| operation | seconds | rate |", "|---|---:|---:|"]
    for r in b["other"]:
        rate = f"{r['pairs_per_s'] / 1e6:.2f} M/s" if "pairs_per_s" in r else ""
        lines.append(f"| {r['case']} | {r['seconds']:.3f} | {rate} |")
    if "render" in results:
        r = results["render"]
        lines += ["", f"Simulated camera, one frame at the home pose, best of {r['repeat']} "
                  f"(noisy: {', '.join(r['noisy_effects'])}; whole: the whole-frame path kept for the tests, window: "
                  "the sample's pixels only, decision 0027):", "",
                  "| rig | scene | path | sensor MP | rendered MP | ms, same pose | ms, new pose |",
                  "|---|---|---|---:|---:|---:|---:|"]
        for row in r["rows"]:
            if "ms_same_pose" in row:
                lines.append(f"| {row['rig']} | {row['scene']} | {row['path']} | {row['sensor_mp']:.2f} | "
                             f"{row['window_mp']:.2f} | {row['ms_same_pose']:.0f} | {row['ms_new_pose']:.0f} |")
    if "reduce" in results:
        r = results["reduce"]
        lines += ["", f"Reducer on a {r['rig']} run ({r['frames']} frames, {r['megapixels']:.1f} MP), best of {r['repeat']}:",
                  "", "| step | seconds | frames/s | MP/s | × decode |", "|---|---:|---:|---:|---:|"]
        for name, v in r["rows"].items():
            lines.append(f"| {name} | {v['seconds']:.2f} | {v['frames_per_s']:.1f} | {v['megapixels_per_s']:.1f} | "
                         f"{v.get('ratio_to_decode', v['seconds'] / r['rows']['rawpy decode only']['seconds']):.1f} |")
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
    results["adaptive"] = {p.stem.removeprefix("adaptive-"): json.loads(p.read_text())
                           for p in sorted((ROOT / "docs" / "adaptive").glob("adaptive-*.json"))}
    readme = ROOT / "README.md"
    text = readme.read_text()
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    readme.write_text(text[:a] + "\n" + render(results) + "\n" + text[b:])
    print(f"updated {readme}")


if __name__ == "__main__":
    main()
