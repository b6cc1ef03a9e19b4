"""The front door: validate the input, build the problem, run a solver, wrap the result."""

from __future__ import annotations

import math
import time
from typing import Any, Iterable, Mapping

import numpy as np

from .data import LabData
from ..errors import InputError
from ..core import robust
from ..model import turntable
from ..model.parameters import INDEX, Parameters
from ..model.sensor import Sensor
from .problem import LabProblem
from ..core.result import CalibrationResult
from ..solvers import SOLVERS

#: Methods whose robust variant (an LM refinement of their least-squares answer) is still them.
ROBUST_METHODS = ("lm", "woa-lm")
#: Observed centroids may lie this far outside the detector (px) before they count as bad input.
OFF_DETECTOR_MARGIN_PX = 2.0


def calibrate(data: LabData, method: str = "woa-lm", *, sensor: Sensor | None = None,
              parameters: Parameters | None = None, free: Iterable[str] | None = None,
              seed: int | None = None, weights: Any = None,
              options: Mapping[str, Any] | None = None, loss: str = "linear",
              loss_scale: float | None = None) -> CalibrationResult:
    """Calibrate a star sensor from turntable data.

    Parameters
    ----------
    data : LabData
        Measured centroids and turntable angles.
    method : str
        A key of :data:`starcal.solvers.SOLVERS` (``"lm"``, ...).
    sensor : Sensor, optional
        Pixel size, resolution and nominal focal length (default: the paper's sensor).
    parameters : Parameters, optional
        Initial values, free flags and bounds; default :meth:`Parameters.nominal` of ``sensor``.
    free : iterable of str, optional
        Names of the parameters to estimate (overrides the flags in ``parameters``).
    seed : int, optional
        Seed for methods that draw random numbers (``numpy.random.default_rng(seed)``); when
        None one is drawn and recorded in ``result.seed``.
    weights : array_like, shape (N,), optional
        Per-position weights (1/σ; finite, > 0, only their ratios matter); by default 1/σ from
        ``data.sigma`` where present, else √n_frames where the positions average different
        numbers of frames.
    options : mapping, optional
        Passed to the solver (for LM: ``ftol``, ``xtol``, ``gtol``, ``c1``, ``growth``, ...).
    loss : {"linear", "huber", "cauchy"}
        ``"linear"`` is least squares; the others bound the pull of bad centroids
        (:mod:`starcal.core.robust`).  Outliers are flagged in ``result.flagged`` whatever the loss.
    loss_scale : float, optional
        Robust loss scale in px (default: 1.345 (huber) or 2.385 (cauchy) robust σ of a
        preliminary least-squares fit; :data:`starcal.core.robust.DEFAULT_SCALE_SIGMAS`).

    Returns
    -------
    CalibrationResult

    Raises
    ------
    InputError
        Unknown method, too few points, points behind the sensor or off the detector,
        duplicate positions, a degenerate layout.
    """
    if method not in SOLVERS:
        raise InputError(f"unknown method {method!r}; expected one of {', '.join(SOLVERS)}")
    if loss not in robust.LOSSES:
        raise InputError(f"unknown loss {loss!r}; expected one of {', '.join(robust.LOSSES)}")
    if loss != "linear" and method not in ROBUST_METHODS:
        # The robust stage is an LM refinement; it would turn WOA, Li or two-step into LM
        # under their own names.
        raise InputError(f"loss {loss!r} needs a method that ends in LM "
                         f"({' or '.join(ROBUST_METHODS)}), not {method!r}")
    sensor = sensor or Sensor()
    params = parameters if parameters is not None else Parameters.nominal(sensor)
    if free is not None:
        params = params.with_free(free)
    check_lab_data(data, sensor, params)
    weights, weight_source = default_weights(data, weights)
    problem = LabProblem(data, params, weights)
    solver = SOLVERS[method]
    if seed is None:  # draw one, so that the result can say which and be reproduced
        seed = int(np.random.SeedSequence().generate_state(1)[0])
    elif isinstance(seed, bool) or not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise InputError(f"seed must be a whole number >= 0, got {seed!r}")
    rng = np.random.default_rng(seed)
    x0 = params.pack()
    problem.residuals_and_jacobian(x0)  # loads the compiled kernels before the clock starts
    problem.residuals(x0)
    t0 = time.perf_counter()
    try:
        if loss == "linear":
            res = solver(problem, x0, rng=rng, **dict(options or {}))
        else:
            res, problem, loss_scale = robust.solve_robust(
                problem, solver, x0, loss=loss, loss_scale=loss_scale, rng=rng, options=options)
    except TypeError as e:  # an option the solver does not know
        raise InputError(f"method {method}: {e}") from None
    elapsed = time.perf_counter() - t0
    plain = problem.problem if loss != "linear" else problem  # the robust wrapper's inner one
    assessment = robust.assess(plain, res.x, data, loss)
    return CalibrationResult.from_solver(method, problem, sensor, res, elapsed,
                                         assessment=assessment, loss=loss,
                                         loss_scale=loss_scale, seed=int(seed),
                                         weight_source=weight_source)


def check_on_detector(x, y, sensor: Sensor, row_label, whose: str = "the",
                      hint: str = "; wrong --resolution?") -> None:
    """Raise :class:`InputError` naming the first centroid off the detector.

    Parameters
    ----------
    x, y : ndarray, shape (N,)
        Centroids, px.
    sensor : Sensor
    row_label : callable
        ``i -> str`` naming point ``i`` (file and line) in the message.
    whose, hint : str
        Words around the detector in the message ("the calibration's", a hint to append).
    """
    off = np.flatnonzero(~sensor.contains(x, y, OFF_DETECTOR_MARGIN_PX))
    if off.size:
        i = int(off[0])
        w, h = sensor.resolution_px
        raise InputError(f"{row_label(i)}: centroid ({x[i]:g}, {y[i]:g}) px is off {whose} "
                         f"{w}x{h} detector ({off.size} such point(s)){hint}")


def default_weights(data: LabData, weights: Any = None) -> tuple[np.ndarray | None, str | None]:
    """Per-position weights and where they come from.

    Given ones (checked) are ``"given"``; else 1/σ from the data, ``"sigma"``; else √n_frames
    where the positions average different numbers of frames, ``"frames"`` (a mean of n frames
    has σ/√n); else none.  Weights are relative: the covariance rule rescales by the residual
    variance.  The fit's ``sigma_px`` then means: a dimensionless scale of the given σ
    (given, sigma), the per-frame σ in px (frames: position i has ``sigma_px / √n_i``), or the
    per-position σ in px (none).

    Returns
    -------
    weights : ndarray, shape (N,), or None
    source : {"given", "sigma", "frames"} or None
    """
    n = len(data)
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        if w.shape != (n,):
            raise InputError(f"weights must have one value per position, shape ({n},); got "
                             f"shape {w.shape}")
        bad = np.flatnonzero(~(np.isfinite(w) & (w > 0)))
        if bad.size:
            raise InputError(f"weights must be finite and > 0; {data.row_label(int(bad[0]))} "
                             f"has {w[bad[0]]:g}")
        return w, "given"
    if data.sigma is not None:
        return 1.0 / data.sigma, "sigma"
    if data.n_frames is not None and np.ptp(data.n_frames) > 0:
        return np.sqrt(data.n_frames.astype(float)), "frames"
    return None, None


def check_lab_data(data: LabData, sensor: Sensor, params: Parameters) -> None:
    """Raise :class:`InputError` for data no calibration can use.

    Checks, in order: enough points for the free parameters; finite values; each centroid on
    the detector (within :data:`OFF_DETECTOR_MARGIN_PX`); no position behind the sensor (the
    beam more than 90° from the boresight at the nominal installation); no duplicate turntable
    positions; a layout that is not a single line.
    """
    n = len(data)
    p = params.n_free
    if p == 0:
        raise InputError("no parameter is free: nothing to calibrate")
    if 2 * n <= p:
        raise InputError(f"{data.source}: {n} positions give {2 * n} equations, too few for "
                         f"{p} free parameters (need more than {p // 2} positions)")
    for name in ("theta1", "theta2", "x", "y"):
        v = getattr(data, name)
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise InputError(f"{data.row_label(int(bad[0]))}: {name} is not a finite number")
    for name in ("theta1", "theta2"):
        bad = np.flatnonzero(np.abs(getattr(data, name)) > 2 * math.pi)
        if bad.size:
            i = int(bad[0])
            raise InputError(f"{data.row_label(i)}: turntable angle {name} = "
                             f"{math.degrees(getattr(data, name)[i]):g} deg is beyond ±360 deg")
    if data.sigma is not None:
        bad = np.flatnonzero(~(np.isfinite(data.sigma) & (data.sigma > 0)))
        if bad.size:
            raise InputError(f"{data.row_label(int(bad[0]))}: sigma must be finite and > 0")
    if data.n_frames is not None:
        bad = np.flatnonzero(data.n_frames < 1)
        if bad.size:
            raise InputError(f"{data.row_label(int(bad[0]))}: n_frames must be >= 1")
    check_on_detector(data.x, data.y, sensor, data.row_label)
    R_rot = turntable.turntable_rotation(data.theta1, data.theta2)
    v = params.values
    V = turntable.beam_in_sensor(R_rot, v[INDEX["phi1"]], v[INDEX["phi2"]], v[INDEX["phi3"]],
                                 v[INDEX["alpha"]], v[INDEX["beta"]]).V
    behind = np.flatnonzero(V[:, 2] <= math.cos(math.radians(89.0)))
    if behind.size:
        i = int(behind[0])
        raise InputError(f"{data.row_label(i)}: turntable angles ({math.degrees(data.theta1[i]):g}, "
                         f"{math.degrees(data.theta2[i]):g}) deg put the star behind the sensor "
                         "(more than 89 deg from the boresight)")
    key = np.round(np.column_stack([data.theta1, data.theta2]), 12)
    _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    if (counts > 1).any():
        k = int(np.flatnonzero(counts > 1)[0])
        dup = np.flatnonzero((key == key[first[k]]).all(axis=1))
        raise InputError(f"{data.row_label(int(dup[1]))}: duplicate turntable position "
                         f"(same angles as {data.row_label(int(dup[0]))}); average the frames "
                         "of a position, or give a 'position' column")
    xy = data.xy - data.xy.mean(axis=0)
    s = np.linalg.svd(xy, compute_uv=False)
    if s[0] == 0 or s[-1] <= 1e-3 * s[0]:
        raise InputError(f"{data.source}: all centroids lie on one line (or one point); "
                         "a calibration needs positions spread over the detector in both axes")
