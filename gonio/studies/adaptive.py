"""Where the next poses buy the most accuracy per second: the predicted error of a filled table, and the
choice of an adaptive round (issue 20; decision 0036).

The error a table is judged by (``gonio tradeoff``, :mod:`gonio.studies.compare`) is the log error (Löw et
al. 2012) of the whole table with its holes filled from the nearest measured bin, against the truth, weighted
by each bin's share of the (ωi, ωo) measure. A fitted model stands in for the truth, so that error can be
predicted bin by bin, the very way it is measured (:class:`ErrorMap`):

* an unmeasured bin b above the horizon takes the value of its nearest measured bin n(b) (Euclidean in index
  space, as :func:`gonio.physics.table.fill_nearest`), so its predicted error per channel is
  ln(1 + v(n(b)) cos θi(b)) − ln(1 + f_model(b) cos θi(b)), v being the measured mean (or, for a bin a
  chosen pose will measure, the model's value there): large where the model changes fast between b and the
  bin it is filled from — the lobe of a metal, Fresnel's rise at grazing — and zero for a Lambertian, whose
  filled value and truth differ only by cos θi, which the metric applies to both;
* a measured bin's is its noise, the log value's standard error cos θi · SE / (1 + f cos θi).

The predicted error P is the weighted RMS of those over every bin and channel above the horizon, the
denominator of the filled comparison.

The model is not the truth. Where the bins were measured, the data say how far it is from them: the excess of
the residuals ln(1 + f cos θi) − ln(1 + f_model cos θi) over their noise, D (weighted RMS). The error against
the truth differs from P by the model's own error over the table (the triangle inequality on the weighted
norm), which D estimates where the model was fitted; it is larger where it was not, hence 2 D
(:data:`BAND_FACTOR`). Beyond the rig's reach no measurement checks the model at all: that share U of the
prediction may be anything from none to twice the model's, and the stated band is [P_reach − 2 D, P + 2 D + U]
(:func:`gonio.studies.adaptiverun.table_error`; measured against the truth on every bundled material: README).

A round's choice (:func:`choose`) is greedy in predicted error removed per second of rig time. The domain is
cut into regions (blocks of bins on gonio4, θd slices on the sphere, where one frame holds a slice); a
region's candidate is a pose at its worst reachable bin (largest weighted squared error). A candidate's
sources are the bins its frame covers (the rig's pixel geometry on a coarse grid of the camera), its gain
the drop of Σ w e² when they are measured — their own error becomes noise, and every bin nearer to them than
to its present source is filled from them instead — and its cost its exposures, read-outs, settling and a
move (the average of the last plan's tour: moves included). The best gain per second is taken, the map
updated as if it were measured, and so on, until the round's rig time is spent or the predicted error
reaches the target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from gonio.base.errors import InputError
from gonio.physics.table import above_horizon, bin_angles, bin_index, bin_measure
from gonio.physics.table.core import _check_shape
from gonio.studies.compare import cos_theta_i

__all__ = ["BAND_FACTOR", "ErrorMap", "Candidate", "choose", "block_regions", "slice_regions", "log_noise2", "cos_i",
           "bin_target", "footprint"]

#: the band's half-width in units of D, the model's measured excess misfit (see the module docstring)
BAND_FACTOR = 2.0
#: regions per axis of gonio4's blocks (MERL's 90 × 90 × 180 bins in blocks of 6 × 6 × 12)
BLOCKS_PER_AXIS = 15
#: poses tried per region for its candidate (its bins of most error nearby)
CANDIDATES_PER_REGION = 2
#: the least cost a pose is taken to have (s): a bracket of the shortest exposure with no move is still one frame
MIN_COST_S = 1e-6


def cos_i(shape) -> np.ndarray:
    """cos θi of every bin, shape ``shape``, where the comparison takes it (the centre, or for a bin cut by the
    horizon, over its part above: :func:`gonio.studies.compare.cos_theta_i`), so that the prediction is the
    very metric of ``gonio tradeoff``."""
    return cos_theta_i(shape)[..., 0]


def log_noise2(mean: np.ndarray, se: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """The variance of ln(1 + f cos θi) from a standard error SE of f (first order): (cos · SE / (1 + f cos))²,
    per channel (last axis). ``cos`` broadcasts against ``mean``'s leading axes."""
    c = cos[..., None]
    # f ≥ 0 in the denominator: a dark bin's noisy mean may be negative, and 1 + f cos must stay ≥ 1
    return (c * se / (1.0 + np.maximum(mean, 0.0) * c)) ** 2


@dataclass
class Candidate:
    """A pose a round may take: its target (θh, θd, φd, radians), its axes, the flat bins its frame covers,
    its predicted cost in rig seconds, and (after :meth:`ErrorMap.gain`) the predicted gain."""

    target: tuple
    axes: dict
    sources: np.ndarray
    cost_s: float
    gain: float = 0.0
    box: tuple = ()
    region: int = -1
    bin: int = -1
    fresh: bool = True
    tried: list = field(default_factory=list)  # the region's bins tried for it (:func:`_candidate`)


class ErrorMap:
    """The predicted error of a table filled by nearest measured bin, bin by bin and channel by channel
    (module docstring; a Bayer sensor's pixel measures one channel, so a bin may be measured in some and
    filled in others, as :func:`gonio.physics.table.fill_nearest` fills each channel apart).

    ``model``: the model's value in every bin, shape + (3,) (:func:`gonio.studies.compare.material_table`);
    ``sources``: the entries measured (bool, shape + (3,)); ``values``: their means (shape + (3,), read at
    sources only); ``noise2``: their log noise² (shape + (3,); :func:`log_noise2`), read at sources only."""

    def __init__(self, model, sources, values, noise2):
        src = np.asarray(sources, dtype=bool)
        self.shape = _check_shape(src.shape[:3])
        self.up = above_horizon(self.shape)
        self.w = np.where(self.up, bin_measure(self.shape), 0.0)
        self.cos = cos_i(self.shape)
        self.model = np.asarray(model, dtype=np.float64)
        if not np.all(np.isfinite(self.model)):
            raise InputError("model", "the fitted model is not finite in every bin; nothing can be predicted from it")
        # the model clipped at 0 as the metric clips (compare: log1p of max(f, 0) · cos)
        self.lm = np.log1p(np.maximum(self.model, 0.0) * self.cos[..., None])
        # every measured bin is a source, those wholly below the horizon too: fill_nearest fills from them (only
        # the bins above it are counted)
        self.src = np.broadcast_to(src.reshape(src.shape[:3] + (-1,)), self.shape + (3,)).copy()
        if not self.src.any(axis=(0, 1, 2)).all():
            raise InputError("table", "a channel has no measured bin: nothing to predict its error from")
        self.val = np.where(self.src, np.asarray(values, dtype=np.float64), 0.0)
        self.noise2 = np.where(self.src, np.broadcast_to(np.asarray(noise2, dtype=np.float64).reshape(
            np.shape(noise2)[:3] + (-1,)), self.shape + (3,)), 0.0)
        self.denominator = 3.0 * float(self.w.sum())
        self.dist = np.empty(self.shape + (3,))
        self.near = np.empty(self.shape + (3,), dtype=np.intp)
        for c in range(3):
            d, near = ndimage.distance_transform_edt(~self.src[..., c], return_indices=True)
            self.dist[..., c] = d
            self.near[..., c] = np.ravel_multi_index(tuple(near), self.shape)
        self.e2 = self._e2()

    # ------------------------------------------------------------------ the error
    def _e2(self) -> np.ndarray:
        """Squared predicted error per channel (shape + (3,)) of every bin (after a change, :meth:`add` updates
        only the entries it changed)."""
        v = np.take_along_axis(self.val.reshape(-1, 3), self.near.reshape(-1, 3), axis=0).reshape(self.near.shape)
        filled = (np.log1p(np.maximum(v, 0.0) * self.cos[..., None]) - self.lm) ** 2
        return np.where(self.up[..., None], np.where(self.src, self.noise2, filled), 0.0)

    def predicted(self) -> float:
        """The predicted log error of the filled table (weighted RMS over the bins and channels above the
        horizon)."""
        return math.sqrt(float(self.share().sum()) / self.denominator)

    def share(self) -> np.ndarray:
        """Each bin's weighted squared error summed over the channels (shape): where the predicted error lives."""
        return self.w * self.e2.sum(axis=-1)

    # ----------------------------------------------------------- one candidate
    def _box(self, flat: np.ndarray) -> tuple:
        """The bins a candidate's sources can take over: their bounding box widened by the largest distance
        to a present source inside it (any channel). A bin b outside it is at least that far from the
        sources, and takes them only where its own hole is deeper still (D(b) ≤ D(box) + its distance to the
        box, D being 1-Lipschitz): the few such bins, at the far side of a larger hole, are the approximation
        of the gain."""
        idx = np.unravel_index(flat, self.shape)
        lo = [int(i.min()) for i in idx]
        hi = [int(i.max()) + 1 for i in idx]
        inner = tuple(slice(a, b) for a, b in zip(lo, hi))
        r = int(math.ceil(float(self.dist[inner].max()))) + 1
        return tuple(slice(max(0, a - r), min(n, b + r)) for a, b, n in zip(lo, hi, self.shape))

    def _change(self, flat, noise2):
        """What measuring the bins ``flat`` (in every channel, log noise² ``noise2`` (n,)) changes: the entries
        (bin, channel) that become sources (those not measured yet) or are nearer to a new source than to their
        present one (ties keep their source: fill_nearest's distance transform may break a tie the other way,
        which moves a round's prediction by a per cent or two), as (global bin index, channel, new source (flat bin), new distance,
        whether it becomes a source, its new e²) — and the box they lie in."""
        box = self._box(flat)
        off = np.array([s.start for s in box])
        bshape = tuple(s.stop - s.start for s in box)
        local = np.ravel_multi_index(tuple(np.array(np.unravel_index(flat, self.shape)) - off[:, None]), bshape)
        mask = np.ones(bshape, dtype=bool)
        mask.flat[local] = False
        d, ind = ndimage.distance_transform_edt(mask, return_indices=True)
        src = self.src[box]
        became = ~mask[..., None] & ~src
        changed = (d[..., None] < self.dist[box]) | became
        i, j, k, c = np.nonzero(changed)
        near = np.ravel_multi_index((ind[0][i, j, k] + off[0], ind[1][i, j, k] + off[1], ind[2][i, j, k] + off[2]),
                                    self.shape)
        b = np.ravel_multi_index((i + off[0], j + off[1], k + off[2]), self.shape)
        order = np.argsort(flat)
        pos = order[np.searchsorted(flat[order], near)]  # each changed entry's source, as its index in ``flat``
        new_src = became[i, j, k, c]
        return box, b, c, near, pos, d[i, j, k], new_src, np.asarray(noise2, dtype=np.float64).reshape(-1)[pos]

    def _new_e2(self, b, c, near, pos, new_src, n2, values) -> np.ndarray:
        # a source measured already in that channel fills with its measured value, a new one with its own
        v = np.where(self.src.reshape(-1, 3)[near, c], self.val.reshape(-1, 3)[near, c],
                     np.asarray(values, dtype=np.float64).reshape(-1, 3)[pos, c])
        cos = self.cos.reshape(-1)[b]
        filled = (np.log1p(np.maximum(v, 0.0) * cos) - self.lm.reshape(-1, 3)[b, c]) ** 2
        return np.where(self.up.reshape(-1)[b], np.where(new_src, n2, filled), 0.0)

    def gain(self, flat, values, noise2) -> tuple[float, tuple]:
        """The drop of Σ w e² (over the channels) if the bins ``flat`` were measured with ``values`` (n, 3)
        and log noise² ``noise2`` (n,); and the box it was counted in. Negative where the new sources fill
        their neighbours worse than the old ones did (nearest filling does not choose). A bin measured already
        in a channel keeps its value there (a second measurement would only lower its noise)."""
        flat = np.asarray(flat, dtype=np.intp)
        box, b, c, near, pos, _, new_src, n2 = self._change(flat, noise2)
        new = self._new_e2(b, c, near, pos, new_src, n2, values)
        old = self.e2.reshape(-1, 3)[b, c]
        return float(np.sum(self.w.reshape(-1)[b] * (old - new))), box

    def add(self, flat, values, noise2) -> tuple:
        """Take the bins ``flat`` as measured in every channel with ``values`` (n, 3) and log noise² ``noise2``;
        returns the bounding box (slices) of the bins whose source changed."""
        flat = np.asarray(flat, dtype=np.intp)
        _, b, c, near, pos, d, new_src, n2 = self._change(flat, noise2)
        new = self._new_e2(b, c, near, pos, new_src, n2, values)
        vals = np.asarray(values, dtype=np.float64).reshape(-1, 3)
        val, src, nz = self.val.reshape(-1, 3), self.src.reshape(-1, 3), self.noise2.reshape(-1, 3)
        s = new_src
        val[b[s], c[s]] = vals[pos[s], c[s]]
        src[b[s], c[s]] = True
        nz[b[s], c[s]] = n2[s]
        self.near.reshape(-1, 3)[b, c] = near
        self.dist.reshape(-1, 3)[b, c] = d
        self.e2.reshape(-1, 3)[b, c] = new
        if not b.size:
            return tuple(slice(0, 0) for _ in range(3))
        idx = np.unravel_index(b, self.shape)
        return tuple(slice(int(x.min()), int(x.max()) + 1) for x in idx)


# --------------------------------------------------------------------- regions
def block_regions(shape, per_axis: int = BLOCKS_PER_AXIS) -> np.ndarray:
    """Region ids (shape): blocks of the index grid, ``per_axis`` per axis (gonio4: a pose covers a patch)."""
    shape = _check_shape(shape)
    ids = [np.minimum(np.arange(n) * per_axis // n, per_axis - 1) for n in shape]
    return (ids[0][:, None, None] * per_axis + ids[1][None, :, None]) * per_axis + ids[2][None, None, :]


def slice_regions(shape) -> np.ndarray:
    """Region ids (shape): θd slices (the sphere: one frame holds one)."""
    shape = _check_shape(shape)
    return np.broadcast_to(np.arange(shape[1])[None, :, None], shape).copy()


def _boxes_meet(a: tuple, b: tuple) -> bool:
    return all(x.start < y.stop and y.start < x.stop for x, y in zip(a, b))


# ---------------------------------------------------------------------- choice
def choose(emap: ErrorMap, regions: np.ndarray, allowed: np.ndarray, make, budget_s: float,
           target: float = 0.0, noise2: float = 0.0, shortlist: int = 24, max_poses: int = 100_000,
           log=None, tries: int = CANDIDATES_PER_REGION, one_pose_per_region: bool = False
           ) -> tuple[list[Candidate], float]:
    """A round's poses, greedy in predicted gain per second (module docstring); returns (the chosen, in the
    order chosen; the predicted error after them). ``make(flat_bin, region)`` gives a :class:`Candidate` for a
    bin, or None where the rig cannot reach it (the bin is not offered again); ``allowed`` (bool, shape): the
    bins a candidate may be made at; ``noise2``: the log noise² a newly measured bin is predicted to have.
    The map is updated with each choice (as if measured at the model's values). Stops when the next best
    candidate does not fit in ``budget_s``, gains nothing, or the predicted error is at most ``target``.
    ``tries``: bins tried per region for its candidate; ``one_pose_per_region``: a region is one pose (the
    sphere's θd slice, whose every bin gives the same light position), so it is not offered again once chosen."""
    flat_regions = regions.reshape(-1)
    n_regions = int(flat_regions.max()) + 1
    order = np.argsort(flat_regions, kind="stable")
    starts = np.searchsorted(flat_regions[order], np.arange(n_regions + 1))
    ok = (np.asarray(allowed, dtype=bool) & emap.up).reshape(-1).copy()
    cache: dict[int, Candidate] = {}
    chosen: list[Candidate] = []
    spent = 0.0
    while len(chosen) < max_poses:
        share3 = emap.share()
        if math.sqrt(float(share3.sum()) / emap.denominator) <= target:
            break
        share = share3.reshape(-1)
        mass = np.bincount(flat_regions, weights=np.where(ok, share, 0.0), minlength=n_regions)
        top = [int(r) for r in np.argsort(-mass)[:shortlist] if mass[r] > 0]
        if not top:
            break
        scores = []  # _score's, made when a region is first searched in this pass

        def search(r: int) -> Candidate | None:
            if not scores:
                scores.append(_score(emap, share3))
            c = _candidate(emap, r, order[starts[r]:starts[r + 1]], ok, scores[0], make, noise2, tries)
            if c is None:
                cache.pop(r, None)
            else:
                cache[r] = c
            return c

        for r in top:
            if r not in cache:
                search(r)
        # lazy greedy (Minoux 1978): a stale gain is taken for an upper bound (a pose gains less once its
        # neighbours are measured — not always: a neighbour that fills bins worse than before can raise it, so
        # this is a heuristic here), and only the best is recounted until the best is fresh
        best = None
        while True:
            live = [cache[r] for r in top if r in cache]
            if not live:
                break
            c = max(live, key=lambda c: c.gain / max(c.cost_s, MIN_COST_S))
            if c.fresh:
                best = c
                break
            # searched again, not only recounted: where its neighbours were measured, another bin may now be best
            search(c.region)
        if best is None:  # every shortlisted region's bins were out of reach (and are not offered again)
            continue
        if best.gain <= 0:
            # the best pose there would fill its neighbours worse than their present sources do: its bin is not
            # offered again, and the region's next worst bin is tried
            ok[best.tried or [best.bin]] = False
            del cache[best.region]
            continue
        if spent + best.cost_s > budget_s:
            break
        changed = emap.add(*_as_measured(emap, best, noise2))
        ok[best.sources] = False
        ok[best.bin] = False
        if one_pose_per_region:
            ok[order[starts[best.region]:starts[best.region + 1]]] = False
        spent += best.cost_s
        chosen.append(best)
        del cache[best.region]
        if log is not None:
            log(best, emap.predicted())
        for c in cache.values():
            if c.fresh and _boxes_meet(c.box, changed):
                c.fresh = False
    return chosen, emap.predicted()


def _as_measured(emap: ErrorMap, c: Candidate, noise2: float) -> tuple:
    """A candidate's footprint as a round predicts it measured: (bins, the model's values there, noise²)."""
    return c.sources, emap.model.reshape(-1, 3)[c.sources], np.full(c.sources.size, noise2)


def _score(emap: ErrorMap, share3: np.ndarray) -> np.ndarray:
    """Where in a region to try a pose first (flat): the weighted squared error of each bin's 3 × 3 × 3
    neighbours times its distance to the nearest source. A pose fills the bins nearer to it than to any other
    source, so one in the middle of a hole with error takes over more of it than one beside a source — and
    one at an isolated worst bin fills its neighbours from it, which is worse than from the old sources where
    the error changes faster than the sources' spacing."""
    near = ndimage.uniform_filter(share3, size=3, mode="constant")
    return (near * emap.dist.mean(axis=-1)).reshape(-1)


def _candidate(emap: ErrorMap, region: int, bins: np.ndarray, ok: np.ndarray, share: np.ndarray, make,
               noise2: float, tries: int = CANDIDATES_PER_REGION) -> Candidate | None:
    """The region's candidate: of poses at its ``tries`` allowed bins of highest ``share`` (:func:`_score`), the
    one of most gain per second (:meth:`ErrorMap.gain`). Bins the rig cannot reach are not offered again."""
    best, tried = None, []
    for _ in range(tries):
        live = bins[ok[bins]]
        if not live.size:
            break
        b = int(live[np.argmax(share[live])])
        ok[b] = False  # not tried twice in this search; the reachable ones are given back below
        c = make(b, region)
        if c is None or not c.sources.size:
            continue
        c.region, c.bin = region, b
        tried.append(b)
        c.gain, c.box = emap.gain(*_as_measured(emap, c, noise2))
        if best is None or c.gain / max(c.cost_s, MIN_COST_S) > best.gain / max(best.cost_s, MIN_COST_S):
            best = c
    ok[tried] = True
    if best is not None:
        best.tried = tried
    return best


def bin_target(flat: int, shape) -> tuple[float, float, float]:
    """The centre (θh, θd, φd) of a flat bin."""
    i, j, k = np.unravel_index(int(flat), shape)
    th, td, pd = bin_angles(shape)
    return float(th[i]), float(td[j]), float(pd[k])


def footprint(theta_h, theta_d, phi_d, shape) -> np.ndarray:
    """The flat bins a frame's pixels (their angles, radians) fall in, unique."""
    i, j, k = bin_index(theta_h, theta_d, phi_d, shape)
    return np.unique(np.ravel_multi_index((i, j, k), shape))
