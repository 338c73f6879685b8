"""What accuracy costs in time: a sweep of plans measured on the simulated rig.

For each setting — a scheme at a density level (``vndf-warped`` with the
study's own material as the NDF it follows: what a pilot's fitted model would
give at best, issue 20), the densest level with
more exposures per bracket or another SNR target, or a fly scan of the
densest grid at several blur limits — the study plans, acquires
on the simulated rig with the scene's noise (shot and read noise at least),
reduces with a white-reference calibration measured once, and compares with
the true material. Each row records the scheme and settings, poses, frames,
the rig time split into moving, settling, exposing and read-out, the compute
time of the simulation and of the reduction apart, the coverage of the bins
above the horizon, the cosine-weighted RMS and log error against the material
at the bin centres, and, per scheme, the fitted slope of log error against log
rig time. Outputs: tradeoff.csv, tradeoff.md and two PNG plots (error against
rig time on log–log axes with the Pareto front marked; coverage against rig
time).
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan, prior_ndf, vndf_shape
from gonio.base.errors import InputError
from gonio.calibration.white import measure_white_reference
from gonio.physics.brdf import load_material
from gonio.physics.brdf.material import read_material_file, resolve_material
from gonio.physics.table import fill_nearest
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import reduce_run
from gonio.rigs.kinematics import Sphere
from gonio.rigs.rigfile import RigFile
from gonio.rigs.scenes import scene_variant
from gonio.studies.compare import compare, material_table

__all__ = ["settings_for", "run_tradeoff", "pareto", "measured_and_filled"]

COLUMNS = ["id", "scheme", "settings", "poses", "frames", "rig_time_s", "moving_s", "settling_s", "exposing_s",
           "readout_s", "simulation_s", "reduction_s", "coverage", "coverage_green", "cosine_rms", "log_rms",
           "filled_cosine_rms", "filled_log_rms", "predicted_log_rms", "band_low", "band_high",
           "slope_log_error_vs_log_rig_time", "pareto"]


def settings_for(sphere: bool, quick: bool, material: str | None = None) -> list[tuple[str, PlanOptions]]:
    """(label, options) of the sweep: six density levels per scheme, then the
    second-densest merl-grid level with 2 and 3 frames per exposure and with
    SNR targets of 10 and 40 (the default is 20)."""
    out = []
    if sphere:
        # One frame holds a θd slice: density is the number of slices, and a
        # random scheme needs only as many targets as slices to choose them.
        strides = [(1, s, 1) for s in ((30, 20, 15, 12, 10, 8) if quick else (12, 8, 6, 4, 2, 1))]
        samples = (3, 4, 6, 8, 10, 12) if quick else (8, 12, 16, 24, 32, 48)
    else:
        strides = ([(s, s, 2 * s) for s in (45, 30, 24, 20, 18, 15)] if quick
                   else [(s, s, 2 * s) for s in (30, 18, 12, 9, 6, 4)])
        samples = (8, 16, 24, 32, 48, 64) if quick else (50, 100, 200, 400, 800, 1600)
    for st in strides:
        out.append((f"stride {st[0]},{st[1]},{st[2]}", PlanOptions("merl-grid", stride=st)))
    for scheme in ("uniform", "specular-dense"):
        for n in samples:
            out.append((f"samples {n}", PlanOptions(scheme, samples=n)))
    if material is not None:
        # the targets follow the material's NDF (from its retro-reflection); the brackets keep the generic prior,
        # as every other setting's do
        path = resolve_material(material)
        ndf = prior_ndf(load_material(read_material_file(path), name=str(path)))
        shapes = set()
        # on the sphere a pose is a θd slice that the warped grid's targets share: four times the samples give
        # about the other schemes' slices; a level whose grid repeats a smaller one's is left out
        for n in (tuple(4 * x for x in samples) if sphere else samples):
            if vndf_shape(n) in shapes:
                continue
            shapes.add(vndf_shape(n))
            out.append((f"samples {n}, NDF of {Path(str(material)).stem}",
                        PlanOptions("vndf-warped", samples=n, ndf=ndf)))
    # Exposures and SNR are swept at the second-densest grid (the densest
    # would double the sweep's time for the same comparison).
    st = strides[-2]
    base = PlanOptions("merl-grid", stride=st)
    name = ",".join(map(str, st))
    for r in (2, 3):
        out.append((f"stride {name}, {r} frames per exposure", replace(base, repeats=r)))
    for snr in (10.0, 40.0):
        out.append((f"stride {name}, SNR {snr:g}", replace(base, snr=snr)))
    # The fly axis (gonio.acquisition.fly): the densest grid's targets swept at several blur limits; the
    # blur sets the frames' spacing, so it is the density knob of a fly scan
    fly_st = strides[-1]
    for blur in ((4.0, 2.0) if quick else (4.0, 2.0, 1.0, 0.5)):
        out.append((f"fly, stride {','.join(map(str, fly_st))}, blur {blur:g} deg",
                    PlanOptions("merl-grid", stride=fly_st, fly=True, max_blur=blur)))
    return out


def measured_and_filled(table, ref) -> tuple[dict, dict]:
    """The comparison with ``ref`` of the measured bins, and of the table with its holes filled from the nearest
    measured bin (the error that density buys)."""
    filled = table.copy()
    vals, mask = fill_nearest(table)
    filled.mean[mask] = vals[mask]
    filled.count[mask] = 1
    return compare(table, ref), compare(filled, ref)


def pareto(rig_time, error) -> np.ndarray:
    """Mask of the settings no other setting beats in both rig time and error."""
    t, e = np.asarray(rig_time, float), np.asarray(error, float)
    keep = np.ones(len(t), dtype=bool)
    for i in range(len(t)):
        keep[i] = not np.any((t <= t[i]) & (e <= e[i]) & ((t < t[i]) | (e < e[i])))
    return keep


def _slope(x, y) -> float:
    x, y = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2 or np.ptp(x[ok]) == 0:
        return math.nan
    return float(np.polyfit(x[ok], y[ok], 1)[0])


def run_tradeoff(rig: RigFile, material: str, out: Path, quick: bool = False, keep_runs: bool = False,
                 progress: bool = True, adaptive=None) -> list[dict]:
    """The sweep (module docstring). ``adaptive``: the adaptive acquisition's settings (an AdaptiveOptions);
    None: no target, the longest plan's rig time for its budget, the model chosen on the pilot."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise InputError(str(out), "already exists and is not empty; choose a new --out")
    if rig.backend != "sim" or rig.scene is None:
        raise InputError(rig.spec, "the trade-off study runs on a simulated rig (sim:sphere, sim:gonio4)")
    mpath = resolve_material(material)
    truth = load_material(read_material_file(mpath), name=str(mpath))
    out.mkdir(parents=True, exist_ok=True)
    # the rig's default scene (sensor, light, effects; shot and read noise at least) with the study's material
    scene = scene_variant(rig.scene, out / "scene.toml", mpath, noise=True)
    cal = measure_white_reference(rig, 0.98, out / "calibration.json", scene=str(scene))
    noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    ref = None
    settings = settings_for(isinstance(rig.model, Sphere), quick, str(mpath))
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        bar = tqdm(total=len(settings), unit="setting", desc="tradeoff", file=sys.stderr, disable=None)
    rows = []
    try:
        for n, (label, opt) in enumerate(settings):
            rid = f"{n:02d}"
            plan = make_plan(rig, opt)
            if not plan["poses"]:
                continue
            write_plan(plan, out / f"plan-{rid}.json")
            run = out / "runs" / rid
            t0 = time.perf_counter()
            acquire(AcquireOptions(rig, str(out / f"plan-{rid}.json"), str(run), scene=str(scene), quiet=True))
            t_sim = time.perf_counter() - t0
            t0 = time.perf_counter()
            table, rep = reduce_run(run, rig, cal, noise)
            t_red = time.perf_counter() - t0
            if ref is None:
                ref = material_table(truth, table.shape)
            m, mf = measured_and_filled(table, ref)
            manifest = json.loads((run / "manifest.json").read_text())
            rig_time = manifest["ended"]["rig_time_s"] - manifest["sessions"][0]["started"]["rig_time_s"]
            e = plan["estimate"]
            extra = rig_time - e["total_s"]  # adaptive exposures: their exposure and read-out
            rows.append({
                "id": rid, "scheme": f"{opt.scheme} fly" if opt.fly else opt.scheme, "settings": label, "poses": e["poses"], "frames": rep["frames"],
                "rig_time_s": rig_time, "moving_s": e["moving_s"], "settling_s": e["settling_s"],
                "exposing_s": e["exposing_s"] + max(0.0, extra - (rep["frames"] - e["frames"]) * rig.readout_s),
                "readout_s": rep["frames"] * rig.readout_s, "simulation_s": t_sim, "reduction_s": t_red,
                "coverage": m["coverage"], "coverage_green": m["coverage_per_channel"][1],
                "cosine_rms": m.get("cosine_rms", math.nan), "log_rms": m.get("log_rms", math.nan),
                "filled_cosine_rms": mf.get("cosine_rms", math.nan), "filled_log_rms": mf.get("log_rms", math.nan),
            })
            if not keep_runs:
                shutil.rmtree(run / "frames")
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    density = [r for r in rows if "frames per exposure" not in r["settings"] and "SNR" not in r["settings"]]
    for scheme in ("merl-grid", "uniform", "specular-dense", "vndf-warped"):
        rs = [r for r in density if r["scheme"] == scheme]
        slope = _slope([r["rig_time_s"] for r in rs], [r["filled_log_rms"] for r in rs])
        for r in rs:
            r["slope_log_error_vs_log_rig_time"] = slope
    rows += _adaptive_rows(rig, out, scene, ref, truth, max(r["rig_time_s"] for r in rows), keep_runs, len(rows),
                           adaptive)
    for r in rows:
        r.setdefault("slope_log_error_vs_log_rig_time", math.nan)
        for key in ("predicted_log_rms", "band_low", "band_high"):
            r.setdefault(key, math.nan)
    front = pareto([r["rig_time_s"] for r in rows], [r["filled_log_rms"] for r in rows])
    for r, f in zip(rows, front):
        r["pareto"] = bool(f)
    _write_outputs(rows, out, rig.spec, Path(mpath).stem)
    return rows


def _adaptive_rows(rig: RigFile, out: Path, scene: Path, ref, truth, budget_s: float, keep_runs: bool,
                   first_id: int, opt=None) -> list[dict]:
    """An adaptive acquisition (gonio.studies.adaptiverun) with the rig time of the sweep's longest plan for its
    budget and no target: a row per round, at the rig time, frames and compute spent up to it (simulation:
    acquiring; reduction: reducing, fitting and choosing), its filled table's error against the truth beside
    the error it predicted and the band it stated."""
    from gonio.studies.adaptiverun import AdaptiveOptions, run_adaptive

    rows: list[dict] = []
    totals = {"poses": 0, "frames": 0, "moving_s": 0.0, "settling_s": 0.0, "exposing_s": 0.0, "readout_s": 0.0,
              "simulation_s": 0.0, "reduction_s": 0.0}

    def on_round(k, table, rec):
        ref_ = ref if ref is not None else material_table(truth, table.shape)
        m, mf = measured_and_filled(table, ref_)
        plan = json.loads((out / "adaptive" / f"round-{k:02d}" / "plan.json").read_text())
        e = plan["estimate"]
        totals["poses"] += e["poses"]
        totals["frames"] += rec["measured"]["frames"]
        readout = rec["measured"]["frames"] * rig.readout_s
        for key in ("moving_s", "settling_s"):
            totals[key] += e[key]
        totals["readout_s"] += readout
        # what the engine's adaptive exposures added is exposure, as in the fixed rows
        totals["exposing_s"] += rec["measured"]["rig_time_s"] - e["moving_s"] - e["settling_s"] - readout
        totals["simulation_s"] += rec["measured"].get("acquire_wall_s", math.nan)
        totals["reduction_s"] += (rec["measured"].get("reduce_wall_s", math.nan) + rec["planned"].get("wall_s", 0.0)
                                  + rec["fitted"].get("wall_s", math.nan))
        f = rec["fitted"]
        rows.append({
            "id": f"{first_id + k:02d}", "scheme": "adaptive", "settings": f"round {k} ({f['family']})",
            **totals, "rig_time_s": rec["spent_s"], "coverage": m["coverage"], "coverage_green": m["coverage_per_channel"][1],
            "cosine_rms": m.get("cosine_rms", math.nan), "log_rms": m.get("log_rms", math.nan),
            "filled_cosine_rms": mf.get("cosine_rms", math.nan), "filled_log_rms": mf.get("log_rms", math.nan),
            "predicted_log_rms": f["predicted"], "band_low": f["band"][0], "band_high": f["band"][1]})

    run_adaptive(rig, out / "adaptive", opt or AdaptiveOptions(0.0, budget_s=budget_s), scene=str(scene),
                 calibration=(str(out / "calibration.json"),), on_round=on_round)
    if not keep_runs:
        for frames in (out / "adaptive").glob("round-*/run/frames"):
            shutil.rmtree(frames)
    return rows


def _write_outputs(rows, out: Path, rig_spec: str, material: str) -> None:
    with open(out / "tradeoff.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in COLUMNS})
    lines = [f"# Trade-off study: {material} on {rig_spec}", "",
             "Rig time on the simulated rig's clock; compute time in wall seconds on this machine. Errors against "
             "the material at the bin centres (cosine-weighted RMS, Ngan 2005; log error, Löw 2012), over the "
             "measured bins and over the whole table with its holes filled from the nearest measured bin (the "
             "error of the table as a BRDF — what density buys). Coverage: bins above the horizon measured in all "
             "channels (green alone in brackets). Slope: of log filled error against log rig time, per scheme. "
             "★: on the Pareto front of rig time against filled log error. Adaptive: one row per round, at the rig "
             "time, frames and compute spent up to it (simulation: acquiring; reduction: reducing, fitting and "
             "choosing), with the error the round predicted and its stated band (decision 0036).", "",
             "| | scheme | settings | poses | frames | rig time (s) | moving | settling | exposing | read-out | "
             "simulation (s) | reduction (s) | coverage | log error, measured | cosine RMS, filled | "
             "log error, filled | predicted (band) | slope |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(
            f"| {'★' if r['pareto'] else ''} | {r['scheme']} | {r['settings']} | {r['poses']} | {r['frames']} | "
            f"{r['rig_time_s']:.0f} | {r['moving_s']:.0f} | {r['settling_s']:.0f} | {r['exposing_s']:.0f} | "
            f"{r['readout_s']:.0f} | {r['simulation_s']:.2f} | {r['reduction_s']:.2f} | "
            f"{100 * r['coverage']:.2f} % ({100 * r['coverage_green']:.1f} %) | {r['log_rms']:.4g} | "
            f"{r['filled_cosine_rms']:.4g} | {r['filled_log_rms']:.4g} | "
            + (f"{r['predicted_log_rms']:.4g} ({r['band_low']:.4g}–{r['band_high']:.4g})" if r["scheme"] == "adaptive"
               else "") + f" | {r['slope_log_error_vs_log_rig_time']:.2f} |")
    (out / "tradeoff.md").write_text("\n".join(lines) + "\n")
    _plots(rows, out, f"{material} on {rig_spec}")


def _plots(rows, out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"merl-grid": "tab:blue", "uniform": "tab:orange", "specular-dense": "tab:green",
               "vndf-warped": "tab:purple", "merl-grid fly": "tab:red", "adaptive": "black"}
    for key, ylabel, name, log in (("filled_log_rms", "log error of the filled table (Löw 2012)",
                                    "error_vs_rig_time.png", True),
                                   ("coverage_green", "coverage of bins above the horizon (green)",
                                    "coverage_vs_rig_time.png", False)):
        fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
        for scheme, c in colours.items():
            rs = sorted((r for r in rows if r["scheme"] == scheme and "frames per exposure" not in r["settings"]
                         and "SNR" not in r["settings"]), key=lambda r: r["rig_time_s"])
            if rs:
                ax.plot([r["rig_time_s"] for r in rs], [r[key] for r in rs], "o-", color=c, label=scheme, ms=4)
        other = [r for r in rows if "frames per exposure" in r["settings"] or "SNR" in r["settings"]]
        if other:
            ax.plot([r["rig_time_s"] for r in other], [r[key] for r in other], "s", color="tab:gray", ms=5,
                    label="merl-grid, more exposures / other SNR")
        ad = sorted((r for r in rows if r["scheme"] == "adaptive"), key=lambda r: r["rig_time_s"])
        if key == "filled_log_rms" and ad:
            t = [r["rig_time_s"] for r in ad]
            lo = [r["predicted_log_rms"] - r["band_low"] for r in ad]
            hi = [r["band_high"] - r["predicted_log_rms"] for r in ad]
            ax.errorbar(t, [r["predicted_log_rms"] for r in ad], yerr=[lo, hi], fmt="none", ecolor="gray", capsize=3,
                        lw=1, label="adaptive: predicted error and stated band")
        if key == "filled_log_rms":
            front = sorted((r for r in rows if r["pareto"]), key=lambda r: r["rig_time_s"])
            ax.plot([r["rig_time_s"] for r in front], [r[key] for r in front], "--", color="black", lw=1,
                    label="Pareto front")
            ax.set_yscale("log")
        ax.set_xscale("log")
        ax.set_xlabel("rig time (s, simulated clock)")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / name)
        plt.close(fig)
