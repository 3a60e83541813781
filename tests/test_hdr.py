"""HDR lightmap encodings in 8-bit images (kernels/hdr.py) against their precision bounds."""

import numpy as np

from kernels import hdr


def _pages():
    rng = np.random.default_rng(3)
    wide = np.exp(rng.normal(0.0, 3.0, (48, 64, 3))).astype(np.float32)  # e^-9 .. e^9
    return wide, wide * (rng.random((48, 64, 1)) < 0.7)  # and a third of the texels black


def test_rgbe_keeps_every_texel_within_half_a_mantissa_step_of_its_brightest_channel():
    """v = m x 2^(e - 128) / 255 with the brightest channel's m in [127.5, 255]: rounding m
    costs at most 0.5 / 127.5 = 0.39% of that channel, over any range; black stays black."""
    for page in _pages():
        back = hdr.decode_rgbe(hdr.encode_rgbe(page))
        top = page.max(axis=-1, keepdims=True)
        assert np.all(np.abs(back - page) <= 0.5 / 127.5 * top + 1e-30)
        assert np.all(back[top[..., 0] == 0] == 0)


def test_radiance_file_is_a_header_and_flat_rgbe_scanlines_from_the_top():
    page = _pages()[0]
    data = hdr.radiance_file(page)
    header = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 48 +X 64\n"
    assert data.startswith(header) and len(data) == len(header) + 48 * 64 * 4
    assert data[len(header):len(header) + 4] == hdr.encode_rgbe(page[:1, :1]).tobytes()


def test_rgbm_and_srgb_round_trip_within_their_8_bit_steps():
    """RGBM: within 1/255 of the multiplier's range times the texel's alpha (0.5/255 each for
    rgb and alpha); sRGB: within half an 8-bit step of the encoded curve; neither clips, as the
    range is the page's maximum."""
    for page in _pages():
        pixels, value_range = hdr.encode(page, "rgbm")
        back = hdr.decode(pixels, "rgbm", value_range)
        alpha = pixels[..., 3:4] / 255.0
        assert value_range == page.max()
        assert np.all(np.abs(back - page) <= value_range * (0.5 / 255 * alpha + 0.5 / 255) + 1e-6)
        pixels, scale = hdr.encode(page, "srgb")
        back = hdr.decode(pixels, "srgb", scale)
        step = hdr.decode_srgb(np.clip(pixels.astype(np.int32) + 1, 0, 255).astype(np.uint8), scale) - back
        assert np.all(np.abs(back - page) <= 0.5 * np.maximum(step, 0) + 1e-6 * scale + 1e-7)
