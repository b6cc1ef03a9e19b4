"""The one result type every solver returns (the free-vector view, like scipy's OptimizeResult)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Status codes shared by all solvers.
STATUS = {
    -1: "stopped: the iteration limit was reached before convergence",
    0: "stopped: the damping grew without bound; no step reduces the objective",
    1: "converged: gradient below gtol",
    2: "converged: relative change of the objective below ftol",
    3: "converged: relative step below xtol",
    4: "converged: objective reached zero",
    5: "finished: population budget spent",
    6: "unverified: no answer passed the test of being the global optimum",
    7: "converged, but the answer is not believable (see the result's diagnosis)",
}


@dataclass
class SolverResult:
    """What a solver found.

    Attributes
    ----------
    x : ndarray, shape (P,)
        Best free vector.
    cost : float
        ``0.5 * sum(fun**2)``.
    fun : ndarray, shape (m,)
        Residuals at ``x``.
    jac : ndarray, shape (m, P) or None
        Jacobian at ``x`` where the solver computed it.
    status : int
        One of :data:`STATUS`.
    message : str
    success : bool
        True when the solver met its convergence criterion (a population method that spent its
        budget reports False: it cannot claim an optimum).
    nit, nfev, njev : int
        Iterations, residual evaluations (one per parameter vector, so a population of 30 costs
        30) and Jacobian evaluations.
    info : object or None
        A solver-specific record, a frozen dataclass documented by its solver (``LMInfo``,
        ``WOAInfo``, ``HybridInfo``, ``LiInfo``, ``TwoStepInfo``, ``RobustInfo``).
    """

    x: Array
    cost: float
    fun: Array
    jac: Array | None
    status: int
    message: str
    success: bool
    nit: int = 0
    nfev: int = 0
    njev: int = 0
    info: Any = None
