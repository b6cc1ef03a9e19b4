"""How a calibration is judged (MODEL.md §5)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

#: Arcseconds per radian: the unit of angles in reports (radians inside).
ARCSEC_PER_RAD = 180.0 * 3600.0 / math.pi


def rms(residuals: ArrayLike) -> float:
    """Reprojection RMS in px: ``sqrt(mean over points of (dx² + dy²))``.

    Parameters
    ----------
    residuals : array_like, shape (N, 2)
        Per-point (dx, dy) in px.
    """
    r = np.asarray(residuals, dtype=float)
    return float(math.sqrt(np.mean(np.sum(r * r, axis=-1))))


def statistical_floor(sigma_px: float, n_points: int, n_free: int) -> float:
    """Expected RMS at the least-squares optimum: ``σ sqrt((2N − P) / N)`` (the floor).

    A method reporting less is over-fitting or mis-computing; more means it stopped short.
    """
    return float(sigma_px * math.sqrt((2 * n_points - n_free) / n_points))


def angles_between(U: ArrayLike, V: ArrayLike) -> np.ndarray:
    """Angle (rad) between directions (..., 3), ``atan2(|U × V|, U·V)``; shape ``(...)``.

    Accurate for the arcsecond angles of star directions (acos is not); the vectors need not
    be unit, the ratio is what counts.
    """
    U = np.asarray(U, dtype=float)
    V = np.asarray(V, dtype=float)
    # np.cross and np.linalg.norm's own operations, in their order, without their axis
    # handling (which took most of the time at a few hundred points).
    u0, u1, u2 = U[..., 0], U[..., 1], U[..., 2]
    v0, v1, v2 = V[..., 0], V[..., 1], V[..., 2]
    c0 = u1 * v2 - u2 * v1
    c1 = u2 * v0 - u0 * v2
    c2 = u0 * v1 - u1 * v0
    return np.arctan2(np.sqrt(c0 * c0 + c1 * c1 + c2 * c2), u0 * v0 + u1 * v1 + u2 * v2)
