"""Calibration solvers: one module each, one signature, one result type.

Every solver is ``solve(problem, x0, *, rng=None, **options) -> SolverResult`` where ``problem``
implements :class:`~starcal.lab.problem.LeastSquaresProblem` and ``x0`` is the free vector to
start from (global methods may ignore it and search the bounds).
"""

from __future__ import annotations

from typing import Callable

from . import hybrid, li, lm, twostep, woa
from .result import STATUS, SolverResult

Solver = Callable[..., SolverResult]

#: Registered solvers by method name.
SOLVERS: dict[str, Solver] = {
    "lm": lm.solve,
    "woa": woa.solve,
    "woa-lm": hybrid.solve,
    "li": li.solve,
    "two-step": twostep.solve,
}

__all__ = ["SOLVERS", "STATUS", "Solver", "SolverResult"]
