"""What an anisotropic table's resolution costs: memory, file size, rig time and the coverage an hour buys.

    PYTHONPATH=. python benchmarks/bench_aniso_resolution.py [NH,NPH,ND,NPD ...]

For each candidate resolution (n_θh, n_φh, n_θd, n_φd) of :class:`gonio.physics.table.aniso.AnisoTable`:
the statistics' memory (six float64/int64 arrays per bin and channel), the compressed NPZ file of a table
whose every bin holds a sample (brushed aluminium at the bin centres, noisy: the size a measured table has), and
a stop-and-go ``merl-grid`` plan of one target per bin centre on ``sim:gonio4`` (its 5 MP camera, brushed
aluminium as the prior): its rig-time estimate and the coverage its frames would give — every 4th pixel of
each pose's image of the sample's inscribed disc (the pixels the reducer bins in 4D), both ways, binned by its (wi, wo) (the geometry of the pixels, nothing
rendered) — as the share of the reachable bins' measure hit. Decision 0042 reads these figures.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.physics.geometry import to_half_diff
from gonio.physics.table.anisobins import above_horizon4, bin_index4, bin_measure4
from gonio.physics.table.aniso import AnisoTable
from gonio.physics.table.bins import reachable_bins
from gonio.physics.table.formats import write_npz
from gonio.physics.brdf import load_material, resolve_material
from gonio.base.tomlfile import read_toml
from gonio.rigs.rigfile import load_rig

CANDIDATES = [(8, 8, 8, 8), (10, 16, 6, 6), (8, 12, 8, 12), (16, 16, 16, 16)]
DECIMATE = 4
#: more poses than this are not planned (the plan alone would take minutes and its rig time many hours)
MAX_POSES = 12_000


def file_size(shape) -> int:
    mat = load_material(read_toml(resolve_material("brushed-aluminium"), "material"), name="brushed-aluminium")
    t = AnisoTable.from_material(mat, shape)
    rng = np.random.default_rng(0)
    noisy = AnisoTable(shape, {"source": "benchmark"})
    up = np.broadcast_to(above_horizon4(shape)[..., None], t.mean.shape)
    idx = np.nonzero(np.all(up, axis=-1))
    vals = t.mean[idx] * (1 + 0.02 * rng.standard_normal(t.mean[idx].shape))
    noisy.add(idx, vals, variances=(0.02 * np.abs(t.mean[idx])) ** 2)
    with tempfile.TemporaryDirectory() as d:
        write_npz(noisy, Path(d) / "t.npz")
        return (Path(d) / "t.npz").stat().st_size


def coverage(rig, plan, shape) -> float:
    cam = rig.camera
    model = rig.model
    hit = np.zeros(shape, dtype=bool)
    home = model.home_pose()
    for p in plan["poses"]:
        # the pixels the reducer bins into an anisotropic table: the sample's inscribed disc
        g = model.pixel_geometry({**home, **p["axes"]}, cam, window=True, disc=True)
        m = g.hit[::DECIMATE, ::DECIMATE]
        wi, wo = g.wi[::DECIMATE, ::DECIMATE][m], g.wo[::DECIMATE, ::DECIMATE][m]
        up = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        th, ph, td, pd = to_half_diff(wi[up], wo[up])
        hit[bin_index4(th, ph, td, pd, shape)] = True
    reach = np.broadcast_to(reachable_bins((shape[0], shape[2], shape[3]), model.theta_d_range())[:, None], shape)
    w = bin_measure4(shape)
    return float(w[hit & reach].sum() / w[reach].sum()), int(reach.sum())


def main(argv) -> int:
    cands = [tuple(int(x) for x in a.split(",")) for a in argv] or CANDIDATES
    rig = load_rig("sim:gonio4")
    print(f"{'resolution':>16} {'bins':>9} {'memory':>10} {'npz':>9} {'poses':>7} {'rig time':>9} "
          f"{'coverage':>9} {'plan s':>7}")
    for shape in cands:
        n = math.prod(shape)
        mem = n * 3 * 6 * 8
        size = file_size(shape) if n <= 2_000_000 else None
        reach = int(np.count_nonzero(above_horizon4(shape)))
        if reach > MAX_POSES:
            print(f"{','.join(map(str, shape)):>16} {n:>9,} {mem / 1e6:>8.1f}MB "
                  f"{(size or 0) / 1e6:>7.2f}MB  (about {reach:,} targets above the horizon: not planned)")
            continue
        t0 = time.perf_counter()
        plan = make_plan(rig, PlanOptions("merl-grid", stride=(1, 1, 1, 1), anisotropic=True, table=shape,
                                          prior="brushed-aluminium"))
        dt = time.perf_counter() - t0
        cov, nreach = coverage(rig, plan, shape)
        e = plan["estimate"]
        print(f"{','.join(map(str, shape)):>16} {n:>9,} {mem / 1e6:>8.2f}MB {size / 1e6:>7.2f}MB "
              f"{e['poses']:>7,} {e['total_s'] / 60:>7.1f}min {100 * cov:>8.1f}% {dt:>7.1f}")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

