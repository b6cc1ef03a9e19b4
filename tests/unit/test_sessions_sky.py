"""Night-sky sessions (starcal.sessions.sky_problem, sky_fit): one camera on several nights,
its focal length linear in temperature.

Statistics of the bounds: over 20 simulated sets each error / stderr is about N(0, 1), so the
z-RMS has standard deviation 1 / √40 = 0.16; 0.55 – 1.5 is about ±3 of them.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from starcal.calibration import Calibration
from starcal.errors import InputError
from starcal.sessions.sky_fit import calibrate_sky_sessions
from starcal.sessions.sky_problem import SkySession, SkySessionsProblem
from starcal.sky.fit import model_free
from starcal.sky.simulate import simulate_sky

RES = (1024, 768)
TEMPS = [-10, 0, 10, 20, 30]
FREE = model_free(["q1", "q2", "p1", "p2"])


def _nights(seed, slope_ppm=185.0, images=8, stars=20):
    base = simulate_sky(1, 8, 0.0, seed=0).truth
    f0 = base["f"]
    slope = f0 * slope_ppm * 1e-6
    out = []
    for k, T in enumerate(TEMPS):
        tr = base.as_dict()
        tr["f"] = f0 + slope * (T - 10)
        sim = simulate_sky(images, stars, 0.1, truth=tr, seed=1000 * seed + k)
        out.append(SkySession(f"night{k + 1}", sim.matches, T))
    return out, f0, slope


def test_jacobian_against_central_differences():
    nights, _, _ = _nights(0, images=3, stars=12)
    fit = calibrate_sky_sessions(nights, RES, FREE, thermal={"f": 1}, seed=1)
    from starcal.sky.init import sky_parameters

    p = SkySessionsProblem(nights, sky_parameters(RES, fit.params["f"], free=FREE),
                           fit.details.attitudes, sensor=fit.sensor, thermal={"f": 1})
    x = p.x0() + 1e-3 * np.random.default_rng(1).standard_normal(p.n_free) * 1e-3
    _, J = p.residuals_and_jacobian(x)
    for j in range(p.n_free):
        h = 1e-6 * max(1.0, abs(x[j])) if j < p.n_shared else 1e-7
        if p.free_names[j].startswith("q") or p.free_names[j].startswith("p"):
            h = 1e-6 * p.scales[j]
        e = np.zeros(p.n_free)
        e[j] = h
        num = (p.residuals(x + e) - p.residuals(x - e)) / (2 * h)
        # The distortion columns' differences lose digits to rounding (q1 ~ 1e-9 px^-2).
        tol = 3e-3 if p.free_names[j][0] in "qp" else 1e-5
        err = np.abs(J[:, j] - num).max() / np.abs(num).max()
        assert err < tol, (p.free_names[j], err)


def test_the_slope_and_its_stderr_over_20_sets():
    zf, zs = [], []
    for rep in range(20):
        nights, f0, slope = _nights(rep)
        r = calibrate_sky_sessions(nights, RES, FREE, thermal={"f": 1}, seed=1)
        zf.append((r.params["f"] - f0) / r.stderr["f"])
        zs.append((r.params["f_dT1"] - slope) / r.stderr["f_dT1"])
    for z in (zf, zs):  # measured (30 sets): 1.01 and 0.98
        zrms = math.sqrt(np.mean(np.square(z)))
        assert 0.55 < zrms < 1.5, zrms


def test_the_file_and_the_summary_say_the_sessions():
    nights, _, slope = _nights(3)
    r = calibrate_sky_sessions(nights, RES, FREE, thermal={"f": 1}, seed=1)
    assert "200 stars" not in r.summary() and "in 40 images of 5 sessions" in r.summary()
    px_arcsec = 206264.8 / r.params["f"]
    assert r.rms_arcsec == pytest.approx(r.rms_px * px_arcsec, rel=0.05)
    d = json.loads(Calibration.from_result(r).to_json())
    assert len(d["attitudes"]) == 40 and d["attitudes"][0]["image"].startswith("night1/")
    assert [s["n_images"] for s in d["sessions"]] == [8] * 5
    assert d["thermal"]["coefficients"]["f"] == [r.params["f_dT1"]]
    assert d["fit"]["n_sessions"] == 5 and d["fit"]["n_images"] == 40


def test_sky_sessions_refuse_what_they_cannot_carry():
    nights, _, _ = _nights(0, images=3, stars=12)
    with pytest.raises(InputError, match="not a free intrinsic"):
        calibrate_sky_sessions(nights, RES, FREE, thermal={"k1": 1})
    bare = [SkySession(n.name, n.matches, None if k == 2 else n.temperature_c)
            for k, n in enumerate(nights)]
    with pytest.raises(InputError, match="session night3: no temperature"):
        calibrate_sky_sessions(bare, RES, FREE, thermal={"f": 1})
    with pytest.raises(InputError, match="two sessions are named"):
        calibrate_sky_sessions([nights[0], nights[0]], RES, FREE)
    with pytest.raises(InputError, match="cannot fit the sky"):
        calibrate_sky_sessions(nights, RES, FREE, method="li")


def test_the_held_out_nights_choose_how_each_intrinsic_varies():
    # f moves 185 ppm/°C: linear; q1 does not: shared.  A shared f that the nights contradict
    # is not believable, so the line wins whatever its held-out error.
    from starcal.sessions.sky_fit import select_sky_declarations, sky_held_out_errors

    nights, _, _ = _nights(5, images=8, stars=25)
    sel = select_sky_declarations(nights, RES, ["f", "q1"], FREE, seed=1)
    assert dict(sel.chosen) == {"f": "linear", "q1": "shared"}
    rows = {(r["parameter"], r["option"]): r for r in sel.rows()}
    assert rows["f", "linear"]["held_out_rms_px"] < 0.15  # σ √2 = 0.141 px
    # A held-out night is predicted near its own noise: only its attitudes are fitted.
    fit = sel.best.fit
    e2 = sky_held_out_errors(nights, fit, RES, FREE, seed=1)
    assert np.isfinite(e2).all() and math.sqrt(np.mean(e2)) < 1.05 * fit.rms_px


def test_nights_with_times_and_a_site_start_in_their_own_frames():
    # Each night's apparent places (ENU at its times): the start is each night's own, so the
    # joint fit converges as one night's does.
    from starcal.sky.apparent import Site
    from starcal.workflows.sky import calibrate_sky_sessions as workflow

    site = Site(40.0, -3.0, 0.0)
    nights = []
    for k, t in enumerate(["2023-03-01T22:00:00", "2023-03-02T22:00:00"]):
        sim = simulate_sky(6, 25, 0.1, seed=40 + k, times_utc=t, site=site)
        nights.append(SkySession(f"night{k + 1}", sim.matches, None))
    out = workflow(nights, RES, terms="full", site=site, seed=1)
    assert out.result.converged and out.result.details.sky.frame == "enu"
    assert out.result.rms_px < 0.16
