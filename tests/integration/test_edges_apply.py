"""``starcal apply`` at the edges: an input that already has an output column, quoted cells,
directions whose length would under- or overflow, directions that project to no finite pixel.

Decision (README): an input column that the output gets (v1,v2,v3 for --to-vectors, x_px,y_px
for --to-pixels) is refused, exit 2, rather than replaced: replacing would drop the user's data
without a word, and writing both gave ``v1,v1,v2,v3``.
"""

from __future__ import annotations

import csv
import io

import pytest

from starcal.cli import main

from ..cli import run_cli as _run


@pytest.fixture(scope="module")
def cal(tmp_path_factory):
    d = tmp_path_factory.mktemp("apply")
    assert main(["simulate", "--points", "20", "--seed", "3", "-o", str(d / "data.csv"),
                 "--truth", str(d / "truth.json")]) == 0
    return d / "truth.json"


@pytest.mark.parametrize("mode, text, column, out_cols", [
    ("--to-vectors", "x_px,y_px,v1\n500,500,7\n", "v1", "v1,v2,v3"),
    ("--to-vectors", "id,v3,x_px,y_px\na,1,500,500\n", "v3", "v1,v2,v3"),
    ("--to-pixels", "v1,v2,v3,x_px\n0,0,1,5\n", "x_px", "x_px,y_px"),
])
def test_output_column_in_the_input_is_refused(mode, text, column, out_cols, cal, tmp_path,
                                               capsys):
    src = tmp_path / "in.csv"
    src.write_text(text)
    code, out, err = _run(["apply", cal, mode, src, "-o", tmp_path / "out.csv"], capsys)
    assert code == 2 and out == ""
    assert err == (f"starcal: error: {src}, line 1: the input already has a column "
                   f"{column!r}, which the output gets ({out_cols}); rename or remove it "
                   "(refusing to write it twice)\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.csv"]


def test_quoted_cells_are_copied_through_quoted(cal, tmp_path, capsys):
    src = tmp_path / "px.csv"
    src.write_text('star,x_px,y_px\n"M31, core",500,500\n"say ""hi""",100.5,"900"\n')
    code, out, err = _run(["apply", cal, "--to-vectors", src], capsys)
    assert code == 0, err
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0] == ["star", "v1", "v2", "v3"]
    assert [r[0] for r in rows[1:]] == ["M31, core", 'say "hi"']
    assert all(len(r) == 4 for r in rows)
    # And back: the quoted names survive the round trip.
    back = tmp_path / "v.csv"
    back.write_text(out)
    code, out2, err = _run(["apply", cal, "--to-pixels", back], capsys)
    rows2 = list(csv.reader(io.StringIO(out2)))
    assert code == 0 and [r[0] for r in rows2[1:]] == ["M31, core", 'say "hi"']
    assert float(rows2[2][1]) == pytest.approx(100.5, abs=1e-6)
    assert float(rows2[2][2]) == pytest.approx(900.0, abs=1e-6)


def test_direction_length_does_not_matter(cal, tmp_path, capsys):
    # One direction at many lengths, tiny and huge: the same pixel (relative 1e-12).
    src = tmp_path / "v.csv"
    src.write_text("v1,v2,v3\n" + "".join(f"{-0.01 * k!r},{-0.005 * k!r},{k!r}\n"
                                          for k in (1e-300, 1e-5, 1.0, 1e5, 1e300)))
    code, out, err = _run(["apply", cal, "--to-pixels", src], capsys)
    assert code == 0 and err == "", err
    xy = [tuple(map(float, r)) for r in list(csv.reader(io.StringIO(out)))[1:]]
    for p in xy[1:]:
        assert p == pytest.approx(xy[0], rel=1e-12)


def test_direction_with_no_finite_pixel_is_refused(cal, tmp_path, capsys):
    src = tmp_path / "v.csv"
    src.write_text("v1,v2,v3\n0,0,1\n1,1,1e-300\n")
    code, out, err = _run(["apply", cal, "--to-pixels", src, "-o", tmp_path / "o.csv"], capsys)
    assert code == 2 and out == ""
    assert err == (f"starcal: error: {src}, line 3: direction (1, 1, 1e-300) projects to no "
                   "finite pixel: it is too far from the boresight (1 such direction(s))\n")
    assert not (tmp_path / "o.csv").exists()
