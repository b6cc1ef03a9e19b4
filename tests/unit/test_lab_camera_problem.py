"""The lab problem of a camera model taken by name (:mod:`starcal.lab.camera_problem`).

Its Jacobian against central differences for every registered model but Brown (which keeps
:class:`~starcal.lab.problem.LabProblem`), every parameter free, the beam angles included; brown3
with q3 = 0 against the lab's Brown problem at the same point (the same pixels and, column by
column through the mm <-> px scale, the same Jacobian); the parameters' constructor.
"""

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.lab.camera_problem import CameraLabProblem, lab_problem
from starcal.lab.problem import LabProblem
from starcal.lab.simulate import simulate
from starcal.model.cameras import CAMERA_MODELS
from starcal.model.parameters import EXTRINSIC, Parameters, default_bounds, INDEX
from starcal.model.sensor import Sensor

NON_BROWN = [m for m in CAMERA_MODELS if m != "brown"]
#: Distortion of each model at which the Jacobian is checked (a few px at the corner of the
#: paper's 9° field; Brown-like terms in px units, fisheye terms in rad units).
DISTORTION = {"q1": -1.2e-9, "q2": 6e-16, "q3": 2e-22, "p1": -2.2e-7, "p2": -1.9e-7,
              "k1": 0.3, "k2": 0.8, "k3": -2.0, "k4": 5.0}
ANGLES = {"phi1": -3.2e-3, "phi2": -4.6e-4, "phi3": 0.01, "alpha": 2e-3, "beta": -1e-3}


@pytest.fixture(scope="module")
def session():
    return simulate("paper", n_points=60, noise_px=0.04, seed=11)


def problem_of(name, session, free=None):
    model = CAMERA_MODELS[name]
    s = session.sensor
    values = {"f": s.focal_length_mm / s.pixel_size_mm[0] * 1.001, "u0": 980.0, "v0": 1001.0,
              **{n: DISTORTION[n] for n in model.distortion}, **ANGLES}
    p = Parameters.for_lab_camera(model, s, values,
                                  model.names + EXTRINSIC if free is None else free)
    return CameraLabProblem(session.data, p, np.linspace(0.5, 2.0, len(session.data)),
                            sensor=s)


@pytest.mark.parametrize("name", NON_BROWN)
def test_jacobian_matches_central_differences(name, session):
    prob = problem_of(name, session)
    x = prob.x0()
    r, J = prob.residuals_and_jacobian(x)
    assert np.isfinite(r).all() and J.shape == (2 * len(session.data), len(x))
    np.testing.assert_array_equal(r, prob.residuals(x))
    for k, n in enumerate(prob.free_names):
        # A step of 1e-7 of the parameter's box: the truncation error of a central difference
        # ~ h² f''' is then far below the rounding error ~ eps |r| / h.
        h = 1e-7 * prob.scales[k]
        xp, xm = x.copy(), x.copy()
        xp[k] += h
        xm[k] -= h
        num = (prob.residuals(xp) - prob.residuals(xm)) / (2 * h)
        err = np.abs(J[:, k] - num).max() / np.abs(J[:, k]).max()
        assert err < 1e-6, (name, n, err)


@pytest.mark.parametrize("name", NON_BROWN)
def test_jacobian_of_free_subset_is_those_columns(name, session):
    full = problem_of(name, session)
    some = ("f", "v0", CAMERA_MODELS[name].distortion[0], "phi2", "beta")
    sub = problem_of(name, session, free=some)
    _, J = full.residuals_and_jacobian(full.x0())
    _, Js = sub.residuals_and_jacobian(sub.x0())
    cols = [full.free_names.index(n) for n in some]
    np.testing.assert_array_equal(Js, J[:, cols])


def test_brown3_at_q3_zero_is_the_lab_brown_model(session):
    # The same point in both parameterisations: pixels to 1e-12 px, the Jacobian column by
    # column through the unit scale (d/d(px unit) = d/d(mm unit) / scale).
    s = session.sensor
    dx = s.pixel_size_mm[0]
    scale = {"f": 1 / dx, "q1": dx ** 2, "q2": dx ** 4, "p1": dx, "p2": dx}
    free = ("f", "u0", "v0", "q1", "q2", "p1", "p2", "phi1", "phi2", "phi3", "alpha", "beta")
    mm = {"f": 35.1, "u0": 980.0, "v0": 1001.0, "q1": -4e-5, "q2": 7e-7, "p1": -4e-5,
          "p2": -3.5e-5, **ANGLES}
    w = np.linspace(0.5, 2.0, len(session.data))
    brown = LabProblem(session.data, Parameters.from_dict(s, mm, free), w, sensor=s)
    b3 = CameraLabProblem(session.data, Parameters.for_lab_camera(
        "brown3", s, {n: v * scale.get(n, 1.0) for n, v in mm.items()}, free), w, sensor=s)
    rb, Jb = brown.residuals_and_jacobian(brown.x0())
    r3, J3 = b3.residuals_and_jacobian(b3.x0())
    assert np.abs(rb - r3).max() < 1e-9
    for k, n in enumerate(free):
        np.testing.assert_allclose(J3[:, k] * scale.get(n, 1.0), Jb[:, k], rtol=1e-9,
                                   atol=1e-12 * np.abs(Jb[:, k]).max(), err_msg=n)
    np.testing.assert_allclose(b3.predict(b3.parameters.values),
                               brown.predict(brown.parameters.values), rtol=0, atol=1e-9)
    np.testing.assert_allclose(b3.directions(b3.x0()), brown.directions(brown.x0()),
                               rtol=0, atol=1e-15)


def test_batch_predict_and_jacobian_agree(session):
    prob = problem_of("brown3", session)
    x = prob.x0()
    X = np.stack([x, x * (1 + 1e-6)])
    R = prob.residuals_batch(X)
    np.testing.assert_array_equal(R[0], prob.residuals(x))
    xy, G = prob.predict_with_jacobian(prob.parameters.values)
    np.testing.assert_allclose(xy, prob.predict(prob.parameters.values), rtol=0, atol=1e-12)
    _, J = prob.residuals_and_jacobian(x)
    n = prob.n_points
    np.testing.assert_allclose(G[0].T * prob.weights[:, None], J[:n], rtol=1e-14, atol=0)


def test_for_lab_camera_nominal_values_and_bounds():
    s = Sensor((5.5e-3, 5.5e-3), (1024, 1024), 35.042)
    for name in NON_BROWN:
        model = CAMERA_MODELS[name]
        p = Parameters.for_lab_camera(name, s)
        assert p.names == model.names + EXTRINSIC and p.camera_model == name
        assert p["f"] == pytest.approx(35.042 / 5.5e-3, rel=1e-15)
        assert (p["u0"], p["v0"]) == s.centre_px
        assert not np.any(p.values[3:])  # distortion and angles 0
        assert p.free_names == model.names + ("phi1", "phi2", "phi3")
        cam = model.default_bounds(p["f"], s.resolution_px)
        lo, hi = default_bounds(s)
        for n in model.names:
            assert (p.lower[p.names.index(n)], p.upper[p.names.index(n)]) == cam[n]
        for n in EXTRINSIC:
            i = p.names.index(n)
            assert (p.lower[i], p.upper[i]) == (lo[INDEX[n]], hi[INDEX[n]])
        mdl, theta = p.camera()
        assert mdl is model and np.array_equal(theta, p.values[:model.n_params])


def test_for_lab_camera_refuses_non_square_pixels_and_unknown_names():
    with pytest.raises(InputError, match="square pixels"):
        Parameters.for_lab_camera("brown3", Sensor((5.5e-3, 6e-3), (1024, 1024), 35.0))
    s = Sensor()
    with pytest.raises(InputError, match="unknown parameter 'Dx'"):
        Parameters.for_lab_camera("brown3", s, {"Dx": 5.5e-3})
    with pytest.raises(InputError, match="unknown parameter 'Dx'"):
        Parameters.for_lab_camera("brown3", s, free=("f", "Dx"))


def test_values_outside_the_default_bounds_widen_them():
    p = Parameters.for_lab_camera("brown3", Sensor(), {"q3": 1.0})
    assert p["q3"] == 1.0 and p.upper[p.names.index("q3")] == 1.0


def test_lab_problem_picks_the_class(session):
    assert type(lab_problem(session.data, session.truth)) is LabProblem
    p = Parameters.for_lab_camera("kannala-brandt", session.sensor)
    assert type(lab_problem(session.data, p)) is CameraLabProblem
    with pytest.raises(ValueError, match="for_lab_camera"):
        CameraLabProblem(session.data, Parameters.for_camera(
            CAMERA_MODELS["brown3"], {"f": 6000.0, "u0": 500.0, "v0": 500.0},
            CAMERA_MODELS["brown3"].default_bounds(6000.0, (1024, 1024))))
