"""Clustered final gathering and coarse-to-fine irradiance interpolation.

Indirect light is smooth, so it is gathered at a few cluster centres and
interpolated to every texel (Wang, Wang, Zhou, Pan, Bao 2009):

1. shading points are clustered by position and normal (adaptive seeding on a
   kd-tree, then k-means on alpha |x - x_k| + sqrt(2 - 2 n . n_k));
2. each centre shoots cosine-distributed gather rays; a hit returns the
   radiance the caller's ``radiance_at`` gives (albedo / pi x irradiance there)
   and the hit distances give the harmonic mean distance R_i (Ward 1988);
3. every centre is an irradiance-cache record valid where Ward's error
   |x - x_i| / R_i + sqrt(1 - n . n_i) is below the accuracy a; a record
   reaches a texel only if the segment between them is free (never across a
   wall); texels no record reaches, or whose records disagree beyond their
   noise, get new, denser clusters at the next level.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .cut import KdTree, covered_area
from .numerics import TINY
from .photons import cosine_fans
from .raytrace import run_chunks
from .texels import orthonormal_basis

R2 = np.array([0.7548776662466927, 0.5698402909980532])  # Roberts' R2 sequence, as direct.py
RAYS_PER_CHUNK = 1 << 18
GATHER_RAYS_PER_CHUNK = 1 << 16  # trace_gather's chunks: small enough that every core has some
PAIRS_PER_CHUNK = 1 << 18
POINTS_PER_CLUSTER = 16  # k-means runs on this many texels per cluster, drawn at random
# One k-means step after the seeding places centres about as well as three, for a third of
# their time; none at all costs accuracy (docs/tuning-history.md).
KMEANS_ITERATIONS = 1
# The ridge of blend's plane fit, over the records' spread: it damps the fit where few records
# disagree, which beat the plain weighted mean on every bench scene (docs/tuning-history.md).
RIDGE = 0.3


def surface_area(tree: KdTree) -> float:
    """Area, m^2, that the points of a kd-tree cover: the sum over its leaves of covered_area."""
    if tree.count == 0:
        return 0.0
    bounds = tree.level_bounds(tree.depth)
    owner = np.repeat(np.arange(len(bounds) - 1), np.diff(bounds))
    area, _ = covered_area(tree.sorted_points, owner, len(bounds) - 1)
    counts = np.diff(bounds)
    # A leaf of n points on a texel grid covers about n / (n - 1) of their spread's area.
    return float(np.sum(area * counts / np.maximum(counts - 1, 1)))


def geometric_distance(x, n, centre, centre_normal, alpha):
    """Wang et al. 2009's variation between shading points: alpha |x - x_k| + sqrt(2 - 2 n . n_k)."""
    diff = x - centre
    d = np.sqrt(np.einsum("ij,ij->i", diff, diff, optimize=True))
    return alpha * d + np.sqrt(np.clip(2.0 - 2.0 * np.einsum("ij,ij->i", n, centre_normal, optimize=True), 0.0, None))


def _argmin_per_group(group, value, groups):
    """Row with the smallest value in each group: (groups,) int, -1 for empty groups."""
    best = np.full(groups, np.inf)
    np.minimum.at(best, group, value)
    winner = np.flatnonzero(value <= best[group])
    row = np.full(groups, -1, np.int64)
    row[group[winner]] = winner
    return row


def cluster_shading_points(points, normals, count: int, rng, alpha: float | None = None,
                           iterations: int = KMEANS_ITERATIONS, normal_split: float = 0.5):
    """Cluster centres among shading points: (K,) indices into ``points``.

    Adaptive seeding: ``count`` seeds spread evenly along the kd-tree order of the points
    (a space-filling order, so each seed owns one compact run of points), plus a second
    seed in runs whose normals spread wider than chord ``normal_split`` (about 29 degrees),
    so creases get a cluster on each side.  Then ``iterations`` steps of k-means by the
    geometric distance with alpha = 1 / cluster spacing, each point choosing among the
    centres within 1.25 spacings (a point with none keeps its cluster).
    Centres snap to the member nearest the mean (a real surface point and normal).
    k-means runs on POINTS_PER_CLUSTER random points per cluster, which places centres as
    well as all points would.
    """
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    n = len(points)
    count = int(min(max(count, 1), n))
    if n == 0:
        return np.zeros(0, np.int64)
    if count >= n:
        return np.arange(n)
    sample = np.arange(n)
    if n > POINTS_PER_CLUSTER * count:
        sample = np.sort(rng.choice(n, POINTS_PER_CLUSTER * count, replace=False))
    p, nrm = points[sample], normals[sample]
    m = len(p)
    tree = KdTree(p, 4)  # its order seeds the clusters
    search = KdTree(p, 16)  # ball queries of about 80 points: larger leaves are 1.6x faster
    run = (np.arange(m) * count) // m  # run of each sorted point
    middle = (np.searchsorted(run, np.arange(count)) + np.searchsorted(run, np.arange(count), side="right")) // 2
    members = tree.order
    seeds = members[middle]
    cos = np.einsum("ij,ij->i", nrm[members], nrm[seeds][run], optimize=True)
    worst = _argmin_per_group(run, cos, count)
    spread = np.sqrt(np.clip(2 - 2 * cos[worst], 0, None)) > normal_split
    seeds = np.concatenate([seeds, members[worst[spread]]])
    if alpha is None:
        alpha = 1.0 / max(np.sqrt(max(surface_area(tree), TINY) / count), TINY)
    spacing = 1.0 / alpha
    centre, centre_normal = p[seeds], nrm[seeds]
    label_of = np.empty(m, np.int64)
    label_of[members] = run
    for _ in range(iterations):
        k = len(centre)
        c, i, _ = search.ball(centre, np.full(k, 1.25 * spacing))
        q = search.order[i]
        metric = geometric_distance(p[q], nrm[q], centre[c], centre_normal[c], alpha)
        best = _argmin_per_group(q, metric, m)
        found = best >= 0
        label_of[found] = c[best[found]]
        sizes = np.bincount(label_of, minlength=k)
        keep = sizes > 0
        mean = np.stack([np.bincount(label_of, p[:, j], minlength=k) for j in range(3)], axis=1)
        mean_n = np.stack([np.bincount(label_of, nrm[:, j], minlength=k) for j in range(3)], axis=1)
        mean /= np.maximum(sizes, 1)[:, None]
        length = np.linalg.norm(mean_n, axis=1, keepdims=True)
        mean_n = np.where(length > 1e-12, mean_n / np.maximum(length, TINY), centre_normal)
        remap = np.cumsum(keep) - 1
        centre, centre_normal = mean[keep], mean_n[keep]
        label_of = remap[label_of]
    metric = geometric_distance(p, nrm, centre[label_of], centre_normal[label_of], alpha)
    snap = _argmin_per_group(label_of, metric, len(centre))
    return np.unique(sample[snap[snap >= 0]])


@dataclass
class GatherResult:
    """value: (K, 3) E / pi at the centres.  distance: (K,) harmonic mean hit distance, metres
    (inf where every ray missed).  noise: (K,) standard error of the value's channel mean.
    rays: rays traced."""

    value: np.ndarray
    distance: np.ndarray
    noise: np.ndarray
    rays: int


@dataclass
class GatherHits:
    """Where the gather rays of K centres, ``rays`` each, met the scene: ray (H,) index into
    the K x rays rays, hits (H, 3), normals (H, 3) facing the ray's origin, prim (H,), mu (H,)
    the cosine between each hit's normal and the way back to the ray's origin; distance (K,)
    harmonic mean hit distance (inf where every ray missed); traced rays."""

    count: int
    rays: int
    ray: np.ndarray
    hits: np.ndarray
    normals: np.ndarray
    prim: np.ndarray
    mu: np.ndarray
    distance: np.ndarray
    traced: int

    def _chunks(self):
        """The hits a chunk of RAYS_PER_CHUNK at a time: (slice, hits, normals, prim, mu)."""
        for start in range(0, len(self.ray), RAYS_PER_CHUNK):
            sl = slice(start, start + RAYS_PER_CHUNK)
            yield sl, self.hits[sl], self.normals[sl], self.prim[sl], self.mu[sl]

    def radiance(self, radiance_at) -> np.ndarray:
        """radiance_at at the hits, (H, 3), a chunk of RAYS_PER_CHUNK hits at a time."""
        out = np.zeros((len(self.ray), 3))
        for sl, y, ny, prim, mu in self._chunks():
            out[sl] = radiance_at(y, ny, prim, mu)
        return out

    def readers(self, earlier_at) -> list:
        """earlier_at's readers of the hits, a chunk of RAYS_PER_CHUNK hits each (``read``)."""
        return [earlier_at(y, ny, prim, mu) for _, y, ny, prim, mu in self._chunks()]

    @staticmethod
    def read(readers) -> np.ndarray:
        """The radiance (H, 3) that ``readers`` give now."""
        return np.concatenate([r() for r in readers]) if readers else np.zeros((0, 3))

    def result(self, radiance: np.ndarray) -> GatherResult:
        """The centres' E / pi from the radiance (H, 3) arriving along the rays that hit (a
        ray that misses brings 0)."""
        owner = self.ray // self.rays
        value = np.stack([np.bincount(owner, radiance[:, c], minlength=self.count) for c in range(3)],
                         axis=1).astype(np.float64)  # (bincount of no hits is int)
        value /= self.rays
        scalar = radiance.mean(axis=1)
        square = np.bincount(owner, scalar * scalar, minlength=self.count) / self.rays
        variance = np.maximum(square - value.mean(axis=1) ** 2, 0.0)
        return GatherResult(value, self.distance, np.sqrt(variance / self.rays), self.traced)


def trace_gather(tracer, points, normals, geometric_normals, rays: int, rng) -> GatherHits:
    """The gather rays of ``final_gather`` traced: cosine-distributed, stratified by an R2
    sequence rotated per point; rays below the geometric surface are not traced.  Chunks of
    points run on every core at once (numpy and embreex release the GIL), each with its own
    random stream, so the result does not depend on the thread count."""
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    geo = np.asarray(geometric_normals, np.float64)
    k = len(points)
    rays = max(int(rays), 1)
    inv_distance = np.zeros(k)
    hits = np.zeros(k)
    per_chunk = max(1, GATHER_RAYS_PER_CHUNK // rays)
    starts = list(range(0, k, per_chunk))
    seeds = rng.integers(0, 2**63 - 1, size=len(starts))
    parts = [None] * len(starts)
    steps = (np.arange(rays) + 0.5)[:, None] * R2[None]
    lift = tracer.offset(points)[:, None].astype(np.float64)
    origins = (points + geo * lift).astype(np.float32)

    def work(j):
        sl = slice(starts[j], min(starts[j] + per_chunk, k))
        m = sl.stop - sl.start
        rotation = np.random.default_rng(seeds[j]).random((m, 1, 2))
        d = cosine_fans(normals[sl], np.mod(rotation + steps[None], 1.0)).astype(np.float32)
        up = np.flatnonzero(np.matmul(d, geo[sl][:, :, None].astype(np.float32))[..., 0].ravel() > 0)
        d = d.reshape(-1, 3)[up]
        owner = up // rays
        origin = origins[sl][owner]
        t, prim = tracer.intersect(origin, d, serial=True)
        hit = prim >= 0
        ray_index, owner, d = up[hit], owner[hit], d[hit]
        t, prim = t[hit].astype(np.float64), prim[hit]
        y = origin[hit].astype(np.float64) + d.astype(np.float64) * t[:, None]
        ny = np.take(tracer.face_normals, prim, axis=0).astype(np.float64)
        along = np.einsum("ij,ij->i", ny, d, optimize=True)
        ny *= np.where(along > 0, -1.0, 1.0)[:, None]
        parts[j] = (ray_index + sl.start * rays, y, ny, prim, np.abs(along), len(up))
        inv_distance[sl] = np.bincount(owner, 1.0 / np.maximum(t, TINY), minlength=m)
        hits[sl] = np.bincount(owner, minlength=m)

    run_chunks(work, len(starts), getattr(tracer, "threads", 1))
    with np.errstate(divide="ignore"):
        distance = np.where(hits > 0, hits / np.maximum(inv_distance, TINY), np.inf)
    traced = int(sum(part[5] for part in parts))
    if parts:
        ray, y, ny, prim, mu = (np.concatenate(a) for a in list(zip(*parts))[:5])
    else:
        ray, y, ny, prim, mu = (np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64),
                                np.zeros(0))
    return GatherHits(k, rays, ray, y, ny, prim, mu, distance, traced)


def final_gather(tracer, points, normals, geometric_normals, rays: int, radiance_at, rng) -> GatherResult:
    """Final gather (Jensen 2001) at points with cosine-distributed rays.

    E / pi = mean over rays of the radiance L arriving along each ray, because with
    pdf cos / pi, E = integral of L cos = pi E[L].  radiance_at(hits (H, 3), hit normals
    (H, 3) facing the ray's origin, triangles (H,), cosines (H,) of the way back at the hits)
    -> (H, 3) W/(m^2 sr).
    Directions are stratified: an R2 sequence, rotated per point.  Rays below the
    geometric surface (shading normals that tilt past it) gather nothing.
    """
    hits = trace_gather(tracer, points, normals, geometric_normals, rays, rng)
    return hits.result(hits.radiance(radiance_at))


@dataclass
class Records:
    """Irradiance-cache records: position, normal, geometric normal (K, 3), value (K, 3) E / pi,
    radius (K,) metres (clamped harmonic mean distance), noise (K,), level (K,)."""

    position: np.ndarray
    normal: np.ndarray
    geometric: np.ndarray
    value: np.ndarray
    radius: np.ndarray
    noise: np.ndarray
    level: np.ndarray

    @staticmethod
    def empty():
        z3 = np.zeros((0, 3))
        return Records(z3, z3, z3, z3, np.zeros(0), np.zeros(0), np.zeros(0, np.int64))

    def extend(self, other: "Records") -> "Records":
        return Records(*(np.concatenate([getattr(self, f), getattr(other, f)]) for f in
                         ("position", "normal", "geometric", "value", "radius", "noise", "level")))

    def __len__(self):
        return len(self.position)


def ward_error(x, n, position, normal, radius):
    """Ward 1988's error of using a record at x: |x - x_i| / R_i + sqrt(1 - n . n_i)."""
    diff = x - position
    d = np.sqrt(np.einsum("ij,ij->i", diff, diff, optimize=True))
    return d / radius + np.sqrt(np.clip(1.0 - np.einsum("ij,ij->i", n, normal, optimize=True), 0.0, None)), d


class Blend:
    """Records blended at texels, accumulated record by record (the blend is a sum, so a
    level adds only its new records).

    Weights 1/eps - 1/a (Ward's 1/eps shifted so they fall to zero at the edge of a record's
    validity, as in Tabellion & Lamorlette 2004).  A record counts only where the segment
    from the texel to it is free; both ends are lifted by a tenth of their distance so
    convex surfaces do not block their own records.

    The texel takes the value at its own position of the plane fitted to its records by
    these weights in its tangent plane (local linear regression, Cleveland 1979), not their
    weighted mean: the mean is biased by the gradient wherever the records lie to one side
    (along a wall's foot, at the edge of a refined patch), which Ward & Heckbert 1992 fix
    with a gradient stored at each record; here the neighbours give it.  A ridge of
    RIDGE x the records' spread keeps two records or a line of them from tilting the plane
    across, and the value stays within the records' own range (per channel).
    """

    def __init__(self, tracer, tree: KdTree, points, normals, geometric_normals, accuracy: float,
                 texel_area: float):
        n = len(points)
        self.tracer, self.tree = tracer, tree
        self.points, self.normals, self.geometric = points, normals, geometric_normals
        self.accuracy, self.texel_area = accuracy, texel_area
        self.weight = np.zeros(n)
        self.sum = np.zeros((n, 3))
        self.high = np.full(n, -np.inf)
        self.low = np.full(n, np.inf)
        self.noise = np.zeros(n)
        self.visibility_rays = 0
        self.tangents = orthonormal_basis(normals)
        self._clear_plane()

    def _clear_plane(self):
        """The plane fit's sums: w u, w v, w u^2, w u v, w v^2 (N, 5) over the records at
        tangent-plane offsets (u, v) from the texel; w u value, w v value (N, 2, 3); the
        records' value range per channel (N, 3) each."""
        n = len(self.points)
        self.moments = np.zeros((n, 5))
        self.first = np.zeros((n, 2, 3))
        self.high3 = np.full((n, 3), -np.inf)
        self.low3 = np.full((n, 3), np.inf)

    def add(self, records: Records, keep_pairs: bool = False):
        """Blend ``records`` into every texel within their validity; with ``keep_pairs``, returns the
        pairs blended, (record (P,), texel (P,), weight (P,)), for ``reblend``."""
        n = len(self.points)
        kept = []
        if len(records) == 0 or n == 0:
            return _pairs(kept)
        a_max = self.accuracy
        reach = a_max * records.radius
        # Batches of records bounded by the texels they can reach.
        estimate = np.cumsum(1.0 + np.pi * reach ** 2 / max(self.texel_area, TINY))
        batch = np.floor(estimate / PAIRS_PER_CHUNK).astype(np.int64)
        for part in np.split(np.arange(len(records)), np.flatnonzero(np.diff(batch)) + 1):
            # A texel facing away from a record (n . n_i <= 0) has Ward's error >= 1 > a: the
            # tree's boxes of normals skip its leaves.
            r, i, _ = self.tree.ball(records.position[part], reach[part],
                                     records.normal[part] if a_max <= 1 else None)
            r = part[r]
            texel = self.tree.order[i]
            eps, dist = ward_error(self.points[texel], self.normals[texel], records.position[r],
                                   records.normal[r], records.radius[r])
            ok = eps < a_max
            r, texel, eps, dist = r[ok], texel[ok], eps[ok], dist[ok]
            far = dist > 1e-9 * np.maximum(records.radius[r], TINY)
            if np.any(far):
                start = self.points[texel[far]]
                lift = (0.1 * dist[far] + self.tracer.offset(start).astype(np.float64))[:, None]
                start = start + self.geometric[texel[far]] * lift
                end = records.position[r[far]] + records.geometric[r[far]] * lift
                seg = end - start
                length = np.sqrt(np.einsum("ij,ij->i", seg, seg, optimize=True))
                blocked = self.tracer.occluded(start, seg / np.maximum(length, TINY)[:, None], length)
                self.visibility_rays += len(start)
                keep = np.ones(len(r), bool)
                keep[np.flatnonzero(far)[blocked]] = False
                r, texel, eps = r[keep], texel[keep], eps[keep]
            w = 1.0 / np.maximum(eps, 1e-6) - 1.0 / a_max
            self._accumulate(r, texel, w, records)
            if keep_pairs:  # stored small: indices below 2^31, weights to float32's 7 digits
                kept.append((r.astype(np.int32), texel.astype(np.int32), w.astype(np.float32)))
        return _pairs(kept)

    def _accumulate(self, r, texel, w, records: Records):
        """Add the pairs (record r, texel, weight w) to the sums, PAIRS_PER_CHUNK at a time so
        the per-pair temporaries stay bounded."""
        for start in range(0, len(r), PAIRS_PER_CHUNK):
            sl = slice(start, start + PAIRS_PER_CHUNK)
            self._accumulate_chunk(r[sl], texel[sl], w[sl], records)

    def _accumulate_chunk(self, r, texel, w, records: Records):
        scatter = _Scatter(texel, len(self.points))
        scatter.add(self.weight, w)
        scalar_value = records.value.mean(axis=1)
        np.maximum.at(self.high, texel, scalar_value[r])
        np.minimum.at(self.low, texel, scalar_value[r])
        np.maximum.at(self.noise, texel, records.noise[r])
        d = records.position[r] - self.points[texel]
        u = np.einsum("ij,ij->i", d, np.take(self.tangents[0], texel, axis=0), optimize=True)
        v = np.einsum("ij,ij->i", d, np.take(self.tangents[1], texel, axis=0), optimize=True)
        wu, wv = w * u, w * v
        for j, m in enumerate((wu, wv, wu * u, wu * v, wv * v)):
            scatter.add(self.moments[:, j], m)
        for c in range(3):
            value = records.value[r, c]
            scatter.add(self.sum[:, c], w * value)
            scatter.add(self.first[:, 0, c], wu * value)
            scatter.add(self.first[:, 1, c], wv * value)
            np.maximum.at(self.high3[:, c], texel, value)
            np.minimum.at(self.low3[:, c], texel, value)

    def reblend(self, pairs, records: Records):
        """The blend of only ``records`` over the pairs an earlier ``add`` of records at the same
        places returned (the same weights, new values), replacing what was blended before."""
        n = len(self.points)
        self.weight, self.sum = np.zeros(n), np.zeros((n, 3))
        self.high, self.low, self.noise = np.full(n, -np.inf), np.full(n, np.inf), np.zeros(n)
        self._clear_plane()
        self._accumulate(*pairs, records)

    def result(self, tolerance: float):
        """(value (N, 3), covered (N,), disagree (N,)): disagree where the spread of the values
        reaching a texel exceeds ``tolerance`` x their mean plus three times their noise."""
        covered = self.weight > 0
        value = self.sum / np.maximum(self.weight, TINY)[:, None]
        i = np.flatnonzero(covered)
        value[i] = self._plane(i, value[i])
        mean = value.mean(axis=1)
        spread = np.where(covered, self.high - self.low, 0.0)
        disagree = covered & (spread > tolerance * np.abs(mean) + 3.0 * np.sqrt(2.0) * self.noise)
        return value, covered, disagree

    def _plane(self, i, mean):
        """The fitted planes' values at texels i (their records' weighted mean is ``mean``)."""
        s0 = self.weight[i]
        su, sv, suu, suv, svv = (self.moments[i] / s0[:, None]).T
        cuu = np.maximum(suu - su * su, 0.0)
        cvv = np.maximum(svv - sv * sv, 0.0)
        cuv = suv - su * sv
        # The ridge: RIDGE x the spread, and a millionth of the records' mean square offset so
        # that one record (no spread) gives its value and not its rounding.
        ridge = RIDGE * 0.5 * (cuu + cvv) + 1e-6 * (suu + svv)
        a, b = cuu + ridge, cvv + ridge
        det = a * b - cuv * cuv
        first = self.first[i] / s0[:, None, None]
        cu = first[:, 0] - su[:, None] * mean
        cv = first[:, 1] - sv[:, None] * mean
        # det is 0 only where every record sits on the texel: no tilt then.
        inverse = np.divide(1.0, det, out=np.zeros_like(det), where=det > 0)[:, None]
        gu = (b[:, None] * cu - cuv[:, None] * cv) * inverse
        gv = (a[:, None] * cv - cuv[:, None] * cu) * inverse
        value = mean - gu * su[:, None] - gv * sv[:, None]
        return np.clip(value, self.low3[i], self.high3[i])


class _Scatter:
    """Sums of per-pair values into per-texel arrays.  Where a chunk's pairs touch few of the
    texels, over the touched ones only: a bincount over every texel per chunk would make a large
    bake's blend quadratic in its texels."""

    def __init__(self, texel: np.ndarray, texels: int):
        if 4 * len(texel) >= texels:
            self.at, self.index, self.size = slice(None), texel, texels
        else:
            self.at, self.index = np.unique(texel, return_inverse=True)
            self.size = len(self.at)

    def add(self, target: np.ndarray, values: np.ndarray):
        """target (N,) (a view is written through) += the sum of ``values`` per texel."""
        target[self.at] += np.bincount(self.index, values, minlength=self.size)


def _pairs(kept):
    if not kept:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return tuple(np.concatenate(a) for a in zip(*kept))


def fallback(tracer, records: Records, points, normals, geometric_normals, rays_used: list):
    """Values for texels no record reaches: the nearest visible records by Ward's error,
    ignoring the accuracy bound (the nearest records regardless of visibility if none is)."""
    n = len(points)
    if n == 0 or len(records) == 0:
        return np.zeros((n, 3))
    tree = KdTree(records.position, 2)
    m = min(8, len(records))
    q, i, _, _, _ = tree.nearest(points, m)
    r = tree.order[i]
    eps, dist = ward_error(points[q], normals[q], records.position[r], records.normal[r], records.radius[r])
    a = points[q]
    lift = (0.1 * dist + tracer.offset(a).astype(np.float64))[:, None]
    a = a + geometric_normals[q] * lift
    b = records.position[r] + records.geometric[r] * lift
    seg = b - a
    length = np.linalg.norm(seg, axis=1)
    blocked = tracer.occluded(a, seg / np.maximum(length, TINY)[:, None], length) & (dist > 0)
    rays_used.append(len(a))
    visible_any = np.bincount(q[~blocked], minlength=n) > 0
    use = ~blocked | ~visible_any[q]
    w = np.where(use, 1.0 / np.maximum(eps, 1e-6), 0.0)
    wsum = np.bincount(q, w, minlength=n)
    value = np.stack([np.bincount(q, w * records.value[r, c], minlength=n) for c in range(3)], axis=1)
    return value / np.maximum(wsum, TINY)[:, None]


@dataclass
class GatherScene:
    """Where irradiance_cache gathers: the ray scene and the texels, points (N, 3) world,
    metres, unit shading normals and unit geometric normals on their side (float64)."""

    tracer: object
    points: np.ndarray
    normals: np.ndarray
    geometric_normals: np.ndarray

    def __post_init__(self):
        self.points = np.asarray(self.points, np.float64)
        self.normals = np.asarray(self.normals, np.float64)
        self.geometric_normals = np.asarray(self.geometric_normals, np.float64)


@dataclass
class ArrivingLight:
    """The light gather rays bring back.  radiance_at(y, ny, prim, mu) -> (H, 3): the
    radiance leaving hits y (H, 3) with normals ny on triangles prim towards the ray's origin,
    which lies at cosine mu (H,) from ny.
    earlier_at: None, or a callable of the same arguments returning a reader, a callable
    () -> (H, 3) of the radiance as it is now, added to radiance_at's.  passes: how many times
    level 0 is first evaluated on its own, each time handing its texel values (N, 3) to
    on_pass (which may change what the readers return)."""

    radiance_at: object
    earlier_at: object = None
    passes: int = 0
    on_pass: object = None


@dataclass
class CacheSettings:
    """irradiance_cache's knobs: level 0's cluster count, rays per cluster centre, Ward's
    accuracy a, refinement levels after level 0, the tolerance of records' disagreement (in
    units of their noise) and the budget (all levels gather at most budget x clusters centres)."""

    clusters: int = 1000
    rays: int = 128
    accuracy: float = 0.3
    levels: int = 2
    tolerance: float = 0.15
    budget: float = 4.0


@dataclass
class LevelGather:
    """One level's gather: its centres (texel indices), their gather rays' hits, the fixed
    part of the light the hits bring, the readers of earlier passes' light (or None) and the
    records' radii."""

    scene: GatherScene
    level: int
    centres: np.ndarray
    hits: GatherHits
    fixed: np.ndarray
    readers: object
    radius: np.ndarray

    def arriving(self) -> np.ndarray:
        return self.fixed if self.readers is None else self.fixed + self.hits.read(self.readers)

    def records(self) -> Records:
        """The level's records of the light arriving now."""
        result = self.hits.result(self.arriving())
        c, scene = self.centres, self.scene
        return Records(scene.points[c], scene.normals[c], scene.geometric_normals[c], result.value, self.radius,
                       result.noise, np.full(len(c), self.level))


class CacheRun:
    """One irradiance_cache call across its levels: the records so far, their blend at the
    texels and the stats (Ward 1988's irradiance cache over Wang et al. 2009's clusters)."""

    def __init__(self, scene: GatherScene, light: ArrivingLight, rng, settings: CacheSettings, cancelled=None):
        self.scene, self.light, self.rng, self.settings, self.cancelled = scene, light, rng, settings, cancelled
        self.stats = {"clusters": [], "gather rays": [], "visibility rays": 0, "uncovered texels": 0,
                      "refined texels": [], "records": 0, "seconds": {"interpolation": 0.0}}
        self.visibility = []  # visibility rays of each fallback

    def stopped(self) -> bool:
        return self.cancelled is not None and self.cancelled()

    def interpolation(self, clock: float):
        self.stats["seconds"]["interpolation"] += time.perf_counter() - clock

    def run(self, progress=None):
        """(values (N, 3) float64, stats), or (None, stats) if cancelled."""
        scene, settings, stats = self.scene, self.settings, self.stats
        points, normals, geo = scene.points, scene.normals, scene.geometric_normals
        n = len(points)
        if n == 0:
            return np.zeros((0, 3)), stats
        tree = KdTree(points, 8, normals=normals)
        area = max(surface_area(tree), TINY)
        blend = Blend(scene.tracer, tree, points, normals, geo, settings.accuracy, area / n)
        records = Records.empty()
        todo = np.arange(n)
        spacing = np.sqrt(area / max(settings.clusters, 1))
        remaining = int(settings.budget * settings.clusters)
        value = np.zeros((n, 3))
        covered = np.zeros(n, bool)
        for level in range(settings.levels + 1):
            if len(todo) == 0 or remaining <= 0:
                break
            if self.stopped():
                return None, stats
            gathered = self.gather_level(todo, level, spacing, remaining)
            remaining -= len(gathered.centres)
            new = self.blend_level(blend, gathered)
            if new is None:
                return None, stats
            records = records.extend(new)
            stats["clusters"].append(int(len(gathered.centres)))
            stats["gather rays"].append(int(gathered.hits.traced))
            clock = time.perf_counter()
            value, covered, disagree = blend.result(settings.tolerance)
            self.interpolation(clock)
            todo = np.flatnonzero(~covered | disagree)
            stats["refined texels"].append(int(len(todo)))
            spacing *= 0.5
            if progress is not None:
                progress((level + 1) / (settings.levels + 1))
        self.fill_uncovered(value, covered, records)
        self.visibility.append(blend.visibility_rays)
        stats["visibility rays"] = int(sum(self.visibility))
        stats["records"] = len(records)
        stats["texel noise"] = blend.noise.astype(np.float32)  # the largest standard error reaching each texel
        return value, stats

    def gather_level(self, todo: np.ndarray, level: int, spacing: float, remaining: int) -> LevelGather:
        """Cluster this level's texels ``todo`` at its spacing and trace their centres' gather rays."""
        scene, settings, rng = self.scene, self.settings, self.rng
        points, normals, geo = scene.points, scene.normals, scene.geometric_normals
        share = len(todo) / len(points)
        want = int(np.ceil(settings.clusters * share * 4 ** level))
        want = max(1, min(want, remaining, len(todo)))
        centres = todo[cluster_shading_points(points[todo], normals[todo], want, rng,
                                              alpha=1.0 / max(spacing, TINY))]
        hits = trace_gather(scene.tracer, points[centres], normals[centres], geo[centres], settings.rays, rng)
        fixed = hits.radiance(self.light.radiance_at)
        readers = hits.readers(self.light.earlier_at) if self.light.earlier_at is not None else None
        radius = np.clip(hits.distance, spacing / (2 * settings.accuracy), 1.5 * spacing / settings.accuracy)
        return LevelGather(scene, level, centres, hits, fixed, readers, radius)

    def blend_level(self, blend: Blend, gathered: LevelGather):
        """The level's records, added to the blend; at level 0 after the light's passes (the
        last pass's records), None if cancelled."""
        passes = self.light.passes if gathered.level == 0 else 0
        new = gathered.records()
        clock = time.perf_counter()
        pairs = blend.add(new, keep_pairs=gathered.level == 0 and self.light.passes > 0)
        self.interpolation(clock)
        scene = self.scene
        for _ in range(passes):
            clock = time.perf_counter()
            early, reached, _ = blend.result(self.settings.tolerance)
            lost = np.flatnonzero(~reached)
            if len(lost):
                early[lost] = fallback(scene.tracer, new, scene.points[lost], scene.normals[lost],
                                       scene.geometric_normals[lost], self.visibility)
            self.interpolation(clock)
            if self.stopped():
                return None
            self.light.on_pass(early)
            new = gathered.records()
            clock = time.perf_counter()
            blend.reblend(pairs, new)
            self.interpolation(clock)
        return new

    def fill_uncovered(self, value: np.ndarray, covered: np.ndarray, records: Records):
        """Texels no record reached take the records they see (``fallback``)."""
        scene = self.scene
        lost = np.flatnonzero(~covered)
        self.stats["uncovered texels"] = int(len(lost))
        if len(lost):
            clock = time.perf_counter()
            value[lost] = fallback(scene.tracer, records, scene.points[lost], scene.normals[lost],
                                   scene.geometric_normals[lost], self.visibility)
            self.interpolation(clock)


def irradiance_cache(scene: GatherScene, light: ArrivingLight, rng, settings: CacheSettings | None = None,
                     progress=None, cancelled=None):
    """Indirect E / pi at every texel, gathered at clusters and interpolated coarse to fine.

    Level 0 clusters all texels into ``settings.clusters``; each later level halves the cluster
    spacing over the texels that no record reached or whose records disagree, and gathers
    only there, so converged neighbourhoods cost no rays.  Record radii are clamped to
    [spacing / (2a), 1.5 spacing / a] of their level (Tabellion & Lamorlette 2004 clamp R too):
    each record reaches half its cluster spacing at least and 1.5 spacings at most.
    Light that arrives along a ray is ``light`` (ArrivingLight); level 0's rays, readers and
    weights are made once for all of its passes.
    Returns (values (N, 3) float64, stats dict), or (None, stats) if ``cancelled()`` turns true.
    """
    return CacheRun(scene, light, rng, settings or CacheSettings(), cancelled).run(progress)
