"""Apparent places: times in the matches CSV, site and weather, astropy's corrections against
ground images simulated independently (backwards through astropy's AltAz frame), the
refraction fit, offline IERS.

Statistical tests use fixed seeds; each bound is derived in a comment.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.io.matches_csv import format_matches_csv, parse_matches_csv, parse_time_utc
from starcal.sky import fit_sky, model_free
from starcal.sky.apparent import Site, Weather, apparent_place_json, apparent_places
from starcal.sky.simulate import simulate_sky

RES = (1024, 768)
FREE = model_free(["q1"])
NO_EXTRA = {"q2": 0.0, "p1": 0.0, "p2": 0.0}
T0 = "2019-07-29T20:47:26"
SITE = Site(52.0, 4.4, 0.0)


def _ground(seed, n_images=30, times=T0, site=SITE):
    """The issue's set-up: 52° N, altitudes 25–70°, standard weather, 30 images × 25 stars,
    σ = 0.1 px (simulate_sky goes backwards through astropy's AltAz frame)."""
    return simulate_sky(n_images, 25, 0.1, seed=seed, truth=NO_EXTRA, times_utc=times, site=site,
                        weather=Weather())


# -- times in the CSV -------------------------------------------------------------------------
@pytest.mark.parametrize("text, want", [
    ("2019-07-29T20:47:26", "2019-07-29T20:47:26.000000"),
    ("2019-07-29 20:47", "2019-07-29T20:47:00.000000"),
    ("2019-07-29T20:47:26.25Z", "2019-07-29T20:47:26.250000"),
    ("2019-07-29T22:47:26+02:00", "2019-07-29T20:47:26.000000"),
    ("2019-07-29T20:17:26-0030", "2019-07-29T20:47:26.000000"),
    ("2019-12-31T23:59:59.9999999", "2020-01-01T00:00:00.000000"),
])
def test_iso_times_are_read_as_utc(text, want):
    assert parse_time_utc(text, "f.csv, line 3") == want


@pytest.mark.parametrize("text, what", [
    ("yesterday", "not an ISO 8601 date and time"), ("2019-07-29", "not an ISO 8601"),
    ("2019-13-01T00:00:00", "not a real date and time"),
    ("2019-02-29T00:00", "not a real date and time"), ("2016-12-31T23:59:60", "leap second"),
    ("2019-07-29T20:47:26+25:00", "offset of 24 h"),
])
def test_malformed_times_name_the_line(text, what):
    with pytest.raises(InputError, match=f"f.csv, line 3: time_utc .*{what}"):
        parse_time_utc(text, "f.csv, line 3")


def _csv(times):
    rows = ["image,x_px,y_px,ra_deg,dec_deg,time_utc"]
    for k, t in enumerate(times):
        rows.append(f"{'a' if k < 3 else 'b'},{100 + 10 * k},{200 + 7 * k},{10 + k * 0.1},"
                    f"{20 + k * 0.1},{t}")
    return "\n".join(rows) + "\n"


def test_times_per_image_from_the_csv():
    m = parse_matches_csv(_csv([T0, T0 + "Z", T0, "2019-07-29T20:50:00", "2019-07-29T20:50",
                                "2019-07-29T20:50:00.000"]), "t.csv")
    assert m.time_utc == ("2019-07-29T20:47:26.000000", "2019-07-29T20:50:00.000000")
    back = parse_matches_csv(format_matches_csv(m), "back.csv")
    assert back.time_utc == m.time_utc


def test_times_for_some_rows_of_an_image_only_and_two_times_for_one_image():
    with pytest.raises(InputError, match=r"t.csv, line 3: no time_utc, but line 2 of the same "
                                         r"image 'a' has one"):
        parse_matches_csv(_csv([T0, "", T0, T0, T0, T0]), "t.csv")
    with pytest.raises(InputError, match=r"t.csv, line 2: image 'a' has no time_utc"):
        parse_matches_csv(_csv(["", "", "", T0, T0, T0]), "t.csv")
    with pytest.raises(InputError, match=r"t.csv, line 4: time_utc 2019-07-29T20:48:00 "
                                         r"differs from line 2's 2019-07-29T20:47:26"):
        parse_matches_csv(_csv([T0, T0, "2019-07-29T20:48:00", T0, T0, T0]), "t.csv")


# -- site and weather -------------------------------------------------------------------------
@pytest.mark.parametrize("text, what", [
    ("95,4", "latitude 95 is outside"), ("52,200", "longitude 200 is outside"),
    ("52,4,30000", "height 30000 is outside"), ("52", "expected LAT,LON"),
    ("52,east", "must be numbers"), ("nan,4", "latitude nan"),
])
def test_site_out_of_range_is_one_input_error(text, what):
    with pytest.raises(InputError, match=f"--site {text}.*{what}|--site '{text}'.*{what}"):
        Site.parse(text)


def test_weather_ranges_and_defaults():
    w = Weather.at(Site(20.0, -156.0, 4200.0))
    assert w.pressure_hpa == pytest.approx(600.5, abs=0.5)  # ISA at 4.2 km (Mauna Kea ~ 615)
    assert (w.temperature_c, w.relative_humidity, w.wavelength_um) == (10.0, 0.5, 0.55)
    for kw, opt in ((dict(pressure_hpa=-1.0), "--pressure-hpa"),
                    (dict(relative_humidity=1.5), "--humidity"),
                    (dict(temperature_c=99.0), "--temperature-c"),
                    (dict(wavelength_um=10.0), "--wavelength-um")):
        with pytest.raises(InputError, match=opt):
            Weather(**kw)
    a, b = Weather().refraction_constants_arcsec()
    assert a == pytest.approx(58.2, abs=0.1) and abs(b) < 0.1  # ERFA's refco, standard weather


def test_site_without_times_and_stars_below_the_horizon():
    sim = simulate_sky(3, 10, 0.1, seed=0)
    with pytest.raises(InputError, match="--site needs the time of each image"):
        apparent_places(sim.matches, SITE)
    m = replace(sim.matches, time_utc=(T0,) * 3)
    with pytest.raises(InputError, match="below the horizon at its image's time "
                                         "2019-07-29T20:47:26 UTC.*wrong --site"):
        apparent_places(m, Site(-80.0, 4.4))
    # Images' times come from their files: the message suggests what fits (a local clock).
    with pytest.raises(InputError, match="wrong --site .* or image times not in UTC"):
        apparent_places(m, Site(-80.0, 4.4), times_hint="image times not in UTC?")


def test_a_date_beyond_the_iers_table_warns_and_does_not_crash():
    sim = _ground(1, n_images=3, times="2031-06-01T22:00:00")
    m = apparent_places(sim.matches, SITE, Weather())
    assert m.frame == "enu" and np.isfinite(m.directions).all()
    assert any("beyond the bundled IERS table" in n for n in m.apparent.notes)
    g = apparent_places(replace(sim.matches))  # times only: annual aberration
    assert g.frame == "gcrs" and any("IERS" in n for n in g.apparent.notes)
    fit = fit_sky(m, RES, FREE, seed=0)
    assert fit.converged and apparent_place_json(fit)["notes"]


# -- ground images ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ground_fits():
    """Ten simulated ground data sets, each fitted as today (no corrections) and with the
    apparent places of its times, site and weather."""
    out = []
    for t in range(10):
        sim = _ground(100 + t)
        plain = fit_sky(sim.matches, RES, FREE, seed=t)
        corrected = fit_sky(apparent_places(sim.matches, SITE, Weather()), RES, FREE, seed=t)
        out.append((sim, plain, corrected))
    return out


def _z(fit, sim, names=("f", "u0", "v0")):
    return np.array([(fit.params[n] - sim.truth[n]) / fit.stderr[n] for n in names])


@pytest.mark.slow
def test_apparent_places_remove_the_bias_of_ground_images(ground_fits):
    """Must-show: f, u0, v0 within 3 stderr of the truth with the corrections."""
    z = np.array([_z(c, s) for s, _, c in ground_fits])  # (10, 3)
    # For correct stderr each z is N(0, 1): P(|z| > 3) = 0.27 %, so 30 values all within 3 has
    # probability 92 %; the fixed seeds give one answer, and all are within 3.
    assert np.abs(z).max() < 3.0, z
    # No bias left: the mean of 10 z has sd 0.32; 3.5 sd.
    assert np.abs(z.mean(axis=0)).max() < 1.1, z.mean(axis=0)
    for s, _, c in ground_fits:
        assert c.details.frame == "enu" and c.details.boresight_altaz is not None
        alt = np.degrees(c.details.boresight_altaz[:, 0])
        assert (alt > 24.0).all() and (alt < 71.0).all()  # the simulated 25–70°
        # ENU -> sensor, as simulated (a J2000 attitude would differ by a whole rotation); the
        # tilts trade with the principal point (±1 px = 40″), so 1e-3 rad.
        np.testing.assert_allclose(c.details.attitudes, s.attitudes, atol=1e-3)


@pytest.mark.slow
def test_without_corrections_ground_images_bias_the_focal_length(ground_fits):
    """The bias the issue saw: f about 2 px (13 stderr) short of the truth."""
    z = np.array([_z(p, s) for s, p, _ in ground_fits])
    df = np.array([p.params["f"] - s.truth["f"] for s, p, _ in ground_fits])
    assert (z[:, 0] < -6).all(), z[:, 0]
    assert -3.0 < df.mean() < -1.5, df.mean()
    # The principal point is hardly affected (refraction is nearly symmetric about the axis).
    assert np.abs(z[:, 1:]).max() < 3.5


@pytest.mark.slow
def test_refraction_fit_and_annual_aberration_on_ground_images():
    """Without site: times give the annual aberration, --refraction fit the rest."""
    zs, Rs = [], []
    for t in range(4):
        sim = _ground(200 + t)
        g = apparent_places(sim.matches)  # times only
        assert g.frame == "gcrs"
        fit = fit_sky(g, RES, FREE, seed=t, refraction="fit")
        zs.append(_z(fit, sim))
        Rs.append((fit.params["refraction"], fit.stderr["refraction"]))
        js = apparent_place_json(fit)
        assert js["refraction"] == "fit" and js["applied"] == ["annual aberration",
                                                               "light deflection", "refraction"]
        # The fitted zenith is the site's: declination = latitude (a few stderr).
        assert abs(fit.params["zenith_dec"] - 52.0) < 4 * fit.stderr["zenith_dec"] + 0.5
    assert np.abs(np.array(zs)).max() < 3.0, zs
    # ERFA's A for the standard weather is 58.2″ (its B = −0.07″ hardly matters at 25–70°):
    # each R within 3.5 of its stderr (~2.6″).
    for R, se in Rs:
        assert abs(R - 58.2) < 3.5 * se, (R, se)


def test_many_image_times_are_interpolated_to_the_exact_places(monkeypatch):
    # Above INTERPOLATE_ABOVE distinct times astropy's ErfaAstromInterpolator (300 s grid) is
    # used: the same directions to far below a milliarcsecond (5e-9 rad).
    from starcal.sky import apparent

    times = [f"2019-07-29T2{h}:{m:02d}:00" for h in (0, 1) for m in range(0, 60, 2)]
    sim = _ground(5, n_images=len(times), times=times)
    monkeypatch.setattr(apparent, "INTERPOLATE_ABOVE", 10)
    fast = apparent_places(sim.matches, SITE, Weather()).directions
    monkeypatch.setattr(apparent, "INTERPOLATE_ABOVE", 10_000)
    exact = apparent_places(sim.matches, SITE, Weather()).directions
    assert np.abs(fast - exact).max() < 5e-9
