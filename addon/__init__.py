"""Registration of every Zenith part, in dependency order."""

from .. import operators, panels
from . import bake, cli, properties, sky_relight, sky_settings, writeback

_modules = (properties, operators, panels, cli)

# What each setting's change does (properties.ON_CHANGE): owner is the property group.
_ON_CHANGE = {
    "show_baked": lambda owner, context: writeback.set_show_baked(owner.show_baked),
    "time_of_day": lambda owner, context: sky_relight.follow_time_of_day(context.scene),
    "atmosphere": lambda owner, context: sky_settings.load_atmosphere_preset(owner, owner.atmosphere),
    "custom_quality": lambda owner, context: bake.start_custom_quality(owner),
}


def register():
    properties.ON_CHANGE.update(_ON_CHANGE)
    for module in _modules:
        module.register()
    sky_relight.register_time_handler()


def unregister():
    sky_relight.unregister_time_handler()
    for module in reversed(_modules):
        module.unregister()
    properties.ON_CHANGE.clear()
