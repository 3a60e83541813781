"""The sky's World: the sky as an equirectangular image in Blender's own mapping, its EXR, and the
World that shows it (the baked image, or a small live one that follows the time of day).

Mapping (the one Blender's Environment Texture node reads; Cycles
intern/cycles/kernel/camera/projection.h direction_to_equirectangular, range
(-2 pi, pi, -pi, pi), and Eevee's node_tex_environment_equirectangular agree):
    u = 0.5 - atan2(y, x) / (2 pi),   v = 0.5 + atan2(z, hypot(x, y)) / pi
u runs left to right, v bottom to top: the image centre looks along +X (east), u = 0.25 along
+Y (north), u = 0.75 along -Y (south), both side edges along -X (west); the top row is the
zenith, v = 0.5 the horizon. Compass azimuth A grows to the right: u = (0.25 + A / 360) mod 1.
(Not u = atan2(y, -x) / (2 pi) + 0.5, which is half a turn off; tests/test_sky_blender.py
checks the orientation with a Cycles bake.) World frame as solar.py: +X east, +Y north,
+Z up; sun azimuth in degrees clockwise from north (0 N, 90 E, 180 S, 270 W), elevation
above the horizon.

Pixels are (H, W, C) float32 rows from the bottom (exr.py's convention), W = 2 H.
Values: CIE skies give relative luminance L / Lz (zenith = 1, grey, 0 below the horizon);
the atmosphere gives sky radiance in W/m^2/sr/nm per kernels.atmosphere.AtmosphereParameters
(solar_irradiance at 680, 550, 440 nm as R, G, B), the sun disc excluded (it is the scene's
sun light), and below the horizon the in-scattered light between viewer and ground (the
ground's own reflection is not in it).
"""

from __future__ import annotations

import dataclasses
import os

import bpy
import numpy as np

from ..kernels import atmosphere as atmosphere_model
from ..kernels import cie, sh, skylight
from ..kernels.scene import BakeError
from ..kernels.solar import sun_direction
from . import exr

WORLD_NAME = "Zenith Sky"
IMAGE_NAME = "Zenith Sky"
NODE_LABEL = "Zenith Sky"
BACKGROUND_NODE = "Zenith Sky Background"
LIVE_WORLD_IMAGE = "Zenith Sky Live"
LIVE_WORLD_WIDTH = 256
DIRECTIONS_PER_CHUNK = 1 << 17
SKY_KINDS = ("atmosphere", "cie")


# ---------------------------------------------------------------------------------------------
# Mapping


def equirect_uv(dirs) -> np.ndarray:
    """Blender's equirectangular (u, v) in [0, 1] of unit directions (..., 3): (..., 2) float64."""
    d = np.asarray(dirs, np.float64)
    u = np.mod(0.5 - np.arctan2(d[..., 1], d[..., 0]) / (2.0 * np.pi), 1.0)
    v = 0.5 + np.arctan2(d[..., 2], np.hypot(d[..., 0], d[..., 1])) / np.pi
    return np.stack([u, v], axis=-1)


def equirect_directions(width: int, height: int) -> np.ndarray:
    """World unit directions at pixel centres, (H, W, 3) float64, rows from the bottom.

    Inverse of `equirect_uv` (Cycles equirectangular_to_direction): phi = pi - 2 pi u,
    theta = pi (1 - v) from +Z, direction (sin theta cos phi, sin theta sin phi, cos theta).
    """
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    phi = np.pi - 2.0 * np.pi * u
    elevation = np.pi * (v - 0.5)
    ce, se = np.cos(elevation)[:, None], np.sin(elevation)[:, None]
    return np.stack([ce * np.cos(phi)[None], ce * np.sin(phi)[None], np.broadcast_to(se, (height, width))],
                    axis=-1)


def equirect_solid_angles(width: int, height: int) -> np.ndarray:
    """Solid angle of each pixel, (H, 1) sr (the same along a row): (2 pi / W) times the
    difference of sin(elevation) over the row's edges. Sums to 4 pi over the image."""
    edges = np.sin(np.pi * (np.arange(height + 1) / height - 0.5))
    return ((2.0 * np.pi / width) * np.diff(edges))[:, None]


def project_sky_image(pixels, bands: int = 3) -> np.ndarray:
    """SH coefficients (bands^2, C) of an equirectangular image (H, W, C), rows from the bottom,
    by the pixel quadrature sum L(w_i) Y_lm(w_i) dw_i (pixel centres, exact pixel solid angles).
    A sky that ends at the horizon is integrated exactly when H is even (the horizon is a row
    edge)."""
    p = np.asarray(pixels, np.float64)
    height, width = p.shape[:2]
    dirs = equirect_directions(width, height).reshape(-1, 3)
    weights = np.broadcast_to(equirect_solid_angles(width, height), (height, width)).reshape(-1)
    values = p.reshape(height * width, -1)
    out = np.zeros((bands * bands, values.shape[1]))
    for start in range(0, len(dirs), DIRECTIONS_PER_CHUNK):
        sl = slice(start, start + DIRECTIONS_PER_CHUNK)
        out += sh.project(values[sl], dirs[sl], weights[sl], bands)
    return out


# ---------------------------------------------------------------------------------------------
# Sky images


def atmosphere_parameters(name):
    """AtmosphereParameters of a preset name (or the parameters themselves)."""
    if isinstance(name, atmosphere_model.AtmosphereParameters):
        return name
    if name not in atmosphere_model.PRESETS:
        raise BakeError(f"unknown atmosphere {name!r}; choose from {', '.join(atmosphere_model.PRESETS)}")
    return atmosphere_model.PRESETS[name]


@dataclasses.dataclass(frozen=True)
class SkyModel:
    """Which sky `sky_image` draws. kind 'cie': CIE S 011 relative luminance L / Lz (cie_type
    1..15, default 12, clear sky), grey, zenith 1, 0 below the horizon. kind 'atmosphere':
    atmosphere.sky_radiance seen from `altitude` metres above the ground; atmosphere is a preset
    name or AtmosphereParameters, its tables (table_sizes) precomputed once per parameters and
    cached in cache_dir when given."""

    kind: str
    cie_type: int | None = None
    atmosphere: object = "earth"
    altitude: float = 0.0
    table_sizes: object = "draft"
    cache_dir: str | None = None


def sky_image(model: SkyModel, resolution: int, sun_elevation_deg: float, sun_azimuth_deg: float) -> np.ndarray:
    """The sky of `model` for one sun as an equirectangular image: (resolution / 2, resolution, 3)
    float32. The sun's direction is solar.sun_direction(elevation, azimuth)."""
    width = int(resolution)
    if width < 4 or width % 2:
        raise BakeError(f"sky resolution {resolution} must be an even width of at least 4 pixels")
    height = width // 2
    sun = sun_direction(float(sun_elevation_deg), float(sun_azimuth_deg))
    dirs = equirect_directions(width, height).reshape(-1, 3)
    out = np.empty((height * width, 3), np.float32)
    if model.kind == "cie":
        number = 12 if model.cie_type is None else int(model.cie_type)
        if number not in cie.CIE_SKY_TYPES:
            raise BakeError(f"CIE sky type {model.cie_type} is not one of 1..15")
        if sun_elevation_deg < 0:
            raise BakeError("CIE skies need the sun above the horizon (elevation >= 0)")
        for start in range(0, len(dirs), DIRECTIONS_PER_CHUNK):
            sl = slice(start, start + DIRECTIONS_PER_CHUNK)
            out[sl] = cie.relative_luminance(dirs[sl], sun, number)[:, None]
    elif model.kind == "atmosphere":
        if isinstance(model.table_sizes, str) and model.table_sizes not in atmosphere_model.TABLE_PRESETS:
            raise BakeError(f"unknown table sizes {model.table_sizes!r}; choose from "
                            f"{', '.join(atmosphere_model.TABLE_PRESETS)}")
        tables = atmosphere_model.precompute(atmosphere_parameters(model.atmosphere), model.table_sizes,
                                            model.cache_dir)
        for start in range(0, len(dirs), DIRECTIONS_PER_CHUNK):
            sl = slice(start, start + DIRECTIONS_PER_CHUNK)
            out[sl] = atmosphere_model.sky_radiance(tables, float(model.altitude), dirs[sl], sun)
    else:
        raise BakeError(f"unknown sky {model.kind!r}; choose from {', '.join(SKY_KINDS)}")
    return out.reshape(height, width, 3)


def write_sky_exr(path: str, pixels: np.ndarray) -> str:
    """Write (H, W, 3) rows-from-bottom radiance as a 32-bit float zip EXR (not half: an HDR
    sky may pass half's 65504, and half keeps 11 bits). Returns the absolute path."""
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as error:
        raise BakeError(f"folder {folder} cannot be created: {error.strerror}") from error
    exr.write_exr(path, np.asarray(pixels, np.float32), half=False)
    return path


# ---------------------------------------------------------------------------------------------
# World


def _node(tree, name, kind, location):
    node = tree.nodes.get(name)
    if node is None or node.bl_idname != kind:
        if node is not None:
            tree.nodes.remove(node)
        node = tree.nodes.new(kind)
        node.name = name
    node.location = location
    return node


def set_world_background(scene, exr_path: str, strength: float = 1.0):
    """Show the sky EXR as the scene's World (Cycles and Eevee): a World "Zenith Sky" with an
    Environment Texture (label "Zenith Sky", equirectangular, linear) into a Background of
    `strength`. Re-running reloads the image and reuses the same World, image and nodes."""
    path = os.path.abspath(exr_path)
    if not os.path.isfile(path):
        raise BakeError(f"{path}: no such sky image")
    image = bpy.data.images.get(IMAGE_NAME)
    if image is None:
        image = bpy.data.images.load(path, check_existing=False)
        image.name = IMAGE_NAME
    else:
        image.source = "FILE"
        image.filepath = path
        image.reload()
    try:
        image.colorspace_settings.name = "Linear Rec.709"
    except TypeError:  # Blender before 4.0
        image.colorspace_settings.name = "Linear"

    world = bpy.data.worlds.get(WORLD_NAME)
    created = world is None
    if created:
        world = bpy.data.worlds.new(WORLD_NAME)
    if world.node_tree is None:
        world.use_nodes = True
    tree = world.node_tree
    if created:
        tree.nodes.clear()  # the default grey Background would sit unused beside ours
    texture = _node(tree, NODE_LABEL, "ShaderNodeTexEnvironment", (-300.0, 0.0))
    texture.label = NODE_LABEL
    texture.image = image
    texture.projection = "EQUIRECTANGULAR"
    texture.interpolation = "Linear"
    background = _node(tree, BACKGROUND_NODE, "ShaderNodeBackground", (0.0, 0.0))
    background.inputs["Strength"].default_value = float(strength)
    # Cycles renders the active World Output; reuse it (a new World comes with one) so the
    # user's own output nodes are not duplicated, and only replace what feeds its Surface.
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputWorld"]
    output = next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)
    if output is None:
        output = tree.nodes.new("ShaderNodeOutputWorld")
        output.location = (250.0, 0.0)
    tree.links.new(texture.outputs["Color"], background.inputs["Color"])
    tree.links.new(background.outputs["Background"], output.inputs["Surface"])
    scene.world = world
    return world


def sky_world_image(spec: skylight.SkySpec, resolution: int = 1024, cache_dir: str | None = None) -> np.ndarray:
    """spec's sky as an equirectangular image (`sky_image`), (resolution / 2, resolution, 3) float32,
    in radiance (the units of kernels.skylight.sky_sh): the CIE image L / Lz times Lz per channel,
    the atmosphere image times strength."""
    if spec.kind == "cie":
        pixels = sky_image(SkyModel("cie", cie_type=spec.cie_type), resolution, max(spec.sun_elevation_deg, 0.0),
                           spec.sun_azimuth_deg)
        return pixels * skylight.zenith_radiance(spec, cache_dir).astype(np.float32)
    if spec.kind == "atmosphere":
        model = SkyModel("atmosphere", atmosphere=spec.atmosphere_parameters(), altitude=spec.altitude,
                         table_sizes=spec.table_sizes, cache_dir=cache_dir)
        pixels = sky_image(model, resolution, spec.sun_elevation_deg, spec.sun_azimuth_deg)
        return pixels * np.float32(spec.strength)
    height = int(resolution) // 2
    return np.full((height, int(resolution), 3), spec.strength, np.float32)


def set_sky_world(scene, spec: skylight.SkySpec, path: str, resolution: int = 1024, cache_dir: str | None = None):
    """Write `sky_world_image` to path (float32 EXR) and show it as the scene's World, so Cycles
    and Eevee light and show the sky the bake used (the sun disc stays the scene's sun light)."""
    return set_world_background(scene, write_sky_exr(path, sky_world_image(spec, resolution, cache_dir)))


def follow_world(scene, spec, cache_dir: str | None = None, width: int = LIVE_WORLD_WIDTH) -> bool:
    """Show spec's sky in the Zenith World as an in-memory image "Zenith Sky Live" of `width`
    x width / 2 (the baked EXR stays on disk; Update Sky or a bake put a full-size one back).
    Only when the scene's World is Zenith's. Returns whether it changed the World."""
    world = scene.world
    if world is None or world.name != WORLD_NAME or world.node_tree is None:
        return False
    texture = next((n for n in world.node_tree.nodes
                    if n.bl_idname == "ShaderNodeTexEnvironment" and n.label == NODE_LABEL), None)
    if texture is None:
        return False
    pixels = sky_world_image(spec, width, cache_dir)
    height = pixels.shape[0]
    image = bpy.data.images.get(LIVE_WORLD_IMAGE)
    if image is None or tuple(image.size) != (width, height):
        if image is not None:
            bpy.data.images.remove(image)
        image = bpy.data.images.new(LIVE_WORLD_IMAGE, width, height, float_buffer=True, alpha=False)
        try:
            image.colorspace_settings.name = "Linear Rec.709"
        except TypeError:  # Blender before 4.0
            image.colorspace_settings.name = "Linear"
    rgba = np.ones((height, width, 4), np.float32)
    rgba[..., :3] = pixels  # rows from the bottom, as Blender stores them
    image.pixels.foreach_set(rgba.ravel())
    image.update()
    texture.image = image
    return True


def clear_live_world() -> None:
    """Remove the small live image `follow_world` made."""
    live = bpy.data.images.get(LIVE_WORLD_IMAGE)
    if live is not None:
        bpy.data.images.remove(live)
