"""Starting values for a night-sky calibration from nothing but the resolution (and a rough FOV).

1. Focal length: from ``--fov-deg`` (horizontal field across the width, as plate solvers give
   it) where known; otherwise from the star pairs themselves: the pixel distance of two stars
   over their catalogue angle is ``f`` for a pinhole, so the median ratio over all pairs of an
   image is a rough ``f``, which a 1-D fit of the pair angles then refines.
2. Per image, a pinhole with the principal point at the detector's centre gives sensor-frame
   directions; the rotation that best maps the catalogue directions onto them is Wahba's
   problem, solved by :func:`kabsch` (SVD), for every image at once (:func:`batched_kabsch`).
3. Per image, LM refines f and the attitude (pinhole, centre fixed).  The images are
   independent, so all of them are one block problem (:class:`PinholeImages`: no shared
   parameters, a block of (f_k, w_k) per image) that the one LM solves with its block path
   in O(N) per iteration; each image's answer is its own pinhole optimum.  Where an image's
   fit is poor (a rough guess too poor for LM), it is retried from the star pairs' own f, and
   where a global method is registered as ``"woa-lm"``, that is tried too (one image at a
   time).

The joint start is the median of the per-image focal lengths and each image's refined rotation.
Everything is vectorised over images: 10,000 images start in a few seconds (a loop of one LM
per image took 30 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..solvers.problem import BlockLayout, dense_from_blocks, inf_where_nan
from ..errors import InputError
from ..metrics import rms
from ..model.cameras import get_camera_model
from ..model.parameters import Parameters
from ..model.rotations import batched_kabsch, kabsch, rotation_from_vector
from ..model.sensor import Sensor
from ..solvers import METHODS, lm
from .data import SkyMatches
from .pinhole import MAX_PAIRS, focal_from_fov, focal_from_pairs, pinhole_directions
from ._kernels import attitudes, pinhole_rows
from .problem import ATTITUDE_BOUND_RAD, SkyProblem

Array = NDArray[np.float64]

#: A per-image pinhole fit whose RMS exceeds this (px) counts as a failed start: real star
#: matches fit a pinhole to a pixel or two at most (distortion is a few px at the corners).
POOR_START_PX = 20.0
#: The global method tried where LM from the rough guess fails, if registered.
GLOBAL_METHOD = "woa-lm"


def sky_parameters(resolution: tuple[int, int], f: float, free=("f", "u0", "v0"),
                   camera_model: str | None = None, **values: float) -> Parameters:
    """A camera model's parameters in pixel units with bounds for a sky fit (Brown default).

    Start: f, the principal point at the detector's centre, no distortion.  Bounds
    (:meth:`~starcal.model.cameras.record.CameraModel.default_bounds`): f within a factor 2
    of ``f`` (the start may be rough); the principal point on the detector; Brown's distortion
    as :func:`starcal.model.parameters.default_bounds` gives it for a detector of this size in
    px (radial terms move a point at the full diagonal by at most 5 % of its radius,
    tangential ones by 1 %), each other model's as it declares.
    """
    model = get_camera_model(camera_model)
    w, h = resolution
    p = Parameters.for_camera(model, {"f": f, "u0": (w - 1) / 2.0, "v0": (h - 1) / 2.0},
                              model.default_bounds(f, resolution), free)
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
               *, seed: int | None = None, camera_model: str | None = None) -> SkyStart:
    """Per-image pinhole fits (Kabsch, then LM over f and the attitude) and the joint start.

    Parameters
    ----------
    matches : SkyMatches
        Star directions in the frame the attitudes will map (``matches.directions``).
    resolution : (int, int)
        Detector (width, height), px.
    fov_deg : float, optional
        Rough horizontal field of view, deg; estimated from star pairs when absent.
    seed : int, optional
        Seed of the global method, where one is needed.
    camera_model : str, optional
        Brown (default) starts from per-image pinholes as above; another model from its own
        undistorted unprojection (:func:`model_start`), since a pinhole cannot hold a wide
        field.
    """
    model = get_camera_model(camera_model)
    if model.name != "brown":
        return model_start(matches, resolution, model, fov_deg)
    centre = ((resolution[0] - 1) / 2.0, (resolution[1] - 1) / 2.0)
    f_pairs = focal_from_pairs(matches, centre)
    # A given FOV goes first; the star pairs' own f is the fallback for images where it fails
    # (a FOV off by more than the factor-2 bound of f, say).
    guesses = [focal_from_fov(fov_deg, *resolution), f_pairs] if fov_deg is not None \
        else [f_pairs]
    K = matches.n_images
    R0 = np.empty((K, 3, 3))
    f_img = np.full(K, np.nan)
    rms_img = np.full(K, np.inf)
    methods = ["lm"] * K
    notes = []
    todo = np.arange(K)
    for g in guesses:  # every image still poor, at once
        m = matches if todo.size == K else matches.images(todo)
        f_k, R_k, rms_k = _pinhole_all(m, resolution, g, centre)
        better = rms_k < rms_img[todo]
        sel = todo[better]
        f_img[sel], R0[sel], rms_img[sel] = f_k[better], R_k[better], rms_k[better]
        # A start need not be converged to the last digit, only close: an image counts as
        # started where its pinhole fits (the joint fit refines it anyway).
        todo = todo[~(rms_k <= POOR_START_PX)]
        if not todo.size:
            break
    rng = np.random.default_rng(seed)
    hopeless = False
    for k in todo:  # rare: one image at a time, with the global method where LM fails
        if hopeless:
            if not np.isfinite(f_img[k]):  # nothing fitted: the rough guess, Kabsch
                m = matches.images([int(k)])
                f_img[k] = guesses[-1]
                R0[k] = kabsch(m.directions, pinhole_directions(m.xy, f_img[k], centre))
            continue
        m = matches.images([int(k)])
        best = None
        for g in guesses:
            prob, res, r, used = _refine_image(m, resolution, g, centre, rng)
            if best is None or r < best[2]:
                best = (prob, res, r, used)
            if r <= POOR_START_PX:
                break
        prob, res, r, used = best
        if r < rms_img[k] or not np.isfinite(f_img[k]):
            f_img[k] = prob.split(res.x)[0][0]
            R0[k] = prob.attitudes(res.x)[0]
            rms_img[k] = r
            methods[k] = used
        if not math.isfinite(rms_img[k]) or rms_img[k] > POOR_START_PX:
            notes.append(f"image {m.names[0]!r}: the pinhole start fits only to "
                         f"{rms_img[k]:.3g} px (wrong --fov-deg, --resolution or mismatched "
                         "stars?)")
            # Every image poor and the global method no help on the first: the lens, not the
            # start (a fisheye through a pinhole); the others would take minutes for nothing.
            hopeless = todo.size == K and K > 1
            if hopeless:
                notes.append(f"no image fits a pinhole start ({todo.size} of {K}): a wide-field "
                             "lens? try --camera-model kannala-brandt (or auto)")
    if fov_deg is not None and not 0.8 < guesses[0] / float(np.median(f_img)) < 1.25:
        notes.append(f"--fov-deg {fov_deg:g} implies f = {guesses[0]:.0f} px but the stars give "
                     f"{np.median(f_img):.0f} px (a horizontal FOV of "
                     f"{math.degrees(2 * math.atan(resolution[0] / 2 / np.median(f_img))):.2f} deg)")
    return SkyStart(float(np.median(f_img)), R0, f_img, rms_img, guesses[0], methods, notes)


def model_start(matches: SkyMatches, resolution: tuple[int, int], model,
                fov_deg: float | None = None) -> SkyStart:
    """The start of a camera model other than Brown: its own undistorted projection.

    f from ``fov_deg`` (:attr:`~starcal.model.cameras.record.CameraModel.focal_from_fov`)
    or from the star pairs through the model's unprojection; each image's rotation by Kabsch
    on those directions; then one LM over f and every attitude together (the principal point
    at the centre, no distortion), robust to a wide field where a pinhole fails (a 124°
    fisheye started as a pinhole was 50-60 px off per image).  Each image's f is the joint one.
    """
    w, h = resolution
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)

    def directions(xy, f, c):
        t = model.theta({"f": f, "u0": c[0], "v0": c[1]})
        V, ok = model.unproject(np.asarray(xy, dtype=float), t)
        return np.where(ok[:, None], V, np.nan)

    notes = []
    f_pairs = focal_from_pairs(matches, centre, directions)
    f0 = f_pairs
    if fov_deg is not None:
        f_fov = model.focal_from_fov(math.radians(fov_deg) / 2.0, w / 2.0)
        if 0.8 < f_fov / f_pairs < 1.25:
            f0 = f_fov
        else:
            notes.append(f"--fov-deg {fov_deg:g} implies f = {f_fov:.0f} px but the stars give "
                         f"{f_pairs:.0f} px; started from the stars")
    V = directions(matches.xy, f0, centre)
    ok = np.all(np.isfinite(V), axis=1)
    R = batched_kabsch(matches.directions[ok], V[ok], matches.image[ok], matches.n_images)
    prob = SkyProblem(matches, sky_parameters(resolution, f0, free=("f",),
                                              camera_model=model.name), R)
    res = lm.solve(prob, prob.x0())
    f = float(prob.split(res.x)[0][0])
    r = prob.pixel_residuals(res.x)
    with np.errstate(invalid="ignore"):
        rms_k = np.sqrt(np.bincount(matches.image, np.sum(r ** 2, axis=1), matches.n_images)
                        / matches.stars_per_image())
    rms_k[~np.isfinite(rms_k)] = np.inf
    K = matches.n_images
    return SkyStart(f, prob.attitudes(res.x), np.full(K, f), rms_k, f0, ["lm"] * K, notes)


class PinholeImages:
    """Every image's pinhole fit (f_k and attitude, principal point at the centre) as one block
    problem for LM: no shared parameters, a block ``(f_k, w_k)`` of 4 per image.

    Weighted residuals ``(x̂ − x)`` in px, component-major; ``V = Exp(w_k) R0_k s``,
    ``x̂ = cx + f_k V1/V3``, ``ŷ = cy + f_k V2/V3``.  Bounds as :func:`sky_parameters` and
    :class:`~starcal.sky.problem.SkyProblem` give one image's pinhole fit: f within a factor 2
    of the guess, each rotation-vector component within :data:`ATTITUDE_BOUND_RAD`.

    Parameters
    ----------
    matches : SkyMatches
    R0 : ndarray, shape (K, 3, 3)
    f_guess : float
        px.
    centre : (float, float)
        Principal point, px.
    """

    def __init__(self, matches: SkyMatches, R0: Array, f_guess: float,
                 centre: tuple[float, float]):
        K, n = matches.n_images, len(matches)
        self.n_images, self.n_points = K, n
        self.n_free, self.n_residuals = 4 * K, 2 * n
        self._s = np.ascontiguousarray(matches.directions, dtype=float)
        self._img = np.ascontiguousarray(matches.image, dtype=np.int64)
        self._obs = np.concatenate([matches.x, matches.y]).astype(float)
        self._c = np.asarray(centre, dtype=float)
        self.R0 = np.ascontiguousarray(R0, dtype=float)
        b = ATTITUDE_BOUND_RAD
        self.lower = np.tile([0.5 * f_guess, -b, -b, -b], K)
        self.upper = np.tile([2.0 * f_guess, b, b, b], K)
        self.f_guess = f_guess
        self.block_layout = BlockLayout(0, 4, self._img, K)

    def x0(self) -> Array:
        return np.tile([self.f_guess, 0.0, 0.0, 0.0], self.n_images)

    def _rows(self, x, want_jac: bool):
        # One compiled pass (:func:`._kernels.pinhole_rows`): at 10⁶ stars NumPy's took 0.4 s
        # an evaluation, 3.1 s of a 50,000-image pinhole start.
        X = np.asarray(x, dtype=float).reshape(-1, 4)
        f, w = np.ascontiguousarray(X[:, 0]), np.ascontiguousarray(X[:, 1:])
        K, n = self.n_images, self.n_points
        R, Jl = np.empty((K, 3, 3)), np.empty((K, 3, 3))
        attitudes(w, self.R0, R, Jl, want_jac)
        r = np.empty(2 * n)
        Jb = np.empty((2 * n, 4)) if want_jac else np.empty((0, 4))
        pinhole_rows(R, Jl, self._s, self._img, f, self._c, self._obs, want_jac, r, Jb)
        return inf_where_nan(r), Jb

    def residuals(self, x) -> Array:
        return self._rows(x, False)[0]

    def residuals_and_blocks(self, x):
        r, Jb = self._rows(x, True)
        return r, np.zeros((2 * self.n_points, 0)), Jb

    def residuals_and_jacobian(self, x):  # (small problems only: tests)
        r, Js, Jb = self.residuals_and_blocks(x)
        return r, dense_from_blocks(Js, Jb, self._img, self.n_images)


def _pinhole_all(m: SkyMatches, resolution: tuple[int, int], f_guess: float,
                 centre: tuple[float, float]):
    """Kabsch then the joint LM of :class:`PinholeImages`: per image f (K,), rotations
    (K, 3, 3) and RMS px (K,)."""
    R = batched_kabsch(m.directions, pinhole_directions(m.xy, f_guess, centre), m.image,
                       m.n_images)
    prob = PinholeImages(m, R, f_guess, centre)
    res = lm.solve(prob, prob.x0())
    X = res.x.reshape(-1, 4)
    r = prob.residuals(res.x)
    n = prob.n_points
    with np.errstate(invalid="ignore"):
        rms_k = np.sqrt(np.bincount(m.image, r[:n] ** 2 + r[n:] ** 2, m.n_images)
                        / m.stars_per_image())
    rms_k[~np.isfinite(rms_k)] = np.inf
    return X[:, 0].copy(), rotation_from_vector(X[:, 1:]) @ R, rms_k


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
