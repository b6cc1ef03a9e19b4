"""sky/init.py: every image's pinhole fit as one block problem (PinholeImages), evaluated by one
compiled pass, against the NumPy formulas it replaced (kept here as the oracle)."""

import numpy as np

from starcal.model.rotations import left_jacobian, random_rotations
from starcal.sky._kernels import attitudes
from starcal.sky.init import PinholeImages
from starcal.sky.simulate import simulate_sky

RES = (1024, 768)


def _numpy(prob: PinholeImages, x):
    # x̂ = cx + f_k V1/V3, ŷ = cy + f_k V2/V3 with V = Exp(w_k) R0_k s; d/d(f_k, w_k).
    X = np.asarray(x, dtype=float).reshape(-1, 4)
    f, w = X[:, 0], np.ascontiguousarray(X[:, 1:])
    R = np.empty((prob.n_images, 3, 3))
    attitudes(w, prob.R0, R, R, False)
    img = prob._img
    V = np.einsum("nij,nj->ni", R[img], prob._s)
    V[~(V[:, 2] > 0)] = np.nan
    ab = V[:, :2] / V[:, 2:3]
    fk = f[img]
    r = np.concatenate([prob._c[0] + fk * ab[:, 0], prob._c[1] + fk * ab[:, 1]]) - prob._obs
    n = prob.n_points
    Jb = np.zeros((2 * n, 4))
    Jb[:n, 0], Jb[n:, 0] = ab[:, 0], ab[:, 1]
    Jl = left_jacobian(w)[img]
    M = np.empty((n, 3, 3))
    V1, V2, V3 = V[:, 0:1], V[:, 1:2], V[:, 2:3]
    M[:, 0] = V3 * Jl[:, 1] - V2 * Jl[:, 2]
    M[:, 1] = -V3 * Jl[:, 0] + V1 * Jl[:, 2]
    M[:, 2] = V2 * Jl[:, 0] - V1 * Jl[:, 1]
    F = (fk / V[:, 2])[:, None]
    Jb[:n, 1:] = F * (M[:, 0] - ab[:, 0:1] * M[:, 2])
    Jb[n:, 1:] = F * (M[:, 1] - ab[:, 1:2] * M[:, 2])
    Jb[~np.isfinite(r)] = 0.0
    return np.where(np.isnan(r), np.inf, r), Jb


def test_pinhole_images_rows_equal_the_numpy_formulas():
    m = simulate_sky(40, 12, 0.1, resolution=RES, seed=5).matches
    rng = np.random.default_rng(1)
    R0 = random_rotations(rng, m.n_images)  # most stars behind the sensor or off-axis
    R0[:20] = np.eye(3)
    prob = PinholeImages(m, R0, 3000.0, ((RES[0] - 1) / 2, (RES[1] - 1) / 2))
    x = prob.x0() + rng.normal(0, 1e-3, prob.n_free)
    ra, Ja = _numpy(prob, x)
    rb, Js, Jb = prob.residuals_and_blocks(x)
    assert np.isinf(ra).any() and Js.shape == (2 * len(m), 0)
    np.testing.assert_array_equal(np.isinf(ra), np.isinf(rb))
    ok = np.isfinite(ra)
    np.testing.assert_allclose(rb[ok], ra[ok], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(Jb, Ja, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(prob.residuals(x), rb)
