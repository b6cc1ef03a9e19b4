"""The model (MODEL.md §2–3): one generic test per function pair, in the COLMAP/kornia style.

Round trips over a grid, analytic Jacobians against central differences, bogus parameters.
"""

from __future__ import annotations

import numpy as np
import pytest

from starcal.model import camera, turntable
from starcal.model.parameters import INDEX, PARAMETER_NAMES, Parameters
from starcal.model.rotations import rx, ry, rz
from starcal.model.sensor import Sensor
from starcal.lab.simulate import PRESETS, simulate
from starcal.lab.problem import LabProblem

PAPER_SENSOR, PAPER_TRUTH = PRESETS["paper"]


def paper_intrinsics(**over):
    p = dict(PAPER_TRUTH, Dx=5.5e-3, Dy=5.5e-3)
    p.update(over)
    return [p[n] for n in camera.INTRINSIC_NAMES]


def random_parameter_sets(rng, n):
    """Parameter sets across plausible magnitudes (several times the paper's)."""
    for _ in range(n):
        yield {"f": rng.uniform(20, 60), "u0": rng.uniform(0, 1024), "v0": rng.uniform(0, 1024),
               "q1": rng.uniform(-2e-4, 2e-4), "q2": rng.uniform(-3e-6, 3e-6),
               "p1": rng.uniform(-2e-4, 2e-4), "p2": rng.uniform(-2e-4, 2e-4),
               "phi1": rng.uniform(-0.05, 0.05), "phi2": rng.uniform(-0.05, 0.05),
               "phi3": rng.uniform(-np.pi, np.pi), "Dx": rng.uniform(4e-3, 7e-3),
               "Dy": rng.uniform(4e-3, 7e-3), "alpha": rng.uniform(-0.02, 0.02),
               "beta": rng.uniform(-0.02, 0.02)}


# -- rotations ---------------------------------------------------------------------------
def test_rotations_match_model_md():
    a = 0.3
    c, s = np.cos(a), np.sin(a)
    np.testing.assert_allclose(rx(a), [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-15)
    np.testing.assert_allclose(ry(a), [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-15)
    np.testing.assert_allclose(rz(a), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)


def test_beam_direction_formula():
    # MODEL.md: v_s = (sin α cos β, −sin β, cos α cos β)
    a, b = 0.01, -0.02
    np.testing.assert_allclose(turntable.beam_direction(a, b),
                               [np.sin(a) * np.cos(b), -np.sin(b), np.cos(a) * np.cos(b)],
                               atol=1e-15)


def test_installation_derivatives_match_finite_differences():
    phi = (0.02, -0.01, 1.3)
    R = turntable.installation_rotation(*phi)
    dR = turntable.installation_derivatives(*phi)
    np.testing.assert_allclose(R, rx(phi[0]) @ ry(phi[1]) @ rz(phi[2]), atol=1e-15)
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        num = (turntable.installation_rotation(*(np.add(phi, e)))
               - turntable.installation_rotation(*(np.subtract(phi, e)))) / (2 * h)
        np.testing.assert_allclose(dR[k], num, atol=1e-9)


def test_angles_for_direction_round_trip(rng):
    # Aim at directions up to 12° off-axis with the beam slightly tilted; the angles found must
    # bring the beam exactly there.
    w = rng.normal(size=(200, 3)) * [0.1, 0.1, 0] + [0, 0, 1]
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    for alpha, beta in ((0.0, 0.0), (0.01, -0.015)):
        t1, t2 = turntable.angles_for_direction(w, alpha, beta)
        back = turntable.turntable_rotation(t1, t2) @ turntable.beam_direction(alpha, beta)
        np.testing.assert_allclose(back, w, atol=1e-14)


# -- camera ------------------------------------------------------------------------------
def detector_grid(sensor, n=25):
    w, h = sensor.resolution_px
    x, y = np.meshgrid(np.linspace(-0.5, w - 0.5, n), np.linspace(-0.5, h - 0.5, n))
    return x.ravel(), y.ravel()


def test_project_unproject_round_trip_over_detector():
    intr = paper_intrinsics()
    x, y = detector_grid(PAPER_SENSOR)
    un = camera.unproject(x, y, *intr)
    assert un.converged.all()
    np.testing.assert_allclose(np.linalg.norm(un.V, axis=-1), 1.0, atol=1e-15)
    xb, yb = camera.project(un.V, *intr)
    # MODEL.md/issue: round trip to 1e-9 px over the detector.
    assert np.max(np.hypot(xb - x, yb - y)) < 1e-9


def test_round_trip_random_parameters(rng):
    x, y = detector_grid(PAPER_SENSOR, 15)
    for p in random_parameter_sets(rng, 20):
        intr = [p[n] for n in camera.INTRINSIC_NAMES]
        un = camera.unproject(x, y, *intr)
        assert un.converged.all()
        xb, yb = camera.project(un.V, *intr)
        assert np.max(np.hypot(xb - x, yb - y)) < 1e-9


def test_unproject_reports_non_convergence():
    # A distortion so strong that the map folds over inside the field: Newton cannot find the
    # inverse everywhere, and must say so rather than return a wrong direction.
    intr = paper_intrinsics(q1=-0.05)
    x, y = detector_grid(PAPER_SENSOR, 9)
    un = camera.unproject(x, y, *intr)
    assert not un.converged.all()


def test_unproject_refuses_roots_beyond_a_fold():
    # Barrel distortion q1 = −1e-3 mm⁻², q2 = 0: the distorted radius X(1 + q1 X²) peaks at
    # r = 1/sqrt(3 |q1|) = 18.3 mm ideal (12.2 mm distorted).  Newton started at a distorted
    # point beyond the peak finds a mirrored root (1 + k < 0) or none: either way not converged,
    # while a point inside stays converged and round-trips.
    intr = paper_intrinsics(q1=-1e-3, q2=0.0, p1=0.0, p2=0.0, u0=0.0, v0=0.0)
    inside = camera.unproject(1500.0, 1500.0, *intr)  # 11.7 mm distorted radius
    assert inside.converged
    xb, yb = camera.project(inside.V, *intr)
    assert abs(xb - 1500.0) < 1e-9 and abs(yb - 1500.0) < 1e-9
    for p in (3e3, 1e4):
        assert not camera.unproject(p, p, *intr).converged


def test_project_broadcasts_a_population():
    rng = np.random.default_rng(3)
    V = rng.normal(size=(50, 3)) * [0.1, 0.1, 0] + [0, 0, 1]
    sets = list(random_parameter_sets(rng, 4))
    cols = {n: np.array([s[n] for s in sets])[:, None] for n in camera.INTRINSIC_NAMES}
    xb, yb = camera.project(V, *(cols[n] for n in camera.INTRINSIC_NAMES))
    assert xb.shape == (4, 50)
    for m, s in enumerate(sets):
        x1, y1 = camera.project(V, *(s[n] for n in camera.INTRINSIC_NAMES))
        np.testing.assert_array_equal(xb[m], x1)
        np.testing.assert_array_equal(yb[m], y1)


def test_project_matches_model_md_formula():
    V = np.array([[0.05, -0.03, 1.0]])
    f, u0, v0, q1, q2, p1, p2, Dx, Dy = paper_intrinsics()
    X, Y = f * 0.05, f * -0.03
    r2 = X * X + Y * Y
    dx = X * (q1 * r2 + q2 * r2**2) + p1 * (r2 + 2 * X * X) + 2 * p2 * X * Y
    dy = Y * (q1 * r2 + q2 * r2**2) + p2 * (r2 + 2 * Y * Y) + 2 * p1 * X * Y
    x, y = camera.project(V, f, u0, v0, q1, q2, p1, p2, Dx, Dy)
    assert x[0] == pytest.approx(u0 + (X + dx) / Dx, rel=1e-15)
    assert y[0] == pytest.approx(v0 + (Y + dy) / Dy, rel=1e-15)


def _central_difference(fun, x, h):
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h[k]
        cols.append((fun(x + e) - fun(x - e)) / (2 * h[k]))
    return np.stack(cols, axis=-1)


def test_camera_jacobian_against_central_difference(rng):
    V = rng.normal(size=(40, 3)) * [0.1, 0.1, 0] + [0, 0, 1]
    for p in random_parameter_sets(rng, 10):
        intr = np.array([p[n] for n in camera.INTRINSIC_NAMES])
        pr = camera.project_with_jacobian(V, *intr)
        x, y = camera.project(V, *intr)
        np.testing.assert_array_almost_equal(pr.x, x, decimal=10)
        fun = lambda t: np.stack(camera.project(V, *t), axis=-1)  # noqa: E731
        # Step ~ 1e-5 relative: truncation error O(h²) ~ 1e-10, round-off ~ 1e-16/1e-5.
        num = _central_difference(fun, intr, 1e-5 * np.maximum(np.abs(intr), 1e-8))
        scale = np.abs(num).max(axis=(0, 1)) + 1e-300
        err = np.abs(pr.d_dintrinsics - num).max(axis=(0, 1)) / scale
        assert err.max() < 1e-6, dict(zip(camera.INTRINSIC_NAMES, err))
        funV = lambda v: np.stack(camera.project(v.reshape(V.shape), *intr), -1)  # noqa: E731
        for k in range(3):
            e = np.zeros_like(V)
            e[:, k] = 1e-6
            numk = (funV((V + e).ravel()) - funV((V - e).ravel())) / 2e-6
            np.testing.assert_allclose(pr.d_dV[..., k], numk, rtol=1e-6, atol=1e-6 * np.abs(numk).max())


# -- the lab problem (model + geometry + kernels) ----------------------------------------
def _problem(values, free=PARAMETER_NAMES):
    sim = simulate("paper", n_points=60, noise_px=0.05, seed=7)
    params = Parameters.from_dict(PAPER_SENSOR, values, free=free)
    return LabProblem(sim.data, params)


def test_lab_jacobian_against_central_difference_all_parameters(rng):
    # Every parameter free (including Dx, Dy, alpha, beta) at random parameter sets: the
    # analytic Jacobian matches a central difference to 1e-6 relative (per column, relative to
    # the column's largest entry).
    for p in random_parameter_sets(rng, 8):
        pb = _problem(p)
        x = pb.parameters.pack()
        r, J = pb.residuals_and_jacobian(x)
        np.testing.assert_allclose(r, pb.residuals(x), rtol=0, atol=1e-9)
        h = 1e-6 * np.maximum(np.abs(x), 1e-4)
        num = _central_difference(pb.residuals, x, h)
        err = np.abs(J - num).max(axis=0) / np.abs(num).max(axis=0)
        assert err.max() < 1e-6, dict(zip(pb.free_names, err))


def test_compiled_kernels_match_numpy_reference(rng):
    for p in random_parameter_sets(rng, 5):
        pb = _problem(p)
        x = pb.parameters.pack()
        full = pb.parameters.unpack(x)
        ref = (pb.predict(full) - pb._obs).ravel()
        np.testing.assert_allclose(pb.residuals(x), ref, rtol=0, atol=1e-10)
        X = np.stack([x, x * (1 + 1e-3)])
        batch = pb.residuals_batch(X)
        np.testing.assert_allclose(batch[0], pb.residuals(x), rtol=0, atol=1e-10)
        np.testing.assert_allclose(batch[1], pb.residuals(X[1]), rtol=0, atol=1e-10)
        # The NumPy reference Jacobian (it feeds the Cramér-Rao limit) equals the kernel's.
        _, J_ref = pb.predict_with_jacobian(full)  # (2, P, N), unit weights here
        _, J = pb.residuals_and_jacobian(x)
        J_ref = J_ref.transpose(0, 2, 1).reshape(J.shape)
        np.testing.assert_allclose(J, J_ref, rtol=1e-10, atol=1e-12 * np.abs(J_ref).max())


def test_points_behind_the_sensor_give_infinite_residuals():
    sim = simulate("paper", n_points=20, noise_px=0.0, seed=0)
    params = Parameters.from_dict(PAPER_SENSOR, dict(PAPER_TRUTH))
    pb = LabProblem(sim.data, params)
    x = pb.parameters.pack()
    # Turn the sensor round (phi2 = pi): every beam is behind it.
    bad = params.with_bounds(phi2=(-4, 4)).replace(phi2=np.pi)
    pb_bad = LabProblem(sim.data, bad)
    assert np.isinf(pb_bad.residuals(bad.pack())).all()
    r, _ = pb_bad.residuals_and_jacobian(bad.pack())
    assert np.isinf(r).all()
    assert np.isinf(pb_bad.residuals_batch(bad.pack()[None])).all()
    assert np.isfinite(pb.residuals(x)).all()


# -- parameters ----------------------------------------------------------------------------
def test_pack_unpack_round_trip():
    p = Parameters.nominal(Sensor()).with_free(["f", "q2", "phi3", "beta"])
    x = np.array([35.1, 1e-7, 0.2, -0.01])
    full = p.unpack(x)
    assert full.shape == (14,)
    np.testing.assert_array_equal(p.pack(full), x)
    assert full[INDEX["u0"]] == p.values[INDEX["u0"]]
    stack = p.unpack(np.stack([x, 2 * x]))
    assert stack.shape == (2, 14)
    np.testing.assert_array_equal(p.pack(stack), np.stack([x, 2 * x]))
    assert p.free_names == ("f", "q2", "phi3", "beta")


def test_nominal_parameters():
    s = Sensor((5.5e-3, 5.5e-3), (1024, 768), 35.0)
    p = Parameters.nominal(s)
    assert p["u0"] == 511.5 and p["v0"] == 383.5 and p["f"] == 35.0
    assert p["q1"] == 0 and p["phi3"] == 0
    assert p.free_names == ("f", "u0", "v0", "q1", "q2", "p1", "p2", "phi1", "phi2", "phi3")


@pytest.mark.parametrize("bogus", [
    lambda: Parameters.nominal(Sensor()).replace(nonsense=1.0),
    lambda: Parameters.nominal(Sensor()).with_free(["f", "focal"]),
    lambda: Parameters.nominal(Sensor()).replace(f=1000.0),  # outside its bounds
    lambda: Parameters.nominal(Sensor()).with_bounds(f=(40.0, 30.0)),
    lambda: Sensor((0.0, 5.5e-3)),
    lambda: Sensor((5.5e-3, 5.5e-3), (0, 1024)),
    lambda: Sensor((5.5e-3, 5.5e-3), (1024, 1024), -1.0),
    lambda: Sensor((float("nan"), 5.5e-3)),
])
def test_bogus_parameters_are_refused(bogus):
    from starcal.errors import InputError

    with pytest.raises(InputError):
        bogus()
