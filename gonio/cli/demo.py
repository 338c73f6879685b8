"""``gonio demo``: the main job on the built-in simulated rig."""

from __future__ import annotations

from pathlib import Path

from gonio.rigs.scenes import scene_arg


def register(sub) -> None:
    d = sub.add_parser(
        "demo", help="measure a simulated material end to end and compare with the truth",
        description="Plan, measure a white reference, acquire on the simulated rig, reduce, export a MERL table and "
        "compare it with the scene's true material. Writes the plan, the run, the tables (.npz, .binary), the "
        "report and a PNG of BRDF slices into --out, and prints the rig time, compute time, coverage and error.",
    )
    d.add_argument("--out", default="gonio-demo", metavar="DIR", help="output folder (default gonio-demo)")
    d.add_argument("--rig", default="sim:sphere", metavar="RIG",
                   help="a simulated rig with a scene: sim:sphere (the default: a 1.4 MP camera), sim:sphere-24mp "
                   "(a 24 MP DSLR), sim:gonio4, or a rig file of your own with backend = \"sim\"")
    d.add_argument("--scene", type=scene_arg, metavar="SCENE", help="the scene to measure in place of the rig's own: a file, or a "
                   "bundled one by name — sim:gonio4-aniso (brushed aluminium turned 17° on its holder: the "
                   "anisotropic path, plan --anisotropic to a 4D table and an aniso- fit; issue 31)")
    d.add_argument("--quick", action="store_true", help="a coarse plan that finishes in seconds")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=cmd_demo)


def cmd_demo(args) -> int:
    from gonio.base.outputs import output_folder
    from gonio.rigs.rigfile import load_rig
    from gonio.studies.demo import run_demo

    from gonio.rigs.scenes import resolve_scene

    output_folder(args.out, "--out")
    scene = resolve_scene(args.scene) if args.scene else None  # a path by now (scene_arg), checked to be a file
    print("\n".join(run_demo(Path(args.out), load_rig(args.rig), args.quick, args.quiet, scene=scene)))
    return 0
