"""The correction record (starcal.model.correction) and its fit (starcal.core.correction)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starcal.core.correction import (default_grid, fit_correction, improvement_test,
                                     parse_correction, roughness)
from starcal.errors import InputError
from starcal.model.correction import Correction, SCurveCorrection, SplineSurface

RES = (1024, 768)


def _surface(seed=0, grid=(6, 5), scale=0.3):
    rng = np.random.default_rng(seed)
    return SplineSurface(RES, scale * rng.standard_normal((grid[1], grid[0], 2)))


def _pixels(n=400, seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.5, -0.5], [RES[0] - 0.5, RES[1] - 0.5], (n, 2))


def test_the_basis_is_a_partition_of_unity_and_gives_the_value():
    s = _surface()
    xy = _pixels()
    B = s.basis(xy)
    assert np.allclose(B.sum(axis=1), 1.0, atol=1e-12)
    assert (B >= -1e-15).all()
    c = s.coefficients.reshape(-1, 2)
    assert np.allclose(B @ c, s.value(xy), atol=1e-12)


def test_a_constant_surface_is_constant_and_the_gradient_matches_differences():
    const = SplineSurface(RES, np.broadcast_to([0.1, -0.2], (5, 6, 2)).copy())
    assert np.allclose(const.value(_pixels()), [0.1, -0.2], atol=1e-12)
    s = _surface()
    xy = _pixels(50)
    _, g = s.value_and_gradient(xy)
    h = 1e-4
    for j in (0, 1):
        e = np.zeros(2)
        e[j] = h
        num = (s.value(xy + e) - s.value(xy - e)) / (2 * h)
        assert np.allclose(g[..., j], num, atol=1e-8)


def test_forward_and_inverse_are_inverses_to_1e_12_px():
    c = Correction("spline+s-curve", _surface(), SCurveCorrection((0.03, -0.02)))
    p = _pixels()
    assert np.abs(c.inverse(c.forward(p)) - p).max() < 1e-12
    m = _pixels(seed=2)
    assert np.abs(c.forward(c.inverse(m)) - m).max() < 1e-12


def test_an_s_curve_that_folds_over_and_a_bad_grid_are_refused():
    with pytest.raises(InputError, match="folds over"):
        SCurveCorrection((0.2, 0.0))
    with pytest.raises(InputError, match="nx, ny >= 4"):
        SplineSurface(RES, np.zeros((3, 6, 2)))
    with pytest.raises(InputError, match="exactly its parts"):
        Correction("spline", None, SCurveCorrection((0.01, 0.01)))


def test_json_round_trip_and_bad_json():
    c = Correction("spline+s-curve", _surface(), SCurveCorrection((0.03, -0.02)),
                   {"smoothing": 1.5})
    back = Correction.from_json(c.to_json(), "f.json")
    p = _pixels()
    assert np.array_equal(back.forward(p), c.forward(p))
    assert back.info["smoothing"] == 1.5
    assert Correction.from_json(None) is None
    with pytest.raises(InputError, match="f.json: correction.kind"):
        Correction.from_json({"kind": "polynomial"}, "f.json")
    bad = c.to_json()
    bad["spline"]["coefficients_px"] = [[1, 2]]
    with pytest.raises(InputError, match="f.json: correction"):
        Correction.from_json(bad, "f.json")
    bad = c.to_json()
    bad["s_curve"]["amplitude_px"] = ["a", 1]
    with pytest.raises(InputError, match="f.json: correction"):
        Correction.from_json(bad, "f.json")


@pytest.mark.parametrize("text, kind, grid", [
    (None, "none", None), ("none", "none", None), ("auto", "auto", None),
    ("spline", "spline", None), ("spline:8x6", "spline", (8, 6)), ("s-curve", "s-curve", None),
    ("spline+s-curve", "spline+s-curve", None), ("spline:5x5+s-curve", "spline+s-curve", (5, 5)),
])
def test_parse_correction(text, kind, grid):
    s = parse_correction(text)
    assert (s.kind, s.grid) == (kind, grid)


@pytest.mark.parametrize("text", ["spline:3x3", "spline:8", "bogus", "s-curve+spline", ""])
def test_parse_correction_refuses(text):
    with pytest.raises(InputError, match="--correction"):
        parse_correction(text)


def test_roughness_vanishes_on_affine_fields_only():
    # The thin-plate-like penalty: second differences along x, y and across.
    R = roughness((6, 5))
    j, i = np.mgrid[0:5, 0:6]
    for f in (np.ones_like(i), i, j, 2 * i - 3 * j):
        v = f.ravel().astype(float)
        assert abs(v @ R @ v) < 1e-9
    for f in (i ** 2, j ** 2, i * j):
        v = f.ravel().astype(float)
        assert v @ R @ v > 1.0


def test_default_grid_follows_the_points_and_the_aspect():
    assert default_grid(100, RES) == (4, 4)
    assert default_grid(100000, RES) == (10, 10)
    nx, ny = default_grid(800, (2048, 1024))
    assert nx > ny


def test_the_fit_recovers_a_surface_orthogonal_to_the_camera_and_leaves_the_rest():
    # r = a field in the basis + a term the "camera" (J: shift and scale) can express + noise:
    # the fit takes the field (its part beside J) and leaves J's part alone.
    rng = np.random.default_rng(4)
    xy = _pixels(3000, seed=5)
    n = len(xy)
    truth = _surface(seed=6, grid=(6, 5), scale=0.2)
    u = (xy - 512) / 512
    J = np.zeros((2 * n, 3))
    J[:n, 0] = 1.0
    J[n:, 1] = 1.0
    J[:n, 2], J[n:, 2] = u[:, 0], u[:, 1]
    f = truth.value(xy)
    fv = np.concatenate([f[:, 0], f[:, 1]])
    Uj = np.linalg.qr(J)[0]
    fv_perp = fv - Uj @ (Uj.T @ fv)  # what J cannot express of the field
    noise = 0.01 * rng.standard_normal(2 * n)
    y = fv_perp + noise
    r = np.column_stack([y[:n], y[n:]])
    cf = fit_correction(xy, r, J, RES, spline_grid=(6, 5), s_curve=False)
    v = cf.correction.spline.value(xy)
    vv = np.concatenate([v[:, 0], v[:, 1]])
    assert np.abs(J.T @ vv).max() < 1e-8 * n  # orthogonal to the camera's columns
    # Its error against the orthogonal part is of the noise's size (edf / 2N of it).
    err = np.sqrt(np.mean((vv - fv_perp) ** 2))
    assert err < 0.01 * math.sqrt(cf.edf / (2 * n)) * 2, (err, cf.edf)
    assert abs(cf.sigma_px / 0.01 - 1) < 0.05


def test_improvement_test_figures():
    rng = np.random.default_rng(0)
    e0 = rng.standard_normal((1000, 2))
    out = improvement_test(e0, 0.5 * e0)
    assert out["significant"] and out["held_out_rms_with_px"] < out["held_out_rms_without_px"]
    out = improvement_test(e0, e0 + 0.01 * rng.standard_normal((1000, 2)))
    assert not out["significant"]
