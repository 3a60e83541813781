"""The sky image in Blender (addon/sky_world.py): its mapping, its EXR, the World that shows it, and
Cycles' Diffuse bake under it against Zenith's PRT sky light."""

import argparse
import math

import bpy
import numpy as np
import pytest

from scenes import cycles_diffuse_bake, diffuse_material, plane


def blender_uv(d):
    """Cycles' direction_to_equirectangular (kernel/camera/projection.h), written out:
    u = (atan2(y, x) - pi) / (-2 pi), v = (acos(z) - pi) / (-pi)."""
    u = (np.arctan2(d[..., 1], d[..., 0]) - np.pi) / (-2 * np.pi)
    v = (np.arccos(np.clip(d[..., 2], -1, 1)) - np.pi) / (-np.pi)
    return np.mod(u, 1.0), v


def sun(elevation, azimuth):
    e, a = math.radians(elevation), math.radians(azimuth)
    return np.array([math.cos(e) * math.sin(a), math.cos(e) * math.cos(a), math.sin(e)])  # +X east, +Y north


def test_pixel_directions_invert_blenders_equirectangular_mapping(zenith):
    from bl_ext.user_default.zenith.addon import sky_world

    width, height = 64, 32
    d = sky_world.equirect_directions(width, height)
    u, v = blender_uv(d)
    np.testing.assert_allclose(u, ((np.arange(width) + 0.5) / width)[None].repeat(height, 0), atol=1e-12)
    np.testing.assert_allclose(v, ((np.arange(height) + 0.5) / height)[:, None].repeat(width, 1), atol=1e-12)
    assert sky_world.equirect_solid_angles(width, height).sum() * width == pytest.approx(4 * np.pi, rel=1e-12)
    # North (+Y) a quarter of the way across, east (+X) in the middle, south at three quarters.
    for azimuth, expected_u in ((0.0, 0.25), (90.0, 0.5), (180.0, 0.75)):
        assert sky_world.equirect_uv(sun(0.0, azimuth))[0] == pytest.approx(expected_u)


def test_sky_exr_round_trips_at_float_precision(zenith, tmp_path):
    from bl_ext.user_default.zenith.addon import exr, sky_world

    model = sky_world.SkyModel("atmosphere", table_sizes="draft", cache_dir=str(tmp_path / "cache"))
    pixels = sky_world.sky_image(model, 64, 20.0, 135.0)
    assert pixels.shape == (32, 64, 3) and pixels.dtype == np.float32
    assert np.isfinite(pixels).all() and pixels.min() >= 0 and pixels.max() > 0
    path = sky_world.write_sky_exr(str(tmp_path / "out" / "sky.exr"), pixels)
    np.testing.assert_array_equal(exr.read_exr(path), pixels)  # float, not half: bit exact
    oiio = exr._oiio()
    image = oiio.ImageInput.open(path)
    assert str(image.spec().format) == "float"
    image.close()


def test_uniform_cie_sky_is_one_above_the_horizon_and_zero_below(zenith):
    from bl_ext.user_default.zenith.addon import sky_world

    pixels = sky_world.sky_image(sky_world.SkyModel("cie", cie_type=5), 128, 40.0, 200.0)
    np.testing.assert_array_equal(pixels[32:], 1.0)  # rows from the bottom: the top half is the sky
    np.testing.assert_array_equal(pixels[:32], 0.0)


def test_clear_sky_is_brightest_at_the_sun_where_blender_maps_it(zenith):
    from bl_ext.user_default.zenith.addon import sky_world

    width, height = 512, 256
    elevation, azimuth = 30.0, 120.0  # east-south-east
    pixels = sky_world.sky_image(sky_world.SkyModel("cie", cie_type=12), width, elevation, azimuth)[..., 0]
    row, col = np.unravel_index(np.argmax(pixels), pixels.shape)
    u, v = blender_uv(sun(elevation, azimuth))
    assert abs(col - (u * width - 0.5)) <= 2 and abs(row - (v * height - 0.5)) <= 2
    # Compass azimuth grows to the right: u = 0.25 + 120 / 360.
    assert u == pytest.approx(0.25 + azimuth / 360.0)


def test_world_setup_is_idempotent_and_shows_the_image(zenith, empty_scene, tmp_path):
    from bl_ext.user_default.zenith.addon import sky_world

    pixels = sky_world.sky_image(sky_world.SkyModel("cie", cie_type=5), 32, 40.0, 0.0)
    path = sky_world.write_sky_exr(str(tmp_path / "sky.exr"), pixels)
    world = sky_world.set_world_background(empty_scene, path, strength=2.0)
    state = (len(bpy.data.worlds), len(bpy.data.images), len(world.node_tree.nodes), len(world.node_tree.links))
    again = sky_world.set_world_background(empty_scene, path, strength=3.0)
    assert again == world and empty_scene.world == world and world.name == "Zenith Sky"
    assert (len(bpy.data.worlds), len(bpy.data.images), len(world.node_tree.nodes),
            len(world.node_tree.links)) == state
    texture = [n for n in world.node_tree.nodes if n.label == "Zenith Sky"]
    assert len(texture) == 1 and texture[0].image.filepath == path
    assert texture[0].projection == "EQUIRECTANGULAR"
    assert texture[0].outputs["Color"].links[0].to_node.inputs["Strength"].default_value == 3.0


def plane_facing(normal_rotation):
    ob = plane("Sky Plane", (2, 2), (0, 0, 0), rotation=normal_rotation, material=diffuse_material("White"))
    bpy.context.view_layer.update()
    return ob


def world_triangles(ob):
    mesh = ob.data
    mesh.calc_loop_triangles()
    corners = np.empty(len(mesh.loop_triangles) * 3, np.int32)
    mesh.loop_triangles.foreach_get("vertices", corners)
    local = np.empty(len(mesh.vertices) * 3, np.float64)
    mesh.vertices.foreach_get("co", local)
    m = np.array(ob.matrix_world)
    return local.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3], corners.reshape(-1, 3)


@pytest.mark.cycles
def test_cycles_reads_the_sky_image_the_way_zenith_writes_it(zenith, empty_scene, tmp_path):
    from bl_ext.user_default.zenith.addon import sky_world

    # Radiance 1 on the x > 0 half of the sphere plus 2 on the y > 0 half: a plane facing a
    # half-space h gets E / pi = (value inside h) + (half of the other term), distinct per side.
    d = sky_world.equirect_directions(256, 128)
    radiance = (d[..., 0] > 0) + 2.0 * (d[..., 1] > 0)
    sky_world.set_world_background(empty_scene, sky_world.write_sky_exr(str(tmp_path / "halves.exr"),
                                                            np.repeat(radiance[..., None], 3, 2)))
    ob = plane_facing((0, 0, 0))
    for rotation, expected in (((0, math.pi / 2, 0), 2.0), ((0, -math.pi / 2, 0), 1.0),
                               ((-math.pi / 2, 0, 0), 2.5), ((math.pi / 2, 0, 0), 0.5)):
        ob.rotation_euler = rotation  # +X (east), -X, +Y (north), -Y
        bpy.context.view_layer.update()
        value = cycles_diffuse_bake([ob], "UVMap", 8, 8, samples=32)[..., :3].mean()
        assert value == pytest.approx(expected, abs=0.02), rotation  # measured within 0.005


# (CIE type, tilt deg, E / pi expected, tolerance). Uniform sky, 1 above the horizon: E / pi =
# (1 + cos tilt) / 2, exact with 3 SH bands facing up. Clear sky, sun (35, 120), plane tilted 60 deg
# towards azimuth 210: the pixel quadrature of the image gives 1.4868; measured Cycles 1.4831
# (128 samples, texel std 0.019), PRT 3 bands 1.4880, 5 bands 1.4868.
PARITY = [(5, 0.0, 1.0, 0.01), (5, 60.0, 0.75, 0.01), (12, 60.0, 1.4868, 0.015)]


@pytest.mark.cycles
@pytest.mark.parametrize("cie_type, tilt, expected, tolerance", PARITY)
def test_world_sky_diffuse_bake_matches_prt_sky_light(zenith, empty_scene, tmp_path, cie_type, tilt, expected,
                                                      tolerance):
    from bl_ext.user_default.zenith.addon import sky_world
    from bl_ext.user_default.zenith.kernels import prt
    from bl_ext.user_default.zenith.kernels.raytrace import Tracer

    pixels = sky_world.sky_image(sky_world.SkyModel("cie", cie_type=cie_type), 512, 35.0, 120.0)
    sky_world.set_world_background(empty_scene, sky_world.write_sky_exr(str(tmp_path / "sky.exr"), pixels))
    ob = plane_facing((math.radians(tilt), 0, math.radians(-30)))
    # The world is light Cycles' bake counts as Direct; a lone plane has no Indirect.
    theirs = cycles_diffuse_bake([ob], "UVMap", 8, 8, samples=128, direct_only=True)[..., :3]
    assert theirs.std() < 0.03 * expected
    vertices, triangles = world_triangles(ob)  # the helper applies the rotation to the mesh
    a, b, c = vertices[triangles[0]]
    normal = np.cross(b - a, c - a) / np.linalg.norm(np.cross(b - a, c - a))
    assert normal[2] == pytest.approx(math.cos(math.radians(tilt)))
    points = vertices.mean(axis=0) + (np.random.default_rng(0).random((16, 1)) - 0.5) * (vertices[0] - vertices[2])
    normals = np.tile(normal, (16, 1))
    transfer = prt.transfer_vectors(Tracer(vertices, triangles), points, normals, normals, bands=3, rays=1024)
    ours = prt.sky_irradiance(transfer, sky_world.project_sky_image(pixels, 3))
    print(f"CIE {cie_type} tilt {tilt:g}: Cycles {theirs.mean():.4f}, PRT (3 bands) {ours.mean():.4f}, "
          f"expected {expected}")
    assert theirs.mean() == pytest.approx(expected, abs=tolerance * expected)
    assert ours.mean() == pytest.approx(expected, abs=tolerance * expected)
    assert ours.mean() == pytest.approx(theirs.mean(), abs=tolerance * expected)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        from bl_ext.user_default.zenith.kernels.scene import BakeError

        raise BakeError(message)


def sky_command(argv):
    from bl_ext.user_default.zenith.addon import sky_options

    parser = _Parser(prog="zenith")
    sky_options.add_sky_parser(parser.add_subparsers(dest="command", required=True))
    return sky_options.run_sky(parser.parse_args(["sky"] + argv))


def test_sky_command_writes_the_exr_and_rejects_bad_values_in_one_line(zenith, tmp_path):
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.kernels.scene import BakeError

    out = tmp_path / "uniform.exr"
    assert sky_command(["--out", str(out), "--resolution", "64", "--cie-type", "5", "--sun", "40,90"]) == 0
    pixels = exr.read_exr(str(out))
    assert pixels.shape == (32, 64, 3)
    np.testing.assert_array_equal(pixels[16:], 1.0)
    out = tmp_path / "mars.exr"
    assert sky_command(["--out", str(out), "--resolution", "16", "--sky", "atmosphere", "--atmosphere", "mars",
                        "--altitude", "2000", "--sun", "10,270", "--tables", "draft",
                        "--cache-dir", str(tmp_path / "cache")]) == 0
    assert np.isfinite(exr.read_exr(str(out))).all()
    for bad, message in ((["--sun", "40"], "ELEVATION,AZIMUTH"), (["--sun", "95,0"], "outside -90..90"),
                         (["--cie-type", "16"], "1..15"), (["--resolution", "abc"], "not a number"),
                         (["--resolution", "63"], "even"), (["--atmosphere", "venus"], "unknown atmosphere"),
                         (["--sky", "cie", "--altitude", "10"], "apply to --sky atmosphere"),
                         (["--sky", "hdri"], "choose from"), (["--cie-type", "5", "--sun=-5,0"], "above the horizon")):
        with pytest.raises(BakeError, match=message) as error:
            sky_command(["--out", str(tmp_path / "bad.exr"), "--resolution", "16"] + bad
                        if "--resolution" not in bad else ["--out", str(tmp_path / "bad.exr")] + bad)
        assert "\n" not in str(error.value)
    assert not (tmp_path / "bad.exr").exists()
