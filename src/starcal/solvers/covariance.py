"""The covariance rule, one for every problem: ``s² (JᵀJ)⁻¹`` at the solution.

``J`` is the Jacobian of the weighted residuals with respect to the whole free vector and
``s² = Σ r² / (2N − P)`` the residual variance (for a robust loss: the robust problem's ``J``
and the unflagged points' ``s²``).  Directions the data do not determine (singular values
below ``1e-12`` of the largest, on unit-norm columns) get infinite variance.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def dense_covariance_at(problem, x: Array, s2: float, n_params: int, warnings: list[str], *,
                        keep: NDArray[np.bool_] | None = None,
                        jac: Array | None = None) -> tuple[Array, Array]:
    """:func:`dense_covariance` of ``problem``'s plain Jacobian at ``x`` (``jac`` where given),
    over the rows of the points ``keep`` (N,) (default all): the ``covariance`` hook of a
    problem without block structure."""
    J = jac if jac is not None else problem.residuals_and_jacobian(x)[1]
    if keep is not None:
        J = J[np.concatenate([keep, keep])]
    return dense_covariance(J, s2, problem.free_names, n_params, warnings)


def dense_covariance(J: Array, s2: float, names, n_params: int,
                     warnings: list[str]) -> tuple[Array, Array]:
    """:func:`covariance_from_jacobian` over the whole free vector, split after ``n_params``.

    Returns
    -------
    cov : ndarray, shape (n_params, n_params)
        The calibration parameters' block.
    nuisance_sd : ndarray, shape (P − n_params,)
        Standard errors of the rest.
    """
    full = covariance_from_jacobian(J, s2, names, warnings)
    return full[:n_params, :n_params], np.sqrt(np.diag(full)[n_params:])


def covariance_from_jacobian(J: Array, s2: float, names, warnings: list[str], *,
                             overwrite: bool = False) -> Array:
    """``s² (JᵀJ)⁻¹`` by the SVD of the column-scaled Jacobian ``J`` (m, P).

    Directions the data do not determine (singular values below 1e-12 of the largest, on
    unit-norm columns) get infinite variance, and one line each is appended to ``warnings``.
    ``overwrite``: ``J`` (float64, C-contiguous) may be scaled in place (a caller's scratch:
    one copy fewer of a 2 million × p Jacobian).
    """
    if not (np.isfinite(J).all() and np.isfinite(s2)):
        warnings.append("the Jacobian or the residuals are not finite at the answer (stars "
                        "behind the sensor?): no stderr")
        return np.full((len(names), len(names)), np.inf)
    # SVD rather than inverting JᵀJ: the principal point and tilts are strongly coupled, and
    # squaring the condition number would cost half the digits.  Columns are scaled to unit
    # norm first, so that "undetermined" means a near-dependence of the columns, not units
    # (a q2 column in mm⁻⁴ is 1e14 times an f column in mm).
    norms = np.sqrt(np.einsum("ij,ij->j", J, J))
    zero = norms == 0
    norms[zero] = 1.0
    if overwrite:
        J /= norms
    else:
        J = J / norms
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    del U, J  # (only S and Vt are read)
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


__all__ = ["covariance_from_jacobian", "dense_covariance", "dense_covariance_at"]
