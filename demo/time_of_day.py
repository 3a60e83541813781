"""One relightable (PRT) sky bake of the demo level, rendered at four times of day.

    .venv/bin/python demo/time_of_day.py [--out demo/out] [--preset draft]

Builds demo/level.py's courtyard without its lights, bakes it once with the atmosphere sky for
Paris on 2024-06-21 (`--sky atmosphere --prt --sky-bounce`), then only changes the scene's
Time of Day and renders with Cycles (zero bounces: every pixel is albedo x sky PRT). Writes
docs/time_of_day.png, a strip of the frames at one exposure, and prints the relight time per
change and each frame's mean floor radiance.
"""

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "demo"))

TIMES = (6.0, 9.0, 13.0, 21.0)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--out", default=os.path.join(ROOT, "demo", "out", "time_of_day"))
    p.add_argument("--preset", default="preview")
    p.add_argument("--samples", type=int, default=8)
    p.add_argument("--exposure", type=float, default=2.5)
    args = p.parse_args()
    import bpy
    import numpy as np

    import level

    level.load_zenith()
    from zenith.addon import cli

    os.makedirs(args.out, exist_ok=True)
    level.build(1)
    for ob in [o for o in bpy.data.objects if o.type == "LIGHT"]:
        bpy.data.objects.remove(ob)  # sky light alone
    scene = bpy.context.scene
    code = cli.main(["bake", "--preset", args.preset, "--output", os.path.join(args.out, "lightmaps"),
                     "--sky", "atmosphere", "--time", "2024-06-21 13:00", "--location", "48.85,2.35,2", "--prt",
                     "--sky-bounce", "--report", os.path.join(args.out, "report.json")])
    if code:
        sys.exit(code)
    frames, seconds = [], []
    for hours in TIMES:
        start = time.perf_counter()
        scene.zenith.time_of_day = hours  # relights the sky PRT; nothing is re-baked
        seconds.append(time.perf_counter() - start)
        from zenith.addon import sky_prt
        from zenith.kernels import sh

        e = sh.irradiance(sky_prt.group_coefficients(), np.array([[0.0, 0.0, 1.0]]))[0]
        print(f"time of day {hours:5.2f} h: open floor E/pi = {np.round(e / np.pi, 4)} (R, G, B)")
        path = os.path.join(args.out, f"frame_{hours:05.2f}.png")
        level.render(path, samples=args.samples, size=(480, 270), exposure=args.exposure)
        frames.append(_read(path))
    strip = np.concatenate(frames, axis=1)
    out = os.path.join(ROOT, "docs", "time_of_day.png")
    _write(out, strip)
    print(f"time of day: relight {1e3 * np.mean(seconds):.2f} ms per change; wrote {out}")


def _read(path):
    from zenith.addon.exr import _oiio

    image = _oiio().ImageInput.open(path)
    pixels = image.read_image("uint8")
    image.close()
    return pixels


def _write(path, pixels):
    from zenith.addon.exr import _oiio

    oiio = _oiio()
    height, width, channels = pixels.shape
    out = oiio.ImageOutput.create(path)
    out.open(path, oiio.ImageSpec(width, height, channels, "uint8"))
    out.write_image(pixels)
    out.close()


if __name__ == "__main__":
    main()
