"""The EVSM preview node group against Zenith's ray-traced sun light on the same texels."""

import math

import bpy
import numpy as np

from scenes import add_light, box, cycles_diffuse_bake, diffuse_material, object_texels, plane


def test_evsm_preview_in_materials_matches_ray_traced_sun_light(zenith, empty_scene, tmp_path):
    from bl_ext.user_default.zenith.addon import exr

    albedo = 0.5
    mat = diffuse_material("M", (albedo,) * 3)
    floor = plane("Floor", (8, 8), (0, 0, 0), material=mat)
    box("Crate", (1.5, 1.5, 1.5), (0, 0, 1.2), material=mat)
    sun = add_light("SUN")
    sun.data.angle = 0.0
    sun.rotation_euler = (math.radians(35), 0, math.radians(30))
    empty_scene.zenith.texel_density = 8.0
    assert bpy.ops.zenith.bake(output=str(tmp_path)) == {"FINISHED"}  # preview preset: rays
    lightmap = exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., 0]
    empty_scene.zenith.show_baked = False
    assert bpy.ops.zenith.shadow_preview(output=str(tmp_path)) == {"FINISHED"}
    h, w = lightmap.shape
    emitted = cycles_diffuse_bake([floor], "Lightmap", w, h, samples=1, bake_type="EMIT")
    mask = object_texels([floor], "Lightmap", w, h)  # every texel Cycles bakes, borders included
    preview = emitted[..., 0][mask] / albedo
    rays = lightmap[mask]
    rel = np.sqrt(np.mean((preview - rays) ** 2)) / rays.mean()
    shadowed = rays < 0.05 * rays.max()
    wrong = np.mean((preview > 0.5 * rays.max()) != (rays > 0.5 * rays.max()))
    print(f"preview vs rays: relative RMSE {rel:.4f}, texels lit/shadowed differently {wrong:.4f}")
    assert shadowed.sum() > 50
    assert np.median(preview[shadowed]) < 0.05 * rays.max()
    # Measured 0.0058 over every floor texel (8 texels/m, 2048 map); no texel lit by one and
    # shadowed by the other.
    assert rel < 0.02 and wrong == 0
    # Clear removes the preview too and restores the material.
    bpy.ops.zenith.clear()
    assert not any(n.name.startswith("Zenith ") for n in mat.node_tree.nodes)
    assert bpy.data.node_groups.get("Zenith EVSM Shadow") is None
