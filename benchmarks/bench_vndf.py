"""vndf-warped against merl-grid at like target counts on the gonio4 test rig (320 × 240), gold, noise on.

    PYTHONPATH=. python benchmarks/bench_vndf.py

Prints, per plan: targets, the plan's rig time, coverage, the log error (Löw 2012) of the measured bins and of
the table filled by nearest measured bin, against gold at the bins' centres (issue 20; decision 0035).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.physics.brdf import load_material
from gonio.reduction.hdr import NoiseModel
from gonio.reduction.reducer import reduce_run
from gonio.rigs.caldocs import Calibration
from gonio.rigs.rigfile import load_rig
from gonio.studies.compare import material_table
from gonio.studies.tradeoff import measured_and_filled
from tests.helpers import GONIO4_320, NOISY_SCENE

PLANS = [("merl-grid 30,30,60", PlanOptions("merl-grid", stride=(30, 30, 60), prior="gold-ggx")),
         ("merl-grid 18,18,36", PlanOptions("merl-grid", stride=(18, 18, 36), prior="gold-ggx")),
         ("merl-grid 12,12,24", PlanOptions("merl-grid", stride=(12, 12, 24), prior="gold-ggx")),
         ("vndf-warped 27", PlanOptions("vndf-warped", samples=27, prior="gold-ggx")),
         ("vndf-warped 125", PlanOptions("vndf-warped", samples=125, prior="gold-ggx")),
         ("vndf-warped 343", PlanOptions("vndf-warped", samples=343, prior="gold-ggx"))]


def main() -> None:
    rig = load_rig(GONIO4_320)
    truth = load_material("gold-ggx")
    cal, noise = Calibration((3.0e5, 3.5e5, 2.5e5)), NoiseModel(2.0, 3.0)  # the scene's exact K
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "scene.toml").write_text(NOISY_SCENE.format(seed=1, material="gold-ggx"))
        ref = None
        for n, (label, opt) in enumerate(PLANS):
            plan = make_plan(rig, opt)
            write_plan(plan, d / f"plan-{n}.json")
            run = d / f"run-{n}"
            acquire(AcquireOptions(rig, str(d / f"plan-{n}.json"), str(run), scene=str(d / "scene.toml"), quiet=True))
            table, _ = reduce_run(run, rig, cal, noise)
            ref = material_table(truth, table.shape) if ref is None else ref
            m, mf = measured_and_filled(table, ref)
            print(f"{label:20s} targets {plan['n_targets']:5d}  rig {plan['estimate']['total_s']:6.0f} s  "
                  f"coverage {m['coverage']:.4f}  log {m['log_rms']:.4f}  filled log {mf['log_rms']:.4f}", flush=True)


if __name__ == "__main__":
    main()
