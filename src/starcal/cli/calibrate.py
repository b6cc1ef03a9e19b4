"""``starcal calibrate``: calibrate from lab CSV.

Calibrate a star sensor from turntable data (lab CSV, MODEL.md §8).  Prints the parameter table
(value ± stderr) and the RMS; writes the calibration JSON.  Exit code 2 for bad input, 3 when
the calibration did not converge or is not believable (systematic residuals, outliers that
decide the answer, parameters on their bounds, residuals far above a stated --noise: the JSON is
still written, marked "converged": false).  Positions whose residual exceeds t(N) robust σ are listed as outliers (and in the
JSON), t chosen so that pure noise has any position flagged with probability 0.01 (t ≈ 4.6 at
60-200 positions); --loss huber or cauchy keeps them from pulling the fit.
"""

from __future__ import annotations

import numpy as np

from ..calibration import Calibration
from ..core.diagnosis import NOISE_FALSE_ALARM
from ..core.robust import FALSE_ALARM_RATE, LOSSES
from ..errors import InputError
from ..io.labcsv import read_lab_csv
from ..model.cameras import CAMERA_MODELS, get_camera_model
from ..model.parameters import DEFAULT_FREE, EXTRINSIC, INSTALLATION, PARAMETER_NAMES, Parameters
from ..solvers import METHODS, describe
from ..solvers.lm import LOOSE_FTOL as LM_LOOSE_FTOL
from ..workflows.lab import calibrate_lab
from ._common import (add_command, add_sensor_file_option, add_sensor_options, check_outputs,
                      check_sensor_options, data_to_stdout, is_stdout, noise_option, nonneg_int,
                      positive_float, sensor_and_parameters, warn, write_output)

#: Above this --ftol the LM fit may stop short of the least-squares optimum (MODEL.md §7).
LOOSE_FTOL = LM_LOOSE_FTOL


def add_parser(sub) -> None:
    p = add_command(sub, "calibrate", __doc__)
    p.add_argument("data", metavar="DATA.csv", help="lab CSV: theta1_deg,theta2_deg,x_px,y_px")
    p.add_argument("--method", choices=list(METHODS), default="woa-lm",
                   help=f"calibration method ({describe(METHODS)})")
    add_sensor_options(p)
    add_sensor_file_option(p)
    p.add_argument("--loss", choices=LOSSES, default="linear",
                   help="linear: least squares; huber, cauchy: robust against bad centroids")
    p.add_argument("--loss-scale", type=positive_float("--loss-scale"), default=None,
                   metavar="PX", help="robust loss scale in px (default: 1.345 (huber) or 2.385 "
                   "(cauchy) robust σ of a preliminary least-squares fit)")
    p.add_argument("--cv", type=int, default=None, metavar="K",
                   help="also report the K-fold cross-validated reprojection error")
    p.add_argument("--report", metavar="HTML", help="self-contained HTML report to write")
    p.add_argument("-o", "--output", metavar="JSON", help="calibration JSON to write")
    p.add_argument("--plot", metavar="PNG", help="residual map to write")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=None,
                   help="seed for randomised methods (default: one drawn and written in the "
                   "JSON)")
    p.add_argument("--noise", type=noise_option(), default=None, metavar="PX",
                   help="known centroid σ per frame and axis, px (a position averaging n_frames "
                   "frames has σ/√n): prints the statistical floor beside the RMS, and a fit "
                   "whose residuals are far above it is not believable (exit 3; χ² bound at a "
                   f"false-alarm rate of {NOISE_FALSE_ALARM:g} per calibration)")
    p.add_argument("--camera-model", default=None, choices=list(CAMERA_MODELS),
                   help="the lens model (default brown: MODEL.md §3 in mm); another model's "
                   "parameters are its own in pixel units (f in px) and phi1, phi2, phi3, "
                   "alpha, beta (methods: lm, woa, woa-lm)")
    p.add_argument("--free", default=None, metavar="NAMES",
                   help="comma-separated parameters to estimate (default "
                   f"{','.join(DEFAULT_FREE)}; also {', '.join(n for n in PARAMETER_NAMES if n not in DEFAULT_FREE)}; "
                   "with --camera-model: the model's parameters and "
                   f"{', '.join(EXTRINSIC)}, default all but {', '.join(n for n in EXTRINSIC if n not in INSTALLATION)})")
    p.add_argument("--ftol", type=positive_float("--ftol"), default=None,
                   help="LM: stop on this relative change of the objective (paper: 0.01, too "
                   f"loose: a warning above {LOOSE_FTOL:g}; default 1e-12)")
    p.add_argument("--truth", metavar="JSON", help="true parameters (from simulate --truth), "
                   "printed beside the estimates")
    p.set_defaults(run=run)


def run(args) -> int:
    with data_to_stdout(is_stdout(args.output)) as out:
        return _run(args, out)


def _run(args, out) -> int:
    check_sensor_options(args)
    if args.loss_scale is not None and args.loss == "linear":
        raise InputError("--loss-scale needs a robust --loss (huber or cauchy)")
    # Before any work, so that a bad path never leaves some files written or an input lost.
    check_outputs({"DATA.csv": args.data, "--sensor": args.sensor, "--truth": args.truth},
                  {"-o": args.output, "--plot": args.plot, "--report": args.report},
                  stdout=("-o",))
    check_plot(args)
    sensor, params = sensor_and_parameters(args)
    params = camera_parameters(args, sensor, params)
    truth = load_truth(args.truth, sensor, params.camera_model) if args.truth else None
    data = read_lab_csv(args.data)
    free = None if args.free is None else [s.strip() for s in args.free.split(",")]
    if free is not None and not any(free):
        free = []  # nothing named: refused below as "no parameter is free"
    if free:
        if "" in free:
            raise InputError(f"--free {args.free!r}: an empty name (two commas, or one at an "
                             "end); give names separated by single commas")
        twice = sorted({n for n in free if free.count(n) > 1})
        if twice:
            raise InputError(f"--free {args.free!r}: names {twice[0]!r} twice")
    outcome = calibrate_lab(data, args.method, sensor=sensor, parameters=params, free=free,
                            seed=args.seed, ftol=args.ftol, loss=args.loss,
                            loss_scale=args.loss_scale, noise_px=args.noise, cv_folds=args.cv)
    res, cv = outcome.result, outcome.cv
    print(res.table(truth))
    print()
    print(res.summary())
    if outcome.floor is not None:
        fl = outcome.floor
        print(f"statistical floor at σ = {fl.label}: {fl.floor_px:.5f} px; RMS / floor = "
              f"{fl.ratio:.4f}")
        if fl.test is not None:
            print(f"noise test: {fl.test.describe()}")
    print(outcome.pointing.summary())
    if res.loss != "linear":
        print(f"loss {res.loss}, scale {res.loss_scale:.4g} px")
    print_outliers(res)
    if cv is not None:
        print(cv.summary())
    for a, b, c in res.strongly_correlated():
        print(f"note: {a} and {b} are strongly correlated ({c:+.3f}); the data barely separate them")
    # After the fit, not before: an input error must stay the only line on stderr.
    for w in (*res.warnings, *outcome.warnings):
        warn(w)
    write_outputs(outcome, args, out)
    return exit_code(res, cv)


def exit_code(res, cv=None) -> int:
    """0, or 3 (with one line on stderr) for a fit that did not converge or is not believable."""
    if res.success and (cv is None or cv.converged):
        return 0
    if not res.converged:
        warn(f"the calibration DID NOT CONVERGE: {res.message}")
    elif not res.success:
        warn("the calibration converged but is NOT BELIEVABLE (see the warnings above); "
             "the JSON says \"converged\": false")
    else:
        warn("some cross-validation folds DID NOT CONVERGE")
    return 3


def camera_parameters(args, sensor, params: Parameters) -> Parameters:
    """The start of a ``--camera-model`` fit: :func:`lab_start` of ``args.camera_model``."""
    return lab_start(args.camera_model, sensor, params, args.sensor)


def lab_start(camera_model: str | None, sensor, params: Parameters,
              sensor_file: str | None = None) -> Parameters:
    """The nominal lab parameters of a camera model: ``params`` (Brown's in mm, from the
    sensor options or ``sensor_file``) for brown, else :meth:`Parameters.for_lab_camera` of
    ``sensor``.  A ``--sensor`` file's ``[parameters]`` are Brown's in mm: refused with
    another model rather than ignored."""
    model = get_camera_model(camera_model)
    if model.name == "brown":
        return params
    if sensor_file:
        nominal = Parameters.nominal(sensor)
        same = (np.array_equal(params.values, nominal.values)
                and np.array_equal(params.lower, nominal.lower)
                and np.array_equal(params.upper, nominal.upper)
                and np.array_equal(params.free, nominal.free))
        if not same:
            raise InputError(f"--sensor {sensor_file}: its [parameters] are the brown model's "
                             f"(in mm), not the {model.name} camera model's; keep only its "
                             "[sensor] section and name the free parameters with --free")
    return Parameters.for_lab_camera(model, sensor)


def load_truth(path, sensor, camera_model: str = "brown") -> dict[str, float]:
    """The true parameters of ``--truth``, refused unless in the units of a lab fit of
    ``camera_model`` on ``sensor``."""
    cal = Calibration.load(path)
    if cal.kind != "lab" or tuple(cal.sensor.pixel_size_mm) != tuple(sensor.pixel_size_mm):
        raise InputError(f"--truth {path}: a {cal.kind} calibration with pixels of "
                         f"{cal.sensor.pixel_size_mm[0]:g} mm; this fit's parameters are in mm "
                         f"on {sensor.pixel_size_mm[0]:g} mm pixels, so they cannot be compared")
    if cal.camera_model != camera_model:
        raise InputError(f"--truth {path}: parameters of the {cal.camera_model} camera model; "
                         f"this fit's are of {camera_model}, so they cannot be compared")
    return cal.parameters


def print_outliers(res) -> None:
    """List the flagged points of a fit (lab or sky) on stdout."""
    noun = res.data.point_noun
    if res.outliers:
        print(f"outliers: {len(res.outliers)} {noun}(s) beyond {res.outlier_threshold:.3g} robust σ "
              f"({res.robust_sigma_px:.4g} px):")
        for o in res.outliers:
            print(f"  {o.describe()}")
    else:
        print(f"outliers: none beyond {res.outlier_threshold:.3g} robust σ "
              f"({res.robust_sigma_px:.4g} px; false-alarm rate {FALSE_ALARM_RATE:g} per data set)")


def check_plot(args) -> None:
    """An unknown ``--plot`` suffix is refused now, not after the fit."""
    if args.plot:
        from ..plots import image_format

        image_format(args.plot, "--plot")


def write_outputs(outcome, args, out) -> None:
    """The files a calibration command writes from its
    :class:`~starcal.workflows.CalibrationOutcome`: ``-o`` JSON (``-``: the data stream
    ``out``), ``--plot`` figure, ``--report`` HTML; from ``calibrate-sky --images`` both hold
    the record of how the stars were found."""
    res = outcome.result
    if args.output:
        write_output(args.output, outcome.calibration.to_json(), out)
        if not is_stdout(args.output):
            print(f"wrote {args.output}")
    if args.plot:
        from ..plots import residual_map

        residual_map(args.plot, res.data.xy, res.residuals, res.sensor.resolution_px,
                     title=f"Residuals, {res.method}", rms=res.rms_px, flagged=res.flagged)
        print(f"wrote {args.plot}")
    if args.report:
        from ..reports.calibration import write_report

        write_report(args.report, res, cv=outcome.cv, selection=outcome.selection,
                     images=None if outcome.images is None else outcome.images.as_json(),
                     pointing=outcome.pointing)
        print(f"wrote {args.report}")
