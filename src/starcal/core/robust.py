"""Robust losses and outlier flagging for any solver.

A robust loss replaces the least-squares objective ``½ Σ_i |r_i|²`` (``r_i`` the weighted
2-vector residual of point ``i``) by ``½ Σ_i s_i² ρ(|r_i|² / s_i²)`` with

    linear  ρ(z) = z
    huber   ρ(z) = z                 for z <= 1,   2 sqrt(z) − 1   beyond
    cauchy  ρ(z) = ln(1 + z)

The loss acts on a point's whole centroid (both components together): a bad centroid is
bad in x and y at once.  :class:`RobustProblem` rewrites the objective as an ordinary least-
squares problem with residuals ``r̃_i = g(z_i) r_i``, ``g = sqrt(ρ(z)/z)``, so that
``Σ |r̃_i|² = Σ s_i² ρ(z_i)`` exactly, and returns the *exact* Jacobian of ``r̃``.  Every solver
of the :class:`~starcal.solvers.problem.LeastSquaresProblem` protocol (LM, population methods through
``residuals_batch``) then minimises the robust objective without knowing about it, and the plain
path (``loss="linear"``) is not touched at all.

Outliers are flagged after any fit: the robust σ of the weighted residuals is
``σ̂ = 1.4826 · median |r component|`` over all 2N components (the MAD of a Gaussian,
insensitive to a few bad points), and a point is flagged when its residual norm exceeds
``t(N)`` robust σ, the threshold at which pure Gaussian noise gets *any* false flag in a whole
data set of N points with probability :data:`FALSE_ALARM_RATE` (1 %), whatever N
(:func:`flag_threshold`).  For a good point ``|r_i|²/σ²`` is χ² with 2 degrees of freedom; with
σ estimated by the MAD, whose efficiency is 0.3675, ``|r_i|²/(2σ̂²)`` is close to ``F(2, ν)``
with ``ν = 0.3675 · 2N``, so ``P(|r_i| > t σ̂) = (1 + t²/ν)^(−ν/2)``, and ``t(N)`` solves
``1 − (1 − P)^N = α``.  (With the plain Gaussian tail the chance doubles at N = 60–200, where
σ̂ is uncertain; a fixed 5σ would flag 5 of a million good points.)  ``t`` is about 4.6 at
N = 60–200, 4.8 at 1000 and 6.1 at a million.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Mapping

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError

if TYPE_CHECKING:  # (solvers import the lab model, which imports this module)
    from ..solvers.result import SolverResult

Array = NDArray[np.float64]

LOSSES = ("linear", "huber", "cauchy")
#: Chance that a data set of pure Gaussian noise has any point flagged (module docstring).
FALSE_ALARM_RATE = 0.01
#: MAD -> σ for a Gaussian: 1 / Φ⁻¹(3/4).
MAD_TO_SIGMA = 1.482602218505602
#: Asymptotic efficiency of the MAD relative to the standard deviation, Gaussian data.
MAD_EFFICIENCY = 0.3675
#: Default loss scale in robust σ of a preliminary least-squares fit: the classical constants
#: of 95 % efficiency under Gaussian noise (Huber 1.345, Cauchy 2.385).  Huber's pull on an
#: outlier never vanishes (it is capped at the scale), so its scale is kept small: at 2σ one
#: 5 px centroid in a corner of the detector (high leverage) moved the paper preset's parameters
#: by up to 1.9 stderr, at 1.345σ by about two thirds of that.  Cauchy's pull falls to zero far
#: out, which makes it the better choice against gross outliers (hot pixels).
DEFAULT_SCALE_SIGMAS = {"huber": 1.345, "cauchy": 2.385}
#: Residuals below this (px) are round-off, never outliers (noise-free simulations).
FLAG_FLOOR_PX = 1e-6


def rho(loss: str, z: Array) -> tuple[Array, Array]:
    """``ρ(z)`` and ``ρ'(z)`` of a loss, elementwise for ``z >= 0``."""
    z = np.asarray(z, dtype=float)
    if loss == "linear":
        return z.copy(), np.ones_like(z)
    if loss == "huber":
        with np.errstate(invalid="ignore", divide="ignore"):
            sz = np.sqrt(z)
            return (np.where(z <= 1, z, 2 * sz - 1), np.where(z <= 1, 1.0, 1.0 / sz))
    if loss == "cauchy":
        return np.log1p(z), 1.0 / (1.0 + z)
    raise InputError(f"unknown loss {loss!r}; expected one of {', '.join(LOSSES)}")


_LOSS_CODE = {"linear": 0, "huber": 1, "cauchy": 2}


def _g_and_dg(loss: str, z: Array) -> tuple[Array, Array]:
    # g = sqrt(ρ/z) and dg/dz, with the z -> 0 limits (g -> 1) evaluated by series where the
    # closed form would cancel catastrophically (one compiled pass: a NumPy chain of where()
    # made a dozen temporaries, 6 ms a call at 200,000 stars).
    if loss not in _LOSS_CODE:
        raise InputError(f"unknown loss {loss!r}; expected one of {', '.join(LOSSES)}")
    z = np.asarray(z, dtype=float)
    g = np.empty(z.size)
    dg = np.empty(z.size)
    _g_dg_kernel(_LOSS_CODE[loss], np.ascontiguousarray(z).reshape(-1), g, dg)
    return g.reshape(z.shape), dg.reshape(z.shape)


@njit(cache=True)
def _g_dg_kernel(code, z, g, dg):
    for i in range(z.size):
        zi = z[i]
        if zi < 1e-5:
            if code == 2:  # sqrt(ln(1+z)/z) = 1 − z/4 + 13 z²/96 − ...
                g[i] = 1.0 - zi / 4.0 + 13.0 * zi * zi / 96.0
                dg[i] = -0.25 + 13.0 * zi / 48.0
            else:  # linear and huber are exactly ρ = z near 0
                g[i] = 1.0
                dg[i] = 0.0
            continue
        if code == 0:
            r, dr = zi, 1.0
        elif code == 1:
            if zi <= 1.0:
                g[i] = 1.0
                dg[i] = 0.0
                continue
            sz = math.sqrt(zi)
            r, dr = 2.0 * sz - 1.0, 1.0 / sz
        else:
            r, dr = math.log1p(zi), 1.0 / (1.0 + zi)
        gi = math.sqrt(r / zi)
        g[i] = gi
        dg[i] = (dr * zi - r) / (2.0 * zi * zi * gi)


class RobustProblem:
    """A least-squares problem seen through a robust loss; the same protocol as the problem.

    Parameters
    ----------
    problem : LeastSquaresProblem
        With component-major residuals of ``N`` points (all x, then all y).
    loss : {"linear", "huber", "cauchy"}
    scale : array_like, shape (N,) or scalar
        Per-point scale ``s_i`` in the units of the weighted residuals (for weights ``w_i``
        and a scale ``c`` in px, ``s_i = c w_i``).

    Other attributes (``parameters``, ``pixel_residuals``, ``predict``, ``block_layout``, ...)
    are the wrapped problem's.
    """

    def __init__(self, problem, loss: str, scale: ArrayLike):
        if loss not in LOSSES:
            raise InputError(f"unknown loss {loss!r}; expected one of {', '.join(LOSSES)}")
        self.problem = problem
        self.loss = loss
        n = problem.n_residuals // 2
        self.scale = np.broadcast_to(np.asarray(scale, dtype=float), (n,)).copy()
        if not (np.isfinite(self.scale).all() and (self.scale > 0).all()):
            raise InputError("the loss scale must be a positive finite number")
        self._n = n

    def __getattr__(self, name: str) -> Any:  # parameters, n_free, bounds, predict, ...
        return getattr(self.__dict__["problem"], name)

    def _transform(self, r: Array) -> Array:
        # r: (..., 2N) -> r̃ with the same shape; inf stays inf (a point behind the sensor).
        n = self._n
        rx, ry = r[..., :n], r[..., n:]
        z = (rx * rx + ry * ry) / (self.scale * self.scale)
        finite = np.isfinite(z)
        g, _ = _g_and_dg(self.loss, np.where(finite, z, 0.0))
        out = r * np.concatenate([g, g], axis=-1)
        if not finite.all():
            out[~np.isfinite(np.concatenate([z, z], axis=-1))] = np.inf
        return out

    def residuals(self, x: ArrayLike) -> Array:
        return self._transform(self.problem.residuals(x))

    def residuals_batch(self, X: ArrayLike) -> Array:
        return self._transform(self.problem.residuals_batch(X))

    def residuals_and_jacobian(self, x: ArrayLike) -> tuple[Array, Array]:
        """``r̃`` and its exact Jacobian ``(g I + 2 g' r rᵀ / s²) J`` per point."""
        r, J = self.problem.residuals_and_jacobian(x)
        return self._transform_rows(r, J)

    def residuals_and_blocks(self, x: ArrayLike) -> tuple[Array, Array, Array]:
        """``r̃`` and its Jacobian in the wrapped problem's blocks (shared, own block).

        The loss acts on each point's two rows by a 2 × 2 matrix, so the block structure
        (``block_layout``, the wrapped problem's) is kept: a robust fit of 10,000 night-sky
        images needs no dense Jacobian either.
        """
        r, Js, Jb = self.problem.residuals_and_blocks(x)
        # A problem whose blocks are new arrays at every call (``fresh_blocks``) has them
        # mapped in place: a second copy took 224 MB at 100,000 images x 20 stars.
        return self._transform_rows(r, Js, Jb,
                                    in_place=getattr(self.problem, "fresh_blocks", False))

    def _transform_rows(self, r: Array, *Js: Array, in_place: bool = False):
        # r̃ and each Jacobian column block ``J`` (2N, q) mapped point by point.
        n = self._n
        rx, ry = r[:n], r[n:]
        s2 = self.scale * self.scale
        z = (rx * rx + ry * ry) / s2
        if not np.isfinite(z).all():
            return (np.full_like(r, np.inf),) + Js
        g, dg = _g_and_dg(self.loss, z)
        h = 2 * dg / s2
        out = [np.concatenate([g * rx, g * ry])]
        for J in Js:
            J = np.ascontiguousarray(J)
            Jt = J if in_place else np.empty_like(J)
            _transform_jacobian(J, r, g, h, Jt)  # (reads a point's rows before writing them)
            out.append(Jt)
        return tuple(out)


@njit(cache=True)
def _transform_jacobian(J, r, g, h, out):
    # Point i's rows (i, N + i) of J (2N, q) times g_i I + h_i r_i r_iᵀ (in one pass: the
    # NumPy expression made five temporaries of J's size, 40 ms a call at 10,000 images).
    n = g.size
    q = J.shape[1]
    for i in range(n):
        rx = r[i]
        ry = r[n + i]
        gi = g[i]
        hx = h[i] * rx
        hy = h[i] * ry
        for j in range(q):
            a = J[i, j]
            b = J[n + i, j]
            rj = rx * a + ry * b  # d(|r|²/2)/dx_j of the point
            out[i, j] = gi * a + hx * rj
            out[n + i, j] = gi * b + hy * rj


def robust_sigma(residuals: ArrayLike) -> float:
    """Robust per-axis σ of residuals: ``1.4826 · median |component|``.

    Parameters
    ----------
    residuals : array_like, shape (N, 2)
        Residuals (weighted or in px); the median is over all 2N components.
    """
    r = np.abs(np.asarray(residuals, dtype=float)).ravel()
    return float(MAD_TO_SIGMA * np.median(r)) if r.size else math.nan


@dataclass(frozen=True)
class Flags:
    """Outlier flags of a fit.

    Attributes
    ----------
    flagged : ndarray of bool, shape (N,)
    sigma : float
        Robust σ of the weighted residuals (px where the weights are 1).
    sigma_px : float
        Robust σ of the pixel residuals, px.
    normalized : ndarray, shape (N,)
        Each point's weighted residual norm in robust σ.
    threshold : float
    """

    flagged: NDArray[np.bool_]
    sigma: float
    sigma_px: float
    normalized: Array
    threshold: float


def flag_threshold(n_points: int, alpha: float = FALSE_ALARM_RATE) -> float:
    """The flag threshold ``t(N)`` in robust σ (module docstring): pure Gaussian noise over
    ``n_points`` points gets any false flag with probability ``alpha``."""
    if not 0.0 < alpha < 1.0:
        raise InputError(f"the false-alarm rate must be in (0, 1), got {alpha!r}")
    n = max(int(n_points), 1)
    # log1p/expm1: the per-point tail is tiny for large N.
    p = -math.expm1(math.log1p(-alpha) / n)
    nu = MAD_EFFICIENCY * 2 * n
    return float(math.sqrt(nu * math.expm1(-2.0 / nu * math.log(p))))


def flag_outliers(weighted: ArrayLike, pixel: ArrayLike,
                  threshold: float | None = None) -> Flags:
    """Flag points whose residual is far beyond the noise.

    Parameters
    ----------
    weighted : array_like, shape (N, 2)
        Weighted residuals (``w_i`` times the pixel residual).
    pixel : array_like, shape (N, 2)
        Pixel residuals, px (for the round-off floor :data:`FLAG_FLOOR_PX`).
    threshold : float, optional
        In robust σ; default :func:`flag_threshold` of N (module docstring).
    """
    w = np.asarray(weighted, dtype=float)
    p = np.asarray(pixel, dtype=float)
    if threshold is None:
        threshold = flag_threshold(len(w))
    sigma = robust_sigma(w)
    norm_w = np.hypot(w[:, 0], w[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        normalized = norm_w / sigma if sigma > 0 else np.where(norm_w > 0, np.inf, 0.0)
    flagged = (normalized > threshold) & (np.hypot(p[:, 0], p[:, 1]) > FLAG_FLOOR_PX)
    return Flags(flagged, sigma, robust_sigma(p), normalized, float(threshold))


@dataclass(frozen=True)
class RobustInfo:
    """A robust fit's extras: the method's least-squares answer that started it, and the LM
    refinement's own record."""

    least_squares: SolverResult
    refinement: Any


def check_loss_scale(loss: str, loss_scale: float | None) -> None:
    """Refuse a loss scale without a robust loss (least squares has none to take)."""
    if loss_scale is not None and loss == "linear":
        raise InputError("--loss-scale needs a robust --loss (huber or cauchy)")


def solve_robust(problem, solver: Callable, x0: Array, *, loss: str,
                 loss_scale: float | None, rng=None,
                 options: Mapping[str, Any] | None = None, refine_x0: Array | None = None):
    """Minimise the robust objective of ``problem`` with ``solver``.

    A preliminary least-squares fit with ``solver`` (converged or not; plain LM's answer where
    that is better) starts the robust one, which is an LM refinement whatever the method: from
    far away (nominal values, residuals of hundreds of px) a loss scale of a few hundredths of a
    px would make the robust objective nearly L1 everywhere, which Gauss-Newton steps handle
    badly.

    The scale is one number in the units of the *weighted* residuals, so that a point's own σ
    (its weight) counts: a mismatch on a precise star is as far out as its σ says.  Without
    ``loss_scale`` it is :data:`DEFAULT_SCALE_SIGMAS` (per loss) robust σ of the weighted
    residuals, re-estimated from the robust fit itself until it settles (within 5 %, at most
    four refinements): the least-squares start is pulled by the very outliers the loss is for,
    and its residuals' σ can be several times the noise.  A given ``loss_scale`` is in px for
    a point of median weight.

    ``refine_x0`` starts the first refinement there instead of at the least-squares answer (the
    scale still comes from that answer): a start already near the robust optimum, such as the
    full fit's answer for a training fit of cross-validation, which then needs fewer LM
    iterations to the same optimum.

    Returns
    -------
    (SolverResult, RobustProblem, float)
        The solver's answer, the problem it solved, and the loss scale used, px (for a point of
        median weight).
    """
    from ..solvers import lm
    from ..solvers.result import SolverResult

    opts = dict(options or {})
    if loss_scale is not None and not (math.isfinite(loss_scale) and loss_scale > 0):
        raise InputError(f"loss scale must be a positive finite number of px, got {loss_scale!r}")
    pre = solver(problem, x0, rng=rng, **opts)
    first = pre
    if not pre.success:
        # Least squares with a gross outlier is a hard problem of its own (a method may refuse
        # non-white residuals, LM may crawl along the u0/φ2 valley): the start and the scale
        # need only a rough fit, so take the better of that answer and plain LM's.
        alt = lm.solve(problem, x0)
        if not np.isfinite(pre.cost) or alt.cost < pre.cost:
            pre = alt
    if np.isfinite(pre.cost):
        x0 = pre.x
    w = np.asarray(problem.weights, dtype=float)
    w_med = float(np.median(w))

    def weighted_sigma(x):
        s = robust_sigma(problem.pixel_residuals(x) * w[:, None])
        return s if s > 0 else FLAG_FLOOR_PX * w_med

    scale = (loss_scale * w_med if loss_scale is not None
             else DEFAULT_SCALE_SIGMAS[loss] * weighted_sigma(pre.x))
    # The robust stage refines an answer that is already close, so it is LM's job whatever the
    # method: global methods ignore x0 and would restart from random whales.
    lm_opts = opts if solver is lm.solve else {}
    stages = [first] + ([pre] if pre is not first else [])
    if refine_x0 is not None:
        x0 = np.asarray(refine_x0, dtype=float)
    for _ in range(4):
        rp = RobustProblem(problem, loss, scale)
        ref = lm.solve(rp, x0, **lm_opts)
        stages.append(ref)
        if loss_scale is not None or not np.isfinite(ref.cost):
            break
        new = DEFAULT_SCALE_SIGMAS[loss] * weighted_sigma(ref.x)
        x0 = ref.x
        if abs(new / scale - 1.0) <= 0.05:
            break
        scale = new
    res = SolverResult(ref.x, ref.cost, ref.fun, ref.jac, ref.status,
                       f"{loss} loss, LM refinement of the least-squares answer: {ref.message}",
                       ref.success, sum(s.nit for s in stages), sum(s.nfev for s in stages),
                       sum(s.njev for s in stages), RobustInfo(pre, ref.info))
    return res, rp, float(scale / w_med)


@dataclass(frozen=True)
class Outlier:
    """A flagged point: what every kind of data records of it (each kind adds where it was).

    Attributes
    ----------
    index : int
        The point's index in the data.
    line : int or None
        Its line (or table row) in the input file, where known.
    x_px, y_px : float
        Observed centroid, px.
    residual_px : float
        Length of its residual vector, px.
    residual_sigma : float
        The same in robust σ of the weighted residuals.
    """

    index: int
    line: int | None
    x_px: float
    y_px: float
    residual_px: float
    residual_sigma: float

    @classmethod
    def of(cls, data, i: int, residual_px: float, residual_sigma: float, **where):
        """The record of point ``i`` of ``data`` (``x``, ``y``, ``rows``); ``where`` holds the
        fields the subclass adds."""
        return cls(index=int(i), line=None if data.rows is None else int(data.rows[i]),
                   x_px=float(data.x[i]), y_px=float(data.y[i]), residual_px=float(residual_px),
                   residual_sigma=float(residual_sigma), **where)

    def where(self) -> str:
        """How listings name the point."""
        return f"line {self.line}" if self.line is not None else f"point {self.index}"

    def what(self) -> str:
        """What was observed there."""
        return f"centroid ({self.x_px:.3f}, {self.y_px:.3f}) px"

    def describe(self) -> str:
        """One line for listings."""
        return (f"{self.where()}: {self.what()}, residual {self.residual_px:.4g} px = "
                f"{self.residual_sigma:.3g} σ")


@dataclass(frozen=True)
class Assessment:
    """What a finished fit says about its data: outliers and the residual variance to use.

    Attributes
    ----------
    flags : Flags
    outliers : tuple of Outlier
        One record per flagged point, made by the data (``data.outlier(i, px, sigma)``:
        :class:`~starcal.lab.data.LabOutlier`, :class:`~starcal.sky.data.SkyOutlier`).
    inlier_s2 : float or None
        For a robust fit, the residual variance from the unflagged points only,
        ``Σ_inliers |r_w|² / (2 N_in − P)`` (one 5 px point would otherwise inflate every
        stderr); None for least squares, where the usual rule applies.
    warnings : tuple of str
    residuals : ndarray, shape (N, 2)
        The fit's pixel residuals ``x̂ − x``, px (the result reuses them).
    """

    flags: Flags
    outliers: tuple
    inlier_s2: float | None
    warnings: tuple[str, ...]
    residuals: Array


def assess(problem, x: Array, loss: str = "linear") -> Assessment:
    """Flag the outliers of the fit ``x`` of ``problem`` (the plain problem, not its robust
    wrapper) and, for a robust loss, the inlier residual variance for the covariance."""
    weights = np.asarray(problem.weights, dtype=float)
    resid = problem.pixel_residuals(x)
    fl = flag_outliers(resid * weights[:, None], resid)
    data = problem.data
    outliers = tuple(data.outlier(int(i), float(np.hypot(*resid[i])), float(fl.normalized[i]))
                     for i in np.flatnonzero(fl.flagged))
    warnings: tuple[str, ...] = ()
    s2 = None
    if outliers:
        named = "; ".join(o.where() for o in outliers[:5]) + ("; ..." if len(outliers) > 5 else "")
        head = (f"{len(outliers)} {data.point_noun}(s) lie more than {fl.threshold:.3g} robust σ "
                f"({fl.sigma_px:.3g} px) from the model ({named})")
        warnings = (head + ("; a robust loss (--loss cauchy) keeps such points from pulling a "
                            "least-squares fit" if loss == "linear" else
                            f"; the {loss} loss keeps them from pulling the fit"),)
    if loss != "linear":
        keep = ~fl.flagged
        rw = resid[keep] * weights[keep, None]
        dof = 2 * int(keep.sum()) - int(np.size(x))
        if dof > 0:
            s2 = float(np.sum(rw * rw)) / dof
    return Assessment(fl, outliers, s2, warnings, resid)
