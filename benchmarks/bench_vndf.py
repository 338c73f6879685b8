"""vndf-warped against merl-grid at like target counts on the gonio4 test rig (320 × 240), gold, noise on.

    PYTHONPATH=. python benchmarks/bench_vndf.py

Prints, per plan: targets, the plan's rig time, coverage, the log error (Löw 2012) of the measured bins and of
the table filled by nearest measured bin, against gold at the bins' centres (issue 20; decision 0035).
"""

import json, time, pathlib, tempfile, math
from gonio.rigs.rigfile import load_rig
from gonio.acquisition.planner import make_plan, PlanOptions
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.reduction.reducer import reduce_run
from gonio.reduction.hdr import NoiseModel
from gonio.rigs.caldocs import Calibration
from gonio.physics.brdf import load_material
from gonio.physics.table import fill_nearest
from gonio.studies.compare import compare, material_table
from tests.helpers import GONIO4_320
rig = load_rig(GONIO4_320)
d = pathlib.Path(tempfile.mkdtemp())
(d / "s.toml").write_text('[scene]\nseed = 1\nmaterial = "gold-ggx"\n[sensor]\nsensitivity = [3.0e5, 3.5e5, 2.5e5]\nelectrons_per_dn = 2.0\n[effects.shot_noise]\n[effects.read_noise]\nsigma_e = 3.0\n')
ref = None
for label, opt in [("merl 30,30,60", PlanOptions("merl-grid", stride=(30, 30, 60), prior="gold-ggx")),
                   ("merl 18,18,36", PlanOptions("merl-grid", stride=(18, 18, 36), prior="gold-ggx")),
                   ("merl 12,12,24", PlanOptions("merl-grid", stride=(12, 12, 24), prior="gold-ggx")),
                   ("vndf 27", PlanOptions("vndf-warped", samples=27, prior="gold-ggx")),
                   ("vndf 125", PlanOptions("vndf-warped", samples=125, prior="gold-ggx")),
                   ("vndf 343", PlanOptions("vndf-warped", samples=343, prior="gold-ggx"))]:
    p = make_plan(rig, opt); write_plan(p, d / "p.json")
    run = d / label.replace(" ", "_").replace(",", "-")
    acquire(AcquireOptions(rig, str(d / "p.json"), str(run), scene=str(d / "s.toml"), quiet=True))
    table, rep = reduce_run(run, rig, Calibration((3.0e5, 3.5e5, 2.5e5)), NoiseModel(2.0, 3.0))
    if ref is None:
        ref = material_table(load_material("gold-ggx"), table.shape)
    m = compare(table, ref)
    f = table.copy(); v, mask = fill_nearest(table); f.mean[mask] = v[mask]; f.count[mask] = 1
    mf = compare(f, ref)
    print(f"{label:16s} targets {p['n_targets']:5d} rig {p['estimate']['total_s']:7.0f} s  coverage {m['coverage']:.4f}  log {m['log_rms']:.4f}  filled log {mf['log_rms']:.4f}", flush=True)
