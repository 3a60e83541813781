"""EXR files on disk: pixels in and out (OpenImageIO), and a set of files replaced all or none.

Pixels are (H, W, C) float32 with rows from the bottom, the order Blender stores images in.
"""

from __future__ import annotations

import os
import sys

import bpy
import numpy as np

from ..kernels.scene import BakeError


def _oiio():
    """Blender's OpenImageIO module."""
    try:
        import OpenImageIO  # here, not above: under the pip bpy module it is found only on the path added below
    except ImportError:
        site = os.path.join(bpy.utils.resource_path("LOCAL"), "python", "lib",
                            f"python{sys.version_info.major}.{sys.version_info.minor}", "site-packages")
        sys.path.append(site)
        import OpenImageIO  # Blender's bundled copy, on the path now
    return OpenImageIO


HALF_MAX = 65504.0  # the largest finite half float


def write_exr(path: str, pixels: np.ndarray, half: bool = True) -> None:
    """Write (H, W, C) float32 rows-from-bottom pixels to an EXR at ``path`` (zip compressed).
    Half floats unless a value would overflow them (then float32, so it survives); a NaN or
    infinite value is refused, so none ever reaches a file."""
    bad = int(np.count_nonzero(~np.isfinite(pixels)))
    if bad:
        raise BakeError(f"{os.path.basename(path)}: {bad} values are NaN or infinite; nothing was written")
    half = half and not (pixels.size and float(np.max(np.abs(pixels))) > HALF_MAX)
    oiio = _oiio()
    height, width, channels = pixels.shape
    spec = oiio.ImageSpec(width, height, channels, "half" if half else "float")
    spec.attribute("compression", "zip")
    out = oiio.ImageOutput.create(path)
    if out is None or not out.open(path, spec):
        raise BakeError(f"cannot write {path}: {oiio.geterror()}")
    ok = out.write_image(np.ascontiguousarray(pixels[::-1], np.float32))
    out.close()
    if not ok:
        raise BakeError(f"cannot write {path}: {out.geterror()}")


def read_exr(path: str) -> np.ndarray:
    """(H, W, C) float32 pixels, rows from the bottom (the inverse of write_exr)."""
    oiio = _oiio()
    image = oiio.ImageInput.open(path)
    if image is None:
        raise BakeError(f"cannot read {path}: {oiio.geterror()}")
    pixels = image.read_image("float")
    image.close()
    return np.asarray(pixels)[::-1].copy()


def check_output_folder(folder: str) -> None:
    """Fail before any work if the lightmaps cannot be written there."""
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as error:
        raise BakeError(f"output folder {folder} cannot be created: {error.strerror}") from error
    probe = os.path.join(folder, ".zenith_write_test")
    try:
        with open(probe, "w") as f:
            f.write("ok")
        os.remove(probe)
    except OSError as error:
        raise BakeError(f"output folder {folder} is not writable: {error.strerror}") from error


def write_all_or_none(items) -> list[str]:
    """Write every (path, pixels, half) EXR to a temporary name, then rename them all.

    If any write fails the temporaries go and the files already at those paths
    (an earlier bake's) are untouched.  Returns the paths.
    """
    temps, finals = [], []
    try:
        for final, pixels, half in items:
            temp = final[:-4] + ".partial.exr"
            write_exr(temp, pixels, half=half)
            temps.append(temp)
            finals.append(final)
    except Exception:
        for t in temps:
            if os.path.exists(t):
                os.remove(t)
        raise
    for temp, final in zip(temps, finals):
        os.replace(temp, final)
    return finals


def remove_tiles_from(path_of, first: int) -> None:
    """Delete tiles first, first + 1, ... of an earlier, larger bake (the UDIM image would load them)."""
    k = first
    while os.path.exists(path_of(k)):
        os.remove(path_of(k))
        k += 1
