"""``starcal calibrate-sky``: calibrate from night-sky star matches.

Calibrate a star sensor's intrinsics from stars matched in night-sky images by a plate solver:
a matches CSV (image,x_px,y_px,ra_deg,dec_deg[,mag][,sigma_px]) or astrometry.net
correspondence files (.corr, one per image, or a folder of them).  Shared intrinsics in pixel
units (f in px), one attitude per image.  By default every candidate distortion model is fitted
and the one with the least leave-one-image-out error is kept, with a robust (Cauchy) loss
because plate solvers mismatch stars.  Exit code 2 for bad input, 3 when the calibration did
not converge or is not believable (systematic residuals: units, a mirrored image; parameters on
their bounds: the JSON is still written, marked "converged": false).
"""

from __future__ import annotations

import math
from pathlib import Path

from ..core.checks import resolve_seed
from ..core.robust import LOSSES
from ..errors import InputError
from ..io.corr import SUFFIX, read_corr_files
from ..io.matches_csv import read_matches_csv
from ..metrics import ARCSEC_PER_RAD
from ..model.sensor import parse_resolution
from ..sky.fit import check_sky_data, fit_sky, leave_one_image_out, model_free
from ..sky.init import initialise
from ..sky.select import CANDIDATES, select_model
from ..solvers import describe, sky_methods
from ._common import (add_command, check_outputs, data_to_stdout, is_stdout, nonneg_int,
                      positive_float, warn)
from .calibrate import check_plot, exit_code, print_outliers, write_outputs

#: The loss calibrate-sky uses unless told otherwise (see the README: plate solvers mismatch).
DEFAULT_LOSS = "cauchy"


def add_parser(sub) -> None:
    p = add_command(sub, "calibrate-sky", __doc__)
    p.add_argument("data", nargs="+", metavar="MATCHES",
                   help="a matches CSV, or .corr files, or a folder of .corr files")
    p.add_argument("--resolution", default=None, metavar="WxH",
                   help="image size in px (required unless the CSV has width_px,height_px or "
                   "each .corr has its .wcs beside it)")
    p.add_argument("--fov-deg", type=positive_float("--fov-deg"), default=None, metavar="DEG",
                   help="rough horizontal field of view (default: estimated from star pairs)")
    p.add_argument("--model", default="auto", choices=["auto", *CANDIDATES],
                   help="distortion model; auto chooses by leave-one-image-out error")
    p.add_argument("--method", choices=sky_methods(), default="lm",
                   help=f"solver of the joint fit ({describe(sky_methods())})")
    p.add_argument("--loss", choices=LOSSES, default=DEFAULT_LOSS,
                   help="linear: least squares; huber, cauchy: robust against mismatched stars "
                   f"(default {DEFAULT_LOSS})")
    p.add_argument("--loss-scale", type=positive_float("--loss-scale"), default=None,
                   metavar="PX", help="robust loss scale in px (default: 1.345 (huber) or 2.385 "
                   "(cauchy) robust σ of a preliminary least-squares fit)")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=None,
                   help="seed for randomised methods (default: one drawn and written in the "
                   "JSON)")
    p.add_argument("-o", "--output", metavar="JSON", help="calibration JSON to write")
    p.add_argument("--plot", metavar="PNG", help="residual map of all stars to write")
    p.add_argument("--report", metavar="HTML", help="self-contained HTML report to write")
    p.set_defaults(run=run)


def input_files(inputs: list[str]) -> dict[str, Path]:
    """Every file the inputs name, by label: the CSV, or each .corr (folders expanded) and the
    .wcs beside it, so that no output can overwrite any of them."""
    out: dict[str, Path] = {}
    for s in inputs:
        p = Path(s)
        files = ([q for q in sorted(p.iterdir()) if q.suffix in (SUFFIX, ".wcs")]
                 if p.is_dir() else [p, p.with_suffix(".wcs")] if p.suffix == SUFFIX else [p])
        for q in files:
            out[f"MATCHES ({q})" if len(inputs) > 1 or p.is_dir() else "MATCHES"] = q
    return out


def read_matches(inputs: list[str], resolution: tuple[int, int] | None):
    """The matches of ``inputs``: one matches CSV, or ``.corr`` files and folders of them."""
    paths = [Path(s) for s in inputs]
    corr = [p for p in paths if p.suffix == SUFFIX or p.is_dir()]
    other = [p for p in paths if p not in corr]
    if corr and other:
        raise InputError(f"{other[0]}: give either one matches CSV or astrometry.net .corr "
                         f"files (or folders of them), not both (also given: {corr[0]})")
    if corr:
        return read_corr_files(corr, resolution)
    if len(other) > 1:
        raise InputError(f"{other[1]}: give one matches CSV (merge the files, or name each "
                         "image's .corr file)")
    return read_matches_csv(other[0])


def run(args) -> int:
    with data_to_stdout(is_stdout(args.output)) as out:
        return _run(args, out)


def _run(args, out) -> int:
    if args.loss_scale is not None and args.loss == "linear":
        raise InputError("--loss-scale needs a robust --loss (huber or cauchy)")
    check_outputs(input_files(args.data),
                  {"-o": args.output, "--plot": args.plot, "--report": args.report},
                  stdout=("-o",))
    check_plot(args)
    resolution = parse_resolution(args.resolution) if args.resolution else None
    matches = read_matches(args.data, resolution)
    if resolution is None:
        if matches.resolution_px is None:
            raise InputError(f"{args.data[0]}: the file gives no image size; pass "
                             "--resolution WxH")
        resolution = matches.resolution_px
    n_intr = max(len(model_free(d)) for d in CANDIDATES.values()) if args.model == "auto" \
        else len(model_free(CANDIDATES[args.model]))
    check_sky_data(matches, resolution, n_intr)
    seed = resolve_seed(args.seed)
    start = initialise(matches, resolution, args.fov_deg, seed=seed)
    opts = dict(method=args.method, seed=seed, loss=args.loss, loss_scale=args.loss_scale)
    selection = None
    if args.model == "auto":
        selection = select_model(matches, resolution, start=start, **opts)
        fit, cv = selection.best.fit, selection.best.cv
        print("model selection (LOIO: leave-one-image-out RMS; dBIC: BIC minus the least):")
        print(selection.table())
        print(f"chosen: {selection.chosen} ({selection.rule}); BIC prefers {selection.by_bic}")
        print()
    else:
        free = model_free(CANDIDATES[args.model])
        fit = fit_sky(matches, resolution, free, start=start, **opts)
        # Held-out errors over the stars a robust fit does not flag (all, for least squares).
        inl = ~fit.flagged if fit.loss != "linear" else None
        cv = (leave_one_image_out(matches, resolution, free, start, inliers=inl, **opts)
              if matches.n_images >= 2 else None)
    print(fit.table())
    print()
    print(fit.summary())
    if fit.loss != "linear":
        print(f"loss {fit.loss}, scale {fit.loss_scale:.4g} px")
    if cv is not None:
        lo = cv.rms_inliers_px
        print(f"leave-one-image-out RMS {lo:.4f} px ~ {lo / fit.params['f'] * ARCSEC_PER_RAD:.2f} "
              "arcsec" + ("" if cv.inliers.all() else
                          f" over the {int(cv.inliers.sum())} unflagged stars "
                          f"({cv.rms_px:.4f} px over all)"))
    print()
    print(image_table(fit, cv))
    print_outliers(fit)
    for w in fit.warnings:
        warn(w)
    write_outputs(fit, args, out, cv=cv, selection=selection)
    return exit_code(fit, cv)


def image_table(fit, cv) -> str:
    """One line per image: stars, flagged, RMS, held-out RMS, boresight."""
    sky, m = fit.sky, fit.data
    ra, dec = sky.boresights()
    loio = cv.rms_by(m.image, m.n_images) if cv is not None else None
    head = (f"{'image':<40} {'stars':>5} {'flag':>4} {'RMS px':>8} {'arcsec':>7} {'LOIO px':>8} "
            f"{'RA deg':>9} {'Dec deg':>8}")
    lines = [head, "-" * len(head)]
    for k, name in enumerate(sky.image_names):
        lo = f"{loio[k]:8.4f}" if loio is not None else f"{'-':>8}"
        nflag = int(fit.flagged[m.image == k].sum())
        lines.append(f"{name[:40]:<40} {sky.stars_per_image[k]:5d} {nflag:4d} "
                     f"{sky.image_rms_px[k]:8.4f} {sky.image_rms_arcsec[k]:7.2f} {lo} "
                     f"{math.degrees(ra[k]):9.4f} {math.degrees(dec[k]):8.4f}")
    return "\n".join(lines)


__all__ = ["DEFAULT_LOSS", "add_parser", "image_table", "read_matches", "run"]
