"""One bake, in stages that alternate between Blender's main thread and a worker.

main:   check settings and output folder, snapshot the objects' own meshes
worker: lay out lightmap UVs (xatlas, cached)
main:   write the UVs, snapshot evaluated meshes and lights
worker: trace the light (kernels.lightmap.bake)
main:   write EXR pages, load the image, wire materials

Until the last stage has succeeded nothing the user had is lost: UVs written
in stage 3 are rolled back on failure or cancel, and earlier lightmap files
are replaced only after every new page is on disk. `clear` undoes what bakes, the
shadow preview and the relightable sky added.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time

import bpy
import numpy as np

from ..kernels import farm, indirect, lightmap, progressive, texels
from ..kernels.scene import BakeError, BakeSettings
from . import exr, preview, sky_prt, sky_relight, sky_settings, sky_sun, sky_world, snapshot, surface, writeback
from .properties import QUALITY_KNOBS


def lightmap_stem(scene) -> str:
    """The file stem of a scene's lightmap pages, transfer pages and sky image."""
    return bpy.path.clean_name(scene.name) + "_lightmap"


def sky_image_path(scene, folder: str) -> str:
    """Where a bake (and Update Sky) writes the World's sky image."""
    return os.path.join(folder, lightmap_stem(scene) + "_sky.exr")


def cache_folder(folder: str) -> str:
    """Unwraps and atmosphere tables, kept beside the lightmaps of `folder`."""
    return os.path.join(folder, ".zenith_cache")


def output_folder(scene, override: str | None = None) -> str:
    path = override or scene.zenith.output_dir or "//lightmaps/"
    if path.startswith("//") and not bpy.data.filepath:
        return os.path.join(tempfile.gettempdir(), "zenith", path[2:])
    return os.path.abspath(bpy.path.abspath(path))


def preset_quality(name: str) -> dict:
    """The quality knobs' values of bake preset `name` (direct, sky and indirect presets)."""
    settings = BakeSettings.preset(name)
    values = {k: getattr(settings, k) for k in ("shadow_samples", "emissive_samples", "sky_rays")}
    values.update({k: indirect.PRESETS[name][k] for k in ("photons", "cut_threshold", "texels_per_cluster",
                                                           "gather_rays")})
    return values


def start_custom_quality(props) -> None:
    """Custom Quality switched on: the knobs start from the preset's values."""
    if props.custom_quality:
        for key, value in preset_quality(props.preset).items():
            setattr(props, key, value)


def clear(scene) -> int:
    """Put materials, UV maps and images back as they were before Zenith: the lightmaps, the
    shadow preview and the relightable sky. Returns the objects cleared."""
    count = writeback.clear_lightmaps(scene)
    preview.clear_preview()
    sky_relight.clear_sky(scene)
    scene.zenith.last_report = ""
    return count


SHARED_TEXELS_WARNING = 0.01  # a fraction of an object's texels: more is a copy, less is rounding

SCENE_SKY = "scene"  # BakeJob's default sky: what the scene's Sky panel says


class BakeJob:
    """State of one bake; ``run_blocking`` or the modal operator drives its stages.

    sky: a kernels.skylight.SkySpec, None for no sky light, or SCENE_SKY (the Sky panel's).
    """

    def __init__(self, context, preset=None, output=None, bounces=None, overrides=None, sky=SCENE_SKY,
                 goal=None):
        self.scene = context.scene
        self.view_layer = context.view_layer
        props = self.scene.zenith
        overrides = dict(overrides or {})
        if props.custom_quality:
            for key in QUALITY_KNOBS:
                if overrides.get(key) is None:
                    overrides[key] = getattr(props, key)
        if overrides.get("bounce_source") is None:
            overrides["bounce_source"] = props.bounce_source.lower()
        if props.sun_shadows != "PRESET" and overrides.get("sun_shadows") is None:
            overrides["sun_shadows"] = props.sun_shadows.lower()
        camera = self.scene.camera
        if camera is not None:
            m = camera.matrix_world
            overrides.setdefault("focus", tuple(m.translation))
            overrides.setdefault("view_dir", tuple(-m.col[2].xyz))
        self.preset_name = preset or props.preset
        bounces = props.bounces if bounces is None else bounces  # the Render panel's, unless given
        if bounces < 0:
            raise BakeError(f"--bounces {bounces}: use 0 (direct light only) or more")
        self.settings = BakeSettings.preset(
            self.preset_name, texel_density=props.texel_density, page_size=props.page_size,
            padding=props.padding, bounces=bounces, **overrides)
        self.folder = output_folder(self.scene, output)
        self.uv_name = props.uv_name or "Lightmap"
        self.stem = lightmap_stem(self.scene)
        self.sky = sky_settings.spec_from_scene(self.scene, self.preset_name) if sky is SCENE_SKY else sky
        self._sun = None  # (sun object, its state before the bake, created by this bake)
        self.sky_stats = {}  # the report's "sky": the spec baked, the time-of-day fit's errors
        self.result = None
        self.layout = None
        self.warnings = []
        self.started = time.perf_counter()
        self.seconds = {}
        self._saved_uvs = []  # (object, previous UV values or None, previous page)
        self._saved_instancers = []  # (collection instance, its previous scale and offset)
        self._saved_evaluated = []  # (object, previous page, what write_evaluated_uvs returned)
        self._saved_nodes = []  # (object, what write_instance_values returned)
        self.phase, self.fraction = "starting", 0.0
        self.goal = goal  # a kernels.progressive.Goal: bake progressively (None: in one go)
        self.latest = None  # the progressive bake's newest level (set on the worker thread)

    # stage 1 (main)
    def gather(self):
        t = time.perf_counter()
        lightmap.validate_settings(self.settings)
        exr.check_output_folder(self.folder)
        self.view_layer.update()  # transforms a script has just set reach matrix_world
        self.targets, self.casters, self.shadow_only, warnings = snapshot.bake_objects(self.scene, self.view_layer)
        self.warnings += warnings
        depsgraph = bpy.context.evaluated_depsgraph_get()
        self.pieces, reasons, self.unlit_pieces = snapshot.collection_instances(depsgraph, self.targets, self.uv_name)
        self.shadow_only.update(reasons)
        if not self.targets and not self.pieces:
            raise BakeError("nothing to bake: no visible mesh object is included in the bake")
        if self.settings.bounces > 0:
            self._material_warnings()
        self.originals = [self._original(ob, depsgraph=depsgraph) for ob in self.targets]
        self.instancers = [None] * len(self.targets)  # per original: the collection instance it is a piece of
        for placed in self.pieces:
            parent, piece = placed.parent, placed.ob
            _, snap, loops = self._original(piece, placed.matrix)
            snap.name = placed.name
            if placed.index is None:
                block, instance = parent.instance_collection.name_full, parent.name_full
            else:  # every geometry-nodes instance of one object is an instance of its block
                block, instance = f"nodes: {piece.name_full}", f"{parent.name_full}#{placed.index}"
            snap.shared_layout = (block, instance, piece.name_full, piece.data.name_full)
            self.originals.append((piece, snap, loops))
            self.instancers.append(placed)
        self.cache_dir = cache_folder(self.folder)
        self.seconds["snapshot"] = time.perf_counter() - t

    def _original(self, ob, matrix=None, depsgraph=None):
        """(ob, snapshot of its own mesh at ``matrix`` or its own place, its loops), with the
        user's own lightmap UVs where the mesh has them; of its evaluated surface where that is
        what gets unwrapped (``snapshot.unwraps_evaluated``)."""
        evaluated = depsgraph is not None and snapshot.unwraps_evaluated(ob)
        if evaluated:
            snap, loops = snapshot.evaluated_original(ob, depsgraph, ob.zenith.resolution_scale)
        else:
            snap, loops = snapshot.original_mesh(ob, self.uv_name, ob.zenith.resolution_scale, matrix)
        snap.shared_layout = snapshot.shared_layout_key(ob)
        if not np.all(np.isfinite(snap.positions)):
            raise BakeError(f"{ob.name}: vertex coordinates are NaN or infinite; fix the mesh or its transform")
        if evaluated:
            return ob, snap, loops
        mesh = ob.data
        if writeback.CREATED_UV_KEY not in mesh and self.uv_name in mesh.uv_layers:
            if writeback.ORIGINAL_UV_KEY in mesh:
                values = np.asarray(mesh[writeback.ORIGINAL_UV_KEY], np.float32).reshape(-1, 2)
                snap.lightmap_uv = values[loops]
            else:
                snap.lightmap_uv = snapshot.loop_uv(mesh, self.uv_name, loops)
        return ob, snap, loops

    def _material_warnings(self):
        """Name the materials whose light the bounces do not model: light through transmissive
        surfaces, and the specular layer of objects that only cast shadows (baked objects'
        colours come from Cycles' colour bakes, ``surface``)."""

        def listed(names):
            return ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")

        clear = snapshot.transmissive(self.targets + self.casters)
        if clear:
            self.warnings.append(f"{listed(clear)}: Transmission above 0; light passing through them is not "
                                 "baked, only the light they reflect")
        glossy = snapshot.glossy_layers(self.casters)
        if glossy:
            self.warnings.append(f"{listed(glossy)}: a specular layer on objects that only cast shadows; "
                                 "light bounces off them diffusely with their Base Color")

    # stage 2 (worker)
    def unwrap(self, cancelled=lambda: False):
        t = time.perf_counter()
        meshes = [snap for _, snap, _ in self.originals if len(snap.triangles)]
        self.layout = lightmap.layout(meshes, self.settings, self.cache_dir, progress=self._progress)
        self.warnings += self.layout.warnings
        self.seconds["unwrap"] = time.perf_counter() - t

    # stage 3 (main)
    def apply_uvs_and_snapshot(self):
        t = time.perf_counter()
        depsgraph = bpy.context.evaluated_depsgraph_get()
        self._place_uvs(depsgraph)
        if self.sky is not None and self.sky.sun_light:
            sun, created = sky_sun.sun_object(self.scene, create=True)
            self._sun = (sun, sky_sun.sun_state(sun), created)
            sky_sun.drive_sun(sun, self.sky, cache_dir=self.cache_dir)
        depsgraph.update()
        self.meshes = [snapshot.evaluated_mesh(ob, depsgraph, self.uv_name, True) for ob in self.targets]
        self._shared_texel_warnings(self.meshes)
        pieces = [snapshot.instance_mesh(placed, self._instance_transform(placed), depsgraph, self.uv_name)
                  for placed in self.pieces]
        self.albedo_pages = self._surface_colors(self.meshes, pieces)
        self.meshes += pieces
        self.meshes += [snapshot.evaluated_mesh(ob, depsgraph, self.uv_name, False) for ob in self.casters]
        instanced, found = snapshot.instanced_surfaces(depsgraph, {p.key for p in self.pieces} |
                                                       {ob.name for ob in self.targets})
        self.meshes += instanced
        self._instanced_warnings(found)
        self.lights = snapshot.light_snapshots(self.scene, depsgraph, self.view_layer)
        self.seconds["snapshot"] += time.perf_counter() - t

    def _place_uvs(self, depsgraph):
        """Every laid-out surface's lightmap UVs where its materials read them: in its mesh, as an
        object's or an instancer's scale and offset, per geometry-nodes instance, or in a helper."""
        laid = [(entry, placed) for entry, placed in zip(self.originals, self.instancers) if len(entry[1].triangles)]
        self._node_values = {}  # {parent name: (parent, {instance index: (scale, offset)})}
        for k, ((ob, snap, loops), placed) in enumerate(laid):
            page, shared = self.layout.page[k], self.layout.shared[k]
            if placed is None and snapshot.unwraps_evaluated(ob):
                self._saved_evaluated.append((ob, ob.get(writeback.PAGE_KEY), writeback.write_evaluated_uvs(
                    ob, depsgraph, self.uv_name, self.layout.uv[k], loops, page)))
                continue
            parent = placed.parent if placed is not None and placed.index is None else None
            self._save_uvs(ob, parent)
            if placed is not None and placed.index is not None:
                values = self._node_values.setdefault(placed.parent.name_full, (placed.parent, {}))[1]
                values[placed.index] = (np.ones(2), np.zeros(2))  # the reference instance; else moved below
            member = self.layout.member_shared[k]
            if shared is None and member is not None:  # a piece of the same mesh as another piece
                writeback.set_uv_transform(ob, *self._udim_transform(member, page))
                ob[writeback.PAGE_KEY] = page
            elif shared is not None:  # the reference writes the mesh's UVs; this object moves them
                scale, offset = self._udim_transform(shared, page)
                if placed is None:
                    writeback.set_uv_transform(ob, scale, offset)
                    ob[writeback.PAGE_KEY] = page
                elif parent is not None:
                    writeback.set_uv_transform(parent, scale, offset, instance=True)
                else:
                    values[placed.index] = (scale, offset)
            elif ob.data.library is not None:
                self._move_linked_uvs(ob, snap, k)
            else:
                writeback.write_uvs(ob, self.uv_name, self.layout.uv[k], loops, page)
                writeback.clear_uv_transform(ob)
                if parent is not None:
                    writeback.clear_uv_transform(parent, instance=True)
        for parent, values in self._node_values.values():
            self._saved_nodes.append((parent, writeback.write_instance_values(parent, values)))

    def _udim_transform(self, moved, page):
        """(scale, offset) on UDIM UVs of a layout's (reference, scale, offset) between page UVs:
        from the reference's page to ``page``."""
        ref, scale, offset = moved
        return scale, offset + np.array([page - scale[0] * self.layout.page[ref], 0.0])

    def _instanced_warnings(self, found):
        """One line per kind of surface that casts shadows and bounces light but gets no lightmap."""
        for kind, names in found.items():
            for name in names:
                self.shadow_only.setdefault(name, f"a {kind}: no mesh of its own to keep lightmap UVs in")
            listed = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
            fix = ("Object > Apply > Make Instances Real gives them their own" if kind == "instance"
                   else "Object > Convert > Mesh gives them one")
            self.warnings.append(f"{len(names)} {kind} object(s) ({listed}) cast shadows and bounce light but "
                                 f"get no lightmap; {fix}")

    def _shared_texel_warnings(self, meshes):
        """One line per baked object whose evaluated surfaces repeat its lightmap UVs (modifiers that
        copy the mesh, other than the Array and Mirror unwrapped on their result, such as a
        Geometry Nodes join): those surfaces share texels, so they show one light."""
        for ob, m in zip(self.targets, meshes):
            if m.page is None or m.lightmap_uv is None:
                continue
            width, height = self.layout.pages[m.page]
            fraction = texels.shared_texel_fraction(m.lightmap_uv * np.array([width, height], np.float32),
                                                    width, height)
            if fraction > SHARED_TEXELS_WARNING:
                stack = ", ".join(md.name for md in ob.modifiers if md.show_render) or "its geometry"
                self.warnings.append(f"{ob.name}: {fraction:.0%} of its texels are shared by two surfaces, as "
                                     f"{stack} repeat its lightmap UVs; apply them (Ctrl+A) to give every copy "
                                     "its own light")

    def _instance_transform(self, placed):
        """(scale (2,), offset (2,)) that moves a placed piece's UVs to its instance's region."""
        if placed.index is None:
            return snapshot.uv_transform(placed.parent, snapshot.INSTANCE_SCALE_KEY, snapshot.INSTANCE_OFFSET_KEY)
        return self._node_values[placed.parent.name_full][1][placed.index]

    def _save_uvs(self, ob, parent=None):
        """Remember what the bake is about to change of ``ob``, its mesh and the collection instance
        ``parent`` it is a piece of, for ``rollback``."""
        if parent is not None:
            self._saved_instancers.append((parent, snapshot.uv_transform(parent, snapshot.INSTANCE_SCALE_KEY,
                                                                         snapshot.INSTANCE_OFFSET_KEY)))
        mesh = ob.data
        layer = mesh.uv_layers.get(self.uv_name)
        previous = None
        if layer is not None:
            previous = np.empty(len(mesh.loops) * 2, np.float32)
            layer.uv.foreach_get("vector", previous)
        self._saved_uvs.append((ob, previous, ob.get(writeback.PAGE_KEY), writeback.CREATED_UV_KEY in mesh,
                                writeback.ORIGINAL_UV_KEY in mesh, snapshot.uv_transform(ob)))

    def _move_linked_uvs(self, ob, snap, k):
        """A mesh linked from a library keeps its own UVs: the object's scale and offset move them
        to its place in the atlas."""
        if not self.layout.kept[k]:
            raise BakeError(f"{ob.name}: its mesh is linked from {ob.data.library.filepath} and its "
                            f"{self.uv_name!r} UV map overlaps or leaves [0, 1]; make it local or fix the asset")
        own, placed = snap.lightmap_uv.reshape(-1, 2), self.layout.uv[k].reshape(-1, 2)
        span = np.maximum(own.max(axis=0) - own.min(axis=0), 1e-12)
        scale = (placed.max(axis=0) - placed.min(axis=0)) / span
        offset = placed.min(axis=0) - scale * own.min(axis=0) + np.array([self.layout.page[k], 0.0])
        writeback.set_uv_transform(ob, scale, offset)
        ob[writeback.PAGE_KEY] = self.layout.page[k]

    def _surface_colors(self, meshes, pieces):
        """Where a baked surface's material is not of plain values, every baked surface's albedo and
        emission per triangle, and the pages' albedo per texel, from Cycles' colour bakes
        (``surface``); None (the socket values stand) where every material is plain.  ``meshes``:
        the targets' snapshots; ``pieces``: the collection instances' pieces' snapshots."""
        piece_objects = [placed.ob for placed in self.pieces]
        if not surface.needs_color_bake(self.targets + piece_objects, albedo=self.settings.bounces > 0):
            return None
        entries = [(ob, m, snapshot.uv_transform(ob)) for ob, m in zip(self.targets, meshes)]
        entries += [(placed.ob, m, _composed(snapshot.uv_transform(placed.ob), self._instance_transform(placed)))
                    for placed, m in zip(self.pieces, pieces)]
        entries = [e for e in entries if e[1].page is not None and e[1].lightmap_uv is not None]
        own = [(ob, m) for ob, m, (scale, offset) in entries  # baked on their own UVs
               if ob.type == "MESH" and np.all(scale == 1.0) and not offset.any()]
        with _in_scene(self.scene, [ob for ob, _ in own if ob in piece_objects]):
            colors, baked = surface.surface_colors(self.scene, [ob for ob, _ in own], [m.page for _, m in own],
                                                   self.layout.pages, self.uv_name)
        pages = [np.zeros((h, w, 3), np.float32) if c is None else c[0] for c, (w, h) in zip(colors, self.layout.pages)]
        sources = {ob.data.name_full for ob, _ in own if ob.name in baked}
        for ob, m, transform in entries:
            uv_px = m.lightmap_uv * np.array(self.layout.pages[m.page], np.float32)
            mine = any(o is ob and n is m for o, n in own)
            if not mine and ob.type == "MESH" and ob.data.name_full in sources:
                # The same mesh and materials: the colours its reference was baked with.
                albedo, emission, covered, texel = surface.resample_shared(colors, self.layout.pages, m.page, uv_px,
                                                                           *transform)
                m.albedo, region = surface.triangle_means(albedo, covered, uv_px)
                m.emission, _ = surface.triangle_means(emission, covered, uv_px)
                pages[m.page].reshape(-1, 3)[texel] = region.reshape(-1, 3)[texel]
            elif not mine or ob.name not in baked:  # its socket values stand, on its own texels too
                pages[m.page] = surface.paint_triangles(pages[m.page], uv_px, m.albedo)
            else:
                _, emission, covered = colors[m.page]
                m.albedo, pages[m.page] = surface.triangle_means(pages[m.page], covered, uv_px)
                m.emission, _ = surface.triangle_means(emission, covered, uv_px)
        return pages

    # stage 4 (worker)
    def trace(self, cancelled=lambda: False):
        args = dict(progress=self._progress, cancelled=cancelled, sky=self.sky, cache_dir=self.cache_dir,
                    albedo_pages=self.albedo_pages)
        if self.goal is None:
            self.take_result(lightmap.bake(self.meshes, self.lights, self.settings, self.layout.pages, **args))
            return
        refined = progressive.refine(self.meshes, self.lights, self.settings, self.layout.pages, goal=self.goal,
                                     on_level=self._on_level, **args)
        self.take_result(refined.result)

    def _on_level(self, level):
        self.latest = level

    def show_level(self, level):
        """A progressive bake's level in the materials now, in place of the one before (main thread)."""
        image = writeback.load_lightmap_image(writeback.write_pages(self.folder, self.stem, level.result.pages)[0])
        self._wire(image)

    def keep_latest(self):
        """After Esc or a failure mid-refinement: the newest level shown is the bake's result."""
        self.result = None
        self.take_result(self.latest.result)
        self.finish()

    def inputs(self) -> farm.BakeInputs:
        """Stages 1-3 (gather, unwrap, UVs and snapshot): what stage 4 bakes, for a farm's tasks."""
        self.gather()
        self.unwrap()
        self.apply_uvs_and_snapshot()
        return farm.BakeInputs(self.meshes, self.lights, self.settings, self.layout.pages, self.sky,
                               self.albedo_pages)

    def take_result(self, result):
        """Stage 4's result, from this machine's bake or a farm's light task."""
        self.result = result
        # The setting, and per sun what it came to ("auto" picks rays or a map by cost).
        self.result.stats["sun_shadow_methods"] = self.result.stats.pop("sun_shadows", {})
        self.result.stats["sun_shadows"] = self.settings.sun_shadows
        self.warnings += self.result.warnings

    # stage 5 (main)
    def finish(self):
        t = time.perf_counter()
        files = writeback.write_pages(self.folder, self.stem, self.result.pages)
        image = writeback.load_lightmap_image(files[0])
        self._wire(image)
        self._finish_sky(image)
        self.keep_uvs()
        self.seconds["write"] = time.perf_counter() - t
        self.files = files
        self.scene.zenith.last_report = self.summary()

    def _wire(self, image):
        """Every baked surface's materials read ``image`` (the lightmap) through its UVs."""
        show = self.scene.zenith.show_baked
        pieces = list({placed.ob.name_full: placed.ob for placed in self.pieces}.values())
        writeback.mark_lightmapped(self.scene, self.targets + [p.parent for p in self.pieces if p.index is None],
                                   self.unlit_pieces)
        for ob in self.targets + pieces:
            writeback.ensure_material_slot(ob)
            for slot in ob.material_slots:
                if slot.material is not None:
                    writeback.wire_material(slot.material, image, self.uv_name, show)

    def _finish_sky(self, lightmap_image):
        """PRT pages and their node group (relightable sky), or plain baked sky; the World follows."""
        sky_settings.spec_to_scene(self.scene, self.sky)  # the panel shows what was baked
        if self._sun is not None:
            self.scene.zenith.sky.sun_object = self._sun[0]
        materials = {slot.material for ob in self.targets + [p.ob for p in self.pieces]
                     for slot in ob.material_slots if slot.material}
        if self.sky is not None:
            self.sky_stats = {"spec": json.loads(self.sky.to_json())}
        if self.sky is None:
            for mat in materials:
                sky_prt.unwire_prt(mat)
            return
        pages = self.result.transfer_pages or []
        if self.sky.prt and any(p is not None for p in pages):
            files = sky_prt.write_transfer_pages(self.folder, self.stem, pages)
            images = sky_prt.load_transfer_images(files)
            coloured = next(p for p in pages if p is not None).ndim == 4
            # Only materials of objects the sky reaches get the sky node (and their pages).
            dark = set(self.result.stats.get("sky_unreached_objects", []))
            lit = {slot.material for ob in self.targets + [p.ob for p in self.pieces] if ob.name not in dark
                   for slot in ob.material_slots if slot.material}
            for mat in materials:
                if mat in lit:
                    sky_prt.wire_prt(mat, images, self.uv_name, self.sky.bands, coloured=coloured)
                else:
                    sky_prt.unwire_prt(mat)
            sky_relight.store_spec(self.scene, self.sky)
            if getattr(self.sky, "time_hours", None) is not None:
                # Start the relightable sky at the baked time; scrubbing moves it from there.
                self.scene.zenith.time_of_day = float(self.sky.time_hours)
            sky_relight.update_sky_time(self.scene, self.sky)
            fit = sky_relight.sky_fit(self.scene, self.sky)
            self.sky_stats["fit"] = {"fit_error": fit.fit_error, "holdout_error": fit.holdout_error,
                                     "level_error": fit.level_error, "bands": fit.bands, "degree": fit.degree}
        else:
            for mat in materials:
                sky_prt.unwire_prt(mat)
            sky_relight.store_spec(self.scene, self.sky)
        sky_world.set_sky_world(self.scene, self.sky, sky_image_path(self.scene, self.folder))

    def keep_uvs(self):
        """The UVs stage 3 wrote stay: the helper meshes they replaced go, and rollback no longer
        touches them (the end of a bake, or of Unwrap)."""
        for _, _, (_, previous) in self._saved_evaluated:
            writeback.forget_helper(previous)
        for _, (_, previous) in self._saved_nodes:
            writeback.forget_helper(previous)
        self._saved_evaluated, self._saved_uvs, self._saved_instancers, self._saved_nodes = [], [], [], []

    def rollback(self):
        """Put every UV map this job touched, and the sun light it drove, back as they were."""
        if self._sun is not None:
            sun, state, created = self._sun
            if created:
                light = sun.data
                bpy.data.objects.remove(sun)
                bpy.data.lights.remove(light)
            else:
                sky_sun.restore_sun(sun, state)
                self.view_layer.update()  # its matrix_world from the channels put back
            self._sun = None
        for ob, before in reversed(self._saved_nodes):
            writeback.restore_instance_values(ob, before)
        self._saved_nodes = []
        for ob, page, before in reversed(self._saved_evaluated):
            writeback.restore_evaluated_uvs(ob, before)
            if page is None:
                ob.pop(writeback.PAGE_KEY, None)
            else:
                ob[writeback.PAGE_KEY] = page
        self._saved_evaluated = []
        for parent, (scale, offset) in reversed(self._saved_instancers):
            writeback.set_uv_transform(parent, scale, offset, instance=True)
        self._saved_instancers = []
        for ob, previous, page, created, original, (scale, offset) in reversed(self._saved_uvs):
            writeback.set_uv_transform(ob, scale, offset)
            mesh = ob.data
            if mesh.library is not None:
                continue
            layer = mesh.uv_layers.get(self.uv_name)
            if previous is None:
                if layer is not None:
                    mesh.uv_layers.remove(layer)
            elif layer is not None:
                layer.uv.foreach_set("vector", previous)
            if not created and writeback.CREATED_UV_KEY in mesh:
                del mesh[writeback.CREATED_UV_KEY]
            if not original and writeback.ORIGINAL_UV_KEY in mesh:
                del mesh[writeback.ORIGINAL_UV_KEY]
            if page is None:
                ob.pop(writeback.PAGE_KEY, None)
            else:
                ob[writeback.PAGE_KEY] = page
            mesh.update()
        self._saved_uvs = []

    def _progress(self, phase, fraction):
        self.phase, self.fraction = phase, fraction

    def report(self) -> dict:
        stats = dict(self.result.stats) if self.result else {}
        phases = dict(self.seconds)
        phases.update(stats.pop("phase_seconds", {}))
        return {
            "preset": self.preset_name,
            "seconds_total": time.perf_counter() - self.started,
            "phase_seconds": phases,
            "unwrapped_meshes": self.layout.unwrapped if self.layout else 0,
            "baked_objects": [ob.name for ob in getattr(self, "targets", [])]
                             + [placed.name for placed in getattr(self, "pieces", [])],
            "shadows_only_objects": getattr(self, "shadow_only", {}),  # name: why it gets no lightmap
            "files": getattr(self, "files", []),
            "warnings": self.warnings,
            **({"sky": self.sky_stats} if self.sky_stats else {}),
            **stats,
        }

    def summary(self) -> str:
        r = self.report()
        return (f"{r['texels']} texels, {len(r['pages'])} page(s), "
                f"{r['rays']['direct_rays_per_second'] / 1e6:.2f} Mrays/s, {r['seconds_total']:.1f} s")

    def run_blocking(self, cancelled=lambda: False):
        """All stages on this thread (background mode and the command line); ``cancelled()``
        True stops it at the next check, the scene and the files as they were."""
        try:
            self.gather()
            self.unwrap(cancelled)
            self.apply_uvs_and_snapshot()
            self.trace(cancelled)
            if cancelled():
                raise lightmap.Cancelled()
            self.finish()
        except BaseException:
            self.rollback()
            raise
        return self.report()


def _composed(inner, outer):
    """(scale, offset) of UV -> outer(inner(UV)), each a (scale (2,), offset (2,)) map."""
    return inner[0] * outer[0], outer[0] * inner[1] + outer[1]


@contextlib.contextmanager
def _in_scene(scene, objects):
    """``objects`` (collection instances' pieces, kept out of the scene) linked into ``scene`` for
    the length of the block, so Cycles can bake their colours; unlinked again after."""
    linked = [ob for ob in objects if scene not in ob.users_scene]
    for ob in linked:
        scene.collection.objects.link(ob)
    try:
        yield
    finally:
        for ob in linked:
            scene.collection.objects.unlink(ob)


def write_report(path: str, report: dict) -> None:
    with open(path, "w") as f:
        json.dump(report, f, indent=2, default=float)
