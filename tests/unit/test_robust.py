"""Robust losses: the reformulated residuals and their exact Jacobian, outlier flags, and the
issue's criterion — one centroid 5 px off (or a hot pixel) does not spoil the calibration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from starcal import calibrate, simulate
from starcal.lab.data import LabData
from starcal.errors import InputError
from starcal.lab.problem import LabProblem
from starcal.core.robust import (DEFAULT_SCALE_SIGMAS, FALSE_ALARM_RATE, RobustProblem,
                                 flag_outliers, flag_threshold, rho, robust_sigma)
from starcal.solvers import lm
from starcal.solvers.result import SolverResult


class ToyProblem:
    """Linear residuals ``A x − b`` of N 2-vector points (component-major), weights 1."""

    def __init__(self, A, b):
        self.A, self.b = A, b
        self.n_residuals, self.n_free = A.shape
        self.weights = np.ones(self.n_residuals // 2)
        self.lower = np.full(self.n_free, -np.inf)
        self.upper = np.full(self.n_free, np.inf)

    def residuals(self, x):
        return self.A @ x - self.b

    def residuals_and_jacobian(self, x):
        return self.A @ x - self.b, self.A.copy()

    def residuals_batch(self, X):
        return np.atleast_2d(X) @ self.A.T - self.b


@pytest.mark.parametrize("loss", ["linear", "huber", "cauchy"])
def test_rho_derivative_and_objective_identity(loss):
    z = np.concatenate([[0.0, 1e-9, 1e-6, 9.9e-6, 1.01e-5], np.geomspace(1e-3, 1e4, 40)])
    r, dr = rho(loss, z)
    h = 1e-7 * np.maximum(z, 1e-3)
    num = (rho(loss, z + h)[0] - rho(loss, np.maximum(z - h, 0))[0]) / (z + h - np.maximum(z - h, 0))
    ok = np.abs(z - 1) > 1e-3  # huber's ρ' has a kink in its second derivative only
    np.testing.assert_allclose(dr[ok], num[ok], rtol=1e-5, atol=1e-9)
    # Σ|r̃|² = Σ s² ρ(z): the reformulation is exact, from tiny to huge residuals.
    rng = np.random.default_rng(1)
    n = z.size
    angle = rng.uniform(0, 2 * np.pi, n)
    s = rng.uniform(0.5, 2, n)
    res = np.concatenate([np.sqrt(z) * s * np.cos(angle), np.sqrt(z) * s * np.sin(angle)])
    rp = RobustProblem(ToyProblem(np.eye(2 * n), -res), loss, s)
    rt = rp.residuals(np.zeros(2 * n))
    np.testing.assert_allclose(rt @ rt, np.sum(s * s * r), rtol=1e-12)


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
@pytest.mark.parametrize("spread", [1e-3, 1.0, 30.0])  # z ~ 1e-6, ~1 and ~1e3
def test_robust_jacobian_matches_finite_differences(loss, spread):
    rng = np.random.default_rng(2)
    n, p = 40, 5
    A = rng.normal(size=(2 * n, p))
    b = spread * rng.normal(size=2 * n)
    rp = RobustProblem(ToyProblem(A, b), loss, 1.0)
    x = 0.1 * rng.normal(size=p)
    r, J = rp.residuals_and_jacobian(x)
    np.testing.assert_array_equal(r, rp.residuals(x))
    h = 1e-6
    num = np.column_stack([(rp.residuals(x + h * e) - rp.residuals(x - h * e)) / (2 * h)
                           for e in np.eye(p)])
    # Central differences: error O(h²·r''') plus round-off ~1e-16·|r|/h; 1e-6 relative holds
    # for these scales (residuals up to ~100).
    np.testing.assert_allclose(J, num, rtol=0, atol=1e-6 * np.abs(J).max())
    np.testing.assert_allclose(rp.residuals_batch(np.stack([x, 2 * x]))[0], r, rtol=1e-13)


def test_behind_the_sensor_stays_infinite():
    A = np.eye(4)
    b = np.array([0.0, np.inf, 0.0, 0.0])
    rp = RobustProblem(ToyProblem(A, -b), "cauchy", 1.0)
    r = rp.residuals(np.zeros(4))
    assert np.isinf(r[1]) and np.isinf(r[3]) and np.all(np.isfinite(r[[0, 2]]))
    assert not np.isfinite(rp.residuals_batch(np.zeros((2, 4)))).all()


def test_flagging_rate_on_pure_noise():
    # 100 000 Gaussian 2-vectors: the threshold makes any false flag in the whole set a 1 %
    # event, so none is expected.
    r = np.random.default_rng(3).normal(scale=0.04, size=(100_000, 2))
    f = flag_outliers(r, r)
    assert f.threshold == pytest.approx(flag_threshold(100_000)) and 5.5 < f.threshold < 6
    assert f.flagged.sum() <= 1
    assert abs(f.sigma - 0.04) < 0.04 * 0.02  # MAD over 2e5 values: relative sd ~0.0026
    r[17] = [0.3, 0.0]  # 7.5 σ
    assert flag_outliers(r, r).flagged[17]


def test_a_million_good_points_are_not_flagged():
    # A fixed 5σ rule flags about 4 of a million good points (exp(-12.5) each); the threshold
    # for N = 1e6 (6.07 σ) makes any flag a 1 % event per data set.  Of 20 sets, 3 or more
    # with a flag has binomial probability 1e-3.
    rng = np.random.default_rng(8)
    hit = 0
    for _ in range(20):
        r = rng.normal(size=(1_000_000, 2))
        hit += bool(flag_outliers(r, r).flagged.any())
    assert hit <= 2


def test_the_threshold_solves_its_equation():
    # 1 - (1 - P(t))^N = α with P(t) = (1 + t²/ν)^(-ν/2), ν = 0.3675 · 2N.
    for n in (20, 197, 10_000):
        t = flag_threshold(n)
        nu = 0.3675 * 2 * n
        p = (1 + t * t / nu) ** (-nu / 2)
        assert 1 - (1 - p) ** n == pytest.approx(FALSE_ALARM_RATE, rel=1e-9)
    assert flag_threshold(197, 0.05) < flag_threshold(197) < flag_threshold(197, 0.001)
    with pytest.raises(InputError, match="false-alarm rate"):
        flag_threshold(10, 1.5)


def test_noise_free_residuals_are_not_flagged():
    r = np.random.default_rng(4).normal(scale=1e-11, size=(197, 2))
    r[5] = [1e-9, 0]  # 100 "σ" of round-off, still far below FLAG_FLOOR_PX
    assert not flag_outliers(r, r).flagged.any()


# -- the criterion ------------------------------------------------------------------
@pytest.fixture(scope="module")
def session():
    sim = simulate("paper", n_points=197, noise_px=0.04, seed=7)
    return sim, calibrate(sim.data, "lm")


def _moved(data: LabData, k: int, dx: float, dy: float) -> LabData:
    x, y = data.x.copy(), data.y.copy()
    x[k] += dx
    y[k] += dy
    return LabData(data.theta1, data.theta2, x, y, source="moved")


def _shift(a, b):
    # Largest |parameter change| in units of the clean fit's stderr.
    return max(abs(a.params[n] - b.params[n]) / b.stderr[n] for n in b.free_names)


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
@pytest.mark.parametrize("k, dx, dy", [(60, 5.0, 0.0), (0, 0.0, -5.0), (150, 3.5, 3.5)])
def test_one_bad_centroid_does_not_spoil_the_fit(session, loss, k, dx, dy):
    sim, clean = session
    bad = _moved(sim.data, k, dx, dy)
    robust = calibrate(bad, "lm", loss=loss)
    plain = calibrate(bad, "lm")
    ls_shift, rb_shift = _shift(plain, clean), _shift(robust, clean)
    print(f"{loss}, point {k} moved ({dx}, {dy}) px: least squares moves the parameters by up "
          f"to {ls_shift:.2f} stderr, the {loss} fit by {rb_shift:.3f}")
    assert robust.success
    assert rb_shift < 2.0  # the criterion
    assert ls_shift > 2.0  # the contrast: the bad point does matter to least squares
    assert np.flatnonzero(robust.flagged).tolist() == [k]
    # Least squares flags the bad point too, but (a corner point has high leverage) it can drag
    # its neighbours beyond 5σ as well: only the robust fit's flags are exact.
    assert plain.flagged[k]
    assert robust.outliers[0].index == k and robust.outliers[0].residual_px > 4.0
    assert any("robust loss" in w for w in plain.warnings)
    # The inlier-based noise estimate is not inflated by the outlier (clean: ~0.04 px;
    # the two fits see the same 196 good points, so they agree to a few percent).
    assert abs(robust.sigma_px / clean.sigma_px - 1) < 0.05


def test_hot_pixel_far_away(session):
    # A hot pixel: the centroid is somewhere else on the detector entirely.
    sim, clean = session
    k = 100
    bad = _moved(sim.data, k, 700.0 - sim.data.x[k], 150.0 - sim.data.y[k])
    robust = calibrate(bad, "lm", loss="cauchy")
    assert robust.success and _shift(robust, clean) < 2.0
    assert np.flatnonzero(robust.flagged).tolist() == [k]


def test_robust_fit_of_clean_data_stays_close_to_least_squares(session):
    # At their default scales both losses keep ~95 % efficiency, so the robust and the
    # least-squares estimates differ by about sqrt(1/0.95 − 1) ≈ 0.23 stderr (sd); 1 stderr is
    # over 4 sd even for the largest of the 10.  Nothing is flagged (expected false flags
    # 197 · 3.7e-6 ≈ 7e-4).
    sim, clean = session
    for loss in ("huber", "cauchy"):
        r = calibrate(sim.data, "lm", loss=loss)
        assert _shift(r, clean) < 1.0 and not r.flagged.any()
        assert r.loss == loss
        # The scale is DEFAULT_SCALE_SIGMAS robust σ of the least-squares residuals.
        assert r.loss_scale == pytest.approx(DEFAULT_SCALE_SIGMAS[loss] * clean.robust_sigma_px)


def test_any_solver_reaches_the_same_robust_optimum(session):
    # scipy's trust-region least squares on the same RobustProblem finds LM's robust optimum:
    # the robust loss lives in the problem, not in a solver.
    sim, clean = session
    bad = _moved(sim.data, 60, 5.0, 0.0)
    base = LabProblem(bad, clean.parameters)
    rp = RobustProblem(base, "huber", 0.08 * base.weights)
    x0 = clean.x
    a = lm.solve(rp, x0)
    b = least_squares(rp.residuals, x0, jac=lambda x: rp.residuals_and_jacobian(x)[1],
                      x_scale="jac", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    se = np.array([clean.stderr[n] for n in clean.free_names])
    assert np.max(np.abs(a.x - b.x) / se) < 1e-3
    assert isinstance(a, SolverResult)


def test_bad_loss_arguments(session):
    sim, _ = session
    with pytest.raises(InputError, match="unknown loss 'l2'"):
        calibrate(sim.data, loss="l2")
    with pytest.raises(InputError, match="loss scale"):
        calibrate(sim.data, loss="huber", loss_scale=-1.0)
    assert robust_sigma(np.zeros((0, 2))) != robust_sigma(np.zeros((0, 2)))  # NaN when empty
