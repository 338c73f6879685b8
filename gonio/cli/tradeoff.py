"""``gonio tradeoff``: what accuracy costs in rig time and compute time."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    t = sub.add_parser(
        "tradeoff", help="sweep plan densities, exposures and SNR on the simulated rig; error against rig time",
        description="For six density levels of each scheme (merl-grid, uniform, specular-dense), and the densest "
        "merl-grid with more frames per exposure and other SNR targets: plan, acquire on the simulated rig with "
        "noise, reduce, compare with the true material. Writes DIR/tradeoff.csv, DIR/tradeoff.md and PNG plots of "
        "error and coverage against rig time (Pareto front marked).",
    )
    t.add_argument("--rig", required=True, choices=["sim:sphere", "sim:gonio4"], help="the simulated rig")
    t.add_argument("--material", required=True, metavar="M", help="the true material (file or bundled name)")
    t.add_argument("--out", required=True, metavar="DIR", help="output folder (new or empty)")
    # measured with `time gonio tradeoff --rig RIG --material M --out DIR --quick` on a 2-core Xeon shared with
    # other work: 64 s (sim:sphere, plastic-beckmann), 130 s (sim:gonio4, gold-ggx)
    t.add_argument("--quick", action="store_true", help="coarse levels: about 1 min on sim:sphere and 2 min on "
                   "sim:gonio4 of wall time on 2 CPU cores (the full sweeps: minutes to most of an hour)")
    t.add_argument("--keep-runs", action="store_true", help="keep every run's frames (they are deleted after reducing)")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_tradeoff)


def cmd_tradeoff(args) -> int:
    from gonio.rigs.rigfile import load_rig
    from gonio.studies.tradeoff import run_tradeoff

    rows = run_tradeoff(load_rig(args.rig), args.material, Path(args.out), args.quick, args.keep_runs, not args.quiet)
    best = min(rows, key=lambda r: r["filled_log_rms"]) if rows else None
    print(f"{len(rows)} settings measured; wrote {args.out}/tradeoff.csv, tradeoff.md, error_vs_rig_time.png, "
          "coverage_vs_rig_time.png")
    if best:
        print(f"lowest log error of the filled table {best['filled_log_rms']:.4g}: {best['scheme']} {best['settings']}, rig time "
              f"{best['rig_time_s']:.0f} s")
    return 0
