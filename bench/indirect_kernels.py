"""Indirect-light kernels per preset: seconds per phase and error against closed forms.

    .venv/bin/python bench/indirect_kernels.py [--texels 60000] [--presets draft,preview,production]
    .venv/bin/python bench/indirect_kernels.py --scale    # the 2009 talk's size: 254k triangles,
                                                          # 12 lights, 700k photons; time and memory

Scenes (kernels only, no bpy): a closed sphere lit by a point light (indirect E = rho Phi (1 - rho^N)
/ (A (1 - rho))) and a closed room whose walls emit Le (indirect texel Le rho (1 - rho^N) / (1 - rho)).
Texels are uniform random surface points.  Prints a table; writes bench/out/indirect_kernels.json.
"""

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

from kernels import direct, indirect  # noqa: E402
from kernels.process import peak_memory_mb  # noqa: E402
from kernels.raytrace import Tracer  # noqa: E402
from kernels.scene import LightSnapshot  # noqa: E402
from test_indirect import box_room, icosphere, mesh_area, surface_points  # noqa: E402

BOUNCES = 4


def sphere_scene(texels, rng):
    v, f = icosphere(5, 2.0)
    tracer = Tracer(v, f)
    points, normals, _ = surface_points(v, f, max(1, texels // len(f)), rng, inside=np.zeros(3))
    light = LightSnapshot("p", "POINT", np.full(3, 100.0), position=np.array([0.6, -0.4, 0.5]))
    rho = 0.5
    expected = 100.0 * rho * (1 - rho ** BOUNCES) / (1 - rho) / mesh_area(v, f) / np.pi
    return tracer, points, normals, [light], None, np.full((len(f), 3), rho), expected


def room_scene(texels, rng):
    v, f = box_room(cells=16)
    tracer = Tracer(v, f)
    points, normals, _ = surface_points(v, f, max(1, texels // len(f)), rng, inside=[2.0, 1.5, 1.25])
    emitters = direct.EmitterSet(v[f], np.full((len(f), 3), 1.0), np.arange(len(f)))
    rho = 0.6
    expected = rho * (1 - rho ** BOUNCES) / (1 - rho)
    return tracer, points, normals, [], emitters, np.full((len(f), 3), rho), expected


def scale_scene(rng, triangles=254_000, texels=500_000):
    """Boxes on a floor inside a hall, about ``triangles`` triangles, 12 point and spot lights."""
    blocks_v, blocks_f, centres, base = [], [], [], 0
    hall_v, hall_f = box_room(size=(60.0, 40.0, 12.0), cells=40)
    blocks_v.append(hall_v)
    blocks_f.append(hall_f)
    centres.append((np.array([30.0, 20.0, 6.0]), 1.0, len(hall_f)))  # hall texels face inwards
    base += len(hall_v)
    per_box = len(box_room(cells=8)[1])
    boxes = max(1, (triangles - len(hall_f)) // per_box)
    for i in range(boxes):
        size = rng.uniform(0.5, 3.0, 3)
        origin = rng.uniform([1, 1, 0], [57, 37, 0])
        bv, bf = box_room(size=tuple(size), cells=8, origin=tuple(origin))
        blocks_v.append(bv)
        blocks_f.append(bf + base)
        centres.append((origin + size / 2, -1.0, len(bf)))  # box texels face outwards
        base += len(bv)
    v, f = np.concatenate(blocks_v), np.concatenate(blocks_f)
    towards = np.concatenate([np.repeat(c[None], n, axis=0) for c, _, n in centres])
    sign = np.concatenate([np.full(n, s) for _, s, n in centres])
    tracer = Tracer(v, f)
    chosen = rng.choice(len(f), texels)
    c = v[f[chosen]]
    b = rng.random((texels, 2))
    flip = b.sum(axis=1) > 1
    b[flip] = 1 - b[flip]
    points = c[:, 0] + b[:, :1] * (c[:, 1] - c[:, 0]) + b[:, 1:] * (c[:, 2] - c[:, 0])
    normals = tracer.face_normals[chosen].astype(np.float64)
    inward = np.einsum("ij,ij->i", normals, towards[chosen] - points) * sign[chosen]
    normals *= np.where(inward < 0, -1.0, 1.0)[:, None]
    lights = []
    for i in range(12):
        position = rng.uniform([2, 2, 6], [58, 38, 11])
        if i % 2:
            lights.append(LightSnapshot(f"spot{i}", "SPOT", np.full(3, 3000.0), position=position,
                                        direction=np.array([0.0, 0.0, -1.0]), spot_size=np.radians(70)))
        else:
            lights.append(LightSnapshot(f"point{i}", "POINT", np.full(3, 2000.0), position=position))
    albedo = rng.uniform(0.3, 0.8, (len(f), 3))
    return tracer, points, normals, lights, albedo


def run(name, scene, preset, rng):
    tracer, points, normals, lights, emitters, albedo, expected = scene
    start = time.perf_counter()
    value, stats = indirect.indirect_light(tracer, points, normals, normals, lights, emitters, albedo,
                                           dict(preset=preset, bounces=BOUNCES), rng)
    seconds = time.perf_counter() - start
    error = value[:, 0] / expected - 1
    return dict(scene=name, preset=preset, seconds=seconds, texels=len(points),
                mean_error=float(error.mean()), rms_error=float(np.sqrt(np.mean(error ** 2))),
                max_error=float(np.abs(error).max()),
                phases={k: round(v, 3) for k, v in stats["phase_seconds"].items()},
                photons=stats["photons stored"], cut_nodes=stats["cut nodes"],
                clusters=stats["clusters"], gather_rays=stats["gather rays"])


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--texels", type=int, default=60_000)
    p.add_argument("--presets", default="draft,preview,production")
    p.add_argument("--scale", action="store_true")
    args = p.parse_args()
    rng = np.random.default_rng(0)
    out = os.path.join(ROOT, "bench", "out")
    os.makedirs(out, exist_ok=True)
    rows = []
    if args.scale:
        tracer, points, normals, lights, albedo = scale_scene(rng)
        start = time.perf_counter()
        value, stats = indirect.indirect_light(tracer, points, normals, normals, lights, None, albedo,
                                               dict(preset="preview", bounces=BOUNCES, photons=700_000), rng)
        row = dict(scene="talk scale", triangles=len(tracer.triangles), texels=len(points), lights=len(lights),
                   seconds=time.perf_counter() - start,
                   phases={k: round(v, 2) for k, v in stats["phase_seconds"].items()},
                   photons_emitted=stats["photons emitted"], photons_stored=stats["photons stored"],
                   cut_nodes=stats["cut nodes"], clusters=stats["clusters"], gather_rays=stats["gather rays"],
                   cut_lookups=stats["cut lookups"], exact_lookups=stats["exact lookups"],
                   exact_estimates=stats["exact estimates"],
                   peak_memory_mb=peak_memory_mb(),
                   finite=bool(np.all(np.isfinite(value))))
        print(json.dumps(row, indent=1))
        rows.append(row)
    else:
        scenes = {"sphere": sphere_scene(args.texels, rng), "room": room_scene(args.texels, rng)}
        print(f"{'scene':8} {'preset':11} {'texels':>7} {'seconds':>8} {'mean':>7} {'rms':>7} {'max':>7}  phases")
        for name, scene in scenes.items():
            for preset in args.presets.split(","):
                row = run(name, scene, preset, rng)
                rows.append(row)
                print(f"{name:8} {preset:11} {row['texels']:7d} {row['seconds']:8.2f} {row['mean_error']:+7.2%} "
                      f"{row['rms_error']:7.2%} {row['max_error']:7.2%}  {row['phases']}")
    with open(os.path.join(out, "indirect_kernels.json"), "w") as fh:
        json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
