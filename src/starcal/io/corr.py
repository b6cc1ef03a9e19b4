"""astrometry.net correspondence files (``.corr``): the stars ``solve-field`` matched in an image.

A ``.corr`` file is a FITS binary table, one row per match, with (among others) ``field_x``,
``field_y`` (the detected centroid), ``index_ra``, ``index_dec`` (the catalogue star, J2000,
deg) and ``match_weight`` (the solver's confidence).  Its pixel coordinates follow the FITS
convention, the centre of the first pixel being (1, 1); starcal's put it at (0, 0), so 1 is
subtracted.  The image is named by the file's stem.  The image size is not in the table: it
comes from the caller, or from the ``IMAGEW`` and ``IMAGEH`` cards of the ``.wcs`` file of the
same stem beside it (``solve-field`` writes both).

Every problem is one :class:`~starcal.errors.InputError` naming the file.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..sky.data import SkyMatches, check_duplicates

#: Columns a correspondence table must have.
COLUMNS = ("field_x", "field_y", "index_ra", "index_dec")
SUFFIX = ".corr"


def expand_inputs(paths: Iterable[str | os.PathLike]) -> list[Path]:
    """The ``.corr`` files named by ``paths``: files as given, folders by their ``*.corr``.

    Raises
    ------
    InputError
        A path that does not exist, or a folder without ``.corr`` files.
    """
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix == SUFFIX and q.is_file())
            if not found:
                raise InputError(f"{p}: the folder holds no {SUFFIX} files")
            out += found
        elif p.exists():
            out.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    return out


def wcs_size(path: Path) -> tuple[int, int] | None:
    """Image (width, height) from the ``.wcs`` file of the same stem beside ``path``, if any."""
    from astropy.io import fits

    wcs = path.with_suffix(".wcs")
    if not wcs.is_file():
        return None
    try:
        h = fits.getheader(wcs)
    except (OSError, ValueError) as e:
        raise InputError(f"{wcs}: not a FITS header ({e})") from None
    if "IMAGEW" not in h or "IMAGEH" not in h:
        raise InputError(f"{wcs}: no IMAGEW and IMAGEH cards (the image size)")
    size = []
    for key in ("IMAGEW", "IMAGEH"):
        v = h[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v) or v < 2:
            raise InputError(f"{wcs}: {key} = {v!r} is not an image size (a whole number of "
                             "px, at least 2)")
        size.append(int(v))
    return size[0], size[1]


def read_corr_table(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The columns of one correspondence file: ``x``, ``y`` (0-based px), ``ra``, ``dec`` (rad),
    ``match_weight`` (ones where absent).

    Raises
    ------
    InputError
        Unreadable, not FITS, no table with the columns of :data:`COLUMNS`, no rows, values
        that are not finite or out of range.
    """
    from astropy.io import fits

    p = Path(path)
    try:
        hdus = fits.open(p, memmap=False)
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a folder, not a .corr file") from None
    except (OSError, ValueError) as e:
        raise InputError(f"{p}: not a FITS file ({e})") from None
    with hdus:
        table = next((h for h in hdus if isinstance(h, fits.BinTableHDU)
                      and all(c in h.columns.names for c in COLUMNS)), None)
        if table is None:
            raise InputError(f"{p}: not an astrometry.net correspondence file (no table with "
                             f"columns {', '.join(COLUMNS)})")
        d = table.data
        if d is None or len(d) == 0:
            raise InputError(f"{p}: the correspondence table has no rows (no matched stars)")
        names = [c for c in COLUMNS] + (["match_weight"] if "match_weight" in table.columns.names
                                        else [])
        cols = {}
        for c in names:
            v = np.asarray(d[c])
            if v.dtype.kind not in "iuf":
                what = "text" if v.dtype.kind in "SU" else f"{v.dtype} values"
                raise InputError(f"{p}: column {c} holds {what}, not numbers")
            if v.ndim != 1:
                raise InputError(f"{p}: column {c} holds {'x'.join(map(str, v.shape[1:]))} "
                                 "numbers per row, not one")
            cols[c] = v.astype(float)
        weight = cols.pop("match_weight", np.ones(len(d)))
    for c, v in cols.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise InputError(f"{p}, row {bad[0] + 1}: {c} is not a finite number")
    ra, dec = cols["index_ra"], cols["index_dec"]
    bad = np.flatnonzero((ra < 0) | (ra > 360) | (dec < -90) | (dec > 90))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{p}, row {i + 1}: index_ra {ra[i]:g}, index_dec {dec[i]:g} deg is not "
                         "a position on the sky")
    # FITS pixels: the first pixel's centre is (1, 1); ours is (0, 0).
    return {"x": cols["field_x"] - 1.0, "y": cols["field_y"] - 1.0, "ra": np.radians(ra),
            "dec": np.radians(dec), "match_weight": weight}


def read_corr_files(paths: Sequence[str | os.PathLike],
                    resolution: tuple[int, int] | None = None) -> SkyMatches:
    """Matches of several images, one ``.corr`` file each (folders give their ``*.corr``).

    Parameters
    ----------
    paths : sequence of path-like
        ``.corr`` files or folders of them.
    resolution : (int, int), optional
        Image (width, height), px; where absent, from the ``.wcs`` files beside the tables.

    Returns
    -------
    SkyMatches
        Images named by the files' stems; ``rows`` are table rows (1-based); ``files`` the
        file of each image.

    Raises
    ------
    InputError
        See :func:`read_corr_table`; two files of one stem; ``.wcs`` sizes that differ from
        each other or from ``resolution``; no size anywhere; a star or centroid twice in one
        image.
    """
    files = expand_inputs(paths)
    if not files:
        raise InputError("no .corr file given")
    stems: dict[str, Path] = {}
    for f in files:
        if f.stem in stems:
            raise InputError(f"{f} and {stems[f.stem]} both name image {f.stem!r}; give each "
                             "image once")
        stems[f.stem] = f
    size = tuple(resolution) if resolution is not None else None
    size_from: Path | None = None
    parts = []
    for k, f in enumerate(files):
        t = read_corr_table(f)
        s = wcs_size(f)
        if s is not None:
            if size is not None and s != size:
                where = (f"{size_from.with_suffix('.wcs')} says {size[0]}x{size[1]}"
                         if size_from is not None else f"--resolution is {size[0]}x{size[1]}")
                raise InputError(f"{f.with_suffix('.wcs')}: the image is {s[0]}x{s[1]} px but "
                                 f"{where}; all images must come from one sensor at one size")
            if size is None:
                size, size_from = s, f
        parts.append((k, t))
    if size is None:
        raise InputError(f"{files[0]}: no image size: pass --resolution WxH (resolution= in "
                         f"Python), or keep solve-field's {files[0].stem}.wcs beside it")
    cat = {c: np.concatenate([t[c] for _, t in parts]) for c in ("x", "y", "ra", "dec",
                                                                 "match_weight")}
    image = np.concatenate([np.full(len(t["x"]), k) for k, t in parts])
    rows = np.concatenate([np.arange(1, len(t["x"]) + 1) for _, t in parts])
    source = str(files[0]) if len(files) == 1 else f"{len(files)} .corr files"
    m = SkyMatches(image, tuple(f.stem for f in files), cat["x"], cat["y"], cat["ra"],
                   cat["dec"], None, (int(size[0]), int(size[1])), source, rows,
                   match_weight=cat["match_weight"], files=tuple(str(f) for f in files))
    check_duplicates(m)
    return m


__all__ = ["COLUMNS", "SUFFIX", "expand_inputs", "read_corr_files", "read_corr_table",
           "wcs_size"]
