"""The progressive bake (kernels.progressive): its rounds' error estimate against its closed
form, and the stopping rules for a target error and a time budget, through the bake job and
the command line."""

import bpy
import numpy as np

from kernels import progressive
from scenes import add_light, small_room
from test_workflow import run_cli


def test_the_rounds_standard_error_is_the_standard_error_of_their_ray_weighted_mean():
    """Rounds of 1/16, 1/16, 1/8, 1/4 and 1/2 of the rays, each a mean of its rays (variance
    sigma^2 / (fraction N)): the pooled between-round estimate of the standard error of their
    weighted mean is sigma / sqrt(N) in expectation (here within 3% over 20,000 texels), and a
    texel whose rounds agree is settled."""
    rng = np.random.default_rng(3)
    texels, sigma, rays = 20_000, 0.4, 96
    rounds = progressive.RoundSum(texels)
    for fraction in progressive.DIRECT_ROUNDS:
        noise = rng.normal(0.0, sigma / np.sqrt(fraction * rays), texels)
        rounds.add(np.repeat((2.0 + noise)[:, None], 3, axis=1), fraction)
    expected = sigma / np.sqrt(rays)
    assert abs(np.sqrt(np.mean(rounds.standard_error() ** 2)) / expected - 1) < 0.03
    assert abs(float(np.mean(rounds.mean())) - 2.0) < 3 * expected / np.sqrt(texels)
    flat = progressive.RoundSum(4)
    for fraction in (0.5, 0.5):
        flat.add(np.ones((4, 3)), fraction)
    assert len(flat.unsettled(0.01)) == 0 and np.all(flat.standard_error() == 0)


def _room(scene):
    small_room()
    add_light("AREA_SQUARE")
    add_light("POINT")
    scene.zenith.texel_density = 8.0


def _levels(tmp_path, goal):
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    report = BakeJob(bpy.context, "production", str(tmp_path), bounces=2, goal=goal).run_blocking()
    return report["progressive"]


def test_a_target_error_stops_at_the_first_level_whose_estimate_meets_it(zenith, empty_scene, tmp_path):
    """A full progressive bake's estimates fall from its first light to its last level.  Asked
    for the third level's estimate, the same bake stops there, "target", with the same levels
    before it (the same seed)."""
    from bl_ext.user_default.zenith.kernels.progressive import Goal

    _room(empty_scene)
    full = _levels(tmp_path / "full", Goal())
    estimates = [level["error_estimate"] for level in full["levels"]]
    assert full["stopped"] == "done" and len(estimates) == 5
    assert estimates[-1] < estimates[0]
    target = estimates[2] * 1.0001
    short = _levels(tmp_path / "short", Goal(target_error=target))
    assert short["stopped"] == "target"
    got = [level["error_estimate"] for level in short["levels"]]
    first_met = next(k for k, e in enumerate(estimates) if e <= target)
    assert len(got) == first_met + 1 and np.allclose(got, estimates[:first_met + 1])


def test_a_time_budget_stops_before_a_level_that_would_end_past_it(zenith, empty_scene, tmp_path):
    """With a budget just past the first light's seconds the bake keeps its first light and
    stops, "budget", before its levels' predicted seconds would pass the budget."""
    from bl_ext.user_default.zenith.kernels.progressive import Goal

    _room(empty_scene)
    full = _levels(tmp_path / "full", Goal())
    budget = full["levels"][0]["seconds"] * 1.5
    short = _levels(tmp_path / "short", Goal(time_budget=budget))
    assert short["stopped"] == "budget" and len(short["levels"]) < len(full["levels"])
    assert short["levels"][-1]["seconds"] <= budget * 1.5  # a level's seconds vary from run to run


def test_the_command_line_says_where_and_why_a_progressive_bake_stopped(zenith, empty_scene, tmp_path):
    _room(empty_scene)
    blend = tmp_path / "level.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    done = run_cli("bake", str(blend), "--preset", "draft", "--bounces", "1", "--output", str(tmp_path / "maps"),
                   "--target-error", "0.9", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    line = done.stderr.strip().splitlines()[-1]
    assert line.startswith("zenith: stopped at first light") and line.endswith("the target error is met"), line
    bad = run_cli("bake", str(blend), "--target-error", "0", cwd=tmp_path)
    assert bad.returncode == 1
    assert bad.stderr.strip().splitlines()[-1] == "zenith: error: --target-error 0: must be a positive number"
