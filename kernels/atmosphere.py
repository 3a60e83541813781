"""Precomputed atmospheric scattering (Bruneton & Neyret 2008; Bruneton's 2017 reference code).

Tables (float64 while computed, float32 when cached), three colour channels (680, 550,
440 nm by default):
- optical depth tau(r, mu) to the top boundary; transmittance T = exp(-tau)
  (reference: ComputeTransmittanceToTopAtmosphereBoundary),
- single Rayleigh and Mie scattering without their phase functions ("reduced",
  ComputeSingleScattering) and the sum of multiple-scattering orders 2..N
  (ComputeScatteringDensity, ComputeMultipleScattering) over S(r, mu, mu_s, nu),
- indirect (sky) irradiance on a horizontal plane E(r, mu_s), orders 1..N
  (ComputeIndirectIrradiance); the direct sun is T_sun times the solar irradiance.
The order loop is the paper's precomputation algorithm (sec. 4): each order's density
uses the previous order's radiance and the ground light of the order before that.

r radius (m), mu = cos(view zenith), mu_s = cos(sun zenith), nu = cos(view-sun angle).
Coordinates follow the reference's distance-to-boundary mapping: x_r = rho / H with
rho = sqrt(r^2 - rb^2), H = sqrt(rt^2 - rb^2); mu through the distance d to the boundary
mapped linearly between its extremes, with separate halves for rays that hit the ground and
rays that do not (the horizon is the last node of both halves, so no lookup ever blends
ground and sky); mu_s through the ground-level distance to the top, clamped at mu_s_min.
Table nodes sit at x = i / (n - 1); lookups are multilinear in x.

What this implementation does differently from the reference, and why:
- it stores optical depth, not transmittance, and takes transmittance between two points
  as exp(-(tau_a - tau_b)): differences of a smooth quantity, not ratios of values that
  underflow along grazing rays (the reference's horizon stripe). Measured: across the
  horizon the radiance jumps only by the light beyond the tangent point, ~T to it;
- r^2 - rb^2 is computed as (r - rb)(r + rb) and boundary distances in their
  cancellation-free forms, all in float64;
- line integrals use Gauss-Legendre nodes, not the trapezoid: the reference's 50-sample
  trapezoid overestimates a ground viewer's Mie light by ~5%; here single scattering is
  within 0.2% of a brute-force integral on 'preview' tables, 1.6% on 'draft';
- the scattering density integrates incident light on a rule about the local vertical, like
  the reference's uniform theta x phi, but Gauss-Legendre in mu on each side of the horizon,
  where the incident light jumps from sky to ground (`_zenith_quadrature`). A rule centred on
  the sun, used before, cut the horizon through its sparse outer rings with the sun high and
  converged slowly (sky at sun 90 deg, 'preview' tables: 4.1% off on 16 x 32 nodes, 0.9% on
  48 x 96, against 64 x 128); this rule is within 0.1% there on 16 x 32 and 0.6% at any sun
  elevation, and the two rules' 64 x 128 results agree to 0.2%. Every phase row is
  renormalised to integrate to exactly 1 on the rule, and lobes sharper than g = 0.9 delta-M
  truncated in orders >= 2 only, so g -> 1 neither creates nor loses energy (ground sky
  irradiance changes by under 1% from g = 0.8 to 0.999);
- the ground irradiance integrates the sky on its own rule for the upper hemisphere
  (Gauss-Legendre in mu over [0, 1], mirror-symmetric in azimuth, `_hemisphere_quadrature`),
  so the table equals the integral of sky_radiance (on 'draft' tables under 0.1% with the
  sun overhead, 0.4% at any mu_s node); single scattering's phase terms are renormalised on
  that rule (_hemisphere_phase_integral), so a sharp Mie lobe keeps its irradiance;
- lookups interpolate geometrically in mu_s where both nodes are below the horizon
  (`_geometric_lerp`: the sky falls by six orders of magnitude there), linearly elsewhere;
  twilight ground irradiance on 'draft' and 'preview' tables was up to 2.7x too high between
  nodes, now within 15% (against a 128-node mu_s axis);
- the density is tabulated on its own uniform-mu grid and computed for all outgoing
  directions at once as a matrix product (a loop over mu_s only).

Precompute time on 2 shared CPU cores (Earth, 4 orders; bench/sky.py): 'draft' 0.7-1.3 s,
'preview' 9-10 s, 'production' (the reference's table sizes) 50-69 s; cache them with
precompute(cache_dir=...).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
from dataclasses import dataclass, field

import numpy as np

from .numerics import TINY

ALGORITHM_VERSION = 4  # bump when the tables change meaning, to invalidate caches
WAVELENGTHS_NM = (680.0, 550.0, 440.0)


def _rayleigh_earth(wavelengths_nm=WAVELENGTHS_NM):
    """1.24062e-6 / lambda^4 per metre, lambda in micrometres (reference demo)."""
    return tuple(1.24062e-6 / (w / 1000.0) ** 4 for w in wavelengths_nm)


@dataclass(frozen=True)
class AtmosphereParameters:
    """A planet's atmosphere. Lengths in metres, coefficients per metre, per channel (3,).

    Defaults: the 2017 reference demo's Earth (REFERENCES.md, "Atmosphere").
    solar_irradiance is the top-of-atmosphere spectral irradiance (W/m^2/nm, the
    reference's values at 680, 550, 440 nm); all radiances scale with it linearly.
    """

    bottom_radius: float = 6360e3
    top_radius: float = 6420e3
    wavelengths_nm: tuple = WAVELENGTHS_NM
    solar_irradiance: tuple = (1.474, 1.8504, 1.91198)
    sun_angular_radius: float = 0.004675
    rayleigh_scattering: tuple = _rayleigh_earth()
    rayleigh_scale_height: float = 8000.0
    mie_extinction: tuple = (4.44e-6, 4.44e-6, 4.44e-6)
    mie_single_scattering_albedo: tuple = (0.9, 0.9, 0.9)
    mie_scale_height: float = 1200.0
    mie_g: float = 0.8
    ozone_absorption: tuple = (0.650e-6, 1.881e-6, 0.085e-6)
    ozone_center: float = 25e3
    ozone_half_width: float = 15e3
    ground_albedo: tuple = (0.1, 0.1, 0.1)
    mu_s_min: float = float(np.cos(np.radians(102.0)))
    scattering_orders: int = 4

    @property
    def mie_scattering(self) -> np.ndarray:
        return np.asarray(self.mie_extinction) * np.asarray(self.mie_single_scattering_albedo)

    def key(self) -> str:
        """Stable hash of every parameter (and the algorithm version), for disk caches."""
        payload = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}
        payload["_algorithm"] = ALGORITHM_VERSION
        text = json.dumps(payload, sort_keys=True, default=float)
        return hashlib.sha256(text.encode()).hexdigest()[:20]


PRESETS: dict[str, AtmosphereParameters] = {
    "earth": AtmosphereParameters(),
    # Four times the aerosol, thicker layer. More orders matter: measured on 'draft' tables,
    # each order carries ~0.37x the blue of the one before; order 8 adds 0.06%.
    "hazy": AtmosphereParameters(mie_extinction=(1.776e-5,) * 3, mie_scale_height=1600.0, mie_g=0.76,
                                 scattering_orders=8),
    # Ten times the aerosol, absorbing (soot) and smaller forward lobe; order 8 adds 0.07%.
    "polluted": AtmosphereParameters(mie_extinction=(4.44e-5,) * 3, mie_single_scattering_albedo=(0.75,) * 3,
                                     mie_scale_height=1500.0, mie_g=0.7, scattering_orders=8),
    # Mars: thin CO2 (weak Rayleigh), red dust that absorbs blue, 11 km scale height.
    "mars": AtmosphereParameters(bottom_radius=3389.5e3, top_radius=3489.5e3,
                                 rayleigh_scattering=tuple(0.012 * s for s in _rayleigh_earth()),
                                 rayleigh_scale_height=11100.0,
                                 mie_extinction=(3.0e-5, 3.2e-5, 3.5e-5),
                                 mie_single_scattering_albedo=(0.97, 0.85, 0.60),
                                 mie_scale_height=11100.0, mie_g=0.65,
                                 ozone_absorption=(0.0, 0.0, 0.0), ground_albedo=(0.30, 0.17, 0.10),
                                 scattering_orders=6),
    # A small world whose scatterers favour green, with a sharp aerosol lobe.
    "alien": AtmosphereParameters(bottom_radius=2000e3, top_radius=2080e3,
                                  rayleigh_scattering=(4.0e-6, 2.4e-5, 6.0e-6), rayleigh_scale_height=10000.0,
                                  mie_extinction=(2.0e-6,) * 3, mie_g=0.9, ozone_absorption=(0.0, 0.0, 0.0),
                                  ground_albedo=(0.25, 0.2, 0.3), scattering_orders=5),
}


@dataclass(frozen=True)
class TableSizes:
    """Table resolutions and quadrature counts. scattering_mu is the total over both halves."""

    transmittance_r: int = 64
    transmittance_mu: int = 256
    scattering_r: int = 32
    scattering_mu: int = 128
    scattering_mu_s: int = 32
    scattering_nu: int = 8
    direction_theta: int = 16  # density and irradiance quadrature around the sun
    direction_phi: int = 32
    ray_samples: int = 50  # Gauss-Legendre nodes along each view ray
    transmittance_samples: int = 256  # Gauss-Legendre nodes per optical-depth ray

    def __post_init__(self):
        if self.scattering_mu % 2 or self.scattering_mu < 4:
            raise ValueError("scattering_mu must be even and >= 4 (two halves)")
        for name in ("transmittance_r", "transmittance_mu", "scattering_r", "scattering_mu_s", "scattering_nu"):
            if getattr(self, name) < 2:
                raise ValueError(f"{name} must be >= 2")

    def key(self) -> str:
        return hashlib.sha256(json.dumps(dataclasses.asdict(self), sort_keys=True).encode()).hexdigest()[:12]


TABLE_PRESETS: dict[str, TableSizes] = {
    # 256 mu nodes for transmittance everywhere: the optical depth of rays that graze the
    # ground from altitude is steep in mu (measured from 50 km: T off by 11% on 64 nodes, 4.8%
    # on 128, 0.4% on 256); the table is tiny and its cost is in the lookups, not its size.
    "draft": TableSizes(32, 256, 8, 32, 16, 8, 12, 24, 20, 64),
    # 32 mu_s nodes, as production: against 16 (measured, bench/sky.py), sky at sun 2 deg 2.3% ->
    # 0.5% RMS, at -4 deg 8.7% -> 1.9%, twilight irradiance 7.2% -> 3.1% RMS, for ~2x the time.
    "preview": TableSizes(64, 256, 16, 64, 32, 8, 16, 32, 32, 128),
    "production": TableSizes(),  # the reference's sizes: T 256x64, S 32x128x32x8
}


# ---------------------------------------------------------------------------------------------
# Phase functions and densities


def rayleigh_phase(nu) -> np.ndarray:
    """Rayleigh phase function 3/(16 pi) (1 + nu^2), sr^-1 (Bruneton & Neyret 2008, eq. 2)."""
    nu = np.asarray(nu, dtype=np.float64)
    return 3.0 / (16.0 * np.pi) * (1.0 + nu * nu)


def cornette_shanks_phase(nu, g: float) -> np.ndarray:
    """Cornette-Shanks phase 3/(8 pi) (1-g^2)(1+nu^2) / ((2+g^2)(1+g^2-2 g nu)^(3/2)), sr^-1
    (eq. 4). Its mean cosine is 3g(4+g^2)/(5(2+g^2)), not g. 1+g^2-2g nu is written
    (1-g)^2 + 2g(1-nu) so it stays exact at nu = 1, g -> 1."""
    nu = np.asarray(nu, dtype=np.float64)
    denom = (1.0 - g) ** 2 + 2.0 * g * (1.0 - nu)
    return 3.0 / (8.0 * np.pi) * (1.0 - g * g) * (1.0 + nu * nu) / ((2.0 + g * g) * denom ** 1.5)


def mean_cosine_cornette_shanks(g: float) -> float:
    """Closed-form asymmetry <cos> of the Cornette-Shanks function."""
    return 3.0 * g * (4.0 + g * g) / (5.0 * (2.0 + g * g))


def _densities(p: AtmosphereParameters, altitude):
    """Number-density profiles in [0, 1] at altitude (m): Rayleigh exp(-h/H_R), Mie
    exp(-h/H_M), ozone tent (0 at center -+ half_width, 1 at center)."""
    h = np.asarray(altitude, dtype=np.float64)
    rayleigh = np.clip(np.exp(-h / p.rayleigh_scale_height), 0.0, 1.0)
    mie = np.clip(np.exp(-h / p.mie_scale_height), 0.0, 1.0)
    ozone = np.clip(1.0 - np.abs(h - p.ozone_center) / p.ozone_half_width, 0.0, 1.0)
    return rayleigh, mie, ozone


def _extinction(p: AtmosphereParameters, altitude) -> np.ndarray:
    """Total extinction coefficient (..., 3) per metre."""
    rayleigh, mie, ozone = _densities(p, altitude)
    return (rayleigh[..., None] * np.asarray(p.rayleigh_scattering) + mie[..., None] * np.asarray(p.mie_extinction)
            + ozone[..., None] * np.asarray(p.ozone_absorption))


# ---------------------------------------------------------------------------------------------
# Geometry (float64, cancellation-free)


def rho_of(r, bottom_radius):
    """sqrt(r^2 - rb^2) as sqrt((r - rb)(r + rb)), 0 below the ground; float64."""
    r = np.asarray(r, dtype=np.float64)
    return np.sqrt(np.maximum((r - bottom_radius) * (r + bottom_radius), 0.0))


def distance_to_top(r, mu, top_radius):
    """Distance (m) from radius r along cos-zenith mu to the sphere top_radius, r <= rt.
    disc = (rt - r)(rt + r) + (r mu)^2; for mu > 0 use (rt^2 - r^2) / (r mu + sqrt(disc))."""
    r = np.asarray(r, dtype=np.float64)
    mu = np.asarray(mu, dtype=np.float64)
    gap = np.maximum((top_radius - r) * (top_radius + r), 0.0)
    root = np.sqrt(gap + (r * mu) ** 2)
    up = r * mu + root
    safe = np.where(up > 0.0, up, 1.0)
    return np.maximum(np.where(mu > 0.0, gap / safe, -r * mu + root), 0.0)


def distance_to_ground(r, mu, bottom_radius):
    """Distance (m) to the sphere bottom_radius for a ray that hits it (else meaningless, >= 0).
    disc = (r mu)^2 - rho^2; d = rho^2 / (-r mu + sqrt(disc)), free of cancellation."""
    r = np.asarray(r, dtype=np.float64)
    mu = np.asarray(mu, dtype=np.float64)
    rho2 = np.maximum((r - bottom_radius) * (r + bottom_radius), 0.0)
    root = np.sqrt(np.maximum((r * mu) ** 2 - rho2, 0.0))
    down = -r * mu + root
    return np.where(down > 0.0, rho2 / np.where(down > 0.0, down, 1.0), 0.0)


def ray_hits_ground(r, mu, bottom_radius):
    """True where the ray (r, mu) meets the ground: mu < 0 and (r mu)^2 >= r^2 - rb^2."""
    r = np.asarray(r, dtype=np.float64)
    mu = np.asarray(mu, dtype=np.float64)
    return (mu < 0.0) & ((r * mu) ** 2 >= (r - bottom_radius) * (r + bottom_radius))


# ---------------------------------------------------------------------------------------------
# Table coordinates (unit range; node i of n at x = i / (n - 1))


class _Mapping:
    """The reference's texture mappings for one planet (GetTransmittanceTextureUvFromRMu,
    GetScatteringTextureUvwzFromRMuMuSNu and their inverses), vectorised."""

    def __init__(self, p: AtmosphereParameters):
        self.rb, self.rt = float(p.bottom_radius), float(p.top_radius)
        self.H = float(np.sqrt((self.rt - self.rb) * (self.rt + self.rb)))
        self.mu_s_min = float(p.mu_s_min)
        d_min, d_max = self.rt - self.rb, self.H
        self.A = float((distance_to_top(self.rb, self.mu_s_min, self.rt) - d_min) / (d_max - d_min))

    def r_of_x(self, x):
        rho = self.H * np.asarray(x, dtype=np.float64)
        return np.sqrt(rho * rho + self.rb * self.rb), rho

    def x_r(self, r):
        return rho_of(np.clip(r, self.rb, self.rt), self.rb) / self.H

    def mu_top_of_x(self, r, rho, x):
        """Inverse transmittance / sky-half mu mapping: d in [rt - r, rho + H]."""
        d_min, d_max = self.rt - r, rho + self.H
        d = d_min + np.asarray(x) * (d_max - d_min)
        safe = np.where(d > 0.0, d, 1.0)
        mu = np.where(d > 0.0, (self.H * self.H - rho * rho - d * d) / (2.0 * r * safe), 1.0)
        return np.clip(mu, -1.0, 1.0), d

    def mu_ground_of_x(self, r, rho, x):
        """Inverse ground-half mu mapping: d in [r - rb, rho]."""
        d_min, d_max = r - self.rb, rho
        d = d_min + np.asarray(x) * (d_max - d_min)
        safe = np.where(d > 0.0, d, 1.0)
        mu = np.where(d > 0.0, -(rho * rho + d * d) / (2.0 * r * safe), -1.0)
        return np.clip(mu, -1.0, 1.0), d

    def x_mu_top(self, r, rho, mu):
        d = distance_to_top(r, mu, self.rt)
        d_min, d_max = self.rt - r, rho + self.H
        return np.clip((d - d_min) / (d_max - d_min), 0.0, 1.0)

    def x_mu_ground(self, r, rho, mu):
        d = distance_to_ground(r, mu, self.rb)
        d_min, d_max = r - self.rb, rho
        span = d_max - d_min
        safe = np.where(span > 0.0, span, 1.0)
        return np.clip(np.where(span > 0.0, (d - d_min) / safe, 0.0), 0.0, 1.0)

    def x_mu_s(self, mu_s):
        d = distance_to_top(self.rb, np.clip(mu_s, -1.0, 1.0), self.rt)
        d_min, d_max = self.rt - self.rb, self.H
        a = (d - d_min) / (d_max - d_min)
        return np.clip(np.maximum(1.0 - a / self.A, 0.0) / (1.0 + a), 0.0, 1.0)

    def mu_s_of_x(self, x):
        x = np.asarray(x, dtype=np.float64)
        a = (self.A - x * self.A) / (1.0 + x * self.A)
        d_min, d_max = self.rt - self.rb, self.H
        d = d_min + np.minimum(a, self.A) * (d_max - d_min)
        safe = np.where(d > 0.0, d, 1.0)
        return np.clip(np.where(d > 0.0, (self.H * self.H - d * d) / (2.0 * self.rb * safe), 1.0), -1.0, 1.0)


def _axis(x, n: int):
    """Lower node and weight of unit coordinate(s) x on an n-node axis."""
    f = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0) * (n - 1)
    i0 = np.minimum(np.floor(f), n - 2).astype(np.intp)
    return i0, f - i0


GEOMETRIC_FLOOR = 1e-6


def twilight_intervals(mapping: "_Mapping", n: int) -> np.ndarray:
    """(n - 1,) bool: the mu_s intervals of an n-node axis that lie wholly below the horizon
    (upper node mu_s <= 0), which lookups interpolate geometrically (`_geometric_lerp`)."""
    return mapping.mu_s_of_x(np.linspace(0.0, 1.0, n))[1:] <= 0.0


def _geometric_lerp(a, b, t):
    """(a + f)^(1-t) (b + f)^t - f with f = GEOMETRIC_FLOOR max(a, b) (a, b >= 0, t broadcast
    to them): geometric interpolation, continuous where one value is 0 and never outside
    [min, max]. In twilight the sky falls ~10x per mu_s node of a 16-node axis (6 orders of
    magnitude from the horizon to mu_s_min), where a linear lerp overestimates by up to
    (1 + 10) / (2 sqrt(10)) = 1.7x. Above the horizon a linear lerp is better (measured on
    'draft' tables with geometric lookups there too: ground irradiance from 0 to 1 deg 1.6% ->
    4% off, sky at sun 2 deg 2.2% -> 5.4%)."""
    a, b = np.maximum(a, 0.0), np.maximum(b, 0.0)
    low, high = np.minimum(a, b), np.maximum(a, b)
    f = GEOMETRIC_FLOOR * np.maximum(high, 1e-30)
    a_f = a + f
    out = a_f * np.exp(t * np.log((b + f) / a_f)) - f  # one log, one exp
    return np.minimum(np.maximum(out, low, out=out), high, out=out)  # rounding


def _lerp_or_geometric(a, b, t, geometric):
    """Linear lerp of a, b (..., C) at t (...), geometric (`_geometric_lerp`) where geometric (...)."""
    t = np.asarray(t)[..., None]
    linear = a + (b - a) * t
    if not np.any(geometric):
        return linear
    return np.where(np.asarray(geometric)[..., None], _geometric_lerp(a, b, t), linear)


def _interpolate(table: np.ndarray, axes, twilight=None) -> np.ndarray:
    """Multilinear lookup in table (n_0, ..., n_k-1, C). axes[k] is (i0, t) to interpolate or
    an integer array (exact node). All broadcast together; returns (..., C) float64.
    twilight: (axis, intervals) to interpolate that axis geometrically on the intervals
    (bool per node interval, `twilight_intervals`) and linearly elsewhere (values >= 0)."""
    if twilight is not None and isinstance(axes[twilight[0]], tuple):
        k, intervals = twilight
        i0, t = axes[k]
        lower, upper = list(axes), list(axes)
        lower[k], upper[k] = i0, i0 + 1
        return _lerp_or_geometric(_interpolate(table, lower), _interpolate(table, upper), t, intervals[i0])
    shape = table.shape[:-1]
    flat = table.reshape(-1, table.shape[-1])
    strides = [int(np.prod(shape[k + 1:])) for k in range(len(shape))]
    base = 0
    lerp = []
    for k, a in enumerate(axes):
        if isinstance(a, tuple):
            base = base + a[0] * strides[k]
            lerp.append((strides[k], a[1]))
        else:
            base = base + np.asarray(a, dtype=np.intp) * strides[k]
    out = None
    for corner in itertools.product((0, 1), repeat=len(lerp)):
        weight, offset = 1.0, 0
        for bit, (stride, t) in zip(corner, lerp):
            weight = weight * (t if bit else 1.0 - t)
            offset += bit * stride
        term = np.asarray(weight)[..., None] * flat[base + offset]
        out = term if out is None else out + term
    return out


def _lerp_rows(rows: np.ndarray, row_index, i0, t, intervals=None) -> np.ndarray:
    """rows (R, n, C) viewed flat; linear lookup at node i0 + t of row row_index (all
    broadcast together), geometric on `intervals` (bool per node interval, optional): returns
    (..., C). Flat np.take is much faster than fancy indexing with several broadcast index arrays."""
    n, c = rows.shape[-2], rows.shape[-1]
    flat = rows.reshape(-1, c)
    lo = np.asarray(row_index) * n + i0
    a = np.take(flat, lo, axis=0)
    b = np.take(flat, lo + 1, axis=0)
    if intervals is not None:
        return _lerp_or_geometric(a, b, t, intervals[i0])
    return a + (b - a) * t[..., None]


def _interpolate_rows(rows: np.ndarray, x, n: int) -> np.ndarray:
    """Linear lookup along the second-to-last axis of rows (A, B, K, n, C) at unit coordinates
    x (A, B, c, d, K): returns (A, B, c, d, K, C)."""
    i0, t = _axis(x, n)
    a, b, k = rows.shape[:3]
    row = (np.arange(a)[:, None, None, None, None] * b + np.arange(b)[None, :, None, None, None]) * k \
        + np.arange(k)[None, None, None, None, :]
    return _lerp_rows(rows.reshape(a * b * k, n, -1), row, i0, t)


# ---------------------------------------------------------------------------------------------
# Precomputed tables


@dataclass
class AtmosphereTables:
    """Precomputed tables for one AtmosphereParameters and TableSizes.

    optical_depth: (Tr, Tmu, 3) float64, tau to the top for rays that miss the ground.
    rayleigh_single, mie_single: (Sr, 2, Smu/2, Smus, Snu, 3) reduced single scattering
    (radiance / phase, W/m^2/nm); half 0: rays that hit the ground, half 1: the others.
    multiple: same shape, radiance (W/m^2/sr/nm) of orders 2..N summed.
    irradiance: (Sr, Smus, 3) indirect irradiance on a horizontal plane (W/m^2/nm), orders 1..N.
    order_radiance: (N, 3) mean over the scattering table of each order's radiance.
    order_irradiance: (N, Sr, Smus, 3) each order's irradiance.
    order_scattering: (N - 1, ...) each multiple order's radiance table, if kept.
    """

    params: AtmosphereParameters
    sizes: TableSizes
    optical_depth: np.ndarray
    rayleigh_single: np.ndarray
    mie_single: np.ndarray
    multiple: np.ndarray
    irradiance: np.ndarray
    order_radiance: np.ndarray
    order_irradiance: np.ndarray
    order_scattering: np.ndarray | None = None
    mapping: _Mapping = field(init=False, repr=False)
    twilight: np.ndarray = field(init=False, repr=False)  # mu_s intervals looked up geometrically

    def __post_init__(self):
        self.mapping = _Mapping(self.params)
        self.twilight = twilight_intervals(self.mapping, self.sizes.scattering_mu_s)

    # -- lookups (all float64, vectorised) --

    def tau(self, r, mu) -> np.ndarray:
        """Optical depth (..., 3) to the top from (r, mu); rays below the horizon are clamped to it."""
        m = self.mapping
        r = np.clip(np.asarray(r, dtype=np.float64), m.rb, m.rt)
        rho = rho_of(r, m.rb)
        tr, tmu = self.optical_depth.shape[:2]
        return _interpolate(self.optical_depth, [_axis(rho / m.H, tr), _axis(m.x_mu_top(r, rho, mu), tmu)])

    def transmittance_to_top(self, r, mu) -> np.ndarray:
        """T(r, mu) = exp(-tau) (..., 3) for rays that miss the ground."""
        return np.exp(-self.tau(r, mu))

    def transmittance_to_sun(self, r, mu_s) -> np.ndarray:
        """T to the top times the visible fraction of the sun disc above the horizon
        (smoothstep over the disc, reference GetTransmittanceToSun): (..., 3)."""
        m = self.mapping
        r = np.clip(np.asarray(r, dtype=np.float64), m.rb, m.rt)
        sin_h = m.rb / r
        cos_h = -np.sqrt(np.maximum(1.0 - sin_h * sin_h, 0.0))
        width = sin_h * self.params.sun_angular_radius
        t = np.clip((np.asarray(mu_s) - cos_h + width) / (2.0 * width), 0.0, 1.0)
        visible = t * t * (3.0 - 2.0 * t)
        return self.transmittance_to_top(r, mu_s) * visible[..., None]

    def scattering_axes(self, r, mu, mu_s, nu, ground):
        """Per-axis (node, weight) of (r, mu, mu_s, nu) in the 4D tables; `ground` (bool, any
        shape) picks the half. Feed to _interpolate with any (Sr, 2, Sh, Smus, Snu, C) table."""
        m = self.mapping
        sr, _, sh_, smus, snu, _ = self.rayleigh_single.shape
        r = np.clip(np.asarray(r, dtype=np.float64), m.rb, m.rt)
        rho = rho_of(r, m.rb)
        ground = np.asarray(ground, dtype=bool)
        x_mu = np.where(ground, m.x_mu_ground(r, rho, mu), m.x_mu_top(r, rho, mu))
        return [_axis(rho / m.H, sr), (~ground).astype(np.intp), _axis(x_mu, sh_), _axis(m.x_mu_s(mu_s), smus),
                _axis((np.clip(nu, -1.0, 1.0) + 1.0) / 2.0, snu)]

    def irradiance_at(self, r, mu_s) -> np.ndarray:
        """Indirect (sky) irradiance on a horizontal plane at radius r, (..., 3) W/m^2/nm."""
        m = self.mapping
        sr, smus = self.irradiance.shape[:2]
        return _interpolate(self.irradiance, [_axis(m.x_r(r), sr), _axis(m.x_mu_s(mu_s), smus)],
                            (1, self.twilight))

    # -- caching --

    def save(self, path: str) -> None:
        """Write an npz (float32 tables, float64 optical depth), atomically via a temporary file."""
        arrays = dict(optical_depth=self.optical_depth, rayleigh_single=self.rayleigh_single.astype(np.float32),
                      mie_single=self.mie_single.astype(np.float32), multiple=self.multiple.astype(np.float32),
                      irradiance=self.irradiance.astype(np.float32), order_radiance=self.order_radiance,
                      order_irradiance=self.order_irradiance.astype(np.float32))
        tmp = path + ".tmp.npz"
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str, params: AtmosphereParameters, sizes: TableSizes) -> "AtmosphereTables":
        with np.load(path) as z:
            return cls(params, sizes, **{k: np.array(z[k]) for k in z.files})


def cache_path(cache_dir: str, params: AtmosphereParameters, sizes: TableSizes) -> str:
    return os.path.join(cache_dir, f"atmosphere_{params.key()}_{sizes.key()}.npz")


def precompute(params: AtmosphereParameters | str = "earth", sizes: TableSizes | str = "draft",
               cache_dir: str | None = None, keep_orders: bool = False) -> AtmosphereTables:
    """Build (or load from cache_dir) all tables. Vectorised over texels; loops only over
    scattering orders, r slices (memory) and mu_s (density matrices)."""
    if isinstance(params, str):
        params = PRESETS[params]
    if isinstance(sizes, str):
        sizes = TABLE_PRESETS[sizes]
    path = cache_path(cache_dir, params, sizes) if cache_dir else None
    if path and os.path.exists(path) and not keep_orders:
        return AtmosphereTables.load(path, params, sizes)
    tables = _Precomputation(params, sizes).run(keep_orders)
    if path:
        os.makedirs(cache_dir, exist_ok=True)
        tables.save(path)
    return tables


MULTIPLE_SCATTERING_MAX_G = 0.9


def delta_m_truncation(g: float, g_max: float = MULTIPLE_SCATTERING_MAX_G):
    """(g', f): a Cornette-Shanks lobe of asymmetry g written as f delta(forward) + (1 - f) CS(g')
    with g' = min(g, g_max), matching the mean cosine (Wiscombe 1977, delta-M idea):
    <cos>(g) = f + (1 - f) <cos>(g')."""
    if g <= g_max:
        return g, 0.0
    c, c_max = mean_cosine_cornette_shanks(g), mean_cosine_cornette_shanks(g_max)
    return g_max, (c - c_max) / (1.0 - c_max)


def _ray_quadrature(n: int):
    """Gauss-Legendre nodes and weights on [0, 1]. Along a ray the integrand is dominated by
    exp(-h / H) densities, smooth but steep (H_M = 1.2 km over rays of 100+ km): the
    reference's 50-sample trapezoid overestimates a ground viewer's Mie light by ~5%, 32 GL
    nodes are within 0.1% (measured against a brute-force integral, tests/test_atmosphere.py)."""
    t, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (t + 1.0), 0.5 * w


def _hemisphere_quadrature(n_mu: int, n_phi: int):
    """Upper hemisphere in the horizon's frame for E = integral of L mu dw: mu Gauss-Legendre on
    [0, 1] (n_mu nodes) x n_phi // 2 mid-point azimuths on [0, pi], azimuth measured from the
    sun's vertical plane, each node counted twice (the sky is mirror-symmetric about that plane).
    Returns cos(view zenith) mu (N,), cos(azimuth) (N,) and cosine weights mu dw (N,), sr,
    summing to exactly pi. Unlike a rule centred on the sun, the horizon (where mu max(0, .) has its
    kink and the sky its brightest band) is the rule's edge, not a cut through its cells."""
    t, w = np.polynomial.legendre.leggauss(n_mu)
    mu, w_mu = 0.5 * (t + 1.0), 0.5 * w
    count = max(n_phi // 2, 1)
    phi = (np.arange(count) + 0.5) * (np.pi / count)
    m, p = np.meshgrid(mu, phi, indexing="ij")
    weights = np.repeat(w_mu * mu * (2.0 * np.pi / count), count)
    return m.reshape(-1), np.cos(p).reshape(-1), weights


def _zenith_quadrature(n_mu: int, n_phi: int):
    """Directions about the local vertical for the scattering density (ComputeScatteringDensity
    integrates the whole sphere of incident light): mu Gauss-Legendre on [-1, 0] and on [0, 1]
    (n_mu // 2 nodes each) x n_phi mid-point azimuths on [0, 2 pi), azimuth from the sun's
    vertical plane. Returns dirs (N, 3) (z up, the sun in the x-z plane) and weights dw (N,),
    sr, summing to 4 pi. The reference's rule (theta = (l + 1/2) pi / 16 x 32 azimuths) also
    puts the horizon on a cell edge; Gauss-Legendre in mu converges faster on each side of the
    jump from sky to ground light there. Above the ground the horizon dips below mu = 0 (to
    mu = -0.14 at the top), inside the lower half's first cell; measured, the rule still
    converges (see the module docstring), so it stays one rule for every r."""
    t, w = np.polynomial.legendre.leggauss(max(n_mu // 2, 1))
    t, w = 0.5 * (t + 1.0), 0.5 * w
    mu = np.concatenate([t - 1.0, t])
    w_mu = np.concatenate([w, w])
    phi = (np.arange(n_phi) + 0.5) * (2.0 * np.pi / n_phi)
    m, p = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(np.maximum(1.0 - m * m, 0.0))
    dirs = np.stack([s * np.cos(p), s * np.sin(p), m], axis=-1).reshape(-1, 3)
    return dirs, np.repeat(w_mu * (2.0 * np.pi / n_phi), n_phi)


def _hemisphere_phase_integral(phase, mu_s: float) -> float:
    """C(mu_s) = integral over the upper hemisphere of phase(w . s) mu dw (sr^0), s the sun at
    cos-zenith mu_s, for any phase(nu), however sharp. With theta the angle from the sun, the
    azimuthal integral of max(0, a + b cos phi), a = mu_s cos theta, b = sin_s sin theta, is
    closed: 2 pi a (a >= b), 0 (a <= -b), else 2 (a phi0 + b sin phi0), phi0 = acos(-a / b).
    What is left is 1D: Gauss-Legendre panels in cos theta, graded towards the sun (as for the
    phase tests) and broken at the kinks cos theta = -+sin_s (theta = elevation, pi - elevation)."""
    mu_s = float(np.clip(mu_s, -1.0, 1.0))
    sin_s = np.sqrt(max(1.0 - mu_s * mu_s, 0.0))
    edges = np.unique(np.concatenate([[-1.0, -sin_s, sin_s, 1.0], 1.0 - np.logspace(0.3, -12, 48)]))
    edges = edges[(edges >= -1.0) & (edges <= 1.0)]
    t, w = np.polynomial.legendre.leggauss(16)
    lo, hi = edges[:-1, None], edges[1:, None]
    c = (0.5 * (lo + hi) + 0.5 * (hi - lo) * t).reshape(-1)
    wc = (0.5 * (hi - lo) * w).reshape(-1)
    a = mu_s * c
    b = sin_s * np.sqrt(np.maximum(1.0 - c * c, 0.0))
    phi0 = np.arccos(np.clip(-a / np.where(b > 0.0, b, 1.0), -1.0, 1.0))
    g = np.where(a >= b, 2.0 * np.pi * a, np.where(a <= -b, 0.0, 2.0 * (a * phi0 + b * np.sin(phi0))))
    return float(np.sum(phase(c) * np.maximum(g, 0.0) * wc))


class _Precomputation:
    """One run of the precomputation (Bruneton & Neyret 2008, sec. 4)."""

    def __init__(self, p: AtmosphereParameters, s: TableSizes):
        self.p, self.s, self.m = p, s, _Mapping(p)
        self.beta_r = np.asarray(p.rayleigh_scattering, dtype=np.float64)
        self.beta_m = p.mie_scattering.astype(np.float64)
        self.sun = np.asarray(p.solar_irradiance, dtype=np.float64)
        self.albedo = np.asarray(p.ground_albedo, dtype=np.float64)
        m = self.m
        # Scattering texel geometry: r (Sr,), mu (Sr, 2, Sh), distance to the boundary, mu_s, nu.
        self.sh = s.scattering_mu // 2
        self.r, self.rho = m.r_of_x(np.linspace(0.0, 1.0, s.scattering_r))
        x = np.linspace(0.0, 1.0, self.sh)
        r2, rho2 = self.r[:, None], self.rho[:, None]
        mu_g, d_g = m.mu_ground_of_x(r2, rho2, x[None, :])
        mu_t, d_t = m.mu_top_of_x(r2, rho2, x[None, :])
        self.mu = np.stack([mu_g, mu_t], axis=1)  # (Sr, 2, Sh)
        self.ray_length = np.stack([d_g, d_t], axis=1)
        self.mu_s = m.mu_s_of_x(np.linspace(0.0, 1.0, s.scattering_mu_s))
        self.twilight = twilight_intervals(m, s.scattering_mu_s)
        self.nu = np.linspace(-1.0, 1.0, s.scattering_nu)
        self.mu_j = np.linspace(-1.0, 1.0, s.scattering_mu)  # density table's uniform mu grid
        self.tables = None  # AtmosphereTables, filled as the run goes

    # -- transmittance --

    def optical_depth_table(self) -> np.ndarray:
        """tau(r, mu) = integral of extinction along the ray to the top, Gauss-Legendre."""
        m, s = self.m, self.s
        r, rho = m.r_of_x(np.linspace(0.0, 1.0, s.transmittance_r))
        mu, d = m.mu_top_of_x(r[:, None], rho[:, None], np.linspace(0.0, 1.0, s.transmittance_mu)[None, :])
        t, w = np.polynomial.legendre.leggauss(s.transmittance_samples)
        t, w = 0.5 * (t + 1.0), 0.5 * w
        out = np.empty((s.transmittance_r, s.transmittance_mu, 3))
        for i in range(s.transmittance_r):
            di = d[i][:, None] * t[None, :]
            ri = np.sqrt(di * di + 2.0 * r[i] * mu[i][:, None] * di + r[i] * r[i])
            out[i] = np.einsum("jk,jkc->jc", d[i][:, None] * w[None, :], _extinction(self.p, ri - m.rb))
        return out

    # -- view rays (shared by single and multiple scattering) --

    def view_samples(self, i: int):
        """Samples along every texel ray at r index i: distance (2, Sh, Ns), r_d, mu_d,
        transmittance from the viewer T_view (2, Sh, Ns, 3), quadrature weights dx (m) (2, Sh, Ns)."""
        r, mu, length = self.r[i], self.mu[i], self.ray_length[i]
        frac, weights = _ray_quadrature(self.s.ray_samples)
        d = length[..., None] * frac
        r_d = np.clip(np.sqrt(np.maximum(d * d + 2.0 * r * mu[..., None] * d + r * r, 0.0)), self.m.rb, self.m.rt)
        mu_d = np.clip((r * mu[..., None] + d) / r_d, -1.0, 1.0)
        tau_here = self.tables.tau(r, mu)[:, :, None, :]
        tau_here_rev = self.tables.tau(r, -mu)[:, :, None, :]
        tau_sky = tau_here - self.tables.tau(r_d, mu_d)
        tau_ground = self.tables.tau(r_d, -mu_d) - tau_here_rev
        tau_view = np.where(np.arange(2)[:, None, None, None] == 0, tau_ground, tau_sky)
        t_view = np.exp(-np.maximum(tau_view, 0.0))
        dx = length[..., None] * weights
        return d, r_d, mu_d, t_view, dx

    def texel_nu(self, i: int):
        """nu clamped to the range possible for (mu, mu_s): (2, Sh, Smus, Snu)."""
        mu = self.mu[i][:, :, None, None]
        mu_s = self.mu_s[None, None, :, None]
        spread = np.sqrt(np.maximum((1.0 - mu * mu) * (1.0 - mu_s * mu_s), 0.0))
        return np.clip(self.nu[None, None, None, :], mu * mu_s - spread, mu * mu_s + spread)

    # -- single scattering --

    def sun_mu_s_along_rays(self, i: int, d, r_d):
        """mu_s at every sample of every texel ray at r index i: (2, Sh, Smus, Snu, Ns)."""
        nu = self.texel_nu(i)
        return np.clip((self.r[i] * self.mu_s[None, None, :, None, None]
                        + d[:, :, None, None, :] * nu[..., None]) / r_d[:, :, None, None, :], -1.0, 1.0)

    def single_scattering(self):
        """Reduced single scattering: F beta_s times the integral of rho T_view T_sun along each ray.

        r_d depends only on (mu, sample), so tau is first interpolated in r for whole rows of
        the table, then in mu_s per sample (2 gathers instead of 4 per sample)."""
        s, m = self.s, self.m
        shape = (s.scattering_r, 2, self.sh, s.scattering_mu_s, s.scattering_nu, 3)
        rayleigh, mie = np.empty(shape), np.empty(shape)
        tau_table = self.tables.optical_depth
        tr, tmu = tau_table.shape[:2]
        a = self.p.sun_angular_radius
        for i in range(s.scattering_r):
            d, r_d, _, t_view, dx = self.view_samples(i)
            mu_s_d = self.sun_mu_s_along_rays(i, d, r_d)
            rho_d = rho_of(r_d, m.rb)
            i_r, t_r = _axis(rho_d / m.H, tr)
            rows = tau_table[i_r] * (1.0 - t_r)[..., None, None] + tau_table[i_r + 1] * t_r[..., None, None]
            x_mu = m.x_mu_top(r_d[:, :, None, None, :], rho_d[:, :, None, None, :], mu_s_d)
            # float32 for the bulk lookup (memory-bound); tau to the sun is not differenced.
            tau_sun = _interpolate_rows(rows.astype(np.float32), x_mu.astype(np.float32), tmu)
            sin_h = m.rb / r_d
            cos_h = -np.sqrt(np.maximum(1.0 - sin_h * sin_h, 0.0))
            width = (sin_h * a)[:, :, None, None, :]
            u = np.clip((mu_s_d - cos_h[:, :, None, None, :] + width) / (2.0 * width), 0.0, 1.0)
            t_sun = np.exp(-tau_sun) * (u * u * (3.0 - 2.0 * u))[..., None]
            dens_r, dens_m, _ = _densities(self.p, r_d - m.rb)
            weight = t_view * dx[..., None]
            rayleigh[i] = np.einsum("abcdkx,abkx,abk->abcdx", t_sun, weight, dens_r) * self.sun * self.beta_r
            mie[i] = np.einsum("abcdkx,abkx,abk->abcdx", t_sun, weight, dens_m) * self.sun * self.beta_m
        return rayleigh, mie

    # -- irradiance --

    def direct_irradiance(self, r, mu_s):
        """Direct sun on a horizontal plane: F T(r, mu_s) times the reference's average cosine
        over the sun disc (ComputeDirectIrradiance): (..., 3)."""
        a = self.p.sun_angular_radius
        mu_s = np.asarray(mu_s, dtype=np.float64)
        factor = np.where(mu_s < -a, 0.0, np.where(mu_s > a, mu_s, (mu_s + a) ** 2 / (4.0 * a)))
        return self.sun * self.tables.transmittance_to_top(r, mu_s) * factor[..., None]

    # -- multiple scattering --

    def density_directions(self):
        """The density's incident directions: world dirs (Smus, Nin, 3) (z the local vertical,
        the sun at (sin_s, 0, mu_s)), their cosine to the sun nu (Smus, Nin), weights (Nin,) sr."""
        dirs, w = _zenith_quadrature(self.s.direction_theta, self.s.direction_phi)
        sin_s = np.sqrt(np.maximum(1.0 - self.mu_s ** 2, 0.0))
        sun = np.stack([sin_s, np.zeros_like(sin_s), self.mu_s], axis=-1)
        return np.broadcast_to(dirs, (len(self.mu_s),) + dirs.shape), np.clip(sun @ dirs.T, -1.0, 1.0), w

    def incident_field(self, radiance_lookup, ground_irradiance):
        """Incident radiance at every (r node, mu_s node) over `density_directions`.

        Returns sky part (Sr, Smus, Nin, 3), ground-reflected part (same), world dirs
        (Smus, Nin, 3), weights (Nin,). radiance_lookup(r, mu, mu_s, nu, ground) -> (..., 3);
        ground_irradiance(mu_s at the ground point) -> (..., 3)."""
        m = self.m
        dirs, cos_t, w = self.density_directions()
        r = self.r[:, None, None]
        mu_i = np.clip(dirs[None, :, :, 2], -1.0, 1.0)
        mu_s = self.mu_s[None, :, None]
        nu1 = cos_t[None, :, :]
        shape = (len(self.r), len(self.mu_s), len(w))
        ground = ray_hits_ground(r, mu_i, m.rb)
        sky = radiance_lookup(np.broadcast_to(r, shape), np.broadcast_to(mu_i, shape),
                              np.broadcast_to(mu_s, shape), np.broadcast_to(nu1, shape), ground)
        d_g = distance_to_ground(r, mu_i, m.rb)
        mu_g = np.clip((r * mu_i + d_g) / m.rb, -1.0, 0.0)
        tau = self.tables.tau(np.full(shape, m.rb), -mu_g) - self.tables.tau(np.broadcast_to(r, shape), -mu_i)
        mu_s_g = np.clip((r * mu_s + d_g * nu1) / m.rb, -1.0, 1.0)
        reflected = (np.exp(-np.maximum(tau, 0.0)) * self.albedo / np.pi) * ground_irradiance(mu_s_g)
        reflected = np.where(ground[..., None], reflected, 0.0)
        return sky, reflected, dirs, w

    def horizontal_irradiance(self, radiance_lookup):
        """Indirect irradiance (Sr, Smus, 3) on a horizontal plane at every (r, mu_s) node,
        E = integral over mu > 0 of L mu dw (ComputeIndirectIrradiance), on the horizon-aligned
        `_hemisphere_quadrature`. radiance_lookup as in incident_field; upward rays never meet
        the ground, so no reflected light enters.

        A rule centred on the sun cannot do this integral: with the sun high its sparse outer
        rings straddle the horizon (measured on 'draft' tables, sun at the zenith: +8% red,
        and -2% at 32 x 64 nodes); this rule is within 0.2% at 12 x 24 nodes."""
        s = self.s
        mu, cos_phi, w = _hemisphere_quadrature(s.direction_theta, s.direction_phi)
        mu_s = self.mu_s[:, None]
        sin_s = np.sqrt(np.maximum(1.0 - mu_s * mu_s, 0.0))
        nu = np.clip(mu_s * mu + sin_s * np.sqrt(np.maximum(1.0 - mu * mu, 0.0)) * cos_phi, -1.0, 1.0)
        shape = (len(self.r), len(self.mu_s), len(w))
        sky = radiance_lookup(np.broadcast_to(self.r[:, None, None], shape), np.broadcast_to(mu, shape),
                              np.broadcast_to(mu_s[None], shape), np.broadcast_to(nu[None], shape),
                              np.zeros(shape, dtype=bool))
        return np.einsum("rkic,i->rkc", sky, w)

    def single_scattering_irradiance(self, rayleigh, mie):
        """Irradiance (Sr, Smus, 3) of single scattering: `horizontal_irradiance` of
        reduced x phase (what sky_radiance returns), each phase term renormalised per sun
        position so that the rule integrates phase x mu exactly (`_hemisphere_phase_integral`):
        E = C sum(w P S) / sum(w P). Exact for a reduced S that is constant, and a sharp Mie lobe
        (g -> 1) that falls between the rule's nodes keeps its energy (measured: ground
        irradiance within 1% from g = 0.8 to 0.999)."""
        s, g = self.s, self.p.mie_g
        mu, cos_phi, w = _hemisphere_quadrature(s.direction_theta, s.direction_phi)
        mu_s = self.mu_s[:, None]
        sin_s = np.sqrt(np.maximum(1.0 - mu_s * mu_s, 0.0))
        nu = np.clip(mu_s * mu + sin_s * np.sqrt(np.maximum(1.0 - mu * mu, 0.0)) * cos_phi, -1.0, 1.0)
        shape = (len(self.r), len(self.mu_s), len(w))
        ax = self.tables.scattering_axes(np.broadcast_to(self.r[:, None, None], shape), np.broadcast_to(mu, shape),
                                         np.broadcast_to(mu_s[None], shape), np.broadcast_to(nu[None], shape),
                                         np.zeros(shape, dtype=bool))
        out = np.zeros((len(self.r), len(self.mu_s), 3))
        for reduced, phase in ((rayleigh, rayleigh_phase), (mie, lambda x: cornette_shanks_phase(x, g))):
            wp = w * phase(nu)  # (Smus, N)
            exact = np.array([_hemisphere_phase_integral(phase, m) for m in self.mu_s])
            scale = exact / np.maximum(wp.sum(axis=1), TINY)
            out += np.einsum("rkic,ki->rkc", _interpolate(reduced, ax), wp * scale[:, None])
        return out

    def density(self, sky, reflected, dirs, w):
        """Scattering density J (ComputeScatteringDensity) on (Sr, Nmu_j, Smus, Snu, 3).

        Mie lobes sharper than MULTIPLE_SCATTERING_MAX_G are delta-M truncated here (and only
        here): the forward fraction f is treated as unscattered, the rest scatters with
        g' = MULTIPLE_SCATTERING_MAX_G, a lobe the 4D tables can hold without inflating its
        energy when they interpolate it."""
        s = self.s
        sr, smus, nin = sky.shape[:3]
        incident = sky + reflected
        dens_r, dens_m, _ = _densities(self.p, self.r - self.m.rb)
        J = np.empty((sr, len(self.mu_j), smus, s.scattering_nu, 3))
        g_ms, forward = delta_m_truncation(self.p.mie_g)
        mu = self.mu_j[:, None]
        nu = self.nu[None, :]
        sin_v = np.sqrt(np.maximum(1.0 - mu * mu, 0.0))
        for k in range(smus):
            mu_s = self.mu_s[k]
            sin_s = np.sqrt(max(1.0 - mu_s * mu_s, 0.0))
            denom = sin_v * sin_s
            cos_phi = np.where(denom > 1e-12, (nu - mu * mu_s) / np.where(denom > 1e-12, denom, 1.0), 1.0)
            cos_phi = np.clip(cos_phi, -1.0, 1.0)
            sin_phi = np.sqrt(1.0 - cos_phi * cos_phi)
            out = np.stack([sin_v * cos_phi, sin_v * sin_phi, np.broadcast_to(mu, cos_phi.shape)], axis=-1)
            cos_angle = np.clip(out.reshape(-1, 3) @ dirs[k].T, -1.0, 1.0)  # (Nout, Nin)
            k_r = rayleigh_phase(cos_angle) * w
            k_m = cornette_shanks_phase(cos_angle, g_ms) * w
            k_r /= k_r.sum(axis=1, keepdims=True)  # each phase row integrates to exactly 1
            k_m *= (1.0 - forward) / k_m.sum(axis=1, keepdims=True)
            field_k = incident[:, k].transpose(1, 0, 2).reshape(nin, sr * 3)
            jr = (k_r @ field_k).reshape(len(self.mu_j), s.scattering_nu, sr, 3).transpose(2, 0, 1, 3)
            jm = (k_m @ field_k).reshape(len(self.mu_j), s.scattering_nu, sr, 3).transpose(2, 0, 1, 3)
            J[:, :, k] = (dens_r[:, None, None, None] * self.beta_r * jr + dens_m[:, None, None, None] * self.beta_m * jm)
        return J

    def multiple_scattering(self, J):
        """Radiance of one order: integral of T_view J along each texel ray (ComputeMultipleScattering).

        J is interpolated in (r, mu) as whole (mu_s, nu) slabs, shared by all texels of a ray,
        then in mu_s per sample; nu stays on its node (it is constant along a ray)."""
        s, m = self.s, self.m
        out = np.empty((s.scattering_r, 2, self.sh, s.scattering_mu_s, s.scattering_nu, 3))
        nj, smus = len(self.mu_j), s.scattering_mu_s
        # (Sr, Nmu_j, Snu, Smus, 3) with mu_s last; float32 for the bulk gathers (memory-bound),
        # the line integral below still sums in float64.
        J = np.ascontiguousarray(J.transpose(0, 1, 3, 2, 4), dtype=np.float32)
        for i in range(s.scattering_r):
            d, r_d, mu_d, t_view, dx = self.view_samples(i)
            mu_s_d = self.sun_mu_s_along_rays(i, d, r_d)
            i_r, t_r = _axis(m.x_r(r_d), s.scattering_r)
            i_m, t_m = _axis((mu_d + 1.0) / 2.0, nj)
            w = lambda t: t.astype(np.float32)[..., None, None, None]  # noqa: E731
            slab = ((J[i_r, i_m] * w((1 - t_r) * (1 - t_m)) + J[i_r + 1, i_m] * w(t_r * (1 - t_m)))
                    + (J[i_r, i_m + 1] * w((1 - t_r) * t_m) + J[i_r + 1, i_m + 1] * w(t_r * t_m)))
            # slab (2, Sh, Ns, Snu, Smus, 3); queries (2, Sh, Ns, Snu, Smus').
            i_s, t_s = _axis(m.x_mu_s(mu_s_d).transpose(0, 1, 4, 3, 2), smus)
            a, b, k, dd = slab.shape[:4]
            row = np.arange(a * b * k * dd).reshape(a, b, k, dd)[..., None]
            j = _lerp_rows(slab.reshape(a * b * k * dd, smus, 3), row, i_s, t_s.astype(np.float32),
                           self.twilight)
            out[i] = np.einsum("abkdcx,abkx->abcdx", j, t_view * dx[..., None], dtype=np.float64)
        return out

    def run(self, keep_orders: bool) -> AtmosphereTables:
        s, p = self.s, self.p
        sr, smus = s.scattering_r, s.scattering_mu_s
        empty4 = np.zeros((sr, 2, self.sh, smus, s.scattering_nu, 3))
        self.tables = AtmosphereTables(p, s, self.optical_depth_table(), empty4, empty4, empty4,
                                       np.zeros((sr, smus, 3)), np.zeros((0, 3)), np.zeros((0, sr, smus, 3)))
        rayleigh, mie = self.single_scattering()
        self.tables.rayleigh_single, self.tables.mie_single = rayleigh, mie
        tables = self.tables
        g = p.mie_g

        # The incident field is only ever sampled on the density's rule: dividing the phase
        # functions by their sums over that rule (per sun position) gives the incident single
        # scattering exactly its energy, however sharp the Mie lobe (g -> 1).
        _, cos_t, w_dirs = self.density_directions()
        scale_r = (1.0 / np.sum(rayleigh_phase(cos_t) * w_dirs, axis=1))[:, None]  # (Smus, 1)
        scale_m = (1.0 / np.sum(cornette_shanks_phase(cos_t, g) * w_dirs, axis=1))[:, None]

        def single_radiance(r, mu, mu_s, nu, ground):
            ax = tables.scattering_axes(r, mu, mu_s, nu, ground)
            return (_interpolate(rayleigh, ax) * (scale_r * rayleigh_phase(nu))[..., None]
                    + _interpolate(mie, ax) * (scale_m * cornette_shanks_phase(nu, g))[..., None])

        def table_radiance(table):
            return lambda r, mu, mu_s, nu, ground: _interpolate(table, tables.scattering_axes(r, mu, mu_s, nu, ground))

        def table_irradiance(table):
            def lookup(mu_s_ground):
                return _interpolate(table, [np.zeros(np.shape(mu_s_ground), np.intp),
                                            _axis(self.m.x_mu_s(mu_s_ground), smus)], (1, self.twilight))
            return lookup

        order_radiance = [_single_radiance_mean(self, rayleigh, mie)]
        order_irradiance = []
        order_tables = []
        multiple = np.zeros_like(empty4)
        radiance_lookup = single_radiance
        order_irradiance.append(self.single_scattering_irradiance(rayleigh, mie))
        ground_irradiance = lambda mu_s: self.direct_irradiance(np.full(np.shape(mu_s), self.m.rb), mu_s)  # noqa: E731
        for order in range(2, p.scattering_orders + 1):
            J = self.density(*self.incident_field(radiance_lookup, ground_irradiance))
            delta = self.multiple_scattering(J)
            multiple += delta
            order_radiance.append(delta.mean(axis=(0, 1, 2, 3, 4)))
            if keep_orders:
                order_tables.append(delta)
            ground_irradiance = table_irradiance(order_irradiance[-1])  # order - 1, lights order + 1
            radiance_lookup = table_radiance(delta)
            order_irradiance.append(self.horizontal_irradiance(radiance_lookup))
        order_irradiance = np.stack(order_irradiance)
        tables.multiple = multiple
        tables.irradiance = order_irradiance.sum(axis=0)
        tables.order_radiance = np.stack(order_radiance)
        tables.order_irradiance = order_irradiance
        tables.order_scattering = np.stack(order_tables) if keep_orders and order_tables else None
        return tables


def _single_radiance_mean(pre: _Precomputation, rayleigh, mie) -> np.ndarray:
    """Mean over texels of single-scattering radiance with the phase functions applied: (3,)."""
    nu = np.stack([pre.texel_nu(i) for i in range(pre.s.scattering_r)])
    value = rayleigh * rayleigh_phase(nu)[..., None] + mie * cornette_shanks_phase(nu, pre.p.mie_g)[..., None]
    return value.mean(axis=(0, 1, 2, 3, 4))


# ---------------------------------------------------------------------------------------------
# Rendering-time queries


def _viewer_positions(tables: AtmosphereTables, view_pos, n: int) -> np.ndarray:
    """Planet-centred positions (n, 3). view_pos: scalar or (n,) altitude in metres (above the
    origin), or (n, 3)/(3,) positions in the scene frame (origin on the ground, +Z up)."""
    v = np.asarray(view_pos, dtype=np.float64)
    rb = tables.params.bottom_radius
    if v.ndim == 0 or (v.ndim == 1 and v.shape[0] != 3):
        alt = np.broadcast_to(v, (n,))
        return np.stack([np.zeros(n), np.zeros(n), rb + alt], axis=-1)
    return np.broadcast_to(v, (n, 3)) + np.array([0.0, 0.0, rb])


def sky_radiance(tables: AtmosphereTables, view_pos, view_dirs, sun_dir, return_transmittance: bool = False):
    """Sky radiance (N, 3) in W/m^2/sr/nm (per unit of params.solar_irradiance) along view_dirs.

    view_pos: altitude(s) in metres, or scene positions (N, 3) (origin on the ground, +Z up,
    planet centre at (0, 0, -bottom_radius)). view_dirs: (N, 3) unit. sun_dir: (3,) unit.
    The sun disc itself is not included (see sun_irradiance). Viewers above the top are
    moved along the ray to where it enters; rays that miss the atmosphere give radiance 0 and
    transmittance 1; viewers below the ground are lifted onto it. Reference: GetSkyRadiance.
    With return_transmittance, also T (N, 3) to the top (0 for rays that hit the ground).
    """
    dirs = np.asarray(view_dirs, dtype=np.float64).reshape(-1, 3)
    n = dirs.shape[0]
    sun = np.asarray(sun_dir, dtype=np.float64)
    sun = sun / np.linalg.norm(sun)
    p, m = tables.params, tables.mapping
    cam = _viewer_positions(tables, view_pos, n).copy()
    r = np.linalg.norm(cam, axis=1)
    low = r < m.rb
    cam[low] *= (m.rb / r[low])[:, None]
    r = np.maximum(r, m.rb)
    rmu = np.einsum("ij,ij->i", cam, dirs)
    above = r > m.rt
    # Entry distance into the top sphere for viewers above it: -rmu - sqrt(rmu^2 - (r - rt)(r + rt)).
    disc = rmu * rmu - (r - m.rt) * (r + m.rt)
    root = np.sqrt(np.maximum(disc, 0.0))
    entry = -rmu - root
    enters = above & (disc >= 0.0) & (entry > 0.0)
    missed = above & ~enters
    cam = np.where(enters[:, None], cam + dirs * np.where(enters, entry, 0.0)[:, None], cam)
    r = np.where(above, m.rt, r)
    rmu = np.where(enters, rmu + entry, rmu)
    mu = np.clip(rmu / r, -1.0, 1.0)
    mu_s = np.clip(cam @ sun / r, -1.0, 1.0)
    nu = np.clip(dirs @ sun, -1.0, 1.0)
    ground = ray_hits_ground(r, mu, m.rb)
    ax = tables.scattering_axes(r, mu, mu_s, nu, ground)
    twilight = (3, tables.twilight)  # the mu_s axis
    radiance = (_interpolate(tables.rayleigh_single, ax, twilight) * rayleigh_phase(nu)[:, None]
                + _interpolate(tables.mie_single, ax, twilight) * cornette_shanks_phase(nu, p.mie_g)[:, None]
                + _interpolate(tables.multiple, ax, twilight))
    radiance = np.where(missed[:, None], 0.0, np.maximum(radiance, 0.0))
    if not return_transmittance:
        return radiance
    t = np.where(ground[:, None], 0.0, tables.transmittance_to_top(r, mu))
    return radiance, np.where(missed[:, None], 1.0, t)


def _sun_rays(tables: AtmosphereTables, view_pos, sun_dir):
    """Planet-centred viewer positions (N, 3) moved onto the top boundary along the sun ray
    when above it, their radius and mu_s, and a mask of sun rays that never meet the air."""
    sun = np.asarray(sun_dir, dtype=np.float64).reshape(-1, 3)
    sun = sun / np.linalg.norm(sun, axis=1, keepdims=True)
    v = np.asarray(view_pos, dtype=np.float64)
    count = 1 if (v.ndim == 0 or v.shape == (3,)) else v.shape[0]
    n = max(count, sun.shape[0])
    cam = _viewer_positions(tables, view_pos, n).copy()
    sun = np.broadcast_to(sun, (n, 3))
    m = tables.mapping
    r = np.linalg.norm(cam, axis=1)
    low = r < m.rb
    cam[low] *= (m.rb / r[low])[:, None]
    r = np.maximum(r, m.rb)
    rmu = np.einsum("ij,ij->i", cam, sun)
    above = r > m.rt
    disc = rmu * rmu - (r - m.rt) * (r + m.rt)
    entry = -rmu - np.sqrt(np.maximum(disc, 0.0))
    enters = above & (disc >= 0.0) & (entry > 0.0)
    cam = np.where(enters[:, None], cam + sun * np.where(enters, entry, 0.0)[:, None], cam)
    r = np.where(above, m.rt, r)
    rmu = np.where(enters, rmu + entry, rmu)
    return r, np.clip(rmu / r, -1.0, 1.0), above & ~enters


def sun_transmittance(tables: AtmosphereTables, view_pos, sun_dir) -> np.ndarray:
    """Transmittance (N, 3) from the viewer to the sun, times the fraction of the sun disc
    above the horizon (reference GetTransmittanceToSun). view_pos as in sky_radiance; sun_dir
    (3,) or (N, 3). Viewers in space: 1 if the sun ray misses the atmosphere, else looked up
    where it enters the top boundary."""
    r, mu_s, clear = _sun_rays(tables, view_pos, sun_dir)
    return np.where(clear[:, None], 1.0, tables.transmittance_to_sun(r, mu_s))


def sun_irradiance(tables: AtmosphereTables, view_pos, sun_dir) -> np.ndarray:
    """Direct sun irradiance (N, 3) on a plane facing the sun, W/m^2/nm: F T_sun (the colour of
    the sun disc as it reaches the viewer)."""
    return np.asarray(tables.params.solar_irradiance) * sun_transmittance(tables, view_pos, sun_dir)


def sky_irradiance(tables: AtmosphereTables, view_pos, sun_dir) -> np.ndarray:
    """Indirect sky irradiance (N, 3) on a horizontal plane (W/m^2/nm), from the table; viewers
    above the top get the top boundary's value."""
    sun = np.asarray(sun_dir, dtype=np.float64).reshape(-1, 3)
    sun = sun / np.linalg.norm(sun, axis=1, keepdims=True)
    v = np.asarray(view_pos, dtype=np.float64)
    count = 1 if (v.ndim == 0 or v.shape == (3,)) else v.shape[0]
    n = max(count, sun.shape[0])
    cam = _viewer_positions(tables, view_pos, n)
    r = np.linalg.norm(cam, axis=1)
    mu_s = np.einsum("ij,ij->i", cam, np.broadcast_to(sun, (n, 3))) / r
    m = tables.mapping
    return tables.irradiance_at(np.clip(r, m.rb, m.rt), mu_s)
