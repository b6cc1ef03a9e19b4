"""Night-sky images (FITS, TIFF, PNG, JPEG) read into luminance, and the FITS that solve-field reads.

Readers (each keeps the stored bit depth; measured on 16-bit grey and colour test files):

- FITS (``.fits``, ``.fit``, ``.fts``, optionally ``.gz``, or fpack-compressed ``.fits.fz``):
  :mod:`astropy.io.fits`, the first HDU with a 2-D image (or a 3-plane colour cube; an fpack
  file's tile-compressed ``CompImageHDU`` after its empty primary); BZERO/BSCALE applied, so
  unsigned 16-bit comes back as uint16.
- TIFF (``.tif``, ``.tiff``): :mod:`tifffile` (any bit depth, colour, planar or not; Pillow
  would cut 16-bit colour to 8 bits per channel).
- PNG and JPEG: Pillow (16-bit grey PNG kept exactly); a 16-bit *colour* PNG, which Pillow cuts
  to 8 bits per channel, is read with :mod:`png` (pypng).

Colour becomes luminance with the Rec. 709 weights (0.2126 R + 0.7152 G + 0.0722 B) of the
stored values (no gamma decoding: a raw sensor image is linear, and a centroid hardly cares for
a JPEG's curve).

Saturation (:attr:`Image.saturation`, :attr:`Image.saturated`): a pixel is saturated where any
channel is at or above the level, the first of

1. FITS ``SATURATE``, else ``DATAMAX`` (the header's own word, in the data's physical units;
   not above an integer type's maximum);
2. the integer type's maximum, where a pixel reaches it (65535 for uint16);
3. the observed maximum M where it is a k-bit converter's ceiling, 2^k − 1 (k in
   :data:`ADC_BITS`: 255, 1023, 4095, 16383, 65535) held by 2 pixels or more (a lone pixel
   there may be chance), and no pixel exceeds it: 16-bit data in
   int32 or float (the tetra3 TIFF with 2 pixels at 65535 written as int32), a 12-bit camera in
   uint16;
4. a *plateau* at the observed maximum M: at least :data:`PLATEAU_MIN_PX` pixels at exactly M,
   at least :data:`PLATEAU_RATIO` times as many as at the next value below M, and M above the
   median (not the background of a blank frame).  A clipped star has a flat top of several
   pixels at one value; the brightest pixels of an unclipped image are spread over many values,
   a handful at each (the tetra3 TIFFs: 2 pixels at 65535, the uint16 maximum, found by rule 2).
   This finds data scaled after clipping (a 12-bit camera's 4095 × 16 = 65520 in uint16) and
   a stretched image clipped below its type's maximum;
5. else the integer type's maximum (reached by no pixel), ``inf`` for floating point: nothing is
   saturated.

:attr:`Image.saturation_source` says which rule gave the level.

Pixel convention: row 0 is the first row stored in the file (the top row of a TIFF, PNG or
JPEG; FITS's first row, which solve-field also calls y = 1), so positions agree with
solve-field's, less one, for every format.

Time (:attr:`Image.time_utc`, for apparent places): FITS ``DATE-AVG`` or ``MJD-AVG`` (the
mid-exposure time), else ``DATE-OBS`` (ISO 8601; a date alone takes its time of day from
``TIME-OBS`` or ``UTC-OBS``), else ``MJD-OBS``, in the header's ``TIMESYS`` (default UTC, as
the standard says).  The FITS standard (4.0) defines ``DATE-OBS`` as the time the
observation started, so half the ``EXPTIME`` (or ``EXPOSURE``) is added to reach mid-exposure:
the sky turns 3.1′ in half a 25 s exposure, a rotation each attitude absorbs, but not the
change of refraction with it near the horizon.  JPEG, TIFF, PNG: EXIF ``DateTimeOriginal``
(with ``SubSecTimeOriginal``), in the zone of ``OffsetTimeOriginal``; EXIF does not say whether
that is the exposure's start, so it is taken as it is.  A camera clock that keeps local time
(no ``OffsetTimeOriginal``, or a FITS header without ``TIMESYS`` whose clock was not UTC after
all) needs its stated offset from UTC (``utc_offset_h``); an EXIF time without either zone is
not used, and :attr:`Image.time_note` says why.  Time scales and zones are astropy's
(:mod:`astropy.time`; no downloads: the bundled leap-second and IERS tables).

Every problem is one :class:`~starcal.errors.InputError` naming the file.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError

#: Rec. 709 (sRGB) luminance weights of R, G, B.
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)
FITS_SUFFIXES = (".fits", ".fit", ".fts", ".fits.gz", ".fit.gz", ".fts.gz", ".fits.fz",
                 ".fit.fz", ".fts.fz")
TIFF_SUFFIXES = (".tif", ".tiff")
PIL_SUFFIXES = (".png", ".jpg", ".jpeg")
#: Every suffix :func:`read_image` reads (lower case).
IMAGE_SUFFIXES = FITS_SUFFIXES + TIFF_SUFFIXES + PIL_SUFFIXES
#: Fewest pixels on a side: a smaller "image" holds no star field.
MIN_SIDE_PX = 16
#: FITS keywords of the exposure time, s, in the order they are looked for.
EXPOSURE_KEYWORDS = ("EXPTIME", "EXPOSURE")
#: FITS keywords of the saturation level, in the order they are looked for.
SATURATION_KEYWORDS = ("SATURATE", "DATAMAX")
#: Bits of the analogue-to-digital converters whose ceiling 2^k − 1 marks saturation.
ADC_BITS = (8, 10, 12, 14, 16)
#: A plateau at the maximum (module docstring): at least this many pixels at exactly it ...
PLATEAU_MIN_PX = 3
#: ... and at least this many times as many as at the next value below it.
PLATEAU_RATIO = 4
#: FITS keywords the time is read from (:func:`fits_time`).
TIME_KEYWORDS = ("DATE-AVG", "MJD-AVG", "DATE-OBS", "TIME-OBS", "UTC-OBS", "MJD-OBS",
                 "TIMESYS", *EXPOSURE_KEYWORDS)
#: Largest offset of a clock from UTC, h (the world's zones span UTC-12 to UTC+14).
MAX_UTC_OFFSET_H = 14.0
#: FITS ``TIMESYS`` values and astropy's time scale of each.
FITS_TIME_SCALES = {"UTC": "utc", "TAI": "tai", "TT": "tt", "TDB": "tdb", "TCG": "tcg",
                    "TCB": "tcb", "UT1": "ut1"}
_DATE_ONLY = re.compile(r"\d{4}-\d{2}-\d{2}")
_EXIF_TIME = re.compile(r"(\d{4}):(\d{2}):(\d{2})[ T](\d{2}):(\d{2}):(\d{2})")
_EXIF_OFFSET = re.compile(r"([+-])(\d{2}):(\d{2})")


@dataclass(frozen=True)
class Image:
    """A night-sky image as the calibration sees it.

    Attributes
    ----------
    data : ndarray of float64, shape (H, W)
        Luminance in the file's units (ADU).
    saturated : ndarray of bool, shape (H, W)
        Pixels at the saturation level (any channel, for colour).
    saturation : float
        That level (the module docstring's rules: FITS ``SATURATE`` or ``DATAMAX``, the integer
        type's maximum, e.g. 65535, or a plateau at the observed maximum; ``inf`` for float
        data that show none).
    bits : int
        Bits per sample as stored (8, 16, 32; -32 or -64 for floating point).
    channels : int
        1 for grey; 3 or 4 for colour before the luminance conversion.
    path : str
    time_utc : str or None
        The exposure's time (mid-exposure where the file gives the start and the exposure
        time), UTC, ``YYYY-MM-DDTHH:MM:SS.ffffff`` (the form of
        :attr:`starcal.sky.data.SkyMatches.time_utc`); None where the file gives none that
        can be used.
    time_note : str
        Where :attr:`time_utc` came from (``"DATE-OBS + TIME-OBS + EXPTIME/2"``), or why an
        image time is not used (an EXIF time without a zone); empty where the file holds no
        time at all.
    saturation_source : str
        Which rule gave :attr:`saturation` (``"SATURATE keyword"``, ``"the uint16 maximum"``,
        ``"a plateau: 12 px at the maximum 65535, 0 at the next value"``; ``""`` where nothing
        is saturated and the level is only the type's maximum or ``inf``).
    """

    data: NDArray[np.float64]
    saturated: NDArray[np.bool_]
    saturation: float
    bits: int
    channels: int
    path: str
    time_utc: str | None = None
    time_note: str = ""
    saturation_source: str = ""

    @property
    def resolution(self) -> tuple[int, int]:
        """(width, height), px: starcal's order."""
        return int(self.data.shape[1]), int(self.data.shape[0])


def is_image_file(path: str | os.PathLike) -> bool:
    """Whether ``path``'s name ends in one of :data:`IMAGE_SUFFIXES` (any case)."""
    return str(path).lower().endswith(IMAGE_SUFFIXES)


#: The first bytes of an AppleDouble file (``._NAME``, a macOS resource fork).
APPLE_DOUBLE_MAGIC = b"\x00\x05\x16\x07"


def is_apple_double(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a macOS AppleDouble file: named ``._*`` and starting with its magic
    number (a Mac writes one beside every file it copies to a foreign file system)."""
    p = Path(path)
    if not p.name.startswith("._"):
        return False
    try:
        with open(p, "rb") as f:
            return f.read(4) == APPLE_DOUBLE_MAGIC
    except OSError:
        return False


def image_stem(path: str | os.PathLike) -> str:
    """The image's name: the file name without its image suffix (``a.fits.gz`` -> ``a``)."""
    name = Path(path).name
    low = name.lower()
    for s in sorted(IMAGE_SUFFIXES, key=len, reverse=True):
        if low.endswith(s):
            return name[: len(name) - len(s)]
    return Path(path).stem


def read_image(path: str | os.PathLike, utc_offset_h: float | None = None) -> Image:
    """Read a FITS, TIFF, PNG or JPEG image into luminance, and its time (module docstring).

    Parameters
    ----------
    path : str or path-like
    utc_offset_h : float, optional
        The camera clock's offset from UTC, h (2: it kept UTC+2), for times whose file does not
        say their zone: EXIF without ``OffsetTimeOriginal``, FITS without ``TIMESYS``.

    Returns
    -------
    Image

    Raises
    ------
    InputError
        Naming the file: missing, unknown suffix, not an image (or corrupt), not 2-D, fewer
        than :data:`MIN_SIDE_PX` px on a side, more than 4 channels, or no finite pixel; naming
        the file and the keyword or tag: a time that cannot be read (:func:`fits_time`,
        :func:`exif_time`); a ``utc_offset_h`` that is no offset (:func:`check_utc_offset`).
    """
    check_utc_offset(utc_offset_h)
    p = Path(path)
    low = p.name.lower()
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a folder, not an image")
    if is_apple_double(p):
        raise InputError(f"{p}: a macOS resource fork (AppleDouble metadata that a copy from a "
                         f"Mac leaves beside {p.name[2:]}), not an image; leave it out (a "
                         "folder's hidden files are skipped)")
    header = None
    try:
        if low.endswith(FITS_SUFFIXES):
            a, header = _read_fits(p)
            channels_last = False
        elif low.endswith(TIFF_SUFFIXES):
            a, channels_last = _read_tiff(p), True
        elif low.endswith(".png") and _png_is_colour16(p):
            a, channels_last = _read_pypng(p), True
        elif low.endswith(PIL_SUFFIXES):
            a, channels_last = _read_pillow(p), True
        else:
            raise InputError(f"{p}: not an image file this reads (expected one of "
                             f"{', '.join(IMAGE_SUFFIXES)})")
    except InputError:
        raise
    except Exception as e:  # every reader's own error for a corrupt or foreign file
        raise InputError(f"{p}: not a readable image ({type(e).__name__}: {e})") from None
    level = saturation_keyword(header, str(p)) if header is not None else None
    lum, sat_mask, sat, channels, source = _to_luminance(np.asarray(a), channels_last, p, level)
    if min(lum.shape) < MIN_SIDE_PX:
        raise InputError(f"{p}: the image is {lum.shape[1]}x{lum.shape[0]} px; too small for "
                         "a star field")
    if not np.isfinite(lum).any():
        raise InputError(f"{p}: no pixel has a finite value")
    with warnings.catch_warnings():
        # ERFA's "dubious year" (1000, 3000) on the way to the check that names it.
        warnings.filterwarnings("ignore", message=".*dubious year")
        if header is not None:
            time_utc, note = fits_time(header, str(p), utc_offset_h)
        else:
            tags, problem = _exif(p)
            time_utc, note = exif_time(tags, str(p), utc_offset_h)
            note = note or problem
    return Image(lum, sat_mask, sat, _bits(np.asarray(a)), channels, str(p), time_utc, note,
                 source)


def saturation_keyword(header: Mapping, where: str) -> tuple[float, str] | None:
    """The saturation level a FITS header states (``SATURATE``, else ``DATAMAX``) and the
    keyword; None where it states none.

    Raises
    ------
    InputError
        Naming the file and keyword: a value that is not a finite number.
    """
    for key in SATURATION_KEYWORDS:
        v = header.get(key)
        if v is None or (isinstance(v, str) and not v.strip()):
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{where}: {key} {v!r} is not a saturation level (a finite "
                             "number, in the data's units)")
        return float(v), key
    return None


def saturation_level(values: NDArray, stated: tuple[float, str] | None = None
                     ) -> tuple[float, str]:
    """The saturation level of raw pixel values (any shape, every channel) and its source, by
    the module docstring's rules (``stated``: a FITS keyword's level and name)."""
    a = np.asarray(values)
    top = float(np.iinfo(a.dtype).max) if np.issubdtype(a.dtype, np.integer) else math.inf
    kind = f"the {a.dtype.name} maximum"
    if stated is not None:
        level, key = stated
        return (min(level, top), f"{key} keyword" + (f" ({level:g}, above {kind})"
                                                     if level > top else ""))
    finite = a[np.isfinite(a)] if a.dtype.kind == "f" else a.ravel()
    if finite.size == 0:
        return top, ""
    m = finite.max()
    if float(m) >= top:
        return top, kind
    n_max = int(np.count_nonzero(finite == m))
    ceiling = next((k for k in ADC_BITS if float(m) == 2.0 ** k - 1), None)
    if ceiling is not None and n_max >= 2:
        return float(m), f"the {ceiling}-bit ceiling {float(m):g} ({n_max} px at it, none above)"
    below = finite[finite < m]
    n_next = int(np.count_nonzero(below == below.max())) if below.size else 0
    if (n_max >= PLATEAU_MIN_PX and n_max >= PLATEAU_RATIO * n_next
            and m > np.median(finite)):
        return float(m), (f"a plateau: {n_max} px at the maximum {float(m):g}, {n_next} at the "
                          "next value")
    return top, ""


def check_utc_offset(hours: float | None, option: str = "utc_offset_h") -> float | None:
    """``hours`` if it is a clock's offset from UTC (finite, at most
    :data:`MAX_UTC_OFFSET_H` h either way) or None.

    Raises
    ------
    InputError
        Naming ``option``: not a number, not finite, or beyond the range.
    """
    if hours is None:
        return None
    if isinstance(hours, bool) or not isinstance(hours, (int, float)) or not (
            math.isfinite(hours) and abs(hours) <= MAX_UTC_OFFSET_H):
        raise InputError(f"{option} {hours!r}: expected the camera clock's offset from UTC in "
                         f"hours, -{MAX_UTC_OFFSET_H:g} to {MAX_UTC_OFFSET_H:g} (2 for a clock "
                         "on UTC+2)")
    return float(hours)


def fits_time(header: Mapping, where: str, utc_offset_h: float | None = None
              ) -> tuple[str | None, str]:
    """The UTC mid-exposure time a FITS header gives, and where it came from.

    ``DATE-AVG`` (ISO 8601) or ``MJD-AVG`` is the mid-exposure time itself.  Else the start:
    ``DATE-OBS`` (ISO 8601, ``2015-11-08T05:14:54[.sss]``; a date alone, ``2015-11-08``, takes
    its time of day from ``TIME-OBS`` or ``UTC-OBS``), else ``MJD-OBS``; the FITS standard (4.0)
    defines ``DATE-OBS`` as the time the observation started, so half of ``EXPTIME`` (or
    ``EXPOSURE``), s, is added where given.  The scale is ``TIMESYS`` (default UTC, the
    standard's; ``UTC-OBS`` is UTC by its name).

    Parameters
    ----------
    header : mapping
        The keywords (an :class:`astropy.io.fits.Header` or a dict).
    where : str
        What messages name (the file).
    utc_offset_h : float, optional
        The clock's offset from UTC, h, for a header without ``TIMESYS`` whose date and time
        strings are local (not applied where ``TIMESYS`` or ``UTC-OBS`` says the scale, nor to
        an MJD, which is no clock reading; the note says so).

    Returns
    -------
    time_utc : str or None
        ``YYYY-MM-DDTHH:MM:SS.ffffff`` UTC; None without a time (a date alone is no time).
    note : str
        The keywords used, or why there is no time (empty where the header has no time
        keyword).

    Raises
    ------
    InputError
        Naming the file and the keyword: a value that is not a date and time (or MJD, or
        exposure time in s), or a ``TIMESYS`` that is not a time scale astropy knows.
    """
    from astropy.time import Time, TimeDelta

    def value(k):
        v = header.get(k)
        return None if v is None or (isinstance(v, str) and not v.strip()) else v

    scale_key = value("TIMESYS")
    scale = "utc"
    if scale_key is not None:
        from astropy.time.formats import FITS_DEPRECATED_SCALES

        name = str(scale_key).strip().upper()
        scale = FITS_TIME_SCALES.get(name) or FITS_DEPRECATED_SCALES.get(name)
        if scale is None:
            raise InputError(f"{where}: TIMESYS {scale_key!r} is not a time scale this reads "
                             f"(expected one of {', '.join(FITS_TIME_SCALES)})")

    def parse(key, text, scale, what=None):
        # ``what``: how the message names the value (default ``key`` and ``text``).
        what = what or f"{key} {text!r}"
        if not isinstance(text, str):
            raise InputError(f"{where}: {what} is not a date and time string")
        # ISO 8601 with T (the standard's), with a trailing Z, or with a space.
        for fmt in ("fits", "isot", "iso"):
            try:
                return Time(text.strip(), format=fmt, scale=scale)
            except ValueError:
                pass
        raise InputError(f"{where}: {what} is not a valid ISO 8601 date and time (expected "
                         "e.g. 2015-11-08T05:14:54.5)")

    date = value("DATE-OBS")
    date_only = isinstance(date, str) and _DATE_ONLY.fullmatch(date.strip()) is not None
    clock = next((k for k in ("TIME-OBS", "UTC-OBS") if value(k) is not None), None)
    start = True  # the time is the exposure's start (all but DATE-AVG, MJD-AVG)
    clock_time = True  # a clock's reading (a date and time string), not a day count
    if value("DATE-AVG") is not None:
        t, used, start = parse("DATE-AVG", value("DATE-AVG"), scale), ["DATE-AVG"], False
    elif value("MJD-AVG") is not None:
        t, used, start = _mjd(value("MJD-AVG"), "MJD-AVG", scale, where), ["MJD-AVG"], False
        clock_time = False
    elif date is not None and not date_only:
        t, used = parse("DATE-OBS", date, scale), ["DATE-OBS"]
    elif date_only and clock is not None:
        if clock == "UTC-OBS":
            scale, scale_key = "utc", "UTC-OBS"
        if not isinstance(value(clock), str):
            raise InputError(f"{where}: {clock} {value(clock)!r} is not a time of day "
                             "(hh:mm:ss)")
        t = parse(clock, f"{date.strip()}T{value(clock).strip()}", scale,
                  f"{clock} {value(clock)!r} (with DATE-OBS {date.strip()!r})")
        used = ["DATE-OBS", clock]
    elif value("MJD-OBS") is not None:
        t, used = _mjd(value("MJD-OBS"), "MJD-OBS", scale, where), ["MJD-OBS"]
        clock_time = False
    elif date_only:
        return None, (f"DATE-OBS {date.strip()!r} is a date without a time of day (no "
                      "TIME-OBS, UTC-OBS or MJD-OBS)")
    else:
        return None, ""
    aside = ""
    if scale_key is None and utc_offset_h is not None and clock_time:
        t = _local_to_utc(t, utc_offset_h, where, used[-1])
        used.append(f"clock UTC{utc_offset_h:+g} h (--utc-offset)")
    else:
        if scale != "utc":
            used.append(f"TIMESYS {scale.upper()}")
        if utc_offset_h is not None:  # stated, but the header says its scale
            by = (scale_key if scale_key == "UTC-OBS" else
                  f"TIMESYS {str(scale_key).strip()}")
            aside = ("; the UTC offset is not applied " + (
                "to an MJD (no clock reading)" if not clock_time else f"({by} says the scale)"))
    if start:
        for key in EXPOSURE_KEYWORDS:
            exp = value(key)
            if exp is None:
                continue
            if isinstance(exp, bool) or not isinstance(exp, (int, float)) or not (
                    math.isfinite(exp) and exp >= 0):
                raise InputError(f"{where}: {key} {exp!r} is not an exposure time in s (a "
                                 "number >= 0)")
            t = t + TimeDelta(float(exp) / 2.0, format="sec")
            used.append(f"{key}/2 (mid-exposure)")
            break
    return _isot(t, where, used[0]), " + ".join(used) + aside


def exif_time(exif: Mapping | None, where: str, utc_offset_h: float | None = None
              ) -> tuple[str | None, str]:
    """The UTC time of a JPEG's, TIFF's or PNG's EXIF tags, and where it came from.

    ``DateTimeOriginal`` (``2019:07:29 22:47:26``, with the fraction ``SubSecTimeOriginal``)
    is the camera clock's; ``OffsetTimeOriginal`` (``+02:00``) says its zone, else
    ``utc_offset_h`` must.  Without either the time is not used (returned None, with the
    reason).  Taken as it is: EXIF does not say whether it is the exposure's start.

    Parameters
    ----------
    exif : mapping or None
        Pillow's ``Image.getexif()`` (its Exif IFD is read), or a mapping of the tags by name
        (``{"DateTimeOriginal": ...}``); None: no EXIF.
    where : str
        What messages name (the file).
    utc_offset_h : float, optional
        The camera clock's offset from UTC, h, where ``OffsetTimeOriginal`` is absent.

    Returns
    -------
    time_utc : str or None
    note : str

    Raises
    ------
    InputError
        Naming the file and the tag: a ``DateTimeOriginal``, ``SubSecTimeOriginal`` or
        ``OffsetTimeOriginal`` that is not of the EXIF form, or not a real date and time.
    """
    from astropy.time import Time

    tags = _exif_tags(exif)
    raw = tags.get("DateTimeOriginal")
    if raw is None or not raw.strip(" :0\x00"):  # absent, blank or zeros: unknown
        return None, ""
    m = _EXIF_TIME.fullmatch(raw.strip().rstrip("\x00"))
    if m is None:
        raise InputError(f"{where}: EXIF DateTimeOriginal {raw!r} is not an EXIF date and time "
                         "(expected YYYY:MM:DD HH:MM:SS)")
    sub = (tags.get("SubsecTimeOriginal") or "").strip().rstrip("\x00")
    if sub and not sub.isdigit():
        raise InputError(f"{where}: EXIF SubSecTimeOriginal {sub!r} is not digits")
    off = (tags.get("OffsetTimeOriginal") or "").strip().rstrip("\x00")
    used = ["EXIF DateTimeOriginal"] + (["SubSecTimeOriginal"] if sub else [])
    if off and off.strip(" :"):
        o = _EXIF_OFFSET.fullmatch(off)
        if o is None:
            raise InputError(f"{where}: EXIF OffsetTimeOriginal {off!r} is not an offset "
                             "from UTC (expected +HH:MM or -HH:MM)")
        hours = (1 if o[1] == "+" else -1) * (int(o[2]) + int(o[3]) / 60.0)
        if abs(hours) > MAX_UTC_OFFSET_H or int(o[3]) >= 60:
            raise InputError(f"{where}: EXIF OffsetTimeOriginal {off!r} is not an offset from "
                             f"UTC (at most {MAX_UTC_OFFSET_H:g} h either way)")
        used.append(f"OffsetTimeOriginal {off}")
    elif utc_offset_h is not None:
        hours = utc_offset_h
        used.append(f"clock UTC{utc_offset_h:+g} h (--utc-offset)")
    else:
        return None, (f"EXIF DateTimeOriginal {raw.strip()} has no zone (no "
                      "OffsetTimeOriginal): not used without the camera clock's offset from "
                      "UTC (--utc-offset HOURS)")
    try:
        local = _dt.datetime(*map(int, m.groups()), int(f"{sub:0<6}"[:6]) if sub else 0,
                             tzinfo=_dt.timezone(_dt.timedelta(hours=hours)))
    except ValueError as e:
        raise InputError(f"{where}: EXIF DateTimeOriginal {raw.strip()!r} is not a real date "
                         f"and time ({e})") from None
    return _isot(Time(local, scale="utc"), where, used[0]), " + ".join(used)


def _mjd(v, key: str, scale: str, where: str):
    # A modified Julian date keyword as an astropy Time.
    from astropy.time import Time

    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"{where}: {key} {v!r} is not a modified Julian date (a number)")
    return Time(float(v), format="mjd", scale=scale)


def _local_to_utc(t, hours: float, where: str, key: str):
    # A clock's reading at UTC+hours (astropy Time read as if UTC) as UTC: astropy converts
    # the zone-aware datetime (civil time, as datetime's tzinfo).
    from astropy.time import Time

    try:
        local = t.to_datetime().replace(tzinfo=_dt.timezone(_dt.timedelta(hours=hours)))
    except ValueError as e:  # 23:59:60 in local time, an offset of a day or more
        raise InputError(f"{where}: {key} at UTC{hours:+g} h is not a time ({e})") from None
    return Time(local, scale="utc")


def _isot(t, where: str, key: str) -> str:
    # astropy Time -> "YYYY-MM-DDTHH:MM:SS.ffffff" UTC (the scale converted by astropy; the
    # bundled IERS table only, no downloads, for UT1).
    from astropy.utils import iers

    from ..sky.data import check_utc_year

    # Before converting: ERFA warns of a "dubious year" on the way (1000, 3000: a slip).
    check_utc_year(int(math.floor(float(t.jyear))), where, f"{key} ({t.isot[:10]})")
    try:
        with iers.conf.set_temp("auto_download", False):
            u = t.utc
    except Exception as e:  # e.g. ERFA's "dubious year" past the leap-second table
        raise InputError(f"{where}: {key}: cannot convert the time to UTC ({e})") from None
    u.precision = 6
    return str(u.isot)


def _exif_tags(exif) -> dict[str, str]:
    # The Exif IFD's time tags by name, as text.
    if exif is None:
        return {}
    if hasattr(exif, "get_ifd"):
        from PIL import ExifTags

        ifd = exif.get_ifd(ExifTags.IFD.Exif)
        named = {ExifTags.TAGS.get(k, str(k)): v for k, v in ifd.items()}
    else:
        named = dict(exif)
    if "SubSecTimeOriginal" in named:
        named["SubsecTimeOriginal"] = named.pop("SubSecTimeOriginal")
    out = {}
    for k in ("DateTimeOriginal", "SubsecTimeOriginal", "OffsetTimeOriginal"):
        v = named.get(k)
        if isinstance(v, bytes):
            v = v.decode("ascii", "replace")
        if v is not None:
            out[k] = str(v)
    return out


def _exif(p: Path) -> tuple[dict[str, str] | None, str]:
    # The Exif IFD's time tags of a JPEG, TIFF or PNG, read while the file is open (Pillow
    # reads a TIFF's IFDs lazily), and why they could not be read ("" where they could).
    try:
        if p.name.lower().endswith(TIFF_SUFFIXES):  # tifffile: it reads every TIFF this does
            import tifffile

            with tifffile.TiffFile(p) as tif:
                tag = tif.pages[0].tags.get("ExifTag")
                return (_exif_tags(tag.value) if tag is not None and
                        isinstance(tag.value, Mapping) else None), ""
        from PIL import Image as PILImage

        with PILImage.open(p) as im:
            return _exif_tags(im.getexif()), ""
    except Exception as e:  # the pixels were read: a broken tag block costs the time only
        return None, f"its EXIF tags cannot be read ({type(e).__name__}: {e})"


def _to_luminance(a: NDArray, channels_last: bool, p: Path,
                  stated: tuple[float, str] | None = None):
    # (luminance float64, saturated mask, saturation level, channels, level's source) of a raw
    # array; ``stated``: the header's saturation level and keyword.
    if a.ndim == 2:
        sat, source = saturation_level(a, stated)
        return a.astype(np.float64), a >= sat, sat, 1, source
    if a.ndim != 3:
        raise InputError(f"{p}: the image array has shape {a.shape}; expected (H, W) or "
                         "(H, W, channels)")
    if not channels_last:
        a = np.moveaxis(a, 0, -1)
    c = a.shape[-1]
    if c == 1:
        sat, source = saturation_level(a[..., 0], stated)
        return a[..., 0].astype(np.float64), a[..., 0] >= sat, sat, 1, source
    if c not in (3, 4):
        raise InputError(f"{p}: the image has {c} channels; expected 1, 3 or 4")
    rgb = a[..., :3]  # an alpha channel (c == 4) is ignored
    sat, source = saturation_level(rgb, stated)
    lum = rgb.astype(np.float64) @ np.asarray(LUMINANCE_WEIGHTS)
    return lum, np.any(rgb >= sat, axis=-1), sat, c, source


def _bits(a: NDArray) -> int:
    size = 8 * a.dtype.itemsize
    return -size if np.issubdtype(a.dtype, np.floating) else size


def _read_fits(p: Path) -> tuple[NDArray, dict]:
    # The first image HDU's data, and the time and saturation keywords of its header (else the
    # primary's).
    from astropy.io import fits

    with fits.open(p, memmap=False) as hdul:
        for hdu in hdul:
            if hdu.is_image and hdu.data is not None and hdu.data.ndim in (2, 3):
                data = np.array(hdu.data)
                if data.ndim == 3 and data.shape[0] not in (1, 3, 4):
                    raise InputError(f"{p}: a FITS cube of shape {data.shape}, not an image")
                keys = {k: hdu.header.get(k, hdul[0].header.get(k))
                        for k in TIME_KEYWORDS + SATURATION_KEYWORDS}
                return data, {k: v for k, v in keys.items() if v is not None}
    raise InputError(f"{p}: the FITS file holds no 2-D image")


def _read_tiff(p: Path) -> NDArray:
    import tifffile

    a = tifffile.imread(p)
    if a.ndim == 3 and a.shape[0] in (3, 4) and a.shape[-1] not in (3, 4):
        a = np.moveaxis(a, 0, -1)  # planar configuration: channels first
    return a


def _png_is_colour16(p: Path) -> bool:
    # The IHDR chunk says 16 bits per sample and colour type 2 (RGB) or 6 (RGBA).
    with open(p, "rb") as f:
        head = f.read(33)
    if len(head) < 33 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return False
    return head[24] == 16 and head[25] in (2, 6)


def _read_pypng(p: Path) -> NDArray:
    import png

    w, h, rows, info = png.Reader(filename=str(p)).asDirect()
    return np.vstack([np.asarray(r, dtype=np.uint16) for r in rows]).reshape(h, w, info["planes"])


def _read_pillow(p: Path) -> NDArray:
    from PIL import Image as PILImage

    with PILImage.open(p) as im:
        im.load()
        if im.mode in ("I;16", "I;16B", "I;16L"):
            return np.array(im, dtype=np.uint16)
        if im.mode == "I":  # 32-bit int: some Pillow versions' mode of a 16-bit grey PNG
            a = np.array(im)
            return a.astype(np.uint16) if a.min() >= 0 and a.max() <= 65535 else a
        if im.mode in ("L", "RGB", "RGBA", "F"):
            return np.array(im)
        if im.mode == "LA":
            return np.array(im)[..., 0]
        return np.array(im.convert("RGB"))  # palette, CMYK, ...


def write_solver_fits(image: Image, path: str | os.PathLike) -> Path:
    """Write ``image.data`` as a float32 FITS image for solve-field.

    float32 holds every integer below 2**24 exactly, so 16-bit data lose nothing (solve-field's
    own TIFF path cuts them to 8 bits), and it needs no BZERO handling.

    Parameters
    ----------
    image : Image
    path : str or path-like

    Returns
    -------
    Path
    """
    from astropy.io import fits

    from .atomic import atomic_path

    with atomic_path(path, suffix=".fits") as tmp:
        fits.PrimaryHDU(np.nan_to_num(image.data).astype(np.float32)).writeto(tmp, overwrite=True)
    return Path(path)


__all__ = ["EXPOSURE_KEYWORDS", "FITS_TIME_SCALES", "IMAGE_SUFFIXES", "Image",
           "LUMINANCE_WEIGHTS", "MAX_UTC_OFFSET_H", "ADC_BITS", "PLATEAU_MIN_PX", "PLATEAU_RATIO",
           "SATURATION_KEYWORDS", "TIME_KEYWORDS", "check_utc_offset", "saturation_keyword",
           "saturation_level",
           "exif_time", "fits_time", "image_stem", "is_apple_double",
           "is_image_file", "read_image", "write_solver_fits"]
