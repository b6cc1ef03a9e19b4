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


@njit(cache=True)
def lab_residuals(full, wc, obs, weights, out):
    """Weighted residuals (component-major, length 2N) of one full vector; +inf behind the sensor.

    ``wc`` (3, N): the beam in the turntable's moving frame; ``obs`` (2, N) observed px.
    """
    n = wc.shape[1]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotation_only(full[7], full[8], full[9])
    f, u0, v0, q1, q2, p1, p2 = full[0], full[1], full[2], full[3], full[4], full[5], full[6]
    sx, sy = 1.0 / full[10], 1.0 / full[11]
    for i in range(n):
        w0, w1, w2 = wc[0, i], wc[1, i], wc[2, i]
        V2 = r20 * w0 + r21 * w1 + r22 * w2
        if not V2 > 0.0:
            out[i] = np.inf
            out[n + i] = np.inf
            continue
        s = f / V2
        X = s * (r00 * w0 + r01 * w1 + r02 * w2)
        Y = s * (r10 * w0 + r11 * w1 + r12 * w2)
        XX, YY, XY = X * X, Y * Y, X * Y
        r2 = XX + YY
        k = 1.0 + r2 * (q1 + q2 * r2)
        xd = X * k + p1 * (r2 + 2.0 * XX) + 2.0 * p2 * XY
        yd = Y * k + p2 * (r2 + 2.0 * YY) + 2.0 * p1 * XY
        wt = weights[i]
        out[i] = (u0 + xd * sx - obs[0, i]) * wt
        out[n + i] = (v0 + yd * sy - obs[1, i]) * wt


@njit(cache=True)
def lab_residuals_batch(F, wc, obs, weights, out):
    """:func:`lab_residuals` for each row of ``F`` (M, 14) into ``out`` (M, 2N)."""
    for m in range(F.shape[0]):
        lab_residuals(F[m], wc, obs, weights, out[m])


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
        inv3 = 1.0 / V2
        a = V0 * inv3
        b = V1 * inv3
        X = f * a
        Y = f * b
        XX, YY, XY = X * X, Y * Y, X * Y
        r2 = XX + YY
        r4 = r2 * r2
        kk = 1.0 + q1 * r2 + q2 * r4
        t1 = r2 + 2.0 * XX
        t2 = r2 + 2.0 * YY
        xd = X * kk + p1 * t1 + 2.0 * p2 * XY
        yd = Y * kk + p2 * t2 + 2.0 * p1 * XY
        r[i] = (u0 + xd * sx - obs[0, i]) * wt
        r[n + i] = (v0 + yd * sy - obs[1, i]) * wt
        # d(xd, yd)/d(X, Y) = [[xX, c], [c, yY]]
        dk = 2.0 * (q1 + 2.0 * q2 * r2)
        c = dk * XY + 2.0 * (p1 * Y + p2 * X)
        xX = kk + dk * XX + 6.0 * p1 * X + 2.0 * p2 * Y
        yY = kk + dk * YY + 6.0 * p2 * Y + 2.0 * p1 * X
        gx = xX * a + c * b
        gy = c * a + yY * b
        ax, ay = sx * wt, sy * wt
        jx[0] = ax * gx
        jy[0] = ay * gy
        jx[1] = wt
        jy[1] = 0.0
        jx[2] = 0.0
        jy[2] = wt
        jx[3] = ax * X * r2
        jy[3] = ay * Y * r2
        jx[4] = ax * X * r4
        jy[4] = ay * Y * r4
        jx[5] = ax * t1
        jy[5] = ay * 2.0 * XY
        jx[6] = ax * 2.0 * XY
        jy[6] = ay * t2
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
        fx = f * inv3 * ax
        fy = f * inv3 * ay
        for k in range(5):
            col = 7 + k if k < 3 else 9 + k
            jx[col] = fx * (xX * dV[k, 0] + c * dV[k, 1] - gx * dV[k, 2])
            jy[col] = fy * (c * dV[k, 0] + yY * dV[k, 1] - gy * dV[k, 2])
        for k in range(cols.size):
            J[i, k] = jx[cols[k]]
            J[n + i, k] = jy[cols[k]]
