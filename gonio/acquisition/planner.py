"""The acquisition planner: a pure function from a rig and a scheme to a plan.

A plan is data (a versioned JSON file): the targets in half/difference angles,
the ones the rig cannot reach and why, one pose per reachable target (gonio4)
or per θd slice (sphere: one frame holds a slice), an exposure bracket per
pose, the order the poses are visited in, and the rig time that costs, split
into moving, settling, exposing and read-out. Nothing here touches a device.

Schemes, over the reciprocity domain θh ∈ [0, π/2), θd ∈ [0, π/2), φd ∈ [0, π):

* ``merl-grid`` — the centres of MERL's bins, every ``stride``-th per axis;
* ``uniform`` — a scrambled Halton sequence (scipy.stats.qmc; unlike Sobol it
  keeps its balance for any number of points), ``samples`` points;
* ``specular-dense`` — the same with θh = (π/2) u³, which puts the density
  near θh = 0, where microfacet lobes live (MERL's own θh bins use u²);
* ``vndf-warped`` — Dupuy and Jakob 2018's sampling (issue 20): per incident
  elevation, a grid warped by the visible-normal distribution of an NDF (the
  prior's, from its retro-reflection: a pilot's fitted model), so that targets
  follow the material's lobe; about ``samples`` targets;
* ``listed`` — targets given one by one (``PlanOptions.targets``, kept in the
  plan): an adaptive round's choice (:mod:`gonio.studies.adaptive`), or any
  list a user computes. Not offered by ``gonio plan --scheme``.

Brackets: each pose's frame is predicted from a prior material through the
rig's nominal radiometry (rig file ``[radiometry]``) on a coarse grid of the
camera's pixels; the exposures are the fewest that give every predicted pixel
(down to ``dynamic_range`` of the brightest) one frame that is unsaturated,
with headroom, and reaches ``snr`` — an interval-stabbing problem the greedy
choice "longest exposure that saturates no uncovered pixel" solves optimally.

Order and rig time: :mod:`gonio.acquisition.ordering`; the plan file:
:mod:`gonio.acquisition.planfile`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from datetime import UTC, datetime

import numpy as np
from scipy.stats import qmc

from gonio import __version__
from gonio.acquisition.brackets import _coarse_camera, _dn_for_snr, bracket_for, max_snr, predicted_radiance  # noqa: F401
from gonio.acquisition.fly import MAX_BLUR_DEG, MIN_BLUR_DEG, estimate_fly, fly_groups
from gonio.acquisition.ordering import estimate, move_time_bound, order_poses
from gonio.acquisition.planfile import GENERIC_PRIOR, PLAN_FORMAT, PLAN_VERSION
from gonio.base.errors import InputError
from gonio.base.tomlfile import read_toml
from gonio.physics.brdf import anisotropic_lobe, load_material, resolve_material
from gonio.physics.table.anisobins import ANISO_SHAPE, bin_angles4, check_shape4
from gonio.physics.table.core import MERL_SHAPE
from gonio.rigs.kinematics import Gonio4, Sphere, Unreachable
from gonio.rigs.rigfile import RigFile

__all__ = [
    "SCHEMES",
    "ALL_SCHEMES",
    "GENERIC_PRIOR",
    "PlanOptions",
    "make_plan",
    "targets_for",
    "bracket_for",
    "predicted_radiance",
    "group_unreachable",
    "plan_targets",
    "plan_table_shape",
    "max_snr",
]

SCHEMES = ("merl-grid", "uniform", "specular-dense", "vndf-warped")
#: every scheme a plan may hold: SCHEMES and the listed targets of an adaptive round
ALL_SCHEMES = SCHEMES + ("listed",)
HALF_PI = 0.5 * math.pi
MERL_N_BINS = int(np.prod(MERL_SHAPE))

# Bounds of the plan settings (PlanOptions refuses what lies outside them):
#: targets of a sampled scheme: ten per MERL bin (14.6 M). A table finer than
#: MERL's has nothing to put more in, and the targets, their poses and brackets
#: are held in memory (about 1 kB per pose in the plan).
MAX_SAMPLES = 10 * MERL_N_BINS
#: the sequence's seed: numpy's seed sequence takes integers >= 0; 2**63 - 1
#: keeps it an int64 in the plan file and every reader of it
MAX_SEED = 2**63 - 1
#: a per-frame SNR: 1e4 needs 1e8 electrons in one pixel of one frame, 100×
#: the deepest full well made; a rig's own ceiling (its full scale) is lower
#: and :func:`make_plan` refuses an SNR beyond it
MAX_SNR = 1e4
#: the camera gain (ISO over base): real cameras reach a few thousand
MAX_GAIN = 1e5
#: frames per planned exposure: 1,000 frames is √1000 ≈ 32× the SNR of one
MAX_REPEATS = 1000

@dataclass(frozen=True)
class PlanOptions:
    """A scheme and its settings."""

    scheme: str = "merl-grid"
    stride: tuple[int, int, int] = (8, 8, 16)
    samples: int = 512
    seed: int = 0
    snr: float = 20.0
    headroom: float = 0.2  # fraction of full scale kept free for misprediction
    dynamic_range: float = 1e-3  # pixels dimmer than this × the brightest are not planned for
    gain: float = 1.0
    #: a material file or bundled name, or a material document ({"material": {...}}, as a material file holds:
    #: the demo gives its scene's own material); None: GENERIC_PRIOR
    prior: str | dict | None = None
    optimise: bool = True
    repeats: int = 1  # frames per planned exposure (averaged by the HDR merge: √repeats more SNR)
    #: a fly scan (gonio.acquisition.fly): sweeps of the light arm, frames taken while it moves, each blurred by
    #: at most ``max_blur`` deg in θh, θd and φd (φd as the arc Δφd · sin θh)
    fly: bool = False
    max_blur: float = 0.5
    #: what a sweep covers: "targets" (the arm's range over its targets) or "full" (all the arm reaches there)
    fly_range: str = "targets"
    #: vndf-warped: the isotropic NDF the targets follow, at VNDF_NODES elevations evenly in u = √(2θ/π); None:
    #: the prior's, from its retro-reflection (gonio.physics.table.rgl.retro_ndf), when the plan is made
    ndf: tuple | None = None
    #: listed: the targets, ((θh, θd, φd) in radians, ...), each in the reciprocity domain; anisotropic plans'
    #: (θh, θd, φd, φh), φh in [0, 2π)
    targets: tuple | None = None
    #: an anisotropic plan (issue 31): the targets carry the half vector's azimuth φh, which the sample's spin
    #: sets (a rig whose sample cannot turn relative to the light and camera is refused); its merl-grid is the
    #: anisotropic table's bins (``table``), ``stride`` four strides (θh, φh, θd, φd) over them
    anisotropic: bool = False
    #: the anisotropic table the plan is made for, (n_θh, n_φh, n_θd, n_φd); None: ANISO_SHAPE (decision 0042)
    table: tuple | None = None

    def __post_init__(self):
        """Refuse settings no plan can be made of (one InputError naming the option and its bound);
        the bounds are documented at :data:`MAX_SAMPLES` and the others below."""
        def integer(v):
            return isinstance(v, int | np.integer) and not isinstance(v, bool)

        def real(v):
            return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool) and math.isfinite(v)

        if self.scheme not in ALL_SCHEMES:
            raise InputError("--scheme", f"unknown scheme {self.scheme!r}; expected one of: {', '.join(SCHEMES)}")
        if not isinstance(self.anisotropic, bool):
            raise InputError("anisotropic", f"expected true or false, got {self.anisotropic!r}")
        if self.table is not None and not self.anisotropic:
            raise InputError("table", "an isotropic plan's grid is MERL's; a table resolution is for --anisotropic")
        width = 4 if self.anisotropic else 3
        if self.scheme == "listed":
            t = np.asarray(self.targets if self.targets is not None else (), dtype=np.float64)
            what = "(θh, θd, φd, φh) quadruples" if self.anisotropic else "(θh, θd, φd) triples"
            if t.ndim != 2 or t.shape[1] != width or not len(t) or not np.all(np.isfinite(t)):
                raise InputError("targets", f"a listed scheme needs one or more {what} of finite radians")
            if len(t) > MAX_SAMPLES:
                raise InputError("targets", f"at most {MAX_SAMPLES:,} targets, got {len(t):,}")
            if np.any(t < 0) or np.any(t[:, :2] > HALF_PI) or np.any(t[:, 2] > math.pi):
                raise InputError("targets", "targets lie in θh, θd ∈ [0, π/2], φd ∈ [0, π] (the reciprocity domain)")
            if self.anisotropic and np.any(t[:, 3] >= 2.0 * math.pi):
                raise InputError("targets", "an anisotropic target's φh lies in [0, 2π)")
        st = tuple(self.stride)
        if self.anisotropic:
            grid = self.table_shape()
            # only merl-grid reads the stride: the isotropic default stands for the other schemes
            read = self.scheme == "merl-grid" or len(st) == 4
            if read and not (len(st) == 4 and all(integer(x) and 1 <= x <= n for x, n in zip(st, grid))):
                raise InputError("--stride", f"an anisotropic plan takes four strides θh,φh,θd,φd from 1 to the table's "
                                 f"bin counts {grid}, got {self.stride!r}")
        elif len(st) != 3 or not all(integer(x) and 1 <= x <= n for x, n in zip(st, MERL_SHAPE)):
            raise InputError("--stride", f"expected three integers from 1 to MERL's bin counts {MERL_SHAPE}, got {self.stride!r}")
        if not (integer(self.samples) and 1 <= self.samples <= MAX_SAMPLES):
            raise InputError("--samples", f"expected an integer from 1 to {MAX_SAMPLES:,}, got {self.samples!r} "
                             f"(more targets than {MAX_SAMPLES // MERL_N_BINS} per MERL bin buy no resolution)")
        if not (integer(self.seed) and 0 <= self.seed <= MAX_SEED):
            raise InputError("--seed", f"expected an integer from 0 to 2**63 - 1, got {self.seed!r}")
        if not (real(self.snr) and 0 < self.snr <= MAX_SNR):
            raise InputError("--snr", f"expected a number > 0 and <= {MAX_SNR:g}, got {self.snr!r}")
        if not (real(self.headroom) and 0 <= self.headroom < 1):
            raise InputError("headroom", f"expected a fraction of full scale in [0, 1), got {self.headroom!r}")
        if not (real(self.dynamic_range) and 0 < self.dynamic_range <= 1):
            raise InputError("dynamic_range", f"expected a fraction of the brightest pixel in (0, 1], got {self.dynamic_range!r}")
        if not (real(self.gain) and 0 < self.gain <= MAX_GAIN):
            raise InputError("gain", f"expected a number > 0 and <= {MAX_GAIN:g}, got {self.gain!r}")
        if not (real(self.max_blur) and MIN_BLUR_DEG <= self.max_blur <= MAX_BLUR_DEG):
            raise InputError("--max-blur", f"expected a number of degrees from {MIN_BLUR_DEG:g} to {MAX_BLUR_DEG:g}, got "
                             f"{self.max_blur!r} (a frame's blur in θh, θd and φd)")
        if self.fly_range not in ("targets", "full"):
            raise InputError("--fly-range", f"expected targets or full, got {self.fly_range!r}")
        if not (integer(self.repeats) and 1 <= self.repeats <= MAX_REPEATS):
            raise InputError("repeats", f"expected an integer from 1 to {MAX_REPEATS}, got {self.repeats!r}")
        if self.anisotropic and self.fly:
            raise InputError("--fly", "an anisotropic plan is stop-and-go in this version: a fly sweep of the light "
                             "arm moves φh as well, which its blur bound does not yet hold; leave out --fly")

    def table_shape(self) -> tuple[int, int, int, int]:
        """An anisotropic plan's table, (n_θh, n_φh, n_θd, n_φd), checked."""
        return check_shape4(ANISO_SHAPE if self.table is None else self.table)


# --------------------------------------------------------------------- targets
def targets_for(opt: PlanOptions) -> np.ndarray:
    """(n, 3) targets (θh, θd, φd) in radians for a scheme; (n, 4), (θh, θd, φd, φh), for an anisotropic one."""
    if opt.anisotropic:
        return _aniso_targets(opt)
    if opt.scheme == "vndf-warped":
        return _vndf_targets(opt)
    if opt.scheme == "listed":
        return np.asarray(opt.targets, dtype=np.float64).reshape(-1, 3)
    if opt.scheme == "merl-grid":
        nh, nd, nphi = MERL_SHAPE
        sh, sd, sp = opt.stride
        i = np.arange(sh // 2, nh, sh)
        j = np.arange(sd // 2, nd, sd)
        k = np.arange(sp // 2, nphi, sp)
        I, J, K = np.meshgrid(i, j, k, indexing="ij")
        th = ((I + 0.5) / nh) ** 2 * HALF_PI  # bin centres: halfway in the square-root index
        td = (J + 0.5) * HALF_PI / nd
        pd = (K + 0.5) * math.pi / nphi
        return np.stack((th.ravel(), td.ravel(), pd.ravel()), axis=1)
    if opt.scheme in ("uniform", "specular-dense"):
        u = qmc.Halton(d=3, scramble=True, seed=opt.seed).random(opt.samples)
        power = 3.0 if opt.scheme == "specular-dense" else 1.0
        return np.stack((HALF_PI * u[:, 0] ** power, HALF_PI * u[:, 1], math.pi * u[:, 2]), axis=1)
    raise InputError("--scheme", f"unknown scheme {opt.scheme!r}; expected one of: {', '.join(SCHEMES)}")


def _aniso_targets(opt: PlanOptions) -> np.ndarray:
    """An anisotropic scheme's (n, 4) targets (θh, θd, φd, φh): merl-grid, the anisotropic table's bin centres
    (:func:`gonio.physics.table.anisobins.bin_angles4`) every stride-th per axis, the first at half a stride; uniform
    and specular-dense, a four-dimensional scrambled Halton sequence with φh = 2π u (and θh as the isotropic
    scheme's)."""
    if opt.scheme == "listed":
        return np.asarray(opt.targets, dtype=np.float64).reshape(-1, 4)
    if opt.scheme == "merl-grid":
        shape = opt.table_shape()
        picks = [np.arange(s // 2, n, s) for s, n in zip(opt.stride, shape)]
        I, L, J, K = (a.ravel() for a in np.meshgrid(*picks, indexing="ij"))
        return _inside_bins(shape, I, L, J, K)
    if opt.scheme in ("uniform", "specular-dense"):
        u = qmc.Halton(d=4, scramble=True, seed=opt.seed).random(opt.samples)
        power = 3.0 if opt.scheme == "specular-dense" else 1.0
        return np.stack((HALF_PI * u[:, 0] ** power, HALF_PI * u[:, 1], math.pi * u[:, 2], 2.0 * math.pi * u[:, 3]),
                        axis=1)
    raise InputError("--scheme", f"{opt.scheme} has no anisotropic form in this version; with --anisotropic use "
                     "merl-grid, uniform or specular-dense")


#: how high above the sample's horizon a target pulled into a cut bin puts the light and the camera: a frame spans
#: a few degrees of elevation about its centre (the sample's size over the distances), which stay in the bin
INSIDE_ELEVATION = math.radians(3.0)


def _inside_bins(shape, I, L, J, K) -> np.ndarray:
    """Targets (θh, θd, φd, φh) in the bins (I, L, J, K) of an anisotropic table: each bin's centre, or for a bin
    the horizon cuts whose centre lies below it (at coarse resolutions a third of the bins above the horizon;
    their centres' targets were unreachable and the bins empty), the point nearest the centre on the way to its
    highest pair (lowest θh and θd, φd nearest 90°: anisobins' fallback) that puts both directions
    :data:`INSIDE_ELEVATION` above the horizon, or the highest pair itself (inset by 1 % of the bin) where none
    does."""
    from gonio.physics.geometry import from_half_diff
    from gonio.physics.table.anisobins import bin_edges4

    th, ph, td, pd = (c[ix] for c, ix in zip(bin_angles4(shape), (I, L, J, K)))
    eh, _, ed, ep = bin_edges4(shape)
    inset = 0.01
    hi_th = eh[I] + inset * (eh[I + 1] - eh[I])
    hi_td = ed[J] + inset * (ed[J + 1] - ed[J])
    hi_pd = np.clip(HALF_PI, ep[K] + inset * (ep[K + 1] - ep[K]), ep[K + 1] - inset * (ep[K + 1] - ep[K]))
    t = np.linspace(0.0, 1.0, 33)[:, None]
    cand = [c + t * (h - c) for c, h in ((th, hi_th), (td, hi_td), (pd, hi_pd))]
    wi, wo = (np.asarray(x) for x in from_half_diff(cand[0], cand[1], cand[2], np.broadcast_to(ph, cand[0].shape)))
    ok = np.minimum(wi[..., 2], wo[..., 2]) >= math.sin(INSIDE_ELEVATION)
    first = np.where(ok.any(axis=0), np.argmax(ok, axis=0), t.size - 1)
    centre_up = np.minimum(wi[0, :, 2], wo[0, :, 2]) > 0  # a centre above the horizon stays the target
    first = np.where(centre_up, 0, first)
    n = np.arange(th.size)
    return np.stack((cand[0][first, n], cand[1][first, n], cand[2][first, n], ph), axis=1)


#: vndf-warped: the NDF's nodes, and the highest incident elevation (the rigs' reach ends before grazing)
VNDF_NODES = 64
VNDF_MAX_THETA_I = math.radians(85.0)


def vndf_shape(samples: int) -> tuple[int, int]:
    """(incident elevations, n) of a vndf-warped scheme of about ``samples`` targets: n_θi ≈ samples^⅓, n² per
    elevation (Dupuy and Jakob's grid: a warped n × n per incidence)."""
    nt = max(2, int(round(samples ** (1.0 / 3.0))))
    return nt, max(2, int(round(math.sqrt(samples / nt))))


def _vndf_targets(opt: PlanOptions) -> np.ndarray:
    """Dupuy and Jakob 2018's sampling as targets: per incident elevation (evenly up to 85°), an n × n grid warped
    by the NDF's VNDF (gonio.physics.table.rgl.warped_pairs), each pair as (θh, θd, φd), φd folded into [0, π)
    (an isotropic, reciprocal BRDF's period)."""
    from gonio.physics.geometry import to_half_diff
    from gonio.physics.table.rgl import warped_pairs

    if opt.ndf is None:
        raise InputError("--scheme", "vndf-warped needs an NDF: the plan takes its prior's (give --prior)")
    nt, n = vndf_shape(opt.samples)
    wi, wo = warped_pairs(np.asarray(opt.ndf, dtype=np.float64), np.linspace(0.0, VNDF_MAX_THETA_I, nt), n)
    th, _, td, pd = to_half_diff(wi, wo)
    return np.stack((np.asarray(th), np.asarray(td), np.mod(np.asarray(pd), math.pi)), axis=1)


def prior_ndf(prior) -> tuple:
    """The NDF a vndf-warped plan follows: the prior material's, from its retro-reflection (luminance)."""
    from gonio.physics.table.rgl import brdf_ndf

    return tuple(round(float(x), 12) for x in brdf_ndf(prior.eval, VNDF_NODES))


# ---------------------------------------------------------------------- poses
def _poses_gonio4(model: Gonio4, targets):
    poses, unreachable = [], []
    current = model.home_pose()
    for n, t in enumerate(targets):
        th, td, pd = t[:3]
        try:
            pose = model.inverse(th, td, pd, None, current=current)
            if len(t) > 3:  # an anisotropic target: its φh set by the spin alone
                pose = _spun(model, pose, float(t[3]))
        except Unreachable as e:
            unreachable.append({"target": n, "reason": str(e)})
            continue
        poses.append({"targets": [n], "axes": pose})
    return poses, unreachable


def _spun(model: Gonio4, pose: dict, phi_h: float) -> dict:
    """``pose`` (an isotropic target's: the branch of its (θh, θd, φd), spin left where it was) with the spin turned
    so that the half vector's azimuth is ``phi_h``. Only the spin differs between the targets of one (θh, θd, φd):
    each frame then sees the same pattern of (θh, θd, φd) about its centre, turned in φh, so that the φh bins of a
    row are sampled alike (choosing a pose per 4D target, the nearest move picked the other side of the camera for
    some φh, and an isotropic plastic's table varied 4 % along φh, χ²/dof 1,600). Turning the sample by δ about
    its normal turns the local frame's directions by −δ: φh falls by δ."""
    spin = model.role("sample_spin")
    ph0 = model.forward({**model.home_pose(), **pose})[3]
    want = pose[spin.name] + math.degrees(ph0 - phi_h)
    for k in (0, -1, 1, -2, 2):  # the turn of 360° that the spin's limits hold
        s = want + 360.0 * k
        if spin.min <= s <= spin.max:
            out = {**pose, spin.name: s}
            model.check_pose({**model.home_pose(), **out})
            return out
    raise Unreachable(f"φh = {math.degrees(phi_h):.2f} deg needs the spin at {want:.2f} deg (mod 360), beyond its "
                      f"limits [{spin.min:g}, {spin.max:g}] deg")


def _poses_sphere(model: Sphere, targets, opt: PlanOptions):
    """One light position per θd slice the targets fall in (MERL's θd bins)."""
    nd = MERL_SHAPE[1]
    arm = model.role("light_arm")
    th, td, pd = targets[:, 0], targets[:, 1], targets[:, 2]
    ci = np.cos(th) * np.cos(td) - np.sin(th) * np.sin(td) * np.cos(pd)
    co = np.cos(th) * np.cos(td) + np.sin(th) * np.sin(td) * np.cos(pd)
    j = np.minimum((td / HALF_PI * nd).astype(np.intp), nd - 1)
    sep = np.degrees(2 * (j + 0.5) * HALF_PI / nd)
    below = (ci <= 0) | (co <= 0)
    near = ~below & (sep < model.min_separation_deg)
    far = ~below & ~near & (sep > arm.max)
    unreachable = []
    for n in np.nonzero(below | near | far)[0]:
        if below[n]:
            why = "the target puts the light or the camera below the horizon"
        elif near[n]:
            why = (f"its θd slice needs a light–camera separation of {sep[n]:.2f} deg, "
                   f"below the minimum {model.min_separation_deg:g} deg")
        else:
            why = f"its θd slice needs a light–camera separation of {sep[n]:.2f} deg, beyond the light arm's limit {arm.max:g} deg"
        unreachable.append({"target": int(n), "reason": why})
    ok = ~(below | near | far)
    poses = []
    for jj in np.unique(j[ok]):
        members = np.nonzero(ok & (j == jj))[0]
        poses.append({"slice": int(jj), "n_targets": int(members.size), "axes": {arm.name: float(sep[members[0]])}})
    return poses, unreachable


# ------------------------------------------------------------------------ plan
def _prior(opt: PlanOptions):
    if opt.prior is None:
        return load_material(GENERIC_PRIOR, name="generic prior"), GENERIC_PRIOR
    if isinstance(opt.prior, dict):
        return load_material(opt.prior, name="the prior material"), opt.prior
    path = resolve_material(opt.prior)
    doc = read_toml(path, "material")
    return load_material(doc, name=str(path)), doc


def make_plan(rig: RigFile, opt: PlanOptions, progress=None) -> dict:
    """The plan (a JSON-serialisable dict) for a loaded rig file and a scheme.
    ``progress``, if given, is called once with the number of poses and returns
    the function called after each pose's bracket is planned (the slow part:
    a progress bar's update, as :func:`gonio.reduction.reducer.reduce_run` takes)."""
    ceiling = max_snr(rig, opt.gain, opt.headroom)
    if opt.snr > ceiling:
        raise InputError("--snr", f"{opt.snr:g} is beyond what one frame of {rig.name} reaches: at most {ceiling:.4g} at "
                         f"full scale less the headroom ({rig.white_level - rig.black_level:g} DN × "
                         f"{rig.radiometry.electrons_per_dn / opt.gain:g} e-/DN, read noise {rig.radiometry.read_noise_e:g} e-); "
                         "ask for at most that")
    if opt.anisotropic and not isinstance(rig.model, Gonio4):
        raise InputError("--anisotropic", f"{rig.name} cannot turn its sample relative to the light and camera, so "
                         "every frame sees one half-vector azimuth φh per (θh, θd, φd); measure anisotropic samples "
                         "on a rig with a sample spin axis (sim:gonio4)")
    prior, prior_doc = _prior(opt)
    if opt.scheme == "vndf-warped" and opt.ndf is None and not opt.anisotropic:
        opt = replace(opt, ndf=prior_ndf(prior))
    targets = targets_for(opt)
    plan = _fly_plan(rig, opt, targets, prior, prior_doc) if opt.fly else _stop_and_go(rig, opt, targets, prior,
                                                                                         prior_doc, progress)
    lobe = None if opt.anisotropic else anisotropic_lobe(prior)
    if lobe is not None:  # an isotropic plan of an anisotropic prior: its summary says what the table folds away
        plan["exposure"]["prior_anisotropic"] = {"alpha_x": float(lobe.alpha_x), "alpha_y": float(lobe.alpha_y)}
    return plan


def _stop_and_go(rig: RigFile, opt: PlanOptions, targets, prior, prior_doc, progress) -> dict:
    if isinstance(rig.model, Gonio4):
        poses, unreachable = _poses_gonio4(rig.model, targets)
    else:
        poses, unreachable = _poses_sphere(rig.model, targets, opt)
    home = rig.model.home_pose()
    unserved = 0
    step = progress(len(poses)) if progress is not None else None
    for p in poses:
        full_pose = {**home, **p["axes"]}
        bracket, u = bracket_for(rig, predicted_radiance(rig, prior, full_pose), opt)
        p["bracket"] = [t for t in bracket for _ in range(max(1, opt.repeats))]
        unserved += u
        if step is not None:
            step(1)
    given = list(range(len(poses)))
    order = order_poses(rig.model, [{**home, **p["axes"]} for p in poses], home) if opt.optimise else given
    est = estimate(rig.model, poses, order, home, rig.readout_s, rig.overlapped_readout)
    est_given = estimate(rig.model, poses, given, home, rig.readout_s, rig.overlapped_readout)
    # the highest exposure fraction any order could reach on this rig
    floor = move_time_bound(rig.model, [{**home, **p["axes"]} for p in poses], home)
    busy = est["exposing_s"] + est["readout_s"]
    est["moving_settling_bound_s"] = floor
    est["exposure_fraction_bound"] = est["exposing_s"] / (floor + busy) if floor + busy > 0 else 0.0
    return _plan_doc(rig, opt, targets, prior_doc, unserved, unreachable, poses, order, est, est_given)


def _plan_doc(rig, opt, targets, prior_doc, unserved, unreachable, poses, order, est, est_given) -> dict:
    scheme = {"name": opt.scheme, "stride": list(opt.stride), "samples": opt.samples, "seed": opt.seed}
    if opt.ndf is not None:
        scheme["ndf"] = list(opt.ndf)
    if opt.scheme == "listed":
        scheme["targets"] = [[float(x) for x in t] for t in targets]
    if opt.anisotropic:  # the reducer bins the run into this table (gonio.reduction.reducer.run_table_shape)
        scheme.update(anisotropic=True, table=list(opt.table_shape()))
    if opt.fly:
        scheme.update(fly=True, max_blur_deg=opt.max_blur, fly_range=opt.fly_range)
    return {
        "format": PLAN_FORMAT,
        "version": PLAN_VERSION,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "gonio_version": __version__,
        "rig": {"spec": rig.spec, "name": rig.name, "sha256": rig.sha256},
        "scheme": scheme,
        "exposure": {"snr": opt.snr, "headroom": opt.headroom, "dynamic_range": opt.dynamic_range, "gain": opt.gain,
                     "repeats": opt.repeats,
                     "prior": prior_doc, "pixels_out_of_range": unserved},
        "n_targets": int(len(targets)),
        "unreachable": group_unreachable(unreachable),
        "poses": poses,
        "order": order,
        "estimate": est,
        "estimate_unordered": est_given,
    }


def _fly_plan(rig: RigFile, opt: PlanOptions, targets, prior, prior_doc) -> dict:
    """A fly plan (gonio.acquisition.fly): sweep groups in place of poses, ordered by their start poses."""
    groups, unreachable, unserved = fly_groups(rig, targets, prior, opt, opt.max_blur, _poses_gonio4, _poses_sphere)
    home = rig.model.home_pose()
    given = list(range(len(groups)))
    starts = [{**home, **g["axes"]} for g in groups]
    est_given = estimate_fly(rig.model, groups, given, home, rig.readout_s, rig.overlapped_readout)
    order, est = given, est_given
    if opt.optimise:  # the tour is planned on the groups' start poses; kept only where it is the faster
        tour = order_poses(rig.model, starts, home)
        est_tour = estimate_fly(rig.model, groups, tour, home, rig.readout_s, rig.overlapped_readout)
        if est_tour["total_s"] < est["total_s"]:
            order, est = tour, est_tour
        turned = _turn_groups(rig, groups, order, home)
        est_turned = estimate_fly(rig.model, turned, order, home, rig.readout_s, rig.overlapped_readout)
        if est_turned["total_s"] < est["total_s"]:
            groups, est = turned, est_turned
    return _plan_doc(rig, opt, targets, prior_doc, unserved, unreachable, groups, order, est, est_given)


def _turn_groups(rig: RigFile, groups: list[dict], order: list[int], home: dict) -> list[dict]:
    """The groups, each swept from the end nearer where the last one left the arm (in the visiting order):
    frames first + k · step become last − k · step, the same centres. A group of an even number of exposures
    ends where it started, of an odd number at its far end; walking the order, each group takes the direction
    whose first run-up is the quicker to reach, so a tour does not run the arm back across every path."""
    from gonio.acquisition.fly import sweep_schedule
    from gonio.acquisition.ordering import move_and_settle

    out = [dict(g) for g in groups]
    here = dict(home)
    for i in order:
        g = out[i]
        if g.get("kind") != "sweep":
            here = {**here, **g["axes"]}
            continue
        spec = rig.model.axes[g["axis"]]
        n = int(g["frames"])
        best = None
        for cand in (g, _reversed(g)):
            sch = sweep_schedule(cand, 0, range(n), spec, rig.readout_s)
            there = {**here, **cand["axes"], cand["axis"]: sch["start"]}
            cost = sum(move_and_settle(rig.model, here, there))
            if best is None or cost < best[0] - 1e-9:
                best = (cost, cand)
        g = out[i] = best[1]
        last = len(g["bracket"]) - 1
        ks = range(n) if last % 2 == 0 else range(n - 1, -1, -1)
        here = {**here, **g["axes"], g["axis"]: sweep_schedule(g, last, ks, spec, rig.readout_s)["end"]}
    return out


def _reversed(g: dict) -> dict:
    """A sweep group run the other way: its last frame centre first, the step negated."""
    if int(g["frames"]) < 2:
        return g
    last = float(g["first"]) + (int(g["frames"]) - 1) * float(g["step"])
    return {**g, "first": last, "step": -float(g["step"]), "axes": {**g["axes"], g["axis"]: last}}


def _category(reason: str) -> str:
    if "horizon" in reason:
        return "below the horizon"
    if "separation" in reason:
        return "light–camera separation"
    return "axis limits"


def group_unreachable(items: list[dict]) -> dict:
    """Unreachable targets by constraint: count, the target indices, one reason
    in full (the targets themselves are regenerated from the scheme)."""
    out: dict[str, dict] = {}
    for it in items:
        g = out.setdefault(_category(it["reason"]), {"count": 0, "targets": [], "example": it["reason"]})
        g["count"] += 1
        g["targets"].append(int(it["target"]))
    return out


def plan_table_shape(plan: dict, source: str = "plan") -> tuple[int, ...]:
    """The table a plan's run is reduced into: an anisotropic plan's ``scheme.table`` (checked), else MERL's."""
    sc = plan.get("scheme", {})
    if sc.get("anisotropic", False) is not True:
        return MERL_SHAPE
    try:
        return check_shape4(sc.get("table"))
    except InputError as e:
        raise InputError(source, f"its anisotropic table: {e.message}", field="scheme.table") from None


def plan_targets(plan: dict) -> np.ndarray:
    """The plan's targets (n, 3), regenerated from its scheme (deterministic)."""
    sc = plan["scheme"]
    ndf = tuple(sc["ndf"]) if sc.get("ndf") is not None else None
    listed = tuple(map(tuple, sc["targets"])) if sc.get("targets") is not None else None
    aniso = sc.get("anisotropic", False) is True
    table = tuple(sc["table"]) if aniso and sc.get("table") is not None else None
    t = targets_for(PlanOptions(sc["name"], tuple(sc["stride"]), sc["samples"], sc["seed"], ndf=ndf, targets=listed,
                                anisotropic=aniso, table=table))
    if len(t) != plan["n_targets"]:
        raise InputError("plan", f"the scheme gives {len(t)} targets, the plan says {plan['n_targets']}")
    return t
