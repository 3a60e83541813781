"""The talk's scale: the demo level tiled and subdivided to millions of triangles and texels.

    .venv/bin/python bench/scale.py [--scale 9] [--subdivisions 4] [--density 12.4]
                                    [--preset draft] [--bounces 2]

One bake through the add-on's stages, each phase's seconds and highest resident memory (sampled
every 50 ms), bytes per texel and per triangle at the peak, seconds per million texels or
triangles, and beside them this machine's references measured in the same run: the raw embreex
occlusion rate on the same triangles (for the ray phases) and a numpy copy's memory bandwidth
(for the passes over texel arrays).  Writes bench/out/scale.json.
"""

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "demo"))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "bench"))

RAY_PHASES = ("direct", "photon tracing", "final gather", "direct at gather hits")
PER_TRIANGLE = ("gather", "unwrap", "snapshot", "ray scene")


def copy_bandwidth_gb_s(megabytes=512) -> float:
    """Bytes read and written per second by a numpy copy of a large float32 array, best of three."""
    import numpy as np

    a = np.ones(megabytes * 2**20 // 4, np.float32)
    b = np.empty_like(a)
    best = 0.0
    for _ in range(3):
        t = time.perf_counter()
        np.copyto(b, a)
        best = max(best, 2 * a.nbytes / (time.perf_counter() - t))
    return best / 1e9


def staged_bake(job, watch):
    """The BakeJob's stages one by one, each (and each kernels phase) a phase of ``watch``."""
    seconds = {}

    def stage(name, call):
        watch.phase(name)
        t = time.perf_counter()
        call()
        seconds[name] = time.perf_counter() - t

    def progress(phase, fraction):
        if watch._name != phase:
            watch.phase(phase)

    job._progress = progress
    stage("gather", job.gather)
    stage("unwrap", job.unwrap)
    stage("snapshot", job.apply_uvs_and_snapshot)
    stage("bake", job.trace)
    stage("write", job.finish)
    watch.phase(None)
    return seconds


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scale", type=int, default=9)
    p.add_argument("--subdivisions", type=int, default=4)
    p.add_argument("--density", type=float, default=12.4)
    p.add_argument("--preset", default="draft")
    p.add_argument("--bounces", type=int, default=2)
    p.add_argument("--skip-raw", action="store_true", help="leave out the raw embreex rate (it builds a second BVH)")
    args = p.parse_args()
    import bpy
    import level
    from direct import current_rss_mb, raw_embree_rate

    level.load_zenith()
    from zenith.addon.bake import BakeJob
    from zenith.kernels.process import MemoryWatch

    out = os.path.join(ROOT, "bench", "out")
    os.makedirs(out, exist_ok=True)
    level.build(args.scale, args.subdivisions)
    bpy.context.scene.zenith.texel_density = args.density
    bpy.context.scene.zenith.page_size = 4096
    before = current_rss_mb()
    watch = MemoryWatch()
    job = BakeJob(bpy.context, args.preset, os.path.join(out, "scale_maps"), bounces=args.bounces)
    started = time.perf_counter()
    stages = staged_bake(job, watch)
    total = time.perf_counter() - started
    peaks = watch.stop()
    report = job.report()
    texels, triangles = report["texels"], report["triangles"]
    peak_phase = max(peaks, key=peaks.get)
    row = {"scale": args.scale, "subdivisions": args.subdivisions, "density": args.density,
           "preset": args.preset, "bounces": args.bounces, "texels": texels, "triangles": triangles,
           "lights": report["lights"], "seconds_total": total, "stage_seconds": stages,
           "phase_seconds": report["phase_seconds"], "phase_peak_mb": peaks, "peak_phase": peak_phase,
           "peak_mb": peaks[peak_phase], "rss_before_mb": before,
           "bytes_per_texel_at_peak": peaks[peak_phase] * 2**20 / texels,
           "bytes_per_triangle_at_peak": peaks[peak_phase] * 2**20 / triangles,
           "direct_rays_per_second": report["rays"]["direct_rays_per_second"],
           "copy_bandwidth_gb_s": copy_bandwidth_gb_s(), "threads": report["threads"]}
    meshes = job.meshes
    del job
    if not args.skip_raw:
        row["raw_embree_rays_per_second"], _ = raw_embree_rate(meshes, count=1_000_000)
    print(f"{triangles:,} triangles, {texels:,} texels, {row['lights']} lights, {args.preset}, "
          f"{args.bounces} bounces: {total:.0f} s, peak {row['peak_mb']:.0f} MiB in {peak_phase} "
          f"({row['bytes_per_texel_at_peak']:.0f} B/texel, {row['bytes_per_triangle_at_peak']:.0f} B/triangle; "
          f"{before:.0f} MiB before the bake)")
    phases = dict(stages)
    phases.pop("bake")
    phases.update(report["phase_seconds"])
    for name, seconds in phases.items():
        per = triangles if name in PER_TRIANGLE else texels
        unit = "M triangles" if name in PER_TRIANGLE else "M texels"
        print(f"  {name:24s} {seconds:7.1f} s  {seconds / (per / 1e6):6.2f} s per {unit}  "
              f"peak {peaks.get(name, float('nan')):7.0f} MiB")
    raw = row.get("raw_embree_rays_per_second")
    print(f"  direct shadow rays {row['direct_rays_per_second'] / 1e6:.2f} Mrays/s"
          + (f" against raw embreex {raw / 1e6:.2f} (ratio {row['direct_rays_per_second'] / raw:.2f})" if raw else "")
          + f"; numpy copy {row['copy_bandwidth_gb_s']:.1f} GB/s; {row['threads']} threads")
    with open(os.path.join(out, "scale.json"), "w") as f:
        json.dump(row, f, indent=2, default=float)


if __name__ == "__main__":
    main()
