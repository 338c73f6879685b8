"""``gonio fit``: fit analytic models to a measured table, with parameter uncertainties (issue 18)."""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from gonio import __version__
from gonio.base.errors import InputError
from gonio.base.files import atomic_write, sha256_file
from gonio.base.outputs import input_file, output_file, output_folder
from gonio.physics.table.formats import read_any_table
from gonio.studies.fit import (
    CUTOFF_DEG,
    FAMILIES,
    METRICS,
    compare_families,
    fit_table,
    material_text,
    parse_bounds,
    parse_model,
)

_KEY = {"cosine": "cosine_rms", "log": "log_rms", "chi2": "chi2_dof"}


def register(sub) -> None:
    models = ", ".join(sorted({f.name for f in FAMILIES} | {"ggx-dielectric", "ggx-schlick"}))
    p = sub.add_parser(
        "fit", help="fit an analytic model to a measured table, with parameter uncertainties",
        description="Fit a microfacet model (GGX or Beckmann; an exact conductor, exact dielectric or Schlick "
        "Fresnel; optional Lambertian diffuse; one or two specular lobes) to a table's measured bins (a filled "
        "layer never counts), by bounded least squares from a grid of starts. Prints the parameters with their "
        "standard errors and correlations, and writes a material file gonio's other commands take "
        "(gonio table analytic --material, gonio compare, a scene's material). --compare fits every family "
        "and prints them side by side.",
    )
    p.add_argument("table", metavar="TABLE", help="a table gonio reads: .npz, MERL .binary or .csv")
    p.add_argument("--model", metavar="MODEL",
                   help=f"NDF-FRESNEL[+diffuse], e.g. {models}; aniso- before it (e.g. aniso-ggx-conductor) fits αx, "
                   "αy and the tangent angle to an anisotropic table (issue 31; with --run the tangent is recorded "
                   "in the run's tangent.json)")
    p.add_argument("--lobes", type=int, choices=(1, 2), default=1, help="specular lobes (default 1)")
    p.add_argument("--metric", choices=METRICS, default="log",
                   help="cosine: Ngan 2005's cosine-weighted RMS (pairs beyond --cutoff-deg left out); log: Löw "
                   "2012's log error (default); chi2: with the table's own standard errors")
    p.add_argument("--channels", choices=("rgb", "luminance"), default="rgb",
                   help="fit the three channels (default), or the luminance with grey parameters")
    p.add_argument("--masking", choices=("height-correlated", "separable"), default="height-correlated")
    p.add_argument("--cutoff-deg", type=float, default=CUTOFF_DEG, metavar="DEG",
                   help=f"the cosine metric's grazing cut-off on θi and θo (default {CUTOFF_DEG:g}, Ngan 2005)")
    p.add_argument("--bound", action="append", default=[], metavar="NAME=LO:HI",
                   help="narrow a parameter's range (alpha, eta, k, f0, diffuse, second_alpha, second_weight); "
                   "repeatable")
    p.add_argument("--run", metavar="RUN", help="the run the table was reduced from: each bin's model value is then "
                   "the model averaged over the bin's own pixels, not its value at the bin's centre (a few rounds; "
                   "removes the bias a rig's uneven pixels within the bins leave, decision 0032)")
    p.add_argument("--rig", metavar="RIG", help="with --run: the rig (default: the one its manifest names)")
    p.add_argument("--calibration", action="append", metavar="FILE",
                   help="with --run: calibration files, as gonio reduce takes them (default: the run's own)")
    p.add_argument("--compare", action="store_true", help="fit every model family and print them side by side")
    p.add_argument("-o", "--output", metavar="FITTED.toml", help="the fitted material file (with --model)")
    p.add_argument("--out", metavar="DIR", help="write the fit's pictures there: slices.png (measured against "
                   "fitted), residuals.png (over θh, θd), spheres.png (rendered one-bounce under a point light and "
                   "an environment; with --compare, of the best fit)")
    p.add_argument("--truth", metavar="MATERIAL", help="a known material (a file or a bundled name) drawn beside "
                   "the measurement and the fit in spheres.png")
    p.set_defaults(func=cmd_fit)


def cmd_fit(args) -> int:
    if not math.isfinite(args.cutoff_deg) or not 0 < args.cutoff_deg <= 90:
        raise InputError("--cutoff-deg", f"an angle in (0, 90] degrees, got {args.cutoff_deg!r}")
    bounds = parse_bounds(args.bound)
    if (args.rig or args.calibration) and not args.run:
        raise InputError("--rig" if args.rig else "--calibration", "is for --run: give the run the table came from")
    if args.compare:
        if args.run:
            raise InputError("--run", "is for one model's fit: give it with --model, not --compare")
        if args.model or args.output:
            raise InputError("--compare", "fits every family and writes no material: give it without --model and -o")
        input_file(args.table, "TABLE", "table")
        if args.out:
            output_folder(args.out, "--out", inputs=(args.table,))
        table = read_any_table(args.table)
        rows = compare_families(table, args.metric, args.channels, args.lobes, cutoff_deg=args.cutoff_deg,
                                source=args.table)
        for line in compare_lines(rows, args.metric):
            print(line)
        if args.out:
            _plots(table, rows[0], args)
        return 0
    if not args.model:
        raise InputError("--model", "name the model to fit (e.g. ggx-conductor), or give --compare")
    if not args.output:
        raise InputError("--output", "name the material file to write (-o FITTED.toml)")
    input_file(args.table, "TABLE", "table")
    output_file(args.output, "--output", inputs=(args.table,), suffixes=(".toml",))
    if args.out:  # every output checked before the fit, so that a refusal of the second leaves no first
        output_folder(args.out, "--out", inputs=(args.table,))
    family = parse_model(args.model, args.lobes, args.masking)
    if family.anisotropic and args.run:  # the run's tangent calibration is written there (TANGENT_FILE)
        output_file(str(Path(args.run) / TANGENT_FILE), "--run", inputs=(args.table,), suffixes=(".json",))
    if args.truth:
        from gonio.physics.brdf import load_material

        load_material(args.truth)  # a bad --truth is refused before the fit runs
    table = read_any_table(args.table)  # an anisotropic table too (issue 31): its bins carry φh
    if args.out and len(table.shape) == 4:
        raise InputError("--out", "draws an isotropic table's slices and residuals; an anisotropic table's fit "
                         "writes its material and report only in this version")
    if args.run:
        from gonio.cli.measure import _reduce_inputs
        from gonio.reduction.hdr import NoiseModel
        from gonio.studies.fitrun import fit_with_run

        run, rig, cs = _reduce_inputs(args.run, args)
        noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
        r, _ = fit_with_run(table, family, run, rig, cs.radiometric, noise, args.metric, args.channels, bounds,
                            args.cutoff_deg, source=args.table)
    else:
        r = fit_table(table, family, args.metric, args.channels, bounds, args.cutoff_deg, source=args.table)
    rel = None
    if args.run:
        c = cs.radiometric
        rel = np.asarray(c.k_stderr, dtype=np.float64) / np.asarray(c.k_rgb, dtype=np.float64)
    lines = result_lines(r, rel)
    if args.run:
        lines.insert(1, f"each bin's model value averaged over its own pixels in {args.run} "
                        f"({r.metrics['rounds']} rounds)")
    head = [f"fitted by gonio {__version__} fit on {datetime.now(UTC).date().isoformat()}",
            f"table: {args.table} (sha256 {sha256_file(args.table)})",
            f"command: gonio fit {Path(args.table).name} --model {args.model} --lobes {args.lobes} --metric "
            f"{args.metric} --channels {args.channels} --masking {args.masking}"] + lines
    atomic_write(Path(args.output), material_text(r, Path(args.output).stem, head).encode())
    for line in lines:
        print(line)
    print(f"wrote {args.output}")
    if family.anisotropic and args.run:
        print(record_tangent(Path(args.run), r, args.table))
    if args.out:
        _plots(table, r, args)
    return 0


#: a run's tangent calibration (issue 31): the angle from the spin's zero (the sample's x) to the anisotropy's axis,
#: fitted from the measured highlight by ``gonio fit TABLE --run RUN --model aniso-…``
TANGENT_FILE = "tangent.json"
TANGENT_FORMAT = "gonio-tangent-calibration"


def record_tangent(run: Path, r, table: str) -> str:
    """Write the fit's tangent into the run (:data:`TANGENT_FILE`, atomically) and return the line that says so.
    The tangent is calibrated from the measured highlight, not from a board on the holder: it is the direction
    the material's own lobe has (a board's edge need not follow the brushing), with the fit's standard error."""
    import json

    q = r.names.index("tangent")
    doc = {"format": TANGENT_FORMAT, "version": 1, "tangent_deg": float(r.x[q]),
           "stderr_deg": None if not math.isfinite(r.se[q]) else float(r.se[q]),
           "method": "fitted from the measured highlight", "family": r.family.name, "metric": r.metric,
           "table": str(table), "table_sha256": sha256_file(table), "gonio_version": __version__}
    atomic_write(run / TANGENT_FILE, (json.dumps(doc, indent=1) + "\n").encode())
    err = f" ± {doc['stderr_deg']:.2g}°" if doc["stderr_deg"] is not None else ""
    return (f"tangent: the anisotropy's axis is {doc['tangent_deg']:.4f}°{err} from the spin's zero (fitted from the "
            f"measured highlight); recorded in {run / TANGENT_FILE}")


def _plots(table, result, args) -> None:
    from gonio.physics.brdf import load_material
    from gonio.studies.fitplots import write_fit_plots

    truth = load_material(args.truth) if args.truth else None
    paths = write_fit_plots(table, result, Path(args.out), Path(args.table).name, truth)
    print(f"wrote {', '.join(str(p) for p in paths)}")


def _fmt(v: float) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.6g}"


def result_lines(r, cal_rel=None) -> list[str]:
    """A fit's report: the model, its parameters with standard errors, the strongest correlations, the metrics.
    ``cal_rel``: the radiometric calibration's relative errors of K (R, G, B), whose share of each parameter's
    error is a column of its own (it scales a whole channel: no bin's error holds it)."""
    out = [f"model {r.family.label}, masking {r.family.masking}; metric {r.metric}, channels {r.channels}; "
           f"{r.n_bins:,} measured bins, {r.starts} starts, {r.nfev} evaluations, {r.wall_s:.2f} s"]
    cal = None if cal_rel is None else r.calibration_se(cal_rel)
    out.append("parameter        value   standard error" + ("   of which the calibration's" if cal is not None else ""))
    for q, (name, x, se) in enumerate(zip(r.names, r.x, r.se)):
        note = "  (at its bound: no standard error)" if name in r.at_bound else ""
        if cal is None:
            out.append(f"  {name:<14} {x:.6g}   {_fmt(se)}{note}")
        else:
            out.append(f"  {name:<14} {x:.6g}   {_fmt(math.hypot(se, cal[q]))}   {_fmt(cal[q])}{note}")
    n = len(r.names)
    pairs = sorted(((abs(r.corr[a, b]), a, b) for a in range(n) for b in range(a + 1, n)), reverse=True)[:3]
    if pairs:
        out.append("largest correlations: " + ", ".join(f"{r.names[a]}–{r.names[b]} {r.corr[a, b]:+.3f}"
                                                        for _, a, b in pairs))
    m = r.metrics
    out.append(f"cosine-weighted RMS {_fmt(m['cosine_rms'])}, log RMS {_fmt(m['log_rms'])}, χ²/dof "
               f"{_fmt(m['chi2_dof'])}")
    return out


def compare_lines(rows, metric: str) -> list[str]:
    """The --compare table, best first by the chosen metric (Ngan et al. 2005's Table 2 layout)."""
    out = ["| model | parameters | cosine RMS | log RMS | χ²/dof | evaluations | s |",
           "|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        ps = ", ".join(f"{n} {x:.4g}" for n, x in zip(r.names, r.x))
        m = r.metrics
        out.append(f"| {r.family.label} | {ps} | {_fmt(m['cosine_rms'])} | {_fmt(m['log_rms'])} | "
                   f"{_fmt(m['chi2_dof'])} | {r.nfev} | {r.wall_s:.1f} |")
    out.append(f"sorted by {metric} ({_KEY[metric]}); {rows[0].n_bins:,} measured bins" if rows else "no fit")
    return out


__all__ = ["register", "cmd_fit", "result_lines", "compare_lines", "record_tangent", "TANGENT_FILE"]
