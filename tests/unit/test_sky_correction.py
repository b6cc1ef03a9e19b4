"""A correction on top of a night-sky calibration (starcal.sky.correction)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from starcal.cli import main
from starcal.core.correction import parse_correction
from starcal.errors import InputError
from starcal.io.matches_csv import format_matches_csv
from starcal.lab.simulate import extra_distortion
from starcal.sky.simulate import simulate_sky
from starcal.workflows.sky import calibrate_sky

RES = (1024, 768)
SIGMA = 0.05


def _matches(rms, seed=3, n_images=12, stars=50):
    sim = simulate_sky(n_images=n_images, stars_per_image=stars, noise_px=SIGMA, seed=seed)
    m = sim.matches
    if rms:
        # The optics' field at the star (to first order in the noise, where it is measured).
        d = extra_distortion(m.xy, RES, rms)
        m = dataclasses.replace(m, x=m.x + d[:, 0], y=m.y + d[:, 1])
    return m


def test_auto_finds_a_smooth_field_on_the_sky_and_the_camera_stays():
    o = calibrate_sky(_matches(0.2), RES, terms="q1", seed=1,
                      correction=parse_correction("auto"))
    c = o.correction.correction
    assert c is not None and c.spline is not None
    cv = c.info["cross_validation"]
    # Held out by images: from about 0.21 px (the field beside noise) to the noise's
    # σ √2 (1 + (P_eff)/(2 N_train)), within 15 %: fewer stars than the lab, each held-out
    # image's own attitude fitted.
    assert cv["significant"] and cv["held_out_rms_without_px"] > 0.18
    p_eff = c.info["effective_parameters"] + 4 + 3 * 12  # f u0 v0 q1, the attitudes
    assert cv["held_out_rms_with_px"] < 1.15 * SIGMA * np.sqrt(2 * (1 + p_eff / (2 * 480)))
    assert c.info["camera_shift_max_stderr"] < 0.1
    assert o.calibration.extra["correction"]["kind"] == "spline"


def test_without_a_field_a_forced_correction_leaves_the_sky_camera_where_it_was():
    base = calibrate_sky(_matches(0.0, seed=4), RES, terms="q1", seed=1)
    o = calibrate_sky(_matches(0.0, seed=4), RES, terms="q1", seed=1,
                      correction=parse_correction("spline:6x6"))
    for n in base.result.parameters.free_names:
        assert abs(o.result.params[n] - base.result.params[n]) < base.result.stderr[n], n
    assert o.correction.correction.spline.rms_px() < 0.05


def test_one_image_is_refused():
    m = _matches(0.0, n_images=1, stars=80)
    with pytest.raises(InputError, match="at least 2 images"):
        calibrate_sky(m, RES, terms="q1", seed=1, correction=parse_correction("spline"))


def test_calibrate_sky_command_correction(tmp_path, capsys):
    f = tmp_path / "m.csv"
    f.write_text(format_matches_csv(_matches(0.2, n_images=8, stars=40)))
    out = tmp_path / "c.json"
    assert main(["calibrate-sky", str(f), "--resolution", "1024x768", "--model", "q1",
                 "--seed", "1", "--correction", "spline:6x6", "-o", str(out)]) in (0, 3)
    text = capsys.readouterr().out
    assert "correction: spline (requested)" in text
    assert main(["calibrate-sky", str(f), "--correction", "splines"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--correction" in err[0]


def test_an_s_curve_on_the_sky_is_recovered_within_3_stderr():
    from starcal.lab.simulate import s_curve

    sim = simulate_sky(n_images=12, stars_per_image=50, noise_px=0.02, seed=5)
    m = sim.matches
    d = s_curve(sim.true_xy, 0.03)  # at the star's true position, as the centroid errs
    m = dataclasses.replace(m, x=m.x + d[:, 0], y=m.y + d[:, 1])
    o = calibrate_sky(m, RES, terms="q1", seed=1, correction="s-curve")
    c = o.correction.correction
    se = c.info["s_curve_stderr_px"]
    for k in (0, 1):
        assert abs(c.s_curve.amplitude_px[k] - 0.03) < 3 * se[k], (c.s_curve, se)
    cv = c.info["cross_validation"]
    assert cv["significant"] and cv["held_out_rms_with_px"] < cv["held_out_rms_without_px"]
