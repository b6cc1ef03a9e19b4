"""Pointing uncertainty: how well a calibration knows the direction of a star seen at a pixel.

A star imaged at pixel (x, y) is seen in the direction ``d(x, y; θ) = unproject(x, y; θ)``
(unit vector, sensor frame; :func:`starcal.model.camera.unproject`), θ the intrinsics.  An
error δθ of the calibrated intrinsics turns that direction by ``δd = G δθ`` (delta method);
at a fixed pixel ``p(d; θ) = (x, y)`` stays put, so

    0 = A δd + B δθ   =>   G = −A⁺ B,   A⁺ = Aᵀ (A Aᵀ)⁻¹,

with ``A = ∂p/∂V`` (2 x 3) and ``B = ∂p/∂θ`` (2 x P) from
:func:`starcal.model.camera.project_with_jacobian`.  The projection is homogeneous of degree 0
in ``V`` (``A d = 0``), so the columns of ``G`` are perpendicular to ``d``: ``|δd|`` is the
angle between the true and the calibrated direction.  With ``C`` the covariance of the
intrinsics:

- **absolute**: ``σ_abs² = tr(G C Gᵀ)``, the 1σ angle (rad) in the sensor frame;
- **relative**: the errors minus the single small rotation ``ω × d`` that best aligns the
  calibrated with the true directions, least squares uniformly over the whole detector:
  ``G' = G − H (Σ_a H_aᵀ H_a)⁻¹ Σ_a H_aᵀ G_a`` with ``H = −[d]×`` and ``σ_rel² = tr(G' C G'ᵀ)``.
  This is the geometry between stars that an attitude solution uses; the rotation removed is
  an alignment (boresight) error of the sensor.  The alignment points ``a`` are the cell
  centres of a :data:`ALIGNMENT_CELLS`-a-side partition of the detector
  (:func:`alignment_points`: the midpoint rule of the area average), not the nodes of the
  output grid: nodes on the edges over-weight the edges, and changed the relative map by 10 %
  (17 x 17) to 40 % (5 x 5) in the research prototype.

``C`` is the **marginal** covariance of the intrinsics: their rows and columns of the fit's
covariance.  A lab fit also estimates the installation angles φ, which do not enter
pixel -> direction but are strongly correlated with u0, v0 (a tilt shifts the image like a moved
principal point); leaving them out of the covariance marginalises over them, which is right
(holding them fixed, conditioning, would understate the absolute figure by orders of
magnitude).  A sky fit's covariance is the intrinsics' block already.

Units: the intrinsics in the units of the calibration (mm-based for the lab, pixel units with
``Dx = Dy = 1`` on the sky) and the covariance in the same; angles in rad inside, arcsec where
a name says so.  Pure functions on numpy arrays (no matplotlib, no files).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..metrics import ARCSEC_PER_RAD, angles_between
from ..model import camera
from ..model.cameras import CAMERA_MODELS
from ..model.parameters import INTRINSIC, Parameters
from ..model.rotations import kabsch
from ..model.rotations import skew

Array = NDArray[np.float64]

#: Grid nodes of the stored map along the detector's longer side (17 x 17 on 1024 x 1024,
#: 17 x 13 on 1024 x 768): bicubic interpolation of it is within 0.04 % (absolute) and 0.3 %
#: (relative) of the map at any pixel, bilinear within 3.4 / 4.7 % (research measurement).
GRID_NODES = 17
#: Cells of the alignment partition along the detector's longer side (the relative map moves
#: by less than 1 % from 32 to 128 cells).
ALIGNMENT_CELLS = 32
#: How the relative map aligns, as the calibration JSON records it.
ALIGNMENT_TEXT = (f"the single rotation that best aligns the calibrated with the true directions, "
                  f"least squares over the cell centres of a {ALIGNMENT_CELLS}-cell-a-side "
                  "partition of the whole detector")


def _cells(resolution: tuple[int, int], n_long: int) -> tuple[int, int]:
    w, h = resolution
    if w >= h:
        return n_long, max(2, round(n_long * h / w))
    return max(2, round(n_long * w / h)), n_long


def map_grid(resolution: tuple[int, int], n_long: int = GRID_NODES) -> tuple[Array, Array]:
    """The nodes of the stored map: first to last pixel centre, about square spacing.

    Parameters
    ----------
    resolution : (int, int)
        Detector (width, height), px.
    n_long : int
        Nodes along the longer side (at least 2).

    Returns
    -------
    x_px : ndarray, shape (nx,)
    y_px : ndarray, shape (ny,)
        Columns and rows, px ((0, 0) is the centre of the top-left pixel).
    """
    w, h = resolution
    n_long = max(2, int(n_long))
    if w >= h:
        nx, ny = n_long, max(2, 1 + round((n_long - 1) * (h - 1) / (w - 1)))
    else:
        nx, ny = max(2, 1 + round((n_long - 1) * (w - 1) / (h - 1))), n_long
    return np.linspace(0.0, w - 1.0, nx), np.linspace(0.0, h - 1.0, ny)


def alignment_points(resolution: tuple[int, int],
                     n_long: int = ALIGNMENT_CELLS) -> tuple[Array, Array]:
    """Cell centres of an about square-celled partition of the whole detector, flattened.

    The detector's area runs from −0.5 to w − 0.5 px; the centres are the midpoint rule of its
    uniform area average, over which the relative map's rotation is fitted.

    Parameters
    ----------
    resolution : (int, int)
        Detector (width, height), px.
    n_long : int
        Cells along the longer side.

    Returns
    -------
    x, y : ndarray, shape (K,)
        px.
    """
    w, h = resolution
    nx, ny = _cells(resolution, n_long)
    xs = -0.5 + (np.arange(nx) + 0.5) * w / nx
    ys = -0.5 + (np.arange(ny) + 0.5) * h / ny
    X, Y = np.meshgrid(xs, ys)
    return X.ravel(), Y.ravel()


def intrinsic_columns(names: Sequence[str]) -> tuple[list[int], tuple[str, ...]]:
    """Which of ``names`` are intrinsics (:data:`~starcal.model.parameters.INTRINSIC`).

    Returns
    -------
    index : list of int
        Positions in ``names`` of the intrinsics.
    kept : tuple of str
        Their names, in the order of ``names``.
    """
    idx = [i for i, n in enumerate(names) if n in _CAMERA_NAMES]
    return idx, tuple(names[i] for i in idx)


def marginal_covariance(covariance: ArrayLike, names: Sequence[str]) -> tuple[Array,
                                                                               tuple[str, ...]]:
    """The intrinsics' rows and columns of a covariance (the marginal covariance).

    Parameters
    ----------
    covariance : array_like, shape (P, P)
        Over the free parameters ``names`` (intrinsics, installation or beam angles).
    names : sequence of str, length P

    Returns
    -------
    C : ndarray, shape (K, K)
    kept : tuple of str, length K
        The intrinsics, in the order of ``names``.
    """
    C = np.asarray(covariance, dtype=float)
    if C.shape != (len(names), len(names)):
        raise ValueError(f"covariance of shape {C.shape} for {len(names)} names")
    idx, kept = intrinsic_columns(names)
    return C[np.ix_(idx, idx)], kept


#: The names of camera parameters: the lab's intrinsics and every registered model's.
_CAMERA_NAMES = frozenset(INTRINSIC).union(*(m.names for m in CAMERA_MODELS.values()))


def direction_jacobian(x: ArrayLike, y: ArrayLike, intrinsics,
                       names: Sequence[str]) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Unit directions of pixels and their derivatives by the intrinsics at a fixed pixel.

    Parameters
    ----------
    x, y : array_like, shape (M,)
        Pixels, px.
    intrinsics : sequence of float, length 9, or Parameters
        ``f, u0, v0, q1, q2, p1, p2, Dx, Dy`` (:data:`~starcal.model.parameters.INTRINSIC`
        order; units of the calibration) of Brown, or any camera model's
        :class:`~starcal.model.parameters.Parameters` (pixel units).
    names : sequence of str, length P
        The intrinsics to differentiate by.

    Returns
    -------
    V : ndarray, shape (M, 3)
        Unit sensor-frame directions.
    G : ndarray, shape (M, 3, P)
        ``∂V/∂θ`` at fixed pixel (rad per unit of each parameter); each column ⟂ ``V``.
    ok : ndarray of bool, shape (M,)
        Where the undistortion converged (elsewhere ``V`` and ``G`` are NaN).
    """
    V, A, B, ok = _projection_jacobians(x, y, intrinsics, names)
    if B.shape[-1] == 0:
        return V, np.zeros((len(V), 3, 0)), ok
    G = -pixel_inverse(A) @ B
    G[~ok] = np.nan
    return V, G, ok


def pixel_inverse(A: Array) -> Array:
    """``A⁺ = Aᵀ (A Aᵀ)⁻¹`` (M, 3, 2) of ``A = ∂p/∂V`` (M, 2, 3): the direction's change
    ``δV = A⁺ δp`` (⟂ V, rad per px) of a change ``δp`` of the pixel, at fixed intrinsics."""
    At = np.swapaxes(A, -1, -2)
    return At @ np.linalg.inv(A @ At)


def pixel_direction_jacobian(x: ArrayLike, y: ArrayLike, intrinsics
                             ) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Unit directions (M, 3) of pixels (M,) and ``∂V/∂(x, y)`` (M, 3, 2), rad per px, at
    fixed intrinsics (as :func:`direction_jacobian`; NaN where the undistortion fails)."""
    V, A, _, ok = _projection_jacobians(x, y, intrinsics, ())
    Gp = pixel_inverse(A)
    Gp[~ok] = np.nan
    return V, Gp, ok


def _projection_jacobians(x, y, intrinsics, names):
    # Directions V of pixels and the projection's ∂p/∂V (M, 2, 3), ∂p/∂θ (M, 2, P) there.
    x = np.atleast_1d(np.asarray(x, dtype=float)).ravel()
    y = np.atleast_1d(np.asarray(y, dtype=float)).ravel()
    if isinstance(intrinsics, Parameters):
        if intrinsics.camera_model != "brown":
            model, theta = intrinsics.camera()
            V, ok = model.unproject(np.column_stack([x, y]), theta)
            V = np.where(ok[:, None], V, np.nan)
            _, A, D = model.project_with_jacobian(np.where(ok[:, None], V, [0.0, 0.0, 1.0]),
                                                  theta)
            return V, A, D[..., [model.names.index(n) for n in names]], ok
        intrinsics = intrinsics.intrinsics()
    vals = [float(v) for v in intrinsics]
    un = camera.unproject(x, y, *vals)
    ok = np.asarray(un.converged, dtype=bool)
    V = np.where(ok[:, None], un.V, np.nan)
    pr = camera.project_with_jacobian(np.where(ok[:, None], V, [0.0, 0.0, 1.0]), *vals)
    return V, pr.d_dV, pr.d_dintrinsics[..., [INTRINSIC.index(n) for n in names]], ok


def remove_rotation(V: ArrayLike, G: ArrayLike, V_align: ArrayLike,
                    G_align: ArrayLike) -> Array:
    """Take the best-fitting rotation out of linearised direction errors.

    For every δθ, ``G' δθ`` is ``G δθ`` minus ``ω × V``, ``ω`` minimising
    ``Σ_a |G_a δθ − ω × V_a|²`` over the alignment points (equal weights).

    Parameters
    ----------
    V : array_like, shape (M, 3)
        Unit directions of the points to evaluate.
    G : array_like, shape (M, 3, P)
        Their direction derivatives (:func:`direction_jacobian`).
    V_align, G_align : array_like, shapes (K, 3) and (K, 3, P)
        The alignment points' (:func:`alignment_points`).

    Returns
    -------
    ndarray, shape (M, 3, P)
    """
    V = np.asarray(V, dtype=float)
    G = np.asarray(G, dtype=float)
    Va = np.asarray(V_align, dtype=float)
    Ga = np.asarray(G_align, dtype=float)
    Ha = -skew(Va)  # ω × V = −[V]× ω
    Hat = np.swapaxes(Ha, -1, -2)
    HtH = np.einsum("mij,mjk->ik", Hat, Ha)
    HtG = np.einsum("mij,mjp->ip", Hat, Ga)
    omega = np.linalg.solve(HtH, HtG)  # (3, P)
    return G + skew(V) @ omega


def angle_sigma(G: ArrayLike, C: ArrayLike) -> Array:
    """``sqrt(tr(G C Gᵀ))`` per point: the 1σ angle (rad) of ``G δθ`` for δθ ~ (0, C).

    Parameters
    ----------
    G : array_like, shape (..., 3, P)
    C : array_like, shape (P, P)

    Returns
    -------
    ndarray, shape (...)
        ``inf`` where ``C`` is not finite on a column ``G`` uses (an undetermined parameter).
    """
    G = np.asarray(G, dtype=float)
    C = np.asarray(C, dtype=float)
    if C.size and not np.isfinite(C).all():
        return np.full(G.shape[:-2], np.inf)
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.maximum(np.einsum("...ip,pq,...iq->...", G, C, G), 0.0))


def operators(x: ArrayLike, y: ArrayLike, intrinsics: Sequence[float], names: Sequence[str],
              resolution: tuple[int, int], n_align: int = ALIGNMENT_CELLS
              ) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Absolute and rotation-free direction derivatives at pixels.

    Parameters
    ----------
    x, y : array_like, shape (M,)
        Evaluation pixels, px.
    intrinsics, names
        As :func:`direction_jacobian`.
    resolution : (int, int)
        Detector (width, height), px, for the alignment points.
    n_align : int
        Alignment cells along the longer side.

    Returns
    -------
    G, G_rel : ndarray, shape (M, 3, P)
    ok : ndarray of bool, shape (M,)
        Where the undistortion converged.

    Raises
    ------
    ValueError
        The undistortion fails at an alignment point (the model is not invertible over its
        own detector).
    """
    V, G, ok = direction_jacobian(x, y, intrinsics, names)
    Va, Ga, ok_a = direction_jacobian(*alignment_points(resolution, n_align), intrinsics, names)
    if not ok_a.all():
        if not (_sees_a_circle(intrinsics) and ok_a.sum() >= 3):
            raise ValueError("the distortion model cannot be inverted over the whole detector")
        Va, Ga = Va[ok_a], Ga[ok_a]  # an all-sky image: aligned over its circle
    return G, remove_rotation(V, G, Va, Ga), ok


def _sees_a_circle(intrinsics) -> bool:
    # A fisheye (a model past 90° off the axis) may image the sky in a circle inside the
    # detector: its corners have no direction, and the maps are NaN there.
    if not isinstance(intrinsics, Parameters) or intrinsics.camera_model == "brown":
        return False
    return intrinsics.camera()[0].max_field_rad > math.pi / 2


def correction_operators(x: ArrayLike, y: ArrayLike, intrinsics, correction,
                         resolution: tuple[int, int], n_align: int = ALIGNMENT_CELLS
                         ) -> tuple[Array, Array, NDArray[np.bool_]]:
    """The correction's own uncertainty carried to direction: absolute and rotation-free.

    The ideal pixel of a measured pixel ``m`` moves by ``δp = D(m) δc`` with the correction's
    coefficients (:meth:`~starcal.model.correction.Correction.coefficient_jacobian`: the
    surface's basis row ``B(p)`` for x and y and the S-curve's columns); its direction by
    ``∂V/∂p δp`` (:func:`pixel_direction_jacobian`, the camera model's at the ideal pixel).
    With ``δc = F z``, ``z ~ (0, I)`` (``F`` the correction's ``covariance_factor``) the
    operators act on ``z``: :func:`angle_sigma` with ``C = I`` is the 1σ angle, the
    pixel displacement's covariance ``D F Fᵀ Dᵀ`` (2 x 2) carried to direction.  The relative
    operator takes out the best single rotation over the alignment points as the camera's.

    Parameters
    ----------
    x, y : array_like, shape (M,)
        Measured pixels, px.
    intrinsics
        As :func:`direction_jacobian`.
    correction : Correction
        With a ``covariance_factor`` (K, r).
    resolution : (int, int)
    n_align : int

    Returns
    -------
    G, G_rel : ndarray, shape (M, 3, r)
        rad per unit of ``z``.
    ok : ndarray of bool, shape (M,)

    Raises
    ------
    ValueError
        The correction has no covariance; the undistortion fails at an alignment point.
    """
    F = correction.covariance_factor
    if F is None:
        raise ValueError("the correction's coefficient covariance is not known")

    def at(m):
        p = correction.inverse(m)
        V, Gp, ok = pixel_direction_jacobian(p[:, 0], p[:, 1], intrinsics)
        return V, Gp @ (correction.coefficient_jacobian(m) @ F), ok

    m = np.column_stack([np.atleast_1d(np.asarray(x, dtype=float)).ravel(),
                         np.atleast_1d(np.asarray(y, dtype=float)).ravel()])
    V, G, ok = at(m)
    Va, Ga, ok_a = at(np.column_stack(alignment_points(resolution, n_align)))
    if not ok_a.all():
        if not (_sees_a_circle(intrinsics) and ok_a.sum() >= 3):
            raise ValueError("the distortion model cannot be inverted over the whole detector")
        Va, Ga = Va[ok_a], Ga[ok_a]
    return G, remove_rotation(V, G, Va, Ga), ok


def _sigmas(x, y, intrinsics, C, kept, resolution, n_align, correction):
    # The 1σ angles (rad), absolute and relative, at measured pixels (M,), and where they are
    # defined: the camera's at the ideal pixel, where it acts, and the correction's own on top.
    # The two add in variance: the surface is fitted orthogonal over the data to the camera's
    # Jacobian, so its coefficients are uncorrelated with the camera's parameters to first
    # order.  A correction without a covariance adds nothing (the caller says so).
    xi, yi = x, y
    if correction is not None:
        p = correction.inverse(np.column_stack([x, y]))
        xi, yi = p[:, 0], p[:, 1]
    G, Gr, ok = operators(xi, yi, intrinsics, kept, resolution, n_align)
    a, r = angle_sigma(G, C), angle_sigma(Gr, C)
    if correction is not None and correction.covariance_factor is not None:
        Gc, Gcr, ok_c = correction_operators(x, y, intrinsics, correction, resolution, n_align)
        eye = np.eye(Gc.shape[-1])
        a = np.hypot(a, angle_sigma(Gc, eye))
        r = np.hypot(r, angle_sigma(Gcr, eye))
        ok = ok & ok_c
    return a, r, ok


def correction_note(correction) -> str:
    """What a pointing figure says of a correction: ``""`` (none), ``"included"`` or why
    not."""
    if correction is None:
        return ""
    if correction.covariance_factor is None:
        return ("not included: the file holds no covariance of the correction's coefficients "
                "(written before it was kept), so its own uncertainty is unknown")
    return "included"


def pointing_sigma(x: ArrayLike, y: ArrayLike, intrinsics: Sequence[float],
                   covariance: ArrayLike, names: Sequence[str], resolution: tuple[int, int],
                   *, relative: bool = True, n_align: int = ALIGNMENT_CELLS,
                   correction=None) -> Array:
    """The 1σ angle (arcsec) between the true and the calibrated direction at pixels.

    Parameters
    ----------
    x, y : array_like, shape (...)
        Pixels (x the column, y the row), px.
    intrinsics : sequence of float, length 9
        Calibrated ``f, u0, v0, q1, q2, p1, p2, Dx, Dy``.
    covariance : array_like, shape (P, P)
        Over the free parameters ``names``; its intrinsics' block is used (marginal).
    names : sequence of str, length P
    resolution : (int, int)
        Detector (width, height), px.
    relative : bool
        After the rotation that best aligns the directions over the detector (True), or in the
        sensor frame (False).
    n_align : int
        Alignment cells along the longer side.
    correction : Correction, optional
        On top of the camera model: ``x, y`` are measured pixels, and the correction's own
        coefficient uncertainty is added where it has a ``covariance_factor``
        (:func:`correction_operators`).

    Returns
    -------
    ndarray, shape (...)
        arcsec; NaN where the undistortion does not converge, inf where the covariance is not
        finite.
    """
    shape = np.broadcast(np.asarray(x), np.asarray(y)).shape
    xb, yb = (np.broadcast_to(np.asarray(a, dtype=float), shape).ravel() for a in (x, y))
    C, kept = marginal_covariance(covariance, names)
    a, r, ok = _sigmas(xb, yb, intrinsics, C, kept, resolution, n_align, correction)
    s = (r if relative else a) * ARCSEC_PER_RAD
    return np.where(ok, s, np.nan).reshape(shape)


@dataclass(frozen=True)
class PointingMap:
    """The pointing-uncertainty maps of a calibration on a grid over the detector.

    Attributes
    ----------
    x_px : ndarray, shape (nx,)
    y_px : ndarray, shape (ny,)
        Grid columns and rows, px.
    absolute_arcsec : ndarray, shape (ny, nx)
        1σ angle between the true and the calibrated direction, sensor frame (rows follow
        ``y_px``).
    relative_arcsec : ndarray, shape (ny, nx)
        The same after the rotation that best aligns them over the detector.
    correction : str
        Whether a correction's own uncertainty is in it (:func:`correction_note`; ``""``
        without a correction).
    """

    x_px: Array
    y_px: Array
    absolute_arcsec: Array
    relative_arcsec: Array
    correction: str = ""

    @property
    def finite(self) -> bool:
        """Whether every value is a number (not an undetermined covariance); NaN marks a node
        outside an all-sky image's circle, which has no direction."""
        return bool(not np.isinf(self.absolute_arcsec).any()
                    and not np.isinf(self.relative_arcsec).any()
                    and np.isfinite(self.relative_arcsec).any())

    def median_relative(self) -> float:
        """Median of the relative map over the grid (where it has directions), arcsec."""
        return float(np.nanmedian(self.relative_arcsec))

    def worst_relative(self) -> tuple[float, float, float]:
        """The largest relative value (arcsec) and its pixel (x, y)."""
        # inf (undetermined) is the worst; NaN (outside an all-sky circle) is no value.
        r = np.where(np.isnan(self.relative_arcsec), -np.inf, self.relative_arcsec)
        i, j = np.unravel_index(int(np.argmax(r)), r.shape)
        return float(r[i, j]), float(self.x_px[j]), float(self.y_px[i])

    def absolute_range(self) -> tuple[float, float]:
        """Smallest and largest absolute value over the grid, arcsec."""
        return float(np.nanmin(self.absolute_arcsec)), float(np.nanmax(self.absolute_arcsec))

    def summary(self) -> str:
        """One line: the median and worst relative values, the absolute range."""
        if not self.finite:
            return ("pointing uncertainty: not determined (the covariance of the intrinsics is "
                    "not finite)")
        worst, wx, wy = self.worst_relative()
        lo, hi = self.absolute_range()
        absolute = f"{lo:.4g}" if f"{lo:.4g}" == f"{hi:.4g}" else f"{lo:.4g}-{hi:.4g}"
        corr = (f"; the correction's own uncertainty {self.correction}" if self.correction
                else "")
        return (f"pointing uncertainty (1σ): between stars (relative) median "
                f"{self.median_relative():.3g} arcsec, worst {worst:.3g} arcsec at pixel "
                f"({wx:.0f}, {wy:.0f}); absolute (sensor frame) {absolute} arcsec{corr}")

    def to_json(self, digits: int = 6) -> dict[str, Any]:
        """The calibration JSON's ``pointing_uncertainty`` object: plain lists, values to
        ``digits`` significant digits, null where a value is not finite."""
        return {"x_px": _plain(self.x_px, 10), "y_px": _plain(self.y_px, 10),
                "absolute_arcsec": _plain(self.absolute_arcsec, digits),
                "relative_arcsec": _plain(self.relative_arcsec, digits),
                "alignment": ALIGNMENT_TEXT,
                **({"correction": self.correction} if self.correction else {})}


def _plain(a: ArrayLike, digits: int) -> list:
    a = np.asarray(a, dtype=float)
    if a.ndim > 1:
        return [_plain(row, digits) for row in a]
    return [float(f"{v:.{digits}g}") if math.isfinite(v) else None for v in a.tolist()]


def pointing_map(intrinsics: Sequence[float], covariance: ArrayLike, names: Sequence[str],
                 resolution: tuple[int, int], *, n_long: int = GRID_NODES,
                 n_align: int = ALIGNMENT_CELLS, correction=None) -> PointingMap:
    """Absolute and relative maps on :func:`map_grid` of the detector.

    Parameters
    ----------
    intrinsics : sequence of float, length 9
    covariance : array_like, shape (P, P)
    names : sequence of str, length P
    resolution : (int, int)
        Detector (width, height), px.
    n_long : int
        Grid nodes along the longer side.
    n_align : int
        Alignment cells along the longer side.
    correction : Correction, optional
        As :func:`pointing_sigma` (the nodes are measured pixels).

    Returns
    -------
    PointingMap

    Raises
    ------
    ValueError
        The model cannot be inverted over the detector.
    """
    xs, ys = map_grid(resolution, n_long)
    X, Y = np.meshgrid(xs, ys)
    C, kept = marginal_covariance(covariance, names)
    a, r, ok = _sigmas(X.ravel(), Y.ravel(), intrinsics, C, kept, resolution, n_align,
                       correction)
    if not ok.all() and not _sees_a_circle(intrinsics):
        raise ValueError("the distortion model cannot be inverted over the whole detector")
    a, r = a * ARCSEC_PER_RAD, r * ARCSEC_PER_RAD
    a[~ok] = r[~ok] = np.nan  # outside an all-sky image's circle: no direction
    return PointingMap(xs, ys, a.reshape(X.shape), r.reshape(X.shape),
                       correction_note(correction))


def result_map(result, n_long: int = GRID_NODES, correction=None) -> PointingMap:
    """:func:`pointing_map` of a :class:`~starcal.core.result.CalibrationResult` (lab or sky),
    with a correction on top (its own uncertainty added) where one is given."""
    p = result.parameters
    return pointing_map(p.intrinsics() if p.camera_model == "brown" else p, result.covariance,
                        result.free_names,
                        result.sensor.resolution_px, n_long=n_long, correction=correction)


@dataclass(frozen=True)
class PointingOutcome:
    """The pointing map of a result, computed once for every face that shows it, or why not.

    Attributes
    ----------
    map : PointingMap or None
        None where the model cannot be inverted over its detector (a wrecked fit: the
        diagnosis says why) or the covariance is singular.
    reason : str
        Why there is no map; empty where there is one.
    """

    map: PointingMap | None
    reason: str = ""

    def summary(self) -> str:
        """The console line: the map's :meth:`PointingMap.summary`, or why there is none."""
        if self.map is None:
            return f"pointing uncertainty: not computed ({self.reason})"
        return self.map.summary()


def result_pointing(result, n_long: int = GRID_NODES, correction=None) -> PointingOutcome:
    """:func:`result_map`, with the reason instead of the exception where there is no map."""
    try:
        return PointingOutcome(result_map(result, n_long, correction))
    except (ValueError, np.linalg.LinAlgError) as e:
        return PointingOutcome(None, str(e))


def covariance_from_file(correlation: ArrayLike, stderr: Sequence[float | None]) -> Array:
    """The covariance a calibration file implies: ``ρ_ij σ_i σ_j``.

    Parameters
    ----------
    correlation : array_like, shape (P, P)
        NaN (or None) where undefined.
    stderr : sequence of float or None, length P
        None (undetermined) counts as infinite.

    Returns
    -------
    ndarray, shape (P, P)
        Infinite where a stderr is.
    """
    sd = np.array([math.inf if s is None else float(s) for s in stderr], dtype=float)
    rho = np.array([[math.nan if v is None else float(v) for v in row]
                    for row in np.asarray(correlation, dtype=object)], dtype=float)
    rho = rho.reshape(len(sd), len(sd))
    with np.errstate(invalid="ignore"):
        cov = rho * np.outer(sd, sd)
    # A diagonal whose stderr is finite is σ² whatever a lost correlation entry says.
    fin = np.isfinite(sd)
    cov[np.diag_indices_from(cov)] = np.where(fin, sd * sd, math.inf)
    cov[~np.isfinite(cov)] = math.inf
    return cov


# -- actual errors, where the truth is known (simulations, Monte Carlo) ----------------------
def pointing_errors(true_intrinsics, calibrated_intrinsics, x: ArrayLike, y: ArrayLike,
                    resolution: tuple[int, int], *,
                    n_align: int = ALIGNMENT_CELLS) -> tuple[Array, Array]:
    """The actual angle errors of a calibration at pixels: absolute, and relative.

    Relative: after the rotation (Kabsch) that best aligns the calibrated with the true
    directions over :func:`alignment_points`, as the maps define it.

    Parameters
    ----------
    true_intrinsics, calibrated_intrinsics : sequence of float, length 9, or Parameters
        Brown's ``f, u0, v0, q1, q2, p1, p2, Dx, Dy`` (as :func:`direction_jacobian`), or
        any camera model's :class:`~starcal.model.parameters.Parameters` (each unprojects
        through its own model).
    x, y : array_like, shape (M,)
        Pixels, px.
    resolution : (int, int)
        Detector (width, height), px.
    n_align : int
        Alignment cells along the longer side.

    Returns
    -------
    absolute, relative : ndarray, shape (M,)
        rad.
    """

    xa, ya = alignment_points(resolution, n_align)
    Vt, Vc = _directions(true_intrinsics, x, y), _directions(calibrated_intrinsics, x, y)
    R = kabsch(_directions(calibrated_intrinsics, xa, ya), _directions(true_intrinsics, xa, ya))
    return angles_between(Vc, Vt), angles_between(Vc @ R.T, Vt)


def _directions(intrinsics, x: ArrayLike, y: ArrayLike) -> Array:
    # Unit directions (M, 3) of pixels through Brown's nine numbers or any Parameters' model.
    if isinstance(intrinsics, Parameters):
        return intrinsics.unproject(x, y)[0]
    return camera.unproject(x, y, *[float(v) for v in intrinsics]).V


__all__ = ["ALIGNMENT_CELLS", "ALIGNMENT_TEXT", "GRID_NODES", "PointingMap", "alignment_points",
           "angle_sigma", "angles_between", "covariance_from_file", "direction_jacobian",
           "intrinsic_columns", "map_grid", "marginal_covariance", "operators",
           "pointing_errors", "pointing_map", "correction_operators", "correction_note",
           "pixel_direction_jacobian", "pixel_inverse", "pointing_sigma", "remove_rotation",
           "PointingOutcome", "result_map", "result_pointing"]
