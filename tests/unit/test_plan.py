"""Planning turntable positions (starcal.lab.plan) and the positions file.

Every registered camera model plans (its lab problem's Jacobian, its own pointing operators
and unprojection).  The check of a model's prediction is a Monte Carlo of calibrations at the
planned positions (LM from the truth, fixed seeds), mirroring the CLI test for Brown
(``tests/integration/test_plan_cli.py``).  Its bound: at one grid point the relative error is
a 2-vector of (nearly) Gaussian components, so its square has variance ``2 Σλ²/(Σλ)² ≤ 2``
times its mean squared; the mean square over T trials then has a relative standard deviation
of at most ``sqrt(2/T)``, its root (the empirical RMS) ``1/sqrt(2T)``, and so has the mean of
the RMS over the grid (a mean of such, however correlated).  At T = 200 that is 5 %; the
tests allow 3.5 of them (17.5 %).
"""

from __future__ import annotations

import numpy as np
import pytest

import starcal
from starcal.core import pointing as pt
from starcal.solvers.covariance import covariance_from_jacobian
from starcal.errors import InputError
from starcal.io.labcsv import format_positions_csv, read_positions_csv
from starcal.lab import plan as pl
from starcal.experiments.pointing import lab_trials
from starcal.lab.camera_problem import CameraLabProblem
from starcal.lab.problem import LabProblem
from starcal.lab.simulate import pixels_at_angles
from starcal.model.cameras import CAMERA_MODELS
from starcal.model.parameters import DEFAULT_FREE

SIM = starcal.simulate("paper", noise_px=0.0)
TRUTH = SIM.truth.with_free(DEFAULT_FREE)
RES = SIM.sensor.resolution_px
#: The registered models other than Brown (whose lab parameters are in mm and tested above).
PIXEL_MODELS = [m for m in CAMERA_MODELS if m != "brown"]
#: Monte Carlo trials per model and the bound on predicted / empirical - 1 (module docstring).
TRIALS = 200
MC_TOL = 3.5 / np.sqrt(2 * TRIALS)


@pytest.fixture(scope="module")
def planner():
    return pl.Planner(TRUTH, SIM.sensor)


def test_position_jacobian_is_the_calibrations():
    J = pl.position_jacobian(TRUTH, SIM.data.theta1, SIM.data.theta2)  # (N, 2, P)
    _, Jk = LabProblem(SIM.data, TRUTH).residuals_and_jacobian(TRUTH.pack())  # (2N, P)
    err = np.abs(np.concatenate([J[:, 0], J[:, 1]]) - Jk) / np.abs(Jk).max(axis=0)
    assert err.max() < 1e-9


def test_prediction_is_the_pointing_map_of_the_cramer_rao_covariance():
    J = pl.position_jacobian(TRUTH, SIM.data.theta1, SIM.data.theta2)
    rel = pl.predicted_relative(J, pl.relative_operator(TRUTH, RES, 9), 0.04)
    cov = covariance_from_jacobian(np.concatenate([J[:, 0], J[:, 1]]), 0.04**2,
                                   TRUTH.free_names, [])
    m = pt.pointing_map(TRUTH.intrinsics(), cov, TRUTH.free_names, RES, n_long=9)
    np.testing.assert_allclose(rel, m.relative_arcsec.ravel(), rtol=1e-7)


def test_even_design_is_the_simulators_grid(planner):
    e = planner.even(197)
    assert np.abs(e.theta1 - SIM.data.theta1).max() < 1e-15
    assert np.abs(e.theta2 - SIM.data.theta2).max() < 1e-15
    np.testing.assert_allclose(e.targets, SIM.true_xy, atol=1e-9)
    # The research prototype's figures for this design: mean 0.2626, worst 1.082 arcsec.
    assert e.mean_arcsec == pytest.approx(0.2626, abs=1e-4)
    assert e.worst_arcsec == pytest.approx(1.0819, abs=1e-4)
    assert e.relative_arcsec.shape == (17, 17)


def test_brown_plans_are_unchanged():
    # The figures before plan took every camera model (commit 8fcae1e), to 1e-9: the even
    # grid, and the exchange (default candidates) at 30 positions.
    planner = pl.Planner(TRUTH, SIM.sensor)
    for p, want in ((planner.even(197), (14.526279473467946, 15.650562987222338,
                                         0.26259572146583976, 1.0819451034082423)),
                    (planner.optimal(30), (2.0853532471347913, 2.1957921248737304,
                                           0.4536487127719676, 1.1169576007575301))):
        got = (np.abs(p.theta1).sum(), np.abs(p.theta2).sum(), p.mean_arcsec, p.worst_arcsec)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=0)


def _model_truth(model):
    # The paper preset in the model's pixel units (its extra terms 0): the nominal values.
    return starcal.simulate("paper", camera_model=model).truth


@pytest.mark.parametrize("model", PIXEL_MODELS)
def test_a_models_jacobian_and_prediction_are_its_calibrations(model):
    truth = _model_truth(model)
    assert truth.camera_model == model and "phi1" in truth.free_names
    sim = starcal.simulate("paper", truth=truth, n_points=40)
    J = pl.position_jacobian(truth, sim.data.theta1, sim.data.theta2, sim.sensor)
    _, Jk = CameraLabProblem(sim.data, truth).residuals_and_jacobian(truth.pack())
    err = np.abs(np.concatenate([J[:, 0], J[:, 1]]) - Jk) / np.abs(Jk).max(axis=0)
    assert err.max() < 1e-9
    rel = pl.predicted_relative(J, pl.relative_operator(truth, RES, 9), 0.04)
    cov = covariance_from_jacobian(np.concatenate([J[:, 0], J[:, 1]]), 0.04**2,
                                   truth.free_names, [])
    m = pt.pointing_map(truth, cov, truth.free_names, RES, n_long=9)
    np.testing.assert_allclose(rel, m.relative_arcsec.ravel(), rtol=1e-7)


@pytest.mark.parametrize("model", PIXEL_MODELS)
def test_a_models_optimal_plan_beats_the_even_one_and_its_monte_carlo_agrees(model):
    truth = _model_truth(model)
    planner = pl.Planner(truth, SIM.sensor, candidates=(21, 21))  # a reduced size: fast
    even, opt = planner.even(30), planner.optimal(30)
    assert np.isfinite(even.mean_arcsec)
    assert opt.mean_arcsec <= even.mean_arcsec and opt.n_points == 30
    # Aimed through the model's own unprojection: its projection puts the stars on the targets.
    xy = pixels_at_angles(truth, SIM.sensor, opt.theta1, opt.theta2)
    np.testing.assert_allclose(xy, opt.targets, atol=1e-8)
    # Calibrations at the optimal positions (module docstring for the bound); the worst point
    # compared where the plan puts it (the maximum of noisy RMS would be biased upwards).
    check = lab_trials(TRIALS, seed0=0, noise_px=0.04, angles=(opt.theta1, opt.theta2),
                       truth=truth)
    emp = check.empirical_relative
    assert check.failed == 0 and check.trials == TRIALS
    assert abs(opt.mean_arcsec / emp.mean() - 1) < MC_TOL, (opt.mean_arcsec, emp.mean())
    w = np.unravel_index(np.argmax(opt.relative_arcsec), emp.shape)
    assert abs(opt.worst_arcsec / emp[w] - 1) < MC_TOL, (opt.worst_arcsec, emp[w])


def test_a_design_that_does_not_determine_the_parameters_is_infinite():
    # A 4 x 4 even grid at the nominal values (no distortion, centred) has three distinct
    # radii: f and three radial terms of brown3 cannot be told apart there.  The inverse of
    # its Jacobian's normal matrix is finite rounding; the prediction must be inf.  The
    # exchange starts from it (with the ridge) and ends at a design that determines them.
    nominal = starcal.model.parameters.Parameters.for_lab_camera("brown3", SIM.sensor)
    planner = pl.Planner(nominal, SIM.sensor, candidates=(21, 21))
    even = planner.even(16)
    assert np.isinf(even.mean_arcsec)
    opt = planner.optimal(16)
    assert np.isfinite(opt.mean_arcsec)


def _small(seed=0):
    cand = np.column_stack([g.ravel() for g in np.meshgrid(np.linspace(30, 990, 9),
                                                          np.linspace(30, 990, 9))])
    t1, t2 = starcal.lab.simulate.angles_for_pixels(TRUTH, cand)
    Jc = pl.position_jacobian(TRUTH, t1, t2)
    G = pl.relative_operator(TRUTH, RES, 5)
    start = np.random.default_rng(seed).choice(len(cand), 14, replace=False)
    return Jc, G, start


def test_woodbury_scores_equal_brute_force():
    Jc, G, start = _small()
    s = pl._scales(Jc.reshape(-1, Jc.shape[-1]))
    Js, Gs = Jc * s, G * s
    Jd = Js[start].reshape(-1, Js.shape[-1])
    C = np.linalg.inv(Jd.T @ Jd)
    B = Gs @ C
    score = pl._scores(B, np.einsum("mip,mip->m", B, Gs), Js, C)
    for k in (0, 7, 40, 80):
        Jk = np.concatenate([Jd, Js[k]])
        assert score[k] == pytest.approx(pt.angle_sigma(Gs, np.linalg.inv(Jk.T @ Jk)).mean(),
                                         rel=1e-8)


def test_exchange_improves_and_keeps_positions_distinct():
    Jc, G, start = _small()
    design, hist = pl.exchange(Jc, G, start, max_passes=10, tol=0.0)
    assert len(design) == len(start) == len(set(design.tolist()))
    assert all(b <= a * (1 + 1e-12) for a, b in zip(hist, hist[1:])) and hist[-1] < hist[0]
    # The criterion reported is that of the design returned.
    got = pl.predicted_relative(Jc[design], G, 1.0) / pt.ARCSEC_PER_RAD
    assert got.mean() == pytest.approx(hist[-1], rel=1e-9)
    with pytest.raises(ValueError, match="repeats"):
        pl.exchange(Jc, G, [0, 0, 1, 2, 3, 4, 5, 6])


def test_optimal_design_beats_the_even_one_and_the_smallest_n_is_the_smallest():
    planner = pl.Planner(TRUTH, SIM.sensor, candidates=(21, 21))  # a reduced size: fast
    even = planner.even(30)
    opt = planner.optimal(30)
    assert opt.mean_arcsec < even.mean_arcsec and opt.n_points == 30
    assert len({(a, b) for a, b in zip(opt.theta1, opt.theta2)}) == 30
    # Its angles aim where it says (at the nominal values, which are the truth here).
    xy = starcal.lab.simulate.pixels_at_angles(TRUTH, SIM.sensor, opt.theta1, opt.theta2)
    np.testing.assert_allclose(xy, opt.targets, atol=1e-8)
    # Inside the margin.
    assert (opt.targets > -0.5 + 0.02 * 1024 - 1e-9).all()
    assert (opt.targets < 1023.5 - 0.02 * 1024 + 1e-9).all()
    n, match = planner.smallest_matching(even.mean_arcsec, 30)
    assert match.n_points == n < 30 and match.mean_arcsec <= even.mean_arcsec
    assert planner.optimal(n - 1).mean_arcsec > even.mean_arcsec


def test_planner_refuses_a_bad_margin_or_noise():
    with pytest.raises(InputError, match="--margin 0.5"):
        pl.Planner(TRUTH, SIM.sensor, margin=0.5)
    with pytest.raises(InputError, match="--noise"):
        pl.Planner(TRUTH, SIM.sensor, sigma_px=0.0)


def test_positions_file_round_trip_and_its_mistakes(tmp_path, planner):
    e = planner.even(12)
    path = tmp_path / "p.csv"
    path.write_text(format_positions_csv(e.theta1, e.theta2, e.targets, ["a comment"]))
    text = path.read_text()
    assert text.startswith("# a comment\ntheta1_deg,theta2_deg,target_x_px,target_y_px\n")
    a, b = read_positions_csv(path)
    np.testing.assert_allclose(a, e.theta1, rtol=1e-15, atol=1e-17)
    np.testing.assert_allclose(b, e.theta2, rtol=1e-15, atol=1e-17)
    lines = text.splitlines()
    (tmp_path / "dup.csv").write_text("\n".join(lines + [lines[3]]) + "\n")
    with pytest.raises(InputError, match=r"dup.csv, line 15: the same turntable position as "
                       r"line 4"):
        read_positions_csv(tmp_path / "dup.csv")
    (tmp_path / "far.csv").write_text("theta1_deg,theta2_deg\n400,0\n")
    with pytest.raises(InputError, match=r"far.csv, line 2: theta1_deg = 400 is beyond"):
        read_positions_csv(tmp_path / "far.csv")
    (tmp_path / "cols.csv").write_text("theta1,theta2_deg\n1,0\n")
    with pytest.raises(InputError, match="cols.csv"):
        read_positions_csv(tmp_path / "cols.csv")
