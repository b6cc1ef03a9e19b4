"""Residual maps: cell means for many points (exact arithmetic on a constructed field)."""

import numpy as np
import pytest

from starcal.plots.residuals import MAX_ARROWS, cell_means, residual_map


def test_cell_means_average_each_cell():
    # Two points in each of two cells of a 4-column grid over a 400 x 200 detector (100 px
    # cells): each cell's mean is the average of its two residuals, its centre their centroid.
    xy = np.array([[10.0, 10.0], [30.0, 50.0], [350.0, 150.0], [390.0, 190.0]])
    res = np.array([[1.0, 0.0], [3.0, 2.0], [-1.0, -1.0], [-3.0, 1.0]])
    centres, means, per_cell = cell_means(xy, res, (400, 200), columns=4)
    np.testing.assert_allclose(centres, [[20.0, 30.0], [370.0, 170.0]])
    np.testing.assert_allclose(means, [[2.0, 1.0], [-2.0, 0.0]])
    assert per_cell == 2.0


def test_cell_means_keep_a_systematic_pattern_and_average_the_noise():
    # A radial pattern 0.05 px/100 px plus σ = 0.3 px noise over 100,000 points in 32 x 24
    # cells: ~130 points per cell, so each cell mean's noise is 0.3/√130 = 0.026 px per axis
    # and the pattern (linear) is exact at the cell's centroid; every one of the 1,536 means
    # lies within 0.15 px (5.7σ: a chance of 1e-5 that any does not) of it (seed fixed).
    rng = np.random.default_rng(3)
    w, h = 1024, 768
    xy = rng.uniform([0, 0], [w, h], size=(100_000, 2))
    pattern = lambda p: 5e-4 * (p - [w / 2, h / 2])  # noqa: E731
    res = pattern(xy) + rng.normal(0, 0.3, size=xy.shape)
    centres, means, per_cell = cell_means(xy, res, (w, h))
    assert per_cell == pytest.approx(100_000 / (32 * 24))
    assert np.abs(means - pattern(centres)).max() < 0.15


@pytest.mark.parametrize("n", [MAX_ARROWS - 1, 4 * MAX_ARROWS])
def test_residual_map_draws_few_or_many_points(tmp_path, n):
    rng = np.random.default_rng(4)
    xy = rng.uniform([0, 0], [640, 480], size=(n, 2))
    res = rng.normal(0, 0.1, size=(n, 2))
    flagged = np.zeros(n, bool)
    flagged[:3] = True
    out = tmp_path / "map.png"
    residual_map(out, xy, res, (640, 480), rms=0.14, flagged=flagged)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
