"""What a viewer sees: a baked scene rendered from fixed cameras, scored in pixels.

Three renders of the same cameras, all with Cycles:
- ``lightmap_views``: the scene through Zenith's materials alone (the Zenith Mix at 1,
  zero bounces), so every pixel is albedo x lightmap, bilinear filtering included;
- the same with Cycles' own Diffuse bake written into the lightmap's pages
  (``cycles_lightmap_pages``: margin 0, then extended over all charts at once, since
  Blender's per-object margin overwrites a neighbour's texels);
- ``truth_views``: a plain path trace of the scene (for diffuse-only materials it is
  albedo x E / pi, what a perfect lightmap shows).
``relative_rmse`` scores covered pixels; ``edge_pixels`` marks those within a few pixels of a
geometric edge (a break in the normal pass or a silhouette), where lines show.
"""

import math
import os

import bpy
import numpy as np

from kernels import post
from scenes import cycles_diffuse_bake, erode, object_texels

def add_cameras(views, lens=24.0):
    """Camera objects at ``views``: [(location, target), ...] in metres."""
    from mathutils import Vector

    cameras = []
    for k, (location, target) in enumerate(views):
        data = bpy.data.cameras.new(f"View {k}")
        data.lens = lens
        data.clip_start = 0.01
        ob = bpy.data.objects.new(f"View {k}", data)
        bpy.context.scene.collection.objects.link(ob)
        ob.location = location
        direction = Vector(target) - Vector(location)
        ob.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
        cameras.append(ob)
    return cameras


def _addon(name):
    """The installed extension's addon module `name` (tests), or the bench's loaded copy."""
    import importlib

    try:
        return importlib.import_module(f"bl_ext.user_default.zenith.addon.{name}")
    except ImportError:
        return importlib.import_module(f"zenith.addon.{name}")


def _read(path):
    """(H, W, 4) float32 pixels, rows from the top, of an EXR."""
    return _addon("exr").read_exr(path)[::-1]


def _normal_material():
    """Emission of the shading normal, mapped to [0, 1]: a normal pass (Blender 5.0's render
    writes only the combined pass of a scene without a compositor)."""
    mat = bpy.data.materials.get("View Normals")
    if mat is not None:
        return mat
    mat = bpy.data.materials.new("View Normals")
    mat.use_nodes = True
    tree = mat.node_tree
    tree.nodes.clear()
    geometry = tree.nodes.new("ShaderNodeNewGeometry")
    scale = tree.nodes.new("ShaderNodeVectorMath")
    scale.operation = "MULTIPLY_ADD"
    scale.inputs[1].default_value = (0.5, 0.5, 0.5)
    scale.inputs[2].default_value = (0.5, 0.5, 0.5)
    emission = tree.nodes.new("ShaderNodeEmission")
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(geometry.outputs["Normal"], scale.inputs[0])
    tree.links.new(scale.outputs[0], emission.inputs["Color"])
    tree.links.new(emission.outputs[0], output.inputs["Surface"])
    return mat


def _setup_cycles(samples, bounces, resolution):
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.cycles.seed = 0
    scene.cycles.sample_clamp_direct = scene.cycles.sample_clamp_indirect = 0.0
    scene.cycles.max_bounces = scene.cycles.diffuse_bounces = bounces
    scene.cycles.glossy_bounces = scene.cycles.transmission_bounces = 0
    scene.render.film_transparent = True
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    return scene


def render_views(cameras, folder, name, samples, bounces, resolution=(128, 96), normals=True):
    """Cycles renders of ``cameras``: a list of (rgba (H, W, 4), shading normal (H, W, 3)) float32,
    rows from the top.  Alpha is 1 where an object ``show_only`` scores is seen (a second,
    cheap render in which the others are holdouts gives it, and the normals); the main
    render keeps every surface as it is, so emitters still emit."""
    scene = _setup_cycles(samples, bounces, resolution)
    layer = bpy.context.view_layer
    out = []
    for k, camera in enumerate(cameras):
        scene.camera = camera
        scene.render.filepath = os.path.join(folder, f"{name}_{k}.exr")
        bpy.ops.render.render(write_still=True)
        rgba = _read(scene.render.filepath)
        scene.cycles.samples, scene.cycles.max_bounces = 4, 0
        layer.material_override = _normal_material()
        others = [ob for ob in scene.objects if ob.type in SURFACES and _scored and ob.name not in _scored]
        for ob in others:
            ob.is_holdout = True
        scene.render.filepath = os.path.join(folder, f"{name}_{k}_mask.exr")
        try:
            bpy.ops.render.render(write_still=True)
        finally:
            for ob in others:
                ob.is_holdout = False
            layer.material_override = None
            scene.cycles.samples, scene.cycles.max_bounces = samples, bounces
        mask = _read(scene.render.filepath)
        rgba[..., 3] = mask[..., 3]
        out.append((rgba, mask[..., :3] * 2 - 1 if normals else None))
    return out


SURFACES = ("MESH", "CURVE", "FONT", "SURFACE", "META")
_scored = set()  # names of the objects show_only scores (empty: every surface)


def show_only(objects):
    """Score only ``objects``: the others still hide what lies behind them, cast and emit light,
    but their pixels are left out (alpha 0); lights are hidden from camera rays."""
    _scored.clear()
    _scored.update(ob.name for ob in objects)
    for ob in bpy.context.scene.objects:
        if ob.type == "LIGHT":
            ob.visible_camera = False


def lightmap_views(cameras, folder, name="lightmap", samples=16, resolution=(128, 96), normals=True):
    """The baked scene through its lightmap alone (Zenith Mix at 1, zero bounces)."""
    bpy.context.scene.zenith.show_baked = True
    return render_views(cameras, folder, name, samples, 0, resolution, normals)


def truth_views(cameras, folder, samples, bounces, resolution=(128, 96)):
    """A plain path trace of the scene's own materials."""
    bpy.context.scene.zenith.show_baked = False
    return render_views(cameras, folder, "truth", samples, bounces, resolution)


def cycles_lightmap_pages(objects, uv_name, width, height, samples, bounces, direct_only, margin=4,
                          glossy_bounces=0):
    """Cycles' Diffuse bake (Color off) on the lightmap's own UVs, margin 0, then extended
    ``margin`` rings over all charts at once: (H, W, 3) float32, rows from the bottom."""
    bpy.context.scene.zenith.show_baked = False
    baked = cycles_diffuse_bake(objects, uv_name, width, height, samples=samples, direct_only=direct_only,
                                bounces=bounces, glossy_bounces=glossy_bounces)[..., :3]
    return extend_over_charts(baked, object_texels(objects, uv_name, width, height), margin)


def extend_over_charts(page, covered, margin=4):
    """A page Cycles baked with margin 0 (only ``covered`` (H, W) texels hold values), grown
    ``margin`` rings over all charts at once, as Zenith's gutters are: (H, W, 3) float32."""
    return post.dilate(np.where(covered[..., None], page, 0).astype(np.float32), covered, margin)[0]


def swap_lightmap_page(path, pixels):
    """Write ``pixels`` into the lightmap tile at ``path`` and reload the image; returns the old pixels."""
    exr = _addon("exr")
    old = exr.read_exr(path)
    new = old.copy()
    new[..., :3] = pixels
    exr.write_exr(path, new)
    bpy.data.images[_addon("writeback").IMAGE_NAME].reload()
    return old


def covered(views):
    """(H, W) bool per view: pixels whose alpha is one in every render given, and in their
    8 neighbours' too, so no pixel mixes in a little of an unscored emitter beside it (the
    renders' anti-aliasing differs: a lamp 300 times as bright as the room weighs in)."""
    return [erode(np.all([v[0][..., 3] > 0.999 for v in group], axis=0), 1) for group in zip(*views)]


def relative_rmse(ours, theirs, masks):
    """sqrt(mean((A - B)^2)) / mean(B) over the masked pixels of every view together, and per view."""
    per_view, diffs, refs = [], [], []
    for (a, _), (b, _), m in zip(ours, theirs, masks):
        d, r = a[..., :3][m] - b[..., :3][m], b[..., :3][m]
        per_view.append(float(np.sqrt(np.mean(d ** 2)) / max(r.mean(), 1e-30)))
        diffs.append(d)
        refs.append(r)
    d, r = np.concatenate(diffs), np.concatenate(refs)
    return float(np.sqrt(np.mean(d ** 2)) / max(r.mean(), 1e-30)), per_view


def edge_pixels(view, reach=2, cosine=math.cos(math.radians(20))):
    """(H, W) bool: pixels within ``reach`` pixels of a break in the normal pass (a box's edge,
    a wall's foot) or of the silhouette."""
    rgba, normal = view
    alpha = rgba[..., 3] > 0.5
    h, w = alpha.shape
    edge = np.zeros((h, w), bool)
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = normal[max(dy, 0):h, max(dx, 0):w + min(dx, 0)]
        b = normal[:h - dy, max(-dx, 0):w - max(dx, 0)]
        aa = alpha[max(dy, 0):h, max(dx, 0):w + min(dx, 0)]
        ba = alpha[:h - dy, max(-dx, 0):w - max(dx, 0)]
        brk = (np.einsum("ijk,ijk->ij", a, b) < cosine) | (aa != ba)
        edge[max(dy, 0):h, max(dx, 0):w + min(dx, 0)] |= brk
        edge[:h - dy, max(-dx, 0):w - max(dx, 0)] |= brk
    grown = edge.copy()
    for _ in range(reach):
        padded = np.pad(grown, 1)
        grown = np.any([padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1)],
                       axis=0)
    return grown & alpha


def edge_and_rest_error(ours, theirs, masks):
    """Relative RMSE over pixels near geometric edges and over the rest, both over mean(B) of all."""
    edge_d, rest_d, refs = [], [], []
    for (a, an), (b, bn), m in zip(ours, theirs, masks):
        near = edge_pixels((b, bn)) & m
        d = a[..., :3] - b[..., :3]
        edge_d.append(d[near])
        rest_d.append(d[m & ~near])
        refs.append(b[..., :3][m])
    mean = np.concatenate(refs).mean()
    return (float(np.sqrt(np.mean(np.concatenate(edge_d) ** 2)) / mean),
            float(np.sqrt(np.mean(np.concatenate(rest_d) ** 2)) / mean))
