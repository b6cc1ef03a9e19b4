"""The matches CSV reader (io/matches_csv.py): input that would silently wreck a fit is refused
naming its line: a σ absurdly small beside the others', a year outside the span UTC is known."""

from __future__ import annotations

import pytest

from starcal.errors import InputError
from starcal.io.matches_csv import parse_matches_csv


def _csv(sigmas=None, time="2019-07-29T20:47:26") -> str:
    head = "image,x_px,y_px,ra_deg,dec_deg" + (",sigma_px" if sigmas else "") + ",time_utc"
    rows = [head]
    for k in range(12):
        img = f"im{k // 6}"
        cells = [img, f"{100 + 50 * (k % 6)}", f"{200 + 7 * k}", f"{10 + 0.3 * k}",
                 f"{20 + 0.2 * k}"] + ([repr(sigmas[k])] if sigmas else []) + [time]
        rows.append(",".join(cells))
    return "\n".join(rows) + "\n"


def test_one_absurdly_small_sigma_is_refused_naming_its_line():
    """Issue 21, item 8: one star with sigma_px = 1e-6 among 0.1 px made every model "NOT
    CONVERGED" (exit 3) without naming that line."""
    sig = [0.1] * 12
    sig[4] = 1e-6
    with pytest.raises(InputError) as e:
        parse_matches_csv(_csv(sig), "m.csv")
    msg = str(e.value)
    assert msg.startswith("m.csv, line 6: sigma_px 1e-06 is 1e+05 times below the median 0.1")
    assert "this one star would decide the calibration" in msg
    # A real spread of σ (faint and bright stars, 100 times apart) is read as it is.
    sig = [0.01, 1.0] * 6
    assert parse_matches_csv(_csv(sig), "m.csv").sigma.min() == 0.01
    sig = [0.1] * 11 + [0.1 / 1000.0]  # at the bound: taken
    assert len(parse_matches_csv(_csv(sig), "m.csv")) == 12


@pytest.mark.parametrize("year, words", [
    (1000, "the year 1000 is before 1960, when UTC began"),
    (3000, "the year 3000 is far past the bundled leap-second table"),
])
def test_a_year_outside_the_span_of_utc_is_refused_naming_the_line(year, words):
    """Issue 21, item 8: year 1000 or 3000 got only the IERS warning ("image times up to
    1000-07-29 lie beyond the bundled IERS table ...") and exit 0."""
    with pytest.raises(InputError) as e:
        parse_matches_csv(_csv(time=f"{year}-07-29T20:47:26"), "m.csv")
    assert str(e.value).startswith(f"m.csv, line 2: time_utc '{year}-07-29T20:47:26': {words}")
    assert "a slip of the year?" in str(e.value)
    assert parse_matches_csv(_csv(time="2031-07-29T20:47:26"), "m.csv").time_utc is not None


def test_an_empty_mag_cell_is_a_star_without_a_magnitude():
    # Issue 21.12: an empty optional mag cell was "mag '' is not a number".
    import numpy as np

    from starcal.io.matches_csv import format_matches_csv

    text = ("image,x_px,y_px,ra_deg,dec_deg,mag\n"
            "a,10,20,30,40,5.5\n"
            "a,100,200,31,41,\n"
            "a,300,250,32,42, \n")
    m = parse_matches_csv(text, "t.csv")
    assert m.mag[0] == 5.5 and np.isnan(m.mag[1:]).all()
    again = parse_matches_csv(format_matches_csv(m, []), "again.csv")  # written back empty
    np.testing.assert_array_equal(np.isnan(again.mag), [False, True, True])
    for bad, words in (("abc", "mag 'abc' is not a number"), ("inf", "not a finite number")):
        with pytest.raises(InputError, match=words):
            parse_matches_csv(text.replace("5.5", bad), "t.csv")
