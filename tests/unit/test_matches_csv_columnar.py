"""The matches CSV read by column (issue 20, item 2): the same SkyMatches, to the bit, as the
row-by-row reader, and every problem still reported by that reader's message."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.io.matches_csv import (format_matches_csv, parse_matches_csv,
                                    parse_matches_csv_by_row)
from starcal.io.table import split_columns
from starcal.sky.simulate import simulate_sky

NIGHTSKY = Path(__file__).parents[2].parent / "shared" / "data" / "nightsky" / "matches.csv"


def _assert_identical(a, b) -> None:
    for f in fields(a):
        u, v = getattr(a, f.name), getattr(b, f.name)
        if isinstance(u, np.ndarray):
            assert isinstance(v, np.ndarray), f.name
            assert u.dtype == v.dtype and u.shape == v.shape, f.name
            assert u.tobytes() == v.tobytes(), f.name
        else:
            assert u == v, f.name


def _both(text: str):
    assert split_columns(text, "m.csv", ("image", "x_px", "y_px", "ra_deg", "dec_deg"),
                         ("mag", "sigma_px", "width_px", "height_px", "time_utc"),
                         paired=(("width_px", "height_px"),)) is not None
    return parse_matches_csv(text, "m.csv"), parse_matches_csv_by_row(text, "m.csv")


@pytest.mark.skipif(not NIGHTSKY.exists(), reason="shared/data/nightsky not present")
def test_the_real_tetra3_matches_read_identically():
    text = NIGHTSKY.read_text(encoding="utf-8-sig")
    _assert_identical(*_both(text))


@pytest.mark.parametrize("images", [3, 2000])
def test_simulated_skies_read_identically(images):
    sim = simulate_sky(images, 20, 0.1, seed=5, times_utc="2019-07-29T20:47:26")
    m = sim.matches
    sigma = np.random.default_rng(1).uniform(0.05, 0.3, len(m))
    m = type(m)(m.image, m.names, m.x, m.y, m.ra, m.dec, np.linspace(2, 6, len(m)),
                m.resolution_px, m.source, m.rows, sigma=sigma, time_utc=m.time_utc)
    text = format_matches_csv(m, ["a comment"])
    _assert_identical(*_both(text))


def test_chunks_of_rows_read_identically(monkeypatch):
    # The columns are converted CHUNK_ROWS rows at a time (memory); chunks of 7 rows, the
    # last one short, a chunk with spaces to strip among plain ones: the same, to the bit.
    import starcal.io.table as table

    monkeypatch.setattr(table, "CHUNK_ROWS", 7)
    sim = simulate_sky(6, 8, 0.1, seed=2)
    text = format_matches_csv(sim.matches, ["a comment"])
    lines = text.splitlines()
    lines[-20] = lines[-20].replace(",", " , ")
    _assert_identical(*_both("\n".join(lines) + "\n"))


def test_spaces_comments_and_blank_lines_read_identically():
    text = ("# made by hand\n\n image , x_px,y_px ,ra_deg,dec_deg\n"
            "a, 10.5 ,20,30.25, 40\n   # a comment\n\n"
            "b ,11,21 ,31,41\r\na,12.125,22,32,42  \n")
    fast, slow = _both(text)
    _assert_identical(fast, slow)
    assert fast.names == ("a", "b") and list(fast.rows) == [4, 7, 8]


@pytest.mark.parametrize("text", [
    "image,x_px,y_px,ra_deg,dec_deg\na,1,2,3\n",                  # too few fields
    "image,x_px,y_px,ra_deg,dec_deg\na,1,2,3,4,5\nb,1,2,3\n",     # compensating lengths
    "image,x_px,y_px,ra_deg,dec_deg\na,1,x,3,4\n",                # not a number
    "image,x_px,y_px,ra_deg,dec_deg\na,1,nan,3,4\n",              # not finite
    "image,x_px,y_px,ra_deg,dec_deg\n,1,2,3,4\n",                 # empty image name
    "image,x_px,y_px,ra_deg,dec_deg\na,1,2,361,4\n",              # RA out of range
    "image,x_px,y_px,ra_deg,dec_deg,sigma_px\na,1,2,3,4,0\n",     # sigma not > 0
    "image,x_px,y_pz,ra_deg,dec_deg\na,1,2,3,4\n",                # unknown column
    "image;x_px;y_px;ra_deg;dec_deg\na;1;2;3;4\n",                # wrong separator
    "image,x_px,y_px,ra_deg,dec_deg\n",                           # no data rows
    'image,x_px,y_px,ra_deg,dec_deg\n"a,1,2,3,4\n',               # unclosed quote
])
def test_every_problem_is_reported_by_the_row_by_row_message(text):
    with pytest.raises(InputError) as slow:
        parse_matches_csv_by_row(text, "m.csv")
    with pytest.raises(InputError) as fast:
        parse_matches_csv(text, "m.csv")
    assert str(fast.value) == str(slow.value)
