"""Direct light at texels from every Blender light type, in Cycles' units.

A texel stores what Cycles' Diffuse bake stores with Color off: E / pi, the
radiance a white Lambertian surface reflects (REFERENCES.md, measured).
Soft lights are integrated by Monte Carlo with many shadow rays: uniform
cone sampling of sphere and sun discs (solid-angle pdf), uniform area
sampling of area lights and emissive triangles (area pdf, Pharr et al.,
PBRT 3rd ed., 13.6 and 14.2).  Where a light's unshadowed irradiance has a
closed form (Lambert's edge sum for polygons, ``projected_solid_angle``; a point
light's sphere or disk above the horizon), the rays estimate only the fraction
of it that is not shadowed.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from .numerics import TINY
from .raytrace import run_chunks
from .scene import LightSnapshot
from .texels import orthonormal_basis

INV_PI = 1.0 / np.pi
R2 = (0.7548776662466927, 0.5698402909980532)  # Roberts' R2 low-discrepancy sequence
# Footprint positions: the last two axes of Roberts' R4 sequence (1 / g^3, 1 / g^4, g^5 = g + 1),
# so (light sample, position) pairs form one 4-D Kronecker sequence, stratified jointly,
# with no per-texel shuffle (an argsort per light and chunk cost as much as the rays).
FOOTPRINT_SEQUENCE = (0.6287067210378087, 0.5385972572236101)
TEXELS_PER_CHUNK = 1 << 14
RAYS_PER_BATCH = 1 << 18
# Adaptive shadow rays for a light or the emitters with ADAPTIVE_FROM samples or more per
# texel: the first 1 / ADAPTIVE_SHARE of them everywhere, the rest where their mean's relative
# standard error exceeds ADAPTIVE_ERROR (a texel wholly lit by a small light, or wholly
# shadowed, is done).
ADAPTIVE_FROM = 32
ADAPTIVE_SHARE = 4
ADAPTIVE_ERROR = 0.01
# Lights with a closed form (emissive triangles, rectangular area lights of full spread, point
# lights' spheres or Soft Falloff disks wholly above the horizon): the texel's unshadowed
# irradiance is exact and its rays estimate only the shadowed fraction, sum(f V) / sum(f) over
# the same samples (Heitz, Hill & McGuire 2018), so where nothing shadows there is no noise.
# Not within NEAR_FIELD footprints of a light (the closed form is the texel centre's, the bake
# the footprint's mean), and only with ANALYTIC_RAYS samples or more per polygon, where the
# closed form costs less than the rays it saves (docs/tuning-history.md).
NEAR_FIELD = 4.0
PICK_FLOOR = 0.1  # direct_light's pick_lights: the least chance a light is traced at a point
ANALYTIC_RAYS = 8
# Up to RANKED_TRIANGLES emissive triangles each take the R2 points in their own order (the
# k-th sample on a triangle takes point k), so each is stratified alone, where every other
# point of R2 is not.
RANKED_TRIANGLES = 16


def radical_inverse(count: int) -> np.ndarray:
    """The first ``count`` points of the base-2 van der Corput sequence, (count,) float64 in
    [0, 1): every prefix of 2^k points has one point in each interval of width 2^-k."""
    index = np.arange(count, dtype=np.uint64)
    result = np.zeros(count)
    scale = 0.5
    while np.any(index):
        result += scale * (index & np.uint64(1))
        index >>= np.uint64(1)
        scale *= 0.5
    return result


def projected_solid_angle(points: np.ndarray, normals: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Integral of cos over the solid angle of each convex polygon's part above each point's
    tangent plane, (m, P) steradians: E = L x this for a Lambertian polygon of radiance L.

    points, normals: (m, 3) float64, unit normals; corners: (P, K, 3) in order (either
    winding).  Lambert's edge sum (Arvo 1994, eq. 3): 1/2 sum over the edges of the angle
    they subtend times the normal's component along the edge plane's normal, after the
    polygon is clipped to the tangent plane (Sutherland-Hodgman, one fixed slot per corner
    and per edge crossing, so all pairs clip at once; points that see every polygon wholly
    above their horizon skip the clip).
    """
    m, (count, k) = len(points), corners.shape[:2]
    rel = corners[None] - points[:, None, None, :]  # (m, P, K, 3)
    h = np.einsum("mpkc,mc->mpk", rel, normals, optimize=True)
    out = np.zeros((m, count))
    whole = (h > 0).all(axis=(1, 2))
    if whole.any():
        out[whole] = _edge_sum(rel[whole], normals[whole])
    rest = np.flatnonzero(~whole)
    if len(rest):
        rel, h = rel[rest], h[rest]
        rel_next, h_next = np.roll(rel, -1, axis=2), np.roll(h, -1, axis=2)
        above = h > 0
        crossing = above != (h_next > 0)
        t = h / np.where(crossing, h - h_next, 1.0)
        cut = rel + (rel_next - rel) * t[..., None]
        slots = np.stack([rel, cut], axis=3).reshape(len(rest), count, 2 * k, 3)
        valid = np.stack([above, crossing], axis=3).reshape(len(rest), count, 2 * k)
        # An empty slot repeats the last valid one before it (cyclically), a zero-length edge.
        index = np.maximum.accumulate(np.where(valid, np.arange(2 * k), -1), axis=2)
        index = np.where(index >= 0, index, index[..., -1:])
        v = np.take_along_axis(slots, np.maximum(index, 0)[..., None], axis=2)
        out[rest] = np.where(valid.any(axis=2), _edge_sum(v, normals[rest]), 0.0)
    return out


def _edge_sum(v: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Lambert's edge sum of polygons with corners v (m, P, S, 3) relative to the points, (m, P)."""
    v = v / np.maximum(np.linalg.norm(v, axis=3, keepdims=True), TINY)
    v_next = np.roll(v, -1, axis=2)
    cross = np.cross(v, v_next)
    sin = np.linalg.norm(cross, axis=3)
    angle = np.arctan2(sin, np.einsum("mpsc,mpsc->mps", v, v_next, optimize=True))
    along = np.einsum("mpsc,mc->mps", cross, normals, optimize=True)
    term = np.where(sin > 1e-12, angle / np.maximum(sin, TINY), 1.0) * along
    return 0.5 * np.abs(term.sum(axis=2))


def _rectangle_corners(light: LightSnapshot) -> np.ndarray:
    """(1, 4, 3) corners of a rectangular area light, in order."""
    centre = np.asarray(light.position, np.float64)
    du = 0.5 * light.size_u * np.asarray(light.axis_u, np.float64)
    dv = 0.5 * light.size_v * np.asarray(light.axis_v, np.float64)
    return np.stack([centre - du - dv, centre + du - dv, centre + du + dv, centre - du + dv])[None]


def unshadowed(light, points: np.ndarray, normals: np.ndarray, slack, samples: int) -> np.ndarray | None:
    """Closed-form unshadowed irradiance (m, 3) W/m^2 of an emitter set or a light at points,
    NaN within NEAR_FIELD footprints of it (slack: (m,) metres or None); None for a light
    without one, or where ``samples`` per texel are fewer than ANALYTIC_RAYS per polygon."""
    reach = NEAR_FIELD * (np.zeros(len(points)) if slack is None else slack)
    if not isinstance(light, EmitterSet) and light.kind == "POINT" and light.radius > 0:
        if samples < ANALYTIC_RAYS:
            return None
        # A sphere, or a disk facing the point, wholly above the horizon: a cone of uniform
        # radiance, pi L sin^2(a) cos(theta) with a its half-angle.
        to_light = np.asarray(light.position, np.float64) - points
        dist = np.linalg.norm(to_light, axis=1)
        if light.soft_falloff:
            sin_a = light.radius / np.sqrt(dist * dist + light.radius**2)
        else:
            sin_a = light.radius / np.maximum(dist, light.radius)
        cos_t = np.einsum("mk,mk->m", to_light, normals, optimize=True) / np.maximum(dist, TINY)
        radiance = np.asarray(light.power, np.float64) / (4 * np.pi**2 * light.radius**2)
        value = (np.pi * sin_a * sin_a * cos_t)[:, None] * radiance[None]
        value[(cos_t < sin_a) | (dist - light.radius <= reach)] = np.nan
        return value
    if isinstance(light, EmitterSet):
        if not 0 < len(light) * ANALYTIC_RAYS <= samples:
            return None
        corners = light.vertices
        radiance = light.radiance  # (P, 3), both sides
        front = None
    elif (light.kind == "AREA" and light.shape in ("SQUARE", "RECTANGLE") and light.spread >= np.pi - 1e-6
          and samples >= ANALYTIC_RAYS):
        corners = _rectangle_corners(light)
        radiance = area_light_radiance(light)[None]
        front = (points - np.asarray(light.position, np.float64)) @ np.asarray(light.direction, np.float64) > 0
    else:
        return None
    # A lower bound of each point's distance to each polygon: to its plane, or to its centre
    # less its radius.
    centre = corners.mean(axis=1)  # (P, 3)
    radius = np.linalg.norm(corners - centre[:, None], axis=2).max(axis=1)
    plane = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    plane /= np.maximum(np.linalg.norm(plane, axis=1, keepdims=True), TINY)
    rel = points[:, None] - centre[None]
    dist = np.linalg.norm(rel, axis=2)
    gap = np.maximum(dist - radius[None], np.abs(np.einsum("mpc,pc->mp", rel, plane)))
    near = (gap <= reach[:, None]).any(axis=1)
    value = np.full((len(points), 3), np.nan)
    use = np.flatnonzero(~near)
    if len(use):
        psa = projected_solid_angle(points[use], normals[use], corners)
        if front is not None:
            psa *= front[use, None]
        value[use] = psa @ radiance
    return value


def _shadowed_fraction(f: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """sum(f V) / sum(f) over samples, (m, C) from unshadowed contributions f (S, m, C) and
    visibility ``seen`` (S, m) (1 where no sample had a contribution: nothing to say otherwise)."""
    total = f.sum(axis=0)
    lit = (f * seen[..., None]).sum(axis=0)
    return np.where(total > 0, lit / np.maximum(total, TINY), 1.0)


def _shadowed_fraction_and_error(f: np.ndarray, seen: np.ndarray):
    """``_shadowed_fraction`` (m, C) and its relative standard error (delta method), (m,)."""
    fraction = _shadowed_fraction(f, seen)
    samples = len(f)
    scalar_f, ratio = f.sum(axis=2), fraction.mean(axis=1)
    residual = scalar_f * (seen - ratio[None])
    mean = scalar_f.mean(axis=0)
    error = np.sqrt((residual**2).sum(axis=0) / max(samples * (samples - 1), 1)) / np.maximum(mean, TINY)
    return fraction, np.where((mean > 0) & (ratio > 0), error / np.maximum(ratio, TINY), 0.0)


def sample_cone(axis: np.ndarray, cos_max, u: np.ndarray, basis=None) -> np.ndarray:
    """Uniform directions in cones around unit ``axis`` (..., 3) of half-angle acos(cos_max).

    u: (..., 2) in [0, 1); cos_max broadcasts against u[..., 0]; basis: the
    axis' two tangents when already known.  Returns (..., 3).
    """
    cos_t = 1.0 - u[..., 0] * (1.0 - cos_max)
    sin_t = np.sqrt(np.clip(1.0 - cos_t * cos_t, 0.0, None))
    phi = (2 * np.pi) * u[..., 1]
    if basis is None:
        flat = np.asarray(axis).reshape(-1, 3)
        t, b = orthonormal_basis(flat)
        basis = (t.reshape(np.shape(axis)), b.reshape(np.shape(axis)))
    t, b = basis
    return (t * (sin_t * np.cos(phi))[..., None] + b * (sin_t * np.sin(phi))[..., None]
            + axis * cos_t[..., None])


def smoothstep01(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def spot_attenuation(light: LightSnapshot, from_light: np.ndarray) -> np.ndarray:
    """Cycles' spot cone (intern/cycles/kernel/light/spot.h): smoothstep((cos a - cos_half) * smooth).

    from_light: (N, 3) unit directions from the light to the shading points.
    """
    cos_half = np.cos(0.5 * light.spot_size)
    cos_a = from_light @ np.asarray(light.direction, from_light.dtype)
    if light.spot_blend <= 0:
        return (cos_a > cos_half).astype(from_light.dtype)
    smooth = 1.0 / max((1.0 - cos_half) * light.spot_blend, 1e-12)
    return smoothstep01((cos_a - cos_half) * smooth)


def spread_attenuation(light: LightSnapshot, cos_l: np.ndarray) -> np.ndarray:
    """Cycles' area light spread (intern/cycles/kernel/light/area.h): a soft-box grid,
    max((tan a - tan theta) / (tan a - a), 0), a = spread / 2, power preserving."""
    if light.spread >= np.pi - 1e-6:
        return np.ones_like(cos_l)
    a = 0.5 * max(light.spread, 1e-4)
    normalize = 1.0 / (np.tan(a) - a) if a > 0.05 else 3.0 / a**3
    tan_t = np.sqrt(np.clip(1.0 - cos_l**2, 0.0, None)) / np.maximum(cos_l, 1e-12)
    return np.maximum((np.tan(a) - tan_t) * normalize, 0.0)


def area_light_radiance(light: LightSnapshot) -> np.ndarray:
    """Radiance leaving the front of an area light: P / (pi A), or P / pi unnormalised."""
    area = light_area(light)
    return np.asarray(light.power, np.float64) * INV_PI / (area if light.normalize else 1.0)


def light_area(light: LightSnapshot) -> float:
    if light.shape in ("DISK", "ELLIPSE"):
        return float(np.pi * 0.25 * light.size_u * light.size_v)
    return float(light.size_u * light.size_v)


def concentric_disk(u: np.ndarray):
    """Shirley & Chiu's concentric map of u (..., 2) in [0, 1) onto the unit disk: (x, y)."""
    a = 2 * u - 1
    ax, ay = a[..., 0], a[..., 1]
    first = np.abs(ax) > np.abs(ay)
    r = np.where(first, ax, ay)
    theta = np.where(first, (np.pi / 4) * ay / np.where(ax == 0, 1, ax),
                     np.pi / 2 - (np.pi / 4) * ax / np.where(ay == 0, 1, ay))
    return r * np.cos(theta), r * np.sin(theta)


def sample_area_light(light: LightSnapshot, u: np.ndarray) -> np.ndarray:
    """Uniform points on the light's shape, (..., 3) world, from u (..., 2).
    Disks and ellipses use Shirley & Chiu's concentric map."""
    if light.shape in ("DISK", "ELLIPSE"):
        x, y = concentric_disk(u)
        x = 0.5 * light.size_u * x
        y = 0.5 * light.size_v * y
    else:
        x = (u[..., 0] - 0.5) * light.size_u
        y = (u[..., 1] - 0.5) * light.size_v
    dtype = u.dtype
    return (np.asarray(light.position, dtype) + x[..., None] * np.asarray(light.axis_u, dtype)
            + y[..., None] * np.asarray(light.axis_v, dtype))


def light_sample_count(light: LightSnapshot, settings) -> int:
    """One ray for hard lights; soft lights take the preset's count times the light's own factor."""
    soft = ((light.kind in ("POINT", "SPOT") and light.radius > 0)
            or (light.kind == "SUN" and light.sun_angle > 0) or light.kind == "AREA")
    if not soft:
        return 1
    return max(1, int(round(settings.shadow_samples * max(light.samples, 1))))


class EmitterSet:
    """Emissive triangles as one light: picked by power, sampled uniformly by area.

    vertices: (T, 3, 3) world corners.  radiance: (T, 3) W/(m^2 sr), both sides.
    """

    def __init__(self, vertices: np.ndarray, radiance: np.ndarray, triangle_ids: np.ndarray,
                 traced: bool = False):
        """triangle_ids: each emitter's primitive id in the tracer; traced: the emitters are
        in the tracer under those ids, so hemisphere rays can find them (MIS)."""
        self.vertices = vertices.astype(np.float64)
        self.radiance = radiance.astype(np.float64)
        self.triangle_ids = np.asarray(triangle_ids)
        self.traced = traced
        e1 = self.vertices[:, 1] - self.vertices[:, 0]
        e2 = self.vertices[:, 2] - self.vertices[:, 0]
        cross = np.cross(e1, e2)
        self.area = 0.5 * np.linalg.norm(cross, axis=1)
        self.normal = cross / np.maximum(2 * self.area, TINY)[:, None]
        weight = self.area * self.radiance.mean(axis=1)
        self.power = float(np.pi * weight.sum())
        self.cdf = np.cumsum(weight)
        if len(self.cdf) and self.cdf[-1] > 0:
            self.cdf /= self.cdf[-1]
        self.probability = weight / max(weight.sum(), TINY)

    def __len__(self):
        return len(self.area)

    def of_primitive(self, prim: np.ndarray, count: int) -> np.ndarray:
        """Emitter index of tracer primitives (-1: not emissive); count: tracer triangles."""
        if not hasattr(self, "_lookup") or len(self._lookup) != count:
            self._lookup = np.full(count, -1, np.int64)
            self._lookup[self.triangle_ids] = np.arange(len(self.triangle_ids))
        return np.where(prim >= 0, self._lookup[np.maximum(prim, 0)], -1)

    def triangle(self, pick: np.ndarray) -> np.ndarray:
        """The triangle each ``pick`` in [0, 1) takes, by power."""
        return np.minimum(np.searchsorted(self.cdf, pick, side="right"), len(self.cdf) - 1)

    def area_pdf(self, index: np.ndarray) -> np.ndarray:
        """Area-measure pdf of light sampling at emitter triangles ``index``, 1/m^2."""
        return self.probability[index] / np.maximum(self.area[index], TINY)

    def sample(self, u: np.ndarray, pick: np.ndarray):
        """Points (..., 3), normals (..., 3), radiance (..., 3) and area pdf (...) for u (..., 2),
        on the triangles ``pick`` (...) in [0, 1) chooses by power (``triangle``)."""
        index = self.triangle(pick)
        su = np.sqrt(u[..., 0])
        b0 = 1 - su
        b1 = u[..., 1] * su
        v = self.vertices[index].astype(u.dtype)
        points = v[..., 0, :] * b0[..., None] + v[..., 1, :] * b1[..., None] + v[..., 2, :] * (1 - b0 - b1)[..., None]
        pdf = self.probability[index] / np.maximum(self.area[index], TINY)
        return points, self.normal[index], self.radiance[index], pdf, self.triangle_ids[index]


@dataclass
class Receivers:
    """Points that receive light.  points: (N, 3) world, metres.  normals: (N, 3) unit shading
    normals.  geometric_normals: (N, 3) unit, turned to the shading normal's side (ray offsets).
    footprint: a texels.Footprint of the N texels, or None.  With it every shadow sample of a
    soft light or emitter starts at its own stratified point of the texel's footprint (the same
    rays per texel), so a texel holds the mean over its footprint as Cycles' bake does; a hard
    light's one ray, and every ray without a footprint, starts at ``points``."""

    points: np.ndarray
    normals: np.ndarray
    geometric_normals: np.ndarray
    footprint: object = None


@dataclass
class LightSources:
    """What lights the receivers: lights (LightSnapshot list), emitters (an EmitterSet or None)
    and sun_visibility: {id(light): (N,) visibility} for suns shadowed by a shadow map instead
    of rays (one unshadowed sample, times that visibility), or None."""

    lights: list
    emitters: EmitterSet | None = None
    sun_visibility: dict | None = None


@dataclass
class DirectOptions:
    """How direct_light runs: progress(fraction) and cancelled() callables, and pick_lights:
    None, or about how many of the lights each point traces where lights take fewer than
    ADAPTIVE_FROM samples (gather hits): each light is traced at a point with probability
    p = K x its share of a cheap unshadowed estimate (_light_share), at least PICK_FLOOR, and
    weighted 1 / p, so the sum stays unbiased (Shirley, Wang & Zimmerman 1996).  part: None
    (every texel), or (task, tasks): only the task-th of ``tasks`` runs of whole chunks is lit,
    the rest left 0, each chunk with the random stream a whole bake gives it, so the parts of a
    bake split over machines add up to the one-machine result bit for bit ((0, 0): none, the
    random stream drawn all the same)."""

    progress: object = None
    cancelled: object = None
    pick_lights: float | None = None
    part: tuple[int, int] | None = None


def direct_light(tracer, receivers: Receivers, sources: LightSources, settings, rng,
                 options: DirectOptions | None = None) -> np.ndarray:
    """E / pi at each receiver from every light and emissive triangle: (N, 3) float32, or
    None if ``options.cancelled()`` turns true.

    settings: the shadow and emissive rays per texel (BakeSettings.shadow_samples,
    emissive_samples).  Texels are cut into chunks that run on every core at once (numpy and
    embreex both release the GIL); inside a chunk all samples of one light go to embree as one
    batch.  Each chunk has its own random stream, so the result does not depend on the
    thread count.
    """
    options = options or DirectOptions()
    points, lights, emitters = receivers.points, sources.lights, sources.emitters
    progress, cancelled = options.progress, options.cancelled
    n = len(points)
    result = np.zeros((n, 3), np.float32)
    sun_visibility = sources.sun_visibility or {}
    jobs = [(light, 1 if id(light) in sun_visibility else light_sample_count(light, settings)) for light in lights]
    if emitters is not None and len(emitters):
        jobs.append((emitters, max(1, settings.emissive_samples)))
    if n == 0 or not jobs:
        return result
    # Chunks small enough that a light's whole sample batch stays near RAYS_PER_BATCH rays.
    most = max(s for _, s in jobs)
    chunk = int(np.clip(RAYS_PER_BATCH // most, 256, TEXELS_PER_CHUNK))
    starts = list(range(0, n, chunk))
    seeds = rng.integers(0, 2**63 - 1, size=len(starts))
    todo = _chunks_of_part(len(starts), options.part)
    work = DirectWork(tracer, points, receivers.normals, receivers.geometric_normals, jobs, emitters,
                      sun_visibility, receivers.footprint, options.pick_lights)
    total_work = max(sum(s for _, s in jobs) * sum(min(chunk, n - starts[k]) for k in todo), 1)
    done = [0]
    lock = threading.Lock()
    stop = [False]

    def run(j):
        k = todo[j]
        if stop[0] or (cancelled is not None and cancelled()):
            stop[0] = True
            return
        rows = slice(starts[k], min(starts[k] + chunk, n))
        result[rows] = work.chunk(rows, np.random.default_rng(seeds[k]))
        with lock:
            done[0] += (rows.stop - rows.start) * sum(s for _, s in jobs)
            if progress is not None:
                progress(done[0] / total_work)

    run_chunks(run, len(todo), getattr(tracer, "threads", 1))
    if stop[0]:
        return None
    return result


def _chunks_of_part(chunks: int, part) -> list[int]:
    """The chunk indices a DirectOptions.part lights: all, or the task-th of ``tasks`` runs."""
    if part is None:
        return list(range(chunks))
    task, tasks = part
    if tasks <= 0:
        return []
    return [k for k in range(chunks) if k * tasks // chunks == task]


@dataclass
class ChunkPoints:
    """One chunk of direct_light's texels: rows (a slice of them), points p and normals nrm
    (m, 3) float64, ray origins lifted off the surface (float64 and float32), float32 normals,
    and slack (m,) metres, how far the texels' footprints reach from their points (or None)."""

    rows: slice
    p: np.ndarray
    nrm: np.ndarray
    origin: np.ndarray
    origin32: np.ndarray
    nrm32: np.ndarray
    slack: np.ndarray | None

    def __len__(self):
        return len(self.p)


@dataclass
class DirectWork:
    """What one direct_light call lights, as its chunks read it: the tracer, the texels
    (points, normals, geometric_normals, footprint), jobs [(light or the emitters, samples per
    texel)], suns' shadow-map visibility and pick_lights (direct_light's arguments)."""

    tracer: object
    points: np.ndarray
    normals: np.ndarray
    geometric_normals: np.ndarray
    jobs: list
    emitters: EmitterSet | None
    sun_visibility: dict
    footprint: object
    pick_lights: float | None

    def chunk(self, rows: slice, rng) -> np.ndarray:
        """E / pi (m, 3) float32 at the texels ``rows``; rng: the chunk's own random stream."""
        at = self.chunk_points(rows)
        total = np.zeros((len(at), 3), np.float64)
        chance = self.pick_chances(at)
        for light, samples in self.jobs:
            if id(light) in self.sun_visibility:
                to_sun = -np.asarray(light.direction, np.float64)
                cos_r = np.clip(at.nrm @ to_sun, 0, None) * self.sun_visibility[id(light)][rows]
                total += cos_r[:, None] * np.asarray(light.power, np.float64)[None]
                continue
            self.add_light(total, at, rng, light, samples, chance)
        return (total * INV_PI).astype(np.float32)

    def chunk_points(self, rows: slice) -> ChunkPoints:
        p = np.asarray(self.points[rows], np.float64)
        nrm = np.asarray(self.normals[rows], np.float64)
        lift = self.tracer.offset(p)[:, None].astype(np.float64)
        origin = p + self.geometric_normals[rows] * lift
        slack = None
        if self.footprint is not None:
            step = self.footprint.step[rows].astype(np.float64)
            slack = 0.5 * (np.linalg.norm(step[:, 0], axis=1) + np.linalg.norm(step[:, 1], axis=1))
            slack += np.linalg.norm(self.footprint.shift[rows], axis=1)
        return ChunkPoints(rows, p, nrm, origin, origin.astype(np.float32), nrm.astype(np.float32), slack)

    def pick_chances(self, at: ChunkPoints):
        """{id(light): (m,) chance it is traced at each point} with pick_lights, else None."""
        if self.pick_lights is None:
            return None
        picked = [light for light, samples in self.jobs
                  if light is not self.emitters and id(light) not in self.sun_visibility and samples < ADAPTIVE_FROM]
        if len(picked) <= self.pick_lights:
            return None
        share = np.stack([_light_share(light, at.origin, at.nrm) for light in picked])
        share /= np.maximum(share.sum(axis=0), TINY)
        return {id(light): np.clip(self.pick_lights * share[j], PICK_FLOOR, 1.0) for j, light in enumerate(picked)}

    def positions(self, at: ChunkPoints, rng, index, samples, rotation=None, first=0):
        """Sample positions of the chunk's texels ``index`` (local rows, or a slice of all), or
        their sample points alone for a hard light or without footprints: samples
        first..samples - 1 of the footprint sequence, Cranley-Patterson rotated per texel by
        ``rotation`` (count, 2) (drawn here if None)."""
        points = at.origin32[index]
        if not (self.footprint is not None and samples > 1):
            return points
        if rotation is None:
            count = len(at) if isinstance(index, slice) else len(index)
            rotation = rng.random((count, 2), np.float32)
        at_steps = (np.arange(first, samples, dtype=np.float32) + 0.5)[:, None] * np.asarray(
            FOOTPRINT_SEQUENCE, np.float32)
        v = np.mod(rotation[None] + at_steps[:, None, :], np.float32(1.0))
        return self.footprint.sample(np.arange(at.rows.start, at.rows.stop)[index], points, v)

    def reached(self, at: ChunkPoints, rng, light, chance):
        """The texels a light samples: (index, weight), index a slice or local rows, weight
        1 / the chance a picked light is traced at each texel (None: not picked); None where
        the light reaches no texel (its rays would all be inactive)."""
        if light is self.emitters:
            return slice(None), None
        weight = None
        reach = may_reach(light, at.origin, at.nrm, at.slack)
        if chance is not None and id(light) in chance:
            p_light = chance[id(light)]
            reach &= rng.random(len(at)) < p_light
            weight = 1.0 / p_light
        reach = np.nonzero(reach)[0]
        if not len(reach):
            return None
        return (slice(None) if len(reach) == len(at) else reach), weight

    def sample_sequence(self, rng, light, count, samples):
        """(u (S, count, 2), pick (S, count) or None): the R2 sequence, Cranley-Patterson rotated
        per texel, and for the emitters which triangle each sample takes."""
        rotation = rng.random((count, 2), np.float32)
        steps = ((np.arange(samples, dtype=np.float32) + 0.5)[:, None] * np.asarray(R2, np.float32))
        u = np.mod(rotation[None] + steps[:, None, :], np.float32(1.0))
        if light is not self.emitters:
            return u, None
        # Which emissive triangle each sample takes: a van der Corput sequence, rotated per
        # texel, so the adaptive rays' first share picks the triangles in proportion.
        pick = (np.mod(rng.random(count, np.float32)[None] + radical_inverse(samples)[:, None], 1.0)
                .astype(np.float32))
        emitters = self.emitters
        if len(emitters) <= RANKED_TRIANGLES:  # the k-th sample on a triangle takes R2's point k
            chosen = emitters.triangle(pick)[..., None]
            seen = np.cumsum(chosen == np.arange(len(emitters)), axis=0, dtype=np.int32)
            rank = np.take_along_axis(seen, chosen, axis=2).astype(np.float32) - np.float32(0.5)
            u = np.mod(rotation[None] + rank * np.asarray(R2, np.float32), np.float32(1.0))
        return u, pick

    def add_light(self, total, at: ChunkPoints, rng, light, samples, chance):
        """Add one light's (or the emitters') irradiance at the chunk's texels to ``total`` (m, 3)."""
        reached = self.reached(at, rng, light, chance)
        if reached is None:
            return
        index, weight = reached
        count = len(at) if isinstance(index, slice) else len(index)
        u, pick = self.sample_sequence(rng, light, count, samples)
        local = np.arange(len(at))[index]
        analytic = unshadowed(light, at.p[local], at.nrm[local], None if at.slack is None else at.slack[local],
                              samples)
        batch = LightBatch(self, at, light, u, pick, local, analytic)
        if samples >= ADAPTIVE_FROM:
            total[local] += self.adaptive(batch, rng, count, samples)
            return
        value = batch.mean(self.positions(at, rng, index, samples), None, 0, samples)
        if weight is not None:
            value = value * weight[local][:, None]
        total[local] += value

    def adaptive(self, batch: LightBatch, rng, count, samples):
        """A first share of the samples; the rest only where its mean is not yet within
        ADAPTIVE_ERROR (penumbrae, large lights near the texel), the same sequence as all
        samples at once would take."""
        at, local = batch.at, batch.local
        first = samples // ADAPTIVE_SHARE
        turn = rng.random((count, 2), np.float32)
        value, error = batch.mean_and_error(self.positions(at, rng, local, first, turn), None, 0, first)
        more = np.flatnonzero(error > ADAPTIVE_ERROR)
        if len(more):
            start = self.positions(at, rng, local[more], samples, turn[more], first)
            rest = batch.mean(start, more, first, samples)
            value[more] = (first * value[more] + (samples - first) * rest) / samples
        return value


@dataclass
class LightBatch:
    """One light's (or the emitters') samples at a chunk's texels ``local``: u (S, count, 2),
    pick (S, count) for the emitters, and the closed-form unshadowed irradiance (or None)."""

    work: DirectWork
    at: ChunkPoints
    light: object
    u: np.ndarray
    pick: np.ndarray | None
    local: np.ndarray
    analytic: np.ndarray | None

    def samples(self, start, rows, first, stop) -> ShadowSamples:
        """Samples first..stop - 1 at the texels ``rows`` (None: all) from ``start``."""
        rows = slice(None) if rows is None else rows
        work, nrm = self.work, self.at.nrm32[self.local[rows]]
        exact = None if self.analytic is None else self.analytic[rows]
        if self.light is work.emitters:
            return _emitter_samples(work.tracer, start, nrm, work.emitters, self.u[first:stop, rows],
                                    self.pick[first:stop, rows], exact)
        return _light_samples(work.tracer, start, nrm, self.light, self.u[first:stop, rows], exact)

    def mean(self, start, rows, first, stop) -> np.ndarray:
        """Mean irradiance (m, 3) W/m^2 over samples first..stop - 1 (``samples``)."""
        return self.samples(start, rows, first, stop).mean()

    def mean_and_error(self, start, rows, first, stop):
        """The mean and its relative standard error (m,) over samples first..stop - 1."""
        return self.samples(start, rows, first, stop).mean_and_error()


def _light_share(light: LightSnapshot, origin: np.ndarray, nrm: np.ndarray) -> np.ndarray:
    """(m,) a cheap unshadowed irradiance of ``light`` at each point, W/m^2, for picking lights:
    the light as a point of its power (an area light one-sided, a spot without its cone)."""
    power = float(np.mean(light.power))
    if light.kind == "SUN":
        return power * np.maximum(nrm @ -np.asarray(light.direction, np.float64), 0.01)
    to_light = np.asarray(light.position, np.float64)[None] - origin
    d2 = np.einsum("mk,mk->m", to_light, to_light, optimize=True)
    cos = np.einsum("mk,mk->m", nrm, to_light, optimize=True) / np.sqrt(np.maximum(d2, TINY))
    if light.kind == "AREA":
        area = light.size_u * light.size_v
        facing = -(to_light @ np.asarray(light.direction, np.float64)) / np.sqrt(np.maximum(d2, TINY))
        facing = np.maximum(facing, 0.01)
        return power / np.pi * np.maximum(cos, 0.01) * facing / np.maximum(d2, area)
    return power / (4 * np.pi) * np.maximum(cos, 0.01) / np.maximum(d2, light.radius ** 2 + 1e-12)


def may_reach(light: LightSnapshot, origin: np.ndarray, nrm: np.ndarray, slack=None) -> np.ndarray:
    """(m,) bool, conservative: False only where no sample of the light can light the texel.

    A light wholly below a texel's horizon, a texel behind an area light's
    plane (one-sided), or outside a spot's cone widened by the sphere's
    angular radius gets nothing.  slack: (m,) metres the texel's samples may lie
    from ``origin`` (its footprint), or None.
    """
    if light.kind == "SUN":
        to_sun = -np.asarray(light.direction, np.float64)
        return nrm @ to_sun > -np.sin(0.5 * light.sun_angle) - 1e-6
    slack = 0.0 if slack is None else slack
    centre = np.asarray(light.position, np.float64)
    to_light = centre[None] - origin
    if light.kind == "AREA":
        bound = 0.5 * np.hypot(light.size_u, light.size_v)
        in_front = (origin - centre[None]) @ np.asarray(light.direction, np.float64) > -slack
        return in_front & (np.einsum("mk,mk->m", nrm, to_light, optimize=True) > -bound - slack)
    reach = np.einsum("mk,mk->m", nrm, to_light, optimize=True) > -light.radius - slack - 1e-9
    if light.kind == "SPOT" and light.spot_size < np.pi:
        dist = np.maximum(np.linalg.norm(to_light, axis=1), 1e-30)
        widen = np.arcsin(np.clip((light.radius + slack) / dist, 0, 1))
        cos_a = (-to_light @ np.asarray(light.direction, np.float64)) / dist
        reach &= (dist <= light.radius + slack) | (cos_a >= np.cos(np.minimum(0.5 * light.spot_size + widen, np.pi)))
    return reach


def _visible(tracer, origin, d, distance, active, casts=True):
    """(S, m) bool: active rays from origin (m, 3) or (S, m, 3) along d (S, m, 3) that reach ``distance``.

    Inactive rays get tfar 0, which embree skips.
    """
    if not casts:
        return active
    samples = d.shape[0]
    o = np.broadcast_to(origin, d.shape).reshape(-1, 3)
    far = np.where(active, distance, np.float32(0)).astype(np.float32).reshape(-1)
    blocked = tracer.occluded(o, d.reshape(-1, 3), far, serial=True).reshape(samples, -1)
    return active & ~blocked


def _relative_error(per_sample: np.ndarray) -> np.ndarray:
    """Relative standard error of the mean over S samples, (m,) from (S, m); 0 where the mean is 0."""
    mean = per_sample.mean(axis=0)
    error = per_sample.std(axis=0) / np.sqrt(len(per_sample))
    return np.where(mean > 0, error / np.maximum(mean, TINY), 0.0)


@dataclass
class ShadowSamples:
    """S shadow samples per texel of one light: value (S, m) float64 visible contributions, to
    be scaled by scale (3,) or (1, 3) W/(m^2 sr) (a light), or value (S, m, 3) irradiance (the
    emitters, scale None).  Where the closed form analytic (m, 3) is finite, the samples'
    unshadowed contributions unlit (S, m, C) and visibility lit (S, m) give its shadowed
    fraction instead (Heitz, Hill & McGuire 2018)."""

    value: np.ndarray
    scale: np.ndarray | None
    analytic: np.ndarray | None = None
    unlit: np.ndarray | None = None
    lit: np.ndarray | None = None

    def _plain_mean(self) -> np.ndarray:
        mean = self.value.mean(axis=0)
        return mean if self.scale is None else mean[:, None] * self.scale

    def _exact_rows(self):
        if self.analytic is None:
            return None
        rows = np.flatnonzero(np.isfinite(self.analytic[:, 0]))
        return rows if len(rows) else None

    def mean(self) -> np.ndarray:
        """Mean irradiance over the samples, (m, 3) W/m^2."""
        value = self._plain_mean()
        rows = self._exact_rows()
        if rows is not None:
            value[rows] = self.analytic[rows] * _shadowed_fraction(self.unlit[:, rows], self.lit[:, rows])
        return value

    def mean_and_error(self):
        """The mean (m, 3) W/m^2 and its relative standard error (m,) (0 where every sample gave 0)."""
        mean = self._plain_mean()
        error = _relative_error(self.value if self.scale is not None else self.value.sum(axis=2))
        rows = self._exact_rows()
        if rows is not None:
            fraction, fraction_error = _shadowed_fraction_and_error(self.unlit[:, rows], self.lit[:, rows])
            mean[rows], error[rows] = self.analytic[rows] * fraction, fraction_error
        return mean, error


def _light_samples(tracer, origin, nrm, light: LightSnapshot, u, analytic=None) -> ShadowSamples:
    """S samples per texel of a light's irradiance.

    origin: (m, 3) float32, or (S, m, 3) one per sample.  nrm: (m, 3) float32.
    u: (S, m, 2) float32.  analytic: ``unshadowed``'s (m, 3) irradiance or None; where it
    is finite, the samples estimate its shadowed fraction instead.
    """
    if light.kind == "SUN":
        return _sun_samples(tracer, origin, nrm, light, u)
    if light.kind in ("POINT", "SPOT"):
        return _point_samples(tracer, origin, nrm, light, u, analytic)
    return _area_samples(tracer, origin, nrm, light, u, analytic)


def _sun_samples(tracer, origin, nrm, light: LightSnapshot, u) -> ShadowSamples:
    """A sun's samples: its direction, or uniform directions in its disc's cone (solid-angle pdf,
    PBRT 3rd ed. 13.6)."""
    f32 = np.float32
    to_sun = -np.asarray(light.direction, np.float32)
    if light.sun_angle > 0:
        t, b = orthonormal_basis(to_sun[None].astype(np.float64))
        d = sample_cone(to_sun, f32(np.cos(0.5 * light.sun_angle)), u,
                        basis=(t[0].astype(f32), b[0].astype(f32)))
    else:
        d = np.broadcast_to(to_sun, u.shape[:-1] + (3,))
    cos_r = np.einsum("smk,mk->sm", d, nrm, optimize=True)
    lit = _visible(tracer, origin, d, f32(3e38), cos_r > 0, light.casts_shadows)
    return ShadowSamples(np.where(lit, cos_r, 0).astype(np.float64), np.asarray(light.power, np.float64)[None])


def _point_samples(tracer, origin, nrm, light: LightSnapshot, u, analytic=None) -> ShadowSamples:
    """A point or spot light's samples: its centre, its sphere's cone of directions (PBRT 3rd ed.
    14.2), or (Soft Falloff) its disk facing the point, sampled by area (Shirley & Chiu's map)."""
    f32 = np.float32
    power = np.asarray(light.power, np.float64)
    o = origin if origin.ndim == 3 else origin[None]  # (1 or S, m, 3)
    centre = np.asarray(light.position, np.float32)
    to_light = centre - o
    dist = np.sqrt(np.einsum("...k,...k->...", to_light, to_light, optimize=True))
    axis = to_light / np.maximum(dist, f32(1e-30))[..., None]
    r = f32(light.radius)
    if r > 0:
        t, b = orthonormal_basis(axis.reshape(-1, 3).astype(np.float64))
        t, b = t.astype(f32).reshape(axis.shape), b.astype(f32).reshape(axis.shape)
    if r > 0 and light.soft_falloff and light.kind == "POINT":
        # Cycles' Soft Falloff (intern/cycles/kernel/light/point.h): a Lambertian disk of
        # radius r facing the shading point, of the sphere's radiance P / (4 pi^2 r^2),
        # sampled uniformly by area.
        dx, dy = concentric_disk(u)
        x = centre + r * (t * dx[..., None] + b * dy[..., None])
        to_x = x - o
        t_hit = np.sqrt(np.einsum("smk,smk->sm", to_x, to_x, optimize=True))
        d = to_x / np.maximum(t_hit, f32(1e-30))[..., None]
        cos_d = np.einsum("smk,smk->sm", d, np.broadcast_to(axis, d.shape), optimize=True)
        radiance = power / (4 * np.pi**2 * float(r) ** 2)
        solid = (np.pi * float(r) ** 2) * np.clip(cos_d, 0, None).astype(np.float64) / np.maximum(
            t_hit.astype(np.float64) ** 2, TINY)
    elif r > 0:
        dist_c = np.maximum(dist, r * f32(1.0001))
        sin_max = r / dist_c
        cos_max = np.sqrt(np.clip(1 - sin_max * sin_max, 0, None))
        d = sample_cone(axis, cos_max, u, basis=(t, b))
        along = np.einsum("...k,...k->...", d, axis, optimize=True) * dist_c
        t_hit = along - np.sqrt(np.clip(along * along - dist_c * dist_c + r * r, 0, None))
        radiance = power / (4 * np.pi**2 * float(r) ** 2)
        solid = 2 * np.pi * (1 - cos_max.astype(np.float64))  # solid angle, (1 or S, m)
    else:
        d = np.broadcast_to(axis, u.shape[:-1] + (3,))
        t_hit = np.broadcast_to(dist, u.shape[:-1])
        radiance = power / (4 * np.pi)
        solid = 1.0 / np.maximum(dist.astype(np.float64) ** 2, TINY)
    cos_r = np.einsum("smk,mk->sm", d, nrm, optimize=True)
    factor = np.where(cos_r > 0, cos_r, 0).astype(np.float64) * solid
    if light.kind == "SPOT":
        factor = factor * spot_attenuation(light, -d.reshape(-1, 3)).reshape(factor.shape)
    lit = _visible(tracer, origin, d, t_hit * f32(1 - 1e-5), factor > 0, light.casts_shadows)
    return ShadowSamples(np.broadcast_to(np.where(lit, factor, 0), lit.shape), radiance[None], analytic,
                         np.broadcast_to(factor, lit.shape)[..., None], lit)


def _area_samples(tracer, origin, nrm, light: LightSnapshot, u, analytic=None) -> ShadowSamples:
    """An area light's samples, uniform by area (area pdf, PBRT 3rd ed. 14.2): one-sided,
    emitting along its direction (Cycles' intern/cycles/kernel/light/area.h)."""
    f32 = np.float32
    o = origin if origin.ndim == 3 else origin[None]  # (1 or S, m, 3)
    x = sample_area_light(light, u)
    to_light = x - o
    dist2 = np.einsum("smk,smk->sm", to_light, to_light, optimize=True)
    dist = np.sqrt(dist2)
    d = to_light / np.maximum(dist, f32(1e-30))[..., None]
    cos_r = np.einsum("smk,mk->sm", d, nrm, optimize=True)
    cos_l = -(d @ np.asarray(light.direction, np.float32))
    active = (cos_r > 0) & (cos_l > 0)
    lit = _visible(tracer, origin, d, dist * f32(1 - 1e-5), active, light.casts_shadows)
    unlit = np.where(active, cos_r * cos_l / np.maximum(dist2, f32(1e-30)), 0).astype(np.float64)
    unlit = unlit * spread_attenuation(light, np.clip(cos_l, 0, 1).astype(np.float64))
    return ShadowSamples(np.where(lit, unlit, 0.0) * light_area(light), area_light_radiance(light)[None], analytic,
                         unlit[..., None], lit)


def _emitter_samples(tracer, origin, nrm, emitters: EmitterSet, u, pick, analytic=None) -> ShadowSamples:
    """S samples per texel of the emissive triangles' irradiance, u (S, m, 2), pick (S, m).

    origin: (m, 3), or (S, m, 3) one per sample.  analytic: as ``_light_samples``'.

    Where the irradiance has no closed form here, emitters in the tracer are sampled two
    ways, combined by Veach's power heuristic (Veach & Guibas 1995): points on the emitters
    by area, and cosine-weighted hemisphere rays that hit them.  Area sampling alone misses
    the bright patch of an emitter a texel almost touches (a lamp flush under a ceiling);
    the hemisphere rays catch it.
    """
    x, ln, radiance, pdf, _ = emitters.sample(u, pick)
    to_light = x - (origin if origin.ndim == 3 else origin[None])
    dist2 = np.einsum("smk,smk->sm", to_light, to_light, optimize=True)
    dist = np.sqrt(dist2)
    d = to_light / np.maximum(dist, np.float32(1e-30))[..., None]
    cos_r = np.einsum("smk,mk->sm", d, nrm, optimize=True)
    cos_l = np.abs(np.einsum("smk,smk->sm", ln.astype(np.float32), d, optimize=True))
    active = (cos_r > 0) & (cos_l > 0) & (dist > 0)
    # Stop short of the emitter so it does not shadow itself.
    stop = dist - 2 * tracer.offset(x.reshape(-1, 3)).reshape(dist.shape)
    lit = _visible(tracer, origin, d, np.maximum(stop, 0), active)
    unlit = np.where(active, cos_r * cos_l, 0).astype(np.float64) / np.maximum(dist2 * pdf, TINY)
    per_sample = np.where(lit, unlit, 0.0)[..., None] * radiance
    plain = (np.arange(len(nrm)) if analytic is None else np.flatnonzero(~np.isfinite(analytic[:, 0])))
    if emitters.traced and len(plain):
        # Power heuristic weight of the area strategy, both pdfs per solid angle.
        p_light = pdf[:, plain] * dist2[:, plain] / np.maximum(cos_l[:, plain], 1e-12)
        p_cos = np.clip(cos_r[:, plain], 0, None) / np.pi
        at = origin[:, plain] if origin.ndim == 3 else origin[plain]
        per_sample[:, plain] = (per_sample[:, plain] * _power_weight(p_light, p_cos)[..., None]
                                + _hemisphere_hits(tracer, at, nrm[plain], emitters, u[:, plain]))
    return ShadowSamples(per_sample, None, analytic, unlit[..., None] * radiance, lit)


def _power_weight(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Veach's power heuristic (beta 2) of the strategy with pdf p against the one with q."""
    ratio = np.divide(q, p, out=np.full(np.shape(p), np.inf), where=p > 0)
    return 1.0 / (1.0 + ratio * ratio)


def _hemisphere_hits(tracer, origin, nrm, emitters: EmitterSet, u):
    """The cosine-weighted hemisphere strategy's MIS-weighted radiance, (S, m, 3) W/m^2 per
    sample: rays from origin ((m, 3) or (S, m, 3)) on a shifted copy of u (S, m, 2) that hit
    an emitter bring pi L times their power heuristic weight."""
    v = np.mod(u + np.asarray([0.5, 0.5], u.dtype), 1.0)  # a second, shifted sample set
    r = np.sqrt(v[..., 0])
    phi = (2 * np.pi) * v[..., 1]
    t_axis, b_axis = orthonormal_basis(nrm.astype(np.float64))
    z = np.sqrt(np.clip(1 - v[..., 0], 0, None))
    w = (t_axis.astype(np.float32)[None] * (r * np.cos(phi))[..., None]
         + b_axis.astype(np.float32)[None] * (r * np.sin(phi))[..., None] + nrm[None] * z[..., None])
    samples = w.shape[0]
    out = np.zeros(w.shape[:2] + (3,))
    o = np.broadcast_to(origin, w.shape).reshape(-1, 3)
    t_hit, prim = tracer.intersect(o, w.reshape(-1, 3), None, serial=True)
    index = emitters.of_primitive(prim, len(tracer.triangles)).reshape(samples, -1)
    hit = index >= 0
    if np.any(hit):
        k = np.maximum(index, 0)
        cos_e = np.abs(np.einsum("smk,smk->sm", emitters.normal[k].astype(np.float32), w, optimize=True))
        t2 = t_hit.reshape(samples, -1).astype(np.float64) ** 2
        p_light = emitters.area_pdf(k) * t2 / np.maximum(cos_e, 1e-12)
        p_cos = z.astype(np.float64) / np.pi  # cos / pi for the sampled direction
        out = np.where(hit, np.pi * _power_weight(p_cos, p_light), 0.0)[..., None] * emitters.radiance[k]
    return out
