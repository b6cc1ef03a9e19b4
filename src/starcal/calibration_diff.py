"""Whether two calibrations of one camera differ beyond their uncertainty (``starcal diff``).

A calibration's correction (``"correction"``: a surface, an S-curve; :mod:`starcal.model.
correction`) is part of its directions (``Calibration.unproject`` removes it), so the
difference below includes it; its coefficients' own uncertainty is not in the file's
covariance and is not in the χ² (a difference the correction makes counts as a difference).

Two calibrations ``A`` and ``B`` of one detector are compared where it matters, in the
directions they give to the pixels, not parameter by parameter (a principal point and a tilt
trade against each other; two camera models share no parameters):

1. every node ``q`` of a grid over the detector (:func:`starcal.core.pointing.map_grid`) is
   unprojected through both, ``v_A(q)`` and ``v_B(q)`` (unit vectors, each in its own sensor
   frame);
2. the rotation ``R`` minimising ``Σ_a |R v_A(a) − v_B(a)|²`` over the alignment points ``a``
   (the cell centres of :func:`starcal.core.pointing.alignment_points`, the uniform area
   average of the detector) is fitted (Kabsch): a remount, a boresight or an installation
   error is no difference of the camera, as for the pointing map's relative figure;
3. the difference at each node is ``d = R v_A − v_B`` (rad; its two components in the plane
   perpendicular to ``v_B``), shown also in px at the local scale of ``B``
   (``project_B(R v_A) − q``).

The uncertainty of ``d`` is the delta method of both calibrations together, on the
assumption that their data are independent (two sessions; a calibration compared with itself
or with a fit to overlapping data gets a χ² too small).  With ``G'`` the direction
derivatives at the nodes by the camera parameters after the best-aligning rotation is taken
out (:func:`starcal.core.pointing.operators`: the rotation is fitted to the same alignment
points, so the three degrees of freedom it absorbs leave the covariance too), and ``C_A``,
``C_B`` the calibrations' marginal covariances of the camera parameters (the file's stderr and
correlation; the installation angles marginalised):

- one camera model (the usual case): both are linearised at the mean of their parameters
  (in common units), ``Σ = G' (C_A + C_B) G'ᵀ``;
- two camera models: each in turn is the reference, the other's uncertainty carried into
  the reference's free parameters by the least-squares map ``T`` with ``G'_other ≈ G'_ref T``
  over the grid, ``Σ = G'_ref (C_ref + T C_other Tᵀ) G'_refᵀ``; the verdict takes the smaller
  p-value of the two, doubled (Bonferroni: the false-alarm rate stays at most the stated
  one).  Summing ``G'_A C_A G'_Aᵀ + G'_B C_B G'_Bᵀ`` instead gives directions of tiny
  variance in which the two models' shapes differ (both rigid there) and a χ² of 10³-10⁶ for
  two fits of the same data.

``Σ`` (2M x 2M over the M nodes' two components) has rank at most the number of parameters,
so ``χ² = dᵀ Σ⁺ d`` uses the pseudo-inverse: the singular values of ``Σ``'s square-root factor
below :data:`RCOND` times the largest are dropped, and the degrees of freedom are the rank
kept.  Each covariance is scaled by its fit's residual variance, estimated on ``ν = 2N − P``
degrees of freedom, so ``χ²/dof`` is compared with ``F(dof, ν_eff)``, ``ν_eff`` the
Welch-Satterthwaite combination of the two ``ν`` (each weighted by its calibration's share of
``Σ``); where the files do not give N and P, with chi-square on ``dof``.  The calibrations
differ where the p-value is below ``false_alarm`` (:data:`FALSE_ALARM` by default).  The part
of ``d`` outside the span of ``Σ`` (no change of the parameters makes it) is reported
(``unexplained_rms_arcsec``) and not tested: across camera models it is the models'
difference in shape, within one model second order.

Why one linearisation point for one model: ``G'_A`` and ``G'_B`` evaluated at each
calibration's own parameters span slightly different spaces (they differ by the estimation
error), and the sum of the two covariances then has up to twice the rank, its extra
directions tiny and set by second-order terms that the delta method does not describe: a
χ² over them is not chi-square.

Units: radians inside; arcsec (``*_arcsec``) and px (``*_px``) at the edges.  No matplotlib,
no files: :mod:`starcal.plots.diff` draws the map, :mod:`starcal.cli.diff` is the command.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .calibration import Calibration
from .core.pointing import (ALIGNMENT_CELLS, GRID_NODES, alignment_points, map_grid,
                            marginal_covariance, operators)
from .errors import InputError
from .metrics import ARCSEC_PER_RAD
from .model.parameters import INTRINSIC
from .model.rotations import kabsch

Array = NDArray[np.float64]

#: Default false-alarm rate of the verdict "differ" (per comparison), as ``validate``'s.
FALSE_ALARM = 1e-3
#: Singular values of the difference covariance's square-root factor below this fraction of
#: the largest are no degrees of freedom (directions no parameter moves measurably; the
#: covariance of a grid has rank at most the number of camera parameters).
RCOND = 1e-6

_BROWN_PX = ("f", "u0", "v0", "q1", "q2", "p1", "p2")


@dataclass(frozen=True)
class _Camera:
    """One calibration's camera in the units chosen for the comparison."""

    model: str
    names: tuple[str, ...]
    theta: Array
    cov: Array  # (P, P) over names; zeros where a parameter was fixed
    extra: tuple[float, ...]  # Brown's (Dx, Dy): mm, or (1, 1) in pixel units
    nu: float  # degrees of freedom of the fit's residual variance (inf: not known)

    def intrinsics(self, theta: Array | None = None):
        """The argument :func:`starcal.core.pointing.direction_jacobian` takes."""
        th = self.theta if theta is None else theta
        if self.model == "brown":
            values = dict(zip(self.names, th))
            values.setdefault("Dx", self.extra[0])
            values.setdefault("Dy", self.extra[1])
            return [float(values[n]) for n in INTRINSIC]
        from .model.cameras import get_camera_model
        from .model.parameters import Parameters
        m = get_camera_model(self.model)
        return Parameters.for_camera(m, dict(zip(self.names, th)),
                                     {n: (-math.inf, math.inf) for n in m.names}, ())


def _camera(cal: Calibration, pixel_units: bool) -> _Camera:
    """``cal``'s camera parameters and their marginal covariance (embedded over all the
    model's parameters, zero for fixed ones), in mm (Brown as the lab fits it) or pixel
    units."""
    cov, free = cal.covariance()
    C, kept = marginal_covariance(cov, free)
    if not np.isfinite(C).all():
        bad = [n for i, n in enumerate(kept) if not np.isfinite(C[i]).all()]
        raise InputError(f"{cal.source}: the covariance of {', '.join(bad)} is undetermined "
                         "(a null stderr): the calibration says nothing about its uncertainty "
                         "there")
    if cal.camera_model == "brown" and not pixel_units:
        names = tuple(INTRINSIC)
        p = dict(cal.parameters)
        p.setdefault("Dx", cal.sensor.pixel_size_mm[0])
        p.setdefault("Dy", cal.sensor.pixel_size_mm[1])
        theta = np.array([float(p[n]) for n in names])
        scale = np.ones(len(names))
        extra = (float(p["Dx"]), float(p["Dy"]))
    elif cal.camera_model == "brown":
        if "Dx" in kept or "Dy" in kept:
            raise InputError(f"{cal.source}: a fitted pixel size cannot be compared in pixel "
                             "units")
        model, theta = cal.camera()  # pixel units (square pixels, else InputError)
        names = tuple(model.names)
        dx = float(cal.parameters.get("Dx", cal.sensor.pixel_size_mm[0]))
        scale = np.array([{"f": 1 / dx, "q1": dx ** 2, "q2": dx ** 4, "p1": dx,
                           "p2": dx}.get(n, 1.0) for n in names])
        extra = (1.0, 1.0)
    else:
        model, theta = cal.camera()
        names = tuple(model.names)
        scale = np.ones(len(names))
        extra = ()
    full = np.zeros((len(names), len(names)))
    idx = [names.index(n) for n in kept]
    full[np.ix_(idx, idx)] = C
    full = full * np.outer(scale, scale)
    return _Camera(cal.camera_model, names, np.asarray(theta, dtype=float), full, extra,
                   _residual_dof(cal))


def _residual_dof(cal: Calibration) -> float:
    """``2N − P`` of the fit (two residuals a point), the degrees of freedom of the residual
    variance that scales its covariance; inf where the file does not say."""
    n, p = cal.fit.get("n_points"), cal.fit.get("n_free")
    ok = all(isinstance(v, int) and not isinstance(v, bool) for v in (n, p))
    return float(2 * n - p) if ok and 2 * n - p > 0 else math.inf


def _same_units(a: Calibration, b: Calibration) -> bool:
    # Brown in mm is compared in mm where both have one pixel size, else in pixel units.
    if a.camera_model != "brown" or b.camera_model != "brown":
        return True
    da = (a.parameters.get("Dx", a.sensor.pixel_size_mm[0]),
          a.parameters.get("Dy", a.sensor.pixel_size_mm[1]))
    db = (b.parameters.get("Dx", b.sensor.pixel_size_mm[0]),
          b.parameters.get("Dy", b.sensor.pixel_size_mm[1]))
    return bool(np.allclose(da, db, rtol=1e-12, atol=0.0))


def _tangent_basis(V: Array) -> Array:
    """Two unit vectors perpendicular to each of ``V`` (M, 3) and to each other: (M, 2, 3)."""
    ref = np.where(np.abs(V[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(V, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(V, e1)
    return np.stack([e1, e2], axis=1)


def _sqrt_psd(C: Array) -> Array:
    """A factor ``L`` with ``L Lᵀ = C`` for a symmetric positive semi-definite ``C`` (P, P)."""
    w, Q = np.linalg.eigh(0.5 * (C + C.T))
    return Q * np.sqrt(np.clip(w, 0.0, None))


@dataclass(frozen=True)
class CalibrationDiff:
    """The projection difference of two calibrations and its test.

    Attributes
    ----------
    x_px : ndarray, shape (nx,)
    y_px : ndarray, shape (ny,)
        The grid's columns and rows, px.
    difference_arcsec : ndarray, shape (ny, nx)
        Angle between ``R v_A`` and ``v_B`` at each node; NaN where either calibration has no
        direction (outside an all-sky image's circle).
    difference_px : ndarray, shape (ny, nx, 2)
        ``project_B(R v_A) − node``, px (x, y): the difference at ``B``'s local scale.
    sigma_arcsec : ndarray, shape (ny, nx)
        1σ of the difference at each node (both uncertainties, after the alignment), arcsec.
    rotation : ndarray, shape (3, 3)
        ``R``, taking ``A``'s sensor frame to ``B``'s.
    rotation_arcsec : float
        Its angle.
    chi2 : float
        ``dᵀ Σ⁺ d`` over the nodes.
    dof : int
        The rank of ``Σ`` kept (:data:`RCOND`).
    nu_eff : float
        Welch-Satterthwaite degrees of freedom of the covariances' scale (each estimated from
        its fit's residuals on ``2N − P``); inf where the files do not say.
    p_value : float
        Chance of a χ² this large if both calibrate the same camera: ``F(dof, nu_eff)`` of
        ``χ²/dof`` (chi-square on ``dof`` where ``nu_eff`` is inf).
    false_alarm : float
        The rate at which the verdict is "differ".
    rms_arcsec : float
        RMS of the difference angle over the nodes.
    unexplained_rms_arcsec : float
        RMS (over the nodes) of the part of the difference outside the span of ``Σ``: no
        parameter change of either calibration makes it, so it is not tested.
    models : (str, str)
        The camera models of ``A`` and ``B``.
    linearised : str
        ``"common"`` (one camera model: at the mean parameters) or ``"each"`` (two models).
    sources : (str, str)
    """

    x_px: Array
    y_px: Array
    difference_arcsec: Array
    difference_px: Array
    sigma_arcsec: Array
    rotation: Array
    rotation_arcsec: float
    chi2: float
    dof: int
    nu_eff: float
    p_value: float
    false_alarm: float
    rms_arcsec: float
    unexplained_rms_arcsec: float
    models: tuple[str, str]
    linearised: str
    sources: tuple[str, str] = ("A", "B")

    @property
    def differ(self) -> bool:
        """Whether the calibrations differ beyond their uncertainty (p < false_alarm)."""
        return bool(self.p_value < self.false_alarm)

    @property
    def threshold(self) -> float:
        """The χ² above which they differ: ``dof`` times the ``1 − false_alarm`` quantile of
        ``F(dof, nu_eff)`` (of chi-square on ``dof`` where ``nu_eff`` is inf)."""
        from scipy.stats import chi2, f
        if not self.dof:
            return math.inf
        if math.isfinite(self.nu_eff):
            return float(self.dof * f.isf(self.false_alarm, self.dof, self.nu_eff))
        return float(chi2.isf(self.false_alarm, self.dof))

    def largest(self) -> tuple[float, float, float, float]:
        """The largest difference: (arcsec, px at B's scale, x px, y px)."""
        a = np.where(np.isnan(self.difference_arcsec), -np.inf, self.difference_arcsec)
        i, j = np.unravel_index(int(np.argmax(a)), a.shape)
        px = float(np.hypot(*self.difference_px[i, j]))
        return float(a[i, j]), px, float(self.x_px[j]), float(self.y_px[i])

    @property
    def rms_px(self) -> float:
        """RMS of the difference in px at B's scale over the nodes."""
        n2 = np.sum(self.difference_px ** 2, axis=-1)
        return float(np.sqrt(np.nanmean(n2)))

    def summary(self) -> str:
        """The console lines: largest and RMS difference, χ², dof, p-value, verdict."""
        a, b = self.sources
        big, px, x, y = self.largest()
        ny, nx = self.difference_arcsec.shape
        models = (self.models[0] if self.models[0] == self.models[1]
                  else f"{self.models[0]} vs {self.models[1]}")
        lines = [
            f"projection difference {a} − {b} ({models}) on {nx} x {ny} nodes, after the "
            f"rotation that best aligns them ({self.rotation_arcsec:.4g} arcsec):",
            f"  largest {big:.4g} arcsec ({px:.4g} px) at pixel ({x:.0f}, {y:.0f}); RMS "
            f"{self.rms_arcsec:.4g} arcsec ({self.rms_px:.4g} px)",
            f"  chi-square {self.chi2:.4g} on {self.dof} degrees of freedom (both "
            f"uncertainties, their correlations over the grid): {_p_text(self.p_value)} "
            f"(they differ below {self.false_alarm:g}: chi-square above "
            f"{self.threshold:.4g})",
        ]
        if self.linearised == "each":
            lines.append(f"  outside what either model's parameters can change: "
                         f"{self.unexplained_rms_arcsec:.3g} arcsec RMS (not tested)")
        verdict = ("DIFFER beyond their uncertainty" if self.differ
                   else "agree within their uncertainty")
        lines.append(f"{a} and {b} {verdict}")
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        """The figures as plain JSON values (no arrays but the grid's)."""
        big, px, x, y = self.largest()
        return {"chi2": self.chi2, "dof": self.dof,
                "nu_eff": self.nu_eff if math.isfinite(self.nu_eff) else None,
                "p_value": self.p_value, "threshold_chi2": self.threshold,
                "false_alarm": self.false_alarm, "differ": self.differ,
                "largest_arcsec": big, "largest_px": px, "largest_at_px": [x, y],
                "rms_arcsec": self.rms_arcsec, "rms_px": self.rms_px,
                "unexplained_rms_arcsec": self.unexplained_rms_arcsec,
                "rotation_arcsec": self.rotation_arcsec, "models": list(self.models),
                "linearised": self.linearised}


@dataclass(frozen=True)
class _Test:
    chi2: float
    dof: int
    nu_eff: float
    p: float
    unexplained_rad: float  # RMS over the nodes of the part of d outside the span of Σ
    K: Array  # (M_ok, 2, Q): Σ's square-root factor, node by node


def _chi2_test(df: Array, parts: list[tuple[Array, Array]], nu: tuple[float, float],
               rcond: float) -> _Test:
    """χ² of the stacked differences ``df`` (2M,) over ``Σ = Σ_X (G_X L_X)(G_X L_X)ᵀ``.

    ``parts``: per calibration, its derivatives ``G`` (M, 2, P) and covariance factor ``L``
    (P, Q); ``nu``: their residual variances' degrees of freedom.  Pseudo-inverse with the
    relative cutoff ``rcond`` on the singular values of Σ's factor; the p-value of
    ``F(dof, ν_eff)`` (``chi2`` where ν_eff is inf).
    """
    from scipy.stats import chi2 as chi2_law
    from scipy.stats import f as f_law

    # Both parts over one G (one model, or a reference model) have Σ's factor G · sqrt(ΣC).
    G0 = parts[0][0]
    if all(G is G0 for G, _ in parts):
        K = G0 @ _sqrt_psd(sum(L @ L.T for _, L in parts))
    else:
        K = np.concatenate([G @ L for G, L in parts], axis=-1)
    Kf = K.reshape(-1, K.shape[-1])
    if not np.isfinite(Kf).all():
        raise InputError("the direction derivatives are not finite over the detector")
    U, s, _ = np.linalg.svd(Kf, full_matrices=False)
    keep = s > rcond * s[0] if s.size and s[0] > 0 else np.zeros(s.shape, bool)
    U, s = U[:, keep], s[keep]
    z = (U.T @ df) / s
    chi2 = float(z @ z)
    dof = int(keep.sum())
    # Each covariance is scaled by its fit's residual variance, estimated on ν = 2N − P degrees
    # of freedom: χ²/dof is then about F(dof, ν_eff), ν_eff Welch-Satterthwaite's with each
    # calibration weighted by its share w = tr(Σ⁺ Σ_X) of the degrees of freedom.
    w = [float(np.sum(((U.T @ (G @ L).reshape(-1, L.shape[1])) / s[:, None]) ** 2))
         for G, L in parts]
    den = sum(wi * wi / n for wi, n in zip(w, nu) if math.isfinite(n))
    nu_eff = (sum(w) ** 2 / den) if den > 0 else math.inf
    if not dof:
        p = 1.0 if chi2 == 0 else 0.0
    elif math.isfinite(nu_eff):
        p = float(f_law.sf(chi2 / dof, dof, nu_eff))
    else:
        p = float(chi2_law.sf(chi2, dof))
    outside = df - U @ (U.T @ df)
    unexplained = float(np.sqrt(np.sum(outside ** 2) / (len(df) // 2)))
    return _Test(chi2, dof, nu_eff, p, unexplained, K)


def _p_text(p: float) -> str:
    return "p < 1e-300" if p == 0 else f"p = {p:.3g}"


def calibration_diff(a: Calibration, b: Calibration, *, n_long: int = GRID_NODES,
                     false_alarm: float = FALSE_ALARM, rcond: float = RCOND,
                     n_align: int = ALIGNMENT_CELLS) -> CalibrationDiff:
    """The projection difference of two calibrations of one detector, and whether it exceeds
    their uncertainty (the module docstring gives the method).

    Parameters
    ----------
    a, b : Calibration
        Of the same detector resolution; each with its covariance (a fit's file, not a
        simulation's truth); any camera models.
    n_long : int
        Grid nodes along the detector's longer side (at least 2).
    false_alarm : float
        In (0, 1): the verdict is "differ" at this rate when both calibrate one camera.
    rcond : float
        Relative cutoff of the singular values (:data:`RCOND`).
    n_align : int
        Alignment cells along the longer side.

    Returns
    -------
    CalibrationDiff

    Raises
    ------
    InputError
        Different resolutions; a calibration without a covariance, or with an undetermined
        one; no grid node where both have a direction; a model that cannot be inverted over
        its detector; ``false_alarm`` outside (0, 1).
    """
    from .core.checks import require_type
    require_type(a, Calibration, "calibration_diff(a)")
    require_type(b, Calibration, "calibration_diff(a, b)")
    if not (0.0 < false_alarm < 1.0):
        raise InputError(f"the false-alarm rate must lie between 0 and 1, got {false_alarm!r}")
    res_a, res_b = tuple(a.sensor.resolution_px), tuple(b.sensor.resolution_px)
    if res_a != res_b:
        raise InputError(f"{a.source} is of a {res_a[0]} x {res_a[1]} detector, {b.source} of "
                         f"{res_b[0]} x {res_b[1]}: calibrations of different detectors cannot "
                         "be compared pixel by pixel")
    same_model = a.camera_model == b.camera_model
    px_units = not _same_units(a, b)
    ca, cb = _camera(a, px_units), _camera(b, px_units)

    xs, ys = map_grid(res_a, n_long)
    X, Y = (g.ravel() for g in np.meshgrid(xs, ys))
    xa, ya = alignment_points(res_a, n_align)
    VA, okA = a.unproject(X, Y)
    VB, okB = b.unproject(X, Y)
    WA, wokA = a.unproject(xa, ya)
    WB, wokB = b.unproject(xa, ya)
    ok = okA & okB
    wok = wokA & wokB
    if ok.sum() < 3 or wok.sum() < 3:
        raise InputError(f"{a.source} and {b.source} give directions at fewer than 3 common "
                         "points of the detector: nothing to compare")
    R = kabsch(WA[wok], WB[wok])  # R v_A ≈ v_B
    axis = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    rot = float(np.arctan2(np.linalg.norm(axis), 0.5 * (np.trace(R) - 1.0)))  # exact near 0

    # The difference at the nodes, in the plane perpendicular to v_B (rad).
    VAr = np.where(ok[:, None], VA, np.nan) @ R.T
    VBm = np.where(ok[:, None], VB, np.nan)
    E = _tangent_basis(np.where(ok[:, None], VB, [0.0, 0.0, 1.0]))
    d2 = np.einsum("mij,mj->mi", E, VAr - VBm)  # (M, 2)
    ang = np.arctan2(np.linalg.norm(np.cross(VAr, VBm), axis=1), np.sum(VAr * VBm, axis=1))

    # The rotation-free derivatives at the nodes and the square-root factor of Σ.
    def rel(cam: _Camera, theta: Array | None = None) -> Array:
        try:
            _, Gr, okg = operators(X, Y, cam.intrinsics(theta), cam.names, res_a, n_align)
        except ValueError as e:
            raise InputError(f"{a.source} / {b.source}: {e}") from None
        return Gr

    # The derivatives are taken in each model's own frame: a camera model's frame is fixed to
    # its pixels, so between calibrations of one camera R is small (the estimation error of
    # the principal point), first order in a first-order term.
    def proj(G: Array) -> Array:  # (M, 3, P) -> (M_ok, 2, P) in the tangent planes
        return np.einsum("mij,mjp->mip", E, G)[ok]

    df = d2[ok].reshape(-1)
    nu = (ca.nu, cb.nu)
    if same_model:
        KG = proj(rel(ca, 0.5 * (ca.theta + cb.theta)))
        test = _chi2_test(df, [(KG, _sqrt_psd(ca.cov)), (KG, _sqrt_psd(cb.cov))], nu, rcond)
        linearised = "common"
    else:
        # Each model in turn is the reference: the other's uncertainty is carried into its
        # parameters (T: least squares over the grid, G_other ≈ G_ref T), so Σ keeps the
        # reference's rank; the smaller p of the two, doubled (Bonferroni), is the verdict's.
        GA, GB = proj(rel(ca)), proj(rel(cb))
        tests = []
        for G, C, Go, Co in ((GA, ca.cov, GB, cb.cov), (GB, cb.cov, GA, ca.cov)):
            # Only the reference's free parameters (a fixed one is no freedom of its model).
            free = np.flatnonzero(np.diag(C) > 0)
            G, C = G[..., free], C[np.ix_(free, free)]
            Gf, Gof = G.reshape(-1, G.shape[-1]), Go.reshape(-1, Go.shape[-1])
            T = np.linalg.lstsq(Gf, Gof, rcond=None)[0]
            tests.append(_chi2_test(df, [(G, _sqrt_psd(C)), (G, _sqrt_psd(T @ Co @ T.T))],
                                    nu, rcond))
        test = min(tests, key=lambda t: t.p)
        test = dataclasses.replace(test, p=min(1.0, 2.0 * test.p))
        linearised = "each"
    K = test.K
    chi2, dof, nu_eff, p, unexplained = (test.chi2, test.dof, test.nu_eff, test.p,
                                         test.unexplained_rad * ARCSEC_PER_RAD)

    sig = np.sqrt(np.einsum("miq,miq->m", K, K)) * ARCSEC_PER_RAD
    sigma = np.full(X.shape, np.nan)
    sigma[ok] = sig
    with np.errstate(invalid="ignore"):
        try:
            xy = b.vector_to_pixel(np.where(ok[:, None], VAr, [0.0, 0.0, 1.0]))
        except InputError:
            xy = np.full((X.size, 2), np.nan)
    dpx = xy - np.column_stack([X, Y])
    dpx[~ok] = np.nan
    ang[~ok] = np.nan
    shape = (len(ys), len(xs))
    return CalibrationDiff(
        xs, ys, (ang * ARCSEC_PER_RAD).reshape(shape), dpx.reshape(shape + (2,)),
        sigma.reshape(shape), R, rot * ARCSEC_PER_RAD, chi2, dof, nu_eff, p, float(false_alarm),
        float(np.sqrt(np.nanmean(ang[ok] ** 2))) * ARCSEC_PER_RAD, unexplained,
        (a.camera_model, b.camera_model), linearised, (a.source, b.source))


__all__ = ["CalibrationDiff", "FALSE_ALARM", "RCOND", "calibration_diff"]
