"""Direct + indirect lightmaps against Cycles' Diffuse bake (Direct + Indirect, Color off)."""

import bpy
import numpy as np
import pytest

from scenes import add_light, cycles_diffuse_bake, object_texels, small_room


@pytest.mark.cycles
@pytest.mark.parametrize("bounces", [1, 3])
def test_indirect_light_matches_cycles_direct_plus_indirect(zenith, empty_scene, tmp_path, bounces):
    from bl_ext.user_default.zenith.addon import writeback
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    objects = small_room()
    add_light("AREA_SQUARE")
    empty_scene.zenith.texel_density = 8.0
    job = BakeJob(bpy.context, "preview", str(tmp_path), bounces=bounces)
    report = job.run_blocking()
    ours = writeback.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., :3]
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
