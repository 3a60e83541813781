"""Procedural test scenes and a Cycles Diffuse bake on Zenith's own UV map."""

import math

import bpy
import numpy as np


def box(name, size, location, material=None):
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=location)
    ob = bpy.context.object
    ob.name = name
    ob.scale = size
    bpy.ops.object.transform_apply(scale=True)
    if material is not None:
        ob.data.materials.append(material)
    return ob


def plane(name, size, location, rotation=(0, 0, 0), material=None):
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=location, rotation=rotation)
    ob = bpy.context.object
    ob.name = name
    ob.scale = (size[0], size[1], 1)
    bpy.ops.object.transform_apply(scale=True)
    if material is not None:
        ob.data.materials.append(material)
    return ob


def diffuse_material(name, color=(0.8, 0.8, 0.8)):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*color, 1)
    mat.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 1.0
    # No specular layer: light bounces off it diffusely only, as Zenith assumes.
    mat.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0
    return mat


def emission_material(name, color, strength):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    tree = mat.node_tree
    for n in list(tree.nodes):
        if n.bl_idname != "ShaderNodeOutputMaterial":
            tree.nodes.remove(n)
    em = tree.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*color, 1)
    em.inputs["Strength"].default_value = strength
    tree.links.new(em.outputs[0], tree.nodes["Material Output"].inputs["Surface"])
    return mat


def small_room():
    """A 6 x 4 m floor with two walls and two boxes: contact shadows, soft shadows, corners."""
    mat = diffuse_material("Room")
    floor = plane("Floor", (6, 4), (0, 0, 0), material=mat)
    back = plane("Back Wall", (6, 3), (0, 2, 1.5), rotation=(math.pi / 2, 0, 0), material=mat)
    side = plane("Side Wall", (4, 3), (-3, 0, 1.5), rotation=(math.pi / 2, 0, math.pi / 2), material=mat)
    b1 = box("Box A", (1, 1, 1), (-1.0, 0.4, 0.5), material=mat)
    b2 = box("Box B", (0.6, 1.4, 1.6), (1.2, -0.3, 0.8), material=mat)
    return [floor, back, side, b1, b2]


def closed_room(material, thickness=0.05):
    """A 4 x 4 x 3 m room of six slabs and a block on its floor, all of ``material``."""
    t = thickness
    parts = [((4, 4, t), (0, 0, -t / 2)), ((4, 4, t), (0, 0, 3 + t / 2)),
             ((t, 4, 3), (-2 - t / 2, 0, 1.5)), ((t, 4, 3), (2 + t / 2, 0, 1.5)),
             ((4, t, 3), (0, -2 - t / 2, 1.5)), ((4, t, 3), (0, 2 + t / 2, 1.5))]
    objects = [box(f"Slab {i}", size, at, material=material) for i, (size, at) in enumerate(parts)]
    return objects + [box("Block", (0.8, 0.8, 1.0), (0.6, -0.4, 0.5), material=material)]


def add_light(kind):
    """One light of each Blender type (and an emissive quad), placed to light the small room."""
    if kind == "EMISSIVE":
        ob = plane("Glow", (1.0, 0.6), (0.3, -0.5, 2.6), rotation=(math.pi, 0, 0),
                   material=emission_material("Glow", (1.0, 0.9, 0.8), 30.0))
        ob.zenith.include = False
        return ob
    shape = None
    light_type = kind
    if kind.startswith("AREA_"):
        light_type, shape = "AREA", kind[5:]
    data = bpy.data.lights.new(kind.lower(), light_type)
    ob = bpy.data.objects.new(kind.lower(), data)
    bpy.context.scene.collection.objects.link(ob)
    data.color = (1.0, 0.8, 0.6)
    if light_type == "POINT":
        data.energy, data.shadow_soft_size = 400.0, 0.25
        ob.location = (0.5, -0.8, 2.4)
    elif light_type == "SPOT":
        data.energy, data.shadow_soft_size = 1500.0, 0.1
        data.spot_size, data.spot_blend = math.radians(70), 0.3
        ob.location = (0.0, -1.5, 2.8)
        ob.rotation_euler = (math.radians(25), 0, 0)
    elif light_type == "SUN":
        data.energy, data.angle = 3.0, math.radians(4)
        ob.rotation_euler = (math.radians(40), math.radians(-20), math.radians(30))
    else:
        data.shape = shape
        data.energy = 600.0
        data.size, data.size_y = 1.2, 0.6
        ob.location = (-0.5, -0.6, 2.7)
        ob.rotation_euler = (math.radians(15), 0, 0)
    return ob


def shadow_scene():
    """Contact shadows (crates on a floor), a thin caster (a plank) and depth complexity (stacked slabs)."""
    mat = diffuse_material("M")
    floor = plane("Floor", (10, 10), (0, 0, 0), material=mat)
    box("Crate", (1, 1, 1), (-2, -2, 0.5), material=mat)
    box("Plank", (3, 0.05, 0.05), (1.5, -2, 1.2), material=mat)
    for k in range(3):
        box(f"Slab {k}", (2.0 - 0.5 * k, 2.0 - 0.5 * k, 0.1), (1.5, 2, 0.8 + 0.7 * k), material=mat)
    sun = add_light("SUN")
    sun.data.angle = 0.0
    sun.rotation_euler = (math.radians(30), 0, math.radians(20))
    return floor


def cycles_diffuse_bake(objects, uv_name, width, height, samples=64, direct_only=True, bake_type="DIFFUSE",
                        bounces=4, glossy_bounces=0):
    """Cycles' Diffuse bake (Color off) of ``objects`` on UV map ``uv_name``: (H, W, 4) float32.

    bake_type "EMIT" bakes the emitted radiance instead, "GLOSSY_COLOR" the glossy colour (Cycles'
    Glossy bake with Color alone: the specular layer's albedo seen from the normal).  glossy_bounces: 0 leaves out light
    that reaches a texel by way of a glossy reflection elsewhere."""
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.render.bake.margin = 0
    scene.cycles.max_bounces = scene.cycles.diffuse_bounces = bounces
    scene.cycles.glossy_bounces = glossy_bounces
    scene.cycles.transmission_bounces = 0
    scene.render.bake.use_clear = True
    image = bpy.data.images.new("Cycles Bake", width, height, float_buffer=True, alpha=True)
    added = []
    for ob in objects:
        for slot in ob.material_slots:
            tree = slot.material.node_tree
            node = tree.nodes.new("ShaderNodeTexImage")
            node.image = image
            tree.nodes.active = node
            added.append((tree, node))
    bpy.ops.object.select_all(action="DESELECT")
    for ob in objects:
        ob.select_set(True)
    bpy.context.view_layer.objects.active = objects[0]
    passes = {"DIRECT"} if direct_only else {"DIRECT", "INDIRECT"}
    if bake_type == "DIFFUSE":
        bpy.ops.object.bake(type="DIFFUSE", pass_filter=passes, uv_layer=uv_name, margin=0, use_clear=True)
    elif bake_type == "GLOSSY_COLOR":
        bpy.ops.object.bake(type="GLOSSY", pass_filter={"COLOR"}, uv_layer=uv_name, margin=0, use_clear=True)
    else:
        bpy.ops.object.bake(type=bake_type, uv_layer=uv_name, margin=0, use_clear=True)
    pixels = np.empty(width * height * 4, np.float32)
    image.pixels.foreach_get(pixels)
    for tree, node in added:
        tree.nodes.remove(node)
    bpy.data.images.remove(image)
    return pixels.reshape(height, width, 4)


def object_texels(objects, uv_name, width, height):
    """(H, W) bool: texels whose centre lies inside a triangle of ``objects`` on UV map ``uv_name``."""
    from kernels.texels import rasterize_centres

    mask = np.zeros(width * height, bool)
    for ob in objects:
        mesh = ob.data
        mesh.calc_loop_triangles()
        loops = np.empty(len(mesh.loop_triangles) * 3, np.int32)
        mesh.loop_triangles.foreach_get("loops", loops)
        uv = np.empty(len(mesh.loops) * 2, np.float32)
        mesh.uv_layers[uv_name].uv.foreach_get("vector", uv)
        tri_uv = uv.reshape(-1, 2)[loops].reshape(-1, 3, 2) * np.array([width, height], np.float32)
        _, texel = rasterize_centres(tri_uv, width, height)
        mask[texel] = True
    return mask.reshape(height, width)


def erode(mask, steps=1):
    """Texels whose 8 neighbours are all in ``mask`` (drops chart borders)."""
    for _ in range(steps):
        padded = np.pad(mask, 1)
        h, w = mask.shape
        out = mask.copy()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                out &= padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
        mask = out
    return mask
