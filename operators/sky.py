"""Update Sky: the Sky panel's sky into the World, the sun light and a relightable bake."""

import os

import bpy

from ..addon import sky_relight, sky_settings
from ..addon.bake import cache_folder, output_folder, sky_image_path
from ..kernels.scene import BakeError


class ZENITH_OT_update_sky(bpy.types.Operator):
    """Show the Sky panel's sky without a re-bake: the World, the driven sun and a relightable bake's sky light"""

    bl_idname = "zenith.update_sky"
    bl_label = "Update Sky"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        scene = context.scene
        try:
            folder = output_folder(scene)
            os.makedirs(folder, exist_ok=True)
            relit = sky_relight.apply_sky(scene, sky_settings.spec_from_scene(scene), sky_image_path(scene, folder),
                                          cache_dir=cache_folder(folder))
        except (BakeError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        if not relit:
            self.report({"WARNING"}, "Zenith: World and sun updated; the lightmaps hold the sky they were "
                        "baked with (bake with Relightable on to change the sky without a re-bake)")
        else:
            self.report({"INFO"}, "Zenith: sky light relit without a re-bake")
        return {"FINISHED"}


classes = (ZENITH_OT_update_sky,)
register, unregister = bpy.utils.register_classes_factory(classes)
