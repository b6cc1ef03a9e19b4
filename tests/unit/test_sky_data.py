"""The night-sky matches reader: good files parse, every kind of bad file gets one clear error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.io.matches_csv import format_matches_csv, parse_matches_csv, read_matches_csv
from starcal.sky.data import radec_to_vector, vector_to_radec

GOOD = """# two images
image,x_px,y_px,ra_deg,dec_deg,mag
a,10.5,20.25,233.7001038,10.5388870,3.80
a,634.8,4.19,231.4473724,15.4279861,5.16
b,200.1,321.7,0.0,-90.0,5.26
b,219.0,42.5,360.0,90.0,5.34
"""


def test_parses_columns_units_and_images():
    m = parse_matches_csv(GOOD, "g.csv")
    assert len(m) == 4 and m.names == ("a", "b")
    assert m.image.tolist() == [0, 0, 1, 1]
    assert m.rows.tolist() == [3, 4, 5, 6]
    assert m.ra[0] == pytest.approx(math.radians(233.7001038), abs=1e-15)
    assert m.dec[2] == pytest.approx(-math.pi / 2)
    assert m.mag.tolist() == [3.80, 5.16, 5.26, 5.34]
    assert m.resolution_px is None
    assert m.stars_per_image().tolist() == [2, 2]


def test_format_round_trip():
    m = parse_matches_csv(GOOD, "g.csv")
    m2 = parse_matches_csv(format_matches_csv(m, ["round trip"]), "r.csv")
    assert m2.names == m.names
    np.testing.assert_array_equal(m2.image, m.image)
    # repr() keeps the angles exactly; pixels are written with 10 decimals.
    np.testing.assert_array_equal(m2.ra, m.ra)
    np.testing.assert_allclose(m2.xy, m.xy, atol=1e-10)


def test_radec_vectors_round_trip(rng):
    ra = rng.uniform(0, 2 * math.pi, 50)
    dec = rng.uniform(-math.pi / 2, math.pi / 2, 50)
    v = radec_to_vector(ra, dec)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, rtol=1e-15)
    ra2, dec2 = vector_to_radec(v)
    np.testing.assert_allclose(ra2, ra, atol=1e-12)
    np.testing.assert_allclose(dec2, dec, atol=1e-12)
    np.testing.assert_allclose(radec_to_vector(0.0, math.pi / 2), [0, 0, 1], atol=1e-16)


def test_image_sizes_when_given():
    text = ("image,x_px,y_px,ra_deg,dec_deg,width_px,height_px\n"
            "a,1,2,10,10,1024,768\nb,1,2,11,11,1024,768\n")
    assert parse_matches_csv(text, "s.csv").resolution_px == (1024, 768)


@pytest.mark.parametrize("text, expected", [
    ("", "empty file"),
    ("image,x_px,y_px,ra_deg\n", "missing column(s) dec_deg"),
    ("image,x_px,y_px,ra_deg,dec_dg\na,1,2,3,4\n", "did you mean 'dec_deg'"),
    ("image,x_px,y_px,ra_deg,dec_deg,x_px\n", "column 'x_px' appears twice"),
    ("image,x_px,y_px,ra_deg,dec_deg\n", "no data rows"),
    ("image,x_px,y_px,ra_deg,dec_deg\na,1,2,3\n", "line 2: 4 fields, expected 5"),
    ("image,x_px,y_px,ra_deg,dec_deg\n,1,2,3,4\n", "line 2: empty image name"),
    ("image,x_px,y_px,ra_deg,dec_deg\na,1,2,3,4\na,one,2,3,4\n", "line 3: x_px 'one' is not a number"),
    ("image,x_px,y_px,ra_deg,dec_deg\na,1,nan,3,4\n", "line 2: y_px is 'nan', not a finite"),
    ("image,x_px,y_px,ra_deg,dec_deg\na,1,2,361,4\n", "line 2: ra_deg 361 is outside [0, 360]"),
    ("image,x_px,y_px,ra_deg,dec_deg\na,1,2,-1,4\n", "line 2: ra_deg -1 is outside"),
    ("image,x_px,y_px,ra_deg,dec_deg\na,1,2,3,90.5\n", "line 2: dec_deg 90.5 is outside [-90, 90]"),
    ("image,x_px,y_px,ra_deg,dec_deg,width_px\na,1,2,3,4,5\n", "both width_px and height_px"),
    ("image,x_px,y_px,ra_deg,dec_deg,width_px,height_px\na,1,2,3,4,1024,768\n"
     "b,1,2,3,4,1024,768\nc,1,2,3,4,1280,960\n",
     "line 4: image 'c' is 1280x960 px but image 'a' (line 2) is 1024x768"),
    ("image,x_px,y_px,ra_deg,dec_deg,width_px,height_px\na,1,2,3,4,1024.5,768\n", "whole numbers"),
    ("image,x_px,y_px,ra_deg,dec_deg\na,1,2,3,4\na,9,9,5,5\na,50,60,3.0,4.0\n",
     "line 4: the same catalogue star (same RA/Dec) as x.csv, line 2, in image 'a'"),
    ("image,x_px,y_px,ra_deg,dec_deg\na,1,2,3,4\na,1,2,5,5\n",
     "line 3: the same centroid (same x/y) as x.csv, line 2"),
])
def test_bad_files_name_the_line(text, expected):
    with pytest.raises(InputError) as e:
        parse_matches_csv(text, "x.csv")
    assert expected in str(e.value)
    assert str(e.value).startswith("x.csv")


def test_same_star_in_two_images_is_fine():
    # The same star in two images is normal (overlapping fields), not a duplicate.
    m = parse_matches_csv("image,x_px,y_px,ra_deg,dec_deg\na,1,2,3,4\nb,1,2,3,4\n", "x.csv")
    assert m.n_images == 2


def test_file_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_matches_csv(tmp_path / "absent.csv")
    with pytest.raises(InputError, match="is a folder"):
        read_matches_csv(tmp_path)
    p = tmp_path / "bin.csv"
    p.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(InputError, match="not a text file"):
        read_matches_csv(p)


def test_subset_renumbers_images():
    m = parse_matches_csv(GOOD, "g.csv")
    s = m.images([1])
    assert s.names == ("b",) and s.image.tolist() == [0, 0] and s.rows.tolist() == [5, 6]


def test_odd_image_names_round_trip():
    # Names from file names may hold commas, quotes or a leading '#': quoted on writing, so the
    # reader takes them back (not a 9-field line, not a comment).
    import dataclasses

    from starcal.sky.simulate import simulate_sky

    sim = simulate_sky(4, 6, 0.1, seed=1)
    names = ("night, 1", 'x"y #2', "#3", "plain")
    m = dataclasses.replace(sim.matches, names=names,
                            sigma=np.linspace(0.05, 0.3, len(sim.matches)))
    m2 = parse_matches_csv(format_matches_csv(m), "rt.csv")
    assert m2.names == names
    np.testing.assert_array_equal(m2.image, m.image)
    for a in ("x", "y", "ra", "dec", "sigma"):
        np.testing.assert_allclose(getattr(m2, a), getattr(m, a), rtol=0, atol=1e-9)
