"""The bake's input: plain numpy snapshots of meshes and lights, no bpy.

Everything is world space, metres.  Radiometric quantities follow Cycles:
light ``power`` already includes colour, energy and exposure.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from .numerics import TINY
from .presets import PRESETS


class BakeError(Exception):
    """Bad input or a failed bake; the message is meant for the user."""


@dataclass
class MeshSnapshot:
    """One evaluated mesh object.

    positions: (V, 3) float64 world space, metres.
    triangles: (T, 3) int32 vertex indices.
    corner_normals: (T, 3, 3) float32 world-space split normals per triangle corner.
    albedo: (T, 3) float32 diffuse base colour per triangle (linear).
    emission: (T, 3) float32 emitted radiance per triangle, W/(m^2 sr) (colour x strength).
    lightmap_uv: (T, 3, 2) float32 lightmap UVs per corner in [0, 1] of ``page``, or None.
    specular: (T, 2) float32 (roughness, IOR) of each triangle's Principled specular layer,
    roughness < 0 where it has none Zenith models (kernels.principled), or None: none at all.
    shared_layout: (block, instance, member) where meshes share one lightmap unwrap: every
    instance of a block (an object of a shared mesh, a collection instance) holds the same
    members (its pieces) and gets its own region, the block's unwrap scaled and moved there.
    """

    name: str
    positions: np.ndarray
    triangles: np.ndarray
    corner_normals: np.ndarray
    albedo: np.ndarray
    emission: np.ndarray
    local_positions: np.ndarray | None = None
    lightmap_uv: np.ndarray | None = None
    page: int | None = None
    bake: bool = True
    casts_shadows: bool = True
    resolution_scale: float = 1.0
    shared_layout: tuple[str, str, str] | None = None
    specular: np.ndarray | None = None

    def content_key(self, *extra) -> str:
        """Hash of the mesh's object-space shape, so re-bakes reuse unwraps."""
        h = hashlib.sha1()
        local = self.local_positions if self.local_positions is not None else self.positions
        for array in (np.ascontiguousarray(local, np.float32), np.ascontiguousarray(self.triangles, np.int32)):
            h.update(str(array.shape).encode())
            h.update(array.tobytes())
        # World scale changes texel density, so it is part of the key.
        h.update(np.float64(self.world_area() / max(self.local_area(), TINY)).round(6).tobytes())
        h.update(repr(extra).encode())
        return h.hexdigest()

    def triangle_areas(self, positions=None) -> np.ndarray:
        p = self.positions if positions is None else positions
        a, b, c = (p[self.triangles[:, i]] for i in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)

    def world_area(self) -> float:
        return float(self.triangle_areas().sum())

    def local_area(self) -> float:
        if self.local_positions is None:
            return self.world_area()
        return float(self.triangle_areas(self.local_positions).sum())


@dataclass
class LightSnapshot:
    """One Blender light in Cycles' units.

    power: (3,) W for point, spot and area lights (colour x energy x 2^exposure);
        W/m^2 for the sun (its strength).
    position: (3,) world, metres.  direction: (3,) unit, the way the light points (-Z local).
    axis_u, axis_v: (3,) unit local X and Y in world space (area lights).
    radius: point/spot radius, metres.  soft_falloff: Blender's Soft Falloff (its default): a
        point light with a radius is a disk facing the shading point, not a sphere (Cycles'
        kernel/light/point.h; spot lights stay spheres).  spot_size: full cone angle, rad.
    sun_angle: full angular diameter, rad.  size_u, size_v: area light extents, metres.
    spread: area light spread, rad.  normalize: area power divided by area.
    samples: shadow rays per texel for this light (scaled by the preset).
    """

    name: str
    kind: str
    power: np.ndarray
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    direction: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    axis_u: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    axis_v: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    radius: float = 0.0
    soft_falloff: bool = True
    spot_size: float = np.pi / 4
    spot_blend: float = 0.15
    sun_angle: float = 0.0
    shape: str = "SQUARE"
    size_u: float = 1.0
    size_v: float = 1.0
    spread: float = np.pi
    normalize: bool = True
    samples: int = 1
    casts_shadows: bool = True


@dataclass
class BakeSettings:
    """Quality and layout knobs of one bake (the preset fills them)."""

    texel_density: float = 10.0  # texels per metre
    page_size: int = 1024
    padding: int = 2
    shadow_samples: int = 16  # rays per texel for soft and area lights
    emissive_samples: int = 16  # rays per texel towards emissive meshes
    seed: int = 1
    sky_rays: int = 64  # hemisphere rays per texel for sky light (PRT transfer)
    bounces: int = 0  # diffuse bounces of indirect light; 0 is direct light only
    indirect: str = "preview"  # the indirect pass's quality preset (kernels.indirect.PRESETS)
    photons: int | None = None  # overrides the indirect preset's photon count
    cut_threshold: float | None = None  # ... its illumination-cut error threshold
    clusters: int | None = None  # ... its final-gather cluster count (else texels / texels_per_cluster)
    texels_per_cluster: int | None = None  # ... its texels per final-gather cluster
    gather_rays: int | None = None  # ... its rays per gather
    bounce_source: str = "auto"  # bounces 2..N: "auto" or "photons" (BOUNCE_SOURCES)
    sun_shadows: str = "rays"  # or a shadow-map filter (pcf, vsm, esm, esm-log, evsm2, evsm4), or auto
    shadow_precision: str = "fp32"
    shadow_map_size: int = 2048
    cascades: int = 1
    focus: tuple | None = None  # viewer position and direction for cascades
    view_dir: tuple | None = None

    @staticmethod
    def preset(name: str, **overrides) -> "BakeSettings":
        """The settings of preset ``name`` (kernels.presets), with the overrides that are not None."""
        if name not in PRESETS:
            raise BakeError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
        values = dict(PRESETS[name]["bake"], indirect=name)
        values.update({k: v for k, v in overrides.items() if v is not None})
        return BakeSettings(**values)


SUN_SHADOW_METHODS = ("rays", "pcf", "vsm", "esm", "esm-log", "evsm2", "evsm4", "auto")
BOUNCE_SOURCES = ("auto", "photons")  # where gather hits find the light of bounces 1..N-1 (kernels.indirect)
AUTO_MAP = "evsm4"  # the filter "auto" picks where a map costs less than shadow rays
# A shadow map of size^2 texels costs about as much as this many size^2 shadow rays (render and
# filter against the direct pass's rays a second; docs/tuning-history.md).
MAP_COST_IN_RAYS = 2.0
MAX_PAGE_SIZE = 16384
MIN_PAGE_SIZE = 16


def validate_settings(settings: BakeSettings) -> None:
    if not (MIN_PAGE_SIZE <= settings.page_size <= MAX_PAGE_SIZE):
        raise BakeError(
            f"page size {settings.page_size} is outside {MIN_PAGE_SIZE}..{MAX_PAGE_SIZE} texels"
        )
    if not (np.isfinite(settings.texel_density) and settings.texel_density > 0):
        raise BakeError(f"texel density must be a positive number of texels per metre, got {settings.texel_density}")
    if settings.sun_shadows not in SUN_SHADOW_METHODS:
        raise BakeError(f"sun shadows {settings.sun_shadows!r}: choose one of {', '.join(SUN_SHADOW_METHODS)}")
    if settings.bounce_source not in BOUNCE_SOURCES:
        raise BakeError(f"bounce source {settings.bounce_source!r}: choose one of {', '.join(BOUNCE_SOURCES)}")
    if settings.shadow_precision not in ("fp16", "fp32"):
        raise BakeError(f"shadow precision {settings.shadow_precision!r}: choose fp16 or fp32")
    if not (16 <= settings.shadow_map_size <= 16384):
        raise BakeError(f"shadow map size {settings.shadow_map_size} is outside 16..16384 texels")
    if not (1 <= settings.cascades <= 8):
        raise BakeError(f"cascades {settings.cascades} is outside 1..8")
    if not (0 <= settings.bounces <= 64):
        raise BakeError(f"bounces {settings.bounces} is outside 0..64")
    for name, low in (("shadow_samples", 1), ("emissive_samples", 1), ("sky_rays", 1), ("photons", 1),
                      ("clusters", 1), ("texels_per_cluster", 1), ("gather_rays", 1)):
        value = getattr(settings, name)
        if value is not None and not (isinstance(value, (int, np.integer)) and low <= value <= 1 << 30):
            raise BakeError(f"{name.replace('_', ' ')} {value!r} must be a whole number from {low}")
    if settings.cut_threshold is not None and not (np.isfinite(settings.cut_threshold)
                                                   and 0.0 <= settings.cut_threshold <= 10.0):
        raise BakeError(f"cut threshold {settings.cut_threshold!r} must lie in 0..10 (relative error)")
    if settings.padding < 0 or settings.padding > 64:
        raise BakeError(f"padding {settings.padding} is outside 0..64 texels")


def emitting_lights(lights: list[LightSnapshot], warnings: list) -> list[LightSnapshot]:
    """The lights that add light.  Negative power is a BakeError (Cycles subtracts such light;
    a lightmap of added light cannot hold it); an area light of zero area emits nothing in
    Cycles and is left out with a warning; a light of zero power is left out."""
    negative = [l.name for l in lights if np.min(l.power) < 0]
    if negative:
        raise BakeError(f"{', '.join(negative[:3])}: negative light power; Zenith bakes only added light "
                        f"(set it to 0 or more)")
    flat = [l.name for l in lights if l.kind == "AREA" and not l.size_u * l.size_v > 0]
    if flat:
        warnings.append(f"{', '.join(flat[:3])}{' ...' if len(flat) > 3 else ''}: an area light of size 0 "
                        f"emits nothing (as in Cycles); left out")
    return [l for l in lights if np.max(l.power) > 0 and l.name not in flat]
