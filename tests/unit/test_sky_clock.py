"""The clock check (starcal.sky.clock): times in local time given as UTC are found from the
refraction they move; correct times are left alone."""

from __future__ import annotations

import dataclasses
import datetime as dt

import numpy as np
import pytest

from starcal.sky import fit_sky, model_free
from starcal.sky.apparent import Site, Weather, apparent_places
from starcal.sky.clock import CLOCK_FALSE_ALARM, MAX_SHIFT_H, clock_check, judge_clock
from starcal.sky.simulate import simulate_sky

SITE = Site(52.0, 4.4, 0.0)
T0 = dt.datetime(2019, 7, 29, 20, 47, 26)


def _fit(seed: int, shift_h: float = 0.0, weather: Weather | None = None):
    """10 ground images of 20 stars (σ 0.1 px) with every time written ``shift_h`` late."""
    weather = weather or Weather.at(SITE)
    times = [(T0 + dt.timedelta(seconds=20 * k)).isoformat() for k in range(10)]
    s = simulate_sky(10, 20, 0.1, seed=seed, times_utc=times, site=SITE, weather=weather,
                     truth={"q2": 0, "p1": 0, "p2": 0})
    m = s.matches
    if shift_h:
        m = dataclasses.replace(m, time_utc=tuple(
            (dt.datetime.fromisoformat(t[:19]) + dt.timedelta(hours=shift_h)).isoformat()
            for t in m.time_utc))
    return fit_sky(apparent_places(m, SITE, weather), (1024, 768), model_free(("q1",)),
                   seed=0, loss="cauchy")


def test_the_bound_is_the_worst_case_of_a_fixed_alternative():
    from scipy.stats import norm

    chk = clock_check(_fit(1))
    # Φ̄(√c) = α / (2 MAX_SHIFT_H): c = 15.8 at α = 1e-3 over 28 shifts.
    assert chk.bound == pytest.approx(norm.isf(CLOCK_FALSE_ALARM / (2 * MAX_SHIFT_H)) ** 2)
    assert chk.bound == pytest.approx(15.77, abs=0.01)
    assert chk.shifts_h[0] == 0 and sorted(chk.shifts_h[1:]) == [
        h for h in range(-MAX_SHIFT_H, MAX_SHIFT_H + 1) if h]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_correct_times_are_the_best_fit(seed):
    fit = _fit(seed)
    chk = clock_check(fit)
    assert chk.best == 0 and chk.statistic == 0.0 and not chk.fires
    assert judge_clock(fit) is fit


@pytest.mark.parametrize("seed", [0, 1])
def test_a_clock_two_hours_ahead_is_found_and_named(seed):
    # Measured on seeds 0-9: T = 68-195 against the bound 15.8, the best shift -2 h in each.
    fit = _fit(seed, shift_h=2)
    chk = clock_check(fit)
    assert chk.best == -2 and chk.fires and chk.statistic > 3 * chk.bound
    assert chk.rms_px(-2) < chk.rms_px(0)
    judged = judge_clock(fit)
    assert not judged.success and judged.status == 7
    cause = judged.warnings[0]
    assert "look like local time, not UTC: every time 2 h earlier" in cause
    assert "a clock at UTC+2 written as UTC?" in cause and "+02:00" in cause
    assert judged.diagnosis.causes[0] == cause


def test_without_refraction_the_check_does_not_apply():
    fit = _fit(0, shift_h=2, weather=Weather(pressure_hpa=0.0))
    assert clock_check(fit) is None and judge_clock(fit) is fit
