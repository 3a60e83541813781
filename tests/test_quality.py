"""The Advanced Quality subpanel and the command line's quality options reach the kernels."""

import json

import bpy
import pytest

from scenes import add_light, small_room
from test_workflow import run_cli


def test_custom_quality_starts_from_the_preset_and_reaches_the_bake(zenith, empty_scene, tmp_path):
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import indirect
    from bl_ext.user_default.zenith.kernels.scene import BakeSettings

    props = empty_scene.zenith
    props.preset = "production"
    props.custom_quality = True
    assert props.photons == indirect.PRESETS["production"]["photons"]
    assert props.gather_rays == indirect.PRESETS["production"]["gather_rays"]
    assert props.cut_threshold == pytest.approx(indirect.PRESETS["production"]["cut_threshold"])
    assert props.shadow_samples == BakeSettings.preset("production").shadow_samples
    small_room()
    add_light("POINT")
    props.preset = "draft"
    props.photons, props.texels_per_cluster, props.gather_rays, props.shadow_samples = 2000, 50, 16, 3
    props.bounce_source = "PHOTONS"  # the room is all baked: "auto" would trace no photon
    job = BakeJob(bpy.context, None, str(tmp_path), bounces=2)
    assert (job.settings.photons, job.settings.texels_per_cluster, job.settings.gather_rays,
            job.settings.shadow_samples) == (2000, 50, 16, 3)
    report = job.run_blocking()
    stats = report["indirect"]
    assert stats["settings"]["photons"] == 2000 and stats["settings"]["gather_rays"] == 16
    assert stats["bounce source"] == "photons"
    assert 1000 <= stats["photons emitted"] <= 2000
    # One cluster per 50 texels to start with, and one more where a cluster spans a crease.
    want = -(-stats["texels"] // 50)
    assert want <= stats["clusters"][0] <= 2 * want
    props.custom_quality = False
    assert BakeJob(bpy.context, None, str(tmp_path)).settings.shadow_samples == BakeSettings.preset("draft").shadow_samples


def test_command_line_quality_options_override_and_bad_ones_fail_in_one_line(zenith, empty_scene, tmp_path):
    small_room()
    add_light("POINT")
    blend = tmp_path / "room.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    ok = run_cli("bake", str(blend), "--preset", "draft", "--bounces", "2", "--photons", "3000", "--gather-rays", "8",
                 "--clusters", "40", "--bounce-source", "photons", "--output", str(tmp_path / "m"),
                 "--report", str(tmp_path / "r.json"), cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    stats = json.loads((tmp_path / "r.json").read_text())["indirect"]
    settings = stats["settings"]
    assert (settings["photons"], settings["gather_rays"], settings["clusters"]) == (3000, 8, 40)
    assert stats["bounce source"] == "photons" and 1500 <= stats["photons emitted"] <= 3000
    for args, message in ((("--photons", "0"), "photons"), (("--cut-threshold", "-1"), "cut threshold"),
                          (("--gather-rays", "many"), "invalid int"),
                          (("--bounce-source", "radiosity"), "invalid choice")):
        bad = run_cli("bake", str(blend), *args, cwd=tmp_path)
        last = bad.stderr.strip().splitlines()[-1]
        assert bad.returncode == 1 and last.startswith("zenith: error:") and message in last, bad.stderr


def test_the_preset_menu_says_what_each_preset_does(zenith):
    """The preset tooltips name the shadow rays, emissive rays and photons the presets really use."""
    import re

    from bl_ext.user_default.zenith.addon.properties import PRESETS
    from bl_ext.user_default.zenith.kernels import indirect
    from bl_ext.user_default.zenith.kernels.scene import BakeSettings

    for name, _, text in PRESETS:
        rays = int(re.search(r"(\d+) shadow (?:and \d+ emissive )?rays", text).group(1))
        photons = re.search(r"(\d+)([kM]) photons", text)
        count = int(photons.group(1)) * (1000 if photons.group(2) == "k" else 1_000_000)
        emissive = int(re.search(r"(\d+) emissive rays", text).group(1))
        assert rays == BakeSettings.preset(name).shadow_samples
        assert emissive == BakeSettings.preset(name).emissive_samples
        assert count == indirect.PRESETS[name]["photons"]
        assert ("shadow map" in text) == (BakeSettings.preset(name).sun_shadows == "auto")
