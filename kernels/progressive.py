"""A bake that shows its light within seconds and refines it in place, to a target error or a
time budget (the 2009 talk's "real time preview" and "user controlled quality-time tradeoff").

The texels are placed once (lightmap.begin).  The direct light is traced in rounds, each a
fraction of the preset's rays with its own random stream, and the rounds are averaged by their
rays, so the last round leaves the preset's ray count and nothing is traced twice.  A coarse
indirect pass (few gather clusters and rays) follows the first two rounds; the preset's own
indirect pass follows the last.  Every level's light is published as finished pages.

The bake estimates its own error, relative to the converged lightmap, from what it computed:
- the direct light's standard error per texel, from the spread of the rounds about their mean;
- the indirect light's, from the gather's records (the largest standard error among the records
  a texel interpolates) and, once the preset's indirect pass ran, at least that pass's own bound
  and its difference to the coarse pass (successive levels: the finer level's error is about
  r / sqrt(1 + r^2) of their difference, r its error relative to the coarser one's, from their
  gather work);
the texels' root mean square of the total over their mean light.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from . import indirect, lightmap

DIRECT_ROUNDS = (1 / 16, 1 / 16, 1 / 8, 1 / 4, 1 / 2)  # fractions of the preset's rays, adding up to 1
# After the first two rounds a texel takes the next only while its mean's relative standard error
# is above this (direct.ADAPTIVE_ERROR's test, across rounds): more rays where they matter.
ROUND_TOLERANCE = 0.01
COARSE_INDIRECT = dict(indirect="draft", texels_per_cluster=48, gather_rays=64)


@dataclass
class Goal:
    """When a progressive bake stops early: its estimate at or under ``target_error``, or its next
    level not finishing within ``time_budget`` seconds from the start."""

    target_error: float | None = None
    time_budget: float | None = None


@dataclass
class Level:
    """One published level: its name, seconds since the bake began, the error estimate and the
    result (pages, stats)."""

    name: str
    seconds: float
    estimate: float
    result: lightmap.BakeResult


@dataclass
class Refined:
    """A progressive bake's last level's result, every level, and why it stopped: "done",
    "target", "budget" or "cancelled"."""

    result: lightmap.BakeResult
    levels: list = field(default_factory=list)
    stopped: str = "done"


class RoundSum:
    """The direct rounds' running ray-weighted sums per texel: the mean (V, 3) and the standard
    error of the mean of its channel average (V,) (between-round spread, pooled).  A round may
    light some texels only (``rows``); each texel's sums hold the rounds it took."""

    def __init__(self, texels: int):
        self.weight, self.rounds = np.zeros(texels), np.zeros(texels, np.int32)
        self.sum, self.square = np.zeros((texels, 3)), np.zeros(texels)

    def add(self, light: np.ndarray, weight: float, rows=slice(None)):
        light = np.asarray(light, np.float64)
        scalar = light.mean(axis=1)
        self.sum[rows] += weight * light
        self.square[rows] += weight * scalar * scalar
        self.weight[rows] += weight
        self.rounds[rows] += 1

    def mean(self) -> np.ndarray:
        return (self.sum / np.maximum(self.weight, 1e-30)[:, None]).astype(np.float32)

    def standard_error(self) -> np.ndarray:
        """sqrt(sum w (x - mean)^2 / ((R - 1) sum w)): the spread of R rounds whose variance goes
        as 1 / w, as the variance of their mean."""
        weight = np.maximum(self.weight, 1e-30)
        mean = self.sum.mean(axis=1) / weight
        spread = np.maximum(self.square / weight - mean * mean, 0.0)
        return np.sqrt(spread / np.maximum(self.rounds - 1, 1))

    def unsettled(self, tolerance: float) -> np.ndarray:
        """The texels whose mean's relative standard error is above ``tolerance``."""
        mean = self.sum.mean(axis=1) / np.maximum(self.weight, 1e-30)
        return np.flatnonzero(self.standard_error() > tolerance * np.abs(mean))


def relative_error(light: np.ndarray, *errors) -> float:
    """The root mean square of the texels' errors (V,) over the mean of their light (V, 3)."""
    total = sum(np.asarray(e, np.float64) ** 2 for e in errors if e is not None)
    mean = float(np.mean(light))
    return float(np.sqrt(np.mean(total)) / mean) if mean > 0 and np.ndim(total) else 0.0


def gather_work(settings, texels: int) -> float:
    """Gather rays of an indirect pass's first level: its clusters x rays."""
    s = indirect.resolve_settings(dict(preset=settings.indirect, clusters=settings.clusters,
                              texels_per_cluster=settings.texels_per_cluster, gather_rays=settings.gather_rays))
    clusters = s["clusters"] or min(max(1, -(-texels // int(s["texels_per_cluster"]))), int(s["max_clusters"]))
    return float(clusters * s["gather_rays"])


def round_settings(settings, fraction: float, texels: int, lights):
    """The settings of a direct round of ``fraction`` of the rays: a sun the whole bake shadows by a
    map keeps its map (the cost test of "auto" is the whole bake's)."""
    methods = {lightmap.sun_shadow_method(settings, sun, texels) for sun in lights
               if sun.kind == "SUN" and sun.casts_shadows}
    sun_shadows = methods.pop() if len(methods) == 1 else settings.sun_shadows
    return dataclasses.replace(settings, shadow_samples=max(1, round(settings.shadow_samples * fraction)),
                               emissive_samples=max(1, round(settings.emissive_samples * fraction)),
                               sun_shadows=sun_shadows)


class ProgressiveBake:
    """The levels of one progressive bake (the module's docstring), each handed to ``on_level``."""

    def __init__(self, start: lightmap.BakeStart, albedo_pages=None, goal: Goal | None = None, on_level=None):
        self.start, self.albedo_pages, self.goal, self.on_level = start, albedo_pages, goal or Goal(), on_level
        self.settings = start.run.settings
        self.rounds = RoundSum(len(start.found.points))
        self.lit = None
        self.indirect = self.indirect_error = self.indirect_stats = None
        self.coarse = None  # (indirect light (V, 3), seconds, gather work)
        self.sky_light, self.transfer = 0.0, None
        self.levels = []
        self.clock = time.perf_counter()
        self.direct_seconds = 0.0

    def elapsed(self) -> float:
        return time.perf_counter() - self.clock

    def run(self) -> Refined:
        scene, bounces = self.start.scene, self.settings.bounces
        if scene.sky is not None:
            sky_light, self.transfer = lightmap.sky_pass(self.start.run, scene, self.start.found)
            self.sky_light = 0.0 if scene.sky.prt else sky_light
        done = 0.0
        for k, fraction in enumerate(DIRECT_ROUNDS):
            if k >= 2 and self.over_budget(self.direct_seconds / done * fraction):
                return self.refined("budget")
            self.direct_round(fraction)
            done += fraction
            if k == 0:
                continue
            if k == 1 and bounces > 0:
                self.coarse_indirect()
            self.publish("first light" if k == 1 else f"direct rays {done:.0%}")
            if self.target_met():
                return self.refined("target")
        if bounces > 0:
            light, seconds, work = self.coarse
            final_work = gather_work(self.settings, len(self.start.found.points))
            if self.over_budget(seconds * final_work / max(work, 1.0)):
                return self.refined("budget")
            self.final_indirect()
            self.publish("indirect")
        return self.refined("target" if self.target_met() else "done")

    def direct_round(self, fraction: float):
        """One round of direct rays, averaged into the rounds so far: after the first two, at the
        texels whose light is not yet settled (ROUND_TOLERANCE) only."""
        run, scene, found = self.start.run, self.start.scene, self.start.found
        settings = round_settings(self.settings, fraction, len(found.points), scene.lights)
        rows = None if int(self.rounds.rounds.max(initial=0)) < 2 else self.rounds.unsettled(ROUND_TOLERANCE)
        clock = time.perf_counter()
        run.phases.begin("direct")
        lit = lightmap.direct_pass(dataclasses.replace(run, settings=settings), scene, found, rows=rows)
        self.direct_seconds += time.perf_counter() - clock
        self.rounds.add(lit.light, fraction, slice(None) if rows is None else rows)
        rays = lit.rays + (self.lit.rays if self.lit is not None else 0)
        self.lit = lightmap.DirectPass(self.rounds.mean(), lit.emitters, lit.sun_methods, rays, self.direct_seconds)

    def coarse_indirect(self):
        """A cheap indirect pass on the first rounds' direct light: the first light's bounces."""
        run, scene, found = self.start.run, self.start.scene, self.start.found
        settings = dataclasses.replace(self.settings, **COARSE_INDIRECT)
        clock = time.perf_counter()
        run.phases.begin("indirect")
        light, stats = lightmap.indirect_pass(dataclasses.replace(run, settings=settings), scene, found, self.lit,
                                              self.albedo_pages)
        self.coarse = (light, time.perf_counter() - clock, gather_work(settings, len(found.points)))
        self.indirect, self.indirect_stats = light, stats
        self.indirect_error = stats.get("texel noise")

    def final_indirect(self):
        """The preset's indirect pass on the full direct light; its error from its difference to
        the coarse pass's, at least the bound its own records give (the module's docstring)."""
        run, scene, found = self.start.run, self.start.scene, self.start.found
        run.phases.begin("indirect")
        light, stats = lightmap.indirect_pass(run, scene, found, self.lit, self.albedo_pages)
        coarse, _, work = self.coarse
        r = np.sqrt(work / max(gather_work(self.settings, len(found.points)), 1.0))
        difference = np.abs(np.asarray(light, np.float64) - coarse).mean(axis=1)
        self.indirect, self.indirect_stats = light, stats
        bound = np.asarray(stats.get("texel noise", 0.0), np.float64)
        self.indirect_error = np.maximum(r / np.sqrt(1.0 + r * r) * difference, bound)

    def light(self) -> np.ndarray:
        light = self.lit.light.astype(np.float64) + self.sky_light
        return light + self.indirect if self.indirect is not None else light

    def estimate(self) -> float:
        return relative_error(self.light(), self.rounds.standard_error(), self.indirect_error)

    def publish(self, name: str):
        light = self.light().astype(np.float32)
        result = lightmap.finish(self.start, self.lit, light, self.transfer, self.indirect_stats)
        level = Level(name, self.elapsed(), self.estimate(), result)
        result.stats["error_estimate"] = level.estimate
        self.levels.append(level)
        if self.on_level is not None:
            self.on_level(level)
        self.start.run.check_cancel()

    def target_met(self) -> bool:
        target = self.goal.target_error
        return target is not None and bool(self.levels) and self.levels[-1].estimate <= target

    def over_budget(self, predicted_seconds: float) -> bool:
        budget = self.goal.time_budget
        return budget is not None and self.elapsed() + predicted_seconds > budget

    def refined(self, stopped: str) -> Refined:
        if not self.levels:
            self.publish("first light")
        result = self.levels[-1].result
        result.stats["progressive"] = {"stopped": stopped, "levels": [
            {"name": l.name, "seconds": l.seconds, "error_estimate": l.estimate} for l in self.levels]}
        return Refined(result, self.levels, stopped)


def refine(meshes, lights, settings, layout_pages, progress=None, cancelled=None, sky=None, cache_dir=None,
           albedo_pages=None, goal: Goal | None = None, on_level=None) -> Refined:
    """A progressive bake of what lightmap.bake takes: every level handed to ``on_level(Level)``
    as it is made, the last one returned with why the bake stopped.  Cancelled propagates from
    ``cancelled()``; the levels published before it stand."""
    start = lightmap.begin(meshes, lights, settings, layout_pages, progress, cancelled, sky, cache_dir)
    return ProgressiveBake(start, albedo_pages, goal, on_level).run()
