"""Texels of a lightmap page: which triangle covers each, and where it sits in
the world.

Coverage is conservative (a texel touched by a triangle anywhere gets a
sample, clamped onto the triangle) so chart borders have values for bilinear
filtering; a texel whose centre is inside a triangle always takes that one.
Sample points that sit inside or behind geometry are moved out, after
Castano's lightmap notes for The Witness (2010): a point that sees back faces
within its texel's footprint is pushed in front of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .numerics import TINY

CANDIDATES_PER_CHUNK = 1 << 20
# Side of the square, in texels, that a texel's light samples spread over.  Cycles' bake
# jitters by its pixel differentials, which Blender sets to half a texel (bake.cc,
# bake_differentials: A = 0.5 / A), so its texels average the central half-texel square.
FOOTPRINT_WIDTH = 0.5


def _candidates(uv_px: np.ndarray, width: int, height: int, grow: float | None):
    """Yield (triangle, x, y) candidate arrays, chunked to bound memory.

    uv_px: (T, 3, 2) corner positions in texel units.  grow: texels beyond the corners'
    bounding box of texel centres; None: exactly the texels whose square meets the box
    (x + 1 > min and x < max), what conservative coverage keeps.
    """
    if grow is None:
        lo = np.floor(uv_px.min(axis=1)).astype(np.int64)
        hi = np.ceil(uv_px.max(axis=1)).astype(np.int64) - 1
    else:
        lo = np.floor(uv_px.min(axis=1) - 0.5 - grow).astype(np.int64)
        hi = np.floor(uv_px.max(axis=1) - 0.5 + grow).astype(np.int64) + 1
    lo = np.maximum(lo, 0)
    hi[:, 0] = np.minimum(hi[:, 0], width - 1)
    hi[:, 1] = np.minimum(hi[:, 1], height - 1)
    span = np.maximum(hi - lo + 1, 0)
    counts = span[:, 0] * span[:, 1]
    order = np.arange(len(uv_px))
    csum = np.cumsum(counts)
    start = 0
    while start < len(uv_px):
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + CANDIDATES_PER_CHUNK, side="right"))
        stop = max(stop, start + 1)
        tri = np.repeat(order[start:stop], counts[start:stop])
        if len(tri):
            first = np.repeat(np.cumsum(counts[start:stop]) - counts[start:stop], counts[start:stop])
            local = np.arange(len(tri)) - first
            sw = span[tri, 0]
            x = lo[tri, 0] + local % sw
            y = lo[tri, 1] + local // sw
            yield tri, x, y
        start = stop


def _barycentric(uv_px, tri, x, y):
    """Edge functions of texel centres: (N, 3) barycentrics and (N,) doubled signed area."""
    a, b, c = uv_px[tri, 0].astype(np.float64), uv_px[tri, 1].astype(np.float64), uv_px[tri, 2].astype(np.float64)
    px = x + 0.5
    py = y + 0.5
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    w0 = (b[:, 0] - px) * (c[:, 1] - py) - (b[:, 1] - py) * (c[:, 0] - px)
    w1 = (c[:, 0] - px) * (a[:, 1] - py) - (c[:, 1] - py) * (a[:, 0] - px)
    w2 = (a[:, 0] - px) * (b[:, 1] - py) - (a[:, 1] - py) * (b[:, 0] - px)
    w = np.stack([w0, w1, w2], axis=1)
    return w, area


def rasterize_centres(uv_px: np.ndarray, width: int, height: int):
    """Triangles whose interior holds each texel centre (strictly, overlaps kept).

    Returns (triangle (N,), texel (N,) flat index y*width + x).
    """
    tris, texels = [], []
    for tri, x, y in _candidates(uv_px, width, height, 0.0):
        w, area = _barycentric(uv_px, tri, x, y)
        ok = np.abs(area) > 1e-12
        bary = w / np.where(ok, area, 1.0)[:, None]
        inside = ok & np.all(bary > 1e-4, axis=1)
        tris.append(tri[inside])
        texels.append((y * width + x)[inside])
    if not tris:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(tris), np.concatenate(texels)


def shared_texel_fraction(uv_px: np.ndarray, width: int, height: int) -> float:
    """The fraction of the texel centres inside ``uv_px``'s (T, 3, 2) triangles that lie inside
    more than one: 0 for a lightmap unwrap, about 1/2 for a mesh whose copies (an Array or Mirror
    modifier's) repeat its UVs."""
    _, texel = rasterize_centres(uv_px, width, height)
    if len(texel) == 0:
        return 0.0
    return 1.0 - len(np.unique(texel)) / len(texel)


@dataclass
class Coverage:
    """Covered texels of one page.

    texel: (N,) int64 flat index y*width + x.  triangle: (N,) index into the
    page's triangle list.  bary: (N, 3) float32 barycentrics of the sample point.
    inside: (N,) bool, the texel centre lies in the triangle.
    """

    width: int
    height: int
    texel: np.ndarray
    triangle: np.ndarray
    bary: np.ndarray
    inside: np.ndarray


def rasterize(uv_px: np.ndarray, width: int, height: int) -> Coverage:
    """Conservative coverage of (T, 3, 2) texel-space triangles on a width x height page."""
    texels, tris, barys, scores = [], [], [], []
    corners = uv_px.astype(np.float64)
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    # An edge function's value grows by |ex| + |ey| per texel: half of that
    # reaches the texel's corner, so the texel square touches the triangle.
    reach = 0.5 * np.stack([np.abs(c - b).sum(axis=1), np.abs(a - c).sum(axis=1), np.abs(b - a).sum(axis=1)],
                           axis=1)
    box_lo, box_hi = uv_px.min(axis=1), uv_px.max(axis=1)
    for tri, x, y in _candidates(uv_px, width, height, None):
        w, area = _barycentric(uv_px, tri, x, y)
        ok = np.abs(area) > 1e-12
        sign = np.sign(area)[:, None]
        ws = w * sign  # positive inside for either winding
        grow = reach[tri]
        lo = box_lo[tri]
        hi = box_hi[tri]
        # Edge tests alone over-reach at sharp corners; the bounding box clips them.
        in_box = (x + 1 > lo[:, 0]) & (x < hi[:, 0]) & (y + 1 > lo[:, 1]) & (y < hi[:, 1])
        touch = np.flatnonzero(ok & in_box & np.all(ws >= -grow, axis=1))
        bary = ws[touch] / np.abs(area[touch])[:, None]
        score = bary.min(axis=1)
        clamped = np.clip(bary, 0.0, None)
        clamped /= np.maximum(clamped.sum(axis=1, keepdims=True), 1e-30)
        texels.append(y[touch] * width + x[touch])
        tris.append(tri[touch])
        barys.append(clamped)
        scores.append(score)
    if not texels:
        empty = np.zeros(0, np.int64)
        return Coverage(width, height, empty, empty, np.zeros((0, 3), np.float32), np.zeros(0, bool))
    texel = np.concatenate(texels)
    tri = np.concatenate(tris)
    bary = np.concatenate(barys)
    score = np.concatenate(scores)
    # Each texel keeps its best-scoring candidate (the first of equals), in texel order: one
    # stable integer sort and a max per run (a lexsort by texel and score took 3x as long).
    order = np.argsort(texel, kind="stable")
    texel_sorted, score_sorted = texel[order], score[order]
    start = np.ones(len(order), bool)
    start[1:] = texel_sorted[1:] != texel_sorted[:-1]
    run = np.cumsum(start) - 1
    best = np.maximum.reduceat(score_sorted, np.flatnonzero(start))
    winner = np.flatnonzero(score_sorted == best[run])
    first = np.ones(len(winner), bool)
    first[1:] = run[winner[1:]] != run[winner[:-1]]
    keep = order[winner[first]]
    return Coverage(width, height, texel[keep], tri[keep], bary[keep].astype(np.float32), score[keep] >= 0)


def _barycentric_gradients(u: np.ndarray):
    """(d bary / dx, d bary / dy), (N, 3) each, of triangles u (N, 3, 2) float64 on the page
    (barycentrics are affine there); zero for a degenerate triangle."""
    a, b, c = u[:, 0], u[:, 1], u[:, 2]
    double_area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    inv = 1.0 / np.where(np.abs(double_area) > 1e-12, double_area, np.inf)
    grad_x = np.stack([b[:, 1] - c[:, 1], c[:, 1] - a[:, 1], a[:, 1] - b[:, 1]], axis=1) * inv[:, None]
    grad_y = np.stack([c[:, 0] - b[:, 0], a[:, 0] - c[:, 0], b[:, 0] - a[:, 0]], axis=1) * inv[:, None]
    return grad_x, grad_y


COVERED_GRID = 4  # points per side of a texel square that locate the part its triangle covers


def covered_centroids(uv_px: np.ndarray, cover: Coverage) -> np.ndarray:
    """(N, 3) float64 barycentrics of the centroid of the part of each texel's square that its
    triangle covers (a COVERED_GRID^2 grid over the square), for texels whose sample point
    lies on their triangle's edge (the centre outside it, or on it: xatlas puts chart borders
    through texel centres); the others, and texels no grid point of which is inside, keep
    their sample point's."""
    bary = cover.bary.astype(np.float64)
    border = np.flatnonzero(bary.min(axis=1) < 1e-4)
    if len(border) == 0:
        return bary
    u = uv_px.astype(np.float64)[cover.triangle[border]]
    a = u[:, 0]
    grad_x, grad_y = _barycentric_gradients(u)
    texel = cover.texel[border]
    x0 = (texel % cover.width).astype(np.float64)
    y0 = (texel // cover.width).astype(np.float64)
    base = np.array([1.0, 0.0, 0.0]) + grad_x * (x0 - a[:, 0])[:, None] + grad_y * (y0 - a[:, 1])[:, None]
    g = (np.arange(COVERED_GRID) + 0.5) / COVERED_GRID
    total = np.zeros((len(border), 3))
    count = np.zeros(len(border))
    for gy in g:
        for gx in g:
            p = base + gx * grad_x + gy * grad_y
            inside = np.all(p >= 0, axis=1)
            total[inside] += p[inside]
            count += inside
    found = count > 0
    bary[border[found]] = total[found] / count[found, None]
    return bary


@dataclass
class PlacedTexels:
    """Where a page's covered texels sit on their triangles, before leaks are fixed.

    cover: the page's Coverage.  points: (N, 3) float64 world, metres, the barycentric point of
    each texel's sample.  inner: (N, 3) float64, the centroid of the texel's covered part (inside
    its triangle).  normals: (N, 3) float64 unit shading normals (interpolated corner normals;
    the face normal where they cancel).  geo: (N, 3) float64 unit face normals turned to the
    shading normal's side.
    """

    cover: Coverage
    points: np.ndarray
    inner: np.ndarray
    normals: np.ndarray
    geo: np.ndarray


def place_texels(uv_px: np.ndarray, world: np.ndarray, corner_normals: np.ndarray, width: int,
                 height: int) -> PlacedTexels:
    """Rasterise a page's triangles and interpolate each covered texel's point and normals.

    uv_px: (T, 3, 2) corners in texel units.  world: (T, 3, 3) float64 corners, metres.
    corner_normals: (T, 3, 3) float64 split normals per corner.
    """
    cover = rasterize(uv_px, width, height)
    b = cover.bary.astype(np.float64)
    tri = cover.triangle
    points = np.einsum("nk,nkc->nc", b, world[tri], optimize=True)
    inner = np.einsum("nk,nkc->nc", covered_centroids(uv_px, cover), world[tri], optimize=True)
    normals = np.einsum("nk,nkc->nc", b, corner_normals[tri], optimize=True)
    face = np.cross(world[tri, 1] - world[tri, 0], world[tri, 2] - world[tri, 0])
    face /= np.maximum(np.linalg.norm(face, axis=1, keepdims=True), TINY)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 1e-12, normals / np.maximum(length, TINY), face)
    geo = face * np.where(np.einsum("ij,ij->i", face, normals, optimize=True) < 0, -1.0, 1.0)[:, None]
    return PlacedTexels(cover, points, inner, normals, geo)


def reach_from_inside(tracer, points, inner, normals):
    """Sample points that their texel's covered part cannot see without crossing a surface
    (a floor's rim that runs on under a thin wall to its far side) move back to that part's
    centroid: a border texel holds the light of the surface it shows.  points, inner,
    normals: (N, 3).  Returns (points (N, 3), moved (N,) bool)."""
    lift = normals * tracer.offset(inner)[:, None]
    start = inner + lift
    span = points + lift - start
    length = np.linalg.norm(span, axis=1)
    far = np.flatnonzero(length > 1e-9)
    moved = np.zeros(len(points), bool)
    if len(far):
        # A little past the point: a wall whose face runs through the rim itself (a corner
        # where the rim meets it) blocks it too.
        reach = 1.01 * length[far] + 4 * tracer.offset(points[far])
        blocked = tracer.occluded(start[far], span[far] / length[far, None], reach)
        moved[far[blocked]] = True
    return np.where(moved[:, None], inner, points), moved


@dataclass
class Footprint:
    """Where each texel's light samples may go: a square of FOOTPRINT_WIDTH texels around
    its centre on the page, inside its own triangle.  Cycles' bake does the same (it
    jitters each sample over that square and retries where the jitter leaves the
    triangle), so a texel holds the mean over the part of the square its triangle covers.

    step: (N, 2, 3) float32 world displacement across the square along page x and y, metres.
    shift: (N, 3) float32 from the texel's sample point to its square's centre on the
    triangle's plane, metres.  bary: (N, 3) float32 barycentrics of that centre (negative
    outside the triangle); bary_step: (N, 2, 3) float32 their change across the square.
    A texel with zero steps and bary 1/3 keeps all its samples at its sample point.
    """

    step: np.ndarray
    shift: np.ndarray
    bary: np.ndarray
    bary_step: np.ndarray

    def __len__(self):
        return len(self.shift)

    def take(self, index) -> "Footprint":
        return Footprint(self.step[index], self.shift[index], self.bary[index], self.bary_step[index])

    def pinned(self, keep: np.ndarray) -> "Footprint":
        """A copy where texels with keep False sample their sample point only."""
        out = Footprint(self.step.copy(), self.shift.copy(), self.bary.copy(), self.bary_step.copy())
        out.step[~keep] = 0
        out.shift[~keep] = 0
        out.bary[~keep] = 1.0 / 3.0
        out.bary_step[~keep] = 0
        return out

    @staticmethod
    def concatenate(parts: list) -> "Footprint":
        return Footprint(*(np.concatenate([getattr(p, f) for p in parts])
                           for f in ("step", "shift", "bary", "bary_step")))

    def sample(self, sl, points: np.ndarray, u: np.ndarray):
        """Sample positions (S, m, 3) float32 of texels ``sl``, all of equal weight.

        points: (m, 3) their sample points.  u: (S, m, 2) in [0, 1), stratified over the
        square.  A sample outside the triangle takes the position of one inside it, spread
        evenly over them (Cycles' bake draws a new jitter there), so every ray still counts:
        where a triangle covers a quarter of a texel's square (a subdivided face) the rays
        are not cut to a quarter.  The positions stay the inside ones, each used once or
        twice alike, so the mean over S is the mean over the covered part.  A texel with
        no sample inside keeps all S at its sample point.
        """
        o = (u - np.float32(0.5)).astype(np.float32)
        step, bary_step, bary0 = self.step[sl], self.bary_step[sl], self.bary[sl]
        shift = self.shift[sl]
        # Barycentrics are affine over the square: it lies inside the triangle when its four
        # corners do, and then every sample counts alike (most texels); only the others are tested.
        reach = 0.5 * (np.abs(bary_step[:, 0]) + np.abs(bary_step[:, 1]))
        partial = np.nonzero(np.any(bary0 - reach < 0, axis=1))[0]
        if len(partial):
            op = o[:, partial]
            bary = (bary0[partial][None] + op[..., :1] * bary_step[None, partial, 0]
                    + op[..., 1:] * bary_step[None, partial, 1])
            inside = np.all(bary >= 0, axis=-1)
            count = inside.sum(axis=0)
            none = count == 0
            # Sample indices, the inside ones first (in their own order), per texel.
            order = np.argsort(~inside, axis=0, kind="stable")
            rank = np.arange(len(u))[:, None]
            failed = rank >= count[None]
            outside = np.maximum(len(u) - count, 1)[None]
            source = np.where(failed, ((rank - count[None]) * count[None]) // outside, rank)
            picked = np.take_along_axis(order, np.minimum(source, len(u) - 1), axis=0)
            filled = np.take_along_axis(op, picked[..., None], axis=0)
            back = np.empty_like(op)
            np.put_along_axis(back, order[..., None], filled, axis=0)
            op = back
            op[:, none] = 0
            o[:, partial] = op
            shift = shift.copy()
            shift[partial[none]] = 0
        positions = (points.astype(np.float32)[None] + shift[None]
                     + o[..., :1] * step[None, :, 0] + o[..., 1:] * step[None, :, 1])
        return positions


def texel_footprint(uv_px: np.ndarray, positions_world: np.ndarray, cover: Coverage) -> Footprint:
    """Footprints of covered texels.  uv_px: (T, 3, 2) page corners in texel units;
    positions_world: (T, 3, 3) world corners, metres; cover: ``rasterize`` of them."""
    u = uv_px.astype(np.float64)[cover.triangle]
    w = positions_world.astype(np.float64)[cover.triangle]
    a = u[:, 0]
    grad_x, grad_y = _barycentric_gradients(u)
    centre = np.stack([cover.texel % cover.width + 0.5, cover.texel // cover.width + 0.5], axis=1)
    bary = (np.array([1.0, 0.0, 0.0]) + grad_x * (centre[:, :1] - a[:, :1]) + grad_y * (centre[:, 1:] - a[:, 1:]))
    step = np.stack([np.einsum("nk,nkc->nc", grad_x, w, optimize=True),
                     np.einsum("nk,nkc->nc", grad_y, w, optimize=True)], axis=1)
    shift = np.einsum("nk,nkc->nc", bary - cover.bary.astype(np.float64), w, optimize=True)
    width = FOOTPRINT_WIDTH
    return Footprint((width * step).astype(np.float32), shift.astype(np.float32), bary.astype(np.float32),
                     (width * np.stack([grad_x, grad_y], axis=1)).astype(np.float32))


def texel_world_size(uv_px: np.ndarray, positions_world: np.ndarray) -> np.ndarray:
    """World length of one texel edge per triangle, metres: (T,) from the area ratio."""
    a, b, c = positions_world[:, 0], positions_world[:, 1], positions_world[:, 2]
    world_area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    u = uv_px.astype(np.float64)
    uv_area = 0.5 * np.abs((u[:, 1, 0] - u[:, 0, 0]) * (u[:, 2, 1] - u[:, 0, 1])
                           - (u[:, 1, 1] - u[:, 0, 1]) * (u[:, 2, 0] - u[:, 0, 0]))
    return np.sqrt(world_area / np.maximum(uv_area, 1e-12))


def fix_leaks(tracer, points, normals, face_normals, footprint, rng, directions: int = 8):
    """Move sample points out of geometry; mark those that cannot be saved.

    points, normals: (N, 3) world.  face_normals: (N, 3) geometric normal of
    each texel's own triangle.  footprint: (N,) texel size, metres.
    Tangent rays of a texel's length look for back faces: a point under a wall
    (its texel straddles the wall's foot) moves to just in front of the back
    face's owner.  A point whose every tangent ray hits a back face, or that lies under a
    cap (``capped``), is buried and invalid.  Returns (points (N, 3), valid (N,) bool,
    moved (N,) bool, clear (N,) bool): clear where no surface crosses the texel's footprint
    and no cap reaches over it, so samples may spread over it.
    """
    n = len(points)
    if n == 0:
        return points, np.zeros(0, bool), np.zeros(0, bool), np.zeros(0, bool)
    tangent, bitangent = orthonormal_basis(normals)
    angles = (np.arange(directions) + rng.random()) * (2 * np.pi / directions)
    best_t = np.full(n, np.inf)
    best_point = points.copy()
    back_hits = np.zeros(n, np.int32)
    crossed = np.zeros(n, bool)
    lift = tracer.offset(points)
    origin = points + normals * lift[:, None]
    for angle in angles:
        # Mostly tangential, slightly up, so floor-wall joins are caught from either side.
        d = (np.cos(angle) * tangent + np.sin(angle) * bitangent) + 0.1 * normals
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        t, prim = tracer.intersect(origin, d, footprint * 0.75)
        hit = prim >= 0
        ng = tracer.face_normals[np.maximum(prim, 0)]
        # A back face across the texel (a wall standing on it) buries it; a sheet
        # nearly parallel to it (a lamp under a ceiling) only hovers over it.
        crossing = np.abs(np.einsum("ij,ij->i", ng, normals, optimize=True)) < 0.9
        back = hit & crossing & (np.einsum("ij,ij->i", ng, d, optimize=True) > 0)
        back_hits += back
        crossed |= hit & crossing
        closer = back & (t < best_t)
        if np.any(closer):
            hit_point = origin[closer] + d[closer] * t[closer, None]
            # Step out through the wall along the back face's outward normal.
            step = 2 * tracer.offset(hit_point)[:, None] + 1e-3 * footprint[closer, None]
            best_point[closer] = hit_point + ng[closer] * step
            best_t[closer] = t[closer]
    moved = np.isfinite(best_t)
    buried = (back_hits == directions) | capped(tracer, best_point, face_normals, footprint)
    # A footprint that reaches under a cap keeps its samples at its point (outside the cap).
    reach = 0.5 * FOOTPRINT_WIDTH * footprint[:, None]
    for a, b in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        corner = best_point + reach * (a * tangent + b * bitangent)
        crossed |= capped(tracer, corner, face_normals, footprint)
    return best_point, ~buried, moved, ~crossed


CAP_GAP = 0.1  # texels: a surface this close over a point, facing away from it, hides it


def capped(tracer, points, normals, footprint) -> np.ndarray:
    """(N,) bool: points under the back of a surface less than CAP_GAP texels above them (the
    ceiling behind a flush lamp, a floor under a rug).  No camera sees them, so their texels
    take their visible neighbours' light (dilation) and the bright light that leaks into
    such a gap does not bleed out through bilinear filtering."""
    lift = tracer.offset(points)
    origin = points + normals * lift[:, None]
    t, prim = tracer.intersect(origin, normals, CAP_GAP * footprint)
    hit = prim >= 0
    ng = tracer.face_normals[np.maximum(prim, 0)]
    return hit & (np.einsum("ij,ij->i", ng, normals, optimize=True) > 0)


def orthonormal_basis(normals: np.ndarray):
    """Two unit tangents per unit normal, (N, 3) each (Duff et al. 2017)."""
    n = normals
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    s = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t, s
