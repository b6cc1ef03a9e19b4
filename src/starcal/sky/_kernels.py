"""Compiled per-star loops of the night-sky problem: residuals and Jacobian rows in blocks.

Three passes per evaluation: :func:`sensor_directions` (each star into its image's sensor
frame), the camera model's own compiled kernel (:mod:`starcal.model.cameras`: pixels, d/dV,
d/d(parameters)), and :func:`sky_rows` (weights, the attitude and extra columns).  The model
is a separate pass rather than a function argument because numba does not cache a kernel
that takes a compiled function as an argument (it recompiled on every start: 0.5 s, measured),
and so that a new model is its module alone.  The Jacobian comes in the rows of the block
structure (:mod:`starcal.solvers.schur`): the shared columns (free camera parameters, then any
extra parameters that move the stars' directions, such as refraction) and each star's own
image's three attitude columns; the dense (2N × P) matrix is never formed here.
"""

from __future__ import annotations

import numpy as np
from numba import njit



@njit(cache=True)
def sensor_directions(R, s, img, V):
    """``V_n = R[img_n] s_n`` (N, 3) into ``V``: each star in its image's sensor frame."""
    for n in range(s.shape[0]):
        k = img[n]
        for a in range(3):
            V[n, a] = R[k, a, 0] * s[n, 0] + R[k, a, 1] * s[n, 1] + R[k, a, 2] * s[n, 2]


@njit(cache=True)
def sky_rows(xy, E, D, cols, R, Jl, V, dS, img, obs, wt, want_jac, r, Js, Jb):
    """Weighted residuals and Jacobian rows of every star from its camera-model projection.

    The camera model's compiled kernel (:mod:`starcal.model.cameras`) gave each star's pixel
    and its derivatives; this pass, the same for every model, weights them and chains the
    attitude and the extra shared parameters through ``V``.

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
        Model pixels (NaN: no pixel, beyond the model's field).
    E : ndarray, shape (N, 2, 3)
        d(x, y)/dV (read with ``want_jac``).
    D : ndarray, shape (N, 2, M)
        d(x, y)/d(camera parameters) (read with ``want_jac``).
    cols : ndarray of int, shape (p,)
        The free camera parameters' indices into the model's: the first ``p`` shared columns.
    R : ndarray, shape (K, 3, 3)
        Attitudes, reference frame -> sensor (``Exp(w_k) R0_k``).
    Jl : ndarray, shape (K, 3, 3)
        Left Jacobians ``J_l(w_k)``: ``dV/dw_k = −[V]× J_l``.
    V : ndarray, shape (N, 3)
        Each star's direction in its image's sensor frame (:func:`sensor_directions`).
    dS : ndarray, shape (N, 3, q)
        Derivatives of the reference-frame directions with respect to the ``q`` extra shared
        parameters (q may be 0).
    img : ndarray of int, shape (N,)
    obs : ndarray, shape (2, N)
        Observed centroids, px (zeros: the outputs are the model's pixels).
    wt : ndarray, shape (N,)
        Weights.
    want_jac : bool
    r : ndarray, shape (2N,)
        Out: weighted residuals, component-major; NaN where a star has no pixel.
    Js : ndarray, shape (2N, p + q)
        Out (``want_jac``): shared columns.
    Jb : ndarray, shape (2N, 3)
        Out (``want_jac``): the star's own image's attitude columns.
    """
    n_pts = V.shape[0]
    p = cols.size
    q = dS.shape[2]
    for n in range(n_pts):
        k = img[n]
        w = wt[n]
        ix = n
        iy = n_pts + n
        r[ix] = (xy[n, 0] - obs[0, n]) * w
        r[iy] = (xy[n, 1] - obs[1, n]) * w
        if not want_jac:
            continue
        if not (xy[n, 0] == xy[n, 0]):  # NaN: no pixel, no derivatives
            for j in range(p + q):
                Js[ix, j] = 0.0
                Js[iy, j] = 0.0
            for j in range(3):
                Jb[ix, j] = 0.0
                Jb[iy, j] = 0.0
            continue
        e00, e01, e02 = E[n, 0, 0], E[n, 0, 1], E[n, 0, 2]
        e10, e11, e12 = E[n, 1, 0], E[n, 1, 1], E[n, 1, 2]
        for j in range(p):
            Js[ix, j] = D[n, 0, cols[j]] * w
            Js[iy, j] = D[n, 1, cols[j]] * w
        # Extra shared parameters move s: d pix = E R_k ds.
        for j in range(q):
            d1 = R[k, 0, 0] * dS[n, 0, j] + R[k, 0, 1] * dS[n, 1, j] + R[k, 0, 2] * dS[n, 2, j]
            d2 = R[k, 1, 0] * dS[n, 0, j] + R[k, 1, 1] * dS[n, 1, j] + R[k, 1, 2] * dS[n, 2, j]
            d3 = R[k, 2, 0] * dS[n, 0, j] + R[k, 2, 1] * dS[n, 1, j] + R[k, 2, 2] * dS[n, 2, j]
            Js[ix, p + j] = (e00 * d1 + e01 * d2 + e02 * d3) * w
            Js[iy, p + j] = (e10 * d1 + e11 * d2 + e12 * d3) * w
        # dV/dw = −[V]× J_l, with −[V]× = [[0, V3, −V2], [−V3, 0, V1], [V2, −V1, 0]].
        V1, V2, V3 = V[n, 0], V[n, 1], V[n, 2]
        for j in range(3):
            m0 = V3 * Jl[k, 1, j] - V2 * Jl[k, 2, j]
            m1 = -V3 * Jl[k, 0, j] + V1 * Jl[k, 2, j]
            m2 = V2 * Jl[k, 0, j] - V1 * Jl[k, 1, j]
            Jb[ix, j] = (e00 * m0 + e01 * m1 + e02 * m2) * w
            Jb[iy, j] = (e10 * m0 + e11 * m1 + e12 * m2) * w


@njit(cache=True)
def attitudes(w, R0, R, Jl, want_jl):
    """``R_k = Exp(w_k) R0_k`` and (``want_jl``) ``J_l(w_k)`` for every image, in place.

    The series of :func:`starcal.model.rotations.rotation_from_vector` and ``left_jacobian``
    (the same coefficients, the same small-angle branch), compiled: NumPy's took 2 ms a call
    at 10,000 images, twice per LM iteration.

    Parameters
    ----------
    w : ndarray, shape (K, 3)
        Rotation vectors, rad.
    R0 : ndarray, shape (K, 3, 3)
    R, Jl : ndarray, shape (K, 3, 3)
        Out.
    want_jl : bool
    """
    E = np.empty((3, 3))
    for k in range(w.shape[0]):
        wx, wy, wz = w[k, 0], w[k, 1], w[k, 2]
        t2 = wx * wx + wy * wy + wz * wz
        t = np.sqrt(t2)
        if t < 1e-4:
            c0 = 1.0 - t2 / 6.0
            c1 = 0.5 - t2 / 24.0
            c2 = 1.0 / 6.0 - t2 / 120.0
        else:
            c0 = np.sin(t) / t
            c1 = (1.0 - np.cos(t)) / t2
            c2 = (t - np.sin(t)) / (t2 * t)
        # K = [w]×, K² = w wᵀ − t² I
        Kx = ((0.0, -wz, wy), (wz, 0.0, -wx), (-wy, wx, 0.0))
        ww = ((wx * wx, wx * wy, wx * wz), (wy * wx, wy * wy, wy * wz),
              (wz * wx, wz * wy, wz * wz))
        for a in range(3):
            for b in range(3):
                K2 = ww[a][b] - (t2 if a == b else 0.0)
                eye = 1.0 if a == b else 0.0
                E[a, b] = eye + c0 * Kx[a][b] + c1 * K2
                if want_jl:
                    Jl[k, a, b] = eye + c1 * Kx[a][b] + c2 * K2
        for a in range(3):
            for b in range(3):
                R[k, a, b] = E[a, 0] * R0[k, 0, b] + E[a, 1] * R0[k, 1, b] + E[a, 2] * R0[k, 2, b]


def unit_rows(v):
    """Rows of ``v`` (N, 3) scaled to unit length (zero rows stay zero)."""
    nrm = np.sqrt(np.einsum("ij,ij->i", v, v))
    return v / np.where(nrm > 0, nrm, 1.0)[:, None]


__all__ = ["attitudes", "sensor_directions", "sky_rows", "unit_rows"]


@njit(cache=True)
def pinhole_rows(R, Jl, s, img, f, c, obs, want_jac, r, Jb):
    """Residuals (and blocks) of :class:`starcal.sky.init.PinholeImages`, one pass.

    Parameters
    ----------
    R, Jl : ndarray, shape (K, 3, 3)
        Attitudes ``Exp(w_k) R0_k`` and left Jacobians ``J_l(w_k)``.
    s : ndarray, shape (N, 3)
        Catalogue unit vectors.
    img : ndarray of int, shape (N,)
    f : ndarray, shape (K,)
        Per-image focal lengths, px.
    c : ndarray, shape (2,)
        Principal point, px.
    obs : ndarray, shape (2N,)
        Observed x then y, px.
    want_jac : bool
    r : ndarray, shape (2N,)
        Out: ``x̂ − x`` then ``ŷ − y``, px; NaN behind the sensor.
    Jb : ndarray, shape (2N, 4)
        Out (``want_jac``): d/d(f_k, w_k) of each row; zero where the row is not finite.
    """
    n_pts = s.shape[0]
    for n in range(n_pts):
        k = img[n]
        V1 = R[k, 0, 0] * s[n, 0] + R[k, 0, 1] * s[n, 1] + R[k, 0, 2] * s[n, 2]
        V2 = R[k, 1, 0] * s[n, 0] + R[k, 1, 1] * s[n, 1] + R[k, 1, 2] * s[n, 2]
        V3 = R[k, 2, 0] * s[n, 0] + R[k, 2, 1] * s[n, 1] + R[k, 2, 2] * s[n, 2]
        ix = n
        iy = n_pts + n
        if not V3 > 0:  # behind the sensor: no pixel
            r[ix] = np.nan
            r[iy] = np.nan
            if want_jac:
                for j in range(4):
                    Jb[ix, j] = 0.0
                    Jb[iy, j] = 0.0
            continue
        a = V1 / V3
        b = V2 / V3
        fk = f[k]
        r[ix] = (c[0] + fk * a) - obs[ix]
        r[iy] = (c[1] + fk * b) - obs[iy]
        if not want_jac:
            continue
        Jb[ix, 0] = a
        Jb[iy, 0] = b
        # d(x, y)/dV = (f/V3) [[1, 0, −a], [0, 1, −b]]; dV/dw = −[V]× J_l(w).
        F = fk / V3
        for j in range(3):
            m0 = V3 * Jl[k, 1, j] - V2 * Jl[k, 2, j]
            m1 = -V3 * Jl[k, 0, j] + V1 * Jl[k, 2, j]
            m2 = V2 * Jl[k, 0, j] - V1 * Jl[k, 1, j]
            Jb[ix, 1 + j] = F * (m0 - a * m2)
            Jb[iy, 1 + j] = F * (m1 - b * m2)
        for i in (ix, iy):
            if not np.isfinite(r[i]):
                for j in range(4):
                    Jb[i, j] = 0.0
