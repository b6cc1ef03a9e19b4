"""The night-sky matches CSV (MODEL.md §8): what a plate solver such as tetra3 gives.

CSV, header required, ``#`` lines are comments, one row per matched star::

    image,x_px,y_px,ra_deg,dec_deg[,mag][,sigma_px][,width_px,height_px][,time_utc]

An empty ``mag`` cell is a star whose magnitude is not known (NaN).  ``image`` names the image
(any text without commas); ``x_px`` is the column and ``y_px`` the row,
(0, 0) the centre of the top-left pixel; ``ra_deg``, ``dec_deg`` the catalogue position (J2000);
``sigma_px`` the centroid's standard deviation per axis (it weights the fit by 1/σ; a σ more
than :data:`SIGMA_SPREAD_MAX` times below the median of the file's, whose weight alone would
outweigh a million typical stars, is refused naming its line: a unit slip or a placeholder, it
made every model "NOT CONVERGED" without a word on the cause).  Where the
file gives ``width_px`` and ``height_px`` (both or neither), every image must have the same size.
``time_utc`` is the image's time, ISO 8601 in UTC (``2019-07-29T20:47:26``, ``...26.25Z``; an
explicit offset such as ``+02:00`` is converted to UTC), the same on every row of an image
(:func:`parse_time_utc`); with a site it gives apparent places (:mod:`starcal.sky.apparent`).
Every problem is an :class:`~starcal.errors.InputError` naming the file and line.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..sky.data import SkyMatches, check_duplicates, parse_time_utc
from .table import parse_number, read_table, read_text_file, split_columns

REQUIRED = ("image", "x_px", "y_px", "ra_deg", "dec_deg")
OPTIONAL = ("mag", "sigma_px", "width_px", "height_px", "time_utc")
#: A ``sigma_px`` this many times below the median of the file's is refused (module docstring).
SIGMA_SPREAD_MAX = 1000.0
PAIRED = (("width_px", "height_px"),)
#: Columns that are text, not numbers.
TEXT_COLUMNS = ("image", "time_utc")
#: Optional columns whose empty cell means "not known for this star" (NaN), not an error.
BLANK_OK = ("mag",)

Array = NDArray[np.float64]


def read_matches_session(path: str | os.PathLike) -> tuple[SkyMatches, float | None]:
    """A matches CSV and the temperature of its session (a ``# temperature_c: T`` line; None
    without one)."""
    from .table import comment_temperatures, one_temperature, read_text_file

    source = str(path)
    return read_matches_csv(path), one_temperature(
        comment_temperatures(read_text_file(path), source), source)


def read_matches_csv(path: str | os.PathLike) -> SkyMatches:
    """Read a night-sky matches CSV file (see the module docstring).

    Raises
    ------
    InputError
        Unreadable file; missing, misspelt or repeated columns; rows of the wrong length;
        empty image names; non-numeric or non-finite cells; a ``sigma_px`` more than
        :data:`SIGMA_SPREAD_MAX` times below the median; RA outside [0, 360] deg or Dec
        outside [−90, 90] deg; images of different sizes; the same star or centroid twice in
        one image.
    """
    return parse_matches_csv(read_text_file(path), str(Path(path)))


def parse_matches_csv(text: str, source: str = "<text>") -> SkyMatches:
    """Parse the text of a matches CSV file; see :func:`read_matches_csv`.

    A plain file (no quotes, every row of the header's length, every number good) is read by
    column (:func:`~starcal.io.table.split_columns`); any other is read row by row
    (:func:`parse_matches_csv_by_row`), which names the first bad line.  Both give the same
    :class:`~starcal.sky.data.SkyMatches`, to the bit.
    """
    names: dict[str, int] = {}
    row = itertools.count()

    def image_of(cells):  # each row's image as the row where its name first appears
        return np.fromiter(map(names.setdefault, cells, row), dtype=np.int64, count=len(cells))

    def numbers(cells):
        return np.fromiter(map(float, cells), dtype=float, count=len(cells))

    # Converted chunk by chunk as the text is split (split_columns' convert): the cells of
    # 2 million rows as strings took 1 GB.
    convert = {c: numbers for c in REQUIRED + OPTIONAL if c not in TEXT_COLUMNS}
    try:
        split = split_columns(text, source, REQUIRED, OPTIONAL, paired=PAIRED,
                              convert={**convert, "image": image_of})
    except ValueError:  # a cell that is not a number: the row reader names it
        return parse_matches_csv_by_row(text, source)
    if split is None:
        return parse_matches_csv_by_row(text, source)
    cols, lines, cells = split
    # setdefault's second argument counts every row: renumber the images 0, 1, 2, ...
    names = {name: k for k, name in enumerate(names)}
    image = _first_appearance(cells["image"])
    values = {c: cells[c] for c in cols if c not in TEXT_COLUMNS}
    if "" in names or not _valid(values):
        return parse_matches_csv_by_row(text, source)
    return _matches(values, lines, image, names, cells.get("time_utc"), source)


def parse_matches_csv_by_row(text: str, source: str = "<text>") -> SkyMatches:
    """:func:`parse_matches_csv` row by row: the reader that names the first bad line."""
    t = read_table(text, source, REQUIRED, OPTIONAL, paired=PAIRED)
    cols = t.columns
    records = list(t.records())  # (checks every row's number of cells, first bad row first)
    numeric = [c for c in cols if c not in TEXT_COLUMNS]
    lines = np.fromiter((r[1] for r in records), dtype=np.int64, count=len(records))
    names: dict[str, int] = {}
    image = np.fromiter((names.setdefault(r[2][cols["image"]], len(names)) for r in records),
                        dtype=np.int64, count=len(records))
    values = _columns_fast(records, cols, numeric)
    if values is None or "" in names:
        # Something is wrong: row by row, so that the first bad line of the file is named.
        values = _columns_by_row(records, cols, numeric, source)
    times = [r[2][cols["time_utc"]] for r in records] if "time_utc" in cols else None
    return _matches(values, lines, image, names, times, source)


def _first_appearance(first_row: NDArray[np.int64]) -> NDArray[np.int64]:
    # Each row's image as the row where it first appears -> as 0, 1, 2, ... in that order.
    _, index = np.unique(first_row, return_inverse=True)
    return index.astype(np.int64).reshape(-1)


def _matches(values: dict[str, Array], lines: NDArray[np.int64], image: NDArray[np.int64],
             names: dict[str, int] | tuple[str, ...], times: list[str] | None, source: str, *,
             where=None, files: tuple[str, ...] | None = None,
             image_times: tuple[str, ...] | None = None) -> SkyMatches:
    # The checks on whole columns and the SkyMatches, for both readers (and the Parquet one,
    # whose ``where(i)`` names a file's row, ``files`` each image's file, and which gives
    # ``image_times``, one per image, already checked, in place of the rows' ``times``).
    where = where or (lambda i: f"{source}, line {lines[i]}")
    if "sigma_px" in values:
        _check_sigma_spread(values["sigma_px"], where)
    resolution = _common_size(values, image, list(names), where)
    if times is not None:
        image_times = _image_times(times, image, list(names), where)
    m = SkyMatches(image, tuple(names), values["x_px"], values["y_px"],
                   np.radians(values["ra_deg"]), np.radians(values["dec_deg"]),
                   values.get("mag"), resolution, source, lines, sigma=values.get("sigma_px"),
                   time_utc=image_times, files=files)
    check_duplicates(m)
    return m


def first_bad_value(values: dict[str, Array], blank_ok=BLANK_OK) -> tuple[int, str] | None:
    """The first row (index) of whole numeric columns that no reader takes, with what is wrong
    with it (``"x_px is nan"``, ``"ra_deg 400 is outside [0, 360] deg"``), or None.

    The checks of :func:`_columns_by_row` for all rows at once; a ``blank_ok`` column
    (``mag``) may be NaN (not known) but not infinite.
    """
    bad: list[tuple[int, str]] = []
    for c, v in values.items():
        wrong = np.isinf(v) if c in blank_ok else ~np.isfinite(v)
        if wrong.any():
            i = int(np.argmax(wrong))
            bad.append((i, f"{c} is {v[i]}"))
    checks = (("ra_deg", lambda v: (v >= 0) & (v <= 360), "is outside [0, 360] deg"),
              ("dec_deg", lambda v: (v >= -90) & (v <= 90), "is outside [-90, 90] deg"),
              ("sigma_px", lambda v: v > 0, "must be > 0"))
    for c, good, what in checks:
        if c in values:
            with np.errstate(invalid="ignore"):
                wrong = ~good(values[c]) & np.isfinite(values[c])
            if wrong.any():
                i = int(np.argmax(wrong))
                bad.append((i, f"{c} {values[c][i]:g} {what}"))
    return min(bad) if bad else None


def _valid(values: dict[str, Array]) -> bool:
    # The checks of _columns_by_row, for all rows at once (every column finite).
    return first_bad_value(values, blank_ok=()) is None


def _columns_fast(records, cols, numeric) -> dict[str, Array] | None:
    # Every numeric column converted at once (200,000 rows: a tenth of the time of a Python
    # loop over cells); None where any cell is bad, for the row-by-row loop to name it.
    try:
        values = {c: np.array([r[2][cols[c]] for r in records], dtype=float)
                  for c in numeric if c not in BLANK_OK}
        for c in BLANK_OK:
            if c in numeric:
                cells = [r[2][cols[c]] for r in records]
                blank = np.array([not v.strip() for v in cells], dtype=bool)
                v = np.array(["nan" if b else x for x, b in zip(cells, blank)], dtype=float)
                if not np.isfinite(v[~blank]).all():
                    return None
                values[c] = v
    except ValueError:
        return None
    checked = {c: v for c, v in values.items() if c not in BLANK_OK}
    return values if _valid(checked) else None


def _columns_by_row(records, cols, numeric, source) -> dict[str, Array]:
    values = {c: np.empty(len(records)) for c in numeric}
    for k, lineno, cells in records:
        if not cells[cols["image"]]:
            raise InputError(f"{source}, line {lineno}: empty image name")
        for c in numeric:
            if c in BLANK_OK and not cells[cols[c]].strip():
                values[c][k] = np.nan  # not known for this star
                continue
            values[c][k] = parse_number(cells[cols[c]], c, source, lineno)
        ra, dec = values["ra_deg"][k], values["dec_deg"][k]
        if not 0.0 <= ra <= 360.0:
            raise InputError(f"{source}, line {lineno}: ra_deg {cells[cols['ra_deg']]} is "
                             "outside [0, 360] deg")
        if not -90.0 <= dec <= 90.0:
            raise InputError(f"{source}, line {lineno}: dec_deg {cells[cols['dec_deg']]} is "
                             "outside [-90, 90] deg")
        if "sigma_px" in values and not values["sigma_px"][k] > 0:
            raise InputError(f"{source}, line {lineno}: sigma_px must be > 0, got "
                             f"{cells[cols['sigma_px']]}")
    return values


def _check_sigma_spread(sigma: Array, where) -> None:
    # One star's σ far below the others' gives it a weight that decides the fit alone.
    med = float(np.median(sigma))
    low = np.flatnonzero(sigma * SIGMA_SPREAD_MAX < med)
    if low.size:
        i = int(low[np.argmin(sigma[low])])
        share = float(sigma[i] ** -2 / np.sum(sigma ** -2.0))
        more = f" (and {low.size - 1} more such rows)" if low.size > 1 else ""
        raise InputError(f"{where(i)}: sigma_px {sigma[i]:g} is "
                         f"{med / sigma[i]:.3g} times below the median {med:g} of the file's"
                         f"{more}: its weight 1/σ² would be {100 * share:.4g} % of the whole "
                         "fit's, so this one star would decide the calibration; give its real "
                         "σ (in px, as the others'), or remove the row")


def _image_times(cells: list[str], image, names: list[str], label) -> tuple[str, ...]:
    # One time per image: every row of an image gives the same one (after normalising).
    # label(i): "FILE, line L" of row i (the last word and number name another row).
    K = len(names)
    first: list[int | None] = [None] * K
    times: list[str | None] = [None] * K

    for k, (cell, img) in enumerate(zip(cells, image)):
        where = label(k)
        if not cell:
            others = [i for i in np.flatnonzero(image == img) if cells[i]]
            if others:
                raise InputError(f"{where}: no time_utc, but {_row_only(label, others[0])} of the same "
                                 f"image {names[img]!r} has one; give the image's time on "
                                 "every one of its rows")
            raise InputError(f"{where}: image {names[img]!r} has no time_utc; give every image "
                             "its time (or drop the time_utc column)")
        t = parse_time_utc(cell, where)
        if times[img] is None:
            times[img], first[img] = t, k
        elif times[img] != t:
            raise InputError(f"{where}: time_utc {cell} differs from {_row_only(label, first[img])}'s "
                             f"{times[img].replace('.000000', '')} for the same image "
                             f"{names[img]!r}; an image has one time")
    return tuple(times)  # type: ignore[arg-type]


def _row_only(where, i: int) -> str:
    # "line 3" (or "row 3") of where(i) = "FILE, line 3": another row of the same file named.
    return " ".join(where(i).rsplit(" ", 2)[-2:])


def _common_size(values: dict[str, Array], image: NDArray[np.int64], names: list[str],
                 where) -> tuple[int, int] | None:
    if "width_px" not in values:
        return None
    w, h = values["width_px"], values["height_px"]
    bad = np.flatnonzero((w != np.round(w)) | (h != np.round(h)) | (w < 2) | (h < 2))
    if bad.size:
        raise InputError(f"{where(bad[0])}: width_px and height_px must be whole "
                         "numbers of at least 2")
    differ = np.flatnonzero((w != w[0]) | (h != h[0]))
    if differ.size:
        i = int(differ[0])
        raise InputError(f"{where(i)}: image {names[image[i]]!r} is "
                         f"{w[i]:g}x{h[i]:g} px but image {names[image[0]]!r} ({_row_only(where, 0)}) "
                         f"is {w[0]:g}x{h[0]:g} px; all images must come from one sensor at one "
                         "size")
    return int(w[0]), int(h[0])


def _text_cell(s: str) -> str:
    # RFC 4180 quoting where the reader would otherwise split, strip or skip the cell (a comma,
    # a quote, a line break; a leading "#" would make the line a comment; edge spaces).
    if any(c in s for c in ',"\n\r') or s.startswith("#") or s != s.strip():
        return '"' + s.replace('"', '""') + '"'
    return s


def format_matches_csv(m: SkyMatches, comments: list[str] | None = None) -> str:
    """The text of a matches CSV file for ``m`` (full precision; sizes and times where ``m``
    knows them)."""
    out = [f"# {c}" for c in (comments or [])]
    cols = list(REQUIRED) + (["mag"] if m.mag is not None else []) + (
        ["sigma_px"] if m.sigma is not None else []) + (
        ["width_px", "height_px"] if m.resolution_px is not None else []) + (
        ["time_utc"] if m.time_utc is not None else [])
    out.append(",".join(cols))
    ra, dec = np.degrees(m.ra), np.degrees(m.dec)
    times = None if m.time_utc is None else [t.replace(".000000", "") for t in m.time_utc]
    for i in range(len(m)):
        cells = [_text_cell(m.names[m.image[i]]), f"{m.x[i]:.10f}", f"{m.y[i]:.10f}",
                 repr(float(ra[i])), repr(float(dec[i]))]
        if m.mag is not None:
            cells.append(f"{m.mag[i]:.3f}" if np.isfinite(m.mag[i]) else "")
        if m.sigma is not None:
            cells.append(repr(float(m.sigma[i])))
        if m.resolution_px is not None:
            cells += [str(m.resolution_px[0]), str(m.resolution_px[1])]
        if times is not None:
            cells.append(times[m.image[i]] + "Z")
        out.append(",".join(cells))
    return "\n".join(out) + "\n"


__all__ = ["OPTIONAL", "REQUIRED", "first_bad_value", "format_matches_csv", "parse_matches_csv",
           "parse_matches_csv_by_row", "parse_time_utc", "read_matches_csv"]
