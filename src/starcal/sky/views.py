"""One view given twice: two images that are the same look at the sky under two names.

A view counted twice makes its held-out error an in-sample one (the copy predicts itself) and
every stderr too small (the same stars weigh twice: f of the feb16 files 8.32 -> 7.57 px with one
``.corr`` copied).  :func:`~starcal.imaging.matches.image_paths` refuses two files of the same bytes;
this module catches the same view in other clothes, for every input:

- :func:`check_distinct_views` (matches CSV, ``.corr`` files, and the stars ``--images`` found):
  two images with the same set of catalogue stars at the same pixels (within
  :data:`SAME_VIEW_PX`), or whose optical axes point the same way to within
  :data:`SAME_BORESIGHT_DEG`;
- :func:`pixel_digest` (``--images``): the same decoded pixels (a TIFF and the same pixels saved
  as FITS or PNG), checked before anything is solved.

Each is one :class:`~starcal.errors.InputError` naming both images.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

from ..errors import InputError
from .data import DUPLICATE_SKY_DEG, SkyMatches
from ..model.rotations import batched_kabsch
from .pinhole import focal_from_pairs, pinhole_directions

#: Two images whose every star is within this of the other's (px) show one view: ten times the
#: matches CSV's rounding (1e-4 px), ten times below the least centroid σ any method states
#: (0.03 px on the tetra3 stars), and two real exposures move on the detector by far more (the
#: sky turns 15 arcsec a second, 0.4 px at f = 5000 px).
SAME_VIEW_PX = 1e-2
#: Two optical axes closer than this (deg, 0.36 arcsec, 2e-3 px at f = 5000 px: far below any
#: pointing repeatability) are one pointing, so one view.
SAME_BORESIGHT_DEG = 1e-4
#: What a view given twice does, for the messages.
TWICE = ("one view given twice would count as two (its held-out error in-sample, every stderr "
         "too small); give each image once")


def _label(m: SkyMatches, k: int) -> str:
    # An image as messages name it: its file where each image has one, else its name.
    return m.files[k] if m.files is not None else f"image {m.names[k]!r}"


def _pair(m: SkyMatches, later: int, earlier: int) -> str:
    # "B and A" (the later one first, as the same-bytes check says it), with the file for a CSV.
    where = "" if m.files is not None else f"{m.source}: "
    return f"{where}{_label(m, later)} and {_label(m, earlier)}"


def check_distinct_views(matches: SkyMatches, resolution: tuple[int, int]) -> None:
    """Raise :class:`InputError` where two images of ``matches`` are one view (module docstring).

    Parameters
    ----------
    matches : SkyMatches
        In the catalogue's frame (before apparent places: in a local frame a fixed camera's
        images all point the same way).
    resolution : (int, int)
        Detector (width, height), px: the pinhole centre of the boresight test.
    """
    K = matches.n_images
    if K < 2:
        return
    # A star's identity: its catalogue position on the grid that already tells one star from
    # another within an image.
    ra = np.round(np.degrees(matches.ra) / DUPLICATE_SKY_DEG).astype(np.int64)
    dec = np.round(np.degrees(matches.dec) / DUPLICATE_SKY_DEG).astype(np.int64)
    # Every image's stars by (ra, dec) in one sort (ties in file order), then one key per
    # image: a slice of one array (a sort and two arrays per image took 0.6 s at 10,000).
    order = np.lexsort((dec, ra, matches.image))
    bounds = np.searchsorted(matches.image[order], np.arange(K + 1))
    keys = np.column_stack([ra[order], dec[order]])
    xys = np.column_stack([matches.x[order], matches.y[order]])
    seen: dict[bytes, list[tuple[int, np.ndarray]]] = {}
    for k in range(K):
        a, b = bounds[k], bounds[k + 1]
        key = keys[a:b].tobytes()
        xy = xys[a:b]
        for j, other in seen.get(key, []):
            if np.max(np.abs(xy - other)) <= SAME_VIEW_PX:
                raise InputError(f"{_pair(matches, k, j)} hold the same {b - a} stars at the "
                                 f"same pixels (within {SAME_VIEW_PX:g} px): {TWICE}")
        seen.setdefault(key, []).append((k, xy))
    b = _boresights(matches, resolution)
    from scipy.spatial import cKDTree

    chord = 2.0 * math.sin(math.radians(SAME_BORESIGHT_DEG) / 2.0)
    pairs = sorted(cKDTree(b).query_pairs(chord))
    if pairs:
        j, k = pairs[0]
        angle = math.degrees(2.0 * math.asin(min(np.linalg.norm(b[j] - b[k]) / 2.0, 1.0)))
        raise InputError(f"{_pair(matches, k, j)} point the same way (optical axes "
                         f"{angle * 3600:.2g} arcsec apart, within {SAME_BORESIGHT_DEG:g} deg): "
                         f"{TWICE}")


def _boresights(matches: SkyMatches, resolution: tuple[int, int]) -> np.ndarray:
    """Each image's optical axis in the matches' frame, unit (K, 3): Kabsch of its stars through
    a pinhole of the star pairs' f, centred (the same for two copies, whatever f's error)."""

    w, h = resolution
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)
    f = focal_from_pairs(matches, centre)
    c = pinhole_directions(matches.xy, f, centre)
    R = batched_kabsch(matches.directions, c, matches.image, matches.n_images)
    return R[:, 2, :]


def pixel_digest(data: np.ndarray) -> bytes:
    """SHA-256 of decoded pixels (shape and float64 values): equal for the same pixels in any
    file format."""
    a = np.ascontiguousarray(data, dtype=np.float64)
    h = hashlib.sha256(repr(a.shape).encode())
    h.update(a.tobytes())
    return h.digest()


__all__ = ["SAME_BORESIGHT_DEG", "SAME_VIEW_PX", "check_distinct_views", "pixel_digest"]
