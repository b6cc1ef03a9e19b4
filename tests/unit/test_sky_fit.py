"""Joint sky fit on simulated matches: statistical floor, stderr coverage, validation, CV."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.metrics import statistical_floor
from starcal.sky.data import SkyMatches
from starcal.sky.fit import (MIN_STARS_PER_IMAGE, check_sky_data, cross_validate_images,
                             fit_sky, leave_one_image_out, model_free)
from starcal.sky.init import initialise
from starcal.sky.select import select_model
from starcal.sky.simulate import simulate_sky

RES = (1024, 768)
FULL = model_free(["q1", "q2", "p1", "p2"])
SIGMA = 0.15  # px, like the real matches
TRIALS = 100


#: (model, σ px, truth overrides): the full model where its linearised stderr hold (σ 0.05 px),
#: and the model chosen on the real matches at their noise level (σ 0.15 px, no q2, p1, p2).
#: At σ 0.15 px the full model's stderr of u0, v0, p1, p2 come out 10-20 % optimistic (the
#: principal point trades nonlinearly with the attitude's tilt); see SkyFit's docstring.
CASES = {"full-0.05": (FULL, 0.05, None),
         "q1-0.15": (model_free(["q1"]), SIGMA, {"q2": 0.0, "p1": 0.0, "p2": 0.0})}


@pytest.fixture(scope="module", params=sorted(CASES))
def trials(request):
    """Fits of TRIALS seeded simulations (5 images x 24 stars, random attitudes)."""
    free, sigma, truth = CASES[request.param]
    out = []
    for t in range(TRIALS):
        sim = simulate_sky(5, 24, sigma, seed=1000 + t, truth=truth)
        out.append((sim, fit_sky(sim.matches, RES, free)))
    return free, sigma, out


@pytest.mark.slow
def test_reaches_the_statistical_floor(trials):
    free, sigma, fits = trials
    assert all(f.success for _, f in fits)
    n, P = fits[0][1].n_points, fits[0][1].n_free
    assert P == len(free) + 15  # attitude parameters count
    floor = statistical_floor(sigma, n, P)
    ratio = np.array([f.rms_px ** 2 for _, f in fits]) / floor ** 2
    # At the optimum N·RMS²/σ² ~ χ²(2N − P): each ratio has sd sqrt(2 / (2N − P)) ≈ 0.096, the
    # mean of 100 has sd ≈ 0.0096; 4 sd is 3.8 % on RMS² (1.9 % on RMS).
    sd = math.sqrt(2.0 / (2 * n - P) / TRIALS)
    assert abs(ratio.mean() - 1.0) < 4 * sd, ratio.mean()
    mean_rms = np.mean([f.rms_px for _, f in fits])
    assert mean_rms == pytest.approx(floor, rel=0.03)


@pytest.mark.slow
def test_stderr_covers_the_truth(trials):
    free, _, fits = trials
    for name in free:
        z = np.array([(f.params[name] - s.truth[name]) / f.stderr[name] for s, f in fits])
        assert np.isfinite(z).all()
        # |z| < 1 in 68.3 % and |z| < 2 in 95.4 % of trials for correct stderr; binomial sd
        # over 100 trials is 4.7 % and 2.1 %: bounds at 3.5 sd.  (s comes from >= 218 degrees
        # of freedom, so Student's t is indistinguishable from the normal here.)
        in1 = np.mean(np.abs(z) < 1.0)
        in2 = np.mean(np.abs(z) < 2.0)
        assert 0.683 - 3.5 * 0.0465 < in1 < 0.683 + 3.5 * 0.0465, (name, in1)
        assert in2 > 0.954 - 3.5 * 0.021, (name, in2)
        # No bias: the mean of 100 z has sd 0.1; 4 sd.
        assert abs(z.mean()) < 0.4, (name, z.mean())


def test_reported_units_and_arcsec():
    sim = simulate_sky(5, 24, SIGMA, seed=3)
    fit = fit_sky(sim.matches, RES, model_free(["q1"]))
    # Small angles: arcsec RMS ≈ px RMS / f (rad) within 2 % (the field is only 6 deg off axis).
    assert fit.rms_arcsec == pytest.approx(fit.rms_px / fit.params["f"] * 206264.8, rel=0.02)
    assert fit.details.image_rms_px.shape == (5,)
    pooled = math.sqrt(np.sum(fit.details.image_rms_px ** 2 * sim.matches.stars_per_image()) / 120)
    assert pooled == pytest.approx(fit.rms_px, rel=1e-12)
    assert set(fit.stderr) == {"f", "u0", "v0", "q1"}
    ra, dec = fit.details.boresights()
    assert ra.shape == dec.shape == (5,)


def test_cross_validation_on_the_right_model_is_near_the_noise():
    sim = simulate_sky(5, 24, SIGMA, seed=4)
    st = initialise(sim.matches, RES)
    cv = leave_one_image_out(sim.matches, RES, FULL, st)
    assert cv.converged and cv.residuals.shape == (120, 2)
    # Held out, each image keeps 3 fitted attitude parameters of 48 equations and gets
    # intrinsics from 96 other stars, so its expected RMS is between σ sqrt(2 - 3/24) and a few
    # % above σ sqrt(2): 0.205 - 0.23 px at σ = 0.15.  A generous band (sampling sd ~5 %).
    assert 0.18 < cv.rms_px < 0.26, cv.rms_px


def test_selection_finds_the_distortion_it_was_given():
    # Strong radial distortion only (q1 moves the corners by ~5 px); σ 0.15 px.
    sim = simulate_sky(5, 24, SIGMA, seed=6, truth={"q1": 2e-8, "q2": 0.0, "p1": 0.0, "p2": 0.0})
    sel = select_model(sim.matches, RES)
    assert "q1" in sel[sel.chosen].fit.free_names
    assert sel.best.held_out_rms_px < 0.9 * sel["pinhole"].held_out_rms_px
    assert sel.best.held_out_rms_px <= sel["full"].held_out_rms_px
    assert "<- chosen" in sel.table()


def _matches(n_per_image, seed=0):
    sim = simulate_sky(len(n_per_image), max(n_per_image), SIGMA, seed=seed)
    m = sim.matches
    keep = np.concatenate([np.flatnonzero(m.image == k)[:c] for k, c in enumerate(n_per_image)])
    return m.subset(keep)


def test_check_too_few_stars_in_an_image():
    m = _matches([10, MIN_STARS_PER_IMAGE - 1, 10])
    with pytest.raises(InputError, match=r"image 'sim01' has only 3 matched star\(s\); each image "
                                         r"needs at least 4"):
        check_sky_data(m, RES, 7)


def test_check_off_detector_and_resolution_mismatch():
    m = _matches([10, 10])
    with pytest.raises(InputError, match="off the 640x480 detector.*wrong --resolution"):
        check_sky_data(m, (640, 480), 7)
    m2 = SkyMatches(m.image, m.names, m.x, m.y, m.ra, m.dec, None, (1280, 960), "f.csv")
    with pytest.raises(InputError, match="f.csv: the file says the images are 1280x960 px, but "
                                         "--resolution is 1024x768"):
        check_sky_data(m2, RES, 7)


def test_check_collinear_stars_and_too_few_equations():
    m = _matches([6, 6])
    y = m.y.copy()
    y[m.image == 1] = 100.0
    line = SkyMatches(m.image, m.names, m.x, y, m.ra, m.dec, None, None, "l.csv")
    with pytest.raises(InputError, match="stars of image 'sim01' lie on one line"):
        check_sky_data(line, RES, 7)
    few = _matches([4])
    with pytest.raises(InputError, match="4 stars give 8 equations, too few for 10"):
        check_sky_data(few, RES, 7)


def test_unknown_terms_and_methods_are_input_errors():
    m = _matches([10, 10])
    with pytest.raises(InputError, match="unknown distortion term"):
        model_free(["q3"])
    with pytest.raises(InputError, match="cannot estimate phi1"):
        fit_sky(m, RES, ("f", "phi1"))
    with pytest.raises(InputError, match="unknown method 'nope'"):
        fit_sky(m, RES, method="nope")


@pytest.mark.parametrize("n_images, stars, loss, terms", [
    (30, 12, "cauchy", ["q1"]),  # 10-fold by images, robust, with mismatches
    (6, 24, "huber", ["q1", "q2", "p1", "p2"]),  # leave-one-image-out
    # Where least squares has more than one minimum (train_from_start): robust, the same.
    (5, 24, "cauchy", ["q1", "q2", "p1", "p2"]),
])
def test_warm_started_cross_validation_equals_the_cold_refits(n_images, stars, loss, terms):
    # The training fits' robust refinements start from the full fit (``warm``): only the start
    # moves, not the optimum, so the held-out residuals agree with the cold starts' to the LM
    # tolerance (ftol 1e-12 on the objective; measured at most 1.1e-6 px on a held-out star,
    # with the full Brown model whose principal point trades with the tilts, and the RMS
    # within 1e-9 relative).
    sim = simulate_sky(n_images, stars, SIGMA, seed=5, mismatch_fraction=0.03)
    free = model_free(terms)
    st = initialise(sim.matches, RES, seed=1)
    fit = fit_sky(sim.matches, RES, free, start=st, loss=loss, seed=1)
    inl = None if loss == "linear" else ~fit.flagged
    cold = cross_validate_images(sim.matches, RES, free, st, loss=loss, seed=1, inliers=inl)
    warm = cross_validate_images(sim.matches, RES, free, st, loss=loss, seed=1, inliers=inl,
                                 warm=fit)
    assert cold.converged and warm.converged and warm.scheme == cold.scheme
    assert np.array_equal(warm.fold, cold.fold)
    assert np.abs(warm.residuals - cold.residuals).max() < 1e-5
    assert warm.rms_px == pytest.approx(cold.rms_px, rel=1e-7)
    assert warm.rms_inliers_px == pytest.approx(cold.rms_inliers_px, rel=1e-7)


def test_warm_started_cross_validation_by_stars_equals_the_cold_refits():
    # One all-sky frame (k-fold by stars): the same warm start of each training fit's robust
    # refinement (measured 7e-9 px from the cold refits).
    res = (1392, 1040)
    sim = simulate_sky(1, 120, SIGMA, seed=3, camera_model="kannala-brandt", fov_deg=150,
                       mismatch_fraction=0.03, resolution=res)
    free = model_free(["k1", "k2"], camera_model="kannala-brandt")
    st = initialise(sim.matches, res, seed=1, camera_model="kannala-brandt")
    fit = fit_sky(sim.matches, res, free, start=st, loss="cauchy", seed=1,
                  camera_model="kannala-brandt")
    kw = dict(loss="cauchy", seed=1, camera_model="kannala-brandt", inliers=~fit.flagged)
    cold = cross_validate_images(sim.matches, res, free, st, **kw)
    warm = cross_validate_images(sim.matches, res, free, st, warm=fit, **kw)
    assert cold.scheme == warm.scheme == "k-fold by stars" and warm.converged
    assert np.abs(warm.residuals - cold.residuals).max() < 1e-5
    assert warm.rms_px == pytest.approx(cold.rms_px, rel=1e-7)
