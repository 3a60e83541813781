"""Precomputed radiance transfer of sky light (Sloan, Kautz & Snyder 2002).

A texel's transfer vector T_lm is the SH projection of what the texel does with incoming
sky radiance: E = sum_lm T_lm L_lm for any sky L(w) = sum_lm L_lm Y_lm(w), so relighting
for a new sky (a new time of day) is one dot product per texel.

Unshadowed-with-visibility transfer (Sloan et al. 2002, sec. 4, "shadowed diffuse"):
    T_lm = integral over the hemisphere of V(w) max(0, n.w) Y_lm(w) dw.
Estimator: cosine-weighted directions (pdf cos / pi about the shading normal n, Malley's
method on a jittered stratified grid of the unit disk, Shirley-Chiu concentric map), so
    T_lm ~= (pi / R) sum_k V(w_k) Y_lm(w_k),   R rays per texel.
Unoccluded, T_00 = pi Y_00 has zero variance and T_lm -> A_l Y_lm(n) (Ramamoorthi &
Hanrahan 2001: A_0 = pi, A_1 = 2 pi / 3, A_2 = pi / 4). Directions under the geometric
surface (w . n_g <= 0, possible where shading and geometric normals differ) count as
blocked: they would start inside the surface.

Interreflected transfer, one diffuse bounce (sec. 4, "interreflected diffuse", first
bounce only; the talk's "GI look"): a ray that hits a surface of albedo rho brings the
radiance rho E_hit / pi that surface reflects of the sky, E_hit = sum T_hit,lm L_lm, so
    T'_lm = T_lm + (1 / R) sum_{k hits} rho_k T_hit(k),lm      (per colour channel),
the cosine-weighted estimator again (pi / R x rho / pi). T_hit is the shadowed transfer at
the hit point about its face normal turned towards the ray (surfaces are two-sided
Lambertian, as Cycles' diffuse is). Emission and light sources are not part of transfer.

Units: SH coefficients of radiance in W/m^2/sr (or any relative unit) give E in W/m^2.
Lightmap texels store E / pi (Cycles' Diffuse bake, Color off); `sky_irradiance` returns that.
"""

from __future__ import annotations

import math

import numpy as np

from . import sh
from .direct import concentric_disk
from .raytrace import run_chunks
from .texels import orthonormal_basis

RAYS_PER_CHUNK = 1 << 17  # rays traced per work item; bounds memory with the SH basis
TEXELS_PER_BLOCK = 1 << 12  # texels whose bounce hits are gathered at once (interreflection)


def stratified_disk_cosine_directions(count: int, rays: int, rng) -> np.ndarray:
    """Local cosine-weighted directions (count, rays, 3) float32 about +z: pdf cos(theta) / pi.

    Jittered stratification of [0, 1)^2 into an s x (rays / s) grid (s the largest divisor of
    rays not above sqrt(rays)), one independent jitter per texel and cell, mapped to the disk
    by Shirley & Chiu's concentric map and lifted to the hemisphere (Malley's method).
    """
    cols = max(d for d in range(1, int(math.isqrt(rays)) + 1) if rays % d == 0)
    rows = rays // cols
    i = np.arange(rays)
    cell = np.stack([(i % cols).astype(np.float64), (i // cols).astype(np.float64)], axis=-1)
    u = (cell[None] + rng.random((count, rays, 2))) / np.array([cols, rows], np.float64)
    x, y = concentric_disk(u)
    z = np.sqrt(np.clip(1.0 - x * x - y * y, 0.0, None))
    return np.stack([x, y, z], axis=-1).astype(np.float32)


def _chunks(n: int, rays: int, coefficients: int):
    per = max(1, RAYS_PER_CHUNK * 9 // (max(rays, 1) * max(coefficients, 9)))
    return [(s, min(s + per, n)) for s in range(0, n, per)]


def cosine_rays(tracer, points, normals, geometric_normals, rays: int, rng):
    """Stratified cosine-weighted rays about each point's shading normal (pdf cos / pi):
    (origins (M R, 3) lifted off the surface, directions (M R, 3), above (M R,) bool: the
    direction lies above the geometric horizon), texel-major.  points, normals,
    geometric_normals: (M, 3) float64."""
    t, b = orthonormal_basis(normals)
    d = stratified_disk_cosine_directions(len(points), rays, rng).astype(np.float64)
    dirs = d[..., 0:1] * t[:, None] + d[..., 1:2] * b[:, None] + d[..., 2:3] * normals[:, None]
    above = np.einsum("mrc,mc->mr", dirs, geometric_normals) > 0.0
    origin = points + geometric_normals * tracer.offset(points)[:, None].astype(np.float64)
    return np.repeat(origin, rays, axis=0), dirs.reshape(-1, 3), above.ravel()


def _shadowed_transfer(tracer, points, normals, geometric_normals, bands, rays, rng, keep_hits=False):
    """T (N, bands^2) float64 by the cosine-weighted estimator; with keep_hits also the rays
    that hit geometry: (texel index (H,) int64, hit point (H, 3) float64, face normal turned
    towards the ray (H, 3) float64, triangle (H,) int64), texel-major order."""
    n = len(points)
    k = bands * bands
    out = np.zeros((n, k), np.float64)
    if n == 0 or rays <= 0:
        empty = (np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64))
        return (out, empty) if keep_hits else (out, None)
    spans = _chunks(n, rays, k)
    seeds = rng.integers(0, 2**63 - 1, size=len(spans))
    hits = [None] * len(spans)

    def work(j):
        start, stop = spans[j]
        local = np.random.default_rng(seeds[j])
        p = np.asarray(points[start:stop], np.float64)
        nrm = np.asarray(normals[start:stop], np.float64)
        geo = np.asarray(geometric_normals[start:stop], np.float64)
        m = len(p)
        origins, flat, above = cosine_rays(tracer, p, nrm, geo, rays, local)
        if keep_hits:
            dist, prim = tracer.intersect(origins, flat, serial=True)
            hit = (prim >= 0) & above
            escaped = (prim < 0) & above
            idx = np.nonzero(hit)[0]
            face = tracer.face_normals[prim[idx]].astype(np.float64)
            face = np.where((np.einsum("hc,hc->h", face, flat[idx]) > 0.0)[:, None], -face, face)
            hits[j] = (start + idx // rays, origins[idx] + flat[idx] * dist[idx, None].astype(np.float64),
                       face, prim[idx].astype(np.int64))
        else:
            escaped = ~tracer.occluded(origins, flat, serial=True) & above
        basis = sh.sh_basis(flat[escaped], bands)
        texel = np.nonzero(escaped)[0] // rays  # chunk-local texel of each escaped ray
        for c in range(k):
            out[start:stop, c] = np.bincount(texel, weights=basis[:, c], minlength=m)
        out[start:stop] *= np.pi / rays

    run_chunks(work, len(spans), getattr(tracer, "threads", 1))
    if not keep_hits:
        return out, None
    parts = [h for h in hits if h is not None]
    return out, tuple(np.concatenate([h[i] for h in parts]) for i in range(4))


def transfer_vectors(tracer, points, normals, geometric_normals, bands: int = 3, rays: int = 64, rng=None,
                     interreflection=None, bounce_only: bool = False) -> np.ndarray:
    """Per-texel sky transfer vectors.

    tracer: raytrace.Tracer over the scene's occluders (world space, metres).
    points: (N, 3) world, metres. normals: (N, 3) unit shading normals (the cosine's axis).
    geometric_normals: (N, 3) unit, turned to the shading normal's side (ray offsets with
    tracer.offset, and the horizon below which directions are blocked).
    bands: SH bands L (L^2 coefficients, sh.py's convention). rays: R per texel.
    rng: numpy Generator; default np.random.default_rng(0), so bakes repeat exactly.
    interreflection: None for shadowed transfer, or a dict with
      'albedo_per_triangle': (T, 3) linear diffuse albedo of tracer.triangles,
      'rays' (optional): rays per bounce point for its own transfer (default max(16, R / 4)),
      'transfer_at' (optional): callable(points (H, 3), normals (H, 3), triangles (H,)) ->
          (H, L^2) shadowed transfer at the hit points, e.g. looked up from baked pages;
          by default it is traced here.
    bounce_only: with interreflection, leave out the directly visible sky (its light traced
    on its own, without SH: skylight.traced_sky_light).
    Returns (N, L^2) float32 without interreflection, (N, L^2, 3) float32 (one transfer per
    colour channel) with it. The estimators are in the module docstring.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    geometric_normals = np.asarray(geometric_normals, np.float64).reshape(-1, 3)
    if interreflection is None:
        return _shadowed_transfer(tracer, points, normals, geometric_normals, bands, rays, rng)[0].astype(np.float32)

    albedo = np.asarray(interreflection["albedo_per_triangle"], np.float64).reshape(-1, 3)
    if len(albedo) != len(tracer.triangles):
        raise ValueError(f"albedo_per_triangle has {len(albedo)} rows for {len(tracer.triangles)} triangles")
    bounce_rays = int(interreflection.get("rays") or max(16, rays // 4))
    transfer_at = interreflection.get("transfer_at")
    n, k = len(points), bands * bands
    out = np.zeros((n, k, 3), np.float32)
    for start in range(0, n, TEXELS_PER_BLOCK):
        sl = slice(start, min(start + TEXELS_PER_BLOCK, n))
        m = sl.stop - sl.start
        direct, (texel, hit_points, hit_normals, prim) = _shadowed_transfer(
            tracer, points[sl], normals[sl], geometric_normals[sl], bands, rays, rng, keep_hits=True)
        if transfer_at is not None:
            at_hits = np.asarray(transfer_at(hit_points, hit_normals, prim), np.float64).reshape(-1, k)
        else:
            at_hits = _shadowed_transfer(tracer, hit_points, hit_normals, hit_normals, bands, bounce_rays, rng)[0]
        rho = albedo[prim]
        total = np.zeros((m, k, 3)) if bounce_only else np.repeat(direct[:, :, None], 3, axis=2)
        for c in range(3):
            weighted = at_hits * rho[:, c:c + 1]
            for i in range(k):
                total[:, i, c] += np.bincount(texel, weights=weighted[:, i], minlength=m) / rays
        out[sl] = total
    return out


def sky_irradiance(transfer, sky_sh) -> np.ndarray:
    """E / pi per texel, (N, 3) float32: what a lightmap texel stores (Cycles' Diffuse bake,
    Color off), E = sum_lm T_lm L_lm.

    transfer: (N, K) or (N, K, 3) from transfer_vectors. sky_sh: (K',) or (K', 3) SH
    coefficients of sky radiance (grey skies broadcast to three channels). Where K != K' the
    first min(K, K') coefficients are used: the coefficient order nests by band, so this is
    the projection onto the smaller band count.
    """
    t = np.asarray(transfer, np.float64)
    sky = np.asarray(sky_sh, np.float64)
    if sky.ndim == 1:
        sky = np.repeat(sky[:, None], 3, axis=1)
    k = min(t.shape[1], sky.shape[0])
    if t.ndim == 2:
        e = t[:, :k] @ sky[:k]
    else:
        e = np.einsum("nkc,kc->nc", t[:, :k], sky[:k])
    return (e / np.pi).astype(np.float32)
