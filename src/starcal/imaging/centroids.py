"""Star centroids re-measured in the image around given positions, each with its uncertainty.

Every method takes an :class:`~starcal.io.images.Image` and starting positions x, y (0-based
px, x the column, y the row, (0, 0) the centre of the top-left pixel) and returns
:class:`Centroids` of the same length (``ok`` False where the method failed).

Methods (:data:`METHODS`; measured by leave-one-image-out error on the eight tetra3 images, see
the README):

- ``gaussian``: least-squares 2-D circular Gaussian (sampled at pixel centres) plus a constant
  background in a 7 x 7 window, saturated pixels left out of the fit, the window re-centred
  where the fit lands more than half a pixel off.  σ per axis from the fit's covariance
  ``s² (JᵀJ)⁻¹`` with ``s²`` the star's own residual variance.  A star with a saturated pixel
  in its window is not ``ok`` (its centroid is the worst: dropping the 8 such stars took the
  held-out error from 0.147 to 0.141 px).
- ``sep``: SExtractor's windowed centroid (``sep.winpos``: Gaussian-weighted iterative first
  moments) on the background-subtracted image; no σ.
- ``solver``: the positions as given (astrometry.net's own centroids); no σ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..io.images import Image

Array = NDArray[np.float64]
#: The centroid methods by name.
METHODS = ("gaussian", "sep", "solver")
#: Half-size of the Gaussian's window, px: 7 x 7 holds these stars (FWHM 1.4-1.9 px) and
#: enough background; 5 x 5 and 9 x 9 were no better.
HALF_WINDOW = 3
#: A centroid that moves farther than this from its start (px) is not the star that was meant.
MAX_SHIFT_PX = 2.0
#: A Gaussian fit whose own σ exceeds this (px) did not find a star (a degenerate fit; the
#: tetra3 stars' σ are 0.01-0.13 px, one fit gave 75 px).
MAX_SIGMA_PX = 0.5
FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))


@dataclass(frozen=True)
class Centroids:
    """Centroids of N stars.

    Attributes
    ----------
    x, y : ndarray, shape (N,)
        px, 0-based; NaN where not ``ok``.
    sigma : ndarray, shape (N,)
        1-σ uncertainty per axis (RMS of the two axes), px; NaN where the method gives none.
    flux : ndarray, shape (N,)
        Total flux above the background, ADU (NaN where the method gives none).
    fwhm : ndarray, shape (N,)
        Fitted FWHM, px (NaN where the method gives none).
    n_saturated : ndarray of int, shape (N,)
        Saturated pixels in the window.
    ok : ndarray of bool, shape (N,)
    """

    x: Array
    y: Array
    sigma: Array
    flux: Array
    fwhm: Array
    n_saturated: NDArray[np.int64]
    ok: NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.x)

    @staticmethod
    def empty(n: int) -> "Centroids":
        return Centroids(*(np.full(n, np.nan) for _ in range(5)), np.zeros(n, dtype=np.int64),
                         np.zeros(n, dtype=bool))


def measure(method: str, image: Image, x: ArrayLike, y: ArrayLike) -> Centroids:
    """Centroids by ``method`` (one of :data:`METHODS`) around (x, y).

    Parameters
    ----------
    method : str
    image : Image
    x, y : array_like, shape (N,)
        Starting positions, px.

    Returns
    -------
    Centroids
    """
    x = np.atleast_1d(np.asarray(x, dtype=float))
    y = np.atleast_1d(np.asarray(y, dtype=float))
    if method == "gaussian":
        return fit_gaussian(image.data, x, y, saturated=image.saturated)
    if method == "sep":
        return windowed(image, x, y)
    if method == "solver":
        n = len(x)
        return Centroids(x.copy(), y.copy(), np.full(n, np.nan), np.full(n, np.nan),
                         np.full(n, np.nan), saturated_in_window(image, x, y),
                         np.isfinite(x) & np.isfinite(y))
    raise InputError(f"unknown centroid method {method!r}; expected one of {', '.join(METHODS)}")


def saturated_in_window(image: Image, x: Array, y: Array, half: int = HALF_WINDOW
                        ) -> NDArray[np.int64]:
    """Saturated pixels in the (2 half + 1)² window around each rounded position."""
    H, W = image.data.shape
    out = np.zeros(len(x), dtype=np.int64)
    for n, (cx, cy) in enumerate(zip(x, y)):
        if not (np.isfinite(cx) and np.isfinite(cy)):
            continue
        i, j = int(round(cy)), int(round(cx))
        out[n] = int(image.saturated[max(i - half, 0):i + half + 1,
                                     max(j - half, 0):j + half + 1].sum())
    return out


def _gauss(p: Array, xx: Array, yy: Array) -> tuple[Array, Array]:
    # Model F/(2π s²) exp(-((x-xc)² + (y-yc)²)/(2 s²)) + B at pixel centres, and its Jacobian.
    F, xc, yc, s, B = p
    u, v = (xx - xc) / s, (yy - yc) / s
    g = np.exp(-0.5 * (u * u + v * v)) / (2.0 * math.pi * s * s)
    J = np.column_stack([g, F * g * u / s, F * g * v / s, F * g * (u * u + v * v - 2.0) / s,
                         np.ones_like(xx)])
    return F * g + B, J


def fit_gaussian(data: ArrayLike, x: ArrayLike, y: ArrayLike, *,
                 saturated: ArrayLike | None = None, half: int = HALF_WINDOW,
                 recentre: int = 2) -> Centroids:
    """2-D circular Gaussian + constant background fitted in a window around each (x, y).

    Parameters
    ----------
    data : array_like, shape (H, W)
    x, y : array_like, shape (N,)
        Starting positions, px.
    saturated : array_like of bool, shape (H, W), optional
        Pixels left out of the fit; a star with any in its window is not ``ok``.
    half : int
        Window half-size: (2 half + 1)² pixels around the rounded position.
    recentre : int
        Times to move the window onto the fitted position and fit again.

    Returns
    -------
    Centroids
        ``flux`` the Gaussian's total; ``sigma`` from the fit's covariance (per axis, px).
    """
    from scipy.optimize import least_squares

    a = np.asarray(data, dtype=float)
    H, W = a.shape
    sat = np.zeros(a.shape, dtype=bool) if saturated is None else np.asarray(saturated, bool)
    x = np.atleast_1d(np.asarray(x, dtype=float))
    y = np.atleast_1d(np.asarray(y, dtype=float))
    out = Centroids.empty(len(x))
    for n, (x0, y0) in enumerate(zip(x, y)):
        if not (np.isfinite(x0) and np.isfinite(y0)):
            continue
        cx, cy, fit = x0, y0, None
        for _ in range(recentre + 1):
            i0, j0 = int(round(cy)), int(round(cx))
            if i0 - half < 0 or j0 - half < 0 or i0 + half >= H or j0 + half >= W:
                fit = None
                break
            win = a[i0 - half:i0 + half + 1, j0 - half:j0 + half + 1]
            good = ~sat[i0 - half:i0 + half + 1, j0 - half:j0 + half + 1] & np.isfinite(win)
            yy, xx = np.mgrid[i0 - half:i0 + half + 1, j0 - half:j0 + half + 1]
            xx, yy, zz = xx[good].astype(float), yy[good].astype(float), win[good]
            if zz.size < 10:
                fit = None
                break
            B0 = float(np.percentile(zz, 25))
            p0 = [max(float(np.sum(zz - B0)), 1.0), cx, cy, 0.7, B0]
            try:
                r = least_squares(lambda p: _gauss(p, xx, yy)[0] - zz, p0,
                                  jac=lambda p: _gauss(p, xx, yy)[1], method="lm",
                                  x_scale="jac", max_nfev=200)
            except (ValueError, np.linalg.LinAlgError):
                fit = None
                break
            fit = (r, zz.size, int((~good).sum()))
            if abs(r.x[1] - j0) <= 0.5 and abs(r.x[2] - i0) <= 0.5:
                break
            cx, cy = float(r.x[1]), float(r.x[2])
        if fit is None:
            continue
        r, npix, nsat = fit
        F, xc, yc, s, B = r.x
        s = abs(s)
        out.n_saturated[n] = nsat
        if not (r.success and F > 0 and 0.2 < s < 2 * half and nsat == 0
                and math.hypot(xc - x0, yc - y0) <= MAX_SHIFT_PX):
            continue
        s2 = float(r.fun @ r.fun) / max(npix - 5, 1)
        try:
            cov = np.linalg.inv(r.jac.T @ r.jac) * s2
        except np.linalg.LinAlgError:
            continue
        sigma = math.sqrt(max(0.5 * (cov[1, 1] + cov[2, 2]), 0.0))
        if not sigma <= MAX_SIGMA_PX:
            continue
        out.x[n], out.y[n] = xc, yc
        out.sigma[n] = sigma
        out.flux[n], out.fwhm[n] = F, FWHM_PER_SIGMA * s
        out.ok[n] = True
    return out


def background_subtracted(image: Image) -> tuple[Array, float]:
    """sep's background map (64 px boxes, 3 x 3 median filter) subtracted, and the global RMS."""
    import sep

    a = np.ascontiguousarray(np.nan_to_num(image.data), dtype=np.float64)
    bkg = sep.Background(a, bw=64, bh=64, fw=3, fh=3)
    return a - bkg.back(), float(bkg.globalrms)


def windowed(image: Image, x: Array, y: Array, fwhm_px: float = 1.6,
             subtracted: Array | None = None) -> Centroids:
    """SExtractor's windowed centroid (``sep.winpos``, window σ = FWHM / 2.355) on the
    background-subtracted image; stars with a saturated pixel in the window are not ``ok``."""
    import sep

    sub = background_subtracted(image)[0] if subtracted is None else subtracted
    xw, yw, flag = sep.winpos(sub, x, y, fwhm_px / FWHM_PER_SIGMA,
                              mask=np.ascontiguousarray(image.saturated, dtype=np.uint8))
    nsat = saturated_in_window(image, x, y)
    out = Centroids.empty(len(x))
    good = (flag == 0) & (np.hypot(xw - x, yw - y) <= MAX_SHIFT_PX) & (nsat == 0)
    out.x[good], out.y[good] = xw[good], yw[good]
    out.n_saturated[:] = nsat
    out.ok[good] = True
    return out


__all__ = ["Centroids", "METHODS", "background_subtracted", "fit_gaussian", "measure",
           "saturated_in_window", "windowed"]
