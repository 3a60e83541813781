"""Photon tree and the photon illumination cut (Wang, Wang, Zhou, Pan, Bao 2009).

A balanced kd-tree over photon positions is built level by level (median
splits, one sort per level, no Python loop over photons).  Irradiance from
the photons is estimated two ways:

- at a tree node: E_node = (flux of the node's photons facing the node's
  normal) / A_node, A_node = 12 sqrt(lambda_1 lambda_2) from the two largest
  variances of the photon positions (``covered_area``; exact for photons
  uniform on a parallelogram, where the reference's l^2 of the box is not);
- exactly (Jensen 2001, the radiance estimate): E(x, n) = flux of the photons facing n
  inside the disc through the k-th nearest / (pi r_k^2), r_k its distance
  (the k-th itself left out, which makes uniform density unbiased); where a
  surface edge cuts the disc the area is the part on the surface, measured
  with a few rays (``disc_coverage``), which removes the 2x (edge) and 4x
  (corner) darkening of the plain estimate.

The illumination cut starts at a coarse tree level and replaces a node by its
children while E_node and the exact estimate at the node's representative
photon disagree by more than the threshold (relative), or its photons' normals
turn more than 37 degrees from the representative's, down to nodes of about k
photons (finer than the exact estimate's own disc gains nothing).  Cut nodes
keep the exact estimate at their representative over a disc of up to 16k of
their photons (the representative left out of its own estimate) and are
blended at a query with radial-basis weights max(0, 1 - (d / l)^2) *
max(0, n_j . n) * max(0, 1 - h / (0.1 l)), l = 1.5 x the distance from the
representative to the node's farthest photon, h the query's distance from the
node's plane (a node lights its own surface, not a parallel wall behind it).
A lookup descends the tree by its split planes to its home cut node and blends
that node's 16 nearest neighbours (cut nodes whose supports meet), or all of
them where none of those weighs it; a query no node reaches reads 0: no photon
nearby faces its way (the k nearest would lie beyond a wall).
With threshold 0 no node is ever accepted: the cut ends in "unresolved"
leaves, and a query that one reaches gets the exact estimate, so threshold 0
is the full photon estimate.

Positions are float64 throughout: a 10 km scene must still resolve
millimetre nodes, and sums of squares cancel.
"""

from __future__ import annotations

import numpy as np

from .numerics import TINY
from .texels import orthonormal_basis

QUERIES_PER_CHUNK = 4096
LOOKUPS_PER_CHUNK = 1 << 12  # (n, NEIGHBOURS) float32 blocks that stay in cache
PAIRS_PER_BATCH = 1 << 21
EDGE_FILL = 0.85  # photons filling less of their disc than this were cut by an edge
DISC_PROBES = 24  # rays per estimate that measure how much of its disc is on a surface
COARSE = 16  # photons per node of the coarse cut, in units of k
WIDE = 16  # an accepted node's value averages up to WIDE x k photons
SUPPORT = 1.5  # a cut node's radial-basis support, in units of its photons' farthest reach
COHERENT = 0.8  # least n_j . n_rep in an accepted node (37 degrees)
NEIGHBOURS = 16  # cut nodes a lookup blends: those nearest its home node that face its way
PLANE = 0.1  # a node's weight falls to 0 this far off its plane, in units of its support
SHRINK = 1.6  # a k-nearest search first reads the points within a radius holding about SHRINK x k


def _segment_min_max(values: np.ndarray, bounds: np.ndarray):
    """Per-segment min and max of (M, 3) ``values`` over [bounds[i], bounds[i+1]); empty -> (inf, -inf)."""
    n = len(bounds) - 1
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    counts = np.diff(bounds)
    full = counts > 0
    if np.any(full):
        starts = bounds[:-1][full]
        lo[full] = np.minimum.reduceat(values, starts, axis=0)
        hi[full] = np.maximum.reduceat(values, starts, axis=0)
    return lo, hi


def _expand(starts: np.ndarray, counts: np.ndarray):
    """Indices start[i] .. start[i] + count[i] - 1 for every i, and which i each came from."""
    owner = np.repeat(np.arange(len(starts)), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    return np.repeat(starts, counts) + (np.arange(len(owner)) - first), owner


def _box_distance2(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Squared distance from points to axis-aligned boxes (0 inside; inf for empty boxes)."""
    with np.errstate(invalid="ignore"):
        d = x - np.minimum(np.maximum(x, lo), hi)
        d2 = np.einsum("ij,ij->i", d, d, optimize=True)
    return np.where(np.isnan(d2), np.inf, d2)


class KdTree:
    """Balanced kd-tree over points, implicit: level L has 2^L nodes and node i
    of level L holds sorted points [bounds[L][i], bounds[L][i + 1]) with
    bounds[L][i] = floor(i M / 2^L), so children split their parent at its median
    along the parent's longest box side.

    points: (M, 3) world, metres.  leaf_size: points per leaf (at most about twice that).
    normals: optional (M, 3) unit; nodes then keep a box of their normals, so ball queries
    can skip nodes whose every point faces away from the query normal.
    sorted_points (M, 3) float64 and ``order`` (M,) (sorted position -> input index).
    """

    def __init__(self, points: np.ndarray, leaf_size: int = 8, normals: np.ndarray | None = None):
        p = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
        m = len(p)
        self.count = m
        depth = 0
        if m > 0:
            want = int(np.ceil(np.log2(max(m / max(leaf_size, 1), 1.0))))
            depth = max(0, min(want, int(np.floor(np.log2(m)))))
        self.depth = depth
        order = np.arange(m)
        columns = [np.ascontiguousarray(p[:, c]) for c in range(3)]  # 1D reductions are fast
        self.split_axis = []
        self.split_value = []
        for level in range(depth):
            nodes = 1 << level
            bounds = self.level_bounds(level)
            starts = bounds[:-1]  # every node holds points at levels < depth
            lo = np.stack([np.minimum.reduceat(col, starts) for col in columns], axis=1)
            hi = np.stack([np.maximum.reduceat(col, starts) for col in columns], axis=1)
            extent = hi - lo
            axis = np.argmax(extent, axis=1)
            owner = np.repeat(np.arange(nodes), np.diff(bounds))
            along = axis[owner]
            coordinate = np.where(along == 0, columns[0], np.where(along == 1, columns[1], columns[2]))
            low = np.take_along_axis(lo, axis[:, None], 1)[:, 0]
            scale = 0.5 / np.maximum(np.take_along_axis(extent, axis[:, None], 1)[:, 0], TINY)
            # Node index plus the coordinate mapped into [0, 0.5]: one sort orders every node at once.
            key = owner + (coordinate - low[owner]) * scale[owner]
            perm = np.argsort(key)
            order = order[perm]
            columns = [col[perm] for col in columns]
            right_first = self.level_bounds(level + 1)[1::2]
            self.split_axis.append(axis)
            self.split_value.append(coordinate[perm][np.minimum(right_first, m - 1)])
        self.order = order
        self.sorted_points = p[order]
        lo, hi = _segment_min_max(self.sorted_points, self.level_bounds(depth))
        self.lo = [None] * (depth + 1)
        self.hi = [None] * (depth + 1)
        self.lo[depth], self.hi[depth] = lo, hi
        for level in range(depth - 1, -1, -1):
            self.lo[level] = np.minimum(self.lo[level + 1][0::2], self.lo[level + 1][1::2])
            self.hi[level] = np.maximum(self.hi[level + 1][0::2], self.hi[level + 1][1::2])
        self.sorted_normals = None
        if normals is not None:
            self.sorted_normals = np.asarray(normals, np.float64).reshape(-1, 3)[order]
            nlo, nhi = _segment_min_max(self.sorted_normals, self.level_bounds(depth))
            self.normal_lo = [None] * (depth + 1)
            self.normal_hi = [None] * (depth + 1)
            self.normal_lo[depth], self.normal_hi[depth] = nlo, nhi
            for level in range(depth - 1, -1, -1):
                self.normal_lo[level] = np.minimum(self.normal_lo[level + 1][0::2], self.normal_lo[level + 1][1::2])
                self.normal_hi[level] = np.maximum(self.normal_hi[level + 1][0::2], self.normal_hi[level + 1][1::2])
        self.scale = float(np.max(self.hi[0] - self.lo[0])) if m else 0.0

    def level_bounds(self, level: int) -> np.ndarray:
        nodes = 1 << level
        return (np.arange(nodes + 1, dtype=np.int64) * self.count) // nodes

    def locate(self, queries: np.ndarray, level: int) -> np.ndarray:
        """The node of ``level`` whose half-spaces hold each query: (Q,) int."""
        node = np.zeros(len(queries), np.int64)
        for l in range(min(level, self.depth)):
            axis = self.split_axis[l][node]
            right = queries[np.arange(len(queries)), axis] >= self.split_value[l][node]
            node = 2 * node + right
        return node

    def _leaves(self, queries: np.ndarray, radius: np.ndarray, facing: np.ndarray | None = None):
        """Leaves whose boxes come within ``radius`` (Q,) of each query (Q, 3) (with ``facing``,
        whose box of normals holds one facing the query's normal).

        Returns (query (L,), leaf (L,), near2 (L,), far2 (L,)): the squared distances from the
        query to the nearest and the farthest point of the leaf's box, sorted by query.
        """
        r2 = np.asarray(radius, np.float64) ** 2
        q = np.arange(len(queries))
        node = np.zeros(len(queries), np.int64)
        for level in range(self.depth + 1):
            near2 = _box_distance2(queries[q], self.lo[level][node], self.hi[level][node])
            keep = near2 <= r2[q]
            if facing is not None:
                # Largest n_j . n over the node's box of normals.
                f = facing[q]
                best = np.maximum(f * self.normal_lo[level][node], f * self.normal_hi[level][node]).sum(axis=1)
                keep &= best > 0
            q, node, near2 = q[keep], node[keep], near2[keep]
            if level < self.depth:
                q = np.repeat(q, 2)
                node = (2 * node[:, None] + np.array([0, 1])).ravel()
        x = queries[q]
        corner = np.maximum(np.abs(x - self.lo[self.depth][node]), np.abs(x - self.hi[self.depth][node]))
        return q, node, near2, np.einsum("ij,ij->i", corner, corner, optimize=True)

    def _points(self, queries, q, leaf, r2, facing):
        """The points of leaves ``leaf`` within squared distance r2 (Q,) of their queries ``q``."""
        bounds = self.level_bounds(self.depth)
        index, owner = _expand(bounds[leaf], bounds[leaf + 1] - bounds[leaf])
        q = q[owner]
        diff = self.sorted_points[index] - queries[q]
        d2 = np.einsum("ij,ij->i", diff, diff, optimize=True)
        keep = d2 <= r2[q]
        if facing is not None:
            keep &= np.einsum("ij,ij->i", self.sorted_normals[index], facing[q], optimize=True) > 0
        return q[keep], index[keep], d2[keep]

    def ball(self, queries: np.ndarray, radius: np.ndarray, facing: np.ndarray | None = None):
        """Every point within ``radius`` (Q,) of each query (Q, 3); with ``facing`` (Q, 3) unit
        normals (tree built with normals), only points whose normal n_j has n_j . n > 0.

        Returns (query (P,), sorted point index (P,), squared distance (P,)), sorted by query.
        """
        if self.count == 0 or len(queries) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        radius = np.asarray(radius, np.float64)
        q, leaf, _, _ = self._leaves(queries, radius, facing)
        return self._points(queries, q, leaf, radius ** 2, facing)

    def guess_radius(self, queries: np.ndarray, k: int) -> np.ndarray:
        """A radius holding about k points around each query, from the density of the node
        with about 2k points that contains it (area = product of its two longest box sides)."""
        level = int(np.clip(np.floor(np.log2(max(self.count / max(2 * k, 1), 1.0))), 0, self.depth))
        node = self.locate(queries, level)
        bounds = self.level_bounds(level)
        counts = (bounds[node + 1] - bounds[node]).astype(np.float64)
        extent = np.sort(self.hi[level][node] - self.lo[level][node], axis=1)
        area = extent[:, 1] * extent[:, 2]
        radius = np.sqrt(k * area / (np.pi * np.maximum(counts, 1.0)))
        # A query away from the node's points needs at least the distance to its box.
        radius += np.sqrt(_box_distance2(queries, self.lo[level][node], self.hi[level][node]))
        size = max(self.scale, float(np.abs(self.sorted_points).max()) if self.count else 0.0, 1e-30)
        return np.maximum(radius, 1e-9 * size)

    def nearest(self, queries: np.ndarray, k: int, facing: np.ndarray | None = None,
                max_radius: float = np.inf):
        """The k nearest points of each query (with ``facing``, of those facing its normal).

        Returns (query (P,), sorted index (P,), squared distance (P,), rank (P,), radius2 (Q,)),
        ranks 0..k-1 per query in ascending distance; radius2 is the squared distance of the
        k-th, or max_radius^2 where fewer than k lie within max_radius (the whole tree's
        reach where max_radius is infinite).

        The radius grows from a density guess.  Within it, the leaves a query meets tell how
        many points it holds (a leaf's count, times the share of its box's distance range that
        lies inside): the points are read out to a radius shrunk to hold about SHRINK x k, and
        only a query that then finds fewer than k reads the rest.  So the work per query stays
        near k points where the guess is far too big (a bright spot in a dim node).
        """
        queries = np.asarray(queries, np.float64).reshape(-1, 3)
        n = len(queries)
        k = max(int(k), 1)
        empty = np.zeros(0, np.int64)
        if self.count == 0 or n == 0:
            return empty, empty, np.zeros(0), empty, np.full(n, max_radius ** 2 if np.isfinite(max_radius) else 0.0)
        guess = 1.25 * self.guess_radius(queries, k)
        radius = np.minimum(guess, max_radius)
        corner = np.maximum(np.abs(queries - self.lo[0]), np.abs(queries - self.hi[0]))
        reach = np.linalg.norm(corner, axis=1) * (1 + 1e-9) + TINY  # a ball this big holds every point
        counts = np.diff(self.level_bounds(self.depth)).astype(np.float64)
        found_q, found_i, found_d = [], [], []
        pending = np.arange(n)
        radius2 = np.full(n, np.nan)
        for _ in range(64):
            if len(pending) == 0:
                break
            done_all = np.zeros(len(pending), bool)
            grow = np.ones(len(pending))
            # Batches bounded by the expected number of candidate pairs.
            expected = np.cumsum(2.0 * k * (radius[pending] / guess[pending]) ** 2)
            batch = np.floor(expected / PAIRS_PER_BATCH).astype(np.int64)
            cuts = np.flatnonzero(np.diff(batch)) + 1
            for part in np.split(np.arange(len(pending)), cuts):
                idx = pending[part]
                f = None if facing is None else facing[idx]
                q, i, d2, have = self._ball_points(queries[idx], radius[idx], k, f, counts)
                capped = (radius[idx] >= max_radius) | (radius[idx] >= reach[idx])
                done = (have >= k) | capped
                keep = done[q]
                found_q.append(idx[q[keep]])
                found_i.append(i[keep])
                found_d.append(d2[keep])
                short = done & (have < k)
                radius2[idx[short]] = max_radius ** 2 if np.isfinite(max_radius) else radius[idx[short]] ** 2
                done_all[part] = done
                # Grow by what the ball held: r_k ~ r sqrt(k / held) where density is even.
                grow[part] = np.clip(np.sqrt(SHRINK * k / np.maximum(have, 1.0)), 2.0, 8.0)
            pending = pending[~done_all]
            grow = grow[~done_all]
            radius[pending] = np.minimum(np.minimum(radius[pending] * grow, max_radius),
                                         np.maximum(reach[pending], radius[pending]))
        return _k_nearest(np.concatenate(found_q), np.concatenate(found_i), np.concatenate(found_d), k, radius2)

    def _ball_points(self, x, radius, k, facing, counts):
        """(query (P,), sorted index (P,), squared distance (P,), count per query (m,)) of the
        points within ``radius`` (m,) of queries x (m, 3): read first to a radius shrunk to hold
        about SHRINK x k by ``counts`` (L,), the points per leaf, the rest only where that held
        fewer than k."""
        r2 = radius ** 2
        lq, leaf, near2, far2 = self._leaves(x, radius, facing)
        inside = np.clip((r2[lq] - near2) / np.maximum(far2 - near2, TINY), 0.0, 1.0)
        held = np.bincount(lq, counts[leaf] * inside, minlength=len(x))
        shrunk2 = r2 * np.minimum(SHRINK * k / np.maximum(held, TINY), 1.0)
        first = near2 <= shrunk2[lq]
        q, i, d2 = self._points(x, lq[first], leaf[first], shrunk2, facing)
        have = np.bincount(q, minlength=len(x))
        short = (have < k) & (shrunk2 < r2)
        if np.any(short):  # the shrunk radius held too few: read the rest of the ball
            rest = short[lq] & ~first
            q2, i2, d22 = self._points(x, lq[rest], leaf[rest], r2, facing)
            q, i, d2 = np.concatenate([q, q2]), np.concatenate([i, i2]), np.concatenate([d2, d22])
            # Points of the leaves read first lying between the two radii.
            q3, i3, d23 = self._points(x, lq[short[lq] & first], leaf[short[lq] & first], r2, facing)
            ring = d23 > shrunk2[q3]
            q, i, d2 = (np.concatenate([q, q3[ring]]), np.concatenate([i, i3[ring]]),
                        np.concatenate([d2, d23[ring]]))
            have = np.bincount(q, minlength=len(x))
        return q, i, d2, have


def _k_nearest(q, i, d2, k, radius2):
    """The k nearest of the points found per query, in ascending distance: KdTree.nearest's
    (query, sorted index, squared distance, rank, radius2), radius2 (n,) updated to the k-th's."""
    n = len(radius2)
    # One sort by query, then distance: the key is the query's number plus its distance
    # over (a little more than) its largest, which lies in [0, 1).
    top = np.zeros(n)
    np.maximum.at(top, q, d2)
    order = np.argsort(q + d2 / np.maximum(top[q] * (1.0 + 1e-9), TINY), kind="stable")
    q, i, d2 = q[order], i[order], d2[order]
    first = np.searchsorted(q, np.arange(n))
    rank = np.arange(len(q)) - first[q]
    keep = rank < k
    q, i, d2, rank = q[keep], i[keep], d2[keep], rank[keep]
    kth = rank == k - 1
    radius2[q[kth]] = d2[kth]
    return q, i, d2, rank, radius2


class PhotonEstimate:
    """Photons in a kd-tree with the exact k-nearest irradiance estimate (Jensen 2001, the radiance estimate).

    positions (M, 3) metres, normals (M, 3) unit (the side the photon arrived on),
    flux (M, 3) W.  k: photons per estimate.  max_radius: metres (Jensen's maximum search
    distance); None picks 4x the radius an average-density region needs.  tracer: the scene,
    to measure how much of each estimate's disc lies on a surface (``disc_coverage``).
    """

    def __init__(self, positions, normals, flux, k: int = 100, max_radius: float | None = None,
                 leaf_size: int | None = None, tracer=None):
        self.k = max(int(k), 2)
        self.tracer = tracer
        self.tree = KdTree(positions, leaf_size or max(self.k // 4, 4), normals=normals)
        order = self.tree.order
        self.normals = self.tree.sorted_normals
        self.flux = np.asarray(flux, np.float64).reshape(-1, 3)[order]
        self.count = len(order)
        if max_radius is None:
            max_radius = 4.0 * self.typical_radius()
        self.max_radius = float(max_radius)
        self.estimates = 0  # exact k-nearest evaluations, for stats

    def typical_radius(self) -> float:
        """r_k where photon density is the average over the area the photons cover."""
        if self.count == 0:
            return 0.0
        t = self.tree
        level = int(np.clip(np.floor(np.log2(max(self.count / max(2 * self.k, 1), 1.0))), 0, t.depth))
        extent = np.sort(t.hi[level] - t.lo[level], axis=1)
        area = float(np.sum(extent[:, 1] * extent[:, 2]))
        if area <= 0:
            area = float(np.max(t.hi[0] - t.lo[0]) ** 2) or 1e-30
        return float(np.sqrt(self.k * area / (np.pi * self.count)))

    def irradiance(self, points: np.ndarray, normals: np.ndarray, k: int | None = None,
                   at_photons: bool = False):
        """E (Q, 3) W/m^2 and r_k (Q,) metres at points with unit normals, from the k nearest
        photons whose normal faces the query normal (n_j . n > 0).  at_photons: the points
        are photons themselves, left out of their own estimate (else each adds 1 / k)."""
        k = self.k if k is None else max(int(k), 2)
        skip = 1 if at_photons else 0
        points = np.asarray(points, np.float64).reshape(-1, 3)
        normals = np.asarray(normals, np.float64).reshape(-1, 3)
        q_total = len(points)
        e = np.zeros((q_total, 3))
        r = np.zeros(q_total)
        self.estimates += q_total
        if self.count == 0 or q_total == 0:
            return e, r
        for start in range(0, q_total, QUERIES_PER_CHUNK):
            sl = slice(start, min(start + QUERIES_PER_CHUNK, q_total))
            q, i, _, rank, radius2 = self.tree.nearest(points[sl], k + skip, normals[sl], self.max_radius)
            m = len(radius2)
            if skip:
                keep = rank >= skip
                q, i, rank = q[keep], i[keep], rank[keep] - skip
            full = np.bincount(q, minlength=m) >= k
            area = np.pi * np.maximum(radius2, TINY)
            if self.tracer is not None:
                area = area * disc_coverage(self.tracer, points[sl], normals[sl], np.sqrt(radius2))
            else:
                # Without the scene, the photons' second moments measure the part of the disc
                # they fill (pi / 3 x covered_area: exact for a full disc, within 7% for a
                # half or quarter one, where pi r^2 is 2x and 4x too big).
                spread, _ = covered_area(self.tree.sorted_points[i], q, m)
                part = (np.pi / 3.0) * spread
                area = np.where(full & (part < EDGE_FILL * area), np.maximum(part, TINY), area)
            # The k-th photon sits on the disc's rim: summing the k - 1 inside it makes the
            # estimate unbiased for uniform density (E[(k - 1) / (pi r_k^2)] = density).
            inside = ~full[q] | (rank < k - 1)
            q, i = q[inside], i[inside]
            sums = np.stack([np.bincount(q, self.flux[i, c], minlength=m) for c in range(3)], axis=1)
            e[sl] = sums / area[:, None]
            r[sl] = np.sqrt(radius2)
        return e, r


def _disc_probes(count: int) -> np.ndarray:
    """(count, 2) points spread uniformly over the unit disc (R2 sequence, polar map)."""
    i = np.arange(count) + 0.5
    u = np.mod(i[:, None] * np.array([0.7548776662466927, 0.5698402909980532]), 1.0)
    r = np.sqrt((i / count))
    return np.stack([r * np.cos(2 * np.pi * u[:, 1]), r * np.sin(2 * np.pi * u[:, 1])], axis=1)


def disc_coverage(tracer, points: np.ndarray, normals: np.ndarray, radius: np.ndarray,
                  probes: int = DISC_PROBES) -> np.ndarray:
    """Fraction (Q,) of each density-estimation disc (centre, unit normal, radius) that lies on
    a surface facing the same way: rays drop from ``probes`` points of the disc lifted by its
    radius and count surfaces met within one radius of the disc's plane.  Near an edge or a
    corner the photons fill only this part of the disc, so pi r^2 x coverage is the area they
    stand for (the plain pi r^2 darkens edges 2x and corners 4x).  Interior discs are exactly 1.
    """
    n = len(points)
    if n == 0:
        return np.ones(0)
    t, b = orthonormal_basis(normals)
    disc = _disc_probes(probes)
    r = radius[:, None, None]
    offset = (t[:, None, :] * disc[None, :, :1] + b[:, None, :] * disc[None, :, 1:]) * r
    origin = (points[:, None, :] + normals[:, None, :] * r + offset).reshape(-1, 3)
    down = np.repeat(-normals, probes, axis=0)
    _, prim = tracer.intersect(origin, down, np.repeat(2.0 * radius, probes).astype(np.float32))
    hit = prim >= 0
    facing = np.abs(np.einsum("ij,ij->i", tracer.face_normals[np.maximum(prim, 0)], down, optimize=True)) >= 0.5
    covered = (hit & facing).reshape(n, probes).mean(axis=1)
    return np.where(radius > 0, np.maximum(covered, 1.0 / probes), 1.0)


def covered_area(points: np.ndarray, owner: np.ndarray, nodes: int):
    """Area, m^2, that each group's points cover on a surface: 12 sqrt(lambda_1 lambda_2), the two
    largest variances of the positions (exact for points uniform on a parallelogram), and centroids."""
    count = np.maximum(np.bincount(owner, minlength=nodes), 1).astype(np.float64)
    centroid = np.stack([np.bincount(owner, points[:, c], minlength=nodes) for c in range(3)], axis=1) / count[:, None]
    d = points - centroid[owner]
    cov = np.empty((nodes, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = np.bincount(owner, d[:, a] * d[:, b], minlength=nodes) / count
    lam = np.linalg.eigvalsh(cov)
    return 12.0 * np.sqrt(np.clip(lam[:, 1], 0, None) * np.clip(lam[:, 2], 0, None)), centroid


class IlluminationCut:
    """The photon illumination cut (Wang et al. 2009) over a PhotonEstimate.

    threshold: relative disagreement allowed between a node's own estimate and the exact
    estimate at its centre (0.2 in the open re-implementation, REFERENCES.md; 0 = exact
    everywhere).
    coarse_photons: photons per node of the starting level (the cut is never coarser).
    Cut arrays: centre (C, 3), normal (C, 3), irradiance (C, 3) W/m^2, support (C,) metres,
    resolved (C,) bool.
    """

    def __init__(self, photons: PhotonEstimate, threshold: float = 0.2, coarse_photons: int | None = None):
        self.photons = photons
        self.threshold = float(threshold)
        tree = photons.tree
        self.depth = tree.depth
        coarse_photons = coarse_photons or COARSE * photons.k
        self.coarse_level = int(np.clip(np.floor(np.log2(max(tree.count / coarse_photons, 1.0))), 0, tree.depth))
        self.state = [np.zeros(1 << l, np.int8) for l in range(tree.depth + 1)]  # 0 refined, 1 cut, 2 below
        self.cut_index = [np.full(1 << l, -1, np.int64) for l in range(tree.depth + 1)]
        centres, normals, values, supports, resolved = [], [], [], [], []
        self.refinements = 0
        count = 0
        if tree.count:
            for l in range(self.coarse_level + 1, tree.depth + 1):
                self.state[l][:] = 2
            candidates = np.arange(1 << self.coarse_level)
            level = self.coarse_level
            while len(candidates):
                c, n, e, l, ok, coherent = self._evaluate(level, candidates)
                leaf = level == tree.depth
                final = ok | leaf
                whole = final & ~(ok & ~coherent)
                chosen = candidates[whole]
                self.state[level][chosen] = 1
                self.cut_index[level][chosen] = count + np.arange(len(chosen))
                count += len(chosen)
                centres.append(c[whole]); normals.append(n[whole]); values.append(e[whole])
                supports.append(l[whole]); resolved.append(ok[whole])
                mixed = candidates[ok & ~coherent]
                if len(mixed):
                    # Small nodes over a crease: one entry per way their photons face.
                    c, n, e, l, owner = self._split_by_normal(level, mixed)
                    self.state[level][mixed] = 1
                    self.cut_index[level][mixed] = count + np.searchsorted(owner, np.arange(len(mixed)))
                    count += len(c)
                    centres.append(c); normals.append(n); values.append(e)
                    supports.append(l); resolved.append(np.ones(len(c), bool))
                refine = candidates[~final]
                self.refinements += len(refine)
                if len(refine) == 0:
                    break
                children = (2 * refine[:, None] + np.array([0, 1])).ravel()
                self.state[level + 1][children] = 0
                candidates, level = children, level + 1
        self.centre = np.concatenate(centres) if centres else np.zeros((0, 3))
        self.normal = np.concatenate(normals) if normals else np.zeros((0, 3))
        self.irradiance_values = np.concatenate(values) if values else np.zeros((0, 3))
        self.support = np.concatenate(supports) if supports else np.zeros(0)
        self.resolved = np.concatenate(resolved) if resolved else np.zeros(0, bool)
        self._neighbours()

    def __len__(self):
        return len(self.centre)

    def _evaluate(self, level: int, nodes: np.ndarray):
        """Centre, normal, exact irradiance, support and agreement of candidate nodes of one level."""
        p = self.photons
        bounds = p.tree.level_bounds(level)
        index, owner = _expand(bounds[nodes], bounds[nodes + 1] - bounds[nodes])
        pts = p.tree.sorted_points[index]
        area, centroid = covered_area(pts, owner, len(nodes))
        # Representative: the photon nearest the centroid (a real surface point with a real normal).
        d = pts - centroid[owner]
        d2 = np.einsum("ij,ij->i", d, d, optimize=True)
        pick = np.lexsort((d2, owner))
        first = pick[np.searchsorted(owner[pick], np.arange(len(nodes)))]
        rep = index[first]
        centre = p.tree.sorted_points[rep]
        normal = p.normals[rep]
        facing = np.einsum("ij,ij->i", p.normals[index], normal[owner], optimize=True) > 0
        flux = np.stack([np.bincount(owner, p.flux[index, c] * facing, minlength=len(nodes)) for c in range(3)], axis=1)
        e_node = flux / np.maximum(area, TINY)[:, None]
        e_exact, r_k = p.irradiance(centre, normal, at_photons=True)
        error = np.abs(e_node - e_exact).max(axis=1)
        top = e_exact.max(axis=1)
        photons = np.bincount(owner, facing, minlength=len(nodes)).astype(np.float64)
        # A node over a crease (a photon turned more than COHERENT away from the representative)
        # would stand for the wrong surface near it.  Stop at nodes no bigger than the exact
        # estimate's own disc: below that the two differ by photon noise only.
        least = np.full(len(nodes), np.inf)
        np.minimum.at(least, owner, np.einsum("ij,ij->i", p.normals[index], normal[owner], optimize=True))
        agree = (area > 0) & (error <= self.threshold * top) & (least >= COHERENT)
        ok = (self.threshold > 0) & (agree | (photons <= p.k))
        # Support: SUPPORT x the farthest of the node's photons from its representative, so
        # neighbouring nodes overlap.  (Not r_k: small r_k means a bright estimate, and a
        # support that shrank with it would weight dim nodes up.)
        reach = pts - centre[owner]
        farthest = np.zeros(len(nodes))
        np.maximum.at(farthest, owner, np.einsum("ij,ij->i", reach, reach, optimize=True))
        support = SUPPORT * np.sqrt(farthest)
        support = np.maximum(support, 1e-12 * max(float(np.abs(centre).max()), 1.0))
        # An accepted node holds more photons than one exact estimate averages: its value is the
        # exact estimate over a disc of up to WIDE x k photons (a disc average of a linear
        # field is its centre value, so this only removes noise).
        value = e_exact.copy()
        big = np.flatnonzero(ok & (photons > 2 * p.k))
        if len(big):
            wide = np.minimum(photons[big], WIDE * p.k).astype(np.int64)
            wide = (2 ** np.floor(np.log2(wide))).astype(np.int64)  # a few distinct k, one query each
            for k in np.unique(wide):
                pick = big[wide == k]
                value[pick] = p.irradiance(centre[pick], normal[pick], int(k), at_photons=True)[0]
        return centre, normal, value, support, ok, least >= COHERENT

    def _split_by_normal(self, level: int, nodes: np.ndarray):
        """Cut entries for nodes whose photons face several ways: one per dominant axis
        direction of the photon normals, each with its own representative, exact estimate and
        support.  Returns (centre, normal, irradiance, support, owner (index into nodes))."""
        p = self.photons
        bounds = p.tree.level_bounds(level)
        index, owner = _expand(bounds[nodes], bounds[nodes + 1] - bounds[nodes])
        nrm = p.normals[index]
        axis = np.argmax(np.abs(nrm), axis=1)
        direction = 2 * axis + (nrm[np.arange(len(nrm)), axis] < 0)
        group_key = owner * 6 + direction
        keys, group = np.unique(group_key, return_inverse=True)
        groups = len(keys)
        pts = p.tree.sorted_points[index]
        count = np.bincount(group, minlength=groups).astype(np.float64)
        centroid = np.stack([np.bincount(group, pts[:, c], minlength=groups) for c in range(3)], axis=1)
        centroid /= count[:, None]
        d = pts - centroid[group]
        d2 = np.einsum("ij,ij->i", d, d, optimize=True)
        best = np.full(groups, np.inf)
        np.minimum.at(best, group, d2)
        winner = np.flatnonzero(d2 <= best[group])
        rep = np.empty(groups, np.int64)
        rep[group[winner]] = index[winner]
        centre, normal = p.tree.sorted_points[rep], p.normals[rep]
        value, r_k = p.irradiance(centre, normal, at_photons=True)
        reach = pts - centre[group]
        farthest = np.zeros(groups)
        np.maximum.at(farthest, group, np.einsum("ij,ij->i", reach, reach, optimize=True))
        # A group of a few photons reaches as far as its estimate's disc.
        support = np.maximum(SUPPORT * np.sqrt(farthest), r_k)
        support = np.maximum(support, 1e-12 * max(float(np.abs(centre).max()), 1.0))
        return centre, normal, value, support, keys // 6

    def _neighbours(self):
        """For every cut node and each of the six axis directions, the NEIGHBOURS nearest cut
        nodes facing that way (n_j . axis > 0) whose support sphere meets the node's own, as a
        padded (6, C, NEIGHBOURS) table: a lookup blends the row of its home node and of its
        normal's dominant axis.  Supports overlap so much that the full lists average 120 nodes
        (Cornell box), and a lookup's cost is its row's length; nearest by centre alone, a row
        next to a crease holds mostly nodes of the other wall, and 25% of a room's lookups
        found no node in it (window room)."""
        c = len(self.centre)
        self.max_level = max((l for l in range(self.depth + 1) if np.any(self.state[l] == 1)), default=0)
        # Per node, with one more row of zero weight that pads the tables, in float32 (the
        # centres stay float64: a lookup's offset from a centre is taken before rounding):
        # normal, 1 / support^2, 1 / (PLANE x support), unresolved (1.0 or 0.0), and the
        # irradiance where resolved (0 where not).
        def pad(a):
            return np.concatenate([a, np.zeros((1,) + a.shape[1:], a.dtype)])

        self._centre = np.ascontiguousarray(pad(self.centre).T)
        self._normal = np.ascontiguousarray(pad(self.normal).T.astype(np.float32))
        self._inv_support2 = pad(1.0 / self.support ** 2).astype(np.float32)
        self._inv_plane = pad(1.0 / (PLANE * self.support)).astype(np.float32)
        self._unresolved = pad((~self.resolved).astype(np.float32))
        self._value = np.ascontiguousarray(pad(np.where(self.resolved[:, None], self.irradiance_values, 0.0)).T)
        self.neighbour_table = np.full((6, c, NEIGHBOURS), c, np.int64)
        if c == 0:
            self.all_start = np.zeros(1, np.int64)
            self.all_index = np.zeros(0, np.int64)
            return
        tree = KdTree(self.centre, 4)
        # |c_i - c_j| <= l_i + l_j <= 2 max(l_i, l_j): the larger of the two finds the pair.
        q, i, d2 = tree.ball(self.centre, 2.0 * self.support)
        j = tree.order[i]
        # Each meeting pair once, from the query of its larger node (ties: the lower index),
        # which always finds it; then both ways round.
        sq, sj = self.support[q], self.support[j]
        own = ((sq > sj) | ((sq == sj) & (q <= j))) & (d2 <= (sq + sj) ** 2)
        q, j, d2 = q[own], j[own], d2[own]
        other = q != j
        first = np.concatenate([q, j[other]])
        second = np.concatenate([j, q[other]])
        d2 = np.concatenate([d2, d2[other]])
        order = np.lexsort((d2, first))
        first, second = first[order], second[order]
        self.all_start = np.concatenate([[0], np.cumsum(np.bincount(first, minlength=c))])
        self.all_index = second
        towards = self.normal[second]
        for a in range(6):
            facing = towards[:, a % 3] > 0 if a < 3 else towards[:, a % 3] < 0  # +x, +y, +z, -x, -y, -z
            f, s = first[facing], second[facing]
            rank = np.arange(len(f)) - np.searchsorted(f, f)
            near = rank < NEIGHBOURS
            self.neighbour_table[a, f[near], rank[near]] = s[near]

    def home(self, points: np.ndarray) -> np.ndarray:
        """The cut node whose kd-tree cell holds each point: (Q,) index into the cut arrays.
        Every root-to-leaf path crosses the cut once, so one descent by the split planes finds it."""
        tree = self.photons.tree
        node = np.zeros(len(points), np.int64)
        home = np.full(len(points), -1, np.int64)
        active = np.arange(len(points))
        for level in range(self.max_level + 1):
            st = self.state[level][node[active]]
            here = st == 1
            home[active[here]] = self.cut_index[level][node[active[here]]]
            active = active[~here]
            if len(active) == 0 or level == self.max_level:
                break
            axis = tree.split_axis[level][node[active]]
            right = points[active, axis] >= tree.split_value[level][node[active]]
            node[active] = 2 * node[active] + right
        return home

    def irradiance(self, points: np.ndarray, normals: np.ndarray):
        """E (Q, 3) W/m^2 at points with unit normals: radial-basis blend of the cut nodes
        that reach each point, the exact estimate where an unresolved node reaches it, and 0
        where no node reaches it (no photon nearby faces the point's way: the inside of a
        closed box, the floor under it, where the k nearest photons would lie beyond the walls).
        Returns (E, exact (Q,) bool)."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        normals = np.asarray(normals, np.float64).reshape(-1, 3)
        n = len(points)
        e = np.zeros((n, 3))
        exact = np.ones(n, bool)
        if self.photons.count == 0 or n == 0:
            return e, np.zeros(n, bool)
        home = self.home(points)
        axis = np.argmax(np.abs(normals), axis=1)
        axis = axis + 3 * (normals[np.arange(n), axis] < 0)
        missed = np.zeros(n, bool)
        for start in range(0, n, LOOKUPS_PER_CHUNK):
            sl = slice(start, min(start + LOOKUPS_PER_CHUNK, n))
            e[sl], exact[sl], missed[sl] = self._blend(points[sl], normals[sl],
                                                       self.neighbour_table[axis[sl], home[sl]])
        # A lookup none of them weighs tries its home node's full list: a home cell is cut by
        # split planes, which can run along a floor (photons at z = 0 on both sides of a
        # split at z = 0), and then its nodes can lie far from the lookup.
        retry = np.flatnonzero(missed)
        if len(retry):
            home = home[retry]
            length = np.diff(self.all_start)[home]
            # Tables of lists of about one length (within 2x), LOOKUPS_PER_CHUNK x NEIGHBOURS entries each.
            octave = np.ceil(np.log2(np.maximum(length, 1))).astype(np.int64)
            for o in np.unique(octave):
                group = np.flatnonzero(octave == o)
                width = int(length[group].max())
                step = max(1, LOOKUPS_PER_CHUNK * NEIGHBOURS // width)
                for s in range(0, len(group), step):
                    part = group[s:s + step]
                    rows = home[part]
                    table = np.full((len(part), width), len(self.centre), np.int64)
                    slot, row = _expand(self.all_start[rows], length[part])
                    table[row, slot - self.all_start[rows][row]] = self.all_index[slot]
                    sl = retry[part]
                    e[sl], exact[sl], missed[sl] = self._blend(points[sl], normals[sl], table)
        if np.any(exact):
            e[exact] = self.photons.irradiance(points[exact], normals[exact])[0]
        return e, exact

    def _blend(self, x: np.ndarray, nrm: np.ndarray, table: np.ndarray):
        """Radial-basis blend at lookups x (n, 3), normals nrm (n, 3) of the cut nodes in
        ``table`` (n, W) (padded with the zero-weight row): (E (n, 3), exact (n,), missed (n,)).
        Component by component on (n, W) arrays: one gather per quantity, no (n, W, 3)."""
        c, nn = self._centre, self._normal
        dx = (x[:, 0:1] - c[0][table]).astype(np.float32)
        dy = (x[:, 1:2] - c[1][table]).astype(np.float32)
        dz = (x[:, 2:3] - c[2][table]).astype(np.float32)
        nx, ny, nz = nn[0][table], nn[1][table], nn[2][table]
        q = nrm.astype(np.float32)
        # A node stands for its own surface: a lookup off the node's plane (another wall
        # facing the same way, the inside of a box beside it) gets none of its light.
        plane = np.abs(dx * nx + dy * ny + dz * nz) * self._inv_plane[table]
        w = np.maximum(np.float32(0), 1 - (dx * dx + dy * dy + dz * dz) * self._inv_support2[table])
        w *= np.maximum(np.float32(0), nx * q[:, 0:1] + ny * q[:, 1:2] + nz * q[:, 2:3])
        w *= np.maximum(np.float32(0), 1 - plane)
        unresolved = self._unresolved[table] * w
        exact = np.any(unresolved > 0, axis=1)
        missed = ~np.any(w > 0, axis=1)
        w = (w - unresolved).astype(np.float64)  # unresolved nodes: weight 0
        value = np.stack([np.einsum("ij,ij->i", w, self._value[k][table], optimize=True) for k in range(3)], axis=1)
        return value / np.maximum(w.sum(axis=1), TINY)[:, None], exact, missed
