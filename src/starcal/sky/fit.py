"""Joint night-sky calibration: shared intrinsics and every image's attitude in one fit.

:func:`fit_sky` is the front door (validate, initialise, solve, wrap); :func:`fit_from_start`
runs one solve from given starting values (model selection and cross-validation reuse it);
:func:`leave_one_image_out` is the cross-validated error of a model.

Units: pixel units throughout (``Dx = Dy = 1``): f, u0, v0 in px, q1 in px⁻², q2 in px⁻⁴,
p1, p2 in px⁻¹; angles in rad inside, arcsec in reports.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..metrics import rms
from ..model import camera
from ..model.parameters import INTRINSIC, Parameters
from ..model.sensor import Sensor
from ..lab.fit import check_on_detector
from ..core.result import covariance_from_jacobian
from ..solvers import SOLVERS, lm
from .data import SkyMatches, vector_to_radec
from .init import SkyStart, initialise, kabsch, sky_parameters
from .problem import SkyProblem

Array = NDArray[np.float64]

ARCSEC_PER_RAD = 180.0 * 3600.0 / math.pi
#: Fewest stars an image may have: 3 attitude parameters need 2 stars, and 4 leave every image
#: at least 5 equations towards the shared intrinsics (and a held-out image a real test).
MIN_STARS_PER_IMAGE = 4
#: Distortion terms MODEL.md §3 offers; a model names the ones it frees besides f, u0, v0.
DISTORTION = ("q1", "q2", "p1", "p2")


@dataclass
class SkyFit:
    """A night-sky calibration: intrinsics, attitudes, uncertainties and diagnostics.

    Covariance: ``s² (JᵀJ)⁻¹`` over every free parameter (intrinsics and attitudes) with
    ``s² = Σ r² / (2N − P)``, as in :class:`starcal.core.result.CalibrationResult`.  It is the
    linearised (Cramér-Rao) value: in simulations like the real matches (5 images x 24 stars,
    σ 0.15 px) it covers f, u0, v0, q1 as stated, but with q2, p1, p2 free as well the stderr of
    u0, v0, p1, p2 come out 10-20 % too small, because the principal point trades with each
    image's tilt nonlinearly; at σ 0.05 px they are right to a few %.

    Attributes
    ----------
    free : tuple of str
        The free intrinsics (the model).
    parameters : Parameters
        Fitted intrinsics in pixel units (Dx = Dy = 1).
    params : dict[str, float]
        f, u0, v0, q1, q2, p1, p2.
    stderr : dict[str, float]
        Standard errors of the free intrinsics.
    attitudes : ndarray, shape (K, 3, 3)
        Rotations celestial (J2000) -> sensor of each image.
    attitude_stderr_arcsec : ndarray, shape (K, 3)
        Standard errors of the three small rotations about the sensor axes, arcsec.
    residuals : ndarray, shape (N, 2)
        ``x̂ − x`` in px.
    rms_px, rms_arcsec : float
        Reprojection RMS (MODEL.md §5) and the RMS angle between each star's catalogue
        direction and its centroid's direction through the fitted model.
    image_rms_px, image_rms_arcsec : ndarray, shape (K,)
    sigma_px : float
        ``sqrt(Σ r² / (2N − P))``.
    n_points, n_free : int
        Stars and free parameters (intrinsics plus 3 per image).
    bic : float
        ``2N ln(Σ r² / 2N) + P ln(2N)`` (Gaussian, σ unknown).
    """

    matches: SkyMatches
    sensor: Sensor
    free: tuple[str, ...]
    method: str
    parameters: Parameters
    params: dict[str, float]
    stderr: dict[str, float]
    covariance: Array
    free_names: tuple[str, ...]
    attitudes: Array
    attitude_stderr_arcsec: Array
    residuals: Array
    rms_px: float
    rms_arcsec: float
    image_rms_px: Array
    image_rms_arcsec: Array
    sigma_px: float
    n_points: int
    n_free: int
    cost: float
    bic: float
    x: Array
    status: int
    message: str
    success: bool
    nit: int
    nfev: int
    njev: int
    time_s: float
    warnings: list[str] = field(default_factory=list)
    start: SkyStart | None = None

    @property
    def converged(self) -> bool:
        return self.success

    def boresights(self) -> tuple[Array, Array]:
        """RA and Dec (rad) of each image's optical axis (the sensor's +z), shape (K,) each."""
        return vector_to_radec(self.attitudes[:, 2, :])

    def summary(self) -> str:
        state = "converged" if self.success else "DID NOT CONVERGE"
        return (f"model {'+'.join(self.free)} by {self.method}: {state} ({self.message}); RMS "
                f"{self.rms_px:.4f} px = {self.rms_arcsec:.2f} arcsec over {self.n_points} stars "
                f"in {len(self.attitudes)} images, {self.n_free} free parameters "
                f"({len(self.free)} intrinsic + {3 * len(self.attitudes)} attitude); "
                f"{self.nit} iterations, {self.time_s * 1e3:.1f} ms")


def model_free(distortion: Iterable[str] = (), principal_point: bool = True) -> tuple[str, ...]:
    """Free intrinsics of a model: f, (u0, v0), and the named distortion terms."""
    d = tuple(distortion)
    bad = [n for n in d if n not in DISTORTION]
    if bad:
        raise InputError(f"unknown distortion term(s) {', '.join(bad)}; expected some of "
                         f"{', '.join(DISTORTION)}")
    return ("f",) + (("u0", "v0") if principal_point else ()) + tuple(
        n for n in DISTORTION if n in d)


def check_sky_data(matches: SkyMatches, resolution: tuple[int, int], n_intrinsic: int) -> None:
    """Raise :class:`InputError` for matches no sky calibration can use.

    Checks: a size in the file agrees with ``resolution``; every image has at least
    :data:`MIN_STARS_PER_IMAGE` stars; enough equations for the free parameters; finite values;
    centroids on the detector; stars of an image spread in two dimensions.
    """
    src = matches.source
    if matches.resolution_px is not None and tuple(matches.resolution_px) != tuple(resolution):
        w, h = matches.resolution_px
        raise InputError(f"{src}: the file says the images are {w}x{h} px, but --resolution is "
                         f"{resolution[0]}x{resolution[1]}")
    counts = matches.stars_per_image()
    for k in np.flatnonzero(counts < MIN_STARS_PER_IMAGE):
        first = int(np.flatnonzero(matches.image == k)[0])
        raise InputError(f"{matches.row_label(first)}: image {matches.names[k]!r} has only "
                         f"{counts[k]} matched star(s); each image needs at least "
                         f"{MIN_STARS_PER_IMAGE} (drop it, or match more stars)")
    n, p = len(matches), n_intrinsic + 3 * matches.n_images
    if 2 * n <= p:
        raise InputError(f"{src}: {n} stars give {2 * n} equations, too few for {p} free "
                         f"parameters ({n_intrinsic} intrinsic + 3 per image)")
    for name in ("x", "y", "ra", "dec"):
        bad = np.flatnonzero(~np.isfinite(getattr(matches, name)))
        if bad.size:
            raise InputError(f"{matches.row_label(int(bad[0]))}: {name} is not a finite number")
    # Only the detector's geometry matters here; f = the larger side is a placeholder that
    # any sensor validation accepts (a field of about 60°).
    sensor = Sensor((1.0, 1.0), tuple(resolution), float(max(resolution)))
    check_on_detector(matches.x, matches.y, sensor, matches.row_label)
    for k in range(matches.n_images):
        idx = np.flatnonzero(matches.image == k)
        xy = matches.xy[idx] - matches.xy[idx].mean(axis=0)
        sv = np.linalg.svd(xy, compute_uv=False)
        if sv[0] == 0 or sv[-1] <= 1e-3 * sv[0]:
            raise InputError(f"{matches.row_label(int(idx[0]))}: the stars of image "
                             f"{matches.names[k]!r} lie on one line; they fix neither its "
                             "attitude nor the distortion")


def fit_from_start(matches: SkyMatches, resolution: tuple[int, int], free: Iterable[str],
                   f: float, R0: Array, *, values: Mapping[str, float] | None = None,
                   method: str = "lm", seed: int | None = None,
                   options: Mapping[str, Any] | None = None, weights=None) -> SkyFit:
    """One joint solve from a focal length ``f`` (px), rotations ``R0`` (K, 3, 3) and optional
    further intrinsic start ``values``; distortion starts at zero unless given."""
    if method not in SOLVERS:
        raise InputError(f"unknown method {method!r}; expected one of {', '.join(SOLVERS)}")
    params = sky_parameters(resolution, f, free=tuple(free), **dict(values or {}))
    problem = SkyProblem(matches, params, R0, weights)
    x0 = problem.x0()
    t0 = time.perf_counter()
    try:
        res = SOLVERS[method](problem, x0, rng=np.random.default_rng(seed), **dict(options or {}))
    except TypeError as e:  # an option the solver does not know
        raise InputError(f"method {method}: {e}") from None
    elapsed = time.perf_counter() - t0
    return _wrap(problem, res, method, elapsed, tuple(resolution))


def _wrap(problem: SkyProblem, res, method: str, elapsed: float,
          resolution: tuple[int, int]) -> SkyFit:
    m = problem.matches
    r, J = problem.residuals_and_jacobian(res.x)
    n2, P = J.shape
    ssq = float(r @ r)
    dof = n2 - P
    s2 = ssq / dof if dof > 0 else math.nan
    warnings: list[str] = []
    # The shared rule scales the columns itself (q2 in px⁻⁴ has a column ~1e14 times f's).
    cov = covariance_from_jacobian(J, s2, problem.free_names, warnings)
    sd = np.sqrt(np.diag(cov))
    ni = problem.n_intrinsic
    params = problem.parameters.with_free_values(res.x[:ni])
    resid = problem.pixel_residuals(res.x)
    R = problem.attitudes(res.x)
    ang = angular_errors(m, params, R)
    K = m.n_images
    img_px = np.array([rms(resid[m.image == k]) for k in range(K)])
    img_as = np.array([math.sqrt(np.mean(ang[m.image == k] ** 2)) for k in range(K)])
    full = params.as_dict()
    bic = n2 * math.log(ssq / n2) + P * math.log(n2) if ssq > 0 else -math.inf
    return SkyFit(
        matches=m, sensor=Sensor((1.0, 1.0), resolution, full["f"]),
        free=problem.parameters.free_names, method=method, parameters=params,
        params={n: full[n] for n in ("f", "u0", "v0", "q1", "q2", "p1", "p2")},
        stderr={n: float(sd[i]) for i, n in enumerate(problem.free_names[:ni])},
        covariance=cov, free_names=tuple(problem.free_names), attitudes=R,
        attitude_stderr_arcsec=sd[ni:].reshape(K, 3) * ARCSEC_PER_RAD, residuals=resid,
        rms_px=rms(resid), rms_arcsec=float(math.sqrt(np.mean(ang ** 2))), image_rms_px=img_px,
        image_rms_arcsec=img_as, sigma_px=math.sqrt(s2) if dof > 0 else math.nan,
        n_points=len(m), n_free=P, cost=0.5 * ssq, bic=bic, x=np.asarray(res.x),
        status=res.status, message=res.message, success=bool(res.success), nit=res.nit,
        nfev=res.nfev, njev=res.njev, time_s=elapsed, warnings=warnings)


def angular_errors(matches: SkyMatches, params: Parameters, R: Array) -> Array:
    """Angle (arcsec) between each star's catalogue direction and its centroid's direction.

    Parameters
    ----------
    matches : SkyMatches
    params : Parameters
        Intrinsics (pixel units).
    R : ndarray, shape (K, 3, 3)
        Attitudes celestial -> sensor.

    Returns
    -------
    ndarray, shape (N,)
    """
    v = params.values
    intr = [v[params.names.index(n)] for n in camera.INTRINSIC_NAMES]
    obs = camera.unproject(matches.x, matches.y, *intr).V
    model = np.einsum("nij,nj->ni", R[matches.image], matches.directions)
    # atan2 of |cross| and dot: accurate for the arcsecond angles here (acos is not).
    cr = np.linalg.norm(np.cross(obs, model), axis=1)
    return np.arctan2(cr, np.sum(obs * model, axis=1)) * ARCSEC_PER_RAD


def fit_sky(matches: SkyMatches, resolution: tuple[int, int], free: Iterable[str] | None = None,
            *, fov_deg: float | None = None, method: str = "lm", seed: int | None = None,
            options: Mapping[str, Any] | None = None, start: SkyStart | None = None) -> SkyFit:
    """Calibrate from night-sky matches: validate, initialise (see :mod:`.init`), solve.

    Parameters
    ----------
    matches : SkyMatches
    resolution : (int, int)
        Detector (width, height), px.
    free : iterable of str, optional
        Free intrinsics; default the pinhole f, u0, v0 (use :mod:`.select` to choose distortion
        terms from the data).
    fov_deg : float, optional
        Rough horizontal field of view, deg (estimated from the star pairs when absent).
    method : str
        A key of :data:`starcal.solvers.SOLVERS`.
    seed : int, optional
        For randomised methods.
    options : mapping, optional
        Solver options.
    start : SkyStart, optional
        Precomputed starting values (:func:`.init.initialise`).

    Raises
    ------
    InputError
        See :func:`check_sky_data`; an unknown method or distortion term.
    """
    free = model_free() if free is None else tuple(free)
    unknown = [n for n in free if n not in INTRINSIC or n in ("Dx", "Dy")]
    if unknown:
        raise InputError(f"cannot estimate {', '.join(unknown)} from the sky; choose among "
                         "f, u0, v0, q1, q2, p1, p2")
    check_sky_data(matches, resolution, len(free))
    start = start or initialise(matches, resolution, fov_deg, seed=seed)
    fit = fit_from_start(matches, resolution, free, start.f, start.R0, method=method, seed=seed,
                         options=options)
    fit.start = start
    fit.warnings.extend(start.notes)
    return fit


@dataclass
class CrossValidation:
    """Leave-one-image-out error of one model.

    Attributes
    ----------
    rms_px : float
        RMS over every held-out star: each image predicted with intrinsics fitted to the other
        images and only its own attitude fitted (3 parameters) to its stars.
    image_rms_px : ndarray, shape (K,)
    residuals : ndarray, shape (N, 2)
        Held-out residuals, px.
    converged : bool
        Every training fit converged.
    """

    rms_px: float
    image_rms_px: Array
    residuals: Array
    converged: bool


def leave_one_image_out(matches: SkyMatches, resolution: tuple[int, int], free: Iterable[str],
                        start: SkyStart, *, method: str = "lm") -> CrossValidation:
    """Cross-validated reprojection error: hold out each image in turn.

    The training start is the median of the training images' own pinhole focal lengths, so
    nothing of the held-out image enters its prediction.  The held-out attitude starts from
    Kabsch on directions through the trained intrinsics.
    """
    free = tuple(free)
    K = matches.n_images
    if K < 2:
        raise InputError(f"{matches.source}: leave-one-image-out needs at least 2 images")
    resid = np.empty((len(matches), 2))
    ok = True
    for k in range(K):
        train = [j for j in range(K) if j != k]
        mt = matches.images(train)
        fit = fit_from_start(mt, resolution, free, float(np.median(start.f_images[train])),
                             start.R0[train], method=method)
        ok &= fit.success
        test = np.flatnonzero(matches.image == k)
        resid[test] = predict_held_out(matches.images([k]), fit.parameters)
    img = np.array([rms(resid[matches.image == k]) for k in range(K)])
    return CrossValidation(rms(resid), img, resid, bool(ok))


def predict_held_out(m: SkyMatches, params: Parameters) -> Array:
    """Residuals (N, 2) px of one image's stars with fixed intrinsics, its attitude fitted."""
    v = params.values
    intr = [v[params.names.index(n)] for n in camera.INTRINSIC_NAMES]
    R = kabsch(m.directions, camera.unproject(m.x, m.y, *intr).V)
    prob = SkyProblem(m, params.with_free(()), R[None])
    res = lm.solve(prob, prob.x0())
    return prob.pixel_residuals(res.x)
