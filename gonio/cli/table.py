"""``gonio table``: make, inspect and convert BRDF tables."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from gonio import __version__
from gonio.base.errors import InputError
from gonio.base.outputs import input_file, output_file
from gonio.physics.brdf.material import bundled_materials, load_material, read_material_file, resolve_material
from gonio.physics.table import (
    MAX_TABLE_BINS,
    MERL_SHAPE,
    BRDFTable,
    coverage_counts,
    filled_side_file,
    negative_means,
    read_table,
    write_table,
)
from gonio.physics.table.formats import format_of, is_anisotropic_file, read_any_table
from gonio.studies.compare import coverage_line, negative_mean_lines

_FORMAT_NAMES = {"merl": "MERL .binary", "npz": "gonio .npz", "csv": "gonio .csv",
                 "rgl-bsdf": "RGL .bsdf, sampled at the bins' centres"}


def _resolution(text: str) -> tuple[int, int, int]:
    try:
        parts = tuple(int(x) for x in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3 or min(parts) < 1:
        raise argparse.ArgumentTypeError(
            f"expected three positive bin counts n_theta_h,n_theta_d,n_phi_d (e.g. 90,90,180), got {text!r}"
        )
    return parts


def _samples(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= 16:
        raise argparse.ArgumentTypeError(f"expected a whole number of points per bin and axis, 1 to 16, got {text!r}")
    return n


def register(sub) -> None:
    p = sub.add_parser(
        "table",
        help="make, inspect and convert BRDF tables",
        description="Binned isotropic BRDF tables in Rusinkiewicz half/difference angles "
        "(MERL's 90 θh × 90 θd × 180 φd by default). Formats by extension: "
        ".binary (MERL), .npz (all statistics), .csv (one row per measured bin).",
    )
    tsub = p.add_subparsers(dest="table_command", metavar="ACTION", required=True)

    names = ", ".join(sorted(bundled_materials()))
    a = tsub.add_parser(
        "analytic",
        help="fill a table from an analytic material",
        description="Fill every bin a pair above the surface reaches with what a measurement would give there, "
        "the material's average over the bin: by default its value at the bin's centre (the midpoint rule, one "
        "evaluation per bin), with --samples N the average of N³ Gauss-Legendre points per bin. Writes the table "
        "and prints the compute time.",
    )
    a.add_argument(
        "--material", "-m", required=True, metavar="M",
        help=f"a material .toml file, or the name of a bundled material ({names})",
    )
    a.add_argument("-o", "--output", required=True, metavar="OUT", help="output table: .binary, .npz or .csv")
    a.add_argument(
        "--resolution", type=_resolution, default=MERL_SHAPE, metavar="NH,ND,NP",
        help="bins in theta_h, theta_d, phi_d (default 90,90,180; .binary needs the default)",
    )
    a.add_argument(
        "--samples", type=_samples, default=1, metavar="N",
        help="quadrature points per bin and axis: 1 (default) takes the bin's centre; N > 1 averages N³ points "
        "per bin (N³ times the time)",
    )
    a.set_defaults(func=cmd_analytic)

    i = tsub.add_parser(
        "info", help="describe a table file",
        description="Print a table's format, resolution, source, coverage and value range per channel.",
    )
    i.add_argument("file", metavar="FILE", help="a table: .binary, .npz or .csv")
    i.set_defaults(func=cmd_info)

    c = tsub.add_parser(
        "convert", help="convert a table between formats",
        description="Read a table and write it in the format of OUT's extension. A .binary holds "
        "means only; .npz keeps every statistic; .csv keeps means, standard errors and counts.",
    )
    c.add_argument("input", metavar="IN", help="input table: .binary, .npz or .csv")
    c.add_argument("output", metavar="OUT", help="output table: .binary, .npz or .csv")
    c.set_defaults(func=cmd_convert)


def _write(table: BRDFTable, out: str) -> None:
    clipped = write_table(table, out)
    if clipped:
        print(
            f"note: {clipped} measured means were below 0 (noise about a zero BRDF) and were written as 0, "
            "since the MERL format reserves negative values for unmeasured bins"
        )
    if table.filled is not None:
        n = coverage_counts(table)["filled"]
        fmt = format_of(out)
        if fmt == "csv":
            print(f"note: the filled layer ({n:,} bins) is not written: a CSV has no place to flag it as filled; "
                  f"{out} holds the measured bins only")
        elif fmt == "merl" and n:
            print(f"note: {n:,} filled bins (not measured) are flagged in {filled_side_file(out)}; keep it beside "
                  f"{Path(out).name}")


def cmd_analytic(args) -> int:
    format_of(args.output)  # reject an unknown extension before any work
    output_file(args.output, "--output")
    n = math.prod(args.resolution)
    if n > MAX_TABLE_BINS:  # before anything is allocated (100000,100000,100000 asked for 144 PB)
        raise InputError("--resolution", f"{','.join(map(str, args.resolution))} is {n:,} bins; a table holds at most "
                         f"{MAX_TABLE_BINS:,} (MERL's 90,90,180 is 1,458,000)")
    if format_of(args.output) == "merl" and tuple(args.resolution) != MERL_SHAPE:
        raise InputError(args.output, f"a MERL .binary holds a {MERL_SHAPE} table; use .npz or .csv for {args.resolution}")
    path = resolve_material(args.material)
    doc = read_material_file(path)
    material = load_material(doc, name=str(path))
    spec = doc["material"]
    t0 = time.perf_counter()
    table = BRDFTable.from_material(
        material,
        args.resolution,
        metadata={"material": spec, "material_file": str(path), "gonio_version": __version__},
        samples=args.samples,
    )
    t_eval = time.perf_counter() - t0
    t0 = time.perf_counter()
    _write(table, args.output)
    t_write = time.perf_counter() - t0
    n = table.n_bins
    print(
        f"wrote {args.output} ({_FORMAT_NAMES[format_of(args.output)]}): {spec.get('name', path.stem)}, "
        f"{' × '.join(map(str, table.shape))} = {n:,} bins; each bin holds {_bin_value_words(table.metadata)}"
    )
    print(f"compute time: evaluation {t_eval:.2f} s ({n / max(t_eval, 1e-9) / 1e6:.2f} M bins/s), writing {t_write:.2f} s")
    return 0


def _bin_value_words(md: dict) -> str:
    n = int(md.get("samples_per_axis", 1) or 1)
    if n > 1:
        return f"the material's average over the bin ({n}³ = {n ** 3} Gauss-Legendre points)"
    return "the material at the bin's centre (the midpoint rule for its average over the bin)"


def _summary(table: BRDFTable, path=None) -> list[str]:
    meas = table.measured
    lines = []
    nh, nd, nphi = table.shape
    lines.append(f"resolution: {nh} theta_h (square-root mapping) × {nd} theta_d × {nphi} phi_d = {table.n_bins:,} bins")
    md = table.metadata
    src = md.get("source", "unknown")
    analytic = src == "analytic"
    merl = src.startswith("merl:")
    if isinstance(md.get("material"), dict) and md["material"].get("name"):
        src += f" ({md['material']['name']})"
    if analytic:
        lines.append(f"source: {src}: computed, not measured; each bin holds {_bin_value_words(md)}; "
                     "no standard errors")
    else:
        lines.append(f"source: {src}; standard errors: {md.get('uncertainty', 'unknown')}")
    cov = coverage_counts(table)
    line = coverage_line(cov)
    lines.append(line.replace("measured in all channels", "hold a value in all channels") if analytic else line)
    if table.filled is not None:
        where = (f"flagged in {filled_side_file(path)}" if merl and path is not None
                 else "kept apart as the arrays filled_mean and filled_mask")
        lines.append(f"filled layer: {cov['filled']:,} bins filled by {table.filled.method} (each takes its nearest "
                     f"measured bin's value), {where}: estimates, not measurements — not counted in the coverage, "
                     "not compared")
    elif merl:
        lines.append(f"filled bins: none flagged (a .binary has no mask of its own: gonio flags filled bins in "
                     f"{filled_side_file(path).name if path is not None else 'FILE.filled.npz'} beside it, and "
                     "without that side file filled bins read as measured)")
    for c, name in enumerate("RGB"):
        m = meas[..., c]
        if not m.any():
            lines.append(f"{name}: no measured bins")
            continue
        v = table.mean[..., c][m]
        text = f"{name}: BRDF {v.min():.6g} … {v.max():.6g} 1/sr, median {np.median(v):.6g}"
        if not analytic and not merl:
            cnt = table.count[..., c][m]
            text += f"; samples per bin {cnt.min()} … {cnt.max()}"
            where = np.zeros(meas.shape, dtype=bool)
            where[..., c] = m
            se = table.std_error(where=where)  # the measured bins of this channel, in the order of v
            pos = (v > 0) & (se > 0)
            if pos.any():
                text += f"; median relative standard error {np.median(se[pos] / v[pos]):.3g}"
        elif merl:
            text += "; samples per bin and standard errors: not recorded in a .binary"
        lines.append(text)
    lines += negative_mean_lines(negative_means(table))
    return lines


def _aniso_lines(table) -> list[str]:
    """``table info`` of an anisotropic table: its bins, source, coverage and how far it is from isotropic."""
    nh, nph, nd, npd = table.shape
    md = table.metadata
    cov = table.coverage_weighted()
    iso = table.isotropy()
    lines = [f"anisotropic: {nh} θh × {nph} φh × {nd} θd × {npd} φd bins ({math.prod(table.shape):,}; φh over "
             "the whole circle)",
             f"source: {md.get('source', 'unknown')}; standard errors: {md.get('uncertainty', 'unknown')}",
             "coverage of the bins above the horizon, weighted by their measure: "
             + ", ".join(f"{n} {100 * c:.2f} %" for n, c in zip("RGB", cov)),
             *coverage_line(coverage_counts(table)).split("\n"),
             f"samples: {int(table.count.sum()):,}"]
    text = f"isotropy: variation along φh {100 * iso['relative_rms']:.3g} % (relative RMS)"
    if iso["chi2_per_dof"] is None:
        text += "; no standard errors to judge it by"
    else:
        verdict = ("consistent with an isotropic material" if iso["p_value"] > 0.01
                   else "anisotropic beyond its standard errors")
        text += (f"; χ²/dof {iso['chi2_per_dof']:.3g} over {iso['rows']:,} rows of φh bins (p = "
                 f"{iso['p_value']:.2g}): {verdict}")
    return lines + [text]


def cmd_info(args) -> int:
    input_file(args.file, "FILE", "table")
    if is_anisotropic_file(args.file):
        lines = _aniso_lines(read_any_table(args.file))  # read (and refused if damaged) before anything is printed
        print(f"file: {args.file} ({_FORMAT_NAMES[format_of(args.file)]}, anisotropic)")
        for line in lines:
            print(line)
        return 0
    table = read_table(args.file)
    print(f"file: {args.file} ({_FORMAT_NAMES[format_of(args.file)]})")
    if "bsdf" in table.metadata:  # the file's own fields and description, before the sampled table's summary
        fields = table.metadata["bsdf"]
        print("fields: " + ", ".join(f"{k} {'×'.join(str(n) for n in v)}" for k, v in sorted(fields.items())))
        if table.metadata.get("description"):
            print(f"description: {table.metadata['description']}")
    for line in _summary(table, args.file):
        print(line)
    return 0


def cmd_convert(args) -> int:
    format_of(args.output)
    input_file(args.input, "IN", "table")
    output_file(args.output, "OUT", inputs=(args.input,))
    table = read_any_table(args.input)  # an anisotropic table converts between .npz and .csv
    if len(table.shape) == 4 and format_of(args.output) == "merl":
        raise InputError(args.input, "is an anisotropic table (four bin axes): a MERL .binary holds isotropic "
                         "tables; write .npz or .csv")
    _write(table, args.output)
    print(f"wrote {args.output} ({_FORMAT_NAMES[format_of(args.output)]}) from {args.input}")
    return 0
