"""The correction's own coefficient uncertainty in the pointing uncertainty
(starcal.core.pointing.correction_operators, the covariance kept by the fit and the file)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats

from starcal.calibration import Calibration
from starcal.core.correction import fit_correction
from starcal.core.pointing import (angles_between, correction_operators,
                                   pixel_direction_jacobian, result_pointing)
from starcal.lab.camera_problem import lab_problem
from starcal.lab.fit import calibrate
from starcal.lab.simulate import simulate
from starcal.model.correction import Correction
from starcal.workflows.lab import calibrate_lab

SIGMA = 0.05
GRID = (8, 8)


@pytest.fixture(scope="module")
def camera():
    """A Brown fit to 1000 positions: its ideal pixels, Jacobian and intrinsics."""
    sim = simulate("paper", n_points=1000, noise_px=SIGMA, seed=1)
    base = calibrate(sim.data, "lm", seed=0)
    prob = lab_problem(sim.data, base.parameters, base.weights, sensor=base.sensor)
    _, J = prob.residuals_and_jacobian(base.x)
    p_hat = prob.predict(base.parameters.unpack(base.x)).T
    Q, _ = np.linalg.qr(J)
    return base, p_hat, J, Q


def _residuals(f, Q, rng):
    # What the camera fit leaves of field + noise: their part beside its Jacobian (columns of
    # Q orthonormal), x rows then y rows as the fit stacks them.
    e = (f + SIGMA * rng.standard_normal(f.shape)).T.ravel()
    e = e - Q @ (Q.T @ e)
    return e.reshape(2, -1).T


def _field(p, res):
    # A fixed smooth 0.2 px field, the same in every simulated set.
    u, v = p[:, 0] / res[0], p[:, 1] / res[1]
    return 0.2 * np.column_stack([np.sin(2.1 * np.pi * u + 0.3) * np.cos(1.3 * np.pi * v),
                                  np.cos(1.7 * np.pi * u) * np.sin(2.3 * np.pi * v + 0.5)])


def test_the_pixel_jacobian_matches_differences_of_unproject(camera):
    base = camera[0]
    intr = base.parameters.intrinsics()
    xy = np.array([[10.0, 20.0], [511.5, 300.0], [1000.0, 990.0]])
    V, Gp, ok = pixel_direction_jacobian(xy[:, 0], xy[:, 1], intr)
    h = 1e-3
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        a, _, _ = pixel_direction_jacobian(*(xy + e).T, intr)
        b, _, _ = pixel_direction_jacobian(*(xy - e).T, intr)
        assert np.allclose((a - b) / (2 * h), Gp[:, :, k], rtol=1e-5, atol=1e-12)


def test_monte_carlo_scatter_of_the_corrected_direction_matches_the_predicted_sigma(camera):
    """40 sets, the same field, fresh noise (seeds 0..39); λ fixed at the first set's GCV
    value, so the estimate is linear in the data and its covariance s² (unit covariance)
    exact.  Per pixel, Σ_k |V_k − V̄|² / σ̄² is a sum of the two components' sample variances;
    its ratio to n − 1 lies between χ²(n−1)/(n−1) and χ²(2(n−1))/(2(n−1)): the bound is the
    wider one's 0.05 % and 99.95 % points (0.999 two-sided) with 4 pixels: 0.996 overall."""
    base, p_hat, J, Q = camera
    res = base.sensor.resolution_px
    intr = base.parameters.intrinsics()
    f = _field(p_hat, res)
    n_sets = 40
    m = np.array([[100.0, 100.0], [512.0, 512.0], [900.0, 200.0], [300.0, 800.0]])
    lam = None
    dirs, var = [], []
    for k in range(n_sets):
        r = _residuals(f, Q, np.random.default_rng(k))
        cf = fit_correction(p_hat, r, J, res, spline_grid=GRID, s_curve=False, smoothing=lam)
        lam = cf.smoothing
        c = cf.correction
        p = c.inverse(m)
        V, _, _ = pixel_direction_jacobian(p[:, 0], p[:, 1], intr)
        dirs.append(V)
        G, _, _ = correction_operators(m[:, 0], m[:, 1], intr, c, res)
        var.append(np.einsum("mip,mip->m", G, G))
    dirs = np.array(dirs)  # (sets, pixels, 3)
    mean = dirs.mean(axis=0)
    mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
    ss = np.sum(angles_between(dirs, np.broadcast_to(mean, dirs.shape)) ** 2, axis=0)
    ratio = ss / (n_sets - 1) / np.mean(var, axis=0)
    lo = stats.chi2.ppf(0.0005, n_sets - 1) / (n_sets - 1)
    hi = stats.chi2.ppf(0.9995, n_sets - 1) / (n_sets - 1)
    assert np.all((ratio > lo) & (ratio < hi)), (ratio, lo, hi)


def test_the_covariance_survives_the_json_and_a_bad_one_is_refused(camera):
    base, p_hat, J, Q = camera
    res = base.sensor.resolution_px
    r = _residuals(_field(p_hat, res), Q, np.random.default_rng(7))
    c = fit_correction(p_hat, r, J, res, spline_grid=GRID, s_curve=True).correction
    F = c.covariance_factor
    assert F.shape[0] == 2 * GRID[0] * GRID[1] + 2 == c.n_coefficients
    d = json.loads(json.dumps(c.to_json()))
    back = Correction.from_json(d, "x.json")
    assert back.covariance_factor.shape == F.shape
    cov, cov_back = F @ F.T, back.covariance_factor @ back.covariance_factor.T
    # 4 significant digits per entry: the variances to well within 0.1 %
    assert np.allclose(np.diag(cov_back), np.diag(cov), rtol=1e-3)
    d["coefficient_covariance"]["factor_px"] = d["coefficient_covariance"]["factor_px"][:-1]
    with pytest.raises(Exception, match="x.json: correction: .*130 rows"):
        Correction.from_json(d, "x.json")


@pytest.fixture(scope="module")
def corrected():
    sim = simulate("paper", n_points=2000, noise_px=SIGMA, seed=1, extra_distortion_rms_px=0.2)
    out = calibrate_lab(sim.data, "lm", correction="spline:10x10")
    return sim, out


def test_a_corrected_calibration_is_less_certain_by_about_the_predicted_amount(corrected):
    """The correction's share at the data's pixels, mean over them of its variance: s²
    Σ g² / N px² (g the smoother's shrink factors, Σ g ≤ edf), carried by the pixel scale.
    Bounded above by σ²·edf/N (Σ g² ≤ Σ g) and below by half of it (the GCV's shrinkage at
    this field leaves Σ g² / Σ g well above 1/2), each with 5 % for the pixel scale's change
    over the detector and s against σ."""
    sim, out = corrected
    cal = out.calibration
    c = cal.correction
    assert cal.correction_uncertainty == "included"
    edf = c.info["effective_parameters"]
    n = len(sim.data)
    camera_only = result_pointing(out.result).map
    assert np.all(out.pointing.map.relative_arcsec > camera_only.relative_arcsec)
    assert out.pointing.map.correction == "included"
    xy = sim.data.xy
    with_c = cal.pointing_uncertainty(xy[:, 0], xy[:, 1], relative=False)
    cal0 = Calibration.from_dict({**cal.to_dict(), "correction": None})
    without = cal0.pointing_uncertainty(*c.inverse(xy).T, relative=False)
    share = math.sqrt(np.mean(with_c ** 2 - without ** 2))
    scale = float(np.median(np.linalg.norm(pixel_direction_jacobian(
        xy[:, 0], xy[:, 1], cal.intrinsics())[1][:, :, 0], axis=-1))) * 206264.806
    predicted = SIGMA * math.sqrt(edf / n) * scale
    assert 0.5 * 0.95 * predicted < share < 1.05 * predicted, (share, predicted)


def test_an_old_file_without_the_covariance_loads_and_says_so(corrected, tmp_path):
    _, out = corrected
    d = out.calibration.to_dict()
    del d["correction"]["coefficient_covariance"]
    d["pointing_uncertainty"].pop("correction")
    path = tmp_path / "old.json"
    path.write_text(json.dumps(d))
    cal = Calibration.load(str(path))
    assert cal.correction.covariance_factor is None
    assert cal.correction_uncertainty.startswith("not included")
    assert "not included" in cal.pointing_map.summary()
    with pytest.warns(UserWarning, match="unknown"):
        s = cal.pointing_uncertainty(500.0, 500.0)
    assert np.isfinite(s)
    budget = cal.budget(seed=0, n_pointings=20)
    assert budget.classes["knowledge"].details["correction_uncertainty"].startswith(
        "not included")
