"""Zenith: a lightmap baker for Blender (register/unregister, and the glTF exporter's hook)."""


def register():
    from . import addon

    addon.register()


def unregister():
    from . import addon

    addon.unregister()


def __getattr__(name):
    # Blender's glTF exporter looks up glTF2ExportUserExtension on each enabled add-on's module.
    if name == "glTF2ExportUserExtension":
        from .addon.gltf import GltfLightmaps

        return GltfLightmaps
    raise AttributeError(name)
