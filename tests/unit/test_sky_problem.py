"""SkyProblem: rotations, analytic Jacobian, batch evaluation, bounds; the Kabsch start."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from starcal.sky.init import (focal_from_fov, focal_from_pairs, initialise, kabsch,
                              pinhole_directions, sky_parameters)
from starcal.model.rotations import left_jacobian, random_rotations, rotation_from_vector
from starcal.sky.problem import SkyProblem
from starcal.sky.simulate import DEFAULT_TRUTH, default_truth, simulate_sky
from starcal.solvers import lm

RES = (1024, 768)
FULL = ("f", "u0", "v0", "q1", "q2", "p1", "p2")


@pytest.mark.parametrize("scale", [0.0, 1e-6, 1e-3, 0.3, 2.5])
def test_rotation_vector_matches_scipy(rng, scale):
    w = rng.normal(size=(20, 3)) * scale
    R = rotation_from_vector(w)
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-14)


@pytest.mark.parametrize("scale", [1e-7, 1e-2, 1.0])
def test_left_jacobian_by_finite_differences(rng, scale):
    w = rng.normal(size=3) * scale
    u = rng.normal(size=3)
    Jl = left_jacobian(w)
    # d(Exp(w) u)/dw = -[Exp(w) u]x J_l; central differences, error O(h²) ~ 1e-12.
    h = 1e-6
    num = np.column_stack([(rotation_from_vector(w + h * e) @ u
                            - rotation_from_vector(w - h * e) @ u) / (2 * h) for e in np.eye(3)])
    v = rotation_from_vector(w) @ u
    skew = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    np.testing.assert_allclose(-skew @ Jl, num, atol=1e-8)


def _problem(seed=3, free=FULL, w_scale=0.01):
    sim = simulate_sky(n_images=3, stars_per_image=10, noise_px=0.2, seed=seed)
    params = sky_parameters(RES, 5000.0, free=free, u0=505.0, v0=390.0, q1=4e-9, q2=2e-15,
                            p1=3e-7, p2=-2e-7)
    prob = SkyProblem(sim.matches, params, sim.attitudes)
    x = prob.x0()
    x[prob.n_intrinsic:] = np.random.default_rng(seed).normal(size=9) * w_scale
    return sim, prob, x


def test_jacobian_matches_finite_differences():
    _, prob, x = _problem()
    r, J = prob.residuals_and_jacobian(x)
    np.testing.assert_allclose(r, prob.residuals(x), rtol=1e-12, atol=1e-10)  # other path
    # Central differences with steps scaled to each parameter; q2 (px^-4) needs a step of its
    # own size.  Truncation + round-off relative to each column's norm stays below ~1e-6.
    step = np.maximum(np.abs(x), 1e-6) * 1e-6
    step[prob.n_intrinsic:] = 1e-7
    for j in range(prob.n_free):
        e = np.zeros_like(x)
        e[j] = step[j]
        num = (prob.residuals(x + e) - prob.residuals(x - e)) / (2 * step[j])
        np.testing.assert_allclose(J[:, j], num, atol=1e-6 * np.linalg.norm(num) + 1e-12,
                                   err_msg=prob.free_names[j])


def test_attitude_columns_are_block_sparse():
    sim, prob, x = _problem()
    _, J = prob.residuals_and_jacobian(x)
    n = prob.n_points
    img = np.concatenate([sim.matches.image, sim.matches.image])
    for k in range(prob.n_images):
        cols = J[:, prob.n_intrinsic + 3 * k: prob.n_intrinsic + 3 * k + 3]
        assert np.all(cols[img != k] == 0) and np.all(np.any(cols[img == k] != 0, axis=1))
    assert J.shape == (2 * n, prob.n_free)


def test_batch_equals_single_and_bounds_shape():
    _, prob, x = _problem()
    X = x + np.random.default_rng(1).normal(size=(6, x.size)) * 1e-3 * np.maximum(np.abs(x), 1e-9)
    B = prob.residuals_batch(X)
    assert B.shape == (6, prob.n_residuals)
    for i in range(6):
        np.testing.assert_allclose(B[i], prob.residuals(X[i]), rtol=1e-12, atol=1e-9)
    assert prob.lower.shape == prob.upper.shape == (prob.n_free,)
    assert np.all(prob.lower < x) and np.all(x < prob.upper)


def test_behind_the_sensor_is_infinite():
    _, prob, x = _problem()
    x = x.copy()
    x[prob.n_intrinsic] = math.pi  # turn image 0 half round: its stars fall behind
    assert np.isinf(prob.residuals(x)).any()
    assert np.isinf(prob.residuals_batch(x[None])).any()


def test_only_intrinsics_may_be_free():
    sim = simulate_sky(n_images=1, stars_per_image=6, seed=0)
    # The sky's parameters are its camera model's: an installation angle has no name there,
    with pytest.raises(ValueError, match="unknown parameter 'phi1'; expected one of f, u0"):
        sky_parameters(RES, 5000.0, free=("f", "phi1"))
    # and a lab parameter set with one free is refused by the problem.
    from starcal.model.parameters import Parameters
    from starcal.model.sensor import Sensor
    lab = Parameters.nominal(Sensor((1.0, 1.0), RES, 5000.0), ("f", "phi1"))
    with pytest.raises(ValueError, match="only f, u0"):
        SkyProblem(sim.matches, lab, sim.attitudes)


def test_lm_recovers_noise_free_truth():
    sim = simulate_sky(n_images=4, stars_per_image=15, noise_px=0.0, seed=11)
    # Start a little off in every parameter, from rotations 20 arcmin off.
    params = sky_parameters(RES, 5050.0, free=FULL)
    R0 = rotation_from_vector(np.full((4, 3), 0.006)) @ sim.attitudes
    prob = SkyProblem(sim.matches, params, R0)
    res = lm.solve(prob, prob.x0())
    assert res.success
    # Noise-free: the optimum is the truth to round-off; 1e-6 px is far above it.
    assert np.abs(prob.pixel_residuals(res.x)).max() < 1e-6
    got = prob.split(res.x)[0]
    assert got[0] == pytest.approx(sim.truth["f"], rel=1e-9)
    np.testing.assert_allclose(prob.attitudes(res.x), sim.attitudes, atol=1e-10)


def test_kabsch_recovers_a_rotation(rng):
    R = random_rotations(rng, 1)[0]
    s = rng.normal(size=(8, 3))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    np.testing.assert_allclose(kabsch(s, s @ R.T), R, atol=1e-12)
    assert np.linalg.det(kabsch(s, s @ R.T)) == pytest.approx(1.0)


def test_focal_length_starts():
    assert focal_from_fov(90.0, 1024) == pytest.approx(512.0)
    sim = simulate_sky(seed=5, noise_px=0.1)
    # From the star pairs alone: within 1 % of the truth (distortion and noise are small).
    centre = ((RES[0] - 1) / 2, (RES[1] - 1) / 2)
    assert focal_from_pairs(sim.matches, centre) == pytest.approx(DEFAULT_TRUTH["f"], rel=0.01)
    v = pinhole_directions(np.array([[centre[0], centre[1]]]), 1000.0, centre)
    np.testing.assert_allclose(v, [[0, 0, 1]])


@pytest.mark.parametrize("fov", [None, 11.4, 7.0, 20.0, 60.0])
def test_initialise_from_a_rough_or_no_fov(fov):
    sim = simulate_sky(seed=8, noise_px=0.15)
    st = initialise(sim.matches, RES, fov)
    # Per-image pinhole f: within 0.5 % of the truth (distortion is ~1 px at the corners);
    # rotations within 3 arcmin: the start fixes the principal point at the centre, 3.1 px
    # from the true one, which tilts the attitude by 3.1 / 5114 rad = 2.1 arcmin.
    assert st.f == pytest.approx(DEFAULT_TRUTH["f"], rel=5e-3)
    ang = np.arccos(np.clip((np.trace(st.R0 @ np.swapaxes(sim.attitudes, -1, -2),
                                      axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    assert np.degrees(ang).max() * 60 < 3.0
    assert (st.rms_images < 2.0).all()
    # A FOV implying an f more than 25 % off is said to disagree with the stars (60 deg is
    # more than the factor-2 bound of f off, and the star pairs' own f rescues it).
    assert (fov in (7.0, 20.0, 60.0)) == any("--fov-deg" in n for n in st.notes)


def test_global_method_is_tried_where_lm_start_is_poor(monkeypatch):
    """Where LM from the rough guess is poor and "woa-lm" is registered, it is used."""
    from starcal.sky import init as skyinit
    import dataclasses

    from starcal.solvers import METHODS

    calls = []

    def fake_global(problem, x0, *, rng=None, **options):
        calls.append(problem.n_free)
        return lm.solve(problem, x0)  # same optimum, so only the routing is under test

    monkeypatch.setitem(METHODS, "woa-lm", dataclasses.replace(METHODS["woa-lm"], solve=fake_global))
    monkeypatch.setattr(skyinit, "POOR_START_PX", 0.0)  # every LM start now counts as poor
    sim = simulate_sky(n_images=3, seed=1)
    st = skyinit.initialise(sim.matches, RES)
    # Tried on the first image (f and 3 attitude parameters); with every image poor and that
    # no help, the lens is the likelier cause than the start: the others are not tried (a
    # 124° fisheye through a pinhole took 3.5 min of this for nothing) and the note says so.
    assert calls == [4]
    assert len(st.notes) == 2  # still "poor" by the zero threshold: reported, not hidden
    assert "no image fits a pinhole start (3 of 3)" in st.notes[1]
    assert np.all(np.isfinite(st.f_images)) and np.all(np.isfinite(st.R0))


def test_default_truth_is_the_same_optics_on_any_detector():
    """The default intrinsics scaled to another resolution image every direction at the
    corresponding pixel (was: the 1024x768 camera's u0 = 511 px on a 10x10 detector)."""
    from starcal.model import camera

    assert default_truth((1024, 768)) == DEFAULT_TRUTH
    t0 = [DEFAULT_TRUTH[n] for n in ("f", "u0", "v0", "q1", "q2", "p1", "p2")]
    x, y = np.meshgrid(np.linspace(-0.5, 1023.5, 9), np.linspace(-0.5, 767.5, 7))
    for w, h in ((2048, 1536), (640, 480), (4096, 3072)):
        s = w / 1024
        t = default_truth((w, h))
        t1 = [t[n] for n in ("f", "u0", "v0", "q1", "q2", "p1", "p2")]
        a = camera.unproject(x, y, *t0, 1.0, 1.0)
        b = camera.unproject((w - 1) / 2 + (x - 511.5) * s, (h - 1) / 2 + (y - 383.5) * s,
                             *t1, 1.0, 1.0)
        unit = lambda V: V / np.linalg.norm(V, axis=-1, keepdims=True)  # noqa: E731
        np.testing.assert_allclose(unit(b.V), unit(a.V), atol=1e-13)
