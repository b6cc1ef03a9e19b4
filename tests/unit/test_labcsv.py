"""Lab CSV reader: frame-level files, per-position σ, sigma_px, the generic table reader, errors."""

from __future__ import annotations

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.io.labcsv import (format_frames_csv, format_lab_csv, moderated_variances,
                               parse_lab_csv, parse_table, read_lab_csv)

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
    # Position 7: deviations ±1 in x and y -> s² = (4 * 1) / (2 * 1) = 2 on 2 dof.
    # Position 3: deviations (-1, 1, 0) in both -> s² = 4 / 4 = 1 on 4 dof.  Two positions
    # cannot show that their noise differs: both get the pooled s² = (2·2 + 4·1) / 6 = 4/3.
    np.testing.assert_allclose(d.sigma, [np.sqrt(4 / 3 / 2), np.sqrt(4 / 3 / 3)])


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


def test_frames_identical_but_for_rounding_are_identical(capsys):
    """30 equal frames whose mean rounds (sum / 30 of 1234.5678901 is not exact): their
    scatter of ~1e-13 px is not a σ (it gave weights 1e13 and a wrecked fit, exit 3)."""
    rows = [f"0,0,0,{1234.5678901 + 0.0},{987.6543210}"] * 30
    rows += [f"1,1,1,{500 + 0.01 * k},{400 - 0.01 * k}" for k in range(30)]
    d = None
    with pytest.raises(InputError, match=r"line 2: the frames of position 0 are identical"):
        d = parse_lab_csv("position," + HEADER + "\n" + "\n".join(rows) + "\n", "f.csv")
    assert d is None


def test_moderated_variances_pool_a_common_noise_and_keep_real_differences(rng):
    """Common σ, 2 dof each: shrunk to within 10 % of the pooled value (raw: χ²₂ spread, a
    factor 30 between the 5 % and 95 % points).  σ differing by 4× on 58 dof each: kept."""
    nu = np.full(400, 2)
    s2 = rng.chisquare(2, 400) / 2 * 0.04**2
    m = moderated_variances(s2, nu)
    pooled = np.sum(s2 * nu) / np.sum(nu)
    assert np.all(np.abs(m / pooled - 1) < 0.1)
    true = np.where(np.arange(400) % 2 == 0, 0.02, 0.08) ** 2
    nu = np.full(400, 58)
    s2 = true * rng.chisquare(58, 400) / 58
    m = moderated_variances(s2, nu)
    # A χ²₅₈ / 58 sample varies by ±19 % (1σ); the shrinkage keeps the 16× between the groups.
    assert np.median(m[1::2]) / np.median(m[::2]) > 12
    np.testing.assert_allclose(m, s2, rtol=0.35)
    # Single-frame positions (nu 0) get the common value.
    m = moderated_variances(np.array([1.0, 2.0, 1.5, np.nan]), np.array([4, 4, 4, 0]))
    assert np.isfinite(m).all()


def test_few_frames_per_position_give_honest_stderr():
    """Must-hold: 2 frames per position, each position weighted by its own scatter, made the
    stderr of f 2.8 times too small (z-RMS 2.84 over 150 sessions, error 3× unweighted's).
    Over 60 seeded sessions at σ 0.04 px the mean z² of f must lie within [0.45, 1.6]: for
    honest stderr its sd is sqrt(2 / 60) = 0.18, so 3.3 sd either side."""
    import starcal

    free = ["f", "u0", "v0", "q1", "q2", "p1", "p2", "phi1", "phi2", "phi3"]
    z2 = []
    for seed in range(60):
        sim = starcal.simulate("paper", n_points=197, noise_px=0.04, n_frames=2, seed=seed)
        text = format_frames_csv(sim.data.theta1, sim.data.theta2, sim.frames)
        d = parse_lab_csv(text)
        r = starcal.calibrate(d, method="lm", parameters=sim.truth.with_free(free))
        z2.append(((r.params["f"] - sim.truth.values[0]) / r.stderr["f"]) ** 2)
    assert 0.45 < np.mean(z2) < 1.6, np.mean(z2)


def test_moderated_variances_resist_one_wild_position(rng):
    """One position 1000× noisier (a stray frame) among 100 at 5 frames: the others keep their
    shrinkage and single-frame positions the common variance (with the plain pooled variance
    and spread, the others' log-variance sd went from 0.027 to 0.44 and single frames got 0.56
    of the truth).  Bounds: 5 sd of the honest spread (0.018 measured) and 15 %."""
    nu = np.full(100, 8)
    nu[:10] = 0
    s2 = rng.chisquare(8, 100) / 8
    s2[:10] = np.nan
    s2[10] *= 1e6
    m = moderated_variances(s2, nu)
    assert np.all(np.abs(np.log(m[11:])) < 5 * 0.018 + 0.1)  # + the sampling of the centre
    assert np.all(np.abs(m[:10] - 1) < 0.15)


def test_moderated_variances_with_a_spread_just_above_sampling():
    """An excess spread below trigamma(1e12) has no root in brentq's bracket: it is no excess
    (it raised ValueError: f(a) and f(b) must have different signs)."""
    from scipy import special

    nu = np.full(9, 2)  # fewer than 10 positions: nothing is pulled in
    z = np.linspace(-1, 1, 9)
    z = z / z.std(ddof=1) * np.sqrt(float(special.polygamma(1, 1.0)) + 1e-13)
    s2 = np.exp(z + special.digamma(1.0))
    m = moderated_variances(s2, nu)
    np.testing.assert_allclose(m, np.exp(z.mean()), rtol=1e-12)
