"""Sessions (starcal.sessions): one camera from several turntable sessions, remounted each
time, with parameters shared, per session or linear in temperature.

Statistics of the bounds.  Over 100 simulated sets each error / stderr is about N(0, 1), so
z-RMS² is χ²_100 / 100: z-RMS has standard deviation 1 / √200 = 0.071, and 0.8 – 1.25 is about
±3 of them.  A session's RMS over the floor has relative standard deviation 1 / √(2ν) with
ν = 2n − 3 held-out degrees of freedom (only its mounting fitted).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from starcal.calibration import Calibration
from starcal.errors import InputError
from starcal.lab.fit import calibrate
from starcal.lab.simulate import PRESETS, simulate
from starcal.sessions import (Session, SessionsData, SessionsProblem, calibrate_sessions,
                              camera_at, leave_one_session_out)
from starcal.sessions.simulate import simulate_sessions

F0 = PRESETS["paper"][1]["f"]
#: MESSENGER's MDIS: 18.5 ppm/°C of f; and 0.01 px/°C of u0.
SLOPES = {"f": F0 * 18.5e-6, "u0": 0.01}
TEMPS = [-20, 0, 20, 40, 60]
SIGMA = 0.04


@pytest.fixture(scope="module")
def five():
    sim = simulate_sessions(TEMPS, slopes=SLOPES, noise_px=SIGMA, seed=1)
    fit = calibrate_sessions(sim.data, "lm", sensor=sim.sessions[0].sensor,
                             thermal={"f": 1, "u0": 1}, noise_px=SIGMA, seed=1)
    return sim, fit


def test_jacobian_against_central_differences(five):
    sim, fit = five
    p = SessionsProblem(sim.data, fit.parameters.with_free(
        ("f", "u0", "v0", "q1", "q2", "p1", "p2", "phi1", "phi2", "phi3")),
        thermal={"f": 1, "u0": 1}, per_session=("v0",), sensor=sim.sessions[0].sensor)
    x = p.x0() + 1e-4 * p.scales * np.random.default_rng(0).standard_normal(p.n_free)
    _, J = p.residuals_and_jacobian(x)
    for j in range(p.n_free):
        h = 1e-6 * p.scales[j]
        e = np.zeros(p.n_free)
        e[j] = h
        num = (p.residuals(x + e) - p.residuals(x - e)) / (2 * h)
        assert np.allclose(J[:, j], num, rtol=1e-5, atol=1e-6 * np.abs(num).max()), \
            p.free_names[j]


def test_one_session_is_the_lab_calibration():
    sim = simulate("paper", n_points=80, noise_px=SIGMA, seed=3)
    one = calibrate(sim.data, "lm", sensor=sim.sensor, seed=1)
    ses = calibrate_sessions(SessionsData((Session("only", sim.data),)), "lm",
                             sensor=sim.sensor, seed=1)
    for n in ("f", "u0", "v0", "q1", "q2", "p1", "p2"):
        assert ses.params[n] == pytest.approx(one.params[n], rel=1e-7, abs=1e-12)
        assert ses.stderr[n] == pytest.approx(one.stderr[n], rel=1e-5)
    assert ses.rms_px == pytest.approx(one.rms_px, rel=1e-9)
    assert ses.details.blocks[0] == pytest.approx(
        [one.params[n] for n in ("phi1", "phi2", "phi3")], rel=1e-6, abs=1e-10)


def test_five_sessions_find_both_slopes(five):
    sim, fit = five
    assert fit.success and fit.kind == "sessions"
    assert fit.details.reference_temperature_c == pytest.approx(20.0)
    for n in ("f", "u0"):
        z = (fit.params[f"{n}_dT1"] - SLOPES[n]) / fit.stderr[f"{n}_dT1"]
        assert abs(z) < 3, (n, z)
    # f's slope is 18.5 ppm/°C ± 0.2: measured to 1 %; u0's (0.01 px/°C) only to ±0.0095.
    assert fit.stderr["f_dT1"] / SLOPES["f"] < 0.02
    # At a temperature the camera is p(T0) + c (T − T0).
    at = camera_at(fit, 60.0)
    assert at["f"] == pytest.approx(fit.params["f"] + 40 * fit.params["f_dT1"])
    with pytest.raises(InputError, match="reference 20.00 deg C"):
        camera_at(fit, None)


def test_stderr_are_right_over_100_sets():
    z = {n: [] for n in ("f_dT1", "u0_dT1", "f", "q1")}
    for seed in range(100):
        sim = simulate_sessions(TEMPS, slopes=SLOPES, noise_px=SIGMA, n_points=60, seed=seed)
        r = calibrate_sessions(sim.data, "lm", sensor=sim.sessions[0].sensor,
                               thermal={"f": 1, "u0": 1}, seed=1)
        for n in z:
            true = SLOPES[n[:-4]] if n.endswith("_dT1") else sim.truth[n]
            z[n].append((r.params[n] - true) / r.stderr[n])
    for n, v in z.items():  # measured: 0.92, 1.02, 0.90, 0.96
        zrms = math.sqrt(np.mean(np.square(v)))
        assert 0.8 < zrms < 1.25, (n, zrms)


def test_the_shared_distortion_is_sqrt5_better_than_one_session():
    ratios = []
    for seed in range(10):
        sim = simulate_sessions(TEMPS, slopes=SLOPES, noise_px=SIGMA, n_points=60, seed=seed)
        r = calibrate_sessions(sim.data, "lm", sensor=sim.sessions[0].sensor,
                               thermal={"f": 1, "u0": 1}, seed=1)
        one = calibrate(sim.data.sessions[2].data, "lm", sensor=sim.sessions[0].sensor, seed=1)
        ratios.append(one.stderr["q1"] / r.stderr["q1"])
    # √5 = 2.236; each ratio scatters by the two residual scales' (dof 109 and 575): 7.4 %,
    # the mean of 10 by 2.3 %: 3 of those is ±0.16.  Measured 2.218.
    assert abs(np.mean(ratios) - math.sqrt(5)) < 0.16


def test_the_held_out_session_is_predicted_at_the_noise_floor(five):
    sim, fit = five
    held = leave_one_session_out(sim.data, fit, sensor=sim.sessions[0].sensor, seed=1)
    n = np.diff(sim.data.offsets)
    floor = SIGMA * np.sqrt(2 * (2 * n - 3) / (2 * n))
    ratio = held / floor
    # Each held-out RMS / floor scatters by 1 / √(2ν) = 3.6 % (ν = 391), the mean of 5 by 1.6 %;
    # the camera's own error from the other sessions adds about 1 % (measured mean 0.99).
    assert np.all(np.isfinite(held))
    assert abs(np.mean(ratio) - 1) < 3 * 0.016 + 0.01, ratio


def test_sessions_write_their_blocks(five, tmp_path):
    sim, fit = five
    d = json.loads(Calibration.from_result(fit).to_json())
    assert d["fit"]["kind"] == "sessions" and d["fit"]["n_sessions"] == 5
    assert [s["temperature_c"] for s in d["sessions"]] == TEMPS
    assert set(d["sessions"][0]["parameters"]) == {"phi1", "phi2", "phi3"}
    th = d["thermal"]
    assert th["reference_temperature_c"] == 20.0
    assert th["coefficients"]["f"] == [fit.params["f_dT1"]]
    assert th["units"]["f"] == ["mm/degC"] and th["units"]["u0"] == ["px/degC"]
    assert "phi1" not in d["parameters"]  # each session's mounting is in its block
    from starcal.reports.calibration import render_html

    html = render_html(fit, {"residuals": "data:,", "distortion": "data:,"}, title="t")
    assert 'id="sessions"' in html and "Thermal model" in html
    assert "985 positions in 5 sessions" in fit.summary()


@pytest.mark.parametrize("kwargs, words", [
    ({"thermal": {"phi1": 1}}, "the installation angles are per session already"),
    ({"thermal": {"Dx": 1}}, "not a free camera parameter"),
    ({"thermal": {"f": 1}, "per_session": ("f",)}, "both --thermal and --per-session"),
    ({"thermal": {"f": 0}}, "degree must be a whole number >= 1"),
    ({"thermal": {"f": 5}}, "needs sessions at 6 or more temperatures"),
])
def test_declarations_the_data_cannot_carry_are_refused(five, kwargs, words):
    sim, _ = five
    with pytest.raises(InputError, match=words):
        calibrate_sessions(sim.data, "lm", sensor=sim.sessions[0].sensor, **kwargs)


def test_a_thermal_fit_needs_every_temperature_and_li_is_one_session(five):
    sim, _ = five
    s = list(sim.data.sessions)
    s[3] = Session(s[3].name, s[3].data, None)
    with pytest.raises(InputError, match="session session4: no temperature"):
        calibrate_sessions(SessionsData(tuple(s)), "lm", sensor=sim.sessions[0].sensor,
                           thermal={"f": 1})
    with pytest.raises(InputError, match="method li fits one session"):
        calibrate_sessions(sim.data, "li", sensor=sim.sessions[0].sensor)
    with pytest.raises(InputError, match="two sessions are named"):
        SessionsData((s[0], s[0]))


def test_the_held_out_sessions_choose_how_each_parameter_varies(five):
    # f moves 18.5 ppm/°C (0.026 px/°C at the corner): linear; q1 does not move: shared; u0's
    # 0.01 px/°C is below what five sessions resolve (its slope's stderr is 0.0095 px/°C), so
    # shared predicts as well.  A per-session option predicts a held-out session by the
    # others' mean, so it never beats the line a temperature explains.
    from starcal.sessions.select import select_declarations

    sim, _ = five
    sel = select_declarations(sim.data, ["f", "u0", "q1"], sensor=sim.sessions[0].sensor,
                              seed=1)
    assert dict(sel.chosen) == {"f": "linear", "u0": "shared", "q1": "shared"}
    assert dict(sel.thermal) == {"f": 1} and sel.per_session == ()
    rows = {(r["parameter"], r["option"]): r for r in sel.rows()}
    # Shared f misses the held-out sessions by the slope times 40 °C: about 5 times the floor.
    assert rows["f", "shared"]["held_out_rms_px"] > 4 * rows["f", "linear"]["held_out_rms_px"]
    assert "<- chosen" in sel.table()
    with pytest.raises(InputError, match="declared .* and to be chosen"):
        select_declarations(sim.data, ["f"], thermal={"f": 1}, sensor=sim.sessions[0].sensor)


def test_the_thermal_curve_is_the_polynomial_with_its_stderr(five):
    from starcal.sessions.details import thermal_curve

    _, fit = five
    tg, pg, sg = thermal_curve(fit, "f")
    assert tg[0] == -20 and tg[-1] == 60
    np.testing.assert_allclose(pg, fit.params["f"] + (tg - 20) * fit.params["f_dT1"])
    # At T0 the band is p(T0)'s stderr; it widens away from T0.
    i0 = np.argmin(abs(tg - 20))
    assert sg[i0] == pytest.approx(fit.stderr["f"], rel=0.02)
    assert sg[0] > sg[i0] and sg[-1] > sg[i0]


def test_each_session_measures_its_angles_through_its_own_camera(five):
    # At 60 °C f is 0.026 mm longer than at T0: through T0's camera every corner star would be
    # 8 arcsec off; through its own session's the angle is the pixel residual's.
    _, fit = five
    px_arcsec = fit.sensor.pixel_size_mm[0] / fit.params["f"] * 206264.8
    assert fit.rms_arcsec == pytest.approx(fit.rms_px * px_arcsec, rel=0.05)


def test_sessions_with_the_mounting_fixed_share_everything(five):
    # --free without the installation angles: nothing per session, no blocks; the fit is the
    # dense one and each session keeps its start mounting.
    sim, _ = five
    r = calibrate_sessions(sim.data, "lm", sensor=sim.sessions[0].sensor,
                           free=("f", "u0", "v0"), seed=1)
    assert r.converged and r.details.block_names == ()
    assert set(r.free_names) == {"f", "u0", "v0"} and np.isfinite(r.stderr["f"])


def test_held_out_sessions_take_the_fits_loss(five):
    sim, fit = five
    held = leave_one_session_out(sim.data, fit, sensor=sim.sessions[0].sensor, seed=1,
                                 loss="huber")
    assert np.all(np.isfinite(held)) and np.all(held < 0.07)
