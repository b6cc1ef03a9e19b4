"""``starcal compare``: run every method on the same data, print the table.

Calibrate lab CSV (MODEL.md §8) with each method and print RMS, RMS / statistical floor, time,
evaluations and convergence per method.
"""

from __future__ import annotations

from ..errors import InputError
# The parser's names without the science stack; run() imports the library (issue 20.1).
from ._names import CAMERA_MODELS, COMPARE_METHODS as METHODS
from ._common import (add_command, add_sensor_file_option, add_sensor_options, check_outputs,
                      check_sensor_options, make_folder, noise_option, nonneg_int,
                      sensor_and_parameters, warn)
from .calibrate import camera_parameters

#: ``--methods`` when not given: every method (those that take the camera model).
DEFAULT_METHODS = ",".join(METHODS)


def add_parser(sub) -> None:
    p = add_command(sub, "compare", __doc__)
    p.add_argument("data", metavar="DATA.csv", help="lab CSV: theta1_deg,theta2_deg,x_px,y_px")
    p.add_argument("--methods", default=DEFAULT_METHODS, metavar="NAMES",
                   help=f"comma-separated methods (of {', '.join(METHODS)})")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=0, help="seed for the randomised methods")
    p.add_argument("--noise", type=noise_option(), default=None, metavar="PX",
                   help="known centroid σ of one frame, px (a mean of n frames: σ/√n), for the floor and "
                   "each method's noise test (default: the file's sigma_px, "
                   "else estimated from the best fit)")
    p.add_argument("--camera-model", default=None, choices=list(CAMERA_MODELS),
                   help="the lens model (default brown); with another model the methods that "
                   "take it (default: all of those)")
    p.add_argument("--plot", metavar="DIR", help="folder for one residual map per method")
    add_sensor_options(p)
    add_sensor_file_option(p)
    p.set_defaults(run=run)


def run(args) -> int:
    from ..compare import METHODS, compare, format_table
    from ..io.labcsv import read_lab_csv
    from ..model.cameras import get_camera_model
    from ..solvers import METHODS as RECORDS

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise InputError(f"--methods: unknown method {bad[0]!r}; expected some of "
                         f"{', '.join(METHODS)}" if bad else "--methods: no method given")
    model = get_camera_model(args.camera_model)
    if args.methods == DEFAULT_METHODS:
        methods = [m for m in methods if model.accepts_method(m)]  # all that take the model
    refused = [m for m in methods if not model.accepts_method(m)]
    if refused:
        raise InputError(f"--methods: {refused[0]} does not take the {model.name} camera "
                         f"model; it takes {', '.join(model.methods)}")
    check_sensor_options(args)
    # The folder is checked now and created after the fits, so that bad input leaves none.
    check_outputs({"DATA.csv": args.data, "--sensor": args.sensor}, {},
                  folders={"--plot": args.plot})
    sensor, params = sensor_and_parameters(args)
    params = camera_parameters(args, sensor, params)
    data = read_lab_csv(args.data)
    comp = compare(data, methods, sensor=sensor, parameters=params,
                   seed=args.seed, noise_px=args.noise)
    print(format_table(comp))
    for r in comp.rows:
        if not r.converged and RECORDS[r.method].claims_convergence:
            warn(f"{r.method} DID NOT CONVERGE: {r.message}")
        elif r.converged and not r.believable:
            warn(f"{r.method} converged but is NOT BELIEVABLE: {r.result.diagnosis.causes[0]}")
    if args.plot:
        out = make_folder("--plot", args.plot)
        from ..plots import residual_map

        for r in comp.rows:
            png = out / f"residuals_{r.method}.png"
            residual_map(png, data.xy, r.result.residuals, sensor.resolution_px,
                         title=f"Residuals, {r.method}", rms=r.rms)
            print(f"wrote {png}")
    return 0
