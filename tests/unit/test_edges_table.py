"""The CSV table reader: RFC 4180 quoting, and a wrong separator said as such.

Every message and line number of unquoted files is unchanged (tests/unit/test_table.py); a
quoted record is reported by the line it starts on.
"""

from __future__ import annotations

import numpy as np
import pytest

from starcal.cli import main
from starcal.errors import InputError
from starcal.io.labcsv import parse_lab_csv
from starcal.io.table import parse_table, read_table

XY = ("x_px", "y_px")


def test_quoted_cells():
    text = ('id,x_px,y_px\n'
            '"M31, core",1,2\n'
            '"say ""hi""", "3" ,4\n'          # doubled quotes; spaces around a quoted cell
            'plain,5,"6"\n')
    header, values, lines, cells = parse_table(text, "p.csv", XY, other_columns=True)
    assert header == ["id", "x_px", "y_px"]
    assert [c[0] for c in cells] == ["M31, core", 'say "hi"', "plain"]
    np.testing.assert_array_equal(values["x_px"], [1, 3, 5])
    np.testing.assert_array_equal(values["y_px"], [2, 4, 6])
    np.testing.assert_array_equal(lines, [2, 3, 4])


def test_quoted_header_as_spreadsheets_write_it():
    t = read_table('"x_px","y_px"\n1,2\n', "p.csv", XY)
    assert t.header == ["x_px", "y_px"] and t.columns == {"x_px": 0, "y_px": 1}


def test_a_quoted_cell_across_lines_keeps_the_line_numbers_after_it():
    text = 'id,x_px,y_px\n"two\nlines",1,2\n# comment\n"#not a comment",3,4\nz,5,6\n'
    t = read_table(text, "p.csv", XY, other_columns=True)
    assert [(ln, c[0]) for ln, c in t.rows] == [(2, "two\nlines"), (5, "#not a comment"),
                                               (6, "z")]


@pytest.mark.parametrize("text, message", [
    ('x_px,y_px\n"1,2\n3,4\n', 'p.csv, line 2: a quoted field (opened by \'"\') is never closed'),
    ('x_px,y_px\n1,"abc"\n', "p.csv, line 2: y_px 'abc' is not a number"),
    ('x_px,y_px\n"1",2,"3"\n', "p.csv, line 2: 3 fields, expected 2 (x_px,y_px)"),
    ('"x_px","y_pix"\n1,2\n', "p.csv, line 1: unknown column 'y_pix' (did you mean 'y_px'?); "
                              "expected x_px,y_px"),
])
def test_quoted_errors_name_the_line(text, message):
    with pytest.raises(InputError) as e:
        parse_table(text, "p.csv", XY)
    assert str(e.value) == message


SEP_MSG = ("p.csv, line {line}: the {what} is separated by {name} ({sep!r}), not commas; starcal "
           "reads comma-separated files: save it with ',' between the columns (and '.' as the "
           "decimal mark)")


@pytest.mark.parametrize("text, line, what, name, sep", [
    ("x_px;y_px\n1,5;2,5\n", 1, "header", "semicolons", ";"),
    ("# made by a spreadsheet\nx_px\ty_px\n1\t2\n", 2, "header", "tabs", "\t"),
    ("x_px y_px\n1 2\n", 1, "header", "spaces", " "),
    ("x_px|y_px\n1|2\n", 1, "header", "vertical bars", "|"),
    ("x_px,y_px\n1,2\n3;4\n", 3, "row", "semicolons", ";"),
])
def test_wrong_separator_is_said(text, line, what, name, sep):
    with pytest.raises(InputError) as e:
        parse_table(text, "p.csv", XY)
    assert str(e.value) == SEP_MSG.format(line=line, what=what, name=name, sep=sep)


def test_one_column_header_is_still_an_unknown_or_missing_column():
    with pytest.raises(InputError, match=r"line 1: missing column\(s\) y_px"):
        parse_table("x_px\n1\n", "p.csv", XY)


def test_fully_quoted_lab_csv_calibrates_like_the_plain_one(tmp_path, capsys):
    plain = tmp_path / "plain.csv"
    assert main(["simulate", "--points", "40", "--seed", "2", "-o", str(plain)]) == 0
    lines = plain.read_text().splitlines()
    quoted = "\n".join(ln if ln.startswith("#") else ",".join(f'"{c}"' for c in ln.split(","))
                       for ln in lines) + "\n"
    a, b = parse_lab_csv(plain.read_text(), "a"), parse_lab_csv(quoted, "b")
    np.testing.assert_array_equal(a.xy, b.xy)
    np.testing.assert_array_equal(a.theta1, b.theta1)
    (tmp_path / "quoted.csv").write_text(quoted)
    capsys.readouterr()
    assert main(["calibrate", str(tmp_path / "quoted.csv"), "--method", "lm"]) == 0
    assert "RMS" in capsys.readouterr().out


def test_semicolon_lab_file_through_the_cli(tmp_path, capsys):
    f = tmp_path / "eu.csv"
    f.write_text("theta1_deg;theta2_deg;x_px;y_px\n1,5;2,5;3;4\n")
    capsys.readouterr()
    assert main(["calibrate", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"starcal: error: {f}, line 1: the header is separated by semicolons")
    assert err.count("\n") == 1
