"""Monte Carlo check of the pointing-uncertainty maps (:mod:`starcal.core.pointing`).

Each trial simulates a session with known truth, calibrates it (LM started at the truth: the
question is the covariance at the optimum, not the search), and records on the map's grid

- the actual angle between the true and the calibrated direction, absolute and after the
  rotation that best aligns them over the detector (:func:`~starcal.core.pointing.pointing_errors`);
- the variance the trial's own calibration predicts there (its reported covariance, the one
  the calibration file holds).

The predicted RMS is the root of the mean predicted variance over the trials; the empirical
RMS that of the actual squared errors.  Their ratio, per grid point, says whether the map a
user gets is right.

Lab (:func:`lab_trials`): :func:`starcal.lab.simulate.simulate` of a preset, or of given
turntable angles (a planned session), for any registered camera model.  Sky (:func:`sky_trials`):
:func:`starcal.sky.simulate.simulate_sky`, the intrinsics and every attitude fitted.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterable, Mapping

import numpy as np
from numpy.typing import NDArray

from ..core import pointing as pt
from ..core.runner import run
from ..lab.camera_problem import lab_problem
from ..lab.simulate import simulate
from ..model.parameters import Parameters

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PointingCheck:
    """Predicted against actual pointing errors over Monte Carlo trials.

    Attributes
    ----------
    trials : int
        Calibrations that converged and count.
    failed : int
        Calibrations that did not converge (left out).
    x_px, y_px : ndarray, shapes (nx,), (ny,)
        The map's grid.
    empirical_absolute, empirical_relative : ndarray, shape (ny, nx)
        RMS over the trials of the actual errors, arcsec.
    predicted_absolute, predicted_relative : ndarray, shape (ny, nx)
        Root of the mean over the trials of each calibration's predicted variance, arcsec.
    time_s : float
        Wall time of the trials.
    """

    trials: int
    failed: int
    x_px: Array
    y_px: Array
    empirical_absolute: Array
    empirical_relative: Array
    predicted_absolute: Array
    predicted_relative: Array
    time_s: float

    def ratio(self, which: str) -> Array:
        """Predicted / empirical RMS per grid point, shape (ny, nx); ``which`` is
        ``"absolute"`` or ``"relative"``."""
        return getattr(self, f"predicted_{which}") / getattr(self, f"empirical_{which}")

    def summary(self) -> str:
        """A few lines: the ranges of both maps and the ratios (median, min, max)."""
        lines = [f"{self.trials} calibrations ({self.failed} did not converge), "
                 f"{self.time_s:.1f} s"]
        for k in ("absolute", "relative"):
            e, p, r = (getattr(self, f"empirical_{k}"), getattr(self, f"predicted_{k}"),
                       self.ratio(k))
            lines.append(f"{k}: empirical RMS {e.min():.4g}-{e.max():.4g} arcsec, predicted "
                         f"{p.min():.4g}-{p.max():.4g}; predicted/empirical median "
                         f"{np.median(r):.3f}, range {r.min():.3f}-{r.max():.3f}")
        return "\n".join(lines)


class _Accumulator:
    def __init__(self, resolution: tuple[int, int]) -> None:
        self.resolution = resolution
        self.xs, self.ys = pt.map_grid(resolution)
        X, Y = np.meshgrid(self.xs, self.ys)
        self.X, self.Y = X.ravel(), Y.ravel()
        self.sums = np.zeros((4, self.X.size))
        self.n = 0
        self.failed = 0

    def add(self, truth: Parameters, result) -> None:
        if not result.converged:
            self.failed += 1
            return
        ea, er = pt.pointing_errors(truth, result.parameters, self.X, self.Y,
                                    self.resolution)
        m = pt.result_map(result)
        self.sums += np.stack([ea * pt.ARCSEC_PER_RAD, er * pt.ARCSEC_PER_RAD,
                               m.absolute_arcsec.ravel(), m.relative_arcsec.ravel()]) ** 2
        self.n += 1

    def check(self, time_s: float) -> PointingCheck:
        shape = (len(self.ys), len(self.xs))
        r = [np.sqrt(s / max(self.n, 1)).reshape(shape) for s in self.sums]
        return PointingCheck(self.n, self.failed, self.xs, self.ys, r[0], r[1], r[2], r[3],
                             time_s)


def lab_trials(trials: int, *, seed0: int = 0, noise_px: float = 0.04, preset: str = "paper",
               angles: tuple[Array, Array] | None = None,
               free: Iterable[str] | None = None,
               truth: Mapping[str, float] | Parameters | None = None,
               camera_model: str | None = None) -> PointingCheck:
    """Lab calibrations of simulated sessions against their pointing maps.

    Parameters
    ----------
    trials : int
    seed0 : int
        Trial ``t`` simulates with seed ``seed0 + t``.
    noise_px : float
        Centroid σ per axis, px.
    preset : str
        A key of :data:`starcal.lab.simulate.PRESETS` (sensor and truth).
    angles : (ndarray, ndarray), optional
        Turntable angles (rad) of every session (default: the preset's even grid).
    free : iterable of str, optional
        The parameters the calibrations estimate (default: the truth's free ones, the
        simulator's :data:`~starcal.model.parameters.DEFAULT_FREE` for Brown and another model's parameters and
        installation angles).
    truth : mapping or Parameters, optional
        True values (default the preset's).
    camera_model : str, optional
        The lens model of the truth and the calibrations (default Brown; a ``truth`` given
        as Parameters names its own).

    Returns
    -------
    PointingCheck
    """
    sim0 = simulate(preset, noise_px=noise_px, seed=seed0, angles=angles, truth=truth,
                    camera_model=camera_model)
    start = sim0.truth if free is None else sim0.truth.with_free(tuple(free))

    def one(t):
        sim = sim0 if t == 0 else simulate(preset, noise_px=noise_px, seed=seed0 + t,
                                           angles=angles, truth=sim0.truth)
        return sim.truth, run(lab_problem(sim.data, start, sensor=sim.sensor), "lm", seed=0,
                              check=False)

    return _trials(sim0.sensor.resolution_px, trials, one)


def sky_trials(trials: int, *, seed0: int = 0, noise_px: float = 0.15, n_images: int = 5,
               stars_per_image: int = 24, distortion: Iterable[str] = ("q1",),
               truth: Mapping[str, float] | None = None,
               resolution: tuple[int, int] = (1024, 768)) -> PointingCheck:
    """Night-sky calibrations of simulated matches against their pointing maps.

    Parameters
    ----------
    trials : int
    seed0 : int
        Trial ``t`` simulates with seed ``seed0 + t``.
    noise_px : float
        Centroid σ per axis, px.
    n_images, stars_per_image : int
    distortion : iterable of str
        The distortion terms fitted (with f, u0, v0).
    truth : mapping, optional
        True intrinsics (pixel units) over :data:`starcal.sky.simulate.DEFAULT_TRUTH`; by
        default the terms not fitted are zero, so that the fitted model is the true one.
    resolution : (int, int)

    Returns
    -------
    PointingCheck
    """
    from ..sky.fit import fit_from_start, model_free
    from ..sky.simulate import simulate_sky

    free = model_free(tuple(distortion))
    if truth is None:
        truth = {n: 0.0 for n in ("q1", "q2", "p1", "p2") if n not in free}

    def one(t):
        s = simulate_sky(n_images, stars_per_image, noise_px, seed=seed0 + t, truth=truth,
                         resolution=resolution)
        values = {n: s.truth[n] for n in free if n != "f"}
        return s.truth, fit_from_start(s.matches, resolution, free, s.truth["f"], s.attitudes,
                                       values=values)

    return _trials(resolution, trials, one)


def _trials(resolution: tuple[int, int], trials: int, one) -> PointingCheck:
    # Trials t = 0 .. trials-1, ``one(t) -> (truth, result)``, against their pointing maps.
    acc = _Accumulator(resolution)
    t0 = time.perf_counter()
    for t in range(trials):
        acc.add(*one(t))
    return acc.check(time.perf_counter() - t0)


__all__ = ["PointingCheck", "lab_trials", "sky_trials"]
