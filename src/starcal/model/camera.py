"""The star sensor's intrinsic model (MODEL.md §3): sensor-frame direction <-> pixel.

Pure functions on arrays.  They know nothing of turntables or star catalogues: a direction
``V`` in the sensor frame goes in, a pixel comes out (and back).  All arguments broadcast
against each other, so a population of parameter sets (shape ``(M, 1)``) can be evaluated
over ``N`` directions (shape ``(M, N, 3)`` or ``(N, 3)``) in one call.

Units: ``f`` and the pixel size ``Dx``, ``Dy`` in mm, ``u0``, ``v0`` in px, ``q1`` in mm⁻²,
``q2`` in mm⁻⁴, ``p1``, ``p2`` in mm⁻¹.  Pixel (0, 0) is the centre of the top-left pixel;
x is the column and y the row.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Order of the intrinsic parameters in the columns of :func:`project_with_jacobian`
#: (:data:`starcal.model.parameters.INTRINSIC`).
INTRINSIC_NAMES = ("f", "u0", "v0", "q1", "q2", "p1", "p2", "Dx", "Dy")

Array = NDArray[np.float64]


class Projection(NamedTuple):
    """Pixels of directions and their derivatives.

    Attributes
    ----------
    x, y : ndarray, shape (...)
        Column and row in px.
    d_dV : ndarray, shape (..., 2, 3)
        d(x, y) / dV, px per unit of the (not necessarily unit) direction vector.
    d_dintrinsics : ndarray, shape (..., 2, 9)
        d(x, y) / d(intrinsics) in the order :data:`INTRINSIC_NAMES`.
    """

    x: Array
    y: Array
    d_dV: Array
    d_dintrinsics: Array


def distortion(X: ArrayLike, Y: ArrayLike, q1, q2, p1, p2) -> tuple[Array, Array]:
    """Distortion (δx, δy) in mm at ideal focal-plane coordinates (X, Y) in mm."""
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    r2 = X * X + Y * Y
    k = q1 * r2 + q2 * r2 * r2
    dx = X * k + p1 * (r2 + 2 * X * X) + 2 * p2 * X * Y
    dy = Y * k + p2 * (r2 + 2 * Y * Y) + 2 * p1 * X * Y
    return dx, dy


def pair(a, b, ndim: int) -> Array:
    """Stack two parameters (scalars, or arrays broadcastable to ``(...)``) as ``(2, ...)``
    padded to ``ndim`` dimensions, for the component-major kernels."""
    if np.ndim(a) == 0 and np.ndim(b) == 0:
        return np.array([a, b], dtype=float).reshape((2,) + (1,) * (ndim - 1))
    out = np.stack(np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float)))
    return out.reshape(out.shape + (1,) * (ndim - out.ndim))


def project_cm(Vc: Array, f, uv0: Array, q1, q2, pp: Array, inv_pix: Array) -> Array:
    """Component-major projection kernel.

    Parameters
    ----------
    Vc : ndarray, shape (3, ...)
        Sensor-frame directions, component first.
    f, q1, q2 : float or ndarray broadcastable to ``(...)``
    uv0, pp, inv_pix : ndarray, shape (2, ...) broadcastable
        (u0, v0), (p1, p2) and (1/Dx, 1/Dy) from :func:`pair`.

    Returns
    -------
    ndarray, shape (2, ...)
        (x, y) in px.
    """
    P = Vc[:2] * (f / Vc[2])
    PP = P * P
    r2 = PP[0] + PP[1]
    kk = 1.0 + r2 * (q1 + q2 * r2)
    XY2 = 2.0 * (P[0] * P[1])
    # δx = X k + p1 (r² + 2X²) + 2 p2 XY,  δy = Y k + p2 (r² + 2Y²) + 2 p1 XY
    Pd = P * kk + pp * (r2 + 2.0 * PP) + pp[::-1] * XY2
    return uv0 + Pd * inv_pix


def project_columns(Vc: Array, intrinsics) -> Array:
    """:func:`project_cm` of component-major directions ``Vc`` (3, ...) with the nine
    ``intrinsics`` in :data:`INTRINSIC_NAMES` order (scalars, or arrays broadcastable to
    ``(...)`` for a population); NaN where a direction is behind the sensor (V3 <= 0).

    Returns
    -------
    ndarray, shape (2, ...)
    """
    nd = Vc.ndim
    behind = Vc[2] <= 0
    if np.any(behind):
        Vc = np.where(behind, np.nan, Vc)
    f, u0, v0, q1, q2, p1, p2, Dx, Dy = intrinsics
    return project_cm(Vc, f, pair(u0, v0, nd), q1, q2, pair(p1, p2, nd),
                      pair(1.0 / Dx, 1.0 / Dy, nd))


def project_columns_with_jacobian(Vc: Array, intrinsics) -> tuple[Array, Array, Array]:
    """:func:`project_with_jacobian_cm` of directions ``Vc`` (3, N) with the nine scalar
    ``intrinsics``; NaN where a direction is behind the sensor.

    Returns
    -------
    xy : ndarray, shape (2, N)
    d_dV : ndarray, shape (2, 3, N)
    d_dintrinsics : ndarray, shape (2, 9, N)
    """
    behind = Vc[2] <= 0
    if behind.any():
        Vc = np.where(behind, np.nan, Vc)
    f, u0, v0, q1, q2, p1, p2, Dx, Dy = (float(v) for v in intrinsics)
    return project_with_jacobian_cm(Vc, f, np.array([[u0], [v0]]), q1, q2,
                                    np.array([[p1], [p2]]), np.array([[1.0 / Dx], [1.0 / Dy]]))


def project(V: ArrayLike, f, u0, v0, q1, q2, p1, p2, Dx, Dy) -> tuple[Array, Array]:
    """Pixel coordinates of sensor-frame directions.

    Parameters
    ----------
    V : array_like, shape (..., 3)
        Directions in the sensor frame; need not be unit, must have ``V[..., 2] > 0``
        (the caller checks: a point behind the sensor is bad input, not a number).
    f, u0, v0, q1, q2, p1, p2, Dx, Dy : array_like
        Intrinsics, broadcastable against ``V[..., 0]``.

    Returns
    -------
    x, y : ndarray, shape (...)
        Column and row in px.
    """
    V = np.asarray(V, dtype=float)
    shape = np.broadcast_shapes(V.shape[:-1],
                                *(np.shape(a) for a in (f, u0, v0, q1, q2, p1, p2, Dx, Dy)))
    Vc = np.moveaxis(np.broadcast_to(V, shape + (3,)), -1, 0)
    nd = Vc.ndim
    xy = project_cm(Vc, f, pair(u0, v0, nd), q1, q2, pair(p1, p2, nd),
                    pair(1.0 / np.asarray(Dx, float), 1.0 / np.asarray(Dy, float), nd))
    return xy[0], xy[1]


def project_with_jacobian(V: ArrayLike, f, u0, v0, q1, q2, p1, p2, Dx, Dy) -> Projection:
    """Pixels of sensor-frame directions with the analytic Jacobian.

    Same arguments as :func:`project`, with scalar intrinsics.  Returns a :class:`Projection`
    holding the pixels, d(x, y)/dV and d(x, y)/d(intrinsics).
    """
    Vc = np.moveaxis(np.asarray(V, dtype=float), -1, 0)
    nd = Vc.ndim
    xy, dV, J = project_with_jacobian_cm(Vc, f, pair(u0, v0, nd), q1, q2, pair(p1, p2, nd),
                                         pair(1.0 / Dx, 1.0 / Dy, nd))
    axes = tuple(range(2, dV.ndim)) + (0, 1)
    return Projection(xy[0], xy[1], dV.transpose(axes), J.transpose(axes))


def project_with_jacobian_cm(Vc: Array, f: float, uv0: Array, q1: float, q2: float,
                             pp: Array, inv_pix: Array) -> tuple[Array, Array, Array]:
    """:func:`project_cm` with the analytic Jacobian, for hot loops (scalar intrinsics).

    Returns
    -------
    xy : ndarray, shape (2, ...)
        Pixels.
    d_dV : ndarray, shape (2, 3, ...)
        d(x, y)/dV.
    d_dintrinsics : ndarray, shape (2, 9, ...)
        d(x, y)/d(intrinsics) in :data:`INTRINSIC_NAMES` order.
    """
    inv3 = 1.0 / Vc[2]
    AB = Vc[:2] * inv3  # (a, b) = (V1/V3, V2/V3)
    P = f * AB
    PP = P * P
    r2 = PP[0] + PP[1]
    r4 = r2 * r2
    kk = 1.0 + q1 * r2 + q2 * r4
    XY = P[0] * P[1]
    T = r2 + 2.0 * PP  # (r² + 2X², r² + 2Y²)
    Pd = P * kk + pp * T + (2.0 * XY) * pp[::-1]
    xy = uv0 + Pd * inv_pix

    # d(xd, yd)/d(X, Y) is symmetric, [[D0, c], [c, D1]].
    dk = 2.0 * (q1 + 2.0 * q2 * r2)
    c = dk * XY + 2.0 * (pp[0] * P[1] + pp[1] * P[0])
    D = kk + dk * PP + 6.0 * pp * P + 2.0 * pp[::-1] * P[::-1]
    G = D * AB + c * AB[::-1]  # d(xd, yd)/df
    F = (f * inv3) * inv_pix  # (2, ...)

    shape = r2.shape
    dV = np.empty((2, 3) + shape)
    dV[0, 0] = F[0] * D[0]
    dV[0, 1] = F[0] * c
    dV[1, 0] = F[1] * c
    dV[1, 1] = F[1] * D[1]
    dV[:, 2] = -F * G

    J = np.zeros((2, 9) + shape)
    J[:, 0] = inv_pix * G
    J[0, 1] = 1.0
    J[1, 2] = 1.0
    J[:, 3] = inv_pix * (P * r2)
    J[:, 4] = inv_pix * (P * r4)
    J[0, 5] = inv_pix[0] * T[0]
    J[1, 5] = inv_pix[1] * (2.0 * XY)
    J[0, 6] = inv_pix[0] * (2.0 * XY)
    J[1, 6] = inv_pix[1] * T[1]
    J[0, 7] = -Pd[0] * inv_pix[0] ** 2
    J[1, 8] = -Pd[1] * inv_pix[1] ** 2
    return xy, dV, J


class Unprojection(NamedTuple):
    """Unit directions of pixels.

    Attributes
    ----------
    V : ndarray, shape (..., 3)
        Unit directions in the sensor frame (``V[..., 2] > 0``).
    converged : ndarray of bool, shape (...)
        False where the iterative undistortion did not reach its tolerance.
    iterations : int
        Newton iterations used.
    """

    V: Array
    converged: NDArray[np.bool_]
    iterations: int


#: Up to this many points :func:`undistort` and :func:`unproject` run compiled loops (the
#: same arithmetic in the same order), where NumPy's per-call overhead dominates; above it
#: NumPy's vectorised passes cost as little per point (and a simulation of 300,000 positions
#: was measured to peak 50 MB higher in resident memory through the loops).
SMALL = 4096


def undistort(xd: ArrayLike, yd: ArrayLike, q1, q2, p1, p2, *, tol: float = 1e-13,
              max_iter: int = 50) -> tuple[Array, Array, NDArray[np.bool_], int]:
    """Ideal (X, Y) in mm whose distorted image is (xd, yd) in mm, by Newton's method.

    Newton on the 2x2 system ``(X, Y) + δ(X, Y) = (xd, yd)`` converges quadratically where
    the distortion is a small perturbation; where it is not (wildly bogus coefficients, points
    far outside the field), the returned mask says so instead of returning a wrong answer.

    Returns
    -------
    X, Y : ndarray
        Ideal coordinates in mm.
    converged : ndarray of bool
        ``|correction| <= tol * (1 + |X| + |Y|)`` reached at each point, on the near side of
        any fold of the distortion.
    iterations : int
    """
    xd = np.asarray(xd, dtype=float)
    yd = np.asarray(yd, dtype=float)
    coefficients = (q1, q2, p1, p2)
    if xd.shape == yd.shape and xd.size <= SMALL and all(np.ndim(c) == 0 for c in coefficients):
        # The compiled loop (same arithmetic, the same answers): NumPy's per-call overhead
        # over a few Newton steps was most of a lab calibration's angular errors.
        from . import _kernels

        X, Y = np.empty(xd.size), np.empty(xd.size)
        ok = np.empty(xd.size, dtype=bool)
        it = _kernels.undistort(xd.ravel(), yd.ravel(), *map(float, coefficients), float(tol),
                                int(max_iter), X, Y, ok)
        return X.reshape(xd.shape), Y.reshape(xd.shape), ok.reshape(xd.shape), int(it)
    X = xd.copy()
    Y = yd.copy()
    converged = np.zeros(np.broadcast(xd, yd).shape, dtype=bool)
    it = 0
    for it in range(1, max_iter + 1):
        r2 = X * X + Y * Y
        k = q1 * r2 + q2 * r2 * r2
        dk = 2.0 * (q1 + 2.0 * q2 * r2)
        fx = X + X * k + p1 * (r2 + 2 * X * X) + 2 * p2 * X * Y - xd
        fy = Y + Y * k + p2 * (r2 + 2 * Y * Y) + 2 * p1 * X * Y - yd
        a11 = 1 + k + dk * X * X + 6 * p1 * X + 2 * p2 * Y
        a12 = dk * X * Y + 2 * p1 * Y + 2 * p2 * X
        a21 = dk * X * Y + 2 * p2 * X + 2 * p1 * Y
        a22 = 1 + k + dk * Y * Y + 6 * p2 * Y + 2 * p1 * X
        det = a11 * a22 - a12 * a21
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = (a22 * fx - a12 * fy) / det
            sy = (a11 * fy - a21 * fx) / det
        X = X - sx
        Y = Y - sy
        converged = np.abs(sx) + np.abs(sy) <= tol * (1.0 + np.abs(X) + np.abs(Y))
        if converged.all():
            break
    # A root beyond a fold of the distortion (non-positive Jacobian determinant, or beyond both
    # folds where the radial factor 1 + k turns negative and mirrors the point through the
    # principal point) solves the polynomial but is not the star's direction.
    r2 = X * X + Y * Y
    k = q1 * r2 + q2 * r2 * r2
    dk = 2.0 * (q1 + 2.0 * q2 * r2)
    a11 = 1 + k + dk * X * X + 6 * p1 * X + 2 * p2 * Y
    a12 = dk * X * Y + 2 * p1 * Y + 2 * p2 * X  # the Jacobian is symmetric
    a22 = 1 + k + dk * Y * Y + 6 * p2 * Y + 2 * p1 * X
    with np.errstate(invalid="ignore"):
        converged &= (np.isfinite(X) & np.isfinite(Y) & (a11 * a22 - a12 * a12 > 0)
                      & (1 + k > 0))
    return X, Y, converged, it


def unproject(x: ArrayLike, y: ArrayLike, f, u0, v0, q1, q2, p1, p2, Dx, Dy, *,
              tol: float = 1e-13, max_iter: int = 50) -> Unprojection:
    """Unit sensor-frame directions of pixels: the inverse of :func:`project`.

    Parameters
    ----------
    x, y : array_like, shape (...)
        Column and row in px.
    f, u0, v0, q1, q2, p1, p2, Dx, Dy : float
        Intrinsics (units in the module docstring).

    Returns
    -------
    Unprojection
        ``V`` of shape ``(..., 3)`` and the per-point convergence mask.
    """
    xd = (np.asarray(x, dtype=float) - u0) * Dx
    yd = (np.asarray(y, dtype=float) - v0) * Dy
    X, Y, ok, it = undistort(xd, yd, q1, q2, p1, p2, tol=tol, max_iter=max_iter)
    if np.ndim(f) == 0 and X.size <= SMALL:
        from . import _kernels

        V = np.empty(X.shape + (3,))
        _kernels.unit_directions(np.ravel(X), np.ravel(Y), float(f), V.reshape(-1, 3))
        return Unprojection(V, ok, it)
    V = np.stack([X, Y, np.broadcast_to(np.asarray(f, dtype=float), X.shape)], axis=-1)
    V /= np.linalg.norm(V, axis=-1, keepdims=True)
    return Unprojection(V, ok, it)
