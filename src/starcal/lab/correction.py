"""A correction on top of a turntable calibration, chosen by K-fold cross-validation.

:func:`correct_lab` takes a camera fit and a :class:`~starcal.core.correction.CorrectionSpec`:

1. the correction is fitted to the fit's residuals, orthogonal to its Jacobian
   (:func:`starcal.core.correction.fit_correction`; λ by GCV);
2. the measured centroids are mapped back through it (``Correction.inverse``) and the camera
   is refitted by LM from where it was: the camera's parameters move by a small fraction of
   their stderr (reported as ``camera_shift_max_stderr``), its σ and stderr become those of
   the corrected residuals;
3. a K-fold cross-validation (:data:`~starcal.core.correction.FOLDS` folds of the positions,
   dealt by ``numpy.random.default_rng(seed)``) predicts every position from fits to the
   others without and with the correction (steps 1-2 inside the training folds, λ too), and
   :func:`~starcal.core.correction.improvement_test` says whether it helps.

``auto`` tries the surface and the S-curve each on its own and keeps those whose held-out
improvement is significant (the rule of :mod:`starcal.core.correction`); a stated kind is
applied whatever the test says (its figures are recorded all the same).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..core.correction import (FOLDS, Chosen, CorrectionSpec, choose, deal_folds, default_grid,
                               fit_correction)
from ..core.result import CalibrationResult
from ..model.correction import Correction
from .camera_problem import lab_problem
from .data import LabData

#: What :func:`correct_lab` returns (:class:`starcal.core.correction.Chosen`).
LabCorrection = Chosen


def _refit(data: LabData, start: CalibrationResult, weights, *, full: bool = True
           ) -> CalibrationResult:
    # ``full=False``: a training fit of the cross-validation, whose answer alone is used: the
    # same solve, without the diagnosis and the covariance (as the sky's training fits).
    loss_scale = start.loss_scale if start.loss != "linear" else None
    if not full:
        from ..core.runner import run

        problem = lab_problem(data, start.parameters, weights, sensor=start.sensor)
        return run(problem, "lm", seed=start.seed, loss=start.loss, loss_scale=loss_scale,
                   check=False, uncertainties=False)
    from .fit import calibrate

    return calibrate(data, "lm", sensor=start.sensor, parameters=start.parameters,
                     seed=start.seed, weights=weights, loss=start.loss, loss_scale=loss_scale)


def fit_lab_correction(data: LabData, base: CalibrationResult, spec: CorrectionSpec,
                       grid: tuple[int, int], *, full: bool = True):
    """Steps 1-2 on ``data`` from the camera fit ``base``: ``(refit, CorrectionFit)``
    (``full=False``: the refit of a training fold, its answer alone)."""
    prob = lab_problem(data, base.parameters, base.weights, sensor=base.sensor)
    _, J = prob.residuals_and_jacobian(base.x)
    p_hat = prob.predict(base.parameters.unpack(base.x)).T
    cf = fit_correction(p_hat, data.xy - p_hat, J, base.sensor.resolution_px,
                        spline_grid=grid if spec.spline else None, s_curve=spec.s_curve,
                        weights=base.weights)
    m = cf.correction.inverse(data.xy)
    return _refit(dataclasses.replace(data, x=m[:, 0], y=m[:, 1]), base, base.weights,
                  full=full), cf


def lab_residuals(data: LabData, fit: CalibrationResult, correction: Correction | None):
    """Measured − predicted (N, 2) px of ``data`` under a fit (its mounting as fitted) and a
    correction (None: the camera alone)."""
    tp = lab_problem(data, fit.parameters, sensor=fit.sensor)
    p = tp.predict(fit.parameters.unpack(fit.x)).T
    return data.xy - (p if correction is None else correction.forward(p))


def correct_lab(data: LabData, base: CalibrationResult, spec: CorrectionSpec, *,
                seed: int | None = 0, folds: int = FOLDS) -> Chosen:
    """Fit, cross-validate and (``auto``) choose a correction on top of a turntable fit.

    Parameters
    ----------
    data : LabData
        The data ``base`` was fitted to.
    base : CalibrationResult
        The camera fit (any camera model, any method).
    spec : CorrectionSpec
        Not ``none``.
    seed : int or None
        Of the folds' shuffle.
    folds : int

    Returns
    -------
    starcal.core.correction.Chosen
    """
    grid = spec.grid or default_grid(len(data), base.sensor.resolution_px)
    k = int(min(folds, len(data)))
    w = base.weights

    def fit_on(mask, fit, c):
        return fit_lab_correction(data if mask is None else data.subset(mask), fit, c, grid,
                                  full=mask is None)

    return choose(spec, base, grid, deal_folds(len(data), k, seed), f"{k}-fold", seed,
                  train=lambda mask: _refit(data.subset(mask), base, w[mask], full=False),
                  fit_on=fit_on,
                  predict=lambda mask, fit, c: lab_residuals(data.subset(mask), fit, c))


__all__ = ["LabCorrection", "correct_lab", "fit_lab_correction", "lab_residuals"]
