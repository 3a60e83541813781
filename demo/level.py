"""The demo level: a procedural courtyard with rooms, pillars, crates and every light type.

    .venv/bin/python demo/level.py [--out demo/out] [--scale N]

Builds the level, bakes it headless through the installed-from-source add-on,
and renders the baked result to demo/out/level.png with Cycles.  ``--scale``
repeats the block of rooms N x N times (the benchmark uses it to reach ~250k triangles).
"""

import argparse
import math
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def build(scale=1, subdivisions=0, diffuse=False):
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    mats = {}
    for name, color in (("Stone", (0.7, 0.66, 0.6)), ("Plaster", (0.85, 0.82, 0.75)),
                        ("Wood", (0.55, 0.35, 0.2)), ("Moss", (0.35, 0.5, 0.3))):
        m = bpy.data.materials.new(name)
        m.use_nodes = True
        m.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*color, 1)
        if diffuse:  # no specular layer: light bounces off diffusely only, as Zenith models it
            m.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 1.0
            m.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0
        mats[name] = m

    def add(kind, size, loc, mat, rot=(0, 0, 0)):
        if kind == "box":
            bpy.ops.mesh.primitive_cube_add(size=1, location=loc, rotation=rot)
        else:
            bpy.ops.mesh.primitive_cylinder_add(vertices=24, radius=0.5, depth=1, location=loc)
        ob = bpy.context.object
        ob.scale = size
        bpy.ops.object.transform_apply(scale=True)
        if subdivisions:
            mod = ob.modifiers.new("detail", "SUBSURF")
            mod.subdivision_type = "SIMPLE"
            mod.levels = mod.render_levels = subdivisions
        ob.data.materials.append(mats[mat])
        return ob

    block = 14.0
    for i in range(scale):
        for j in range(scale):
            ox, oy = i * block, j * block
            add("box", (block, block, 0.2), (ox, oy, -0.1), "Stone")
            add("box", (6, 0.3, 3), (ox - 2, oy + 3, 1.5), "Plaster")
            add("box", (0.3, 5, 3), (ox - 5, oy + 0.5, 1.5), "Plaster")
            add("box", (6.3, 5.3, 0.2), (ox - 2, oy + 0.5, 3.1), "Plaster")  # roof over the room
            for k in range(4):
                add("cyl", (0.6, 0.6, 3.5), (ox + 2.5 + 1.6 * k, oy - 3.5, 1.75), "Stone")
            add("box", (1, 1, 1), (ox + 2, oy + 2, 0.5), "Wood", rot=(0, 0, 0.4))
            add("box", (0.8, 0.8, 0.8), (ox + 3.2, oy + 1.2, 0.4), "Wood", rot=(0, 0, -0.2))
            add("box", (2, 1, 0.6), (ox - 3, oy - 3, 0.3), "Moss")
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy, sun.data.angle = 4.0, math.radians(3)
    sun.rotation_euler = (math.radians(50), math.radians(10), math.radians(35))
    bpy.context.scene.collection.objects.link(sun)
    # At most 11 local lights plus the sun: the 2009 talk's 12.
    blocks = [(i, j) for i in range(scale) for j in range(scale)][:6]
    for i, j in blocks:
        if True:
            ox, oy = i * block, j * block
            for kind, loc, energy in (("POINT", (ox - 3.5, oy + 1.5, 2.4), 150.0),
                                      ("AREA", (ox - 1.0, oy + 0.5, 2.9), 300.0)):
                light = bpy.data.objects.new(kind, bpy.data.lights.new(kind, kind))
                light.data.energy = energy
                light.data.color = (1.0, 0.75, 0.5) if kind == "POINT" else (0.7, 0.8, 1.0)
                if kind == "POINT":
                    light.data.shadow_soft_size = 0.15
                else:
                    light.data.size = 1.5
                light.location = loc
                bpy.context.scene.collection.objects.link(light)
    extra = [o for o in bpy.context.scene.objects if o.type == "LIGHT" and o.name != "Sun"][11:]
    for o in extra:
        bpy.data.objects.remove(o)
    return bpy.context.scene


def render(path, samples=16, size=(960, 540), exposure=-1.5):
    """Cycles with zero bounces (the baked light is the whole image) from the demo camera.
    A World that Zenith made (its sky) stays; any other is replaced by a black one. exposure
    -1.5: the sunlit floor is otherwise past white."""
    import bpy

    scene = bpy.context.scene
    cam = bpy.data.objects.get("Camera")
    if cam is None:
        cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
        scene.collection.objects.link(cam)
    cam.location = (11, -12, 9)
    cam.rotation_euler = (math.radians(62), 0, math.radians(42))
    scene.camera = cam
    scene.render.engine = "CYCLES"
    scene.cycles.samples = samples
    scene.cycles.max_bounces = 0
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.view_settings.exposure = exposure
    if scene.world is None or not scene.world.name.startswith("Zenith"):
        scene.world = bpy.data.worlds.new("World")
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)


def load_zenith():
    """Register Zenith from this source tree as the package ``zenith`` (no install needed)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("zenith", os.path.join(ROOT, "__init__.py"),
                                                  submodule_search_locations=[ROOT])
    zenith = importlib.util.module_from_spec(spec)
    sys.modules["zenith"] = zenith
    spec.loader.exec_module(zenith)
    zenith.register()
    return zenith


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--out", default=os.path.join(ROOT, "demo", "out"))
    p.add_argument("--scale", type=int, default=1)
    p.add_argument("--preset", default="preview")
    p.add_argument("--bounces", type=int, default=2)
    args = p.parse_args()
    load_zenith()
    build(args.scale)
    bake_and_render(args.out, "level", "", args.preset, args.bounces)


def bake_and_render(out, name, prefix, preset, bounces):
    """The built scene saved as ``out``/``name``.blend, baked from the command line (its lightmaps
    and report named with ``prefix``) and rendered to ``out``/``name``.png."""
    import bpy

    from zenith.addon import cli

    os.makedirs(out, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(out, f"{name}.blend"))
    code = cli.main(["bake", "--preset", preset, "--bounces", str(bounces),
                     "--output", os.path.join(out, f"{prefix}lightmaps"),
                     "--report", os.path.join(out, f"{prefix}report.json"), "--save"])
    if code:
        sys.exit(code)
    render(os.path.join(out, f"{name}.png"))
    print(f"demo: wrote {os.path.join(out, name + '.png')}")


if __name__ == "__main__":
    main()
