"""A level built the way artists build one: a modular kit placed as collection instances.

    .venv/bin/python demo/modular.py [--out demo/out] [--preset preview] [--bounces 2]

Floor tiles, walls and pillars are kit pieces, each its own collection, placed as collection
instances; crates are linked duplicates of one mesh; a colonnade is an Array modifier and a gate a Mirror
modifier; a pipe is a curve and a sign is text. Bakes it headless and renders the baked result to
demo/out/modular.png with Cycles.
"""

import argparse
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import level  # noqa: E402  (the demo's materials, renderer and source-tree loader)


def _material(bpy, name, color):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    bsdf.inputs["Roughness"].default_value = 1.0
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    return mat


def _piece(bpy, kit, name, kind, size, location, mat):
    """A kit piece: its own collection (outside the scene) holding one mesh object."""
    if kind == "box":
        bpy.ops.mesh.primitive_cube_add(size=1, location=location)
    else:
        bpy.ops.mesh.primitive_cylinder_add(vertices=16, radius=0.5, depth=1, location=location)
    ob = bpy.context.object
    ob.name = name
    ob.scale = size
    bpy.ops.object.transform_apply(scale=True)
    ob.data.materials.append(mat)
    bpy.context.scene.collection.objects.unlink(ob)
    collection = bpy.data.collections.new(name)
    collection.objects.link(ob)
    kit.children.link(collection)
    return collection


def _place(bpy, collection, name, location, rotation=0.0):
    empty = bpy.data.objects.new(name, None)
    empty.instance_type, empty.instance_collection = "COLLECTION", collection
    empty.location, empty.rotation_euler = location, (0.0, 0.0, rotation)
    bpy.context.scene.collection.objects.link(empty)
    return empty


def build():
    """The modular level in a new scene; returns it."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    stone, plaster, wood = (_material(bpy, n, c) for n, c in
                            (("Stone", (0.55, 0.52, 0.48)), ("Plaster", (0.8, 0.78, 0.72)),
                             ("Wood", (0.45, 0.3, 0.18))))
    kit = bpy.data.collections.new("Kit")  # the kit's pieces, kept out of the scene
    tile = _piece(bpy, kit, "Floor Tile", "box", (4, 4, 0.2), (0, 0, -0.1), stone)
    wall = _piece(bpy, kit, "Wall", "box", (4, 0.3, 3), (0, 0, 1.5), plaster)
    pillar = _piece(bpy, kit, "Pillar", "cyl", (0.5, 0.5, 3), (0, 0, 1.5), stone)
    for i in range(4):
        for j in range(3):
            _place(bpy, tile, f"Tile {i}{j}", (4 * i - 6, 4 * j - 4, 0))
    for i in range(4):
        _place(bpy, wall, f"Back Wall {i}", (4 * i - 6, 6, 0))
    for j in range(3):
        _place(bpy, wall, f"Side Wall {j}", (-8, 4 * j - 4, 0), rotation=math.pi / 2)
    for i in range(3):
        _place(bpy, pillar, f"Pillar {i}", (4 * i - 4, 2, 0))
    bpy.ops.mesh.primitive_cylinder_add(vertices=16, radius=0.2, depth=2.6, location=(-5, -3, 1.3))
    colonnade = bpy.context.object
    colonnade.name = "Colonnade"
    colonnade.data.materials.append(stone)
    array = colonnade.modifiers.new("Array", "ARRAY")
    array.count, array.relative_offset_displace = 5, (4.0, 0.0, 0.0)
    bpy.ops.mesh.primitive_cube_add(size=1, location=(0, 1.0, 1.2))
    gate = bpy.context.object  # one post of a gate; its Mirror modifier makes the other
    gate.name, gate.scale = "Gate", (0.4, 0.4, 2.4)
    bpy.ops.object.transform_apply(location=True, scale=True)
    gate.data.materials.append(plaster)
    mirror = gate.modifiers.new("Mirror", "MIRROR")
    mirror.use_axis = (False, True, False)  # the second post across the object's y = 0
    gate.location = (5.5, -1.5, 0)
    bpy.ops.mesh.primitive_cube_add(size=0.8, location=(2, -2, 0.4))
    crate = bpy.context.object
    crate.name = "Crate"
    crate.data.materials.append(wood)
    for k, (x, y, angle) in enumerate(((3.2, -2.6, 0.3), (2.4, -3.6, -0.5))):
        twin = bpy.data.objects.new(f"Crate {k + 1}", crate.data)  # linked duplicates (Alt+D)
        twin.location, twin.rotation_euler = (x, y, 0.4), (0, 0, angle)
        bpy.context.scene.collection.objects.link(twin)
    bpy.ops.curve.primitive_bezier_curve_add(location=(-7, 0, 2.4))
    pipe = bpy.context.object
    pipe.name, pipe.scale = "Pipe", (3, 3, 3)
    pipe.data.bevel_depth, pipe.data.use_fill_caps = 0.08, True  # closed ends: no inside on view
    pipe.rotation_euler = (0, 0, math.pi / 2)
    bpy.ops.object.text_add(location=(-2, 5.8, 1.6), rotation=(math.pi / 2, 0, 0))
    sign = bpy.context.object
    sign.name, sign.data.body, sign.data.extrude = "Sign", "ZENITH", 0.02
    sign.data.materials.append(wood)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy, sun.data.angle = 4.0, math.radians(3)
    sun.rotation_euler = (math.radians(50), math.radians(10), math.radians(35))
    bpy.context.scene.collection.objects.link(sun)
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy, lamp.data.shadow_soft_size, lamp.data.color = 200.0, 0.1, (1.0, 0.8, 0.6)
    lamp.location = (-4, 3, 2.5)
    bpy.context.scene.collection.objects.link(lamp)
    return bpy.context.scene


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--out", default=os.path.join(level.ROOT, "demo", "out"))
    p.add_argument("--preset", default="preview")
    p.add_argument("--bounces", type=int, default=2)
    args = p.parse_args()
    level.load_zenith()
    build()
    level.bake_and_render(args.out, "modular", "modular_", args.preset, args.bounces)


if __name__ == "__main__":
    main()
