"""The lab workflow end to end: frame-level files and per-position σ, cross-validation and
validation against their expectations, and the calibrate / validate commands with every bad
input (exit 2, one line, no traceback, no file left behind)."""

from __future__ import annotations

import json
import math
from importlib import resources

import numpy as np
import pytest

from starcal import calibrate, simulate
from starcal.calibration import Calibration
from starcal.cli import main
from starcal.core.robust import flag_threshold
from starcal.lab.data import LabData
from starcal.errors import InputError
from starcal.io.labcsv import format_frames_csv, format_lab_csv, parse_lab_csv
from starcal.lab.validation import cross_validate, expected_cv_rms, validate

N_FRAMES = 30
SIGMA = 0.04


def _z(a, b):
    """Largest |parameter difference| in units of ``b``'s stderr."""
    return max(abs(a.params[n] - b.params[n]) / b.stderr[n] for n in b.free_names)


def test_frame_level_file_gives_the_parameters_of_the_averaged_file():
    sim = simulate("paper", n_points=197, noise_px=SIGMA, n_frames=N_FRAMES, seed=11)
    frames = parse_lab_csv(format_frames_csv(sim.data.theta1, sim.data.theta2, sim.frames), "f")
    averaged = parse_lab_csv(format_lab_csv(sim.data), "a")
    # The reader's averages are the simulator's to the files' 1e-10 px precision.
    np.testing.assert_allclose(frames.x, averaged.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(frames.y, averaged.y, rtol=0, atol=1e-9)
    assert frames.sigma is not None and averaged.sigma is None
    a = calibrate(averaged, "lm")
    b = calibrate(frames, "lm")  # weighted by the σ each position's scatter gives
    c = calibrate(averaged, "lm", weights=1 / frames.sigma)
    # Same data, same weights: the same optimum, up to LM's stopping tolerance.
    assert _z(b, c) < 1e-4
    # Estimated weights vs none: 1/σ̂² fluctuates by sqrt(2/58) = 19 % (58 dof per position),
    # which moves a weighted estimate by about 0.19 stderr (sd) from the unweighted one;
    # 1 stderr is over 5 sd.
    print(f"frame-level (weighted by scatter) vs averaged (unweighted): {_z(b, a):.3f} stderr")
    assert _z(b, a) < 1.0
    assert b.success and a.success


def test_per_position_sigma_recovered_within_10_percent():
    # Each position gets its own noise, 0.02 px at the centre rising to 0.08 px in the corners;
    # 30 frames each.  σ̂_i/σ_i is sqrt(χ²_58/58): sd 1/sqrt(2·29) = 0.093.
    sim = simulate("paper", n_points=197, noise_px=0.0, seed=0)
    w, h = sim.sensor.resolution_px
    rr = np.hypot(sim.true_xy[:, 0] - w / 2, sim.true_xy[:, 1] - h / 2) / math.hypot(w / 2, h / 2)
    sig_frame = 0.02 + 0.06 * rr
    rng = np.random.default_rng(21)
    frames = sim.true_xy[:, None, :] + sig_frame[:, None, None] * rng.standard_normal(
        (len(rr), N_FRAMES, 2))
    d = parse_lab_csv(format_frames_csv(sim.data.theta1, sim.data.theta2, frames), "f")
    ratio = d.sigma / (sig_frame / math.sqrt(N_FRAMES))
    # Statistic 1: the median over positions of |σ̂_i/σ_i − 1|: expected 0.6745 · 0.093 = 0.063
    # with sd ≈ 0.005 over 197 positions; the 10 % is 7 sd away.
    med = float(np.median(np.abs(ratio - 1)))
    # Statistic 2: the estimator is unbiased in variance: mean (σ̂/σ)² = 1 ± 0.013 (sd).
    mean_sq = float(np.mean(ratio**2))
    # Statistic 3: the share within 10 % is P(|Z| < 1.077) = 0.72 ± 0.032 (binomial sd).
    share = float(np.mean(np.abs(ratio - 1) < 0.10))
    print(f"per-position σ: median |error| {med:.4f}, mean ratio² {mean_sq:.4f}, "
          f"within 10 %: {share:.3f}")
    assert med < 0.10
    assert abs(mean_sq - 1) < 0.05
    assert 0.60 < share < 0.84
    # Weighted by these σ, the residuals are in units of σ: their scale is ~1 (E[σ²/σ̂²] =
    # 58/56 makes it 1.018; sd 1/sqrt(2(2N − P)) = 0.036).
    res = calibrate(d, "lm")
    assert 0.9 < res.sigma_px < 1.15


def test_sigma_column_weights_the_fit():
    sim = simulate("paper", n_points=197, noise_px=SIGMA, seed=12)
    d = sim.data
    s = np.full(len(d), SIGMA)
    s[::2] *= 3.0  # claim every other position is 3 times noisier
    text = format_lab_csv(LabData(d.theta1, d.theta2, d.x, d.y, s))
    weighted = parse_lab_csv(text)
    r = calibrate(weighted, "lm")
    r_same = calibrate(d, "lm", weights=1 / s)
    assert _z(r, r_same) < 1e-4
    assert _z(r, calibrate(d, "lm")) > 1e-3  # the weights do change the fit


@pytest.mark.slow
def test_cross_validated_error_matches_the_expectation():
    # Expectation (validation.py): E[RMS²_cv] = 2σ²(1 + P/(2 N_train)).
    # (a) One data set, σ estimated from the same data by the full fit: the noise realisation
    #     is shared by RMS_cv and σ̂, so the ratio is tight (measured sd 0.3 % over 12 seeds).
    sim = simulate("paper", n_points=197, noise_px=SIGMA, seed=5)
    cv = cross_validate(sim.data, 5, seed=5)
    assert cv.converged and cv.k == 5 and sorted(np.bincount(cv.fold)) == [39, 39, 39, 40, 40]
    assert abs(cv.rms_px / cv.expected_rms_px - 1) < 0.05
    assert abs(cv.rms_px / cv.expected_rms_simple_px - 1) < 0.05
    # (b) Against the true σ: RMS²_cv over 2N = 394 residuals has relative sd sqrt(2/394) = 7 %
    #     per data set; 16 independent sets average it to 1.8 %, so a 5 % bound on RMS (10 %
    #     on RMS²) is over 5 sd.
    ratios = []
    for seed in range(16):
        sim = simulate("paper", n_points=197, noise_px=SIGMA, seed=100 + seed)
        cv = cross_validate(sim.data, 5, seed=seed)
        ratios.append(cv.rms_px**2 / expected_cv_rms(SIGMA, cv.n_train, cv.n_free) ** 2)
    ratio = math.sqrt(np.mean(ratios))
    print(f"cross-validated RMS / expectation with the true σ: {ratio:.4f} (16 sets)")
    assert abs(ratio - 1) < 0.05


def test_validate_on_independent_data():
    a = simulate("paper", n_points=197, noise_px=SIGMA, seed=31)
    b = simulate("paper", n_points=120, noise_px=SIGMA, seed=32)
    cal = Calibration.from_result(calibrate(a.data, "lm"))
    v = validate(cal, b.data)
    # Expected RMS² = 2σ² + the fit's uncertainty.  RMS² over 240 residuals has relative sd
    # sqrt(2/240) = 9 %, RMS about 4.6 %: 15 % on RMS is over 3 sd.
    assert abs(v.rms / v.expected_rms - 1) < 0.15
    assert abs(v.sigma_px / SIGMA - 1) < 0.1  # the fit's own noise estimate
    assert not v.flags.flagged.any()
    # The true σ as the noise: the same expectation within 10 %.
    assert abs(validate(cal, b.data, sigma_px=SIGMA).expected_rms / v.expected_rms - 1) < 0.1


def test_validate_refuses_what_it_cannot_predict():
    a = simulate("paper", n_points=60, noise_px=SIGMA, seed=33)
    cal = Calibration.from_result(calibrate(a.data, "lm"))
    sky = Calibration(cal.sensor, {k: v for k, v in cal.parameters.items()
                                   if not k.startswith("phi")}, {}, {})
    with pytest.raises(InputError, match="without the installation angles"):
        validate(sky, a.data)
    d = a.data
    x = d.x.copy()
    x[3] = 5000.0
    with pytest.raises(InputError, match="off the calibration's"):
        validate(cal, LabData(d.theta1, d.theta2, x, d.y, source="v.csv"))
    t1 = d.theta1.copy()
    t1[4] = math.radians(120)
    with pytest.raises(InputError, match="behind the sensor"):
        validate(cal, LabData(t1, d.theta2, d.x, d.y, source="v.csv"))
    with pytest.raises(InputError, match="2 <= K <= 60"):
        cross_validate(d, 1)
    with pytest.raises(InputError, match="2 <= K <= 60"):
        cross_validate(d, 61)


# -- the commands ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    t = tmp_path_factory.mktemp("lab")
    assert main(["simulate", "--noise", "0.04", "--seed", "41", "--frames", "30",
                 "--frame-level", "-o", str(t / "frames.csv"), "--truth",
                 str(t / "truth.json")]) == 0
    assert main(["simulate", "--noise", "0.04", "--seed", "42", "--points", "120",
                 "-o", str(t / "independent.csv")]) == 0
    # One centroid 5 px off in an otherwise clean averaged file.
    lines = (t / "independent.csv").read_text().splitlines()
    rows = [i for i, l in enumerate(lines) if l and not l.startswith("#")][1:]
    cells = lines[rows[10]].split(",")
    cells[2] = repr(float(cells[2]) + 5.0)
    lines[rows[10]] = ",".join(cells)
    (t / "outlier.csv").write_text("\n".join(lines) + "\n")
    return t, rows[10] + 1  # the file line of the bad centroid


def test_cli_calibrate_sensor_file_robust_cv_json(lab, capsys):
    t, bad_line = lab
    sensor = resources.files("starcal") / "examples" / "sensor.toml"
    out = t / "robust.json"
    code = main(["calibrate", str(t / "outlier.csv"), "--sensor", str(sensor), "--loss",
                 "cauchy", "--cv", "4", "--seed", "1", "-o", str(out)])
    text = capsys.readouterr().out
    assert code == 0
    assert "outliers: 1 position(s)" in text and f"line {bad_line}:" in text
    assert "4-fold cross-validation" in text
    d = json.loads(out.read_text())
    assert d["fit"]["loss"] == "cauchy" and d["fit"]["loss_scale_px"] > 0
    assert [o["line"] for o in d["outliers"]["flagged"]] == [bad_line]
    assert d["outliers"]["threshold_robust_sigma"] == pytest.approx(flag_threshold(120))
    assert d["outliers"]["false_alarm_rate"] == 0.01
    assert d["cross_validation"]["k"] == 4
    assert abs(d["fit"]["noise_px"] / 0.04 - 1) < 0.15  # inliers only: not inflated
    # The same through validate: the outlier is reported, exit 0.
    capsys.readouterr()
    assert main(["validate", str(out), str(t / "outlier.csv")]) == 0
    cap = capsys.readouterr()
    assert "RMS" in cap.out and "1 position(s)" in cap.err and f"line {bad_line}" in cap.out


def test_cli_frame_level_then_validate(lab, capsys):
    t, _ = lab
    out = t / "frames.json"
    assert main(["calibrate", str(t / "frames.csv"), "--method", "lm", "-o", str(out)]) == 0
    capsys.readouterr()
    assert main(["validate", str(out), str(t / "independent.csv"), "--noise", "0.04"]) == 0
    text = capsys.readouterr().out
    assert "RMS / expected" in text
    ratio = float(text.split("RMS / expected = ")[1].split()[0])
    # 240 residuals: RMS relative sd ~4.6 %; 15 % is over 3 sd.
    assert abs(ratio - 1) < 0.15


def _run(argv):
    try:
        return main(argv)
    except SystemExit as e:  # argparse's own errors
        return e.code


def test_cli_bad_input(lab, tmp_path, capsys):
    t, _ = lab
    data = str(t / "independent.csv")
    good_toml = resources.files("starcal") / "examples" / "sensor.toml"
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text('[sensor]\npixel_size_mm = 0.0055\nresolution_px = [1024, 1024]\n'
                        'focal_length_mm = 35.0\n[parameters.bounds]\nf = [40.0, 41.0]\n')
    sky = tmp_path / "sky.json"
    Calibration(Calibration.load(t / "truth.json").sensor,
                {"f": 35.0, "u0": 500.0, "v0": 500.0, "q1": 0.0, "q2": 0.0, "p1": 0.0,
                 "p2": 0.0}).save(sky)
    out, rep = tmp_path / "o.json", tmp_path / "r.html"
    cases = [
        (["calibrate", data, "--sensor", str(bad_toml)], "design value of f"),
        (["calibrate", data, "--sensor", str(tmp_path / "none.toml")], "no such file"),
        (["calibrate", data, "--sensor", str(good_toml), "--resolution", "10x10"],
         "without --pixel-size"),
        (["calibrate", data, "--loss-scale", "0.1"], "needs a robust --loss"),
        (["calibrate", data, "--loss", "l1"], "invalid choice"),
        (["calibrate", data, "--loss", "huber", "--loss-scale", "-1"], "--loss-scale"),
        (["calibrate", data, "--cv", "1"], "--cv 1"),
        (["calibrate", data, "--cv", "121"], "--cv 121"),
        (["calibrate", data, "--report", str(tmp_path / "nodir" / "r.html")], "does not exist"),
        (["calibrate", data, "--report", str(tmp_path)], "is a folder"),
        (["calibrate", data, "-o", str(rep), "--report", str(rep)], "different files"),
        (["validate", str(sky), data], "without the installation angles"),
        (["validate", str(tmp_path / "none.json"), data], "no such file"),
        (["validate", str(t / "truth.json"), str(tmp_path / "none.csv")], "no such file"),
    ]
    for argv, words in cases:
        capsys.readouterr()
        full = argv + ([] if "-o" in argv or argv[0] == "validate" else
                       ["-o", str(out), "--method", "lm"])
        if argv[0] == "calibrate" and "--report" not in argv:
            full += ["--report", str(rep)]
        code = _run(full)
        err = capsys.readouterr().err
        assert code == 2, (argv, err)
        assert words in err, (argv, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, (argv, err)
        assert not out.exists() and not rep.exists(), argv
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], argv
