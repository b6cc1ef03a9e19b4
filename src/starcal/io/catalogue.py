"""A whole-sky star catalogue from an astrometry.net index file (Tycho-2, to a magnitude).

The Debian package ``astrometry-data-tycho2-10-19-littleendian`` installs
``/usr/share/astrometry/index-tycho2-{10..19}.littleendian.fits``; the densest,
``index-tycho2-10``, holds 362 950 Tycho-2 stars with their V_T magnitude (``MAG_VT``).  An
index file is a FITS file whose star positions are the kd-tree's data, ``kdtree_data_stars``:
unit vectors (x, y, z) in the J2000 frame as native-endian u32, with
``value = lower + u32 / scale`` (``kdtree_range_stars``: three lower bounds, three upper bounds
and the scale, doubles), and the magnitudes a tag-along table.  :func:`read_index_catalogue`
reads those directly (no ``query-starkd``), so a Monte Carlo over the whole sky needs no
subprocess per pointing (:mod:`starcal.budget`).

Completeness: an index keeps the brightest stars of each of its sky cells (it is
"uniformised" for plate solving), so it lacks faint stars where the sky is crowded.  In
``index-tycho2-10`` the count grows by 3.2, 3.0 and 2.8 per magnitude from V_T 6 to 9 (4 305,
13 807, 41 343, 117 574 stars below 6, 7, 8, 9), the growth of a complete catalogue, then by
2.2 and 1.4: complete to about V_T 9.  Tycho-2 itself lacks some of the very brightest stars.
"""

from __future__ import annotations

import glob
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError

Array = NDArray[np.float64]

#: Where the Debian/Ubuntu package puts the index files.
DEFAULT_INDEX_GLOB = "/usr/share/astrometry/index-tycho2-10*.fits"
#: Fainter than this the densest Tycho-2 index is not complete (see the module docstring).
COMPLETE_TO_MAG = 9.0


@dataclass(frozen=True)
class Catalogue:
    """Stars as unit vectors and magnitudes.

    Attributes
    ----------
    vectors : ndarray, shape (M, 3)
        Unit vectors, J2000 (ICRS) frame.
    mag : ndarray, shape (M,)
        V_T magnitudes.
    source : str
        The file read.
    magnitude_limit : float
        The faintest magnitude kept.
    """

    vectors: Array
    mag: Array
    source: str
    magnitude_limit: float

    def __len__(self) -> int:
        return len(self.mag)


def default_index() -> str:
    """The densest Tycho-2 index file installed, or one :class:`InputError` naming the package.

    Returns
    -------
    str
        Its path.
    """
    files = sorted(glob.glob(DEFAULT_INDEX_GLOB))
    if not files:
        raise InputError("no Tycho-2 index file (index-tycho2-10*.fits) in /usr/share/astrometry: "
                         "install astrometry-data-tycho2-10-19-littleendian, or give the "
                         "catalogue's path (--catalogue)")
    return files[0]


def read_index_catalogue(path: str | os.PathLike | None = None, magnitude_limit: float = 6.5
                         ) -> Catalogue:
    """The stars of an astrometry.net index file down to ``magnitude_limit``.

    Parameters
    ----------
    path : path-like, optional
        The index file (default :func:`default_index`).
    magnitude_limit : float
        Keep stars with V_T <= this.

    Returns
    -------
    Catalogue

    Raises
    ------
    InputError
        Not a readable index file (no star kd-tree or no ``MAG_VT`` tag-along column), or a
        limit that is not a finite number.
    """
    from astropy.io import fits

    if isinstance(magnitude_limit, bool) or not isinstance(magnitude_limit, (int, float)) \
            or not math.isfinite(magnitude_limit):
        raise InputError(f"magnitude limit must be a finite number, got {magnitude_limit!r}")
    path = default_index() if path is None else os.fspath(path)
    try:
        with fits.open(path, memmap=False) as h:
            by_col = {}
            for hdu in h[1:]:
                cols = getattr(hdu, "columns", None)
                if cols is not None and len(cols.names) == 1:
                    by_col[cols.names[0]] = hdu
            rng = np.frombuffer(by_col["kdtree_range_stars"].data.tobytes(), dtype="<f8")
            raw = np.frombuffer(by_col["kdtree_data_stars"].data.tobytes(), dtype="<u4")
            mag = np.asarray(by_col["MAG_VT"].data["MAG_VT"], dtype=float)
    except (OSError, KeyError, TypeError, ValueError, IndexError) as e:
        why = f"no {e.args[0]!r} table" if isinstance(e, KeyError) else str(e)
        raise InputError(f"{path}: not an astrometry.net index file with magnitudes ({why})"
                         ) from None
    if rng.size != 7 or raw.size != 3 * mag.size:
        raise InputError(f"{path}: its star kd-tree does not hold 3-D unit vectors")
    xyz = rng[:3] + raw.reshape(-1, 3) / rng[6]
    keep = np.isfinite(mag) & (mag <= magnitude_limit)
    v = xyz[keep]
    v /= np.linalg.norm(v, axis=1, keepdims=True)  # the u32 grid: 5e-10 off unit length
    return Catalogue(v, mag[keep], str(Path(path)), float(magnitude_limit))


__all__ = ["COMPLETE_TO_MAG", "Catalogue", "DEFAULT_INDEX_GLOB", "default_index",
           "read_index_catalogue"]
