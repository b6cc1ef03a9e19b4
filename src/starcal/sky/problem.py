"""The night-sky calibration problem: shared intrinsics, one attitude per image.

A star with catalogue unit vector ``s`` (J2000) seen in image ``k`` has the sensor-frame
direction ``V = Exp(w_k) R0_k s``: ``R0_k`` is a fixed starting rotation (celestial -> sensor, from
:mod:`.init`) and ``w_k`` a rotation vector (rad, 3 parameters) relative to it, so the free
attitude parameters are near zero and of the same scale, which keeps the fit well conditioned.
``V`` is projected by :mod:`starcal.model.camera` (MODEL.md §3) with ``Dx = Dy = 1``: f, u0, v0
in px, q1 in px⁻², q2 in px⁻⁴, p1, p2 in px⁻¹.

The free vector is ``[free intrinsics (PARAMETER_NAMES order), w_0, w_1, ..., w_{K-1}]``.
Residuals are component-major and weighted, as in :class:`starcal.lab.problem.LabProblem`, so every
registered solver runs on this problem unchanged.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..model import camera
from ..model.parameters import INDEX, INTRINSIC, Parameters
from ..lab.problem import _inf_where_nan
from .data import SkyMatches

Array = NDArray[np.float64]

_INTR = [INDEX[n] for n in INTRINSIC]
#: Default bound on each attitude rotation-vector component, rad (about 5.7 deg): the starting
#: rotations are within arcminutes, so this only keeps global searches in a sensible box.
ATTITUDE_BOUND_RAD = 0.1


def skew(v: ArrayLike) -> Array:
    """Cross-product matrices ``[v]×`` of vectors ``v`` (..., 3); shape (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _coefficients(w: Array) -> tuple[Array, Array, Array]:
    # sin t / t, (1 - cos t) / t², (t - sin t) / t³ with series where t is tiny (no 0/0).
    t2 = np.sum(w * w, axis=-1)
    t = np.sqrt(t2)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / ts**2)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (ts - np.sin(ts)) / ts**3)
    return a, b, c


def rotation_from_vector(w: ArrayLike) -> Array:
    """Rodrigues: ``Exp(w) = I + (sin t / t) K + ((1 − cos t) / t²) K²``, ``K = [w]×``, ``t = |w|``.

    Parameters
    ----------
    w : array_like, shape (..., 3)
        Rotation vectors, rad.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    w = np.asarray(w, dtype=float)
    a, b, _ = _coefficients(w)
    K = skew(w)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def left_jacobian(w: ArrayLike) -> Array:
    """``J_l(w)`` with ``Exp(w + δ) ≈ Exp(J_l δ) Exp(w)``, so ``d(Exp(w) u)/dw = −[Exp(w) u]× J_l``.

    Parameters
    ----------
    w : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    w = np.asarray(w, dtype=float)
    _, b, c = _coefficients(w)
    K = skew(w)
    return np.eye(3) + b[..., None, None] * K + c[..., None, None] * (K @ K)


class SkyProblem:
    """Star matches, intrinsics and one attitude per image: weighted residuals ``(x̂ − x) w``, px.

    Implements :class:`starcal.lab.problem.LeastSquaresProblem`.

    Parameters
    ----------
    matches : SkyMatches
        Centroids and catalogue directions.
    parameters : Parameters
        Intrinsic start values, free flags and bounds, in pixel units (``Dx = Dy = 1``).
        Only intrinsic parameters may be free (the installation and beam angles have no meaning
        on the sky).
    R0 : array_like, shape (K, 3, 3)
        Starting rotations, celestial -> sensor, one per image.
    weights : array_like, shape (N,), optional
        Per-star weights multiplying both residuals (1/σ for known σ).
    attitude_bound : float
        Bound on each rotation-vector component, rad.

    Attributes
    ----------
    n_intrinsic : int
        Free intrinsics at the head of the free vector; ``3 K`` attitude parameters follow.
    free_names : tuple of str
        Intrinsic names, then ``w{k}_x``, ``w{k}_y``, ``w{k}_z`` for image ``k``.
    """

    def __init__(self, matches: SkyMatches, parameters: Parameters, R0: ArrayLike,
                 weights: ArrayLike | None = None, attitude_bound: float = ATTITUDE_BOUND_RAD):
        bad = [n for n in parameters.free_names if n not in INTRINSIC or n in ("Dx", "Dy")]
        if bad:
            raise ValueError(f"only f, u0, v0, q1, q2, p1, p2 may be free on the sky, not {bad}")
        self.matches = matches
        self.parameters = parameters
        self.R0 = np.asarray(R0, dtype=float).reshape(-1, 3, 3)
        K = matches.n_images
        if self.R0.shape[0] != K:
            raise ValueError(f"R0 holds {self.R0.shape[0]} rotations for {K} images")
        n = len(matches)
        self.n_images = K
        self.n_points = n
        self.n_residuals = 2 * n
        self.n_intrinsic = parameters.n_free
        self.n_free = self.n_intrinsic + 3 * K
        self.free_names = parameters.free_names + tuple(
            f"w{k}_{a}" for k in range(K) for a in "xyz")
        lo, hi = parameters.free_bounds
        self.lower = np.concatenate([lo, np.full(3 * K, -attitude_bound)])
        self.upper = np.concatenate([hi, np.full(3 * K, attitude_bound)])
        self.weights = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
        self._s = matches.directions  # (N, 3)
        self._img = matches.image
        self._obs = np.stack([matches.x, matches.y])  # (2, N)
        self._icols = [INTRINSIC.index(n) for n in parameters.free_names]
        self._rows = np.arange(n)

    # -- pieces of the free vector ----------------------------------------------------------
    def split(self, x: ArrayLike) -> tuple[Array, Array]:
        """Full parameter vector (14,) and rotation vectors (K, 3) of a free vector."""
        x = np.asarray(x, dtype=float)
        return self.parameters.unpack(x[: self.n_intrinsic]), x[self.n_intrinsic:].reshape(-1, 3)

    def attitudes(self, x: ArrayLike) -> Array:
        """Rotations celestial -> sensor, shape (K, 3, 3)."""
        _, w = self.split(x)
        return rotation_from_vector(w) @ self.R0

    def x0(self) -> Array:
        """The free vector of the start values: given intrinsics, attitudes ``R0``."""
        return np.concatenate([self.parameters.pack(), np.zeros(3 * self.n_images)])

    # -- model -------------------------------------------------------------------------------
    def predict(self, x: ArrayLike) -> Array:
        """Model pixels (2, N) of a free vector; NaN where a star falls behind the sensor."""
        full, _ = self.split(x)
        R = self.attitudes(x)
        Vc = np.einsum("nij,nj->in", R[self._img], self._s)
        return _project(Vc, full)

    def residuals(self, x: ArrayLike) -> Array:
        """Weighted residuals (2N,); +inf where a star falls behind the sensor."""
        r = ((self.predict(x) - self._obs) * self.weights).reshape(-1)
        return _inf_where_nan(r)

    def residuals_and_jacobian(self, x: ArrayLike) -> tuple[Array, Array]:
        """Weighted residuals (2N,) and their Jacobian (2N, P) w.r.t. the free vector."""
        full, w = self.split(x)
        R = rotation_from_vector(w) @ self.R0
        V = np.einsum("nij,nj->ni", R[self._img], self._s)  # (N, 3)
        Vc = V.T.copy()
        behind = Vc[2] <= 0
        if behind.any():
            Vc[:, behind] = np.nan
        f, u0, v0, q1, q2, p1, p2, Dx, Dy = (float(full[i]) for i in _INTR)
        xy, dpix_dV, dpix_dintr = camera.project_with_jacobian_cm(
            Vc, f, np.array([[u0], [v0]]), q1, q2, np.array([[p1], [p2]]),
            np.array([[1.0 / Dx], [1.0 / Dy]]))  # (2, N), (2, 3, N), (2, 9, N)
        n, ni = self.n_points, self.n_intrinsic
        wt = self.weights
        J = np.zeros((2, n, self.n_free))
        for col, k in enumerate(self._icols):
            J[:, :, col] = dpix_dintr[:, k] * wt
        # dV/dw_k = −[V]× J_l(w_k) for the stars of image k.
        dV_dw = -skew(V) @ left_jacobian(w)[self._img]  # (N, 3, 3)
        dpix_dw = np.einsum("ajn,njk->ank", dpix_dV, dV_dw) * wt[:, None]  # (2, N, 3)
        cols = ni + 3 * self._img[:, None] + np.arange(3)  # (N, 3)
        J[:, self._rows[:, None], cols] = dpix_dw
        r = _inf_where_nan(((xy - self._obs) * wt).reshape(-1))
        return r, J.reshape(2 * n, self.n_free)

    def residuals_batch(self, X: ArrayLike) -> Array:
        """Weighted residuals of a population of free vectors: (M, P) -> (M, 2N)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        M = X.shape[0]
        full = self.parameters.unpack(X[:, : self.n_intrinsic])  # (M, 14)
        W = X[:, self.n_intrinsic:].reshape(M, self.n_images, 3)
        R = rotation_from_vector(W) @ self.R0  # (M, K, 3, 3)
        Vc = np.einsum("mnij,nj->imn", R[:, self._img], self._s)  # (3, M, N)
        xy = _project(Vc, full.T[..., None])  # (2, M, N)
        r = (np.moveaxis(xy, 0, 1) - self._obs) * self.weights
        return _inf_where_nan(r.reshape(M, -1))

    def pixel_residuals(self, x: ArrayLike) -> Array:
        """Unweighted residuals ``x̂ − x`` in px, shape (N, 2)."""
        return (self.predict(x) - self._obs).T


def _project(Vc: Array, full: Array) -> Array:
    # full: (14,) or (14, M, 1); NaN where a star is behind the sensor.
    nd = Vc.ndim
    behind = Vc[2] <= 0
    if np.any(behind):
        Vc = np.where(behind, np.nan, Vc)
    f, u0, v0, q1, q2, p1, p2, Dx, Dy = (full[i] for i in _INTR)
    return camera.project_cm(Vc, f, camera.pair(u0, v0, nd), q1, q2, camera.pair(p1, p2, nd),
                             camera.pair(1.0 / Dx, 1.0 / Dy, nd))
