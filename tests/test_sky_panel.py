"""The Sky panel's settings, the sun light the atmosphere drives, sky light in the bounce, and
no sky pages for what the sky cannot reach."""

import dataclasses
import math

import bpy
import numpy as np
import pytest

from scenes import box, diffuse_material, plane
from test_workflow import run_cli


def test_the_panel_exposes_every_atmosphere_parameter_and_presets_load_exactly(zenith, empty_scene):
    from bl_ext.user_default.zenith.addon import properties, sky_settings
    from bl_ext.user_default.zenith.kernels import atmosphere, skylight as sky_model

    exposed = {field for _, field, _ in properties.ATMOSPHERE_PROPERTIES} | {"mu_s_min"}  # twilight_limit
    assert exposed == set(sky_model.ATMOSPHERE_FIELDS)
    sky = empty_scene.zenith.sky
    sky.mode = "ATMOSPHERE"
    for name, params in atmosphere.PRESETS.items():
        sky.atmosphere = name  # loads the preset into the fields
        spec = sky_settings.spec_from_scene(empty_scene)
        assert spec.atmosphere == name and spec.atmosphere_overrides == ()  # float32 fields read back as the preset
        assert spec.atmosphere_parameters() == params
    sky.atmosphere = "mars"
    sky.mie_g = 0.5
    sky.rayleigh_scattering = (1.0, 2.0, 3.0)  # per megametre
    params = sky_settings.spec_from_scene(empty_scene).atmosphere_parameters()
    assert params.mie_g == pytest.approx(0.5) and params.bottom_radius == atmosphere.PRESETS["mars"].bottom_radius
    np.testing.assert_allclose(params.rayleigh_scattering, (1e-6, 2e-6, 3e-6), rtol=1e-6)
    sky.top_radius = sky.bottom_radius - 1.0
    with pytest.raises(Exception, match="top_radius"):
        sky_settings.spec_from_scene(empty_scene)


def test_a_spec_round_trips_through_the_panel(zenith, empty_scene):
    from bl_ext.user_default.zenith.addon import sky_settings
    from bl_ext.user_default.zenith.kernels import skylight as sky_model

    placed = sky_model.SkySpec.from_time(-33.9, 18.4, "2024-12-21 17:30", 2.0, kind="cie", cie_type=7, bands=4,
                                         table_sizes="draft", prt=True, interreflection=True, strength=2.5,
                                         atmosphere="hazy", atmosphere_overrides={"ground_albedo": (0.3, 0.2, 0.1)})
    by_angles = sky_model.SkySpec(kind="atmosphere", sun_elevation_deg=-4.0, sun_azimuth_deg=271.0, altitude=120.0,
                                  window="hann", sun_light=True, degree=9, atmosphere="alien")
    for spec in (placed, by_angles):
        sky_settings.spec_to_scene(empty_scene, spec)
        if spec.time_hours is not None:
            empty_scene.zenith.time_of_day = spec.time_hours
        back = sky_settings.spec_from_scene(empty_scene)
        for f in dataclasses.fields(spec):
            a, b = getattr(spec, f.name), getattr(back, f.name)
            if f.name == "atmosphere_overrides":
                assert dict(a).keys() == dict(b).keys()
                for key in dict(a):
                    np.testing.assert_allclose(dict(a)[key], dict(b)[key], rtol=1e-6)
            elif isinstance(a, float):
                assert b == pytest.approx(a, abs=1e-4), f.name
            else:
                assert a == b, f.name
    sky_settings.spec_to_scene(empty_scene, None)
    assert sky_settings.spec_from_scene(empty_scene) is None


def _open_floor(size=4.0, albedo=0.8):
    return plane("Floor", (size, size), (0, 0, 0), material=diffuse_material("Floor", (albedo,) * 3))


def test_the_atmosphere_drives_the_sun_light_and_the_bake_sees_it(zenith, empty_scene, tmp_path):
    """An open floor under the atmosphere with the sun driven: the sun light points at the sun,
    its strength x colour is F T (the atmosphere's transmittance), and the texel holds
    (E_sun sin(elevation) + E_sky) / pi with E_sky the cosine lobe against the sky's SH."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import atmosphere, sh, skylight as sky_model

    _open_floor()
    sky = empty_scene.zenith.sky
    sky.mode, sky.sun_from, sky.table_sizes, sky.sun_light = "ATMOSPHERE", "ANGLES", "draft", True
    sky.sun_elevation, sky.sun_azimuth = math.radians(30.0), math.radians(135.0)
    job = BakeJob(bpy.context, "preview", str(tmp_path))
    job.run_blocking()
    spec = job.sky
    sun = bpy.data.objects["Zenith Sun"]
    assert sky.sun_object == sun
    shines = -np.array(sun.matrix_world.to_3x3().col[2])
    np.testing.assert_allclose(shines, -spec.sun_direction, atol=1e-6)
    tables = sky_model.atmosphere_tables(spec, job.cache_dir)
    vertical = atmosphere.sun_irradiance(tables, 0.0, spec.sun_direction)[0]
    e_sun = np.array(sun.data.color) * sun.data.energy
    np.testing.assert_allclose(e_sun, vertical, rtol=1e-5)
    transmittance = e_sun / np.array(atmosphere.PRESETS["earth"].solar_irradiance)
    assert 1.0 > transmittance[0] > transmittance[1] > transmittance[2] > 0.5  # blue scatters out of the beam
    assert sun.data.angle == pytest.approx(2 * atmosphere.PRESETS["earth"].sun_angular_radius, rel=1e-6)

    e_sky = sh.irradiance(sky_model.sky_sh(spec, cache_dir=job.cache_dir), np.array([[0.0, 0.0, 1.0]]))[0]
    expected = (e_sun * math.sin(math.radians(30.0)) + e_sky) / math.pi
    texels = job.result.pages[0][job.result.coverage[0]]
    print(f"sun + sky texel / closed form: {texels.mean(axis=0) / expected}")
    np.testing.assert_allclose(texels.mean(axis=0), expected, rtol=0.01)

    # A bake that fails after driving the sun takes the sun back out.
    before = len(bpy.data.objects)
    bpy.data.objects.remove(sun)
    sky.sun_object = None
    job = BakeJob(bpy.context, "preview", str(tmp_path))
    job.gather()
    job.unwrap()
    job.apply_uvs_and_snapshot()
    assert "Zenith Sun" in bpy.data.objects
    job.rollback()
    assert "Zenith Sun" not in bpy.data.objects and len(bpy.data.objects) == before - 1


def test_a_users_sun_is_driven_and_put_back_when_the_bake_fails(zenith, empty_scene, tmp_path):
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    _open_floor()
    light = bpy.data.lights.new("My Sun", "SUN")
    light.energy, light.color = 3.0, (1.0, 0.5, 0.25)
    mine = bpy.data.objects.new("My Sun", light)
    empty_scene.collection.objects.link(mine)
    mine.rotation_euler = (0.3, 0.2, 0.1)
    bpy.context.view_layer.update()
    before = (mine.matrix_world.copy(), tuple(light.color), light.energy)
    sky = empty_scene.zenith.sky
    sky.mode, sky.table_sizes, sky.sun_light = "CIE", "draft", True
    job = BakeJob(bpy.context, "draft", str(tmp_path))
    job.gather()
    job.unwrap()
    job.apply_uvs_and_snapshot()
    assert light.energy != before[2] and "Zenith Sun" not in bpy.data.objects  # the scene's one sun is driven
    job.rollback()
    assert (mine.matrix_world, tuple(light.color), light.energy) == before
    second = bpy.data.objects.new("Other Sun", bpy.data.lights.new("Other Sun", "SUN"))
    empty_scene.collection.objects.link(second)
    with pytest.raises(Exception, match="2 sun lights"):
        BakeJob(bpy.context, "draft", str(tmp_path)).run_blocking()
    assert (mine.matrix_world, tuple(light.color), light.energy) == before


def test_sky_light_feeds_the_bounce(zenith, empty_scene, tmp_path):
    """A small wall on a wide floor of albedo rho under a uniform sky of radiance L: the wall's
    upper half-hemisphere sees the sky, its lower half the floor, whose radiance is rho L.
    Direct only a texel holds L / 2; with a bounce L (1 + rho) / 2."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import skylight as sky_model

    rho, radiance = 0.6, 2.0
    floor = _open_floor(size=400.0, albedo=rho)
    floor.zenith.include = False
    floor.zenith.shadows_only = True  # reflects, gets no lightmap
    # A small wall high above the floor: the floor under it sees the whole sky.
    wall = plane("Wall", (0.2, 0.2), (0, 0, 1.0), rotation=(math.pi / 2, 0, 0), material=diffuse_material("W"))
    wall.zenith.resolution_scale = 16.0
    spec = sky_model.SkySpec(kind="uniform", strength=radiance)
    means = []
    for bounces in (0, 1):
        job = BakeJob(bpy.context, "preview", str(tmp_path / str(bounces)), bounces=bounces, sky=spec)
        job.run_blocking()
        means.append(job.result.pages[0][job.result.coverage[0]].mean(axis=0))
    print(f"wall under a uniform sky: {means[0] / (radiance / 2)} of L/2 direct, "
          f"{means[1] / (radiance * (1 + rho) / 2)} of L(1+rho)/2 with the bounce")
    np.testing.assert_allclose(means[0], radiance / 2, rtol=0.02)
    np.testing.assert_allclose(means[1], radiance * (1 + rho) / 2, rtol=0.03)


def _object_texels(job, ob):
    """The texels of ob's lightmap UVs (triangle centres' texels are inside its charts)."""
    from scenes import object_texels

    page = int(ob["zenith_page"]) if "zenith_page" in ob else 0
    height, width = job.result.pages[page].shape[:2]
    mask = object_texels([ob], job.uv_name, width, height) & job.result.coverage[page]
    return job.result.pages[page][mask]


def test_no_sky_pages_or_nodes_for_what_the_sky_cannot_reach(zenith, empty_scene, tmp_path):
    """A crate shut in a closed box and a floor in the open: a PRT bake wires the sky into the
    floor's material only and says which object the sky cannot reach."""
    from bl_ext.user_default.zenith.addon import sky_prt
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import skylight as sky_model

    _open_floor()
    shell = box("Shell", (1.0, 1.0, 1.0), (0, 0, 3), material=diffuse_material("Shell"))
    shell.zenith.include = False
    shell.zenith.shadows_only = True
    box("Crate", (0.3, 0.3, 0.3), (0, 0, 3), material=diffuse_material("Crate"))
    spec = sky_model.SkySpec(kind="cie", cie_type=5, table_sizes="draft", prt=True)
    job = BakeJob(bpy.context, "draft", str(tmp_path), sky=spec)
    job.run_blocking()
    assert job.result.stats["sky_unreached_objects"] == ["Crate"]
    nodes = lambda name: bpy.data.materials[name].node_tree.nodes
    assert nodes("Floor").get(sky_prt.GROUP_NODE) is not None
    assert nodes("Crate").get(sky_prt.GROUP_NODE) is None
    assert _object_texels(job, bpy.data.objects["Crate"]).max() == 0.0  # and it stays dark


def test_the_command_line_reads_the_panel_and_sky_none_overrides_it(zenith, empty_scene, tmp_path):
    import json

    _open_floor()
    sky = empty_scene.zenith.sky
    sky.mode, sky.cie_type = "CIE", 5  # tables 'From Preset'
    blend = tmp_path / "level.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    with_sky = run_cli("bake", str(blend), "--preset", "draft", "--output", str(tmp_path / "a"),
                       "--report", str(tmp_path / "a.json"), cwd=tmp_path)
    assert with_sky.returncode == 0, with_sky.stderr
    report = json.loads((tmp_path / "a.json").read_text())
    assert "sky" in report["phase_seconds"] and report["sky"]["spec"]["table_sizes"] == "draft"
    without = run_cli("bake", str(blend), "--preset", "draft", "--output", str(tmp_path / "b"), "--sky", "none",
                      "--report", str(tmp_path / "b.json"), cwd=tmp_path)
    # No lights and no sky: nothing to bake, said in one line.
    assert without.returncode != 0 and "nothing to bake" in without.stderr.strip().splitlines()[-1], without.stderr


def test_the_time_of_day_moves_the_driven_sun_and_update_sky_relights_without_a_bake(zenith, empty_scene, tmp_path):
    """A relightable bake with the sun driven: scrubbing the time moves the sun light to the
    solar position of that time with the atmosphere's irradiance (from the fit's table), and
    Update Sky puts a changed sky into the PRT group without touching the lightmaps."""
    from bl_ext.user_default.zenith.addon import sky_prt, sky_relight, sky_settings
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import skylight as sky_model

    _open_floor()
    sky = empty_scene.zenith.sky
    sky.mode, sky.cie_type, sky.table_sizes, sky.sun_light, sky.prt = "CIE", 12, "draft", True, True
    sky.sun_from, sky.latitude, sky.longitude, sky.timezone = "PLACE", 48.85, 2.35, 2.0
    empty_scene.zenith.time_of_day = 9.0
    job = BakeJob(bpy.context, "draft", str(tmp_path))
    fit = job.run_blocking()["sky"]["fit"]
    assert fit["bands"] == 3 and 0 < fit["holdout_error"] < 0.01, fit  # the time-of-day fit against projection
    sun = bpy.data.objects["Zenith Sun"]
    for hours in (7.5, 13.0, 18.25):
        empty_scene.zenith.time_of_day = hours
        spec = job.sky.at_time(hours)
        np.testing.assert_allclose(-np.array(sun.matrix_world.to_3x3().col[2]), -spec.sun_direction, atol=1e-6)
        exact = sky_model.sun_irradiance(spec, cache_dir=job.cache_dir)[0]
        np.testing.assert_allclose(np.array(sun.data.color) * sun.data.energy, exact, rtol=2e-3)
    lightmap = job.result.pages[0].copy()
    before = sky_prt.group_coefficients().copy()
    sky.cie_type = 1  # overcast
    assert bpy.ops.zenith.update_sky() == {"FINISHED"}
    spec = sky_settings.spec_from_scene(empty_scene)
    np.testing.assert_allclose(sky_prt.group_coefficients(), sky_model.sky_fit_table(spec).for_spec(spec),
                               rtol=1e-6, atol=1e-9)
    assert np.abs(sky_prt.group_coefficients() - before).max() > 1e-3 * np.abs(before).max()
    assert sky_relight.load_spec(empty_scene).cie_type == 1  # scrubbing keeps the new sky
    from bl_ext.user_default.zenith.addon import exr

    np.testing.assert_allclose(exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))[..., :3],
                               lightmap, rtol=1e-3, atol=1e-4)  # half floats on disk
    sky.bands = 5
    with pytest.raises(RuntimeError, match="re-bake"):
        bpy.ops.zenith.update_sky()


def _relightable_floor_under_a_camera(scene, tmp_path, rho):
    """A 20 m floor of albedo rho baked relightable (CIE 12, Paris, 10:00), a camera 3 m above
    it, 16 x 16 float renders with the Standard view: returns (the baked spec, the scene)."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import skylight as sky_model

    _open_floor(size=20.0, albedo=rho)
    spec = sky_model.SkySpec.from_time(48.85, 2.35, "2024-06-21 10:00", 2.0, kind="cie", cie_type=12,
                                       table_sizes="draft", prt=True)
    BakeJob(bpy.context, "draft", str(tmp_path), sky=spec).run_blocking()
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    camera.location = (0.0, 0.0, 3.0)
    scene.camera = camera
    scene.render.resolution_x = scene.render.resolution_y = 16
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.exposure = 0.0
    scene.render.image_settings.file_format = "OPEN_EXR"
    return spec, scene


def test_eevee_and_cycles_renders_follow_the_time_of_day(zenith, empty_scene, tmp_path):
    """Both engines read the sky SH from the scene's properties: an open floor of albedo rho
    baked relightable renders rho E(up)/pi at each time, E from the group's coefficients."""
    from bl_ext.user_default.zenith.addon import sky_prt
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.kernels import sh, skylight as sky_model

    rho = 0.5
    spec, scene = _relightable_floor_under_a_camera(empty_scene, tmp_path, rho)
    scene.cycles.samples = 4
    # Headless Eevee here takes ~40 s for every render after its first (any shader), so it
    # renders once, at a time other than the baked one.
    for engine, times in (("BLENDER_EEVEE", (15.0,)), ("CYCLES", (8.0, 15.0))):
        scene.render.engine = engine
        for hours in times:
            scene.zenith.time_of_day = hours
            expected = rho * sh.irradiance(sky_prt.group_coefficients(), np.array([[0.0, 0.0, 1.0]]))[0] / np.pi
            scene.render.filepath = str(tmp_path / f"{engine}_{hours}.exr")
            bpy.ops.render.render(write_still=True)
            pixel = exr.read_exr(scene.render.filepath)[8, 8, :3]
            print(f"{engine} at {hours} h: rendered / expected {pixel / expected}")
            np.testing.assert_allclose(pixel, expected, rtol=0.02)


def test_the_world_follows_the_time_of_day_of_a_relightable_bake(zenith, empty_scene, tmp_path):
    """After a PRT bake, changing the Time of Day puts that time's sky into the World (a live
    256 x 128 image): its SH projection is the sky light the materials get at that time."""
    from bl_ext.user_default.zenith.addon import sky_prt, sky_world
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import skylight as sky_model

    _open_floor()
    spec = sky_model.SkySpec.from_time(48.85, 2.35, "2024-06-21 10:00", 2.0, kind="atmosphere",
                                       table_sizes="draft", prt=True)
    BakeJob(bpy.context, "draft", str(tmp_path), sky=spec).run_blocking()
    texture = next(n for n in empty_scene.world.node_tree.nodes if n.bl_idname == "ShaderNodeTexEnvironment")
    assert texture.image.name == sky_world.IMAGE_NAME  # the baked EXR
    empty_scene.zenith.time_of_day = 18.5
    image = texture.image
    assert image.name == sky_world.LIVE_WORLD_IMAGE and tuple(image.size) == (256, 128)
    pixels = np.empty(256 * 128 * 4, np.float32)
    image.pixels.foreach_get(pixels)
    world_sh = sky_world.project_sky_image(pixels.reshape(128, 256, 4)[..., :3], bands=3)
    group_sh = sky_prt.group_coefficients()
    error = np.linalg.norm(world_sh - group_sh) / np.linalg.norm(group_sh)
    print(f"World at 18:30 against the materials' sky SH: relative error {error:.4f}")
    assert error < 0.02
    assert bpy.ops.zenith.update_sky() == {"FINISHED"}  # back to a full-size image on disk
    assert texture.image.name == sky_world.IMAGE_NAME


def test_sky_light_through_the_hole_of_an_integrating_sphere_bounces_as_the_closed_form(zenith, empty_scene,
                                                                                       tmp_path):
    """A hollow sphere (radius R, albedo rho) with a cap of half-angle a cut away, under a uniform
    sky of radiance L: the hole lets in P = pi L A_h (A_h its flat area). Light reflected
    anywhere inside a sphere lights every point of it alike, E = reflected flux / (4 pi R^2),
    and a fraction f = (1 - cos a) / 2 of it leaves by the hole, so with N bounces the light
    past the direct sky is E / pi = rho L A_h / (4 pi R^2) sum_{k<N} (rho (1 - f))^k.
    Bounce 1 comes from the sky's interreflected transfer, bounces 2..N from sky photons."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import skylight as sky_model

    rho, radiance, rings, segments, cut_rings = 0.5, 1.0, 32, 64, 4
    bpy.ops.mesh.primitive_uv_sphere_add(segments=segments, ring_count=rings, radius=1.0)
    sphere = bpy.context.object
    mesh = sphere.data
    import bmesh

    bm = bmesh.new()
    bm.from_mesh(mesh)
    alpha = math.pi * cut_rings / rings  # 22.5 degrees: the cut follows a ring of vertices
    bmesh.ops.delete(bm, geom=[f for f in bm.faces if f.calc_center_median().z > math.cos(alpha)], context="FACES")
    bmesh.ops.reverse_faces(bm, faces=bm.faces[:])  # normals inward
    bm.to_mesh(mesh)
    bm.free()
    sphere.data.materials.append(diffuse_material("Inside", (rho,) * 3))
    empty_scene.zenith.texel_density = 16.0
    r_hole = math.sin(alpha)
    hole_area = 0.5 * segments * r_hole ** 2 * math.sin(2 * math.pi / segments)  # the flat 64-gon
    f = (1 - math.cos(alpha)) / 2
    spec = sky_model.SkySpec(kind="uniform", strength=radiance)
    means = {}
    # About 1% of the sky's photons find the hole: 1M photons (measured 0.94 of the closed
    # form at 100k, 0.96 at 300k, 0.997 at 1M, 0.98 at 3M for 3 bounces).
    photons = 1_000_000
    for bounces in (0, 1, 3):
        job = BakeJob(bpy.context, "preview", str(tmp_path / str(bounces)), bounces=bounces, sky=spec,
                      overrides=dict(photons=photons))
        job.run_blocking()
        means[bounces] = float(np.mean([p[c].mean() for p, c in zip(job.result.pages, job.result.coverage)]))
    for bounces in (1, 3):
        expected = rho * radiance * hole_area / (4 * math.pi) * sum((rho * (1 - f)) ** k for k in range(bounces))
        got = means[bounces] - means[0]
        print(f"integrating sphere, {bounces} bounce(s): {got:.5f} against {expected:.5f} ({got / expected:.4f})")
        assert got == pytest.approx(expected, rel=0.01 if bounces == 1 else 0.05)


def test_an_animation_render_relights_every_frame(zenith, empty_scene, tmp_path):
    """With the Time of Day keyframed, a Cycles animation render of a PRT bake shows each
    frame's sky (the frame handler writes the coefficients while the render runs)."""
    from bl_ext.user_default.zenith.addon import exr, sky_relight
    from bl_ext.user_default.zenith.kernels import sh, skylight as sky_model

    rho = 0.5
    spec, scene = _relightable_floor_under_a_camera(empty_scene, tmp_path, rho)
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 2
    times = {1: 8.0, 2: 16.0}
    for frame, hours in times.items():
        scene.zenith.time_of_day = hours
        scene.keyframe_insert("zenith.time_of_day", frame=frame)
    scene.frame_start, scene.frame_end = 1, 2
    scene.render.filepath = str(tmp_path / "frame_")
    sky_relight.register_time_handler()  # the add-on's own (registering again is a no-op)
    bpy.ops.render.render(animation=True)
    for frame, hours in times.items():
        pixel = exr.read_exr(str(tmp_path / f"frame_{frame:04d}.exr"))[8, 8, :3]
        at = spec.at_time(hours)
        expected = rho * sh.irradiance(sky_model.sky_fit_table(at).for_spec(at), np.array([[0.0, 0.0, 1.0]]))[0] / np.pi
        np.testing.assert_allclose(pixel, expected, rtol=0.02)
