"""A calibration in other tools' camera models: OpenCV, a FITS TAN-SIP WCS, tetra3 / cedar-solve.

Our model (MODEL.md §3): ``a = V1/V3``, ``b = V2/V3``, ``X = f a``, ``Y = f b`` (mm; px on
the sky, where ``Dx = Dy = 1``),
``δx = X (q1 r² + q2 r⁴) + p1 (r² + 2X²) + 2 p2 X Y``,
``δy = Y (q1 r² + q2 r⁴) + p2 (r² + 2Y²) + 2 p1 X Y``,
``x = u0 + (X + δx)/Dx``, ``y = v0 + (Y + δy)/Dy``; pixel (0, 0) is the centre of the top-left
pixel.

- :func:`opencv_camera`: exact, an algebraic identity (not a fit).
- :func:`tan_sip_header`: the FITS WCS of one night-sky image (its attitude).  For an
  attitude on the ICRS without corrections it is closed-form: CD from the rotation, the
  reverse polynomials AP/BP exact (our distortion is a polynomial of degree <= 5 in the
  undistorted coordinates), the forward A/B (pixel -> sky) least-squares fits of its inverse,
  of the lowest order that stays within a tolerance over the detector.  Where the attitude
  maps another frame (observed East-North-Up, geocentric apparent) or the stars were
  refracted by a fitted refraction, pixel -> ICRS is sampled over the detector with those
  corrections undone (:class:`SkyImage`) and CD, A/B and AP/BP are fitted to the samples.
- :func:`tetra3_equivalent`: the field of view and the single radial distortion term of
  tetra3 / cedar-solve closest to our model, with the error that remains.

Every function takes the nine intrinsics ``f, u0, v0, q1, q2, p1, p2, Dx, Dy``
(:data:`~starcal.model.parameters.INTRINSIC` order, the calibration's units) and the
detector's (width, height) in px.  :func:`export_text` / :func:`fits_sip_bytes` turn a
:class:`~starcal.calibration.Calibration` into the files ``starcal export`` writes.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..metrics import ARCSEC_PER_RAD
from ..model import camera
from ..model.parameters import INTRINSIC
from ..model.rotations import rotation_from_vector

if TYPE_CHECKING:
    from ..calibration import Calibration
    from ..sky.apparent import Site, Weather
    from ..sky.refraction import Refraction

Array = NDArray[np.float64]

#: Export targets of ``starcal export --to``.
TARGETS = ("opencv", "fits-sip", "tetra3")
#: Largest error (px) the forward SIP polynomials may make over the detector.
SIP_MAX_ERROR_PX = 0.005
#: Highest SIP order tried.
SIP_MAX_ORDER = 9
#: Grids (nx, ny) over the detector, edge to edge, of the SIP fits and of their error checks;
#: the fit's points are every 4th of the check's in both directions.
SIP_FIT_GRID = (65, 49)
SIP_CHECK_GRID = (257, 193)
#: Which of the calibration file's ``fit`` entries bounds tetra3's worst error, first found
#: first: the implied noise of one point, else (older files) the RMS.  An export that errs more
#: than one centroid's noise somewhere on the detector loses what the calibration measured.
TETRA3_TOLERANCE_KEYS = ("noise_px", "rms_px")


def _named(intrinsics: Sequence[float]) -> dict[str, float]:
    vals = [float(v) for v in intrinsics]
    if len(vals) != len(INTRINSIC):
        raise ValueError(f"expected the {len(INTRINSIC)} intrinsics {', '.join(INTRINSIC)}")
    return dict(zip(INTRINSIC, vals))


# -- OpenCV ------------------------------------------------------------------------------------
def opencv_camera(intrinsics: Sequence[float], resolution: tuple[int, int]) -> dict[str, Any]:
    """OpenCV's pinhole + Brown-Conrady camera equal to our model.

    OpenCV (``cv2.projectPoints`` with rvec = tvec = 0): ``x' = V1/V3``, ``y' = V2/V3``,
    ``ρ² = x'² + y'²``, ``x'' = x' (1 + k1 ρ² + k2 ρ⁴ + k3 ρ⁶) + 2 P1 x'y' + P2 (ρ² + 2x'²)``,
    ``y'' = y' (1 + ...) + P1 (ρ² + 2y'²) + 2 P2 x'y'``, ``u = fx x'' + cx``, ``v = fy y'' + cy``,
    in normalised coordinates (divided by f).  Dividing our model by f: ``k1 = q1 f²``,
    ``k2 = q2 f⁴``, ``k3 = 0``, and the tangential terms **swap**: OpenCV's first one (P1)
    multiplies ``ρ² + 2y'²`` where our p1 multiplies ``r² + 2X²``, so ``P1 = p2 f`` and
    ``P2 = p1 f``; ``fx = f/Dx``, ``fy = f/Dy``, ``cx = u0``, ``cy = v0``.  OpenCV's pixel
    (0, 0) is the centre of the top-left pixel, as ours: no half-pixel shift.

    Parameters
    ----------
    intrinsics : sequence of float, length 9
    resolution : (int, int)
        Detector (width, height), px.

    Returns
    -------
    dict
        ``camera_matrix`` (3, 3) ndarray, ``dist_coeffs`` (5,) ndarray ``[k1, k2, p1, p2, k3]``
        in OpenCV's naming and order, ``image_size`` ``[w, h]``.
    """
    p = _named(intrinsics)
    f = p["f"]
    K = np.array([[f / p["Dx"], 0.0, p["u0"]], [0.0, f / p["Dy"], p["v0"]], [0.0, 0.0, 1.0]])
    dist = np.array([p["q1"] * f**2, p["q2"] * f**4, p["p2"] * f, p["p1"] * f, 0.0])
    return {"camera_matrix": K, "dist_coeffs": dist,
            "image_size": [int(resolution[0]), int(resolution[1])]}


# -- FITS TAN-SIP -------------------------------------------------------------------------------
def reverse_sip(intrinsics: Sequence[float]) -> tuple[dict[tuple[int, int], float],
                                                     dict[tuple[int, int], float], int]:
    """Exact SIP reverse polynomials: ``u = U + AP(U, V)``, ``v = V + BP(U, V)``.

    ``(U, V) = (X/Dx, Y/Dy)`` are the undistorted and ``(u, v)`` the distorted pixel offsets
    from the principal point; expanding ``δx(Dx U, Dy V)/Dx`` and ``δy(Dx U, Dy V)/Dy`` gives

    - AP: (2,0) 3 p1 Dx; (0,2) p1 Dy²/Dx; (1,1) 2 p2 Dy; (3,0) q1 Dx²; (1,2) q1 Dy²;
      (5,0) q2 Dx⁴; (3,2) 2 q2 Dx² Dy²; (1,4) q2 Dy⁴;
    - BP: (0,2) 3 p2 Dy; (2,0) p2 Dx²/Dy; (1,1) 2 p1 Dx; (2,1) q1 Dx²; (0,3) q1 Dy²;
      (4,1) q2 Dx⁴; (2,3) 2 q2 Dx² Dy²; (0,5) q2 Dy⁴.

    Returns
    -------
    AP, BP : dict (p, q) -> float
        The non-zero coefficients of ``U^p V^q``.
    order : int
        Their order: 5 with q2, 3 with q1, 2 with only p1, p2, 0 without distortion.
    """
    p = _named(intrinsics)
    q1, q2, p1, p2, Dx, Dy = (p[n] for n in ("q1", "q2", "p1", "p2", "Dx", "Dy"))
    AP = {(2, 0): 3 * p1 * Dx, (0, 2): p1 * Dy**2 / Dx, (1, 1): 2 * p2 * Dy,
          (3, 0): q1 * Dx**2, (1, 2): q1 * Dy**2,
          (5, 0): q2 * Dx**4, (3, 2): 2 * q2 * Dx**2 * Dy**2, (1, 4): q2 * Dy**4}
    BP = {(0, 2): 3 * p2 * Dy, (2, 0): p2 * Dx**2 / Dy, (1, 1): 2 * p1 * Dx,
          (2, 1): q1 * Dx**2, (0, 3): q1 * Dy**2,
          (4, 1): q2 * Dx**4, (2, 3): 2 * q2 * Dx**2 * Dy**2, (0, 5): q2 * Dy**4}
    AP = {k: v for k, v in AP.items() if v != 0.0}
    BP = {k: v for k, v in BP.items() if v != 0.0}
    return AP, BP, max((a + b for a, b in list(AP) + list(BP)), default=0)


def eval_sip(coef: Mapping[tuple[int, int], float], u: ArrayLike, v: ArrayLike) -> Array:
    """``Σ c_pq u^p v^q`` of a SIP polynomial; the shape of ``u``."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    out = np.zeros(np.broadcast(u, v).shape)
    for (a, b), c in coef.items():
        out += c * u**a * v**b
    return out


def _monomials(order: int) -> list[tuple[int, int]]:
    # SIP terms 2 <= p + q <= order: the linear part lives in the CD matrix.
    return [(i, n - i) for n in range(2, order + 1) for i in range(n, -1, -1)]


def _sip_samples(p: dict[str, float], resolution: tuple[int, int],
                 n: tuple[int, int]) -> tuple[Array, Array, Array, Array]:
    # Distorted (u, v) and undistorted (U, V) offsets from the principal point, px, on a grid
    # over the detector edge to edge (-0.5 to w - 0.5).
    w, h = resolution
    x, y = np.meshgrid(np.linspace(-0.5, w - 0.5, n[0]), np.linspace(-0.5, h - 0.5, n[1]))
    x, y = x.ravel(), y.ravel()
    X, Y, ok, _ = camera.undistort((x - p["u0"]) * p["Dx"], (y - p["v0"]) * p["Dy"],
                                   p["q1"], p["q2"], p["p1"], p["p2"])
    if not np.all(ok):
        raise ValueError("the distortion model cannot be inverted over the whole detector")
    return x - p["u0"], y - p["v0"], X / p["Dx"], Y / p["Dy"]


def _fit_sip(fit, check, order: int, scale: float) -> tuple[dict, dict, float]:
    terms = _monomials(order)

    def design(u, v):
        return np.column_stack([(u / scale) ** a * (v / scale) ** b for a, b in terms])

    u, v, U, V = fit
    c = np.linalg.lstsq(design(u, v), np.column_stack([U - u, V - v]), rcond=None)[0]
    A = {t: float(c[i, 0] / scale ** sum(t)) for i, t in enumerate(terms)}
    B = {t: float(c[i, 1] / scale ** sum(t)) for i, t in enumerate(terms)}
    u, v, U, V = check
    d = design(u, v) @ c
    return A, B, float(np.hypot(u + d[:, 0] - U, v + d[:, 1] - V).max())


def forward_sip(intrinsics: Sequence[float], resolution: tuple[int, int], order: int, *,
                n_fit: tuple[int, int] = (65, 49), n_check: tuple[int, int] = (257, 193)
                ) -> tuple[dict, dict, float]:
    """Least-squares SIP forward polynomials ``U = u + A(u, v)``, ``V = v + B(u, v)``.

    Parameters
    ----------
    intrinsics : sequence of float, length 9
    resolution : (int, int)
        Detector (width, height), px; the fit and the check cover it edge to edge.
    order : int
        SIP order (terms 2 <= p + q <= order).
    n_fit, n_check : (int, int)
        Grid points (nx, ny) of the fit and of the error check.

    Returns
    -------
    A, B : dict (p, q) -> float
    max_error_px : float
        Largest ``|(U, V)_SIP − (U, V)_model|`` on the check grid, px.
    """
    p = _named(intrinsics)
    return _fit_sip(_sip_samples(p, resolution, n_fit), _sip_samples(p, resolution, n_check),
                    order, float(max(resolution)))


def tan_sip_header(intrinsics: Sequence[float], R_sky_to_sensor: ArrayLike,
                   resolution: tuple[int, int], *, max_error_px: float = SIP_MAX_ERROR_PX,
                   max_order: int = SIP_MAX_ORDER,
                   to_icrs: Callable[[Array], Array] | None = None,
                   unproject: Callable | None = None
                   ) -> tuple[dict[str, Any], dict[str, Any]]:
    """FITS TAN-SIP WCS keywords of one image of a calibrated sensor.

    Without ``to_icrs`` (an attitude on the ICRS, nothing to undo) the WCS is closed-form, as
    follows; with it, see :func:`_sampled_tan_sip`: the same keywords fitted to pixel -> ICRS
    samples over the detector.

    ``CRPIX = (u0 + 1, v0 + 1)`` (FITS pixels are 1-based at pixel centres, ours 0-based) and
    ``CRVAL`` the RA/Dec of the sensor's +z axis ``R[2]``: the principal point is the centre of
    the distortion, so the SIP polynomials have no constant or linear terms and its direction is
    the boresight.  With the tangent plane's east ``e = (−sin α0, cos α0, 0)`` and north
    ``n = (−sin δ0 cos α0, −sin δ0 sin α0, cos δ0)`` at CRVAL, a star's standard coordinates
    are linear in (a, b) = (V1/V3, V2/V3): ``ξ = a R[0]·e + b R[1]·e``,
    ``η = a R[0]·n + b R[1]·n``, so
    ``CD = (180/π) [[R[0]·e, R[1]·e], [R[0]·n, R[1]·n]] diag(Dx/f, Dy/f)`` deg/px.

    Parameters
    ----------
    intrinsics : sequence of float, length 9
        Pixel units for a night-sky calibration.
    R_sky_to_sensor : array_like, shape (3, 3)
        The image's attitude, celestial (ICRS / J2000) -> sensor.
    resolution : (int, int)
        Image (width, height), px.
    max_error_px : float
        Tolerance of the forward (A/B) fit over the detector.
    max_order : int
        Highest SIP order tried.
    to_icrs : callable, optional
        Directions in the attitude's frame (N, 3) -> ICRS unit vectors (N, 3), with every
        correction undone (:meth:`SkyImage.to_icrs`); then ``R_sky_to_sensor`` is the
        attitude frame -> sensor.

    Returns
    -------
    header : dict
        FITS keyword -> value, in order (``astropy.io.fits.Header(header)`` reads it); the
        image size as ``IMAGEW``, ``IMAGEH`` (astrometry.net's keys for a header without data).
    info : dict
        ``sip_order`` (A/B), ``sip_max_error_px`` (forward fit over the detector),
        ``ap_order`` (reverse), ``ap_max_error_px`` (its error over the detector: 0 where
        exact), ``ap_exact`` (closed-form), ``n_samples`` (of a sampled fit, else 0).

    Raises
    ------
    ValueError
        No order up to ``max_order`` meets ``max_error_px``; a model not invertible over the
        detector.
    """
    from ..sky.data import vector_to_radec

    p = _named(intrinsics)
    R = np.asarray(R_sky_to_sensor, dtype=float)
    if to_icrs is not None:
        return _sampled_tan_sip(intrinsics, R, resolution, to_icrs, max_error_px, max_order,
                                unproject)
    ra0, dec0 = (float(t) for t in vector_to_radec(R[2]))
    _, e, n = _tangent_basis(ra0, dec0)
    M = np.array([[R[0] @ e, R[1] @ e], [R[0] @ n, R[1] @ n]])
    CD = np.degrees(M @ np.diag([p["Dx"] / p["f"], p["Dy"] / p["f"]]))
    AP, BP, ap_order = reverse_sip(intrinsics)
    A: dict = {}
    B: dict = {}
    err = 0.0
    order = 0
    if ap_order:
        fit, check = (_sip_samples(p, resolution, g) for g in (SIP_FIT_GRID, SIP_CHECK_GRID))
        for order in range(2, max_order + 1):
            A, B, err = _fit_sip(fit, check, order, float(max(resolution)))
            if err <= max_error_px:
                break
        else:
            raise ValueError(_no_order(max_order, max_error_px, err, "forward A/B"))
    hdr = _header(p, resolution, ra0, dec0, CD, order, A, B, ap_order, AP, BP)
    return hdr, {"sip_order": order, "sip_max_error_px": err, "ap_order": ap_order,
                 "ap_max_error_px": 0.0, "ap_exact": True, "n_samples": 0}


def _no_order(max_order: int, max_error_px: float, err: float, which: str,
              why: str = "the distortion is too strong for SIP polynomials") -> str:
    return (f"no SIP order up to {max_order} stays within {max_error_px:g} px over the detector "
            f"({which}, order {max_order}: {err:.3g} px): {why}")


#: Why a sampled fit may fail.
_NOT_SMOOTH = ("pixel -> ICRS with the corrections undone is not smooth enough for SIP "
               "polynomials (is the Sun in or near the image? its light deflection is steep "
               "there)")


def _header(p, resolution, ra0, dec0, CD, order, A, B, ap_order, AP, BP) -> dict[str, Any]:
    # The keywords, in order; order 0 (no distortion): plain TAN.
    sip = order > 0
    w, h = resolution
    hdr: dict[str, Any] = {
        "WCSAXES": 2, "CTYPE1": "RA---TAN-SIP" if sip else "RA---TAN",
        "CTYPE2": "DEC--TAN-SIP" if sip else "DEC--TAN", "CUNIT1": "deg", "CUNIT2": "deg",
        "RADESYS": "ICRS", "CRPIX1": p["u0"] + 1.0, "CRPIX2": p["v0"] + 1.0,
        "CRVAL1": math.degrees(ra0) % 360.0, "CRVAL2": math.degrees(dec0),
        "LONPOLE": 180.0, "CD1_1": float(CD[0, 0]), "CD1_2": float(CD[0, 1]),
        "CD2_1": float(CD[1, 0]), "CD2_2": float(CD[1, 1]),
        "IMAGEW": int(w), "IMAGEH": int(h)}
    if sip:
        hdr["A_ORDER"] = order
        hdr.update({f"A_{a}_{b}": c for (a, b), c in A.items()})
        hdr["B_ORDER"] = order
        hdr.update({f"B_{a}_{b}": c for (a, b), c in B.items()})
        hdr["AP_ORDER"] = ap_order
        hdr.update({f"AP_{a}_{b}": c for (a, b), c in AP.items()})
        hdr["BP_ORDER"] = ap_order
        hdr.update({f"BP_{a}_{b}": c for (a, b), c in BP.items()})
    return hdr


def _tangent_basis(ra0: float, dec0: float) -> tuple[Array, Array, Array]:
    # The tangent point c0 and the plane's east e and north n there (unit vectors).
    c0 = np.array([math.cos(dec0) * math.cos(ra0), math.cos(dec0) * math.sin(ra0),
                   math.sin(dec0)])
    e = np.array([-math.sin(ra0), math.cos(ra0), 0.0])
    n = np.array([-math.sin(dec0) * math.cos(ra0), -math.sin(dec0) * math.sin(ra0),
                  math.cos(dec0)])
    return c0, e, n


def _sampled_tan_sip(intrinsics: Sequence[float], R: Array, resolution: tuple[int, int],
                     to_icrs: Callable[[Array], Array], max_error_px: float, max_order: int,
                     unproject: Callable | None = None
                     ) -> tuple[dict[str, Any], dict[str, Any]]:
    """TAN-SIP keywords fitted to pixel -> ICRS samples (see :func:`tan_sip_header`).

    Pixels on :data:`SIP_CHECK_GRID` over the detector, edge to edge, are unprojected through
    the intrinsics to sensor directions ``V``, rotated into the attitude's frame (``Rᵀ V``) and
    taken to ICRS by ``to_icrs``.  ``CRVAL`` is the ICRS direction of the principal point's
    ray (``Rᵀ [0, 0, 1]``), ``CRPIX`` the principal point + 1.  Each sample's gnomonic
    standard coordinates about CRVAL, ``(ξ, η) = (180/π) (d·e, d·n) / d·c0`` deg, are
    ``CD [u + A(u, v), v + B(u, v)]`` with ``(u, v)`` the pixel's offset from the principal
    point; written as ``CD [u, v] + P(u, v)`` (``P = CD [A, B]``, terms of order 2 up to the
    SIP order) that is linear, so CD and P come from one least-squares fit on the
    :data:`SIP_FIT_GRID` points (every 4th), and ``[A, B] = CD⁻¹ P``.  The forward error is
    ``|(u, v) + (A, B) − CD⁻¹ (ξ, η)|`` (px of the CD scale) over the check grid, and the order
    the lowest from 2 within ``max_error_px``.  The reverse ``(u, v) = (U, V) + (AP, BP)(U, V)``,
    ``(U, V) = CD⁻¹ (ξ, η)``, is fitted to the same samples, its order chosen the same way and
    its error ``|(u, v)_AP − (u, v)|`` over the check grid reported.  ``unproject(x, y) ->
    (V, ok)`` replaces the intrinsics' (a calibration with a correction surface:
    ``Calibration.unproject``).
    """
    from ..sky.data import vector_to_radec

    p = _named(intrinsics)
    nx, ny = SIP_CHECK_GRID
    x, y = (g.ravel() for g in np.meshgrid(np.linspace(-0.5, resolution[0] - 0.5, nx),
                                           np.linspace(-0.5, resolution[1] - 0.5, ny)))
    fit = np.zeros((ny, nx), dtype=bool)
    fit[::(ny - 1) // (SIP_FIT_GRID[1] - 1), ::(nx - 1) // (SIP_FIT_GRID[0] - 1)] = True
    fit = fit.ravel()
    if unproject is None:
        un = camera.unproject(x, y, *(p[n] for n in INTRINSIC))
        V, ok = un.V, un.converged
    else:
        V, ok = unproject(x, y)
    if not np.all(ok):
        raise ValueError("the distortion model cannot be inverted over the whole detector")
    d = np.asarray(to_icrs(np.vstack([R[2], V @ R])), dtype=float)
    ra0, dec0 = (float(t) for t in vector_to_radec(d[0]))
    c0, e, n = _tangent_basis(ra0, dec0)
    d = d[1:]
    dc = d @ c0
    if not np.all(dc > 0.1):
        raise ValueError("the image spans more than 84 deg from its centre: too wide for a "
                         "TAN projection")
    xi = np.degrees(np.column_stack([d @ e, d @ n]) / dc[:, None])
    u, v = x - p["u0"], y - p["v0"]
    S = float(max(resolution))
    best = None
    for order in range(2, max_order + 1):
        terms = _monomials(order)
        D = np.column_stack([u / S, v / S] + [(u / S) ** a * (v / S) ** b for a, b in terms])
        c = np.linalg.lstsq(D[fit], xi[fit], rcond=None)[0]
        CD = c[:2].T / S
        Ci = np.linalg.inv(CD)
        UV = xi @ Ci.T  # CD⁻¹ (ξ, η): the undistorted offsets, px
        fwd = np.column_stack([u, v]) + D[:, 2:] @ (c[2:] @ Ci.T)
        err = float(np.linalg.norm(fwd - UV, axis=1).max())
        # Row t: (A_t, B_t) = CD⁻¹ P_t, P_t the coefficient of the unscaled monomial.
        AB = (c[2:] / np.array([S ** sum(t) for t in terms])[:, None]) @ Ci.T
        best = (order, CD, Ci, UV, terms, AB, err)
        if err <= max_error_px:
            break
    else:
        raise ValueError(_no_order(max_order, max_error_px, err, "forward A/B", _NOT_SMOOTH))
    order, CD, Ci, UV, terms, AB, err = best
    A = {t: float(AB[i, 0]) for i, t in enumerate(terms)}
    B = {t: float(AB[i, 1]) for i, t in enumerate(terms)}
    uv = np.column_stack([u, v])
    for ap_order in range(2, max_order + 1):
        tp = _monomials(ap_order)
        D = np.column_stack([(UV[:, 0] / S) ** a * (UV[:, 1] / S) ** b for a, b in tp])
        c = np.linalg.lstsq(D[fit], (uv - UV)[fit], rcond=None)[0]
        ap_err = float(np.linalg.norm(UV + D @ c - uv, axis=1).max())
        if ap_err <= max_error_px:
            break
    else:
        raise ValueError(_no_order(max_order, max_error_px, ap_err, "reverse AP/BP",
                                   _NOT_SMOOTH))
    scale = np.array([S ** sum(t) for t in tp])
    AP = {t: float(c[i, 0] / scale[i]) for i, t in enumerate(tp)}
    BP = {t: float(c[i, 1] / scale[i]) for i, t in enumerate(tp)}
    hdr = _header(p, resolution, ra0, dec0, CD, order, A, B, ap_order, AP, BP)
    return hdr, {"sip_order": order, "sip_max_error_px": err, "ap_order": ap_order,
                 "ap_max_error_px": ap_err, "ap_exact": False, "n_samples": int(x.size)}


# -- tetra3 / cedar-solve -----------------------------------------------------------------------
# tetra3's camera, as cedar-solve 0.5.1 computes it (tetra3/tetra3.py): _compute_vectors
# (lines 196-210) is a pinhole with scale tan(fov/2) / (width/2) per pixel about the image
# centre [height/2, width/2], centroids given as (y, x) with (0.5, 0.5) the centre of the
# top-left pixel (so the centre is our ((w - 1)/2, (h - 1)/2)) and vectors (boresight, -x, -y);
# _undistort_centroids (lines 229-245) is r_u = r_d (1 - k r_d²) / (1 - k), radii in units of
# width/2 (k' = k (2/width)²: k is the distortion width/2 from the centre, negative barrel,
# positive pincushion); _distort_centroids (lines 247-273) inverts it by Newton's method;
# solve_from_centroids fits r_d = f' tan θ + k r_d³ and reports f = f'/(1 - k),
# FOV = 2 atan(1/f) (lines 2055-2077), the horizontal field of the undistorted image, which is
# also what its fov_estimate means (docstring, lines 1603-1604) and distortion=k its known
# distortion (lines 1618-1621).  No dependency on tetra3: these lines are transcribed below.
def tetra3_undistort(xy: ArrayLike, resolution: tuple[int, int], k: float) -> Array:
    """tetra3's ``_undistort_centroids`` in our pixel convention.

    Parameters
    ----------
    xy : array_like, shape (N, 2)
        Distorted pixels (x, y), px, our convention.
    resolution : (int, int)
    k : float
        tetra3's distortion.

    Returns
    -------
    ndarray, shape (N, 2)
        Undistorted pixels, our convention.
    """
    w, h = resolution
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    d = np.asarray(xy, dtype=float) - c
    rd = np.linalg.norm(d, axis=-1) / (w / 2.0)
    return c + d * ((1.0 - k * rd**2) / (1.0 - k))[..., None]


def tetra3_project(V: ArrayLike, resolution: tuple[int, int], fov_deg: float, k: float,
                   n_iter: int = 30) -> Array:
    """Distorted pixels (our convention) of sensor-frame directions under tetra3's model.

    Parameters
    ----------
    V : array_like, shape (N, 3)
        Directions in our sensor axes (x right, y down, z the boresight); V3 > 0.
    resolution : (int, int)
    fov_deg : float
        tetra3's FOV: the horizontal field across the width of the undistorted image, deg.
    k : float
    n_iter : int
        Newton iterations of the inverse of :func:`tetra3_undistort` (on the radius).

    Returns
    -------
    ndarray, shape (N, 2)
    """
    w, h = resolution
    V = np.asarray(V, dtype=float)
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    F = (w / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    d_u = F * V[:, :2] / V[:, 2:3]
    r_u = np.linalg.norm(d_u, axis=1) / (w / 2.0)
    r_d = r_u.copy()
    for _ in range(n_iter):
        g = r_d * (1.0 - k * r_d**2) / (1.0 - k) - r_u
        r_d = r_d - g / ((1.0 - 3.0 * k * r_d**2) / (1.0 - k))
    s = np.divide(r_d, r_u, out=np.ones_like(r_u), where=r_u > 0)
    return c + d_u * s[:, None]


def tetra3_equivalent(intrinsics: Sequence[float], resolution: tuple[int, int], *,
                      fit_rotation: bool = True, shape: tuple[int, int] = (65, 49)
                      ) -> dict[str, Any]:
    """tetra3's (FOV, k) closest to our model: least squares in px over the detector.

    tetra3 has no principal point (its pinhole and distortion are centred on the image) and
    solves each image's attitude; so by default a small rotation of the sensor frame is fitted
    with (FOV, k): it absorbs the principal point's offset from the centre as tetra3's own
    attitude would.  ``fit_rotation=False`` compares in our sensor frame as it is.

    Parameters
    ----------
    intrinsics : sequence of float, length 9
    resolution : (int, int)
    fit_rotation : bool
    shape : (int, int)
        Grid (nx, ny) over the detector, edge to edge, where the error is fitted and measured.

    Returns
    -------
    dict
        ``fov_deg``, ``k``, ``rotation_arcsec`` (3,), ``max_error_px``, ``rms_error_px``
        (|tetra3's pixel − ours| over the grid), ``first_order_k`` (``q1 (w Dx / 2)²``).
    """
    from scipy.optimize import least_squares

    p = _named(intrinsics)
    w, h = resolution
    x, y = np.meshgrid(np.linspace(-0.5, w - 0.5, shape[0]), np.linspace(-0.5, h - 0.5, shape[1]))
    xy = np.column_stack([x.ravel(), y.ravel()])
    un = camera.unproject(xy[:, 0], xy[:, 1], *(p[n] for n in INTRINSIC))
    if not np.all(un.converged):
        raise ValueError("the distortion model cannot be inverted over the whole detector")
    V = un.V
    fov0 = math.degrees(2 * math.atan((w / 2.0) * p["Dx"] / p["f"]))

    def resid(z):
        R = rotation_from_vector(z[2:5]) if fit_rotation else np.eye(3)
        return (tetra3_project(V @ R.T, resolution, z[0], z[1]) - xy).ravel()

    z0 = np.array([fov0, 0.0, 0.0, 0.0, 0.0])
    sol = least_squares(resid if fit_rotation else (lambda z: resid(np.r_[z, 0.0, 0.0, 0.0])),
                        z0 if fit_rotation else z0[:2], x_scale="jac", xtol=1e-15, ftol=1e-15,
                        gtol=1e-15)
    z = np.r_[sol.x, 0.0, 0.0, 0.0][:5]
    e = np.linalg.norm(resid(z).reshape(-1, 2), axis=1)
    return {"fov_deg": float(z[0]), "k": float(z[1]),
            "rotation_arcsec": [float(v) for v in np.degrees(z[2:5]) * 3600.0],
            "max_error_px": float(e.max()), "rms_error_px": float(np.sqrt(np.mean(e**2))),
            "first_order_k": p["q1"] * (w * p["Dx"] / 2.0) ** 2}


# -- files ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SkyImage:
    """One image of a night-sky calibration file: its attitude, the frame the attitude maps to
    the sensor and what must be undone to reach ICRS.

    Attributes
    ----------
    name : str
    index : int
        Its place in the file's ``attitudes``.
    R : ndarray, shape (3, 3)
        The attitude, its frame -> sensor (``V_sensor = R s``).
    frame : {"icrs", "gcrs", "enu"}
        :data:`starcal.sky.problem.FRAMES`.
    time_utc : str or None
        The image's time (ISO 8601 UTC), for ``"gcrs"`` and ``"enu"``.
    site, weather : Site, Weather or None
        Of ``"enu"``.
    applied : tuple of str
        The apparent-place corrections of the frame (``apparent_place.applied`` without a
        fitted refraction).
    refraction : Refraction or None
        A fitted refraction (``--refraction fit``) in the frame's axes: the stars were
        displaced towards its zenith before the attitude.
    """

    name: str
    index: int
    R: Array
    frame: str = "icrs"
    time_utc: str | None = None
    site: "Site | None" = None
    weather: "Weather | None" = None
    applied: tuple[str, ...] = ()
    refraction: "Refraction | None" = None

    @property
    def corrected(self) -> bool:
        """Whether the attitude's frame is other than the catalogue's ICRS without any
        correction (so that pixel -> ICRS must undo something)."""
        return self.frame != "icrs" or self.refraction is not None

    def to_icrs(self, s: ArrayLike) -> Array:
        """ICRS unit vectors of directions ``s`` (N, 3) in the attitude's frame: the fitted
        refraction undone (:meth:`~starcal.sky.refraction.Refraction.undo`, to 1e-12 rad),
        then the frame's apparent places (:func:`~starcal.sky.apparent.frame_to_icrs`)."""
        from ..sky.apparent import frame_to_icrs

        s = np.asarray(s, dtype=float)
        if self.refraction is not None:
            s = self.refraction.undo(s, np.zeros(len(s), dtype=np.int64))
        out, _ = frame_to_icrs(s, self.frame, self.time_utc or "", self.site, self.weather)
        return out

    def notes(self) -> tuple[str, ...]:
        """Warnings of the transform at this image's time (beyond the IERS table)."""
        if self.frame == "icrs":
            return ()
        from ..sky.apparent import frame_to_icrs

        return frame_to_icrs(self.R[2:3], self.frame, self.time_utc or "", self.site,
                             self.weather)[1]

    def undone(self) -> str:
        """What :meth:`to_icrs` undoes, in words for the export's note: ``"corrections undone:
        refraction (fitted, 54.9 arcsec ...)"``, or ``"nothing to undo"``."""
        parts = []
        if self.refraction is not None:
            r = self.refraction
            ra, dec = (math.degrees(a) for a in r.zenith[0])
            parts.append(f"refraction (fitted, {r.constant_rad * ARCSEC_PER_RAD:.1f} arcsec "
                         f"towards the zenith RA {ra % 360:.2f}, Dec {dec:.2f} deg)")
        if self.frame != "icrs":
            time = (self.time_utc or "").replace(".000000", "")
            what = [e if e != "refraction" else
                    f"refraction (weather, {self.weather.refraction_constants_arcsec()[0]:.1f} "
                    "arcsec)" for e in self.applied]
            if self.frame == "enu":
                s = self.site
                where = (f"observed East-North-Up at {time} UTC from {s.lat_deg:g}, "
                         f"{s.lon_deg:g} deg, {s.height_m:g} m")
            else:
                where = f"geocentric apparent at {time} UTC"
            parts.append(f"{', '.join(what) or 'the frame'} ({where})")
        return "corrections undone: " + "; ".join(parts) if parts else "nothing to undo"


def sky_image(cal: "Calibration", image: str | None) -> SkyImage:
    """One image of a night-sky calibration file, with the frame of its attitude.

    The frame is the file's ``apparent_place.attitude_frame`` (``"icrs"`` where the file has no
    ``apparent_place``, written before apparent places); its attitudes are
    ``R_sky_to_sensor`` on the ICRS, ``R_frame_to_sensor`` otherwise.  ``"gcrs"`` and
    ``"enu"`` need the image's ``time_utc`` (written with each attitude; files from before
    that: the time of all images where ``apparent_place.times`` has one), ``"enu"`` the
    ``site`` and ``weather``; a fitted refraction (``apparent_place.refraction`` ``"fit"``)
    its ``refraction_constant_arcsec`` and one ``zenith``.

    Parameters
    ----------
    cal : Calibration
    image : str or None
        The image's name; None picks the only image.

    Returns
    -------
    SkyImage

    Raises
    ------
    InputError
        A lab calibration (no attitude on the sky); no or an unknown image name (the message
        lists the names); a malformed attitude; an ``apparent_place`` block that does not say
        what is needed (the image's time above all: the message says to calibrate again).
    """
    from ..sky.apparent import Site, Weather
    from ..sky.problem import FRAMES, attitude_key

    src = cal.source
    att = cal.extra.get("attitudes")
    if cal.kind == "lab" or not att:
        raise InputError(f"{src}: a {cal.kind} calibration has no attitude on the sky, "
                         "so no image to give a FITS WCS; --to fits-sip needs a night-sky "
                         "calibration (starcal calibrate-sky)")
    if not (isinstance(att, list) and all(isinstance(a, dict) for a in att)):
        raise InputError(f"{src}: \"attitudes\" must be a list of objects")
    names = [str(a.get("image")) for a in att]
    shown = ", ".join(names[:8]) + (f", ... ({len(names)} images)" if len(names) > 8 else "")
    if image is None:
        if len(att) != 1:
            raise InputError(f"{src}: --to fits-sip needs --image NAME: the calibration "
                             f"has {len(att)} images ({shown})")
        k = 0
    elif image in names:
        k = names.index(image)
    else:
        raise InputError(f"--image {image!r}: no such image in {src}; its images are "
                         f"{shown}")
    name, a = names[k], att[k]
    ap = cal.extra.get("apparent_place")
    if ap is None:
        ap = {}
    elif not isinstance(ap, dict):
        raise InputError(f"{src}: \"apparent_place\" must be an object")
    frame = ap.get("attitude_frame") or "icrs"
    if frame not in FRAMES:
        raise InputError(f"{src}: apparent_place.attitude_frame {frame!r} is not one of "
                         f"{', '.join(FRAMES)}")
    key = attitude_key(frame)
    where = f"{src}: attitudes[{k}].{key} (image {name!r})"
    if key not in a:
        other = "R_frame_to_sensor" if frame == "icrs" else "R_sky_to_sensor"
        hint = (f" (it gives {other}: is the apparent_place block missing or changed?)"
                if other in a else "")
        raise InputError(f"{where} is missing: the attitudes' frame is {frame!r}{hint}")
    try:
        R = np.array(a[key], dtype=float)
        ok = (R.shape == (3, 3) and np.isfinite(R).all()
              and np.abs(R @ R.T - np.eye(3)).max() < 1e-6 and np.linalg.det(R) > 0)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InputError(f"{where} must be a 3 x 3 rotation matrix")
    out: dict[str, Any] = {"name": name, "index": k, "R": R, "frame": frame}
    if frame != "icrs":
        out["time_utc"] = _image_time(src, k, name, a, ap, frame)
        applied = ap.get("applied")
        out["applied"] = tuple(str(e) for e in applied if e != "refraction"
                               or ap.get("refraction") != "fit") \
            if isinstance(applied, list) else ()
    if frame == "enu":
        try:
            out["site"] = Site(**_floats(ap.get("site"), ("lat_deg", "lon_deg", "height_m")))
            w = Weather(**_floats(ap.get("weather"), ("pressure_hpa", "temperature_c",
                                                      "relative_humidity", "wavelength_um")))
        except (InputError, TypeError) as e:
            raise InputError(f"{src}: apparent_place.site and .weather must give the site "
                             "(lat_deg, lon_deg, height_m) and weather (pressure_hpa, "
                             "temperature_c, relative_humidity, wavelength_um) of the "
                             f"East-North-Up attitudes ({str(e).split(': ')[-1]})") from None
        out["weather"] = w
    if ap.get("refraction") == "fit":
        out["refraction"] = _fitted_refraction(src, ap)
    return SkyImage(**out)


def _floats(d: Any, keys: tuple[str, ...]) -> dict[str, float]:
    # The numbers of an object, or TypeError naming what is amiss.
    if not isinstance(d, dict):
        raise TypeError(f"got {type(d).__name__}")
    vals = {k: d.get(k) for k in keys}
    bad = [k for k, v in vals.items()
           if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)]
    if bad:
        raise TypeError(f"{', '.join(bad)} not a number")
    return {k: float(v) for k, v in vals.items()}


def _image_time(src: str, k: int, name: str, a: dict, ap: dict, frame: str) -> str:
    # The image's time: its attitude's time_utc, or the one time of all images.
    from .matches_csv import parse_time_utc

    t = a.get("time_utc")
    if t is None:
        times = ap.get("times")
        if isinstance(times, dict) and times.get("first") is not None \
                and times.get("first") == times.get("last"):
            t = times["first"]
        else:
            what = ("observed East-North-Up" if frame == "enu" else "geocentric apparent")
            raise InputError(f"{src}: attitudes[{k}] (image {name!r}) has no time_utc, and its "
                             f"attitude maps the {what} frame at the image's time to the sensor, "
                             "so a FITS WCS (ICRS) needs that time; the file was written before "
                             "starcal stored each image's time: run starcal calibrate-sky again "
                             "to rewrite it")
    if not isinstance(t, str):
        raise InputError(f"{src}: attitudes[{k}].time_utc (image {name!r}) must be a string "
                         f"(ISO 8601 UTC), got {t!r}")
    return parse_time_utc(t, f"{src}: attitudes[{k}] (image {name!r})")


def _fitted_refraction(src: str, ap: dict) -> "Refraction":
    # The fitted refraction of apparent_place: R and the one zenith of all images.
    from ..sky.refraction import Refraction

    zen = ap.get("zenith")
    try:
        r = _floats(ap, ("refraction_constant_arcsec",))["refraction_constant_arcsec"]
        if not (isinstance(zen, list) and len(zen) >= 1):
            raise TypeError("no zenith")
        z = _floats(zen[0], ("ra_deg", "dec_deg"))
    except TypeError as e:
        raise InputError(f"{src}: apparent_place says the refraction was fitted, so it must "
                         "give refraction_constant_arcsec and a zenith (ra_deg, dec_deg) "
                         f"({e})") from None
    if len(zen) != 1:
        raise InputError(f"{src}: apparent_place has {len(zen)} fitted zeniths, and the file "
                         "does not say which image belongs to which; --to fits-sip can undo "
                         "the refraction of one zenith only")
    return Refraction(r / ARCSEC_PER_RAD, [[math.radians(z["ra_deg"]),
                                                math.radians(z["dec_deg"])]],
                      [0], free=False)


def export_text(cal: "Calibration", target: str) -> tuple[str, str]:
    """The JSON text of the ``opencv`` or ``tetra3`` export, and a line saying what it is.

    Parameters
    ----------
    cal : Calibration
    target : {"opencv", "tetra3"}

    Returns
    -------
    text : str
    note : str
        For the user: the numbers and, for tetra3, the worst approximation error.
    """
    res = cal.sensor.resolution_px
    check_exportable(cal, target)
    if cal.camera_model != "brown":
        return _model_export(cal, target)
    intr = cal.intrinsics()
    if target == "opencv":
        cv = opencv_camera(intr, res)
        d = {"camera_matrix": cv["camera_matrix"].tolist(),
             "dist_coeffs": cv["dist_coeffs"].tolist(), "image_size": cv["image_size"],
             "model": "OpenCV pinhole with distortion [k1, k2, p1, p2, k3] "
                      "(cv2.projectPoints with rvec = tvec = 0 of sensor-frame directions; "
                      "pixel (0, 0) the centre of the top-left pixel); exact for starcal's "
                      "model", "source": cal.source}
        K = cv["camera_matrix"]
        note = (f"OpenCV camera (exact): fx {K[0, 0]:.6g}, fy {K[1, 1]:.6g}, cx {K[0, 2]:.6g}, "
                f"cy {K[1, 2]:.6g} px; dist_coeffs [k1, k2, p1, p2, k3] = "
                f"[{', '.join(f'{v:.6g}' for v in cv['dist_coeffs'])}]")
    elif target == "tetra3":
        try:
            t = tetra3_equivalent(intr, res)
        except ValueError as e:
            raise InputError(f"{cal.source}: {e}") from None
        check_tetra3_error(cal, intr, res, t)
        d = {"fov_deg": t["fov_deg"], "distortion": t["k"], "image_size": list(res),
             "max_error_px": t["max_error_px"], "rms_error_px": t["rms_error_px"],
             "rotation_arcsec": t["rotation_arcsec"],
             "model": "tetra3 / cedar-solve: pinhole of horizontal field fov_deg centred on "
                      "the image, r_u = r_d (1 - k r_d^2) / (1 - k) with radii in units of "
                      "width/2; solve_from_centroids(centroids_yx, (height, width), "
                      "fov_estimate=fov_deg, distortion=distortion).  max_error_px: the worst "
                      "|tetra3 pixel - starcal pixel| over the detector (65 x 49 grid, edge to "
                      "edge) after the small rotation rotation_arcsec that tetra3's attitude "
                      "absorbs", "source": cal.source}
        note = (f"tetra3 / cedar-solve: fov_estimate {t['fov_deg']:.6f} deg, distortion "
                f"{t['k']:+.6g}; worst approximation error over the detector "
                f"{t['max_error_px']:.3g} px (RMS {t['rms_error_px']:.3g} px)")
    else:
        raise InputError(f"unknown export target {target!r}; expected one of "
                         f"{', '.join(TARGETS)}")
    if cal.fit.get("temperature_c") is not None:  # a thermal calibration used at T
        d["temperature_c"] = cal.fit["temperature_c"]
    return json.dumps(d, indent=2, allow_nan=False) + "\n", note


def tetra3_tolerance(cal: "Calibration") -> tuple[float, str] | None:
    """The largest worst error (px) a tetra3 export of ``cal`` may make, and the ``fit`` key it
    comes from (:data:`TETRA3_TOLERANCE_KEYS`); None where the file gives neither."""
    for key in TETRA3_TOLERANCE_KEYS:
        v = cal.fit.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
                and v > 0:
            return float(v), key
    return None


def check_tetra3_error(cal: "Calibration", intrinsics: Sequence[float],
                       resolution: tuple[int, int], t: Mapping[str, Any]) -> None:
    """An :class:`InputError` where tetra3's nearest camera ``t`` (:func:`tetra3_equivalent`)
    errs somewhere on the detector by more than :func:`tetra3_tolerance`: the export would
    pass as the calibration while it misplaces stars by more than their noise.

    tetra3 centres its pinhole and its one radial term on the image, so the message gives the
    principal point's distance from the centre and the worst error the same lens would have
    with its principal point there (the paper's lab sensor: 10.6 px at (988, 996), 680 px from
    the centre; 0.40 px centred, still beyond its 0.036 px noise: its tangential terms).
    """
    tol = tetra3_tolerance(cal)
    if tol is None or t["max_error_px"] <= tol[0]:
        return
    p = _named(intrinsics)
    w, h = resolution
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    centred = tetra3_equivalent(
        [cx if n == "u0" else cy if n == "v0" else p[n] for n in INTRINSIC], resolution)
    raise InputError(
        f"{cal.source}: tetra3's camera cannot hold this calibration: its nearest tetra3 model "
        f"misplaces stars by up to {t['max_error_px']:.3g} px (RMS {t['rms_error_px']:.3g} px) "
        f"over the detector, above the calibration's own noise ({tol[1]} {tol[0]:.3g} px); "
        "tetra3 centres its pinhole and one radial distortion term on the image, while this "
        f"principal point ({p['u0']:.1f}, {p['v0']:.1f}) px lies "
        f"{math.hypot(p['u0'] - cx, p['v0'] - cy):.0f} px from the centre (centred, the worst "
        f"error would be {centred['max_error_px']:.3g} px); --to opencv is exact (for a night-sky "
        "camera, a calibration with --model q1 is tetra3's own lens)")


def check_exportable(cal: "Calibration", target: str) -> None:
    """An :class:`InputError` where the calibration's camera model has no exact form in
    ``target`` (its record's ``exports``)."""
    from ..model.cameras import get_camera_model

    model = get_camera_model(cal.camera_model)
    c = cal.correction
    if c is not None and c.s_curve is not None:
        raise InputError(f"{cal.source}: its correction has an S-curve of the centroids "
                         f"(A sin(2 pi phi) per axis), which no {target} form holds (a "
                         "sub-pixel error of the centroids, not of the optics); calibrate with "
                         "--correction spline or none to export")
    if c is not None and target != "fits-sip":
        raise InputError(f"{cal.source}: {target}'s camera has no correction surface for its "
                         "spline correction; --to fits-sip holds it as a sampled fit (its error "
                         "stated), or calibrate with --correction none")
    if target in TARGETS and target not in model.exports:
        why = (" (a TAN projection cannot hold its field)" if target == "fits-sip" else "")
        raise InputError(f"{cal.source}: a {model.name} calibration has no {target} form"
                         f"{why}; it exports to {', '.join(model.exports) or 'nothing yet'}")


def _model_export(cal: "Calibration", target: str) -> tuple[str, str]:
    # The OpenCV forms of the other camera models: exact, as opencv_camera is for Brown.
    model, theta = cal.camera()
    p = dict(zip(model.names, (float(v) for v in theta)))
    f, res = p["f"], cal.sensor.resolution_px
    K = [[f, 0.0, p["u0"]], [0.0, f, p["v0"]], [0.0, 0.0, 1.0]]
    if model.name == "kannala-brandt":
        D = [p["k1"], p["k2"], p["k3"], p["k4"]]
        d = {"camera_matrix": K, "dist_coeffs": D, "image_size": list(res),
             "model": "OpenCV fisheye (cv2.fisheye.projectPoints with rvec = tvec = 0 of "
                      "sensor-frame directions, K = camera_matrix, D = dist_coeffs; pixel "
                      "(0, 0) the centre of the top-left pixel); exact for starcal's "
                      "kannala-brandt model within 90 deg of the axis (OpenCV's θ = atan(r) "
                      "stops there)", "source": cal.source}
        note = (f"OpenCV fisheye (exact within 90 deg): f {f:.6g}, cx {p['u0']:.6g}, "
                f"cy {p['v0']:.6g} px; D [k1, k2, k3, k4] = [{', '.join(f'{v:.6g}' for v in D)}]")
    else:  # brown3: k1 = q1 f², k2 = q2 f⁴, k3 = q3 f⁶; OpenCV's P1, P2 are our p2, p1 (× f)
        dist = [p["q1"] * f**2, p["q2"] * f**4, p["p2"] * f, p["p1"] * f, p["q3"] * f**6]
        d = {"camera_matrix": K, "dist_coeffs": dist, "image_size": list(res),
             "model": "OpenCV pinhole with distortion [k1, k2, p1, p2, k3] "
                      "(cv2.projectPoints with rvec = tvec = 0 of sensor-frame directions; "
                      "pixel (0, 0) the centre of the top-left pixel); exact for starcal's "
                      f"{model.name} model", "source": cal.source}
        note = (f"OpenCV camera (exact): f {f:.6g}, cx {p['u0']:.6g}, cy {p['v0']:.6g} px; "
                f"dist_coeffs [k1, k2, p1, p2, k3] = [{', '.join(f'{v:.6g}' for v in dist)}]")
    if cal.fit.get("temperature_c") is not None:  # a thermal calibration used at T
        d["temperature_c"] = cal.fit["temperature_c"]
    return json.dumps(d, indent=2, allow_nan=False) + "\n", note


def fits_sip_bytes(cal: "Calibration", image: str | None = None, *,
                   max_error_px: float = SIP_MAX_ERROR_PX) -> tuple[bytes, str]:
    """The FITS file (a header without data, like astrometry.net's ``.wcs``) of one image.

    Pixels to ICRS: closed-form for an attitude on the ICRS without corrections, otherwise
    fitted to samples with the corrections undone (:class:`SkyImage`, :func:`tan_sip_header`).

    Parameters
    ----------
    cal : Calibration
        A night-sky calibration.
    image : str, optional
        The image's name (see :func:`sky_image`).
    max_error_px : float
        Tolerance of the forward SIP fit (and of the reverse one, where fitted) over the
        detector, px.

    Returns
    -------
    data : bytes
    note : str
        One line: the image, CRVAL, the corrections undone, the SIP orders and their errors.

    Raises
    ------
    InputError
        See :func:`sky_image`; a distortion SIP cannot follow.
    """
    from astropy.io import fits

    check_exportable(cal, "fits-sip")
    img = sky_image(cal, image)
    name = img.name
    surface = cal.correction is not None
    if surface:
        # A correction surface: pixel -> ICRS sampled through the calibration (the surface
        # included) and fitted, to within the calibration's own noise where 0.005 px is out
        # of reach of SIP's polynomials (the error is stated).
        tol = tetra3_tolerance(cal)
        max_error_px = max(max_error_px, tol[0] if tol else max_error_px)
    try:
        hdr, info = tan_sip_header(cal.intrinsics(), img.R, cal.sensor.resolution_px,
                                   max_error_px=max_error_px,
                                   to_icrs=(img.to_icrs if img.corrected else
                                            (lambda s: s) if surface else None),
                                   unproject=cal.unproject if surface else None)
    except ValueError as e:
        if surface and "no SIP order" in str(e):
            raise InputError(f"{cal.source}: image {name}: the correction surface is beyond "
                             f"SIP's polynomials: {str(e).split(': pixel')[0]}; calibrate with "
                             "--correction none to export, or use starcal's own "
                             "Calibration") from None
        raise InputError(f"{cal.source}: image {name}: {e}") from None
    header = fits.Header()
    for k, v in hdr.items():
        header[k] = v
    header.add_history(f"starcal export --to fits-sip of {cal.source}, image {name}")
    header.add_comment("pixel (1, 1) is the centre of the first pixel (starcal's (0, 0))")
    if img.corrected:
        header.add_comment(f"pixel -> ICRS, {img.undone()}; CD and SIP fitted to "
                           f"{info['n_samples']} pixels over the detector")
    if surface:
        header.add_comment(f"with starcal's correction surface: CD and SIP fitted to "
                           f"{info['n_samples']} pixels, forward error "
                           f"{info['sip_max_error_px']:.3g} px")
    buf = io.BytesIO()
    fits.PrimaryHDU(header=header).writeto(buf)
    head = (f"FITS TAN-SIP WCS of image {name}: boresight RA {hdr['CRVAL1']:.6f}, Dec "
            f"{hdr['CRVAL2']:.6f} deg")
    if surface:
        note = (f"{head}; the correction surface included: CD and SIP fitted to "
                f"{info['n_samples']} pixels over the detector: forward A/B order "
                f"{info['sip_order']} within {info['sip_max_error_px']:.2g} px, reverse AP/BP "
                f"order {info['ap_order']} within {info['ap_max_error_px']:.2g} px (a sampled "
                "fit, not exact)")
    elif not img.corrected and info["sip_order"] == 0:
        # A pinhole: nothing for SIP to hold ("SIP order 0" read as a failure).
        note = (f"{head.replace('TAN-SIP', 'TAN', 1)}; no distortion: a plain TAN header "
                f"(the pinhole model, exact over the detector within "
                f"{info['sip_max_error_px']:.2g} px)")
    elif not img.corrected:
        note = (f"{head}; SIP order {info['sip_order']} (forward A/B within "
                f"{info['sip_max_error_px']:.2g} px over the detector; reverse AP/BP exact, "
                f"order {info['ap_order']})")
    else:
        note = (f"{head} (ICRS, the principal point's ray); {img.undone()}; CD and SIP fitted "
                f"to {info['n_samples']} pixels over the detector: forward A/B order "
                f"{info['sip_order']} within {info['sip_max_error_px']:.2g} px, reverse AP/BP "
                f"order {info['ap_order']} within {info['ap_max_error_px']:.2g} px")
        notes = img.notes()
        if notes:
            note += "; " + "; ".join(notes)
    return buf.getvalue(), note


__all__ = ["SIP_CHECK_GRID", "SIP_FIT_GRID", "SIP_MAX_ERROR_PX", "SIP_MAX_ORDER", "SkyImage",
           "TARGETS", "TETRA3_TOLERANCE_KEYS", "check_tetra3_error", "eval_sip", "export_text", "fits_sip_bytes", "forward_sip",
           "opencv_camera", "reverse_sip", "sky_image", "tan_sip_header", "tetra3_equivalent",
           "tetra3_project", "tetra3_tolerance", "tetra3_undistort"]
