"""Sky light for the bake: one sky description, its SH coefficients, their time-of-day fit,
and the static (one time) sky light of lightmap texels by PRT.

Three skies, in Blender's world frame (+X east, +Y north, +Z up), sun azimuth in degrees
clockwise from north, elevation above the horizon (solar.py's conventions):
- 'cie': a CIE S 011 standard general sky (cie.py), 0 below the horizon. Its absolute level
  and colour come from the atmosphere (Chen & Tatarchuk 2009): per colour channel c,
      L_c(w) = Lz_c L(w) / Lz,   Lz_c = E_c / (integral of (L / Lz) cos Z dw)   (cie.py)
  where E_c is the precomputed ground sky irradiance atmosphere.sky_irradiance for the same
  sun, so the sky's horizontal irradiance equals the table's, channel by channel. Colour
  choice: the CIE distribution is achromatic, so every sky direction gets the one colour of
  that irradiance (no blue-zenith / white-horizon gradient); sun below the horizon: the
  distribution of a sun on the horizon, dimmed by the table's twilight irradiance.
- 'atmosphere': atmosphere.sky_radiance seen from `altitude` (Bruneton & Neyret 2008), the sun
  disc excluded (it is the scene's sun light), below the horizon the in-scattered light
  between the viewer and the ground (addon/sky.py's image shows the same function).
- 'uniform': radiance `strength` in every direction, above and below the horizon (Blender's
  plain World colour); a closed-form check for transfer (E = pi sin^2 a in a cone).
Units: W/m^2/sr/nm per atmosphere.AtmosphereParameters.solar_irradiance (R, G, B at 680, 550,
440 nm), times `strength`; E / pi of a lightmap texel is then in the units Blender's sun
strength uses when the sun light is set from atmosphere.sun_irradiance.

SH: real, no Condon-Shortley phase, index l*l + l + m (sh.py). Time of day costs one
polynomial evaluation and one SH rotation about +z (`SkyFit.coefficients`): the sky of a sun
at compass azimuth A is the azimuth-0 sky turned by rotate_z(-A), exactly, because the planet
is symmetric about the viewer's vertical (Habel, Mustata & Wimmer 2008; the talk).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import threading
from dataclasses import dataclass

import numpy as np

from . import atmosphere, cie, prt, sh
from .numerics import TINY
from .photons import bounding_sphere
from .scene import BakeError
from .solar import solar_position, sun_direction
from .texels import orthonormal_basis

SKY_KINDS = ("cie", "atmosphere", "uniform")
WINDOWS = ("none", "hann", "lanczos")
DAY_RANGE_DEG = (0.0, 90.0)  # sun elevations of the shape polynomial
TWILIGHT_DEGREE = 8  # the atmosphere's twilight polynomial, [lowest sun, 0] deg
IRRADIANCE_STEP_DEG = 0.25  # the level table's spacing (log-linear interpolation)
LEVEL_SUBDIVISIONS = 16  # level nodes per cell of the atmosphere's irradiance table
CIE_QUADRATURE = 48  # cie.hemisphere_quadrature nodes in cos Z (4 n^2 directions)
ATMOSPHERE_QUADRATURE = 48  # sh.sphere_quadrature nodes (2 n^2 directions); 0.1% at band 3
MAX_BANDS = 16


def _number(value, what):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise BakeError(f"{what} {value!r} is not a number") from None
    if not math.isfinite(x):
        raise BakeError(f"{what} {value!r} is not finite")
    return x


# AtmosphereParameters fields a spec may override: (name, channels); 0 channels is a scalar.
ATMOSPHERE_FIELDS = {f.name: 3 if isinstance(f.default, tuple) else 0 for f in dataclasses.fields(atmosphere.AtmosphereParameters) if f.name != "wavelengths_nm"}


def _overrides(pairs) -> tuple:
    """atmosphere_overrides as sorted ((name, float or (r, g, b)), ...); a dict, pairs or JSON
    lists in; unknown names and malformed values are a BakeError."""
    items = pairs.items() if isinstance(pairs, dict) else (pairs or ())
    out = {}
    for item in items:
        try:
            name, value = item
        except (TypeError, ValueError):
            raise BakeError(f"atmosphere override {item!r}: expected (name, value)") from None
        if name not in ATMOSPHERE_FIELDS:
            raise BakeError(f"unknown atmosphere parameter {name!r}; choose from {', '.join(ATMOSPHERE_FIELDS)}")
        if ATMOSPHERE_FIELDS[name]:
            values = np.atleast_1d(np.asarray(value, dtype=object))
            if values.shape != (3,):
                raise BakeError(f"atmosphere {name} {value!r}: expected three values (R, G, B)")
            out[name] = tuple(_number(v, f"atmosphere {name}") for v in values)
        elif name == "scattering_orders":
            out[name] = int(_number(value, f"atmosphere {name}"))
        else:
            out[name] = _number(value, f"atmosphere {name}")
    return tuple(sorted(out.items()))


def validate_atmosphere(p: atmosphere.AtmosphereParameters) -> None:
    """A BakeError naming the first parameter that no atmosphere can have."""
    def channels(name, low=0.0, high=math.inf):
        values = np.asarray(getattr(p, name), np.float64)
        if not (np.all(np.isfinite(values)) and np.all(values >= low) and np.all(values <= high)):
            raise BakeError(f"atmosphere {name} {tuple(values)} must lie in [{low:g}, {high:g}]")

    if not p.bottom_radius > 0.0:
        raise BakeError(f"atmosphere bottom_radius {p.bottom_radius:g} m must be positive")
    if not p.top_radius > p.bottom_radius:
        raise BakeError(f"atmosphere top_radius {p.top_radius:g} m must lie above bottom_radius "
                        f"{p.bottom_radius:g} m")
    for name in ("rayleigh_scale_height", "mie_scale_height", "ozone_half_width"):
        if not getattr(p, name) > 0.0:
            raise BakeError(f"atmosphere {name} {getattr(p, name):g} m must be positive")
    for name in ("rayleigh_scattering", "mie_extinction", "ozone_absorption", "solar_irradiance"):
        channels(name)
    channels("mie_single_scattering_albedo", 0.0, 1.0)
    channels("ground_albedo", 0.0, 1.0)
    if not -0.999 <= p.mie_g <= 0.999:
        raise BakeError(f"atmosphere mie_g {p.mie_g:g} must lie in [-0.999, 0.999]")
    if not 1 <= p.scattering_orders <= 32:
        raise BakeError(f"atmosphere scattering_orders {p.scattering_orders} must be 1..32")
    if not 0.0 < p.sun_angular_radius < 0.5:
        raise BakeError(f"atmosphere sun_angular_radius {p.sun_angular_radius:g} rad must lie in (0, 0.5)")
    if not -1.0 <= p.mu_s_min < 0.5:
        raise BakeError(f"atmosphere mu_s_min {p.mu_s_min:g} must lie in [-1, 0.5)")


@dataclass(frozen=True)
class SkySpec:
    """Everything that fixes the sky light of one bake; JSON round-trips (`to_json`).

    kind: 'cie' | 'atmosphere' | 'uniform'. cie_type: 1..15 (12: CIE clear sky).
    sun_elevation_deg, sun_azimuth_deg: the sun (azimuth clockwise from north, +Y).
    atmosphere: a preset of atmosphere.PRESETS; table_sizes: of atmosphere.TABLE_PRESETS;
    altitude: viewer height above the ground, metres (the bake's scene sits at the origin).
    bands: SH bands L (L^2 coefficients). degree: of the time-of-day polynomial.
    window: 'none' | 'hann' | 'lanczos' against ringing (sh.window_weights).
    strength: multiplies the radiance. prt: bake mode, store transfer pages and relight in the
    materials (True) or add the sky at this one time into the lightmap (False).
    latitude, longitude (deg), timezone_hours, date 'YYYY-MM-DD', time_hours (local clock): the
    place and time the sun came from, when it came from one (`from_time`, `at_time`).
    atmosphere_overrides: ((field, value), ...) of atmosphere.AtmosphereParameters replacing the
    preset's values (the Sky panel's own atmosphere); `atmosphere_parameters` applies them.
    interreflection: PRT transfer with one diffuse bounce of sky light (the talk's "GI look");
    the bake turns it on by itself when it has bounces. sun_light: the scene's sun light takes
    its direction, colour and irradiance from the atmosphere (`sun_irradiance`).
    """

    kind: str = "cie"
    cie_type: int = 12
    sun_elevation_deg: float = 45.0
    sun_azimuth_deg: float = 180.0
    atmosphere: str = "earth"
    table_sizes: str = "preview"
    altitude: float = 0.0
    bands: int = 3
    degree: int = 12
    window: str = "none"
    strength: float = 1.0
    prt: bool = False
    latitude: float | None = None
    longitude: float | None = None
    timezone_hours: float = 0.0
    date: str | None = None
    time_hours: float | None = None
    atmosphere_overrides: tuple = ()
    interreflection: bool = False
    sun_light: bool = False

    def __post_init__(self):
        if self.kind not in SKY_KINDS:
            raise BakeError(f"unknown sky {self.kind!r}; choose from {', '.join(SKY_KINDS)}")
        if int(self.cie_type) not in cie.CIE_SKY_TYPES:
            raise BakeError(f"CIE sky type {self.cie_type} is not one of 1..15")
        if self.atmosphere not in atmosphere.PRESETS:
            raise BakeError(f"unknown atmosphere {self.atmosphere!r}; choose from "
                            f"{', '.join(atmosphere.PRESETS)}")
        if self.table_sizes not in atmosphere.TABLE_PRESETS:
            raise BakeError(f"unknown table sizes {self.table_sizes!r}; choose from "
                            f"{', '.join(atmosphere.TABLE_PRESETS)}")
        if not -90.0 <= _number(self.sun_elevation_deg, "sun elevation") <= 90.0:
            raise BakeError(f"sun elevation {self.sun_elevation_deg:g} is outside -90..90 degrees")
        _number(self.sun_azimuth_deg, "sun azimuth")
        if _number(self.altitude, "altitude") < 0.0:
            raise BakeError(f"altitude {self.altitude:g} m is below the ground")
        if not 1 <= int(self.bands) <= MAX_BANDS:
            raise BakeError(f"SH bands {self.bands} must be 1..{MAX_BANDS}")
        if not 1 <= int(self.degree) <= 32:
            raise BakeError(f"polynomial degree {self.degree} must be 1..32")
        if self.window not in WINDOWS:
            raise BakeError(f"unknown SH window {self.window!r}; choose from {', '.join(WINDOWS)}")
        if _number(self.strength, "sky strength") < 0.0:
            raise BakeError(f"sky strength {self.strength:g} is negative")
        object.__setattr__(self, "cie_type", int(self.cie_type))
        object.__setattr__(self, "bands", int(self.bands))
        object.__setattr__(self, "degree", int(self.degree))
        object.__setattr__(self, "sun_azimuth_deg", float(self.sun_azimuth_deg) % 360.0)
        object.__setattr__(self, "atmosphere_overrides", _overrides(self.atmosphere_overrides))
        object.__setattr__(self, "interreflection", bool(self.interreflection))
        object.__setattr__(self, "sun_light", bool(self.sun_light))
        if self.atmosphere_overrides:
            validate_atmosphere(self.atmosphere_parameters())

    def atmosphere_parameters(self) -> atmosphere.AtmosphereParameters:
        """The preset's parameters with atmosphere_overrides applied."""
        base = atmosphere.PRESETS[self.atmosphere]
        return dataclasses.replace(base, **dict(self.atmosphere_overrides)) if self.atmosphere_overrides else base

    def atmosphere_key(self) -> str:
        """The preset's name, or name + parameter hash when the spec overrides any of them."""
        if not self.atmosphere_overrides:
            return self.atmosphere
        return f"{self.atmosphere}+{self.atmosphere_parameters().key()}"

    # -- time of day --

    @classmethod
    def from_time(cls, latitude, longitude, when: str, timezone_hours=0.0, **fields) -> "SkySpec":
        """The sky with the sun of a place and local clock time (solar.solar_position, NOAA,
        refraction included). when: 'YYYY-MM-DD HH:MM'. latitude + north, longitude + east,
        timezone_hours + east of Greenwich. Other SkySpec fields by keyword."""
        try:
            moment = datetime.datetime.strptime(str(when).strip(), "%Y-%m-%d %H:%M")
        except ValueError:
            raise BakeError(f"time {when!r}: expected 'YYYY-MM-DD HH:MM', e.g. '2024-06-21 14:30'") from None
        latitude = _number(latitude, "latitude")
        longitude = _number(longitude, "longitude")
        timezone_hours = _number(timezone_hours, "time zone")
        if not -90.0 <= latitude <= 90.0:
            raise BakeError(f"latitude {latitude:g} is outside -90..90 degrees")
        if not -180.0 <= longitude <= 360.0:
            raise BakeError(f"longitude {longitude:g} is outside -180..360 degrees")
        if not -14.0 <= timezone_hours <= 14.0:
            raise BakeError(f"time zone {timezone_hours:g} h is outside -14..14 hours")
        base = cls(latitude=latitude, longitude=longitude, timezone_hours=timezone_hours,
                   date=moment.strftime("%Y-%m-%d"), **fields)
        return base.at_time(moment.hour + moment.minute / 60.0)

    def at_time(self, hours: float) -> "SkySpec":
        """The same place and date at local clock `hours` (0..24, fractions allowed); a spec
        without a place keeps its sun."""
        if self.latitude is None or self.longitude is None or self.date is None:
            return self
        year, month, day = (int(x) for x in self.date.split("-"))
        hours = _number(hours, "time of day")
        hour = math.floor(hours)
        minute = (hours - hour) * 60.0
        elevation, azimuth = solar_position(self.latitude, self.longitude, year, month, day, hour, minute, 0.0,
                                            self.timezone_hours)
        return dataclasses.replace(self, sun_elevation_deg=float(np.clip(elevation, -90.0, 90.0)),
                                   sun_azimuth_deg=float(azimuth), time_hours=float(hours))

    def with_sun(self, elevation_deg: float, azimuth_deg: float) -> "SkySpec":
        return dataclasses.replace(self, sun_elevation_deg=float(elevation_deg), sun_azimuth_deg=float(azimuth_deg))

    @property
    def sun_direction(self) -> np.ndarray:
        """(3,) unit vector towards the sun, world frame."""
        return sun_direction(self.sun_elevation_deg, self.sun_azimuth_deg)

    # -- storage --

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text) -> "SkySpec":
        """Inverse of to_json; unknown keys (from a newer Zenith) are ignored."""
        data = json.loads(text) if isinstance(text, (str, bytes)) else dict(text)
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})

    def fit_key(self, bands: int | None = None, degree: int | None = None) -> str:
        """What a SkyFit depends on: everything but the sun, time, strength, window and mode."""
        bands = self.bands if bands is None else int(bands)
        degree = self.degree if degree is None else int(degree)
        if self.kind == "uniform":
            return f"uniform/b{bands}"
        parts = [self.kind, self.atmosphere_key(), self.table_sizes, f"{self.altitude:.6g}", f"b{bands}", f"d{degree}"]
        if self.kind == "cie":
            parts.insert(1, f"type{self.cie_type}")
        return "/".join(parts)


# ---------------------------------------------------------------------------------------------
# Atmosphere tables, once per process (and on disk with cache_dir)

_TABLES: dict = {}
_FITS: dict = {}
_LOCK = threading.Lock()


def atmosphere_tables(spec: SkySpec, cache_dir: str | None = None) -> atmosphere.AtmosphereTables:
    """The precomputed tables of spec's atmosphere and table sizes, kept in memory."""
    params = spec.atmosphere_parameters()
    key = (params.key(), spec.table_sizes)
    with _LOCK:
        tables = _TABLES.get(key)
        if tables is None:
            tables = atmosphere.precompute(params, spec.table_sizes, cache_dir)
            _TABLES[key] = tables
    return tables


def lowest_sun_elevation_deg(spec: SkySpec) -> float:
    """Below this sun elevation the sky is black (night): the tables' mu_s_min
    (cos 102 deg for Earth, -12 deg, nautical twilight)."""
    if spec.kind == "uniform":
        return -90.0
    mu_s_min = spec.atmosphere_parameters().mu_s_min
    return float(np.degrees(np.arcsin(np.clip(mu_s_min, -1.0, 1.0))))


def horizontal_irradiance(spec: SkySpec, elevations_deg, cache_dir: str | None = None) -> np.ndarray:
    """The sky's horizontal irradiance (K, 3), W/m^2/nm, for suns at elevations (K,) deg:
    atmosphere.sky_irradiance at spec.altitude, 0 below `lowest_sun_elevation_deg`. Times
    strength: no (a level, not the sky). Uniform sky: pi (radiance 1 above the horizon)."""
    el = np.atleast_1d(np.asarray(elevations_deg, np.float64))
    if spec.kind == "uniform":
        return np.full((len(el), 3), np.pi)
    tables = atmosphere_tables(spec, cache_dir)
    value = atmosphere.sky_irradiance(tables, float(spec.altitude), sun_direction(el, 0.0))
    return np.where((el >= lowest_sun_elevation_deg(spec) - 1e-9)[:, None], value, 0.0)


# ---------------------------------------------------------------------------------------------
# The sky's radiance and its direct SH projection


def _cie_sun(spec: SkySpec, azimuth_deg=None) -> np.ndarray:
    """The CIE distribution's sun: spec's sun, lifted onto the horizon when below it."""
    azimuth = spec.sun_azimuth_deg if azimuth_deg is None else azimuth_deg
    return sun_direction(max(spec.sun_elevation_deg, 0.0), azimuth)


def zenith_radiance(spec: SkySpec, cache_dir: str | None = None) -> np.ndarray:
    """CIE sky: Lz per channel (3,), the factor that turns L / Lz (addon/sky.py's CIE image)
    into radiance, strength included. Other skies: not defined (BakeError)."""
    if spec.kind != "cie":
        raise BakeError(f"zenith radiance is a CIE sky's scale; this sky is {spec.kind!r}")
    e = horizontal_irradiance(spec, spec.sun_elevation_deg, cache_dir)[0]
    relative = cie.horizontal_irradiance_relative(spec.cie_type, _cie_sun(spec), CIE_QUADRATURE)
    return e / relative * spec.strength


def sun_irradiance(spec: SkySpec, elevations_deg=None, cache_dir: str | None = None) -> np.ndarray:
    """The direct sun's irradiance (K, 3) on a plane facing it, W/m^2/nm, strength included:
    top-of-atmosphere solar irradiance x transmittance to the sun at spec.altitude, times the
    fraction of the disc above the horizon (atmosphere.sun_irradiance), for suns at
    elevations_deg (K,) (default spec's own). In the sky's units, so a Blender sun light of this
    strength and colour lights the scene as the sky's sun does. Uniform sky: BakeError (no sun)."""
    if spec.kind == "uniform":
        raise BakeError("a uniform sky has no sun to drive the sun light; choose --sky atmosphere or cie")
    el = np.atleast_1d(np.asarray(spec.sun_elevation_deg if elevations_deg is None else elevations_deg,
                                  np.float64))
    tables = atmosphere_tables(spec, cache_dir)
    return atmosphere.sun_irradiance(tables, float(spec.altitude), sun_direction(el, 0.0)) * spec.strength


def sky_radiance(spec: SkySpec, dirs, cache_dir: str | None = None) -> np.ndarray:
    """Absolute sky radiance (N, 3) at unit world directions dirs (N, 3), strength included:
    the function `sky_sh` projects. W/m^2/sr/nm (module docstring)."""
    d = np.asarray(dirs, np.float64).reshape(-1, 3)
    if spec.kind == "uniform":
        return np.full((len(d), 3), float(spec.strength))
    if spec.kind == "cie":
        return cie.relative_luminance(d, _cie_sun(spec), spec.cie_type)[:, None] * zenith_radiance(spec, cache_dir)
    tables = atmosphere_tables(spec, cache_dir)
    return atmosphere.sky_radiance(tables, float(spec.altitude), d, spec.sun_direction) * spec.strength


def _shape_at_azimuth_zero(spec: SkySpec, elevation_deg: float, bands: int, cache_dir=None) -> np.ndarray:
    """SH (bands^2, C) of the sky for a sun at azimuth 0 divided by its horizontal irradiance
    (C = 1 for CIE, grey; 3 for the atmosphere); strength and window not applied."""
    if spec.kind == "cie":
        sun = sun_direction(max(elevation_deg, 0.0), 0.0)
        return cie.project_sky_sh(spec.cie_type, bands, sun, "horizontal", CIE_QUADRATURE)[:, None]
    if spec.kind == "uniform":
        out = np.zeros((bands * bands, 1))
        out[0, 0] = np.sqrt(4.0 * np.pi) / np.pi  # radiance 1 over the sphere, E_h = pi
        return out
    tables = atmosphere_tables(spec, cache_dir)
    dirs, weights = sh.sphere_quadrature(ATMOSPHERE_QUADRATURE)
    values = atmosphere.sky_radiance(tables, float(spec.altitude), dirs, sun_direction(elevation_deg, 0.0))
    level = atmosphere.sky_irradiance(tables, float(spec.altitude), sun_direction(elevation_deg, 0.0))[0]
    return sh.project(values, dirs, weights, bands) / np.maximum(level, TINY)


def _finish(spec: SkySpec, coefficients: np.ndarray) -> np.ndarray:
    """Strength and window, as every path applies them: (K, 3) float64."""
    c = np.asarray(coefficients, np.float64) * spec.strength
    if spec.window != "none":
        c = sh.window(c, kind=spec.window)
    return c


def project_sky_sh(spec: SkySpec, bands: int | None = None, cache_dir: str | None = None) -> np.ndarray:
    """SH coefficients (bands^2, 3) of `sky_radiance` for spec's own sun, by direct quadrature
    (no polynomial): CIE on cie.hemisphere_quadrature, the atmosphere on sh.sphere_quadrature.
    The reference the time-of-day fit is measured against."""
    bands = spec.bands if bands is None else int(bands)
    if spec.kind == "uniform":
        out = np.zeros((bands * bands, 3))
        out[0] = np.sqrt(4.0 * np.pi)
        return _finish(spec, out)
    if spec.kind == "cie":
        shape = cie.project_sky_sh(spec.cie_type, bands, _cie_sun(spec), "horizontal", CIE_QUADRATURE)[:, None]
        level = horizontal_irradiance(spec, spec.sun_elevation_deg, cache_dir)[0]
        return _finish(spec, shape * level[None, :])
    tables = atmosphere_tables(spec, cache_dir)
    dirs, weights = sh.sphere_quadrature(ATMOSPHERE_QUADRATURE)
    values = atmosphere.sky_radiance(tables, float(spec.altitude), dirs, spec.sun_direction)
    if spec.sun_elevation_deg < lowest_sun_elevation_deg(spec):
        values = np.zeros_like(values)
    return _finish(spec, sh.project(values, dirs, weights, bands))


# ---------------------------------------------------------------------------------------------
# Time-of-day fit


@dataclass
class SkyFit:
    """SH of a sky against sun elevation, for sun azimuth 0 (turn with `coefficients`).

    The sky is level x shape: shape = SH / horizontal irradiance, a Chebyshev polynomial per
    coefficient and channel over the day, elevation in [e0, e1] = DAY_RANGE_DEG mapped to
    x = (2 e - e0 - e1) / (e1 - e0); below the horizon the atmosphere's shape has a second
    polynomial over twilight, [the lowest sun, e0] (one polynomial over both misses by 30% at
    the horizon, measured), and the CIE shape stays that of e0 (its sun sits on the horizon). The level
    (horizontal sky irradiance, W/m^2/nm) is tabulated every IRRADIANCE_STEP_DEG and at
    LEVEL_SUBDIVISIONS points per cell of the atmosphere's irradiance table, and interpolated
    log-linearly: that table is interpolated piecewise in its mu_s coordinate and spans six decades
    through twilight, where no low polynomial follows it (measured: log-Chebyshev of degree
    8..20 over [-12, 90] deg misses by 40-140%).

    chebyshev: (degree + 1, bands^2, C) float64, C = 1 (grey CIE) or 3 (atmosphere).
    level_elevations_deg: (M,); level: (M, 3); 0 below level_elevations_deg[0] (night).
    fit_error: max over the fit's elevations of |fit - samples| / |samples| (Euclidean norm over
    all coefficients and channels). holdout_error: the same for level x shape against the
    direct projection (`project_sky_sh`) at elevations midway between fit nodes. level_error:
    max relative error of the interpolated level midway between its nodes (daytime).
    twilight: (twilight degree + 1, bands^2, 3) over twilight_range_deg, or None; twilight_error:
    its holdout error (as holdout_error) midway between its nodes.
    """

    kind: str
    key: str
    bands: int
    degree: int
    elevation_range_deg: tuple
    chebyshev: np.ndarray
    level_elevations_deg: np.ndarray
    level: np.ndarray
    fit_error: float
    holdout_error: float
    level_error: float
    sun_level: np.ndarray | None = None  # (M, 3) sun_irradiance at level_elevations_deg, strength 1
    twilight: np.ndarray | None = None
    twilight_range_deg: tuple | None = None
    twilight_error: float = 0.0

    def _interpolate(self, table: np.ndarray, elevation_deg: float) -> np.ndarray:
        el = float(elevation_deg)
        nodes = self.level_elevations_deg
        if el < nodes[0] - 1e-9:
            return np.zeros(3)
        el = min(el, float(nodes[-1]))
        positive = table > 0.0
        out = np.empty(3)
        for c in range(3):
            if positive[:, c].all():
                out[c] = np.exp(np.interp(el, nodes, np.log(table[:, c])))
            else:
                out[c] = np.interp(el, nodes, table[:, c])
        return out

    def horizontal_irradiance(self, elevation_deg: float) -> np.ndarray:
        """Interpolated level (3,) at one sun elevation (deg); 0 below the table (night)."""
        return self._interpolate(self.level, elevation_deg)

    def sun_irradiance(self, elevation_deg: float, strength: float = 1.0) -> np.ndarray | None:
        """Interpolated direct sun irradiance (3,) (`sun_irradiance`), or None when the fit
        has no sun table (uniform sky, or a fit stored by an older Zenith)."""
        if self.sun_level is None:
            return None
        return self._interpolate(self.sun_level, elevation_deg) * float(strength)

    def shape(self, elevation_deg: float) -> np.ndarray:
        """Polynomial shape (bands^2, C) at azimuth 0."""
        e0, e1 = self.elevation_range_deg
        table = self.chebyshev
        if self.twilight is not None and float(elevation_deg) < e0:
            table, (e0, e1) = self.twilight, self.twilight_range_deg
        el = float(np.clip(elevation_deg, e0, e1))
        x = (2.0 * el - e0 - e1) / (e1 - e0) if e1 > e0 else 0.0
        k, c = table.shape[1:]
        return np.polynomial.chebyshev.chebval(x, table.reshape(len(table), -1)).reshape(k, c)

    def coefficients(self, elevation_deg: float, azimuth_deg: float = 0.0, strength: float = 1.0,
                     window: str = "none") -> np.ndarray:
        """Sky SH (bands^2, 3) for a sun at (elevation, compass azimuth) in degrees: one
        polynomial evaluation, the level lookup, and rotate_z(-azimuth) (sh.rotate_z)."""
        c = self.shape(elevation_deg) * self.horizontal_irradiance(elevation_deg)[None, :]
        c = sh.rotate_z(c, -math.radians(float(azimuth_deg))) * float(strength)
        return sh.window(c, kind=window) if window != "none" else c

    def for_spec(self, spec: SkySpec) -> np.ndarray:
        """`coefficients` for spec's sun, strength and window."""
        return self.coefficients(spec.sun_elevation_deg, spec.sun_azimuth_deg, spec.strength, spec.window)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "key": self.key, "bands": self.bands, "degree": self.degree,
                "elevation_range_deg": list(self.elevation_range_deg), "chebyshev": self.chebyshev.tolist(),
                "level_elevations_deg": self.level_elevations_deg.tolist(), "level": self.level.tolist(),
                "fit_error": self.fit_error, "holdout_error": self.holdout_error, "level_error": self.level_error,
                "sun_level": None if self.sun_level is None else self.sun_level.tolist(),
                "twilight": None if self.twilight is None else self.twilight.tolist(),
                "twilight_range_deg": None if self.twilight_range_deg is None else list(self.twilight_range_deg),
                "twilight_error": self.twilight_error}

    @classmethod
    def from_dict(cls, data: dict) -> "SkyFit":
        return cls(data["kind"], data["key"], int(data["bands"]), int(data["degree"]),
                   tuple(data["elevation_range_deg"]), np.asarray(data["chebyshev"], np.float64),
                   np.asarray(data["level_elevations_deg"], np.float64), np.asarray(data["level"], np.float64),
                   float(data["fit_error"]), float(data["holdout_error"]), float(data["level_error"]),
                   None if data.get("sun_level") is None else np.asarray(data["sun_level"], np.float64),
                   None if data.get("twilight") is None else np.asarray(data["twilight"], np.float64),
                   None if data.get("twilight_range_deg") is None else tuple(data["twilight_range_deg"]),
                   float(data.get("twilight_error", 0.0)))


def _fit_shape(spec: SkySpec, nodes, elevation_range, degree: int, bands: int, cache_dir=None):
    """Chebyshev coefficients (degree + 1, bands^2, 3) of the atmosphere's shape over
    elevation_range, fitted at nodes (deg), and the fit's error at the nodes."""
    e0, e1 = elevation_range
    samples = np.stack([_shape_at_azimuth_zero(spec, e, bands, cache_dir) for e in nodes])
    x = (2.0 * nodes - e0 - e1) / (e1 - e0)
    flat = samples.reshape(len(nodes), -1)
    chebyshev = np.polynomial.chebyshev.chebfit(x, flat, degree).reshape(degree + 1, bands * bands, 3)
    fitted = np.polynomial.chebyshev.chebval(x, chebyshev.reshape(degree + 1, -1)).T
    return chebyshev, float(np.max(np.linalg.norm(fitted - flat, axis=1) / np.linalg.norm(flat, axis=1)))


def _table_kinks_deg(spec: SkySpec, low: float, cache_dir=None) -> np.ndarray:
    """Sun elevations (deg) of the irradiance table's mu_s nodes and LEVEL_SUBDIVISIONS steps
    between them: the level is interpolated piecewise in the table's mu_s coordinate (linearly
    by day, geometrically between nodes both below the horizon), so between these nodes it is
    smooth (log-linear interpolation stays second order), and they crowd near the horizon as
    the table's coordinate does, where the level changes fastest."""
    tables = atmosphere_tables(spec, cache_dir)
    x = np.linspace(0.0, 1.0, (tables.irradiance.shape[1] - 1) * LEVEL_SUBDIVISIONS + 1)
    kinks = np.degrees(np.arcsin(np.clip(tables.mapping.mu_s_of_x(x), -1.0, 1.0)))
    return kinks[(kinks > low) & (kinks < 90.0)]


def _chebyshev_nodes(e0: float, e1: float, count: int) -> np.ndarray:
    """Chebyshev-Lobatto elevations on [e0, e1]: dense near the ends, where the sky changes
    fastest (the horizon) and where a polynomial fit is least constrained."""
    return 0.5 * (e0 + e1) - 0.5 * (e1 - e0) * np.cos(np.pi * np.arange(count) / (count - 1))


def cached_fit(key: str) -> SkyFit | None:
    """The fit of this `SkySpec.fit_key` this process already has, or None."""
    with _LOCK:
        return _FITS.get(key)


def keep_fit(fit: SkyFit) -> None:
    """Remember a fit (e.g. one read back from a saved scene) under its key."""
    with _LOCK:
        _FITS[fit.key] = fit


def sky_fit_table(spec: SkySpec, bands: int | None = None, degree: int | None = None,
                  cache_dir: str | None = None) -> SkyFit:
    """The time-of-day table of spec's sky (its sun ignored): per SH coefficient (and channel)
    a Chebyshev polynomial in sun elevation at azimuth 0, the level table, and the measured
    errors (SkyFit). CIE shapes come from cie.fit_sky_sh; atmosphere shapes are projected
    here. Kept in memory per `SkySpec.fit_key`."""
    bands = spec.bands if bands is None else int(bands)
    degree = spec.degree if degree is None else int(degree)
    key = spec.fit_key(bands, degree)
    with _LOCK:
        cached = _FITS.get(key)
    if cached is not None:
        return cached
    e0, e1 = DAY_RANGE_DEG
    low = lowest_sun_elevation_deg(spec)
    if spec.kind == "uniform":
        shape = _shape_at_azimuth_zero(spec, 0.0, bands)
        fit = SkyFit("uniform", key, bands, 0, (e0, e1), shape[None], np.array([-90.0, 90.0]),
                     np.full((2, 3), np.pi), 0.0, 0.0, 0.0)
        with _LOCK:
            _FITS[key] = fit
        return fit

    # Level table: exact at its nodes; measure the interpolation midway, in daytime.
    count = int(round((90.0 - low) / IRRADIANCE_STEP_DEG)) + 1
    level_nodes = np.union1d(np.linspace(low, 90.0, count), _table_kinks_deg(spec, low, cache_dir))
    level = horizontal_irradiance(spec, level_nodes, cache_dir)

    nodes = _chebyshev_nodes(e0, e1, 2 * degree + 3)
    mid = 0.5 * (nodes[1:] + nodes[:-1])
    if spec.kind == "cie":
        shape_fit = cie.fit_sky_sh(spec.cie_type, bands, nodes, degree, "horizontal", CIE_QUADRATURE)
        chebyshev = shape_fit.chebyshev[:, :, None]
        fit_error = shape_fit.fit_error
    else:
        chebyshev, fit_error = _fit_shape(spec, nodes, (e0, e1), degree, bands, cache_dir)
    twilight = twilight_error = twilight_nodes = None
    if spec.kind == "atmosphere" and low < e0:
        twilight_degree = min(degree, TWILIGHT_DEGREE)
        twilight_nodes = _chebyshev_nodes(low, e0, 2 * twilight_degree + 3)
        twilight, twilight_error = _fit_shape(spec, twilight_nodes, (low, e0), twilight_degree, bands, cache_dir)
        fit_error = max(fit_error, twilight_error)
    sun_level = sun_irradiance(dataclasses.replace(spec, strength=1.0), level_nodes, cache_dir)
    fit = SkyFit(spec.kind, key, bands, degree, (e0, e1), chebyshev, level_nodes, level, fit_error, 0.0, 0.0,
                 sun_level, twilight, None if twilight is None else (low, e0))

    level_mid = 0.5 * (level_nodes[1:] + level_nodes[:-1])
    day = level_mid >= 0.0
    exact_mid = horizontal_irradiance(spec, level_mid[day], cache_dir)
    interpolated = np.stack([fit.horizontal_irradiance(e) for e in level_mid[day]])
    fit.level_error = float(np.max(np.abs(interpolated / exact_mid - 1.0)))
    plain = dataclasses.replace(spec, strength=1.0, window="none")
    errors = []
    for e in mid:
        truth = project_sky_sh(plain.with_sun(e, 0.0), bands, cache_dir)
        errors.append(np.linalg.norm(fit.coefficients(e) - truth) / np.linalg.norm(truth))
    fit.holdout_error = float(max(errors))
    if twilight is not None:
        fit.twilight_error = float(max(
            np.linalg.norm(fit.coefficients(e) - (truth := project_sky_sh(plain.with_sun(e, 0.0), bands, cache_dir)))
            / np.linalg.norm(truth) for e in 0.5 * (twilight_nodes[1:] + twilight_nodes[:-1])))
    with _LOCK:
        _FITS[key] = fit
    return fit


def sky_sh(spec: SkySpec, bands: int | None = None, cache_dir: str | None = None, fit: SkyFit | None = None
           ) -> np.ndarray:
    """SH coefficients (bands^2, 3) of the sky radiance of spec (strength and window applied).

    CIE: through the time-of-day fit (`sky_fit_table`, built once and kept), so a new time of
    day costs one polynomial evaluation and a rotation about z; its error against the direct
    projection is the fit's holdout_error. Atmosphere: projected directly (sh.sphere_quadrature
    x atmosphere.sky_radiance) unless a fit is given. Uniform: exact.
    """
    bands = spec.bands if bands is None else int(bands)
    if fit is None and spec.kind == "cie":
        fit = sky_fit_table(spec, bands, cache_dir=cache_dir)
    if fit is not None:
        c = fit.for_spec(spec)
        if c.shape[0] < bands * bands:
            raise BakeError(f"the sky fit holds {fit.bands} SH bands, {bands} were asked for")
        return c[:bands * bands]
    return project_sky_sh(spec, bands, cache_dir)


# ---------------------------------------------------------------------------------------------
# Static sky light by PRT


def static_sky_light(tracer, points, normals, geometric_normals, spec: SkySpec, bands: int | None = None,
                     rays: int = 64, rng=None, interreflection=None, cache_dir: str | None = None,
                     traced: bool = False):
    """E / pi (N, 3) float32 from the sky of spec at its one time, and the transfer it came from.

    tracer: raytrace.Tracer of the occluders. points (N, 3) world, metres; normals (N, 3) unit
    shading normals; geometric_normals (N, 3) unit, on the shading normal's side (as
    kernels/lightmap.py's bake() computes them). bands: SH bands (default spec.bands); rays per
    texel; rng: numpy Generator (default seeded 0); interreflection: as prt.transfer_vectors.
    Returns (light (N, 3) float32 E / pi, transfer (N, bands^2) or (N, bands^2, 3) float32).
    E = dot(transfer, sky_sh(spec)) (Sloan, Kautz & Snyder 2002), so storing the transfer lets
    any later sky relight the same texels with prt.sky_irradiance.  traced: a sky that will not
    be relit: its directly visible light is traced against the sky radiance itself (no SH
    ringing or blur), SH carries only its interreflected bounce, and the transfer returned
    is None.
    """
    bands = spec.bands if bands is None else int(bands)
    rng = np.random.default_rng(0) if rng is None else rng
    if traced:
        light = traced_sky_light(tracer, points, normals, geometric_normals, spec, rays, rng, cache_dir)
        if interreflection is not None:
            bounce = prt.transfer_vectors(tracer, points, normals, geometric_normals, bands, rays, rng,
                                          interreflection, bounce_only=True)
            light = light + prt.sky_irradiance(bounce, sky_sh(spec, bands, cache_dir))
        return light.astype(np.float32), None
    transfer = prt.transfer_vectors(tracer, points, normals, geometric_normals, bands, rays, rng, interreflection)
    light = prt.sky_irradiance(transfer, sky_sh(spec, bands, cache_dir))
    return light, transfer


TRACED_SKY_RAYS_PER_CHUNK = 1 << 18


def traced_sky_light(tracer, points, normals, geometric_normals, spec: SkySpec, rays: int, rng,
                     cache_dir: str | None = None) -> np.ndarray:
    """E / pi (N, 3) of the sky seen directly, by stratified cosine-weighted rays against its
    radiance (pdf cos / pi, so E / pi is the mean of L V over the rays); directions below the
    geometric horizon are blocked.  Chunks of texels bound the rays held at once."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    geo = np.asarray(geometric_normals, np.float64).reshape(-1, 3)
    out = np.zeros((len(points), 3))
    step = max(1, TRACED_SKY_RAYS_PER_CHUNK // max(int(rays), 1))
    for start in range(0, len(points), step):
        sl = slice(start, min(start + step, len(points)))
        origins, dirs, above = prt.cosine_rays(tracer, points[sl], normals[sl], geo[sl], rays, rng)
        escaped = np.flatnonzero(above & ~tracer.occluded(origins, dirs))
        radiance = np.zeros((len(dirs), 3))
        radiance[escaped] = np.clip(np.nan_to_num(sky_radiance(spec, dirs[escaped], cache_dir)), 0.0, None)
        out[sl] = radiance.reshape(-1, rays, 3).mean(axis=1)
    return out


# ---------------------------------------------------------------------------------------------
# Photons from the sky (its second and later bounces)


class SkyPhotonSource:
    """The sky as a photon source for kernels/photons.py (Jensen 2001, sec. 5.1.4, lights far
    away: photons leave a disc that covers the scene's bounding sphere, perpendicular to their
    direction).

    Directions: the sky's radiance on `resolution` x 2 `resolution` cells of equal solid angle
    (rows uniform in z, columns in azimuth; dw = 4 pi / cells), a cell drawn with probability
    p_i proportional to its radiance summed over channels, the direction uniform inside it.
    A photon from sky direction w travels along -w from a point uniform on the disc of radius R
    (the bounding sphere's) centred 2 R out along w; it carries
        flux_c = L_c(w_i) dw pi R^2 / (p_i n),
    so the flux crossing any plane inside the sphere is the sky's irradiance on it. The sun disc
    is not part of the sky (it is the scene's sun light). The whole sphere of directions counts,
    as for PRT transfer: what lies below the horizon is blocked by the level's own ground.
    """

    kind = "SKY"
    name = "sky"
    casts_shadows = True

    def __init__(self, spec: SkySpec, resolution: int = 64, cache_dir: str | None = None):
        self._bounding_sphere = bounding_sphere
        rows, cols = int(resolution), 2 * int(resolution)
        self.z_edges = np.linspace(-1.0, 1.0, rows + 1)
        self.phi_edges = np.linspace(0.0, 2.0 * np.pi, cols + 1)
        z = 0.5 * (self.z_edges[1:] + self.z_edges[:-1])
        phi = 0.5 * (self.phi_edges[1:] + self.phi_edges[:-1])
        zz, pp = np.meshgrid(z, phi, indexing="ij")
        s = np.sqrt(np.maximum(1.0 - zz * zz, 0.0))
        dirs = np.stack([s * np.cos(pp), s * np.sin(pp), zz], axis=-1).reshape(-1, 3)
        self.radiance = np.clip(np.nan_to_num(sky_radiance(spec, dirs, cache_dir)), 0.0, None)
        self.cols = cols
        self.solid_angle = 4.0 * np.pi / (rows * cols)
        weight = self.radiance.sum(axis=1)
        self.probability = weight / weight.sum() if weight.sum() > 0 else weight
        # sum over cells of L dw: what a disc of unit area facing each direction gathers.
        self.power = (self.radiance * self.solid_angle).sum(axis=0)

    def photon_flux(self, scene_bounds) -> np.ndarray:
        """(3,) W the sky sends through the scene's bounding disc: pi R^2 sum L dw."""
        _, radius = self._bounding_sphere(scene_bounds)
        return self.power * np.pi * radius * radius

    def sample_photons(self, n: int, rng, scene_bounds):
        """n photons: origins (n, 3), unit directions (n, 3), flux (n, 3) W each."""
        centre, radius = self._bounding_sphere(scene_bounds)
        if n <= 0 or not self.probability.sum() > 0:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
        cell = rng.choice(len(self.probability), size=n, p=self.probability)
        row, col = np.divmod(cell, self.cols)
        u = rng.random((n, 4))
        z = self.z_edges[row] + u[:, 0] * (self.z_edges[row + 1] - self.z_edges[row])
        phi = self.phi_edges[col] + u[:, 1] * (self.phi_edges[col + 1] - self.phi_edges[col])
        s = np.sqrt(np.maximum(1.0 - z * z, 0.0))
        towards_sky = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=-1)
        a, b = orthonormal_basis(towards_sky)
        r = radius * np.sqrt(u[:, 2])
        t = 2.0 * np.pi * u[:, 3]
        origins = (centre + 2.0 * radius * towards_sky + a * (r * np.cos(t))[:, None]
                   + b * (r * np.sin(t))[:, None])
        flux = (self.radiance[cell] * self.solid_angle * np.pi * radius * radius
                / (self.probability[cell][:, None] * n))
        return origins, -towards_sky, flux

