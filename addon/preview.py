"""The EVSM sun-shadow preview: a prefiltered moment map and a node group that tests it.

Before a full bake, the viewport (Cycles or Eevee) shows sun light with a
prefiltered EVSM shadow (Lauritzen & McCool 2008) evaluated per shading point
from its world position: the moments are saved as an EXR with the light-space
projection, and the node group "Zenith EVSM Shadow" does the warp, the two
Chebyshev bounds and their minimum with math nodes.
"""

from __future__ import annotations

import json
import os

import bpy
import numpy as np

from ..kernels import shadowmap
from ..kernels.raytrace import Tracer
from ..kernels.scene import BakeError
from . import exr, snapshot, writeback

GROUP_NAME = "Zenith EVSM Shadow"
IMAGE_NAME = "Zenith EVSM Moments"
C_POS, C_NEG = 40.0, 5.0
MIN_VARIANCE = 1e-8


def first_sun(scene, view_layer):
    for ob in scene.objects:
        if ob.type == "LIGHT" and ob.data.type == "SUN" and ob.visible_get(view_layer=view_layer):
            return ob
    raise BakeError("the shadow preview needs a sun light in the scene")


def build_moments(context, resolution=2048, precision="fp32"):
    """(moments (H, W, 4) float32 prefiltered, light space, sun object) for the scene's sun."""
    scene, view_layer = context.scene, context.view_layer
    sun = first_sun(scene, view_layer)
    depsgraph = context.evaluated_depsgraph_get()
    meshes = [snapshot.evaluated_mesh(ob, depsgraph, "", False) for ob in scene.objects
              if ob.type == "MESH" and ob.visible_get(view_layer=view_layer)]
    meshes = [m for m in meshes if len(m.triangles)]
    if not meshes:
        raise BakeError("the shadow preview needs at least one visible mesh")
    base = np.cumsum([0] + [len(m.positions) for m in meshes[:-1]])
    tracer = Tracer(np.concatenate([m.positions for m in meshes]),
                    np.concatenate([m.triangles + b for m, b in zip(meshes, base)]))
    to_sun = np.array(sun.matrix_world.col[2].xyz, np.float64)
    space = shadowmap.fit_light_space(tracer.vertices.astype(np.float64), to_sun, resolution)
    depth = shadowmap.render_depth(space, lambda o, d: tracer.intersect(o, d)[0])
    moments = shadowmap.evsm_moments(depth, C_POS, C_NEG, precision, channels=4)
    moments = shadowmap.prefilter_map(np.asarray(moments, np.float32), "box", 1)
    return np.asarray(moments, np.float32), space, sun


def _math(tree, op, a, b=None, location=(0, 0)):
    node = tree.nodes.new("ShaderNodeMath")
    node.operation = op
    node.location = location
    for socket, value in zip(node.inputs, (a, b)):
        if value is None:
            continue
        if isinstance(value, (int, float)):
            socket.default_value = float(value)
        else:
            tree.links.new(value, socket)
    return node.outputs[0]


def _chebyshev(tree, mean, second, t, c, x0):
    """Visibility from one warp: 1 where t <= mean, else var / (var + (t - mean)^2)."""
    var = _math(tree, "SUBTRACT", second, _math(tree, "MULTIPLY", mean, mean, (x0, 0)), (x0 + 150, 0))
    # Minimum variance scaled by the warp's derivative (c * warp)^2.
    floor = _math(tree, "MULTIPLY", _math(tree, "MULTIPLY", t, t, (x0, -150)), MIN_VARIANCE * c * c, (x0 + 150, -150))
    var = _math(tree, "MAXIMUM", var, floor, (x0 + 300, 0))
    diff = _math(tree, "SUBTRACT", t, mean, (x0, 150))
    p = _math(tree, "DIVIDE", var, _math(tree, "ADD", var, _math(tree, "MULTIPLY", diff, diff, (x0 + 150, 150)),
                                        (x0 + 300, 150)), (x0 + 450, 0))
    lit = _math(tree, "LESS_THAN", diff, 1e-12, (x0 + 450, 150))
    return _math(tree, "MAXIMUM", p, lit, (x0 + 600, 0))


def node_group(image, projection: np.ndarray, normal_offset: float):
    """The node group (re)built for this moment image and world -> (u, v, depth01) projection.

    normal_offset: metres the shading point moves along its normal before the
    lookup (normal-offset shadows), so surfaces at grazing sun do not shadow
    themselves."""
    group = bpy.data.node_groups.get(GROUP_NAME)
    if group is None:
        group = bpy.data.node_groups.new(GROUP_NAME, "ShaderNodeTree")
        group.interface.new_socket("Visibility", in_out="OUTPUT", socket_type="NodeSocketFloat")
    group.nodes.clear()
    tree = group
    geometry = tree.nodes.new("ShaderNodeNewGeometry")
    geometry.location = (-1600, 0)
    push = tree.nodes.new("ShaderNodeVectorMath")
    push.operation = "MULTIPLY_ADD"
    push.location = (-1400, 0)
    tree.links.new(geometry.outputs["Normal"], push.inputs[0])
    push.inputs[1].default_value = (normal_offset,) * 3
    tree.links.new(geometry.outputs["Position"], push.inputs[2])
    coords = []
    for row in range(3):
        dot = tree.nodes.new("ShaderNodeVectorMath")
        dot.operation = "DOT_PRODUCT"
        dot.location = (-1200, -150 * row)
        dot.inputs[1].default_value = projection[row, :3].tolist()
        tree.links.new(push.outputs["Vector"], dot.inputs[0])
        coords.append(_math(tree, "ADD", dot.outputs["Value"], float(projection[row, 3]), (-1000, -150 * row)))
    combine = tree.nodes.new("ShaderNodeCombineXYZ")
    combine.location = (-800, 0)
    tree.links.new(coords[0], combine.inputs[0])
    tree.links.new(coords[1], combine.inputs[1])
    tex = tree.nodes.new("ShaderNodeTexImage")
    tex.image = image
    tex.interpolation = "Linear"
    tex.extension = "EXTEND"
    tex.location = (-600, 0)
    tree.links.new(combine.outputs[0], tex.inputs["Vector"])
    separate = tree.nodes.new("ShaderNodeSeparateColor")
    separate.location = (-400, 0)
    tree.links.new(tex.outputs["Color"], separate.inputs[0])
    # Receiver warp: x = 2 depth - 1, exp(c+ x) and -exp(-c- x).
    depth = _math(tree, "MINIMUM", _math(tree, "MAXIMUM", coords[2], 0.0, (-800, -300)), 1.0, (-650, -300))
    x = _math(tree, "MULTIPLY_ADD", depth, 2.0, (-500, -300))
    x.node.inputs[2].default_value = -1.0
    pos = _math(tree, "EXPONENT", _math(tree, "MULTIPLY", x, C_POS, (-350, -300)), None, (-200, -300))
    neg = _math(tree, "MULTIPLY", _math(tree, "EXPONENT", _math(tree, "MULTIPLY", x, -C_NEG, (-350, -450)),
                                        None, (-200, -450)), -1.0, (-50, -450))
    vis_pos = _chebyshev(tree, separate.outputs[0], separate.outputs[1], pos, C_POS, 0)
    vis_neg = _chebyshev(tree, separate.outputs[2], tex.outputs["Alpha"], neg, C_NEG, 0)
    result = _math(tree, "MINIMUM", vis_pos, vis_neg, (800, 0))
    out = tree.nodes.new("NodeGroupOutput")
    out.location = (1000, 0)
    tree.links.new(result, out.inputs[0])
    return group


def wire_preview(mat, group, sun) -> None:
    """Material shows albedo x sun E/pi x EVSM visibility (named "Zenith Preview ...")."""
    prefix = writeback.NODE_PREFIX + "Preview "
    tree = mat.node_tree
    nodes = tree.nodes
    output = writeback.material_output(tree)
    if output is None:
        return

    def build(nodes, links):
        shadow = nodes.new("ShaderNodeGroup")
        shadow.name = prefix + "Shadow"
        shadow.node_tree = group  # its output socket exists once the group is set
        geometry = nodes.new("ShaderNodeNewGeometry")
        geometry.name = prefix + "Geometry"
        facing = nodes.new("ShaderNodeVectorMath")
        facing.name = prefix + "Facing"
        facing.operation = "DOT_PRODUCT"
        clamp = nodes.new("ShaderNodeMath")
        clamp.name = prefix + "Cosine"
        clamp.operation = "MAXIMUM"
        clamp.inputs[1].default_value = 0.0
        light = nodes.new("ShaderNodeMath")
        light.name = prefix + "Light"
        light.operation = "MULTIPLY"
        tint = writeback.colour_multiply(nodes, "Preview Tint")
        colour = writeback.colour_multiply(nodes, "Preview Colour")
        emission = nodes.new("ShaderNodeEmission")
        emission.name = prefix + "Emission"
        links.new(geometry.outputs["Normal"], facing.inputs[0])
        links.new(facing.outputs["Value"], clamp.inputs[0])
        links.new(clamp.outputs[0], light.inputs[0])
        links.new(shadow.outputs[0], light.inputs[1])
        links.new(light.outputs[0], tint.inputs[6])
        links.new(tint.outputs[2], colour.inputs[7])
        links.new(colour.outputs[2], emission.inputs["Color"])
        return emission.outputs["Emission"], colour, (geometry, facing, clamp, shadow, light, tint, colour, emission)

    writeback.insert_zenith_mix(tree, "Preview Mix", build, output, row=-700.0)
    nodes[writeback.NODE_PREFIX + "Preview Shadow"].node_tree = group
    to_sun = np.array(sun.matrix_world.col[2].xyz, np.float64)
    nodes[writeback.NODE_PREFIX + "Preview Facing"].inputs[1].default_value = to_sun.tolist()
    # Emission of strength 1 and colour albedo x S cos / pi x visibility: the texel convention.
    nodes[writeback.NODE_PREFIX + "Preview Emission"].inputs["Strength"].default_value = 1.0
    tint = np.array(sun.data.color[:3]) * float(sun.data.energy) / np.pi
    nodes[writeback.NODE_PREFIX + "Preview Tint"].inputs[7].default_value = (*tint, 1.0)


def shadow_preview(context, folder: str, resolution=2048, precision="fp32") -> str:
    """Compute, save and wire the EVSM preview for every visible mesh's materials; returns the EXR path."""
    moments, space, sun = build_moments(context, resolution, precision)
    exr.check_output_folder(folder)
    stem = bpy.path.clean_name(context.scene.name) + "_evsm"
    path = os.path.join(folder, stem + ".exr")
    temp = path[:-4] + ".partial.exr"
    exr.write_exr(temp, moments, half=(precision == "fp16"))
    os.replace(temp, path)
    with open(os.path.join(folder, stem + ".json"), "w") as f:
        json.dump({"projection": space.projection.tolist(), "c_pos": C_POS, "c_neg": C_NEG}, f)
    old = bpy.data.images.get(IMAGE_NAME)
    image = bpy.data.images.load(path, check_existing=False)
    image.colorspace_settings.name = "Non-Color"
    image.alpha_mode = "CHANNEL_PACKED"
    if old is not None:
        old.user_remap(image)
        bpy.data.images.remove(old)
    image.name = IMAGE_NAME
    group = node_group(image, space.projection, 1.5 * space.texel_size)
    for ob in context.scene.objects:
        if ob.type != "MESH" or not ob.visible_get(view_layer=context.view_layer):
            continue
        writeback.ensure_material_slot(ob)
        for slot in ob.material_slots:
            if slot.material is not None and slot.material.node_tree is not None:
                wire_preview(slot.material, group, sun)
    return path


def clear_preview() -> None:
    group = bpy.data.node_groups.get(GROUP_NAME)
    if group is not None:
        bpy.data.node_groups.remove(group)
    image = bpy.data.images.get(IMAGE_NAME)
    if image is not None:
        bpy.data.images.remove(image)
