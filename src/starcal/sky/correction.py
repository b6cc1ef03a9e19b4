"""A correction on top of a night-sky calibration, chosen by K-fold cross-validation over
images.

As :mod:`starcal.lab.correction` for the sky: the correction (:mod:`starcal.model.correction`)
is fitted to the fit's residuals orthogonal to the intrinsics' columns of its Jacobian
and to one rotation common to every image (beside each image's own attitude, a nuisance that
may follow the field: a field's mean shift
over one image's stars is that image's, and a held-out image's attitude takes it the same
way), the centroids are mapped back through it and the camera refitted by LM
from where it was.  The held-out figures deal whole images into
:data:`~starcal.core.correction.FOLDS` folds (``numpy.random.default_rng(seed)``; fewer
images: one image a fold): each fold's stars are predicted by the intrinsics (and the
correction) trained on the other images, only their own attitudes fitted to them
(:func:`starcal.sky.fit.predict_held_out`).  A fitted refraction is not supported with a
correction (refused), nor one image (no image can be held out).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..core.correction import (FOLDS, Chosen, CorrectionSpec, choose, deal_folds, default_grid,
                               fit_correction)
from ..core.result import CalibrationResult
from ..errors import InputError
from ..model.cameras import get_camera_model
from ..model.correction import Correction
from .data import SkyMatches
from .fit import fit_from_start, predict_held_out
from .problem import SkyProblem


def _start_values(fit: CalibrationResult) -> dict[str, float]:
    model = get_camera_model(fit.parameters.camera_model)
    return {n: fit.params[n] for n in model.names if n != "f" and n in fit.params}


def _refit(m: SkyMatches, resolution, fit: CalibrationResult, weights, R0, *,
           full: bool) -> CalibrationResult:
    return fit_from_start(m, resolution, fit.parameters.free_names, fit.params["f"], R0,
                          values=_start_values(fit), method="lm", seed=fit.seed,
                          weights=weights, loss=fit.loss,
                          loss_scale=fit.loss_scale if fit.loss != "linear" else None,
                          check=full, uncertainties=full,
                          camera_model=fit.parameters.camera_model)


def fit_sky_correction(m: SkyMatches, resolution, fit: CalibrationResult,
                       spec: CorrectionSpec, grid: tuple[int, int], *, full: bool):
    """The correction fitted to ``fit``'s residuals on ``m`` and the camera refitted with it:
    ``(refit, CorrectionFit)``."""
    prob = SkyProblem(m, fit.parameters, fit.details.attitudes, fit.weights)
    _, J = prob.residuals_and_jacobian(prob.x0())
    p_hat = m.xy + fit.residuals
    n_cam = J.shape[1] - 3 * m.n_images
    att = J[:, n_cam:]
    # One rotation of every image at once (a field's common shift and roll) is the camera's
    # frame, not an image's: the surface is kept orthogonal to it too.
    common = att.reshape(len(att), m.n_images, 3).sum(axis=1)
    U, sv, _ = np.linalg.svd(att, full_matrices=False)
    U = U[:, sv > sv[0] * 1e-12]
    intr = J[:, :n_cam] - U @ (U.T @ J[:, :n_cam])  # the intrinsics beside the attitudes
    cf = fit_correction(p_hat, m.xy - p_hat, J, resolution,
                        spline_grid=grid if spec.spline else None, s_curve=spec.s_curve,
                        weights=fit.weights, constrain=np.hstack([intr, common]))
    q = cf.correction.inverse(m.xy)
    corrected = dataclasses.replace(m, x=q[:, 0], y=q[:, 1])
    return _refit(corrected, resolution, fit, fit.weights, fit.details.attitudes,
                  full=full), cf


def sky_residuals(m: SkyMatches, fit: CalibrationResult, correction: Correction | None,
                  weights=None):
    """Measured − predicted (N, 2) px of images' stars under the intrinsics (and correction)
    of ``fit``, each image's attitude fitted to its own stars."""
    if correction is None:
        return -predict_held_out(m, fit.parameters, loss=fit.loss, loss_scale=fit.loss_scale,
                                 weights=weights)
    q = correction.inverse(m.xy)
    mc = dataclasses.replace(m, x=q[:, 0], y=q[:, 1])
    r = predict_held_out(mc, fit.parameters, loss=fit.loss, loss_scale=fit.loss_scale,
                         weights=weights)
    return m.xy - correction.forward(q + r)


def correct_sky(matches: SkyMatches, base: CalibrationResult, spec: CorrectionSpec,
                resolution: tuple[int, int], *, seed: int | None = 0,
                folds: int = FOLDS) -> Chosen:
    """Fit, cross-validate (by images) and (``auto``) choose a correction on top of a sky fit.

    Parameters
    ----------
    matches : SkyMatches
        The matches ``base`` was fitted to (apparent places applied).
    base : CalibrationResult
    spec : CorrectionSpec
        Not ``none``.
    resolution : (int, int)
    seed : int or None
        Of the folds' deal.
    folds : int

    Returns
    -------
    starcal.core.correction.Chosen

    Raises
    ------
    InputError
        One image; a fitted refraction.
    """
    if matches.n_images < 2:
        raise InputError(f"{matches.source}: --correction on the sky needs at least 2 images "
                         "(its held-out figures hold out whole images)")
    if getattr(base.details, "refraction", None) is not None:
        raise InputError("--correction with --refraction fit is not supported: calibrate "
                         "without one of them")
    grid = spec.grid or default_grid(len(matches), resolution)
    # The camera polished by the LM the refits use, so that the shift a correction causes is
    # not the base fit's own stopping short along a flat valley (a principal point against
    # the attitudes).
    base = _refit(matches, resolution, base, base.weights, base.details.attitudes, full=True)
    K = matches.n_images
    k = int(min(folds, K))
    fold = deal_folds(K, k, seed)[matches.image]
    w = base.weights
    R = base.details.attitudes

    def train(mask):
        imgs = np.unique(matches.image[mask])
        return _refit(matches.subset(mask), resolution, base, w[mask], R[imgs], full=False)

    def fit_on(mask, fit, c):
        m = matches if mask is None else matches.subset(mask)
        return fit_sky_correction(m, resolution, fit, c, grid, full=mask is None)

    return choose(spec, base, grid, fold, f"{k}-fold by images", seed, train=train,
                  fit_on=fit_on,
                  predict=lambda mask, fit, c: sky_residuals(matches.subset(mask), fit, c,
                                                             w[mask]))


__all__ = ["correct_sky", "fit_sky_correction", "sky_residuals"]
