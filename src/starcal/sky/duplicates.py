"""Stars or centroids listed twice in one image, found by sorting instead of a k-d tree.

:func:`check_duplicates_sorted` raises what :func:`starcal.sky.data.check_duplicates` raises
(the same pairs: two stars of one image closer than the tolerance; the same first one named),
in a few vectorised passes: the stars sorted by image, then by their first coordinate; a star
can only be within ``tol`` of the next ones in that order whose first coordinate is within
``tol`` of its own, so pass ``s`` compares every star with the ``s``-th next one and drops the
stars whose ``s``-th next is already too far (or in another image).  Real matches need one or
two passes (10⁶ stars, 20 per image: 2.2 s with the k-d trees, 0.66 s so, mostly the
sorts and the unit vectors).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from .data import DUPLICATE_PIXEL_PX, DUPLICATE_SKY_DEG, SkyMatches

Array = NDArray[np.float64]


def close_pairs(pts: Array, image: NDArray[np.int64], tol: float) -> NDArray[np.int64]:
    """Every pair (i, j), i < j, of points of one image closer than ``tol`` (Euclidean).

    Parameters
    ----------
    pts : ndarray, shape (N, d)
        Points (finite).
    image : ndarray, shape (N,)
        Each point's image.
    tol : float
        Distance, in the points' unit.

    Returns
    -------
    ndarray, shape (M, 2)
        Row indices, each row sorted; in no particular order.
    """
    n = len(pts)
    order = np.lexsort((pts[:, 0], image))
    img, x0 = image[order], pts[order, 0]
    found = []
    i = np.arange(n - 1)
    s = 1
    while i.size:
        j = i + s
        i, j = i[j < n], j[j < n]
        near = (img[j] == img[i]) & (x0[j] - x0[i] < tol)
        i, j = i[near], j[near]
        a, b = order[i], order[j]
        close = np.linalg.norm(pts[a] - pts[b], axis=1) < tol
        if close.any():
            found.append(np.column_stack([a[close], b[close]]))
        s += 1
    if not found:
        return np.empty((0, 2), dtype=np.int64)
    return np.sort(np.concatenate(found), axis=1)


def check_duplicates_sorted(m: SkyMatches) -> None:
    """Raise :class:`InputError` where one image lists the same star or centroid twice: the
    checks and message of :func:`starcal.sky.data.check_duplicates` (module docstring)."""
    if len(m) < 2:
        return
    found = []  # (image, kind, i, j)
    for kind, (pts, tol) in enumerate(((m.catalogue_directions, math.radians(DUPLICATE_SKY_DEG)),
                                       (m.xy, DUPLICATE_PIXEL_PX))):
        pairs = close_pairs(pts, m.image, tol)
        if len(pairs):
            # The first image's first pair, as the k-d tree's min over (image, kind, i, j).
            k = m.image[pairs[:, 0]]
            best = np.lexsort((pairs[:, 1], pairs[:, 0], k))[0]
            found.append((int(k[best]), kind, int(pairs[best, 0]), int(pairs[best, 1])))
    if found:
        k, kind, i, j = min(found)
        what = ("catalogue star (same RA/Dec)", "centroid (same x/y)")[kind]
        raise InputError(f"{m.row_label(j)}: the same {what} as {m.row_label(i)}, in image "
                         f"{m.names[k]!r}; each star may be matched once per image")


__all__ = ["check_duplicates_sorted", "close_pairs"]
