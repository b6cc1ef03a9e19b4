"""Compiled kernels for the laboratory model's hot path.

The vectorised NumPy functions in :mod:`.camera` and :mod:`.turntable` are the reference
implementation; these loops compute exactly the same residuals and Jacobian (the unit tests
hold them to 1e-12 of each other) without NumPy's per-call overhead, which dominates at a few
hundred points.  Full parameter vectors use :data:`~starcal.model.parameters.PARAMETER_NAMES`
order: f, u0, v0, q1, q2, p1, p2, phi1, phi2, phi3, Dx, Dy, alpha, beta.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def _rotation(phi1, phi2, phi3, R, dR):
    # R_mr = Rx(φ1) Ry(φ2) Rz(φ3) and dR_mr/dφk, written out.
    c1, s1 = math.cos(phi1), math.sin(phi1)
    c2, s2 = math.cos(phi2), math.sin(phi2)
    c3, s3 = math.cos(phi3), math.sin(phi3)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, c1, -s1], [0.0, s1, c1]])
    Ry = np.array([[c2, 0.0, s2], [0.0, 1.0, 0.0], [-s2, 0.0, c2]])
    Rz = np.array([[c3, -s3, 0.0], [s3, c3, 0.0], [0.0, 0.0, 1.0]])
    dRx = np.array([[0.0, 0.0, 0.0], [0.0, -s1, -c1], [0.0, c1, -s1]])
    dRy = np.array([[-s2, 0.0, c2], [0.0, 0.0, 0.0], [-c2, 0.0, -s2]])
    dRz = np.array([[-s3, -c3, 0.0], [c3, -s3, 0.0], [0.0, 0.0, 0.0]])
    RyRz = Ry @ Rz
    R[:, :] = Rx @ RyRz
    dR[0] = dRx @ RyRz
    dR[1] = Rx @ (dRy @ Rz)
    dR[2] = (Rx @ Ry) @ dRz


@njit(cache=True)
def _rotation_only(phi1, phi2, phi3):
    # R_mr = Rx(φ1) Ry(φ2) Rz(φ3) as nine scalars, no allocation (population hot path).
    c1, s1 = math.cos(phi1), math.sin(phi1)
    c2, s2 = math.cos(phi2), math.sin(phi2)
    c3, s3 = math.cos(phi3), math.sin(phi3)
    return (c2 * c3, -c2 * s3, s2,
            s1 * s2 * c3 + c1 * s3, -s1 * s2 * s3 + c1 * c3, -s1 * c2,
            -c1 * s2 * c3 + s1 * s3, c1 * s2 * s3 + s1 * c3, c1 * c2)


@njit(inline="always")
def project(V0, V1, V2, f, q1, q2, p1, p2):
    """Distorted focal-plane point ``(xd, yd)`` of the sensor-frame vector V (V2 > 0), scalars.

    MODEL.md §2: X = f V0/V2, Y = f V1/V2, then the distortion.  Inlined (numba) into every
    compiled kernel, lab and sky, so the compiled model is written once, beside its NumPy
    reference :func:`starcal.model.camera.project_cm`.  numba's cache does not see an edit here
    from the kernels of other modules (:mod:`starcal.sky._kernels`): after editing, delete the
    ``__pycache__`` folders.
    """
    inv3 = 1.0 / V2
    X = f * (V0 * inv3)
    Y = f * (V1 * inv3)
    XX, YY, XY = X * X, Y * Y, X * Y
    r2 = XX + YY
    kk = 1.0 + q1 * r2 + q2 * (r2 * r2)  # as in project_with_partials, to the last bit
    return (X * kk + p1 * (r2 + 2.0 * XX) + 2.0 * p2 * XY,
            Y * kk + p2 * (r2 + 2.0 * YY) + 2.0 * p1 * XY)


@njit(inline="always")
def project_with_partials(V0, V1, V2, f, q1, q2, p1, p2, dD, off):
    """:func:`project` and its derivatives, scalars.

    Returns ``xd, yd, D0, c, D1, G0, G1, F``: ``d(xd, yd)/d(X, Y) = [[D0, c], [c, D1]]``,
    ``d(xd, yd)/df = (G0, G1)`` and ``d(xd, yd)/dV = F [[D0, c, −G0], [c, D1, −G1]]`` with
    ``F = f / V2``; ``d(xd, yd)/d(q1, q2, p1, p2)`` go into ``dD[0:2, off:off + 4]``.
    """
    inv3 = 1.0 / V2
    a = V0 * inv3
    b = V1 * inv3
    X = f * a
    Y = f * b
    XX, YY, XY = X * X, Y * Y, X * Y
    r2 = XX + YY
    r4 = r2 * r2
    kk = 1.0 + q1 * r2 + q2 * r4
    Tx = r2 + 2.0 * XX
    Ty = r2 + 2.0 * YY
    dk = 2.0 * (q1 + 2.0 * q2 * r2)
    c = dk * XY + 2.0 * (p1 * Y + p2 * X)
    D0 = kk + dk * XX + 6.0 * p1 * X + 2.0 * p2 * Y
    D1 = kk + dk * YY + 6.0 * p2 * Y + 2.0 * p1 * X
    dD[0, off] = X * r2
    dD[1, off] = Y * r2
    dD[0, off + 1] = X * r4
    dD[1, off + 1] = Y * r4
    dD[0, off + 2] = Tx
    dD[1, off + 2] = 2.0 * XY
    dD[0, off + 3] = 2.0 * XY
    dD[1, off + 3] = Ty
    return (X * kk + p1 * Tx + 2.0 * p2 * XY, Y * kk + p2 * Ty + 2.0 * p1 * XY,
            D0, c, D1, D0 * a + c * b, c * a + D1 * b, f * inv3)

@njit(cache=True, error_model="numpy")
def _lab_rows(full, w0a, w1a, w2a, o0, o1, weights, ex, ey):
    # The residuals' loop without a branch: a point behind the sensor is computed (NumPy's
    # error model: its division gives inf or NaN instead of raising) and then replaced by
    # +inf.  Over 1-D rows the loop then compiles to SIMD instructions, the same IEEE
    # operations on four points at once: the same answers, 2.3x faster (measured at 197 points).
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotation_only(full[7], full[8], full[9])
    f, u0, v0, q1, q2, p1, p2 = full[0], full[1], full[2], full[3], full[4], full[5], full[6]
    sx, sy = 1.0 / full[10], 1.0 / full[11]
    for i in range(w0a.shape[0]):
        w0, w1, w2 = w0a[i], w1a[i], w2a[i]
        V2 = r20 * w0 + r21 * w1 + r22 * w2
        xd, yd = project(r00 * w0 + r01 * w1 + r02 * w2, r10 * w0 + r11 * w1 + r12 * w2, V2,
                         f, q1, q2, p1, p2)
        wt = weights[i]
        front = V2 > 0.0
        ex[i] = (u0 + xd * sx - o0[i]) * wt if front else np.inf
        ey[i] = (v0 + yd * sy - o1[i]) * wt if front else np.inf


@njit(cache=True)
def lab_residuals(full, wc, obs, weights, out):
    """Weighted residuals (component-major, length 2N) of one full vector; +inf behind the sensor.

    ``wc`` (3, N): the beam in the turntable's moving frame; ``obs`` (2, N) observed px.
    """
    n = wc.shape[1]
    _lab_rows(full, wc[0], wc[1], wc[2], obs[0], obs[1], weights, out[:n], out[n:])


@njit(cache=True)
def lab_residuals_batch(F, wc, obs, weights, out):
    """:func:`lab_residuals` for each row of ``F`` (M, 14) into ``out`` (M, 2N)."""
    n = wc.shape[1]
    for m in range(F.shape[0]):
        _lab_rows(F[m], wc[0], wc[1], wc[2], obs[0], obs[1], weights, out[m, :n], out[m, n:])


@njit(cache=True)
def lab_residuals_and_jacobian(full, wc, dwc, obs, weights, cols, r, J):
    """Weighted residuals ``r`` (2N,) and their Jacobian ``J`` (2N, P) w.r.t. the parameters
    ``cols`` (P,) (indices into the full vector: the free ones).

    ``dwc`` (2, 3, N): d(beam in the moving frame)/d(α, β).  Rows of points behind the
    sensor get +inf residuals and zero derivatives.
    """
    n = wc.shape[1]
    R = np.empty((3, 3))
    dR = np.empty((3, 3, 3))
    _rotation(full[7], full[8], full[9], R, dR)
    f, u0, v0, q1, q2, p1, p2 = full[0], full[1], full[2], full[3], full[4], full[5], full[6]
    sx, sy = 1.0 / full[10], 1.0 / full[11]
    dV = np.empty((5, 3))
    jx = np.zeros(14)  # one point's full Jacobian rows; copied to the free columns below
    jy = np.zeros(14)
    dD = np.empty((2, 4))  # d(xd, yd)/d(q1, q2, p1, p2) of one point
    for i in range(n):
        w0, w1, w2 = wc[0, i], wc[1, i], wc[2, i]
        V0 = R[0, 0] * w0 + R[0, 1] * w1 + R[0, 2] * w2
        V1 = R[1, 0] * w0 + R[1, 1] * w1 + R[1, 2] * w2
        V2 = R[2, 0] * w0 + R[2, 1] * w1 + R[2, 2] * w2
        wt = weights[i]
        if not V2 > 0.0:
            r[i] = np.inf
            r[n + i] = np.inf
            J[i, :] = 0.0
            J[n + i, :] = 0.0
            continue
        xd, yd, xX, c, yY, gx, gy, F = project_with_partials(V0, V1, V2, f, q1, q2, p1, p2, dD, 0)
        r[i] = (u0 + xd * sx - obs[0, i]) * wt
        r[n + i] = (v0 + yd * sy - obs[1, i]) * wt
        ax, ay = sx * wt, sy * wt
        jx[0] = ax * gx
        jy[0] = ay * gy
        jx[1] = wt
        jy[1] = 0.0
        jx[2] = 0.0
        jy[2] = wt
        for j in range(4):
            jx[3 + j] = ax * dD[0, j]
            jy[3 + j] = ay * dD[1, j]
        jx[10] = -xd * sx * ax
        jy[10] = 0.0
        jx[11] = 0.0
        jy[11] = -yd * sy * ay
        # Angles: dV/dφk = dR_k w, dV/dα,β = R dw.
        for k in range(3):
            for j in range(3):
                dV[k, j] = dR[k, j, 0] * w0 + dR[k, j, 1] * w1 + dR[k, j, 2] * w2
        for k in range(2):
            for j in range(3):
                dV[3 + k, j] = (R[j, 0] * dwc[k, 0, i] + R[j, 1] * dwc[k, 1, i]
                                + R[j, 2] * dwc[k, 2, i])
        fx = F * ax
        fy = F * ay
        for k in range(5):
            col = 7 + k if k < 3 else 9 + k
            jx[col] = fx * (xX * dV[k, 0] + c * dV[k, 1] - gx * dV[k, 2])
            jy[col] = fy * (c * dV[k, 0] + yY * dV[k, 1] - gy * dV[k, 2])
        for k in range(cols.size):
            J[i, k] = jx[cols[k]]
            J[n + i, k] = jy[cols[k]]


@njit(cache=True, error_model="numpy")
def undistort(xd, yd, q1, q2, p1, p2, tol, max_iter, X, Y, ok):
    """:func:`starcal.model.camera.undistort` on flat arrays, the same arithmetic in the same
    order (every point iterated until all have converged, as the vectorised loop does), so
    the answers are the same to the bit; ``X``, ``Y``, ``ok`` are filled, the iterations
    returned.  Division by a zero determinant gives inf/NaN as NumPy's does (error_model)."""
    n = xd.shape[0]
    for i in range(n):
        X[i] = xd[i]
        Y[i] = yd[i]
        ok[i] = False
    it = 0
    for it in range(1, max_iter + 1):
        every = True
        for i in range(n):
            x, y = X[i], Y[i]
            r2 = x * x + y * y
            k = q1 * r2 + q2 * r2 * r2
            dk = 2.0 * (q1 + 2.0 * q2 * r2)
            fx = x + x * k + p1 * (r2 + 2 * x * x) + 2 * p2 * x * y - xd[i]
            fy = y + y * k + p2 * (r2 + 2 * y * y) + 2 * p1 * x * y - yd[i]
            a11 = 1 + k + dk * x * x + 6 * p1 * x + 2 * p2 * y
            a12 = dk * x * y + 2 * p1 * y + 2 * p2 * x
            a21 = dk * x * y + 2 * p2 * x + 2 * p1 * y
            a22 = 1 + k + dk * y * y + 6 * p2 * y + 2 * p1 * x
            det = a11 * a22 - a12 * a21
            sx = (a22 * fx - a12 * fy) / det
            sy = (a11 * fy - a21 * fx) / det
            x = x - sx
            y = y - sy
            X[i], Y[i] = x, y
            c = abs(sx) + abs(sy) <= tol * (1.0 + abs(x) + abs(y))
            ok[i] = c
            every = every and c
        if every:
            break
    for i in range(n):
        x, y = X[i], Y[i]
        r2 = x * x + y * y
        k = q1 * r2 + q2 * r2 * r2
        dk = 2.0 * (q1 + 2.0 * q2 * r2)
        a11 = 1 + k + dk * x * x + 6 * p1 * x + 2 * p2 * y
        a12 = dk * x * y + 2 * p1 * y + 2 * p2 * x
        a22 = 1 + k + dk * y * y + 6 * p2 * y + 2 * p1 * x
        ok[i] = (ok[i] and math.isfinite(x) and math.isfinite(y)
                 and a11 * a22 - a12 * a12 > 0 and 1 + k > 0)
    return it


@njit(cache=True)
def unit_directions(X, Y, f, V):
    """Rows ``(X, Y, f) / |(X, Y, f)|`` into ``V`` (N, 3): :func:`starcal.model.camera.unproject`'s
    normalisation, summed in NumPy's order ((X² + Y²) + f²) so the answers are the same."""
    for i in range(X.shape[0]):
        x, y = X[i], Y[i]
        n = math.sqrt(x * x + y * y + f * f)
        V[i, 0] = x / n
        V[i, 1] = y / n
        V[i, 2] = f / n
