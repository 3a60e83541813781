"""Bounces 2..N from earlier gather passes over the lightmap (bounce source "auto") against a
closed form and against the photon map, through the whole bake."""

import bpy  # noqa: I001 (bmesh loads with bpy)
import bmesh
import numpy as np
import pytest

from scenes import box, diffuse_material, object_texels

RHO = 0.5


def inside_out_sphere(radius=2.0):
    """An icosphere (1,280 triangles) whose faces point inwards, of albedo RHO."""
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, radius=radius)
    ob = bpy.context.object
    bm = bmesh.new()
    bm.from_mesh(ob.data)
    bmesh.ops.reverse_faces(bm, faces=bm.faces)
    bm.to_mesh(ob.data)
    bm.free()
    ob.data.materials.append(diffuse_material("Sphere", (RHO, RHO, RHO)))
    return ob


def point_light(location, power=100.0):
    data = bpy.data.lights.new("point", "POINT")
    data.energy, data.shadow_soft_size = power, 0.0
    ob = bpy.data.objects.new("point", data)
    ob.location = location
    bpy.context.scene.collection.objects.link(ob)
    return ob


def bake(tmp_path, name, bounces, source="auto"):
    from bl_ext.user_default.zenith.addon import exr
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    folder = tmp_path / name
    report = BakeJob(bpy.context, "preview", str(folder), bounces=bounces,
                     overrides={"bounce_source": source}).run_blocking()
    return exr.read_exr(str(folder / "Scene_lightmap.1001.exr"))[..., :3], report


def test_sphere_bounces_from_lightmap_passes_are_rho_to_the_k_of_the_direct_flux(zenith, empty_scene, tmp_path):
    """Inside a sphere every form factor is dA / A, so bounce k adds rho^k of the direct light's
    area mean at every texel: with N = 3 bounces, E / pi = (rho + rho^2 + rho^3) x mean direct.
    The lightmap passes trace no photon; the photon map gives the same.  Measured: mean within
    0.13% (passes) and 0.01% (photons), texels within 3.9% and 4.6% (with the plane-fitted
    blend, 2c881b7); asserted 1% and 10%."""
    sphere = inside_out_sphere()
    point_light((0.6, -0.4, 0.5))
    empty_scene.zenith.texel_density = 8.0
    direct, _ = bake(tmp_path, "direct", 0)
    passes, report = bake(tmp_path, "passes", 3)
    photons, photon_report = bake(tmp_path, "photons", 3, "photons")
    height, width = direct.shape[:2]
    mask = object_texels([sphere], "Lightmap", width, height)
    expected = (RHO + RHO ** 2 + RHO ** 3) * direct[mask].mean()
    stats = report["indirect"]
    assert stats["bounce source"] == "lightmap passes" and stats["photons emitted"] == 0
    assert stats["lightmap passes"] == 2 and stats["lightmap pass lookups"] > 0
    assert photon_report["indirect"]["bounce source"] == "photons"
    assert photon_report["indirect"]["photons emitted"] > 0
    for image in (passes, photons):
        indirect = (image - direct)[mask]
        print(f"mean {indirect.mean() / expected - 1:+.4f}, worst {np.abs(indirect / expected - 1).max():.4f}")
        assert indirect.mean() == pytest.approx(expected, rel=0.01)
        assert np.abs(indirect / expected - 1).max() < 0.10


def test_a_reflector_without_a_lightmap_sends_the_bounces_back_to_photons(zenith, empty_scene, tmp_path):
    """A shadows-only caster reflects light but has no texels to read: its hits would lose
    their bounces, so the bake takes bounces 2..N from photons.  With one bounce neither is
    needed."""
    inside_out_sphere()
    blocker = box("Blocker", (0.5, 0.5, 0.5), (-0.5, 0.5, -0.5), material=diffuse_material("Blocker"))
    blocker.zenith.shadows_only = True
    point_light((0.6, -0.4, 0.5))
    empty_scene.zenith.texel_density = 4.0
    _, report = bake(tmp_path, "mixed", 3)
    assert report["indirect"]["bounce source"] == "photons" and report["indirect"]["photons emitted"] > 0
    _, report = bake(tmp_path, "one", 1)
    stats = report["indirect"]
    assert stats["bounce source"] == "none" and stats["photons emitted"] == 0 and stats["lightmap passes"] == 0
