"""The main job on the built-in simulated rig: plan → white reference →
acquire → reduce → export → compare with the scene's true material, with
the rig time and the compute time each step cost."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from drivers.raw import read_raw
from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import read_manifest, run_frames
from gonio.base.errors import InputError
from gonio.calibration.white import measure_white_reference
from gonio.physics.table import MERL_SHAPE, write_table
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import pose_samples, reduce_run
from gonio.rigs.kinematics import Sphere
from gonio.rigs.rigfile import RigFile
from gonio.rigs.scenes import scene_material
from gonio.studies.compare import bin_centres, compare, material_table, report_lines

__all__ = ["run_demo", "truth_as_measured"]


def _slices_png(table, material, path: Path, title: str) -> None:
    """BRDF against θh in three measured θd slices near 10°, 30° and 60°, with
    φd within ±15° of 90°: measured bins (green, ±2 standard errors) over the
    material at the bin centres (φd = 90°)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nh, nd, nphi = table.shape
    th, _, _ = bin_centres(table.shape)
    thd = np.degrees(th[:, 0, 0])
    truth = material_table(material, table.shape)[..., 1]
    se = table.std_error()[..., 1]
    meas = table.measured[..., 1] & (table.mean[..., 1] > 0)
    k0, dk = nphi // 2, max(1, nphi // 12)
    ks = slice(k0 - dk, k0 + dk + 1)
    filled_j = np.nonzero(meas[:, :, ks].any(axis=(0, 2)))[0]
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for deg, colour in ((10, "tab:blue"), (30, "tab:orange"), (60, "tab:red")):
        if filled_j.size == 0:
            break
        j = int(filled_j[np.argmin(np.abs(filled_j - deg / 90 * nd))])
        td = (j + 0.5) * 90 / nd
        ax.plot(thd, truth[:, j, k0], "-", color=colour, lw=1, label=f"truth, θd = {td:.1f}°")
        ii, kk = np.nonzero(meas[:, j, ks])
        kk = kk + k0 - dk
        ax.errorbar(thd[ii], table.mean[ii, j, kk, 1], yerr=2 * se[ii, j, kk], fmt="o", ms=2.5, color=colour,
                    alpha=0.6, label=f"measured, θd = {td:.1f}°, |φd − 90°| ≤ {dk * 180 / nphi:.0f}°")
    ax.set_yscale("log")
    ax.set_xlabel("θh (degrees)")
    ax.set_ylabel("BRDF, green (1/sr)")
    ax.set_title(title)
    ax.legend(fontsize=6.5, ncol=1)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def truth_as_measured(run: Path, rig, material, cal, noise) -> tuple[np.ndarray, np.ndarray]:
    """The true material averaged over exactly the pixels the reducer put in
    each bin (the simulator's ground truth for a run): (values, bins present)."""
    sums = np.zeros(MERL_SHAPE + (3,))
    counts = np.zeros(MERL_SHAPE + (3,))
    by_pose, _ = run_frames(run)
    for p in sorted(by_pose):
        frames = [read_raw(run / e["file"]) for e in by_pose[p]]
        s = pose_samples(rig, frames, cal, noise)
        g, mask = s["geometry"], s["mask"]
        f = material.eval(g.wi[mask], g.wo[mask])[np.arange(s["channel"].size), s["channel"]]
        i, j, k = s["index"]
        np.add.at(sums, (i, j, k, s["channel"]), f)
        np.add.at(counts, (i, j, k, s["channel"]), 1)
    has = counts > 0
    return np.where(has, sums / np.where(has, counts, 1), 0.0), has


def run_demo(out: Path, rig: RigFile, quick: bool = False, quiet: bool = False) -> list[str]:
    """The main job on a simulated rig (see the module docstring); returns the lines to print."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise InputError(str(out), "already exists and is not empty; choose a new --out")
    out.mkdir(parents=True, exist_ok=True)
    if rig.backend != "sim" or rig.scene is None:
        raise InputError(rig.spec, "gonio demo runs on a simulated rig with a scene (sim:sphere, sim:gonio4)")
    truth, truth_name = scene_material(rig.scene)
    lines = [f"gonio demo on {rig.spec}: {truth_name} ({rig.scene.name})"]
    times = {}

    t0 = time.perf_counter()
    cal = measure_white_reference(rig, 0.98, out / "calibration.json")
    times["white reference"] = time.perf_counter() - t0

    if isinstance(rig.model, Sphere):
        opt = PlanOptions("merl-grid", stride=(1, 6, 1) if quick else (1, 1, 1))
    else:
        opt = PlanOptions("merl-grid", stride=(18, 18, 36) if quick else (8, 8, 16))
    t0 = time.perf_counter()
    plan = make_plan(rig, opt)
    write_plan(plan, out / "plan.json")
    times["plan"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    acquire(AcquireOptions(rig, str(out / "plan.json"), str(out / "run"), quiet=quiet))
    times["acquire (simulation)"] = time.perf_counter() - t0
    manifest = read_manifest(out / "run" / "manifest.json")
    rig_time = manifest["ended"]["rig_time_s"] - manifest["sessions"][0]["started"]["rig_time_s"]
    (out / "run" / "calibration.json").write_text((out / "calibration.json").read_text())

    t0 = time.perf_counter()
    noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    table, rep = reduce_run(out / "run", rig, cal, noise)
    times["reduce"] = time.perf_counter() - t0
    write_table(table, out / "table.npz")
    write_table(table, out / "table.binary")

    m = compare(table, material_table(truth, table.shape))
    t0 = time.perf_counter()
    gt, gt_has = truth_as_measured(out / "run", rig, truth, cal, noise)
    m_gt = compare(table, gt, gt_has)
    times["ground truth"] = time.perf_counter() - t0
    (out / "report.json").write_text(json.dumps({"metrics": m, "metrics_vs_pixel_truth": m_gt,
                                                 "reduce": {k: v for k, v in rep.items()},
                                                 "rig_time_s": rig_time, "compute_s": times,
                                                 "plan_estimate": plan["estimate"]}, indent=1) + "\n")
    _slices_png(table, truth, out / "slices.png", f"{truth_name} on {rig.spec}: measured vs truth")
    lines.append(f"rig time: {rig_time:.1f} s ({rig_time / 60:.1f} min) for {rep['poses']} poses, {rep['frames']} frames "
                 f"(plan estimate {plan['estimate']['total_s']:.1f} s before adaptive exposures)")
    lines.append("compute time: " + ", ".join(f"{k} {v:.2f} s" for k, v in times.items()))
    lines.append("against the material at the bin centres:")
    lines += ["  " + x for x in report_lines(m)]
    lines.append("against the truth averaged over each bin's own pixels (the measurement's accuracy):")
    lines += ["  " + x for x in report_lines(m_gt)[1:]]
    lines.append(f"wrote {out}: plan.json, calibration.json, run/, table.npz, table.binary, report.json, slices.png")
    (out / "report.md").write_text("# gonio demo\n\n" + "\n".join(f"- {x}" for x in lines) + "\n")
    return lines

