"""Joint night-sky calibration: shared intrinsics and every image's attitude in one fit.

:func:`fit_sky` is the front door (validate, initialise, solve through the runner);
:func:`fit_from_start` runs one solve from given starting values (model selection and
cross-validation reuse it); :func:`leave_one_image_out` is the cross-validated error of a model.
Every fit is a :class:`~starcal.core.result.CalibrationResult` (``result.sky`` holds the
attitudes and per-image figures), made by the same runner as the lab's.

Units: pixel units throughout (``Dx = Dy = 1``): f, u0, v0 in px, q1 in px⁻², q2 in px⁻⁴,
p1, p2 in px⁻¹; angles in rad inside, arcsec in reports.

Covariance: the one rule (:mod:`starcal.core.covariance`) over every free parameter, intrinsics
and attitudes; the intrinsics' block is reported.  It is the linearised (Cramér-Rao) value: in
simulations like the real matches (5 images x 24 stars, σ 0.15 px) it covers f, u0, v0, q1 as
stated, but with q2, p1, p2 free as well the stderr of u0, v0, p1, p2 come out 10-20 % too
small, because the principal point trades with each image's tilt nonlinearly; at σ 0.05 px
they are right to a few %.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

import numpy as np

from ..core import robust
from ..core.checks import (check_equations, check_finite, check_on_detector, check_sigma,
                           default_weights, resolve_seed, spread_in_two_dimensions)
from ..core.crossval import CrossValidation
from ..core.result import CalibrationResult
from ..core.runner import run
from ..errors import InputError
from ..model import camera
from ..model.parameters import DISTORTION, Parameters
from ..model.sensor import Sensor
from ..solvers import lm
from .data import SkyMatches
from .init import SkyStart, initialise, kabsch, sky_parameters
from .problem import SKY_FREE, SkyProblem

#: Fewest stars an image may have: 3 attitude parameters need 2 stars, and 4 leave every image
#: at least 5 equations towards the shared intrinsics (and a held-out image a real test).
MIN_STARS_PER_IMAGE = 4


def model_free(distortion: Iterable[str] = (), principal_point: bool = True) -> tuple[str, ...]:
    """Free intrinsics of a model: f, (u0, v0), and the named distortion terms."""
    d = tuple(distortion)
    bad = [n for n in d if n not in DISTORTION]
    if bad:
        raise InputError(f"unknown distortion term(s) {', '.join(bad)}; expected some of "
                         f"{', '.join(DISTORTION)}")
    return ("f",) + (("u0", "v0") if principal_point else ()) + tuple(
        n for n in DISTORTION if n in d)


def sky_sensor(resolution: tuple[int, int], f: float | None = None) -> Sensor:
    """The detector in pixel units; ``f`` (px) defaults to the larger side (a ~53° field), a
    placeholder that any sensor validation accepts where only the geometry matters."""
    return Sensor((1.0, 1.0), tuple(resolution), float(f if f is not None else max(resolution)))


def check_sky_data(matches: SkyMatches, resolution: tuple[int, int], n_intrinsic: int) -> None:
    """Raise :class:`InputError` for matches no sky calibration can use.

    Checks: a size in the file agrees with ``resolution``; every image has at least
    :data:`MIN_STARS_PER_IMAGE` stars; enough equations for the free parameters; finite values
    and σ; centroids on the detector; stars of an image spread in two dimensions.
    """
    src = matches.source
    if matches.resolution_px is not None and tuple(matches.resolution_px) != tuple(resolution):
        w, h = matches.resolution_px
        raise InputError(f"{src}: the file says the images are {w}x{h} px, but --resolution is "
                         f"{resolution[0]}x{resolution[1]}")
    counts = matches.stars_per_image()
    for k in np.flatnonzero(counts < MIN_STARS_PER_IMAGE):
        first = int(np.flatnonzero(matches.image == k)[0])
        raise InputError(f"{matches.row_label(first)}: image {matches.names[k]!r} has only "
                         f"{counts[k]} matched star(s); each image needs at least "
                         f"{MIN_STARS_PER_IMAGE} (drop it, or match more stars)")
    check_equations(matches, n_intrinsic + 3 * matches.n_images,
                    f" ({n_intrinsic} intrinsic + 3 per image)")
    check_finite(matches, ("x", "y", "ra", "dec"))
    check_sigma(matches)
    check_on_detector(matches.x, matches.y, sky_sensor(resolution), matches.row_label)
    for k in range(matches.n_images):
        idx = np.flatnonzero(matches.image == k)
        if not spread_in_two_dimensions(matches.xy[idx]):
            raise InputError(f"{matches.row_label(int(idx[0]))}: the stars of image "
                             f"{matches.names[k]!r} lie on one line; they fix neither its "
                             "attitude nor the distortion")


def fit_from_start(matches: SkyMatches, resolution: tuple[int, int], free: Iterable[str],
                   f: float, R0, *, values: Mapping[str, float] | None = None,
                   method: str = "lm", seed: int | None = None,
                   options: Mapping[str, Any] | None = None, weights=None,
                   loss: str = "linear", loss_scale: float | None = None,
                   notes: tuple[str, ...] = ()) -> CalibrationResult:
    """One joint solve from a focal length ``f`` (px), rotations ``R0`` (K, 3, 3) and optional
    further intrinsic start ``values``; distortion starts at zero unless given.

    ``weights`` default to 1/σ where the matches give σ; the rest goes to
    :func:`starcal.core.runner.run`.
    """
    params = sky_parameters(resolution, f, free=tuple(free), **dict(values or {}))
    w, source = default_weights(matches, weights)
    problem = SkyProblem(matches, params, R0, w, sensor=sky_sensor(resolution, f))
    return run(problem, method, seed=seed, options=options, loss=loss, loss_scale=loss_scale,
               weight_source=source, notes=notes)


def fit_sky(matches: SkyMatches, resolution: tuple[int, int], free: Iterable[str] | None = None,
            *, fov_deg: float | None = None, method: str = "lm", seed: int | None = None,
            options: Mapping[str, Any] | None = None, start: SkyStart | None = None,
            loss: str = "linear", loss_scale: float | None = None,
            weights=None) -> CalibrationResult:
    """Calibrate from night-sky matches: validate, initialise (see :mod:`.init`), solve.

    Parameters
    ----------
    matches : SkyMatches
    resolution : (int, int)
        Detector (width, height), px.
    free : iterable of str, optional
        Free intrinsics; default the pinhole f, u0, v0 (use :mod:`.select` to choose distortion
        terms from the data).
    fov_deg : float, optional
        Rough horizontal field of view, deg (estimated from the star pairs when absent).
    method : str
        A key of :data:`starcal.solvers.METHODS` that can fit the sky.
    seed : int, optional
        For randomised methods (and the start's fallback); drawn and recorded when None.
    options : mapping, optional
        Solver options.
    start : SkyStart, optional
        Precomputed starting values (:func:`.init.initialise`).
    loss, loss_scale
        Least squares or a robust loss (:mod:`starcal.core.robust`), as for the lab.
    weights : array_like, shape (N,), optional
        Per-star weights; default 1/σ from the matches' ``sigma_px`` where given.

    Raises
    ------
    InputError
        See :func:`check_sky_data`; an unknown method or distortion term.
    """
    free = model_free() if free is None else tuple(free)
    unknown = [n for n in free if n not in SKY_FREE]
    if unknown:
        raise InputError(f"cannot estimate {', '.join(unknown)} from the sky; choose among "
                         f"{', '.join(SKY_FREE)}")
    check_sky_data(matches, resolution, len(free))
    seed = resolve_seed(seed)
    start = start or initialise(matches, resolution, fov_deg, seed=seed)
    return fit_from_start(matches, resolution, free, start.f, start.R0, method=method, seed=seed,
                          options=options, loss=loss, loss_scale=loss_scale, weights=weights,
                          notes=tuple(start.notes))


def leave_one_image_out(matches: SkyMatches, resolution: tuple[int, int], free: Iterable[str],
                        start: SkyStart, *, method: str = "lm", seed: int | None = None,
                        loss: str = "linear", loss_scale: float | None = None,
                        weights=None, inliers=None) -> CrossValidation:
    """Cross-validated reprojection error: hold out each image in turn.

    The training start is the median of the training images' own pinhole focal lengths, so
    nothing of the held-out image enters its prediction.  The held-out attitude starts from
    Kabsch on directions through the trained intrinsics and is fitted to the held-out stars
    alone (with the training fit's loss and loss scale, so that a mismatched star does not
    turn the attitude).

    Parameters
    ----------
    matches, resolution, free, start
        As for :func:`fit_sky`.
    method, seed, loss, loss_scale, weights
        Of the training fits (the same ``seed`` for each).
    inliers : ndarray of bool, shape (N,), optional
        The stars the ``*_inliers_px`` figures count (e.g. those a full robust fit did not flag).
    """
    free = tuple(free)
    K = matches.n_images
    if K < 2:
        raise InputError(f"{matches.source}: leave-one-image-out needs at least 2 images")
    w_all, _ = default_weights(matches, weights)
    resid = np.empty((len(matches), 2))
    ok = True
    for k in range(K):
        train = [j for j in range(K) if j != k]
        sel_train = matches.image != k
        mt = matches.images(train)
        fit = fit_from_start(mt, resolution, free, float(np.median(start.f_images[train])),
                             start.R0[train], method=method, seed=seed, loss=loss,
                             loss_scale=loss_scale,
                             weights=None if w_all is None else w_all[sel_train])
        ok &= fit.converged
        test = np.flatnonzero(matches.image == k)
        resid[test] = predict_held_out(matches.images([k]), fit.parameters, loss=fit.loss,
                                       loss_scale=fit.loss_scale,
                                       weights=None if w_all is None else w_all[test])
    inl = np.ones(len(matches), dtype=bool) if inliers is None else np.asarray(inliers, bool)
    n_free = len(free) + 3 * K
    return CrossValidation("leave-one-image-out", K, matches.image.copy(), resid, inl,
                           bool(ok), n_free, float(len(matches) * (K - 1) / K))


def predict_held_out(m: SkyMatches, params: Parameters, *, loss: str = "linear",
                     loss_scale: float | None = None, weights=None):
    """Residuals (N, 2) px of one image's stars with fixed intrinsics, its attitude fitted.

    With a robust loss the attitude is the robust fit's (scale ``loss_scale`` px), refined from
    the least-squares one.
    """
    R = kabsch(m.directions, camera.unproject(m.x, m.y, *params.intrinsics()).V)
    prob = SkyProblem(m, params.with_free(()), R[None], weights)
    res = lm.solve(prob, prob.x0())
    if loss != "linear" and loss_scale is not None and np.isfinite(res.cost):
        rp = robust.RobustProblem(prob, loss, loss_scale * prob.weights)
        res = lm.solve(rp, res.x)
    return prob.pixel_residuals(res.x)


__all__ = ["MIN_STARS_PER_IMAGE", "check_sky_data", "fit_from_start", "fit_sky",
           "leave_one_image_out", "model_free", "predict_held_out", "sky_sensor"]
