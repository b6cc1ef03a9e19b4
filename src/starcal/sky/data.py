"""Night-sky star matches: stars a plate solver (tetra3, cedar-solve, astrometry.net) matched in
images, each a centroid and a catalogue direction.

The files they come in are read by :mod:`starcal.io.matches_csv` (the matches CSV of MODEL.md
§8) and :mod:`starcal.io.corr` (astrometry.net correspondence files).
"""

from __future__ import annotations

import datetime as _dt
import functools
import math
import re
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.checks import set_float_columns
from ..core.robust import Outlier
from ..errors import InputError

#: Two rows of one image closer than this on the sky (deg, 0.036 arcsec) are the same star.
DUPLICATE_SKY_DEG = 1e-5
#: Two rows of one image closer than this on the detector (px) are the same centroid.
DUPLICATE_PIXEL_PX = 1e-3

Array = NDArray[np.float64]


#: UTC as astropy and ERFA know it begins here (no leap-second or IERS data before).
UTC_FIRST_YEAR = 1960
#: A time more than this many years past the bundled leap-second table's expiry is refused:
#: a slip of the year rather than an observation (within it, the IERS warning stands).
YEARS_PAST_TABLE = 10


@functools.lru_cache(maxsize=1)
def leap_table_expiry() -> _dt.date:
    """The expiry date of the leap-second table astropy bundles (no downloads)."""
    try:
        from astropy.utils import iers

        return _dt.date.fromisoformat(str(iers.LeapSeconds.from_iers_leap_seconds().expires)[:10])
    except Exception:  # pragma: no cover - an astropy without the bundled table
        return _dt.date(2027, 6, 28)


def check_utc_year(year: int, where: str, what: str) -> None:
    """Refuse a UTC time outside the span UTC is known for: before :data:`UTC_FIRST_YEAR`, or
    more than :data:`YEARS_PAST_TABLE` years past the leap-second table's expiry.

    Raises
    ------
    InputError
        Naming ``where`` and ``what`` (the cell or keyword) and the year.
    """
    if year < UTC_FIRST_YEAR:
        raise InputError(f"{where}: {what}: the year {year} is before {UTC_FIRST_YEAR}, when "
                         "UTC began (no leap-second or Earth-orientation data before); a slip "
                         "of the year? give the exposure's time in UTC")
    expiry = leap_table_expiry()
    last = expiry.year + YEARS_PAST_TABLE
    if year > last:
        raise InputError(f"{where}: {what}: the year {year} is far past the bundled "
                         f"leap-second table (it runs to {expiry.isoformat()}; times up to "
                         f"{last} are taken, with a warning where past the IERS table); a slip "
                         "of the year? give the exposure's time in UTC")


#: An ISO 8601 date and time: date, T or a space, hh:mm[:ss[.fff]], optional zone.
_ISO_TIME = re.compile(r"(\d{4})-(\d{2})-(\d{2})[T ](\d{2}):(\d{2})(?::(\d{2})(\.\d+)?)?"
                       r"(Z|[+-]\d{2}(?::?\d{2})?)?")


def parse_time_utc(cell: str, where: str) -> str:
    """An ISO 8601 date and time as UTC, normalised to ``YYYY-MM-DDTHH:MM:SS.ffffff``.

    ``T`` or a space between date and time; seconds and their fraction optional (to the
    microsecond); no zone, ``Z`` or ``+00:00`` mean UTC, another offset is converted.

    Parameters
    ----------
    cell : str
    where : str
        What to name in a message (``"file.csv, line 7"``).

    Raises
    ------
    InputError
        Not that form, or not a real date and time (month 13, 24:00, a leap second); a year
        outside the span UTC is known for (:func:`check_utc_year`: year 1000 or 3000).
    """
    m = _ISO_TIME.fullmatch(cell.strip())
    if m is None:
        raise InputError(f"{where}: time_utc {cell!r} is not an ISO 8601 date and time "
                         "(expected e.g. 2019-07-29T20:47:26 or 2019-07-29T20:47:26.5Z, UTC)")
    y, mo, d, hh, mm, ss, frac, zone = m.groups()
    if ss == "60":
        raise InputError(f"{where}: time_utc {cell!r} is a leap second; give the time to "
                         "23:59:59.999999 or the next second")
    try:
        t = _dt.datetime(int(y), int(mo), int(d), int(hh), int(mm), int(ss or 0))
    except ValueError as e:
        raise InputError(f"{where}: time_utc {cell!r} is not a real date and time "
                         f"({e})") from None
    if frac:  # (a timedelta: 59.9999999 s rounds into the next minute)
        t += _dt.timedelta(microseconds=round(float(frac) * 1e6))
    if zone and zone != "Z":
        sign = 1 if zone[0] == "+" else -1
        digits = zone[1:].replace(":", "")
        off = _dt.timedelta(hours=int(digits[:2]), minutes=int(digits[2:] or 0))
        if off >= _dt.timedelta(hours=24):
            raise InputError(f"{where}: time_utc {cell!r} has an offset of 24 h or more")
        t = t - sign * off
    check_utc_year(t.year, where, f"time_utc {cell!r}")
    return t.strftime("%Y-%m-%dT%H:%M:%S.%f")


@dataclass(frozen=True)
class SkyMatches:
    """Stars matched in night-sky images: centroids and catalogue directions.

    Attributes
    ----------
    image : ndarray of int, shape (N,)
        Index into :attr:`names` of each star's image.
    names : tuple of str, shape (K,)
        Image names in order of first appearance.
    x, y : ndarray, shape (N,)
        Centroid column and row, px.
    ra, dec : ndarray, shape (N,)
        Catalogue right ascension and declination, rad (J2000).
    mag : ndarray, shape (N,) or None
        Catalogue magnitude, where given.
    resolution_px : (int, int) or None
        Image (width, height) in px where the file gives it.
    source : str
        File name (or ``"simulation"``), used in messages.
    rows : ndarray of int, shape (N,) or None
        File line (or table row) of each star, for messages.
    sigma : ndarray, shape (N,) or None
        Centroid standard deviation per axis, px, where known (it weights the fit by 1/σ).
    match_weight : ndarray, shape (N,) or None
        The plate solver's confidence in each match (astrometry.net's ``match_weight``).
    files : tuple of str, shape (K,) or None
        The file each image's stars came from, where they came from several.
    time_utc : tuple of str, shape (K,), or None
        Each image's time, ISO 8601 UTC (``2019-07-29T20:47:26.000``), where the file gives
        it (the matches CSV's ``time_utc`` column).
    apparent : ApparentPlaces or None
        Apparent places applied to the catalogue directions (:mod:`.apparent`): then
        :attr:`directions` are those, in :attr:`frame`; None: the catalogue's J2000.
    """

    image: NDArray[np.int64]
    names: tuple[str, ...]
    x: Array
    y: Array
    ra: Array
    dec: Array
    mag: Array | None = None
    resolution_px: tuple[int, int] | None = None
    source: str = "matches"
    rows: NDArray[np.int64] | None = field(default=None, repr=False)
    sigma: Array | None = None
    match_weight: Array | None = None
    files: tuple[str, ...] | None = None
    time_utc: tuple[str, ...] | None = None
    apparent: Any = field(default=None, repr=False)

    #: What messages call one of the points.
    point_noun = "star"
    #: Lab data's frame counts have no night-sky counterpart.
    n_frames = None

    def __post_init__(self) -> None:
        n = len(self.x)
        object.__setattr__(self, "image", np.asarray(self.image, dtype=np.int64))
        object.__setattr__(self, "names", tuple(self.names))
        set_float_columns(self, ("x", "y", "ra", "dec", "mag", "sigma", "match_weight"), n)
        if self.image.shape != (n,):
            raise ValueError(f"image has shape {self.image.shape}, expected ({n},)")
        if self.rows is not None:
            object.__setattr__(self, "rows", np.asarray(self.rows, dtype=np.int64))
        if self.files is not None:
            object.__setattr__(self, "files", tuple(self.files))
        if self.time_utc is not None:
            object.__setattr__(self, "time_utc", tuple(self.time_utc))
            if len(self.time_utc) != len(self.names):
                raise ValueError(f"time_utc has {len(self.time_utc)} times for "
                                 f"{len(self.names)} images")
        if self.apparent is not None and len(self.apparent.directions) != n:
            raise ValueError("the apparent directions must have one row per star")

    def __len__(self) -> int:
        return len(self.x)

    @property
    def n_images(self) -> int:
        return len(self.names)

    @property
    def xy(self) -> Array:
        """Centroids, shape (N, 2), px."""
        return np.column_stack([self.x, self.y])

    @property
    def directions(self) -> Array:
        """Unit vectors of the stars in :attr:`frame`, shape (N, 3): the catalogue's J2000
        unless apparent places were applied."""
        if self.apparent is not None:
            return self.apparent.directions
        return radec_to_vector(self.ra, self.dec)

    @property
    def catalogue_directions(self) -> Array:
        """Catalogue unit vectors in the celestial (J2000) frame, shape (N, 3)."""
        return radec_to_vector(self.ra, self.dec)

    @property
    def frame(self) -> str:
        """The frame of :attr:`directions`: ``"icrs"``, ``"gcrs"`` or ``"enu"``
        (:data:`starcal.sky.problem.FRAMES`)."""
        return self.apparent.frame if self.apparent is not None else "icrs"

    def with_apparent(self, apparent) -> "SkyMatches":
        """A copy whose :attr:`directions` are those of ``apparent`` (:mod:`.apparent`)."""
        return replace(self, apparent=apparent)

    def stars_per_image(self) -> NDArray[np.int64]:
        """Number of stars in each image, shape (K,)."""
        return np.bincount(self.image, minlength=self.n_images)

    def subset(self, index) -> "SkyMatches":
        """The stars selected by ``index``; images renumbered, empty images dropped."""
        img = self.image[index]
        keep = np.unique(img)
        remap = np.full(self.n_images, -1, dtype=np.int64)
        remap[keep] = np.arange(keep.size)
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        per_image = lambda t: None if t is None else tuple(t[k] for k in keep)  # noqa: E731
        return replace(self, image=remap[img], names=per_image(self.names), x=self.x[index],
                       y=self.y[index], ra=self.ra[index], dec=self.dec[index],
                       mag=pick(self.mag), rows=pick(self.rows), sigma=pick(self.sigma),
                       match_weight=pick(self.match_weight), files=per_image(self.files),
                       time_utc=per_image(self.time_utc),
                       apparent=None if self.apparent is None else self.apparent.subset(index))

    def images(self, which) -> "SkyMatches":
        """The stars of the images with indices ``which`` (iterable of int)."""
        return self.subset(np.isin(self.image, np.asarray(list(which), dtype=np.int64)))

    def row_label(self, i: int) -> str:
        """How messages name star ``i``: the file's line (or row) where known."""
        source = self.files[self.image[i]] if self.files is not None else self.source
        if self.rows is not None:
            return f"{source}, {'row' if self.files is not None else 'line'} {int(self.rows[i])}"
        return f"{source}, star {i}"

    def outlier(self, i: int, residual_px: float, residual_sigma: float) -> "SkyOutlier":
        """The record of star ``i`` flagged as an outlier."""
        return SkyOutlier.of(self, i, residual_px, residual_sigma, image=self.names[self.image[i]],
                             ra_deg=math.degrees(float(self.ra[i])),
                             dec_deg=math.degrees(float(self.dec[i])),
                             file=None if self.files is None else self.files[self.image[i]])


@dataclass(frozen=True)
class SkyOutlier(Outlier):
    """A flagged star: an :class:`~starcal.core.robust.Outlier`, its image and catalogue star.

    Attributes
    ----------
    image : str
    ra_deg, dec_deg : float
        The catalogue star it was matched to, deg.
    file : str or None
        The file of its image where each image has its own (a ``.corr``); ``line`` is then
        the table's row.
    """

    image: str
    ra_deg: float
    dec_deg: float
    file: str | None = None

    def where(self) -> str:
        if self.file is not None and self.line is not None:
            return f"image {self.image!r} ({self.file}, row {self.line})"
        return f"image {self.image!r}, {super().where()}"

    def what(self) -> str:
        return (f"{super().what()} matched to RA {self.ra_deg:.5f}, Dec {self.dec_deg:.5f} "
                "deg")


def radec_to_vector(ra: ArrayLike, dec: ArrayLike) -> Array:
    """Unit vectors ``(cos δ cos α, cos δ sin α, sin δ)`` of RA α, Dec δ in rad; shape (..., 3)."""
    ra = np.asarray(ra, dtype=float)
    dec = np.asarray(dec, dtype=float)
    c = np.cos(dec)
    return np.stack([c * np.cos(ra), c * np.sin(ra), np.sin(dec)], axis=-1)


def vector_to_radec(v: ArrayLike) -> tuple[Array, Array]:
    """RA in [0, 2π) and Dec in [−π/2, π/2], rad, of vectors ``v`` (..., 3)."""
    v = np.asarray(v, dtype=float)
    ra = np.mod(np.arctan2(v[..., 1], v[..., 0]), 2 * math.pi)
    dec = np.arctan2(v[..., 2], np.hypot(v[..., 0], v[..., 1]))
    return ra, dec


def check_duplicates(m: SkyMatches) -> None:
    """Raise :class:`InputError` where one image lists the same star or centroid twice.

    The pairs of :func:`close_pairs` (by sorting: 10⁶ stars, 20 per image, 0.66 s where one
    k-d tree per kind took 2.2 s), in catalogue directions (chord ~ angle for tiny
    separations) and in pixels; the first duplicate in file order of the first such image is
    named.
    """
    if len(m) < 2:
        return
    found = []  # (image, kind, i, j)
    for kind, (pts, tol) in enumerate(((m.catalogue_directions, math.radians(DUPLICATE_SKY_DEG)),
                                       (m.xy, DUPLICATE_PIXEL_PX))):
        pairs = close_pairs(pts, m.image, tol)
        if len(pairs):
            # The first image's first pair: the min over (image, kind, i, j).
            k = m.image[pairs[:, 0]]
            best = np.lexsort((pairs[:, 1], pairs[:, 0], k))[0]
            found.append((int(k[best]), kind, int(pairs[best, 0]), int(pairs[best, 1])))
    if found:
        k, kind, i, j = min(found)
        what = ("catalogue star (same RA/Dec)", "centroid (same x/y)")[kind]
        raise InputError(f"{m.row_label(j)}: the same {what} as {m.row_label(i)}, in image "
                         f"{m.names[k]!r}; each star may be matched once per image")


def close_pairs(pts: Array, image: NDArray[np.int64], tol: float) -> NDArray[np.int64]:
    """Every pair (i, j), i < j, of points of one image closer than ``tol`` (Euclidean).

    The points sorted by image, then by their first coordinate: a point can only be within
    ``tol`` of the next ones in that order whose first coordinate is within ``tol`` of its own,
    so pass ``s`` compares every point with the ``s``-th next one and drops those whose
    ``s``-th next is already too far (or in another image); real matches need one or two
    passes.

    Parameters
    ----------
    pts : ndarray, shape (N, d)
        Points (finite).
    image : ndarray, shape (N,)
        Each point's image.
    tol : float
        Distance, in the points' unit.

    Returns
    -------
    ndarray, shape (M, 2)
        Row indices, each row sorted; in no particular order.
    """
    n = len(pts)
    order = np.lexsort((pts[:, 0], image))
    img, x0 = image[order], pts[order, 0]
    found = []
    i = np.arange(n - 1)
    s = 1
    while i.size:
        j = i + s
        i, j = i[j < n], j[j < n]
        near = (img[j] == img[i]) & (x0[j] - x0[i] < tol)
        i, j = i[near], j[near]
        a, b = order[i], order[j]
        close = np.linalg.norm(pts[a] - pts[b], axis=1) < tol
        if close.any():
            found.append(np.column_stack([a[close], b[close]]))
        s += 1
    if not found:
        return np.empty((0, 2), dtype=np.int64)
    return np.sort(np.concatenate(found), axis=1)
