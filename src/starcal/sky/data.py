"""Night-sky star matches (MODEL.md §8): what a plate solver such as tetra3 gives.

CSV, header required, ``#`` lines are comments, one row per matched star::

    image,x_px,y_px,ra_deg,dec_deg[,mag][,width_px,height_px]

``image`` names the image (any text without commas); ``x_px`` is the column and ``y_px`` the row,
(0, 0) the centre of the top-left pixel; ``ra_deg``, ``dec_deg`` the catalogue position (J2000).
Where the file gives ``width_px`` and ``height_px`` (both or neither), every image must have the
same size.  Every problem is an :class:`~starcal.errors.InputError` naming the file and line.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..lab.data import set_float_columns
from ..errors import InputError
from ..io.table import parse_number, read_table, read_text_file

REQUIRED = ("image", "x_px", "y_px", "ra_deg", "dec_deg")
OPTIONAL = ("mag", "width_px", "height_px")

#: Two rows of one image closer than this on the sky (deg, 0.036 arcsec) are the same star.
DUPLICATE_SKY_DEG = 1e-5
#: Two rows of one image closer than this on the detector (px) are the same centroid.
DUPLICATE_PIXEL_PX = 1e-3

Array = NDArray[np.float64]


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
        File line of each star, for messages.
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

    def __post_init__(self) -> None:
        n = len(self.x)
        object.__setattr__(self, "image", np.asarray(self.image, dtype=np.int64))
        object.__setattr__(self, "names", tuple(self.names))
        set_float_columns(self, ("x", "y", "ra", "dec", "mag"), n)
        if self.image.shape != (n,):
            raise ValueError(f"image has shape {self.image.shape}, expected ({n},)")
        if self.rows is not None:
            object.__setattr__(self, "rows", np.asarray(self.rows, dtype=np.int64))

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
        """Catalogue unit vectors in the celestial (J2000) frame, shape (N, 3)."""
        return radec_to_vector(self.ra, self.dec)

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
        return SkyMatches(remap[img], tuple(self.names[k] for k in keep), self.x[index],
                          self.y[index], self.ra[index], self.dec[index], pick(self.mag),
                          self.resolution_px, self.source, pick(self.rows))

    def images(self, which) -> "SkyMatches":
        """The stars of the images with indices ``which`` (iterable of int)."""
        return self.subset(np.isin(self.image, np.asarray(list(which), dtype=np.int64)))

    def row_label(self, i: int) -> str:
        """How messages name star ``i``: the file's line where known."""
        if self.rows is not None:
            return f"{self.source}, line {int(self.rows[i])}"
        return f"{self.source}, star {i}"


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


def read_matches_csv(path: str | os.PathLike) -> SkyMatches:
    """Read a night-sky matches CSV file (see the module docstring).

    Raises
    ------
    InputError
        Unreadable file; missing, misspelt or repeated columns; rows of the wrong length;
        empty image names; non-numeric or non-finite cells; RA outside [0, 360] deg or Dec
        outside [−90, 90] deg; images of different sizes; the same star or centroid twice in
        one image.
    """
    return parse_matches_csv(read_text_file(path), str(Path(path)))


def parse_matches_csv(text: str, source: str = "<text>") -> SkyMatches:
    """Parse the text of a matches CSV file; see :func:`read_matches_csv`."""
    t = read_table(text, source, REQUIRED, OPTIONAL, paired=(("width_px", "height_px"),))
    cols = t.columns
    numeric = [c for c in cols if c != "image"]
    values = {c: np.empty(len(t)) for c in numeric}
    lines = np.empty(len(t), dtype=np.int64)
    names: dict[str, int] = {}
    image = np.empty(len(t), dtype=np.int64)
    # Row by row, so that the first bad line of the file is the one reported.
    for k, lineno, cells in t.records():
        lines[k] = lineno
        name = cells[cols["image"]]
        if not name:
            raise InputError(f"{source}, line {lineno}: empty image name")
        image[k] = names.setdefault(name, len(names))
        for c in numeric:
            values[c][k] = parse_number(cells[cols[c]], c, source, lineno)
        ra, dec = values["ra_deg"][k], values["dec_deg"][k]
        if not 0.0 <= ra <= 360.0:
            raise InputError(f"{source}, line {lineno}: ra_deg {cells[cols['ra_deg']]} is "
                             "outside [0, 360] deg")
        if not -90.0 <= dec <= 90.0:
            raise InputError(f"{source}, line {lineno}: dec_deg {cells[cols['dec_deg']]} is "
                             "outside [-90, 90] deg")
    resolution = _common_size(values, lines, image, list(names), source)
    m = SkyMatches(image, tuple(names), values["x_px"], values["y_px"],
                   np.radians(values["ra_deg"]), np.radians(values["dec_deg"]),
                   values.get("mag"), resolution, source, lines)
    check_duplicates(m)
    return m


def check_duplicates(m: SkyMatches) -> None:
    """Raise :class:`InputError` where one image lists the same star or centroid twice."""
    d = m.directions
    for k in range(m.n_images):
        idx = np.flatnonzero(m.image == k)
        if idx.size < 2:
            continue
        # Chord length ~ angle for tiny separations.
        sky = np.linalg.norm(d[idx, None] - d[None, idx], axis=-1) < math.radians(DUPLICATE_SKY_DEG)
        pix = np.hypot(m.x[idx, None] - m.x[None, idx],
                       m.y[idx, None] - m.y[None, idx]) < DUPLICATE_PIXEL_PX
        for same, what in ((sky, "catalogue star (same RA/Dec)"), (pix, "centroid (same x/y)")):
            same = np.triu(same, 1)
            if same.any():
                i, j = np.argwhere(same)[0]
                raise InputError(f"{m.row_label(int(idx[j]))}: the same {what} as "
                                 f"{m.row_label(int(idx[i]))}, in image {m.names[k]!r}; "
                                 "each star may be matched once per image")


def _common_size(values: dict[str, Array], lines: NDArray[np.int64], image: NDArray[np.int64],
                 names: list[str], source: str) -> tuple[int, int] | None:
    if "width_px" not in values:
        return None
    w, h = values["width_px"], values["height_px"]
    bad = np.flatnonzero((w != np.round(w)) | (h != np.round(h)) | (w < 2) | (h < 2))
    if bad.size:
        raise InputError(f"{source}, line {lines[bad[0]]}: width_px and height_px must be whole "
                         "numbers of at least 2")
    differ = np.flatnonzero((w != w[0]) | (h != h[0]))
    if differ.size:
        i = int(differ[0])
        raise InputError(f"{source}, line {lines[i]}: image {names[image[i]]!r} is "
                         f"{w[i]:g}x{h[i]:g} px but image {names[image[0]]!r} (line {lines[0]}) "
                         f"is {w[0]:g}x{h[0]:g} px; all images must come from one sensor at one "
                         "size")
    return int(w[0]), int(h[0])


def format_matches_csv(m: SkyMatches, comments: list[str] | None = None) -> str:
    """The text of a matches CSV file for ``m`` (full precision)."""
    out = [f"# {c}" for c in (comments or [])]
    cols = list(REQUIRED) + (["mag"] if m.mag is not None else [])
    out.append(",".join(cols))
    ra, dec = np.degrees(m.ra), np.degrees(m.dec)
    for i in range(len(m)):
        cells = [m.names[m.image[i]], f"{m.x[i]:.10f}", f"{m.y[i]:.10f}", repr(float(ra[i])),
                 repr(float(dec[i]))]
        if m.mag is not None:
            cells.append(f"{m.mag[i]:.3f}")
        out.append(",".join(cells))
    return "\n".join(out) + "\n"
