"""More stars once a first calibration exists: catalogue stars projected and matched.

The plate solver matches only the stars that its index holds near the quads that solved the
field (11-56 per tetra3 image).  With intrinsics and an attitude fitted, every catalogue star
of the field can be predicted to a fraction of a pixel: :func:`project` puts the densest index's
stars on the detector, :func:`detect_sources` finds the image's sources (``sep.extract``),
:func:`match_catalogue` pairs them one to one under strict rules, and the caller re-measures,
checks and refits.

All positions are 0-based px (x the column, y the row); RA/Dec in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..io.images import Image
from ..model.parameters import Parameters
from ..sky.data import radec_to_vector

Array = NDArray[np.float64]

#: A catalogue star and a detection farther apart than this (px) are not matched: the fitted
#: model predicts the tetra3 stars to 0.12 px RMS, so 1.5 px is > 10 σ yet far below the
#: typical distance between sources (tens of px).
MATCH_RADIUS_PX = 1.5
#: No other detection, and no catalogue star within :data:`NEIGHBOUR_DMAG` mag of it, may lie
#: this close (px) to a prediction: a neighbour would pull the centroid or make the match
#: ambiguous.
ISOLATION_PX = 5.0
NEIGHBOUR_DMAG = 3.0
#: Predictions nearer than this to the edge (px) are left out (the centroid window is 7 x 7).
EDGE_PX = 4.0
#: Detection threshold in background σ: fainter sources have noisier centroids (a 2.5 σ
#: threshold found 767 more tetra3 stars, not 139, but their held-out error was 0.166 px, not
#: 0.121, and the calibration no better).
DETECT_SIGMA = 5.0
#: A new star whose instrumental magnitude differs from the catalogue's by more than this from
#: the image's median difference is rejected (a blend, a hot pixel, a wrong star).
MAG_CHECK = 1.5


def project(params: Parameters, R: ArrayLike, ra_deg: ArrayLike, dec_deg: ArrayLike
            ) -> tuple[Array, Array]:
    """Pixel positions of catalogue stars.

    Parameters
    ----------
    params : Parameters
        Intrinsics in pixel units (a sky fit's ``result.parameters``).
    R : array_like, shape (3, 3)
        Attitude, celestial (J2000) -> sensor.
    ra_deg, dec_deg : array_like, shape (M,)

    Returns
    -------
    x, y : ndarray, shape (M,)
        px; NaN for stars behind the sensor.
    """
    s = radec_to_vector(np.radians(ra_deg), np.radians(dec_deg))
    V = s @ np.asarray(R, dtype=float).T
    # A pinhole sees the front hemisphere; a fisheye model past it (NaN beyond its field).
    front = V[:, 2] > 1e-6 if params.camera_model == "brown" else np.ones(len(V), bool)
    x = np.full(len(V), np.nan)
    y = np.full(len(V), np.nan)
    if front.any():
        x[front], y[front] = params.project(V[front])
    return x, y


@dataclass(frozen=True)
class Detections:
    """Sources found in an image: x, y (px), flux above the background (ADU)."""

    x: Array
    y: Array
    flux: Array

    def __len__(self) -> int:
        return len(self.x)


def detect_sources(image: Image, thresh_sigma: float = DETECT_SIGMA,
                   subtracted: tuple[Array, float] | None = None) -> Detections:
    """Sources by ``sep.extract`` (at least 3 pixels above ``thresh_sigma`` background σ).

    Saturated pixels are not masked: a saturated star is a source (its centroid is refused
    later).  ``subtracted`` is :func:`.centroids.background_subtracted`'s answer, if at hand.
    """
    import sep

    from .centroids import background_subtracted

    sub, rms = subtracted if subtracted is not None else background_subtracted(image)
    sep.set_extract_pixstack(max(300_000, sub.size))
    obj = sep.extract(sub, thresh_sigma, err=rms, minarea=3, deblend_cont=0.005)
    return Detections(np.asarray(obj["x"], float), np.asarray(obj["y"], float),
                      np.asarray(obj["flux"], float))


@dataclass(frozen=True)
class Candidates:
    """Catalogue stars matched one to one to detections.

    Attributes
    ----------
    cat_index, det_index : ndarray of int, shape (C,)
        Rows of the catalogue arrays and of the detections.
    pred_x, pred_y : ndarray, shape (C,)
        Predicted positions, px.
    """

    cat_index: NDArray[np.int64]
    det_index: NDArray[np.int64]
    pred_x: Array
    pred_y: Array

    def __len__(self) -> int:
        return len(self.cat_index)


def match_catalogue(pred_x: ArrayLike, pred_y: ArrayLike, mag: ArrayLike, det: Detections,
                    resolution: tuple[int, int], *, radius_px: float = MATCH_RADIUS_PX,
                    isolation_px: float = ISOLATION_PX, neighbour_dmag: float = NEIGHBOUR_DMAG,
                    edge_px: float = EDGE_PX) -> Candidates:
    """One-to-one matches of predicted catalogue stars to detections.

    A catalogue star is kept where (i) it is predicted at least ``edge_px`` inside the
    detector, (ii) no other catalogue star within ``isolation_px`` is less than
    ``neighbour_dmag`` fainter, (iii) exactly one detection lies within ``isolation_px``, and
    within ``radius_px``, and (iv) that detection's nearest prediction is this star (mutual
    nearest neighbours).

    Parameters
    ----------
    pred_x, pred_y, mag : array_like, shape (M,)
        Predictions (px; NaN where not on the sky in front) and magnitudes.
    det : Detections
    resolution : (int, int)
        (width, height), px.
    """
    from scipy.spatial import cKDTree

    px, py = np.asarray(pred_x, float), np.asarray(pred_y, float)
    mag = np.asarray(mag, float)
    W, H = resolution
    fin = np.flatnonzero(np.isfinite(px) & np.isfinite(py))
    empty = Candidates(np.array([], np.int64), np.array([], np.int64), np.array([]),
                       np.array([]))
    if fin.size == 0 or len(det) == 0:
        return empty
    cat_xy = np.column_stack([px[fin], py[fin]])
    det_xy = np.column_stack([det.x, det.y])
    ctree, dtree = cKDTree(cat_xy), cKDTree(det_xy)
    inside = ((cat_xy[:, 0] >= edge_px) & (cat_xy[:, 0] <= W - 1 - edge_px)
              & (cat_xy[:, 1] >= edge_px) & (cat_xy[:, 1] <= H - 1 - edge_px))
    cand = np.flatnonzero(inside)
    keep_c, keep_d = [], []
    near_cat = ctree.query_ball_point(cat_xy[cand], isolation_px)
    near_det = dtree.query_ball_point(cat_xy[cand], isolation_px)
    _, back = ctree.query(det_xy)  # each detection's nearest prediction (row of fin)
    for c, nc, nd in zip(cand, near_cat, near_det):
        m = mag[fin[c]]
        if any(j != c and not (mag[fin[j]] >= m + neighbour_dmag) for j in nc):
            continue  # a blend (a NaN magnitude counts as bright)
        if len(nd) != 1:
            continue
        d = nd[0]
        if math.hypot(*(det_xy[d] - cat_xy[c])) > radius_px or back[d] != c:
            continue
        keep_c.append(fin[c])
        keep_d.append(d)
    if not keep_c:
        return empty
    ci = np.asarray(keep_c, np.int64)
    return Candidates(ci, np.asarray(keep_d, np.int64), px[ci], py[ci])


def magnitude_outliers(flux: ArrayLike, mag: ArrayLike, tolerance: float = MAG_CHECK,
                       min_stars: int = 5) -> NDArray[np.bool_]:
    """Stars whose instrumental magnitude ``-2.5 log10(flux)`` minus the catalogue's is more
    than ``tolerance`` from the median of that difference (no check below ``min_stars``)."""
    flux, mag = np.asarray(flux, float), np.asarray(mag, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        dm = -2.5 * np.log10(np.where(flux > 0, flux, np.nan)) - mag
    ok = np.isfinite(dm)
    if ok.sum() < min_stars:
        return np.zeros(len(flux), dtype=bool)
    return ~ok | (np.abs(dm - np.median(dm[ok])) > tolerance)


def field_radius_deg(f_px: float, resolution: tuple[int, int], margin_deg: float = 0.2,
                     params=None) -> float:
    """Angle from the optical axis to the detector's corner for focal length ``f_px``, plus a
    margin (distortion and a principal point off centre), deg.  With ``params`` of another
    camera model than Brown: the largest angle its unprojection gives on the detector's
    edge (an all-sky image's circle: its valid angle)."""
    if params is not None and params.camera_model != "brown":
        w, h = resolution
        t = np.linspace(0.0, 1.0, 33)
        edge = np.concatenate([np.column_stack([t * (w - 1), np.zeros_like(t)]),
                               np.column_stack([t * (w - 1), np.full_like(t, h - 1)]),
                               np.column_stack([np.zeros_like(t), t * (h - 1)]),
                               np.column_stack([np.full_like(t, w - 1), t * (h - 1)])])
        V, ok = params.unproject(edge[:, 0], edge[:, 1])
        model, theta = params.camera()
        ang = np.degrees(np.arccos(np.clip(V[ok, 2], -1, 1))) if ok.any() else np.array([])
        lim = math.degrees(model.valid_angle(theta))
        return min(float(ang.max()) if ang.size and ok.all() else lim, lim) + margin_deg
    half_diagonal = 0.5 * math.hypot(*resolution)
    return math.degrees(math.atan(half_diagonal / f_px)) + margin_deg


__all__ = ["Candidates", "DETECT_SIGMA", "Detections", "ISOLATION_PX", "MAG_CHECK",
           "MATCH_RADIUS_PX", "detect_sources", "field_radius_deg", "magnitude_outliers",
           "match_catalogue", "project"]
