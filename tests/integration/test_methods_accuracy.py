"""Paper preset, σ = 0.02 … 0.14 px, 30 trials each: WOA-LM reaches the least-squares optimum.

The reference optimum of each trial is scipy.optimize.least_squares started at the truth with
tight tolerances.  WOA-LM starts from nothing (uniform whales in the default box).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize as so

from starcal.lab.simulate import simulate
from starcal.metrics import statistical_floor
from starcal.model.parameters import Parameters
from starcal.lab.problem import LabProblem
from starcal.solvers import METHODS

SIGMAS = [0.02, 0.04, 0.06, 0.08, 0.10, 0.12, 0.14]
TRIALS = 30
N = 197


def _reference(problem, x_true):
    r = so.least_squares(problem.residuals, x_true,
                         jac=lambda x: problem.residuals_and_jacobian(x)[1],
                         method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return float(np.sqrt(2.0 * r.cost / problem.n_points))


def _rms(problem, res):
    return float(np.sqrt(2.0 * res.cost / problem.n_points))


@pytest.mark.slow
@pytest.mark.parametrize("sigma", SIGMAS)
def test_woa_lm_reaches_the_optimum_every_trial(sigma):
    ratios2 = []
    for trial in range(TRIALS):
        sim = simulate("paper", n_points=N, noise_px=sigma, seed=10_000 + trial)
        problem = LabProblem(sim.data, Parameters.nominal(sim.sensor))
        ref = _reference(problem, sim.truth.pack())
        res = METHODS["woa-lm"].solve(problem, None, rng=np.random.default_rng(trial))
        assert res.success, res.message
        assert abs(_rms(problem, res) - ref) <= 1e-4 * ref, (sigma, trial)
        ratios2.append((ref / statistical_floor(sigma, N, problem.n_free)) ** 2)
    # At the optimum RMS²/floor² has mean 1 and, being χ²_{2N−P}/(2N−P), standard deviation
    # sqrt(2/(2N−P)) = 0.072 per trial; the mean of 30 has 0.013: 5 of them is 0.066.
    assert abs(np.mean(ratios2) - 1.0) < 5 * np.sqrt(2.0 / (2 * N - 10) / TRIALS)


@pytest.mark.parametrize("sigma", [0.02, 0.14])
def test_rivals_show_their_weaknesses_honestly(sigma):
    # Two-step is biased (distortion absorbed in step 1): at σ = 0.02 its RMS is far above the
    # optimum (measured 2.4x); at 0.14 the noise hides most of it (measured 1.05x).  Li's bias
    # is second order in the distortion (~1e-3 px), so it sits just above the optimum.  No
    # method can beat the optimum.
    rel = {"li": [], "two-step": []}
    for trial in range(10):
        sim = simulate("paper", n_points=N, noise_px=sigma, seed=20_000 + trial)
        problem = LabProblem(sim.data, Parameters.nominal(sim.sensor))
        ref = _reference(problem, sim.truth.pack())
        x0 = problem.parameters.pack()
        for m in rel:
            r = _rms(problem, METHODS[m].solve(problem, x0))
            assert r >= ref * (1 - 1e-9)
            rel[m].append(r / ref)
    assert np.median(rel["li"]) < 1.01
    if sigma == 0.02:
        assert np.median(rel["two-step"]) > 1.5
    else:
        assert np.median(rel["two-step"]) > 1.001
