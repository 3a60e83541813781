"""Zenith's direct light against Cycles' Diffuse bake (Direct, Color off) on Zenith's own UVs.

Per light type, relative RMSE over texels whose centres lie inside a triangle
(borders eroded by one texel, where Cycles and Zenith sample different points).
"""

import numpy as np
import pytest

import bpy

from scenes import add_light, cycles_diffuse_bake, erode, object_texels, small_room

# Measured on this machine, preset 'production' (96 shadow rays) against Cycles at 256
# samples, 8 texels/m, 2,814 texels inside charts: POINT 0.050 (0.063 as a sphere, before
# Soft Falloff's disk), SPOT 0.181, SUN 0.075, AREA_* 0.042-0.043, EMISSIVE 0.086 (Cycles 256
# against Cycles 1024 samples: 0.008).  About 1% of texels carry most of it:
# texels at the foot of a box whose sample point Zenith moves out from under the box
# (the leak fix) where Cycles samples the texel centre in the dark.  Without the worst
# 2% of texels every light type is within 2.5%.  Bounds are ~1.4x the measurement.
BOUNDS = {
    "POINT": 0.07, "SPOT": 0.26, "SUN": 0.11, "AREA_SQUARE": 0.065, "AREA_RECTANGLE": 0.065,
    "AREA_DISK": 0.065, "AREA_ELLIPSE": 0.065, "EMISSIVE": 0.13,
}


@pytest.mark.cycles
@pytest.mark.parametrize("kind", list(BOUNDS))
def test_direct_light_matches_cycles_diffuse_bake(zenith, empty_scene, tmp_path, kind):
    from bl_ext.user_default.zenith.addon import writeback

    scene = empty_scene
    objects = small_room()
    add_light(kind)
    scene.zenith.texel_density = 8.0
    scene.zenith.preset = "production"
    assert bpy.ops.zenith.bake(output=str(tmp_path)) == {"FINISHED"}
    ours = writeback.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., :3]
    height, width = ours.shape[:2]
    scene.zenith.show_baked = False  # Cycles must see the original shaders
    theirs = cycles_diffuse_bake(objects, "Lightmap", width, height, samples=256)
    mask = erode(object_texels(objects, "Lightmap", width, height), 1)
    assert mask.sum() > 1000
    a, b = ours[mask], theirs[..., :3][mask]
    rel_rmse = np.sqrt(np.mean((a - b) ** 2)) / np.mean(b)
    mean_ratio = a.mean() / b.mean()
    error = np.abs(a - b).mean(axis=1)
    core = error <= np.quantile(error, 0.98)
    core_rmse = np.sqrt(np.mean((a[core] - b[core]) ** 2)) / np.mean(b)
    print(f"{kind}: relative RMSE {rel_rmse:.4f} (best 98%: {core_rmse:.4f}), "
          f"mean ratio {mean_ratio:.4f}, texels {mask.sum()}")
    assert core_rmse < 0.035, f"{kind}: relative RMSE over the best 98% of texels {core_rmse:.4f}"
    assert abs(mean_ratio - 1) < 0.03, f"{kind}: Zenith/Cycles mean {mean_ratio:.4f}"
    assert rel_rmse < BOUNDS[kind], f"{kind}: relative RMSE {rel_rmse:.4f}"
