"""The pinhole geometry of a sky start: directions through a pinhole and the focal length that
star pairs or a field of view imply (MODEL.md §3 with no distortion, pixel units).

Below :mod:`.init` (the start), :mod:`.problem` (its mirrored-image hint), :mod:`.views` and
:mod:`.consistency`, which all use them.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from ..errors import InputError
from .data import SkyMatches

Array = NDArray[np.float64]

#: Most star pairs the focal length from pairs uses (all pairs of 10,000 images of 20 stars
#: are 1.9 million); beyond it a fixed-seed random sample, so the start stays reproducible.
MAX_PAIRS = 200_000


def _image_pairs(matches: SkyMatches) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    # Every pair of stars within an image (i < j in file order), vectorised over images of
    # equal star counts.
    counts = matches.stars_per_image()
    order = np.argsort(matches.image, kind="stable")
    offs = np.concatenate([[0], np.cumsum(counts)])
    I_parts, J_parts = [], []
    for size in np.unique(counts):
        ks = np.flatnonzero(counts == size)
        a, b = np.triu_indices(int(size), 1)
        base = offs[ks][:, None]
        I_parts.append(order[(base + a).ravel()])
        J_parts.append(order[(base + b).ravel()])
    return np.concatenate(I_parts), np.concatenate(J_parts)


def focal_from_fov(fov_deg: float, width_px: int, height_px: int | None = None) -> float:
    """``f`` in px of a pinhole whose horizontal field across ``width_px`` is ``fov_deg``.

    Raises
    ------
    InputError
        Naming ``--fov-deg``: not a field a star sensor can have (the model takes half-diagonal
        fields up to 80°, :class:`~starcal.model.sensor.Sensor`).
    """
    if not (math.isfinite(fov_deg) and 0 < fov_deg < 179):
        raise InputError(f"--fov-deg {fov_deg!r}: expected a field of view in (0, 179) deg")
    f = (width_px / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    half = math.degrees(math.atan(math.hypot(width_px, height_px or width_px) / 2.0 / f))
    if half > 80.0:
        raise InputError(f"--fov-deg {fov_deg:g}: a {fov_deg:g} deg horizontal field gives a "
                         f"half-diagonal field of {half:.0f} deg; a star sensor's is at most "
                         "80 deg (wrong units?)")
    return f


def pinhole_directions(xy: ArrayLike, f: float, centre: tuple[float, float]) -> Array:
    """Unit sensor-frame directions of pixels (N, 2) through a pinhole; shape (N, 3)."""
    xy = np.asarray(xy, dtype=float)
    V = np.column_stack([xy[:, 0] - centre[0], xy[:, 1] - centre[1], np.full(len(xy), f)])
    return V / np.linalg.norm(V, axis=1, keepdims=True)


def focal_from_pairs(matches: SkyMatches, centre: tuple[float, float],
                     directions=None) -> float:
    """Pinhole ``f`` in px from the angles between stars of each image (no FOV needed).

    Uses every pair of stars of each image, or :data:`MAX_PAIRS` of them drawn with a fixed
    seed where there are more.

    ``directions(xy, f, centre)`` (default :func:`pinhole_directions`) gives the unit
    directions of pixels at a trial f: another camera model's undistorted unprojection (an
    equidistant fisheye's pairs have distance ≈ f × angle as a pinhole's do near the axis).

    Returns
    -------
    float
        ``f`` minimising the squared differences between the pairs' catalogue angles and their
        angles through the model centred at ``centre``.
    """
    s = matches.directions
    if directions is None:
        # The same stars twice in one command (the views check in the catalogue's frame, then
        # the start where no apparent places moved them): the answer of the first, by content.
        key = (hashlib.sha1(np.ascontiguousarray(s).tobytes() + np.ascontiguousarray(
            matches.xy).tobytes() + np.ascontiguousarray(matches.image).tobytes()).digest(),
            tuple(map(float, centre)))
        if _LAST_PAIRS and _LAST_PAIRS[0] == key:
            return _LAST_PAIRS[1]
        f = _focal_from_pairs(matches, s, centre, pinhole_directions)
        _LAST_PAIRS[:] = [key, f]
        return f
    return _focal_from_pairs(matches, s, centre, directions)


#: The last pinhole answer of :func:`focal_from_pairs`: [key, f].
_LAST_PAIRS: list = []


def _focal_from_pairs(matches: SkyMatches, s, centre, directions) -> float:
    I, J = _image_pairs(matches)
    if I.size > MAX_PAIRS:
        pick = np.sort(np.random.default_rng(0).choice(I.size, MAX_PAIRS, replace=False))
        I, J = I[pick], J[pick]
    cat = np.arccos(np.clip(np.sum(s[I] * s[J], axis=1), -1.0, 1.0))
    d = np.hypot(matches.x[I] - matches.x[J], matches.y[I] - matches.y[J])
    ok = (cat > 1e-6) & (d > 1.0)
    if not ok.any():
        raise InputError(f"{matches.source}: no two stars of one image are apart on both the "
                         "sky and the detector; the focal length cannot be estimated")
    f0 = float(np.median(d[ok] / cat[ok]))
    I, J, cat = I[ok], J[ok], cat[ok]
    xy = matches.xy

    def mismatch(logf: float) -> float:
        c = directions(xy, math.exp(logf), centre)
        a = np.arccos(np.clip(np.sum(c[I] * c[J], axis=1), -1.0, 1.0))
        return float(np.nansum((a - cat) ** 2)) if np.isfinite(a).any() else math.inf

    res = minimize_scalar(mismatch, bounds=(math.log(f0) - 0.5, math.log(f0) + 0.5),
                          method="bounded", options={"xatol": 1e-9})
    return float(math.exp(res.x))
