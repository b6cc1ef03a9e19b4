"""The cross-validation result, one type for every scheme (lab K-fold, sky by images)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..metrics import rms

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CrossValidation:
    """How well fits predict points they never saw.

    Every point is held out once: its fold is predicted by a fit to the other folds (on the
    night sky a fold is a set of whole images, and only the held-out images' attitudes are
    fitted to their own stars).

    Attributes
    ----------
    scheme : str
        ``"k-fold"`` (lab positions dealt into folds), ``"leave-one-image-out"``,
        ``"k-fold by images"`` or ``"k-fold by stars"`` (one all-sky image).
    k : int
        Number of folds.
    fold : ndarray of int, shape (N,)
        The fold each point was held out in.
    residuals : ndarray, shape (N, 2)
        Held-out residuals ``x̂ − x``, px.
    inliers : ndarray of bool, shape (N,)
        The points the figures ``*_inliers_px`` count: those the full fit did not flag as
        outliers (all points when nothing was flagged).
    converged : bool
        Every training fit converged.
    n_free : int
        Free parameters of the full fit.
    n_train : float
        Mean number of training points.
    sigma_px : float
        Noise level of the expectation, px (NaN where none was computed).
    expected_rms_px : float
        Linearised expected held-out RMS, ``sqrt(mean(2 σ_i² + tr(G_i C G_iᵀ)))`` over the
        inliers, px (NaN where not computed).
    expected_rms_simple_px : float
        ``σ sqrt(2 (1 + P / (2 N_train)))``, px (NaN where not computed).
    """

    scheme: str
    k: int
    fold: NDArray[np.int64] = field(repr=False)
    residuals: Array = field(repr=False)
    inliers: NDArray[np.bool_] = field(repr=False)
    converged: bool
    n_free: int
    n_train: float
    sigma_px: float = math.nan
    expected_rms_px: float = math.nan
    expected_rms_simple_px: float = math.nan

    @property
    def name(self) -> str:
        """The scheme as printed: ``"leave-one-image-out"``, ``"10-fold by images"``, ..."""
        return {"k-fold": f"{self.k}-fold", "k-fold by images": f"{self.k}-fold by images",
                "k-fold by stars": f"{self.k}-fold by stars"}.get(self.scheme, self.scheme)

    @property
    def rms_px(self) -> float:
        """RMS over every point of its error when held out, px."""
        return rms(self.residuals)

    @property
    def rms_inliers_px(self) -> float:
        """The same over the inliers, px."""
        return rms(self.residuals[self.inliers]) if self.inliers.any() else math.nan

    @property
    def fold_rms_px(self) -> Array:
        """Held-out RMS of each fold, px, shape (k,)."""
        return self.rms_by(self.fold, self.k)

    def rms_by(self, groups: NDArray[np.int64], n_groups: int | None = None,
               inliers_only: bool = False) -> Array:
        """Held-out RMS of each group of points (each image, say), px, shape (n_groups,)."""
        g = np.asarray(groups)
        n = int(g.max()) + 1 if n_groups is None else n_groups
        keep = self.inliers if inliers_only else np.ones(len(g), dtype=bool)
        # Sums per group by bincount: a loop over 10,000 images would be O(K N).
        cnt = np.bincount(g[keep], minlength=n)[:n]
        ssq = np.bincount(g[keep], np.sum(self.residuals[keep] ** 2, axis=1), n)[:n]
        out = np.full(n, math.nan)
        has = cnt > 0
        out[has] = np.sqrt(ssq[has] / cnt[has])
        return out

    def summary(self) -> str:
        """One line: the scheme, the held-out RMS, the expectation where known."""
        name = self.name
        text = f"{name} cross-validation: held-out RMS {self.rms_px:.5f} px"
        if not self.inliers.all():
            text += (f", {self.rms_inliers_px:.5f} px without the {int((~self.inliers).sum())} "
                     "point(s) it leaves out (flagged by a robust fit)")
        if math.isfinite(self.expected_rms_px):
            text += (f" (expected {self.expected_rms_px:.5f} px from the fit's noise "
                     f"{self.sigma_px:.5f} px; ratio "
                     f"{(self.rms_inliers_px if not self.inliers.all() else self.rms_px) / self.expected_rms_px:.3f})")
        if not self.converged:
            text += "; SOME FOLDS DID NOT CONVERGE"
        return text


__all__ = ["CrossValidation"]
