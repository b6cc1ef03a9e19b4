"""Reading CSV tables of numbers: the layer shared by every CSV reader of starcal.

A table is UTF-8 text (a leading byte-order mark is dropped); ``#`` lines and blank lines are
comments; the first other line is the header; cells are split at commas and stripped.  A cell
may be quoted as RFC 4180 says (``"M31, core"``; a doubled quote inside is one quote; a quoted
cell may even go on to the next line); a record is reported by the line it starts on.  A header (or row) that is one cell holding
semicolons, tabs, bars or spaces is reported as the wrong separator.  Every problem is one
:class:`~starcal.errors.InputError` naming the file (and the line, where there is one).

:func:`read_table` splits the text and checks the header (:func:`check_header`);
:meth:`Table.records` walks the data rows, checking their length; :func:`parse_number` turns a
cell into a finite float.  :func:`parse_table` puts them together for tables whose columns are
all numeric (``starcal apply``'s pixel and vector files, the laboratory CSV).
"""

from __future__ import annotations

import csv
import difflib
import itertools
import math
import operator
import os
import re
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, InputTypeError


def read_text_file(path: str | os.PathLike, what: str = "CSV file") -> str:
    """The UTF-8 text of a file, without a leading byte-order mark.

    Spreadsheets' "CSV UTF-8" export (Excel, LibreOffice) starts the file with a BOM, which
    would otherwise stick to the first header cell (``'\ufefftheta1_deg'``).

    Parameters
    ----------
    path : str or path-like
    what : str
        What the file should be, for the message when ``path`` is a folder.

    Returns
    -------
    str

    Raises
    ------
    InputError
        Naming ``path``: missing, a folder, not UTF-8, or unreadable.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise InputTypeError(f"the {what}'s path must be a str or a path-like object (such "
                             f"as pathlib.Path('data.csv')), got {type(path).__name__} "
                             f"{path!r:.40}")
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a folder, not a {what}") from None
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a text file (not UTF-8)") from None
    except OSError as e:
        raise InputError(f"{p}: cannot read ({e.strerror})") from None


def _squash(name: str) -> str:
    return "".join(ch for ch in name if ch.isalnum()).casefold()


def closest_name(name: str, known: Iterable[str]) -> str | None:
    """The known name that ``name`` most likely misspells, or None.

    Names are first compared with everything but letters and digits removed (and case
    ignored), so that a misplaced underscore finds its name: ``theta_1deg`` -> ``theta1_deg``
    (:func:`difflib.get_close_matches` alone would say ``theta2_deg``).  Failing a single such
    match, the closest by :func:`difflib.get_close_matches`.

    Parameters
    ----------
    name : str
        The unknown name.
    known : iterable of str
        The valid names.

    Returns
    -------
    str or None
    """
    known = list(known)
    key = _squash(name)
    same = [k for k in known if _squash(k) == key]
    if len(same) == 1:
        return same[0]
    close = difflib.get_close_matches(name, known, n=1)
    return close[0] if close else None


def check_header(header: list[str], source: str, lineno: int, required: tuple[str, ...],
                 optional: tuple[str, ...] = (), *, other_columns: bool = False,
                 paired: tuple[tuple[str, str], ...] = (),
                 reserved: tuple[str, ...] = ()) -> dict[str, int]:
    """Check a table's header and find its known columns.

    Parameters
    ----------
    header : list of str
        The header's cells.
    source : str
        File name for messages.
    lineno : int
        The header's line in the file.
    required, optional : tuple of str
        Columns that must / may appear.
    other_columns : bool
        Accept further columns instead of reporting them as unknown.
    paired : tuple of (str, str)
        Optional columns that come both or neither (``width_px`` and ``height_px``).
    reserved : tuple of str
        Columns the caller writes into its output itself (``starcal apply``'s ``v1,v2,v3``):
        present in the input, they would be written twice.

    Returns
    -------
    dict of str -> int
        Index in ``header`` of each of ``required`` and ``optional`` present, in header order.

    Raises
    ------
    InputError
        A column named twice, an unknown column (with the closest known name), a missing
        required column, one of a pair without the other, a reserved column.
    """
    known = required + optional
    seen: dict[str, int] = {}
    names: set[str] = set()
    for j, name in enumerate(header):
        if name in names:
            raise InputError(f"{source}, line {lineno}: column {name!r} appears twice")
        names.add(name)
        if name not in known:
            if other_columns:
                continue
            close = closest_name(name, known)
            hint = f" (did you mean {close!r}?)" if close else ""
            also = f" and optionally {', '.join(optional)}" if optional else ""
            raise InputError(f"{source}, line {lineno}: unknown column {name!r}{hint}; "
                             f"expected {','.join(required)}{also}")
        seen[name] = j
    missing = [n for n in required if n not in seen]
    if missing:
        raise InputError(f"{source}, line {lineno}: missing column(s) {', '.join(missing)}; "
                         f"the header must name {','.join(required)}")
    for a, b in paired:
        if (a in seen) != (b in seen):
            raise InputError(f"{source}, line {lineno}: give both {a} and {b}, or neither")
    # After the missing columns: a file of the other kind is explained better by those.
    for name in header:
        if name in reserved:
            raise InputError(f"{source}, line {lineno}: the input already has a column {name!r}, "
                             f"which the output gets ({','.join(reserved)}); rename or remove "
                             "it (refusing to write it twice)")
    return seen


def parse_number(cell: str, name: str, source: str, lineno: int) -> float:
    """The finite float in a cell.

    Parameters
    ----------
    cell : str
        The cell's text (stripped).
    name : str
        Its column, for messages.
    source : str
        File name for messages.
    lineno : int
        Its line in the file.

    Returns
    -------
    float

    Raises
    ------
    InputError
        Not a number, or not finite (``nan``, ``inf``, or too large for a float).
    """
    try:
        v = float(cell)
    except ValueError:
        raise InputError(f"{source}, line {lineno}: {name} {cell!r} is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"{source}, line {lineno}: {name} is {cell!r}, not a finite number")
    return v


@dataclass(frozen=True)
class Table:
    """A CSV table split into cells, its header checked; see :func:`read_table`.

    Attributes
    ----------
    source : str
        File name for messages.
    header : list of str
        The header's cells.
    header_line : int
        The header's line in the file.
    columns : dict of str -> int
        Index in ``header`` of each known column present (from :func:`check_header`).
    rows : list of (int, list of str)
        File line and cells of each data row, not yet checked for length.
    """

    source: str
    header: list[str]
    header_line: int
    columns: dict[str, int]
    rows: list[tuple[int, list[str]]]

    def __len__(self) -> int:
        return len(self.rows)

    def records(self) -> Iterator[tuple[int, int, list[str]]]:
        """The data rows as ``(index, line, cells)``, each checked for its number of cells.

        Lazy, so that a reader checking its cells row by row reports the first bad row of the
        file, whatever is wrong with it.

        Raises
        ------
        InputError
            A row whose number of cells differs from the header's.
        """
        n = len(self.header)
        for k, (lineno, cells) in enumerate(self.rows):
            if len(cells) != n:
                if n > 1:
                    _check_separator(cells, self.source, lineno, "row")
                raise InputError(f"{self.source}, line {lineno}: {len(cells)} fields, expected "
                                 f"{n} ({','.join(self.header)})")
            yield k, lineno, cells


def _records(text: str, source: str) -> Iterator[tuple[int, list[str]]]:
    """(first line, stripped cells) of each record: comments and blank lines skipped."""
    lines = enumerate(text.splitlines(), start=1)
    for lineno, raw in lines:
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if '"' not in line:  # the common case, and every file written before quoting
            yield lineno, [c.strip() for c in line.split(",")]
        else:
            yield lineno, _quoted(raw, lines, source, lineno)


def _quoted(first: str, rest: Iterator[tuple[int, str]], source: str, lineno: int) -> list[str]:
    # RFC 4180 through the csv module, which asks for the next line only while a quoted field
    # is open (a field may hold a newline); running out of lines then means it never closed.
    ran_out = False

    def feed():
        nonlocal ran_out
        yield first + "\n"
        for _, more in rest:
            yield more + "\n"
        ran_out = True

    try:
        cells = next(csv.reader(feed(), skipinitialspace=True))
    except csv.Error as e:
        raise InputError(f"{source}, line {lineno}: {e}") from None
    if ran_out:
        raise InputError(f"{source}, line {lineno}: a quoted field (opened by '\"') is never "
                         "closed")
    return [c.strip() for c in cells]


#: Separators people use instead of commas, by how to name them.
_SEPARATORS = ((";", "semicolons"), ("\t", "tabs"), ("|", "vertical bars"))


def _check_separator(cells: list[str], source: str, lineno: int, what: str) -> None:
    """A single cell holding ; or tabs (or spaces between names): the wrong separator."""
    if len(cells) != 1:
        return
    for sep, name in _SEPARATORS:
        if sep in cells[0]:
            break
    else:
        if len(cells[0].split()) < 2:
            return
        sep, name = " ", "spaces"
    raise InputError(f"{source}, line {lineno}: the {what} is separated by {name} ({sep!r}), "
                     "not commas; starcal reads comma-separated files: save it with ',' "
                     "between the columns (and '.' as the decimal mark)")


def read_table(text: str, source: str, required: tuple[str, ...],
               optional: tuple[str, ...] = (), *, other_columns: bool = False,
               paired: tuple[tuple[str, str], ...] = (),
               reserved: tuple[str, ...] = ()) -> Table:
    """Split the text of a CSV table into cells and check its header.

    Parameters
    ----------
    text : str
    source : str
        File name for messages.
    required, optional, other_columns, paired, reserved
        As for :func:`check_header`.

    Returns
    -------
    Table

    Raises
    ------
    InputError
        No header, a bad header (see :func:`check_header`), no data rows.
    """
    rows: list[tuple[int, list[str]]] = []
    header: list[str] | None = None
    header_line = 0
    for lineno, cells in _records(text, source):
        if header is None:
            header, header_line = cells, lineno
            _check_separator(cells, source, lineno, "header")
        else:
            rows.append((lineno, cells))
    if header is None:
        raise InputError(f"{source}: empty file (expected a header line "
                         f"{','.join(required)})")
    cols = check_header(header, source, header_line, required, optional,
                        other_columns=other_columns, paired=paired, reserved=reserved)
    # Header mistakes first: they explain an empty table better than "no data rows".
    if not rows:
        raise InputError(f"{source}: no data rows after the header")
    return Table(source, header, header_line, cols, rows)


#: The ASCII characters that :meth:`str.strip` strips, but for the line breaks already split at.
_ASCII_SPACE = " \t\x0b\x0c\x1c\x1d\x1e\x1f"
_count_commas = operator.methodcaller("count", ",")


#: Rows split into cells at a time by :func:`split_columns` (its ``convert``).
CHUNK_ROWS = 1 << 16


def split_columns(text: str, source: str, required: tuple[str, ...],
                  optional: tuple[str, ...] = (), *,
                  paired: tuple[tuple[str, str], ...] = (),
                  convert: Mapping[str, Callable[[list[str]], np.ndarray]] | None = None
                  ) -> tuple[dict[str, int], np.ndarray, dict[str, list[str]]] | None:
    """The fast path of :func:`read_table`: a plain table split into columns at once.

    For a table without quotes whose header passes :func:`check_header` and whose rows all
    have the header's number of cells, this gives the same cells as :func:`read_table` and
    :meth:`Table.records` (split at commas, stripped, comments and blank lines skipped), but
    by column and without a Python loop over cells.  Anything else (quotes, a bad header, a
    row of the wrong length, no data rows) gives None: the caller then reads the text with
    :func:`read_table`, which names the problem exactly as it always has.

    Parameters
    ----------
    text : str
    source : str
        File name (for :func:`check_header`, whose messages are never shown from here).
    required, optional, paired
        As for :func:`check_header`.
    convert : mapping of str -> callable, optional
        Columns given as arrays rather than cells: ``convert[name](cells)`` of each
        :data:`CHUNK_ROWS` rows' stripped cells, concatenated, so that only a chunk's cells
        are Python strings at once (every cell of 2 million rows as a string took 1 GB).
        What it raises propagates.

    Returns
    -------
    columns : dict of str -> int
        As :attr:`Table.columns`.
    lines : ndarray of int, shape (R,)
        File line of each data row.
    cells : dict of str -> list of str (or ndarray)
        The stripped cells of each known column present, one per data row (those in
        ``convert`` converted).
    None
        Where the text is not such a plain table.
    """
    if '"' in text:
        return None
    stripped = [line.strip() for line in text.splitlines()]
    keep = [k for k, line in enumerate(stripped) if line and line[0] != "#"]
    if len(keep) < 2:
        return None
    header = [c.strip() for c in stripped[keep[0]].split(",")]
    if len(header) == 1:
        return None  # one column, or the wrong separator: read_table says which
    try:
        cols = check_header(header, source, keep[0] + 1, required, optional, paired=paired)
    except InputError:
        return None
    rows = [stripped[k] for k in keep[1:]]
    n = len(header)
    if set(map(_count_commas, rows)) != {n - 1}:
        return None
    convert = dict(convert or {})
    parts: dict[str, list] = {name: [] for name in cols}
    for a in range(0, len(rows), CHUNK_ROWS):
        joined = ",".join(rows[a:a + CHUNK_ROWS])
        flat = joined.split(",")
        plain = joined.isascii() and not any(ch in joined for ch in _ASCII_SPACE)
        for name, j in cols.items():
            c = flat[j::n] if plain else [v.strip() for v in flat[j::n]]  # (plain: no strip)
            f = convert.get(name)
            parts[name].append(c if f is None else f(c))
        del joined, flat
    cells = {name: (np.concatenate(p) if name in convert else
                    p[0] if len(p) == 1 else list(itertools.chain.from_iterable(p)))
             for name, p in parts.items()}
    lines = np.array(keep[1:], dtype=np.int64) + 1
    return cols, lines, cells


def parse_table(text: str, source: str, required: tuple[str, ...],
                optional: tuple[str, ...] = (), *, other_columns: bool = False,
                reserved: tuple[str, ...] = ()
                ) -> tuple[list[str], dict[str, np.ndarray], np.ndarray, list[list[str]]]:
    """Parse a CSV table with a header and numeric columns.

    Parameters
    ----------
    text : str
    source : str
        File name for messages.
    required, optional : tuple of str
        Numeric columns that must / may appear.
    other_columns : bool
        Accept further columns (kept as text) instead of reporting them as unknown.
    reserved : tuple of str
        Columns the caller's output gets (see :func:`check_header`).

    Returns
    -------
    header : list of str
    values : dict of str -> ndarray, shape (R,)
        The numeric columns present (finite floats).
    lines : ndarray of int, shape (R,)
        File line of each row.
    cells : list of list of str
        Every row's cells, as text.

    Raises
    ------
    InputError
        See :func:`read_table`, :meth:`Table.records` and :func:`parse_number`.
    """
    t = read_table(text, source, required, optional, other_columns=other_columns,
                   reserved=reserved)
    values = {name: np.empty(len(t)) for name in t.columns}
    lines = np.empty(len(t), dtype=np.int64)
    for k, lineno, cells in t.records():
        lines[k] = lineno
        for name, j in t.columns.items():
            values[name][k] = parse_number(cells[j], name, source, lineno)
    return t.header, values, lines, [c for _, c in t.rows]


__all__ = ["TEMPERATURE_COMMENT", "Table", "check_header", "closest_name", "comment_temperatures",
           "one_temperature", "parse_number", "parse_table",
           "read_table", "read_text_file", "split_columns"]


#: The comment line that gives a session's temperature: ``# temperature_c: 20.5``.
TEMPERATURE_COMMENT = re.compile(r"#\s*temperature_c\s*[:=]\s*(?P<value>.*?)\s*$")


def comment_temperatures(text: str, source: str = "<text>") -> list[tuple[int, float]]:
    """Every ``# temperature_c: T`` line of a file's text: (line number, deg C).

    Raises
    ------
    InputError
        Naming the file and line: a value that is not a number above -273.15.
    """
    found: list[tuple[int, float]] = []
    for k, line in enumerate(text.splitlines(), start=1):
        m = TEMPERATURE_COMMENT.match(line.strip())
        if m is None:
            continue
        try:
            t = float(m["value"])
        except ValueError:
            t = math.nan
        if not (math.isfinite(t) and t > -273.15):
            raise InputError(f"{source}, line {k}: temperature_c {m['value']!r} is not a "
                             "temperature in deg C (a number above -273.15)")
        found.append((k, t))
    return found


def one_temperature(found: list[tuple[int, float]], source: str) -> float | None:
    """The one temperature of a file's mentions (line, deg C), None without any.

    Raises
    ------
    InputError
        Two that disagree, naming the line of the second.
    """
    if len({t for _, t in found}) > 1:
        (k1, t1), (k2, t2) = found[0], next(f for f in found if f[1] != found[0][1])
        raise InputError(f"{source}, line {k2}: temperature_c {t2:g} disagrees with line "
                         f"{k1}'s {t1:g}")
    return found[0][1] if found else None
