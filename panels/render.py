"""The Zenith panel in Render Properties (with its Sky and Atmosphere subpanels), and the
Object and Light panels."""

import bpy

from ..addon.properties import QUALITY_KNOBS


def _props(layout, owner, names):
    for name in names:
        layout.prop(owner, name)


class _Properties:
    """Where every Zenith panel lives: the Properties editor (bl_context set per panel)."""

    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"


class ZENITH_PT_render(_Properties, bpy.types.Panel):
    bl_label = "Zenith Lightmaps"
    bl_context = "render"

    def draw(self, context):
        props = context.scene.zenith
        layout = self.layout
        layout.use_property_split = True
        _props(layout, props, ("preset", "target_error", "time_budget", "texel_density", "page_size", "padding",
                               "bounces", "bounce_source", "sun_shadows", "uv_name", "output_dir", "show_baked",
                               "gltf_encoding"))
        row = layout.row(align=True)
        row.operator("zenith.bake", icon="RENDER_STILL")
        row.operator("zenith.unwrap", icon="UV")
        row.operator("zenith.clear", icon="TRASH")
        row = layout.row(align=True)
        row.operator("zenith.shadow_preview", icon="LIGHT_SUN")
        row.operator("zenith.farm_job", icon="NETWORK_DRIVE")
        if props.last_report:
            layout.label(text=props.last_report, icon="INFO")


class ZENITH_PT_quality(_Properties, bpy.types.Panel):
    bl_label = "Advanced Quality"
    bl_context = "render"
    bl_parent_id = "ZENITH_PT_render"
    bl_options = {"DEFAULT_CLOSED"}

    def draw_header(self, context):
        self.layout.prop(context.scene.zenith, "custom_quality", text="")

    def draw(self, context):
        props = context.scene.zenith
        layout = self.layout
        layout.use_property_split = True
        layout.enabled = props.custom_quality
        _props(layout, props, QUALITY_KNOBS)


class ZENITH_PT_sky(_Properties, bpy.types.Panel):
    bl_label = "Sky"
    bl_context = "render"
    bl_parent_id = "ZENITH_PT_render"

    def draw(self, context):
        scene = context.scene
        sky = scene.zenith.sky
        layout = self.layout
        layout.use_property_split = True
        layout.prop(sky, "mode")
        if sky.mode == "NONE":
            return
        if sky.mode == "CIE":
            layout.prop(sky, "cie_type")
        layout.prop(sky, "sun_from")
        col = layout.column(align=True)
        if sky.sun_from == "ANGLES":
            _props(col, sky, ("sun_elevation", "sun_azimuth"))
        else:
            _props(col, sky, ("latitude", "longitude", "timezone"))
            _props(layout.row(align=True), sky, ("year", "month", "day"))
        layout.prop(scene.zenith, "time_of_day")
        _props(layout, sky, ("strength", "altitude", "sun_light"))
        if sky.sun_light:
            layout.prop(sky, "sun_object")
        _props(layout.column(heading="Light"), sky, ("prt", "interreflection"))
        _props(layout, sky, ("bands", "degree", "window", "table_sizes"))
        layout.operator("zenith.update_sky", icon="WORLD")


class ZENITH_PT_sky_atmosphere(_Properties, bpy.types.Panel):
    bl_label = "Atmosphere"
    bl_context = "render"
    bl_parent_id = "ZENITH_PT_sky"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        return context.scene.zenith.sky.mode != "NONE"

    def draw(self, context):
        sky = context.scene.zenith.sky
        layout = self.layout
        layout.use_property_split = True
        layout.prop(sky, "atmosphere", text="Preset")
        for group in (("bottom_radius", "top_radius"),
                      ("rayleigh_scattering", "rayleigh_scale_height"),
                      ("mie_extinction", "mie_albedo", "mie_scale_height", "mie_g"),
                      ("ozone_absorption", "ozone_center", "ozone_half_width"),
                      ("ground_albedo", "solar_irradiance", "sun_angular_radius", "scattering_orders",
                       "twilight_limit")):
            _props(layout.column(align=True), sky, group)


class ZENITH_PT_object(_Properties, bpy.types.Panel):
    bl_label = "Zenith Lightmap"
    bl_context = "object"

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type == "MESH"

    def draw(self, context):
        props = context.object.zenith
        layout = self.layout
        layout.use_property_split = True
        layout.prop(props, "include")
        layout.prop(props, "shadows_only")
        layout.prop(props, "resolution_scale")


class ZENITH_PT_light(_Properties, bpy.types.Panel):
    bl_label = "Zenith"
    bl_context = "data"

    @classmethod
    def poll(cls, context):
        return context.light is not None

    def draw(self, context):
        self.layout.use_property_split = True
        self.layout.prop(context.light.zenith, "shadow_samples")


classes = (ZENITH_PT_render, ZENITH_PT_quality, ZENITH_PT_sky, ZENITH_PT_sky_atmosphere, ZENITH_PT_object, ZENITH_PT_light)
register, unregister = bpy.utils.register_classes_factory(classes)
