"""Li's method (MODEL.md §7): LM on the complete model, distortion taken at the observed points.

The complete model distorts the *ideal* focal-plane point ``(X, Y) = f (V1, V2)/V3``.  Li's
method evaluates the distortion at the *observed* point instead,

    x̂ = u0 + (X + δx(X_o, Y_o)) / Dx,   X_o = (x_obs − u0) Dx,   Y_o = (y_obs − v0) Dy,

(likewise ŷ), which makes the distortion a known function of the data and biases the estimate:
``δ(X_o) − δ(X) ≈ (∂δ/∂X) δ``, second order in the distortion.  It is solved by the same LM
(:mod:`.lm`) from the given initial values (the nominal ones at the front door), so it also
shares LM's dependence on them.  The result is reported in the complete model: ``fun`` and
``cost`` are the complete model's residuals at Li's answer (Li's own objective is in
``info.li_cost``), so comparisons show the bias honestly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..model.parameters import DISTORTION, INDEX
from . import lm
from .twostep import distortion_basis, require_lab, undistorted_problem
from .result import SolverResult

Array = NDArray[np.float64]


class LiProblem:
    """Li's residuals and Jacobian over the same free vector as the wrapped :class:`~starcal.lab.problem.LabProblem`.

    Parameters
    ----------
    problem : starcal.lab.problem.LabProblem
    """

    def __init__(self, problem):
        self.base = problem
        self.parameters = problem.parameters
        self.n_free = problem.n_free
        self.n_residuals = problem.n_residuals
        self.lower, self.upper = problem.lower, problem.upper
        self.free_names = problem.free_names
        self.inner, self._keep, self._dist = undistorted_problem(problem)
        self._dist_k = [DISTORTION.index(problem.free_names[k]) for k in self._dist]
        self._col = {n: k for k, n in enumerate(problem.free_names)}
        self._x, self._y = problem.data.x, problem.data.y
        self._w = problem.weights
        self._n = problem.n_points

    def _parts(self, x: Array):
        full = self.parameters.unpack(x)
        u0, v0 = full[INDEX["u0"]], full[INDEX["v0"]]
        Dx, Dy = full[INDEX["Dx"]], full[INDEX["Dy"]]
        q1, q2, p1, p2 = (full[INDEX[n]] for n in DISTORTION)
        Xo = (self._x - u0) * Dx
        Yo = (self._y - v0) * Dy
        bx, by = distortion_basis(Xo, Yo)
        c = np.array([q1, q2, p1, p2])
        dx, dy = c @ bx, c @ by
        return full, Xo, Yo, dx, dy, (Dx, Dy), (q1, q2, p1, p2), (bx, by)

    def residuals(self, x: ArrayLike) -> Array:
        """Li's weighted residuals ``(2N,)``."""
        x = np.asarray(x, dtype=float)
        _, _, _, dx, dy, (Dx, Dy), _, _ = self._parts(x)
        r = self.inner.residuals(x[self._keep])
        n = self._n
        r[:n] += self._w * dx / Dx
        r[n:] += self._w * dy / Dy
        return r

    def residuals_and_jacobian(self, x: ArrayLike) -> tuple[Array, Array]:
        """Li's weighted residuals ``(2N,)`` and Jacobian ``(2N, P)``."""
        x = np.asarray(x, dtype=float)
        full, Xo, Yo, dx, dy, (Dx, Dy), (q1, q2, p1, p2), (bx, by) = self._parts(x)
        r0, J0 = self.inner.residuals_and_jacobian(x[self._keep])
        n, w = self._n, self._w
        r = r0.copy()
        r[:n] += w * dx / Dx
        r[n:] += w * dy / Dy
        J = np.zeros((self.n_residuals, self.n_free))
        J[:, self._keep] = J0
        for col, k in zip(self._dist, self._dist_k):
            J[:n, col] = w * bx[k] / Dx
            J[n:, col] = w * by[k] / Dy
        # The observed focal-plane point depends on u0, v0 (and Dx, Dy): chain rule through it.
        r2 = Xo * Xo + Yo * Yo
        kk = q1 * r2 + q2 * r2 * r2
        dk = 2.0 * (q1 + 2.0 * q2 * r2)
        xX = kk + dk * Xo * Xo + 6.0 * p1 * Xo + 2.0 * p2 * Yo
        xy = dk * Xo * Yo + 2.0 * p1 * Yo + 2.0 * p2 * Xo  # = ∂δx/∂Y = ∂δy/∂X
        yY = kk + dk * Yo * Yo + 6.0 * p2 * Yo + 2.0 * p1 * Xo
        c = self._col
        if "u0" in c:  # dXo/du0 = −Dx
            J[:n, c["u0"]] += -w * xX
            J[n:, c["u0"]] += -w * xy * Dx / Dy
        if "v0" in c:  # dYo/dv0 = −Dy
            J[:n, c["v0"]] += -w * xy * Dy / Dx
            J[n:, c["v0"]] += -w * yY
        if "Dx" in c:  # dXo/dDx = x − u0
            ex = self._x - full[INDEX["u0"]]
            J[:n, c["Dx"]] += w * (xX * ex / Dx - dx / Dx**2)
            J[n:, c["Dx"]] += w * xy * ex / Dy
        if "Dy" in c:
            ey = self._y - full[INDEX["v0"]]
            J[:n, c["Dy"]] += w * xy * ey / Dx
            J[n:, c["Dy"]] += w * (yY * ey / Dy - dy / Dy**2)
        return r, J

    def residuals_batch(self, X: ArrayLike) -> Array:
        """Li's residuals of a population ``(M, P)`` -> ``(M, 2N)`` (row by row: not a hot path)."""
        return np.stack([self.residuals(x) for x in np.atleast_2d(X)])


def solve(problem, x0: ArrayLike, *, rng=None, **lm_options) -> SolverResult:
    """Li's method: :func:`.lm.solve` on :class:`LiProblem` from ``x0``.

    Parameters
    ----------
    problem : starcal.lab.problem.LabProblem
    x0 : array_like, shape (P,)
        Initial free vector (the nominal values at the front door).
    rng : ignored
        Deterministic; accepted for the common signature.
    **lm_options
        Passed to :func:`.lm.solve` (``ftol``, ``max_iter``, ...).

    Returns
    -------
    SolverResult
        ``x`` Li's estimate; ``fun``, ``cost``, ``jac`` of the complete model there;
        ``info`` a :class:`LiInfo` holding Li's own objective.
    """
    problem = require_lab(problem, "li")
    lp = LiProblem(problem)
    res = lm.solve(lp, x0, **lm_options)
    r, J = problem.residuals_and_jacobian(res.x)
    return SolverResult(res.x, 0.5 * float(r @ r), r, J, res.status, res.message, res.success,
                        res.nit, res.nfev + 1, res.njev + 1, info=LiInfo(res.cost))


@dataclass(frozen=True)
class LiInfo:
    """Li's extras: ``li_cost``, its own objective (distortion at the observed points)."""

    li_cost: float
