"""``starcal calibrate``: fit a sensor to lab CSV and write the calibration JSON."""

from __future__ import annotations

import dataclasses

from ..calibrate import calibrate
from ..calibration import Calibration
from ..errors import InputError
from ..io.labcsv import read_lab_csv
from ..metrics import statistical_floor
from ..model.parameters import DEFAULT_FREE, PARAMETER_NAMES, Parameters
from ..robust import FLAG_THRESHOLD, LOSSES
from ..solvers import SOLVERS
from ._common import (HelpFormatter, add_sensor_options, check_outputs, data_to_stdout, is_stdout,
                      nonneg_int, positive_float, sensor_from_args, warn, write_output)

#: Above this --ftol the LM fit may stop short of the least-squares optimum (MODEL.md §7: the
#: paper's ε = 0.01 is far too loose to reach the statistical floor).
LOOSE_FTOL = 1e-6


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate from lab CSV",
                       description="Calibrate a star sensor from turntable data (lab CSV, "
                       "MODEL.md §8).  Prints the parameter table (value ± stderr) and the "
                       "RMS; writes the calibration JSON.  Exit code 2 for bad input, 3 when "
                       "the calibration did not converge (the JSON is still written, marked "
                       "\"converged\": false).  Positions whose residual exceeds "
                       f"{FLAG_THRESHOLD:g} robust σ are listed as outliers (and in the JSON); "
                       "--loss huber or cauchy keeps them from pulling the fit.",
                       formatter_class=HelpFormatter)
    p.add_argument("data", metavar="DATA.csv", help="lab CSV: theta1_deg,theta2_deg,x_px,y_px")
    p.add_argument("--method", choices=sorted(SOLVERS), default="woa-lm", help="calibration method")
    add_sensor_options(p)
    p.add_argument("--sensor", metavar="TOML", help="sensor description file (pixel size, "
                   "resolution, nominal values, free parameters, bounds); excludes "
                   "--pixel-size, --resolution, --focal-length.  Example: "
                   "src/starcal/examples/sensor.toml")
    p.add_argument("--loss", choices=LOSSES, default="linear",
                   help="linear: least squares; huber, cauchy: robust against bad centroids")
    p.add_argument("--loss-scale", type=positive_float("--loss-scale"), default=None,
                   metavar="PX", help="robust loss scale in px (default: 1.345 (huber) or 2.385 "
                   "(cauchy) robust σ of a preliminary least-squares fit)")
    p.add_argument("--cv", type=int, default=None, metavar="K",
                   help="also report the K-fold cross-validated reprojection error")
    p.add_argument("--report", metavar="HTML", help="self-contained HTML report to write")
    p.add_argument("-o", "--output", metavar="JSON", help="calibration JSON to write (- for "
                   "standard output; the table then goes to standard error)")
    p.add_argument("--plot", metavar="IMAGE", help="residual map to write, in the format its "
                   "suffix names (.png, .jpg, .pdf, .svg, ...; PNG without one)")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=None,
                   help="seed for randomised methods (default: one drawn and written in the "
                   "JSON)")
    p.add_argument("--noise", type=positive_float("--noise"), default=None, metavar="PX",
                   help="known centroid σ, px: prints the statistical floor beside the RMS")
    p.add_argument("--free", default=None, metavar="NAMES",
                   help="comma-separated parameters to estimate (default "
                   f"{','.join(DEFAULT_FREE)}; also {', '.join(n for n in PARAMETER_NAMES if n not in DEFAULT_FREE)})")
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
    if args.sensor and any(getattr(args, a) is not None
                           for a in ("pixel_size", "resolution", "focal_length")):
        raise InputError("--sensor describes the sensor: give it without --pixel-size, "
                         "--resolution or --focal-length")
    if args.loss_scale is not None and args.loss == "linear":
        raise InputError("--loss-scale needs a robust --loss (huber or cauchy)")
    # Before any work, so that a bad path never leaves some files written or an input lost.
    check_outputs({"DATA.csv": args.data, "--sensor": args.sensor, "--truth": args.truth},
                  {"-o": args.output, "--plot": args.plot, "--report": args.report},
                  stdout=("-o",))
    if args.plot:
        from ..plots import image_format

        image_format(args.plot, "--plot")  # an unknown suffix now, not after the fit
    # Read now: a missing or bad --truth must not cost a whole fit first.
    truth = Calibration.load(args.truth).parameters if args.truth else None
    if args.sensor:
        from ..io.sensor_toml import read_sensor_toml

        desc = read_sensor_toml(args.sensor)
        sensor, params = desc.sensor, desc.parameters
    else:
        sensor = sensor_from_args(args)
        params = Parameters.nominal(sensor)
    data = read_lab_csv(args.data)
    if args.cv is not None and not 2 <= args.cv <= len(data):
        raise InputError(f"--cv {args.cv}: K must be from 2 to {len(data)} (the number of "
                         "positions)")
    free = None if args.free is None else [s.strip() for s in args.free.split(",") if s.strip()]
    options = {}
    if args.ftol is not None:
        # --ftol is LM's stopping rule: woa-lm passes it to its LM probes; pure WOA has none.
        if args.method == "woa":
            raise InputError("--ftol is LM's stopping rule; method woa has no LM stage")
        options = ({"lm_options": {"ftol": args.ftol}} if args.method == "woa-lm"
                   else {"ftol": args.ftol})
    res = calibrate(data, args.method, sensor=sensor, parameters=params, free=free,
                    seed=args.seed, options=options, loss=args.loss, loss_scale=args.loss_scale)
    cv = None
    if args.cv is not None:
        from ..validation import cross_validate

        cv = cross_validate(data, args.cv, args.method, seed=res.seed, full=res,
                            sensor=sensor, parameters=params, free=free, options=options,
                            loss=args.loss, loss_scale=res.loss_scale)
    print(res.table(truth))
    print()
    print(res.summary())
    if args.noise is not None:
        fl = statistical_floor(args.noise, res.n_points, res.n_free)
        print(f"statistical floor at σ = {args.noise:g} px: {fl:.5f} px; RMS / floor = "
              f"{res.rms / fl:.4f}")
    if res.loss != "linear":
        print(f"loss {res.loss}, scale {res.loss_scale:.4g} px")
    if res.outliers:
        print(f"outliers: {len(res.outliers)} position(s) beyond {FLAG_THRESHOLD:g} robust σ "
              f"({res.robust_sigma_px:.4g} px):")
        for o in res.outliers:
            where = f"line {o.line}" if o.line is not None else f"position {o.index}"
            print(f"  {where}: theta ({o.theta1_deg:.6g}, {o.theta2_deg:.6g}) deg, "
                  f"centroid ({o.x_px:.3f}, {o.y_px:.3f}) px, residual "
                  f"{o.residual_px:.4g} px = {o.residual_sigma:.3g} σ")
    else:
        print(f"outliers: none beyond {FLAG_THRESHOLD:g} robust σ ({res.robust_sigma_px:.4g} px)")
    if cv is not None:
        print(cv.summary())
    for a, b, c in res.strongly_correlated():
        print(f"note: {a} and {b} are strongly correlated ({c:+.3f}); the data barely separate them")
    for w in res.warnings:
        warn(w)
    if args.ftol is not None and args.ftol > LOOSE_FTOL:
        # After the fit, not before: an input error must stay the only line on stderr.
        warn(f"--ftol {args.ftol:g} is loose: the fit may stop short of the least-squares "
             f"optimum (use <= {LOOSE_FTOL:g}; MODEL.md §7)")
    if args.output:
        cal = Calibration.from_result(res)
        if cv is not None:
            cal = dataclasses.replace(cal, extra={**cal.extra, "cross_validation": {
                "k": cv.k, "rms_px": cv.rms, "expected_rms_px": cv.expected_rms,
                "fold_rms_px": [float(v) for v in cv.fold_rms]}})
        write_output(args.output, cal.to_json(), out)
        if not is_stdout(args.output):
            print(f"wrote {args.output}")
    if args.plot:
        from ..plots import residual_map

        residual_map(args.plot, data.xy, res.residuals, sensor.resolution_px,
                     title=f"Residuals, {res.method}", rms=res.rms, flagged=res.flagged)
        print(f"wrote {args.plot}")
    if args.report:
        from ..reports.calibration import write_report

        write_report(args.report, res, data, cv=cv, source=args.data)
        print(f"wrote {args.report}")
    if not res.success:
        warn(f"the calibration DID NOT CONVERGE: {res.message}")
        return 3
    return 0
