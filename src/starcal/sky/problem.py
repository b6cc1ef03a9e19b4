"""The night-sky calibration problem: shared intrinsics, one attitude per image.

A star with catalogue unit vector ``s`` (J2000) seen in image ``k`` has the sensor-frame
direction ``V = Exp(w_k) R0_k s``: ``R0_k`` is a fixed starting rotation (celestial -> sensor, from
:mod:`.init`) and ``w_k`` a rotation vector (rad, 3 parameters) relative to it, so the free
attitude parameters are near zero and of the same scale, which keeps the fit well conditioned.
``V`` is projected by :mod:`starcal.model.camera` (MODEL.md §3) with ``Dx = Dy = 1``: f, u0, v0
in px, q1 in px⁻², q2 in px⁻⁴, p1, p2 in px⁻¹.

The free vector is ``[free intrinsics (PARAMETER_NAMES order), w_0, w_1, ..., w_{K-1}]``: the
intrinsics are the calibration parameters, the attitudes nuisance parameters.  Residuals are
component-major and weighted, as in :class:`starcal.lab.problem.LabProblem`, so every method
that does not need the turntable model runs on this problem unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.problem import inf_where_nan
from ..core.covariance import dense_covariance
from ..metrics import ARCSEC_PER_RAD, rms
from ..model import camera
from ..model.parameters import DISTORTION, INDEX, INTRINSIC, PINHOLE, Parameters
from ..model.rotations import left_jacobian, rotation_from_vector, skew
from ..model.sensor import Sensor
from .data import SkyMatches, vector_to_radec

Array = NDArray[np.float64]

_INTR = [INDEX[n] for n in INTRINSIC]
#: Default bound on each attitude rotation-vector component, rad (about 5.7 deg): the starting
#: rotations are within arcminutes, so this only keeps global searches in a sensible box.
ATTITUDE_BOUND_RAD = 0.1


#: Units of the intrinsics in pixel units (``Dx = Dy = 1``).
UNITS_PX = {"f": "px", "u0": "px", "v0": "px", "q1": "px^-2", "q2": "px^-4", "p1": "px^-1",
            "p2": "px^-1"}
#: What a sky fit may estimate: the pixel size only scales f, the rest has no meaning there.
SKY_FREE = PINHOLE + DISTORTION


@dataclass(frozen=True)
class SkyDetails:
    """The night sky's own part of a :class:`~starcal.core.result.CalibrationResult`.

    Attributes
    ----------
    image_names : tuple of str, shape (K,)
    stars_per_image : ndarray of int, shape (K,)
    attitudes : ndarray, shape (K, 3, 3)
        Rotations celestial (J2000) -> sensor of each image:
        ``V_sensor = R @ s_J2000``, sensor x along columns, y along rows, z the optical axis.
    attitude_stderr_arcsec : ndarray, shape (K, 3)
        Standard errors of the three small rotations about the sensor axes, arcsec.
    image_rms_px, image_rms_arcsec : ndarray, shape (K,)
        Reprojection RMS of each image, px, and the RMS angle of its stars, arcsec.
    """

    image_names: tuple[str, ...]
    stars_per_image: np.ndarray
    attitudes: Array
    attitude_stderr_arcsec: Array
    image_rms_px: Array
    image_rms_arcsec: Array

    def boresights(self) -> tuple[Array, Array]:
        """RA and Dec (rad) of each image's optical axis (the sensor's +z), shape (K,) each."""
        return vector_to_radec(self.attitudes[:, 2, :])


class SkyProblem:
    """Star matches, intrinsics and one attitude per image: weighted residuals ``(x̂ − x) w``, px.

    Implements :class:`starcal.core.problem.CalibrationProblem`.

    Parameters
    ----------
    matches : SkyMatches
        Centroids and catalogue directions.
    parameters : Parameters
        Intrinsic start values, free flags and bounds, in pixel units (``Dx = Dy = 1``).
        Only f, u0, v0, q1, q2, p1, p2 may be free (the installation and beam angles have no
        meaning on the sky, the pixel size only scales f).
    R0 : array_like, shape (K, 3, 3)
        Starting rotations, celestial -> sensor, one per image.
    weights : array_like, shape (N,), optional
        Per-star weights multiplying both residuals (1/σ for known σ).
    sensor : Sensor, optional
        The detector in pixel units (default: its size from the matches, else the smallest one
        that holds every centroid).
    attitude_bound : float
        Bound on each rotation-vector component, rad.

    Attributes
    ----------
    n_intrinsic : int
        Free intrinsics at the head of the free vector; ``3 K`` attitude parameters follow.
    free_names : tuple of str
        Intrinsic names, then ``w{k}_x``, ``w{k}_y``, ``w{k}_z`` for image ``k``.
    """

    kind = "sky"
    units = UNITS_PX

    def __init__(self, matches: SkyMatches, parameters: Parameters, R0: ArrayLike,
                 weights: ArrayLike | None = None, *, sensor: Sensor | None = None,
                 attitude_bound: float = ATTITUDE_BOUND_RAD):
        bad = [n for n in parameters.free_names if n not in SKY_FREE]
        if bad:
            raise ValueError(f"only {', '.join(SKY_FREE)} may be free on the sky, not {bad}")
        self.data = matches
        self.parameters = parameters
        if sensor is None:
            res = matches.resolution_px or (int(np.ceil(matches.x.max() + 1)) + 1,
                                            int(np.ceil(matches.y.max() + 1)) + 1)
            sensor = Sensor((1.0, 1.0), tuple(res), float(parameters["f"]))
        self.sensor = sensor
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
        self.scales = self.upper - self.lower
        self.weights = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
        self.positions = matches.xy
        self.groups = matches.image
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
    def directions(self, x: ArrayLike) -> Array:
        """Each star's catalogue direction in the sensor frame of its image, shape (N, 3)."""
        R = self.attitudes(x)
        return np.einsum("nij,nj->ni", R[self._img], self._s)

    def predict(self, x: ArrayLike) -> Array:
        """Model pixels (2, N) of a free vector; NaN where a star falls behind the sensor."""
        full, _ = self.split(x)
        return camera.project_columns(self.directions(x).T, full[_INTR])

    def residuals(self, x: ArrayLike) -> Array:
        """Weighted residuals (2N,); +inf where a star falls behind the sensor."""
        r = ((self.predict(x) - self._obs) * self.weights).reshape(-1)
        return inf_where_nan(r)

    def residuals_and_jacobian(self, x: ArrayLike) -> tuple[Array, Array]:
        """Weighted residuals (2N,) and their Jacobian (2N, P) w.r.t. the free vector."""
        full, w = self.split(x)
        R = rotation_from_vector(w) @ self.R0
        V = np.einsum("nij,nj->ni", R[self._img], self._s)  # (N, 3)
        xy, dpix_dV, dpix_dintr = camera.project_columns_with_jacobian(V.T, full[_INTR])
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
        r = inf_where_nan(((xy - self._obs) * wt).reshape(-1))
        return r, J.reshape(2 * n, self.n_free)

    def residuals_batch(self, X: ArrayLike) -> Array:
        """Weighted residuals of a population of free vectors: (M, P) -> (M, 2N)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        M = X.shape[0]
        full = self.parameters.unpack(X[:, : self.n_intrinsic])  # (M, 14)
        W = X[:, self.n_intrinsic:].reshape(M, self.n_images, 3)
        R = rotation_from_vector(W) @ self.R0  # (M, K, 3, 3)
        Vc = np.einsum("mnij,nj->imn", R[:, self._img], self._s)  # (3, M, N)
        xy = camera.project_columns(Vc, full.T[_INTR][..., None])  # (2, M, N)
        r = (np.moveaxis(xy, 0, 1) - self._obs) * self.weights
        return inf_where_nan(r.reshape(M, -1))

    # -- what the runner asks besides -------------------------------------------------------
    def pixel_residuals(self, x: ArrayLike) -> Array:
        """Unweighted residuals ``x̂ − x`` in px, shape (N, 2)."""
        return (self.predict(x) - self._obs).T

    def covariance(self, x, J, s2: float, warnings: list[str]) -> tuple[Array, Array]:
        """``s² (JᵀJ)⁻¹``: the intrinsics' block and the attitudes' standard errors (rad)."""
        return dense_covariance(J, s2, self.free_names, self.n_intrinsic, warnings)

    def likely_causes(self, result) -> tuple[str, ...]:
        """Right ascension in hours; a mirrored image (one axis flipped)."""
        from .init import focal_from_pairs, kabsch, pinhole_directions

        out = []
        m = self.data
        ra, dec = np.degrees(m.ra), np.degrees(m.dec)
        if ra.max() <= 2 * np.pi + 1e-9 and np.abs(dec).max() <= np.pi / 2 + 1e-9:
            out.append("every ra_deg lies within 0-2π and every dec_deg within ±π/2: are they "
                       "in radians? (the columns are degrees)")
        elif ra.max() <= 24.0:
            out.append("every ra_deg lies within 0-24: is right ascension in hours? (ra_deg is "
                       "degrees)")
        # A mirror leaves star-pair distances as they are, so the pairs' f holds for both.
        w, h = self.sensor.resolution_px
        centre = ((w - 1) / 2.0, (h - 1) / 2.0)
        f = focal_from_pairs(m, centre)
        rms = {}
        for flip in (False, True):
            xy = np.column_stack([m.x, (h - 1) - m.y if flip else m.y])
            err = []
            for k in range(m.n_images):
                s = m.image == k
                c = pinhole_directions(xy[s], f, centre)
                err.append(np.linalg.norm(c - (kabsch(m.directions[s], c) @ m.directions[s].T).T,
                                          axis=1))
            rms[flip] = float(np.sqrt(np.mean(np.concatenate(err) ** 2)))
        if rms[True] < rms[False] / 5:
            out.append(f"the images look mirrored: with y flipped (or x) the stars fit a pinhole "
                       f"{rms[False] / rms[True]:.0f} times better; check the axes (x the "
                       "column, y the row from the top)")
        return tuple(out)

    def details(self, x, nuisance_sd, residuals, angles_arcsec) -> SkyDetails:
        """Attitudes, their stderr and the per-image figures."""
        K, img = self.n_images, self._img
        return SkyDetails(
            image_names=self.data.names, stars_per_image=self.data.stars_per_image(),
            attitudes=self.attitudes(x),
            attitude_stderr_arcsec=np.asarray(nuisance_sd).reshape(K, 3) * ARCSEC_PER_RAD,
            image_rms_px=np.array([rms(residuals[img == k]) for k in range(K)]),
            image_rms_arcsec=np.array([math.sqrt(np.nanmean(angles_arcsec[img == k] ** 2))
                                       for k in range(K)]))

