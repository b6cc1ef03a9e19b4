"""The calibration result: what the runner returns for every method and every kind of data.

Covariance rule (one for lab and sky): ``cov = s² (JᵀJ)⁻¹`` at the solution, ``J`` the
Jacobian of the weighted residuals with respect to the whole free vector and
``s² = Σ r² / (2N − P)`` the residual variance (so the stderr are right whatever the unknown
noise level, provided the model is right; for a robust loss both come from the unflagged points
only, which is how the robust estimate scatters: measured on 100 clean simulated skies, the
stderr then match the scatter of f, u0, v0, q1 as least squares' do).  The calibration parameters' block of it is
reported, with their correlations; nuisance parameters (night-sky attitudes) get their standard
errors.  Directions the data do not determine (singular values below ``1e-12`` of the largest,
on unit-norm columns) get infinite stderr and a line in :attr:`CalibrationResult.warnings`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np
from numpy.typing import NDArray

from ..metrics import ARCSEC_PER_RAD, angles_between, rms
from ..model.parameters import DESCRIPTIONS, Parameters
from ..model.sensor import Sensor
from ..solvers.covariance import covariance_from_jacobian, dense_covariance

if TYPE_CHECKING:
    from ..solvers.result import SolverResult

Array = NDArray[np.float64]



class ReadOnlyDict(dict):
    """A dict that refuses changes: a frozen result's mappings.

    A dict still (``json.dumps``, ``isinstance(d, dict)``), and it pickles, copies and
    ``dataclasses.asdict``-s as one, so results cross process boundaries.
    """

    def _refuse(self, *args, **kwargs):
        raise TypeError("a calibration result's mapping is read-only: copy it (dict(...)) to "
                        "change it")

    __setitem__ = __delitem__ = __ior__ = _refuse
    clear = pop = popitem = setdefault = update = _refuse

    def __reduce__(self):
        return (type(self), (dict(self),))


@dataclass(frozen=True)
class CalibrationResult:
    """A calibrated sensor with its uncertainties and the fit's diagnostics, lab or sky.

    Attributes
    ----------
    method : str
    kind : str
        ``"lab"`` or ``"sky"``.
    data : LabData or SkyMatches
        The measurements fitted.
    sensor : Sensor
    parameters : Parameters
        Fitted calibration parameters, with the free flags and bounds used.
    units : dict[str, str]
        Unit of each reported parameter (mm for the lab; pixel units on the sky, where f is in
        px, q1 in px⁻², ...).
    params : dict[str, float]
        Every reported parameter's value by MODEL.md name (the keys of ``units``), then any
        calibration-level parameters beyond the camera model (the night sky's
        ``refraction_constant`` and zenith, where fitted; ``problem.extra_names``).
    stderr : dict[str, float]
        Standard error of each free calibration parameter.
    free_names : tuple of str
        The free calibration parameters: the order of ``covariance`` and ``correlation``
        (camera parameters, then the extra ones).
    covariance, correlation : ndarray, shape (Pc, Pc)
    residuals : ndarray, shape (N, 2)
        Unweighted ``x̂ − x`` in px.
    rms_px : float
        Reprojection RMS in px (MODEL.md §5).
    angles_arcsec : ndarray, shape (N,)
        Angle between each point's model direction and its centroid's direction through the
        fitted intrinsics, arcsec.
    rms_arcsec : float
        Their RMS.
    sigma_px : float
        Noise implied by the residuals, ``sqrt(Σ r² / (2N − P))`` (in px where the weights are
        1; see :attr:`weight_source`).
    n_points : int
    n_free : int
        P, all free parameters (with the nuisance ones): what the degrees of freedom count.
    cost : float
        ``0.5 Σ r²`` of the weighted (for a robust loss: transformed) residuals.
    bic : float
        ``2N ln(Σ r² / 2N) + P ln(2N)`` of the (unflagged, for a robust loss) residuals.
    x : ndarray, shape (P,)
        The free vector.
    jac : ndarray, shape (2N, P), or None
        The Jacobian at ``x`` where the solver held it (None for a block problem, whose dense
        Jacobian is never formed, and for solvers without one).
    status : int
        The solver's (:data:`starcal.solvers.result.STATUS`), or 7 where it converged but the
        diagnosis found the answer not believable.
    message : str
    success : bool
        The solver met its convergence criterion *and* the answer passed the diagnosis (noise-
        like residuals, no outliers deciding it, nothing on a bound).
    nit, nfev, njev : int
    time_s : float
        Wall time of the solve.
    info : object or None
        The solver's own record (see :class:`~starcal.solvers.result.SolverResult`).
    warnings : tuple of str
    loss : str
        ``"linear"`` (least squares), ``"huber"`` or ``"cauchy"``.
    loss_scale : float or None
        The robust loss's scale, px (None for least squares).
    flagged : ndarray of bool, shape (N,)
        Points beyond :attr:`outlier_threshold` robust σ.
    outlier_threshold : float
        The flag threshold in robust σ, :func:`starcal.core.robust.flag_threshold` of N: pure
        Gaussian noise gets any point flagged with probability
        :data:`~starcal.core.robust.FALSE_ALARM_RATE`.
    robust_sigma_px : float
        Robust (MAD) σ of the pixel residuals, px.
    outliers : tuple
        The flagged points' records (:class:`~starcal.lab.data.LabOutlier`,
        :class:`~starcal.sky.data.SkyOutlier`).
    weights : ndarray, shape (N,)
        The per-point weights the fit used (ones where unweighted).
    weight_source : str or None
        Where the weights came from (:func:`starcal.core.checks.default_weights`): "given",
        "sigma", "frames" or None (unweighted).  It says what ``sigma_px`` means.
    seed : int or None
        The seed the method's random numbers came from; with the same data and options it
        reproduces the result.
    diagnosis : Diagnosis or None
        The checks of :mod:`starcal.core.diagnosis` (None where the caller skipped them).
    details : Details or None
        The kind's own part (:class:`starcal.core.details.Details`: the night sky's
        :class:`~starcal.sky.details.SkyDetails`, with the attitudes and per-image figures);
        None where the kind has none (the lab).  ``sky`` is its former name.
    """

    method: str
    kind: str
    data: Any = field(repr=False)
    sensor: Sensor
    parameters: Parameters
    units: dict[str, str]
    params: dict[str, float]
    stderr: dict[str, float]
    free_names: tuple[str, ...]
    covariance: Array = field(repr=False)
    correlation: Array = field(repr=False)
    residuals: Array = field(repr=False)
    rms_px: float
    angles_arcsec: Array = field(repr=False)
    rms_arcsec: float
    sigma_px: float
    n_points: int
    n_free: int
    cost: float
    bic: float
    x: Array = field(repr=False)
    jac: Array | None = field(repr=False)
    status: int
    message: str
    success: bool
    nit: int
    nfev: int
    njev: int
    time_s: float
    info: Any = field(repr=False)
    warnings: tuple[str, ...]
    loss: str
    loss_scale: float | None
    flagged: NDArray[np.bool_] = field(repr=False)
    outlier_threshold: float
    robust_sigma_px: float
    outliers: tuple
    weights: Array = field(repr=False)
    weight_source: str | None
    seed: int | None
    diagnosis: Any = field(default=None, repr=False)
    details: Any = field(default=None, repr=False)

    @property
    def sky(self) -> Any:
        """The former name of :attr:`details` (deprecated)."""
        warnings.warn("CalibrationResult.sky is deprecated; use .details", DeprecationWarning,
                      stacklevel=2)
        return self.details

    def __post_init__(self) -> None:
        # Frozen all the way down: the mappings become read-only views and the arrays
        # read-only, so that a result cannot be edited by accident (copy to change one).
        for name in ("units", "params", "stderr"):
            object.__setattr__(self, name, ReadOnlyDict(getattr(self, name)))
        for name in ("covariance", "correlation", "residuals", "angles_arcsec", "x", "jac",
                     "flagged", "weights"):
            a = getattr(self, name)
            if isinstance(a, np.ndarray):
                a = a.view()
                a.flags.writeable = False
                object.__setattr__(self, name, a)

    def __setstate__(self, state: dict) -> None:
        # Unpickled (or deep-copied): numpy restores arrays writable; read-only again.
        self.__dict__.update(state)
        self.__post_init__()

    # -- derived --------------------------------------------------------------------------
    @property
    def n_flagged(self) -> int:
        """How many points the fit flags as outliers."""
        return int(np.count_nonzero(self.flagged))

    @property
    def rms_unflagged_px(self) -> float:
        """Reprojection RMS of the points not flagged, px: a robust fit's headline (the flagged
        points' residuals would dominate :attr:`rms_px`).  :attr:`rms_px` without flags, and
        where every point is flagged."""
        fl = np.asarray(self.flagged, dtype=bool)
        if not fl.any() or fl.all():
            return self.rms_px
        return rms(np.asarray(self.residuals)[~fl])

    @property
    def rms_unflagged_arcsec(self) -> float:
        """The RMS angle of the points not flagged, arcsec (see :attr:`rms_unflagged_px`)."""
        fl = np.asarray(self.flagged, dtype=bool)
        if not fl.any() or fl.all():
            return self.rms_arcsec
        a = np.asarray(self.angles_arcsec, dtype=float)[~fl]
        return float(math.sqrt(np.nanmean(a ** 2))) if np.isfinite(a).any() else math.nan

    def rms_headline(self) -> str:
        """The headline RMS as text: over the points not flagged with all points' beside it
        where the fit flags some (``"RMS 0.14115 px = 5.66 arcsec over the 199 stars not
        flagged (0.56741 px over all 200)"``), else over every point."""
        noun = self.data.point_noun
        where = f" {self.details.where()}" if self.details is not None and \
            self.details.where() else ""
        n_fl = self.n_flagged
        if 0 < n_fl < self.n_points:
            return (f"RMS {self.rms_unflagged_px:.5f} px = {self.rms_unflagged_arcsec:.3g} "
                    f"arcsec over the {self.n_points - n_fl} {noun}s not flagged{where} "
                    f"({self.rms_px:.5f} px = {self.rms_arcsec:.3g} arcsec over all "
                    f"{self.n_points}, {n_fl} flagged)")
        return (f"RMS {self.rms_px:.5f} px = {self.rms_arcsec:.3g} arcsec over "
                f"{self.n_points} {noun}s{where}")

    @property
    def rms(self) -> float:
        """Alias of :attr:`rms_px` (the name of starcal 0.1)."""
        return self.rms_px

    @property
    def converged(self) -> bool:
        """The solver met its convergence criterion (whatever the diagnosis says)."""
        return self.success or self.status == 7

    @property
    def weighted(self) -> bool:
        """Whether the points were weighted."""
        return self.weight_source is not None

    @property
    def sigma_is_scale(self) -> bool:
        """``sigma_px`` is a dimensionless scale of given σ (≈ 1 when they are right)."""
        return self.weight_source in ("given", "sigma")

    @property
    def noise_px(self) -> float:
        """Per-axis centroid noise in px implied by the unflagged residuals, whatever the weights.

        ``RMS_in² = σ² (2 N_in − P) / N_in`` at the optimum (MODEL.md §5).
        """
        r = self.residuals[~self.flagged]
        n = len(r)
        if 2 * n <= self.n_free:
            return math.nan
        return float(math.sqrt(np.sum(r * r) / (2 * n - self.n_free)))

    @property
    def noise_per_frame_px(self) -> float | None:
        """Per-axis noise of one frame, px, where each point is a mean of ``n_frames`` frames.

        ``sqrt(Σ n_i |r_i|² / (2 N_in − P))`` over the unflagged points (a mean of ``n`` frames
        has σ²/n), whatever the weights: the figure new data of any frame count can be judged
        by (:func:`starcal.lab.validation.validate`).  None without frame counts.
        """
        frames = getattr(self.data, "n_frames", None)
        if frames is None:
            return None
        keep = ~self.flagged
        r = self.residuals[keep]
        n = len(r)
        if 2 * n <= self.n_free:
            return math.nan
        nf = np.asarray(frames, dtype=float)[keep]
        return float(math.sqrt(np.sum(nf * np.sum(r * r, axis=1)) / (2 * n - self.n_free)))

    def strongly_correlated(self, threshold: float = 0.95) -> list[tuple[str, str, float]]:
        """Pairs of free parameters whose |correlation| exceeds ``threshold``."""
        out = []
        n = self.free_names
        for i in range(len(n)):
            for j in range(i + 1, len(n)):
                c = self.correlation[i, j]
                if abs(c) > threshold:
                    out.append((n[i], n[j], float(c)))
        return out

    def table(self, truth: Mapping[str, float] | None = None) -> str:
        """The parameter table as text: value ± stderr and unit (and the truth, if given)."""
        return parameter_table(self.params, self.stderr, self.units, truth)

    def summary(self) -> str:
        """One paragraph: method, convergence, RMS, evaluations, time."""
        state = "converged" if self.success else "DID NOT CONVERGE"
        if self.sigma_is_scale:
            noise = f"weighted residual scale {self.sigma_px:.4f} (1 when the given σ are right)"
        elif self.weight_source == "frames":
            noise = (f"implied per-frame centroid noise {self.sigma_px:.5f} px (positions "
                     "weighted by √n_frames)")
        else:
            noise = f"implied centroid noise {self.sigma_px:.5f} px"
        if not self.success and self.converged:
            state = "converged, but NOT BELIEVABLE"
        d = self.details
        breakdown = d.parameter_breakdown(self) if d is not None else ""
        free = f"{self.n_free} free parameters" + (f" ({breakdown})" if breakdown else "")
        return (f"method {self.method}: {state} ({self.message}); {self.rms_headline()}, "
                f"{free}; {noise}; {self.nit} iterations, "
                f"{self.nfev} evaluations, {self.njev} Jacobians, {self.time_s * 1e3:.1f} ms")


def parameter_table(params: Mapping[str, float], stderr: Mapping[str, float],
                    units: Mapping[str, str], truth: Mapping[str, float] | None = None) -> str:
    """Value ± stderr and unit per parameter (and the truth with the error in stderr, if given)."""
    head = f"{'parameter':<10} {'value':>16} {'± stderr':>12}  {'unit':<6}"
    if truth is not None:
        head += f" {'truth':>16} {'error/stderr':>12}"
    lines = [head, "-" * len(head)]
    for name, v in params.items():
        se = stderr.get(name)
        se_txt = f"{se:12.3g}" if se is not None else f"{'(fixed)':>12}"
        line = f"{name:<10} {v:16.9g} {se_txt}  {units.get(name, ''):<6}"
        if truth is not None:
            t = truth.get(name, math.nan)
            z = (v - t) / se if se and math.isfinite(se) else math.nan
            line += f" {t:16.9g} {z:12.2f}" if se is not None else f" {t:16.9g}"
        lines.append(line)
    return "\n".join(lines)


def build_result(method: str, problem, solved, res: "SolverResult", time_s: float, *,
                 assessment, loss: str, loss_scale: float | None, seed: int | None,
                 weight_source: str | None, notes: tuple[str, ...] = (),
                 uncertainties: bool = True) -> CalibrationResult:
    """Wrap a solver's answer: parameters, covariance, residuals, angles, outliers.

    Parameters
    ----------
    method : str
    problem : CalibrationProblem
        The plain (least-squares) problem.
    solved : CalibrationProblem
        The problem the solver minimised (``problem``, or its robust wrapper).
    res : SolverResult
    time_s : float
    assessment : starcal.core.robust.Assessment
        The outliers and, for a robust fit, the inlier residual variance that replaces
        ``Σr²/(2N − P)``.
    loss, loss_scale, seed, weight_source
        Recorded as given.
    notes : tuple of str
        Warnings from before the solve (the night sky's start).
    uncertainties : bool
        Compute the covariance; False leaves it (and the stderr) NaN.
    """
    x = np.asarray(res.x, dtype=float)
    # Solvers that end in LM already hold the residuals (and, dense, the Jacobian) at x.
    r = res.fun if res.fun is not None else solved.residuals(x)
    m, P = problem.n_residuals, problem.n_free
    ssq = float(r @ r)
    dof = m - P
    s2 = ssq / dof if dof > 0 else math.nan
    if assessment.inlier_s2 is not None:
        s2 = assessment.inlier_s2
    warnings: list[str] = list(notes)  # (parameters on their bounds: the diagnosis says so)
    # A robust fit's covariance: least squares' rule over the points it did not flag (the
    # Cauchy estimate scatters like least squares on the inliers; the transformed Jacobian
    # with the inliers' s² would overstate every stderr by 10-15 %).  The problem computes it
    # (a block problem from its reduced system, never a dense Jacobian).
    robust_fit = loss != "linear"
    pc_all = problem.parameters.n_free + len(problem.extra_names)
    if uncertainties:
        cov, nuisance_sd = problem.covariance(
            x, s2, warnings, keep=~assessment.flags.flagged if robust_fit else None,
            jac=None if robust_fit else res.jac)
    else:
        cov, nuisance_sd = np.full((pc_all, pc_all), math.nan), np.full(P - pc_all, math.nan)
    sd = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    pc = problem.parameters.n_free
    params = problem.parameters.with_free_values(x[:pc])
    extra = problem.extra_values(x)
    free_names = tuple(problem.parameters.free_names) + tuple(problem.extra_names)
    resid = assessment.residuals
    # A problem whose points are seen through more than one camera (sessions at several
    # temperatures) measures its own angles; the rest through the result's parameters.
    own = getattr(problem, "angular_errors", None)
    angles = (own(x) if own is not None else
              angular_errors(problem.data.x, problem.data.y, params, problem.directions(x)))
    warnings += assessment.warnings
    flags = assessment.flags
    # Over the points that count (the inliers of a robust fit).
    bic = bic_of(resid * problem.weights[:, None], P,
                 ~flags.flagged if loss != "linear" else None)
    values = {**params.as_dict(), **extra}
    return CalibrationResult(
        method=method, kind=problem.kind, data=problem.data, sensor=problem.sensor,
        parameters=params, units=dict(problem.units),
        params={n: values[n] for n in problem.units},
        stderr=dict(zip(free_names, map(float, sd))),
        free_names=free_names, covariance=cov, correlation=corr,
        residuals=resid, rms_px=rms(resid), angles_arcsec=angles,
        rms_arcsec=float(math.sqrt(np.nanmean(angles ** 2))) if np.isfinite(angles).any()
        else math.nan,
        sigma_px=math.sqrt(s2) if math.isfinite(s2) else math.nan,
        n_points=problem.n_points, n_free=P, cost=0.5 * ssq, bic=bic, x=x, jac=res.jac,
        status=res.status, message=res.message, success=bool(res.success), nit=res.nit,
        nfev=res.nfev, njev=res.njev, time_s=time_s, info=res.info, warnings=tuple(warnings),
        loss=loss, loss_scale=None if loss == "linear" else loss_scale,
        flagged=flags.flagged, outlier_threshold=flags.threshold, robust_sigma_px=flags.sigma_px, outliers=assessment.outliers,
        weights=np.asarray(problem.weights, dtype=float), weight_source=weight_source, seed=seed,
        details=problem.details(x, nuisance_sd, resid, angles))


def bic_of(weighted: Array, n_free: int, keep=None) -> float:
    """``2N ln(Σ r² / 2N) + P ln(2N)``: BIC of a Gaussian with σ unknown.

    Parameters
    ----------
    weighted : ndarray, shape (N, 2)
        Weighted residuals.
    n_free : int
    keep : ndarray of bool, shape (N,), optional
        The points that count (default all).
    """
    r = weighted if keep is None else weighted[keep]
    n2 = 2 * len(r)
    ssq = float(np.sum(r * r))
    return n2 * math.log(ssq / n2) + n_free * math.log(n2) if ssq > 0 and n2 else -math.inf


def angular_errors(x: Array, y: Array, params: Parameters, V: Array) -> Array:
    """Angle (arcsec) between model directions ``V`` (N, 3) and the centroids' directions.

    The centroids ``(x, y)`` (N,) px are unprojected through the intrinsics of ``params``.
    Points where the undistortion fails get NaN.
    """
    V_obs, ok = params.unproject(x, y)
    obs = np.where(ok[:, None], V_obs, np.nan)
    return angles_between(obs, V) * ARCSEC_PER_RAD


__all__ = ["ARCSEC_PER_RAD", "CalibrationResult", "DESCRIPTIONS", "angular_errors",
           "bic_of", "build_result", "covariance_from_jacobian", "dense_covariance",
           "parameter_table"]
