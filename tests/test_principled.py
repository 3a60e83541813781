"""The Principled BSDF's specular layer (kernels.principled) against closed forms and Cycles."""

import bpy
import numpy as np
import pytest

from kernels import principled


def test_a_smooth_layer_reflects_the_fresnel_reflectance_of_its_ior():
    """With roughness near 0 the lobe is a mirror: E(mu) is the dielectric Fresnel at mu, whose
    normal-incidence value is ((n - 1) / (n + 1))^2."""
    mu = np.array([0.15, 0.3, 0.6, 1.0])
    layer = principled.SpecularLayer(roughness=0.0, ior=1.5)
    assert np.allclose(layer.albedo(mu), principled.fresnel_dielectric(mu, 1.5), rtol=0.02)
    assert abs(layer.albedo(1.0) - 0.04) < 1e-3


def test_the_specular_ior_level_scales_f0_by_twice_the_level():
    assert principled.layer_ior(1.5, 0.5) == 1.5
    assert abs(principled.f0_from_ior(principled.layer_ior(1.5, 0.25)) - 0.02) < 1e-9
    assert abs(principled.f0_from_ior(principled.layer_ior(1.5, 1.0)) - 0.08) < 1e-9


def test_layers_leave_the_normal_view_s_albedo_and_take_the_layer_s_grazing_share_from_the_diffuse():
    """Towards the normal a hit reflects what the colour bake saw (diffuse + glossy); obliquely its
    diffuse part base (1 - E(1)) becomes base (1 - E(mu)), less; photons bounce with the
    cosine-weighted average, between the two.  A triangle without a layer keeps its albedo."""
    layers = principled.Layers(np.array([[0.5, 1.5], [-1.0, 1.5]]))
    e1 = principled.SpecularLayer(0.5).albedo(1.0)
    albedo = np.array([[0.8 * (1 - e1) + e1] * 3, [0.5] * 3])
    prim = np.array([0, 0, 1])
    out = layers.towards(albedo[prim], prim, np.array([1.0, 0.1, 0.1]))
    assert np.allclose(out[0], albedo[0], atol=1e-4) and np.allclose(out[2], 0.5)
    grazing = 0.8 * (1 - principled.SpecularLayer(0.5).albedo(0.1)) + e1
    assert abs(out[1, 0] - grazing) < 1e-6 and out[1, 0] < out[0, 0]
    average = layers.averaged(albedo)
    assert out[1, 0] < average[0, 0] < out[0, 0] and average[1, 0] == 0.5


@pytest.mark.cycles
def test_the_layer_s_albedo_at_the_normal_is_cycles_glossy_colour(zenith, empty_scene):
    """Cycles' Glossy Color bake (seen from the normal) of Principled BSDFs of several roughnesses,
    IORs and Specular IOR Levels is the layer's E(1), within 1.3% (measured 0.1-0.9%)."""
    from scenes import cycles_diffuse_bake, plane

    cases = [(0.5, 1.5, 0.5), (0.2, 1.5, 0.5), (0.9, 1.5, 0.5), (0.5, 1.45, 0.25), (0.35, 1.6, 1.0)]
    for i, (roughness, ior, level) in enumerate(cases):
        mat = bpy.data.materials.new(f"Layer {i}")
        mat.use_nodes = True
        node = mat.node_tree.nodes["Principled BSDF"]
        node.inputs["Roughness"].default_value = roughness
        node.inputs["IOR"].default_value = ior
        node.inputs["Specular IOR Level"].default_value = level
        ob = plane(f"Plane {i}", (1, 1), (2.0 * i, 0, 0), material=mat)
        glossy = cycles_diffuse_bake([ob], "UVMap", 8, 8, samples=16, bake_type="GLOSSY_COLOR")[..., :3]
        expected = principled.SpecularLayer(roughness, principled.layer_ior(ior, level)).albedo(1.0)
        assert abs(glossy.mean() / expected - 1) < 0.013, (roughness, ior, level, glossy.mean(), expected)
