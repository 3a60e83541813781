"""Sky light in Blender: transfer pages on disk, the PRT node group, time of day, command line.

What the bake calls (kernels/skylight.py does the physics):
- `write_transfer_pages` and `load_transfer_images`: per-texel transfer vectors as float32
  EXR UDIM pages next to the lightmaps, `<stem>_prt<g>.<1001 + page>.exr`, three transfer
  channels per file (group g holds coefficients 3g, 3g+1, 3g+2; interreflected transfer, one
  per colour channel, holds coefficient g's R, G, B in group g).
- `wire_prt`: a shared node group "Zenith Sky PRT" samples those images on the Lightmap UV and
  computes albedo x dot(transfer, sky SH) / pi; the sky SH coefficient k is the scene's custom
  property "zenith_sky_sh_k" (R, G, B radiance), read by a View Layer Attribute node, so a
  relight writes nine scene properties whatever the number of materials (writing node socket
  values instead cost 0.37 ms per material per frame, bench/sky.py). Its colour is added to
  what feeds writeback.wire_material's "Zenith Emission".
- `update_sky_time` and the frame-change handler: the spec lives as JSON in
  scene["zenith_sky"]; on every frame the handler reads the time of day (scene.zenith.
  time_of_day when the properties have it, else the animatable custom property
  scene["zenith_time_of_day"], local clock hours), moves the sun (kernels.solar) and writes
  the fitted coefficients (kernels.skylight.SkyFit: one polynomial evaluation and a rotation
  about z) into the group. No re-bake.
- `sky_cli_options` and `spec_from_args`: the bake command's sky options.
Everything added is named "Zenith ..." (writeback.clear removes the material nodes;
`clear_prt` removes the group, the images and the scene keys).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import bpy
import numpy as np

from ..kernels import atmosphere as atmosphere_model
from ..kernels import cie
from ..kernels import skylight as sky_model
from ..kernels.scene import BakeError
from . import writeback
from .sky import parse_number

GROUP_NAME = "Zenith Sky PRT"
GROUP_NODE = "Zenith Sky PRT"
ADD_NODE = "Zenith Sky Add"
IMAGE_PREFIX = "Zenith Sky PRT "
SKY_KEY = "zenith_sky"  # scene custom property: SkySpec JSON
FIT_KEY = "zenith_sky_fit"  # scene custom property: SkyFit JSON (no refit after reloading a file)
FIT_KEY_KEY = "zenith_sky_fit_key"  # the stored fit's SkySpec.fit_key
TIME_KEY = "zenith_time_of_day"  # scene custom property: local clock hours, animatable
COEFFICIENT_NODE = "Zenith Sky SH {}"
COEFFICIENT_PROPERTY = "zenith_sky_sh_{}"  # scene custom property: (R, G, B) of SH coefficient k


# ---------------------------------------------------------------------------------------------
# Transfer pages


def transfer_tile_path(folder: str, stem: str, group: int, page: int) -> str:
    return os.path.join(folder, f"{stem}_prt{group}.{1001 + page}.exr")


def _channels(page) -> np.ndarray:
    """(H, W, K) or (H, W, K, 3) transfer -> (H, W, C) float32, coefficient-major channels."""
    t = np.asarray(page, np.float32)
    if t.ndim == 4:
        t = t.reshape(t.shape[0], t.shape[1], -1)
    if t.ndim != 3:
        raise BakeError(f"transfer page of shape {np.shape(page)}: expected (H, W, K) or (H, W, K, 3)")
    return t


def write_transfer_pages(folder: str, stem: str, transfer_pages) -> list[list[str | None]]:
    """Write transfer pages as float32 RGB EXR UDIM tiles; returns files[group][page] (None
    where no tile was written).

    transfer_pages: per lightmap page, (H, W, K) shadowed transfer (K = bands^2) or
    (H, W, K, 3) interreflected transfer, rows from the bottom (writeback's convention), or None
    for a page the sky cannot reach (no tile: its objects get no sky node). Channels split into
    ceil(C / 3) files of three, zero-padded. Every file goes to a temporary name first and all
    are renamed at the end, so earlier pages survive a failure; tiles and groups left over from
    an earlier bake are removed.
    """
    pages = [None if p is None else _channels(p) for p in transfer_pages]
    present = [k for k, p in enumerate(pages) if p is not None]
    if not present:
        return []
    channels = {pages[k].shape[2] for k in present}
    if len(channels) != 1:
        raise BakeError(f"transfer pages disagree on their channel count: {sorted(channels)}")
    count = channels.pop()
    groups = (count + 2) // 3

    def items():
        for g in range(groups):
            for k in present:
                page = pages[k]
                rgb = np.zeros(page.shape[:2] + (3,), np.float32)
                part = page[..., 3 * g:3 * g + 3]
                rgb[..., :part.shape[2]] = part
                # Transfer is signed and small: float, not half.
                yield transfer_tile_path(folder, stem, g, k), rgb, False

    finals = iter(writeback.write_all_or_none(items()))
    files = [[next(finals) if p is not None else None for p in pages] for _ in range(groups)]

    def remove_stale(g, written) -> None:
        """Group g's tiles of pages not written now, and of pages past the last."""
        for k in range(len(pages)):
            stale = transfer_tile_path(folder, stem, g, k)
            if k not in written and os.path.exists(stale):
                os.remove(stale)
        writeback.remove_tiles_from(lambda k: transfer_tile_path(folder, stem, g, k), len(pages))

    for g in range(groups):
        remove_stale(g, set(present))
    g = groups
    while any(os.path.exists(transfer_tile_path(folder, stem, g, k)) for k in range(len(pages) + 1)):
        remove_stale(g, set())  # groups of a higher SH order
        g += 1
    return files


def load_transfer_images(files: list[list[str]]) -> list:
    """One tiled, non-colour image per transfer group ("Zenith Sky PRT g"), loaded fresh and
    replacing an earlier image of that name in place (its users follow)."""
    images = []
    for g, tiles in enumerate(files):
        name = f"{IMAGE_PREFIX}{g}"
        old = bpy.data.images.get(name)
        image = bpy.data.images.load(next(t for t in tiles if t), check_existing=False)
        image.source = "TILED"
        image.colorspace_settings.name = "Non-Color"
        # Signed coefficients cancel in the dot product: half (Blender's render default for
        # float images) leaves ~1e-3 of the light, float 1e-7.
        image.use_half_precision = False
        if old is not None:
            old.user_remap(image)
            bpy.data.images.remove(old)
        image.name = name
        images.append(image)
    g = len(files)
    while (stale := bpy.data.images.get(f"{IMAGE_PREFIX}{g}")) is not None:
        bpy.data.images.remove(stale)
        g += 1
    return images


# ---------------------------------------------------------------------------------------------
# The node group


def _named(nodes, name, kind, location):
    node = nodes.new(kind)
    node.name = node.label = name
    node.location = location
    return node


def _socket(node, name, index):
    return node.inputs[name] if name in node.inputs else node.inputs[index]


def _build_group(group, images, bands: int, coloured: bool) -> None:
    """(Re)build the group's nodes: transfer images -> per-coefficient products with the sky
    SH -> sum -> / pi -> max(., 0) -> x albedo."""
    nodes, links = group.nodes, group.links
    nodes.clear()
    count = bands * bands
    source = _named(nodes, "Zenith Group Input", "NodeGroupInput", (-1400.0, 0.0))
    sink = _named(nodes, "Zenith Group Output", "NodeGroupOutput", (900.0, 0.0))
    textures, channels = [], []
    for g, image in enumerate(images):
        tex = _named(nodes, f"Zenith PRT Image {g}", "ShaderNodeTexImage", (-1200.0, -300.0 * g))
        tex.image = image
        tex.interpolation = "Linear"
        links.new(source.outputs["UV"], tex.inputs["Vector"])
        split = _named(nodes, f"Zenith PRT Split {g}", "ShaderNodeSeparateXYZ", (-950.0, -300.0 * g))
        links.new(tex.outputs["Color"], split.inputs[0])
        textures.append(tex)
        channels.append(split)
    total = None
    for k in range(count):
        y = -160.0 * k
        # The coefficient is the scene's property, the product's first (vector) input.
        coefficient = _named(nodes, f"Zenith Sky SH Attribute {k}", "ShaderNodeAttribute", (-700.0, y))
        coefficient.attribute_type = "VIEW_LAYER"
        coefficient.attribute_name = COEFFICIENT_PROPERTY.format(k)
        product = _named(nodes, COEFFICIENT_NODE.format(k), "ShaderNodeVectorMath", (-450.0, y))
        links.new(coefficient.outputs["Vector"], product.inputs[0])
        if coloured:  # group k holds coefficient k's transfer for R, G, B
            product.operation = "MULTIPLY"
            links.new(textures[k].outputs["Color"], product.inputs[1])
        else:  # coefficient k is channel k % 3 of group k // 3
            product.operation = "SCALE"
            links.new(channels[k // 3].outputs[k % 3], _socket(product, "Scale", 3))
        if total is None:
            total = product
        else:
            add = _named(nodes, f"Zenith PRT Sum {k}", "ShaderNodeVectorMath", (-200.0, y))
            add.operation = "ADD"
            links.new(total.outputs[0], add.inputs[0])
            links.new(product.outputs[0], add.inputs[1])
            total = add
    over_pi = _named(nodes, "Zenith PRT Over Pi", "ShaderNodeVectorMath", (100.0, 0.0))
    over_pi.operation = "SCALE"
    links.new(total.outputs[0], over_pi.inputs[0])
    _socket(over_pi, "Scale", 3).default_value = 1.0 / math.pi
    clamp = _named(nodes, "Zenith PRT No Negative Light", "ShaderNodeVectorMath", (300.0, 0.0))
    clamp.operation = "MAXIMUM"  # SH ringing must not emit negative light
    links.new(over_pi.outputs[0], clamp.inputs[0])
    clamp.inputs[1].default_value = (0.0, 0.0, 0.0)
    albedo = _named(nodes, "Zenith PRT Albedo", "ShaderNodeVectorMath", (550.0, 0.0))
    albedo.operation = "MULTIPLY"
    links.new(clamp.outputs[0], albedo.inputs[0])
    links.new(source.outputs["Albedo"], albedo.inputs[1])
    links.new(albedo.outputs[0], sink.inputs["Color"])
    links.new(clamp.outputs[0], sink.inputs["Light"])
    group["zenith_bands"] = bands
    group["zenith_coloured"] = coloured
    group["zenith_images"] = [image.name for image in images]


def prt_group(images, bands: int, coloured: bool = False):
    """The shared "Zenith Sky PRT" node group for these images, rebuilt only when its layout
    (bands, coloured, images) changed. Inputs UV (vector), Albedo (colour); outputs Color
    (albedo x E / pi) and Light (E / pi)."""
    count = bands * bands
    needed = count if coloured else (count + 2) // 3
    if len(images) < needed:
        raise BakeError(f"{bands} SH bands need {needed} transfer images, got {len(images)}")
    images = list(images)[:needed]
    group = bpy.data.node_groups.get(GROUP_NAME)
    if group is None:
        group = bpy.data.node_groups.new(GROUP_NAME, "ShaderNodeTree")
    if not group.interface.items_tree:
        group.interface.new_socket("UV", in_out="INPUT", socket_type="NodeSocketVector")
        group.interface.new_socket("Albedo", in_out="INPUT", socket_type="NodeSocketColor")
        group.interface.new_socket("Color", in_out="OUTPUT", socket_type="NodeSocketColor")
        group.interface.new_socket("Light", in_out="OUTPUT", socket_type="NodeSocketColor")
    same = (group.get("zenith_bands") == bands and bool(group.get("zenith_coloured")) == coloured
            and list(group.get("zenith_images", [])) == [image.name for image in images]
            and COEFFICIENT_NODE.format(count - 1) in group.nodes)
    if not same:
        _build_group(group, images, bands, coloured)
    else:
        for g, image in enumerate(images):
            group.nodes[f"Zenith PRT Image {g}"].image = image
    return group


def write_coefficients(coefficients, group=None, scene=None) -> int:
    """Write sky SH (K, 3) radiance coefficients into the scene's "zenith_sky_sh_k" properties
    for the first (group's bands)^2 of them (missing ones are 0) and tag the scene for a
    redraw. Returns how many the group reads (0 without a group)."""
    group = group or bpy.data.node_groups.get(GROUP_NAME)
    if group is None:
        return 0
    scene = scene or bpy.context.scene
    c = np.asarray(coefficients, np.float64).reshape(-1, 3)
    count = int(group.get("zenith_bands", 0)) ** 2
    for k in range(count):
        scene[COEFFICIENT_PROPERTY.format(k)] = [float(x) for x in (c[k] if k < len(c) else (0.0, 0.0, 0.0))]
    scene.update_tag()
    return count


def group_coefficients(group=None, scene=None):
    """The (K, 3) coefficients the group reads now (the scene's properties), or None."""
    group = group or bpy.data.node_groups.get(GROUP_NAME)
    if group is None or "zenith_bands" not in group:
        return None
    scene = scene or bpy.context.scene
    count = int(group["zenith_bands"]) ** 2
    out = np.zeros((count, 3))
    for k in range(count):
        value = scene.get(COEFFICIENT_PROPERTY.format(k))
        if value is not None:
            out[k] = tuple(value)
    return out


def wire_prt(material, images, uv_name: str, bands: int = 3, coloured: bool = False, lightmap_image=None,
             show_baked: bool = True):
    """Add the sky PRT light to a material: Emission colour = (what writeback.wire_material
    feeds it, albedo x lightmap) + "Zenith Sky PRT"(UV, albedo).

    images: the transfer images (`load_transfer_images`). The material must already carry
    writeback's Zenith nodes; pass lightmap_image to have them made here first. Re-running
    updates the same nodes. Returns the group node.
    """
    tree = material.node_tree
    if tree is None:
        raise BakeError(f"material {material.name} has no node tree")
    nodes, links = tree.nodes, tree.links
    if nodes.get(writeback.NODE_PREFIX + "Emission") is None:
        if lightmap_image is None:
            raise BakeError(f"material {material.name}: wire the lightmap (writeback.wire_material) before the sky")
        writeback.wire_material(material, lightmap_image, uv_name, show_baked)
    emission = nodes[writeback.NODE_PREFIX + "Emission"]
    multiply = nodes.get(writeback.NODE_PREFIX + "Albedo x Light")
    uv = nodes.get(writeback.NODE_PREFIX + "UV")
    group = prt_group(images, bands, coloured)
    node = nodes.get(GROUP_NODE)
    if node is None:
        node = nodes.new("ShaderNodeGroup")
        node.name = node.label = GROUP_NODE
        x, y = emission.location
        node.location = (x - 200.0, y - 250.0)
    node.node_tree = group
    if uv is None:
        uv = nodes.new("ShaderNodeUVMap")
        uv.name = uv.label = writeback.NODE_PREFIX + "UV"
    uv.uv_map = uv_name
    links.new(uv.outputs["UV"], node.inputs["UV"])
    colour_in = multiply.inputs[6] if multiply is not None else None
    if colour_in is not None and colour_in.links:
        links.new(colour_in.links[0].from_socket, node.inputs["Albedo"])
    else:
        for link in list(node.inputs["Albedo"].links):
            links.remove(link)
        node.inputs["Albedo"].default_value = (colour_in.default_value if colour_in is not None
                                               else (0.8, 0.8, 0.8, 1.0))
    add = nodes.get(ADD_NODE)
    if add is None:
        add = nodes.new("ShaderNodeVectorMath")
        add.name = add.label = ADD_NODE
        add.operation = "ADD"
        x, y = emission.location
        add.location = (x - 100.0, y - 120.0)
        colour = emission.inputs["Color"]
        if colour.links:
            links.new(colour.links[0].from_socket, add.inputs[0])
        else:
            add.inputs[0].default_value = colour.default_value[:3]
        links.new(add.outputs[0], colour)
    links.new(node.outputs["Color"], add.inputs[1])
    return node


def unwire_prt(material) -> None:
    """Take the sky PRT out of a material (a static or sky-less re-bake must not count the sky
    twice): the emission gets back what fed it before `wire_prt`."""
    tree = material.node_tree
    if tree is None:
        return
    nodes, links = tree.nodes, tree.links
    add = nodes.get(ADD_NODE)
    if add is not None:
        source = add.inputs[0].links[0].from_socket if add.inputs[0].links else None
        targets = [link.to_socket for link in add.outputs[0].links]
        nodes.remove(add)
        for target in targets:
            if source is not None:
                links.new(source, target)
    node = nodes.get(GROUP_NODE)
    if node is not None:
        nodes.remove(node)


def clear_prt(scene=None) -> None:
    """Remove the group, the transfer images and (with a scene) its sky keys. Material nodes
    are named "Zenith ..." and go with writeback.clear / unwire_material."""
    group = bpy.data.node_groups.get(GROUP_NAME)
    if group is not None:
        bpy.data.node_groups.remove(group)
    g = 0
    while (image := bpy.data.images.get(f"{IMAGE_PREFIX}{g}")) is not None:
        bpy.data.images.remove(image)
        g += 1
    live = bpy.data.images.get(LIVE_WORLD_IMAGE)
    if live is not None:
        bpy.data.images.remove(live)
    if scene is not None:
        for key in (SKY_KEY, FIT_KEY, FIT_KEY_KEY):
            if key in scene:
                del scene[key]
        k = 0
        while COEFFICIENT_PROPERTY.format(k) in scene:
            del scene[COEFFICIENT_PROPERTY.format(k)]
            k += 1


# ---------------------------------------------------------------------------------------------
# The World that shows the same sky


def sky_world_image(spec: sky_model.SkySpec, resolution: int = 1024, cache_dir: str | None = None) -> np.ndarray:
    """spec's sky as addon/sky.py's equirectangular image (resolution / 2, resolution, 3) float32,
    in radiance (the units of kernels.skylight.sky_sh): the CIE image L / Lz times Lz per channel,
    the atmosphere image times strength."""
    from . import sky

    if spec.kind == "cie":
        pixels = sky.sky_image("cie", resolution, max(spec.sun_elevation_deg, 0.0), spec.sun_azimuth_deg,
                               cie_type=spec.cie_type)
        return pixels * sky_model.zenith_radiance(spec, cache_dir).astype(np.float32)
    if spec.kind == "atmosphere":
        pixels = sky.sky_image("atmosphere", resolution, spec.sun_elevation_deg, spec.sun_azimuth_deg,
                               atmosphere=spec.atmosphere_parameters(), altitude=spec.altitude,
                               table_sizes=spec.table_sizes,
                               cache_dir=cache_dir)
        return pixels * np.float32(spec.strength)
    height = int(resolution) // 2
    return np.full((height, int(resolution), 3), spec.strength, np.float32)


def set_sky_world(scene, spec: sky_model.SkySpec, path: str, resolution: int = 1024, cache_dir: str | None = None):
    """Write `sky_world_image` to path (float32 EXR) and show it as the scene's World, so Cycles
    and Eevee light and show the sky the bake used (the sun disc stays the scene's sun light)."""
    from . import sky

    return sky.set_world_background(scene, sky.write_sky_exr(path, sky_world_image(spec, resolution, cache_dir)))


# ---------------------------------------------------------------------------------------------
# The Sky panel's settings (scene.zenith.sky) and the sun light


SUN_NAME = "Zenith Sun"


def _atmosphere_overrides(props) -> dict:
    """Fields of the panel's atmosphere that differ from its preset (float32 storage: 1e-5)."""
    from .properties import read_atmosphere

    preset = atmosphere_model.PRESETS[props.atmosphere]
    out = {}
    for field, value in read_atmosphere(props).items():
        if field == "mu_s_min":
            same = math.isclose(value, preset.mu_s_min, rel_tol=1e-5, abs_tol=1e-7)
        else:
            same = np.allclose(value, getattr(preset, field), rtol=1e-5, atol=0.0)
        if not same:
            out[field] = value
    return out


def spec_from_scene(scene, preset: str | None = None):
    """The SkySpec the scene's Sky panel describes, or None for sky 'None'. Sun from place
    and time: the date, the place and the scene's Time of Day. Tables 'From Preset': those of
    the bake preset (default the scene's)."""
    p = scene.zenith.sky
    if p.mode == "NONE":
        return None
    tables = p.table_sizes if p.table_sizes != "PRESET" else (preset or scene.zenith.preset)
    fields = dict(kind=p.mode.lower(), cie_type=p.cie_type, atmosphere=p.atmosphere, table_sizes=tables,
                  altitude=p.altitude, bands=p.bands, degree=p.degree, window=p.window.lower(),
                  strength=p.strength, prt=p.prt, interreflection=p.interreflection, sun_light=p.sun_light,
                  atmosphere_overrides=_atmosphere_overrides(p))
    if p.sun_from == "PLACE":
        date = f"{p.year:04d}-{p.month:02d}-{p.day:02d} 12:00"
        spec = sky_model.SkySpec.from_time(p.latitude, p.longitude, date, p.timezone, **fields)
        return spec.at_time(scene.zenith.time_of_day)
    return sky_model.SkySpec(sun_elevation_deg=math.degrees(p.sun_elevation),
                             sun_azimuth_deg=math.degrees(p.sun_azimuth), **fields)


def spec_to_scene(scene, spec) -> None:
    """Show spec in the Sky panel (after a bake, so the panel says what was baked); None: 'None'."""
    from .properties import write_atmosphere

    p = scene.zenith.sky
    if spec is None or spec.kind == "uniform":
        p.mode = "NONE"
        return
    p.mode = spec.kind.upper()
    p.cie_type = spec.cie_type
    p.atmosphere = spec.atmosphere  # loads the preset's parameters; the overrides go on top
    write_atmosphere(p, dict(spec.atmosphere_overrides))
    if p.table_sizes != "PRESET" or spec.table_sizes != scene.zenith.preset:
        p.table_sizes = spec.table_sizes  # 'From Preset' stays while it says the same
    p.altitude, p.bands, p.degree = spec.altitude, spec.bands, spec.degree
    p.window, p.strength, p.prt = spec.window.upper(), spec.strength, spec.prt
    p.interreflection, p.sun_light = spec.interreflection, spec.sun_light
    if spec.latitude is not None and spec.date is not None:
        p.sun_from = "PLACE"
        p.latitude, p.longitude, p.timezone = spec.latitude, spec.longitude, spec.timezone_hours
        p.year, p.month, p.day = (int(x) for x in spec.date.split("-"))
    else:
        p.sun_from = "ANGLES"
        p.sun_elevation = math.radians(spec.sun_elevation_deg)
        p.sun_azimuth = math.radians(spec.sun_azimuth_deg)


def sun_object(scene, create: bool = False):
    """The sun light the sky drives: the Sky panel's Sun Light, else the scene's only sun, else
    one named "Zenith Sun"; with create, a new "Zenith Sun" when the scene has no sun.
    Several suns and none chosen: BakeError. Returns (object or None, created)."""
    chosen = scene.zenith.sky.sun_object
    if chosen is not None and chosen.type == "LIGHT" and chosen.data.type == "SUN" and chosen.name in scene.objects:
        return chosen, False
    suns = [ob for ob in scene.objects if ob.type == "LIGHT" and ob.data.type == "SUN"]
    named = [ob for ob in suns if ob.name == SUN_NAME]
    if len(suns) == 1 or named:
        return (named or suns)[0], False
    if len(suns) > 1:
        raise BakeError(f"the scene has {len(suns)} sun lights; choose the one the sky drives "
                        "(Zenith Lightmaps > Sky > Sun Light)")
    if not create:
        return None, False
    light = bpy.data.lights.new(SUN_NAME, "SUN")
    ob = bpy.data.objects.new(SUN_NAME, light)
    scene.collection.objects.link(ob)
    ob.location = (0.0, 0.0, 10.0)
    return ob, True


def sun_state(ob) -> tuple:
    """What drive_sun changes, to put back with restore_sun."""
    light = ob.data
    return (ob.matrix_world.copy(), tuple(light.color), float(light.energy), float(light.angle),
            bool(getattr(light, "use_temperature", False)), float(light.exposure))


def restore_sun(ob, state) -> None:
    light = ob.data
    ob.matrix_world, light.color, light.energy, light.angle = state[0], state[1], state[2], state[3]
    if hasattr(light, "use_temperature"):
        light.use_temperature = state[4]
    light.exposure = state[5]


def drive_sun(ob, spec, irradiance=None, cache_dir: str | None = None) -> np.ndarray:
    """Point the sun light ob along spec's sun and give it the atmosphere's sun: strength =
    the largest channel of the direct irradiance (kernels.skylight.sun_irradiance, W/m^2/nm
    x sky strength, the sky's units), colour = irradiance / strength, angle = the sun's
    angular diameter. irradiance: (3,) precomputed (the time-of-day fit's table), else it is
    looked up in the atmosphere tables. Returns the irradiance (3,)."""
    from mathutils import Matrix, Vector

    if irradiance is None:
        irradiance = sky_model.sun_irradiance(spec, cache_dir=cache_dir)[0]
    e = np.clip(np.nan_to_num(np.asarray(irradiance, np.float64).reshape(3)), 0.0, None)
    peak = float(e.max())
    light = ob.data
    light.energy = peak
    light.color = tuple(float(x) for x in (e / peak if peak > 0.0 else np.ones(3)))
    light.exposure = 0.0
    if hasattr(light, "use_temperature"):
        light.use_temperature = False
    light.angle = 2.0 * float(spec.atmosphere_parameters().sun_angular_radius)
    # A sun light shines along its local -Z: +Z towards the sun.
    rotation = Vector(tuple(float(x) for x in spec.sun_direction)).to_track_quat("Z", "Y")
    location, _, scale = ob.matrix_world.decompose()
    ob.matrix_world = Matrix.LocRotScale(location, rotation, scale)
    return e


def apply_sky(scene, spec, world_path: str, cache_dir: str | None = None) -> bool:
    """spec into the scene without a bake: the World shows it, the driven sun follows it, and a
    relightable bake (the "Zenith Sky PRT" group) is relit with it, since transfer does not
    depend on the sky. Returns True when the bake's sky light changed. A spec with more SH
    bands than the baked transfer is a BakeError (that needs a re-bake)."""
    if spec is None:
        raise BakeError("the Sky panel's sky is None; choose Atmosphere or CIE Sky")
    group = bpy.data.node_groups.get(GROUP_NAME)
    relit = group is not None and "zenith_bands" in group and spec.prt
    if relit and spec.bands > int(group["zenith_bands"]):
        raise BakeError(f"the bake holds {int(group['zenith_bands'])} SH bands of transfer, the sky asks for "
                        f"{spec.bands}; re-bake, or lower SH Bands")
    world = sky_world_image(spec, cache_dir=cache_dir)  # computed before anything changes
    if spec.sun_light:
        ob, _ = sun_object(scene, create=True)
        drive_sun(ob, spec, cache_dir=cache_dir)
        scene.zenith.sky.sun_object = ob
    if relit:
        store_spec(scene, spec)
        update_sky_time(scene, spec, cache_dir)
    from . import sky

    sky.set_world_background(scene, sky.write_sky_exr(world_path, world))
    return relit


# ---------------------------------------------------------------------------------------------
# Time of day


def store_spec(scene, spec: sky_model.SkySpec) -> None:
    """Keep the sky with the scene (JSON in scene["zenith_sky"]); a spec with a time also sets
    the time of day (scene.zenith.time_of_day where that property exists, else
    scene["zenith_time_of_day"])."""
    scene[SKY_KEY] = spec.to_json()
    if spec.time_hours is None:
        return
    props = getattr(scene, "zenith", None)
    if props is not None and hasattr(props, "time_of_day"):
        props.time_of_day = float(spec.time_hours)
    else:
        scene[TIME_KEY] = float(spec.time_hours)


def load_spec(scene):
    """The scene's SkySpec, or None."""
    text = scene.get(SKY_KEY)
    if not text:
        return None
    return sky_model.SkySpec.from_json(text)


def time_of_day(scene):
    """Local clock hours the scene asks for: scene.zenith.time_of_day if the property exists,
    else scene["zenith_time_of_day"], else None."""
    props = getattr(scene, "zenith", None)
    value = getattr(props, "time_of_day", None) if props is not None else None
    if value is None:
        value = scene.get(TIME_KEY)
    return None if value is None else float(value)


def sky_fit(scene, spec: sky_model.SkySpec, cache_dir: str | None = None) -> sky_model.SkyFit:
    """spec's time-of-day fit: from this process's memory, else from scene["zenith_sky_fit"]
    when its key matches (a reopened file needs no atmosphere tables), else computed; kept in
    both. Per frame this is a dictionary lookup and a string compare."""
    key = spec.fit_key()
    fit = sky_model.cached_fit(key)
    stored_key = scene.get(FIT_KEY_KEY)
    if fit is not None and stored_key == key:
        return fit
    if fit is None and stored_key == key:
        try:
            fit = sky_model.SkyFit.from_dict(json.loads(scene[FIT_KEY]))
            sky_model.keep_fit(fit)
        except (KeyError, ValueError, TypeError):
            fit = None
    if fit is None:
        fit = sky_model.sky_fit_table(spec, cache_dir=cache_dir or _default_cache_dir())
    if stored_key != key:
        try:
            scene[FIT_KEY] = json.dumps(fit.to_dict())
            scene[FIT_KEY_KEY] = key
        except (AttributeError, RuntimeError):  # data not writable in this state (rendering)
            pass
    return fit


def _default_cache_dir() -> str:
    import tempfile

    return os.path.join(tempfile.gettempdir(), "zenith", "atmosphere")


def update_sky_time(scene, spec: sky_model.SkySpec | None = None, cache_dir: str | None = None,
                    world: bool = False):
    """Relight the PRT sky for the scene's time of day: spec (default: the scene's) moved to
    `time_of_day(scene)` when it has a place and date, its fitted SH (one polynomial
    evaluation and a rotation about z) written into the scene properties the "Zenith Sky
    PRT" group reads; a driven sun follows. world: the Zenith World follows too
    (`follow_world`, ~70 ms for the atmosphere). Returns (spec used, coefficients (K, 3)),
    or None without a sky."""
    spec = spec or load_spec(scene)
    if spec is None:
        return None
    hours = time_of_day(scene)
    if hours is not None:
        spec = spec.at_time(hours)
    fit = sky_fit(scene, spec, cache_dir)
    coefficients = fit.for_spec(spec)
    write_coefficients(coefficients, scene=scene)
    if spec.sun_light and spec.prt:  # a static bake's sun stays where it was baked
        ob, _ = sun_object(scene)
        if ob is not None:
            drive_sun(ob, spec, fit.sun_irradiance(spec.sun_elevation_deg, spec.strength), cache_dir)
    if world and spec.prt:
        follow_world(scene, spec, cache_dir)
    return spec, coefficients


LIVE_WORLD_IMAGE = "Zenith Sky Live"
LIVE_WORLD_WIDTH = 256


def follow_world(scene, spec, cache_dir: str | None = None, width: int = LIVE_WORLD_WIDTH) -> bool:
    """Show spec's sky in the Zenith World as an in-memory image "Zenith Sky Live" of `width`
    x width / 2 (the baked EXR stays on disk; Update Sky or a bake put a full-size one back).
    Only when the scene's World is Zenith's. Returns whether it changed the World."""
    from . import sky

    world = scene.world
    if world is None or world.name != sky.WORLD_NAME or world.node_tree is None:
        return False
    texture = next((n for n in world.node_tree.nodes
                    if n.bl_idname == "ShaderNodeTexEnvironment" and n.label == sky.NODE_LABEL), None)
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


@bpy.app.handlers.persistent
def _on_frame_change(scene, *args):
    if SKY_KEY not in scene or bpy.data.node_groups.get(GROUP_NAME) is None:
        return
    screen = getattr(bpy.context, "screen", None)
    playing = bool(getattr(screen, "is_animation_playing", False))
    try:
        # Renders and scrubbing move the World too; viewport playback only the PRT and the sun.
        update_sky_time(scene, world=not playing)
    except (BakeError, RuntimeError, AttributeError) as error:  # a bad spec or locked data must not
        # break playback or a render
        print(f"zenith: sky not updated: {error}", file=sys.stderr)


def register_time_handler() -> None:
    """Relight the sky on every frame change (playback, scrubbing, rendering)."""
    handlers = bpy.app.handlers.frame_change_post
    if not any(getattr(h, "__name__", "") == _on_frame_change.__name__ and getattr(h, "__module__", "") == __name__
               for h in handlers):
        handlers.append(_on_frame_change)


def unregister_time_handler() -> None:
    handlers = bpy.app.handlers.frame_change_post
    for h in list(handlers):
        if getattr(h, "__name__", "") == _on_frame_change.__name__ and getattr(h, "__module__", "") == __name__:
            handlers.remove(h)


# ---------------------------------------------------------------------------------------------
# Command line


def sky_cli_options(bake_parser: argparse.ArgumentParser) -> None:
    """Add the sky options to the `bake` parser. Values are checked by `spec_from_args`, so
    every bad value is a one-line BakeError whatever parser class holds them."""
    g = bake_parser.add_argument_group("sky")
    g.add_argument("--sky", default=None, metavar="none|atmosphere|cie",
                   help="sky light (default: the scene's Zenith sky, else none)")
    g.add_argument("--cie-type", default=None, metavar="1..15", help="CIE standard general sky (12: clear)")
    g.add_argument("--sun", default=None, metavar="ELEVATION,AZIMUTH",
                   help="sun in degrees, azimuth clockwise from north (+Y); below the horizon: --sun=-6,270")
    g.add_argument("--time", default=None, metavar="'YYYY-MM-DD HH:MM'", help="local clock time (needs --location)")
    g.add_argument("--location", default=None, metavar="LAT,LON[,TZ]",
                   help="degrees north and east, time zone hours east of Greenwich (default 0)")
    g.add_argument("--atmosphere", default=None, metavar="NAME",
                   help=f"atmosphere preset: {', '.join(atmosphere_model.PRESETS)} (default earth)")
    g.add_argument("--sky-bands", default=None, metavar="L", help="SH bands of the sky light (default 3)")
    g.add_argument("--prt", action="store_true",
                   help="store transfer pages and relight the sky in the materials (time of day without re-bake)")
    g.add_argument("--sky-bounce", action="store_true",
                   help="one diffuse bounce of sky light (on by itself with --bounces 1 or more)")
    g.add_argument("--sun-light", action="store_true",
                   help="drive the scene's sun light from the atmosphere: direction, colour, irradiance")


def _parse_location(text):
    parts = str(text).split(",")
    if len(parts) not in (2, 3):
        raise BakeError(f"--location {text!r}: expected LAT,LON or LAT,LON,TZ in degrees and hours")
    lat = parse_number(parts[0], "--location latitude")
    lon = parse_number(parts[1], "--location longitude")
    tz = parse_number(parts[2], "--location time zone") if len(parts) == 3 else 0.0
    if not -90.0 <= lat <= 90.0:
        raise BakeError(f"--location latitude {lat:g} is outside -90..90 degrees")
    if not -180.0 <= lon <= 360.0:
        raise BakeError(f"--location longitude {lon:g} is outside -180..360 degrees")
    if not -14.0 <= tz <= 14.0:
        raise BakeError(f"--location time zone {tz:g} is outside -14..14 hours")
    return lat, lon, tz


def spec_from_args(args, default: sky_model.SkySpec | None = None, table_sizes: str | None = None):
    """The SkySpec the bake's sky options ask for, or None for no sky light.

    --sky none: None. No --sky: the scene's sky (default) with the given options applied, or,
    with no scene sky, 'cie' if --cie-type is given, 'atmosphere' if any other sky option is,
    else None. --sun and --time exclude each other; --time needs --location. table_sizes: the
    atmosphere tables of a sky made here (the bake preset's; a scene sky keeps its own).
    """
    kind = getattr(args, "sky", None)
    cie_type = getattr(args, "cie_type", None)
    sun = getattr(args, "sun", None)
    when = getattr(args, "time", None)
    location = getattr(args, "location", None)
    atmosphere = getattr(args, "atmosphere", None)
    bands = getattr(args, "sky_bands", None)
    flags = {name: bool(getattr(args, name, False)) for name in ("prt", "sky_bounce", "sun_light")}
    if kind is not None:
        kind = str(kind).strip().lower()
        if kind == "none":
            if any(v is not None for v in (cie_type, sun, when, location, atmosphere, bands)) or any(flags.values()):
                raise BakeError("--sky none takes no other sky options")
            return None
        if kind not in ("atmosphere", "cie"):
            raise BakeError(f"--sky {args.sky!r}: choose from none, atmosphere, cie")
    given = any(v is not None for v in (sun, when, location, atmosphere, bands)) or any(flags.values())
    if kind is None:
        if default is not None:
            kind = default.kind
        elif cie_type is not None:
            kind = "cie"
        elif given:
            kind = "atmosphere"
        else:
            return None
    fields = {} if default is None else {k: v for k, v in json.loads(default.to_json()).items()}
    if default is None and table_sizes is not None:
        fields["table_sizes"] = table_sizes
    fields["kind"] = kind
    if cie_type is not None:
        if kind != "cie":
            raise BakeError("--cie-type needs --sky cie")
        number = parse_number(cie_type, "--cie-type", int)
        if number not in cie.CIE_SKY_TYPES:
            raise BakeError(f"--cie-type {number} is not one of 1..15")
        fields["cie_type"] = number
    if atmosphere is not None:
        if atmosphere not in atmosphere_model.PRESETS:
            raise BakeError(f"--atmosphere {atmosphere!r}: choose from {', '.join(atmosphere_model.PRESETS)}")
        fields["atmosphere"] = atmosphere
    if bands is not None:
        number = parse_number(bands, "--sky-bands", int)
        if not 1 <= number <= sky_model.MAX_BANDS:
            raise BakeError(f"--sky-bands {number} must be 1..{sky_model.MAX_BANDS}")
        fields["bands"] = number
    for flag, field in (("prt", "prt"), ("sky_bounce", "interreflection"), ("sun_light", "sun_light")):
        if flags[flag]:
            fields[field] = True
    if sun is not None and when is not None:
        raise BakeError("--sun and --time exclude each other: give the sun or the time")
    if location is not None and when is None:
        raise BakeError("--location needs --time 'YYYY-MM-DD HH:MM'")
    if sun is not None:
        from .sky import parse_sun

        elevation, azimuth = parse_sun(sun)
        for key in ("latitude", "longitude", "date", "time_hours"):
            fields[key] = None
        fields["sun_elevation_deg"], fields["sun_azimuth_deg"] = elevation, azimuth
    if when is not None:
        if location is None:
            raise BakeError("--time needs --location LAT,LON[,TZ]")
        lat, lon, tz = _parse_location(location)
        for key in ("latitude", "longitude", "timezone_hours", "date", "time_hours",
                    "sun_elevation_deg", "sun_azimuth_deg"):
            fields.pop(key, None)
        return sky_model.SkySpec.from_time(lat, lon, when, tz, **fields)
    return sky_model.SkySpec.from_json(fields)
