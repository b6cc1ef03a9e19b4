"""The outlier flags' false-alarm rate over whole data sets, measured on pure Gaussian noise."""

from __future__ import annotations

import math

import pytest

from starcal import calibrate
from starcal.core.robust import FALSE_ALARM_RATE
from starcal.lab.simulate import simulate
from starcal.model.parameters import Parameters

N_SETS = 1000


@pytest.mark.slow
@pytest.mark.parametrize("n_points", [197])
def test_chance_of_any_false_flag_is_the_stated_rate(n_points):
    # 1000 clean lab data sets, each fitted by the front door (LM from the truth, to spend the
    # time on the statistics): the count of sets with any flagged position is binomial with
    # p = FALSE_ALARM_RATE, mean 10 and sd 3.15.  Bound: 3 sd either way.  (With few points
    # per parameter the rule is conservative: the fit pulls the high-leverage residuals in;
    # measured 0.66 % ± 0.11 % at N = 60 over 5000 sets; 1.3 % ± 0.3 % at N = 1000.)
    flagged = 0
    for s in range(N_SETS):
        sim = simulate("paper", n_points=n_points, noise_px=0.04, seed=20_000 + s)
        start = sim.truth.with_free(Parameters.nominal(sim.sensor).free_names)
        flagged += bool(calibrate(sim.data, "lm", sensor=sim.sensor, parameters=start).outliers)
    mean = N_SETS * FALSE_ALARM_RATE
    sd = math.sqrt(N_SETS * FALSE_ALARM_RATE * (1 - FALSE_ALARM_RATE))
    print(f"N = {n_points}: {flagged} of {N_SETS} data sets with a false flag "
          f"(expected {mean:.0f} ± {sd:.1f})")
    assert abs(flagged - mean) <= 3 * sd
