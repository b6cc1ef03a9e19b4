"""Duplicates found by sorting (sky/duplicates.py): the k-d tree's pairs and message."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from starcal.errors import InputError
from starcal.sky.data import check_duplicates
from starcal.sky.duplicates import check_duplicates_sorted, close_pairs
from starcal.sky.simulate import simulate_sky


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_close_pairs_are_the_k_d_trees(seed):
    rng = np.random.default_rng(seed)
    n, tol = 20_000, 1e-3
    img = rng.integers(0, 300, n)
    pts = rng.random((n, 2)) * [1.0, 0.01]  # a thin strip: many pairs within tol
    pairs = close_pairs(pts, img, tol)
    tree = np.sort(cKDTree(np.column_stack([pts, img * 4 * tol])).query_pairs(
        tol, output_type="ndarray"), axis=1)
    same = (img[tree[:, 0]] == img[tree[:, 1]]) & (
        np.linalg.norm(pts[tree[:, 0]] - pts[tree[:, 1]], axis=1) < tol)
    assert len(pairs) > 100
    assert set(map(tuple, pairs)) == set(map(tuple, tree[same]))


def test_same_message_as_check_duplicates():
    m = simulate_sky(30, 10, 0.1, resolution=(1024, 768), seed=3).matches
    check_duplicates_sorted(m)  # none
    sky, px = ("ra", "dec"), ("x", "y")
    # one image's star twice; a centroid; two images (the first named); across images (none)
    for edits in ([(57, 52, sky)], [(201, 205, px)], [(201, 205, px), (57, 52, sky)],
                  [(100, 290, px)]):
        arrays = {c: getattr(m, c).copy() for c in ("ra", "dec", "x", "y")}
        for i, j, cols in edits:
            for c in cols:
                arrays[c][j] = arrays[c][i]
        bad = replace(m, **arrays)
        if m.image[edits[0][0]] != m.image[edits[0][1]]:
            check_duplicates(bad)
            check_duplicates_sorted(bad)
            continue
        with pytest.raises(InputError) as want:
            check_duplicates(bad)
        with pytest.raises(InputError) as got:
            check_duplicates_sorted(bad)
        assert str(got.value) == str(want.value)
