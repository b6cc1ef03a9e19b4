"""``starcal calibrate``: fit a sensor to lab CSV and write the calibration JSON."""

from __future__ import annotations

import argparse

from ..calibrate import calibrate
from ..calibration import Calibration
from ..io.labcsv import read_lab_csv
from ..metrics import statistical_floor
from ..model.parameters import DEFAULT_FREE, PARAMETER_NAMES, Parameters
from ..solvers import SOLVERS
from ._common import add_sensor_options, positive_float, sensor_from_args, warn


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate from lab CSV",
                       description="Calibrate a star sensor from turntable data (lab CSV, "
                       "MODEL.md §8).  Prints the parameter table (value ± stderr) and the "
                       "RMS; writes the calibration JSON.  Exit code 2 for bad input, 3 when "
                       "the calibration did not converge (the JSON is still written, marked "
                       "\"converged\": false).",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("data", metavar="DATA.csv", help="lab CSV: theta1_deg,theta2_deg,x_px,y_px")
    p.add_argument("--method", choices=sorted(SOLVERS), default="lm", help="calibration method")
    add_sensor_options(p)
    p.add_argument("-o", "--output", metavar="JSON", help="calibration JSON to write")
    p.add_argument("--plot", metavar="PNG", help="residual map to write")
    p.add_argument("--seed", type=int, default=None, help="seed for randomised methods")
    p.add_argument("--noise", type=positive_float("--noise"), default=None, metavar="PX",
                   help="known centroid σ, px: prints the statistical floor beside the RMS")
    p.add_argument("--free", default=None, metavar="NAMES",
                   help="comma-separated parameters to estimate (default "
                   f"{','.join(DEFAULT_FREE)}; also {', '.join(n for n in PARAMETER_NAMES if n not in DEFAULT_FREE)})")
    p.add_argument("--ftol", type=float, default=None,
                   help="LM: stop on this relative change of the objective (paper: 0.01; "
                   "default 1e-12)")
    p.add_argument("--truth", metavar="JSON", help="true parameters (from simulate --truth), "
                   "printed beside the estimates")
    p.set_defaults(run=run)


def run(args) -> int:
    sensor = sensor_from_args(args)
    data = read_lab_csv(args.data)
    free = [s.strip() for s in args.free.split(",") if s.strip()] if args.free else None
    params = Parameters.nominal(sensor)
    options = {}
    if args.ftol is not None:
        options["ftol"] = args.ftol
    res = calibrate(data, args.method, sensor=sensor, parameters=params, free=free,
                    seed=args.seed, options=options)
    truth = Calibration.load(args.truth).parameters if args.truth else None
    print(res.table(truth))
    print()
    print(res.summary())
    if args.noise is not None:
        fl = statistical_floor(args.noise, res.n_points, res.n_free)
        print(f"statistical floor at σ = {args.noise:g} px: {fl:.5f} px; RMS / floor = "
              f"{res.rms / fl:.4f}")
    for a, b, c in res.strongly_correlated():
        print(f"note: {a} and {b} are strongly correlated ({c:+.3f}); the data barely separate them")
    for w in res.warnings:
        warn(w)
    if args.output:
        Calibration.from_result(res).save(args.output)
        print(f"wrote {args.output}")
    if args.plot:
        from ..plots import residual_map

        residual_map(args.plot, data.xy, res.residuals, sensor.resolution_px,
                     title=f"Residuals, {res.method}", rms=res.rms)
        print(f"wrote {args.plot}")
    if not res.success:
        warn(f"the calibration DID NOT CONVERGE: {res.message}")
        return 3
    return 0
