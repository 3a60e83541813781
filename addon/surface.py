"""Blender data in: the colour a surface really has where light bounces off it.

A material whose colour comes from a node tree (an image texture on Base Color, a procedural
emission) or whose Principled BSDF has a specular layer has no single number Zenith could
read off a socket.  Cycles evaluates it instead: Diffuse Color, Glossy Color and Emit bakes
on the lightmap's own UVs give, per texel, the diffuse albedo after the specular layer's
share, the light the glossy lobe sends on (taken as bouncing on like the diffuse part) and
the emitted radiance.  Materials of plain constant values keep their socket values.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..kernels.principled import NO_LAYER
from ..kernels.scene import BakeError
from ..kernels.texels import rasterize, rasterize_centres
from .snapshot import specular_layer

COLOR_SAMPLES = 4  # Cycles samples per texel of a colour bake: anti-aliasing of the texture only
SPECULAR_INPUTS = ("Specular IOR Level", "Metallic", "Transmission Weight", "Coat Weight", "Sheen Weight")


def _surface_node(material):
    """The shader node behind the material's active output (and any Zenith mix), or None."""
    tree = material.node_tree
    if tree is None:
        return None
    output = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial" and n.is_active_output), None)
    surface = output.inputs["Surface"] if output is not None else None
    if surface is None or not surface.links:
        return None
    node = surface.links[0].from_node
    while node.name.startswith("Zenith ") and node.inputs[1].links:
        node = node.inputs[1].links[0].from_node
    return node


def _plain(material, albedo: bool) -> bool:
    """True where the material's surface is one Principled, Diffuse or Emission node whose
    socket values are its colours: constant inputs, and (for ``albedo``) no specular layer but
    one Zenith models from its sockets (snapshot.specular_layer).  With ``albedo`` False only
    the emission counts (a bake of direct light only)."""
    node = _surface_node(material)
    if node is None:
        return True
    inputs = node.inputs
    if node.bl_idname == "ShaderNodeBsdfPrincipled":
        if inputs["Emission Color"].links or inputs["Emission Strength"].links:
            return False
        layered = specular_layer(node) == NO_LAYER and any(
            name in inputs and (inputs[name].links or inputs[name].default_value > 0) for name in SPECULAR_INPUTS)
        return not albedo or not (inputs["Base Color"].links or layered)
    if node.bl_idname == "ShaderNodeBsdfDiffuse":
        return not albedo or not inputs["Color"].links
    if node.bl_idname == "ShaderNodeEmission":
        return not (inputs["Color"].links or inputs["Strength"].links)
    return False


def needs_color_bake(objects, albedo: bool = True) -> list:
    """The objects with a material that is not ``_plain`` (and so needs Cycles' colour bakes)."""
    return [ob for ob in objects
            if any(s.material is not None and not _plain(s.material, albedo) for s in ob.material_slots)]


def _zenith_mixes(objects):
    """(node, Fac) of every Zenith mix in front of the objects' material outputs."""
    found = {}
    for ob in objects:
        for slot in ob.material_slots:
            tree = slot.material.node_tree if slot.material is not None else None
            for node in tree.nodes if tree is not None else ():
                if node.name.startswith("Zenith ") and "zenith_from_node" in node:
                    found[node.as_pointer()] = (node, node.inputs["Fac"].default_value)
    return list(found.values())


def _bake(kind, objects, image, uv_layer, passes=None):
    """One Cycles bake of ``kind`` of ``objects`` on UV map ``uv_layer`` into ``image``: (H, W, 4)
    float32, rows from the bottom."""
    added, mixes = [], _zenith_mixes(objects)
    try:
        for mix, _ in mixes:  # Cycles evaluates the user's own shader, not an earlier bake's light
            mix.inputs["Fac"].default_value = 0.0
        for ob in objects:
            for slot in ob.material_slots:
                if slot.material is None or slot.material.node_tree is None:
                    continue
                tree = slot.material.node_tree
                node = tree.nodes.new("ShaderNodeTexImage")
                node.image = image
                tree.nodes.active = node
                added.append((tree, node))
        bpy.ops.object.select_all(action="DESELECT")
        for ob in objects:
            ob.select_set(True)
        bpy.context.view_layer.objects.active = objects[0]
        options = dict(type=kind, margin=0, use_clear=True, uv_layer=uv_layer)
        if passes:
            options["pass_filter"] = passes
        try:
            bpy.ops.object.bake(**options)
        except RuntimeError as error:
            names = ", ".join(ob.name for ob in objects[:3]) + (" ..." if len(objects) > 3 else "")
            raise BakeError(f"Cycles could not evaluate the materials of {names}: "
                            f"{str(error).strip().splitlines()[-1]}") from error
    finally:
        for tree, node in added:
            tree.nodes.remove(node)
        for mix, fac in mixes:
            mix.inputs["Fac"].default_value = fac
    pixels = np.empty(image.size[0] * image.size[1] * 4, np.float32)
    image.pixels.foreach_get(pixels)
    return pixels.reshape(image.size[1], image.size[0], 4)


def _page_colors(objects, width, height, uv_layer):
    """(albedo (H, W, 3), emission (H, W, 3), covered (H, W) bool) of ``objects`` on one page,
    as Cycles bakes them: the texels whose centres lie inside a triangle."""
    image = bpy.data.images.new("Zenith Surface Colour", width, height, float_buffer=True, alpha=True)
    try:
        diffuse = _bake("DIFFUSE", objects, image, uv_layer, {"COLOR"})
        glossy = _bake("GLOSSY", objects, image, uv_layer, {"COLOR"})
        emit = _bake("EMIT", objects, image, uv_layer)
    finally:
        bpy.data.images.remove(image)
    covered = diffuse[..., 3] > 0
    albedo = np.clip(diffuse[..., :3] + glossy[..., :3], 0.0, 1.0)
    return albedo, emit[..., :3].copy(), covered


class _SceneState:
    """The render and selection settings a colour bake changes, put back on exit."""

    def __init__(self, scene):
        self.scene = scene

    def __enter__(self):
        scene, cycles = self.scene, self.scene.cycles
        layer = bpy.context.view_layer
        self.saved = (scene.render.engine, cycles.samples, cycles.use_adaptive_sampling, cycles.use_denoising,
                      [ob for ob in layer.objects if ob.select_get()], layer.objects.active)
        scene.render.engine = "CYCLES"
        cycles.samples = COLOR_SAMPLES
        cycles.use_adaptive_sampling = False
        cycles.use_denoising = False
        return self

    def __exit__(self, *exc):
        scene, cycles = self.scene, self.scene.cycles
        engine, cycles.samples, cycles.use_adaptive_sampling, cycles.use_denoising, selected, active = self.saved
        scene.render.engine = engine
        layer = bpy.context.view_layer
        for ob in layer.objects:
            ob.select_set(ob in selected)
        layer.objects.active = active
        return False


def triangle_means(image, covered, uv_px):
    """Per triangle of one object, the mean of ``image`` (H, W, C) over its covered texel
    centres ((T, C) float32; uv_px (T, 3, 2) in texels; a triangle holding none takes the
    covered texel under its centroid, or else its object's mean), and ``image`` with the
    object's border texels that Cycles leaves out (Zenith's conservative coverage) set to their
    triangle's mean: no neighbouring chart's colour bleeds in."""
    height, width = covered.shape
    flat = image.reshape(height * width, -1)
    channels = flat.shape[1]
    tri, texel = rasterize_centres(uv_px, width, height)
    keep = covered.ravel()[texel]
    tri, texel = tri[keep], texel[keep]
    total = np.zeros((len(uv_px), channels))
    np.add.at(total, tri, flat[texel])
    count = np.bincount(tri, minlength=len(uv_px))
    fallback = flat[texel].mean(axis=0) if len(texel) else np.zeros(channels)
    means = np.where(count[:, None] > 0, total / np.maximum(count, 1)[:, None], fallback).astype(np.float32)
    cover = rasterize(uv_px.astype(np.float32), width, height)
    border = ~covered.ravel()[cover.texel]
    out = flat.copy()
    out[cover.texel[border]] = means[cover.triangle[border]]
    return means, out.reshape(image.shape)


def paint_triangles(image, uv_px, values):
    """``image`` (H, W, C) with every texel an object's triangles touch (conservative coverage,
    uv_px (T, 3, 2) in texels) set to its triangle's ``values`` (T, C)."""
    height, width = image.shape[:2]
    cover = rasterize(uv_px.astype(np.float32), width, height)
    out = image.reshape(height * width, -1).copy()
    out[cover.texel] = values[cover.triangle]
    return out.reshape(image.shape)


def resample_shared(colors, page_sizes, page, uv_px, scale, offset):
    """(albedo (H, W, 3), emission (H, W, 3), covered (H, W), texels) on ``page`` of an object that
    shares its mesh (uv_px (T, 3, 2) its texels there): at each texel its triangles touch, the
    colours of ``colors`` (surface_colors' pages) at the same point of the mesh, where this
    object's full UDIM UVs are the baked one's x ``scale`` + ``offset``; nearest texel."""
    width, height = page_sizes[page]
    texel = np.unique(rasterize(uv_px.astype(np.float32), width, height).texel)
    u = (page + (texel % width + 0.5) / width - offset[0]) / scale[0]
    v = ((texel // width + 0.5) / height - offset[1]) / scale[1]
    source = np.floor(u).astype(np.int64)
    albedo, emission = np.zeros((height * width, 3), np.float32), np.zeros((height * width, 3), np.float32)
    covered = np.zeros(height * width, bool)
    for p in np.unique(source):
        if p < 0 or p >= len(colors) or colors[p] is None:
            continue
        pick = source == p
        w, h = page_sizes[p]
        x = np.clip(((u[pick] - p) * w).astype(np.int64), 0, w - 1)
        y = np.clip((v[pick] * h).astype(np.int64), 0, h - 1)
        a, e, c = colors[p]
        albedo[texel[pick]], emission[texel[pick]], covered[texel[pick]] = a[y, x], e[y, x], c[y, x]
    shape = (height, width)
    return albedo.reshape(*shape, 3), emission.reshape(*shape, 3), covered.reshape(shape), texel


def surface_colors(scene, objects, pages, page_sizes, uv_layer: str):
    """Per page, (albedo (H, W, 3), emission (H, W, 3), covered (H, W)) of ``objects`` (their
    lightmap UVs written, ``pages`` their page numbers) by Cycles' colour bakes, or None for a page
    none of them is on.  Each object's UVs are moved onto tile 1001 while its page bakes.
    Objects with an empty material slot, or hidden from renders (Cycles cannot bake them), are
    left out (their socket values stand); the second
    value returned is the set of the names of the objects baked."""
    out, baked = [None] * len(page_sizes), set()
    with _SceneState(scene):
        for page in sorted(set(pages)):
            members = [ob for ob, p in zip(objects, pages) if p == page and not ob.hide_render
                       and ob.material_slots and all(s.material is not None and s.material.node_tree is not None
                                                     for s in ob.material_slots)]
            if not members:
                continue
            baked |= {ob.name for ob in members}
            saved = [_shift_uvs(ob, uv_layer, -page) for ob in members]
            try:
                out[page] = _page_colors(members, *page_sizes[page], uv_layer)
            finally:
                for ob, values in zip(members, saved):
                    ob.data.uv_layers[uv_layer].uv.foreach_set("vector", values)
    return out, baked


def _shift_uvs(ob, uv_layer, shift):
    """Move the object's ``uv_layer`` by ``shift`` along U; returns its values before."""
    layer = ob.data.uv_layers[uv_layer]
    values = np.empty(len(layer.uv) * 2, np.float32)
    layer.uv.foreach_get("vector", values)
    moved = values.copy()
    moved[0::2] += shift
    layer.uv.foreach_set("vector", moved)
    return values
