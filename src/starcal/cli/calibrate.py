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

import math
from typing import TYPE_CHECKING

from ..errors import InputError
# The parser's names without the science stack; run() imports the library (issue 20.1).
from ._names import (CAMERA_MODELS, DEFAULT_FREE, EXTRINSIC, FALSE_ALARM_RATE, INSTALLATION,
                     LM_LOOSE_FTOL, LOSSES, METHODS, NOISE_FALSE_ALARM, PARAMETER_NAMES,
                     describe)
from ._common import (add_command, add_sensor_file_option, add_sensor_options,
                      check_distinct_files, check_outputs, check_sensor_options, data_to_stdout,
                      is_stdout, noise_option, nonneg_int, parse_temperatures, positive_float,
                      sensor_and_parameters, warn, write_output)

if TYPE_CHECKING:
    from ..model.parameters import Parameters

#: Above this --ftol the LM fit may stop short of the least-squares optimum (MODEL.md §7).
LOOSE_FTOL = LM_LOOSE_FTOL


def add_parser(sub) -> None:
    p = add_command(sub, "calibrate", __doc__)
    p.add_argument("data", metavar="DATA.csv", nargs="+",
                   help="lab CSV: theta1_deg,theta2_deg,x_px,y_px; several files are sessions "
                   "of one camera, each its own mounting (its installation angles fitted on "
                   "their own), its temperature a '# temperature_c: 20.5' line or a "
                   "temperature_c column")
    p.add_argument("--thermal", default=None, metavar="NAMES",
                   help="sessions: parameters polynomial in temperature, comma-separated, "
                   "NAME or NAME:DEGREE (f,u0 linear; f:2 quadratic); each session needs a "
                   "temperature")
    p.add_argument("--per-session", default=None, metavar="NAMES",
                   help="sessions: camera parameters fitted in every session on its own")
    p.add_argument("--choose", default=None, metavar="NAMES",
                   help="sessions: for each of NAMES choose shared, linear in temperature or "
                   "per session by how well the other sessions predict one held out; prints "
                   "the table")
    p.add_argument("--temperatures", default=None, metavar="T1,T2,...",
                   help="sessions: each file's temperature, deg C, in the files' order (over "
                   "what the files say)")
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
    add_correction_option(p)
    p.set_defaults(run=run)


def add_correction_option(p) -> None:
    """``--correction``, shared by ``calibrate`` and ``calibrate-sky``."""
    p.add_argument("--correction", type=correction_option, default=None,
                   metavar="KIND", help="a correction on top of the camera model: none "
                   "(default), spline[:NxM] (a smoothed cubic B-spline surface of NxM control "
                   "points over the detector), s-curve (the centroid's A sin(2 pi phi) per "
                   "axis), spline[:NxM]+s-curve, or auto (each kept only where a 5-fold "
                   "held-out test finds it lowers the error significantly)")


def correction_option(text: str):
    """The argparse ``type`` of ``--correction``: a CorrectionSpec, one line if bad."""
    import argparse

    from ..core.correction_spec import parse_correction

    try:
        return parse_correction(text)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def run(args) -> int:
    with data_to_stdout(is_stdout(args.output)) as out:
        return _run(args, out)


def _run(args, out) -> int:
    from ..core.robust import check_loss_scale
    from ..io.labcsv import read_lab_csv
    from ..workflows.lab import calibrate_lab, calibrate_lab_sessions

    check_sensor_options(args)
    check_loss_scale(args.loss, args.loss_scale)
    sessions = (len(args.data) > 1 or args.thermal is not None or args.per_session is not None
                or args.temperatures is not None or args.choose is not None)
    if sessions and args.correction is not None and args.correction.kind != "none":
        raise InputError("--correction with sessions is not supported yet: calibrate one "
                         "session (one DATA.csv) with it")
    if sessions and args.cv is not None:
        raise InputError("--cv with sessions: each session is held out in turn instead "
                         "(leave-one-session-out, always computed)")
    # Before any work, so that a bad path never leaves some files written or an input lost.
    inputs = ({"DATA.csv": args.data[0]} if len(args.data) == 1 else
              {f"DATA.csv ({d})": d for d in args.data})
    check_outputs({**inputs, "--sensor": args.sensor, "--truth": args.truth},
                  {"-o": args.output, "--plot": args.plot, "--report": args.report},
                  stdout=("-o",))
    check_plot(args)
    sensor, params = sensor_and_parameters(args)
    params = camera_parameters(args, sensor, params)
    truth = load_truth(args.truth, sensor, params.camera_model) if args.truth else None
    free = names_option("--free", args.free)
    if sessions:
        outcome = calibrate_lab_sessions(
            read_sessions(args.data, args.temperatures), args.method, sensor=sensor,
            parameters=params, free=free, thermal=thermal_option(args.thermal),
            per_session=names_option("--per-session", args.per_session) or (),
            choose=names_option("--choose", args.choose) or (), seed=args.seed,
            ftol=args.ftol, loss=args.loss, loss_scale=args.loss_scale,
            noise_px=args.noise)
    else:
        outcome = calibrate_lab(read_lab_csv(args.data[0]), args.method, sensor=sensor,
                                parameters=params, free=free, seed=args.seed, ftol=args.ftol,
                                loss=args.loss, loss_scale=args.loss_scale,
                                noise_px=args.noise, cv_folds=args.cv,
                                correction=args.correction)
    res, cv = outcome.result, outcome.cv
    print(res.table(truth))
    print()
    print(res.summary())
    if sessions:
        print(sessions_text(res))
        if res.details.declarations:
            print(declarations_text(res.details.declarations))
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
    if outcome.correction is not None:
        print(outcome.correction.summary())
    for a, b, c in res.strongly_correlated():
        print(f"note: {a} and {b} are strongly correlated ({c:+.3f}); the data barely separate them")
    # After the fit, not before: an input error must stay the only line on stderr.
    for w in (*res.warnings, *outcome.warnings):
        warn(w)
    write_outputs(outcome, args, out)
    return exit_code(res, cv)


def names_option(opt: str, text: str | None) -> list[str] | None:
    """A comma-separated list of parameter names (``--free``, ``--per-session``); None where
    not given, [] where it names nothing (refused later as "no parameter is free")."""
    if text is None:
        return None
    names = [s.strip() for s in text.split(",")]
    if not any(names):
        return []
    if "" in names:
        raise InputError(f"{opt} {text!r}: an empty name (two commas, or one at an end); "
                         "give names separated by single commas")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"{opt} {text!r}: names {twice[0]!r} twice")
    return names


def thermal_option(text: str | None) -> dict[str, int]:
    """``--thermal f,u0:2``: each name and its degree (1 unless given)."""
    out: dict[str, int] = {}
    for item in names_option("--thermal", text) or []:
        name, _, deg = item.partition(":")
        try:
            d = int(deg) if deg else 1
        except ValueError:
            d = 0
        if d < 1:
            raise InputError(f"--thermal {item!r}: the degree after ':' must be a whole "
                             "number >= 1 (f:2 for quadratic)")
        out[name.strip()] = d
    return out


def read_sessions(paths: list[str], temperatures: str | None):
    """The sessions of the files (each its stem's name), their temperatures from the files or
    ``--temperatures``."""
    from pathlib import Path

    from ..io.labcsv import read_lab_session
    from ..sessions.data import Session, SessionsData

    check_distinct_files(paths)
    temps = read_temperatures(temperatures, len(paths))
    out = []
    stems = [Path(p).stem for p in paths]
    for k, p in enumerate(paths):
        data, t = read_lab_session(p)
        name = stems[k] if stems.count(stems[k]) == 1 else str(p)
        out.append(Session(name, data, temps[k] if temps is not None else t))
    return SessionsData(tuple(out))


def declarations_text(rows) -> str:
    """The table of :func:`starcal.sessions.select.select_declarations`, titled."""
    from ..sessions.select import declarations_table

    return ("how each parameter varies (held-out: leave-one-session-out; a richer option only "
            "where it predicts better by 2 standard errors):\n" + declarations_table(rows))


def read_temperatures(text: str | None, n: int) -> list[float] | None:
    """``--temperatures T1,T2,...``: one per file, deg C; None where not given."""
    return None if text is None else parse_temperatures("--temperatures", text, n)


def sessions_text(res) -> str:
    """The sessions table (temperature, positions, RMS, held-out RMS) and each thermal
    coefficient with its stderr, f also in ppm per deg C, and its largest pixel shift."""
    from ..sessions.details import thermal_shift_px
    from ..sessions.data import thermal_name

    d = getattr(res.details, "sessions", res.details)  # the sky's keeps them beside its images
    held = d.held_out_rms_px
    lines = [f"{'session':<24} {'T deg C':>8} {'points':>6} {'RMS px':>8} {'held-out':>8}"]
    for k, name in enumerate(d.names):
        t = d.temperatures_c[k]
        h = "-" if held is None or not math.isfinite(held[k]) else f"{held[k]:.4f}"
        lines.append(f"{name[:24]:<24} {'-' if t is None else f'{t:.2f}':>8} "
                     f"{int(d.points[k]):6d} {d.rms_px[k]:8.4f} {h:>8}")
    for n, deg in d.thermal.items():
        for j in range(1, deg + 1):
            key = thermal_name(n, j)
            c, se = res.params[key], res.stderr.get(key, math.nan)
            text = f"thermal {key} = {c:.6g} ± {se:.2g} {res.units[key]}"
            if j == 1 and n == "f":
                text += (f" = {c / res.params['f'] * 1e6:.3g} ± "
                         f"{se / res.params['f'] * 1e6:.2g} ppm/degC")
            if j == 1:
                text += f"; moves a star by up to {thermal_shift_px(res, n):.3g} px per degC"
            lines.append(text)
    if d.thermal:
        lines.append(f"(reference temperature T0 = {d.reference_temperature_c:.2f} deg C: "
                     "the parameters above are at T0)")
    return "\n".join(lines)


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
    import numpy as np

    from ..model.cameras import get_camera_model
    from ..model.parameters import Parameters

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
    from ..calibration import Calibration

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
                     pointing=outcome.pointing, correction=outcome.correction)
        print(f"wrote {args.report}")
