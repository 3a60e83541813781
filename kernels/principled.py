"""The Principled BSDF's dielectric specular layer as a lightmap's bounces need it.

Blender's Principled BSDF (v2, Blender 4.0+) layers a GGX specular lobe over its diffuse base and
weights the base by 1 - E(mu_o), E the lobe's directional albedo towards the direction mu_o the
light leaves in (Cycles' closure_layering_weight).  A Diffuse Color bake sees the base from the
normal only, base (1 - E(1)); light leaving a hit obliquely is weaker than that, and a gather
that bounces the bake's colour at every angle bounces too much.

E is Cycles' layering albedo: (E1 + F_ms (1 - E1)) x F_avg(mu), with E1 the GGX lobe's albedo for
a Fresnel of 1 (height-correlated Smith, Heitz 2014), F_avg the Fresnel averaged over the lobe and
F_ms the multiple-scattering Fresnel of Kulla & Conty 2017 (Cycles' microfacet_ggx_preserve_energy).
Integrals are quadratures over visible normals (Heitz 2018) on a fixed stratified grid.
"""

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

NO_LAYER = (-1.0, 1.5)  # (roughness, IOR) of a triangle without a layer Zenith models
MU_STEPS = 32      # table entries over mu_o in (0, 1]
GRID = 48          # visible-normal samples per axis
ROUGHNESS_FLOOR = 1e-3


def fresnel_dielectric(cos_i, eta):
    """Unpolarised Fresnel reflectance of a dielectric interface of relative IOR ``eta`` > 1 at
    incidence cosines ``cos_i`` (Walter et al. 2007, eq. 22)."""
    c = np.abs(np.asarray(cos_i, np.float64))
    g2 = eta * eta - 1.0 + c * c
    g = np.sqrt(np.maximum(g2, 0.0))
    a = (g - c) / (g + c)
    b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
    return np.where(g2 > 0, 0.5 * a * a * (1.0 + b * b), 1.0)


def f0_from_ior(ior):
    """Reflectance at normal incidence of an interface of IOR ``ior``."""
    return ((ior - 1.0) / (ior + 1.0)) ** 2


def ior_from_f0(f0):
    """The IOR whose normal-incidence reflectance is ``f0`` (0 <= f0 < 1)."""
    s = np.sqrt(np.clip(f0, 0.0, 0.999999))
    return (1.0 + s) / (1.0 - s)


def layer_ior(ior: float, specular_ior_level: float) -> float:
    """The IOR the specular layer reflects with: Specular IOR Level 0.5 keeps the material's IOR,
    other levels scale its F0 by 2 x level (Blender's Principled BSDF)."""
    ior = max(float(ior), 1.0 + 1e-6)
    if abs(specular_ior_level - 0.5) < 1e-9:
        return ior
    return float(ior_from_f0(min(f0_from_ior(ior) * 2.0 * max(specular_ior_level, 0.0), 0.999)))


def _smith_lambda(mu, alpha):
    """GGX Smith Lambda for direction cosines ``mu`` (Heitz 2014, eq. 72)."""
    mu = np.clip(mu, 1e-6, 1.0)
    tan2 = (1.0 - mu * mu) / (mu * mu)
    return 0.5 * (np.sqrt(1.0 + alpha * alpha * tan2) - 1.0)


def _visible_normals(mu_o, alpha, u1, u2):
    """Visible normals (..., 3) of GGX for a view of cosine ``mu_o`` in the x-z plane, from
    uniform samples ``u1``, ``u2`` (Heitz 2018, listing 1)."""
    sin_o = np.sqrt(1.0 - mu_o * mu_o)
    v = np.array([alpha * sin_o, 0.0, mu_o])
    v /= np.linalg.norm(v)
    t1 = np.array([0.0, 1.0, 0.0])
    t2 = np.cross(v, t1)
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    p1, p2 = r * np.cos(phi), r * np.sin(phi)
    s = 0.5 * (1.0 + v[2])
    p2 = (1.0 - s) * np.sqrt(np.maximum(1.0 - p1 * p1, 0.0)) + s * p2
    p3 = np.sqrt(np.maximum(1.0 - p1 * p1 - p2 * p2, 0.0))
    n = p1[..., None] * t1 + p2[..., None] * t2 + p3[..., None] * v
    n = n * np.array([alpha, alpha, 1.0])
    n[..., 2] = np.maximum(n[..., 2], 1e-9)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _lobe_averages(mu_o, alpha, eta):
    """(E1, F_avg) of the GGX reflection lobe seen from ``mu_o``: its albedo with a Fresnel of 1,
    and the dielectric Fresnel averaged over it (0 where E1 is 0)."""
    u = (np.arange(GRID) + 0.5) / GRID
    u1, u2 = np.meshgrid(u, u, indexing="ij")
    o = np.array([np.sqrt(1.0 - mu_o * mu_o), 0.0, mu_o])
    h = _visible_normals(mu_o, alpha, u1.ravel(), u2.ravel())
    cos_oh = h @ o
    i = 2.0 * cos_oh[:, None] * h - o
    up = i[:, 2] > 0
    # With visible normals drawn, the lobe's estimator is G2 / G1(o).
    lam_o = _smith_lambda(mu_o, alpha)
    weight = np.where(up, (1.0 + lam_o) / (1.0 + lam_o + _smith_lambda(i[:, 2], alpha)), 0.0)
    e1 = weight.mean()
    f = fresnel_dielectric(cos_oh, eta)
    return e1, (weight * f).mean() / e1 if e1 > 0 else 0.0


def _cosine_average(values, mu):
    """2 x integral of values(mu) mu dmu over (0, 1], the midpoint rule on the table's grid."""
    return float(2.0 * np.mean(values * mu))


@lru_cache(maxsize=64)
def _table(roughness: float, eta: float) -> np.ndarray:
    """(MU_STEPS,) Cycles' layering albedo of the specular layer at the table's mu_o values."""
    alpha = max(roughness, ROUGHNESS_FLOOR) ** 2
    mu = mu_grid()
    e1, f_avg = np.array([_lobe_averages(m, alpha, eta) for m in mu]).T
    e1_avg = _cosine_average(e1, mu)
    f_ss = _cosine_average(fresnel_dielectric(mu, eta), mu)
    f_ms = f_ss * e1_avg / (1.0 - f_ss * (1.0 - e1_avg))
    return np.clip((e1 + f_ms * (1.0 - e1)) * f_avg, 0.0, 1.0)


def mu_grid() -> np.ndarray:
    """The mu_o values of the tables: midpoints of MU_STEPS equal steps of (0, 1]."""
    return (np.arange(MU_STEPS) + 0.5) / MU_STEPS


@dataclass(frozen=True)
class SpecularLayer:
    """A Principled BSDF's dielectric specular layer: roughness, IOR, Specular IOR Level, and
    ``weight`` the fraction of the surface it covers ((1 - Metallic) (1 - Transmission))."""

    roughness: float
    ior: float = 1.5
    specular_ior_level: float = 0.5
    weight: float = 1.0

    def albedo(self, mu_o) -> np.ndarray:
        """E(mu_o): the layer's directional albedo towards directions of cosine ``mu_o``."""
        table = _table(round(float(np.clip(self.roughness, 0.0, 1.0)), 4),
                       round(layer_ior(self.ior, self.specular_ior_level), 6))
        mu = np.clip(np.asarray(mu_o, np.float64), 0.0, 1.0)
        return np.interp(mu, mu_grid(), table)

    def albedo_average(self) -> float:
        """The cosine-weighted average of E over the hemisphere."""
        return _cosine_average(self.albedo(mu_grid()), mu_grid())


class Layers:
    """The specular layers of a ray scene's triangles, from (T, 2) float (roughness, IOR) per
    triangle (roughness < 0: no layer Zenith models there)."""

    def __init__(self, per_triangle):
        per_triangle = np.asarray(per_triangle, np.float64).reshape(-1, 2)
        on = per_triangle[:, 0] >= 0
        keys, inverse = np.unique(np.round(per_triangle[on], 4), axis=0, return_inverse=True)
        self.index = np.full(len(per_triangle), -1, np.int64)
        self.index[on] = inverse.ravel()
        self.layers = [SpecularLayer(float(r), float(ior)) for r, ior in keys]
        self.normal = np.array([layer.albedo(1.0) for layer in self.layers] + [0.0])
        self.average = np.array([layer.albedo_average() for layer in self.layers] + [0.0])

    @staticmethod
    def of(per_triangle) -> "Layers | None":
        """The layers, or None where no triangle has one."""
        if per_triangle is None or not np.any(np.asarray(per_triangle)[..., 0] >= 0):
            return None
        return Layers(per_triangle)

    def _scaled(self, albedo, layer, e):
        """albedo (H, 3) with its diffuse part base (1 - E(1)) made base (1 - e) (H,); the glossy
        part (E(1) of a white layer) stays."""
        e1 = self.normal[layer]
        diffuse = np.maximum(albedo - e1[:, None], 0.0)
        return albedo + diffuse * ((1.0 - e) / np.maximum(1.0 - e1, 1e-6) - 1.0)[:, None]

    def towards(self, albedo, prim, mu_o) -> np.ndarray:
        """(H, 3) the albedo the hits on triangles ``prim`` (H,) reflect with towards directions of
        cosine ``mu_o`` (H,), from their colour-bake albedo (H, 3) (diffuse + glossy seen from
        the normal)."""
        layer = self.index[prim]
        e = np.zeros(len(prim))
        for k in np.unique(layer[layer >= 0]):
            pick = layer == k
            e[pick] = self.layers[k].albedo(mu_o[pick])
        out = self._scaled(albedo, layer, e)
        return np.where((layer >= 0)[:, None], out, albedo)

    def averaged(self, albedo) -> np.ndarray:
        """(T, 3) the triangles' albedo (T, 3) averaged over the directions light leaves in
        (cosine-weighted), for photons, whose next direction is drawn from the cosine."""
        layer = self.index
        out = self._scaled(albedo, layer, self.average[layer])
        return np.where((layer >= 0)[:, None], out, albedo)
