"""Lightmaps out, once: EXR pages, the lightmap image, UV maps and material nodes.

Pages are UDIM tiles of one image (tile 1001 + k holds page k, the Lightmap
UVs of an object on page k are shifted by k along U), so one Image Texture
node serves every object, and a material shared by several objects still
shows each object's own light.  Everything Zenith adds is named "Zenith ..."
and recorded so Clear can put the scene back exactly.
"""

from __future__ import annotations

import os

import bpy
import numpy as np

from ..kernels.scene import BakeError
from . import exr
from .snapshot import INSTANCE_OFFSET_KEY, INSTANCE_SCALE_KEY, OFFSET_KEY, SCALE_KEY

NODE_PREFIX = "Zenith "
IMAGE_NAME = "Zenith Lightmap"
DEFAULT_MATERIAL = "Zenith Default"
ORIGINAL_UV_KEY = "zenith_original_uv"
CREATED_UV_KEY = "zenith_created_uv"
PAGE_KEY = "zenith_page"
# Which objects show the baked light: those with LIGHTMAPPED_KEY 1 (a baked object, or the
# instancer of pieces baked in it), except objects with NO_LIGHTMAP_KEY 1 (instanced objects
# without a lightmap); the others show their own shader.
LIGHTMAPPED_KEY = "zenith_lightmapped"
NO_LIGHTMAP_KEY = "zenith_no_lightmap"
ADDED_SLOT_KEY = "zenith_added_slot"


def tile_path(folder: str, stem: str, page: int) -> str:
    return os.path.join(folder, f"{stem}.{1001 + page}.exr")


def write_pages(folder: str, stem: str, pages) -> list[str]:
    """Write every page as a UDIM tile, all or none: old lightmaps survive a failure."""
    finals = exr.write_all_or_none((tile_path(folder, stem, k), page, True) for k, page in enumerate(pages))
    exr.remove_tiles_from(lambda k: tile_path(folder, stem, k), len(pages))
    return finals


def load_lightmap_image(first_tile: str):
    """The one tiled lightmap image, loaded fresh from disk (replacing an earlier one in place)."""
    old = bpy.data.images.get(IMAGE_NAME)
    image = bpy.data.images.load(first_tile, check_existing=False)
    image.source = "TILED"
    image.colorspace_settings.name = "Non-Color"
    if old is not None:
        old.user_remap(image)
        bpy.data.images.remove(old)
    image.name = IMAGE_NAME
    return image


def write_uvs(ob, uv_name: str, uv: np.ndarray, loops: np.ndarray, page: int) -> None:
    """Put (T, 3, 2) page UVs into the object's lightmap UV map, shifted to UDIM tile ``page``.

    The user's own map is remembered the first time, so Clear restores it.
    """
    mesh = ob.data
    layer = mesh.uv_layers.get(uv_name)
    if layer is None:
        if len(mesh.uv_layers) >= 8:
            raise BakeError(f"{ob.name}: has 8 UV maps already; no room for {uv_name!r}")
        active = mesh.uv_layers.active_index
        layer = mesh.uv_layers.new(name=uv_name, do_init=False)
        mesh.uv_layers.active_index = max(active, 0)
        mesh[CREATED_UV_KEY] = uv_name
    elif CREATED_UV_KEY not in mesh and ORIGINAL_UV_KEY not in mesh:
        original = np.empty(len(mesh.loops) * 2, np.float32)
        layer.uv.foreach_get("vector", original)
        mesh[ORIGINAL_UV_KEY] = original.tolist()
    values = np.zeros((len(mesh.loops), 2), np.float32)
    values[loops.ravel()] = (uv + np.array([page, 0.0], np.float32)).reshape(-1, 2)
    layer.uv.foreach_set("vector", values.ravel())
    ob[PAGE_KEY] = page
    mesh.update()


def _transform_keys(instance: bool):
    return (INSTANCE_SCALE_KEY, INSTANCE_OFFSET_KEY) if instance else (SCALE_KEY, OFFSET_KEY)


def set_uv_transform(ob, scale, offset, instance: bool = False) -> None:
    """The object's lightmap UVs are its mesh's x ``scale`` + ``offset`` (2-vectors, UDIM U), or
    with ``instance`` its collection instance's pieces' are; the identity leaves no properties."""
    if np.allclose(scale, 1.0, rtol=0, atol=1e-9) and np.allclose(offset, 0.0, rtol=0, atol=1e-9):
        clear_uv_transform(ob, instance)
        return
    scale_key, offset_key = _transform_keys(instance)
    ob[scale_key] = [float(scale[0]) - 1.0, float(scale[1]) - 1.0, 0.0]
    ob[offset_key] = [float(offset[0]), float(offset[1]), 0.0]


def clear_uv_transform(ob, instance: bool = False) -> None:
    for key in _transform_keys(instance):
        ob.pop(key, None)


def mark_lightmapped(scene, lit, unlit) -> None:
    """Set which objects show the baked light (see LIGHTMAPPED_KEY), and clear every other mark
    in ``scene`` (another scene's bake keeps its own)."""
    lit_names, unlit_names = {ob.name_full for ob in lit}, {ob.name_full for ob in unlit}
    for ob in {o.name_full: o for o in [*scene_objects(scene), *lit, *unlit]}.values():
        for key, names in ((LIGHTMAPPED_KEY, lit_names), (NO_LIGHTMAP_KEY, unlit_names)):
            if ob.name_full in names:
                ob[key] = 1.0
            else:
                ob.pop(key, None)


UV_MODIFIER = "Zenith Lightmap UV"  # the Geometry Nodes modifier and its node group
UV_SOURCE_PREFIX = "Zenith UV "  # the helper meshes (outside every scene) that hold evaluated UVs


def _sampling_group(name: str, stores, domain: str):
    """The node group ``name`` (made once) that stores on the geometry it is given, for each
    (attribute, data type, domain) of ``stores``, the attribute its Source object's mesh holds on
    the ``domain`` element of the same index (Sample Index); its nodes are Read k and Store k."""
    tree = bpy.data.node_groups.get(name)
    if tree is not None:
        return tree
    tree = bpy.data.node_groups.new(name, "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Source", in_out="INPUT", socket_type="NodeSocketObject")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = tree.nodes, tree.links
    given, out = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    source, index = nodes.new("GeometryNodeObjectInfo"), nodes.new("GeometryNodeInputIndex")
    links.new(given.outputs[1], source.inputs["Object"])
    geometry = given.outputs[0]
    for k, (attribute, data_type, store_domain) in enumerate(stores):
        named, sample = nodes.new("GeometryNodeInputNamedAttribute"), nodes.new("GeometryNodeSampleIndex")
        store = nodes.new("GeometryNodeStoreNamedAttribute")
        named.name, store.name = f"Read {k}", f"Store {k}"
        named.data_type, sample.data_type, sample.domain = "FLOAT_VECTOR", "FLOAT_VECTOR", domain
        store.data_type, store.domain = data_type, store_domain
        named.inputs["Name"].default_value = store.inputs["Name"].default_value = attribute
        links.new(source.outputs["Geometry"], sample.inputs["Geometry"])
        links.new(named.outputs["Attribute"], sample.inputs["Value"])
        links.new(index.outputs["Index"], sample.inputs["Index"])
        links.new(geometry, store.inputs["Geometry"])
        links.new(sample.outputs["Value"], store.inputs["Value"])
        geometry = store.outputs["Geometry"]
    links.new(geometry, out.inputs[0])
    return tree


def _uv_node_group(uv_name: str):
    """The node group that copies, corner by corner, the UV map ``uv_name`` of its Source object's
    mesh onto the geometry it is given."""
    tree = _sampling_group(UV_MODIFIER, [(uv_name, "FLOAT2", "CORNER")], "CORNER")
    tree.nodes["Read 0"].inputs["Name"].default_value = uv_name
    tree.nodes["Store 0"].inputs["Name"].default_value = uv_name
    return tree


INSTANCE_MODIFIER = "Zenith Instance Lightmap"  # per geometry-nodes instance: scale, offset, lightmapped
INSTANCE_VALUES = (INSTANCE_SCALE_KEY, INSTANCE_OFFSET_KEY, LIGHTMAPPED_KEY)


def _helper_source(ob, modifier: str = UV_MODIFIER):
    """The helper object the Zenith modifier ``modifier`` of ``ob`` reads, or None."""
    md = ob.modifiers.get(modifier) if hasattr(ob, "modifiers") else None
    if md is None or md.node_group is None:
        return None
    return md[md.node_group.interface.items_tree["Source"].identifier]


def _attach(ob, modifier: str, group, helper):
    """The Zenith modifier ``modifier`` (node group ``group``) last in ``ob``'s stack, reading
    ``helper``; returns (the modifier was there, the helper it read) for ``_detach``."""
    md = ob.modifiers.get(modifier)
    before = (md is not None, _helper_source(ob, modifier))
    if md is None:
        md = ob.modifiers.new(modifier, "NODES")
    md.node_group = group
    md[group.interface.items_tree["Source"].identifier] = helper
    ob.modifiers.move(list(ob.modifiers).index(md), len(ob.modifiers) - 1)
    ob.update_tag()
    return before


def _detach(ob, modifier: str, before=(False, None)) -> None:
    """Undo ``_attach``: the earlier helper back, or no modifier where there was none."""
    helper = _helper_source(ob, modifier)
    md = ob.modifiers.get(modifier)
    existed, previous = before
    if not existed and md is not None:
        ob.modifiers.remove(md)
    elif md is not None:
        md[md.node_group.interface.items_tree["Source"].identifier] = previous
    _remove_helper(helper)
    ob.update_tag()


def write_evaluated_uvs(ob, depsgraph, uv_name: str, uv: np.ndarray, loops: np.ndarray, page: int):
    """Give ``ob``'s evaluated surface (a curve, text, or a mesh an Array copies) its lightmap UVs
    without touching its data: a helper mesh outside the scene, of the evaluated topology,
    holds them, and a Geometry Nodes modifier at the end of the stack copies them on.  Returns
    (the modifier was there, the helper it replaced), for ``restore_evaluated_uvs``."""
    mesh = bpy.data.meshes.new_from_object(ob.evaluated_get(depsgraph))
    values = np.zeros((len(mesh.loops), 2), np.float32)
    values[loops.ravel()] = (uv + np.array([page, 0.0], np.float32)).reshape(-1, 2)
    layer = mesh.uv_layers.get(uv_name) or mesh.uv_layers.new(name=uv_name)
    layer.uv.foreach_set("vector", values.ravel())
    before = _attach(ob, UV_MODIFIER, _uv_node_group(uv_name), bpy.data.objects.new(UV_SOURCE_PREFIX + ob.name, mesh))
    ob[PAGE_KEY] = page
    return before


def restore_evaluated_uvs(ob, before=(False, None)) -> None:
    """Undo write_evaluated_uvs (``before`` what it returned)."""
    _detach(ob, UV_MODIFIER, before)


def _instance_node_group():
    """The node group that stores, on each instance of its geometry, the INSTANCE_VALUES its
    Source object's mesh holds on the vertex of the instance's index."""
    return _sampling_group(INSTANCE_MODIFIER, [(name, "FLOAT_VECTOR", "INSTANCE") for name in INSTANCE_VALUES],
                           "POINT")


def write_instance_values(ob, values: dict):
    """Per geometry-nodes instance of ``ob`` with a lightmap (``values``: {instance index: (scale
    (2,), offset (2,))}), its lightmap scale and offset and a lightmapped mark, stored on the
    instance by a Geometry Nodes modifier at the end of ``ob``'s stack from a helper mesh (one
    vertex per instance index); the other instances get none (they show their own shader).
    Read by Attribute nodes of type Instancer, which look at an instance's attributes first."""
    count = max(values) + 1
    columns = {name: np.zeros((count, 3), np.float32) for name in INSTANCE_VALUES}
    for index, (scale, offset) in values.items():
        columns[INSTANCE_SCALE_KEY][index, :2] = np.asarray(scale) - 1.0
        columns[INSTANCE_OFFSET_KEY][index, :2] = offset
        columns[LIGHTMAPPED_KEY][index] = 1.0
    mesh = bpy.data.meshes.new(UV_SOURCE_PREFIX + ob.name + " instances")
    mesh.vertices.add(count)
    for name, column in columns.items():
        mesh.attributes.new(name, "FLOAT_VECTOR", "POINT").data.foreach_set("vector", column.ravel())
    helper = bpy.data.objects.new(UV_SOURCE_PREFIX + ob.name + " instances", mesh)
    return _attach(ob, INSTANCE_MODIFIER, _instance_node_group(), helper)


def restore_instance_values(ob, before=(False, None)) -> None:
    """Undo write_instance_values (``before`` what it returned)."""
    _detach(ob, INSTANCE_MODIFIER, before)


def forget_helper(previous) -> None:
    """After a bake has succeeded: a helper mesh it replaced (write_evaluated_uvs'
    or write_instance_values') goes."""
    _remove_helper(previous)


def _remove_helper(helper) -> None:
    if helper is not None and helper.name.startswith(UV_SOURCE_PREFIX):
        mesh = helper.data
        bpy.data.objects.remove(helper)
        if mesh.users == 0:
            bpy.data.meshes.remove(mesh)


def restore_uvs(ob) -> None:
    """Undo write_uvs: remove a map Zenith made, or put the user's values back."""
    mesh = ob.data
    if CREATED_UV_KEY in mesh:
        layer = mesh.uv_layers.get(mesh[CREATED_UV_KEY])
        if layer is not None:
            mesh.uv_layers.remove(layer)
        del mesh[CREATED_UV_KEY]
    if ORIGINAL_UV_KEY in mesh:
        name = ob.users_scene[0].zenith.uv_name if ob.users_scene else "Lightmap"
        layer = mesh.uv_layers.get(name)
        if layer is not None:
            layer.uv.foreach_set("vector", np.asarray(mesh[ORIGINAL_UV_KEY], np.float32))
        del mesh[ORIGINAL_UV_KEY]
    if PAGE_KEY in ob:
        del ob[PAGE_KEY]
    ob.pop(LIGHTMAPPED_KEY, None)
    clear_uv_transform(ob)
    mesh.update()


def material_output(tree):
    """The material's active Material Output node (else its first), or None."""
    output = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial" and n.is_active_output), None)
    if output is None:
        output = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"), None)
    return output


def _default_material():
    mat = bpy.data.materials.get(DEFAULT_MATERIAL)
    if mat is None:
        mat = bpy.data.materials.new(DEFAULT_MATERIAL)
        mat.use_nodes = True
    return mat


def ensure_material_slot(ob) -> None:
    """An object without any material gets Zenith's default one, so its light shows."""
    if any(slot.material for slot in ob.material_slots):
        return
    mat = _default_material()
    if len(ob.material_slots) == 0:
        ob.data.materials.append(mat)
        ob[ADDED_SLOT_KEY] = "added"
    else:
        ob.material_slots[0].material = mat
        ob[ADDED_SLOT_KEY] = "filled"  # the user's empty slot stays, empty again after Clear


def insert_zenith_mix(tree, name: str, build, output=None, row: float = -400.0):
    """The Mix Shader NODE_PREFIX + name in front of the material output, made once.

    Made: Output <- Mix(original shader, shader), the original link remembered on the mix
    (`original_shader` and `unwire_material` undo every such mix alike). build(nodes, links)
    makes the Zenith nodes and returns (shader socket, albedo colour-mix node, nodes in
    left-to-right order); the colour mix's A input gets the original's albedo. Returns the mix.
    """
    nodes, links = tree.nodes, tree.links
    mix = nodes.get(NODE_PREFIX + name)
    if mix is not None:
        return mix
    output = output or material_output(tree) or nodes.new("ShaderNodeOutputMaterial")
    surface = output.inputs["Surface"]
    original = surface.links[0].from_socket if surface.links else None
    mix = nodes.new("ShaderNodeMixShader")
    mix.name = mix.label = NODE_PREFIX + name
    mix["zenith_from_node"] = original.node.name if original else ""
    mix["zenith_from_socket"] = original.identifier if original else ""
    mix["zenith_output"] = output.name
    mix.inputs["Fac"].default_value = 1.0
    shader, albedo_mix, chain = build(nodes, links)
    x, y = output.location
    for k, node in enumerate((*chain, mix)):
        node.location = (x - 200 * (len(chain) + 1) + 200 * k, y + row)
    if original is not None:
        links.new(original, mix.inputs[1])
    links.new(shader, mix.inputs[2])
    links.new(mix.outputs["Shader"], surface)
    _wire_albedo(tree, albedo_mix, original)
    return mix


def colour_multiply(nodes, name: str):
    """A Mix node (RGBA, Multiply, factor 1) named NODE_PREFIX + name: A x B on inputs 6 and 7."""
    node = nodes.new("ShaderNodeMix")
    node.name = node.label = NODE_PREFIX + name
    node.data_type = "RGBA"
    node.blend_type = "MULTIPLY"
    node.inputs["Factor"].default_value = 1.0
    return node


def lightmap_uv(tree, uv_name: str):
    """The output socket of the object's lightmap UVs in ``tree``: the UV map ``uv_name`` x
    (1 + the object's SCALE_KEY) + its OFFSET_KEY, then likewise by its instancer's INSTANCE
    keys (which an object that is no instance does not have); the nodes are made once."""
    nodes, links = tree.nodes, tree.links
    uvnode = nodes.get(NODE_PREFIX + "UV")
    if uvnode is None:
        uvnode = nodes.new("ShaderNodeUVMap")
        uvnode.name = uvnode.label = NODE_PREFIX + "UV"
    uvnode.uv_map = uv_name
    moved = nodes.get(NODE_PREFIX + "Lightmap UV")
    if moved is not None:
        return moved.outputs["Vector"]
    uv, made = uvnode.outputs["UV"], []
    for stage, kind, (scale_key, offset_key) in (("Object", "OBJECT", (SCALE_KEY, OFFSET_KEY)),
                                                 ("Instance", "INSTANCER", (INSTANCE_SCALE_KEY, INSTANCE_OFFSET_KEY))):
        attributes = []
        for key in (scale_key, offset_key):
            node = nodes.new("ShaderNodeAttribute")
            node.name = node.label = NODE_PREFIX + key
            node.attribute_type, node.attribute_name = kind, key
            attributes.append(node)
        scaled = nodes.new("ShaderNodeVectorMath")
        scaled.name = scaled.label = NODE_PREFIX + f"Lightmap UV {stage} Scale"
        scaled.operation = "MULTIPLY_ADD"  # uv x delta + uv
        links.new(uv, scaled.inputs[0])
        links.new(attributes[0].outputs["Vector"], scaled.inputs[1])
        links.new(uv, scaled.inputs[2])
        moved = nodes.new("ShaderNodeVectorMath")
        moved.name = moved.label = NODE_PREFIX + f"Lightmap UV {stage}"
        moved.operation = "ADD"
        links.new(scaled.outputs["Vector"], moved.inputs[0])
        links.new(attributes[1].outputs["Vector"], moved.inputs[1])
        uv = moved.outputs["Vector"]
        made += [*attributes, scaled, moved]
    moved.name = moved.label = NODE_PREFIX + "Lightmap UV"
    x, y = uvnode.location
    for k, node in enumerate(made):
        node.location = (x + 40 * k, y - 160 - 40 * k)
    return uv


def wire_material(mat, image, uv_name: str, show_baked: bool) -> None:
    """Add (or update) the Zenith nodes: Output <- Mix(original, Emission(albedo x lightmap))."""

    def build(nodes, links):
        uvnode = nodes.new("ShaderNodeUVMap")
        uvnode.name = uvnode.label = NODE_PREFIX + "UV"
        tex = nodes.new("ShaderNodeTexImage")
        tex.name = NODE_PREFIX + "Lightmap"
        tex.label = IMAGE_NAME
        tex.interpolation = "Linear"
        multiply = colour_multiply(nodes, "Albedo x Light")
        emission = nodes.new("ShaderNodeEmission")
        emission.name = emission.label = NODE_PREFIX + "Emission"
        emission.inputs["Strength"].default_value = 1.0
        links.new(tex.outputs["Color"], multiply.inputs[7])
        links.new(multiply.outputs[2], emission.inputs["Color"])
        return emission.outputs["Emission"], multiply, (uvnode, tex, multiply, emission)

    tree = mat.node_tree
    mix = insert_zenith_mix(tree, "Mix", build)
    _gate_by_object(tree, mix)
    tex = tree.nodes[NODE_PREFIX + "Lightmap"]
    tree.links.new(lightmap_uv(tree, uv_name), tex.inputs["Vector"])
    tex.image = image
    mix.inputs["Fac"].default_value = 1.0 if show_baked else 0.0


def _gate_by_object(tree, mix) -> None:
    """Between the baked light and the mix: per object, the baked light where it has a lightmap
    (LIGHTMAPPED_KEY on it or its instancer, minus NO_LIGHTMAP_KEY on it), else the user's own
    shader, so an instance, curve or shadow-only object sharing the material shows its own."""
    nodes, links = tree.nodes, tree.links
    if nodes.get(NODE_PREFIX + "Lightmapped") is not None or not mix.inputs[2].links:
        return
    baked = mix.inputs[2].links[0].from_socket
    gate = nodes.new("ShaderNodeMixShader")
    gate.name = gate.label = NODE_PREFIX + "Lightmapped"
    flag = nodes.new("ShaderNodeAttribute")
    flag.name = flag.label = NODE_PREFIX + LIGHTMAPPED_KEY
    flag.attribute_type, flag.attribute_name = "INSTANCER", LIGHTMAPPED_KEY
    unlit = nodes.new("ShaderNodeAttribute")
    unlit.name = unlit.label = NODE_PREFIX + NO_LIGHTMAP_KEY
    unlit.attribute_type, unlit.attribute_name = "OBJECT", NO_LIGHTMAP_KEY
    shown = nodes.new("ShaderNodeMath")
    shown.name = shown.label = NODE_PREFIX + "Shows Lightmap"
    shown.operation, shown.use_clamp = "SUBTRACT", True  # lightmapped - no lightmap, in [0, 1]
    links.new(flag.outputs["Fac"], shown.inputs[0])
    links.new(unlit.outputs["Fac"], shown.inputs[1])
    links.new(shown.outputs["Value"], gate.inputs["Fac"])
    unlit.location, shown.location = (mix.location[0] - 200.0, mix.location[1] - 420.0), \
        (mix.location[0] - 100.0, mix.location[1] - 300.0)
    if mix.inputs[1].links:
        links.new(mix.inputs[1].links[0].from_socket, gate.inputs[1])
    links.new(baked, gate.inputs[2])
    links.new(gate.outputs["Shader"], mix.inputs[2])
    x, y = mix.location
    gate.location, flag.location = (x, y - 160.0), (x - 200.0, y - 260.0)


def _wire_albedo(tree, multiply, original):
    """Albedo is the Principled BSDF's Base Color (its link, or its value)."""
    colour_in = multiply.inputs[6]
    original = original_shader(original)
    bsdf = original.node if original is not None else None
    if bsdf is not None and bsdf.bl_idname == "ShaderNodeBsdfPrincipled":
        base = bsdf.inputs["Base Color"]
        if base.links:
            tree.links.new(base.links[0].from_socket, colour_in)
        else:
            colour_in.default_value = base.default_value
    elif bsdf is not None and bsdf.bl_idname == "ShaderNodeBsdfDiffuse":
        colour_in.default_value = bsdf.inputs["Color"].default_value
    else:
        colour_in.default_value = (0.8, 0.8, 0.8, 1.0)


def set_show_baked(show: bool) -> None:
    for mat in bpy.data.materials:
        if mat.node_tree and (mix := mat.node_tree.nodes.get(NODE_PREFIX + "Mix")):
            mix.inputs["Fac"].default_value = 1.0 if show else 0.0


def _zenith_mix(socket):
    node = socket.node if socket is not None else None
    if node is not None and node.name.startswith(NODE_PREFIX) and "zenith_from_node" in node:
        return node
    return None


def original_shader(socket):
    """The user's own shader output behind any Zenith mix nodes, or None."""
    while (mix := _zenith_mix(socket)) is not None:
        links = mix.inputs[1].links
        socket = links[0].from_socket if links else None
    return socket


def unwire_material(mat) -> None:
    """Remove every Zenith node and give the output its original link back."""
    tree = mat.node_tree
    if tree is None:
        return
    for output in [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]:
        surface = output.inputs["Surface"]
        linked = surface.links[0].from_socket if surface.links else None
        if _zenith_mix(linked) is None:
            continue
        original = original_shader(linked)
        if original is not None:
            tree.links.new(original, surface)
        else:
            tree.links.remove(surface.links[0])
    for node in [n for n in tree.nodes if n.name.startswith(NODE_PREFIX)]:
        tree.nodes.remove(node)


def _remove_default_material(ob) -> None:
    """Undo ensure_material_slot: empty the slot it filled, or remove the slot it added (the mesh's
    materials.clear(), since pop leaves the object's slot behind)."""
    mesh = ob.data
    index = next((i for i, m in enumerate(mesh.materials) if m and m.name == DEFAULT_MATERIAL), None)
    if index is not None and ob[ADDED_SLOT_KEY] == "filled":
        ob.material_slots[index].material = None
    elif index is not None and len(mesh.materials) == 1:
        mesh.materials.clear()
    elif index is not None:
        mesh.materials.pop(index=index)
    del ob[ADDED_SLOT_KEY]


def scene_objects(scene) -> list:
    """The scene's objects and those its collection instances place (nested ones too), once."""
    found, stack = {}, list(scene.objects)
    while stack:
        ob = stack.pop()
        if ob.name_full in found:
            continue
        found[ob.name_full] = ob
        if ob.instance_type == "COLLECTION" and ob.instance_collection is not None:
            stack += list(ob.instance_collection.all_objects)
    return list(found.values())


def clear_lightmaps(scene) -> int:
    """Put materials, UV maps and the lightmap image back as they were before Zenith.  Returns the
    objects cleared."""
    count = 0
    for ob in scene_objects(scene):
        for key in (LIGHTMAPPED_KEY, NO_LIGHTMAP_KEY):
            ob.pop(key, None)
        clear_uv_transform(ob, instance=True)
        if hasattr(ob, "modifiers") and INSTANCE_MODIFIER in ob.modifiers:
            restore_instance_values(ob)
        if hasattr(ob, "modifiers") and UV_MODIFIER in ob.modifiers:
            restore_evaluated_uvs(ob)
            ob.pop(PAGE_KEY, None)
            count += 1
        if ob.type != "MESH":
            if ADDED_SLOT_KEY in ob:
                _remove_default_material(ob)
            continue
        touched = PAGE_KEY in ob or CREATED_UV_KEY in ob.data or ORIGINAL_UV_KEY in ob.data
        if ADDED_SLOT_KEY in ob:
            _remove_default_material(ob)
        if touched:
            restore_uvs(ob)
            count += 1
    for mat in bpy.data.materials:
        unwire_material(mat)
    mat = bpy.data.materials.get(DEFAULT_MATERIAL)
    if mat is not None and mat.users == 0:
        bpy.data.materials.remove(mat)
    image = bpy.data.images.get(IMAGE_NAME)
    if image is not None:
        bpy.data.images.remove(image)
    for name in (UV_MODIFIER, INSTANCE_MODIFIER):
        group = bpy.data.node_groups.get(name)
        if group is not None and group.users == 0:
            bpy.data.node_groups.remove(group)
    return count
