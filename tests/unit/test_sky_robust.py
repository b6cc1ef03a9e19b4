"""What the night sky gets from the shared core: robust losses, outlier flags, σ weights, the
hybrid's noise test working on sky problems."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starcal.io.matches_csv import format_matches_csv, parse_matches_csv
from starcal.sky import initialise, select_model
from starcal.sky.fit import fit_sky, model_free
from starcal.sky.init import sky_parameters
from starcal.sky.problem import SkyProblem
from starcal.sky.simulate import simulate_sky
from starcal.solvers import hybrid, lm

RES = (1024, 768)
Q1 = model_free(["q1"])
#: Mismatch simulation of the issue: 10 images × 25 stars, 5 % of the matches another star's
#: centroid 5 px or more off; σ 0.15 px like the real tetra3 matches.
N_IMAGES, N_STARS, SIGMA, FRACTION = 10, 25, 0.15, 0.05
SEEDS = (11, 12, 13)
#: The q1 model is the truth here: the simulator's default small q2, p1, p2 (0.1 px at the
#: corners) would bias u0 by about 4 stderr at 250 stars, model error rather than mismatches.
Q1_TRUTH = {"q2": 0.0, "p1": 0.0, "p2": 0.0}


@pytest.fixture(scope="module")
def mismatched():
    out = []
    for seed in SEEDS:
        sim = simulate_sky(N_IMAGES, N_STARS, SIGMA, seed=seed, mismatch_fraction=FRACTION,
                           mismatch_px=(5.0, 30.0), truth=Q1_TRUTH)
        start = initialise(sim.matches, RES)
        fits = {loss: fit_sky(sim.matches, RES, Q1, start=start, loss=loss, seed=seed)
                for loss in ("cauchy", "linear")}
        out.append((sim, fits))
    return out


def _z(fit, truth):
    return {n: (fit.params[n] - truth[n]) / fit.stderr[n] for n in ("f", "u0", "v0", "q1")}


def test_cauchy_flags_the_mismatches_and_recovers_the_truth(mismatched):
    bad_hit = bad_all = good_hit = good_all = 0
    for sim, fits in mismatched:
        r = fits["cauchy"]
        assert r.success and r.loss == "cauchy" and r.loss_scale > 0
        bad = sim.mismatched
        assert bad.sum() == round(FRACTION * N_IMAGES * N_STARS)
        bad_hit += int((r.flagged & bad).sum())
        bad_all += int(bad.sum())
        good_hit += int((r.flagged & ~bad).sum())
        good_all += int((~bad).sum())
        # Within 3 stderr of the truth (the bar; a 3-sd test of 12 values).
        z = _z(r, sim.truth.as_dict())
        assert max(abs(v) for v in z.values()) < 3.0, z
        # The flagged stars are the records in the result, with their image and catalogue star.
        assert [o.index for o in r.outliers] == list(np.flatnonzero(r.flagged))
        o = r.outliers[0]
        assert o.image == sim.matches.names[sim.matches.image[o.index]]
        assert o.ra_deg == pytest.approx(math.degrees(sim.matches.ra[o.index]))
        # The stderr are the inliers' (one 20 px star would otherwise inflate every one).
        assert r.sigma_px == pytest.approx(SIGMA, rel=0.15)
    print(f"cauchy: {bad_hit}/{bad_all} mismatches flagged, {good_hit}/{good_all} good stars")
    assert bad_hit >= 0.95 * bad_all
    assert good_hit <= 0.01 * good_all


def test_least_squares_beside_it_is_pulled_away(mismatched):
    # The same data by least squares: the mismatches pull the intrinsics many stderr away and
    # inflate the residual scale; the fit says so (a warning) but cannot undo it.
    worst = []
    for sim, fits in mismatched:
        r = fits["linear"]
        z = _z(r, sim.truth.as_dict())
        zr = _z(fits["cauchy"], sim.truth.as_dict())
        worst.append((max(map(abs, z.values())), max(map(abs, zr.values()))))
        assert r.sigma_px > 5 * SIGMA
        assert any("robust loss" in w for w in r.warnings)
        # Its error measured in the robust fit's (honest) stderr:
        far = max(abs(r.params[n] - sim.truth[n]) / fits["cauchy"].stderr[n]
                  for n in ("f", "u0", "v0", "q1"))
        assert far > 3.0, far
    print("max |z| least squares / cauchy per data set:", [f"{a:.2f}/{b:.2f}" for a, b in worst])


def test_robust_model_selection_compares_the_same_stars():
    sim = simulate_sky(6, 25, SIGMA, seed=21, mismatch_fraction=FRACTION, truth=Q1_TRUTH)
    sel = select_model(sim.matches, RES, loss="cauchy", seed=1)
    richest = sel["full"].fit
    np.testing.assert_array_equal(sel.inliers, ~richest.flagged)
    assert sel.inliers.sum() < len(sim.matches)  # the mismatches are out of the comparison
    for c in sel.candidates:
        assert c.fit.loss == "cauchy"
        np.testing.assert_array_equal(c.cv.inliers, sel.inliers)
        assert c.held_out_rms_px == pytest.approx(c.cv.rms_inliers_px)
    # On the good stars the chosen model predicts held-out images near the noise
    # (σ sqrt(2) = 0.21 px; each held-out image fits its own attitude).
    assert sel.best.held_out_rms_px < 0.3


def test_sigma_column_weights_the_sky_fit():
    sim = simulate_sky(4, 20, SIGMA, seed=4)
    sigma = np.where(np.arange(len(sim.matches)) % 2 == 0, 0.1, 0.3)
    text = format_matches_csv(sim.matches).splitlines()
    text = [text[0] + ",sigma_px"] + [f"{row},{float(s)!r}" for row, s in zip(text[1:], sigma)]
    m = parse_matches_csv("\n".join(text) + "\n", "s.csv")
    np.testing.assert_array_equal(m.sigma, sigma)
    a = fit_sky(m, RES, Q1, seed=0)
    b = fit_sky(sim.matches, RES, Q1, seed=0, weights=1.0 / sigma)
    assert a.weight_source == "sigma" and b.weight_source == "given"
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9 * np.abs(b.x).max())
    with pytest.raises(Exception, match="sigma_px must be > 0"):
        parse_matches_csv(text[0] + "\n" + text[1].rsplit(",", 1)[0] + ",0\n", "z.csv")


# -- the hybrid's noise test on sky problems -----------------------------------------------------
@pytest.fixture(scope="module")
def distorted():
    # Strong radial distortion (q1 moves the corners by about 5 px); a pinhole model cannot
    # describe it, so its least-squares optimum leaves a smooth field in every image.
    sim = simulate_sky(4, 25, 0.1, seed=2, truth={"q1": 2e-8, "q2": 0.0, "p1": 0.0, "p2": 0.0})
    return sim, initialise(sim.matches, RES)


def _problem(distorted, free):
    sim, st = distorted
    return SkyProblem(sim.matches, sky_parameters(RES, st.f, free=free), st.R0)


def test_noise_test_rejects_a_planted_wrong_optimum(distorted):
    # The planted optimum: LM's converged pinhole answer to distorted data.
    prob = _problem(distorted, model_free())
    res = lm.solve(prob, prob.x0())
    assert res.success
    judge = hybrid.Judge(prob)
    ok, w, why = judge(res)
    assert not ok and w < 0.45 and "systematic" in why, why
    # Pairing each star with the next row of the file (what the test did before it knew the
    # images) sees no structure and would have accepted it:
    n = prob.n_points
    E = np.stack([res.fun[:n], res.fun[n:]], axis=1)
    consecutive = np.sum((E - np.roll(E, -1, axis=0)) ** 2) / (2 * np.sum(E * E))
    assert consecutive > 0.9
    # Neighbours are found within each image only.
    nn = hybrid.nearest_neighbours(prob.positions, prob.groups)
    assert (prob.groups[nn] == prob.groups).all()


def test_woa_lm_on_the_sky_does_not_accept_the_wrong_model(distorted):
    r = hybrid.solve(_problem(distorted, model_free()), None, rng=3)
    assert r.info.verdict != "accepted"
    assert all(not p.verdict.startswith("accepted") for p in r.info.log)
    # The right model is accepted as the global optimum at once.
    r = hybrid.solve(_problem(distorted, model_free(["q1"])), None, rng=3)
    assert r.info.verdict == "accepted" and r.success


@pytest.mark.slow
def test_robust_stderr_cover_the_truth():
    # 100 clean skies (10 images × 25 stars, σ 0.15 px, the q1 model true), each fitted with the
    # Cauchy loss: the stderr must describe the robust estimate's own scatter.  z² of a right
    # stderr has mean 1; over 100 sets a parameter's mean z² has sd sqrt(2/100) = 0.14, so each
    # is held to 1 ± 0.45 (3 sd) and their pooled mean (4 correlated parameters) to 1 ± 0.3.
    # (Measured: 1.09, 0.86, 1.12, 1.02; the robust problem's transformed Jacobian with the
    # inliers' s² gave 0.83-0.91 times the scatter as stderr, i.e. z² about 0.75.)
    z2 = []
    for s in range(100):
        sim = simulate_sky(10, 25, SIGMA, seed=70_000 + s, truth=Q1_TRUTH)
        r = fit_sky(sim.matches, RES, Q1, loss="cauchy", seed=1)
        t = sim.truth.as_dict()
        z2.append([((r.params[n] - t[n]) / r.stderr[n]) ** 2 for n in Q1])
    m = np.mean(z2, axis=0)
    print("mean z² of f, u0, v0, q1 (Cauchy):", np.round(m, 3))
    assert np.all(np.abs(m - 1) < 0.45) and abs(m.mean() - 1) < 0.3


def test_the_summary_gives_the_rms_without_the_flagged_stars():
    """One mismatched star dominated the headline RMS of an intact robust fit (issue: 'RMS
    41.28 px' where the other stars fit to the noise); the summary now gives both."""
    from starcal.sky.fit import fit_sky
    from starcal.sky.simulate import simulate_sky

    sim = simulate_sky(n_images=6, stars_per_image=20, noise_px=0.1, seed=4,
                       mismatch_fraction=1 / 120, mismatch_px=(200.0, 300.0))
    fit = fit_sky(sim.matches, (1024, 768), ("f", "u0", "v0", "q1"), loss="cauchy", seed=1)
    assert fit.flagged.sum() == 1 and fit.flagged[sim.mismatched].all()
    text = fit.summary()
    assert f"over the {len(sim.matches) - 1} stars not flagged" in text
    clean = float(text.split("; RMS ")[1].split(" px")[0])  # the headline (issue 21.9)
    assert f"({fit.rms_px:.5f} px = " in text and "over all" in text  # every star's beside it
    # σ √2 is the RMS over both axes; 1.2 is 3 sd of its sampling error at 119 stars (sd 4.6 %)
    # on top of the fit's 22 parameters (which only lower it).
    assert clean < 1.2 * 0.1 * np.sqrt(2) < fit.rms_px / 10
