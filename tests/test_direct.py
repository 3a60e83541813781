"""Direct light at known points against closed forms (kernels only, no bpy).

Texels store E / pi (Cycles' Diffuse bake, Color off), so every expectation
below is an irradiance divided by pi.
"""

import numpy as np
import pytest

from kernels import direct
from kernels.raytrace import Tracer
from kernels.scene import BakeSettings, LightSnapshot

from geometry import far_away_triangle

UP = np.array([0.0, 0.0, 1.0])


def bake_points(lights, points, normals, tracer=None, samples=1024, emitters=None):
    points = np.asarray(points, float)
    normals = np.asarray(normals, float)
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    settings = BakeSettings(shadow_samples=samples, emissive_samples=samples)
    return direct.direct_light(tracer or far_away_triangle(), direct.Receivers(points, normals, normals),
                               direct.LightSources(lights, emitters), settings,
                               np.random.default_rng(3)).astype(np.float64)


def test_point_light_irradiance_falls_off_with_inverse_square_and_cosine():
    power = np.array([100.0, 50.0, 10.0])
    light = LightSnapshot("p", "POINT", power, position=np.array([0.0, 0.0, 2.0]))
    points = np.array([[0, 0, 0], [1, 0, 0], [3, -2, 0], [0, 0, 1.5]], float)
    normals = np.array([UP, UP, UP, [1.0, 0.0, 1.0]])
    value = bake_points([light], points, normals)
    to_light = light.position - points
    d = np.linalg.norm(to_light, axis=1)
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", n, to_light) / d
    expected = (power / (4 * np.pi))[None] * (cos / d**2)[:, None] / np.pi
    np.testing.assert_allclose(value, expected, rtol=5e-5)  # float32 texels, offset origins


def test_disk_light_on_its_axis_gives_pi_l_r2_over_h2_plus_r2():
    radius, power = 0.5, 100.0
    light = LightSnapshot("d", "AREA", np.full(3, power), position=np.array([0.0, 0.0, 0.0]),
                          direction=-UP, shape="DISK", size_u=2 * radius, size_v=2 * radius)
    heights = np.array([0.25, 1.0, 4.0])
    points = np.stack([np.zeros(3), np.zeros(3), -heights], axis=1)
    value = bake_points([light], points, np.tile(UP, (3, 1)), samples=4096)[:, 0]
    radiance = power / (np.pi * np.pi * radius**2)
    expected = np.pi * radiance * radius**2 / (heights**2 + radius**2) / np.pi
    np.testing.assert_allclose(value, expected, rtol=0.01)


def square_irradiance(radiance, half_side, height):
    """Parallel square of side 2a centred above the point: 4 corner rectangles (form factor, Howell's catalogue C-11)."""
    x = half_side / height
    s = np.sqrt(1 + x * x)
    corner = (1 / (2 * np.pi)) * 2 * (x / s) * np.arctan(x / s)
    return 4 * np.pi * radiance * corner


def test_square_area_light_and_emissive_square_match_the_form_factor():
    side, height, power = 1.0, 0.7, 40.0
    light = LightSnapshot("a", "AREA", np.full(3, power), position=np.array([0, 0, height]),
                          direction=-UP, shape="SQUARE", size_u=side, size_v=side)
    radiance = power / (np.pi * side * side)
    expected = square_irradiance(radiance, side / 2, height) / np.pi
    value = bake_points([light], [[0, 0, 0]], [UP], samples=4096)[0, 0]
    assert value == pytest.approx(expected, rel=0.01)

    h = side / 2
    corners = np.array([[-h, -h, height], [h, -h, height], [h, h, height], [-h, h, height]])
    tris = np.array([corners[[0, 1, 2]], corners[[0, 2, 3]]])
    emitters = direct.EmitterSet(tris, np.full((2, 3), radiance), np.arange(2))
    value = bake_points([], [[0, 0, 0]], [UP], samples=4096, emitters=emitters)[0, 0]
    assert value == pytest.approx(expected, rel=0.01)


def test_sun_on_a_tilted_plane_gives_strength_times_cosine():
    strength = 3.0
    sun_dir = np.array([0.3, -0.2, -1.0])
    sun_dir /= np.linalg.norm(sun_dir)
    light = LightSnapshot("s", "SUN", np.full(3, strength), direction=sun_dir)
    normals = np.array([UP, [1.0, 1.0, 1.0], [-1.0, 0.0, 0.2], [0, 0, -1.0]])
    value = bake_points([light], np.zeros((4, 3)), normals)[:, 0]
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    expected = strength * np.clip(n @ -sun_dir, 0, None) / np.pi
    np.testing.assert_allclose(value, expected, rtol=1e-5, atol=1e-9)


def test_sun_angle_casts_a_penumbra_of_width_2h_tan_half_angle():
    angle, height = np.radians(10.0), 2.0
    # A huge occluder covering x < 0 at height h; the sun straight overhead.
    big = 100.0
    verts = np.array([[-big, -big, height], [0, -big, height], [0, big, height], [-big, big, height]])
    tracer = Tracer(verts, np.array([[0, 1, 2], [0, 2, 3]]))
    light = LightSnapshot("s", "SUN", np.ones(3), direction=-UP, sun_angle=angle)
    half_width = height * np.tan(angle / 2)
    x = np.array([-1.2, -0.9, 0.0, 0.9, 1.2]) * half_width
    points = np.stack([x, np.zeros(5), np.zeros(5)], axis=1)
    vis = bake_points([light], points, np.tile(UP, (5, 1)), tracer=tracer, samples=2048)[:, 0] * np.pi
    # Fully lit, the disc's mean cosine: (1 + cos(angle / 2)) / 2.
    lit = (1 + np.cos(angle / 2)) / 2
    assert vis[0] == 0.0 and vis[4] == pytest.approx(lit, rel=1e-5)  # float32 texels
    assert vis[2] == pytest.approx(0.5 * lit, abs=0.02)
    assert 0.0 < vis[1] < 0.05 and 0.95 * lit < vis[3] < lit


def test_spot_light_equals_point_light_inside_its_cone_and_is_dark_outside():
    power = np.full(3, 200.0)
    common = dict(position=np.array([0.0, 0.0, 3.0]), direction=-UP)
    spot = LightSnapshot("s", "SPOT", power, spot_size=np.radians(60), spot_blend=0.0, **common)
    point = LightSnapshot("p", "POINT", power, **common)
    points = np.array([[0, 0, 0], [1, 0, 0], [2.5, 0, 0]], float)
    normals = np.tile(UP, (3, 1))
    s = bake_points([spot], points, normals)
    p = bake_points([point], points, normals)
    np.testing.assert_allclose(s[:2], p[:2], rtol=1e-6)
    assert np.all(s[2] == 0)  # 39.8 degrees off axis, outside the 30 degree half-angle
    # Blend: Cycles' smoothstep((cos a - cos_half) / ((1 - cos_half) blend)).
    blended = LightSnapshot("b", "SPOT", power, spot_size=np.radians(60), spot_blend=0.5, **common)
    b = bake_points([blended], points[1:2], normals[1:2])
    cos_a, cos_half = 3 / np.sqrt(10), np.cos(np.radians(30))
    t = np.clip((cos_a - cos_half) / ((1 - cos_half) * 0.5), 0, 1)
    np.testing.assert_allclose(b, p[1:2] * t * t * (3 - 2 * t), rtol=1e-6)


def test_sphere_light_irradiance_equals_point_light_when_fully_visible():
    """Soft Falloff off: a true sphere, whose irradiance wholly above the horizon is a point
    light's (Newton's shell theorem for the cosine-weighted cap)."""
    power = np.full(3, 100.0)
    sphere = LightSnapshot("s", "POINT", power, position=np.array([0.0, 0.0, 2.0]), radius=0.5,
                           soft_falloff=False)
    point = LightSnapshot("p", "POINT", power, position=np.array([0.0, 0.0, 2.0]))
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.0]])
    value_s = bake_points([sphere], points, [UP, UP], samples=4096)
    value_p = bake_points([point], points, [UP, UP])
    np.testing.assert_allclose(value_s, value_p, rtol=1e-5)


def test_soft_falloff_point_light_is_a_disk_facing_the_texel():
    """Blender's default Soft Falloff: Cycles lights a point from a Lambertian disk of the
    light's radius facing it, radiance P / (4 pi^2 r^2) (intern/cycles/kernel/light/point.h).
    On its axis that is E = P / (4 pi (d^2 + r^2)), d^2 / (d^2 + r^2) of the sphere's; off axis
    the cone of the disk is tilted by theta, E x cos(theta).  Through the rays alone (the
    closed form off) the same within 0.5%."""
    power, radius = 100.0, 0.5
    light = LightSnapshot("p", "POINT", np.full(3, power), position=np.array([0.0, 0.0, 2.0]), radius=radius)
    points = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [0.0, 0.0, 1.0]])
    d2 = np.array([4.0, 1.5**2 + 4.0, 1.0])
    cos = np.array([1.0, 2.0 / np.sqrt(1.5**2 + 4.0), 1.0])
    expected = power / (4 * np.pi * (d2 + radius**2)) * cos / np.pi
    value = bake_points([light], points, [UP] * 3, samples=256)[:, 0]
    np.testing.assert_allclose(value, expected, rtol=1e-5)
    cost = direct.ANALYTIC_RAYS
    try:
        direct.ANALYTIC_RAYS = 1 << 30
        sampled = bake_points([light], points, [UP] * 3, samples=1024)[:, 0]
    finally:
        direct.ANALYTIC_RAYS = cost
    np.testing.assert_allclose(sampled, expected, rtol=0.005)


def test_area_light_spread_keeps_power_and_narrows_the_beam():
    """Cycles' spread attenuation integrates to the full-spread power over the hemisphere."""
    light = LightSnapshot("a", "AREA", np.ones(3), spread=np.radians(60))
    theta = np.linspace(0, np.pi / 2, 20001)
    att = direct.spread_attenuation(light, np.cos(theta))
    integral = np.trapz(att * np.cos(theta) * np.sin(theta), theta) * 2 * np.pi
    assert integral == pytest.approx(np.pi, rel=1e-3)
    assert np.all(att[theta > np.radians(30) + 1e-6] == 0)


def test_texel_almost_touching_an_emitter_sees_its_full_radiance():
    """0.1 mm under a 10 cm square of radiance 1 a texel sees nearly a whole hemisphere of it:
    E / pi = 1 x (form factor ~0.998).  Area sampling alone gives ~0.013 at 256 samples; the
    power heuristic with hemisphere rays gets it (the texel is too near for the closed form)."""
    h = 1e-4
    lamp = np.array([[-0.05, -0.05, -h], [0.05, -0.05, -h], [0.05, 0.05, -h], [-0.05, 0.05, -h]])
    ceiling = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.0]])
    tracer = Tracer(np.concatenate([lamp, ceiling]), np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]))
    emitters = direct.EmitterSet(lamp[[[0, 1, 2], [0, 2, 3]]], np.ones((2, 3)), np.arange(2), traced=True)
    x = h / 0.05
    expected = square_irradiance(1.0, 0.05, h) / np.pi  # the centred-square form factor
    value = bake_points([], [[0, 0, 0]], [[0, 0, -1.0]], tracer=tracer, samples=256, emitters=emitters)[0, 0]
    assert expected == pytest.approx(1.0, abs=0.01) and x < 0.01
    assert value == pytest.approx(expected, rel=0.02)


def flat_page(size=1.0, texels_across=8, height=0.0):
    """A size x size quad at z = height, UV-mapped straight onto a texels_across^2 page:
    (tracer triangles (2, 3, 3), texel points (N, 3), normals (N, 3), footprint, cover)."""
    from kernels import texels

    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    world = np.c_[corners * size, np.full(4, height)][tris]
    uv_px = (corners * texels_across)[tris].astype(np.float32)
    cover = texels.rasterize(uv_px, texels_across, texels_across)
    points = np.einsum("nk,nkc->nc", cover.bary.astype(np.float64), world[cover.triangle])
    footprint = texels.texel_footprint(uv_px, world, cover)
    return world, points, np.tile(UP, (len(points), 1)), footprint, cover


def test_texel_straddling_a_sharp_shadow_edge_reads_the_lit_fraction_of_its_footprint():
    """Cycles' bake averages a texel over the central half-texel square of its footprint
    (texels.FOOTPRINT_WIDTH).  A sun shadow edge at x = 3.4 texels (penumbra 0.1 mm, a
    thousandth of a texel) crosses column 3's square [3.25, 3.75]: lit fraction
    (3.75 - 3.4) / 0.5 = 0.7, where the centre alone (3.5, lit) reads 1.  A hard light (one
    ray per texel) keeps that one ray at the centre."""
    world, points, normals, footprint, cover = flat_page()
    edge = 3.4 / 8
    roof = np.array([[-5, -5, 0.5], [edge, -5, 0.5], [edge, 5, 0.5], [-5, 5, 0.5]])
    tracer = Tracer(np.concatenate([roof, world.reshape(-1, 3)]),
                    np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [7, 8, 9]]))
    sun = LightSnapshot("s", "SUN", np.ones(3), direction=-UP, sun_angle=2e-4)
    settings = BakeSettings(shadow_samples=256)
    spread = direct.direct_light(tracer, direct.Receivers(points, normals, normals, footprint),
                                 direct.LightSources([sun]), settings, np.random.default_rng(1))[:, 0] * np.pi
    centre = direct.direct_light(tracer, direct.Receivers(points, normals, normals), direct.LightSources([sun]),
                                 settings, np.random.default_rng(1))[:, 0] * np.pi
    column, row = cover.texel % 8, cover.texel // 8
    assert np.all(spread[column <= 2] == 0) and np.allclose(spread[column >= 4], 1, rtol=1e-5)
    # The texel on the quad's diagonal averages its own triangle's half only, as Cycles' does.
    assert np.allclose(spread[(column == 3) & (row != 3)], 0.7, atol=0.02)
    assert np.allclose(centre[column == 3], 1, rtol=1e-5)
    hard = LightSnapshot("h", "SUN", np.ones(3), direction=-UP)
    one_ray = direct.direct_light(tracer, direct.Receivers(points, normals, normals, footprint),
                                  direct.LightSources([hard]), settings, np.random.default_rng(1))[:, 0] * np.pi
    assert np.allclose(one_ray[column == 3], 1, rtol=1e-5)


def test_ceiling_texel_half_over_a_flush_lamp_reads_half_its_radiance():
    """A lamp 0.1 mm under a ceiling (the Cornell box's) lights only the ceiling right above
    it, with nearly its full radiance.  A texel whose footprint square is half over the lamp's
    edge holds half of that (Cycles: 4.3-5.3 next to 11 over the lamp); its centre alone
    reads all or nothing."""
    world, points, _, footprint, cover = flat_page(height=1.0)
    normals = np.tile(-UP, (len(points), 1))
    edge = 3.5 / 8  # through the centres of column 3: half of each square over the lamp
    lamp = np.array([[edge, 0.0, 1 - 1e-4], [1.0, 0.0, 1 - 1e-4], [1.0, 1.0, 1 - 1e-4], [edge, 1.0, 1 - 1e-4]])
    tris = lamp[[[0, 1, 2], [0, 2, 3]]]
    tracer = Tracer(np.concatenate([tris.reshape(-1, 3), world.reshape(-1, 3)]), np.arange(12).reshape(4, 3))
    emitters = direct.EmitterSet(tris, np.ones((2, 3)), np.arange(2), traced=True)
    value = direct.direct_light(tracer, direct.Receivers(points, normals, normals, footprint),
                                direct.LightSources([], emitters), BakeSettings(emissive_samples=256),
                                np.random.default_rng(2))[:, 0]
    column, row = cover.texel % 8, cover.texel // 8
    inner = (row >= 1) & (row <= 6) & (row != column)  # away from the lamp's far edges and the diagonal
    assert np.all(value[column <= 2] < 0.01)
    assert np.allclose(value[inner & (column >= 4) & (column <= 6)], 1, atol=0.02)
    assert np.allclose(value[inner & (column == 3)], 0.5, atol=0.04)


def corner_rectangle_irradiance(radiance, a, b, height):
    """E of a parallel a x b rectangle with one corner right above the point (Howell's C-11)."""
    x, y = a / height, b / height
    sx, sy = np.sqrt(1 + x * x), np.sqrt(1 + y * y)
    return radiance * ((x / sx) * np.arctan(y / sx) + (y / sy) * np.arctan(x / sy)) / 2


def test_emissive_quad_seen_from_its_corner_matches_the_form_factor_texel_by_texel():
    """200 texels under a corner of an emissive square of two triangles, 2 m above, 1,024 rays
    each: E / pi by the corner-rectangle form factor.  Its two triangles light the point
    unequally, and the adaptive rays' first quarter already settles a texel here, so that
    quarter must pick the triangles in proportion: a first quarter that took only one of them
    read it twice, 14% off at single texels.  The closed form is off here, as for an emissive
    mesh of more triangles than its rays can afford, so the rays carry the whole estimate.
    Measured: mean within 0.01%, every texel within 0.18%; asserted 0.5% and 2%."""
    side, height, radiance = 1.0, 2.0, 3.0
    corners = np.array([[0, 0, height], [side, 0, height], [side, side, height], [0, side, height]])
    emitters = direct.EmitterSet(np.array([corners[[0, 1, 2]], corners[[0, 2, 3]]]), np.full((2, 3), radiance),
                                 np.arange(2))
    points = np.repeat([[side, 0, 0]], 200, axis=0)
    cost = direct.ANALYTIC_RAYS
    try:
        direct.ANALYTIC_RAYS = 1 << 30
        values = bake_points([], points, [UP] * len(points), samples=1024, emitters=emitters)[:, 0]
    finally:
        direct.ANALYTIC_RAYS = cost
    expected = corner_rectangle_irradiance(radiance, side, side, height) / np.pi
    assert corner_rectangle_irradiance(1.0, 0.5, 0.5, 0.7) * 4 == pytest.approx(square_irradiance(1.0, 0.5, 0.7))
    assert values.mean() == pytest.approx(expected, rel=0.005)
    assert np.abs(values / expected - 1).max() < 0.02


def test_adaptive_shadow_rays_stop_where_lit_or_shadowed_and_keep_the_penumbra_mean():
    """A sphere light's penumbra across a row of texels, 128 rays each: the first quarter of
    the rays settles the texels wholly lit (their mean within ADAPTIVE_ERROR) or shadowed;
    only the penumbra traces the rest.  The result matches every ray traced everywhere within
    their noise, and the fully lit and shadowed ends exactly.  Measured: 43% of the rays, lit
    texels equal (the sphere's closed form, wholly above their horizon: a fraction of 1 lit),
    the penumbra's mean 0.00002% apart; asserted 60%, 1% and 1%."""
    big = 100.0
    verts = np.array([[-big, -big, 2.0], [0, -big, 2.0], [0, big, 2.0], [-big, big, 2.0]])
    tracer = Tracer(verts, np.array([[0, 1, 2], [0, 2, 3]]))
    light = LightSnapshot("p", "POINT", np.full(3, 100.0), position=np.array([0.0, 0.0, 4.0]), radius=0.5,
                          soft_falloff=False)
    x = np.linspace(-2.0, 2.0, 400)
    points = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    normals = np.tile(UP, (len(x), 1))
    settings = BakeSettings(shadow_samples=128)
    adaptive = direct.direct_light(tracer, direct.Receivers(points, normals, normals), direct.LightSources([light]),
                                   settings, np.random.default_rng(5)).astype(np.float64)[:, 0]
    adaptive_rays = tracer.ray_count
    every = direct.ADAPTIVE_FROM
    try:
        direct.ADAPTIVE_FROM = 1 << 30
        full = direct.direct_light(tracer, direct.Receivers(points, normals, normals), direct.LightSources([light]),
                                   settings, np.random.default_rng(5)).astype(np.float64)[:, 0]
    finally:
        direct.ADAPTIVE_FROM = every
    full_rays = tracer.ray_count - adaptive_rays
    assert adaptive_rays < 0.6 * full_rays
    shadowed, lit = x < -0.6, x > 0.6  # beyond the penumbra of a 0.5 m sphere 2 m above the edge
    assert np.all(adaptive[shadowed] == 0) and np.all(full[shadowed] == 0)
    np.testing.assert_allclose(adaptive[lit], full[lit], rtol=0.01)
    penumbra = ~shadowed & ~lit
    assert abs(adaptive[penumbra].mean() / full[penumbra].mean() - 1) < 0.01


def test_lambert_edge_sum_matches_the_form_factor_and_clips_at_the_horizon():
    """Projected solid angle of polygons (E = L x it): a parallel square centred above the
    point by Howell's form factor; a wall straddling the point's horizon as its part above
    (a polygon the clip must cut); one wholly below is 0; either winding gives the same."""
    origin, up = np.zeros((1, 3)), UP[None]
    for half, height in ((0.5, 1.0), (0.1, 3.0), (5.0, 0.05)):
        square = np.array([[-half, -half, height], [half, -half, height], [half, half, height], [-half, half, height]])
        value = direct.projected_solid_angle(origin, up, square[None])[0, 0]
        assert value == pytest.approx(square_irradiance(1.0, half, height), rel=1e-12)
        assert direct.projected_solid_angle(origin, up, square[None, ::-1])[0, 0] == pytest.approx(value, rel=1e-12)
    wall = np.array([[1.0, -0.5, -0.5], [1.0, 0.5, -0.5], [1.0, 0.5, 0.7], [1.0, -0.5, 0.7]])
    upper = np.array([[1.0, -0.5, 0.0], [1.0, 0.5, 0.0], [1.0, 0.5, 0.7], [1.0, -0.5, 0.7]])
    below = wall - [0, 0, 0.7]
    values = direct.projected_solid_angle(origin, up, np.stack([wall, upper, below]))[0]
    assert values[0] == pytest.approx(values[1], rel=1e-12) and values[1] > 0.1 and values[2] == 0


def light_and_emitters_above(side, height, radiance):
    """A square area light and an emissive square of the same radiance, side x side, centred
    ``height`` above the origin, facing down."""
    power = radiance * np.pi * side * side
    light = LightSnapshot("a", "AREA", np.full(3, power), position=np.array([0, 0, height]),
                          direction=-UP, shape="SQUARE", size_u=side, size_v=side)
    h = side / 2
    corners = np.array([[-h, -h, height], [h, -h, height], [h, h, height], [-h, h, height]])
    emitters = direct.EmitterSet(np.array([corners[[0, 1, 2]], corners[[0, 2, 3]]]), np.full((2, 3), radiance),
                                 np.arange(2))
    return light, emitters


def test_unshadowed_polygon_lights_take_their_closed_form_with_a_quarter_of_the_rays():
    """Nothing shadows the texels, so the rays' shadowed fraction is exactly 1: E / pi is the
    form factor's to float32 precision at 128 rays (Monte Carlo alone: ~0.3% apart), and the
    adaptive rays stop after their first quarter (32 per texel)."""
    side, height, radiance = 1.0, 0.7, 2.0
    light, emitters = light_and_emitters_above(side, height, radiance)
    points = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.0]])  # under the centre, under a corner
    expected = np.array([square_irradiance(radiance, side / 2, height),
                         corner_rectangle_irradiance(radiance, side, side, height)]) / np.pi
    for lights, emitter_set in (([light], None), ([], emitters)):
        tracer = far_away_triangle()
        value = bake_points(lights, points, [UP, UP], tracer=tracer, samples=128, emitters=emitter_set)[:, 0]
        np.testing.assert_allclose(value, expected, rtol=1e-5)
        assert tracer.ray_count == len(points) * 128 // direct.ADAPTIVE_SHARE


def test_light_half_hidden_by_a_ledge_reads_the_closed_form_of_its_visible_half():
    """A ledge just under the light, its edge above the texel, hides the light's x < 0 half:
    E = two corner rectangles of the x > 0 half.  The rays estimate the visible fraction of
    the closed-form whole.  Measured at 1,024 rays: 0.03% (area light) and 0.4% (emitters) off;
    asserted 1%."""
    side, height, radiance = 1.0, 0.7, 2.0
    light, emitters = light_and_emitters_above(side, height, radiance)
    z = height - 0.01
    ledge = np.array([[-5, -5, z], [0, -5, z], [0, 5, z], [-5, 5, z]])
    tracer = Tracer(ledge, np.array([[0, 1, 2], [0, 2, 3]]))
    expected = 2 * corner_rectangle_irradiance(radiance, side / 2, side / 2, height) / np.pi
    for lights, emitter_set in (([light], None), ([], emitters)):
        value = bake_points(lights, [[0, 0, 0]], [UP], tracer=tracer, samples=1024, emitters=emitter_set)[0, 0]
        assert value == pytest.approx(expected, rel=0.01)


def test_gather_hits_that_pick_their_lights_keep_the_mean_with_a_third_of_the_rays():
    """Eight hard point lights (3-100 W) over a floor, a wall hiding four of them from each half.
    A gather hit with pick_lights=3 traces each light with chance 3 x its share of a cheap
    unshadowed estimate (at least direct.PICK_FLOOR) and weights it 1 / chance.  Hard lights
    take one exact ray each, so tracing every light gives the exact sum; over 400 draws the
    picked mean keeps it (measured over 200: 0.06% over the floor, every point within 5.6%,
    one draw 28% RMS) with 34% of the rays."""
    wall = np.array([[2.0, -1.0, 0.0], [2.0, 5.0, 0.0], [2.0, 5.0, 3.0], [2.0, -1.0, 3.0]])
    tracer = Tracer(wall, np.array([[0, 1, 2], [0, 2, 3]]))
    g = (np.arange(12) + 0.5) / 12 * 4.0
    x, y = np.meshgrid(g, g, indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    normals = np.tile(UP, (len(points), 1))
    placed = [(0.5, 0.5, 1.5, 100.0), (1.0, 3.0, 2.0, 30.0), (0.3, 2.0, 1.0, 10.0), (1.5, 1.0, 2.5, 3.0),
              (3.5, 0.5, 1.5, 100.0), (3.0, 3.0, 2.0, 30.0), (3.7, 2.0, 1.0, 10.0), (2.5, 1.0, 2.5, 3.0)]
    lights = [LightSnapshot(f"p{i}", "POINT", np.full(3, power), position=np.array([px, py, pz]))
              for i, (px, py, pz, power) in enumerate(placed)]
    settings = BakeSettings(shadow_samples=1)
    before = tracer.ray_count
    every = direct.direct_light(tracer, direct.Receivers(points, normals, normals), direct.LightSources(lights),
                                settings, np.random.default_rng(0))[:, 0].astype(np.float64)
    every_rays = tracer.ray_count - before
    before = tracer.ray_count
    draws = np.stack([direct.direct_light(tracer, direct.Receivers(points, normals, normals),
                                          direct.LightSources(lights), settings, np.random.default_rng(seed),
                                          direct.DirectOptions(pick_lights=3))[:, 0]
                      for seed in range(400)]).astype(np.float64)
    picked_rays = (tracer.ray_count - before) / len(draws)
    assert np.isfinite(draws).all() and draws.min() >= 0.0
    # The wall matters: it hides 8.5-46% of every point's light.
    open_sky = direct.direct_light(far_away_triangle(), direct.Receivers(points, normals, normals),
                                   direct.LightSources(lights), settings, np.random.default_rng(0))[:, 0].astype(np.float64)
    assert every.min() > 0 and (every < 0.95 * open_sky).all()
    mean = draws.mean(axis=0)
    assert mean.sum() == pytest.approx(every.sum(), rel=0.01)
    np.testing.assert_allclose(mean, every, rtol=0.08)
    assert picked_rays < 0.45 * every_rays
