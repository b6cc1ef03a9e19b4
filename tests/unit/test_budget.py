"""The error budget (starcal.budget) and the two simulated effects it measures.

Every random draw has a fixed seed; each bound is derived from the statistics it tests (the
derivation is beside it).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import starcal
from starcal.budget import (CLASSES, error_budget, fit_s_curve, pixel_angle, residual_map,
                            residuals, rotation_vector_small, sky_pointings)
from starcal.calibration import Calibration
from starcal.cli import main
from starcal.errors import InputError
from starcal.io.catalogue import read_index_catalogue
from starcal.lab.simulate import extra_distortion, s_curve, simulate
from starcal.metrics import ARCSEC_PER_RAD

pytestmark = pytest.mark.skipif(
    not __import__("glob").glob("/usr/share/astrometry/index-tycho2-10*.fits"),
    reason="needs the Tycho-2 index of astrometry-data-tycho2-10-19-littleendian")


@pytest.fixture(scope="module")
def catalogue():
    return read_index_catalogue(None, 6.5)


def _centred(noise_px=0.04, **extra):
    # The paper's optics with the principal point at the detector's centre (the preset's is
    # near a corner, where roll and cross-boresight errors mix).
    sim = simulate("paper", n_points=10, truth={"u0": 511.5, "v0": 511.5})
    p = {k: v for k, v in sim.truth.as_dict().items()}
    return Calibration(sim.sensor, p, {}, {"noise_px": noise_px, "kind": "lab"}, extra,
                       source="centred")


def _lab(n_points, seed, **effects):
    sim = simulate("paper", n_points=n_points, noise_px=0.04, seed=seed, **effects)
    res = starcal.calibrate(sim.data, method="lm", seed=0)
    return sim, Calibration.from_result(res)


# -- the simulated effects --------------------------------------------------------------------
def test_s_curve_vanishes_at_pixel_centres_and_edges_and_peaks_a_quarter_off():
    xy = np.array([[3.0, 7.0], [3.5, 7.5], [3.25, 7.75]])
    d = s_curve(xy, 0.03)
    assert np.allclose(d[:2], 0.0, atol=1e-15)
    assert np.allclose(d[2], [0.03, -0.03])


def test_extra_distortion_has_the_stated_rms_over_the_detector():
    g = np.linspace(0, 1023, 301)
    X, Y = np.meshgrid(g, g)
    d = extra_distortion(np.column_stack([X.ravel(), Y.ravel()]), (1024, 1024), 0.2)
    assert math.sqrt(np.mean(np.sum(d * d, axis=1))) == pytest.approx(0.2, rel=0.01)


def test_without_effects_the_simulation_is_unchanged():
    a = simulate("paper", n_points=50, noise_px=0.04, seed=3)
    b = simulate("paper", n_points=50, noise_px=0.04, seed=3, s_curve_px=0.0,
                 extra_distortion_rms_px=0.0)
    assert np.array_equal(a.data.xy, b.data.xy)


def test_bad_effect_sizes_are_refused():
    with pytest.raises(InputError, match="S-curve"):
        simulate("paper", n_points=10, s_curve_px=-0.1)
    with pytest.raises(InputError, match="extra distortion"):
        simulate("paper", n_points=10, extra_distortion_rms_px=float("nan"))


# -- what the budget measures -----------------------------------------------------------------
def test_a_simulated_s_curve_is_recovered_within_3_stderr(catalogue):
    # 2000 positions, σ 0.04 px, A = 0.03 px: stderr about 0.04/sqrt(2000·2·0.5) = 0.0009 px
    # jointly, so 3 stderr also says the amplitude is measured to about 10 %.
    sim, cal = _lab(2000, 11, s_curve_px=0.03)
    b = error_budget(cal, sim.data, n_pointings=50, seed=1, catalogue=catalogue)
    s = b.s_curve
    z = (s.amplitude_px - 0.03) / s.stderr_px
    assert abs(z) < 3, (s.amplitude_px, s.stderr_px)
    assert abs((s.x_px - 0.03) / s.x_stderr_px) < 3
    assert abs((s.y_px - 0.03) / s.y_stderr_px) < 3
    assert s.stderr_px < 0.0015
    assert b.classes["pixel_spatial"].available


def test_no_s_curve_gives_an_amplitude_within_3_stderr_of_zero():
    sim, cal = _lab(1000, 12)
    xy, r = residuals(cal, sim.data)
    s = fit_s_curve(xy, r, (1024, 1024), (8, 8))
    assert abs(s.amplitude_px / s.stderr_px) < 3


def test_a_smooth_extra_distortion_of_0_2_px_is_measured_within_20_percent(catalogue):
    # The truth is what Brown with the mounting cannot express: the residual RMS of a fit to
    # the same positions without noise (0.192 px of the field's 0.2).
    sim0 = simulate("paper", n_points=2000, noise_px=0.0, seed=5, extra_distortion_rms_px=0.2)
    truth = starcal.calibrate(sim0.data, method="lm", seed=0).rms_px
    sim, cal = _lab(2000, 5, extra_distortion_rms_px=0.2)
    b = error_budget(cal, sim.data, n_pointings=50, seed=2, catalogue=catalogue)
    m = b.residual_map
    assert abs(m.rms_px / truth - 1) < 0.2, (m.rms_px, truth)
    assert abs(m.rms_px / 0.2 - 1) < 0.2
    assert m.rms_stderr_px < 0.02
    fov = b.classes["fov_spatial"]
    assert fov.available and fov.x_arcsec > b.classes["nea"].x_arcsec / 10


def test_without_a_field_the_map_rms_is_within_its_noise():
    sim, cal = _lab(1000, 13)
    xy, r = residuals(cal, sim.data)
    m = residual_map(xy, r, (1024, 1024), None, np.random.default_rng(0))
    # The noise's share removed, a field of 0 comes out as 0 or a few stderr above.
    assert m.rms_px < 3 * m.rms_stderr_px + 1e-12
    assert m.raw_rms_px > m.rms_px


def test_nea_against_a_direct_monte_carlo_of_single_frame_solves(catalogue):
    # The budget's NEA against an independent Monte Carlo over the same stars (the same
    # pointings: the same seed's first draws), with other noise and another solver
    # (Davenport's q-method, an eigenvector, where the budget uses the SVD), 2 noise draws a
    # pointing.  Each RMS over n pointings has a relative stderr about sqrt(c / (2 n)), c =
    # E[v²]/E[v]² of the per-pointing variance (about 1.5 here, the star counts varying):
    # 2000 and 4000 draws give a ratio's stderr of about sqrt(1.5 (1/4000 + 1/8000)) = 2.4 %,
    # so 0.9-1.1 is four of them.
    cal = _centred(0.04)
    n, seed = 2000, 7
    b = error_budget(cal, n_pointings=n, seed=seed, catalogue=catalogue)
    p = sky_pointings(cal, catalogue, n, np.random.default_rng(seed))
    p = p.subset(p.counts >= 3)
    rng = np.random.default_rng(99)
    errs = []
    for _ in range(2):
        xy = p.xy + 0.04 * rng.standard_normal(p.xy.shape)
        V = cal.pixel_to_vector(xy[:, 0], xy[:, 1])
        B = np.zeros((len(p.R), 3, 3))
        np.add.at(B, p.pointing, V[:, :, None] * p.sky[:, None, :])  # Σ b rᵀ
        S = B + np.swapaxes(B, 1, 2)
        z = np.stack([B[:, 1, 2] - B[:, 2, 1], B[:, 2, 0] - B[:, 0, 2],
                      B[:, 0, 1] - B[:, 1, 0]], -1)
        sigma = np.trace(B, axis1=1, axis2=2)
        K = np.zeros((len(p.R), 4, 4))
        K[:, :3, :3] = S - sigma[:, None, None] * np.eye(3)
        K[:, :3, 3] = K[:, 3, :3] = z
        K[:, 3, 3] = sigma
        q = np.linalg.eigh(K)[1][:, :, -1]  # (q1, q2, q3, q4), q4 scalar
        qv, q4 = q[:, :3], q[:, 3]
        # The attitude matrix of Davenport's quaternion (sky -> sensor, Shuster's convention).
        A = ((q4 ** 2 - np.sum(qv * qv, 1))[:, None, None] * np.eye(3)
             + 2 * qv[:, :, None] * qv[:, None, :]
             + 2 * q4[:, None, None] * np.einsum("ijk,nk->nij", _levi(), qv))  # − 2 q4 [q×]
        errs.append(rotation_vector_small(A @ np.swapaxes(p.R, 1, 2)))
    direct = np.sqrt(np.mean(np.concatenate(errs) ** 2, axis=0)) * ARCSEC_PER_RAD
    ours = b.classes["nea"].axes()
    ratio = ours / direct
    assert np.all((ratio > 0.9) & (ratio < 1.1)), (ours, direct)
    # Measured: 1.005, 1.014, 0.972 (x, y, z).  Liebe's closed form for the same star counts
    # on this centred detector: measured 1.034, 1.046, 1.012 (the per-star figure is exact;
    # what it leaves out is the geometry of the few stars of a pointing, which couples the
    # axes a little).  On the paper preset, whose principal point is near a corner, the
    # cross-boresight NEA is 1.6 times Liebe's (roll and cross-boresight mix there).  The
    # bound is loose: a formula, not a statistic.
    lr = ours / b.liebe.axes()
    assert np.all((lr > 0.8) & (lr < 1.2)), lr


def _levi():
    e = np.zeros((3, 3, 3))
    e[0, 1, 2] = e[1, 2, 0] = e[2, 0, 1] = 1
    e[0, 2, 1] = e[2, 1, 0] = e[1, 0, 2] = -1
    return e


def test_thermo_elastic_of_a_principal_point_drift_is_its_boresight_turn(catalogue):
    # u0 moving 0.01 px/°C over 0-40 °C, used at 20 °C: the boresight turns about Y by
    # Δu0 θ_pix; over the 21 temperatures Δu0 has RMS 0.01·sqrt(mean(linspace(-20, 20)²)).
    thermal = {"reference_temperature_c": 20.0, "coefficients": {"u0": [0.01]},
               "stderr": {"u0": [0.001]}}
    cal = _centred(0.04, thermal=thermal)
    b = error_budget(cal, n_pointings=200, seed=3, catalogue=catalogue,
                     temperature_range_c=(0.0, 40.0))
    th = b.classes["thermo_elastic"]
    du = 0.01 * math.sqrt(np.mean(np.linspace(-20, 20, 21) ** 2))
    expect = du * pixel_angle(cal.at(20.0)) * ARCSEC_PER_RAD
    assert th.y_arcsec == pytest.approx(expect, rel=0.03)
    assert th.x_arcsec < 0.05 * expect
    nothermal = error_budget(_centred(0.04), n_pointings=50, seed=3, catalogue=catalogue)
    assert not nothermal.classes["thermo_elastic"].available
    assert "thermal" in nothermal.classes["thermo_elastic"].reason


def test_classes_without_what_they_need_say_why(catalogue):
    cal = _centred(0.04)
    b = error_budget(cal, n_pointings=50, seed=0, catalogue=catalogue)
    for k in ("fov_spatial", "pixel_spatial", "knowledge", "bias", "thermo_elastic"):
        assert not b.classes[k].available and b.classes[k].reason
    assert b.classes["nea"].available
    assert b.total.x_arcsec == pytest.approx(b.classes["nea"].x_arcsec)
    assert np.allclose(b.total_3sigma, 3 * b.total.axes())


def test_bad_arguments_are_refused(catalogue):
    cal = _centred(0.04)
    for kw, what in (({"n_pointings": 5}, "pointings"), ({"magnitude_limit": math.nan},
                     "magnitude"), ({"min_stars": 1}, "minimum stars"),
                     ({"temperature_range_c": (30, 10)}, "below")):
        with pytest.raises(InputError, match=what):
            error_budget(cal, catalogue=catalogue, **kw)


# -- the command ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lab_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("budget")
    data, calib = d / "data.csv", d / "calib.json"
    assert main(["simulate", "--points", "197", "--seed", "1", "--s-curve-px", "0.01",
                 "-o", str(data)]) == 0
    assert main(["calibrate", str(data), "--method", "lm", "-o", str(calib)]) == 0
    return data, calib


def test_budget_command_writes_the_json_the_issue_describes(lab_files, tmp_path, capsys):
    data, calib = lab_files
    out = tmp_path / "budget.json"
    capsys.readouterr()
    report = tmp_path / "budget.html"
    assert main(["budget", str(calib), "--data", str(data), "--pointings", "100",
                 "-o", str(out), "--report", str(report)]) == 0
    text = capsys.readouterr().out
    html = report.read_text()
    # The report: the classes per axis, their bar chart, the low-frequency field.
    assert 'id="budget"' in html and 'id="budget-bars"' in html
    assert 'id="fov-field"' in html and html.count("data:image/png;base64,") == 2
    assert "thermo elastic" in html and "no thermal model" in html
    assert "Liebe (2002)" in text and "total at 3σ" in text and "S-curve" in text
    assert "s-curve-px 0.01" in data.read_text().splitlines()[0]
    b = json.loads(out.read_text())["budget"]
    assert set(b["classes"]) == set(CLASSES) | {"total"}
    for k in CLASSES + ("total",):
        assert {"x_arcsec", "y_arcsec", "z_arcsec"} <= set(b["classes"][k])
    assert b["classes"]["thermo_elastic"]["x_arcsec"] is None
    assert b["classes"]["thermo_elastic"]["reason"]
    assert {"median", "mean", "min", "max"} <= set(b["stars_per_pointing"])
    assert b["magnitude_limit"] == 6.5
    assert {"amplitude_px", "stderr_px"} <= set(b["s_curve"])
    assert b["correction"] is None
    assert b["classes"]["total"]["three_sigma"]["x_arcsec"] == pytest.approx(
        3 * b["classes"]["total"]["x_arcsec"])


@pytest.mark.parametrize("extra, what", [
    (["--pointings", "0"], "--pointings"),
    (["--temperature-range", "20"], "--temperature-range"),
    (["--temperature-range", "0,40"], "no thermal model"),
    (["--bins", "0,3"], "--bins"),
    (["--data", "nope.csv"], "nope.csv"),
    (["--catalogue", "CALIB"], "index file"),
])
def test_budget_command_bad_input_is_one_line_and_exit_2(lab_files, capsys, extra, what):
    _, calib = lab_files
    extra = [str(calib) if e == "CALIB" else e for e in extra]
    capsys.readouterr()
    assert main(["budget", str(calib), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and what in err[0], err


def test_simulate_command_refuses_effects_with_sessions(tmp_path, capsys):
    assert main(["simulate", "--temperatures", "0,20", "--s-curve-px", "0.02",
                 "-o", str(tmp_path / "tv")]) == 2
    assert "--temperatures" in capsys.readouterr().err
