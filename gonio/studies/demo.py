"""The main job on the built-in simulated rig: white reference → plan (for
the scene's own material) → acquire → reduce → ground truth → report (the
tables, the comparisons with the scene's true material, slices.png), with the
rig time and the compute time each step cost, and each phase's progress."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan, plan_targets
from gonio.acquisition.rundir import read_manifest
from gonio.base.errors import InputError
from gonio.base.files import atomic_write
from gonio.base.progress import Phase
from gonio.base.tomlfile import read_toml
from gonio.calibration.white import measure_white_reference
from gonio.physics.brdf.material import anisotropic_lobe, read_material_file, resolve_material
from gonio.physics.table import MERL_SHAPE, bin_index, write_table
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import reduce_run
from gonio.rigs.kinematics import Sphere
from gonio.rigs.rigfile import RigFile
from gonio.rigs.scenes import scene_material
from gonio.studies.compare import bin_centres, compare, material_table, metrics_json, report_lines
from gonio.studies.truth import truth_as_measured

__all__ = ["plan_theta_d_bins", "run_demo", "scene_prior", "slice_curves", "slices_figure", "truth_as_measured"]


#: the θd the slices are drawn near (degrees), and the φd window the measured bins are pooled over
SLICE_THETA_D_DEG = (10.0, 30.0, 60.0)
SLICE_PHI_D_DEG, SLICE_WINDOW_DEG = 90.0, 15.0
CHANNELS = ("R", "G", "B")


def plan_theta_d_bins(plan: dict, shape=MERL_SHAPE) -> np.ndarray:
    """The θd bins a plan's poses aim at (sorted): a sphere pose's slice, a
    gonio4 pose's targets."""
    if all("slice" in p for p in plan["poses"]):
        return np.unique([int(p["slice"]) for p in plan["poses"]])
    targets = plan_targets(plan)
    n = [t for p in plan["poses"] for t in p.get("targets", [])]
    if not n:
        return np.zeros(0, dtype=np.intp)
    _, j, _ = bin_index(targets[n, 0], targets[n, 1], targets[n, 2], shape)
    return np.unique(j)


def slice_curves(table, truth: np.ndarray, covered_j=None, near_deg=SLICE_THETA_D_DEG, phi_deg=SLICE_PHI_D_DEG,
                 window_deg=SLICE_WINDOW_DEG) -> list[dict]:
    """What slices.png draws: BRDF against θh in the θd slices nearest
    ``near_deg`` among ``covered_j`` (the θd bins the plan covers; default:
    all) that hold measured bins in the φd window, for each channel.

    The measured bins of a slice whose φd centre lies within ``window_deg`` of
    ``phi_deg`` are pooled per θh bin — their plain mean, and its standard
    error from theirs — and the truth (``truth``: the reference's values per
    bin, shape ``table.shape + (3,)``) is pooled the same way, over the very
    same bins: a window of φd is compared with the same window of the truth,
    never with its value at ``phi_deg`` alone (which differs from the window's
    mean by tens of percent where the BRDF changes with φd).

    Returns one dict per (slice, channel): ``channel`` (0–2), ``j``,
    ``theta_d_deg`` (the bin's centre), and arrays over the θh bins with a
    pooled value > 0 (the log axis): ``i`` (the bins), ``theta_h_deg`` (their
    centres), ``measured``, ``stderr``, ``truth`` and ``bins`` (how many bins
    each point pools)."""
    nd = table.shape[1]
    th, td, pd = bin_centres(table.shape)
    thd = np.degrees(np.broadcast_to(th, table.shape)[:, 0, 0])
    tdd = np.degrees(np.broadcast_to(td, table.shape)[0, :, 0])
    window = np.abs(np.degrees(np.broadcast_to(pd, table.shape)[0, 0, :]) - phi_deg) <= window_deg + 1e-9
    measured = table.measured & window[None, None, :, None]
    has = measured.any(axis=(0, 2, 3))
    cand = np.arange(nd) if covered_j is None else np.asarray(sorted({int(j) for j in covered_j}), dtype=np.intp)
    cand = cand[has[cand]] if cand.size else cand
    chosen = []
    for deg in near_deg:
        left = [j for j in cand if j not in chosen]
        if left:
            chosen.append(int(min(left, key=lambda j: (abs(tdd[j] - deg), j))))
    se = table.std_error()
    out = []
    for j in chosen:
        for c in range(3):
            m = measured[:, j, :, c]
            n = m.sum(axis=1)
            nz = np.maximum(n, 1)
            mean = np.where(m, table.mean[:, j, :, c], 0.0).sum(axis=1) / nz
            err = np.sqrt(np.where(m, se[:, j, :, c] ** 2, 0.0).sum(axis=1)) / nz
            tru = np.where(m, truth[:, j, :, c], 0.0).sum(axis=1) / nz
            keep = (n > 0) & (mean > 0) & (tru > 0)
            out.append({"channel": c, "j": j, "theta_d_deg": float(tdd[j]), "i": np.nonzero(keep)[0],
                        "theta_h_deg": thd[keep],
                        "measured": mean[keep], "stderr": err[keep], "truth": tru[keep], "bins": n[keep]})
    return out


def slices_figure(curves: list[dict], title: str, window_deg: float = SLICE_WINDOW_DEG,
                  phi_deg: float = SLICE_PHI_D_DEG):
    """The figure of :func:`slice_curves`' data: one panel per channel, the
    pooled measurement (±2 standard errors) over the truth pooled alike."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4.5), dpi=110, sharey=True)
    slices = sorted({cv["j"] for cv in curves})
    colours = dict(zip(slices, ("tab:blue", "tab:orange", "tab:red", "tab:purple", "tab:brown")))
    for c, ax in enumerate(axes):
        for cv in (cv for cv in curves if cv["channel"] == c):
            col = colours.get(cv["j"], "tab:gray")
            ax.plot(cv["theta_h_deg"], cv["truth"], "-", color=col, lw=1, gid=f"truth-{c}-{cv['j']}",
                    label=f"truth, θd = {cv['theta_d_deg']:.1f}°")
            ax.errorbar(cv["theta_h_deg"], cv["measured"], yerr=2 * cv["stderr"], fmt="o", ms=2.5, color=col,
                        alpha=0.7, gid=f"measured-{c}-{cv['j']}", label=f"measured, θd = {cv['theta_d_deg']:.1f}°")
        ax.set_yscale("log")
        ax.set_xlabel("θh (degrees)")
        ax.set_title(f"{CHANNELS[c]}")
        if c == 0:
            ax.set_ylabel("BRDF (1/sr)")
        if c == 0 and ax.get_lines():
            ax.legend(fontsize=6.5)  # the same slices in every panel: one legend
    fig.suptitle(f"{title}\nbins with |φd − {phi_deg:g}°| ≤ {window_deg:g}° pooled per θh bin (mean ± 2 SE); "
                 "the truth pooled over the same bins", fontsize=9)
    fig.tight_layout()
    return fig


def _slices_png(curves, path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    fig = slices_figure(curves, title)
    fig.savefig(path)
    plt.close(fig)


def _fit_lines(table, doc: dict, out: Path, rig, cal, noise, rounds: int = 4) -> list[str]:
    """gonio fit of the measured table with the scene's own model family (χ² with the table's errors, each
    bin's model value averaged over its own pixels in the run: gonio fit --run): the parameters with their
    standard errors beside the truth, and fitted.toml."""
    from gonio.studies.fit import family_of, material_text, truth_of
    from gonio.studies.fitrun import fit_with_run

    family = family_of(doc)  # an anisotropic scene's: aniso-… (αx, αy and the tangent)
    if family is None:
        return ["fit: the scene's material is Lambertian; gonio fit's families are microfacet models"]
    t0 = time.perf_counter()
    # --quick: one round of the pixels' correction (the second moves the parameters by under 0.25 of their
    # standard errors on the test rigs; gonio.studies.fitrun)
    r, _ = fit_with_run(table, family, out / "run", rig, cal, noise, "chi2", rounds=rounds)
    truth = truth_of(doc, r.names)
    lines = [f"fit of the scene's family ({r.family.label}, χ², {r.n_bins:,} bins, {r.metrics['rounds']} rounds "
             f"over the run's pixels, {time.perf_counter() - t0:.1f} s; χ²/dof {r.metrics['chi2_dof']:.3f}): "
             "parameter, fitted ± standard error (the white reference's share of it: its K's error scales a "
             "whole channel, which no bin's error holds), truth"]
    cal_se = r.calibration_se(np.asarray(cal.k_stderr) / np.asarray(cal.k_rgb))
    for name, x, se, cse in zip(r.names, r.x, r.se, cal_se):
        t = truth.get(name)
        total = math.hypot(se, cse)
        # the value to the standard error's second digit, so that the z-score can be read off
        d = max(0, math.ceil(-math.log10(total)) + 1) if math.isfinite(total) and total > 0 else 6
        err = f" ± {total:.2g} (calibration {cse:.2g})" if math.isfinite(total) else " (at its bound)"
        lines.append(f"  {name:<14} {x:.{d}f}{err}   truth {'—' if t is None else f'{t:g}'}")
    atomic_write(out / "fitted.toml",
                 material_text(r, "fitted", ["gonio demo: the measured table fitted with the scene's family"]).encode())
    return lines


def scene_prior(scene: Path) -> dict:
    """The material document of a simulated scene's own material — its
    ``[material]`` table, or the file its ``[scene].material`` names (beside
    the scene, or bundled): the prior that predicts a simulated run's brackets,
    as a user who knows their sample would give it (``gonio plan --prior``)."""
    doc = read_toml(scene, "scene")
    if "material" in doc:
        return {"material": dict(doc["material"])}
    spec = doc.get("scene", {}).get("material")
    if spec is None:
        raise InputError(str(scene), "names no material ([scene].material or a [material] table)", field="material")
    cand = Path(scene).parent / str(spec)
    return read_material_file(cand if cand.is_file() else resolve_material(spec))


def run_demo(out: Path, rig: RigFile, quick: bool = False, quiet: bool = False, scene: Path | None = None) -> list[str]:
    """The main job on a simulated rig (see the module docstring); returns the
    lines to print. Each phase shows a progress bar on a terminal and, when
    stderr is not one, prints one line as it ends (``plan: 81 poses in 0.9 s``);
    ``quiet``: neither."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise InputError(str(out), "already exists and is not empty; choose a new --out")
    if rig.backend != "sim" or rig.scene is None:
        raise InputError(rig.spec, "gonio demo runs on a simulated rig with a scene (sim:sphere, sim:sphere-24mp, "
                         "sim:gonio4, or a rig file with backend = \"sim\" and a scene)")
    scene = rig.scene if scene is None else Path(scene)
    truth, truth_name = scene_material(scene)
    prior = scene_prior(scene)  # before anything is written: a scene without a material stops here
    # an anisotropic sample on a rig that turns it: the 4D path (issue 31) — plan --anisotropic, a 4D table
    aniso = anisotropic_lobe(truth) is not None and not isinstance(rig.model, Sphere)
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"gonio demo on {rig.spec}: {truth_name} ({scene.name})"]
    times = {}
    show = not quiet

    with Phase("white reference", total=1, unit="step", enabled=show) as ph:
        cal = measure_white_reference(rig, 0.98, out / "calibration.json", scene=str(scene))
        ph.update()
        ph.done(f"K = {', '.join(f'{k:.4g}' for k in cal.k_rgb)} (R, G, B)")
    times["white reference"] = ph.elapsed

    if isinstance(rig.model, Sphere):
        stride = (1, 6, 1) if quick else (1, 1, 1)
    else:
        stride = (18, 18, 36) if quick else (8, 8, 16)
    # the scene's own material as the prior: the plan's estimate is then the run's (the generic prior predicts
    # 1,078 frames of a gonio4 run that takes 1,972)
    opt = PlanOptions("merl-grid", stride=stride, prior=prior)
    if aniso:  # the default table at stride 1 (decision 0042); --quick a 4 × 6 × 4 × 4 one at every other θd, φd
        opt = PlanOptions("merl-grid", stride=(1, 1, 2, 2) if quick else (1, 1, 1, 1), prior=prior, anisotropic=True,
                          table=(4, 6, 4, 4) if quick else None)
    with Phase("plan", unit="pose", enabled=show) as ph:
        plan = make_plan(rig, opt, progress=ph.start)
        write_plan(plan, out / "plan.json")
        ph.done(f"{len(plan['poses']):,} poses, {plan['estimate']['frames']:,} frames planned")
    times["plan"] = ph.elapsed

    t0 = time.perf_counter()
    # the engine's own progress (a bar of poses; its line "acquire: …" off a terminal); the white reference is
    # recorded in the manifest and copied into the run, which is then self-contained
    acquire(AcquireOptions(rig, str(out / "plan.json"), str(out / "run"), scene=str(scene), quiet=quiet,
                           calibration=(str(out / "calibration.json"),)))
    times["acquire (simulation)"] = time.perf_counter() - t0
    manifest = read_manifest(out / "run" / "manifest.json")
    rig_time = manifest["ended"]["rig_time_s"] - manifest["sessions"][0]["started"]["rig_time_s"]

    noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
    with Phase("reduce", unit="pose", enabled=show) as ph:
        table, rep = reduce_run(out / "run", rig, cal, noise, progress=ph.start)
        ph.done(f"{rep['frames']:,} frames, {rep['samples']:,} samples into {rep['bins_filled']:,} bins")
    times["reduce"] = ph.elapsed

    with Phase("ground truth", unit="pose", enabled=show) as ph:
        gt, gt_has = truth_as_measured(out / "run", rig, truth, cal, noise, progress=ph.start)
        ph.done(f"the true material over each bin's own pixels, {int(gt_has.any(axis=-1).sum()):,} bins")
    times["ground truth"] = ph.elapsed

    with Phase("report", total=3, unit="step", enabled=show) as ph:
        write_table(table, out / "table.npz")
        if not aniso:  # a MERL .binary holds isotropic tables
            write_table(table, out / "table.binary")
        ph.update()
        truth_values = material_table(truth, table.shape)
        m = compare(table, truth_values)
        m_gt = compare(table, gt, gt_has)
        ph.update()
        if not aniso:  # the slices are the isotropic table's (θh at fixed θd, φd)
            curves = slice_curves(table, truth_values, plan_theta_d_bins(plan, table.shape))
            _slices_png(curves, out / "slices.png", f"{truth_name} on {rig.spec}: measured vs truth")
        ph.update()
        ph.done("table.npz" + ("" if aniso else ", table.binary") + ", the comparisons"
                + ("" if aniso else ", slices.png"))
    times["report"] = ph.elapsed
    # strict JSON: a metric with nothing to compute is null, never NaN (which is not JSON)
    atomic_write(out / "report.json", metrics_json({"metrics": m, "metrics_vs_pixel_truth": m_gt,
                                                    "reduce": {k: v for k, v in rep.items()},
                                                    "rig_time_s": rig_time, "compute_s": times,
                                                    "plan_estimate": plan["estimate"]}).encode())
    lines.append(f"rig time: {rig_time:.1f} s ({rig_time / 60:.1f} min) for {rep['poses']} poses, {rep['frames']} frames "
                 f"(plan estimate {plan['estimate']['total_s']:.1f} s for {plan['estimate']['frames']} frames, "
                 f"before adaptive exposures)")
    lines.append("compute time: " + ", ".join(f"{k} {v:.2f} s" for k, v in times.items()))
    lines.append("against the material at the bin centres:")
    lines += ["  " + x for x in report_lines(m)]
    lines.append("against the truth averaged over each bin's own pixels (the measurement's accuracy):")
    lines += ["  " + x for x in report_lines(m_gt, coverage=False)]
    if aniso:
        iso = table.isotropy()
        lines.append(f"anisotropic table: {' × '.join(map(str, table.shape))} bins (θh, φh, θd, φd); variation along "
                     f"φh {100 * iso['relative_rms']:.3g} % (relative RMS), χ²/dof {iso['chi2_per_dof'] or 0:.3g} "
                     "against the standard errors")
    lines += _fit_lines(table, prior, out, rig, cal, noise, rounds=1 if quick else 4)
    lines.append(f"wrote {out}: plan.json, calibration.json, run/, table.npz"
                 + ("" if aniso else ", table.binary") + ", report.json" + ("" if aniso else ", slices.png")
                 + (", fitted.toml" if (out / "fitted.toml").exists() else ""))
    (out / "report.md").write_text("# gonio demo\n\n" + "\n".join(f"- {x}" for x in lines) + "\n")
    return lines
