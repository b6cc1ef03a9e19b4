"""Night-sky images (FITS, TIFF, PNG, JPEG) read into luminance, and the FITS that solve-field reads.

Readers (each keeps the stored bit depth; measured on 16-bit grey and colour test files):

- FITS (``.fits``, ``.fit``, ``.fts``, optionally ``.gz``): :mod:`astropy.io.fits`, the first
  HDU with a 2-D image (or a 3-plane colour cube); BZERO/BSCALE applied, so unsigned 16-bit
  comes back as uint16.
- TIFF (``.tif``, ``.tiff``): :mod:`tifffile` (any bit depth, colour, planar or not; Pillow
  would cut 16-bit colour to 8 bits per channel).
- PNG and JPEG: Pillow (16-bit grey PNG kept exactly); a 16-bit *colour* PNG, which Pillow cuts
  to 8 bits per channel, is read with :mod:`png` (pypng).

Colour becomes luminance with the Rec. 709 weights (0.2126 R + 0.7152 G + 0.0722 B) of the
stored values (no gamma decoding: a raw sensor image is linear, and a centroid hardly cares for
a JPEG's curve).  A pixel is saturated where any channel is at the integer type's maximum.

Pixel convention: row 0 is the first row stored in the file (the top row of a TIFF, PNG or
JPEG; FITS's first row, which solve-field also calls y = 1), so positions agree with
solve-field's, less one, for every format.

Every problem is one :class:`~starcal.errors.InputError` naming the file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError

#: Rec. 709 (sRGB) luminance weights of R, G, B.
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)
FITS_SUFFIXES = (".fits", ".fit", ".fts", ".fits.gz", ".fit.gz", ".fts.gz")
TIFF_SUFFIXES = (".tif", ".tiff")
PIL_SUFFIXES = (".png", ".jpg", ".jpeg")
#: Every suffix :func:`read_image` reads (lower case).
IMAGE_SUFFIXES = FITS_SUFFIXES + TIFF_SUFFIXES + PIL_SUFFIXES
#: Fewest pixels on a side: a smaller "image" holds no star field.
MIN_SIDE_PX = 16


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
        That level (the integer type's maximum, e.g. 65535; ``inf`` for float data).
    bits : int
        Bits per sample as stored (8, 16, 32; -32 or -64 for floating point).
    channels : int
        1 for grey; 3 or 4 for colour before the luminance conversion.
    path : str
    """

    data: NDArray[np.float64]
    saturated: NDArray[np.bool_]
    saturation: float
    bits: int
    channels: int
    path: str

    @property
    def resolution(self) -> tuple[int, int]:
        """(width, height), px: starcal's order."""
        return int(self.data.shape[1]), int(self.data.shape[0])


def is_image_file(path: str | os.PathLike) -> bool:
    """Whether ``path``'s name ends in one of :data:`IMAGE_SUFFIXES` (any case)."""
    return str(path).lower().endswith(IMAGE_SUFFIXES)


def image_stem(path: str | os.PathLike) -> str:
    """The image's name: the file name without its image suffix (``a.fits.gz`` -> ``a``)."""
    name = Path(path).name
    low = name.lower()
    for s in sorted(IMAGE_SUFFIXES, key=len, reverse=True):
        if low.endswith(s):
            return name[: len(name) - len(s)]
    return Path(path).stem


def read_image(path: str | os.PathLike) -> Image:
    """Read a FITS, TIFF, PNG or JPEG image into luminance (see the module docstring).

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    Image

    Raises
    ------
    InputError
        Naming the file: missing, unknown suffix, not an image (or corrupt), not 2-D, fewer
        than :data:`MIN_SIDE_PX` px on a side, more than 4 channels, or no finite pixel.
    """
    p = Path(path)
    low = p.name.lower()
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a folder, not an image")
    try:
        if low.endswith(FITS_SUFFIXES):
            a, channels_last = _read_fits(p), False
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
    lum, sat_mask, sat, channels = _to_luminance(np.asarray(a), channels_last, p)
    if min(lum.shape) < MIN_SIDE_PX:
        raise InputError(f"{p}: the image is {lum.shape[1]}x{lum.shape[0]} px; too small for "
                         "a star field")
    if not np.isfinite(lum).any():
        raise InputError(f"{p}: no pixel has a finite value")
    return Image(lum, sat_mask, sat, _bits(np.asarray(a)), channels, str(p))


def _to_luminance(a: NDArray, channels_last: bool, p: Path):
    # (luminance float64, saturated mask, saturation level, channels) of a raw array.
    sat = float(np.iinfo(a.dtype).max) if np.issubdtype(a.dtype, np.integer) else float("inf")
    if a.ndim == 2:
        return a.astype(np.float64), a >= sat, sat, 1
    if a.ndim != 3:
        raise InputError(f"{p}: the image array has shape {a.shape}; expected (H, W) or "
                         "(H, W, channels)")
    if not channels_last:
        a = np.moveaxis(a, 0, -1)
    c = a.shape[-1]
    if c == 1:
        return a[..., 0].astype(np.float64), a[..., 0] >= sat, sat, 1
    if c not in (3, 4):
        raise InputError(f"{p}: the image has {c} channels; expected 1, 3 or 4")
    rgb = a[..., :3]  # an alpha channel (c == 4) is ignored
    lum = rgb.astype(np.float64) @ np.asarray(LUMINANCE_WEIGHTS)
    return lum, np.any(rgb >= sat, axis=-1), sat, c


def _bits(a: NDArray) -> int:
    size = 8 * a.dtype.itemsize
    return -size if np.issubdtype(a.dtype, np.floating) else size


def _read_fits(p: Path) -> NDArray:
    from astropy.io import fits

    with fits.open(p, memmap=False) as hdul:
        for hdu in hdul:
            if hdu.is_image and hdu.data is not None and hdu.data.ndim in (2, 3):
                data = np.array(hdu.data)
                if data.ndim == 3 and data.shape[0] not in (1, 3, 4):
                    raise InputError(f"{p}: a FITS cube of shape {data.shape}, not an image")
                return data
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


__all__ = ["IMAGE_SUFFIXES", "Image", "LUMINANCE_WEIGHTS", "image_stem", "is_image_file",
           "read_image", "write_solver_fits"]
