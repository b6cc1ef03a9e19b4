"""Fitting a correction (:mod:`starcal.model.correction`) to a camera fit's residuals, and the
rule that decides whether the held-out data support it.

The fit is linear.  With the camera fit's ideal pixels ``p̂`` and residuals ``r = m − p̂``
(measured minus predicted, px), the correction's value at the data is ``A c``: the surface's
B-spline basis in the x rows and the y rows, and the S-curve's ``sin(2π q̂)`` per axis at
``q̂ = p̂ + s(p̂)`` (two passes: the S-curve's phase is that of the star after the field).  The
coefficients minimise

    ‖W r − J δ − W A c‖² + λ cᵀ R c      subject to   Kᵀ W A_s c_s = 0,

W the fit's weights, R the roughness of the surface (squared second differences of the
control points along x, along y and across, per component: a thin-plate energy, zero on
affine fields; the S-curve is not smoothed), J the camera fit's weighted Jacobian (2N × P:
every free parameter, the mounting or the images' attitudes included) and δ its step (a
nuisance: the estimate uses what is left of each column of A beside J's), and K an
orthonormal basis of what the camera expresses: J itself in the lab; on the sky the
intrinsics' columns beside the images' attitudes and one rotation common to all images
(``constrain``; each image's own attitude may follow the field).  The constraint keeps the
surface (``A_s c_s``) orthogonal, over the data, to that: it cannot absorb a focal length, a
principal point, a distortion term or a rotation, and a camera refitted with the correction
on stays where it was (to first order exactly; :func:`choose` refits and reports the shift in
stderr).  The S-curve's two columns are left unconstrained (two coefficients could not meet
P constraints) and estimated jointly with δ: ``sin 2πx`` over many pixels is nearly
orthogonal to the camera's smooth columns, so the camera hardly moves for it either.  λ is
chosen by generalised cross-validation on the data fitted, ``GCV(λ) = n RSS / (n − P −
edf(λ))²`` over a grid (edf the trace of the smoother), so inside a cross-validation's
training folds it never sees the held-out points.

The decision (:func:`improvement_test`).  Over K folds each point is predicted by fits to the
others, without (e₀) and with (e₁) the correction; ``d_i = |e₀ᵢ|² − |e₁ᵢ|²``.  Conditional on
the training fits the held-out points' noise is independent, so ``t = mean(d) / (sd(d)/√n)``
is about standard normal where the correction does not help on average, and below that where
it only fits noise (a fitted field δ adds ``|δ|²`` to each held-out error: ``E d < 0``).
A candidate is turned on when ``t > 1.96`` (one-sided α = 0.025); ``auto`` tries two
candidates (the surface and the S-curve), so on data with neither effect it turns anything on
with probability at most 2 × 0.025 = 0.05 (union bound): off in at least 95 % of data sets.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..model.correction import Correction, SCurveCorrection, SplineSurface
# What --correction asks for, parsed without numpy (a bad value is an argument error, issue 20.1).
from .correction_spec import CorrectionSpec, parse_correction  # noqa: F401 (re-exported)

Array = NDArray[np.float64]

#: One-sided threshold of :func:`improvement_test` per candidate (α = 0.025).
Z_THRESHOLD = 1.96
#: The rule, as the file and the console state it.
RULE = ("on where the K-fold held-out improvement t = mean(|e0|^2 - |e1|^2) / stderr > 1.96 "
        "(one-sided alpha 0.025 per candidate; auto tries spline and s-curve: false-on rate "
        "<= 0.05 on data without either effect)")
#: Folds of the cross-validation.
FOLDS = 5
#: Default most control points per axis, and least points per coefficient of a component.
MAX_GRID = 10
POINTS_PER_COEFFICIENT = 8
#: λ grid, relative to tr(AᵀA)/tr(R).
_LAMBDA_EXPONENTS = np.arange(-7.0, 3.01, 0.5)

def default_grid(n_points: int, resolution: tuple[int, int]) -> tuple[int, int]:
    """Control points (nx, ny): about :data:`POINTS_PER_COEFFICIENT` points per coefficient
    of a component, at most :data:`MAX_GRID` and at least 4 per axis, in the detector's
    aspect."""
    W, H = resolution
    total = max(16.0, n_points / POINTS_PER_COEFFICIENT)
    nx = math.sqrt(total * W / H)
    ny = total / nx
    return (int(min(MAX_GRID, max(4, math.floor(nx)))),
            int(min(MAX_GRID, max(4, math.floor(ny)))))


def roughness(grid: tuple[int, int]) -> Array:
    """``R`` (nx·ny, nx·ny): the sum of squared second differences of a component's control
    points along x, along y, and across (twice the mixed one), row-major (y, x): a discrete
    thin-plate energy, zero on affine fields only."""
    nx, ny = grid
    d2 = lambda n: np.diff(np.eye(n), 2, axis=0)  # noqa: E731
    d1 = lambda n: np.diff(np.eye(n), 1, axis=0)  # noqa: E731
    Dxx = np.kron(np.eye(ny), d2(nx))
    Dyy = np.kron(d2(ny), np.eye(nx))
    Dxy = np.kron(d1(ny), d1(nx))
    return Dxx.T @ Dxx + Dyy.T @ Dyy + 2.0 * Dxy.T @ Dxy


@dataclass(frozen=True)
class CorrectionFit:
    """A correction fitted to residuals.

    Attributes
    ----------
    correction : Correction
    smoothing : float
        λ (None-like NaN without a surface).
    edf : float
        Effective number of coefficients (trace of the smoother).
    sigma_px : float
        Residual σ after the correction, ``sqrt(RSS / (2N − P − edf))`` (weighted units).
    s_curve_stderr_px : (float, float) or None
        Of (A_x, A_y).
    """

    correction: Correction
    smoothing: float
    edf: float
    sigma_px: float
    s_curve_stderr_px: tuple[float, float] | None = None
    info: dict[str, Any] = field(default_factory=dict)


def fit_correction(p_hat: Array, r: Array, J: Array, resolution: tuple[int, int], *,
                   spline_grid: tuple[int, int] | None, s_curve: bool,
                   weights: Array | None = None, smoothing: float | None = None,
                   constrain: Array | None = None) -> CorrectionFit:
    """Fit a correction to a camera fit's residuals (see the module docstring).

    Parameters
    ----------
    p_hat : ndarray, shape (N, 2)
        The camera fit's pixels of the data, px.
    r : ndarray, shape (N, 2)
        Measured minus predicted, px.
    J : ndarray, shape (2N, P)
        The camera fit's weighted Jacobian, x rows then y rows.
    resolution : (int, int)
    spline_grid : (int, int) or None
        Control points of a surface; None: no surface.
    s_curve : bool
        Fit the S-curve.
    weights : ndarray, shape (N,), optional
    smoothing : float, optional
        λ; default by GCV.
    constrain : ndarray, shape (2N, C), optional
        The columns the surface is kept orthogonal to (default J: everything the fit
        expresses).  On the sky: the intrinsics' columns beside the images' attitudes and
        one rotation common to all images; each image's own attitude is a nuisance that may
        follow the field (a field's mean shift over one image's stars is that image's to
        take, and a held-out image's attitude takes it the same way).

    Returns
    -------
    CorrectionFit
    """
    p_hat = np.asarray(p_hat, dtype=float)
    r = np.asarray(r, dtype=float)
    n = len(p_hat)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    ww = np.concatenate([w, w])
    y = ww * np.concatenate([r[:, 0], r[:, 1]])
    Jc = np.asarray(J, dtype=float)
    if spline_grid is not None:
        Bs = SplineSurface.basis_of(p_hat, spline_grid, resolution)
        k = Bs.shape[1]
        Ab = np.zeros((2 * n, 2 * k))
        Ab[:n, :k] = Bs
        Ab[n:, k:] = Bs
        Rb = np.kron(np.eye(2), roughness(spline_grid))
    else:
        k = 0
        Ab, Rb = np.zeros((2 * n, 0)), np.zeros((0, 0))
    q_hat = p_hat
    lam = math.nan if spline_grid is None else smoothing
    for _ in range(2 if (s_curve and spline_grid is not None) else 1):
        cols = [Ab]
        if s_curve:
            S = np.zeros((2 * n, 2))
            S[:n, 0] = np.sin(2 * np.pi * np.mod(q_hat[:, 0], 1.0))
            S[n:, 1] = np.sin(2 * np.pi * np.mod(q_hat[:, 1], 1.0))
            cols.append(S)
        A = ww[:, None] * np.hstack(cols)
        K = A.shape[1]
        R = np.zeros((K, K))
        R[:2 * k, :2 * k] = Rb
        coef, lam, edf, rss, cov_unit = _constrained_ridge(
            A, y, Jc, R, lam if spline_grid is not None else 0.0, 2 * k,
            None if constrain is None else np.asarray(constrain, dtype=float))
        spline = (SplineSurface(resolution, np.stack([coef[:k], coef[k:2 * k]], -1)
                                .reshape(spline_grid[1], spline_grid[0], 2))
                  if spline_grid is not None else None)
        if spline is not None:
            q_hat = p_hat + spline.value(p_hat)
    dof = 2 * n - Jc.shape[1] - edf
    s2 = rss / dof if dof > 0 else math.nan
    sc, sc_se = None, None
    if s_curve:
        sc = SCurveCorrection((float(coef[2 * k]), float(coef[2 * k + 1])))
        d = np.diag(cov_unit)[2 * k:2 * k + 2] * s2
        sc_se = (float(math.sqrt(max(d[0], 0.0))), float(math.sqrt(max(d[1], 0.0))))
    kind = "+".join(x for x, on in (("spline", spline is not None), ("s-curve", s_curve)) if on)
    corr = Correction(kind, spline, sc, covariance_factor=covariance_factor(cov_unit * s2)
                      if s2 == s2 else None)
    return CorrectionFit(corr, float(lam), float(edf), float(math.sqrt(s2)) if s2 == s2
                         else math.nan, sc_se)


#: The share of the coefficients' total variance a stored covariance factor may leave out
#: (its smallest eigenvalues: directions the penalty has shrunk to nothing).
FACTOR_DROP = 1e-4


def covariance_factor(cov: Array, drop: float = FACTOR_DROP) -> Array:
    """``F`` (K, r) with ``F Fᵀ`` the covariance ``cov`` (K, K) but for its smallest
    eigenvalues, which together hold at most ``drop`` of its trace (the file's compact form).
    """
    cov = 0.5 * (cov + cov.T)
    lam, U = np.linalg.eigh(cov)
    lam = np.maximum(lam, 0.0)
    total = float(lam.sum())
    if total <= 0:
        return np.zeros((len(cov), 0))
    r = int(np.sum(np.cumsum(lam) > drop * total))  # eigh's order: ascending
    return U[:, len(lam) - r:] * np.sqrt(lam[len(lam) - r:])


def _orthonormal(J: Array) -> Array:
    """An orthonormal basis (2N, r) of the columns of ``J`` (singular values above 1e-12 of
    the largest)."""
    if J.shape[1] == 0:
        return np.zeros((J.shape[0], 0))
    U, s, _ = np.linalg.svd(J, full_matrices=False)
    return U[:, s > s[0] * 1e-12] if s[0] > 0 else U[:, :0]


def _constrained_ridge(A: Array, y: Array, J: Array, R: Array, lam: float | None,
                       n_constrained: int, constrain: Array | None):
    """min ‖y − J δ − A c‖² + λ cᵀRc subject to Jᵀ A₁ c₁ = 0 on the first ``n_constrained``
    columns (the surface); the camera's δ is a nuisance (``y`` is orthogonal to J at the
    camera's optimum, so δ only takes from A what J expresses: a few unconstrained columns,
    the S-curve, are estimated as the camera fit would jointly).  λ by GCV where None.

    Returns the coefficients (K,), λ, edf, RSS and the unit covariance ``(M+λQ)⁻¹`` (the
    penalised estimate's error, its smoothing bias included) mapped back to c (K, K)."""
    K = A.shape[1]
    N = np.eye(K)
    # An orthonormal basis of what the camera expresses: constraining against it (not J
    # itself) keeps a nearly degenerate pair (a principal point and the attitudes) from
    # leaving a component the camera would follow a long way.
    Uj = _orthonormal(J)
    if n_constrained:
        C = (Uj if constrain is None else _orthonormal(constrain)).T @ A[:, :n_constrained]
        _, s, Vt = np.linalg.svd(C, full_matrices=True)
        rank = int(np.sum(s > s[0] * 1e-10)) if s.size and s[0] > 0 else 0
        N = np.zeros((K, K - rank))
        N[:n_constrained, :n_constrained - rank] = Vt[rank:].T  # moves nothing J can
        N[n_constrained:, n_constrained - rank:] = np.eye(K - n_constrained)
    AN = A @ N
    AN = AN - Uj @ (Uj.T @ AN)  # what is left of each column beside the camera's
    M = AN.T @ AN
    Q = N.T @ R @ N
    b = AN.T @ y
    n = len(y)
    P = J.shape[1]

    # Both quadratic forms diagonal at once (M + εI = L Lᵀ, L⁻¹ Q L⁻ᵀ = V D Vᵀ, T = L⁻ᵀ V:
    # Tᵀ M T = I, Tᵀ Q T = D), so every λ of the grid costs O(K); ε keeps a basis function
    # without data (a corner) determined by the penalty alone.
    Kz = M.shape[0]
    eps = 1e-12 * float(np.trace(M)) / max(Kz, 1) + 1e-300
    L = np.linalg.cholesky(M + eps * np.eye(Kz))
    Li = np.linalg.solve(L, np.eye(Kz))
    d, V = np.linalg.eigh(Li @ Q @ Li.T)
    d = np.maximum(d, 0.0)
    T = Li.T @ V
    beta = T.T @ b
    yy = float(y @ y)

    def shrink(lm: float):
        g = 1.0 / (1.0 + lm * d)
        return g, float(np.sum(g)), yy - float(np.sum(beta ** 2 * g * (2.0 - g)))

    if lam is None:
        scale = float(np.trace(M) / np.trace(Q)) if np.trace(Q) > 0 else 1.0
        best = None
        for e in _LAMBDA_EXPONENTS:
            lm = scale * 10.0 ** e
            _, edf, rss = shrink(lm)
            dof = n - P - edf
            crit = n * rss / dof ** 2 if dof > 0 else math.inf
            if best is None or crit < best[0]:
                best = (crit, lm)
        lam = best[1]
    g, edf, _ = shrink(lam)
    z = T @ (g * beta)
    res = y - AN @ z
    # σ²(M + λQ)⁻¹ = T diag(g) Tᵀ: the smoothed estimate's scatter and its smoothing bias
    # (the sandwich T diag(g²) Tᵀ, its scatter alone, fell short of the true error by up to
    # 1.6× at the detector's corners in a 60-set Monte Carlo).
    cov_z = (T * g) @ T.T
    return N @ z, float(lam), edf, float(res @ res), N @ cov_z @ N.T


def improvement_test(e0: Array, e1: Array) -> dict[str, float]:
    """The held-out figures of a correction: ``e0``, ``e1`` (N, 2) held-out residuals without
    and with it, px.

    Returns
    -------
    dict
        ``held_out_rms_without_px``, ``held_out_rms_with_px``, ``improvement_px2`` (mean of
        d), its ``stderr_px2``, ``t`` and ``significant`` (t > :data:`Z_THRESHOLD`).
    """
    a = np.sum(np.asarray(e0) ** 2, axis=1)
    b = np.sum(np.asarray(e1) ** 2, axis=1)
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    m = float(np.mean(d))
    se = float(np.std(d, ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan
    t = m / se if se > 0 else (0.0 if m == 0 else math.copysign(math.inf, m))
    return {"held_out_rms_without_px": float(math.sqrt(np.mean(a[ok]))),
            "held_out_rms_with_px": float(math.sqrt(np.mean(b[ok]))),
            "improvement_px2": m, "stderr_px2": se, "t": float(t),
            "threshold_t": Z_THRESHOLD, "significant": bool(t > Z_THRESHOLD),
            "n_points": int(ok.sum())}


@dataclass(frozen=True)
class Chosen:
    """What :func:`choose` found.

    Attributes
    ----------
    result : CalibrationResult
        The camera refitted with the correction on (the base fit where none was chosen).
    correction : Correction or None
        With its ``info``: smoothing, cross-validation figures, how it was chosen.
    selection : dict
        Every candidate's cross-validation figures, the rule and the choice (JSON-ready).
    """

    result: Any
    correction: Correction | None
    selection: dict[str, Any]

    def summary(self) -> str:
        """Lines for the console: each candidate's held-out figures, the choice and why."""
        lines = []
        for name, c in self.selection["candidates"].items():
            lines.append(f"correction {name}: held-out RMS {c['held_out_rms_without_px']:.5f} "
                         f"-> {c['held_out_rms_with_px']:.5f} px (t = {c['t']:.2f}, "
                         f"{'significant' if c['significant'] else 'not significant'} at "
                         f"t > {c['threshold_t']:.2f}; {self.selection['scheme']})")
        if self.correction is None:
            lines.append(f"correction: none ({self.selection['why']})")
            return "\n".join(lines)
        info = self.correction.info or {}
        parts = []
        if self.correction.spline is not None:
            nx, ny = self.correction.spline.grid
            parts.append(f"spline {nx}x{ny}, the surface's RMS "
                         f"{self.correction.spline.rms_px():.4f} px, "
                         f"lambda {info.get('smoothing') or math.nan:.3g}, "
                         f"{info.get('effective_parameters', math.nan):.1f} effective "
                         "coefficients")
        if self.correction.s_curve is not None:
            ax, ay = self.correction.s_curve.amplitude_px
            se = info.get("s_curve_stderr_px") or [math.nan, math.nan]
            parts.append(f"S-curve A = ({ax:.4f} ± {se[0]:.4f}, {ay:.4f} ± {se[1]:.4f}) px")
        lines.append(f"correction: {self.correction.kind} ({self.selection['why']}): "
                     + "; ".join(parts) + "; camera parameters moved by at most "
                     f"{info.get('camera_shift_max_stderr', math.nan):.3f} stderr")
        return "\n".join(lines)


def report_section(chosen: Chosen):
    """The HTML report's section of a correction (:class:`starcal.core.details.Section`):
    each candidate's held-out figures, the choice and why."""
    from .details import Section

    rows = tuple((name, f"{c['held_out_rms_without_px']:.5f}",
                  f"{c['held_out_rms_with_px']:.5f}", f"{c['t']:.2f}",
                  "yes" if c["significant"] else "no")
                 for name, c in chosen.selection["candidates"].items())
    return Section("Correction on top of the camera model",
                   tuple(chosen.summary().splitlines()[len(rows):]) + (chosen.selection["rule"],),
                   ("candidate", "held-out RMS without (px)", "with (px)", "t", "significant"),
                   rows, "correction")


def choose(spec: CorrectionSpec, base, grid: tuple[int, int], fold: NDArray[np.int64],
           scheme: str, seed: int | None, *, train, fit_on, predict) -> Chosen:
    """Cross-validate the candidates of ``spec`` and fit the chosen one to all the data.

    Parameters
    ----------
    spec : CorrectionSpec
        Not ``none``; ``auto`` tries the surface and the S-curve each on its own and keeps
        those that pass :func:`improvement_test`; a stated kind is applied whatever it says.
    base : CalibrationResult
        The camera fit to all the data.
    grid : (int, int)
        The surface's control points.
    fold : ndarray of int, shape (N,)
        Each point's fold (0 .. K−1).
    scheme, seed
        Recorded.
    train : callable
        ``train(mask) -> CalibrationResult``: the camera fitted to the points of ``mask``.
    fit_on : callable
        ``fit_on(mask or None, fit, spec) -> (refit, CorrectionFit)``: the correction fitted
        on those points (None: all) from the camera fit ``fit``, and the camera refitted with
        it on.
    predict : callable
        ``predict(mask, fit, correction or None) -> (M, 2)``: held-out residuals, px.

    Returns
    -------
    Chosen
    """
    cands = ([CorrectionSpec("spline", grid), CorrectionSpec("s-curve")] if spec.kind == "auto"
             else [CorrectionSpec(spec.kind, grid)])
    n = len(fold)
    k = int(fold.max()) + 1
    common = {"rule": RULE, "folds": k, "seed": seed, "scheme": scheme}
    if not base.converged:
        # A correction fitted to a fit that stopped short would take up its residuals and
        # make it look converged (its refit is LM's): the camera fit's own verdict stands.
        sel = {"requested": spec.text, "chosen": None, "candidates": {},
               "why": "not fitted: the camera fit did not converge (a correction would absorb "
                      "its residuals)", **common}
        return Chosen(base, None, sel)
    equations = 2 * (n - int(np.bincount(fold).max())) - len(base.free_names)
    if (spec.spline or spec.kind == "auto") and 2 * grid[0] * grid[1] > equations:
        raise InputError(f"--correction spline:{grid[0]}x{grid[1]}: {2 * grid[0] * grid[1]} "
                         f"coefficients for the {equations} equations a training fold leaves "
                         "beside the camera; use a smaller grid")
    e0 = np.full((n, 2), np.nan)
    e1 = {c.kind: np.full((n, 2), np.nan) for c in cands}

    stopped: set[int] = set()  # folds whose training fit (or its refit) did not converge

    def one_fold(j, specs):
        test = fold == j
        b = train(~test)
        if not b.converged:
            stopped.add(j)
        out = {}
        for c in specs:
            refit, cf = fit_on(~test, b, c)
            if not refit.converged:
                stopped.add(j)
            out[c.kind] = predict(test, refit, cf.correction)
        return test, predict(test, b, None), out

    for j in range(k):
        test, r0, r1 = one_fold(j, cands)
        e0[test] = r0
        for kind, r in r1.items():
            e1[kind][test] = r
    figures = {c.text: improvement_test(e0, e1[c.kind]) for c in cands}
    if stopped:
        common["training_not_converged"] = sorted(stopped)
    if spec.kind == "auto" and stopped:
        # Held-out figures of fits that stopped short choose nothing.
        sel = {"requested": "auto", "chosen": None, "candidates": figures,
               "why": f"auto: the training fits of fold(s) "
                      f"{', '.join(str(j + 1) for j in sorted(stopped))} did not converge, so "
                      "the held-out figures cannot choose", **common}
        return Chosen(base, None, sel)
    if spec.kind == "auto":
        on = [c for c in cands if figures[c.text]["significant"]]
        if not on:
            sel = {"requested": "auto", "chosen": None, "candidates": figures,
                   "why": "auto: no candidate lowers the held-out error significantly",
                   **common}
            return Chosen(base, None, sel)
        chosen = CorrectionSpec("spline+s-curve", grid) if len(on) == 2 else on[0]
        why = ("auto: " + " and ".join(c.text for c in on)
               + (" lower" if len(on) > 1 else " lowers") + " the held-out error significantly")
    else:
        chosen, why = cands[0], "requested"
        if stopped:
            why += (f" (the held-out figures include training fits that did not converge, "
                    f"fold(s) {', '.join(str(j + 1) for j in sorted(stopped))})")
    if chosen.text not in figures:  # auto chose both: the combination's own figures
        e = np.full((n, 2), np.nan)
        for j in range(k):
            test, _, r1 = one_fold(j, [chosen])
            e[test] = r1[chosen.kind]
        figures[chosen.text] = improvement_test(e0, e)
    refit, cf = fit_on(None, base, chosen)
    info = {"requested": spec.text, "chosen_because": why,
            "smoothing": cf.smoothing if chosen.spline else None,
            "smoothing_rule": "generalised cross-validation on the data fitted (in each "
                              "training fold for the held-out figures)",
            "effective_parameters": cf.edf,
            "constraint": "the surface orthogonal over the data to the camera fit's Jacobian "
                          "(every free parameter): the camera model keeps what it can express",
            "camera_shift_max_stderr": shift_in_stderr(base, refit),
            "cross_validation": {**figures[chosen.text], **common}}
    if cf.s_curve_stderr_px is not None:
        info["s_curve_stderr_px"] = list(cf.s_curve_stderr_px)
    sel = {"requested": spec.text, "chosen": chosen.text, "why": why, "candidates": figures,
           **common}
    return Chosen(refit, dataclasses.replace(cf.correction, info=info), sel)


def shift_in_stderr(a, b) -> float:
    """The largest |Δθ| / stderr of the camera's free parameters between two fits."""
    out = 0.0
    for name in a.parameters.free_names:
        s = a.stderr.get(name)
        if s and math.isfinite(s) and s > 0 and name in b.params:
            out = max(out, abs(b.params[name] - a.params[name]) / s)
    return float(out)


def deal_folds(n: int, k: int, seed: int | None) -> NDArray[np.int64]:
    """Fold (0 .. k−1) of each of ``n`` units, dealt by a permutation of
    ``numpy.random.default_rng(seed)`` (sizes differing by at most one)."""
    fold = np.empty(n, dtype=np.int64)
    fold[np.random.default_rng(seed).permutation(n)] = np.arange(n) % k
    return fold


__all__ = ["Chosen", "CorrectionFit", "CorrectionSpec", "FOLDS", "RULE", "Z_THRESHOLD", "choose",
           "covariance_factor", "deal_folds", "default_grid", "fit_correction", "improvement_test",
           "parse_correction", "report_section", "roughness", "shift_in_stderr"]
