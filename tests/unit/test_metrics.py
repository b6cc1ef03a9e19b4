"""Tests of starcal.metrics."""

from __future__ import annotations

import numpy as np

from starcal.metrics import angles_between


def test_angles_between_is_numpys_cross_and_norm_to_the_bit():
    # The cross product written out: the same operations as np.cross and np.linalg.norm, in
    # their order, so the same angles to the bit, from arcseconds to right angles, any shape.
    rng = np.random.default_rng(0)
    for shape in [(197, 3), (4, 5, 3), (3,)]:
        U = rng.normal(size=shape)
        for scale in (1e-8, 1e-4, 1.0):
            V = U + scale * rng.normal(size=shape)
            ref = np.arctan2(np.linalg.norm(np.cross(U, V), axis=-1), np.sum(U * V, axis=-1))
            got = angles_between(U, V)
            assert np.shape(got) == np.shape(ref)
            np.testing.assert_array_equal(got, ref)
    assert angles_between([1.0, 0.0, 0.0], [0.0, 2.0, 0.0]) == np.pi / 2
