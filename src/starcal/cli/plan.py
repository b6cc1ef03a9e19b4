"""``starcal plan``: turntable positions worth measuring (positions CSV).

Plan the turntable angles (theta1_deg, theta2_deg) of a calibration session with a star
simulator, aimed through the nominal values of a sensor description (--sensor) or of a prior lab
calibration (--calibration; with --sensor too, its values and the description's free
parameters). Every registered camera model plans: a calibration's own (--camera-model NAME with
--sensor alone: that model's nominal values). --design even (default) is the even grid of
starcal simulate; --design optimal chooses the positions that minimise the mean relative
pointing uncertainty over the detector, predicted from the Jacobian at the nominal values
(Cramér-Rao at --noise). Prints each design's predicted mean and worst relative uncertainty and,
for the optimal design, the smallest number of its positions that matches the even grid. The CSV
also gives where the star should land (target_x_px, target_y_px); starcal simulate --positions
simulates it. Exit code 2 for bad input (nothing is written then).
"""

from __future__ import annotations

import math
import shlex
from typing import TYPE_CHECKING

from ..errors import InputError
# The parser's names without the science stack; run() imports the library (issue 20.1).
from ._names import CAMERA_MODELS, DEFAULT_CAMERA_MODEL, DEFAULT_FREE, DEFAULT_MARGIN, DESIGNS
from ._common import (add_command, add_force_option, check_outputs, data_to_stdout, is_stdout,
                      load_calibration, positive_float, positive_int, warn, write_output)
from .calibrate import lab_start

if TYPE_CHECKING:
    from ..lab.plan import Plan, Planner
    from ..model.parameters import Parameters

#: Memory of one position of the even design (targets, angles, Jacobian, CSV line; measured
#: about 600 bytes, with a margin).
BYTES_PER_POSITION = 1000


def add_parser(sub) -> None:
    p = add_command(sub, "plan", __doc__)
    p.add_argument("--sensor", metavar="TOML",
                   help="sensor description (pixel size, resolution, nominal values, free "
                   "parameters); example: src/starcal/examples/sensor.toml")
    p.add_argument("--calibration", metavar="CALIB.json",
                   help="a prior lab calibration: its values (installation angles included) "
                   "aim the stars and make the prediction; free parameters those it estimated "
                   "(or the --sensor file's)")
    p.add_argument("--points", type=positive_int("--points"), required=True, metavar="N",
                   help="turntable positions")
    p.add_argument("--design", choices=DESIGNS, default="even",
                   help="even: the simulator's even grid; optimal: least predicted mean "
                   "relative pointing uncertainty (a few seconds)")
    p.add_argument("--noise", type=positive_float("--noise"), default=0.04, metavar="PX",
                   help="centroid σ per axis of the prediction, px")
    p.add_argument("--margin", type=float, default=DEFAULT_MARGIN, metavar="FRACTION",
                   help="fraction of each side of the detector kept clear of targets: stars "
                   "land f·δφ/D px from their targets where the installation differs from the "
                   "nominal by δφ (the command prints how far that is)")
    p.add_argument("--camera-model", default=None, choices=list(CAMERA_MODELS),
                   help="the lens model the calibration will fit (default: the --calibration "
                   "file's, else brown: MODEL.md §3 in mm); another model's parameters are "
                   "its own in pixel units and phi1, phi2, phi3, alpha, beta, as calibrate's")
    p.add_argument("--free", default=None, metavar="NAMES",
                   help="comma-separated parameters the calibration will estimate (default: "
                   f"the file's, else {','.join(DEFAULT_FREE)}, or with another "
                   "--camera-model its parameters and phi1, phi2, phi3)")
    add_force_option(p, "plan with")
    p.add_argument("-o", "--output", required=True, metavar="CSV",
                   help="positions CSV to write (- for standard output)")
    p.set_defaults(run=run)


def nominal(args) -> tuple[Parameters, object, str]:
    """The nominal parameters, the sensor and what they came from, from --sensor and/or
    --calibration (and --camera-model, --free).

    Any registered camera model: a calibration's parameters are its own model's
    (:meth:`~starcal.calibration.Calibration.lab_parameters`); a sensor file's nominal values
    are taken to ``--camera-model`` as calibrate takes them (:func:`lab_start`).
    """
    from ..io.sensor_toml import read_sensor_toml
    from ..model.cameras import get_camera_model
    from ..model.parameters import Parameters

    if not args.sensor and not args.calibration:
        raise InputError("give --sensor TOML or --calibration CALIB.json (the nominal values "
                         "that aim the stars)")
    desc = read_sensor_toml(args.sensor) if args.sensor else None
    if args.calibration:
        cal = load_calibration(args.calibration, args.force, mounting_for="plan")
        if cal.kind != "lab" or not cal.has_installation:
            raise InputError(f"--calibration {args.calibration}: a {cal.kind} calibration; "
                             "plan needs a lab (turntable) calibration, with the installation "
                             "angles and the pixel size in mm")
        if (args.camera_model is not None
                and get_camera_model(args.camera_model).name != cal.camera_model):
            raise InputError(f"--camera-model {args.camera_model}: --calibration "
                             f"{args.calibration} is of the {cal.camera_model} camera model "
                             "(leave --camera-model out to plan with it)")
        sensor = cal.sensor
        if desc is not None:
            if (tuple(desc.sensor.pixel_size_mm) != tuple(sensor.pixel_size_mm)
                    or tuple(desc.sensor.resolution_px) != tuple(sensor.resolution_px)):
                raise InputError(f"--sensor {args.sensor} describes "
                                 f"{desc.sensor.resolution_px[0]}x{desc.sensor.resolution_px[1]} "
                                 f"px of {desc.sensor.pixel_size_mm[0]:g} mm, --calibration "
                                 f"{args.calibration} {sensor.resolution_px[0]}x"
                                 f"{sensor.resolution_px[1]} px of {sensor.pixel_size_mm[0]:g} "
                                 "mm: not the same sensor")
        # The model's nominal start: its default free parameters (and, for another model than
        # Brown, the refusal of a sensor file's Brown [parameters]).
        start = lab_start(cal.camera_model, sensor,
                          desc.parameters if desc is not None else Parameters.nominal(sensor),
                          args.sensor)
        if desc is not None and start is desc.parameters:  # its own names: the file's free
            free = start.free_names
        else:  # those the calibration estimated (a truth file has none: the model's default)
            free = cal.lab_parameters().free_names or start.free_names
        params = cal.lab_parameters(free)
        source = f"--calibration {args.calibration}"
    else:
        sensor = desc.sensor
        params = lab_start(args.camera_model, sensor, desc.parameters, args.sensor)
        source = f"--sensor {args.sensor}"
    if params.camera_model != DEFAULT_CAMERA_MODEL:  # the default goes unsaid, as before
        source += f" (camera model {params.camera_model})"
    if args.free is not None:
        names = [s.strip() for s in args.free.split(",") if s.strip()]
        if not names:
            raise InputError("--free names no parameter")
        params = params.with_free(names)
    return params, sensor, source


def run(args) -> int:
    inputs = {"--sensor": args.sensor, "--calibration": args.calibration}
    check_outputs(inputs, {"-o": args.output}, stdout=("-o",))
    with data_to_stdout(is_stdout(args.output)) as out:
        return _run(args, out)


def _line(name: str, p: Plan, ref: Plan | None = None) -> str:
    gain = ""
    if ref is not None and math.isfinite(ref.mean_arcsec):
        gain = (f" ({p.mean_arcsec / ref.mean_arcsec - 1:+.1%} mean, "
                f"{p.worst_arcsec / ref.worst_arcsec - 1:+.1%} worst against the even grid)")
    return (f"{name}: {p.n_points} positions, predicted relative pointing uncertainty mean "
            f"{p.mean_arcsec:.4f} arcsec, worst {p.worst_arcsec:.4f} arcsec{gain}")


def _matching_line(planner: Planner, even: Plan) -> str:
    """The fewest optimal positions that match the even grid's predicted mean, in words."""
    n = even.n_points
    if not math.isfinite(even.mean_arcsec):  # nothing to match
        return f"the even {n}-position grid does not determine every free parameter"
    n_match, match = planner.smallest_matching(even.mean_arcsec, n)
    if match.mean_arcsec > even.mean_arcsec:
        return (f"the optimal design does not beat the even {n}-position grid with fewer "
                "positions")
    return (f"the optimal design matches the even {n}-position grid (mean "
            f"{even.mean_arcsec:.4f} arcsec) with {n_match} positions (mean "
            f"{match.mean_arcsec:.4f}, worst {match.worst_arcsec:.4f} arcsec)")


def _run(args, out) -> int:
    from ..io.labcsv import format_positions_csv
    from ..lab.plan import OPTIMAL_MAX_POINTS, Planner
    from ..lab.simulate import check_memory

    params, sensor, source = nominal(args)
    n = args.points
    planner = Planner(params, sensor, sigma_px=args.noise, margin=args.margin)
    if n < planner.minimum_points():
        raise InputError(f"--points {n}: too few for {params.n_free} free parameters (need at "
                         f"least {planner.minimum_points()} positions: 2 equations each)")
    if args.design == "optimal" and n > OPTIMAL_MAX_POINTS:
        raise InputError(f"--points {n}: the optimal design takes at most {OPTIMAL_MAX_POINTS} "
                         "positions (its time grows with their number); use --design even "
                         "for more")
    check_memory(f"--points {n}", n * BYTES_PER_POSITION,
                 f"about {BYTES_PER_POSITION} bytes per position",
                 lambda b: f"--points {b // BYTES_PER_POSITION:,}")
    w, h = sensor.resolution_px
    print(f"nominal values from {source}; free: {', '.join(params.free_names)}")
    print(f"prediction: Cramér-Rao at σ = {args.noise:g} px, the relative map on the "
          f"{len(planner.xs)} x {len(planner.ys)} grid over the detector")
    even = planner.even(n)
    print(_line("even grid", even))
    chosen = even
    if args.design == "optimal":
        opt = planner.optimal(n)
        print(_line("optimal", opt, even) + f"; {opt.time_s:.1f} s")
        print(_matching_line(planner, even))
        chosen = opt
    else:
        print("(--design optimal finds positions with a lower predicted uncertainty, in a few "
              "seconds)")
    # Where an installation error moves the stars: f δφ / D px per rad.
    px_per_mrad = 1e-3 * planner.px_per_rad
    clear = args.margin * min(w, h)
    print(f"note: the stars land where the nominal values put them; an installation error of "
          f"1 mrad moves them by {px_per_mrad:.1f} px, and --margin {args.margin:g} keeps "
          f"{clear:.0f} px clear ({clear / px_per_mrad:.1f} mrad)")
    cmd = ["starcal", "plan"] + [a for k, v in (("--sensor", args.sensor),
                                                ("--calibration", args.calibration))
                                 if v for a in (k, v)]
    cmd += ["--camera-model", args.camera_model] if args.camera_model else []
    cmd += ["--points", str(n), "--design", args.design, "--noise", f"{args.noise:g}",
            "--margin", f"{args.margin:g}"] + (["--free", args.free] if args.free else [])
    comments = [shlex.join(cmd),
                f"{args.design} design; predicted relative pointing uncertainty at "
                f"{args.noise:g} px: mean {chosen.mean_arcsec:.4f} arcsec, worst "
                f"{chosen.worst_arcsec:.4f} arcsec",
                "target_x_px, target_y_px: where the star lands at the nominal values"]
    write_output(args.output, format_positions_csv(chosen.theta1, chosen.theta2,
                                                   chosen.targets, comments), out)
    if not is_stdout(args.output):
        print(f"wrote {args.output} ({n} positions)")
    if not math.isfinite(chosen.mean_arcsec):
        warn("these positions do not determine every free parameter (the prediction is "
             "infinite)")
    return 0


__all__ = ["add_parser", "nominal", "run"]
