"""The error budget of a calibrated star sensor: attitude error per axis and per error class.

A star tracker is judged by its attitude error about each axis of the sensor frame: X and Y
cross-boresight, Z the roll about the boresight, split into the classes of ECSS-E-ST-60-20C.
:func:`error_budget` computes them from a calibration (and, for the spatial classes, the data
it came from), each as the 1σ angle in arcsec over random sky pointings:

- **nea** (temporal noise, noise-equivalent angle): a Monte Carlo over ``n_pointings`` random
  attitudes (uniform over SO(3)) with the stars of a real catalogue down to
  ``magnitude_limit`` (:mod:`starcal.io.catalogue`, Tycho-2 from the astrometry.net index
  files).  Every star of a pointing that lands on the detector gets Gaussian centroid noise
  σ per axis, is turned into a direction by the calibration, and the pointing's attitude is
  solved (Wahba's problem, :func:`starcal.model.rotations.batched_kabsch`); the error
  rotation ``R̂ Rᵀ`` as a small rotation vector ω in the sensor frame gives x, y, z, whose RMS
  over the pointings with at least ``min_stars`` stars is the NEA.  σ is the data's noise of
  one frame where the calibration knows it (``fit.noise_per_frame_px``), else the fit's
  (``fit.noise_px``), or ``centroid_noise_px``.
- Beside it, **Liebe's closed form** (C. C. Liebe, "Accuracy performance of star trackers —
  a tutorial", IEEE Trans. Aerospace and Electronic Systems 38(2), 587–599, 2002,
  doi:10.1109/TAES.2002.1008988) for the same star counts: cross-boresight
  ``E = σ θ_pix / √N`` (his ``A E_centroid / (N_pixel √N_star)``: FOV over pixels across is the
  angle of one pixel, θ_pix), roll ``E = atan(σ / (0.3825 N_pixel)) / √N_star``, 0.3825
  N_pixel being the mean distance of stars from the centre of a square detector of N_pixel
  across (the mean distance of uniform points from the centre of a unit square is
  (√2 + asinh 1)/6 = 0.3826); for a W x H detector the mean distance over the detector is used.
  Each pointing with its own N, combined as an RMS over the pointings like the Monte Carlo.
  (The formula as used here is our reading of the paper; its text was not at hand.)
- **knowledge** (calibration knowledge): the calibration's covariance of the intrinsics
  carried to each star's direction by the delta method (:func:`starcal.core.pointing.operators`,
  the rotation-free operator: a common rotation of every direction is an alignment error,
  the bias class), the stars' direction errors of a pointing are then correlated, and the
  attitude solve's linearisation ``ω = (Σ Hᵢᵀ Hᵢ)⁻¹ Σ Hᵢᵀ δdᵢ`` (``H = −[d]×``) gives each
  pointing's covariance of ω; the RMS over pointings of its diagonal is reported.
- **fov_spatial** (low spatial frequency): the residuals of ``data`` against the calibration
  (observed − predicted; a lab file with the mounting refitted, sky matches with each image's
  attitude refitted) binned over the detector.  Each bin's mean is the field there, its
  sampling variance s²/n the noise's share: the RMS of the field is ``sqrt(mean_b(|m_b|² −
  s²_bx/n_b − s²_by/n_b))`` (bins equally weighted: an average over the detector's area; both
  axes together, as MODEL.md's RMS), its stderr from a bootstrap of the points within bins.
  The map's effect on attitude: each star of each pointing takes its bin's mean as a pixel
  error, through the same linearised solves, the bins' noise contribution subtracted.  The
  bin means average the field over a bin (a field with a period of a few bins is
  underestimated).
- **pixel_spatial** (high spatial frequency): the S-curve, δ = A sin(2π φ) per axis, φ = x mod
  1 (0 at a pixel's centre), fitted by least squares to the residuals within the same bins
  (each bin's mean a nuisance parameter, so the low-frequency field does not leak in), A with
  its stderr, corrected for the noise of the measured phase (:func:`s_curve_attenuation`:
  0.91 at σ = 0.04 px); its effect on attitude is that of an error of RMS A/√2 per axis per star (φ is
  uniform over a pointing's stars), A debiased (``sqrt(max(0, A² − se²))``).
- **bias**: the installation (mounting) angles' stderr of a lab calibration (φ1, φ2, φ3 about
  X, Y, Z; the sensor frame's alignment on the turntable); a sky calibration has none.
- **thermo_elastic**: with the calibration's thermal model, the attitude error of a sensor
  that uses the calibration at the middle of ``temperature_range_c`` while its temperature is
  uniform over the range: each star's direction under ``p(T)`` against ``p(T_mid)`` at the
  same pixel, through the same linearised solves (absolute directions: a moving principal
  point is a boresight drift).
- **total**: the classes computed, in quadrature, per axis; also at 3σ.
- **availability**: the fraction of pointings with at least ``min_stars`` stars.

Units: radians inside, arcsec in the names that say so; pixels in px.  The random pointings
and noise come from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputError, InputTypeError
from .metrics import ARCSEC_PER_RAD
from .model.rotations import batched_kabsch, random_rotations, skew

Array = NDArray[np.float64]

#: The classes in the order a table shows them.
CLASSES = ("nea", "knowledge", "fov_spatial", "pixel_spatial", "bias", "thermo_elastic")
#: Default faintest magnitude a star tracker detects (V_T).
MAGNITUDE_LIMIT = 6.5
#: Default pointings of the Monte Carlo: the RMS of each axis to about 1/sqrt(2 n) = 2 %.
N_POINTINGS = 1000
#: Default least number of stars for an attitude (Wahba's problem needs 2 not parallel; 3 is
#: the usual requirement of star identification).
MIN_STARS = 3
#: Target points per bin of the residual map (the bins then number about N / this).
POINTS_PER_BIN = 16
#: Bootstrap resamples of the residual map's RMS.
BOOTSTRAP = 200
#: Temperatures over the thermal range (uniform grid, ends included).
N_TEMPERATURES = 21
#: Pixel step of the central differences of pixel -> direction, px.
_H_PX = 0.25


@dataclass(frozen=True)
class BudgetClass:
    """One error class: the 1σ attitude error about each axis, or why it is not computed.

    Attributes
    ----------
    x_arcsec, y_arcsec, z_arcsec : float or None
        Cross-boresight (X, Y) and roll (Z), arcsec 1σ; None where not computed.
    reason : str
        Why it is not computed (empty where it is).
    details : mapping
        The class's own figures (JSON-ready), e.g. the map's RMS.
    """

    x_arcsec: float | None
    y_arcsec: float | None
    z_arcsec: float | None
    reason: str = ""
    details: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def missing(cls, reason: str) -> BudgetClass:
        """A class that cannot be computed, and why."""
        return cls(None, None, None, reason)

    @classmethod
    def of(cls, xyz_rad: ArrayLike, **details: Any) -> BudgetClass:
        """A class from its three 1σ angles in rad."""
        x, y, z = (float(v) * ARCSEC_PER_RAD for v in np.asarray(xyz_rad, dtype=float))
        return cls(x, y, z, "", MappingProxyType(dict(details)))

    @property
    def available(self) -> bool:
        return self.x_arcsec is not None

    def axes(self) -> Array:
        """(x, y, z) arcsec; NaN where not computed."""
        return np.array([np.nan if v is None else v
                         for v in (self.x_arcsec, self.y_arcsec, self.z_arcsec)])

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"x_arcsec": _num(self.x_arcsec), "y_arcsec": _num(self.y_arcsec),
                               "z_arcsec": _num(self.z_arcsec)}
        if self.reason:
            out["reason"] = self.reason
        out.update(_jsonable(dict(self.details)))
        return out


@dataclass(frozen=True)
class SCurve:
    """The fitted S-curve ``δ = A sin(2π φ)``: per axis and jointly (one A for both).

    Attributes
    ----------
    amplitude_px, stderr_px : float
        Joint A and its stderr, px.
    x_px, x_stderr_px, y_px, y_stderr_px : float
        Per axis, px.
    n_points : int
    """

    amplitude_px: float
    stderr_px: float
    x_px: float
    x_stderr_px: float
    y_px: float
    y_stderr_px: float
    n_points: int
    raw_amplitude_px: float = math.nan
    attenuation: float = 1.0

    @property
    def reliable(self) -> bool:
        """Whether the phase still says enough (κ >= 0.5: σ below about 0.09 px)."""
        return bool(self.attenuation >= 0.5)

    def to_json(self) -> dict[str, Any]:
        return {"amplitude_px": _num(self.amplitude_px), "stderr_px": _num(self.stderr_px),
                "x": {"amplitude_px": _num(self.x_px), "stderr_px": _num(self.x_stderr_px)},
                "y": {"amplitude_px": _num(self.y_px), "stderr_px": _num(self.y_stderr_px)},
                "raw_amplitude_px": _num(self.raw_amplitude_px),
                "attenuation": _num(self.attenuation), "reliable": self.reliable,
                "n_points": self.n_points, "model": "delta = A sin(2 pi phi), phi = x mod 1"}


@dataclass(frozen=True)
class ResidualMap:
    """The binned residual field (observed − predicted) over the detector.

    Attributes
    ----------
    x_edges_px, y_edges_px : ndarray, shapes (nx + 1,), (ny + 1,)
        Bin edges, px.
    mean_px : ndarray, shape (ny, nx, 2)
        Each bin's mean residual (dx, dy), px; NaN where a bin has fewer than 2 points.
    noise_var_px2 : ndarray, shape (ny, nx, 2)
        The sampling variance of each mean, s²/n, px².
    count : ndarray of int, shape (ny, nx)
    rms_px, rms_stderr_px : float
        The field's RMS with the noise's share removed, and its bootstrap stderr, px.
    raw_rms_px : float
        The bin means' RMS before that.
    peak_px, peak_stderr_px : float
        The largest bin mean's length with the noise's share removed, its stderr, px.
    peak_at_px : (float, float)
        That bin's centre.
    """

    x_edges_px: Array
    y_edges_px: Array
    mean_px: Array
    noise_var_px2: Array
    count: NDArray[np.int64]
    rms_px: float
    rms_stderr_px: float
    raw_rms_px: float
    peak_px: float
    peak_stderr_px: float
    peak_at_px: tuple[float, float]

    def to_json(self) -> dict[str, Any]:
        ny, nx = self.count.shape
        return {"rms_px": _num(self.rms_px), "rms_stderr_px": _num(self.rms_stderr_px),
                "raw_rms_px": _num(self.raw_rms_px), "peak_px": _num(self.peak_px),
                "peak_stderr_px": _num(self.peak_stderr_px),
                "peak_at_px": [float(v) for v in self.peak_at_px], "bins": [nx, ny]}


@dataclass(frozen=True)
class ErrorBudget:
    """The error budget of a calibration (see the module docstring).

    Attributes
    ----------
    classes : mapping of str to BudgetClass
        :data:`CLASSES`, each computed or with its reason.
    total : BudgetClass
        The computed classes in quadrature, per axis, arcsec 1σ.
    liebe : BudgetClass
        Liebe's closed form for the NEA with the same star counts.
    stars_per_pointing : mapping
        ``median``, ``mean``, ``min``, ``max``, ``p05``, ``p95`` over all pointings.
    availability : float
        Fraction of the pointings with at least :attr:`min_stars` stars.
    min_stars : int
    magnitude_limit : float
    n_pointings : int
    seed : int or None
    centroid_noise_px : float
        σ per axis of the NEA, px.
    noise_source : str
        Where σ came from.
    s_curve : SCurve or None
    residual_map : ResidualMap or None
    catalogue : str
        The catalogue file and its star count.
    temperature_range_c : (float, float) or None
    """

    classes: Mapping[str, BudgetClass]
    total: BudgetClass
    liebe: BudgetClass
    stars_per_pointing: Mapping[str, float]
    availability: float
    min_stars: int
    magnitude_limit: float
    n_pointings: int
    seed: int | None
    centroid_noise_px: float
    noise_source: str
    s_curve: SCurve | None
    residual_map: ResidualMap | None
    catalogue: str
    temperature_range_c: tuple[float, float] | None
    correction: str | None = None

    @property
    def total_3sigma(self) -> Array:
        """(x, y, z) arcsec at 3σ."""
        return 3.0 * self.total.axes()

    def to_json(self) -> dict[str, Any]:
        """The ``"budget"`` block of the JSON (1σ arcsec; a class not computed has null axes
        and its ``reason``)."""
        classes = {k: c.to_json() for k, c in self.classes.items()}
        classes["total"] = self.total.to_json()
        t3 = self.total_3sigma
        classes["total"]["three_sigma"] = {"x_arcsec": _num(t3[0]), "y_arcsec": _num(t3[1]),
                                           "z_arcsec": _num(t3[2])}
        return {"classes": classes, "liebe_2002": self.liebe.to_json(),
                "stars_per_pointing": dict(self.stars_per_pointing),
                "availability": {"fraction": self.availability, "min_stars": self.min_stars},
                "magnitude_limit": self.magnitude_limit, "n_pointings": self.n_pointings,
                "seed": self.seed,
                "centroid_noise": {"sigma_px": self.centroid_noise_px,
                                   "source": self.noise_source},
                "s_curve": None if self.s_curve is None else self.s_curve.to_json(),
                "fov_map": None if self.residual_map is None else self.residual_map.to_json(),
                "catalogue": self.catalogue,
                "temperature_range_c": (None if self.temperature_range_c is None
                                        else list(self.temperature_range_c)),
                "correction": None if self.correction is None else {
                    "kind": self.correction,
                    "note": "the calibration's correction is applied: the spatial classes "
                            "are what it leaves"},
                "axes": "x, y cross-boresight, z roll about the boresight (sensor frame)",
                "units": "arcsec, 1 sigma over random sky pointings"}


# -- the sky seen at random pointings ---------------------------------------------------------
@dataclass(frozen=True)
class Pointings:
    """The catalogue stars of random attitudes that land on the detector.

    Attributes
    ----------
    R : ndarray, shape (K, 3, 3)
        Attitudes, sky (J2000) -> sensor.
    pointing : ndarray of int, shape (S,)
        Each star's pointing.
    sky : ndarray, shape (S, 3)
        Its catalogue direction (J2000).
    V : ndarray, shape (S, 3)
        Its direction in the sensor frame.
    xy : ndarray, shape (S, 2)
        Its pixel under the calibration, px.
    counts : ndarray of int, shape (K,)
        Stars per pointing.
    """

    R: Array
    pointing: NDArray[np.int64]
    sky: Array
    V: Array
    xy: Array
    counts: NDArray[np.int64]

    def subset(self, keep: NDArray[np.bool_]) -> Pointings:
        """The pointings ``keep`` (mask of shape (K,)), renumbered."""
        new = np.cumsum(keep) - 1
        s = keep[self.pointing]
        return Pointings(self.R[keep], new[self.pointing[s]], self.sky[s], self.V[s],
                         self.xy[s], self.counts[keep])


def _camera(cal) -> tuple[Any, Any]:
    """pixel -> (direction, ok) and direction -> pixel of a calibration (any camera model)."""
    def unproject(xy: Array) -> tuple[Array, NDArray[np.bool_]]:
        return cal.unproject(xy[:, 0], xy[:, 1])

    def project(V: Array) -> Array:
        return cal.vector_to_pixel(V)

    return unproject, project


def field_radius(cal) -> float:
    """The largest angle (rad) from the optical axis of a pixel of the detector (its corners
    and edge midpoints)."""
    W, H = cal.sensor.resolution_px
    xs = np.array([-0.5, (W - 1) / 2, W - 0.5])
    ys = np.array([-0.5, (H - 1) / 2, H - 0.5])
    X, Y = np.meshgrid(xs, ys)
    V, ok = cal.unproject(X.ravel(), Y.ravel())
    if not ok.any():
        raise InputError(f"{cal.source}: the model cannot be inverted at the detector's edges")
    return float(np.nanmax(np.arccos(np.clip(V[ok, 2], -1.0, 1.0))))


def pixel_angle(cal) -> float:
    """The angle (rad) of one pixel at the detector's centre (the mean of the two axes)."""
    W, H = cal.sensor.resolution_px
    c = np.array([[(W - 1) / 2, (H - 1) / 2], [(W - 1) / 2 + 1, (H - 1) / 2],
                  [(W - 1) / 2, (H - 1) / 2 + 1]])
    V, _ = cal.unproject(c[:, 0], c[:, 1])
    a = [math.acos(min(1.0, float(V[0] @ V[i]))) for i in (1, 2)]
    return 0.5 * (a[0] + a[1])


def sky_pointings(cal, catalogue, n_pointings: int, rng: np.random.Generator) -> Pointings:
    """Random attitudes (uniform over SO(3)) and the catalogue stars each puts on the detector.

    Parameters
    ----------
    cal : Calibration
    catalogue : starcal.io.catalogue.Catalogue
    n_pointings : int
    rng : numpy.random.Generator

    Returns
    -------
    Pointings
    """
    W, H = cal.sensor.resolution_px
    R = random_rotations(rng, n_pointings)
    cos_r = math.cos(min(field_radius(cal) + math.radians(0.2), math.pi))
    s = catalogue.vectors
    parts = []
    for k0 in range(0, n_pointings, 256):
        Rk = R[k0:k0 + 256]
        near = (s @ Rk[:, 2, :].T) > cos_r  # (M, k): within the field's radius of the axis
        j, k = np.nonzero(near)
        V = np.einsum("nij,nj->ni", Rk[k], s[j])
        parts.append((k + k0, j, V))
    k = np.concatenate([p[0] for p in parts])
    j = np.concatenate([p[1] for p in parts])
    V = np.concatenate([p[2] for p in parts])
    ok = V[:, 2] > 1e-6 if cal.camera_model == "brown" else np.ones(len(V), bool)
    xy = np.full((len(V), 2), np.nan)
    if ok.any():
        try:
            xy[ok] = cal.vector_to_pixel(V[ok])
        except InputError:  # a fisheye's star beyond its valid field: none of these
            for i in np.flatnonzero(ok):
                try:
                    xy[i] = cal.vector_to_pixel(V[i])
                except InputError:
                    pass
    on = (np.isfinite(xy).all(axis=1) & (xy[:, 0] >= -0.5) & (xy[:, 0] <= W - 0.5)
          & (xy[:, 1] >= -0.5) & (xy[:, 1] <= H - 0.5))
    k, j, V, xy = k[on], j[on], V[on], xy[on]
    order = np.argsort(k, kind="stable")
    k, j, V, xy = k[order], j[order], V[order], xy[order]
    return Pointings(R, k.astype(np.int64), s[j], V, xy,
                     np.bincount(k, minlength=n_pointings).astype(np.int64))


def rotation_vector_small(dR: Array) -> Array:
    """The rotation vectors (K, 3) of near-identity rotations (K, 3, 3) (rad), exact for any
    angle below π: axis times angle."""
    A = 0.5 * (dR - np.swapaxes(dR, 1, 2))
    w = np.stack([A[:, 2, 1], A[:, 0, 2], A[:, 1, 0]], axis=1)
    s = np.linalg.norm(w, axis=1)
    c = 0.5 * (np.trace(dR, axis1=1, axis2=2) - 1.0)
    ang = np.arctan2(s, c)
    scale = np.where(s > 1e-300, ang / np.where(s > 0, s, 1.0), 1.0)
    return w * scale[:, None]


def solve_attitudes(p: Pointings, V_measured: Array) -> Array:
    """Each pointing's attitude from its stars' measured directions (Wahba, Kabsch) and its
    error as a rotation vector in the sensor frame, shape (K, 3), rad."""
    Rh = batched_kabsch(p.sky, V_measured, p.pointing, len(p.R))
    return rotation_vector_small(Rh @ np.swapaxes(p.R, 1, 2))


def attitude_operator(p: Pointings) -> Array:
    """``Lᵢ = (Σ_{j∈k} Hⱼᵀ Hⱼ)⁻¹ Hᵢᵀ`` per star (S, 3, 3): the linearised attitude solve
    ``ω_k = Σ_{i∈k} Lᵢ δdᵢ`` of small direction errors ``δdᵢ`` (rad), ``H = −[d]×``."""
    H = -skew(p.V)
    HtH = np.einsum("sji,sjk->sik", H, H)  # I − d dᵀ
    N = np.zeros((len(p.R), 3, 3))
    np.add.at(N, p.pointing, HtH)
    Ninv = np.linalg.inv(N)
    return Ninv[p.pointing] @ np.swapaxes(H, 1, 2)


def pixel_to_direction_jacobian(cal, xy: Array) -> Array:
    """``∂d/∂(x, y)`` at each pixel (S, 3, 2), rad per px, by central differences."""
    h = _H_PX
    cols = []
    for e in (np.array([h, 0.0]), np.array([0.0, h])):
        a, _ = cal.unproject(*(xy + e).T)
        b, _ = cal.unproject(*(xy - e).T)
        cols.append((a - b) / (2 * h))
    return np.stack(cols, axis=-1)


def _per_pointing(values: Array, pointing: NDArray[np.int64], K: int) -> Array:
    out = np.zeros((K,) + values.shape[1:])
    np.add.at(out, pointing, values)
    return out


# -- the classes ------------------------------------------------------------------------------
def _nea(cal, p: Pointings, sigma: float, rng: np.random.Generator) -> tuple[Array, Array]:
    """Monte Carlo NEA: the attitude error vectors (K, 3) rad, and the linearised 1σ (3,)."""
    xy = p.xy + sigma * rng.standard_normal(p.xy.shape)
    V, ok = cal.unproject(xy[:, 0], xy[:, 1])
    if not ok.all():
        raise InputError(f"{cal.source}: the undistortion did not converge at "
                         f"{int((~ok).sum())} noisy star pixel(s)")
    return solve_attitudes(p, V)


def _liebe(cal, counts: Array, sigma: float) -> Array:
    """Liebe (2002) per pointing (K, 3) rad: σ θ_pix/√N cross-boresight, atan(σ/r̄)/√N roll."""
    W, H = cal.sensor.resolution_px
    theta = pixel_angle(cal)
    g = (np.arange(256) + 0.5) / 256
    X, Y = np.meshgrid((g - 0.5) * W, (g - 0.5) * H)
    r_mean = float(np.mean(np.hypot(X, Y)))  # 0.3826 W on a square detector
    n = counts.astype(float)
    cross = sigma * theta / np.sqrt(n)
    roll = np.arctan(sigma / r_mean) / np.sqrt(n)
    return np.stack([cross, cross, roll], axis=1)


def _rms(a: Array, axis: int = 0) -> Array:
    return np.sqrt(np.mean(np.asarray(a) ** 2, axis=axis))


def _knowledge(cal, p: Pointings, L: Array) -> BudgetClass:
    from .core.pointing import (correction_note, correction_operators, marginal_covariance,
                                operators)

    try:
        cov, names = cal.covariance()
    except InputError as e:
        return BudgetClass.missing(str(e))
    C, kept = marginal_covariance(cov, names)
    if not kept:
        return BudgetClass.missing("no free intrinsic parameter: nothing to be uncertain of")
    if not np.isfinite(C).all():
        return BudgetClass.missing("the covariance of the intrinsics is not finite (an "
                                   "undetermined parameter)")
    intr = cal.pointing_intrinsics()
    try:
        G, Gr, ok = operators(p.xy[:, 0], p.xy[:, 1], intr, kept, cal.sensor.resolution_px)
    except ValueError as e:
        return BudgetClass.missing(str(e))
    K = len(p.R)
    M = _per_pointing(L @ Gr, p.pointing, K)  # (K, 3, P): ω = M δθ
    var = np.einsum("kip,pq,kiq->ki", M, C, M)
    Ma = _per_pointing(L @ G, p.pointing, K)
    var_abs = np.einsum("kip,pq,kiq->ki", Ma, C, Ma)
    corr = getattr(cal, "correction", None)
    extra = {}
    if corr is not None:
        # The correction's own coefficients on top, independent of the camera's to first
        # order (the surface is fitted orthogonal to the camera's Jacobian): ω = Mc z, z ~ (0, I)
        # (core.pointing.correction_operators at the stars' measured pixels).
        extra["correction_uncertainty"] = correction_note(corr)
        if corr.covariance_factor is not None:
            try:
                Gc, Gcr, _ = correction_operators(p.xy[:, 0], p.xy[:, 1], intr, corr,
                                                  cal.sensor.resolution_px)
            except ValueError as e:
                return BudgetClass.missing(str(e))
            Mc = _per_pointing(L @ Gcr, p.pointing, K)
            var = var + np.einsum("kip,kip->ki", Mc, Mc)
            Mca = _per_pointing(L @ Gc, p.pointing, K)
            var_abs = var_abs + np.einsum("kip,kip->ki", Mca, Mca)
    return BudgetClass.of(np.sqrt(np.mean(var, axis=0)), parameters=list(kept),
                          absolute_arcsec=[float(v) for v in
                                           np.sqrt(np.mean(var_abs, axis=0)) * ARCSEC_PER_RAD],
                          note="rotation-free: a common rotation of every direction is an "
                               "alignment error (bias); absolute_arcsec keeps it", **extra)


def _bias(cal) -> BudgetClass:
    if cal.kind != "lab" or not cal.has_installation:
        return BudgetClass.missing("a sky calibration fits each image's attitude: it measures "
                                   "no alignment of the sensor frame to a mounting")
    sd = [cal.stderr.get(n) for n in ("phi1", "phi2", "phi3")]
    if any(s is None for s in sd):
        return BudgetClass.missing("the installation angles' stderr are not all in the file "
                                   "(fixed or undetermined)")
    return BudgetClass.of(sd, source="stderr of the installation angles phi1, phi2, phi3 "
                          "(about X, Y, Z)")


def _thermo(cal, p: Pointings, L: Array, trange) -> BudgetClass:
    if cal.thermal is None:
        return BudgetClass.missing("no thermal model in the calibration (calibrate several "
                                   "sessions with --thermal)")
    if trange is None:
        return BudgetClass.missing("a thermal model, but no temperature range "
                                   "(--temperature-range T1,T2)")
    t1, t2 = trange
    tc = 0.5 * (t1 + t2)
    mid = cal.at(tc)
    d_c, _ = mid.unproject(p.xy[:, 0], p.xy[:, 1])
    K = len(p.R)
    sq = np.zeros(3)
    temps = np.linspace(t1, t2, N_TEMPERATURES)
    for t in temps:
        d_t, ok = cal.at(float(t)).unproject(p.xy[:, 0], p.xy[:, 1])
        if not ok.all():
            return BudgetClass.missing(f"the thermal model cannot be inverted at {t:g} deg C")
        w = _per_pointing(np.einsum("sij,sj->si", L, d_t - d_c), p.pointing, K)
        sq += np.mean(w * w, axis=0)
    return BudgetClass.of(np.sqrt(sq / len(temps)), temperature_range_c=[t1, t2],
                          used_at_c=tc, note="a sensor using the calibration at the range's "
                          "middle, its temperature uniform over the range")


# -- residuals of the data against the calibration --------------------------------------------
def residuals(cal, data) -> tuple[Array, Array]:
    """Pixels and residuals (observed − predicted) of ``data`` against ``cal``, both (N, 2) px.

    Lab data: the calibration's camera with its mounting (φ1, φ2, φ3) refitted to the data
    (Gauss-Newton; unchanged for the data the calibration came from).  Sky matches: each
    image's attitude refitted (Kabsch of the catalogue onto the calibrated directions).
    """
    from .lab.data import LabData
    from .sky.data import SkyMatches

    if isinstance(data, LabData):
        from .lab.camera_problem import lab_problem

        if not cal.has_installation:
            raise InputError(f"{data.source}: turntable data need a lab calibration; "
                             f"{cal.source} is a sky calibration")
        params = cal.lab_parameters(free=("phi1", "phi2", "phi3"))
        prob = lab_problem(data, params, np.ones(len(data)), sensor=cal.sensor)
        x = params.pack()
        for _ in range(10):
            r, J = prob.residuals_and_jacobian(x)
            if not np.isfinite(r).all():
                raise InputError(f"{data.source}: a position puts the star off the detector "
                                 "or behind the sensor under the calibration")
            step = np.linalg.lstsq(J, -r, rcond=None)[0]
            x = x + step
            if np.max(np.abs(step)) < 1e-13:
                break
        pred = prob.predict(params.unpack(x)).T
        if getattr(cal, "correction", None) is not None:  # the surface, the S-curve on top
            pred = cal.correction.forward(pred)
        return data.xy, data.xy - pred
    if isinstance(data, SkyMatches):
        V, ok = cal.unproject(data.x, data.y)
        if not ok.all():
            raise InputError(f"{data.source}: {int((~ok).sum())} star(s) where the "
                             "calibration's distortion cannot be inverted")
        s = data.directions
        R = batched_kabsch(s, V, data.image, len(data.names))
        pred = cal.vector_to_pixel(np.einsum("nij,nj->ni", R[data.image], s))
        xy = np.column_stack([data.x, data.y])
        return xy, xy - pred
    raise InputTypeError(f"error_budget(data) must be LabData or SkyMatches, got "
                         f"{type(data).__name__}")


def _bins_for(n: int, resolution: tuple[int, int]) -> tuple[int, int]:
    W, H = resolution
    total = max(1.0, n / POINTS_PER_BIN)
    nx = max(1, round(math.sqrt(total * W / H)))
    ny = max(1, round(total / nx))
    return min(nx, 32), min(ny, 32)


def _bin_index(xy: Array, resolution: tuple[int, int], bins: tuple[int, int]
               ) -> tuple[NDArray[np.int64], Array, Array]:
    W, H = resolution
    nx, ny = bins
    xe = np.linspace(-0.5, W - 0.5, nx + 1)
    ye = np.linspace(-0.5, H - 0.5, ny + 1)
    ix = np.clip(np.searchsorted(xe, xy[:, 0], side="right") - 1, 0, nx - 1)
    iy = np.clip(np.searchsorted(ye, xy[:, 1], side="right") - 1, 0, ny - 1)
    return iy * nx + ix, xe, ye


def _map_stats(b: NDArray[np.int64], r: Array, nb: int) -> tuple[Array, Array, Array]:
    # Per bin: count, mean (nb, 2), sampling variance of the mean s²/n (nb, 2); NaN below 2.
    n = np.bincount(b, minlength=nb).astype(float)
    sums = np.stack([np.bincount(b, r[:, a], nb) for a in (0, 1)], -1)
    sq = np.stack([np.bincount(b, r[:, a] ** 2, nb) for a in (0, 1)], -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sums / n[:, None]
        s2 = (sq - n[:, None] * mean ** 2) / (n[:, None] - 1)
        var = np.where(n[:, None] >= 2, s2 / n[:, None], np.nan)
    mean = np.where(n[:, None] >= 2, mean, np.nan)
    return n, mean, var


def _field_rms(mean: Array, var: Array) -> float:
    use = np.isfinite(mean).all(axis=1)
    if not use.any():
        return math.nan
    v = np.sum(mean[use] ** 2, axis=1) - np.sum(var[use], axis=1)
    return float(math.sqrt(max(0.0, float(np.mean(v)))))


def residual_map(xy: Array, r: Array, resolution: tuple[int, int],
                 bins: tuple[int, int] | None, rng: np.random.Generator) -> ResidualMap:
    """The binned residual field and its RMS and peak with the noise's share removed.

    Parameters
    ----------
    xy, r : ndarray, shape (N, 2)
        Pixels and residuals, px.
    resolution : (int, int)
    bins : (int, int) or None
        Bins along x and y (default: about :data:`POINTS_PER_BIN` points a bin).
    rng : numpy.random.Generator
        For the bootstrap.

    Returns
    -------
    ResidualMap
    """
    bins = bins or _bins_for(len(r), resolution)
    b, xe, ye = _bin_index(xy, resolution, bins)
    nb = bins[0] * bins[1]
    n, mean, var = _map_stats(b, r, nb)
    rms = _field_rms(mean, var)
    use = np.isfinite(mean).all(axis=1)
    raw = float(math.sqrt(np.mean(np.sum(mean[use] ** 2, axis=1)))) if use.any() else math.nan
    mag2 = np.sum(mean ** 2, axis=1) - np.sum(var, axis=1)
    j = int(np.nanargmax(np.where(use, np.sum(mean ** 2, axis=1), -np.inf))) if use.any() else 0
    peak = math.sqrt(max(0.0, float(mag2[j]))) if use.any() else math.nan
    # Bootstrap: resample the points within each bin.
    order = np.argsort(b, kind="stable")
    starts = np.searchsorted(b[order], np.arange(nb))
    counts = n.astype(np.int64)
    boots, peaks = [], []
    for _ in range(BOOTSTRAP):
        u = rng.random(len(b))
        pick = order[starts[b[order]] + np.floor(u * counts[b[order]]).astype(np.int64)]
        _, m2, v2 = _map_stats(b[order], r[pick], nb)
        boots.append(_field_rms(m2, v2))
        peaks.append(math.sqrt(max(0.0, float(np.sum(m2[j] ** 2) - np.sum(v2[j]))))
                     if use.any() else math.nan)
    ny_, nx_ = bins[1], bins[0]
    jy, jx = divmod(j, nx_)
    return ResidualMap(xe, ye, mean.reshape(ny_, nx_, 2), var.reshape(ny_, nx_, 2),
                       counts.reshape(ny_, nx_), rms, float(np.std(boots, ddof=1)), raw, peak,
                       float(np.std(peaks, ddof=1)),
                       (float(0.5 * (xe[jx] + xe[jx + 1])), float(0.5 * (ye[jy] + ye[jy + 1]))))


def fit_s_curve(xy: Array, r: Array, resolution: tuple[int, int],
                bins: tuple[int, int]) -> SCurve:
    """Least-squares ``δ = A sin(2π φ)`` (φ = position mod 1) with each bin's mean as a nuisance
    parameter (the within-bin regression), per axis and with one A for both axes; the slope
    and its stderr divided by :func:`s_curve_attenuation` of the residuals' own σ.

    Parameters
    ----------
    xy, r : ndarray, shape (N, 2)
        Pixels and residuals, px.
    resolution : (int, int)
    bins : (int, int)

    Returns
    -------
    SCurve
    """
    b, _, _ = _bin_index(xy, resolution, bins)
    nb = bins[0] * bins[1]
    n = np.bincount(b, minlength=nb).astype(float)
    s = np.sin(2 * np.pi * np.mod(xy, 1.0))
    sc, rc = np.empty_like(s), np.empty_like(r)
    for a in (0, 1):
        with np.errstate(invalid="ignore", divide="ignore"):
            sc[:, a] = s[:, a] - (np.bincount(b, s[:, a], nb) / n)[b]
            rc[:, a] = r[:, a] - (np.bincount(b, r[:, a], nb) / n)[b]
    n_bins_used = int(np.count_nonzero(n))
    out = []
    for cols in ((0,), (1,), (0, 1)):
        S, Rr = sc[:, cols].ravel(), rc[:, cols].ravel()
        ss = float(S @ S)
        A = float(S @ Rr) / ss if ss > 0 else math.nan
        dof = len(S) - len(cols) * n_bins_used - 1
        s2 = float(np.sum((Rr - A * S) ** 2)) / dof if dof > 0 else math.nan
        se = math.sqrt(s2 / ss) if dof > 0 and ss > 0 else math.nan
        k = s_curve_attenuation(math.sqrt(s2)) if s2 == s2 else math.nan
        out.append((A / k, se / k, A, k))
    (ax, sx, _, _), (ay, sy, _, _), (aj, sj, raw, k) = out
    return SCurve(aj, sj, ax, sx, ay, sy, len(r), raw, k)


def s_curve_attenuation(sigma_px: float) -> float:
    """How much of an S-curve a fit against the *measured* phase sees: κ(σ).

    The phase is that of the measured centroid, ``φ_m = φ + A sin 2πφ + n`` (n ~ N(0, σ²)),
    so the regressor ``sin 2πφ_m`` is blurred by the noise (a factor ``exp(−2π²σ²)``) and
    correlated with the noise in the residual: ``Cov(n, sin 2πφ_m) = 2πσ² exp(−2π²σ²)
    E[cos θ]`` (Stein's lemma), ``E[cos θ] ≈ −πA`` for a small S-curve.  To first order in A the
    slope is ``κ A`` with

        κ = exp(−2π²σ²) (1 − 4π²σ²),

    0.908 at σ = 0.04 px (measured on 200 000 simulated centroids: 0.908), 0.33 at 0.12 px,
    and 0 at σ = 1/(2π) = 0.16 px, where the phase no longer tells anything.  The fitted
    amplitude is divided by κ.

    Parameters
    ----------
    sigma_px : float
        Centroid noise per axis, px.

    Returns
    -------
    float
    """
    a = 2.0 * math.pi ** 2 * sigma_px ** 2
    return math.exp(-a) * (1.0 - 2.0 * a)


def _map_effect(cal, p: Pointings, L: Array, D: Array, rmap: ResidualMap, boot_rng
                ) -> BudgetClass:
    # Each star takes its bin's mean as its pixel error; ω_k = Σ_b W_kb m_b, linear in the map.
    ny, nx = rmap.count.shape
    b, _, _ = _bin_index(p.xy, cal.sensor.resolution_px, (nx, ny))
    mean = rmap.mean_px.reshape(-1, 2)
    var = rmap.noise_var_px2.reshape(-1, 2)
    have = np.isfinite(mean).all(axis=1)
    m = np.where(have[:, None], mean, 0.0)
    v = np.where(have[:, None], var, 0.0)
    LD = L @ D  # (S, 3, 2) rad per px
    K, nb = len(p.R), nx * ny
    W = np.zeros((K * nb, 3, 2))
    np.add.at(W, p.pointing * nb + b, LD)
    W = W.reshape(K, nb, 3, 2)
    w = np.einsum("kbij,bj->ki", W, m)
    noise = np.einsum("kbij,bj,kbij->ki", W, v, W)  # Σ_b W diag(v_b) Wᵀ, the diagonal
    sq = np.mean(w * w, axis=0) - np.mean(noise, axis=0)
    covered = float(np.mean(have[b])) if len(b) else math.nan
    return BudgetClass.of(np.sqrt(np.maximum(sq, 0.0)), map_rms_px=_num(rmap.rms_px),
                          map_rms_stderr_px=_num(rmap.rms_stderr_px),
                          map_peak_px=_num(rmap.peak_px),
                          map_peak_stderr_px=_num(rmap.peak_stderr_px),
                          bins=[nx, ny], stars_in_bins_with_data=covered)


def _s_curve_effect(p: Pointings, L: Array, D: Array, sc: SCurve) -> BudgetClass:
    a = np.array([max(0.0, sc.x_px ** 2 - sc.x_stderr_px ** 2),
                  max(0.0, sc.y_px ** 2 - sc.y_stderr_px ** 2)]) / 2.0  # per-axis variance
    LD = L @ D
    var = _per_pointing(np.einsum("sij,j,sij->si", LD, a, LD), p.pointing, len(p.R))
    return BudgetClass.of(np.sqrt(np.mean(var, axis=0)),
                          amplitude_px=_num(sc.amplitude_px), stderr_px=_num(sc.stderr_px))


# -- the front door ---------------------------------------------------------------------------
def _check_number(v, name: str, *, low: float | None = None, integer: bool = False):
    bad = isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating))
    if not bad:
        bad = not math.isfinite(float(v)) or (integer and float(v) != int(v)) or (
            low is not None and float(v) < low)
    if bad:
        what = "a whole number" if integer else "a finite number"
        lim = f" >= {low:g}" if low is not None else ""
        raise InputError(f"{name} must be {what}{lim}, got {v!r}")


def centroid_noise(cal, centroid_noise_px: float | None) -> tuple[float, str]:
    """σ per axis of one frame, px, and where it came from."""
    if centroid_noise_px is not None:
        _check_number(centroid_noise_px, "centroid noise (px)", low=0.0)
        return float(centroid_noise_px), "stated"
    for key, what in (("noise_per_frame_px", "the calibration's noise of one frame "
                       "(fit.noise_per_frame_px)"),
                      ("noise_px", "the calibration's fit (fit.noise_px: residual σ, which "
                       "holds every unmodelled error, not only the temporal noise)")):
        v = cal.fit.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
            return float(v), what
    raise InputError(f"{cal.source}: the calibration states no centroid noise "
                     "(fit.noise_px); give it (--noise PX)")


def error_budget(calibration: Any, data=None, *,
                 magnitude_limit: float = MAGNITUDE_LIMIT, n_pointings: int = N_POINTINGS,
                 seed: int | None = 0, min_stars: int = MIN_STARS,
                 centroid_noise_px: float | None = None,
                 temperature_range_c: Sequence[float] | None = None,
                 catalogue=None, bins: tuple[int, int] | None = None) -> ErrorBudget:
    """The error budget of a calibration: each class's attitude error per axis (arcsec 1σ).

    Parameters
    ----------
    calibration : starcal.calibration.Calibration
        Lab or sky, any camera model (read through its methods: this module sits below the
        Calibration class, whose ``budget()`` calls it).  A thermal calibration is used at the middle of
        ``temperature_range_c`` (at its reference temperature without one).
    data : LabData or SkyMatches, optional
        The data the calibration came from (or other data of the same sensor), for the
        spatial classes; without it those are None with the reason.
    magnitude_limit : float
        Faintest V_T magnitude the sensor detects.
    n_pointings : int
        Random attitudes of the Monte Carlo (at least 10).
    seed : int or None
        Of ``numpy.random.default_rng``: pointings, noise, bootstrap.
    min_stars : int
        Fewest stars of an attitude (at least 2); fewer is "not available".
    centroid_noise_px : float, optional
        σ per axis of one frame, px (default: the calibration's, see :func:`centroid_noise`).
    temperature_range_c : (float, float), optional
        Operating range, deg C, for the thermo-elastic class.
    catalogue : starcal.io.catalogue.Catalogue, optional
        Default: the densest installed Tycho-2 index to ``magnitude_limit``.
    bins : (int, int), optional
        Bins of the residual map along x and y.

    Returns
    -------
    ErrorBudget

    Raises
    ------
    InputError
        A bad number, no catalogue, too few pointings with enough stars, data that do not
        belong to the calibration's kind.
    """
    from .io.catalogue import COMPLETE_TO_MAG, read_index_catalogue

    if not callable(getattr(calibration, "unproject", None)) or not hasattr(calibration,
                                                                            "sensor"):
        raise InputTypeError(f"error_budget(calibration) must be a Calibration, got "
                             f"{type(calibration).__name__}")
    _check_number(magnitude_limit, "magnitude limit")
    _check_number(n_pointings, "pointings", low=10, integer=True)
    _check_number(min_stars, "minimum stars", low=2, integer=True)
    n_pointings, min_stars = int(n_pointings), int(min_stars)
    if seed is not None:
        _check_number(seed, "seed", low=0, integer=True)
    trange = None
    if temperature_range_c is not None:
        t = list(temperature_range_c)
        if len(t) != 2:
            raise InputError(f"temperature range must be two temperatures T1,T2, got {t!r}")
        for v in t:
            _check_number(v, "temperature (deg C)", low=-273.15)
        if not t[0] < t[1]:
            raise InputError(f"temperature range {t[0]:g},{t[1]:g}: T1 must be below T2")
        trange = (float(t[0]), float(t[1]))
    cal = calibration
    if cal.thermal is not None:
        t_use = 0.5 * sum(trange) if trange else float(cal.thermal["reference_temperature_c"])
        cal = calibration.at(t_use)
    sigma, source = centroid_noise(cal, centroid_noise_px)
    if catalogue is None:
        catalogue = read_index_catalogue(None, magnitude_limit)
    note = "" if magnitude_limit <= COMPLETE_TO_MAG else (
        f"; incomplete beyond V_T {COMPLETE_TO_MAG:g}")
    rng = np.random.default_rng(seed)
    allp = sky_pointings(cal, catalogue, n_pointings, rng)
    counts = allp.counts
    usable = counts >= min_stars
    availability = float(np.mean(usable))
    stats = {"median": float(np.median(counts)), "mean": float(np.mean(counts)),
             "min": int(counts.min()), "max": int(counts.max()),
             "p05": float(np.percentile(counts, 5)), "p95": float(np.percentile(counts, 95))}
    if usable.sum() < 10:
        raise InputError(f"only {int(usable.sum())} of {n_pointings} pointings see {min_stars} "
                         f"or more stars to magnitude {magnitude_limit:g}: give a fainter "
                         "--magnitude-limit or more --pointings")
    p = allp.subset(usable)
    classes: dict[str, BudgetClass] = {}
    w = _nea(cal, p, sigma, rng)
    L = attitude_operator(p)
    D = pixel_to_direction_jacobian(cal, p.xy)
    LD = L @ D
    lin = np.sqrt(np.mean(_per_pointing(np.einsum("sij,sij->si", LD, LD), p.pointing,
                                        len(p.R)), axis=0)) * sigma
    classes["nea"] = BudgetClass.of(_rms(w), sigma_px=sigma, noise_source=source,
                                    linearised_arcsec=[float(v) * ARCSEC_PER_RAD for v in lin])
    lb = _liebe(cal, p.counts, sigma)
    liebe = BudgetClass.of(_rms(lb), median_stars=float(np.median(p.counts)),
                           at_median_stars_arcsec=[float(v) * ARCSEC_PER_RAD for v in
                                                   _liebe(cal, np.array([np.median(p.counts)]),
                                                          sigma)[0]],
                           formula="cross = sigma theta_pix / sqrt(N); roll = atan(sigma / "
                                   "r_mean) / sqrt(N) (Liebe 2002)")
    classes["knowledge"] = _knowledge(cal, p, L)
    smap = scurve = None
    if data is None:
        why = "needs the data the calibration came from (--data FILE)"
        classes["fov_spatial"] = BudgetClass.missing(why)
        classes["pixel_spatial"] = BudgetClass.missing(why)
    else:
        xy, r = residuals(cal, data)
        res = cal.sensor.resolution_px
        nbins = bins or _bins_for(len(r), res)
        if len(r) < 4 * POINTS_PER_BIN:
            why = (f"{len(r)} points: too few for a map of the residuals (at least "
                   f"{4 * POINTS_PER_BIN})")
            classes["fov_spatial"] = BudgetClass.missing(why)
        else:
            smap = residual_map(xy, r, res, nbins, rng)
            classes["fov_spatial"] = _map_effect(cal, p, L, D, smap, rng)
        scurve = fit_s_curve(xy, r, res, nbins)
        if math.isfinite(scurve.stderr_px):
            classes["pixel_spatial"] = _s_curve_effect(p, L, D, scurve)
        else:
            classes["pixel_spatial"] = BudgetClass.missing("too few points to fit the S-curve")
    classes["bias"] = _bias(calibration)
    classes["thermo_elastic"] = _thermo(calibration, p, L, trange)
    have = [c for c in CLASSES if classes[c].available]
    tot = np.sqrt(sum(classes[c].axes() ** 2 for c in have))
    total = BudgetClass(float(tot[0]), float(tot[1]), float(tot[2]), "",
                        MappingProxyType({"included": have,
                                          "left_out": [c for c in CLASSES if c not in have]}))
    return ErrorBudget(MappingProxyType({c: classes[c] for c in CLASSES}), total, liebe,
                       MappingProxyType(stats), availability, min_stars, float(magnitude_limit),
                       n_pointings, seed, sigma, source, scurve, smap,
                       f"{catalogue.source} ({len(catalogue)} stars to V_T "
                       f"{catalogue.magnitude_limit:g}{note})", trange,
                       None if getattr(cal, "correction", None) is None
                       else cal.correction.kind)


# -- JSON helpers -----------------------------------------------------------------------------
def _num(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _jsonable(v):
    if isinstance(v, Mapping):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return _num(v)
    if isinstance(v, np.integer):
        return int(v)
    return v


__all__ = ["BudgetClass", "CLASSES", "ErrorBudget", "MAGNITUDE_LIMIT", "MIN_STARS",
           "N_POINTINGS", "Pointings", "ResidualMap", "SCurve", "attitude_operator",
           "centroid_noise", "error_budget", "field_radius", "fit_s_curve",
           "pixel_angle", "pixel_to_direction_jacobian", "residual_map", "residuals",
           "rotation_vector_small", "sky_pointings", "solve_attitudes"]
