"""Direct + indirect lightmaps against Cycles' Diffuse bake (Direct + Indirect, Color off)."""

import math

import bpy
import numpy as np
import pytest

from scenes import add_light, closed_room, cycles_diffuse_bake, object_texels, small_room


@pytest.mark.cycles
@pytest.mark.parametrize("bounces", [1, 3])
def test_indirect_light_matches_cycles_direct_plus_indirect(zenith, empty_scene, tmp_path, bounces):
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    objects = small_room()
    add_light("AREA_SQUARE")
    empty_scene.zenith.texel_density = 8.0
    job = BakeJob(bpy.context, "preview", str(tmp_path), bounces=bounces)
    report = job.run_blocking()
    ours = exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., :3]
    height, width = ours.shape[:2]
    empty_scene.zenith.show_baked = False
    theirs = cycles_diffuse_bake(objects, "Lightmap", width, height, samples=512, direct_only=False,
                                 bounces=bounces)[..., :3]
    mask = object_texels(objects, "Lightmap", width, height)
    a, b = ours[mask], theirs[mask]
    rel = np.sqrt(np.mean((a - b) ** 2)) / b.mean()
    ratio = a.mean() / b.mean()
    print(f"bounces {bounces}: relative RMSE {rel:.4f}, mean ratio {ratio:.4f}, "
          f"phases {sorted(report['phase_seconds'])}")
    assert {"photon tracing", "kd-tree", "illumination cut"} <= set(report["phase_seconds"])
    assert abs(ratio - 1) < 0.05
    # Measured over all 3,906 texels inside triangles: 0.043 (1 bounce), 0.054 (3 bounces).
    assert rel < 0.08


# Zenith production / Cycles' Diffuse bake (512 samples, 3 bounces, glossy bounces on) over all
# texels, measured: (mean ratio, relative RMSE); without the layer model the means were 1.0154
# (open) and 1.0300 (closed).
DEFAULT_ROOMS = {"open": (1.0006, 0.0513), "closed": (1.0030, 0.0681)}


@pytest.mark.cycles
@pytest.mark.parametrize("room", sorted(DEFAULT_ROOMS))
def test_a_room_of_blender_s_default_material_matches_cycles_within_one_percent(zenith, empty_scene, tmp_path, room):
    """Blender's default Principled BSDF (Specular IOR Level 0.5, Roughness 0.5) reflects less
    light obliquely than its colour bake says (its diffuse base is weighted by 1 - E(mu_o)): in
    the tests' open room (an area light) and a closed room (a point light inside, every bounce
    on the default material) the lightmap's mean is Cycles' within 1%, and no warning about
    the material is given."""
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    material = bpy.data.materials.new("Default")
    material.use_nodes = True
    if room == "open":
        objects = small_room()
        for ob in objects:
            ob.material_slots[0].material = material
        add_light("AREA_SQUARE")
    else:
        objects = closed_room(material)
        lamp = add_light("POINT")
        lamp.location = (-0.8, 0.7, 2.2)
    empty_scene.zenith.texel_density = 8.0
    report = BakeJob(bpy.context, "production", str(tmp_path), bounces=3).run_blocking()
    assert not any("Default" in w for w in report.get("warnings", [])), report.get("warnings")
    ours = exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., :3]
    height, width = ours.shape[:2]
    empty_scene.zenith.show_baked = False
    theirs = cycles_diffuse_bake(objects, "Lightmap", width, height, samples=512, direct_only=False,
                                 bounces=3, glossy_bounces=3)[..., :3]
    mask = object_texels(objects, "Lightmap", width, height)
    a, b = ours[mask], theirs[mask]
    ratio, rel = a.mean() / b.mean(), np.sqrt(np.mean((a - b) ** 2)) / b.mean()
    print(f"{room} room of the default material: mean ratio {ratio:.4f}, relative RMSE {rel:.4f}")
    assert abs(ratio - 1) < 0.01
    assert rel < 1.5 * DEFAULT_ROOMS[room][1]


def checker_material(name, dark, light, squares):
    """A diffuse-only Principled BSDF whose Base Color is a Checker Texture on the UVMap."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    tree = mat.node_tree
    bsdf = tree.nodes["Principled BSDF"]
    bsdf.inputs["Roughness"].default_value = 1.0
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    uv = tree.nodes.new("ShaderNodeUVMap")
    uv.uv_map = "UVMap"
    checker = tree.nodes.new("ShaderNodeTexChecker")
    checker.inputs["Scale"].default_value = squares
    checker.inputs["Color1"].default_value = (*dark, 1)
    checker.inputs["Color2"].default_value = (*light, 1)
    tree.links.new(uv.outputs["UV"], checker.inputs["Vector"])
    tree.links.new(checker.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


@pytest.mark.cycles
def test_a_textured_floor_bounces_its_texture_colour_onto_a_white_wall(zenith, empty_scene, tmp_path):
    """A 4 x 4 m floor whose Base Color is a checker of dark red and light green squares
    (0.5 m), lit by a sun edge-on to a white wall at the floor's edge: the wall sees only the
    floor's bounce.  Its light has the checker's colour and level, not the socket's unused
    grey default (0.8, which read 2.3x, 2.2x and 11x Cycles' red, green and blue), per channel
    within 4.5% of Cycles' Diffuse bake (measured 1.017 / 1.030 / 1.026 at 256 samples,
    1.018 / 1.023 / 1.022 at 1024)."""
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from scenes import diffuse_material, plane

    floor = plane("Floor", (4, 4), (0, 0, 0), material=checker_material("Checker", (0.6, 0.05, 0.05),
                                                                        (0.1, 0.7, 0.1), 8.0))
    wall = plane("Wall", (4, 3), (2, 0, 1.5), rotation=(0, -math.pi / 2, 0), material=diffuse_material("White"))
    sun = add_light("SUN")
    sun.data.angle = 0.0
    sun.rotation_euler = (math.radians(35), 0, 0)  # in the y-z plane: edge-on to the wall (x = 2)
    empty_scene.zenith.texel_density = 8.0
    engine, nodes = empty_scene.render.engine, {n.name for n in floor.material_slots[0].material.node_tree.nodes}
    BakeJob(bpy.context, "preview", str(tmp_path), bounces=1).run_blocking()
    # The colour bakes leave the user's scene as it was: only Zenith's own nodes are new.
    assert empty_scene.render.engine == engine and "Zenith Surface Colour" not in bpy.data.images
    added = {n.name for n in floor.material_slots[0].material.node_tree.nodes} - nodes
    assert added and all(name.startswith("Zenith ") for name in added), added
    ours = exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., :3]
    height, width = ours.shape[:2]
    empty_scene.zenith.show_baked = False
    theirs = cycles_diffuse_bake([floor, wall], "Lightmap", width, height, samples=256, direct_only=False,
                                 bounces=1)[..., :3]
    mask = object_texels([wall], "Lightmap", width, height)
    ratio = ours[mask].mean(axis=0) / theirs[mask].mean(axis=0)
    print(f"wall's bounce light, Zenith / Cycles per channel: {np.round(ratio, 4).tolist()}")
    assert np.all(np.abs(ratio - 1) < 0.045)


@pytest.mark.cycles
def test_a_textured_emitter_lights_the_room_with_its_texture_s_power(zenith, empty_scene, tmp_path):
    """A ceiling panel whose Emission Color is a black and white checker: it emits half the
    power its socket's constant colour would, and the direct light it casts on the room is
    Cycles' within 3% in the mean."""
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from scenes import emission_material, plane

    objects = small_room()
    panel = plane("Panel", (1.2, 0.8), (0.3, -0.5, 2.6), rotation=(math.pi, 0, 0),
                  material=emission_material("Screen", (1.0, 1.0, 1.0), 20.0))
    tree = panel.material_slots[0].material.node_tree
    checker = tree.nodes.new("ShaderNodeTexChecker")
    checker.inputs["Scale"].default_value = 4.0
    checker.inputs["Color1"].default_value = (0.0, 0.0, 0.0, 1)
    checker.inputs["Color2"].default_value = (1.0, 1.0, 1.0, 1)
    tree.links.new(checker.outputs["Color"], tree.nodes["Emission"].inputs["Color"])
    empty_scene.zenith.texel_density = 8.0
    BakeJob(bpy.context, "preview", str(tmp_path), bounces=0).run_blocking()
    ours = exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., :3]
    height, width = ours.shape[:2]
    empty_scene.zenith.show_baked = False
    theirs = cycles_diffuse_bake(objects + [panel], "Lightmap", width, height, samples=256)[..., :3]
    mask = object_texels(objects, "Lightmap", width, height)
    ratio = float(ours[mask].mean() / theirs[mask].mean())
    print(f"the room's direct light from the textured panel, Zenith / Cycles: {ratio:.4f}")
    assert abs(ratio - 1) < 0.03


# Measured here (8 texels/m, 825 wall texels): relative RMSE against the closed form, and what
# is left of it after a quadratic fit over the wall (the cluster-scale pattern).  Cycles' own
# bake of the same UVs reads 0.047 / 0.017 / 0.011 at 64 / 256 / 1024 samples on the 706 texels
# whose centres lie inside a triangle.
WALL_MEASURED = {"draft": (0.022, 0.0167), "preview": (0.0156, 0.0152), "production": (0.0102, 0.0094)}


@pytest.mark.parametrize("preset", ["draft", "preview", "production"])
def test_a_wall_lit_only_by_the_floor_s_bounce_matches_the_closed_form_with_a_bounded_cluster_pattern(zenith, empty_scene, tmp_path, preset):
    """A 4 x 3 m wall standing on a 20 x 20 m floor of albedo 0.8 under a sun at the zenith:
    the wall sees no sunlight, only the floor's first bounce, whose value per texel is the
    closed form rho E_sun / pi x the floor's form factor (Lambert's edge sum, clipped at the
    wall's plane).  Scored over every texel the wall's triangles hold, the row along its foot
    included, and again after a quadratic fit over the wall takes out any slow trend: what is
    left is the blotches a gather's interpolation between noisy cluster records leaves.  At
    production they are at the noise of Cycles' 1024-sample bake."""
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from kernels.direct import projected_solid_angle
    from scenes import diffuse_material, plane
    from test_skylight import texel_points

    rho, strength = 0.8, 3.0
    floor = plane("Floor", (20, 20), (0, 0, 0), material=diffuse_material("Floor", (rho,) * 3))
    wall = plane("Wall", (4, 3), (0, 0, 1.5), rotation=(math.pi / 2, 0, 0), material=diffuse_material("Wall"))
    sun = add_light("SUN")
    sun.data.energy, sun.data.angle, sun.data.color = strength, 0.0, (1, 1, 1)
    sun.rotation_euler = (0, 0, 0)  # straight down: edge-on to the wall
    empty_scene.zenith.texel_density = 8.0
    BakeJob(bpy.context, preset, str(tmp_path), bounces=1).run_blocking()
    ours = exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., 0]
    height, width = ours.shape
    texel, points, normals = texel_points(wall, "Lightmap", width, height)
    corners = np.array([[[-10, -10, 0], [10, -10, 0], [10, 10, 0], [-10, 10, 0]]], np.float64)
    points[:, 2] = np.maximum(points[:, 2], 1e-4)  # the foot's row, whose centres lie on the floor: its limit
    truth = rho * strength / math.pi * projected_solid_angle(points, normals, corners)[:, 0] / math.pi
    ours = ours.ravel()[texel]
    error = ours / truth - 1
    rel = float(np.sqrt(np.mean((ours - truth) ** 2)) / truth.mean())
    x, z = points[:, 0], points[:, 2]
    trend = np.stack([np.ones_like(x), x, z, x * x, z * z, x * z], axis=1)
    fit, *_ = np.linalg.lstsq(trend, error, rcond=None)
    pattern = float(np.sqrt(np.mean((error - trend @ fit) ** 2)))
    print(f"{preset}: {len(texel)} wall texels, mean {ours.mean() / truth.mean():.4f} of the closed form, "
          f"relative RMSE {rel:.4f}, pattern after a smooth fit {pattern:.4f}")
    assert len(texel) > 600
    assert abs(ours.mean() / truth.mean() - 1) < 0.01
    assert rel < 1.5 * WALL_MEASURED[preset][0]
    assert pattern < 1.5 * WALL_MEASURED[preset][1]
