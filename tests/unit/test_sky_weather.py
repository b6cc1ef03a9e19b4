"""The weather check (starcal.sky.weather): the refraction the stars show against the one the
site's weather applied."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from starcal.sky import fit_sky, model_free
from starcal.sky.apparent import Site, Weather, apparent_places
from starcal.sky.simulate import simulate_sky
from starcal.sky.weather import judge_weather, refraction_check

SITE = Site(52.0, 4.4, 0.0)
T0 = dt.datetime(2019, 7, 29, 20, 47, 26)
RES = (1024, 768)


def _matches(seed: int):
    """10 ground images of 20 stars (σ 0.1 px, q1 lens) taken at sea level."""
    times = [(T0 + dt.timedelta(seconds=20 * k)).isoformat() for k in range(10)]
    return simulate_sky(10, 20, 0.1, seed=seed, times_utc=times, site=SITE,
                        weather=Weather.at(SITE), truth={"q2": 0, "p1": 0, "p2": 0}).matches


def _fit(matches, site: Site, pressure_hpa: float | None = None):
    m = apparent_places(matches, site, Weather.at(site, pressure_hpa))
    return fit_sky(m, RES, model_free(("q1",)), seed=0, loss="cauchy")


def test_with_the_right_weather_the_residual_refraction_is_noise():
    # z = ΔR / se over 12 fixed seeds: each within the two-sided 1e-3 bound, their mean within
    # its 1e-3 bound (3.29 / sqrt(12)) and their variance within χ²(11)'s 1e-3 quantiles.
    z = np.array([refraction_check(_fit(_matches(s), SITE), RES).z for s in range(12)])
    assert np.all(np.abs(z) < 3.29), z
    assert abs(z.mean()) < 3.29 / np.sqrt(12), z
    assert 1.83 / 11 < z.var(ddof=1) < 31.3 / 11, z


def test_a_height_of_3000_m_for_sea_level_is_named():
    # Seed 0: the weather of 3000 m applies 40.3 arcsec, the stars show 58 (z = 7.5).
    fit = _fit(_matches(0), Site(52.0, 4.4, 3000.0))
    chk = refraction_check(fit, RES)
    assert chk.applied_arcsec == pytest.approx(40.26, abs=0.01)
    assert chk.fires and chk.z > 5
    assert abs(chk.applied_arcsec + chk.delta_arcsec - 58.2) < 3 * chk.stderr_arcsec
    judged = judge_weather(fit, RES)
    assert judged.success == fit.success  # a warning, not a failure
    text = judged.warnings[-1]
    assert text.startswith("the stars show more refraction than the weather applied")
    assert "is the site's height 3000 m right" in text and "--pressure-hpa" in text


def test_a_stated_pressure_is_named_instead_of_the_height():
    fit = _fit(_matches(0), SITE, pressure_hpa=700.0)
    text = judge_weather(fit, RES).warnings[-1]
    assert "are --pressure-hpa and --temperature-c the night's" in text
    assert "height" not in text


def test_without_refraction_applied_there_is_nothing_to_check():
    fit = _fit(_matches(0), SITE, pressure_hpa=0.0)
    assert refraction_check(fit, RES) is None and judge_weather(fit, RES) is fit
