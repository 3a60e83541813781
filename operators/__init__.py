"""What Zenith's buttons do."""

from . import bake, sky

_modules = (bake, sky)


def register():
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules):
        module.unregister()
