"""The calibration result: what the front door returns for every method."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..metrics import rms
from ..model.parameters import DESCRIPTIONS, PARAMETER_NAMES, UNITS, Parameters
from ..model.sensor import Sensor
from ..solvers.result import SolverResult

Array = NDArray[np.float64]


@dataclass
class CalibrationResult:
    """A calibrated sensor with its uncertainties and the fit's diagnostics.

    Covariance rule: ``cov = s² (JᵀJ)⁻¹`` at the solution, ``J`` the Jacobian of the weighted
    residuals w.r.t. the free parameters and ``s² = Σ r² / (2N − P)`` the residual variance
    (so the stderr are right whatever the unknown noise level, provided the model is right).
    Directions that the data do not determine (singular values below ``1e-12`` of the largest)
    get infinite stderr and a note in :attr:`warnings`.

    Attributes
    ----------
    method : str
    parameters : Parameters
        Fitted values, with the free flags and bounds used.
    sensor : Sensor
    params : dict[str, float]
        Every parameter's value by MODEL.md name, MODEL.md units.
    stderr : dict[str, float]
        Standard error of each free parameter.
    free_names : tuple of str
    covariance, correlation : ndarray, shape (P, P)
        Over the free parameters, in ``free_names`` order.
    residuals : ndarray, shape (N, 2)
        Unweighted ``x̂ − x`` in px.
    rms : float
        Reprojection RMS in px (MODEL.md §5).
    sigma_px : float
        Centroid noise implied by the residuals, ``sqrt(Σ r² / (2N − P))`` (in px where the
        weights are 1).
    n_points, n_free : int
    cost : float
        ``0.5 Σ r²`` of the weighted residuals.
    x : ndarray, shape (P,)
    jac : ndarray, shape (2N, P)
    status : int
    message : str
    success : bool
        The solver met its convergence criterion.
    nit, nfev, njev : int
    time_s : float
        Wall time of the solve.
    info : object or None
        The solver's own record (see :class:`~starcal.solvers.result.SolverResult`).
    warnings : list of str
    loss, loss_scale, flagged, robust_sigma_px, outliers
        The robust loss used and the outlier flags (see :mod:`starcal.core.robust`).
    """

    method: str
    parameters: Parameters
    sensor: Sensor
    params: dict[str, float]
    stderr: dict[str, float]
    free_names: tuple[str, ...]
    covariance: Array
    correlation: Array
    residuals: Array
    rms: float
    sigma_px: float
    n_points: int
    n_free: int
    cost: float
    x: Array
    jac: Array
    status: int
    message: str
    success: bool
    nit: int
    nfev: int
    njev: int
    time_s: float
    info: Any = None
    warnings: list[str] = field(default_factory=list)
    #: Loss the fit minimised (``"linear"``: least squares) and its scale in px (None: linear).
    loss: str = "linear"
    loss_scale: float | None = None
    #: Positions whose residual exceeds ``starcal.core.robust.FLAG_THRESHOLD`` robust σ, shape (N,).
    flagged: Array | None = None
    #: Robust (MAD) σ of the pixel residuals, px.
    robust_sigma_px: float = math.nan
    #: The flagged positions (:class:`starcal.core.robust.Outlier`).
    outliers: list = field(default_factory=list)
    #: Where the positions' weights came from (:func:`starcal.calibrate.default_weights`):
    #: "given", "sigma", "frames" or None (unweighted).  It says what ``sigma_px`` means.
    weight_source: str | None = None
    #: The seed the method's random numbers came from (None where the caller bypassed the
    #: front door); with the same data and options it reproduces the result.
    seed: int | None = None

    @property
    def weighted(self) -> bool:
        """Whether the positions were weighted."""
        return self.weight_source is not None

    @property
    def sigma_is_scale(self) -> bool:
        """``sigma_px`` is a dimensionless scale of given σ (≈ 1 when they are right)."""
        return self.weight_source in ("given", "sigma")

    @property
    def converged(self) -> bool:
        """Alias of :attr:`success`."""
        return self.success

    @classmethod
    def from_solver(cls, method: str, problem, sensor: Sensor, res: SolverResult,
                    time_s: float, *, assessment=None, loss: str = "linear",
                    loss_scale: float | None = None,
                    seed: int | None = None,
                    weight_source: str | None = None) -> "CalibrationResult":
        """Wrap a solver's answer: unpack the parameters, compute the covariance and residuals.

        ``problem`` is the one the solver minimised (a robust wrapper for a robust loss);
        ``assessment`` (:func:`starcal.core.robust.assess`) supplies the outliers and, for a robust
        fit, the inlier residual variance that replaces ``Σr²/(2N − P)``.
        """
        params = problem.parameters.with_free_values(res.x)
        # Solvers that end in LM already hold the residuals and Jacobian at x.
        r, J = ((res.fun, res.jac) if res.jac is not None and res.fun is not None
                else problem.residuals_and_jacobian(res.x))
        m, P = J.shape
        dof = m - P
        ssq = float(r @ r)
        s2 = ssq / dof if dof > 0 else math.nan
        if assessment is not None and assessment.inlier_s2 is not None:
            s2 = assessment.inlier_s2
        warnings: list[str] = []
        x = np.asarray(res.x)
        for i in np.flatnonzero((x <= problem.lower) | (x >= problem.upper)):
            warnings.append(f"{problem.free_names[i]} = {x[i]:.6g} ended on its bound: the "
                            "least-squares optimum lies outside the search box (bad points? "
                            "wrong nominal values?); its stderr assumes the bound is exact")
        cov = covariance_from_jacobian(J, s2, problem.free_names, warnings)
        sd = np.sqrt(np.diag(cov))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(sd, sd)
        resid = problem.pixel_residuals(res.x)
        if assessment is not None:
            warnings += assessment.warnings
        flags = assessment.flags if assessment is not None else None
        return cls(method=method, parameters=params, sensor=sensor, params=params.as_dict(),
                   stderr=dict(zip(problem.free_names, map(float, sd))),
                   free_names=tuple(problem.free_names), covariance=cov, correlation=corr,
                   residuals=resid, rms=rms(resid),
                   sigma_px=math.sqrt(s2) if math.isfinite(s2) else math.nan,
                   n_points=problem.n_points, n_free=P, cost=0.5 * ssq, x=np.asarray(res.x),
                   jac=J, status=res.status, message=res.message, success=res.success,
                   nit=res.nit, nfev=res.nfev, njev=res.njev, time_s=time_s, info=res.info,
                   warnings=warnings,
                   weight_source=weight_source, seed=seed, loss=loss, loss_scale=None if loss == "linear" else loss_scale,
                   flagged=None if flags is None else flags.flagged,
                   robust_sigma_px=math.nan if flags is None else flags.sigma_px,
                   outliers=[] if assessment is None else list(assessment.outliers))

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

    def table(self, truth: dict[str, float] | None = None) -> str:
        """The parameter table as text: value ± stderr and unit (and the truth, if given)."""
        head = f"{'parameter':<10} {'value':>16} {'± stderr':>12}  {'unit':<6}"
        if truth is not None:
            head += f" {'truth':>16} {'error/stderr':>12}"
        lines = [head, "-" * len(head)]
        for name in PARAMETER_NAMES:
            v = self.params[name]
            se = self.stderr.get(name)
            se_txt = f"{se:12.3g}" if se is not None else f"{'(fixed)':>12}"
            line = f"{name:<10} {v:16.9g} {se_txt}  {UNITS[name]:<6}"
            if truth is not None:
                t = truth.get(name, math.nan)
                z = (v - t) / se if se and math.isfinite(se) else math.nan
                line += f" {t:16.9g} {z:12.2f}" if se is not None else f" {t:16.9g}"
            lines.append(line)
        return "\n".join(lines)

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
        return (f"method {self.method}: {state} ({self.message}); RMS {self.rms:.5f} px over "
                f"{self.n_points} points, {self.n_free} free parameters; {noise}; "
                f"{self.nit} iterations, {self.nfev} evaluations, {self.njev} Jacobians, "
                f"{self.time_s * 1e3:.1f} ms")


def covariance_from_jacobian(J: Array, s2: float, names, warnings: list[str]) -> Array:
    """``s² (JᵀJ)⁻¹`` by the SVD of the column-scaled Jacobian ``J`` (m, P).

    Directions the data do not determine (singular values below 1e-12 of the largest, on
    unit-norm columns) get infinite variance, and one line each is appended to ``warnings``.
    """
    # SVD rather than inverting JᵀJ: the principal point and tilts are strongly coupled, and
    # squaring the condition number would cost half the digits.  Columns are scaled to unit
    # norm first, so that "undetermined" means a near-dependence of the columns, not units
    # (a q2 column in mm⁻⁴ is 1e14 times an f column in mm).
    norms = np.sqrt(np.einsum("ij,ij->j", J, J))
    zero = norms == 0
    norms[zero] = 1.0
    U, S, Vt = np.linalg.svd(J / norms, full_matrices=False)
    tiny = S <= 1e-12 * S[0] if S.size else S
    tiny = tiny | np.any(np.abs(Vt[:, zero]) > 0.5, axis=1) if zero.any() else tiny
    with np.errstate(divide="ignore"):
        inv = np.where(tiny, np.inf, 1.0 / S**2)
    scale = np.outer(1.0 / norms, 1.0 / norms)
    if tiny.any():
        for k in np.flatnonzero(tiny):
            worst = names[int(np.argmax(np.abs(Vt[k])))]
            warnings.append(f"the data do not determine a combination of parameters "
                            f"(mostly {worst}); its stderr is infinite")
        cov = np.full((len(names), len(names)), np.inf)
        ok = ~tiny
        cov_ok = (Vt[ok].T * inv[ok]) @ Vt[ok] * s2 * scale
        # Parameters untouched by the undetermined directions keep finite variances.
        touched = np.any(np.abs(Vt[tiny]) > 1e-8, axis=0)
        keep = ~touched
        cov[np.ix_(keep, keep)] = cov_ok[np.ix_(keep, keep)]
        return cov
    return (Vt.T * inv) @ Vt * s2 * scale


__all__ = ["CalibrationResult", "DESCRIPTIONS"]
