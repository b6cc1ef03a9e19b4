"""Joint night-sky calibration: shared intrinsics and every image's attitude in one fit.

:func:`fit_sky` is the front door (validate, initialise, solve through the runner);
:func:`fit_from_start` runs one solve from given starting values (model selection and
cross-validation reuse it); :func:`leave_one_image_out` is the cross-validated error of a model.
Every fit is a :class:`~starcal.core.result.CalibrationResult` (``result.details`` holds the
attitudes and per-image figures), made by the same runner as the lab's.

Units: pixel units throughout (``Dx = Dy = 1``): f, u0, v0 in px, q1 in px⁻², q2 in px⁻⁴,
p1, p2 in px⁻¹; angles in rad inside, arcsec in reports.

Covariance: the one rule (:mod:`starcal.solvers.covariance`) over every free parameter, intrinsics
and attitudes; the intrinsics' block is reported.  It is the linearised (Cramér-Rao) value: in
simulations like the real matches (5 images x 24 stars, σ 0.15 px) it covers f, u0, v0, q1 as
stated, but with q2, p1, p2 free as well the stderr of u0, v0, p1, p2 come out 10-20 % too
small, because the principal point trades with each image's tilt nonlinearly; at σ 0.05 px
they are right to a few %.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import math

import numpy as np

from ..core import robust
from ..core.checks import (check_equations, check_finite, check_on_detector, check_sigma,
                           default_weights, quiet_numpy, require_names, require_resolution,
                           require_type, resolve_seed)
from ..core.crossval import CrossValidation
from ..core.result import CalibrationResult
from ..core.runner import run, solve_only
from ..errors import InputError
from ..model.cameras import get_camera_model
from ..model.parameters import Parameters, as_names
from ..model.sensor import Sensor
from ..solvers import lm
from .consistency import judge_images
from .data import SkyMatches, vector_to_radec
from ..model.rotations import batched_kabsch, vector_from_rotation
from .init import SkyStart, initialise, sky_parameters
from .problem import SKY_FREE, SkyProblem
from .refraction import START_CONSTANT_RAD, Refraction, fibonacci_sphere

#: Fewest stars an image may have: 3 attitude parameters need 2 stars, and 4 leave every image
#: at least 5 equations towards the shared intrinsics (and a held-out image a real test).
MIN_STARS_PER_IMAGE = 4
#: Up to this many images cross-validation holds out one image at a time; above it, the
#: images are dealt into :data:`IMAGE_FOLDS` folds (module docstring).
LOIO_MAX_IMAGES = 20
#: Folds of the K-fold cross-validation by images.
IMAGE_FOLDS = 10
#: Folds of the cross-validation of one image by its stars (an all-sky frame).
STAR_FOLDS = 10
#: The zenith search of ``--refraction fit``: candidates on the sphere, the most a zenith may
#: be from any image's boresight (deg), LM iterations per candidate, images it uses at most.
ZENITH_CANDIDATES = 1000
ZENITH_MAX_DEG = 80.0
ZENITH_SEARCH_ITER = 15
ZENITH_SEARCH_IMAGES = 50


def model_free(distortion: Iterable[str] = (), principal_point: bool = True,
               camera_model: str | None = None) -> tuple[str, ...]:
    """Free intrinsics of a model: f, (u0, v0), and the named distortion terms of the camera
    model (Brown by default)."""
    dist = get_camera_model(camera_model).distortion
    d = as_names(distortion)
    bad = [n for n in d if n not in dist]
    if bad:
        raise InputError(f"unknown distortion term(s) {', '.join(bad)}; expected some of "
                         f"{', '.join(dist)}")
    return ("f",) + (("u0", "v0") if principal_point else ()) + tuple(
        n for n in dist if n in d)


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
    few = np.flatnonzero(counts < MIN_STARS_PER_IMAGE)
    if few.size:
        k = int(few[0])
        first = int(np.argmax(matches.image == k))
        raise InputError(f"{matches.row_label(first)}: image {matches.names[k]!r} has only "
                         f"{counts[k]} matched star(s); each image needs at least "
                         f"{MIN_STARS_PER_IMAGE} (drop it, or match more stars)")
    check_equations(matches, n_intrinsic + 3 * matches.n_images,
                    f" ({n_intrinsic} intrinsic + 3 per image)")
    check_finite(matches, ("x", "y", "ra", "dec"))
    check_sigma(matches)
    check_on_detector(matches.x, matches.y, sky_sensor(resolution), matches.row_label)
    line = np.flatnonzero(~spread_per_image(matches))
    if line.size:
        k = int(line[0])
        first = int(np.argmax(matches.image == k))
        raise InputError(f"{matches.row_label(first)}: the stars of image "
                         f"{matches.names[k]!r} lie on one line; they fix neither its "
                         "attitude nor the distortion")


def spread_per_image(matches: SkyMatches):
    """Whether each image's stars span a plane on the detector, shape (K,) of bool.

    :func:`starcal.core.checks.spread_in_two_dimensions` of every image at once: the singular
    values of the centred centroids are the square roots of the scatter matrix's eigenvalues,
    so ``s_min > 1e-3 s_max`` is ``λ_min > 1e-6 λ_max`` (sums per image by ``bincount``).
    """
    img, K = matches.image, matches.n_images
    n = np.bincount(img, minlength=K).astype(float)
    mx = np.bincount(img, matches.x, K) / n
    my = np.bincount(img, matches.y, K) / n
    dx, dy = matches.x - mx[img], matches.y - my[img]
    sxx = np.bincount(img, dx * dx, K)
    syy = np.bincount(img, dy * dy, K)
    sxy = np.bincount(img, dx * dy, K)
    half_tr = 0.5 * (sxx + syy)
    disc = np.sqrt(np.maximum(0.25 * (sxx - syy) ** 2 + sxy * sxy, 0.0))
    lmax, lmin = half_tr + disc, half_tr - disc
    return (lmax > 0) & (lmin > 1e-6 * lmax)


def fit_from_start(matches: SkyMatches, resolution: tuple[int, int], free: Iterable[str],
                   f: float, R0, *, values: Mapping[str, float] | None = None,
                   method: str = "lm", seed: int | None = None,
                   options: Mapping[str, Any] | None = None, weights=None,
                   loss: str = "linear", loss_scale: float | None = None,
                   notes: tuple[str, ...] = (), refraction: Refraction | None = None,
                   check: bool = True, uncertainties: bool = True,
                   camera_model: str | None = None) -> CalibrationResult:
    """One joint solve from a focal length ``f`` (px), rotations ``R0`` (K, 3, 3) and optional
    further intrinsic start ``values``; distortion starts at zero unless given.  The bounds
    are those of ``f`` (:func:`~starcal.sky.init.sky_parameters`) even where ``values`` gives
    another start for f.

    ``weights`` default to 1/σ where the matches give σ; ``refraction`` (its values the start)
    adds the refraction constant and zenith to the fit; ``check`` (the runner's diagnosis) and
    ``uncertainties`` (the covariance) may be skipped where only the answer is used (the
    training fits of cross-validation); the rest goes to :func:`starcal.core.runner.run`.
    """
    problem, source = _problem_from_start(matches, resolution, free, f, R0, values, weights,
                                          refraction, camera_model)
    return run(problem, method, seed=seed, options=options, loss=loss, loss_scale=loss_scale,
               weight_source=source, notes=notes, check=check, uncertainties=uncertainties)


def _problem_from_start(matches, resolution, free, f, R0, values, weights, refraction,
                        camera_model):
    # The problem of fit_from_start, and where its weights came from.
    params = sky_parameters(resolution, f, free=as_names(free), camera_model=camera_model)
    if values:  # (f among them too: the bounds stay those of the f above)
        params = params.replace(**dict(values))
    w, source = default_weights(matches, weights)
    return SkyProblem(matches, params, R0, w, sensor=sky_sensor(resolution, f),
                      refraction=refraction), source


@dataclass(frozen=True)
class Trained:
    """A training fit's answer, all that cross-validation reads of it.

    Attributes
    ----------
    parameters : Parameters
        The fitted intrinsics.
    attitudes : ndarray, shape (K, 3, 3)
        The fitted rotations, reference frame -> sensor.
    refraction : Refraction or None
        The fitted refraction (held), where fitted.
    loss : str
    loss_scale : float or None
        px (None for least squares).
    converged : bool
        The solver met its convergence criterion.
    """

    parameters: Parameters
    attitudes: np.ndarray
    refraction: Refraction | None
    loss: str
    loss_scale: float | None
    converged: bool


def train_from_start(matches: SkyMatches, resolution: tuple[int, int], free: Iterable[str],
                     f: float, R0, *, method: str = "lm", seed: int | None = None,
                     weights=None, loss: str = "linear", loss_scale: float | None = None,
                     refraction: Refraction | None = None, camera_model: str | None = None,
                     warm: tuple[Mapping[str, float], Any] | None = None) -> Trained:
    """:func:`fit_from_start` without the result around the answer (the runner's
    :func:`~starcal.core.runner.solve_only`): the same solve, for a training fit of
    cross-validation, whose parameters alone are used.

    ``warm``, the full fit's intrinsics (name -> value) and these images' attitudes (K, 3, 3),
    starts a robust loss's LM refinement (:func:`starcal.core.robust.solve_robust`'s
    ``refine_x0``); the least-squares stage still runs from ``f`` and ``R0``, so the loss scale
    is the refit's own.  Least squares ignores it: with gross mismatches and many distortion
    terms its optimum need not be unique (measured: a warm start of 5 images with the full
    Brown model reached another minimum, 1.6 px away on a held-out star), so it keeps the
    refit's start.
    """
    problem, _ = _problem_from_start(matches, resolution, free, f, R0, None, weights,
                                     refraction, camera_model)
    x_ref = None
    if warm is not None and loss != "linear":
        values, R = warm
        x_ref = problem.x0()
        x_ref[:problem.n_intrinsic] = problem.parameters.replace(**dict(values)).pack()
        x_ref[problem.n_calibration:] = vector_from_rotation(
            np.asarray(R) @ np.swapaxes(problem.R0, 1, 2)).reshape(-1)
    res, scale = solve_only(problem, method, seed=seed, loss=loss, loss_scale=loss_scale,
                            refine_x0=x_ref)
    x = np.asarray(res.x, dtype=float)
    ref = problem.refraction_of(x)
    return Trained(problem.parameters.with_free_values(x[:problem.n_intrinsic]),
                   problem.attitudes(x), None if ref is None else ref.held(), loss,
                   None if loss == "linear" else scale, bool(res.success))


@quiet_numpy
def fit_sky(matches: SkyMatches, resolution: tuple[int, int], free: Iterable[str] | None = None,
            *, fov_deg: float | None = None, method: str = "lm", seed: int | None = None,
            options: Mapping[str, Any] | None = None, start: SkyStart | None = None,
            loss: str = "linear", loss_scale: float | None = None,
            weights=None, refraction: Refraction | str | None = None,
            camera_model: str | None = None, check_data: bool = True) -> CalibrationResult:
    """Calibrate from night-sky matches: validate, initialise (see :mod:`.init`), solve.

    Parameters
    ----------
    matches : SkyMatches
        With apparent places applied where known (:mod:`.apparent`): the attitudes then map
        their frame to the sensor.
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
    refraction : "fit" or Refraction, optional
        ``--refraction fit``: fit the refraction constant and the zenith with the intrinsics,
        from :func:`find_refraction` ("fit") or from the given start.
    camera_model : str, optional
        A :data:`starcal.model.cameras.CAMERA_MODELS` name (default ``"brown"``); ``free``
        then names its parameters.
    check_data : bool
        False where the caller has run :func:`check_sky_data` on these matches for at least
        as many free intrinsics (a model selection, a workflow: the data are checked once).

    Raises
    ------
    InputError
        See :func:`check_sky_data`; an unknown method or distortion term.
    """
    require_type(matches, SkyMatches, "fit_sky(matches)")
    resolution = require_resolution(resolution, "fit_sky(resolution)")
    model = get_camera_model(camera_model)
    free = model_free() if free is None else require_names(free, "fit_sky(free)")
    unknown = [n for n in free if n not in model.names]
    if unknown:
        raise InputError(f"cannot estimate {', '.join(unknown)} from the sky with the "
                         f"{model.name} camera model; choose among {', '.join(model.names)}")
    if not model.accepts_method(method):
        raise InputError(f"method {method!r} does not take the {model.name} camera model; "
                         f"it takes {', '.join(model.methods)}")
    if check_data:
        check_sky_data(matches, resolution, len(free))
    seed = resolve_seed(seed)
    start = start or initialise(matches, resolution, fov_deg, seed=seed,
                                camera_model=model.name)
    opts = dict(method=method, seed=seed, loss=loss, loss_scale=loss_scale, weights=weights,
                camera_model=model.name)
    if isinstance(refraction, str):
        if refraction != "fit":
            raise InputError(f"refraction {refraction!r}: expected 'fit' or none")
        refraction = find_refraction(matches, resolution, free, start, **opts)
    fit = fit_from_start(matches, resolution, free, start.f, start.R0, options=options,
                         notes=tuple(start.notes), refraction=refraction, **opts)
    # An image the robust fit all but rejected keeps a meaningless attitude: not a success.
    return judge_images(fit, resolution)


def find_refraction(matches: SkyMatches, resolution: tuple[int, int], free: Iterable[str],
                    start: SkyStart, *, method: str = "lm", seed: int | None = None,
                    loss: str = "linear", loss_scale: float | None = None, weights=None,
                    group=None, camera_model: str | None = None,
                    plain: CalibrationResult | None = None) -> Refraction:
    """The start of ``--refraction fit``: the zenith and refraction constant nearest the data.

    A fit without refraction gives the intrinsics and attitudes; then every candidate zenith
    (:data:`ZENITH_CANDIDATES` on the sphere, within :data:`ZENITH_MAX_DEG` of every image's
    boresight) runs :data:`ZENITH_SEARCH_ITER` LM iterations from it with R = 60″ (on at most
    :data:`ZENITH_SEARCH_IMAGES` images drawn with ``seed``, with the plain fit's loss), and
    the cheapest is the start.  The refraction's pull on the stars is small beside the
    attitudes', so LM from a single guess finds the zenith only when it starts near it.

    Parameters
    ----------
    matches, resolution, free, start
        As for :func:`fit_sky`.
    method, seed, loss, loss_scale, weights
        Of the plain fit.
    group : array_like of int, shape (K,), optional
        Each image's zenith group (images taken together share a zenith); default one group.
        The search places every group's zenith at the same candidate.
    plain : CalibrationResult, optional
        The fit without refraction where the caller has it (:func:`fit_sky` of these
        matches, ``free``, ``start``, loss and weights): the same solve, not run twice.

    Returns
    -------
    Refraction
        Free, with the start values.
    """
    free = as_names(free)
    K = matches.n_images
    group = np.zeros(K, dtype=np.int64) if group is None else np.asarray(group, np.int64)
    G = int(group.max()) + 1
    if plain is None:
        plain = fit_from_start(matches, resolution, free, start.f, start.R0, method=method,
                               seed=seed, loss=loss, loss_scale=loss_scale, weights=weights,
                               check=False, uncertainties=False, camera_model=camera_model)
    R_fit = plain.details.attitudes
    cand = fibonacci_sphere(ZENITH_CANDIDATES)
    near = np.all(cand @ R_fit[:, 2, :].T > math.cos(math.radians(ZENITH_MAX_DEG)), axis=1)
    cand = cand[near] if near.any() else cand
    rng = np.random.default_rng(seed)
    images = (np.sort(rng.choice(K, ZENITH_SEARCH_IMAGES, replace=False))
              if K > ZENITH_SEARCH_IMAGES else np.arange(K))
    sel = np.isin(matches.image, images)
    sub = matches.images(images)
    w_all, _ = default_weights(matches, weights)
    w = None if w_all is None else w_all[sel]
    params = plain.parameters
    best = None
    for Z in cand:
        ra, dec = vector_to_radec(Z)
        ref = Refraction(START_CONSTANT_RAD, np.tile([float(ra), float(dec)], (G, 1)),
                         group[images])
        prob = SkyProblem(sub, params, R_fit[images], w, refraction=ref)
        solved = (prob if plain.loss == "linear" else
                  robust.RobustProblem(prob, plain.loss, plain.loss_scale * prob.weights))
        res = lm.solve(solved, prob.x0(), max_iter=ZENITH_SEARCH_ITER)
        if np.isfinite(res.cost) and (best is None or res.cost < best[0]):
            best = (res.cost, prob.refraction_of(res.x))
    if best is None:
        raise InputError(f"{matches.source}: no zenith puts every star above the horizon; "
                         "--refraction fit needs images of the sky above about 10 deg altitude")
    return Refraction(best[1].constant_rad, best[1].zenith, group)


def splits_stars(n_images: int, camera_model: str | None = None) -> bool:
    """Whether one image is cross-validated by its stars: an all-sky frame (a fisheye model,
    past 90° off the axis) holds enough stars on its own; a narrow one is judged by BIC."""
    return n_images == 1 and get_camera_model(camera_model).max_field_rad > math.pi / 2


def cross_validation_scheme(n_images: int, camera_model: str | None = None) -> tuple[str, int]:
    """The scheme and its number of folds for ``n_images``: leave-one-image-out up to
    :data:`LOIO_MAX_IMAGES`, :data:`IMAGE_FOLDS`-fold by images above; one all-sky image
    (:func:`splits_stars`) :data:`STAR_FOLDS`-fold by its stars."""
    if splits_stars(n_images, camera_model):
        return "k-fold by stars", STAR_FOLDS
    if n_images <= LOIO_MAX_IMAGES:
        return "leave-one-image-out", n_images
    return "k-fold by images", IMAGE_FOLDS


def cross_validate_images(matches: SkyMatches, resolution: tuple[int, int],
                          free: Iterable[str], start: SkyStart, *, method: str = "lm",
                          seed: int | None = None, loss: str = "linear",
                          loss_scale: float | None = None, weights=None, inliers=None,
                          refraction: Refraction | None = None,
                          camera_model: str | None = None,
                          warm: CalibrationResult | None = None) -> CrossValidation:
    """Cross-validated reprojection error by images, with the scheme
    :func:`cross_validation_scheme` chooses (its name is ``result.scheme``).

    K-fold deals the images into folds by a random permutation drawn with ``seed``.  See
    :func:`leave_one_image_out` for the rest, and for ``warm``.
    """
    scheme, k = cross_validation_scheme(matches.n_images, camera_model)
    if scheme == "k-fold by stars":
        return _by_stars(matches, resolution, free, start, k, method=method, seed=seed,
                         loss=loss, loss_scale=loss_scale, weights=weights, inliers=inliers,
                         refraction=refraction, camera_model=camera_model, warm=warm)
    if scheme == "leave-one-image-out":
        folds = [np.array([j]) for j in range(matches.n_images)]
    else:
        perm = np.random.default_rng(resolve_seed(seed)).permutation(matches.n_images)
        folds = [np.sort(f) for f in np.array_split(perm, k)]
    return _by_images(matches, resolution, free, start, folds, scheme, method=method,
                      seed=seed, loss=loss, loss_scale=loss_scale, weights=weights,
                      inliers=inliers, refraction=refraction, camera_model=camera_model,
                      warm=warm)


def leave_one_image_out(matches: SkyMatches, resolution: tuple[int, int], free: Iterable[str],
                        start: SkyStart, *, method: str = "lm", seed: int | None = None,
                        loss: str = "linear", loss_scale: float | None = None,
                        weights=None, inliers=None,
                        refraction: Refraction | None = None,
                        camera_model: str | None = None,
                        warm: CalibrationResult | None = None) -> CrossValidation:
    """Cross-validated reprojection error: hold out each image in turn.

    The training start is the median of the training images' own pinhole focal lengths, so
    nothing of the held-out image enters its prediction.  The held-out attitude starts from
    Kabsch on directions through the trained intrinsics and is fitted to the held-out stars
    alone (with the training fit's loss and loss scale, so that a mismatched star does not
    turn the attitude).  With ``refraction`` every training fit fits it too (from that start:
    the full data's zenith, a warm start only) and the held-out images are predicted through
    the trained refraction.

    Parameters
    ----------
    matches, resolution, free, start
        As for :func:`fit_sky`.
    method, seed, loss, loss_scale, weights
        Of the training fits (the same ``seed`` for each).
    inliers : ndarray of bool, shape (N,), optional
        The stars the ``*_inliers_px`` figures count (e.g. those a full robust fit did not flag).
    refraction : Refraction, optional
        Fit the refraction too (``--refraction fit``).
    warm : CalibrationResult, optional
        The full fit of these matches with these free intrinsics, loss and weights: with a
        robust loss, every training fit's robust refinement then starts from its intrinsics
        and its attitudes of the training images rather than from the training data's least-
        squares answer (which still sets the loss scale; :func:`train_from_start`).  Only the
        start moves, not the optimum: the held-out residuals agree with the cold starts' to
        the LM tolerance (tests: 1e-6 px), in fewer iterations.
    """
    if matches.n_images < 2:
        raise InputError(f"{matches.source}: leave-one-image-out needs at least 2 images")
    folds = [np.array([j]) for j in range(matches.n_images)]
    return _by_images(matches, resolution, free, start, folds, "leave-one-image-out",
                      method=method, seed=seed, loss=loss, loss_scale=loss_scale,
                      weights=weights, inliers=inliers, refraction=refraction,
                      camera_model=camera_model, warm=warm)


def _warm_start(warm: CalibrationResult | None, free: tuple[str, ...]):
    # The full fit's intrinsics and attitudes as the training fits' start (leave_one_image_out,
    # ``warm``), or None for the cold start (no usable full fit).
    if warm is None or not warm.converged or not np.isfinite(warm.cost):
        return None
    return {n: float(warm.parameters[n]) for n in free}, warm.details.attitudes


def _by_images(matches, resolution, free, start, folds, scheme, *, method, seed, loss,
               loss_scale, weights, inliers, refraction, camera_model=None,
               warm=None) -> CrossValidation:
    # Each fold's images held out together: trained on the others, predicted with the trained
    # intrinsics (and refraction) and only their own attitudes fitted.
    free = as_names(free)
    hot = _warm_start(warm, free)
    K = matches.n_images
    if K < 2:
        raise InputError(f"{matches.source}: cross-validation by images needs at least 2 "
                         "images")
    w_all, _ = default_weights(matches, weights)
    resid = np.empty((len(matches), 2))
    fold_of = np.empty(K, dtype=np.int64)
    ok = True
    for j, held in enumerate(folds):
        fold_of[held] = j
        train = np.setdiff1d(np.arange(K), held)
        sel_train = ~np.isin(matches.image, held)
        mt = matches.images(train)
        fit = train_from_start(mt, resolution, free, float(np.median(start.f_images[train])),
                               start.R0[train], method=method, seed=seed, loss=loss,
                               loss_scale=loss_scale,
                               weights=None if w_all is None else w_all[sel_train],
                               refraction=None if refraction is None
                               else refraction.for_images(train), camera_model=camera_model,
                               warm=None if hot is None else (hot[0], hot[1][train]))
        ok &= fit.converged
        test = np.flatnonzero(~sel_train)
        trained = fit.refraction
        resid[test] = predict_held_out(
            matches.images(held), fit.parameters, loss=fit.loss, loss_scale=fit.loss_scale,
            weights=None if w_all is None else w_all[test],
            refraction=None if trained is None else refraction_for_held(trained, refraction,
                                                                         held))
    inl = np.ones(len(matches), dtype=bool) if inliers is None else np.asarray(inliers, bool)
    n_free = len(free) + (refraction.n_free if refraction is not None else 0) + 3 * K
    n_train = float(np.mean([len(matches) - np.isin(matches.image, h).sum() for h in folds]))
    return CrossValidation(scheme, len(folds), fold_of[matches.image], resid, inl, bool(ok),
                           n_free, n_train)


def _by_stars(matches, resolution, free, start, k, *, method, seed, loss, loss_scale, weights,
              inliers, refraction, camera_model=None, warm=None) -> CrossValidation:
    # One image (an all-sky frame): its stars dealt into k folds by a permutation drawn with
    # the seed; each fold predicted by the intrinsics and the attitude trained on the others
    # (the held-out stars fit nothing, not even the attitude).
    free = as_names(free)
    hot = _warm_start(warm, free)
    n = len(matches)
    if n < 2 * k:
        raise InputError(f"{matches.source}: one image of {n} stars: cross-validation by "
                         f"stars needs at least {2 * k}")
    perm = np.random.default_rng(resolve_seed(seed)).permutation(n)
    folds = [np.sort(f) for f in np.array_split(perm, k)]
    w_all, _ = default_weights(matches, weights)
    resid = np.empty((n, 2))
    fold_of = np.empty(n, dtype=np.int64)
    ok = True
    for j, held in enumerate(folds):
        fold_of[held] = j
        train = np.ones(n, dtype=bool)
        train[held] = False
        fit = train_from_start(matches.subset(train), resolution, free, start.f, start.R0,
                               method=method, seed=seed, loss=loss, loss_scale=loss_scale,
                               weights=None if w_all is None else w_all[train],
                               refraction=refraction, camera_model=camera_model, warm=hot)
        ok &= fit.converged
        test = matches.subset(~train)
        prob = SkyProblem(test, fit.parameters.with_free(()), fit.attitudes,
                          refraction=fit.refraction)
        resid[held] = prob.pixel_residuals(prob.x0())
    inl = np.ones(n, dtype=bool) if inliers is None else np.asarray(inliers, bool)
    n_free = len(free) + (refraction.n_free if refraction is not None else 0) + 3
    return CrossValidation("k-fold by stars", k, fold_of, resid, inl, bool(ok), n_free,
                           float(n - n / k))


def refraction_for_held(trained: Refraction, full: Refraction, held) -> Refraction:
    """The trained refraction (held) for the held-out images ``held`` (indices into the full
    data): their groups' trained zeniths."""
    return Refraction(trained.constant_rad, trained.zenith, full.group[held], free=False)


def predict_held_out(m: SkyMatches, params: Parameters, *, loss: str = "linear",
                     loss_scale: float | None = None, weights=None,
                     refraction: Refraction | None = None):
    """Residuals (N, 2) px of images' stars with fixed intrinsics, their attitudes fitted.

    The images are independent with the intrinsics fixed, so they are fitted together (one
    block problem without shared parameters: each image's own optimum).  With a robust loss
    each attitude is the robust fit's (scale ``loss_scale`` px), refined from the least-squares
    one; with ``refraction`` (held) the stars are refracted first.
    """
    s = m.directions
    if refraction is not None:
        s = refraction.held().directions(s, m.image, False)[0]
    R = batched_kabsch(s, params.unproject(m.x, m.y)[0], m.image, m.n_images)
    prob = SkyProblem(m, params.with_free(()), R, weights,
                      refraction=None if refraction is None else refraction.held())
    res = lm.solve(prob, prob.x0())
    if loss != "linear" and loss_scale is not None and np.isfinite(res.cost):
        rp = robust.RobustProblem(prob, loss, loss_scale * prob.weights)
        res = lm.solve(rp, res.x)
    return prob.pixel_residuals(res.x)


__all__ = ["IMAGE_FOLDS", "LOIO_MAX_IMAGES", "MIN_STARS_PER_IMAGE", "Trained", "check_sky_data",
           "cross_validate_images", "cross_validation_scheme", "find_refraction",
           "fit_from_start", "fit_sky", "leave_one_image_out", "model_free", "predict_held_out",
           "sky_sensor", "spread_per_image", "train_from_start"]
