"""A bake split into tasks that can run on different machines and give the one-machine bake's
lightmaps bit for bit.

The stages, in order (the add-on's farm module runs the first and the last inside Blender):
- prepare: the scene's snapshot, unwrap and colour bakes, saved as the job's inputs;
- direct, task k of N: the direct pass's k-th run of chunks (DirectOptions.part);
- light: the direct parts added up, then indirect and sky light and the finished pages
  (lightmap.light_and_finish), saved as the job's result;
- merge: the pages and materials written as a one-machine bake writes them.
Every task begins with lightmap.begin, so each draws the random stream a one-machine bake draws.
Each stage's output is one file in the job's work folder, written whole or not at all (a temporary
file renamed), with a sidecar naming the format, the SHA-256 of the content and the inputs it came
from: a task run again repeats its own work and nothing else, and a missing, damaged or stale file
is refused by name.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from dataclasses import dataclass

import numpy as np

from . import lightmap
from .scene import BakeError

FORMAT = 1
INPUTS = "inputs"
RESULT = "result"


@dataclass
class BakeInputs:
    """What lightmap.bake takes: the snapshots, the lights, the settings, the layout's page sizes,
    the sky (a kernels.skylight.SkySpec or None) and the colour bakes' albedo pages (or None)."""

    meshes: list
    lights: list
    settings: object
    layout_pages: list
    sky: object = None
    albedo_pages: list | None = None

    def digest(self) -> str:
        """SHA-256 of the scene's geometry, lightmap UVs and lights: what the merge checks the level
        it writes into against."""
        h = hashlib.sha256()
        for m in self.meshes:
            h.update(m.name.encode())
            for array in (m.positions, m.triangles, m.lightmap_uv):
                if array is not None:
                    h.update(np.ascontiguousarray(array).tobytes())
            h.update(repr(m.page).encode())
        for light in self.lights:
            h.update(repr(sorted(vars(light).items())).encode())
        h.update(repr(self.layout_pages).encode())
        return h.hexdigest()


def direct_name(task: int) -> str:
    return f"direct.{task}"


def _paths(folder: str, name: str) -> tuple[str, str]:
    return os.path.join(folder, f"{name}.pkl"), os.path.join(folder, f"{name}.json")


def _replace(path: str, data: bytes) -> None:
    """Write ``path`` whole or not at all: a temporary file beside it, then renamed."""
    temporary = f"{path}.{os.getpid()}.tmp"
    with open(temporary, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(temporary, path)


def write(folder: str, name: str, payload, inputs: str) -> None:
    """Save ``payload`` as the stage file ``name`` of the job's work ``folder``, made from ``inputs``
    (their digest)."""
    os.makedirs(folder, exist_ok=True)
    data = pickle.dumps(payload, protocol=5)
    path, sidecar = _paths(folder, name)
    _replace(path, data)
    _replace(sidecar, json.dumps({"format": FORMAT, "stage": name, "sha256": hashlib.sha256(data).hexdigest(),
                                  "inputs": inputs}, indent=1).encode())


def read(folder: str, name: str, inputs: str | None = None):
    """The payload of stage file ``name``; BakeError naming the file where it is missing, damaged,
    of another format or made from other inputs than ``inputs``."""
    path, sidecar = _paths(folder, name)
    if not (os.path.isfile(path) and os.path.isfile(sidecar)):
        raise BakeError(f"{path}: missing; run the task that writes {name!r} again")
    with open(sidecar) as f:
        meta = json.load(f)
    with open(path, "rb") as f:
        data = f.read()
    if meta.get("format") != FORMAT:
        raise BakeError(f"{path}: written by another version of Zenith (format {meta.get('format')}); "
                        f"run the job again from its prepare task")
    if hashlib.sha256(data).hexdigest() != meta.get("sha256"):
        raise BakeError(f"{path}: damaged (its checksum does not match); run the task that writes {name!r} again")
    if inputs is not None and meta.get("inputs") != inputs:
        raise BakeError(f"{path}: made from another prepare of the job; run the task that writes {name!r} again")
    return pickle.loads(data)


def save_inputs(folder: str, inputs: BakeInputs) -> str:
    """The prepare stage's file; returns the inputs' digest."""
    digest = inputs.digest()
    write(folder, INPUTS, inputs, digest)
    return digest


def load_inputs(folder: str) -> tuple[BakeInputs, str]:
    inputs = read(folder, INPUTS)
    return inputs, inputs.digest()


def _begin(inputs: BakeInputs, folder: str, progress=None, cancelled=None) -> lightmap.BakeStart:
    return lightmap.begin(inputs.meshes, inputs.lights, inputs.settings, inputs.layout_pages, progress,
                          cancelled, inputs.sky, os.path.join(folder, "cache"))


def direct_task(folder: str, task: int, tasks: int, progress=None, cancelled=None) -> None:
    """Direct task ``task`` of ``tasks``: its part of the direct light, saved (V, 3) float32 with 0
    at the other parts' texels."""
    if not 0 <= task < tasks:
        raise BakeError(f"direct task {task}: the job has tasks 0 to {tasks - 1}")
    inputs, digest = load_inputs(folder)
    start = _begin(inputs, folder, progress, cancelled)
    start.run.phases.begin("direct")
    lit = lightmap.direct_pass(start.run, start.scene, start.found, part=(task, tasks))
    start.run.phases.end()
    write(folder, direct_name(task), {"light": lit.light, "rays": lit.rays, "seconds": lit.seconds,
                                      "phase_seconds": dict(start.run.phases.seconds)}, digest)


def light_task(folder: str, tasks: int, progress=None, cancelled=None) -> lightmap.BakeResult:
    """The direct parts added up, then indirect and sky light and the finished pages: the job's
    result, saved and returned."""
    inputs, digest = load_inputs(folder)
    parts = [read(folder, direct_name(k), digest) for k in range(tasks)]
    start = _begin(inputs, folder, progress, cancelled)
    start.run.phases.begin("direct")
    lit = lightmap.direct_pass(start.run, start.scene, start.found, part=(0, 0))  # the stream, no rays
    light = parts[0]["light"].copy()
    for part in parts[1:]:
        light += part["light"]
    lit.light, lit.rays, lit.seconds = light, sum(p["rays"] for p in parts), sum(p["seconds"] for p in parts)
    result = lightmap.light_and_finish(start, lit, inputs.albedo_pages)
    result.stats["farm_tasks"] = tasks
    write(folder, RESULT, result, digest)
    return result


def load_result(folder: str, inputs: str) -> lightmap.BakeResult:
    """The light task's result, checked against the merge's own inputs' digest."""
    return read(folder, RESULT, inputs)
