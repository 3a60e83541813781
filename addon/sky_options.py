"""The sky's command-line options, all parsed here: the `sky` command (an EXR of one sun's sky)
and the `bake` command's sky options (a kernels.skylight.SkySpec). Every bad value is a one-line
BakeError whatever parser class holds the option."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile

from ..kernels import atmosphere as atmosphere_model
from ..kernels import cie, skylight
from ..kernels.scene import BakeError
from . import sky_world


# ---------------------------------------------------------------------------------------------
# Numbers, the sun and the place


def parse_number(text, what, kind=float):
    """text as a finite number of `kind`, else a BakeError naming `what`."""
    try:
        value = kind(str(text).strip())
    except ValueError:
        raise BakeError(f"{what} {text!r} is not a number") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise BakeError(f"{what} {text!r} is not finite")
    return value


def parse_sun(text) -> tuple[float, float]:
    """'ELEVATION,AZIMUTH' in degrees -> (elevation in [-90, 90], azimuth in [0, 360))."""
    parts = str(text).split(",")
    if len(parts) != 2:
        raise BakeError(f"--sun {text!r}: expected ELEVATION,AZIMUTH in degrees, e.g. 30,135")
    elevation = parse_number(parts[0], "--sun elevation")
    azimuth = parse_number(parts[1], "--sun azimuth")
    if not -90.0 <= elevation <= 90.0:
        raise BakeError(f"--sun elevation {elevation:g} is outside -90..90 degrees")
    return elevation, azimuth % 360.0


def _parse_location(text) -> tuple[float, float, float]:
    """'LAT,LON[,TZ]' -> (degrees north, degrees east, hours east of Greenwich)."""
    parts = str(text).split(",")
    if len(parts) not in (2, 3):
        raise BakeError(f"--location {text!r}: expected LAT,LON or LAT,LON,TZ in degrees and hours")
    lat = parse_number(parts[0], "--location latitude")
    lon = parse_number(parts[1], "--location longitude")
    tz = parse_number(parts[2], "--location time zone") if len(parts) == 3 else 0.0
    if not -90.0 <= lat <= 90.0:
        raise BakeError(f"--location latitude {lat:g} is outside -90..90 degrees")
    if not -180.0 <= lon <= 360.0:
        raise BakeError(f"--location longitude {lon:g} is outside -180..360 degrees")
    if not -14.0 <= tz <= 14.0:
        raise BakeError(f"--location time zone {tz:g} is outside -14..14 hours")
    return lat, lon, tz



# ---------------------------------------------------------------------------------------------
# The `sky` command: zenith sky --out sky.exr [...]


def add_sky_parser(subparsers):
    """Add the `sky` command to an argparse subparsers object; values are checked by run_sky,
    so every bad value is a one-line BakeError whatever parser class holds it."""
    s = subparsers.add_parser("sky", help="write the sky for one sun as an equirectangular EXR")
    s.add_argument("--out", required=True, metavar="SKY.exr", help="EXR file to write")
    s.add_argument("--resolution", default="1024", metavar="W", help="image width in pixels (height W/2)")
    s.add_argument("--sky", default=None, metavar="atmosphere|cie", help="sky model (default atmosphere)")
    s.add_argument("--cie-type", default=None, metavar="N", help="CIE standard sky 1..15 (default 12, clear)")
    s.add_argument("--sun", default="45,180", metavar="E,A",
                   help="sun elevation and azimuth in degrees, azimuth clockwise from north (+Y); "
                        "a sun below the horizon needs the = form: --sun=-6,270")
    s.add_argument("--altitude", default=None, metavar="METRES", help="viewer altitude (atmosphere)")
    s.add_argument("--atmosphere", default=None, metavar="NAME",
                   help=f"atmosphere preset: {', '.join(atmosphere_model.PRESETS)} (default earth)")
    s.add_argument("--tables", default="preview", metavar="SIZE",
                   help=f"atmosphere table sizes: {', '.join(atmosphere_model.TABLE_PRESETS)}")
    s.add_argument("--cache-dir", default=None, metavar="DIR",
                   help="where atmosphere tables are cached (default: the system's temporary folder)")
    return s


def run_sky(args) -> int:
    """The `sky` command: write the EXR, print one line to stderr, return 0 (BakeError on bad input)."""
    sky = args.sky
    if sky is None:
        sky = "cie" if args.cie_type is not None else "atmosphere"
    if sky not in sky_world.SKY_KINDS:
        raise BakeError(f"--sky {sky!r}: choose from {', '.join(sky_world.SKY_KINDS)}")
    width = parse_number(args.resolution, "--resolution", int)
    if not (8 <= width <= 32768) or width % 2:
        raise BakeError(f"--resolution {width} must be an even width from 8 to 32768 pixels")
    elevation, azimuth = parse_sun(args.sun)
    cie_type = None
    if sky == "cie":
        if args.altitude is not None or args.atmosphere is not None:
            raise BakeError("--altitude and --atmosphere apply to --sky atmosphere, not cie")
        cie_type = 12 if args.cie_type is None else parse_number(args.cie_type, "--cie-type", int)
        if cie_type not in cie.CIE_SKY_TYPES:
            raise BakeError(f"--cie-type {cie_type} is not one of 1..15")
    elif args.cie_type is not None:
        raise BakeError("--cie-type needs --sky cie")
    altitude = 0.0 if args.altitude is None else parse_number(args.altitude, "--altitude")
    if altitude < 0:
        raise BakeError(f"--altitude {altitude:g} is below the ground")
    name = args.atmosphere or "earth"
    if sky == "atmosphere":
        sky_world.atmosphere_parameters(name)
    tables = getattr(args, "tables", "preview") or "preview"
    if tables not in atmosphere_model.TABLE_PRESETS:
        raise BakeError(f"--tables {tables!r}: choose from {', '.join(atmosphere_model.TABLE_PRESETS)}")
    cache_dir = getattr(args, "cache_dir", None) or os.path.join(tempfile.gettempdir(), "zenith", "atmosphere")
    model = sky_world.SkyModel(sky, cie_type=cie_type, atmosphere=name, altitude=altitude, table_sizes=tables,
                               cache_dir=cache_dir)
    pixels = sky_world.sky_image(model, width, elevation, azimuth)
    path = sky_world.write_sky_exr(args.out, pixels)
    what = f"CIE type {cie_type}" if sky == "cie" else f"{name} atmosphere at {altitude:g} m"
    print(f"zenith: wrote {what}, sun elevation {elevation:g} azimuth {azimuth:g} deg, "
          f"{width}x{width // 2} to {path}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------------------
# The `bake` command's sky options


def add_bake_sky_options(bake_parser: argparse.ArgumentParser) -> None:
    """Add the sky options to the `bake` parser. Values are checked by `spec_from_args`, so
    every bad value is a one-line BakeError whatever parser class holds them."""
    g = bake_parser.add_argument_group("sky")
    g.add_argument("--sky", default=None, metavar="none|atmosphere|cie",
                   help="sky light (default: the scene's Zenith sky, else none)")
    g.add_argument("--cie-type", default=None, metavar="1..15", help="CIE standard general sky (12: clear)")
    g.add_argument("--sun", default=None, metavar="ELEVATION,AZIMUTH",
                   help="sun in degrees, azimuth clockwise from north (+Y); below the horizon: --sun=-6,270")
    g.add_argument("--time", default=None, metavar="'YYYY-MM-DD HH:MM'", help="local clock time (needs --location)")
    g.add_argument("--location", default=None, metavar="LAT,LON[,TZ]",
                   help="degrees north and east, time zone hours east of Greenwich (default 0)")
    g.add_argument("--atmosphere", default=None, metavar="NAME",
                   help=f"atmosphere preset: {', '.join(atmosphere_model.PRESETS)} (default earth)")
    g.add_argument("--sky-bands", default=None, metavar="L", help="SH bands of the sky light (default 3)")
    g.add_argument("--prt", action="store_true",
                   help="store transfer pages and relight the sky in the materials (time of day without re-bake)")
    g.add_argument("--sky-bounce", action="store_true",
                   help="one diffuse bounce of sky light (on by itself with --bounces 1 or more)")
    g.add_argument("--sun-light", action="store_true",
                   help="drive the scene's sun light from the atmosphere: direction, colour, irradiance")



# The bake's sky options besides --sky: values (None when not given) and flags -> SkySpec fields.
_VALUE_OPTIONS = ("cie_type", "sun", "time", "location", "atmosphere", "sky_bands")
_FLAG_FIELDS = (("prt", "prt"), ("sky_bounce", "interreflection"), ("sun_light", "sun_light"))


def spec_from_args(args, default: skylight.SkySpec | None = None, table_sizes: str | None = None):
    """The SkySpec the bake's sky options ask for, or None for no sky light.

    --sky none: None. No --sky: the scene's sky (default) with the given options applied, or,
    with no scene sky, 'cie' if --cie-type is given, 'atmosphere' if any other sky option is,
    else None. --sun and --time exclude each other; --time needs --location. table_sizes: the
    atmosphere tables of a sky made here (the bake preset's; a scene sky keeps its own).
    """
    values = {name: getattr(args, name, None) for name in _VALUE_OPTIONS}
    flags = {name: bool(getattr(args, name, False)) for name, _ in _FLAG_FIELDS}
    kind = _sky_kind(getattr(args, "sky", None), values, flags, default)
    if kind is None:
        return None
    fields = {} if default is None else dict(json.loads(default.to_json()))
    if default is None and table_sizes is not None:
        fields["table_sizes"] = table_sizes
    fields["kind"] = kind
    fields.update(_model_fields(kind, values, flags))
    return _spec_with_sun(fields, values["sun"], values["time"], values["location"])


def _sky_kind(text, values: dict, flags: dict, default) -> str | None:
    """'atmosphere', 'cie' or None (no sky light) from --sky and what else is given."""
    others = any(values[name] is not None for name in _VALUE_OPTIONS if name != "cie_type") or any(flags.values())
    if text is not None:
        kind = str(text).strip().lower()
        if kind == "none":
            if values["cie_type"] is not None or others:
                raise BakeError("--sky none takes no other sky options")
            return None
        if kind not in ("atmosphere", "cie"):
            raise BakeError(f"--sky {text!r}: choose from none, atmosphere, cie")
        return kind
    if default is not None:
        return default.kind
    if values["cie_type"] is not None:
        return "cie"
    return "atmosphere" if others else None


def _model_fields(kind: str, values: dict, flags: dict) -> dict:
    """SkySpec fields of --cie-type, --atmosphere, --sky-bands and the flags."""
    fields = {}
    if values["cie_type"] is not None:
        if kind != "cie":
            raise BakeError("--cie-type needs --sky cie")
        number = parse_number(values["cie_type"], "--cie-type", int)
        if number not in cie.CIE_SKY_TYPES:
            raise BakeError(f"--cie-type {number} is not one of 1..15")
        fields["cie_type"] = number
    atmosphere = values["atmosphere"]
    if atmosphere is not None:
        if atmosphere not in atmosphere_model.PRESETS:
            raise BakeError(f"--atmosphere {atmosphere!r}: choose from {', '.join(atmosphere_model.PRESETS)}")
        fields["atmosphere"] = atmosphere
    if values["sky_bands"] is not None:
        number = parse_number(values["sky_bands"], "--sky-bands", int)
        if not 1 <= number <= skylight.MAX_BANDS:
            raise BakeError(f"--sky-bands {number} must be 1..{skylight.MAX_BANDS}")
        fields["bands"] = number
    for flag, field in _FLAG_FIELDS:
        if flags[flag]:
            fields[field] = True
    return fields


def _spec_with_sun(fields: dict, sun, when, location) -> skylight.SkySpec:
    """The SkySpec of fields with the sun of --sun, or of --time at --location."""
    if sun is not None and when is not None:
        raise BakeError("--sun and --time exclude each other: give the sun or the time")
    if location is not None and when is None:
        raise BakeError("--location needs --time 'YYYY-MM-DD HH:MM'")
    if sun is not None:
        elevation, azimuth = parse_sun(sun)
        for key in ("latitude", "longitude", "date", "time_hours"):
            fields[key] = None
        fields["sun_elevation_deg"], fields["sun_azimuth_deg"] = elevation, azimuth
    if when is not None:
        if location is None:
            raise BakeError("--time needs --location LAT,LON[,TZ]")
        lat, lon, tz = _parse_location(location)
        for key in ("latitude", "longitude", "timezone_hours", "date", "time_hours",
                    "sun_elevation_deg", "sun_azimuth_deg"):
            fields.pop(key, None)
        return skylight.SkySpec.from_time(lat, lon, when, tz, **fields)
    return skylight.SkySpec.from_json(fields)
