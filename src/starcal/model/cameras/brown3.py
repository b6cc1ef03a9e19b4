"""``brown3``: pinhole + Brown with a third radial term (r², r⁴, r⁶) and tangential distortion.

OpenCV's default model (``k1, k2, p1, p2, k3``) in pixel units: a point at the ideal
focal-plane offset ``(X, Y) = f (V1, V2) / V3`` (px) moves by
``(X, Y)(q1 r² + q2 r⁴ + q3 r⁶) + (p1 (r² + 2X²) + 2 p2 XY, p2 (r² + 2Y²) + 2 p1 XY)``; with
``q3 = 0`` it is :mod:`.brown`.  f, u0, v0 in px, q1 px⁻², q2 px⁻⁴, q3 px⁻⁶, p1, p2 px⁻¹.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .brown import MAX_FIELD_RAD, focal_from_fov, radial_extent
from .record import PINHOLE_DESCRIPTIONS, PINHOLE_UNITS, CameraModel


def _distort(X, Y, q1, q2, q3, p1, p2):
    r2 = X * X + Y * Y
    k = r2 * (q1 + r2 * (q2 + r2 * q3))
    return (X + X * k + p1 * (r2 + 2 * X * X) + 2 * p2 * X * Y,
            Y + Y * k + p2 * (r2 + 2 * Y * Y) + 2 * p1 * X * Y, r2, k)


def _partials(X, Y, q1, q2, q3, p1, p2, r2, k):
    # d(xd, yd)/d(X, Y) = [[a11, c], [c, a22]] (symmetric).
    dk = 2.0 * (q1 + r2 * (2.0 * q2 + 3.0 * q3 * r2))
    a11 = 1 + k + dk * X * X + 6 * p1 * X + 2 * p2 * Y
    a22 = 1 + k + dk * Y * Y + 6 * p2 * Y + 2 * p1 * X
    c = dk * X * Y + 2 * p1 * Y + 2 * p2 * X
    return a11, c, a22


def project(V, theta):
    """Pixels (..., 2) of directions ``V`` (..., 3); NaN beyond 80° off the axis."""
    f, u0, v0, q1, q2, q3, p1, p2 = theta
    V = np.asarray(V, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        X, Y = f * V[..., 0] / V[..., 2], f * V[..., 1] / V[..., 2]
    xd, yd, _, _ = _distort(X, Y, q1, q2, q3, p1, p2)
    xy = np.stack([u0 + xd, v0 + yd], axis=-1)
    with np.errstate(invalid="ignore"):
        xy[~(np.arctan2(np.hypot(V[..., 0], V[..., 1]), V[..., 2]) <= MAX_FIELD_RAD)] = np.nan
    return xy


def project_with_jacobian(V, theta):
    """Pixels (N, 2), d/dV (N, 2, 3) and d/dθ (N, 2, 8) of directions ``V`` (N, 3)."""
    f, u0, v0, q1, q2, q3, p1, p2 = theta
    V = np.asarray(V, dtype=float)
    inv3 = 1.0 / V[:, 2]
    a, b = V[:, 0] * inv3, V[:, 1] * inv3
    X, Y = f * a, f * b
    xd, yd, r2, k = _distort(X, Y, q1, q2, q3, p1, p2)
    a11, c, a22 = _partials(X, Y, q1, q2, q3, p1, p2, r2, k)
    F = f * inv3
    E = np.empty((len(V), 2, 3))
    E[:, 0, 0], E[:, 0, 1] = F * a11, F * c
    E[:, 1, 0], E[:, 1, 1] = F * c, F * a22
    G0, G1 = a11 * a + c * b, c * a + a22 * b  # d(xd, yd)/df
    E[:, 0, 2], E[:, 1, 2] = -F * G0, -F * G1
    D = np.zeros((len(V), 2, 8))
    D[:, 0, 0], D[:, 1, 0] = G0, G1
    D[:, 0, 1] = 1.0
    D[:, 1, 2] = 1.0
    for j, rk in enumerate((r2, r2 * r2, r2 * r2 * r2)):
        D[:, 0, 3 + j], D[:, 1, 3 + j] = X * rk, Y * rk
    D[:, 0, 6], D[:, 1, 6] = r2 + 2 * X * X, 2 * X * Y
    D[:, 0, 7], D[:, 1, 7] = 2 * X * Y, r2 + 2 * Y * Y
    return np.stack([u0 + xd, v0 + yd], axis=-1), E, D


def unproject(xy, theta, *, tol=1e-13, max_iter=50):
    """Unit directions (..., 3) of pixels (..., 2) and the mask of those that converged
    (Newton on the 2x2 system, as :func:`starcal.model.camera.undistort`; a root beyond a
    fold, where the Jacobian determinant or ``1 + k`` is not positive, counts as not
    converged)."""
    f, u0, v0, q1, q2, q3, p1, p2 = (float(v) for v in theta)
    xy = np.asarray(xy, dtype=float)
    xd, yd = xy[..., 0] - u0, xy[..., 1] - v0
    X, Y = xd.copy(), yd.copy()
    ok = np.zeros(xd.shape, dtype=bool)
    for _ in range(max_iter):
        fx, fy, r2, k = _distort(X, Y, q1, q2, q3, p1, p2)
        a11, c, a22 = _partials(X, Y, q1, q2, q3, p1, p2, r2, k)
        det = a11 * a22 - c * c
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = (a22 * (fx - xd) - c * (fy - yd)) / det
            sy = (a11 * (fy - yd) - c * (fx - xd)) / det
        X, Y = X - sx, Y - sy
        ok = np.abs(sx) + np.abs(sy) <= tol * (1.0 + np.abs(X) + np.abs(Y))
        if ok.all():
            break
    _, _, r2, k = _distort(X, Y, q1, q2, q3, p1, p2)
    a11, c, a22 = _partials(X, Y, q1, q2, q3, p1, p2, r2, k)
    with np.errstate(invalid="ignore"):
        ok &= np.isfinite(X) & np.isfinite(Y) & (a11 * a22 - c * c > 0) & (1 + k > 0)
    V = np.stack([X, Y, np.full(X.shape, f)], axis=-1)
    V /= np.linalg.norm(V, axis=-1, keepdims=True)
    return V, ok


@njit(cache=True)
def rows(V, theta, cos_limit, want_jac, xy, E, D):
    """Compiled :func:`project_with_jacobian` of every row of ``V`` (N, 3) into ``xy`` (N, 2),
    ``E`` (N, 2, 3) and ``D`` (N, 2, 8) (the last two only with ``want_jac``); NaN beyond the
    angle whose cosine is ``cos_limit``."""
    f, u0, v0, q1, q2, q3 = theta[0], theta[1], theta[2], theta[3], theta[4], theta[5]
    p1, p2 = theta[6], theta[7]
    for n in range(V.shape[0]):
        V0, V1, V2 = V[n, 0], V[n, 1], V[n, 2]
        if not V2 > cos_limit * math.sqrt(V0 * V0 + V1 * V1 + V2 * V2):
            xy[n, 0] = np.nan
            xy[n, 1] = np.nan
            if want_jac:
                E[n] = 0.0
                D[n] = 0.0
            continue
        inv3 = 1.0 / V2
        a, b = V0 * inv3, V1 * inv3
        X, Y = f * a, f * b
        r2 = X * X + Y * Y
        k = r2 * (q1 + r2 * (q2 + r2 * q3))
        XY = X * Y
        xy[n, 0] = u0 + X + X * k + p1 * (r2 + 2 * X * X) + 2 * p2 * XY
        xy[n, 1] = v0 + Y + Y * k + p2 * (r2 + 2 * Y * Y) + 2 * p1 * XY
        if not want_jac:
            continue
        dk = 2.0 * (q1 + r2 * (2.0 * q2 + 3.0 * q3 * r2))
        a11 = 1 + k + dk * X * X + 6 * p1 * X + 2 * p2 * Y
        a22 = 1 + k + dk * Y * Y + 6 * p2 * Y + 2 * p1 * X
        c = dk * XY + 2 * p1 * Y + 2 * p2 * X
        F = f * inv3
        G0, G1 = a11 * a + c * b, c * a + a22 * b
        E[n, 0, 0], E[n, 0, 1], E[n, 0, 2] = F * a11, F * c, -F * G0
        E[n, 1, 0], E[n, 1, 1], E[n, 1, 2] = F * c, F * a22, -F * G1
        D[n, 0, 0], D[n, 1, 0] = G0, G1
        D[n, 0, 1], D[n, 1, 1] = 1.0, 0.0
        D[n, 0, 2], D[n, 1, 2] = 0.0, 1.0
        rk = r2
        for j in range(3):
            D[n, 0, 3 + j], D[n, 1, 3 + j] = X * rk, Y * rk
            rk = rk * r2
        D[n, 0, 6], D[n, 1, 6] = r2 + 2 * X * X, 2 * XY
        D[n, 0, 7], D[n, 1, 7] = 2 * XY, r2 + 2 * Y * Y


MODEL = CameraModel(
    name="brown3",
    title="pinhole + Brown radial (r², r⁴, r⁶) and tangential distortion (OpenCV's default)",
    distortion=("q1", "q2", "q3", "p1", "p2"),
    units={**PINHOLE_UNITS, "q1": "px^-2", "q2": "px^-4", "q3": "px^-6", "p1": "px^-1",
           "p2": "px^-1"},
    descriptions={**PINHOLE_DESCRIPTIONS, "q1": "radial distortion, r^2",
                  "q2": "radial distortion, r^4", "q3": "radial distortion, r^6",
                  "p1": "tangential distortion", "p2": "tangential distortion"},
    radial=("q1", "q2", "q3"),
    max_field_rad=MAX_FIELD_RAD,
    candidates={"q1q2q3": ("q1", "q2", "q3"), "full": ("q1", "q2", "q3", "p1", "p2")},
    project_raw=project, project_with_jacobian=project_with_jacobian, unproject_raw=unproject,
    kernel=rows, radial_extent=radial_extent, focal_from_fov=focal_from_fov,
    methods=("lm", "woa", "woa-lm"), exports=("opencv",),
    bound_fraction={"p1": 0.01, "p2": 0.01},
)
