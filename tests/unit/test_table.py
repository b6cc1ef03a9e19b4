"""The shared CSV-table layer: header checks, name suggestions, cells, rows, reading files."""

from __future__ import annotations

import difflib

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.io.table import (check_header, closest_name, parse_number, parse_table, read_table,
                              read_text_file)

LAB = ("theta1_deg", "theta2_deg", "x_px", "y_px")


@pytest.mark.parametrize("name, expected", [
    ("theta_1deg", "theta1_deg"),    # difflib alone says theta2_deg
    ("theta-2-deg", "theta2_deg"),
    ("X_PX", "x_px"),                # case is ignored too
    ("y_pix", "y_px"),               # no squashed match: difflib
    ("completely_else", None),
])
def test_closest_name(name, expected):
    assert closest_name(name, LAB) == expected


def test_closest_name_ambiguous_squash_falls_back_to_difflib():
    # "a_b" and "ab_" both squash to "ab": no single match, so difflib decides.
    known = ("a_b", "ab_")
    assert closest_name("a-b", known) == difflib.get_close_matches("a-b", known, n=1)[0]


def test_check_header_columns_in_header_order():
    cols = check_header(["y_px", "id", "x_px"], "p.csv", 3, ("x_px", "y_px"), other_columns=True)
    assert cols == {"y_px": 0, "x_px": 2}
    assert list(cols) == ["y_px", "x_px"]


@pytest.mark.parametrize("header, optional, kw, message", [
    (["x_px", "x_px", "y_px"], (), {}, "p.csv, line 2: column 'x_px' appears twice"),
    (["x_px", "id", "id", "y_px"], (), {"other_columns": True},
     "p.csv, line 2: column 'id' appears twice"),
    (["x_px", "y_pix"], (), {},
     "p.csv, line 2: unknown column 'y_pix' (did you mean 'y_px'?); expected x_px,y_px"),
    (["x_px", "zzz"], ("mag", "w"), {},
     "p.csv, line 2: unknown column 'zzz'; expected x_px,y_px and optionally mag, w"),
    (["y_px"], (), {},
     "p.csv, line 2: missing column(s) x_px; the header must name x_px,y_px"),
    (["x_px", "y_px", "w"], ("w", "h"), {"paired": (("w", "h"),)},
     "p.csv, line 2: give both w and h, or neither"),
])
def test_check_header_errors(header, optional, kw, message):
    with pytest.raises(InputError) as e:
        check_header(header, "p.csv", 2, ("x_px", "y_px"), optional, **kw)
    assert str(e.value) == message


def test_check_header_misplaced_underscore_suggests_the_right_column():
    with pytest.raises(InputError, match=r"did you mean 'theta1_deg'\?"):
        check_header(["theta_1deg", "theta2_deg", "x_px", "y_px"], "f.csv", 1, LAB)


@pytest.mark.parametrize("cell, message", [
    ("abc", "f.csv, line 7: x_px 'abc' is not a number"),
    ("", "f.csv, line 7: x_px '' is not a number"),
    ("nan", "f.csv, line 7: x_px is 'nan', not a finite number"),
    ("-inf", "f.csv, line 7: x_px is '-inf', not a finite number"),
    ("1e400", "f.csv, line 7: x_px is '1e400', not a finite number"),
])
def test_parse_number_errors(cell, message):
    with pytest.raises(InputError) as e:
        parse_number(cell, "x_px", "f.csv", 7)
    assert str(e.value) == message


def test_parse_number():
    assert parse_number("-1.5e3", "x_px", "f.csv", 1) == -1500.0


def test_read_table_skips_comments_and_blank_lines():
    t = read_table("# c\n\n x_px , y_px \n1,2\n  # c\n\n3 , 4\n", "p.csv", ("x_px", "y_px"))
    assert (t.header, t.header_line, t.columns) == (["x_px", "y_px"], 3, {"x_px": 0, "y_px": 1})
    assert t.rows == [(4, ["1", "2"]), (7, ["3", "4"])]
    assert len(t) == 2
    assert list(t.records()) == [(0, 4, ["1", "2"]), (1, 7, ["3", "4"])]


@pytest.mark.parametrize("text, message", [
    ("", "p.csv: empty file (expected a header line x_px,y_px)"),
    ("# only\n\n", "p.csv: empty file (expected a header line x_px,y_px)"),
    ("x_px,y_px\n# c\n", "p.csv: no data rows after the header"),
    # A header mistake is reported before the lack of rows.
    ("x_px,y_pix\n", ("p.csv, line 1: unknown column 'y_pix' (did you mean 'y_px'?); "
                      "expected x_px,y_px")),
])
def test_read_table_errors(text, message):
    with pytest.raises(InputError) as e:
        read_table(text, "p.csv", ("x_px", "y_px"))
    assert str(e.value) == message


def test_records_check_row_length_lazily():
    t = read_table("x_px,y_px\n1,2\n1,2,3\n", "p.csv", ("x_px", "y_px"))
    it = t.records()
    assert next(it) == (0, 2, ["1", "2"])  # the good row comes before the bad one is seen
    with pytest.raises(InputError) as e:
        next(it)
    assert str(e.value) == "p.csv, line 3: 3 fields, expected 2 (x_px,y_px)"


def test_parse_table():
    header, values, lines, cells = parse_table("id,x_px,y_px\nA,1,2\n#c\nB,3,4\n", "p.csv",
                                               ("x_px", "y_px"), ("mag",), other_columns=True)
    assert header == ["id", "x_px", "y_px"]
    assert set(values) == {"x_px", "y_px"}
    np.testing.assert_array_equal(values["x_px"], [1.0, 3.0])
    np.testing.assert_array_equal(lines, [2, 4])
    assert lines.dtype == np.int64
    assert cells == [["A", "1", "2"], ["B", "3", "4"]]


def test_parse_table_reports_the_first_bad_row():
    with pytest.raises(InputError, match=r"^p.csv, line 3: y_px 'x' is not a number$"):
        parse_table("x_px,y_px\n1,2\n3,x\n5\n", "p.csv", ("x_px", "y_px"))


def test_read_text_file(tmp_path):
    f = tmp_path / "a.csv"
    f.write_text("x_px,y_px\n1,2\n", encoding="utf-8")
    assert read_text_file(f) == "x_px,y_px\n1,2\n"
    with pytest.raises(InputError, match=r"missing\.csv: no such file$"):
        read_text_file(tmp_path / "missing.csv")
    with pytest.raises(InputError, match=r": is a folder, not a TOML file$"):
        read_text_file(tmp_path, "TOML file")
    b = tmp_path / "b.csv"
    b.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(InputError, match=r"b\.csv: not a text file \(not UTF-8\)$"):
        read_text_file(b)


# The dataclasses the readers build share their array checks too (data.lab.set_float_columns).

def test_lab_and_sky_data_check_array_shapes():
    from starcal.lab.data import LabData
    from starcal.sky.data import SkyMatches

    d = LabData([0, 1], [0, 1], [1, 2], [3, 4], sigma=None)
    assert d.x.dtype == np.float64 and d.sigma is None
    with pytest.raises(ValueError, match=r"^y has shape \(3,\), expected \(2,\)$"):
        LabData([0, 1], [0, 1], [1, 2], [3, 4, 5])
    m = SkyMatches([0, 0], ("a",), [1, 2], [3, 4], [0.1, 0.2], [0.3, 0.4])
    assert m.ra.dtype == np.float64 and m.mag is None
    with pytest.raises(ValueError, match=r"^mag has shape \(1,\), expected \(2,\)$"):
        SkyMatches([0, 0], ("a",), [1, 2], [3, 4], [0.1, 0.2], [0.3, 0.4], mag=[1.0])
    with pytest.raises(ValueError, match=r"^image has shape \(1,\), expected \(2,\)$"):
        SkyMatches([0], ("a",), [1, 2], [3, 4], [0.1, 0.2], [0.3, 0.4])
