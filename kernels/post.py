"""After the light: fill gutters and stitch seams so bilinear lookups are clean."""

from __future__ import annotations

import numpy as np


def dilate(image: np.ndarray, mask: np.ndarray, passes: int):
    """Grow covered texels into empty ones, one ring per pass.

    image: (H, W, C) float32; mask: (H, W) bool covered.  An empty texel takes
    the mean of its covered 8-neighbours.  Returns (image, mask), new arrays.
    """
    image = image.copy()
    mask = mask.copy()
    h, w = mask.shape
    for _ in range(passes):
        if mask.all():
            break
        padded = np.pad(image * mask[..., None], ((1, 1), (1, 1), (0, 0)))
        padded_mask = np.pad(mask.astype(np.float32), 1)
        total = np.zeros_like(image)
        count = np.zeros((h, w), np.float32)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dx == 0 and dy == 0:
                    continue
                total += padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
                count += padded_mask[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
        grow = ~mask & (count > 0)
        if not grow.any():
            break
        image[grow] = total[grow] / count[grow][:, None]
        mask = mask | grow
    return image, mask


def _bilinear_footprint(uv_px: np.ndarray, width: int, height: int):
    """Four texel indices and bilinear weights per point: (N, 4) int64, (N, 4) float64."""
    x = uv_px[:, 0] - 0.5
    y = uv_px[:, 1] - 0.5
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx = x - x0
    fy = y - y0
    xs = np.stack([x0, x0 + 1, x0, x0 + 1], axis=1).clip(0, width - 1)
    ys = np.stack([y0, y0, y0 + 1, y0 + 1], axis=1).clip(0, height - 1)
    weights = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=1)
    return ys * width + xs, weights


def stitch_seams(image: np.ndarray, seam_a: np.ndarray, seam_b: np.ndarray, iterations: int = 16,
                 nonnegative: bool = True):
    """Make bilinear lookups agree on both sides of UV seams (least squares, Jacobi steps).

    image: (H, W, C) float32.  seam_a, seam_b: (S, 2) matching texel-space
    points on the two sides of the seams (the same world point).  Each step
    moves the two footprints half-way towards each other, weighted so a
    texel's change is spread by its bilinear weight.  Light stays >= 0
    (``nonnegative``); signed data such as SH transfer does not.  Returns a new image.
    """
    if len(seam_a) == 0:
        return image
    h, w, c = image.shape
    flat = image.reshape(-1, c).astype(np.float64)
    ia, wa = _bilinear_footprint(seam_a, w, h)
    ib, wb = _bilinear_footprint(seam_b, w, h)
    norm_a = (wa * wa).sum(axis=1, keepdims=True)
    norm_b = (wb * wb).sum(axis=1, keepdims=True)
    index = np.concatenate([ia.ravel(), ib.ravel()])
    hits = np.bincount(index, np.concatenate([(wa > 0).ravel(), (wb > 0).ravel()]), minlength=len(flat))
    spread = 1.0 / np.maximum(hits, 1)[:, None]
    for _ in range(iterations):
        va = np.einsum("nk,nkc->nc", wa, flat[ia])
        vb = np.einsum("nk,nkc->nc", wb, flat[ib])
        diff = va - vb
        step = np.concatenate([(-0.5 * wa[..., None] * (diff / norm_a)[:, None, :]).reshape(-1, c),
                               (0.5 * wb[..., None] * (diff / norm_b)[:, None, :]).reshape(-1, c)])
        delta = np.stack([np.bincount(index, step[:, k], minlength=len(flat)) for k in range(c)], axis=1)
        flat += delta * spread
    if nonnegative:
        flat = np.maximum(flat, 0)
    return flat.reshape(h, w, c).astype(np.float32)


SMOOTH_SEAM_COSINE = 0.999  # shading normals within ~2.6 deg on both sides: one smooth surface


def seam_points(triangles: np.ndarray, uv_px: np.ndarray, corner_normals: np.ndarray | None = None,
                samples_per_texel: float = 2.0):
    """Matching texel-space points along the smooth UV seams of one mesh.

    triangles: (T, 3) vertex indices; uv_px: (T, 3, 2) corner UVs in page texels;
    corner_normals: (T, 3, 3) shading normals per corner, or None (every seam is smooth).
    A seam is an edge two triangles share in 3D whose corner UVs differ.  It is welded
    only where both triangles' shading normals agree at its two ends (SMOOTH_SEAM_COSINE):
    across a hard edge (a box's rim, a thin wall's edge face) each face keeps its own
    light, as Cycles' bake does.  Returns (a (S, 2), b (S, 2)).
    """
    t = len(triangles)
    if t == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    corner = np.array([[0, 1], [1, 2], [2, 0]])
    v0 = triangles[:, corner[:, 0]].ravel()
    v1 = triangles[:, corner[:, 1]].ravel()
    uv0 = uv_px[:, corner[:, 0]].reshape(-1, 2)
    uv1 = uv_px[:, corner[:, 1]].reshape(-1, 2)
    lo = np.minimum(v0, v1)
    hi = np.maximum(v0, v1)
    swap = v0 > v1
    uv_lo = np.where(swap[:, None], uv1, uv0)
    uv_hi = np.where(swap[:, None], uv0, uv1)
    order = np.argsort(lo * (int(hi.max()) + 1) + hi, kind="stable")  # lexsort((hi, lo)), 3x faster
    lo, hi, uv_lo, uv_hi = lo[order], hi[order], uv_lo[order], uv_hi[order]
    pair = (lo[1:] == lo[:-1]) & (hi[1:] == hi[:-1]) & (lo[1:] != hi[1:])
    i = np.nonzero(pair)[0]
    j = i + 1
    differs = (np.abs(uv_lo[i] - uv_lo[j]).max(axis=1) > 1e-3) | (np.abs(uv_hi[i] - uv_hi[j]).max(axis=1) > 1e-3)
    if corner_normals is not None:
        n0 = corner_normals[:, corner[:, 0]].reshape(-1, 3)
        n1 = corner_normals[:, corner[:, 1]].reshape(-1, 3)
        n_lo = np.where(swap[:, None], n1, n0)[order]
        n_hi = np.where(swap[:, None], n0, n1)[order]
        smooth = ((np.einsum("ij,ij->i", n_lo[i], n_lo[j]) > SMOOTH_SEAM_COSINE)
                  & (np.einsum("ij,ij->i", n_hi[i], n_hi[j]) > SMOOTH_SEAM_COSINE))
        differs &= smooth
    i, j = i[differs], j[differs]
    if len(i) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    length = np.maximum(np.linalg.norm(uv_hi[i] - uv_lo[i], axis=1), np.linalg.norm(uv_hi[j] - uv_lo[j], axis=1))
    count = np.maximum(2, np.ceil(length * samples_per_texel).astype(np.int64))
    edge = np.repeat(np.arange(len(i)), count)
    first = np.repeat(np.cumsum(count) - count, count)
    s = ((np.arange(len(edge)) - first) + 0.5) / np.repeat(count, count)
    a = uv_lo[i][edge] + (uv_hi[i][edge] - uv_lo[i][edge]) * s[:, None]
    b = uv_lo[j][edge] + (uv_hi[j][edge] - uv_lo[j][edge]) * s[:, None]
    return a, b
