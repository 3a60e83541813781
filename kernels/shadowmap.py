"""Sun shadow maps as fast previews: PCF, VSM, ESM, log-space ESM, EVSM, cascades.

A shadow map stores, per texel of an orthographic window looking down the sun,
the linear depth in [0, 1] of the first surface hit (1 = nothing hit). A
receiver at (u, v, t) in that window is lit by how much of the map around
(u, v) lies at or behind t. The filters here estimate that fraction:

- PCF: compare t with depths at rotated Poisson-disk taps and average the tests
  (Reeves, Salesin, Cook 1987).
- VSM: keep (z, z^2), prefilter them like an image, bound the lit fraction with
  Chebyshev's one-sided inequality (Donnelly & Lauritzen 2006).
- ESM: keep exp(c z), prefilter, s = E[exp(c z)] exp(-c t) (Annen et al. 2008);
  the log-space variant prefilters the depths in log space so exp never
  overflows (Chen & Tatarchuk 2009, "Lighting Research at Bungie").
- EVSM: Chebyshev on exponentially warped depths exp(c+ x) and -exp(-c- x),
  x = 2z - 1, which removes most of VSM's light bleeding (Lauritzen & McCool
  2008, "Layered variance shadow maps").
- Cascades: the practical split scheme of Zhang et al. 2006 (parallel-split
  shadow maps), windows snapped to whole texels, z-range clamping (pancaking).

Conventions. Map arrays are (H, W) or (H, W, C) with row index along v and
column index along u; texel (row i, column j) has its centre at
u = (j + 0.5) / W, v = (i + 0.5) / H. Lookups clamp to the edge. Depths are
linear in [0, 1] (0 at the near plane, 1 at the far plane). Maps are stored in
float32 (or float16 with precision='fp16'); filtering accumulates and the
shadow tests evaluate in float64, where E[z^2] - E[z]^2 cancels. Nothing here
imports bpy.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np

MISS_DISTANCE = 1e30
METHODS = ("pcf", "vsm", "esm", "esm-log", "evsm2", "evsm4")
LOOKUP_CHUNK = 1 << 18  # receivers per bilinear lookup batch
PRECISIONS = {"fp32": np.float32, "fp16": np.float16}

# Largest exponent whose stored moments stay finite. ESM stores exp(c z) with
# z <= 1: c < ln(FLT_MAX) = 88.72, ln(65504) = 11.09. EVSM stores exp(c x)^2
# with x <= 1: c <= 42 (ln(FLT_MAX)/2 = 44.4, with headroom), 11.09/2 = 5.54.
EXPONENT_LIMITS = {
    ("esm", "fp32"): 88.7,
    ("esm", "fp16"): 11.09,
    ("evsm", "fp32"): 42.0,
    ("evsm", "fp16"): 5.54,
}
DEFAULT_EXPONENTS = {"esm": 80.0, "esm-log": 80.0, "evsm_pos": 40.0, "evsm_neg": 5.0}

# Minimum variance, by method family and storage precision. VSM: depth^2 units;
# fp16 rounds E[z^2] to ~5e-4, so it needs a floor well above that. EVSM: units
# of the warp input x = 2z - 1, scaled by the warp's derivative at the receiver.
DEFAULT_MIN_VARIANCE = {
    ("vsm", "fp32"): 1e-5,
    ("vsm", "fp16"): 1e-3,
    ("evsm", "fp32"): 1e-8,
    ("evsm", "fp16"): 1e-4,
}


# ---------------------------------------------------------------------------
# Light space
# ---------------------------------------------------------------------------


def _as_points(points) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise ValueError("a light space needs at least one point to fit")
    if not np.isfinite(pts).all():
        raise ValueError("points must be finite")
    return pts


def sun_basis(sun_dir) -> np.ndarray:
    """World -> light rotation, (3, 3) float64, rows (right, up, forward).

    sun_dir: (3,), points from surfaces toward the sun (need not be unit).
    forward = -sun_dir, so light z grows away from the sun. The up vector is
    world +Z projected off forward, or world +Y when the sun is near the zenith
    or nadir; (right, up, forward) is right-handed.
    """
    sun = np.asarray(sun_dir, dtype=np.float64).reshape(3)
    length = float(np.linalg.norm(sun))
    if not np.isfinite(length) or length < 1e-12:
        raise ValueError(f"sun_dir must be a finite non-zero vector, got {sun_dir!r}")
    forward = -sun / length
    helper = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    up = helper - np.dot(helper, forward) * forward
    up /= np.linalg.norm(up)
    right = np.cross(up, forward)
    return np.stack([right, up, forward])


def _snapped_window(lo, hi, resolution: int, margin_texels: float = 0.0):
    """Square ortho window over light-space bounds, snapped to whole texels.

    lo, hi: (2,) light-space x, y bounds, metres. Returns (origin (2,), texel
    size in metres). The texel size depends only on the span, and the origin is
    a whole multiple of it measured from the world origin, so translating the
    points moves the window by whole texels (no shimmering). One spare texel
    absorbs the snap; `margin_texels` more on each side keep filters inside.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    scale = max(1.0, float(np.abs(lo).max()), float(np.abs(hi).max()))
    # Pad a zero span (one point, collinear points) and the last-ulp rounding.
    span = max(float((hi - lo).max()), 1e-6 * scale) * (1.0 + 1e-6)
    if resolution < 2:
        texel = span
        return (lo + hi) / 2 - texel / 2, texel
    margin = min(float(margin_texels), (resolution - 2) / 2.0)
    texel = span / (resolution - 1 - 2 * margin)
    origin = np.floor((lo - margin * texel) / texel) * texel
    return origin, texel


def _padded_depth_range(z_min: float, z_max: float, span_xy: float):
    """(near, far) light z around [z_min, z_max], metres, never of zero length.

    The pad keeps a caster on the near plane strictly inside the ray range and
    makes a zero depth range (a plane facing the sun) well defined.
    """
    scale = max(1.0, abs(z_min), abs(z_max))
    pad = 1e-3 * max(z_max - z_min, span_xy) + 1e-6 * scale
    return z_min - pad, z_max + pad


@dataclass
class LightSpace:
    """Orthographic sun light space and its shadow-map window.

    matrix: (4, 4) float64, world -> light rotation (no translation); light z
        is depth along -sun_dir, metres.
    near, far: light z of the depth range, metres; depth01 = (z - near)/(far - near).
    extents: (x_min, x_max, y_min, y_max) of the window in light x, y, metres;
        square, a whole number of texels, snapped to the texel grid.
    resolution: texels along each side (the map is resolution x resolution).
    caster_near: light z where depth rays start, metres (<= near). Casters
        between caster_near and near are clamped to depth 0 (pancaking).
    view_range: for a cascade, its (start, end) distance along the view, metres.
    """

    matrix: np.ndarray
    near: float
    far: float
    extents: tuple
    resolution: int
    caster_near: float | None = None
    view_range: tuple | None = None

    def __post_init__(self):
        if self.caster_near is None:
            self.caster_near = self.near

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) world -> light rotation."""
        return np.asarray(self.matrix, dtype=np.float64)[:3, :3]

    @property
    def texel_size(self) -> float:
        """Side of one texel, metres."""
        return (self.extents[1] - self.extents[0]) / self.resolution

    @property
    def projection(self) -> np.ndarray:
        """(4, 4) world -> (u, v, depth01, 1): the matrix a node group needs."""
        x0, x1, y0, y1 = self.extents
        scale = np.array([x1 - x0, y1 - y0, self.far - self.near])
        offset = np.array([x0, y0, self.near])
        out = np.eye(4)
        out[:3, :3] = self.rotation / scale[:, None]
        out[:3, 3] = -offset / scale
        return out

    def to_light(self, points):
        """World points (N, 3), metres -> (u, v, depth01), each (N,) float64.

        u, v in [0, 1] inside the window; depth01 is linear, 0 at near and 1 at
        far, and not clamped (negative in front of the near plane).
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        light = pts @ self.rotation.T
        x0, x1, y0, y1 = self.extents
        u = (light[:, 0] - x0) / (x1 - x0)
        v = (light[:, 1] - y0) / (y1 - y0)
        depth = (light[:, 2] - self.near) / (self.far - self.near)
        return u, v, depth

    def from_light(self, u, v, depth01) -> np.ndarray:
        """Inverse of to_light: (N,) u, v, depth01 -> (N, 3) world, metres."""
        x0, x1, y0, y1 = self.extents
        light = np.stack(
            [
                x0 + np.asarray(u, dtype=np.float64) * (x1 - x0),
                y0 + np.asarray(v, dtype=np.float64) * (y1 - y0),
                self.near + np.asarray(depth01, dtype=np.float64) * (self.far - self.near),
            ],
            axis=-1,
        )
        return light @ self.rotation


def _light_matrix(rotation: np.ndarray) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    return matrix


def fit_light_space(points, sun_dir, resolution: int = 1024) -> LightSpace:
    """Tight sun light space over world points.

    points: (N, 3) world, metres (casters and receivers). sun_dir: (3,) toward
    the sun. resolution: texels per side. Every point maps inside the window and
    strictly inside (0, 1) in depth; zero spans are padded.
    """
    pts = _as_points(points)
    resolution = int(resolution)
    if resolution < 1:
        raise ValueError("resolution must be at least 1")
    rotation = sun_basis(sun_dir)
    light = pts @ rotation.T
    lo, hi = light[:, :2].min(axis=0), light[:, :2].max(axis=0)
    origin, texel = _snapped_window(lo, hi, resolution)
    near, far = _padded_depth_range(float(light[:, 2].min()), float(light[:, 2].max()), float((hi - lo).max()))
    side = texel * resolution
    extents = (float(origin[0]), float(origin[0] + side), float(origin[1]), float(origin[1] + side))
    return LightSpace(_light_matrix(rotation), near, far, extents, resolution)


def render_depth(
    light_space: LightSpace,
    trace_distance: Callable[[np.ndarray, np.ndarray], np.ndarray],
    chunk_rays: int = 1 << 20,
) -> np.ndarray:
    """Shadow map of one light space: (H, W) float32 linear depth in [0, 1].

    One ray per texel centre, from the plane z = caster_near along the light's
    forward axis. trace_distance(origins (N, 3) float32, dirs (N, 3) float32)
    returns (N,) hit distances in metres, >= 1e30 for a miss. Misses are 1;
    hits in front of the near plane clamp to 0 (pancaking), past far to 1.
    Rays go out in chunks of whole rows, about chunk_rays at a time.
    """
    ls = light_space
    res = int(ls.resolution)
    rotation = ls.rotation
    texel = ls.texel_size
    x = ls.extents[0] + (np.arange(res) + 0.5) * texel
    y = ls.extents[2] + (np.arange(res) + 0.5) * texel
    depth_span = ls.far - ls.near
    rows_per_chunk = max(1, int(chunk_rays) // res)
    depth = np.empty((res, res), dtype=np.float32)
    forward = rotation[2].astype(np.float32)
    for row0 in range(0, res, rows_per_chunk):
        rows = y[row0 : row0 + rows_per_chunk]
        lx, ly = np.meshgrid(x, rows)
        light = np.stack([lx.ravel(), ly.ravel(), np.full(lx.size, ls.caster_near)], axis=1)
        origins = np.ascontiguousarray(light @ rotation, dtype=np.float32)
        dirs = np.ascontiguousarray(np.broadcast_to(forward, origins.shape))
        t = np.asarray(trace_distance(origins, dirs), dtype=np.float64).reshape(-1)
        hit = np.isfinite(t) & (t >= 0.0) & (t < MISS_DISTANCE)
        d = (ls.caster_near + np.where(hit, t, 0.0) - ls.near) / depth_span
        d = np.where(hit, np.clip(d, 0.0, 1.0), 1.0)
        depth[row0 : row0 + len(rows)] = d.reshape(len(rows), res)
    return depth


# ---------------------------------------------------------------------------
# Cascades
# ---------------------------------------------------------------------------


def practical_splits(near: float, far: float, count: int, lam: float = 0.75) -> np.ndarray:
    """Cascade split distances, (count + 1,) float64, metres; d_0 = near, d_N = far.

    Zhang et al. 2006, practical split scheme:
    d_i = lam n (f/n)^(i/N) + (1 - lam) (n + (f - n) i/N).
    lam = 0 is uniform, lam = 1 logarithmic.
    """
    count = int(count)
    if count < 1:
        raise ValueError("count must be at least 1")
    if not 0.0 <= lam <= 1.0:
        raise ValueError(f"lam must lie in [0, 1], got {lam}")
    if not (near > 0.0 and far >= near and math.isfinite(far)):
        raise ValueError(f"need 0 < near <= far, got near={near}, far={far}")
    i = np.arange(count + 1) / count
    d = lam * near * (far / near) ** i + (1.0 - lam) * (near + (far - near) * i)
    d[0], d[-1] = near, far
    return d


@dataclass
class CascadeSettings:
    """fit_cascades' knobs: how many cascades, their map resolution (texels a side), the
    practical split's blend lam of logarithmic and uniform splits (practical_splits) and the
    spare texels on each side of a cascade's window."""

    count: int = 4
    resolution: int = 1024
    lam: float = 0.75
    margin_texels: float = 2.0


def fit_cascades(points, focus, view_dir, sun_dir, settings: CascadeSettings | None = None,
                 **options) -> list[LightSpace]:
    """One sun light space per slice of the view, near to far.

    points: (N, 3) world, metres (receivers and casters). focus: (3,) the
    viewer's position; view_dir: (3,) its forward direction. settings: a
    CascadeSettings; options: any of its fields by name, over it. The view range
    [near, far] spans the distances along view_dir of the points in front of
    the viewer (near floored at far/1000), split by
    practical_splits(near, far, count, lam). Points behind the viewer belong to
    no slice but still cast into every cascade.

    Each cascade's window is fitted to the points of its slice, with
    margin_texels spare texels on each side so a filter of that radius stays
    inside, and snapped to whole texels. Its depth range covers its slice only
    (precision); depth rays start in front of every point (caster_near), so a
    caster in front of a cascade's near plane is stored at depth 0 and still
    shadows it (z-range clamping, "pancaking"; Zhang et al. 2006's parallel splits).
    """
    settings = dataclasses.replace(settings or CascadeSettings(), **options)
    count, resolution, lam, margin_texels = settings.count, settings.resolution, settings.lam, settings.margin_texels
    pts = _as_points(points)
    resolution = int(resolution)
    if resolution < 1:
        raise ValueError("resolution must be at least 1")
    focus = np.asarray(focus, dtype=np.float64).reshape(3)
    view = np.asarray(view_dir, dtype=np.float64).reshape(3)
    view_length = float(np.linalg.norm(view))
    if not np.isfinite(view_length) or view_length < 1e-12:
        raise ValueError("view_dir must be a finite non-zero vector")
    view = view / view_length
    rotation = sun_basis(sun_dir)
    matrix = _light_matrix(rotation)

    splits, slice_index = _view_slices(pts, focus, view, count, lam)

    light = pts @ rotation.T
    all_span = float((light[:, :2].max(axis=0) - light[:, :2].min(axis=0)).max())
    caster_near, _ = _padded_depth_range(float(light[:, 2].min()), float(light[:, 2].max()), all_span)

    cascades = []
    for i in range(count):
        members = light[slice_index == i]
        if len(members) == 0:
            # No points in this slice: a tiny window on the view axis, which
            # select_cascade will not pick for any point of the set.
            members = ((focus + view * 0.5 * (splits[i] + splits[i + 1])) @ rotation.T)[None, :]
        lo, hi = members[:, :2].min(axis=0), members[:, :2].max(axis=0)
        origin, texel = _snapped_window(lo, hi, resolution, margin_texels)
        cascade_near, cascade_far = _padded_depth_range(
            float(members[:, 2].min()), float(members[:, 2].max()), float((hi - lo).max())
        )
        side = texel * resolution
        extents = (float(origin[0]), float(origin[0] + side), float(origin[1]), float(origin[1] + side))
        cascades.append(
            LightSpace(
                matrix.copy(),
                cascade_near,
                cascade_far,
                extents,
                resolution,
                caster_near=min(caster_near, cascade_near),
                view_range=(float(splits[i]), float(splits[i + 1])),
            )
        )
    return cascades


def _view_slices(pts: np.ndarray, focus: np.ndarray, view: np.ndarray, count: int, lam: float):
    """fit_cascades' split distances (count + 1,) along the unit ``view`` from ``focus``, and each
    point's slice (N,) int, -1 for a point behind the viewer (practical_splits)."""
    distance = (pts - focus) @ view
    # Points behind the viewer only cast: they get no slice, but they still
    # set caster_near. If every point is behind, slice them all.
    seen = distance > 0
    if not seen.any():
        seen[:] = True
    far = max(float(distance[seen].max()), 1e-6)
    near = max(float(distance[seen].min()), far * 1e-3)
    if far <= near:
        far = near * (1.0 + 1e-6) + 1e-9
    splits = practical_splits(near, far, count, lam)
    slice_index = np.clip(np.searchsorted(splits[1:-1], distance, side="right"), 0, count - 1)
    slice_index[~seen] = -1
    return splits, slice_index


def select_cascade(points, cascades: Sequence[LightSpace], margin_texels: float = 2.0) -> np.ndarray:
    """Per point, the first cascade that contains it: (N,) int, -1 for none.

    A cascade contains a point when its depth lies in [0, 1] and (u, v) lies at
    least margin_texels texels inside the window, so every tap of a filter of
    that radius reads the same cascade. A point no window holds with the margin
    falls back to the first window holding it at all.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    chosen = np.full(len(pts), -1, dtype=np.int64)
    loose = np.full(len(pts), -1, dtype=np.int64)
    slack = 1e-9
    for k, cascade in enumerate(cascades):
        u, v, depth = cascade.to_light(pts)
        in_depth = (depth >= -slack) & (depth <= 1.0 + slack)
        m = float(margin_texels) / cascade.resolution
        strict = in_depth & (u >= m - slack) & (u <= 1 - m + slack) & (v >= m - slack) & (v <= 1 - m + slack)
        inside = in_depth & (u >= -slack) & (u <= 1 + slack) & (v >= -slack) & (v <= 1 + slack)
        chosen[(chosen < 0) & strict] = k
        loose[(loose < 0) & inside] = k
    return np.where(chosen >= 0, chosen, loose)


# ---------------------------------------------------------------------------
# Precision and exponents
# ---------------------------------------------------------------------------


def _storage_dtype(precision: str):
    try:
        return PRECISIONS[precision]
    except KeyError:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}") from None


def _family(method: str) -> str:
    if method in ("evsm", "evsm2", "evsm4"):
        return "evsm"
    if method in ("esm", "esm-log", "vsm", "pcf"):
        return method
    raise ValueError(f"unknown shadow method {method!r}; expected one of {METHODS}")


def clamp_exponent(method: str, c: float, precision: str = "fp32") -> float:
    """The largest exponent <= c whose stored moments stay finite.

    ESM stores exp(c z): c <= 88.7 in fp32, 11.09 = ln(65504) in fp16. EVSM
    stores exp(c x)^2: c <= 42 in fp32, 5.54 in fp16 (either warp). Log-space
    ESM stores depth, so any c is safe. A larger c is clamped with a warning.
    """
    family = _family(method)
    _storage_dtype(precision)
    c = float(c)
    if not (math.isfinite(c) and c > 0.0):
        raise ValueError(f"{method} exponent must be finite and positive, got {c}")
    limit = EXPONENT_LIMITS.get((family, precision))
    if limit is not None and c > limit:
        warnings.warn(
            f"{method} exponent {c:g} would overflow {precision} moments (exp({c:g}) is past the "
            f"largest {precision} value); clamped to {limit:g}",
            RuntimeWarning,
            stacklevel=2,
        )
        return limit
    return c


def _default_exponent(key: str, family: str, precision: str) -> float:
    limit = EXPONENT_LIMITS.get((family, precision), math.inf)
    return min(DEFAULT_EXPONENTS[key], limit)


# ---------------------------------------------------------------------------
# Prefiltering and lookups
# ---------------------------------------------------------------------------


def _axis_slices(padded: np.ndarray, axis: int, taps: int, n: int):
    index = [slice(None)] * padded.ndim
    for k in range(taps):
        index[axis] = slice(k, k + n)
        yield padded[tuple(index)]


def _convolve_axis(image: np.ndarray, weights: np.ndarray, axis: int, log_c: float | None) -> np.ndarray:
    """Edge-clamped 1D convolution along axis, float64 (loops over taps only).

    With log_c, combines in log space: z0 + ln(sum w_k exp(c (z_k - z0))) / c
    with z0 the window's maximum, so every exponent is <= 0 (Chen & Tatarchuk
    2009). Two such passes compose exactly, since
    sum_i w_i sum_j w_j exp(c z_ij) = sum_i w_i exp(c L_i).
    """
    radius = (len(weights) - 1) // 2
    pad = [(0, 0)] * image.ndim
    pad[axis] = (radius, radius)
    padded = np.pad(np.asarray(image, dtype=np.float64), pad, mode="edge")
    n = image.shape[axis]
    if log_c is None:
        out = np.zeros(image.shape, dtype=np.float64)
        for w, tap in zip(weights, _axis_slices(padded, axis, len(weights), n)):
            out += w * tap
        return out
    top = np.full(image.shape, -np.inf)
    for tap in _axis_slices(padded, axis, len(weights), n):
        np.maximum(top, tap, out=top)
    total = np.zeros(image.shape, dtype=np.float64)
    for w, tap in zip(weights, _axis_slices(padded, axis, len(weights), n)):
        total += w * np.exp(log_c * (tap - top))
    return top + np.log(total) / log_c


def _separable(image, weights, log_c) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"expected an (H, W) or (H, W, C) map, got shape {image.shape}")
    out = _convolve_axis(image, weights, 0, log_c)
    out = _convolve_axis(out, weights, 1, log_c)
    return out.astype(image.dtype)


def box_blur(image, radius: int, log_c: float | None = None) -> np.ndarray:
    """Separable box filter of (2 radius + 1)^2 texels, edge-clamped.

    image: (H, W) or (H, W, C); returns the same shape and dtype, accumulated in
    float64. log_c: filter in log space with that exponent (depth maps for ESM).
    """
    radius = int(radius)
    if radius < 0:
        raise ValueError("radius must be >= 0")
    weights = np.full(2 * radius + 1, 1.0 / (2 * radius + 1))
    return _separable(image, weights, log_c)


def gaussian_blur(image, sigma: float, radius: int | None = None, log_c: float | None = None) -> np.ndarray:
    """Separable Gaussian of std sigma texels, cut at radius (default ceil(3 sigma)).

    Edge-clamped; same shape and dtype as image, accumulated in float64.
    """
    sigma = float(sigma)
    if radius is None:
        radius = int(math.ceil(3.0 * sigma))
    radius = int(radius)
    if sigma <= 0.0 or radius == 0:
        return np.array(image, copy=True)
    k = np.arange(-radius, radius + 1, dtype=np.float64)
    weights = np.exp(-0.5 * (k / sigma) ** 2)
    return _separable(image, weights / weights.sum(), log_c)


def prefilter_map(image, kind: str = "box", radius: int = 1, log_c: float | None = None) -> np.ndarray:
    """Prefilter a moment or depth map: kind 'none', 'box' or 'gaussian'.

    radius: kernel half-width in texels; the Gaussian has sigma = radius / 2.
    """
    radius = int(round(radius))
    if kind == "none" or radius <= 0:
        return np.array(image, copy=True)
    if kind == "box":
        return box_blur(image, radius, log_c)
    if kind == "gaussian":
        return gaussian_blur(image, radius / 2.0, radius, log_c)
    raise ValueError(f"prefilter must be 'none', 'box' or 'gaussian', got {kind!r}")


def _log_mean(a: np.ndarray, b: np.ndarray, wa, wb, c: float) -> np.ndarray:
    """Log-space weighted mean of two depth arrays: ln(wa e^{ca} + wb e^{cb}) / c."""
    # The largest depth that carries weight, so every weighted exponent is <= 0.
    top = np.where(wb > 0, np.where(wa > 0, np.maximum(a, b), b), a)
    total = wa * np.exp(np.minimum(c * (a - top), 0.0)) + wb * np.exp(np.minimum(c * (b - top), 0.0))
    return top + np.log(total) / c


def build_mips(image, log_c: float | None = None) -> list[np.ndarray]:
    """Box mip chain down to 1x1: list of maps, level 0 = image.

    Each level averages 2x2 texels of the one above in float64 (in log space
    with log_c); odd sizes repeat their last row/column, giving ceil(n/2).
    """
    image = np.asarray(image)
    levels = [image]
    while levels[-1].shape[0] > 1 or levels[-1].shape[1] > 1:
        a = levels[-1].astype(np.float64)
        for axis in (0, 1):
            n = a.shape[axis]
            if n == 1:
                continue
            if n % 2:
                pad = [(0, 0)] * a.ndim
                pad[axis] = (0, 1)
                a = np.pad(a, pad, mode="edge")
            even = np.take(a, np.arange(0, a.shape[axis], 2), axis=axis)
            odd = np.take(a, np.arange(1, a.shape[axis], 2), axis=axis)
            a = 0.5 * (even + odd) if log_c is None else _log_mean(even, odd, 0.5, 0.5, log_c)
        levels.append(a.astype(image.dtype))
    return levels


def _bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray, log_c: float | None) -> np.ndarray:
    height, width = image.shape[:2]
    x = u * width - 0.5
    y = v * height - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    c0 = np.clip(x0, 0, width - 1).astype(np.intp)
    c1 = np.clip(x0 + 1, 0, width - 1).astype(np.intp)
    r0 = np.clip(y0, 0, height - 1).astype(np.intp)
    r1 = np.clip(y0 + 1, 0, height - 1).astype(np.intp)
    taps = np.stack([image[r0, c0], image[r0, c1], image[r1, c0], image[r1, c1]]).astype(np.float64)
    weights = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy])
    if image.ndim == 3:
        weights = weights[..., None]
    if log_c is None:
        return (weights * taps).sum(axis=0)
    top = np.where(weights > 0, taps, -np.inf).max(axis=0)
    total = (weights * np.exp(np.minimum(log_c * (taps - top), 0.0))).sum(axis=0)
    return top + np.log(total) / log_c


def sample_bilinear(image, u, v, level=None, log_c: float | None = None) -> np.ndarray:
    """Bilinear, edge-clamped lookup at (u, v): (N,) or (N, C) float64.

    image: (H, W) or (H, W, C) map; or, with level, a mip chain from build_mips
    and a level (scalar or (N,)), fractional levels blending the two nearest
    (trilinear). log_c: interpolate in log space (log-space ESM depth maps).
    """
    u = np.asarray(u, dtype=np.float64).reshape(-1)
    v = np.asarray(v, dtype=np.float64).reshape(-1)
    if level is None:
        image = image[0] if isinstance(image, (list, tuple)) else np.asarray(image)
        out = np.empty(u.shape + image.shape[2:], dtype=np.float64)
        for s in range(0, len(u), LOOKUP_CHUNK):  # chunks bound the (4, chunk, C) tap arrays
            out[s : s + LOOKUP_CHUNK] = _bilinear(image, u[s : s + LOOKUP_CHUNK], v[s : s + LOOKUP_CHUNK], log_c)
        return out
    mips = list(image) if isinstance(image, (list, tuple)) else build_mips(image, log_c)
    lev = np.clip(np.broadcast_to(np.asarray(level, dtype=np.float64), u.shape), 0, len(mips) - 1)
    base = np.floor(lev).astype(np.intp)
    frac = lev - base
    out = np.empty(u.shape + mips[0].shape[2:], dtype=np.float64)
    for k in np.unique(base):
        m = base == k
        a = sample_bilinear(mips[k], u[m], v[m], log_c=log_c)
        b = sample_bilinear(mips[min(k + 1, len(mips) - 1)], u[m], v[m], log_c=log_c)
        f = frac[m].reshape((-1,) + (1,) * (a.ndim - 1))
        out[m] = (1 - f) * a + f * b if log_c is None else _log_mean(a, b, 1 - f, f, log_c)
    return out


# ---------------------------------------------------------------------------
# Shadow tests
# ---------------------------------------------------------------------------


def _receivers(receiver_uv, receiver_depth):
    uv = np.asarray(receiver_uv, dtype=np.float64).reshape(-1, 2)
    t = np.asarray(receiver_depth, dtype=np.float64).reshape(-1)
    if len(uv) != len(t):
        raise ValueError(f"{len(uv)} receiver uvs but {len(t)} receiver depths")
    if not (np.isfinite(uv).all() and np.isfinite(t).all()):
        raise ValueError("receiver uv and depth must be finite")
    # Outside [0, 1] the map says nothing more: clamp (in front of near -> 0).
    return uv[:, 0], uv[:, 1], np.clip(t, 0.0, 1.0)


def _visibility(p) -> np.ndarray:
    return np.clip(p, 0.0, 1.0).astype(np.float32)


def linstep(low: float, high: float, x) -> np.ndarray:
    """clip((x - low) / (high - low), 0, 1)."""
    return np.clip((np.asarray(x, dtype=np.float64) - low) / (high - low), 0.0, 1.0)


def chebyshev_upper_bound(m1, m2, t, min_var) -> np.ndarray:
    """Lit fraction bound p_max for receiver depth t, float64.

    Donnelly & Lauritzen 2006, eq. 5: var = max(M2 - M1^2, min_var),
    p_max = var / (var + (t - M1)^2), and fully lit where t <= M1.
    """
    m1 = np.asarray(m1, dtype=np.float64)
    m2 = np.asarray(m2, dtype=np.float64)
    var = np.maximum(np.maximum(m2 - m1 * m1, min_var), 0.0)
    d = t - m1
    denom = var + d * d
    p = var / np.where(denom > 0, denom, 1.0)
    return np.where(t <= m1, 1.0, p)


def _reduce_bleeding(p, amount: float):
    if not 0.0 <= amount < 1.0:
        raise ValueError(f"light-bleeding reduction must lie in [0, 1), got {amount}")
    return p if amount == 0.0 else linstep(amount, 1.0, p)


def vsm_moments(depth_map, precision: str = "fp32") -> np.ndarray:
    """(H, W, 2) moments (z, z^2) of a depth map, stored in the given precision."""
    z = np.clip(np.asarray(depth_map, dtype=np.float64), 0.0, 1.0)
    return np.stack([z, z * z], axis=-1).astype(_storage_dtype(precision))


def vsm_visibility(moment_map, receiver_uv, receiver_depth, min_var: float = 1e-5, bleed: float = 0.0, level=None):
    """VSM lit fraction, (N,) float32 in [0, 1] (Donnelly & Lauritzen 2006).

    moment_map: (H, W, 2) prefiltered (z, z^2), or a mip chain with level.
    min_var: variance floor, depth^2 units. bleed: light-bleeding reduction,
    p -> linstep(bleed, 1, p) (Lauritzen 2007, GPU Gems 3 ch. 8).
    """
    u, v, t = _receivers(receiver_uv, receiver_depth)
    moments = sample_bilinear(moment_map, u, v, level)
    p = chebyshev_upper_bound(moments[:, 0], moments[:, 1], t, min_var)
    return _visibility(_reduce_bleeding(p, bleed))


def esm_moments(depth_map, c: float, precision: str = "fp32") -> np.ndarray:
    """(H, W) exp(c z) in the given precision; c clamped by clamp_exponent."""
    c = clamp_exponent("esm", c, precision)
    z = np.clip(np.asarray(depth_map, dtype=np.float64), 0.0, 1.0)
    return np.exp(c * z).astype(_storage_dtype(precision))


def esm_visibility(moment_map, receiver_uv, receiver_depth, c: float, darkening: float = 1.0, level=None):
    """ESM lit fraction s = saturate(E[exp(c z)] exp(-c t)) ** darkening, (N,) float32.

    Annen et al. 2008. moment_map: prefiltered exp(c z) (esm_moments with the
    same, already clamped, c). darkening >= 1 raises s to that power, which
    darkens the leak ESM shows where a caster touches its receiver.
    """
    u, v, t = _receivers(receiver_uv, receiver_depth)
    expectation = sample_bilinear(moment_map, u, v, level)
    s = np.clip(expectation * np.exp(-c * t), 0.0, 1.0)
    return _visibility(s ** float(darkening))


def log_space_prefilter(depth_map, c: float, kind: str = "box", radius: int = 1) -> np.ndarray:
    """Depth map filtered in log space, (H, W) same dtype: z0 + ln(sum w_i exp(c (z_i - z0))) / c.

    z0 is the largest depth in each footprint, so exponents are <= 0 and any c
    is safe in any precision (Chen & Tatarchuk 2009). exp(c * result) equals the
    linear prefilter of exp(c z).
    """
    return prefilter_map(np.clip(np.asarray(depth_map), 0.0, 1.0), kind, radius, log_c=float(c))


def esm_log_visibility(log_map, receiver_uv, receiver_depth, c: float, darkening: float = 1.0, level=None):
    """Log-space ESM lit fraction s = exp(min(c (Z - t), 0)) ** darkening, (N,) float32.

    log_map: output of log_space_prefilter with the same c; lookups interpolate
    in log space too.
    """
    u, v, t = _receivers(receiver_uv, receiver_depth)
    log_depth = sample_bilinear(log_map, u, v, level, log_c=float(c))
    s = np.exp(np.minimum(c * (log_depth - t), 0.0))
    return _visibility(s ** float(darkening))


def evsm_warp(depth, c_pos: float, c_neg: float):
    """EVSM warps of depth in [0, 1]: (exp(c+ x), -exp(-c- x)), x = 2z - 1, float64.

    Both are increasing in z (Lauritzen & McCool 2008).
    """
    x = 2.0 * np.asarray(depth, dtype=np.float64) - 1.0
    return np.exp(c_pos * x), -np.exp(-c_neg * x)


def evsm_moments(depth_map, c_pos: float = 40.0, c_neg: float = 5.0, precision: str = "fp32", channels: int = 4):
    """EVSM moment map, (H, W, 4) [e+, e+^2, e-, e-^2] (or (H, W, 2) [e+, e+^2]).

    e+ = exp(c+ x), e- = -exp(-c- x), x = 2z - 1; exponents clamped by
    clamp_exponent so nothing overflows the storage precision. This is the map
    to save as an EXR for a shading node group.
    """
    if channels not in (2, 4):
        raise ValueError("EVSM stores 2 or 4 channels")
    c_pos = clamp_exponent("evsm", c_pos, precision)
    c_neg = clamp_exponent("evsm", c_neg, precision)
    z = np.clip(np.asarray(depth_map, dtype=np.float64), 0.0, 1.0)
    positive, negative = evsm_warp(z, c_pos, c_neg)
    layers = [positive, positive * positive]
    if channels == 4:
        layers += [negative, negative * negative]
    return np.stack(layers, axis=-1).astype(_storage_dtype(precision))


def evsm_visibility(
    moment_map,
    receiver_uv,
    receiver_depth,
    c_pos: float = 40.0,
    c_neg: float = 5.0,
    min_var: float = 1e-8,
    bleed: float = 0.0,
    level=None,
):
    """EVSM lit fraction, (N,) float32: the smaller of the two Chebyshev bounds.

    moment_map: prefiltered evsm_moments (2 channels: positive warp only) made
    with the same clamped exponents. min_var is in units of x = 2z - 1 and is
    scaled by the warp's derivative at the receiver: min_var (c exp(c x))^2
    (Lauritzen & McCool 2008; as in MJP's Shadows sample).
    """
    u, v, t = _receivers(receiver_uv, receiver_depth)
    moments = sample_bilinear(moment_map, u, v, level)
    x = 2.0 * t - 1.0
    positive = np.exp(c_pos * x)
    p = chebyshev_upper_bound(moments[:, 0], moments[:, 1], positive, min_var * (c_pos * positive) ** 2)
    if moments.shape[1] >= 4:
        slope = np.exp(-c_neg * x)
        p_neg = chebyshev_upper_bound(moments[:, 2], moments[:, 3], -slope, min_var * (c_neg * slope) ** 2)
        p = np.minimum(p, p_neg)
    return _visibility(_reduce_bleeding(p, bleed))


def _hash32(x: np.ndarray) -> np.ndarray:
    """lowbias32 integer hash (Wellons), uint32 -> uint32, wrapping."""
    x = np.asarray(x, dtype=np.uint32).copy()
    x ^= x >> np.uint32(16)
    x *= np.uint32(0x7FEB352D)
    x ^= x >> np.uint32(15)
    x *= np.uint32(0x846CA68B)
    x ^= x >> np.uint32(16)
    return x


def receiver_rotation(receiver_uv, seed: int = 0) -> np.ndarray:
    """Deterministic Poisson-disk rotation per receiver, (N,) float64 radians.

    Hashes the float32 bits of (u, v): the same receiver always gets the same
    angle, neighbours get unrelated ones (noise instead of banding).
    """
    uv = np.ascontiguousarray(np.asarray(receiver_uv, dtype=np.float64).reshape(-1, 2), dtype=np.float32)
    bits = uv.view(np.uint32)
    h = _hash32(bits[:, 0] ^ _hash32(bits[:, 1] ^ np.uint32(seed & 0xFFFFFFFF)))
    return h.astype(np.float64) * (2.0 * math.pi / 2.0**32)


@lru_cache(maxsize=16)
def _poisson_disk(count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)

    def in_disk(n):
        r = np.sqrt(rng.random(n))
        a = rng.random(n) * 2.0 * math.pi
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)

    points = in_disk(1)
    for k in range(1, count):  # Mitchell's best candidate: loops over taps, not texels
        candidates = in_disk(10 * k + 10)
        gap = np.linalg.norm(candidates[:, None, :] - points[None, :, :], axis=2).min(axis=1)
        points = np.vstack([points, candidates[np.argmax(gap)]])
    points.setflags(write=False)
    return points


def poisson_disk(count: int = 16, seed: int = 0) -> np.ndarray:
    """Poisson-disk taps in the unit disk, (count, 2) float64, deterministic."""
    count = int(count)
    if count < 1:
        raise ValueError("a Poisson disk needs at least one tap")
    return _poisson_disk(count, int(seed)).copy()


def pcf_visibility(
    depth_map,
    receiver_uv,
    receiver_depth,
    radius: float = 1.5,
    taps: int = 16,
    bias: float = 1e-3,
    rotate: bool = True,
    seed: int = 0,
    chunk: int = 1 << 16,
):
    """Percentage-closer filtering: fraction of lit taps, (N,) float32.

    Tap k of a receiver at (u, v) with rotation a (receiver_rotation, or 0
    with rotate=False) reads texel (row, column) =
    (floor(v H + r (sin a x_k + cos a y_k)), floor(u W + r (cos a x_k - sin a y_k))),
    clamped to the map, where (x_k, y_k) = poisson_disk(taps)[k] and r = radius
    in texels; it is lit when t - bias <= depth. bias: depth01 units, scalar or
    (N,) (a slope-scaled bias made by the caller). Receivers go in chunks,
    which bounds memory to chunk x taps.
    """
    depth_map = np.asarray(depth_map)
    if depth_map.ndim != 2 or depth_map.size == 0:
        raise ValueError(f"PCF needs an (H, W) depth map, got shape {depth_map.shape}")
    height, width = depth_map.shape
    u, v, t = _receivers(receiver_uv, receiver_depth)
    disk = poisson_disk(taps, seed)
    angle = receiver_rotation(np.stack([u, v], axis=1), seed) if rotate else np.zeros(len(u))
    threshold = t - np.broadcast_to(np.asarray(bias, dtype=np.float64), t.shape)
    out = np.empty(len(u), dtype=np.float32)
    for s in range(0, len(u), int(chunk)):
        sl = slice(s, s + int(chunk))
        cos = np.cos(angle[sl])[:, None]
        sin = np.sin(angle[sl])[:, None]
        tap_x = u[sl, None] * width + radius * (cos * disk[:, 0] - sin * disk[:, 1])
        tap_y = v[sl, None] * height + radius * (sin * disk[:, 0] + cos * disk[:, 1])
        column = np.clip(np.floor(tap_x), 0, width - 1).astype(np.intp)
        row = np.clip(np.floor(tap_y), 0, height - 1).astype(np.intp)
        lit = threshold[sl, None] <= depth_map[row, column].astype(np.float64)
        out[sl] = lit.mean(axis=1)
    return _visibility(out)


# ---------------------------------------------------------------------------
# Front door
# ---------------------------------------------------------------------------


@dataclass
class FilterSettings:
    """How ``shadow_visibility`` filters a map.

    prefilter / radius: moment prefilter ('none', 'box', 'gaussian') and its half-width in
    texels; for PCF, radius is the Poisson disk's radius (taps samples, rotated per receiver
    with ``rotate``).  precision: 'fp32' or 'fp16' moment storage; exponents are clamped to it.
    level: sample a box mip chain of the prefiltered map at this level.  c (ESM), c_pos / c_neg
    (EVSM): exponents; None picks 80 / 40 / 5 or the precision's limit.  min_var: variance
    floor (None: per method and precision).  bleed: light-bleeding reduction (VSM, EVSM).
    darkening: ESM contact-leak power.  bias: depth01 bias, scalar or (N,) (PCF 1e-3, else 0).
    """

    prefilter: str = "box"
    radius: float = 1
    precision: str = "fp32"
    level: float | None = None
    c: float | None = None
    c_pos: float | None = None
    c_neg: float | None = None
    min_var: float | None = None
    bleed: float = 0.0
    darkening: float = 1.0
    bias: float | np.ndarray | None = None
    taps: int = 16
    rotate: bool = True


def shadow_visibility(method: str, depth_map, receiver_uv, receiver_depth, settings: FilterSettings | None = None,
                      **options) -> np.ndarray:
    """Sun visibility of receivers from one shadow map, (N,) float32 in [0, 1].

    method: 'pcf', 'vsm', 'esm', 'esm-log', 'evsm2' or 'evsm4'.
    depth_map: (H, W) linear depth in [0, 1] (render_depth).
    receiver_uv: (N, 2) map coordinates; receiver_depth: (N,) depth01.
    settings: a FilterSettings; options: any of its fields by name, over it
    (``shadow_visibility("esm", depth, uv, d, c=80.0)``).
    """
    s = dataclasses.replace(settings or FilterSettings(), **options)
    _family(method)
    if method not in METHODS:
        raise ValueError(f"unknown shadow method {method!r}; expected one of {METHODS}")
    _storage_dtype(s.precision)  # a bad precision fails here, for every method
    depth = np.asarray(depth_map)
    if depth.ndim != 2 or depth.size == 0:
        raise ValueError(f"expected an (H, W) depth map, got shape {depth.shape}")
    if not np.isfinite(depth).all():
        raise ValueError("depth map must be finite")
    bias = (1e-3 if method == "pcf" else 0.0) if s.bias is None else np.asarray(s.bias, dtype=np.float64)
    if method == "pcf":
        return pcf_visibility(depth, receiver_uv, receiver_depth, radius=float(s.radius), taps=s.taps, bias=bias,
                              rotate=s.rotate)
    return _moment_visibility(method, depth, receiver_uv, np.asarray(receiver_depth, dtype=np.float64) - bias, s)


def _moment_visibility(method: str, depth: np.ndarray, receiver_uv, receiver_depth: np.ndarray,
                       s: FilterSettings) -> np.ndarray:
    """``shadow_visibility`` of the moment methods (VSM, ESM, log-space ESM, EVSM), receiver
    depths already biased: the map's moments, prefiltered (and mipmapped), then each method's test
    (Donnelly & Lauritzen 2006; Annen et al. 2008; Lauritzen & McCool 2008)."""
    family, precision, level = _family(method), s.precision, s.level

    def filtered(image, log_c=None):
        image = prefilter_map(image, s.prefilter, s.radius, log_c)
        return build_mips(image, log_c) if level is not None else image

    min_var = s.min_var
    if min_var is None and family in ("vsm", "evsm"):
        min_var = DEFAULT_MIN_VARIANCE[(family, precision)]
    if method == "vsm":
        return vsm_visibility(filtered(vsm_moments(depth, precision)), receiver_uv, receiver_depth, min_var,
                              s.bleed, level)
    if method == "esm":
        c = _default_exponent("esm", "esm", precision) if s.c is None else clamp_exponent("esm", s.c, precision)
        return esm_visibility(filtered(esm_moments(depth, c, precision)), receiver_uv, receiver_depth, c,
                              s.darkening, level)
    if method == "esm-log":
        c = DEFAULT_EXPONENTS["esm-log"] if s.c is None else clamp_exponent("esm-log", s.c, precision)
        log_map = filtered(np.clip(depth, 0.0, 1.0).astype(_storage_dtype(precision)), log_c=c)
        return esm_log_visibility(log_map, receiver_uv, receiver_depth, c, s.darkening, level)
    c_pos = (_default_exponent("evsm_pos", "evsm", precision) if s.c_pos is None
             else clamp_exponent(method, s.c_pos, precision))
    c_neg = (_default_exponent("evsm_neg", "evsm", precision) if s.c_neg is None
             else clamp_exponent(method, s.c_neg, precision))
    channels = 4 if method == "evsm4" else 2
    moments = filtered(evsm_moments(depth, c_pos, c_neg, precision, channels))
    return evsm_visibility(moments, receiver_uv, receiver_depth, c_pos, c_neg, min_var, s.bleed, level)


# ---------------------------------------------------------------------------
# Sun shadowing for a bake
# ---------------------------------------------------------------------------


def sun_visibility(tracer, sun_dir, receivers, normals, method: str = "evsm4", resolution: int = 2048,
                   precision: str = "fp32", cascades: int = 1, focus=None, view_dir=None,
                   radius: float = 1.0):
    """Prefiltered shadow-map visibility of the sun at bake receivers: (N,) float32 in [0, 1].

    tracer: kernels.raytrace.Tracer over every caster.  sun_dir: (3,) toward
    the sun.  receivers, normals: (N, 3) world texel points and unit normals.
    One map over casters and receivers, or ``cascades`` maps split along the
    view from ``focus`` looking along ``view_dir``.  Receivers are pushed half a
    map texel along their normal and given a slope-scaled depth bias, so lit
    surfaces do not shadow themselves.  Also returns the light spaces and their
    depth maps.
    """
    receivers = np.asarray(receivers, np.float64)
    normals = np.asarray(normals, np.float64)
    sun = np.asarray(sun_dir, np.float64)
    sun = sun / np.linalg.norm(sun)
    n = len(receivers)
    if n == 0:
        return np.ones(0, np.float32), [], []
    points = np.concatenate([np.asarray(tracer.vertices, np.float64), receivers])

    def trace(origins, dirs):
        return tracer.intersect(origins, dirs)[0]

    if cascades > 1 and focus is not None and view_dir is not None:
        spaces = fit_cascades(points, focus, view_dir, sun, count=cascades, resolution=resolution)
        which = select_cascade(receivers, spaces)
        which = np.where(which < 0, len(spaces) - 1, which)
    else:
        spaces = [fit_light_space(points, sun, resolution)]
        which = np.zeros(n, np.int64)
    visibility = np.ones(n, np.float32)
    maps = []
    cos = np.clip(normals @ sun, 1e-3, 1.0)
    tan = np.sqrt(1 - cos * cos) / cos
    for k, space in enumerate(spaces):
        depth = render_depth(space, trace)
        maps.append(depth)
        sel = np.nonzero(which == k)[0]
        if len(sel) == 0:
            continue
        lifted = receivers[sel] + normals[sel] * (0.5 * space.texel_size)
        u, v, d = space.to_light(lifted)
        span = space.far - space.near
        bias = (1.5 * space.texel_size * np.minimum(tan[sel], 10.0) + 1e-4 * span) / span
        visibility[sel] = shadow_visibility(method, depth, np.stack([u, v], axis=1), np.clip(d, 0, 1),
                                            precision=precision, radius=radius, bias=bias)
    return visibility, spaces, maps
