"""``gonio plan`` and ``gonio acquire``."""

from __future__ import annotations

import argparse
from pathlib import Path

from gonio.rigs.scenes import scene_arg
from gonio.acquisition.engine import AcquireOptions, acquire, dry_run
from gonio.acquisition.planfile import read_plan, summary, write_plan
from gonio.acquisition.planner import SCHEMES, PlanOptions, make_plan
from gonio.base.errors import InputError
from gonio.base.outputs import input_file, output_file, output_folder
from gonio.base.progress import Phase
from gonio.physics.table.anisobins import ANISO_SHAPE
from gonio.rigs.rigfile import load_rig


def _stride(text: str) -> tuple[int, ...]:
    try:
        parts = tuple(int(x) for x in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) not in (3, 4) or min(parts) < 1:
        raise argparse.ArgumentTypeError(f"expected three positive strides θh,θd,φd in MERL bins (e.g. 4,4,8), or "
                                         f"with --anisotropic four θh,φh,θd,φd in its table's bins, got {text!r}")
    return parts


def _resolution4(text: str) -> tuple[int, int, int, int]:
    try:
        parts = tuple(int(x) for x in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 4 or min(parts) < 1:
        raise argparse.ArgumentTypeError(f"expected four positive bin counts θh,φh,θd,φd (e.g. 8,8,8,8), got {text!r}")
    return parts


def register(sub) -> None:
    p = sub.add_parser(
        "plan", help="plan an acquisition (pure: touches no device)",
        description="Choose targets in half/difference angles by a scheme, turn them into rig poses (listing the "
        "unreachable), plan an exposure bracket per pose from a prior material, order the poses for the least rig "
        "time, and write the plan as JSON with its rig-time estimate. Or print a plan again with --show.",
    )
    p.add_argument("--rig", metavar="RIG", help="a rig file, or sim:gonio4 / sim:sphere")
    p.add_argument("--scheme", choices=SCHEMES, default="merl-grid", help="target scheme (default merl-grid)")
    p.add_argument("--stride", type=_stride, default=None, metavar="H,D,P",
                   help="merl-grid: take every H-th θh, D-th θd, P-th φd MERL bin (default 8,8,16); with "
                   "--anisotropic four strides H,PH,D,P over its table's bins (default 1,1,1,1)")
    p.add_argument("--anisotropic", action="store_true", help="an anisotropic plan: targets in (θh, φh, θd, φd), "
                   "the sample's spin setting φh (a rig that turns its sample: sim:gonio4); reduced into a 4D table "
                   "(issue 31; decision 0042)")
    p.add_argument("--resolution", type=_resolution4, default=None, metavar="NH,NPH,ND,NPD",
                   help="with --anisotropic: the 4D table's bins of θh, φh, θd, φd (default "
                   f"{','.join(map(str, ANISO_SHAPE))}; decision 0042)")
    p.add_argument("--samples", type=int, default=512, metavar="N", help="uniform / specular-dense / vndf-warped: targets (default 512; vndf-warped: about that many, an n × n "
                   "grid per incident elevation, warped by the prior's NDF)")
    p.add_argument("--seed", type=int, default=0, help="seed of the low-discrepancy sequence (default 0)")
    p.add_argument("--snr", type=float, default=20.0, help="signal-to-noise every predicted pixel reaches (default 20)")
    p.add_argument("--prior", metavar="M", help="prior material for the brackets and the estimate (file or bundled "
                   "name; default: a generic grey plastic, and the summary says so); on a simulated rig, the scene's "
                   "own material predicts its run (sim:gonio4's scene: gold-ggx, sim:sphere's: plastic-beckmann)")
    p.add_argument("--no-optimise", action="store_true", help="keep the scheme's order (to measure what ordering saves)")
    p.add_argument("--fly", action="store_true", help="a fly scan: sweep the light arm at constant speed and take "
                   "frames while it moves (far less rig time moving and settling, for a bounded angular blur)")
    p.add_argument("--max-blur", type=float, default=0.5, metavar="DEG", help="with --fly: the most a frame's "
                   "(θh, θd, φd) may move within its exposure, degrees (default 0.5; φd as the arc Δφd · sin θh)")
    p.add_argument("--fly-range", choices=("targets", "full"), default="targets", help="with --fly: sweep over "
                   "the targets' range of the arm (default), or over all it reaches at each sweep's sample pose (the "
                   "whole circle: more coverage, more rig time)")
    p.add_argument("-o", "--output", metavar="PLAN.json", help="where to write the plan")
    p.add_argument("--show", metavar="PLAN.json", help="print the summary of an existing plan and exit")
    p.set_defaults(func=cmd_plan)

    a = sub.add_parser(
        "acquire", help="run a plan on a rig",
        description="Run a plan: move, verify, light, capture each bracket, write every frame atomically as DNG "
        "with its checksum and journal it (fsynced). Ctrl+C finishes the frame in flight and stops; --resume "
        "continues a stopped or crashed run from its journal.",
    )
    a.add_argument("--rig", required=True, metavar="RIG", help="a rig file, or sim:gonio4 / sim:sphere")
    a.add_argument("--plan", metavar="PLAN.json", help="the plan to run (not with --adaptive, which plans its rounds)")
    a.add_argument("--out", required=True, metavar="RUN", help="the run directory")
    a.add_argument("--scene", type=scene_arg, metavar="SCENE", help="scene file for a simulated rig (default: the rig's own)")
    a.add_argument("--calibration", action="append", metavar="FILE",
                   help="a calibration of this rig to record in the run's manifest (repeatable: radiometric, camera, "
                   "pose); gonio reduce uses them unless told otherwise")
    a.add_argument("--resume", action="store_true", help="continue the run in RUN from its journal")
    a.add_argument("--repair-journal", action="store_true",
                   help="with --resume: drop a journal's cut-short last line (after a backup)")
    a.add_argument("--dry-run", action="store_true",
                   help="check the plan against the rig and the disk, print the estimate, move nothing")
    a.add_argument("--reduce", metavar="TABLE",
                   help="reduce each pose as it is captured into TABLE (the progress bar shows the coverage as it "
                   "grows); needs a radiometric calibration among --calibration (or, with --resume, the run's). "
                   "The table equals gonio reduce RUN --chunk-poses 1; a stopped run's is written marked incomplete")
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    g = a.add_argument_group("adaptive acquisition (issue 20; decision 0036)")
    g.add_argument("--adaptive", action="store_true", help="no plan: a pilot, a fitted model, then rounds of the "
                   "poses predicted to lower the filled table's log error the most per second of rig time, until "
                   "--target-error, --budget, or a round buys less than --min-gain; RUN holds every round's plan, "
                   "run and table, journal.jsonl, and at the stop table.npz and material.toml")
    g.add_argument("--target-error", type=float, metavar="E", help="with --adaptive: the log error (Löw 2012) of "
                   "the table filled by nearest measured bin to stop at, as predicted from the fitted model "
                   "(e.g. 0.03)")
    g.add_argument("--budget", type=float, metavar="SECONDS", help="with --adaptive: the rig time to spend at most: "
                   "no round starts once it is spent, and the last is chosen to fit what is left (by the poses' "
                   "predicted costs: a round may end a few seconds beyond it, 8 s of 600 on gonio4)")
    g.add_argument("--min-gain", type=float, default=0.05, metavar="F", help="with --adaptive: stop when a round "
                   "lowers (or the next is predicted to lower) the predicted error by less than this fraction "
                   "(default 0.05)")
    g.add_argument("--model", metavar="FAMILY", help="with --adaptive: the model family to fit (gonio fit's names, "
                   "e.g. ggx-conductor); default: the best of gonio fit --compare on the pilot")
    a.set_defaults(func=cmd_acquire)


def cmd_plan(args) -> int:
    if args.show:
        given = [f for f, v in (("--rig", args.rig), ("-o", args.output), ("--fly", args.fly),
                                ("--anisotropic", args.anisotropic),
                                ("--prior", args.prior), ("--no-optimise", args.no_optimise)) if v]
        if given:  # they shape a new plan; --show prints one that exists (--fly was silently ignored)
            raise InputError(given[0], "does nothing with --show, which prints an existing plan: leave it out")
        input_file(args.show, "--show", "plan")
        plan, _ = read_plan(args.show)
        print("\n".join(summary(plan)))
        return 0
    missing = [what for what, given in (("--rig RIG", args.rig), ("-o PLAN.json", args.output)) if not given]
    if missing:  # name only what is missing (it said "needs --rig and -o" with --rig given)
        raise InputError("gonio plan", f"needs {' and '.join(missing)} (or --show PLAN.json to print a plan)")
    if args.samples < 1 or not args.snr > 0:
        raise InputError("gonio plan", "--samples must be >= 1 and --snr > 0")
    out = output_file(args.output, "--output")
    if (args.max_blur != 0.5 or args.fly_range != "targets") and not args.fly:
        raise InputError("--max-blur" if args.max_blur != 0.5 else "--fly-range", "applies to fly scans only; add --fly")
    if args.resolution is not None and not args.anisotropic:
        raise InputError("--resolution", "is the 4D table of an anisotropic plan; add --anisotropic")
    stride = args.stride or ((1, 1, 1, 1) if args.anisotropic else (8, 8, 16))
    if len(stride) != (4 if args.anisotropic else 3):
        raise InputError("--stride", "an anisotropic plan takes four strides H,PH,D,P (θh, φh, θd, φd)"
                         if args.anisotropic else "takes three strides H,D,P (four with --anisotropic)")
    opt = PlanOptions(args.scheme, tuple(stride), args.samples, args.seed, args.snr, prior=args.prior,
                      optimise=not args.no_optimise, fly=args.fly, max_blur=args.max_blur,
                      fly_range=args.fly_range, anisotropic=args.anisotropic,
                      table=tuple(args.resolution) if args.resolution else None)
    rig = load_rig(args.rig)
    # a bar on a terminal only (no closing line: the summary printed below is this command's record in a log)
    with Phase("plan", unit="pose") as ph:
        plan = make_plan(rig, opt, progress=ph.start)
    write_plan(plan, out)
    print("\n".join(summary(plan)))
    print(f"wrote {out}")
    return 0


def cmd_acquire(args) -> int:
    adaptive_only = [f for f, v in (("--target-error", args.target_error), ("--budget", args.budget),
                                    ("--model", args.model), ("--min-gain", args.min_gain != 0.05)) if v]
    if args.adaptive:
        return _cmd_adaptive(args)
    if adaptive_only:
        raise InputError(adaptive_only[0], "applies to an adaptive acquisition only; add --adaptive")
    if not args.plan:
        raise InputError("gonio acquire", "needs --plan PLAN.json (make one with gonio plan), or --adaptive")
    # the plan is checked before the rig is loaded, as the engine orders its checks (one plan parse more, ~30 ms
    # for a 7,614-pose plan): a user with both wrong hears about the plan first, as before
    input_file(args.plan, "--plan", "plan")
    read_plan(args.plan)
    output_folder(args.out, "--out", inputs=(args.plan,))  # before the rig is opened (a file in its place)
    opt = AcquireOptions(load_rig(args.rig), args.plan, args.out, scene=args.scene, resume=args.resume,
                         repair_journal=args.repair_journal, quiet=args.quiet,
                         calibration=tuple(args.calibration or ()))
    live = _live_reduction(args, opt) if args.reduce else None
    if args.dry_run:
        print("\n".join(dry_run(opt)))
        return 0
    if live is None:
        print("\n".join(acquire(opt)))
        return 0
    from gonio.acquisition.engine import RunStopped
    from gonio.physics.table import write_table
    from gonio.studies.compare import coverage_line

    failed = []

    def on_pose(run, pose, entries):
        # the reduction is the user's extra: a failure in it (a bug, memory) must not stop the acquisition,
        # whose frames are the data; it stops the live table, and the run goes on
        if failed:
            return None
        try:
            return live.add_pose(run, pose, entries)
        except Exception as e:  # noqa: BLE001 - any failure of the optional reduction, reported below
            failed.append(f"{type(e).__name__}: {e}")
            return "live reduction stopped"

    def write_live() -> str:
        table, rep = live.result(args.out)
        try:
            write_table(table, args.reduce)
        except OSError as e:  # a full disk stopped the run: its message (and resume hint) must still show
            return f"warning: the live table could not be written ({e.strerror or e}); gonio reduce makes it later"
        mark = "" if rep["complete"] else f" (incomplete: {'; '.join(rep['incomplete'])})"
        return (f"reduced while acquiring: {rep['frames']:,} frames of {rep['poses']:,} poses into "
                f"{rep['bins_filled']:,} bins; wrote {args.reduce}{mark}\n" + coverage_line(rep["coverage_counts"]))

    opt.on_pose = on_pose
    try:
        lines = acquire(opt)
    except RunStopped:
        if live.poses and not failed:  # what was reduced before the stop, marked incomplete, beside the hint
            print(write_live())
        raise
    print("\n".join(lines))
    if failed:
        print(f"warning: the live reduction stopped ({failed[0]}); the run is whole: gonio reduce {args.out} -o "
              f"{args.reduce} makes the table")
    else:
        print(write_live())
    return 0


def _live_reduction(args, opt):
    """The live table of ``--reduce``, its inputs checked before the run starts (the table's format, the
    radiometric calibration)."""
    from gonio.physics.table.formats import format_of
    from gonio.reduction.live import LiveReduction
    from gonio.rigs.caldocs import load_calibrations

    format_of(args.reduce)
    run_dir = Path(args.out).resolve()
    if run_dir == Path(args.reduce).resolve().parent and not run_dir.exists():
        output_folder(args.out, "--out")  # RUN/table.npz: the run makes the folder the table goes in
    else:
        output_file(args.reduce, "--reduce", inputs=(args.plan,))
    paths = list(args.calibration or ())
    if not paths and args.resume:
        from gonio.acquisition.rundir import read_manifest, recorded_calibrations

        manifest = Path(args.out) / "manifest.json"
        if manifest.is_file():
            paths = recorded_calibrations(Path(args.out), read_manifest(manifest))[0]
    cs = load_calibrations(paths, opt.rig) if paths else None
    if cs is None or cs.radiometric is None:
        raise InputError("--reduce", "needs a radiometric calibration: give --calibration FILE (gonio calibrate "
                         "white-reference or radiometric)")
    from gonio.acquisition.planner import plan_table_shape

    # the plan's table: an anisotropic plan's 4D one (issue 31), else MERL's
    shape = plan_table_shape(read_plan(args.plan)[0], args.plan)
    if format_of(args.reduce) != "npz" and len(shape) == 4:
        raise InputError(args.reduce, "an anisotropic run's table is written as .npz (or .csv): a MERL .binary "
                         "holds isotropic tables only")
    return LiveReduction(opt.rig, cs.radiometric, camera=cs.camera, stage=cs.stage, shape=shape)


def _cmd_adaptive(args) -> int:
    from gonio.studies.adaptiverun import AdaptiveOptions, run_adaptive

    for flag, given in (("--plan", args.plan), ("--reduce", args.reduce), ("--dry-run", args.dry_run),
                        ("--repair-journal", args.repair_journal)):
        if given:
            raise InputError(flag, "not with --adaptive: it plans, runs and reduces its own rounds (the table is "
                             "RUN/table.npz at the stop)")
    opt = None
    if args.target_error is not None or not args.resume:
        if args.target_error is None:
            raise InputError("--adaptive", "needs --target-error E (the filled table's log error to stop at)")
        opt = AdaptiveOptions(args.target_error, args.budget, args.min_gain, model=args.model)
    elif args.budget is not None or args.model is not None or args.min_gain != 0.05:
        raise InputError("--resume", "continues the acquisition with the settings it was started with; leave out "
                         "--budget, --model and --min-gain (or give --target-error and them as they were)")
    output_folder(args.out, "--out")  # before the rig is opened
    rig = load_rig(args.rig)
    run_adaptive(rig, args.out, opt, scene=args.scene, calibration=tuple(args.calibration or ()),
                 resume=args.resume, quiet=args.quiet, say=print)
    return 0
