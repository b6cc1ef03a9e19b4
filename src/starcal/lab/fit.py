"""The laboratory front door: validate turntable data, build the problem, hand it to the runner.

The camera model is taken by name (``camera_model``): Brown is the lab's own mm model
(:class:`~starcal.lab.problem.LabProblem`), any other registered model is fitted in pixel
units with the same turntable geometry (:class:`~starcal.lab.camera_problem.CameraLabProblem`).
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

import numpy as np

from ..core.checks import (check_equations, check_finite, check_on_detector, check_sigma,
                           check_noise_px, default_weights, quiet_numpy, require_names,
                           require_type,
                           spread_in_two_dimensions)
from ..core.diagnosis import StatedNoise
from ..core.result import CalibrationResult
from ..core.runner import run
from ..errors import InputError
from ..model import turntable
from ..model.cameras import get_camera_model
from ..model.parameters import Parameters
from ..model.sensor import Sensor
from ..solvers import get_method
from .camera_problem import lab_problem
from .data import LabData


@quiet_numpy
def calibrate(data: LabData, method: str = "woa-lm", *, sensor: Sensor | None = None,
              parameters: Parameters | None = None, free: Iterable[str] | None = None,
              seed: int | None = None, weights: Any = None,
              options: Mapping[str, Any] | None = None, loss: str = "linear",
              loss_scale: float | None = None, noise_px: float | None = None,
              camera_model: str | None = None) -> CalibrationResult:
    """Calibrate a star sensor from turntable data.

    Parameters
    ----------
    data : LabData
        Measured centroids and turntable angles.
    method : str
        A key of :data:`starcal.solvers.METHODS` (``"woa-lm"``, ``"lm"``, ...).
    sensor : Sensor, optional
        Pixel size, resolution and nominal focal length (default: the paper's sensor).
    parameters : Parameters, optional
        Initial values, free flags and bounds; default :meth:`Parameters.nominal` of ``sensor``
        (Brown), :meth:`Parameters.for_lab_camera` for another ``camera_model``.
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
        (:mod:`starcal.core.robust`).  Outliers are flagged in ``result.flagged`` whatever the
        loss.
    loss_scale : float, optional
        Robust loss scale in px (default: 1.345 (huber) or 2.385 (cauchy) robust σ of a
        preliminary least-squares fit; :data:`starcal.core.robust.DEFAULT_SCALE_SIGMAS`).
    noise_px : float, optional
        The known centroid σ per frame and axis, px (a position averaging n frames has
        σ/√n).  The residuals are then held against it (χ² at a false-alarm rate of
        :data:`~starcal.core.diagnosis.NOISE_FALSE_ALARM` per calibration): a fit far above
        it is not a success.
    camera_model : str, optional
        A :data:`~starcal.model.cameras.CAMERA_MODELS` name; default that of ``parameters``
        where given, else ``"brown"`` (MODEL.md §3, in mm: the lab's own model, unchanged).
        Another model's parameters are its own in pixel units (f in px) and the angles
        ``phi1, phi2, phi3, alpha, beta`` (rad).

    Returns
    -------
    CalibrationResult

    Raises
    ------
    InputError
        Unknown method, too few points, points behind the sensor or off the detector,
        duplicate positions, a degenerate layout; a ``noise_px`` that is not finite and > 0;
        an unknown camera model, one that ``parameters`` are not of, or a method that does not
        take it (``CameraModel.methods``: Li and two-step are Brown's).
    """
    require_type(data, LabData, "calibrate(data)")
    check_noise_px(noise_px)
    if free is not None:
        free = require_names(free, "calibrate(free)")
    sensor = sensor or Sensor()
    params = lab_parameters(sensor, parameters, camera_model)
    model = get_camera_model(params.camera_model)
    record = get_method(method)
    if not model.accepts_method(record.name):
        raise InputError(f"method {record.name} does not take the {model.name} camera model; "
                         f"it takes {', '.join(model.methods)}")
    if free is not None:
        params = params.with_free(free)
    rotations = check_lab_data(data, sensor, params)
    weights, weight_source = default_weights(data, weights)
    problem = lab_problem(data, params, weights, sensor=sensor, rotations=rotations)
    return run(problem, method, seed=seed, options=options, loss=loss, loss_scale=loss_scale,
               weight_source=weight_source, noise=stated_noise(data, noise_px))


def lab_parameters(sensor: Sensor, parameters: Parameters | None = None,
                   camera_model: str | None = None) -> Parameters:
    """The start of a lab fit: ``parameters`` where given (they must be of ``camera_model``,
    where that is given too), else the nominal ones of ``sensor`` for ``camera_model``
    (:meth:`Parameters.nominal` for Brown, :meth:`Parameters.for_lab_camera` otherwise)."""
    if parameters is not None:
        if camera_model is not None and get_camera_model(camera_model).name != \
                parameters.camera_model:
            raise InputError(f"camera model {camera_model}, but the parameters given are of "
                             f"the {parameters.camera_model} model")
        return parameters
    model = get_camera_model(camera_model)
    if model.name == "brown":
        return Parameters.nominal(sensor)
    return Parameters.for_lab_camera(model, sensor)


def stated_noise(data: LabData, noise_px: float | None) -> StatedNoise | None:
    """The per-position σ of a per-frame ``noise_px`` (σ/√n_frames where the data count
    frames), or None."""
    if noise_px is None:
        return None
    return StatedNoise.per_frame(noise_px, len(data), data.n_frames)


def check_lab_data(data: LabData, sensor: Sensor, params: Parameters, *,
                   n_free: int | None = None) -> np.ndarray:
    """Raise :class:`InputError` for data no calibration can use.

    Checks, in order: enough points for the free parameters; finite values; angles within
    ±360°; σ and frame counts; each centroid on the detector (within
    :data:`~starcal.core.checks.OFF_DETECTOR_MARGIN_PX`); no position behind the sensor (the
    beam more than 89° from the boresight at the nominal installation); no duplicate turntable
    positions; a layout that is not a single line.  ``n_free`` overrides the parameters'
    count for the first check (0: skip it; a session of a joint fit, whose equations are
    counted over all sessions).

    Returns
    -------
    ndarray, shape (N, 3, 3)
        The turntable rotations of the positions (:func:`starcal.model.turntable.
        turntable_rotation`), computed for the check behind the sensor: the problem reuses
        them (``lab_problem(..., rotations=...)``).
    """
    n = params.n_free if n_free is None else n_free
    if n_free is None or n:  # (no parameter free at all is refused here too)
        check_equations(data, n, f" (need more than {n // 2} positions)")
    check_finite(data, ("theta1", "theta2", "x", "y"))
    for name in ("theta1", "theta2"):
        bad = np.flatnonzero(np.abs(getattr(data, name)) > 2 * math.pi)
        if bad.size:
            i = int(bad[0])
            raise InputError(f"{data.row_label(i)}: turntable angle {name} = "
                             f"{math.degrees(getattr(data, name)[i]):g} deg is beyond ±360 deg")
    check_sigma(data)
    if data.n_frames is not None:
        bad = np.flatnonzero(data.n_frames < 1)
        if bad.size:
            raise InputError(f"{data.row_label(int(bad[0]))}: n_frames must be >= 1")
    check_on_detector(data.x, data.y, sensor, data.row_label)
    R_rot = turntable.turntable_rotation(data.theta1, data.theta2)
    # The beam's boresight component only (turntable.beam_in_sensor's third column).
    w = R_rot @ turntable.beam_direction(params["alpha"], params["beta"])  # moving frame
    Vz = w @ turntable.installation_rotation(params["phi1"], params["phi2"], params["phi3"])[2]
    behind = np.flatnonzero(Vz <= math.cos(math.radians(89.0)))
    if behind.size:
        i = int(behind[0])
        raise InputError(f"{data.row_label(i)}: turntable angles ({math.degrees(data.theta1[i]):g}, "
                         f"{math.degrees(data.theta2[i]):g}) deg put the star behind the sensor "
                         "(more than 89 deg from the boresight)")
    # Duplicates by sorting (np.unique with axis=0 costs more than the whole LM fit).
    t1, t2 = np.round(data.theta1, 12), np.round(data.theta2, 12)
    order = np.lexsort((t2, t1))
    same = np.flatnonzero((np.diff(t1[order]) == 0) & (np.diff(t2[order]) == 0))
    if same.size:
        dup = np.flatnonzero((t1 == t1[order[same[0]]]) & (t2 == t2[order[same[0]]]))
        raise InputError(f"{data.row_label(int(dup[1]))}: duplicate turntable position "
                         f"(same angles as {data.row_label(int(dup[0]))}); average the frames "
                         "of a position, or give a 'position' column")
    if not spread_in_two_dimensions(data.xy):
        raise InputError(f"{data.source}: all centroids lie on one line (or one point); "
                         "a calibration needs positions spread over the detector in both axes")
    return R_rot


__all__ = ["calibrate", "check_lab_data", "lab_parameters", "stated_noise"]
