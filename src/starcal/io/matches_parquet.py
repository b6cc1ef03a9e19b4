"""The night-sky matches as Parquet: the matches CSV's columns (MODEL.md §8) in a columnar file.

One file, several, or a folder of them (a dataset: every ``*.parquet`` below it, sorted by
path), with the CSV's columns and checks (:mod:`.matches_csv`: the same names, the same range
checks through :func:`~.matches_csv.first_bad_value`, the same σ-spread, common-size, time and
duplicate checks through the CSV reader's own helper): ``image`` text (or whole numbers, taken
as their decimal text), ``time_utc`` text, the rest numbers; an absent ``mag`` (null) is not
known, as an empty CSV cell.  Every problem is one :class:`~starcal.errors.InputError` naming
the file and the column, or the file's row (1-based, the first data row is row 1).

Partitions (:func:`partitions`): the row groups of every file.  The distributed fit
(:mod:`starcal.workflows.fleet`) reads one at a time (:func:`read_partition`), so each image's
rows must lie in one row group; :func:`write_matches_parquet` writes whole images per group.

Needs pyarrow (``pip install 'starcal[parquet]'``).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import InputError
from ..sky.data import SkyMatches
from .matches_csv import BLANK_OK, OPTIONAL, PAIRED, REQUIRED, TEXT_COLUMNS, _image_times, \
    _matches, first_bad_value

SUFFIX = ".parquet"
#: Images per row group that :func:`write_matches_parquet` writes by default (20 stars each:
#: 10⁶ rows, about 60 MB in memory, one partition of the distributed fit).
IMAGES_PER_GROUP = 50_000


def _pyarrow():
    try:
        import pyarrow
        import pyarrow.parquet as pq
    except ImportError:
        raise InputError("Parquet matches need pyarrow: pip install 'starcal[parquet]'") \
            from None
    return pyarrow, pq


def is_parquet(path: str | os.PathLike) -> bool:
    """Whether ``path`` names Parquet matches: a ``.parquet`` file, or a folder holding some."""
    p = Path(path)
    if p.suffix == SUFFIX:
        return True
    return p.is_dir() and next(p.rglob(f"*{SUFFIX}"), None) is not None


def parquet_files(paths: Iterable[str | os.PathLike]) -> list[Path]:
    """The Parquet files of ``paths`` (files, and folders searched for ``*.parquet``), in order.

    Raises
    ------
    InputError
        A path that does not exist; a folder without Parquet files; a file named twice.
    """
    out: list[Path] = []
    for s in paths:
        p = Path(s)
        if p.is_dir():
            found = sorted(p.rglob(f"*{SUFFIX}"))
            if not found:
                raise InputError(f"{p}: no {SUFFIX} files in this folder")
            out += found
        elif not p.is_file():
            raise InputError(f"{p}: no such file")
        else:
            out.append(p)
    seen: set[Path] = set()
    for p in out:
        if p.resolve() in seen:
            raise InputError(f"{p}: named twice")
        seen.add(p.resolve())
    return out


def _open(path: Path):
    _, pq = _pyarrow()
    try:
        return pq.ParquetFile(path)
    except Exception as e:  # pyarrow's ArrowInvalid, OSError...: not a Parquet file
        raise InputError(f"{path}: not a readable Parquet file ({e})") from None


def _columns(pf, path: Path) -> list[str]:
    # The file's columns among the known ones; the CSV's rules for missing and paired ones.
    names = pf.schema_arrow.names
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        raise InputError(f"{path}: no column {missing[0]} (the columns must include "
                         f"{', '.join(REQUIRED)}; found {', '.join(names) or 'none'})")
    for a, b in PAIRED:
        if (a in names) != (b in names):
            raise InputError(f"{path}: {a} and {b} go together; the file has only "
                             f"{a if a in names else b}")
    return [c for c in (*REQUIRED, *OPTIONAL) if c in names]


def partitions(paths: Iterable[str | os.PathLike]) -> list[tuple[str, int, int]]:
    """The row groups of the Parquet files of ``paths``: (file, group index, rows before it in
    its file), in order; the columns of each file checked.

    Raises
    ------
    InputError
        As :func:`parquet_files`; an unreadable file; a missing column.
    """
    out = []
    for p in parquet_files(paths):
        pf = _open(p)
        _columns(pf, p)
        before = 0
        for g in range(pf.num_row_groups):
            n = pf.metadata.row_group(g).num_rows
            if n:
                out.append((str(p), g, before))
            before += n
    if not out:
        raise InputError(f"{', '.join(map(str, paths))}: no rows")
    return out


def _numbers(col, c: str, path: Path, first_row: int) -> np.ndarray:
    pa, _ = _pyarrow()
    t = col.type
    if not (pa.types.is_floating(t) or pa.types.is_integer(t)):
        raise InputError(f"{path}: column {c} holds {t}, expected numbers")
    if col.null_count:
        if c in BLANK_OK:
            return col.to_numpy(zero_copy_only=False).astype(float)  # null -> NaN
        i = int(np.flatnonzero(np.asarray(col.is_null()))[0])
        raise InputError(f"{path}, row {first_row + i}: {c} is empty")
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype=float)


def _text_column(col, c: str, path: Path, first_row: int):
    # A text column as an arrow large_string array (whole numbers as their decimal text for
    # ``image``); a null refused, naming its row.
    pa, _ = _pyarrow()
    t = col.type
    if pa.types.is_dictionary(t):
        col = col.cast(t.value_type)
        t = t.value_type
    if pa.types.is_integer(t) and c == "image":
        col = col.cast(pa.string())
    elif not (pa.types.is_string(t) or pa.types.is_large_string(t)):
        raise InputError(f"{path}: column {c} holds {t}, expected text")
    if col.null_count:
        i = int(np.flatnonzero(np.asarray(col.is_null()))[0])
        raise InputError(f"{path}, row {first_row + i}: {c} is empty")
    return col.cast(pa.large_string())


def _read(pieces: list[tuple[Path, object, int]], source: str) -> SkyMatches:
    # pieces: (file, arrow table, its first row's number in the file); one SkyMatches, checked.
    import pyarrow.compute as pc

    pa, _ = _pyarrow()
    values: dict[str, list[np.ndarray]] = {}
    image, rows, where_file, times = [], [], [], []
    cols_seen = None
    for path, table, first_row in pieces:
        cols = [c for c in table.column_names]
        if cols_seen is not None and set(cols) != set(cols_seen):
            raise InputError(f"{path}: columns {', '.join(cols)} differ from "
                             f"{pieces[0][0]}'s {', '.join(cols_seen)}")
        cols_seen = cols
        n = table.num_rows
        part = {c: _numbers(table.column(c).combine_chunks(), c, path, first_row)
                for c in cols if c not in TEXT_COLUMNS}
        bad = first_bad_value(part)
        if bad is not None:
            raise InputError(f"{path}, row {first_row + bad[0]}: {bad[1]}")
        img = _text_column(table.column("image").combine_chunks(), "image", path, first_row)
        empty = pc.index(img, pa.scalar("", pa.large_string())).as_py()
        if empty >= 0:
            raise InputError(f"{path}, row {first_row + empty}: empty image name")
        image.append(img)
        if "time_utc" in cols:
            times.append(_text_column(table.column("time_utc").combine_chunks(), "time_utc",
                                      path, first_row))
        for c, v in part.items():
            values.setdefault(c, []).append(v)
        rows.append(np.arange(first_row, first_row + n, dtype=np.int64))
        where_file.append(np.full(n, len(where_file), dtype=np.int64))
    vals = {c: np.concatenate(v) for c, v in values.items()}
    # The names numbered in order of first appearance (arrow's dictionary encoding numbers
    # them so), as the CSV reader's dict does, without a Python loop over the rows.
    codes = pa.chunked_array(image, pa.large_string()).combine_chunks().dictionary_encode()
    img = np.asarray(codes.indices, dtype=np.int64)
    names = tuple(codes.dictionary.to_pylist())
    row = np.concatenate(rows)
    fidx = np.concatenate(where_file)
    paths = [str(p) for p, _, _ in pieces]
    # Each image's file, for messages (SkyMatches.row_label): the file of its first row.
    first = np.full(len(names), -1, dtype=np.int64)
    first[img[::-1]] = np.arange(len(img))[::-1]
    files = tuple(paths[i] for i in fidx[first])

    def where(i: int) -> str:
        return f"{paths[fidx[i]]}, row {row[i]}"

    times = (pa.chunked_array(times, pa.large_string()).combine_chunks()
             if cols_seen and "time_utc" in cols_seen else None)
    # The CSV readers' checks and SkyMatches, the images' times parsed once per distinct text.
    return _matches(vals, row, img, names, None, source, where=where, files=files,
                    image_times=None if times is None
                    else _times_per_image(times, img, first, names, where))


def _times_per_image(cells, image: np.ndarray, first: np.ndarray, names: tuple[str, ...],
                     where) -> tuple[str, ...]:
    # matches_csv._image_times (one time per image, the same on each of its rows, after
    # normalising) with each distinct text parsed once, not each row; any problem (an empty
    # or bad cell, two times for one image): that loop itself, for its message.
    from ..sky.data import parse_time_utc

    codes = cells.dictionary_encode()
    texts = codes.dictionary.to_pylist()
    try:
        normal = [parse_time_utc(t, "") if t else None for t in texts]
    except InputError:
        normal = None
    if normal is not None and None not in normal:
        ids = {t: i for i, t in enumerate(dict.fromkeys(normal))}
        row_id = np.array([ids[t] for t in normal], dtype=np.int64)[np.asarray(codes.indices)]
        if np.array_equal(row_id, row_id[first][image]):
            return tuple(normal[j] for j in np.asarray(codes.indices)[first])
    return _image_times(cells.to_pylist(), image, list(names), where)


def read_matches_parquet(paths: str | os.PathLike | Iterable[str | os.PathLike]
                         ) -> SkyMatches:
    """Read night-sky matches from Parquet: a file, several, or folders of them (see the module
    docstring); the images in order of first appearance, as the CSV reader numbers them.

    Raises
    ------
    InputError
        As :func:`parquet_files`; an unreadable file; a missing column or one of the wrong type;
        files with different columns; an empty, NaN or out-of-range value (naming the file's
        row); and every check of :func:`~starcal.io.matches_csv.read_matches_csv`.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    files = parquet_files(paths)
    pieces = []
    for p in files:
        pf = _open(p)
        cols = _columns(pf, p)
        pieces.append((p, pf.read(columns=cols), 1))
    return _read(pieces, str(files[0]) if len(files) == 1 else f"{files[0].parent}")


def read_partition(path: str, group: int, before: int, *, check: bool = True) -> SkyMatches:
    """One row group of a Parquet matches file (:func:`partitions`), checked as a whole file
    is; rows named by their row in the file.

    ``check=False`` reads a partition already read with the checks again, fast (no checks, no
    names, no times: what a distributed fit reads at each evaluation): the same stars, images
    and numbers.
    """
    p = Path(path)
    pf = _open(p)
    cols = _columns(pf, p)
    if check:
        return _read([(p, pf.read_row_group(group, columns=cols), before + 1)], str(p))
    pa, _ = _pyarrow()
    cols = [c for c in cols if c not in ("time_utc", "width_px", "height_px")]
    t = pf.read_row_group(group, columns=cols)
    img = t.column("image").combine_chunks()
    if pa.types.is_dictionary(img.type):
        img = img.cast(img.type.value_type)
    codes = img.dictionary_encode()  # codes in order of first appearance, as _read numbers them
    K = len(codes.dictionary)
    v = {c: np.asarray(t.column(c).to_numpy(), dtype=float) for c in cols
         if c not in TEXT_COLUMNS}
    return SkyMatches(np.asarray(codes.indices, dtype=np.int64), tuple(map(str, range(K))),
                      v["x_px"], v["y_px"], np.radians(v["ra_deg"]), np.radians(v["dec_deg"]),
                      v.get("mag"), None, str(p), sigma=v.get("sigma_px"))


def matches_table(m: SkyMatches):
    """The matches as a pyarrow table with the CSV's columns (degrees, as the CSV)."""
    pa, _ = _pyarrow()
    names = np.asarray(m.names, dtype=object)
    cols = {"image": pa.array(names[m.image].tolist(), pa.string()),
            "x_px": m.x, "y_px": m.y, "ra_deg": np.degrees(m.ra), "dec_deg": np.degrees(m.dec)}
    if m.mag is not None:
        cols["mag"] = pa.array(m.mag, mask=~np.isfinite(m.mag))
    if m.sigma is not None:
        cols["sigma_px"] = m.sigma
    if m.resolution_px is not None:
        cols["width_px"] = np.full(len(m), m.resolution_px[0], dtype=np.int32)
        cols["height_px"] = np.full(len(m), m.resolution_px[1], dtype=np.int32)
    if m.time_utc is not None:
        t = np.asarray([s.replace(".000000", "") + "Z" for s in m.time_utc], dtype=object)
        cols["time_utc"] = pa.array(t[m.image].tolist(), pa.string())
    return pa.table(cols)


def write_matches_parquet(m: SkyMatches, path: str | os.PathLike, *,
                          images_per_group: int = IMAGES_PER_GROUP, atomic: bool = True) -> None:
    """Write matches as one Parquet file, whole or not at all, each row group holding whole
    images (at most ``images_per_group``), the stars sorted by image.

    Parameters
    ----------
    m : SkyMatches
    path : path
        The ``.parquet`` file (replaced atomically: :func:`~starcal.io.atomic.atomic_path`).
    images_per_group : int
        Images per row group: a partition of the distributed fit.
    atomic : bool
        False: write ``path`` itself (a temporary that the caller renames into place with its
        other outputs, all or none).
    """
    _, pq = _pyarrow()
    from .atomic import atomic_path

    order = np.argsort(m.image, kind="stable")
    sorted_m = m.subset(order) if not np.all(order == np.arange(len(m))) else m
    bounds = np.searchsorted(sorted_m.image, np.arange(0, m.n_images + images_per_group,
                                                       images_per_group))
    table = matches_table(sorted_m)
    with (atomic_path(path, SUFFIX) if atomic else contextlib.nullcontext(path)) as tmp:
        with pq.ParquetWriter(tmp, table.schema) as w:
            for a, b in zip(bounds[:-1], bounds[1:]):
                if b > a:
                    w.write_table(table.slice(int(a), int(b - a)))


__all__ = ["IMAGES_PER_GROUP", "SUFFIX", "is_parquet", "matches_table", "parquet_files",
           "partitions", "read_matches_parquet", "read_partition", "write_matches_parquet"]
