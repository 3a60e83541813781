"""Lightmap UVs: keep a valid existing map, else unwrap with xatlas, then pack
every object's charts into shared pages.

Each object is unwrapped on its own (xatlas, Young 2018, after Levy et al. 2002
LSCM charts) into a rectangle of texels; the rectangles are shelf-packed into
pages.  The per-object unwrap is cached on disk by mesh content, texel density
and padding, so a re-bake never re-unwraps an unchanged mesh.
"""

from __future__ import annotations

import atexit
import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from .scene import BakeError
from .texels import rasterize_centres


# xatlas's task scheduler can hang in its destructor: it wakes its worker threads without
# their mutex, so a worker still on its way to sleep misses the wake-up and the destructor
# joins it for ever (seen once in CI: the main thread in TaskScheduler::~TaskScheduler, a worker
# in its condition wait).  An atlas is therefore destroyed only once its workers have been idle
# for ATLAS_SETTLE_SECONDS, at a later unwrap or at exit.
ATLAS_SETTLE_SECONDS = 0.1
_retired: list = []  # (time its generate returned, atlas)
_retired_lock = threading.Lock()


def _retire(atlas) -> None:
    """Keep ``atlas`` until its workers have settled; destroy the older ones that have."""
    now = time.monotonic()
    with _retired_lock:
        settled = [a for t, a in _retired if now - t >= ATLAS_SETTLE_SECONDS]
        _retired[:] = [(t, a) for t, a in _retired if now - t < ATLAS_SETTLE_SECONDS] + [(now, atlas)]
    del settled  # the last references: the settled atlases are destroyed here


@atexit.register
def _destroy_retired() -> None:
    with _retired_lock:
        if _retired:
            time.sleep(max(0.0, ATLAS_SETTLE_SECONDS - (time.monotonic() - _retired[-1][0])))
        _retired.clear()


@dataclass
class ObjectChart:
    """One object's unwrap in its own texel rectangle.

    uv: (T, 3, 2) float32 corner UVs in texels of the rectangle (0..width, 0..height).
    """

    uv: np.ndarray
    width: int
    height: int
    density: float  # texels per metre actually used
    from_cache: bool = False


@dataclass
class Placement:
    page: int
    x: int
    y: int


def unwrap(positions: np.ndarray, triangles: np.ndarray, density: float, padding: int,
           max_size: int, cache_dir: str | None = None, key: str | None = None) -> ObjectChart:
    """Unwrap one mesh with xatlas at ``density`` texels per metre.

    positions: (V, 3) world space, metres, already multiplied by the object's
    resolution scale.  A mesh too large for one page is unwrapped again at a
    proportionally lower density.
    """
    path = None
    if cache_dir and key:
        path = os.path.join(cache_dir, f"{key}.npz")
        if os.path.exists(path):
            try:
                data = np.load(path)
                return ObjectChart(data["uv"], int(data["width"]), int(data["height"]),
                                   float(data["density"]), from_cache=True)
            except (OSError, KeyError, ValueError):
                pass  # a damaged cache entry is simply recomputed
    chart = None
    for _ in range(6):
        chart = _xatlas_unwrap(positions, triangles, density, padding)
        largest = max(chart.width, chart.height)
        if largest <= max_size:
            break
        density *= 0.98 * max_size / largest
    else:
        raise BakeError(f"could not fit the unwrap into a {max_size} page")
    if path:
        os.makedirs(cache_dir, exist_ok=True)
        tmp = path + ".tmp.npz"
        np.savez(tmp, uv=chart.uv, width=chart.width, height=chart.height, density=chart.density)
        os.replace(tmp, path)
    return chart


def _xatlas_unwrap(positions, triangles, density, padding) -> ObjectChart:
    import xatlas  # the native wheel loads only when a mesh is unwrapped (cached charts need none)

    atlas = xatlas.Atlas()
    # xatlas wants float32 near the origin; centre first so large worlds keep precision.
    local = positions - positions.mean(axis=0)
    atlas.add_mesh(np.ascontiguousarray(local, np.float32), np.ascontiguousarray(triangles, np.uint32))
    pack = xatlas.PackOptions()
    pack.texels_per_unit = float(density)
    pack.padding = int(padding)
    pack.bilinear = True
    pack.resolution = 0
    atlas.generate(pack_options=pack)
    _, indices, uvs = atlas[0]
    width, height = int(atlas.width), int(atlas.height)
    _retire(atlas)
    uv = uvs[indices.astype(np.int64)] * np.array([width, height], np.float32)
    # xatlas leaves degenerate triangles out of every chart; park them at the origin.
    uv = np.nan_to_num(uv, nan=0.0, posinf=0.0, neginf=0.0)
    return ObjectChart(uv.astype(np.float32), width, height, float(density))


def pack_rectangles(sizes, page_size: int) -> tuple[list[Placement], list[tuple[int, int]]]:
    """Shelf packing of (width, height) rectangles into square pages.

    Returns one placement per rectangle and each page's used (width, height),
    rounded up to a multiple of 4 texels (never more than ``page_size``).
    """
    order = sorted(range(len(sizes)), key=lambda i: (-sizes[i][1], -sizes[i][0]))
    placements: list[Placement | None] = [None] * len(sizes)
    pages = []  # per page: list of shelves [y, height, x_cursor]
    used = []
    for i in order:
        w, h = sizes[i]
        if w > page_size or h > page_size:
            raise BakeError(f"a chart of {w}x{h} texels does not fit a {page_size} page")
        done = False
        for p, shelves in enumerate(pages):
            for shelf in shelves:
                if shelf[1] >= h and shelf[2] + w <= page_size:
                    placements[i] = Placement(p, shelf[2], shelf[0])
                    shelf[2] += w
                    done = True
                    break
            if not done:
                top = shelves[-1][0] + shelves[-1][1] if shelves else 0
                if top + h <= page_size:
                    shelves.append([top, h, w])
                    placements[i] = Placement(p, 0, top)
                    done = True
            if done:
                break
        if not done:
            pages.append([[0, h, w]])
            placements[i] = Placement(len(pages) - 1, 0, 0)
    for shelves in pages:
        width = max(s[2] for s in shelves)
        height = shelves[-1][0] + shelves[-1][1]
        used.append((min(page_size, -(-width // 4) * 4), min(page_size, -(-height // 4) * 4)))
    return placements, used


def existing_uv_is_valid(uv: np.ndarray, triangles_ok: np.ndarray, resolution: int) -> bool:
    """A user's lightmap UVs are kept if inside [0, 1] and no two triangles share a texel.

    uv: (T, 3, 2) corner UVs in [0, 1] page space.  Overlap is tested at texel
    centres at the given resolution.
    """
    if uv is None or not np.all(np.isfinite(uv)):
        return False
    used = uv[triangles_ok]
    if used.size == 0 or used.min() < 0.0 or used.max() > 1.0:
        return False
    tri, texel = rasterize_centres(used * resolution, resolution, resolution)
    if len(texel) == 0:
        return False
    return len(np.unique(texel)) == len(texel)
