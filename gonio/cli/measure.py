"""``gonio reduce``, ``gonio export``, ``gonio compare``, ``gonio calibrate white-reference``."""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from pathlib import Path

from gonio.rigs.scenes import scene_arg
from gonio.base.errors import GonioError, InputError
from gonio.base.files import atomic_write
from gonio.base.outputs import input_file, input_folder, output_file, output_folder
from gonio.cli import export as export_cmd
from gonio.physics.brdf import load_material, resolve_material
from gonio.physics.table import FilledLayer, fill_nearest, filled_side_file, write_table
from gonio.physics.table.formats import format_of, read_any_table
from gonio.rigs.rigfile import load_rig
from gonio.studies.compare import (
    compare,
    coverage_line,
    material_table,
    metrics_json,
    negative_mean_lines,
    report_lines,
)


def register(sub) -> None:
    r = sub.add_parser(
        "reduce", help="reduce a run's raw brackets to a BRDF table",
        description="Decode every frame of a run (rawpy), merge each bracket (inverse-variance HDR), turn radiance "
        "into BRDF with the radiometric calibration and the rig's kinematics, and bin the samples into a table with "
        "a standard error per bin. Frames whose checksum fails are reported and skipped. A run that is not complete "
        "(killed or stopped before its end, being written, frames missing or damaged) is reported, its table is not "
        "written and the exit status is 1; with --allow-incomplete its table is written, marked so (metadata "
        "'complete': false, 'incomplete': why), and the exit status is 0.",
    )
    r.add_argument("run", metavar="RUN", nargs="+",
                   help="a run directory (gonio acquire --out); several (a material library) with -o a folder")
    r.add_argument("-o", "--output", required=True, metavar="TABLE",
                   help="the table to write (.npz keeps every statistic); with several runs a folder, where each "
                   "run's table is RUN_NAME.npz")
    r.add_argument("--calibration", action="append", metavar="FILE",
                   help="a calibration file (repeatable, one of each kind: radiometric, camera, pose); default: the "
                   "run manifest's calibrations, else RUN/calibration.json")
    r.add_argument("--rig", metavar="RIG", help="the rig file (default: the one the run's manifest names)")
    r.add_argument("--allow-incomplete", action="store_true",
                   help="write the table of a run that is not complete (killed or stopped before its end, frames "
                   "missing or damaged), marked so, and exit 0; without this such a run's table is not written and "
                   "the exit status is 1")
    r.add_argument("--dask", action="store_true",
                   help="reduce on a Dask cluster: the one at --scheduler, or else a LocalCluster on this machine; "
                   "needs pip install 'gonio[dask]'")
    r.add_argument("--scheduler", metavar="ADDRESS",
                   help="with --dask: the scheduler's address, tcp://HOST:8786 (the runs must be at the same paths "
                   "on every worker)")
    r.add_argument("--chunk-poses", type=int, default=None, metavar="N",
                   help="poses per chunk (a Dask task; default 8 with --dask, the whole run without): the same "
                   "chunks give the same table bit for bit, with or without Dask")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_reduce)

    e = sub.add_parser(
        "export", help="write a table in another format (MERL, npz, CSV, RGL .bsdf) or a material as Mitsuba 3 BSDFs",
        description="Write a table as MERL .binary (unmeasured bins negative), .npz or .csv. --fill nearest adds a "
        "hole-filled layer (each unmeasured bin above the horizon takes its nearest measured bin's value), kept apart: "
        "in .npz as the arrays filled_mean and filled_mask, in .binary written into the holes with the mask beside "
        "it in OUT.filled.npz. For a renderer: --format rgl-bsdf writes a table (or a material, sampled) as an RGL "
        "material-database .bsdf, which Mitsuba's and pbrt-v4's 'measured' BSDFs read; --format mitsuba (.xml, a "
        "scene-file <bsdf>), mitsuba-dict (.json, for mi.load_dict) or pbrt (.pbrt, pbrt-v4 MakeNamedMaterial "
        "lines) writes a material (fitted by gonio fit, or bundled) for that renderer, and says what does not map "
        "exactly.",
    )
    e.add_argument("table", metavar="INPUT", help="a table (.binary, .npz, .csv); for mitsuba, mitsuba-dict and pbrt "
                   "a material (.toml or a bundled name), which rgl-bsdf takes too")
    e.add_argument("--format", choices=["merl", "npz", "csv", *sorted(export_cmd.SUFFIX)],
                   help="output format (default: from OUT's extension)")
    e.add_argument("-o", "--output", required=True, metavar="OUT", help="output file")
    e.add_argument("--fill", choices=["nearest", "layer"], help="nearest: add a flagged, hole-filled layer (for "
                   "rgl-bsdf: fill the holes so, since a .bsdf cannot flag them); layer: rgl-bsdf with the table's "
                   "own filled layer. rgl-bsdf refuses a table with holes without it")
    e.add_argument("--grid", type=export_cmd.grid, default=None, metavar="N_THETA_I,N",
                   help="rgl-bsdf: incident elevations and the warped grid's size per elevation (default 16,32; the "
                   "error between nodes falls about 4 times each time N doubles, and the file grows 4 times)")
    e.add_argument("--rgb", action="store_true", help="rgl-bsdf: RGB values (the field Mitsuba's RGB variants read) "
                   "in place of spectra (which its spectral variants and pbrt-v4 read)")
    e.add_argument("--anisotropic", action="store_true", help="rgl-bsdf: an anisotropic file, the incident azimuth "
                   f"sampled at {export_cmd.N_PHI_I} nodes over the whole turn (an anisotropic material or 4D table "
                   "needs it; issue 31)")
    e.set_defaults(func=cmd_export)

    c = sub.add_parser(
        "compare", help="compare a table with a material or a reference table",
        description="Coverage, cosine-weighted RMS (Ngan 2005), log error (Löw 2012), relative-error percentiles and "
        "z-scores of the differences against the table's own standard errors.",
    )
    c.add_argument("table", metavar="TABLE", help="the measured table")
    g = c.add_mutually_exclusive_group(required=True)
    g.add_argument("--material", metavar="M", help="a material file or bundled name: each bin compared with what "
                   "`gonio table analytic` puts there (the material at the bin's centre, or its average over the bin "
                   "with --samples)")
    g.add_argument("--reference", metavar="OTHER", help="another table (its measured bins only, never a filled layer)")
    c.add_argument("--samples", type=int, default=1, metavar="N",
                   help="with --material: average N³ Gauss-Legendre points per bin (default 1: the bin's centre)")
    c.add_argument("--json", metavar="FILE", help="also write the metrics as JSON")
    c.set_defaults(func=cmd_compare)

    cal = sub.add_parser("calibrate", help="calibration measurements",
                         description="Calibration measurements, in this order: camera (intrinsics), pose (the "
                         "stage's zeros and the sample's place), light (the arm's zero and the lamp's place), "
                         "radiometric (dark frames, linearity, saturation, the light's warm-up and the white "
                         "reference); white-reference: the white reference alone; show: print a calibration file. "
                         "A geometric estimate within 2σ of nominal keeps the nominal value. Each writes its file, "
                         "its frames in <stem>.frames/ and, on a simulated rig, its scene in <stem>-scene.toml "
                         "beside it; a refused calibration writes nothing.")
    csub = cal.add_subparsers(dest="calibrate_command", metavar="KIND", required=True)
    w = csub.add_parser("white-reference", help="radiometric calibration from a white reference target",
                        description="Capture a bracket of a Lambertian target of known albedo at the rig's current "
                        "pose (a simulated rig renders one in place of its sample) and write the calibration "
                        "K = sensitivity × intensity per channel, with its standard error. The frames are kept in "
                        "CAL.frames/ with their checksums (a simulated rig's scene in CAL-scene.toml).")
    w.add_argument("--rig", required=True, metavar="RIG", help="a rig file, or sim:gonio4 / sim:sphere")
    w.add_argument("--albedo", type=float, default=0.98, help="the target's albedo (default 0.98)")
    w.add_argument("--scene", type=scene_arg, metavar="SCENE", help="simulated rigs: the scene whose sensor and light to use "
                   "(default: the rig's own); its material is replaced by the target")
    w.add_argument("-o", "--output", required=True, metavar="CAL.json", help="the calibration file to write")
    w.set_defaults(func=cmd_white_reference)

    rd = csub.add_parser(
        "radiometric", help="dark frames, linearity, saturation, warm-up and the white reference",
        description="With a Lambertian target of known albedo in the sample's place (a simulated rig renders one): "
        "dark frames at each exposure of a sweep (black level per CFA site, read noise, dark current); wait until "
        "the light is stable (reports the drift); an exposure sweep (linearity deviation per channel); the "
        "saturation level per gain; the light's intensity per channel K from the unsaturated frames. Every frame "
        "is kept in CAL.frames/ with its checksum (a simulated rig's scene in CAL-scene.toml); a linearity "
        "deviation beyond --linearity-tolerance, a saturated reference or a light that does not settle writes "
        "nothing.")
    rd.add_argument("--rig", required=True, metavar="RIG", help="a rig file, or sim:gonio4 / sim:sphere")
    rd.add_argument("--albedo", type=float, default=0.98, help="the target's albedo (default 0.98)")
    rd.add_argument("--exposure", type=float, metavar="S",
                    help="the reference exposure, the sweep's middle (default: half of full scale on the target)")
    rd.add_argument("--gain", type=float, action="append", metavar="G",
                    help="a gain whose saturation level to measure (repeatable; default 1)")
    rd.add_argument("--warmup-timeout", type=float, default=1800.0, metavar="S",
                    help="rig seconds to wait for the light to settle (default 1800)")
    rd.add_argument("--warmup-tolerance", type=float, default=1e-3, metavar="F",
                    help="relative change over 30 s below which the light counts as stable (default 1e-3)")
    rd.add_argument("--linearity-tolerance", type=float, default=0.01, metavar="F",
                    help="the largest linearity deviation accepted, relative (default 0.01: 1 %%); a sensor beyond "
                    "it is refused and nothing is written")
    rd.add_argument("--camera", metavar="CAM.json", help="camera calibration for the reference's geometry")
    rd.add_argument("--pose", metavar="POSE.json", help="pose calibration for the reference's geometry")
    rd.add_argument("--scene", type=scene_arg, metavar="SCENE", help="simulated rigs: the scene whose sensor and light to use "
                    "(default: the rig's own); its material is replaced by the target")
    rd.add_argument("-o", "--output", required=True, metavar="CAL.json", help="the calibration file to write")
    rd.set_defaults(func=cmd_radiometric)

    cc = csub.add_parser(
        "camera", help="camera intrinsics and distortion from ChArUco board images",
        description="Pose a ChArUco board on the sample holder at a spread of angles and capture it (a simulated rig "
        "renders it; a real rig needs it mounted; a simulated rig without a stage shows it held in front of the "
        "sample), or read a folder of raw images of it (--images); detect its "
        "corners (OpenCV aruco) and fit the camera: focal length, principal point and k1, k2 for a wide field; for "
        "the narrow field of a goniometer's long lens only the focal length, its scale fixed by the rig's "
        "camera-to-sample distance. Images without a usable board are listed with the reason.")
    cc.add_argument("--rig", required=True, metavar="RIG", help="a rig file, or sim:gonio4 / sim:sphere")
    cc.add_argument("--images", metavar="FOLDER", help="calibrate from these raw images instead of capturing")
    _board_arguments(cc)
    cc.add_argument("--distance-tolerance-mm", type=float, default=1.0, metavar="MM",
                    help="uncertainty of the rig's camera-to-sample distance (default 1 mm)")
    cc.add_argument("--scene", type=scene_arg, metavar="SCENE", help="simulated rigs: the scene whose camera and light to use "
                    "(default: the rig's own); the board replaces its material")
    cc.add_argument("-o", "--output", required=True, metavar="CAM.json", help="the calibration file to write")
    cc.set_defaults(func=cmd_camera)

    cp = csub.add_parser(
        "pose", help="each sample axis's zero offset and the sample's tilt and offset, from board views",
        description="Capture a ChArUco board on the sample holder at a spread of stage poses (or read such images, "
        "which must record their stage positions: gonio's own DNGs do) and fit, by bundle adjustment of the board "
        "corners, the zero offset of the yaw, tilt and spin axes, the sample's tilt and its offset from the "
        "rotation centre, each with its uncertainty. Give the camera calibration (--camera) first: the fit holds "
        "the camera at it. A sphere rig (no stage): the sphere's centre from its silhouette under four lights.")
    cp.add_argument("--rig", required=True, metavar="RIG", help="a rig file, or sim:gonio4 / sim:sphere")
    cp.add_argument("--camera", metavar="CAM.json", help="camera calibration (default: the nominal camera)")
    cp.add_argument("--images", metavar="FOLDER", help="board images captured by gonio at known stage poses")
    _board_arguments(cp)
    cp.add_argument("--scene", type=scene_arg, metavar="SCENE", help="simulated rigs: the scene (default: the rig's own); the board "
                    "replaces its material")
    cp.add_argument("-o", "--output", required=True, metavar="POSE.json", help="the calibration file to write")
    cp.set_defaults(func=cmd_pose)

    cl = csub.add_parser(
        "light", help="the light arm's zero and the lamp's place on it, from a mirror's spot",
        description="With a flat mirror in the sample's place (a simulated rig renders one), capture the light's "
        "reflection at near-specular poses and fit the spot's image positions: the light arm's zero, the lamp's "
        "height and its radial displacement, each with its uncertainty. Writes the pose calibration --pose with "
        "the light added (the classic goniometer alignment on the specular peak). On a sphere rig the sample is a "
        "mirror sphere and the lamp's image on it is fitted at a spread of arm angles.")
    cl.add_argument("--rig", required=True, metavar="RIG", help="a rig file, or sim:gonio4 / sim:sphere")
    cl.add_argument("--pose", metavar="POSE.json", help="the stage's pose calibration (needed where there is a "
                    "sample stage; a sphere rig has none)")
    cl.add_argument("--camera", metavar="CAM.json", help="camera calibration (default: the nominal camera)")
    cl.add_argument("--scene", type=scene_arg, metavar="SCENE", help="simulated rigs: the scene (default: the rig's own); the "
                    "mirror replaces its material")
    cl.add_argument("-o", "--output", required=True, metavar="POSE.json", help="the pose calibration to write")
    cl.set_defaults(func=cmd_light)

    sh = csub.add_parser("show", help="print a calibration file", description="Print a calibration file: what was "
                         "measured, each estimate with its uncertainty, and its inputs, each frame checked against "
                         "its recorded checksum (a changed one is refused as damage).")
    sh.add_argument("file", metavar="FILE", help="a calibration file")
    sh.add_argument("--rig", metavar="RIG", help="refuse the file unless it is a calibration of this rig")
    sh.set_defaults(func=cmd_show)


def _manifest_rig(run_arg: str, manifest: dict):
    """The rig a run's manifest names, checked to be the file the run was measured with (its sha256): a rig
    file since removed, or another file now at that path (a relative path read from another folder, an edited
    rig), was reduced without a word."""
    spec = manifest["rig"]["spec"]
    try:
        rig = load_rig(spec)
    except InputError as e:
        raise InputError(run_arg, f"its manifest names the rig {spec!r}, which cannot be read ({e.message}); give "
                         "the rig the run was measured on with --rig FILE") from None
    want = manifest["rig"].get("sha256")
    if want and rig.sha256 != want and spec.startswith("sim:"):  # the bundled rig of another gonio version
        print(f"note: {spec} is not the file the run was measured with (this gonio's bundled rig differs)")
    elif want and rig.sha256 != want:
        raise InputError(run_arg, f"its manifest names the rig {spec!r}, but that file is not the one the run was "
                         "measured with (its sha256 differs); give the rig it was measured on with --rig FILE")
    return rig


def _reduce_inputs(run_arg: str, args):
    """A run's directory, rig and calibrations, as ``gonio reduce`` finds them."""
    from gonio.acquisition.rundir import read_manifest, recorded_calibrations
    from gonio.rigs.caldocs import load_calibrations

    run = Path(run_arg)
    if not (run / "manifest.json").is_file():
        raise InputError(run_arg, "is not a run directory (no manifest.json)")
    manifest = read_manifest(run / "manifest.json")
    rig = load_rig(args.rig) if args.rig else _manifest_rig(run_arg, manifest)
    paths = list(args.calibration or [])
    if not paths:
        recorded, notes = recorded_calibrations(run, manifest)  # the run's own copies (it may have moved)
        for n in notes:
            print(f"note: {n}")
        paths = recorded if recorded else [run / "calibration.json"]
        if not recorded and not paths[0].is_file():
            import shlex

            spec = shlex.quote(args.rig or manifest["rig"]["spec"])
            where = shlex.quote(str(paths[0]))
            raise InputError(str(paths[0]), f"no such calibration file (the run's manifest records none); make one "
                             f"with `gonio calibrate white-reference --rig {spec} -o {where}` (or `gonio calibrate "
                             "radiometric`), or give --calibration FILE")
    cs = load_calibrations(paths, rig)
    if cs.radiometric is None:
        raise InputError(str(paths[0]), "no radiometric calibration among the calibration files; give --calibration "
                         "(gonio calibrate radiometric, or white-reference)")
    return run, rig, cs


def cmd_reduce(args) -> int:
    from gonio.reduction.reducer import reduce_run

    if args.chunk_poses is not None and args.chunk_poses < 1:
        raise InputError("--chunk-poses", f"expected a number of poses >= 1, got {args.chunk_poses}")
    runs = list(args.run)
    for r in runs:
        input_folder(r, "RUN", "run directory")
    twice = next((r for k, r in enumerate(runs) if any(Path(r).resolve() == Path(q).resolve() for q in runs[:k])),
                 None)
    if twice is not None:
        raise InputError(twice, "is given twice; name each run once")
    if len(runs) > 1:
        outdir = Path(args.output)
        if (outdir.exists() and not outdir.is_dir()) or outdir.suffix in (".npz", ".binary", ".csv"):
            raise InputError(args.output, "with several runs -o names a folder (each run's table is RUN_NAME.npz)")
        names = [Path(r).resolve().name for r in runs]
        if len(set(names)) != len(names):
            raise InputError(args.output, "two runs share a folder name; their tables would be one file")
        output_folder(outdir, "--output", inputs=runs)
        outputs = [outdir / f"{n}.npz" for n in names]
        for o in outputs:
            if o.exists() and not o.is_file():
                raise InputError(str(o), "is not a file; the run's table goes there: move it or choose another -o")
    else:
        format_of(args.output)
        outputs = [output_file(args.output, "--output")]
    if args.scheduler and not args.dask:
        raise InputError("--scheduler", "is the address of a Dask scheduler: give --dask too")
    inputs = [_reduce_inputs(r, args) for r in runs]  # every input checked before any work
    if len(runs) > 1:
        Path(args.output).mkdir(parents=True, exist_ok=True)
    incomplete = []
    with contextlib.ExitStack() as stack:
        if args.dask:
            from gonio.reduction.distributed import CHUNK_POSES, RunJob, client_for, gather_run, submit_runs

            client = client_for(args.scheduler, stack)
            print(f"dask: {client.scheduler.address}, {len(client.scheduler_info()['workers'])} workers")
            handles = submit_runs([RunJob(run, rig, cs.radiometric, camera=cs.camera, stage=cs.stage)
                                   for run, rig, cs in inputs], client, args.chunk_poses or CHUNK_POSES)
        # each run written and reported as it is done (a library's tables are never all in memory at once)
        for k, ((run, rig, cs), out) in enumerate(zip(inputs, outputs)):
            t1 = time.perf_counter()
            if args.dask:
                table, rep = gather_run(client, handles[k], progress=not args.quiet and sys.stderr.isatty())
            else:
                bars = []

                def progress(total):
                    from tqdm import tqdm

                    bars.append(tqdm(total=total, unit="pose", desc="reduce", file=sys.stderr, dynamic_ncols=True,
                                     disable=None))
                    return bars[0].update

                try:
                    table, rep = reduce_run(run, rig, cs.radiometric, progress=None if args.quiet else progress,
                                            camera=cs.camera, stage=cs.stage, chunk_poses=args.chunk_poses)
                finally:
                    for b in bars:
                        b.close()
            dt = time.perf_counter() - t1
            table.metadata["calibrations"] = cs.records
            write = rep["complete"] or args.allow_incomplete  # a partial table only when asked for (issue 30)
            if write:
                write_table(table, out)
            if len(runs) > 1:
                print(f"{run}:")
            for p in rep["problems"]:
                print(f"warning: {p}")
            if len(table.shape) == 3:
                _warn_anisotropic_sample(run)
            se = rep["median_relative_stderr"]
            print(f"reduced {rep['frames']:,} frames of {rep['poses']:,} poses: {rep['samples']:,} samples into "
                  f"{rep['bins_filled']:,} bins; "
                  + (f"median relative standard error {100 * se:.2f} %" if math.isfinite(se) else
                     "no measured bin with a positive mean, so no relative standard error"))
            kept = format_of(out) == "npz"  # the one format with metadata: a .binary or .csv cannot say it
            if not rep["complete"]:
                print(f"incomplete run: {'; '.join(rep['incomplete'])}; "
                      + ("not written (--allow-incomplete writes it, marked)" if not write else
                         "the table says so (metadata 'incomplete')" if kept else
                         f"a {out.suffix} table cannot say so (write .npz to keep the mark)"))
                incomplete.append((run, rep, out, kept))
            print(coverage_line(rep["coverage_counts"]))
            for line in negative_mean_lines(rep["negative_means"]):
                print(line)
            # on a cluster the runs' tasks run together: a run's time is the wait for its last chunk
            what = " (waiting for its chunks on the cluster)" if args.dask else ""
            print(f"compute time {dt:.2f} s{what} ({rep['pixels'] / 1e6 / max(dt, 1e-9):.1f} MP/s, "
                  f"{rep['frames'] / max(dt, 1e-9):.1f} frames/s)" + (f"; wrote {out}" if write else ""))
    if incomplete and not args.allow_incomplete:
        run, rep, out, kept = incomplete[0]
        more = f" (and {len(incomplete) - 1} more runs)" if len(incomplete) > 1 else ""
        raise IncompleteRun(f"{run}: the run is incomplete: {'; '.join(rep['incomplete'])}{more}. Its table was not "
                            f"written: gonio acquire --resume completes the run, or --allow-incomplete writes {out} "
                            "as it is, marked incomplete")
    return 0


def _warn_anisotropic_sample(run: Path) -> None:
    """An isotropic reduction of a run whose simulated scene renders an anisotropic material: the table averages the
    material's variation with φh away (what the run cannot show: its plan fixed no φh). A real rig's run names no
    material, so only a simulated one is checked; its plan's summary said so before it ran, when its prior was."""
    from gonio.acquisition.rundir import read_manifest
    from gonio.physics.brdf import anisotropic_lobe
    from gonio.rigs.scenes import scene_material

    scene = read_manifest(run / "manifest.json").get("scene")
    # the manifest's reader checks what the reduction needs; the scene is a simulated run's aid only, so a
    # missing or malformed one (a string, a path that is gone) means no warning, not an error
    path = scene.get("path") if isinstance(scene, dict) else None
    if not isinstance(path, str) or not Path(path).is_file():
        return
    try:
        lobe = anisotropic_lobe(scene_material(Path(path))[0])
    except InputError:  # a scene changed since: the run's own reduction is not the place to report it
        return
    if lobe is not None:
        print(f"warning: the run's scene renders an anisotropic material (alpha_x {lobe.alpha_x:g}, alpha_y "
              f"{lobe.alpha_y:g}); this isotropic table averages its variation with the half vector's azimuth φh "
              "away: measure it with gonio plan --anisotropic (sim:gonio4)")


class IncompleteRun(GonioError):
    """``gonio reduce`` of a run that is not complete: its table is not written (a partial table is written,
    marked so, only with --allow-incomplete), and the exit status is 1 (the run can be completed; 2 is kept
    for bad input)."""

    exit_status = 1


def cmd_export(args) -> int:
    fmt = args.format or export_cmd.FORMAT_OF_SUFFIX.get(Path(args.output).suffix.lower()) or format_of(args.output)
    if fmt in export_cmd.SUFFIX:
        return export_cmd.export_for_renderer(args, fmt)
    export_cmd.only_for_bsdf(args, fmt)
    if args.fill == "layer":
        raise InputError("--fill", "layer is for --format rgl-bsdf; a table's filled layer is kept as it is")
    if not export_cmd.is_table(args.table):
        raise InputError(args.table, f"is not a table file; --format {fmt} exports a table (gonio table analytic "
                         "makes one from a material; a material exports with --format mitsuba, pbrt or rgl-bsdf)")
    ext = {"merl": ".binary", "npz": ".npz", "csv": ".csv"}[fmt]
    if Path(args.output).suffix.lower() != ext:
        raise InputError(args.output, f"--format {fmt} writes {ext} files; give an output ending in {ext}")
    input_file(args.table, "INPUT", "table")
    output_file(args.output, "--output", inputs=(args.table,))
    if args.fill and fmt == "csv":  # before the table is read and filled
        raise InputError(args.output, "--fill is not written to CSV (it has no place for a flag); use .npz or .binary")
    table = read_any_table(args.table)
    if len(table.shape) == 4 and (fmt == "merl" or args.fill):
        raise InputError(args.table, "is an anisotropic table (four bin axes): "
                         + ("a MERL .binary holds isotropic tables; write .npz or .csv" if fmt == "merl" else
                            "--fill writes no layer for it (nearest filling across φh would hide the anisotropy)"))
    if not args.fill:
        n = write_table(table, args.output)
        print(f"wrote {args.output}" + (f" ({n} negative means written as 0)" if n else ""))
        if table.filled is not None:
            kept = {"npz": "kept, flagged", "merl": f"kept, flagged in {filled_side_file(args.output)}",
                    "csv": "not written (a CSV cannot flag it)"}[fmt]
            print(f"note: {args.table} holds a filled layer: {kept}")
        return 0
    vals, mask = fill_nearest(table)
    table.filled = FilledLayer(vals, mask, "nearest")
    write_table(table, args.output)  # the layer kept apart: .npz arrays, or a .binary's side file
    if fmt == "merl":
        print(f"note: {int(mask.any(axis=-1).sum()):,} bins were filled, not measured; their mask is in "
              f"{filled_side_file(args.output)} (keep it beside the .binary: gonio reads the filled bins as filled "
              "only with it)")
    print(f"wrote {args.output} with a filled layer ({int(mask.any(axis=-1).sum()):,} bins, flagged)")
    return 0


def cmd_compare(args) -> int:
    if not 1 <= args.samples <= 16:
        raise InputError("--samples", f"expected 1 to 16 points per bin and axis, got {args.samples}")
    if args.samples != 1 and not args.material:
        raise InputError("--samples", "applies to --material only (a --reference table holds its own bin values)")
    input_file(args.table, "TABLE", "table")
    if args.json:  # before the work, not after it
        output_file(args.json, "--json", inputs=(args.table, args.reference))
    table = read_any_table(args.table)  # either kind: an anisotropic table is compared in 4D
    if args.material:
        path = resolve_material(args.material)
        ref, ref_meas = material_table(load_material(path), table.shape, samples=args.samples), None
        what = (f"the material's average over each bin ({args.samples}³ points)" if args.samples > 1
                else "the material at each bin's centre")
    else:
        other = read_any_table(args.reference)
        if other.shape != table.shape:
            raise InputError(args.reference, f"resolution {other.shape} differs from the table's {table.shape}")
        ref, ref_meas = other.mean, other.measured
        what = f"{args.reference}, its measured bins" + (" (not its filled layer)" if other.filled is not None else "")
    m = compare(table, ref, ref_meas)
    m["reference"] = what
    print("\n".join(report_lines(m)))
    if args.json:
        atomic_write(args.json, metrics_json(m).encode())  # strict JSON: a metric without a value is null
    return 0


def cmd_white_reference(args) -> int:
    from gonio.calibration.white import measure_white_reference

    if not 0 < args.albedo <= 1:
        raise InputError("--albedo", f"expected an albedo in (0, 1], got {args.albedo}")
    _output_folder(args.output)
    cal = measure_white_reference(load_rig(args.rig), args.albedo, Path(args.output), scene=args.scene)
    print(f"K (sensitivity × intensity) = R {cal.k_rgb[0]:.6g} ± {cal.k_stderr[0]:.2g}, G {cal.k_rgb[1]:.6g} ± "
          f"{cal.k_stderr[1]:.2g}, B {cal.k_rgb[2]:.6g} ± {cal.k_stderr[2]:.2g}; wrote {args.output}")
    return 0


def cmd_radiometric(args) -> int:
    from gonio.calibration.radiometric import RadiometricOptions, radiometric
    from gonio.calibration.show import show_lines

    _output_folder(args.output)
    opts = RadiometricOptions(albedo=args.albedo, exposure_s=args.exposure, gains=tuple(args.gain or (1.0,)),
                              warmup_timeout_s=args.warmup_timeout, warmup_tolerance=args.warmup_tolerance,
                              linearity_tolerance=args.linearity_tolerance, camera_file=args.camera,
                              pose_file=args.pose)
    radiometric(load_rig(args.rig), Path(args.output), opts, scene=args.scene)
    for line in show_lines(args.output):
        print(line)
    print(f"wrote {args.output}")
    return 0


def cmd_show(args) -> int:
    from gonio.calibration.show import show_lines

    for line in show_lines(args.file, load_rig(args.rig) if args.rig else None):
        print(line)
    return 0


def _output_folder(out: str) -> None:
    """A calibration's outputs, checked before any capture: the document (its folder must exist, as for every
    command's file output: gonio.base.outputs), and the side files beside it (``<stem>.frames/`` a folder)."""
    # a calibration is a .json document: another name could be that of its own side files (-o adir.frames wrote
    # its frames where the document goes, then failed with IsADirectoryError and left them)
    p = output_file(out, "--output", suffixes=(".json",))
    from gonio.calibration.sidefiles import SideFiles

    frames = p.parent / SideFiles(p).frames_name
    if frames.exists() and not frames.is_dir():
        raise InputError(out, f"{str(frames)!r}, where its frames go, is a file; move it or choose another output")


def _board_arguments(p) -> None:
    p.add_argument("--board-squares", default="5,5", metavar="X,Y", help="chessboard squares (default 5,5)")
    p.add_argument("--board-square-mm", type=float, default=9.0, metavar="MM", help="square side (default 9)")
    p.add_argument("--board-marker-mm", type=float, default=6.5, metavar="MM", help="marker side (default 6.5)")
    p.add_argument("--board-dictionary", default="DICT_4X4_50", metavar="NAME",
                   help="OpenCV ArUco dictionary (default DICT_4X4_50)")


def _board(args):
    from gonio.rigs.board import BoardSpec

    try:
        sx, sy = (int(v) for v in args.board_squares.split(","))
    except ValueError:
        raise InputError("--board-squares", f"expected two integers X,Y, got {args.board_squares!r}") from None
    if min(sx, sy) < 3 or not (0 < args.board_marker_mm < args.board_square_mm):
        raise InputError("--board-squares", "a board needs at least 3 × 3 squares and markers smaller than squares")
    board = BoardSpec(sx, sy, args.board_square_mm / 1e3, args.board_marker_mm / 1e3, args.board_dictionary)
    board.opencv()  # an unknown dictionary fails here, before any capture
    return board


def cmd_light(args) -> int:
    from gonio.calibration.light import calibrate_light
    from gonio.calibration.show import show_lines

    _output_folder(args.output)
    calibrate_light(load_rig(args.rig), Path(args.output), args.pose, camera_file=args.camera, scene=args.scene)
    for line in show_lines(args.output):
        print(line)
    print(f"wrote {args.output}")
    return 0


def cmd_pose(args) -> int:
    from gonio.calibration.pose import calibrate_pose
    from gonio.calibration.show import show_lines

    board = _board(args)
    _output_folder(args.output)
    calibrate_pose(load_rig(args.rig), Path(args.output), board, camera_file=args.camera, images=args.images,
                   scene=args.scene)
    for line in show_lines(args.output):
        print(line)
    print(f"wrote {args.output}")
    return 0


def cmd_camera(args) -> int:
    from gonio.calibration.camera import calibrate_camera
    from gonio.calibration.show import show_lines

    if not 0 < args.distance_tolerance_mm <= 1000:  # inf was taken, and blamed the output as damaged
        raise InputError("--distance-tolerance-mm", f"expected a distance uncertainty in (0, 1000] mm, got "
                         f"{args.distance_tolerance_mm}")
    board = _board(args)
    _output_folder(args.output)
    calibrate_camera(load_rig(args.rig), Path(args.output), board, images=args.images, scene=args.scene,
                     distance_tolerance_m=args.distance_tolerance_mm / 1e3)
    for line in show_lines(args.output):
        print(line)
    print(f"wrote {args.output}")
    return 0
