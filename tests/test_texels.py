"""Texel coverage and sample placement (kernels only)."""

import numpy as np

from kernels import post, texels
from kernels.raytrace import Tracer


def wall_box(x0=-0.15, x1=0.15):
    v = np.array([[x, y, z] for x in (x0, x1) for y in (-4, 4) for z in (0, 3)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return Tracer(v, f)


def test_sample_points_under_a_wall_move_out_in_front_of_its_faces():
    tracer = wall_box()
    points = np.array([[0.08, 0, 0], [-0.08, 0, 0], [2.0, 0, 0]])
    up = np.tile([0, 0, 1.0], (3, 1))
    moved_points, valid, moved, _ = texels.fix_leaks(tracer, points, up, up, np.full(3, 1 / 6),
                                                  np.random.default_rng(0))
    assert moved.tolist() == [True, True, False] and valid.all()
    assert moved_points[0, 0] > 0.15 and moved_points[1, 0] < -0.15  # just outside each face
    assert np.all(np.abs(np.abs(moved_points[:2, 0]) - 0.15) < 0.01)
    np.testing.assert_array_equal(moved_points[2], points[2])


def test_conservative_coverage_gives_every_touched_texel_one_triangle():
    # Two triangles of a quad covering texels 1.3..6.7 in x and y on an 8x8 page.
    quad = np.array([[[1.3, 1.3], [6.7, 1.3], [6.7, 6.7]], [[1.3, 1.3], [6.7, 6.7], [1.3, 6.7]]])
    cover = texels.rasterize(quad, 8, 8)
    xs, ys = cover.texel % 8, cover.texel // 8
    # Texels 1..6 touch the quad; each appears once, centres inside are marked inside.
    assert set(zip(xs.tolist(), ys.tolist())) == {(x, y) for x in range(1, 7) for y in range(1, 7)}
    assert len(np.unique(cover.texel)) == len(cover.texel)
    assert np.all(cover.bary >= 0) and np.allclose(cover.bary.sum(axis=1), 1)
    # Centres 1.5..6.5 all lie inside 1.3..6.7: every texel here is covered at its centre.
    assert cover.inside.sum() == 36


def test_dilation_fills_gutters_from_covered_neighbours_only():
    image = np.zeros((5, 5, 1), np.float32)
    mask = np.zeros((5, 5), bool)
    image[2, 2], mask[2, 2] = 3.0, True
    filled, grown = post.dilate(image, mask, 1)
    assert grown.sum() == 9 and np.all(filled[1:4, 1:4] == 3.0) and filled[0, 0] == 0


def test_seam_stitching_makes_both_sides_agree():
    image = np.zeros((8, 8, 1), np.float32)
    image[:, :4] = 1.0
    image[:, 4:] = 3.0
    a = np.stack([np.full(20, 1.5), np.linspace(1, 7, 20)], axis=1)
    b = np.stack([np.full(20, 6.5), np.linspace(1, 7, 20)], axis=1)
    out = post.stitch_seams(image, a, b, iterations=64)
    ia, wa = post._bilinear_footprint(a, 8, 8)
    ib, wb = post._bilinear_footprint(b, 8, 8)
    flat = out.reshape(-1)
    va, vb = (wa * flat[ia]).sum(1), (wb * flat[ib]).sum(1)
    assert np.max(np.abs(va - vb)) < 1e-3 and abs(va.mean() - 2.0) < 0.1


def test_footprint_samples_stay_inside_their_triangle_and_average_the_covered_square():
    """A texel whose footprint square (FOOTPRINT_WIDTH texels across its centre) straddles its
    triangle's edge keeps every sample inside the triangle and averages over the covered
    part: a right triangle x + y < 4.1 texels; the texel at (1, 2) has its square
    [1.25, 1.75] x [2.25, 2.75] cut by the diagonal, so the samples' mean position is the
    centroid of the square below the line.  The samples that fell outside take the positions
    of inside ones (each inside position used once or twice), so no ray is lost."""
    tri = np.array([[[0.0, 0.0], [4.1, 0.0], [0.0, 4.1]]], np.float32)
    world = np.array([[[0, 0, 0], [4.1, 0, 0], [0, 4.1, 0]]], float)  # one metre per texel
    cover = texels.rasterize(tri, 8, 8)
    footprint = texels.texel_footprint(tri, world, cover)
    k = int(np.flatnonzero(cover.texel == 2 * 8 + 1)[0])
    points = np.einsum("nk,nkc->nc", cover.bary.astype(np.float64), world[cover.triangle])
    g = np.arange(64) + 0.5
    u = np.stack(np.meshgrid(g / 64, g / 64), axis=-1).reshape(-1, 1, 2).astype(np.float32)
    p = footprint.sample(slice(k, k + 1), points[k:k + 1].astype(np.float32), u)[:, 0].astype(np.float64)
    assert np.all(p[:, 0] + p[:, 1] <= 4.1 + 1e-4)
    # The square's part below x + y = 4.1: the square minus a corner triangle of legs 0.4.
    x, y = np.meshgrid(1.25 + 0.5 * g / 64, 2.25 + 0.5 * g / 64)
    below = x + y < 4.1
    np.testing.assert_allclose(p.mean(axis=0)[:2], [x[below].mean(), y[below].mean()], atol=2e-3)
    positions_used, uses = np.unique(np.round(p[:, :2], 5), axis=0, return_counts=True)
    assert len(positions_used) == below.sum() and set(uses) == {1, 2}


def test_an_xatlas_atlas_outlives_its_unwrap_until_its_workers_have_settled(monkeypatch):
    """xatlas's destructor can hang when it runs while a worker thread is on its way to sleep
    (kernels/atlas.py): an atlas is kept for ATLAS_SETTLE_SECONDS after its unwrap and
    destroyed at the first unwrap after that, not at the end of its own.  The clock is the
    test's, so a busy machine cannot stretch "at once"."""
    import gc
    import weakref

    from kernels import atlas

    class Stand:  # stands for an xatlas.Atlas: only its lifetime matters here
        pass

    clock = [1000.0]
    monkeypatch.setattr(atlas.time, "monotonic", lambda: clock[0])
    first = Stand()
    gone = weakref.ref(first)
    atlas._retire(first)
    del first
    gc.collect()
    assert gone() is not None  # kept: its workers may still be going to sleep
    clock[0] += atlas.ATLAS_SETTLE_SECONDS * 0.5
    atlas._retire(Stand())
    assert gone() is not None  # a second unwrap soon after keeps it too
    clock[0] += atlas.ATLAS_SETTLE_SECONDS * 1.2
    atlas._retire(Stand())
    gc.collect()
    assert gone() is None  # settled, then destroyed by the next unwrap
    chart = atlas._xatlas_unwrap(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float),
                                 np.array([[0, 1, 2], [0, 2, 3]]), 10.0, 1)
    assert chart.uv.shape == (2, 3, 2) and np.isfinite(chart.uv).all()


def _cube(flat: bool):
    """A unit cube of 8 shared vertices, 12 triangles, every face its own UV chart on a 4 x 3
    grid of 10-texel cells: every edge is a UV seam.  Corner normals are the faces' (flat)
    or the vertices' directions from the centre (smooth)."""
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris, uv, normals = [], [], []
    cell = np.array([[1, 1], [9, 1], [9, 9], [1, 9]], float)
    for k, q in enumerate(quads):
        origin = np.array([10 * (k % 4), 10 * (k // 4)], float)
        face = np.cross(v[q[1]] - v[q[0]], v[q[2]] - v[q[0]])
        for c in ((0, 1, 2), (0, 2, 3)):
            tris.append([q[i] for i in c])
            uv.append(origin + cell[list(c)])
            normals.append([face if flat else v[q[i]] - 0.5 for i in c])
    normals = np.array(normals)
    return np.array(tris), np.array(uv), normals / np.linalg.norm(normals, axis=2, keepdims=True)


def test_seams_across_hard_edges_are_not_welded_and_smooth_ones_are():
    """A flat-shaded cube's faces meet at hard edges: each keeps its own light, so no seam
    point is made there (only the quads' diagonals, which lie inside one chart, would be
    smooth, and they are no seams).  The same cube shaded smooth welds all 12 edges."""
    tris, uv, flat = _cube(True)
    a, _ = post.seam_points(tris, uv, flat)
    assert len(a) == 0
    _, _, smooth = _cube(False)
    a, b = post.seam_points(tris, uv, smooth)
    assert len(a) == 12 * 16  # 8 texels along each edge, 2 points a texel
    assert np.linalg.norm(a - b, axis=1).min() >= 2.0  # the two sides of each lie in other cells
    a_all, _ = post.seam_points(tris, uv)  # without normals every seam is welded, as before
    assert len(a_all) == len(a)


def test_a_box_lit_from_above_keeps_its_top_face_light_out_to_the_rim():
    """Sun of strength S straight down on a flat-shaded box of shared vertices: the top
    face stores S / pi everywhere, its rim included, and the sides (edge-on to the sun)
    store nothing.  Bilinear reads just inside the top face's edges get S / pi: nothing
    of the dark sides is welded into it."""
    from kernels import lightmap
    from kernels.scene import BakeSettings, LightSnapshot, MeshSnapshot

    tris, _, normals = _cube(True)
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * 2.0
    t = len(tris)
    box = MeshSnapshot("Box", v, tris.astype(np.int32), normals.astype(np.float32),
                       np.full((t, 3), 0.8, np.float32), np.zeros((t, 3), np.float32))
    settings = BakeSettings.preset("draft", texel_density=8.0, bounces=0, sun_shadows="rays")
    layout = lightmap.layout([box], settings)
    box.lightmap_uv, box.page = layout.uv[0], layout.page[0]
    sun = LightSnapshot("Sun", "SUN", np.full(3, 3.0), direction=np.array([0.0, 0.0, -1.0]))
    result = lightmap.bake([box], [sun], settings, layout.pages)
    page = result.pages[0][..., 0]
    height, width = page.shape
    top = np.flatnonzero(normals[:, 0, 2] > 0.5)
    # Points 0.1 texel inside every edge of the top face, along its whole length.
    corners = box.lightmap_uv[top] * np.array([width, height])
    centroid = corners.reshape(-1, 2).mean(axis=0)
    s = np.linspace(0.02, 0.98, 40)[:, None]
    points = []
    for tri in corners:
        for i in range(3):
            p, q = tri[i], tri[(i + 1) % 3]
            edge = p + (q - p) * s
            points.append(edge + 0.1 * (centroid - edge) / np.linalg.norm(centroid - edge, axis=1, keepdims=True))
    index, weight = post._bilinear_footprint(np.concatenate(points), width, height)
    read = (page.reshape(-1)[index] * weight).sum(axis=1)
    assert np.allclose(read, 3.0 / np.pi, rtol=0.01), (read.min(), read.max())


def test_a_point_under_the_back_of_a_surface_just_above_it_is_capped():
    """A lamp quad 0.1 mm under a ceiling, both facing down: ceiling points above the lamp are
    capped (hidden: within 0.1 texel of the lamp's back), points beside it are not, and a
    ceiling 10 cm above the lamp (over half a texel of 12.5 cm) is not capped either."""
    def quad(z, half=0.5):
        v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]], float)
        return v, np.array([[0, 2, 1], [0, 3, 2]])  # wound to face down (-z)

    for gap, expect in ((1e-4, True), (0.1, False)):
        v, f = quad(3.0 - gap)
        tracer = Tracer(v, f)
        assert tracer.face_normals[0, 2] < 0
        points = np.array([[0.0, 0.0, 3.0], [0.2, -0.3, 3.0], [1.0, 0.0, 3.0]])
        down = np.tile([0.0, 0.0, -1.0], (3, 1))
        capped = texels.capped(tracer, points, down, np.full(3, 0.125))
        assert capped.tolist() == [expect, expect, False], (gap, capped)
