"""Model error (simulation only) and its Cramér-Rao limit (MODEL.md §5).

The model error of a calibration is the RMS distance, in px, between the pixels that the
calibrated and the true model give for the same directions, over a dense grid of directions
covering the detector.  Directions are taken in the turntable's moving frame, so the compared
model is the complete lab model (installation angles and intrinsics): the data determine that
whole, while they barely split a principal-point shift from a tilt (MODEL.md §4), and a
sensor-frame comparison would mostly measure that split.

The limit: an unbiased estimator from N points with Gaussian noise σ has
``cov ⪰ σ² (JᵀJ)⁻¹`` (J the unweighted residual Jacobian at the truth); propagated to the grid
through its Jacobian G (shape (2·n_grid, P)), ``E[model error²] ≥ trace(G cov Gᵀ) / n_grid``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..lab.data import LabData
from ..lab.simulate import angles_for_pixels, grid_targets, simulate
from ..model.parameters import Parameters
from ..model.sensor import Sensor
from ..lab.problem import LabProblem

Array = NDArray[np.float64]

#: Grid directions used for the model error: 32 x 32 over the detector.
GRID_POINTS = 1024


@dataclass(frozen=True)
class ModelErrorGrid:
    """A dense grid of directions and the true model's pixels there.

    Attributes
    ----------
    truth : Parameters
    sensor : Sensor
    problem : LabProblem
        The grid's directions (as turntable positions) bound to ``truth``.
    true_xy : ndarray, shape (2, n_grid)
        The true model's pixels of the grid's directions, px.
    """

    truth: Parameters
    sensor: Sensor
    problem: LabProblem
    true_xy: Array

    @classmethod
    def build(cls, truth: Parameters, sensor: Sensor, n_grid: int = GRID_POINTS) -> "ModelErrorGrid":
        """Grid cells centred over the whole detector (no margin), aimed with the true model."""
        xy = grid_targets(sensor, n_grid, margin=0.0)
        t1, t2 = angles_for_pixels(truth, xy)
        problem = LabProblem(LabData(t1, t2, xy[:, 0], xy[:, 1], source="model-error grid"), truth)
        return cls(truth, sensor, problem, problem.predict(truth.values))

    @property
    def n_grid(self) -> int:
        return self.true_xy.shape[1]

    def error(self, full: ArrayLike) -> float:
        """Model error in px of the full parameter vector ``full`` (14,) against the truth."""
        d = self.problem.predict(np.asarray(full, dtype=float)) - self.true_xy
        return float(math.sqrt(np.sum(d * d) / self.n_grid))

    def cramer_rao(self, layout: LabData, sigma_px: float) -> float:
        """Lower bound (px) on the RMS model error of an unbiased calibration from ``layout``.

        Parameters
        ----------
        layout : LabData
            The calibration's turntable positions (their centroids do not matter).
        sigma_px : float
            Centroid noise per axis of the calibration data (after any frame averaging), px.
        """
        x = self.truth.pack()
        _, J = LabProblem(layout, self.truth).residuals_and_jacobian(x)
        _, G = self.problem.predict_with_jacobian(self.truth.values)  # (2, P, n_grid)
        G = np.moveaxis(G, 1, -1).reshape(-1, J.shape[1])  # (2 n_grid, P)
        # (JᵀJ)⁻¹ through the SVD of J: the principal point and tilts are strongly coupled.
        _, S, Vt = np.linalg.svd(J, full_matrices=False)
        GV = (G @ Vt.T) / S  # G V S⁻¹: trace(G cov Gᵀ) = σ² |G V S⁻¹|²_F
        return float(sigma_px * math.sqrt(np.sum(GV * GV) / self.n_grid))


@lru_cache(maxsize=8)
def grid_for_preset(preset: str) -> ModelErrorGrid:
    """The model-error grid of a simulation preset's truth (cached per process)."""
    sim = simulate(preset, n_points=4, noise_px=0.0, seed=0)
    return ModelErrorGrid.build(sim.truth, sim.sensor)


def layout_for(preset: str, n_points: int) -> LabData:
    """The noise-free turntable layout that :func:`simulate` uses for ``n_points``."""
    return simulate(preset, n_points=n_points, noise_px=0.0, seed=0).data


__all__ = ["GRID_POINTS", "ModelErrorGrid", "grid_for_preset", "layout_for"]
