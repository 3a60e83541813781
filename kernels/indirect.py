"""Indirect light at texels: photons, the illumination cut, a clustered final gather.

The pipeline of Wang, Wang, Zhou, Pan, Bao 2009 (the 2009 Bungie talk's
"photon illumination cut" and "clustering of shading points"):
photon tracing (photons.py) -> photon kd-tree and illumination cut (cut.py) ->
final gather at clustered texels and coarse-to-fine interpolation (gather.py).

Bounce limit N (Cycles' diffuse bounces): the texel receives light that was
reflected 1..N times.  A gather ray's hit y reflects once more, so the
radiance leaving y is albedo / pi x E(y) with E(y) holding light of 0..N-1
reflections:
E(y) = direct light of the scene's lights at y (shadow rays,
direct.direct_light, unbiased) + photons of bounce 1..N-1.  With N = 1 no
photon is traced.
Emissive surfaces in the ray scene light y by shadow rays too:
direct.direct_light combines area sampling with hemisphere rays (balance
heuristic), which bounds the variance next to a large emitter.  Their bounce-0
photons would blur a lamp's own bright patch into its surroundings: a lamp
flush under a ceiling lights the ceiling right above it with nearly its full
radiance, and disc estimates around it carried that onto the ceiling that the
gather sees (Cornell box: +17% indirect on every wall, +3% without).  Only
emitters outside the ray scene still use bounce-0 photons.
Emission at y is not gathered: it is direct light at the texel, which the
direct pass already holds.  Texels store E / pi, so the result is added to the
direct lightmap as it is.

Bounce source "auto": where every surface that reflects light is baked (the
light at any hit can be read from the lightmap), bounces 1..N-1 at y come from
the gather itself instead of photons: a Jacobi iteration of radiosity's
gathering form (Cohen & Wallace 1993, ch. 5) with the lightmap as the basis,
one bounce per pass.  Level 0's gather rays are traced once; pass k re-reads
their hits with the texels' bounces 1..k-1 from pass k-1
(gather.ArrivingLight ``passes``), so N bounces cost one set of rays, N - 1
bilinear reads per hit and the refinement levels of the last pass.  No photon
is traced.  Where some reflector has no lightmap (a shadows-only caster), a sky
adds light, or an emitter lies outside the ray scene, the photons of the
pipeline above are used instead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import direct, gather, photons, presets
from .cut import IlluminationCut, PhotonEstimate
from .scene import BOUNCE_SOURCES, BakeError, BakeSettings

# The indirect pass's part of each preset (kernels.presets), by preset name.
PRESETS = {name: preset["indirect"] for name, preset in presets.PRESETS.items()}
# About how many lights a gather hit that cannot read the lightmap traces where the scene has
# more (direct_light's pick_lights; None: every light): fewer lights, the same error.
HIT_LIGHTS = 3.0
LOOKUP_MIN_RAYS = 2  # shadow rays per gather hit from which hits read the direct lightmap instead
DEFAULTS = dict(preset="preview", bounces=4, clusters=None, refine_tolerance=0.15, cluster_budget=4.0, probes=256,
                bounce_source="auto")
PHASES = ("photon tracing", "kd-tree", "illumination cut", "direct at gather hits", "irradiance cache",
          "interpolation")


def resolve_settings(settings: dict | None = None) -> dict:
    """A preset's values with the caller's overrides on top (None values ignored)."""
    settings = dict(settings or {})
    name = settings.get("preset") or DEFAULTS["preset"]
    if name not in PRESETS:
        raise BakeError(f"unknown indirect preset {name!r}; choose one of {', '.join(PRESETS)}")
    values = dict(DEFAULTS)
    values.update(PRESETS[name])
    values.update({k: v for k, v in settings.items() if v is not None})
    values["preset"] = name
    if values["bounce_source"] not in BOUNCE_SOURCES:
        raise BakeError(f"bounce source {values['bounce_source']!r}: choose one of {', '.join(BOUNCE_SOURCES)}")
    if values["clusters"] is None and not (int(values["texels_per_cluster"]) >= 1):
        raise BakeError(f"texels per cluster must be 1 or more, got {values['texels_per_cluster']}")
    if int(values["bounces"]) < 0:
        raise BakeError(f"bounces must be 0 or more, got {values['bounces']}")
    return values


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=1, keepdims=True)
    ok = np.isfinite(length) & (length > 1e-12)
    return np.where(ok, v / np.where(ok, length, 1.0), fallback)


def indirect_light(tracer, points, normals, geometric_normals, lights, emitters, albedo_per_triangle,
                   settings_dict, rng, progress=None, cancelled=None, sky=None, lightmap_lookup=None,
                   albedo_lookup=None, layers=None):
    """Indirect E / pi at texels, (N, 3) float32, and stats.

    points: (N, 3) world, metres.  normals: (N, 3) unit shading normals.
    geometric_normals: (N, 3) unit, on the shading normal's side.  Zero normals fall back to
    the geometric normal, then to +Z.  lights: LightSnapshot list; emitters: EmitterSet or
    None.  albedo_per_triangle: (T, 3) diffuse albedo of ``tracer``'s triangles, in its order.
    settings_dict: ``resolve_settings`` keys (preset, bounces, photons, ...).
    sky: the sky as a photon source (kernels.skylight.SkyPhotonSource) or None.  Its first
    bounce reaches the texels through the sky pass's interreflected transfer, so its photons
    are stored from their first reflection on: the gather adds the sky's bounces 2..N.
    lightmap_lookup: None, or a callable (indirect=None) returning the bake's direct lightmap,
    with ``indirect`` (N, 3) at the texels as a second field (kernels.lightmap.LightmapLookup),
    called only if the hits read it.  A gather hit on a baked surface reads its direct light
    there instead of tracing shadow rays (the lightmap holds
    the lights' and the emitters' direct light, so only where both would be exact: every
    emitter in the ray scene).  Where the texels are fewer than the first level's gather
    rays, the cut is looked up once per texel and the hits read that field instead of the cut.
    With bounce_source "auto" and every reflecting triangle baked, the hits read bounces
    1..N-1 from earlier passes' texels instead (the module's docstring) and no photon is traced.
    albedo_lookup: None, or a LightmapLookup of the baked surfaces' albedo per texel (its
    reads give pi x albedo): gather hits on them reflect with the albedo at the hit (a
    textured floor bounces its texture's light), others with their triangle's.
    layers: None, or the triangles' specular layers (kernels.principled.Layers): the albedo of a
    hit on one is the light it sends back towards the gather's origin, not its normal view's.
    Returns None if ``cancelled()`` turns true.  stats["phase_seconds"] uses the 2009 talk's
    phase names; stats also counts photons, cut nodes, clusters and rays.
    """
    s = resolve_settings(settings_dict)
    scene = IndirectScene(tracer, points, normals, geometric_normals, lights, emitters, albedo_per_triangle, sky,
                          lightmap_lookup, albedo_lookup, layers)
    n, bounces = len(scene.points), int(s["bounces"])
    stats = new_stats(s, n)
    result = np.zeros((n, 3), np.float32)
    if bounces <= 0 or n == 0 or len(tracer.triangles) == 0 or not (scene.lights or scene.has_emitters
                                                                     or scene.has_sky):
        return result, stats

    plan = BouncePlan.of(scene, s, stats)
    cut = None
    if plan.photons:
        photon_map = trace_bounce_photons(scene, plan, s, rng, stats)
        if cancelled is not None and cancelled():
            return None
        cut = illumination_cut(scene, photon_map, s, stats)
        if progress is not None:
            progress(0.3)

    hits = GatherHits.of(scene, plan, cut, s, rng, stats)

    def cache_progress(fraction):
        if progress is not None:
            progress(0.3 + 0.7 * fraction)

    clock = time.perf_counter()
    value, cache_stats = gather.irradiance_cache(
        gather.GatherScene(tracer, scene.points, scene.normals, scene.geo),
        gather.ArrivingLight(hits.radiance_at, hits.earlier_at if plan.from_map else None,
                             bounces - 1 if plan.from_map else 0, hits.on_pass),
        rng, gather.CacheSettings(hits.clusters, int(s["gather_rays"]), float(s["accuracy"]),
                                  int(s["refine_levels"]), float(s["refine_tolerance"]), float(s["cluster_budget"])),
        progress=cache_progress, cancelled=cancelled)
    if value is None:
        return None
    spent = time.perf_counter() - clock - hits.inside_seconds
    seconds = stats["phase_seconds"]
    seconds["interpolation"] += cache_stats["seconds"]["interpolation"]
    seconds["irradiance cache"] += max(spent - cache_stats["seconds"]["interpolation"], 0.0)
    if cut is not None:
        stats["exact estimates"] = int(cut.photons.estimates)
    for key in ("clusters", "gather rays", "visibility rays", "uncovered texels", "refined texels", "records",
                "texel noise"):
        stats[key] = cache_stats.get(key)
    result = np.clip(np.nan_to_num(value, nan=0.0, posinf=0.0), 0.0, None).astype(np.float32)
    return result, stats


def new_stats(settings: dict, texels: int) -> dict:
    """indirect_light's stats before anything ran: zero seconds per phase, zero counts."""
    return {"phase_seconds": {k: 0.0 for k in PHASES}, "settings": settings, "texels": texels,
            "photons emitted": 0, "photons stored": 0, "photon rays": 0, "lights skipped": [], "cut nodes": 0,
            "cut unresolved": 0, "exact estimates": 0, "cut lookups": 0, "exact lookups": 0, "clusters": [],
            "gather rays": [], "visibility rays": 0, "direct rays at hits": 0, "direct lookups at hits": 0,
            "cut lookups at texels": 0, "bounce source": "none", "lightmap passes": 0,
            "lightmap pass lookups": 0}


@dataclass
class IndirectScene:
    """indirect_light's inputs (its arguments), checked and normalised on construction: the
    tracer, the texels' points (N, 3) float64, unit shading normals and unit geometric normals
    turned to their side (zero normals fall back to the geometric normal, then to +Z), the
    lights with power, the emitters, albedo (T, 3) float64 in [0, 1] per ray-scene triangle,
    the sky photon source, the lightmap and albedo lookups and the specular layers."""

    tracer: object
    points: np.ndarray
    normals: np.ndarray
    geo: np.ndarray
    lights: list
    emitters: object
    albedo: np.ndarray
    sky: object = None
    lightmap_lookup: object = None
    albedo_lookup: object = None
    layers: object = None

    def __post_init__(self):
        self.points = np.asarray(self.points, np.float64).reshape(-1, 3)
        up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (len(self.points), 3))
        geo = _unit(np.asarray(self.geo, np.float64).reshape(-1, 3), up)
        self.normals = _unit(np.asarray(self.normals, np.float64).reshape(-1, 3), geo)
        self.geo = geo * np.where(np.einsum("ij,ij->i", geo, self.normals, optimize=True) < 0, -1.0, 1.0)[:, None]
        albedo = np.nan_to_num(np.clip(np.asarray(self.albedo, np.float64).reshape(-1, 3), 0.0, 1.0))
        if len(albedo) != len(self.tracer.triangles):
            raise BakeError(f"albedo has {len(albedo)} triangles, the ray scene {len(self.tracer.triangles)}")
        self.albedo = albedo
        self.lights = [l for l in self.lights if np.max(l.power) > 0]

    @property
    def photon_albedo(self) -> np.ndarray:
        """(T, 3) the albedo photons bounce with: averaged over the directions they leave in."""
        return self.albedo if self.layers is None else self.layers.averaged(self.albedo)

    @property
    def has_emitters(self) -> bool:
        return self.emitters is not None and len(self.emitters) > 0 and self.emitters.power > 0

    @property
    def has_sky(self) -> bool:
        return self.sky is not None and np.max(self.sky.power) > 0

    @property
    def emitters_exact(self) -> bool:
        """Emitters in the ray scene are sampled at the hits with MIS (bounded variance); only
        emitters the rays cannot find need their direct light from bounce-0 photons."""
        return self.has_emitters and bool(getattr(self.emitters, "traced", False))


@dataclass
class BouncePlan:
    """Where the gather hits find the light of bounces 1..N-1: from the lightmap of earlier
    gather passes (from_map, with ``earlier`` the lookup of the texels' bounces so far), or from
    photons of the lights, the emitters and the sky (each source's flag)."""

    from_map: bool
    lights_emit: bool
    emitters_emit: bool
    sky_emit: bool
    emitter_first: int
    earlier: object = None

    FIRST = 1  # the lights' direct light at the hits is traced, so their photons start at bounce 1

    @property
    def photons(self) -> bool:
        return self.lights_emit or self.emitters_emit or self.sky_emit

    @staticmethod
    def of(scene: IndirectScene, s: dict, stats: dict) -> "BouncePlan":
        bounces = int(s["bounces"])
        emitters_exact = scene.emitters_exact
        emitter_first = 1 if emitters_exact else 0
        # Where every surface that reflects is baked, the hits of bounce k read bounces 1..k-1
        # from the lightmap of an earlier gather pass: no photons at all.
        from_map = (s["bounce_source"] == "auto" and scene.lightmap_lookup is not None
                    and bounces >= 2 and (emitters_exact or not scene.has_emitters) and not scene.has_sky)
        earlier = None
        if from_map:
            earlier = scene.lightmap_lookup(np.zeros((len(scene.points), 3), np.float32), direct=False)
            from_map = bool(np.all(earlier.prim_page[scene.albedo.max(axis=1) > 0] >= 0))
        lights_emit = bool(scene.lights) and bounces - 1 >= BouncePlan.FIRST and not from_map
        emitters_emit = scene.has_emitters and bounces - 1 >= emitter_first and not from_map
        sky_emit = scene.has_sky and bounces >= 2
        plan = BouncePlan(from_map, lights_emit, emitters_emit, sky_emit, emitter_first, earlier)
        stats["bounce source"] = "lightmap passes" if from_map else "photons" if plan.photons else "none"
        return plan


def trace_bounce_photons(scene: IndirectScene, plan: BouncePlan, s: dict, rng, stats: dict):
    """Photons of the plan's sources, stored from the bounce each source's hits do not trace
    (photons.emit_photons, photons.trace_photons)."""
    clock = time.perf_counter()
    tracer, emitters, sky = scene.tracer, scene.emitters, scene.sky
    lo = tracer.vertices.min(axis=0).astype(np.float64)
    hi = tracer.vertices.max(axis=0).astype(np.float64)
    sources = (scene.lights if plan.lights_emit else []) + ([sky] if plan.sky_emit else [])
    emission = photons.emit_photons(sources, emitters if plan.emitters_emit else None, int(s["photons"]), rng,
                                    (lo, hi), tracer=tracer, probes=int(s["probes"]))
    store_from = np.full(len(emission.origins), BouncePlan.FIRST)
    if plan.emitters_emit:
        store_from[emission.source == len(emission.sources) - 1] = plan.emitter_first
    if plan.sky_emit:
        store_from[emission.source == next(i for i, x in enumerate(emission.sources) if x is sky)] = 1
    photon_map = photons.trace_photons(tracer, emission.origins, emission.directions, emission.flux, scene.photon_albedo,
                                       int(s["bounces"]) - 1, rng, store_from=store_from)
    stats["phase_seconds"]["photon tracing"] += time.perf_counter() - clock
    stats["photons emitted"] = int(len(emission.origins))
    stats["photons stored"] = int(len(photon_map))
    stats["photon rays"] = int(photon_map.rays + emission.probe_rays)
    stats["lights skipped"] = [getattr(x, "name", "emissive surfaces") for x in emission.skipped]
    return photon_map


def illumination_cut(scene: IndirectScene, photon_map, s: dict, stats: dict) -> IlluminationCut:
    """The photons' kd-tree and illumination cut (Wang et al. 2009, cut.py)."""
    seconds = stats["phase_seconds"]
    clock = time.perf_counter()
    estimate = PhotonEstimate(photon_map.positions, photon_map.normals, photon_map.flux,
                              k=int(s["photons_per_estimate"]), tracer=scene.tracer)
    seconds["kd-tree"] += time.perf_counter() - clock
    clock = time.perf_counter()
    cut = IlluminationCut(estimate, float(s["cut_threshold"]))
    seconds["illumination cut"] += time.perf_counter() - clock
    stats["cut nodes"] = len(cut)
    stats["cut unresolved"] = int((~cut.resolved).sum())
    return cut


class GatherHits:
    """The radiance that gather hits reflect towards the gather origin, for
    gather.irradiance_cache: albedo / pi x E(y), E from the lightmap where the hits read it,
    the illumination cut, shadow rays, and earlier passes' bounces (``earlier_at``)."""

    def __init__(self, scene: IndirectScene, plan: BouncePlan, cut, hit_settings: BakeSettings, rng, stats: dict):
        self.scene, self.plan, self.cut, self.hit_settings, self.rng, self.stats = (
            scene, plan, cut, hit_settings, rng, stats)
        self.reflects = scene.albedo.max(axis=1) > 0
        self.lightmap = None
        self.direct_from_map = self.cut_from_map = False
        self.clusters = 0
        self.inside_seconds = 0.0

    @staticmethod
    def of(scene: IndirectScene, plan: BouncePlan, cut, s: dict, rng, stats: dict) -> "GatherHits":
        """The hits' reader, with the lightmap the hits read where reading beats tracing."""
        hits = GatherHits(scene, plan, cut, BakeSettings(shadow_samples=int(s["shadow_samples"]),
                                                         emissive_samples=int(s["shadow_samples"])), rng, stats)
        n, clusters = len(scene.points), s["clusters"]
        if clusters is None:
            clusters = min(max(1, -(-n // int(s["texels_per_cluster"]))), int(s["max_clusters"]))
        hits.clusters = int(clusters)
        # The lightmap's direct light is the lights' and the emitters' together: reading it costs
        # about as much as two shadow rays and is the texels' many-ray average, where the hit's own
        # few rays of a soft light or an emitter are noisy.
        rays_per_hit = (sum(direct.light_sample_count(l, hits.hit_settings) for l in scene.lights)
                        + (2 * hits.hit_settings.emissive_samples if scene.has_emitters else 0))
        lookup = scene.lightmap_lookup
        hits.direct_from_map = (lookup is not None and (scene.emitters_exact or not scene.has_emitters)
                                and rays_per_hit >= LOOKUP_MIN_RAYS)
        # A cut lookup per texel, read bilinearly by the hits, costs less than one per hit where
        # the texels are fewer than the first level's gather rays (the cut's light is smooth; the
        # contrast test sends hits where it is not back to the cut).
        hits.cut_from_map = (lookup is not None and cut is not None
                             and n < hits.clusters * int(s["gather_rays"]))
        if hits.direct_from_map or hits.cut_from_map:
            at_texels = None
            if hits.cut_from_map:
                clock = time.perf_counter()
                at_texels = cut.irradiance(scene.points, scene.geo)[0] / np.pi
                stats["cut lookups"] += n
                stats["phase_seconds"]["illumination cut"] += time.perf_counter() - clock
            hits.lightmap = lookup(at_texels)
        return hits

    def albedo_at(self, y, ny, prim, mu):
        """(H, 3) albedo at gather hits towards their origins (at cosines ``mu``): the texels'
        where the hit reads them, else its triangle's, its specular layer's share taken out."""
        value = np.take(self.scene.albedo, prim, axis=0)
        if self.scene.albedo_lookup is not None and len(y):
            texel, ok = self.scene.albedo_lookup.read(y, ny, prim, tested=(False,))[0]
            value[ok] = np.clip(texel[ok] / np.pi, 0.0, 1.0)
        if self.scene.layers is not None:
            value = self.scene.layers.towards(value, prim, mu)
        return value

    def on_pass(self, value):
        """The texels' bounces so far become what the next pass's hits read."""
        self.plan.earlier = self.scene.lightmap_lookup(value.astype(np.float32), direct=False)
        self.stats["lightmap passes"] += 1

    def earlier_at(self, y, ny, prim, mu):
        """A reader of the radiance that gather hits reflect of the bounces an earlier pass put
        in the texels (the texels' values are read untested: that light is smooth)."""
        taps = self.plan.earlier.taps(y, ny, prim)
        reflect = self.albedo_at(y, ny, prim, mu) / np.pi

        def read():
            value, ok = self.plan.earlier.read_taps(taps, tested=(False,))[0]
            self.stats["lightmap pass lookups"] += int(ok.sum())
            return np.where(ok[:, None], reflect * value, 0.0)

        return read

    def radiance_at(self, y, ny, prim, mu):
        """Radiance leaving gather hits towards the gather origin: albedo / pi x E(y)."""
        start = time.perf_counter()
        # Black surfaces (a lamp's own mesh) reflect nothing: no lookup, no shadow rays.
        hits = len(y)
        live = np.take(self.reflects, prim)
        everything = bool(live.all())
        if not everything:
            live = np.flatnonzero(live)
            y, ny, prim, mu = y[live], ny[live], prim[live], mu[live]
        e = np.zeros((len(y), 3))
        fields = self.lightmap.read(y, ny, prim) if self.lightmap is not None else []
        self.add_cut(e, fields, y, ny, start)
        self.add_direct(e, fields, y, ny)
        self.inside_seconds += time.perf_counter() - start
        e *= self.albedo_at(y, ny, prim, mu) / np.pi
        if everything:
            return e
        out = np.zeros((hits, 3))
        out[live] = e
        return out

    def from_map(self, e, fields, field: int, counter: str) -> np.ndarray:
        """Add the lightmap field where the hits read it to ``e``; the rows it could not read."""
        value, ok = fields[field]
        e[ok] += value[ok]
        self.stats[counter] += int(ok.sum())
        return np.flatnonzero(~ok)

    def add_cut(self, e, fields, y, ny, start):
        """Add the cut's light of bounces 1..N-1 at the hits (from the texels where they read it)."""
        cut, stats = self.cut, self.stats
        if cut is not None:
            todo = (self.from_map(e, fields, 1, "cut lookups at texels") if self.cut_from_map
                    else np.arange(len(y)))
            value, exact = cut.irradiance(y[todo], ny[todo])
            e[todo] += value
            stats["cut lookups"] += len(todo)
            stats["exact lookups"] += int(exact.sum())
        stats["phase_seconds"]["illumination cut" if cut is not None else "direct at gather hits"] += (
            time.perf_counter() - start)

    def add_direct(self, e, fields, y, ny):
        """Add the lights' and the exact emitters' direct light at the hits: the lightmap's where
        they read it, else shadow rays (direct.direct_light, HIT_LIGHTS lights picked)."""
        scene, stats = self.scene, self.stats
        clock = time.perf_counter()
        rays_before = scene.tracer.ray_count
        traced = self.from_map(e, fields, 0, "direct lookups at hits") if self.direct_from_map else slice(None)
        at = (y, ny) if isinstance(traced, slice) else (y[traced], ny[traced])
        if len(at[0]):
            e[traced] += np.pi * direct.direct_light(
                scene.tracer, direct.Receivers(at[0], at[1], at[1]),
                direct.LightSources(scene.lights, scene.emitters if scene.emitters_exact else None),
                self.hit_settings, self.rng, direct.DirectOptions(pick_lights=HIT_LIGHTS))
        stats["direct rays at hits"] += scene.tracer.ray_count - rays_before
        stats["phase_seconds"]["direct at gather hits"] += time.perf_counter() - clock
