"""Throughput of BRDF evaluation and of the table paths.

Prints a table and writes the figures to benchmarks/results.json (key
"brdf"). Run from the repository root after installing gonio:

    python benchmarks/bench_brdf.py [--pairs 1000000,10000000] [--repeat 5]

Each figure is the best of --repeat runs (wall clock, time.perf_counter), on
direction pairs drawn uniformly over the upper hemisphere with a fixed seed.

Beside gonio's compiled path (``Microfacet.eval``) the GGX conductor is also
timed through the plain numpy path (``Microfacet.specular_numpy``, what
``GONIO_NO_JIT=1`` gives; at most 3 runs, it is slow) and, when Mitsuba 3 is
installed (``pip install mitsuba``; its LLVM back end needs libLLVM, found
through ``DRJIT_LIBLLVM_PATH``, which is set here to Debian's
/usr/lib/x86_64-linux-gnu/libLLVM-19.so when unset and that file exists),
through Mitsuba's ``llvm_ad_rgb`` ``roughconductor`` (GGX, the same width and
gold η, k per RGB channel) on the same pairs, on all cores (Dr.Jit's thread
pool). Mitsuba is float32 only. Two Mitsuba figures: "resident" times
``bsdf.eval(ctx, si, wo)`` with the directions already in Dr.Jit arrays,
tracing, ``dr.eval`` and ``dr.sync_thread`` included, the value left in Dr.Jit
memory; "numpy in/out" adds the copies from the (n, 3) numpy arrays into
Dr.Jit and of the result back into a (3, n) numpy array — gonio's own
contract, (n, 3) numpy in and out. Mitsuba's eval returns f · cos θo (one
multiplication more than gonio's f); the figures count evaluations (pairs, 3
channels each) per second either way. Agreement: Mitsuba's value divided by
cos θo against gonio's float64 value with the separable Smith G2 (Mitsuba's
G), on the first 4096 pairs (the timed gonio case uses the height-correlated
G2, gonio's default; the difference between the two is reported too).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from gonio import __version__
from gonio.physics.brdf import GGX, Beckmann, Fresnel, Microfacet, kernels
from gonio.physics.geometry import from_half_diff, to_half_diff
from gonio.physics.table import BRDFTable, read_table, write_table

RESULTS = Path(__file__).with_name("results.json")

GOLD = Fresnel("conductor", eta=np.array([0.18, 0.42, 1.37]), k=np.array([3.42, 2.35, 1.77]))
GLASS = Fresnel("dielectric", eta=np.array([1.5, 1.5, 1.5]))
SCHLICK = Fresnel("schlick", f0=np.array([0.9, 0.6, 0.3]))


def hemisphere(n, seed):
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(n, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w[:, 2] = np.abs(w[:, 2])
    return w


def best(fn, repeat):
    fn()  # warm-up: page faults and first-call costs out of the figure
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


MITSUBA_ALPHA = 0.2
_LLVM = "/usr/lib/x86_64-linux-gnu/libLLVM-19.so"


def mitsuba_bsdf():
    """(mi, dr, bsdf) for Mitsuba's llvm_ad_rgb roughconductor with the bench's
    gold, or (None, None, reason) when Mitsuba or its LLVM back end is missing."""
    if "DRJIT_LIBLLVM_PATH" not in os.environ and os.path.exists(_LLVM):
        os.environ["DRJIT_LIBLLVM_PATH"] = _LLVM
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as e:
        return None, None, f"Mitsuba 3 not installed ({e}); pip install mitsuba to time it beside gonio"
    try:
        mi.set_variant("llvm_ad_rgb")
    except Exception as e:  # noqa: BLE001 - any failure to load the LLVM back end
        return None, None, (f"Mitsuba's llvm_ad_rgb variant does not load ({str(e).splitlines()[0]}); "
                            "it needs libLLVM, named by DRJIT_LIBLLVM_PATH")
    bsdf = mi.load_dict({
        "type": "roughconductor", "distribution": "ggx", "alpha": MITSUBA_ALPHA,
        "eta": {"type": "rgb", "value": GOLD.eta.tolist()}, "k": {"type": "rgb", "value": GOLD.k.tolist()},
    })
    return mi, dr, bsdf


def mitsuba_rows(mi, dr, bsdf, wi, wo, repeat):
    """Mitsuba's roughconductor on float32 (n, 3) pairs: timing rows and the
    agreement with gonio (see the module docstring)."""
    n = len(wi)
    ctx = mi.BSDFContext()

    def to_dr(w):
        v = mi.Vector3f(w.T)
        dr.eval(v)
        return v

    si = mi.SurfaceInteraction3f()
    si.wi = to_dr(wi)
    vo = to_dr(wo)
    dr.eval(si)

    def resident():
        v = bsdf.eval(ctx, si, vo)
        dr.eval(v)
        dr.sync_thread()
        return v

    def numpy_in_out():
        s = mi.SurfaceInteraction3f()
        s.wi = mi.Vector3f(wi.T)
        return np.array(bsdf.eval(ctx, s, mi.Vector3f(wo.T)))

    rows = []
    for how, fn in (("resident", resident), ("numpy in/out", numpy_in_out)):
        t = best(fn, repeat)
        rows.append({"case": f"Mitsuba 3 llvm_ad_rgb roughconductor ({how})", "dtype": "float32", "pairs": n,
                     "seconds": t, "pairs_per_s": n / t, "threads": dr.thread_count()})
    return rows


def mitsuba_agreement(mi, bsdf, m=4096):
    """Largest relative difference of Mitsuba's f (eval / cos θo) from gonio's
    float64 value, separable G2 (Mitsuba's) and height-correlated (gonio's default)."""
    wi, wo = hemisphere(m, 1), hemisphere(m, 2)
    keep = (wi[:, 2] > 1e-3) & (wo[:, 2] > 1e-3)
    wi, wo = wi[keep], wo[keep]
    s = mi.SurfaceInteraction3f()
    s.wi = mi.Vector3f(wi.T.astype(np.float32))
    w32 = wo.astype(np.float32)
    f = np.array(bsdf.eval(mi.BSDFContext(), s, mi.Vector3f(w32.T))).T.astype(np.float64) / w32[:, 2:3]
    out = {"pairs": int(keep.sum())}
    for name, corr in (("separable", False), ("height_correlated", True)):
        ref = Microfacet(GGX(MITSUBA_ALPHA, MITSUBA_ALPHA), GOLD, correlated=corr).eval(wi, wo)
        floor = 1e-6 * np.abs(ref).max(axis=1, keepdims=True)
        err = np.abs(f - ref) / np.maximum(np.abs(ref), floor)
        out[f"max_rel_{name}"] = float(err.max())
        out[f"median_rel_{name}"] = float(np.median(err))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", default="1000000,10000000",
                    help="direction pairs per evaluation, comma-separated sizes (default 1e6 and 1e7)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per figure; the best is kept (default 5)")
    args = ap.parse_args(argv)
    sizes = [int(float(x)) for x in str(args.pairs).split(",") if x.strip()]
    cases = [
        ("GGX conductor", Microfacet(GGX(0.2, 0.2), GOLD)),
        ("GGX dielectric + diffuse", Microfacet(GGX(0.2, 0.2), GLASS, diffuse=np.array([0.5, 0.2, 0.1]))),
        ("Beckmann conductor", Microfacet(Beckmann(0.2, 0.2), GOLD)),
        ("Beckmann dielectric", Microfacet(Beckmann(0.2, 0.2), GLASS)),
        ("GGX anisotropic Schlick", Microfacet(GGX(0.4, 0.1), SCHLICK)),
        ("GGX conductor + multiple scattering", Microfacet(GGX(0.5, 0.5), GOLD, multiple_scattering=True)),
    ]
    mi, dr, bsdf = mitsuba_bsdf()
    mitsuba_note = bsdf if mi is None else None
    rows, reference, agreement = [], [], None
    numpy_repeat = min(args.repeat, 3)
    for n in sizes:
        wi64, wo64 = hemisphere(n, 1), hemisphere(n, 2)
        for dtype in (np.float64, np.float32):
            wi, wo = wi64.astype(dtype), wo64.astype(dtype)
            for name, model in cases:
                t = best(lambda m=model, a=wi, b=wo: m.eval(a, b), args.repeat)
                rows.append({"case": name, "dtype": np.dtype(dtype).name, "pairs": n, "seconds": t,
                             "pairs_per_s": n / t})
            model = cases[0][1]
            if kernels.AVAILABLE:  # the compiled kernel without the public API's wrapper around it
                t = best(lambda a=wi, b=wo, dt=np.dtype(dtype): kernels.microfacet_specular(
                    a, b, "ggx", 0.2, 0.2, "conductor", GOLD.eta, GOLD.k, None, True, dt), args.repeat)
                reference.append({"case": f"{cases[0][0]}, kernel alone (microfacet_specular)",
                                  "dtype": np.dtype(dtype).name, "pairs": n, "seconds": t, "pairs_per_s": n / t})
            t = best(lambda m=model, a=wi, b=wo: m.specular_numpy(a, b), numpy_repeat)
            reference.append({"case": f"{cases[0][0]}, numpy path (specular_numpy)", "dtype": np.dtype(dtype).name,
                              "pairs": n, "seconds": t, "pairs_per_s": n / t, "repeat": numpy_repeat})
            if mi is not None and dtype == np.float32:
                reference += mitsuba_rows(mi, dr, bsdf, wi, wo, args.repeat)
            del wi, wo
    if mi is not None:
        agreement = mitsuba_agreement(mi, bsdf)
    n = sizes[0]
    wi64, wo64 = hemisphere(n, 1), hemisphere(n, 2)
    t = best(lambda: to_half_diff(wi64, wo64), args.repeat)
    other = [{"case": "to_half_diff", "pairs": n, "seconds": t, "pairs_per_s": n / t}]
    th, _, td, pd = to_half_diff(wi64, wo64)
    t = best(lambda: from_half_diff(th, td, pd), args.repeat)
    other.append({"case": "from_half_diff", "pairs": n, "seconds": t, "pairs_per_s": n / t})
    gold = Microfacet(GGX(0.2, 0.2), GOLD)
    t = best(lambda: BRDFTable.from_material(gold), max(1, args.repeat // 2))
    other.append({"case": "analytic MERL table (1,458,000 bins)", "seconds": t, "pairs_per_s": 1_458_000 / t})
    table = BRDFTable.from_material(gold)
    with tempfile.TemporaryDirectory() as d:
        for ext in (".binary", ".npz", ".csv"):
            p = os.path.join(d, "t" + ext)
            tw = best(lambda p=p: write_table(table, p), 1)
            tr = best(lambda p=p: read_table(p), 1)
            other.append({"case": f"write {ext} (MERL size)", "seconds": tw})
            other.append({"case": f"read {ext} (MERL size)", "seconds": tr})

    print(f"gonio {__version__}, numpy {np.__version__}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; best of {args.repeat}")
    print(f"{'BRDF evaluation':40s} {'pairs':>10s} {'dtype':8s} {'M pairs/s':>10s}")
    for r in rows:
        print(f"{r['case']:40s} {r['pairs']:10,d} {r['dtype']:8s} {r['pairs_per_s'] / 1e6:10.2f}")
    print("GGX conductor beside other evaluators")
    for r in reference:
        print(f"{r['case']:52s} {r['pairs']:10,d} {r['dtype']:8s} {r['pairs_per_s'] / 1e6:10.2f}")
    if mitsuba_note:
        print(mitsuba_note)
    if agreement:
        print(f"Mitsuba vs gonio (float64) on {agreement['pairs']} pairs, max relative difference: "
              f"{agreement['max_rel_separable']:.2e} with the separable G2 (Mitsuba's), "
              f"{agreement['max_rel_height_correlated']:.2e} with the height-correlated one (gonio's default)")
    for r in other:
        rate = f"{r['pairs_per_s'] / 1e6:10.2f} M/s" if "pairs_per_s" in r else ""
        print(f"{r['case']:40s} {r['seconds']:8.3f} s {rate}")

    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["brdf"] = {
        "gonio_version": __version__,
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cores": os.cpu_count(),
        "repeat": args.repeat,
        "evaluation": rows,
        "reference": reference,
        "mitsuba": {"version": mi.__version__, "variant": "llvm_ad_rgb", "threads": dr.thread_count(),
                    "agreement": agreement} if mi is not None else {"skipped": mitsuba_note},
        "other": other,
    }
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
