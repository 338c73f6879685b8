"""``gonio table``: make, inspect and convert BRDF tables."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from gonio import __version__
from gonio.physics.brdf.material import bundled_materials, load_material, read_material_file, resolve_material
from gonio.base.errors import InputError
from gonio.physics.table import MERL_SHAPE, BRDFTable, above_horizon, read_table, write_table
from gonio.physics.table.formats import format_of

_FORMAT_NAMES = {"merl": "MERL .binary", "npz": "gonio .npz", "csv": "gonio .csv"}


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
        description="Evaluate an analytic material (a material .toml file) at every bin's angles "
        "and write the table. Prints the compute time.",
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


def cmd_analytic(args) -> int:
    format_of(args.output)  # reject an unknown extension before any work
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
    )
    t_eval = time.perf_counter() - t0
    t0 = time.perf_counter()
    _write(table, args.output)
    t_write = time.perf_counter() - t0
    n = table.n_bins
    print(
        f"wrote {args.output} ({_FORMAT_NAMES[format_of(args.output)]}): {spec.get('name', path.stem)}, "
        f"{' × '.join(map(str, table.shape))} = {n:,} bins"
    )
    print(f"compute time: evaluation {t_eval:.2f} s ({n / max(t_eval, 1e-9) / 1e6:.1f} M bins/s), writing {t_write:.2f} s")
    return 0


def _summary(table: BRDFTable) -> list[str]:
    meas = table.measured
    lines = []
    nh, nd, nphi = table.shape
    lines.append(f"resolution: {nh} theta_h (square-root mapping) × {nd} theta_d × {nphi} phi_d = {table.n_bins:,} bins")
    md = table.metadata
    src = md.get("source", "unknown")
    if isinstance(md.get("material"), dict) and md["material"].get("name"):
        src += f" ({md['material']['name']})"
    lines.append(f"source: {src}; standard errors: {md.get('uncertainty', 'unknown')}")
    per = meas.reshape(-1, 3).mean(axis=0) * 100
    up = above_horizon(table.shape)
    lines.append(
        f"coverage: {table.coverage() * 100:.2f} % of bins measured in all channels "
        f"(R {per[0]:.2f} %, G {per[1]:.2f} %, B {per[2]:.2f} %); "
        f"{table.coverage(up) * 100:.2f} % of the {int(up.sum()):,} bins whose pair is above the horizon"
    )
    se = table.std_error()
    for c, name in enumerate("RGB"):
        m = meas[..., c]
        if not m.any():
            lines.append(f"{name}: no measured bins")
            continue
        v = table.mean[..., c][m]
        text = f"{name}: BRDF {v.min():.6g} … {v.max():.6g} 1/sr, median {np.median(v):.6g}"
        cnt = table.count[..., c][m]
        text += f"; samples per bin {cnt.min()} … {cnt.max()}"
        pos = m & (table.mean[..., c] > 0) & (se[..., c] > 0)
        if pos.any():
            rel = se[..., c][pos] / table.mean[..., c][pos]
            text += f"; median relative standard error {np.median(rel):.3g}"
        lines.append(text)
    return lines


def cmd_info(args) -> int:
    table = read_table(args.file)
    print(f"file: {args.file} ({_FORMAT_NAMES[format_of(args.file)]})")
    for line in _summary(table):
        print(line)
    return 0


def cmd_convert(args) -> int:
    format_of(args.output)
    if Path(args.input).resolve() == Path(args.output).resolve():
        raise InputError(args.output, "is the input file; give a different output path")
    table = read_table(args.input)
    _write(table, args.output)
    print(f"wrote {args.output} ({_FORMAT_NAMES[format_of(args.output)]}) from {args.input}")
    return 0
