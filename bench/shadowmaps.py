"""Shadow-map sun shadowing against ray-traced sun shadows: time and error per filter and precision.

    .venv/bin/python bench/shadowmaps.py [--density 20] [--map 2048]

Scene: tests' shadow scene (contact shadows under a crate, a 5 cm plank, three
stacked slabs).  For each filter and precision: the shadow phase's seconds,
relative RMSE over floor texels against rays, the light-leak area (texels
rays put in shadow that the map lights above half) and the bleed area (lit
above 10%).  Writes bench/out/shadowmaps.json and docs/shadowmaps.png: floor
lightmaps side by side, rays first, then each filter in the table's order.
"""

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "demo"))
sys.path.insert(0, os.path.join(ROOT, "tests"))

METHODS = ("pcf", "vsm", "esm", "esm-log", "evsm2", "evsm4")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--density", type=float, default=20.0)
    p.add_argument("--map", type=int, default=2048)
    args = p.parse_args()
    import bpy
    import numpy as np

    import level

    level.load_zenith()
    from scenes import shadow_scene  # noqa: E402  (bpy must be imported first)
    from zenith.addon import exr
    from zenith.addon.bake import BakeJob

    out = os.path.join(ROOT, "bench", "out", "shadowmaps")
    os.makedirs(out, exist_ok=True)

    def bake(**overrides):
        bpy.ops.wm.read_homefile(use_empty=True)
        floor = shadow_scene()
        bpy.context.scene.zenith.texel_density = args.density
        job = BakeJob(bpy.context, "preview", out, overrides=dict(shadow_map_size=args.map, **overrides))
        report = job.run_blocking()
        page = exr.read_exr(os.path.join(out, "Scene_lightmap.1001.exr"))[..., 0]
        mask = job.result.coverage[0]
        uv = np.empty(len(floor.data.loops) * 2, np.float32)
        floor.data.uv_layers["Lightmap"].uv.foreach_get("vector", uv)
        uv = uv.reshape(-1, 2)
        h, w = page.shape
        box = (int(uv[:, 0].min() * w) + 1, int(np.ceil(uv[:, 0].max() * w)) - 1,
               int(uv[:, 1].min() * h) + 1, int(np.ceil(uv[:, 1].max() * h)) - 1)
        return page, mask, report, box

    reference, mask, ref_report, box = bake(sun_shadows="rays")
    ref_seconds = ref_report["phase_seconds"]["direct"]
    a, b = reference[mask], reference[mask]
    lit = reference[mask].max()
    rows = [dict(method="rays", precision="-", seconds=ref_seconds, rel_rmse=0.0, leak_area=0.0, bleed_area=0.0)]
    strips = [reference]
    for precision in ("fp32", "fp16"):
        for method in METHODS:
            page, _, report, _ = bake(sun_shadows=method, shadow_precision=precision)
            a = page[mask]
            row = dict(method=method, precision=precision,
                       seconds=report["phase_seconds"]["shadow map"] + report["phase_seconds"]["direct"],
                       rel_rmse=float(np.sqrt(np.mean((a - b) ** 2)) / b.mean()),
                       leak_area=float(np.mean((b < 0.1 * lit) & (a > 0.5 * lit))),
                       bleed_area=float(np.mean((b < 0.1 * lit) & (a > 0.1 * lit))))
            rows.append(row)
            if precision == "fp32":
                strips.append(page)
            print(f"{method:8s} {precision}  {row['seconds']:6.2f} s  rel RMSE {row['rel_rmse']:.4f}  "
                  f"leak {row['leak_area']:.4f}  bleed {row['bleed_area']:.4f}", flush=True)
    print(f"rays           {ref_seconds:6.2f} s (sun shadow rays, 1 per texel)")
    with open(os.path.join(out, "shadowmaps.json"), "w") as f:
        json.dump(rows, f, indent=2)
    x0, x1, y0, y1 = box
    tiles = [np.clip(s[y0:y1, x0:x1] / lit, 0, 1) for s in strips]
    gap = np.full((y1 - y0, 4), 0.35)
    strip = np.concatenate(sum([[t, gap] for t in tiles], [])[:-1], axis=1)
    rgb = np.repeat(strip[..., None] ** (1 / 2.2), 3, axis=2).astype(np.float32)
    oiio = exr._oiio()
    spec = oiio.ImageSpec(rgb.shape[1], rgb.shape[0], 3, "uint8")
    path = os.path.join(ROOT, "docs", "shadowmaps.png")
    image = oiio.ImageOutput.create(path)
    image.open(path, spec)
    image.write_image(np.ascontiguousarray(rgb[::-1]))
    image.close()
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
