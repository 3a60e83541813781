"""Shadow-map sun shadowing in a bake against ray-traced sun shadows on the same UVs."""

import bpy
import numpy as np
import pytest

from scenes import shadow_scene

# Measured here (2048 map, fp32, 10 texels/m, the scene below): relative RMSE against rays
# pcf 0.020, vsm 0.0165, esm 0.0118, esm-log 0.0118, evsm2 0.0079, evsm4 0.0168; no texel
# that rays put in shadow is more than half lit by any map.  Bounds are 1.5x.
BOUNDS = {"pcf": 0.030, "vsm": 0.025, "esm": 0.018, "esm-log": 0.018, "evsm2": 0.012, "evsm4": 0.025}


def bake_floor(zenith, tmp_path, **overrides):
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    job = BakeJob(bpy.context, "preview", str(tmp_path), overrides=overrides)
    report = job.run_blocking()
    page = exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., 0]
    return page, job.result.coverage[0], report


@pytest.fixture(scope="module")
def ray_reference(zenith, tmp_path_factory):
    bpy.ops.wm.read_homefile(use_empty=True)
    shadow_scene()
    bpy.context.scene.zenith.texel_density = 10.0
    page, mask, report = bake_floor(zenith, tmp_path_factory.mktemp("rays"), sun_shadows="rays")
    return page, mask


@pytest.mark.parametrize("method", list(BOUNDS))
def test_shadow_map_sun_matches_ray_traced_shadows(zenith, ray_reference, tmp_path, method):
    reference, mask = ray_reference
    bpy.context.scene.zenith.texel_density = 10.0
    page, _, report = bake_floor(zenith, tmp_path, sun_shadows=method)
    assert "shadow map" in report["phase_seconds"]
    a, b = page[mask], reference[mask]
    rel = np.sqrt(np.mean((a - b) ** 2)) / b.mean()
    lit = b.max()
    leak_area = np.mean((b < 0.1 * lit) & (a > 0.5 * lit))  # shadowed by rays, lit by the map
    bleed_area = np.mean((b < 0.1 * lit) & (a > 0.1 * lit))
    print(f"{method}: relative RMSE {rel:.4f}, leak area {leak_area:.4f}, bleed area {bleed_area:.4f}")
    assert np.all(np.isfinite(page)) and page.min() >= 0
    assert rel < BOUNDS[method], f"{method}: {rel:.4f}"
    assert leak_area < 0.01


def test_draft_preset_shadows_the_sun_with_a_map_only_where_rays_cost_more(zenith, ray_reference, tmp_path):
    """Draft's "auto": the floor's sun rays (texels x rays per texel) against MAP_COST_IN_RAYS x
    the map's texels.  At the default 2048^2 map the rays are far cheaper and the sun is
    ray-traced exactly; at a 64^2 map the map is cheaper and no direct ray is traced."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels.scene import MAP_COST_IN_RAYS

    bpy.context.scene.zenith.texel_density = 10.0
    sun = next(o.name for o in bpy.context.scene.objects if o.type == "LIGHT" and o.data.type == "SUN")
    report = BakeJob(bpy.context, "draft", str(tmp_path)).run_blocking()
    assert report["sun_shadows"] == "auto" and report["sun_shadow_methods"] == {sun: "rays"}
    assert "shadow map" not in report["phase_seconds"]
    assert report["rays"]["direct"] < MAP_COST_IN_RAYS * 2048 ** 2
    small = BakeJob(bpy.context, "draft", str(tmp_path), overrides=dict(shadow_map_size=64)).run_blocking()
    assert small["sun_shadow_methods"] == {sun: "evsm4"} and "shadow map" in small["phase_seconds"]
    # The sun is the only light: a shadow map leaves no direct rays to trace.
    assert small["rays"]["direct"] == 0 and report["rays"]["direct"] > MAP_COST_IN_RAYS * 64 ** 2
