"""``starcal validate``: reprojection error on independent lab data.

Predict the centroids of a lab CSV (turntable angles) with a lab calibration (it holds the
installation angles) and report the reprojection RMS, beside the RMS expected from the
calibration's noise and covariance: sqrt(mean(2 σ² + tr(G C Gᵀ))), G the pixel Jacobian.  Exit
code 4 when the data do not fit: a chi-square of the residuals (each over σ² + tr(G C Gᵀ)/2)
beyond its 0.999 quantile on 2N degrees of freedom; 3 for a calibration marked "converged":
false (unless --force).
"""

from __future__ import annotations


from ._common import (add_command, add_force_option, load_calibration, noise_option, warn)


#: Exit code of a validation whose data do not fit the calibration.
EXIT_DOES_NOT_FIT = 4


def add_parser(sub) -> None:
    p = add_command(sub, "validate", __doc__)
    p.add_argument("calibration", metavar="CALIB.json", help="lab calibration file")
    p.add_argument("data", metavar="DATA.csv", help="lab CSV not used in the fit")
    p.add_argument("--noise", type=noise_option(), default=None, metavar="PX",
                   help="centroid σ of one frame of DATA per axis, px, as calibrate --noise (a "
                   "position of n frames: σ/√n; default: its sigma column, else the "
                   "calibration's own noise)")
    add_force_option(p, "use")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..io.labcsv import read_lab_csv
    from ..lab.validation import FALSE_ALARM, validate

    cal = load_calibration(args.calibration, args.force, mounting_for="validate")
    data = read_lab_csv(args.data)
    v = validate(cal, data, sigma_px=args.noise)
    print(f"validation of {args.calibration} on {args.data}: RMS {v.rms:.5f} px over "
          f"{v.n_points} positions; largest residual {v.max_residual_px:.4g} px")
    if v.expected_rms == v.expected_rms:  # not NaN
        print(f"expected RMS {v.expected_rms:.5f} px (centroid σ {v.sigma_px:.5f} px and the "
              f"calibration's uncertainty); RMS / expected = {v.rms / v.expected_rms:.4f}")
    else:
        print("expected RMS unknown (no noise level in the data or the calibration; give --noise)")
    if v.flags.flagged.any():
        warn(f"{int(v.flags.flagged.sum())} position(s) lie more than {v.flags.threshold:.3g} robust "
             f"σ ({v.flags.sigma_px:.4g} px) from the prediction:")
        for i in v.flags.flagged.nonzero()[0]:
            print(f"  {data.row_label(int(i))}: residual "
                  f"{float((v.residuals[i] ** 2).sum()) ** 0.5:.4g} px")
    if v.fits is None:
        return 0
    n_in = int((~v.flags.flagged).sum())
    print(f"chi-square {v.chi2:.1f} on {2 * n_in} degrees of freedom (the unflagged positions): "
          "a misfit this large "
          f"has probability {v.p_value:.3g} if the data fit the calibration "
          f"(the bound is {FALSE_ALARM:g})")
    if not v.fits:
        warn(f"{args.data} does NOT FIT {args.calibration}: RMS {v.rms:.4g} px where "
             f"{v.expected_rms:.4g} px is expected (p = {v.p_value:.2g} < {FALSE_ALARM:g}); the "
             "sensor or its mounting changed, or the data are not what they say (units, noise)")
        return EXIT_DOES_NOT_FIT
    if v.far_below:
        warn(f"the misfit is far below the noise assumed (σ {v.sigma_px:.4g} px): the stated "
             "noise is too large, or these data were part of the calibration's own fit")
    return 0
