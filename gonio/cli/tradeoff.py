"""``gonio tradeoff``: what accuracy costs in rig time and compute time."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    t = sub.add_parser(
        "tradeoff", help="sweep plan densities, exposures and SNR on the simulated rig; error against rig time",
        description="For six density levels of each scheme (merl-grid, uniform, specular-dense, vndf-warped), the "
        "densest merl-grid with more frames per exposure and other SNR targets, and fly scans: plan, acquire on "
        "the simulated rig with noise, reduce, compare with the true material; then an adaptive acquisition "
        "(gonio acquire --adaptive) with the longest plan's rig time for its budget, a row per round with the "
        "error it predicted and its band. Writes DIR/tradeoff.csv, DIR/tradeoff.md and PNG plots of error and "
        "coverage against rig time (Pareto front marked).",
    )
    t.add_argument("--rig", required=True, choices=["sim:sphere", "sim:gonio4"], help="the simulated rig")
    t.add_argument("--material", required=True, metavar="M", help="the true material (file or bundled name)")
    t.add_argument("--out", required=True, metavar="DIR", help="output folder (new or empty)")
    # measured with `time gonio tradeoff --rig RIG --material M --out DIR --quick` on 2 cores: 6 min 4 s (sim:sphere,
    # plastic-beckmann, its 1.4 MP camera and the fly rows, issue 17); sim:gonio4 with its 5 MP camera is slower
    # (its last measure, 130 s, was at 320 × 240)
    t.add_argument("--quick", action="store_true", help="coarse levels: about 6 min on sim:sphere of wall time on 2 "
                   "CPU cores, longer on sim:gonio4's 5 MP camera (the full sweeps: up to hours)")
    t.add_argument("--keep-runs", action="store_true", help="keep every run's frames (they are deleted after reducing)")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_tradeoff)


def cmd_tradeoff(args) -> int:
    from gonio.base.outputs import output_folder
    from gonio.rigs.rigfile import load_rig
    from gonio.studies.tradeoff import run_tradeoff

    output_folder(args.out, "--out")
    rows = run_tradeoff(load_rig(args.rig), args.material, Path(args.out), args.quick, args.keep_runs, not args.quiet)
    best = min(rows, key=lambda r: r["filled_log_rms"]) if rows else None
    print(f"{len(rows)} settings measured; wrote {args.out}/tradeoff.csv, tradeoff.md, error_vs_rig_time.png, "
          "coverage_vs_rig_time.png")
    if best:
        print(f"lowest log error of the filled table {best['filled_log_rms']:.4g}: {best['scheme']} {best['settings']}, rig time "
              f"{best['rig_time_s']:.0f} s")
    return 0
