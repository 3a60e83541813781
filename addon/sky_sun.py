"""The sun light the sky drives: which one, pointing it along the sky's sun with the atmosphere's
colour and irradiance, and putting it back after a failed bake."""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ..kernels import skylight
from ..kernels.scene import BakeError

SUN_NAME = "Zenith Sun"


def sun_object(scene, create: bool = False):
    """The sun light the sky drives: the Sky panel's Sun Light, else the scene's only sun, else
    one named "Zenith Sun"; with create, a new "Zenith Sun" when the scene has no sun.
    Several suns and none chosen: BakeError. Returns (object or None, created)."""
    chosen = scene.zenith.sky.sun_object
    if chosen is not None and chosen.type == "LIGHT" and chosen.data.type == "SUN" and chosen.name in scene.objects:
        return chosen, False
    suns = [ob for ob in scene.objects if ob.type == "LIGHT" and ob.data.type == "SUN"]
    named = [ob for ob in suns if ob.name == SUN_NAME]
    if len(suns) == 1 or named:
        return (named or suns)[0], False
    if len(suns) > 1:
        raise BakeError(f"the scene has {len(suns)} sun lights; choose the one the sky drives "
                        "(Zenith Lightmaps > Sky > Sun Light)")
    if not create:
        return None, False
    light = bpy.data.lights.new(SUN_NAME, "SUN")
    ob = bpy.data.objects.new(SUN_NAME, light)
    scene.collection.objects.link(ob)
    ob.location = (0.0, 0.0, 10.0)
    return ob, True


_TRANSFORM = ("location", "rotation_mode", "rotation_euler", "rotation_quaternion", "rotation_axis_angle", "scale")


def sun_state(ob) -> tuple:
    """What drive_sun changes, to put back with restore_sun: the transform channels themselves
    (a matrix put back would be decomposed again, to within rounding)."""
    light = ob.data
    transform = tuple(tuple(v) if not isinstance(v, str) else v for v in (getattr(ob, k) for k in _TRANSFORM))
    return (transform, tuple(light.color), float(light.energy), float(light.angle),
            bool(getattr(light, "use_temperature", False)), float(light.exposure))


def restore_sun(ob, state) -> None:
    light = ob.data
    for key, value in zip(_TRANSFORM, state[0]):
        setattr(ob, key, value)
    light.color, light.energy, light.angle = state[1], state[2], state[3]
    if hasattr(light, "use_temperature"):
        light.use_temperature = state[4]
    light.exposure = state[5]


def drive_sun(ob, spec, irradiance=None, cache_dir: str | None = None) -> np.ndarray:
    """Point the sun light ob along spec's sun and give it the atmosphere's sun: strength =
    the largest channel of the direct irradiance (kernels.skylight.sun_irradiance, W/m^2/nm
    x sky strength, the sky's units), colour = irradiance / strength, angle = the sun's
    angular diameter. irradiance: (3,) precomputed (the time-of-day fit's table), else it is
    looked up in the atmosphere tables. Returns the irradiance (3,)."""
    if irradiance is None:
        irradiance = skylight.sun_irradiance(spec, cache_dir=cache_dir)[0]
    e = np.clip(np.nan_to_num(np.asarray(irradiance, np.float64).reshape(3)), 0.0, None)
    peak = float(e.max())
    light = ob.data
    light.energy = peak
    light.color = tuple(float(x) for x in (e / peak if peak > 0.0 else np.ones(3)))
    light.exposure = 0.0
    if hasattr(light, "use_temperature"):
        light.use_temperature = False
    light.angle = 2.0 * float(spec.atmosphere_parameters().sun_angular_radius)
    # A sun light shines along its local -Z: +Z towards the sun.
    rotation = Vector(tuple(float(x) for x in spec.sun_direction)).to_track_quat("Z", "Y")
    location, _, scale = ob.matrix_world.decompose()
    ob.matrix_world = Matrix.LocRotScale(location, rotation, scale)
    return e
