"""The paper's experiments, side by side with the statistical floor and the Cramér-Rao limit.

:func:`plan` lists the trials, :func:`reproduce` runs them (see :mod:`.runner`) and
:func:`summarize` turns the per-trial rows into one row per (experiment, point, method).
Everything here returns data; figures and reports are in :mod:`starcal.plots.experiments`
and :mod:`starcal.reports.experiments`.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from ..errors import InputError
from ..model.parameters import DEFAULT_FREE
from ..solvers import METHODS
from .model_error import grid_for_preset, layout_for
from .paper import (DEFAULT_METHODS, NOISE_LEVELS_PX, NOISE_SWEEP_POINTS, SIZE_SWEEP_NOISE_PX,
                    SIZES, TABLE2_FRAMES, paper_value)
from .runner import Progress, run_tasks
from .trials import EXPERIMENT_IDS, Task

EXPERIMENTS = tuple(EXPERIMENT_IDS)

#: Per-frame centroid σ (px) of the lab-like data set.  The paper's real data give WOA-LM an
#: RMS of 0.039 px after averaging 30 frames; were that the floor σ sqrt((2N−P)/N), the
#: averaged centroids had σ ≈ 0.028 px per axis, i.e. 0.15 px per frame.  We simulate that
#: level, so our floor lands near the paper's number by construction (the report says so).
TABLE2_FRAME_NOISE_PX = 0.15

#: Initial-guess errors, as fractions of each free parameter's bound half-width (1: a start
#: anywhere in the search box), for the success-rate experiment at σ = 0.04 px, 197 points.
GUESS_ERRORS = (0.0, 0.05, 0.1, 0.2, 0.4, 0.7, 1.0)
GUESS_NOISE_PX = 0.04


@dataclass
class ReproduceResult:
    """Everything a run produced.

    Attributes
    ----------
    rows : list of dict
        One row per (task, method): see :func:`starcal.experiments.trials.run_task`.
    summary : list of dict
        One row per (experiment, point, method): see :func:`summarize`.
    methods : tuple of str
        Methods run, in display order.
    skipped : tuple of str
        Always empty: an unknown method name is refused (:func:`resolve_methods`); kept so that
        code reading it keeps working.
    headline : str
        The method whose curve is compared with the floor (WOA-LM, or LM until it exists).
    residual_map : dict or None
        ``xy``, ``residuals`` (N, 2) px, ``rms``, ``resolution``, ``method`` of the Table-2
        data set's first trial, fitted by ``headline``.
    trials, seed, workers : int
    elapsed_s : float
        Wall time of the trials.
    """

    rows: list[dict[str, Any]]
    summary: list[dict[str, Any]]
    methods: tuple[str, ...]
    skipped: tuple[str, ...]
    headline: str
    residual_map: dict[str, Any] | None
    trials: int
    seed: int
    workers: int
    elapsed_s: float
    notes: list[str] = field(default_factory=list)

    def curve(self, experiment: str, method: str, key: str = "rms_px") -> tuple[np.ndarray, np.ndarray]:
        """(x, value) of one summary column along one experiment for one method."""
        rows = [s for s in self.summary if s["experiment"] == experiment and s["method"] == method]
        return (np.array([r["x"] for r in rows], dtype=float),
                np.array([r[key] for r in rows], dtype=float))

    def failures(self) -> list[dict[str, Any]]:
        """Rows whose method raised an error."""
        return [r for r in self.rows if r["error"]]


def resolve_methods(methods: Iterable[str] | None) -> tuple[str, ...]:
    """The methods to run, each once, in the order given.

    ``None`` asks for :data:`~starcal.experiments.paper.DEFAULT_METHODS` (the paper's methods
    and LM: all registered).  A name that is not registered is an :class:`InputError` listing
    the registered ones, as for ``compare --methods``: a typo must not silently drop a method
    from a long run.
    """
    wanted = tuple(dict.fromkeys(DEFAULT_METHODS if methods is None else methods))
    unknown = [m for m in wanted if m not in METHODS]
    if unknown:
        raise InputError(f"--methods: unknown method {unknown[0]!r}; expected some of "
                         f"{', '.join(METHODS)}")
    if not wanted:
        raise InputError(f"--methods: no method given; expected some of {', '.join(METHODS)}")
    return wanted


def headline_method(methods: Sequence[str]) -> str:
    """The method held against the floor: WOA-LM where run, else LM, else the first."""
    for m in ("woa-lm", "lm"):
        if m in methods:
            return m
    return methods[0]


def plan(trials: int, seed: int, methods: Sequence[str],
         experiments: Iterable[str] = EXPERIMENTS, preset: str = "paper") -> list[Task]:
    """Every task of a run, in a fixed order (the order of the output)."""
    if trials < 1:
        raise InputError(f"--trials must be at least 1, got {trials}")
    experiments = tuple(experiments)
    unknown = [e for e in experiments if e not in EXPERIMENT_IDS]
    if unknown:
        raise InputError(f"unknown experiment {unknown[0]!r}; expected some of "
                         f"{', '.join(EXPERIMENTS)}")
    methods = tuple(methods)
    head = headline_method(methods)
    tasks: list[Task] = []

    def add(exp, point, x, noise, n, frames=1, guess=None, keep_first=False):
        for t in range(trials):
            keep = (head,) if keep_first and t == 0 else ()
            tasks.append(Task(exp, point, t, x, noise, n, frames, guess, methods, seed, preset,
                              keep))

    for e in experiments:
        if e == "noise":
            for p, s in enumerate(NOISE_LEVELS_PX):
                add(e, p, s, s, NOISE_SWEEP_POINTS)
        elif e == "size":
            for p, n in enumerate(SIZES):
                add(e, p, float(n), SIZE_SWEEP_NOISE_PX, n)
        elif e == "table2":
            add(e, 0, None, TABLE2_FRAME_NOISE_PX, NOISE_SWEEP_POINTS, TABLE2_FRAMES,
                keep_first=True)
        elif e == "guess":
            for p, g in enumerate(GUESS_ERRORS):
                add(e, p, g, GUESS_NOISE_PX, NOISE_SWEEP_POINTS, guess=g)
    return tasks


def reproduce(trials: int = 30, seed: int = 0, *, methods: Iterable[str] | None = None,
              experiments: Iterable[str] = EXPERIMENTS, workers: int = 1,
              dask_address: str | None = None, dask_client=None,
              progress: Progress | None = None) -> ReproduceResult:
    """Run the experiments and summarise them.

    Parameters
    ----------
    trials : int
        Data sets per sweep point (the paper: 30).
    seed : int
        Seed of the whole run; each trial's seeds derive from it and the trial's indices.
    methods : iterable of str, optional
        Methods to compare (default: the paper's four and LM, where registered).
    experiments : iterable of str
        Some of ``noise``, ``size``, ``table2``, ``guess``.
    workers, dask_address, dask_client, progress
        See :func:`starcal.experiments.runner.run_tasks`.

    Returns
    -------
    ReproduceResult
    """
    run = resolve_methods(methods)
    tasks = plan(trials, seed, run, experiments)
    t0 = time.perf_counter()
    results = run_tasks(tasks, workers=workers, dask_address=dask_address,
                        dask_client=dask_client, progress=progress)
    elapsed = time.perf_counter() - t0
    rows = [row for r in results for row in r.rows]
    head = headline_method(run)
    residual_map = None
    for r in results:
        if head in r.residuals:
            residual_map = dict(r.residuals[head], method=head)
            break
    return ReproduceResult(rows, summarize(rows), run, (), head, residual_map, trials,
                           seed, workers, elapsed, [])


def _qmean(v: np.ndarray) -> float:
    # Quadratic mean over trials: E[RMS²] is exactly the floor², so this is what to compare.
    v = v[np.isfinite(v)]
    return float(math.sqrt(np.mean(v * v))) if v.size else math.nan


def summarize(rows: Sequence[dict[str, Any]], preset: str = "paper") -> list[dict[str, Any]]:
    """One row per (experiment, point, method), in the order the rows come.

    Columns: ``experiment, point, x, method, n_trials, n_failed, rms_px`` (quadratic mean of the
    trials' RMS), ``rms_sd_px``, ``floor_px``, ``rms_over_floor``, ``ratio_sd`` (the standard
    deviation that sampling alone gives ``rms_over_floor`` at this trial count: per trial
    ``RMS²/floor² ~ χ²(2N−P)/(2N−P)``, so about ``½ sqrt(2 / ((2N−P) T))``),
    ``optimum_rms_px``, ``rms_over_optimum`` (mean of the per-trial ratios), ``model_error_px``
    (quadratic mean), ``crb_px`` (its Cramér-Rao limit), ``model_error_over_crb``,
    ``success_rate``, ``converged_rate``, ``time_ms`` (median), ``paper_rms_px`` (or None),
    and the control-variate estimate of the expected RMS: ``rms_cv_px``, ``cv_over_floor``,
    ``cv_ratio_sd``.

    Control variate: a trial's simulated noise ε has ``E[|ε|²/N] = 2σ²`` exactly, and
    ``RMS² ≈ |ε|²/N − |Hε|²/N`` at the optimum (H: the projection onto the fitted directions),
    so ``RMS² − (|ε|²/N − 2σ²)`` is an unbiased estimate of ``E[RMS²]`` for any method whose
    sampling spread shrinks from χ²(2N−P) to about χ²(P): at N = 60 the sd of a 30-trial
    comparison with the floor falls from 1.2 % to about 0.4 %.  ``cv_ratio_sd`` is its empirical
    standard deviation (of ``rms_cv_px / floor``).  The plain ``rms_px`` is what the method did
    on these data sets; ``rms_cv_px`` estimates what it does on average.
    """
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["experiment"], r["point"], r["method"])].append(r)
    grid = grid_for_preset(preset)
    crb_cache: dict[tuple[int, float], float] = {}
    n_free = len(DEFAULT_FREE)
    out = []
    for (exp, point, method), g in groups.items():
        first = g[0]
        ok = [r for r in g if not r["error"]]
        col = lambda k: np.array([r[k] for r in ok], dtype=float)  # noqa: E731
        n, sigma = int(first["n_points"]), float(first["effective_noise_px"])
        key = (n, sigma)
        if key not in crb_cache:
            crb_cache[key] = grid.cramer_rao(layout_for(preset, n), sigma)
        crb = crb_cache[key]
        floor = float(first["floor_px"])
        rms = _qmean(col("rms_px"))
        me = _qmean(col("model_error_px"))
        dof = 2 * n - n_free
        cv2 = col("rms_px") ** 2 - (col("noise_ms_px2") - 2.0 * sigma**2)
        cv2 = cv2[np.isfinite(cv2)]
        rms_cv = math.sqrt(max(float(np.mean(cv2)), 0.0)) if cv2.size else math.nan
        # sd of sqrt(mean cv2) / floor by the delta method: sd(mean cv2) / (2 rms_cv floor).
        cv_sd = (0.5 * float(np.std(cv2, ddof=1)) / math.sqrt(cv2.size) / (rms_cv * floor)
                 if cv2.size > 1 and rms_cv > 0 else math.nan)
        out.append({
            "experiment": exp, "point": point, "x": first["x"], "method": method,
            "n_points": n, "effective_noise_px": sigma, "n_trials": len(g),
            "n_failed": len(g) - len(ok), "rms_px": rms,
            "rms_sd_px": float(np.std(col("rms_px"), ddof=1)) if len(ok) > 1 else math.nan,
            "floor_px": floor, "rms_over_floor": rms / floor,
            "ratio_sd": 0.5 * math.sqrt(2.0 / (dof * max(1, len(ok)))),
            "optimum_rms_px": _qmean(np.array([r["optimum_rms_px"] for r in g], dtype=float)),
            "rms_over_optimum": float(np.mean(col("rms_px") / col("optimum_rms_px")))
            if ok else math.nan,
            "model_error_px": me, "crb_px": crb, "model_error_over_crb": me / crb,
            "success_rate": float(np.mean([bool(r["success"]) for r in g])),
            "converged_rate": float(np.mean([bool(r["converged"]) for r in g])),
            "time_ms": float(np.median(col("time_ms"))) if ok else math.nan,
            "paper_rms_px": paper_value(exp, method, first["x"]
                                        if exp != "size" else int(first["x"])),
            "rms_cv_px": rms_cv, "cv_over_floor": rms_cv / floor, "cv_ratio_sd": cv_sd,
        })
    return out
