"""HDR lightmap pages in 8-bit images, for formats (glTF) whose core images are PNG and JPEG.

A page holds E/pi in linear units, often from 0 to hundreds.  Three encodings:

- ``hdr``: Radiance RGBE (Ward 1991, "Real pixels"), a mantissa per channel and a shared
  exponent, within 0.4% of each texel's brightest channel over any range; stored as a .hdr file's bytes,
  which three.js's HDRLoader reads as a float texture.
- ``rgbm``: RGB scaled by a shared multiplier in alpha, value = rgb x a x range (Karis 2009,
  "RGBM color encoding"); ``range`` is the page's maximum, so nothing clips, and the alpha
  keeps about 1% precision down to range / 255 ** 2.
- ``srgb``: plain sRGB-encoded colour, value = srgb_to_linear(rgb) x scale, which every glTF
  client reads as an ordinary texture; ``scale`` is the page's maximum, so darks lose
  precision wherever the page is much brighter than them.
"""

from __future__ import annotations

import numpy as np

ENCODINGS = ("hdr", "rgbm", "srgb")


def page_range(page: np.ndarray) -> float:
    """The largest channel value of a page (1 for an all-black page), the encodings' range."""
    top = float(np.max(page)) if page.size else 0.0
    return top if np.isfinite(top) and top > 0 else 1.0


def encode_rgbm(page: np.ndarray, value_range: float) -> np.ndarray:
    """(H, W, 3) float -> (H, W, 4) uint8 RGBM with multiplier range ``value_range``."""
    scaled = np.clip(page / value_range, 0.0, 1.0)
    alpha = np.ceil(np.max(scaled, axis=-1, keepdims=True) * 255.0) / 255.0
    alpha = np.maximum(alpha, 1.0 / 255.0)
    rgb = np.round(np.clip(scaled / alpha, 0.0, 1.0) * 255.0)
    return np.concatenate([rgb, np.round(alpha * 255.0)], axis=-1).astype(np.uint8)


def decode_rgbm(pixels: np.ndarray, value_range: float) -> np.ndarray:
    """(H, W, 4) uint8 RGBM -> (H, W, 3) float32."""
    p = pixels.astype(np.float32) / 255.0
    return p[..., :3] * p[..., 3:4] * np.float32(value_range)


def _to_srgb(linear: np.ndarray) -> np.ndarray:
    return np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1 / 2.4) - 0.055)


def _from_srgb(srgb: np.ndarray) -> np.ndarray:
    return np.where(srgb <= 0.04045, srgb / 12.92, np.power((srgb + 0.055) / 1.055, 2.4))


def encode_srgb(page: np.ndarray, scale: float) -> np.ndarray:
    """(H, W, 3) float -> (H, W, 3) uint8 sRGB of page / scale (clipped at 1)."""
    return np.round(_to_srgb(np.clip(page / scale, 0.0, 1.0)) * 255.0).astype(np.uint8)


def decode_srgb(pixels: np.ndarray, scale: float) -> np.ndarray:
    """(H, W, 3) uint8 sRGB -> (H, W, 3) float32 x scale."""
    return (_from_srgb(pixels.astype(np.float64) / 255.0) * scale).astype(np.float32)


def encode_rgbe(page: np.ndarray) -> np.ndarray:
    """(H, W, 3) float -> (H, W, 4) uint8 RGBE, one exponent per texel set by its largest
    channel.  Rounded for the decoder three.js's HDRLoader uses, v = m x 2^(e - 128) / 255
    (Radiance's own reader takes (m + 0.5) / 256, 0.2-0.6% apart)."""
    top = np.max(page, axis=-1, keepdims=True)
    lit = top > 1e-32
    _, exponent = np.frexp(np.where(lit, top, 1.0))  # top = f x 2^exponent, f in [0.5, 1)
    rgb = np.where(lit, np.round(np.clip(page, 0.0, None) * 255.0 / np.ldexp(1.0, exponent)), 0.0)
    e = np.where(lit, exponent + 128, 0)
    return np.concatenate([np.clip(rgb, 0, 255), e], axis=-1).astype(np.uint8)


def decode_rgbe(pixels: np.ndarray) -> np.ndarray:
    """(H, W, 4) uint8 RGBE -> (H, W, 3) float32, as three.js's HDRLoader decodes it."""
    e = pixels[..., 3:4].astype(np.int32)
    scale = np.where(e > 0, np.ldexp(1.0, e - 128) / 255.0, 0.0)
    return (pixels[..., :3].astype(np.float64) * scale).astype(np.float32)


def radiance_file(page_top_down: np.ndarray) -> bytes:
    """The bytes of a Radiance .hdr file of ``page_top_down`` (H, W, 3), rows from the top, in
    flat (not run-length) scanlines."""
    height, width = page_top_down.shape[:2]
    header = f"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y {height} +X {width}\n".encode("ascii")
    return header + encode_rgbe(page_top_down).tobytes()


def encode(page: np.ndarray, encoding: str) -> tuple[np.ndarray, float]:
    """The 8-bit image of ``page`` (H, W, 3) in ``encoding`` and the range it was encoded with."""
    value_range = page_range(page)
    if encoding == "hdr":
        return encode_rgbe(page), value_range
    if encoding == "rgbm":
        return encode_rgbm(page, value_range), value_range
    if encoding == "srgb":
        return encode_srgb(page, value_range), value_range
    raise ValueError(f"unknown lightmap encoding {encoding!r}; choose one of {', '.join(ENCODINGS)}")


def decode(pixels: np.ndarray, encoding: str, value_range: float) -> np.ndarray:
    if encoding == "hdr":
        return decode_rgbe(pixels)
    return decode_rgbm(pixels, value_range) if encoding == "rgbm" else decode_srgb(pixels, value_range)
