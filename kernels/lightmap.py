"""The whole bake on snapshots (direct, indirect and sky light): UVs, texels, rays, light, post.

bpy-free: the add-on hands in MeshSnapshot and LightSnapshot lists and gets
back pages of float32 texels plus each object's page and UVs.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field

import numpy as np

from . import atlas, direct, indirect, post, principled, shadowmap, skylight, texels
from .numerics import TINY
from .process import MemoryWatch, peak_memory_mb
from .raytrace import Tracer, run_chunks
from .scene import (AUTO_MAP, MAP_COST_IN_RAYS, BakeError, BakeSettings, LightSnapshot, MeshSnapshot,
                    emitting_lights, validate_settings)


class Cancelled(Exception):
    """The user cancelled; nothing was written."""


@dataclass
class BakeResult:
    pages: list  # (H, W, 3) float32 per page, E / pi, rows from the bottom (Blender's order)
    coverage: list  # (H, W) bool per page, texels lit by a triangle (before dilation)
    stats: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    # (H, W, K) or (H, W, K, 3) SH transfer per page (PRT sky); None for a page the sky cannot reach
    transfer_pages: list | None = None


class Phases:
    """Per-phase wall seconds, in the order the phases ran."""

    def __init__(self, progress=None):
        self.seconds = {}
        self.progress = progress
        self._name = None
        self._start = 0.0
        self.memory = MemoryWatch()

    def begin(self, name):
        self.end()
        self._name, self._start = name, time.perf_counter()
        self.memory.phase(name)
        if self.progress:
            self.progress(name, 0.0)

    def end(self):
        if self._name:
            self.seconds[self._name] = self.seconds.get(self._name, 0.0) + time.perf_counter() - self._start
            self._name = None

    def report(self, fraction):
        if self.progress and self._name:
            self.progress(self._name, fraction)


def check_meshes(meshes: list[MeshSnapshot], warnings: list) -> list[MeshSnapshot]:
    """Reject what cannot be baked with a message naming the object; drop what need not be.

    Objects with no faces are skipped with a warning; NaN or infinite coordinates or colours,
    and negative emission, are errors (the object's transform, modifiers or material is broken).
    """
    kept = []
    for mesh in meshes:
        if len(mesh.triangles) == 0:
            warnings.append(f"{mesh.name}: no faces, skipped")
            continue
        if not np.all(np.isfinite(mesh.positions)):
            raise BakeError(f"{mesh.name}: vertex coordinates are NaN or infinite; fix the mesh or its transform")
        if not (np.all(np.isfinite(mesh.emission)) and np.all(np.isfinite(mesh.albedo))):
            raise BakeError(f"{mesh.name}: its material's colour or emission is NaN or infinite")
        if np.min(mesh.emission, initial=0.0) < 0:
            raise BakeError(f"{mesh.name}: negative emission; Zenith bakes only added light (set it to 0 or more)")
        kept.append(mesh)
    return kept


FRAME_STEP = 1.0 / 64.0  # metres: a dyadic step, so moving a level by whole steps moves its frame exactly


def local_frame(meshes: list[MeshSnapshot], lights: list[LightSnapshot], settings: BakeSettings):
    """The scene moved so the centre of its meshes' bounds (to FRAME_STEP) is the origin: rays,
    texels and photons are float32, whose steps at 200 km are 1.6 cm, so a level's light would
    otherwise depend on where it sits; moved by whole steps it now bakes the same values.
    Returns the moved (meshes, lights, settings); directions are unchanged."""
    finite = [m.positions for m in meshes if len(m.positions) and np.all(np.isfinite(m.positions))]
    if not finite:
        return meshes, lights, settings
    low = np.min([p.min(axis=0) for p in finite], axis=0)
    high = np.max([p.max(axis=0) for p in finite], axis=0)
    origin = np.round((low + high) / 2 / FRAME_STEP) * FRAME_STEP
    if not origin.any():
        return meshes, lights, settings
    moved_meshes = [copy.copy(m) for m in meshes]
    for m in moved_meshes:
        m.positions = m.positions - origin
    moved_lights = [copy.copy(l) for l in lights]
    for l in moved_lights:
        l.position = np.asarray(l.position, np.float64) - origin
    if settings.focus is not None:
        settings = copy.copy(settings)
        settings.focus = tuple(np.asarray(settings.focus, np.float64) - origin)
    return moved_meshes, moved_lights, settings


MAX_TEXELS = 40_000_000  # about 100 GB at the bake's ~2.5 KB per texel: past any machine it runs on


def mesh_density(m: MeshSnapshot, settings: BakeSettings) -> tuple[float, str | None]:
    """The texels per metre ``m`` is unwrapped at, and a warning where that is lower than asked:
    a triangle wider than a page would make xatlas chart it larger than any page (at
    extremes, a crash), so the density drops until the largest fits."""
    density = settings.texel_density * m.resolution_scale
    if len(m.triangles) == 0:
        return density, None
    corners = m.positions[m.triangles]
    edge = float(np.max(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)))
    fits = 0.5 * settings.page_size / max(edge, TINY)
    if density <= fits:
        return density, None
    return fits, (f"{m.name}: a triangle {edge:.4g} m across would need {edge * density:.3g} texels at "
                  f"{density:.4g} texels/m, more than a page ({settings.page_size}); unwrapped at {fits:.4g} "
                  f"texels/m")


def check_texel_budget(meshes: list[MeshSnapshot], densities: list[float]) -> None:
    """One BakeError, before any unwrap, where the bake would need more texels than it can hold."""
    total = sum(float(m.triangle_areas().sum()) * d ** 2 for m, d in zip(meshes, densities) if m.bake)
    if total > MAX_TEXELS:
        raise BakeError(f"about {total / 1e6:.3g} million texels, more than a bake can hold "
                        f"({MAX_TEXELS // 1_000_000} million); lower the texel density")


def usable_triangles(mesh: MeshSnapshot) -> np.ndarray:
    """(T,) bool: triangles with a real area (zero-area and repeated-vertex ones cannot hold light)."""
    areas = mesh.triangle_areas()
    scale = max(float(np.abs(mesh.positions).max()), 1e-30)
    t = mesh.triangles
    distinct = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])
    return distinct & (areas > (scale * 1e-7) ** 2)


LOOKUP_CONTRAST = 0.5  # a hit reads the lightmap where its texels lie within 2x of each other
LOOKUP_CHUNK = 1 << 16  # hits per chunk of a lookup (chunks run on every core at once)


class LightmapLookup:
    """Baked texel values read back at points on baked triangles: a gather hit there takes
    the direct light the bake has already computed (the texel's footprint average, bilinear
    between texel centres) instead of tracing shadow rays of its own, and the illumination
    cut's indirect light at the texels instead of a cut lookup of its own.  The blur is at
    most a texel, seen one bounce away.

    prim_page (P,) page of each ray-scene triangle, -1 where it is not baked; prim_uv (P, 3, 2)
    its corners in texels; prim_side (P,) +1 or -1: the side of the triangle's face normal
    that the lightmap stores (its shading normals' side); pages: (H, W, 3 F) E / pi, F fields
    of three channels (the direct light first), dilated by two texels; covered: (H, W) bool
    after dilation.
    """

    def __init__(self, tracer, prim_page, prim_uv, prim_side, pages, covered):
        self.tracer = tracer
        self.prim_page = np.asarray(prim_page, np.int64)
        self.prim_side = np.asarray(prim_side, np.float64)
        # Texel coordinates are affine in world position on each triangle: uv = M y + c with
        # M = (uv1 - uv0, uv2 - uv0) pinv(v1 - v0, v2 - v0), c = uv0 - M v0.
        corner = tracer.vertices[tracer.triangles].astype(np.float64)
        edges = np.stack([corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0]], axis=2)  # (P, 3, 2)
        uv = np.asarray(prim_uv, np.float64)
        uv_edges = np.stack([uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]], axis=2)  # (P, 2, 2)
        gram = np.einsum("pki,pkj->pij", edges, edges, optimize=True)
        det = gram[:, 0, 0] * gram[:, 1, 1] - gram[:, 0, 1] ** 2
        usable = self.prim_page >= 0
        self.prim_page = np.where(usable & (det > 0), self.prim_page, -1)
        inverse = np.stack([np.stack([gram[:, 1, 1], -gram[:, 0, 1]], 1), np.stack([-gram[:, 1, 0], gram[:, 0, 0]], 1)],
                           axis=1) / np.where(det > 0, det, 1.0)[:, None, None]
        self.prim_map = np.matmul(np.matmul(uv_edges, inverse), edges.transpose(0, 2, 1))  # (P, 2, 3)
        self.prim_offset = uv[:, 0] - np.einsum("pij,pj->pi", self.prim_map, corner[:, 0], optimize=True)
        self._set_pages(pages, covered)

    def with_pages(self, pages, covered) -> "LightmapLookup":
        """The same triangles' places on pages of other values (the same page sizes)."""
        other = copy.copy(self)
        other._set_pages(pages, covered)
        return other

    def _set_pages(self, pages, covered):
        self.shape = np.array([c.shape for c in covered], np.int64).reshape(-1, 2)  # (pages, 2) height, width
        self.start = np.concatenate([[0], np.cumsum(self.shape[:, 0] * self.shape[:, 1])])
        channels = pages[0].shape[-1] if pages else 3
        self.fields = channels // 3
        self.texels = np.concatenate([p.reshape(-1, channels) for p in pages]) if pages \
            else np.zeros((0, channels), np.float32)
        # Each field's level (the sum of its channels), NaN on uncovered texels.
        level = self.texels.reshape(len(self.texels), self.fields, 3).sum(axis=2)
        mask = np.concatenate([c.ravel() for c in covered]) if pages else np.zeros(0, bool)
        self.level = np.where(mask[:, None], level, np.nan)

    def read(self, y: np.ndarray, ny: np.ndarray, prim: np.ndarray, tested=None):
        """Per field, (E (H, 3) W/m^2, ok (H,) bool) at hits y (H, 3) with normals ny (H, 3)
        facing the ray's origin on triangles prim (H,).  ok is False where the triangle is not
        baked, the hit is on its unbaked side, no covered texel lies next to it, or (for the
        fields ``tested`` (F,) bool marks, default all) the field's texels next to it differ by
        more than 1 / LOOKUP_CONTRAST."""
        return self.read_taps(self.taps(y, ny, prim), tested)

    def taps(self, y: np.ndarray, ny: np.ndarray, prim: np.ndarray):
        """Where hits read the pages, for ``read_taps``: (H hits, rows (R,) of the hits on a baked
        side, texels (R, 4) int32, bilinear weights (R, 4) float32, 0 on uncovered texels).  They
        hold for every lookup built on the same pages, whatever their values.  Chunks of hits
        run on every core at once."""
        starts = list(range(0, len(y), LOOKUP_CHUNK))
        parts = [None] * len(starts)

        def work(k):
            sl = slice(starts[k], starts[k] + LOOKUP_CHUNK)
            rows, index, weight = self._taps(y[sl], ny[sl], prim[sl])
            parts[k] = (rows + starts[k], index, weight)

        run_chunks(work, len(starts), getattr(self.tracer, "threads", 1))
        if not parts:
            return len(y), np.zeros(0, np.int64), np.zeros((0, 4), np.int32), np.zeros((0, 4), np.float32)
        rows, index, weight = (np.concatenate(a) for a in zip(*parts))
        return len(y), rows, index, weight

    def _taps(self, y, ny, prim):
        page = np.take(self.prim_page, prim)
        face = np.take(self.tracer.face_normals, prim, axis=0)
        side = (face[:, 0] * ny[:, 0] + face[:, 1] * ny[:, 1] + face[:, 2] * ny[:, 2]) * np.take(self.prim_side, prim)
        rows = np.flatnonzero((page >= 0) & (side > 0))
        tri, page = prim[rows], page[rows]
        at = (np.einsum("pij,pj->pi", np.take(self.prim_map, tri, axis=0), y[rows], optimize=True)
              + np.take(self.prim_offset, tri, axis=0) - 0.5)
        height, width = self.shape[page, 0], self.shape[page, 1]
        x0 = np.floor(at).astype(np.int64)
        t = at - x0
        index = np.empty((len(rows), 4), np.int32)
        weight = np.empty((len(rows), 4), np.float32)
        for c, (dx, dy) in enumerate(((0, 0), (1, 0), (0, 1), (1, 1))):
            index[:, c] = (self.start[page] + np.clip(x0[:, 1] + dy, 0, height - 1) * width
                           + np.clip(x0[:, 0] + dx, 0, width - 1))
            weight[:, c] = (t[:, 0] if dx else 1 - t[:, 0]) * (t[:, 1] if dy else 1 - t[:, 1])
        weight[np.isnan(np.take(self.level[:, 0], index))] = 0.0
        return rows, index, weight

    def read_taps(self, taps, tested=None):
        """``read`` at hits whose ``taps`` are known (chunks of them on every core at once)."""
        count, rows, index, weight = taps
        out = [(np.zeros((count, 3)), np.zeros(count, bool)) for _ in range(self.fields)]
        tested = np.ones(self.fields, bool) if tested is None else np.asarray(tested, bool)
        starts = list(range(0, len(rows), LOOKUP_CHUNK))

        def work(k):
            sl = slice(starts[k], starts[k] + LOOKUP_CHUNK)
            w = weight[sl]
            wsum = w.sum(axis=1)
            total = np.einsum("rc,rck->rk", w, np.take(self.texels, index[sl], axis=0), optimize=True)
            good = np.repeat((wsum > 0)[:, None], self.fields, axis=1)
            if tested.any():
                # Texels that differ hold an edge (a shadow, the ceiling a flush lamp lights from
                # behind: 40x its visible neighbours in the Cornell box), which their footprint
                # averages: there the hit traces its own rays.
                level = np.take(self.level, index[sl], axis=0)  # (R, 4, F), NaN on uncovered texels
                low = np.fmin.reduce(level, axis=1)  # fmin and fmax skip NaN (all NaN: wsum is 0)
                high = np.fmax.reduce(level, axis=1)
                good &= ~tested[None, :] | (low >= LOOKUP_CONTRAST * high)
            at = rows[sl]
            for f, (e, ok) in enumerate(out):
                g = good[:, f]
                e[at[g]] = np.pi * total[g, 3 * f:3 * f + 3] / wsum[g, None]
                ok[at[g]] = True

        run_chunks(work, len(starts), getattr(self.tracer, "threads", 1))
        return out

    def irradiance(self, y: np.ndarray, ny: np.ndarray, prim: np.ndarray):
        """The first field's (direct light's) E (H, 3) W/m^2 and ok (H,): ``read``."""
        return self.read(y, ny, prim)[0]


def sun_shadow_method(settings: BakeSettings, sun, texels: int) -> str:
    """How a bake shadows one sun: ``settings.sun_shadows``, or for "auto" the shadow map
    (AUTO_MAP) where the sun's shadow rays (texels x rays per texel) would cost more than
    rendering and filtering the map (MAP_COST_IN_RAYS x its texels), rays otherwise."""
    if settings.sun_shadows != "auto":
        return settings.sun_shadows
    rays = texels * direct.light_sample_count(sun, settings)
    return AUTO_MAP if rays > MAP_COST_IN_RAYS * settings.shadow_map_size ** 2 else "rays"


def prim_offsets(casters, usable) -> dict:
    """{id(mesh): index of its first triangle in the ray scene}: casters' usable triangles in order."""
    base, offsets = 0, {}
    for m in casters:
        offsets[id(m)] = base
        base += int(usable[id(m)].sum())
    return offsets


def page_images(pages_texels, values):
    """Per page, the texels' values scattered onto it: ((H, W, C) float32, (H, W) covered) pairs.
    values: (N, C), the valid texels of every page in order."""
    offset = 0
    for page, width, height, cover, valid, uv_page, members in pages_texels:
        count = int(valid.sum())
        image = np.zeros((height * width, values.shape[1]), np.float32)
        mask = np.zeros(height * width, bool)
        image[cover.texel[valid]] = values[offset:offset + count]
        mask[cover.texel[valid]] = True
        offset += count
        yield image.reshape(height, width, -1), mask.reshape(height, width)


def lightmap_lookup(scene: BakeScene, pages_texels, values, like=None) -> LightmapLookup:
    """Pages of texel values (N, 3 F), dilated by two texels, and, per ray-scene triangle,
    where it lies on them: for gather hits to read (LightmapLookup).  like: an earlier lookup
    of the same bake, whose triangles' places are kept (only the values are new)."""
    pages, covered = [], []
    for image, mask in page_images(pages_texels, values):
        image, mask = post.dilate(image, mask, 2)
        pages.append(image)
        covered.append(mask)
    if like is not None:
        return like.with_pages(pages, covered)
    tracer, targets, usable = scene.tracer, scene.targets, scene.usable
    count = len(tracer.triangles)
    prim_page = np.full(count, -1, np.int64)
    prim_uv = np.zeros((count, 3, 2))
    prim_side = np.ones(count)
    prim_base = prim_offsets(scene.casters, usable)
    for index, entry in enumerate(pages_texels):
        for i, uv_px in entry[-1]:
            m = targets[i]
            ok = usable[id(m)]
            prims = prim_base[id(m)] + np.arange(int(ok.sum()))
            prim_page[prims] = index
            prim_uv[prims] = uv_px[ok]
            shading = m.corner_normals[ok].sum(axis=1)
            facing = np.einsum("ij,ij->i", shading, tracer.face_normals[prims], optimize=True)
            prim_side[prims] = np.where(facing < 0, -1.0, 1.0)
    return LightmapLookup(tracer, prim_page, prim_uv, prim_side, pages, covered)


def texel_values(pages_texels, pages) -> np.ndarray:
    """(N, C) values of per-page (H, W, C) images at the valid texels of every page, in order."""
    parts = []
    for (page, width, height, cover, valid, uv_page, members), image in zip(pages_texels, pages):
        parts.append(np.asarray(image, np.float32).reshape(height * width, -1)[cover.texel[valid]])
    return np.concatenate(parts)


def specular_layers(scene) -> np.ndarray | None:
    """(T, 2) the ray scene's triangles' specular layers (MeshSnapshot.specular), or None."""
    if all(m.specular is None for m in scene.casters):
        return None
    none = np.array(principled.NO_LAYER, np.float32)
    return np.concatenate([(np.broadcast_to(none, (len(m.triangles), 2)) if m.specular is None else m.specular)
                           [scene.usable[id(m)]] for m in scene.casters])


def albedo_lookup(albedo_pages, pages_texels, lookup):
    """A LightmapLookup of the texels' albedo (pages_texels' order), or None without pages; its
    reads give pi x albedo, as they give E from E / pi.  lookup: the bake's lightmap lookup
    maker (it keeps the triangles' places of its first lookup)."""
    if albedo_pages is None:
        return None
    return lookup(texel_values(pages_texels, albedo_pages), direct=False)


@dataclass
class BakeScene:
    """What one bake lights and traces, after the input checks.

    meshes: the checked meshes (those with faces).  targets: those baked.  casters: those in
    the ray scene (they cast shadows or are baked).  usable: {id(mesh): (T,) bool} triangles
    with an area.  emissive: (mesh, (T,) bool) for each mesh with usable emissive triangles.
    lights: the lights with power.  sky: a kernels.skylight.SkySpec or None.  tracer: the ray
    scene of the casters (``ray_scene``), once built.
    """

    meshes: list
    targets: list
    casters: list
    usable: dict
    emissive: list
    lights: list
    sky: object = None
    tracer: Tracer | None = None


@dataclass
class BakeRun:
    """One bake's settings and running state: its random stream (drawn from in stage order), its
    phase clock, the user's cancel test and the unwrap and sky cache folder."""

    settings: BakeSettings
    rng: np.random.Generator
    phases: Phases
    cancelled: object = None
    cache_dir: str | None = None

    def check_cancel(self):
        if self.cancelled is not None and self.cancelled():
            raise Cancelled()


@dataclass
class BakeTexels:
    """Every page's texels, in page order.

    sizes: (width, height) of every page of the layout.
    pages: per page with texels (page, width, height, Coverage, valid (N,) bool, uv_px (T, 3, 2),
    members [(target index, uv_px)]).  points, normals, geo: (V, 3) of the V valid texels of every page
    in order (world, metres; unit shading normals; unit geometric normals on their side).
    footprints: their texels.Footprint.  leak_moved, buried: texels moved out of a leak, and
    texels left inside geometry (dropped).
    """

    sizes: list
    pages: list
    points: np.ndarray
    normals: np.ndarray
    geo: np.ndarray
    footprints: texels.Footprint
    leak_moved: int
    buried: int


@dataclass
class DirectPass:
    """The direct pass's result: light (V, 3) float32 E / pi at the texels, the emitters
    (direct.EmitterSet or None), {id(sun): method} of the suns that cast shadows, its shadow
    rays and seconds."""

    light: np.ndarray
    emitters: object
    sun_methods: dict
    rays: int
    seconds: float


def bake_scene(meshes: list[MeshSnapshot], lights: list[LightSnapshot], sky, warnings: list) -> BakeScene:
    """The bake's meshes and lights sorted by role; BakeError where nothing can be baked or lit."""
    meshes = check_meshes(meshes, warnings)
    targets = [m for m in meshes if m.bake]
    if not targets:
        raise BakeError("nothing to bake: no visible mesh object with faces is included in the bake")
    usable = {id(m): usable_triangles(m) for m in meshes}
    empty = [m.name for m in targets if not usable[id(m)].any()]
    if empty:
        warnings.append(f"{', '.join(empty[:5])}{' ...' if len(empty) > 5 else ''}: every face has zero area, "
                        "so no texels")
    dropped = sum(int((~usable[id(m)]).sum()) for m in targets if usable[id(m)].any())
    if dropped:
        warnings.append(f"{dropped} zero-area or degenerate triangles get no texels")
    emissive_tris = []
    for m in meshes:
        e = (m.emission.max(axis=1) > 0) & usable[id(m)]
        if e.any():
            emissive_tris.append((m, e))
    active_lights = emitting_lights(lights, warnings)
    if not active_lights and not emissive_tris and sky is None:
        if lights:
            raise BakeError(f"no light emits: {len(lights)} light(s) of zero power or size and no emissive surface")
        raise BakeError("the scene has no lights and no emissive surfaces: there is nothing to bake")
    casters = [m for m in meshes if m.casts_shadows or m.bake]
    return BakeScene(meshes, targets, casters, usable, emissive_tris, active_lights, sky)


def ray_scene(scene: BakeScene) -> Tracer:
    """The tracer of the casters' usable triangles, in order (prim_offsets numbers them)."""
    vertex_blocks, triangle_blocks, base = [], [], 0
    for m in scene.casters:
        ok = scene.usable[id(m)]
        vertex_blocks.append(m.positions)
        triangle_blocks.append(m.triangles[ok] + base)
        base += len(m.positions)
    return Tracer(np.concatenate(vertex_blocks), np.concatenate(triangle_blocks))


def page_members(targets: list, page_sizes: list) -> dict:
    """{page: [(target index, uv_px (T, 3, 2) in texels of the page)]}; BakeError for a target
    without lightmap UVs."""
    members: dict[int, list] = {}
    for i, m in enumerate(targets):
        if m.lightmap_uv is None or m.page is None or not (0 <= m.page < len(page_sizes)):
            raise BakeError(f"{m.name}: has no lightmap UVs; unwrap before baking")
        width, height = page_sizes[m.page]
        uv_px = m.lightmap_uv * np.array([width, height], np.float32)
        members.setdefault(m.page, []).append((i, uv_px))
    return members


def page_texels(run: BakeRun, scene: BakeScene, members: dict, page_sizes: list) -> BakeTexels:
    """Every page's texels placed on their triangles and moved out of leaks (texels.py)."""
    tracer = scene.tracer
    pages_texels = []
    all_points, all_normals, all_geo, all_footprints = [], [], [], []
    leak_moved = leak_buried = 0
    for page, page_members_ in sorted(members.items()):
        width, height = page_sizes[page]
        uv_blocks, world_blocks, normal_blocks = [], [], []
        for i, uv_px in page_members_:
            m = scene.targets[i]
            ok = scene.usable[id(m)]
            uv_blocks.append(uv_px[ok])
            world_blocks.append(m.positions[m.triangles[ok]])
            normal_blocks.append(m.corner_normals[ok])
        uv_page = np.concatenate(uv_blocks)
        world = np.concatenate(world_blocks).astype(np.float64)
        corner_normals = np.concatenate(normal_blocks).astype(np.float64)
        placed = texels.place_texels(uv_page, world, corner_normals, width, height)
        cover, normals, geo = placed.cover, placed.normals, placed.geo
        size = texels.texel_world_size(uv_page, world)[cover.triangle]
        points, pulled = texels.reach_from_inside(tracer, placed.points, placed.inner, geo)
        points, valid, moved, clear = texels.fix_leaks(tracer, points, normals, geo, size, run.rng)
        # Direct light averages over a texel's footprint (as Cycles' bake does) where no
        # surface crosses it; a texel at a wall's foot keeps its one leak-free point.
        all_footprints.append(texels.texel_footprint(uv_page, world, cover).pinned(clear & ~pulled).take(valid))
        leak_moved += int(moved.sum())
        leak_buried += int((~valid).sum())
        pages_texels.append((page, width, height, cover, valid, uv_page, page_members_))
        all_points.append(points[valid])
        all_normals.append(normals[valid])
        all_geo.append(geo[valid])
        run.check_cancel()
    return BakeTexels(page_sizes, pages_texels, np.concatenate(all_points), np.concatenate(all_normals), np.concatenate(all_geo),
                      texels.Footprint.concatenate(all_footprints), leak_moved, leak_buried)


def emitter_set(scene: BakeScene):
    """The emissive triangles as one direct.EmitterSet, or None without any."""
    if not scene.emissive:
        return None
    # Each emissive triangle's primitive id in the tracer (casters' usable triangles in order).
    prim_base = prim_offsets(scene.casters, scene.usable)
    usable = scene.usable
    ids = [prim_base[id(m)] + np.cumsum(usable[id(m)])[e] - 1 if id(m) in prim_base
           else np.full(int(e.sum()), -1) for m, e in scene.emissive]
    return direct.EmitterSet(
        np.concatenate([m.positions[m.triangles[e]] for m, e in scene.emissive]),
        np.concatenate([m.emission[e] for m, e in scene.emissive]),
        np.concatenate(ids), traced=all(id(m) in prim_base for m, _ in scene.emissive))


def sun_shadow_maps(settings: BakeSettings, scene: BakeScene, found: BakeTexels, sun_methods: dict) -> dict:
    """{id(sun): (V,) visibility} of the suns that ``sun_methods`` shadows by a map."""
    maps = {}
    for sun in [l for l in scene.lights if sun_methods.get(id(l), "rays") != "rays"]:
        visibility, _, _ = shadowmap.sun_visibility(
            scene.tracer, -np.asarray(sun.direction), found.points, found.normals, sun_methods[id(sun)],
            settings.shadow_map_size, settings.shadow_precision, settings.cascades,
            settings.focus, settings.view_dir)
        maps[id(sun)] = visibility
    return maps


class LookupMaker:
    """Lightmap lookups of the bake's texels (``lightmap_lookup``), made only if gather hits read
    them: lookup(indirect=None, direct=True) holds the direct light (unless ``direct`` is False)
    and then ``indirect`` (V, 3) as fields.  Every lookup keeps the triangles' places of the first."""

    def __init__(self, scene: BakeScene, found: BakeTexels, direct_light: np.ndarray):
        self.scene, self.found, self.direct_light = scene, found, direct_light
        self.first = None

    def __call__(self, indirect=None, direct=True) -> LightmapLookup:
        values = [self.direct_light] if direct else []
        values += [] if indirect is None else [indirect]
        made = lightmap_lookup(self.scene, self.found.pages, np.concatenate(values, axis=1), like=self.first)
        if self.first is None:
            self.first = made
        return made


def direct_pass(run: BakeRun, scene: BakeScene, found: BakeTexels, part=None, rows=None) -> DirectPass:
    """The lights' and the emitters' direct light at the texels (kernels.direct), suns shadowed
    by rays or by a shadow map (``sun_shadow_method``); ``part``: DirectOptions.part; ``rows``:
    None, or the indices of the only texels lit (the light is theirs, in that order)."""
    settings, phases = run.settings, run.phases
    emitters = emitter_set(scene)
    sun_methods = {id(sun): sun_shadow_method(settings, sun, len(found.points))
                   for sun in scene.lights if sun.kind == "SUN" and sun.casts_shadows}
    sun_maps = {}
    if any(method != "rays" for method in sun_methods.values()):
        phases.begin("shadow map")
        sun_maps = sun_shadow_maps(settings, scene, found, sun_methods)
        run.check_cancel()
        phases.begin("direct")
    rays_before = scene.tracer.ray_count
    t0 = time.perf_counter()
    receivers = direct.Receivers(found.points, found.normals, found.geo, found.footprints)
    if rows is not None:
        receivers = direct.Receivers(found.points[rows], found.normals[rows], found.geo[rows],
                                     found.footprints.take(rows))
        sun_maps = {key: visibility[rows] for key, visibility in sun_maps.items()}
    light = direct.direct_light(scene.tracer, receivers,
                                direct.LightSources(scene.lights, emitters, sun_maps), settings, run.rng,
                                direct.DirectOptions(phases.report, run.cancelled, part=part))
    seconds = time.perf_counter() - t0
    if light is None:
        raise Cancelled()
    return DirectPass(light, emitters, sun_methods, scene.tracer.ray_count - rays_before, seconds)


def indirect_pass(run: BakeRun, scene: BakeScene, found: BakeTexels, lit: DirectPass, albedo_pages=None):
    """The texels' indirect light (V, 3) E / pi and the indirect pass's stats (kernels.indirect)."""
    settings, sky = run.settings, scene.sky
    lookup = LookupMaker(scene, found, lit.light)
    albedo = np.concatenate([m.albedo[scene.usable[id(m)]] for m in scene.casters]).astype(np.float32)
    sky_photons = None
    if sky is not None and not sky.prt and settings.bounces >= 2:  # the sky's bounces 2..N
        sky_photons = skylight.SkyPhotonSource(sky, cache_dir=run.cache_dir)
    out = indirect.indirect_light(scene.tracer, found.points, found.normals, found.geo, scene.lights, lit.emitters,
                                  albedo,
                                  dict(preset=settings.indirect, bounces=settings.bounces,
                                       photons=settings.photons, cut_threshold=settings.cut_threshold,
                                       clusters=settings.clusters, texels_per_cluster=settings.texels_per_cluster,
                                       gather_rays=settings.gather_rays,
                                       bounce_source=settings.bounce_source), run.rng,
                                  progress=run.phases.report, cancelled=run.cancelled, sky=sky_photons,
                                  lightmap_lookup=lookup,
                                  albedo_lookup=albedo_lookup(albedo_pages, found.pages, lookup),
                                  layers=principled.Layers.of(specular_layers(scene)))
    if out is None:
        raise Cancelled()
    return out


def sky_pass(run: BakeRun, scene: BakeScene, found: BakeTexels):
    """The sky's light at the texels (V, 3) E / pi and its SH transfer (skylight.static_sky_light)."""
    settings, sky = run.settings, scene.sky
    reflect = None
    if sky.interreflection or settings.bounces > 0:  # sky light feeds the bounce
        reflect = {"albedo_per_triangle": np.concatenate([m.albedo[scene.usable[id(m)]] for m in scene.casters])}
    return skylight.static_sky_light(
        scene.tracer, found.points, found.normals, found.geo, sky, rays=settings.sky_rays, rng=run.rng,
        interreflection=reflect, cache_dir=run.cache_dir, traced=not sky.prt)


def finish_pages(scene: BakeScene, found: BakeTexels, light, transfer, settings: BakeSettings):
    """Dilated, seam-stitched pages of ``light`` (V, 3) and, with a sky ``transfer`` (V, ...), its
    pages: (pages, coverages, transfer_pages (None where the sky reaches no texel), the names of
    the objects the sky reaches)."""
    targets, usable = scene.targets, scene.usable
    pages, coverages, transfer_pages = [], [], []
    sky_reached: set = set()
    offset = 0
    flat_t = None if transfer is None else transfer.reshape(len(transfer), -1)
    transfer_images = None if transfer is None else page_images(found.pages, flat_t)
    for (page, width, height, cover, valid, uv_page, members), (image, mask) in zip(
            found.pages, page_images(found.pages, light)):
        count = int(valid.sum())
        offset += count
        filled, _ = post.dilate(image, mask, max(settings.padding, 1) + 2)
        seam_a, seam_b = [], []
        for i, uv_px in members:
            m = targets[i]
            a, b2 = post.seam_points(m.triangles, uv_px, m.corner_normals)
            seam_a.append(a)
            seam_b.append(b2)
        seam_a, seam_b = np.concatenate(seam_a), np.concatenate(seam_b)
        filled = post.stitch_seams(filled, seam_a, seam_b)
        pages.append(filled)
        coverages.append(mask)
        if transfer is not None:
            t_image, _ = next(transfer_images)
            page_t = flat_t[offset - count:offset]
            # Which objects the sky reaches: a texel with any escaping ray has T_00 > 0.
            lit = np.abs(page_t).max(axis=1) > 0.0 if count else np.zeros(0, bool)
            ends = np.cumsum([int(usable[id(targets[i])].sum()) for i, _ in members])
            owner = np.searchsorted(ends, cover.triangle[valid], side="right")
            for j in np.unique(owner[lit]):
                sky_reached.add(targets[members[j][0]].name)
            if not lit.any():  # no page for what the sky cannot reach
                transfer_pages.append(None)
                continue
            t_image, _ = post.dilate(t_image, mask, max(settings.padding, 1) + 2)
            t_image = post.stitch_seams(t_image, seam_a, seam_b, nonnegative=False)
            transfer_pages.append(t_image.reshape((height, width) + transfer.shape[1:]))
    return pages, coverages, transfer_pages, sky_reached


@dataclass
class BakeStart:
    """A bake up to its light: the run, the checked scene with its ray scene, the texels and the
    warnings so far (``begin``)."""

    run: BakeRun
    scene: BakeScene
    found: BakeTexels
    warnings: list


def begin(meshes: list[MeshSnapshot], lights: list[LightSnapshot], settings: BakeSettings, layout_pages,
          progress=None, cancelled=None, sky=None, cache_dir: str | None = None) -> BakeStart:
    """The stages before the light, in order: check the snapshots (bake_scene), build the ray
    scene, place the texels (page_texels).  Every part of a bake split over machines
    (kernels.farm) begins with them and so draws the same random stream."""
    validate_settings(settings)
    meshes, lights, settings = local_frame(meshes, lights, settings)
    warnings: list[str] = []
    run = BakeRun(settings, np.random.default_rng(settings.seed), Phases(progress), cancelled, cache_dir)
    phases = run.phases
    phases.begin("snapshot checks")
    scene = bake_scene(meshes, lights, sky, warnings)
    phases.begin("ray scene")
    scene.tracer = ray_scene(scene)
    run.check_cancel()
    phases.begin("pages")
    page_sizes = [tuple(p) for p in layout_pages]
    members = page_members(scene.targets, page_sizes)
    phases.begin("texels")
    found = page_texels(run, scene, members, page_sizes)
    return BakeStart(run, scene, found, warnings)


def bake(meshes: list[MeshSnapshot], lights: list[LightSnapshot], settings: BakeSettings,
         layout_pages, progress=None, cancelled=None, sky=None, cache_dir: str | None = None,
         albedo_pages=None) -> BakeResult:
    """Bake direct light (and with ``settings.bounces`` indirect, with ``sky`` sky light) into
    lightmap pages: ``begin``, then light the texels (direct_pass, then ``light_and_finish``).

    Each baked mesh carries ``lightmap_uv`` in [0, 1] of its ``page``;
    layout_pages: (width, height) per page, from ``layout``.
    sky: a kernels.skylight.SkySpec or None.  Its light is added to the texels
    at its time of day, or, with ``sky.prt``, kept as per-texel SH transfer
    pages (BakeResult.transfer_pages) so the add-on can relight it.
    Raises BakeError on bad input, Cancelled on cancel.
    """
    start = begin(meshes, lights, settings, layout_pages, progress, cancelled, sky, cache_dir)
    start.run.phases.begin("direct")
    lit = direct_pass(start.run, start.scene, start.found)
    return light_and_finish(start, lit, albedo_pages)


def light_and_finish(start: BakeStart, lit: DirectPass, albedo_pages=None) -> BakeResult:
    """The bake after its direct light ``lit``: indirect and sky light, then the pages dilated
    and stitched (``finish``)."""
    run, scene, found = start.run, start.scene, start.found
    settings, sky, phases = run.settings, scene.sky, run.phases
    light, indirect_stats, transfer = lit.light, None, None
    if settings.bounces > 0:
        phases.begin("indirect")
        extra, indirect_stats = indirect_pass(run, scene, found, lit, albedo_pages)
        light = light + extra
    if sky is not None:
        phases.begin("sky")
        sky_light, transfer = sky_pass(run, scene, found)
        if not sky.prt:
            light = light + sky_light
        run.check_cancel()
    return finish(start, lit, light, transfer, indirect_stats)


def finish(start: BakeStart, lit: DirectPass, light, transfer, indirect_stats) -> BakeResult:
    """The texels' ``light`` (V, 3) (and the sky's ``transfer``) as dilated, seam-stitched pages,
    with the bake's stats."""
    run, scene, found, warnings = start.run, start.scene, start.found, list(start.warnings)
    run.phases.begin("post")
    pages, coverages, transfer_pages, sky_reached = finish_pages(scene, found, light, transfer, run.settings)
    run.phases.end()
    stats = bake_stats(run, scene, found, lit, indirect_stats, int(sum(c.sum() for c in coverages)))
    if transfer is not None:
        stats["sky_unreached_objects"] = [m.name for m in scene.targets if m.name not in sky_reached]
        if not sky_reached:
            warnings.append("the sky reaches none of the baked objects: no sky transfer pages")
    result = BakeResult(pages, coverages, stats, warnings)
    result.transfer_pages = transfer_pages if transfer is not None else None
    return result


def bake_stats(run: BakeRun, scene: BakeScene, found: BakeTexels, lit: DirectPass, indirect_stats,
               texel_count: int) -> dict:
    """The bake's stats: seconds per phase (the indirect pass's in the 2009 talk's phases) and counts."""
    phase_seconds = dict(run.phases.seconds)
    tracer, emitters, sun_methods = scene.tracer, lit.emitters, lit.sun_methods
    if indirect_stats is not None:
        # The 2009 talk's table: kd-tree, photon tracing, direct, illumination cut, ...
        phase_seconds.pop("indirect", None)
        phase_seconds.update(indirect_stats.get("phase_seconds", {}))
    stats = {
        "phase_seconds": phase_seconds,
        "rays": {"total": tracer.ray_count, "direct": lit.rays,
                 "direct_rays_per_second": lit.rays / max(lit.seconds, 1e-9)},
        "texels": texel_count,
        "pages": [list(s) for s in found.sizes],
        "objects": len(scene.targets),
        "triangles": int(sum(len(m.triangles) for m in scene.meshes)),
        "lights": len(scene.lights),
        "emissive_triangles": 0 if emitters is None else len(emitters),
        "leak_fixed_texels": found.leak_moved,
        "buried_texels": found.buried,
        "peak_memory_mb": peak_memory_mb(),
        "phase_peak_memory_mb": dict(run.phases.memory.peaks),
        "threads": tracer.threads,
        "bounces": run.settings.bounces,
        "sun_shadows": {l.name: sun_methods[id(l)] for l in scene.lights if id(l) in sun_methods},
    }
    if indirect_stats is not None:
        stats["indirect"] = {k: v for k, v in indirect_stats.items() if k not in ("phase_seconds", "texel noise")}
    return stats


@dataclass
class Layout:
    """Where every object's lightmap lives.

    pages: (width, height) per page.  uv: per object (T, 3, 2) float32 in [0, 1]
    of its page, or None for an object that could not be laid out.  shared: per object None,
    or (reference, scale (2,), offset (2,)) where its unit (its instance) scales the reference
    unit's unwrap: its page UVs are the matching reference member's page UVs x scale + offset.
    """

    pages: list
    page: list
    uv: list
    kept: list  # True: the object's own lightmap unwrap was kept (only moved into the atlas)
    density: list
    unwrapped: int
    warnings: list
    shared: list = field(default_factory=list)
    # per object None, or (member, scale, offset) where it shares the mesh of another member of its
    # unit (two pieces of one collection): its page UVs are that member's x scale + offset
    member_shared: list = field(default_factory=list)


def layout_units(meshes: list[MeshSnapshot]) -> tuple[list[list[int]], list[int], list[float]]:
    """(units, reference, size): the meshes grouped into units laid out as one rectangle (a mesh
    alone, or one instance of a ``shared_layout`` block, its members by name), per unit the
    unit whose unwrap it uses (itself, or the smallest instance of its block, which the others
    scale up), and each unit's size in texels at density 1 (sqrt of area x Resolution Scale^2)."""
    units, blocks, where = [], [], {}
    for i, m in enumerate(meshes):
        key = m.shared_layout[:2] if m.shared_layout is not None else None
        if key is None or key not in where:
            if key is not None:
                where[key] = len(units)
            units.append([])
            blocks.append(key[0] if key is not None else None)
        units[where[key] if key is not None else -1].append(i)
    for unit in units:
        unit.sort(key=lambda i: meshes[i].shared_layout[2] if meshes[i].shared_layout else "")
    size = [float(np.sqrt(sum(meshes[i].world_area() * meshes[i].resolution_scale ** 2 for i in u))) for u in units]
    members = [tuple(meshes[i].shared_layout[2] for i in u) if blocks[k] else () for k, u in enumerate(units)]
    best: dict = {}
    for u, block in enumerate(blocks):
        if block is not None and (block not in best or size[u] < size[best[block]]):
            best[block] = u
    reference = [best[b] if b is not None and members[best[b]] == members[u] else u for u, b in enumerate(blocks)]
    return units, reference, size


def _mesh_chart(m: MeshSnapshot, density: float, settings: BakeSettings, cache_dir, warnings: list):
    """(chart (T, 3, 2) in texels, rect (w, h), kept, density, unwrapped now) of one mesh."""
    ok = usable_triangles(m)
    if m.lightmap_uv is not None:
        own = _own_page_size(m, ok, settings)
        if atlas.existing_uv_is_valid(m.lightmap_uv, ok, own):
            return m.lightmap_uv * own, (own, own), True, density, False
        warnings.append(f"{m.name}: its lightmap UVs overlap or leave [0, 1]; unwrapped anew")
    key = m.content_key(density, settings.padding, settings.page_size)
    chart = atlas.unwrap(m.positions, m.triangles, density, settings.padding, settings.page_size, cache_dir, key)
    if chart.density < density * 0.999:
        warnings.append(f"{m.name}: texel density lowered to {chart.density:.3g}/m to fit one page")
    return chart.uv, (chart.width, chart.height), False, chart.density, not chart.from_cache


def _member_charts(meshes, unit: list[int], fitted, settings: BakeSettings, cache_dir, warnings: list):
    """Per member of a unit, (chart, rect, kept, density, unwrapped now, its mesh's reference
    member, factor): members that share a mesh (``shared_layout``'s fourth entry) use the
    smallest one's unwrap, scaled to their size."""
    key = [meshes[i].shared_layout[3] if meshes[i].shared_layout and len(meshes[i].shared_layout) > 3 else None
           for i in unit]
    size = [np.sqrt(meshes[i].world_area()) * meshes[i].resolution_scale for i in unit]
    first: dict = {}
    for k, name in enumerate(key):
        if name is not None and (name not in first or size[k] < size[first[name]]):
            first[name] = k
    ref = [first[name] if name is not None else k for k, name in enumerate(key)]
    made = {k: (*_mesh_chart(meshes[unit[k]], fitted[unit[k]][0], settings, cache_dir, warnings), k, 1.0)
            for k in range(len(unit)) if ref[k] == k}
    for k in range(len(unit)):
        if ref[k] != k:
            *scaled, factor = _scaled_unit(meshes[unit[k]].name, size[k] / max(size[ref[k]], TINY),
                                           ([made[ref[k]][0]], made[ref[k]][1], [made[ref[k]][2]],
                                            [made[ref[k]][3]], 0), settings, warnings)
            made[k] = (scaled[0][0], scaled[1], scaled[2][0], scaled[3][0], False, ref[k], factor)
    return [made[k] for k in range(len(unit))]


def _unit_chart(meshes, unit: list[int], fitted, settings: BakeSettings, cache_dir, warnings: list):
    """(charts per member, rect, kept per member, density per member, unwraps made, per member
    (its mesh's reference member, factor, offset in the rectangle)) of a unit laid out on its
    own: one mesh's chart, or its members' charts packed into one rectangle."""
    made = _member_charts(meshes, unit, fitted, settings, cache_dir, warnings)
    offsets = [np.zeros(2, np.float32)]
    rect = made[0][1]
    if len(unit) > 1:
        placements, pages = atlas.pack_rectangles([m[1] for m in made], settings.page_size)
        if len(pages) > 1:
            raise BakeError(f"{meshes[unit[0]].shared_layout[1]}: its pieces need more than one lightmap page; "
                            "lower the texel density or raise the page size")
        offsets = [np.array([p.x, p.y], np.float32) for p in placements]
        rect = pages[0]
    charts = [m[0] + b for m, b in zip(made, offsets)]
    members = [(m[5], m[6], b) for m, b in zip(made, offsets)]
    return charts, rect, [m[2] for m in made], [m[3] for m in made], sum(m[4] for m in made), members


def _scaled_unit(name: str, factor: float, made, settings: BakeSettings, warnings: list):
    """The reference unit ``made`` scaled by ``factor`` (at most to a page): (charts, rect, kept,
    densities, factor)."""
    charts, (w, h), kept, densities = made[:4]
    fits = settings.page_size / max(w, h, 1)
    if factor > fits:
        warnings.append(f"{name}: texel density lowered to {densities[0] * fits / factor:.3g}/m to fit one page")
        factor = fits
    rect = (min(int(np.ceil(w * factor)), settings.page_size), min(int(np.ceil(h * factor)), settings.page_size))
    return [c * np.float32(factor) for c in charts], rect, kept, [d * factor for d in densities], factor


def layout(meshes: list[MeshSnapshot], settings: BakeSettings, cache_dir: str | None = None,
           progress=None) -> Layout:
    """Lightmap UVs for every mesh, packed into shared pages.

    A mesh whose ``lightmap_uv`` is valid (inside [0, 1], no two triangles on
    one texel) keeps its unwrap, scaled to the texel density; the others are
    unwrapped by xatlas (cached by content).  The instances of a ``shared_layout`` block share
    one unwrap, each in its own region (Unity's lightmap scale and offset).  Degenerate
    triangles keep whatever UVs xatlas gives them; they get no texels.
    """
    validate_settings(settings)
    warnings: list[str] = []
    fitted = [mesh_density(m, settings) for m in meshes]
    warnings += [w for _, w in fitted if w]
    check_texel_budget(meshes, [d for d, _ in fitted])
    units, reference, size = layout_units(meshes)
    made, factor = {}, [1.0] * len(units)
    for u, unit in enumerate(units):
        if reference[u] == u:
            made[u] = _unit_chart(meshes, unit, fitted, settings, cache_dir, warnings)
        if progress:
            progress("unwrap", (u + 1) / len(units))
    for u, unit in enumerate(units):
        if reference[u] != u:
            name = meshes[unit[0]].shared_layout[1]
            *scaled, factor[u] = _scaled_unit(name, size[u] / max(size[reference[u]], TINY), made[reference[u]],
                                              settings, warnings)
            made[u] = (*scaled, 0, None)
    placements, pages = atlas.pack_rectangles([made[u][1] for u in range(len(units))], settings.page_size)
    n = len(meshes)
    uvs, page_of, kept, densities, shared = [None] * n, [0] * n, [False] * n, [0.0] * n, [None] * n
    member_shared = [None] * n
    for u, unit in enumerate(units):
        place, ref = placements[u], placements[reference[u]]
        size_px = np.array(pages[place.page], np.float64)
        corner = np.array([place.x, place.y], np.float64)
        for k, (r, f, b) in enumerate(made[u][5] or ()):
            if r != k:  # the same mesh as member r: its UVs x f + offset, in this unit
                offset = ((b + corner) - f * (made[u][5][r][2] + corner)) / size_px
                member_shared[unit[k]] = (unit[r], np.array([f, f]), offset)
        for k, i in enumerate(unit):
            chart = made[u][0][k]
            uvs[i] = ((chart + np.array([place.x, place.y], np.float32)) / size_px.astype(np.float32)).astype(np.float32)
            page_of[i], kept[i], densities[i] = place.page, made[u][2][k], made[u][3][k]
            if reference[u] != u:
                scale = factor[u] * np.array(pages[ref.page], np.float64) / size_px
                offset = (np.array([place.x, place.y]) - factor[u] * np.array([ref.x, ref.y])) / size_px
                shared[i] = (units[reference[u]][k], scale, offset)
    unwrapped = sum(made[u][4] for u in range(len(units)) if reference[u] == u)
    return Layout(pages, page_of, uvs, kept, densities, unwrapped, warnings, shared, member_shared)


def _own_page_size(mesh: MeshSnapshot, ok: np.ndarray, settings: BakeSettings) -> int:
    """Page size for a user's own lightmap UVs at the scene's texel density."""
    uv = mesh.lightmap_uv[ok].astype(np.float64)
    uv_area = 0.5 * np.abs((uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1])
                           - (uv[:, 1, 1] - uv[:, 0, 1]) * (uv[:, 2, 0] - uv[:, 0, 0])).sum()
    world = float(mesh.triangle_areas()[ok].sum())
    side = np.sqrt(world / max(uv_area, 1e-12)) * settings.texel_density * mesh.resolution_scale
    side = int(np.clip(np.ceil(side / 4) * 4, 16, settings.page_size))
    return side
