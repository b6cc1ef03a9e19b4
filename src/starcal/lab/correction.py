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
import math
from typing import Any

import numpy as np

from ..core.correction import (FOLDS, RULE, CorrectionSpec, default_grid, fit_correction,
                               improvement_test)
from ..core.result import CalibrationResult
from ..model.correction import Correction
from .camera_problem import lab_problem
from .data import LabData


@dataclasses.dataclass(frozen=True)
class LabCorrection:
    """The outcome of :func:`correct_lab`.

    Attributes
    ----------
    result : CalibrationResult
        The camera refitted with the correction on (the base fit where none was chosen).
    correction : Correction or None
        With its ``info``: smoothing, cross-validation figures, how it was chosen.
    selection : dict
        Every candidate's cross-validation figures, the rule and the choice (JSON-ready).
    """

    result: CalibrationResult
    correction: Correction | None
    selection: dict[str, Any]

    def summary(self) -> str:
        """Lines for the console: the choice and why."""
        lines = []
        for name, c in self.selection["candidates"].items():
            lines.append(f"correction {name}: held-out RMS {c['held_out_rms_without_px']:.5f} "
                         f"-> {c['held_out_rms_with_px']:.5f} px (t = {c['t']:.2f}, "
                         f"{'significant' if c['significant'] else 'not significant'} at "
                         f"t > {c['threshold_t']:.2f}; {self.selection['folds']}-fold)")
        if self.correction is None:
            lines.append(f"correction: none ({self.selection['why']})")
        else:
            info = self.correction.info or {}
            extra = []
            if self.correction.spline is not None:
                nx, ny = self.correction.spline.grid
                extra.append(f"spline {nx}x{ny}, RMS {self.correction.spline.rms_px():.4f} px, "
                             f"lambda {info.get('smoothing', math.nan):.3g}, "
                             f"{info.get('effective_parameters', math.nan):.1f} effective "
                             "coefficients")
            if self.correction.s_curve is not None:
                ax, ay = self.correction.s_curve.amplitude_px
                se = info.get("s_curve_stderr_px") or [math.nan, math.nan]
                extra.append(f"S-curve A = ({ax:.4f} ± {se[0]:.4f}, {ay:.4f} ± {se[1]:.4f}) px")
            lines.append(f"correction: {self.correction.kind} ({self.selection['why']}): "
                         + "; ".join(extra)
                         + f"; camera parameters moved by at most "
                           f"{info.get('camera_shift_max_stderr', math.nan):.3f} stderr")
        return "\n".join(lines)


def _fit_on(data: LabData, base: CalibrationResult, spec: CorrectionSpec, grid, loss: str):
    """Steps 1-2 on ``data`` from the camera fit ``base``: (refit, CorrectionFit)."""
    from .fit import calibrate

    prob = lab_problem(data, base.parameters, base.weights, sensor=base.sensor)
    _, J = prob.residuals_and_jacobian(base.x)
    p_hat = prob.predict(base.parameters.unpack(base.x)).T
    r = data.xy - p_hat
    cf = fit_correction(p_hat, r, J, base.sensor.resolution_px,
                        spline_grid=grid if spec.spline else None, s_curve=spec.s_curve,
                        weights=base.weights)
    m = cf.correction.inverse(data.xy)
    corrected = dataclasses.replace(data, x=m[:, 0], y=m[:, 1])
    refit = calibrate(corrected, "lm", sensor=base.sensor, parameters=base.parameters,
                      seed=base.seed, weights=base.weights, loss=loss,
                      loss_scale=base.loss_scale if loss != "linear" else None)
    return refit, cf


def _predict(data: LabData, fit: CalibrationResult, correction: Correction | None):
    tp = lab_problem(data, fit.parameters, sensor=fit.sensor)
    p = tp.predict(fit.parameters.unpack(fit.x)).T
    return (p if correction is None else correction.forward(p)) - data.xy


def correct_lab(data: LabData, base: CalibrationResult, spec: CorrectionSpec, *,
                seed: int | None = 0, folds: int = FOLDS) -> LabCorrection:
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
    LabCorrection
    """
    from .fit import calibrate

    loss = base.loss
    grid = spec.grid or default_grid(len(data), base.sensor.resolution_px)
    if spec.kind == "auto":
        cands = [CorrectionSpec("spline", grid), CorrectionSpec("s-curve")]
    else:
        cands = [CorrectionSpec(spec.kind, grid)]
    n = len(data)
    k = int(min(folds, n))
    rng = np.random.default_rng(seed)
    fold = np.empty(n, dtype=np.int64)
    fold[rng.permutation(n)] = np.arange(n) % k
    e0 = np.full((n, 2), np.nan)
    e1 = {c.kind: np.full((n, 2), np.nan) for c in cands}
    for j in range(k):
        test = fold == j
        train = data.subset(~test)
        w = base.weights[~test]
        b = calibrate(train, "lm", sensor=base.sensor, parameters=base.parameters,
                      seed=base.seed, weights=w, loss=loss,
                      loss_scale=base.loss_scale if loss != "linear" else None)
        e0[test] = _predict(data.subset(test), b, None)
        for c in cands:
            refit, cf = _fit_on(train, b, c, grid, loss)
            e1[c.kind][test] = _predict(data.subset(test), refit, cf.correction)
    figures = {c.text: improvement_test(e0, e1[c.kind]) for c in cands}
    if spec.kind == "auto":
        on = [c for c in cands if figures[c.text]["significant"]]
        if not on:
            why = "auto: no candidate lowers the held-out error significantly"
            sel = {"requested": "auto", "chosen": None, "why": why, "rule": RULE, "folds": k,
                   "seed": seed, "candidates": figures}
            return LabCorrection(base, None, sel)
        chosen = CorrectionSpec("spline+s-curve", grid) if len(on) == 2 else on[0]
        why = "auto: " + " and ".join(c.text for c in on) + " lower(s) the held-out error " \
              "significantly"
    else:
        chosen = cands[0]
        why = "requested"
    refit, cf = _fit_on(data, base, chosen, grid, loss)
    shift = _shift_in_stderr(base, refit)
    cv = figures.get(chosen.text)
    if cv is None:  # auto chose both: the combination's own figures
        cv = improvement_test(e0, _cv_with(data, base, chosen, grid, fold, loss))
        figures[chosen.text] = cv
    info = {"requested": spec.text, "chosen_because": why,
            "smoothing": cf.smoothing if chosen.spline else None,
            "smoothing_rule": "generalised cross-validation on the data fitted (in each "
                              "training fold for the held-out figures)",
            "effective_parameters": cf.edf,
            "constraint": "orthogonal over the data to the camera fit's Jacobian (every free "
                          "parameter): the camera model keeps what it can express",
            "camera_shift_max_stderr": shift,
            "cross_validation": {**cv, "folds": k, "seed": seed, "scheme": "k-fold"},
            "rule": RULE}
    if cf.s_curve_stderr_px is not None:
        info["s_curve_stderr_px"] = list(cf.s_curve_stderr_px)
    corr = dataclasses.replace(cf.correction, info=info)
    sel = {"requested": spec.text, "chosen": chosen.text, "why": why, "rule": RULE,
           "folds": k, "seed": seed, "candidates": figures}
    return LabCorrection(refit, corr, sel)


def _cv_with(data, base, spec, grid, fold, loss):
    from .fit import calibrate

    e = np.full((len(data), 2), np.nan)
    for j in range(int(fold.max()) + 1):
        test = fold == j
        train = data.subset(~test)
        b = calibrate(train, "lm", sensor=base.sensor, parameters=base.parameters,
                      seed=base.seed, weights=base.weights[~test], loss=loss,
                      loss_scale=base.loss_scale if loss != "linear" else None)
        refit, cf = _fit_on(train, b, spec, grid, loss)
        e[test] = _predict(data.subset(test), refit, cf.correction)
    return e


def _shift_in_stderr(a: CalibrationResult, b: CalibrationResult) -> float:
    """The largest |Δθ| / stderr between two fits of the same free parameters."""
    out = 0.0
    for name in a.free_names:
        s = a.stderr.get(name)
        if s and math.isfinite(s) and s > 0 and name in b.params:
            out = max(out, abs(b.params[name] - a.params[name]) / s)
    return float(out)


__all__ = ["LabCorrection", "correct_lab"]
