"""Monte Carlo: the pointing-uncertainty maps a calibration reports are the errors it makes.

Each trial simulates a session (fixed seeds), calibrates it with LM from the truth and
compares, at every node of the stored 17-node grid, the RMS over the trials of the actual
angle error (absolute, and after the best-aligning rotation) with the root of the mean of the
variances the trials' own covariances predict (starcal.experiments.pointing).

Bounds: the issue's, median over the grid within 0.9-1.1 and every point within 0.8-1.25.
Why they are safe but not slack: at one point the squared error is (to first order) a
weighted χ² of k ∈ [1, 2] degrees of freedom (two tangential components), so the RMS over T
trials has a relative standard error of 1 / sqrt(2 k T) <= 1 / sqrt(2 T): 0.022 at T = 1000,
0.032 at T = 500.  0.9-1.1 is then >= 3 standard errors away, 0.8-1.25 >= 6; the grid points
share their noise (the maps are smooth), so the minimum over the grid is not much lower than
one point.  A wrong map fails them by far: conditioning on the installation angles instead of
marginalising shrinks the lab's absolute map by a factor of more than 10 (tested in
tests/unit/test_pointing.py), a forgotten alignment inflates the relative map 100-fold.
"""

from __future__ import annotations

import numpy as np
import pytest

from starcal.experiments.pointing import lab_trials, sky_trials


def _within_bounds(check) -> None:
    for which in ("absolute", "relative"):
        r = check.ratio(which)
        assert 0.9 <= np.median(r) <= 1.1, (which, check.summary())
        assert 0.8 <= r.min() and r.max() <= 1.25, (which, check.summary())


@pytest.mark.slow
def test_lab_maps_predict_the_errors_of_1000_paper_calibrations():
    # The paper's sensor, σ 0.04 px, 197 positions, seeds 0-999 (5 s).
    check = lab_trials(1000, seed0=0, noise_px=0.04)
    print(check.summary())
    assert check.trials == 1000 and check.failed == 0
    _within_bounds(check)
    # The figures: ~120-135 arcsec absolute everywhere, 0.15-1.1 arcsec between stars
    # (measured here: 131.1-131.5 empirical, 0.146-1.06).
    assert 120 < check.empirical_absolute.min() and check.empirical_absolute.max() < 140
    assert 0.1 < check.empirical_relative.min() and check.empirical_relative.max() < 1.2


@pytest.mark.slow
def test_sky_maps_predict_the_errors_of_500_simulated_night_sky_calibrations():
    # Like the real tetra3 matches: 5 images x 24 stars, σ 0.15 px, model f, u0, v0, q1 (the
    # one chosen on the real data; the truth has no other terms), seeds 0-499 (4 s).
    check = sky_trials(500, seed0=0, noise_px=0.15)
    print(check.summary())
    assert check.trials == 500 and check.failed == 0
    _within_bounds(check)
    # Measured: absolute 202-205 arcsec, relative 0.70-3.6 arcsec.
    assert check.empirical_absolute.min() > 20 * check.empirical_relative.max()
