"""What a viewer sees, in pixels: Zenith's lightmap rendered from fixed cameras against the same
render of Cycles' own lightmap on the same UVs and against a Cycles path trace (tests/view.py).

Every covered pixel counts, the edges, contacts and chart borders included.
"""

import math

import bpy
import numpy as np
import pytest

import view
from scenes import add_light, box, closed_room, diffuse_material, plane, small_room

ROOM_VIEWS = [((4, -5, 3.5), (0, 0, 0.7)), ((-1, -5, 1.6), (0, 1, 0.6)), ((2.8, 1.6, 4), (-1, -0.5, 0))]
RESOLUTION = (96, 72)

# Measured here (bpy 5.0.1, Cycles CPU, 3 views at 96 x 72, the truth at 512 samples, Cycles'
# lightmap at 1024): (Zenith vs truth, Zenith's pixels near edges vs truth, Zenith vs Cycles'
# lightmap, Cycles' lightmap vs truth).  Bounds are about 1.5x Zenith's figures.
MEASURED = {
    "courtyard": (0.030, 0.040, 0.032, 0.042),
    "room": (0.025, 0.029, 0.025, 0.032),
}


def _views(tmp_path, objects, bounces, preset="production"):
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    report = BakeJob(bpy.context, preset, str(tmp_path), bounces=bounces).run_blocking()
    assert len(report["pages"]) == 1
    width, height = report["pages"][0]
    cameras = view.add_cameras(ROOM_VIEWS)
    view.show_only(objects)
    ours = view.lightmap_views(cameras, str(tmp_path), "zenith", resolution=RESOLUTION)
    reference = view.cycles_lightmap_pages(objects, "Lightmap", width, height, 1024, bounces, bounces == 0)
    page = str(tmp_path / "Scene_lightmap.1001.exr")
    zenith_page = view.swap_lightmap_page(page, reference)
    theirs = view.lightmap_views(cameras, str(tmp_path), "cycles", resolution=RESOLUTION)
    view.swap_lightmap_page(page, zenith_page[..., :3])
    truth = view.truth_views(cameras, str(tmp_path), 512, bounces, resolution=RESOLUTION)
    return ours, theirs, truth


@pytest.mark.cycles
@pytest.mark.parametrize("scene_name", ["courtyard", "room"])
def test_rendered_lightmap_matches_the_path_traced_truth_at_least_as_well_as_cycles_own(
        zenith, empty_scene, tmp_path, scene_name):
    """The small room's floor, walls and two boxes: lit by a point, spot, sun and square area
    light, direct light only ("courtyard"), or by an area and a point light with 3 bounces
    ("room").  Zenith's production bake, seen from three cameras, is at least as close to a
    path trace of the scene as Cycles' own 1024-sample Diffuse bake on the same UVs, over all
    covered pixels and over those within 2 pixels of a geometric edge (box rims, walls' feet),
    where welded seams had drawn lines (courtyard 0.088 -> 0.022, room 0.067 -> 0.020 against
    the truth, 4 views at 128 x 96)."""
    objects = small_room()
    kinds = ("POINT", "SPOT", "SUN", "AREA_SQUARE") if scene_name == "courtyard" else ("AREA_SQUARE", "POINT")
    for kind in kinds:
        add_light(kind)
    bounces = 0 if scene_name == "courtyard" else 3
    empty_scene.zenith.texel_density = 8.0
    ours, theirs, truth = _views(tmp_path, objects, bounces)
    masks = view.covered([ours, theirs, truth])
    vs_truth, per_view = view.relative_rmse(ours, truth, masks)
    vs_cycles, _ = view.relative_rmse(ours, theirs, masks)
    cycles_vs_truth, _ = view.relative_rmse(theirs, truth, masks)
    edge, rest = view.edge_and_rest_error(ours, truth, masks)
    cycles_edge, _ = view.edge_and_rest_error(theirs, truth, masks)
    print(f"{scene_name}: Zenith vs truth {vs_truth:.4f} (views {', '.join(f'{e:.4f}' for e in per_view)}; "
          f"near edges {edge:.4f}, elsewhere {rest:.4f}), vs Cycles' lightmap {vs_cycles:.4f}, "
          f"Cycles' lightmap vs truth {cycles_vs_truth:.4f} (near edges {cycles_edge:.4f})")
    measured = MEASURED[scene_name]
    assert vs_truth <= cycles_vs_truth
    assert edge <= cycles_edge
    assert vs_truth < 1.5 * measured[0]
    assert edge < 1.5 * measured[1]
    assert vs_cycles < 1.5 * measured[2]


def sealed_room(thickness):
    """A 4 x 4 x 3 m room of six slabs ``thickness`` thick on open ground, the sun outside."""
    mat = diffuse_material("Plaster", (0.7, 0.7, 0.7))
    t = thickness
    room = [box("Floor", (4 + 2 * t, 4 + 2 * t, t), (0, 0, -t / 2), mat),
            box("Ceiling", (4 + 2 * t, 4 + 2 * t, t), (0, 0, 3 + t / 2), mat),
            box("West", (t, 4 + 2 * t, 3), (-2 - t / 2, 0, 1.5), mat),
            box("East", (t, 4 + 2 * t, 3), (2 + t / 2, 0, 1.5), mat),
            box("North", (4, t, 3), (0, 2 + t / 2, 1.5), mat),
            box("South", (4, t, 3), (0, -2 - t / 2, 1.5), mat)]
    plane("Ground", (16, 16), (0, 0, -t), material=mat)
    sun = add_light("SUN")
    sun.data.energy, sun.data.angle = 5.0, math.radians(1)
    sun.rotation_euler = (math.radians(50), 0, math.radians(15))
    outside = 5.0 * math.cos(math.radians(50)) / math.pi * 0.7  # the sunlit ground's radiance
    return room, outside


SEALED_VIEWS = [((1.5, -1.5, 1.2), (-2, 2, 0.3)), ((-1.5, 1.5, 2.0), (2, -2, 3)), ((0, 0, 1.5), (2, 0.5, 1.5)),
                ((0, 0, 2.5), (-0.5, -0.5, 0))]


INSIDE_VIEWS = [((1.7, -1.7, 2.6), (-0.6, 0.6, 0.6)), ((-1.7, -1.8, 1.4), (0.6, 1.2, 1.0)),
                ((1.6, 1.7, 1.2), (-1.0, -1.0, 0.6))]
# Zenith vs Cycles' lightmap, all covered pixels of the three views and those more than 2 px from
# an edge.  Near edges the two differ by lines at the block's foot, where Cycles bakes the texels
# under the block black and filtering bleeds them out, and at the room's inside corners, a pixel
# darker in Zenith's.
DEFAULT_ROOM_MEASURED = (0.0217, 0.0112)


@pytest.mark.cycles
def test_a_closed_room_of_the_default_material_looks_as_cycles_lightmap_does(zenith, empty_scene, tmp_path):
    """The closed 4 x 4 x 3 m room of Blender's default Principled BSDF, a point light inside,
    3 bounces: seen from three cameras inside, Zenith's production lightmap renders within 0.02
    of Cycles' 1024-sample lightmap on the same UVs (both through the same materials) away from
    edges, and within 1.5x the measured figure over all covered pixels."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    material = bpy.data.materials.new("Default")
    material.use_nodes = True
    objects = closed_room(material)
    add_light("POINT").location = (-0.8, 0.7, 2.2)
    empty_scene.zenith.texel_density = 8.0
    report = BakeJob(bpy.context, "production", str(tmp_path), bounces=3).run_blocking()
    width, height = report["pages"][0]
    cameras = view.add_cameras(INSIDE_VIEWS)
    view.show_only(objects)
    ours = view.lightmap_views(cameras, str(tmp_path), "zenith", resolution=RESOLUTION)
    reference = view.cycles_lightmap_pages(objects, "Lightmap", width, height, 1024, 3, False, glossy_bounces=3)
    view.swap_lightmap_page(str(tmp_path / "Scene_lightmap.1001.exr"), reference)
    theirs = view.lightmap_views(cameras, str(tmp_path), "cycles", resolution=RESOLUTION)
    masks = view.covered([ours, theirs])
    error, per_view = view.relative_rmse(ours, theirs, masks)
    edge, rest = view.edge_and_rest_error(ours, theirs, masks)
    print(f"default-material closed room: Zenith vs Cycles' lightmap {error:.4f} "
          f"(views {', '.join(f'{e:.4f}' for e in per_view)}; near edges {edge:.4f}, elsewhere {rest:.4f})")
    assert error < 1.5 * DEFAULT_ROOM_MEASURED[0] and rest < 0.02
    assert rest < 1.5 * DEFAULT_ROOM_MEASURED[1]


@pytest.mark.cycles
@pytest.mark.parametrize("thickness", [0.01, 0.001])
@pytest.mark.parametrize("preset", ["draft", "preview", "production"])
def test_no_light_crosses_the_walls_of_a_sealed_room(zenith, empty_scene, tmp_path, preset, thickness):
    """Sun outside a room sealed by slabs 1 cm or 1 mm thick, 2 bounces: seen from inside, no
    pixel of the walls, floor or ceiling reads above 1% of the sunlit ground outside.  Two
    things carried the outside in: seams welded across the slabs' hard edges, and texels on
    a chart's border whose sample point sits on the face's rim, which runs on past the
    meeting wall to the outside (xatlas puts chart borders through texel centres)."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    room, outside = sealed_room(thickness)
    empty_scene.zenith.texel_density = 8.0
    BakeJob(bpy.context, preset, str(tmp_path), bounces=2).run_blocking()
    cameras = view.add_cameras(SEALED_VIEWS)
    view.show_only(room)
    seen = view.lightmap_views(cameras, str(tmp_path), "inside", normals=False, resolution=RESOLUTION)
    brightest = [float(rgba[..., :3].mean(axis=2)[rgba[..., 3] > 0.999].max()) / outside for rgba, _ in seen]
    print(f"{preset}, {thickness} m: brightest pixel per view, over the outside's {brightest}")
    assert max(brightest) < 0.01


@pytest.mark.cycles
def test_a_static_sky_is_seen_as_cycles_sees_it_without_sh_blur(zenith, empty_scene, tmp_path):
    """The small room as an open courtyard lit only by a clear CIE sky (type 12, Paris, 21 June
    16:00), preview, direct sky light: seen from three cameras, Zenith's bake against Cycles'
    Diffuse bake lit by the World image Zenith writes.  The sky's direct light is traced
    against its radiance, so the view error is no SH band limit's (measured 0.037 traced
    against 0.084 through 3 bands, Cycles at 256 samples carrying noise of its own)."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import skylight

    objects = small_room()
    empty_scene.zenith.texel_density = 8.0
    spec = skylight.SkySpec.from_time(48.85, 2.35, "2024-06-21 16:00", 2.0, kind="cie", cie_type=12,
                                      table_sizes="draft")
    report = BakeJob(bpy.context, "preview", str(tmp_path), bounces=0, sky=spec).run_blocking()
    for ob in [o for o in empty_scene.objects if o.type == "LIGHT"]:  # Cycles sees the World sky only
        bpy.data.objects.remove(ob)
    width, height = report["pages"][0]
    cameras = view.add_cameras(ROOM_VIEWS)
    view.show_only(objects)
    ours = view.lightmap_views(cameras, str(tmp_path), "zenith", normals=False, resolution=RESOLUTION)
    reference = view.cycles_lightmap_pages(objects, "Lightmap", width, height, 256, 0, True)
    view.swap_lightmap_page(str(tmp_path / "Scene_lightmap.1001.exr"), reference)
    theirs = view.lightmap_views(cameras, str(tmp_path), "cycles", normals=False, resolution=RESOLUTION)
    error, per_view = view.relative_rmse(ours, theirs, view.covered([ours, theirs]))
    print(f"static CIE sky: view error against Cycles {error:.4f} (views {', '.join(f'{e:.4f}' for e in per_view)})")
    assert error < 1.5 * SKY_MEASURED


SKY_MEASURED = 0.037


@pytest.mark.cycles
def test_light_behind_a_flush_lamp_does_not_bleed_into_view(zenith, empty_scene, tmp_path):
    """The Cornell box (published size in metres, bench/tradeoff.py) has its lamp 0.1 mm under
    the ceiling: the ceiling behind it is lit by the lamp's back, which no camera sees.  Those
    texels are buried (a surface less than 0.1 texel over them, facing away), so bilinear
    filtering does not draw a bright ring around the lamp: from the front, preview, against a
    path trace, Zenith's view error stays far under Cycles' lightmap of the same UVs, which
    keeps the hidden light (measured at 160 x 120 with a 256-sample truth: 0.065 against
    0.447)."""
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent.parent / "bench"))
    from tradeoff import VIEWS, cornell_box

    from bl_ext.user_default.zenith.addon.bake import BakeJob

    objects, density = cornell_box()
    empty_scene.zenith.texel_density = density
    report = BakeJob(bpy.context, "preview", str(tmp_path), bounces=3).run_blocking()
    width, height = report["pages"][0]
    cameras = view.add_cameras(VIEWS["cornell"][:1])
    view.show_only(objects)
    ours = view.lightmap_views(cameras, str(tmp_path), "zenith", normals=False, resolution=CORNELL_RESOLUTION)
    truth = view.truth_views(cameras, str(tmp_path), 256, 3, resolution=CORNELL_RESOLUTION)
    reference = view.cycles_lightmap_pages(objects, "Lightmap", width, height, 256, 3, False)
    view.swap_lightmap_page(str(tmp_path / "Scene_lightmap.1001.exr"), reference)
    theirs = view.lightmap_views(cameras, str(tmp_path), "cycles", normals=False, resolution=CORNELL_RESOLUTION)
    masks = view.covered([ours, theirs, truth])
    error, _ = view.relative_rmse(ours, truth, masks)
    cycles_error, _ = view.relative_rmse(theirs, truth, masks)
    print(f"Cornell box from the front: Zenith vs truth {error:.4f}, Cycles' lightmap vs truth {cycles_error:.4f}")
    assert error < 1.5 * CORNELL_MEASURED and error < 0.5 * cycles_error


CORNELL_MEASURED = 0.065
CORNELL_RESOLUTION = (160, 120)
