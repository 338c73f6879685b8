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
from gonio.tomlfile import read_toml

__all__ = ["measure_white_reference", "run_demo", "scene_material"]


def scene_material(scene_path: Path):
    """The true material of a simulated scene (its [material] table or [scene].material)."""
    doc = read_toml(scene_path, "scene")
    if "material" in doc:
        return load_material({"material": doc["material"]}, name=str(scene_path)), doc["material"].get("name", "inline")
    spec = doc.get("scene", {}).get("material")
    cand = scene_path.parent / str(spec)
    path = cand if cand.is_file() else resolve_material(spec)
    return load_material(path), Path(path).stem


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _reference_scene(rig, albedo: float, scene: str | None, out_dir: Path) -> Path:
    """A scene file identical to the rig's (sensor, light, effects) but for its
    material: a Lambertian target of ``albedo``."""
    src = Path(scene) if scene else rig.scene
    doc = read_toml(src, "scene")
    doc.setdefault("scene", {}).pop("material", None)
    doc["material"] = {"name": "white-reference", "model": "lambert", "diffuse": float(albedo)}
    lines = []
    for sec, table in doc.items():
        if sec == "effects":
            for eff, params in table.items():
                lines.append(f"[effects.{eff}]")
                lines += [f"{k} = {_toml_value(v)}" for k, v in params.items()]
            continue
        lines.append(f"[{sec}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    path = out_dir / "reference-scene.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def measure_white_reference(rig_spec: str, albedo: float, out: Path, scene: str | None = None):
    """Capture a bracket of a white reference at the rig's current pose, write
    and return the calibration. Simulated rigs render the target in place of
    their sample; a real rig needs the target mounted."""
    rig = load_rig(rig_spec)
    out = Path(out)
    scene_path = _reference_scene(rig, albedo, scene, out.parent) if rig.backend == "sim" else None
    prior = load_material({"material": {"model": "lambert", "diffuse": albedo}})
    pose = rig.model.home_pose()
    bracket, _ = bracket_for(rig, predicted_radiance(rig, prior, pose), PlanOptions(snr=50.0, dynamic_range=0.05))
    r = open_rig(rig_spec, scene_path)
    with r:
        r.light.on()
        frames = [r.camera.capture(t, info={"pose_index": 0, "exposure_index": k}) for k, t in enumerate(bracket)]
    cal = white_reference(rig, frames, albedo)
    from dataclasses import replace

    cal = replace(cal, inputs=[{"scene": str(scene_path) if scene_path else None, "exposures_s": bracket}])
    write_calibration(cal, out)
    return cal


def _slices_png(table, material, path: Path, title: str) -> None:
    """BRDF against θh at a few θd (φd = 90°): measured bins (green channel,
    with ±2 standard errors) over the truth at the bin centres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nh, nd, nphi = table.shape
    th, _, _ = bin_centres(table.shape)
    thd = np.degrees(th[:, 0, 0])
    truth = material_table(material, table.shape)[..., 1]
    se = table.std_error()[..., 1]
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    k = nphi // 2
    for deg, colour in ((10, "tab:blue"), (30, "tab:orange"), (60, "tab:red")):
        j = min(nd - 1, int(deg / 90 * nd))
        ax.plot(thd, truth[:, j, k], "-", color=colour, lw=1, label=f"truth, θd ≈ {deg}°")
        m = table.measured[:, j, k, 1] & (table.mean[:, j, k, 1] > 0)
        ax.errorbar(thd[m], table.mean[m, j, k, 1], yerr=2 * se[m, j, k], fmt="o", ms=3, color=colour,
                    label=f"measured, θd ≈ {deg}°")
    ax.set_yscale("log")
    ax.set_xlabel("θh (degrees)")
    ax.set_ylabel("BRDF, green (1/sr)")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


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
    (out / "report.json").write_text(json.dumps({"metrics": m, "reduce": {k: v for k, v in rep.items()},
                                                 "rig_time_s": rig_time, "compute_s": times,
                                                 "plan_estimate": plan["estimate"]}, indent=1) + "\n")
    _slices_png(table, truth, out / "slices.png", f"{truth_name} on {rig_spec}: measured vs truth")
    lines.append(f"rig time: {rig_time:.1f} s ({rig_time / 60:.1f} min) for {rep['poses']} poses, {rep['frames']} frames "
                 f"(plan estimate {plan['estimate']['total_s']:.1f} s before adaptive exposures)")
    lines.append("compute time: " + ", ".join(f"{k} {v:.2f} s" for k, v in times.items()))
    lines += report_lines(m)
    lines.append(f"wrote {out}: plan.json, calibration.json, run/, table.npz, table.binary, report.json, slices.png")
    (out / "report.md").write_text("# gonio demo\n\n" + "\n".join(f"- {x}" for x in lines) + "\n")
    return lines

