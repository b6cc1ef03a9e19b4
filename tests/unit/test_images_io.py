"""Image readers: every format keeps its bit depth exactly, colour becomes Rec. 709 luminance,
saturated pixels are marked, and a bad file is one InputError naming it; image times from FITS
headers and EXIF tags (mid-exposure, time scales, zones), junk naming the file and keyword."""

from __future__ import annotations

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.io.images import (LUMINANCE_WEIGHTS, check_utc_offset, fits_time, image_stem,
                               read_image, write_solver_fits)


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


# -- image times ------------------------------------------------------------------------------
def _fits_with(tmp_path, name="t.fits", **keys):
    """A small FITS image whose primary header holds ``keys`` (DATE_OBS -> DATE-OBS)."""
    from astropy.io import fits

    hdu = fits.PrimaryHDU(np.full((20, 20), 100, np.uint16))
    for k, v in keys.items():
        hdu.header[k.replace("_", "-")] = v
    hdu.writeto(tmp_path / name)
    return tmp_path / name


def test_fits_date_obs_is_the_start_so_half_the_exposure_is_added(tmp_path):
    im = read_image(_fits_with(tmp_path, DATE_OBS="2015-11-08T05:14:54.25", EXPTIME=25.0))
    assert im.time_utc == "2015-11-08T05:15:06.750000"
    assert im.time_note == "DATE-OBS + EXPTIME/2 (mid-exposure)"
    # EXPOSURE is the other common name; no exposure time: the start as it is.
    assert fits_time({"DATE-OBS": "2015-11-08T05:14:54", "EXPOSURE": 4}, "f")[0] == \
        "2015-11-08T05:14:56.000000"
    assert fits_time({"DATE-OBS": "2015-11-08T05:14:54"}, "f") == \
        ("2015-11-08T05:14:54.000000", "DATE-OBS")


def test_fits_date_alone_takes_its_time_of_day_from_time_obs(tmp_path):
    # The UMD all-sky camera's form: DATE-OBS '2015-11-08', TIME-OBS '05:14:54', EXPTIME 25.
    im = read_image(_fits_with(tmp_path, DATE_OBS="2015-11-08", TIME_OBS="05:14:54",
                               EXPTIME=25.0))
    assert im.time_utc == "2015-11-08T05:15:06.500000"
    assert im.time_note == "DATE-OBS + TIME-OBS + EXPTIME/2 (mid-exposure)"
    assert fits_time({"DATE-OBS": "2015-11-08", "UTC-OBS": "05:14:54"}, "f") == \
        ("2015-11-08T05:14:54.000000", "DATE-OBS + UTC-OBS")
    # A date without a time of day is no time: not used, and the note says why.
    t, note = fits_time({"DATE-OBS": "2015-11-08", "EXPTIME": 25.0}, "f")
    assert t is None and "without a time of day" in note
    assert fits_time({"OBJECT": "allsky"}, "f") == (None, "")


def test_fits_date_avg_wins_and_is_mid_exposure(tmp_path):
    im = read_image(_fits_with(tmp_path, DATE_AVG="2015-11-08T05:15:00", EXPTIME=25.0,
                               DATE_OBS="2015-11-08T05:14:00"))
    assert im.time_utc == "2015-11-08T05:15:00.000000" and im.time_note == "DATE-AVG"
    assert fits_time({"MJD-AVG": 57334.25, "EXPTIME": 25.0, "DATE-OBS": "2015-11-08T01:00:00"},
                     "f") == ("2015-11-08T06:00:00.000000", "MJD-AVG")


def test_fits_mjd_obs(tmp_path):
    im = read_image(_fits_with(tmp_path, MJD_OBS=57334.25, EXPTIME=10.0))
    assert im.time_utc == "2015-11-08T06:00:05.000000"  # MJD 57334 is 2015-11-08
    assert im.time_note == "MJD-OBS + EXPTIME/2 (mid-exposure)"


def test_fits_timesys_tt_is_converted_to_utc(tmp_path):
    # TT - UTC = 32.184 s + 36 leap seconds (TAI - UTC from 2015-07-01 to 2016-12-31).
    im = read_image(_fits_with(tmp_path, DATE_OBS="2015-11-08T05:15:00", TIMESYS="TT"))
    assert im.time_utc == "2015-11-08T05:13:51.816000"
    assert im.time_note == "DATE-OBS + TIMESYS TT"
    assert fits_time({"DATE-OBS": "2015-11-08T05:15:00", "TIMESYS": "tai "}, "f")[0] == \
        "2015-11-08T05:14:24.000000"
    assert fits_time({"DATE-OBS": "2015-11-08T05:15:00", "TIMESYS": "UTC"}, "f")[0] == \
        "2015-11-08T05:15:00.000000"


def test_utc_offset_applies_to_fits_clock_times_without_timesys_only():
    h = {"DATE-OBS": "2015-11-08", "TIME-OBS": "05:14:54", "EXPTIME": 25.0}
    t, note = fits_time(h, "f", -5.0)  # a clock on EST (UTC-5)
    assert t == "2015-11-08T10:15:06.500000"
    assert note == "DATE-OBS + TIME-OBS + clock UTC-5 h (--utc-offset) + EXPTIME/2 (mid-exposure)"
    t, note = fits_time({**h, "TIMESYS": "UTC"}, "f", -5.0)  # the header says its scale
    assert t == "2015-11-08T05:15:06.500000" and "not applied (TIMESYS UTC" in note
    t, note = fits_time({"MJD-OBS": 57334.25}, "f", 2.0)  # an MJD is no clock reading
    assert t == "2015-11-08T06:00:00.000000" and "not applied to an MJD" in note


@pytest.mark.parametrize("keys, words", [
    ({"DATE-OBS": "08/11/15"}, ["DATE-OBS", "'08/11/15'", "ISO 8601"]),
    ({"DATE-OBS": "2015-13-08T05:14:54"}, ["DATE-OBS", "2015-13-08"]),
    ({"DATE-OBS": "2015-11-08", "TIME-OBS": "25:61:00"}, ["TIME-OBS", "25:61:00"]),
    ({"DATE-OBS": "2015-11-08", "TIME-OBS": 5.25}, ["TIME-OBS", "time of day"]),
    ({"DATE-AVG": "soon"}, ["DATE-AVG", "'soon'"]),
    ({"MJD-OBS": "57334"}, ["MJD-OBS", "modified Julian date"]),
    ({"MJD-OBS": True}, ["MJD-OBS"]),
    ({"DATE-OBS": "2015-11-08T05:14:54", "EXPTIME": "25 s"}, ["EXPTIME", "exposure time"]),
    ({"DATE-OBS": "2015-11-08T05:14:54", "EXPTIME": -1.0}, ["EXPTIME", ">= 0"]),
    ({"DATE-OBS": "2015-11-08T05:14:54", "TIMESYS": "LOCAL"}, ["TIMESYS", "'LOCAL'"]),
])
def test_fits_junk_times_are_one_input_error_naming_file_and_keyword(keys, words, tmp_path):
    p = _fits_with(tmp_path, **{k.replace("-", "_"): v for k, v in keys.items()})
    with pytest.raises(InputError) as e:
        read_image(p)
    assert str(e.value).startswith(f"{p}: ")
    for w in words:
        assert w in str(e.value)


def _with_exif(path, **tags):
    """Write a small 8-bit image with EXIF ``tags`` (by Pillow's names) in its Exif IFD."""
    from PIL import ExifTags, Image as PILImage

    exif = PILImage.Exif()
    ifd = exif.get_ifd(ExifTags.IFD.Exif)
    for name, value in tags.items():
        ifd[getattr(ExifTags.Base, name)] = value
    # Pillow writes an Exif object into a JPEG, its bytes into a PNG or TIFF.
    PILImage.fromarray(np.full((20, 20), 90, np.uint8)).save(
        path, exif=exif if path.suffix == ".jpg" else exif.tobytes())
    return path


@pytest.mark.parametrize("suffix", [".jpg", ".png", ".tiff"])
def test_exif_time_with_its_offset(suffix, tmp_path):
    p = _with_exif(tmp_path / f"e{suffix}", DateTimeOriginal="2019:07:29 22:47:26",
                   SubsecTimeOriginal="25", OffsetTimeOriginal="+02:00")
    im = read_image(p)
    assert im.time_utc == "2019-07-29T20:47:26.250000"
    assert im.time_note == ("EXIF DateTimeOriginal + SubSecTimeOriginal + OffsetTimeOriginal "
                            "+02:00")
    # OffsetTimeOriginal says the zone: a stated offset does not override it.
    assert read_image(p, utc_offset_h=5.0).time_utc == "2019-07-29T20:47:26.250000"


def test_exif_time_without_a_zone_needs_a_stated_offset(tmp_path):
    p = _with_exif(tmp_path / "e.jpg", DateTimeOriginal="2019:07:29 22:47:26")
    im = read_image(p)
    assert im.time_utc is None  # a camera clock's reading in an unknown zone
    assert "no zone" in im.time_note and "--utc-offset" in im.time_note
    im = read_image(p, utc_offset_h=2.0)
    assert im.time_utc == "2019-07-29T20:47:26.000000"
    assert im.time_note == "EXIF DateTimeOriginal + clock UTC+2 h (--utc-offset)"
    assert read_image(p, utc_offset_h=-3.5).time_utc == "2019-07-30T02:17:26.000000"
    # An image without EXIF, and a zeroed (unknown) time: no time, nothing to say.
    from PIL import Image as PILImage

    PILImage.fromarray(np.full((20, 20), 90, np.uint8)).save(tmp_path / "plain.png")
    assert (read_image(tmp_path / "plain.png").time_utc, read_image(tmp_path / "plain.png")
            .time_note) == (None, "")
    z = _with_exif(tmp_path / "z.jpg", DateTimeOriginal="0000:00:00 00:00:00")
    assert read_image(z, utc_offset_h=2.0).time_utc is None


@pytest.mark.parametrize("tags, words", [
    (dict(DateTimeOriginal="29.07.2019 22:47"), ["DateTimeOriginal", "YYYY:MM:DD HH:MM:SS"]),
    (dict(DateTimeOriginal="2019:02:30 22:47:26", OffsetTimeOriginal="+02:00"),
     ["DateTimeOriginal", "not a real date"]),
    (dict(DateTimeOriginal="2019:07:29 22:47:26", OffsetTimeOriginal="CEST"),
     ["OffsetTimeOriginal", "'CEST'"]),
    (dict(DateTimeOriginal="2019:07:29 22:47:26", OffsetTimeOriginal="+25:00"),
     ["OffsetTimeOriginal", "'+25:00'"]),
    (dict(DateTimeOriginal="2019:07:29 22:47:26", SubsecTimeOriginal="2.5",
          OffsetTimeOriginal="+02:00"), ["SubSecTimeOriginal", "'2.5'"]),
])
def test_exif_junk_times_are_one_input_error_naming_file_and_tag(tags, words, tmp_path):
    p = _with_exif(tmp_path / "e.jpg", **tags)
    with pytest.raises(InputError) as e:
        read_image(p)
    assert str(e.value).startswith(f"{p}: EXIF ")
    for w in words:
        assert w in str(e.value)


@pytest.mark.parametrize("hours", [14.5, -15.0, float("nan"), float("inf"), True, "2"])
def test_a_utc_offset_beyond_the_zones_is_refused(hours, tmp_path):
    p = _with_exif(tmp_path / "e.jpg", DateTimeOriginal="2019:07:29 22:47:26")
    with pytest.raises(InputError, match="offset from UTC in hours, -14 to 14"):
        read_image(p, utc_offset_h=hours)
    assert check_utc_offset(14) == 14.0 and check_utc_offset(None) is None


def test_the_tetra3_tiffs_carry_no_time():
    # Their time is in the file names only (2019-07-29T204726...), which is not read.
    from pathlib import Path

    images = Path(__file__).parents[2].parent / "shared" / "data" / "nightsky" / "images"
    if not images.is_dir():
        pytest.skip(f"{images} not found")
    im = read_image(sorted(images.glob("*.tiff"))[0])
    assert (im.time_utc, im.time_note) == (None, "")


def _clipped_field(rng, ceiling=65535.0, shape=(64, 80)):
    """A 16-bit star field: background, two faint stars and one bright star clipped at the
    camera's ``ceiling`` (a flat top of several pixels)."""
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    a = 3000 + rng.normal(0, 30, shape)
    for x, y, peak in ((20.3, 20.6, 8000), (60.2, 40.4, 12000), (40.4, 30.2, 400000)):
        a += peak * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 0.8 ** 2))
    return np.minimum(np.round(a), ceiling)


@pytest.mark.parametrize("dtype", ["int32", "float32", "float64"])
def test_16_bit_data_in_int32_or_float_fits_keep_their_saturation(dtype, rng, tmp_path):
    """Issue 21, item 4: the level was the type's maximum only (int32: 2147483647, float: inf),
    so a star clipped at 65535 kept its saturated pixels and its (worst) centroid."""
    from astropy.io import fits

    from starcal.imaging import centroids as C

    a = _clipped_field(rng)
    fits.PrimaryHDU(a.astype(dtype)).writeto(tmp_path / "s.fits")
    im = read_image(tmp_path / "s.fits")
    clipped = a >= 65535
    assert clipped.sum() >= 5
    assert im.saturation == 65535 and "16-bit ceiling" in im.saturation_source
    np.testing.assert_array_equal(im.saturated, clipped)
    g = C.measure("gaussian", im, [20.3, 60.2, 40.4], [20.6, 40.4, 30.2])
    assert list(g.ok) == [True, True, False] and g.n_saturated[2] == clipped.sum()


def test_saturate_and_datamax_keywords_state_the_level(rng, tmp_path):
    from astropy.io import fits

    a = _clipped_field(rng, ceiling=50000.0).astype(np.float32)
    for key in ("SATURATE", "DATAMAX"):
        h = fits.Header()
        h[key] = 45000.0
        fits.PrimaryHDU(a, h).writeto(tmp_path / f"{key}.fits")
        im = read_image(tmp_path / f"{key}.fits")
        assert im.saturation == 45000 and im.saturation_source == f"{key} keyword"
        np.testing.assert_array_equal(im.saturated, a >= 45000)
    h = fits.Header()
    h["SATURATE"] = "lots"
    fits.PrimaryHDU(a, h).writeto(tmp_path / "junk.fits")
    with pytest.raises(InputError, match="junk.fits: SATURATE 'lots' is not a saturation"):
        read_image(tmp_path / "junk.fits")


def test_a_plateau_at_the_maximum_is_saturation_and_a_spread_maximum_is_not(rng, tmp_path):
    from astropy.io import fits

    # Clipped at 40000 (no converter's ceiling; an image stretched and clipped): a plateau.
    a = _clipped_field(rng, ceiling=40000.0)
    fits.PrimaryHDU(a.astype(np.int32)).writeto(tmp_path / "p.fits")
    im = read_image(tmp_path / "p.fits")
    assert im.saturation == 40000 and im.saturation_source.startswith("a plateau: ")
    np.testing.assert_array_equal(im.saturated, a >= 40000)
    # Not clipped: the brightest pixels are spread over many values; nothing is saturated.
    b = _clipped_field(rng, ceiling=1e9)
    fits.PrimaryHDU(b.astype(np.int32)).writeto(tmp_path / "n.fits")
    im = read_image(tmp_path / "n.fits")
    assert not im.saturated.any() and im.saturation_source == ""
    # A blank frame (every pixel 0) is no plateau: its maximum is its background.
    fits.PrimaryHDU(np.zeros((32, 32), np.float32)).writeto(tmp_path / "z.fits")
    assert not read_image(tmp_path / "z.fits").saturated.any()


def test_fpack_compressed_fits_is_read(grey16, tmp_path):
    """Issue 21, item 7: ``.fits.fz`` was "not an image file this reads"."""
    from astropy.io import fits

    from starcal.io.images import is_image_file

    fits.HDUList([fits.PrimaryHDU(), fits.CompImageHDU(grey16)]).writeto(tmp_path / "c.fits.fz")
    assert is_image_file(tmp_path / "c.fits.fz") and image_stem(tmp_path / "c.fits.fz") == "c"
    im = read_image(tmp_path / "c.fits.fz")
    np.testing.assert_array_equal(im.data, grey16)  # lossless for integers (Rice)
    assert im.saturated[3, 4] and im.saturated.sum() == 1


def test_a_macos_resource_fork_is_named_as_one(tmp_path):
    p = tmp_path / "._IMG.tiff"
    p.write_bytes(b"\x00\x05\x16\x07\x00\x02\x00\x00Mac OS X        ")
    with pytest.raises(InputError, match=r"\._IMG.tiff: a macOS resource fork .* beside "
                       r"IMG.tiff\), not an image; leave it out"):
        read_image(p)


def test_a_fits_year_outside_the_span_of_utc_is_refused(tmp_path, recwarn):
    """Issue 21, item 8: DATE-OBS in year 3015 (or 1015) passed with ERFA's "dubious year"
    warnings; now one InputError naming the file, the keyword and the year."""
    from astropy.io import fits

    for year, words in ((3015, "far past the bundled leap-second table"),
                        (1015, "before 1960, when UTC began")):
        h = fits.Header()
        h["DATE-OBS"] = f"{year}-11-08T05:14:54"
        fits.PrimaryHDU(np.zeros((32, 32), np.float32), h).writeto(tmp_path / f"{year}.fits")
        with pytest.raises(InputError, match=f"{year}.fits: DATE-OBS .*the year {year} is "
                           f"{words}"):
            read_image(tmp_path / f"{year}.fits")
    assert not [w for w in recwarn if "dubious" in str(w.message)]
