"""One trial: simulate one data set, calibrate it with every method, measure each result.

A trial is pure data in, rows out, so it runs the same in this process, a worker process or
on a Dask worker.  Its random numbers come only from its :class:`Task` (the run's seed and the
trial's (experiment, point, trial) indices through :class:`numpy.random.SeedSequence`),
never from worker state: results do not depend on how the trials are shared out.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..lab.fit import calibrate
from ..lab.simulate import simulate
from ..metrics import statistical_floor
from ..model.parameters import Parameters
from .model_error import grid_for_preset

#: Stable experiment numbers for the seed derivation (append new experiments, never reorder).
EXPERIMENT_IDS = {"noise": 0, "size": 1, "table2": 2, "guess": 3}

#: A method "succeeds" when its RMS is within this factor of the data set's least-squares
#: optimum (LM started at the truth).  Sampling noise does not enter: both fits see the same data.
SUCCESS_TOLERANCE = 1.01


@dataclass(frozen=True)
class Task:
    """One data set of one experiment and the methods to run on it.

    Attributes
    ----------
    experiment : str
        A key of :data:`EXPERIMENT_IDS`.
    point, trial : int
        Index of the sweep point and of the trial at that point.
    x : float or None
        The sweep's value at this point (σ in px, a number of points, a guess error), shown in
        tables; None for Table 2.
    noise_px : float
        Per-frame centroid σ, px.
    n_points, n_frames : int
    guess_error : float or None
        Start the methods from the truth displaced by this fraction of each free parameter's
        bound half-width (uniform, independent per parameter); None: the nominal start.
    methods : tuple of str
    seed : int
        The run's seed.
    preset : str
    keep_residuals : tuple of str
        Methods whose residual vectors to return (for the residual map).
    """

    experiment: str
    point: int
    trial: int
    x: float | None
    noise_px: float
    n_points: int
    n_frames: int
    guess_error: float | None
    methods: tuple[str, ...]
    seed: int
    preset: str = "paper"
    keep_residuals: tuple[str, ...] = ()

    def seeds(self) -> tuple[int, int, int]:
        """(data, solver, start) seeds from (seed, experiment, point, trial) alone."""
        ss = np.random.SeedSequence(self.seed, spawn_key=(EXPERIMENT_IDS[self.experiment],
                                                         self.point, self.trial))
        return tuple(int(c.generate_state(1, dtype=np.uint64)[0]) for c in ss.spawn(3))

    @property
    def effective_noise_px(self) -> float:
        """Noise σ of a frame-averaged centroid, px."""
        return self.noise_px / math.sqrt(self.n_frames)


@dataclass
class TaskResult:
    """The rows of one task (one per method) and any residual vectors asked for."""

    task: Task
    rows: list[dict[str, Any]]
    residuals: dict[str, dict[str, Any]]


def perturbed_start(truth: Parameters, nominal: Parameters, error: float,
                    rng: np.random.Generator) -> Parameters:
    """The truth with each free parameter moved by ``error`` × its bound half-width × U(−1, 1).

    Bounds are those of ``nominal`` (the search box every method is given); the start is
    clipped into them.
    """
    lo, hi = nominal.free_bounds
    x = truth.pack() + error * 0.5 * (hi - lo) * rng.uniform(-1.0, 1.0, size=lo.size)
    return nominal.with_free_values(np.clip(x, lo, hi))


def run_task(task: Task) -> TaskResult:
    """Simulate the task's data set and calibrate it with each method.

    Every method sees the same data and the same start; a method that raises is recorded with
    its error message (and NaN figures) rather than ending the run.
    """
    data_seed, solver_seed, start_seed = task.seeds()
    sim = simulate(task.preset, n_points=task.n_points, noise_px=task.noise_px,
                   n_frames=task.n_frames, seed=data_seed)
    grid = grid_for_preset(task.preset)
    nominal = Parameters.nominal(sim.sensor)
    if task.guess_error is None:
        start = nominal
    else:
        start = perturbed_start(sim.truth, nominal, task.guess_error,
                                np.random.default_rng(start_seed))
    # The least-squares optimum of this very data set, for the success criterion.
    ref = calibrate(sim.data, "lm", sensor=sim.sensor, parameters=sim.truth.with_free(
        nominal.free_names))
    sigma = task.effective_noise_px
    # The simulated noise itself (known here, never in a lab): its mean square over positions
    # has expectation exactly 2σ², which makes it a control variate for the RMS² of any method
    # (see ``summarize``).
    noise = sim.data.xy - sim.true_xy
    noise_ms = float(np.mean(np.sum(noise * noise, axis=1)))
    rows, keep = [], {}
    for method in task.methods:
        row: dict[str, Any] = {
            "experiment": task.experiment, "point": task.point, "x": task.x,
            "trial": task.trial, "method": method, "noise_px": task.noise_px,
            "n_frames": task.n_frames, "effective_noise_px": sigma, "n_points": task.n_points,
            "guess_error": task.guess_error, "data_seed": data_seed, "solver_seed": solver_seed,
            "optimum_rms_px": ref.rms_px, "noise_ms_px2": noise_ms,
        }
        t0 = time.perf_counter()
        try:
            res = calibrate(sim.data, method, sensor=sim.sensor, parameters=start,
                            seed=solver_seed)
        except Exception as e:  # noqa: BLE001 - recorded and reported loudly, not hidden
            row.update(rms_px=math.nan, floor_px=statistical_floor(sigma, task.n_points,
                                                                   nominal.n_free),
                       model_error_px=math.nan, converged=False, believable=False, success=False, nit=0,
                       nfev=0, time_ms=(time.perf_counter() - t0) * 1e3,
                       error=f"{type(e).__name__}: {e}")
            rows.append(row)
            continue
        row.update(
            rms_px=res.rms_px, floor_px=statistical_floor(sigma, res.n_points, res.n_free),
            model_error_px=grid.error(res.parameters.values), converged=bool(res.converged),
            believable=bool(res.success),
            success=bool(res.rms_px <= SUCCESS_TOLERANCE * ref.rms_px), nit=res.nit, nfev=res.nfev,
            time_ms=res.time_s * 1e3, error="")
        rows.append(row)
        if method in task.keep_residuals:
            keep[method] = {"xy": sim.data.xy, "residuals": res.residuals, "rms": res.rms_px,
                            "resolution": sim.sensor.resolution_px}
    return TaskResult(task, rows, keep)


def run_batch(tasks: list[Task]) -> list[TaskResult]:
    """:func:`run_task` over a list (one unit of work for a process or a Dask worker)."""
    return [run_task(t) for t in tasks]
