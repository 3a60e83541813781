"""Zenith: a lightmap baker for Blender (register/unregister only)."""


def register():
    # Imported here, not above: `zenith.kernels` must import without bpy (bench, kernel tests).
    from . import addon

    addon.register()


def unregister():
    from . import addon  # see register

    addon.unregister()
