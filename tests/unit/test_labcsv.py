"""Lab CSV reader: frame-level files, per-position σ, sigma_px, the generic table reader, errors."""

from __future__ import annotations

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.io.labcsv import (format_frames_csv, format_lab_csv, parse_lab_csv, parse_table,
                               read_lab_csv)

HEADER = "theta1_deg,theta2_deg,x_px,y_px"


def test_frames_are_averaged_in_file_order_with_lines():
    text = "\n".join(["# comment", "position,theta1_deg,theta2_deg,x_px,y_px",
                      "7,1.0,2.0,10.0,20.0", "3,0.5,0.5,1.0,2.0", "7,1.0,2.0,12.0,22.0",
                      "3,0.5,0.5,3.0,4.0", "3,0.5,0.5,2.0,3.0"])
    d = parse_lab_csv(text, "f.csv")
    assert len(d) == 2
    np.testing.assert_allclose(d.x, [11.0, 2.0])
    np.testing.assert_allclose(d.y, [21.0, 3.0])
    np.testing.assert_array_equal(d.n_frames, [2, 3])
    np.testing.assert_array_equal(d.rows, [3, 4])
    np.testing.assert_allclose(np.degrees(d.theta1), [1.0, 0.5])
    # Position 7: deviations ±1 in x and y -> s² = (4 * 1) / (2 * 1) = 2; σ_mean = sqrt(2 / 2).
    # Position 3: deviations (-1, 1, 0) in both -> s² = 4 / 4 = 1; σ_mean = sqrt(1 / 3).
    np.testing.assert_allclose(d.sigma, [1.0, np.sqrt(1 / 3)])


def test_single_frame_position_gets_the_pooled_sigma():
    text = "\n".join(["position,theta1_deg,theta2_deg,x_px,y_px",
                      "0,0,0,1,1", "0,0,0,3,3", "1,1,1,5,5", "2,2,2,0,0", "2,2,2,2,2"])
    d = parse_lab_csv(text)
    # Positions 0 and 2 have s² = 2 each (2(n-1) = 2 dof each): pooled s² = 8 / 4 = 2.
    np.testing.assert_allclose(d.sigma, [1.0, np.sqrt(2.0), 1.0])


def test_all_single_frames_give_no_sigma():
    d = parse_lab_csv("position," + HEADER + "\n0,0,0,1,1\n1,1,1,2,2\n")
    assert d.sigma is None


def test_per_frame_sigma_column_is_honoured():
    text = "\n".join(["position," + HEADER + ",sigma_px", "0,0,0,1,1,0.1", "0,0,0,1,1,0.1",
                      "0,0,0,1,1,0.1", "0,0,0,1,1,0.1"])
    d = parse_lab_csv(text)
    np.testing.assert_allclose(d.sigma, [0.05])  # 0.1 / sqrt(4)


def test_huge_per_frame_sigma_does_not_overflow():
    text = "\n".join(["position," + HEADER + ",sigma_px", "0,0,0,1,1,1e200", "0,0,0,1,1,1e200"])
    np.testing.assert_allclose(parse_lab_csv(text).sigma, [1e200 / np.sqrt(2)])


def test_sigma_column_without_positions_is_kept():
    d = parse_lab_csv(HEADER + ",sigma_px\n0,0,1,1,0.03\n1,1,2,2,0.05\n")
    np.testing.assert_allclose(d.sigma, [0.03, 0.05])


def test_round_trip_through_the_writers(rng):
    frames = rng.normal(size=(4, 5, 2)) + 100
    t = np.radians(np.arange(4.0))
    d = parse_lab_csv(format_frames_csv(t, -t, frames))
    np.testing.assert_allclose(d.x, frames[:, :, 0].mean(axis=1), atol=1e-9)
    d2 = parse_lab_csv(format_lab_csv(d))
    np.testing.assert_allclose(d2.sigma, d.sigma, rtol=1e-5)  # written with 6 digits
    np.testing.assert_array_equal(d2.n_frames, [5, 5, 5, 5])


def test_parse_table_keeps_other_columns():
    header, values, lines, cells = parse_table("id,x_px,y_px\nA,1,2\n#c\nB,3,4\n", "p.csv",
                                               ("x_px", "y_px"), other_columns=True)
    assert header == ["id", "x_px", "y_px"]
    np.testing.assert_array_equal(values["x_px"], [1, 3])
    np.testing.assert_array_equal(lines, [2, 4])
    assert cells[1][0] == "B"


@pytest.mark.parametrize("text, words", [
    ("", ["empty file"]),
    ("# only a comment\n", ["empty file"]),
    (HEADER + "\n", ["no data rows"]),
    ("theta1_deg,theta2_deg,x_px\n1,2,3\n", ["missing column", "y_px"]),
    (HEADER + ",sigma\n1,2,3,4,5\n", ["unknown column 'sigma'", "sigma_px"]),
    (HEADER + ",x_px\n1,2,3,4,5\n", ["appears twice"]),
    (HEADER + "\n1,2,3\n", ["line 2", "3 fields"]),
    (HEADER + "\n1,2,abc,4\n", ["line 2", "x_px", "not a number"]),
    (HEADER + "\n1,2,nan,4\n", ["line 2", "not a finite number"]),
    (HEADER + ",sigma_px\n1,2,3,4,0\n", ["line 2", "sigma_px must be > 0"]),
    (HEADER + ",n_frames\n1,2,3,4,2.5\n", ["line 2", "n_frames"]),
    ("position," + HEADER + "\n0,1,2,3,4\n0,1,2.5,3,4\n", ["line 3", "other turntable angles"]),
    ("position," + HEADER + "\n0,1,2,3,4\n0,1,2,3,4\n", ["identical", "sigma_px"]),
])
def test_bad_text_names_the_problem(text, words):
    with pytest.raises(InputError) as e:
        parse_lab_csv(text, "bad.csv")
    msg = str(e.value)
    assert msg.startswith("bad.csv") and "\n" not in msg
    for w in words:
        assert w in msg


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_lab_csv(tmp_path / "missing.csv")
    with pytest.raises(InputError, match="is a folder"):
        read_lab_csv(tmp_path)
    p = tmp_path / "bin.csv"
    p.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(InputError, match="not UTF-8"):
        read_lab_csv(p)
