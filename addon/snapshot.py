"""Blender data in, once: meshes and lights as numpy snapshots (foreach_get)."""

from __future__ import annotations

import math
from typing import NamedTuple

import bpy
import numpy as np

from ..kernels.principled import NO_LAYER, SpecularLayer, layer_ior
from ..kernels.scene import BakeError, LightSnapshot, MeshSnapshot

# A transform whose 3x3 determinant is at most this has no usable inverse (a scale of 0): its
# normals are transformed by the matrix itself.
SINGULAR_DETERMINANT = 1e-300
# An object that shares its mesh reads its lightmap at UV x (1 + SCALE) + OFFSET (Unity's lightmap
# scale and offset), from its own custom properties through an Attribute node of type Object:
# stored as the scale's difference from 1, an object without them reads its mesh's UVs as they are.
SCALE_KEY = "zenith_lightmap_scale"
OFFSET_KEY = "zenith_lightmap_offset"
# A collection instance's pieces read theirs moved once more by the instancer's (an Attribute node
# of type Instancer, which falls back to the object itself where it is not an instance).
INSTANCE_SCALE_KEY = "zenith_instance_scale"
INSTANCE_OFFSET_KEY = "zenith_instance_offset"


def bake_objects(scene, view_layer=None):
    """(targets, shadow_only, reasons, warnings): mesh objects that get lightmaps, those that only
    block and bounce, and why each of those does (by name).

    Default: every visible mesh object.  Objects that share one mesh each get their own
    lightmap region (``shared_layout``); a mesh linked from a library, which takes no UVs,
    is baked only where it brings its own lightmap UV map.
    """
    view_layer = view_layer or bpy.context.view_layer
    targets, casters, reasons, warnings = [], [], {}, []
    uv_name = scene.zenith.uv_name or "Lightmap"
    for ob in scene.objects:
        if ob.type != "MESH" and ob.type not in EVALUATED_TYPES:
            continue
        if not ob.visible_get(view_layer=view_layer):
            continue
        left_out = _left_out(ob)
        if left_out is not None:
            reasons[ob.name] = left_out
            casters.append(ob)
            continue
        if ob.type == "MESH" and ob.data.library is not None and uv_name not in ob.data.uv_layers:
            reasons[ob.name] = f"its mesh is linked from a library and has no {uv_name!r} UV map"
            warnings.append(f"{ob.name}: its mesh is linked from {ob.data.library.filepath} and has no {uv_name!r} "
                            "UV map, so it only casts shadows (make it local, or give the asset that UV map)")
            casters.append(ob)
            continue
        targets.append(ob)
    return targets, casters, reasons, warnings


def _left_out(ob) -> str | None:
    """Why the object's own settings keep it from a lightmap, or None."""
    settings = ob.zenith
    if not settings.include:
        return "left out of the bake"
    return "Shadows Only is set" if settings.shadows_only else None


COPYING_MODIFIERS = {"ARRAY", "MIRROR"}  # modifiers whose copies repeat the mesh's UVs
EVALUATED_TYPES = {"CURVE": "curve", "FONT": "text"}  # objects with a surface but no mesh of their own


def unwraps_evaluated(ob) -> bool:
    """True where the object's lightmap is unwrapped on its evaluated surface (a curve or text, or a
    mesh whose modifiers copy it), not on its own mesh, whose UVs every copy would repeat."""
    return ob.type in EVALUATED_TYPES or (ob.type == "MESH" and any(
        md.type in COPYING_MODIFIERS and md.show_viewport for md in ob.modifiers))


def evaluated_original(ob, depsgraph, scale):
    """(snapshot of the object's evaluated surface for the UV layout, its corners per triangle)."""
    ob_eval = ob.evaluated_get(depsgraph)
    mesh = ob_eval.to_mesh()
    try:
        world, local, verts, loops, material, normals = mesh_arrays(mesh, ob_eval.matrix_world)
    finally:
        ob_eval.to_mesh_clear()
    return _layout_snapshot(ob.name, world, local, verts, normals, scale), loops


def _layout_snapshot(name, world, local, verts, normals, scale) -> MeshSnapshot:
    """A snapshot for the UV layout only: shape, no colours."""
    t = len(verts)
    return MeshSnapshot(name, world, verts, normals, np.zeros((t, 3), np.float32), np.zeros((t, 3), np.float32),
                        local_positions=local, resolution_scale=scale)


def shared_layout_key(ob) -> tuple[str, str, str] | None:
    """The ``shared_layout`` of ``ob`` where it shares its mesh with other objects, or None."""
    if unwraps_evaluated(ob):
        return None
    mesh = ob.data
    return (mesh.name_full, ob.name_full, "") if mesh.users > 1 and mesh.library is None else None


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
    normals = normals @ _normal_matrix(m).T
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    return world, co, verts, loops, material, normals[loops].astype(np.float32)


def _normal_matrix(m: np.ndarray) -> np.ndarray:
    """The 3x3 that carries normals by the 4x4 transform ``m``: its inverse transpose, or the
    matrix itself where it has no usable inverse."""
    return np.linalg.inv(m[:3, :3]).T if abs(np.linalg.det(m[:3, :3])) > SINGULAR_DETERMINANT else m[:3, :3]


def _on_page(uv):
    """(UVs within their page, page) of an object's (T, 3, 2) UDIM lightmap UVs: tile k holds
    page k; (uv, None) where they are missing or not finite."""
    if uv is None or not len(uv) or not np.all(np.isfinite(uv)):
        return uv, None
    page = int(np.floor(np.median(uv[..., 0])))
    return uv - np.array([page, 0.0], np.float32), page


def loop_uv(mesh, name, loops):
    """(T, 3, 2) float32 UVs of UV map ``name`` per triangle corner, or None."""
    layer = mesh.uv_layers.get(name)
    if layer is None:
        return None
    uv = _get(layer.uv, "vector", len(mesh.loops), 2, np.float32)
    return uv[loops]


UNMODELLED = ("Metallic", "Transmission Weight", "Coat Weight", "Sheen Weight")


def specular_layer(node) -> tuple[float, float]:
    """(roughness, IOR) of a Principled BSDF's dielectric specular layer where Zenith models it
    (kernels.principled): Roughness, IOR and Specular IOR Level constant, and no Metallic,
    Transmission, Coat or Sheen; else NO_LAYER."""
    inputs = node.inputs
    needed = ("Roughness", "IOR", "Specular IOR Level")
    if any(name not in inputs or inputs[name].links for name in needed):
        return NO_LAYER
    if any(name in inputs and (inputs[name].links or inputs[name].default_value > 0) for name in UNMODELLED):
        return NO_LAYER
    if inputs["Specular IOR Level"].default_value <= 0:
        return NO_LAYER
    return (float(inputs["Roughness"].default_value),
            layer_ior(inputs["IOR"].default_value, inputs["Specular IOR Level"].default_value))


def material_colors(ob, material_index):
    """Per-triangle albedo (T, 3) and emitted radiance (T, 3) from each slot's Principled BSDF
    or Emission node (constant inputs; texture-driven albedo is read as its default), and the
    specular layer (T, 2) (``specular_layer``), or None where no slot has one.  Under a layer
    the albedo is the colour bakes' from the normal: Base Color x (1 - E(1)) + E(1)."""
    count = max(len(ob.material_slots), 1)
    albedo = np.full((count, 3), 0.8, np.float32)
    emission = np.zeros((count, 3), np.float32)
    layer = np.tile(np.array(NO_LAYER, np.float32), (count, 1))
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
                layer[i] = specular_layer(node)
                if layer[i, 0] >= 0:  # what Cycles' Diffuse and Glossy Color bakes see from the normal
                    e1 = SpecularLayer(*layer[i]).albedo(1.0)
                    albedo[i] = albedo[i] * (1.0 - e1) + e1
                break
            if node.bl_idname == "ShaderNodeEmission" and any(
                    l.to_node.bl_idname == "ShaderNodeOutputMaterial" for o in node.outputs for l in o.links):
                emission[i] = np.array(node.inputs["Color"].default_value[:3]) * node.inputs["Strength"].default_value
                albedo[i] = 0
    index = np.clip(material_index, 0, count - 1)
    return albedo[index], emission[index], (layer[index] if np.any(layer[:, 0] >= 0) else None)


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
    by a layer Zenith's bounces do not model (``specular_layer``): Metallic, Transmission or Coat
    above 0, or a specular layer whose Roughness, IOR or level is driven by nodes."""
    return [mat.name for mat, node in _principled_materials(objects)
            if specular_layer(node) == NO_LAYER and any(
                name in node.inputs and node.inputs[name].default_value > 0 for name in
                ("Specular IOR Level", "Metallic", "Transmission Weight", "Coat Weight"))]


def transmissive(objects) -> list[str]:
    """Names of the Principled BSDF materials of ``objects`` with Transmission above 0: the light
    through them is not baked."""
    return [mat.name for mat, node in _principled_materials(objects)
            if "Transmission Weight" in node.inputs and node.inputs["Transmission Weight"].default_value > 0]


def original_mesh(ob, uv_name, scale, matrix=None):
    """Snapshot of the object's own mesh (no modifiers), for the UV layout; ``matrix``: where it
    is (an instance's), else the object's own."""
    mesh = ob.data
    world, local, verts, loops, material, normals = mesh_arrays(mesh, ob.matrix_world if matrix is None else matrix)
    return _layout_snapshot(ob.name, world, local, verts, normals, scale), loops


def evaluated_mesh(ob, depsgraph, uv_name, bake: bool) -> MeshSnapshot:
    """Snapshot of the evaluated object (modifiers applied) in world space."""
    ob_eval = ob.evaluated_get(depsgraph)
    mesh = ob_eval.to_mesh()
    try:
        world, local, verts, loops, material, normals = mesh_arrays(mesh, ob_eval.matrix_world)
        albedo, emission, specular = material_colors(ob, material)
        uv = loop_uv(mesh, uv_name, loops) if bake else None
    finally:
        ob_eval.to_mesh_clear()
    uv, page = _on_page(uv_of_object(ob, uv) if uv is not None else None)
    return MeshSnapshot(ob.name, world, verts, normals, albedo, emission, local_positions=local,
                        lightmap_uv=uv, page=page, bake=bake, casts_shadows=True,
                        resolution_scale=ob.zenith.resolution_scale, specular=specular)


def uv_transform(ob, scale_key=None, offset_key=None) -> tuple[np.ndarray, np.ndarray]:
    """(scale (2,), offset (2,)) of the object's lightmap UVs against its mesh's (or, with the
    INSTANCE keys, of its instances' against its collection's pieces')."""
    delta = np.asarray(ob.get(scale_key or SCALE_KEY, (0.0, 0.0, 0.0)), np.float64)[:2]
    return 1.0 + delta, np.asarray(ob.get(offset_key or OFFSET_KEY, (0.0, 0.0, 0.0)), np.float64)[:2]


def uv_of_object(ob, uv: np.ndarray, scale_key=None, offset_key=None) -> np.ndarray:
    """The object's lightmap UVs (T, 3, 2) from its mesh's ``uv``: x scale + offset."""
    scale, offset = uv_transform(ob, scale_key, offset_key)
    if np.all(scale == 1.0) and not offset.any():
        return uv
    return (uv * scale + offset).astype(np.float32)


SURFACE_TYPES = {"CURVE": "curve", "FONT": "text", "SURFACE": "surface", "META": "metaball"}


def _local_arrays(ob):
    """(local positions, triangles, loops, material, local corner normals) of an evaluated object."""
    mesh = ob.to_mesh()
    try:
        if mesh is None or len(mesh.polygons) == 0:
            return None
        _, local, verts, loops, material, normals = mesh_arrays(mesh, np.eye(4))
        colors = material_colors(ob, material)
    finally:
        ob.to_mesh_clear()
    return (local, verts, normals) + colors


def _placed(name, arrays, matrix) -> MeshSnapshot:
    local, verts, normals, albedo, emission, specular = arrays
    m = np.asarray(matrix, np.float64)
    n = normals.reshape(-1, 3).astype(np.float64) @ _normal_matrix(m).T
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return MeshSnapshot(name, local @ m[:3, :3].T + m[:3, 3], verts, n.reshape(normals.shape).astype(np.float32),
                        albedo, emission, local_positions=local, bake=False, casts_shadows=True,
                        specular=specular)


NOT_NESTED = 2 ** 31 - 1  # a DupliObject's unused persistent_id levels


def own_surface(inst) -> bool:
    """True for the instance through which a curve, text, surface or metaball object shows its own
    evaluated mesh (the object itself, already read as such)."""
    return inst.is_instance and inst.parent.original == inst.object.original and inst.parent.type in SURFACE_TYPES


def _mesh_kept_in(piece, collection) -> bool:
    """True where the piece alone uses its mesh, or every object that does is a piece of
    ``collection`` itself."""
    mesh = piece.data
    if mesh.users - int(mesh.use_fake_user) <= 1:
        return True
    if collection is None:
        return False
    inside = {ob.name_full for ob in collection.objects}
    users = [ob for ob in bpy.data.objects if ob.data == mesh]
    return len(users) == mesh.users - int(mesh.use_fake_user) and all(ob.name_full in inside for ob in users)


def _piece_problem(piece, collection, targets: set, uv_name: str) -> str | None:
    """Why a collection's piece cannot get a lightmap in each of its instances, or None."""
    if piece.type != "MESH":
        return None if piece.type not in SURFACE_TYPES else f"a {SURFACE_TYPES[piece.type]}: no mesh to keep UVs in"
    if piece.name_full in targets:
        return "also placed in the scene itself, where it has its own lightmap"
    left_out = _left_out(piece)
    if left_out is not None:
        return left_out
    if piece.data.library is not None:
        return "its mesh is linked from a library"
    if unwraps_evaluated(piece):
        return "its modifiers copy its mesh (apply them in the kit to give its instances lightmaps)"
    if not _mesh_kept_in(piece, collection):
        return "shares its mesh with an object outside its collection (make it single user to give its " \
               "instances lightmaps)"
    return None


class Piece(NamedTuple):
    """One placed piece: ``ob`` (an original mesh object) placed by ``parent`` at ``matrix``, as a
    collection instance's piece (``index`` None) or as geometry-nodes instance ``index``."""

    parent: object
    ob: object
    matrix: np.ndarray
    index: int | None = None

    @property
    def key(self) -> tuple:
        return (self.parent.name_full, self.ob.name_full, self.index)

    @property
    def name(self) -> str:
        suffix = "" if self.index is None else f" {self.index}"
        return f"{self.parent.name}/{self.ob.name}{suffix}"


def _instance_kind(inst) -> str | None:
    """'collection' or 'nodes' for a one-level collection or geometry-nodes instance of an
    object, else None (nested, particles, instanced geometry)."""
    parent, ids = inst.parent.original, inst.persistent_id
    if parent.instance_type == "COLLECTION":
        return "collection" if ids[1] == NOT_NESTED else None
    by_nodes = parent.instance_type == "NONE" and any(md.type == "NODES" for md in parent.modifiers)
    if not by_nodes or parent.particle_systems or inst.object.original == parent or ids[0] != 0 \
            or ids[1] == NOT_NESTED or ids[2] != NOT_NESTED:
        return None
    return "nodes"


def _unmapped_kind(parent) -> str:
    """What kind of instance ``parent`` makes that has no place for a map of its own."""
    if parent.instance_type == "COLLECTION":
        return "an instance inside an instance"
    if parent.instance_type in ("VERTS", "FACES"):
        return f"an instance on the {parent.instance_type.lower()} of {parent.name}"
    if parent.particle_systems:
        return "a particle instance"
    return "an instance of geometry made in geometry nodes"


def collection_instances(depsgraph, targets, uv_name: str):
    """(pieces, reasons, unlit): the one-level collection and geometry-nodes instances whose pieces
    get lightmaps, as [Piece] of original objects, {instancer/piece: why not} for the other
    instances, and the instanced objects with a lightmap in none of their instances.  A piece
    gets a lightmap in every instance of its kind or in none."""
    names = {ob.name_full for ob in targets}
    pieces, reasons, problems, unlit = [], {}, {}, {}
    for inst in depsgraph.object_instances:
        if not inst.is_instance or inst.object.type not in ("MESH", *SURFACE_TYPES) or own_surface(inst):
            continue
        parent, piece, kind = inst.parent.original, inst.object.original, _instance_kind(inst)
        name = f"{parent.name}/{piece.name}"
        if kind is None:
            reasons[name] = f"{_unmapped_kind(parent)} (Make Instances Real on {parent.name} gives it a lightmap)"
            unlit[piece.name_full] = piece
            continue
        key = (kind, piece.name_full)
        if key not in problems:
            home = parent.instance_collection if kind == "collection" else None
            problems[key] = _piece_problem(piece, home, names, uv_name)
        if problems[key] is None and any(k[1] == piece.name_full and k[0] != kind and problems[k] is None
                                         for k in problems):
            problems[key] = "placed both by a collection instance and by geometry nodes"
        if problems[key] is not None:
            reasons[name] = problems[key]
            unlit[piece.name_full] = piece
            continue
        index = None if kind == "collection" else int(inst.persistent_id[1])
        pieces.append(Piece(parent, piece, np.array(inst.matrix_world, np.float64), index))
    lit = {piece.ob.name_full for piece in pieces}
    return pieces, reasons, [ob for key, ob in unlit.items() if key not in lit]


def instance_mesh(placed: Piece, transform, depsgraph, uv_name) -> MeshSnapshot:
    """Snapshot of one placed piece (modifiers applied), its lightmap UVs moved by the piece's
    scale and offset and then by its instance's ``transform`` (scale (2,), offset (2,))."""
    parent, piece, matrix = placed.parent, placed.ob, placed.matrix
    ob_eval = piece.evaluated_get(depsgraph)
    mesh = ob_eval.to_mesh()
    try:
        world, local, verts, loops, material, normals = mesh_arrays(mesh, matrix)
        albedo, emission, specular = material_colors(ob_eval, material)
        uv = loop_uv(mesh, uv_name, loops)
    finally:
        ob_eval.to_mesh_clear()
    if uv is not None:
        uv = (uv_of_object(piece, uv) * transform[0] + transform[1]).astype(np.float32)
    uv, page = _on_page(uv)
    return MeshSnapshot(placed.name, world, verts, normals, albedo, emission,
                        local_positions=local, lightmap_uv=uv, page=page, bake=True, casts_shadows=True,
                        resolution_scale=piece.zenith.resolution_scale, specular=specular)


def instanced_surfaces(depsgraph, lightmapped=frozenset()):
    """Surfaces Blender renders that are not mesh objects of the scene, and not in ``lightmapped``
    (the names of baked curves and text, and baked pieces' Piece.key): collection, particle and geometry-nodes instances, curves, text,
    surfaces and metaballs, as meshes that cast shadows and bounce light.  Returns
    (snapshots, {kind: [names]}); an instance is named instancer/object."""
    snaps, found, cache = [], {}, {}
    for inst in depsgraph.object_instances:
        ob = inst.object
        if own_surface(inst):
            continue
        if inst.is_instance:
            kind, name = "instance", f"{inst.parent.name}/{ob.name}"
            index = int(inst.persistent_id[1]) if _instance_kind(inst) == "nodes" else None
            if (inst.parent.original.name_full, ob.original.name_full, index) in lightmapped:
                continue
        elif ob.type in SURFACE_TYPES and ob.name not in lightmapped:
            kind, name = SURFACE_TYPES[ob.type], ob.name
        else:
            continue
        if ob.type not in SURFACE_TYPES and ob.type != "MESH":
            continue
        key = (ob.original.name_full, ob.data.as_pointer() if ob.data is not None else 0)
        if key not in cache:
            cache[key] = _local_arrays(ob)
        if cache[key] is None:
            continue
        snaps.append(_placed(name, cache[key], inst.matrix_world))
        found.setdefault(kind, []).append(name)
    return snaps, found


def light_snapshots(scene, depsgraph, view_layer=None):
    """Every visible light as a LightSnapshot in Cycles' units, instanced ones (a lamp in a
    collection instance) included."""
    view_layer = view_layer or bpy.context.view_layer
    lights = [_light_snapshot(ob.name, ob.data, ob.matrix_world) for ob in scene.objects
              if ob.type == "LIGHT" and ob.visible_get(view_layer=view_layer)]
    lights += [_light_snapshot(f"{inst.parent.name}/{inst.object.name}", inst.object.data, inst.matrix_world)
               for inst in depsgraph.object_instances if inst.is_instance and inst.object.type == "LIGHT"]
    return lights


def _light_snapshot(name, light, matrix) -> LightSnapshot:
    m = np.array(matrix, np.float64)
    axes = m[:3, :3]
    scale = np.linalg.norm(axes, axis=0)
    unit = axes / np.maximum(scale, 1e-30)
    color = np.array(light.color[:3], np.float64)
    if getattr(light, "use_temperature", False):
        color = color * np.array(light.temperature_color[:3], np.float64)
    power = color * light.energy * 2.0 ** light.exposure
    snap = LightSnapshot(name, light.type, power, position=m[:3, 3].copy(),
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
        raise BakeError(f"{name}: light type {light.type} is not supported")
    if not np.all(np.isfinite(snap.position)) or not np.all(np.isfinite(power)):
        raise BakeError(f"{name}: light transform or power is NaN or infinite")
    return snap
