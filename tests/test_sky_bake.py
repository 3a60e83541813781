"""Sky light through the whole bake: static and relightable (PRT), from the command line and BakeJob."""

import json
import os

import bpy
import numpy as np

from scenes import diffuse_material, plane
from test_workflow import run_cli


def test_static_uniform_sky_lights_an_open_plane_with_its_radiance(zenith, empty_scene, tmp_path):
    """A uniform sky of radiance L over an unoccluded upward plane: E = pi L, so a texel holds L."""
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import skylight

    plane("Floor", (4, 4), (0, 0, 0), material=diffuse_material("M"))
    spec = skylight.SkySpec(kind="cie", cie_type=5, sun_elevation_deg=40.0, sun_azimuth_deg=120.0,
                            table_sizes="draft")
    radiance = skylight.zenith_radiance(spec)
    job = BakeJob(bpy.context, "preview", str(tmp_path), sky=spec)
    report = job.run_blocking()
    assert "sky" in report["phase_seconds"]
    page = exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., :3]
    texels = page[job.result.coverage[0]]
    np.testing.assert_allclose(texels.mean(axis=0), radiance, rtol=0.01)
    assert bpy.data.worlds.get("Zenith Sky") is not None and empty_scene.world.name == "Zenith Sky"


def test_prt_bake_relights_with_the_time_of_day_and_clear_removes_it(zenith, empty_scene, tmp_path):
    from bl_ext.user_default.zenith.addon import sky_prt

    mat = diffuse_material("M")
    plane("Floor", (4, 4), (0, 0, 0), material=mat)
    blend = tmp_path / "level.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    result = run_cli("bake", str(blend), "--preset", "draft", "--output", str(tmp_path / "maps"), "--sky", "cie",
                     "--cie-type", "12", "--time", "2024-06-21 09:00", "--location", "48.85,2.35,2",
                     "--prt", "--save-as", str(tmp_path / "baked.blend"), "--report", str(tmp_path / "r.json"),
                     cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert any(name.startswith("Scene_lightmap_prt") for name in os.listdir(tmp_path / "maps"))
    assert "sky" in json.loads((tmp_path / "r.json").read_text())["phase_seconds"]
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "baked.blend"))
    scene = bpy.context.scene
    assert scene.zenith.time_of_day == 9.0
    morning = np.array(sky_prt.group_coefficients())
    scene.zenith.time_of_day = 17.0  # no re-bake: only the node group's SH changes
    evening = np.array(sky_prt.group_coefficients())
    assert np.abs(morning - evening).max() > 1e-3 * np.abs(morning).max()
    bpy.ops.zenith.clear()
    mat = bpy.data.materials["M"]
    assert not any(n.name.startswith("Zenith ") for n in mat.node_tree.nodes)
    assert not any(ng.name.startswith("Zenith") for ng in bpy.data.node_groups)


def test_sky_options_with_bad_values_fail_with_one_line(zenith, empty_scene, tmp_path):
    plane("Floor", (4, 4), (0, 0, 0), material=diffuse_material("M"))
    blend = tmp_path / "x.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    for args in (("--cie-type", "16"), ("--time", "2024-13-40 25:00", "--location", "48,2")):
        bad = run_cli("bake", str(blend), "--sky", "cie", *args, cwd=tmp_path)
        last = bad.stderr.strip().splitlines()[-1]
        assert bad.returncode != 0 and last.startswith("zenith: error:"), bad.stderr
