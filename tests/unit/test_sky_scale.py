"""The night sky at scale: the block (Schur) LM against the dense fit, the covariance from the
reduced system, stderr coverage, no dense Jacobian anywhere, the vectorised start, CV by images.

Statistical tests use fixed seeds; each bound is derived in a comment from the statistic's
sampling distribution.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from starcal.core.robust import RobustProblem
from starcal.model.rotations import rotation_from_vector
from starcal.sky import init as skyinit
from starcal.sky.fit import (IMAGE_FOLDS, LOIO_MAX_IMAGES, cross_validate_images,
                             cross_validation_scheme, fit_from_start, fit_sky, model_free,
                             spread_per_image)
from starcal.sky.init import initialise, sky_parameters
from starcal.sky.problem import SkyProblem
from starcal.sky.refraction import Refraction
from starcal.sky.simulate import simulate_sky
from starcal.solvers import lm

RES = (1024, 768)
NO_EXTRA = {"q2": 0.0, "p1": 0.0, "p2": 0.0}


def _problems(K, free, seed=2, **kw):
    sim = simulate_sky(K, 20, 0.1, seed=seed, truth=NO_EXTRA)
    st = initialise(sim.matches, RES)
    params = sky_parameters(RES, st.f, free=free)
    return (sim, SkyProblem(sim.matches, params, st.R0, **kw),
            SkyProblem(sim.matches, params, st.R0, structured=False, **kw))


@pytest.mark.parametrize("K", [5, 50])
@pytest.mark.parametrize("distortion", [(), ("q1",), ("q1", "q2", "p1", "p2")])
def test_block_lm_reaches_the_dense_optimum(K, distortion):
    """Must-show: the same optimum as the dense fit, cost to 1e-9 relative, on 5 and 50 images."""
    _, block, dense = _problems(K, model_free(distortion))
    assert block.block_layout is not None and dense.block_layout is None
    b = lm.solve(block, block.x0())
    d = lm.solve(dense, dense.x0())
    assert b.success and d.success and b.jac is None and d.jac is not None
    assert abs(b.cost - d.cost) <= 1e-9 * d.cost, (b.cost, d.cost)
    # Same LM semantics: the same accepted steps (rejected ones at the round-off floor of the
    # last iteration may differ in number).
    assert abs(b.njev - d.njev) <= 1


@pytest.mark.parametrize("K", [5, 50])
def test_robust_block_lm_reaches_the_dense_optimum(K):
    _, block, dense = _problems(K, model_free(["q1"]), seed=4)
    x = lm.solve(block, block.x0()).x
    b = lm.solve(RobustProblem(block, "cauchy", 0.25), x)
    d = lm.solve(RobustProblem(dense, "cauchy", 0.25), x)
    assert b.success and d.success
    assert abs(b.cost - d.cost) <= 1e-9 * d.cost


def test_active_bounds_like_the_dense_lm():
    # f and q1 bounded below their optimum: both paths hold the same parameters on the bound.
    sim = simulate_sky(5, 20, 0.1, seed=9, truth=NO_EXTRA)
    st = initialise(sim.matches, RES)
    params = sky_parameters(RES, 5105.0, free=model_free(["q1"])).with_bounds(
        f=(4000.0, 5110.0), q1=(-1e-8, 3.0e-9))
    b = lm.solve(SkyProblem(sim.matches, params, st.R0), np.r_[params.pack(), np.zeros(15)])
    d = lm.solve(SkyProblem(sim.matches, params, st.R0, structured=False),
                 np.r_[params.pack(), np.zeros(15)])
    assert b.info.active == d.info.active == (0, 3)
    assert abs(b.cost - d.cost) <= 1e-9 * d.cost


def test_fits_through_the_runner_agree_with_the_dense_path():
    # The whole front door (robust default of the CLI, covariance, attitudes' stderr).
    sim = simulate_sky(8, 20, 0.12, seed=5, truth=NO_EXTRA, mismatch_fraction=0.02)
    st = initialise(sim.matches, RES)
    free = model_free(["q1"])
    blk = fit_from_start(sim.matches, RES, free, st.f, st.R0, loss="cauchy", seed=0)
    from starcal.core.runner import run

    params = sky_parameters(RES, st.f, free=free)
    dense = run(SkyProblem(sim.matches, params, st.R0, structured=False), "lm",
                loss="cauchy", seed=0)
    assert abs(blk.cost - dense.cost) <= 1e-9 * dense.cost
    np.testing.assert_array_equal(blk.flagged, dense.flagged)
    # The covariance from the reduced system (projected Jacobian's SVD) is the dense rule's.
    np.testing.assert_allclose(blk.covariance, dense.covariance, rtol=1e-7)
    np.testing.assert_allclose(blk.details.attitude_stderr_arcsec, dense.details.attitude_stderr_arcsec,
                               rtol=1e-7)


def test_block_covariance_equals_the_dense_one_with_a_row_mask():
    _, block, dense = _problems(6, model_free(["q1", "q2", "p1", "p2"]), seed=3)
    x = lm.solve(dense, dense.x0()).x
    keep = np.ones(block.n_points, bool)
    keep[[3, 40, 77]] = False
    w1, w2 = [], []
    cb, sb = block.covariance(x, 0.013, w1, keep=keep)
    cd, sd = dense.covariance(x, 0.013, w2, keep=keep)
    np.testing.assert_allclose(cb, cd, rtol=1e-8)
    np.testing.assert_allclose(sb, sd, rtol=1e-8)
    assert w1 == w2 == []


def test_blocks_assemble_the_dense_jacobian_and_match_finite_differences():
    sim = simulate_sky(3, 10, 0.2, seed=3)
    params = sky_parameters(RES, 5000.0, free=("f", "u0", "v0", "q1", "q2", "p1", "p2"),
                            u0=505.0, v0=390.0, q1=4e-9, q2=2e-15, p1=3e-7, p2=-2e-7)
    prob = SkyProblem(sim.matches, params, sim.attitudes)
    x = prob.x0()
    x[7:] = np.random.default_rng(3).normal(size=9) * 0.01
    r, J = prob.residuals_and_jacobian(x)
    r2, Js, Jb = prob.residuals_and_blocks(x)
    np.testing.assert_array_equal(r, r2)
    np.testing.assert_array_equal(J[:, :7], Js)
    # An independent projection (camera.project_columns, NumPy) gives the same residuals.
    from starcal.model import camera

    V = np.einsum("nij,nj->in", prob.attitudes(x)[sim.matches.image], sim.matches.directions)
    xy = camera.project_columns(V, params.intrinsics())
    np.testing.assert_allclose(r, (xy - np.stack([sim.matches.x, sim.matches.y])).ravel(),
                               atol=1e-9)


def test_refraction_jacobian_by_finite_differences():
    sim = simulate_sky(3, 10, 0.1, seed=4)
    m = sim.matches
    b0 = sim.attitudes[0, 2]
    ax = np.cross(b0, [0, 0, 1.0])
    Z = b0 + 0.7 * ax / np.linalg.norm(ax)
    Z /= np.linalg.norm(Z)
    keep = m.directions @ Z > math.cos(math.radians(80))
    mm = m.subset(keep)
    R0 = sim.attitudes[np.unique(m.image[keep])]
    ref = Refraction(57.0 / 206264.8, [[math.atan2(Z[1], Z[0]), math.asin(Z[2])]],
                     np.zeros(mm.n_images, dtype=np.int64))
    prob = SkyProblem(mm, sky_parameters(RES, 5100.0, free=("f", "u0", "v0", "q1"), q1=3e-9),
                      R0, refraction=ref)
    assert prob.extra_names == ("refraction", "zenith_ra", "zenith_dec")
    x = prob.x0()
    x[prob.n_calibration:] = 1e-4
    _, J = prob.residuals_and_jacobian(x)
    step = np.maximum(np.abs(x), 1e-3) * 1e-6
    step[3] = 1e-14  # q1 px^-2
    step[4] = 1e-8   # R rad
    num = np.column_stack([(prob.residuals(x + e) - prob.residuals(x - e)) / (2 * h)
                           for e, h in zip(np.diag(step), step)])
    # Central differences: truncation and round-off below 1e-5 of each column's largest entry.
    rel = np.abs(J - num).max(0) / np.abs(J).max(0)
    assert rel.max() < 1e-5, rel


@pytest.mark.slow
@pytest.mark.parametrize("K, sigma, loss", [(50, 0.1, "linear"), (10, 0.15, "cauchy")])
def test_stderr_coverage_over_200_skies(K, sigma, loss):
    """Must-show: stderr of f, u0, v0, q1 (and the attitudes) cover the truth over 200 data sets."""
    free = model_free(["q1"])
    trials = 200
    z, za = [], []
    for t in range(trials):
        sim = simulate_sky(K, 20, sigma, seed=5000 + t, truth=NO_EXTRA)
        f = fit_sky(sim.matches, RES, free, loss=loss, seed=t)
        assert f.converged
        z.append([(f.params[n] - sim.truth[n]) / f.stderr[n] for n in free])
        # Attitude errors as the fit parameterises them: R_fit = Exp(e) R_true, e in rad.
        E = f.details.attitudes @ np.swapaxes(sim.attitudes, 1, 2)
        e = 0.5 * np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0],
                            E[:, 1, 0] - E[:, 0, 1]], -1)
        za.append((e * 206264.8 / f.details.attitude_stderr_arcsec).ravel())
    z = np.array(z)
    # |z| < 1 with probability 0.683 for correct stderr: binomial sd over 200 sets 0.033;
    # bounds at 3.5 sd.  Mean z² is 1 with sd sqrt(2/200) = 0.1 (0.11 with the t tails of
    # s²): 3.5 sd.  Mean z: sd 0.071, 3.5 sd = 0.25.
    for j, name in enumerate(free):
        in1 = np.mean(np.abs(z[:, j]) < 1)
        assert 0.683 - 0.115 < in1 < 0.683 + 0.115, (name, in1)
        assert abs(np.mean(z[:, j] ** 2) - 1) < 0.38, (name, np.mean(z[:, j] ** 2))
        assert abs(np.mean(z[:, j])) < 0.25, (name, np.mean(z[:, j]))
    za = np.concatenate(za)
    # 200 K × 3 components (dependent within a data set through the shared intrinsics, but
    # mostly the images' own noise): the fraction within 1 stderr, ±0.03.
    assert abs(np.mean(np.abs(za) < 1) - 0.683) < 0.03, np.mean(np.abs(za) < 1)


def test_no_dense_jacobian_on_the_way_to_a_result(monkeypatch):
    """Nothing on the path of calibrate-sky (start, robust fit, covariance, diagnosis, K-fold)
    forms the dense (2N × P) Jacobian: 10,000 images' would take 96 GB."""
    def refuse(self, x):
        raise AssertionError("dense Jacobian asked for")

    monkeypatch.setattr(SkyProblem, "residuals_and_jacobian", refuse)
    sim = simulate_sky(60, 12, 0.1, seed=8, mismatch_fraction=0.02, truth=NO_EXTRA)
    st = initialise(sim.matches, RES)
    f = fit_sky(sim.matches, RES, model_free(["q1"]), start=st, loss="cauchy", seed=1)
    lin = fit_sky(sim.matches, RES, model_free(["q1"]), start=st, loss="linear", seed=1)
    assert f.success and f.jac is None and lin.diagnosis is not None
    assert np.isfinite(f.covariance).all() and np.isfinite(f.details.attitude_stderr_arcsec).all()
    cv = cross_validate_images(sim.matches, RES, model_free(["q1"]), st, loss="cauchy", seed=1)
    assert cv.scheme == "k-fold by images" and cv.converged


def test_cross_validation_scheme_threshold():
    assert cross_validation_scheme(LOIO_MAX_IMAGES) == ("leave-one-image-out", LOIO_MAX_IMAGES)
    assert cross_validation_scheme(LOIO_MAX_IMAGES + 1) == ("k-fold by images", IMAGE_FOLDS)
    sim = simulate_sky(25, 10, 0.1, seed=2, truth=NO_EXTRA)
    st = initialise(sim.matches, RES)
    cv = cross_validate_images(sim.matches, RES, model_free(["q1"]), st, seed=3)
    assert cv.k == IMAGE_FOLDS and cv.name == "10-fold by images"
    # Every image held out exactly once, whole: one fold per image's stars.
    folds = [set(cv.fold[sim.matches.image == k]) for k in range(25)]
    assert all(len(f) == 1 for f in folds)
    assert sorted(np.bincount([f.pop() for f in folds])) == [2] * 5 + [3] * 5
    # Held out, a model that is right predicts to about σ sqrt(2): 0.141 px at σ 0.1 (a
    # generous band: sampling sd of an RMS over 250 stars is ~3 %).
    assert 0.12 < cv.rms_px < 0.17


def test_vectorised_start_matches_one_lm_per_image():
    m = simulate_sky(20, 15, 0.1, seed=4).matches
    st = initialise(m, RES)
    centre = ((RES[0] - 1) / 2, (RES[1] - 1) / 2)
    f0 = skyinit.focal_from_pairs(m, centre)
    rng = np.random.default_rng(0)
    for k in range(m.n_images):
        prob, res, r, used = skyinit._refine_image(m.images([k]), RES, f0, centre, rng)
        # Both converge to the image's pinhole optimum (ftol 1e-12): 1e-6 px in f.
        assert st.f_images[k] == pytest.approx(prob.split(res.x)[0][0], abs=1e-6)
        np.testing.assert_allclose(st.R0[k], prob.attitudes(res.x)[0], atol=1e-10)


def test_batched_kabsch_and_spread_checks_match_the_single_ones(rng):
    m = simulate_sky(6, 9, 0.1, seed=1).matches
    c = rng.normal(size=(len(m), 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    R = skyinit.batched_kabsch(m.directions, c, m.image, m.n_images)
    for k in range(m.n_images):
        s = m.image == k
        np.testing.assert_allclose(R[k], skyinit.kabsch(m.directions[s], c[s]), atol=1e-12)
    from starcal.core.checks import spread_in_two_dimensions

    y = m.y.copy()
    y[m.image == 2] = 100.0 + 1e-5 * m.x[m.image == 2]  # (nearly) on a line
    line = m.subset(np.arange(len(m)))
    object.__setattr__(line, "y", y)
    got = spread_per_image(line)
    want = [spread_in_two_dimensions(line.xy[line.image == k]) for k in range(m.n_images)]
    assert got.tolist() == want and not got[2]


def test_attitude_kernel_matches_the_numpy_rotations(rng):
    from starcal.sky._kernels import attitudes

    for scale in (1e-7, 1e-3, 0.3, 2.0):
        w = rng.normal(size=(20, 3)) * scale
        R0 = rotation_from_vector(rng.normal(size=(20, 3)))
        R, Jl = np.empty((20, 3, 3)), np.empty((20, 3, 3))
        attitudes(w, R0, R, Jl, True)
        np.testing.assert_allclose(R, rotation_from_vector(w) @ R0, atol=1e-14)
