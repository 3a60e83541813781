"""Sky light (kernels/skylight.py, addon/sky_prt.py, addon/sky_relight.py): closed forms, the CIE sky's level from the
atmosphere, the time-of-day fit against direct projection, Cycles parity per SH order, and the
PRT node group relighting a material when the time of day changes."""

import argparse
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from kernels import atmosphere, cie, prt, sh, skylight
from kernels.raytrace import Tracer
from kernels.scene import BakeError
from kernels.texels import orthonormal_basis, rasterize
from geometry import far_away_triangle, well

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DRAFT = dict(table_sizes="draft")  # the sky's level only needs the irradiance table


# ---------------------------------------------------------------------------------------------
# Kernels


def test_kernels_import_without_blender():
    code = "import sys; sys.modules['bpy'] = None; import kernels.skylight"
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("half_angle_deg", [20.0, 60.0])
def test_texel_at_the_bottom_of_a_well_of_half_angle_a_under_a_uniform_sky_gets_pi_sin2_a(half_angle_deg):
    a = math.radians(half_angle_deg)
    depth = 2.0
    texels, rays = 16, 1024
    up = np.tile([0.0, 0.0, 1.0], (texels, 1))
    spec = skylight.SkySpec(kind="uniform", strength=2.5)  # radiance 2.5 everywhere
    light, transfer = skylight.static_sky_light(well(depth * math.tan(a), depth), np.zeros((texels, 3)), up, up,
                                                spec, bands=3, rays=rays, rng=np.random.default_rng(3))
    assert light.shape == (texels, 3) and transfer.shape == (texels, 9)
    expected = 2.5 * math.sin(a) ** 2  # E / pi = L sin^2 a: the opening's cosine-weighted solid angle / pi
    sigma = 2.5 * math.sqrt(math.sin(a) ** 2 * math.cos(a) ** 2 / (texels * rays))  # binomial, unstratified
    assert abs(light.mean() - expected) < 4 * sigma + 1e-4 * 2.5
    np.testing.assert_allclose(light[:, 0], light[:, 2])  # a grey sky gives grey light


@pytest.mark.parametrize("cie_type, elevation", [(5, 30.0), (12, 8.0), (12, 55.0), (15, 35.0), (1, 70.0)])
def test_cie_sky_horizontal_irradiance_equals_the_atmospheres_ground_sky_irradiance(cie_type, elevation):
    spec = skylight.SkySpec(kind="cie", cie_type=cie_type, sun_elevation_deg=elevation, sun_azimuth_deg=140.0,
                            **DRAFT)
    tables = skylight.atmosphere_tables(spec)
    table = atmosphere.sky_irradiance(tables, 0.0, spec.sun_direction)[0]
    # The radiance itself, integrated with cos Z over the sky: the table's value per channel.
    dirs, w = cie.hemisphere_quadrature(64)
    radiance = skylight.sky_radiance(spec, dirs)
    # (cie.py normalises on its 48-node rule; this 64-node rule differs by < 1e-5 at the sun's peak.)
    np.testing.assert_allclose((radiance * (dirs[:, 2] * w)[:, None]).sum(axis=0), table, rtol=3e-5)
    # Colour: every direction has the irradiance's colour.
    np.testing.assert_allclose(radiance[:, 0] / table[0], radiance[:, 2] / table[2], rtol=1e-9)
    # Its SH: the horizontal irradiance converges to the table as bands grow (the clamped cosine
    # has no l = 3 term, so 3 bands carry the l = 4 error). Measured for these skies: up to 3.5%
    # (type 12 at 8 deg) with 3 bands, 0.9% with 5, 0.08% with 9; type 5 is exact.
    up = np.array([[0.0, 0.0, 1.0]])
    errors = [abs(sh.irradiance(skylight.project_sky_sh(spec, b), up)[0] / table - 1).max() for b in (3, 5, 9)]
    assert errors[0] < 0.05 and errors[1] < 0.012 and errors[2] < 0.002, errors
    if cie_type == 5:
        assert max(errors) < 1e-3
    # And a lightmap texel that sees the whole sky stores E / pi through PRT (T_lm of an open
    # texel is the cosine lobe; its Monte Carlo noise here is ~0.3%).
    texels = np.zeros((8, 3))
    normals = np.tile(up, (8, 1))
    light, _ = skylight.static_sky_light(far_away_triangle(), texels, normals, normals, spec, bands=3, rays=1024)
    np.testing.assert_allclose(light.mean(axis=0), sh.irradiance(skylight.sky_sh(spec, 3), up)[0] / np.pi,
                               rtol=0.01)


@pytest.mark.parametrize("kind", ["cie", "atmosphere"])
def test_relighting_a_new_sun_by_the_polynomial_equals_projecting_that_suns_sky(kind):
    spec = skylight.SkySpec(kind=kind, cie_type=12, degree=12, **DRAFT)
    t = time.perf_counter()
    fit = skylight.sky_fit_table(spec, bands=3)
    seconds = time.perf_counter() - t
    rng = np.random.default_rng(5)
    worst = 0.0
    for elevation, azimuth in zip(rng.uniform(0.0, 90.0, 12), rng.uniform(0.0, 360.0, 12)):
        sun = spec.with_sun(elevation, azimuth)
        direct = skylight.project_sky_sh(sun, 3)
        fitted = skylight.sky_sh(sun, 3, fit=fit)
        worst = max(worst, np.linalg.norm(fitted - direct) / np.linalg.norm(direct))
    t = time.perf_counter()
    for k in range(200):
        fit.coefficients(10.0 + 0.3 * k, 2.0 * k)
    per_sun_ms = (time.perf_counter() - t) / 200 * 1e3
    print(f"{kind}: fit error {fit.fit_error:.2e}, hold-out {fit.holdout_error:.2e}, level {fit.level_error:.2e}, "
          f"random suns {worst:.2e}; fit {seconds:.2f} s, {per_sun_ms:.3f} ms per sun")
    # Measured (draft tables, degree 12): CIE fit 1.4e-5, hold-out 1.6e-4 (the level table's
    # log-linear interpolation, 2.3e-4, dominates); atmosphere fit 4.7e-3, hold-out 4.8e-3 (the
    # tables are piecewise linear in mu_s: kinks no polynomial follows).
    assert worst <= 1.5 * fit.holdout_error + 1e-6
    assert fit.holdout_error < (5e-4 if kind == "cie" else 1e-2)
    assert fit.level_error < 5e-4
    # The rotation is exact: the same elevation at two azimuths differs only by rotate_z.
    a, b = fit.coefficients(33.0, 10.0), fit.coefficients(33.0, 250.0)
    np.testing.assert_allclose(sh.rotate_z(a, -math.radians(240.0)), b, rtol=1e-10, atol=1e-14)


def test_sky_below_the_lowest_sun_is_black_and_twilight_is_finite():
    for kind in ("cie", "atmosphere"):
        spec = skylight.SkySpec(kind=kind, **DRAFT)
        fit = skylight.sky_fit_table(spec, bands=3)
        for elevation in (-30.0, -12.5):
            assert np.all(fit.coefficients(elevation, 90.0) == 0.0)
        dusk = fit.coefficients(-4.0, 270.0)
        noon = fit.coefficients(60.0, 180.0)
        assert np.isfinite(dusk).all() and 0 < dusk[0].max() < 0.1 * noon[0].max()


def test_the_atmospheres_twilight_has_its_own_polynomial():
    """Suns between the lowest (-12 deg) and the horizon: the twilight polynomial against direct
    projection. Measured on draft tables: 0.8% at -1 deg, 3.0% at -4 deg, 12.9% at -8 deg (where
    the level table's linear twilight interpolation dominates); holding the day's shape of 0 deg
    missed by 7%, 30% and 63% (preview tables)."""
    spec = skylight.SkySpec(kind="atmosphere", **DRAFT)
    fit = skylight.sky_fit_table(spec, bands=3)
    assert fit.twilight is not None and fit.twilight_range_deg[1] == skylight.DAY_RANGE_DEG[0]
    errors = {}
    for elevation in (-1.0, -4.0, -8.0):
        direct = skylight.project_sky_sh(spec.with_sun(elevation, 0.0), 3)
        errors[elevation] = np.linalg.norm(fit.coefficients(elevation) - direct) / np.linalg.norm(direct)
    print("twilight fit errors:", {k: round(float(v), 4) for k, v in errors.items()},
          f"twilight hold-out {fit.twilight_error:.3f}")
    assert errors[-1.0] < 0.03 and errors[-4.0] < 0.06 and errors[-8.0] < 0.3
    back = skylight.SkyFit.from_dict(fit.to_dict())
    np.testing.assert_allclose(back.coefficients(-5.0, 40.0), fit.coefficients(-5.0, 40.0), rtol=1e-12)


def test_sky_spec_round_trips_and_takes_the_sun_from_place_and_time():
    spec = skylight.SkySpec.from_time(48.85, 2.35, "2024-06-21 16:00", 2.0, kind="cie", cie_type=13, bands=4)
    elevation, azimuth = skylight.solar_position(48.85, 2.35, 2024, 6, 21, 16, 0, 0, 2.0)
    assert spec.sun_elevation_deg == pytest.approx(float(elevation)) and spec.sun_azimuth_deg == pytest.approx(
        float(azimuth))
    assert 50 < spec.sun_elevation_deg < 60 and 225 < spec.sun_azimuth_deg < 250  # afternoon, south-west
    assert skylight.SkySpec.from_json(spec.to_json()) == spec
    later = spec.at_time(19.5)
    assert later.time_hours == 19.5 and later.sun_elevation_deg < spec.sun_elevation_deg
    assert later.fit_key() == spec.fit_key()  # a new time never needs a new fit
    # The Hann window scales band l by (1 + cos(pi l / L)) / 2 on every path (fit or direct).
    plain = skylight.SkySpec(kind="cie", sun_elevation_deg=30.0, **DRAFT)
    windowed = skylight.SkySpec(kind="cie", sun_elevation_deg=30.0, window="hann", **DRAFT)
    scale = sh.window_weights(3, "hann")[sh.band_of_each_coefficient(3)][:, None]
    np.testing.assert_allclose(skylight.sky_sh(windowed), skylight.sky_sh(plain) * scale, rtol=1e-12)
    np.testing.assert_allclose(skylight.project_sky_sh(windowed), skylight.project_sky_sh(plain) * scale, rtol=1e-12)
    for bad, message in ((dict(kind="hdri"), "unknown sky"), (dict(cie_type=16), "1..15"),
                         (dict(atmosphere="venus"), "unknown atmosphere"), (dict(bands=0), "bands"),
                         (dict(sun_elevation_deg=95.0), "outside -90..90")):
        with pytest.raises(BakeError, match=message):
            skylight.SkySpec(**bad)
    with pytest.raises(BakeError, match="YYYY-MM-DD HH:MM"):
        skylight.SkySpec.from_time(48.0, 2.0, "tomorrow")


# ---------------------------------------------------------------------------------------------
# Blender: the scene, Cycles, the node group


def mesh_triangles(ob, uv_name):
    """World corners (T, 3, 3), corner UVs (T, 3, 2) of an object's loop triangles."""
    mesh = ob.data
    mesh.calc_loop_triangles()
    loops = np.empty(len(mesh.loop_triangles) * 3, np.int32)
    mesh.loop_triangles.foreach_get("loops", loops)
    verts = np.empty(len(mesh.loop_triangles) * 3, np.int32)
    mesh.loop_triangles.foreach_get("vertices", verts)
    local = np.empty(len(mesh.vertices) * 3, np.float64)
    mesh.vertices.foreach_get("co", local)
    m = np.array(ob.matrix_world)
    world = local.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    uv = np.empty(len(mesh.loops) * 2, np.float32)
    mesh.uv_layers[uv_name].uv.foreach_get("vector", uv)
    return world[verts].reshape(-1, 3, 3), uv.reshape(-1, 2)[loops].reshape(-1, 3, 2)


def texel_points(ob, uv_name, width, height):
    """Texel centres inside the object's UV triangles: flat texel index (N,), world points,
    normals (flat faces: shading = geometric) (N, 3)."""
    corners, uv = mesh_triangles(ob, uv_name)
    cover = rasterize(uv * np.array([width, height], np.float32), width, height)
    keep = cover.inside
    tri = cover.triangle[keep]
    b = cover.bary[keep].astype(np.float64)
    points = np.einsum("nk,nkc->nc", b, corners[tri])
    face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    face /= np.linalg.norm(face, axis=1, keepdims=True)
    return cover.texel[keep], points, face[tri]


def parity_scene():
    """A 6 x 4 m floor, a wall along its north edge facing south, a 1 m box."""
    from scenes import box, diffuse_material, plane

    mat = diffuse_material("Room")
    floor = plane("Floor", (6, 4), (0, 0, 0), material=mat)
    wall = plane("Wall", (6, 3), (0, 2, 1.5), rotation=(math.pi / 2, 0, 0), material=mat)
    cube = box("Box", (1, 1, 1), (-1.0, 0.4, 0.5), material=mat)
    return [(floor, 48, 32), (wall, 48, 24), (cube, 64, 64)]


# Measured (bpy 5.0.1, Cycles CPU 128 samples, 2 cores; CIE 12 at Paris 2024-06-21 16:00 CEST,
# sun elevation 54.3, azimuth 236.1; all 4,224 texels whose centres lie inside a triangle, chart
# borders included; PRT 256 rays): relative RMSE against Cycles per SH bands L (mean ratio
# Zenith / Cycles)
#   1: 0.687 (0.577)   2: 0.118 (0.960)   3: 0.0648 (0.994)   4: 0.0402 (0.998)
#   5: 0.0390 (0.999)  6: 0.0352 (0.999)  8: 0.0333 (1.000)
# and the sky traced without SH (the infinite-band limit) 0.0320 (1.000): that floor is the Monte
# Carlo noise of both bakes, so 3 bands add ~5.6% of their own (sqrt(e^2 - floor^2)), 5 bands ~2%.
# Bounds are ~1.35x the measurement.
BANDS_REPORTED = (1, 2, 3, 4, 5, 6, 8)
PARITY_BOUNDS = {3: 0.088, 4: 0.055, 5: 0.053, 8: 0.045}


@pytest.mark.cycles
def test_static_sky_light_matches_cycles_diffuse_bake_under_the_same_world_sky(zenith, empty_scene, tmp_path):
    import bpy

    from scenes import cycles_diffuse_bake

    spec = skylight.SkySpec.from_time(48.85, 2.35, "2024-06-21 16:00", 2.0, kind="cie", cie_type=12, **DRAFT)
    objects = parity_scene()
    bpy.context.view_layer.update()
    # The World: addon/sky_world.py's CIE image (L / Lz) times Lz, in sky_sh's radiance units.
    from bl_ext.user_default.zenith.addon import sky_world
    from bl_ext.user_default.zenith.kernels import skylight as installed

    world = sky_world.set_sky_world(empty_scene, installed.SkySpec.from_json(spec.to_json()),
                                    str(tmp_path / "sky.exr"), resolution=1024)
    image = world.node_tree.nodes["Zenith Sky"].image
    pixels = np.empty(image.size[0] * image.size[1] * 4, np.float32)
    image.pixels.foreach_get(pixels)
    pixels = pixels.reshape(image.size[1], image.size[0], 4)[..., :3]
    lz = skylight.zenith_radiance(spec)
    np.testing.assert_allclose(pixels[-1].mean(axis=0), lz, rtol=0.01)  # the row next to the zenith
    np.testing.assert_allclose(pixels[..., 0] * lz[2], pixels[..., 2] * lz[0], rtol=1e-5, atol=1e-9)  # one colour

    blocks = [mesh_triangles(ob, "UVMap")[0] for ob, _, _ in objects]
    corners = np.concatenate(blocks)
    tracer = Tracer(corners.reshape(-1, 3), np.arange(len(corners) * 3).reshape(-1, 3))

    theirs, points, normals = [], [], []
    t = time.perf_counter()
    for ob, width, height in objects:
        texel, p, n = texel_points(ob, "UVMap", width, height)
        baked = cycles_diffuse_bake([ob], "UVMap", width, height, samples=128, direct_only=True)[..., :3]
        theirs.append(baked.reshape(-1, 3)[texel])  # every texel whose centre is inside a triangle
        points.append(p)
        normals.append(n)
    cycles_seconds = time.perf_counter() - t
    theirs, points, normals = np.concatenate(theirs), np.concatenate(points), np.concatenate(normals)
    assert len(points) > 4000

    top = max(BANDS_REPORTED)
    t = time.perf_counter()
    light, transfer = skylight.static_sky_light(tracer, points, normals, normals, spec, bands=top, rays=256,
                                                rng=np.random.default_rng(1))
    prt_seconds = time.perf_counter() - t
    traced = skylight.traced_sky_light(tracer, points, normals, normals, spec, 256, np.random.default_rng(2))

    def rel_rmse(a):
        return float(np.sqrt(np.mean((a - theirs) ** 2)) / np.mean(theirs))

    sky = skylight.sky_sh(spec, top)
    errors = {b: rel_rmse(prt.sky_irradiance(transfer, sky[:b * b])) for b in BANDS_REPORTED}
    means = {b: float(prt.sky_irradiance(transfer, sky[:b * b]).mean() / theirs.mean()) for b in BANDS_REPORTED}
    floor = rel_rmse(traced)
    print(f"\nsun {spec.sun_elevation_deg:.1f}/{spec.sun_azimuth_deg:.1f}, {len(points)} texels; Cycles "
          f"{cycles_seconds:.1f} s, PRT {top} bands x 256 rays {prt_seconds:.1f} s")
    print(f"traced sky (no SH) vs Cycles: relative RMSE {floor:.4f}, mean ratio {traced.mean() / theirs.mean():.4f}")
    for b in BANDS_REPORTED:
        own = math.sqrt(max(errors[b] ** 2 - floor ** 2, 0.0))
        print(f"  {b} bands: relative RMSE {errors[b]:.4f} (beyond the noise floor {own:.4f}), "
              f"mean ratio {means[b]:.4f}")
    assert floor < 0.043 and abs(traced.mean() / theirs.mean() - 1) < 0.01
    for b, bound in PARITY_BOUNDS.items():
        assert errors[b] < bound, (b, errors[b])
        assert abs(means[b] - 1) < 0.01, (b, means[b])
    assert errors[3] > errors[5] > errors[8] > floor  # more bands, closer to the sky itself


def test_transfer_pages_are_float_udim_tiles_of_three_coefficients(zenith, tmp_path):
    from bl_ext.user_default.zenith.addon import sky_prt
    from bl_ext.user_default.zenith.addon import exr

    rng = np.random.default_rng(0)
    pages = [rng.normal(size=(8, 16, 9)).astype(np.float32), rng.normal(size=(4, 4, 9)).astype(np.float32)]
    files = sky_prt.write_transfer_pages(str(tmp_path), "Scene_lightmap", pages)
    assert [[os.path.basename(f) for f in group] for group in files] == [
        [f"Scene_lightmap_prt{g}.{tile}.exr" for tile in (1001, 1002)] for g in range(3)]
    for g in range(3):
        for p, page in enumerate(pages):
            np.testing.assert_array_equal(exr.read_exr(files[g][p]), page[..., 3 * g:3 * g + 3])  # float32
    # Four coefficients (2 bands) on one page: two files, the second zero-padded; the earlier
    # bake's second page and third group are gone, and no temporary file is left.
    small = [rng.normal(size=(4, 8, 4)).astype(np.float32)]
    files = sky_prt.write_transfer_pages(str(tmp_path), "Scene_lightmap", small)
    assert len(files) == 2 and all(len(group) == 1 for group in files)
    np.testing.assert_array_equal(exr.read_exr(files[1][0])[..., 0], small[0][..., 3])
    np.testing.assert_array_equal(exr.read_exr(files[1][0])[..., 1:], 0.0)
    assert sorted(os.listdir(tmp_path)) == ["Scene_lightmap_prt0.1001.exr", "Scene_lightmap_prt1.1001.exr"]
    # Interreflected transfer (H, W, K, 3): file g holds coefficient g's R, G, B.
    coloured = rng.normal(size=(4, 4, 4, 3)).astype(np.float32)
    files = sky_prt.write_transfer_pages(str(tmp_path), "Coloured", [coloured])
    assert len(files) == 4
    np.testing.assert_array_equal(exr.read_exr(files[2][0]), coloured[:, :, 2])


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise BakeError(message)


def test_bake_sky_options_give_the_sky_and_reject_bad_values_in_one_line(zenith):
    from bl_ext.user_default.zenith.addon import sky_options
    from bl_ext.user_default.zenith.kernels.scene import BakeError as InstalledBakeError

    parser = _Parser(prog="zenith")
    bake = parser.add_subparsers(dest="command").add_parser("bake")
    sky_options.add_bake_sky_options(bake)

    def spec(*argv, default=None):
        return sky_options.spec_from_args(parser.parse_args(["bake", *argv]), default)

    assert spec() is None and spec("--sky", "none") is None
    s = spec("--sky", "cie", "--cie-type", "13", "--sun", "30,200", "--prt")
    assert (s.kind, s.cie_type, s.sun_elevation_deg, s.sun_azimuth_deg, s.prt) == ("cie", 13, 30.0, 200.0, True)
    s = spec("--time", "2024-06-21 16:00", "--location", "48.85,2.35,2", "--atmosphere", "mars", "--sky-bands", "5")
    assert (s.kind, s.atmosphere, s.bands, s.date, s.time_hours) == ("atmosphere", "mars", 5, "2024-06-21", 16.0)
    assert s.sun_elevation_deg == pytest.approx(54.33, abs=0.01)
    assert spec("--cie-type", "5").kind == "cie"
    scene_sky = s
    kept = spec("--sun", "10,90", default=scene_sky)  # the scene's sky with a new sun
    assert (kept.atmosphere, kept.bands, kept.sun_elevation_deg, kept.latitude) == ("mars", 5, 10.0, None)
    assert spec(default=scene_sky) == scene_sky and spec("--sky", "none", default=scene_sky) is None
    for bad, message in ((["--sky", "hdri"], "choose from none, atmosphere, cie"),
                         (["--sky", "cie", "--cie-type", "16"], "1..15"),
                         (["--sky", "atmosphere", "--cie-type", "3"], "needs --sky cie"),
                         (["--sun", "40"], "ELEVATION,AZIMUTH"), (["--sun", "95,0"], "outside -90..90"),
                         (["--sun", "10,0", "--time", "2024-01-01 10:00", "--location", "0,0"], "exclude"),
                         (["--time", "2024-01-01 10:00"], "needs --location"),
                         (["--location", "10,10"], "needs --time"),
                         (["--time", "noon", "--location", "0,0"], "YYYY-MM-DD HH:MM"),
                         (["--time", "2024-01-01 10:00", "--location", "91,0"], "latitude 91"),
                         (["--time", "2024-01-01 10:00", "--location", "0,0,20"], "time zone 20"),
                         (["--atmosphere", "venus"], "choose from earth"), (["--sky-bands", "0"], "1..16"),
                         (["--sky", "none", "--prt"], "no other sky options")):
        with pytest.raises((BakeError, InstalledBakeError), match=message) as error:
            spec(*bad)
        assert "\n" not in str(error.value)


def floor_with_box(albedo):
    from scenes import box, diffuse_material, plane

    floor = plane("Floor", (4, 4), (0, 0, 0), material=diffuse_material("Floor", albedo))
    box("Box", (1, 1, 1.5), (0.3, 0.6, 0.75), material=diffuse_material("Box"))
    return floor


@pytest.mark.cycles
@pytest.mark.parametrize("coloured", [False, True], ids=["shadowed", "interreflected"])
def test_prt_node_group_relights_the_material_when_the_time_of_day_changes(zenith, empty_scene, tmp_path, coloured):
    import bpy

    from bl_ext.user_default.zenith.addon import sky_prt, sky_relight
    from bl_ext.user_default.zenith.addon import exr, writeback
    from bl_ext.user_default.zenith.kernels import skylight as installed
    from scenes import cycles_diffuse_bake

    scene = empty_scene
    albedo = np.array([0.8, 0.5, 0.3])
    floor = floor_with_box(tuple(albedo))
    bpy.context.view_layer.update()
    size = 32
    objects = [ob for ob in scene.objects if ob.type == "MESH"]
    corners = np.concatenate([mesh_triangles(ob, "UVMap")[0] for ob in objects])
    tracer = Tracer(corners.reshape(-1, 3), np.arange(len(corners) * 3).reshape(-1, 3))
    texel, points, normals = texel_points(floor, "UVMap", size, size)
    assert len(texel) == size * size  # the plane's UVs fill the page
    interreflection = None
    if coloured:
        interreflection = {"albedo_per_triangle": np.full((len(corners), 3), [0.2, 0.6, 0.9])}
    transfer = prt.transfer_vectors(tracer, points, normals, normals, 3, 128, np.random.default_rng(4),
                                    interreflection)
    page = np.zeros((size * size,) + transfer.shape[1:], np.float32)
    page[texel] = transfer
    folder = str(tmp_path)
    images = sky_prt.load_transfer_images(
        sky_prt.write_transfer_pages(folder, "Scene_lightmap", [page.reshape((size, size) + transfer.shape[1:])]))
    # A black lightmap under the sky light, written as float: Cycles reads a half-float EXR's
    # zeros as 2^-15 (measured), which would add 3e-5 to every texel here.
    first_tile = writeback.tile_path(folder, "Scene_lightmap", 0)
    exr.write_exr(first_tile, np.zeros((size, size, 3), np.float32), half=False)
    lightmap = writeback.load_lightmap_image(first_tile)
    material = floor.material_slots[0].material
    writeback.wire_material(material, lightmap, "UVMap", show_baked=True)
    floor[writeback.LIGHTMAPPED_KEY] = 1.0  # as a bake marks the objects it gave a lightmap
    sky_prt.wire_prt(material, images, "UVMap", bands=3, coloured=coloured)
    sky_prt.wire_prt(material, images, "UVMap", bands=3, coloured=coloured)  # idempotent
    assert sum(n.bl_idname == "ShaderNodeGroup" for n in material.node_tree.nodes) == 1

    spec = installed.SkySpec.from_time(48.85, 2.35, "2024-06-21 10:00", 2.0, kind="cie", cie_type=12,
                                       table_sizes="draft", prt=True)
    sky_relight.store_spec(scene, spec)
    # The animatable Time of Day property of the Zenith panel.
    scene.zenith.time_of_day = 10.0
    scene.keyframe_insert("zenith.time_of_day", frame=1)
    scene.zenith.time_of_day = 21.0
    scene.keyframe_insert("zenith.time_of_day", frame=21)
    sky_relight.register_time_handler()
    try:
        results = []
        for frame, hours in ((1, 10.0), (21, 21.0)):
            scene.frame_set(frame)  # the handler moves the sun and writes the group's SH
            assert scene.zenith.time_of_day == pytest.approx(hours)
            expected_spec = spec.at_time(hours)
            coefficients = installed.sky_fit_table(expected_spec).for_spec(expected_spec)
            np.testing.assert_allclose(sky_prt.group_coefficients(), coefficients, rtol=1e-6, atol=1e-9)
            ours = albedo * np.maximum(prt.sky_irradiance(page.reshape(-1, *transfer.shape[1:]), coefficients), 0)
            baked = cycles_diffuse_bake([floor], "UVMap", size, size, samples=1, bake_type="EMIT")[..., :3]
            results.append((baked.reshape(-1, 3), ours))
        t = time.perf_counter()
        for k in range(20):
            scene.zenith.time_of_day = 8.0 + 0.5 * k  # its update relights the group
        per_frame_ms = (time.perf_counter() - t) / 20 * 1e3
    finally:
        sky_relight.unregister_time_handler()
    for baked, ours in results:  # every texel of the page
        rel = np.sqrt(np.mean((baked - ours) ** 2)) / ours.mean()
        print(f"{'interreflected' if coloured else 'shadowed'}: node group vs numpy relative RMSE {rel:.2e}, "
              f"relight {per_frame_ms:.2f} ms per time change")
        assert rel < 1e-3  # measured 2.5e-4 to 3e-4: Cycles' jitter inside texels at the box's shadow edge
    (morning, _), (evening, _) = results
    assert abs(evening.mean() / morning.mean() - 1) > 0.3  # the time of day relit the floor
    assert not any(f.__name__ == "_on_frame_change" for f in bpy.app.handlers.frame_change_post)
    nodes = material.node_tree.nodes
    sky_prt.unwire_prt(material)  # a static re-bake: the lightmap alone feeds the emission again
    assert sky_prt.GROUP_NODE not in nodes and sky_prt.ADD_NODE not in nodes
    assert nodes["Zenith Emission"].inputs["Color"].links[0].from_node == nodes["Zenith Albedo x Light"]
    writeback.unwire_material(material)
    assert not any(n.name.startswith("Zenith ") for n in nodes)
    sky_relight.clear_sky(scene)
    assert bpy.data.node_groups.get(sky_prt.GROUP_NAME) is None and sky_relight.SKY_KEY not in scene


@pytest.mark.parametrize("kind", ["uniform", "cie"])
def test_sky_photons_carry_the_skys_irradiance_through_any_plane_in_the_scene(kind):
    """Photons of the sky cross the plane z = c of the scene's box with a flux per area equal to
    the sky's irradiance on it: pi L for a uniform sky, from above and from below; the CIE sky's
    horizontal irradiance (the atmosphere's ground irradiance) from above."""
    from kernels import skylight as sky_model

    spec = sky_model.SkySpec(kind=kind, strength=2.0, sun_elevation_deg=35.0, table_sizes="draft", cie_type=12)
    source = sky_model.SkyPhotonSource(spec, resolution=48)
    bounds = (np.array([-3.0, -1.0, -2.0]), np.array([5.0, 1.0, 2.0]))
    rng = np.random.default_rng(3)
    n = 800_000
    o, d, f = source.sample_photons(n, rng, bounds)
    np.testing.assert_allclose(f.sum(axis=0), source.photon_flux(bounds), rtol=1e-9)  # power is exact
    plane_z, half = 0.5, 2.0  # a 4 m square inside the scene's bounding sphere (radius 4.6 m)
    t = (plane_z - o[:, 2]) / d[:, 2]
    x, y = o[:, 0] + t * d[:, 0] - 1.0, o[:, 1] + t * d[:, 1]
    inside = (np.abs(x) < half) & (np.abs(y) < half) & (t > 0)
    area = (2 * half) ** 2
    down = (f[inside & (d[:, 2] < 0)].sum(axis=0)) / area
    up = (f[inside & (d[:, 2] > 0)].sum(axis=0)) / area
    if kind == "uniform":
        np.testing.assert_allclose(down, np.pi * 2.0, rtol=0.02)
        np.testing.assert_allclose(up, np.pi * 2.0, rtol=0.02)
    else:
        expected = sky_model.horizontal_irradiance(spec, 35.0)[0] * 2.0
        np.testing.assert_allclose(down, expected, rtol=0.03)
        assert up.max() == 0.0  # the CIE sky is black below the horizon
