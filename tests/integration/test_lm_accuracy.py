"""LM reaches the least-squares optimum and the statistical floor; its stderr are honest.

Paper preset, σ = 0.02, 0.04 and 0.14 px, 30 seeded trials each (issue 2).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from starcal.lab.fit import calibrate
from starcal.lab.simulate import simulate
from starcal.metrics import statistical_floor
from starcal.model.parameters import Parameters
from starcal.lab.problem import LabProblem

SIGMAS = (0.02, 0.04, 0.14)
TRIALS = 30


def reference_optimum(sim) -> tuple[float, np.ndarray]:
    """RMS and free vector at the least-squares optimum: scipy's trust-region solver started at
    the truth."""
    params = sim.truth.with_free(Parameters.nominal(sim.sensor).free_names)
    pb = LabProblem(sim.data, params)
    sol = least_squares(pb.residuals, params.pack(), jac=lambda x: pb.residuals_and_jacobian(x)[1],
                        method="trf", x_scale="jac", ftol=1e-15, xtol=1e-15, gtol=1e-15,
                        max_nfev=1000)
    return float(np.sqrt(np.mean(np.sum(pb.pixel_residuals(sol.x) ** 2, axis=1)))), sol.x


@pytest.fixture(scope="module")
def trials():
    out = {}
    for sigma in SIGMAS:
        rows = []
        for t in range(TRIALS):
            sim = simulate("paper", noise_px=sigma, seed=1000 * int(sigma * 100) + t)
            res = calibrate(sim.data, "lm", sensor=sim.sensor)
            rows.append((sim, res, reference_optimum(sim)))
        out[sigma] = rows
    return out


@pytest.mark.parametrize("sigma", SIGMAS)
def test_every_trial_converges_to_the_optimum(trials, sigma):
    for sim, res, (best, x_best) in trials[sigma]:
        assert res.success, res.message
        # Same optimum as scipy started at the truth, to 1e-4 relative (issue 2) ...
        assert abs(res.rms - best) <= 1e-4 * best
        # ... and, more tellingly (RMS is quadratic near the optimum, so 1e-4 of RMS would
        # allow parameters 0.3 stderr short), the same parameters to 1e-3 stderr.
        se = np.array([res.stderr[n] for n in res.free_names])
        assert np.max(np.abs(res.x - x_best) / se) <= 1e-3


@pytest.mark.parametrize("sigma", SIGMAS)
def test_mean_rms_at_the_floor(trials, sigma):
    # RMS² N/σ² ~ χ²(2N − P) at the optimum, so one trial's RMS has relative sd
    # 1/sqrt(2(2N − P)) = 3.6 % and the mean of 30 has 0.66 %: the 2 % bound is 3 sd.
    rows = trials[sigma]
    n, p = rows[0][1].n_points, rows[0][1].n_free
    floor = statistical_floor(sigma, n, p)
    mean = np.mean([res.rms for _, res, _ in rows])
    assert abs(mean / floor - 1) < 0.02, (mean, floor)


def test_stderr_are_honest(trials):
    # Issue 2: at least 97 % of (trial, parameter) pairs within 3 stderr of the truth
    # (Gaussian: 99.73 %).  That alone would pass stderr that are too large, so the other side
    # is tested too.  z = error / stderr should be N(0, 1): over 900 pairs, of which about 630
    # are independent (u0~φ2 and v0~φ1 are correlated to |ρ| ≈ 1), the fraction with |z| <= 1
    # has sd sqrt(0.683·0.317/630) = 1.9 %, so 68.3 % ± 6 % is > 3 sd; mean z² has sd
    # sqrt(2/630) = 0.056, so 1 ± 0.25 is > 4 sd.  Stderr 5× too large would give mean z² 0.04.
    z = []
    for rows in trials.values():
        for sim, res, _ in rows:
            z += [(res.params[n] - sim.truth[n]) / se for n, se in res.stderr.items()]
    z = np.abs(np.array(z))
    assert np.mean(z <= 3) >= 0.97
    assert abs(np.mean(z <= 1) - 0.683) <= 0.06, np.mean(z <= 1)
    assert abs(np.mean(z**2) - 1) <= 0.25, np.mean(z**2)
