"""Image readers: every format keeps its bit depth exactly, colour becomes Rec. 709 luminance,
saturated pixels are marked, and a bad file is one InputError naming it."""

from __future__ import annotations

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.io.images import LUMINANCE_WEIGHTS, image_stem, read_image, write_solver_fits


@pytest.fixture
def grey16(rng):
    a = rng.integers(0, 40000, size=(40, 50)).astype(np.uint16)
    a[3, 4] = 65535  # one saturated pixel
    return a


@pytest.fixture
def rgb16(rng):
    return rng.integers(0, 40000, size=(40, 50, 3)).astype(np.uint16)


def _lum(rgb):
    return rgb.astype(float) @ np.asarray(LUMINANCE_WEIGHTS)


def test_tiff_16_bit_grey_and_colour_are_exact(grey16, rgb16, tmp_path):
    import tifffile

    tifffile.imwrite(tmp_path / "g.tiff", grey16)
    tifffile.imwrite(tmp_path / "c.tif", rgb16, photometric="rgb")
    g = read_image(tmp_path / "g.tiff")
    assert g.bits == 16 and g.channels == 1 and g.resolution == (50, 40)
    np.testing.assert_array_equal(g.data, grey16)  # exact: no 8-bit cut anywhere
    assert g.saturated.sum() == 1 and g.saturated[3, 4] and g.saturation == 65535
    c = read_image(tmp_path / "c.tif")
    assert c.bits == 16 and c.channels == 3
    np.testing.assert_allclose(c.data, _lum(rgb16), rtol=0, atol=1e-9)


def test_png_16_bit_grey_and_colour_are_exact(grey16, rgb16, tmp_path):
    import png
    from PIL import Image as PILImage

    PILImage.fromarray(grey16).save(tmp_path / "g.png")
    with open(tmp_path / "c.png", "wb") as f:
        png.Writer(50, 40, greyscale=False, bitdepth=16).write(f, rgb16.reshape(40, -1))
    np.testing.assert_array_equal(read_image(tmp_path / "g.png").data, grey16)
    c = read_image(tmp_path / "c.png")
    assert c.bits == 16 and c.channels == 3  # Pillow alone would give 8 bits per channel
    np.testing.assert_allclose(c.data, _lum(rgb16), rtol=0, atol=1e-9)


def test_fits_uint16_and_jpeg(grey16, tmp_path):
    from astropy.io import fits
    from PIL import Image as PILImage

    fits.PrimaryHDU(grey16).writeto(tmp_path / "g.fits")  # astropy stores uint16 with BZERO
    f = read_image(tmp_path / "g.fits")
    np.testing.assert_array_equal(f.data, grey16)
    assert f.saturated[3, 4]
    grey8 = (grey16 >> 8).astype(np.uint8)
    PILImage.fromarray(grey8).save(tmp_path / "g.jpg", quality=95)
    j = read_image(tmp_path / "g.jpg")
    assert j.bits == 8 and j.resolution == (50, 40)
    # JPEG is lossy: within a few grey levels of what was written (quality 95).
    assert np.sqrt(np.mean((j.data - grey8) ** 2)) < 10


def test_solver_fits_is_float32_and_exact(grey16, tmp_path):
    from astropy.io import fits
    import tifffile

    tifffile.imwrite(tmp_path / "g.tiff", grey16)
    out = write_solver_fits(read_image(tmp_path / "g.tiff"), tmp_path / "s.fits")
    d = fits.getdata(out)
    assert d.dtype.kind == "f" and d.dtype.itemsize == 4
    np.testing.assert_array_equal(d, grey16)


@pytest.mark.parametrize("name, content, words", [
    ("junk.tiff", b"this is not a TIFF at all", ["junk.tiff", "not a readable image"]),
    ("junk.fits", b"SIMPLE? no", ["junk.fits", "not a readable image"]),
    ("notes.txt", b"hello", ["notes.txt", "not an image file"]),
])
def test_bad_files_are_one_input_error(name, content, words, tmp_path):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(InputError) as e:
        read_image(p)
    for w in words:
        assert w in str(e.value)


def test_too_small_and_missing(tmp_path):
    import tifffile

    tifffile.imwrite(tmp_path / "tiny.tiff", np.zeros((8, 8), np.uint16))
    with pytest.raises(InputError, match="too small"):
        read_image(tmp_path / "tiny.tiff")
    with pytest.raises(InputError, match="no such file"):
        read_image(tmp_path / "absent.fits")


def test_image_stem():
    assert image_stem("/a/b/x.fits.gz") == "x"
    assert image_stem("IMG_1.TIFF") == "IMG_1"
