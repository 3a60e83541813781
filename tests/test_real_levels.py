"""Levels built the way artists build them: shared meshes, collection instances, curves and text,
modifiers that copy a mesh."""

import math
import os

import bpy
import numpy as np
import pytest

from scenes import box, diffuse_material, plane
from view import add_cameras, lightmap_views, show_only

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SUN = 3.0  # W/m^2, straight down: an unshadowed up-facing texel holds SUN / pi


def sun_down(strength=SUN):
    data = bpy.data.lights.new("Sun", "SUN")
    data.energy = strength
    data.angle = 0.0
    ob = bpy.data.objects.new("Sun", data)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def bake(tmp_path, preset="draft"):
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    job = BakeJob(bpy.context, preset, str(tmp_path), bounces=0)
    report = job.run_blocking()
    return job, report


def texel_at(job, name, point):
    """The baked value (3,) of object ``name`` at world ``point`` (on one of its triangles)."""
    m = next(m for m in job.meshes if m.name == name)
    p = np.asarray(point, np.float64)
    for t, tri in enumerate(m.triangles):
        a, b, c = m.positions[tri]
        n = np.cross(b - a, c - a)
        if abs(np.dot(p - a, n)) > 1e-6 * np.linalg.norm(n):
            continue
        area = np.dot(n, n)
        w = np.array([np.dot(np.cross(c - b, p - b), n), np.dot(np.cross(a - c, p - c), n),
                      np.dot(np.cross(b - a, p - a), n)]) / area
        if np.all(w >= 0):
            uv = w @ m.lightmap_uv[t]
            page = job.result.pages[m.page]
            h, w_ = page.shape[:2]
            return page[min(int(uv[1] * h), h - 1), min(int(uv[0] * w_), w_ - 1), :3]
    raise AssertionError(f"{point} is on no triangle of {name}")


def most_surfaces_on_a_texel(job) -> int:
    """The most baked surfaces whose triangles hold one texel centre (rasterised lightmap UVs)."""
    from bl_ext.user_default.zenith.kernels.texels import rasterize_centres

    owners = {}
    for m in (m for m in job.meshes if m.bake and m.page is not None):
        w, h = job.layout.pages[m.page]
        _, texel = rasterize_centres(m.lightmap_uv * np.array([w, h], np.float32), w, h)
        for t, count in zip(*np.unique(texel, return_counts=True)):
            owners[(m.page, int(t))] = owners.get((m.page, int(t)), 0) + int(count)
    return max(owners.values())


def camera_pixel(rgba, camera, point):
    """The mean colour (3,) of the 3 x 3 pixels of ``rgba`` (rows from the top) around ``point``."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    x, y, _ = world_to_camera_view(bpy.context.scene, camera, Vector(point))
    height, width = rgba.shape[:2]
    row, col = int((1 - y) * height), int(x * width)
    return rgba[row - 1:row + 2, col - 1:col + 2, :3].mean(axis=(0, 1))


def test_objects_that_share_a_mesh_each_show_their_own_light(zenith, empty_scene, tmp_path):
    """Two boxes of one mesh, one under a roof: each its own texels, seen so through its material."""
    mat = diffuse_material("Kit", (0.8, 0.8, 0.8))
    lit = box("Lit", (1, 1, 1), (0, 0, 0), material=mat)  # its mesh centred on its origin
    lit.location = (-2, 0, 0.5)
    shaded = bpy.data.objects.new("Shaded", lit.data)  # a linked duplicate (Alt+D)
    bpy.context.scene.collection.objects.link(shaded)
    shaded.location = (2, 0, 0.5)
    shaded.scale = (1.5, 1.5, 1.5)  # larger: its region is the shared unwrap scaled up
    roof = plane("Roof", (3, 3), (2, 0, 3), material=mat)
    roof.visible_camera = False  # the camera looks through it at the shaded box
    sun_down()
    job, report = bake(tmp_path)
    assert {"Lit", "Shaded", "Roof"} <= set(report["baked_objects"])
    assert not any("shares its mesh" in w for w in report["warnings"])
    on_lit = texel_at(job, "Lit", (-2, 0, 1.0))
    on_shaded = texel_at(job, "Shaded", (2, 0, 0.5 + 0.75))
    assert np.allclose(on_lit, SUN / math.pi, rtol=0.02), on_lit
    assert np.all(on_shaded < 0.02 * SUN / math.pi), on_shaded
    # Through the materials (one mesh, one material, one UV map): Cycles reads each object's
    # lightmap scale and offset, so the lit top is bright and the shaded one dark.
    camera = add_cameras([((0, -0.01, 9), (0, 0, 0))], lens=30)[0]
    show_only([lit, shaded])
    rgba, _ = lightmap_views([camera], str(tmp_path), resolution=(160, 120), normals=False)[0]
    assert np.allclose(camera_pixel(rgba, camera, (-2, 0, 1.0)), 0.8 * SUN / math.pi, rtol=0.05)
    assert np.all(camera_pixel(rgba, camera, (2, 0, 1.25)) < 0.05 * SUN / math.pi)
    bpy.ops.zenith.clear()
    assert "zenith_lightmap_scale" not in shaded and "zenith_lightmap_offset" not in shaded


def test_instances_curves_and_text_get_their_own_light_and_metaballs_cast_shadows(zenith, empty_scene, tmp_path):
    mat = diffuse_material("Ground")
    ground = plane("Ground", (12, 12), (0, 0, 0), material=mat)
    kit = bpy.data.collections.new("Kit")  # not in the scene: only its instance is
    piece = plane("Plate", (1.2, 1.2), (0, 0, 0), material=mat)
    bpy.context.scene.collection.objects.unlink(piece)
    kit.objects.link(piece)
    empty = bpy.data.objects.new("Kit Instance", None)
    empty.instance_type, empty.instance_collection = "COLLECTION", kit
    empty.location = (-3, 0, 2)
    bpy.context.scene.collection.objects.link(empty)
    bpy.ops.curve.primitive_bezier_circle_add(radius=0.6, location=(3, 0, 2))
    disc = bpy.context.object
    disc.data.dimensions, disc.data.fill_mode = "2D", "BOTH"
    curve_data = disc.data
    bpy.ops.object.text_add(location=(0, 3, 2))
    bpy.context.object.data.body = "ZENITH"
    bpy.ops.object.metaball_add(location=(0, -3, 2))
    sun_down()
    job, report = bake(tmp_path)
    assert np.allclose(texel_at(job, "Ground", (3, -3, 0)), SUN / math.pi, rtol=0.02)
    for under in ((-3, 0, 0), (3, 0, 0), (0, -3, 0)):  # the instance, the curve, the metaball
        assert np.all(texel_at(job, "Ground", under) < 0.02 * SUN / math.pi), under
    assert {"Kit Instance/Plate", disc.name, "Text"} <= set(report["baked_objects"])
    assert np.allclose(texel_at(job, "Kit Instance/Plate", (-3, 0, 2)), SUN / math.pi, rtol=0.02)
    top = max(float(texel_at(job, disc.name, (3, 0.1, 2)).mean()), float(texel_at(job, disc.name, (3.1, 0, 2)).mean()))
    assert abs(top - SUN / math.pi) < 0.02 * SUN / math.pi or top < 0.02 * SUN / math.pi  # lit side or underside
    assert set(report["shadows_only_objects"]) == {"Mball"}, report["shadows_only_objects"]
    assert any("metaball" in w and "Convert > Mesh" in w for w in report["warnings"])
    assert disc.data == curve_data and "Lightmap" in disc.evaluated_get(bpy.context.evaluated_depsgraph_get()) \
        .to_mesh().uv_layers
    bpy.ops.zenith.clear()
    assert not disc.modifiers and not [o for o in bpy.data.objects if o.name.startswith("Zenith UV ")]


def test_surfaces_without_a_lightmap_show_their_own_shader_where_they_share_a_material(zenith, empty_scene,
                                                                                      tmp_path):
    """A shadow-only plate and a nested instance of one share the ground's material; with no lightmap of
    their own they show that material's own shading, not some texel of the ground's: both face a
    sun 60 degrees from the zenith (albedo x SUN / pi) while no ground texel exceeds half that."""
    mat = diffuse_material("Shared")
    ground = plane("Ground", (16, 16), (0, 0, 0), material=mat)
    tilt = math.radians(60)
    normal = np.array([0.0, -math.sin(tilt), math.cos(tilt)])
    shadow_only = plane("Shadow Only", (1.5, 1.5), (-2, -4, 3), rotation=(tilt, 0, 0), material=mat)
    shadow_only.zenith.shadows_only = True
    kit = bpy.data.collections.new("Kit")
    piece = plane("Piece", (1.5, 1.5), (0, 0, 0), rotation=(tilt, 0, 0), material=mat)
    bpy.context.scene.collection.objects.unlink(piece)
    kit.objects.link(piece)
    outer = bpy.data.collections.new("Outer")  # an instance inside an instance: no lightmap
    inner = bpy.data.objects.new("Inner", None)
    inner.instance_type, inner.instance_collection = "COLLECTION", kit
    outer.objects.link(inner)
    empty = bpy.data.objects.new("Outer Instance", None)
    empty.instance_type, empty.instance_collection, empty.location = "COLLECTION", outer, (2, -4, 3)
    bpy.context.scene.collection.objects.link(empty)
    sun_down().rotation_euler = (tilt, 0, 0)
    job, report = bake(tmp_path)
    assert report["shadows_only_objects"]["Outer Instance/Piece"].startswith("an instance inside an instance")
    assert np.allclose(texel_at(job, "Ground", (6, 6, 0)), 0.5 * SUN / math.pi, rtol=0.02)
    camera = add_cameras([(tuple(np.array([0, -4, 3]) + 9 * normal), (0, -4, 3))], lens=35)[0]
    show_only([ground])
    rgba, _ = lightmap_views([camera], str(tmp_path), resolution=(160, 120), normals=False)[0]
    for centre in ((-2, -4, 3), (2, -4, 3)):
        assert np.allclose(camera_pixel(rgba, camera, centre), 0.8 * SUN / math.pi, rtol=0.05), centre


def kit_collection(mat):
    """A kit of two pieces, a 2 m floor tile and a 2 m wall at its back, outside the scene."""
    kit = bpy.data.collections.new("Kit")
    for piece in (plane("Tile", (2, 2), (0, 0, 0), material=mat),
                  plane("Wall", (2, 2), (0, 1, 1), rotation=(math.pi / 2, 0, 0), material=mat)):
        bpy.context.scene.collection.objects.unlink(piece)
        kit.objects.link(piece)
    return kit


def place(kit, name, location, scale=1.0):
    empty = bpy.data.objects.new(name, None)
    empty.instance_type, empty.instance_collection = "COLLECTION", kit
    empty.location, empty.scale = location, (scale, scale, scale)
    bpy.context.scene.collection.objects.link(empty)
    return empty


def test_every_collection_instance_gets_its_own_light(zenith, empty_scene, tmp_path):
    """Three instances of one kit (one larger, one under a roof): each piece of each instance has
    texels of its own, lit as its own surroundings light it, and shows so through the kit's one
    material (the instancer's scale and offset, an Attribute node of type Instancer)."""
    mat = diffuse_material("Kit")
    kit = kit_collection(mat)
    place(kit, "Lit", (-5, 0, 0))
    place(kit, "Big", (0, 0, 0), scale=1.5)
    place(kit, "Roofed", (5, 0, 0))
    roof = plane("Roof", (4, 4), (5, 0, 3), material=mat)
    roof.visible_camera = False
    sun_down()
    job, report = bake(tmp_path)
    pieces = {f"{e}/{p}" for e in ("Lit", "Big", "Roofed") for p in ("Tile", "Wall")}
    assert pieces <= set(report["baked_objects"]), report["baked_objects"]
    assert np.allclose(texel_at(job, "Lit/Tile", (-5, 0, 0)), SUN / math.pi, rtol=0.02)
    assert np.allclose(texel_at(job, "Big/Tile", (0, 0, 0)), SUN / math.pi, rtol=0.02)
    assert np.all(texel_at(job, "Roofed/Tile", (5, 0, 0)) < 0.02 * SUN / math.pi)
    # No two pieces' texels overlap: rasterise every baked surface's UVs on its page.
    assert most_surfaces_on_a_texel(job) == 1
    camera = add_cameras([((0, -0.01, 12), (0, 0, 0))], lens=24)[0]
    rgba, _ = lightmap_views([camera], str(tmp_path), resolution=(200, 150), normals=False)[0]
    assert np.allclose(camera_pixel(rgba, camera, (-5, -0.3, 0)), 0.8 * SUN / math.pi, rtol=0.05)
    assert np.allclose(camera_pixel(rgba, camera, (0, -0.3, 0)), 0.8 * SUN / math.pi, rtol=0.05)
    assert np.all(camera_pixel(rgba, camera, (5, -0.3, 0)) < 0.05 * SUN / math.pi)
    bpy.ops.zenith.clear()
    assert all("zenith_instance_scale" not in bpy.data.objects[e] for e in ("Lit", "Big", "Roofed"))
    assert all("Lightmap" not in bpy.data.objects[p].data.uv_layers for p in ("Tile", "Wall"))


def test_pieces_of_one_collection_that_share_a_mesh_each_get_their_own_light(zenith, empty_scene, tmp_path):
    """A kit of a tile and two posts of one mesh (the second larger), instanced twice, the second
    under a roof: six pieces on texels of their own, each lit as it stands."""
    mat = diffuse_material("Kit")
    kit = bpy.data.collections.new("Posts")
    tile = plane("Tile", (2, 2), (0, 0, 0), material=mat)
    post = box("Post", (0.3, 0.3, 1), (0, 0, 0), material=mat)
    twin = bpy.data.objects.new("Post Twin", post.data)
    bpy.context.scene.collection.objects.link(twin)
    post.location, twin.location, twin.scale = (-0.6, 0, 0.5), (0.6, 0, 0.75), (1.5, 1.5, 1.5)
    for ob in (tile, post, twin):
        bpy.context.scene.collection.objects.unlink(ob)
        kit.objects.link(ob)
    place(kit, "Open", (-3, 0, 0))
    place(kit, "Covered", (3, 0, 0))
    plane("Roof", (3, 3), (3, 0, 3), material=mat).visible_camera = False
    sun_down()
    job, report = bake(tmp_path)
    pieces = {f"{e}/{p}" for e in ("Open", "Covered") for p in ("Tile", "Post", "Post Twin")}
    assert pieces <= set(report["baked_objects"]), report["shadows_only_objects"]
    for name, top in (("Post", (-0.6, 0, 1.0)), ("Post Twin", (0.6, 0, 1.5))):
        assert np.allclose(texel_at(job, f"Open/{name}", (top[0] - 3, 0, top[2])), SUN / math.pi, rtol=0.02)
        assert np.all(texel_at(job, f"Covered/{name}", (top[0] + 3, 0, top[2])) < 0.02 * SUN / math.pi)
    assert most_surfaces_on_a_texel(job) == 1
    camera = add_cameras([((0, -0.01, 10), (0, 0, 0))], lens=30)[0]
    rgba, _ = lightmap_views([camera], str(tmp_path), resolution=(200, 150), normals=False)[0]
    assert np.allclose(camera_pixel(rgba, camera, (-2.4, 0, 1.5)), 0.8 * SUN / math.pi, rtol=0.05)
    assert np.all(camera_pixel(rgba, camera, (3.6, 0, 1.5)) < 0.05 * SUN / math.pi)


def test_an_instance_inside_an_instance_gets_a_lightmap_once_the_outer_one_is_made_real(zenith, empty_scene,
                                                                                      tmp_path):
    """Cycles reads only the top instancer's and the object's attributes, so an instance inside an
    instance casts shadows only, and its reason names the explicit way out: Make Instances Real on
    the outer instance turns its pieces into real objects (of one mesh), which are baked."""
    mat = diffuse_material("Kit")
    kit = kit_collection(mat)
    outer = bpy.data.collections.new("Block")
    for k in range(2):
        inner = bpy.data.objects.new(f"Inner {k}", None)
        inner.instance_type, inner.instance_collection, inner.location = "COLLECTION", kit, (3 * k, 0, 0)
        outer.objects.link(inner)
    block = place(outer, "Block Instance", (0, 0, 0))
    plane("Ground", (10, 10), (1.5, 0, -0.5), material=mat)
    sun_down()
    _, report = bake(tmp_path)
    reason = report["shadows_only_objects"]["Block Instance/Tile"]
    assert "Make Instances Real on Block Instance" in reason, reason
    bpy.ops.object.select_all(action="DESELECT")
    block.select_set(True)
    bpy.context.view_layer.objects.active = block
    bpy.ops.object.duplicates_make_real(use_base_parent=True, use_hierarchy=True)
    job, report = bake(tmp_path)
    baked = [n for n in report["baked_objects"] if n.startswith("Tile")]  # real objects of one mesh now
    assert len(baked) == 2, report["baked_objects"]
    for name in baked:
        where = bpy.data.objects[name].matrix_world.translation
        assert np.allclose(texel_at(job, name, tuple(where)), SUN / math.pi, rtol=0.02), name
    assert most_surfaces_on_a_texel(job) == 1


def test_a_textured_kit_bounces_its_texture_s_colour_in_every_instance(zenith, empty_scene, tmp_path):
    """Cycles' colour bakes reach the pieces of collection instances (linked into the scene while
    they bake): a red and blue checker on the kit's Base Color bounces as its mean, (0.5, 0, 0.5),
    in every instance, not as the socket's unused grey."""
    mat = diffuse_material("Checker")
    tree = mat.node_tree
    checker = tree.nodes.new("ShaderNodeTexChecker")
    checker.inputs["Color1"].default_value, checker.inputs["Color2"].default_value = (1, 0, 0, 1), (0, 0, 1, 1)
    checker.inputs["Scale"].default_value = 8.0
    tree.links.new(checker.outputs["Color"], tree.nodes["Principled BSDF"].inputs["Base Color"])
    kit = kit_collection(mat)
    for k in range(3):
        place(kit, f"Room {k}", (5 * k, 0, 0), scale=1.0 + 0.25 * k)
    sun_down()
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    job = BakeJob(bpy.context, "draft", str(tmp_path), bounces=1)
    job.run_blocking()
    for m in (m for m in job.meshes if m.bake):
        mean = np.average(m.albedo, axis=0, weights=m.triangle_areas())
        assert np.allclose(mean, (0.5, 0.0, 0.5), atol=0.06), (m.name, mean)
    assert "Tile" not in bpy.context.scene.objects and "Wall" not in bpy.context.scene.objects


def scatter(name, points, instanced):
    """A points-only mesh object whose Geometry Nodes modifier places ``instanced`` (an object, as
    an instance) on each point: a geometry-nodes scatter."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(points, [], [])
    ob = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(ob)
    tree = bpy.data.node_groups.new(name, "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    given, out = tree.nodes.new("NodeGroupInput"), tree.nodes.new("NodeGroupOutput")
    info, on_points = tree.nodes.new("GeometryNodeObjectInfo"), tree.nodes.new("GeometryNodeInstanceOnPoints")
    info.inputs["Object"].default_value, info.inputs["As Instance"].default_value = instanced, True
    tree.links.new(given.outputs[0], on_points.inputs["Points"])
    tree.links.new(info.outputs["Geometry"], on_points.inputs["Instance"])
    tree.links.new(on_points.outputs[0], out.inputs[0])
    ob.modifiers.new("Scatter", "NODES").node_group = tree
    return ob


def test_every_geometry_nodes_instance_gets_its_own_light(zenith, empty_scene, tmp_path):
    """Three instances of one plate scattered by geometry nodes, the third under a roof: each has
    texels of its own, through per-instance attributes a Zenith Geometry Nodes modifier stores
    (read by the materials' Attribute nodes of type Instancer), and Clear takes it away."""
    mat = diffuse_material("Plate")
    plate = plane("Plate", (1.2, 1.2), (0, 0, 0), material=mat)
    bpy.context.scene.collection.objects.unlink(plate)  # only its instances are in the scene
    plane("Ground", (14, 6), (0, 0, -2), material=diffuse_material("Ground"))
    scattered = scatter("Scatter", [(-4, 0, 0), (0, 0, 0), (4, 0, 0)], plate)
    plane("Roof", (2, 2), (4, 0, 2), material=mat).visible_camera = False
    sun_down()
    job, report = bake(tmp_path)
    names = [f"Scatter/Plate {k}" for k in range(3)]
    assert set(names) <= set(report["baked_objects"]), report
    assert np.allclose(texel_at(job, names[0], (-4, 0, 0)), SUN / math.pi, rtol=0.02)
    assert np.allclose(texel_at(job, names[1], (0, 0, 0)), SUN / math.pi, rtol=0.02)
    assert np.all(texel_at(job, names[2], (4, 0, 0)) < 0.02 * SUN / math.pi)
    assert np.all(texel_at(job, "Ground", (-4, 0, -2)) < 0.02 * SUN / math.pi)  # the plates cast shadows
    assert most_surfaces_on_a_texel(job) == 1
    camera = add_cameras([((0, -0.01, 12), (0, 0, 0))], lens=30)[0]
    rgba, _ = lightmap_views([camera], str(tmp_path), resolution=(200, 150), normals=False)[0]
    assert np.allclose(camera_pixel(rgba, camera, (-4, 0, 0)), 0.8 * SUN / math.pi, rtol=0.05)
    assert np.allclose(camera_pixel(rgba, camera, (0, 0, 0)), 0.8 * SUN / math.pi, rtol=0.05)
    assert np.all(camera_pixel(rgba, camera, (4, 0, 0)) < 0.05 * SUN / math.pi)
    bpy.ops.zenith.clear()
    assert [m.name for m in scattered.modifiers] == ["Scatter"]
    assert not [o for o in bpy.data.objects if o.name.startswith("Zenith UV ")]


def test_a_lamp_in_a_collection_instance_lights_the_level(zenith, empty_scene, tmp_path):
    ground = plane("Ground", (8, 8), (0, 0, 0), material=diffuse_material("Ground"))
    lamp_kit = bpy.data.collections.new("Lamp")
    data = bpy.data.lights.new("Bulb", "POINT")
    data.energy, data.shadow_soft_size = 100.0, 0.0
    lamp_kit.objects.link(bpy.data.objects.new("Bulb", data))
    empty = bpy.data.objects.new("Lamp Instance", None)
    empty.instance_type, empty.instance_collection = "COLLECTION", lamp_kit
    empty.location = (1, 0, 2)
    bpy.context.scene.collection.objects.link(empty)
    job, _ = bake(tmp_path)
    # A point light of power P at height h: E = P / (4 pi h^2) right below; a texel E / pi.
    expected = 100.0 / (4 * math.pi * 4) / math.pi
    assert np.allclose(texel_at(job, "Ground", (1, 0, 0)), expected, rtol=0.03)
    assert ground.name in job.report()["baked_objects"]


def test_an_array_s_copies_each_get_their_own_light_and_the_mesh_is_untouched(zenith, empty_scene, tmp_path):
    """A fence of three posts by an Array modifier, the third under a roof: the Array is unwrapped
    on its result (the UVs held outside the mesh, copied on by a Geometry Nodes modifier at the
    end of the stack), so each post has its own light; a re-bake and Clear leave the mesh as it was."""
    ob = box("Fence", (1, 0.2, 1), (0, 0, 0.5), material=diffuse_material("Fence"))
    ob.modifiers.new("Array", "ARRAY").count = 3
    plane("Roof", (1, 1), (2, 0, 2.5), material=diffuse_material("Roof"))
    uv_maps = list(ob.data.uv_layers.keys())
    sun_down()
    for _ in range(2):
        job, report = bake(tmp_path)
        assert not any(w.startswith("Fence:") for w in report["warnings"]), report["warnings"]
        tops = [texel_at(job, "Fence", (k * 1.0, 0, 1.0)) for k in range(3)]
        assert np.allclose(tops[:2], SUN / math.pi, rtol=0.02) and np.all(tops[2] < 0.02 * SUN / math.pi), tops
        assert list(ob.data.uv_layers.keys()) == uv_maps and [m.type for m in ob.modifiers] == ["ARRAY", "NODES"]
    assert len([o for o in bpy.data.objects if o.name.startswith("Zenith UV ")]) == 1
    for _ in range(2):  # Unwrap alone replaces the helper too
        assert bpy.ops.zenith.unwrap() == {"FINISHED"}
    assert len([o for o in bpy.data.objects if o.name.startswith("Zenith UV ")]) == 1
    bpy.ops.zenith.clear()
    assert [m.type for m in ob.modifiers] == ["ARRAY"]
    assert not [o for o in bpy.data.objects if o.name.startswith("Zenith UV ")]


def test_geometry_nodes_that_copy_a_mesh_are_named_where_the_copies_share_texels(zenith, empty_scene, tmp_path):
    ob = box("Twins", (1, 1, 1), (0, 0, 0.5), material=diffuse_material("Twins"))
    tree = bpy.data.node_groups.new("Twin", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    given, out = tree.nodes.new("NodeGroupInput"), tree.nodes.new("NodeGroupOutput")
    moved, join = tree.nodes.new("GeometryNodeTransform"), tree.nodes.new("GeometryNodeJoinGeometry")
    moved.inputs["Translation"].default_value = (3, 0, 0)
    tree.links.new(given.outputs[0], moved.inputs[0])
    tree.links.new(given.outputs[0], join.inputs[0])
    tree.links.new(moved.outputs[0], join.inputs[0])
    tree.links.new(join.outputs[0], out.inputs[0])
    ob.modifiers.new("Twin", "NODES").node_group = tree
    sun_down()
    _, report = bake(tmp_path)
    assert any(w.startswith("Twins:") and "Twin" in w and "share" in w for w in report["warnings"]), report["warnings"]


MODULAR_VIEWS = [((9, -10, 7), (0, 0, 0.8)), ((-6.5, -7, 2.2), (-2, 2, 1.2)), ((4, 4.5, 2.5), (-1, -1, 0.5))]
MODULAR_MEASURED = 0.034  # production, 2 bounces: Zenith's lightmap render vs the path trace


@pytest.mark.cycles
def test_the_modular_level_bakes_every_surface_on_texels_of_its_own_and_matches_the_path_trace(
        zenith, empty_scene, tmp_path):
    """demo/modular.py: kit pieces as collection instances, linked-duplicate crates, an Array
    colonnade, a Mirror gate, a curve pipe and a text sign: every surface has texels of its own;
    seen from three cameras, the lightmap render is as close to a path trace of the scene as the
    plain-mesh room's (test_view: 0.025 at 3 bounces)."""
    import sys

    sys.path.insert(0, os.path.join(ROOT, "demo"))
    import modular
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    import view

    scene = modular.build()
    job = BakeJob(bpy.context, "production", str(tmp_path), bounces=2)
    report = job.run_blocking()
    baked = set(report["baked_objects"])
    assert len([n for n in baked if "/" in n]) == 12 + 4 + 3 + 3  # tiles, walls, pillars
    assert {"Colonnade", "Gate", "Crate", "Crate 1", "Crate 2", "Pipe", "Sign"} <= baked
    assert not report["shadows_only_objects"], report["shadows_only_objects"]
    assert not any("texels are shared" in w for w in report["warnings"]), report["warnings"]
    assert most_surfaces_on_a_texel(job) == 1
    cameras = view.add_cameras(MODULAR_VIEWS)
    view.show_only(list(scene.objects))
    ours = view.lightmap_views(cameras, str(tmp_path), "zenith", resolution=(128, 96))
    truth = view.truth_views(cameras, str(tmp_path), 512, 2, resolution=(128, 96))
    masks = view.covered([ours, truth])
    error, per_view = view.relative_rmse(ours, truth, masks)
    edge, rest = view.edge_and_rest_error(ours, truth, masks)
    print(f"modular level: Zenith vs truth {error:.4f} (views {', '.join(f'{e:.4f}' for e in per_view)}; "
          f"near edges {edge:.4f}, elsewhere {rest:.4f}); {report['texels']} texels, "
          f"{report['seconds_total']:.1f} s")
    assert error < 1.5 * MODULAR_MEASURED


def _library(path, with_uvs):
    """A .blend holding one mesh, a 1 m plane, with or without its own valid Lightmap UV map."""
    mesh = bpy.data.meshes.new("Asset")
    mesh.from_pydata([(-0.5, -0.5, 0), (0.5, -0.5, 0), (0.5, 0.5, 0), (-0.5, 0.5, 0)], [], [(0, 1, 2, 3)])
    if with_uvs:
        layer = mesh.uv_layers.new(name="Lightmap")
        layer.uv.foreach_set("vector", [0.05, 0.05, 0.95, 0.05, 0.95, 0.95, 0.05, 0.95])
    bpy.data.libraries.write(str(path), {mesh}, fake_user=True)
    bpy.data.meshes.remove(mesh)


@pytest.mark.parametrize("with_uvs", [True, False])
def test_a_mesh_linked_from_a_library_bakes_on_its_own_uvs_or_casts_shadows(zenith, empty_scene, tmp_path, with_uvs):
    """Zenith cannot write UVs into linked data: an asset with a valid Lightmap UV map is baked on
    it (the object's scale and offset move it into the atlas); one without casts shadows, named."""
    _library(tmp_path / "assets.blend", with_uvs)
    with bpy.data.libraries.load(str(tmp_path / "assets.blend"), link=True) as (source, target):
        target.meshes = ["Asset"]
    linked = target.meshes[0]
    tiles = []
    for k in range(2):
        ob = bpy.data.objects.new(f"Asset {k}", linked)
        ob.location = (3 * k, 0, 1)
        bpy.context.scene.collection.objects.link(ob)
        tiles.append(ob)
    plane("Ground", (8, 8), (1.5, 0, 0), material=diffuse_material("Ground"))
    sun_down()
    job, report = bake(tmp_path / "out")
    if not with_uvs:
        assert {"Asset 0", "Asset 1"} <= set(report["shadows_only_objects"])
        assert any("Asset 0" in w and "linked from" in w for w in report["warnings"])
        assert np.all(texel_at(job, "Ground", (0, 0, 0)) < 0.02 * SUN / math.pi)
        return
    assert {"Asset 0", "Asset 1"} <= set(report["baked_objects"])
    for k in range(2):
        assert np.allclose(texel_at(job, f"Asset {k}", (3 * k, 0, 1)), SUN / math.pi, rtol=0.02)
    a, b = (next(m for m in job.meshes if m.name == f"Asset {k}") for k in range(2))
    if a.page == b.page:
        assert a.lightmap_uv.max(axis=(0, 1))[0] <= b.lightmap_uv.min(axis=(0, 1))[0] + 1e-6 or \
            b.lightmap_uv.max(axis=(0, 1))[0] <= a.lightmap_uv.min(axis=(0, 1))[0] + 1e-6 or \
            a.lightmap_uv.max(axis=(0, 1))[1] <= b.lightmap_uv.min(axis=(0, 1))[1] + 1e-6 or \
            b.lightmap_uv.max(axis=(0, 1))[1] <= a.lightmap_uv.min(axis=(0, 1))[1] + 1e-6
