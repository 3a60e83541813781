"""Zenith's direct light against Cycles' Diffuse bake (Direct, Color off) on Zenith's own UVs.

Per light type, relative RMSE over every texel whose centre lies inside a triangle (the
texels Cycles bakes), and over the best 98% of them beside it.
"""

import numpy as np
import pytest

import bpy

from scenes import add_light, cycles_diffuse_bake, object_texels, small_room

# Measured here (bpy 5.0.1), preset 'production' (96 shadow rays) against Cycles at 256
# samples, 8 texels/m, over all 3,906 texels whose centres lie in a triangle (the ones Cycles
# bakes): POINT 0.043, SPOT 0.162, SUN 0.065, AREA_* 0.037-0.038, EMISSIVE 0.073; over the
# best 98% 0.002-0.008.  The rest is at the boxes' feet, where Zenith moves a buried texel's
# point out from under the box and Cycles samples its centre in the dark: there a path trace
# agrees with Zenith (tests/test_view.py).  Bounds are 1.5x the all-texel figures.
BOUNDS = {
    "POINT": 0.065, "SPOT": 0.24, "SUN": 0.098, "AREA_SQUARE": 0.057, "AREA_RECTANGLE": 0.057,
    "AREA_DISK": 0.057, "AREA_ELLIPSE": 0.057, "EMISSIVE": 0.11,
}


@pytest.mark.cycles
@pytest.mark.parametrize("kind", list(BOUNDS))
def test_direct_light_matches_cycles_diffuse_bake(zenith, empty_scene, tmp_path, kind):
    from bl_ext.user_default.zenith.addon import exr

    scene = empty_scene
    objects = small_room()
    add_light(kind)
    scene.zenith.texel_density = 8.0
    scene.zenith.preset = "production"
    assert bpy.ops.zenith.bake(output=str(tmp_path)) == {"FINISHED"}
    ours = exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., :3]
    height, width = ours.shape[:2]
    scene.zenith.show_baked = False  # Cycles must see the original shaders
    theirs = cycles_diffuse_bake(objects, "Lightmap", width, height, samples=256)
    mask = object_texels(objects, "Lightmap", width, height)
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
