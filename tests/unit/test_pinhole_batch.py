"""The compiled pinhole start (sky/pinhole_batch.py): initialise's problem and start."""

import numpy as np

from starcal.model.rotations import random_rotations
from starcal.sky.init import PinholeImages, initialise
from starcal.sky.pinhole_batch import CompiledPinholeImages, pinhole_start
from starcal.sky.simulate import simulate_sky

RES = (1024, 768)


def test_same_residuals_and_blocks_as_numpy():
    m = simulate_sky(40, 12, 0.1, resolution=RES, seed=5).matches
    rng = np.random.default_rng(1)
    R0 = random_rotations(rng, m.n_images)  # most stars behind the sensor or off-axis
    R0[:20] = np.eye(3)
    args = (m, R0, 3000.0, ((RES[0] - 1) / 2, (RES[1] - 1) / 2))
    a, b = PinholeImages(*args), CompiledPinholeImages(*args)
    x = a.x0() + rng.normal(0, 1e-3, a.n_free)
    ra, _, Ja = a.residuals_and_blocks(x)
    rb, Js, Jb = b.residuals_and_blocks(x)
    assert np.isinf(ra).any() and Js.shape == (2 * len(m), 0)
    np.testing.assert_array_equal(np.isinf(ra), np.isinf(rb))
    ok = np.isfinite(ra)
    np.testing.assert_allclose(rb[ok], ra[ok], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(Jb, Ja, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(b.residuals(x), rb)


def test_same_start_as_initialise():
    m = simulate_sky(300, 15, 0.1, resolution=RES, seed=8).matches
    a, b = initialise(m, RES, seed=1), pinhole_start(m, RES, seed=1)
    np.testing.assert_allclose(b.f_images, a.f_images, rtol=1e-9)
    assert np.max(np.abs(b.R0 - a.R0)) < 1e-9
    assert b.f_guess == a.f_guess and b.notes == a.notes and b.methods == a.methods
    # a FOV 3x off: images fit poorly from it, so initialise's retries decide (its own start)
    a, b = initialise(m, RES, 60.0, seed=1), pinhole_start(m, RES, 60.0, seed=1)
    np.testing.assert_array_equal(b.f_images, a.f_images)
    assert b.notes == a.notes and b.notes
