"""Indirect light (photons, illumination cut, clustered gather) against closed forms.

Kernels only, no bpy.  Texels store E / pi (Cycles' Diffuse bake, Color off),
so every expectation below is an irradiance divided by pi.  Bounce limit N
means light reflected 1..N times before it reaches the texel.
"""

import numpy as np
import pytest

from kernels import direct, gather, indirect, photons
from kernels.cut import IlluminationCut, PhotonEstimate
from kernels.raytrace import Tracer
from kernels.scene import BakeSettings, LightSnapshot

# Small but converged enough for the tolerances below; each run takes 1-3 s on 2 cores.
FAST = dict(photons=60_000, photons_per_estimate=60, clusters=300, gather_rays=64, accuracy=0.35,
            refine_levels=1, cut_threshold=0.2)


def icosphere(level: int, radius: float = 1.0, inward: bool = True):
    """Subdivided icosahedron on a sphere: vertices (V, 3), triangles (T, 3)."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(level):
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        edges = np.sort(np.concatenate([np.stack([a, b], 1), np.stack([b, c], 1), np.stack([c, a], 1)]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        mid = v[unique[:, 0]] + v[unique[:, 1]]
        v = np.concatenate([v, mid / np.linalg.norm(mid, axis=1, keepdims=True)])
        ab, bc, ca = len(v) - len(unique) + inverse.reshape(3, -1)
        f = np.concatenate([np.stack([a, ab, ca], 1), np.stack([b, bc, ab], 1), np.stack([c, ca, bc], 1),
                            np.stack([ab, bc, ca], 1)])
    outward = np.einsum("ij,ij->i", np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), v[f[:, 0]]) > 0
    f = np.where((outward == inward)[:, None], f[:, ::-1], f)
    return v * radius, f


def box_room(size=(4.0, 3.0, 2.5), cells=6, origin=(0.0, 0.0, 0.0)):
    """A closed box, each face a cells x cells grid of quads: vertices (V, 3), triangles (T, 3)."""
    g = np.linspace(0, 1, cells + 1)
    u, w = np.meshgrid(g, g, indexing="ij")
    idx = np.arange((cells + 1) ** 2).reshape(cells + 1, cells + 1)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    verts, tris = [], []
    for axis in range(3):
        a, b = [i for i in range(3) if i != axis]
        for side in (0, 1):
            p = np.zeros(((cells + 1) ** 2, 3))
            p[:, a], p[:, b], p[:, axis] = u.ravel() * size[a], w.ravel() * size[b], side * size[axis]
            tris.append(np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]) + sum(len(x) for x in verts))
            verts.append(p + np.asarray(origin))
    return np.concatenate(verts), np.concatenate(tris)


def surface_points(vertices, triangles, per_triangle, rng, inside=None):
    """Texel-like points uniform on every triangle, with normals towards ``inside`` (a point)."""
    tri = np.repeat(np.arange(len(triangles)), per_triangle)
    b = rng.random((len(tri), 2))
    flip = b.sum(axis=1) > 1
    b[flip] = 1 - b[flip]
    c = vertices[triangles[tri]]
    points = c[:, 0] + b[:, :1] * (c[:, 1] - c[:, 0]) + b[:, 1:] * (c[:, 2] - c[:, 0])
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    if inside is not None:
        n *= np.sign(np.einsum("ij,ij->i", n, np.asarray(inside) - points))[:, None]
    return points, n, tri


def mesh_area(vertices, triangles):
    c = vertices[triangles]
    return 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1).sum()


def point_light(power, position):
    return LightSnapshot("point", "POINT", np.full(3, float(power)), position=np.asarray(position, float))


def sphere_case(radius=2.0, rho=0.5, inward=True, level=3, per_triangle=4, seed=0):
    v, f = icosphere(level, radius, inward)
    tracer = Tracer(v, f)
    rng = np.random.default_rng(seed)
    points, normals, _ = surface_points(v, f, per_triangle, rng, inside=np.zeros(3))
    light = point_light(100.0, np.array([0.3, -0.2, 0.25]) * radius)
    return tracer, points, normals, [light], np.full((len(f), 3), rho), mesh_area(v, f), rng


def sphere_closed_form(power, area, rho, bounces):
    """E / pi of N-bounce indirect light inside a sphere: reflected light is uniform
    (every form factor is dA_j / A), so bounce k adds rho^k Phi / A."""
    return power * rho * (1 - rho ** bounces) / (1 - rho) / area / np.pi


@pytest.mark.parametrize("inward", [True, False])
def test_sphere_indirect_irradiance_is_uniform_rho_phi_over_4_pi_r2_1_minus_rho(inward):
    """rho Phi / (4 pi R^2 (1 - rho)) for unlimited bounces (here 12: rho^12 = 2e-4), on the inner
    surface whichever way the mesh's triangles wind.  Measured over 4 seeds: mean within 0.9%,
    every texel within 4.5%; asserted 2% and 8%."""
    tracer, points, normals, lights, albedo, area, rng = sphere_case(rho=0.5, inward=inward)
    value, stats = indirect.indirect_light(tracer, points, normals, normals, lights, None, albedo,
                                           dict(FAST, bounces=12), rng)
    expected = sphere_closed_form(100.0, area, 0.5, 12)
    assert abs(4 * np.pi * 2.0 ** 2 - area) / area < 0.02  # the mesh is close to the sphere
    assert value[:, 0].mean() == pytest.approx(expected, rel=0.02)
    assert np.abs(value / expected - 1).max() < 0.08


def test_sphere_first_bounce_alone_is_rho_phi_over_4_pi_r2():
    """N = 1: rho Phi / (4 pi R^2).  With exact direct light at gather hits no photon is
    needed at all.  Measured over 4 seeds: mean within 0.2%, texels within 7.2% (64 gather rays
    of a point light's 1 / d^2 direct light); asserted 1% and 12%."""
    tracer, points, normals, lights, albedo, area, rng = sphere_case(rho=0.7)
    value, stats = indirect.indirect_light(tracer, points, normals, normals, lights, None, albedo,
                                           dict(FAST, bounces=1), rng)
    expected = sphere_closed_form(100.0, area, 0.7, 1)
    assert stats["photons emitted"] == 0
    assert value[:, 0].mean() == pytest.approx(expected, rel=0.01)
    assert np.abs(value / expected - 1).max() < 0.12


def test_photon_map_of_bounces_1_to_n_is_the_n_bounce_indirect_irradiance():
    """trace_photons(bounces=N, store_from=1) stores hits 2..N+1, whose density estimate is the
    N-bounce indirect irradiance; photons of bounce b carry rho^b of the emitted flux.
    Measured: density mean within 0.6%, per-bounce flux within 0.7%; asserted 2% and 1.5%."""
    tracer, points, normals, lights, albedo, area, rng = sphere_case(rho=0.6, level=4)
    emission = photons.emit_photons(lights, None, 100_000, rng, (tracer.vertices.min(0), tracer.vertices.max(0)))
    for bounces in (1, 3):
        stored = photons.trace_photons(tracer, emission.origins, emission.directions, emission.flux, albedo,
                                       bounces, rng, store_from=1)
        assert set(np.unique(stored.bounce)) == set(range(1, bounces + 1))
        for b in range(bounces + 1):
            assert stored.arriving_flux[b, 0] == pytest.approx(100.0 * 0.6 ** b, rel=0.015)
        estimate = PhotonEstimate(stored.positions, stored.normals, stored.flux, k=100)
        e, _ = estimate.irradiance(points[::4], normals[::4])
        assert e[:, 1].mean() / np.pi == pytest.approx(sphere_closed_form(100.0, area, 0.6, bounces), rel=0.02)


def room_case(rho, seed=1, cells=6, per_triangle=12, le=1.0, traced=False):
    v, f = box_room(cells=cells)
    tracer = Tracer(v, f)
    rng = np.random.default_rng(seed)
    points, normals, _ = surface_points(v, f, per_triangle, rng, inside=[2.0, 1.5, 1.25])
    emitters = direct.EmitterSet(v[f], np.full((len(f), 3), le), np.arange(len(f)), traced=traced)
    return tracer, points, normals, emitters, np.full((len(f), 3), float(rho)), rng


@pytest.mark.parametrize("bounces,traced", [(1, False), (3, False), (1, True), (3, True)])
def test_emissive_room_holds_le_1_minus_rho_n_plus_1_over_1_minus_rho(bounces, traced):
    """A closed room whose walls all emit Le, albedo rho.  Radiance is uniform, so the incident
    radiance after k reflections is Le rho^k and the irradiance pi Le rho^k.  A texel stores
    E / pi of a white surface: direct part Le (k = 0), indirect part with N bounces
    sum_{k=1..N} Le rho^k = Le rho (1 - rho^N) / (1 - rho), so direct + indirect =
    Le (1 - rho^(N+1)) / (1 - rho), the room's N-bounce radiance (Le / (1 - rho) as N grows).
    Measured over 4 seeds: mean within 1.6%, texels within 12.4% (corner texels); asserted 3%
    and 20%.  The direct part is checked too, with Zenith's direct pass (256 samples, mean within
    0.5%), at texels away from the room's edges.  traced: the emitters are in the ray scene, so
    the gather's hits take their direct light from MIS shadow rays instead of bounce-0 photons."""
    rho, le = 0.6, 1.0
    tracer, points, normals, emitters, albedo, rng = room_case(rho, le=le, traced=traced)
    value, stats = indirect.indirect_light(tracer, points, normals, normals, [], emitters, albedo,
                                           dict(FAST, bounces=bounces), rng)
    indirect_expected = le * rho * (1 - rho ** bounces) / (1 - rho)
    assert value[:, 2].mean() == pytest.approx(indirect_expected, rel=0.03)
    assert np.abs(value / indirect_expected - 1).max() < 0.2
    size = np.array([4.0, 3.0, 2.5])
    inner = np.sort(np.minimum(points, size - points), axis=1)[:, 1] > 0.4
    sample = np.flatnonzero(inner)[::10]
    direct_value = direct.direct_light(tracer, direct.Receivers(points[sample], normals[sample], normals[sample]),
                                       direct.LightSources([], emitters), BakeSettings(emissive_samples=256), rng)
    total = direct_value + value[sample]
    assert total.mean() == pytest.approx(le * (1 - rho ** (bounces + 1)) / (1 - rho), rel=0.03)


def test_reflected_flux_never_exceeds_emitted_flux():
    """Each reflection keeps at most albedo of the arriving flux (in expectation), and Russian
    roulette never lets a photon's strongest channel grow, so no bounce carries more than the
    light emitted, bounce after bounce."""
    v, f = box_room(cells=4)
    tracer = Tracer(v, f)
    rng = np.random.default_rng(5)
    albedo = rng.uniform(0.0, 0.95, (len(f), 3))
    light = LightSnapshot("l", "POINT", np.array([300.0, 100.0, 30.0]), position=np.array([1.0, 1.0, 2.0]))
    emission = photons.emit_photons([light], None, 50_000, rng, (v.min(0), v.max(0)), tracer=tracer)
    stored = photons.trace_photons(tracer, emission.origins, emission.directions, emission.flux, albedo, 8, rng,
                                   store_from=0)
    arriving = stored.arriving_flux
    np.testing.assert_allclose(arriving[0], emission.emitted[0], rtol=1e-9)  # closed room: all arrives
    noise = 4 * arriving[:-1] / np.sqrt(np.maximum(np.bincount(stored.bounce, minlength=9)[:-1], 1))[:, None]
    assert np.all(arriving[1:] <= 0.95 * arriving[:-1] + noise)
    assert np.all(np.diff(arriving.sum(axis=1)) < 0)
    strongest = emission.flux.max(axis=1).max()
    assert stored.flux.max() <= strongest * (1 + 1e-6)


def test_spot_area_sun_and_emitter_flux_follow_cycles_units():
    """Spot: P / 2 (1 - cos(half angle)) (1 - blend / 2) (smoothstep cone); area light without
    spread: P, and Cycles' spread preserves it; sun: S x pi r^2 of a disc over the scene's
    bounding sphere; emissive triangle: pi L A per side."""
    bounds = (np.zeros(3), np.array([3.0, 4.0, 0.0]))
    spot = LightSnapshot("s", "SPOT", np.full(3, 100.0), spot_size=np.radians(60), spot_blend=0.3)
    cos_half = np.cos(np.radians(30))
    assert photons.source_flux(spot, bounds)[0] == pytest.approx(50 * (1 - cos_half) * (1 - 0.15), rel=1e-4)
    for spread in (np.pi, np.radians(60), np.radians(10)):
        area = LightSnapshot("a", "AREA", np.full(3, 80.0), size_u=2.0, size_v=0.5, spread=spread)
        assert photons.source_flux(area, bounds)[0] == pytest.approx(80.0, rel=1e-3)
    sun = LightSnapshot("sun", "SUN", np.full(3, 3.0))
    assert photons.source_flux(sun, bounds)[0] == pytest.approx(3.0 * np.pi * 2.5 ** 2, rel=3e-3)
    tri = np.array([[[0, 0, 0], [2, 0, 0], [0, 1, 0]]], float)
    emitters = direct.EmitterSet(tri, np.array([[2.0, 1.0, 0.5]]), np.arange(1))
    np.testing.assert_allclose(photons.source_flux(emitters, bounds), 2 * np.pi * np.array([2.0, 1.0, 0.5]))
    rng = np.random.default_rng(0)
    _, d, flux = photons.sample_source(spot, 20000, rng, bounds)
    assert np.all(d @ spot.direction >= cos_half - 1e-9)
    assert flux.sum(axis=0)[0] == pytest.approx(photons.source_flux(spot, bounds)[0], rel=1e-9)


def test_photons_are_allocated_by_flux_and_lights_that_reach_nothing_get_none():
    """Two point lights 1:3 inside a room share photons 1:3; a spot aimed out of an open
    scene's only surface gets no photons (its probes all miss)."""
    v, f = box_room(cells=2)
    tracer = Tracer(v, f)
    rng = np.random.default_rng(3)
    lights = [point_light(10.0, [1, 1, 1]), point_light(30.0, [3, 2, 1])]
    emission = photons.emit_photons(lights, None, 40_000, rng, (v.min(0), v.max(0)), tracer=tracer)
    assert emission.counts.tolist() == [10_000, 30_000]
    floor = Tracer(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), np.array([[0, 1, 2]]))
    away = LightSnapshot("away", "SPOT", np.full(3, 500.0), position=np.array([0.2, 0.2, 1.0]),
                         direction=np.array([0.0, 0.0, 1.0]))
    down = LightSnapshot("down", "SPOT", np.full(3, 5.0), position=np.array([0.2, 0.2, 1.0]),
                         direction=np.array([0.0, 0.0, -1.0]))
    emission = photons.emit_photons([away, down], None, 1000, rng, (np.zeros(3), np.ones(3)), tracer=floor)
    assert emission.counts.tolist() == [0, 1000]
    assert [x.name for x in emission.skipped] == ["away"]


def test_kd_tree_nearest_is_the_brute_force_k_nearest():
    """The k nearest facing points, their distances and ranks, and r_k equal a brute-force
    search: on a plane, in a corner (a wall meets a floor: half the points face away), in a
    spot 30x denser than its node (the density guess far too big), at a query on a face
    that few points face (its r_k many times the guess), and with a maximum radius."""
    from kernels.cut import KdTree

    rng = np.random.default_rng(7)
    floor = np.column_stack([rng.random(20_000), rng.random(20_000), np.zeros(20_000)])
    wall = np.column_stack([np.zeros(6_000), rng.random(6_000), rng.random(6_000)])
    spot = np.column_stack([0.7 + 0.02 * rng.random(3_000), 0.7 + 0.02 * rng.random(3_000), np.zeros(3_000)])
    side = np.column_stack([rng.random(40), np.zeros(40), 0.02 * rng.random(40)])  # a thin strip facing -y
    points = np.concatenate([floor, wall, spot, side])
    normals = np.concatenate([np.tile([0.0, 0.0, 1.0], (20_000, 1)), np.tile([1.0, 0.0, 0.0], (6_000, 1)),
                              np.tile([0.0, 0.0, 1.0], (3_000, 1)), np.tile([0.0, -1.0, 0.0], (40, 1))])
    tree = KdTree(points, 16, normals=normals)
    queries = np.array([[0.5, 0.5, 0.0], [0.0, 0.3, 0.0], [0.001, 0.6, 0.3], [0.71, 0.71, 0.0], [0.3, 0.0, 0.01]])
    facing = np.array([[0, 0, 1.0], [0, 0, 1.0], [1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    for k, max_radius in ((25, np.inf), (200, np.inf), (60, 0.05)):
        q, i, d2, rank, radius2 = tree.nearest(queries, k, facing, max_radius)
        for j in range(len(queries)):
            faces = np.flatnonzero(tree.sorted_normals @ facing[j] > 0)
            dist2 = np.sum((tree.sorted_points[faces] - queries[j]) ** 2, axis=1)
            order = np.argsort(dist2, kind="stable")
            want = order[dist2[order] <= max_radius ** 2][:k]
            mine = q == j
            np.testing.assert_allclose(d2[mine], dist2[want], rtol=1e-12)
            np.testing.assert_array_equal(rank[mine], np.arange(len(want)))
            assert set(i[mine]) == set(faces[want]) or len(set(dist2[want])) < len(want)
            expected = dist2[want[-1]] if len(want) == k else max_radius ** 2
            if np.isfinite(expected):
                assert radius2[j] == pytest.approx(expected, rel=1e-12)
    # The strip's 40 points are all the -y facing ones: a k of 60 finds them all.
    q, i, d2, rank, radius2 = tree.nearest(queries[4:], 60, facing[4:])
    assert len(q) == 40


def test_cut_with_threshold_zero_is_the_full_photon_estimate():
    """Threshold 0 accepts no approximation, so every lookup is the exact k-nearest estimate.
    Looser thresholds need a tenth of the exact estimates and, blending nodes, are no noisier
    than the exact estimate against the true irradiance (direct 1 / d^2 of the point light plus
    the uniform first bounce).  Measured: exact 15.5% RMS (k = 50); cut 6.2% at threshold 0.05
    (1166 exact estimates), 3.9% at 0.3 (137), against 18027 at threshold 0."""
    tracer, points, normals, lights, albedo, area, rng = sphere_case(rho=0.5)
    emission = photons.emit_photons(lights, None, 40_000, rng, (tracer.vertices.min(0), tracer.vertices.max(0)))
    stored = photons.trace_photons(tracer, emission.origins, emission.directions, emission.flux, albedo, 1, rng,
                                   store_from=0)
    queries, query_normals = points[::3], normals[::3]
    to_light = lights[0].position - queries
    d = np.linalg.norm(to_light, axis=1)
    truth = 100.0 * np.einsum("ij,ij->i", to_light, query_normals) / d / (4 * np.pi * d ** 2) + 0.5 * 100.0 / area
    estimate = PhotonEstimate(stored.positions, stored.normals, stored.flux, k=50)
    exact, _ = estimate.irradiance(queries, query_normals)
    exact_error = np.sqrt(np.mean((exact[:, 0] / truth - 1) ** 2))
    estimate.estimates = 0
    value, used_exact = IlluminationCut(estimate, 0.0).irradiance(queries, query_normals)
    assert used_exact.all()
    np.testing.assert_array_equal(value, exact)
    everywhere = estimate.estimates
    for threshold in (0.05, 0.3):
        estimate.estimates = 0
        value, used_exact = IlluminationCut(estimate, threshold).irradiance(queries, query_normals)
        assert estimate.estimates < everywhere / 10
        assert np.sqrt(np.mean((value[:, 0] / truth - 1) ** 2)) < exact_error


def test_error_falls_as_photons_and_gather_rays_grow():
    """Inside the sphere (2 bounces: the hits' direct light by shadow rays, their first bounce
    from photons), the RMS error against the closed form drops as photons and gather rays grow.
    Measured over two seeds: 7.5-7.8% (3k photons, 8 rays), 2.7-2.9% (20k, 32), 1.6-2.2% (100k, 96)."""
    tracer, points, normals, lights, albedo, area, rng = sphere_case(rho=0.5)
    expected = sphere_closed_form(100.0, area, 0.5, 2)
    errors = []
    for count, rays in ((3_000, 8), (100_000, 96)):
        value, _ = indirect.indirect_light(tracer, points, normals, normals, lights, None, albedo,
                                           dict(FAST, bounces=2, photons=count, gather_rays=rays), rng)
        errors.append(np.sqrt(np.mean((value / expected - 1) ** 2)))
    assert errors[1] < 0.5 * errors[0]
    assert errors[1] < 0.03


@pytest.mark.parametrize("rho", [0.0, 1.0])
def test_albedo_zero_and_one_stay_bounded_by_the_bounce_limit(rho):
    """Albedo 0: no indirect light at all.  Albedo 1 in a closed emissive room: each bounce adds
    Le, so N bounces give exactly N Le (the limit of Le rho (1 - rho^N) / (1 - rho)), finite."""
    tracer, points, normals, emitters, albedo, rng = room_case(rho, cells=3, per_triangle=20)
    value, _ = indirect.indirect_light(tracer, points, normals, normals, [], emitters, albedo,
                                       dict(FAST, bounces=3), rng)
    assert np.all(np.isfinite(value)) and np.all(value >= 0)
    if rho == 0:
        assert np.all(value == 0)
    else:
        assert value.mean() == pytest.approx(3.0, rel=0.03)  # measured within 1.2% over 4 seeds
        assert value.max() < 4.0


def test_one_photon_and_regions_no_photon_reaches_are_finite_and_dark():
    """One photon gives a finite, non-negative (and noisy) answer; a sealed, unlit second room
    that no photon enters stays exactly black."""
    va, fa = box_room(size=(2.0, 2.0, 2.0), cells=2)
    vb, fb = box_room(size=(2.0, 2.0, 2.0), cells=2, origin=(6.0, 0.0, 0.0))
    v, f = np.concatenate([va, vb]), np.concatenate([fa, fb + len(va)])
    tracer = Tracer(v, f)
    rng = np.random.default_rng(4)
    pa, na, _ = surface_points(va, fa, 30, rng, inside=[1, 1, 1])
    pb, nb, _ = surface_points(vb, fb, 30, rng, inside=[7, 1, 1])
    points, normals = np.concatenate([pa, pb]), np.concatenate([na, nb])
    albedo = np.full((len(f), 3), 0.7)
    lights = [point_light(50.0, [1.0, 1.2, 0.8])]
    for count in (1, 50_000):
        value, stats = indirect.indirect_light(tracer, points, normals, normals, lights, None, albedo,
                                               dict(FAST, bounces=3, photons=count), rng)
        assert stats["photons emitted"] == count
        assert np.all(np.isfinite(value)) and np.all(value >= 0)
        assert np.all(value[len(pa):] == 0)
    assert value[:len(pa)].min() > 0


@pytest.mark.parametrize("radius", [5e-4, 5e3])
def test_scenes_a_millimetre_and_ten_kilometres_across_give_the_same_closed_form(radius):
    """The sphere at 1 mm and 10 km diameter: E scales as 1 / R^2 and the relative error stays
    what it is at 2 m (offsets, kd-tree boxes and radii scale with the scene)."""
    tracer, points, normals, lights, albedo, area, rng = sphere_case(radius=radius, rho=0.5)
    value, _ = indirect.indirect_light(tracer, points, normals, normals, lights, None, albedo,
                                       dict(FAST, bounces=3), rng)
    expected = sphere_closed_form(100.0, area, 0.5, 3)
    assert np.all(np.isfinite(value))
    assert value[:, 0].mean() == pytest.approx(expected, rel=0.03)
    assert np.abs(value / expected - 1).max() < 0.1


def test_coincident_texels_and_zero_normals_are_finite_and_consistent():
    """Texels stacked on the same point get the same value; texels with zero shading and
    geometric normals fall back to a default normal and stay finite and non-negative."""
    tracer, points, normals, lights, albedo, area, rng = sphere_case(rho=0.5, per_triangle=2)
    stacked = np.repeat(points[:200], 5, axis=0)
    stacked_normals = np.repeat(normals[:200], 5, axis=0)
    broken = np.zeros((50, 3))
    all_points = np.concatenate([points, stacked, points[:50]])
    all_normals = np.concatenate([normals, stacked_normals, broken])
    value, _ = indirect.indirect_light(tracer, all_points, all_normals, all_normals, lights, None, albedo,
                                       dict(FAST, bounces=2), rng)
    assert np.all(np.isfinite(value)) and np.all(value >= 0)
    same = value[len(points):len(points) + 1000].reshape(200, 5, 3)
    np.testing.assert_allclose(same, same[:, :1].repeat(5, axis=1), rtol=1e-6)


def test_bounces_zero_traces_nothing():
    tracer, points, normals, lights, albedo, area, rng = sphere_case(per_triangle=1)
    before = tracer.ray_count
    value, stats = indirect.indirect_light(tracer, points, normals, normals, lights, None, albedo,
                                           dict(FAST, bounces=0), rng)
    assert tracer.ray_count == before and stats["photons emitted"] == 0
    assert np.all(value == 0)


def test_converged_neighbourhoods_get_no_further_gather_rays():
    """In the sphere every cluster's neighbours agree, so the coarse level gathers nearly
    alone: the refinement only fills a texel or two that no coarse record reaches (0-4 of
    5,120 over seeds 0-3, at one to three k-means steps), at most a cluster each.  In a room
    lit by a point light near a wall it gathers again for part of the texels."""
    tracer, points, normals, lights, albedo, area, rng = sphere_case(rho=0.5)
    _, stats = indirect.indirect_light(tracer, points, normals, normals, lights, None, albedo,
                                       dict(FAST, bounces=2, refine_levels=2), rng)
    assert stats["refined texels"][0] <= 0.002 * len(points)
    assert sum(stats["clusters"][1:]) <= stats["refined texels"][0]
    assert stats["gather rays"][0] <= stats["clusters"][0] * FAST["gather_rays"]

    v, f = box_room(cells=6)
    tracer = Tracer(v, f)
    points, normals, _ = surface_points(v, f, 12, rng, inside=[2.0, 1.5, 1.25])
    light = [point_light(200.0, [0.15, 1.5, 1.0])]
    _, stats = indirect.indirect_light(tracer, points, normals, normals, light, None, np.full((len(f), 3), 0.6),
                                       dict(FAST, bounces=2, refine_levels=2), rng)
    assert 0 < stats["refined texels"][0] < 0.5 * len(points)
    assert len(stats["gather rays"]) >= 2


def test_interpolation_never_crosses_a_wall():
    """Two rooms side by side, their walls 2 cm apart: records gathered in the lit room never
    reach texels of the dark one, however close (visibility-checked Ward interpolation)."""
    va, fa = box_room(size=(2.0, 2.0, 2.0), cells=4)
    vb, fb = box_room(size=(2.0, 2.0, 2.0), cells=4, origin=(2.02, 0.0, 0.0))
    v, f = np.concatenate([va, vb]), np.concatenate([fa, fb + len(va)])
    tracer = Tracer(v, f)
    rng = np.random.default_rng(6)
    floor = (v[f][:, :, 2] == 0).all(axis=1)
    points, normals, _ = surface_points(v, f[floor], 40, rng, inside=None)
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))

    def radiance_at(y, ny, prim, mu):
        return np.where(y[:, :1] < 2.01, 1.0, 0.0) * np.ones((1, 3))

    value, stats = gather.irradiance_cache(gather.GatherScene(tracer, points, normals, normals),
                                           gather.ArrivingLight(radiance_at), rng,
                                           gather.CacheSettings(clusters=60, rays=32, accuracy=0.5))
    lit = points[:, 0] < 2.01
    assert np.all(value[~lit] == 0)
    assert value[lit].min() > 0.5


def test_plane_fit_removes_much_of_the_blend_bias_beside_a_glowing_wall(monkeypatch):
    """A floor 2 m square, 0.25 m from a glowing wall 2 m wide and 1 m high along one edge:
    each texel's E / pi is Le x the wall's projected solid angle / pi (Lambert's edge sum,
    which test_direct checks against Howell's form factors), and it falls 20-fold across the
    floor.  At 100 clusters of 4,096 rays, the blend's error is its interpolation (16,384 rays
    change it by 0.1%).  The records' weighted mean is biased wherever they lie to one side
    of a texel: RMS error 9.1% of the mean E here (seeds 4 and 5); the plane through them
    takes it to 5.6% (2.5% -> 1.1% beyond 0.25 m of the floor's near edge)."""
    wall = np.array([[0.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 2.0, 1.0], [0.0, 0.0, 1.0]])
    floor = np.array([[0.25, 0.0, 0.0], [2.25, 0.0, 0.0], [2.25, 2.0, 0.0], [0.25, 2.0, 0.0]])
    tracer = Tracer(np.concatenate([wall, floor]), np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]))
    g = (np.arange(40) + 0.5) / 40 * 2.0
    x, y = np.meshgrid(g + 0.25, g, indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    le = 3.0
    expected = le * direct.projected_solid_angle(points, normals, wall[None])[:, 0] / np.pi

    def radiance_at(y, ny, prim, mu):
        return np.where(prim[:, None] < 2, le, 0.0) * np.ones((1, 3))

    def error():
        value, _ = gather.irradiance_cache(gather.GatherScene(tracer, points, normals, normals),
                                           gather.ArrivingLight(radiance_at), np.random.default_rng(4),
                                           gather.CacheSettings(clusters=100, rays=4096, accuracy=0.5, levels=0))
        assert np.isfinite(value).all() and value.min() >= 0.0
        assert np.allclose(value, value[:, :1])
        return float(np.sqrt(np.mean((value[:, 0] - expected) ** 2)) / expected.mean())

    fitted = error()
    monkeypatch.setattr(gather, "RIDGE", 1e12)  # no tilt: the records' weighted mean
    mean = error()
    assert mean > 0.07
    assert fitted < 0.7 * mean


def test_floor_under_a_closed_box_stays_dark():
    """A lidded box without a bottom stands on the lit floor of a room (the Cornell box's
    blocks): no light reaches the floor under it or its inner faces.  Photon estimates and cut
    nodes outside must not reach in, though the box's far walls face the same way as the
    outer faces of its near walls, and the floor under it is the floor outside's plane.
    Before cut nodes kept to their own plane (and a lookup no node reaches read 0, not the k
    nearest photons beyond the walls): 6.7% of the floor outside here, 52% in the Cornell box.
    Measured 0; asserted 1%."""
    vr, fr = box_room(size=(4.0, 3.0, 2.5), cells=6)
    vb, fb = box_room(size=(0.6, 0.6, 0.8), cells=2, origin=(1.7, 1.2, 0.0))
    lidded = ~(vb[fb][:, :, 2] == 0).all(axis=1)  # no bottom: it stands on the room's floor
    v, f = np.concatenate([vr, vb]), np.concatenate([fr, fb[lidded] + len(vr)])
    tracer = Tracer(v, f)
    rng = np.random.default_rng(7)
    floor = (vr[fr][:, :, 2] == 0).all(axis=1)
    points, _, _ = surface_points(vr, fr[floor], 60, rng)
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    under = np.all((points[:, :2] > [1.72, 1.22]) & (points[:, :2] < [2.28, 1.78]), axis=1)
    near = np.all((points[:, :2] > [1.2, 0.7]) & (points[:, :2] < [2.8, 2.3]), axis=1) & ~np.all(
        (points[:, :2] > [1.68, 1.18]) & (points[:, :2] < [2.32, 1.82]), axis=1)
    albedo = np.full((len(f), 3), 0.7)
    value, _ = indirect.indirect_light(tracer, points, normals, normals, [point_light(200.0, [1.0, 0.8, 2.2])],
                                       None, albedo, dict(FAST, bounces=2), rng)
    assert under.sum() > 30 and value[near, 0].mean() > 0
    assert value[under, 0].mean() < 0.01 * value[near, 0].mean()


def test_lookups_at_the_foot_of_a_wall_read_the_wall_not_the_floor():
    """A floor holding 16x the photon density of the wall standing on it (stratified photons,
    uniform flux): next to the crease most cut nodes are the floor's, which faces the other
    way, and the photon tree's split planes run along the floor, so a lookup's home cell can
    lie far from it.  A lookup blends the nodes nearest its home node that face its way, and
    its home node's full neighbour list where none of them reaches it: the wall's foot reads
    the wall's irradiance (E = photons x flux / area), the floor beside it the floor's, and
    none reads 0.  Measured: wall +1.0%, floor -2.2% (-2.2% mid-floor too); asserted 5%.
    Without the full-list retry, lookups on the floor read 0."""
    rng = np.random.default_rng(11)

    def grid(n):  # n x n jittered-stratified points on the unit square
        u, w = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")
        return np.stack([u.ravel(), w.ravel()], 1) + (rng.random((n * n, 2)) - 0.5) / n

    floor, wall, flux = grid(400), grid(100), 1e-3
    positions = np.concatenate([np.column_stack([floor, np.zeros(len(floor))]),
                                np.column_stack([np.zeros(len(wall)), wall])])
    normals = np.concatenate([np.tile([0.0, 0.0, 1.0], (len(floor), 1)), np.tile([1.0, 0.0, 0.0], (len(wall), 1))])
    cut = IlluminationCut(PhotonEstimate(positions, normals, np.full((len(positions), 3), flux), k=50), 0.2)
    along, height = rng.uniform(0.2, 0.8, 500), rng.uniform(0.005, 0.05, 500)
    on_wall, _ = cut.irradiance(np.column_stack([np.zeros(500), along, height]), np.tile([1.0, 0.0, 0.0], (500, 1)))
    on_floor, _ = cut.irradiance(np.column_stack([height, along, np.zeros(500)]), np.tile([0.0, 0.0, 1.0], (500, 1)))
    assert on_wall.min() > 0 and on_floor.min() > 0
    assert abs(on_wall[:, 0].mean() / (len(wall) * flux) - 1) < 0.05
    assert abs(on_floor[:, 0].mean() / (len(floor) * flux) - 1) < 0.05


def test_gather_hits_read_the_lightmap_bilinearly_on_its_baked_side_only():
    """LightmapLookup: a page holding a linear ramp E / pi = a + b u + c v (bilinear interpolation
    is exact for it) is read back at points of a baked triangle as pi x the ramp at their UV;
    the triangle's other side, an unbaked triangle, a page with no covered texel and texels
    across an edge (a shadow's: 0 beside 1) read nothing (the hit traces shadow rays or looks
    up the cut); with two fields, each is read and tested on its own."""
    from kernels.lightmap import LightmapLookup

    v = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [5, 0, 0], [6, 0, 0], [5, 1, 0]], float)
    tracer = Tracer(v, np.array([[0, 1, 2], [3, 4, 5]]))
    width = height = 16
    uv = np.array([[[1.0, 1.0], [15.0, 1.0], [1.0, 15.0]], [[0, 0], [0, 0], [0, 0]]])
    x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    ramp = 0.2 + 0.03 * x + 0.05 * y
    page = np.repeat(ramp[..., None], 3, axis=2).astype(np.float32)
    lookup = LightmapLookup(tracer, np.array([0, -1]), uv, np.array([1.0, 1.0]), [page], [np.ones((16, 16), bool)])
    rng = np.random.default_rng(3)
    b = rng.random((200, 2)) * 0.5
    points = np.column_stack([2 * b, np.zeros(200)])
    up = np.tile([0.0, 0.0, 1.0], (200, 1))
    e, ok = lookup.irradiance(points, up, np.zeros(200, np.int64))
    at = uv[0, 0] + b[:, :1] * (uv[0, 1] - uv[0, 0]) + b[:, 1:] * (uv[0, 2] - uv[0, 0])
    assert ok.all()
    np.testing.assert_allclose(e[:, 1], np.pi * (0.2 + 0.03 * at[:, 0] + 0.05 * at[:, 1]), rtol=1e-5)
    _, ok = lookup.irradiance(points, -up, np.zeros(200, np.int64))
    assert not ok.any()
    _, ok = lookup.irradiance(points + [5, 0, 0], up, np.ones(200, np.int64))
    assert not ok.any()
    dark = LightmapLookup(tracer, np.array([0, -1]), uv, np.array([1.0, 1.0]), [page], [np.zeros((16, 16), bool)])
    assert not dark.irradiance(points, up, np.zeros(200, np.int64))[1].any()
    edge = np.repeat((x > 8)[..., None], 3, axis=2).astype(np.float32)
    shadowed = LightmapLookup(tracer, np.array([0, -1]), uv, np.array([1.0, 1.0]), [edge], [np.ones((16, 16), bool)])
    e, ok = shadowed.irradiance(points, up, np.zeros(200, np.int64))
    across = np.abs(at[:, 0] - 8) < 0.5  # its two nearest texel columns, 7 and 8, straddle the edge
    assert across.any() and not ok[across].any() and ok[~across].all()
    np.testing.assert_array_equal(e[ok, 0], np.pi * (at[ok, 0] > 8))
    # Two fields (the direct light, the cut's light at the texels) are read and tested apart:
    # the ramp's field reads everywhere, the edge's only away from the edge.
    both = LightmapLookup(tracer, np.array([0, -1]), uv, np.array([1.0, 1.0]), [np.concatenate([page, edge], axis=2)],
                          [np.ones((16, 16), bool)])
    (e_ramp, ok_ramp), (e_edge, ok_edge) = both.read(points, up, np.zeros(200, np.int64))
    assert ok_ramp.all()
    np.testing.assert_array_equal(ok_edge, ok)
    np.testing.assert_allclose(e_ramp[:, 1], np.pi * (0.2 + 0.03 * at[:, 0] + 0.05 * at[:, 1]), rtol=1e-5)
    np.testing.assert_array_equal(e_edge[ok], e[ok])
    # Untested, a field reads across the edge too (the earlier bounces of the lightmap passes).
    _, (e_loose, ok_loose) = both.read(points, up, np.zeros(200, np.int64), tested=(True, False))
    assert ok_loose.all()
    np.testing.assert_array_equal(e_loose[ok], e[ok])
    assert np.all((e_loose[across, 0] >= 0) & (e_loose[across, 0] <= np.pi))
