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

One method, two kinds of linear algebra.  The iteration above is written once, over a
*normal-equations* object that forms the scaled ``AᵀA`` and ``Aᵀ F``, solves the damped system
for the free (not held) parameters and predicts the undamped step's decrease.  A problem
without structure gets :class:`DenseNormalEquations` (the dense ``JᵀJ`` of
``residuals_and_jacobian``, compiled loops: at 197 lab points the whole fit takes about 2 ms).
A problem that declares a block structure (``block_layout``, a
:class:`~starcal.solvers.problem.BlockLayout`: shared parameters plus an independent block per
image, as on the night sky) gets :class:`~starcal.solvers.schur.BlockNormalEquations`, which
never forms the dense Jacobian and solves each damped step by the Schur complement, O(N) per
iteration; the damping, scaling, active set, stopping rules and statuses are the same, so both
reach the same optimum (tests: cost to 1e-9 relative).  ``METHODS["lm"]`` stays one method.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from .problem import LeastSquaresProblem
from .result import STATUS, SolverResult
from .schur import BlockNormalEquations, cholesky, cholesky_solve, running_scale

@dataclass(frozen=True)
class LMInfo:
    """LM's extras: ``active``, the indices of free parameters that ended on a bound."""

    active: tuple[int, ...] = ()


#: The paper's settings: stop on a relative change of the objective below 0.01, no scaling.
PAPER_OPTIONS = {"ftol": 0.01, "xtol": 0.0, "gtol": 0.0, "scale": False}
#: Above this ftol LM may stop short of the least-squares optimum (MODEL.md §7: the paper's
#: ε = 0.01 is far too loose to reach the statistical floor); the diagnosis then asks.
LOOSE_FTOL = 1e-6


#: The paper's initial damping, for problems that declare none (``lm_damping``).
C1 = 0.01


def solve(problem: LeastSquaresProblem, x0: ArrayLike, *, rng=None, c1: float | None = None,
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
    c1 : float, optional
        Initial damping; default the problem's ``lm_damping`` where it declares one, else the
        paper's :data:`C1` = 0.01.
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
    if c1 is None:
        c1 = getattr(problem, "lm_damping", None) or C1
    lo, hi = problem.lower, problem.upper
    x = np.minimum(np.maximum(np.array(x0, dtype=float), lo), hi)
    normal = normal_equations(problem)
    r = normal.evaluate(x)
    nfev = njev = 1
    cost = 0.5 * _sum_of_squares(r)
    if not np.isfinite(cost):
        return SolverResult(x, cost, r, normal.jacobian, 0, "the initial values put points "
                            "behind the sensor or give non-finite residuals", False, 0, nfev,
                            njev)
    P = x.size
    D = np.zeros(P)
    x_new = np.empty(P)
    c = c1
    status = -1
    nit = 0
    while True:
        # A = D⁻¹JᵀJD⁻¹, g = D⁻¹Jᵀr; D the running maximum of the column norms (or 1).
        g = normal.scaled(D, scale)
        if cost == 0.0:
            status = 4
            break
        # Active set: on a bound, with the descent direction −g pointing out of the box.
        inner = _active(x, lo, hi, g)
        if not inner.any():  # every parameter held on a bound: nothing left to move
            status = 1
            break
        # gtol: the largest cosine between the residual and a Jacobian column (as in MINPACK).
        if gtol > 0 and _max_abs(g, inner) <= gtol * (2 * cost) ** 0.5:
            status = 1
            break
        if nit >= max_iter:
            break
        accepted = False
        while nit < max_iter:
            nit += 1
            if not normal.step(c, inner, D, x, lo, hi, x_new):
                c *= growth  # not positive definite at this damping
                continue
            r_new = problem.residuals(x_new)
            nfev += 1
            cost_new = 0.5 * _sum_of_squares(r_new)
            if cost_new < cost:  # False for NaN and inf too
                accepted = True
                break
            c *= growth
            if c > 1e16:
                # No step reduces the objective.  At the optimum that is round-off, not failure:
                # accept it when the undamped step predicts less than ftol of relative decrease.
                predicted = normal.predicted(inner)
                # (1e-24 per residual: round-off of pixel coordinates ~1e3 is ~1e-13.)
                status = 2 if predicted <= max(ftol, 1e-14) * cost + 1e-24 * r.size else 0
                break
        if not accepted:
            break
        step, size = _scaled_step(x, x_new, D)
        rel_change = (cost - cost_new) / cost
        x, cost = x_new.copy(), cost_new
        r = normal.evaluate(x)
        njev += 1
        nfev += 1
        c = max(c / growth, 1e-15)
        if cost == 0.0:
            status = 4
            break
        if rel_change < ftol:
            status = 2
            break
        if step <= xtol * (size + xtol):
            status = 3
            break
    success = status > 0
    on_bound = np.flatnonzero((x <= lo) | (x >= hi))
    return SolverResult(x, cost, r, normal.jacobian, status, STATUS[status], success, nit, nfev,
                        njev, info=LMInfo(tuple(int(i) for i in on_bound)))


def normal_equations(problem: LeastSquaresProblem):
    """The normal-equations object LM uses for ``problem`` (module docstring): block-structured
    where the problem declares a ``block_layout``, dense otherwise."""
    if getattr(problem, "block_layout", None) is not None:
        return BlockNormalEquations(problem)
    return DenseNormalEquations(problem)


def warm_up(problem: LeastSquaresProblem, x: ArrayLike) -> None:
    """Evaluate what LM evaluates once (residuals and the Jacobian, dense or in blocks), so
    that compiled kernels are loaded before a clock starts."""
    x = np.asarray(x, dtype=float)
    normal_equations(problem).evaluate(x)
    problem.residuals(x)


class DenseNormalEquations:
    """The dense ``JᵀJ`` and ``Jᵀr`` of ``problem.residuals_and_jacobian`` (compiled loops),
    Marquardt-scaled, and the damped step by Cholesky over the free parameters."""

    def __init__(self, problem: LeastSquaresProblem):
        self.problem = problem
        P = problem.n_free
        self.A = np.empty((P, P))
        self.g = np.empty(P)
        self.jacobian = None

    def evaluate(self, x):
        """Residuals (m,) at ``x``; the Jacobian (m, P) is kept in :attr:`jacobian`."""
        r, self.jacobian = self.problem.residuals_and_jacobian(x)
        self.r = r
        return r

    def scaled(self, D, scale: bool):
        """Form ``A = D⁻¹JᵀJD⁻¹`` and ``g = D⁻¹Jᵀr``, updating the running norms ``D``; ``g``."""
        _normal_equations(self.jacobian, self.r, D, scale, self.A, self.g)
        return self.g

    def step(self, c: float, inner, D, x, lo, hi, x_new) -> bool:
        """``x_new = clip(x + h / D)``, ``(A + c I) h = −g`` over ``inner``; False if not PD."""
        return _damped_step(self.A, self.g, c, inner, D, x, lo, hi, x_new)

    def predicted(self, inner) -> float:
        """Predicted decrease of the undamped (least-squares, minimum-norm) step."""
        A_in, g_in = self.A[np.ix_(inner, inner)], self.g[inner]
        h = np.linalg.lstsq(A_in, -g_in, rcond=None)[0]
        return float(-(g_in @ h) - 0.5 * (h @ A_in @ h))


@njit(cache=True)
def _normal_equations(J, r, D, scale, A, g):
    # In place: D <- max(D, column norms) (or 1), A <- D⁻¹ JᵀJ D⁻¹, g <- D⁻¹ Jᵀ r.
    # Four sums at once: each still runs over i = 0 … m−1 in order from 0 (the same round-off
    # as one at a time), but four independent additions pipeline where one waits on the last.
    m, P = J.shape
    for a in range(P):
        b = a
        while b < P:
            b1, b2, b3 = min(b + 1, P - 1), min(b + 2, P - 1), min(b + 3, P - 1)
            s0 = s1 = s2 = s3 = 0.0
            for i in range(m):
                ja = J[i, a]
                s0 += ja * J[i, b]
                s1 += ja * J[i, b1]
                s2 += ja * J[i, b2]
                s3 += ja * J[i, b3]
            # (Past the last column the extra sums repeat it and are dropped.)
            A[a, b] = A[b, a] = s0
            if b + 1 < P:
                A[a, b1] = A[b1, a] = s1
            if b + 2 < P:
                A[a, b2] = A[b2, a] = s2
            if b + 3 < P:
                A[a, b3] = A[b3, a] = s3
            b += 4
        s = 0.0
        for i in range(m):
            s += J[i, a] * r[i]
        g[a] = s
    for a in range(P):
        running_scale(D, a, A[a, a], scale)
    for a in range(P):
        g[a] /= D[a]
        for b in range(P):
            A[a, b] /= D[a] * D[b]


@njit(cache=True)
def _sum_of_squares(r):
    # Σ r², compiled rather than r @ r: OpenBLAS's threads for a dot of 10,000 residuals must
    # be woken each time on a loaded machine, which cost 85 % of a sky fit's time (measured).
    s = 0.0
    for v in r:
        s += v * v
    return s


@njit(cache=True)
def _active(x, lo, hi, g):
    # ~((x <= lo & g > 0) | (x >= hi & g < 0)) in one compiled pass (six NumPy calls a step).
    out = np.empty(x.size, dtype=np.bool_)
    for a in range(x.size):
        out[a] = not ((x[a] <= lo[a] and g[a] > 0) or (x[a] >= hi[a] and g[a] < 0))
    return out


@njit(cache=True)
def _max_abs(g, inner):
    m = 0.0
    for a in range(g.size):
        if inner[a] and abs(g[a]) > m:
            m = abs(g[a])
    return m


@njit(cache=True)
def _damped_step(A, g, c, inner, D, x, lo, hi, x_new):
    # Solve (A + c I) h = −g over the inner (not held) parameters by Cholesky, then
    # x_new = clip(x + h / D).  False when A + c I is not positive definite.
    idx = np.flatnonzero(inner)
    k = idx.size
    M = np.empty((k, k))
    rhs = np.empty((k, 1))
    for a in range(k):
        rhs[a, 0] = -g[idx[a]]
        for b in range(k):
            M[a, b] = A[idx[a], idx[b]] + (c if a == b else 0.0)
    L = np.zeros((k, k))
    if not cholesky(M, L):
        return False
    h2 = np.empty((k, 1))
    cholesky_solve(L, rhs, h2)
    h = h2[:, 0]
    x_new[:] = x
    for a in range(k):
        i = idx[a]
        v = x[i] + h[a] / D[i]
        x_new[i] = min(max(v, lo[i]), hi[i])
    return True


@njit(cache=True)
def _scaled_step(x, x_new, D):
    # (max |Δx| D, max |x_new| D): the xtol test in scaled units.
    step = 0.0
    size = 0.0
    for a in range(x.size):
        step = max(step, abs(x_new[a] - x[a]) * D[a])
        size = max(size, abs(x_new[a]) * D[a])
    return step, size
