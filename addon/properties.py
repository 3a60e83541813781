"""Zenith's settings on Scene, Object and Light."""

import math

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty,
                       PointerProperty, StringProperty)

from ..kernels import atmosphere as atmosphere_model
from ..kernels import skylight

# The preset menu: one line per preset, what it trades in rays and photons (tests/test_quality.py
# checks them against the presets). Measured times and errors: docs/benchmarks.md (bench/tradeoff.py).
PRESETS = (
    ("draft", "Draft", "Fastest, noisiest: 32 shadow and 64 emissive rays, a sun shadow map where it costs less "
     "than rays, 128 gather rays, 100k photons where the bounces need them"),
    ("preview", "Preview", "Between the two: 64 shadow and 128 emissive rays, 160 gather rays, 300k photons where "
     "the bounces need them"),
    ("production", "Production", "Slowest, least noise: 96 shadow and 192 emissive rays, 256 gather rays, 500k "
     "photons where the bounces need them"),
)


# The Advanced subpanel's knobs: (property, BakeSettings field) and where a preset keeps them.
QUALITY_KNOBS = ("shadow_samples", "emissive_samples", "sky_rays", "photons", "cut_threshold",
                 "texels_per_cluster", "gather_rays")


# What a setting's change does lives in the modules above this one (lightmap materials, the
# sky's relighting, presets); addon/__init__ hands them in at register time as
# ON_CHANGE[property name] = function(owner, context), so this module imports none of them.
ON_CHANGE = {}


def _changed(self, context, name):
    function = ON_CHANGE.get(name)
    if function is not None:
        function(self, context)


def _custom_quality_changed(self, context):
    _changed(self, context, "custom_quality")


def _show_baked_changed(self, context):
    _changed(self, context, "show_baked")


def _time_changed(self, context):
    _changed(self, context, "time_of_day")


def _atmosphere_preset_changed(self, context):
    _changed(self, context, "atmosphere")


# The Sky panel's atmosphere parameters: (property, AtmosphereParameters field, factor) with
# property = field x factor. Coefficients show per megametre (1e-6 / m), angles in radians.
PER_MM = 1e6
ATMOSPHERE_PROPERTIES = (
    ("bottom_radius", "bottom_radius", 1.0), ("top_radius", "top_radius", 1.0),
    ("solar_irradiance", "solar_irradiance", 1.0), ("sun_angular_radius", "sun_angular_radius", 1.0),
    ("rayleigh_scattering", "rayleigh_scattering", PER_MM), ("rayleigh_scale_height", "rayleigh_scale_height", 1.0),
    ("mie_extinction", "mie_extinction", PER_MM), ("mie_albedo", "mie_single_scattering_albedo", 1.0),
    ("mie_scale_height", "mie_scale_height", 1.0), ("mie_g", "mie_g", 1.0),
    ("ozone_absorption", "ozone_absorption", PER_MM), ("ozone_center", "ozone_center", 1.0),
    ("ozone_half_width", "ozone_half_width", 1.0), ("ground_albedo", "ground_albedo", 1.0),
    ("scattering_orders", "scattering_orders", 1),
)


def _sun_light_poll(self, ob):
    return ob.type == "LIGHT" and ob.data.type == "SUN"


def _earth(field):
    return getattr(atmosphere_model.PRESETS["earth"], field)


class ZenithSkySettings(bpy.types.PropertyGroup):
    """The sky of the bake (Render Properties > Zenith Lightmaps > Sky); kernels.skylight.SkySpec
    is built from these by addon.sky_settings.spec_from_scene."""

    mode: EnumProperty(name="Sky", default="NONE",
                       items=(("NONE", "None", "No sky light"),
                              ("ATMOSPHERE", "Atmosphere", "Precomputed atmospheric scattering (Bruneton & Neyret)"),
                              ("CIE", "CIE Sky", "A CIE standard general sky, level and colour from the atmosphere")))
    cie_type: IntProperty(name="CIE Type", description="CIE S 011 standard general sky: 1 overcast .. "
                          "12 clear .. 15 turbid with the sun", default=12, min=1, max=15)
    sun_from: EnumProperty(name="Sun From", default="ANGLES",
                           items=(("ANGLES", "Elevation and Azimuth", "The sun's direction in degrees"),
                                  ("PLACE", "Place and Time", "Latitude, longitude, date and the Time of Day")))
    sun_elevation: FloatProperty(name="Sun Elevation", subtype="ANGLE", default=math.radians(45.0),
                                 min=-math.pi / 2, max=math.pi / 2)
    sun_azimuth: FloatProperty(name="Sun Azimuth", description="Compass azimuth, clockwise from north (+Y)",
                               subtype="ANGLE", default=math.radians(180.0), min=0.0, max=2.0 * math.pi)
    latitude: FloatProperty(name="Latitude", description="Degrees north", default=48.85, min=-90.0, max=90.0)
    longitude: FloatProperty(name="Longitude", description="Degrees east", default=2.35, min=-180.0, max=360.0)
    timezone: FloatProperty(name="Time Zone", description="Hours east of Greenwich", default=2.0,
                            min=-14.0, max=14.0)
    year: IntProperty(name="Year", default=2024, min=1, max=9999)
    month: IntProperty(name="Month", default=6, min=1, max=12)
    day: IntProperty(name="Day", default=21, min=1, max=31)
    strength: FloatProperty(name="Strength", description="Multiplies the sky's radiance", default=1.0, min=0.0,
                            soft_max=10.0)
    bands: IntProperty(name="SH Bands", description="Spherical-harmonic bands of the sky light",
                       default=3, min=1, max=skylight.MAX_BANDS)
    degree: IntProperty(name="Fit Degree", description="Polynomial degree of the time-of-day fit",
                        default=12, min=1, max=32)
    window: EnumProperty(name="SH Window", default="NONE",
                         items=(("NONE", "None", "No windowing"), ("HANN", "Hann", "Hann window against ringing"),
                                ("LANCZOS", "Lanczos", "Lanczos sigma factors against ringing")))
    prt: BoolProperty(name="Relightable (PRT)", description="Store transfer pages so the Time of Day relights "
                      "the sky light without a re-bake", default=False)
    interreflection: BoolProperty(name="Sky Bounce", description="One diffuse bounce of sky light in the "
                                  "transfer (on by itself when the bake has bounces)", default=False)
    sun_light: BoolProperty(name="Drive Sun Light", description="The sun light takes the atmosphere's sun: "
                            "direction, colour and irradiance through the air", default=False)
    sun_object: PointerProperty(name="Sun Light", type=bpy.types.Object, poll=_sun_light_poll,
                                description="The sun light the sky drives (empty: the scene's only sun, "
                                "or a new 'Zenith Sun')")
    altitude: FloatProperty(name="Altitude", description="Viewer height above the ground", subtype="DISTANCE",
                            default=0.0, min=0.0, soft_max=1e5)
    table_sizes: EnumProperty(name="Tables", default="PRESET",
                              items=(("PRESET", "From Preset", "The bake preset's atmosphere tables"),)
                              + tuple((k, k.title(), f"Atmosphere table sizes '{k}'")
                                      for k in atmosphere_model.TABLE_PRESETS))
    atmosphere: EnumProperty(name="Atmosphere", default="earth", update=_atmosphere_preset_changed,
                             description="Load a preset's parameters into the fields below",
                             items=tuple((k, k.title(), f"The '{k}' atmosphere") for k in atmosphere_model.PRESETS))
    bottom_radius: FloatProperty(name="Planet Radius", subtype="DISTANCE", default=_earth("bottom_radius"),
                                 min=1.0, soft_max=1e8)
    top_radius: FloatProperty(name="Atmosphere Top", description="Radius of the atmosphere's top",
                              subtype="DISTANCE", default=_earth("top_radius"), min=1.0, soft_max=1e8)
    solar_irradiance: FloatVectorProperty(name="Solar Irradiance", description="Top-of-atmosphere, W/m^2/nm "
                                          "at 680, 550, 440 nm", size=3, default=_earth("solar_irradiance"),
                                          min=0.0, soft_max=10.0)
    sun_angular_radius: FloatProperty(name="Sun Radius", subtype="ANGLE", default=_earth("sun_angular_radius"),
                                      min=1e-5, max=0.49, precision=4)
    rayleigh_scattering: FloatVectorProperty(name="Rayleigh Scattering", description="Per megametre (1e-6/m)",
                                             size=3, precision=3, min=0.0, soft_max=100.0,
                                             default=tuple(x * PER_MM for x in _earth("rayleigh_scattering")))
    rayleigh_scale_height: FloatProperty(name="Rayleigh Scale Height", subtype="DISTANCE",
                                         default=_earth("rayleigh_scale_height"), min=1.0, soft_max=1e5)
    mie_extinction: FloatVectorProperty(name="Mie Extinction", description="Per megametre (1e-6/m)", size=3,
                                        precision=3, min=0.0, soft_max=100.0,
                                        default=tuple(x * PER_MM for x in _earth("mie_extinction")))
    mie_albedo: FloatVectorProperty(name="Mie Albedo", description="Single-scattering albedo of the aerosol",
                                    size=3, min=0.0, max=1.0, default=_earth("mie_single_scattering_albedo"))
    mie_scale_height: FloatProperty(name="Mie Scale Height", subtype="DISTANCE", default=_earth("mie_scale_height"),
                                    min=1.0, soft_max=1e5)
    mie_g: FloatProperty(name="Mie g", description="Cornette-Shanks asymmetry", default=_earth("mie_g"),
                         min=-0.999, max=0.999)
    ozone_absorption: FloatVectorProperty(name="Ozone Absorption", description="Per megametre (1e-6/m) at the "
                                          "layer's peak", size=3, precision=3, min=0.0, soft_max=100.0,
                                          default=tuple(x * PER_MM for x in _earth("ozone_absorption")))
    ozone_center: FloatProperty(name="Ozone Altitude", subtype="DISTANCE", default=_earth("ozone_center"),
                                min=0.0, soft_max=1e5)
    ozone_half_width: FloatProperty(name="Ozone Half Width", subtype="DISTANCE", default=_earth("ozone_half_width"),
                                    min=1.0, soft_max=1e5)
    ground_albedo: FloatVectorProperty(name="Ground Albedo", subtype="COLOR", size=3, min=0.0, max=1.0,
                                       default=_earth("ground_albedo"))
    scattering_orders: IntProperty(name="Scattering Orders", default=_earth("scattering_orders"), min=1, max=32)
    twilight_limit: FloatProperty(name="Twilight Limit", description="Below this sun elevation the sky is night",
                                  subtype="ANGLE", default=math.asin(_earth("mu_s_min")),
                                  min=-math.pi / 2, max=math.radians(30.0))


class Properties(bpy.types.PropertyGroup):
    """A property group that hangs itself off ``type`` as ``zenith``."""

    type = None

    @classmethod
    def register(cls):
        cls.type.zenith = PointerProperty(type=cls, name="Zenith")

    @classmethod
    def unregister(cls):
        del cls.type.zenith


class ZenithSceneSettings(Properties):
    type = bpy.types.Scene

    preset: EnumProperty(name="Preset", items=PRESETS, default="preview")
    target_error: FloatProperty(
        name="Target Error", default=0.0, min=0.0, max=1.0, subtype="FACTOR", precision=3,
        description="Stop refining once the bake's own estimate of its error (relative to converged) is at "
                    "most this; 0: refine up to the preset")
    time_budget: FloatProperty(
        name="Time Budget", default=0.0, min=0.0, unit="TIME_ABSOLUTE",
        description="Stop refining before a level that would end past this many seconds; 0: no budget")
    texel_density: FloatProperty(name="Texel Density", description="Lightmap texels per metre",
                                 default=10.0, min=0.01, soft_max=256.0)
    page_size: IntProperty(name="Page Size", description="Largest lightmap page, texels per side",
                           default=1024, min=16, max=16384)
    padding: IntProperty(name="Padding", description="Texels between charts", default=2, min=0, max=64)
    output_dir: StringProperty(name="Output", description="Folder for lightmap EXR files",
                               default="//lightmaps/", subtype="DIR_PATH")
    uv_name: StringProperty(name="UV Map", description="Name of the lightmap UV map", default="Lightmap")
    sun_shadows: EnumProperty(
        name="Sun Shadows", default="PRESET",
        items=(("PRESET", "From Preset", "Draft: Auto; the other presets: Rays"),
               ("AUTO", "Auto", "An EVSM 4 shadow map where it costs less than the sun's shadow rays "
                "(texels x rays above twice the map's texels), rays otherwise"),
               ("RAYS", "Rays", "Exact ray-traced sun shadows"),
               ("PCF", "PCF", "Percentage-closer filtering, rotated Poisson disk"),
               ("VSM", "VSM", "Variance shadow map"),
               ("ESM", "ESM", "Exponential shadow map"),
               ("ESM-LOG", "ESM (log space)", "Exponential shadow map filtered in log space"),
               ("EVSM2", "EVSM 2", "Exponential variance shadow map, positive warp"),
               ("EVSM4", "EVSM 4", "Exponential variance shadow map, both warps")))
    bounces: IntProperty(name="Bounces", description="Diffuse bounces of indirect light; 0: direct light only",
                         default=0, min=0, max=64)
    bounce_source: EnumProperty(
        name="Bounce Light", default="AUTO",
        items=(("AUTO", "Auto", "Where every surface that reflects light is baked, bounces 2 and up come from "
                "earlier gather passes over the lightmap (no photons); photons otherwise"),
               ("PHOTONS", "Photons", "Bounces 2 and up from the photon map and its illumination cut")))
    show_baked: BoolProperty(name="Show Baked Light",
                             description="Materials show albedo x lightmap instead of live lighting",
                             default=True, update=_show_baked_changed)
    gltf_encoding: EnumProperty(
        name="glTF Lightmaps", default="hdr",
        description="How File > Export > glTF 2.0 stores the lightmap pages (MOZ_lightmap)",
        items=(("hdr", "HDR", "Radiance RGBE, full range (three.js reads it), with an sRGB texture for other clients"),
               ("rgbm", "RGBM", "RGBM PNG: full range in 8 bits per channel, decoded with the range in extras"),
               ("srgb", "sRGB", "Plain sRGB PNG scaled by the page's maximum: any client, darks less precise")))
    time_of_day: FloatProperty(name="Time of Day", description="Local solar-clock hours for the PRT sky "
                               "(animatable: scrubbing relights the sky light without a re-bake)",
                               default=12.0, min=0.0, max=24.0, update=_time_changed)
    last_report: StringProperty(name="Last Bake", default="")
    custom_quality: BoolProperty(name="Custom Quality", description="Use the values below instead of the "
                                 "preset's (they start as the preset's)", default=False,
                                 update=_custom_quality_changed)
    shadow_samples: IntProperty(name="Shadow Rays", description="Rays per texel for soft and area lights",
                                default=64, min=1, soft_max=1024)
    emissive_samples: IntProperty(name="Emissive Rays", description="Rays per texel towards emissive meshes",
                                  default=128, min=1, soft_max=1024)
    sky_rays: IntProperty(name="Sky Rays", description="Hemisphere rays per texel for sky light", default=64,
                          min=1, soft_max=4096)
    photons: IntProperty(name="Photons", description="Photons traced for indirect light where its bounces "
                         "come from photons (Bounce Light)", default=300_000,
                         min=1, soft_max=10_000_000)
    cut_threshold: FloatProperty(name="Cut Threshold", description="Relative error the illumination cut "
                                 "accepts per node; 0 is the full photon estimate", default=0.2, min=0.0,
                                 max=10.0)
    texels_per_cluster: IntProperty(name="Texels per Cluster", description="Texels per shading-point "
                                    "cluster seed of the final gather (fewer: more gathers, finer indirect "
                                    "light)",
                                    default=12, min=1, soft_max=10_000)
    gather_rays: IntProperty(name="Gather Rays", description="Cosine-distributed rays per gather", default=160,
                             min=1, soft_max=4096)
    sky: PointerProperty(type=ZenithSkySettings, name="Sky")


class ZenithObjectSettings(Properties):
    type = bpy.types.Object

    include: BoolProperty(name="Bake", description="Give this object a lightmap", default=True)
    shadows_only: BoolProperty(name="Casts Shadows Only",
                               description="Blocks light but gets no lightmap", default=False)
    resolution_scale: FloatProperty(name="Resolution Scale",
                                    description="Multiplies the scene's texel density",
                                    default=1.0, min=0.01, max=64.0)


class ZenithLightSettings(Properties):
    type = bpy.types.Light

    shadow_samples: FloatProperty(name="Shadow Samples",
                                  description="Multiplies the preset's shadow rays for this light",
                                  default=1.0, min=0.0625, max=64.0)


classes = (ZenithSkySettings, ZenithSceneSettings, ZenithObjectSettings, ZenithLightSettings)
register, unregister = bpy.utils.register_classes_factory(classes)
