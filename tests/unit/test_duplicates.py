"""Duplicates found by sorting (sky.data.check_duplicates, close_pairs): the pairs and the
message of the k-d trees they replaced (kept here as the oracle)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from starcal.errors import InputError
from starcal.sky.data import DUPLICATE_PIXEL_PX, DUPLICATE_SKY_DEG, check_duplicates, close_pairs
from starcal.sky.simulate import simulate_sky


def _k_d_trees(m):
    # The check as it was: one k-d tree per kind, the image index an extra coordinate.
    import math

    found = []
    for kind, (pts, tol) in enumerate(((m.catalogue_directions, math.radians(DUPLICATE_SKY_DEG)),
                                       (m.xy, DUPLICATE_PIXEL_PX))):
        aug = np.column_stack([pts, m.image * (4.0 * tol)])
        pairs = cKDTree(aug).query_pairs(tol, output_type="ndarray")
        if len(pairs):
            pairs = np.sort(pairs, axis=1)
            i, j = pairs[:, 0], pairs[:, 1]
            close = (m.image[i] == m.image[j]) & (np.linalg.norm(pts[i] - pts[j], axis=1) < tol)
            found += [(int(m.image[a]), kind, int(a), int(b)) for a, b in pairs[close]]
    if found:
        k, kind, i, j = min(found)
        what = ("catalogue star (same RA/Dec)", "centroid (same x/y)")[kind]
        raise InputError(f"{m.row_label(j)}: the same {what} as {m.row_label(i)}, in image "
                         f"{m.names[k]!r}; each star may be matched once per image")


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
    check_duplicates(m)  # none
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
            _k_d_trees(bad)
            check_duplicates(bad)
            continue
        with pytest.raises(InputError) as want:
            _k_d_trees(bad)
        with pytest.raises(InputError) as got:
            check_duplicates(bad)
        assert str(got.value) == str(want.value)
