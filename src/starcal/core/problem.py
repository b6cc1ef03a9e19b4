"""What a solver may ask of a calibration problem."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from ..model.parameters import Parameters

Array = NDArray[np.float64]


class LeastSquaresProblem(Protocol):
    """What a solver may ask of a problem.  ``x`` is always the free vector, shape ``(P,)``."""

    parameters: Parameters
    n_free: int
    n_residuals: int
    lower: Array
    upper: Array

    def residuals(self, x: Array) -> Array: ...
    def residuals_and_jacobian(self, x: Array) -> tuple[Array, Array]: ...
    def residuals_batch(self, X: Array) -> Array: ...
