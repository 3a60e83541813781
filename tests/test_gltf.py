"""A baked level through Blender's own glTF exporter, the Khronos validator and a real browser.

The browser test runs Debian's chromium headless (WebGL through SwiftShader) on viewer/ with
three.js from viewer/package.json; CI installs both (.ci/run).  Where either is missing the
test skips with one line saying which.
"""

import base64
import functools
import http.server
import json
import os
import shutil
import struct
import subprocess
import sys
import threading

import bpy
import numpy as np
import pytest

import view

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VIEWER = os.path.join(ROOT, "viewer")
RESOLUTION = (160, 120)
SUPERSAMPLE = 4


def glb_json(path):
    """The JSON chunk of a .glb file."""
    with open(path, "rb") as f:
        data = f.read()
    length = struct.unpack("<I", data[12:16])[0]
    return json.loads(data[20:20 + length])


def _baked_demo_level(tmp_path, diffuse=False):
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    sys.path.insert(0, os.path.join(ROOT, "demo"))
    import level

    level.build(1, diffuse=diffuse)
    bpy.context.scene.zenith.texel_density = 6.0
    bpy.context.scene.zenith.page_size = 128  # several pages, and materials shared across them
    BakeJob(bpy.context, "draft", str(tmp_path / "lightmaps"), bounces=1).run_blocking()
    camera = view.add_cameras([((8, -9, 6.5), (0, 0, 0.8))])[0]
    bpy.context.scene.camera = camera
    bpy.context.scene.render.resolution_x, bpy.context.scene.render.resolution_y = RESOLUTION
    return camera


def _tool(name, hint):
    found = shutil.which(name)
    if found is None:
        pytest.skip(f"{name} not found: {hint}")
    return found


def _validate(glb):
    node = _tool("node", "install Node.js (CI has it)")
    if not os.path.isdir(os.path.join(VIEWER, "node_modules", "gltf-validator")):
        pytest.skip("viewer/node_modules missing: run `npm ci` in viewer/ (.ci/run does)")
    run = subprocess.run([node, os.path.join(VIEWER, "validate.mjs"), glb], capture_output=True, text=True)
    report = json.loads(run.stdout.strip().splitlines()[-1])
    print(f"glTF-Validator: {report['numErrors']} errors, {report['numWarnings']} warnings, "
          f"{report['numInfos']} infos; {report['messages'][:6]}")
    return report


@pytest.mark.cycles
def test_the_baked_demo_level_exports_through_blender_s_gltf_exporter(zenith, empty_scene, tmp_path):
    """File > Export > glTF 2.0 on a baked level: it used to fail on the UDIM lightmap image.
    Each material is the user's own surface (no Zenith node is exported) plus MOZ_lightmap on
    the exported index of the Lightmap UV map; the scene's materials are as they were after;
    the file passes the Khronos glTF-Validator with no errors."""
    from bl_ext.user_default.zenith.addon import gltf

    _baked_demo_level(tmp_path)
    mixes = {m.name: m.node_tree.nodes["Zenith Mix"].outputs[0].links[0].to_node.name
             for m in bpy.data.materials if m.node_tree and "Zenith Mix" in m.node_tree.nodes}
    assert mixes
    glb = str(tmp_path / "level.glb")
    assert bpy.ops.export_scene.gltf(filepath=glb, export_format="GLB") == {"FINISHED"}  # as File > Export does
    data = glb_json(glb)
    assert "MOZ_lightmap" in data["extensionsUsed"]
    uv_index = bpy.data.objects["Cube"].data.uv_layers.find("Lightmap")
    for material in data["materials"]:
        lightmap = material["extensions"]["MOZ_lightmap"]
        assert lightmap["texCoord"] == uv_index
        assert data["textures"][lightmap["index"]]["sampler"] is not None
        assert "emissiveTexture" not in material  # Zenith's Emission mix stays home
    pages = gltf.lightmap_pages()
    assert len(pages) > 1
    # A material on several pages is exported once per page, each with its page's texture.
    assert {m["name"] for m in data["materials"]} == set(mixes)
    per_material = {}
    for m in data["materials"]:
        per_material.setdefault(m["name"], set()).add(m["extensions"]["MOZ_lightmap"]["index"])
    assert len(set().union(*per_material.values())) == len(pages)
    assert any(len(indices) > 1 for indices in per_material.values())
    after = {m.name: m.node_tree.nodes["Zenith Mix"].outputs[0].links[0].to_node.name
             for m in bpy.data.materials if m.node_tree and "Zenith Mix" in m.node_tree.nodes}
    assert after == mixes
    assert _validate(glb)["numErrors"] == 0
    _encoding_losses(pages)


# Measured on the demo level's first draft page (6 texels/m, 128-texel pages): relative RMSE of the
# decoded page against the half-float EXR over its lit texels.
ENCODING_LOSS = {"hdr": 0.0023, "rgbm": 0.0016, "srgb": 0.0079}


def _encoding_losses(pages):
    from bl_ext.user_default.zenith.addon import gltf
    from bl_ext.user_default.zenith.kernels import hdr

    page = pages[0]
    lit = page.max(axis=-1) > 0
    for encoding in hdr.ENCODINGS:
        pixels, value_range = hdr.encode(page, encoding)
        back = hdr.decode(pixels, encoding, value_range)
        loss = float(np.sqrt(np.mean((back[lit] - page[lit]) ** 2)) / page[lit].mean())
        size = len(hdr.radiance_file(page)) if encoding == "hdr" else len(gltf.png_bytes(pixels))
        print(f"{encoding}: decoded page against the EXR {loss:.5f}, {size / lit.size:.2f} bytes per texel")
        assert loss < 1.5 * ENCODING_LOSS[encoding], (encoding, loss)


def _serve(folder):
    server = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(http.server.SimpleHTTPRequestHandler, directory=folder))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def browser_pixels(site, model, width, height, attempts=3):
    """The viewer's linear float render of ``model`` from its first camera: (H, W, 4), rows from
    the top.  Headless chromium dumps the page when its virtual time runs out; on a busy
    machine the textures may not have decoded by then, so it tries again with more time."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium not found: apt-get install chromium (.ci/run does)")
    server = _serve(site)
    url = f"http://127.0.0.1:{server.server_address[1]}/index.html?model={model}&width={width}&height={height}&readback=1"
    try:
        for attempt in range(attempts):
            run = subprocess.run([chromium, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                                  "--enable-unsafe-swiftshader", "--disable-gpu-sandbox",
                                  f"--virtual-time-budget={30000 * 4 ** attempt}", f"--window-size={width},{height}",
                                  "--dump-dom", url], capture_output=True, text=True, timeout=300)
            start = run.stdout.find('<pre id="pixels">')
            if start >= 0:
                break
    finally:
        server.shutdown()
    assert start >= 0, f"the viewer wrote no pixels: {run.stdout[-300:]} {run.stderr[-600:]}"
    text = run.stdout[start + len('<pre id="pixels">'):run.stdout.index("</pre>", start)]
    return np.frombuffer(base64.b64decode(text), np.float32).reshape(height, width, 4)


@pytest.mark.cycles
@pytest.mark.parametrize("encoding", ["hdr", "srgb"])
def test_a_browser_shows_the_exported_lightmap_as_blender_does(zenith, empty_scene, tmp_path, encoding):
    """The baked demo level exported as .glb, shown by viewer/ (three.js, MOZ_lightmap as its
    lightMap) in headless chromium from the file's camera, tone mapping off, linear output,
    against Cycles rendering the same camera from the lightmap alone: relative RMSE over the
    pixels both cover at most 0.05.  The level's materials are diffuse only: three.js takes a
    specular layer's share out of the lightmap's diffuse light (6% darker with Blender's
    default Principled BSDF), as Cycles' path tracer does, where Zenith's Emission shows
    albedo x lightmap."""
    from bl_ext.user_default.zenith.addon import gltf

    camera = _baked_demo_level(tmp_path, diffuse=True)
    site = tmp_path / "site"
    site.mkdir()
    for name in ("index.html", "viewer.js", "node_modules"):
        os.symlink(os.path.join(VIEWER, name), site / name)
    if not os.path.isdir(os.path.join(VIEWER, "node_modules", "three")):
        pytest.skip("viewer/node_modules missing: run `npm ci` in viewer/ (.ci/run does)")
    gltf.export_gltf(str(site / "level.glb"), encoding)
    # Both renders average each pixel's area: the browser's at 4 x 4 samples, Cycles' with a box filter.
    fine = browser_pixels(str(site), "level.glb", RESOLUTION[0] * SUPERSAMPLE, RESOLUTION[1] * SUPERSAMPLE)
    seen = fine.reshape(RESOLUTION[1], SUPERSAMPLE, RESOLUTION[0], SUPERSAMPLE, 4).mean(axis=(1, 3))
    view.show_only([ob for ob in bpy.context.scene.objects if ob.type == "MESH"])
    bpy.context.scene.cycles.pixel_filter_type, bpy.context.scene.cycles.filter_width = "BOX", 1.0
    blender = view.lightmap_views([camera], str(tmp_path), "blender", samples=16, resolution=RESOLUTION,
                                  normals=False)
    ours = [(seen, None)]
    masks = view.covered([ours, blender])
    error, _ = view.relative_rmse(ours, blender, masks)
    print(f"{encoding}: browser against Blender, relative RMSE {error:.4f} over {int(masks[0].sum())} pixels; "
          f".glb {os.path.getsize(site / 'level.glb') / 1e6:.2f} MB")
    assert masks[0].sum() > 0.15 * RESOLUTION[0] * RESOLUTION[1]
    assert error < 0.05


def test_the_command_line_bakes_and_exports_in_one_run_and_fails_in_one_line(zenith, empty_scene, tmp_path):
    """``bake ... --export level.glb`` writes the .glb after the bake; a path the exporter cannot
    write fails before any baking, in one line; ``export`` of a scene never baked writes plain
    glTF with a one-line warning."""
    from scenes import add_light, small_room
    from test_workflow import run_cli

    small_room()
    add_light("AREA_SQUARE")
    blend = tmp_path / "level.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    missing = run_cli("bake", str(blend), "--preset", "draft", "--export", str(tmp_path / "no" / "level.glb"),
                      cwd=tmp_path)
    assert missing.returncode == 1
    assert missing.stderr.strip().splitlines()[-1] == (
        f"zenith: error: {tmp_path / 'no' / 'level.glb'}: the folder {tmp_path / 'no'} does not exist")
    assert "zenith: direct" not in missing.stderr
    plain = run_cli("export", str(blend), "--out", str(tmp_path / "plain.glb"), cwd=tmp_path)
    assert plain.returncode == 0, plain.stderr
    assert "zenith: warning: the scene has no Zenith lightmap" in plain.stderr
    assert "MOZ_lightmap" not in glb_json(tmp_path / "plain.glb").get("extensionsUsed", [])
    baked = run_cli("bake", str(blend), "--preset", "draft", "--output", str(tmp_path / "maps"),
                    "--export", str(tmp_path / "level.glb"), "--lightmap-encoding", "rgbm", cwd=tmp_path)
    assert baked.returncode == 0, baked.stderr
    data = glb_json(tmp_path / "level.glb")
    assert {m["extensions"]["MOZ_lightmap"]["extras"]["encoding"] for m in data["materials"]} == {"rgbm"}


def glb_accessor(path, data, index):
    """Accessor ``index`` of a .glb file as a float32 array (count, components)."""
    with open(path, "rb") as f:
        raw = f.read()
    length = struct.unpack("<I", raw[12:16])[0]
    binary = raw[20 + length + 8:]
    accessor = data["accessors"][index]
    view_ = data["bufferViews"][accessor["bufferView"]]
    start = view_.get("byteOffset", 0) + accessor.get("byteOffset", 0)
    width = {"VEC2": 2, "VEC3": 3}[accessor["type"]]
    return np.frombuffer(binary, np.float32, accessor["count"] * width, start).reshape(-1, width)


def test_objects_that_share_a_mesh_export_each_with_its_own_lightmap_uvs(zenith, empty_scene, tmp_path):
    """Linked duplicates share one Blender mesh; each node's exported Lightmap TEXCOORD is its
    own region (the shared UVs moved by its lightmap scale and offset), so a glTF client shows
    each its own light."""
    from bl_ext.user_default.zenith.addon import snapshot
    from scenes import box, diffuse_material

    first = box("First", (1, 1, 1), (0, 0, 0), material=diffuse_material("Kit"))
    copies = [first]
    for k in (1, 2):
        ob = bpy.data.objects.new(f"Copy {k}", first.data)
        bpy.context.scene.collection.objects.link(ob)
        ob.location, ob.scale = (3 * k, 0, 0), (1 + k, 1 + k, 1 + k)
        copies.append(ob)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    bpy.context.scene.collection.objects.link(sun)
    assert bpy.ops.zenith.bake(output=str(tmp_path / "lightmaps")) == {"FINISHED"}
    glb = str(tmp_path / "shared.glb")
    assert bpy.ops.export_scene.gltf(filepath=glb, export_format="GLB") == {"FINISHED"}
    data = glb_json(glb)
    layer = first.data.uv_layers.find("Lightmap")
    shared = np.empty(len(first.data.loops) * 2, np.float32)
    first.data.uv_layers["Lightmap"].uv.foreach_get("vector", shared)
    regions = []
    for node in data["nodes"]:
        if "mesh" not in node:
            continue
        ob = bpy.data.objects[node["name"]]
        scale, offset = snapshot.uv_transform(ob)
        own = shared.reshape(-1, 2) * scale + offset
        (primitive,) = data["meshes"][node["mesh"]]["primitives"]
        uv = glb_accessor(glb, data, primitive["attributes"][f"TEXCOORD_{layer}"])
        uv = uv * np.array([1.0, -1.0]) + np.array([0.0, 1.0])  # glTF's V runs down
        # The exporter splits corners by UV seams; each exported UV is one of the object's own.
        nearest = np.min(np.linalg.norm(uv[:, None] - own[None], axis=2), axis=1)
        assert nearest.max() < 1e-5, node["name"]
        regions.append((uv.min(axis=0), uv.max(axis=0)))
    assert len(regions) == 3
    for i in range(3):
        for j in range(i + 1, 3):
            (lo_i, hi_i), (lo_j, hi_j) = regions[i], regions[j]
            assert np.any(hi_i <= lo_j + 1e-6) or np.any(hi_j <= lo_i + 1e-6), "regions overlap"


def test_collection_instances_export_each_with_its_own_lightmap_region(zenith, empty_scene, tmp_path):
    """Three instances of a two-piece kit: every exported piece node reads its own instance's
    region (the piece's UVs moved by its instancer's scale and offset) on its own page."""
    from bl_ext.user_default.zenith.addon import snapshot
    from test_real_levels import kit_collection, place

    kit = kit_collection(bpy.data.materials.new("Kit"))
    for k, name in enumerate(("A", "B", "C")):
        place(kit, name, (4 * k, 0, 0), scale=1 + 0.5 * k)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    bpy.context.scene.collection.objects.link(sun)
    bpy.context.scene.zenith.page_size = 64  # instances on several pages
    assert bpy.ops.zenith.bake(output=str(tmp_path / "lightmaps")) == {"FINISHED"}
    glb = str(tmp_path / "kit.glb")
    assert bpy.ops.export_scene.gltf(filepath=glb, export_format="GLB") == {"FINISHED"}
    data = glb_json(glb)
    seen, regions = 0, []
    for parent in data["nodes"]:
        if parent.get("name") not in ("A", "B", "C"):
            continue
        scale, offset = snapshot.uv_transform(bpy.data.objects[parent["name"]], snapshot.INSTANCE_SCALE_KEY,
                                              snapshot.INSTANCE_OFFSET_KEY)
        for child in parent["children"]:
            node = data["nodes"][child]
            piece = bpy.data.objects[node["name"].split(".")[0]]
            layer = piece.data.uv_layers.find("Lightmap")
            shared = np.empty(len(piece.data.loops) * 2, np.float32)
            piece.data.uv_layers["Lightmap"].uv.foreach_get("vector", shared)
            own = shared.reshape(-1, 2) * scale + offset
            (primitive,) = data["meshes"][node["mesh"]]["primitives"]
            uv = glb_accessor(glb, data, primitive["attributes"][f"TEXCOORD_{layer}"])
            uv = uv * np.array([1.0, -1.0]) + np.array([0.0, 1.0])
            assert np.min(np.linalg.norm(uv[:, None] - own[None], axis=2), axis=1).max() < 1e-5
            page = int(np.floor(np.median(own[:, 0])))
            texture = data["materials"][primitive["material"]]["extensions"]["MOZ_lightmap"]["index"]
            assert data["textures"][texture]["name"].endswith(str(1001 + page)) or \
                data["images"][data["textures"][texture]["source"]]["name"].endswith(str(1001 + page))
            regions.append((page, uv.min(axis=0), uv.max(axis=0)))
            seen += 1
    assert seen == 6
    assert len({(p, tuple(np.round(lo, 4))) for p, lo, _ in regions}) == 6  # six distinct regions


def test_an_array_and_a_curve_export_the_lightmap_uvs_of_their_evaluated_surface(zenith, empty_scene, tmp_path):
    """Surfaces unwrapped evaluated (an Array's copies, a filled curve) carry their lightmap UVs
    only on the evaluated surface: exported with Apply Modifiers (the command line's export does),
    each node's MOZ_lightmap names the TEXCOORD that holds exactly those UVs; without it, one
    warning line per object and no MOZ_lightmap pointing at UVs that are not there."""
    from bl_ext.user_default.zenith.addon import gltf
    from scenes import box, diffuse_material

    fence = box("Fence", (1, 0.2, 1), (0, 0, 0.5), material=diffuse_material("Fence"))
    fence.modifiers.new("Array", "ARRAY").count = 3
    bpy.ops.curve.primitive_bezier_circle_add(radius=0.6, location=(3, 0, 2))
    disc = bpy.context.object
    disc.data.dimensions, disc.data.fill_mode = "2D", "BOTH"
    disc.data.materials.append(diffuse_material("Disc"))
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    bpy.context.scene.collection.objects.link(sun)
    assert bpy.ops.zenith.bake(output=str(tmp_path / "lightmaps")) == {"FINISHED"}
    glb = str(tmp_path / "evaluated.glb")
    assert gltf.export_gltf(glb) == []
    data = glb_json(glb)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    for node in (n for n in data["nodes"] if "mesh" in n):
        ob = bpy.data.objects[node["name"]]
        mesh = ob.evaluated_get(depsgraph).to_mesh()
        own = np.empty(len(mesh.loops) * 2, np.float32)
        mesh.uv_layers["Lightmap"].uv.foreach_get("vector", own)
        ob.evaluated_get(depsgraph).to_mesh_clear()
        for primitive in data["meshes"][node["mesh"]]["primitives"]:
            lightmap = data["materials"][primitive["material"]]["extensions"]["MOZ_lightmap"]
            uv = glb_accessor(glb, data, primitive["attributes"][f"TEXCOORD_{lightmap['texCoord']}"])
            uv = uv * np.array([1.0, -1.0]) + np.array([0.0, 1.0])
            assert np.min(np.linalg.norm(uv[:, None] - own.reshape(-1, 2)[None], axis=2), axis=1).max() < 1e-5
    plain = str(tmp_path / "plain.glb")
    assert bpy.ops.export_scene.gltf(filepath=plain, export_format="GLB") == {"FINISHED"}
    assert not any("MOZ_lightmap" in m.get("extensions", {}) for m in glb_json(plain)["materials"])


@pytest.mark.cycles
def test_the_baked_modular_level_exports_and_validates(zenith, empty_scene, tmp_path):
    """demo/modular.py (kit instances, linked crates, an Array, a Mirror, a curve, text), baked and
    exported from the command line's path: every material carries MOZ_lightmap, every node with
    a mesh names a TEXCOORD it has, and the Khronos glTF-Validator reports no errors."""
    from bl_ext.user_default.zenith.addon import gltf
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    sys.path.insert(0, os.path.join(ROOT, "demo"))
    import modular

    modular.build()
    BakeJob(bpy.context, "draft", str(tmp_path / "lightmaps"), bounces=1).run_blocking()
    glb = str(tmp_path / "modular.glb")
    assert gltf.export_gltf(glb) == []
    data = glb_json(glb)
    meshes = [data["meshes"][n["mesh"]] for n in data["nodes"] if "mesh" in n]
    assert len(meshes) >= 22 + 7  # instanced pieces, crates, colonnade, gate, pipe, sign
    for mesh in meshes:
        for primitive in mesh["primitives"]:
            lightmap = data["materials"][primitive["material"]]["extensions"]["MOZ_lightmap"]
            assert f"TEXCOORD_{lightmap['texCoord']}" in primitive["attributes"], mesh["name"]
    assert _validate(glb)["numErrors"] == 0
