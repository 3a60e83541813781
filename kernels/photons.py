"""Photon emission from every light type and diffuse photon tracing (Jensen 2001).

Flux follows what Cycles' lights imply (REFERENCES.md, "Cycles conventions"),
so photon irradiance is in the same W/m^2 as the direct pass:

- point, power P: flux P, isotropic from its centre (a sphere light of uniform
  radiance has isotropic intensity P / (4 pi); emitting from the centre keeps
  photons out of walls the sphere touches);
- spot: intensity P / (4 pi) times Cycles' smoothstep cone, so flux
  P / 2 * integral of the attenuation over cos(angle);
- sun, strength S (W/m^2): S times the area of a disc that covers the scene's
  bounding sphere, perpendicular to the sun;
- area light: radiance L from its front (direct.area_light_radiance), flux
  L A * integral of spread attenuation * cos over the hemisphere (pi L A = P
  without spread; Cycles' spread preserves it);
- emissive triangles, radiance L, area A: pi L A from each of both sides.

Directions within each light are importance sampled from tabulated inverse
CDFs, so every photon of one light carries the same flux.  Photon counts are
allocated to lights by the flux that reaches the scene (probed with a few rays
per light), so a light that reaches no surface gets none.

Bounce convention (``trace_photons``): a stored photon's ``bounce`` is the
number of diffuse reflections before the hit that stored it; bounce 0 is
direct light.  Irradiance from photons of bounce 1..N at a point is that
point's N-bounce indirect light.  A final gather adds one reflection at the
gather ray's hit, so the map it looks up must hold bounces 0..N-1, or
1..N-1 where direct light at the hits is computed exactly (indirect.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import direct
from .numerics import TINY
from .raytrace import ray_offset
from .texels import orthonormal_basis

PHOTONS_PER_CHUNK = 1 << 18
TABLE_SIZE = 4097


def cosine_directions(normals: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Cosine-distributed unit directions about unit ``normals`` (N, 3); u (N, 2) in [0, 1): (N, 3)."""
    return cosine_fans(normals, u[:, None, :])[:, 0]


def cosine_fans(normals: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Cosine-distributed unit directions, R per point, about unit ``normals`` (N, 3):
    u (N, R, 2) in [0, 1) -> (N, R, 3); one tangent frame per point, not per ray.  Malley's
    method on Shirley & Chiu's concentric disk, which keeps a stratified u stratified (the
    polar map r = sqrt(u0) stretches it: the Cornell box's preview read 0.0165 with it against
    0.0146, four seeds; the other bench scenes the same within 1.5%)."""
    t, b = orthonormal_basis(normals)
    x, y = direct.concentric_disk(u)
    local = np.stack([x, y, np.sqrt(np.clip(1.0 - x * x - y * y, 0.0, None))], axis=-1)  # in the frame (t, b, n)
    return np.matmul(local, np.stack([t, b, np.asarray(normals, np.float64)], axis=1))


def _directions_about(axis: np.ndarray, cos_t: np.ndarray, phi: np.ndarray) -> np.ndarray:
    axis = np.broadcast_to(np.asarray(axis, np.float64), (len(cos_t), 3))
    t, b = orthonormal_basis(np.ascontiguousarray(axis))
    sin_t = np.sqrt(np.clip(1.0 - cos_t * cos_t, 0.0, None))
    return (t * (sin_t * np.cos(phi))[:, None] + b * (sin_t * np.sin(phi))[:, None] + axis * cos_t[:, None])


def _table(density, lo: float, hi: float):
    """Tabulated 1D density on [lo, hi]: (grid, normalised CDF, integral)."""
    x = np.linspace(lo, hi, TABLE_SIZE)
    f = np.clip(density(x), 0.0, None)
    steps = 0.5 * (f[1:] + f[:-1]) * np.diff(x)
    cdf = np.concatenate([[0.0], np.cumsum(steps)])
    total = float(cdf[-1])
    return x, cdf / total if total > 0 else cdf, total


def _sample_table(table, u: np.ndarray) -> np.ndarray:
    x, cdf, total = table
    if total <= 0:
        return np.full(len(u), x[-1])
    return np.interp(u, cdf, x)


def _spot_table(light):
    """Spot attenuation over c = cos(angle to the axis): uniform solid angle is uniform in c."""
    cos_half = float(np.cos(0.5 * min(light.spot_size, np.pi)))
    axis = np.asarray(light.direction, np.float64)

    def attenuation(c):
        return direct.spot_attenuation(light, _directions_about(axis, c, np.zeros(len(c))))

    return _table(attenuation, cos_half, 1.0)


def _area_table(light):
    """Spread attenuation x cos(theta) sin(theta) over theta, the emitted flux per d(theta) d(phi) / L A."""
    top = min(0.5 * max(light.spread, 1e-4), 0.5 * np.pi)

    def density(theta):
        c = np.cos(theta)
        return direct.spread_attenuation(light, np.clip(c, 0, 1)) * c * np.sin(theta)

    return _table(density, 0.0, top)


def bounding_sphere(scene_bounds):
    """Centre (3,) and radius (metres) of the sphere around (lo (3,), hi (3,))."""
    lo, hi = (np.asarray(b, np.float64) for b in scene_bounds)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    return centre, max(radius * 1.001, 1e-9 * max(float(np.abs(centre).max()), 1e-3))


def source_flux(source, scene_bounds) -> np.ndarray:
    """Flux (3,) W that one light or an EmitterSet sends out, in Cycles' units.  A source with
    its own ``photon_flux`` / ``sample_photons`` (the sky, kernels/skylight.py) answers itself."""
    if hasattr(source, "photon_flux"):
        return np.asarray(source.photon_flux(scene_bounds), np.float64)
    if isinstance(source, direct.EmitterSet):
        return 2 * np.pi * (source.radiance * source.area[:, None]).sum(axis=0)
    light = source
    power = np.asarray(light.power, np.float64)
    if light.kind == "POINT":
        return power.copy()
    if light.kind == "SPOT":
        return power * 0.5 * _spot_table(light)[2]
    if light.kind == "SUN":
        _, radius = bounding_sphere(scene_bounds)
        return power * np.pi * radius * radius
    return direct.area_light_radiance(light) * direct.light_area(light) * 2 * np.pi * _area_table(light)[2]


def sample_source(source, n: int, rng, scene_bounds):
    """n photons of one source: origins (n, 3), unit directions (n, 3), flux (n, 3) W each."""
    if hasattr(source, "sample_photons"):
        return source.sample_photons(n, rng, scene_bounds)
    u = rng.random((n, 2))
    total = source_flux(source, scene_bounds)
    lo, hi = (np.asarray(b, np.float64) for b in scene_bounds)
    extent = float(np.linalg.norm(hi - lo))
    if isinstance(source, direct.EmitterSet):
        points, normals, radiance, pdf, _ = source.sample(u, rng.random(n))
        side = np.where(rng.random(n) < 0.5, 1.0, -1.0)[:, None]
        up = normals * side
        d = cosine_directions(up, rng.random((n, 2)))
        # Both sides, cosine-weighted: flux per photon 2 pi L / pdf_area / n.
        flux = 2 * np.pi * radiance / np.maximum(pdf, TINY)[:, None] / n
        origins = points + up * ray_offset(points, extent)[:, None]
        return origins, d, flux
    light = source
    flux = np.broadcast_to(total / max(n, 1), (n, 3)).copy()
    phi = 2 * np.pi * u[:, 1]
    if light.kind == "POINT":
        d = _directions_about(np.array([0.0, 0.0, 1.0]), 1.0 - 2.0 * u[:, 0], phi)
        origins = np.broadcast_to(np.asarray(light.position, np.float64), (n, 3)).copy()
    elif light.kind == "SPOT":
        d = _directions_about(light.direction, _sample_table(_spot_table(light), u[:, 0]), phi)
        origins = np.broadcast_to(np.asarray(light.position, np.float64), (n, 3)).copy()
    elif light.kind == "SUN":
        centre, radius = bounding_sphere(scene_bounds)
        axis = np.asarray(light.direction, np.float64)
        axis = axis / np.linalg.norm(axis)
        t, b = orthonormal_basis(axis[None])
        r = radius * np.sqrt(u[:, 0])
        origins = (centre - 2 * radius * axis)[None] + t * (r * np.cos(phi))[:, None] + b * (r * np.sin(phi))[:, None]
        d = np.broadcast_to(axis, (n, 3)).copy()
        if light.sun_angle > 0:
            d = direct.sample_cone(d, np.full(n, np.cos(0.5 * light.sun_angle)), rng.random((n, 2)))
    else:
        theta = _sample_table(_area_table(light), u[:, 0])
        d = _directions_about(light.direction, np.cos(theta), phi)
        origins = direct.sample_area_light(light, rng.random((n, 2)))
    return origins, d, flux


@dataclass
class Emission:
    """Photons leaving the lights.

    origins, directions: (P, 3) float64 world, metres / unit.  flux: (P, 3) W per photon.
    source: (P,) index into ``sources``.  sources: the lights (and EmitterSet) that emit.
    emitted: (S, 3) W each source sends out.  counts: (S,) photons per source.
    reach: (S,) fraction of probe photons that hit a surface.  skipped: sources given no
    photons because none of their probes hit anything.  probe_rays: rays spent probing.
    """

    origins: np.ndarray
    directions: np.ndarray
    flux: np.ndarray
    source: np.ndarray
    sources: list
    emitted: np.ndarray
    counts: np.ndarray
    reach: np.ndarray
    skipped: list = field(default_factory=list)
    probe_rays: int = 0


def emit_photons(lights, emitters, count: int, rng, scene_bounds, tracer=None, probes: int = 256) -> Emission:
    """About ``count`` photons from every light and emissive triangle, allocated by flux.

    scene_bounds: (lo (3,), hi (3,)) metres, where the sun's disc must reach.
    With a ``tracer``, ``probes`` photons per source are traced first: sources whose
    probes all miss get no photons, and the rest are allocated by flux x hit fraction.
    Allocation is systematic (one uniform offset), so the total is exactly ``count``
    and each source's share is within one photon of its expectation; each photon carries
    its source's flux / its photon count, so emitted power is exact.
    """
    sources = [l for l in lights if np.max(l.power) > 0]
    if emitters is not None and len(emitters) and emitters.power > 0:
        sources.append(emitters)
    s = len(sources)
    emitted = np.array([source_flux(src, scene_bounds) for src in sources]).reshape(s, 3)
    reach = np.ones(s)
    probe_rays = 0
    if tracer is not None and s:
        for i, src in enumerate(sources):
            o, d, _ = sample_source(src, probes, rng, scene_bounds)
            _, prim = tracer.intersect(o, d)
            reach[i] = float(np.mean(prim >= 0))
            probe_rays += probes
    weight = np.clip(emitted.mean(axis=1), 0, None) * reach
    skipped = [sources[i] for i in range(s) if reach[i] == 0]
    counts = np.zeros(s, np.int64)
    if count > 0 and weight.sum() > 0:
        edges = np.floor(np.concatenate([[0.0], np.cumsum(weight)]) / weight.sum() * count + rng.random())
        counts = np.diff(edges).astype(np.int64)
    blocks = []
    for i, src in enumerate(sources):
        if counts[i]:
            o, d, f = sample_source(src, int(counts[i]), rng, scene_bounds)
            blocks.append((o, d, f, np.full(counts[i], i)))
    if blocks:
        origins, dirs, flux, source = (np.concatenate(x) for x in zip(*blocks))
    else:
        origins, dirs, flux, source = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
    return Emission(origins, dirs, flux, source, sources, emitted, counts, reach, skipped, probe_rays)


@dataclass
class PhotonMap:
    """Photons stored at diffuse hits.

    positions: (M, 3) float64 world, metres (float64: 10 km scenes, millimetre nodes).
    directions: (M, 3) float32 unit, towards where the photon came from.
    flux: (M, 3) float32 W.  normals: (M, 3) float32 unit face normals on the side the photon
    arrived.  bounce: (M,) int16 diffuse reflections before this hit (0 = direct).
    triangles: (M,) int32 hit triangle.  arriving_flux: (bounces + 1, 3) W arriving at
    surfaces per bounce index, stored or not (the energy balance).  rays: rays traced.
    """

    positions: np.ndarray
    directions: np.ndarray
    flux: np.ndarray
    normals: np.ndarray
    bounce: np.ndarray
    triangles: np.ndarray
    arriving_flux: np.ndarray
    rays: int = 0

    def __len__(self):
        return len(self.positions)


def russian_roulette(flux: np.ndarray, albedo: np.ndarray, u: np.ndarray):
    """Survival and new flux of a diffuse reflection (Russian roulette, Jensen 2001).

    Survival probability q = max_c(flux_c albedo_c) / max_c(flux_c), and survivors carry
    flux * albedo / q: the expected flux is flux * albedo, and a photon's strongest
    channel never grows, so photons keep equal power (best for density estimation).
    """
    reflected = flux * albedo
    top = flux.max(axis=1)
    q = np.where(top > 0, reflected.max(axis=1) / np.maximum(top, TINY), 0.0)
    alive = u < q
    new_flux = reflected[alive] / q[alive, None]
    return alive, new_flux


def trace_photons(tracer, origins, directions, flux, albedo_per_triangle, bounces: int, rng,
                  store_from=1) -> PhotonMap:
    """Trace photons through up to ``bounces`` diffuse reflections and store them.

    albedo_per_triangle: (T, 3) diffuse albedo of the tracer's triangles, clipped to [0, 1].
    A photon is stored at each hit whose bounce index b (reflections so far) has
    store_from <= b <= bounces; after the hit with b = bounces it is not traced on.
    store_from=1 (the default) keeps only indirect light: the map's irradiance at a point
    is then its ``bounces``-bounce indirect irradiance.  store_from may also be (P,) ints,
    one per photon (indirect.py stores direct photons of emissive surfaces only).  Surfaces are two-sided: the stored
    normal is the face normal turned towards the incoming photon.
    """
    albedo = np.nan_to_num(np.clip(np.asarray(albedo_per_triangle, np.float64), 0.0, 1.0))
    out = {k: [] for k in ("p", "d", "f", "n", "b", "t")}
    arriving = np.zeros((max(bounces, 0) + 1, 3))
    rays = 0
    total = len(origins)
    first_stored = np.broadcast_to(np.asarray(store_from, np.int64), (total,))
    for start in range(0, total, PHOTONS_PER_CHUNK):
        sl = slice(start, min(start + PHOTONS_PER_CHUNK, total))
        o = np.asarray(origins[sl], np.float64)
        d = np.asarray(directions[sl], np.float64)
        f = np.asarray(flux[sl], np.float64)
        keep_from = first_stored[sl]
        for b in range(bounces + 1):
            if len(o) == 0:
                break
            t, prim = tracer.intersect(o, d)
            rays += len(o)
            hit = prim >= 0
            o, d, f, t, prim = o[hit], d[hit], f[hit], t[hit].astype(np.float64), prim[hit]
            keep_from = keep_from[hit]
            p = o + d * t[:, None]
            n = tracer.face_normals[prim].astype(np.float64)
            n *= np.where(np.einsum("ij,ij->i", n, d, optimize=True) > 0, -1.0, 1.0)[:, None]
            arriving[b] += f.sum(axis=0)
            store = b >= keep_from
            if np.any(store):
                out["p"].append(p[store])
                out["d"].append((-d[store]).astype(np.float32))
                out["f"].append(f[store].astype(np.float32))
                out["n"].append(n[store].astype(np.float32))
                out["b"].append(np.full(int(store.sum()), b, np.int16))
                out["t"].append(prim[store].astype(np.int32))
            if b == bounces:
                break
            alive, f = russian_roulette(f, albedo[prim], rng.random(len(p)))
            p, n, keep_from = p[alive], n[alive], keep_from[alive]
            d = cosine_directions(n, rng.random((len(p), 2)))
            o = p + n * tracer.offset(p)[:, None].astype(np.float64)
    if out["p"]:
        parts = [np.concatenate(out[k]) for k in ("p", "d", "f", "n", "b", "t")]
    else:
        parts = [np.zeros((0, 3)), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32),
                 np.zeros((0, 3), np.float32), np.zeros(0, np.int16), np.zeros(0, np.int32)]
    return PhotonMap(*parts, arriving_flux=arriving, rays=rays)
