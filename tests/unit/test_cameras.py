"""One suite over every registered camera model (starcal.model.cameras).

Each model is exercised the same way: round trips up to its valid field angle, the analytic
Jacobian against central differences, the compiled kernel against the NumPy reference, bogus
parameters refused, and the fold-over guard.  A new model needs no new test here.
"""

import math

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.model.cameras import CAMERA_MODELS, get_camera_model

MODELS = list(CAMERA_MODELS.values())
RES = (1200, 900)


def field_of(model, theta=None):
    """The half field angle the tests cover: the model's valid field (up to a fold of
    ``theta``), capped at 60° for a pinhole-like model (at 80° a pinhole puts stars 5.7 f off
    the axis)."""
    lim = model.max_field_rad if theta is None else model.valid_angle(theta)
    return min(lim, math.radians(60.0)) if model.max_field_rad < math.pi / 2 else lim


def example(model):
    """A realistic parameter set: f putting the field's edge at the half diagonal, the
    principal point off centre, each distortion term at a fifth of its default bound with
    alternating signs (small enough not to fold)."""
    half = 0.5 * math.hypot(*RES)
    f = model.focal_from_fov(min(field_of(model), math.radians(100.0)), half)
    values = {"f": f, "u0": 0.5 * RES[0] + 7.3, "v0": 0.5 * RES[1] - 4.1}
    b = model.default_bounds(f, RES)
    for i, n in enumerate(model.distortion):
        values[n] = 0.2 * b[n][1] * (-1) ** i
    return model.theta(values)


def directions(model, n=400, seed=3, theta=None):
    """Unit directions spread over the model's tested field (cone up to its edge)."""
    rng = np.random.default_rng(seed)
    t = field_of(model, theta) * np.sqrt(rng.uniform(0, 1, n)) * 0.98
    phi = rng.uniform(0, 2 * np.pi, n)
    return np.column_stack([np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.cos(t)])


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_round_trip_over_the_field(model):
    theta = example(model)
    V = directions(model, theta=theta)
    xy = model.project(V, theta)
    assert np.all(np.isfinite(xy))
    V2, ok = model.unproject(xy, theta)
    assert ok.all()
    assert np.linalg.norm(V - V2, axis=1).max() < 1e-10
    # and pixel -> direction -> pixel on a grid over the detector
    gx, gy = np.meshgrid(np.linspace(0, RES[0] - 1, 21), np.linspace(0, RES[1] - 1, 17))
    g = np.column_stack([gx.ravel(), gy.ravel()])
    Vg, okg = model.unproject(g, theta)
    assert okg.all()
    assert np.abs(model.project(Vg, theta) - g).max() < 1e-8


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_jacobian_against_central_differences(model):
    theta = example(model)
    V = directions(model, 50, theta=theta) * 1.7  # need not be unit
    V = np.vstack([V, [[0.0, 0.0, 2.0], [1e-12, -1e-12, 1.0]]])  # on the axis too
    xy, E, D = model.project_with_jacobian(V, theta)
    assert np.allclose(xy, model.project(V, theta), rtol=0, atol=1e-9)
    for j in range(3):
        h = 1e-6
        dV = np.zeros(3)
        dV[j] = h
        num = (model.project(V + dV, theta) - model.project(V - dV, theta)) / (2 * h)
        assert np.allclose(E[:, :, j], num, rtol=1e-6, atol=1e-5), (model.name, j)
    for j, name in enumerate(model.names):
        h = 1e-4 / np.abs(D[:, :, j]).max()  # moves the farthest pixel by 1e-4 px
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        num = (model.project(V, tp) - model.project(V, tm)) / (2 * h)
        scale = np.abs(num).max() + 1e-30
        assert np.abs(D[:, :, j] - num).max() <= 1e-6 * scale + 1e-7, (model.name, name)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_compiled_kernel_matches_numpy(model):
    theta = example(model)
    V = np.vstack([directions(model, 300, theta=theta) * 0.8, [[0.0, 0.0, 1.0]]])
    xy, E, D = model.project_with_jacobian(V, theta)
    n = len(V)
    xc, Ec, Dc = np.empty((n, 2)), np.empty((n, 2, 3)), np.empty((n, 2, model.n_params))
    model.rows(V, theta, True, xc, Ec, Dc)
    assert np.allclose(xc, xy, rtol=1e-13, atol=1e-9)
    assert np.allclose(Ec, E, rtol=1e-12, atol=1e-9 * np.abs(E).max())
    assert np.allclose(Dc, D, rtol=1e-12, atol=1e-12 * np.abs(D).max())
    xo = np.empty((n, 2))
    model.rows(V, theta, False, xo, Ec[:0], Dc[:0])
    assert np.array_equal(xo, xc)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_beyond_the_field_has_no_pixel(model):
    theta = example(model)
    t = model.max_field_rad + 0.05
    V = np.array([[math.sin(t), 0.0, math.cos(t)], [0.0, 0.0, -1.0]])
    assert np.all(np.isnan(model.project(V, theta)))
    xy = np.empty((2, 2))
    model.rows(V, theta, True, xy, np.empty((2, 2, 3)), np.empty((2, 2, model.n_params)))
    assert np.all(np.isnan(xy))


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_bogus_parameters_are_refused(model):
    theta = example(model)
    with pytest.raises(InputError, match="takes"):
        model.check_theta(theta[:-1])
    bad = theta.copy()
    bad[-1] = np.nan
    with pytest.raises(InputError, match="not finite"):
        model.check_theta(bad)
    bad = theta.copy()
    bad[0] = -1.0
    with pytest.raises(InputError, match="positive"):
        model.check_theta(bad)
    with pytest.raises(InputError, match="no parameter 'zz'"):
        model.theta({"f": 1.0, "u0": 0.0, "v0": 0.0, "zz": 1.0})
    with pytest.raises(InputError, match="missing f"):
        model.theta({"u0": 0.0, "v0": 0.0})
    lo_hi = model.default_bounds(theta[0], RES)
    assert all(lo_hi[n][0] < v < lo_hi[n][1] for n, v in zip(model.names, theta))


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_fold_over_guard(model):
    theta = example(model)
    assert model.fold_over(theta, RES) is None
    # The first radial term alone folds where d(r (1 + c r²))/dr = 1 + 3 c r² = 0: put that at
    # a third of the detector's radial extent.
    folded = theta.copy()
    i = model.names.index(model.radial[0])
    folded[3:] = 0.0
    ext = model.radial_extent(theta, math.hypot(*RES))
    r_fold = ext / 3.0 if model.units[model.radial[0]].startswith("rad") else \
        0.5 * math.hypot(*RES) / 3.0
    folded[i] = -1.0 / (3.0 * r_fold ** 2)
    msg = model.fold_over(folded, RES)
    assert msg is not None and "folds over" in msg and model.name in msg


def test_registry_names_and_errors():
    assert get_camera_model(None).name == "brown"
    with pytest.raises(InputError, match="unknown camera model 'nope'.*brown"):
        get_camera_model("nope")
    for name, m in CAMERA_MODELS.items():
        assert m.name == name
        assert m.names[:3] == ("f", "u0", "v0")
        assert set(m.units) == set(m.names) == set(m.descriptions)
        assert set(m.radial) <= set(m.distortion)
        assert all(set(c) <= set(m.distortion) for c in m.candidates.values())


def test_brown_record_is_the_lab_model_in_pixel_units():
    """The record's Brown and starcal.model.camera with a pixel size of 1 are one function."""
    from starcal.model import camera
    m = get_camera_model("brown")
    theta = example(m)
    V = directions(m, 100)
    x, y = camera.project(V, *theta, 1.0, 1.0)
    assert np.array_equal(m.project(V, theta), np.stack([x, y], axis=-1))
