"""``starcal diff``: whether two calibrations of one camera differ beyond their uncertainty.

Unproject a grid over the detector through A and through B, align the two sets of directions
by the one rotation that fits them best (a remount or boresight change is no difference of
the camera), and hold the remaining difference against both calibrations' pointing
uncertainties together: a chi-square over the grid with its correlations (the delta method of
both covariances, the aligning rotation taken out; degrees of freedom the rank of the
covariance). Prints the largest difference (arcsec and px) and where, the RMS, chi-square,
degrees of freedom, p-value and the verdict. Any camera models; the two calibrations must be
of one detector resolution and from independent data. Exit 0 when they agree within their
uncertainty, 4 when they differ (p below --false-alarm), 2 for bad input (a missing file,
different detectors, a calibration without a covariance), 3 for a calibration marked
"converged": false (unless --force).
"""

from __future__ import annotations

import argparse

from ..errors import InputError
from ._common import (add_command, add_force_option, check_outputs, load_calibration,
                      parse_temperatures, positive_int, warn)

#: Exit code of two calibrations that differ beyond their uncertainty.
EXIT_DIFFER = 4


def _probability(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--false-alarm {text!r} is not a number") from None
    if not 0.0 < v < 1.0:
        raise argparse.ArgumentTypeError(f"--false-alarm must lie between 0 and 1 (a "
                                         f"probability), got {text!r}")
    return v


def _grid(text: str) -> int:
    n = positive_int("--grid")(text)
    if not 3 <= n <= 201:
        raise argparse.ArgumentTypeError(f"--grid must be from 3 to 201 nodes, got {text!r}")
    return n


def add_parser(sub) -> None:
    from ._names import DIFF_FALSE_ALARM as FALSE_ALARM, GRID_NODES

    p = add_command(sub, "diff", __doc__)
    p.add_argument("a", metavar="A.json", help="a calibration file")
    p.add_argument("b", metavar="B.json", help="the calibration to compare it with")
    p.add_argument("--plot", metavar="PNG", default=None,
                   help="map of the difference over the detector to write")
    p.add_argument("--false-alarm", type=_probability, default=FALSE_ALARM, metavar="P",
                   help="the rate at which two calibrations of one camera are called "
                   f"different (default {FALSE_ALARM:g})")
    p.add_argument("--grid", type=_grid, default=GRID_NODES, metavar="N",
                   help=f"grid nodes along the detector's longer side (default {GRID_NODES})")
    p.add_argument("--temperatures", default=None, metavar="TA,TB",
                   help="the temperature (deg C) each file is compared at, for calibrations "
                   "with a thermal model (leave an entry empty for one without: 40, ); the "
                   "two must be independent calibrations (not one file at two temperatures: "
                   "its two ends share their errors)")
    add_force_option(p, "compare")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..calibration_diff import calibration_diff

    check_outputs({"A.json": args.a, "B.json": args.b}, {"--plot": args.plot})
    if args.plot:
        from ..plots import image_format
        image_format(args.plot, "--plot")
    ta = tb = None
    if args.temperatures is not None:
        parts = [t.strip() for t in args.temperatures.split(",")]
        if len(parts) != 2:
            raise InputError(f"--temperatures {args.temperatures!r}: expected TA,TB (deg C; "
                             "an entry may be empty for a file without a thermal model)")
        ta, tb = (None if not t else parse_temperatures("--temperatures", t)[0] for t in parts)
        from pathlib import Path

        if Path(args.a).resolve() == Path(args.b).resolve() and ta != tb:
            raise InputError(f"{args.a} at two temperatures: its two ends share their errors "
                             "(the same fit), so the test of two independent calibrations "
                             "does not apply; compare calibrations of separate sessions")
    a = load_calibration(args.a, args.force, ta, "--temperatures")
    b = load_calibration(args.b, args.force, tb, "--temperatures")
    d = calibration_diff(a, b, n_long=args.grid, false_alarm=args.false_alarm)
    print(d.summary())
    corrected = [p for p, c in ((args.a, a), (args.b, b)) if c.correction is not None]
    if corrected:
        # The corrections are in the directions compared, their own noise not yet in the test.
        warn(f"{' and '.join(corrected)} {'has' if len(corrected) == 1 else 'have'} a "
             "correction (--correction): its coefficients' uncertainty is not in the test, so "
             "two calibrations of one camera can differ by their corrections' noise")
    if args.plot:
        from ..plots.diff import diff_map
        diff_map(args.plot, d, a.sensor.resolution_px)
        print(f"wrote {args.plot}")
    if d.differ:
        big, px, x, y = d.largest()
        warn(f"{args.a} and {args.b} DIFFER: chi-square {d.chi2:.4g} on {d.dof} degrees of "
             f"freedom, p = {d.p_value:.2g} < {d.false_alarm:g}; largest difference "
             f"{big:.3g} arcsec ({px:.3g} px) at pixel ({x:.0f}, {y:.0f})")
        return EXIT_DIFFER
    return 0


__all__ = ["add_parser", "run"]
