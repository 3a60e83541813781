"""A baked level out of Blender through Blender's own glTF exporter (io_scene_gltf2).

The exporter finds ``GltfLightmaps`` as the extension's ``glTF2ExportUserExtension``.  While it
exports, every material's output shows the user's own surface (Zenith's lightmap mix is
unplugged, and plugged back after), and each baked object's materials carry ``MOZ_lightmap``,
Mozilla Hubs' lightmap extension: {"index": texture, "texCoord": the TEXCOORD of the Lightmap
UV map, "intensity": pi x the texture's scale, "extras": {"encoding", "range", and with "hdr"
the bufferView of a Radiance .hdr of the page}}, so that a client which reads a lightmap as
irradiance (three.js) shows albedo x lightmap, as Cycles does.  With "hdr" and "srgb" the
index texture is sRGB of page / range, which any client shows (clipped at nothing, but with 8
bits); with "rgbm" it is RGBM, which a client decodes with the range.  Pages become separate textures
(glTF has no UDIM); a material on several pages is exported once per page.  Lightmap UVs keep
their page offset: the page textures repeat along U, so u + k reads page k at u.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import tempfile

import bpy
import numpy as np

from ..kernels import hdr
from ..kernels.scene import BakeError
from . import exr, snapshot, writeback

LINEAR, REPEAT, CLAMP_TO_EDGE = 9729, 10497, 33071  # glTF sampler enums (WebGL's)
DEFAULT_ENCODING = "hdr"
_unplugged = []  # (tree, mix, surface socket) while an export runs


def unplug_lightmaps() -> int:
    """Connect each material output to the user's own shader behind Zenith's mix; returns how
    many were changed.  ``plug_lightmaps`` undoes it."""
    for mat in bpy.data.materials:
        tree = mat.node_tree
        mix = tree.nodes.get(writeback.NODE_PREFIX + "Mix") if tree is not None else None
        if mix is None or not mix.outputs["Shader"].links:
            continue
        surface = mix.outputs["Shader"].links[0].to_socket
        original = writeback.original_shader(mix.outputs["Shader"])
        if original is None:
            tree.links.remove(mix.outputs["Shader"].links[0])
        else:
            tree.links.new(original, surface)
        _unplugged.append((tree, mix, surface))
    return len(_unplugged)


def plug_lightmaps() -> None:
    """Put back every mix ``unplug_lightmaps`` took out."""
    while _unplugged:
        tree, mix, surface = _unplugged.pop()
        tree.links.new(mix.outputs["Shader"], surface)


def _plug_later():
    plug_lightmaps()
    return None


def lightmap_pages() -> dict[int, np.ndarray]:
    """Page -> (H, W, 3) float32 rows from the top, read from the EXR tiles of Zenith's
    lightmap image; empty without a bake."""
    image = bpy.data.images.get(writeback.IMAGE_NAME)
    if image is None or image.source != "TILED":
        return {}
    pattern = bpy.path.abspath(image.filepath_raw)
    pages = {}
    for tile in image.tiles:
        path = pattern.replace("<UDIM>", str(tile.number))
        if os.path.exists(path):
            pages[tile.number - 1001] = np.ascontiguousarray(exr.read_exr(path)[::-1, :, :3])
    return pages


def png_bytes(pixels: np.ndarray) -> bytes:
    """PNG file bytes of (H, W, C) uint8 pixels, rows from the top."""
    oiio = exr._oiio()
    height, width, channels = pixels.shape
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "page.png")
        out = oiio.ImageOutput.create(path)
        out.open(path, oiio.ImageSpec(width, height, channels, "uint8"))
        out.write_image(np.ascontiguousarray(pixels))
        out.close()
        with open(path, "rb") as f:
            return f.read()


class GltfLightmaps:
    """The exporter's user extension: MOZ_lightmap on every baked object's materials."""

    def __init__(self):
        # The exporter's own modules, loaded by Blender's glTF add-on, which makes this object.
        from io_scene_gltf2.io.com import gltf2_io, gltf2_io_extensions
        # (as above)
        from io_scene_gltf2.io.exp import binary_data, image_data

        self.io, self.Extension = gltf2_io, gltf2_io_extensions.Extension
        self.BinaryData, self.ImageData = binary_data.BinaryData, image_data.ImageData
        self.encoding = DEFAULT_ENCODING
        self.pages, self.textures, self.materials = {}, {}, {}
        self.originals = {}  # id of a material with MOZ_lightmap: the material it was made from

    def pre_export_hook(self, export_settings):
        scene = bpy.context.scene
        self.encoding = _encoding or scene.zenith.gltf_encoding
        self.uv_name = scene.zenith.uv_name
        self.pages = lightmap_pages()
        unplug_lightmaps()
        if not bpy.app.background:  # should the export fail, the timer still plugs them back
            bpy.app.timers.register(_plug_later, first_interval=0.5)

    def post_export_hook(self, export_settings):
        plug_lightmaps()

    def gather_node_hook(self, node, blender_object, export_settings):
        page = blender_object.get(writeback.PAGE_KEY) if blender_object is not None else None
        if page is None or page not in self.pages or node.mesh is None:
            return
        tex_coord = self._tex_coord(blender_object, export_settings)
        if tex_coord < 0:
            return
        scale, offset = snapshot.uv_transform(blender_object)
        if np.any(scale != 1.0) or np.any(offset != 0.0):
            node.mesh = self._moved_mesh(node.mesh, f"TEXCOORD_{tex_coord}", scale, offset)
        for primitive in node.mesh.primitives:
            if primitive.material is not None:
                primitive.material = self._material(primitive.material, page, tex_coord, export_settings)

    def _tex_coord(self, ob, export_settings) -> int:
        """The TEXCOORD index of the lightmap UVs of ``ob`` as exported, or -1.  Those of a
        surface unwrapped evaluated (a curve, text, an Array) exist only with Apply Modifiers on."""
        if not snapshot.unwraps_evaluated(ob):
            return ob.data.uv_layers.find(self.uv_name)
        if not export_settings.get("gltf_apply"):
            export_settings["log"].warning(f"Zenith: {ob.name}: its lightmap UVs are on its evaluated surface; "
                                           "export with Apply Modifiers on to take its lightmap along")
            return -1
        evaluated = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = evaluated.to_mesh()
        try:
            return mesh.uv_layers.find(self.uv_name)
        finally:
            evaluated.to_mesh_clear()

    def gather_scene_hook(self, scene, blender_scene, export_settings):
        """A collection instance's pieces: each node's lightmap UVs moved by its instancer's scale
        and offset, and its materials those of the page they land on."""
        vtree = export_settings.get("vtree")
        for vnode in vtree.nodes.values() if vtree is not None else ():
            node, piece = getattr(vnode, "node", None), vnode.blender_object
            if node is None or node.mesh is None or piece is None or vnode.parent_uuid is None:
                continue
            parent = vtree.nodes[vnode.parent_uuid].blender_object
            if parent is None or parent.instance_type != "COLLECTION" or piece.get(writeback.PAGE_KEY) is None:
                continue
            scale, offset = snapshot.uv_transform(parent, snapshot.INSTANCE_SCALE_KEY, snapshot.INSTANCE_OFFSET_KEY)
            tex_coord = piece.data.uv_layers.find(self.uv_name)
            if tex_coord < 0 or (np.all(scale == 1.0) and not np.any(offset)):
                continue
            node.mesh = self._moved_mesh(node.mesh, f"TEXCOORD_{tex_coord}", scale, offset)
            page = self._page_of(node.mesh, f"TEXCOORD_{tex_coord}")
            for primitive in node.mesh.primitives:
                original = self.originals.get(id(primitive.material), primitive.material)
                if original is not None and page in self.pages:
                    primitive.material = self._material(original, page, tex_coord, export_settings)

    @staticmethod
    def _page_of(mesh, attribute) -> int:
        """The lightmap page (UDIM tile - 1001) a glTF mesh's ``attribute`` UVs lie on."""
        u = [np.frombuffer(p.attributes[attribute].buffer_view.data, np.float32)[0::2] for p in mesh.primitives
             if attribute in p.attributes and p.attributes[attribute].buffer_view is not None]
        return int(np.floor(np.median(np.concatenate(u)))) if u else 0

    def _moved_mesh(self, mesh, attribute, scale, offset):
        """A copy of the glTF ``mesh`` whose ``attribute`` UVs are moved by an object's lightmap
        scale and offset (an object that shares its mesh: glTF has no per-node UV transform that
        MOZ_lightmap reads).  glTF's V runs down: v' = scale v + 1 - scale - offset."""
        moved = copy.copy(mesh)
        moved.primitives = []
        for primitive in mesh.primitives:
            primitive = copy.copy(primitive)
            primitive.attributes = dict(primitive.attributes)
            accessor = primitive.attributes.get(attribute)
            if accessor is not None and accessor.buffer_view is not None:
                uv = np.frombuffer(accessor.buffer_view.data, np.float32).reshape(-1, 2).astype(np.float64)
                uv = uv * scale + np.array([offset[0], 1.0 - scale[1] - offset[1]])
                accessor = copy.copy(accessor)
                accessor.buffer_view = self.BinaryData(uv.astype(np.float32).tobytes(),
                                                       accessor.buffer_view.bufferViewTarget)
                primitive.attributes[attribute] = accessor
            moved.primitives.append(primitive)
        return moved

    def _material(self, material, page, tex_coord, export_settings):
        key = (id(material), page, tex_coord)
        if key not in self.materials:
            texture, extras = self._texture(page, export_settings)
            clone = copy.copy(material)
            clone.extensions = dict(material.extensions or {})
            scale = extras["range"] if self.encoding in ("srgb", "hdr") else 1.0  # the index texture's scale
            clone.extensions["MOZ_lightmap"] = self.Extension(
                name="MOZ_lightmap", required=False,
                extension={"index": texture, "texCoord": tex_coord, "intensity": math.pi * scale,
                           "extras": extras})
            self.materials[key] = clone
            self.originals[id(clone)] = material
        return self.materials[key]

    def _texture(self, page, export_settings):
        if page not in self.textures:
            pixels = self.pages[page]
            encoding = "srgb" if self.encoding == "hdr" else self.encoding  # hdr: sRGB for other clients
            encoded, value_range = hdr.encode(pixels, encoding)
            extras = {"encoding": self.encoding, "range": value_range}
            if self.encoding == "hdr":
                extras["hdr"] = self.BinaryData(hdr.radiance_file(pixels))
            self.textures[page] = (self._png_texture(encoded, f"Zenith Lightmap {page + 1001}", export_settings),
                                   extras)
        return self.textures[page]

    def _png_texture(self, pixels, name, export_settings):
        data = png_bytes(pixels)
        separate = export_settings["gltf_format"] == "GLTF_SEPARATE"
        image = self.io.Image(buffer_view=None if separate else self.BinaryData(data), extensions=None, extras=None,
                              mime_type="image/png", name=name,
                              uri=self.ImageData(data, "image/png", name) if separate else None)
        sampler = self.io.Sampler(extensions=None, extras=None, mag_filter=LINEAR, min_filter=LINEAR, name=None,
                                  wrap_s=REPEAT, wrap_t=CLAMP_TO_EDGE)
        return self.io.Texture(extensions=None, extras=None, name=name, sampler=sampler, source=image)


_encoding = None  # set by export_gltf for the export it runs; else the scene's setting


@contextlib.contextmanager
def _seen_by_the_exporter():
    """The exporter looks for user extensions among the enabled add-ons; Zenith registered
    another way (bin/zenith, the bench) is listed there for the export."""
    addons = bpy.context.preferences.addons
    name = __name__.rsplit(".addon.", 1)[0]
    added = None
    if name not in addons.keys():
        added = addons.new()
        added.module = name
    try:
        yield
    finally:
        if added is not None:
            addons.remove(added)


def check_export_path(filepath: str) -> None:
    """One clear line (BakeError) for a path the exporter cannot write."""
    folder = os.path.dirname(os.path.abspath(filepath))
    if not filepath.lower().endswith((".glb", ".gltf")):
        raise BakeError(f"{filepath}: a glTF file ends in .glb or .gltf")
    if not os.path.isdir(folder):
        raise BakeError(f"{filepath}: the folder {folder} does not exist")


def export_gltf(filepath: str, encoding: str | None = None) -> list[str]:
    """Blender's glTF export of the scene to ``filepath`` (.glb binary, else .gltf with files
    beside it) with the active camera and the lightmap in ``encoding``; returns warnings.  The
    materials are as they were afterwards, whatever happens."""
    global _encoding
    if encoding is not None and encoding not in hdr.ENCODINGS:
        raise BakeError(f"unknown lightmap encoding {encoding!r}; choose one of {', '.join(hdr.ENCODINGS)}")
    check_export_path(filepath)
    warnings = [] if lightmap_pages() else ["the scene has no Zenith lightmap: its materials export without one"]
    _encoding = encoding
    try:
        with _seen_by_the_exporter():
            result = bpy.ops.export_scene.gltf(filepath=filepath, export_cameras=True, export_lights=False,
                                               export_apply=True,  # an Array's copies, curves: as baked
                                               export_format="GLB" if filepath.lower().endswith(".glb")
                                               else "GLTF_SEPARATE")
    finally:
        _encoding = None
        plug_lightmaps()
    if result != {"FINISHED"}:
        raise BakeError(f"Blender's glTF exporter did not finish ({', '.join(result)})")
    return warnings
