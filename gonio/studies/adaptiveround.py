"""One round of an adaptive acquisition (``gonio acquire --adaptive``; decision 0036), from the files the last
ones left: the predicted error of the filled table (:func:`table_error`), the candidates a rig offers
(:class:`_Maker`), the fit of every round's table merged, the rules that stop the acquisition
(:func:`stop_reason`, :func:`next_round_reason`), and the next round's plan — the pilot, or the poses chosen
where they buy the most accuracy per rig-second (:func:`plan_round`).

The fit and the choice take ``fit_table`` and ``choose`` from their caller
(:mod:`gonio.studies.adaptiverun` passes its own names: those the tests and the fault campaign patch).
"""

from __future__ import annotations

import hashlib
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from gonio.acquisition.brackets import _coarse_camera, bracket_for, predicted_radiance
from gonio.acquisition.planfile import plan_hash, write_plan
from gonio.acquisition.planner import PlanOptions, _poses_sphere, make_plan
from gonio.base.files import atomic_write
from gonio.base.tomlfile import dumps_toml, read_toml
from gonio.physics.brdf import load_material
from gonio.physics.geometry import to_half_diff
from gonio.physics.table import reachable_bins
from gonio.rigs.kinematics import Sphere, Unreachable
from gonio.rigs.rigfile import RigFile
from gonio.studies.adaptive import (
    BAND_FACTOR,
    CANDIDATES_PER_REGION,
    Candidate,
    ErrorMap,
    bin_target,
    block_regions,
    choose,
    cos_i,
    footprint,
    log_noise2,
    slice_regions,
)
from gonio.studies.adaptiveoptions import AdaptiveOptions, pilot_options
from gonio.studies.adaptivestate import merged_table, plan_digest, rig_time_counted, round_dir
from gonio.studies.compare import material_table
from gonio.studies.fit import compare_families, fit_table, material_doc, parse_model


#: the pixel grid a candidate's footprint is predicted on: about this many pixels (every pixel of a small camera:
#: with 3,000 the 256² sphere's slices were predicted to cover a tenth of the bins they did, and rounds stopped
#: for a gain they underestimated)
FOOTPRINT_PIXELS = 20_000
#: the bins a sphere's poses cover, per rig file and table shape (_Maker.reach)
_REACH: dict = {}
#: a round aims at this fraction of the target error (see plan_round)
AIM = 0.95


# ------------------------------------------------------------------ the error
def table_error(table, model_values, reachable=None) -> dict:
    """The predicted log error of ``table`` filled by nearest measured bin, with ``model_values`` (shape +
    (3,)) for the truth, and its band (module docstring of :mod:`gonio.studies.adaptive`): {predicted,
    misfit (D), unreachable (the share of the prediction from bins the rig cannot reach), band: [low, high],
    map (the ErrorMap)}.

    ``reachable`` (bool, shape): the bins the rig can measure. Beyond them the predicted error is the model's
    extrapolation alone, which no round can check or lower (a Lambertian fitted with a faint specular lobe
    predicts a grazing rise there that the truth has not): that share, U, may be anything from none to twice
    the model's, so the band is [max(0, P_reach − 2D), P + 2D + U], P_reach being the reachable bins' share."""
    mean = table.mean
    se = table.std_error()
    emap = ErrorMap(model_values, table.measured, mean, log_noise2(mean, se, cos_i(table.shape)))
    src = emap.src & emap.up[..., None]
    c = np.broadcast_to(emap.cos[..., None], src.shape)[src]
    r = np.log1p(np.maximum(mean[src], 0.0) * c) - emap.lm[src]
    w = np.broadcast_to(emap.w[..., None], src.shape)[src]
    excess = np.maximum(r * r - emap.noise2[src], 0.0)
    d = math.sqrt(float(np.sum(w * excess)) / max(float(w.sum()), 1e-300))
    share = emap.share()
    p = math.sqrt(float(share.sum()) / emap.denominator)  # emap.predicted(), from the share taken once
    far = ~np.asarray(reachable, dtype=bool) if reachable is not None else np.zeros(table.shape, dtype=bool)
    u = math.sqrt(float(share[far].sum()) / emap.denominator)
    p_reach = math.sqrt(float(share[~far].sum()) / emap.denominator)
    band = [max(0.0, p_reach - BAND_FACTOR * d), p + BAND_FACTOR * d + u]
    return {"predicted": p, "reachable": p_reach, "misfit": d, "unreachable": u, "band": band, "map": emap}


# ----------------------------------------------------------------- candidates
class _Maker:
    """A rig's candidates (gonio.studies.adaptive.Candidate): a pose at a bin, the bins its frame covers on a
    coarse pixel grid, its bracket for the fitted model, and its cost."""

    def __init__(self, rig: RigFile, model, shape, move_s: float, snr: float):
        self.rig, self.model, self.shape, self.move_s = rig, model, shape, move_s
        cam = rig.camera
        self.cam = _coarse_camera(cam, max(1, int(round(math.sqrt(cam.width * cam.height / FOOTPRINT_PIXELS)))))
        self.home = rig.model.home_pose()
        self.popt = PlanOptions(snr=snr)
        self.sphere = isinstance(rig.model, Sphere)

    def __call__(self, flat: int, region: int) -> Candidate | None:
        t = bin_target(flat, self.shape)
        if self.sphere:
            poses, _ = _poses_sphere(self.rig.model, np.array([t]), self.popt)
            if not poses:
                return None
            axes = poses[0]["axes"]
        else:
            try:
                axes = self.rig.model.inverse(*t, None, current=self.home)
            except Unreachable:
                return None
        pose = {**self.home, **axes}
        g = self.rig.model.pixel_geometry(pose, self.cam, window=True)
        ok = g.hit & (g.wi[..., 2] > 0) & (g.wo[..., 2] > 0)
        if not ok.any():
            return None
        th, _, td, pd = to_half_diff(g.wi[ok], g.wo[ok])
        bins = footprint(th, td, np.mod(pd, math.pi), self.shape)
        # the bracket as the round's plan will choose it (the planner's own pixel grid), so that the cost the
        # choice weighs is the rig time the plan takes (a finer grid sees a sphere's highlight the planner's
        # misses, and chose shorter brackets than the plan then ran)
        bracket, _ = bracket_for(self.rig, predicted_radiance(self.rig, self.model, pose), self.popt)
        readout = 0.0 if self.rig.overlapped_readout else self.rig.readout_s * len(bracket)
        cost = float(sum(bracket)) + readout + self.move_s
        return Candidate(t, axes, bins, cost)

    def reach(self) -> np.ndarray:
        """The bins some pose of the rig covers (bool, shape): within its θd range; on the sphere, where a
        frame holds a θd slice but not every (θh, φd) of it, the union of the slices' footprints."""
        reach = reachable_bins(self.shape, self.rig.model.theta_d_range())
        if not self.sphere:
            return reach
        key = (self.rig.spec, self.rig.sha256, tuple(self.shape))
        if key in _REACH:  # the footprints are geometry alone: the same every round
            return _REACH[key]
        seen = np.zeros(self.shape, dtype=bool)
        for j in np.nonzero(reach.any(axis=(0, 2)))[0]:
            ks = np.nonzero(reach[:, j, :].any(axis=0))[0]
            i = int(np.nonzero(reach[:, j, ks[len(ks) // 2]])[0][0])
            c = self(int(np.ravel_multi_index((i, j, int(ks[len(ks) // 2])), self.shape)), int(j))
            if c is not None:
                seen.reshape(-1)[c.sources] = True
        out = seen & reach
        out.setflags(write=False)
        _REACH[key] = out
        return out


# -------------------------------------------------------------------- the fit
def fitted(opt: AdaptiveOptions, k: int, rounds: list[dict], table, *, fit_table=fit_table):
    """Round k's fit of the merged table (the family chosen on the pilot, refined from the last round's
    parameters) and its material file's bytes."""
    prev = rounds[k - 1]["fitted"] if k > 0 else None
    if prev is not None:
        fam = parse_model(prev["family"])
        res = fit_table(table, fam, "log", x0=np.asarray(prev["x"]))
    elif opt.model is not None:
        res = fit_table(table, parse_model(opt.model), "log")
    else:
        res = compare_families(table, "log")[0]
    return res, dumps_toml(material_doc(res, f"adaptive-round-{k:02d}")).encode()


def fit_round(rig, out: Path, opt: AdaptiveOptions, k: int, rounds: list[dict], table, *,
              fit_table=fit_table) -> tuple[dict, dict]:
    """Fit the merged table, write the model, and predict the error from the model as read back (the resumed
    path's)."""
    res, data = fitted(opt, k, rounds, table, fit_table=fit_table)
    rd = round_dir(out, k)
    atomic_write(rd / "material.toml", data)
    model = load_material(rd / "material.toml")
    err = table_error(table, material_table(model, table.shape), _Maker(rig, model, table.shape, 0.0, opt.snr).reach())
    return {"event": "fitted", "round": k, "family": res.family.name, "x": [float(v) for v in res.x],
            "fit_log_rms": res.metrics["log_rms"], "predicted": err["predicted"], "misfit": err["misfit"],
            "reachable": err["reachable"], "unreachable": err["unreachable"], "band": err["band"],
            "material_sha256": hashlib.sha256(data).hexdigest()}, err


# ------------------------------------------------------------- the stop rules
def stop_reason(opt: AdaptiveOptions, spent_s: float, predicted: list[float],
                reachable: list[float] | None = None) -> str | None:
    """Why to stop after the rounds so far (their predicted errors, in order; ``spent_s`` of rig time), or
    None: at the target, at the budget, or when the last round (not the pilot) bought less than
    ``min_gain`` of the error it could buy — the share from bins the rig reaches (``reachable``, in order;
    default: all of it): the rest no round lowers, and a round judged by the whole would look idle."""
    p = predicted[-1]
    buyable = reachable if reachable is not None else predicted
    if p <= opt.target_error:
        return f"the predicted error {p:.4g} is at the target {opt.target_error:g}"
    if opt.budget_s is not None and spent_s >= opt.budget_s:
        return f"the budget is spent ({spent_s:.0f} s of {opt.budget_s:g} s)"
    if len(buyable) >= 3:  # the pilot's round says where the error is; the rounds after it say what time buys
        before, now = buyable[-2], buyable[-1]
        if before > 0 and (before - now) / before < opt.min_gain:
            return (f"round {len(buyable) - 1} lowered the error it can buy (predicted, in the bins this rig reaches) "
                    f"by {100 * (before - now) / before:.1f} %, less than the {100 * opt.min_gain:g} % a round must buy")
    return None


def next_round_reason(opt: AdaptiveOptions, predicted: float, after: float, chosen: int,
                      budget_s: float = math.inf, buyable: float | None = None,
                      buyable_after: float | None = None) -> str | None:
    """Why not to run the round chosen (``chosen`` poses in ``budget_s`` of rig time, predicted to take the error
    from ``predicted`` to ``after``; its reachable share from ``buyable`` to ``buyable_after``, default the
    same), or None: nothing chosen, or a round that neither reaches the target nor buys ``min_gain`` of the
    error it can buy."""
    b0 = predicted if buyable is None else buyable
    b1 = after if buyable_after is None else buyable_after
    if not chosen:
        return (f"no reachable pose is predicted to lower the error within the round's {budget_s:.0f} s of rig time"
                if math.isfinite(budget_s) else "no reachable pose is predicted to lower the error")
    if after > opt.target_error and (b0 <= 0 or (b0 - b1) / b0 < opt.min_gain):
        gain = 100 * (b0 - b1) / b0 if b0 > 0 else 0.0
        return (f"the next round is predicted to lower the error it can buy by {gain:.1f} %, less than the "
                f"{100 * opt.min_gain:g} % a round must buy")
    return None


# ------------------------------------------------------------------- the plan
def plan_round(rig, out: Path, opt: AdaptiveOptions, k: int, rounds: list[dict], say, known=None, write=True, *,
               choose=choose):
    """Round k's plan, written to its folder (``write``; else its bytes in ``_bytes``, for a repair to compare),
    its checksum in ``_sha256``: the pilot, or the poses chosen for the last fit; or the reason to stop.
    ``known``: (round, merged table, table_error) of the last fit when this process made it — the values
    reading its files back gives (and what a resumed run computes). The rig time spent is counted as the
    plans' estimates and the exposures taken (counted_rig_time), never the clock (decision 0037)."""
    if k == 0:
        return _written(make_plan(rig, pilot_options(rig, opt)), round_dir(out, k), write)
    spent = rig_time_counted(rounds)
    why = stop_reason(opt, spent, [x["fitted"]["predicted"] for x in rounds],
                      [x["fitted"].get("reachable", x["fitted"]["predicted"]) for x in rounds])
    if why:
        return why
    p = rounds[-1]["fitted"]["predicted"]
    # the round's share from the plans' estimates, its cap from the rig time counted (what a crash and its resume
    # cost in rig time must not change the choice: a resumed acquisition chooses as an uninterrupted one)
    planned = [x["planned"]["estimate_s"] for x in rounds]
    budget = max(planned[0], (opt.growth - 1.0) * sum(planned))
    if opt.budget_s is not None:
        budget = min(budget, opt.budget_s - spent)
    model = load_material(round_dir(out, k - 1) / "material.toml")
    if known is not None and known[0] == k - 1:
        table, err = known[1], known[2]
    else:
        table = merged_table(out, k)
        err = table_error(table, material_table(model, table.shape),
                          _Maker(rig, model, table.shape, 0.0, opt.snr).reach())
    emap = err["map"]
    last_plan = json.loads((round_dir(out, k - 1) / "plan.json").read_text())
    e = last_plan["estimate"]
    move_s = (e["moving_s"] + e["settling_s"]) / max(1, e["poses"])
    nu2 = float(np.median(emap.noise2[emap.src]))
    shape = table.shape
    regions = slice_regions(shape) if isinstance(rig.model, Sphere) else block_regions(shape)  # one frame: a slice
    allowed = reachable_bins(shape, rig.model.theta_d_range()) & ~emap.src.all(axis=-1)
    maker = _Maker(rig, model, shape, move_s, opt.snr)
    # aimed a little below the target: a round's realised error came out 2–3 % above its prediction on gonio4
    # (the footprints are predicted on a coarse pixel grid; decision 0036)
    sphere = isinstance(rig.model, Sphere)
    chosen, after = choose(emap, regions, allowed, maker, budget, AIM * opt.target_error, nu2,
                           tries=1 if sphere else CANDIDATES_PER_REGION, one_pose_per_region=sphere)
    if not chosen and opt.budget_s is not None and budget >= opt.budget_s - spent - 1e-9:  # the cap binds
        return (f"the budget is spent ({spent:.0f} s of {opt.budget_s:g} s: no pose fits in the {budget:.0f} s "
                "left)")
    # the unreachable share is the same before and after (no pose lowers it; the shares add in squares)
    u2 = err["unreachable"] ** 2
    why = next_round_reason(opt, p, after, len(chosen), budget, math.sqrt(max(p * p - u2, 0.0)),
                            math.sqrt(max(after * after - u2, 0.0)))
    if why:
        return why
    targets = tuple(tuple(c.target) for c in chosen)
    prior = read_toml(round_dir(out, k - 1) / "material.toml", "material")
    plan = _written(make_plan(rig, PlanOptions("listed", targets=targets, snr=opt.snr, prior=prior)),
                    round_dir(out, k), write)
    plan["_choice"] = {"predicted_after": after, "budget_s": budget, "chosen": len(chosen),
                       "chosen_cost_s": float(sum(c.cost_s for c in chosen))}
    say(f"round {k}: chose {len(chosen):,} poses for {budget:.0f} s of rig time (plan: "
        f"{plan['estimate']['total_s']:.0f} s); predicted log error {p:.4g} → {after:.4g}")
    return plan


def _written(plan: dict, rd: Path, write: bool) -> dict:
    if write:
        rd.mkdir(exist_ok=True)
        data = write_plan(plan, rd / "plan.json")
    else:
        with tempfile.TemporaryDirectory() as tmp:
            data = write_plan(plan, Path(tmp) / "plan.json")
        plan["_bytes"] = data
    plan["_sha256"] = plan_hash(data)
    plan["_digest"] = plan_digest(data)
    return plan
