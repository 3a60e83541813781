"""What a user sees around a bake: re-bakes, Clear, cancel, bad input, leaks, the command line."""

import json
import math
import os
import subprocess
import sys

import bpy
import numpy as np
import pytest

from scenes import add_light, box, diffuse_material, plane, small_room

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def counts():
    nodes = sum(len(m.node_tree.nodes) for m in bpy.data.materials if m.node_tree)
    links = sum(len(m.node_tree.links) for m in bpy.data.materials if m.node_tree)
    uvs = {o.name: o.data.uv_layers.keys() for o in bpy.data.objects if o.type == "MESH"}
    return len(bpy.data.images), len(bpy.data.materials), nodes, links, uvs


def uv_values(ob, name):
    layer = ob.data.uv_layers[name]
    out = np.empty(len(ob.data.loops) * 2, np.float32)
    layer.uv.foreach_get("vector", out)
    return out


def test_rebake_is_idempotent_and_clear_restores_the_original(empty_scene, tmp_path):
    objects = small_room()
    add_light("POINT")
    before = counts()
    links_before = {m.name: sorted((l.from_node.name, l.to_node.name) for l in m.node_tree.links)
                    for m in bpy.data.materials}
    assert bpy.ops.zenith.bake(output=str(tmp_path)) == {"FINISHED"}
    first = counts()
    assert first[0] == before[0] + 1  # one tiled lightmap image
    assert bpy.ops.zenith.bake(output=str(tmp_path)) == {"FINISHED"}
    assert counts() == first
    bpy.ops.zenith.clear()
    assert counts() == before
    assert {m.name: sorted((l.from_node.name, l.to_node.name) for l in m.node_tree.links)
            for m in bpy.data.materials} == links_before


def test_clear_puts_back_a_users_own_lightmap_uvs(empty_scene, tmp_path):
    ob = plane("Floor", (4, 4), (0, 0, 0), material=diffuse_material("M"))
    ob.data.uv_layers.new(name="Lightmap")
    original = uv_values(ob, "Lightmap").copy()
    add_light("SUN")
    assert bpy.ops.zenith.bake(output=str(tmp_path)) == {"FINISHED"}
    bpy.ops.zenith.clear()
    np.testing.assert_array_equal(uv_values(ob, "Lightmap"), original)


def test_shared_material_shows_each_objects_own_light(empty_scene, tmp_path):
    mat = diffuse_material("Shared")
    a = plane("A", (2, 2), (-3, 0, 0), material=mat)
    b = plane("B", (2, 2), (3, 0, 0), material=mat)
    add_light("SUN")
    assert bpy.ops.zenith.bake(output=str(tmp_path)) == {"FINISHED"}
    assert len([n for n in mat.node_tree.nodes if n.label == "Zenith Lightmap"]) == 1
    ua, ub = uv_values(a, "Lightmap").reshape(-1, 2), uv_values(b, "Lightmap").reshape(-1, 2)
    # Disjoint UV rectangles on the lightmap: neither reads the other's texels.
    assert ua[:, 0].max() <= ub[:, 0].min() or ub[:, 0].max() <= ua[:, 0].min() \
        or ua[:, 1].max() <= ub[:, 1].min() or ub[:, 1].max() <= ua[:, 1].min()


def test_a_failed_bake_leaves_scene_and_earlier_lightmaps_untouched(zenith, empty_scene, tmp_path):
    small_room()
    light = add_light("POINT")
    assert bpy.ops.zenith.bake(output=str(tmp_path)) == {"FINISHED"}
    tile = tmp_path / "Scene_lightmap.1001.exr"
    old_bytes = tile.read_bytes()
    state = counts()
    uvs = {o.name: uv_values(o, "Lightmap").copy() for o in bpy.data.objects if o.type == "MESH"}
    bpy.data.objects.remove(light)
    empty_scene.zenith.texel_density = 20.0  # the failed bake would have re-laid out the UVs
    with pytest.raises(RuntimeError, match="no lights"):
        bpy.ops.zenith.bake(output=str(tmp_path))
    assert tile.read_bytes() == old_bytes
    assert counts()[:4] == (state[0], state[1], state[2], state[3])
    for o in bpy.data.objects:
        if o.type == "MESH":
            np.testing.assert_array_equal(uv_values(o, "Lightmap"), uvs[o.name])
    assert not any(p.name.endswith(".partial.exr") for p in tmp_path.iterdir())


def test_a_cancelled_bake_changes_nothing(zenith, empty_scene, tmp_path):
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels.lightmap import Cancelled

    small_room()
    add_light("AREA_DISK")
    state = counts()
    job = BakeJob(bpy.context, output=str(tmp_path))
    job.gather()
    job.unwrap()
    job.apply_uvs_and_snapshot()
    with pytest.raises(Cancelled):
        job.trace(cancelled=lambda: True)
    job.rollback()
    assert counts() == state
    assert not (tmp_path / "Scene_lightmap.1001.exr").exists()


@pytest.mark.parametrize("case", ["no_faces", "degenerate", "nan", "non_mesh", "no_lights",
                                  "unwritable", "page_size"])
def test_bad_input_gives_a_clear_error_and_loses_nothing(zenith, empty_scene, tmp_path, case):
    mat = diffuse_material("M")
    floor = plane("Floor", (4, 4), (0, 0, 0), material=mat)
    add_light("SUN")
    output = str(tmp_path)
    expect = None
    if case == "no_faces":
        mesh = bpy.data.meshes.new("empty")
        ob = bpy.data.objects.new("Empty Mesh", mesh)
        empty_scene.collection.objects.link(ob)
    elif case == "degenerate":
        mesh = bpy.data.meshes.new("sliver")
        mesh.from_pydata([(0, 0, 1), (1, 0, 1), (2, 0, 1), (0, 0, 1)], [], [(0, 1, 2), (0, 1, 3)])
        ob = bpy.data.objects.new("Sliver", mesh)
        empty_scene.collection.objects.link(ob)
    elif case == "nan":
        floor.data.vertices[0].co = (math.nan, 0, 0)
        expect = "NaN or infinite"
    elif case == "non_mesh":
        bpy.ops.object.empty_add(location=(0, 0, 1))
        bpy.ops.curve.primitive_bezier_circle_add()
    elif case == "no_lights":
        bpy.data.objects.remove(bpy.data.objects["sun"])
        expect = "no lights"
    elif case == "unwritable":
        blocker = tmp_path / "file"
        blocker.write_text("x")
        output = str(blocker / "sub")
        expect = "output folder"
    elif case == "page_size":
        empty_scene.zenith.page_size = 16
        empty_scene.zenith.texel_density = 1000.0
        expect = None  # lowered density with a warning, never a crash
    state = counts()
    if expect:
        with pytest.raises(RuntimeError, match=expect):
            bpy.ops.zenith.bake(output=output)
        assert counts() == state
        assert "Lightmap" not in floor.data.uv_layers
    else:
        assert bpy.ops.zenith.bake(output=output) == {"FINISHED"}
        assert bpy.data.images.get("Zenith Lightmap") is not None


def test_page_size_beyond_limits_is_refused_with_its_range(zenith, empty_scene):
    from bl_ext.user_default.zenith.kernels.scene import BakeError, BakeSettings, validate_settings

    with pytest.raises(BakeError, match="16..16384"):
        validate_settings(BakeSettings(page_size=32768))


def test_walls_do_not_leak_light_onto_their_dark_side(zenith, empty_scene, tmp_path):
    """A floor, a thick wall across it and a closed box; the sun lights one side only.

    Floor texels beyond the wall (in its shadow) and texels under the closed box
    must be black, also the ones whose texel square straddles the wall's foot.
    """
    from bl_ext.user_default.zenith.addon import exr

    mat = diffuse_material("M")
    floor = plane("Floor", (8, 8), (0, 0, 0), material=mat)
    box("Wall", (0.3, 8, 3), (0, 0, 1.5), material=mat)
    box("Crate", (1.3, 1.3, 1.3), (2.5, 2.5, 0.65), material=mat)
    sun = add_light("SUN")
    sun.data.angle = 0.0
    # Sun from +x, low: shadow of the 3 m wall reaches x < -3.6 m beyond it.
    sun.rotation_euler = (0, math.radians(50), 0)
    empty_scene.zenith.texel_density = 6.0
    assert bpy.ops.zenith.bake(output=str(tmp_path)) == {"FINISHED"}
    page = exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., 0]
    h, w = page.shape
    uv = uv_values(floor, "Lightmap").reshape(-1, 2)
    co = np.array([floor.data.vertices[l.vertex_index].co[:2] for l in floor.data.loops])
    # Floor UV is affine in world x, y for a single quad: solve it from its corners.
    A = np.c_[co, np.ones(len(co))]
    affine, *_ = np.linalg.lstsq(A, uv, rcond=None)

    def lookup(points):
        p = np.c_[points, np.ones(len(points))] @ affine * [w, h] - 0.5
        x0, y0 = np.floor(p).astype(int).T
        fx, fy = (p - np.floor(p)).T
        v = 0
        for dx, dy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            v = v + wt * page[np.clip(y0 + dy, 0, h - 1), np.clip(x0 + dx, 0, w - 1)]
        return v

    ys = np.linspace(-3.5, 3.5, 57)
    dark = np.stack(np.meshgrid(np.linspace(-3.4, -0.15 - 0.5 / 6, 30), ys), -1).reshape(-1, 2)
    lit = np.stack(np.meshgrid(np.linspace(0.5, 1.5, 10), ys[np.abs(ys) < 1.5]), -1).reshape(-1, 2)
    under_crate = np.stack(np.meshgrid(np.linspace(2.0, 3.0, 9), np.linspace(2.0, 3.0, 9)), -1).reshape(-1, 2)
    lit_value = lookup(lit).mean()
    assert lit_value > 0.05
    assert lookup(dark).max() <= 1e-3 * lit_value, lookup(dark).max() / lit_value
    assert lookup(under_crate).max() <= 1e-3 * lit_value, lookup(under_crate).max() / lit_value


def run_cli(*args, cwd):
    env = dict(os.environ)
    return subprocess.run([sys.executable, os.path.join(ROOT, "bin", "zenith"), *args], cwd=cwd,
                          capture_output=True, text=True, env=env, timeout=600)


def test_command_line_bakes_a_blend_and_writes_a_report(zenith, empty_scene, tmp_path):
    small_room()
    add_light("AREA_SQUARE")
    blend = tmp_path / "level.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    out = tmp_path / "maps"
    result = run_cli("bake", str(blend), "--preset", "draft", "--output", str(out), "--bounces", "0",
                     "--report", str(tmp_path / "report.json"), "--save-as", str(tmp_path / "baked.blend"),
                     cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "zenith: direct" in result.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["texels"] > 1000 and report["rays"]["direct"] > report["texels"]
    assert {"unwrap", "texels", "direct", "post"} <= set(report["phase_seconds"])
    assert report["peak_memory_mb"] > 0
    assert (out / "Scene_lightmap.1001.exr").exists() and (tmp_path / "baked.blend").exists()


def test_command_line_fails_with_one_line_reasons(tmp_path):
    missing = run_cli("bake", str(tmp_path / "nope.blend"), cwd=tmp_path)
    assert missing.returncode != 0
    assert missing.stderr.strip().splitlines()[-1] == f"zenith: error: {tmp_path / 'nope.blend'}: no such .blend file"
    bad = run_cli("bake", str(tmp_path / "nope.blend"), "--preset", "ultra", cwd=tmp_path)
    assert bad.returncode != 0 and "invalid choice" in bad.stderr.strip().splitlines()[-1]


def test_materials_whose_light_the_bounces_leave_out_are_named_in_a_warning(zenith, empty_scene, tmp_path):
    """Baked objects' colours, specular layers included, come from Cycles' colour bakes, so a
    default Principled BSDF (Specular IOR Level 0.5) or a metal on a baked object needs no
    warning, and a default material's specular layer is modelled everywhere.  What the bounces
    leave out is named: light through a transmissive material, and a coat or metal on an object
    that only casts shadows (it bounces its Base Color)."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    small_room()
    add_light("POINT")
    glossy = bpy.data.materials.new("Varnish")
    glossy.use_nodes = True
    metal = bpy.data.materials.new("Brass")
    metal.use_nodes = True
    metal.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0
    metal.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    glass = bpy.data.materials.new("Glass")
    glass.use_nodes = True
    glass.node_tree.nodes["Principled BSDF"].inputs["Transmission Weight"].default_value = 1.0
    box("Table", (1, 1, 0.1), (0, -1, 0.9), material=glossy)
    box("Lamp Base", (0.2, 0.2, 0.2), (0, -1, 1.05), material=metal)
    box("Vase", (0.2, 0.2, 0.4), (1, -1, 0.2), material=glass)
    shelf = box("Shelf", (1, 0.3, 0.05), (-1, 1.5, 1.5), material=glossy.copy())
    shelf.zenith.shadows_only = True
    lacquer = bpy.data.materials.new("Lacquer")
    lacquer.use_nodes = True
    lacquer.node_tree.nodes["Principled BSDF"].inputs["Coat Weight"].default_value = 1.0
    box("Tray", (0.5, 0.3, 0.05), (-1, 1.5, 1.6), material=lacquer).zenith.shadows_only = True

    def warnings(bounces):
        job = BakeJob(bpy.context, "draft", str(tmp_path), bounces=bounces)
        job.gather()
        return job.warnings

    found = warnings(2)
    through = [w for w in found if "Transmission" in w]
    layered = [w for w in found if "specular layer" in w]
    assert len(through) == 1 and "Glass" in through[0]
    assert len(layered) == 1 and "Lacquer" in layered[0] and "Brass" not in layered[0]
    assert not any("Varnish" in w for w in found)
    assert warnings(0) == []


def test_clear_leaves_material_slots_as_they_were(empty_scene, tmp_path):
    """An object with no material, and one with an empty slot, show their light through Zenith's
    default material; Clear takes it away and leaves each with the slots it had."""
    bare = plane("Bare", (2, 2), (0, 0, 0))
    empty_slot = plane("Empty Slot", (2, 2), (3, 0, 0))
    empty_slot.data.materials.append(None)
    add_light("SUN")
    assert bpy.ops.zenith.bake(output=str(tmp_path)) == {"FINISHED"}
    assert [s.material.name for s in bare.material_slots] == ["Zenith Default"]
    assert [s.material.name for s in empty_slot.material_slots] == ["Zenith Default"]
    bpy.ops.zenith.clear()
    assert len(bare.material_slots) == 0 and len(bare.data.materials) == 0
    assert [s.material for s in empty_slot.material_slots] == [None]
    assert "Zenith Default" not in bpy.data.materials
