"""bpy-free test geometry for kernel tests."""

import numpy as np

from kernels.raytrace import Tracer


def far_away_triangle():
    """A tracer whose only triangle no texel can see, so every ray escapes."""
    return Tracer(np.array([[1e3, 1e3, -1e3], [1e3 + 1, 1e3, -1e3], [1e3, 1e3 + 1, -1e3]]), np.array([[0, 1, 2]]))


def well(radius, depth, segments=256):
    """An open-topped cylinder wall, axis +Z, from z = 0 to depth (metres)."""
    angle = np.arange(segments) * (2.0 * np.pi / segments)
    ring = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    vertices = np.vstack([np.c_[ring, np.zeros(segments)], np.c_[ring, np.full(segments, depth)]])
    i = np.arange(segments)
    j = (i + 1) % segments
    return Tracer(vertices, np.vstack([np.c_[i, j, segments + j], np.c_[i, segments + j, segments + i]]))


def upper_hemisphere(n_mu=96, n_phi=192):
    """Directions (N, 3), solid-angle weights dw (N,) and cos(zenith) mu (N,) of the upper
    hemisphere: Gauss-Legendre in mu x mid-point phi (E = sum L mu dw)."""
    t, w = np.polynomial.legendre.leggauss(n_mu)
    mu, w_mu = 0.5 * (t + 1), 0.5 * w
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    m, p = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1 - m * m)
    dirs = np.stack([s * np.cos(p), s * np.sin(p), m], axis=-1).reshape(-1, 3)
    return dirs, (w_mu[:, None] * np.full(n_phi, 2 * np.pi / n_phi)[None, :]).reshape(-1), m.reshape(-1)
