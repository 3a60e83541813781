"""Batched ray queries against one embree scene, spread over all cores.

embreex releases the GIL inside ``EmbreeScene.run``, so a thread pool over
fixed-size chunks gives close to linear scaling without copying the scene.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .numerics import TINY

MISS = np.float32(1e30)
CHUNK = 65536


def worker_count() -> int:
    """Threads for ray batches: every core the process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def run_chunks(work, count: int, threads: int) -> None:
    """Call work(0) .. work(count - 1), spread over ``threads`` threads.

    For numpy and embreex work, which release the GIL, this uses every core.
    """
    if threads > 1 and count > 1:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(work, range(count)))
    else:
        for k in range(count):
            work(k)


def ray_offset(points: np.ndarray, scene_extent: float) -> np.ndarray:
    """Self-intersection offset per point, metres: (N,) float32.

    Float32 hit points carry an error of a few ulps of their largest
    coordinate; 32 ulps of that plus a millionth of the scene's size keeps
    rays off their own surface from 1 mm to 10 km scenes.
    """
    magnitude = np.abs(points).max(axis=1) if len(points) else np.zeros(0)
    return (magnitude * (32.0 * 2.0 ** -23) + 1e-6 * scene_extent).astype(np.float32)


class Tracer:
    """One embree scene over world-space triangles.

    vertices: (V, 3) world space, metres.  triangles: (T, 3) int indices.
    Primitive ids returned by queries index ``triangles``.
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, threads: int | None = None):
        from embreex import mesh_construction, rtcore_scene  # native: loaded by the first ray scene

        self.vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int32)
        self.threads = threads or worker_count()
        self.ray_count = 0
        self._lock = threading.Lock()
        lo = self.vertices.min(axis=0) if len(self.vertices) else np.zeros(3)
        hi = self.vertices.max(axis=0) if len(self.vertices) else np.zeros(3)
        self.extent = float(np.linalg.norm(hi - lo))
        self._scene = None
        if len(self.triangles):
            self._scene = rtcore_scene.EmbreeScene()
            mesh_construction.TriangleMesh(self._scene, self.vertices, self.triangles)
            # The first query commits the BVH; do it here so later threads only read.
            self._scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32), query="OCCLUDED")
        edge1 = self.vertices[self.triangles[:, 1]] - self.vertices[self.triangles[:, 0]]
        edge2 = self.vertices[self.triangles[:, 2]] - self.vertices[self.triangles[:, 0]]
        normal = np.cross(edge1.astype(np.float64), edge2.astype(np.float64))
        length = np.linalg.norm(normal, axis=1, keepdims=True)
        self.face_normals = (normal / np.maximum(length, TINY)).astype(np.float32)

    def offset(self, points: np.ndarray) -> np.ndarray:
        """Per-point self-intersection offset in metres, (N,) float32."""
        return ray_offset(points, self.extent)

    def _run(self, origins, directions, distances, query, serial=False):
        n = len(origins)
        origins = np.ascontiguousarray(origins, dtype=np.float32)
        directions = np.ascontiguousarray(directions, dtype=np.float32)
        if distances is None:
            distances = np.full(n, MISS, np.float32)
        distances = np.ascontiguousarray(np.broadcast_to(distances, (n,)), dtype=np.float32)
        with self._lock:
            # Rays with tfar 0 are placeholders embree skips; they are not counted.
            self.ray_count += int(np.count_nonzero(distances > 0))
        if query == "OCCLUDED":
            out = np.zeros(n, bool)
        else:
            out = (np.full(n, MISS, np.float32), np.full(n, -1, np.int32))
        if self._scene is None or n == 0:
            return out

        def work(start):
            stop = min(start + CHUNK, n)
            sl = slice(start, stop)
            if query == "OCCLUDED":
                hit = self._scene.run(origins[sl], directions[sl], dists=distances[sl].copy(), query="OCCLUDED")
                out[sl] = hit >= 0
            else:
                result = self._scene.run(origins[sl], directions[sl], dists=distances[sl].copy(), output=True)
                prim = result["primID"]
                t = np.where(prim >= 0, result["tfar"], MISS)
                out[0][sl] = t
                out[1][sl] = prim

        starts = range(0, n, CHUNK)
        run_chunks(lambda k: work(starts[k]), len(starts), 1 if serial else self.threads)
        return out

    def occluded(self, origins, directions, distances=None, serial=False) -> np.ndarray:
        """True where a segment origin + t dir, 0 < t < distance, hits anything: (N,) bool.

        serial: trace on the calling thread (the caller already runs one batch per core)."""
        return self._run(origins, directions, distances, "OCCLUDED", serial)

    def intersect(self, origins, directions, distances=None, serial=False):
        """Closest hit: (t (N,) float32, MISS where none; primitive (N,) int32, -1 where none)."""
        return self._run(origins, directions, distances, "INTERSECT", serial)
