"""``gonio export`` for renderers: a material as Mitsuba 3 BSDFs or pbrt-v4 materials, a table (or a material)
as an RGL ``.bsdf``
(issue 19; decision 0034). The parser is ``gonio export``'s (:mod:`gonio.cli.measure`), which hands these
formats here."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from gonio import __version__
from gonio.base.errors import InputError
from gonio.base.files import atomic_write
from gonio.base.outputs import output_file
from gonio.physics.brdf.material import anisotropic_lobe, load_material, read_material_file, resolve_material
from gonio.physics.brdf.mitsuba import NoEquivalent, mitsuba_dict, mitsuba_xml
from gonio.physics.brdf.models import isotropic_gap
from gonio.physics.brdf.pbrt import pbrt_material
from gonio.physics.table import BRDFTable, above_horizon, fill_nearest
from gonio.physics.table.anisobins import above_horizon4
from gonio.physics.table.formats import FORMATS, is_anisotropic_file, read_any_table
from gonio.physics.table.rgl import write_bsdf

#: format → the output's extension
SUFFIX = {"mitsuba": ".xml", "mitsuba-dict": ".json", "pbrt": ".pbrt", "rgl-bsdf": ".bsdf"}


#: an output's extension → its format, where --format is not given
FORMAT_OF_SUFFIX = {v: k for k, v in SUFFIX.items()}
#: --grid's default: 16 incident elevations, a 32 × 32 warped grid each
GRID = (16, 32)
#: --anisotropic: incident azimuths over [−π, π], both ends (every 15°)
N_PHI_I = 25
#: the most samples (incident elevations × N²) a .bsdf is built with: 2²¹ makes a 50 MB spectral file in a few
#: minutes and 1 GB of memory; beyond, the memory of two cores' machines runs out first
MAX_SAMPLES = 1 << 21


def grid(text: str) -> tuple[int, int]:
    """--grid N_THETA_I,N."""
    try:
        a, b = (int(x) for x in text.split(","))
    except ValueError:
        a = b = 0
    # N ≥ 3: a 2 × 2 grid's nodes are its corners, where the visible normals' density is 0 (θm = 0 and the
    # horizon), so its warp is 0/0
    if not (2 <= a <= 256 and 3 <= b <= 512):
        raise argparse.ArgumentTypeError(f"expected N_THETA_I,N: 2 to 256 incident elevations and a 3 to 512 grid, "
                                         f"got {text!r}")
    return a, b


def only_for_bsdf(args, fmt: str) -> None:
    """--grid and --rgb shape a .bsdf file only: refused, not ignored, for any other format (issue 30)."""
    if fmt == "rgl-bsdf":
        return
    for flag, given in (("--grid", args.grid is not None), ("--rgb", args.rgb),
                        ("--anisotropic", getattr(args, "anisotropic", False))):
        if given:
            raise InputError(flag, f"applies to --format rgl-bsdf only; --format {fmt} has nothing it sets: leave "
                             "it out")


def is_table(path: str) -> bool:
    return Path(path).suffix.lower() in FORMATS


def material(spec: str):
    """(the loaded material, its file) of a .toml path or a bundled name."""
    path = resolve_material(spec)
    return load_material(read_material_file(path), name=str(path)), path


def complete_table(table: BRDFTable, fill: str | None, source: str) -> BRDFTable:
    """``table`` with every bin above the horizon holding a value in every channel: measured, or from
    ``fill`` (``nearest``: :func:`fill_nearest`; ``layer``: the table's own filled layer). InputError naming
    the holes and the options where a bin is left without one."""
    up = (above_horizon4 if len(table.shape) == 4 else above_horizon)(table.shape)[..., None] & np.ones(3, dtype=bool)
    holes = up & ~table.measured
    if not holes.any():
        return table
    n = int(np.count_nonzero(holes.any(axis=-1)))
    if fill is None:
        raise InputError(source, f"{n:,} bins above the horizon are not measured, and a .bsdf has no place to mark "
                         "them: give --fill nearest (each takes its nearest measured bin) or --fill layer (the "
                         "table's own filled layer)")
    if fill == "layer":
        if table.filled is None:
            raise InputError(source, "has no filled layer for --fill layer: use --fill nearest, or write one first "
                             "(gonio export TABLE -o FILLED.npz --fill nearest)")
        values, mask = table.filled.values, table.filled.mask
    else:
        values, mask = fill_nearest(table)
    left = holes & ~mask
    if left.any():
        raise InputError(source, f"{int(np.count_nonzero(left.any(axis=-1))):,} bins above the horizon are neither "
                         f"measured nor filled by --fill {fill}: use --fill nearest")
    out = table.copy()
    idx = np.nonzero(holes.any(axis=-1))
    w = holes[idx].astype(np.float64)  # only the channels without a measured value
    out.add(idx, values[idx], weights=w)
    return out


def table_evaluator(table: BRDFTable):
    """The table's BRDF at direction pairs, for a renderer: its trilinear lookup, negative values (noise about a
    zero BRDF, which a renderer's sampling weights must never see) as 0, as the MERL export writes them."""
    method = "linear" if len(table.shape) == 4 else "trilinear"  # an anisotropic table's quadrilinear lookup

    def f_eval(wi, wo):
        return np.maximum(table.lookup(wi, wo, method)[0], 0.0)

    return f_eval


def brdf_source(source: str, fill: str | None):
    """(the BRDF f(wi, wo), what it is in words, the material or None) of a table (filled by ``fill``,
    :func:`complete_table`) or a material (.toml or a bundled name): what a .bsdf export and gonio render take."""
    if is_table(source):
        f_eval = table_evaluator(complete_table(read_any_table(source), fill, source))
        return f_eval, f"table {Path(source).name}" + (f", unmeasured bins filled ({fill})" if fill else ""), None
    if fill:
        raise InputError("--fill", "is for a table; a material has a value everywhere")
    model, path = material(source)
    return model.eval, f"material {Path(path).name}", model


def refuse_anisotropic(source: str, model) -> None:
    """An anisotropic material (αx ≠ αy, either lobe) has no isotropic .bsdf, which stores one incident azimuth:
    refused, with the size of what the file would get wrong (isotropic_gap), not written as an approximation."""
    d = anisotropic_lobe(model)
    if d is None:
        return
    gap = isotropic_gap(model)
    raise InputError(source, f"is anisotropic (alpha_x {d.alpha_x:g}, alpha_y {d.alpha_y:g}); an isotropic .bsdf "
                     f"(one incident azimuth) would differ from it by a median {gap['median']:.0%} "
                     f"(p99 {gap['p99']:.0%}) over direction pairs with theta_i, theta_o <= 70 deg: give --anisotropic "
                     "for an anisotropic .bsdf, or export it with --format mitsuba or --format pbrt "
                     "(alpha_u/alpha_v, uroughness/vroughness)")


def export_for_renderer(args, fmt: str) -> int:
    """gonio export INPUT --format mitsuba|mitsuba-dict|rgl-bsdf -o OUT (module docstring)."""
    source = args.table
    want = SUFFIX[fmt]
    if Path(args.output).suffix.lower() != want:
        raise InputError(args.output, f"--format {fmt} writes a {want} file; give an output ending in {want}")
    only_for_bsdf(args, fmt)
    out = output_file(args.output, "--output", inputs=(source,))
    if fmt != "rgl-bsdf":
        if is_table(source):
            raise InputError(source, f"is a table; --format {fmt} exports a material (fit one with gonio fit, or "
                             "export the table with --format rgl-bsdf)")
        if args.fill:
            raise InputError("--fill", f"is for tables; --format {fmt} exports a material")
        model, path = material(source)
        name = Path(path).stem
        head = [f"gonio {__version__} export of {path}"]
        try:
            if fmt == "mitsuba":
                text, notes = mitsuba_xml(model, name, head)
            elif fmt == "pbrt":
                text, notes = pbrt_material(model, name, head + [f'use it with: NamedMaterial "{name}"'])
            else:
                d, notes = mitsuba_dict(model)
                text = json.dumps(d, indent=2) + "\n"
        except NoEquivalent as e:
            renderer = "pbrt-v4" if fmt == "pbrt" else "Mitsuba"
            raise InputError(source, f"has no {renderer} equivalent: {e}") from None
        atomic_write(out, text.encode())
        for n in notes:
            print(f"note: {n}")
        print(f"wrote {out}")
        return 0
    n_theta, n = args.grid or GRID
    n_phi = N_PHI_I if args.anisotropic else 1
    if n_theta * n * n * n_phi > MAX_SAMPLES:
        mb = n_theta * n * n * n_phi * (8 if args.rgb else 11) * 4 / 1e6
        raise InputError("--grid", f"{n_theta},{n} is {n_theta * n * n * n_phi:,} samples (a file of about {mb:,.0f} "
                         f"MB); at most {MAX_SAMPLES:,} (e.g. 32,256 or 128,128"
                         + (f"; --anisotropic takes {n_phi} azimuths of it: e.g. 16,64)" if args.anisotropic else ")"))
    if is_table(source) and not args.anisotropic and is_anisotropic_file(source):
        raise InputError(source, "is an anisotropic table (four bin axes): an isotropic .bsdf stores one incident "
                         "azimuth; give --anisotropic for an anisotropic .bsdf")
    t0 = time.perf_counter()
    f_eval, what, model = brdf_source(source, args.fill)
    if not args.anisotropic:
        refuse_anisotropic(source, model)
    what += ", sampled" if model is not None else ""
    if args.anisotropic:
        from gonio.physics.table.rgl import write_tensor_file
        from gonio.physics.table.rglaniso import build_bsdf_aniso

        desc = (f"gonio {__version__} export: {what}; anisotropic: {n_phi} incident azimuths, {n_theta} incident "
                f"elevations, {n}x{n} warped grid")
        size = write_tensor_file(out, build_bsdf_aniso(f_eval, desc, n_theta_i=n_theta, n_phi_i=n_phi, n=n,
                                                       rgb=args.rgb))
        print(f"wrote {out}: {desc} ({size / 1e6:.2f} MB, {time.perf_counter() - t0:.1f} s)")
        return 0
    desc = f"gonio {__version__} export: {what}; {n_theta} incident elevations, {n}x{n} warped grid"
    size = write_bsdf(out, f_eval, desc, n_theta_i=n_theta, n=n, rgb=args.rgb)
    print(f"wrote {out}: {desc} ({size / 1e6:.2f} MB, {time.perf_counter() - t0:.1f} s)")
    return 0
