"""The night-sky calibration problem: shared intrinsics, one attitude per image.

A star with unit direction ``s`` seen in image ``k`` has the sensor-frame direction
``V = Exp(w_k) R0_k s``: ``R0_k`` is a fixed starting rotation (reference frame -> sensor, from
:mod:`.init`) and ``w_k`` a rotation vector (rad, 3 parameters) relative to it, so the free
attitude parameters are near zero and of the same scale, which keeps the fit well conditioned.
``V`` is projected by the parameters' camera model (:mod:`starcal.model.cameras`; Brown by
default, MODEL.md §3, with ``Dx = Dy = 1``: f, u0, v0 in px, q1 in px⁻², q2 in px⁻⁴, p1, p2 in
px⁻¹).

The reference frame is that of ``matches.directions``: the catalogue's J2000 (ICRS) unless
apparent places were applied (:mod:`.apparent`: GCRS-apparent directions with the annual
aberration, or observed East-North-Up directions at each image's time and site); the result
says which (:attr:`SkyDetails.frame`).  With ``refraction`` (``--refraction fit``,
:mod:`.refraction`) each ``s`` is first displaced towards a fitted zenith by a fitted
refraction constant.

The free vector is ``[free intrinsics (the camera model's order), refraction (R, zenith per
group; only when fitted), w_0, w_1, ..., w_{K-1}]``: the intrinsics (and the refraction) are the
calibration parameters, the attitudes nuisance parameters.  Residuals are component-major and
weighted, as in :class:`starcal.lab.problem.LabProblem`, so every method that does not need
the turntable model runs on this problem unchanged.

Block structure: each star's residuals depend on the shared parameters and on its own image's
attitude only, so the problem declares a :class:`~starcal.solvers.problem.BlockLayout` and gives
its Jacobian in blocks (``residuals_and_blocks``, one compiled pass over the stars,
:mod:`._kernels`); LM then solves each step by the Schur complement
(:mod:`starcal.solvers.schur`) and the covariance comes from the reduced system, so a fit of
10,000 images never forms the dense (2N × P) Jacobian (it would take 96 GB).  ``structured=
False`` gives the same problem without that declaration (the dense path, for comparison).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..solvers.covariance import dense_covariance_at
from ..solvers.problem import BlockLayout, dense_from_blocks, inf_where_nan
from ..metrics import ARCSEC_PER_RAD
from ..model.cameras import get_camera_model
from ..model.parameters import DISTORTION, PINHOLE, Parameters
from ..model.rotations import batched_kabsch, rotation_from_vector
from ..model.sensor import Sensor
from ..solvers.schur import block_covariance
from ._kernels import attitudes, sensor_directions, sky_rows, unit_rows
from .data import SkyMatches, vector_to_radec
from .details import FRAMES, SkyDetails, attitude_key  # noqa: F401 (FRAMES, attitude_key: public here too)
from .pinhole import focal_from_pairs, pinhole_directions
from .refraction import Refraction

Array = NDArray[np.float64]

#: Default bound on each attitude rotation-vector component, rad (about 5.7 deg): the starting
#: rotations are within arcminutes, so this only keeps global searches in a sensible box.
ATTITUDE_BOUND_RAD = 0.1
#: A dense Jacobian beyond this many bytes is refused (the block path needs none).
MAX_DENSE_JACOBIAN_BYTES = 1 << 30


#: Units of Brown's intrinsics in pixel units (``Dx = Dy = 1``); each model declares its own.
UNITS_PX = dict(get_camera_model("brown").units)
#: What a sky fit of the Brown model may estimate: the pixel size only scales f, the rest has
#: no meaning there.  Each camera model's parameters are its own ``names``.
SKY_FREE = PINHOLE + DISTORTION
#: The initial LM damping of a joint sky fit (:attr:`SkyProblem.lm_damping`).
LM_DAMPING = 1e-6
class SkyProblem:
    """Star matches, intrinsics and one attitude per image: weighted residuals ``(x̂ − x) w``, px.

    Implements :class:`starcal.core.problem.CalibrationProblem`, with a block structure.

    Parameters
    ----------
    matches : SkyMatches
        Centroids and star directions (``matches.directions``, in ``matches.frame``).
    parameters : Parameters
        The camera model's parameters (:meth:`Parameters.for_camera`, pixel units): start
        values, free flags and bounds.  A lab parameter set (14 names) is taken through its
        Brown intrinsics with a pixel size of 1, where only f, u0, v0, q1, q2, p1, p2 may be
        free.
    R0 : array_like, shape (K, 3, 3)
        Starting rotations, reference frame -> sensor, one per image.
    weights : array_like, shape (N,), optional
        Per-star weights multiplying both residuals (1/σ for known σ).
    sensor : Sensor, optional
        The detector in pixel units (default: its size from the matches, else the smallest one
        that holds every centroid).
    attitude_bound : float
        Bound on each rotation-vector component, rad.
    refraction : Refraction, optional
        Displace each direction towards a zenith (:mod:`.refraction`): fitted (its values are
        the start) or held.
    structured : bool
        Declare the block structure (default); False: the dense path (LM on the dense
        Jacobian, the dense covariance), for comparison on small problems.

    Attributes
    ----------
    n_intrinsic : int
        Free intrinsics at the head of the free vector; the extra (refraction) parameters and
        ``3 K`` attitude parameters follow.
    free_names : tuple of str
        Intrinsic names, extra names, then ``w{k}_x``, ``w{k}_y``, ``w{k}_z`` for image ``k``.
    """

    kind = "sky"
    #: ``residuals_and_blocks`` gives new arrays at every call (a robust loss may overwrite them).
    fresh_blocks = True

    def __init__(self, matches: SkyMatches, parameters: Parameters, R0: ArrayLike,
                 weights: ArrayLike | None = None, *, sensor: Sensor | None = None,
                 attitude_bound: float = ATTITUDE_BOUND_RAD,
                 refraction: Refraction | None = None, structured: bool = True):
        self.camera = get_camera_model(parameters.camera_model)
        if parameters.names != self.camera.names:
            bad = [n for n in parameters.free_names if n not in self.camera.names]
            if bad:
                raise ValueError(f"only {', '.join(self.camera.names)} may be free on the "
                                 f"sky, not {bad}")
            values = {n: parameters[n] for n in self.camera.names}
            parameters = Parameters(
                np.array([values[n] for n in self.camera.names]),
                np.array([n in parameters.free_names for n in self.camera.names]),
                np.array([parameters.lower[parameters.names.index(n)]
                          for n in self.camera.names]),
                np.array([parameters.upper[parameters.names.index(n)]
                          for n in self.camera.names]),
                self.camera.names, self.camera.name)
        self.data = matches
        self.parameters = parameters
        if sensor is None:
            res = matches.resolution_px or (int(np.ceil(matches.x.max() + 1)) + 1,
                                            int(np.ceil(matches.y.max() + 1)) + 1)
            sensor = Sensor((1.0, 1.0), tuple(res), float(parameters["f"]))
        self.sensor = sensor
        self.R0 = np.ascontiguousarray(np.asarray(R0, dtype=float).reshape(-1, 3, 3))
        K = matches.n_images
        if self.R0.shape[0] != K:
            raise ValueError(f"R0 holds {self.R0.shape[0]} rotations for {K} images")
        if refraction is not None and len(refraction.group) != K:
            raise ValueError(f"refraction has groups for {len(refraction.group)} images, not {K}")
        n = len(matches)
        self.n_images = K
        self.n_points = n
        self.n_residuals = 2 * n
        self.n_intrinsic = parameters.n_free
        self.refraction = refraction
        self.extra_names = refraction.names() if refraction is not None else ()
        self.n_extra = len(self.extra_names)
        self.n_calibration = self.n_intrinsic + self.n_extra
        self.n_free = self.n_calibration + 3 * K
        self.free_names = parameters.free_names + self.extra_names + tuple(
            f"w{k}_{a}" for k in range(K) for a in "xyz")
        self.units = {**self.camera.units, **Refraction.units(self.extra_names)}
        lo, hi = parameters.free_bounds
        elo, ehi = refraction.bounds() if self.n_extra else (np.zeros(0), np.zeros(0))
        self.lower = np.concatenate([lo, elo, np.full(3 * K, -attitude_bound)])
        self.upper = np.concatenate([hi, ehi, np.full(3 * K, attitude_bound)])
        self.scales = self.upper - self.lower
        self.weights = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
        self.positions = matches.xy
        self.groups = matches.image
        self.structured = structured
        self.block_layout = (BlockLayout(self.n_calibration, 3, matches.image, K)
                             if structured else None)
        # The start (every image's pinhole fit, batched Kabsch) is near the optimum, where the
        # paper's damping of 0.01 holds back the first Gauss-Newton steps (measured, to the
        # same optimum: 4 LM iterations instead of 24 at 10,000 images, 5 instead of 12 on
        # the tetra3 matches; one data set of 50 in 24 instead of 20).
        self.lm_damping = LM_DAMPING
        self._s = np.ascontiguousarray(matches.directions)  # (N, 3)
        self._img = np.ascontiguousarray(matches.image, dtype=np.int64)
        self._obs = np.ascontiguousarray(np.stack([matches.x, matches.y]))  # (2, N)
        self._cols = np.array([self.camera.names.index(n) for n in parameters.free_names],
                              dtype=np.int64)
        self._no_dS = np.zeros((n, 3, 0))
        self._work = self._work_jac = None  # scratch of _eval (see _scratch)
        # A held refraction (a trained one predicting held-out images) moves the stars the
        # same way at every evaluation: once, here, not per LM step.
        self._held = (np.ascontiguousarray(refraction.directions(self._s, self._img, False)[0])
                      if refraction is not None and not self.n_extra else None)

    # -- pieces of the free vector ----------------------------------------------------------
    def split(self, x: ArrayLike) -> tuple[Array, Array]:
        """The camera model's parameter vector (M,) and rotation vectors (K, 3) of a free
        vector."""
        x = np.asarray(x, dtype=float)
        return (self.parameters.unpack(x[: self.n_intrinsic]),
                x[self.n_calibration:].reshape(-1, 3))

    def refraction_of(self, x: ArrayLike) -> Refraction | None:
        """The refraction of a free vector (the held one, or None without refraction)."""
        if self.refraction is None:
            return None
        q = np.asarray(x, dtype=float)[self.n_intrinsic:self.n_calibration]
        return self.refraction.with_values(q)

    def attitudes(self, x: ArrayLike) -> Array:
        """Rotations reference frame -> sensor, shape (K, 3, 3)."""
        _, w = self.split(x)
        return rotation_from_vector(w) @ self.R0

    def x0(self) -> Array:
        """The free vector of the start values: given intrinsics (and refraction), ``R0``."""
        extra = self.refraction.pack() if self.n_extra else np.zeros(0)
        return np.concatenate([self.parameters.pack(), extra, np.zeros(3 * self.n_images)])

    def extra_values(self, x: ArrayLike) -> dict[str, float]:
        """The fitted refraction constant (arcsec) and zenith (deg), where fitted."""
        ref = self.refraction_of(x)
        return ref.reported() if ref is not None else {}

    # -- model -------------------------------------------------------------------------------
    def _eval(self, x: ArrayLike, want_jac: bool, weights: Array | None = None,
              obs: Array | None = None):
        # One compiled pass: residuals (2N,) and, with want_jac, the Jacobian rows in blocks.
        x = np.asarray(x, dtype=float)
        theta, w = self.split(x)
        K = self.n_images
        R = np.empty((K, 3, 3))
        Jl = np.empty((K, 3, 3)) if want_jac else R
        attitudes(np.ascontiguousarray(w), self.R0, R, Jl, want_jac)
        s, dS = self._s if self._held is None else self._held, self._no_dS
        if self.n_extra:
            s, dS = self.refraction_of(x).directions(self._s, self._img, want_jac)
            s = np.ascontiguousarray(s)
            dS = self._no_dS if dS is None else np.ascontiguousarray(dS)
        n = self.n_points
        V, xy, E, D = self._scratch(want_jac)
        sensor_directions(R, np.ascontiguousarray(s), self._img, V)
        r = np.empty(2 * n)
        if want_jac:
            Js = np.empty((2 * n, self.n_calibration))
            Jb = np.empty((2 * n, 3))
        else:
            Js = Jb = np.empty((0, 0))
        self.camera.rows(V, theta, want_jac, xy, E, D)
        sky_rows(xy, E, D, self._cols, R, Jl, V, dS, self._img,
                 self._obs if obs is None else obs,
                 self.weights if weights is None else weights, want_jac, r, Js, Jb)
        return r, Js, Jb

    def _scratch(self, want_jac: bool):
        # The per-star directions and the camera model's outputs, reused between evaluations:
        # fresh arrays of that size cost their page faults at every LM step (1.5 -> 9.5 ms
        # per evaluation at 2,000 images, measured), and nothing outside _eval keeps them.
        n, m = self.n_points, self.camera.n_params
        if self._work is None:
            self._work = (np.empty((n, 3)), np.empty((n, 2)))
        if want_jac and self._work_jac is None:
            self._work_jac = (np.empty((n, 2, 3)), np.empty((n, 2, m)))
        E, D = self._work_jac if want_jac else (np.empty((0, 2, 3)), np.empty((0, 2, m)))
        return self._work[0], self._work[1], E, D

    def directions(self, x: ArrayLike) -> Array:
        """Each star's model direction in the sensor frame of its image, unit, shape (N, 3)."""
        x = np.asarray(x, dtype=float)
        s = self._s if self._held is None else self._held
        if self.n_extra:
            s = self.refraction_of(x).directions(self._s, self._img, False)[0]
        R = self.attitudes(x)
        return unit_rows(np.einsum("nij,nj->ni", R[self._img], s))

    def predict(self, x: ArrayLike) -> Array:
        """Model pixels (2, N) of a free vector; NaN where a star falls behind the sensor."""
        r = self._eval(x, False, np.ones(self.n_points), np.zeros((2, self.n_points)))[0]
        return r.reshape(2, -1)

    def residuals(self, x: ArrayLike) -> Array:
        """Weighted residuals (2N,); +inf where a star falls behind the sensor."""
        return inf_where_nan(self._eval(x, False)[0])

    def residuals_and_blocks(self, x: ArrayLike) -> tuple[Array, Array, Array]:
        """Weighted residuals (2N,) and the Jacobian rows of the shared columns (2N, p)
        (intrinsics, then refraction) and of each star's own attitude (2N, 3)."""
        r, Js, Jb = self._eval(x, True)
        return inf_where_nan(r), Js, Jb

    def residuals_and_jacobian(self, x: ArrayLike) -> tuple[Array, Array]:
        """Weighted residuals (2N,) and their dense Jacobian (2N, P) w.r.t. the free vector
        (assembled from the blocks; refused beyond :data:`MAX_DENSE_JACOBIAN_BYTES`)."""
        n, P = self.n_points, self.n_free
        if 16 * n * P > MAX_DENSE_JACOBIAN_BYTES:
            raise MemoryError(f"the dense Jacobian of {self.n_images} images would take "
                              f"{16 * n * P / 1e9:.1f} GB; the block path needs none")
        r, Js, Jb = self.residuals_and_blocks(x)
        return r, dense_from_blocks(Js, Jb, self._img, self.n_images)

    def residuals_batch(self, X: ArrayLike) -> Array:
        """Weighted residuals of a population of free vectors: (M, P) -> (M, 2N)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return np.stack([self.residuals(x) for x in X])

    # -- what the runner asks besides -------------------------------------------------------
    def pixel_residuals(self, x: ArrayLike) -> Array:
        """Unweighted residuals ``x̂ − x`` in px, shape (N, 2)."""
        return self._eval(x, False, np.ones(self.n_points))[0].reshape(2, -1).T

    def covariance(self, x, s2: float, warnings: list[str], *, keep=None,
                   jac=None) -> tuple[Array, Array]:
        """``s² (JᵀJ)⁻¹``: the calibration parameters' block (intrinsics, then refraction in
        arcsec and deg) and the attitudes' standard errors (rad).

        From the reduced system (:func:`starcal.solvers.schur.block_covariance`) when
        structured; the dense rule otherwise.
        """
        if self.structured:
            r, Js, Jb = self.residuals_and_blocks(x)
            if keep is not None:
                # block_covariance's masking, in place on these new arrays (its copies took
                # 224 MB at 100,000 images): the same numbers.
                rows = np.concatenate([keep, keep]).astype(float)[:, None]
                Js *= rows
                Jb *= rows
            cov, sd = block_covariance(r, Js, Jb, self._img, self.n_images, s2,
                                       self.free_names[:self.n_calibration], warnings,
                                       overwrite=True)
            nuisance = sd.reshape(-1)
        else:
            cov, nuisance = dense_covariance_at(self, x, s2, self.n_calibration, warnings,
                                                keep=keep, jac=jac)
        if self.n_extra:  # refraction in its reported units
            f = np.concatenate([np.ones(self.n_intrinsic), self.refraction.factors()])
            cov = cov * np.outer(f, f)
        return cov, nuisance

    def likely_causes(self, result) -> tuple[str, ...]:
        """Right ascension in hours; a mirrored image (one axis flipped)."""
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
        s = m.directions
        for flip in (False, True):
            xy = np.column_stack([m.x, (h - 1) - m.y if flip else m.y])
            c = pinhole_directions(xy, f, centre)
            R = batched_kabsch(s, c, m.image, m.n_images)
            err = np.linalg.norm(c - np.einsum("nij,nj->ni", R[m.image], s), axis=1)
            rms[flip] = float(np.sqrt(np.mean(err ** 2)))
        if rms[True] < rms[False] / 5:
            out.append(f"the images look mirrored: with y flipped (or x) the stars fit a pinhole "
                       f"{rms[False] / rms[True]:.0f} times better; check the axes (x the "
                       "column, y the row from the top)")
        return tuple(out)

    def details(self, x, nuisance_sd, residuals, angles_arcsec) -> SkyDetails:
        """Attitudes, their stderr, the per-image figures and the frame they are in."""
        K, img = self.n_images, self._img
        counts = np.bincount(img, minlength=K)
        with np.errstate(invalid="ignore", divide="ignore"):
            rms_px = np.sqrt(np.bincount(img, np.sum(residuals ** 2, axis=1), K) / counts)
            a2 = np.where(np.isfinite(angles_arcsec), angles_arcsec ** 2, 0.0)
            na = np.bincount(img, np.isfinite(angles_arcsec).astype(float), K)
            rms_as = np.sqrt(np.bincount(img, a2, K) / na)
        R = self.attitudes(x)
        app = self.data.apparent
        ref = self.refraction_of(x)
        axis = R[:, 2, :]
        if ref is not None:
            # The attitudes map refracted directions: a boresight's place is the unrefracted
            # direction whose refracted one is the optical axis.
            try:
                axis = ref.undo(axis, np.arange(K))
            except ValueError:  # an axis at the horizon, where no refraction law applies
                pass
        radec = altaz = None
        if app is not None and app.frame != "icrs":
            radec, altaz = app.boresights(axis, self.data.time_utc)
        elif ref is not None:
            radec = np.column_stack(vector_to_radec(axis))
        return SkyDetails(
            image_names=self.data.names, stars_per_image=counts,
            attitudes=R,
            attitude_stderr_arcsec=np.asarray(nuisance_sd).reshape(K, 3) * ARCSEC_PER_RAD,
            image_rms_px=rms_px, image_rms_arcsec=rms_as, frame=self.data.frame,
            boresight_radec=radec, boresight_altaz=altaz, apparent=app,
            refraction=None if ref is None else ref.held())
