"""``starcal validate``: the reprojection error of a calibration on data not used in its fit."""

from __future__ import annotations


from ..calibration import Calibration
from ..io.labcsv import read_lab_csv
from ..lab.validation import validate
from ._common import HelpFormatter, positive_float, warn


def add_parser(sub) -> None:
    p = sub.add_parser("validate", help="reprojection error on independent lab data",
                       description="Predict the centroids of a lab CSV (turntable angles) with "
                       "a lab calibration (it holds the installation angles) and report the "
                       "reprojection RMS, beside the RMS expected from the calibration's noise "
                       "and covariance: sqrt(mean(2 σ² + tr(G C Gᵀ))), G the pixel Jacobian.",
                       formatter_class=HelpFormatter)
    p.add_argument("calibration", metavar="CALIB.json", help="lab calibration file")
    p.add_argument("data", metavar="DATA.csv", help="lab CSV not used in the fit")
    p.add_argument("--noise", type=positive_float("--noise"), default=None, metavar="PX",
                   help="centroid σ of DATA per axis, px (default: its sigma column, else the "
                   "calibration's own noise)")
    p.set_defaults(run=run)


def run(args) -> int:
    cal = Calibration.load(args.calibration)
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
    return 0
