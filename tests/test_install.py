"""The extension zip installs into Blender and registers everything."""

import os
import zipfile

import bpy


def test_zip_carries_embree_and_xatlas_wheels(zenith_zip):
    names = zipfile.ZipFile(zenith_zip).namelist()
    assert any(n.startswith("wheels/embreex-") and "manylinux" in n for n in names), names
    assert any(n.startswith("wheels/xatlas-") and "manylinux" in n for n in names), names
    assert not any("OpenImageIO" in n for n in names)


def test_installed_extension_registers_operators_and_settings(zenith, empty_scene):
    assert "bl_ext.user_default.zenith" in zenith.__name__
    assert os.environ["BLENDER_USER_RESOURCES"] in zenith.__file__
    for op in ("bake", "unwrap", "clear", "shadow_preview", "update_sky"):
        assert hasattr(bpy.ops.zenith, op)
    assert empty_scene.zenith.uv_name == "Lightmap"
    for panel in ("render", "quality", "sky", "sky_atmosphere", "object", "light"):
        cls = getattr(bpy.types, f"ZENITH_PT_{panel}")
        assert cls.bl_space_type == "PROPERTIES" and cls.is_registered
