"""``gonio render``: a sphere with a material or a table, by Mitsuba 3 or gonio's own preview (issue 19)."""

from __future__ import annotations

import math
import time
from pathlib import Path

from gonio.base.errors import InputError
from gonio.base.outputs import output_file
from gonio.cli import export as export_cmd


def register(sub) -> None:
    p = sub.add_parser(
        "render", help="render a sphere with a material or a table (Mitsuba 3, or gonio's one-bounce preview)",
        description="A unit sphere under a point light and a uniform environment, seen orthographically, one "
        "bounce. --renderer mitsuba (the default where Mitsuba 3 is installed: pip install 'gonio[render]') "
        "renders a material with its Mitsuba plugins (what does not map exactly is printed; --sampled renders "
        "gonio's model itself through a sampled .bsdf), a table through a .bsdf written from it, a .bsdf file as "
        "it is; --renderer preview is gonio's own evaluation (no renderer).")
    p.add_argument("input", metavar="INPUT", help="a material (.toml or a bundled name), a table (.npz, .binary, "
                   ".csv) or a .bsdf file")
    p.add_argument("-o", "--output", required=True, metavar="OUT.png", help="the picture to write (.png)")
    p.add_argument("--renderer", choices=["mitsuba", "preview"], help="default: mitsuba where it is installed")
    p.add_argument("--fill", choices=["nearest", "layer"], help="a table with unmeasured bins: how to fill them "
                   "(as gonio export --format rgl-bsdf takes it)")
    p.add_argument("--sampled", action="store_true", help="a material through a sampled .bsdf (gonio's model "
                   "exactly) rather than its Mitsuba plugins")
    p.add_argument("--size", type=int, default=256, metavar="PIXELS", help="image width and height (default 256)")
    p.add_argument("--spp", type=int, default=None, metavar="N", help="Mitsuba's samples per pixel (default 64)")
    p.add_argument("--scale", type=float, default=None, metavar="S", help="exposure: radiance times S before the "
                   "tone curve (default: from the image; give the same S to pictures meant side by side)")
    p.set_defaults(func=cmd_render)


def _has_mitsuba() -> bool:
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        return False
    return True


def cmd_render(args) -> int:
    from gonio.studies.render import bsdf_file_plugin, measured_plugin, render_mitsuba, write_png

    out = output_file(args.output, "--output", inputs=(args.input,), suffixes=(".png",))
    if args.scale is not None and not (math.isfinite(args.scale) and args.scale > 0):
        raise InputError("--scale", f"a finite exposure factor above 0, got {args.scale!r} (leave it out to take "
                         "it from the image)")
    spp = 64 if args.spp is None else args.spp
    if not 8 <= args.size <= 4096 or not 1 <= spp <= 1 << 16:
        raise InputError("--size" if not 8 <= args.size <= 4096 else "--spp", "--size 8 to 4096, --spp 1 to 65536")
    renderer = args.renderer or ("mitsuba" if _has_mitsuba() else "preview")
    if renderer == "mitsuba" and not _has_mitsuba():
        raise InputError("--renderer", "mitsuba is not installed: pip install 'gonio[render]', or --renderer preview")
    src = args.input
    is_bsdf = Path(src).suffix.lower() == ".bsdf"
    # options that do nothing for this input or renderer are refused, not ignored (issue 30)
    if renderer == "preview" and (args.spp is not None or args.sampled):
        raise InputError("--spp" if args.spp is not None else "--sampled", "is for --renderer mitsuba; the preview "
                         "evaluates gonio's model itself, once a pixel: leave it out")
    if args.sampled and (export_cmd.is_table(src) or is_bsdf):
        raise InputError("--sampled", f"is for a material; {Path(src).name} is rendered from its samples already: "
                         "leave it out")
    if renderer == "preview" and is_bsdf:
        raise InputError(src, "the preview reads tables and materials; a .bsdf file renders with --renderer mitsuba")
    t0 = time.perf_counter()
    keep = None
    if is_bsdf:
        plugin, spectral = bsdf_file_plugin(src)
        what = f"{Path(src).name} (measured)"
    else:
        f_eval, what, model = export_cmd.brdf_source(src, args.fill)
        spectral = False
        if renderer == "mitsuba" and (model is None or args.sampled):
            plugin, keep = measured_plugin(f_eval, what)
            what += ", sampled" if model is not None else ""
        elif renderer == "mitsuba":
            from gonio.physics.brdf.mitsuba import NoEquivalent, mitsuba_dict

            try:
                plugin, notes = mitsuba_dict(model)
            except NoEquivalent as e:
                raise InputError(src, f"has no Mitsuba equivalent: {e}; render it --sampled") from None
            for n in notes:
                print(f"note: {n}")
    if renderer == "mitsuba":
        img = render_mitsuba(plugin, args.size, spp, spectral)
    else:
        from gonio.studies.fitplots import render_sphere

        img = render_sphere(f_eval, args.size) + render_sphere(f_eval, args.size, environment=True)
    if keep is not None:
        keep.cleanup()
    scale = write_png(img, out, args.scale)
    print(f"wrote {out}: {what}, {renderer}, {args.size}² "
          f"{f'{spp} spp, ' if renderer == 'mitsuba' else ''}in {time.perf_counter() - t0:.1f} s (scale {scale:.4g})")
    return 0
