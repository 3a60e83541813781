"""The Sky panel's settings (scene.zenith.sky) as a kernels.skylight.SkySpec and back."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..kernels import atmosphere as atmosphere_model
from ..kernels import skylight
from .properties import ATMOSPHERE_PROPERTIES


def write_atmosphere(props, values: dict) -> None:
    """Set the Sky panel's atmosphere fields from AtmosphereParameters values (field -> value, in
    the model's units; fields not given, or not in the panel, are left alone)."""
    for prop, field, factor in ATMOSPHERE_PROPERTIES:
        if field in values:
            value = values[field]
            setattr(props, prop, tuple(v * factor for v in value) if isinstance(value, tuple) else value * factor)
    if "mu_s_min" in values:
        props.twilight_limit = math.asin(max(-1.0, min(1.0, values["mu_s_min"])))


def read_atmosphere(props) -> dict:
    """The Sky panel's atmosphere fields as AtmosphereParameters values (field -> value)."""
    out = {}
    for prop, field, factor in ATMOSPHERE_PROPERTIES:
        value = getattr(props, prop)
        out[field] = tuple(v / factor for v in value) if hasattr(value, "__len__") else value / factor
    out["mu_s_min"] = math.sin(props.twilight_limit)
    return out


def load_atmosphere_preset(props, name: str) -> None:
    """Copy preset `name`'s parameters into the Sky panel's atmosphere fields."""
    write_atmosphere(props, dataclasses.asdict(atmosphere_model.PRESETS[name]))


def _atmosphere_overrides(props) -> dict:
    """Fields of the panel's atmosphere that differ from its preset (float32 storage: 1e-5)."""
    preset = atmosphere_model.PRESETS[props.atmosphere]
    out = {}
    for field, value in read_atmosphere(props).items():
        if field == "mu_s_min":
            same = math.isclose(value, preset.mu_s_min, rel_tol=1e-5, abs_tol=1e-7)
        else:
            same = np.allclose(value, getattr(preset, field), rtol=1e-5, atol=0.0)
        if not same:
            out[field] = value
    return out


def spec_from_scene(scene, preset: str | None = None):
    """The SkySpec the scene's Sky panel describes, or None for sky 'None'. Sun from place
    and time: the date, the place and the scene's Time of Day. Tables 'From Preset': those of
    the bake preset (default the scene's)."""
    p = scene.zenith.sky
    if p.mode == "NONE":
        return None
    tables = p.table_sizes if p.table_sizes != "PRESET" else (preset or scene.zenith.preset)
    fields = dict(kind=p.mode.lower(), cie_type=p.cie_type, atmosphere=p.atmosphere, table_sizes=tables,
                  altitude=p.altitude, bands=p.bands, degree=p.degree, window=p.window.lower(),
                  strength=p.strength, prt=p.prt, interreflection=p.interreflection, sun_light=p.sun_light,
                  atmosphere_overrides=_atmosphere_overrides(p))
    if p.sun_from == "PLACE":
        date = f"{p.year:04d}-{p.month:02d}-{p.day:02d} 12:00"
        spec = skylight.SkySpec.from_time(p.latitude, p.longitude, date, p.timezone, **fields)
        return spec.at_time(scene.zenith.time_of_day)
    return skylight.SkySpec(sun_elevation_deg=math.degrees(p.sun_elevation),
                             sun_azimuth_deg=math.degrees(p.sun_azimuth), **fields)


def spec_to_scene(scene, spec) -> None:
    """Show spec in the Sky panel (after a bake, so the panel says what was baked); None: 'None'."""
    p = scene.zenith.sky
    if spec is None or spec.kind == "uniform":
        p.mode = "NONE"
        return
    p.mode = spec.kind.upper()
    p.cie_type = spec.cie_type
    p.atmosphere = spec.atmosphere  # loads the preset's parameters; the overrides go on top
    write_atmosphere(p, dict(spec.atmosphere_overrides))
    if p.table_sizes != "PRESET" or spec.table_sizes != scene.zenith.preset:
        p.table_sizes = spec.table_sizes  # 'From Preset' stays while it says the same
    p.altitude, p.bands, p.degree = spec.altitude, spec.bands, spec.degree
    p.window, p.strength, p.prt = spec.window.upper(), spec.strength, spec.prt
    p.interreflection, p.sun_light = spec.interreflection, spec.sun_light
    if spec.latitude is not None and spec.date is not None:
        p.sun_from = "PLACE"
        p.latitude, p.longitude, p.timezone = spec.latitude, spec.longitude, spec.timezone_hours
        p.year, p.month, p.day = (int(x) for x in spec.date.split("-"))
    else:
        p.sun_from = "ANGLES"
        p.sun_elevation = math.radians(spec.sun_elevation_deg)
        p.sun_azimuth = math.radians(spec.sun_azimuth_deg)
