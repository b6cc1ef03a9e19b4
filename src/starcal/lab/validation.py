"""How well a calibration predicts data it was not fitted to: validation and K-fold CV.

Expected held-out error.  For a held-out position ``i`` with centroid noise σ_i per axis, the
prediction error ``e_i = x̂_i − x_i`` of a least-squares fit has (linearised model)

    E|e_i|² = 2 σ_i² + tr(G_i C G_iᵀ)

with ``G_i`` the (2, P) pixel Jacobian of position ``i`` and ``C`` the fit's parameter
covariance: the point's own noise plus the fit's uncertainty propagated to it.  The second term
is why held-out errors exceed in-sample ones (which are *smaller* than σ√2 by the floor's factor
``(2N − P)/(2N)``, MODEL.md §5).  Where the held-out points are spread like the training points,
``Σ_train tr(G_i C G_iᵀ) = σ² P`` exactly, so on average

    E[RMS²_cv] ≈ 2 σ² (1 + P / (2 N_train))

(:func:`expected_cv_rms`).  :func:`cross_validate` reports both that closed form and the
linearised sum evaluated point by point; :func:`validate` the point-by-point one, with the
covariance stored in the calibration file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from ..core.checks import check_noise_px, check_on_detector, default_weights, require_type
from ..core.diagnosis import StatedNoise
from ..core.crossval import CrossValidation
from ..core.robust import Flags, flag_outliers
from ..errors import InputError, InputTypeError
from ..metrics import rms
from .camera_problem import lab_problem
from .data import LabData
from .problem import LabProblem

Array = NDArray[np.float64]

#: ``validate`` says the data do not fit when a misfit as large has a chance below this.
FALSE_ALARM = 1e-3


def expected_cv_rms(sigma_px: float, n_train: float, n_free: int) -> float:
    """Closed-form expected held-out RMS, ``σ sqrt(2 (1 + P / (2 N_train)))`` px."""
    return float(sigma_px * math.sqrt(2.0 * (1.0 + n_free / (2.0 * n_train))))


def _prediction_variance(problem: LabProblem, x: Array, cov: Array) -> Array:
    # tr(G_i C G_iᵀ) per position, px², from the unweighted Jacobian.
    _, J = problem.residuals_and_jacobian(x)
    n = problem.n_points
    q = np.einsum("ij,jk,ik->i", J, cov, J)
    return q[:n] + q[n:]


# -- validation on independent data -----------------------------------------------------------
@dataclass(frozen=True)
class Validation:
    """Reprojection error of a calibration on independent turntable data.

    Attributes
    ----------
    rms : float
        Reprojection RMS over the positions, px.
    residuals : ndarray, shape (N, 2)
        ``x̂ − x``, px.
    n_points : int
    sigma_px : float
        Centroid noise the expectation assumes (NaN where unknown), px.
    expected_rms : float
        ``sqrt(mean(2 σ_i² + tr(G_i C G_iᵀ)))``, px; NaN where σ is unknown.
    flags : Flags
        Positions beyond t(N) robust σ (:func:`starcal.core.robust.flag_outliers`).
    source : str
    chi2 : float
        ``Σ_i |e_i|² / (σ_i² + tr(G_i C G_iᵀ)/2)`` over the unflagged positions (NaN where σ
        is unknown): under the calibration and the noise, about χ² with 2 N_in degrees of
        freedom (the calibration's own error is shared by all points, which this neglects; it
        is small beside σ on any set-up that determines the parameters).  Flagged positions are
        reported as outliers instead.
    p_value : float
        The chance of so large a misfit if the data fit: ``P(χ²_{2 N_in} > chi2)`` where σ is
        given, and ``P(F(2 N_in, ν) > chi2 / 2 N_in)`` where σ is the calibration's own estimate
        with ``ν = 2N − P`` degrees of freedom (its sampling error would otherwise make the
        test fire far more often than stated: measured 2.2 % instead of 0.1 % with χ²).
    sigma_dof : float
        ν (infinite where σ is given).
    """

    rms: float
    residuals: Array
    n_points: int
    sigma_px: float
    expected_rms: float
    flags: Flags
    source: str
    chi2: float = math.nan
    p_value: float = math.nan
    sigma_dof: float = math.inf

    @property
    def fits(self) -> bool | None:
        """Whether the data fit the calibration: ``p_value >= FALSE_ALARM`` (None: σ unknown)."""
        if not math.isfinite(self.p_value):
            return None
        return self.p_value >= FALSE_ALARM

    @property
    def far_below(self) -> bool:
        """The misfit is far *smaller* than the noise implies: ``P(χ² < chi2)`` below
        :data:`FALSE_ALARM` (the stated noise is too large, or the data were in the fit)."""
        n2 = 2 * int((~self.flags.flagged).sum())
        if not math.isfinite(self.chi2) or n2 < 1:
            return False
        dist, scale = _misfit_distribution(n2, self.sigma_dof)
        return float(dist.cdf(self.chi2 / scale)) < FALSE_ALARM

    @property
    def max_residual_px(self) -> float:
        return float(np.hypot(self.residuals[:, 0], self.residuals[:, 1]).max())


def validate(calibration, data: LabData, *,
             sigma_px: float | None = None) -> Validation:
    """Reprojection error of ``calibration`` on turntable ``data`` not used in its fit.

    Parameters
    ----------
    calibration : starcal.calibration.Calibration
        A lab calibration (it must hold the installation angles φ1, φ2, φ3).
    data : LabData
    sigma_px : float, optional
        Centroid noise of one frame per axis, px, as ``calibrate``'s ``noise_px`` (a position
        that averages ``n_frames`` frames has ``sigma_px / sqrt(n_frames)``).  Default: the data's
        ``sigma`` column; else, where the calibration knows its noise of one frame
        (``fit.noise_per_frame_px``) and ``data`` has ``n_frames``, that over
        ``sqrt(n_frames)`` for each position; else the calibration's ``fit.noise_px`` (the
        noise of its own points).

    Raises
    ------
    InputError
        Not a lab calibration; a position off the detector or behind the sensor.
    """
    # Duck-typed (the Calibration type sits above the kinds of problem, in the formats' layer).
    if not callable(getattr(calibration, "lab_parameters", None)):
        hint = ("; make one with Calibration.from_result(result)"
                if hasattr(calibration, "sigma_is_scale") else "")
        raise InputTypeError(f"validate(calibration) must be a Calibration, got "
                             f"{type(calibration).__name__}{hint}")
    require_type(data, LabData, "validate(data)")
    params = calibration.lab_parameters()
    sensor = calibration.sensor
    check_on_detector(data.x, data.y, sensor, data.row_label, "the calibration's", "")
    problem = lab_problem(data, params, sensor=sensor)
    pred = problem.predict(params.values)
    bad = np.flatnonzero(~np.isfinite(pred).all(axis=0))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{data.row_label(i)}: turntable angles ({math.degrees(data.theta1[i]):g}, "
                         f"{math.degrees(data.theta2[i]):g}) deg put the star behind the sensor")
    resid = pred.T - data.xy
    # Degrees of freedom of σ: infinite where it is given, 2N − P of the calibration's own fit
    # where its noise_px is used (an estimate: the test is then an F test, not χ²).
    sigma_dof = math.inf
    check_noise_px(sigma_px, "noise")
    if sigma_px is not None:
        sig = StatedNoise.per_frame(sigma_px, len(data), data.n_frames).sigma_px
    elif data.sigma is not None:
        sig = data.sigma
    else:
        fit = calibration.fit
        per_frame = fit.get("noise_per_frame_px")
        if per_frame is not None and data.n_frames is not None:
            # The calibration's noise of one frame, and each new position's own frame count
            # (its noise_px is that of its own points: means of their frames).
            sig = StatedNoise.per_frame(per_frame, len(data), data.n_frames).sigma_px
        else:
            sig = np.full(len(data), float(fit.get("noise_px") or math.nan))
        if fit.get("n_points") and fit.get("n_free") is not None:
            sigma_dof = 2 * int(fit["n_points"]) - int(fit["n_free"])
    q = np.zeros(len(data))
    cov = _file_covariance(calibration, params.free_names)
    if cov is not None and params.n_free:
        q = _prediction_variance(problem, params.pack(), cov)
    expected = float(math.sqrt(np.mean(2 * sig * sig + q)))
    flags = flag_outliers(resid, resid)
    keep = ~flags.flagged
    chi2 = float(np.sum(np.sum(resid[keep] ** 2, axis=1) / (sig * sig + q / 2)[keep]))
    n2 = 2 * int(keep.sum())
    if not math.isfinite(chi2):
        p = math.nan
    else:
        dist, scale = _misfit_distribution(n2, sigma_dof)
        p = float(dist.sf(chi2 / scale))
    return Validation(rms(resid), resid, len(data), float(np.sqrt(np.mean(sig * sig))),
                      expected, flags, data.source, chi2, p, sigma_dof)


def _misfit_distribution(n2: int, sigma_dof: float):
    """The distribution of ``chi2 / scale`` where the data fit, and ``scale``: χ²(2N_in) with σ
    given, F(2N_in, ν) of ``chi2 / 2N_in`` with σ the calibration's estimate on ν dof."""
    if math.isinf(sigma_dof) or sigma_dof <= 0:
        return stats.chi2(n2), 1
    return stats.f(n2, sigma_dof), n2


def _file_covariance(calibration, names: tuple[str, ...]) -> Array | None:
    # cov = corr ∘ (sd sdᵀ) from the file; None where either is missing or not finite.
    corr = calibration.extra.get("correlation")
    try:
        cn = list(corr["names"])
        m = np.asarray(corr["matrix"], dtype=float)
        sd = np.array([float(calibration.stderr[n]) for n in cn])
    except (KeyError, TypeError, ValueError):
        return None
    if list(names) != cn or m.shape != (len(cn), len(cn)) or not np.isfinite(m).all() \
            or not np.isfinite(sd).all():
        return None
    return m * np.outer(sd, sd)


# -- K-fold cross-validation ------------------------------------------------------------------
def cross_validate(data: LabData, k: int, method: str = "lm", *, seed: int | None = None,
                   full: Any = None, **calibrate_options: Any) -> CrossValidation:
    """K-fold cross-validated reprojection error of a calibration method on ``data``.

    The positions are shuffled with ``numpy.random.default_rng(seed)`` and dealt into ``k``
    folds of sizes differing by at most one; each fold is predicted by a fit to the others.

    Parameters
    ----------
    data : LabData
    k : int
        Folds, ``2 <= k <= N``.
    method : str
    seed : int, optional
        Seeds the shuffle and the fits.
    full : CalibrationResult, optional
        The fit to all of ``data`` with the same options (computed when not given); it supplies
        the noise level of the expectation and the outlier flags.
    **calibrate_options
        Passed to :func:`~starcal.lab.fit.calibrate` (``sensor``, ``parameters``, ``free``,
        ``loss``, ``loss_scale``, ``options``, ``weights``).

    Raises
    ------
    InputError
        ``k`` out of range, or a training set no calibration can use.
    """
    from .fit import calibrate

    n = len(data)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 2 <= k <= n:
        raise InputError(f"cross-validation needs 2 <= K <= {n} (the number of positions), "
                         f"got K = {k!r}")
    k = int(k)
    if full is None:
        full = calibrate(data, method, seed=seed, **calibrate_options)
    # The same weights the full fit used, so that its sigma_px means the same thing here.
    weights = default_weights(data, calibrate_options.get("weights"))[0]
    weights = np.ones(n) if weights is None else weights
    sig = full.sigma_px / weights  # px noise per position implied by the full fit
    rng = np.random.default_rng(seed)
    fold = np.empty(n, dtype=np.int64)
    fold[rng.permutation(n)] = np.arange(n) % k
    resid = np.empty((n, 2))
    q = np.empty(n)
    converged = True
    opts = dict(calibrate_options)
    opts["weights"] = None
    for j in range(k):
        test = fold == j
        train = data.subset(~test)
        opts["weights"] = weights[~test]
        try:
            fit = calibrate(train, method, seed=seed, **opts)
        except InputError as e:
            raise InputError(f"cross-validation fold {j + 1} of {k}: {e}") from None
        converged &= bool(fit.converged)
        tp = lab_problem(data.subset(test), fit.parameters)
        resid[test] = tp.pixel_residuals(fit.x)
        scale = (full.sigma_px / fit.sigma_px) ** 2 if fit.sigma_px > 0 else 1.0
        q[test] = _prediction_variance(tp, fit.x, fit.covariance * scale)
    inl = ~full.flagged
    n_train = n * (k - 1) / k
    sigma_rms = float(np.sqrt(np.mean(sig * sig)))
    return CrossValidation("k-fold", k, fold, resid, inl, bool(converged), full.n_free, n_train,
                           sigma_rms, float(np.sqrt(np.mean((2 * sig * sig + q)[inl]))),
                           expected_cv_rms(sigma_rms, n_train, full.n_free))


__all__ = ["CrossValidation", "Validation", "cross_validate", "expected_cv_rms", "validate"]
