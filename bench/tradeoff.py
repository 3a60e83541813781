"""Speed against accuracy: Zenith's presets and Cycles' bake at 16-1024 samples, one process, same UVs.

    .venv/bin/python bench/tradeoff.py [--scenes cornell,window,level,level_380k] [--bounces 3] [--reference 4096]
                                       [--reference cornell=16384,window=4096] [--references-only]
                                       [--repeats 3] [--repeat-seconds 10]

Each scene is laid out once by Zenith (its Lightmap UVs), then baked by Zenith
at draft, preview and production and by Cycles' Diffuse bake (Direct +
Indirect, Color off, the same bounce limit, every sample at every texel: no
adaptive sampling) at 16, 64, 256 and 1024 samples.
Every timed bake, of either engine, runs again until it has run --repeats times
or its runs have taken --repeat-seconds in all, and its time is the median of
its runs: a bake of a second varies by about 25% from run to run on a 2-core
machine, and the first bake in the process pays one-off costs.  Both engines
are deterministic for a fixed seed, so every run gives the same image.
Every result is scored by what cameras see: the scene rendered from three fixed
cameras through the lightmap alone (tests/view.py), against the same render of a
converged reference page, relative RMSE over covered pixels; beside it per texel,
over every texel inside a triangle and over the best 98% (raw and net of the
reference's noise).  The reference is Cycles at --reference samples (one count, or one per scene; every
sample at every texel, in two halves with seeds 0 and 1, whose difference
measures the reference's own noise: errors near it are the reference's, not the
candidate's; the timed Cycles bakes use seed 2), cached in bench/cache/ so it is
made once.
Prints a table, writes
bench/out/tradeoff/tradeoff.json, bench/results/tradeoff.json and
docs/tradeoff.png (error against seconds, log-log).
matplotlib is used for the plot only (bench/requirements.txt), never by the add-on.
"""

import argparse
import hashlib
import json
import math
import os
import statistics
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "demo"))
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, ROOT)  # tests/scenes.py reads texel coverage with kernels/

CYCLES_SAMPLES = (16, 64, 256, 1024)
PRESETS = ("draft", "preview", "production")


def cornell_box():
    """The Cornell box, published geometry (Cornell Program of Computer Graphics), mm -> m."""
    import bpy

    from scenes import diffuse_material, emission_material

    s = 0.001
    white = diffuse_material("White", (0.73, 0.73, 0.73))
    red = diffuse_material("Red", (0.63, 0.065, 0.05))
    green = diffuse_material("Green", (0.14, 0.45, 0.091))

    def quad(name, corners, mat):
        # Cornell's y is up; Blender's z is up: (x, y, z) -> (x, -z, y).
        verts = [(x * s, -z * s, y * s) for x, y, z in corners]
        mesh = bpy.data.meshes.new(name)
        mesh.from_pydata(verts, [], [(0, 1, 2, 3)])
        ob = bpy.data.objects.new(name, mesh)
        bpy.context.scene.collection.objects.link(ob)
        ob.data.materials.append(mat)
        return ob

    def block(name, top, height, mat):
        obs = [quad(name + " top", top, mat)]
        cx, cz = sum(p[0] for p in top) / 4, sum(p[2] for p in top) / 4
        for i in range(4):
            a, b = top[i], top[(i + 1) % 4]
            side = [(a[0], height, a[2]), (b[0], height, b[2]), (b[0], 0, b[2]), (a[0], 0, a[2])]
            ob = quad(f"{name} side {i}", side, mat)
            # Sides face out of the block (Cycles bakes a face's front only); the published
            # corner order winds some of them inwards.
            n, c = ob.data.polygons[0].normal, ob.data.polygons[0].center
            if n.x * (c.x - cx * s) + n.y * (c.y + cz * s) < 0:
                ob.data.flip_normals()
            obs.append(ob)
        return obs

    objects = [
        quad("Floor", [(552.8, 0, 0), (0, 0, 0), (0, 0, 559.2), (549.6, 0, 559.2)], white),
        quad("Ceiling", [(556, 548.8, 0), (556, 548.8, 559.2), (0, 548.8, 559.2), (0, 548.8, 0)], white),
        quad("Back", [(549.6, 0, 559.2), (0, 0, 559.2), (0, 548.8, 559.2), (556, 548.8, 559.2)], white),
        quad("Right", [(0, 0, 559.2), (0, 0, 0), (0, 548.8, 0), (0, 548.8, 559.2)], green),
        quad("Left", [(552.8, 0, 0), (549.6, 0, 559.2), (556, 548.8, 559.2), (556, 548.8, 0)], red),
    ]
    objects += block("Short", [(130, 165, 65), (82, 165, 225), (240, 165, 272), (290, 165, 114)], 165, white)
    objects += block("Tall", [(423, 330, 247), (265, 330, 296), (314, 330, 456), (472, 330, 406)], 330, white)
    light = quad("Light", [(343, 548.7, 227), (343, 548.7, 332), (213, 548.7, 332), (213, 548.7, 227)],
                 emission_material("Lamp", (1.0, 0.7, 0.25), 17.0))
    light.zenith.include = False
    return objects, 60.0


def window_room():
    """A closed 5 x 4 x 3 m room; the sun comes in through a 1.6 x 1.2 m window."""
    import bpy

    from scenes import add_light, box, diffuse_material

    mat = diffuse_material("Plaster", (0.7, 0.7, 0.7))
    t = 0.2
    objects = [box("Floor", (5 + 2 * t, 4 + 2 * t, t), (0, 0, -t / 2), mat),
               box("Ceiling", (5 + 2 * t, 4 + 2 * t, t), (0, 0, 3 + t / 2), mat),
               box("West", (t, 4, 3), (-2.5 - t / 2, 0, 1.5), mat),
               box("East", (t, 4, 3), (2.5 + t / 2, 0, 1.5), mat),
               box("North", (5, t, 3), (0, 2 + t / 2, 1.5), mat)]
    # South wall with a window from x -0.8..0.8, z 1.0..2.2.
    y = -2 - t / 2
    objects += [box("South left", (1.7, t, 3), (-1.65, y, 1.5), mat),
                box("South right", (1.7, t, 3), (1.65, y, 1.5), mat),
                box("South sill", (1.6, t, 1.0), (0, y, 0.5), mat),
                box("South lintel", (1.6, t, 0.8), (0, y, 2.6), mat),
                box("Table", (1.2, 0.8, 0.75), (0.5, 0.5, 0.375), mat)]
    sun = add_light("SUN")
    sun.data.energy, sun.data.angle = 5.0, math.radians(1)
    sun.rotation_euler = (math.radians(50), 0, math.radians(15))  # shining north, down into the room
    return objects, 10.0


def demo_level(subdivisions: int):
    """The demo level, 2 x 2 blocks, 4 texels/m, its materials pure diffuse (Roughness 1,
    Specular IOR Level 0: Zenith bounces light diffusely, and the default Principled BSDF's
    specular layer would make Cycles' indirect 4.6% darker, a bias no sample count removes)."""
    import bpy

    import level as demo

    demo.build(2, subdivisions, diffuse=True)
    return [o for o in bpy.context.scene.objects if o.type == "MESH"], 4.0


def level():
    return demo_level(0)


def level_380k():
    """The level with a 4-level simple subdivision: 380,928 triangles (over the talk's 254k),
    the same texels, so its Cycles reference stays within reach on 2 cores."""
    return demo_level(4)


SCENES = {"cornell": cornell_box, "window": window_room, "level": level, "level_380k": level_380k}
# Fixed cameras per scene, (location, target) in metres; None: three around the scene's bounds.
VIEWS = {
    "cornell": [((0.278, 0.42, 0.273), (0.278, -0.28, 0.273)), ((0.1, 0.3, 0.45), (0.35, -0.4, 0.1)),
                ((0.45, 0.3, 0.12), (0.2, -0.4, 0.35))],
    "window": [((2.0, -1.6, 2.2), (-1, 1, 0.5)), ((-2.0, 1.5, 1.5), (1, -1, 0.8)), ((0, -1.5, 2.8), (0.5, 0.5, 0))],
}
VIEW_RESOLUTION = (160, 120)


def scene_views(name, objects):
    """The scene's cameras: VIEWS, or three looking at the centre of the objects' bounds."""
    if name in VIEWS:
        return VIEWS[name]
    import numpy as np
    from mathutils import Vector

    corners = np.array([[*(o.matrix_world @ Vector(c))] for o in objects for c in o.bound_box])
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    centre, size = 0.5 * (lo + hi), 0.5 * np.linalg.norm(hi - lo)
    return [(tuple(centre + size * np.array(d)), tuple(centre)) for d in
            ((0.8, -0.8, 0.7), (-0.9, -0.5, 0.5), (0.2, 0.9, 0.8))]


def truth_views(cameras, folder, samples, bounces, key, cache):
    """A Cycles path trace of the scene from ``cameras`` (tests/view.py), cached by ``key``."""
    import numpy as np

    import view

    path = os.path.join(cache, f"truth_{key}.npz")
    if os.path.exists(path):
        stored = np.load(path)
        return [(image, None) for image in stored["views"]]
    t = time.perf_counter()
    seen = view.truth_views(cameras, folder, samples, bounces, resolution=VIEW_RESOLUTION)
    print(f"truth at {samples} samples took {time.perf_counter() - t:.0f} s", flush=True)
    np.savez_compressed(path, views=np.stack([rgba for rgba, _ in seen]))
    return seen


def visible_errors(images, reference, covered, page_path, cameras, folder, truth):
    """Per image key, (against the path-traced truth, against the reference page's render):
    relative RMSE over covered pixels of its render from ``cameras`` (the lightmap alone,
    tests/view.py).  Pages Cycles baked with margin 0 are extended over all charts at once
    first, as Zenith's gutters are."""
    import bpy

    import view

    zenith_page = view.swap_lightmap_page(page_path, view.extend_over_charts(reference, covered))
    target = view.lightmap_views(cameras, folder, "reference", normals=False, resolution=VIEW_RESOLUTION)
    out = {}
    for key, (image, zenith_image) in images.items():
        view.swap_lightmap_page(page_path, image if zenith_image else view.extend_over_charts(image, covered))
        seen = view.lightmap_views(cameras, folder, "candidate", normals=False, resolution=VIEW_RESOLUTION)
        masks = view.covered([seen, target, truth])
        out[key] = (view.relative_rmse(seen, truth, masks)[0], view.relative_rmse(seen, target, masks)[0])
    view.swap_lightmap_page(page_path, zenith_page[..., :3])
    bpy.context.scene.zenith.show_baked = False
    return out


def material_inputs(objects):
    """Every unlinked input value of the objects' material nodes, for the reference's key."""
    values = []
    for mat in sorted({s.material for o in objects for s in o.material_slots if s.material}, key=lambda m: m.name):
        for node in sorted(mat.node_tree.nodes, key=lambda n: n.name):
            for socket in node.inputs:
                value = getattr(socket, "default_value", None)
                if value is not None and not socket.is_linked:
                    values.append((mat.name, node.name, socket.identifier,
                                   tuple(value) if hasattr(value, "__len__") else value))
    return values


def reference_key(name, objects, width, height, samples, bounces) -> str:
    """What a scene's Cycles reference depends on, hashed: UVs, lights, materials, geometry."""
    import bpy
    import numpy as np

    scene = bpy.context.scene
    uv = np.concatenate([np.array([l.uv[:] for l in o.data.uv_layers["Lightmap"].data]).ravel()
                         for o in objects])
    inputs = [(o.data.type, o.data.energy, tuple(o.data.color), [tuple(r) for r in o.matrix_world])
              for o in scene.objects if o.type == "LIGHT"] + material_inputs(objects)
    geometry = np.concatenate([np.array([v.co[:] for v in o.data.vertices]).ravel() for o in scene.objects
                               if o.type == "MESH"])
    key = hashlib.sha1(f"{name}|{bounces}|{samples}|fixed|{width}x{height}|{bpy.app.version_string}|"
                       f"{inputs}".encode() + uv.astype(np.float32).tobytes()
                       + geometry.astype(np.float32).tobytes()).hexdigest()[:16]
    return key


def reference_halves(name, key, objects, width, height, samples, bounces, cache):
    """Cycles' Diffuse bake of ``objects`` at ``samples`` on the Lightmap UVs, as two halves with
    seeds 0 and 1 (their difference measures its noise), cached in ``cache`` by ``key``
    (reference_key)."""
    import bpy
    import numpy as np

    from scenes import cycles_diffuse_bake

    scene = bpy.context.scene
    path = os.path.join(cache, f"{name}_{key}.npz")
    if os.path.exists(path):
        stored = np.load(path)
        return stored["first"], stored["second"]
    t = time.perf_counter()
    # Every sample at every texel: adaptive sampling (Cycles' default) stops at a noise
    # threshold of 0.01, so its reference would not converge with samples.
    scene.cycles.use_adaptive_sampling = False
    halves = []
    for seed in (0, 1):
        scene.cycles.seed = seed
        halves.append(cycles_diffuse_bake(objects, "Lightmap", width, height, samples // 2,
                                          direct_only=False, bounces=bounces)[..., :3])
    scene.cycles.seed = 0
    print(f"{name}: reference at {samples} samples took {time.perf_counter() - t:.0f} s", flush=True)
    np.savez_compressed(path, first=halves[0], second=halves[1])
    return halves[0], halves[1]


def timed(bake, repeats: int, budget: float):
    """bake() -> (result, seconds), run until it has run ``repeats`` times or its runs have
    taken ``budget`` seconds in all: (the result of the run nearest the median, the median
    seconds, every run's seconds in order)."""
    runs = []
    while not runs or (len(runs) < repeats and sum(t for _, t in runs) < budget):
        runs.append(bake())
    median = statistics.median(t for _, t in runs)
    return min(runs, key=lambda run: abs(run[1] - median))[0], median, [t for _, t in runs]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scenes", default="cornell,window,level")
    p.add_argument("--bounces", type=int, default=3)
    p.add_argument("--reference", default="4096", help="samples, or scene=samples,... (others 4096)")
    p.add_argument("--truth-samples", type=int, default=2048, help="samples of the path-traced views")
    p.add_argument("--references-only", action="store_true",
                   help="make the missing references (one draft bake each lays out the UVs) and stop")
    p.add_argument("--repeats", type=int, default=3, help="runs of every timed bake, at most")
    p.add_argument("--repeat-seconds", type=float, default=10.0,
                   help="no further runs of a bake once its runs have taken this long")
    args = p.parse_args()
    if "=" in args.reference:
        references = {k: int(v) for k, v in (item.split("=") for item in args.reference.split(","))}
    else:
        references = {}
    default_reference = 4096 if references else int(args.reference)
    import bpy
    import numpy as np

    import level as demo

    demo.load_zenith()
    import view
    from scenes import cycles_diffuse_bake, object_texels
    from zenith.addon import exr
    from zenith.addon.bake import BakeJob

    out = os.path.join(ROOT, "bench", "out", "tradeoff")
    cache = os.path.join(ROOT, "bench", "cache")
    os.makedirs(out, exist_ok=True)
    os.makedirs(cache, exist_ok=True)
    rows = []
    for name in args.scenes.split(","):
        bpy.ops.wm.read_homefile(use_empty=True)
        objects, density = SCENES[name]()
        depsgraph = bpy.context.evaluated_depsgraph_get()
        triangle_count = 0
        for ob in objects:
            evaluated = ob.evaluated_get(depsgraph)
            mesh = evaluated.to_mesh()
            mesh.calc_loop_triangles()
            triangle_count += len(mesh.loop_triangles)
            evaluated.to_mesh_clear()
        scene = bpy.context.scene
        scene.zenith.texel_density = density
        results = {}
        for preset in PRESETS[:1] if args.references_only else PRESETS:
            def zenith_bake():  # timed by the bake's own clock: reading the EXR back is not its time
                report = BakeJob(bpy.context, preset, out, bounces=args.bounces).run_blocking()
                page = exr.read_exr(os.path.join(out, "Scene_lightmap.1001.exr"))[..., :3]
                return (page, report), report["seconds_total"]

            (page, report), seconds, runs = timed(zenith_bake, 1 if args.references_only else args.repeats,
                                                  args.repeat_seconds)
            results[("zenith", preset)] = (page, seconds, report["phase_seconds"], runs)
        scene.zenith.show_baked = False
        height, width = page.shape[:2]
        mask = object_texels(objects, "Lightmap", width, height)  # every texel Cycles bakes
        reference_samples = references.get(name, default_reference)
        key = reference_key(name, objects, width, height, reference_samples, args.bounces)
        halves = reference_halves(name, key, objects, width, height, reference_samples, args.bounces, cache)
        if args.references_only:
            continue
        reference = 0.5 * (halves[0] + halves[1])
        # The mean of two halves has half their difference as its noise.
        reference_noise = float(np.sqrt(np.mean((0.5 * (halves[0] - halves[1])[mask]) ** 2)) / reference[mask].mean())
        # Fixed sample counts for the timed bakes too: with adaptive sampling Cycles' error stops
        # falling at its noise threshold (Cornell box: 0.034 at 256 and at 1024 samples).
        scene.cycles.use_adaptive_sampling = False
        scene.cycles.seed = 2  # neither half of the reference's
        for samples in CYCLES_SAMPLES:
            def cycles_bake():
                t = time.perf_counter()
                image = cycles_diffuse_bake(objects, "Lightmap", width, height, samples, direct_only=False,
                                            bounces=args.bounces)[..., :3]
                return image, time.perf_counter() - t

            image, seconds, runs = timed(cycles_bake, args.repeats, args.repeat_seconds)
            results[("cycles", samples)] = (image, seconds, {}, runs)
        visible = {}
        if len(report["pages"]) == 1:
            cameras = view.add_cameras(scene_views(name, objects))
            view.show_only(objects)
            truth = truth_views(cameras, out, args.truth_samples, args.bounces,
                                f"{name}_{key}_{args.truth_samples}", cache)
            visible = visible_errors({k: (v[0], k[0] == "zenith") for k, v in results.items()}, reference, mask,
                                     os.path.join(out, "Scene_lightmap.1001.exr"), cameras, out, truth)
        else:
            print(f"{name}: {len(report['pages'])} pages; the view score reads one page only, left out")
        b = reference[mask]
        for (engine, setting), (image, seconds, phases, runs) in results.items():
            a = image[mask]
            rel = float(np.sqrt(np.mean((a - b) ** 2)) / b.mean())
            # Both average a texel over its footprint, but Zenith moves a texel that straddles
            # a wall's foot out from under it (no light leaks), where Cycles bakes it half
            # dark.  The best 98% of texels measure convergence without those.
            err = np.abs(a - b).mean(axis=1)
            core = err <= np.quantile(err, 0.98)
            rel98 = float(np.sqrt(np.mean((a[core] - b[core]) ** 2)) / b.mean())
            # The reference's own noise on the same texels adds to every error in quadrature
            # (independent of the candidate's: Zenith is deterministic, Cycles' runs use
            # other seeds), so sqrt(error^2 - noise^2) is the error against the converged
            # image.  Near the noise, the raw errors of both engines flatten out.
            noise98 = float(np.sqrt(np.mean((0.5 * (halves[0] - halves[1])[mask][core]) ** 2)) / b.mean())
            net98 = float(np.sqrt(max(rel98 ** 2 - noise98 ** 2, 0.0)))
            rows.append(dict(scene=name, engine=engine, setting=setting, seconds=seconds, rel_rmse=rel,
                             view_rel_rmse=visible.get((engine, setting), (None, None))[0],
                             view_rel_rmse_lightmap=visible.get((engine, setting), (None, None))[1],
                             rel_rmse_98=rel98, reference_noise_98=noise98, rel_rmse_98_net=net98,
                             reference_samples=reference_samples, texels=int(mask.sum()),
                             triangles=triangle_count, phases=phases, runs=runs))
            print(f"{name:8s} {engine:6s} {str(setting):10s} {seconds:8.2f} s (median of {len(runs)})  "
                  f"view: vs truth {visible.get((engine, setting), (np.nan,) * 2)[0]:.4f}, "
                  f"vs the reference lightmap {visible.get((engine, setting), (np.nan,) * 2)[1]:.4f}  "
                  f"texels: all {rel:.4f}  "
                  f"best 98% {rel98:.4f} (net of the reference's noise {net98:.4f})", flush=True)
        for r in rows:
            if r["scene"] == name:
                r["reference_noise"] = reference_noise
        print(f"{name:8s} reference noise (relative RMSE) {reference_noise:.4f}", flush=True)
    if args.references_only:
        return
    kept = os.path.join(ROOT, "bench", "results", "tradeoff.json")
    if os.path.exists(kept):  # the scenes not rerun this time stay as they were measured
        with open(kept) as f:
            ran = {r["scene"] for r in rows}
            rows = [r for r in json.load(f) if r["scene"] not in ran] + rows
    for path in (os.path.join(out, "tradeoff.json"), os.path.join(ROOT, "bench", "results", "tradeoff.json")):
        with open(path, "w") as f:
            json.dump(rows, f, indent=1, default=float)
    plot(rows, os.path.join(ROOT, "docs", "tradeoff.png"))


def equal_error_speedup(rows, error="view_rel_rmse"):
    """Per scene and preset: (Cycles' seconds to reach the Zenith preset's error over Zenith's,
    how), by log-log interpolation along Cycles' measured curve.  how: "=" interpolated; ">"
    Cycles' best count does not reach the error (the ratio is a lower bound: its last
    count's seconds); "<" Zenith's error is above Cycles' first count (an upper bound).
    error: the row's error to compare: "view_rel_rmse" (what cameras see, against the path
    traced truth), "view_rel_rmse_lightmap" (against the reference lightmap's render),
    "rel_rmse" (all texels), "rel_rmse_98" (the best 98% of texels) or "rel_rmse_98_net"
    (that, net of the reference's noise)."""
    import numpy as np

    out = {}
    for scene in sorted({r["scene"] for r in rows}):
        cyc = sorted([r for r in rows if r["scene"] == scene and r["engine"] == "cycles" and (r.get(error) or 0) > 0],
                     key=lambda r: r["seconds"])
        zen = [r for r in rows if r["scene"] == scene and r["engine"] == "zenith" and (r.get(error) or 0) > 0]
        if len(cyc) < 2:
            continue
        seconds = np.array([r["seconds"] for r in cyc])
        errors = np.array([r[error] for r in cyc])
        best = np.minimum.accumulate(errors)  # Cycles' error so far, as its time grows
        for z in zen:
            e = z[error]
            if e < best[-1]:
                out[(scene, z["setting"])] = (float(seconds[-1] / z["seconds"]), ">")
            elif e >= errors[0]:
                out[(scene, z["setting"])] = (float(seconds[0] / z["seconds"]), "<")
            else:
                k = int(np.flatnonzero(best <= e)[0])  # the first count at or below the error
                t = np.interp(np.log(e), np.log([errors[k], errors[k - 1]]), np.log([seconds[k], seconds[k - 1]]))
                out[(scene, z["setting"])] = (float(np.exp(t) / z["seconds"]), "=")
    return out


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = sorted({r["scene"] for r in rows if r.get("view_rel_rmse")})
    fig, axes = plt.subplots(2, len(scenes), figsize=(4.2 * len(scenes), 7.0), squeeze=False)
    for row, (error, label) in enumerate((("view_rel_rmse", "view error against the path trace"),
                                          ("view_rel_rmse_lightmap", "view error against Cycles' converged lightmap"))):
        for ax, scene in zip(axes[row], scenes):
            for engine, style in (("cycles", "o-"), ("zenith", "s-")):
                pts = sorted([r for r in rows if r["scene"] == scene and r["engine"] == engine and (r.get(error) or 0) > 0],
                             key=lambda r: r["seconds"])
                ax.loglog([r["seconds"] for r in pts], [r[error] for r in pts], style,
                          label="Cycles bake" if engine == "cycles" else "Zenith")
                for r in pts:
                    ax.annotate(str(r["setting"]), (r["seconds"], r[error]), fontsize=7,
                                textcoords="offset points", xytext=(4, 4))
            ax.set_title(scene)
            ax.set_xlabel("seconds")
            ax.set_ylabel(label, fontsize=8)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
    others = {k: equal_error_speedup(rows, k) for k in ("view_rel_rmse_lightmap", "rel_rmse", "rel_rmse_98")}

    def shown(value):
        return "    n/a" if value is None else f"{'' if value[1] == '=' else value[1]}{value[0]:.1f}x".rjust(7)

    print("Cycles' time over Zenith's at equal error ('>': Cycles at its most samples does not reach"
          " Zenith's error; '<': Zenith's is above Cycles' at its fewest):")
    print("scene    preset     vs truth  vs ref. lightmap  all texels  best 98%")
    for (scene, preset), speedup in equal_error_speedup(rows).items():
        print(f"{scene:8s} {preset:10s} {shown(speedup)}  {shown(others['view_rel_rmse_lightmap'].get((scene, preset)))}"
              f"          {shown(others['rel_rmse'].get((scene, preset)))}    "
              f"{shown(others['rel_rmse_98'].get((scene, preset)))}")


if __name__ == "__main__":
    main()
