"""The main job on the built-in simulated rig: plan → white reference →
acquire → reduce → export → compare with the scene's true material, with
the rig time and the compute time each step cost."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from gonio.acquire import AcquireOptions, acquire
from gonio.brdf import load_material, resolve_material
from gonio.compare import bin_centres, compare, material_table, report_lines
from gonio.errors import InputError
from gonio.plan import PlanOptions, bracket_for, make_plan, predicted_radiance, write_plan
from gonio.reduce import NoiseModel, reduce_run, white_reference, write_calibration
from gonio.rig import open_rig
from gonio.rigfile import load_rig
from gonio.table import write_table
from gonio.tomlfile import dumps_toml, read_toml

__all__ = ["measure_white_reference", "run_demo", "scene_material", "scene_variant"]


def scene_material(scene_path: Path):
    """The true material of a simulated scene (its [material] table or [scene].material)."""
    doc = read_toml(scene_path, "scene")
    if "material" in doc:
        return load_material({"material": doc["material"]}, name=str(scene_path)), doc["material"].get("name", "inline")
    spec = doc.get("scene", {}).get("material")
    cand = scene_path.parent / str(spec)
    path = cand if cand.is_file() else resolve_material(spec)
    return load_material(path), Path(path).stem


def scene_variant(src: Path, path: Path, material, noise: bool = False) -> Path:
    """Write a copy of scene ``src`` (its sensor, light and effects) with another
    material — an inline material table (dict) or a material file's path — and,
    with ``noise``, shot and read noise at least. Returns ``path``."""
    doc = read_toml(src, "scene")
    doc.setdefault("scene", {}).pop("material", None)
    doc.pop("material", None)
    if isinstance(material, dict):
        doc["material"] = dict(material)
    else:
        doc["scene"]["material"] = str(Path(material).resolve())
    if noise:
        effects = doc.setdefault("effects", {})
        effects.setdefault("shot_noise", {})
        effects.setdefault("read_noise", {"sigma_e": 3.0})
    path.write_text(dumps_toml(doc))
    return path


def measure_white_reference(rig_spec: str, albedo: float, out: Path, scene: str | None = None):
    """Capture a bracket of a white reference at the rig's current pose, write
    and return the calibration. Simulated rigs render the target in place of
    their sample; a real rig needs the target mounted."""
    rig = load_rig(rig_spec)
    out = Path(out)
    target = {"name": "white-reference", "model": "lambert", "diffuse": float(albedo)}
    scene_path = (scene_variant(Path(scene) if scene else rig.scene, out.parent / "reference-scene.toml", target)
                  if rig.backend == "sim" else None)
    prior = load_material({"material": {"model": "lambert", "diffuse": albedo}})
    pose = rig.model.home_pose()
    bracket, _ = bracket_for(rig, predicted_radiance(rig, prior, pose), PlanOptions(snr=50.0, dynamic_range=0.05))
    r = open_rig(rig_spec, scene_path)
    with r:
        r.light.on()
        frames = [r.capture(t, info={"pose_index": 0, "exposure_index": k}) for k, t in enumerate(bracket)]
    cal = white_reference(rig, frames, albedo)
    from dataclasses import replace

    cal = replace(cal, inputs=[{"scene": str(scene_path) if scene_path else None, "exposures_s": bracket}])
    write_calibration(cal, out)
    return cal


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
    from drivers.raw import read_raw
    from gonio.reduce import pose_samples, run_frames
    from gonio.table import MERL_SHAPE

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


def run_demo(out: Path, rig_spec: str = "sim:sphere", quick: bool = False, quiet: bool = False) -> list[str]:
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise InputError(str(out), "already exists and is not empty; choose a new --out")
    out.mkdir(parents=True, exist_ok=True)
    rig = load_rig(rig_spec)
    if rig.backend != "sim" or rig.scene is None:
        raise InputError(rig_spec, "gonio demo runs on a simulated rig with a scene (sim:sphere, sim:gonio4)")
    truth, truth_name = scene_material(rig.scene)
    lines = [f"gonio demo on {rig_spec}: {truth_name} ({rig.scene.name})"]
    times = {}

    t0 = time.perf_counter()
    cal = measure_white_reference(rig_spec, 0.98, out / "calibration.json")
    times["white reference"] = time.perf_counter() - t0

    if rig_spec.endswith("sphere") or rig.model.__class__.__name__ == "Sphere":
        opt = PlanOptions("merl-grid", stride=(1, 6, 1) if quick else (1, 1, 1))
    else:
        opt = PlanOptions("merl-grid", stride=(18, 18, 36) if quick else (8, 8, 16))
    t0 = time.perf_counter()
    plan = make_plan(rig_spec, opt)
    write_plan(plan, out / "plan.json")
    times["plan"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    acquire(AcquireOptions(rig_spec, str(out / "plan.json"), str(out / "run"), quiet=quiet))
    times["acquire (simulation)"] = time.perf_counter() - t0
    manifest = json.loads((out / "run" / "manifest.json").read_text())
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
    _slices_png(table, truth, out / "slices.png", f"{truth_name} on {rig_spec}: measured vs truth")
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

