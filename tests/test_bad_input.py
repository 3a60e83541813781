"""Bad input gets a correct finite bake or one clear line, and loses nothing (the real-levels issue).

Each case asserts the exact outcome: the page's values, the message, the exit code, and that
the files already there are unchanged.
"""

import hashlib
import math
import os
import signal
import subprocess
import sys
import time

import bpy
import numpy as np
import pytest

from scenes import add_light, box, diffuse_material, plane

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _floor_and_box():
    plane("Floor", (4, 4), (0, 0, 0), material=diffuse_material("Floor"))
    box("Box", (1, 1, 1), (0, 0, 0.5), material=diffuse_material("Box"))
    bpy.context.scene.zenith.texel_density = 4.0


def _bake(tmp_path, name="out"):
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    job = BakeJob(bpy.context, "draft", str(tmp_path / name), bounces=1)
    job.run_blocking()
    return exr.read_exr(str(tmp_path / name / "Scene_lightmap.1001.exr")), job.warnings


def test_an_area_light_of_size_zero_emits_nothing_as_in_cycles(zenith, empty_scene, tmp_path):
    """It wrote NaN into three quarters of the page, and wiped out every other light on it."""
    _floor_and_box()
    add_light("POINT")
    alone, _ = _bake(tmp_path, "point")
    flat = add_light("AREA_SQUARE")
    flat.data.size = 0.0
    page, warnings = _bake(tmp_path, "both")
    assert np.isfinite(page).all()
    assert f"{flat.name}: an area light of size 0 emits nothing (as in Cycles); left out" in warnings
    np.testing.assert_allclose(page, alone, rtol=1e-6, atol=1e-9)


def test_a_light_too_bright_for_half_floats_is_stored_in_float32(zenith, empty_scene, tmp_path):
    """A 1e12 W point light wrote inf into the half-float EXR; its page now holds float32 values,
    1e9 times those of a 1 kW light (light is linear in power)."""
    _floor_and_box()
    light = add_light("POINT")
    light.data.energy = 1e3
    kilowatt, _ = _bake(tmp_path, "kw")
    light.data.energy = 1e12
    page, _ = _bake(tmp_path, "huge")
    assert np.isfinite(page).all() and page.max() > 65504
    lit = kilowatt[..., :3] > 1e-3
    np.testing.assert_allclose(page[..., :3][lit] / kilowatt[..., :3][lit], 1e9, rtol=2e-3)


def _digest(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


@pytest.mark.parametrize("case", ["negative light", "zero power", "negative emission"])
def test_a_scene_that_emits_nothing_real_fails_in_one_line_and_keeps_the_earlier_bake(
        zenith, empty_scene, tmp_path, case):
    from bl_ext.user_default.zenith.kernels.scene import BakeError

    _floor_and_box()
    light = add_light("POINT")
    _bake(tmp_path)
    first = tmp_path / "out" / "Scene_lightmap.1001.exr"
    before = _digest(first)
    expected = {"negative light": "point: negative light power; Zenith bakes only added light (set it to 0 or more)",
                "zero power": "no light emits: 1 light(s) of zero power or size and no emissive surface",
                "negative emission": "Glow: negative emission; Zenith bakes only added light (set it to 0 or more)"}
    if case == "negative light":
        light.data.energy = -100.0
    elif case == "zero power":
        light.data.energy = 0.0
    else:
        glow = add_light("EMISSIVE")
        glow.material_slots[0].material.node_tree.nodes["Emission"].inputs["Strength"].default_value = -5.0
    with pytest.raises(BakeError) as error:
        _bake(tmp_path)
    assert str(error.value) == expected[case]
    assert _digest(first) == before
    assert not [n for n in os.listdir(tmp_path / "out") if ".partial" in n]


def test_no_nan_or_inf_reaches_a_file(zenith, tmp_path):
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.kernels.scene import BakeError

    pixels = np.ones((4, 4, 3), np.float32)
    pixels[1, 2, 0] = np.nan
    pixels[3, 3, 1] = np.inf
    with pytest.raises(BakeError, match="2 values are NaN or infinite; nothing was written"):
        exr.write_exr(str(tmp_path / "bad.exr"), pixels)
    assert not (tmp_path / "bad.exr").exists()


def test_a_surface_too_big_for_a_page_bakes_at_a_density_that_fits(zenith, empty_scene, tmp_path):
    """A 100 km plane ended the process with a segmentation fault (xatlas charting it far larger
    than any page); now its density drops, with a warning, before xatlas sees it."""
    plane("Plain", (1e5, 1e5), (0, 0, 0), material=diffuse_material("Grass"))
    add_light("SUN")
    started = time.perf_counter()
    page, warnings = _bake(tmp_path)
    assert time.perf_counter() - started < 30
    assert np.isfinite(page).all() and page.max() > 0
    assert any(w.startswith("Plain: a triangle 1.414e+05 m across would need") and "unwrapped at" in w
               for w in warnings), warnings


def _cli(*args, cwd):
    return subprocess.run([sys.executable, os.path.join(ROOT, "bin", "zenith"), *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def _saved_level(tmp_path):
    _floor_and_box()
    add_light("AREA_SQUARE")
    blend = tmp_path / "level.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return blend


def _last_line(run):
    assert "Traceback" not in run.stderr and "Warning:" not in run.stderr, run.stderr[-1500:]
    return run.stderr.strip().splitlines()[-1]


def test_the_command_line_checks_its_paths_and_numbers_before_baking(zenith, empty_scene, tmp_path):
    blend = _saved_level(tmp_path)
    out = tmp_path / "maps"
    cases = {("--texel-density", "0"): "zenith: error: --texel-density 0: must be a positive number of texels per metre",
             ("--texel-density", "-5"): "zenith: error: --texel-density -5: must be a positive number of texels per metre",
             ("--report", str(tmp_path / "no" / "r.json")):
                 f"zenith: error: --report {tmp_path / 'no' / 'r.json'}: the folder {tmp_path / 'no'} does not exist",
             ("--save-as", str(tmp_path / "no" / "x.blend")):
                 f"zenith: error: --save-as {tmp_path / 'no' / 'x.blend'}: the folder {tmp_path / 'no'} does not exist"}
    for extra, message in cases.items():
        run = _cli("bake", str(blend), "--preset", "draft", "--output", str(out), *extra, cwd=tmp_path)
        assert run.returncode == 1 and _last_line(run) == message
        assert not out.exists()  # nothing baked, nothing written
    huge = _cli("bake", str(blend), "--preset", "draft", "--output", str(out), "--texel-density", "1e6", cwd=tmp_path)
    assert huge.returncode == 0, huge.stderr[-1500:]
    assert "zenith: warning: Floor: a triangle 5.657 m across would need 5.66e+06 texels" in huge.stderr


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_cancels_the_bake_and_leaves_everything_as_it_was(zenith, empty_scene, tmp_path, sig, code):
    """Ctrl-C printed a KeyboardInterrupt traceback; now one line, exit 128 + the signal, the
    earlier lightmap and the .blend unchanged, no .partial file."""
    blend = _saved_level(tmp_path)
    out = tmp_path / "maps"
    assert _cli("bake", str(blend), "--preset", "draft", "--output", str(out), cwd=tmp_path).returncode == 0
    bpy.context.scene.zenith.texel_density = 40.0  # a bake long enough to be stopped
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    before = (_digest(out / "Scene_lightmap.1001.exr"), _digest(blend))
    process = subprocess.Popen([sys.executable, os.path.join(ROOT, "bin", "zenith"), "bake", str(blend),
                                "--preset", "production", "--bounces", "3", "--output", str(out), "--save"],
                               cwd=tmp_path, stderr=subprocess.PIPE, text=True)
    for line in process.stderr:  # wait until it is baking
        if line.startswith("zenith: direct"):
            break
    process.send_signal(sig)
    rest = process.stderr.read()
    assert process.wait(timeout=300) == code
    name = signal.Signals(sig).name
    assert rest.strip().splitlines()[-1] == (f"zenith: cancelled by {name}: nothing was written; the scene and "
                                             f"earlier lightmaps are as they were")
    assert "Traceback" not in rest
    assert (_digest(out / "Scene_lightmap.1001.exr"), _digest(blend)) == before
    assert not [n for n in os.listdir(out) if ".partial" in n]


def test_a_level_far_from_the_origin_bakes_the_light_it_bakes_at_the_origin(zenith, empty_scene, tmp_path):
    """The courtyard moved 20 km and 200 km along x and y baked 3.3% and 19% differently (and
    5.5% too bright).  Baked in a frame at its own centre it differs from its bake at the origin
    by a fraction of what another seed changes: at 20 km by float rounding only; at 200 km Blender
    itself keeps object locations in float32, 1/64 m apart there, so the boxes really move by
    up to 8 mm against the floor."""
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from scenes import small_room

    small_room()
    for kind in ("POINT", "SPOT", "SUN", "AREA_SQUARE"):
        add_light(kind)
    bpy.context.scene.zenith.texel_density = 6.0

    def bake(name, seed=1):
        BakeJob(bpy.context, "draft", str(tmp_path / name), bounces=1, overrides={"seed": seed}).run_blocking()
        return exr.read_exr(str(tmp_path / name / "Scene_lightmap.1001.exr"))[..., :3]

    def rel(a, b):
        return float(np.sqrt(np.mean((a - b) ** 2)) / b.mean())

    home = bake("home")
    seed_noise = rel(bake("seed", seed=2), home)
    moved = 0.0
    for distance, bound in ((2e4, 0.1), (2e5, 0.5)):
        for ob in bpy.context.scene.objects:
            ob.location.x += distance - moved
            ob.location.y += distance - moved
        moved = distance
        away = bake(f"at {distance:.0f} m")
        print(f"{distance / 1e3:.0f} km: {rel(away, home):.5f} from the bake at the origin (another seed: "
              f"{seed_noise:.4f}); mean {away.mean() / home.mean():.5f}")
        assert rel(away, home) < bound * seed_noise
        assert abs(away.mean() / home.mean() - 1) < 1e-3


def test_a_mesh_whose_faces_all_have_zero_area_is_named_and_the_rest_bakes(zenith, empty_scene, tmp_path):
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from scenes import plane

    plane("Floor", (2, 2), (0, 0, 0))
    mesh = bpy.data.meshes.new("Flat")
    mesh.from_pydata([(0, 0, 1), (1, 0, 1), (2, 0, 1), (3, 0, 1)], [], [(0, 1, 2), (1, 2, 3)])
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Collinear", mesh))
    bpy.ops.object.light_add(type="SUN")
    job = BakeJob(bpy.context, "draft", str(tmp_path), bounces=0)
    report = job.run_blocking()
    assert "Collinear: every face has zero area, so no texels" in report["warnings"]
    assert all(np.all(np.isfinite(p)) for p in job.result.pages)
