"""Relighting a baked sky without a re-bake: the time of day, the frame-change handler, Update Sky.

The spec lives as JSON in scene["zenith_sky"]; on every frame the handler reads the time of day
(scene.zenith.time_of_day when the properties have it, else the animatable custom property
scene["zenith_time_of_day"], local clock hours), moves the sun (kernels.solar) and writes the
fitted coefficients (kernels.skylight.SkyFit: one polynomial evaluation and a rotation about z)
into the scene properties the "Zenith Sky PRT" group reads (sky_prt). The driven sun (sky_sun)
and the World (sky_world) follow.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile

import bpy

from ..kernels import skylight
from ..kernels.scene import BakeError
from . import sky_prt, sky_sun, sky_world

SKY_KEY = "zenith_sky"  # scene custom property: SkySpec JSON
FIT_KEY = "zenith_sky_fit"  # scene custom property: SkyFit JSON (no refit after reloading a file)
FIT_KEY_KEY = "zenith_sky_fit_key"  # the stored fit's SkySpec.fit_key
TIME_KEY = "zenith_time_of_day"  # scene custom property: local clock hours, animatable


def store_spec(scene, spec: skylight.SkySpec) -> None:
    """Keep the sky with the scene (JSON in scene["zenith_sky"]); a spec with a time also sets
    the time of day (scene.zenith.time_of_day where that property exists, else
    scene["zenith_time_of_day"])."""
    scene[SKY_KEY] = spec.to_json()
    if spec.time_hours is None:
        return
    props = getattr(scene, "zenith", None)
    if props is not None and hasattr(props, "time_of_day"):
        props.time_of_day = float(spec.time_hours)
    else:
        scene[TIME_KEY] = float(spec.time_hours)


def load_spec(scene):
    """The scene's SkySpec, or None."""
    text = scene.get(SKY_KEY)
    if not text:
        return None
    return skylight.SkySpec.from_json(text)


def time_of_day(scene):
    """Local clock hours the scene asks for: scene.zenith.time_of_day if the property exists,
    else scene["zenith_time_of_day"], else None."""
    props = getattr(scene, "zenith", None)
    value = getattr(props, "time_of_day", None) if props is not None else None
    if value is None:
        value = scene.get(TIME_KEY)
    return None if value is None else float(value)


def sky_fit(scene, spec: skylight.SkySpec, cache_dir: str | None = None) -> skylight.SkyFit:
    """spec's time-of-day fit: from this process's memory, else from scene["zenith_sky_fit"]
    when its key matches (a reopened file needs no atmosphere tables), else computed; kept in
    both. Per frame this is a dictionary lookup and a string compare."""
    key = spec.fit_key()
    fit = skylight.cached_fit(key)
    stored_key = scene.get(FIT_KEY_KEY)
    if fit is not None and stored_key == key:
        return fit
    if fit is None and stored_key == key:
        try:
            fit = skylight.SkyFit.from_dict(json.loads(scene[FIT_KEY]))
            skylight.keep_fit(fit)
        except (KeyError, ValueError, TypeError):
            fit = None
    if fit is None:
        fit = skylight.sky_fit_table(spec, cache_dir=cache_dir or _default_cache_dir())
    if stored_key != key:
        try:
            scene[FIT_KEY] = json.dumps(fit.to_dict())
            scene[FIT_KEY_KEY] = key
        except (AttributeError, RuntimeError):  # data not writable in this state (rendering)
            pass
    return fit


def _default_cache_dir() -> str:
    return os.path.join(tempfile.gettempdir(), "zenith", "atmosphere")


def update_sky_time(scene, spec: skylight.SkySpec | None = None, cache_dir: str | None = None,
                    world: bool = False):
    """Relight the PRT sky for the scene's time of day: spec (default: the scene's) moved to
    `time_of_day(scene)` when it has a place and date, its fitted SH (one polynomial
    evaluation and a rotation about z) written into the scene properties the "Zenith Sky
    PRT" group reads; a driven sun follows. world: the Zenith World follows too
    (`sky_world.follow_world`). Returns (spec used, coefficients (K, 3)),
    or None without a sky."""
    spec = spec or load_spec(scene)
    if spec is None:
        return None
    hours = time_of_day(scene)
    if hours is not None:
        spec = spec.at_time(hours)
    fit = sky_fit(scene, spec, cache_dir)
    coefficients = fit.for_spec(spec)
    sky_prt.write_coefficients(coefficients, scene=scene)
    if spec.sun_light and spec.prt:  # a static bake's sun stays where it was baked
        ob, _ = sky_sun.sun_object(scene)
        if ob is not None:
            sky_sun.drive_sun(ob, spec, fit.sun_irradiance(spec.sun_elevation_deg, spec.strength), cache_dir)
    if world and spec.prt:
        sky_world.follow_world(scene, spec, cache_dir)
    return spec, coefficients


def follow_time_of_day(scene) -> None:
    """The Time of Day changed: relight a stored sky, World included."""
    if load_spec(scene) is not None:
        update_sky_time(scene, world=True)


def clear_sky(scene) -> None:
    """Remove the relightable sky: the PRT group, its images and coefficients, the live World
    image and the scene's sky keys."""
    sky_prt.clear_prt(scene)
    sky_world.clear_live_world()
    for key in (SKY_KEY, FIT_KEY, FIT_KEY_KEY):
        if key in scene:
            del scene[key]


def apply_sky(scene, spec, world_path: str, cache_dir: str | None = None) -> bool:
    """spec into the scene without a bake: the World shows it, the driven sun follows it, and a
    relightable bake (the "Zenith Sky PRT" group) is relit with it, since transfer does not
    depend on the sky. Returns True when the bake's sky light changed. A spec with more SH
    bands than the baked transfer is a BakeError (that needs a re-bake)."""
    if spec is None:
        raise BakeError("the Sky panel's sky is None; choose Atmosphere or CIE Sky")
    group = bpy.data.node_groups.get(sky_prt.GROUP_NAME)
    relit = group is not None and "zenith_bands" in group and spec.prt
    if relit and spec.bands > int(group["zenith_bands"]):
        raise BakeError(f"the bake holds {int(group['zenith_bands'])} SH bands of transfer, the sky asks for "
                        f"{spec.bands}; re-bake, or lower SH Bands")
    world = sky_world.sky_world_image(spec, cache_dir=cache_dir)  # computed before anything changes
    if spec.sun_light:
        ob, _ = sky_sun.sun_object(scene, create=True)
        sky_sun.drive_sun(ob, spec, cache_dir=cache_dir)
        scene.zenith.sky.sun_object = ob
    if relit:
        store_spec(scene, spec)
        update_sky_time(scene, spec, cache_dir)
    sky_world.set_world_background(scene, sky_world.write_sky_exr(world_path, world))
    return relit


@bpy.app.handlers.persistent
def _on_frame_change(scene, *args):
    if SKY_KEY not in scene or bpy.data.node_groups.get(sky_prt.GROUP_NAME) is None:
        return
    screen = getattr(bpy.context, "screen", None)
    playing = bool(getattr(screen, "is_animation_playing", False))
    try:
        # Renders and scrubbing move the World too; viewport playback only the PRT and the sun.
        update_sky_time(scene, world=not playing)
    except (BakeError, RuntimeError, AttributeError) as error:  # a bad spec or locked data must not
        # break playback or a render
        print(f"zenith: sky not updated: {error}", file=sys.stderr)


def register_time_handler() -> None:
    """Relight the sky on every frame change (playback, scrubbing, rendering)."""
    handlers = bpy.app.handlers.frame_change_post
    if not any(getattr(h, "__name__", "") == _on_frame_change.__name__ and getattr(h, "__module__", "") == __name__
               for h in handlers):
        handlers.append(_on_frame_change)


def unregister_time_handler() -> None:
    handlers = bpy.app.handlers.frame_change_post
    for h in list(handlers):
        if getattr(h, "__name__", "") == _on_frame_change.__name__ and getattr(h, "__module__", "") == __name__:
            handlers.remove(h)
