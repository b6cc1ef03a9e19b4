"""``starcal budget``: the error budget of a calibration, per axis, in a star tracker's terms.

For each axis of the sensor frame (X, Y cross-boresight; Z roll about the boresight) the 1σ
attitude error in arcsec of each class of ECSS-E-ST-60-20C: NEA (temporal noise, by Monte Carlo
over random sky pointings with the Tycho-2 stars down to --magnitude-limit, beside Liebe's
2002 closed form), calibration knowledge (the calibration's covariance through the same
attitude solves), FOV spatial (the binned residual field of --data, low spatial frequency),
pixel spatial (the S-curve A sin(2 pi phi) fitted to the residuals against the sub-pixel
phase), bias (a lab calibration's mounting stderr), thermo-elastic (a thermal calibration over
--temperature-range), their total in quadrature at 1σ and 3σ; the stars per pointing and the
availability (the fraction of pointings with at least --min-stars stars).  A class that
cannot be computed says why.  --report writes an HTML page with a bar chart of the
classes and the low-frequency map; -o writes the JSON ({"budget": {...}}).  Exit code 2 for bad
input, 3 for a calibration marked "converged": false (unless --force).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import InputError
from ._common import (add_command, add_force_option, check_outputs, data_to_stdout,
                      finite_float, is_stdout, nonneg_int, noise_option, positive_int, warn,
                      write_output)


def _pair(opt: str, convert, noun: str):
    def parse(text: str):
        parts = text.split(",")
        try:
            vals = [convert(t) for t in parts]
        except ValueError:
            vals = None
        if vals is None or len(vals) != 2:
            import argparse
            raise argparse.ArgumentTypeError(f"expected {noun}, got {text!r}")
        return tuple(vals)
    parse.__name__ = opt
    return parse


def add_parser(sub) -> None:
    p = add_command(sub, "budget", __doc__)
    p.add_argument("calibration", metavar="CALIB.json", help="calibration file (lab or sky)")
    p.add_argument("--data", nargs="+", default=None, metavar="FILE",
                   help="the data the calibration came from, for the spatial classes: a lab "
                   "CSV, or the sky's matches CSV or .corr files / folders")
    p.add_argument("--magnitude-limit", type=finite_float("--magnitude-limit"), default=6.5,
                   metavar="M", help="faintest V_T magnitude detected (default 6.5; the "
                   "Tycho-2 index is complete to about 9)")
    p.add_argument("--pointings", type=positive_int("--pointings"), default=1000, metavar="N",
                   help="random sky pointings of the Monte Carlo (default 1000: each axis to "
                   "about 2 %%)")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=0,
                   help="random seed of the pointings, noise and bootstrap (default 0)")
    p.add_argument("--min-stars", type=positive_int("--min-stars"), default=3, metavar="N",
                   help="fewest stars of an attitude (default 3)")
    p.add_argument("--noise", type=noise_option(), default=None, metavar="PX",
                   help="centroid σ of one frame per axis, px (default: the calibration's)")
    p.add_argument("--temperature-range", default=None, metavar="T1,T2",
                   type=_pair("--temperature-range", float, "two temperatures T1,T2 (deg C)"),
                   help="operating range, deg C, for the thermo-elastic class of a thermal "
                   "calibration")
    p.add_argument("--bins", default=None, metavar="NX,NY",
                   type=_pair("--bins", int, "two bin counts NX,NY"),
                   help="bins of the residual map (default: about 16 points a bin)")
    p.add_argument("--catalogue", default=None, metavar="INDEX.fits",
                   help="astrometry.net index file (default: the densest Tycho-2 index in "
                   "/usr/share/astrometry)")
    p.add_argument("-o", "--output", default=None, metavar="JSON",
                   help="write the budget as JSON (- for standard output)")
    p.add_argument("--report", default=None, metavar="HTML",
                   help="self-contained HTML report: the classes per axis, a bar chart of "
                   "them, the stars per pointing, the S-curve and the low-frequency field")
    add_force_option(p, "use")
    p.set_defaults(run=run)


def _read_data(cal, paths: list[str]):
    from ..io.labcsv import read_lab_csv

    if cal.kind == "lab":
        if len(paths) != 1:
            raise InputError(f"--data: a lab calibration takes one lab CSV, got {len(paths)} "
                             "files")
        return read_lab_csv(paths[0])
    if len(paths) == 1 and Path(paths[0]).suffix.lower() == ".csv":
        from ..io.matches_csv import read_matches_csv

        m = read_matches_csv(paths[0])
    elif any(Path(q).suffix.lower() == ".csv" for q in paths):
        raise InputError("--data: one matches CSV, or .corr files and folders of them")
    else:
        from ..io.corr import read_corr_files

        m = read_corr_files(paths, cal.sensor.resolution_px)
    res = tuple(cal.sensor.resolution_px)
    if m.resolution_px is not None and tuple(m.resolution_px) != res:
        raise InputError(f"--data: images of {m.resolution_px[0]}x{m.resolution_px[1]} px, but "
                         f"{cal.source} is a {res[0]}x{res[1]} calibration")
    return m


def _cell(v) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.3g}"


def format_table(b, name: str) -> str:
    """The console table of an :class:`~starcal.budget.ErrorBudget`."""
    sp = b.stars_per_pointing
    lines = [f"error budget of {name}: {b.n_pointings} random pointings, stars to V_T "
             f"{b.magnitude_limit:g} (seed {b.seed}); centroid σ {b.centroid_noise_px:.4g} px "
             f"({b.noise_source})",
             f"stars per pointing: median {sp['median']:g}, mean {sp['mean']:.1f}, 5-95 % "
             f"{sp['p05']:g}-{sp['p95']:g}, min {sp['min']}, max {sp['max']}; availability "
             f"(>= {b.min_stars} stars) {100 * b.availability:.1f} %",
             "",
             f"{'class (arcsec 1σ)':<22}{'X':>9}{'Y':>9}{'Z (roll)':>10}"]

    def row(label, c):
        if c.available:
            return f"{label:<22}{_cell(c.x_arcsec):>9}{_cell(c.y_arcsec):>9}{_cell(c.z_arcsec):>10}"
        return f"{label:<22}{'—':>9}{'—':>9}{'—':>10}  ({c.reason})"

    for k, c in b.classes.items():
        lines.append(row(k, c))
        if k == "nea":
            lines.append(row("  Liebe (2002)", b.liebe))
    lines.append(row("total", b.total))
    t3 = b.total_3sigma
    lines.append(f"{'total at 3σ':<22}{_cell(t3[0]):>9}{_cell(t3[1]):>9}{_cell(t3[2]):>10}")
    left = b.total.details.get("left_out") or []
    if left:
        lines.append(f"(the total leaves out {', '.join(left)})")
    if b.s_curve is not None:
        s = b.s_curve
        lines.append(f"S-curve A sin(2π φ): A = {s.amplitude_px:.4f} ± {s.stderr_px:.4f} px "
                     f"(x {s.x_px:.4f} ± {s.x_stderr_px:.4f}, y {s.y_px:.4f} ± "
                     f"{s.y_stderr_px:.4f}; {s.n_points} points; the raw slope "
                     f"{s.raw_amplitude_px:.4f} over κ = {s.attenuation:.3f}, the share the "
                     "noisy measured phase sees)")
        if not s.reliable:
            lines.append("  (not reliable: the residuals' σ leaves the measured phase too "
                         "little of the true one, κ < 0.5)")
    if b.residual_map is not None:
        m = b.residual_map
        ny, nx = m.count.shape
        lines.append(f"low-frequency residual map ({nx}x{ny} bins): RMS {m.rms_px:.4f} ± "
                     f"{m.rms_stderr_px:.4f} px after the noise's share (raw {m.raw_rms_px:.4f}"
                     f" px), peak {m.peak_px:.4f} ± {m.peak_stderr_px:.4f} px at "
                     f"({m.peak_at_px[0]:.0f}, {m.peak_at_px[1]:.0f})")
    return "\n".join(lines)


def run(args) -> int:
    from ..budget import error_budget
    from ..calibration import Calibration
    from ..io.catalogue import read_index_catalogue

    inputs = {"CALIB.json": args.calibration, "--catalogue": args.catalogue}
    inputs.update({f"--data {d}": d for d in (args.data or [])})
    check_outputs(inputs, {"-o": args.output, "--report": args.report}, stdout=("-o",))
    if args.bins is not None and min(args.bins) < 1:
        raise InputError(f"--bins {args.bins[0]},{args.bins[1]}: at least one bin each way")
    cal = Calibration.load(args.calibration)
    note = cal.check_usable(args.force)
    if note:
        warn(note)
    if args.temperature_range is not None and cal.thermal is None:
        raise InputError(f"--temperature-range: {args.calibration} has no thermal model")
    data = _read_data(cal, args.data) if args.data else None
    catalogue = read_index_catalogue(args.catalogue, args.magnitude_limit)
    b = error_budget(cal, data, magnitude_limit=args.magnitude_limit,
                     n_pointings=args.pointings, seed=args.seed, min_stars=args.min_stars,
                     centroid_noise_px=args.noise, temperature_range_c=args.temperature_range,
                     catalogue=catalogue, bins=args.bins)
    with data_to_stdout(is_stdout(args.output)) as out:
        print(format_table(b, args.calibration))
        if args.output:
            write_output(args.output, json.dumps({"budget": b.to_json()}, indent=1,
                                                 allow_nan=False) + "\n", out)
            if not is_stdout(args.output):
                print(f"wrote {args.output}")
        if args.report:
            from ..reports.budget import write_budget_report

            write_budget_report(args.report, b, cal.sensor.resolution_px,
                                source=str(args.calibration))
            print(f"wrote {args.report}")
    return 0
