"""A correction on top of a turntable calibration (starcal.lab.correction), end to end:
--correction on calibrate, the JSON, Calibration's mappings."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from starcal.calibration import Calibration
from starcal.cli import main
from starcal.core.correction import parse_correction
from starcal.errors import InputError
from starcal.lab.correction import correct_lab
from starcal.lab.fit import calibrate
from starcal.lab.simulate import simulate
from starcal.lab.validation import expected_cv_rms
from starcal.workflows.lab import calibrate_lab

SIGMA = 0.05


@pytest.fixture(scope="module")
def field_data():
    """2000 positions, σ 0.05 px, a smooth extra distortion of 0.2 px RMS Brown cannot express."""
    sim = simulate("paper", n_points=2000, noise_px=SIGMA, seed=1, extra_distortion_rms_px=0.2)
    base = calibrate(sim.data, "lm", seed=0)
    return sim, base, correct_lab(sim.data, base, parse_correction("auto"))


def _floor_bound(n: int, n_free: float) -> float:
    # The held-out RMS of an optimal fit with P_eff = camera + correction's effective
    # parameters (MODEL.md §5 for held-out points: σ √(2 (1 + P/(2 N_train))), as
    # lab.validation.expected_cv_rms), plus 3 standard deviations of an RMS over 2N squared
    # normal errors (relative sd 1/(2√N)).
    return expected_cv_rms(SIGMA, 0.8 * n, n_free) * (1 + 3 / (2 * math.sqrt(n)))


def test_auto_turns_the_surface_on_and_the_held_out_error_reaches_the_floor(field_data):
    sim, base, lc = field_data
    assert lc.correction is not None and lc.correction.spline is not None
    cv = lc.correction.info["cross_validation"]
    assert cv["significant"] and lc.selection["candidates"]["spline:10x10"]["significant"]
    bound = _floor_bound(2000, base.n_free + lc.correction.info["effective_parameters"])
    assert cv["held_out_rms_with_px"] < bound, (cv, bound)
    assert cv["held_out_rms_without_px"] > 2 * bound
    # The surface holds what Brown left of the field (noise-free refit: 0.19 of its 0.2 px).
    assert 0.15 < lc.correction.spline.rms_px() < 0.25
    # The camera keeps what it expressed: refitted with the correction on, it has not moved.
    assert lc.correction.info["camera_shift_max_stderr"] < 0.1
    assert "correction: spline (auto" in lc.summary()


def test_the_correction_is_used_by_calibration_and_survives_the_file(field_data, tmp_path):
    sim, base, lc = field_data
    from starcal.workflows.outcome import CalibrationOutcome

    cal = CalibrationOutcome(lc.result, correction=lc).calibration
    path = tmp_path / "c.json"
    cal.save(path)
    back = Calibration.load(path)
    assert back.correction.kind == "spline"
    xy = np.random.default_rng(0).uniform(0, 1023, (300, 2))
    V = cal.pixel_to_vector(xy[:, 0], xy[:, 1])
    assert np.abs(back.pixel_to_vector(xy[:, 0], xy[:, 1]) - V).max() < 1e-12
    assert np.abs(back.vector_to_pixel(V) - xy).max() < 1e-10
    # The correction matters: without it the same pixel is another direction.
    plain = Calibration(cal.sensor, cal.parameters, cal.stderr, cal.fit,
                        {**cal.extra, "correction": None})
    ang = np.arccos(np.clip(np.sum(plain.pixel_to_vector(xy[:, 0], xy[:, 1]) * V, 1), -1, 1))
    assert np.median(ang) > 1e-6
    # The data's own positions: predicted through the correction to the noise.
    d = json.loads(path.read_text())
    assert d["correction"]["kind"] == "spline" and d["correction_selection"]["chosen"] == "spline:10x10"
    assert np.isfinite(back.pointing_uncertainty(xy[:5, 0], xy[:5, 1])).all()


def test_without_the_effect_a_forced_correction_leaves_the_camera_where_it_was():
    sim = simulate("paper", n_points=1000, noise_px=SIGMA, seed=2)
    base = calibrate(sim.data, "lm", seed=0)
    lc = correct_lab(sim.data, base, parse_correction("spline+s-curve"))
    for n in base.free_names:
        assert abs(lc.result.params[n] - base.params[n]) < base.stderr[n], n
    assert lc.correction.info["camera_shift_max_stderr"] < 1.0
    assert lc.correction.spline.rms_px() < 3 * SIGMA / math.sqrt(1000 / 100)


def test_without_the_effect_auto_stays_off_in_at_least_95_percent_of_sets():
    # The rule's false-on rate is at most 0.05 (two candidates at one-sided 0.025): with 12
    # sets, 4 or more turned on has probability 0.002 at rate 0.05 (binomial), so the test
    # fails a rule that is off far less often.  benchmarks/correction_auto.py counts 100 sets.
    on = 0
    for s in range(12):
        sim = simulate("paper", n_points=200, noise_px=SIGMA, seed=100 + s)
        base = calibrate(sim.data, "lm", seed=0)
        on += correct_lab(sim.data, base, parse_correction("auto")).correction is not None
    assert on <= 3


def test_an_s_curve_of_0_03_px_is_recovered_within_3_stderr_and_corrected():
    sim = simulate("paper", n_points=2000, noise_px=0.02, seed=3, s_curve_px=0.03)
    base = calibrate(sim.data, "lm", seed=0)
    lc = correct_lab(sim.data, base, parse_correction("s-curve"))
    a = lc.correction.s_curve.amplitude_px
    se = lc.correction.info["s_curve_stderr_px"]
    for k in (0, 1):
        assert abs(a[k] - 0.03) < 3 * se[k], (a, se)
        assert se[k] < 0.001
    cv = lc.correction.info["cross_validation"]
    assert cv["significant"]
    assert cv["held_out_rms_with_px"] < cv["held_out_rms_without_px"] - 0.005
    assert lc.result.rms_px < base.rms_px


def test_calibrate_lab_default_is_unchanged():
    sim = simulate("paper", n_points=100, noise_px=SIGMA, seed=4)
    a = calibrate_lab(sim.data, "lm", seed=0)
    b = calibrate_lab(sim.data, "lm", seed=0, correction="none")
    assert a.correction is None and b.correction is None
    assert a.calibration.extra["correction"] is None
    assert a.result.params == b.result.params


def test_a_file_with_a_bad_correction_is_one_clear_error(field_data, tmp_path):
    sim, base, lc = field_data
    from starcal.workflows.outcome import CalibrationOutcome

    d = CalibrationOutcome(lc.result, correction=lc).calibration.to_dict()
    d["correction"]["spline"]["resolution_px"] = [10, 10]
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match="bad.json: correction.spline.resolution_px"):
        Calibration.load(p)
    d["correction"] = {"kind": "magic"}
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match="bad.json: correction.kind"):
        Calibration.load(p)


def test_calibrate_command_correction(tmp_path, capsys):
    data, out = tmp_path / "lab.csv", tmp_path / "cal.json"
    assert main(["simulate", "--points", "300", "--noise", "0.05", "--seed", "5",
                 "--extra-distortion-rms-px", "0.2", "-o", str(data)]) == 0
    capsys.readouterr()
    report = tmp_path / "r.html"
    assert main(["calibrate", str(data), "--method", "lm", "--seed", "1", "--correction",
                 "spline:6x6", "-o", str(out), "--report", str(report)]) == 0
    text = capsys.readouterr().out
    assert "correction: spline (requested)" in text and "held-out RMS" in text
    html = report.read_text()
    assert "Correction on top of the camera model" in html and "spline:6x6" in html
    cal = Calibration.load(out)
    assert cal.correction.spline.grid == (6, 6)
    assert cal.correction.info["cross_validation"]["folds"] == 5


@pytest.mark.parametrize("value", ["bogus", "spline:2x2", "spline:axb"])
def test_calibrate_command_bad_correction_is_one_line_exit_2(tmp_path, capsys, value):
    assert main(["calibrate", str(tmp_path / "none.csv"), "--correction", value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--correction" in err[0], err


def _with_correction(field_data):
    from starcal.workflows.outcome import CalibrationOutcome

    sim, base, lc = field_data
    return CalibrationOutcome(lc.result, correction=lc).calibration


def test_exports_refuse_what_they_cannot_hold_in_one_line(field_data):
    from starcal.io.export import export_text

    cal = _with_correction(field_data)
    for target in ("opencv", "tetra3"):
        with pytest.raises(InputError, match="no correction surface"):
            export_text(cal, target)


def test_diff_sees_the_correction(field_data):
    from starcal.calibration_diff import calibration_diff

    cal = _with_correction(field_data)
    plain = Calibration(cal.sensor, cal.parameters, cal.stderr, cal.fit,
                        {**cal.extra, "correction": None}, "plain.json")
    d = calibration_diff(cal, plain)
    # The surface (0.2 px RMS) against none, beyond the camera's own uncertainty.
    assert d.differ and 0.1 < d.rms_px < 0.3, d.summary()


def test_apply_command_uses_the_correction(field_data, tmp_path, capsys):
    cal = _with_correction(field_data)
    path = tmp_path / "c.json"
    cal.save(path)
    pix, out = tmp_path / "p.csv", tmp_path / "v.csv"
    pix.write_text("x_px,y_px\n100.3,200.7\n900.1,50.2\n")
    assert main(["apply", str(path), "--to-vectors", str(pix), "-o", str(out)]) == 0
    rows = [r.split(",") for r in out.read_text().strip().splitlines()[1:]]
    got = np.array([[float(v) for v in r[-3:]] for r in rows])
    V = cal.pixel_to_vector([100.3, 900.1], [200.7, 50.2])
    assert np.abs(got - V).max() < 1e-12


def test_on_top_of_another_camera_model(tmp_path):
    # brown3 (pixel units, a third radial term): the same surface on top, through the file.
    sim = simulate("paper", n_points=800, noise_px=SIGMA, seed=6, camera_model="brown3",
                   extra_distortion_rms_px=0.2)
    base = calibrate(sim.data, "lm", seed=0, camera_model="brown3")
    lc = correct_lab(sim.data, base, parse_correction("spline:6x6"))
    cv = lc.correction.info["cross_validation"]
    assert cv["significant"] and cv["held_out_rms_with_px"] < 0.5 * cv["held_out_rms_without_px"]
    from starcal.workflows.outcome import CalibrationOutcome

    cal = CalibrationOutcome(lc.result, correction=lc).calibration
    assert cal.camera_model == "brown3"
    cal.save(tmp_path / "b3.json")
    back = Calibration.load(tmp_path / "b3.json")
    xy = np.random.default_rng(1).uniform(0, 1023, (200, 2))
    V = back.pixel_to_vector(xy[:, 0], xy[:, 1])
    assert np.abs(V - cal.pixel_to_vector(xy[:, 0], xy[:, 1])).max() < 1e-12
    assert np.abs(back.vector_to_pixel(V) - xy).max() < 1e-10


@pytest.mark.skipif(not __import__("glob").glob("/usr/share/astrometry/index-tycho2-10*.fits"),
                    reason="needs the Tycho-2 index of astrometry-data-tycho2-10-19-littleendian")
def test_the_budget_of_a_corrected_calibration_measures_what_the_correction_leaves(field_data):
    from starcal.io.catalogue import read_index_catalogue

    sim, base, lc = field_data
    cat = read_index_catalogue(None, 6.5)
    plain = Calibration.from_result(base).budget(sim.data, n_pointings=50, seed=1,
                                                 catalogue=cat)
    corrected = _with_correction(field_data).budget(sim.data, n_pointings=50, seed=1,
                                                    catalogue=cat)
    # Brown leaves 0.19 px of the field; with the surface the map holds noise only (its RMS
    # with the noise's share removed: a few stderr of zero).
    assert plain.residual_map.rms_px > 0.15
    m = corrected.residual_map
    assert m.rms_px < 0.03 and m.rms_px < plain.residual_map.rms_px / 5
    assert corrected.to_json()["correction"]["kind"] == "spline"
    assert plain.to_json()["correction"] is None


def test_a_fit_that_did_not_converge_gets_no_correction_and_stays_not_converged(tmp_path,
                                                                                capsys):
    # WOA alone stops far from the optimum here (RMS hundreds of px); a correction fitted to
    # its residuals, with LM's refit, had reported "converged" and exit 0.
    sim = simulate("paper", n_points=60, noise_px=SIGMA, seed=1)
    base = calibrate(sim.data, "woa", seed=1, options={"n_whales": 5, "max_iter": 5})
    assert not base.converged
    lc = correct_lab(sim.data, base, parse_correction("spline:4x4"))
    assert lc.result is base and lc.correction is None
    assert "did not converge" in lc.selection["why"]


def test_a_grid_beyond_the_data_is_refused_in_one_line():
    sim = simulate("paper", n_points=60, noise_px=SIGMA, seed=1)
    base = calibrate(sim.data, "lm", seed=0)
    with pytest.raises(InputError, match=r"spline:64x64: 8192 coefficients for the \d+ "
                                         r"equations"):
        correct_lab(sim.data, base, parse_correction("spline:64x64"))



def test_diff_command_warns_that_the_corrections_noise_is_not_in_its_test(field_data, tmp_path,
                                                                          capsys):
    cal = _with_correction(field_data)
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    cal.save(a)
    Calibration(cal.sensor, cal.parameters, cal.stderr, cal.fit,
                {**cal.extra, "correction": None}, "plain.json").save(b)
    capsys.readouterr()
    assert main(["diff", str(a), str(b)]) == 4  # the surface itself differs
    err = capsys.readouterr().err
    assert f"{a} has a correction" in err and "not in the test" in err


def test_auto_chooses_nothing_when_a_training_fit_did_not_converge():
    from starcal.core.correction import choose, deal_folds

    sim = simulate("paper", n_points=200, noise_px=SIGMA, seed=1, extra_distortion_rms_px=0.2)
    base = calibrate(sim.data, "lm", seed=0)
    grid = (4, 4)
    real = {}

    def train(mask):  # the second fold's training fit stops short (as a solver might)
        import dataclasses

        from starcal.lab.correction import _refit
        r = _refit(sim.data.subset(mask), base, base.weights[mask], full=False)
        real.setdefault("n", 0)
        real["n"] += 1
        return dataclasses.replace(r, success=False, status=0) if real["n"] == 2 else r

    from starcal.lab.correction import fit_lab_correction, lab_residuals
    fold = deal_folds(len(sim.data), 5, 0)
    chosen = choose(parse_correction("auto"), base, grid, fold, "5-fold", 0, train=train,
                    fit_on=lambda mask, fit, c: fit_lab_correction(
                        sim.data if mask is None else sim.data.subset(mask), fit, c, grid,
                        full=mask is None),
                    predict=lambda mask, fit, c: lab_residuals(sim.data.subset(mask), fit, c))
    assert chosen.correction is None and chosen.selection["training_not_converged"] == [1]
    assert "did not converge" in chosen.selection["why"]
    # without the stopped fold the same data choose the surface
    assert correct_lab(sim.data, base, parse_correction("auto")).correction is not None
