"""Starting values for a night-sky calibration from nothing but the resolution (and a rough FOV).

1. Focal length: from ``--fov-deg`` (horizontal field across the width, as plate solvers give
   it) where known; otherwise from the star pairs themselves: the pixel distance of two stars
   over their catalogue angle is ``f`` for a pinhole, so the median ratio over all pairs of an
   image is a rough ``f``, which a 1-D fit of the pair angles then refines.
2. Per image, a pinhole with the principal point at the detector's centre gives sensor-frame
   directions; the rotation that best maps the catalogue directions onto them is Wahba's
   problem, solved by :func:`kabsch` (SVD).
3. Per image, LM refines f and the attitude (pinhole, centre fixed).  Where that fails (a rough
   guess too poor for LM), it is retried from the star pairs' own f, and where a global method
   is registered as ``"woa-lm"``, that is tried too.

The joint start is the median of the per-image focal lengths and each image's refined rotation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from ..errors import InputError
from ..metrics import rms
from ..model.parameters import Parameters
from ..model.sensor import Sensor
from ..solvers import METHODS, lm
from .data import SkyMatches
from .problem import SkyProblem

Array = NDArray[np.float64]

#: A per-image pinhole fit whose RMS exceeds this (px) counts as a failed start: real star
#: matches fit a pinhole to a pixel or two at most (distortion is a few px at the corners).
POOR_START_PX = 20.0
#: The global method tried where LM from the rough guess fails, if registered.
GLOBAL_METHOD = "woa-lm"


def kabsch(s: ArrayLike, c: ArrayLike, weights: ArrayLike | None = None) -> Array:
    """The rotation ``R`` (det +1) minimising ``Σ w |R s_i − c_i|²`` (Wahba's problem).

    Parameters
    ----------
    s, c : array_like, shape (N, 3)
        Unit vectors in the source (celestial) and target (sensor) frames; N >= 2, not all
        parallel.
    weights : array_like, shape (N,), optional

    Returns
    -------
    ndarray, shape (3, 3)
    """
    s = np.asarray(s, dtype=float)
    c = np.asarray(c, dtype=float)
    w = np.ones(len(s)) if weights is None else np.asarray(weights, dtype=float)
    B = (c * w[:, None]).T @ s  # Σ w c sᵀ
    U, _, Vt = np.linalg.svd(B)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return U @ np.diag([1.0, 1.0, d]) @ Vt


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


def focal_from_pairs(matches: SkyMatches, centre: tuple[float, float]) -> float:
    """Pinhole ``f`` in px from the angles between stars of each image (no FOV needed).

    Returns
    -------
    float
        ``f`` minimising the squared differences between the pairs' catalogue angles and their
        angles through a pinhole centred at ``centre``.
    """
    s = matches.directions
    pairs = [np.array(np.triu_indices(int(c), 1)) for c in matches.stars_per_image()]
    idx = [np.flatnonzero(matches.image == k) for k in range(matches.n_images)]
    I = np.concatenate([ix[p[0]] for ix, p in zip(idx, pairs)])
    J = np.concatenate([ix[p[1]] for ix, p in zip(idx, pairs)])
    cat = np.arccos(np.clip(np.sum(s[I] * s[J], axis=1), -1.0, 1.0))
    d = np.hypot(matches.x[I] - matches.x[J], matches.y[I] - matches.y[J])
    ok = (cat > 1e-6) & (d > 1.0)
    if not ok.any():
        raise InputError(f"{matches.source}: no two stars of one image are apart on both the "
                         "sky and the detector; the focal length cannot be estimated")
    f0 = float(np.median(d[ok] / cat[ok]))
    xy = matches.xy

    def mismatch(logf: float) -> float:
        c = pinhole_directions(xy, math.exp(logf), centre)
        a = np.arccos(np.clip(np.sum(c[I[ok]] * c[J[ok]], axis=1), -1.0, 1.0))
        return float(np.sum((a - cat[ok]) ** 2))

    res = minimize_scalar(mismatch, bounds=(math.log(f0) - 0.5, math.log(f0) + 0.5),
                          method="bounded", options={"xatol": 1e-9})
    return float(math.exp(res.x))


def sky_parameters(resolution: tuple[int, int], f: float, free=("f", "u0", "v0"),
                   **values: float) -> Parameters:
    """Intrinsic parameters in pixel units (``Dx = Dy = 1``) with bounds for a sky fit.

    Bounds: f within a factor 2 of ``f`` (the start may be rough); the principal point on the
    detector; distortion as :func:`starcal.model.parameters.default_bounds` gives them for a
    detector of this size in px (radial terms move a point at the full diagonal by at most 5 %
    of its radius, tangential ones by 1 %).
    """
    sensor = Sensor((1.0, 1.0), tuple(resolution), f)
    p = Parameters.nominal(sensor, free)
    p = p.with_bounds(f=(0.5 * f, 2.0 * f))
    return p.replace(**values) if values else p


@dataclass
class SkyStart:
    """Starting values of a joint sky fit.

    Attributes
    ----------
    f : float
        Median of the per-image pinhole focal lengths, px.
    R0 : ndarray, shape (K, 3, 3)
        Per-image rotations celestial -> sensor.
    f_images : ndarray, shape (K,)
        Per-image pinhole focal lengths, px.
    rms_images : ndarray, shape (K,)
        Per-image pinhole RMS, px.
    f_guess : float
        The rough focal length the per-image fits started from, px.
    methods : list of str
        Solver used for each image.
    notes : list of str
    """

    f: float
    R0: Array
    f_images: Array
    rms_images: Array
    f_guess: float
    methods: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def initialise(matches: SkyMatches, resolution: tuple[int, int], fov_deg: float | None = None,
               *, seed: int | None = None) -> SkyStart:
    """Per-image pinhole fits (Kabsch, then LM over f and the attitude) and the joint start.

    Parameters
    ----------
    matches : SkyMatches
    resolution : (int, int)
        Detector (width, height), px.
    fov_deg : float, optional
        Rough horizontal field of view, deg; estimated from star pairs when absent.
    seed : int, optional
        Seed of the global method, where one is needed.
    """
    centre = ((resolution[0] - 1) / 2.0, (resolution[1] - 1) / 2.0)
    f_pairs = focal_from_pairs(matches, centre)
    # A given FOV goes first; the star pairs' own f is the fallback for images where it fails
    # (a FOV off by more than the factor-2 bound of f, say).
    guesses = [focal_from_fov(fov_deg, *resolution), f_pairs] if fov_deg is not None \
        else [f_pairs]
    K = matches.n_images
    R0 = np.empty((K, 3, 3))
    f_img = np.empty(K)
    rms_img = np.empty(K)
    methods, notes = [], []
    rng = np.random.default_rng(seed)
    for k in range(K):
        m = matches.images([k])
        best = None
        for g in guesses:
            prob, res, r, used = _refine_image(m, resolution, g, centre, rng)
            if best is None or r < best[2]:
                best = (prob, res, r, used)
            if r <= POOR_START_PX:
                break
        prob, res, r, used = best
        if not math.isfinite(r) or r > POOR_START_PX:
            notes.append(f"image {m.names[0]!r}: the pinhole start fits only to {r:.3g} px "
                         "(wrong --fov-deg, --resolution or mismatched stars?)")
        f_img[k] = prob.split(res.x)[0][0]
        R0[k] = prob.attitudes(res.x)[0]
        rms_img[k] = r
        methods.append(used)
    if fov_deg is not None and not 0.8 < guesses[0] / float(np.median(f_img)) < 1.25:
        notes.append(f"--fov-deg {fov_deg:g} implies f = {guesses[0]:.0f} px but the stars give "
                     f"{np.median(f_img):.0f} px (a horizontal FOV of "
                     f"{math.degrees(2 * math.atan(resolution[0] / 2 / np.median(f_img))):.2f} deg)")
    return SkyStart(float(np.median(f_img)), R0, f_img, rms_img, guesses[0], methods, notes)


def _refine_image(m: SkyMatches, resolution: tuple[int, int], f_guess: float,
                  centre: tuple[float, float], rng: np.random.Generator):
    """Kabsch then LM over f and the attitude of one image; the global method where LM fails."""
    Rk = kabsch(m.directions, pinhole_directions(m.xy, f_guess, centre))
    prob = SkyProblem(m, sky_parameters(resolution, f_guess, free=("f",)), Rk[None])
    res = lm.solve(prob, prob.x0())
    used = "lm"
    r = _rms_of(prob, res)
    if (not res.success or r > POOR_START_PX) and GLOBAL_METHOD in METHODS:
        res2 = METHODS[GLOBAL_METHOD].solve(prob, prob.x0(), rng=rng)
        r2 = _rms_of(prob, res2)
        if r2 < r:
            res, r, used = res2, r2, GLOBAL_METHOD
    return prob, res, r, used


def _rms_of(prob: SkyProblem, res) -> float:
    return rms(prob.pixel_residuals(res.x)) if np.isfinite(res.cost) else math.inf
