"""Every method on the same data: the paper's Table 2 as it should be (RMS beside the floor).

:func:`compare` runs each method through the front door (:func:`starcal.lab.fit.calibrate`)
with the same data, parameters and seed and returns one :class:`ComparisonRow` per method;
:func:`format_table` renders them.  The CLI (``starcal compare``) only prints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np

from .core.result import CalibrationResult
from .errors import InputError
from .lab.data import LabData
from .lab.fit import calibrate, stated_noise
from .metrics import statistical_floor
from .model.cameras import get_camera_model
from .model.parameters import Parameters
from .model.sensor import Sensor
from .solvers import METHODS as _RECORDS

#: Every registered method, in the registry's order (ours first, then the paper's rivals).
METHODS = tuple(_RECORDS)


@dataclass
class ComparisonRow:
    """One method's line of the table.

    Attributes
    ----------
    method : str
    rms : float
        Reprojection RMS, px.
    rms_over_floor : float
        ``rms / floor`` (1 at the least-squares optimum on average; see :class:`Comparison`).
    time_s : float
        Wall time of the solve (one run).
    nfev, njev : int
        Residual evaluations (one per parameter vector) and Jacobians.
    converged : bool
        The method's own convergence claim (WOA never makes one: it spends a budget).
    believable : bool
        Converged and passed the diagnosis (:mod:`starcal.core.diagnosis`): a calibration to
        use.
    message : str
    result : CalibrationResult
    """

    method: str
    rms: float
    rms_over_floor: float
    time_s: float
    nfev: int
    njev: int
    converged: bool
    believable: bool
    message: str
    result: CalibrationResult = field(repr=False)


@dataclass
class Comparison:
    """The rows and the floor they are measured against.

    Attributes
    ----------
    rows : list of ComparisonRow
    floor : float
        ``σ sqrt((2N − P)/N)`` in px.
    sigma : float
        The σ used, px.
    floor_source : str
        Where σ came from: ``"given"``, ``"data"`` (the file's ``sigma_px``) or ``"estimated"``
        (the residual noise of the lowest-cost answer, which then has RMS/floor = 1 by
        construction: the other rows read as ratios to the best fit).
    n_points, n_free : int
    sigma_label : str
        The given σ as stated (per frame, with the per-position value it implies), or "".
    """

    rows: list[ComparisonRow]
    floor: float
    sigma: float
    floor_source: str
    n_points: int
    n_free: int
    sigma_label: str = ""


def compare(data: LabData, methods: Iterable[str] = METHODS, *, sensor: Sensor | None = None,
            parameters: Parameters | None = None, free: Iterable[str] | None = None,
            seed: int | None = 0, noise_px: float | None = None, weights: Any = None,
            options: Mapping[str, Mapping[str, Any]] | None = None) -> Comparison:
    """Calibrate ``data`` with each of ``methods`` and tabulate the results.

    Parameters
    ----------
    data : LabData
    methods : iterable of str
        Keys of :data:`starcal.solvers.METHODS`; default all of them, in its order.
    sensor, parameters, free, weights
        As for :func:`starcal.lab.fit.calibrate`; the same for every method.  ``parameters``
        name the camera model (:meth:`Parameters.for_lab_camera`); every method must take it.
    seed : int or None
        The same seed for every randomised method.
    noise_px : float, optional
        Known centroid σ of one frame, px, as for :func:`~starcal.lab.fit.calibrate` (a
        position that averages ``n`` frames has σ/√n): the floor's σ, and every method's
        results are held against it (a fit far above it is not believable).  Without it the
        file's ``sigma_px`` is used, and without that σ is estimated from the best fit.
    options : mapping of method -> mapping, optional
        Solver options per method.

    Returns
    -------
    Comparison
    """
    methods = list(methods)
    unknown = [m for m in methods if m not in _RECORDS]
    if unknown:
        raise InputError(f"unknown method {unknown[0]!r}; expected some of "
                         f"{', '.join(_RECORDS)}")
    if not methods:
        raise InputError("no method to compare")
    model = get_camera_model(getattr(parameters, "camera_model", None))
    refused = [m for m in methods if not model.accepts_method(m)]
    if refused:
        raise InputError(f"method {refused[0]!r} does not take the {model.name} camera model; "
                         f"it takes {', '.join(model.methods)}")
    if noise_px is not None and not (math.isfinite(noise_px) and noise_px > 0):
        raise InputError(f"noise must be a positive number of px, got {noise_px!r}")
    options = dict(options or {})
    results = [calibrate(data, m, sensor=sensor, parameters=parameters, free=free, seed=seed,
                         weights=weights, options=options.get(m), noise_px=noise_px)
               for m in methods]
    n, p = results[0].n_points, results[0].n_free
    label = ""
    if noise_px is not None:
        stated = stated_noise(data, noise_px)
        sigma, source, label = stated.rms_sigma_px, "given", stated.label
    elif data.sigma is not None:
        sigma, source = float(np.sqrt(np.mean(data.sigma ** 2))), "data"
    else:
        best = min(results, key=lambda r: r.cost)
        sigma, source = best.sigma_px, "estimated"
        if best.weight_source == "frames":  # per-frame σ: a position's is σ/√n_i
            sigma = best.sigma_px * math.sqrt(float(np.mean(1.0 / data.n_frames)))
    floor = statistical_floor(sigma, n, p)
    rows = [ComparisonRow(r.method, r.rms_px, r.rms_px / floor if floor > 0 else math.inf, r.time_s,
                          r.nfev, r.njev, r.converged, r.success, r.message, r)
            for r in results]
    return Comparison(rows, floor, sigma, source, n, p, label)


def format_table(comp: Comparison) -> str:
    """The comparison as a text table with a line on where the floor comes from."""
    head = (f"{'method':<9} {'RMS px':>10} {'RMS/floor':>10} {'time ms':>9} {'evals':>7} "
            f"{'Jacobians':>9}  converged")
    lines = [head, "-" * len(head)]
    for r in comp.rows:
        conv = ("yes" if r.believable else "yes, not believable" if r.converged else
                "NO" if _RECORDS[r.method].claims_convergence else "no (budget spent)")
        lines.append(f"{r.method:<9} {r.rms:10.5f} {r.rms_over_floor:10.4f} "
                     f"{r.time_s * 1e3:9.1f} {r.nfev:7d} {r.njev:9d}  {conv}")
    src = {"given": f"the given σ = {comp.sigma_label}" if comp.sigma_label else "the given σ",
           "data": "the file's sigma_px",
           "estimated": "σ estimated from the best fit (so the best row reads 1 by "
                        "construction; give --noise for the true floor)"}[comp.floor_source]
    lines.append("")
    lines.append(f"floor σ·sqrt((2N−P)/N) = {comp.floor:.5f} px with σ = {comp.sigma:.5f} px "
                 f"from {src}; N = {comp.n_points} positions, P = {comp.n_free}; times are "
                 "single runs")
    if any(r.method == "woa" for r in comp.rows):  # (what the paper's WOA numbers mean)
        lines.append("woa: the faithful WOA searches the whole default box (unknown sensor: φ3 "
                     "over the circle, principal point anywhere) with no local refinement; it "
                     "never claims convergence. Even a box 1/100 as wide centred on the truth "
                     "leaves it at 0.3-0.6 px at σ = 0.04 px.")
    return "\n".join(lines)
