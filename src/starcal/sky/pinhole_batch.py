"""Every image's pinhole start with a compiled per-star loop: :func:`starcal.sky.init.initialise`'s
common case, faster.

:class:`~starcal.sky.init.PinholeImages` (every image's f_k and attitude as one block problem
for LM) evaluates its residuals and blocks with NumPy: at 10⁶ stars about 0.4 s an evaluation
and 0.08 s a cost, 3.1 s of a partition's 3.9 s pinhole fit (profiled on 50,000 images × 20
stars).  :class:`CompiledPinholeImages` is the same problem (the same residuals, blocks, bounds
and start) with one compiled pass per evaluation, :func:`pinhole_rows`; :func:`pinhole_start`
is :func:`~starcal.sky.init.initialise` where every image fits from the first guess (the
rough f of ``--fov-deg``, else the star pairs'), and ``initialise`` itself otherwise (the
retries, one image at a time, are rare).  The sums differ from NumPy's in the last bits, so
the starts agree to the per-image LM's convergence, not bit for bit (50,000 images: f_k
within 7e-8 px, 1e-11 relative; the rotations within 7e-13).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from ..model.rotations import batched_kabsch, rotation_from_vector
from ..solvers import lm
from ._kernels import attitudes
from .data import SkyMatches
from .init import POOR_START_PX, PinholeImages, SkyStart, initialise
from .pinhole import focal_from_fov, focal_from_pairs, pinhole_directions

Array = NDArray[np.float64]


@njit(cache=True)
def pinhole_rows(R, Jl, s, img, f, c, obs, want_jac, r, Jb):
    """Residuals (and blocks) of :class:`~starcal.sky.init.PinholeImages`, one pass.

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


class CompiledPinholeImages(PinholeImages):
    """:class:`~starcal.sky.init.PinholeImages` evaluated by :func:`pinhole_rows`."""

    def _rows(self, x, want_jac: bool):
        X = np.asarray(x, dtype=float).reshape(-1, 4)
        f, w = np.ascontiguousarray(X[:, 0]), np.ascontiguousarray(X[:, 1:])
        K, n = self.n_images, self.n_points
        R, Jl = np.empty((K, 3, 3)), np.empty((K, 3, 3))
        attitudes(w, self.R0, R, Jl, want_jac)
        r = np.empty(2 * n)
        Jb = np.empty((2 * n, 4)) if want_jac else np.empty((0, 4))
        pinhole_rows(R, Jl, self._s, self._img, f, self._c, self._obs, want_jac, r, Jb)
        return np.where(np.isnan(r), np.inf, r), Jb  # inf_where_nan

    def residuals(self, x) -> Array:
        return self._rows(x, False)[0]

    def residuals_and_blocks(self, x):
        r, Jb = self._rows(x, True)
        return r, np.zeros((2 * self.n_points, 0)), Jb


def pinhole_all(m: SkyMatches, f_guess: float, centre: tuple[float, float]):
    """:func:`starcal.sky.init._pinhole_all` with :class:`CompiledPinholeImages`: per image f
    (K,), rotations (K, 3, 3) and RMS px (K,)."""
    R = batched_kabsch(m.directions, pinhole_directions(m.xy, f_guess, centre), m.image,
                       m.n_images)
    prob = CompiledPinholeImages(m, R, f_guess, centre)
    res = lm.solve(prob, prob.x0())
    X = res.x.reshape(-1, 4)
    r = prob.residuals(res.x)
    n = prob.n_points
    with np.errstate(invalid="ignore"):
        rms_k = np.sqrt(np.bincount(m.image, r[:n] ** 2 + r[n:] ** 2, m.n_images)
                        / m.stars_per_image())
    rms_k[~np.isfinite(rms_k)] = np.inf
    return X[:, 0].copy(), rotation_from_vector(X[:, 1:]) @ R, rms_k


def pinhole_start(matches: SkyMatches, resolution: tuple[int, int],
                  fov_deg: float | None = None, *, seed: int | None = None) -> SkyStart:
    """:func:`starcal.sky.init.initialise` for Brown's model (module docstring): the first
    guess's batched fit compiled; where an image fits no better than
    :data:`~starcal.sky.init.POOR_START_PX` from it, ``initialise`` itself."""
    centre = ((resolution[0] - 1) / 2.0, (resolution[1] - 1) / 2.0)
    f_pairs = focal_from_pairs(matches, centre)
    g = focal_from_fov(fov_deg, *resolution) if fov_deg is not None else f_pairs
    f_img, R0, rms_img = pinhole_all(matches, g, centre)
    if not np.all(rms_img <= POOR_START_PX):
        return initialise(matches, resolution, fov_deg, seed=seed, camera_model="brown")
    notes = []
    f = float(np.median(f_img))
    if fov_deg is not None and not 0.8 < g / f < 1.25:
        notes.append(f"--fov-deg {fov_deg:g} implies f = {g:.0f} px but the stars give "
                     f"{f:.0f} px (a horizontal FOV of "
                     f"{math.degrees(2 * math.atan(resolution[0] / 2 / f)):.2f} deg)")
    return SkyStart(f, R0, f_img, rms_img, g, ["lm"] * matches.n_images, notes)


__all__ = ["CompiledPinholeImages", "pinhole_all", "pinhole_rows", "pinhole_start"]
