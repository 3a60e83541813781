"""A progressive bake's error estimate against the error cameras see, level by level.

    .venv/bin/python bench/progressive.py [--scenes cornell,window,level] [--bounces 3]
                                          [--reference 1024] [--truth-samples 512]

Per scene (bench/tradeoff.py's): one progressive production bake, every level's pages kept,
and a direct production bake for its cost.  Each level is scored as bench/tradeoff.py scores a
bake: rendered from three cameras through the lightmap alone against the same render of Cycles'
lightmap at --reference samples (bench/tradeoff.py's reference, cached in bench/cache/) and against a path trace.
Prints, per level, its seconds, the bake's own estimate, both measured errors and the estimate
over each; the seconds from pressing Bake to the first light; the progressive bake's cost over
the direct bake's.  Writes bench/results/progressive.json and docs/progressive.png.
"""

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "bench"))
sys.path.insert(0, os.path.join(ROOT, "demo"))
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, ROOT)


def bake_levels(bounces, out):
    """A progressive production bake: (its levels as (name, seconds, estimate, page), its total
    seconds, the seconds from the start to its first light, its report)."""
    from zenith.addon.bake import BakeJob
    from zenith.kernels import progressive

    job = BakeJob(__import__("bpy").context, "production", out, bounces=bounces, goal=progressive.Goal())
    levels, started = [], time.perf_counter()
    first = []

    def on_level(level):
        first.append(time.perf_counter() - started)
        levels.append((level.name, level.seconds, level.estimate, level.result.pages[0][..., :3].copy()))

    job._on_level = on_level
    report = job.run_blocking()
    return levels, report["seconds_total"], first[0], report


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scenes", default="cornell,window,level")
    p.add_argument("--bounces", type=int, default=3)
    p.add_argument("--reference", type=int, default=1024)
    p.add_argument("--truth-samples", type=int, default=512)
    args = p.parse_args()
    import bpy

    import level as demo
    import tradeoff
    import view
    from scenes import object_texels

    demo.load_zenith()
    from zenith.addon.bake import BakeJob

    out = os.path.join(ROOT, "bench", "out", "progressive")
    cache = os.path.join(ROOT, "bench", "cache")
    os.makedirs(out, exist_ok=True)
    os.makedirs(cache, exist_ok=True)
    rows = []
    for name in args.scenes.split(","):
        bpy.ops.wm.read_homefile(use_empty=True)
        objects, density = tradeoff.SCENES[name]()
        bpy.context.scene.zenith.texel_density = density
        direct = BakeJob(bpy.context, "production", out, bounces=args.bounces).run_blocking()
        from zenith.addon import exr

        direct_page = exr.read_exr(os.path.join(out, "Scene_lightmap.1001.exr"))[..., :3]
        levels, seconds, first_light, report = bake_levels(args.bounces, out)
        bpy.context.scene.zenith.show_baked = False
        height, width = levels[-1][3].shape[:2]
        mask = object_texels(objects, "Lightmap", width, height)
        key = tradeoff.reference_key(name, objects, width, height, args.reference, args.bounces)
        first, second = tradeoff.reference_halves(name, key, objects, width, height, args.reference, args.bounces,
                                                  cache)
        reference = 0.5 * (first + second)
        cameras = view.add_cameras(tradeoff.scene_views(name, objects))
        view.show_only(objects)
        truth = tradeoff.truth_views(cameras, out, args.truth_samples, args.bounces,
                                     f"progressive_{name}_{args.truth_samples}", cache)
        images = {level[0]: (level[3], True) for level in levels}
        images["direct production"] = (direct_page, True)
        visible = tradeoff.visible_errors(images, reference, mask, os.path.join(out, "Scene_lightmap.1001.exr"),
                                          cameras, out, truth)
        stages = sum(v for k, v in report["phase_seconds"].items() if k in ("snapshot", "unwrap"))
        row = {"scene": name, "direct_production_seconds": direct["seconds_total"], "progressive_seconds": seconds,
               "first_light_seconds": first_light, "levels": []}
        print(f"{name}: direct production {direct['seconds_total']:.1f} s, progressive {seconds:.1f} s "
              f"({seconds / direct['seconds_total']:.2f}x), first light {first_light:.1f} s after Bake "
              f"(snapshot and unwrap {stages:.1f} s)")
        one_truth, one_cycles = visible["direct production"]
        row["direct_production_view_vs_truth"], row["direct_production_view_vs_cycles"] = one_truth, one_cycles
        print(f"  {'direct production':18s} {direct['seconds_total']:6.2f} s  measured: vs Cycles' lightmap "
              f"{one_cycles:.4f}, vs the path trace {one_truth:.4f}")
        for level_name, at, estimate, _ in levels:
            vs_truth, vs_cycles = visible[level_name]
            row["levels"].append({"name": level_name, "seconds": at, "estimate": estimate,
                                  "view_vs_truth": vs_truth, "view_vs_cycles": vs_cycles})
            print(f"  {level_name:18s} {at:6.2f} s  estimate {estimate:.4f}  measured: vs Cycles' lightmap "
                  f"{vs_cycles:.4f} ({estimate / vs_cycles:.2f}x), vs the path trace {vs_truth:.4f} "
                  f"({estimate / vs_truth:.2f}x)", flush=True)
        rows.append(row)
    with open(os.path.join(ROOT, "bench", "results", "progressive.json"), "w") as f:
        json.dump(rows, f, indent=1, default=float)
    plot(rows, os.path.join(ROOT, "docs", "progressive.png"))


def plot(rows, path):
    """Estimated and measured view error against seconds per scene, with the presets' points and
    Cycles' curve from bench/results/tradeoff.json where it has the scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kept = os.path.join(ROOT, "bench", "results", "tradeoff.json")
    trade = json.load(open(kept)) if os.path.exists(kept) else []
    fig, axes = plt.subplots(1, len(rows), figsize=(4.2 * len(rows), 3.6), squeeze=False)
    for ax, row in zip(axes[0], rows):
        t = [l["seconds"] for l in row["levels"]]
        ax.plot(t, [l["estimate"] for l in row["levels"]], "o-", label="progressive: its estimate")
        ax.plot(t, [l["view_vs_cycles"] for l in row["levels"]], "s-", label="measured vs Cycles' lightmap")
        ax.plot(t, [l["view_vs_truth"] for l in row["levels"]], "^-", label="measured vs path trace")
        mine = [r for r in trade if r["scene"] == row["scene"] and r.get("view_rel_rmse_lightmap")]
        for engine, style in (("zenith", "kD"), ("cycles", "rx--")):
            points = sorted((r["seconds"], r["view_rel_rmse_lightmap"]) for r in mine if r["engine"] == engine)
            if points:
                ax.plot(*zip(*points), style, label="presets (tradeoff bench)" if engine == "zenith" else
                        "Cycles 16-1024 samples (tradeoff bench)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(row["scene"])
        ax.set_xlabel("seconds")
        ax.set_ylabel("relative RMSE, covered pixels")
    axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
