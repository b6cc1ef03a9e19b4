"""Levenberg-Marquardt as the paper gives it (MODEL.md §7), with parameter scaling.

    X(k+1) = X(k) − (AᵀA + c_k D²)⁻¹ Aᵀ F(X(k))

``c_1 = 0.01``; ``c`` is divided by the growth factor ``b`` after a successful step and
multiplied by it after a failed one.  ``D`` is Marquardt's scaling: the running maximum of the
Jacobian's column norms (``scale=False`` gives the paper's plain identity), which makes the
damping mean the same for a focal length in mm and a distortion coefficient in mm⁻⁴.

The paper stops when the relative change of the objective falls below ε = 0.01; that stops far
short of the least-squares optimum, so the defaults here are tight (``ftol = xtol = 1e-12``)
and the paper's setting stays available as ``ftol=0.01`` (or ``PAPER_OPTIONS``).
Bounds are honoured by an active set: a parameter sitting on a bound that the gradient
pushes outward is held there for the step, and the damped system is solved for the others.
(Merely clipping the full step makes LM crawl along the bound for thousands of iterations
when the optimum lies outside the box.)  ``info.active`` lists the indices of free
parameters that ended on a bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from scipy.linalg.lapack import dposv as _posv

from ..problem import LeastSquaresProblem
from .result import STATUS, SolverResult

@dataclass(frozen=True)
class LMInfo:
    """LM's extras: ``active``, the indices of free parameters that ended on a bound."""

    active: tuple[int, ...] = ()


#: The paper's settings: stop on a relative change of the objective below 0.01, no scaling.
PAPER_OPTIONS = {"ftol": 0.01, "xtol": 0.0, "gtol": 0.0, "scale": False}


def solve(problem: LeastSquaresProblem, x0: ArrayLike, *, rng=None, c1: float = 0.01,
          growth: float = 10.0, ftol: float = 1e-12, xtol: float = 1e-12, gtol: float = 1e-12,
          max_iter: int = 200, scale: bool = True) -> SolverResult:
    """Minimise ``0.5 |F(x)|²`` from ``x0`` by Levenberg-Marquardt.

    Parameters
    ----------
    problem : LeastSquaresProblem
        Residuals and Jacobian of the free vector.
    x0 : array_like, shape (P,)
        Initial free vector.
    rng : ignored
        Accepted for the common solver signature; LM is deterministic.
    c1 : float
        Initial damping (paper: 0.01).
    growth : float
        Damping growth factor b > 1.
    ftol : float
        Stop when an accepted step changes the objective by less than ``ftol`` relative.
    xtol : float
        Stop when the scaled step is below ``xtol`` relative to the scaled parameters.
    gtol : float
        Stop when the scaled gradient's largest component, relative to the objective, is below it.
    max_iter : int
        Most accepted-or-rejected steps.
    scale : bool
        Marquardt scaling by the Jacobian's column norms.

    Returns
    -------
    SolverResult
    """
    if growth <= 1:
        raise ValueError("growth factor b must be > 1")
    lo, hi = problem.lower, problem.upper
    x = np.minimum(np.maximum(np.array(x0, dtype=float), lo), hi)
    r, J = problem.residuals_and_jacobian(x)
    nfev = njev = 1
    cost = 0.5 * float(r @ r)
    if not np.isfinite(cost):
        return SolverResult(x, cost, r, J, 0, "the initial values put points behind the sensor "
                            "or give non-finite residuals", False, 0, nfev, njev)
    P = x.size
    D = np.zeros(P)
    c = c1
    status = -1
    nit = 0
    eye = np.eye(P)
    while True:
        JtJ = J.T @ J
        if scale:
            D = np.maximum(D, np.sqrt(JtJ.diagonal()))
            if not D.all():
                D[D == 0] = 1.0
        else:
            D = np.ones(P)
        Dinv = 1.0 / D
        A = JtJ * (Dinv[:, None] * Dinv)
        g = (J.T @ r) * Dinv
        if cost == 0.0:
            status = 4
            break
        # Active set: on a bound, with the descent direction −g pointing out of the box.
        active = ((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0))
        inner = ~active if active.any() else None
        g_in = g if inner is None else g[inner]
        A_in = A if inner is None else A[np.ix_(inner, inner)]
        eye_in = eye if inner is None else eye[: g_in.size, : g_in.size]
        # gtol: the largest cosine between the residual and a Jacobian column (as in MINPACK).
        if gtol > 0 and (g_in.size == 0 or np.abs(g_in).max() <= gtol * (2 * cost) ** 0.5):
            status = 1
            break
        if nit >= max_iter:
            break
        accepted = False
        while nit < max_iter:
            nit += 1
            _, h_in, info = _posv(A_in + c * eye_in, -g_in, overwrite_a=1)
            if info != 0:  # not positive definite at this damping
                c *= growth
                continue
            if inner is None:
                hs = h_in
            else:
                hs = np.zeros(P)
                hs[inner] = h_in
            x_new = np.minimum(np.maximum(x + hs * Dinv, lo), hi)
            r_new = problem.residuals(x_new)
            nfev += 1
            cost_new = 0.5 * float(r_new @ r_new)
            if cost_new < cost:  # False for NaN and inf too
                accepted = True
                break
            c *= growth
            if c > 1e16:
                # No step reduces the objective.  At the optimum that is round-off, not failure:
                # accept it when the undamped step predicts less than ftol of relative decrease.
                h = np.linalg.lstsq(A_in, -g_in, rcond=None)[0]
                predicted = -(g_in @ h) - 0.5 * (h @ A_in @ h)
                status = 2 if predicted <= max(ftol, 1e-14) * cost else 0
                break
        if not accepted:
            break
        step = np.abs(x_new - x) * D
        rel_change = (cost - cost_new) / cost
        x, cost = x_new, cost_new
        r, J = problem.residuals_and_jacobian(x)
        njev += 1
        nfev += 1
        c = max(c / growth, 1e-15)
        if cost == 0.0:
            status = 4
            break
        if rel_change < ftol:
            status = 2
            break
        if step.max() <= xtol * (np.abs(x * D).max() + xtol):
            status = 3
            break
    success = status > 0
    on_bound = np.flatnonzero((x <= lo) | (x >= hi))
    return SolverResult(x, cost, r, J, status, STATUS[status], success, nit, nfev, njev,
                        info=LMInfo(tuple(int(i) for i in on_bound)))
