"""Zenith: a lightmap baker for Blender (register/unregister, and the glTF exporter's hook)."""


def register():
    # Imported here, not above: `zenith.kernels` must import without bpy (bench, kernel tests).
    from . import addon

    addon.register()


def unregister():
    from . import addon  # see register

    addon.unregister()


def __getattr__(name):
    # Blender's glTF exporter looks up glTF2ExportUserExtension on each enabled add-on's module.
    if name == "glTF2ExportUserExtension":
        from .addon.gltf import GltfLightmaps  # on demand: the exporter asks only when it exports

        return GltfLightmaps
    raise AttributeError(name)
