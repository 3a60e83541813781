"""Blender data in, once: meshes and lights as numpy snapshots (foreach_get)."""

from __future__ import annotations

import math

import bpy
import numpy as np

from ..kernels.scene import BakeError, LightSnapshot, MeshSnapshot

# A transform whose 3x3 determinant is at most this has no usable inverse (a scale of 0): its
# normals are transformed by the matrix itself.
SINGULAR_DETERMINANT = 1e-300


def bake_objects(scene, view_layer=None):
    """(targets, shadow_only, warnings): mesh objects that get lightmaps and those that only block.

    Default: every visible mesh object.  Objects that share one mesh with an
    earlier target only cast shadows (they would share its texels).
    """
    view_layer = view_layer or bpy.context.view_layer
    targets, casters, warnings, seen = [], [], [], {}
    for ob in scene.objects:
        if ob.type != "MESH":
            continue
        if not ob.visible_get(view_layer=view_layer):
            continue
        settings = ob.zenith
        if not settings.include or settings.shadows_only:
            casters.append(ob)
            continue
        if ob.data in seen:
            warnings.append(f"{ob.name}: shares its mesh with {seen[ob.data].name}; it only casts shadows "
                            "(make it single user to give it its own lightmap)")
            casters.append(ob)
            continue
        seen[ob.data] = ob
        targets.append(ob)
    return targets, casters, warnings


def _get(collection, attribute, count, width, dtype):
    out = np.empty(count * width, dtype)
    if count:
        collection.foreach_get(attribute, out)
    return out.reshape(count, width) if width > 1 else out


def mesh_arrays(mesh, matrix):
    """World positions (V, 3) float64, triangles (T, 3), loops (T, 3), material index (T,),
    corner normals (T, 3, 3) world, from a mesh with loop triangles."""
    mesh.calc_loop_triangles()
    co = _get(mesh.vertices, "co", len(mesh.vertices), 3, np.float32).astype(np.float64)
    m = np.array(matrix, np.float64)
    world = co @ m[:3, :3].T + m[:3, 3]
    tris = mesh.loop_triangles
    t = len(tris)
    verts = _get(tris, "vertices", t, 3, np.int32)
    loops = _get(tris, "loops", t, 3, np.int32)
    material = _get(tris, "material_index", t, 1, np.int32)
    normals = _get(mesh.corner_normals, "vector", len(mesh.loops), 3, np.float32).astype(np.float64)
    normal_matrix = np.linalg.inv(m[:3, :3]).T if abs(np.linalg.det(m[:3, :3])) > SINGULAR_DETERMINANT else m[:3, :3]
    normals = normals @ normal_matrix.T
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    return world, co, verts, loops, material, normals[loops].astype(np.float32)


def loop_uv(mesh, name, loops):
    """(T, 3, 2) float32 UVs of UV map ``name`` per triangle corner, or None."""
    layer = mesh.uv_layers.get(name)
    if layer is None:
        return None
    uv = _get(layer.uv, "vector", len(mesh.loops), 2, np.float32)
    return uv[loops]


def material_colors(ob, material_index):
    """Per-triangle albedo (T, 3) and emitted radiance (T, 3) from each slot's Principled BSDF
    or Emission node (constant inputs; texture-driven albedo is read as its default)."""
    count = max(len(ob.material_slots), 1)
    albedo = np.full((count, 3), 0.8, np.float32)
    emission = np.zeros((count, 3), np.float32)
    for i, slot in enumerate(ob.material_slots):
        mat = slot.material
        if mat is None:
            continue
        albedo[i] = mat.diffuse_color[:3]
        if mat.node_tree is None:
            continue
        for node in mat.node_tree.nodes:
            if node.bl_idname == "ShaderNodeBsdfPrincipled":
                albedo[i] = node.inputs["Base Color"].default_value[:3]
                strength = node.inputs["Emission Strength"].default_value
                emission[i] = np.array(node.inputs["Emission Color"].default_value[:3]) * strength
                break
            if node.bl_idname == "ShaderNodeEmission" and any(
                    l.to_node.bl_idname == "ShaderNodeOutputMaterial" for o in node.outputs for l in o.links):
                emission[i] = np.array(node.inputs["Color"].default_value[:3]) * node.inputs["Strength"].default_value
                albedo[i] = 0
    index = np.clip(material_index, 0, count - 1)
    return albedo[index], emission[index]


def _principled_materials(objects):
    """(material, Principled BSDF node) of every slot of ``objects``, each material once."""
    seen = set()
    for ob in objects:
        for slot in ob.material_slots:
            mat = slot.material
            if mat is None or mat.node_tree is None or mat.name in seen:
                continue
            seen.add(mat.name)
            node = next((n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"), None)
            if node is not None:
                yield mat, node


def glossy_layers(objects) -> list[str]:
    """Names of the Principled BSDF materials of ``objects`` that reflect part of their light
    by a specular layer (Specular IOR Level, Metallic, Transmission or Coat above 0), which
    Zenith's socket values leave out (their Base Color bounces all the light diffusely)."""
    return [mat.name for mat, node in _principled_materials(objects)
            if any(name in node.inputs and node.inputs[name].default_value > 0 for name in
                   ("Specular IOR Level", "Metallic", "Transmission Weight", "Coat Weight"))]


def transmissive(objects) -> list[str]:
    """Names of the Principled BSDF materials of ``objects`` with Transmission above 0: the light
    through them is not baked."""
    return [mat.name for mat, node in _principled_materials(objects)
            if "Transmission Weight" in node.inputs and node.inputs["Transmission Weight"].default_value > 0]


def original_mesh(ob, uv_name, scale):
    """Snapshot of the object's own mesh (no modifiers), for the UV layout."""
    mesh = ob.data
    world, local, verts, loops, material, normals = mesh_arrays(mesh, ob.matrix_world)
    t = len(verts)
    snap = MeshSnapshot(ob.name, world, verts, normals, np.zeros((t, 3), np.float32),
                        np.zeros((t, 3), np.float32), local_positions=local,
                        lightmap_uv=None, resolution_scale=scale)
    return snap, loops


def evaluated_mesh(ob, depsgraph, uv_name, bake: bool) -> MeshSnapshot:
    """Snapshot of the evaluated object (modifiers applied) in world space."""
    ob_eval = ob.evaluated_get(depsgraph)
    mesh = ob_eval.to_mesh()
    try:
        world, local, verts, loops, material, normals = mesh_arrays(mesh, ob_eval.matrix_world)
        albedo, emission = material_colors(ob, material)
        uv = loop_uv(mesh, uv_name, loops) if bake else None
    finally:
        ob_eval.to_mesh_clear()
    page = None
    if uv is not None and len(uv) and np.all(np.isfinite(uv)):
        # Pages are UDIM tiles along U: tile k holds page k.
        page = int(np.floor(np.median(uv[..., 0])))
        uv = uv - np.array([page, 0.0], np.float32)
    return MeshSnapshot(ob.name, world, verts, normals, albedo, emission, local_positions=local,
                        lightmap_uv=uv, page=page, bake=bake, casts_shadows=True,
                        resolution_scale=ob.zenith.resolution_scale)


def light_snapshots(scene, depsgraph, view_layer=None):
    """Every visible light as a LightSnapshot in Cycles' units."""
    view_layer = view_layer or bpy.context.view_layer
    lights = []
    for ob in scene.objects:
        if ob.type != "LIGHT" or not ob.visible_get(view_layer=view_layer):
            continue
        light = ob.data
        m = np.array(ob.matrix_world, np.float64)
        axes = m[:3, :3]
        scale = np.linalg.norm(axes, axis=0)
        unit = axes / np.maximum(scale, 1e-30)
        color = np.array(light.color[:3], np.float64)
        if getattr(light, "use_temperature", False):
            color = color * np.array(light.temperature_color[:3], np.float64)
        power = color * light.energy * 2.0 ** light.exposure
        snap = LightSnapshot(ob.name, light.type, power, position=m[:3, 3].copy(),
                             direction=-unit[:, 2], axis_u=unit[:, 0], axis_v=unit[:, 1],
                             samples=light.zenith.shadow_samples,
                             casts_shadows=bool(light.use_shadow))
        if light.type in ("POINT", "SPOT"):
            snap.radius = float(light.shadow_soft_size)
            snap.soft_falloff = bool(getattr(light, "use_soft_falloff", True))
            if light.type == "SPOT":
                snap.spot_size = float(light.spot_size)
                snap.spot_blend = float(light.spot_blend)
        elif light.type == "SUN":
            snap.sun_angle = float(light.angle)
        elif light.type == "AREA":
            snap.shape = light.shape
            snap.size_u = float(light.size) * scale[0]
            snap.size_v = float(light.size_y if light.shape in ("RECTANGLE", "ELLIPSE") else light.size) * scale[1]
            snap.spread = float(light.spread)
            snap.normalize = bool(light.normalize)
        else:
            raise BakeError(f"{ob.name}: light type {light.type} is not supported")
        if not np.all(np.isfinite(snap.position)) or not np.all(np.isfinite(power)):
            raise BakeError(f"{ob.name}: light transform or power is NaN or infinite")
        lights.append(snap)
    return lights
