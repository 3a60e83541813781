"""The relightable sky's Blender side: transfer pages on disk and the PRT node group.

- `write_transfer_pages` and `load_transfer_images`: per-texel transfer vectors as float32
  EXR UDIM pages next to the lightmaps, `<stem>_prt<g>.<1001 + page>.exr`, three transfer
  channels per file (group g holds coefficients 3g, 3g+1, 3g+2; interreflected transfer, one
  per colour channel, holds coefficient g's R, G, B in group g).
- `wire_prt`: a shared node group "Zenith Sky PRT" samples those images on the Lightmap UV and
  computes albedo x dot(transfer, sky SH) / pi; the sky SH coefficient k is the scene's custom
  property "zenith_sky_sh_k" (R, G, B radiance), read by a View Layer Attribute node, so a
  relight writes nine scene properties whatever the number of materials (bench/sky.py times
  the alternative, node socket values per material). Its colour is added to what feeds
  writeback.wire_material's "Zenith Emission".
Everything added is named "Zenith ..." (writeback.unwire_material removes the material nodes,
`clear_prt` the group, the images and the coefficients).
"""

from __future__ import annotations

import math
import os

import bpy
import numpy as np

from ..kernels.scene import BakeError
from . import exr, writeback

GROUP_NAME = "Zenith Sky PRT"
GROUP_NODE = "Zenith Sky PRT"
ADD_NODE = "Zenith Sky Add"
IMAGE_PREFIX = "Zenith Sky PRT "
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
    (H, W, K, 3) interreflected transfer, rows from the bottom (exr's convention), or None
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

    finals = iter(exr.write_all_or_none(items()))
    files = [[next(finals) if p is not None else None for p in pages] for _ in range(groups)]

    def remove_stale(g, written) -> None:
        """Group g's tiles of pages not written now, and of pages past the last."""
        for k in range(len(pages)):
            stale = transfer_tile_path(folder, stem, g, k)
            if k not in written and os.path.exists(stale):
                os.remove(stale)
        exr.remove_tiles_from(lambda k: transfer_tile_path(folder, stem, g, k), len(pages))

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


def wire_prt(material, images, uv_name: str, bands: int = 3, coloured: bool = False):
    """Add the sky PRT light to a material: Emission colour = (what writeback.wire_material
    feeds it, albedo x lightmap) + "Zenith Sky PRT"(UV, albedo).

    images: the transfer images (`load_transfer_images`). The material must already carry
    writeback's Zenith nodes (writeback.wire_material). Re-running updates the same nodes.
    Returns the group node.
    """
    tree = material.node_tree
    if tree is None:
        raise BakeError(f"material {material.name} has no node tree")
    nodes, links = tree.nodes, tree.links
    if nodes.get(writeback.NODE_PREFIX + "Emission") is None:
        raise BakeError(f"material {material.name}: wire the lightmap (writeback.wire_material) before the sky")
    emission = nodes[writeback.NODE_PREFIX + "Emission"]
    multiply = nodes.get(writeback.NODE_PREFIX + "Albedo x Light")
    group = prt_group(images, bands, coloured)
    node = nodes.get(GROUP_NODE)
    if node is None:
        node = nodes.new("ShaderNodeGroup")
        node.name = node.label = GROUP_NODE
        x, y = emission.location
        node.location = (x - 200.0, y - 250.0)
    node.node_tree = group
    links.new(writeback.lightmap_uv(tree, uv_name), node.inputs["UV"])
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
    """Remove the group, the transfer images and (with a scene) the sky SH coefficients."""
    group = bpy.data.node_groups.get(GROUP_NAME)
    if group is not None:
        bpy.data.node_groups.remove(group)
    g = 0
    while (image := bpy.data.images.get(f"{IMAGE_PREFIX}{g}")) is not None:
        bpy.data.images.remove(image)
        g += 1
    if scene is not None:
        k = 0
        while COEFFICIENT_PROPERTY.format(k) in scene:
            del scene[COEFFICIENT_PROPERTY.format(k)]
            k += 1
