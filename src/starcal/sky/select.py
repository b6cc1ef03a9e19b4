"""Which distortion terms the night-sky data support: cross-validation by images and BIC.

Every candidate frees f and the principal point (u0, v0) and some of the distortion terms of
MODEL.md §3.  The chosen model is the one with the least held-out RMS (the error on images the
fit never saw, which is what a user of the calibration meets): leave-one-image-out up to
:data:`~starcal.sky.fit.LOIO_MAX_IMAGES` images, K-fold by images above
(:func:`~starcal.sky.fit.cross_validate_images`; the rule says which); BIC is reported beside
it as a second opinion.  Ties (within :data:`TIE_PX`) go to the model with fewer parameters.
With ``refraction`` every candidate fits the refraction constant and zenith too, from one
shared start (:func:`~starcal.sky.fit.find_refraction`, with the richest candidate).

With a robust loss every candidate is fitted and cross-validated robustly, and the held-out
error is measured on the same stars for every candidate: those that a robust fit of the richest
candidate does not flag as outliers.  Otherwise the mismatches, not the good stars, would choose
the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..core.checks import require_type, resolve_seed
from ..core.crossval import CrossValidation
from ..core.result import CalibrationResult, bic_of
from ..model.cameras import get_camera_model
from .data import SkyMatches
from .fit import (check_sky_data, cross_validate_images, find_refraction, fit_sky,
                  model_free, splits_stars)
from .init import SkyStart, initialise
from .refraction import Refraction

#: Brown's candidate models by name: the free distortion terms (f, u0, v0 always free); each
#: camera model declares its own (``CameraModel.candidates``).
CANDIDATES: dict[str, tuple[str, ...]] = dict(get_camera_model("brown").candidates)
#: Leave-one-image-out RMS differences below this (px) count as ties (1e-4 px is far below any
#: centroid noise, so a tie means the extra terms bought nothing).
TIE_PX = 1e-4


@dataclass
class Candidate:
    """One model's joint fit and its leave-one-image-out error."""

    name: str
    fit: CalibrationResult
    cv: CrossValidation | None
    #: BIC over the stars the selection compares (:attr:`Selection.inliers`).
    bic: float = math.nan

    @property
    def held_out_rms_px(self) -> float:
        """Held-out RMS (leave-one-image-out, or K-fold by images: ``cv.scheme``) over the
        stars the selection counts, px."""
        return self.cv.rms_inliers_px if self.cv is not None else math.nan


@dataclass
class Selection:
    """Every candidate and the chosen one.

    Attributes
    ----------
    candidates : list of Candidate
        In the order tried.
    chosen : str
        Least leave-one-image-out RMS (least BIC where there is only one image).
    by_bic : str
        The model BIC prefers.
    start : SkyStart
    inliers : ndarray of bool, shape (N,)
        The stars whose held-out error the selection compares (all, for least squares).
    rule : str
        How ``chosen`` was chosen, in words.
    scheme : str
        The cross-validation scheme (``"leave-one-image-out"``, ``"k-fold by images"``), or
        ``"none"`` for one image.
    refraction : Refraction or None
        The shared start of the refraction fit, where fitted.
    """

    candidates: list[Candidate]
    chosen: str
    by_bic: str
    start: SkyStart
    inliers: np.ndarray
    rule: str = ""
    scheme: str = "leave-one-image-out"
    refraction: Refraction | None = None

    def __getitem__(self, name: str) -> Candidate:
        for c in self.candidates:
            if c.name == name:
                return c
        raise KeyError(name)

    @property
    def best(self) -> Candidate:
        return self[self.chosen]

    def table(self) -> str:
        """The comparison as text: one row per model."""
        bmin = min(c.bic for c in self.candidates)
        held = {"leave-one-image-out": "LOIO px", "none": "held px"}.get(self.scheme, "CV px")
        names = {c.name: ",".join(c.fit.parameters.free_names) + (
            "+refraction" if len(c.fit.free_names) > c.fit.parameters.n_free else "")
            for c in self.candidates}
        w = max(24, *map(len, names.values()))
        head = (f"{'model':<8} {'free intrinsics':<{w}} {'P':>3} {'RMS px':>8} {'RMS arcsec':>10} "
                f"{held:>8} {'dBIC':>7}  ")
        lines = [head, "-" * len(head)]
        for c in self.candidates:
            mark = "  <- chosen" if c.name == self.chosen else ""
            cv_ok = c.cv is None or c.cv.converged
            conv = ("" if c.fit.success and cv_ok else
                    " (NOT CONVERGED)" if not c.fit.converged or not cv_ok else
                    " (not believable: " + (c.fit.diagnosis.causes[0].split(":")[0]
                                            if c.fit.diagnosis else "see warnings") + ")")
            lines.append(f"{c.name:<8} {names[c.name]:<{w}} {c.fit.n_free:>3} {c.fit.rms_px:8.4f} "
                         f"{c.fit.rms_arcsec:10.2f} {_held(c.held_out_rms_px)} "
                         f"{c.bic - bmin:7.1f}{conv}{mark}")
        return "\n".join(lines)


def _held(v: float) -> str:
    return f"{'-':>8}" if math.isnan(v) else f"{v:8.4f}"


def select_model(matches: SkyMatches, resolution: tuple[int, int], *,
                 candidates: Mapping[str, tuple[str, ...]] | None = None,
                 fov_deg: float | None = None, start: SkyStart | None = None,
                 method: str = "lm", seed: int | None = None, loss: str = "linear",
                 loss_scale: float | None = None, weights=None,
                 refraction: Refraction | str | None = None,
                 camera_model: str | None = None, check_data: bool = True) -> Selection:
    """Fit every candidate model, cross-validate it by images, and choose.

    Parameters
    ----------
    matches : SkyMatches
    resolution : (int, int)
        Detector (width, height), px.
    candidates : mapping of name -> distortion terms, optional
        Default: the camera model's own (:data:`CANDIDATES` for Brown).
    fov_deg : float, optional
        Rough horizontal field of view, deg.
    start : SkyStart, optional
        Shared starting values (computed once otherwise).
    method : str
        Solver of the joint fits.
    seed : int, optional
        Of every fit (drawn once when None).
    loss, loss_scale, weights
        As for :func:`~starcal.sky.fit.fit_sky`, for every fit.
    refraction : "fit" or Refraction, optional
        Fit the refraction with every candidate (``"fit"``: from
        :func:`~starcal.sky.fit.find_refraction` with the richest candidate).
    camera_model : str, optional
        The camera model every candidate is of (default ``"brown"``).
    check_data : bool
        False where the caller has checked the matches (:func:`~starcal.sky.fit.
        check_sky_data`) for the richest candidate; else they are checked here, once for
        every candidate.

    Returns
    -------
    Selection
    """
    require_type(matches, SkyMatches, "select_model(matches)")
    model = get_camera_model(camera_model)
    candidates = model.candidates if candidates is None else candidates
    frees = {name: model_free(d, camera_model=model.name) for name, d in candidates.items()}
    if check_data:
        check_sky_data(matches, resolution, max(len(f) for f in frees.values()))
    seed = resolve_seed(seed)
    start = start or initialise(matches, resolution, fov_deg, seed=seed,
                                camera_model=model.name)
    opts = dict(method=method, seed=seed, loss=loss, loss_scale=loss_scale, weights=weights,
                camera_model=model.name)
    richest = max(frees, key=lambda n: len(frees[n]))
    if isinstance(refraction, str):
        refraction = find_refraction(matches, resolution, frees[richest], start, **opts)
    fits = {name: fit_sky(matches, resolution, free, start=start, refraction=refraction,
                          check_data=False, **opts)
            for name, free in frees.items()}
    if loss == "linear":
        inliers = np.ones(len(matches), dtype=bool)
    else:
        inliers = ~fits[richest].flagged
    out = []
    for name, free in frees.items():
        cv = (cross_validate_images(matches, resolution, free, start, inliers=inliers,
                                    refraction=refraction, warm=fits[name], **opts)
              if matches.n_images >= 2 or splits_stars(1, model.name) else None)
        f = fits[name]
        out.append(Candidate(name, f, cv, bic_of(f.residuals * f.weights[:, None], f.n_free, inliers)))
    by_bic = min(out, key=lambda c: c.bic).name
    usable = [c for c in out if c.fit.success and (c.cv is None or c.cv.converged)] or out
    scheme = out[0].cv.scheme if out[0].cv is not None else "none"
    if all(c.cv is not None for c in usable):
        # A candidate that could not predict the held-out images (NaN: stars beyond its
        # field) is never the least.
        held = {c.name: c.held_out_rms_px if math.isfinite(c.held_out_rms_px) else math.inf
                for c in usable}
        best = min(held.values())
        ties = [c for c in usable if held[c.name] <= best + TIE_PX]
        chosen = min(ties, key=lambda c: (c.fit.n_free, held[c.name])).name
        rule = f"least {out[0].cv.name} RMS" + (
            "" if inliers.all() else
            f" over the {int(inliers.sum())} stars a robust fit of the richest model does not "
            "flag")
    else:
        chosen = by_bic
        rule = "least BIC (one image: no image to hold out)"
    return Selection(out, chosen, by_bic, start, inliers, rule, scheme, refraction)


def select_camera_model(matches: SkyMatches, resolution: tuple[int, int],
                        starts: Mapping[str, SkyStart],
                        candidates: Mapping[str, Any] | None = None, *,
                        refraction: Refraction | str | None = None,
                        **opts) -> tuple[Selection, str]:
    """Choose among camera models: each model's own :func:`select_model`, then the model
    whose chosen terms predict the held-out images best (ties within :data:`TIE_PX`: fewer
    free parameters; one image: least BIC).

    Parameters
    ----------
    matches, resolution
        As for :func:`select_model`.
    starts : mapping of model name -> SkyStart
        The models to compare and each one's start (:func:`~starcal.sky.init.initialise`).
    candidates : mapping, optional
        Candidate names to restrict every model to (each model's own terms of that name);
        default every model's candidates.
    refraction, **opts
        As for :func:`select_model`.

    Returns
    -------
    selection : Selection
        The chosen model's.
    table : str
        One line per model: its chosen terms and their figures.
    """
    sels = {}
    for name, start in starts.items():
        model = get_camera_model(name)
        cands = None if candidates is None else {c: model.candidates[c] for c in candidates}
        sels[name] = select_model(matches, resolution, start=start, candidates=cands,
                                  refraction=refraction, camera_model=name, **opts)
    usable = [n for n, s in sels.items() if s.best.fit.success] or list(sels)
    if all(sels[n].best.cv is not None for n in usable):
        held = {n: sels[n].best.held_out_rms_px for n in usable}
        held = {n: v if math.isfinite(v) else math.inf for n, v in held.items()}
        best = min(held.values())
        ties = [n for n in usable if held[n] <= best + TIE_PX]
        chosen = min(ties, key=lambda n: (sels[n].best.fit.n_free, held[n]))
    else:
        chosen = min(usable, key=lambda n: sels[n].best.bic)
    lines = [f"{'camera model':16s} {'terms':14s} {'free':>5s} {'RMS px':>8s} "
             f"{'held-out':>8s}  converged"]
    for n, s in sels.items():
        c = s.best
        lines.append(f"{n:16s} {c.name:14s} {c.fit.n_free:5d} {c.fit.rms_px:8.4f} "
                     f"{_held(c.held_out_rms_px)}  "
                     f"{'yes' if c.fit.success else 'NO'}{'  <- chosen' if n == chosen else ''}")
    return sels[chosen], "\n".join(lines)


__all__ = ["CANDIDATES", "Candidate", "Selection", "select_camera_model", "select_model"]
