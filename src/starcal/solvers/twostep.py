"""The two-step method (Wei et al. 2014; MODEL.md §7).

1. Focal length, principal point and installation angles (every free parameter except the
   distortion) by LM (:mod:`.lm`) on the *distortion-free* model, from the given initial values.
2. With those held fixed, the ideal focal-plane points ``(X, Y)`` are known and the distortion
   is linear in ``q1, q2, p1, p2``:
   ``(x_obs − x_ideal) Dx = X(q1 r² + q2 r⁴) + p1(r² + 2X²) + 2 p2 XY`` (likewise y), solved
   by weighted linear least squares (clipped to the bounds where it leaves them).

Step 1 absorbs what it can of the distortion into f, the principal point and the angles, and
step 2 never revisits them: the method is biased by construction, and the comparison shows by
how much.  ``fun``/``cost``/``jac`` are those of the complete model at the two-step answer.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..model.parameters import DISTORTION, INDEX
from . import lm
from .result import STATUS, SolverResult

Array = NDArray[np.float64]


def solve(problem, x0: ArrayLike, *, rng=None, **lm_options) -> SolverResult:
    """Two-step calibration from ``x0``.

    Parameters
    ----------
    problem : starcal.lab.problem.LabProblem
    x0 : array_like, shape (P,)
        Initial free vector; its distortion entries are not used (step 1 fixes them at 0).
    rng : ignored
        Deterministic; accepted for the common signature.
    **lm_options
        Passed to step 1's :func:`.lm.solve`.

    Returns
    -------
    SolverResult
        ``success`` is step 1's convergence (step 2 is exact).  ``info``: a
        :class:`TwoStepInfo`.
    """
    problem = require_lab(problem, "two-step")
    x0 = np.asarray(x0, dtype=float)
    inner, keep, dist = undistorted_problem(problem)
    x = np.minimum(np.maximum(x0.copy(), problem.lower), problem.upper)
    nfev = njev = nit = 0
    if keep.size:
        s1 = lm.solve(inner, x0[keep], **lm_options)
        x[keep] = s1.x
        status, message, success = s1.status, s1.message, s1.success
        nfev, njev, nit, step1_cost = s1.nfev, s1.njev, s1.nit, s1.cost
    else:
        status, message, success, step1_cost = 3, STATUS[3], True, float("nan")
    rank, clipped_names = 0, ()
    if dist.size:
        full = inner.parameters.unpack(x[keep])
        ideal = inner.predict(full)  # (2, N) px without distortion
        nfev += 1
        Dx, Dy = full[INDEX["Dx"]], full[INDEX["Dy"]]
        X = (ideal[0] - full[INDEX["u0"]]) * Dx
        Y = (ideal[1] - full[INDEX["v0"]]) * Dy
        bx, by = distortion_basis(X, Y)  # (4, N) mm per unit coefficient
        w = problem.weights
        A = np.concatenate([(bx / Dx * w).T, (by / Dy * w).T])  # (2N, 4) px per unit
        b = np.concatenate([(problem.data.x - ideal[0]) * w, (problem.data.y - ideal[1]) * w])
        names = problem.free_names
        free_k = [DISTORTION.index(names[k]) for k in dist]
        fixed_k = [k for k in range(4) if k not in free_k]
        vals = problem.parameters.values
        if fixed_k:  # fixed distortion keeps its value: move its effect to the right-hand side
            b = b - A[:, fixed_k] @ np.array([vals[INDEX[DISTORTION[k]]] for k in fixed_k])
        coef, _, rank, _ = np.linalg.lstsq(A[:, free_k], b, rcond=None)
        rank = int(rank)
        lo, hi = problem.lower[dist], problem.upper[dist]
        clipped = np.minimum(np.maximum(coef, lo), hi)
        clipped_names = tuple(names[k] for k, c, d in zip(dist, coef, clipped) if c != d)
        x[dist] = clipped
    r, J = problem.residuals_and_jacobian(x)
    return SolverResult(x, 0.5 * float(r @ r), r, J, status, message, success, nit,
                        nfev + 1, njev + 1, TwoStepInfo(step1_cost, rank, clipped_names))


@dataclass(frozen=True)
class TwoStepInfo:
    """The two-step method's extras.

    Attributes
    ----------
    step1_cost : float
        The distortion-free objective after step 1.
    distortion_rank : int
        Rank of step 2's linear design matrix.
    clipped : tuple of str
        Distortion coefficients pulled back to their bounds.
    """

    step1_cost: float
    distortion_rank: int
    clipped: tuple[str, ...]


# -- helpers shared with Li's method (both need the lab model's structure) --------------
def require_lab(problem, method: str):
    """The problem itself where it has the lab's Brown focal plane (``focal_plane_brown``:
    :class:`~starcal.lab.problem.LabProblem`), or a clear error: these methods need its model.
    Duck-typed, so that the solvers import nothing of the kinds above them."""
    if not getattr(problem, "focal_plane_brown", False):
        raise InputError(f"method {method} works on turntable lab data only "
                         f"(got a {type(problem).__name__})")
    return problem


def undistorted_problem(problem) -> tuple[Any, Array, Array]:
    """The same data with distortion fixed at zero and the other free parameters still free.

    Returns
    -------
    inner : LabProblem
        ``problem.with_parameters`` of the undistorted parameters.
    keep : ndarray of int
        Positions of ``inner``'s free parameters within ``problem``'s free vector.
    dist : ndarray of int
        Positions of the free distortion coefficients within ``problem``'s free vector.
    """
    p = problem.parameters
    lo, hi, v = p.lower.copy(), p.upper.copy(), p.values.copy()
    for n in DISTORTION:
        i = INDEX[n]
        v[i] = 0.0
        lo[i], hi[i] = min(lo[i], 0.0), max(hi[i], 0.0)
    names = problem.free_names
    inner_free = [n for n in names if n not in DISTORTION]
    inner_params = replace(p, values=v, lower=lo, upper=hi).with_free(inner_free)
    inner = problem.with_parameters(inner_params)
    keep = np.array([k for k, n in enumerate(names) if n not in DISTORTION], dtype=int)
    dist = np.array([k for k, n in enumerate(names) if n in DISTORTION], dtype=int)
    return inner, keep, dist


def distortion_basis(X: Array, Y: Array) -> tuple[Array, Array]:
    """d(δx, δy)/d(q1, q2, p1, p2) at focal-plane points (X, Y) in mm: two arrays (4, N), mm."""
    r2 = X * X + Y * Y
    r4 = r2 * r2
    XY2 = 2.0 * X * Y
    bx = np.stack([X * r2, X * r4, r2 + 2.0 * X * X, XY2])
    by = np.stack([Y * r2, Y * r4, XY2, r2 + 2.0 * Y * Y])
    return bx, by
